"""Tasks of a sweep, their specs, and the worker that runs one.

A **task** is one run: ``(study, variant, method, objective, n_mbs, T, seed)``. Its
*computation* (everything that changes the numbers: the comparison row, the objective,
the network's seed and size, T, the Scenario fields of the variant) is a plain dict, the
**spec**, that a worker turns into one tidy row with :func:`run_task`: it builds the
scenario with :func:`trajopt.make_scenario` (fixed layout), solves it with
:func:`trajopt.solve`, evaluates it exactly, and never raises (an exception becomes a
row with status ``"error"`` and the error text). Labels (study, variant) are not in the
spec, so that two studies sharing a computation (the PF/DP/Hata run of ``schedulers``
and ``bezier``...) compute it once. A row states the spec it ran, and
:func:`row_misfit` checks that a row is one of its spec (before the driver caches it,
and before it trusts a cached one).

A Dask task runs many specs of one network with :func:`run_chunk`, which gives each the
row :func:`run_task` would, but shares what the runs have in common: one scenario and
channel per network and physics variant (:func:`physics_for`, a per-process LRU cache,
with the rate map at the grid nodes and the per-objective rewards), and, for the DP rows
(``dp``, ``dp+bezier``), one backward recursion per network, variant and objective for
every T (:func:`run_dp_group`, :func:`trajopt.solvers.dp.bellman_horizons`). Specs of
other methods run :func:`trajopt.solve` on the shared scenario.

Columns of ``runs.csv`` (:data:`COLUMNS`), one row per task, sorted by
``(study, variant, method, objective_name, n_mbs, T, seed)``:

============== ==========================================================================
study          :data:`~trajopt.studies.definitions.STUDIES` key (``schedulers``...)
variant        what the study compares: scheduler, UAV link, backhaul or antenna setting,
               or ``dp`` / ``bezier``
method         comparison row (:data:`trajopt.compare.presets.COMPARE_METHODS`): ``dp``,
               ``dp+bezier``, ``ipopt-warm``, ``mip``; or ``bound``, the certified upper
               bound on the optimum (its ``objective``; no trajectory)
objective_name per-step objective ``pf`` / ``sum`` / ``p5``
n_mbs, n_ue    MBSs and UEs of the fixed-layout network
T              mission duration [s]
seed           network seed (``make_scenario(seed, "fixed", ...)``)
settings       the Scenario fields set by the variant, ``key=value;...`` (empty: Table I)
status         a :class:`trajopt.status.Status` value; ``error`` (the task raised);
               ``unavailable`` (the method is not registered here: not run, not cached)
ok             whether the run produced a trajectory (status carries a solution)
objective      discrete J of docs/model.md, recomputed from the waypoints (``bound``: the
               upper bound on every trajectory's J)
objective_continuous  J of the trajectory as flown, sampled every 1 s, on J's scale
capacity       per-UE capacity: mean over UEs of the time-averaged rate [bps/Hz]
capacity_min   the least per-UE capacity over the UEs [bps/Hz]
outage         fraction of (UE, step) pairs with rate below 0.05 bps/Hz
solve_time_s   the solver's time [s] (build time apart); the DP rows of one network,
               variant and objective (``dp`` and ``dp+bezier`` at every T) share one
               backward recursion: each gets an equal share of its time
build_time_s   time to build the formulation [s]; for the DP rows, an equal share of the
               grid problem and rewards they share (and of the scenario and rate map, for
               the group that built them first in its worker)
wall_time_s    the task on its worker: scenario, solve, evaluation [s]; for the DP rows,
               the row's own smoothing and evaluation plus its shares of the two above, so
               that the column still sums to the worker time spent
cpu_time_s     the CPU time of the worker process over the run [s] (every thread: the
               rate map's two), shared among the DP rows as ``wall_time_s`` is
peak_memory_mb the worker process's peak resident memory when the run ended [MiB]
               (``getrusage``'s ``ru_maxrss``: the most any run on that process needed)
worker         the Dask worker that ran it (its address; empty outside a worker)
error          the error text (exception type and message, or the solver's message)
key            the cache key (sha256 hex)
============== ==========================================================================
"""

from __future__ import annotations

