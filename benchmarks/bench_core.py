"""Benchmark of the core pipeline: rate map + exact grid DP.

Run from the repository root::

    python benchmarks/bench_core.py [--repeat N] [--repeat-large N] [--quick] [--json PATH]

Two cases, both on the paper scenario (``make_scenario(0, "fixed", n_mbs=4, n_ue=100)``,
T = 240 s, per-step objective ``pf``):

``paper``
    The paper's grid: 100 m spacing over [-100, 1100]^2 (13 x 13 = 169 nodes),
    delta = 8 s, N = 30. Target: <= 5 ms median for the pipeline.
``fine``
    ``Scenario.replace(grid_spacing=10.0, delta=0.8)``: 121 x 121 = 14 641 nodes,
    N = 300. Targets: <= 2 s median and <= 2 GiB peak memory.

What is timed (``harness.timed``: one untimed warm-up run first, then the median, min
and max over the repeats, Python's GC off during each run):

* **pipeline**: a fresh ``Channel(scenario)`` (not the cached ``channel_for``), the
  rates at every grid node and the per-node rewards (``GridProblem.build``), the
  backward Bellman recursion and the forward rollout (``bellman``).
* **solve()**: the public ``trajopt.solve(scenario, "dp", "pf", T=240)`` call, which
  also evaluates the waypoints exactly (discrete and continuous metrics). Timed twice:
  with the channel cache warm (what a user sees on a second call) and with
  ``channel_for.cache_clear()`` before every call (cold channel).
* **baseline**: the pure-Python implementation of ``baseline_core.py`` (``math`` and
  lists, no NumPy in the hot loops). It runs in full on both cases by default (about
  6-15 s per run on the ``fine`` case, so it is timed 3 times there, without a warm-up
  run: pure-Python loops have no caches or first-call costs to warm). On a slower
  machine, ``--baseline-steps K`` runs only the last K of the N Bellman steps on the
  ``fine`` case and extrapolates that time linearly to N steps (every step visits every
  node and action, so each costs the same); the output then says so.

Honesty checks (asserted, relative 1e-9): first, the baseline itself against the
reference vectors committed with the tests (``tests/data/values.json`` and
``network.json`` beside it, or ``--reference PATH``: ``pf`` at three UAV positions and
the T = 240 s DP optimum, for the ``hata`` and ``fspl`` UAV links); then, per case,
the baseline rewards equal the vectorised ones at every node; the baseline optimum
equals the DP optimum (with ``--baseline-steps K``: the baseline value function
``J_{N-K}`` equals the DP's ``values[N - K]`` at every node, with the same set of
unreachable nodes); the objective ``trajopt.solve`` reports equals the DP optimum.

Peak memory is measured in a child process (``harness.run_function`` running
:func:`memory_child`, started before the case's timings while the parent is small), so
the parent's allocations do not count. Reported: the child's peak RSS after one
pipeline run (``VmHWM`` of ``/proc/self/status`` on Linux, else ``ru_maxrss``),
absolute and minus its mark after imports and scenario set-up; the same from
``ru_maxrss`` and from the parent's ``RUSAGE_CHILDREN`` after the child exits (on
Linux ``ru_maxrss`` survives ``exec``, so it can carry the forking parent's mark);
and the ``tracemalloc`` peak of a second run in the same child (NumPy reports its
buffers to tracemalloc: the peak of Python + NumPy allocations, without the
interpreter and libraries). The 2 GiB target is checked against the absolute peak RSS.
"""

from __future__ import annotations

import argparse
import gc
import sys
import time
import tracemalloc
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import harness
from baseline_core import (
    REFERENCE_VALUES,
    RTOL,
    baseline_pipeline,
    check_baseline_reference,
    check_rewards,
    check_values,
    rel_err,
)
from harness import GIB, MIB, Comparison, Measurement

import trajopt
from trajopt.formulations.grid import GridProblem
from trajopt.model.channel import Channel, channel_for
from trajopt.model.scenario import Scenario
from trajopt.problem.objectives import get_objective
from trajopt.solvers.dp import DPSolution, bellman

T_MISSION = 240.0
OBJECTIVE = "pf"
SEED = 0


@dataclass(frozen=True)
class Case:
    """A benchmark case: scenario overrides and targets.

    Attributes
    ----------
    name : str
    overrides : dict
        Passed to ``Scenario.replace``.
    target_s : float
        Target median of the pipeline [s].
    target_peak_bytes : float or None
        Target peak memory of one pipeline run [bytes] (None: no target).
    """

    name: str
    overrides: dict[str, float]
    target_s: float
    target_peak_bytes: float | None


CASES: dict[str, Case] = {
    "paper": Case("paper", {}, 5e-3, None),
    "fine": Case("fine", {"grid_spacing": 10.0, "delta": 0.8}, 2.0, 2.0 * GIB),
}


