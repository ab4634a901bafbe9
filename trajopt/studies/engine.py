"""Execution of a sweep on Dask: plan from the cache, submit, collect, write the table.

The **driver** (the process that called :func:`run_studies`) holds the output folder's
lock (:func:`~trajopt.studies.cache.sweep_lock`) and owns the cache ``OUT/cache``
(:mod:`trajopt.studies.cache`). A cache file is written atomically as soon as its result
reaches the driver; before submitting, every task with a valid cache entry is skipped,
so a sweep that is killed and restarted with the same arguments recomputes nothing that
finished, and an invalid entry (copied, swapped, truncated, other code, or a row that
does not fit its spec: :func:`~trajopt.studies.tasks.row_misfit`) is computed again and
counted. Before submitting, the driver asks every worker for its code version
(``client.run``): if they differ, it hashes its own tree once more (it may have changed
while the cluster started) and refuses with a :class:`~trajopt.errors.TrajoptError`
unless they now agree; a row that still comes back from other code (a worker restarted
later) is an error, not cached. Modules a worker imports lazily after its first task are
not re-checked: do not edit the package under a running sweep.

Execution: ``distributed.LocalCluster(n_workers, threads_per_worker=1, processes=True)``
by default (``n_workers`` = ``os.cpu_count()`` unless given), or a ``Client`` connected to
a running scheduler (``scheduler="tcp://HOST:PORT"``), or a client passed in. A Dask task
runs the pending specs of one network and family (:func:`_chunks`): every ``dp`` /
``dp+bezier`` spec of the network in one task, so that the worker builds each variant's
scenario and rate map once and runs one backward recursion per variant and objective for
every T (:func:`~trajopt.studies.tasks.run_chunk`); the other specs of the network in one
task per physics variant and objective, so that its smooth solves (``ipopt-warm``,
``sca``) share the stage functions the worker built for the first (these tasks are short:
the progress, and what a kill loses, stay at about a second). Tasks are submitted longest
first (``client.map(run_chunk, ..., pure=False)``) and collected with ``as_completed``;
each row is cached as soon as its task's result arrives, so a killed sweep loses only the
tasks that were running. A row that its worker refused (its request's estimate exceeds the
worker's memory or the time limit: :func:`~trajopt.studies.tasks.refusal`) is recorded,
not cached. A progress bar goes to stderr.

Tasks, specs and the worker are in :mod:`trajopt.studies.tasks`, the table
(``runs.csv``, ``runs.json``) in :mod:`trajopt.studies.table`; their public names are
re-exported here.
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trajopt.compare.comparison import REFUSED
from trajopt.errors import TrajoptError
from trajopt.studies import cache
from trajopt.studies.cache import CACHE_FORMAT, SweepLockedError, code_version, task_key
from trajopt.studies.definitions import BOUND_ROW
from trajopt.studies.table import assemble, sort_key, to_csv, write_table
from trajopt.studies.tasks import (
    COLUMNS,
    TIMING_COLUMNS,
    SweepConfig,
    Task,
    build_tasks,
    dp_smoothing,
    error_text,
    network_key,
    physics_key,
    row_misfit,
    run_chunk,
    run_task,
)
from trajopt.util.io import is_terminal, write_progress

__all__ = [
    "CACHE_FORMAT",
    "COLUMNS",
    "TIMING_COLUMNS",
    "SweepConfig",
    "SweepLockedError",
    "SweepResult",
    "Task",
    "build_tasks",
    "check_scheduler",
    "code_version",
    "run_chunk",
    "run_studies",
    "run_task",
    "sort_key",
    "task_key",
    "to_csv",
    "write_table",
]

# A Dask scheduler address: ``PROTOCOL://HOST:PORT`` or ``HOST:PORT``.
_SCHEDULER = re.compile(
    r"^(?:(?:tcp|tls|ws|wss|ucx|inproc)://)?[^\s/:]+(?::\d{1,5})?$|^\[[0-9a-fA-F:]+\]:\d{1,5}$"
)


def check_scheduler(address: Any) -> str:
    """Refuse a scheduler address that is not ``[tcp|tls|...://]HOST:PORT``.

    Raises
    ------
    TrajoptError
        Naming the address (``--cluster`` on the command line).
    """
    ok = isinstance(address, str) and bool(_SCHEDULER.match(address))
    if ok and "://" not in address and ":" not in address:
        ok = False  # a bare word: no port, and no protocol either
    if not ok:
        raise TrajoptError(
            f"scheduler address {address!r} is not tcp://HOST:PORT (or PROTOCOL://HOST:PORT)"
        )
    return address


# ---------------------------------------------------------------------------- the driver
@dataclass
class SweepResult:
    """What :func:`run_studies` did.

    Attributes
    ----------
    rows : list of dict
        One per task, sorted, with the :data:`COLUMNS` and ``waypoints``.
    config : SweepConfig
    n_tasks, n_unique : int
        Tasks, and distinct computations among them.
    n_cached : int
        Computations found in the cache before submitting.
    n_unavailable : int
        Computations not run because their method is not registered.
    submitted : list of str
        Keys submitted to the workers, in submission order.
    elapsed_s : float [s]
    n_workers : int
        Workers of the cluster used (0 when nothing was submitted).
    code_version : str
    n_recomputed : int
        Cache entries found but invalid (see :func:`trajopt.studies.cache.read_entry` and
        :func:`trajopt.studies.tasks.row_misfit`), computed again.
    """

    rows: list[dict[str, Any]]
    config: SweepConfig
    n_tasks: int
    n_unique: int
    n_cached: int
    n_unavailable: int
    submitted: list[str] = field(default_factory=list)
    elapsed_s: float = 0.0
    n_workers: int = 0
    code_version: str = ""
    n_recomputed: int = 0

    @property
    def n_submitted(self) -> int:
        return len(self.submitted)


class _Progress:
    """A one-line progress bar on a stream (stderr); plain lines every 5 % off a terminal."""

    def __init__(self, total: int, done: int, stream: Any, enabled: bool) -> None:
        self.total, self.done, self.stream, self.enabled = total, done, stream, enabled
        self.start_done = done
        self.t0 = time.perf_counter()
        self.last = 0.0
        self.printed: int | None = None

    def update(self, n: int = 1, force: bool = False) -> None:
        self.done += n
        if not self.enabled:
            return
        now = time.perf_counter()
        if (
            not force
            and now - self.last < 0.2
            and self.done < self.total
            and is_terminal(self.stream)
        ):
            return
        width = 30
        frac = self.done / self.total if self.total else 1.0
        fill = int(width * frac)
        elapsed = now - self.t0
        ran = self.done - self.start_done
        eta = elapsed / ran * (self.total - self.done) if ran else math.nan
        left = f", ~{eta:5.0f} s left" if math.isfinite(eta) and self.done < self.total else ""
        text = (
            f"[{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} runs "
            f"({self.start_done} cached)  {elapsed:6.1f} s{left}   "
        )
        if write_progress(self.stream, text, self.done, self.total, self.printed):
            self.last, self.printed = now, self.done


#: Rough cost of one row by registry method, relative to a DP row: only to submit the
#: long tasks first, so that two workers do not end the sweep with one long task left.
_ROW_COST: dict[str, float] = {"dp": 1.0, "mip": 50.0}
_DEFAULT_ROW_COST = 200.0  # an NLP


def _family(spec: dict[str, Any]) -> str:
    """``"dp"`` for the specs :func:`~trajopt.studies.tasks.run_dp_group` shares work between;
    else the spec's physics variant and objective: the solves of one scenario and objective
    (``ipopt-warm``, ``sca``...) share its stage functions, built once per worker process."""
    try:
        plain_dp = dp_smoothing(spec)[0]
        return "dp" if plain_dp else f"{physics_key(spec)} {spec['objective']}"
    except Exception:  # malformed: its own task, where run_task reports it
        return f"malformed {spec.get('method')!r}"


def _row_cost(spec: dict[str, Any]) -> float:
    from trajopt.compare.presets import COMPARE_METHODS

    row = COMPARE_METHODS.get(spec["method"])
    return _ROW_COST.get(row.method, _DEFAULT_ROW_COST) if row is not None else 1.0


def _chunks(
    specs: list[tuple[str, dict[str, Any]]], size: int
) -> list[list[tuple[str, dict[str, Any]]]]:
    """The Dask tasks: the specs of one network and family (:func:`_family`), longest first.

    ``size > 0`` cuts each into tasks of at most ``size`` specs (a DP group cut in two
    runs two recursions: the same rows). Within a task, specs are ordered by variant,
    objective, T and method, so that a cut keeps each variant's runs together.
    """

    def order(item: tuple[str, dict[str, Any]]) -> tuple[Any, ...]:
        s = item[1]
        return (json.dumps(s["scenario"], sort_keys=True), s["objective"], s["T"], s["method"])

    groups: dict[tuple[Any, ...], list[tuple[str, dict[str, Any]]]] = {}
    for item in specs:
        groups.setdefault((*network_key(item[1]), _family(item[1])), []).append(item)
    chunks = []
    for key in sorted(groups, key=repr):  # a deterministic submission order
        ordered = sorted(groups[key], key=order)
        step = size if size > 0 else len(ordered)
        chunks.extend(ordered[i : i + step] for i in range(0, len(ordered), step))
    # Longest first (a stable sort: equal costs keep the order above).
    chunks.sort(key=lambda ch: -sum(_row_cost(s) for _, s in ch))
    return chunks


#: Dask settings of the LocalCluster a sweep starts (a cluster given by address or client
#: is left as it is).
LOCAL_CLUSTER_CONFIG: dict[str, Any] = {
    # Dask's default, 65536, makes glibc hand freed memory back at once, so every NumPy
    # temporary above 128 KiB (the rate matrix of a continuous evaluation) is a fresh mmap
    # whose pages fault in again: the same DP rows took 1.4x the CPU and 2x the wall time
    # of a plain process. A sweep's arrays are small; glibc's own threshold is kept.
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
    # The statistical profiler samples the task thread every 10 ms for the dashboard's
    # profile page: CPU and the GIL taken from runs made of short NumPy calls.
    "distributed.worker.profile.enabled": False,
}


def _start_client(scheduler: str | None, workers: int | None) -> tuple[Any, Any]:
    """A ``(client, cluster)`` pair: a Client on ``scheduler``, or on a new LocalCluster."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler is not None:
        check_scheduler(scheduler)
        return Client(scheduler), None
    n = workers if workers is not None else (os.cpu_count() or 1)
    with dask.config.set(LOCAL_CLUSTER_CONFIG):  # the nannies pass it on to their workers
        cluster = LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",
            silence_logs=logging.ERROR,
        )
    return Client(cluster), cluster


