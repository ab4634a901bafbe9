"""Benchmark of the ``ocp`` method: every vehicle and transcription against ``dp+bezier`` and a
naive OCP, on the paper scenario and seeded networks.

For each network (the paper's, seed 0, then seeds 1..N of ``trajopt.make_scenario``):

* ``dp+bezier`` (the DP's waypoints as Bezier control points): the reference, the only
  piecewise-smooth trajectory of the other methods that keeps the limits as flown;
* ``ocp`` for every vehicle and transcription (``h = 2 s``, defaults otherwise): solve time
  (build included), IPOPT iterations, status, continuous objective and its gain over
  ``dp+bezier``, and the limits as flown (``stats["within_limits"]``: the verdict of
  ``trajopt.motion.kinematics`` on the returned trajectory, for both vehicles);
* the naive baseline, written here with CasADi's ``Opti``: double integrator, trapezoidal
  collocation at ``h = 2 s`` in SI units, speed, acceleration and turn rate at the nodes
  only, the smoothed objective at one ``beta`` (8, the continuation's last), IPOPT's
  defaults, started from the DP's Bezier curve; its flight is the trapezoidal one
  (quadratic position, linear velocity), checked like the others.

Targets (the brief): optimal on at least 29 of 30 networks, never below ``dp+bezier``, a
median gain at least the naive baseline's, at most 0.05x its time (paper scenario < 1 s).
Times are wall clock on whatever else the machine is running: the load average is printed.
Every configuration (and the naive baseline) first solves a network that is not measured,
so that loading IPOPT and the one-time set-up shared by every network of the mission (its
constraint derivatives) are not charged to the paper's; what one call costs in a fresh
interpreter is measured apart and printed first.

Run: ``python benchmarks/bench_ocp.py [--networks 30] [--vehicles ...] [--transcriptions ...]``
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from typing import Any

import harness
import numpy as np

import trajopt
from trajopt.motion.kinematics import LIMIT_KEYS, within_limits

T = 240.0
OBJECTIVE = "pf"
H = 2.0
NAIVE_BETA = 8.0
VEHICLES = ("double-integrator", "unicycle")
KINDS = ("hermite-simpson", "trapezoidal", "multiple-shooting")


# --------------------------------------------------------------------------- naive baseline
class TrapezoidalFlight:
    """The flight of a trapezoidal double integrator: between nodes, the constant
    acceleration ``(v_{k+1} - v_k) / h`` (quadratic position, linear velocity)."""

    def __init__(self, p: np.ndarray, v: np.ndarray, T: float, delta: float) -> None:
        self.p, self.v, self.T = p, v, T
        self.h = T / (len(p) - 1)
        self.waypoints = self.sample(np.arange(round(T / delta) + 1) * delta)

    def sample(self, t: Any) -> np.ndarray:
        tt = np.clip(np.atleast_1d(np.asarray(t, float)), 0.0, self.T)
        k = np.minimum((tt / self.h).astype(int), len(self.p) - 2)
        tau = (tt - k * self.h)[:, None]
        a = (self.v[k + 1] - self.v[k]) / self.h
        return self.p[k] + self.v[k] * tau + 0.5 * a * tau**2


def naive_ocp(sc: trajopt.Scenario, start: Any, beta: float = NAIVE_BETA) -> dict[str, Any]:
    """The naive OCP from ``start`` (a trajectory with ``sample`` and ``velocity``), its
    smoothed objective at the one temperature ``beta`` [1/dB]."""
    import casadi as ca

    from trajopt.formulations.surrogates import stage_functions

    t0 = time.perf_counter()
    n = round(T / H)
    lim_v, lim_a, lim_w = sc.v_max, sc.a_max, math.radians(sc.turn_rate_max_deg_s)
    value = stage_functions(sc, OBJECTIVE).value
    opti = ca.Opti()
    X = opti.variable(4, n + 1)  # p [m], v [m/s]
    U = opti.variable(2, n + 1)  # a [m/s^2]
    p, v = X[:2, :], X[2:, :]
    for k in range(n):
        opti.subject_to(p[:, k + 1] == p[:, k] + H / 2 * (v[:, k] + v[:, k + 1]))
        opti.subject_to(v[:, k + 1] == v[:, k] + H / 2 * (U[:, k] + U[:, k + 1]))
    for k in range(n + 1):
        opti.subject_to(ca.sumsqr(v[:, k]) <= lim_v**2)
        opti.subject_to(ca.sumsqr(U[:, k]) <= lim_a**2)
        cross = v[0, k] * U[1, k] - v[1, k] * U[0, k]
        opti.subject_to(cross**2 <= lim_w**2 * ca.sumsqr(v[:, k]) ** 2)
    lo, hi = sc.flight_square
    opti.subject_to(opti.bounded(lo, ca.vec(p), hi))
    opti.subject_to(p[:, 0] == np.asarray(sc.start))
    opti.subject_to(p[:, -1] == np.asarray(sc.destination))
    c = value.map(n + 1)(p / 1000.0, ca.DM(0, n + 1), beta, 0.01 / beta, 1.0,
                         ca.DM(0, n + 1))  # fmt: skip
    w = np.full(n + 1, H)
    w[[0, -1]] = H / 2
    opti.minimize(-ca.mtimes(c, ca.DM(w)) / sc.delta)
    t = np.arange(n + 1) * H
    opti.set_initial(p, start.sample(t).T)
    opti.set_initial(v, start.velocity(t).T)
    opti.set_initial(U, np.zeros((2, n + 1)))
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes"})
    try:
        sol = opti.solve()
        status = "optimal"
    except RuntimeError:
        sol = opti.debug
        status = str(opti.stats().get("return_status"))
    pv, vv = np.asarray(sol.value(p)).T, np.asarray(sol.value(v)).T
    elapsed = time.perf_counter() - t0
    flight = TrapezoidalFlight(pv, vv, T, sc.delta)
    ev = trajopt.evaluate(sc, flight, OBJECTIVE, T=T)
    return {
        "time_s": elapsed,
        "status": status,
        "iterations": int(opti.stats().get("iter_count", 0)),
        "objective_continuous": ev.objective_continuous,
        "within": _within(sc, flight),
    }


# --------------------------------------------------------------------------- checks
def _within(sc: trajopt.Scenario, traj: Any) -> dict[str, bool]:
    """The verdict's kinematic flags (every 0.05 s; finite differences of positions for a
    flight without derivatives, such as the naive baseline's)."""
    verdict = within_limits(sc, traj)
    return {k: verdict[k] for k in LIMIT_KEYS}


