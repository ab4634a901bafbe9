"""The reproduce figures and report, read from their Matplotlib objects and text: intervals
clipped to the quantity's range, a warning below five networks, titles clear of the panels,
legends outside the data that name each variant once."""

from __future__ import annotations

import math
import re

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pytest
from problems import synthetic_sweep

from trajopt.studies import definitions as defs
from trajopt.studies import report as rep

#: Capacities 0.05, 0.25, 0.45 on three networks: the raw t-interval of the capacity runs
#: below 0 and that of the outage (1 - capacity) above 1.
WIDE = {"cap": {"dp": 0.05, "bezier": 0.06}, "spread": 0.2}


def _figure(metric: str, networks: int = 3):
    res = synthetic_sweep(**WIDE, networks=networks)
    study = defs.get_study("bezier")
    idx = rep._Index(res.rows)
    fig = rep.metric_figure(idx, study, (80.0, 240.0), metric)
    fig.canvas.draw()
    return fig, res


def _band_ys(ax) -> np.ndarray:
    return np.concatenate([p.get_paths()[0].vertices[:, 1] for p in ax.collections])


def _overlap(a, b) -> bool:
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


def test_the_raw_intervals_leave_the_range() -> None:
    """The premise of the clipping tests: unclipped, the data's intervals run out of range."""
    caps = [0.05 + 0.2 * s for s in range(3)]
    raw = rep.mean_ci(caps)
    assert raw.lo < 0.0 and rep.mean_ci([1 - c for c in caps]).hi > 1.0
    clipped = raw.clip(0.0, math.inf)
    assert (clipped.n, clipped.mean, clipped.lo, clipped.hi) == (3, raw.mean, 0.0, raw.hi)
    undefined = rep.mean_ci([0.3])
    assert undefined.clip(0.0, 1.0) == undefined  # no interval at n = 1: none to clip


@pytest.mark.parametrize(("metric", "lo", "hi"), [("capacity", 0.0, math.inf), ("outage", 0, 1)])
def test_bands_and_axes_stay_in_the_quantitys_range(metric: str, lo: float, hi: float) -> None:
    fig, _ = _figure(metric)
    (ax,) = fig.axes
    ys = _band_ys(ax)
    assert ys.size and ys.min() >= lo and ys.max() <= hi
    assert ys.min() == lo or ys.max() == hi  # it was clipped, not merely in range
    bottom, top = ax.get_ylim()
    assert ax.get_yscale() == "linear" and bottom == lo and top <= hi
    plt.close(fig)


@pytest.mark.slow
def test_few_networks_are_flagged_in_the_figure_and_the_report(tmp_path) -> None:
    fig, res = _figure("capacity", networks=3)
    note = fig._supxlabel.get_text()
    assert "n = 3" in note and f"fewer than {rep.MIN_RELIABLE_N}" in note
    assert "clipped to the quantity's range [0, inf)" in note
    plt.close(fig)
    rep.write_report(res, tmp_path)
    text = (tmp_path / "report.md").read_text()
    assert text.count(rep.few_networks_note(3)) >= 3  # the run, and each metric's table
    # five networks: no warning anywhere
    fig, res = _figure("capacity", networks=rep.MIN_RELIABLE_N)
    assert "fewer than" not in fig._supxlabel.get_text()
    plt.close(fig)
    rep.write_report(res, tmp_path)
    assert "fewer than" not in (tmp_path / "report.md").read_text()


def test_report_tables_show_the_clipped_intervals(tmp_path) -> None:
    res = synthetic_sweep(**WIDE)
    rep.write_report(res, tmp_path)
    text = (tmp_path / "report.md").read_text()
    ci = rep.mean_ci([0.05 + 0.2 * s for s in range(3)])
    assert f"{ci.mean:.4f} [0.0000, {ci.hi:.4f}]" in text
    assert f"{ci.lo:.4f}" not in text.split("**Outage**")[0]  # no negative capacity bound
    outage = rep.mean_ci([1 - (0.05 + 0.2 * s) for s in range(3)])
    assert f"{outage.mean:.4f} [{outage.lo:.4f}, 1.0000]" in text


def test_title_clear_and_legend_outside_naming_each_variant_once() -> None:
    fig, _ = _figure("outage")
    (ax,) = fig.axes
    title = fig._suptitle.get_window_extent()
    assert not _overlap(title, ax.get_window_extent())
    assert not _overlap(title, ax.title.get_window_extent()) or not ax.get_title()
    (legend,) = fig.legends
    assert not _overlap(legend.get_window_extent(), ax.get_window_extent())
    labels = [t.get_text() for t in legend.get_texts()]
    assert labels == [v.label for v in defs.get_study("bezier").variants]
    assert not any(re.search(r"\([^)]*\)\s*\(", lab) for lab in labels)  # "X (DP) (dp)"
    plt.close(fig)


def test_panels_by_network_size_keep_their_titles_clear() -> None:
    """The schedulers study: one panel per network size, each titled, under the figure's
    title without touching it."""
    study = defs.get_study("schedulers")
    rows = []
    for n in study.n_mbs:
        for v in study.variants:
            for seed in range(2):
                rows.append({"study": study.name, "variant": v.name, "method": v.method,
                             "n_mbs": n, "T": 240.0, "seed": seed, "ok": True,
                             "capacity": 0.1 + 0.05 * seed, "outage": 0.3})  # fmt: skip
    fig = rep.metric_figure(rep._Index(rows), study, (240.0,), "capacity")
    fig.canvas.draw()
    title = fig._suptitle.get_window_extent()
    assert [ax.get_title() for ax in fig.axes] == [f"{n} MBSs" for n in study.n_mbs]
    for ax in fig.axes:
        assert not _overlap(title, ax.title.get_window_extent())
        assert not _overlap(title, ax.get_window_extent())
    assert "n = 2" in fig._supxlabel.get_text()
    plt.close(fig)


def test_the_trajectory_panel_marks_the_ends_and_keeps_its_legend_outside() -> None:
    res = synthetic_sweep(**WIDE)
    study = defs.get_study("bezier")
    line = np.linspace((0.0, 0.0), (1000.0, 1000.0), 31).tolist()
    rows = [{**r, "waypoints": line} for r in res.rows]
    fig, notes = rep.trajectory_figure(rep._Index(rows), study, res.config)
    fig.canvas.draw()
    ax = next(a for a in fig.axes if a.images)
    marks = {ln.get_label(): ln for ln in ax.get_lines()}
    assert marks["start"].get_marker() == "o" and marks["destination"].get_marker() == "*"
    legend = ax.get_legend()
    assert legend.get_window_extent().y1 <= ax.get_window_extent().y0
    labels = [t.get_text() for t in legend.get_texts()]
    assert [lab for lab in labels if lab in {v.label for v in study.variants}] == [
        v.label for v in study.variants
    ]
    assert len(notes) == len(study.variants)
    plt.close(fig)
