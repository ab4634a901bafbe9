"""Figures (PNG, the paper's layout) and ``report.md`` from the rows of a sweep.

Every number in the report is computed from ``runs.csv``'s rows; every sentence of a
"reading" is generated from those numbers (which variant is highest at each T, whether
the 95% intervals overlap, whether a paired difference excludes zero), never written
in advance.

Statistics: for a point (study, variant, method, n_mbs, T) the runs with a trajectory
(``ok``) give ``n`` values ``x_1 .. x_n`` (one per network); the report shows their mean
and the two-sided 95% Student-t interval ``mean +- t_{0.975, n-1} s / sqrt(n)`` with
``s`` the sample standard deviation (undefined for ``n < 2``). Two variants are also
compared *paired* on the same networks: the mean of the per-network differences and its
t-interval; the difference is called significant when that interval excludes 0. An
interval of a bounded quantity is clipped to its range (capacity at least 0, outage in
``[0, 1]``): with few networks ``t_{0.975, n-1}`` is large (12.7 at ``n = 2``) and the
interval would run past what the quantity can be. Below :data:`MIN_RELIABLE_N` networks a
point's interval is flagged, in its figure and in the report.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats as sstats

from trajopt.errors import lookup
from trajopt.studies.definitions import BOUND_ROW, Study, get_study
from trajopt.studies.engine import (
    SweepConfig,
    SweepResult,
    run_studies,
)
from trajopt.util.io import save_figure_atomic, write_text_atomic

__all__ = [
    "AXIS_SECTIONS",
    "COLUMN_DOCS",
    "MIN_RELIABLE_N",
    "STUDY_SECTIONS",
    "Interval",
    "few_networks_note",
    "mean_ci",
    "metric_figure",
    "paired_ci",
    "reproduce",
    "trajectory_figure",
    "write_report",
]

#: What each column of ``runs.csv`` holds (the report's table of columns).
COLUMN_DOCS: dict[str, str] = {
    "study": "study name (a key of `trajopt.studies.STUDIES`)",
    "variant": "what the study compares: scheduler, UAV link, backhaul or antenna setting, "
    "or `dp` / `bezier`",
    "method": "comparison row: `dp`, `dp+bezier`, `ipopt-warm`, `mip`",
    "objective_name": "per-step objective `pf` / `sum` / `p5`",
    "n_mbs": "MBSs of the fixed-layout network",
    "n_ue": "UEs of the network",
    "T": "mission duration [s]",
    "seed": "network seed, `make_scenario(seed, 'fixed', n_mbs=.., n_ue=..)`",
    "settings": "Scenario fields set by the variant, `key=value;...` (JSON values)",
    "status": "solver status (`optimal`...), `error` (the task raised; see `error`), "
    "`unavailable` (method not registered: not run), `refused` (its estimate does not fit "
    "its worker: not run, not cached)",
    "ok": "whether a trajectory came back",
    "objective": "discrete J (docs/model.md), recomputed from the waypoints",
    "objective_continuous": "J of the trajectory as flown, sampled every 1 s, on J's scale",
    "capacity": "per-UE capacity: mean over UEs of the time-averaged rate [bps/Hz]",
    "capacity_min": "the least per-UE capacity over the UEs [bps/Hz]",
    "outage": "fraction of (UE, step) pairs below 0.05 bps/Hz",
    "solve_time_s": "solver time [s]; the `dp` / `dp+bezier` rows of one network, variant and "
    "objective share one backward recursion over every T, each row gets an equal share",
    "build_time_s": "formulation build time [s]; for those DP rows, an equal share of the grid "
    "problem, rewards and (for the first group on a worker) scenario and rate map they share",
    "wall_time_s": "the run on its worker [s]; for those DP rows, its own smoothing and "
    "evaluation plus its shares of the two above (the column sums to the worker time)",
    "cpu_time_s": "CPU time of the worker process over the run [s] (all its threads), shared "
    "among those DP rows as `wall_time_s` is",
    "peak_memory_mb": "peak resident memory of the worker process when the run ended [MiB]",
    "worker": "address of the Dask worker that ran it (empty outside a worker)",
    "error": "error text (exception or solver message)",
    "key": "cache key: sha256 of the computation and the code version",
}

#: The metrics of the T figures: axis label, the better direction, and the range the
#: quantity can take (its intervals are clipped to it).
_METRICS: dict[str, tuple[str, str, tuple[float, float]]] = {
    "capacity": ("per-UE capacity [bps/Hz]", "max", (0.0, math.inf)),
    "outage": ("outage probability", "min", (0.0, 1.0)),
}
#: The report sections of the studies over another axis than T
#: (:data:`~trajopt.studies.definitions.AXES`), by axis: ``(index, study, config, out_dir)
#: -> (markdown lines, figure paths)``. :mod:`trajopt.studies.fleet_report` registers
#: ``"uavs"`` (imported with :mod:`trajopt.studies`).
AXIS_SECTIONS: dict[str, Callable[..., tuple[list[str], list[Path]]]] = {}
#: The report sections of the studies with their own (same signature), by study name; one
#: here is used in place of its axis's. :mod:`trajopt.studies.altitude_report` registers
#: ``"altitude"``.
STUDY_SECTIONS: dict[str, Callable[..., tuple[list[str], list[Path]]]] = {}
#: Fewer networks per point than this and the t-interval is flagged as unreliable: at
#: n = 4 its half-width is 3.18 s / sqrt(n), and n - 1 = 3 degrees of freedom give the sample
#: standard deviation s itself a relative spread of about 40 %.
MIN_RELIABLE_N = 5
_COLORS = ("tab:blue", "tab:red", "tab:green", "tab:purple", "tab:orange", "tab:brown")
_MARKERS = ("o", "s", "^", "D", "v", "x")


# ---------------------------------------------------------------------------- statistics
@dataclass(frozen=True)
class Interval:
    """Mean and two-sided 95% t-interval of ``n`` values (lo = hi = nan when n < 2)."""

    n: int
    mean: float
    lo: float
    hi: float

    def overlaps(self, other: Interval) -> bool:
        """Whether the two intervals share a point (True when either is undefined)."""
        if not all(math.isfinite(x) for x in (self.lo, self.hi, other.lo, other.hi)):
            return True
        return self.lo <= other.hi and other.lo <= self.hi

    def clip(self, lo: float, hi: float) -> Interval:
        """The interval within ``[lo, hi]``, the range of its quantity (the mean, inside it,
        is unchanged; an undefined interval stays so)."""
        if not (math.isfinite(self.lo) and math.isfinite(self.hi)):
            return self
        return Interval(self.n, self.mean, max(self.lo, lo), min(self.hi, hi))

    def excludes_zero(self) -> bool:
        return math.isfinite(self.lo) and (self.lo > 0 or self.hi < 0)

    def fmt(self, spec: str = ".4f") -> str:
        if self.n == 0:
            return "-"
        if not math.isfinite(self.lo):
            return f"{format(self.mean, spec)} (n={self.n})"
        return f"{format(self.mean, spec)} [{format(self.lo, spec)}, {format(self.hi, spec)}]"


def mean_ci(values: Iterable[float], level: float = 0.95) -> Interval:
    """Mean and Student-t interval ``mean +- t_{(1+level)/2, n-1} s / sqrt(n)``."""
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    n = int(x.size)
    if n == 0:
        return Interval(0, math.nan, math.nan, math.nan)
    m = float(x.mean())
    if n < 2:
        return Interval(n, m, math.nan, math.nan)
    half = float(sstats.t.ppf(0.5 + level / 2, n - 1) * x.std(ddof=1) / math.sqrt(n))
    return Interval(n, m, m - half, m + half)


def paired_ci(a: dict[int, float], b: dict[int, float]) -> Interval:
    """Interval of the mean of ``a[s] - b[s]`` over the seeds ``s`` both have."""
    return mean_ci(a[s] - b[s] for s in sorted(set(a) & set(b)))


# ---------------------------------------------------------------------------- indexing
class _Index:
    """Rows grouped as ``(study, variant, method, n_mbs, T) -> {seed: row}``."""

    def __init__(self, rows: Sequence[dict[str, Any]]) -> None:
        self.rows = rows
        self.by: dict[tuple[Any, ...], dict[int, dict[str, Any]]] = {}
        for r in rows:
            k = (r["study"], r["variant"], r["method"], r["n_mbs"], float(r["T"]))
            self.by.setdefault(k, {})[r["seed"]] = r

    def values(self, key: tuple[Any, ...], metric: str) -> dict[int, float]:
        return {
            s: float(r[metric])
            for s, r in self.by.get(key, {}).items()
            if r["ok"] and r.get(metric) is not None
        }

    def ci(self, key: tuple[Any, ...], metric: str) -> Interval:
        """The mean and t-interval of ``metric`` at ``key``, clipped to the metric's range
        (:data:`_METRICS`)."""
        ci = mean_ci(self.values(key, metric).values())
        return ci.clip(*_METRICS[metric][2]) if metric in _METRICS else ci

    def count(self, key: tuple[Any, ...]) -> tuple[int, int]:
        runs = self.by.get(key, {})
        return sum(bool(r["ok"]) for r in runs.values()), len(runs)


def _grid(config: SweepConfig, study: Study) -> tuple[float, ...]:
    return study.t_grid(config.t_grid, config.quick)


# ---------------------------------------------------------------------------- figures
def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _lines(study: Study) -> list[tuple[str, Any, int]]:
    """``(label, variant, n_mbs)`` of each line of a study's T figures, in legend order."""
    out = []
    for v in study.variants:
        for n in study.n_mbs:
            out.append((v.label if len(study.n_mbs) == 1 else f"{v.label}, {n} MBSs", v, n))
    return out