def paper_scenario() -> Scenario:
    """The paper's network: fixed layout, seed 0, 4 MBSs, 100 UEs, Table I defaults."""
    return trajopt.make_scenario(SEED, "fixed", n_mbs=4, n_ue=100)


def case_scenario(case: Case) -> Scenario:
    """The scenario of ``case``."""
    sc = paper_scenario()
    return sc.replace(**case.overrides) if case.overrides else sc


# --------------------------------------------------------------------------- code under test


def vectorised_pipeline(
    sc: Scenario, stages: dict[str, float] | None = None
) -> tuple[GridProblem, DPSolution]:
    """Fresh channel + rates at every node + Bellman + rollout, as ``trajopt`` does it.

    Parameters
    ----------
    sc
        The scenario.
    stages
        If given, filled with the time of each stage [s]: ``channel``,
        ``grid+rates``, ``bellman+rollout``.
    """
    obj = get_objective(OBJECTIVE)
    t0 = time.perf_counter()
    ch = Channel(sc)
    t1 = time.perf_counter()
    gp = GridProblem.build(sc, sc.steps(T_MISSION), lambda nodes: obj(ch.rates(nodes)))
    t2 = time.perf_counter()
    sol = bellman(gp)
    t3 = time.perf_counter()
    if stages is not None:
        stages["channel"] = t1 - t0
        stages["grid+rates"] = t2 - t1
        stages["bellman+rollout"] = t3 - t2
    return gp, sol


def time_solve(sc: Scenario, repeat: int, cold: bool) -> Measurement:
    """Time ``trajopt.solve``; ``cold`` clears the channel cache before every call.

    The result of the measurement is the objective ``solve`` reports.
    """

    def run() -> float:
        if cold:
            channel_for.cache_clear()
        res = trajopt.solve(sc, "dp", OBJECTIVE, T=T_MISSION)
        assert res.ok, res.message
        return float(res.objective)

    return harness.timed(run, repeat)


# --------------------------------------------------------------------------- memory


def memory_child(probe: Any, case_name: str) -> dict[str, Any]:
    """Body of the memory child (``harness.run_function``): one pipeline run, then tracemalloc.

    The post-import mark is taken after the scenario is set up; the peak right after
    the first run, before the traced second run (tracing costs memory of its own).
    """
    sc = case_scenario(CASES[case_name])
    gc.collect()
    probe.mark()
    vectorised_pipeline(sc)
    probe.peak()
    gc.collect()
    tracemalloc.start()
    vectorised_pipeline(sc)
    tm_peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return {"tracemalloc_peak_bytes": tm_peak}


def measure_memory(case_name: str) -> dict[str, Any]:
    """Run :func:`memory_child` in a fresh interpreter; its marks as a dict."""
    m = harness.run_function(__file__, "memory_child", case_name)
    out: dict[str, Any] = {
        "maxrss_baseline_bytes": m.maxrss_mark_bytes,
        "maxrss_peak_bytes": m.maxrss_peak_bytes,
        "maxrss_increase_bytes": m.maxrss_peak_bytes - m.maxrss_mark_bytes,
        "tracemalloc_peak_bytes": m.extra["tracemalloc_peak_bytes"],
    }
    if m.source == "vmhwm":
        out |= {
            "vmhwm_baseline_bytes": m.mark_bytes,
            "vmhwm_peak_bytes": m.peak_bytes,
            "vmhwm_increase_bytes": m.increase_bytes,
        }
    out |= {
        "rusage_children_maxrss_bytes": m.children_maxrss_bytes,
        "source": m.source,  # primary numbers: VmHWM where available (Linux), else ru_maxrss
        "peak_bytes": m.peak_bytes,
        "increase_bytes": m.increase_bytes,
    }
    return out


def print_memory(mem: dict[str, Any]) -> None:
    """The two memory lines of a case."""
    print(
        f"   memory, child process, one pipeline run ({mem['source']}): peak RSS "
        f"{harness.fmt_mib(mem['peak_bytes'])} absolute, "
        f"{harness.fmt_mib(mem['increase_bytes'])} above the child's post-import mark; "
        f"tracemalloc peak (Python + NumPy buffers) "
        f"{harness.fmt_mib(mem['tracemalloc_peak_bytes'])}"
    )
    print(
        f"   memory, ru_maxrss: child {harness.fmt_mib(mem['maxrss_peak_bytes'])} "
        f"(+{harness.fmt_mib(mem['maxrss_increase_bytes'])}), parent RUSAGE_CHILDREN "
        f"{harness.fmt_mib(mem['rusage_children_maxrss_bytes'])} (both absolute; on Linux "
        f"ru_maxrss also carries the high-water mark of the forked parent from before exec)"
    )


