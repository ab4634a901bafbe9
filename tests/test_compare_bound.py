"""The comparison certified: with ``bound``, the upper bound on the optimum beside the rows and
each covered row's certified gap (UB - J) / |J|, in the records, the table, the CSV, the saved
comparison and on the command line; a problem the bound does not cover is said so."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from problems import random_scenario
from tolerances import TOL

import trajopt
from trajopt.cli import main
from trajopt.compare import comparison as cmp
from trajopt.compare.certify import bound_metrics

ROWS = ["dp", "ipopt-warm"]
#: Quick bound settings (20 m cells) for the comparison's tests.
QUICK = {"cell": 20.0, "min_box": 5.0, "rounds": 4}


@pytest.fixture(scope="module")
def network() -> trajopt.Scenario:
    return random_scenario(23, n_mbs=3, n_ue=20)


@pytest.fixture(scope="module")
def certified(network: trajopt.Scenario) -> cmp.Comparison:
    return cmp.compare(network, 160.0, "pf", ROWS, bound=("discrete", "continuous"),
                       bound_settings=QUICK)  # fmt: skip


def test_every_covered_row_has_its_certified_gap_on_both_metrics(
    network: trajopt.Scenario, certified: cmp.Comparison
) -> None:
    for metric, field, column in (("discrete", "objective", "certified_gap"),
                                  ("continuous", "objective_continuous",
                                   "certified_gap_continuous")):  # fmt: skip
        ub = trajopt.upper_bound(network, "pf", 160.0, metric, **QUICK)
        assert certified.bound[metric]["value"] == ub.value  # the same computation
        for r in certified.records:
            assert r["within_speed"] and r["constraints_ok"]
            want = (ub.value - r[field]) / abs(r[field])
            assert r[column] == pytest.approx(want, rel=TOL["objective_rel"])
            assert r[column] >= 0.0  # the bound is above every row
    # the NLP from the DP is no worse than the DP, so no farther from the optimum
    dp, nlp = (next(r for r in certified.records if r["method"] == n) for n in ROWS)
    assert nlp["certified_gap"] <= dp["certified_gap"]


def test_the_table_prints_the_bound_and_the_certified_gaps(certified: cmp.Comparison) -> None:
    text = certified.table()
    head = text.splitlines()[0].split()
    assert head[:6] == ["method", "status", "objective", "gap_rel", "cert_gap", "cert_cont"]
    dp_line = next(line for line in text.splitlines() if line.startswith("dp "))
    assert f"{certified.records[0]['certified_gap']:.3%}" in dp_line
    ub = certified.bound["discrete"]["value"]
    assert f"upper bound (discrete, on objective): UB = {ub:.6g}" in text
    assert "upper bound (continuous, on objective_continuous)" in text


def test_without_the_bound_nothing_changes_but_two_empty_columns(
    network: trajopt.Scenario, certified: cmp.Comparison
) -> None:
    plain = cmp.compare(network, 160.0, "pf", ROWS)
    assert plain.bound is None and "upper bound" not in plain.table()
    assert "cert_gap" not in plain.table()
    for a, b in zip(plain.records, certified.records, strict=True):
        assert a["certified_gap"] is None and a["certified_gap_continuous"] is None
        same = {k: v for k, v in a.items() if not k.startswith("certified_gap")}
        assert same.keys() <= b.keys()
        assert a["objective"] == b["objective"] and a["waypoints"] == b["waypoints"]


def test_a_saved_certified_comparison_loads_back_equal(certified: cmp.Comparison,
                                                       tmp_path: Path) -> None:  # fmt: skip
    path = tmp_path / "c.json"
    certified.save(path)
    back = cmp.load_comparison(path)
    assert back.bound == certified.bound
    assert back.records == certified.records
    assert json.loads(path.read_text())["bound"]["discrete"]["value"] == certified.bound[
        "discrete"]["value"]  # fmt: skip


def test_an_objective_the_bound_does_not_cover_is_said_so(network: trajopt.Scenario) -> None:
    obj = trajopt.weighted_pf(np.linspace(1.0, 2.0, network.n_ue))
    comp = cmp.compare(network, 160.0, obj, ["dp"], bound=True, bound_settings=QUICK)
    assert "weighted_pf" in comp.bound["discrete"]["refused"]
    assert comp.records[0]["ok"] and comp.records[0]["certified_gap"] is None
    assert "upper bound (discrete): not computed: " in comp.table()


def test_a_constrained_comparison_is_certified_against_the_posed_bound() -> None:
    sc = random_scenario(29, n_mbs=3, n_ue=20)
    zone = trajopt.NoFly(center=(500.0, 500.0), radius=150.0)
    problem = trajopt.Problem(sc, 160.0, "pf", [zone])
    comp = cmp.compare(problem, methods=ROWS, bound=True, bound_settings=QUICK)
    assert comp.bound["discrete"]["constraints"] == [[zone.label(), "cells removed"]]
    ub = trajopt.upper_bound(problem, **QUICK).value
    for r in comp.records:
        assert r["constraints_ok"] and r["certified_gap"] >= 0.0
        assert r["certified_gap"] == pytest.approx((ub - r["objective"]) / abs(r["objective"]),
                                                   rel=TOL["objective_rel"])  # fmt: skip


@pytest.mark.parametrize("bad", ["", "integral", ["discrete", "mean"]])
def test_bad_bound_metrics_are_refused_naming_the_valid_ones(bad: object) -> None:
    with pytest.raises(trajopt.TrajoptError, match="metrics among discrete, continuous"):
        bound_metrics(bad)  # type: ignore[arg-type]


@pytest.mark.slow
def test_the_cli_prints_and_writes_the_certified_gaps(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, scen = tmp_path / "out", tmp_path / "scen.json"
    random_scenario(31, n_mbs=2, n_ue=12).to_json(scen)
    code = main(["compare", str(scen), "--T", "160", "--methods", "dp", "--bound",
                 "--no-figures", "--out", str(out)])  # fmt: skip
    text = capsys.readouterr().out
    assert code == 0
    assert "cert_gap" in text.splitlines()[0] and "upper bound (discrete" in text
    rows = list(csv.DictReader((out / "compare.csv").open()))
    gap = float(rows[0]["certified_gap"])
    assert gap >= 0.0 and rows[0]["certified_gap_continuous"] == ""
    assert f"{gap:.3%}" in text
    data = json.loads((out / "compare.json").read_text())
    assert data["bound"]["discrete"]["value"] >= data["records"][0]["objective"]
    code = main(["compare", str(scen), "--bound", "mean", "--out", str(out)])
    assert code == 2 and "metrics among discrete, continuous" in capsys.readouterr().err


def test_the_aggregate_over_networks_has_the_worst_certified_gap(
    network: trajopt.Scenario, certified: cmp.Comparison
) -> None:
    from trajopt.cli.commands import _aggregate_table

    other = cmp.compare(random_scenario(24, n_mbs=3, n_ue=20), 160.0, "pf", ROWS, bound=True,
                        bound_settings=QUICK)  # fmt: skip
    agg = cmp.aggregate([certified, other])
    for name in ROWS:
        gaps = [next(r for r in c.records if r["method"] == name)["certified_gap"]
                for c in (certified, other)]  # fmt: skip
        assert agg[name]["certified_gap"]["worst"] == max(gaps)
        assert (
            agg[name]["certified_gap_continuous"]["worst"]
            == certified.records[ROWS.index(name)]["certified_gap_continuous"]
        )  # the one network certified on it
    head = _aggregate_table(agg).splitlines()[0]
    assert "cert worst" in head and "cert_cont worst" in head
    plain = _aggregate_table(cmp.aggregate([cmp.compare(network, 160.0, "pf", ["dp"])]))
    assert "cert" not in plain.splitlines()[0]
