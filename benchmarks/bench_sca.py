"""Benchmark of the ``sca`` method (successive convexification, SCvx) against ``ipopt-warm``.

Run::

    python benchmarks/bench_sca.py                 # paper scenario + 30 networks
    python benchmarks/bench_sca.py --networks 8    # fewer networks
    python benchmarks/bench_sca.py --quick         # paper scenario + 3 networks
    python benchmarks/bench_sca.py --json out.json
    python benchmarks/bench_sca.py --acceptance smoothed   # the ratio test alone

Cases (T = 240 s, objective ``pf`` unless ``--objective``): the paper scenario
(``make_scenario(seed=0)``: 4 MBSs, 100 UEs) and ``--networks`` seeded networks
(``make_scenario(seed=s)``, s = 1..n, the paper's sizes). On each, in the same run and
interleaved so that load on the machine hits them alike (the cases' order reversed on
every other network):

* ``ipopt-warm``: ``trajopt.solve(sc, "ipopt", warm_start="dp")``;
* ``sca-second``, ``sca-first``: ``trajopt.solve(sc, "sca", model=...)`` from the DP;
* with ``--ocp``: ``ocp-trap`` (the ``ocp`` method, double integrator, trapezoidal, h = 2 s)
  and ``sca-ocp`` (``formulation="ocp"``, the same programme and start); their gain is
  over their start (the DP's Bezier curve drawn into the limits), on the continuous metric;
* with ``--cvxpy-path``: ``sca-cvxpy``, ``sca-second`` with its subproblems through CVXPY's
  ``problem.solve`` (:data:`trajopt.solvers.cvxpy_compiled.ENABLED` off; the same steps),
  against the direct Clarabel path the other SCA rows use (with ``--ocp`` also
  ``sca-ocp-cvxpy`` against ``sca-ocp``); printed as the per-network ratio of the whole
  solves, direct over CVXPY's path (median, quartiles, range).

Reported per method: the gain of the exact objective over the DP, ``(J - J_DP) / |J_DP|``
(median, min), iterations (IPOPT's summed over its stages; SCA's subproblems), wall time
of the whole call (DP start included; each timed by ``harness.sample``, GC off), and
for SCA the time per subproblem (CVXPY's data refill + the conic solve) and per
iteration (the wall time over the subproblems). One untimed warm-up call per method
builds the cached structures (CasADi functions, the CVXPY problem and its
canonicalisation) first. For SCA also: whether the exact objective of its accepted
iterates (the start first) is monotone (``mono``: the runs where it is) and how many steps
the exact filter rejected (``exact rej``, median); ``--acceptance`` sets SCA's rule
(``exact``, the default, or ``smoothed``).

Targets: median gain of ``sca-second`` at least half of ``ipopt-warm``'s; never below
the DP (no negative gain, no ``below_reference``); median time at most 5x
``ipopt-warm``'s. The script prints the numbers and whether each target is met.
"""

from __future__ import annotations

import argparse
import itertools
import math
import statistics
import sys
from pathlib import Path
from typing import Any

import harness

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import trajopt

T = 240.0
#: The methods benchmarked: name -> (registry method, options).
CASES: dict[str, tuple[str, dict[str, Any]]] = {
    "ipopt-warm": ("ipopt", {"warm_start": "dp"}),
    "sca-second": ("sca", {"model": "second"}),
    "sca-first": ("sca", {"model": "first"}),
}
#: The OCP cases (``--ocp``): the OCP method and sca on the same programme and start.
OCP_CASES: dict[str, tuple[str, dict[str, Any]]] = {
    "ocp-trap": ("ocp", {"transcription": "trapezoidal"}),
    "sca-ocp": ("sca", {"formulation": "ocp", "model": "second"}),
}

#: The CVXPY-path case (``--cvxpy-path``): sca-second without the direct Clarabel path.
CVXPY_PATH_CASES: dict[str, tuple[str, dict[str, Any]]] = {
    "sca-cvxpy": ("sca", {"model": "second"}),
}
#: With ``--ocp`` as well: sca-ocp without it.
OCP_CVXPY_PATH_CASES: dict[str, tuple[str, dict[str, Any]]] = {
    "sca-ocp-cvxpy": OCP_CASES["sca-ocp"],
}
#: Each CVXPY-path case and the direct-path case it is the baseline of.
DIRECT_OF = {"sca-cvxpy": "sca-second", "sca-ocp-cvxpy": "sca-ocp"}


