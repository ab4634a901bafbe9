"""The city study: its networks are the preset's, a run that would not fit its worker is a
``refused`` row, the quick sweep resumes after ``kill -9`` to the table of a clean run, and
its report's cost and results are the rows' numbers."""

from __future__ import annotations

import json
import signal
import statistics
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from trajopt.compare.comparison import REFUSED
from trajopt.problem.presets import PRESETS
from trajopt.studies import cache, city, tasks
from trajopt.studies import definitions as defs
from trajopt.studies import engine as eng
from trajopt.studies import report as rep

distributed = pytest.importorskip("distributed")

STUDY = defs.get_study("city")


def _numbers(rows: list[dict[str, Any]]) -> list[tuple[Any, ...]]:
    keep = [c for c in eng.COLUMNS if c not in eng.TIMING_COLUMNS]
    return [tuple(r[c] for c in keep) for r in rows]


def _threads() -> Any:
    return distributed.Client(
        processes=False, n_workers=1, threads_per_worker=1, dashboard_address=":0"
    )


# ---------------------------------------------------------------------------- its tasks
def test_the_study_runs_the_city_presets_networks_at_its_t_when_named() -> None:
    assert "city" not in defs.DEFAULT_STUDIES  # minutes a network: it runs when named
    got = eng.build_tasks(eng.SweepConfig(studies=("city",)))
    preset = PRESETS["city"]
    assert {(t.variant, t.method) for t in got} == {("dp", "dp"), ("bezier", "dp+bezier")}
    assert sorted(t.seed for t in got if t.method == "dp") == list(range(30))
    assert {(t.T, t.n_mbs, t.n_ue) for t in got} == {(preset.T, 50, 10_000)}
    task = next(t for t in got if t.seed == 7)
    assert tasks._make_scenario(task.spec()) == preset.scenario(7)  # the preset's network
    quick = eng.build_tasks(eng.SweepConfig.quick_config(studies=("city",)))
    assert len(quick) == 4 and {(t.T, t.n_mbs, t.n_ue) for t in quick} == {(800.0, 50, 1000)}
    sc = tasks._make_scenario(quick[0].spec())
    assert (sc.ue_square, sc.start, sc.destination) == (
        preset.scenario(0).ue_square,
        (0.0, 0.0),
        (5000.0, 5000.0),
    )
    assert sc.grid_spacing == 250.0 and sc.steps(800.0) == 40  # the quick form's grid


# ---------------------------------------------------------------------------- refusals
def _fake_worker(monkeypatch: pytest.MonkeyPatch, limit_bytes: float) -> None:
    worker = SimpleNamespace(
        address="tcp://192.0.2.9:1234", memory_manager=SimpleNamespace(memory_limit=limit_bytes)
    )
    monkeypatch.setattr(tasks, "_worker", lambda: worker)


