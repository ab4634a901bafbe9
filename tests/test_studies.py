"""The studies engine: resume, workers, failures, cache keys, statistics and the report.

A tiny configuration (10 UEs, two T values, two networks) keeps the sweeps fast; one
two-worker LocalCluster serves the module, a one-worker cluster is started for the
worker-count test only.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from problems import held_elsewhere
from problems import synthetic_sweep as _synthetic
from tolerances import TOL

import trajopt
from trajopt.cli import main
from trajopt.compare import comparison as cmp
from trajopt.formulations.grid import grid_problem
from trajopt.studies import cache, tasks
from trajopt.studies import definitions as defs
from trajopt.studies import engine as eng
from trajopt.studies import report as rep

distributed = pytest.importorskip("distributed")

TINY = {
    "studies": ("schedulers", "backhaul"),
    "networks": 2,
    "n_ue": 10,
    "t_grid": (80.0, 240.0),
    "extra_methods": ("dp", "fake-row"),
    "extra_networks": 1,
}


def _cluster(n: int) -> tuple[Any, Any]:
    import logging

    cluster = distributed.LocalCluster(
        n_workers=n,
        threads_per_worker=1,
        processes=True,
        dashboard_address=":0",
        silence_logs=logging.ERROR,
    )
    return distributed.Client(cluster), cluster


@pytest.fixture(scope="module")
def client():
    c, cluster = _cluster(2)
    yield c
    c.close()
    cluster.close()


@pytest.fixture(autouse=True)
def _fake_row(monkeypatch: pytest.MonkeyPatch) -> None:
    """A comparison row whose method is never registered: it must be recorded, not run."""
    monkeypatch.setitem(
        cmp.COMPARE_METHODS, "fake-row", cmp.CompareMethod("fake-row", "no-such-method", {})
    )


def _numbers(rows: list[dict[str, Any]]) -> list[tuple[Any, ...]]:
    """The rows without the columns that depend on the machine's speed."""
    keep = [c for c in eng.COLUMNS if c not in eng.TIMING_COLUMNS]
    return [tuple(r[c] for c in keep) for r in rows]


def _cache_keys(out: Path) -> set[str]:
    return {p.stem for p in (out / "cache").glob("*.json")}


# ---------------------------------------------------------------------------- tasks and keys
def test_tasks_cover_every_point_of_the_config() -> None:
    config = eng.SweepConfig(**TINY)
    tasks = eng.build_tasks(config)
    sweep = [t for t in tasks if t.method == defs.get_study(t.study).variant(t.variant).method]
    # schedulers: 3 variants x 3 sizes; backhaul: 2 variants; each x 2 T x 2 seeds
    assert len(sweep) == (3 * 3 + 2) * 2 * 2
    extra = [t for t in tasks if t not in sweep]
    # extras on the main case only (4 MBSs), at T = 240, first network: dp (when it is not
    # the sweep's method) and the fake row
    assert {(t.n_mbs, t.T, t.seed) for t in extra} == {(4, 240.0, 0)}
    assert {(t.study, t.variant, t.method) for t in extra} == {
        ("schedulers", v, "fake-row") for v in ("pf", "sum", "p5")
    } | {("backhaul", v, m) for v in ("no-backhaul", "backhaul") for m in ("dp", "fake-row")}


def test_cache_key_changes_with_every_parameter() -> None:
    base = eng.Task("schedulers", "pf", "dp", "pf", 4, 100, 240.0, 0, (("uav_link", "fspl"),))
    k0 = eng.task_key(base.spec())
    changes = {
        "method": "dp+bezier",
        "objective_name": "sum",
        "n_mbs": 3,
        "n_ue": 99,
        "T": 248.0,
        "seed": 1,
        "scenario": (("uav_link", "mixture"),),
    }
    for name, value in changes.items():
        t = eng.Task(**{**base.__dict__, name: value})
        assert eng.task_key(t.spec()) != k0, name
    assert eng.task_key(base.spec(), version="another code version") != k0
    # labels are not part of the computation, and nor is a field spelled at its default
    same = eng.Task(**{**base.__dict__, "study": "pathloss", "variant": "fspl"})
    assert eng.task_key(same.spec()) == k0
    spelled = eng.Task(**{**base.__dict__, "scenario": (("antenna", "omni"), ("uav_link", "fspl"))})
    assert eng.task_key(spelled.spec()) == k0