def _range_text(metric: str) -> str:
    lo, hi = _METRICS[metric][2]
    return f"[{lo:g}, {hi:g}]" if math.isfinite(hi) else f"[{lo:g}, inf)"


def few_networks_note(n: int) -> str:
    """The warning a figure and the report give when a point has fewer than
    :data:`MIN_RELIABLE_N` networks."""
    return (
        f"Warning: only n = {n} network(s) per point (fewer than {MIN_RELIABLE_N}): the 95% "
        "t-intervals are wide and unreliable; run more networks (--networks) before "
        "reading them."
    )


def _methods_text(study: Study) -> str:
    """The method(s) behind a study's lines, named once (the legend gives the labels)."""
    methods = list(dict.fromkeys(v.method for v in study.variants))
    return f"method {methods[0]}" if len(methods) == 1 else f"methods {', '.join(methods)}"


def metric_figure(idx: _Index, study: Study, grid: Sequence[float], metric: str) -> Any:
    """Mean of ``metric`` against T, one line per variant, its 95% t-interval (clipped to the
    quantity's range) shaded; one panel per network size when the study sweeps several
    (``schedulers``); a warning in the figure below :data:`MIN_RELIABLE_N` networks a point.
    The matplotlib Figure, or None when no point has a run."""
    plt = _plt()
    sizes = study.n_mbs
    fig, axes = plt.subplots(
        1, len(sizes), figsize=(3.6 * len(sizes) + 2.6, 3.9), sharey=True, squeeze=False,
        layout="constrained",
    )  # fmt: skip
    drew, fewest = False, math.inf
    for ax, n in zip(axes[0], sizes, strict=True):
        for i, v in enumerate(study.variants):
            pts = [(T, idx.ci((study.name, v.name, v.method, n, T), metric)) for T in grid]
            pts = [(T, c) for T, c in pts if c.n > 0]
            if not pts:
                continue
            drew = True
            fewest = min(fewest, *(c.n for _, c in pts))
            t = np.array([p[0] for p in pts])
            m = np.array([p[1].mean for p in pts])
            colour = _COLORS[i % len(_COLORS)]
            ax.plot(t, m, color=colour, marker=_MARKERS[i % len(_MARKERS)], ms=4, lw=1.5,
                    label=v.label)  # fmt: skip
            lo = np.array([p[1].lo for p in pts])
            hi = np.array([p[1].hi for p in pts])
            ok = np.isfinite(lo) & np.isfinite(hi)
            if ok.any():
                ax.fill_between(t[ok], lo[ok], hi[ok], color=colour, alpha=0.15, lw=0)
        ax.set_xlabel("mission duration T [s]")
        if len(sizes) > 1:
            ax.set_title(f"{n} MBSs", fontsize=9)
        ax.grid(True, alpha=0.3)
    if not drew:
        plt.close(fig)
        return None
    lo, hi = _METRICS[metric][2]
    top = axes[0][0].get_ylim()[1]
    axes[0][0].set_ylim(lo, min(top, hi) if math.isfinite(hi) else top)
    axes[0][0].set_ylabel(_METRICS[metric][0])
    handles, labels = axes[0][0].get_legend_handles_labels()
    for ax in axes[0][1:]:  # a variant missing from the first panel still gets its entry
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    fig.legend(handles, labels, loc="outside right upper", fontsize=8, frameon=False)
    fig.suptitle(study.title, fontsize=10)
    note = (
        f"Lines: mean over networks ({_methods_text(study)}); bands: 95% t-interval, clipped "
        f"to the quantity's range {_range_text(metric)}."
    )
    if fewest < MIN_RELIABLE_N:
        note += "\n" + few_networks_note(int(fewest))
    fig.supxlabel(note, fontsize=8, color="#A00000" if fewest < MIN_RELIABLE_N else "black")
    return fig