# --------------------------------------------------------------------------- driver


def run_case(
    case: Case,
    repeat: int,
    baseline_repeat: int,
    baseline_warmup: bool,
    baseline_steps: int | None,
    solve_repeat: int,
) -> dict[str, Any]:
    """Time one case (pipeline, solve(), baseline), check it, measure its memory."""
    sc = case_scenario(case)
    n_steps = sc.steps(T_MISSION)
    print(f"\n== case {case.name}: grid_spacing = {sc.grid_spacing:g} m, delta = {sc.delta:g} s")
    mem = measure_memory(case.name)  # first, while this process is still small
    print_memory(mem)

    vec = harness.timed(lambda st: vectorised_pipeline(sc, st), repeat, stages=True)
    gp, sol = vec.result
    print(
        f"   {gp.grid.n} x {gp.grid.n} = {gp.grid.n_nodes} nodes, "
        f"{gp.grid.actions.shape[0]} actions, N = {n_steps}, DP optimum J = {sol.value:.10g}"
    )
    _print_stats("pipeline (fresh Channel + rates + Bellman + rollout)", vec)
    for k, v in vec.stages.items():
        _print_stats(f"  stage {k}", v)

    solve_warm = time_solve(sc, solve_repeat, cold=False)
    _print_stats("trajopt.solve() incl. exact evaluation, channel cached", solve_warm)
    solve_cold = time_solve(sc, solve_repeat, cold=True)
    _print_stats("trajopt.solve() incl. exact evaluation, cache cleared", solve_cold)
    solve_value = solve_warm.result
    solve_err = rel_err(solve_value, sol.value)
    assert solve_err <= RTOL, f"solve() objective {solve_value} != DP optimum {sol.value}"

    full = baseline_steps is None or baseline_steps >= n_steps
    steps = None if full else baseline_steps
    base = harness.timed(
        lambda st: baseline_pipeline(sc, T_MISSION, steps, st),
        baseline_repeat,
        warmup=1 if baseline_warmup else 0,
        stages=True,
    )
    rewards, values, path = base.result
    base_stages = dict(base.stages)
    checks: dict[str, Any] = {"rewards_max_rel_err": check_rewards(rewards, gp.rewards)}
    if full:
        value = values[gp.start]
        checks["optimum_rel_err"] = rel_err(value, sol.value)
        assert checks["optimum_rel_err"] <= RTOL, f"baseline optimum {value} != DP {sol.value}"
        checks["same_path"] = path == sol.path.tolist()
        checks["optimum_baseline"] = value
        base_total = base
        base_bellman = base_stages["bellman"]
        note = "baseline run in full"
    else:
        checks["value_function_step"] = n_steps - steps
        checks["value_function_max_rel_err"] = check_values(values, sol.values[n_steps - steps])
        scale = n_steps / steps
        base_bellman = base_stages["bellman"].scaled(scale)
        base_stages["bellman (extrapolated)"] = base_bellman
        # Rates run in full; Bellman extrapolated per repeat, so combine the medians.
        base_total = base_stages["channel+grid+rates"] + base_bellman
        note = (
            f"baseline Bellman timed on the last {steps} of N = {n_steps} steps and "
            f"extrapolated linearly (x {scale:g}); baseline rates in full"
        )
    checks["solve_objective_rel_err"] = solve_err
    _print_stats("baseline (pure Python loops)", base_total)
    for k, v in base_stages.items():
        _print_stats(f"  stage {k}", v)
    print(f"   note: {note}")
    print(
        "   checks: "
        + ", ".join(
            f"{k} = {v:.3g}" if k.endswith("rel_err") else f"{k} = {v}" for k, v in checks.items()
        )
    )

    comparisons = [
        Comparison("pipeline", vec, base_total),
        Comparison(
            "rates",
            vec.stages["channel"] + vec.stages["grid+rates"],
            base_stages["channel+grid+rates"],
        ),
        Comparison("bellman", vec.stages["bellman+rollout"], base_bellman),
    ]
    print("   ratios vectorised / baseline (medians):")
    for c in comparisons:
        print(f"     {c.line()}")

    targets = {"time_ok": vec.median <= case.target_s, "target_s": case.target_s}
    if case.target_peak_bytes is not None:
        targets["target_peak_bytes"] = case.target_peak_bytes
        targets["memory_ok"] = mem["peak_bytes"] <= case.target_peak_bytes
    return {
        "scenario": {
            "seed": SEED,
            "layout": "fixed",
            "n_mbs": sc.n_mbs,
            "n_ue": sc.n_ue,
            "T_s": T_MISSION,
            "objective": OBJECTIVE,
            "grid_spacing_m": sc.grid_spacing,
            "delta_s": sc.delta,
            "n_nodes": gp.grid.n_nodes,
            "n_actions": int(gp.grid.actions.shape[0]),
            "n_steps": n_steps,
        },
        "dp_optimum": sol.value,
        "pipeline": vec,
        "pipeline_stages": dict(vec.stages),
        "solve_warm_channel": solve_warm,
        "solve_cold_channel": solve_cold,
        "baseline": base_total,
        "baseline_stages": base_stages,
        "baseline_note": note,
        "ratios_vectorised_over_baseline": {c.label: c.ratio for c in comparisons},
        "checks": checks,
        "memory": mem,
        "targets": targets,
    }


