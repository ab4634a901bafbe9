"""Results that travel: every public result type of every method round-trips through pickle
and through lossless JSON, field by field with the zero tolerance; warm starts resample timed
input in time, so a hover keeps its duration; the OCP takes files, Results and its states."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import pickle
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from problems import REPO_ROOT, random_scenario
from tolerances import TOL, same_bits

import trajopt
from trajopt.cli import main
from trajopt.compare.comparison import compare, load_comparison
from trajopt.errors import TrajoptError
from trajopt.methods.starts import resolve_start
from trajopt.methods.steps import exact_objective
from trajopt.problem.problem import Problem
from trajopt.util.lossless import decode, encode

T = 160.0
#: Times at which a loaded trajectory must sample the same bits as the saved one.
DENSE = np.linspace(0.0, T, 1601)


@pytest.fixture(scope="module")
def small() -> trajopt.Scenario:
    return random_scenario(3, n_mbs=2, n_ue=12)


#: One run of every registered method (defaults), and the variants whose trajectory or
#: problem carries more (a Bezier curve, Hermite-Simpson's midpoint controls, the unicycle's
#: RK4 substeps, the OCP under SCA, side constraints and a parametrised objective).
RUNS: dict[str, tuple[str, dict[str, Any]]] = {
    **{name: (name, {}) for name in trajopt.METHODS},
    "dp+bezier": ("dp", {"smooth": "bezier"}),
    "ocp-hs": ("ocp", {"transcription": "hermite-simpson"}),
    "ocp-unicycle": ("ocp", {"vehicle": "unicycle", "h": 4.0}),
    "sca-ocp": ("sca", {"formulation": "ocp"}),
    "dp-posed": ("dp", {"constraints": [trajopt.NoFly(center=(500.0, 450.0), radius=120.0),
                                        trajopt.MaxPathLength(3000.0)],
                        "objective": trajopt.weighted_pf(np.linspace(0.5, 1.5, 12))}),
    "mip-posed": ("mip", {"max_hover_steps": 3}),
    "ipopt-from-result": ("ipopt", {"warm_start": "result"}),  # a Result among the options
}  # fmt: skip


@pytest.fixture(scope="module")
def results(small: trajopt.Scenario) -> dict[str, trajopt.Result]:
    out: dict[str, trajopt.Result] = {}
    dp = trajopt.solve(small, "dp", "pf", T)
    for label, (method, kw) in RUNS.items():
        kw = dict(kw)
        if kw.get("warm_start") == "result":
            kw["warm_start"] = dp
        objective = kw.pop("objective", "pf")
        out[label] = trajopt.solve(small, method, objective, T, **kw)
    return out


# ---------------------------------------------------------------------------- the oracle
def assert_same(a: Any, b: Any, where: str = "result") -> None:
    """``a`` and ``b`` equal field by field: same types, floats and arrays bit for bit
    (:func:`same_bits`), dataclasses by their fields, mappings by their items."""
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        assert list(a) == list(b), (where, list(a), list(b))
        for k in a:
            assert_same(a[k], b[k], f"{where}[{k!r}]")
        return
    assert type(a) is type(b), (where, type(a), type(b))
    if isinstance(a, float | np.floating | np.ndarray) and not (
        isinstance(a, np.ndarray) and a.dtype.kind not in "f"
    ):
        assert np.shape(a) == np.shape(b) and same_bits(a, b), (where, a, b)
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and np.array_equal(a, b), (where, a, b)
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), (where, len(a), len(b))
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, trajopt.Scenario):
        assert_same(a.to_dict(), b.to_dict(), where)
    elif isinstance(a, trajopt.Objective):
        assert a.to_dict() == b.to_dict() and a.per_step == b.per_step, where
    elif dataclasses.is_dataclass(a) and not isinstance(a, type):
        for f in dataclasses.fields(a):
            assert_same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    else:
        assert a == b, (where, a, b)


def assert_same_result(a: trajopt.Result, b: trajopt.Result) -> None:
    """Every field, the flight sampled densely, and what the evaluation computes on first use."""
    assert_same(a, b)
    if a.trajectory is not None:
        assert same_bits(a.trajectory.sample(DENSE), b.trajectory.sample(DENSE))
    if a.evaluation is not None:
        for name in ("energy_J", "path_length_m"):
            assert same_bits(getattr(a.evaluation, name), getattr(b.evaluation, name)), name
    assert a.ok == b.ok and a.constraints_ok == b.constraints_ok


@pytest.mark.parametrize("label", list(RUNS))
@pytest.mark.slow
def test_a_result_pickles(results: dict[str, trajopt.Result], label: str) -> None:
    res = results[label]
    assert res.ok, (label, res.status, res.message)
    back = pickle.loads(pickle.dumps(res))
    assert_same_result(res, back)
    # still frozen and read-only, as a fresh one
    assert isinstance(back.stats, Mapping) and not isinstance(back.stats, dict)
    with pytest.raises(TypeError):
        back.stats["x"] = 1  # type: ignore[index]
    assert not back.waypoints.flags.writeable
    assert not np.asarray(getattr(back.trajectory, "points", back.waypoints)).flags.writeable


@pytest.mark.parametrize("label", list(RUNS))
@pytest.mark.slow
def test_a_result_saves_and_loads(
    results: dict[str, trajopt.Result], label: str, tmp_path: Path
) -> None:
    res = results[label]
    path = tmp_path / "res.json"
    res.save(path)
    back = trajopt.load_result(path)
    assert_same_result(res, back)
    assert type(back.trajectory) is type(res.trajectory)
    # the file is strict JSON and keeps the CLI's keys and values (added to, not renamed)
    data = json.loads(path.read_text(), parse_constant=lambda c: pytest.fail(c))
    plain = res.to_dict()
    assert {k: data[k] for k in plain} == plain
    assert data["samples"]["t"][-1] == T and len(data["samples"]["position"]) == 161
    settings = data["settings"]
    assert settings["method"] == res.method and settings["problem"]["T"] == T
    assert len(settings["verdicts"]) == len(res.verdicts)


def test_a_result_without_a_path_travels(small: trajopt.Scenario, tmp_path: Path) -> None:
    """A presolve-infeasible result: no waypoints, no trajectory, no evaluation, its causes."""
    res = trajopt.solve(small, "dp", "pf", T, constraints=[trajopt.NoFly(center=(0, 0), radius=50)])
    assert res.status is trajopt.Status.INFEASIBLE and res.waypoints is None
    res.save(tmp_path / "r.json")
    for back in (pickle.loads(pickle.dumps(res)), trajopt.load_result(tmp_path / "r.json")):
        assert_same_result(res, back)
        assert back.trajectory is None and back.stats["infeasible_because"]


def test_the_trajectory_section_is_the_flight(results: dict[str, trajopt.Result]) -> None:
    """What each kind needs, and nothing derived: its points, control points or node data."""
    labels = ("dp", "dp+bezier", "ocp-hs")
    section = {k: results[k].to_dict(exact=True)["trajectory"] for k in labels}
    assert section["dp"]["type"] == "piecewise_linear"
    assert section["dp"]["points"] == results["dp"].waypoints.tolist()
    control = results["dp+bezier"].stats["control_points"]
    assert section["dp+bezier"]["control_points"] == control.tolist()
    ocp = results["ocp-hs"].trajectory
    assert section["ocp-hs"]["states"] == ocp.states.tolist()
    assert section["ocp-hs"]["mid_controls"] == ocp.mid_controls.tolist()
    assert section["ocp-hs"]["kind"] == "hermite-simpson" and section["ocp-hs"]["h"] == 2.0


def test_samples_export_velocities_and_the_ocp_states(results: dict[str, trajopt.Result]) -> None:
    for label in ("dp", "dp+bezier", "ocp", "ocp-unicycle"):
        res = results[label]
        s = res.samples(0.5)
        traj = res.trajectory
        assert same_bits(s["t"], np.linspace(0.0, T, 321))
        assert same_bits(s["position"], traj.sample(s["t"]))
        assert same_bits(s["velocity"], traj.velocity(s["t"]))
        if label.startswith("ocp"):
            assert same_bits(s["state"], traj.sample_state(s["t"]))
            assert same_bits(s["control"], traj.sample_control(s["t"]))
        else:
            assert "state" not in s and "control" not in s


@pytest.mark.slow
def test_cli_sample_dt_writes_a_saved_result(
    small: trajopt.Scenario, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scen, out = tmp_path / "scen.json", tmp_path / "ocp.json"
    small.to_json(scen)
    argv = ["solve", str(scen), "--method", "ocp", "--T", "160", "--sample-dt", "1", "--out"]
    assert main([*argv, str(out)]) == 0, capsys.readouterr().err
    data = json.loads(out.read_text())
    assert set(data["samples"]) == {"t", "position", "velocity", "state", "control"}
    back = trajopt.load_result(out)
    state = back.trajectory.sample_state(np.arange(161.0))
    assert same_bits(np.asarray(data["samples"]["state"]), state)


def test_load_refuses_what_is_not_a_saved_result(small: trajopt.Scenario, tmp_path: Path) -> None:
    path = tmp_path / "plain.json"
    path.write_text(json.dumps(trajopt.solve(small, "dp", "pf", T).to_dict()))
    with pytest.raises(TrajoptError, match="not a saved result"):
        trajopt.load_result(path)
    saved = trajopt.solve(small, "dp", "pf", T).to_dict(exact=True)
    path.write_text(json.dumps({**saved, "format_version": 99}))
    with pytest.raises(TrajoptError, match="version 99"):
        trajopt.load_result(path)


def test_save_refuses_what_it_cannot_write_exactly(small: trajopt.Scenario, tmp_path: Path) -> None:
    own = trajopt.Objective("mine", lambda r: np.log10(r).sum(axis=-1), "a user's own", params=None)
    res = trajopt.solve(small, "dp", own, T)
    with pytest.raises(TrajoptError, match="objective 'mine'"):
        res.save(tmp_path / "r.json")
    assert not (tmp_path / "r.json").exists()


# ---------------------------------------------------------------------------- the codec
def test_lossless_json_keeps_what_json_cannot_say() -> None:
    odd_nan = np.frombuffer(np.uint64(0x7FF8000000000001).tobytes(), dtype=np.float64)[0]
    value = {
        "floats": [0.1, -0.0, math.inf, -math.inf, math.nan, float(odd_nan), 1e-310],
        "tuple": (1, (2.5, "x")),
        "int keys": {3: "three", "$odd": 1},
        "arrays": [np.array([[1.0, np.nan], [-0.0, np.inf]]), np.zeros((0, 2)),
                   np.arange(4, dtype=np.int32), np.array([True, False])],
        "scalars": [np.float64(0.3), np.int64(7), np.bool_(True), np.float32(0.1)],
        "none": None,
    }  # fmt: skip
    text = json.dumps(encode(value), allow_nan=False)
    assert_same(decode(json.loads(text)), value)


def test_lossless_json_refuses_an_unknown_object() -> None:
    with pytest.raises(TrajoptError, match=r"stats\['f'\]\[1\].*function"):
        encode({"f": [1, len]}, where="stats")


# ---------------------------------------------------------------------------- problems
@pytest.fixture(scope="module")
def posed(small: trajopt.Scenario) -> Problem:
    return Problem(
        small,
        T,
        trajopt.energy_penalised("pf", 1e-4, trajopt.RotaryWing(p0=80.0)),
        [
            trajopt.NoFly(polygon=[(400.0, 300.0), (600.0, 320.0), (520.0, 560.0)]),
            trajopt.MinRate(0.01, users=(1, 4)),
            trajopt.EnergyBudget(1e6),
            trajopt.MaxPathLength(3000.0),
        ],
    )


def test_a_problem_pickles_and_stays_solvable(small: trajopt.Scenario, posed: Problem) -> None:
    for problem in (Problem(small, T, "pf"), posed):
        back = pickle.loads(pickle.dumps(problem))
        assert_same(problem, back, "problem")
        assert [c.to_dict() for c in back.constraints] == [c.to_dict() for c in problem.constraints]
    plain = pickle.loads(pickle.dumps(Problem(small, T, "pf")))
    # the registry's own objective, which every method recognises
    assert plain.objective_fn is trajopt.OBJECTIVES["pf"]
    assert trajopt.METHODS["ipopt"].refusal(plain) is None


def test_a_problem_file_round_trips(posed: Problem, tmp_path: Path) -> None:
    path = tmp_path / "problem.json"
    posed.to_json(path)
    back = Problem.from_json(path)
    assert_same(posed, back, "problem")
    assert back.objective_fn.energy_model == posed.objective_fn.energy_model


@pytest.mark.slow
def test_a_scenario_unpickled_in_another_process_hashes_as_there(tmp_path: Path) -> None:
    """A str's hash is seeded per process: the copy must hash its content again."""
    code = (
        "import pickle, sys; from problems import random_scenario\n"
        "if sys.argv[1] == 'dump':\n"
        "    sys.stdout.buffer.write(pickle.dumps(random_scenario(3, n_mbs=2, n_ue=12)))\n"
        "else:\n"
        "    a = pickle.loads(sys.stdin.buffer.read()); b = random_scenario(3, n_mbs=2, n_ue=12)\n"
        "    print(a == b, hash(a) == hash(b), len({a, b}))\n"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO_ROOT / "tests"), str(REPO_ROOT)])}
    dump = subprocess.run([sys.executable, "-c", code, "dump"], capture_output=True, check=True,
                          env={**env, "PYTHONHASHSEED": "1"})  # fmt: skip
    load = subprocess.run([sys.executable, "-c", code, "load"], input=dump.stdout, check=True,
                          capture_output=True, env={**env, "PYTHONHASHSEED": "2"})  # fmt: skip
    assert load.stdout.decode().split() == ["True", "True", "1"], load.stderr.decode()


