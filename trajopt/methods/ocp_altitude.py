"""What the ``"ocp"`` pipeline does differently when the height is a decision
(``Scenario.altitude``; docs/altitude.md, *The OCP with the height a state*): which options
it takes, where it starts, and how a flight is judged as flown.

The start ``"dp"`` is the DP over the grid x altitude levels flown as a 3D Bezier curve
(within both speed limits and the height range, ``docs/model.md``), drawn towards the
straight line at ``h_uav`` where its acceleration or turn rate exceeds a limit; a planar
start (the line, the fitted grid's DP) is flown at ``h_uav``. A stage is kept only if the
horizontal limits, the climb rate and the height range all hold as flown.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import TrajoptError
from trajopt.formulations.ocp import OCPProgramme
from trajopt.methods.continuation import StageResult, keep_start
from trajopt.methods.ocp_flight import (
    CHECK_DT,
    LIMIT_RTOL,
    flight_derivatives,
    flown_report,
    start_trajectory,
)
from trajopt.methods.starts import Start
from trajopt.model.scenario import Scenario
from trajopt.motion.altitude_ocp import AltitudeOCPTrajectory
from trajopt.motion.altitude_path import is_3d, vertical_verdict
from trajopt.motion.kinematics import kinematics
from trajopt.motion.trajectory import PiecewiseLinear, Trajectory
from trajopt.motion.vehicles import Limits
from trajopt.problem.problem import Problem

__all__ = [
    "ALTITUDE_OCP",
    "AtHeight",
    "altitude_flown_report",
    "altitude_keeps",
    "altitude_start_trajectory",
    "check_altitude_ocp",
    "kept_start",
]

#: The vehicle and the transcriptions the OCP takes the height as a state with.
ALTITUDE_OCP: dict[str, Any] = {
    "vehicle": "double-integrator",
    "transcriptions": ("multiple-shooting", "trapezoidal"),
}
#: Slack of a start's limits as sampled (as :func:`~trajopt.methods.ocp_flight.flyable`'s).
_START_SLACK = 1e-6


def check_altitude_ocp(vehicle: str, transcription: str, structured: bool) -> None:
    """Refuse, in one line naming what works, a combination the altitude OCP has no form
    of (bad input: :class:`TrajoptError`, before anything is built)."""
    kinds = " or ".join(repr(k) for k in ALTITUDE_OCP["transcriptions"])
    works = f"vehicle={ALTITUDE_OCP['vehicle']!r} with transcription={kinds}"
    if vehicle != ALTITUDE_OCP["vehicle"]:
        why = f"vehicle={vehicle!r} (a planar model)"
    elif transcription not in ALTITUDE_OCP["transcriptions"]:
        why = f"transcription={transcription!r}"
    elif structured:
        why = "a stage-wise backend (its structure is not wired for the height)"
    else:
        return
    raise TrajoptError(
        f"method 'ocp' cannot honour {why} with altitude; with the height a decision it takes "
        f"{works} (solver ipopt or sqpmethod)"
    )


def altitude_start_trajectory(
    problem: Problem, warm_start: Any
) -> tuple[Trajectory, str, dict[str, Any]]:
    """The flight ``(x, y, h)`` a run with altitude starts from, its name and statistics:
    ``"dp"`` (the 3D DP's Bezier curve), ``"ipopt"`` (the altitude NLP's), ``"line"``, a
    :class:`~trajopt.result.Result` or trajectory of this ``T``, or positions ``(M, 2)``
    or ``(M, 3)`` at equally spaced times; a planar one flown at ``h_uav``."""
    pts = _positions(warm_start)
    if pts is not None and pts.shape[1] == 3:
        return PiecewiseLinear(pts, problem.T), "positions", {}
    traj, name, stats = start_trajectory(problem, warm_start)
    if is_3d(traj):
        return traj, name, stats
    stats["start_height"] = f"flown at h_uav = {problem.scenario.h_uav:g} m"
    return AtHeight(traj, problem.scenario.h_uav), name, stats


@dataclass(frozen=True, eq=False)
class AtHeight:
    """A planar flight ``base`` flown at the constant height ``h`` [m]: positions
    ``(x, y, h)``, velocities and accelerations ``(., ., 0)``."""

    base: Trajectory
    h: float

    @property
    def T(self) -> float:
        return float(self.base.T)

    @property
    def waypoints(self) -> NDArray[np.float64]:
        wp = np.asarray(self.base.waypoints, float)
        return np.column_stack([wp, np.full(wp.shape[0], self.h)])

    def sample(self, t: ArrayLike) -> NDArray[np.float64]:
        p = np.asarray(self.base.sample(t), float)
        return np.column_stack([p, np.full(p.shape[0], self.h)])

    def velocity(self, t: ArrayLike) -> NDArray[np.float64]:
        return self._flat(flight_derivatives(self.base, np.atleast_1d(np.asarray(t, float)))[1])

    def acceleration(self, t: ArrayLike) -> NDArray[np.float64]:
        return self._flat(flight_derivatives(self.base, np.atleast_1d(np.asarray(t, float)))[2])

    @staticmethod
    def _flat(d: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.column_stack([d, np.zeros(d.shape[0])])


def _positions(warm_start: Any) -> np.ndarray | None:
    if isinstance(warm_start, str | Trajectory) or warm_start is None:
        return None
    try:
        pts = np.asarray(warm_start, dtype=float)
    except (TypeError, ValueError):
        return None
    ok = pts.ndim == 2 and pts.shape[0] >= 2 and np.all(np.isfinite(pts))
    return pts if ok else None


def altitude_keeps(sc: Scenario, pr: OCPProgramme) -> Callable[[Trajectory], bool]:
    """Whether a start ``(x, y, h)`` keeps every limit as flown (sampled every
    :data:`CHECK_DT`): the horizontal ones on ``(x, y)``, ``|dh/dt| <= V_z``,
    ``|d2h/dt2| <= a_max`` and the heights in ``[min, max]``."""
    alt, limits, veh = sc.altitude, pr.scaling.limits, pr.vehicle
    slack = 1.0 + _START_SLACK

    def keeps(traj: Trajectory) -> bool:
        t = np.linspace(0.0, traj.T, max(2, math.ceil(traj.T / CHECK_DT) + 1))
        p, v, a = flight_derivatives(traj, t)
        fl = veh.flown(v[:, :2], a[:, :2])
        plane = all(e <= _START_SLACK for e in veh.limit_excess(limits, fl).values())
        return bool(
            plane
            and np.all(np.abs(v[:, 2]) <= alt.vz_max * slack)
            and np.all(np.abs(a[:, 2]) <= limits.a_max * slack)
            and np.all((p[:, 2] >= alt.min - 1e-6) & (p[:, 2] <= alt.max + 1e-6))
        )

    return keeps


def altitude_flown_report(
    sc: Scenario, traj: AltitudeOCPTrajectory, limits: Limits
) -> dict[str, Any]:
    """:func:`~trajopt.methods.ocp_flight.flown_report` of the horizontal flight, with the
    vertical verdict's (:func:`~trajopt.motion.altitude_path.vertical_verdict`) excess
    added: ``climb`` relative to ``V_z`` and ``heights`` the overshoot of the range in km
    (as the square's), both counted in the stage's violation."""
    rep = flown_report(traj.plane, limits)
    vert = vertical_verdict(sc, traj, CHECK_DT, LIMIT_RTOL)
    alt = sc.altitude
    rep["excess"]["climb"] = vert["max_vertical_speed"] / alt.vz_max - 1.0
    over = max(alt.min - vert["min_height"], vert["max_height"] - alt.max)
    rep["excess"]["heights"] = over / 1000.0
    rep["max_vertical_speed"] = vert["max_vertical_speed"]
    rep["min_height"], rep["max_height"] = vert["min_height"], vert["max_height"]
    return rep


def kept_start(
    problem: Problem, flight: Trajectory, name: str, reference: float | None,
    best: StageResult | None, stats: dict[str, Any],
) -> dict[str, Any] | None:  # fmt: skip
    """The run's answer when its best stage ends below the start ``flight`` (or nothing
    usable came out) and the start keeps every limit (``reference``, its exact continuous
    metric, is then set): the start itself, status ``feasible``
    (:func:`~trajopt.methods.continuation.keep_start`); else None. ``stats["kept_start"]``
    says which."""
    at_steps = flight.sample(np.linspace(0.0, problem.T, problem.n_steps + 1))
    kept = keep_start(Start(name, at_steps, reference), best, "the altitude OCP")
    stats["kept_start"] = kept is not None
    if kept is None:
        return None
    status, raw, waypoints, message = kept
    stats.update(objective_continuous_exact=reference, gain_over_start=0.0,
                 within_limits=kinematics(problem.scenario, flight).within)  # fmt: skip
    return dict(status=status, waypoints=waypoints, raw_status=raw, message=message,
                stats=stats, trajectory=flight)  # fmt: skip
