"""What a side constraint costs each method: the constrained solve against the free one, in
the same run, on the paper's network (``docs/posing.md``).

Targets (medians of whole ``trajopt.solve`` calls, channel built beforehand):

* the DP with a no-fly zone (a disc, a convex polygon) within 2x the free DP;
* the DP with a budget (energy, path length; and a budget with a zone) under 0.3 s;
* every other method that honours a constraint within 2x its own free time (printed for each
  method of the registry that takes it; a method that refuses it is listed as refusing); for
  the MIP that includes the QoS floors, which only it holds.

The constrained and free solves are interleaved sample by sample, so that load on a shared
machine hits both alike.

    python benchmarks/bench_constraints.py [--quick] [--repeat N] [--json PATH]
                                           [--methods dp,ocp]
                                           [--cases "path length,no-fly disc"]
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import harness

# the checkout this file is in, not an installed trajopt, is what is timed
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import trajopt
from trajopt.methods import METHODS, get_method

#: The zones, budgets and floors timed, each binding on the paper's network (seed 0): its DP
#: path hovers at (100, 700) and flies 2014 m on 37.6 kJ, leaving UEs 80 and 23 at 0.02 and
#: 0.024 bps/Hz (which the DP cannot raise: it refuses floors; the MIP's floors ask 1.3x that
#: of UE 80 alone, and 0.02 of every UE).
CASES: dict[str, list[Any]] = {
    "no-fly disc": [trajopt.NoFly(center=(150.0, 650.0), radius=120.0)],
    "no-fly polygon": [trajopt.NoFly(polygon=[(0, 600), (200, 560), (260, 760), (60, 800)])],
    "path length": [trajopt.MaxPathLength(1700.0)],
    "energy budget": [trajopt.EnergyBudget(36_000.0)],
    "QoS floor": [trajopt.MinRate(0.04, users=[80, 23])],
    "zone + energy": [
        trajopt.NoFly(center=(150.0, 650.0), radius=120.0),
        trajopt.EnergyBudget(36_000.0),
    ],
    "QoS floor, UE 80": [trajopt.MinRate(0.0253, users=[80])],
    "QoS, every UE": [trajopt.MinRate(0.02)],
    "floor + length": [trajopt.MinRate(0.0253, users=[80]), trajopt.MaxPathLength(1700.0)],
}
#: Constrained / free time the targets allow, and the DP's absolute budget target [s].
RATIO_TARGET = 2.0
DP_BUDGET_TARGET_S = 0.3


def interleaved(
    a: Callable[[], Any], b: Callable[[], Any], repeat: int
) -> tuple[harness.Measurement, harness.Measurement]:
    """``repeat`` samples of ``a`` and ``b``, alternating (after one untimed run of each),
    each with its untimed run's result."""
    ra, rb = a(), b()
    sa, sb = [], []
    for _ in range(repeat):
        sa.append(harness.sample(a)[0])
        sb.append(harness.sample(b)[0])
    return harness.Measurement.of(sa, result=ra), harness.Measurement.of(sb, result=rb)


def cost_parts(res: trajopt.Result) -> dict[str, Any]:
    """What a run's time went to: its solver iterations (IPOPT's, or SCA's subproblems), its
    stages, and the time of its grid start (the DP, or the search for a path that meets the
    floors) [s]."""
    stats = res.stats
    return {
        "iterations": res.iterations,
        "stages": stats.get("n_stages", len(stats.get("stages", ()) or ())),
        "start_s": stats.get("dp_time_s"),
    }


def _parts(con: dict[str, Any], free: dict[str, Any]) -> str:
    """The constrained and free runs' iterations, and the constrained run's start time."""
    if con["iterations"] is None:
        return ""
    start = "" if con["start_s"] is None else f", start {con['start_s']:.2f} s"
    return f"  (it {con['iterations']}/{free['iterations']}{start})"


def _outcome(res: trajopt.Result) -> str:
    """What the run ended with: its objective and whether it kept the constraints, or its
    status when it has no objective (a failure is a status, not the end of the benchmark)."""
    if res.objective is None:
        return f"no J ({res.status})"
    return f"J = {res.objective:.6g}, kept: {res.constraints_ok}"


def _chosen_cases(names: str) -> dict[str, list[Any]]:
    """The cases of a comma-separated list of names, in its order; an unknown name lists the
    valid ones."""
    chosen = [n.strip() for n in names.split(",") if n.strip()]
    unknown = [n for n in chosen if n not in CASES]
    if unknown:
        raise SystemExit(f"unknown case(s) {unknown}; valid: {', '.join(CASES)}")
    return {n: CASES[n] for n in chosen}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        parents=[harness.common_parser("timed runs of each solve (default 11; --quick 3)")],
    )
    p.add_argument("--methods", default=None, help="comma-separated methods to time (default: all)")
    p.add_argument(
        "--cases", default=None, help="comma-separated case names to time (default: all)"
    )
    args = p.parse_args(argv)
    cases = CASES if args.cases is None else _chosen_cases(args.cases)
    repeat = args.repeat or (3 if args.quick else 11)
    chosen = list(METHODS) if args.methods is None else args.methods.split(",")
    for name in chosen:
        get_method(name)  # an unknown name lists the valid ones
    sc = trajopt.make_scenario(0)
    trajopt.solve(sc, "dp")  # the channel, built once and shared
    print(harness.environment_line())
    records: list[dict[str, Any]] = []
    for name, method in METHODS.items():
        if name not in chosen or (name != "dp" and args.quick and args.methods is None):
            continue
        free_fn = lambda name=name: trajopt.solve(sc, name, "pf", 240.0)  # noqa: E731
        for case, cons in cases.items():
            prob = trajopt.Problem(sc, 240.0, "pf", cons)
            why = method.refusal(prob)
            if why is not None:
                print(f"{name:6s} {case:15s} refuses ({why})")
                continue
            fn = lambda prob=prob, name=name: trajopt.solve(prob, name)  # noqa: E731
            con, free = interleaved(fn, free_fn, repeat)
            ratio = con.ratio(free)
            res = con.result
            parts = cost_parts(res), cost_parts(free.result)
            budget = name == "dp" and any(not isinstance(c, trajopt.NoFly) for c in cons)
            ok = con.median <= DP_BUDGET_TARGET_S if budget else ratio <= RATIO_TARGET
            print(
                f"{name:6s} {case:15s} {harness.fmt_stats(con)}  free "
                f"{harness.fmt_stats(free)}  {ratio:5.2f}x  "
                f"{'ok' if ok else 'MISSED'}  {_outcome(res)}{_parts(*parts)}"
            )
            records.append(
                {
                    "method": name,
                    "case": case,
                    "constrained": con,
                    "free": free,
                    "ratio": ratio,
                    "target_met": ok,
                    "parts": {"constrained": parts[0], "free": parts[1]},
                }
            )
    harness.write_json(args.json, {"environment": harness.environment(), "cases": records})
    return 0 if all(r["target_met"] for r in records) else 1


if __name__ == "__main__":
    sys.exit(main())