def test_a_run_above_its_workers_memory_is_refused_and_not_cached(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    config = eng.SweepConfig.quick_config(studies=("city",), networks=1)
    spec = eng.build_tasks(config)[0].spec()
    sc = tasks.physics_for(spec).scenario
    from trajopt.util.limits import estimate_request

    need = estimate_request(sc, spec["T"], "dp").total_bytes
    _fake_worker(monkeypatch, 2 * need)
    assert tasks.refusal(spec, sc) is None  # fits twice over
    _fake_worker(monkeypatch, need / 2)
    why = tasks.refusal(spec, sc)
    assert why is not None and "by worker tcp://192.0.2.9:1234" in why
    assert "request needs about" in why and "DP grid: 529 nodes" in why
    with _threads() as client:  # the engine's threads see the same fake worker
        res = eng.run_studies(config, tmp_path, client=client, progress=False)
        again = eng.run_studies(config, tmp_path, client=client, progress=False)
    assert [r["status"] for r in res.rows] == [REFUSED, REFUSED]
    assert all(not r["ok"] and "request needs" in r["error"] for r in res.rows)
    assert not list((tmp_path / "cache").glob("*.json"))  # of that worker: never cached
    assert again.n_cached == 0 and again.n_submitted == 2


# ---------------------------------------------------------------------------- resume
_KILLED = """
import os, signal, sys
import distributed
from trajopt.studies import engine as eng
config = eng.SweepConfig.quick_config(studies=("city",), networks=3)
def die(n, row):
    if n == 2:  # the first network's two rows are cached
        os.kill(os.getpid(), signal.SIGKILL)
with distributed.Client(processes=False, n_workers=1, threads_per_worker=1,
                        dashboard_address=":0") as client:
    eng.run_studies(config, sys.argv[1], client=client, progress=False, on_result=die)
"""


def test_the_quick_city_sweep_resumes_after_a_kill_to_a_clean_runs_table(
    tmp_path: Path,
) -> None:
    out = tmp_path / "killed"
    proc = subprocess.run([sys.executable, "-c", _KILLED, str(out)], timeout=300)
    assert proc.returncode == -signal.SIGKILL
    done = {p.stem for p in (out / "cache").glob("*.json")}
    assert len(done) == 2
    config = eng.SweepConfig.quick_config(studies=("city",), networks=3)
    cache.code_version.cache_clear()  # the child hashed the tree: hash it here too
    with _threads() as client:
        again = eng.run_studies(config, out, client=client, progress=False)
        clean = eng.run_studies(config, tmp_path / "clean", client=client, progress=False)
        third = eng.run_studies(config, out, client=client, progress=False)
    assert again.n_cached == 2 and again.n_recomputed == 0
    assert again.n_submitted == clean.n_submitted - 2 == 4 and not set(again.submitted) & done
    assert _numbers(again.rows) == _numbers(clean.rows)
    assert all(r["ok"] for r in again.rows)
    # verified: every entry reads back whole, of its spec and code, and nothing is left to run
    specs = {
        cache.task_key(t.spec(), again.code_version): t.spec() for t in eng.build_tasks(config)
    }
    for key, spec in specs.items():
        row, invalid = cache.read_entry(out / "cache", key, spec, again.code_version)
        assert row is not None and not invalid
        assert tasks.row_misfit(row, spec, again.code_version) is None
    assert third.n_submitted == 0 and third.n_recomputed == 0 and third.n_cached == 6
    assert json.loads((out / "runs.json").read_text())["columns"] == list(eng.COLUMNS)
    _check_report(again, tmp_path / "report")


def _check_report(res: eng.SweepResult, out: Path) -> None:
    """The city section's results and cost are the rows' numbers."""
    out.mkdir()
    rep.write_report(res, out)
    text = (out / "report.md").read_text()
    section = text.split(f"## {STUDY.title}")[1].split("\n## ")[0]
    dp = [r for r in res.rows if r["method"] == "dp"]
    j = rep.mean_ci(r["objective"] for r in dp)
    assert f"| PF rate (DP) (`dp`) | 3 / 3 | {j.fmt('.2f')} |" in section
    wall = [r["wall_time_s"] for r in dp]
    cpu = [r["cpu_time_s"] for r in dp]
    line = next(x for x in section.splitlines() if x.startswith("| PF rate (DP) (`dp`) | 3 |"))
    assert f"| {statistics.median(wall):.2f} / {max(wall):.2f} |" in line
    assert f"| {statistics.median(cpu):.2f} / {max(cpu):.2f} |" in line
    workers = {r["worker"] for r in res.rows}
    assert len(workers) == 2 and all(w.startswith("inproc://") for w in workers)  # killed, resumed
    assert f"computed by {len(workers)} Dask worker process(es)" in section


def test_the_quick_form_is_the_city_at_a_coarser_grid() -> None:
    """The quick form changes the grid and the step only: every other field is the city's."""
    changed = {
        k for k in city.QUICK_CITY_FIELDS if city.QUICK_CITY_FIELDS[k] != city.CITY_FIELDS[k]
    }
    assert changed == {"flight_square", "grid_spacing", "delta"}
    sc = tasks._make_scenario(
        eng.build_tasks(eng.SweepConfig.quick_config(studies=("city",)))[0].spec()
    )
    reach = sc.v_max * sc.delta
    assert reach >= 250.0 * 2**0.5  # a step reaches the diagonal neighbour


def test_a_large_rate_map_is_not_kept_and_gives_the_same_rows(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Above PHYSICS_RATE_ELEMENTS the rewards are reduced a chunk at a time and the (nodes,
    UEs) rates are not held by the worker's cache of physics: the rows are the same bits."""
    specs = [t.spec() for t in eng.build_tasks(eng.SweepConfig.quick_config(studies=("city",)))]
    net = [s for s in specs if s["seed"] == 0]
    tasks._physics_cache.clear()
    kept = tasks.run_chunk(net)
    assert tasks.physics_for(net[0])._rates  # 529 x 1000 rates: kept
    monkeypatch.setattr(tasks, "PHYSICS_RATE_ELEMENTS", 1000)
    tasks._physics_cache.clear()
    chunked = tasks.run_chunk(net)
    assert not tasks.physics_for(net[0])._rates  # only the rewards
    for a, b in zip(kept, chunked, strict=True):
        assert (a["objective"], a["capacity"], a["waypoints"]) == (
            b["objective"],
            b["capacity"],
            b["waypoints"],
        )
    tasks._physics_cache.clear()
