"""What a fleet's result holds: waypoints ``(N+1, U, 2)``, its flight sampled
``(len(t), U, 2)``, each UAV's kinematic verdict against its own limits, and the separation
as flown (least distance, when, which two), kept through a save and a load."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from problems import reference_scenario
from tolerances import TOL, same_bits

import trajopt
from trajopt.methods import Method
from trajopt.motion.fleet_path import FleetPath
from trajopt.motion.fleet_verdict import closest_approach, separation
from trajopt.result import Solution
from trajopt.status import Status

T = 240.0
N = 30
STEP = T / N


def _line(a: list[float], b: list[float], n: int = N) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n + 1)[:, None]
    return np.asarray(a) + s * (np.asarray(b) - np.asarray(a))


def _flying(waypoints: np.ndarray) -> Method:
    """A method that returns ``waypoints`` whatever it is asked (it flies two UAVs)."""

    def run(problem: trajopt.Problem) -> Solution:
        return Solution(Status.OPTIMAL, waypoints=waypoints, raw_status="given")

    return Method("given", run, "returns the waypoints it was made with", max_uavs=2)


def _solve(uavs: list[dict[str, object]], wp: np.ndarray) -> trajopt.Result:
    return trajopt.solve(reference_scenario(uavs=uavs), _flying(wp), "pf", T)


PASSING = [
    {"start": [0.0, 0.0], "destination": [1000.0, 0.0]},
    {"start": [500.0, 100.0], "destination": [500.0, 100.0]},
]


def test_waypoints_trajectory_and_evaluation_are_a_fleets() -> None:
    wp = np.stack([_line([0, 0], [1000, 0]), _line([500, 100], [500, 100])], axis=1)
    res = _solve(PASSING, wp)
    assert res.ok and res.waypoints.shape == (N + 1, 2, 2)
    assert isinstance(res.trajectory, FleetPath)
    t = np.array([0.0, 12.5, 120.0, 239.0, 240.0])
    xy = res.trajectory.sample(t)
    assert xy.shape == (5, 2, 2)
    np.testing.assert_allclose(xy[:, 0], np.c_[t / T * 1000.0, 0 * t], atol=TOL["position_abs"])
    assert np.all(xy[:, 1] == [500.0, 100.0])
    assert res.samples(1.0)["position"].shape == (241, 2, 2)
    ev = trajopt.evaluate(res.problem.scenario, wp, "pf", T=T)
    assert res.objective == ev.objective and res.evaluation.capacity == ev.capacity


def test_the_separation_as_flown_is_exact() -> None:
    """UAV 0 passes the hovering UAV 1 at 100 m, abreast at t = 120 s (x = 500 m)."""
    wp = np.stack([_line([0, 0], [1000, 0]), _line([500, 100], [500, 100])], axis=1)
    sep = _solve(PASSING, wp).stats["separation"]
    assert sep == {
        "min_distance_m": 100.0,
        "at_s": 120.0,
        "pair": [0, 1],
        "limit_m": 50.0,
        "margin_m": 50.0,
        "satisfied": True,
    }


def test_crossing_uavs_break_the_separation_where_they_meet() -> None:
    uavs = [
        {"start": [0.0, 0.0], "destination": [1000.0, 1000.0]},
        {"start": [1000.0, 0.0], "destination": [0.0, 1000.0]},
    ]
    # UAV 1 a step (8 s) behind: they never meet, but pass 33 m apart mid-flight
    wp = np.stack([_line([0, 0], [1000, 1000]), _line([1000, 0], [0, 1000])], axis=1)
    wp[:, 1] = np.vstack([wp[:1, 1], wp[:-1, 1]])
    wp[-1, 1] = [0.0, 1000.0]
    res = _solve(uavs, wp)
    sep = res.stats["separation"]
    # against the flight sampled every millisecond (never below the closed form)
    t = np.linspace(0.0, T, 240_001)
    h = t[1] - t[0]
    xy = res.trajectory.sample(t)
    d = np.hypot(*(xy[:, 0] - xy[:, 1]).T)
    rel_speed = np.max(np.linalg.norm(np.diff(wp[:, 0] - wp[:, 1], axis=0), axis=1)) / STEP
    assert d.min() >= sep["min_distance_m"] - TOL["position_abs"]
    assert d.min() - sep["min_distance_m"] <= rel_speed * h / 2 + TOL["position_abs"]
    assert abs(t[np.argmin(d)] - sep["at_s"]) <= h  # the nearest sample, or its neighbour
    assert not sep["satisfied"] and sep["margin_m"] == sep["min_distance_m"] - 50.0
    assert "separation    VIOLATED" in res.summary() and "path UAV 1" in res.summary()


def test_closest_approach_against_a_sampled_interval() -> None:
    rng = np.random.default_rng(5)
    d0, d1 = rng.uniform(-300, 300, size=(2, 500, 2))
    d1[:50] = d0[:50]  # in parallel: the offset kept
    dist, tau = closest_approach(d0, d1)
    s = np.linspace(0.0, 1.0, 20_001)
    sampled = np.hypot(*(d0[:, None] + s[None, :, None] * (d1 - d0)[:, None]).transpose(2, 0, 1))
    e = d1 - d0
    assert np.all(dist <= sampled.min(axis=1) + TOL["position_abs"])
    # |d(tau)| is |e|-Lipschitz: a sample lies within half a sample step of the closest point
    reach = np.hypot(e[:, 0], e[:, 1]) * (s[1] - s[0]) / 2
    assert np.all(sampled.min(axis=1) - dist <= reach + TOL["position_abs"])
    assert np.all(tau[:50] == 0.0) and np.all((tau >= 0) & (tau <= 1))
    # inside the interval the closest point is where the relative velocity is orthogonal
    inside = (tau > 0) & (tau < 1)
    assert inside.sum() > 50
    at = d0 + tau[:, None] * e
    scale = np.hypot(d0[:, 0], d0[:, 1]) * np.hypot(e[:, 0], e[:, 1])
    ortho = np.abs(np.einsum("pc,pc->p", at, e))
    assert np.all(ortho[inside] <= TOL["closed_form_rel"] * scale[inside])


def test_each_uav_is_judged_against_its_own_limits() -> None:
    """Both fly 1414 m in 96 s (14.7 m/s): within UAV 0's 17.7 m/s, not UAV 1's 14 m/s."""
    uavs = [
        {"start": [0.0, 0.0], "destination": [1000.0, 1000.0]},
        {"start": [1000.0, 0.0], "destination": [0.0, 1000.0], "v_max": 14.0},
    ]
    head = [_line([0, 0], [1000, 1000], 12), _line([1000, 0], [0, 1000], 12)]
    wp = np.stack([np.vstack([h, np.repeat(h[-1:], 18, axis=0)]) for h in head], axis=1)
    res = _solve(uavs, wp)
    kin = res.stats["kinematics"]
    assert [k["within"]["speed"] for k in kin] == [True, False]
    speed = np.hypot(1000, 1000) / 96.0
    assert kin[0]["max_speed"] == pytest.approx(speed, rel=TOL["closed_form_rel"])
    assert kin[1]["max_speed"] == pytest.approx(speed, rel=TOL["closed_form_rel"])
    assert kin[1]["speed_excess"] == kin[1]["max_speed"] - 14.0
    assert [k["within"]["endpoints"] for k in kin] == [True, True]
    # UAV 0 at UAV 1's destination: the endpoints are each UAV's own
    swapped = trajopt.solve(reference_scenario(uavs=uavs), _flying(wp[:, ::-1]), "pf", T)
    assert [k["within"]["endpoints"] for k in swapped.stats["kinematics"]] == [False, False]


def test_a_fleet_result_saves_and_loads_exactly(tmp_path: Path) -> None:
    wp = np.stack([_line([0, 0], [1000, 0]), _line([500, 100], [500, 100])], axis=1)
    res = _solve(PASSING, wp)
    path = tmp_path / "fleet.json"
    res.save(path)
    back = trajopt.load_result(path)
    assert same_bits(back.waypoints, res.waypoints) and back.waypoints.shape == (N + 1, 2, 2)
    assert isinstance(back.trajectory, FleetPath)
    assert back.objective == res.objective
    assert back.evaluation.energy_J == res.evaluation.energy_J
    assert back.stats["separation"] == res.stats["separation"]
    assert back.stats["kinematics"] == res.stats["kinematics"]
    assert back.problem.scenario == res.problem.scenario
    saved = json.loads(path.read_text())
    assert np.array(saved["samples"]["position"]).shape == (241, 2, 2)
    assert saved["trajectory"]["type"] == "fleet_piecewise_linear"


def test_a_fleet_is_not_smoothed() -> None:
    wp = np.stack([_line([0, 0], [1000, 0]), _line([500, 100], [500, 100])], axis=1)
    with pytest.raises(trajopt.TrajoptError, match="smooths one UAV's waypoints"):
        trajopt.solve(reference_scenario(uavs=PASSING), _flying(wp), "pf", T, smooth="bezier")


def test_separation_of_three_names_the_closest_pair() -> None:
    wp = np.stack(
        [_line([0, 0], [0, 0]), _line([300, 0], [300, 0]), _line([0, 900], [360, 0])], axis=1
    )
    sep = separation(FleetPath(wp, T), 50.0)
    assert sep.pair == (1, 2) and sep.min_distance_m == pytest.approx(
        closest_approach(wp[0, 2] - wp[0, 1], wp[-1, 2] - wp[-1, 1])[0], rel=TOL["closed_form_rel"]
    )


def test_a_fleet_plots_one_line_per_uav() -> None:
    import matplotlib.pyplot as plt

    wp = np.stack([_line([0, 0], [1000, 0]), _line([500, 100], [500, 100])], axis=1)
    fig = _solve(PASSING, wp).plot()
    labels = [line.get_label() for line in fig.axes[0].get_lines()]
    assert [x for x in labels if not x.startswith("_")] == ["given, UAV 0", "given, UAV 1"]
    flown = fig.axes[0].get_lines()[0].get_xydata()
    assert flown[0].tolist() == [0.0, 0.0] and flown[-1].tolist() == [1000.0, 0.0]
    plt.close(fig)
