"""Benchmark of the MIP formulation against a naive CVXPY transcription.

Run::

    python benchmarks/bench_mip.py            # full run
    python benchmarks/bench_mip.py --quick    # fewer repeats (3, naive 1)
    python benchmarks/bench_mip.py --repeat 5 --naive-repeat 2
    python benchmarks/bench_mip.py --json out.json
    python benchmarks/bench_mip.py --extras   # also side constraints and long-term PF
    python benchmarks/bench_mip.py --direct-ab --networks 10   # the direct HiGHS path, on/off

Cases (paper scenario: ``make_scenario(0)``, 4 MBSs, 100 UEs, 169 nodes, T = 240 s, N = 30):

* **cold**: ``trajopt.solve(sc, "mip", objective)`` with the formulation cache cleared
  first, so each call lays the grid, computes the rates, prunes the graph, builds the
  CVXPY problems, runs the DP for the MIP start, compiles, solves the LP relaxation and
  the MIP (HiGHS), and evaluates the path exactly: the whole build + solve.
* **cold, MIP only**: the same with ``relaxation=False`` (no LP relaxation report).
* **cached**: the same call again, re-using the built problem (new parameter values only).
* **naive baseline**, same run, same inputs: boolean arcs of every move that stays on the
  grid (no pruning), one CVXPY ``Variable`` and one flow-conservation constraint per step
  built in a Python loop, the raw rewards as objective, HiGHS with CVXPY's defaults;
  built from scratch at every call. Its optimum is checked against the DP.
* **memory**: peak resident set size (``VmHWM``) of a child process
  (``harness.run_snippet``) solving N = 60 (T = 480 s), and its mark after the imports
  and the scenario.

With ``--direct-ab`` only (no other case): **direct on/off**, the cached re-solve of the
paper scenario and ``--networks`` seeded networks (``make_scenario(seed=s)``, one
formulation for all: new parameter values only) with HiGHS straight from CVXPY's compiled
programme and through CVXPY's ``problem.solve``, interleaved (``harness.interleaved``,
``--repeat`` rounds a network); reported as the per-round ratio on/off (median, quartiles,
range) and whether both gave the same statuses and objectives.

Each is timed with ``harness.timed`` (no warm-up run, Python's GC off during each run;
one untimed solve first loads the solvers): medians of ``--repeat`` runs.

Targets: cold build + solve <= 1 s median for each of pf, sum, p5; <= 0.1x the
naive baseline; peak memory < 2 GiB at N = 60. The script prints medians, ratios and
whether each target is met; it asserts nothing about time.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import cvxpy as cp
import harness
import numpy as np
import scipy.sparse as sp
from harness import GIB, Comparison

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import trajopt
from trajopt.formulations.grid import Grid
from trajopt.formulations.mip import formulation_for
from trajopt.model.channel import channel_for
from trajopt.problem.objectives import OBJECTIVES

T = 240.0
OBJECTIVES_BENCH = ("pf", "sum", "p5")
TARGET_S = 1.0
TARGET_RATIO = 0.1
TARGET_MEM_GIB = 2.0


def naive_solve(sc: trajopt.Scenario, objective: str, T: float) -> tuple[float, str]:
    """The naive transcription: per-step boolean arc variables, a Python loop of constraints.

    Returns the solver's optimum and CVXPY's status.
    """
    ch = channel_for(sc)
    grid = Grid.from_scenario(sc)
    n = sc.steps(T)
    rewards = OBJECTIVES[objective](ch.rates(grid.nodes))
    g_n = grid.n_nodes
    nb = grid.neighbours
    gg, aa = np.nonzero(nb < g_n)  # every move that stays on the grid
    m = gg.size
    cols = np.arange(m)
    out_of = sp.csr_matrix((np.ones(m), (gg, cols)), shape=(g_n, m))
    into = sp.csr_matrix((np.ones(m), (nb[gg, aa], cols)), shape=(g_n, m))
    start = np.zeros(g_n)
    start[grid.index_of(sc.start)] = 1.0
    dest = np.zeros(g_n)
    dest[grid.index_of(sc.destination)] = 1.0
    xs = [cp.Variable(m, boolean=True) for _ in range(n)]
    cons = []
    for i in range(n):  # one flow-conservation constraint per step
        cons.append(out_of @ xs[i] == (start if i == 0 else into @ xs[i - 1]))
    cons.append(into @ xs[-1] == dest)
    w = rewards[gg]
    prob = cp.Problem(cp.Maximize(sum(w @ x for x in xs)), cons)
    prob.solve(solver="HIGHS")
    return float(prob.value), str(prob.status)


#: The memory child (``harness.run_snippet``): the post-import mark after ``trajopt`` and
#: the scenario, the peak at the end (after the MIP and the DP it is checked against).
_MEM_CHILD = """
import tracemalloc
import trajopt
sc = trajopt.make_scenario(0)
probe.mark()
tracemalloc.start()
res = trajopt.solve(sc, "mip", "pf", {T!r})
traced = tracemalloc.get_traced_memory()[1]
tracemalloc.stop()
rss1 = probe.rss_bytes()
dp = trajopt.solve(sc, "dp", "pf", {T!r})
probe.extra.update(
    rss_after_bytes=rss1, tracemalloc_peak_b=traced, status=str(res.status),
    rel_err_vs_dp=abs(res.objective - dp.objective) / abs(dp.objective),
    n_arcs=res.stats["n_arcs"], solve_s=res.solve_time, build_s=res.build_time,
)
"""


def memory_case(T_mem: float) -> dict[str, Any]:
    """Peak RSS (``VmHWM``) of a fresh child process solving the MIP with duration ``T_mem``."""
    m = harness.run_snippet(_MEM_CHILD.format(T=T_mem))
    extra = dict(m.extra)
    rss_after = extra.pop("rss_after_bytes")
    return {
        "peak_kib": m.peak_bytes // 1024,
        "after_import_kib": m.mark_bytes // 1024,
        "rss_before_kib": None if m.rss_mark_bytes is None else m.rss_mark_bytes // 1024,
        "rss_after_kib": None if rss_after is None else rss_after // 1024,
    } | extra


def extras(sc: trajopt.Scenario) -> dict[str, Any]:
    """Side constraints and the long-term PF objective at paper scale (informational)."""
    dp = trajopt.solve(sc, "dp", "pf", T)
    c = dp.evaluation.per_ue_capacity
    worst = [int(k) for k in np.argsort(c)[:3]]
    cases = {
        "no_fly 3 cells": {"no_fly": [[500.0, 500.0], [600.0, 600.0], [400.0, 400.0]]},
        "max_hover_steps 2": {"max_hover_steps": 2},
        "max_path_length 1600 m": {"max_path_length": 1600.0},
        "min_rate 1.3x on 3 worst UEs": {"min_rate": {k: 1.3 * float(c[k]) for k in worst}},
        "pf_longterm (24 tangents)": {"longterm": "pf_longterm"},
    }
    out = {}
    for name, opts in cases.items():
        t0 = time.perf_counter()
        res = trajopt.solve(sc, "mip", "pf", T, time_limit=60.0, **opts)
        st = res.stats
        row = {
            "wall_s": time.perf_counter() - t0,
            "status": str(res.status),
            "objective": res.objective,
            "loss_vs_dp_rel": None
            if res.objective is None
            else (dp.objective - res.objective) / abs(dp.objective),
            "mip_gap": st.get("mip_gap"),
            "lp_relaxation_integral": st.get("lp_relaxation_integral"),
            "warm_start": st.get("warm_start"),
        }
        if "longterm" in opts:
            row |= {
                k: st.get(k)
                for k in (
                    "longterm_exact",
                    "longterm_milp_value",
                    "longterm_upper_bound",
                    "longterm_approx_gap",
                    "longterm_certified_gap",
                    "dp_longterm_exact",
                    "longterm_gain_over_dp",
                )
            }
        out[name] = row
        print(
            f"  {name:32s} {row['status']:12s} {row['wall_s']:7.2f} s  "
            + ", ".join(
                f"{k}={v:.6g}" if isinstance(v, float) else f"{k}={v}"
                for k, v in row.items()
                if k not in ("wall_s", "status")
            )
        )
    return out


def direct_ab(objectives: tuple[str, ...], n_networks: int, rounds: int) -> dict[str, Any]:
    """The cached MIP re-solve with the direct HiGHS path on and off, interleaved.

    Per objective, on the paper scenario and ``n_networks`` seeded ones: one untimed solve
    (the formulation's build and CVXPY's first solve), then ``rounds`` rounds of both
    variants (:func:`harness.interleaved`). Returns the samples, the per-round ratios
    and whether statuses and objectives agreed.
    """
    from trajopt.solvers import cvxpy_compiled

    def variant(sc: trajopt.Scenario, obj: str, on: bool) -> Any:
        def run() -> trajopt.Result:
            saved = cvxpy_compiled.ENABLED
            cvxpy_compiled.ENABLED = on
            try:
                return trajopt.solve(sc, "mip", obj, T)
            finally:
                cvxpy_compiled.ENABLED = saved

        return run

    out: dict[str, Any] = {}
    for obj in objectives:
        on_s: list[float] = []
        off_s: list[float] = []
        agree = True
        for seed in range(n_networks + 1):
            sc = trajopt.make_scenario(seed=seed)
            trajopt.solve(sc, "mip", obj, T)  # build, CVXPY's first solve, the direct object
            m = harness.interleaved(
                {"on": variant(sc, obj, True), "off": variant(sc, obj, False)}, rounds, warmup=1
            )
            on_s += m["on"].samples
            off_s += m["off"].samples
            a, b = m["on"].result, m["off"].result
            agree &= (a.status, a.objective) == (b.status, b.objective)
        on, off = harness.Measurement.of(on_s), harness.Measurement.of(off_s)
        ratio = harness.paired_ratios(on, off)
        out[obj] = {"on": on, "off": off, "ratio_on_over_off": ratio, "same_results": agree}
        print(
            f"  {obj:4s} on {harness.fmt_time(on.median)}, off {harness.fmt_time(off.median)};"
            f" on/off {harness.fmt_spread(ratio)}; same statuses and objectives: {agree}",
            flush=True,
        )
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        parents=[harness.common_parser("timed runs of each MIP call (7; --quick 3)")],
    )
    ap.add_argument(
        "--naive-repeat", type=harness.positive_int, default=None,
        help="timed runs of the naive baseline (3; --quick 1)",
    )  # fmt: skip
    ap.add_argument("--extras", action="store_true", help="side constraints, long-term PF")
    ap.add_argument(
        "--direct-ab", action="store_true",
        help="only the cached re-solve, the direct HiGHS path on against off (interleaved)",
    )  # fmt: skip
    ap.add_argument("--networks", type=harness.positive_int, default=10,
                    help="with --direct-ab: seeded networks besides the paper's (10)")  # fmt: skip
    args = ap.parse_args(argv)
    if args.direct_ab:
        rounds = args.repeat or (2 if args.quick else 5)
        print(harness.environment_line())
        print(f"direct HiGHS path on/off, cached re-solve, paper + {args.networks} networks, "
              f"{rounds} interleaved rounds each:")  # fmt: skip
        ab = direct_ab(OBJECTIVES_BENCH, args.networks, rounds)
        harness.write_json(args.json, {"environment": harness.environment(), "direct_ab": ab})
        return
    reps = args.repeat or (3 if args.quick else 7)
    naive_reps = args.naive_repeat or (1 if args.quick else 3)
    sc = trajopt.make_scenario(0)
    trajopt.solve(sc, "mip", "pf", T)  # warm-up: imports, HiGHS load, channel cache
    report: dict[str, Any] = {"repeats": reps, "naive_repeats": naive_reps, "cases": {}}
    print(f"paper scenario: 169 nodes, N = {sc.steps(T)}, K = {sc.n_ue}; medians of {reps}")
    print(
        f"{'obj':4s} {'cold':>8s} {'MIP only':>9s} {'cached':>8s} {'naive':>8s} "
        f"{'ratio':>7s}  arcs   rel.err vs DP (mip, naive)"
    )
    comparisons = []
    for obj in OBJECTIVES_BENCH:
        dp = trajopt.solve(sc, "dp", obj, T)

        def cold(obj: str = obj, **kw: Any) -> trajopt.Result:
            formulation_for.cache_clear()
            return trajopt.solve(sc, "mip", obj, T, **kw)

        t_cold = harness.timed(cold, reps, warmup=0)
        res = t_cold.result
        t_mip = harness.timed(lambda obj=obj: cold(obj, relaxation=False), reps, warmup=0)
        t_cached = harness.timed(lambda obj=obj: trajopt.solve(sc, "mip", obj, T), reps, warmup=0)
        t_naive = harness.timed(lambda obj=obj: naive_solve(sc, obj, T), naive_reps, warmup=0)
        naive_value, naive_status = t_naive.result
        err = abs(res.objective - dp.objective) / abs(dp.objective)
        err_naive = abs(naive_value - dp.objective) / abs(dp.objective)
        vs_naive = Comparison(f"{obj} cold", t_cold, t_naive)
        mip_vs_naive = Comparison(f"{obj} cold, MIP only", t_mip, t_naive)
        comparisons += [vs_naive, mip_vs_naive]
        report["cases"][obj] = {
            "cold_s": t_cold.median,
            "cold_all_s": list(t_cold.samples),
            "cold_mip_only_s": t_mip.median,
            "cached_s": t_cached.median,
            "naive_s": t_naive.median,
            "naive_all_s": list(t_naive.samples),
            "naive_status": naive_status,
            "ratio_cold_over_naive": vs_naive.ratio,
            "ratio_mip_only_over_naive": mip_vs_naive.ratio,
            "rel_err_vs_dp": err,
            "naive_rel_err_vs_dp": err_naive,
            "n_arcs": res.stats["n_arcs"],
            "n_arcs_unpruned": res.stats["n_arcs_unpruned"],
            "lp_time_s": res.stats["lp_relaxation_time_s"],
            "mip_time_s": res.stats["mip_time_s"],
        }
        print(
            f"{obj:4s} {t_cold.median:8.3f} {t_mip.median:9.3f} {t_cached.median:8.3f} "
            f"{t_naive.median:8.3f} {vs_naive.ratio:7.3f}  {res.stats['n_arcs']}  "
            f"{err:.1e}, {err_naive:.1e}"
        )
    print("ratios to the naive baseline (medians):")
    for c in comparisons:
        print(f"  {c.line()}")
    mem = memory_case(2 * T)
    report["memory_N60"] = mem
    gib = mem["peak_kib"] * 1024 / GIB
    print(
        f"memory, N = 60: peak RSS {harness.fmt_gib(mem['peak_kib'] * 1024)} (after imports "
        f"{harness.fmt_gib(mem['after_import_kib'] * 1024)}; RSS "
        f"{mem['rss_before_kib'] / 1024:.0f} -> "
        f"{harness.fmt_mib(mem['rss_after_kib'] * 1024, digits=0)} over the solve, Python "
        f"allocations peak {harness.fmt_mib(mem['tracemalloc_peak_b'], digits=0)}), "
        f"{mem['n_arcs']} arcs, status {mem['status']}, rel. err vs DP "
        f"{mem['rel_err_vs_dp']:.1e}"
    )
    cases = report["cases"].values()
    met = {
        "cold <= 1 s (each objective)": all(c["cold_s"] <= TARGET_S for c in cases),
        "ratio <= 0.1x (each objective)": all(
            c["ratio_cold_over_naive"] <= TARGET_RATIO for c in cases
        ),
        "memory < 2 GiB at N = 60": gib < TARGET_MEM_GIB,
        "equal to the DP to 1e-7": all(c["rel_err_vs_dp"] <= 1e-7 for c in cases),
    }
    report["targets_met"] = met
    for k, v in met.items():
        print(f"target {k}: {'met' if v else 'NOT met'}")
    if args.extras:
        print("paper-scale extras (time limit 60 s each):")
        report["extras"] = extras(sc)
    harness.write_json(args.json, report)


if __name__ == "__main__":
    main()
