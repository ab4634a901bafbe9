"""The fleet-size study: its missions' rule, its tasks, its rows through the engine and its
report, read back from the numbers."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import trajopt
from trajopt.studies import definitions as defs
from trajopt.studies import engine as eng
from trajopt.studies import fleet_report as frep
from trajopt.studies import report as rep
from trajopt.studies import tasks
from trajopt.studies.fleet import perimeter_fleet

STUDY = defs.get_study("fleet-size")


# ---------------------------------------------------------------------------- the rule
@pytest.mark.parametrize("n_uav", [1, 2, 3, 4, 5, 7])
def test_every_uav_crosses_the_square_through_its_centre_from_a_grid_node_of_its_edge(
    n_uav: int,
) -> None:
    uavs = perimeter_fleet(n_uav, (0.0, 1000.0), 100.0)
    assert len(uavs) == n_uav
    starts = np.array([u["start"] for u in uavs])
    ends = np.array([u["destination"] for u in uavs])
    np.testing.assert_allclose(starts + ends, 1000.0)  # point reflections through (500, 500)
    for p in np.concatenate([starts, ends]):
        assert np.min(np.abs([p[0], p[1], p[0] - 1000.0, p[1] - 1000.0])) == 0.0  # on an edge
        np.testing.assert_allclose(p / 100.0, np.round(p / 100.0))  # a grid node
    # evenly spread: UAV u at u P / U along the perimeter, rounded to the nearest grid step
    arc = np.array([_arc(p) for p in starts])
    assert np.all(np.abs(arc - 4000.0 * np.arange(n_uav) / n_uav) <= 50.0)


def _arc(p: np.ndarray) -> float:
    """Arc length [m] of a point of [0, 1000]^2's boundary, counter-clockwise from (0, 0)."""
    x, y = p
    if y == 0.0:
        return x
    if x == 1000.0:
        return 1000.0 + y
    if y == 1000.0:
        return 3000.0 - x
    return 4000.0 - y


def test_the_rule_gives_the_papers_mission_the_crossing_pair_and_the_corners() -> None:
    sc = trajopt.make_scenario(0)
    (one,) = perimeter_fleet(1)
    assert tuple(one["start"]) == sc.start and tuple(one["destination"]) == sc.destination
    assert [u["start"] for u in perimeter_fleet(2)] == [[0.0, 0.0], [1000.0, 1000.0]]
    corners = {(0.0, 0.0), (1000.0, 0.0), (1000.0, 1000.0), (0.0, 1000.0)}
    assert {tuple(u["start"]) for u in perimeter_fleet(4)} == corners
    with pytest.raises(trajopt.TrajoptError, match="whole number of grid steps"):
        perimeter_fleet(2, (0.0, 1000.0), 300.0)
    with pytest.raises(trajopt.TrajoptError, match="n_uav must be"):
        perimeter_fleet(0)


# ---------------------------------------------------------------------------- its tasks
def test_the_study_runs_every_fleet_size_at_t_main_with_its_methods() -> None:
    config = eng.SweepConfig(studies=("fleet-size",), networks=3)
    got = eng.build_tasks(config)
    assert {t.T for t in got} == {defs.T_MAIN}
    by = {(t.variant, t.method): [] for t in got}
    for t in got:
        by[(t.variant, t.method)].append(t.seed)
    want = {(f"U{u}", "dp" if u <= 2 else "dp-coordinate") for u in defs.FLEET_SIZES}
    want |= {(f"U{u}", "ipopt-warm") for u in defs.FLEET_SIZES}
    assert set(by) == want and all(s == [0, 1, 2] for s in by.values())
    for t in got:  # each variant's fleet is the rule's
        sc = trajopt.make_scenario(t.seed, **dict(t.scenario))
        assert max(1, len(sc.uavs)) == int(t.variant[1:])
    quick = eng.build_tasks(eng.SweepConfig.quick_config(studies=("fleet-size",)))
    assert {t.variant for t in quick} == {"U1", "U2", "U3"}
    assert {t.seed for t in quick if t.method == "ipopt-warm"} == {0}  # extras on 1 network
    assert all(dict(t.scenario)["grid_spacing"] == 200.0 for t in quick)
    # the paper's studies stay the default; this one runs when named
    assert "fleet-size" not in eng.SweepConfig().studies
    assert "fleet-size" in defs.STUDIES


# ---------------------------------------------------------------------------- its rows
def _quick_specs(n_ue: int) -> dict[tuple[str, str], dict[str, Any]]:
    config = eng.SweepConfig.quick_config(studies=("fleet-size",), n_ue=n_ue)
    return {(t.variant, t.method): t.spec() for t in eng.build_tasks(config) if t.seed == 0}


def test_a_fleet_row_is_the_direct_solve_and_fits_its_spec_only() -> None:
    specs = _quick_specs(n_ue=8)
    dp2, nlp2 = specs["U2", "dp"], specs["U2", "ipopt-warm"]
    rows = tasks.run_chunk([dp2, nlp2])
    sc = trajopt.make_scenario(0, n_mbs=4, n_ue=8, **dp2["scenario"])
    direct = trajopt.solve(sc, "dp", "pf", defs.T_MAIN)
    row = rows[0]
    assert row["status"] == "optimal" and row["objective"] == direct.objective
    assert np.array_equal(np.array(row["waypoints"]), direct.waypoints)  # (N+1, 2, 2)
    assert row["capacity_min"] == float(direct.evaluation.per_ue_capacity.min())
    assert row["capacity_min"] <= row["capacity"]
    version = row["code_version"]
    assert tasks.row_misfit(row, dp2, version) is None
    one_uav = {**row, "waypoints": [p[0] for p in row["waypoints"]]}  # one UAV's shape
    assert "for each of 2 UAVs" in tasks.row_misfit(one_uav, dp2, version)
    # the NLP from the joint DP never ends below it, and keeps the separation as flown
    assert rows[1]["ok"] and rows[1]["objective"] >= row["objective"] - 1e-9 * abs(row["objective"])
    wp = np.array(rows[1]["waypoints"])
    assert wp.shape == (16, 2, 2)
    assert np.linalg.norm(wp[:, 0] - wp[:, 1], axis=1).min() >= sc.separation - 1e-6


