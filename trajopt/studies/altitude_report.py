r"""The report of the study "does altitude pay" (:mod:`trajopt.studies.altitude`).

Every number comes from the sweep's rows. A *case* is one UAV -> UE link model without or
with the backhaul; it has two variants on the same networks, the fixed flight at 120 m and the
free one. On network ``s`` at mission duration ``T`` the free flight's **gain** is

.. math:: g_s = \frac{J_{free,s} - J_{fixed,s}}{|J_{fixed,s}|},

paired on the network (``J``: the ``objective`` column, the discrete metric). Both are exact
DPs, the fixed grid the free one's at 120 m, so :math:`g_s \ge 0` up to rounding: a network
below is a fault, and the reading counts them. The free flight's heights come from its
waypoints :math:`h_0 .. h_N`, flown straight between them (the height linear on every step):

* the **mean height flown**, the time average :math:`\frac1N \sum_i (h_i + h_{i+1}) / 2` [m];
* the **share of time at the lowest level**: the steps with :math:`h_i = h_{i+1} = h_{min}`
  over ``N`` (a step that climbs or sinks spends no time there).

Per case the report gives, over the networks, the gain's median, least and largest and the
share of networks where it gains (:math:`g_s > 10^{-9}`), and the medians of the two height
measures; one figure, the median gain and the median mean height against ``T`` (the range over
the networks as whiskers), and a reading generated from the numbers.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.studies.altitude import ALTITUDE, BACKHAUL_CASES, LINKS, case_of
from trajopt.studies.definitions import Study, Variant
from trajopt.studies.engine import SweepConfig
from trajopt.studies.fleet_report import Spread, spread
from trajopt.studies.report import _COLORS, _MARKERS, STUDY_SECTIONS, _Index, _plt
from trajopt.util.io import save_figure_atomic

__all__ = ["Case", "altitude_section", "cases", "flown_heights", "gain_figure"]

#: A gain this small (relative) is none: the free flight returned the fixed one's value.
GAIN_REL = 1e-9
#: Two heights this close [m] are one level.
_LEVEL_TOL = 1e-6


def flown_heights(waypoints: Any, h_min: float) -> tuple[float, float]:
    """The mean height flown [m] and the share of time at ``h_min`` of waypoints
    ``(N+1, 3)`` flown straight between them (see the module docstring)."""
    h: NDArray[np.float64] = np.asarray(waypoints, dtype=float)[:, 2]
    mean = float(np.mean(0.5 * (h[1:] + h[:-1])))
    low = np.abs(h - h_min) <= _LEVEL_TOL
    return mean, float(np.mean(low[1:] & low[:-1]))


@dataclass(frozen=True)
class Case:
    """One link model without or with the backhaul: its fixed and free variants."""

    link: str
    backhaul: bool
    fixed: Variant
    free: Variant

    @property
    def label(self) -> str:
        bh = next(k for k, v in BACKHAUL_CASES.items() if v == self.backhaul)
        return f"{LINKS[self.link]}, {bh}"


def cases(variants: Sequence[Variant]) -> list[Case]:
    """The cases of the study's ``variants``, in their order (a case lacking either flight is
    left out)."""
    by: dict[tuple[str, bool], dict[str, Variant]] = {}
    for v in variants:
        link, backhaul, flight = case_of(v.scenario)
        by.setdefault((link, backhaul), {})[flight] = v
    return [Case(k[0], k[1], f["fixed"], f["free"]) for k, f in by.items()
            if {"fixed", "free"} <= set(f)]  # fmt: skip


class _Values:
    """Per-network gains and heights of every case, at every T."""

    def __init__(self, idx: _Index, study: Study) -> None:
        self.idx, self.study = idx, study

    def rows(self, v: Variant, T: float) -> dict[int, dict[str, Any]]:
        return self.idx.by.get((self.study.name, v.name, v.method, self.study.main_n_mbs, T), {})

    def objectives(self, v: Variant, T: float) -> dict[int, float]:
        return {s: float(r["objective"]) for s, r in self.rows(v, T).items()
                if r["ok"] and r.get("objective") is not None}  # fmt: skip

    def gains(self, case: Case, T: float) -> dict[int, float]:
        """``{seed: g_s}`` on the networks where both flights have a trajectory."""
        a, b = self.objectives(case.free, T), self.objectives(case.fixed, T)
        return {s: (a[s] - b[s]) / abs(b[s]) for s in sorted(set(a) & set(b)) if b[s] != 0}

    def heights(self, case: Case, T: float) -> dict[int, tuple[float, float]]:
        """``{seed: (mean height [m], share at the lowest level)}`` of the free flights."""
        out = {}
        for s, r in self.rows(case.free, T).items():
            wp = r.get("waypoints")
            if r["ok"] and wp and len(wp[0]) == 3:
                out[s] = flown_heights(wp, ALTITUDE["min"])
        return out

    def spread(self, case: Case, T: float, what: str) -> Spread:
        if what == "gain":
            return spread([100.0 * g for g in self.gains(case, T).values()])
        k = {"height": 0, "low": 1}[what]
        return spread([h[k] for h in self.heights(case, T).values()])


def _style(case: Case) -> dict[str, Any]:
    """A colour and marker per link model; dashed and hollow with the backhaul."""
    link = list(LINKS).index(case.link)
    colour = _COLORS[link % len(_COLORS)]
    hollow = "white" if case.backhaul else colour
    return {"color": colour, "marker": _MARKERS[link % len(_MARKERS)],
            "ls": "--" if case.backhaul else "-", "mfc": hollow}  # fmt: skip


def gain_figure(vals: _Values, cs: Sequence[Case], grid: Sequence[float]) -> Any:
    """Two panels against T, one line per case: the median gain [%] and the median mean
    height flown [m], the range over the networks as whiskers. The Figure, or None."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11.0, 4.2), layout="constrained")
    drew, n_net = False, 0
    width = 0.005 * (max(grid) - min(grid) or 1.0)  # the lines side by side at each T
    for ax, what in zip(axes, ("gain", "height"), strict=True):
        for i, case in enumerate(cs):
            pts = [(T, vals.spread(case, T, what)) for T in grid]
            pts = [(T, s) for T, s in pts if s.n > 0]
            if not pts:
                continue
            drew = True
            n_net = max(n_net, *(s.n for _, s in pts))
            t = np.array([p[0] for p in pts]) + width * (i - (len(cs) - 1) / 2)
            med = np.array([p[1].median for p in pts])
            err = [med - [p[1].lo for p in pts], [p[1].hi for p in pts] - med]
            bars = ax.errorbar(t, med, yerr=err, ms=5, lw=1.4, capsize=2, elinewidth=0.7,
                               label=case.label, **_style(case))  # fmt: skip
            for part in (*bars[1], *bars[2]):  # the whiskers behind the medians
                part.set_alpha(0.45)
        ax.set_xlabel("mission duration T [s]")
        ax.grid(True, alpha=0.3)
    if not drew:
        plt.close(fig)
        return None
    axes[0].axhline(0.0, color="k", lw=0.8)
    axes[0].set_ylabel("gain of the free altitude over 120 m in J [%]")
    for h, text in ((120.0, "120 m"), (ALTITUDE["min"], "lowest level")):
        axes[1].axhline(h, color="0.4", ls=":", lw=1.0)
        axes[1].annotate(text, (0.99, h), xycoords=("axes fraction", "data"), ha="right",
                         va="bottom" if h > ALTITUDE["min"] else "top", fontsize=8,
                         color="0.3")  # fmt: skip
    lo, hi = axes[1].get_ylim()
    axes[1].set_ylim(min(lo, ALTITUDE["min"] - 0.06 * (hi - lo)), hi)
    axes[1].set_ylabel("mean height flown, free altitude [m]")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=3, fontsize=8, frameon=False)
    fig.suptitle(
        f"{vals.study.title}\n{n_net} networks, exact DP, PF: the median over the networks, "
        "whiskers from the least to the largest",
        fontsize=10,
    )
    return fig


