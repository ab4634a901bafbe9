"""The joint DP of two UAVs: equal to brute force over every joint path on tiny grids (moves,
separation and optimum written here independently), the two-UAV optimum of beyond.json, the
separation kept as flown, and its refusals."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
from problems import random_scenario, reference_beyond, reference_scenario
from tolerances import TOL, same_bits

import trajopt
from trajopt.errors import MissionError
from trajopt.formulations.joint_grid import joint_grid_problem
from trajopt.problem.objectives import get_objective
from trajopt.solvers.dp_joint import NoJointPath, bellman_joint


def close(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=TOL["dp_value_rel"], abs_tol=TOL["dp_value_abs"])


def tiny_fleet(seed: int, side_nodes: int = 3, **fields: object) -> trajopt.Scenario:
    """Two UAVs crossing a ``side_nodes``-square grid 100 m apart (corner to corner), a small
    random network under it."""
    side = 100.0 * (side_nodes - 1)
    rng = np.random.default_rng(seed)
    params: dict[str, object] = {
        "ue_square": (0.0, side),
        "flight_square": (0.0, side),
        "uavs": [
            {"start": [0.0, 0.0], "destination": [side, side]},
            {"start": [side, 0.0], "destination": [0.0, side]},
        ],
    }
    params.update(fields)
    return trajopt.Scenario(
        mbs=rng.uniform(0, side, (2, 2)), ue=rng.uniform(0, side, (10, 2)), **params
    )


# ---------------------------------------------------------------- brute force, written apart
def uav_paths(sc: trajopt.Scenario, u: int, n_steps: int) -> list[list[tuple[int, int]]]:
    """Every path of UAV ``u`` in grid steps from its start to its destination: each step a
    move of length at most its own ``v_max * delta`` that stays on the grid."""
    lo, hi = sc.flight_square
    h = sc.grid_spacing
    n = round((hi - lo) / h) + 1
    uav = sc.uavs[u]
    reach = (sc.v_max if uav.v_max is None else uav.v_max) * sc.delta
    moves = [(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1) if math.hypot(dx, dy) * h <= reach]
    a = (round((uav.start[0] - lo) / h), round((uav.start[1] - lo) / h))
    b = (round((uav.destination[0] - lo) / h), round((uav.destination[1] - lo) / h))
    out = []
    for seq in itertools.product(moves, repeat=n_steps):
        path, (x, y), ok = [a], a, True
        for dx, dy in seq:
            x, y = x + dx, y + dy
            if not (0 <= x < n and 0 <= y < n):
                ok = False
                break
            path.append((x, y))
        if ok and path[-1] == b:
            out.append(path)
    return out


def least_distance(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> float:
    """The least distance [m] between p and q flying p0 -> p1 and q0 -> q1 over one step: the
    smallest of |d(tau)|^2 = a tau^2 + b tau + c at the ends and at the vertex inside."""
    d, e = p0 - q0, (p1 - q1) - (p0 - q0)
    a, b, c = float(e @ e), 2.0 * float(d @ e), float(d @ d)
    cands = [c, a + b + c]
    if a > 0 and 0.0 < -b / (2 * a) < 1.0:
        cands.append(c - b * b / (4 * a))
    return math.sqrt(max(0.0, min(cands)))


def brute_force(sc: trajopt.Scenario, n_steps: int, reward: dict) -> tuple[float, int]:
    """The best total reward over every pair of paths that keeps the separation on every
    step, and how many pairs keep it (``-inf``, 0 when none)."""
    lo, h = sc.flight_square[0], sc.grid_spacing
    best, kept = -math.inf, 0
    for p in uav_paths(sc, 0, n_steps):
        for q in uav_paths(sc, 1, n_steps):
            xy_p = lo + h * np.array(p, dtype=float)
            xy_q = lo + h * np.array(q, dtype=float)
            if all(
                least_distance(xy_p[i], xy_p[i + 1], xy_q[i], xy_q[i + 1])
                >= sc.separation - TOL["separation_abs_m"]
                for i in range(n_steps)
            ):
                kept += 1
                best = max(best, sum(reward[(p[i], q[i])] for i in range(n_steps)))
    return best, kept


def rewards_by_rates(sc: trajopt.Scenario, objective: str) -> dict:
    """``C`` of every joint state from the rates of both UAVs at its nodes (rate_matrix)."""
    lo, hi = sc.flight_square
    h = sc.grid_spacing
    n = round((hi - lo) / h) + 1
    nodes = [(x, y) for x in range(n) for y in range(n)]
    pairs = list(itertools.product(nodes, nodes))
    pos = lo + h * np.array([[a, b] for a, b in pairs], dtype=float)
    c = get_objective(objective)(trajopt.rate_matrix(sc, pos))
    return dict(zip(pairs, c.tolist(), strict=True))


def path_value(res: trajopt.Result, reward: dict, sc: trajopt.Scenario) -> float:
    lo, h = sc.flight_square[0], sc.grid_spacing
    idx = np.rint((res.waypoints - lo) / h).astype(int)
    return sum(reward[(tuple(idx[i, 0]), tuple(idx[i, 1]))] for i in range(idx.shape[0] - 1))


# ---------------------------------------------------------------- against brute force
@pytest.mark.parametrize(
    ("objective", "separation", "n_steps"),
    [("pf", 50.0, 3), ("sum", 50.0, 4), ("p5", 50.0, 4), ("pf", 75.0, 4), ("sum", 100.0, 4),
     ("pf", 0.0, 3), ("sum", 140.0, 4)],
)  # fmt: skip
@pytest.mark.one_fast
def test_joint_dp_equals_brute_force(objective: str, separation: float, n_steps: int) -> None:
    sc = tiny_fleet(1, separation=separation)
    reward = rewards_by_rates(sc, objective)
    best, kept = brute_force(sc, n_steps, reward)
    assert kept > 3  # a choice, not a forced pair
    res = trajopt.solve(sc, "dp", objective, n_steps * sc.delta)
    assert res.ok and res.waypoints.shape == (n_steps + 1, 2, 2)
    assert close(res.stats["dp_value"], best)
    assert close(res.objective, best)
    assert close(path_value(res, reward, sc), best)
    assert res.stats["separation"]["satisfied"]


def test_separation_binds_on_the_tiny_grid() -> None:
    """The crossing UAVs meet mid-grid when they may; kept 75 m apart, they cannot pass
    diagonally beside a node (70.7 m), and the optimum falls."""
    sc0 = tiny_fleet(2, separation=0.0)
    free = trajopt.solve(sc0, "dp", "sum", 32.0)
    apart = trajopt.solve(sc0.replace(separation=75.0), "dp", "sum", 32.0)
    assert free.stats["separation"]["min_distance_m"] < 75.0
    assert apart.stats["separation"]["min_distance_m"] >= 75.0
    assert apart.objective < free.objective
    best, _ = brute_force(sc0.replace(separation=75.0), 4, rewards_by_rates(sc0, "sum"))
    assert close(apart.objective, best)


@pytest.mark.slow
def test_joint_dp_with_a_slower_uav_equals_brute_force() -> None:
    """UAV 1 at 13 m/s: axial moves only (104 m per step), the other corner 4 moves away."""
    uavs = [
        {"start": [0.0, 0.0], "destination": [200.0, 200.0]},
        {"start": [200.0, 0.0], "destination": [0.0, 200.0], "v_max": 13.0},
    ]
    sc = tiny_fleet(4, uavs=uavs)
    reward = rewards_by_rates(sc, "pf")
    best, _ = brute_force(sc, 5, reward)
    res = trajopt.solve(sc, "dp", "pf", 40.0)
    assert close(res.objective, best)
    steps = np.abs(np.diff(res.waypoints[:, 1], axis=0))
    assert np.all(np.min(steps, axis=1) <= TOL["position_abs"])  # UAV 1 never diagonal
    assert res.stats["n_joint_moves"] == 9 * 5
    assert all(k["within"]["speed"] for k in res.stats["kinematics"])


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_the_recursion_equals_brute_force_on_random_rewards(seed: int) -> None:
    """Signed, spread rewards make every choice and tie matter (4 x 4 nodes, N = 4)."""
    sc = tiny_fleet(0, side_nodes=4)
    jp = joint_grid_problem(trajopt.Problem(sc, 32.0, "pf"))
    rng = np.random.default_rng(seed)
    table = np.round(rng.normal(size=jp.grid.n_states) * 4.0)  # integers: many ties
    sol = bellman_joint(dataclasses.replace(jp, rewards=table))
    nodes = [(x, y) for x in range(4) for y in range(4)]
    reward = {(a, b): float(table[i * 16 + j]) for i, a in enumerate(nodes)
              for j, b in enumerate(nodes)}  # fmt: skip
    best, _ = brute_force(sc, 4, reward)
    assert sol.value == best  # integer sums: exact
    path = [(divmod(int(g0), 4), divmod(int(g1), 4)) for g0, g1 in sol.path]
    assert sum(reward[path[i]] for i in range(4)) == best


def test_no_joint_path_is_infeasible_naming_why() -> None:
    """Two UAVs that must swap corners of a 2 x 2 grid in one step cross mid-way."""
    uavs = [
        {"start": [0.0, 0.0], "destination": [100.0, 100.0]},
        {"start": [100.0, 100.0], "destination": [0.0, 0.0]},
    ]
    sc = tiny_fleet(0, side_nodes=2, uavs=uavs)
    assert brute_force(sc, 1, rewards_by_rates(sc, "pf"))[1] == 0
    res = trajopt.solve(sc, "dp", "pf", 8.0)
    assert res.status is trajopt.Status.INFEASIBLE and res.waypoints is None
    assert "no joint path of N = 1 steps" in res.message and "separation = 50 m" in res.message
    two = trajopt.solve(sc, "dp", "pf", 16.0)  # one step more: round the square
    assert two.ok and two.stats["separation"]["min_distance_m"] == 100.0


# ---------------------------------------------------------------- the reference optimum
def test_two_uavs_match_the_reference_optimum() -> None:
    ref = reference_beyond()["two_uavs"]["joint_dp_T240_pf"]
    uavs = [{"start": s, "destination": d}
            for s, d in zip(ref["starts"], ref["destinations"], strict=True)]  # fmt: skip
    sc = reference_scenario(uavs=uavs, separation=ref["separation_m"])
    res = trajopt.solve(sc, "dp", "pf", 240.0)
    assert res.status is trajopt.Status.OPTIMAL
    assert res.objective == pytest.approx(ref["objective"], rel=TOL["reference_rel"], abs=0)
    assert res.stats["dp_value"] == pytest.approx(res.objective, rel=TOL["objective_rel"])
    assert res.stats["n_joint_states"] == 169**2 and res.stats["n_joint_moves"] == 81
    assert res.stats["separation"]["satisfied"]
    assert all(k["within"]["speed"] and k["within"]["endpoints"] for k in res.stats["kinematics"])


def test_joint_rewards_are_the_rates_of_both_uavs_bit_for_bit() -> None:
    sc = reference_scenario(uavs=[{"start": [0, 0], "destination": [1000, 1000]},
                                  {"start": [1000, 0], "destination": [0, 1000]}],
                            backhaul=True)  # fmt: skip
    jp = joint_grid_problem(trajopt.Problem(sc, 240.0, "pf"))
    nodes = jp.grid.grids[0].nodes
    states = np.random.default_rng(0).integers(0, 169**2, size=400)
    g0, g1 = np.divmod(states, 169)
    want = get_objective("pf")(trajopt.rate_matrix(sc, np.stack([nodes[g0], nodes[g1]], 1)))
    assert same_bits(jp.rewards[states], want)
    assert same_bits(jp.rewards[states], jp.rewards[g1 * 169 + g0])  # the UAVs swapped


def test_a_wider_separation_is_kept_as_flown_and_costs() -> None:
    sc = random_scenario(
        3,
        n_ue=40,
        uavs=[
            {"start": [0, 0], "destination": [1000, 1000]},
            {"start": [500, 0], "destination": [500, 1000]},
        ],
    )
    near = trajopt.solve(sc, "dp", "sum", 160.0)
    far = trajopt.solve(sc.replace(separation=400.0), "dp", "sum", 160.0)
    assert far.stats["separation"]["min_distance_m"] >= 400.0 - TOL["separation_abs_m"]
    assert near.stats["separation"]["min_distance_m"] < 400.0  # so 400 m binds
    assert far.objective < near.objective


# ---------------------------------------------------------------- refusals
THREE = [
    {"start": [0, 0], "destination": [1000, 1000]},
    {"start": [1000, 0], "destination": [0, 1000]},
    {"start": [500, 0], "destination": [500, 1000]},
]


def test_three_uavs_are_refused_with_the_reason() -> None:
    with pytest.raises(trajopt.TrajoptError, match=r"cannot honour 3 UAVs \(it flies at most 2"):
        trajopt.solve(reference_scenario(uavs=THREE), "dp", "pf", 240.0)


def test_a_fleet_with_side_constraints_is_refused() -> None:
    sc = reference_scenario(uavs=THREE[:2])
    with pytest.raises(
        trajopt.TrajoptError, match=r"no_fly\(.*\) with several UAVs; methods that can: none"
    ):
        trajopt.solve(sc, "dp", "pf", 240.0, constraints=[trajopt.NoFly((500, 500), 100)])


def test_a_uav_off_the_grid_or_out_of_reach_is_named() -> None:
    off = [THREE[0], {"start": [1000, 50], "destination": [0, 1000]}]
    with pytest.raises(MissionError, match=r"uavs\[1\]\.start = \[1000, 50\] is not a node"):
        trajopt.solve(reference_scenario(uavs=off), "dp", "pf", 240.0)
    slow = [THREE[0], {"start": [1000, 0], "destination": [0, 1000], "v_max": 13.0}]
    with pytest.raises(MissionError, match=r"UAV 1 cannot reach its destination .* 20 steps"):
        trajopt.solve(reference_scenario(uavs=slow), "dp", "pf", 152.0)
    crawl = [THREE[0], {"start": [1000, 0], "destination": [0, 1000], "v_max": 5.0}]
    with pytest.raises(MissionError, match=r"UAV 1: no move fits in one step"):
        trajopt.solve(reference_scenario(uavs=crawl), "dp", "pf", 320.0)


def test_the_recursion_raises_without_a_joint_path() -> None:
    uavs = [
        {"start": [0.0, 0.0], "destination": [100.0, 100.0]},
        {"start": [100.0, 100.0], "destination": [0.0, 0.0]},
    ]
    jp = joint_grid_problem(trajopt.Problem(tiny_fleet(0, side_nodes=2, uavs=uavs), 8.0, "pf"))
    with pytest.raises(NoJointPath, match="least separation = 50 m apart"):
        bellman_joint(jp)