import dataclasses
import json
import threading
import time
import traceback
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.api import solve
from trajopt.compare.comparison import REFUSED
from trajopt.errors import TrajoptError
from trajopt.formulations.grid import GridProblem
from trajopt.model.altitude import position_dims
from trajopt.model.channel import Channel, channel_for
from trajopt.model.network import make_scenario
from trajopt.model.scenario import Scenario
from trajopt.status import SOLUTION_PRESENT, Status
from trajopt.studies import cache
from trajopt.studies.definitions import (
    BOUND_ROW,
    DEFAULT_STUDIES,
    EXTRA_METHODS,
    FULL_T_GRID,
    QUICK_T_GRID,
    STUDY_BOUND_SETTINGS,
    T_MAIN,
    check_t_grid,
    get_study,
)
from trajopt.util.caches import build_cache, cached
from trajopt.util.io import jsonable
from trajopt.util.limits import (
    MemoryLimitError,
    TimeLimitError,
    check_request,
    memory_limit_bytes,
)
from trajopt.util.lru import BuildCache

__all__ = [
    "COLUMNS",
    "PHYSICS_CACHE_SIZE",
    "PHYSICS_RATE_ELEMENTS",
    "TIMING_COLUMNS",
    "Physics",
    "SweepConfig",
    "Task",
    "build_tasks",
    "dp_smoothing",
    "error_text",
    "network_key",
    "physics_for",
    "physics_key",
    "refusal",
    "row_misfit",
    "run_chunk",
    "run_dp_group",
    "run_task",
]

#: Columns that depend on the machine (its speed, its workers), not on the numbers.
TIMING_COLUMNS: tuple[str, ...] = (
    "solve_time_s",
    "build_time_s",
    "wall_time_s",
    "cpu_time_s",
    "peak_memory_mb",
    "worker",
)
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
    "capacity_min",
    "outage",
    *TIMING_COLUMNS,
    "error",
    "key",
)
_ERROR_CHARS = 400


# ---------------------------------------------------------------------------- configuration
@dataclass(frozen=True)
class SweepConfig:
    """What to run.

    Attributes
    ----------
    studies : tuple of str
        Keys of :data:`~trajopt.studies.definitions.STUDIES`, in report order (default:
        :data:`~trajopt.studies.definitions.DEFAULT_STUDIES`).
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
        Specs per Dask task at most; 0 (default): one task per network and family (every
        ``dp`` / ``dp+bezier`` row of a network in one task, which shares its scenarios,
        rate maps and backward recursions; the other rows of a network in one task per
        physics variant and objective, which share its stage functions; see
        :mod:`trajopt.studies.engine`).
    """

    studies: tuple[str, ...] = DEFAULT_STUDIES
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
        ref = make_scenario(0, "fixed", n_mbs=1, n_ue=1)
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


def build_tasks(config: SweepConfig) -> list[Task]:
    """Every task of ``config``: each variant over the T grid (``t_main`` alone, the study's
    own if it has one, for a study over another axis), network sizes and seeds (the study's
    UEs per network if it has them), plus the extra methods at ``t_main`` on the variants
    that take them (the study's own, else :attr:`SweepConfig.extra_methods`)."""
    tasks: list[Task] = []
    n_extra = config.networks if config.extra_networks is None else config.extra_networks
    extra_seeds = config.seeds[: min(n_extra, config.networks)]
    for sname in config.studies:
        study = get_study(sname)
        grid = study.run_grid(config.t_grid, config.t_main, config.quick)
        t_main = study.main_t(config.t_main)
        n_ue = study.run_n_ue(config.n_ue, config.quick)
        for v in study.run_variants(config.quick):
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
                                n_ue,
                                T,
                                seed,
                                fields,
                            )
                        )
                main = study.extras and v.extra and n_mbs == study.main_n_mbs
                if not main or t_main not in grid:
                    continue
                for m in study.extras_of(config.extra_methods):
                    if m == v.method:
                        continue
                    for seed in extra_seeds:
                        tasks.append(
                            Task(
                                sname, v.name, m, v.objective, n_mbs, n_ue,
                                t_main, seed, fields,
                            )
                        )  # fmt: skip
    return tasks


# ---------------------------------------------------------------------------- the worker
def error_text(exc: BaseException) -> str:
    """An exception as one line of at most 400 characters: ``Type: message``."""
    text = f"{type(exc).__name__}: {exc}".replace("\n", " ")
    return text[:_ERROR_CHARS]


