"""Several UAVs with the height a decision: the fleet channel at each UAV's own height, the
coordinate descent's 3D DP against brute force, dp-coordinate, ipopt and sca on two UAVs with
every limit checked as flown on samples taken here (horizontal speed, climb rate, heights, the
horizontal separation), a climb too slow to change level giving the fixed-height fleet, and
the refusals naming the methods that take a fleet with altitude."""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
import pytest
from tolerances import TOL, same_bits

import trajopt
from trajopt.formulations.altitude_grid import AltitudeGrid, AltitudeGridProblem
from trajopt.formulations.fleet_grid import FixedOthersAltitudeProblem
from trajopt.formulations.grid import Grid
from trajopt.methods import support_matrix
from trajopt.model.channel import CHANNELS, channel_for
from trajopt.model.fleet import fleet_of
from trajopt.motion.kinematics import LIMITS_RTOL
from trajopt.solvers.dp_altitude import bellman_altitude
from trajopt.solvers.dp_altitude_masked import bellman_altitude_masked
from trajopt.solvers.dp_masked import NoMaskedPath
from trajopt.status import SOLUTION_PRESENT

ALT = {"min": 60, "max": 200, "vz_max": 5, "spacing": 20}
#: Two UAVs on a coarse grid (200 m nodes, 16 s steps, N = 6), kept 300 m apart (ipopt ends
#: 307 m apart at the closest, its separation rows near their bound).
T = 96.0
UAVS = [
    {"start": [0.0, 0.0], "destination": [0.0, 1000.0]},
    {"start": [400.0, 0.0], "destination": [1000.0, 1000.0]},
]
#: UAV 1 further off, the separation never near its bound: where the NLP of a climb of
#: micrometres follows the fixed-height one's path (near the bound the two may part for
#: different local optima).
APART = [UAVS[0], {"start": [600.0, 0.0], "destination": [1000.0, 1000.0]}]
GRID = {"grid_spacing": 200.0, "flight_square": (-200.0, 1200.0), "delta": 16.0}
REL, ABS = TOL["dp_value_rel"], TOL["dp_value_abs"]
#: The methods that fly a fleet with the height a decision, in the registry's order.
FLEET_3D = ["dp-coordinate", "ipopt", "sca"]


def fleet(seed: int = 0, **over: Any) -> trajopt.Scenario:
    params: dict[str, Any] = {"n_mbs": 2, "n_ue": 6, "uavs": UAVS, "separation": 300.0,
                              "altitude": ALT, **GRID, **over}  # fmt: skip
    return trajopt.make_scenario(seed, **params)


def as_flown(sc: trajopt.Scenario, wp: np.ndarray, dt: float = 0.05) -> dict[str, float]:
    """Every limit of a fleet flying straight between its waypoints ``(N+1, U, 3)``, on
    samples every ``dt`` seconds interpolated here (not by the package)."""
    n = wp.shape[0] - 1
    t = np.arange(0.0, T + dt / 2, dt)
    knots = np.linspace(0.0, T, n + 1)
    pos = np.stack([np.stack([np.interp(t, knots, wp[:, u, c]) for c in range(3)], axis=1)
                    for u in range(wp.shape[1])], axis=1)  # fmt: skip
    vel = np.diff(pos, axis=0) / dt
    a, b = np.triu_indices(wp.shape[1], k=1)
    rel = pos[:, a, :2] - pos[:, b, :2]
    return {
        "speed": float(np.max(np.hypot(vel[..., 0], vel[..., 1]))),
        "climb": float(np.max(np.abs(vel[..., 2]))),
        "low": float(pos[..., 2].min()),
        "high": float(pos[..., 2].max()),
        "separation": float(np.min(np.hypot(rel[..., 0], rel[..., 1]))),
        "end_heights": float(np.max(np.abs(wp[[0, -1], :, 2] - sc.h_uav))),
    }


def check_limits(sc: trajopt.Scenario, wp: np.ndarray) -> None:
    got = as_flown(sc, wp)
    slack = 1.0 + LIMITS_RTOL
    assert got["speed"] <= sc.v_max * slack
    assert got["climb"] <= sc.altitude.vz_max * slack
    assert sc.altitude.min - TOL["altitude_height_abs_m"] <= got["low"]
    assert got["high"] <= sc.altitude.max + TOL["altitude_height_abs_m"]
    assert got["separation"] >= sc.separation - TOL["separation_abs_m"]
    assert got["end_heights"] <= TOL["position_abs"]


