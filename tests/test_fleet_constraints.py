"""Side constraints for every UAV of a fleet: the joint DP with a no-fly zone equal to brute
force over every joint path that keeps the separation and the zone (both judged here, apart
from the package), the heuristic and the fleet's NLP keeping the zone as flown (sampled every
0.05 s here), the fleet's NLP keeping an energy budget for each UAV, the verdicts naming the
UAV, and what is still refused."""

from __future__ import annotations

import math

import numpy as np
import pytest
from problems import random_scenario, reference_scenario
from test_dp_coordinate import FIVE
from test_dp_joint import close, least_distance, rewards_by_rates, tiny_fleet, uav_paths
from test_fleet_nlp import check_flown
from tolerances import TOL

import trajopt
from trajopt.compare import compare
from trajopt.formulations.fleet_sca import zone_rows
from trajopt.motion.energy import energy


def segment_clearance(p0: np.ndarray, p1: np.ndarray, c: np.ndarray) -> float:
    """The least distance [m] from ``c`` to the segment ``p0 -> p1``."""
    e = p1 - p0
    t = 0.0 if not e.any() else min(1.0, max(0.0, float((c - p0) @ e) / float(e @ e)))
    return float(np.hypot(*(p0 + t * e - c)))


def brute_force_with_zone(sc: trajopt.Scenario, n: int, reward: dict, c, r: float) -> float:
    lo, h = sc.flight_square[0], sc.grid_spacing
    c = np.asarray(c, dtype=float)

    def clear(xy: np.ndarray) -> bool:
        return all(segment_clearance(xy[i], xy[i + 1], c) >= r - 1e-9 for i in range(n))

    ps = [p for p in uav_paths(sc, 0, n) if clear(lo + h * np.array(p, dtype=float))]
    qs = [q for q in uav_paths(sc, 1, n) if clear(lo + h * np.array(q, dtype=float))]
    best = -math.inf
    for p in ps:
        xy_p = lo + h * np.array(p, dtype=float)
        for q in qs:
            xy_q = lo + h * np.array(q, dtype=float)
            if all(least_distance(xy_p[i], xy_p[i + 1], xy_q[i], xy_q[i + 1])
                   >= sc.separation - TOL["separation_abs_m"] for i in range(n)):  # fmt: skip
                best = max(best, sum(reward[(p[i], q[i])] for i in range(n)))
    return best


def sampled_intrusion(waypoints: np.ndarray, T: float, c, r: float, dt: float = 0.05) -> float:
    """The deepest any UAV flies into the disc [m], sampled every ``dt`` seconds."""
    n = waypoints.shape[0] - 1
    t = np.arange(0.0, T + dt / 2, dt)
    knots = np.linspace(0.0, T, n + 1)
    deepest = -np.inf
    for u in range(waypoints.shape[1]):
        x = np.interp(t, knots, waypoints[:, u, 0]) - c[0]
        y = np.interp(t, knots, waypoints[:, u, 1]) - c[1]
        deepest = max(deepest, float(np.max(r - np.hypot(x, y))))
    return deepest


@pytest.mark.parametrize(("uav", "radius", "shift"), [(0, 30.0, 0.0), (1, 45.0, 40.0)])
def test_the_joint_dp_with_a_zone_equals_brute_force(uav: int, radius: float, shift: float) -> None:
    """A zone on a node of the free optimum (or beside it, over its moves only) binds."""
    sc, n_steps = tiny_fleet(3), 4
    free = trajopt.solve(sc, "dp", "sum", n_steps * sc.delta)
    center = tuple(free.waypoints[2, uav] + [0.0, shift])
    zone = trajopt.NoFly(center=center, radius=radius)
    best = brute_force_with_zone(sc, n_steps, rewards_by_rates(sc, "sum"), center, radius)
    assert math.isfinite(best)
    res = trajopt.solve(sc, "dp", "sum", n_steps * sc.delta, constraints=[zone])
    assert res.ok and close(res.objective, best)
    assert res.verdicts[0].satisfied and res.stats["separation"]["satisfied"]
    assert free.objective > res.objective  # the zone binds


ZONE = trajopt.NoFly(center=(500.0, 500.0), radius=150.0)


@pytest.mark.parametrize(
    "method",
    ["dp-coordinate", pytest.param("ipopt", marks=pytest.mark.slow),
     pytest.param("sca", marks=pytest.mark.slow)],
)  # fmt: skip
def test_three_uavs_keep_out_of_the_zone_as_flown(method: str) -> None:
    sc = random_scenario(3, n_ue=40, uavs=FIVE[:3], separation=120.0)
    res = trajopt.solve(sc, method, "pf", 160.0, constraints=[ZONE])
    assert res.ok and res.verdicts[0].satisfied
    assert sampled_intrusion(res.waypoints, 160.0, (500.0, 500.0), 150.0) <= 1e-6
    check_flown(res, sc, 160.0)
    if method != "dp-coordinate":  # never below its start, which kept the zone
        start = trajopt.solve(sc, "dp-coordinate", "pf", 160.0, constraints=[ZONE])
        assert res.objective >= start.objective - TOL["dp_value_abs"]


