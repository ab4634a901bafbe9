"""The comparison module: gaps, records, files, and the many-network aggregate."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import numpy as np
import pytest
from problems import random_scenario
from tolerances import TOL

import trajopt
from trajopt.cli import main
from trajopt.compare import comparison as cmp
from trajopt.motion.kinematics import LIMIT_KEYS, LIMITS_RTOL, LIMITS_SAMPLE_DT, VERDICT_KEYS
from trajopt.util.io import write_text_atomic

RECORD_KEYS = {
    "method", "status", "objective", "objective_continuous", "gap_abs", "gap_rel", "capacity",
    "outage", "max_speed", "speed_excess", "max_accel", "max_turn_rate_deg_s",
    "endpoint_error_m", "in_square", "on_time", "solve_time_s", "build_time_s", "iterations",
    "waypoints",
}  # fmt: skip


@pytest.fixture(scope="module")
def comparison() -> cmp.Comparison:
    return cmp.compare(random_scenario(11, n_mbs=3, n_ue=30), T=160.0, objective="pf")


def _rec(comp: cmp.Comparison, name: str) -> dict:
    return next(r for r in comp.records if r["method"] == name)


@pytest.mark.slow
def test_dp_row_is_the_reference(comparison: cmp.Comparison) -> None:
    dp = _rec(comparison, "dp")
    assert RECORD_KEYS <= set(dp)
    assert dp["gap_abs"] == 0.0 and dp["gap_rel"] == 0.0
    direct = trajopt.solve(comparison.scenario, T=160.0)
    assert dp["objective"] == pytest.approx(direct.objective, rel=TOL["objective_rel"])
    assert dp["status"] == "optimal" and dp["ok"]
    assert dp["in_square"] and dp["on_time"] and dp["speed_excess"] == 0.0
    assert len(dp["waypoints"]) == 160 / 8 + 1
    # per-step kinematics are the waypoints' own finite differences over delta
    v = np.diff(np.asarray(dp["waypoints"]), axis=0) / 8.0
    assert dp["max_accel_per_step"] == pytest.approx(
        np.linalg.norm(np.diff(v, axis=0), axis=1).max() / 8.0, rel=TOL["closed_form_rel"]
    )


def test_gap_sign_convention(comparison: cmp.Comparison) -> None:
    """gap = J_method - J_dp: a worse trajectory (the straight line) has a negative gap."""
    sc = comparison.scenario
    line = trajopt.PiecewiseLinear(np.linspace(sc.start, sc.destination, 21), 160.0)
    ev = trajopt.evaluate(sc, line, "pf")
    ref = comparison.results["dp"]
    assert ev.objective < ref.objective  # the DP is optimal on the grid, the line is a grid path
    res = trajopt.Result(
        method="line", status=trajopt.Status.FEASIBLE, objective_name="pf", T=160.0, dt=8.0,
        waypoints=line.waypoints, objective=ev.objective, evaluation=ev, solve_time=0.0,
    )  # fmt: skip
    rec = cmp._record("line", sc, res, ref)
    assert rec["gap_abs"] == pytest.approx(ev.objective - ref.objective, rel=TOL["objective_rel"])
    assert rec["gap_rel"] < 0
    assert rec["gap_rel"] == pytest.approx(
        rec["gap_abs"] / abs(ref.objective), rel=TOL["closed_form_rel"]
    )


@pytest.mark.skipif("mip" not in cmp.available_methods(), reason="MIP not registered yet")
def test_mip_gap_is_zero(comparison: cmp.Comparison) -> None:
    mip = _rec(comparison, "mip")
    assert mip["ok"]
    assert abs(mip["gap_rel"]) <= TOL["mip_dp_rel"]


@pytest.mark.skipif("ipopt-warm" not in cmp.available_methods(), reason="NLP not registered yet")
def test_nlp_warm_not_below_dp(comparison: cmp.Comparison) -> None:
    warm = _rec(comparison, "ipopt-warm")
    assert warm["ok"]
    assert warm["gap_abs"] >= 0.0 or warm["status"] == "below_reference"


@pytest.mark.skipif("dp+bezier" not in cmp.available_methods(), reason="Bezier not available")
def test_bezier_row_never_exceeds_v_max(comparison: cmp.Comparison) -> None:
    bez = _rec(comparison, "dp+bezier")
    assert bez["ok"]
    assert bez["speed_excess"] == 0.0


@pytest.mark.skipif("ocp" not in cmp.available_methods(), reason="OCP not registered")
def test_limits_as_flown_and_the_best_within_them(comparison: cmp.Comparison) -> None:
    sc = comparison.scenario
    limit = {"speed": sc.v_max, "accel": sc.a_max, "turn": sc.turn_rate_max_deg_s}
    column = {"speed": "max_speed", "accel": "max_accel", "turn": "max_turn_rate_deg_s"}
    for r in comparison.records:
        assert set(r["within_limits"]) == set(VERDICT_KEYS)
        # the columns and the flags by one rule: a flag is its column against the limit
        for k in LIMIT_KEYS:
            assert r[f"within_{k}"] == (r[column[k]] <= limit[k] * (1 + LIMITS_RTOL)), r
        assert r["within_square"] == r["in_square"]
        # an independent check of the acceleration flag: finite differences every 0.01 s
        traj = comparison.results[r["method"]].trajectory
        t = np.linspace(0.0, traj.T, round(traj.T / 0.01) + 1)
        v = np.diff(traj.sample(t), axis=0) / 0.01
        acc = np.linalg.norm(np.diff(v, axis=0), axis=1).max() / 0.01
        assert r["within_limits"]["accel"] == (acc <= sc.a_max * (1 + TOL["flown_fd_rel"]))
    for name in ("ocp", "ocp-ms", "dp+bezier"):
        assert all(_rec(comparison, name)["within_limits"].values()), name
    assert not all(_rec(comparison, "dp")["within_limits"].values())  # corners
    best = comparison.best_within_limits()
    ok = [r for r in comparison.records if all(r["within_limits"].values())]
    assert best["objective_continuous"] == max(r["objective_continuous"] for r in ok)
    assert best["method"] in comparison.table().splitlines()[-1]
    assert comparison.to_dict()["limits"] == {
        "v_max": sc.v_max, "a_max": sc.a_max, "turn_rate_max_deg_s": sc.turn_rate_max_deg_s,
        "sample_dt": LIMITS_SAMPLE_DT,
    }  # fmt: skip


@pytest.mark.slow
def test_outputs_json_csv_figures(comparison: cmp.Comparison, tmp_path: Path) -> None:
    paths = cmp.write_outputs([comparison], tmp_path)
    figures = {"trajectories.png", "speed.png", "kinematics.png", "convergence.png"}
    assert {p.name for p in paths} == {"compare.json", "compare.csv"} | figures
    data = json.loads((tmp_path / "compare.json").read_text())
    assert set(data) >= {"scenario", "T", "objective", "records"}
    assert data["T"] == 160.0 and data["objective"] == "pf"
    assert trajopt.Scenario.from_dict(data["scenario"]) == comparison.scenario
    assert [r["method"] for r in data["records"]] == [r["method"] for r in comparison.records]
    with (tmp_path / "compare.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(comparison.records)
    assert "waypoints" not in rows[0]
    assert float(rows[0]["objective"]) == pytest.approx(comparison.records[0]["objective"])
    for p in paths[2:]:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_interrupted_write_leaves_the_old_file(tmp_path: Path, monkeypatch) -> None:
    target = tmp_path / "compare.json"
    target.write_text('{"old": true}')

    def boom(fd: int) -> None:
        raise KeyboardInterrupt  # as if the run were killed in the middle of the write

    monkeypatch.setattr(os, "fsync", boom)
    with pytest.raises(KeyboardInterrupt):
        write_text_atomic(target, json.dumps({"new": list(range(10_000))}))
    assert json.loads(target.read_text()) == {"old": True}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["compare.json"]


def test_unknown_method_lists_valid_ones() -> None:
    with pytest.raises(trajopt.TrajoptError, match=r"valid: .*dp"):
        cmp.compare(random_scenario(0, n_ue=10), T=160.0, methods=["dp", "simplex"])


def test_infeasible_T_is_refused_before_solving() -> None:
    with pytest.raises(trajopt.MissionError, match="T_min"):
        cmp.compare(random_scenario(0, n_ue=10), T=40.0)


# Every method on three networks; test_cli_compare aggregates two networks of the DP fast.
@pytest.mark.slow
def test_aggregate_over_networks(tmp_path: Path) -> None:
    comps = cmp.compare_networks(
        3, seed=4, T=160.0, make=lambda s: trajopt.make_scenario(s, n_mbs=2, n_ue=20),
        progress=False,
    )  # fmt: skip
    agg = cmp.aggregate(comps)
    times = [c.records[0]["solve_time_s"] for c in comps]
    assert agg["dp"]["n"] == 3 and agg["dp"]["n_ok"] == 3
    assert agg["dp"]["solve_time_s"]["median"] == pytest.approx(float(np.median(times)))
    assert agg["dp"]["solve_time_s"]["worst"] == pytest.approx(max(times))
    assert agg["dp"]["gap_rel"] == {"mean": 0.0, "median": 0.0, "worst": 0.0}


def test_cli_compare(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["compare", "--seed", "2", "--T", "160", "--methods", "dp", "--no-figures",
                 "--out", str(tmp_path)])  # fmt: skip
    out = capsys.readouterr().out
    assert code == 0 and "dp" in out
    data = json.loads((tmp_path / "compare.json").read_text())
    assert data["records"][0]["objective"] == pytest.approx(
        trajopt.solve(trajopt.make_scenario(2), T=160.0).objective, rel=TOL["objective_rel"]
    )
    code = main(["compare", "--networks", "2", "--T", "160", "--methods", "dp", "--no-figures",
                 "--out", str(tmp_path / "many")])  # fmt: skip
    assert code == 0
    many = json.loads((tmp_path / "many" / "compare.json").read_text())
    assert many["n_networks"] == 2 and len(many["networks"]) == 2
    assert "dp" in many["aggregate"]


def test_repr_is_short_and_coinciding_rows_stay_visible() -> None:
    """The DP and the MIP fly the same path: the MIP is drawn dashed on top, labelled."""
    import matplotlib

    matplotlib.use("Agg")
    comp = cmp.compare(trajopt.make_scenario(seed=0), methods=["dp", "mip", "dp+bezier"])
    text = repr(comp)
    assert len(text.splitlines()) <= 3 and "dp optimal" in text
    lines = {ln.get_label(): ln for ln in comp.plot().axes[0].get_lines()}
    assert "mip (on dp)" in lines and lines["mip (on dp)"].get_linestyle() == "--"
    assert lines["dp"].get_linestyle() == "-" and lines["dp+bezier"].get_linestyle() == "-"


def test_convergence_has_ipopts_own_log(comparison: cmp.Comparison) -> None:
    """The NLP's curve carries IPOPT's smoothed objective at every iteration of every stage,
    ending at each stage's reported surrogate value."""
    c = cmp.convergence(comparison.results["ipopt-warm"])
    sm = c["smoothed"]
    stages = comparison.results["ipopt-warm"].stats["stages"]
    assert len(sm["objective"]) == sum(s["iterations"] + 1 for s in stages)
    ends = np.cumsum([s["iterations"] + 1 for s in stages]) - 1
    np.testing.assert_allclose(sm["objective"][ends], [s["surrogate"] for s in stages], rtol=1e-9)
    assert np.all(np.diff(sm["time_s"]) >= 0)
