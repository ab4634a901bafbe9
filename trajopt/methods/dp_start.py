"""The DP start of the continuous methods, on any mission (``docs/offgrid.md``): the DP on
the paper's grid when it takes the problem, else the DP on the grid fitted to the mission
(:class:`~trajopt.formulations.fitted_grid.FittedGrid`), else the straight line. Its
``stats["start"]`` says which: ``"dp"``, ``"dp-fitted"`` or ``"line"``.

The paper's grid takes a problem whose ``T`` is a whole multiple of ``delta`` and whose
start and destination are nodes (the DP method refuses any other, naming what would fit).
The fitted grid takes any endpoints in the flight square and any ``T``, but holds no side
constraint and no energy penalty: a problem with them that the paper's grid cannot take
starts from the line. So does one whose fitted grid has no path in ``N`` steps (``T`` close
to ``T_min``, where the straight flight is nearly the only one) or exceeds the request
limits.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import MissionError, TrajoptError
from trajopt.formulations.fitted_grid import FittedGrid, fitted_spacing
from trajopt.formulations.waypoints import line_waypoints
from trajopt.methods.dp import run_dp
from trajopt.problem.problem import Problem
from trajopt.solvers.dp import bellman_joined
from trajopt.util.limits import check_request

__all__ = ["FITTED", "dp_start"]

#: ``stats["start"]`` of a start from the fitted grid.
FITTED = "dp-fitted"

#: ``(waypoints (N+1, 2) [m], reference or None, stats)``, as a named warm start returns.
DPStart = tuple[NDArray[np.float64], float | None, dict[str, Any]]


def dp_start(problem: Problem) -> DPStart:
    """Where a continuous method asked to start from the DP starts.

    Returns
    -------
    waypoints : (N+1, 2) [m]
    reference : float or None
        The DP's optimum (its grid's), which the method must not end below; None from the
        line.
    stats : dict
        ``start`` (``"dp"``, ``"dp-fitted"`` or ``"line"``), ``dp_value`` and
        ``dp_time_s`` from a DP; ``dp_refused``, why the paper's grid did not serve;
        ``dp_grid`` (spacing, step, nodes, moves) of the fitted grid; ``dp_status`` and
        ``dp_message`` when the paper's grid has no path keeping the side constraints;
        ``dp_fitted_refused``, why the fitted grid did not serve either.
    """
    t0 = time.perf_counter()
    why = problem.steps_note()
    if why is None:
        try:
            sol = run_dp(problem)
        except MissionError as exc:
            why = str(exc)
        else:
            took = time.perf_counter() - t0
            if sol.waypoints is None:  # the side constraints leave the grid no path
                stats = {"dp_status": str(sol.status), "dp_message": sol.message}
                return _line(problem, {**stats, "dp_time_s": took})
            value = float(sol.stats["dp_value"])
            return np.asarray(sol.waypoints, float), value, {
                "dp_value": value, "dp_time_s": took, "start": "dp",
            }  # fmt: skip
    return _fitted(problem, why, t0)


def _fitted(problem: Problem, why: str, t0: float) -> DPStart:
    """The fitted grid's DP (module docstring), or the line if it cannot serve."""
    refused: dict[str, Any] = {"dp_refused": why}
    if problem.constraints or problem.objective_fn.energy_weight:
        refused["dp_fitted_refused"] = "the fitted grid holds no side constraint or penalty"
        return _line(problem, refused)
    try:
        sc = problem.scenario
        check_request(sc, problem.T, "dp", {"spacing": fitted_spacing(sc, problem.dt)})
        grid = FittedGrid.build(problem)
        sol = bellman_joined(grid)
    except TrajoptError as exc:
        return _line(problem, {**refused, "dp_fitted_refused": str(exc)})
    stats = {
        "dp_value": sol.value,
        "dp_time_s": time.perf_counter() - t0,
        "start": FITTED,
        **refused,
        "dp_grid": grid.describe(),
    }
    return np.array(sol.waypoints, dtype=float), sol.value, stats


def _line(problem: Problem, stats: dict[str, Any]) -> DPStart:
    """The straight line at constant speed, and why it was taken."""
    return line_waypoints(problem.scenario, problem.n_steps), None, {**stats, "start": "line"}
