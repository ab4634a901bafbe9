"""Benchmark of the core pipeline: rate map + exact grid DP (issue 2, *Benchmark*).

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

What is timed (``time.perf_counter``, one untimed warm-up run first, then the
median, min and max over the repeats):

* **pipeline**: a fresh ``Channel(scenario)`` (not the cached ``channel_for``), the
  rates at every grid node and the per-node rewards (``GridProblem.build``), the
  backward Bellman recursion and the forward rollout (``bellman``).
* **solve()**: the public ``trajopt.solve(scenario, "dp", "pf", T=240)`` call, which
  also evaluates the waypoints exactly (discrete and continuous metrics). Timed twice:
  with the channel cache warm (what a user sees on a second call) and with
  ``channel_for.cache_clear()`` before every call (cold channel).
* **baseline**: a straightforward, unvectorised implementation written below in
  plain Python (``math`` and lists, no NumPy in the hot loops): MBS -> UE powers by a
  loop over UE-MBS pairs, then a Python loop over UAV positions and, inside, over UEs
  and transmitters for the association, SIR and round-robin rates; then a Bellman
  recursion with Python loops over steps, nodes and actions, and the rollout.
  Constants of the path loss are hoisted out of the loops so the baseline is not a
  straw man. It runs in full on both cases by default (about 6-15 s per run on the
  ``fine`` case, so it is timed 3 times there, without a warm-up run: pure-Python
  loops have no caches or first-call costs to warm). On a slower machine,
  ``--baseline-steps K`` runs only the last K of the N Bellman steps on the ``fine``
  case and extrapolates that time linearly to N steps (every step visits every node
  and action, so each costs the same); the output then says so.

Honesty checks (asserted, relative 1e-9): first, the baseline itself against the
reference vectors committed with the tests (``tests/data/values.json`` and
``network.json`` beside it, or ``--reference PATH``: ``pf`` at three UAV positions and
the T = 240 s DP optimum, for the ``hata`` and ``fspl`` UAV links); then, per case,
the baseline rewards equal the vectorised ones at every node; the baseline optimum
equals the DP optimum (with ``--baseline-steps K``: the baseline value function
``J_{N-K}`` equals the DP's ``values[N - K]`` at every node, with the same set of
unreachable nodes); the objective ``trajopt.solve`` reports equals the DP optimum.

Peak memory is measured in a child process (``subprocess`` running this file with a
hidden flag, started before the case's timings while the parent is small), so the
parent's allocations do not count. Reported: the child's peak RSS after one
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
import json
import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
import tracemalloc
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import trajopt
from trajopt.channel import Channel, channel_for
from trajopt.formulations.grid import ACTIONS, GridProblem
from trajopt.objectives import get_objective
from trajopt.scenario import Scenario
from trajopt.solvers.dp import DPSolution, bellman

T_MISSION = 240.0
OBJECTIVE = "pf"
SEED = 0
RTOL = 1e-9
MIB = 1024.0**2
GIB = 1024.0**3
#: The reference vectors the tests use, located from this file (``<repo>/benchmarks``)
#: so the default holds wherever the repository is cloned and the script is started.
REFERENCE_VALUES = Path(__file__).resolve().parents[1] / "tests" / "data" / "values.json"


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


# --------------------------------------------------------------------------- vectorised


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


# --------------------------------------------------------------------------- baseline


def _loss_coefficients(model: str, sc: Scenario, h_tx: float) -> tuple[float, float, float]:
    """Path loss as ``L = a + b log10(d * scale)`` [dB], ``d`` the 3D distance in metres.

    Hata suburban (d in km) or FSPL (d in m), written out from docs/model.md
    independently of ``trajopt.channel``.
    """
    f = sc.carrier_mhz
    if model == "hata":
        lf = math.log10(f)
        a_hm = (1.1 * lf - 0.7) * sc.h_ue - (1.56 * lf - 0.8)
        lhb = math.log10(h_tx)
        a = 69.55 + 26.16 * lf - 13.82 * lhb - a_hm - 2.0 * math.log10(f / 28.0) ** 2 - 5.4
        return a, 44.9 - 6.55 * lhb, 1e-3
    if model == "fspl":
        return 20.0 * math.log10(f) - 27.55, 20.0, 1.0
    raise ValueError(f"baseline knows uav_link 'hata' and 'fspl'; got {model!r}")


def naive_mbs_powers(sc: Scenario) -> list[list[float]]:
    """Power [mW] received by each UE from each MBS, ``K`` lists of ``M``, by loops."""
    a, b, scale = _loss_coefficients("hata", sc, sc.h_mbs)
    dh2 = (sc.h_mbs - sc.h_ue) ** 2
    out = []
    for ux, uy in sc.ue.tolist():
        row = []
        for mx, my in sc.mbs.tolist():
            d = math.sqrt((ux - mx) ** 2 + (uy - my) ** 2 + dh2)
            row.append(10.0 ** ((sc.p_mbs_dbm - (a + b * math.log10(d * scale))) / 10.0))
        out.append(row)
    return out


def naive_rewards(
    sc: Scenario, s_mbs: list[list[float]], positions: Sequence[Sequence[float]]
) -> list[float]:
    """Per-step ``pf`` objective ``sum_k log10 R_k`` at each UAV position, by loops.

    For each position: UAV -> UE powers, strongest transmitter (lowest index on
    ties, MBSs before the UAV), SIR against the sum of every other transmitter,
    cell sizes, round-robin rates ``log2(1 + SIR) / N_cell``.
    """
    a, b, scale = _loss_coefficients(sc.uav_link, sc, sc.h_uav)
    dh2 = (sc.h_uav - sc.h_ue) ** 2
    ues = sc.ue.tolist()
    n_tx = sc.n_mbs + 1
    out = []
    for x, y in positions:
        serving = []
        sirs = []
        for k, (ux, uy) in enumerate(ues):
            d = math.sqrt((x - ux) ** 2 + (y - uy) ** 2 + dh2)
            s_uav = 10.0 ** ((sc.p_uav_dbm - (a + b * math.log10(d * scale))) / 10.0)
            powers = [*s_mbs[k], s_uav]
            best = 0
            for j in range(1, n_tx):
                if powers[j] > powers[best]:
                    best = j
            interference = 0.0
            for j in range(n_tx):
                if j != best:
                    interference += powers[j]
            serving.append(best)
            sirs.append(powers[best] / interference)
        counts = [0] * n_tx
        for s in serving:
            counts[s] += 1
        c = 0.0
        for s, sir in zip(serving, sirs, strict=True):
            c += math.log10(math.log2(1.0 + sir) / counts[s])
        out.append(c)
    return out


@dataclass
class NaiveGrid:
    """The DP grid rebuilt by hand: ``n x n`` nodes, node ``g = ix * n + iy``."""

    n: int
    coords: list[float]
    moves: list[tuple[int, int]]
    start: int
    destination: int

    @classmethod
    def of(cls, sc: Scenario) -> NaiveGrid:
        lo, hi = sc.flight_square
        h = sc.grid_spacing
        n = math.floor((hi - lo) / h + 1e-9) + 1
        coords = [lo + h * i for i in range(n)]
        reach = sc.v_max * sc.delta * (1 + 1e-12)
        moves = [(dx, dy) for dx, dy in ACTIONS.tolist() if math.hypot(dx, dy) * h <= reach]

        def node(p: tuple[float, float]) -> int:
            ix, iy = (round((v - lo) / h) for v in p)
            return ix * n + iy

        return cls(n, coords, moves, node(sc.start), node(sc.destination))

    def positions(self) -> list[tuple[float, float]]:
        return [(x, y) for x in self.coords for y in self.coords]


def naive_bellman(
    grid: NaiveGrid, rewards: list[float], n_steps: int, steps: int | None = None
) -> tuple[list[float], list[int] | None]:
    """Backward recursion with Python loops over steps, nodes and actions.

    Parameters
    ----------
    steps
        Run only the last ``steps`` of the ``n_steps`` steps (``None``: all, then roll out).

    Returns
    -------
    values : list of float
        ``J_{n_steps - steps}`` at every node (``J_0`` when ``steps`` is None).
    path : list of int or None
        Optimal node sequence (only after the full recursion).
    """
    n, moves = grid.n, grid.moves
    n_run = n_steps if steps is None else min(steps, n_steps)
    ninf = -math.inf
    nxt = [ninf] * (n * n)
    nxt[grid.destination] = 0.0
    policy: list[list[int]] = []
    for _ in range(n_run):
        cur = [ninf] * (n * n)
        act = [0] * (n * n)
        for ix in range(n):
            for iy in range(n):
                best, best_a = ninf, 0
                for a, (dx, dy) in enumerate(moves):
                    jx, jy = ix + dx, iy + dy
                    if 0 <= jx < n and 0 <= jy < n:
                        v = nxt[jx * n + jy]
                        if v > best:
                            best, best_a = v, a
                g = ix * n + iy
                cur[g] = rewards[g] + best
                act[g] = best_a
        policy.append(act)
        nxt = cur
    if steps is not None:
        return nxt, None
    policy.reverse()  # policy[i] is the action table of step i
    path = [grid.start]
    for i in range(n_steps):
        g = path[-1]
        dx, dy = moves[policy[i][g]]
        path.append((g // n + dx) * n + (g % n + dy))
    return nxt, path


def baseline_pipeline(
    sc: Scenario, steps: int | None, stages: dict[str, float] | None = None
) -> tuple[list[float], list[float], list[int] | None]:
    """The unvectorised pipeline: MBS powers, rewards at every node, Bellman.

    Returns the rewards, the value function (``J_0``, or ``J_{N-steps}``) and the path.
    """
    n_steps = sc.steps(T_MISSION)
    t0 = time.perf_counter()
    grid = NaiveGrid.of(sc)
    s_mbs = naive_mbs_powers(sc)
    rewards = naive_rewards(sc, s_mbs, grid.positions())
    t1 = time.perf_counter()
    values, path = naive_bellman(grid, rewards, n_steps, steps)
    t2 = time.perf_counter()
    if stages is not None:
        stages["channel+grid+rates"] = t1 - t0
        stages["bellman"] = t2 - t1
    return rewards, values, path


def check_baseline_reference(values_path: Path) -> dict[str, float]:
    """Validate the baseline itself against the reference vectors (docs/model.md).

    For the network of ``network.json`` (beside ``values_path``) and the UAV links
    ``hata`` and ``fspl``: the baseline ``pf`` at the reference UAV positions and its DP
    optimum (T = 240 s, the paper's grid) must match ``values.json`` to ``RTOL``.
    Returns the largest relative errors.

    Raises
    ------
    FileNotFoundError
        If ``values_path`` or the ``network.json`` beside it is missing: the files are
        part of the repository, so their absence is an error, not a reason to skip.
    """
    network_path = values_path.with_name("network.json")
    for path in (values_path, network_path):
        if not path.is_file():
            raise FileNotFoundError(f"reference vectors not found: {path}")
    ref = json.loads(values_path.read_text())["network_results"]
    net = json.loads(network_path.read_text())
    worst = {"pf_at_positions_max_rel_err": 0.0, "dp_optimum_max_rel_err": 0.0}
    for key, link in (("omni-hata", "hata"), ("fspl", "fspl")):
        sc = Scenario(mbs=net["mbs"], ue=net["ue"], uav_link=link)
        s_mbs = naive_mbs_powers(sc)
        at = ref[key]["rates_at_positions"]
        pf = naive_rewards(sc, s_mbs, at["positions"])
        for got, want in zip(pf, at["pf"], strict=True):
            worst["pf_at_positions_max_rel_err"] = max(
                worst["pf_at_positions_max_rel_err"], _rel_err(got, want)
            )
        grid = NaiveGrid.of(sc)
        values, _ = naive_bellman(
            grid, naive_rewards(sc, s_mbs, grid.positions()), sc.steps(T_MISSION)
        )
        worst["dp_optimum_max_rel_err"] = max(
            worst["dp_optimum_max_rel_err"],
            _rel_err(values[grid.start], ref[key]["dp_T240_pf"]["objective"]),
        )
    for name, err in worst.items():
        assert err <= RTOL, f"baseline disagrees with the reference vectors: {name} = {err:.3g}"
    return worst


# --------------------------------------------------------------------------- timing


def stats(samples: Sequence[float]) -> dict[str, Any]:
    """Median, min, max [s] and the number of repeats."""
    return {
        "median_s": statistics.median(samples),
        "min_s": min(samples),
        "max_s": max(samples),
        "repeat": len(samples),
    }


def time_it(
    fn: Callable[[dict[str, float]], Any], repeat: int, warmup: bool = True
) -> tuple[dict[str, Any], dict[str, dict[str, Any]], Any]:
    """Run ``fn(stages)`` once untimed (if ``warmup``), then ``repeat`` timed times.

    Returns the total statistics, per-stage statistics and the warm-up's result.
    """
    result = fn({}) if warmup else None
    totals: list[float] = []
    per_stage: dict[str, list[float]] = {}
    for _ in range(repeat):
        st: dict[str, float] = {}
        t0 = time.perf_counter()
        out = fn(st)
        totals.append(time.perf_counter() - t0)
        if result is None:
            result = out
        del out  # free this run's arrays before the next one, as a caller would
        for k, v in st.items():
            per_stage.setdefault(k, []).append(v)
    return stats(totals), {k: stats(v) for k, v in per_stage.items()}, result


def _rel_err(a: float, b: float) -> float:
    return abs(a - b) / max(abs(a), abs(b), 1e-300)


def check_rewards(naive: list[float], vec: np.ndarray) -> float:
    """Max relative difference of the rewards; asserts it is below ``RTOL``."""
    err = float(np.max(np.abs(np.asarray(naive) - vec) / np.maximum(np.abs(vec), 1e-300)))
    assert err <= RTOL, f"baseline rewards differ from trajopt's: max rel err {err:.3g}"
    return err


def check_values(naive: list[float], vec: np.ndarray) -> float:
    """Max relative difference of two value functions (same ``-inf`` pattern asserted)."""
    nv = np.asarray(naive)
    fin = np.isfinite(vec)
    assert np.array_equal(fin, np.isfinite(nv)), "baseline and DP disagree on reachable nodes"
    assert fin.any(), "no reachable node to compare"
    err = float(np.max(np.abs(nv[fin] - vec[fin]) / np.abs(vec[fin]).clip(1e-300)))
    assert err <= RTOL, f"baseline value function differs from the DP: max rel err {err:.3g}"
    return err


def time_solve(sc: Scenario, repeat: int, cold: bool) -> tuple[dict[str, Any], float]:
    """Time ``trajopt.solve``; ``cold`` clears the channel cache before every call."""

    def run(_: dict[str, float]) -> float:
        if cold:
            channel_for.cache_clear()
        res = trajopt.solve(sc, "dp", OBJECTIVE, T=T_MISSION)
        assert res.ok, res.message
        return float(res.objective)

    total, _, value = time_it(run, repeat)
    return total, value


# --------------------------------------------------------------------------- memory


def _vm_hwm_bytes() -> int | None:
    """This process's peak RSS from ``/proc/self/status`` (``VmHWM``), or None off Linux.

    Unlike ``ru_maxrss``, ``VmHWM`` belongs to the address space, so it starts afresh
    at ``exec`` instead of inheriting the forking parent's high-water mark.
    """
    try:
        text = Path("/proc/self/status").read_text()
    except OSError:
        return None
    for line in text.splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) * 1024
    return None


def memory_child(case_name: str) -> None:
    """Body of the child process: peak memory of one pipeline run, printed as JSON."""
    sc = case_scenario(CASES[case_name])
    gc.collect()
    unit = _maxrss_unit()
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * unit
    hwm_base = _vm_hwm_bytes()
    vectorised_pipeline(sc)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * unit
    hwm_peak = _vm_hwm_bytes()
    gc.collect()
    tracemalloc.start()
    vectorised_pipeline(sc)
    tm_peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    out = {
        "maxrss_baseline_bytes": base,
        "maxrss_peak_bytes": peak,
        "maxrss_increase_bytes": peak - base,
        "tracemalloc_peak_bytes": tm_peak,
    }
    if hwm_base is not None and hwm_peak is not None:
        out |= {
            "vmhwm_baseline_bytes": hwm_base,
            "vmhwm_peak_bytes": hwm_peak,
            "vmhwm_increase_bytes": hwm_peak - hwm_base,
        }
    print(json.dumps(out))


def _maxrss_unit() -> int:
    """``ru_maxrss`` is in kilobytes on Linux, bytes on macOS."""
    return 1 if sys.platform == "darwin" else 1024


def measure_memory(case_name: str) -> dict[str, Any]:
    """Run :func:`memory_child` in a fresh interpreter and collect its report."""
    proc = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), "--_memory-child", case_name],
        capture_output=True,
        text=True,
        check=False,
    )
    if proc.returncode != 0:
        raise RuntimeError(f"memory child for {case_name!r} failed:\n{proc.stderr}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * _maxrss_unit()
    out["rusage_children_maxrss_bytes"] = children
    # Primary numbers: VmHWM where available (Linux), else ru_maxrss.
    key = "vmhwm" if "vmhwm_peak_bytes" in out else "maxrss"
    out["source"] = key
    out["peak_bytes"] = out[f"{key}_peak_bytes"]
    out["increase_bytes"] = out[f"{key}_increase_bytes"]
    return out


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
    print(
        f"   memory, child process, one pipeline run ({mem['source']}): peak RSS "
        f"{mem['peak_bytes'] / MIB:.1f} MiB absolute, {mem['increase_bytes'] / MIB:.1f} MiB "
        f"above the child's post-import mark; tracemalloc peak (Python + NumPy buffers) "
        f"{mem['tracemalloc_peak_bytes'] / MIB:.1f} MiB"
    )
    print(
        f"   memory, ru_maxrss: child {mem['maxrss_peak_bytes'] / MIB:.1f} MiB "
        f"(+{mem['maxrss_increase_bytes'] / MIB:.1f} MiB), parent RUSAGE_CHILDREN "
        f"{mem['rusage_children_maxrss_bytes'] / MIB:.1f} MiB (both absolute; on Linux "
        f"ru_maxrss also carries the high-water mark of the forked parent from before exec)"
    )

    vec, vec_stages, (gp, sol) = time_it(lambda st: vectorised_pipeline(sc, st), repeat)
    print(
        f"   {gp.grid.n} x {gp.grid.n} = {gp.grid.n_nodes} nodes, "
        f"{gp.grid.actions.shape[0]} actions, N = {n_steps}, DP optimum J = {sol.value:.10g}"
    )
    _print_stats("pipeline (fresh Channel + rates + Bellman + rollout)", vec)
    for k, v in vec_stages.items():
        _print_stats(f"  stage {k}", v)

    solve_warm, solve_value = time_solve(sc, solve_repeat, cold=False)
    _print_stats("trajopt.solve() incl. exact evaluation, channel cached", solve_warm)
    solve_cold, _ = time_solve(sc, solve_repeat, cold=True)
    _print_stats("trajopt.solve() incl. exact evaluation, cache cleared", solve_cold)
    solve_err = _rel_err(solve_value, sol.value)
    assert solve_err <= RTOL, f"solve() objective {solve_value} != DP optimum {sol.value}"

    full = baseline_steps is None or baseline_steps >= n_steps
    steps = None if full else baseline_steps
    base, base_stages, (rewards, values, path) = time_it(
        lambda st: baseline_pipeline(sc, steps, st), baseline_repeat, warmup=baseline_warmup
    )
    checks: dict[str, Any] = {"rewards_max_rel_err": check_rewards(rewards, gp.rewards)}
    if full:
        value = values[gp.start]
        checks["optimum_rel_err"] = _rel_err(value, sol.value)
        assert checks["optimum_rel_err"] <= RTOL, f"baseline optimum {value} != DP {sol.value}"
        checks["same_path"] = path == sol.path.tolist()
        checks["optimum_baseline"] = value
        base_total = base
        note = "baseline run in full"
    else:
        checks["value_function_step"] = n_steps - steps
        checks["value_function_max_rel_err"] = check_values(values, sol.values[n_steps - steps])
        scale = n_steps / steps
        bell = {k: v * scale for k, v in base_stages["bellman"].items() if k.endswith("_s")}
        bell["repeat"] = base_stages["bellman"]["repeat"]
        base_stages["bellman (extrapolated)"] = bell
        rates_s = base_stages["channel+grid+rates"]
        # Rates run in full; Bellman extrapolated per repeat, so combine the medians.
        base_total = {k: rates_s[k] + bell[k] if k.endswith("_s") else rates_s[k] for k in rates_s}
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

    ratio = vec["median_s"] / base_total["median_s"]
    ratios = {
        "pipeline": ratio,
        "rates": (vec_stages["channel"]["median_s"] + vec_stages["grid+rates"]["median_s"])
        / base_stages["channel+grid+rates"]["median_s"],
        "bellman": vec_stages["bellman+rollout"]["median_s"]
        / base_stages["bellman (extrapolated)" if not full else "bellman"]["median_s"],
    }
    print(
        "   ratios vectorised / baseline (medians): "
        + ", ".join(f"{k} {v:.3g} (x{1 / v:.0f} faster)" for k, v in ratios.items())
    )

    targets = {"time_ok": vec["median_s"] <= case.target_s, "target_s": case.target_s}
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
        "pipeline_stages": vec_stages,
        "solve_warm_channel": solve_warm,
        "solve_cold_channel": solve_cold,
        "baseline": base_total,
        "baseline_stages": base_stages,
        "baseline_note": note,
        "ratios_vectorised_over_baseline": ratios,
        "checks": checks,
        "memory": mem,
        "targets": targets,
    }


def _print_stats(label: str, s: dict[str, Any]) -> None:
    print(
        f"   {label:<58s} median {_ms(s['median_s'])}  min {_ms(s['min_s'])}  "
        f"max {_ms(s['max_s'])}  (n = {s['repeat']})"
    )


def _ms(seconds: float) -> str:
    return f"{seconds * 1e3:10.3f} ms"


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
    for name, r in results.items():
        sc, mem, tg = r["scenario"], r["memory"], r["targets"]
        ok = tg["time_ok"] and tg.get("memory_ok", True)
        print(
            f"{name:<6} {sc['n_nodes']:>6} {sc['n_steps']:>4} "
            f"{_short(r['pipeline']['median_s']):>11} {_short(tg['target_s']):>8} "
            f"{'yes' if ok else 'NO':>3} {_short(r['solve_warm_channel']['median_s']):>11} "
            f"{_short(r['baseline']['median_s']):>11} "
            f"{r['ratios_vectorised_over_baseline']['pipeline']:>8.2g} "
            f"{mem['peak_bytes'] / MIB:>6.0f} MiB {mem['increase_bytes'] / MIB:>6.0f} MiB "
            f"{mem['tracemalloc_peak_bytes'] / MIB:>5.0f} MiB"
        )
    print(
        "peak RSS = child process's RSS high-water mark (VmHWM), absolute; RSS+ = the same "
        "minus its post-import mark;\ntracemalloc = peak of Python/NumPy allocations; "
        "solve() with the channel cache warm; ok = time (and memory) targets met."
    )


def _short(seconds: float) -> str:
    return f"{seconds * 1e3:.3g} ms" if seconds < 1 else f"{seconds:.3g} s"


def _git_commit() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            check=True,
        )
    except (OSError, subprocess.CalledProcessError):
        return None
    return out.stdout.strip()


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeat", type=int, default=None, help="timed runs, paper case (21)")
    p.add_argument("--repeat-large", type=int, default=None, help="timed runs, fine case (5)")
    p.add_argument(
        "--baseline-repeat",
        type=int,
        default=None,
        help="timed baseline runs (paper: as --repeat; fine: 3, --quick 1)",
    )
    p.add_argument(
        "--baseline-steps",
        type=int,
        default=None,
        help="fine case: run only the last K Bellman steps of the baseline and "
        "extrapolate linearly to N (default: the full recursion)",
    )
    p.add_argument("--quick", action="store_true", help="fewer repeats (5 / 2 / 1)")
    p.add_argument("--cases", nargs="+", choices=list(CASES), default=list(CASES))
    p.add_argument(
        "--reference",
        type=Path,
        default=REFERENCE_VALUES,
        help="values.json of the reference vectors (network.json must sit beside it), to "
        "validate the baseline (default tests/data/values.json of the repository)",
    )
    p.add_argument("--json", type=Path, default=None, help="write the numbers to this file")
    p.add_argument("--_memory-child", dest="memory_child", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.memory_child is not None:
        memory_child(args.memory_child)
        return 0

    repeat = args.repeat or (5 if args.quick else 21)
    repeat_large = args.repeat_large or (2 if args.quick else 5)
    for name, v in (("--repeat", repeat), ("--repeat-large", repeat_large)):
        if v < 1:
            p.error(f"{name} must be >= 1")
    if args.baseline_steps is not None and args.baseline_steps < 1:
        p.error("--baseline-steps must be >= 1")

    print(
        f"trajopt {trajopt.__version__}, numpy {np.__version__}, Python "
        f"{platform.python_version()}, {os.cpu_count()} CPUs, load average "
        f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}"
    )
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
    if args.json is not None:
        payload = {
            "commit": _git_commit(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "cpu_count": os.cpu_count(),
            "loadavg_end": os.getloadavg(),
            "argv": list(sys.argv[1:] if argv is None else argv),
            "baseline_reference_check": reference,
            "cases": results,
        }
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(payload, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
