"""Warm starts from anything (names, None, waypoints of any length, a Result, a result
file), in the API and the CLI alike; a short ``repr`` and a plot for a Result."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from problems import random_scenario

import trajopt
from trajopt.cli import main
from trajopt.errors import TrajoptError
from trajopt.methods.starts import resample_path, resolve_start
from trajopt.problem.problem import Problem

T = 160.0


@pytest.fixture(scope="module")
def small() -> trajopt.Scenario:
    return random_scenario(3, n_mbs=2, n_ue=12)


def test_resample_keeps_ends_and_spacing() -> None:
    """Oracle: a 4-corner path of known length, flown at constant speed."""
    corners = [[0, 0], [0, 600], [1000, 600], [1000, 1000]]  # 600 + 1000 + 400 = 2000 m
    wp = resample_path(corners, 20)
    assert wp.shape == (21, 2)
    np.testing.assert_array_equal(wp[[0, -1]], [[0, 0], [1000, 1000]])
    seg = np.hypot(*np.diff(wp, axis=0).T)
    # every step is 100 m of arc; across a corner the chord is shorter, never longer
    assert np.all(seg <= 100.0 + 1e-9)
    np.testing.assert_allclose(wp[6], [0, 600], atol=1e-9)  # 600 m along: the first corner
    np.testing.assert_allclose(wp[16], [1000, 600], atol=1e-9)


@pytest.mark.parametrize("bad", [[[0, 0]], [[0, 0], [0, 0]], [["a", 1], [2, 3]], [[0, np.nan]]])
def test_resample_refuses_what_is_not_a_path(bad) -> None:
    with pytest.raises(TrajoptError, match="warm start"):
        resample_path(bad, 10)


@pytest.mark.slow
def test_every_kind_of_start(small: trajopt.Scenario, tmp_path: Path) -> None:
    dp = trajopt.solve(small, "dp", "pf", T)
    path = tmp_path / "dp.json"
    path.write_text(json.dumps(dp.to_dict()))
    corners = [[0, 0], [0, 1000], [1000, 1000]]
    starts = {
        "dp": "dp",
        "line": "line",
        "none": "none",
        "None": None,
        "corners": corners,
        "result": dp,
        "file": str(path),
        "path": path,
    }
    for label, ws in starts.items():
        res = trajopt.solve(small, "ipopt", "pf", T, warm_start=ws)
        assert res.ok, (label, res.status, res.message)
        st = res.stats
        # the gain over the DP is there whatever the start
        assert st["gain_over_dp"] == pytest.approx(
            (res.objective - dp.objective) / abs(dp.objective)
        )
        if label in ("none", "None"):
            assert st["start_objective"] is None and st["gain_over_start"] is None
        else:
            assert st["gain_over_start"] is not None
    resampled = trajopt.solve(small, "ipopt", "pf", T, warm_start=corners).stats
    assert resampled["warm_start_resampled"]["from_points"] == 3
    assert resampled["warm_start_resampled"]["to_points"] == int(T / small.delta) + 1
    assert resampled["warm_start_feasible"] is True


def test_a_result_start_uses_its_waypoints(small: trajopt.Scenario) -> None:
    dp = trajopt.solve(small, "dp", "pf", T)
    start = resolve_start(Problem(small, T, "pf"), dp)
    assert start.name == "result"
    np.testing.assert_allclose(start.waypoints, dp.waypoints, atol=1e-9)


def test_an_infeasible_start_is_said(small: trajopt.Scenario) -> None:
    zigzag = [[0, 0], [1000, 0], [0, 500], [1000, 1000]]  # far too long to fly in 160 s
    start = resolve_start(Problem(small, T, "pf"), zigzag)
    assert start.stats["warm_start_feasible"] is False
    assert start.stats["warm_start_max_speed"] > small.v_max


def test_a_missing_file_names_the_choices(small: trajopt.Scenario) -> None:
    with pytest.raises(TrajoptError, match=r"no file 'nope\.json'"):
        trajopt.solve(small, "ipopt", "pf", T, warm_start="nope.json")


def test_cli_warm_start_none_and_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "dp.json"
    assert main(["solve", "--seed", "3", "--T", "160", "--out", str(out)]) == 0
    for ws in ("none", str(out)):
        res = tmp_path / "nlp.json"
        code = main(
            [
                *("solve", "--seed", "3", "--T", "160", "--method", "ipopt", "--warm-start", ws),
                *("--out", str(res)),
            ]
        )
        assert code == 0, capsys.readouterr().err
        assert json.loads(res.read_text())["ok"] is True


def test_result_repr_is_short_and_plot_draws(small: trajopt.Scenario) -> None:
    import matplotlib

    matplotlib.use("Agg")
    res = trajopt.solve(small, "dp", "pf", T)
    text = repr(res)
    assert len(text.splitlines()) <= 3 and len(text) < 200
    assert "dp" in text and "optimal" in text
    fig = res.plot()
    ax = fig.axes[0]
    x, y = ax.lines[0].get_data()
    assert x[0] == pytest.approx(0.0) and y[-1] == pytest.approx(small.destination[1])