def _monotone(stats: dict[str, Any]) -> bool | None:
    """Whether the exact J of the start and the accepted iterates never falls (None: not
    an SCA run). A None J (an OCP point outside the limits) ranks below every number."""
    if "history" not in stats:
        return None
    js = [stats.get("start_objective")]
    js += [h["objective"] for h in stats["history"] if h["accepted"]]
    ranked = [(-math.inf if j is None else j) for j in js]
    return all(b >= a for a, b in itertools.pairwise(ranked))


def run_one(
    sc: trajopt.Scenario, name: str, objective: str, acceptance: str = "exact"
) -> dict[str, Any]:
    """One timed solve: the record of ``name`` on ``sc``."""
    method, options = {**CASES, **OCP_CASES, **CVXPY_PATH_CASES, **OCP_CVXPY_PATH_CASES}[name]
    if method == "sca":
        options = {**options, "acceptance": acceptance}
    from trajopt.solvers import cvxpy_compiled

    direct = cvxpy_compiled.ENABLED
    cvxpy_compiled.ENABLED = direct and name not in DIRECT_OF
    try:
        wall, res = harness.sample(lambda: trajopt.solve(sc, method, objective, T, **options))
    finally:
        cvxpy_compiled.ENABLED = direct
    st = res.stats
    iters = res.iterations or 0
    return {
        "monotone": _monotone(st),
        "rejected_exact": st.get("n_rejected_exact"),
        "final_stop": st.get("final_stop"),
        "status": str(res.status),
        "objective": res.objective,
        "gain": st.get("gain_over_reference"),
        "iterations": iters,
        "time_s": wall,
        "per_subproblem_s": st.get("time_per_subproblem_s"),
        "per_iteration_s": wall / iters if iters else None,
    }


