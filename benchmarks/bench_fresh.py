"""Speed on networks nothing was tuned on: the NLP and OCP pipelines against straightforward
CasADi baselines, on networks the benchmark draws afresh (``docs/scaling.md``).

The networks are ``make_scenario(seed)`` (4 MBSs, 100 UEs, Table I) for seeds drawn by a
``numpy.random.Generator`` seeded with ``--draw`` from a range no test, study or other
benchmark uses, so that no default, tolerance or cache was ever fitted to them. Per network,
each pipeline and its baseline run once, one after the other (the order alternating from one
network to the next, so that load on the machine hits both alike):

* **nlp**: ``trajopt.solve(sc, "ipopt", "pf", 240)`` (DP start, continuation) against the
  baseline of ``bench_nlp.py``: the DP, then one IPOPT solve with its default options and the
  exact Hessian of the smoothed rate at beta = 1/dB, positions in km, an SX stage function
  mapped over the nodes, built from scratch at every call;
* **ocp**: ``trajopt.solve(sc, "ocp", "pf", 240)`` (defaults) against the baseline of
  ``bench_ocp.py``: a double integrator, trapezoidal collocation at h = 2 s, IPOPT's defaults,
  warm from the DP's Bezier curve, the smoothed rate at beta = 1/dB.

Targets: the NLP at most 0.05x its baseline's time and at most 2 ms per IPOPT iteration; the
OCP at most 0.1x its baseline in median and 0.25x at worst; neither gain below its baseline's
(the NLP's on the exact discrete J over the DP, the OCP's on the continuous J over the DP's
Bezier curve). Each pipeline first solves an untimed network of the same sizes, so that what
it builds once per structure is not charged to the first fresh network.

    python benchmarks/bench_fresh.py [--networks 10] [--draw 20261223] [--only nlp,ocp]
                                     [--betas 0.5,2,8] [--json PATH]

``--betas`` measures the NLP pipeline under another continuation schedule (``betas=`` of
``trajopt.solve``), against the same baseline.
"""

from __future__ import annotations

import argparse
import functools
import statistics
import sys
from typing import Any

import bench_nlp
import bench_ocp
import harness
import numpy as np

import trajopt

T = 240.0
OBJECTIVE = "pf"
#: The baselines' one temperature [1/dB] and the NLP baseline's length unit [m] (km).
BASELINE_BETA = 1.0
BASELINE_UNIT = 1000.0
#: Seeds are drawn from this range, which nothing else in the repository uses.
SEED_RANGE = (700_000_000, 800_000_000)
#: The draw of the published table (``docs/scaling.md``).
DEFAULT_DRAW = 20261223
#: Targets: (median, worst) time ratio to the baseline, and ms per IPOPT iteration.
TARGETS = {"nlp": (0.05, 0.05), "ocp": (0.1, 0.25)}
NLP_MS_PER_ITERATION = 2.0
#: A network of the measured sizes that is none of them, solved untimed first.
WARMUP_SEED = SEED_RANGE[0] - 1


def fresh_seeds(draw: int, n: int) -> list[int]:
    """``n`` distinct seeds from :data:`SEED_RANGE`, drawn one by one by
    ``default_rng(draw)``, so that a shorter run measures the first networks of a longer one."""
    rng = np.random.default_rng(draw)
    seeds: list[int] = []
    while len(seeds) < n:
        seed = int(rng.integers(*SEED_RANGE))
        if seed not in seeds:
            seeds.append(seed)
    return seeds


# --------------------------------------------------------------------------- the pipelines
def nlp_pipeline(
    sc: trajopt.Scenario, _reference: None, betas: tuple[float, ...] | None = None
) -> dict[str, Any]:
    options = {} if betas is None else {"betas": betas}
    elapsed, res = harness.sample(lambda: trajopt.solve(sc, "ipopt", OBJECTIVE, T, **options))
    st = res.stats
    ref = st["dp_value"]
    return {
        "time_s": elapsed,
        "status": str(res.status),
        "iterations": res.iterations,
        "ms_per_iteration": 1e3 * st["nlp_time_s"] / max(res.iterations, 1),
        "gain": (res.objective - ref) / abs(ref),
    }


