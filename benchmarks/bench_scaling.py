"""How each method's cost grows: time and peak memory against the UEs, the grid cells and the
steps, and the fitted log-log exponent of each.

Three axes, each on the paper's square kilometre with its other sizes at the paper's values
(4 MBSs, 100 UEs, the 100 m grid, N = 30 steps of 8 s):

* ``ues``: K = 100 -> 10,000 UEs (seeded fixed layouts);
* ``cells``: the DP grid from 100 m to 10 m (169 -> 14,641 nodes; the smooth methods start
  from the DP on it, ``grid_spacing``);
* ``steps``: N = 30 -> 300 (T = 8 N s).

Every point runs in a fresh interpreter (:func:`harness.run_function`): the scenario and its
channel are built and the method's backends imported (one solve of a tiny network) before
the post-import mark, then one ``trajopt.solve`` is timed and the peak resident set read
(``VmHWM``); ``evaluation`` times ``trajopt.evaluate`` of the DP's trajectory. The memory
reported is the peak above the mark. A point the request's estimate refuses (above
``--max-seconds`` or the memory limit) is reported as refused with the estimate, and the
axis is not continued past it for that method. The exponent of an axis is the slope of the
least-squares line through ``(log size, log cost)`` of the points that ran (``--repeat N``:
each point the median of N fresh interpreters; time of at least
:data:`MIN_FIT_S`; memory above the mark of at least :data:`MIN_FIT_BYTES`). The goal is an
exponent of at most 1.1 in the UEs for every method. It prints the table, writes the JSON
(``--json``) and the log-log figure (``--figure``); it asserts nothing about time.

    python benchmarks/bench_scaling.py [--quick] [--methods dp,ipopt] [--axes ues,steps]
        [--repeat 3] [--json out.json] [--figure scaling.png]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time
from pathlib import Path
from typing import Any

import harness

#: The methods measured, with the options of their comparison rows.
METHODS: dict[str, tuple[str, dict[str, Any]]] = {
    "dp": ("dp", {}),
    "evaluation": ("evaluate", {}),
    "ipopt": ("ipopt", {"warm_start": "dp"}),
    "ocp": ("ocp", {"transcription": "trapezoidal"}),
    "sca": ("sca", {"warm_start": "dp", "model": "second"}),
    "mip": ("mip", {"time_limit": 300.0}),
}
#: Axes a method's cost does not depend on (the evaluation reads no grid).
SKIP: dict[str, tuple[str, ...]] = {"evaluation": ("cells",)}
#: The sizes of each axis, and the ``--quick`` ones.
AXES: dict[str, tuple[str, tuple[float, ...]]] = {
    "ues": ("UEs K", (100, 300, 1000, 3000, 10_000)),
    "cells": ("grid nodes G (spacing 100 -> 10 m)", (100.0, 50.0, 25.0, 20.0, 10.0)),
    "steps": ("steps N", (30, 60, 120, 300)),
}
QUICK: dict[str, tuple[float, ...]] = {
    "ues": (100, 1000),
    "cells": (100.0, 50.0),
    "steps": (30, 60),
}
#: The least time and memory a point must take to enter the fit (below, fixed costs
#: dominate and the slope says nothing of growth).
MIN_FIT_S = 0.02
MIN_FIT_BYTES = 4 * harness.MIB
#: The exponent in the UEs the issue asks of every method.
TARGET_UE_EXPONENT = 1.1
#: The time limit of one request's estimate in the children [s]: beyond, a point is refused.
MAX_SECONDS = 1800.0


def _problem(axis: str, size: float) -> tuple[Any, float]:
    """The scenario and T of one point."""
    import trajopt

    if axis == "ues":
        return trajopt.make_scenario(0, n_ue=int(size)), 240.0
    if axis == "cells":  # the scenario's grid: the DP's, and the smooth methods' start
        return trajopt.make_scenario(0, grid_spacing=float(size)), 240.0
    return trajopt.make_scenario(0), 8.0 * float(size)


def _nodes(axis: str, size: float) -> float:
    """The size plotted: K, G or N."""
    if axis == "cells":
        return float((math.floor(1200.0 / size + 1e-9) + 1) ** 2)
    return float(size)


def measure_point(probe: Any, method: str, axis: str, size: float) -> dict[str, Any]:
    """One point in a fresh interpreter (:func:`harness.run_function`): set up, mark, time."""
    import os

    os.environ["TRAJOPT_MAX_SECONDS"] = str(MAX_SECONDS)
    import numpy as np

    import trajopt
    from trajopt.model.channel import channel_for
    from trajopt.util.limits import TrajoptError, check_request

    name, options = METHODS[method]
    sc, T = _problem(axis, size)
    try:  # the evaluation's request is the DP's (it is part of every request)
        est = check_request(sc, T, "dp" if name == "evaluate" else name, options, objective="pf")
    except TrajoptError as exc:
        return {"refused": str(exc)}
    channel_for(sc)
    if name == "evaluate":
        # the straight line: every waypoint and sample distinct, none computed once for two
        wp = np.linspace(sc.start, sc.destination, sc.steps(T) + 1)
        trajopt.evaluate(trajopt.make_scenario(1, n_ue=5), wp[:2], T=8.0)  # first calls
    else:
        tiny = trajopt.make_scenario(1, n_ue=5)
        trajopt.solve(tiny, name, T=240.0, **METHODS[method][1])  # imports, first builds
    probe.mark()
    t0 = time.perf_counter()
    if name == "evaluate":
        trajopt.evaluate(sc, wp, "pf", T=T)
        status, iterations = "ok", None
    else:
        res = trajopt.solve(sc, name, T=T, **options)
        status, iterations = str(res.status), res.iterations
    seconds = time.perf_counter() - t0
    probe.peak()
    return {
        "seconds": seconds,
        "status": status,
        "iterations": iterations,
        "estimate_s": est.seconds,
        "estimate_bytes": est.total_bytes,
    }


def run_axis(
    method: str, axis: str, sizes: tuple[float, ...], repeat: int = 1
) -> list[dict[str, Any]]:
    """Every point of one axis for one method, until one is refused: ``repeat`` fresh
    interpreters a point, its time and memory their medians."""
    rows = []
    for size in sizes:
        runs = [
            harness.run_function(__file__, "measure_point", method, axis, size)
            for _ in range(repeat)
        ]
        row = {"method": method, "axis": axis, "size": size, "x": _nodes(axis, size)}
        row |= runs[0].extra
        if "refused" not in row:
            row["seconds"] = statistics.median(r.extra["seconds"] for r in runs)
            row["memory_bytes"] = statistics.median(
                max(0.0, float(r.peak_bytes - r.mark_bytes)) for r in runs
            )
            row["peak_bytes"] = statistics.median(float(r.peak_bytes) for r in runs)
            row["runs"] = repeat
        rows.append(row)
        shown = (
            f"refused ({row['refused'][:90]}...)"
            if "refused" in row
            else f"{harness.fmt_time(row['seconds']):>10} "
            f"{harness.fmt_mib(row['memory_bytes']):>12}  {row['status']}, it {row['iterations']}"
        )
        print(f"  {method:<11}{axis:<6}{size:>8g}  {shown}", flush=True)
        if "refused" in row:
            break
    return rows


def exponents(rows: list[dict[str, Any]]) -> dict[tuple[str, str], dict[str, float | None]]:
    """The fitted time and memory exponents of every (method, axis)."""
    out: dict[tuple[str, str], dict[str, float | None]] = {}
    for key in sorted({(r["method"], r["axis"]) for r in rows}):
        ran = [r for r in rows if (r["method"], r["axis"]) == key and "seconds" in r]
        t = [(r["x"], r["seconds"]) for r in ran if r["seconds"] >= MIN_FIT_S]
        m = [(r["x"], r["memory_bytes"]) for r in ran if r["memory_bytes"] >= MIN_FIT_BYTES]
        out[key] = {
            "time": harness.fit_exponent([a for a, _ in t], [b for _, b in t]),
            "memory": harness.fit_exponent([a for a, _ in m], [b for _, b in m]),
        }
    return out


def table(fits: dict[tuple[str, str], dict[str, float | None]], axes: list[str]) -> str:
    """One line per method: its time (memory) exponent on each axis."""

    def cell(v: float | None) -> str:
        return "   -" if v is None else f"{v:4.2f}"

    methods = sorted({m for m, _ in fits}, key=list(METHODS).index)
    head = f"{'method':<12}" + "".join(f"{a + ' time (memory)':>22}" for a in axes)
    lines = [head]
    for m in methods:
        parts = []
        for a in axes:
            f = fits.get((m, a))
            parts.append(f"{'':>8}{cell(f and f['time'])} ({cell(f and f['memory'])})" if f
                         else f"{'':>18}-")  # fmt: skip
        lines.append(f"{m:<12}" + "".join(f"{p:>22}" for p in parts))
    return "\n".join(lines)


def figure(rows: list[dict[str, Any]], axes: list[str], path: Path) -> None:
    """Time (top) and memory above the mark (bottom) against each axis, log-log, one line
    per method, with a slope-1 guide."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    methods = [m for m in METHODS if any(r["method"] == m for r in rows)]
    colours = dict(zip(methods, plt.get_cmap("tab10").colors, strict=False))
    fig, grid = plt.subplots(2, len(axes), figsize=(4.6 * len(axes), 7.4), squeeze=False)
    for j, axis in enumerate(axes):
        for i, (key, label, floor) in enumerate(
            (("seconds", "time [s]", MIN_FIT_S), ("memory_bytes", "memory above import [MiB]",
                                                   MIN_FIT_BYTES))):  # fmt: skip
            ax = grid[i][j]
            for m in methods:
                pts = [(r["x"], r[key]) for r in rows if r["method"] == m
                       and r["axis"] == axis and r.get(key, 0) > 0]  # fmt: skip
                if not pts:
                    continue
                xs, ys = zip(*pts, strict=True)
                if key == "memory_bytes":
                    ys = tuple(y / harness.MIB for y in ys)
                ax.plot(xs, ys, "o-", color=colours[m], lw=1.6, ms=4)
            xs_all = sorted({r["x"] for r in rows if r["axis"] == axis})
            if len(xs_all) > 1:
                ref = floor / (harness.MIB if key == "memory_bytes" else 1.0)
                ax.plot([xs_all[0], xs_all[-1]], [ref, ref * xs_all[-1] / xs_all[0]], "k:",
                        lw=1)  # fmt: skip
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xticks(xs_all)  # the sizes measured, written out
            ax.xaxis.set_major_formatter(ScalarFormatter())
            ax.xaxis.set_minor_formatter(NullFormatter())
            ax.tick_params(axis="x", labelsize=8, labelrotation=30)
            ax.grid(True, which="both", alpha=0.3)
            ax.set_xlabel(AXES[axis][0])
            ax.set_ylabel(label)
            if i == 0:
                ax.set_title(f"against {AXES[axis][0].split(' (')[0]}")
    handles = [Line2D([], [], color=colours[m], marker="o", ms=4, lw=1.6) for m in methods]
    handles.append(Line2D([], [], color="k", ls=":", lw=1))
    fig.legend(handles, [*methods, "slope 1"], loc="lower center", ncol=len(handles),
               fontsize=9, frameon=False)  # fmt: skip
    fig.suptitle("Cost of each method on the paper's square (log-log; a point refused by its "
                 "estimate is not drawn)", fontsize=11)  # fmt: skip
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n")[0],
        parents=[harness.common_parser("fresh interpreters a point (default 1)")],
    )
    parser.add_argument("--methods", default=",".join(METHODS), help="comma-separated methods")
    parser.add_argument("--axes", default=",".join(AXES), help="comma-separated axes")
    parser.add_argument("--figure", type=Path, default=None, help="write the log-log figure")
    parser.add_argument(
        "--sizes", default=None, help="comma-separated sizes of the axis (default: its own)"
    )
    parser.add_argument(
        "--load",
        type=Path,
        nargs="+",
        default=None,
        metavar="JSON",
        help="instead of measuring, the rows of earlier --json outputs (e.g. one per axis, "
        "run at once on several cores), for one table and one figure",
    )
    args = parser.parse_args(argv)
    methods = [m for m in args.methods.split(",") if m]
    axes = [a for a in args.axes.split(",") if a]
    for name, known in ((methods, METHODS), (axes, AXES)):
        bad = [x for x in name if x not in known]
        if bad:
            parser.error(f"unknown {bad}; valid: {', '.join(known)}")
    print(harness.environment_line())
    rows: list[dict[str, Any]] = []
    if args.load:
        for path in args.load:
            rows += json.loads(path.read_text())["rows"]
        rows = [r for r in rows if r["method"] in methods and r["axis"] in axes]
        axes = [a for a in axes if any(r["axis"] == a for r in rows)]
    for axis in [] if args.load else axes:
        sizes = QUICK[axis] if args.quick else AXES[axis][1]
        if args.sizes:
            sizes = tuple(float(x) for x in args.sizes.split(","))
        for method in methods:
            if axis in SKIP.get(method, ()):
                continue
            rows += run_axis(method, axis, sizes, args.repeat or 1)
    fits = exponents(rows)
    print()
    print(table(fits, axes))
    worst = [f["time"] for (m, a), f in fits.items() if a == "ues" and f["time"] is not None]
    if worst:
        ok = max(worst) <= TARGET_UE_EXPONENT
        print(f"\nUE exponent of time at most {TARGET_UE_EXPONENT}: {'met' if ok else 'NOT met'} "
              f"(largest {max(worst):.2f})")  # fmt: skip
    if args.figure is not None:
        figure(rows, axes, args.figure)
        print(f"wrote {args.figure}")
    harness.write_json(
        args.json,
        {"environment": harness.environment(), "rows": rows,
         "exponents": [{"method": m, "axis": a, **f} for (m, a), f in fits.items()]},
    )  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
