"""The grid start that meets capacity floors (the DP of the floors priced), against oracles
of its own: the per-UE capacities re-evaluated from the path, and the most capacity a UE
can get on the grid at all (the DP of that UE's capacity alone, an additive objective)."""

from __future__ import annotations

import numpy as np
import pytest
from problems import kept_as_flown
from tolerances import TOL

import trajopt
from trajopt.methods.floor_start import DP_FLOORS, FLOOR_ROUNDS, floor_start

T = 240.0


@pytest.fixture(scope="module")
def sc() -> trajopt.Scenario:
    return trajopt.make_scenario(seed=0)


@pytest.fixture(scope="module")
def weakest(sc: trajopt.Scenario) -> list[int]:
    """The three UEs the free DP serves worst."""
    free = trajopt.solve(sc, "dp", "pf", T)
    return [int(k) for k in np.argsort(free.evaluation.per_ue_capacity)[:3]]


def _most_capacity(sc: trajopt.Scenario, k: int) -> float:
    """The largest ``c_k`` of any grid path: the DP of the objective ``R_k`` per step."""
    only = trajopt.Objective("rate_of_ue", lambda rates: rates[..., k], "R_k", params=None)
    res = trajopt.solve(sc, "dp", only, T)
    return float(res.evaluation.per_ue_capacity[k])


@pytest.mark.parametrize("r_min", [0.022, 0.03])
def test_the_start_meets_floors_the_free_dp_misses(sc, weakest, r_min) -> None:
    problem = trajopt.Problem(sc, T, "pf", [trajopt.MinRate(r_min, users=weakest)])
    free = trajopt.solve(sc, "dp", "pf", T)
    assert np.any(free.evaluation.per_ue_capacity[weakest] < r_min), "the floor must bind"
    fs = floor_start(problem)
    assert fs is not None and fs.met and 1 < fs.stats["floor_rounds"] <= FLOOR_ROUNDS
    cap = trajopt.evaluate(sc, fs.waypoints, "pf").per_ue_capacity[weakest]
    assert np.all(cap >= r_min * (1 - TOL["budget_rel"])), cap
    # (the floor met to its own tolerance, which the shortfall counts in)
    assert fs.stats["floor_shortfall"] == pytest.approx(
        np.max(r_min - cap), abs=2 * r_min * TOL["budget_rel"]
    )
    # the path is a grid path of the mission: its ends and its speed
    assert np.allclose(fs.waypoints[[0, -1]], [sc.start, sc.destination])
    step = np.hypot(*np.diff(fs.waypoints, axis=0).T)
    assert step.max() <= sc.v_max * sc.delta * (1 + 1e-12)


def test_a_floor_no_grid_path_can_meet_is_reported_missed(sc, weakest) -> None:
    k = weakest[0]
    top = _most_capacity(sc, k)
    fs = floor_start(trajopt.Problem(sc, T, "pf", [trajopt.MinRate(1.05 * top, users=[k])]))
    assert fs is not None and not fs.met
    assert fs.stats["floor_rounds"] == FLOOR_ROUNDS and fs.stats["floor_shortfall"] > 0
    # and one just below it is met: the search reaches the edge of what the grid can give
    fs = floor_start(trajopt.Problem(sc, T, "pf", [trajopt.MinRate(0.95 * top, users=[k])]))
    assert fs is not None and fs.met


def test_no_floor_or_no_additive_objective_is_no_floor_start(sc) -> None:
    assert floor_start(trajopt.Problem(sc, T, "pf", [trajopt.MaxPathLength(2000.0)])) is None
    worst = trajopt.Objective("worst", None, "min_k c_k", of_capacity=np.min, params=None)
    assert floor_start(trajopt.Problem(sc, T, worst, [trajopt.MinRate(0.01)])) is None


@pytest.mark.parametrize("method", ["ipopt", "sca"])
def test_continuous_methods_start_from_it_and_keep_the_floors(sc, weakest, method) -> None:
    floor = trajopt.MinRate(0.03, users=weakest)
    problem = trajopt.Problem(sc, T, "pf", [floor])
    res = trajopt.solve(problem, method)
    assert res.ok and res.constraints_ok, res.message
    assert res.stats["start"] == DP_FLOORS
    start = trajopt.evaluate(sc, floor_start(problem).waypoints, "pf").objective
    assert res.objective >= start - TOL["objective_rel"] * abs(start)


def test_floors_the_priced_dp_cannot_meet_are_met_by_the_labelled_dp(sc) -> None:
    """A floor on every UE at 0.02 bps/Hz: the free DP leaves one UE below it, and every
    priced path either leaves it there or drops two others below (the dual's gap); the
    labelled DP holds the floors exactly, and SCA, which from the DP without the floors
    could not restore them, starts from its path and keeps them as flown."""
    floor = trajopt.MinRate(0.02)
    problem = trajopt.Problem(sc, T, "pf", [floor])
    free = trajopt.solve(sc, "dp", "pf", T)
    assert np.any(free.evaluation.per_ue_capacity < 0.02), "the floor must bind"
    fs = floor_start(problem)
    assert fs is not None and fs.met and fs.stats["floor_labels"]["labels_status"] == "optimal"
    cap = trajopt.evaluate(sc, fs.waypoints, "pf").per_ue_capacity
    assert cap.min() >= 0.02 and fs.stats["floor_shortfall"] == pytest.approx(
        np.max(0.02 - cap), abs=2 * 0.02 * TOL["budget_rel"]
    )
    step = np.hypot(*np.diff(fs.waypoints, axis=0).T)
    assert step.max() <= sc.v_max * sc.delta * (1 + 1e-12)
    res = trajopt.solve(problem, "sca")
    assert res.ok and res.constraints_ok, res.message
    assert res.stats["start"] == DP_FLOORS and kept_as_flown(sc, res, floor)
    start = trajopt.evaluate(sc, fs.waypoints, "pf").objective
    assert res.objective >= start - TOL["objective_rel"] * abs(start)


def test_a_run_from_the_floor_start_never_ends_without_a_trajectory(sc) -> None:
    """A floor beside a path budget: from the grid path that keeps both, every stage of the
    NLP's continuation stopped at its cap outside the budget or the speed limit, and the run
    ended with no trajectory. The start keeps every constraint, so it is the run's
    reference: the safeguards go on until a stage keeps both, at or above the start."""
    cons = [trajopt.MinRate(0.0253, users=[80]), trajopt.MaxPathLength(1700.0)]
    problem = trajopt.Problem(sc, T, "pf", cons)
    res = trajopt.solve(problem, "ipopt")
    assert res.ok and res.waypoints is not None, res.message
    assert res.status is not trajopt.Status.BELOW_REFERENCE
    assert all(kept_as_flown(sc, res, c) for c in cons)
    assert res.stats["start"] == DP_FLOORS and res.stats["floor_shortfall"] <= 0
    start = trajopt.evaluate(sc, floor_start(problem).waypoints, "pf").objective
    assert res.objective >= start - TOL["objective_rel"] * abs(start)
