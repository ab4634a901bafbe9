r"""Benchmark of the grid DP at high resolution: every move within V_max delta.

Run::

    python benchmarks/bench_dp_resolution.py             # all cases
    python benchmarks/bench_dp_resolution.py --quick     # fewer repeats
    python benchmarks/bench_dp_resolution.py --cases paper 10m --json out.json

Cases (the paper's network ``make_scenario(seed=0)``, 4 MBSs, 100 UEs, objective pf,
T = 240 s, delta = 8 s, N = 30, V_max delta = 141.6 m):

=========  =======  ======  =====================================================
case       spacing  nodes   moves (``hypot(dx, dy) h <= V_max delta``)
=========  =======  ======  =====================================================
``paper``  100 m    169     9 (the paper's hover, axial and diagonal moves)
``10m``    10 m     14,641  633
``5m``     5 m      58,081  2,537
=========  =======  ======  =====================================================

What is timed, each as the median (min, max) of ``--repeat`` runs after one warm-up
(``harness.timed``, Python's GC off during each run):

* **pipeline**: ``GridProblem.build`` (grid, rates at every node, rewards, the
  reachability check) plus ``bellman``; the 10 m target is <= 2 s.
* **bellman**: ``trajopt.solvers.dp.bellman`` alone (backward recursion by sliding
  maxima over the disk of moves, forward rollout).
* **baseline**, same run, same rewards: the gather recursion the DP used before,
  written out below (:func:`gather_bellman`): the ``(G, A)`` neighbour table, then per
  step ``J_{i+1}[nb]`` and an ``argmax`` along the moves, and the rollout through the
  stored policy. On large grids the gather is done in blocks of nodes, so that it
  needs at most ``--block-mib`` MiB at a time (same arithmetic, same result); on the
  5 m grid only the last ``--baseline-steps`` steps are run (default 3) and the time
  is scaled to N, since each step costs the same. Printed: bellman / baseline of the
  medians (``x baseline``, with the speed-up); the JSON's ``ratio_*`` are the speed-ups
  baseline / bellman.
  The DP's values must equal the baseline's bit for bit on every step both computed,
  and the path too when the baseline ran in full.

Peak memory: a child process (``harness.run_function`` running :func:`child`) runs one
case once and reads its ``VmHWM`` (peak resident set) from ``/proc/self/status``, before
the solve (after imports and the scenario) and after it; both are printed. The DP (not the
baseline) of the 5 m grid must fit in memory comfortably: its value function is
``(N + 1) G`` floats (14 MB).
Nothing is asserted about time; the script prints the numbers and whether the
10 m target is met.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import harness
import numpy as np
from harness import MIB, Comparison, Measurement

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import trajopt
from trajopt.formulations.grid import GridProblem
from trajopt.model.channel import channel_for
from trajopt.model.scenario import Scenario
from trajopt.problem.objectives import OBJECTIVES
from trajopt.solvers.dp import bellman

T_MISSION = 240.0
OBJECTIVE = "pf"
TARGET_10M_S = 2.0

#: case name -> grid spacing [m]
CASES: dict[str, float] = {"paper": 100.0, "10m": 10.0, "5m": 5.0}
#: Default repeats of the DP and of the baseline per case (the baseline is slow on 5 m).
REPEATS: dict[str, tuple[int, int]] = {"paper": (21, 21), "10m": (7, 3), "5m": (3, 1)}


def scenario() -> Scenario:
    """The paper's network, seed 0 (4 MBSs, 100 UEs, Table I defaults)."""
    return trajopt.make_scenario(seed=0)


def build(sc: Scenario, spacing: float) -> GridProblem:
    """Grid, rates at every node, per-node rewards and reachability: the DP's set-up."""
    ch, obj = channel_for(sc), OBJECTIVES[OBJECTIVE]
    return GridProblem.build(
        sc, sc.steps(T_MISSION), lambda nodes: obj(ch.rates(nodes)), spacing=spacing
    )


