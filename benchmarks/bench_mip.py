"""Benchmark of the MIP formulation (issue 4) against a naive CVXPY transcription.

Run::

    python benchmarks/bench_mip.py            # full run
    python benchmarks/bench_mip.py --quick    # fewer repeats
    python benchmarks/bench_mip.py --json out.json
    python benchmarks/bench_mip.py --extras   # also side constraints and long-term PF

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
* **memory**: peak resident set size of a child process solving N = 60 (T = 480 s).

Targets (issue 4): cold build + solve <= 1 s median for each of pf, sum, p5; <= 0.1x the
naive baseline; peak memory < 2 GiB at N = 60. The script prints medians, ratios and
whether each target is met; it asserts nothing about time.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import trajopt
from trajopt.channel import channel_for
from trajopt.formulations.grid import Grid
from trajopt.formulations.mip import formulation_for
from trajopt.objectives import OBJECTIVES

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


def _time(fn: Any, repeats: int) -> tuple[float, list[float], Any]:
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times, out


_MEM_CHILD = """
import json, sys, tracemalloc
sys.path.insert(0, {root!r})
import trajopt
def rss_kib(key="VmRSS"):
    # /proc, not getrusage: ru_maxrss survives fork + exec and would report the parent's peak.
    with open("/proc/self/status") as f:
        return int(next(l for l in f if l.startswith(key)).split()[1])
sc = trajopt.make_scenario(0)
before = rss_kib("VmHWM")
rss0 = rss_kib()
tracemalloc.start()
res = trajopt.solve(sc, "mip", "pf", {T!r})
traced = tracemalloc.get_traced_memory()[1]
tracemalloc.stop()
rss1 = rss_kib()
dp = trajopt.solve(sc, "dp", "pf", {T!r})
peak = rss_kib("VmHWM")
print(json.dumps({{"peak_kib": peak, "after_import_kib": before, "rss_before_kib": rss0,
                  "rss_after_kib": rss1, "tracemalloc_peak_b": traced, "status": str(res.status),
                  "rel_err_vs_dp": abs(res.objective - dp.objective) / abs(dp.objective),
                  "n_arcs": res.stats["n_arcs"], "solve_s": res.solve_time,
                  "build_s": res.build_time}}))
"""


def memory_case(T_mem: float) -> dict[str, Any]:
    """Peak RSS (``VmHWM``) of a fresh child process solving the MIP with duration ``T_mem``."""
    code = _MEM_CHILD.format(root=str(Path(__file__).resolve().parents[1]), T=T_mem)
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    return json.loads(out.strip().splitlines()[-1])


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats")
    ap.add_argument("--json", type=Path, help="write the numbers here")
    ap.add_argument("--extras", action="store_true", help="side constraints, long-term PF")
    args = ap.parse_args()
    reps, naive_reps = (3, 1) if args.quick else (7, 3)
    sc = trajopt.make_scenario(0)
    trajopt.solve(sc, "mip", "pf", T)  # warm-up: imports, HiGHS load, channel cache
    report: dict[str, Any] = {"repeats": reps, "naive_repeats": naive_reps, "cases": {}}
    print(f"paper scenario: 169 nodes, N = {sc.steps(T)}, K = {sc.n_ue}; medians of {reps}")
    print(
        f"{'obj':4s} {'cold':>8s} {'MIP only':>9s} {'cached':>8s} {'naive':>8s} "
        f"{'ratio':>7s}  arcs   rel.err vs DP (mip, naive)"
    )
    for obj in OBJECTIVES_BENCH:
        dp = trajopt.solve(sc, "dp", obj, T)

        def cold(obj: str = obj, **kw: Any) -> trajopt.Result:
            formulation_for.cache_clear()
            return trajopt.solve(sc, "mip", obj, T, **kw)

        t_cold, all_cold, res = _time(cold, reps)
        t_mip, _, _ = _time(lambda obj=obj: cold(obj, relaxation=False), reps)
        t_cached, _, _ = _time(lambda obj=obj: trajopt.solve(sc, "mip", obj, T), reps)
        t_naive, all_naive, (naive_value, naive_status) = _time(
            lambda obj=obj: naive_solve(sc, obj, T), naive_reps
        )
        err = abs(res.objective - dp.objective) / abs(dp.objective)
        err_naive = abs(naive_value - dp.objective) / abs(dp.objective)
        ratio = t_cold / t_naive
        report["cases"][obj] = {
            "cold_s": t_cold,
            "cold_all_s": all_cold,
            "cold_mip_only_s": t_mip,
            "cached_s": t_cached,
            "naive_s": t_naive,
            "naive_all_s": all_naive,
            "naive_status": naive_status,
            "ratio_cold_over_naive": ratio,
            "ratio_mip_only_over_naive": t_mip / t_naive,
            "rel_err_vs_dp": err,
            "naive_rel_err_vs_dp": err_naive,
            "n_arcs": res.stats["n_arcs"],
            "n_arcs_unpruned": res.stats["n_arcs_unpruned"],
            "lp_time_s": res.stats["lp_relaxation_time_s"],
            "mip_time_s": res.stats["mip_time_s"],
        }
        print(
            f"{obj:4s} {t_cold:8.3f} {t_mip:9.3f} {t_cached:8.3f} {t_naive:8.3f} "
            f"{ratio:7.3f}  {res.stats['n_arcs']}  {err:.1e}, {err_naive:.1e}"
        )
    mem = memory_case(2 * T)
    report["memory_N60"] = mem
    gib = mem["peak_kib"] / 2**20
    print(
        f"memory, N = 60: peak RSS {gib:.3f} GiB (after imports "
        f"{mem['after_import_kib'] / 2**20:.3f} GiB; RSS {mem['rss_before_kib'] / 1024:.0f} -> "
        f"{mem['rss_after_kib'] / 1024:.0f} MiB over the solve, Python allocations peak "
        f"{mem['tracemalloc_peak_b'] / 2**20:.0f} MiB), {mem['n_arcs']} arcs, "
        f"status {mem['status']}, rel. err vs DP {mem['rel_err_vs_dp']:.1e}"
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
    if args.json:
        args.json.write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