# ---------------------------------------------------------------- the channel at a height
def test_each_uav_links_at_its_own_height() -> None:
    sc = fleet()
    pos = np.array([[[100.0, 200.0, 60.0], [900.0, 700.0, 180.0]]])
    got = channel_for(sc).powers(pos).s_uav
    alone = CHANNELS[False](fleet_of(sc).member(sc, 0))  # one UAV with the altitude key
    for u in range(2):
        assert same_bits(got[u, 0], alone.uav_power(pos[0, u])[0])
    at_h = pos.copy()
    at_h[..., 2] = sc.h_uav
    fixed = fleet(altitude=None)
    # Hata's h_b terms at an array of heights against the scalar h_uav: rounding only
    np.testing.assert_allclose(trajopt.rate_matrix(sc, at_h),
                               trajopt.rate_matrix(fixed, at_h[..., :2]),
                               rtol=TOL["closed_form_rel"], atol=0.0)  # fmt: skip
    assert not np.allclose(trajopt.rate_matrix(sc, pos), trajopt.rate_matrix(sc, at_h))


# ---------------------------------------------------------------- the 3D DP against the others
def brute_force(p: FixedOthersAltitudeProblem) -> float:
    """The best sum of per-step rewards over every sequence of allowed joint moves."""
    ag = p.grid
    g, n = ag.grid, ag.grid.n
    best = -math.inf
    moves = [(a, int(dl)) for a in range(g.actions.shape[0]) for dl in ag.dl]
    blocked = [set(zip(gs.tolist(), acts.tolist(), strict=True)) for gs, acts in p.blocked]
    for seq in itertools.product(moves, repeat=p.n_steps):
        level, node = p.start
        total = 0.0
        for i, (a, dl) in enumerate(seq):
            if (node, a) in blocked[i]:
                break
            total += p.rewards[i, level, node]
            ix, iy = divmod(node, n)
            dx, dy = g.actions[a]
            level, ix, iy = level + dl, ix + int(dx), iy + int(dy)
            if not (0 <= level < ag.n_levels and 0 <= ix < n and 0 <= iy < n):
                break
            node = ix * n + iy
        else:
            if (level, node) == p.destination:
                best = max(best, total)
    return best


@pytest.mark.parametrize("seed", range(6))  # seeds 1, 3: no path; 4, 5: the blocks bind
def test_the_masked_3d_dp_equals_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    ag = AltitudeGrid(Grid(0.0, 200.0, 100.0, 150.0), 60.0 + 20.0 * np.arange(3), 1)
    n_steps, n_a = 3, ag.grid.actions.shape[0]
    blocked = tuple(
        (rng.integers(0, 9, size=50).astype(np.intp), rng.integers(0, n_a, size=50).astype(np.intp))
        for _ in range(n_steps)
    )
    p = FixedOthersAltitudeProblem(ag, n_steps, (int(rng.integers(3)), 0), (1, 8),
                                   rng.normal(size=(n_steps, 3, 9)), blocked)  # fmt: skip
    want = brute_force(p)
    if not np.isfinite(want):
        with pytest.raises(NoMaskedPath):
            bellman_altitude_masked(p)
        return
    sol = bellman_altitude_masked(p)
    assert sol.value == pytest.approx(want, rel=REL, abs=ABS)
    walked = sum(p.rewards[i, lv, nd] for i, (lv, nd) in enumerate(sol.path[:-1]))
    assert walked == pytest.approx(sol.value, rel=REL, abs=ABS)
    for i, (_, nd) in enumerate(sol.path[:-1]):  # the path takes no blocked move
        a = int(np.flatnonzero(ag.grid.neighbours[nd] == sol.path[i + 1, 1])[0])
        assert (nd, a) not in set(zip(*map(np.ndarray.tolist, blocked[i]), strict=True))


def test_with_nothing_blocked_it_is_the_3d_dp_bit_for_bit() -> None:
    rng = np.random.default_rng(7)
    ag = AltitudeGrid(Grid(0.0, 400.0, 100.0, 150.0), 60.0 + 20.0 * np.arange(4), 2)
    rewards = rng.normal(size=(4, 25))
    empty = (np.empty(0, np.intp), np.empty(0, np.intp))
    masked = bellman_altitude_masked(FixedOthersAltitudeProblem(
        ag, 5, (1, 0), (2, 24), np.broadcast_to(rewards, (5, 4, 25)), (empty,) * 5))  # fmt: skip
    plain = bellman_altitude(AltitudeGridProblem(ag, 5, (1, 0), (2, 24), rewards))
    assert same_bits(masked.values, plain.values) and same_bits(masked.path, plain.path)


