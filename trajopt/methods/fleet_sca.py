r"""The ``"sca"`` method for a fleet: successive convexification of the fleet's waypoint
problem (:mod:`trajopt.formulations.fleet_sca`), by the one-UAV SCA's trust-region rules
(:mod:`trajopt.methods.trust_region`).

From the grid start (:func:`~trajopt.methods.fleet_start.resolve_fleet_start`, which must
keep the separation: the restriction is built about a point that keeps it), for each
``beta`` of the continuation: the gradient of the fleet's smoothed objective (the fleet
NLP's stage functions, :func:`~trajopt.formulations.fleet_nlp.fleet_stage_function`) at the
incumbent, one convex subproblem (every UAV's no-fly rows too; with the height a decision,
its range and climb rows, :mod:`trajopt.formulations.fleet_sca`), the ratio of actual to
predicted smoothed gain, and the exact filter: a step is accepted only if its exact ``J`` is
not below the incumbent's and the separation and the zones hold as flown. The accepted
iterates rise in the exact ``J``: the answer is never below its start.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.formulations.fleet_nlp import fleet_stage_function
from trajopt.formulations.fleet_sca import (
    SUB_INTERVALS,
    fleet_subproblem,
    separation_planes,
    zone_rows,
)
from trajopt.formulations.sca import nsd_factor
from trajopt.formulations.sca_side import (
    ROW_MARGIN_KM,
    SideModel,
    points_per_segment,
    side_model,
)
from trajopt.formulations.smoothing import DEFAULT_BETAS
from trajopt.formulations.surrogates import smooth_objective
from trajopt.formulations.waypoints import MAP_MODE
from trajopt.methods.fleet_nlp import fleet_stage_verdict
from trajopt.methods.fleet_start import resolve_fleet_start
from trajopt.methods.starts import Start
from trajopt.methods.steps import Clock, check_betas, check_int, check_positive, gain
from trajopt.methods.trust_region import (
    CONIC_TOL,
    converged,
    next_radius,
    repair_step,
    run_counts,
    run_status,
    step_verdict,
)
from trajopt.model.altitude import position_dims
from trajopt.model.fleet import fleet_of
from trajopt.problem.problem import Problem
from trajopt.result import Solution
from trajopt.solvers.conic import get_conic_solver, solve_conic
from trajopt.status import SOLUTION_PRESENT, Status

__all__ = ["FLEET_MODELS", "run_sca_fleet"]

#: The objective models of a fleet's subproblem (:func:`fleet_subproblem`).
FLEET_MODELS = ("first", "second")


#: The one-UAV SCA's energy parameters each UAV's budget rows take.
ENERGY_PARAMS = ("e_ra", "e_nu", "e_c0", "e_budget", "e_cap")


def _budget_models(problem: Problem) -> list[SideModel]:
    """Each UAV's :class:`~trajopt.formulations.sca_side.SideModel` of the problem's energy
    budgets on its own mission (empty without a budget)."""
    budgets = [c for c in problem.constraints if c.type == "energy_budget"]
    if not budgets:
        return []
    fleet = fleet_of(problem.scenario)
    out = []
    for u in range(fleet.n):
        own = Problem(fleet.member(problem.scenario, u), problem.T, problem.objective_fn, budgets)
        side = side_model(own)
        assert side is not None
        out.append(side)
    return out


def broken_budgets(run: _Fleet, wp_m: NDArray[np.float64]) -> list[int]:
    """The UAVs whose energy as flown on ``wp_m`` is above their budget's model bound."""
    return [u for u, side in enumerate(run.budgets)
            if side.excess(wp_m[:, u] / 1000.0, None).get("energy", 0.0) > 0.0]  # fmt: skip