def _n_workers(client: Any) -> int:
    try:
        return len(client.scheduler_info()["workers"])
    except Exception:  # an exotic client: size unknown
        return 1


@dataclass
class _Plan:
    """Keys of the tasks, what the cache holds, and what is left to run."""

    keyed: list[tuple[Task, str]]
    specs: dict[str, dict[str, Any]]
    results: dict[str, dict[str, Any]]
    unavailable: dict[str, dict[str, Any]]
    pending: list[tuple[str, dict[str, Any]]]
    invalid: int = 0


def _plan(tasks: Sequence[Task], cache_dir: Path, version: str) -> _Plan:
    from trajopt.compare.presets import COMPARE_METHODS

    plan = _Plan([], {}, {}, {}, [])
    for t in tasks:
        spec = t.spec()
        k = cache.task_key(spec, version)
        plan.keyed.append((t, k))
        plan.specs.setdefault(k, spec)
    for k, spec in plan.specs.items():
        cached, invalid = cache.read_entry(cache_dir, k, spec, version)
        if cached is not None and row_misfit(cached, spec, version) is not None:
            cached, invalid = None, True  # a verified entry, but not its spec's row
        plan.invalid += invalid
        if cached is not None:
            plan.results[k] = cached
            continue
        row_method = COMPARE_METHODS.get(spec["method"])
        bound = spec["method"] == BOUND_ROW  # no comparison row: always available
        if not bound and (row_method is None or not row_method.available()):
            plan.unavailable[k] = {
                "status": "unavailable",
                "ok": False,
                "error": f"comparison method {spec['method']!r} is not available in this "
                "installation (its solver is not registered)",
            }
            continue
        plan.pending.append((k, spec))
    return plan


