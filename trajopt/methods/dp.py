"""The ``"dp"`` method: the grid formulation solved by the exact Bellman recursion."""

from __future__ import annotations

import time

from trajopt.formulations.grid import grid_problem
from trajopt.problem.problem import Problem
from trajopt.result import Solution
from trajopt.solvers.dp import bellman
from trajopt.status import Status

__all__ = ["run_dp"]


def run_dp(problem: Problem, *, spacing: float | None = None) -> Solution:
    """Exact dynamic programme on the grid (docs/model.md, *The DP grid*).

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
