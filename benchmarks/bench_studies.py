"""Benchmark of ``trajopt reproduce``: the full run's time and how it scales with workers.

For each worker count it runs the sweep of every study from an empty output folder on a
fresh ``LocalCluster(n_workers=w, threads_per_worker=1, processes=True)`` (start-up
included), then writes the figures and the report, then runs the sweep again to time a
resume with everything cached. It prints, per worker count: wall time of the sweep and
of the report, the core-seconds spent in tasks (sum of ``wall_time_s``), the parallel
efficiency, the speed-up against one worker measured in the same run, and the
core-seconds per method. With ``--networks K < 30`` the numbers are also extrapolated
linearly in the number of networks to 30 (every task is per network, so the work is
proportional to it; the cluster start-up and the report are not, and are kept apart).

It also times the **naive loop** (``--naive-networks``, 10 by default; 0 skips it): the
``schedulers`` study's DP runs (3 objectives x 3 network sizes x the T grid x the
networks: 900 runs on 10 networks) in this one process, one plain ``trajopt.solve`` per
run (rate map, DP, evaluation; the scenario built once per network), which is what one
core spends on those runs without any engine. The sweep's cost per row is judged against
it: the full run should take at most ``NAIVE_FACTOR`` = 6 times that loop.

    python benchmarks/bench_studies.py                        # 30 networks, 2 then 1 worker
    python benchmarks/bench_studies.py --workers 2            # the target: full run, 2 workers
    python benchmarks/bench_studies.py --networks 10 --workers 1 2 --json out.json

Target: the full run (every study, 30 networks) in <= 5 minutes on 2 cores, and in at most
6 times the naive loop.
"""

from __future__ import annotations

import argparse
import io
import json
import subprocess
import sys
import tempfile
from collections import defaultdict
from pathlib import Path
from typing import Any

import harness

from trajopt.studies import SweepConfig, run_studies, write_report

FULL_NETWORKS = 30
TARGET_S = 300.0
#: The full run's target, as a multiple of the naive loop's time.
NAIVE_FACTOR = 6.0
NAIVE_NETWORKS = 10


def naive_loop(networks: int) -> dict[str, Any]:
    """The schedulers study's DP runs on ``networks`` networks, one ``trajopt.solve`` each."""
    import trajopt
    from trajopt.studies.definitions import FULL_T_GRID, get_study

    study = get_study("schedulers")

    def loop() -> int:
        n = 0
        for seed in range(networks):
            for n_mbs in study.n_mbs:
                sc = trajopt.make_scenario(seed, "fixed", n_mbs=n_mbs, n_ue=100)
                for v in study.variants:
                    for T in study.t_grid(FULL_T_GRID, quick=False):
                        trajopt.solve(sc, "dp", v.objective, T)
                        n += 1
        return n

    seconds, runs = harness.sample(loop, gc_off=False)
    return {"networks": networks, "runs": runs, "seconds": seconds, "per_run_s": seconds / runs}


def one(config: SweepConfig, workers: int, keep: Path | None) -> dict[str, Any]:
    """Sweep, report and cached resume with ``workers`` workers; the times and the work."""
    with tempfile.TemporaryDirectory(prefix="bench-studies-") as tmp:
        out = keep if keep is not None else Path(tmp)
        # Single long runs: timed with the GC on (a sweep of minutes must not grow unboundedly).
        sweep_s, res = harness.sample(
            lambda: run_studies(config, out, workers=workers, progress=True), gc_off=False
        )
        report_s, _ = harness.sample(lambda: write_report(res, out), gc_off=False)
        resume_s, again = harness.sample(
            lambda: run_studies(config, out, workers=workers, progress=False, stream=io.StringIO()),
            gc_off=False,
        )
    per_method: dict[str, float] = defaultdict(float)
    per_method_rows: dict[str, int] = defaultdict(int)
    seen = set()
    for r in res.rows:
        if r["key"] in seen or r["wall_time_s"] is None:
            continue
        seen.add(r["key"])
        per_method[r["method"]] += float(r["wall_time_s"])
        per_method_rows[r["method"]] += 1
    core_s = sum(per_method.values())
    return {
        "workers": workers,
        "networks": config.networks,
        "rows": res.n_tasks,
        "computed": res.n_submitted,
        "unavailable": res.n_unavailable,
        "errors": sum(r["status"] == "error" for r in res.rows),
        "sweep_s": sweep_s,
        "report_s": report_s,
        "resume_s": resume_s,
        "resume_submitted": again.n_submitted,
        "task_core_s": core_s,
        "efficiency": core_s / (workers * sweep_s),
        "per_method_core_s": dict(per_method),
        "per_method_rows": dict(per_method_rows),
    }