def _empty_row(spec: dict[str, Any]) -> dict[str, Any]:
    """A row of ``spec`` before anything ran: an error until a result fills it."""
    return {
        "spec": spec,
        "status": "error",
        "ok": False,
        "objective": None,
        "objective_continuous": None,
        "capacity": None,
        "capacity_min": None,
        "outage": None,
        "solve_time_s": None,
        "build_time_s": None,
        "wall_time_s": None,
        "cpu_time_s": None,
        "peak_memory_mb": None,
        "worker": _worker_address(),
        "error": "",
        "waypoints": None,
        "traceback": "",
        "code_version": cache.code_version(),
    }


#: The statuses a row may carry: a solve's, ``error`` (the task raised), or ``refused``
#: (its request's estimate does not fit its worker: :func:`refusal`).
_ROW_STATUSES: frozenset[str] = frozenset({*map(str, Status), "error", REFUSED})


def row_misfit(row: dict[str, Any], spec: dict[str, Any], version: str) -> str | None:
    """Why ``row`` is not a row of ``spec`` computed by code ``version``; None if it fits.

    A row fits its spec when it states that spec (method, objective, T, network and
    Scenario fields: the same canonical JSON), was computed by ``version``, carries a
    known ``status`` with the ``ok`` that status and its waypoints give (as
    :attr:`trajopt.result.Result.ok` does), and its waypoints, if any, are
    ``N + 1 = T / delta + 1`` pairs ``[x, y]`` for the mission of the spec's scenario (triples
    ``[x, y, h]`` with altitude; for a fleet of ``U`` UAVs, ``N + 1`` lists of ``U`` pairs).
    A cached row
    that does not fit is an invalid entry (:func:`trajopt.studies.engine.run_studies`
    recomputes it); a row a worker sends back that does not fit is not cached.
    """
    try:
        states_spec = cache.canonical_json(row.get("spec")) == cache.canonical_json(spec)
    except (TypeError, ValueError):  # not plain JSON
        states_spec = False
    if not states_spec:
        return "it states another spec"
    if row.get("code_version") != version:
        return f"it was computed by code version {str(row.get('code_version'))[:12]}"
    status, waypoints = row.get("status"), row.get("waypoints")
    if not isinstance(status, str) or status not in _ROW_STATUSES:
        return f"its status {status!r} is not one of {sorted(_ROW_STATUSES)}"
    present = waypoints is not None or spec.get("method") == BOUND_ROW  # a bound: a number
    if row.get("ok") is not (status in SOLUTION_PRESENT and present):
        return f"ok = {row.get('ok')!r} with status {status!r}"
    if waypoints is None:
        return None
    try:
        mission = _mission(spec.get("layout", "fixed"), cache.canonical_json(spec["scenario"]))
        n_steps = mission.steps(spec["T"])
    except (TrajoptError, KeyError, TypeError, ValueError) as exc:
        return f"it has waypoints, but its spec has no mission ({error_text(exc)})"
    n_uav, dims = len(mission.uavs), position_dims(mission)
    if not isinstance(waypoints, list) or not all(_is_pose(p, n_uav, dims) for p in waypoints):
        pair = "[x, y] pairs" if dims == 2 else "[x, y, h] triples"
        return f"its waypoints are not a list of {pair}" + (
            f" for each of {n_uav} UAVs" if n_uav else ""
        )
    if len(waypoints) != n_steps + 1:
        return f"{len(waypoints)} waypoints for a mission of N + 1 = {n_steps + 1}"
    return None


def _is_pose(p: Any, n_uav: int, dims: int) -> bool:
    """Whether ``p`` is one waypoint: ``dims`` coordinates (``[x, y]``, or ``[x, y, h]`` with
    altitude), or ``U = n_uav >= 2`` of them."""
    if n_uav < 2:
        return isinstance(p, list) and len(p) == dims
    return isinstance(p, list) and len(p) == n_uav and all(_is_pose(q, 1, dims) for q in p)


@cached(64, "a sweep's few dozen variants (layout x Scenario fields), one tiny scenario each")
def _mission(layout: str, scenario_json: str) -> Scenario:
    """A scenario of the Scenario fields ``scenario_json`` on a one-MBS, one-UE network.

    Its mission (start, destination, v_max, delta: what :meth:`Scenario.steps` reads) is
    that of every network with those fields, and a sweep has a few dozen variants: the
    driver checks thousands of cached rows without building their networks.
    """
    return make_scenario(0, layout, n_mbs=1, n_ue=1, **json.loads(scenario_json))


