r"""The verdict on a fleet as flown: the least distance between any two UAVs, and each UAV's
kinematics (docs/model.md, *Several UAVs*).

Two UAVs flying straight at constant speed over one interval of length ``delta`` have the
relative position ``d(tau) = d0 + tau e``, ``e = d1 - d0``, ``tau = (t - t_i) / delta`` in
``[0, 1]`` (``d0``, ``d1`` their offsets at the interval's ends). ``|d(tau)|^2`` is a convex
quadratic in ``tau``, least at ``tau* = -(d0 . e) / |e|^2`` (any ``tau`` when ``e = 0``:
they fly in parallel), so over the interval

.. math::
    \min_{\tau \in [0, 1]} |d_0 + \tau e| = |d_0 + \bar\tau e|, \qquad
    \bar\tau = \operatorname{clip}\left(-\frac{d_0 \cdot e}{|e|^2}, 0, 1\right)
    \quad (\bar\tau = 0 \text{ when } e = 0),

exact: the separation of a fleet of straight segments is judged in closed form, not sampled.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.model.fleet import fleet_of
from trajopt.model.scenario import Scenario
from trajopt.motion.fleet_flight import FleetFlight, sampled_separation
from trajopt.motion.fleet_path import FleetPath
from trajopt.motion.kinematics import Kinematics, kinematics

__all__ = ["SEPARATION_TOL_M", "Separation", "closest_approach", "fleet_kinematics", "separation"]

#: Tolerance [m] of the separation verdict: the float dust of two UAVs exactly ``d_sep``
#: apart (grid nodes and moves are exact multiples of the spacing).
SEPARATION_TOL_M = 1e-6


def closest_approach(
    d0: ArrayLike, d1: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The least distance between two points moving linearly over one interval, and when.

    Parameters
    ----------
    d0, d1 : (..., 2) [m]
        Their relative position at the start and at the end of the interval.

    Returns
    -------
    distance : (...,) [m]
        ``min_{tau in [0, 1]} |d0 + tau (d1 - d0)|`` (the module's closed form).
    tau : (...,)
        Where in the interval it is least, the earliest such ``tau`` (0 when they keep
        their offset).
    """
    d0 = np.asarray(d0, dtype=float)
    e = np.asarray(d1, dtype=float) - d0
    ee = np.einsum("...c,...c->...", e, e)
    de = np.einsum("...c,...c->...", d0, e)
    with np.errstate(divide="ignore", invalid="ignore"):
        tau = np.where(ee > 0.0, np.clip(-de / ee, 0.0, 1.0), 0.0)
    closest = d0 + tau[..., None] * e
    return np.sqrt(np.einsum("...c,...c->...", closest, closest)), tau


@dataclass(frozen=True)
class Separation:
    """The least horizontal distance between any two UAVs of a fleet as flown.

    Attributes
    ----------
    min_distance_m : float [m]
    at_s : float [s]
        When it occurs (the earliest time of the least distance).
    pair : (int, int)
        The two UAVs, lower index first.
    limit_m : float [m]
        The scenario's ``separation``.
    margin_m : float [m]
        ``min_distance_m - limit_m``: negative when violated.
    satisfied : bool
        ``margin_m >= -SEPARATION_TOL_M``.
    """

    min_distance_m: float
    at_s: float
    pair: tuple[int, int]
    limit_m: float
    margin_m: float
    satisfied: bool

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of the fields (``pair`` as a list)."""
        out = asdict(self)
        out["pair"] = list(self.pair)
        return out


def separation(path: FleetPath, limit_m: float) -> Separation:
    """The separation of ``path`` as flown (straight segments: exact, in closed form; a
    :class:`~trajopt.motion.fleet_flight.FleetFlight`'s smooth flights: sampled every
    :data:`~trajopt.motion.fleet_flight.SEPARATION_SAMPLE_DT`), judged against ``limit_m`` [m];
    horizontal, with the height a decision too (each pair's ``(x, y)`` only)."""
    if isinstance(path, FleetFlight):
        least, at, pair = sampled_separation(path)
        return _judged(least, at, pair, limit_m)
    pts = path.points[:, :, :2]  # (N+1, U, 2): the separation is horizontal
    a, b = np.triu_indices(path.n_uavs, k=1)
    rel = pts[:, a] - pts[:, b]  # (N+1, pairs, 2)
    dist, tau = closest_approach(rel[:-1], rel[1:])  # (N, pairs)
    i, p = np.unravel_index(int(np.argmin(dist)), dist.shape)  # first: the earliest interval
    step = path.T / path.n_steps
    return _judged(float(dist[i, p]), float((i + tau[i, p]) * step), (int(a[p]), int(b[p])),
                   limit_m)  # fmt: skip


def _judged(least: float, at: float, pair: tuple[int, int], limit_m: float) -> Separation:
    """The :class:`Separation` of the least distance ``least`` [m] at ``at`` [s]."""
    margin = least - float(limit_m)
    return Separation(
        min_distance_m=least,
        at_s=at,
        pair=pair,
        limit_m=float(limit_m),
        margin_m=margin,
        satisfied=bool(margin >= -SEPARATION_TOL_M),
    )


def fleet_kinematics(scenario: Scenario, path: FleetPath) -> list[Kinematics]:
    """Each UAV's verdict (:func:`~trajopt.motion.kinematics.kinematics`) against its own
    mission: its start, destination and ``v_max`` (:meth:`~trajopt.model.fleet.Fleet.member`);
    with altitude, its climb rate and heights too (the member keeps the scenario's key)."""
    fleet = fleet_of(scenario)
    return [kinematics(fleet.member(scenario, u), path.member(u)) for u in range(path.n_uavs)]
