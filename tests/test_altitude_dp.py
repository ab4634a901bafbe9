"""The DP over the grid x altitude levels: brute force on tiny 3D grids, the 2D DP with one
level, the reference optimum, and the verdict as flown with the vertical speed."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from problems import TINY_ZONES, reference_beyond, reference_scenario, tiny_grid_scenario
from tolerances import TOL, same_bits

import trajopt
from trajopt.errors import TrajoptError
from trajopt.formulations.altitude_grid import (
    AltitudeGrid,
    AltitudeGridProblem,
    altitude_grid_problem,
)
from trajopt.formulations.grid import Grid, GridProblem
from trajopt.motion.kinematics import LIMITS_RTOL, kinematics
from trajopt.motion.trajectory import PiecewiseLinear
from trajopt.problem.problem import Problem
from trajopt.solvers.dp import bellman
from trajopt.solvers.dp_altitude import bellman_altitude
from trajopt.status import Status

ALT = {"min": 60, "max": 200, "vz_max": 5, "spacing": 20}
REL, ABS = TOL["dp_value_rel"], TOL["dp_value_abs"]


def brute_force(
    ap: AltitudeGridProblem, zone: trajopt.NoFly | None = None, budget: float = math.inf
) -> float:
    """The best sum of rewards over every sequence of joint moves from start to destination
    (with ``zone``, only those whose straight horizontal segments never enter it; with
    ``budget`` [m], only those whose 3D length is at most it)."""
    ag = ap.grid
    g, n = ag.grid, ag.grid.n
    clear = np.ones((g.n_nodes, g.n_nodes), dtype=bool)  # [tail, head]: the segment keeps out
    if zone is not None:
        tails, heads = np.divmod(np.arange(g.n_nodes**2), g.n_nodes)
        depth = zone.segment_depth(g.nodes[tails], g.nodes[heads])
        clear = (depth <= TOL["nofly_abs_m"]).reshape(g.n_nodes, g.n_nodes)
    best = -math.inf
    moves = [(int(dl), int(dx), int(dy)) for dx, dy in g.actions for dl in ag.dl]
    s_z = float(ag.levels[1] - ag.levels[0])
    for seq in itertools.product(moves, repeat=ap.n_steps):
        length = sum(math.hypot(dx * g.spacing, dy * g.spacing, dl * s_z) for dl, dx, dy in seq)
        if length > budget:
            continue
        level, node = ap.start
        total = 0.0
        for dl, dx, dy in seq:
            total += ap.rewards[level, node]
            ix, iy = divmod(node, n)
            level, ix, iy = level + dl, ix + dx, iy + dy
            if not (0 <= level < ag.n_levels and 0 <= ix < n and 0 <= iy < n):
                break
            if not clear[node, ix * n + iy]:
                break
            node = ix * n + iy
        else:
            if (level, node) == ap.destination:
                best = max(best, total)
    return best


def path_value(ap: AltitudeGridProblem, path: np.ndarray) -> float:
    return float(sum(ap.rewards[lv, nd] for lv, nd in path[:-1]))


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize(("reach", "levels"), [(1, 3), (2, 4)])
def test_dp_equals_brute_force_on_random_rewards(seed: int, reach: int, levels: int) -> None:
    rng = np.random.default_rng(seed)
    grid = Grid(0.0, 200.0, 100.0, 150.0)  # 3 x 3 nodes, the paper's nine moves
    ag = AltitudeGrid(grid, 60.0 + 20.0 * np.arange(levels), reach)
    start, dest = (int(rng.integers(levels)), 0), (int(rng.integers(levels)), 8)
    ap = AltitudeGridProblem(ag, 3, start, dest, rng.normal(size=(levels, 9)))
    sol = bellman_altitude(ap)
    assert sol.value == pytest.approx(brute_force(ap), rel=REL, abs=ABS)
    assert path_value(ap, sol.path) == pytest.approx(sol.value, rel=REL, abs=ABS)
    assert tuple(sol.path[0]) == start and tuple(sol.path[-1]) == dest
    assert np.all(np.abs(np.diff(sol.path[:, 0])) <= reach)


@pytest.mark.parametrize("objective", ["pf", "sum", "p5"])
def test_solve_equals_brute_force_on_a_tiny_network(objective: str) -> None:
    sc = tiny_grid_scenario(1, n_nodes=3, altitude={"min": 80, "max": 160, "vz_max": 2.5,
                                                    "spacing": 20}, h_uav=120.0)  # fmt: skip
    prob = Problem(sc, 3 * sc.delta, objective)
    ap = altitude_grid_problem(prob)
    assert ap.grid.reach == 1 and ap.grid.n_levels == 5
    # the rewards, independently: the objective of the rates at every (x, y, h)
    pos = np.array([[x, y, h] for h in ap.grid.levels for x, y in ap.grid.grid.nodes])
    want = prob.objective_fn(trajopt.rate_matrix(sc, pos)).reshape(5, 9)
    assert same_bits(ap.rewards, want)
    res = trajopt.solve(prob, "dp")
    assert res.ok and res.waypoints.shape == (4, 3)
    assert res.objective == pytest.approx(brute_force(ap), rel=REL, abs=ABS)


def test_one_level_is_the_2d_dp_bit_for_bit() -> None:
    sc = reference_scenario()
    prob = Problem(sc, 240.0, "pf")
    grid = Grid.from_scenario(sc)
    gp = GridProblem.build(sc, 30, lambda nodes: prob.objective_fn(prob.channel.rates(nodes)))
    flat = bellman(gp)
    ag = AltitudeGrid(grid, np.array([sc.h_uav]), 0)
    ap = AltitudeGridProblem(ag, 30, (0, gp.start), (0, gp.destination), gp.rewards[None, :])
    sol = bellman_altitude(ap)
    assert sol.value == flat.value
    assert same_bits(sol.values[:, 0, :], flat.values)
    assert np.array_equal(sol.path[:, 1], flat.path)
    assert same_bits(sol.waypoints[:, :2], flat.waypoints)


def test_no_climb_in_a_step_flies_the_fixed_height_dp() -> None:
    """vz_max so small that no step changes the level: the 2D DP at h_uav, bit for bit."""
    fixed = trajopt.solve(reference_scenario(), "dp", "pf", 240.0)
    free = trajopt.solve(reference_scenario(altitude={**ALT, "vz_max": 1.0}), "dp", "pf", 240.0)
    assert free.stats["n_level_moves"] == 1
    assert free.objective == fixed.objective
    assert same_bits(free.waypoints[:, :2], fixed.waypoints)
    assert np.all(free.waypoints[:, 2] == 120.0)


def test_the_reference_optimum_over_altitude_levels() -> None:
    ref = reference_beyond()["altitude"]["dp_T240_pf"]
    sc = reference_scenario(altitude={"min": min(ref["levels_m"]), "max": max(ref["levels_m"]),
                                      "vz_max": ref["vz_max"], "spacing": 20})  # fmt: skip
    assert sc.altitude.levels.tolist() == ref["levels_m"]
    res = trajopt.solve(sc, "dp", "pf", 240.0)
    assert res.objective == pytest.approx(ref["objective"], rel=TOL["reference_rel"])
    assert (
        res.waypoints[0].tolist() == ref["start"]
        and res.waypoints[-1].tolist() == ref["destination"]
    )
    fixed = trajopt.solve(reference_scenario(), "dp", "pf", 240.0)
    assert res.objective > fixed.objective  # the fixed height is one of its paths


def test_every_limit_holds_as_flown_with_the_vertical_speed() -> None:
    sc = reference_scenario(altitude=ALT)
    res = trajopt.solve(sc, "dp", "pf", 240.0)
    k = res.stats["kinematics"]
    assert k["vertical"]["max_vertical_speed"] <= 5.0 * (1 + LIMITS_RTOL)
    assert k["vertical"]["max_vertical_speed"] > 0  # the optimum does change its height
    kept = ("speed", "square", "endpoints", "climb", "heights", "endpoint_heights")
    assert all(k["within"][key] for key in kept)
    steps = np.diff(res.waypoints, axis=0)
    assert np.all(np.hypot(steps[:, 0], steps[:, 1]) <= sc.v_max * sc.delta)
    assert np.all(np.abs(steps[:, 2]) <= 5.0 * sc.delta)


def test_the_verdict_sees_a_climb_too_fast_and_a_height_out_of_range() -> None:
    sc = reference_scenario(altitude=ALT)
    wp = np.array([[0.0, 0.0, 120.0], [100.0, 0.0, 180.0], [100.0, 100.0, 210.0],
                   [1000.0, 1000.0, 120.0]])  # fmt: skip
    k = kinematics(sc, PiecewiseLinear(wp, 24.0))
    assert k.vertical is not None
    assert k.vertical["max_vertical_speed"] == pytest.approx(
        90.0 / 8.0, rel=TOL["closed_form_rel"]
    )  # 210 to 120 m
    assert not k.within["climb"] and not k.within["heights"] and k.within["endpoint_heights"]
    assert k.max_speed == pytest.approx(
        math.hypot(900, 900) / 8.0, rel=TOL["closed_form_rel"]
    )  # horizontal


def test_bezier_in_3d_keeps_both_speed_bounds() -> None:
    sc = reference_scenario(altitude=ALT)
    res = trajopt.solve(sc, "dp", "pf", 240.0, smooth="bezier")
    k = res.stats["kinematics"]
    assert k["derivatives"] == "analytic" or k["derivatives"] == "finite differences"
    assert k["max_speed"] <= sc.v_max and k["vertical"]["max_vertical_speed"] <= 5.0
    assert k["within"]["climb"] and k["within"]["heights"] and k["within"]["speed"]
    v = res.trajectory.velocity(np.linspace(0.0, 240.0, 4801))
    assert np.hypot(v[:, 0], v[:, 1]).max() <= sc.v_max and np.abs(v[:, 2]).max() <= 5.0


def test_methods_without_altitude_refuse_it_naming_the_dp() -> None:
    sc = reference_scenario(altitude=ALT)
    for method in ("ipopt", "sca", "ocp", "mip"):
        if trajopt.METHODS[method].altitude:
            continue
        with pytest.raises(TrajoptError, match=r"cannot honour the height as a decision.*: dp"):
            trajopt.solve(sc, method, "pf", 240.0)
    for method in ("dp", "ipopt", "mip"):
        assert trajopt.support_matrix()[method]["altitude"] == "yes; max_path_length, no_fly"
    with pytest.raises(TrajoptError, match=r"energy_budget\(.*\) with altitude"):
        trajopt.solve(sc, "dp", "pf", 240.0, constraints=[trajopt.EnergyBudget(40000.0)])
    with pytest.raises(
        TrajoptError, match=r"max_path_length\(.*\) with altitude.*: dp, ipopt, mip$"
    ):
        trajopt.solve(sc, "sca", "pf", 240.0, constraints=[trajopt.MaxPathLength(3000.0)])
    takers = "methods that can: dp, dp-coordinate, ipopt, mip$"
    for method in ("sca", "ocp"):
        with pytest.raises(TrajoptError, match=rf"no_fly\(.*\) with altitude; {takers}"):
            trajopt.solve(sc, method, "pf", 240.0, constraints=[trajopt.NoFly((500, 500), 100)])


@pytest.mark.parametrize("zone", TINY_ZONES.values(), ids=TINY_ZONES.keys())
def test_a_no_fly_zone_equals_brute_force_on_a_tiny_network(zone: trajopt.NoFly) -> None:
    sc = tiny_grid_scenario(0, n_nodes=3, altitude={"min": 80, "max": 160, "vz_max": 2.5,
                                                    "spacing": 20}, h_uav=120.0)  # fmt: skip
    prob = Problem(sc, 3 * sc.delta, "pf", constraints=(zone,))
    ap = altitude_grid_problem(prob)
    want, free = brute_force(ap, zone), brute_force(ap)
    assert math.isfinite(want) and want < free  # the zone binds (the free optimum crosses
    # the centre node on the diagonal)
    res = trajopt.solve(prob, "dp")
    assert res.ok and res.waypoints.shape == (4, 3) and res.verdicts[0].satisfied
    assert res.stats["dp_value"] == pytest.approx(want, rel=REL, abs=ABS)
    assert res.objective == pytest.approx(want, rel=REL, abs=ABS)


@pytest.mark.parametrize(
    ("zone", "budget"),
    [(None, 290.0), (None, 300.0), (TINY_ZONES["two diagonals, no node"], 345.0)],
)
def test_a_3d_path_budget_equals_brute_force_on_a_tiny_network(
    zone: trajopt.NoFly | None, budget: float
) -> None:
    """The free optimum flies 304.3 m in 3D (282.8 m in the plane); about the zone, the
    shortest path is 341.4 m and the best 350 m or more: every budget binds."""
    sc = tiny_grid_scenario(0, n_nodes=3, altitude={"min": 80, "max": 160, "vz_max": 2.5,
                                                    "spacing": 20}, h_uav=120.0)  # fmt: skip
    cons = (trajopt.MaxPathLength(budget), *([zone] if zone else []))
    prob = Problem(sc, 3 * sc.delta, "pf", constraints=cons)
    ap = altitude_grid_problem(prob)
    want = brute_force(ap, zone, budget)
    assert math.isfinite(want) and want < brute_force(ap, zone)  # the budget binds
    res = trajopt.solve(prob, "dp")
    assert res.ok and res.status is Status.OPTIMAL and all(v.satisfied for v in res.verdicts)
    assert res.stats["dp_value"] == pytest.approx(want, rel=REL, abs=ABS)
    flown = float(np.sum(np.linalg.norm(np.diff(res.waypoints, axis=0), axis=1)))
    assert flown <= budget and res.verdicts[0].value == pytest.approx(flown, rel=REL)


def test_a_3d_path_budget_below_every_path_is_infeasible() -> None:
    sc = tiny_grid_scenario(0, n_nodes=3, altitude={"min": 80, "max": 160, "vz_max": 2.5,
                                                    "spacing": 20}, h_uav=120.0)  # fmt: skip
    zone = TINY_ZONES["two diagonals, no node"]  # the shortest path is now 100 + 141.4 + 100
    for method, why in (("dp", "keeps max_path_length"), ("mip", "keeps the path budgets")):
        res = trajopt.solve(sc, method, "pf", 3 * sc.delta,
                            constraints=[trajopt.MaxPathLength(300.0), zone])  # fmt: skip
        assert res.status is Status.INFEASIBLE and why in res.message


def test_a_no_fly_zone_with_altitude_holds_as_flown_on_the_reference_network() -> None:
    sc = reference_scenario(altitude=ALT)
    free = trajopt.solve(sc, "dp", "pf", 240.0)
    zone = trajopt.NoFly((800.0, 300.0), 150.0)  # over where the free optimum hovers
    res = trajopt.solve(sc, "dp", "pf", 240.0, constraints=[zone])
    assert res.ok and res.verdicts[0].satisfied and res.waypoints.shape == (31, 3)
    pts = res.trajectory.sample(np.arange(0.0, 240.0 + 1e-9, 0.1))
    assert float(zone.depth(pts[:, :2]).max()) <= TOL["nofly_abs_m"]
    assert res.objective < free.objective  # it binds
    assert trajopt.evaluate(sc, free.waypoints).objective == free.objective
    kept = trajopt.solve(sc, "dp", "pf", 240.0, constraints=[trajopt.NoFly((500, 500), 150)])
    assert kept.objective == free.objective  # a zone the free optimum keeps costs nothing
    assert same_bits(kept.waypoints, free.waypoints)


def test_a_no_fly_zone_that_cuts_every_path_is_infeasible_with_altitude() -> None:
    sc = reference_scenario(altitude=ALT)
    wall = trajopt.NoFly(polygon=[(-150.0, 450.0), (1150.0, 450.0), (1150.0, 550.0),
                                  (-150.0, 550.0)])  # fmt: skip
    res = trajopt.solve(sc, "dp", "pf", 240.0, constraints=[wall])
    assert res.status is Status.INFEASIBLE and "clear of the no-fly zones" in res.message


def test_an_endpoint_height_off_the_levels_and_2d_waypoints_are_refused() -> None:
    sc = reference_scenario(altitude=ALT, h_uav=130.0)
    with pytest.raises(TrajoptError, match="h_uav = 130 m is not an altitude level"):
        trajopt.solve(sc, "dp", "pf", 240.0)
    with pytest.raises(TrajoptError, match=r"waypoints have shape \(N\+1, 3\)"):
        trajopt.evaluate(reference_scenario(altitude=ALT), [[0.0, 0.0], [1000.0, 1000.0]])


def test_the_request_estimate_counts_the_levels_and_their_moves() -> None:
    from trajopt.util.limits import estimate_request

    flat = estimate_request(reference_scenario(), 240.0, "dp")
    free = estimate_request(reference_scenario(altitude=ALT), 240.0, "dp")
    assert "1352 nodes" in free.detail and "45 moves" in free.detail  # 169 x 8, 9 x 5
    assert free.total_bytes > flat.total_bytes and free.seconds > flat.seconds