def _make_scenario(spec: dict[str, Any]) -> Scenario:
    """The seeded network and physics variant of ``spec``."""
    return make_scenario(
        spec["seed"],
        spec.get("layout", "fixed"),
        n_mbs=spec["n_mbs"],
        n_ue=spec["n_ue"],
        **spec["scenario"],
    )


def run_task(spec: dict[str, Any]) -> dict[str, Any]:
    """Run one spec on this process and return its row (never raises).

    The reference path: a fresh scenario, :func:`trajopt.solve`, nothing shared with
    other runs. :func:`run_chunk` gives the same rows faster.

    Returns
    -------
    dict
        The computation columns of :data:`COLUMNS` (``status``, ``ok``, ``objective``,
        ``objective_continuous``, ``capacity``, ``outage``, the three times, ``error``)
        plus ``waypoints`` (``(N+1, 2)`` list [m], ``(N+1, 3)`` with altitude, or None),
        ``traceback``, ``code_version`` (of this worker) and ``spec`` (the one it ran: see
        :func:`row_misfit`).
    """
    return _solve_row(spec, None)


def _solve_row(spec: dict[str, Any], scenario: Scenario | None) -> dict[str, Any]:
    """:func:`run_task` on ``scenario`` (the spec's, prebuilt) or on a fresh one (None)."""
    from trajopt.compare.presets import COMPARE_METHODS
    from trajopt.errors import lookup

    t0, c0 = time.perf_counter(), time.process_time()
    row = _empty_row(spec)
    try:
        sc = _make_scenario(spec) if scenario is None else scenario
        if spec["method"] == BOUND_ROW:
            _bound_row(row, sc, spec)
            return jsonable(_timed(row, t0, c0))
        row_method = lookup(COMPARE_METHODS, spec["method"], "comparison method")
        res = solve(sc, row_method.method, spec["objective"], spec["T"], **dict(row_method.options))
        ev = res.evaluation
        row.update(
            status=str(res.status),
            ok=bool(res.ok),
            solve_time_s=float(res.solve_time),
            build_time_s=float(res.build_time),
            error="" if res.ok else (res.message or "")[:_ERROR_CHARS],
        )
        if ev is not None:
            row.update(_metrics(ev))
        if res.waypoints is not None:  # (N+1, 2) or (N+1, 3) with altitude; (N+1, U, 2)
            row["waypoints"] = np.asarray(res.waypoints, dtype=float).tolist()
    except Exception as exc:  # a failing task is a row, never the end of the sweep
        row.update(status="error", ok=False, error=error_text(exc))
        row["traceback"] = traceback.format_exc()[-4000:]
    return jsonable(_timed(row, t0, c0))


def _timed(row: dict[str, Any], t0: float, c0: float) -> dict[str, Any]:
    """``row`` with its wall and CPU time since ``t0`` and ``c0`` (``perf_counter``,
    ``process_time``) and the process's peak memory."""
    row["wall_time_s"] = time.perf_counter() - t0
    row["cpu_time_s"] = time.process_time() - c0
    row["peak_memory_mb"] = _peak_memory_mb()
    return row


def _peak_memory_mb() -> float | None:
    """The peak resident memory of this process [MiB] (None where ``resource`` is missing)."""
    try:
        import resource
    except ImportError:  # not POSIX
        return None
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    return float(peak) / 1024.0


def _worker() -> Any:
    """The Dask worker running this task, or None (outside a worker, or without Dask)."""
    try:
        from distributed import get_worker

        return get_worker()
    except (ImportError, ValueError):
        return None


def _worker_address() -> str:
    w = _worker()
    return "" if w is None else str(w.address)


def refusal(spec: dict[str, Any], scenario: Scenario) -> str | None:
    """Why this worker does not run ``spec`` on ``scenario``; None when it fits.

    The request's estimate (:func:`trajopt.util.limits.check_request`) against the request
    limits, the memory one lowered to this Dask worker's own memory limit (a
    ``LocalCluster`` gives each worker its share of the machine): a run that would not fit
    is refused before anything is allocated, a row with status ``refused`` and this text,
    never a worker killed by its nanny. Specs that are no comparison row (the bound) or
    whose request is bad input are left to :func:`run_task`, which reports them.
    """
    from trajopt.compare.presets import COMPARE_METHODS

    row_method = COMPARE_METHODS.get(spec.get("method"))
    if row_method is None:
        return None
    limit = memory_limit_bytes()
    w = _worker()
    own = getattr(getattr(w, "memory_manager", None), "memory_limit", None)
    if own:
        limit = min(limit, float(own))
    try:
        check_request(scenario, spec["T"], row_method.method, dict(row_method.options),
                      objective=spec.get("objective"), limit_gb=limit / float(1 << 30))  # fmt: skip
    except (MemoryLimitError, TimeLimitError) as exc:
        where = f" by worker {w.address} ({float(own) / (1 << 30):.3g} GiB)" if own else ""
        return f"refused{where}: {exc}"
    except (TrajoptError, KeyError, TypeError, ValueError):
        return None
    return None