def plot_metric(
    idx: _Index, study: Study, grid: Sequence[float], metric: str, path: Path
) -> Path | None:
    """Write :func:`metric_figure` to ``path``; the path, or None when nothing was drawn."""
    fig = metric_figure(idx, study, grid, metric)
    if fig is None:
        return None
    save_figure_atomic(fig, path)
    _plt().close(fig)
    return path


def trajectory_figure(idx: _Index, study: Study, config: SweepConfig) -> tuple[Any, list[str]]:
    """The variants' trajectories of the first network at ``t_main`` over the SIR map, the
    start and the destination marked, the legend below the map; the Figure (None when no
    variant has a path) and one note per variant."""
    from trajopt.compare.figures import draw_endpoints, draw_network
    from trajopt.model.network import make_scenario

    seed, n = config.first_seed, study.main_n_mbs
    paths = []
    for v in study.variants:
        r = idx.by.get((study.name, v.name, v.method, n, config.t_main), {}).get(seed)
        if r is not None and r.get("waypoints"):
            paths.append((v, np.asarray(r["waypoints"], dtype=float)))
    if not paths:
        return None, []
    sc = make_scenario(seed, "fixed", n_mbs=n, n_ue=config.n_ue)
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.6, 6.2), layout="constrained")
    draw_network(ax, sc, label="SIR at the node, MBSs only, Okumura-Hata [dB]")
    draw_endpoints(ax, sc)
    notes = []
    for i, (v, wp) in enumerate(paths):
        ax.plot(wp[:, 0], wp[:, 1], color=_COLORS[i % 6], lw=3.2 - 0.8 * (i % 3), alpha=0.85,
                marker=_MARKERS[i % 6], ms=3, label=v.label)  # fmt: skip
        steps = np.linalg.norm(np.diff(wp, axis=0), axis=1)
        notes.append(
            f"{v.label}: {steps.sum():.0f} m flown, {int(np.sum(steps < 1e-6))} of "
            f"{len(steps)} steps hovering{_longest_hover(wp, steps, config.t_main)}"
        )
    ax.set(xlabel="x [m]", ylabel="y [m]", aspect="equal")
    fig.suptitle(study.title, fontsize=10)
    ax.set_title(
        f"waypoints, seed {seed}, {n} MBSs, T = {config.t_main:g} s ({_methods_text(study)})",
        fontsize=8,
    )
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=3, fontsize=8, frameon=False)
    return fig, notes


