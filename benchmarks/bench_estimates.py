"""Request estimates against measurement: what :func:`trajopt.util.limits.estimate_request`
says a solve takes, beside what it took.

The estimate refuses requests that would run for hours (``--max-seconds``, one hour by
default) or need more memory than the limit; it is an order of magnitude (iterations vary
with the network), so this script reports, for a few requests of each method, the measured
wall time of ``trajopt.solve`` (one run after a warm-up of the same request, so that imports
and cached builds do not count), its estimate and their ratio, and the estimated memory.
Target: every ratio of estimate to measurement within [1/5, 5]. It prints the numbers and
whether the target is met; it asserts nothing about time. ``--city`` measures the requests of
the ``city`` preset instead (``docs/scaling.md``), each once and cold (its builds counted, as
the estimate counts them): about two minutes on 2 cores.

    python benchmarks/bench_estimates.py [--quick | --city] [--json out.json]
"""

from __future__ import annotations

import argparse
import math
from typing import Any

import harness

import trajopt
from trajopt.problem.presets import get_preset
from trajopt.util.limits import estimate_request

TARGET = 5.0

#: (method, options, objective) of the requests measured; ``--quick`` keeps the first of each
#: method. pf's stage runs in NumPy in the waypoint NLP and the OCP, the others' in CasADi.
CASES: list[tuple[str, dict[str, Any], str]] = [
    ("dp", {}, "pf"),
    ("dp", {"spacing": 25.0}, "pf"),
    ("dp", {"spacing": 10.0}, "pf"),
    ("mip", {}, "pf"),
    ("ipopt", {}, "pf"),
    ("ipopt", {"warm_start": "line"}, "pf"),
    ("ipopt", {}, "sum"),
    ("sca", {}, "pf"),
    ("ocp", {}, "pf"),
    ("ocp", {"transcription": "trapezoidal"}, "pf"),
    ("ocp", {"h": 1.0}, "pf"),
    ("ocp", {"substeps": 20}, "pf"),
    ("sca", {"formulation": "ocp"}, "pf"),
]
#: The city's requests: its rows of ``trajopt compare`` but the MIP (refused at 50 m).
CITY_CASES: list[tuple[str, dict[str, Any], str]] = [
    ("dp", {}, "pf"),
    ("ipopt", {}, "pf"),
    ("ipopt", {"kinematic": True, "max_iter": 500}, "pf"),
    ("sca", {"model": "second"}, "pf"),
    ("ocp", {"transcription": "trapezoidal"}, "pf"),
    ("ocp", {}, "pf"),
]
T = 240.0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n")[0],
        parents=[harness.common_parser(repeat=False)],
    )
    parser.add_argument("--city", action="store_true", help="the city preset's requests")
    args = parser.parse_args(argv)
    if args.city:
        city = get_preset("city")
        sc, t_mission, cases = city.scenario(), city.T, CITY_CASES
    else:
        sc, t_mission, cases = trajopt.make_scenario(0), T, CASES
    seen: set[str] = set()
    rows = []
    print(harness.environment_line())
    print(f"{'request':<42}{'measured':>11}{'estimate':>11}{'ratio':>8}{'memory':>12}")
    for method, options, objective in cases:
        if args.quick and method in seen:
            continue
        seen.add(method)
        est = estimate_request(sc, t_mission, method, options, objective)
        if not args.city:  # warm-up: imports, cached builds
            trajopt.solve(sc, method, objective, t_mission, **options)
        measured, _ = harness.sample(
            lambda m=method, o=options, j=objective: trajopt.solve(
                sc, m, j, t_mission, max_seconds=math.inf, **o
            )
        )
        ratio = est.seconds / measured
        label = " ".join(
            [
                method,
                *([str(options)] if options else []),
                *([objective] if objective != "pf" else []),
            ]
        )
        rows.append({"request": label, "measured_s": measured, "estimate_s": est.seconds,
                     "ratio": ratio, "estimate_bytes": est.total_bytes})  # fmt: skip
        print(
            f"{label:<42}{harness.fmt_time(measured):>11}{harness.fmt_time(est.seconds):>11}"
            f"{ratio:>8.2f}{harness.fmt_mib(est.total_bytes):>12}"
        )
    met = all(1 / TARGET <= r["ratio"] <= TARGET for r in rows)
    print(f"target: every ratio within [1/{TARGET:g}, {TARGET:g}]: {'met' if met else 'NOT met'}")
    harness.write_json(args.json, {"environment": harness.environment(), "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