def _metrics(ev: Any) -> dict[str, float]:
    """The metric columns of a row from an :class:`~trajopt.problem.evaluate.Evaluation`."""
    return {
        "objective": float(ev.objective),
        "objective_continuous": float(ev.objective_continuous),
        "capacity": float(ev.capacity),
        "capacity_min": float(np.min(ev.per_ue_capacity)),
        "outage": float(ev.outage),
    }


def _bound_row(row: dict[str, Any], sc: Scenario, spec: dict[str, Any]) -> None:
    """Fill ``row`` with the certified upper bound of ``spec``'s problem: ``objective`` is
    the bound (on the discrete metric), status optimal, no trajectory."""
    from trajopt.methods.bound import upper_bound

    ub = upper_bound(sc, spec["objective"], spec["T"], **STUDY_BOUND_SETTINGS)
    row.update(status=str(Status.OPTIMAL), ok=True, objective=float(ub.value),
               solve_time_s=float(ub.seconds), build_time_s=0.0)  # fmt: skip


# ---------------------------------------------------------------------------- shared work
def network_key(spec: dict[str, Any]) -> tuple[str, int, int, int]:
    """``(layout, seed, n_mbs, n_ue)``: the specs of one network share a Dask task."""
    return (spec.get("layout", "fixed"), spec["seed"], spec["n_mbs"], spec["n_ue"])


def physics_key(spec: dict[str, Any]) -> str:
    """The network and its Scenario fields (not T, method or objective), as canonical JSON."""
    return cache.canonical_json([*network_key(spec), spec["scenario"]])


#: Rates (nodes x UEs) a :class:`Physics` keeps to share among its objectives' rewards, 32
#: MiB. A larger map (the city's 11,025 nodes x 10,000 UEs: 0.9 GB of rates, some 5 GB of
#: temporaries in one call) is reduced to each objective's rewards a chunk at a time
#: (:func:`trajopt.problem.rate_map.node_rewards`, the same bits) and not kept: a worker
#: then holds O(nodes) per network in its cache of physics, not O(nodes x UEs).
PHYSICS_RATE_ELEMENTS = 1 << 22