def nlp_baseline(sc: trajopt.Scenario, _reference: None) -> dict[str, Any]:
    out = bench_nlp.naive_solve(sc, unit=BASELINE_UNIT)
    return out | {"ms_per_iteration": 1e3 * out["solve_s"] / max(out["iterations"], 1)}


def dp_bezier(sc: trajopt.Scenario) -> trajopt.Result:
    """The DP's Bezier curve: the OCP baseline's start and both OCP gains' reference."""
    return trajopt.solve(sc, "dp", OBJECTIVE, T, smooth="bezier")


def ocp_pipeline(sc: trajopt.Scenario, bezier: trajopt.Result) -> dict[str, Any]:
    ref = bezier.evaluation.objective_continuous
    elapsed, res = harness.sample(lambda: trajopt.solve(sc, "ocp", OBJECTIVE, T))
    jc = res.evaluation.objective_continuous
    return {
        "time_s": elapsed,
        "status": str(res.status),
        "iterations": res.iterations,
        "gain": (jc - ref) / abs(ref),
        "within": all(
            res.stats.get("within_limits", {}).get(k, False) for k in bench_ocp.LIMIT_KEYS
        ),
    }


def ocp_baseline(sc: trajopt.Scenario, bezier: trajopt.Result) -> dict[str, Any]:
    ref = bezier.evaluation.objective_continuous
    out = bench_ocp.naive_ocp(sc, bezier.trajectory, beta=BASELINE_BETA)
    gain = (out["objective_continuous"] - ref) / abs(ref)
    return out | {"gain": gain, "within": all(out["within"].values())}


#: Per kind: what both sides share on a network (computed once, untimed), the pipeline, the
#: baseline.
PAIRS = {
    "nlp": (lambda sc: None, nlp_pipeline, nlp_baseline),
    "ocp": (dp_bezier, ocp_pipeline, ocp_baseline),
}


# --------------------------------------------------------------------------- the report
def run(
    kind: str, seeds: list[int], betas: tuple[float, ...] | None = None
) -> list[dict[str, Any]]:
    """Every network once through the pipeline and its baseline, the order alternating
    (``betas``: the NLP pipeline's schedule; None, its default)."""
    shared, pipeline, baseline = PAIRS[kind]
    if kind == "nlp":
        pipeline = functools.partial(pipeline, betas=betas)
    warm = trajopt.make_scenario(WARMUP_SEED)
    reference = shared(warm)
    pipeline(warm, reference)
    baseline(warm, reference)
    rows = []
    for i, seed in enumerate(seeds):
        sc = trajopt.make_scenario(seed)
        reference = shared(sc)
        calls = [("pipeline", pipeline), ("baseline", baseline)]
        row: dict[str, Any] = {"seed": seed}
        for name, fn in calls if i % 2 == 0 else calls[::-1]:
            row[name] = fn(sc, reference)
        row["ratio"] = row["pipeline"]["time_s"] / row["baseline"]["time_s"]
        rows.append(row)
        _print_row(kind, row)
    return rows


def _print_row(kind: str, row: dict[str, Any]) -> None:
    p, b = row["pipeline"], row["baseline"]
    extra = ""
    if kind == "nlp":
        extra = f"  {p['ms_per_iteration']:6.2f} / {b['ms_per_iteration']:6.2f} ms/it"
    print(
        f"{kind}  {row['seed']:>10d}  {p['time_s']:7.3f} s {p['iterations']:>4d} it  "
        f"{b['time_s']:7.3f} s {b['iterations']:>4d} it  {row['ratio']:6.3f}x{extra}  "
        f"gain {100 * p['gain']:+.3f} % / {100 * b['gain']:+.3f} %  "
        f"{p['status']} / {b['status']}"
    )


