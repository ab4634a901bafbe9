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

What is timed, each as the median (min, max) of ``--repeat`` runs after one warm-up:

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
  is scaled to N, since each step costs the same. The ratio is baseline / bellman.
  The DP's values must equal the baseline's bit for bit on every step both computed,
  and the path too when the baseline ran in full.

Peak memory: a child process (this file with ``--child``) runs one case once and
reads its ``VmHWM`` (peak resident set) from ``/proc/self/status``, before the solve
(after imports and the scenario) and after it; both are printed. The DP (not the
baseline) of the 5 m grid must fit in memory comfortably: its value function is
``(N + 1) G`` floats (14 MB).
Nothing is asserted about time; the script prints the numbers and whether the
10 m target is met.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import trajopt
from trajopt.channel import channel_for
from trajopt.formulations.grid import GridProblem
from trajopt.objectives import OBJECTIVES
from trajopt.scenario import Scenario
from trajopt.solvers.dp import bellman

T_MISSION = 240.0
OBJECTIVE = "pf"
MIB = 1024.0**2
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


# --------------------------------------------------------------------------- timing
def timed(fn: Callable[[], Any], repeat: int) -> tuple[dict[str, float], Any]:
    """Median, min and max of ``repeat`` runs of ``fn`` after one warm-up; its last result."""
    out = fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return {"median_s": statistics.median(times), "min_s": min(times), "max_s": max(times),
            "repeat": repeat}, out  # fmt: skip


def vm_hwm_bytes() -> int:
    """This process's peak resident set size (``VmHWM`` of ``/proc/self/status``) [bytes]."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError("no VmHWM in /proc/self/status (Linux only)")


def child(case: str, impl: str, baseline_steps: int, block_mib: float) -> None:
    """Body of the memory child: one run of ``impl`` on ``case``, peak RSS printed as JSON."""
    sc = scenario()
    before = vm_hwm_bytes()
    gp = build(sc, CASES[case])
    if impl == "dp":
        bellman(gp)
    else:
        nb = neighbour_table(gp.grid.n, disk(gp.grid.spacing, gp.grid.max_step))
        gather_bellman(gp, nb, baseline_steps if case == "5m" else None, block_mib)
    print(json.dumps({"setup_bytes": before, "peak_bytes": vm_hwm_bytes()}))


def peak_rss(case: str, impl: str, baseline_steps: int, block_mib: float) -> dict[str, int]:
    """Run :func:`child` in a fresh interpreter and return its memory marks."""
    cmd = [sys.executable, __file__, "--child", case, impl, "--baseline-steps",
           str(baseline_steps), "--block-mib", str(block_mib)]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"memory child {case}/{impl} failed:\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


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
    pipe_t, _ = timed(lambda: bellman(build(sc, spacing)), rep_dp)
    dp_t, sol = timed(lambda: bellman(gp), rep_dp)
    moves = disk(spacing, gp.grid.max_step)
    assert np.array_equal(moves, gp.grid.actions), "the DP's moves are not the disk"
    table_t, nb = timed(lambda: neighbour_table(gp.grid.n, moves), rep_base)
    base_t, (values, path) = timed(lambda: gather_bellman(gp, nb, steps, args.block_mib), rep_base)
    n = gp.n_steps
    rows = slice(n - steps, n + 1) if partial else slice(None)
    same_values = bool(np.array_equal(sol.values[rows], values[rows]))
    same_path = None if path is None else bool(np.array_equal(sol.path, path))
    scale = n / steps if partial else 1.0
    base_full = base_t["median_s"] * scale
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
        "baseline_recursion_full_s": base_full,
        "ratio_recursion": base_full / dp_t["median_s"],
        "ratio_with_table": (base_full + table_t["median_s"]) / dp_t["median_s"],
        "values_bit_identical": same_values,
        "path_identical": same_path,
        "memory": mem,
    }


def report(r: dict[str, Any]) -> None:
    """Print one case."""

    def fmt(t: dict[str, float]) -> str:
        return (
            f"{t['median_s']:.4f} s (min {t['min_s']:.4f}, max {t['max_s']:.4f}, n={t['repeat']})"
        )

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
    print(f"  ratio baseline / bellman    {r['ratio_recursion']:.1f}x (recursion), "
          f"{r['ratio_with_table']:.1f}x (with the table)")  # fmt: skip
    same = f"values bit-identical: {r['values_bit_identical']}"
    print(f"  {same}, path identical: {r['path_identical']}")
    for impl, m in r["memory"].items():
        print(f"  peak RSS ({impl:>6}): {m['peak_bytes'] / MIB:8.1f} MiB "
              f"(after imports and scenario {m['setup_bytes'] / MIB:.1f} MiB)")  # fmt: skip
    if r["case"] == "10m":
        ok = r["pipeline"]["median_s"] <= TARGET_10M_S
        print(f"  target pipeline <= {TARGET_10M_S:g} s: {'met' if ok else 'NOT met'}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", nargs="+", choices=list(CASES), default=list(CASES))
    p.add_argument("--quick", action="store_true", help="fewer repeats")
    p.add_argument("--repeat", type=int, default=0, help="timed DP runs per case")
    p.add_argument("--baseline-repeat", type=int, default=0, help="timed baseline runs")
    p.add_argument("--baseline-steps", type=int, default=3,
                   help="steps of the baseline on the 5 m grid (scaled to N)")  # fmt: skip
    p.add_argument("--baseline-full", action="store_true", help="all N baseline steps on 5 m")
    p.add_argument("--block-mib", type=float, default=256.0, help="largest gather block [MiB]")
    p.add_argument("--json", type=Path, help="also write every number here")
    p.add_argument("--child", nargs=2, metavar=("CASE", "IMPL"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        child(args.child[0], args.child[1], args.baseline_steps, args.block_mib)
        return 0
    results = []
    for case in args.cases:
        r = run_case(case, args)
        report(r)
        results.append(r)
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return (
        0
        if all(r["values_bit_identical"] and r["path_identical"] is not False for r in results)
        else 1
    )


if __name__ == "__main__":
    sys.exit(main())
