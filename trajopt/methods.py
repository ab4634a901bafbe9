"""The registry of methods: which formulation is solved by which backend.

A method is a callable ``run(problem, **options) -> Solution``; its keyword-only
parameters are its options. :func:`trajopt.solve` looks the method up in
:data:`METHODS`, checks the options against the signature, runs it, and
evaluates the waypoints exactly. Adding a method is adding one entry.
"""

from __future__ import annotations

import inspect
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from trajopt.errors import TrajoptError, lookup
from trajopt.formulations.grid import GridProblem
from trajopt.formulations.mip import run_mip
from trajopt.problem import Problem
from trajopt.result import Solution
from trajopt.solvers.dp import bellman
from trajopt.solvers.ipopt import run_ipopt
from trajopt.status import Status

__all__ = ["METHODS", "Method", "get_method", "run_dp"]


@dataclass(frozen=True)
class Method:
    """A named way to solve a :class:`Problem`.

    Attributes
    ----------
    name : str
    run : callable
        ``run(problem, **options) -> Solution``.
    description : str
    options : tuple of str
        Names of the keyword-only options ``run`` accepts (from its signature).
    """

    name: str
    run: Callable[..., Solution]
    description: str
    options: tuple[str, ...] = field(init=False)

    def __post_init__(self) -> None:
        params = inspect.signature(self.run).parameters.values()
        object.__setattr__(
            self, "options", tuple(p.name for p in params if p.kind is p.KEYWORD_ONLY)
        )

    def check_options(self, options: dict[str, Any]) -> None:
        """Raise :class:`TrajoptError` naming any option the method does not take."""
        unknown = sorted(set(options) - set(self.options))
        if unknown:
            valid = ", ".join(self.options) or "none"
            raise TrajoptError(
                f"method {self.name!r} takes no option(s) {', '.join(unknown)}; valid: {valid}"
            )


def grid_problem(problem: Problem, *, spacing: float | None = None) -> GridProblem:
    """The time-expanded grid of ``problem`` with the exact per-node rewards."""
    channel, objective = problem.channel, problem.objective_fn
    return GridProblem.build(
        problem.scenario,
        problem.n_steps,
        lambda nodes: objective(channel.rates(nodes)),
        spacing=spacing,
    )


def run_dp(problem: Problem, *, spacing: float | None = None) -> Solution:
    """Exact dynamic programme on the grid (MODEL.md, *The DP grid*).

    Parameters
    ----------
    spacing : float [m], optional
        Grid spacing; default ``scenario.grid_spacing`` (100 m: the paper's 169 nodes).
    """
    t0 = time.perf_counter()
    gp = grid_problem(problem, spacing=spacing)
    t1 = time.perf_counter()
    sol = bellman(gp)
    t2 = time.perf_counter()
    return Solution(
        status=Status.OPTIMAL,
        waypoints=sol.waypoints,
        raw_status="optimal",
        iterations=None,
        build_time=t1 - t0,
        solve_time=t2 - t1,
        stats={
            "dp_value": sol.value,
            "n_nodes": gp.grid.n_nodes,
            "n_actions": int(gp.grid.actions.shape[0]),
            "grid_spacing_m": gp.grid.spacing,
        },
    )


#: Registry of methods, keyed by the name given to ``trajopt.solve(method=...)``.
METHODS: dict[str, Method] = {
    "dp": Method("dp", run_dp, "exact dynamic programme on the grid (the reference)"),
    "ipopt": Method(
        "ipopt",
        run_ipopt,
        "continuous NLP under a smoothed rate (CasADi + IPOPT), beta continuation, DP warm start",
    ),
    "mip": Method(
        "mip",
        run_mip,
        "mixed-integer arc formulation of the grid (CVXPY + HiGHS): the DP's optimum, plus "
        "QoS, no-fly, path-length and hover budgets and the long-term PF objective",
    ),
}


def get_method(name: str) -> Method:
    """Look a method up; an unknown name lists the valid ones."""
    return lookup(METHODS, name, "method")