def _worker_version() -> str:
    """The code version a worker runs (called on every worker by ``client.run``)."""
    return cache.code_version()


def _agree_version(client: Any, version: str) -> str:
    """The code version shared by the driver and every worker, before anything is submitted.

    When the workers disagree with ``version``, the driver hashes its tree again (it may
    have changed while the cluster started) and accepts the new hash if every worker has
    it. Otherwise it refuses, naming both versions.

    Raises
    ------
    TrajoptError
        If the workers run other code than the driver.
    """
    theirs = set(client.run(_worker_version).values())
    if theirs <= {version}:
        return version
    clear = getattr(cache.code_version, "cache_clear", None)
    if clear is not None:
        clear()
    again = cache.code_version()
    if theirs <= {again}:
        return again
    raise TrajoptError(
        "the workers run trajopt code version(s) "
        + ", ".join(sorted(v[:12] for v in theirs))
        + f", the driver {again[:12]}: install the same trajopt on every worker"
    )


def _collect(
    client: Any,
    plan: _Plan,
    config: SweepConfig,
    cache_dir: Path,
    version: str,
    res: SweepResult,
    bar: _Progress,
    on_result: Callable[[int, dict[str, Any]], None] | None,
) -> None:
    """Submit the pending specs in chunks, cache each result as it arrives (in place)."""
    from distributed import as_completed

    futures: list[Any] = []
    try:
        res.n_workers = _n_workers(client)
        chunks = _chunks(plan.pending, config.chunk_size)
        futures = client.map(run_chunk, [[s for _, s in ch] for ch in chunks], pure=False)
        by_future = dict(zip(futures, chunks, strict=True))
        for ch in chunks:
            res.submitted.extend(k for k, _ in ch)
        bar.update(0, force=True)
        n_done = 0
        for fut in as_completed(futures):
            chunk = by_future[fut]
            try:
                rows = fut.result()
                cacheable = True
            except Exception as exc:  # the worker died: rows are errors, not cached
                rows = [{"status": "error", "ok": False, "error": error_text(exc)} for _ in chunk]
                cacheable = False
            for (k, spec), row in zip(chunk, rows, strict=True):
                misfit = row_misfit(row, spec, version) if cacheable else None
                if cacheable and row.get("code_version") != version:
                    row = {
                        "status": "error",
                        "ok": False,
                        "error": f"worker runs trajopt code version "
                        f"{str(row.get('code_version'))[:12]}, the driver {version[:12]}: "
                        "install the same code on the cluster",
                    }
                elif misfit is not None:  # a worker's bug, not a result: never cached
                    row = {
                        "status": "error",
                        "ok": False,
                        "error": f"the worker's row is not its spec's ({misfit}): not cached",
                    }
                elif cacheable and row.get("status") != REFUSED:
                    # a refusal is of the worker that judged it: a larger one runs the spec
                    cache.write_entry(cache_dir, k, plan.specs[k], row, version)
                plan.results[k] = row
                n_done += 1
                bar.update()
                if on_result is not None:
                    on_result(n_done, row)
    except BaseException:
        for f in futures:
            f.cancel()
        raise


