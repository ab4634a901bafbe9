"""Trajectories that can be sampled at any time.

A trajectory is the UAV's horizontal position ``r(t)``, ``0 <= t <= T``, or its position
``(x, y, h)`` when the height is a decision (``Scenario.altitude``). Arrays are time-major:
``waypoints: (N+1, 2) [m]`` (``(N+1, 3)``) at ``t_i = i T / N``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, Self, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import TrajoptError

__all__ = ["PiecewiseLinear", "TimedPoints", "Trajectory", "check_sample_dt", "check_waypoints"]


def check_sample_dt(sample_dt: float) -> float:
    """Validate a sampling period [s]; :class:`TrajoptError` unless positive and finite."""
    if (
        isinstance(sample_dt, bool)
        or not isinstance(sample_dt, int | float | np.number)
        or not (math.isfinite(sample_dt) and sample_dt > 0)
    ):
        raise TrajoptError(
            f"sample_dt must be a positive finite number of seconds; got {sample_dt!r}"
        )
    return float(sample_dt)


def check_waypoints(points: ArrayLike, T: float) -> tuple[NDArray[np.float64], float]:
    """Validate waypoints ``(N+1, 2)`` [m] (``(N+1, 3)`` with the height, ``(x, y, h)``) and
    a duration ``T`` [s]; return read-only copies.

    Raises
    ------
    TrajoptError
        If the shape is not ``(N+1, 2)`` with ``N >= 1``, a coordinate is not finite, or
        ``T`` is not a positive finite number.
    """
    try:
        pts = np.array(points, dtype=float)
    except (TypeError, ValueError):
        raise TrajoptError("waypoints must be an (N+1, 2) array of numbers [m]") from None
    if pts.ndim != 2 or pts.shape[1] not in (2, 3) or pts.shape[0] < 2:
        raise TrajoptError(
            f"waypoints must have shape (N+1, 2) with N >= 1 (or (N+1, 3), (x, y, h), with "
            f"altitude); got {pts.shape}"
        )
    if not np.all(np.isfinite(pts)):
        raise TrajoptError("waypoints must be finite numbers [m]")
    if (
        isinstance(T, bool)
        or not isinstance(T, int | float | np.number)
        or not (math.isfinite(T) and T > 0)
    ):
        raise TrajoptError(f"T must be a positive finite number of seconds; got {T!r}")
    pts.setflags(write=False)
    return pts, float(T)


@runtime_checkable
class Trajectory(Protocol):
    """What the evaluation needs of a trajectory.

    Attributes
    ----------
    T : float [s]
        Duration.
    waypoints : (N+1, 2) [m]
        Positions at ``t_i = i T / N``; interval ``i`` is spent at ``waypoints[i]``
        for the discrete metric.
    """

    T: float

    @property
    def waypoints(self) -> NDArray[np.float64]: ...

    def sample(self, t: ArrayLike) -> NDArray[np.float64]:
        """Positions ``(len(t), 2)`` [m] at times ``t`` [s] in ``[0, T]``."""
        ...


class TimedPoints:
    """What flights of straight segments between timed waypoints share (one UAV's
    :class:`PiecewiseLinear`, a fleet's :class:`~trajopt.motion.fleet_path.FleetPath`):
    ``points`` at ``t_i = i T / N``, their file form and their clock."""

    points: NDArray[np.float64]
    T: float
    #: Its ``"type"`` in :meth:`to_dict`.
    type: ClassVar[str]

    def __reduce__(self) -> tuple[Any, ...]:
        # through the constructor: the copy's points are read-only too
        return type(self), (self.points, self.T)

    def to_dict(self) -> dict[str, Any]:
        """``{"type", "T", "points"}``: what :meth:`from_dict` rebuilds it from exactly (the
        floats' ``repr`` in JSON reads back bit for bit)."""
        return {"type": self.type, "T": self.T, "points": self.points.tolist()}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Self:
        """The trajectory :meth:`to_dict` wrote."""
        return cls(data["points"], data["T"])  # type: ignore[call-arg]

    @property
    def waypoints(self) -> NDArray[np.float64]:
        """The points, ``(N+1, ...)`` [m]."""
        return self.points

    @property
    def n_steps(self) -> int:
        """N."""
        return self.points.shape[0] - 1

    @property
    def times(self) -> NDArray[np.float64]:
        """``t_i = i T / N``, ``(N+1,)`` [s]."""
        return np.linspace(0.0, self.T, self.n_steps + 1)


@dataclass(frozen=True, eq=False)
class PiecewiseLinear(TimedPoints):
    """The trajectory as flown between waypoints: straight segments at constant speed.

    Parameters
    ----------
    points : (N+1, 2) [m]
        Waypoints at ``t_i = i T / N``.
    T : float [s]
        Duration.
    """

    points: NDArray[np.float64]
    T: float

    type: ClassVar[str] = "piecewise_linear"

    def __post_init__(self) -> None:
        pts, T = check_waypoints(self.points, self.T)
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "T", T)

    def sample(self, t: ArrayLike) -> NDArray[np.float64]:
        """Linear interpolation between waypoints at times ``t`` [s] (clipped to ``[0, T]``)."""
        tt = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.T)
        s = tt / self.T * self.n_steps
        i = np.minimum(np.floor(s).astype(int), self.n_steps - 1)
        w = (s - i)[:, None]
        return (1.0 - w) * self.points[i] + w * self.points[i + 1]

    def velocity(self, t: ArrayLike) -> NDArray[np.float64]:
        """Velocity ``(len(t), 2)`` [m/s] of the segment containing ``t``.

        At a waypoint ``t_i`` (``i >= 1``) it is the velocity of the segment ending there.
        """
        tt = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.T)
        s = tt / self.T * self.n_steps
        i = np.clip(np.ceil(s).astype(int) - 1, 0, self.n_steps - 1)
        return (self.points[i + 1] - self.points[i]) * (self.n_steps / self.T)
