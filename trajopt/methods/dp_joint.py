"""The ``"dp"`` method for two UAVs: the joint grid solved by the exact joint recursion."""

from __future__ import annotations

import time

from trajopt.formulations.joint_grid import joint_grid_problem
from trajopt.methods.steps import infeasible
from trajopt.problem.problem import Problem
from trajopt.result import Solution
from trajopt.solvers.dp_joint import NoJointPath, bellman_joint
from trajopt.status import Status

__all__ = ["run_dp_joint"]


def run_dp_joint(problem: Problem, *, spacing: float | None = None) -> Solution:
    """Exact DP of two UAVs on the joint grid (docs/model.md, *Several UAVs*): both UAVs'
    waypoints ``(N+1, 2, 2)``, the separation kept on every segment as flown; a problem no
    joint path solves is :attr:`Status.INFEASIBLE`, naming why.

    Parameters
    ----------
    spacing : float [m], optional
        Grid spacing; default ``scenario.grid_spacing``.
    """
    t0 = time.perf_counter()
    jp = joint_grid_problem(problem, spacing=spacing)
    t1 = time.perf_counter()
    g = jp.grid.grids[0]
    stats = {
        "n_nodes": g.n_nodes,
        "n_joint_states": jp.grid.n_states,
        "n_joint_moves": jp.grid.n_moves,
        "grid_spacing_m": g.spacing,
    }
    try:
        sol = bellman_joint(jp)
    except NoJointPath as exc:
        return infeasible(str(exc), t1 - t0, t1, stats)
    return Solution(
        status=Status.OPTIMAL,
        waypoints=sol.waypoints,
        raw_status="optimal",
        build_time=t1 - t0,
        solve_time=time.perf_counter() - t1,
        stats={"dp_value": sol.value, **stats},
    )