def run_network(sc: trajopt.Scenario, configs: list[tuple[str, str]], naive: bool) -> dict:
    ref = trajopt.solve(sc, "dp", OBJECTIVE, T, smooth="bezier")
    out: dict[str, Any] = {"ref": ref.evaluation.objective_continuous, "rows": {}}
    for vehicle, kind in configs:
        t0 = time.perf_counter()
        res = trajopt.solve(sc, "ocp", OBJECTIVE, T, vehicle=vehicle, transcription=kind, h=H)
        elapsed = time.perf_counter() - t0
        jc = None if res.evaluation is None else res.evaluation.objective_continuous
        within = {k: res.stats.get("within_limits", {}).get(k, False) for k in LIMIT_KEYS}
        out["rows"][f"{vehicle}/{kind}"] = {
            "time_s": elapsed,
            "status": str(res.status),
            "iterations": res.iterations,
            "objective_continuous": jc,
            "within": within,
        }
    if naive:
        start = trajopt.solve(sc, "dp", OBJECTIVE, T, smooth="bezier").trajectory
        out["rows"]["naive"] = naive_ocp(sc, start)
    for row in out["rows"].values():
        jc = row["objective_continuous"]
        row["gain"] = None if jc is None else (jc - out["ref"]) / abs(out["ref"])
    return out


#: A network that is none of the measured ones (the warm-up's).
WARMUP = {"seed": 10_000, "n_ue": 10, "n_mbs": 2}

_COLD = """
import time, trajopt
sc = trajopt.make_scenario(0)
t0 = time.perf_counter()
res = trajopt.solve(sc, "ocp", {objective!r}, {T!r}, vehicle={vehicle!r}, transcription={kind!r},
                    h={h!r})
probe.extra["time_s"] = time.perf_counter() - t0
probe.extra["status"] = str(res.status)
"""


def cold_paper(vehicle: str, kind: str) -> dict[str, Any]:
    """The paper scenario solved once in a fresh interpreter (``import trajopt`` not
    counted): what one call costs, IPOPT's loading and every first build included."""
    child = harness.run_snippet(_COLD.format(objective=OBJECTIVE, T=T, vehicle=vehicle,
                                             kind=kind, h=H))  # fmt: skip
    return child.extra


def warm_up(configs: list[tuple[str, str]], naive: bool) -> None:
    """Solve :data:`WARMUP` once per configuration (and naively), untimed: the libraries'
    loading and one-time set-up (IPOPT, MUMPS, the mission's constraint derivatives,
    shared by every network) are not charged to the first measured network."""
    sc = trajopt.make_scenario(WARMUP["seed"], n_ue=WARMUP["n_ue"], n_mbs=WARMUP["n_mbs"])
    for vehicle, kind in configs:
        trajopt.solve(sc, "ocp", OBJECTIVE, T, vehicle=vehicle, transcription=kind, h=H)
    if naive:
        naive_ocp(sc, trajopt.solve(sc, "dp", OBJECTIVE, T, smooth="bezier").trajectory)


