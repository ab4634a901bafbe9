r"""The flights of the ``"ocp"`` method besides its solutions: where a run starts and how a
flight is checked against the limits.

A warm start (:func:`start_trajectory`: the DP's or the waypoint NLP's Bezier curve, the
straight line, or any trajectory), drawn towards the straight line just enough to keep the
limits (:func:`into_limits`) and read off as the transcription's node states and controls
(:func:`start_point`); the exact continuous metric of a flight (:func:`continuous_metric`);
its speed, acceleration and turn rate sampled every :data:`CHECK_DT` against the limits
(:func:`flown_report`, :func:`flyable`). See ``docs/ocp.md``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import TrajoptError, lookup
from trajopt.formulations.ocp import OCPProgramme
from trajopt.formulations.waypoints import line_waypoints
from trajopt.methods.dp_start import dp_start
from trajopt.motion.bezier import BezierTrajectory
from trajopt.motion.kinematics import LIMIT_KEYS, LIMITS_RTOL, LIMITS_SAMPLE_DT, flight_samples
from trajopt.motion.ocp_trajectory import OCPTrajectory
from trajopt.motion.trajectory import PiecewiseLinear, Trajectory
from trajopt.motion.vehicles import Limits
from trajopt.problem.constraints import MinRate
from trajopt.problem.evaluate import evaluate
from trajopt.problem.problem import Problem
from trajopt.result import Result

__all__ = [
    "CHECK_DT",
    "LIMIT_RTOL",
    "WARM_STARTS",
    "BlendedTrajectory",
    "clip_controls",
    "continuous_metric",
    "flight_derivatives",
    "flown_report",
    "flyable",
    "into_limits",
    "square_overshoot",
    "start_point",
    "start_trajectory",
]

#: Sampling period [s] of the check of the limits as flown after every solve: the verdict's.
CHECK_DT = LIMITS_SAMPLE_DT
#: Relative excess over a limit as flown still counted as within: the verdict's.
LIMIT_RTOL = LIMITS_RTOL
#: Names of the warm starts (besides a Trajectory, a Result or an (M, 2) array).
WARM_STARTS: tuple[str, ...] = ("dp", "ipopt", "line")
#: Why a problem with capacity floors starts from the straight line (``stats["start_because"]``).
#: The DP cannot hold floors. On the paper network (UEs 80 and 23 at 0.04 bps/Hz) the OCP
#: ended at J_cont = -3217 in 7.5 s from the line, -3281 in 18.4 s from the waypoint NLP's
#: solution, -3322 from the DP of the floors priced, and from the DP's path without the
#: floors it was locally infeasible at every stage; on four vehicle and transcription
#: pairs of a small network the line's was the best or equal.
FLOORS_START = "the DP cannot hold capacity floors; the OCP starts from the straight line"


# ---------------------------------------------------------------------------- starts
def flight_derivatives(traj: Trajectory, t: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
    """Position, velocity and acceleration ``(M, 2)`` of ``traj`` at ``t`` (analytic where
    the trajectory has them, else central differences on its samples)."""
    eps = 1e-3
    tt = np.clip(t, 0.0, traj.T)
    p = traj.sample(tt)
    if hasattr(traj, "acceleration") and hasattr(traj, "velocity"):
        return p, traj.velocity(tt), traj.acceleration(tt)
    if hasattr(traj, "velocity"):
        v = traj.velocity(tt)
        lo, hi = np.clip(tt - eps, 0, traj.T), np.clip(tt + eps, 0, traj.T)
        a = (traj.velocity(hi) - traj.velocity(lo)) / (hi - lo)[:, None]
        return p, v, a
    lo, hi = np.clip(tt - eps, 0, traj.T), np.clip(tt + eps, 0, traj.T)
    pl, ph = traj.sample(lo), traj.sample(hi)
    v = (ph - pl) / (hi - lo)[:, None]
    a = (ph - 2 * p + pl) / (0.5 * (hi - lo)[:, None]) ** 2
    return p, v, a


def start_trajectory(problem: Problem, warm_start: Any) -> tuple[Trajectory, str, dict[str, Any]]:
    """The flight a run starts from, its name, and statistics (``dp_value``...; ``start``,
    the start taken, when ``"dp"`` fell back to the fitted grid or the line).

    ``"dp"``: the DP's waypoints as Bezier control points (within ``V_max``; off the
    paper's grid the fitted grid's, or the line: :func:`~trajopt.methods.dp_start.dp_start`,
    ``stats["start"]`` says which; with side constraints, the DP of the problem as posed;
    with capacity floors, which the DP cannot hold, :func:`floors_start`);
    ``"ipopt"``: the same of the waypoint NLP's solution; ``"line"``: the straight line at
    constant speed; a :class:`~trajopt.motion.trajectory.Trajectory` or a
    :class:`~trajopt.result.Result` (its trajectory); an ``(M, 2)`` array: positions at
    ``M`` equally spaced times over ``[0, T]``, flown straight between them.
    """
    sc, T = problem.scenario, problem.T
    if isinstance(warm_start, str):
        name = lookup({k: k for k in WARM_STARTS}, warm_start, "warm_start")
        if name == "dp" and any(isinstance(c, MinRate) for c in problem.constraints):
            return floors_start(problem)
        if name == "dp":
            wp, _, stats = dp_start(problem)
            if stats["start"] == "line":
                return PiecewiseLinear(wp, T), name, stats
            return BezierTrajectory(wp, T), name, stats
        if name == "ipopt":
            sol, stats = _waypoint_nlp(problem)
            if sol.waypoints is None:
                raise TrajoptError(f"warm_start='ipopt': the waypoint NLP failed ({sol.status})")
            return BezierTrajectory(sol.waypoints, T), name, stats
        return PiecewiseLinear(line_waypoints(sc, problem.n_steps), T), name, {}
    if isinstance(warm_start, Result):
        if warm_start.trajectory is None:
            raise TrajoptError("warm_start: the Result given has no trajectory")
        warm_start = warm_start.trajectory
    if isinstance(warm_start, Trajectory):
        if abs(warm_start.T - T) > 1e-9 * T:
            raise TrajoptError(
                f"warm_start: the trajectory lasts {warm_start.T:g} s, not T = {T:g} s"
            )
        return warm_start, "trajectory", {}
    try:
        pts = np.asarray(warm_start, dtype=float)
    except (TypeError, ValueError):
        pts = np.zeros((0,))
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 2 or not np.all(np.isfinite(pts)):
        raise TrajoptError(
            "warm_start must be 'dp', 'ipopt', 'line', a Trajectory, a Result or an (M, 2) "
            f"array of finite positions [m] with M >= 2; got {warm_start!r:.80}"
        )
    return PiecewiseLinear(pts, T), "positions", {}


def _waypoint_nlp(problem: Problem) -> tuple[Any, dict[str, Any]]:
    """The waypoint NLP's solution of ``problem`` and what it took."""
    from trajopt.methods.nlp import run_ipopt

    t0 = time.perf_counter()
    sol = run_ipopt(problem)
    return sol, {"ipopt_status": str(sol.status), "ipopt_time_s": time.perf_counter() - t0}