def plot_trajectories(
    idx: _Index, study: Study, config: SweepConfig, path: Path
) -> tuple[Path | None, list[str]]:
    """Write :func:`trajectory_figure` to ``path``; the path (None without a path) and the
    notes."""
    fig, notes = trajectory_figure(idx, study, config)
    if fig is None:
        return None, []
    save_figure_atomic(fig, path)
    _plt().close(fig)
    return path, notes


def _longest_hover(wp: np.ndarray, steps: np.ndarray, T: float) -> str:
    """Text: where the UAV hovers longest (consecutive steps of zero length), if it does."""
    best, start, run = (0, 0), 0, 0
    for i, still in enumerate(steps < 1e-6):
        run = run + 1 if still else 0
        start = i - run + 1 if still else start
        if run > best[0]:
            best = (run, start)
    if best[0] == 0:
        return ""
    p = wp[best[1]]
    dt = T / len(steps)
    return f", longest hover {best[0] * dt:g} s at ({p[0]:.0f}, {p[1]:.0f}) m"


# ---------------------------------------------------------------------------- readings
#: Two per-network values this close are the same number (float rounding of one path
#: computed two ways, e.g. a Bezier curve through collinear, evenly spaced waypoints).
_TIE_REL = 1e-9


def _same(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=_TIE_REL, abs_tol=_TIE_REL * 1e-3)


