r"""The ``"sca"`` method with the height a decision: the SCvx rules of the fixed-height SCA
(:mod:`trajopt.methods.trust_region`) on the subproblem of
:mod:`trajopt.formulations.altitude_sca`.

From the 3D start (the DP over the grid x levels; a planar start flown at ``h_uav``,
:func:`~trajopt.methods.altitude_nlp.lift_start`), for each ``beta`` of the continuation:
the model of the smoothed objective in ``(x, y, h)`` at the incumbent, one convex
subproblem (both speed limits, the square and the height range exact), the ratio of the
actual to the predicted smoothed gain and, with ``acceptance="exact"``, the filter on the
exact ``J``; ``p5`` ends with its frozen-rank stage as the fixed-height SCA's. The answer
is the best of the start and the accepted iterates on the exact ``J``: never below the start.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import TrajoptError
from trajopt.formulations.altitude_sca import (
    AltitudeSubproblem,
    altitude_smoothed_objective,
    altitude_subproblem,
)
from trajopt.formulations.sca import SmoothedObjective, nsd_factor
from trajopt.formulations.smoothing import TAU_SCALE, rank_weights
from trajopt.formulations.surrogates import smooth_objective
from trajopt.methods.altitude_nlp import altitude_start, check_altitude_options
from trajopt.methods.continuation import TRUST_RADII_M, stage_tolerances
from trajopt.methods.starts import resolve_start
from trajopt.methods.steps import Clock, exact_objective, gain, start_record
from trajopt.methods.trust_region import (
    CONIC_TOL,
    ETA,
    INTERMEDIATE_TOL,
    converged,
    next_radius,
    repair_step,
    run_counts,
    run_status,
    step_verdict,
)
from trajopt.problem.problem import Problem
from trajopt.result import Solution
from trajopt.solvers.conic import solve_conic
from trajopt.status import SOLUTION_PRESENT

__all__ = ["run_sca_altitude"]

#: Relative margin of the subproblem's speed and climb limits (as the fixed-height SCA's).
STEP_MARGIN = 1e-8


class _Run:
    """One run: the incumbent (exact ``J``, waypoints [m]), the best, the history."""

    def __init__(self, problem: Problem, obj: SmoothedObjective, sub: AltitudeSubproblem | None,
                 opts: Any, wp: NDArray[np.float64]) -> None:  # fmt: skip
        sc = problem.scenario
        self.problem, self.obj, self.sub, self.opts = problem, obj, sub, opts
        self.step_km = sc.v_max * problem.step_scenario.delta / 1000.0
        self.climb_km = sc.altitude.vz_max * problem.step_scenario.delta / 1000.0
        self.square = tuple(v / 1000.0 for v in sc.flight_square)
        self.heights = (sc.altitude.min / 1000.0, sc.altitude.max / 1000.0)
        self.current = (exact_objective(problem, wp), wp)
        self.best = self.current
        self.start_j = self.current[0]
        self.history: list[dict[str, Any]] = []
        self.iterations, self.conic_time = 0, 0.0
        self.failure: tuple[Any, str] | None = None

    def model(self, km: NDArray, beta: float, weights: NDArray | None) -> tuple[float, Any]:
        """``(phi, (grad (N-1, 3), factor or None))`` at waypoints ``km`` ``(N+1, 3)``."""
        second = self.opts.model == "second"
        v, g, h, _ = self.obj.evaluate(km[:-1], beta, TAU_SCALE / beta,
                                       order=2 if second else 1, weights=weights)  # fmt: skip
        return v, (g[1:], nsd_factor(h[1:]) if second and h is not None else None)

    def solve(self, km: NDArray, local: Any, radius_m: float) -> NDArray | None:
        """The step ``(N+1, 3)`` [km] (zero at the ends) of the subproblem about ``km``, pulled
        back onto both limits; None without a solution."""
        sub = self.sub
        assert sub is not None
        grad, factor = local
        shrink = 1.0 - STEP_MARGIN
        with sub.lock:
            sub.set(factor, grad=grad, center=km[1:-1], radius=radius_m / 1000.0,
                    start=km[0], destination=km[-1], max_step=self.step_km * shrink,
                    max_climb=self.climb_km * shrink, lo=self.square[0], hi=self.square[1],
                    h_lo=self.heights[0], h_hi=self.heights[1])  # fmt: skip
            out = solve_conic(sub.problem, self.opts.spec, tol=CONIC_TOL,
                              options=self.opts.solver_options)  # fmt: skip
            value = sub.step.value
        self.iterations += 1
        self.conic_time += out.time
        if out.status not in SOLUTION_PRESENT or value is None:
            self.failure = (out.status, f"{self.opts.spec.name} {out.raw_status}")
            return None
        d = np.zeros_like(km)
        d[1:-1] = value
        s = min(repair_step(km[:, :2], d[:, :2], self.step_km),
                repair_step(km[:, 2:], d[:, 2:], self.climb_km))  # fmt: skip
        return d * s

    def stage(self, name: str, beta: float, tol: float, radius_m: float, max_radius_m: float,
              weights: NDArray | None = None) -> bool:  # fmt: skip
        """SCvx at one ``beta`` from the incumbent; whether it converged."""
        j_now, wp = self.current
        km = wp / 1000.0
        value, local = self.model(km, beta, weights)
        exact_filter = self.opts.acceptance == "exact"
        while self.iterations < self.opts.max_iter:
            d = self.solve(km, local, radius_m)
            if d is None:
                return False
            cand = km + d
            np.clip(cand[:, :2], *self.square, out=cand[:, :2])
            np.clip(cand[:, 2], *self.heights, out=cand[:, 2])
            grad, factor = local
            pred = float(np.sum(grad * d[1:-1]))
            if factor is not None:
                pred -= float(np.sum(np.einsum("nab,na->nb", factor, d[1:-1]) ** 2))
            rho, j_cand = -math.inf, None
            if pred > 0:
                v_cand = self.obj.evaluate(cand[:-1], beta, TAU_SCALE / beta, order=0,
                                           weights=weights)[0]  # fmt: skip
                rho = (v_cand - value) / pred
                if rho > ETA[0]:
                    j_cand = exact_objective(self.problem, cand * 1000.0)
            why = step_verdict(pred, rho, j_cand, j_now if exact_filter else None)
            if why is None:
                assert j_cand is not None
                km, j_now = cand, j_cand
                value, local = self.model(km, beta, weights)
                self.current = (j_now, km * 1000.0)
                if j_now >= self.best[0]:
                    self.best = self.current
            self.history.append({
                "stage": name, "beta": beta, "objective": j_now, "best_objective": self.best[0],
                "candidate_objective": j_cand, "model_objective": pred, "rho": rho,
                "trust_radius": radius_m, "accepted": why is None, "rejected_by": why,
            })  # fmt: skip
            radius_m = next_radius(rho, radius_m, max_radius_m, why,
                                   step=float(np.max(np.abs(d))) * 1000.0)  # fmt: skip
            if converged(pred, value, tol, radius_m):
                return True
        return False


def run_sca_altitude(problem: Problem, opts: Any, warm_start: Any, clock: Clock) -> Solution:
    """The SCA of ``problem`` (with altitude) under the checked options ``opts``
    (:class:`~trajopt.methods.sca.SCAOptions`, ``formulation="waypoints"``)."""
    check_altitude_options("sca", [("formulation", opts.formulation, ("waypoints",))])
    sc, n = problem.scenario, problem.n_steps
    with clock.build():
        obj = altitude_smoothed_objective(sc, smooth_objective(problem.objective_fn), n)
        sub = altitude_subproblem(n, opts.model) if n >= 2 else None
    start = altitude_start(problem, warm_start, resolve_start)
    if start.waypoints is None or not start.stats.get("warm_start_feasible", True):
        raise TrajoptError(
            "warm_start must give waypoints that keep the limits (SCA linearises about them)"
        )
    wp = np.array(start.waypoints, dtype=float)
    wp[0, :2], wp[-1, :2] = sc.start, sc.destination
    wp[[0, -1], 2] = sc.h_uav
    run = _Run(problem, obj, sub, opts, wp)
    stages: list[str] = []
    done = True
    width = sc.flight_square[1] - sc.flight_square[0]
    for j, beta, tol in stage_tolerances(opts.schedule, opts.tol, INTERMEDIATE_TOL):
        if sub is None or run.failure:
            break
        stages.append(f"beta{j}")
        done = run.stage(stages[-1], beta, tol, opts.trust_radius, width)
    if sub is not None and obj.n_weights and not run.failure:  # p5: the frozen ranks
        stages.append("rank")
        run.current = run.best
        done = run.stage("rank", opts.schedule[-1], opts.tol,
                         min(opts.trust_radius, TRUST_RADII_M[0]), TRUST_RADII_M[0],
                         weights=rank_weights(problem, run.best[1]))  # fmt: skip
    kept = any(h["accepted"] for h in run.history) or sub is None
    status, raw, notes = run_status(run.failure, kept, run.iterations, opts.max_iter, done)
    j_best, wp_best = run.best
    stats = {
        **start_record(start.name, start.stats), "model": opts.model,
        "acceptance": opts.acceptance, "solver": opts.spec.name, "formulation": "waypoints",
        "betas": list(opts.schedule), "stages": stages, "history": run.history,
        "start_objective": run.start_j,
        "objective_exact": j_best, **run_counts(run.history, run.iterations, run.conic_time),
    }  # fmt: skip
    if start.reference is not None:
        stats["gain_over_reference"] = gain(j_best, start.reference)
    if not kept:
        notes.append("no step was accepted: the start is returned")
    waypoints = wp_best if kept or not run.failure else None
    return clock.solution(status=status, waypoints=waypoints, raw_status=raw,
                          iterations=run.iterations, message="; ".join(notes),
                          stats=stats)  # fmt: skip
