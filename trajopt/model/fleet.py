"""Several UAVs serving one network: the fleet a scenario describes (docs/model.md, *Several
UAVs*).

A scenario holds one UAV in its ``start``, ``destination`` and ``v_max`` fields (the paper's
mission), or a fleet of ``U >= 2`` in ``uavs``, each UAV with its own start, destination and,
optionally, its own ``v_max`` (else the scenario's), all at ``h_uav``, at least
``separation`` metres apart (horizontally) at every instant as flown.

- A ``uavs`` list of one UAV *is* the one-UAV form: the scenario keeps that UAV in ``start``,
  ``destination`` and ``v_max`` and an empty ``uavs``, so it equals (and computes exactly as)
  the scenario that gave them directly.
- With ``U >= 2``, ``start`` and ``destination`` are not used: they must be left at their
  defaults (or repeat UAV 0's), and a scenario file writes ``uavs`` instead of them.

:class:`Fleet` is the view every fleet-aware module reads (:func:`fleet_of`): the starts,
destinations and speed limits as arrays, and each UAV as a one-UAV scenario of its own
(:meth:`Fleet.member`), whose grid, kinematics and ``T_min`` are those of that UAV alone.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import ScenarioError

if TYPE_CHECKING:
    from trajopt.model.scenario import Scenario

__all__ = [
    "DEFAULT_SEPARATION",
    "MAX_UAVS",
    "SEPARATION_RANGE",
    "UAV",
    "UAV_KEYS",
    "Fleet",
    "check_fleet",
    "fleet_dict",
    "fleet_ends",
    "fleet_of",
]

#: Most UAVs a scenario may hold (the joint DP takes two; the bound keeps a file's request
#: sane before any method looks at it).
MAX_UAVS = 16
#: Least horizontal distance between any two UAVs at every instant [m], by default.
DEFAULT_SEPARATION = 50.0
#: The allowed range of ``separation`` [m], both ends included (0: the UAVs may meet).
SEPARATION_RANGE = (0.0, 10_000.0)
#: The keys of one entry of ``uavs``.
UAV_KEYS = ("start", "destination", "v_max")

#: ``(name, value) -> (x, y)``: the scenario's own check of one ``[x, y]`` pair (it raises
#: :class:`ScenarioError` naming ``name``).
PointCheck = Callable[[str, Any], tuple[float, float]]


@dataclass(frozen=True)
class UAV:
    """One UAV of a fleet.

    Parameters
    ----------
    start, destination : (x, y) [m]
        Where it starts and where it must be at ``T``, in the flight square.
    v_max : float [m/s] or None
        Its own speed limit; None: the scenario's ``v_max``.
    """

    start: tuple[float, float]
    destination: tuple[float, float]
    v_max: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """``{"start", "destination"[, "v_max"]}``, the entry of a scenario file."""
        out: dict[str, Any] = {"start": list(self.start), "destination": list(self.destination)}
        if self.v_max is not None:
            out["v_max"] = self.v_max
        return out


def _is_number(x: Any) -> bool:
    return isinstance(x, int | float | np.integer | np.floating) and not isinstance(
        x, bool | np.bool_
    )


def _number(name: str, value: Any, lo: float, hi: float, *, closed: bool, unit: str) -> float:
    """``value`` as a float in ``[lo, hi]`` (``closed``) or ``(lo, hi]``, or a
    :class:`ScenarioError` naming ``name`` and the range."""
    v = math.nan
    if _is_number(value):
        try:
            v = float(value)
        except OverflowError:  # an integer beyond any float
            v = math.inf
    if math.isfinite(v) and (lo <= v if closed else lo < v) and v <= hi:
        return v
    bracket = "[" if closed else "("
    raise ScenarioError(
        f"{name} must be a finite number in {bracket}{lo:g}, {hi:g}] {unit}; got {value!r}"
    )


def _uav(i: int, entry: Any, point: PointCheck, v_bounds: tuple[float, float]) -> UAV:
    """One entry of ``uavs`` checked: a :class:`UAV` or a mapping of :data:`UAV_KEYS`."""
    name = f"uavs[{i}]"
    if isinstance(entry, UAV):
        entry = {"start": entry.start, "destination": entry.destination, "v_max": entry.v_max}
    if not isinstance(entry, Mapping):
        raise ScenarioError(
            f"{name} must be an object with keys start, destination (and optionally v_max); "
            f"got {type(entry).__name__}"
        )
    unknown = sorted(str(k) for k in set(entry) - set(UAV_KEYS))
    if unknown:
        raise ScenarioError(
            f"{name} has unknown key(s) {', '.join(map(repr, unknown))}; valid: "
            f"{', '.join(UAV_KEYS)}"
        )
    missing = [k for k in ("start", "destination") if k not in entry]
    v = entry.get("v_max")
    if missing:
        raise ScenarioError(f"{name} is missing the key(s) {', '.join(missing)}")
    return UAV(
        point(f"{name}.start", entry["start"]),
        point(f"{name}.destination", entry["destination"]),
        None if v is None else _number(f"{name}.v_max", v, *v_bounds, closed=False, unit="m/s"),
    )


def _check_apart(uavs: tuple[UAV, ...], separation: float) -> None:
    """Refuse two UAVs closer than ``separation`` at the start or at the destination: no
    trajectory of theirs keeps it."""
    for end in ("start", "destination"):
        pts = np.array([getattr(u, end) for u in uavs])
        gap = np.hypot(*(pts[:, None, :] - pts[None, :, :]).transpose(2, 0, 1))
        gap[np.diag_indices(len(uavs))] = np.inf
        i, j = np.unravel_index(int(np.argmin(gap)), gap.shape)
        if gap[i, j] < separation:
            a, b = sorted((int(i), int(j)))
            raise ScenarioError(
                f"uavs[{b}].{end} is {gap[i, j]:.6g} m from uavs[{a}].{end}; it must be at "
                f"least separation = {separation:g} m (no flight keeps the separation otherwise)"
            )


def check_fleet(
    uavs: Any,
    separation: Any,
    one_uav: tuple[tuple[float, float], tuple[float, float]],
    default: tuple[tuple[float, float], tuple[float, float]],
    *,
    point: PointCheck,
    v_bounds: tuple[float, float],
) -> tuple[tuple[UAV, ...], float, UAV | None]:
    """The fleet of a scenario's ``uavs`` and ``separation`` fields, checked.

    Parameters
    ----------
    uavs
        A sequence of :class:`UAV` or of mappings ``{"start", "destination"[, "v_max"]}``
        (empty: the one-UAV form).
    separation
        The least distance [m] between two UAVs, in :data:`SEPARATION_RANGE`.
    one_uav, default
        The scenario's ``(start, destination)`` and their defaults: with ``uavs`` given, the
        scenario's must be the defaults or UAV 0's.
    point
        The scenario's check of one ``[x, y]`` pair in the flight square.
    v_bounds
        The range ``(lo, hi]`` of a speed limit [m/s] (the scenario's ``v_max``'s).

    Returns
    -------
    uavs : tuple of UAV
        ``()`` for one UAV, else the ``U >= 2`` UAVs.
    separation : float [m]
    alone : UAV or None
        The UAV of a one-entry ``uavs``, for the scenario to hold in its one-UAV fields.

    Raises
    ------
    ScenarioError
        Naming the entry and field (``uavs[1].start``) and the allowed range.
    """
    sep = _number("separation", separation, *SEPARATION_RANGE, closed=True, unit="m")
    if isinstance(uavs, str | bytes | Mapping) or not isinstance(uavs, list | tuple):
        raise ScenarioError(
            f"uavs must be a list of 1 to {MAX_UAVS} objects {{start, destination[, v_max]}}; "
            f"got {type(uavs).__name__}"
        )
    if len(uavs) > MAX_UAVS:
        raise ScenarioError(f"uavs must hold 1 to {MAX_UAVS} UAVs; got {len(uavs)}")
    fleet = tuple(_uav(i, e, point, v_bounds) for i, e in enumerate(uavs))
    if not fleet:
        return (), sep, None
    if one_uav not in (default, (fleet[0].start, fleet[0].destination)):
        raise ScenarioError(
            "start and destination are the one-UAV form: with uavs, give each UAV's start and "
            "destination in its entry and leave them out"
        )
    if len(fleet) == 1:
        return (), sep, fleet[0]
    _check_apart(fleet, sep)
    return fleet, sep, None


def fleet_dict(sc: Scenario, out: dict[str, Any]) -> dict[str, Any]:
    """A scenario's ``to_dict`` with its fleet as a file writes it: the one-UAV form without
    ``uavs`` (and without ``separation`` at its default), so that its dict is the one of a
    scenario without these fields; a fleet with ``uavs`` as entries and without the unused
    ``start`` and ``destination``."""
    if not sc.uavs:
        out.pop("uavs")
        if sc.separation == DEFAULT_SEPARATION:
            out.pop("separation")
        return out
    out["uavs"] = [u.to_dict() for u in sc.uavs]
    out.pop("start")
    out.pop("destination")
    return out


@dataclass(frozen=True, eq=False)
class Fleet:
    """The UAVs of one scenario as arrays (one UAV in the one-UAV form).

    Attributes
    ----------
    starts, destinations : (U, 2) [m]
    v_max : (U,) [m/s]
        Each UAV's own limit, else the scenario's.
    separation : float [m]
    """

    starts: NDArray[np.float64]
    destinations: NDArray[np.float64]
    v_max: NDArray[np.float64]
    separation: float

    @property
    def n(self) -> int:
        """U, the number of UAVs."""
        return int(self.starts.shape[0])

    @property
    def t_min(self) -> float:
        """The shortest mission all of them can fly, ``max_u |d_u - s_u| / v_u`` [s]."""
        d = self.destinations - self.starts
        return float(np.max(np.hypot(d[:, 0], d[:, 1]) / self.v_max))

    def member(self, sc: Scenario, u: int) -> Scenario:
        """UAV ``u`` alone: ``sc`` in the one-UAV form with that UAV's start, destination
        and ``v_max`` (what its grid, its kinematic verdict and its ``T_min`` are of)."""
        return sc.replace(
            uavs=(),
            start=tuple(self.starts[u]),
            destination=tuple(self.destinations[u]),
            v_max=float(self.v_max[u]),
        )


def fleet_of(sc: Scenario) -> Fleet:
    """The fleet of ``sc``: its ``uavs``, or its one UAV."""
    if sc.uavs:
        starts = [u.start for u in sc.uavs]
        dests = [u.destination for u in sc.uavs]
        v = [sc.v_max if u.v_max is None else u.v_max for u in sc.uavs]
    else:
        starts, dests, v = [sc.start], [sc.destination], [sc.v_max]
    arrays = [np.array(a, dtype=float) for a in (starts, dests, v)]
    for a in arrays:
        a.setflags(write=False)
    return Fleet(*arrays, sc.separation)


def fleet_ends(sc: Scenario) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Every UAV's start and destination, ``(U, 2)`` [m], or ``(U, 3)`` at ``h_uav`` when the
    height is a decision (``sc.altitude``)."""
    fleet = fleet_of(sc)
    if sc.altitude is None:
        return fleet.starts, fleet.destinations
    h = np.full((fleet.n, 1), sc.h_uav)
    return np.hstack([fleet.starts, h]), np.hstack([fleet.destinations, h])
