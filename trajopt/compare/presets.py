"""Named presets: a registered method with its options, the rows that compare and the studies
share (``dp+bezier``, ``ipopt-warm``...)."""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from trajopt.api import solve
from trajopt.methods import METHODS

__all__ = [
    "COMPARE_METHODS",
    "GROUPS",
    "CompareMethod",
    "available_methods",
    "default_methods",
    "fleet_default_methods",
    "fleet_methods",
    "group_of",
]

#: The families of rows, in figure order: the figures draw one panel per family, so that no
#: panel holds more than a few paths (a row of another family falls in ``"other"``).
GROUPS: dict[str, str] = {
    "grid": "grid methods (DP, MIP)",
    "waypoints": "waypoint NLP and SCA",
    "dynamics": "OCP with UAV dynamics",
    "other": "other rows",
}


@dataclass(frozen=True)
class CompareMethod:
    """One row of a comparison: a registry method with its solve options.

    Attributes
    ----------
    name : str
        The record's ``method`` (``"ipopt-warm"``...).
    method : str
        Key of :data:`trajopt.methods.METHODS`.
    options : mapping
        Options passed to :func:`trajopt.solve`.
    description : str
    group : str
        Its family, a key of :data:`GROUPS` (the figures' panels).
    default : bool
        Whether a comparison runs it when no rows are named (:func:`default_methods`); a
        row that is not still runs when named.
    fleet : bool
        Whether it flies a fleet (several UAVs): a fleet's comparison refuses the others.
    fleet_default : bool
        Whether a fleet's comparison runs it when no rows are named
        (:func:`fleet_default_methods`; only a row that flies a fleet).
    """

    name: str
    method: str
    options: Mapping[str, Any] = field(default_factory=dict)
    description: str = ""
    group: str = "other"
    default: bool = True
    fleet: bool = False
    fleet_default: bool = True

    def available(self) -> bool:
        """Whether the method is registered and takes every option of this row."""
        m = METHODS.get(self.method)
        if m is None:
            return False
        return all(k in m.options or k in _solve_params() for k in self.options)


def _solve_params() -> frozenset[str]:
    """Named parameters of :func:`trajopt.solve` itself (solve-level options such as ``smooth``)."""
    params = inspect.signature(solve).parameters.values()
    return frozenset(p.name for p in params if p.kind is not p.VAR_KEYWORD)


#: Every row a comparison can have, in report order; rows whose method is not registered
#: (yet) are left out.
COMPARE_METHODS: dict[str, CompareMethod] = {
    c.name: c
    for c in (
        CompareMethod("dp", "dp", {}, "exact DP on the grid (the reference)", "grid", fleet=True),
        CompareMethod(
            "dp-coordinate",
            "dp-coordinate",
            {},
            "coordinate descent of single-UAV DPs for a fleet (a heuristic; the reference of "
            "three UAVs or more)",
            "grid",
            default=False,
            fleet=True,
        ),
        CompareMethod(
            "dp+bezier", "dp", {"smooth": "bezier"}, "DP smoothed by a Bezier curve", "grid"
        ),
        CompareMethod(
            "ipopt-cold",
            "ipopt",
            {"warm_start": "line"},
            "NLP from the straight line",
            "waypoints",
            fleet=True,
        ),
        CompareMethod(
            "ipopt-warm",
            "ipopt",
            {"warm_start": "dp"},
            "NLP warm-started from the DP",
            "waypoints",
            fleet=True,
        ),
        CompareMethod(
            "ipopt-kinematic",
            "ipopt",
            # 50 iterations per stage stopped it at its cap on 2 of 3 networks; 500 converge
            {"warm_start": "dp", "kinematic": True, "max_iter": 500},
            "NLP warm-started from the DP with acceleration and turn-rate limits",
            "waypoints",
        ),
        CompareMethod("mip", "mip", {}, "MIP on the grid (HiGHS)", "grid"),
        CompareMethod(
            "ocp",
            "ocp",
            {"transcription": "trapezoidal"},
            "OCP with UAV dynamics (double integrator, trapezoidal, h = 2 s) from the DP's "
            "Bezier curve: the limits kept as flown",
            "dynamics",
            fleet=True,
        ),
        CompareMethod(
            "ocp-ms",
            "ocp",
            {"transcription": "multiple-shooting"},
            "OCP by RK4 multiple shooting (double integrator, h = 2 s); not a default row of a "
            "fleet's comparison (the joint OCP takes about half a minute of CPU at two UAVs: the "
            "trapezoidal row flies the fleet's dynamics; name it to run it)",
            "dynamics",
            fleet=True,
            fleet_default=False,
        ),
        CompareMethod(
            "sca",
            "sca",
            {"warm_start": "dp", "model": "second"},
            "successive convexification (SCvx trust regions, CVXPY + CLARABEL) from the DP",
            "waypoints",
            fleet=True,
        ),
        CompareMethod(
            "sca-ocp",
            "sca",
            {"formulation": "ocp", "model": "second"},
            "successive convexification of the double-integrator OCP (trapezoidal, h = 2 s) "
            "from the DP's Bezier curve: the limits kept as flown (not a default row: it takes "
            "more than the other rows together; name it to run it)",
            "dynamics",
            default=False,
        ),
    )
}


def available_methods() -> list[str]:
    """Names of the comparison rows that can run in this installation."""
    return [name for name, c in COMPARE_METHODS.items() if c.available()]


def default_methods() -> list[str]:
    """The rows a comparison runs when none are named: the available ones marked
    ``default``."""
    return [name for name in available_methods() if COMPARE_METHODS[name].default]


def fleet_methods() -> list[str]:
    """The available rows that fly a fleet (a fleet's comparison refuses the others)."""
    return [name for name in available_methods() if COMPARE_METHODS[name].fleet]


def fleet_default_methods() -> list[str]:
    """The rows a fleet's comparison runs when none are named: those that fly a fleet and
    are marked ``fleet_default``."""
    return [name for name in fleet_methods() if COMPARE_METHODS[name].fleet_default]


def group_of(name: str) -> str:
    """The family (a key of :data:`GROUPS`) of row ``name``; ``"other"`` for a name that is
    not a row."""
    row = COMPARE_METHODS.get(name)
    return "other" if row is None or row.group not in GROUPS else row.group
