"""The DP grid-refinement study (trajopt.compare.refinement): nested grids never lose, spacings
off the mission's nodes are refused up front, and the module loads no back end."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest
from problems import REPO_ROOT, reference_scenario, reference_values
from tolerances import TOL

import trajopt.api
from trajopt.compare.refinement import Refinement, allowed_spacings, check_spacing, refine
from trajopt.errors import TrajoptError

REACH = 17.7 * 8.0  # the paper's V_max delta [m]


def disk_count(spacing: float) -> int:
    """Integer offsets of length at most V_max delta on a grid of ``spacing`` [m]."""
    r = int(REACH // spacing) + 1
    return sum(
        math.hypot(dx, dy) * spacing <= REACH * (1 + 1e-12)
        for dx in range(-r, r + 1)
        for dy in range(-r, r + 1)
    )


@pytest.fixture(scope="module")
def nested() -> Refinement:
    return refine(reference_scenario(), T=240.0, objective="pf", spacings=(100, 50, 25))


def test_nested_spacings_never_lose(nested: Refinement) -> None:
    """100 m nodes and moves are 50 m nodes and moves (and 50 m ones 25 m ones), so each
    finer optimum is a max over a superset of paths with the same objective."""
    j = [row.objective for row in nested.rows]
    slack = TOL["dp_value_rel"] * max(abs(v) for v in j)  # J is summed in path order
    assert j[0] <= j[1] + slack
    assert j[1] <= j[2] + slack
    assert j[2] > j[0]  # the refinement does buy something on this network


def test_rows_describe_each_grid(nested: Refinement) -> None:
    assert [row.spacing for row in nested.rows] == [100.0, 50.0, 25.0]
    for row in nested.rows:
        assert row.n_nodes == (round(1200 / row.spacing) + 1) ** 2  # the [-100, 1100]^2 square
        assert row.n_moves == disk_count(row.spacing)
        assert row.time_s > 0
    ref = reference_values()["network_results"]["omni-hata"]["dp_T240_pf"]["objective"]
    assert nested.optimum(100) == pytest.approx(ref, rel=TOL["reference_rel"])
    with pytest.raises(KeyError):
        nested.optimum(20)


def test_table_has_one_line_per_spacing(nested: Refinement) -> None:
    lines = nested.table().splitlines()
    assert "pf" in lines[0] and "240" in lines[0]
    body = lines[2:]
    assert len(body) == 3
    for line, row in zip(body, nested.rows, strict=True):
        fields = line.split()
        assert float(fields[0]) == row.spacing
        assert int(fields[1]) == row.n_nodes and int(fields[2]) == row.n_moves
        assert float(fields[3]) == pytest.approx(row.objective, abs=1e-4)
    d = nested.to_dict()
    assert [r["spacing"] for r in d["rows"]] == [100.0, 50.0, 25.0]


def test_reference_method_is_shown_beside() -> None:
    # The DP at its default spacing (100 m) as the "reference": it must equal the 100 m row.
    r = refine(reference_scenario(), spacings=(100, 50), reference=["dp"])
    assert len(r.reference) == 1 and r.reference[0].method == "dp"
    assert r.reference[0].objective == r.optimum(100)
    assert r.table().splitlines()[-1].split()[:2] == ["reference", "dp"]


def test_spacing_not_dividing_100_is_refused_before_any_solve(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    calls: list[object] = []
    monkeypatch.setattr(trajopt.api, "solve", lambda *a, **k: calls.append(a))
    with pytest.raises(TrajoptError, match=r"30 m.*allowed spacings \[m\]: 1, 2, 4, 5, 10, 20, 25"):
        refine(reference_scenario(), spacings=(100, 30))
    assert calls == []  # checked up front, not after solving the 100 m grid


@pytest.mark.parametrize("bad", [0.0, -50.0, float("nan"), "50", True, 200.0])
def test_malformed_spacing_is_refused(bad: object) -> None:
    with pytest.raises(TrajoptError):
        refine(reference_scenario(), spacings=(bad,))  # type: ignore[arg-type]


def test_empty_spacings_are_refused() -> None:
    with pytest.raises(TrajoptError, match="at least one"):
        refine(reference_scenario(), spacings=())


@pytest.mark.parametrize(
    ("destination", "gcd"), [((1000.0, 1000.0), 100), ((1000.0, 950.0), 50), ((730.0, 0.0), 10)]
)
def test_allowed_spacings_are_exactly_those_on_the_nodes(
    destination: tuple[float, float], gcd: int
) -> None:
    sc = reference_scenario(destination=destination)
    ok = allowed_spacings(sc)
    assert ok == [h for h in range(1, gcd + 1) if gcd % h == 0]
    for h in range(1, 142):  # every whole-metre spacing with a move in one step
        if h in ok:
            check_spacing(sc, float(h))
        else:
            with pytest.raises(TrajoptError, match="off the grid"):
                check_spacing(sc, float(h))


@pytest.mark.slow
def test_module_loads_no_back_end() -> None:
    code = (
        "import sys, trajopt.compare.refinement; "
        "print(sorted(m for m in ('cvxpy', 'casadi', 'matplotlib') if m in sys.modules))"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO_ROOT, capture_output=True, text=True, check=True
    )
    assert proc.stdout.strip() == "[]"


def test_cli_compare_refine(tmp_path, capsys) -> None:
    """``trajopt compare --refine``: the table printed, the same numbers in refinement.json."""
    import json

    from trajopt.cli import main

    out = tmp_path / "ref"
    code = main(
        ["compare", "--seed", "3", "--refine", "100,50", "--methods", "dp", "--out", str(out)]
    )
    assert code == 0
    data = json.loads((out / "refinement.json").read_text())
    assert [r["spacing"] for r in data["rows"]] == [100.0, 50.0]
    assert data["rows"][1]["objective"] >= data["rows"][0]["objective"] - 1e-9
    assert "DP grid refinement" in capsys.readouterr().out
    assert main(["compare", "--seed", "3", "--refine", "30", "--out", str(out)]) == 2