def summarise(kind: str, rows: list[dict[str, Any]]) -> dict[str, Any]:
    ratios = [r["ratio"] for r in rows]
    median_target, worst_target = TARGETS[kind]
    out: dict[str, Any] = {
        "median_ratio": statistics.median(ratios),
        "worst_ratio": max(ratios),
        "gain_never_below": all(r["pipeline"]["gain"] >= r["baseline"]["gain"] for r in rows),
        # a baseline that gains more by leaving the limits between nodes is no fair target
        "below_with_baseline_within": sum(
            r["pipeline"]["gain"] < r["baseline"]["gain"] and r["baseline"].get("within", True)
            for r in rows
        ),
    }
    out["meets_ratio"] = out["median_ratio"] <= median_target and out["worst_ratio"] <= worst_target
    if kind == "nlp":
        per_it = [r["pipeline"]["ms_per_iteration"] for r in rows]
        out["median_ms_per_iteration"] = statistics.median(per_it)
        out["meets_ms_per_iteration"] = max(per_it) <= NLP_MS_PER_ITERATION
    if kind == "ocp":
        out["pipeline_within_limits"] = all(r["pipeline"]["within"] for r in rows)
    return out


def _betas(text: str) -> tuple[float, ...]:
    try:
        betas = tuple(float(b) for b in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"not numbers: {text!r}") from None
    if not all(b > 0 for b in betas):
        raise argparse.ArgumentTypeError(f"every beta must be > 0: {text!r}")
    return betas


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        parents=[harness.common_parser(repeat=False, quick=True)],
    )
    ap.add_argument("--networks", type=harness.positive_int, default=None, help="10; --quick 2")
    ap.add_argument("--draw", type=int, default=DEFAULT_DRAW, help="seed of the seeds' draw")
    ap.add_argument("--only", default="nlp,ocp", help="comma-separated: nlp, ocp")
    ap.add_argument(
        "--betas", type=_betas, default=None, help="the NLP's schedule, e.g. 1,2,8 [1/dB]"
    )
    args = ap.parse_args(argv)
    kinds = [k for k in args.only.split(",") if k]
    unknown = sorted(set(kinds) - set(PAIRS))
    if unknown:
        ap.error(f"--only: unknown {unknown}; valid: {', '.join(PAIRS)}")
    n = args.networks or (2 if args.quick else 10)
    seeds = fresh_seeds(args.draw, n)
    print(harness.environment_line())
    print(f"fresh networks (draw {args.draw}): {seeds}")
    if args.betas is not None:
        print(f"the NLP's schedule: betas = {args.betas}")
    print("kind  seed  pipeline (time, iterations)  baseline  ratio  gains  statuses")
    report: dict[str, Any] = {
        "environment": harness.environment(),
        "seeds": seeds,
        "nlp_betas": args.betas,
    }
    for kind in kinds:
        rows = run(kind, seeds, args.betas)
        summary = summarise(kind, rows)
        report[kind] = {"rows": rows, "summary": summary}
        median_target, worst_target = TARGETS[kind]
        print(
            f"{kind}: median {summary['median_ratio']:.3f}x (target {median_target}x), worst "
            f"{summary['worst_ratio']:.3f}x (target {worst_target}x), gains never below the "
            f"baseline's: {summary['gain_never_below']} (below one that keeps its limits as "
            f"flown: {summary['below_with_baseline_within']})"
        )
        if kind == "ocp":
            kept = sum(r["baseline"]["within"] for r in rows)
            print(f"ocp: the baseline keeps its limits as flown on {kept} of {len(rows)} networks")
        if kind == "nlp":
            print(
                f"nlp: median {summary['median_ms_per_iteration']:.2f} ms per iteration "
                f"(target {NLP_MS_PER_ITERATION} ms at most)"
            )
    harness.write_json(args.json, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
