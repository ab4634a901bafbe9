"""The ``"dp"`` method with the height a decision: the grid x altitude levels solved by the
exact recursion of :mod:`trajopt.solvers.dp_altitude`, or, with no-fly zones, by the masked
recursion of :mod:`trajopt.solvers.dp_altitude_masked`."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from trajopt.formulations.altitude_grid import AltitudeGridProblem, altitude_grid_problem
from trajopt.formulations.fleet_grid import FixedOthersAltitudeProblem, zone_mask
from trajopt.methods.steps import infeasible
from trajopt.problem.problem import Problem
from trajopt.result import Solution
from trajopt.solvers.dp_altitude import AltitudeSolution, bellman_altitude
from trajopt.status import Status

__all__ = ["run_dp_altitude", "zoned_altitude_problem"]


def run_dp_altitude(problem: Problem, *, spacing: float | None = None) -> Solution:
    """Exact DP over the grid x altitude levels (docs/model.md, *Altitude as a decision*):
    waypoints ``(N+1, 3)``, each step within ``V_max delta`` horizontally and ``V_z delta``
    vertically; no-fly zones (the vertical prisms over them) exactly, by their grid form at
    every level (:func:`zoned_altitude_problem`).

    Parameters
    ----------
    spacing : float [m], optional
        Horizontal grid spacing; default ``scenario.grid_spacing``. The levels are
        ``scenario.altitude``'s.
    """
    t0 = time.perf_counter()
    ap = altitude_grid_problem(problem, spacing=spacing)
    ag = ap.grid
    stats: dict[str, Any] = {
        "n_nodes": ag.grid.n_nodes,
        "n_levels": ag.n_levels,
        "n_actions": int(ag.grid.actions.shape[0]),
        "n_level_moves": int(ag.dl.shape[0]),
        "grid_spacing_m": ag.grid.spacing,
    }
    zoned = zoned_altitude_problem(problem, ap) if problem.constraints else None
    t1 = time.perf_counter()
    sol: AltitudeSolution
    if zoned is None:
        sol = bellman_altitude(ap)
    else:
        from trajopt.solvers.dp_altitude_masked import bellman_altitude_masked
        from trajopt.solvers.dp_masked import NoMaskedPath

        try:
            sol = bellman_altitude_masked(zoned)
        except NoMaskedPath:
            reason = (
                f"no path of N = {problem.n_steps} steps on the grid reaches the destination "
                "clear of the no-fly zones"
            )
            return infeasible(reason, t1 - t0, t1, stats)
    return Solution(
        status=Status.OPTIMAL,
        waypoints=sol.waypoints,
        raw_status="optimal",
        iterations=None,
        build_time=t1 - t0,
        solve_time=time.perf_counter() - t1,
        stats={"dp_value": sol.value, **stats},
    )


def zoned_altitude_problem(problem: Problem, ap: AltitudeGridProblem) -> FixedOthersAltitudeProblem:
    """``ap`` with the problem's no-fly zones: a zone is the vertical prism over its region,
    so its grid form (:func:`~trajopt.formulations.fleet_grid.zone_mask`: nodes inside
    removed, moves whose straight horizontal segment enters it blocked) holds at every
    level and every step; a removed node's reward is ``-inf``.

    Returns
    -------
    FixedOthersAltitudeProblem
        The masked recursion's problem, rewards ``(N, L, G)``, the same blocked moves at
        every step.
    """
    ok, zone_g, zone_a = zone_mask(problem, ap.grid.grid)
    rewards = np.repeat(ap.rewards[None], ap.n_steps, axis=0)
    rewards[:, :, ~ok] = -np.inf
    return FixedOthersAltitudeProblem(
        grid=ap.grid,
        n_steps=ap.n_steps,
        start=ap.start,
        destination=ap.destination,
        rewards=rewards,
        blocked=((zone_g, zone_a),) * ap.n_steps,
    )
