"""The comparison of a posed problem: side constraints judged on every row, refusals as rows,
the best row within the limits and the constraints, and the scenario file's problem on the
command line."""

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

T = 160.0
#: A zone between the start and the destination, and a budget that bends the path.
ZONE = {"type": "no_fly", "center": [500.0, 500.0], "radius": 150.0}
BUDGET = {"type": "max_path_length", "metres": 1800.0}
ROWS = ["dp", "dp+bezier", "ipopt-warm"]


@pytest.fixture(scope="module")
def problem() -> trajopt.Problem:
    return trajopt.Problem(random_scenario(11, n_mbs=3, n_ue=30), T, "pf", [ZONE, BUDGET])


@pytest.fixture(scope="module")
def posed(problem: trajopt.Problem) -> cmp.Comparison:
    return cmp.compare(problem, methods=ROWS)


def _rec(comp: cmp.Comparison, name: str) -> dict:
    return next(r for r in comp.records if r["method"] == name)


def _intrusion(waypoints: np.ndarray, T: float) -> float:
    """The deepest point of the flight inside the zone [m], by dense sampling (an oracle
    independent of the constraint's closed form)."""
    traj = trajopt.PiecewiseLinear(waypoints, T)
    p = np.asarray(traj.sample(np.linspace(0.0, T, 20_001)))
    return float(max(0.0, (ZONE["radius"] - np.hypot(*(p - ZONE["center"]).T)).max()))


def test_every_row_is_judged_or_refused(problem: trajopt.Problem, posed: cmp.Comparison) -> None:
    assert [c.type for c in posed.constraints] == ["no_fly", "max_path_length"]
    for name in ROWS:
        r = _rec(posed, name)
        why = cmp.refusal(name, problem)
        if why is not None:  # not solved: the method's reason, naming the methods that can
            assert r["status"] == cmp.REFUSED and not r["ok"] and r["verdicts"] is None
            assert "cannot honour" in r["message"] and "methods that can: " in r["message"]
            assert name not in posed.results
            continue
        res = posed.results[name]
        assert r["constraints_ok"] == res.constraints_ok
        assert [v["constraint"] for v in r["verdicts"]] == [c.label() for c in posed.constraints]
        for v, mine in zip(res.verdicts, r["verdicts"], strict=True):
            assert (mine["satisfied"], mine["value"], mine["margin"]) == (
                v.satisfied, v.value, v.margin
            )  # fmt: skip
        assert r["no_fly_value"] == r["verdicts"][0]["value"]
        assert r["max_path_length_margin"] == r["verdicts"][1]["margin"]
    # the DP honours both: its path keeps them, by an oracle of its own
    dp = _rec(posed, "dp")
    assert dp["status"] == "optimal" and dp["constraints_ok"]
    wp = np.asarray(dp["waypoints"])
    assert _intrusion(wp, T) <= TOL["position_abs"]
    length = float(np.linalg.norm(np.diff(wp, axis=0), axis=1).sum())
    assert length <= BUDGET["metres"] + TOL["position_abs"]
    assert dp["max_path_length_value"] == pytest.approx(length, rel=TOL["closed_form_rel"])


def test_the_dp_row_is_the_constrained_optimum(problem: trajopt.Problem, posed) -> None:
    """The reference is the DP of the posed problem, not of the paper's: below the free one."""
    free = trajopt.solve(problem.scenario, "dp", "pf", T)
    dp = _rec(posed, "dp")
    assert dp["objective"] == pytest.approx(
        trajopt.solve(problem, "dp").objective, rel=TOL["objective_rel"]
    )
    assert dp["objective"] < free.objective  # the free optimum crosses the zone
    assert _intrusion(free.waypoints, T) > 1.0
    assert posed.reference == "dp" and dp["gap_abs"] == 0.0


def test_a_refused_row_is_a_row_not_a_crash() -> None:
    """A user's objective without a smooth form: the DP takes it, the NLP refuses it."""
    mine = trajopt.Objective(
        "mine", per_step=lambda R: np.log10(np.maximum(R, 1e-9)).sum(axis=1), description="PF"
    )
    sc = random_scenario(3, n_mbs=2, n_ue=10)
    comp = cmp.compare(sc, T, mine, methods=["dp", "ipopt-warm"])
    nlp = _rec(comp, "ipopt-warm")
    assert nlp["status"] == cmp.REFUSED and "'ipopt' cannot honour the objective" in nlp["message"]
    assert _rec(comp, "dp")["ok"] and _rec(comp, "dp")["constraints_ok"]  # none to keep
    assert "refused: ipopt-warm: method 'ipopt' cannot honour" in comp.table()
    assert cmp.aggregate([comp])["ipopt-warm"]["n_refused"] == 1


def test_best_within_limits_means_the_constraints_too(posed: cmp.Comparison) -> None:
    best = posed.best_within_limits()
    assert best is not None and best["constraints_ok"]
    # the same records with the best one breaking a constraint: another row is the best
    broken = [dict(r, constraints_ok=False) if r is best else r for r in posed.records]
    other = cmp.Comparison(
        posed.scenario, posed.T, posed.objective, broken, posed.results, posed.constraints
    )
    new = other.best_within_limits()
    assert new is None or (new["method"] != best["method"] and new["constraints_ok"])
    assert f"best within all limits and constraints: {best['method']}" in posed.table()


