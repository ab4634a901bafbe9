"""Tasks of a sweep, their specs, and the worker that runs one.

A **task** is one run: ``(study, variant, method, objective, n_mbs, T, seed)``. Its
*computation* (everything that changes the numbers: the comparison row, the objective,
the network's seed and size, T, the Scenario fields of the variant) is a plain dict, the
**spec**, that a worker turns into one tidy row with :func:`run_task`: it builds the
scenario with :func:`trajopt.make_scenario` (fixed layout), solves it with
:func:`trajopt.solve`, evaluates it exactly, and never raises (an exception becomes a
row with status ``"error"`` and the error text). Labels (study, variant) are not in the
spec, so that two studies sharing a computation (the PF/DP/Hata run of ``schedulers``
and ``bezier``...) compute it once.

Columns of ``runs.csv`` (:data:`COLUMNS`), one row per task, sorted by
``(study, variant, method, objective_name, n_mbs, T, seed)``:

============== ==========================================================================
study          :data:`~trajopt.studies.definitions.STUDIES` key (``schedulers``...)
variant        what the study compares: scheduler, UAV link, backhaul or antenna setting,
               or ``dp`` / ``bezier``
method         comparison row (:data:`trajopt.presets.COMPARE_METHODS`): ``dp``,
               ``dp+bezier``, ``ipopt-warm``, ``mip``
objective_name per-step objective ``pf`` / ``sum`` / ``p5``
n_mbs, n_ue    MBSs and UEs of the fixed-layout network
T              mission duration [s]
seed           network seed (``make_scenario(seed, "fixed", ...)``)
settings       the Scenario fields set by the variant, ``key=value;...`` (empty: Table I)
status         a :class:`trajopt.status.Status` value; ``error`` (the task raised);
               ``unavailable`` (the method is not registered here: not run, not cached)
ok             whether the run produced a trajectory (status carries a solution)
objective      discrete J of docs/model.md, recomputed from the waypoints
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

import dataclasses
import json
import time
import traceback
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import trajopt
from trajopt.errors import TrajoptError
from trajopt.io import jsonable
from trajopt.scenario import Scenario
from trajopt.studies import cache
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
    "TIMING_COLUMNS",
    "SweepConfig",
    "Task",
    "build_tasks",
    "error_text",
    "run_chunk",
    "run_task",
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
def error_text(exc: BaseException) -> str:
    """An exception as one line of at most 400 characters: ``Type: message``."""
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
    from trajopt.presets import COMPARE_METHODS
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
        "code_version": cache.code_version(),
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
        row.update(status="error", ok=False, error=error_text(exc))
        row["traceback"] = traceback.format_exc()[-4000:]
    row["wall_time_s"] = time.perf_counter() - t0
    return jsonable(row)


def run_chunk(specs: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """:func:`run_task` on each spec (one Dask task: a few runs of the same network)."""
    return [run_task(s) for s in specs]
