"""The fleet's NLP (``method="ipopt"`` with ``uavs``): never below its grid start (the joint
DP of two UAVs, the heuristic of more), the separation kept as flown (sampled every 0.05 s
here, apart from the package's closed form) and every UAV's speed limit, the smoothed fleet
rates equal to the exact ones as beta sharpens and to the one-UAV surrogate for one UAV, and
what it refuses."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from problems import random_scenario, reference_scenario
from test_dp_coordinate import FIVE, sampled_separation
from tolerances import TOL

import trajopt
from trajopt.formulations.fleet_soft import fleet_link
from trajopt.formulations.soft_links import direct_link
from trajopt.methods.continuation import StageResult, keep_start
from trajopt.methods.starts import Start
from trajopt.status import Status


def sampled_max_speed(waypoints: np.ndarray, T: float) -> np.ndarray:
    """Each UAV's largest speed [m/s] over its straight segments."""
    step = T / (waypoints.shape[0] - 1)
    return np.max(np.hypot(*np.diff(waypoints, axis=0).transpose(2, 0, 1)), axis=0) / step


def check_flown(res: trajopt.Result, sc: trajopt.Scenario, T: float) -> None:
    assert res.ok, res.message
    assert sampled_separation(res.waypoints, T) >= sc.separation - TOL["separation_abs_m"]
    assert res.stats["separation"]["satisfied"]
    v = np.array([sc.v_max if u.v_max is None else u.v_max for u in sc.uavs])
    assert np.all(sampled_max_speed(res.waypoints, T) <= v * (1 + TOL["speed_rel"]))
    assert all(k["within"]["endpoints"] and k["within"]["square"] for k in res.stats["kinematics"])


@pytest.mark.parametrize(
    ("n_uav", "objective"), [(2, "pf"), pytest.param(3, "sum", marks=pytest.mark.slow)]
)
def test_the_fleet_nlp_never_ends_below_its_grid_start(n_uav: int, objective: str) -> None:
    sc = random_scenario(n_uav, n_ue=40, uavs=FIVE[:n_uav], separation=120.0)
    res = trajopt.solve(sc, "ipopt", objective, 160.0)
    start = trajopt.solve(sc, "dp" if n_uav == 2 else "dp-coordinate", objective, 160.0)
    assert res.stats["start"] == ("dp" if n_uav == 2 else "dp-coordinate")
    assert res.stats["start_objective"] == pytest.approx(start.objective, rel=TOL["objective_rel"])
    assert res.objective >= start.objective - TOL["dp_value_abs"]
    check_flown(res, sc, 160.0)


@pytest.mark.slow
def test_five_uavs_on_the_paper_network() -> None:
    sc = reference_scenario(uavs=FIVE)
    res = trajopt.solve(sc, "ipopt", "pf", 240.0)
    start = trajopt.solve(sc, "dp-coordinate", "pf", 240.0)
    assert res.objective > start.objective  # 1.1 % above the heuristic when measured
    check_flown(res, sc, 240.0)


def test_a_binding_separation_is_kept_between_the_nodes() -> None:
    """Two UAVs swapping ends along one line must pass each other: 300 m apart is a
    detour the NLP keeps as flown, sub-node points and all."""
    uavs = [{"start": [200, 500], "destination": [800, 500]},
            {"start": [800, 500], "destination": [200, 500]}]  # fmt: skip
    sc = random_scenario(5, n_ue=30, uavs=uavs, separation=300.0)
    res = trajopt.solve(sc, "ipopt", "sum", 160.0, warm_start="dp")
    check_flown(res, sc, 160.0)
    assert res.stats["separation"]["min_distance_m"] < 330.0  # it binds


def test_the_line_start_of_crossing_uavs_is_no_reference() -> None:
    """Crossing lines meet mid-square: that start keeps no separation, so it is no reference,
    and the NLP still ends apart."""
    sc = random_scenario(1, n_ue=30, uavs=FIVE[:2], separation=100.0)
    res = trajopt.solve(sc, "ipopt", "pf", 160.0, warm_start="line")
    assert res.stats["start"] == "line" and res.stats["start_keeps_limits"] is False
    check_flown(res, sc, 160.0)


def test_a_stage_below_the_start_returns_the_start() -> None:
    wp = np.zeros((3, 2, 2))
    start = Start("dp", wp, reference=-10.0)
    worse = StageResult.empty(1.0, Status.OPTIMAL, "x", 1, 0.0, "dp")
    status, _, back, message = keep_start(start, worse, "the fleet NLP")
    assert status is Status.FEASIBLE and back is wp and "the start is returned" in message
    better = StageResult(1.0, Status.OPTIMAL, "x", 1, 0.0, None, None, None, wp, 0.0, -9.0, 0.0)
    assert keep_start(start, better, "the fleet NLP") is None
    assert keep_start(Start("line", wp, None), worse, "the fleet NLP") is None


@pytest.mark.parametrize("beta", [2.0, 1e3])
def test_the_soft_fleet_rates(beta: float) -> None:
    """Sharp, the soft rates of three UAVs are the exact fleet rates; one UAV's soft state is
    the one-UAV surrogate's at any beta."""
    sc = reference_scenario(uavs=FIVE[:3])
    r = [ca.SX.sym(f"r{u}", 2) for u in range(3)]
    b = ca.SX.sym("b")
    link = fleet_link(sc, r, b)
    f = ca.Function("f", [*r, b], [link.soft_rates()])
    pos = np.random.default_rng(0).uniform(0.0, 1000.0, (3, 2))
    soft = np.asarray(f(*(pos / 1000.0), beta)).ravel()
    exact = trajopt.rate_matrix(sc, pos[None])[0]
    if beta > 100:
        assert np.allclose(soft, exact, rtol=1e-9, atol=1e-12)
    else:
        assert not np.allclose(soft, exact, rtol=1e-3)  # soft means soft
    one = reference_scenario()
    x = ca.SX.sym("x", 2)
    pair = [fleet_link(one, [x], b), direct_link(one, x, b)]
    g = ca.Function("g", [x, b], [k.expected_log_rate() for k in pair])
    a, d = (float(v) for v in g([0.3, 0.6], beta))
    assert math.isclose(a, d, rel_tol=1e-13)


def test_what_the_fleet_nlp_refuses() -> None:
    sc = reference_scenario(uavs=FIVE[:2])
    with pytest.raises(trajopt.TrajoptError, match=r"kinematic = True is an option of one UAV"):
        trajopt.solve(sc, "ipopt", "pf", 240.0, kinematic=True)
    with pytest.raises(trajopt.TrajoptError, match=r"cannot honour the objective 'p5' with sev"):
        trajopt.solve(sc, "ipopt", "p5", 240.0)
    with pytest.raises(trajopt.TrajoptError, match=r"no smooth form of the two-hop relays"):
        trajopt.solve(sc.replace(backhaul=True), "ipopt", "pf", 240.0)
    with pytest.raises(trajopt.TrajoptError, match=r"warm_start of a fleet must be one of"):
        trajopt.solve(sc, "ipopt", "pf", 240.0, warm_start="none")


def test_the_request_estimate_of_a_fleet_nlp_grows_as_u_squared() -> None:
    """The fleet's per-step Hessian grows as U^2: so does the estimate that guards a request."""
    from trajopt.util.limits import estimate_request

    one = estimate_request(reference_scenario(), 240.0, "ipopt")
    five = estimate_request(reference_scenario(uavs=FIVE), 240.0, "ipopt")
    assert five.seconds > 20 * one.seconds and five.total_bytes > one.total_bytes
