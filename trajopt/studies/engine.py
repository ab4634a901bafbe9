"""Tasks, the result cache and their execution on Dask.

A **task** is one run: ``(study, variant, method, objective, n_mbs, T, seed)``. Its
*computation* (everything that changes the numbers: the comparison row, the objective,
the network's seed and size, T, the Scenario fields of the variant) is a plain dict, the
**spec**, that a worker turns into one tidy row with :func:`run_task`: it builds the
scenario with :func:`trajopt.make_scenario` (fixed layout), solves it with
:func:`trajopt.solve`, evaluates it exactly, and never raises (an exception becomes a
row with status ``"error"`` and the error text).

The **driver** (the process that called :func:`run_studies`) owns the cache
``OUT/cache/<key>.json``: ``key = sha256(spec, code version)``, the code version being a
hash of the contents of every ``.py`` file of the installed ``trajopt`` package,
computed once per process. Labels (study, variant) are not in the key, so that two
studies sharing a computation (the PF/DP/Hata run of ``schedulers`` and ``bezier``...)
compute it once. A cache file is written atomically as soon as its result reaches the
driver; before submitting, every task with a cache file is skipped, so a sweep that is
killed and restarted with the same arguments recomputes nothing that finished. Before
submitting, the driver asks every worker for its code version (``client.run``): if they
differ, it hashes its own tree once more (it may have changed while the cluster started)
and refuses with a :class:`~trajopt.errors.TrajoptError` unless they now agree; a row
that still comes back from other code (a worker restarted later) is an error, not cached.
Modules a worker imports lazily after its first task are not re-checked: do not edit the
package under a running sweep.

Execution: ``distributed.LocalCluster(n_workers, threads_per_worker=1, processes=True)``
by default (``n_workers`` = ``os.cpu_count()`` unless given), or a ``Client`` connected to
a running scheduler (``scheduler="tcp://HOST:PORT"``), or a client passed in. Tasks go in
chunks of a few specs of the same network (``client.map(run_chunk, ..., pure=False)``),
collected with ``as_completed``; a progress bar goes to stderr.

Columns of ``runs.csv`` (:data:`COLUMNS`), one row per task, sorted by
``(study, variant, method, objective_name, n_mbs, T, seed)``:

============== ==========================================================================
study          :data:`~trajopt.studies.definitions.STUDIES` key (``schedulers``...)
variant        what the study compares: scheduler, UAV link, backhaul or antenna setting,
               or ``dp`` / ``bezier``
method         comparison row (:data:`trajopt.compare.COMPARE_METHODS`): ``dp``,
               ``dp+bezier``, ``ipopt-warm``, ``mip``
objective_name per-step objective ``pf`` / ``sum`` / ``p5``
n_mbs, n_ue    MBSs and UEs of the fixed-layout network
T              mission duration [s]
seed           network seed (``make_scenario(seed, "fixed", ...)``)
settings       the Scenario fields set by the variant, ``key=value;...`` (empty: Table I)
status         a :class:`trajopt.status.Status` value; ``error`` (the task raised);
               ``unavailable`` (the method is not registered here: not run, not cached)
ok             whether the run produced a trajectory (status carries a solution)
objective      discrete J of MODEL.md, recomputed from the waypoints
objective_continuous  J of the trajectory as flown, sampled every 1 s, on J's scale
capacity       per-UE capacity: mean over UEs of the time-averaged rate [bps/Hz]
outage         fraction of (UE, step) pairs with rate below 0.05 bps/Hz
solve_time_s   the solver's time [s] (build time apart)
build_time_s   time to build the formulation [s]
wall_time_s    the whole task on its worker: scenario, solve, evaluation [s]
error          the error text (exception type and message, or the solver's message)
key            the cache key (sha256 hex)
============== ==========================================================================
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import hashlib
import io
import json
import logging
import math
import os
import sys
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import trajopt
from trajopt.errors import TrajoptError
from trajopt.io import jsonable, write_json_atomic, write_text_atomic
from trajopt.scenario import Scenario
from trajopt.studies.definitions import (
    EXTRA_METHODS,
    FULL_T_GRID,
    QUICK_T_GRID,
    STUDIES,
    T_MAIN,
    check_t_grid,
    get_study,
)

__all__ = [
    "COLUMNS",
    "SweepConfig",
    "SweepResult",
    "Task",
    "build_tasks",
    "code_version",
    "run_chunk",
    "run_studies",
    "run_task",
    "task_key",
]

#: Columns of ``runs.csv`` in order (documented in the module docstring).
COLUMNS: tuple[str, ...] = (
    "study",
    "variant",
    "method",
    "objective_name",
    "n_mbs",
    "n_ue",
    "T",
    "seed",
    "settings",
    "status",
    "ok",
    "objective",
    "objective_continuous",
    "capacity",
    "outage",
    "solve_time_s",
    "build_time_s",
    "wall_time_s",
    "error",
    "key",
)
#: Columns that depend on the machine's speed, not on the numbers.
TIMING_COLUMNS: tuple[str, ...] = ("solve_time_s", "build_time_s", "wall_time_s")
#: Format version of a cache file (bump when the row layout changes).
CACHE_FORMAT = 1
_ERROR_CHARS = 400


# ---------------------------------------------------------------------------- configuration
@dataclass(frozen=True)
class SweepConfig:
    """What to run.

    Attributes
    ----------
    studies : tuple of str
        Keys of :data:`STUDIES`, in report order.
    networks : int
        Networks per point; seeds ``first_seed .. first_seed + networks - 1``.
    first_seed : int
    n_ue : int
        UEs per network (100 in the paper).
    t_grid : tuple of float [s]
        Mission durations swept (multiples of delta, at least T_min).
    t_main : float [s]
        Duration of the trajectory panels and of the extra methods; must be in ``t_grid``.
    extra_methods : tuple of str
        Comparison rows run at ``t_main`` on each variant (those registered).
    extra_networks : int or None
        Networks for the extra methods (None: all of them).
    quick : bool
        A quick run (the saturation study keeps ``t_grid``).
    chunk_size : int
        Specs per Dask task; 0 chooses (about eight chunks per worker, at most 32 specs).
    """

    studies: tuple[str, ...] = tuple(STUDIES)
    networks: int = 30
    first_seed: int = 0
    n_ue: int = 100
    t_grid: tuple[float, ...] = FULL_T_GRID
    t_main: float = T_MAIN
    extra_methods: tuple[str, ...] = EXTRA_METHODS
    extra_networks: int | None = None
    quick: bool = False
    chunk_size: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "studies", tuple(self.studies))
        for s in self.studies:
            get_study(s)
        for name in ("networks", "n_ue"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise TrajoptError(f"{name} must be a whole number >= 1; got {v!r}")
        if self.extra_networks is not None and (
            isinstance(self.extra_networks, bool)
            or not isinstance(self.extra_networks, int)
            or self.extra_networks < 0
        ):
            raise TrajoptError(
                f"extra_networks must be None or a whole number >= 0; got {self.extra_networks!r}"
            )
        if isinstance(self.chunk_size, bool) or not isinstance(self.chunk_size, int):
            raise TrajoptError(f"chunk_size must be a whole number >= 0; got {self.chunk_size!r}")
        if self.chunk_size < 0:
            raise TrajoptError(f"chunk_size must be a whole number >= 0; got {self.chunk_size!r}")
        ref = trajopt.make_scenario(0, "fixed", n_mbs=1, n_ue=1)
        object.__setattr__(self, "t_grid", check_t_grid(tuple(self.t_grid), ref.t_min, ref.delta))
        if float(self.t_main) not in self.t_grid:
            raise TrajoptError(
                f"t_main = {self.t_main!r} s must be one of the T grid {self.t_grid}"
            )
        object.__setattr__(self, "t_main", float(self.t_main))
        object.__setattr__(self, "extra_methods", tuple(self.extra_methods))

    @classmethod
    def quick_config(cls, **changes: Any) -> SweepConfig:
        """The ``--quick`` run: 2 networks, T in (80, 240) s, extra methods on 1 network."""
        base: dict[str, Any] = {
            "networks": 2,
            "t_grid": QUICK_T_GRID,
            "extra_networks": 1,
            "quick": True,
        }
        return cls(**{**base, **changes})

    @property
    def seeds(self) -> tuple[int, ...]:
        return tuple(range(self.first_seed, self.first_seed + self.networks))

    def to_dict(self) -> dict[str, Any]:
        return {
            "studies": list(self.studies),
            "networks": self.networks,
            "first_seed": self.first_seed,
            "n_ue": self.n_ue,
            "t_grid": list(self.t_grid),
            "t_main": self.t_main,
            "extra_methods": list(self.extra_methods),
            "extra_networks": self.extra_networks,
            "quick": self.quick,
        }


# ---------------------------------------------------------------------------- tasks
_MISSING = object()
#: Scenario fields with a plain default value (Table I), to normalise specs.
_DEFAULTS: dict[str, Any] = {
    f.name: f.default
    for f in dataclasses.fields(Scenario)
    if f.init and f.default is not dataclasses.MISSING
}


@functools.cache
def code_version() -> str:
    """sha256 of the installed ``trajopt`` package's ``.py`` files (paths and contents).

    Computed once per process: a sweep keys every result with the code that produced it.
    """
    root = Path(trajopt.__file__).resolve().parent
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        if "__pycache__" in path.parts:
            continue
        h.update(path.relative_to(root).as_posix().encode())
        h.update(b"\0")
        h.update(path.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


@dataclass(frozen=True)
class Task:
    """One run: a study's labels and the computation they stand for.

    ``scenario`` holds the Scenario fields of the variant as sorted ``(name, value)``
    pairs (hashable, JSON-ready).
    """

    study: str
    variant: str
    method: str
    objective_name: str
    n_mbs: int
    n_ue: int
    T: float
    seed: int
    scenario: tuple[tuple[str, Any], ...] = ()

    def spec(self) -> dict[str, Any]:
        """The computation: what :func:`run_task` needs, and what the cache key hashes.

        Scenario fields set to their Table I default are left out, so that a variant
        spelling out a default (``uav_link="hata"``) shares the computation of one that
        does not.
        """
        return {
            "method": self.method,
            "objective": self.objective_name,
            "layout": "fixed",
            "n_mbs": self.n_mbs,
            "n_ue": self.n_ue,
            "T": float(self.T),
            "seed": self.seed,
            "scenario": {k: v for k, v in self.scenario if _DEFAULTS.get(k, _MISSING) != v},
        }

    @property
    def settings(self) -> str:
        return ";".join(f"{k}={json.dumps(v)}" for k, v in self.scenario)

    @property
    def labels(self) -> dict[str, Any]:
        return {
            "study": self.study,
            "variant": self.variant,
            "method": self.method,
            "objective_name": self.objective_name,
            "n_mbs": self.n_mbs,
            "n_ue": self.n_ue,
            "T": float(self.T),
            "seed": self.seed,
            "settings": self.settings,
        }


def task_key(spec: dict[str, Any], version: str | None = None) -> str:
    """Cache key of a spec: sha256 of its canonical JSON and the code version."""
    payload = json.dumps(
        {"spec": spec, "code_version": code_version() if version is None else version},
        sort_keys=True,
        separators=(",", ":"),
    )
    return hashlib.sha256(payload.encode()).hexdigest()


def build_tasks(config: SweepConfig) -> list[Task]:
    """Every task of ``config``: each variant over the T grid, network sizes and seeds, plus
    :attr:`SweepConfig.extra_methods` at ``t_main`` on the variants that take them."""
    tasks: list[Task] = []
    n_extra = config.networks if config.extra_networks is None else config.extra_networks
    extra_seeds = config.seeds[: min(n_extra, config.networks)]
    for sname in config.studies:
        study = get_study(sname)
        grid = study.t_grid(config.t_grid, config.quick)
        for v in study.variants:
            fields = tuple(sorted(study.scenario_fields(v).items()))
            for n_mbs in study.n_mbs:
                for T in grid:
                    for seed in config.seeds:
                        tasks.append(
                            Task(
                                sname,
                                v.name,
                                v.method,
                                v.objective,
                                n_mbs,
                                config.n_ue,
                                T,
                                seed,
                                fields,
                            )
                        )
                main = study.extras and v.extra and n_mbs == study.main_n_mbs
                if not main or config.t_main not in grid:
                    continue
                for m in config.extra_methods:
                    if m == v.method:
                        continue
                    for seed in extra_seeds:
                        tasks.append(
                            Task(
                                sname, v.name, m, v.objective, n_mbs, config.n_ue,
                                config.t_main, seed, fields,
                            )
                        )  # fmt: skip
    return tasks


# ---------------------------------------------------------------------------- the worker
def _error_text(exc: BaseException) -> str:
    text = f"{type(exc).__name__}: {exc}".replace("\n", " ")
    return text[:_ERROR_CHARS]


def run_task(spec: dict[str, Any]) -> dict[str, Any]:
    """Run one spec on this process and return its row (never raises).

    Returns
    -------
    dict
        The computation columns of :data:`COLUMNS` (``status``, ``ok``, ``objective``,
        ``objective_continuous``, ``capacity``, ``outage``, the three times, ``error``)
        plus ``waypoints`` (``(N+1, 2)`` list [m] or None), ``traceback`` and
        ``code_version`` (of this worker).
    """
    from trajopt.compare import COMPARE_METHODS
    from trajopt.errors import lookup

    t0 = time.perf_counter()
    row: dict[str, Any] = {
        "status": "error",
        "ok": False,
        "objective": None,
        "objective_continuous": None,
        "capacity": None,
        "outage": None,
        "solve_time_s": None,
        "build_time_s": None,
        "wall_time_s": None,
        "error": "",
        "waypoints": None,
        "traceback": "",
        "code_version": code_version(),
    }
    try:
        row_method = lookup(COMPARE_METHODS, spec["method"], "comparison method")
        sc = trajopt.make_scenario(
            spec["seed"],
            spec.get("layout", "fixed"),
            n_mbs=spec["n_mbs"],
            n_ue=spec["n_ue"],
            **spec["scenario"],
        )
        res = trajopt.solve(
            sc, row_method.method, spec["objective"], spec["T"], **dict(row_method.options)
        )
        ev = res.evaluation
        row.update(
            status=str(res.status),
            ok=bool(res.ok),
            solve_time_s=float(res.solve_time),
            build_time_s=float(res.build_time),
            error="" if res.ok else (res.message or "")[:_ERROR_CHARS],
        )
        if ev is not None:
            row.update(
                objective=float(ev.objective),
                objective_continuous=float(ev.objective_continuous),
                capacity=float(ev.capacity),
                outage=float(ev.outage),
            )
        if res.waypoints is not None:
            row["waypoints"] = [[float(x), float(y)] for x, y in res.waypoints]
    except Exception as exc:  # a failing task is a row, never the end of the sweep
        row.update(status="error", ok=False, error=_error_text(exc))
        row["traceback"] = traceback.format_exc()[-4000:]
    row["wall_time_s"] = time.perf_counter() - t0
    return jsonable(row)


def run_chunk(specs: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """:func:`run_task` on each spec (one Dask task: a few runs of the same network)."""
    return [run_task(s) for s in specs]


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

    @property
    def n_submitted(self) -> int:
        return len(self.submitted)


def _read_cache(path: Path, version: str) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None  # missing or unreadable: computed again
    if (
        not isinstance(data, dict)
        or data.get("format") != CACHE_FORMAT
        or data.get("code_version") != version
        or not isinstance(data.get("row"), dict)
    ):
        return None
    return data["row"]


class _Progress:
    """A one-line progress bar on a stream (stderr)."""

    def __init__(self, total: int, done: int, stream: Any, enabled: bool) -> None:
        self.total, self.done, self.stream, self.enabled = total, done, stream, enabled
        self.start_done = done
        self.t0 = time.perf_counter()
        self.last = 0.0

    def update(self, n: int = 1, force: bool = False) -> None:
        self.done += n
        if not self.enabled:
            return
        now = time.perf_counter()
        if not force and now - self.last < 0.2 and self.done < self.total:
            return
        self.last = now
        width = 30
        frac = self.done / self.total if self.total else 1.0
        fill = int(width * frac)
        elapsed = now - self.t0
        ran = self.done - self.start_done
        eta = elapsed / ran * (self.total - self.done) if ran else math.nan
        left = f", ~{eta:5.0f} s left" if math.isfinite(eta) and self.done < self.total else ""
        self.stream.write(
            f"\r[{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} runs "
            f"({self.start_done} cached)  {elapsed:6.1f} s{left}   "
        )
        if self.done >= self.total:
            self.stream.write("\n")
        self.stream.flush()


def _chunks(
    specs: list[tuple[str, dict[str, Any]]], size: int
) -> list[list[tuple[str, dict[str, Any]]]]:
    """Group specs of the same network together, then cut into chunks of ``size``."""

    def order(item: tuple[str, dict[str, Any]]) -> tuple[Any, ...]:
        s = item[1]
        return (
            s["seed"],
            s["n_mbs"],
            json.dumps(s["scenario"], sort_keys=True),
            s["T"],
            s["method"],
        )

    ordered = sorted(specs, key=order)
    return [ordered[i : i + size] for i in range(0, len(ordered), size)]


def _start_client(scheduler: str | None, workers: int | None) -> tuple[Any, Any]:
    """A ``(client, cluster)`` pair: a Client on ``scheduler``, or on a new LocalCluster."""
    from distributed import Client, LocalCluster

    if scheduler is not None:
        return Client(scheduler), None
    n = workers if workers is not None else (os.cpu_count() or 1)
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


def sort_key(row: dict[str, Any]) -> tuple[Any, ...]:
    """Deterministic order of the rows of ``runs.csv``."""
    return (
        row["study"],
        row["variant"],
        row["method"],
        row["objective_name"],
        row["n_mbs"],
        row["T"],
        row["seed"],
    )


@dataclass
class _Plan:
    """Keys of the tasks, what the cache holds, and what is left to run."""

    keyed: list[tuple[Task, str]]
    specs: dict[str, dict[str, Any]]
    results: dict[str, dict[str, Any]]
    unavailable: dict[str, dict[str, Any]]
    pending: list[tuple[str, dict[str, Any]]]


def _plan(tasks: Sequence[Task], cache_dir: Path, version: str) -> _Plan:
    from trajopt.compare import COMPARE_METHODS

    plan = _Plan([], {}, {}, {}, [])
    for t in tasks:
        spec = t.spec()
        k = task_key(spec, version)
        plan.keyed.append((t, k))
        plan.specs.setdefault(k, spec)
    for k, spec in plan.specs.items():
        cached = _read_cache(cache_dir / f"{k}.json", version)
        if cached is not None:
            plan.results[k] = cached
            continue
        row_method = COMPARE_METHODS.get(spec["method"])
        if row_method is None or not row_method.available():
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
    return code_version()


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
    clear = getattr(code_version, "cache_clear", None)
    if clear is not None:
        clear()
    again = code_version()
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
        size = config.chunk_size or max(1, min(32, len(plan.pending) // (8 * res.n_workers)))
        chunks = _chunks(plan.pending, size)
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
                rows = [{"status": "error", "ok": False, "error": _error_text(exc)} for _ in chunk]
                cacheable = False
            for (k, _), row in zip(chunk, rows, strict=True):
                if cacheable and row.get("code_version") != version:
                    row = {
                        "status": "error",
                        "ok": False,
                        "error": f"worker runs trajopt code version "
                        f"{str(row.get('code_version'))[:12]}, the driver {version[:12]}: "
                        "install the same code on the cluster",
                    }
                elif cacheable:
                    write_json_atomic(
                        cache_dir / f"{k}.json",
                        {"format": CACHE_FORMAT, "code_version": version, "key": k, "row": row},
                    )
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
    """
    t0 = time.perf_counter()
    out_dir = Path(out)
    cache_dir = out_dir / "cache"
    cache_dir.mkdir(parents=True, exist_ok=True)
    stream = sys.stderr if stream is None else stream
    version = code_version()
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
    res.rows = _assemble(plan.keyed, {**results, **plan.unavailable})
    res.elapsed_s = time.perf_counter() - t0
    write_table(res.rows, out_dir, meta={"config": config.to_dict(), "code_version": version})
    return res