def test_the_checksum_binds_the_row_to_its_key_spec_and_code(tmp_path: Path) -> None:
    """An entry's checksum changes with its key, spec, row and code version; a row moved
    with its checksum under another key and spec does not verify (read_entry alone, which
    knows no row layout)."""
    version = eng.code_version()
    specs = [eng.Task("s", "v", "dp", "pf", 2, 10, T, 0).spec() for T in (80.0, 240.0)]
    keys = [eng.task_key(spec, version) for spec in specs]
    rows = [{"objective": -1.0}, {"objective": -2.0}]
    checksum = cache.entry_checksum(keys[0], specs[0], rows[0], version)
    for other in (
        (keys[1], specs[0], rows[0], version),
        (keys[0], specs[1], rows[0], version),
        (keys[0], specs[0], rows[1], version),
        (keys[0], specs[0], rows[0], "another code version"),
    ):
        assert cache.entry_checksum(*other) != checksum
    paths = [
        cache.write_entry(tmp_path, k, spec, row, version)
        for k, spec, row in zip(keys, specs, rows, strict=True)
    ]
    assert cache.read_entry(tmp_path, keys[1], specs[1], version) == (rows[1], False)
    a, b = (json.loads(path.read_text()) for path in paths)
    b["row"], b["checksum"] = a["row"], a["checksum"]
    paths[1].write_text(json.dumps(b))
    assert cache.read_entry(tmp_path, keys[1], specs[1], version) == (None, True)
    assert cache.read_entry(tmp_path, keys[0], specs[0], version) == (rows[0], False)


def test_worker_row_matches_a_direct_solve() -> None:
    """run_task builds the seeded network and solves it as the public API does."""
    for method, smooth in (("dp", None), ("dp+bezier", "bezier")):
        t = eng.Task("s", "v", method, "p5", 3, 12, 160.0, 5, (("uav_link", "mixture"),))
        row = eng.run_task(t.spec())
        sc = trajopt.make_scenario(5, "fixed", n_mbs=3, n_ue=12, uav_link="mixture")
        ref = trajopt.solve(sc, "dp", "p5", 160.0, smooth=smooth)
        assert row["status"] == "optimal" and row["ok"] and row["error"] == ""
        for col in ("objective", "capacity", "outage"):
            assert row[col] == pytest.approx(getattr(ref.evaluation, col), rel=TOL["objective_rel"])
        assert np.allclose(row["waypoints"], ref.waypoints, atol=TOL["position_abs"], rtol=0)


def test_a_row_fits_its_own_spec_only() -> None:
    """row_misfit: a worker's row fits its spec (an error row too); a row stating another
    spec, from other code, with an ``ok`` its status and waypoints do not give, or with
    another count of waypoints than the spec's mission (N + 1 = T / delta + 1) does not."""
    version = eng.code_version()
    spec = eng.Task("s", "v", "dp", "pf", 2, 10, 80.0, 0).spec()
    row = eng.run_task(spec)
    assert row["ok"] and len(row["waypoints"]) == 11
    assert tasks.row_misfit(row, spec, version) is None
    others = {
        "method": "dp+bezier",
        "objective": "sum",
        "T": 240.0,
        "seed": 1,
        "n_mbs": 3,
        "n_ue": 11,
        "layout": "ppp",
        "scenario": {"uav_link": "fspl"},
    }
    for name, value in others.items():
        assert tasks.row_misfit(row, {**spec, name: value}, version) == (
            "it states another spec"
        ), name
    # the waypoint count is checked against the spec's own mission, whatever the row states
    for name, value in (("T", 240.0), ("scenario", {"delta": 4.0})):
        other = {**spec, name: value}
        assert "11 waypoints for a mission of N + 1 = " in tasks.row_misfit(
            {**row, "spec": other}, other, version
        ), name
    broken = {
        "code_version": {"code_version": "f" * 64},
        "status": {"status": "done"},
        "ok": {"ok": False},
        "no waypoints": {"waypoints": None},
        "one waypoint less": {"waypoints": row["waypoints"][:-1]},
        "not pairs": {"waypoints": [[*p, 0.0] for p in row["waypoints"]]},
    }
    for name, change in broken.items():
        assert tasks.row_misfit({**row, **change}, spec, version) is not None, name
    below = {**spec, "T": 8.0}  # below T_min: an error row, which fits, without waypoints
    error_row = eng.run_task(below)
    assert error_row["status"] == "error" and tasks.row_misfit(error_row, below, version) is None
    assert "no mission" in tasks.row_misfit(
        {**error_row, "waypoints": row["waypoints"]}, below, version
    )