# ---------------------------------------------------------------------------- comparisons
def test_a_comparison_pickles_and_saves(small: trajopt.Scenario, tmp_path: Path) -> None:
    comp = compare(small, T, methods=["dp", "dp+bezier", "mip"])
    comp.save(tmp_path / "compare.json")
    for back in (pickle.loads(pickle.dumps(comp)), load_comparison(tmp_path / "compare.json")):
        assert_same(comp.scenario, back.scenario)
        assert back.T == comp.T and back.objective == comp.objective
        assert_same(comp.records, back.records, "records")
        assert list(back.results) == list(comp.results)
        for name, res in comp.results.items():
            assert_same_result(res, back.results[name])
        assert back.table() == comp.table()


# ---------------------------------------------------------------------------- warm starts
def test_a_start_from_1s_samples_keeps_the_hover_timing(
    small: trajopt.Scenario, tmp_path: Path
) -> None:
    """The samples hold every waypoint at its time: resampled in time, the start is the
    waypoints again, bit for bit, and so is its objective; along the arc length (what a bare
    list of positions still gets) it would not be."""
    dp = trajopt.solve(small, "dp", "pf", T)
    problem = Problem(small, T, "pf")
    s = dp.samples(1.0)
    path = tmp_path / "dp.json"
    dp.save(path, sample_dt=1.0)
    old = tmp_path / "old.json"  # a result file as the CLI wrote them before: samples, no "format"
    samples = {"t": s["t"].tolist(), "position": s["position"].tolist()}
    old.write_text(json.dumps({**dp.to_dict(), "samples": samples}))
    timed = {
        "pair": (s["t"], s["position"]),
        "mapping": {"t": s["t"], "position": s["position"], "velocity": s["velocity"]},
        "saved file": path,
        "old file": str(old),
        "result": dp,
    }
    for label, ws in timed.items():
        start = resolve_start(problem, ws)
        assert same_bits(start.waypoints, dp.waypoints), label
        assert same_bits(exact_objective(problem, start.waypoints), dp.objective), label
    by_arc = resolve_start(problem, s["position"])
    assert by_arc.stats["warm_start_resampled"]["rule"].startswith("evenly spaced in arc length")
    assert exact_objective(problem, by_arc.waypoints) != dp.objective  # the hovers are lost
    res = trajopt.solve(small, "ipopt", "pf", T, warm_start=(s["t"], s["position"]))
    assert res.stats["warm_start"] == "samples"
    assert same_bits(res.stats["start_objective"], dp.objective)


