"""Posing a problem: Problem and the short form, methods as objects, refusals that name the
methods that would take the problem, problem files at the command line, the support matrix,
and the worked example of docs/posing.md (run as written)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from problems import REPO_ROOT

import trajopt
from trajopt.cli import main
from trajopt.methods import METHODS, SUPPORT_COLUMNS, support_matrix
from trajopt.status import Status

ZONE = {"type": "no_fly", "center": [500, 500], "radius": 150}


def test_a_problem_and_the_short_form_solve_alike() -> None:
    sc = trajopt.make_scenario(0)
    zone = trajopt.NoFly(center=(500, 500), radius=150)
    a = trajopt.solve(trajopt.Problem(sc, 240.0, "sum", [zone]), method="dp")
    b = trajopt.solve(sc, method=METHODS["dp"], objective="sum", T=240.0, constraints=[ZONE])
    assert a.objective == b.objective and a.status is b.status is Status.OPTIMAL
    assert (a.waypoints == b.waypoints).all()
    assert len(a.verdicts) == 1 and a.verdicts[0].satisfied
    assert a.to_dict()["constraints"][0]["constraint"] == zone.label()
    assert "constraint    no_fly" in a.summary()


def test_a_problem_takes_no_second_statement_of_its_parts() -> None:
    prob = trajopt.Problem(trajopt.make_scenario(0), 240.0)
    with pytest.raises(trajopt.TrajoptError, match="takes objective from the Problem"):
        trajopt.solve(prob, "dp", objective="sum")
    with pytest.raises(trajopt.TrajoptError, match="needs a Problem or a Scenario"):
        trajopt.solve("scenario.json", "dp")  # type: ignore[arg-type]
    with pytest.raises(trajopt.TrajoptError, match="needs a Scenario"):
        trajopt.Problem(None, 240.0)  # type: ignore[arg-type]


@pytest.mark.parametrize("method", sorted(set(METHODS) - {"dp"}))
def test_a_method_refuses_what_it_cannot_honour_and_names_who_can(method: str) -> None:
    sc = trajopt.make_scenario(0)
    matrix = support_matrix()
    if matrix[method]["no_fly"] == "yes":
        pytest.skip(f"{method} honours no-fly zones")
    takers = [m for m, row in matrix.items() if row["no_fly"] == "yes"]
    with pytest.raises(trajopt.TrajoptError) as err:
        trajopt.solve(sc, method, constraints=[ZONE])
    assert f"method {method!r} cannot honour the constraint no_fly" in str(err.value)
    assert str(err.value).endswith("methods that can: " + ", ".join(takers))


def test_an_objective_a_method_lacks_is_refused() -> None:
    sc = trajopt.make_scenario(0)
    mine = trajopt.Objective("mine", lambda r: r.min(axis=-1), "the least rate")
    dp = trajopt.solve(sc, "dp", mine, 240.0)  # the grid takes any per-step law
    assert dp.status is Status.OPTIMAL and dp.objective_name == "mine"
    with pytest.raises(trajopt.TrajoptError, match="cannot honour the objective 'mine'"):
        trajopt.solve(sc, "ipopt", mine, 240.0)
    with pytest.raises(trajopt.TrajoptError, match="energy-penalised"):
        trajopt.solve(sc, "mip", trajopt.energy_penalised("pf", 1e-3), 240.0)


def test_the_support_matrix_is_the_registry() -> None:
    matrix = support_matrix()
    assert list(matrix) == list(METHODS)
    for name, row in matrix.items():
        m = METHODS[name]
        assert set(row) == set(SUPPORT_COLUMNS)
        for c in SUPPORT_COLUMNS[:4]:
            assert (row[c] == "yes") == (c in m.constraints)
    assert matrix["dp"]["no_fly"] == "yes" and matrix["dp"]["min_rate"] == "no"


def test_cli_methods_prints_the_matrix(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["methods"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].split() == ["method", *SUPPORT_COLUMNS]
    assert [line.split()[0] for line in lines[1:]] == list(METHODS)


def test_cli_solves_a_problem_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sc = trajopt.make_scenario(0)
    path = tmp_path / "p.json"
    data = {**sc.to_dict(), "objective": "sum",
            "constraints": [ZONE, {"type": "max_path_length", "metres": 2400}]}  # fmt: skip
    path.write_text(json.dumps(data))
    out = tmp_path / "r.json"
    assert main(["solve", str(path), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert re.search(r"constraint +no_fly\(center=\[500, 500\], radius=150\): kept", text)
    res = json.loads(out.read_text())
    assert res["objective_name"] == "sum" and len(res["constraints"]) == 2
    want = trajopt.solve(sc, "dp", "sum", 240.0, constraints=data["constraints"])
    assert res["objective"] == want.objective
    # a method that cannot honour them: exit 2, one line naming who can
    problem = trajopt.Problem.from_dict(data)
    takers = [m for m in METHODS if METHODS[m].refusal(problem) is None]
    refusing = next(m for m in METHODS if m not in takers)
    assert main(["solve", str(path), "--method", refusing]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].endswith("methods that can: " + ", ".join(takers))
    # a bad constraint entry: exit 2, one line naming the field
    bad = {**sc.to_dict(), "constraints": [{"type": "no_fly", "center": [0, 0], "radius": -1}]}
    path.write_text(json.dumps(bad))
    assert main(["solve", str(path)]) == 2
    assert "NoFly radius must be a number > 0" in capsys.readouterr().err


def test_cli_reports_an_infeasible_problem(tmp_path: Path, capsys) -> None:
    path = tmp_path / "p.json"
    data = {**trajopt.make_scenario(0).to_dict(),
            "constraints": [{"type": "energy_budget", "joules": 20000}]}  # fmt: skip
    path.write_text(json.dumps(data))
    assert main(["solve", str(path)]) == 1
    captured = capsys.readouterr()
    # the summary on stdout, the cause on stderr (one line, like an error)
    assert "status        infeasible" in captured.out and "least energy" not in captured.out
    assert captured.err.startswith("trajopt: infeasible because energy_budget(joules=20000)")
    assert "least energy" in captured.err


def _python_blocks(path: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", path.read_text(encoding="utf-8"), re.S)


def test_the_posing_page_runs_as_written(capsys: pytest.CaptureFixture[str]) -> None:
    blocks = _python_blocks(REPO_ROOT / "docs" / "posing.md")
    assert blocks, "docs/posing.md has its worked example"
    for code in blocks:
        exec(compile(code, "docs/posing.md", "exec"), {})
    assert "no_fly(center=[500, 500], radius=150) True" in capsys.readouterr().out
