"""Which methods fly a fleet: the registry's ``max_uavs``, the support matrix's ``uavs``
column, refusals before solving that name the methods that do, and a fleet through the
command line (a scenario file in, a result file of ``(N+1, 2, 2)`` waypoints out)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from problems import reference_scenario

import trajopt
from trajopt.cli import main
from trajopt.methods import METHODS, SUPPORT_COLUMNS, Method, support_matrix
from trajopt.result import Solution
from trajopt.status import Status
from trajopt.util.limits import estimate_request

TWO = [
    {"start": [0.0, 0.0], "destination": [1000.0, 1000.0]},
    {"start": [1000.0, 0.0], "destination": [0.0, 1000.0]},
]


def test_the_support_matrix_says_how_many_uavs_each_flies() -> None:
    matrix = support_matrix()
    assert SUPPORT_COLUMNS[-1] == "uavs"
    for name, row in matrix.items():
        m = METHODS[name].max_uavs
        assert row["uavs"] == ("1" if m == 1 else f"1 to {m}")
    assert matrix["dp"]["uavs"] == "1 to 2"
    assert matrix["ipopt"]["uavs"] == matrix["sca"]["uavs"] == matrix["ocp"]["uavs"] == "1 to 16"
    assert matrix["mip"]["uavs"] == "1"


def test_a_users_fleet_method_is_named_among_those_that_can(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    def hover(problem: trajopt.Problem) -> Solution:
        return Solution(Status.OPTIMAL, waypoints=None, raw_status="nothing")

    monkeypatch.setitem(METHODS, "mine", Method("mine", hover, "a user's", max_uavs=3))
    sc = reference_scenario(uavs=TWO)
    with pytest.raises(
        trajopt.TrajoptError, match=r"methods that can: dp, dp-coordinate, ipopt, ocp, sca, mine$"
    ):
        trajopt.solve(sc, "mip", "pf", 240.0)
    three = reference_scenario(uavs=[*TWO, {"start": [500, 0], "destination": [500, 1000]}])
    with pytest.raises(
        trajopt.TrajoptError,
        match=r"cannot honour 3 UAVs .*methods that can: dp-coordinate, ipopt, ocp, sca, mine$",
    ):
        trajopt.solve(three, "dp", "pf", 240.0)
    assert support_matrix()["mine"]["uavs"] == "1 to 3"


def test_cli_methods_prints_the_uavs_column(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["methods"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].split()[-1] == "uavs"
    rows = {line.split()[0]: line for line in lines[1:]}
    assert rows["dp"].endswith("1 to 2") and rows["ipopt"].endswith("1 to 16")
    assert rows["ocp"].endswith("1 to 16") and rows["mip"].endswith(" 1")


def test_cli_solves_a_fleet_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scen, out = tmp_path / "fleet.json", tmp_path / "result.json"
    reference_scenario(uavs=TWO).to_json(scen)
    assert main(["solve", str(scen), "--T", "160", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "path UAV 1    (1000, 0) -> (0, 1000) m" in printed and "separation    kept" in printed
    data = json.loads(out.read_text())
    assert np.array(data["waypoints"]).shape == (21, 2, 2)
    assert data["stats"]["separation"]["satisfied"] is True
    assert len(data["stats"]["kinematics"]) == 2
    back = trajopt.load_result(out)
    assert back.waypoints.shape == (21, 2, 2) and back.objective == data["objective"]
    # a method that flies one UAV: exit 2, one line naming the one that flies it
    assert main(["solve", str(scen), "--method", "mip"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.endswith(
        "methods that can: dp, dp-coordinate, ipopt, ocp, sca"
    )


def test_a_joint_grid_too_large_is_refused_before_it_is_built() -> None:
    """On a 20 m grid two UAVs make 3721^2 joint states: refused by its estimate, naming the
    joint DP's size and a spacing that fits, before anything is allocated."""
    fleet = reference_scenario(uavs=TWO)
    est = estimate_request(fleet, 240.0, "dp", {"spacing": 20.0})
    assert "joint DP: 1.38e+07 states" in est.detail
    with pytest.raises(trajopt.TrajoptError, match=r"joint DP: .* fits: spacing >= "):
        trajopt.solve(fleet, "dp", "pf", 240.0, spacing=20.0, max_seconds=600.0)
    one = estimate_request(reference_scenario(), 240.0, "dp", {"spacing": 20.0})
    assert "joint DP" not in one.detail and one.seconds < est.seconds / 1000
