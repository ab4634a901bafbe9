"""The ``"dp"`` method with the height a decision: the grid x altitude levels solved by the
exact recursion of :mod:`trajopt.solvers.dp_altitude`."""

from __future__ import annotations

import time

from trajopt.formulations.altitude_grid import altitude_grid_problem
from trajopt.problem.problem import Problem
from trajopt.result import Solution
from trajopt.solvers.dp_altitude import bellman_altitude
from trajopt.status import Status

__all__ = ["run_dp_altitude"]


def run_dp_altitude(problem: Problem, *, spacing: float | None = None) -> Solution:
    """Exact DP over the grid x altitude levels (docs/model.md, *Altitude as a decision*):
    waypoints ``(N+1, 3)``, each step within ``V_max delta`` horizontally and ``V_z delta``
    vertically.

    Parameters
    ----------
    spacing : float [m], optional
        Horizontal grid spacing; default ``scenario.grid_spacing``. The levels are
        ``scenario.altitude``'s.
    """
    t0 = time.perf_counter()
    ap = altitude_grid_problem(problem, spacing=spacing)
    t1 = time.perf_counter()
    sol = bellman_altitude(ap)
    ag = ap.grid
    return Solution(
        status=Status.OPTIMAL,
        waypoints=sol.waypoints,
        raw_status="optimal",
        iterations=None,
        build_time=t1 - t0,
        solve_time=time.perf_counter() - t1,
        stats={
            "dp_value": sol.value,
            "n_nodes": ag.grid.n_nodes,
            "n_levels": ag.n_levels,
            "n_actions": int(ag.grid.actions.shape[0]),
            "n_level_moves": int(ag.dl.shape[0]),
            "grid_spacing_m": ag.grid.spacing,
        },
    )
