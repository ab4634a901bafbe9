"""Request estimates against measurement: what :func:`trajopt.util.limits.estimate_request`
says a solve takes, beside what it took.

The estimate refuses requests that would run for hours (``--max-seconds``, one hour by
default) or need more memory than the limit; it is an order of magnitude (iterations vary
with the network), so this script reports, for a few requests of each method, the measured
wall time of ``trajopt.solve`` (one run after a warm-up of the same request, so that imports
and cached builds do not count), its estimate and their ratio, and the estimated memory.
Target: every ratio of estimate to measurement within [1/5, 5]. It prints the numbers and
whether the target is met; it asserts nothing about time.

    python benchmarks/bench_estimates.py [--quick] [--json out.json]
"""

from __future__ import annotations

import argparse
from typing import Any

import harness

import trajopt
from trajopt.util.limits import estimate_request

TARGET = 5.0

#: (method, options) of the requests measured; ``--quick`` keeps the first of each method.
CASES: list[tuple[str, dict[str, Any]]] = [
    ("dp", {}),
    ("dp", {"spacing": 25.0}),
    ("dp", {"spacing": 10.0}),
    ("mip", {}),
    ("ipopt", {}),
    ("ipopt", {"warm_start": "line"}),
    ("sca", {}),
    ("ocp", {}),
    ("ocp", {"transcription": "trapezoidal"}),
    ("ocp", {"h": 1.0}),
    ("ocp", {"substeps": 20}),
    ("sca", {"formulation": "ocp"}),
]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n")[0],
        parents=[harness.common_parser(repeat=False)],
    )
    args = parser.parse_args(argv)
    sc = trajopt.make_scenario(0)
    seen: set[str] = set()
    rows = []
    print(harness.environment_line())
    print(f"{'request':<42}{'measured':>11}{'estimate':>11}{'ratio':>8}{'memory':>12}")
    for method, options in CASES:
        if args.quick and method in seen:
            continue
        seen.add(method)
        est = estimate_request(sc, 240.0, method, options)
        trajopt.solve(sc, method, **options)  # warm-up: imports, cached programmes
        measured, _ = harness.sample(lambda m=method, o=options: trajopt.solve(sc, m, **o))
        ratio = est.seconds / measured
        label = f"{method} {options}" if options else method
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