def run_studies(
    config: SweepConfig,
    out: str | os.PathLike[str],
    *,
    client: Any = None,
    scheduler: str | None = None,
    workers: int | None = None,
    progress: bool = True,
    stream: Any = None,
    on_result: Callable[[int, dict[str, Any]], None] | None = None,
) -> SweepResult:
    """Run (or resume) the sweep of ``config``; write ``OUT/cache``, ``runs.csv``, ``runs.json``.

    Parameters
    ----------
    config
        What to run.
    out
        Output folder.
    client
        A ``distributed.Client`` to use (left open). Default: one on ``scheduler``, or on
        a new ``LocalCluster(workers or os.cpu_count(), threads_per_worker=1,
        processes=True)``, closed at the end.
    scheduler
        Address ``tcp://HOST:PORT`` of a running Dask scheduler.
    workers
        Workers of the LocalCluster.
    progress, stream
        Whether to draw the progress bar, and where (stderr).
    on_result
        Called as ``on_result(n, row)`` after the ``n``-th result of this call is cached
        (a test hook: raising there interrupts the sweep like a kill would).

    Returns
    -------
    SweepResult

    Raises
    ------
    SweepLockedError
        If another sweep holds ``OUT/.lock`` (see :func:`trajopt.studies.cache.sweep_lock`).
    TrajoptError
        If ``scheduler`` is not a scheduler address, or the workers run other code.
    """
    with cache.sweep_lock(out):
        return _run_locked(
            config, Path(out), client, scheduler, workers, progress, stream, on_result
        )


def _run_locked(
    config: SweepConfig,
    out_dir: Path,
    client: Any,
    scheduler: str | None,
    workers: int | None,
    progress: bool,
    stream: Any,
    on_result: Callable[[int, dict[str, Any]], None] | None,
) -> SweepResult:
    """:func:`run_studies` once the output folder's lock is held."""
    t0 = time.perf_counter()
    cache_dir = out_dir / "cache"
    cache_dir.mkdir(parents=True, exist_ok=True)
    stream = sys.stderr if stream is None else stream
    version = cache.code_version()
    tasks = build_tasks(config)
    plan = _plan(tasks, cache_dir, version)
    res = SweepResult(
        rows=[],
        config=config,
        n_tasks=len(tasks),
        n_unique=len(plan.specs),
        n_cached=len(plan.results),
        n_unavailable=len(plan.unavailable),
        code_version=version,
        n_recomputed=plan.invalid,
    )
    own = bool(plan.pending) and client is None
    cluster = None
    try:
        if plan.pending:
            if own:
                client, cluster = _start_client(scheduler, workers)
            agreed = _agree_version(client, version)
            if agreed != version:  # the tree changed while the cluster started: use the new
                version = res.code_version = agreed
                plan = _plan(tasks, cache_dir, version)
                res.n_cached, res.n_unavailable = len(plan.results), len(plan.unavailable)
                res.n_recomputed = plan.invalid
        results = plan.results
        bar = _Progress(len(plan.specs) - len(plan.unavailable), len(results), stream, progress)
        if plan.pending:
            _collect(client, plan, config, cache_dir, version, res, bar, on_result)
        else:
            bar.update(0, force=True)  # everything cached: say so
    finally:
        if own and client is not None:
            client.close()
            if cluster is not None:
                cluster.close()
    res.rows = assemble(plan.keyed, {**results, **plan.unavailable})
    res.elapsed_s = time.perf_counter() - t0
    write_table(res.rows, out_dir, meta={"config": config.to_dict(), "code_version": version})
    return res