class Physics:
    """One network under one physics variant: what every run on it shares.

    Built by :func:`physics_for` (cached per process), from the spec's network and
    Scenario fields. The rate map (up to :data:`PHYSICS_RATE_ELEMENTS` rates) and rewards
    are filled on first use, once per grid (and objective); they are read-only, so
    threads of one worker may share them.

    Attributes
    ----------
    scenario : Scenario
    channel : Channel
        ``channel_for(scenario)``.
    """

    def __init__(self, spec: dict[str, Any]) -> None:
        self.scenario = _make_scenario(spec)
        self.channel: Channel = channel_for(self.scenario)
        self._rates: dict[tuple[float, float, float], NDArray[np.float64]] = {}
        self._rewards: dict[tuple[tuple[float, float, float], str], NDArray[np.float64]] = {}
        self._guard = threading.Lock()

    def grid_problem(self, objective: str, n_steps: int) -> GridProblem:
        """The grid problem of ``objective`` and ``N = n_steps`` on the default grid.

        The same rewards, bit for bit, as :func:`trajopt.formulations.grid.grid_problem`
        (``objective(channel.rates(nodes))``), but the rates at the nodes are computed
        once per grid (when they fit :data:`PHYSICS_RATE_ELEMENTS`; else once per
        objective, a chunk at a time) and the rewards once per objective.
        """
        from trajopt.problem.objectives import get_objective

        fn = get_objective(objective)
        sc = self.scenario

        def rewards_of(nodes: NDArray[np.float64]) -> NDArray[np.float64]:
            lo, hi = sc.flight_square
            grid = (float(lo), float(hi), float(sc.grid_spacing))
            with self._guard:
                rewards = self._rewards.get((grid, objective))
                if rewards is None:
                    rewards = self._rewards[grid, objective] = self._node_rewards(grid, fn, nodes)
                    rewards.setflags(write=False)
            return rewards

        return GridProblem.build(sc, n_steps, rewards_of)

    def _node_rewards(
        self, grid: tuple[float, float, float], fn: Any, nodes: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """``fn(rates)`` at the grid's nodes: from the kept rate map when it fits
        :data:`PHYSICS_RATE_ELEMENTS` (filled on first use), else a chunk at a time."""
        from trajopt.problem.rate_map import node_rewards

        n_ue = self.scenario.n_ue
        if nodes.shape[0] * n_ue > PHYSICS_RATE_ELEMENTS:
            return node_rewards(self.channel.rates, fn, nodes, n_ue)
        rates = self._rates.get(grid)
        if rates is None:
            rates = self._rates[grid] = self.channel.rates(nodes)
            rates.setflags(write=False)
        return np.asarray(fn(rates), dtype=float)


#: Physics kept per process: a worker may hold many networks' tasks in a row (a network
#: with every study has about ten variants), and each holds a few small arrays.
PHYSICS_CACHE_SIZE = 32
_physics_cache: BuildCache[Physics] = build_cache(
    f"{__name__}._physics_cache", PHYSICS_CACHE_SIZE, "a network's ten variants x a few networks"
)


def physics_for(spec: dict[str, Any]) -> Physics:
    """The shared :class:`Physics` of the spec's network and Scenario fields.

    Cached per process (least recently used, :data:`PHYSICS_CACHE_SIZE` entries), keyed
    by the network and the Scenario fields: a worker that runs several tasks of one
    network builds its scenario and rate map once. Raises what
    :func:`trajopt.make_scenario` raises for a bad variant (nothing is cached then).
    """
    return _physics_cache.get(physics_key(spec), lambda: Physics(spec))


def dp_smoothing(spec: dict[str, Any]) -> tuple[bool, str | None]:
    """Whether ``spec`` is a plain DP row (:func:`run_dp_group` can run it), and its smoother.

    True for a comparison row whose method is the registered DP
    (:func:`trajopt.methods.dp.run_dp`) with no option but ``smooth``: ``dp`` and
    ``dp+bezier``. Anything else (another method, a DP option such as ``spacing``, a
    re-registered ``"dp"``, a fleet's joint DP, the DP over the altitude levels) is left to
    :func:`trajopt.solve`.
    """
    from trajopt.compare.presets import COMPARE_METHODS
    from trajopt.methods import METHODS
    from trajopt.methods.dp import run_dp

    row_method = COMPARE_METHODS.get(spec["method"])
    if row_method is None or row_method.method != "dp":
        return False, None
    if spec["scenario"].get("uavs") or spec["scenario"].get("altitude") is not None:
        return False, None  # the joint DP, or the one over the levels: through trajopt.solve
    options = dict(row_method.options)
    smooth = options.pop("smooth", None)
    m = METHODS.get("dp")
    if options or m is None or m.run is not run_dp:
        return False, None
    return True, smooth


def run_dp_group(specs: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows of DP specs of one network, physics variant and objective, any T and smoother.

    One scenario and rate map (:func:`physics_for`), one grid problem and one backward
    recursion to the longest horizon (:func:`trajopt.solvers.dp.bellman_horizons`), then
    per spec its rollout, smoothing and exact evaluation (on one
    :class:`~trajopt.problem.evaluate.RateMemo`): the row :func:`run_task` gives (statuses,
    numbers, waypoints), with the shared build and solve times divided equally among the
    rows (see :data:`COLUMNS`).

    Raises
    ------
    Exception
        Whatever fails (a bad variant, an unreachable T, a failing smoother...): unlike
        :func:`run_task` this does not make error rows; :func:`run_chunk` then runs each
        spec through :func:`run_task`, which does.
    """
    from trajopt.motion.bezier import get_smoother
    from trajopt.problem.evaluate import RateMemo, evaluate
    from trajopt.problem.problem import Problem
    from trajopt.solvers.dp import bellman_horizons

    if not specs:
        return []
    t0, c0 = time.perf_counter(), time.process_time()
    first = specs[0]
    objective = first["objective"]
    if any(physics_key(s) != physics_key(first) or s["objective"] != objective for s in specs):
        raise TrajoptError("run_dp_group takes specs of one network, variant and objective")
    physics = physics_for(first)
    sc = physics.scenario
    problems = [Problem(sc, s["T"], objective) for s in specs]
    smoothers = []
    for s in specs:
        ok, smooth = dp_smoothing(s)
        if not ok:
            raise TrajoptError(f"comparison row {s['method']!r} is not a plain DP row")
        smoothers.append(None if smooth is None else get_smoother(smooth))
    gp = physics.grid_problem(objective, max(p.n_steps for p in problems))
    t1 = time.perf_counter()
    sols = bellman_horizons(gp, [p.n_steps for p in problems])
    t2, c2 = time.perf_counter(), time.process_time()
    n = len(specs)
    build_share, solve_share = (t1 - t0) / n, (t2 - t1) / n
    cpu_share = (c2 - c0) / n
    rows = []
    memo = RateMemo(physics.channel)  # the rows fly the same grid paths
    for spec, problem, smoother in zip(specs, problems, smoothers, strict=True):
        t_row, c_row = time.perf_counter(), time.process_time()
        # What trajopt.solve does with the DP's Solution: smooth, then evaluate exactly.
        waypoints = sols[problem.n_steps].waypoints
        target: Any = waypoints
        if smoother is not None:
            target = smoother(waypoints, problem.T)
            waypoints = target.waypoints
        ev = evaluate(sc, target, objective, T=problem.T, channel=memo)
        row = _empty_row(spec)
        row.update(
            status=str(Status.OPTIMAL),
            ok=True,
            **_metrics(ev),
            solve_time_s=solve_share,
            build_time_s=build_share,
        )
        row = jsonable(row)
        # Finite waypoints need no walk through jsonable (it took 7% of a DP row's
        # time): tolist gives the same floats as run_task's float(x).
        wp = np.asarray(waypoints, dtype=float)
        row["waypoints"] = wp.tolist() if np.isfinite(wp).all() else jsonable(wp.tolist())
        _timed(row, t_row - build_share - solve_share, c_row - cpu_share)
        rows.append(row)
    return rows


def run_chunk(specs: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows of ``specs`` (one Dask task: runs of one network), in order; never raises.

    Each row is the one :func:`run_task` gives (timing apart). The DP specs are grouped
    by physics variant and objective, each group run by :func:`run_dp_group` (one
    recursion for every T); a group that raises is run spec by spec through
    :func:`run_task` instead, which turns the failure into its rows. The other specs run
    :func:`trajopt.solve` on the shared scenario of :func:`physics_for`. First, every spec
    whose request would not fit this worker (:func:`refusal`) gets its ``refused`` row.
    """
    rows: list[dict[str, Any] | None] = [None] * len(specs)
    for i, spec in enumerate(specs):
        rows[i] = _refused_row(spec)
    groups: dict[tuple[str, str], list[int]] = {}
    for i, spec in enumerate(specs):
        if rows[i] is not None:
            continue
        try:
            plain_dp = dp_smoothing(spec)[0]
        except Exception:  # a malformed spec: run_task says what is wrong with it
            plain_dp = False
        if plain_dp:
            groups.setdefault((physics_key(spec), spec["objective"]), []).append(i)
    for idx in groups.values():
        group = [specs[i] for i in idx]
        try:
            done: list[dict[str, Any]] | None = run_dp_group(group)
        except Exception:
            done = None
        if done is None:  # the reference path makes the error rows (or succeeds); run
            done = [run_task(s) for s in group]  # outside the handler: tracebacks unchained
        for i, row in zip(idx, done, strict=True):
            rows[i] = row
    for i, spec in enumerate(specs):
        if rows[i] is None:
            try:
                physics: Physics | None = physics_for(spec)
            except Exception:  # a bad variant: run_task makes its error row
                physics = None
            rows[i] = run_task(spec) if physics is None else _solve_row(spec, physics.scenario)
    return [r for r in rows if r is not None]


def _refused_row(spec: dict[str, Any]) -> dict[str, Any] | None:
    """The ``refused`` row of ``spec`` if its request does not fit this worker, else None."""
    try:
        why = refusal(spec, physics_for(spec).scenario)
    except Exception:  # a bad variant: run_task makes its error row
        return None
    if why is None:
        return None
    row = _empty_row(spec)
    row.update(status=REFUSED, ok=False, error=why[:_ERROR_CHARS])
    return jsonable(row)