def _rank_reading(
    idx: _Index, study: Study, grid: Sequence[float], metric: str, n: int
) -> tuple[list[str], list[str]]:
    """Table rows and sentences: the best variant at each T and how sure that is."""
    best_word = "highest" if _METRICS[metric][1] == "max" else "lowest"
    table, best_at = [], []
    disjoint, significant, tied = [], [], []
    for T in grid:
        cis = []
        for v in study.variants:
            key = (study.name, v.name, v.method, n, T)
            c = idx.ci(key, metric)
            if c.n:
                cis.append((v, c, idx.values(key, metric)))
        if len(cis) < 2:
            continue
        sign = -1.0 if _METRICS[metric][1] == "max" else 1.0
        cis.sort(key=lambda x: sign * x[1].mean)
        (v1, c1, x1), (v2, c2, x2) = cis[0], cis[1]
        d = paired_ci(x1, x2)
        common = set(x1) & set(x2)
        if common and set(x1) == set(x2) and all(_same(x1[s], x2[s]) for s in common):
            tied.append(T)  # the same numbers on every network (e.g. T = T_min's neighbour)
            table.append(f"| {T:g} | {v1.label} = {v2.label} (tie) | - | yes | {d.fmt('+.4f')} |")
            continue
        best_at.append((T, v1.label))
        if not c1.overlaps(c2):
            disjoint.append(T)
        if d.excludes_zero():
            significant.append(T)
        table.append(
            f"| {T:g} | {v1.label} | {v2.label} | {'no' if not c1.overlaps(c2) else 'yes'} | "
            f"{d.fmt('+.4f')} |"
        )
    sentences = []
    if tied:
        sentences.append(
            f"The best two variants have the same {metric} on every network at "
            f"{len(tied)} T value(s) ({', '.join(f'{t:g}' for t in tied)} s): a tie."
        )
    if best_at:
        counts: dict[str, list[float]] = {}
        for T, lab in best_at:
            counts.setdefault(lab, []).append(T)
        parts = [
            f"{lab} at {len(ts)} of {len(best_at)} T values ({', '.join(f'{t:g}' for t in ts)} s)"
            for lab, ts in sorted(counts.items(), key=lambda kv: -len(kv[1]))
        ]
        sentences.append(f"The {best_word} mean {metric} is reached by " + "; ".join(parts) + ".")
        sentences.append(
            f"The best variant's 95% interval is disjoint from the runner-up's at "
            f"{len(disjoint)} of {len(best_at)} T values"
            + (f" ({', '.join(f'{t:g}' for t in disjoint)} s)" if disjoint else "")
            + f"; the paired difference (same networks) excludes 0 at {len(significant)} of "
            f"{len(best_at)}"
            + (f" ({', '.join(f'{t:g}' for t in significant)} s)" if significant else "")
            + "."
        )
    return table, sentences


def _trend_reading(idx: _Index, study: Study, grid: Sequence[float], metric: str) -> list[str]:
    if len(grid) < 2:
        return []
    out = []
    for label, v, n, *_ in _lines(study):
        a = idx.ci((study.name, v.name, v.method, n, grid[0]), metric)
        b = idx.ci((study.name, v.name, v.method, n, grid[-1]), metric)
        if not (a.n and b.n):
            continue
        means = [idx.ci((study.name, v.name, v.method, n, T), metric).mean for T in grid]
        finite = [m for m in means if math.isfinite(m)]
        mono = all(y >= x for x, y in itertools.pairwise(finite))
        mono_dn = all(y <= x for x, y in itertools.pairwise(finite))
        shape = "never decreases" if mono else ("never increases" if mono_dn else "is not monotone")
        rel = (b.mean - a.mean) / abs(a.mean) if a.mean else math.nan
        out.append(
            f"{label}: {a.mean:.4f} at {grid[0]:g} s to {b.mean:.4f} at {grid[-1]:g} s "
            f"({rel:+.1%}); the mean {shape} over the grid"
        )
    return out


def _mbs_reading(idx: _Index, study: Study, T: float, metric: str) -> list[str]:
    if len(study.n_mbs) < 2:
        return []
    out = []
    for v in study.variants:
        cis = [(n, idx.ci((study.name, v.name, v.method, n, T), metric)) for n in study.n_mbs]
        cis = [(n, c) for n, c in cis if c.n]
        if len(cis) < 2:
            continue
        ms = [c.mean for _, c in cis]
        inc = all(y > x for x, y in itertools.pairwise(ms))
        dec = all(y < x for x, y in itertools.pairwise(ms))
        shape = "increases" if inc else ("decreases" if dec else "is not monotone")
        vals = ", ".join(f"{n} MBSs {c.mean:.4f}" for n, c in cis)
        out.append(f"{v.label} at T = {T:g} s: {vals}; it {shape} with the number of MBSs")
    return out


def _saturation_reading(idx: _Index, study: Study, grid: Sequence[float]) -> list[str]:
    v = study.variants[0]
    means = [(T, idx.ci((study.name, v.name, v.method, study.main_n_mbs, T), "capacity"))
             for T in grid]  # fmt: skip
    means = [(T, c.mean) for T, c in means if c.n]
    if len(means) < 3:
        return ["Too few T values to locate saturation."]
    (t0, c0), (tl, cl) = means[0], means[-1]
    gain = cl - c0
    if not gain > 0:
        return [f"Mean capacity does not grow from {t0:g} s to {tl:g} s ({c0:.4f} -> {cl:.4f})."]
    fr = [(T, (c - c0) / gain) for T, c in means]
    first95 = next(T for T, f in fr if f >= 0.95)
    cells = ", ".join(f"{T:g} s: {f:.0%}" for T, f in fr)
    return [
        f"Share of the capacity gain from {t0:g} s to {tl:g} s reached at each T: {cells}.",
        f"The mean capacity is within 5% of that gain from T = {first95:g} s on "
        f"({c0:.4f} -> {cl:.4f} bps/Hz in all).",
    ]


