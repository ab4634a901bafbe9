"""Off the paper's grid (docs/offgrid.md): the continuous methods take any start and
destination in the flight square and any T >= T_min, starting from the DP on the grid fitted
to the mission (or the line); the fitted grid's DP is exact (brute force); on the paper's
grid nothing changes."""

from __future__ import annotations

import itertools
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from problems import reference_scenario, tiny_grid_scenario
from tolerances import TOL

import trajopt
from trajopt.cli import main
from trajopt.formulations.fitted_grid import FittedGrid, fitted_spacing
from trajopt.methods.dp_start import FITTED, dp_start
from trajopt.methods.steps import REFERENCE_RTOL
from trajopt.model.channel import Channel
from trajopt.motion.kinematics import kinematics
from trajopt.problem.objectives import OBJECTIVES
from trajopt.problem.problem import Problem
from trajopt.solvers.dp import bellman_joined

#: The endpoints of the task's example, off every grid of a whole number of metres but 1 m.
OFF = {"start": (37.0, 12.0), "destination": (950.0, 1010.0)}
#: (scenario overrides, T): endpoints off the grid, T no multiple of delta, and both.
CASES = {
    "off-grid ends": (OFF, 240.0),
    "T = 237 s": ({}, 237.0),
    "both": (OFF, 237.0),
}
#: Each continuous method, its options, and what it claims as flown (the verdict's keys)
#: with the metric it does not end below its start on.
CONTINUOUS = {
    "ipopt": ({}, ("speed", "square", "endpoints"), "objective"),
    "sca": ({}, ("speed", "square", "endpoints"), "objective"),
    "ocp": ({"transcription": "trapezoidal"}, ("speed", "accel", "turn", "square", "endpoints"),
            "objective_continuous"),
}  # fmt: skip


def _net(**overrides: object) -> trajopt.Scenario:
    return trajopt.make_scenario(3, n_mbs=2, n_ue=10).replace(**overrides)


def _start_value(res: trajopt.Result, metric: str) -> float:
    """The value of the start the run claims not to end below, on ``metric``."""
    return float(res.stats["start_value"] if metric == "objective_continuous"
                 else res.stats["dp_value"])  # fmt: skip


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("method", sorted(CONTINUOUS))
@pytest.mark.one_fast
def test_continuous_methods_fly_any_mission(method: str, case: str) -> None:
    overrides, T = CASES[case]
    options, claimed, metric = CONTINUOUS[method]
    sc = _net(**overrides)
    res = trajopt.solve(sc, method, "pf", T, **options)
    assert res.status is trajopt.Status.OPTIMAL, res.message
    n = math.ceil(T / sc.delta - 1e-9)
    assert res.waypoints.shape == (n + 1, 2) and res.dt == T / n
    # starts and ends at the given points, as flown
    np.testing.assert_allclose(
        res.trajectory.sample([0.0, T]), [sc.start, sc.destination], rtol=0,
        atol=TOL["position_abs"],
    )  # fmt: skip
    kin = kinematics(sc, res.trajectory)
    assert all(kin.within[k] for k in claimed), kin.within
    # every waypoint step within V_max T / N: the programme's step is the problem's
    steps = np.hypot(*np.diff(res.waypoints, axis=0).T)
    assert steps.max() <= sc.v_max * T / n * (1 + TOL["speed_rel"])
    # the exact evaluation judges the waypoints at t_i = i T / N
    rates = Channel(sc).rates(res.waypoints[:-1])
    assert res.objective == pytest.approx(float(OBJECTIVES["pf"](rates).sum()),
                                          rel=TOL["objective_rel"])  # fmt: skip
    assert res.stats["start"] == FITTED
    start = _start_value(res, metric)
    assert getattr(res.evaluation, metric) >= start - REFERENCE_RTOL * abs(start)


@pytest.mark.parametrize(
    ("T", "why"), [(240.0, "not a node of the DP grid"), (237.0, "not a whole multiple of delta")]
)
def test_the_fitted_start_is_the_dp_of_its_own_grid(T: float, why: str) -> None:
    """The fitted DP's value is the exact J of its waypoints at the problem's step, its
    path starts and ends at the mission's points and keeps V_max T / N per step; its stats
    say why the paper's grid did not serve."""
    sc = _net(**OFF)
    problem = Problem(sc, T)
    wp, reference, stats = dp_start(problem)
    assert stats["start"] == FITTED and why in stats["dp_refused"]
    assert stats["dp_grid"]["spacing_m"] == fitted_spacing(sc, problem.dt) <= sc.grid_spacing
    assert stats["dp_grid"]["step_s"] == problem.dt == T / 30
    np.testing.assert_array_equal(wp[[0, -1]], [sc.start, sc.destination])
    step = np.hypot(*np.diff(wp, axis=0).T)
    assert step.max() <= sc.v_max * problem.dt * (1 + TOL["speed_rel"])
    assert trajopt.evaluate(sc, wp, "pf", T=T).objective == pytest.approx(
        reference, rel=TOL["dp_value_rel"]
    )


