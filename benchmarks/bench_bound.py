"""The certified upper bound (trajopt.upper_bound): how tight, how fast.

On the paper's network (``make_scenario(0)``, 100 UEs, ``pf``, T = 240 s), for each case of
settings: the bound, its certified gap ``(UB - J_best) / |J_best|`` to the best trajectory known
(the best of the 5 m DP, the NLP and the OCP, on the case's metric), its gap to its own
reference (the 20 m DP), and the median wall time of ``upper_bound`` against a single DP on the
10 m grid timed in the same run (its ratio). Goal: 0.25 % in under 30 s; floor: 1 % at the
default settings. It prints the numbers and whether each is met; it asserts nothing about time.

Then the same on fresh networks (seeds :data:`FRESH_SEEDS`, used by no test or other
benchmark), at the default settings on the discrete metric (``--fresh-metrics`` adds the
continuous one), against the best of the 5 m DP and the NLP from it on each, timed once.

    python benchmarks/bench_bound.py [--quick] [--repeat N] [--cases default cell10 ...]
                                     [--networks 10] [--fresh-metrics discrete continuous]
                                     [--json out.json]
"""

from __future__ import annotations

import argparse
from typing import Any

import harness

import trajopt

#: Cases of settings: name -> keyword arguments of ``upper_bound``.
CASES: dict[str, dict[str, Any]] = {
    "default": {},
    "cell10": {"cell": 10.0},
    "cell2.5": {"cell": 2.5},
    "continuous": {"metric": "continuous"},
    "continuous10": {"metric": "continuous", "cell": 10.0},
}
GOAL_GAP, GOAL_SECONDS, FLOOR_GAP = 0.0025, 30.0, 0.01
#: The fresh networks: ``make_scenario(seed)`` of the paper's layout, 100 UEs.
FRESH_SEEDS: tuple[int, ...] = tuple(range(7001, 7011))


def best_known(sc: trajopt.Scenario, ocp: bool = True) -> dict[str, float]:
    """The best known value on each metric: the 5 m DP, the NLP and the OCP (each from the
    DP; without ``ocp`` the first two), whichever is best on the metric."""
    runs = [
        trajopt.solve(sc, "dp", "pf", 240.0, spacing=5.0),
        trajopt.solve(sc, "ipopt", "pf", 240.0),
    ]
    if ocp:
        runs.append(trajopt.solve(sc, "ocp", "pf", 240.0))
    return {
        "discrete": max(r.objective for r in runs),
        "continuous": max(r.evaluation.objective_continuous for r in runs),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n")[0],
        parents=[harness.common_parser("timed runs of each case (default 3; --quick 1)")],
    )
    parser.add_argument("--cases", nargs="+", choices=list(CASES), default=list(CASES))
    parser.add_argument(
        "--networks",
        type=int,
        default=None,
        help=f"fresh networks (default {len(FRESH_SEEDS)}; --quick 3)",
    )
    parser.add_argument(
        "--fresh-metrics",
        nargs="+",
        choices=["discrete", "continuous"],
        default=["discrete"],
        help="metrics bounded on the fresh networks",
    )
    args = parser.parse_args(argv)
    repeat = args.repeat or (1 if args.quick else 3)
    cases = ["default"] if args.quick else args.cases
    sc = trajopt.make_scenario(0)
    print(harness.environment_line())
    best = best_known(sc)
    print(f"best known J: discrete {best['discrete']:.4f}, continuous {best['continuous']:.4f}")
    dp = harness.timed(lambda: trajopt.solve(sc, "dp", "pf", 240.0, spacing=10.0), repeat)
    print(f"baseline, one DP on the 10 m grid: {harness.fmt_stats(dp)}")
    rows = []
    print(f"{'case':<12}{'bound':>12}{'gap':>9}{'ref gap':>9}{'rounds':>8}{'boxes':>9}"
          f"{'median':>10}{'x DP':>8}  goal  floor")  # fmt: skip
    for name in cases:
        kw = CASES[name]
        m = harness.timed(lambda kw=kw: trajopt.upper_bound(sc, "pf", 240.0, **kw), repeat, 0)
        ub = m.result
        gap = ub.gap_to(best[ub.metric])
        goal = gap <= GOAL_GAP and m.median < GOAL_SECONDS
        floor = gap <= FLOOR_GAP if name == "default" else None
        rows.append({"case": name, "settings": kw, "bound": ub.to_dict(), "gap": gap,
                     "time": m, "dp": dp, "ratio": m.ratio(dp), "goal": goal,
                     "floor": floor})  # fmt: skip
        print(
            f"{name:<12}{ub.value:>12.3f}{100 * gap:>8.3f}%{100 * ub.gap:>8.3f}%{ub.rounds:>8}"
            f"{ub.n_boxes:>9}{harness.fmt_time(m.median):>10}{m.ratio(dp):>8.1f}  "
            f"{'met' if goal else 'NOT':<5} {'-' if floor is None else 'met' if floor else 'NOT'}"
        )
    n_fresh = args.networks if args.networks is not None else 3 if args.quick else 10
    fresh = fresh_networks(FRESH_SEEDS[: max(0, n_fresh)], args.fresh_metrics, dp)
    harness.write_json(args.json, {"environment": harness.environment(), "best_known": best,
                                   "rows": rows, "fresh": fresh})  # fmt: skip
    return 0