def _extras_section(
    idx: _Index, study: Study, config: SweepConfig, methods: Sequence[str]
) -> list[str]:
    T, n = config.t_main, study.main_n_mbs
    variants = [v for v in study.variants if v.extra]
    if not variants:
        return []
    cols = []
    for m in methods:
        if m != BOUND_ROW and any(idx.by.get((study.name, v.name, m, n, T)) for v in variants):
            cols.append(m)
    if not cols:
        return []
    lines = [
        f"Every method at T = {T:g} s, {n} MBSs, on the networks it ran on "
        "(capacity mean [95% t-interval], runs with a trajectory / runs):",
        "",
        "| variant | " + " | ".join(cols) + " |",
        "|---|" + "---|" * len(cols),
    ]
    for v in variants:
        cells = []
        for m in cols:
            key = (study.name, v.name, m, n, T)
            ok, tot = idx.count(key)
            cells.append("-" if tot == 0 else f"{idx.ci(key, 'capacity').fmt()} ({ok}/{tot})")
        lines.append(f"| {v.label} | " + " | ".join(cells) + " |")
    lines.append("")
    # ranking of the variants by mean capacity under each method against the study's own
    # (sweep) methods, both on the networks where every variant has a run of both
    own = {v.label: idx.values((study.name, v.name, v.method, n, T), "capacity") for v in variants}
    for m in cols:
        if len(variants) < 2 or all(v.method == m for v in variants):
            continue
        theirs = {v.label: idx.values((study.name, v.name, m, n, T), "capacity") for v in variants}
        theirs = {lab: x for lab, x in theirs.items() if x}
        if len(theirs) < 2:
            lines.append(f"- `{m}`: fewer than two variants with a trajectory; no ranking.")
            continue
        sets = [set(x) for x in theirs.values()] + [set(own[lab]) for lab in theirs]
        common = sorted(set.intersection(*sets))
        if not common:
            lines.append(f"- `{m}`: no network where the variants all have a trajectory.")
            continue
        mine = {lab: own[lab] for lab in theirs}

        def order(vals: dict[str, dict[int, float]], seeds: list[int] = common) -> list[str]:
            means = {lab: float(np.mean([x[s] for s in seeds])) for lab, x in vals.items()}
            return sorted(means, key=lambda k: -means[k])

        a, b = order(theirs), order(mine)
        skipped = [v.label for v in variants if v.label not in theirs]

        def top_two(
            vals: dict[str, dict[int, float]], ranked: list[str], seeds: list[int] = common
        ) -> str:
            sub = {lab: {s: vals[lab][s] for s in seeds} for lab in ranked[:2]}
            d = paired_ci(sub[ranked[0]], sub[ranked[1]])
            sure = (
                "no interval"
                if not math.isfinite(d.lo)
                else ("excludes 0" if d.excludes_zero() else "includes 0")
            )
            return f"first - second, paired: {d.fmt('+.4f')}, {sure}"

        lines.append(
            f"- Ranking by mean capacity on the {len(common)} network(s) where all ran"
            + (f" (without {', '.join(skipped)}: no `{m}` trajectory)" if skipped else "")
            + f": with `{m}` {' > '.join(a)} ({top_two(theirs, a)}); with the study's own "
            f"methods {' > '.join(b)} ({top_two(mine, b)}): "
            f"{'the same order' if a == b else 'a different order'}."
        )
    # objective gap of each method to the DP, paired on networks
    for m in cols:
        if m == "dp":
            continue
        for v in variants:
            a = idx.values((study.name, v.name, m, n, T), "objective")
            b = idx.values((study.name, v.name, "dp", n, T), "objective")
            if a and b:
                rel = {s: (a[s] - b[s]) / abs(b[s]) for s in set(a) & set(b) if b[s]}
                d = mean_ci(rel.values())
                lines.append(
                    f"- `{m}` vs `dp`, {v.label}: relative objective gap (J - J_dp) / |J_dp| "
                    f"{d.fmt('+.4%')} over {d.n} networks"
                    + ("" if not d.excludes_zero() else " (interval excludes 0)")
                    + "."
                )
    lines += _certified_lines(idx, study, variants, [v.method for v in variants] + cols, T)
    unavailable = sorted(
        {
            m
            for v in variants
            for m in cols
            for r in idx.by.get((study.name, v.name, m, n, T), {}).values()
            if r["status"] == "unavailable"
        }
    )
    if unavailable:
        lines.append(
            f"- Not run (method not registered in this installation): {', '.join(unavailable)}."
        )
    return [*lines, ""]


