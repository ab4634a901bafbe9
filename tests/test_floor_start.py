"""The grid start that meets capacity floors (the DP of the floors priced), against oracles
of its own: the per-UE capacities re-evaluated from the path, and the most capacity a UE
can get on the grid at all (the DP of that UE's capacity alone, an additive objective)."""

from __future__ import annotations

import numpy as np
import pytest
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
