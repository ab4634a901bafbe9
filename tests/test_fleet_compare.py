"""``trajopt compare`` with a fleet: one record per row that flies a fleet, each judged per
UAV (its kinematics, the worst UAV's in the columns) and on its separation as flown, the
gaps to the joint DP (or the heuristic for three UAVs), the one-UAV rows refused naming the
fleet's, and the outputs (the separation's columns and table lines, one colour per UAV in the
figures, each UAV's own kinematics drawn)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from problems import random_scenario
from test_dp_coordinate import FIVE
from tolerances import TOL

import trajopt
from trajopt.cli import main
from trajopt.compare import compare
from trajopt.compare.comparison import write_outputs
from trajopt.compare.fleet import (
    UAV_COLOURS,
    fleet_kinematics_figure,
    fleet_trajectory_figure,
    limit_flags,
)
from trajopt.compare.presets import fleet_methods


@pytest.mark.slow  # the figures
def test_a_fleet_of_two_is_compared_per_uav(tmp_path: Path) -> None:
    sc = random_scenario(2, n_ue=20, uavs=FIVE[:2], separation=120.0)
    comp = compare(sc, T=120.0, methods=["dp", "dp-coordinate", "mip"])
    rec = {r["method"]: r for r in comp.records}
    assert comp.reference == "dp" and rec["dp"]["gap_rel"] == 0.0
    assert rec["dp-coordinate"]["gap_abs"] <= TOL["dp_value_abs"]  # never above the joint DP
    for name in ("dp", "dp-coordinate"):
        r = rec[name]
        assert len(r["kinematics"]) == 2 and r["separation"]["satisfied"]
        assert r["min_separation_m"] >= 120.0 - TOL["separation_abs_m"]
        assert r["within_limits"]["separation"] and r["within_limits"]["speed"]
        assert r["max_speed"] == max(k["max_speed"] for k in r["kinematics"])
    assert rec["mip"]["status"] == "refused" and "methods that can" in rec["mip"]["message"]
    paths = write_outputs([comp], tmp_path)
    assert {p.name for p in paths} == {"compare.json", "compare.csv", "trajectories.png",
                                       "speed.png", "kinematics.png"}  # fmt: skip
    rows = list(csv.DictReader((tmp_path / "compare.csv").open()))
    assert float(rows[0]["min_separation_m"]) == rec["dp"]["min_separation_m"]
    fig = fleet_trajectory_figure(comp)
    colours = {line.get_color() for ax in fig.axes for line in ax.get_lines()
               if line.get_label().startswith("UAV")}  # fmt: skip
    assert colours == set(UAV_COLOURS[:2])  # one colour per UAV, the same in every panel
    assert "p" in comp.table().splitlines()[2]  # the limits cell: kept apart


@pytest.mark.slow
def test_the_fleet_nlp_row_never_ends_below_the_joint_dp() -> None:
    sc = random_scenario(2, n_ue=20, uavs=FIVE[:2], separation=120.0)
    comp = compare(sc, T=120.0, methods=["dp", "ipopt-warm"])
    rec = {r["method"]: r for r in comp.records}
    assert rec["ipopt-warm"]["gap_abs"] >= -TOL["dp_value_abs"]
    assert rec["ipopt-warm"]["separation"]["satisfied"]


def test_a_one_uav_row_named_for_a_fleet_is_refused(tmp_path: Path) -> None:
    sc = random_scenario(2, n_ue=20, uavs=FIVE[:2], separation=120.0)
    comp = compare(sc, T=120.0, methods=["dp+bezier"])
    rec = {r["method"]: r for r in comp.records}
    assert rec["dp+bezier"]["status"] == "refused"
    assert rec["dp+bezier"]["message"].endswith(", ".join(fleet_methods()))
    assert rec["dp"]["within_separation"] and len(rec["dp"]["kinematics"]) == 2
    write_outputs([comp], tmp_path, figures=False)
    rows = list(csv.DictReader((tmp_path / "compare.csv").open()))
    assert float(rows[0]["min_separation_m"]) == rec["dp"]["min_separation_m"]


@pytest.mark.slow
def test_cli_compares_three_uavs_against_the_heuristic(tmp_path: Path) -> None:
    scen, out = tmp_path / "fleet.json", tmp_path / "out"
    random_scenario(3, n_ue=30, uavs=FIVE[:3], separation=120.0).to_json(scen)
    # the rows named: a fleet's default rows include the joint OCP, minutes at three UAVs
    rows = "dp-coordinate,ipopt-cold,ipopt-warm,sca"
    assert main(["compare", str(scen), "--T", "160", "--methods", rows, "--out", str(out)]) == 0
    data = json.loads((out / "compare.json").read_text())
    rec = {r["method"]: r for r in data["records"]}
    assert data["gap_reference"] == "dp-coordinate" and rec["dp"]["status"] == "refused"
    assert set(rec) == {"dp", *rows.split(",")}
    for name in ("ipopt-warm", "sca"):
        assert rec[name]["gap_abs"] >= -TOL["dp_value_abs"]
        assert rec[name]["separation"]["satisfied"] and len(rec[name]["kinematics"]) == 3


def test_the_kinematics_figure_and_the_table_show_each_uav() -> None:
    """Each row's panels draw every UAV's own speed, acceleration and turn rate in its
    colour (the speed line peaks at that UAV's verdict), its title and the table's line
    give the separation as flown, and the table gives each UAV's limits cell."""
    sc = random_scenario(2, n_ue=20, uavs=FIVE[:3], separation=120.0)
    comp = compare(sc, T=120.0, methods=["dp-coordinate"])
    rec = {r["method"]: r for r in comp.records}["dp-coordinate"]
    fig = fleet_kinematics_figure(comp)
    speed, accel, turn = fig.axes[:3]  # the one row with a trajectory (the DP refuses three)
    for ax in (speed, accel, turn):
        drawn = {line.get_color() for line in ax.get_lines() if line.get_linestyle() == "-"}
        assert drawn == set(UAV_COLOURS[:3])
    for u, k in enumerate(rec["kinematics"]):
        (line,) = [ln for ln in speed.get_lines() if ln.get_label() == f"UAV {u}"]
        assert max(line.get_ydata()) == k["max_speed"]
    sep = rec["separation"]
    title = fig.subfigs[0].get_suptitle()
    assert f"least separation {sep['min_distance_m']:.1f} m at t = {sep['at_s']:.1f} s" in title
    assert rec["min_separation_at_s"] == sep["at_s"]
    (line,) = [ln for ln in comp.table().splitlines() if ln.startswith("per UAV: dp-coordinate")]
    cells = [f"UAV {u} {limit_flags(k['within'])}" for u, k in enumerate(rec["kinematics"])]
    assert ", ".join(cells) in line and f"{sep['min_distance_m']:.1f} m" in line


def test_the_ocp_rows_fly_a_fleet_from_the_joint_dp() -> None:
    """Both OCP rows (trapezoidal, multiple shooting) on two crossing UAVs on a coarse grid
    (200 m nodes, 16 s steps): warm from the joint DP, never below it on the exact J, the
    separation and every UAV's limits kept as flown."""
    sc = trajopt.make_scenario(0, n_mbs=2, n_ue=10, uavs=FIVE[:2], separation=120.0,
                               grid_spacing=200.0, flight_square=(-200.0, 1200.0),
                               delta=16.0)  # fmt: skip
    comp = compare(sc, T=96.0, methods=["ocp", "ocp-ms"])
    rec = {r["method"]: r for r in comp.records}
    assert comp.reference == "dp"
    for name in ("ocp", "ocp-ms"):
        r, res = rec[name], comp.results[name]
        assert r["ok"] and res.stats["start"] == "dp", (name, r["message"])
        assert res.stats["start_objective"] == rec["dp"]["objective"]  # the joint DP
        assert r["gap_abs"] >= -TOL["dp_value_abs"]
        assert r["within_separation"] and len(r["kinematics"]) == 2
        assert all(all(k["within"].values()) for k in r["kinematics"]), name
