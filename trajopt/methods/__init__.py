"""The methods layer: a formulation, a solver and a pipeline (continuation, warm starts,
the DP-then-LP start of the MIP) combined into one ``run(problem, **options) -> Solution``.

:data:`METHODS` is the registry :func:`trajopt.solve` looks methods up in; a method's options
are its keyword-only parameters, checked from its signature. Entries name their function as
``"module:function"`` and import it on first use, so that the registry costs nothing to load
and a DP solve never imports CasADi or CVXPY. Adding a method is a module and an entry.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import Any

from trajopt.errors import TrajoptError, lookup
from trajopt.result import Solution

__all__ = ["METHODS", "Method", "get_method"]


@dataclass(frozen=True)
class Method:
    """A named way to solve a :class:`~trajopt.problem.problem.Problem`.

    Parameters
    ----------
    name : str
    target : callable or str
        ``run(problem, **options) -> Solution``, or where to find it as
        ``"package.module:function"`` (imported on first use).
    description : str
    claim : {"none", "grid-optimum", "not-below-start"}
        What the method promises, checked on every entry by the conformance tests:
        ``"grid-optimum"``, a result it calls optimal is the grid's exact optimum;
        ``"not-below-start"``, a result with a solution is never below the preset ``start``
        it began from on ``metric``, or says so (:attr:`Status.BELOW_REFERENCE`).
    start : str or None
        The preset (:data:`trajopt.compare.presets.COMPARE_METHODS`) of its default start.
    metric : str
        The :class:`~trajopt.problem.evaluate.Evaluation` attribute the claim is on.
    """

    name: str
    target: Callable[..., Solution] | str
    description: str
    claim: str = "none"
    start: str | None = None
    metric: str = "objective"

    @cached_property
    def run(self) -> Callable[..., Solution]:
        """The method's function (imported on first use when given by name)."""
        if callable(self.target):
            return self.target
        module, _, attr = self.target.partition(":")
        return getattr(importlib.import_module(module), attr)

    @cached_property
    def options(self) -> tuple[str, ...]:
        """Names of the keyword-only options ``run`` accepts (from its signature)."""
        params = inspect.signature(self.run).parameters.values()
        return tuple(p.name for p in params if p.kind is p.KEYWORD_ONLY)

    def check_options(self, options: dict[str, Any]) -> None:
        """Raise :class:`TrajoptError` naming any option the method does not take."""
        unknown = sorted(set(options) - set(self.options))
        if unknown:
            valid = ", ".join(self.options) or "none"
            raise TrajoptError(
                f"method {self.name!r} takes no option(s) {', '.join(unknown)}; valid: {valid}"
            )


#: Registry of methods, keyed by the name given to ``trajopt.solve(method=...)``.
METHODS: dict[str, Method] = {
    "dp": Method(
        "dp",
        "trajopt.methods.dp:run_dp",
        "exact dynamic programme on the grid (the reference)",
        claim="grid-optimum",
    ),
    "ipopt": Method(
        "ipopt",
        "trajopt.methods.nlp:run_ipopt",
        "continuous NLP under a smoothed rate (CasADi + IPOPT), beta continuation, DP warm start",
        claim="not-below-start",
        start="dp",
    ),
    "ocp": Method(
        "ocp",
        "trajopt.methods.ocp:run_ocp",
        "continuous-time optimal control with UAV dynamics (double integrator or unicycle), "
        "collocation or multiple shooting in CasADi, limits kept as flown",
    ),
    "mip": Method(
        "mip",
        "trajopt.methods.mip:run_mip",
        "mixed-integer arc formulation of the grid (CVXPY + HiGHS): the DP's optimum, plus "
        "QoS, no-fly, path-length and hover budgets and the long-term PF objective",
        claim="grid-optimum",
    ),
    "sca": Method(
        "sca",
        "trajopt.methods.sca:run_sca",
        "successive convexification (SCvx trust regions) of the waypoint problem in CVXPY: "
        "exact cone constraints, linear or NSD-quadratic model of the smoothed objective",
        claim="not-below-start",
        start="dp",
        metric="objective",
    ),
}


def get_method(name: str) -> Method:
    """Look a method up; an unknown name lists the valid ones."""
    return lookup(METHODS, name, "method")
