"""The DP's constraint verdicts against an independent check: random no-fly zones (discs
and convex polygons) and path and energy budgets on random networks.

Each problem is solved in the probe process (:mod:`hostile_runner`); the test judges the
answer itself (:mod:`hostile_oracles`): an optimal path is flown by linear interpolation,
sampled every 0.01 s, and every verdict must agree with the samples, value within their
bounds; an infeasible answer must be one the independent grid search confirms (no path of
the paper's grid keeps every constraint), and a feasible grid search forbids it.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hostile_oracles import contradicts, entries_feasible, flight, judge
from hostile_runner import Worker
from tolerances import TOL

pytestmark = pytest.mark.slow

SEED = 7100
N_PROBLEMS = 40
HOVER_W = 168.49  # P(0) of the default rotary wing (docs/model.md), to scale energy budgets

#: Solved in the probe process: the DP's answer, and the flight as the package samples it
#: against the test's own interpolation of the waypoints.
_SOLVE = """
import json
from hostile_oracles import flight
spec = json.loads(SPEC)
sc = trajopt.Scenario(mbs=spec["mbs"], ue=spec["ue"])
res = trajopt.solve(trajopt.Problem(sc, spec["T"], constraints=spec["constraints"]), "dp")
result = {"status": str(res.status), "ok": res.ok, "dt": res.dt,
          "because": [str(b) for b in res.stats.get("infeasible_because") or ()],
          "verdicts": [v.to_dict() for v in res.verdicts], "waypoints": None, "flown_dev": None}
if res.waypoints is not None:
    f = flight(res.waypoints, res.dt, sc.v_max)
    result["waypoints"] = res.waypoints.tolist()
    result["flown_dev"] = float(np.abs(res.trajectory.sample(f.t) - f.p).max())
"""


def _problem(rng: np.random.Generator) -> dict[str, Any]:
    T = float(rng.choice([160.0, 240.0]))
    constraints: list[dict[str, Any]] = []
    for _ in range(int(rng.integers(1, 4))):
        c = rng.uniform(0.0, 1000.0, 2).round(2)
        r = float(rng.uniform(30.0, 330.0))
        if rng.random() < 0.6:
            constraints.append({"type": "no_fly", "center": c.tolist(), "radius": r})
        else:
            a = np.sort(rng.uniform(0.0, 2 * math.pi, int(rng.integers(3, 7))))
            v = c + r * np.stack([np.cos(a), np.sin(a)], axis=1)
            constraints.append({"type": "no_fly", "polygon": v.round(3).tolist()})
    if rng.random() < 0.5:
        constraints.append({"type": "max_path_length", "metres": float(rng.uniform(1400, 2700))})
    if rng.random() < 0.5:
        joules = float(rng.uniform(0.8, 1.02)) * HOVER_W * T
        constraints.append({"type": "energy_budget", "joules": joules})
    return {
        "mbs": rng.uniform(0.0, 1000.0, (2, 2)).tolist(),
        "ue": rng.uniform(0.0, 1000.0, (8, 2)).tolist(),
        "T": T,
        "constraints": constraints,
    }


def _grid(spec: dict[str, Any], strict: bool) -> bool:
    n_steps = round(spec["T"] / 8.0)
    return entries_feasible(
        spec["constraints"], n_steps, 8.0, strict=strict, rel=TOL["budget_band_rel"]
    )


def _wrong(spec: dict[str, Any], res: dict[str, Any]) -> str | None:
    """Why the DP's answer to ``spec`` contradicts the independent checks, or None."""
    if res["status"] == "infeasible":
        if not res["because"]:
            return "infeasible without a cause"
        if _grid(spec, strict=True):
            return "infeasible, but the grid search finds a path surely keeping everything"
        return None
    if not res["ok"]:
        return f"status {res['status']}"
    if not _grid(spec, strict=False):
        return "a path, but the grid search finds none that may keep everything"
    if res["flown_dev"] > TOL["position_abs"]:
        return f"the trajectory flies {res['flown_dev']} m off the straight segments"
    f = flight(res["waypoints"], res["dt"], 17.7)
    for entry, verdict in zip(spec["constraints"], res["verdicts"], strict=True):
        why = contradicts(judge(entry, f, TOL["sampled_sum_rel"]), verdict, TOL["sampled_sum_rel"])
        if why is None and not verdict["satisfied"]:
            why = "an optimal DP path breaks it"
        if why is not None:
            return f"{verdict['constraint']}: {why}"
    return None


def test_dp_verdicts_agree_with_the_flight_sampled_every_hundredth_of_a_second(
    worker: Worker, tmp_path: Path
) -> None:
    outcomes: dict[str, int] = {"optimal": 0, "infeasible": 0}
    wrong = []
    for i in range(N_PROBLEMS):
        spec = _problem(np.random.default_rng((SEED, i)))
        o = worker.python(_SOLVE.replace("SPEC", repr(json.dumps(spec))), tmp_path)
        assert "value" in o.reply, (i, o.describe())
        res = o.reply["value"]
        assert len(res["verdicts"]) == len(spec["constraints"]) or res["waypoints"] is None
        outcomes[res["status"]] = outcomes.get(res["status"], 0) + 1
        why = _wrong(spec, res)
        if why is not None:
            wrong.append(f"problem {i} {spec['constraints']}: {why}")
    assert not wrong, "\n".join(wrong)
    # both answers are exercised: paths around zones and within budgets, and refusals
    assert outcomes["optimal"] >= N_PROBLEMS // 3 and outcomes["infeasible"] >= 3, outcomes