# ---------------------------------------------------------------- the methods
def test_dp_coordinate_flies_two_uavs_in_3d_within_every_limit() -> None:
    sc = fleet()
    res = trajopt.solve(sc, "dp-coordinate", "pf", T)
    assert res.status is trajopt.Status.FEASIBLE and "no optimum" in res.message
    assert res.waypoints.shape == (7, 2, 3)
    assert res.trajectory.sample(np.linspace(0.0, T, 5)).shape == (5, 2, 3)
    check_limits(sc, res.waypoints)
    assert set(np.unique(res.waypoints[..., 2])) <= set(fleet_of(sc).member(sc, 0).altitude.levels)
    assert len(set(res.waypoints[1:-1, :, 2].ravel())) > 1  # the heights are decided
    history = res.stats["history"]
    assert all(b >= a for a, b in itertools.pairwise(history))
    assert res.objective == pytest.approx(history[-1], rel=TOL["objective_rel"])
    assert res.stats["separation"]["satisfied"]
    for kin in res.stats["kinematics"]:  # the verdict per UAV carries the vertical limits
        assert kin["vertical"]["within"] == {"climb": True, "heights": True,
                                             "endpoint_heights": True}  # fmt: skip


def test_a_climb_too_slow_for_a_level_flies_the_fixed_height_fleet() -> None:
    # altitude.max must exceed altitude.min, so the degenerate range is a climb rate that
    # cannot change the level in a step (5 m in 16 s < 20 m): the levels of h_uav only
    slow = trajopt.solve(fleet(altitude={**ALT, "vz_max": 1.0}), "dp-coordinate", "pf", T)
    fixed = trajopt.solve(fleet(altitude=None), "dp-coordinate", "pf", T)
    assert same_bits(slow.waypoints[..., :2], fixed.waypoints)
    assert np.all(slow.waypoints[..., 2] == fleet().h_uav)
    assert slow.objective == pytest.approx(fixed.objective, rel=TOL["closed_form_rel"])


@pytest.mark.parametrize("method", ["ipopt", "sca"])
def test_the_continuous_methods_fly_two_uavs_in_3d_never_below_their_start(method: str) -> None:
    sc = fleet()
    res = trajopt.solve(sc, method, "pf", T)
    assert res.status in SOLUTION_PRESENT and res.waypoints.shape == (7, 2, 3)
    assert res.stats["start"] == "dp-coordinate" and res.stats["start_keeps_limits"]
    check_limits(sc, res.waypoints)
    start = trajopt.solve(sc, "dp-coordinate", "pf", T)
    assert res.stats["start_objective"] == start.objective
    assert res.objective >= start.objective - TOL["objective_rel"] * abs(start.objective)
    assert np.ptp(res.waypoints[1:-1, :, 2]) > 1.0  # the heights are decided per node
    for kin in res.stats["kinematics"]:
        assert all(kin["vertical"]["within"].values())


def test_ipopt_at_a_climb_of_micrometres_is_the_fixed_height_fleet() -> None:
    fixed_sc = fleet(altitude=None, uavs=APART)
    start = trajopt.solve(fixed_sc, "dp", "pf", T)  # the same start for both (lifted to h_uav)
    fixed = trajopt.solve(fixed_sc, "ipopt", "pf", T, warm_start=start)
    slow = trajopt.solve(fleet(altitude={**ALT, "vz_max": 1e-5}, uavs=APART), "ipopt", "pf", T,
                         warm_start=start.waypoints)  # fmt: skip
    assert fixed.status in SOLUTION_PRESENT and slow.status in SOLUTION_PRESENT
    assert slow.stats["start"] == "waypoints" and fixed.stats["start"] == "result"
    assert slow.objective == pytest.approx(fixed.objective, rel=TOL["altitude_fleet_fixed_rel"])
    np.testing.assert_allclose(slow.waypoints[..., :2], fixed.waypoints, rtol=0.0,
                               atol=TOL["altitude_fleet_fixed_m"])  # fmt: skip


@pytest.mark.parametrize("method", ["dp", "ocp"])
def test_the_methods_without_a_fleet_in_3d_refuse_naming_those_with(method: str) -> None:
    with pytest.raises(trajopt.TrajoptError) as err:
        trajopt.solve(fleet(), method, "pf", T)
    msg = str(err.value)
    assert "the height as a decision (altitude) with several UAVs" in msg
    assert msg.endswith(f"methods that can: {', '.join(FLEET_3D)}")


def test_the_support_matrix_says_which_methods_fly_a_fleet_in_3d() -> None:
    cells = {name: row["fleets"] for name, row in support_matrix().items()}
    assert [n for n, c in cells.items() if c.endswith("; altitude")] == FLEET_3D


def test_a_planar_fleet_path_is_refused_with_altitude_naming_the_shape() -> None:
    with pytest.raises(trajopt.TrajoptError, match=r"are \(x, y, h\): .* \(N\+1, 2, 3\)"):
        trajopt.evaluate(fleet(), np.zeros((7, 2, 2)), "pf", T=T)
    with pytest.raises(trajopt.TrajoptError, match=r"shape \(P, 2, 3\) \(x, y, h\)"):
        trajopt.rate_matrix(fleet(), np.zeros((4, 2, 2)))