def test_the_table_csv_and_json_carry_the_verdicts(posed: cmp.Comparison, tmp_path: Path) -> None:
    lines = posed.table().splitlines()
    head = lines[0].split()
    assert head[head.index("limits") + 1 : head.index("limits") + 3] == [
        "no_fly", "max_path_length"
    ]  # fmt: skip
    dp_line = next(ln for ln in lines if ln.startswith("dp "))
    margins = [v["margin"] for v in _rec(posed, "dp")["verdicts"]]
    for m in margins:
        assert f"ok {m:+.4g}" in dp_line
    assert any(ln.startswith("no_fly: no_fly(center=[500, 500], radius=150)") for ln in lines)
    cmp.write_outputs([posed], tmp_path, figures=False)
    with (tmp_path / "compare.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == cmp.csv_columns(posed.constraints)
    assert {"no_fly_satisfied", "no_fly_value", "no_fly_margin"} <= set(rows[0])
    by = {r["method"]: r for r in rows}
    assert float(by["dp"]["no_fly_margin"]) == margins[0]
    data = json.loads((tmp_path / "compare.json").read_text())
    assert [c["key"] for c in data["constraints"]] == ["no_fly", "max_path_length"]
    assert data["gap_reference"] == "dp"
    assert data["records"][0]["verdicts"][1]["unit"] == "m"


def test_keys_number_repeated_types() -> None:
    zones = trajopt.Problem(
        random_scenario(3, n_mbs=2, n_ue=10), T, "pf",
        [ZONE, {**ZONE, "center": [300.0, 700.0], "radius": 50.0}, BUDGET],
    ).constraints  # fmt: skip
    assert cmp.constraint_keys(zones) == ["no_fly_1", "no_fly_2", "max_path_length"]
    assert cmp.csv_columns(zones)[-3:] == [
        "max_path_length_satisfied", "max_path_length_value", "max_path_length_margin"
    ]  # fmt: skip


def test_the_reference_where_the_dp_refuses() -> None:
    """A rate floor the grid's DP cannot hold: the DP row is refused, the MIP (the grid's
    optimum too) is the reference where it takes the problem, else there is none."""
    problem = trajopt.Problem(
        random_scenario(3, n_mbs=2, n_ue=10), 80.0, "pf", [trajopt.MinRate(0.01, users=[0])]
    )
    assert cmp.refusal("dp", problem) is not None
    comp = cmp.compare(problem, methods=["dp", "mip"])
    assert _rec(comp, "dp")["status"] == cmp.REFUSED
    if cmp.refusal("mip", problem) is None:
        assert comp.reference == "mip" and _rec(comp, "mip")["gap_abs"] == 0.0
    else:
        assert comp.reference is None
        assert all(r["gap_abs"] is None for r in comp.records)


def test_save_and_load_keep_the_problem(posed: cmp.Comparison, tmp_path: Path) -> None:
    posed.save(tmp_path / "c.json")
    back = cmp.load_comparison(tmp_path / "c.json")
    assert [c.to_dict() for c in back.constraints] == [c.to_dict() for c in posed.constraints]
    assert back.reference == posed.reference and back.records == posed.records


def test_a_problem_takes_its_parts_from_itself(problem: trajopt.Problem) -> None:
    with pytest.raises(trajopt.TrajoptError, match="takes T from the Problem"):
        cmp.compare(problem, T=240.0)


def test_cli_compare_reads_the_problem_from_the_file(tmp_path: Path, capsys) -> None:
    sc = random_scenario(11, n_mbs=3, n_ue=30)
    path = tmp_path / "scen.json"
    path.write_text(json.dumps({**sc.to_dict(), "T": T, "objective": "sum",
                                "constraints": [ZONE, BUDGET]}))  # fmt: skip
    out = tmp_path / "out"
    code = main(["compare", str(path), "--methods", "dp,ipopt-warm", "--no-figures",
                 "--out", str(out)])  # fmt: skip
    printed = capsys.readouterr().out
    assert code == 0, printed  # a refused row is no failure
    data = json.loads((out / "compare.json").read_text())
    assert data["objective"] == "sum" and data["T"] == T
    assert [c["type"] for c in data["constraints"]] == ["no_fly", "max_path_length"]
    direct = trajopt.solve(trajopt.Problem(sc, T, "sum", [ZONE, BUDGET]), "dp")
    assert data["records"][0]["objective"] == pytest.approx(
        direct.objective, rel=TOL["objective_rel"]
    )
    assert "no_fly" in printed.splitlines()[0]
    # the flags take precedence over the file's
    assert main(["compare", str(path), "--objective", "pf", "--methods", "dp", "--no-figures",
                 "--out", str(out)]) == 0  # fmt: skip
    assert json.loads((out / "compare.json").read_text())["objective"] == "pf"


def test_the_turn_column_and_its_flag_by_one_rule(posed: cmp.Comparison) -> None:
    """The table's turn rate is the verdict's column, marked ! exactly where its flag says
    the limit is broken."""
    lines = {ln.split()[0]: ln for ln in posed.table().splitlines()[2:]}
    width = len(posed.table().splitlines()[0].split("turn")[0]) + len("turn")
    for r in posed.records:
        if r["max_turn_rate_deg_s"] is None:
            continue
        cell = lines[r["method"]][width - 8 : width + 1].strip()
        assert float(cell.rstrip("!")) == round(r["max_turn_rate_deg_s"], 1)
        assert cell.endswith("!") == (not r["within_turn"])