def test_a_worker_row_of_another_spec_is_not_cached(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A worker that sends a network's rows back in the wrong order: the rows do not fit
    the specs they come back for, so they are error rows, and nothing is cached."""
    real = tasks.run_chunk
    monkeypatch.setattr(eng, "run_chunk", lambda specs: real(specs)[::-1])
    config = eng.SweepConfig(**{**TINY, "studies": ("bezier",), "extra_methods": ()})
    with distributed.Client(
        processes=False, n_workers=1, threads_per_worker=1, dashboard_address=":0"
    ) as threads:
        res = eng.run_studies(config, tmp_path, client=threads, progress=False)
    assert res.rows and all(r["status"] == "error" for r in res.rows)
    assert all("is not its spec's (it states another spec)" in r["error"] for r in res.rows)
    assert not _cache_keys(tmp_path)


def _without_timing(row: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in row.items() if k not in eng.TIMING_COLUMNS}


def test_a_network_chunk_gives_the_rows_of_separate_runs() -> None:
    """run_chunk (shared scenario, rate map and one recursion per variant and objective)
    against run_task on each spec alone: the same rows bit for bit, failures included
    (an invalid variant, a T below T_min in a group, a row that is not registered), and a
    MIP row, which runs trajopt.solve on the shared scenario."""
    net = {"layout": "fixed", "n_mbs": 3, "n_ue": 12, "seed": 4}
    specs = [
        {**net, "method": m, "objective": o, "T": T, "scenario": sc}
        for sc in ({}, {"uav_link": "mixture"}, {"backhaul": True})
        for o in ("pf", "p5")
        for T in (240.0, 80.0, 400.0)
        for m in ("dp", "dp+bezier")
    ]
    specs += [
        {**net, "method": "dp", "objective": "sum", "T": T, "scenario": {}} for T in (80.0, 72.0)
    ]
    specs.append({**net, "method": "dp", "objective": "pf", "T": 80.0, "scenario": {"h_uav": -5.0}})
    specs.append({**net, "method": "fake-row", "objective": "pf", "T": 80.0, "scenario": {}})
    specs.append({**net, "method": "mip", "objective": "pf", "T": 80.0, "scenario": {}})
    rows = tasks.run_chunk(specs)
    alone = [tasks.run_task(s) for s in specs]
    assert [_without_timing(r) for r in rows] == [_without_timing(r) for r in alone]
    assert sum(r["status"] == "optimal" for r in rows) == 3 * 2 * 3 * 2 + 1 + 1
    assert {r["error"].split(":")[0] for r in rows if r["status"] == "error"} == {
        "MissionError",
        "ScenarioError",
        "UnknownNameError",
    }
    # a group's shared times are split equally among its rows
    group = [r for s, r in zip(specs, rows, strict=True) if s["scenario"] == {"backhaul": True}
             and s["objective"] == "p5"]  # fmt: skip
    assert len(group) == 6 and len({(r["solve_time_s"], r["build_time_s"]) for r in group}) == 1


def test_physics_are_shared_by_the_runs_of_a_network_variant() -> None:
    spec = {"layout": "fixed", "n_mbs": 2, "n_ue": 10, "seed": 3, "scenario": {"antenna": "dipole"}}
    p = tasks.physics_for({**spec, "method": "dp", "objective": "pf", "T": 80.0})
    assert tasks.physics_for({**spec, "method": "mip", "objective": "sum", "T": 240.0}) is p
    assert tasks.physics_for({**spec, "scenario": {}}) is not p
    assert tasks.physics_for({**spec, "seed": 4}) is not p
    a = p.grid_problem("pf", 12)
    b = p.grid_problem("pf", 30)
    assert a.rewards is b.rewards and a.n_steps == 12 and b.n_steps == 30
    sc = trajopt.make_scenario(3, "fixed", n_mbs=2, n_ue=10, antenna="dipole")
    ref = grid_problem(trajopt.Problem(sc, 240.0, "sum"))
    np.testing.assert_array_equal(p.grid_problem("sum", 30).rewards, ref.rewards)


def test_tasks_are_one_per_network_and_family_longest_first() -> None:
    config = eng.SweepConfig(**{**TINY, "extra_methods": ("dp", "ipopt-warm", "mip")})
    specs = {}
    for t in eng.build_tasks(config):
        spec = t.spec()
        specs[eng.task_key(spec, "v")] = spec
    chunks = eng._chunks(list(specs.items()), 0)

    def family(s: dict) -> tuple:
        # the DP rows of a network together; the others by scenario fields and objective
        if s["method"].startswith("dp"):
            return (tasks.network_key(s), "dp")
        return (tasks.network_key(s), json.dumps(s["scenario"], sort_keys=True), s["objective"])

    families = [{family(s) for _, s in ch} for ch in chunks]
    assert all(len(f) == 1 for f in families)  # one network and family per task
    assert len({next(iter(f)) for f in families}) == len(chunks)  # and one task for each
    assert sum(len(ch) for ch in chunks) == len(specs)
    # the smooth solve and the MIP of one variant share a task
    assert any({s["method"] for _, s in ch} == {"ipopt-warm", "mip"} for ch in chunks)
    assert chunks[0][0][1]["method"] in ("ipopt-warm", "mip")  # the long solves go first
    # a size cuts tasks, never mixing networks
    cut = eng._chunks(list(specs.items()), 4)
    assert max(len(ch) for ch in cut) == 4 and sum(len(ch) for ch in cut) == len(specs)
    assert all(len({tasks.network_key(s) for _, s in ch}) == 1 for ch in cut)


_KILLED_SWEEP = """
import os, signal, sys
import distributed
from trajopt.studies import engine as eng
config = eng.SweepConfig(
    studies=("schedulers",), networks=2, n_ue=10, t_grid=(80.0, 240.0), extra_methods=()
)
def die(n, row):
    if n == int(sys.argv[2]):
        os.kill(os.getpid(), signal.SIGKILL)
with distributed.Client(processes=False, n_workers=1, threads_per_worker=1,
                        dashboard_address=":0") as client:
    eng.run_studies(config, sys.argv[1], client=client, progress=False, on_result=die)
"""


@pytest.mark.slow
def test_a_sweep_killed_mid_task_resumes_where_it_stopped(tmp_path: Path) -> None:
    """kill -9 of the driver after 8 rows, in the middle of a network's task (6 rows each):
    the rows cached before are kept, the lock is free, and the rerun computes the rest
    only (the killed task's uncached rows included) and gives the table of a clean run."""
    out = tmp_path / "killed"
    proc = subprocess.run([sys.executable, "-c", _KILLED_SWEEP, str(out), "8"], timeout=300)
    assert proc.returncode == -9
    done = _cache_keys(out)
    assert len(done) == 8
    config = eng.SweepConfig(
        studies=("schedulers",), networks=2, n_ue=10, t_grid=(80.0, 240.0), extra_methods=()
    )
    cache.code_version.cache_clear()  # the child hashed the tree just now: hash it again too
    with distributed.Client(
        processes=False, n_workers=1, threads_per_worker=1, dashboard_address=":0"
    ) as threads:
        again = eng.run_studies(config, out, client=threads, progress=False)
        clean = eng.run_studies(config, tmp_path / "clean", client=threads, progress=False)
    assert again.n_cached == 8 and again.n_recomputed == 0
    assert again.n_submitted == clean.n_submitted - 8 and not set(again.submitted) & done
    assert _numbers(again.rows) == _numbers(clean.rows)


# ---------------------------------------------------------------------------- the sweep
@pytest.mark.slow
def test_resume_recomputes_nothing_and_gives_the_same_table(client, tmp_path: Path) -> None:
    config = eng.SweepConfig(**TINY, chunk_size=1)
    full = eng.run_studies(config, tmp_path / "full", client=client, progress=False)
    runnable = full.n_unique - full.n_unavailable
    assert full.n_cached == 0 and full.n_submitted == runnable > 10

    k = 7

    def stop(n: int, row: dict[str, Any]) -> None:
        if n == k:
            raise KeyboardInterrupt

    out = tmp_path / "resumed"
    with pytest.raises(KeyboardInterrupt):
        eng.run_studies(config, out, client=client, progress=False, on_result=stop)
    done = _cache_keys(out)
    assert k <= len(done) < runnable
    again = eng.run_studies(config, out, client=client, progress=False)
    assert again.n_cached == len(done)
    assert again.n_submitted == runnable - len(done)
    assert not set(again.submitted) & done  # nothing that finished is submitted again
    assert _numbers(again.rows) == _numbers(full.rows)
    # a third run computes nothing at all
    third = eng.run_studies(config, out, client=client, progress=False)
    assert third.n_submitted == 0 and _numbers(third.rows) == _numbers(full.rows)
    text = (out / "runs.csv").read_text()
    head = next(csv.reader([text.splitlines()[0]]))
    assert tuple(head) == eng.COLUMNS
    assert len(text.splitlines()) == 1 + full.n_tasks


@pytest.mark.slow
def test_one_and_two_workers_give_the_same_numbers(client, tmp_path: Path) -> None:
    config = eng.SweepConfig(**{**TINY, "studies": ("schedulers",)})
    two = eng.run_studies(config, tmp_path / "two", client=client, progress=False)
    c1, cluster1 = _cluster(1)
    try:  # through the scheduler's address, as ``--cluster tcp://HOST:PORT`` does
        one = eng.run_studies(
            eng.SweepConfig(**{**TINY, "studies": ("schedulers",)}, chunk_size=1),
            tmp_path / "one",
            scheduler=cluster1.scheduler_address,
            progress=False,
        )
    finally:
        c1.close()
        cluster1.close()
    assert one.n_workers == 1 and two.n_workers == 2
    assert one.n_submitted == two.n_submitted > 0
    assert _numbers(one.rows) == _numbers(two.rows)
    assert all(r["ok"] for r in one.rows if r["method"] != "fake-row")


@pytest.mark.slow
def test_a_failing_task_is_recorded_and_the_others_finish(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """One variant's solve raises (patched in: the workers are threads of this process),
    another's scenario is invalid: both are error rows with their text, the rest finish.

    The DP rows of a network run on the shared path (:func:`tasks.run_dp_group`) and fall
    back to :func:`tasks.run_task` when it raises, so the failure is injected in both."""
    broken = defs.Study(
        name="test-broken",
        title="test only",
        paper_figure="-",
        variants=(
            defs.Variant("good", "good"),
            defs.Variant("boom", "boom", objective="sum"),  # the patched solve raises
            defs.Variant("invalid", "invalid", scenario={"h_uav": -5.0}),  # ScenarioError
        ),
        trajectories=False,
    )
    monkeypatch.setitem(defs.STUDIES, broken.name, broken)
    real_solve = trajopt.solve

    def solve(scenario: Any, method: str, objective: str, T: float, **kw: Any) -> Any:
        if objective == "sum":
            raise RuntimeError("injected failure")
        return real_solve(scenario, method, objective, T, **kw)

    monkeypatch.setattr(tasks, "solve", solve)
    real_group = tasks.run_dp_group

    def run_dp_group(specs: list[dict[str, Any]]) -> list[dict[str, Any]]:
        if any(s["objective"] == "sum" for s in specs):
            raise RuntimeError("injected failure")
        return real_group(specs)

    monkeypatch.setattr(tasks, "run_dp_group", run_dp_group)
    config = eng.SweepConfig(**{**TINY, "studies": (broken.name,), "extra_methods": ()})
    with distributed.Client(
        processes=False, n_workers=2, threads_per_worker=1, dashboard_address=":0"
    ) as threads:
        res = eng.run_studies(config, tmp_path, client=threads, progress=False)
        by_variant: dict[str, list[dict[str, Any]]] = {}
        for r in res.rows:
            by_variant.setdefault(r["variant"], []).append(r)
        assert len(res.rows) == 3 * 2 * 2
        assert all(r["status"] == "optimal" and r["ok"] for r in by_variant["good"])
        assert all(
            r["status"] == "error" and not r["ok"] for r in res.rows if r["variant"] != "good"
        )
        assert all(r["error"] == "RuntimeError: injected failure" for r in by_variant["boom"])
        assert all(
            "ScenarioError" in r["error"] and "h_uav" in r["error"] for r in by_variant["invalid"]
        )
        # errors are results too: cached, not recomputed on a restart
        again = eng.run_studies(config, tmp_path, client=threads, progress=False)
    assert again.n_submitted == 0 and _numbers(again.rows) == _numbers(res.rows)
    # and the report lists them
    paths = rep.write_report(res, tmp_path)
    text = (tmp_path / "report.md").read_text()
    assert "RuntimeError: injected failure" in text and "ScenarioError" in text
    assert all(p.exists() for p in paths)


def test_a_worker_with_other_code_is_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Workers that run another code version: refused before anything is submitted, and a
    row computed by other code (a worker changed after the check) is an error, not cached.

    The workers are threads of this process; the patched version tells them from the
    driver (the main thread).
    """
    import threading

    driver = eng.code_version()
    agree = {"n": 0}  # worker calls answered with the driver's version before differing

    def version() -> str:
        if threading.current_thread() is threading.main_thread():
            return driver
        agree["n"] -= 1
        return driver if agree["n"] >= 0 else "f" * 64

    monkeypatch.setattr(cache, "code_version", version)
    config = eng.SweepConfig(**{**TINY, "studies": ("bezier",), "extra_methods": ()})
    with distributed.Client(
        processes=False, n_workers=1, threads_per_worker=1, dashboard_address=":0"
    ) as threads:
        with pytest.raises(trajopt.TrajoptError, match="code version"):
            eng.run_studies(config, tmp_path, client=threads, progress=False)
        assert not _cache_keys(tmp_path)
        agree["n"] = 1  # the check passes (one worker), every row then says "ffff..."
        res = eng.run_studies(config, tmp_path, client=threads, progress=False)
    assert res.rows and all(r["status"] == "error" for r in res.rows)
    assert all("code version" in r["error"] for r in res.rows)
    assert not _cache_keys(tmp_path)


def test_unavailable_method_is_recorded_and_never_submitted(tmp_path: Path) -> None:
    """Only the fake row is left to run: nothing reaches a cluster (none is given)."""
    config = eng.SweepConfig(**{**TINY, "studies": ("backhaul",), "extra_methods": ("fake-row",)})
    tasks = eng.build_tasks(config)
    # pre-fill the cache with every runnable computation, by running it in this process
    version = eng.code_version()
    for t in tasks:
        if t.method != "fake-row":
            spec = t.spec()
            k = eng.task_key(spec, version)
            cache.write_entry(tmp_path / "cache", k, spec, eng.run_task(spec), version)
    bar = io.StringIO()
    res = eng.run_studies(config, tmp_path, stream=bar)  # would start a cluster if needed
    assert (
        f"{res.n_unique - 2}/{res.n_unique - 2} runs ({res.n_unique - 2} cached)" in bar.getvalue()
    )
    assert res.n_submitted == 0 and res.n_workers == 0
    fake = [r for r in res.rows if r["method"] == "fake-row"]
    assert len(fake) == 2 and all(r["status"] == "unavailable" for r in fake)
    assert all("not available" in r["error"] for r in fake)


# ---------------------------------------------------------------------------- a tampered cache
Entries = dict[tuple[str, float, int], Path]  # (method, T, seed) -> cache file


def _entries(out: Path) -> Entries:
    found = {}
    for path in (out / "cache").glob("*.json"):
        spec = json.loads(path.read_text())["spec"]
        found[spec["method"], spec["T"], spec["seed"]] = path
    return found


def _load(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text())


def _dump(path: Path, entry: dict[str, Any]) -> None:
    path.write_text(json.dumps(entry))


def _resign(entry: dict[str, Any]) -> dict[str, Any]:
    """The entry with its checksum made again over what it now holds (a forger's edit)."""
    checksum = cache.entry_checksum(
        entry["key"], entry["spec"], entry["row"], entry["code_version"]
    )
    return {**entry, "checksum": checksum}


def _swap(e: Entries) -> tuple[set[Path], int]:
    """Two entries' rows and checksums swapped, keys and specs kept: the T = 80 s
    dp+bezier entry then holds the T = 240 s DP's row (31 waypoints for 11)."""
    a, b = e["dp+bezier", 80.0, 0], e["dp", 240.0, 0]
    da, db = _load(a), _load(b)
    for f in ("row", "checksum"):
        da[f], db[f] = db[f], da[f]
    _dump(a, da)
    _dump(b, db)
    return {a, b}, 2


def _edit_objective(e: Entries) -> tuple[set[Path], int]:
    a = e["dp", 80.0, 1]
    entry = _load(a)
    entry["row"]["objective"] += 1.0
    _dump(a, entry)
    return {a}, 1


def _rename(e: Entries) -> tuple[set[Path], int]:
    """One entry's file renamed to another key's: the first is missing, the second wrong."""
    a, b = e["dp+bezier", 240.0, 1], e["dp", 80.0, 0]
    a.replace(b)
    return {a, b}, 1


def _copy(e: Entries) -> tuple[set[Path], int]:
    a, b = e["dp", 80.0, 0], e["dp", 80.0, 1]
    shutil.copyfile(a, b)
    return {b}, 1


def _move(e: Entries) -> tuple[set[Path], int]:
    """Another entry's row and checksum under a key and spec of their own."""
    a, b = e["dp", 240.0, 1], e["dp+bezier", 240.0, 0]
    da, db = _load(a), _load(b)
    db["row"], db["checksum"] = da["row"], da["checksum"]
    _dump(b, db)
    return {b}, 1


def _truncate(e: Entries) -> tuple[set[Path], int]:
    a = e["dp+bezier", 80.0, 1]
    a.write_text(a.read_text()[:50])
    return {a}, 1


def _old_format(e: Entries) -> tuple[set[Path], int]:
    a = e["dp", 240.0, 0]
    _dump(a, {**_load(a), "format": cache.CACHE_FORMAT - 1})
    return {a}, 1


def _forge_network(e: Entries) -> tuple[set[Path], int]:
    """Two networks' rows (same method and T: same waypoint count) swapped and their
    checksums made again: only the spec each row states tells them apart."""
    a, b = e["dp+bezier", 80.0, 0], e["dp+bezier", 80.0, 1]
    da, db = _load(a), _load(b)
    da["row"], db["row"] = db["row"], da["row"]
    _dump(a, _resign(da))
    _dump(b, _resign(db))
    return {a, b}, 2


def _forge_horizon(e: Entries) -> tuple[set[Path], int]:
    """The T = 240 s row claiming the T = 80 s spec, its checksum made again: only its
    waypoint count (31, for N + 1 = 11) gives it away."""
    a, b = e["dp", 80.0, 0], e["dp", 240.0, 0]
    da = _load(a)
    da["row"] = {**_load(b)["row"], "spec": da["spec"]}
    _dump(a, _resign(da))
    return {a}, 1


_ATTACKS = {
    f.__name__.lstrip("_"): f
    for f in (
        _swap, _edit_objective, _rename, _copy, _move, _truncate, _old_format,
        _forge_network, _forge_horizon,
    )
}  # fmt: skip


def _table(out: Path) -> list[dict[str, str]]:
    """``runs.csv`` without the columns that depend on the machine's speed."""
    with (out / "runs.csv").open() as fh:
        return [
            {c: v for c, v in r.items() if c not in eng.TIMING_COLUMNS} for r in csv.DictReader(fh)
        ]


@pytest.fixture(scope="module")
def quick_bezier(client, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A clean ``--quick`` sweep of the bezier study: 11 runs, every one cached."""
    out = tmp_path_factory.mktemp("clean")
    config = eng.SweepConfig.quick_config(studies=("bezier",))
    res = eng.run_studies(config, out, client=client, progress=False)
    assert res.n_unique == res.n_submitted == len(_cache_keys(out)) == 11
    return out


@pytest.mark.slow
@pytest.mark.parametrize("attack", list(_ATTACKS))
def test_a_tampered_cache_entry_is_recomputed(
    client, quick_bezier: Path, tmp_path: Path, attack: str
) -> None:
    """An entry that is not its key's and spec's (swapped, moved, renamed, copied, edited,
    truncated, of an old format, or forged with a checksum made again) is recomputed and
    counted: exactly the tampered entries, and the table is the clean run's."""
    out = tmp_path / "out"
    shutil.copytree(quick_bezier, out)
    tampered, n_invalid = _ATTACKS[attack](_entries(out))
    config = eng.SweepConfig.quick_config(studies=("bezier",))
    again = eng.run_studies(config, out, client=client, progress=False)
    assert sorted(again.submitted) == sorted(p.stem for p in tampered)
    assert again.n_recomputed == n_invalid
    assert again.n_cached == again.n_unique - len(tampered)
    assert _table(out) == _table(quick_bezier)
    third = eng.run_studies(config, out, client=client, progress=False)
    assert third.n_recomputed == 0 and third.n_submitted == 0


@pytest.mark.slow
def test_reproduce_recomputes_swapped_cache_entries(
    client, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The command line on two entries whose rows and checksums were swapped: it says
    which it recomputed, and ``runs.csv`` is the one before the swap."""
    out = tmp_path / "rep1"
    argv = ["reproduce", "--studies", "bezier", "--quick", "--out", str(out)]
    argv += ["--cluster", client.scheduler.address]
    assert main(argv) == 0
    clean = _table(out)
    _swap(_entries(out))
    capsys.readouterr()
    assert main(argv) == 0
    said = capsys.readouterr().out
    assert "11 runs (11 distinct): 9 cached, 2 computed" in said
    assert "; 2 cache entries failed verification and were recomputed" in said
    assert _table(out) == clean


@pytest.mark.slow
def test_a_second_sweep_on_the_same_folder_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    hold = (
        "import sys, time\nfrom trajopt.studies.cache import sweep_lock\n"
        "with sweep_lock(sys.argv[1]):\n    print('held', flush=True)\n    time.sleep(120)"
    )
    with held_elsewhere(hold, str(tmp_path)) as holder:
        assert main(["reproduce", "--quick", "--out", str(tmp_path)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and ".lock is locked" in err[0] and f"pid {holder.pid}" in err[0]
        with pytest.raises(cache.SweepLockedError):
            eng.run_studies(eng.SweepConfig(**TINY), tmp_path, progress=False)
    assert not (tmp_path / "runs.csv").exists()
    with cache.sweep_lock(tmp_path), cache.sweep_lock(tmp_path):  # free again, re-entrant
        pass


# ---------------------------------------------------------------------------- statistics
def test_t_interval_against_the_table_quantile() -> None:
    x = [1.0, 2.0, 3.0, 4.0]
    ci = rep.mean_ci(x)
    t975_df3 = 3.182446305284263  # Student t table, 0.975 quantile, 3 degrees of freedom
    half = t975_df3 * math.sqrt(sum((v - 2.5) ** 2 for v in x) / 3) / 2
    assert ci.n == 4 and ci.mean == pytest.approx(2.5, rel=TOL["closed_form_rel"])
    assert (ci.lo, ci.hi) == pytest.approx((2.5 - half, 2.5 + half), rel=TOL["closed_form_rel"])
    one = rep.mean_ci([3.0])
    assert one.n == 1 and math.isnan(one.lo) and one.overlaps(ci)
    assert not rep.mean_ci([10.0, 10.1, 9.9]).overlaps(ci)
    d = rep.paired_ci({0: 2.0, 1: 3.0, 2: 4.5}, {0: 1.0, 1: 2.0, 2: 3.0, 3: 99.0})
    assert d.n == 3 and d.mean == pytest.approx((1 + 1 + 1.5) / 3, rel=TOL["closed_form_rel"])


@pytest.mark.parametrize(
    ("better", "worse"),
    [("dp", "bezier"), pytest.param("bezier", "dp", marks=pytest.mark.slow)],  # the mirror
)
@pytest.mark.slow
def test_report_reading_follows_the_numbers(tmp_path: Path, better: str, worse: str) -> None:
    res = _synthetic({better: 0.2, worse: 0.1}, spread=0.001)
    rep.write_report(res, tmp_path)
    text = (tmp_path / "report.md").read_text()
    label = defs.get_study("bezier").variant(better).label
    assert f"The highest mean capacity is reached by {label} at 2 of 2 T values" in text
    assert f"The lowest mean outage is reached by {label} at 2 of 2 T values" in text
    assert "disjoint from the runner-up's at 2 of 2 T values" in text
    # the numbers behind the figure: mean [lo, hi] of 0.2, 0.201, 0.202
    ci = rep.mean_ci([0.2, 0.201, 0.202])
    assert f"{ci.mean:.4f} [{ci.lo:.4f}, {ci.hi:.4f}]" in text
    # overlapping intervals are reported as such
    noisy = _synthetic({better: 0.2, worse: 0.19}, spread=0.05)
    rep.write_report(noisy, tmp_path)
    assert (
        "disjoint from the runner-up's at 0 of 2 T values" in (tmp_path / "report.md").read_text()
    )
    # equal numbers on every network (up to float rounding) are a tie, not a win
    rep.write_report(_synthetic({better: 0.2, worse: 0.2 + 1e-16}, spread=0.001), tmp_path)
    text = (tmp_path / "report.md").read_text()
    assert "same capacity on every network at 2 T value(s) (80, 240 s): a tie" in text
    assert "The highest mean capacity is reached by" not in text


# ---------------------------------------------------------------------------- the command
@pytest.mark.slow
def test_reproduce_quick_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "rq"
    code = main(["reproduce", "--quick", "--workers", "2", "--out", str(out)])
    assert code == 0
    rows = list(csv.DictReader((out / "runs.csv").open()))
    assert len(rows) == len(eng.build_tasks(eng.SweepConfig.quick_config()))
    assert {r["study"] for r in rows} == set(defs.DEFAULT_STUDIES)
    dp_rows = [r for r in rows if r["method"] in ("dp", "dp+bezier")]
    assert dp_rows and all(r["status"] == "optimal" for r in dp_rows)
    text = (out / "report.md").read_text()
    for s in map(defs.get_study, defs.DEFAULT_STUDIES):
        assert f"## {s.title}" in text
    pngs = sorted(out.glob("*.png"))
    assert len(pngs) >= 2 * len(defs.DEFAULT_STUDIES)
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)
    # the capacity table of the bezier study holds the mean of runs.csv's rows
    caps = [
        float(r["capacity"])
        for r in rows
        if r["study"] == "bezier" and r["variant"] == "bezier" and float(r["T"]) == 240.0
    ]
    ci = rep.mean_ci(caps).clip(0.0, math.inf)  # a capacity is never negative
    section = text.split("## UAV mobility constraint")[1].split("## ")[0]
    row240 = next(line for line in section.splitlines() if re.match(r"\| 240 \|", line))
    assert f"{ci.mean:.4f} [{ci.lo:.4f}, {ci.hi:.4f}]" in row240
    assert "computed on 2 worker(s)" in capsys.readouterr().out


@pytest.mark.slow
def test_reproduce_cli_refuses_bad_input(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["reproduce", "--studies", "nope", "--out", "x"]) == 2
    assert "unknown study 'nope'" in capsys.readouterr().err
    assert main(["reproduce", "--networks", "0"]) == 2
    assert main(["reproduce", "--cluster", "tcp://h:1", "--workers", "2"]) == 2
    assert main(["reproduce", "--cluster", "notaurl"]) == 2
    assert "--cluster" in capsys.readouterr().err
