"""The refinement study with the certified bound: DP(h) rising and UB(h) falling as the spacing
shrinks, the interval the optimum lies in, the figure that draws them and the command line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from problems import random_scenario

from trajopt.cli import main
from trajopt.compare.figures import refinement_figure
from trajopt.compare.refinement import Refinement, refine

SPACINGS = (100.0, 50.0, 25.0)


@pytest.fixture(scope="module")
def study() -> Refinement:
    sc = random_scenario(37, n_mbs=3, n_ue=16)
    return refine(sc, 240.0, "pf", SPACINGS, reference=["ipopt"], bound=True)


def test_every_bound_is_above_every_trajectory_and_falls_as_the_cells_shrink(
    study: Refinement,
) -> None:
    found = [r.objective for r in study.rows] + [ref.objective for ref in study.reference]
    bounds = [r.bound for r in study.rows]
    assert min(bounds) >= max(found)
    dp = [r.objective for r in study.rows]
    assert dp == sorted(dp)  # nested grids: the DP rises
    assert bounds == sorted(bounds, reverse=True)  # measured: the bound falls
    for r in study.rows:
        assert r.certified_gap == (r.bound - r.objective) / abs(r.objective) >= 0.0
        assert r.bound_time_s > 0.0
    best, least = study.certified()
    assert best == max(found) and least == min(bounds)


def test_the_table_and_the_dict_carry_the_bound(study: Refinement) -> None:
    text = study.table()
    assert "UB(h), cells h" in text.splitlines()[1]
    for r in study.rows:
        assert f"{r.bound:.4f}" in text and f"{r.certified_gap:.3%}" in text
    best, least = study.certified()
    assert f"certified: the optimum lies in [{best:.4f}, {least:.4f}]" in text
    d = study.to_dict()
    assert [row["bound"] for row in d["rows"]] == [r.bound for r in study.rows]
    assert d["certified"] == {"best": best, "upper_bound": least}


def test_without_the_bound_the_study_is_as_before() -> None:
    sc = random_scenario(37, n_mbs=3, n_ue=16)
    plain = refine(sc, 240.0, "pf", (100.0, 50.0))
    assert not plain.bounded and plain.certified() is None
    assert all(r.bound is None and r.certified_gap is None for r in plain.rows)
    assert "UB" not in plain.table() and plain.to_dict()["certified"] is None


def test_the_figure_draws_the_dp_rising_and_the_bound_falling(study: Refinement) -> None:
    import matplotlib.pyplot as plt

    fig = refinement_figure(study)
    left, right = fig.axes
    lines = {line.get_label(): line for line in left.get_lines()}
    dp = next(v for k, v in lines.items() if k.startswith("DP optimum"))
    ub = next(v for k, v in lines.items() if k.startswith("certified upper bound"))
    order = sorted(study.rows, key=lambda r: -r.spacing)  # coarse to fine
    np.testing.assert_array_equal(dp.get_xdata(), [r.spacing for r in order])
    np.testing.assert_array_equal(dp.get_ydata(), [r.objective for r in order])
    np.testing.assert_array_equal(ub.get_ydata(), [r.bound for r in order])
    assert left.xaxis_inverted() and right.get_yscale() == "log"
    gap = right.get_lines()[0].get_ydata()
    np.testing.assert_allclose(gap, [100.0 * r.certified_gap for r in order])
    assert any(k.startswith("ipopt") for k in lines)
    plt.close(fig)


@pytest.mark.slow
def test_the_cli_refines_with_the_bound(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                        ) -> None:  # fmt: skip
    out, scen = tmp_path / "ref", tmp_path / "scen.json"
    random_scenario(41, n_mbs=2, n_ue=12).to_json(scen)
    code = main(["compare", str(scen), "--refine", "100,50", "--methods", "dp", "--bound",
                 "--out", str(out)])  # fmt: skip
    text = capsys.readouterr().out
    assert code == 0 and "UB(h), cells h" in text and "certified: the optimum lies in" in text
    data = json.loads((out / "refinement.json").read_text())
    assert all(r["bound"] >= r["objective"] for r in data["rows"])
    assert (out / "refinement.png").stat().st_size > 10_000
    code = main(["compare", str(scen), "--refine", "100", "--bound", "continuous",
                 "--out", str(out)])  # fmt: skip
    assert code == 2 and "--refine bounds the discrete metric" in capsys.readouterr().err