def floors_start(problem: Problem) -> tuple[Trajectory, str, dict[str, Any]]:
    """The ``"dp"`` start of a problem with capacity floors: the straight line at constant
    speed (:data:`FLOORS_START` says why; ``stats["start"]`` is ``"line"``)."""
    line = PiecewiseLinear(line_waypoints(problem.scenario, problem.n_steps), problem.T)
    return line, "dp", {"start": "line", "start_because": FLOORS_START}


@dataclass(frozen=True, eq=False)
class _AtSteps:
    """A trajectory whose ``waypoints`` are its positions at ``t_i = i delta`` (the discrete
    and continuous metrics read ``N`` from them)."""

    base: Trajectory
    n_steps: int

    @property
    def T(self) -> float:
        return self.base.T

    @property
    def waypoints(self) -> NDArray[np.float64]:
        return self.base.sample(np.linspace(0.0, self.T, self.n_steps + 1))

    def sample(self, t: Any) -> NDArray[np.float64]:
        return self.base.sample(t)


def continuous_metric(problem: Problem, traj: Trajectory) -> float:
    """The exact continuous metric of ``traj`` (:func:`trajopt.evaluate`, 1 s samples)."""
    ev = evaluate(problem.scenario, _AtSteps(traj, problem.n_steps), problem.objective_fn,
                  T=problem.T, channel=problem.channel)  # fmt: skip
    return float(ev.objective_continuous)