def test_a_start_of_another_duration_is_mapped_in_time(small: trajopt.Scenario) -> None:
    """A start of T' seconds is flown at the same fractions of T: its waypoint at t' = i
    delta lands at t = i delta T / T' (here T' = 2 T: every other waypoint)."""
    long = trajopt.solve(small, "dp", "pf", 2 * T)
    start = resolve_start(Problem(small, T, "pf"), long)
    assert same_bits(start.waypoints, long.waypoints[::2])
    info = start.stats["warm_start_resampled"]
    assert info["time_scale"] == 0.5 and info["rule"] == "in time, linear between the samples"
    s = long.samples(1.0)
    shifted = resolve_start(Problem(small, T, "pf"), (s["t"] + 5.0, s["position"]))
    assert same_bits(shifted.waypoints, s["position"][::16])  # the samples at t' = 16 i


def test_bad_samples_are_refused(small: trajopt.Scenario) -> None:
    problem = Problem(small, T, "pf")
    xy = [[0.0, 0.0], [500.0, 500.0], [1000.0, 1000.0]]
    for t, match in (([0.0, 100.0, 50.0], "strictly increasing"),
                     ([0.0, math.nan, 160.0], "finite")):  # fmt: skip
        with pytest.raises(TrajoptError, match=match):
            resolve_start(problem, (t, xy))
    with pytest.raises(TrajoptError, match="position"):
        resolve_start(problem, {"t": [0.0, 160.0]})


