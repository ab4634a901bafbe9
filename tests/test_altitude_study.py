"""The study "does altitude pay": its variants, its rows through the engine (verified, resumed)
and its report, read back from the numbers."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

import trajopt
from trajopt.cli import main
from trajopt.studies import altitude_report as arep
from trajopt.studies import definitions as defs
from trajopt.studies import engine as eng
from trajopt.studies import report as rep
from trajopt.studies import tasks
from trajopt.studies.altitude import ALTITUDE, LINKS

distributed = pytest.importorskip("distributed")

STUDY = defs.get_study("altitude")
#: A quick sweep on one small network: 12 variants x T in (80, 240) s.
TINY: dict[str, Any] = {"studies": ("altitude",), "networks": 1, "n_ue": 8}


# ---------------------------------------------------------------------------- its tasks
def test_every_link_with_and_without_backhaul_flies_fixed_and_free_by_the_dp() -> None:
    got = eng.build_tasks(eng.SweepConfig(studies=("altitude",), networks=2))
    cases: dict[tuple[str, bool], set[str]] = {}
    for t in got:
        sc = dict(t.scenario)
        assert t.method == "dp" and t.objective_name == "pf"
        flight = "free" if "altitude" in sc else "fixed"
        if flight == "free":
            assert sc["altitude"] == ALTITUDE
        cases.setdefault((sc["uav_link"], sc["backhaul"]), set()).add(flight)
    assert cases == {(link, bh): {"fixed", "free"} for link in LINKS for bh in (False, True)}
    assert {t.T for t in got} == set(defs.FULL_T_GRID)  # the sweep's grid, no extra rows
    assert len(got) == 12 * len(defs.FULL_T_GRID) * 2
    # runs when named, and the command line names it
    assert "altitude" not in eng.SweepConfig().studies and "altitude" in defs.STUDIES


def test_the_command_line_lists_the_study(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["reproduce", "--list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    by = {ln.split()[0]: ln for ln in lines}  # other studies may follow it in the registry
    assert by["fleet-size"].split()[1] == by["altitude"].split()[1] == "when"
    assert by["altitude"].endswith(STUDY.title) and lines[0].split()[:2] == [
        "schedulers",
        "default",
    ]


# ---------------------------------------------------------------------------- its rows
def test_a_free_row_is_the_3d_dp_and_fits_its_spec_only() -> None:
    config = eng.SweepConfig.quick_config(**TINY)
    specs = {(t.variant, t.T): t.spec() for t in eng.build_tasks(config)}
    free, fixed = specs["mixture-backhaul-free", 240.0], specs["mixture-backhaul-fixed", 240.0]
    assert tasks.dp_smoothing(fixed)[0] and not tasks.dp_smoothing(free)[0]
    rows = tasks.run_chunk([fixed, free])
    sc = trajopt.make_scenario(0, n_mbs=4, n_ue=8, **free["scenario"])
    direct = trajopt.solve(sc, "dp", "pf", 240.0)
    assert rows[1]["objective"] == direct.objective
    assert np.array_equal(np.array(rows[1]["waypoints"]), direct.waypoints)  # (N+1, 3)
    assert rows[1]["objective"] >= rows[0]["objective"]  # 120 m is one of its levels
    version = rows[1]["code_version"]
    assert tasks.row_misfit(rows[1], free, version) is None
    flat = {**rows[1], "waypoints": [p[:2] for p in rows[1]["waypoints"]]}
    assert "[x, y, h] triples" in tasks.row_misfit(flat, free, version)
    raised = {**rows[0], "spec": free, "waypoints": [[*p, 120.0] for p in rows[0]["waypoints"]]}
    assert tasks.row_misfit(raised, free, version) is None  # a 3D row of the free spec
    assert "[x, y] pairs" in tasks.row_misfit({**raised, "spec": fixed}, fixed, version)


def test_a_quick_sweep_resumes_verified_and_its_report_is_the_rows(tmp_path: Path) -> None:
    """Interrupted, resumed, run again: the 3D rows are cached, verified and used (nothing
    is recomputed), and the report's table holds the rows' gains and heights."""
    config = eng.SweepConfig.quick_config(**TINY, chunk_size=2)

    def stop(n: int, row: dict[str, Any]) -> None:
        if n == 5:
            raise KeyboardInterrupt

    with distributed.Client(processes=False, n_workers=1, threads_per_worker=1,
                            dashboard_address=":0") as client:  # fmt: skip
        with pytest.raises(KeyboardInterrupt):
            eng.run_studies(config, tmp_path, client=client, progress=False, on_result=stop)
        done = {p.stem for p in (tmp_path / "cache").glob("*.json")}
        again = eng.run_studies(config, tmp_path, client=client, progress=False)
        third = eng.run_studies(config, tmp_path, client=client, progress=False)
    assert again.n_cached == len(done) > 0 and not set(again.submitted) & done
    assert again.n_submitted == again.n_unique - len(done)
    assert third.n_submitted == 0 and third.n_recomputed == 0
    assert all(r["ok"] for r in third.rows)
    rep.write_report(third, tmp_path)
    section = (tmp_path / "report.md").read_text().split(f"## {STUDY.title}")[1]
    assert (tmp_path / "altitude_gain.png").read_bytes()[:4] == b"\x89PNG"
    by = {(r["variant"], r["T"]): r for r in third.rows}
    free, fixed = by["hata-free", 240.0], by["hata-fixed", 240.0]
    gain = 100.0 * (free["objective"] - fixed["objective"]) / abs(fixed["objective"])
    mean_h, low = arep.flown_heights(free["waypoints"], ALTITUDE["min"])
    line = next(x for x in section.splitlines() if x.startswith("| OHPLM, no backhaul |"))
    want = f"| 1 | {gain:.2f} | {gain:.2f} | {gain:.2f} | {int(gain > 0)}/1 | "
    assert want in line and line.endswith(f"| {mean_h:.0f} | {low:.0%} |")
    assert "on 12 (case, T, network) triples: never below it" in section


# ---------------------------------------------------------------------------- its report
def test_the_heights_flown_straight_between_the_waypoints() -> None:
    wp = [[0.0, 0.0, h] for h in (120.0, 80.0, 60.0, 60.0, 60.0, 80.0, 120.0)]
    mean_h, low = arep.flown_heights(wp, 60.0)
    assert mean_h == pytest.approx((100 + 70 + 60 + 60 + 70 + 100) / 6)
    assert low == pytest.approx(2 / 6)  # two steps at 60 m throughout, of six


def _synthetic(networks: int = 4) -> tuple[rep._Index, dict[tuple[str, float, int], float]]:
    """Rows with made-up numbers: the free flight gains 0.5 % x (link index + 1) + 0.1 % x
    seed on every network, flying its first two steps at 60 m."""
    config = eng.SweepConfig.quick_config(studies=("altitude",), networks=networks)
    rows, truth = [], {}
    for t in eng.build_tasks(config):
        link = t.variant.split("-")[0]
        base = -1000.0 - 10.0 * t.seed
        gain = 0.005 * (list(LINKS).index(link) + 1) + 0.001 * t.seed
        truth[(t.variant.rsplit("-", 1)[0], t.T, t.seed)] = gain
        free = t.variant.endswith("-free")
        n = int(t.T / 8.0)
        wp = [[0.0, 0.0, z] for z in [120.0, 60.0, 60.0, 60.0] + [120.0] * (n - 3)]
        rows.append({**{c: None for c in eng.COLUMNS}, **t.labels, "status": "optimal",
                     "ok": True, "objective": base * (1 - gain) if free else base,
                     "error": "", "waypoints": wp if free else None})  # fmt: skip
    return rep._Index(rows), truth


def test_the_table_and_reading_are_the_rows_numbers() -> None:
    idx, truth = _synthetic()
    vals = arep._Values(idx, STUDY)
    cases = arep.cases(STUDY.variants)
    assert [c.label for c in cases] == [
        "OHPLM, no backhaul", "OHPLM, backhaul", "FSPL, no backhaul", "FSPL, backhaul",
        "MPLM, no backhaul", "MPLM, backhaul",
    ]  # fmt: skip
    table = arep._table(vals, cases, 240.0)
    g = [100 * truth[("fspl-backhaul", 240.0, s)] for s in range(4)]
    line = next(x for x in table if x.startswith("| FSPL, backhaul |"))
    assert f"| 4 | {np.median(g):.2f} | {min(g):.2f} | {max(g):.2f} | 4/4 |" in line
    assert line.endswith(f"| {np.mean([90, 60, 60, 90] + [120] * 26):.0f} | {2 / 30:.0%} |")
    reading = arep._reading(vals, cases, [80.0, 240.0], 240.0)
    assert reading[0].startswith("At T = 240 s the free altitude gains most with MPLM")
    assert "on 48 (case, T, network) triples: never below it" in reading[1]


def test_the_reading_says_when_the_free_flight_ends_below_the_fixed_one() -> None:
    idx, _ = _synthetic()
    row = idx.by[("altitude", "hata-free", "dp", 4, 80.0)][2]
    row["objective"] = idx.by[("altitude", "hata-fixed", "dp", 4, 80.0)][2]["objective"] - 1.0
    reading = arep._reading(arep._Values(idx, STUDY), arep.cases(STUDY.variants), [80.0], 240.0)
    assert "below it 1 times (a fault)" in reading[1]
    fig = arep.gain_figure(arep._Values(idx, STUDY), arep.cases(STUDY.variants), [80.0, 240.0])
    assert [ax.get_xlabel() for ax in fig.axes] == ["mission duration T [s]"] * 2
    assert len(fig.legends[0].get_texts()) == 6
    rep._plt().close(fig)