def _child(networks: int, workers: int, keep: Path | None, result: Path) -> int:
    """One worker count, in its own process (see :func:`main`)."""
    result.write_text(json.dumps(one(SweepConfig(networks=networks), workers, keep)))
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        parents=[harness.common_parser(repeat=False, quick=False)],
    )
    pos = harness.positive_int
    ap.add_argument("--networks", type=pos, default=FULL_NETWORKS, help="networks per point")
    ap.add_argument("--workers", type=pos, nargs="+", default=[2, 1], help="worker counts")
    ap.add_argument("--keep", type=Path, default=None, help="keep the first run's output here")
    ap.add_argument(
        "--naive-networks",
        type=int,
        default=NAIVE_NETWORKS,
        help="networks of the naive single-process loop (0: skip it)",
    )
    ap.add_argument("--child", type=Path, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child is not None:
        return _child(args.networks, args.workers[0], args.keep, args.child)
    naive = None
    if args.naive_networks > 0:
        print(f"--- naive loop, {args.naive_networks} networks, one process", file=sys.stderr)
        naive = naive_loop(args.naive_networks)
        print(f"naive loop: {naive['runs']} schedulers DP runs in {naive['seconds']:.1f} s "
              f"({1e3 * naive['per_run_s']:.1f} ms a run)")  # fmt: skip
    scale = FULL_NETWORKS / args.networks
    results = []
    # Each worker count runs in a fresh process, so that the driver's code version (hashed
    # once per process) and its workers' are taken seconds apart, not minutes: on a tree
    # that others edit, workers started much later would run other code and be refused.
    for i, w in enumerate(args.workers):
        print(f"--- {w} worker(s), {args.networks} networks", file=sys.stderr)
        with tempfile.TemporaryDirectory(prefix="bench-studies-result-") as tmp:
            res_path = Path(tmp) / "result.json"
            cmd = [sys.executable, __file__, "--networks", str(args.networks), "--workers", str(w)]
            cmd += ["--child", str(res_path)]
            if args.keep is not None and i == 0:
                cmd += ["--keep", str(args.keep)]
            subprocess.run(cmd, check=True)
            results.append(json.loads(res_path.read_text()))
    base = next((r for r in results if r["workers"] == 1), None)
    if len({(r["computed"], r["unavailable"]) for r in results}) > 1:
        print("WARNING: the runs did not compute the same tasks (a method became available "
              "between them?): the speed-up compares different work")  # fmt: skip
    print(f"\nAll studies, {args.networks} networks per point, {results[0]['rows']} rows "
          f"({results[0]['computed']} computed, {results[0]['unavailable']} unavailable, "
          f"{results[0]['errors']} error rows)")  # fmt: skip
    head = (
        f"{'workers':>7} {'sweep s':>9} {'report s':>9} {'resume s':>9} {'task core-s':>12} "
        f"{'efficiency':>10} {'speed-up':>9}"
        + (f" {'sweep s @30 (extrap.)':>22}" if scale != 1 else "")
    )
    print(head)
    print("-" * len(head))
    for r in results:
        sp = base["sweep_s"] / r["sweep_s"] if base else float("nan")
        line = (
            f"{r['workers']:>7} {r['sweep_s']:>9.1f} {r['report_s']:>9.1f} {r['resume_s']:>9.1f} "
            f"{r['task_core_s']:>12.1f} {r['efficiency']:>10.2f} {sp:>9.2f}"
        )
        if scale != 1:
            r["sweep_s_extrapolated_30"] = r["sweep_s"] * scale
            line += f" {r['sweep_s'] * scale:>22.1f}"
        print(line)
    for r in results:
        total = r.get("sweep_s_extrapolated_30", r["sweep_s"]) + r["report_s"]
        verdict = "meets" if total <= TARGET_S else "misses"
        print(
            f"{r['workers']} worker(s): full run (sweep + report) "
            f"{'~' if scale != 1 else ''}{total:.0f} s: {verdict} the {TARGET_S:.0f} s target"
        )
        if naive is not None:
            ratio = total / naive["seconds"]
            r["ratio_to_naive"] = ratio
            verdict = "meets" if ratio <= NAIVE_FACTOR else "misses"
            print(f"  = {ratio:.1f} x the naive loop ({naive['seconds']:.1f} s): {verdict} the "
                  f"{NAIVE_FACTOR:g} x target")  # fmt: skip
    print("\ncore-seconds per method (sum of task wall times, distinct computations):")
    for r in results:
        cells = ", ".join(f"{m} {s:.1f}" for m, s in sorted(r["per_method_core_s"].items()))
        print(f"  {r['workers']} worker(s): {cells}")
    print("milliseconds of worker time per row, by method:")
    for r in results:
        cells = ", ".join(
            f"{m} {1e3 * s / r['per_method_rows'][m]:.1f}"
            for m, s in sorted(r["per_method_core_s"].items())
        )
        print(f"  {r['workers']} worker(s): {cells}")
    harness.write_json(args.json, {"networks": args.networks, "naive": naive, "results": results})
    return 0


if __name__ == "__main__":
    sys.exit(main())
