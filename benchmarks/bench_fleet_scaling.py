r"""How a fleet's solve time grows with the number of UAVs: each method against U = 1..5.

Run from the repository root::

    python benchmarks/bench_fleet_scaling.py [--repeat N] [--quick] [--json PATH]
        [--figure docs/fleet_scaling.png] [--methods dp,dp-coordinate,ipopt,sca,ocp]

The paper's network (``make_scenario(seed=0)``: 4 MBSs, 100 UEs), T = 240 s, objective
``pf``, the 13 x 13 grid, the separation 50 m, and the UAVs of the fleet-size study
(:func:`trajopt.studies.fleet.perimeter_fleet`: every UAV crosses the square through its
centre from a point of its edge, spread evenly). The methods, with the options of their
comparison rows:

* ``dp``: the exact DP, one UAV and the joint DP of two (it refuses three or more);
* ``dp-coordinate``: coordinate descent of single-UAV DPs (the heuristic of U >= 3);
* ``ipopt``: the fleet's joint NLP warm-started from the grid (``warm_start="dp"``: the
  joint DP for two UAVs, the heuristic beyond; the one-UAV NLP for one);
* ``sca``: the fleet's successive convexification from the same start;
* ``ocp``: the fleet's joint OCP (every UAV its double integrator, trapezoidal, h = 2 s)
  from the same start, for U = 1..3 (about 0.08 s of CPU per IPOPT iteration at U = 2,
  its fleet Hessian evaluated in CasADi's virtual machine; five UAVs took 529 s of CPU even
  at h = 4 s, docs/ocp.md).

What is timed: one ``trajopt.solve`` call, whole (the grid start inside the NLP and the SCA
included, and the exact evaluation and the fleet's verdicts), and the cold call's CPU time
beside it (the machine is shared: the CPU time is the number load stretches least). The
first call of each (method, U) in this process is **cold**: it builds the method's stage
functions for that structure (the fleet's surrogate, its derivatives and the solver, cached
per scenario and horizon); then ``--repeat`` **warm** calls (harness.timed, GC off) find them
built. The fitted exponent of each method is the least-squares slope of ``log t`` on ``log U``
over the points it ran (warm medians; the cold ones, and the cold CPU times, beside them).
Honesty checks (asserted): every result keeps the separation as flown, and the NLP, the SCA
and the OCP never end below the grid start they began from. It asserts nothing about time.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import harness

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

T_MISSION = 240.0
OBJECTIVE = "pf"
SIZES = (1, 2, 3, 4, 5)
QUICK_SIZES = (1, 2, 3)
#: The methods measured: (registry name, options of its comparison row, the most UAVs).
METHODS: dict[str, tuple[str, dict[str, Any], int]] = {
    "dp": ("dp", {}, 2),
    "dp-coordinate": ("dp-coordinate", {}, max(SIZES)),
    "ipopt": ("ipopt", {"warm_start": "dp"}, max(SIZES)),
    "sca": ("sca", {"warm_start": "dp", "model": "second"}, max(SIZES)),
    "ocp": ("ocp", {"transcription": "trapezoidal"}, 3),
}
#: Relative rounding below which a continuous result equals its start.
SAME_REL = 1e-9


def scenario(n_uav: int) -> Any:
    """The paper's network with the study's ``n_uav`` UAVs."""
    import trajopt
    from trajopt.studies.fleet import perimeter_fleet

    uavs = perimeter_fleet(n_uav)
    if n_uav == 1:
        return trajopt.make_scenario(0, start=uavs[0]["start"], destination=uavs[0]["destination"])
    return trajopt.make_scenario(0, uavs=uavs)


def check(res: Any, method: str, n_uav: int) -> dict[str, Any]:
    """The honesty checks of one result; its numbers."""
    assert res.waypoints is not None, (method, n_uav, res.status, res.message)
    sep = res.stats.get("separation")
    if n_uav > 1:
        assert sep is not None and sep["satisfied"], (method, n_uav, sep)
    start = res.stats.get("start_objective")
    if METHODS[method][0] in ("ipopt", "sca", "ocp") and start is not None:
        assert res.objective >= start - SAME_REL * abs(start), (method, n_uav, res.objective)
    return {
        "status": str(res.status),
        "objective": float(res.objective),
        "start_objective": None if start is None else float(start),
        "least_separation_m": None if sep is None else float(sep["min_distance_m"]),
        "iterations": res.iterations,
        "solve_time_s": float(res.solve_time),
        "build_time_s": float(res.build_time),
    }


def measure(method: str, n_uav: int, repeat: int) -> dict[str, Any]:
    """Cold and warm times of one (method, U)."""
    import trajopt

    name, options, _ = METHODS[method]
    sc = scenario(n_uav)

    def call() -> Any:
        return trajopt.solve(sc, name, OBJECTIVE, T_MISSION, **options)

    cpu = time.process_time()
    cold_s, res = harness.sample(call)
    cold_cpu_s = time.process_time() - cpu
    numbers = check(res, method, n_uav)
    warm = harness.timed(call, repeat, warmup=0)
    return {"method": method, "uavs": n_uav, "cold_s": cold_s, "cold_cpu_s": cold_cpu_s,
            "warm": warm, **numbers}  # fmt: skip


def exponents(rows: list[dict[str, Any]]) -> dict[str, dict[str, float | None]]:
    """The fitted warm and cold exponents of every method."""
    out = {}
    for m in dict.fromkeys(r["method"] for r in rows):
        pts = [r for r in rows if r["method"] == m]
        us = [float(r["uavs"]) for r in pts]
        out[m] = {
            "warm": harness.fit_exponent(us, [r["warm"].median for r in pts]),
            "cold": harness.fit_exponent(us, [r["cold_s"] for r in pts]),
            "cold_cpu": harness.fit_exponent(us, [r["cold_cpu_s"] for r in pts]),
        }
    return out


def figure(rows: list[dict[str, Any]], fits: dict[str, dict[str, float | None]], path: Path
           ) -> None:  # fmt: skip
    """Warm median (solid) and cold (dashed) time against U, log-log, one colour per
    method, the fitted exponent in the legend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    fig, ax = plt.subplots(figsize=(9.6, 4.8), layout="constrained")
    colours = dict(zip(METHODS, plt.get_cmap("tab10").colors, strict=False))
    for m, fit in fits.items():
        pts = [r for r in rows if r["method"] == m]
        us = [r["uavs"] for r in pts]
        w, c = fit["warm"], fit["cold"]
        warm = f"{m}, warm" + ("" if w is None else f" (slope {w:.2f})")
        cold = f"{m}, cold" + ("" if c is None else f" (slope {c:.2f})")
        ax.plot(us, [r["warm"].median for r in pts], "o-", color=colours[m], lw=1.8, ms=5,
                label=warm)  # fmt: skip
        ax.plot(us, [r["cold_s"] for r in pts], "s--", color=colours[m], lw=1.0, ms=4,
                alpha=0.6, label=cold)  # fmt: skip
    ax.set_xscale("log")
    ax.set_yscale("log")
    sizes = sorted({r["uavs"] for r in rows})
    ax.set_xticks(sizes)
    ax.xaxis.set_major_formatter(ScalarFormatter())
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.grid(True, which="both", alpha=0.3)
    ax.set_xlabel("UAVs U")
    ax.set_ylabel("time of one trajopt.solve [s]")
    ax.set_title(
        f"Solve time against the fleet size (paper network, {OBJECTIVE}, T = {T_MISSION:g} s; "
        "log-log)",
        fontsize=10,
    )
    fig.legend(loc="outside right upper", fontsize=8, frameon=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        parents=[harness.common_parser("warm calls per point (default 3; --quick 1)")],
    )
    parser.add_argument("--methods", default=",".join(METHODS), help="comma-separated methods")
    parser.add_argument("--figure", type=Path, default=None, help="write the log-log figure")
    args = parser.parse_args(argv)
    methods = [m for m in args.methods.split(",") if m]
    bad = [m for m in methods if m not in METHODS]
    if bad:
        parser.error(f"unknown {bad}; valid: {', '.join(METHODS)}")
    repeat = args.repeat or (1 if args.quick else 3)
    print(harness.environment_line())
    rows = []
    for n_uav in QUICK_SIZES if args.quick else SIZES:
        for m in methods:
            if n_uav > METHODS[m][2]:
                continue
            row = measure(m, n_uav, repeat)
            rows.append(row)
            print(
                f"  U = {n_uav}  {m:<14} cold {harness.fmt_time(row['cold_s']):>10} "
                f"(CPU {harness.fmt_time(row['cold_cpu_s'])})  warm "
                f"{harness.fmt_stats(row['warm'])}  J = {row['objective']:.4f}  {row['status']}, "
                f"{row['iterations']} iterations",
                flush=True,
            )
    fits = exponents(rows)
    print()
    print(f"{'method':<15}{'warm exponent':>15}{'cold exponent':>15}{'cold CPU exponent':>19}")
    for m, f in fits.items():
        cells = ["-" if v is None else f"{v:.2f}" for v in (f["warm"], f["cold"], f["cold_cpu"])]
        print(f"{m:<15}{cells[0]:>15}{cells[1]:>15}{cells[2]:>19}")
    if args.figure is not None:
        figure(rows, fits, args.figure)
        print(f"wrote {args.figure}")
    harness.write_json(
        args.json,
        {"environment": harness.environment(), "rows": rows, "exponents": fits},
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
