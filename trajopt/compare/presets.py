"""Named presets: a registered method with its options, the rows that compare and the studies
share (``dp+bezier``, ``ipopt-warm``...)."""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from trajopt.api import solve
from trajopt.methods import METHODS

__all__ = ["COMPARE_METHODS", "CompareMethod", "available_methods"]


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
    """

    name: str
    method: str
    options: Mapping[str, Any] = field(default_factory=dict)
    description: str = ""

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
        CompareMethod("dp", "dp", {}, "exact DP on the grid (the reference)"),
        CompareMethod("dp+bezier", "dp", {"smooth": "bezier"}, "DP smoothed by a Bezier curve"),
        CompareMethod("ipopt-cold", "ipopt", {"warm_start": "line"}, "NLP from the straight line"),
        CompareMethod("ipopt-warm", "ipopt", {"warm_start": "dp"}, "NLP warm-started from the DP"),
        CompareMethod(
            "ipopt-kinematic",
            "ipopt",
            # 50 iterations per stage stopped it at its cap on 2 of 3 networks; 500 converge
            {"warm_start": "dp", "kinematic": True, "max_iter": 500},
            "NLP warm-started from the DP with acceleration and turn-rate limits",
        ),
        CompareMethod("mip", "mip", {}, "MIP on the grid (HiGHS)"),
        CompareMethod(
            "ocp",
            "ocp",
            {"transcription": "trapezoidal"},
            "OCP with UAV dynamics (double integrator, trapezoidal, h = 2 s) from the DP's "
            "Bezier curve: the limits kept as flown",
        ),
        CompareMethod(
            "ocp-ms",
            "ocp",
            {"transcription": "multiple-shooting"},
            "OCP by RK4 multiple shooting (double integrator, h = 2 s)",
        ),
        CompareMethod(
            "sca",
            "sca",
            {"warm_start": "dp", "model": "second"},
            "successive convexification (SCvx trust regions, CVXPY + CLARABEL) from the DP",
        ),
        CompareMethod(
            "sca-ocp",
            "sca",
            {"formulation": "ocp", "model": "second"},
            "successive convexification of the double-integrator OCP (trapezoidal, h = 2 s) "
            "from the DP's Bezier curve: the limits kept as flown",
        ),
    )
}


def available_methods() -> list[str]:
    """Names of the comparison rows that can run in this installation."""
    return [name for name, c in COMPARE_METHODS.items() if c.available()]