def _print_stats(label: str, m: Measurement) -> None:
    print(f"   {label:<58s} {harness.fmt_stats(m, lambda s: harness.fmt_ms(s, 10))}")


def print_table(results: dict[str, dict[str, Any]]) -> None:
    """The compact summary table."""
    print("\n== summary (medians; ratio = vectorised / baseline)")
    head = (
        f"{'case':<6} {'nodes':>6} {'N':>4} {'pipeline':>11} {'target':>8} {'ok':>3} "
        f"{'solve()':>11} {'baseline':>11} {'ratio':>8} "
        f"{'peak RSS':>10} {'RSS+':>10} {'tracemal':>9}"
    )
    print(head)
    print("-" * len(head))
    short = harness.fmt_time
    for name, r in results.items():
        sc, mem, tg = r["scenario"], r["memory"], r["targets"]
        ok = tg["time_ok"] and tg.get("memory_ok", True)
        print(
            f"{name:<6} {sc['n_nodes']:>6} {sc['n_steps']:>4} "
            f"{short(r['pipeline'].median):>11} {short(tg['target_s']):>8} "
            f"{'yes' if ok else 'NO':>3} {short(r['solve_warm_channel'].median):>11} "
            f"{short(r['baseline'].median):>11} "
            f"{r['ratios_vectorised_over_baseline']['pipeline']:>8.2g} "
            f"{mem['peak_bytes'] / MIB:>6.0f} MiB {mem['increase_bytes'] / MIB:>6.0f} MiB "
            f"{mem['tracemalloc_peak_bytes'] / MIB:>5.0f} MiB"
        )
    print(
        "peak RSS = child process's RSS high-water mark (VmHWM), absolute; RSS+ = the same "
        "minus its post-import mark;\ntracemalloc = peak of Python/NumPy allocations; "
        "solve() with the channel cache warm; ok = time (and memory) targets met."
    )


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        parents=[harness.common_parser("timed runs, paper case (21; --quick 5)")],
    )
    pos = harness.positive_int
    p.add_argument("--repeat-large", type=pos, default=None, help="timed runs, fine case (5)")
    p.add_argument(
        "--baseline-repeat",
        type=pos,
        default=None,
        help="timed baseline runs (paper: as --repeat; fine: 3, --quick 1)",
    )
    p.add_argument(
        "--baseline-steps",
        type=pos,
        default=None,
        help="fine case: run only the last K Bellman steps of the baseline and "
        "extrapolate linearly to N (default: the full recursion)",
    )
    p.add_argument("--cases", nargs="+", choices=list(CASES), default=list(CASES))
    p.add_argument(
        "--reference",
        type=Path,
        default=REFERENCE_VALUES,
        help="values.json of the reference vectors (network.json must sit beside it), to "
        "validate the baseline (default tests/data/values.json of the repository)",
    )
    args = p.parse_args(argv)
    repeat = args.repeat or (5 if args.quick else 21)
    repeat_large = args.repeat_large or (2 if args.quick else 5)

    print(harness.environment_line())
    try:
        reference = check_baseline_reference(args.reference)
    except FileNotFoundError as exc:
        p.error(str(exc))
    print(
        "baseline vs reference vectors (hata, fspl; pf at 3 positions, DP optimum): "
        + ", ".join(f"{k} = {v:.3g}" for k, v in reference.items())
    )
    results: dict[str, dict[str, Any]] = {}
    for name in args.cases:
        large = name == "fine"
        base_rep = args.baseline_repeat or ((1 if args.quick else 3) if large else repeat)
        results[name] = run_case(
            CASES[name],
            repeat=repeat_large if large else repeat,
            baseline_repeat=base_rep,
            baseline_warmup=not large,
            baseline_steps=args.baseline_steps if large else None,
            solve_repeat=repeat_large if large else repeat,
        )
    print_table(results)
    env = harness.environment()
    env["loadavg_end"] = env.pop("loadavg")
    harness.write_json(
        args.json,
        env
        | {
            "argv": list(sys.argv[1:] if argv is None else argv),
            "baseline_reference_check": reference,
            "cases": results,
        },
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