@pytest.mark.slow
def test_the_ocp_takes_a_file_a_result_and_its_states(
    small: trajopt.Scenario, results: dict[str, trajopt.Result], tmp_path: Path
) -> None:
    ocp = results["ocp"]
    flown = ocp.evaluation.objective_continuous
    path = tmp_path / "ocp.json"
    ocp.save(path)
    s = ocp.samples(1.0)
    starts = {
        "file": (path, "file"),
        "result": (ocp, "trajectory"),
        "node states": (ocp.trajectory.states, "states"),
        "timed states": ((s["t"], s["state"]), "samples"),
        "samples": ({"t": s["t"], "position": s["position"], "velocity": s["velocity"]}, "samples"),
    }
    for label, (ws, name) in starts.items():
        res = trajopt.solve(small, "ocp", "pf", T, warm_start=ws)
        assert res.ok and res.stats["warm_start"] == name, (label, res.stats["warm_start"])
        if label in ("file", "result"):  # the flight itself
            assert same_bits(res.stats["start_value"], flown), label
        else:  # through its nodes' (or samples') states: the same quadratic flight
            assert res.stats["start_value"] == pytest.approx(flown, rel=TOL["hermite_flight_rel"])
    dp_file = tmp_path / "dp.json"
    results["dp"].save(dp_file)
    assert trajopt.solve(small, "ocp", "pf", T, warm_start=str(dp_file)).ok
    with pytest.raises(TrajoptError, match="no file"):
        trajopt.solve(small, "ocp", "pf", T, warm_start="nope.json")


@pytest.mark.slow
def test_cli_warm_start_file_is_read_in_time(
    small: trajopt.Scenario, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scen, dp_out, ocp_out = tmp_path / "scen.json", tmp_path / "dp.json", tmp_path / "ocp.json"
    small.to_json(scen)
    assert main(["solve", str(scen), "--T", "320", "--out", str(dp_out)]) == 0
    argv = ["solve", str(scen), "--T", "160", "--method", "ocp", "--warm-start", str(dp_out)]
    assert main([*argv, "--out", str(ocp_out)]) == 0, capsys.readouterr().err
    assert json.loads(ocp_out.read_text())["stats"]["warm_start"] == "file"
