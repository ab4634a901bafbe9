"""Flights with the height a decision: positions ``(x, y, h)``, the horizontal limits judged on
the projection ``(x, y)`` and the vertical ones on ``h`` (docs/model.md, *Altitude as a
decision*).

:func:`horizontal` is the flight seen from above (what ``v_max``, ``a_max`` and the turn rate
bound, by the rule of :mod:`trajopt.motion.kinematics`); :func:`vertical_verdict` is the rest
of the verdict: the vertical speed ``|dh/dt|`` against ``vz_max``, the heights against
``[min, max]`` and the start and destination heights against ``h_uav``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    from trajopt.model.scenario import Scenario
    from trajopt.motion.trajectory import Trajectory

__all__ = ["Horizontal", "horizontal", "is_3d", "vertical_verdict"]

#: Heights within this of the range [m] count as within it (rounding of sampled flights).
_HEIGHT_TOL_M = 1e-6
#: The start and destination heights within this of ``h_uav`` [m] (as the endpoints').
_ON_HEIGHT_TOL_M = 1e-3


def is_3d(traj: Any) -> bool:
    """Whether ``traj`` flies ``(x, y, h)`` (its samples have three columns)."""
    r = np.asarray(traj.sample(np.zeros(1)))
    return r.ndim == 2 and r.shape[1] == 3


@dataclass(frozen=True, eq=False)
class Horizontal:
    """The projection ``(x, y)`` of a flight ``(x, y, h)``: its samples, and its velocity
    and acceleration where the flight has them, without the height."""

    flight: Any

    @property
    def T(self) -> float:
        return float(self.flight.T)

    @property
    def waypoints(self) -> NDArray[np.float64]:
        return np.asarray(self.flight.waypoints)[:, :2]

    def sample(self, t: ArrayLike) -> NDArray[np.float64]:
        return np.asarray(self.flight.sample(t))[:, :2]

    def __getattr__(self, name: str) -> Any:
        if name in ("velocity", "acceleration"):
            fn = getattr(self.flight, name)
            return lambda t: np.asarray(fn(t))[:, :2]
        if name in ("vehicle", "breakpoints"):
            return getattr(self.flight, name)
        raise AttributeError(name)


def horizontal(traj: Trajectory) -> Horizontal:
    """The flight ``traj`` seen from above (:class:`Horizontal`)."""
    return Horizontal(traj)


def vertical_verdict(
    sc: Scenario, traj: Trajectory, sample_dt: float, rtol: float
) -> dict[str, Any]:
    """The vertical part of the verdict on ``traj`` as flown.

    Samples ``t_j = j T / M``, ``M = ceil(T / sample_dt)``, as the horizontal verdict's: the
    vertical speed of the chords ``|h_{j+1} - h_j| / (T / M)`` (exact on straight segments,
    whose chords within a segment are its speed), or ``|dh/dt|`` where the flight has a
    velocity (the OCP's), also at the samples.

    Returns
    -------
    dict
        ``max_vertical_speed`` [m/s], ``min_height``, ``max_height`` [m], the start and end
        height errors [m], and ``within``: ``climb`` (at most ``vz_max`` times ``1 + rtol``,
        the verdict's rounding slack), ``heights`` (every sample in ``[min, max]`` to
        1e-6 m) and ``endpoint_heights`` (both ends at ``h_uav`` to 1e-3 m).
    """
    alt = sc.altitude
    assert alt is not None
    m = max(1, math.ceil(traj.T / sample_dt - 1e-9))
    t = np.linspace(0.0, traj.T, m + 1)
    h = np.asarray(traj.sample(t))[:, 2]
    vz = np.abs(np.diff(h)) / (traj.T / m)
    velocity = getattr(traj, "velocity", None)
    if velocity is not None and hasattr(traj, "acceleration"):
        vz = np.concatenate([vz, np.abs(np.asarray(velocity(t))[:, 2])])
    max_vz = float(vz.max(initial=0.0))
    start_err, end_err = abs(float(h[0]) - sc.h_uav), abs(float(h[-1]) - sc.h_uav)
    lo, hi = float(h.min()), float(h.max())
    return {
        "max_vertical_speed": max_vz,
        "min_height": lo,
        "max_height": hi,
        "start_height_error_m": start_err,
        "end_height_error_m": end_err,
        "within": {
            "climb": max_vz <= alt.vz_max * (1.0 + rtol),
            "heights": alt.min - _HEIGHT_TOL_M <= lo and hi <= alt.max + _HEIGHT_TOL_M,
            "endpoint_heights": max(start_err, end_err) <= _ON_HEIGHT_TOL_M,
        },
    }