def test_on_the_papers_grid_the_fitted_grid_is_the_papers() -> None:
    """At delta = 8 s, V_max delta / sqrt 2 = 100.1 m: the fitted grid is the paper's 100 m
    grid, and with the endpoints on its nodes its DP is the paper's DP, value and path."""
    sc = reference_scenario()
    problem = Problem(sc, 240.0)
    assert fitted_spacing(sc, problem.dt) == sc.grid_spacing
    joined = bellman_joined(FittedGrid.build(problem))
    dp = trajopt.solve(sc, "dp", "pf", 240.0)
    np.testing.assert_array_equal(joined.waypoints, dp.waypoints)
    assert joined.value == pytest.approx(dp.stats["dp_value"], rel=TOL["dp_value_rel"])


def test_on_the_papers_grid_the_start_is_the_papers_dp() -> None:
    """A mission on the grid, T a multiple of delta: the problem is built on its own
    scenario, the "dp" start is the DP's own path and value, and ipopt from it is ipopt from
    those waypoints, bit for bit."""
    sc = _net()
    problem = Problem(sc, 240.0)
    assert problem.whole_steps and problem.step_scenario is sc and problem.dt == sc.delta
    wp, reference, stats = dp_start(problem)
    dp = trajopt.solve(sc, "dp", "pf", 240.0)
    np.testing.assert_array_equal(wp, dp.waypoints)
    assert reference == dp.stats["dp_value"] and stats["start"] == "dp"
    a = trajopt.solve(sc, "ipopt", "pf", 240.0)
    b = trajopt.solve(sc, "ipopt", "pf", 240.0, warm_start=dp.waypoints)
    np.testing.assert_array_equal(a.waypoints, b.waypoints)
    assert a.objective == b.objective and a.stats["start"] == "dp"


def _brute_force(sc: trajopt.Scenario, T: float, objective: str) -> float:
    """The best ``C(start) + sum C(r_i)`` over every sequence of lattice nodes ``r_1 ..
    r_{N-1}`` with every step (the two joining ones included) at most ``V_max T / N``; the
    lattice ``lo + k h``, ``h = min(grid_spacing, V_max dt / sqrt 2)`` (the docs' rule)."""
    n = math.ceil(T / sc.delta - 1e-9)
    dt = T / n
    reach = sc.v_max * dt * (1 + 1e-12)
    h = min(sc.grid_spacing, sc.v_max * dt / math.sqrt(2.0))
    lo, hi = sc.flight_square
    coords = lo + h * np.arange(math.floor((hi - lo) / h + 1e-9) + 1)
    nodes = np.array(list(itertools.product(coords, coords)))
    ch, fn = Channel(sc), OBJECTIVES[objective]
    reward = fn(ch.rates(nodes))
    c_start = float(fn(ch.rates(np.asarray([sc.start])))[0])
    seqs = np.array(list(itertools.product(range(len(nodes)), repeat=n - 1)))
    pts = np.concatenate([np.broadcast_to(sc.start, (len(seqs), 1, 2)), nodes[seqs],
                          np.broadcast_to(sc.destination, (len(seqs), 1, 2))], axis=1)  # fmt: skip
    ok = np.all(np.hypot(*np.moveaxis(np.diff(pts, axis=1), -1, 0)) <= reach, axis=1)
    assert ok.sum() > 10, "the oracle's problem must have many feasible paths"
    return c_start + float(reward[seqs[ok]].sum(axis=1).max())


# the per-step ones: the DP's (an objective of the capacities, maxmin, is no sum over steps)
@pytest.mark.parametrize("objective", sorted(k for k, o in OBJECTIVES.items() if o.additive))
@pytest.mark.parametrize(
    ("ends", "T"),
    [(((37.0, 12.0), (260.0, 290.0)), 32.0), (((0.0, 0.0), (300.0, 300.0)), 38.0),
     (((150.0, 10.0), (10.0, 150.0)), 30.0)],
)  # fmt: skip
def test_fitted_dp_against_brute_force(ends: tuple, T: float, objective: str) -> None:
    """On a 4 x 4 lattice, every node sequence enumerated: the fitted DP is its optimum."""
    sc = tiny_grid_scenario(0, n_nodes=4, n_mbs=2, n_ue=10, start=ends[0], destination=ends[1])
    sol = bellman_joined(FittedGrid.build(Problem(sc, T, objective)))
    best = _brute_force(sc, T, objective)
    assert sol.value == pytest.approx(best, rel=TOL["dp_value_rel"], abs=TOL["dp_value_abs"])
    ev = trajopt.evaluate(sc, sol.waypoints, objective, T=T)
    assert ev.objective == pytest.approx(best, rel=TOL["dp_value_rel"], abs=TOL["dp_value_abs"])