def _certified_lines(idx: _Index, study: Study, variants: Sequence[Any], methods: Sequence[str],
                     T: float) -> list[str]:  # fmt: skip
    """How far from the optimum each method is, certified: per variant and method, the mean
    [95% t-interval] and the worst over networks of ``(UB - J) / |J|``, ``UB`` the
    :data:`~trajopt.studies.definitions.BOUND_ROW` row of the same network."""
    n = study.main_n_mbs
    out: list[str] = []
    for v in variants:
        ub = idx.values((study.name, v.name, BOUND_ROW, n, T), "objective")
        if not ub:
            continue
        cells = []
        for m in dict.fromkeys(methods):
            j = idx.values((study.name, v.name, m, n, T), "objective")
            gap = [(ub[s] - j[s]) / abs(j[s]) for s in sorted(set(ub) & set(j)) if j[s]]
            if gap:
                ci = mean_ci(gap)
                cells.append(f"`{m}` {ci.fmt('.3%')}, worst {max(gap):.3%} ({len(gap)})")
        if cells:
            out.append(
                f"- Certified gap (UB - J) / |J| to the upper bound on the optimum, {v.label} "
                f"(mean [95% t-interval], worst, networks): " + "; ".join(cells) + "."
            )
    if out:
        out.append(
            f"- The bound (`{BOUND_ROW}`, docs/bound.md) holds for every trajectory within the "
            "speed limit, so these gaps are certified for the methods whose flights keep it "
            "(`trajopt compare` says which: `within_speed`)."
        )
    return out


def _failures(rows: Sequence[dict[str, Any]]) -> list[str]:
    """A table of the runs without a trajectory, by study, variant, method and status."""
    groups: dict[tuple[str, str, str, str], list[dict[str, Any]]] = {}
    for r in rows:
        if not r["ok"]:
            groups.setdefault((r["study"], r["variant"], r["method"], r["status"]), []).append(r)
    if not groups:
        return ["Every run produced a trajectory."]
    lines = [
        "| study | variant | method | status | runs | error (first run) |",
        "|---|---|---|---|---|---|",
    ]
    for (s, v, m, st), rs in sorted(groups.items()):
        msg = (rs[0]["error"] or "").replace("|", "/")[:160]
        lines.append(f"| {s} | {v} | {m} | {st} | {len(rs)} | {msg} |")
    return lines


