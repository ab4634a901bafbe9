"""The ``"dp"`` method: the grid formulation solved by the exact Bellman recursion."""

from __future__ import annotations

import time
from typing import Any

from trajopt.errors import TrajoptError
from trajopt.formulations.grid import GridProblem, grid_problem
from trajopt.methods.steps import infeasible
from trajopt.problem.problem import Problem
from trajopt.result import Solution
from trajopt.solvers.dp import bellman
from trajopt.status import Status

__all__ = ["run_dp"]


def run_dp(problem: Problem, *, spacing: float | None = None) -> Solution:
    """Exact dynamic programme on the grid (docs/model.md, *The DP grid*), with the side
    constraints and the energy penalty when the problem has them (``docs/posing.md``); two
    UAVs (``scenario.uavs``) jointly (:func:`~trajopt.methods.dp_joint.run_dp_joint`); the
    height as a decision (``scenario.altitude``) over the altitude levels
    (:func:`~trajopt.methods.dp_altitude.run_dp_altitude`).

    Parameters
    ----------
    spacing : float [m], optional
        Grid spacing; default ``scenario.grid_spacing`` (100 m: the paper's 169 nodes).
    """
    if problem.scenario.uavs:
        from trajopt.methods.dp_joint import run_dp_joint

        return run_dp_joint(problem, spacing=spacing)
    if problem.scenario.altitude is not None:
        from trajopt.methods.dp_altitude import run_dp_altitude

        return run_dp_altitude(problem, spacing=spacing)
    t0 = time.perf_counter()
    gp = grid_problem(problem, spacing=spacing)
    t1 = time.perf_counter()
    if gp.side is not None:
        if gp.side.capacity_floors:
            raise TrajoptError("the grid DP cannot hold a floor on the capacities (MinRate)")
        return _run_constrained(gp, t0, t1)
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


def _run_constrained(gp: GridProblem, t0: float, t1: float) -> Solution:
    """The labelled recursion; a problem without a path is :attr:`Status.INFEASIBLE`."""
    from trajopt.solvers.dp_constrained import Infeasible, bellman_side

    assert gp.side is not None
    stats: dict[str, Any] = {
        "n_nodes": gp.grid.n_nodes,
        "n_actions": int(gp.grid.actions.shape[0]),
        "grid_spacing_m": gp.grid.spacing,
    }
    if gp.side.labels is not None:
        stats.update(gp.side.labels.describe())
    try:
        sol = bellman_side(gp)
    except Infeasible as exc:
        return infeasible(str(exc), t1 - t0, t1, stats)
    t2 = time.perf_counter()
    if gp.side.labels is not None:
        stats["resources_spent"] = {
            r.name: float(v) for r, v in zip(gp.side.labels.resources, sol.spent, strict=True)
        }
    return Solution(
        status=Status.OPTIMAL,
        waypoints=sol.waypoints,
        raw_status="optimal",
        build_time=t1 - t0,
        solve_time=t2 - t1,
        stats={"dp_value": sol.value, **stats},
    )
