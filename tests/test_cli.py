"""The command line: outputs, and one-line errors with exit status 2 and no traceback."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from problems import RESULT_KEYS
from tolerances import TOL

import trajopt
from trajopt.cli import main


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_scenario_then_solve_writes_the_documented_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scen, res = tmp_path / "scen.json", tmp_path / "res.json"
    code, out, _ = run(
        capsys, "scenario", "--seed", "3", "--n-mbs", "2", "--n-ue", "20", "--out", str(scen)
    )
    assert code == 0 and scen.exists()
    sc = trajopt.Scenario.from_json(scen)
    assert (sc.n_mbs, sc.n_ue) == (2, 20)
    assert sc == trajopt.make_scenario(3, n_mbs=2, n_ue=20)

    code, out, _ = run(
        capsys, "solve", str(scen), "--objective", "sum", "--T", "160", "--out", str(res)
    )
    assert code == 0
    assert "optimal" in out and "sum" in out
    data = json.loads(res.read_text())
    assert RESULT_KEYS <= set(data)
    direct = trajopt.solve(sc, objective="sum", T=160.0)
    assert data["objective"] == pytest.approx(direct.objective, rel=TOL["objective_rel"])
    np.testing.assert_allclose(data["waypoints"], direct.waypoints)
    assert len(data["waypoints"]) == 160 / 8 + 1
    assert data["dt"] == 8.0
    assert len(data["per_ue_capacity"]) == 20


def test_solve_without_scenario_is_the_paper_default(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "solve")
    assert code == 0
    expected = trajopt.solve(trajopt.make_scenario(0)).objective
    assert f"{expected:.10g}" in out


def test_uav_link_flag_changes_the_model(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    res = tmp_path / "r.json"
    assert run(capsys, "solve", "--seed", "1", "--uav-link", "fspl", "--out", str(res))[0] == 0
    fspl = trajopt.solve(trajopt.make_scenario(1).replace(uav_link="fspl"))
    assert json.loads(res.read_text())["objective"] == pytest.approx(
        fspl.objective, rel=TOL["objective_rel"]
    )


def test_physics_flags_reach_the_scenario(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    res = tmp_path / "r.json"
    argv = ["solve", "--seed", "2", "--T", "160", "--uav-link", "mixture", "--backhaul",
            "--backhaul-model", "rma", "--af", "exact", "--relay-share", "backhaul-limited",
            "--antenna", "dipole", "--smooth", "bezier", "--out", str(res)]  # fmt: skip
    assert run(capsys, *argv)[0] == 0
    sc = trajopt.make_scenario(2).replace(
        uav_link="mixture", backhaul=True, backhaul_model="rma", af="exact",
        relay_share="backhaul_limited", antenna="dipole",
    )  # fmt: skip
    direct = trajopt.solve(sc, T=160.0, smooth="bezier")
    data = json.loads(res.read_text())
    assert data["objective"] == pytest.approx(direct.objective, rel=TOL["objective_rel"])
    np.testing.assert_allclose(data["waypoints"], direct.waypoints)


@pytest.mark.skipif("ipopt" not in trajopt.METHODS, reason="NLP not registered")
def test_method_flags_reach_the_method(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    dp_json, res = tmp_path / "dp.json", tmp_path / "r.json"
    assert run(capsys, "solve", "--seed", "4", "--T", "160", "--out", str(dp_json))[0] == 0
    # the NLP warm-started from a result file equals the API called with those waypoints
    argv = ["solve", "--seed", "4", "--T", "160", "--method", "ipopt", "--warm-start",
            str(dp_json), "--max-iter", "30", "--out", str(res)]  # fmt: skip
    run(capsys, *argv)
    waypoints = json.loads(dp_json.read_text())["waypoints"]
    direct = trajopt.solve(
        trajopt.make_scenario(4), "ipopt", T=160.0, warm_start=waypoints, max_iter=30
    )
    data = json.loads(res.read_text())
    assert data["method"] == "ipopt" and data["status"] == str(direct.status)
    assert data["objective"] == pytest.approx(direct.objective, rel=TOL["objective_rel"])
    assert data["iterations"] == direct.iterations


def test_ppp_layout(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "p.json"
    assert run(capsys, "scenario", "--layout", "ppp", "--seed", "5", "--out", str(out))[0] == 0
    assert trajopt.Scenario.from_json(out) == trajopt.make_scenario(5, "ppp")


def _write(tmp_path: Path, name: str, text: str) -> str:
    p = tmp_path / name
    p.write_text(text)
    return str(p)


BAD_INPUTS = {
    "T below T_min": (["solve", "--T", "40"], "T_min"),
    "T not a number": (["solve", "--T", "abc"], "--T"),
    "T negative": (["solve", "--T", "-8"], "--T"),
    "T NaN": (["solve", "--T", "nan"], "--T"),
    "T not a multiple of delta": (["solve", "--T", "244"], "multiple of delta"),
    "T off delta, for the grid": (["solve", "--T", "237"], "232 s and 240 s are); methods that"),
    "missing file": (["solve", "does-not-exist.json"], "not found"),
    "unknown objective": (["solve", "--objective", "max"], "--objective"),
    "unknown method": (["solve", "--method", "magic"], "--method"),
    "unknown option": (["solve", "--set", "bogus=1"], "bogus"),
    "file and seed": (["solve", "x.json", "--seed", "1"], "not both"),
    "bad count": (["scenario", "--n-ue", "0", "--out", "x.json"], "--n-ue"),
    "unknown antenna": (["solve", "--antenna", "yagi"], "--antenna"),
    "shadowing without backhaul": (["solve", "--shadowing-seed", "1"], "backhaul"),
    "unknown smoother": (["solve", "--smooth", "spline"], "--smooth"),
    "option the method lacks": (["solve", "--kinematic"], "kinematic"),
    "warm start file missing": (["solve", "--warm-start", "nowhere.json"], "--warm-start"),
    "bad JSON option": (["solve", "--no-fly", "[[1,"], "--no-fly"),
    "option of the wrong type": (["solve", "--set", "spacing=abc"], "--set spacing"),
    "a number given as a JSON string": (
        ["solve", "--method", "ipopt", "--set", 'max_iter="50"'],
        "--set max-iter must be a whole number; got the string '50'; give 50",
    ),
    "a word given for a number": (
        ["solve", "--set", "spacing=fifty"],
        "--set spacing must be a number or null; got the string 'fifty'",
    ),
    "misspelt flag": (["solve", "--methd", "ipopt"], "did you mean --method?"),
    "misspelt flag of compare": (["compare", "--methd", "dp"], "did you mean --methods?"),
    "misspelt global flag": (["--debgu", "solve"], "did you mean --debug?"),
    "misspelt option": (["solve", "--set", "spacng=50"], "valid: spacing; did you mean spacing?"),
    "option nested too deeply": (["solve", "--set", "spacing=" + "[" * 100], "--set spacing"),
    "output file is a folder": (["solve", "--out", "."], "is a folder"),
    "empty list of studies": (["reproduce", "--studies", ","], "--studies"),
    "not a scheduler address": (["reproduce", "--cluster", "notaurl"], "--cluster"),
    "memory limit not a number": (["solve", "--max-memory-gb", "lots"], "--max-memory-gb"),
    "request above the memory limit": (["solve", "--max-memory-gb", "1e-6"], "limit 1e-06 GiB"),
}

BAD_FILES = {
    "malformed JSON": ('{"mbs": [[1, 2]], "ue": [[1', "not valid JSON"),
    "no MBS": ('{"mbs": [], "ue": [[1, 2]]}', "mbs"),
    "no UE": ('{"mbs": [[1, 2]], "ue": []}', "ue"),
    "missing key": ('{"mbs": [[1, 2]]}', "ue"),
    "NaN coordinate": ('{"mbs": [[NaN, 2]], "ue": [[1, 2]]}', "mbs[0]"),
    "non-numeric coordinate": ('{"mbs": [["a", 2]], "ue": [[1, 2]]}', "mbs"),
    "outside the square": ('{"mbs": [[1, 2]], "ue": [[1, 2000]]}', "ue[0]"),
    "negative power": ('{"mbs": [[1, 2]], "ue": [[1, 2]], "v_max": -1}', "v_max"),
    "not an object": ("[1, 2]", "JSON object"),
    "string coordinates": ('{"mbs": [[500, 500]], "ue": [["1", "2"]]}', "ue[0][0]"),
    "boolean coordinates": ('{"mbs": [[500, 500]], "ue": [[true, false]]}', "ue[0][0]"),
    "string power": ('{"mbs": [[1, 2]], "ue": [[1, 2]], "p_mbs_dbm": "46"}', "p_mbs_dbm"),
    "a 5000-digit number": ('{"mbs": [[1, 2]], "ue": [[1' + "0" * 5000 + ", 2]]}", "5001"),
    "nested 100000 deep": ("[" * 100_000 + "]" * 100_000, "the limit is 64"),
}


def _assert_one_line_error(code: int, out: str, err: str, needle: str) -> None:
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("trajopt: error: ")
    assert needle in lines[0]
    assert "Traceback" not in err + out


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_arguments_give_one_line(case: str, capsys: pytest.CaptureFixture[str]) -> None:
    argv, needle = BAD_INPUTS[case]
    _assert_one_line_error(*run(capsys, *argv), needle)


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_scenario_files_give_one_line(
    case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text, needle = BAD_FILES[case]
    path = _write(tmp_path, "bad.json", text)
    _assert_one_line_error(*run(capsys, "solve", path), needle)


def test_a_flag_far_from_every_flag_gets_no_guess(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run(capsys, "solve", "--zzzz")
    _assert_one_line_error(code, out, err, "unrecognized arguments: --zzzz")
    assert "did you mean" not in err


def test_solve_names_the_closest_option() -> None:
    sc = trajopt.make_scenario(seed=0)
    with pytest.raises(
        trajopt.TrajoptError, match=r"spacng; valid: spacing; did you mean spacing\?$"
    ):
        trajopt.solve(sc, "dp", spacng=50.0)
    with pytest.raises(trajopt.TrajoptError) as info:
        trajopt.solve(sc, "dp", qqqq=1)
    assert "did you mean" not in str(info.value)


def test_console_script_exits_2_without_traceback(tmp_path: Path) -> None:
    """The installed entry point, run as a process, behaves like ``main``."""
    proc = subprocess.run(
        [sys.executable, "-m", "trajopt.cli", "solve", "--T", "10"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        check=False,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().startswith("trajopt: error: T = 10 s is below T_min")
    assert "Traceback" not in proc.stderr


def test_solve_ocp_flags_and_samples(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scen, res = tmp_path / "scen.json", tmp_path / "res.json"
    trajopt.make_scenario(3, n_mbs=2, n_ue=10).to_json(scen)
    code, out, _ = run(
        capsys, "solve", str(scen), "--method", "ocp", "--T", "96", "--vehicle", "unicycle",
        "--transcription", "multiple-shooting", "--h", "4", "--sample-dt", "0.5",
        "--out", str(res),
    )  # fmt: skip
    assert code == 0, out
    data = json.loads(res.read_text())
    assert data["stats"]["vehicle"] == "unicycle" and data["stats"]["h"] == 4.0
    t = np.asarray(data["samples"]["t"])
    np.testing.assert_allclose(t, np.arange(193) * 0.5)
    pos = np.asarray(data["samples"]["position"])
    assert pos.shape == (193, 2)
    np.testing.assert_allclose(pos[::16], data["waypoints"], atol=1e-9)  # t_i = i delta
    code, _, err = run(capsys, "solve", str(scen), "--method", "ocp", "--T", "96", "--h", "0")
    assert code == 2 and "--h" in err


def test_sca_acceptance_flag_reaches_the_method(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sc = trajopt.make_scenario(1, n_mbs=2, n_ue=10)
    scen, res = tmp_path / "scen.json", tmp_path / "res.json"
    sc.to_json(scen)
    code, _, _ = run(capsys, "solve", str(scen), "--method", "sca", "--T", "96",
                     "--acceptance", "smoothed", "--out", str(res))  # fmt: skip
    assert code == 0
    direct = trajopt.solve(sc, "sca", "pf", 96.0, acceptance="smoothed")
    data = json.loads(res.read_text())
    assert data["objective"] == pytest.approx(direct.objective, rel=TOL["objective_rel"])
    assert data["stats"]["acceptance"] == "smoothed" and data["stats"]["n_rejected_exact"] == 0
    code, _, err = run(capsys, "solve", str(scen), "--method", "sca", "--T", "96",
                       "--acceptance", "strict")  # fmt: skip
    assert code == 2 and "acceptance" in err and "exact, smoothed" in err
