"""Several UAVs flown together: each straight between its waypoints, all on one clock.

Arrays are time-major with the UAV second: ``waypoints (N+1, U, 2)`` [m] at ``t_i = i T / N``,
``sample(t) (len(t), U, 2)`` (``(..., U, 3)``, each UAV ``(x, y, h)``, with the height a
decision). UAV ``u`` alone is :meth:`FleetPath.member`, a
:class:`~trajopt.motion.trajectory.PiecewiseLinear` whose samples are the fleet's, bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import TrajoptError
from trajopt.motion.trajectory import PiecewiseLinear, TimedPoints, Trajectory, check_waypoints

__all__ = ["FleetPath", "check_fleet_waypoints", "check_flown", "flown"]


def check_fleet_waypoints(points: ArrayLike, T: float) -> tuple[NDArray[np.float64], float]:
    """Validate fleet waypoints ``(N+1, U, 2)`` or ``(N+1, U, 3)`` [m] and ``T`` [s]; return
    read-only copies.

    Raises
    ------
    TrajoptError
        If the shape is not ``(N+1, U, 2)`` (``(N+1, U, 3)``) with ``N >= 1`` and ``U >= 1``,
        a coordinate is not finite, or ``T`` is not a positive finite number.
    """
    try:
        pts = np.array(points, dtype=float)
    except (TypeError, ValueError):
        raise TrajoptError("fleet waypoints must be an (N+1, U, 2) array of numbers [m]") from None
    if pts.ndim != 3 or pts.shape[2] not in (2, 3) or pts.shape[0] < 2 or pts.shape[1] < 1:
        raise TrajoptError(
            "fleet waypoints must have shape (N+1, U, 2), or (N+1, U, 3) with altitude, with "
            f"N >= 1; got {pts.shape}"
        )
    _, T = check_waypoints(pts.reshape(-1, pts.shape[2]), T)  # finiteness and T, as for one
    pts.setflags(write=False)
    return pts, T


@dataclass(frozen=True, eq=False)
class FleetPath(TimedPoints):
    """Several UAVs, each flying straight segments at constant speed between its waypoints.

    Parameters
    ----------
    points : (N+1, U, D) [m]
        Waypoints at ``t_i = i T / N``; ``points[:, u]`` is UAV ``u``'s (``D = 3``,
        ``(x, y, h)``, with altitude).
    T : float [s]
        Duration, common to every UAV.
    """

    points: NDArray[np.float64]
    T: float

    type: ClassVar[str] = "fleet_piecewise_linear"

    def __post_init__(self) -> None:
        pts, T = check_fleet_waypoints(self.points, self.T)
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "T", T)

    @property
    def n_uavs(self) -> int:
        """U."""
        return self.points.shape[1]

    @cached_property
    def members(self) -> tuple[PiecewiseLinear, ...]:
        """Each UAV's flight alone."""
        return tuple(PiecewiseLinear(self.points[:, u], self.T) for u in range(self.n_uavs))

    def member(self, u: int) -> PiecewiseLinear:
        """UAV ``u``'s flight alone."""
        return self.members[u]

    def sample(self, t: ArrayLike) -> NDArray[np.float64]:
        """Positions ``(len(t), U, D)`` [m] at times ``t`` [s] (clipped to ``[0, T]``)."""
        return np.stack([m.sample(t) for m in self.members], axis=1)

    def velocity(self, t: ArrayLike) -> NDArray[np.float64]:
        """Velocities ``(len(t), U, D)`` [m/s] of the segments containing ``t`` (at a waypoint,
        the segment ending there)."""
        return np.stack([m.velocity(t) for m in self.members], axis=1)


def flown(points: ArrayLike, T: float) -> Trajectory:
    """Waypoints flown straight: :class:`PiecewiseLinear` for one UAV's ``(N+1, 2)``,
    :class:`FleetPath` for a fleet's ``(N+1, U, D)``."""
    if np.ndim(points) == 3:
        return FleetPath(np.asarray(points, dtype=float), T)
    return PiecewiseLinear(points, T)


def check_flown(points: ArrayLike, T: float) -> tuple[NDArray[np.float64], float]:
    """Validate one UAV's waypoints ``(N+1, 2)`` or a fleet's ``(N+1, U, 2)``, by their rank
    (:func:`~trajopt.motion.trajectory.check_waypoints`, :func:`check_fleet_waypoints`)."""
    try:
        rank = np.ndim(points)
    except ValueError:  # ragged: let the one-UAV check name it
        rank = 2
    return (check_fleet_waypoints if rank == 3 else check_waypoints)(points, T)