# --------------------------------------------------------------------------- baseline
def disk(spacing: float, reach: float) -> np.ndarray:
    """The moves ``(A, 2)`` of length <= reach, by length then angle in [0, 360) (hover first)."""
    r = int(reach // spacing) + 1
    moves = [
        (dx, dy)
        for dx in range(-r, r + 1)
        for dy in range(-r, r + 1)
        if np.hypot(dx, dy) * spacing <= reach * (1 + 1e-12)
    ]
    moves.sort(key=lambda m: (m[0] ** 2 + m[1] ** 2, np.degrees(np.arctan2(m[1], m[0])) % 360))
    return np.array(moves, dtype=np.int64)


def neighbour_table(n: int, moves: np.ndarray) -> np.ndarray:
    """``(G, A)``: node ``g = ix n + iy`` moved by ``moves[a]``, or ``G`` off the grid."""
    ix, iy = np.divmod(np.arange(n * n), n)
    jx = ix[:, None] + moves[None, :, 0]
    jy = iy[:, None] + moves[None, :, 1]
    inside = (jx >= 0) & (jx < n) & (jy >= 0) & (jy < n)
    return np.where(inside, jx * n + jy, n * n)


def gather_bellman(
    gp: GridProblem, nb: np.ndarray, steps: int | None = None, block_mib: float = 256.0
) -> tuple[np.ndarray, np.ndarray | None]:
    """The old recursion: per step a ``(G, A)`` gather and an argmax (first maximiser).

    Parameters
    ----------
    gp
        The problem (rewards, N, start, destination).
    nb : (G, A)
        :func:`neighbour_table`.
    steps
        Run only the last ``steps`` steps (no rollout); None: all of them and the rollout.
    block_mib
        Largest gather block [MiB]: nodes are processed in blocks of rows of ``nb``.

    Returns
    -------
    values : (N+1, G)
        ``J_i`` (only the last ``steps + 1`` rows filled when ``steps`` is given).
    path : (N+1,) or None
    """
    g_n, n = gp.grid.n_nodes, gp.n_steps
    a_n = nb.shape[1]
    block = max(1, int(block_mib * MIB // (8 * a_n)))
    values = np.full((n + 1, g_n + 1), -np.inf)
    values[n, gp.destination] = 0.0
    policy = np.zeros((n, g_n), dtype=np.int16)
    first = 0 if steps is None else n - steps
    for i in range(n - 1, first - 1, -1):
        for lo in range(0, g_n, block):
            hi = min(lo + block, g_n)
            q = values[i + 1][nb[lo:hi]]
            a = np.argmax(q, axis=1)
            policy[i, lo:hi] = a
            values[i, lo:hi] = gp.rewards[lo:hi] + q[np.arange(hi - lo), a]
    if steps is not None:
        return values[:, :g_n], None
    path = np.empty(n + 1, dtype=np.intp)
    path[0] = gp.start
    for i in range(n):
        path[i + 1] = nb[path[i], policy[i, path[i]]]
    return values[:, :g_n], path


# --------------------------------------------------------------------------- memory
def child(probe: Any, case: str, impl: str, baseline_steps: int, block_mib: float) -> None:
    """Body of the memory child (``harness.run_function``): one run of ``impl`` on ``case``.

    The post-import mark is taken after the imports and the scenario; the peak at the end.
    """
    sc = scenario()
    probe.mark()
    gp = build(sc, CASES[case])
    if impl == "dp":
        bellman(gp)
    else:
        nb = neighbour_table(gp.grid.n, disk(gp.grid.spacing, gp.grid.max_step))
        gather_bellman(gp, nb, baseline_steps if case == "5m" else None, block_mib)


def peak_rss(case: str, impl: str, baseline_steps: int, block_mib: float) -> dict[str, int]:
    """Run :func:`child` in a fresh interpreter and return its memory marks."""
    m = harness.run_function(__file__, "child", case, impl, baseline_steps, block_mib)
    return {"setup_bytes": m.mark_bytes, "peak_bytes": m.peak_bytes}


# --------------------------------------------------------------------------- driver
def run_case(case: str, args: argparse.Namespace) -> dict[str, Any]:
    """Memory first (children, while this process is small), then the timings and checks."""
    spacing = CASES[case]
    rep_dp, rep_base = REPEATS[case]
    if args.quick:
        rep_dp, rep_base = max(1, rep_dp // 4), 1
    rep_dp, rep_base = args.repeat or rep_dp, args.baseline_repeat or rep_base
    partial = case == "5m" and not args.baseline_full
    steps = args.baseline_steps if partial else None
    mem = {
        impl: peak_rss(case, impl, args.baseline_steps, args.block_mib) for impl in ("dp", "gather")
    }
    sc = scenario()
    gp = build(sc, spacing)
    pipe_t = harness.timed(lambda: bellman(build(sc, spacing)), rep_dp)
    dp_t = harness.timed(lambda: bellman(gp), rep_dp)
    sol = dp_t.result
    moves = disk(spacing, gp.grid.max_step)
    assert np.array_equal(moves, gp.grid.actions), "the DP's moves are not the disk"
    table_t = harness.timed(lambda: neighbour_table(gp.grid.n, moves), rep_base)
    nb = table_t.result
    base_t = harness.timed(lambda: gather_bellman(gp, nb, steps, args.block_mib), rep_base)
    values, path = base_t.result
    n = gp.n_steps
    rows = slice(n - steps, n + 1) if partial else slice(None)
    same_values = bool(np.array_equal(sol.values[rows], values[rows]))
    same_path = None if path is None else bool(np.array_equal(sol.path, path))
    scale = n / steps if partial else 1.0
    base_full = base_t.scaled(scale)
    recursion = Comparison("bellman vs the gather recursion", dp_t, base_full)
    with_table = Comparison("bellman vs neighbour table + recursion", dp_t, base_full + table_t)
    return {
        "case": case,
        "spacing_m": spacing,
        "nodes": gp.grid.n_nodes,
        "moves": gp.grid.n_actions,
        "n_steps": n,
        "dp_value": sol.value,
        "pipeline": pipe_t,
        "bellman": dp_t,
        "baseline_table": table_t,
        "baseline_recursion": base_t,
        "baseline_steps_run": n if steps is None else steps,
        "baseline_recursion_full_s": base_full.median,
        "ratio_recursion": recursion.speedup,
        "ratio_with_table": with_table.speedup,
        "comparisons": [recursion, with_table],
        "values_bit_identical": same_values,
        "path_identical": same_path,
        "memory": mem,
    }


def report(r: dict[str, Any]) -> None:
    """Print one case."""

    def fmt(m: Measurement) -> str:
        return harness.fmt_stats(m, lambda s: harness.fmt_ms(s, 9))

    print(f"== {r['case']}: {r['spacing_m']:g} m, {r['nodes']} nodes, {r['moves']} moves, "
          f"N = {r['n_steps']}, J* = {r['dp_value']:.6f}")  # fmt: skip
    print(f"  pipeline (build + bellman)  {fmt(r['pipeline'])}")
    print(f"  bellman                     {fmt(r['bellman'])}")
    print(f"  baseline: neighbour table   {fmt(r['baseline_table'])}")
    extra = ""
    if r["baseline_steps_run"] != r["n_steps"]:
        ran, n = r["baseline_steps_run"], r["n_steps"]
        extra = f"  [{ran} of {n} steps; x{n / ran:g} -> {r['baseline_recursion_full_s']:.3f} s]"
    print(f"  baseline: gather recursion  {fmt(r['baseline_recursion'])}{extra}")
    for c in r["comparisons"]:
        print(f"  {c.line()}")
    same = f"values bit-identical: {r['values_bit_identical']}"
    print(f"  {same}, path identical: {r['path_identical']}")
    for impl, m in r["memory"].items():
        print(f"  peak RSS ({impl:>6}): {harness.fmt_mib(m['peak_bytes'], 8)} "
              f"(after imports and scenario {harness.fmt_mib(m['setup_bytes'])})")  # fmt: skip
    if r["case"] == "10m":
        ok = r["pipeline"].median <= TARGET_10M_S
        print(f"  target pipeline <= {TARGET_10M_S:g} s: {'met' if ok else 'NOT met'}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        parents=[harness.common_parser("timed DP runs per case")],
    )
    p.add_argument("--cases", nargs="+", choices=list(CASES), default=list(CASES))
    p.add_argument("--baseline-repeat", type=harness.positive_int, default=None,
                   help="timed baseline runs")  # fmt: skip
    p.add_argument("--baseline-steps", type=harness.positive_int, default=3,
                   help="steps of the baseline on the 5 m grid (scaled to N)")  # fmt: skip
    p.add_argument("--baseline-full", action="store_true", help="all N baseline steps on 5 m")
    p.add_argument("--block-mib", type=float, default=256.0, help="largest gather block [MiB]")
    args = p.parse_args(argv)
    results = []
    for case in args.cases:
        r = run_case(case, args)
        report(r)
        results.append(r)
    harness.write_json(args.json, results)
    return (
        0
        if all(r["values_bit_identical"] and r["path_identical"] is not False for r in results)
        else 1
    )


if __name__ == "__main__":
    sys.exit(main())
