"""Every request is bounded before it runs, and bad numbers get a clear error.

One test per probe of the review: each request ran for minutes, ended in a raw error or
gave a wrong reason before; now it is refused before anything runs, with exit status 2 and
one line naming the option and what would fit, or it is a :class:`TrajoptError` naming the
argument.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import trajopt
from trajopt.cli import commands as cli
from trajopt.util import limits
from trajopt.util.io import JSONInputError, loads_json


def _main(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(list(argv))
    return code, out.getvalue(), err.getvalue()


def _refused(*argv: str) -> str:
    """The one line of a request refused with exit status 2 (and no traceback)."""
    code, out, err = _main(*argv)
    assert code == 2 and "Traceback" not in out + err, (code, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("trajopt: error: "), err
    return lines[0]


def _never(*args: Any, **kwargs: Any) -> Any:
    raise AssertionError("a refused request reached the solver")


@pytest.fixture
def no_solving(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    """Run in a scratch folder, and fail if anything is solved, compared or swept."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv(limits.ENV_MAX_MEMORY_GB, raising=False)
    for name in ("solve", "compare", "compare_networks"):
        monkeypatch.setattr(cli, name, _never)
    import trajopt.studies

    monkeypatch.setattr(trajopt.studies, "reproduce", _never)
    return tmp_path


@pytest.fixture(scope="module")
def sc() -> trajopt.Scenario:
    return trajopt.make_scenario(0)


def _bound(line: str, pattern: str) -> float:
    m = re.search(pattern, line)
    assert m is not None, line
    return float(m.group(1))


def test_the_drawn_count_of_a_poisson_layout_holds_the_cap() -> None:
    # an expected million points (at the cap) draws 1,001,639 UEs with seed 0
    with pytest.raises(limits.MemoryLimitError, match="1001639 points, above the cap"):
        trajopt.make_scenario(0, "ppp", lambda_ue=1e6)
    with pytest.raises(limits.MemoryLimitError, match="ue asks for 1000001 points"):
        trajopt.Scenario(mbs=[[0.0, 0.0]], ue=np.zeros((limits.MAX_NETWORK_POINTS + 1, 2)))
    assert trajopt.make_scenario(0, "ppp", lambda_ue=50.0).n_ue >= 1  # below the cap: drawn


def test_a_carrier_the_path_loss_cannot_compute_names_the_field(
    no_solving: Path, sc: trajopt.Scenario, capfd: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    bad = sc.replace(carrier_mhz=1e-100)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow warning on the way
        with pytest.raises(trajopt.ScenarioError, match=r"carrier_mhz = 1e-100 leaves the rates"):
            trajopt.rate_matrix(bad, [[0.0, 0.0]])
        with pytest.raises(trajopt.ScenarioError, match="carrier_mhz"):
            trajopt.solve(bad)
    path = no_solving / "s.json"
    path.write_text(json.dumps({**sc.to_dict(), "carrier_mhz": 1e-100}))
    monkeypatch.setattr(cli, "solve", trajopt.solve)
    line = _refused("solve", str(path))
    assert "carrier_mhz" in line and "not reachable" not in line
    assert "Warning" not in capfd.readouterr().err
    # a carrier far from the models' range, but one the laws compute, is still taken
    assert np.all(np.isfinite(trajopt.rate_matrix(sc.replace(carrier_mhz=1e-10), [[0, 0]])))


def test_the_culprit_is_the_field_that_breaks_the_budget_not_every_changed_one(
    sc: trajopt.Scenario,
) -> None:
    bad = sc.replace(carrier_mhz=1e-100, p_uav_dbm=20.0, h_uav=150.0)
    with pytest.raises(trajopt.ScenarioError) as err:
        trajopt.channel_for(bad)
    assert "carrier_mhz" in str(err.value) and "p_uav_dbm" not in str(err.value)


@pytest.mark.parametrize(
    ("positions", "needle"),
    [
        ([[np.nan, 0.0]], "positions[0] must be finite numbers"),
        ([[0.0, 0.0], [np.inf, 1.0]], "positions[1] must be finite numbers"),
        ("ab", "UAV positions must be a (P, 2) array of numbers"),
        ([[1.0, "a"]], "UAV positions must be a (P, 2) array of numbers"),
        ([[0.0, 0.0, 0.0]], "UAV positions must have shape (P, 2)"),
    ],
)
def test_rate_matrix_refuses_what_is_not_finite_positions(
    positions: Any, needle: str, sc: trajopt.Scenario
) -> None:
    with pytest.raises(trajopt.TrajoptError) as err:
        trajopt.rate_matrix(sc, positions)
    assert needle in str(err.value)


def test_duplicate_keys_are_refused_naming_the_key(no_solving: Path) -> None:
    with pytest.raises(JSONInputError, match="gives the key 'h_uav' more than once"):
        loads_json('{"mbs": [[1, 1]], "ue": [[2, 2]], "h_uav": 100, "h_uav": 120}')
    with pytest.raises(JSONInputError, match="'c'"):
        loads_json('{"a": [{"c": 1, "c": 1}]}')
    assert loads_json('[{"c": 1}, {"c": 2}]') == [{"c": 1}, {"c": 2}]  # one key per object
    path = no_solving / "s.json"
    path.write_text('{"mbs": [[1, 1]], "ue": [[2, 2]], "h_uav": 100, "h_uav": 120}')
    assert "'h_uav'" in _refused("solve", str(path))