@dataclass(frozen=True, eq=False)
class BlendedTrajectory:
    """``r(t) = l(t) + lam (b(t) - l(t))``: a trajectory ``b`` drawn towards the straight
    line ``l`` flown at constant speed (``lam = 1``: ``b`` itself). Speeds and
    accelerations are convex combinations of the two, so they shrink with ``lam``."""

    base: Trajectory
    lam: float
    start: NDArray[np.float64]
    end: NDArray[np.float64]

    @property
    def T(self) -> float:
        return self.base.T

    @property
    def waypoints(self) -> NDArray[np.float64]:
        n = self.base.waypoints.shape[0] - 1
        return self.sample(np.linspace(0.0, self.T, n + 1))

    def _line(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        return self.start + (np.clip(t, 0.0, self.T) / self.T)[:, None] * (self.end - self.start)

    def sample(self, t: Any) -> NDArray[np.float64]:
        tt = np.atleast_1d(np.asarray(t, float))
        line = self._line(tt)
        return line + self.lam * (self.base.sample(tt) - line)

    def velocity(self, t: Any) -> NDArray[np.float64]:
        tt = np.atleast_1d(np.asarray(t, float))
        vl = (self.end - self.start) / self.T
        return vl + self.lam * (flight_derivatives(self.base, tt)[1] - vl)

    def acceleration(self, t: Any) -> NDArray[np.float64]:
        return self.lam * flight_derivatives(self.base, np.atleast_1d(np.asarray(t, float)))[2]


def into_limits(
    traj: Trajectory, pr: OCPProgramme, limits: Limits,
    keeps: Callable[[Trajectory], bool] | None = None,
) -> tuple[Trajectory, float]:  # fmt: skip
    """``traj`` drawn towards the straight line just enough to keep every limit as flown
    (bisection on ``lam``; ``lam = 1`` when it keeps them already): by :func:`flyable`, or
    ``keeps`` (a flight ``(x, y, h)``'s, drawn towards the line at ``h_uav``)."""
    if keeps is None:
        keeps = lambda tr: flyable(tr, pr, limits)  # noqa: E731
    if keeps(traj):
        return traj, 1.0
    sc = pr.scenario
    s, e = np.asarray(sc.start, float), np.asarray(sc.destination, float)
    if np.asarray(traj.sample(np.zeros(1))).shape[1] == 3:
        s, e = np.append(s, sc.h_uav), np.append(e, sc.h_uav)
    lo, hi = 0.0, 1.0
    for _ in range(14):
        mid = 0.5 * (lo + hi)
        if keeps(BlendedTrajectory(traj, mid, s, e)):
            lo = mid
        else:
            hi = mid
    return BlendedTrajectory(traj, lo, s, e), lo


def start_point(
    pr: OCPProgramme, traj: Trajectory
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64] | None]:
    """Node states, controls (and midpoint controls) of ``pr`` read off ``traj``."""
    veh, h, n = pr.vehicle, pr.h, pr.n
    t = np.arange(n + 1) * h
    p, v, a = flight_derivatives(traj, t)
    states = veh.state_from(p, v)
    if pr.kind == "multiple-shooting":
        tm = (np.arange(n) + 0.5) * h
        _, vm, am = flight_derivatives(traj, tm)
        if veh.name == "double-integrator":
            controls = np.diff(v, axis=0) / h  # closes the velocity gaps exactly
        else:
            controls = veh.control_from(vm, am)
        return states, controls, None
    controls = veh.control_from(v, a)
    mid = None
    if pr.ix_mid is not None:
        _, vm, am = flight_derivatives(traj, (np.arange(n) + 0.5) * h)
        mid = veh.control_from(vm, am)
    return states, controls, mid


def clip_controls(pr: OCPProgramme, u: NDArray[np.float64] | None) -> Any:
    """Controls scaled into their limits (a start outside them is brought inside)."""
    if u is None:
        return None
    lim = pr.scaling.limits
    out = np.array(u, float)
    if pr.vehicle.name == "double-integrator":
        norm = np.linalg.norm(out, axis=1, keepdims=True)
        out *= np.minimum(1.0, lim.a_max / np.maximum(norm, 1e-12))
    else:
        out[:, 0] = np.clip(out[:, 0], -lim.a_max, lim.a_max)
        out[:, 1] = np.clip(out[:, 1], -lim.omega_max, lim.omega_max)
    return out


# ---------------------------------------------------------------------------- checks
def flown_report(
    traj: OCPTrajectory, limits: Limits, sample_dt: float = CHECK_DT
) -> dict[str, Any]:
    """The verdict's samples of the flight (:func:`trajopt.motion.kinematics.flight_samples`):
    the maxima of speed, acceleration and turn rate, their relative excess over the limits
    overall (``excess``) and per interval (``interval_excess``, ``(3, n)``: what the method
    tightens), and the positions sampled."""
    fs = flight_samples(traj, sample_dt=sample_dt)
    caps = np.array([limits.v_max, limits.a_max, limits.omega_max])
    k = traj.interval_of(fs.t)
    per = np.full((3, traj.n_intervals), -1.0)
    for i, q in enumerate((fs.speed, fs.accel, fs.turn)):
        np.maximum.at(per[i], k, q / caps[i] - 1.0)
    return {
        "sample_dt": sample_dt,
        "max_speed": float(fs.speed.max()),
        "max_accel": float(fs.accel.max()),
        "max_turn_rate_deg_s": float(np.degrees(fs.turn.max())),
        "excess": {key: float(per[i].max()) for i, key in enumerate(LIMIT_KEYS)},
        "interval_excess": per,
        "positions": fs.positions,
    }


def square_overshoot(pr: OCPProgramme, pos: NDArray[np.float64]) -> float:
    lo, hi = pr.scenario.flight_square
    return float(max(lo - pos.min(), pos.max() - hi, 0.0))


def flyable(traj: Trajectory, pr: OCPProgramme, limits: Limits) -> bool:
    """Whether a start keeps the vehicle's limits as flown (sampled every ``CHECK_DT``)."""
    t = np.linspace(0.0, traj.T, max(2, math.ceil(traj.T / CHECK_DT) + 1))
    _, v, a = flight_derivatives(traj, t)
    veh = pr.vehicle
    fl = veh.flown(v, a)
    if veh.name == "unicycle":
        u = veh.control_from(v, a)
        fl = {"speed": fl["speed"], "accel": np.abs(u[:, 0]), "turn": np.abs(u[:, 1])}
    return all(e <= 1e-6 for e in veh.limit_excess(limits, fl).values())