def _median(values: list[float | None]) -> float:
    vals = [v for v in values if v is not None]
    return statistics.median(vals) if vals else float("nan")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n")[0], parents=[harness.common_parser(repeat=False)]
    )
    parser.add_argument("--networks", type=harness.positive_int, default=30,
                        help="seeded networks besides the paper scenario (30)")  # fmt: skip
    parser.add_argument("--objective", default="pf", help="per-step objective (pf)")
    parser.add_argument(
        "--ocp", action="store_true", help="also sca-ocp against the ocp method (slower)"
    )
    parser.add_argument("--cvxpy-path", action="store_true",
                        help="also sca-second through CVXPY's per-solve path")  # fmt: skip
    parser.add_argument("--acceptance", default="exact", choices=("exact", "smoothed"),
                        help="SCA's step acceptance rule (exact)")  # fmt: skip
    args = parser.parse_args(argv)
    n_net = 3 if args.quick else args.networks
    print(harness.environment_line())
    scenarios = {"paper": trajopt.make_scenario(seed=0)}
    scenarios.update({f"seed{s}": trajopt.make_scenario(seed=s) for s in range(1, n_net + 1)})

    cases = {**CASES, **(OCP_CASES if args.ocp else {}),
             **(CVXPY_PATH_CASES if args.cvxpy_path else {}),
             **(OCP_CVXPY_PATH_CASES if args.cvxpy_path and args.ocp else {})}  # fmt: skip
    for method, options in cases.values():  # warm-up: build the caches
        extra = {"acceptance": args.acceptance} if method == "sca" else {}
        trajopt.solve(scenarios["paper"], method, args.objective, T, **options, **extra)

    records: dict[str, dict[str, dict[str, Any]]] = {}
    for i, (key, sc) in enumerate(scenarios.items()):
        order = list(cases) if i % 2 == 0 else list(cases)[::-1]  # load hits every case alike
        done = {name: run_one(sc, name, args.objective, args.acceptance) for name in order}
        records[key] = {name: done[name] for name in cases}
        row = "  ".join(
            f"{name} {r['gain']:+.4%} {r['iterations']:4d} it {harness.fmt_time(r['time_s'])}"
            for name, r in records[key].items()
        )
        print(f"{key:>7}  {row}", flush=True)

    print(f"\nT = {T:g} s, {args.objective}; paper scenario + {n_net} networks; "
          f"SCA acceptance {args.acceptance}")  # fmt: skip
    head = (f"{'method':<12}{'gain paper':>11}{'median':>10}{'min':>10}{'iters':>7}"
            f"{'time med':>10}{'per subpb':>12}{'per iter':>12}{'mono':>7}"
            f"{'exact rej':>10}")  # fmt: skip
    print(head + "\n" + "-" * len(head))
    summary: dict[str, dict[str, Any]] = {}
    for name in cases:
        rs = [records[k][name] for k in scenarios]
        gains = [r["gain"] for r in rs]
        summary[name] = {
            "gain_paper": records["paper"][name]["gain"],
            "gain_median": _median(gains),
            "gain_min": min(g for g in gains if g is not None),
            "iterations_median": _median([r["iterations"] for r in rs]),
            "time_median_s": _median([r["time_s"] for r in rs]),
            "time_paper_s": records["paper"][name]["time_s"],
            "per_subproblem_median_s": _median([r["per_subproblem_s"] for r in rs]),
            "per_iteration_median_s": _median([r["per_iteration_s"] for r in rs]),
            "below_reference": sum(r["status"] == "below_reference" for r in rs),
            "monotone": sum(r["monotone"] is True for r in rs),
            "rejected_exact_median": _median([r["rejected_exact"] for r in rs]),
            "statuses": sorted({r["status"] for r in rs}),
        }
        s = summary[name]
        per_sub = s["per_subproblem_median_s"]
        mono = f"{s['monotone']}/{len(rs)}" if rs[0]["monotone"] is not None else "-"
        rej = s["rejected_exact_median"]
        print(
            f"{name:<12}{s['gain_paper']:>+11.4%}{s['gain_median']:>+10.4%}{s['gain_min']:>+10.4%}"
            f"{s['iterations_median']:>7.0f}{harness.fmt_time(s['time_median_s']):>10}"
            f"{(harness.fmt_ms(per_sub) if per_sub == per_sub else '-'):>12}"
            f"{harness.fmt_ms(s['per_iteration_median_s']):>12}{mono:>7}"
            f"{(f'{rej:.0f}' if rej == rej else '-'):>10}  {','.join(s['statuses'])}"
        )

    for base, subject in DIRECT_OF.items():
        if base in cases:
            keys = list(scenarios)
            ratio = harness.paired_ratios(
                harness.Measurement.of(records[k][subject]["time_s"] for k in keys),
                harness.Measurement.of(records[k][base]["time_s"] for k in keys),
            )
            summary[subject]["time_over_cvxpy_path"] = ratio
            print(f"{subject} / {base}, whole solves: {harness.fmt_spread(ratio)}")

    ip, sca = summary["ipopt-warm"], summary["sca-second"]
    ratio = sca["time_median_s"] / ip["time_median_s"]
    targets = {
        "median gain >= half of ipopt-warm's": sca["gain_median"] >= 0.5 * ip["gain_median"],
        "never below the DP": all(
            summary[m]["gain_min"] >= 0 and not summary[m]["below_reference"]
            for m in ("sca-second", "sca-first")
        ),
        f"median time <= 5x ipopt-warm's ({ratio:.2f}x)": ratio <= 5.0,
    }
    if args.ocp:
        so, oc = summary["sca-ocp"], summary["ocp-trap"]
        targets["sca-ocp: median gain over its start >= half of the ocp method's"] = (
            so["gain_median"] >= 0.5 * oc["gain_median"]
        )
    print()
    for text, ok in targets.items():
        print(f"{'met ' if ok else 'MISSED'}  {text}")
    harness.write_json(args.json, {
        "environment": harness.environment(), "T": T, "objective": args.objective,
        "acceptance": args.acceptance,
        "networks": n_net, "records": records, "summary": summary,
        "targets": {k: bool(v) for k, v in targets.items()},
    })  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
