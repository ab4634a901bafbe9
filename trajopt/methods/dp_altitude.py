"""The ``"dp"`` method with the height a decision: the grid x altitude levels solved by the
exact recursion of :mod:`trajopt.solvers.dp_altitude`; with no-fly zones, by the masked
recursion of :mod:`trajopt.solvers.dp_altitude_masked`; with path-length budgets, by the
label setting of :mod:`trajopt.solvers.dp_labels` on the arcs of the grid x levels, each
arc spending its 3D length (the arc length as flown of a straight 3D segment)."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from trajopt.formulations.altitude_grid import (
    AltitudeGrid,
    AltitudeGridProblem,
    altitude_grid_problem,
)
from trajopt.formulations.arcs import ArcSet, GridCut
from trajopt.formulations.fleet_grid import FixedOthersAltitudeProblem, zone_mask
from trajopt.methods.steps import infeasible
from trajopt.problem.problem import Problem
from trajopt.result import Solution
from trajopt.solvers.dp_altitude import AltitudeSolution, bellman_altitude
from trajopt.status import Status

if TYPE_CHECKING:
    from trajopt.solvers.dp_labels import LabelPath

__all__ = [
    "budgeted_path",
    "joint_lengths",
    "label_states",
    "run_dp_altitude",
    "state_cut",
    "zoned_altitude_problem",
]


def run_dp_altitude(problem: Problem, *, spacing: float | None = None) -> Solution:
    """Exact DP over the grid x altitude levels (docs/model.md, *Altitude as a decision*):
    waypoints ``(N+1, 3)``, each step within ``V_max delta`` horizontally and ``V_z delta``
    vertically; no-fly zones (the vertical prisms over them) exactly, by their grid form at
    every level (:func:`zoned_altitude_problem`); path-length budgets on the 3D arc length,
    exactly by labels (:func:`_run_budgets`).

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
    if any(c.type == "max_path_length" for c in problem.constraints):
        return _run_budgets(problem, ap, t0, stats)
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


def state_cut(problem: Problem, ag: AltitudeGrid) -> GridCut:
    """The problem's no-fly zones on the states ``l G + g`` and joint moves ``a D + d`` of
    :attr:`~trajopt.formulations.altitude_grid.AltitudeGrid.graph`: a zone is the prism over
    its region, so a node it removes goes at every level, and a horizontal move it blocks
    with every level change, from every level."""
    ok, zone_g, zone_a = zone_mask(problem, ag.grid)
    g_n, d_n = ag.grid.n_nodes, int(ag.dl.shape[0])
    levels = np.arange(ag.n_levels)
    forbidden = levels[:, None] * g_n + np.flatnonzero(~ok)[None, :]
    tails = levels[:, None, None] * g_n + zone_g[None, :, None]  # (L, B, 1)
    moves = zone_a[None, :, None] * d_n + np.arange(d_n)[None, None, :]  # (1, B, D)
    tails, moves = np.broadcast_arrays(tails, moves)
    return GridCut.of(forbidden.ravel(), tails.ravel(), moves.ravel())


def joint_lengths(ag: AltitudeGrid) -> NDArray[np.float64]:
    """``(A D,)`` [m]: the 3D length of every joint move of
    :attr:`~trajopt.formulations.altitude_grid.AltitudeGrid.graph`,
    ``sqrt(|horizontal move|^2 + (dl s_z)^2)``."""
    d_n = int(ag.dl.shape[0])
    moves = ag.graph.actions
    s_z = float(ag.levels[1] - ag.levels[0]) if ag.n_levels > 1 else 0.0
    dz = np.tile(ag.dl, moves.shape[0] // d_n) * s_z  # horizontal move outer
    return np.hypot(np.hypot(moves[:, 0], moves[:, 1]) * ag.grid.spacing, dz)


def budgeted_path(problem: Problem, ap: AltitudeGridProblem) -> tuple[ArcSet, LabelPath | None]:
    """The arcs of the grid x levels (no-fly zones cut, :func:`state_cut`) and the best path
    among them under every path-length budget of ``problem``, each arc spending its 3D
    length (:func:`joint_lengths`): exact label setting
    (:func:`~trajopt.solvers.dp_labels.best_path`); None when the zones leave no arc."""
    from trajopt.problem.constraints.path_length import LENGTH_RTOL
    from trajopt.solvers.dp_labels import best_path

    ag = ap.grid
    zones = any(c.type == "no_fly" for c in problem.constraints)
    budgets = [c for c in problem.constraints if c.type == "max_path_length"]
    arcs = ArcSet.build(
        ag.graph,  # type: ignore[arg-type]
        ap.n_steps,
        ag.state(*ap.start),
        ag.state(*ap.destination),
        cut=state_cut(problem, ag) if zones else None,
    )
    if not arcs.n_arcs:
        return arcs, None
    length = joint_lengths(ag)[arcs.action]
    reward = np.asarray(ap.rewards, dtype=float).ravel()[arcs.tail]
    limit = np.array([c.metres * (1.0 + LENGTH_RTOL) for c in budgets])
    cost = np.tile(length, (len(budgets), 1))
    return arcs, best_path(arcs, reward, cost, limit, np.zeros(len(budgets), dtype=bool))


def _run_budgets(
    problem: Problem, ap: AltitudeGridProblem, t0: float, stats: dict[str, Any]
) -> Solution:
    """:func:`budgeted_path` as a solution: :attr:`Status.INFEASIBLE` with its cause when no
    path keeps the zones and budgets, :attr:`Status.FEASIBLE` (no optimum) when the labels
    give up with a path."""
    ag = ap.grid
    zones = any(c.type == "no_fly" for c in problem.constraints)
    budgets = [c for c in problem.constraints if c.type == "max_path_length"]
    arcs, found = budgeted_path(problem, ap)
    t1 = time.perf_counter()
    if found is None:
        reason = (
            f"no path of N = {problem.n_steps} steps on the grid reaches the destination "
            "clear of the no-fly zones"
        )
        return infeasible(reason, t1 - t0, t1, stats)
    stats = {**stats, "n_arcs": arcs.n_arcs, "n_labels": found.n_labels}
    if found.arcs is None:
        labels = ", ".join(c.label() for c in budgets)
        reason = (
            f"no path of N = {problem.n_steps} steps on the grid x levels keeps {labels} "
            "(3D length)" + (" clear of the no-fly zones" if zones else "")
        )
        if found.status != "infeasible":
            reason = f"the labels gave up before a path keeping {labels} was found"
        return infeasible(reason, t1 - t0, t1, stats)
    path = label_states(arcs, found)
    spent = float(joint_lengths(ag)[arcs.action[found.arcs]].sum())
    optimal = found.status == "optimal"
    return Solution(
        status=Status.OPTIMAL if optimal else Status.FEASIBLE,
        waypoints=ag.nodes.reshape(-1, 3)[path],
        raw_status="optimal" if optimal else "labels gave up",
        build_time=t1 - t0,
        solve_time=time.perf_counter() - t1,
        message="" if optimal else "the labels gave up: the best path seen, no optimum",
        stats={"dp_value": found.value, **stats, "path_length_3d_m": spent},
    )


def label_states(arcs: ArcSet, found: LabelPath) -> NDArray[np.intp]:
    """The states ``(N+1,)`` of a label path's arcs."""
    x = np.zeros(arcs.n_arcs)
    x[found.arcs] = 1.0
    path = arcs.path_of(x)
    assert path is not None
    return path
