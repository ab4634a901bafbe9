"""Writes ``fixed_height_nlp.json``: the fixed-height answers of ipopt and sca on tiny networks,
the reference ``test_altitude_nlp.py`` holds them to bit for bit (run from ``tests/`` with the
repository on the path: ``python data/fixed_height_nlp.py data/fixed_height_nlp.json``)."""

from __future__ import annotations

import json
import sys

from problems import tiny_grid_scenario

import trajopt

#: ``(method, objective, scenario overrides)`` of every case.
CASES = [
    ("ipopt", "pf", {}),
    ("ipopt", "p5", {}),
    ("sca", "pf", {}),
    ("sca", "p5", {}),
    ("ipopt", "pf", {"uav_link": "mixture", "antenna": "dipole", "backhaul": True}),
    ("sca", "sum", {"uav_link": "mixture", "antenna": "dipole", "backhaul": True}),
]


def main(path: str) -> None:
    out = []
    for method, obj, over in CASES:
        sc = tiny_grid_scenario(1, n_nodes=4, **over)
        r = trajopt.solve(sc, method, obj, 6 * sc.delta)
        out.append({"method": method, "objective": obj, "scenario": over, "value": r.objective,
                    "waypoints": r.waypoints.tolist(), "iterations": r.iterations})  # fmt: skip
    with open(path, "w") as f:
        json.dump(out, f, indent=1)


if __name__ == "__main__":
    main(sys.argv[1])