# ---------------------------------------------------------------------------- the report
def write_report(result: SweepResult, out: str | Path, *, started: str | None = None) -> list[Path]:
    """Draw every study's figures and write ``report.md`` into ``out``; return the paths."""
    out_dir = Path(out)
    config = result.config
    idx = _Index(result.rows)
    paths: list[Path] = []
    from trajopt.model.network import make_scenario

    ref = make_scenario(config.first_seed, "fixed", n_ue=config.n_ue)
    stamp = started or time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    n_extra = (
        config.networks
        if config.extra_networks is None
        else min(config.extra_networks, config.networks)
    )
    grid_text = ", ".join(f"{t:g}" for t in config.t_grid)
    md: list[str] = [
        "# The paper's studies over random networks",
        "",
        f"Generated by `trajopt reproduce` ({stamp}); code version `{result.code_version[:16]}`.",
        "",
        f"- Networks per point: {config.networks} (seeds {config.seeds[0]}..{config.seeds[-1]}), "
        f"fixed layout, {config.n_ue} UEs (a study that sets its own says so in its section); "
        f"{'quick run' if config.quick else 'full run'}.",
        f"- T grid [s] of the studies over T: {grid_text} (T_min = {ref.t_min:.1f} s; every T a "
        f"multiple of delta = {ref.delta:g} s); trajectory panels and extra methods at "
        f"T = {config.t_main:g} s.",
        f"- Extra methods at T = {config.t_main:g} s (of the studies that take the sweep's): "
        f"{', '.join(config.extra_methods)} on {n_extra} network(s) each.",
        f"- Runs: {result.n_tasks} rows, {result.n_unique} distinct computations; "
        f"{result.n_cached} from the cache, {result.n_submitted} computed now on "
        f"{result.n_workers} worker(s), {result.n_unavailable} not available; "
        f"sweep time {result.elapsed_s:.1f} s.",
        "",
        "Statistics: each point is the mean over networks with the two-sided 95% Student-t "
        "interval, mean +- t(0.975, n-1) s / sqrt(n) (s: sample standard deviation; no "
        "interval for n < 2), clipped to the quantity's range (capacity at least 0, outage in "
        "[0, 1]). 'Paired' differences are per-network differences between two "
        "variants on the same seeds, with the same t-interval. Runs without a trajectory are "
        "left out of the means and listed under *Failures*.",
        "",
    ]
    if config.networks < MIN_RELIABLE_N:
        md += [f"**{few_networks_note(config.networks)}**", ""]
    for sname in config.studies:
        study = get_study(sname)
        grid = _grid(config, study)
        md += [
            f"## {study.title}",
            "",
            f"Study `{study.name}`, paper figure `{study.paper_figure}`: {study.question}.",
            "",
        ]
        own = STUDY_SECTIONS.get(study.name)
        if own is not None or study.axis != "T":  # its own figures and table (fleet_report...)
            if own is None:
                own = lookup(AXIS_SECTIONS, study.axis, "report section of an axis")
            section, figures = own(idx, study, config, out_dir)
            md += section
            paths += figures
            continue
        settings = ", ".join(f"`{k}={v}`" for k, v in study.base.items()) or "Table I defaults"
        md += [
            f"Common settings: {settings}. Variants: "
            + "; ".join(
                f"**{v.label}** (`{v.name}`: objective `{v.objective}`, method `{v.method}`"
                + (
                    ", " + ", ".join(f"`{k}={val}`" for k, val in v.scenario.items())
                    if v.scenario
                    else ""
                )
                + ")"
                for v in study.variants
            )
            + ".",
            "",
        ]
        if study.trajectories:
            p, notes = plot_trajectories(idx, study, config, out_dir / f"{sname}_trajectories.png")
            if p is not None:
                paths.append(p)
                md += [f"![trajectories]({p.name})", ""]
                md += [f"- {n}" for n in notes] + [""]
        for metric in _METRICS:
            p = plot_metric(idx, study, grid, metric, out_dir / f"{sname}_{metric}.png")
            if p is None:
                continue
            paths.append(p)
            md += [
                f"![{metric}]({p.name})",
                "",
                f"**{metric.capitalize()}**, mean [95% t-interval]:",
                "",
            ]
            lines = _lines(study)
            md.append("| T [s] | " + " | ".join(lab for lab, *_ in lines) + " |")
            md.append("|---|" + "---|" * len(lines))
            for T in grid:
                cells = [
                    idx.ci((sname, v.name, v.method, n, T), metric).fmt() for _, v, n, *_ in lines
                ]
                md.append(f"| {T:g} | " + " | ".join(cells) + " |")
            md.append("")
            fewest = min(
                (c.n for T in grid for _, v, n, *_ in lines
                 if (c := idx.ci((sname, v.name, v.method, n, T), metric)).n),
                default=0,
            )  # fmt: skip
            if 0 < fewest < MIN_RELIABLE_N:
                md += [f"*{few_networks_note(fewest)}*", ""]
            reading = []
            for n in study.n_mbs:
                table, sentences = _rank_reading(idx, study, grid, metric, n)
                if table:
                    head = f"{n} MBSs: " if len(study.n_mbs) > 1 else ""
                    reading += [head + s for s in sentences]
            reading += _trend_reading(idx, study, grid, metric)
            reading += _mbs_reading(idx, study, config.t_main, metric)
            if study.saturation and metric == "capacity":
                reading += _saturation_reading(idx, study, grid)
            if reading:
                md += ["Reading:", ""] + [f"- {s}" for s in reading] + [""]
            if len(study.variants) > 1:
                for n in study.n_mbs:
                    table, _ = _rank_reading(idx, study, grid, metric, n)
                    if table:
                        md += [
                            f"Best and runner-up by mean {metric}"
                            + (f", {n} MBSs" if len(study.n_mbs) > 1 else "")
                            + " (intervals overlap? paired difference best - runner-up):",
                            "",
                            "| T [s] | best | runner-up | overlap | paired difference |",
                            "|---|---|---|---|---|",
                            *table,
                            "",
                        ]
        if study.extras:
            md += _extras_section(idx, study, config, config.extra_methods)
    md += ["## Failures", "", *_failures(result.rows), ""]
    md += ["## Columns of `runs.csv`", "", "One row per run, sorted by (study, variant, method, "
           "objective_name, n_mbs, T, seed); `runs.json` holds the same rows.", "",
           "| column | meaning |", "|---|---|"]  # fmt: skip
    md += [f"| `{c}` | {d} |" for c, d in COLUMN_DOCS.items()] + [""]
    report = out_dir / "report.md"
    write_text_atomic(report, "\n".join(md))
    return [*paths, report]


def reproduce(
    config: SweepConfig,
    out: str | Path,
    *,
    client: Any = None,
    scheduler: str | None = None,
    workers: int | None = None,
    progress: bool = True,
    figures: bool = True,
) -> tuple[SweepResult, list[Path]]:
    """Run the sweep (resuming from the cache) and write figures, tables and the report."""
    started = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    res = run_studies(
        config, out, client=client, scheduler=scheduler, workers=workers, progress=progress
    )
    out_dir = Path(out)
    paths = [out_dir / "runs.csv", out_dir / "runs.json"]
    if figures:
        paths += write_report(res, out_dir, started=started)
    return res, paths