def _table(vals: _Values, cs: Sequence[Case], T: float) -> list[str]:
    head = ["case", "networks", "gain median [%]", "min [%]", "max [%]", "gains on",
            "J at 120 m (median)", "J free (median)", "mean height flown [m]",
            f"time at {ALTITUDE['min']:g} m"]  # fmt: skip
    md = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    for case in cs:
        gains = vals.gains(case, T)
        if not gains:
            continue
        g, h, low = (vals.spread(case, T, w) for w in ("gain", "height", "low"))
        fixed = spread(list(vals.objectives(case.fixed, T).values()))
        free = spread(list(vals.objectives(case.free, T).values()))
        wins = sum(x > GAIN_REL for x in gains.values())
        md.append("| " + " | ".join([
            case.label, str(len(gains)), f"{g.median:.2f}", f"{g.lo:.2f}", f"{g.hi:.2f}",
            f"{wins}/{len(gains)}", f"{fixed.median:.1f}", f"{free.median:.1f}",
            f"{h.median:.0f}", f"{low.median:.0%}",
        ]) + " |")  # fmt: skip
    return md


def _t_table(vals: _Values, cs: Sequence[Case], grid: Sequence[float]) -> list[str]:
    """Median gain [%] [min, max] of each case at each T."""
    md = ["| T [s] | " + " | ".join(c.label for c in cs) + " |", "|---" * (len(cs) + 1) + "|"]
    for T in grid:
        cells = []
        for c in cs:
            s = vals.spread(c, T, "gain")
            cells.append("-" if s.n == 0 else f"{s.median:.2f} [{s.lo:.2f}, {s.hi:.2f}]")
        md.append(f"| {T:g} | " + " | ".join(cells) + " |")
    return md


