"""Named problems (trajopt.problem.presets): the city preset's construction, cheaply (its
network, squares, mission and grid; no method runs at its full size here), and its scenario
file through the command line."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import trajopt
from trajopt.cli import main
from trajopt.formulations.grid import Grid
from trajopt.problem.presets import PRESETS, get_preset


@pytest.fixture(scope="module")
def city() -> trajopt.Problem:
    return PRESETS["city"].problem()


def test_city_network_counts_and_squares(city: trajopt.Problem) -> None:
    sc = city.scenario
    assert (sc.n_mbs, sc.n_ue) == (50, 10_000)
    assert sc.ue_square == (0.0, 5000.0) and sc.flight_square == (-100.0, 5100.0)
    for pts in (sc.mbs, sc.ue):
        assert pts.min() >= 0.0 and pts.max() <= 5000.0
        # spread over the whole district, not a corner of it
        assert pts.min(axis=0).max() < 500.0 and pts.max(axis=0).min() > 4500.0
    assert sc.n_ue / 25.0 == 400.0  # UEs per km^2


def test_city_mission(city: trajopt.Problem) -> None:
    sc = city.scenario
    assert sc.start == (0.0, 0.0) and sc.destination == (5000.0, 5000.0)
    assert city.T == 800.0 and sc.delta == 8.0 and city.n_steps == 100 and city.whole_steps
    assert sc.t_min == pytest.approx(5000.0 * math.sqrt(2.0) / 17.7, rel=1e-12)
    assert 399.0 < sc.t_min < 400.0 and city.objective == "pf"


def test_city_grid_moves_are_every_move_within_v_max_delta(city: trajopt.Problem) -> None:
    sc = city.scenario
    grid = Grid.from_scenario(sc)
    assert grid.spacing == 50.0 and grid.n == 105
    reach = sc.v_max * sc.delta
    brute = {(dx, dy) for dx in range(-4, 5) for dy in range(-4, 5)
             if 50.0 * math.hypot(dx, dy) <= reach}  # fmt: skip
    assert {tuple(a) for a in grid.actions.tolist()} == brute and len(brute) == 25
    assert np.all(np.hypot(*grid.actions.T) * grid.spacing <= reach)
    start, dest = grid.index_of(sc.start), grid.index_of(sc.destination)
    # the diagonal in 50 of the 100 steps: 100 grid steps each way, (2, 2) moves of 141.4 m
    assert grid.min_steps(start, dest) == 50 <= city.n_steps


def test_city_is_seeded(city: trajopt.Problem) -> None:
    again = PRESETS["city"].scenario()
    assert again == city.scenario and np.array_equal(again.ue, city.scenario.ue)
    other = PRESETS["city"].scenario(seed=1)
    assert not np.array_equal(other.ue, city.scenario.ue) and other.n_ue == 10_000


def test_unknown_preset_lists_the_valid_ones() -> None:
    with pytest.raises(trajopt.TrajoptError, match="city"):
        get_preset("town")


def test_city_scenario_file_reads_back(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], city: trajopt.Problem
) -> None:
    out = tmp_path / "city.json"
    assert main(["scenario", "--preset", "city", "--out", str(out)]) == 0
    assert "10000 UEs" in capsys.readouterr().out
    data = json.loads(out.read_text())
    assert (data.pop("T"), data.pop("objective")) == (800.0, "pf")
    assert trajopt.Scenario.from_dict(data) == city.scenario


def test_preset_beside_a_scenario_file_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["solve", str(tmp_path / "x.json"), "--preset", "city"])
    assert code == 2 and "--preset" in capsys.readouterr().err


def test_compare_records_a_row_above_the_memory_limit_as_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # the DP fits 10 MiB (about 5), the MIP does not (about 27): the table still comes out
    code = main(["compare", "--seed", "3", "--methods", "dp,mip", "--max-memory-gb", "0.01",
                 "--no-figures", "--out", str(tmp_path)])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    records = {
        r["method"]: r for r in json.loads((tmp_path / "compare.json").read_text())["records"]
    }
    assert records["dp"]["ok"] and records["mip"]["status"] == "refused"
    assert "limit 0.01 GiB" in records["mip"]["message"]
    code = main(["compare", "--seed", "3", "--methods", "dp", "--max-memory-gb", "0.001",
                 "--no-figures", "--out", str(tmp_path)])  # fmt: skip
    assert code == 2 and "row dp" in capsys.readouterr().err