def test_without_a_fitted_path_the_start_is_the_line() -> None:
    """Side constraints off the paper's grid, or a T so close to T_min that no path of the
    fitted grid arrives in time: the straight line, and why."""
    sc = _net(**OFF)
    zone = [{"type": "no_fly", "center": [500.0, 300.0], "radius": 80.0}]
    res = trajopt.solve(sc, "ipopt", "pf", 240.0, constraints=zone)
    assert (
        res.ok
        and res.stats["start"] == "line"
        and "side constraint" in (res.stats["dp_fitted_refused"])
    )
    assert res.verdicts[0].satisfied
    T = sc.t_min * 1.001
    res = trajopt.solve(sc, "sca", "pf", T)
    assert res.ok and res.stats["start"] == "line"
    assert "joins start and destination" in res.stats["dp_fitted_refused"]
    kin = kinematics(sc, res.trajectory)
    assert kin.within["speed"] and kin.within["endpoints"]


def test_below_T_min_is_refused_naming_it() -> None:
    sc = _net(**OFF)
    with pytest.raises(trajopt.MissionError, match=r"below T_min.*infeasible"):
        trajopt.solve(sc, "ipopt", "pf", sc.t_min * 0.99)


def _suggested(message: str) -> list[float]:
    """The spacings a refusal names (``spacing = 50 m or 25 m puts ...``)."""
    found = re.search(r"spacing = ([0-9.]+) m(?: or ([0-9.]+) m)? puts", message)
    return [] if found is None else [float(g) for g in found.groups() if g is not None]


@pytest.mark.parametrize(
    ("ends", "T", "options"),
    [
        (((50.0, 0.0), (1000.0, 950.0)), 240.0, {}),
        (((37.5, 12.5), (950.0, 1012.5)), 240.0, {}),
        (((50.0, 0.0), (1000.0, 950.0)), 80.0, {}),  # 10 steps: only finer grids reach
        (((0.0, 0.0), (1000.0, 1000.0)), 240.0, {"spacing": 30.0}),  # a spacing that misses
    ],
)
def test_the_dps_spacing_suggestions_solve(ends: tuple, T: float, options: dict) -> None:
    """The DP refuses endpoints off its nodes naming the nearest spacings that put them on
    nodes, and each one it names solves, from and to the given points; the refusal names
    the methods that need no grid."""
    sc = _net(start=ends[0], destination=ends[1])
    with pytest.raises(trajopt.MissionError, match="not a node of the DP grid") as info:
        trajopt.solve(sc, "dp", "pf", T, **options)
    message = str(info.value)
    assert "ipopt, ocp, sca" in message and "warm_start='line'" in message
    spacings = _suggested(message)
    assert spacings, message
    for spacing in spacings:
        res = trajopt.solve(sc, "dp", "pf", T, spacing=spacing)
        assert res.status is trajopt.Status.OPTIMAL and res.stats["grid_spacing_m"] == spacing
        np.testing.assert_allclose(res.waypoints[[0, -1]], ends, rtol=0, atol=TOL["on_node_abs"])


def test_the_dp_says_when_no_spacing_fits() -> None:
    """(37, 12) to (950, 1010): offsets 137, 112, 1050, 1110 m from the corner share no
    divisor above 1 m, whose grid is far beyond the limits; the refusal says so."""
    sc = _net(**OFF)
    with pytest.raises(trajopt.MissionError, match="no spacing within the request limits"):
        trajopt.solve(sc, "dp", "pf", 240.0)


def test_the_command_line_off_the_grid(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """An off-grid scenario file and --T 237: the DP exits 2 with one line naming the field
    and what would work; a continuous method exits 0 with the result."""
    scen, out = tmp_path / "off.json", tmp_path / "res.json"
    _net(**OFF).to_json(scen)
    for argv, needles in (
        ([str(scen)], ("start = [37, 12]", "ipopt, ocp, sca", "warm_start='line'")),
        (["--T", "237"], ("T = 237 s", "232 s and 240 s", "ipopt, ocp, sca")),
    ):
        code = main(["solve", *argv])
        _, err = capsys.readouterr()
        assert code == 2 and len(err.strip().splitlines()) == 1, err
        assert err.startswith("trajopt: error: ") and all(n in err for n in needles), err
    code = main(["solve", str(scen), "--method", "ipopt", "--T", "237", "--out", str(out)])
    capsys.readouterr()
    data = json.loads(out.read_text())
    assert code == 0 and data["ok"] and data["stats"]["start"] == FITTED
    assert data["dt"] == 237.0 / 30 and len(data["waypoints"]) == 31
    assert data["waypoints"][0] == [37.0, 12.0] and data["waypoints"][-1] == [950.0, 1010.0]


def test_capacity_floors_off_the_grid_start_from_the_fitted_dp_without_them() -> None:
    """The priced-floors start reads the paper's grid: off it, ipopt starts from the fitted
    grid's DP of the problem without the floors, claiming nothing, and keeps the floor as
    flown."""
    sc = _net(**OFF)
    floor = [{"type": "min_rate", "users": [3], "r_min": 0.02}]
    res = trajopt.solve(sc, "ipopt", "pf", 240.0, constraints=floor)
    assert res.ok and res.stats["start"] == f"{FITTED}-without-floors"
    assert "dp_value_without_floors" in res.stats and "gain_over_reference" not in res.stats
    assert res.verdicts[0].satisfied
