"""The certified upper bound (trajopt.upper_bound): how tight, how fast.

On the paper's network (``make_scenario(0)``, 100 UEs, ``pf``, T = 240 s), for each case of
settings: the bound, its certified gap ``(UB - J_best) / |J_best|`` to the best trajectory known
(the best of the 5 m DP, the NLP and the OCP, on the case's metric), its gap to its own
reference (the 20 m DP), and the median wall time of ``upper_bound`` against a single DP on the
10 m grid timed in the same run (its ratio). Goal: 0.25 % in under 30 s; floor: 1 % at the
default settings. It prints the numbers and whether each is met; it asserts nothing about time.

    python benchmarks/bench_bound.py [--quick] [--repeat N] [--cases default cell10 ...]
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


def best_known(sc: trajopt.Scenario) -> dict[str, float]:
    """The best known value on each metric: the 5 m DP, the NLP and the OCP (each from the
    DP), whichever is best on the metric."""
    runs = [
        trajopt.solve(sc, "dp", "pf", 240.0, spacing=5.0),
        trajopt.solve(sc, "ipopt", "pf", 240.0),
        trajopt.solve(sc, "ocp", "pf", 240.0),
    ]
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
    harness.write_json(args.json, {"environment": harness.environment(), "best_known": best,
                                   "rows": rows})  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
