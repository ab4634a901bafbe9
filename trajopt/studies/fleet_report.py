r"""The report of a study over the fleet size (``axis = "uavs"``): figures, table and reading.

Every number comes from the sweep's rows. For each fleet size ``U`` (a variant) and method
(the variant's own grid method, and each extra row such as ``ipopt-warm``) the runs with a
trajectory give one value per network; the report shows their **median** and their spread,
the interquartile range ``[q1, q3]`` (numpy's linear percentiles) and the range
``[min, max]``. The quantities:

* ``J``, the scheduler's objective (the ``objective`` column, the discrete metric);
* the gain in ``J`` over one UAV on the same network, ``J_U - J_1`` (paired: the
  network's own one-UAV run of the same method, the grid method's for ``U = 1``);
* the **sum capacity** :math:`\sum_k c_k = K \bar c` over the ``K`` UEs (``n_ue`` times
  the ``capacity`` column, the mean) [bps/Hz];
* the **least per-UE capacity** :math:`\min_k c_k` (``capacity_min``) [bps/Hz].

The reading says, from those numbers, what each added UAV brings (the change of the median
gain and of the median sum capacity from ``U - 1`` to ``U``), whether the NLP ever ends below
the grid start it was warm-started from on the same network, and what each ``U`` costs in
solve time.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from trajopt.studies.definitions import Study, Variant
from trajopt.studies.engine import SweepConfig
from trajopt.studies.report import _COLORS, _MARKERS, AXIS_SECTIONS, _Index, _plt
from trajopt.util.io import save_figure_atomic

__all__ = ["Spread", "fleet_figure", "fleet_section", "fleet_trajectory_figure", "spread"]

#: The quantities of the fleet figure: (key, axis label).
_QUANTITIES: tuple[tuple[str, str], ...] = (
    ("objective", "J (scheduler's objective)"),
    ("gain", "gain over one UAV, J_U - J_1"),
    ("capacity_sum", "sum capacity over the UEs [bps/Hz]"),
    ("capacity_min", "least per-UE capacity [bps/Hz]"),
)
#: Two J this close are one number (the NLP returning its start): relative.
_SAME_REL = 1e-9


@dataclass(frozen=True)
class Spread:
    """Median, quartiles and range of ``n`` values (all nan when ``n = 0``)."""

    n: int
    median: float
    q1: float
    q3: float
    lo: float
    hi: float

    def fmt(self, spec: str = ".4f") -> str:
        if self.n == 0:
            return "-"
        return f"{format(self.median, spec)} [{format(self.q1, spec)}, {format(self.q3, spec)}]"


def spread(values: Sequence[float]) -> Spread:
    """The :class:`Spread` of the finite ``values``."""
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if x.size == 0:
        return Spread(0, *(math.nan,) * 5)
    q1, med, q3 = np.percentile(x, [25.0, 50.0, 75.0])
    return Spread(int(x.size), float(med), float(q1), float(q3), float(x.min()), float(x.max()))


def _n_uav(v: Variant) -> int:
    return len(v.scenario.get("uavs", ())) or 1


def _methods(idx: _Index, study: Study, variants: Sequence[Variant], T: float) -> list[str]:
    """The lines: ``"grid"`` (each variant's own method), then every extra row that ran."""
    n = study.main_n_mbs
    extras = [
        m
        for m in dict.fromkeys(study.extra_methods or ())
        if any(idx.by.get((study.name, v.name, m, n, T)) for v in variants)
    ]
    return ["grid", *extras]


def _method_of(v: Variant, line: str) -> str:
    return v.method if line == "grid" else line


def _label(variants: Sequence[Variant], line: str) -> str:
    """Legend text of a line: the grid methods with their fleet sizes, or the extra row."""
    if line != "grid":
        return f"{line} (warm-started from the grid method)"
    by: dict[str, list[str]] = {}
    for v in variants:
        by.setdefault(v.method, []).append(str(_n_uav(v)))
    return "grid: " + ", ".join(f"{m} (U = {', '.join(us)})" for m, us in by.items())


def _missions(v: Variant) -> str:
    """The variant's starts and destinations as text."""
    sc = v.scenario
    uavs = sc.get("uavs") or [{"start": sc["start"], "destination": sc["destination"]}]
    return ", ".join(
        f"({u['start'][0]:g}, {u['start'][1]:g}) -> ({u['destination'][0]:g}, "
        f"{u['destination'][1]:g})"
        for u in uavs
    )


class _Values:
    """Per-network values of every quantity of a fleet study, by (variant, line)."""

    def __init__(self, idx: _Index, study: Study, variants: Sequence[Variant], T: float,
                 n_ue: int) -> None:  # fmt: skip
        self.idx, self.study, self.variants, self.T, self.n_ue = idx, study, variants, T, n_ue

    def key(self, v: Variant, line: str) -> tuple[Any, ...]:
        return (self.study.name, v.name, _method_of(v, line), self.study.main_n_mbs, self.T)

    def get(self, v: Variant, line: str, quantity: str) -> dict[int, float]:
        if quantity == "capacity_sum":
            return {
                s: self.n_ue * c for s, c in self.idx.values(self.key(v, line), "capacity").items()
            }
        if quantity == "gain":
            one = next((u for u in self.variants if _n_uav(u) == 1), None)
            if one is None:
                return {}
            j = self.idx.values(self.key(v, line), "objective")
            j1 = self.idx.values(self.key(one, line), "objective")
            return {s: j[s] - j1[s] for s in sorted(set(j) & set(j1))}
        return self.idx.values(self.key(v, line), quantity)

    def spread(self, v: Variant, line: str, quantity: str) -> Spread:
        return spread(list(self.get(v, line, quantity).values()))


def fleet_figure(vals: _Values, lines: Sequence[str]) -> Any:
    """Median against ``U`` of each quantity, one panel each, one line per method: the
    interquartile range shaded, the range as whiskers. The Figure, or None with no run."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(_QUANTITIES), figsize=(15.0, 4.0), layout="constrained")
    drew = False
    for ax, (q, ylabel) in zip(axes, _QUANTITIES, strict=True):
        for i, line in enumerate(lines):
            pts = [(_n_uav(v), vals.spread(v, line, q)) for v in vals.variants]
            pts = [(u, s) for u, s in pts if s.n > 0]
            if not pts:
                continue
            drew = True
            u = np.array([p[0] for p in pts], dtype=float) + 0.06 * (i - (len(lines) - 1) / 2)
            med = np.array([p[1].median for p in pts])
            colour = _COLORS[i % len(_COLORS)]
            ax.errorbar(u, med, yerr=[med - [p[1].lo for p in pts], [p[1].hi for p in pts] - med],
                        color=colour, marker=_MARKERS[i % len(_MARKERS)], ms=5, lw=1.5,
                        capsize=3, elinewidth=0.8, label=_label(vals.variants, line))  # fmt: skip
            ax.fill_between(u, [p[1].q1 for p in pts], [p[1].q3 for p in pts], color=colour,
                            alpha=0.18, lw=0)  # fmt: skip
        ax.set_xlabel("UAVs U")
        ax.set_ylabel(ylabel)
        ax.set_xticks(sorted({_n_uav(v) for v in vals.variants}))
        ax.grid(True, alpha=0.3)
    if not drew:
        plt.close(fig)
        return None
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=len(lines), fontsize=9,
               frameon=False)  # fmt: skip
    n_net = max(vals.spread(v, line, "objective").n for v in vals.variants for line in lines)
    fig.suptitle(
        f"{vals.study.title} ({n_net} networks, T = {vals.T:g} s): median over networks, "
        "band q1-q3, whiskers min-max",
        fontsize=10,
    )
    return fig


def fleet_trajectory_figure(vals: _Values, lines: Sequence[str], seed: int, scenario_of: Any
                            ) -> Any:  # fmt: skip
    """One map per fleet size: the first network's trajectories of the last line that ran
    there (the NLP's, else the grid method's), every UAV in its own colour."""
    from trajopt.compare.figures import draw_network
    from trajopt.compare.fleet import UAV_COLOURS

    panels = []
    for v in vals.variants:
        for line in reversed(lines):
            r = vals.idx.by.get(vals.key(v, line), {}).get(seed)
            if r is not None and r.get("waypoints"):
                panels.append((v, _method_of(v, line), r))
                break
    if not panels:
        return None
    plt = _plt()
    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels) + 0.6, 3.9),
                             squeeze=False, sharey=True, layout="constrained")  # fmt: skip
    for ax, (v, method, r) in zip(axes[0], panels, strict=True):
        sc = scenario_of(v)
        draw_network(ax, sc, colorbar=False)
        wp = np.asarray(r["waypoints"], dtype=float)
        wp = wp[:, None, :] if wp.ndim == 2 else wp
        for u in range(wp.shape[1]):
            c = UAV_COLOURS[u % len(UAV_COLOURS)]
            ax.plot(wp[:, u, 0], wp[:, u, 1], color=c, lw=1.6, marker=".", ms=3, zorder=3)
            ax.plot(*wp[0, u], ls="none", marker="o", ms=6, mfc="white", mec=c, zorder=6)
            ax.plot(*wp[-1, u], ls="none", marker="*", ms=9, mfc="white", mec=c, zorder=6)
        ax.set_title(f"{v.label}: {method}\nJ = {r['objective']:.1f}", fontsize=9)
        ax.set_xlabel("x [m]")
        ax.set_aspect("equal")
    axes[0][0].set_ylabel("y [m]")
    fig.suptitle(f"Trajectories on network seed {seed}, T = {vals.T:g} s (circle: start, "
                 "star: destination)", fontsize=10)  # fmt: skip
    return fig


def _reading(vals: _Values, lines: Sequence[str]) -> list[str]:
    """Sentences generated from the numbers."""
    out = []
    sizes = [(_n_uav(v), v) for v in vals.variants]
    for line in lines:
        for q, what, spec in (("gain", "median gain in J over one UAV", ".1f"),
                              ("capacity_sum", "median sum capacity", ".3f"),
                              ("capacity_min", "median least per-UE capacity", ".4f")):  # fmt: skip
            meds = [(u, vals.spread(v, line, q)) for u, v in sizes]
            meds = [(u, s.median) for u, s in meds if s.n]
            if len(meds) < 2:
                continue
            steps = ", ".join(
                f"{a}->{b}: {format(y - x, '+' + spec)}"
                for (a, x), (b, y) in itertools.pairwise(meds)
            )
            out.append(f"`{line}`: each added UAV changes the {what} by {steps}.")
    for line in lines[1:]:  # the NLP against its own start, network by network
        below, total, worst = 0, 0, math.inf
        for _, v in sizes:
            a = vals.get(v, line, "objective")
            b = vals.get(v, "grid", "objective")
            for s in set(a) & set(b):
                total += 1
                d = a[s] - b[s]
                worst = min(worst, d / abs(b[s]) if b[s] else d)
                below += d < -_SAME_REL * abs(b[s])
        if total:
            verdict = "never below it" if below == 0 else f"below it {below} times"
            out.append(
                f"`{line}` against the grid start it was warm-started from, on {total} "
                f"(network, U) pairs: {verdict} (least relative change {worst:+.3%})."
            )
    return out


def _table(vals: _Values, lines: Sequence[str]) -> list[str]:
    head = ["U", "method", "networks", "J", "J_U - J_1", "sum capacity [bps/Hz]",
            "least per-UE capacity [bps/Hz]", "solve time [s]"]  # fmt: skip
    md = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    for v in vals.variants:
        for line in lines:
            ok, total = vals.idx.count(vals.key(v, line))
            if total == 0:
                continue
            cells = [str(_n_uav(v)), f"`{_method_of(v, line)}`", f"{ok}/{total}",
                     vals.spread(v, line, "objective").fmt(".1f"),
                     vals.spread(v, line, "gain").fmt(".1f"),
                     vals.spread(v, line, "capacity_sum").fmt(".3f"),
                     vals.spread(v, line, "capacity_min").fmt(".4f"),
                     spread(list(vals.idx.values(vals.key(v, line), "solve_time_s").values()))
                     .fmt(".2f")]  # fmt: skip
            md.append("| " + " | ".join(cells) + " |")
    return md


def fleet_section(idx: _Index, study: Study, config: SweepConfig, out_dir: Path
                  ) -> tuple[list[str], list[Path]]:  # fmt: skip
    """The report's section of a study over the fleet size: its markdown lines and figures."""
    from trajopt.model.network import make_scenario

    variants = study.run_variants(config.quick)
    T = config.t_main
    lines = _methods(idx, study, variants, T)
    vals = _Values(idx, study, variants, T, config.n_ue)
    md = [
        "UAVs per variant (trajopt/studies/fleet.py): "
        + "; ".join(f"**{v.label}** (`{v.name}`, `{v.method}`): {_missions(v)}" for v in variants)
        + f". Every run at T = {T:g} s, {study.main_n_mbs} MBSs, {config.n_ue} UEs, objective "
        f"`{variants[0].objective}`; the extra rows on "
        f"{config.networks if config.extra_networks is None else config.extra_networks} "
        "network(s).",
        "",
    ]
    grid = {k: val for k, val in variants[0].scenario.items()
            if k not in ("uavs", "start", "destination")}  # fmt: skip
    if grid:
        md += ["Grid fields of this run: " + ", ".join(f"`{k}={val}`" for k, val in grid.items())
               + ".", ""]  # fmt: skip
    paths: list[Path] = []

    def save(fig: Any, suffix: str, caption: str) -> None:
        if fig is not None:
            p = out_dir / f"{study.name}_{suffix}.png"
            save_figure_atomic(fig, p)
            _plt().close(fig)
            paths.append(p)
            md.extend([f"![{caption}]({p.name})", ""])

    def scenario_of(v: Variant) -> Any:
        return make_scenario(config.first_seed, "fixed", n_mbs=study.main_n_mbs,
                             n_ue=config.n_ue, **study.scenario_fields(v))  # fmt: skip

    save(fleet_figure(vals, lines), "uavs", "J and capacity against U")
    save(
        fleet_trajectory_figure(vals, lines, config.first_seed, scenario_of),
        "trajectories",
        "trajectories",
    )
    md += ["Median [q1, q3] over networks (runs with a trajectory / runs):", "",
           *_table(vals, lines), ""]  # fmt: skip
    reading = _reading(vals, lines)
    if reading:
        md += ["Reading:", "", *(f"- {s}" for s in reading), ""]
    return md, paths


AXIS_SECTIONS["uavs"] = fleet_section