def _assemble(
    keyed: Iterable[tuple[Task, str]], results: dict[str, dict[str, Any]]
) -> list[dict[str, Any]]:
    rows = []
    for task, k in keyed:
        r = results.get(k, {"status": "error", "ok": False, "error": "no result"})
        row = {c: None for c in COLUMNS}
        row.update({c: r.get(c) for c in COLUMNS if c in r})
        row.update(task.labels)
        row["key"] = k
        row["error"] = row["error"] or ""
        row["waypoints"] = r.get("waypoints")
        rows.append(row)
    rows.sort(key=sort_key)
    return rows


def to_csv(rows: Iterable[dict[str, Any]]) -> str:
    """The rows as CSV text with the :data:`COLUMNS` (None as an empty cell)."""
    buf = io.StringIO()
    writer = csv.DictWriter(
        buf, fieldnames=list(COLUMNS), extrasaction="ignore", lineterminator="\n"
    )
    writer.writeheader()
    for r in rows:
        writer.writerow({c: ("" if r.get(c) is None else r.get(c)) for c in COLUMNS})
    return buf.getvalue()


def write_table(rows: list[dict[str, Any]], out: Path, meta: dict[str, Any]) -> list[Path]:
    """Write ``runs.csv`` and its mirror ``runs.json`` (no waypoints) atomically."""
    paths = [out / "runs.csv", out / "runs.json"]
    write_text_atomic(paths[0], to_csv(rows))
    write_json_atomic(
        paths[1],
        jsonable(
            {**meta, "columns": list(COLUMNS), "rows": [{c: r[c] for c in COLUMNS} for r in rows]}
        ),
    )
    return paths