def summarise(name: str, rows: list[dict[str, Any]]) -> dict[str, Any]:
    gains = [r["gain"] for r in rows if r["gain"] is not None]
    return {
        "name": name,
        "n": len(rows),
        "n_optimal": sum(r["status"] == "optimal" for r in rows),
        "n_below_ref": sum(g < -1e-12 for g in gains),
        "n_within": sum(bool(r["within"]) and all(r["within"].values()) for r in rows),
        "median_time_s": float(np.median([r["time_s"] for r in rows])),
        "median_iterations": float(np.median([r["iterations"] or 0 for r in rows])),
        "median_gain": float(np.median(gains)) if gains else math.nan,
        "worst_gain": float(min(gains)) if gains else math.nan,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], parents=[harness.common_parser(repeat=False)]
    )
    parser.add_argument("--networks", type=harness.positive_int, default=30,
                        help="seeded networks besides the paper's (30)")  # fmt: skip
    parser.add_argument("--vehicles", default=",".join(VEHICLES))
    parser.add_argument("--transcriptions", default=",".join(KINDS))
    parser.add_argument("--no-naive", action="store_true", help="skip the naive baseline")
    args = parser.parse_args(argv)
    n_net = 3 if args.quick else args.networks
    configs = [(v, k) for v in args.vehicles.split(",") for k in args.transcriptions.split(",")]
    print(harness.environment_line())
    print(f"load average at start: {os.getloadavg()}")
    nets = {"paper": trajopt.make_scenario(0)}
    nets.update({f"seed {s}": trajopt.make_scenario(s) for s in range(1, n_net + 1)})
    cold = {f"{v}/{k}": cold_paper(v, k) for v, k in configs}
    cells = (f"{n} {c['time_s']:.2f} s ({c['status']})" for n, c in cold.items())
    print("paper scenario, one call in a fresh interpreter: " + ", ".join(cells), flush=True)
    warm_up(configs, naive=not args.no_naive)
    results = {}
    for label, sc in nets.items():
        r = run_network(sc, configs, naive=not args.no_naive)
        results[label] = r
        cells = "  ".join(
            f"{name.replace('double-integrator', 'di').replace('unicycle', 'uni')}: "
            f"{row['status'][:8]} {row['time_s']:.2f}s {row['iterations']}it "
            f"{100 * (row['gain'] or math.nan):+.3f}%"
            f"{'' if all(row['within'].values()) else ' LIMITS'}"
            for name, row in r["rows"].items()
        )
        print(f"{label:<8} dp+bezier J_cont {r['ref']:.6g} | {cells}", flush=True)
    names = list(next(iter(results.values()))["rows"])
    print(f"\nsummary over {len(results)} networks (paper + {n_net}); gain over dp+bezier:")
    head = (f"{'config':<36}{'optimal':>9}{'below':>7}{'within':>8}{'t med [s]':>11}"
            f"{'it med':>8}{'gain med':>10}{'worst':>9}")  # fmt: skip
    print(head + "\n" + "-" * len(head))
    summary = {}
    for name in names:
        s = summarise(name, [results[k]["rows"][name] for k in results])
        summary[name] = s
        print(
            f"{name:<36}{s['n_optimal']:>5}/{s['n']:<3}{s['n_below_ref']:>7}{s['n_within']:>8}"
            f"{s['median_time_s']:>11.2f}{s['median_iterations']:>8.0f}"
            f"{100 * s['median_gain']:>9.3f}%{100 * s['worst_gain']:>8.3f}%"
        )
    if "naive" in summary:
        base = summary["naive"]
        print("\nagainst the naive baseline (median time ratio, median gain difference):")
        for name in names:
            if name == "naive":
                continue
            s = summary[name]
            print(f"  {name:<34} {s['median_time_s'] / base['median_time_s']:.3f} x its time, "
                  f"gain {100 * (s['median_gain'] - base['median_gain']):+.3f} points")  # fmt: skip
        paper = results["paper"]["rows"]
        print("paper scenario: " + ", ".join(
            f"{n} {paper[n]['time_s']:.2f} s" for n in names))  # fmt: skip
    print(f"load average at end: {os.getloadavg()}")
    harness.write_json(args.json, {"environment": harness.environment(), "networks": results,
                                   "summary": summary, "cold_paper": cold})  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
