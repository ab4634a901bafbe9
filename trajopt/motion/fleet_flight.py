r"""A fleet's smooth flight: every UAV's own flight (an OCP's interpolant), all on one clock,
and its separation as flown judged on samples.

:class:`FleetFlight` is a :class:`~trajopt.motion.fleet_path.FleetPath` whose members are
the UAVs' flights rather than straight segments: ``points`` ``(N+1, U, 2)`` are their
positions at ``t_i``, ``sample(t)`` ``(len(t), U, 2)`` their flights. Its separation has no
closed form; :func:`sampled_separation` takes the least distance of every pair over samples
every :data:`SEPARATION_SAMPLE_DT` seconds (the programme that flew it keeps a margin of
about a metre above the limit between its rows: ``docs/ocp.md``, *Several UAVs*).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import TrajoptError
from trajopt.motion.fleet_path import FleetPath
from trajopt.motion.ocp_trajectory import OCPTrajectory

__all__ = ["SEPARATION_SAMPLE_DT", "FleetFlight", "sampled_separation"]

#: Time between the samples [s] of a smooth fleet's separation verdict: two UAVs at
#: ``V_max = 17.7 m/s`` head-on close 0.35 m between two samples, whose chord passes at
#: most ``0.35^2 / (8 d_sep) = 3e-4 m`` nearer than its ends at ``d_sep = 50 m``.
SEPARATION_SAMPLE_DT = 0.01


@dataclass(frozen=True, eq=False)
class FleetFlight(FleetPath):
    """Several UAVs, each on its own smooth flight.

    Parameters
    ----------
    points : (N+1, U, 2) [m]
        The flights' positions at ``t_i = i T / N``.
    T : float [s]
    flights : tuple of OCPTrajectory
        UAV ``u``'s flight is ``flights[u]`` (its ``waypoints`` are ``points[:, u]``).
    """

    flights: tuple[Any, ...] = field(default=())

    type: ClassVar[str] = "fleet_flight"

    def __post_init__(self) -> None:
        super().__post_init__()
        if len(self.flights) != self.points.shape[1]:
            raise TrajoptError(
                f"a fleet flight needs one flight per UAV: {self.points.shape[1]} UAVs, "
                f"{len(self.flights)} flights"
            )
        object.__setattr__(self, "flights", tuple(self.flights))

    def __reduce__(self) -> tuple[Any, ...]:
        return type(self), (self.points, self.T, self.flights)

    @cached_property
    def members(self) -> tuple[Any, ...]:  # type: ignore[override]
        """Each UAV's flight alone."""
        return self.flights

    def to_dict(self) -> dict[str, Any]:
        """``{"type", "T", "points", "flights"}``, each flight its own ``to_dict``."""
        return {**super().to_dict(), "flights": [f.to_dict() for f in self.flights]}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> FleetFlight:
        """The fleet flight :meth:`to_dict` wrote."""
        flights = tuple(OCPTrajectory.from_dict(f) for f in data["flights"])
        return cls(data["points"], data["T"], flights)

    @classmethod
    def of(cls, flights: tuple[Any, ...], T: float) -> FleetFlight:
        """The fleet of ``flights`` (their waypoints stacked UAV-second)."""
        points = np.stack([np.asarray(f.waypoints, float) for f in flights], axis=1)
        return cls(points, T, tuple(flights))


def sampled_separation(
    flight: FleetPath, sample_dt: float = SEPARATION_SAMPLE_DT
) -> tuple[float, float, tuple[int, int]]:
    """The least distance [m] between any two UAVs of ``flight`` over samples every
    ``sample_dt`` seconds (and ``T``), when [s] (the earliest such sample) and which two."""
    n = max(1, math.ceil(flight.T / sample_dt - 1e-9))
    t = np.linspace(0.0, flight.T, n + 1)
    pos: NDArray[np.float64] = np.asarray(flight.sample(t), float)
    a, b = np.triu_indices(flight.n_uavs, k=1)
    rel = pos[:, a] - pos[:, b]
    dist = np.hypot(rel[..., 0], rel[..., 1])  # (samples, pairs)
    i, p = np.unravel_index(int(np.argmin(dist)), dist.shape)
    return float(dist[i, p]), float(t[i]), (int(a[p]), int(b[p]))