class _Fleet:
    """The smoothed objective's value and gradient at fleet waypoints, and one subproblem."""

    def __init__(self, problem: Problem, solver: str, model: str) -> None:
        sc = problem.step_scenario
        self.problem, self.n, self.fleet = problem, problem.n_steps, fleet_of(sc)
        fns = fleet_stage_function(sc, smooth_objective(problem.objective_fn))
        self.second = model == "second"
        self._fn = (fns.hessian if self.second else fns.gradient).map(self.n, MAP_MODE)
        steps_m = self.fleet.v_max * sc.delta
        #: per zone, per UAV: its points per segment and their margin [km]
        self.zones = [
            (c, [points_per_segment(c.margin_for, float(s)) for s in steps_m])
            for c in problem.constraints
            if c.type == "no_fly"
        ]
        #: per UAV: the one-UAV SCA's model of its energy budgets (none without any)
        self.budgets = _budget_models(problem)
        structure = tuple(tuple(pts) for _, pts in self.zones)
        #: coordinates per UAV position (3: the height a decision)
        self.dims = position_dims(sc)
        extra = {} if self.dims == 2 else {"dims": self.dims}
        self.sub = fleet_subproblem(self.n, self.fleet.n, model, SUB_INTERVALS, structure,
                                    bool(self.budgets), **extra)  # fmt: skip
        self.solver = get_conic_solver(solver)
        self.sep_km = sc.separation / 1000.0
        self.max_step_km = self.fleet.v_max * sc.delta / 1000.0
        self.square_km = tuple(v / 1000.0 for v in sc.flight_square)
        alt = sc.altitude
        #: with altitude: the height range [km] and the most climb of one step [km]
        self.heights_km = None if alt is None else (alt.min / 1000.0, alt.max / 1000.0)
        self.climb_km = None if alt is None else alt.vz_max * sc.delta / 1000.0

    def model(self, wp_m: NDArray[np.float64], beta: float) -> tuple[float, Any]:
        """``(sum_i C~, (g, L))`` at the waypoints: ``g`` ``(N-1, U, D)`` the gradient per km,
        ``L`` ``(N-1, DU, DU)`` the factors of each step's NSD Hessian (None: first model)."""
        cols = (wp_m[:-1] / 1000.0).reshape(self.n, -1).T
        out = self._fn(cols, beta)
        value, grad = np.asarray(out[0]), np.asarray(out[1])
        g = grad.T.reshape(self.n, self.fleet.n, self.dims)[1:]
        factor = None
        if self.second:
            w = self.dims * self.fleet.n
            hess = np.asarray(out[2]).reshape(w, self.n, w).transpose(1, 0, 2)[1:]
            factor = nsd_factor(hess)
        return float(np.sum(value)), (g, factor)

    def predicted(self, local: Any, d_m: NDArray[np.float64]) -> float:
        """The model's gain of the step ``d_m`` ``(N-1, U, D)`` [m]."""
        g, factor = local
        x = d_m.reshape(d_m.shape[0], -1) / 1000.0
        pred = float(np.sum(g.reshape(x.shape) * x))
        if factor is not None:
            pred -= float(np.sum(np.einsum("ikl,ik->il", factor, x) ** 2))
        return pred

    def step(self, wp_m: NDArray[np.float64], local: Any, radius_m: float) -> Any:
        """The subproblem's solve about ``wp_m``: its outcome and the step ``(N-1, U, D)``
        [m] (None without a solution)."""
        sub, km = self.sub, wp_m / 1000.0
        grad, factor = local
        values: dict[str, Any] = {"radius": radius_m / 1000.0, "lo": self.square_km[0],
                                  "hi": self.square_km[1]}  # fmt: skip
        for u in range(self.fleet.n):
            values.update({f"center_{u}": km[1:-1, u], f"grad_{u}": grad[:, u],
                           f"start_{u}": km[0, u], f"destination_{u}": km[-1, u],
                           f"max_step_{u}": float(self.max_step_km[u])})  # fmt: skip
        if factor is not None:
            values.update({f"factor_{i}": factor[i].T for i in range(factor.shape[0])})
        if self.heights_km is not None:
            values.update(h_lo=self.heights_km[0], h_hi=self.heights_km[1], climb=self.climb_km)
        floor = self.sep_km
        for a in range(self.fleet.n):
            for b in range(a + 1, self.fleet.n):
                rel = km[:, a, :2] - km[:, b, :2]  # horizontal
                nrm, off0, off1 = separation_planes(rel, SUB_INTERVALS)
                values.update({f"n_{a}_{b}": nrm, f"off0_{a}_{b}": off0, f"off1_{a}_{b}": off1})
                floor = min(floor, float(off0.min()), float(off1.min()))
        values["sep"] = max(0.0, floor)  # the start's float dust: never above where it is
        for z, (c, points) in enumerate(self.zones):
            for u, m in enumerate(points):
                step_m = float(self.max_step_km[u]) * 1000.0
                margin = c.margin_for(step_m / m) / 1000.0 + ROW_MARGIN_KM
                a, off, rhs = zone_rows(c.halfplanes, km[:, u], m, margin)
                values.update({f"za_{z}_{u}": a, f"zoff_{z}_{u}": off, f"zrhs_{z}_{u}": rhs})
        for u, side in enumerate(self.budgets):
            point = side.linearise(km[:, u], 0.0, None).values
            values.update({f"{k}_{u}": point[k] for k in ENERGY_PARAMS})
        with sub.lock:
            sub.set(values)
            out = solve_conic(sub.problem, self.solver, tol=CONIC_TOL)
            if out.status not in SOLUTION_PRESENT or sub.steps[0].value is None:
                return out, None
            d = np.stack([np.asarray(s.value) for s in sub.steps], axis=1) * 1000.0
        # the cones hold to the solver's tolerance: pull the step back onto every UAV's
        full = np.zeros_like(wp_m)
        full[1:-1] = d
        shrink = min(repair_step(wp_m[:, u, :2], full[:, u, :2],
                                 1000.0 * float(self.max_step_km[u]))
                     for u in range(self.fleet.n))  # fmt: skip
        if self.climb_km is not None:  # and onto every UAV's climb limit and height range
            shrink = min(shrink, *(repair_step(wp_m[:, u, 2:], full[:, u, 2:],
                                               1000.0 * self.climb_km)
                                   for u in range(self.fleet.n)))  # fmt: skip
            d = d * shrink
            # the range to the solver's tolerance too: clipping is 1-Lipschitz, so no climb
            # grows
            lo, hi = (1000.0 * h for h in self.heights_km)
            d[..., 2] = np.clip(wp_m[1:-1, :, 2] + d[..., 2], lo, hi) - wp_m[1:-1, :, 2]
            return out, d
        return out, d * shrink


