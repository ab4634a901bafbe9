"""The ``"mip"`` method with the height a decision: the arc MIP of
:mod:`trajopt.formulations.mip` on the time-expanded grid x altitude levels.

The arc set and the programme are the MIP's own (:class:`~trajopt.formulations.arcs.ArcSet`,
:class:`~trajopt.formulations.mip.ArcMIP`), built on the states and joint moves of
:class:`~trajopt.formulations.altitude_grid.StateGraph` instead of the grid's nodes and moves;
the 3D DP's path is its start, its Bellman values the potentials of the rewards. No-fly
zones are the grid's cut lifted to the states
(:func:`~trajopt.methods.dp_altitude.state_cut`: every level of a removed
node, every level change of a blocked horizontal move), started from the zoned 3D DP; the
other side constraints, hover budgets and capacity objectives are not taken with altitude
(refused before solving).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import TrajoptError
from trajopt.formulations.altitude_grid import AltitudeGridProblem, altitude_grid_problem
from trajopt.formulations.arcs import ArcSet
from trajopt.formulations.mip import ArcMIP, MIPSide, MIPSpec, Resource
from trajopt.problem.problem import Problem
from trajopt.result import Solution
from trajopt.solvers.dp_altitude import bellman_altitude
from trajopt.status import SOLUTION_PRESENT, Status

__all__ = ["run_mip_altitude"]

#: The options of :func:`~trajopt.methods.mip.run_mip` that have no form with altitude,
#: and their defaults.
NO_ALTITUDE_FORM = {"min_rate": None, "no_fly": None, "max_path_length": None,
                    "max_hover_steps": None, "longterm": None}  # fmt: skip


def refuse_options(options: dict[str, Any]) -> None:
    """Refuse, naming them, the MIP options given that have no form with altitude."""
    given = [k for k, v in options.items() if k in NO_ALTITUDE_FORM and v is not None]
    if given:
        raise TrajoptError(
            f"mip: {', '.join(given)} cannot be held with the height as a decision "
            "(altitude); the MIP over the levels takes no side constraint but NoFly"
        )


def run_mip_altitude(
    problem: Problem, opts: Any, solve: Any, clock: Any, spacing: float | None
) -> Solution:
    """The arc MIP over the grid x levels, started from the 3D DP.

    Parameters
    ----------
    opts, solve, clock
        :func:`~trajopt.methods.mip.run_mip`'s checked options, its solver call and its
        clock.
    spacing : float [m] or None
        The horizontal grid spacing.
    """
    from trajopt.methods.dp_altitude import joint_lengths

    ap = altitude_grid_problem(problem, spacing=spacing)
    ag = ap.grid
    graph = ag.graph
    budgets = [c for c in problem.constraints if c.type == "max_path_length"]
    started = _arcs_and_start(problem, ap)
    if isinstance(started, str):
        clock.built()
        return clock.solution(status=Status.INFEASIBLE, raw_status="no_path",
                              message=f"infeasible: {started}",
                              stats={"infeasible_because": [started]})  # fmt: skip
    arcs, dp_path, dp_value = started
    lengths = joint_lengths(ag)
    side = MIPSide(
        resources=tuple(Resource(c.label(), "path length", lengths, c.metres, "m") for c in budgets)
    )
    form = ArcMIP(arcs, MIPSpec.of(side, problem.scenario.n_ue))
    rewards = np.asarray(ap.rewards, dtype=float).ravel()
    no_rates = np.zeros((graph.n_nodes, 0))  # the free problem reads no rate row
    stats: dict[str, Any] = {
        "solver": opts.backend.name,
        "n_nodes": ag.grid.n_nodes,
        "n_levels": ag.n_levels,
        "n_states": graph.n_nodes,
        "grid_spacing_m": ag.grid.spacing,
        "n_arcs": arcs.n_arcs,
        "n_arcs_unpruned": arcs.n_full,
        "dp_value": dp_value,
    }
    form.set_data(rewards, no_rates, side, potentials=opts.use_dp)
    mip_start = form.start_values(dp_path, no_rates) if opts.use_dp else None
    clock.built()
    res = solve(form.mip, mip_rel_gap=opts.mip_rel_gap, mip_start=mip_start, network=True)
    stats.update(mip_value=res.value, mip_gap=res.mip_gap, mip_node_count=res.mip_node_count,
                 mip_time_s=res.solve_time, mip_start_passed=res.mip_start_passed)  # fmt: skip
    path = None if form.x.value is None else arcs.path_of(np.array(form.x.value))
    status, message = res.status, res.message
    if path is None and status is Status.USER_LIMIT:  # its start is a feasible path
        path, message = dp_path, f"{message}; no incumbent: the DP's path, the MIP's start"
    elif path is None and status in SOLUTION_PRESENT:
        status, message = Status.SOLVER_ERROR, "the solver's arc values are not one path"
    waypoints = None if path is None else ag.nodes.reshape(-1, 3)[path]
    return clock.solution(
        status=status,
        waypoints=waypoints,
        raw_status=res.raw_status,
        iterations=res.iterations,
        message=message,
        stats=stats,
    )


def _arcs_and_start(
    problem: Problem, ap: AltitudeGridProblem
) -> tuple[ArcSet, NDArray[np.intp], float] | str:
    """The arcs of the grid x levels (the zones cut) and the 3D DP's path (its states) and
    value, the MIP's start: the budgeted DP's with path budgets, the zoned DP's with zones,
    else the free DP's; or why no path exists."""
    from trajopt.methods.dp_altitude import (
        budgeted_path,
        label_states,
        state_cut,
        zoned_altitude_problem,
    )

    ag = ap.grid
    budgets = any(c.type == "max_path_length" for c in problem.constraints)
    if budgets:  # the budgeted DP's path is the start; its arcs the MIP's
        arcs, found = budgeted_path(problem, ap)
        if found is None or found.arcs is None:
            return (
                f"no path of N = {ap.n_steps} steps on the grid reaches the destination that "
                "keeps the path budgets (3D length) and keeps clear of the no-fly zones"
            )
        return arcs, label_states(arcs, found), found.value
    cut = state_cut(problem, ag) if problem.constraints else None
    start, dest = ag.state(*ap.start), ag.state(*ap.destination)
    arcs = ArcSet.build(ag.graph, ap.n_steps, start, dest, cut=cut)  # type: ignore[arg-type]
    if not arcs.n_arcs:
        return (
            f"no path of N = {ap.n_steps} steps on the grid reaches the destination that keeps "
            "clear of the no-fly zones"
        )
    if cut is None:
        dp = bellman_altitude(ap)
    else:
        from trajopt.solvers.dp_altitude_masked import bellman_altitude_masked

        dp = bellman_altitude_masked(zoned_altitude_problem(problem, ap))
    return arcs, dp.path[:, 0] * ag.grid.n_nodes + dp.path[:, 1], dp.value