# ---------------------------------------------------------------------------- its report
def _synthetic(n_ue: int = 10, networks: int = 4) -> tuple[eng.SweepResult, dict[Any, float]]:
    """A quick sweep's rows with made-up numbers (no solving): J rises with U and with the
    NLP, the capacities with J."""
    config = eng.SweepConfig.quick_config(
        studies=("fleet-size",), networks=networks, n_ue=n_ue, extra_networks=None
    )
    rows, truth = [], {}
    for t in eng.build_tasks(config):
        u = int(t.variant[1:])
        j = -100.0 + 7.0 * u + 3.0 * t.seed + (0.5 * u if t.method == "ipopt-warm" else 0.0)
        truth[(t.variant, t.method, t.seed)] = j
        rows.append({**{c: None for c in eng.COLUMNS}, **t.labels, "status": "optimal",
                     "ok": True, "objective": j, "capacity": 0.1 + 0.001 * j,
                     "capacity_min": 0.01 + 0.0001 * j, "solve_time_s": 0.1 * u,
                     "error": "", "waypoints": None})  # fmt: skip
    res = eng.SweepResult(rows=rows, config=config, n_tasks=len(rows), n_unique=len(rows),
                          n_cached=0, n_unavailable=0)  # fmt: skip
    return res, truth


def test_the_report_table_and_reading_are_the_rows_numbers(tmp_path: Path) -> None:
    res, truth = _synthetic()
    paths = rep.write_report(res, tmp_path)
    assert {p.name for p in paths} >= {"fleet-size_uavs.png", "report.md"}
    text = (tmp_path / "report.md").read_text()
    section = text.split(f"## {STUDY.title}")[1].split("\n## ")[0]
    j3 = [truth[("U3", "ipopt-warm", s)] for s in range(4)]
    q1, med, q3 = np.percentile(j3, [25, 50, 75])
    line = next(x for x in section.splitlines() if x.startswith("| 3 | `ipopt-warm` |"))
    assert f"{med:.1f} [{q1:.1f}, {q3:.1f}]" in line
    gain = np.median([j - truth[("U1", "ipopt-warm", s)] for s, j in enumerate(j3)])
    assert f"| {gain:.1f} [" in line
    cap = np.median([10 * (0.1 + 0.001 * j) for j in j3])  # n_ue x the mean capacity
    assert f"| {cap:.3f} [" in line
    assert "`grid`: each added UAV changes the median gain in J over one UAV by 1->2: +7.0, " \
           "2->3: +7.0." in section  # fmt: skip
    assert "on 12 (network, U) pairs: never below it" in section


def test_the_reading_says_when_the_nlp_ends_below_its_start() -> None:
    res, _ = _synthetic()
    bad = next(r for r in res.rows if r["variant"] == "U2" and r["method"] == "ipopt-warm")
    bad["objective"] -= 10.0
    vals = frep._Values(rep._Index(res.rows), STUDY, STUDY.run_variants(True), defs.T_MAIN, 10)
    (verdict,) = [s for s in frep._reading(vals, ["grid", "ipopt-warm"]) if "warm-started" in s]
    assert "on 12 (network, U) pairs: below it 1 times" in verdict


def test_the_fleet_figure_has_a_panel_per_quantity_and_a_line_per_method() -> None:
    res, _ = _synthetic()
    idx = rep._Index(res.rows)
    vals = frep._Values(idx, STUDY, STUDY.run_variants(True), defs.T_MAIN, 10)
    fig = frep.fleet_figure(vals, ["grid", "ipopt-warm"])
    assert [ax.get_xlabel() for ax in fig.axes] == ["UAVs U"] * 4
    (legend,) = fig.legends
    assert [t.get_text() for t in legend.get_texts()] == [
        "grid: dp (U = 1, 2), dp-coordinate (U = 3)",
        "ipopt-warm (warm-started from the grid method)",
    ]
    ys = fig.axes[0].lines[0].get_ydata()
    assert np.allclose(ys, [np.median([-100 + 7 * u + 3 * s for s in range(4)]) for u in (1, 2, 3)])
    frep._plt().close(fig)


def test_the_spread_of_values() -> None:
    s = frep.spread([3.0, 1.0, 2.0, math.nan, 4.0])
    assert (s.n, s.median, s.q1, s.q3, s.lo, s.hi) == (4, 2.5, 1.75, 3.25, 1.0, 4.0)
    assert frep.spread([]).fmt() == "-"


def test_the_command_line_estimates_a_fleet_sweep_before_running_it() -> None:
    """``trajopt reproduce`` sizes a sweep from its tasks' shapes: a fleet's are lists."""
    from trajopt.cli.commands import _sweep_rows

    quick = eng.SweepConfig.quick_config(studies=("fleet-size",))
    seconds, peak = _sweep_rows(quick)
    more, _ = _sweep_rows(eng.SweepConfig.quick_config(studies=("fleet-size",), networks=4))
    assert 0 < seconds < more and peak > 0