def _reading(vals: _Values, cs: Sequence[Case], grid: Sequence[float], T: float) -> list[str]:
    """Sentences generated from the numbers."""
    out = []
    at = [(c, vals.spread(c, T, "gain")) for c in cs]
    at = [(c, s) for c, s in at if s.n]
    if at:
        best = max(at, key=lambda p: p[1].median)
        least = min(at, key=lambda p: p[1].median)
        out.append(
            f"At T = {T:g} s the free altitude gains most with {best[0].label} (median "
            f"{best[1].median:.2f} %) and least with {least[0].label} ({least[1].median:.2f} %)."
        )
    below, total, worst = 0, 0, math.inf
    for c in cs:
        for t in grid:
            for g in vals.gains(c, t).values():
                total += 1
                worst = min(worst, g)
                below += g < -GAIN_REL
    if total:
        verdict = "never below it" if below == 0 else f"below it {below} times (a fault)"
        out.append(
            f"The free flight against the fixed 120 m on the same network, on {total} "
            f"(case, T, network) triples: {verdict} (least gain {100.0 * worst:+.3f} %)."
        )
    for c in cs:
        meds = [(t, vals.spread(c, t, "gain").median) for t in grid if vals.gains(c, t)]
        if len(meds) >= 2:
            trend = "rises" if meds[-1][1] > meds[0][1] else "falls"
            out.append(
                f"{c.label}: the median gain {trend} from {meds[0][1]:.2f} % at T = "
                f"{meds[0][0]:g} s to {meds[-1][1]:.2f} % at {meds[-1][0]:g} s; the median share "
                f"of time at the lowest level from {vals.spread(c, meds[0][0], 'low').median:.0%}"
                f" to {vals.spread(c, meds[-1][0], 'low').median:.0%}."
            )
    return out


def altitude_section(idx: _Index, study: Study, config: SweepConfig, out_dir: Path
                     ) -> tuple[list[str], list[Path]]:  # fmt: skip
    """The report's section of the study ``altitude``: its markdown lines and figure."""
    variants = study.run_variants(config.quick)
    cs = cases(variants)
    grid = study.t_grid(config.t_grid, config.quick)
    T = config.t_main
    vals = _Values(idx, study)
    alt = ", ".join(f"{k} = {v:g}" for k, v in ALTITUDE.items())
    md = [
        f"Per case (UAV -> UE link, backhaul) two flights of the same networks by the exact DP "
        f"(objective `{variants[0].objective}`, {study.main_n_mbs} MBSs, {config.n_ue} UEs): "
        f"at the fixed 120 m, and with the height a decision (`altitude`: {alt}). Gain: "
        "(J_free - J_120) / |J_120| on each network; heights: the free flight's, flown "
        "straight between its waypoints.",
        "",
    ]
    paths: list[Path] = []
    fig = gain_figure(vals, cs, grid)
    if fig is not None:
        p = out_dir / f"{study.name}_gain.png"
        save_figure_atomic(fig, p)
        _plt().close(fig)
        paths.append(p)
        md += [f"![gain of the free altitude against T]({p.name})", ""]
    md += [f"At T = {T:g} s, over the networks (gain: median, least, largest, and on how many "
           "it gains; heights: medians):", "", *_table(vals, cs, T), "",
           "Median gain [%] [min, max] against T:", "", *_t_table(vals, cs, grid), ""]  # fmt: skip
    reading = _reading(vals, cs, grid, T)
    if reading:
        md += ["Reading:", "", *(f"- {s}" for s in reading), ""]
    return md, paths


STUDY_SECTIONS["altitude"] = altitude_section