@pytest.mark.parametrize("seed", range(3))
def test_the_sca_zone_rows_are_an_inner_approximation(seed: int) -> None:
    """The incumbent keeps its own rows, and every point on the side of a row's half-plane
    that the row asks for is outside the disc (rows relaxed at points inside their margin
    ask for no more than where those points are)."""
    rng = np.random.default_rng(seed)
    path_km = rng.uniform(0.2, 0.8, (6, 2))
    path_km[0], path_km[-1] = (0.0, 0.0), (1.0, 1.0)
    a, off, rhs = zone_rows(ZONE.halfplanes, path_km, 4, 0.002)
    assert np.all(off >= rhs)
    q = rng.uniform(0.0, 1000.0, (4000, 2))
    c = np.array(ZONE.center)
    full = np.flatnonzero(rhs < off)  # rows at b + margin, not relaxed
    assert full.size >= 4
    for j in full:
        kept = q[q @ a[j] >= 1000.0 * rhs[j]]
        assert np.all(np.hypot(*(kept - c).T) >= ZONE.radius - 1e-9)


def test_a_zone_over_a_uavs_start_is_infeasible_naming_it() -> None:
    sc = reference_scenario(uavs=FIVE[:2])
    res = trajopt.solve(sc, "dp", "pf", 240.0,
                        constraints=[trajopt.NoFly(center=(1000, 0), radius=50)])  # fmt: skip
    assert res.status is trajopt.Status.INFEASIBLE and "UAV 1's start" in res.message


@pytest.mark.slow
def test_the_fleet_nlp_keeps_an_energy_budget_for_each_uav() -> None:
    sc = random_scenario(2, n_ue=40, uavs=FIVE[:2], separation=120.0)
    free = trajopt.solve(sc, "ipopt", "pf", 160.0)
    model = trajopt.EnergyBudget(1.0).model
    spent = [energy(free.trajectory.member(u), model) for u in range(2)]
    budget = trajopt.EnergyBudget(0.995 * min(spent))  # binds on both UAVs
    res = trajopt.solve(sc, "ipopt", "pf", 160.0, constraints=[budget])
    assert res.ok and res.verdicts[0].satisfied
    for u in range(2):
        assert energy(res.trajectory.member(u), model) <= budget.joules * (1 + 1e-9)
    assert res.objective < free.objective
    check_flown(res, sc, 160.0)
    too_small = trajopt.EnergyBudget(1000.0)
    out = trajopt.solve(sc, "ipopt", "pf", 160.0, constraints=[too_small])
    assert out.status is trajopt.Status.INFEASIBLE and "UAV 0's trajectory" in out.message


def test_what_a_fleet_still_refuses() -> None:
    sc = reference_scenario(uavs=FIVE[:2])
    with pytest.raises(trajopt.TrajoptError, match=r"max_path_length.* with several UAVs"):
        trajopt.solve(sc, "dp", "pf", 240.0, constraints=[trajopt.MaxPathLength(2000.0)])
    with pytest.raises(trajopt.TrajoptError, match=r"energy_budget.* with several UAVs"):
        trajopt.solve(sc, "dp", "pf", 240.0, constraints=[trajopt.EnergyBudget(30000.0)])
    with pytest.raises(trajopt.TrajoptError, match=r"cannot honour the constraint energy_budget"):
        trajopt.solve(sc, "dp-coordinate", "pf", 240.0,
                      constraints=[trajopt.EnergyBudget(30000.0)])  # fmt: skip


def test_the_grid_methods_refuse_a_fleets_energy_budget_naming_those_that_keep_it() -> None:
    """Neither the joint DP nor the heuristic keeps a budget per UAV on the grid: each
    refuses before solving, in one line naming exactly the methods whose ``fleets`` cell
    takes the budget; a comparison reports the rows refused, with no result."""
    sc = reference_scenario(uavs=FIVE[:2])
    budget = trajopt.EnergyBudget(30000.0)
    keep = [m for m, row in trajopt.support_matrix().items()
            if "energy_budget" in row["fleets"].partition(";")[2]]  # fmt: skip
    assert keep == ["ipopt", "ocp", "sca"]
    for method in ("dp", "dp-coordinate"):
        with pytest.raises(trajopt.TrajoptError) as exc:
            trajopt.solve(sc, method, "pf", 240.0, constraints=[budget])
        message = str(exc.value)
        assert "\n" not in message and f"method {method!r} cannot honour" in message
        assert message.endswith("methods that can: " + ", ".join(keep))
    comp = compare(sc, T=240.0, methods=["dp-coordinate"], constraints=[budget])
    assert comp.results == {} and comp.reference is None
    assert [r["status"] for r in comp.records] == ["refused", "refused"]
    assert all(r["message"].endswith(", ".join(keep)) for r in comp.records)