def _unusable(run: _Fleet, start: Start) -> str | None:
    """Why the subproblem cannot be built about ``start`` (None: it can): it must keep the
    separation and the speed limits, and each UAV's budget, as flown."""
    if start.reference is None:
        return (
            f"the fleet's SCA linearises the separation about its start, and the start "
            f"{start.name!r} does not keep it (or the speed limits) as flown"
        )
    over = broken_budgets(run, np.asarray(start.waypoints))
    if over:
        return (
            f"the fleet's SCA keeps each UAV's energy budget by an inner model about its "
            f"start, and the start {start.name!r} breaks the budget of UAV(s) "
            f"{', '.join(map(str, over))} (the grid starts ignore budgets); the fleet's ipopt "
            "and ocp start from it and restore them"
        )
    return None


def run_sca_fleet(
    problem: Problem,
    *,
    warm_start: Any = "dp",
    model: str = "second",
    betas: Sequence[float] | None = None,
    max_iter: int = 300,
    tol: float = 1e-7,
    trust_radius: float = 50.0,
    solver: str = "CLARABEL",
) -> Solution:
    """SCA of a fleet (the module's steps); see :func:`~trajopt.methods.sca.run_sca`."""
    clock = Clock()
    smooth = smooth_objective(problem.objective_fn)
    schedule = check_betas(betas, smooth.schedule if smooth.schedule in DEFAULT_BETAS else "pf")
    max_iter, tol = check_int("max_iter", max_iter, 1), check_positive("tol", tol)
    radius0 = check_positive("trust_radius", trust_radius)
    with clock.build():
        run = _Fleet(problem, solver, model)
    start = resolve_fleet_start(problem, warm_start)
    why = _unusable(run, start)
    if why is not None:
        return clock.solution(status=Status.SOLVER_ERROR, raw_status="start",
                              stats=dict(start.stats), message=why)  # fmt: skip
    wp, best = np.array(start.waypoints), float(start.reference)
    history: list[dict[str, Any]] = []
    failure, iterations, conic_time, done = None, 0, 0.0, False
    for beta in schedule:
        radius, done = radius0, False
        value, local = run.model(wp, beta)
        while iterations < max_iter and not done:
            iterations += 1
            out, d = run.step(wp, local, radius)
            conic_time += out.time
            if d is None:
                failure = (out.status, out.raw_status)
                break
            cand = wp.copy()
            cand[1:-1] += d
            pred = run.predicted(local, d)
            cand_value, cand_local = run.model(cand, beta)
            rho = (cand_value - value) / pred if pred > 0 else -math.inf
            exact, bad = fleet_stage_verdict(problem, cand)
            why = step_verdict(pred, rho, None if bad else exact, best)
            history.append({"beta": beta, "exact": exact, "best": max(best, exact) if why is None
                            else best, "predicted": pred, "rho": rho, "radius_m": radius,
                            "accepted": why is None, "rejected_by": why})  # fmt: skip
            if why is None:
                wp, best, value, local = cand, exact, cand_value, cand_local
            step = float(np.max(np.abs(d))) if d.size else 0.0
            radius = next_radius(rho, radius, 8 * radius0, why, step)
            done = converged(pred, value, tol, radius)
        if failure:
            break
    status, raw, notes = run_status(failure, True, iterations, max_iter, done)
    stats = {
        "start": start.name, **start.stats, "model": model, "betas": list(schedule),
        "history": history,
        "objective_exact": best, "gain_over_start": gain(best, start.reference),
        "sub_intervals": SUB_INTERVALS, **run_counts(history, iterations, conic_time),
    }  # fmt: skip
    return clock.solution(
        status=status, waypoints=wp, raw_status=raw, iterations=iterations,
        message="; ".join(notes), stats=stats,
    )  # fmt: skip
