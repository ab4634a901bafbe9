"""The fleet heuristic ``dp-coordinate`` (coordinate descent of single-UAV DPs): never above
the exact joint DP of two UAVs, the separation kept as flown for three to five UAVs (sampled
every 0.05 s here, apart from the verdict's closed form), ``J`` never falling over the
sweeps, its status no optimum, and the exact DP's refusal naming it."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from problems import random_scenario, reference_scenario
from tolerances import TOL

import trajopt

FIVE = [
    {"start": [0, 0], "destination": [1000, 1000]},
    {"start": [1000, 0], "destination": [0, 1000]},
    {"start": [500, 0], "destination": [500, 1000]},
    {"start": [0, 500], "destination": [1000, 500]},
    {"start": [0, 1000], "destination": [1000, 0]},
]


def sampled_separation(waypoints: np.ndarray, T: float, dt: float = 0.05) -> float:
    """The least distance [m] between any two UAVs flying straight between their waypoints
    at constant speed, sampled every ``dt`` seconds (interpolated here, not by the package)."""
    n = waypoints.shape[0] - 1
    t = np.arange(0.0, T + dt / 2, dt)
    knots = np.linspace(0.0, T, n + 1)
    pos = np.stack(
        [np.stack([np.interp(t, knots, waypoints[:, u, c]) for c in range(2)], axis=1)
         for u in range(waypoints.shape[1])], axis=1,
    )  # fmt: skip
    least = np.inf
    for a in range(pos.shape[1]):
        for b in range(a + 1, pos.shape[1]):
            least = min(least, float(np.min(np.hypot(*(pos[:, a] - pos[:, b]).T))))
    return least


@pytest.mark.parametrize(("seed", "objective"), [(0, "pf"), (1, "sum"), (2, "pf")])
def test_two_uavs_never_beat_the_exact_joint_dp(seed: int, objective: str) -> None:
    sc = random_scenario(seed, n_ue=40, uavs=FIVE[:2], separation=150.0)
    exact = trajopt.solve(sc, "dp", objective, 160.0)
    heur = trajopt.solve(sc, "dp-coordinate", objective, 160.0)
    assert heur.status is trajopt.Status.FEASIBLE and "no optimum" in heur.message
    assert heur.objective <= exact.objective + TOL["dp_value_abs"]
    assert heur.stats["separation"]["satisfied"]
    assert sampled_separation(heur.waypoints, 160.0) >= 150.0 - TOL["separation_abs_m"]
    history = heur.stats["history"]
    assert all(b >= a for a, b in itertools.pairwise(history))
    assert heur.objective == pytest.approx(history[-1], rel=TOL["objective_rel"])


@pytest.mark.parametrize("n_uav", [3, 4, 5])
def test_three_to_five_uavs_keep_the_separation_as_flown(n_uav: int) -> None:
    sc = random_scenario(n_uav, n_ue=40, uavs=FIVE[:n_uav], separation=120.0)
    res = trajopt.solve(sc, "dp-coordinate", "pf", 160.0)
    assert res.ok and res.waypoints.shape == (21, n_uav, 2)
    assert sampled_separation(res.waypoints, 160.0) >= 120.0 - TOL["separation_abs_m"]
    assert res.stats["separation"]["satisfied"]
    assert all(k["within"]["speed"] and k["within"]["endpoints"] for k in res.stats["kinematics"])
    # a separation the greedy start cannot keep: a node's UAVs all within it
    assert res.stats["n_sweeps"] >= 1


def test_the_sweeps_gain_over_the_greedy_start() -> None:
    """On the paper's network the sweeps improve on the greedy start (so they are not a
    no-op), and a run without sweeps is the greedy start."""
    sc = reference_scenario(uavs=FIVE[:3])
    full = trajopt.solve(sc, "dp-coordinate", "pf", 240.0)
    greedy = trajopt.solve(sc, "dp-coordinate", "pf", 240.0, max_sweeps=0)
    assert greedy.stats["n_sweeps"] == 0
    assert greedy.objective == pytest.approx(full.stats["history"][0], rel=TOL["objective_rel"])
    assert full.objective > greedy.objective


def test_the_exact_dp_refuses_three_uavs_naming_the_heuristic() -> None:
    with pytest.raises(
        trajopt.TrajoptError,
        match=r"cannot honour 3 UAVs .*methods that can: dp-coordinate, ipopt, ocp, sca",
    ):
        trajopt.solve(reference_scenario(uavs=FIVE[:3]), "dp", "pf", 240.0)


def test_a_greedy_start_without_a_path_is_infeasible_naming_it() -> None:
    """Two UAVs that must swap corners of a 2 x 2 grid in one step cross mid-way."""
    sc = trajopt.Scenario(
        mbs=[[0, 0], [100, 100]], ue=[[10, 20], [80, 50], [50, 90]],
        ue_square=(0.0, 100.0), flight_square=(0.0, 100.0),
        uavs=[{"start": [0, 0], "destination": [100, 100]},
              {"start": [100, 100], "destination": [0, 0]}],
    )  # fmt: skip
    res = trajopt.solve(sc, "dp-coordinate", "pf", 8.0)
    assert res.status is trajopt.Status.INFEASIBLE
    assert "no path for UAV 1" in res.message and "does not prove" in res.message