def fresh_networks(seeds: tuple[int, ...], metrics: list[str],
                   dp: harness.Measurement) -> list[dict[str, Any]]:  # fmt: skip
    """The default bound on each fresh network: its gap to the best known trajectory (the
    5 m DP and the NLP) and its time, one run each, also as a ratio to ``dp`` (the paper's
    network's 10 m DP in the same run: the load of a shared machine cancels); a summary
    line per metric."""
    rows: list[dict[str, Any]] = []
    if not seeds:
        return rows
    print(f"fresh networks (seeds {seeds[0]}..{seeds[-1]}), default settings, against the best "
          "of the 5 m DP and the NLP:")  # fmt: skip
    print(f"{'seed':<8}{'metric':<12}{'bound':>12}{'best J':>12}{'gap':>9}{'time':>10}"
          f"{'x DP':>8}  goal")  # fmt: skip
    for seed in seeds:
        sc = trajopt.make_scenario(seed)
        best = best_known(sc, ocp=False)
        for metric in metrics:
            m = harness.timed(lambda sc=sc, metric=metric: trajopt.upper_bound(
                sc, "pf", 240.0, metric), 1, 0)  # fmt: skip
            gap = m.result.gap_to(best[metric])
            goal = gap <= GOAL_GAP and m.median < GOAL_SECONDS
            rows.append({"seed": seed, "metric": metric, "bound": m.result.to_dict(),
                         "best": best[metric], "gap": gap, "seconds": m.median,
                         "ratio": m.ratio(dp), "goal": goal})  # fmt: skip
            print(f"{seed:<8}{metric:<12}{m.result.value:>12.3f}{best[metric]:>12.3f}"
                  f"{100 * gap:>8.3f}%{harness.fmt_time(m.median):>10}{m.ratio(dp):>8.1f}  "
                  f"{'met' if goal else 'NOT'}")  # fmt: skip
    for metric in metrics:
        mine = [r for r in rows if r["metric"] == metric]
        gaps = sorted(r["gap"] for r in mine)
        times = sorted(r["seconds"] for r in mine)
        ratios = sorted(r["ratio"] for r in mine)
        print(f"{metric}: gap median {100 * gaps[len(gaps) // 2]:.3f}%, worst "
              f"{100 * gaps[-1]:.3f}%; time median {harness.fmt_time(times[len(times) // 2])}, "
              f"worst {harness.fmt_time(times[-1])} ({ratios[len(ratios) // 2]:.1f} and "
              f"{ratios[-1]:.1f} x DP); goal met on "
              f"{sum(r['goal'] for r in mine)} of {len(mine)}")  # fmt: skip
    return rows


if __name__ == "__main__":
    raise SystemExit(main())
