r"""Benchmark of the joint DP of two UAVs on the paper's grid, against the one-UAV DP.

Run from the repository root::

    python benchmarks/bench_fleet.py [--repeat N] [--quick] [--json PATH]

The paper's network (``make_scenario(seed=0)``: 4 MBSs, 100 UEs), T = 240 s, objective
``pf``, the 13 x 13 grid (169 nodes, N = 30): two UAVs from (0, 0) and (1000, 0) to
(1000, 1000) and (0, 1000), kept 50 m apart, give 28,561 joint states and 81 joint moves.

What is timed (``harness.interleaved``: both calls once a round, the order alternating,
Python's GC off during each; one untimed warm-up round first):

* **joint**: ``trajopt.solve(fleet, "dp", "pf", 240)``, the whole call: the joint
  rewards (both UAVs' rates at every pair of nodes), the joint recursion and rollout, the
  exact evaluation and the fleet's verdicts (separation, each UAV's kinematics). Its
  stages (``build_time``: the joint grid and rewards; ``solve_time``: the recursion) are
  reported from the results. Target: <= 1 s median on 2 cores.
* **single**: ``trajopt.solve(one, "dp", "pf", 240)`` for UAV 0 alone, the baseline of
  the ratio (the same network and grid, the same channel cache state: warm after the
  warm-up round).
* **coordinate**: ``trajopt.solve(fleet, "dp-coordinate", "pf", 240)``, the heuristic on
  the same two UAVs (its time, its gap to the joint DP, asserted never above it).

Honesty checks (asserted): the joint optimum on the reference network of the tests
(``tests/data/network.json``) equals ``beyond.json``'s two-UAV optimum to 1e-9 relative;
the joint result keeps the separation as flown; the objective ``solve`` reports equals the
recursion's value to 1e-9 relative.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import harness
from harness import Comparison

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import trajopt
from trajopt.model.scenario import Scenario

T_MISSION = 240.0
OBJECTIVE = "pf"
TARGET_S = 1.0
UAVS = [
    {"start": [0.0, 0.0], "destination": [1000.0, 1000.0]},
    {"start": [1000.0, 0.0], "destination": [0.0, 1000.0]},
]
DATA = harness.REPO_ROOT / "tests" / "data"


def check_reference() -> float:
    """The joint optimum on the tests' reference network against ``beyond.json``."""
    ref = json.loads((DATA / "beyond.json").read_text())["two_uavs"]["joint_dp_T240_pf"]
    net = json.loads((DATA / "network.json").read_text())
    uavs = [
        {"start": s, "destination": d}
        for s, d in zip(ref["starts"], ref["destinations"], strict=True)
    ]
    sc = Scenario(mbs=net["mbs"], ue=net["ue"], uavs=uavs, separation=ref["separation_m"])
    got = trajopt.solve(sc, "dp", OBJECTIVE, T_MISSION).objective
    assert got is not None and math.isclose(got, ref["objective"], rel_tol=1e-9), got
    return got


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        parents=[harness.common_parser("timed rounds (default 11; --quick 3)")],
    )
    args = parser.parse_args(argv)
    repeat = args.repeat or (3 if args.quick else 11)
    print(harness.environment_line())
    ref = check_reference()
    print(f"reference: joint optimum {ref:.12g} = beyond.json's (1e-9 relative)")

    one = trajopt.make_scenario(seed=0)
    fleet = one.replace(uavs=UAVS)
    runs = harness.interleaved(
        {
            "joint": lambda: trajopt.solve(fleet, "dp", OBJECTIVE, T_MISSION),
            "single": lambda: trajopt.solve(one, "dp", OBJECTIVE, T_MISSION),
            "coordinate": lambda: trajopt.solve(fleet, "dp-coordinate", OBJECTIVE, T_MISSION),
        },
        repeat,
    )
    res = runs["joint"].result
    assert res.ok and res.stats["separation"]["satisfied"], res.stats["separation"]
    assert math.isclose(res.objective, res.stats["dp_value"], rel_tol=1e-9)
    ratio = Comparison("joint DP (2 UAVs) vs one-UAV DP", runs["joint"], runs["single"])
    spread = harness.paired_ratios(runs["joint"], runs["single"])
    print(
        f"paper grid, {res.stats['n_joint_states']} joint states x "
        f"{res.stats['n_joint_moves']} joint moves, N = {res.n_steps}"
    )
    print(f"  joint  solve(): {harness.fmt_stats(runs['joint'])}")
    print(f"         build {harness.fmt_time(res.build_time)}, recursion "
          f"{harness.fmt_time(res.solve_time)} (first run)")  # fmt: skip
    print(f"  single solve(): {harness.fmt_stats(runs['single'])}")
    print(f"  {ratio.line()}")
    heur = runs["coordinate"].result
    assert heur.objective <= res.objective + 1e-9 * abs(res.objective)  # never above the DP
    print(f"  dp-coordinate solve(): {harness.fmt_stats(runs['coordinate'])}, "
          f"J {heur.objective:.10g} ({(heur.objective - res.objective) / abs(res.objective):+.3%}"
          f" vs the joint DP, {heur.stats['n_sweeps']} sweeps)")  # fmt: skip
    print(f"  per-round ratio: {harness.fmt_spread(spread)}")
    met = runs["joint"].median <= TARGET_S
    print(f"  target joint <= {TARGET_S:g} s median: {'met' if met else 'NOT met'}")
    harness.write_json(
        args.json,
        {
            "environment": harness.environment(),
            "reference_objective": ref,
            "joint": runs["joint"],
            "single": runs["single"],
            "coordinate": runs["coordinate"],
            "coordinate_gap_rel": (heur.objective - res.objective) / abs(res.objective),
            "ratio": ratio,
            "paired_ratios": spread,
            "joint_build_s": res.build_time,
            "joint_recursion_s": res.solve_time,
            "target_s": TARGET_S,
            "target_met": met,
        },
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
