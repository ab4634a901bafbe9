r"""``sca`` on the double-integrator OCP (``formulation="ocp"``): SCvx with exact penalties.

The programme is the OCP method's trapezoidal collocation (:func:`trajopt.formulations.ocp.
build`, ``vehicle="double-integrator"``, ``transcription="trapezoidal"``, control step
``h``); the convex subproblem is :mod:`trajopt.formulations.sca_ocp` (linear dynamics and
the speed and acceleration cones exact, the objective modelled as on the waypoints, the
turn-rate rows linearised with slacks). Steps are judged on the merit

.. math::
    \psi(x) = \phi(x) - \lambda \sum_j \max(0, \ell_j(x)),

``phi`` the trapezoidal quadrature of ``(1/delta) int C~(r(t)) dt`` per UE and ``l_j`` the
turn rows, with the rules of :mod:`trajopt.methods.trust_region`. The exact objective is
the continuous metric of an iterate that keeps every limit as flown (checked every 0.05 s
as the OCP method does); one that does not has none and ranks below every point that does,
so under the exact filter (``acceptance="exact"``) a step from a point within the limits
to one outside them is rejected, and the accepted iterates, once within the limits, stay
within them with a continuous metric that never falls. The best point within the limits
is returned with its :class:`~trajopt.motion.ocp_trajectory.OCPTrajectory`, never below the
start (the OCP method's start, drawn into the limits) without
:attr:`Status.BELOW_REFERENCE`.

The start is first projected onto the convex part of the feasible set (dynamics, cones,
square, end points) by one solve of the same subproblem with the objective
``-|p - p_start|^2``, so that every later subproblem is feasible at its centre.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from trajopt.formulations.ocp import OCPProgramme, build
from trajopt.formulations.sca import SmoothedObjective, nsd_factor, smoothed_objective
from trajopt.formulations.sca_ocp import OCPSubproblem, linear_offset, ocp_subproblem, turn_rows
from trajopt.formulations.smoothing import TAU_SCALE
from trajopt.methods.continuation import stage_tolerances
from trajopt.methods.ocp import LIMIT_MARGIN
from trajopt.methods.ocp_flight import (
    LIMIT_RTOL,
    clip_controls,
    continuous_metric,
    flown_report,
    into_limits,
    start_point,
    start_trajectory,
)
from trajopt.methods.steps import Clock, below, below_message, gain, start_record
from trajopt.methods.trust_region import (
    CONIC_TOL,
    ETA,
    INTERMEDIATE_TOL,
    PRED_FLOOR,
    converged,
    next_radius,
    run_counts,
    run_status,
    step_verdict,
)
from trajopt.motion.vehicles import Limits
from trajopt.problem.problem import Problem
from trajopt.result import Solution
from trajopt.solvers.clarabel_direct import (
    ClarabelDirect,
    prepare_subproblem,
    solve_subproblem,
)
from trajopt.status import Status

if TYPE_CHECKING:
    from trajopt.methods.sca import SCAOptions

__all__ = ["PENALTY", "run_sca_ocp"]

#: Exact-penalty weight of the turn rows' violation (merit per UE per unit of a row).
PENALTY = 10.0
#: Boxes of the start's projection on the velocities (in V_max; 5x on the accelerations).
RESTORE_BOXES: tuple[float, ...] = (0.02, 0.1, 0.5, 2.0)
#: A turn row above this (normalised) is a violation: the iterate is no candidate.
ROW_TOL = 1e-7


@dataclass
class _Point:
    """An iterate: node positions [km], velocities and accelerations (scaled), its model."""

    p: NDArray[np.float64]
    v: NDArray[np.float64]
    u: NDArray[np.float64]
    phi: float
    grad: NDArray[np.float64]
    factor: NDArray[np.float64] | None
    rows: NDArray[np.float64]
    jac: NDArray[np.float64]

    @property
    def violation(self) -> float:
        return float(np.maximum(self.rows, 0.0).sum())

    def merit(self, penalty: float) -> float:
        return self.phi - penalty * self.violation


class _OCPRunner:
    """One run of SCvx on the OCP: iterates, candidates (feasible as flown), history."""

    def __init__(
        self, problem: Problem, pr: OCPProgramme, obj: SmoothedObjective, sub: OCPSubproblem,
        opts: SCAOptions, *, t_start: float,
    ) -> None:  # fmt: skip
        sc = problem.scenario
        self.problem, self.pr, self.obj, self.sub, self.spec = problem, pr, obj, sub, opts.spec
        self.model, self.max_iter = opts.model, opts.max_iter
        self.options, self.verbose = opts.solver_options, opts.verbose
        self.t_start = t_start
        self.exact_filter = opts.acceptance == "exact"
        self.limits = Limits.of(sc)
        self.cap = 1.0 - LIMIT_MARGIN
        h, lim = pr.h, self.limits
        self.static = {
            "k_pos": h * lim.v_max / 2000.0,
            "k_vel": h * lim.a_max / (2.0 * lim.v_max),
            "cap": self.cap,
            "lo": sc.flight_square[0] / 1000.0,
            "hi": sc.flight_square[1] / 1000.0,
            "start": np.asarray(sc.start, float) / 1000.0,
            "destination": np.asarray(sc.destination, float) / 1000.0,
        }
        # trapezoidal quadrature of (1 / delta) int C~ dt, per node
        self.row_weights = np.asarray(pr.quad_weights, float) / pr.scenario.delta
        self.history: list[dict[str, Any]] = []
        # the continuous J of the current point (None: outside the limits), and the best
        # (J, OCPTrajectory) of the points accepted so far within every limit
        self.current_j: float | None = None
        self.start_j: float | None = None
        self.best: tuple[float, Any] | None = None
        self.iterations = 0
        self.conic_time = 0.0
        self.failure: tuple[Status, str] | None = None
        self.final: dict[str, Any] = {}
        # per subproblem (restore's and the stages'): CLARABEL from CVXPY's compiled data
        # (OCPSubproblem.direct), or None (solve_conic), set on its first solve
        self.direct: dict[OCPSubproblem, ClarabelDirect | None] = {}

    # ------------------------------------------------------------------ evaluation
    def point(self, p: NDArray, v: NDArray, u: NDArray, beta: float) -> _Point:
        order = 2 if self.model == "second" else 1
        phi, g, hess, _ = self.obj.evaluate(p, beta, TAU_SCALE / beta, order=order,
                                            row_weights=self.row_weights)  # fmt: skip
        factor = nsd_factor(hess) if order == 2 and hess is not None else None
        rows, jac = turn_rows(v, u, self.pr.h, self.limits, self.cap)
        return _Point(p, v, u, phi, g, factor, rows, jac)

    def trajectory(self, pt: _Point) -> Any:
        lim = self.limits
        states = np.hstack([pt.p * 1000.0, pt.v * lim.v_max])
        return self.pr.trajectory(self.pr.pack(states, pt.u * lim.a_max))

    def judge(self, pt: _Point) -> tuple[float, Any] | None:
        """``(exact continuous metric, trajectory)`` of a point that keeps every limit as
        flown, else None."""
        if np.max(pt.rows, initial=-np.inf) > ROW_TOL:
            return None
        traj = self.trajectory(pt)
        rep = flown_report(traj, self.limits)
        if max(rep["excess"].values()) > LIMIT_RTOL:
            return None
        lo, hi = self.problem.scenario.flight_square
        if rep["positions"].min() < lo - 1e-9 or rep["positions"].max() > hi + 1e-9:
            return None
        return continuous_metric(self.problem, traj), traj

    def keep(self, judged: tuple[float, Any] | None) -> None:
        """Make ``judged`` (of the point just accepted) the current J, and the best if it is."""
        self.current_j = None if judged is None else judged[0]
        if judged is not None and (self.best is None or judged[0] >= self.best[0]):
            self.best = judged  # ties: the later point, where the run went on

    # ------------------------------------------------------------------ subproblems
    def _values(self, pt: _Point, radius_m: float, *, restore: float = 0.0) -> dict[str, Any]:
        """The subproblem's data around ``pt``, by parameter name."""
        h, lim = self.pr.h, self.limits
        n = self.pr.n
        if restore:  # the projection of the start: -|d|^2, no turn rows, v and u nearby
            grad, factor = np.zeros_like(pt.p), np.broadcast_to(np.eye(2), (n + 1, 2, 2))
            offset, jac, penalty = np.full((n, 2), -1e3), np.zeros((n, 2, 6)), 0.0
            rv, ru = restore, 5.0 * restore
            radius_m = 1e6
        else:
            grad, factor, penalty = pt.grad, pt.factor, PENALTY
            offset, jac = linear_offset(pt.rows, pt.jac, pt.v, pt.u), pt.jac
            rv = radius_m / (h * lim.v_max)  # the velocity change that moves a node radius
            ru = radius_m / (0.5 * h * h * lim.a_max)
        return dict(
            **self.static, grad=grad,
            factor=np.zeros((n + 1, 2, 2)) if factor is None else factor,
            center=pt.p, v_center=pt.v, u_center=pt.u, radius=radius_m / 1000.0,
            radius_v=rv, radius_u=ru, penalty=penalty, turn_offset=offset, turn_jac=jac,
        )  # fmt: skip

    def solve(self, pt: _Point, radius_m: float, *, restore: float = 0.0) -> Any:
        """``(p, v, u, slack sum)`` of one subproblem, or None (failure recorded)."""
        values = self._values(pt, radius_m, restore=restore)
        if self.sub not in self.direct:  # the first solve of this subproblem (restore's, stages')
            direct, refused = prepare_subproblem(self.sub, self.spec.name, values, self.options)
            if refused is not None:  # the solver's refusal of the data: a status
                self.failure = (Status.SOLVER_ERROR, refused)
                return None
            self.direct[self.sub] = direct
        out, vals = solve_subproblem(self.sub, self.spec, values, self.direct[self.sub],
                                     tol=CONIC_TOL, options=self.options)  # fmt: skip
        self.iterations += 0 if restore else 1
        self.conic_time += out.time
        if any(x is None for x in vals) or out.status not in (
            Status.OPTIMAL, Status.OPTIMAL_INACCURATE,
        ):  # fmt: skip
            self.failure = (Status.SOLVER_ERROR,
                            f"{self.spec.name} {out.raw_status} {out.message}".strip())  # fmt: skip
            return None
        d, v, u, s = (np.array(x) for x in vals)
        p = np.clip(pt.p + d, self.static["lo"], self.static["hi"])
        p[0], p[-1] = self.static["start"], self.static["destination"]
        return p, v, u, float(s.sum())

    def restore(self, p: NDArray, v: NDArray, u: NDArray, beta: float) -> _Point | None:
        """The start projected onto the convex part of the feasible set."""
        pt = _Point(p, v, u, 0.0, np.zeros_like(p), None, np.zeros((self.pr.n, 2)),
                    np.zeros((self.pr.n, 2, 6)))  # fmt: skip
        # v and u stay within a box around the start's (in V_max and a_max units), grown
        # until the dynamics can be met: the solver would otherwise pick any of them.
        for box in RESTORE_BOXES:
            self.failure = None
            out = self.solve(pt, 0.0, restore=box)
            if out is not None:
                return self.point(out[0], out[1], out[2], beta)
        return None

    def stage(self, pt: _Point, beta: float, tol: float, name: str, radius_m: float,
              max_radius_m: float) -> tuple[_Point, bool]:  # fmt: skip
        """SCvx at one ``beta`` from ``pt`` (the current point): ``(last iterate,
        converged)``."""
        pt = self.point(pt.p, pt.v, pt.u, beta)
        radius = radius_m
        j_now = self.current_j
        self.final = {"point": pt, "beta": beta}
        lim, h = self.limits, self.pr.h
        while self.iterations < self.max_iter:
            out = self.solve(pt, radius)
            if out is None:
                return pt, False
            p, v, u, slack = out
            d = (p - pt.p)[1:-1]
            pred = float(np.sum(pt.grad[1:-1] * d)) - PENALTY * slack + PENALTY * pt.violation
            if pt.factor is not None:
                w = np.einsum("nab,na->nb", pt.factor[1:-1], d)
                pred -= float(np.sum(w * w))
            actual, rho, cand, judged = 0.0, 0.0, None, None
            if pred > PRED_FLOOR:
                cand = self.point(p, v, u, beta)
                actual = cand.merit(PENALTY) - pt.merit(PENALTY)
                rho = actual / pred
                if rho > ETA[0]:  # the exact filter is asked only of a good-ratio step
                    judged = self.judge(cand)
            j_cand = None if judged is None else judged[0]
            rejected_by = step_verdict(pred, rho, j_cand, j_now if self.exact_filter else None)
            used = radius
            # the smallest radius the step keeps (positions, velocities, accelerations)
            step_m = max(1000.0 * float(np.max(np.abs(d), initial=0.0)),
                         float(np.max(np.abs(v - pt.v))) * h * lim.v_max,
                         float(np.max(np.abs(u - pt.u))) * 0.5 * h * h * lim.a_max)  # fmt: skip
            if rejected_by is None:
                assert cand is not None
                pt = cand
                self.keep(judged)
                j_now = self.current_j
                self.final = {"point": pt, "beta": beta}
            radius = next_radius(rho, radius, max_radius_m, rejected_by, step=step_m)
            self.history.append({
                "stage": name, "beta": beta, "objective": j_now,
                "best_objective": None if self.best is None else self.best[0],
                "candidate_objective": j_cand, "model_objective": pred, "actual": actual,
                "rho": rho, "trust_radius": used, "accepted": rejected_by is None,
                "rejected_by": rejected_by, "surrogate": pt.phi * self.obj.scale,
                "turn_violation": pt.violation, "time_s": time.perf_counter() - self.t_start,
            })  # fmt: skip
            if self.verbose:
                verdict = "acc" if rejected_by is None else f"rej ({rejected_by})"
                print(f"sca-ocp {self.iterations:4d} {name:>6} beta={beta:<5g} J={j_now} "
                      f"pred={pred:.3e} rho={rho:+.3f} radius={used:.3g} m "
                      f"viol={pt.violation:.2e} {verdict}")  # fmt: skip
            if converged(pred, pt.merit(PENALTY), tol, radius):
                # "exact": the filter, not the model, stopped it (not a stationary point of phi)
                self.final["stop"] = "exact" if rejected_by == "exact" else "model"
                return pt, True
        return pt, False


def run_sca_ocp(problem: Problem, opts: SCAOptions, warm_start: Any, clock: Clock) -> Solution:
    """``sca`` with ``formulation="ocp"`` (its options checked by ``run_sca``, its clock
    started there)."""
    with clock.build():
        pr, obj, sub, restore_sub = _build(problem, opts)
    start = _start(problem, pr, warm_start)
    run = _OCPRunner(problem, pr, obj, restore_sub, opts, t_start=clock.t_start)
    pt = run.restore(start.p, start.v, start.u, opts.schedule[0])
    run.sub = sub
    stages, done = _stages(run, pt, opts)
    return clock.solution(**_report(run, start, stages, done, opts))


def _build(
    problem: Problem, opts: SCAOptions
) -> tuple[OCPProgramme, SmoothedObjective, OCPSubproblem, OCPSubproblem]:
    """The trapezoidal double-integrator programme at the control step ``opts.h``, the
    smoothed objective at its nodes, the subproblem of the stages and that of the start's
    projection."""
    sc = problem.scenario
    assert opts.h is not None  # run_sca's default for formulation="ocp"
    pr = build(problem.step_scenario, problem.T, problem.objective, "double-integrator",
               "trapezoidal", opts.h)  # fmt: skip
    obj = smoothed_objective(sc, problem.objective, pr.n + 1)
    sub = ocp_subproblem(pr.n, "second" if opts.model == "second" else "first")
    return pr, obj, sub, ocp_subproblem(pr.n, "second")


@dataclass(frozen=True)
class _Start:
    """The run's start: the OCP method's, drawn into the limits (``blend``), its continuous
    metric ``value`` (the reference), and its nodes' positions [km], velocities and
    accelerations (in ``V_max`` and ``a_max``) before the projection."""

    name: str
    stats: dict[str, Any]
    blend: float
    value: float
    p: NDArray[np.float64]
    v: NDArray[np.float64]
    u: NDArray[np.float64]


def _start(problem: Problem, pr: OCPProgramme, warm_start: Any) -> _Start:
    """The :class:`_Start` of ``warm_start`` (:func:`start_trajectory`)."""
    lim = Limits.of(problem.scenario)
    traj0, name, stats = start_trajectory(problem, warm_start)
    traj0, blend = into_limits(traj0, pr, lim)
    value = continuous_metric(problem, traj0)
    states, controls, _ = start_point(pr, traj0)
    controls = clip_controls(pr, controls)
    return _Start(name, stats, blend, value, states[:, :2] / 1000.0, states[:, 2:] / lim.v_max,
                  controls / lim.a_max)  # fmt: skip


def _stages(run: _OCPRunner, pt: _Point | None, opts: SCAOptions) -> tuple[list[str], bool]:
    """The continuation on ``beta`` from the projected start ``pt`` (None: the projection
    failed, no stage): the stages' names, and whether the last converged."""
    done, stages = True, []
    if pt is None:
        return stages, done
    run.keep(run.judge(pt))  # the start of the iterates: the first to be kept
    run.start_j = run.current_j
    sc = run.problem.scenario
    width = sc.flight_square[1] - sc.flight_square[0]
    for j, beta, stage_tol in stage_tolerances(opts.schedule, opts.tol, INTERMEDIATE_TOL):
        stages.append(f"beta{j}")
        pt, done = run.stage(pt, beta, stage_tol, stages[-1], opts.trust_radius, width)
        if run.failure:
            break
    return stages, done


def _report(
    run: _OCPRunner, start: _Start, stages: list[str], done: bool, opts: SCAOptions
) -> dict[str, Any]:
    """The :class:`Solution`'s fields of a run: the best iterate within the limits (its
    trajectory), its status and stats; :attr:`Status.BELOW_REFERENCE` if it ends below the
    start."""
    stats = _stats(run, start, stages, opts)
    top, reference = run.best, start.value
    status, raw, notes = run_status(
        run.failure, top is not None, run.iterations, opts.max_iter, done, what="feasible iterate"
    )
    traj = None
    if top is None:
        if not run.failure:
            status = Status.NUMERICAL_ERROR
            notes.append("no iterate kept every limit as flown")
    else:
        traj = top[1]
        stats["objective_continuous_exact"] = top[0]
        stats["gain_over_start"] = gain(top[0], reference)
        if "dp_value" in start.stats:
            stats["gain_over_reference"] = stats["gain_over_start"]
        if below(top[0], reference):
            status = Status.BELOW_REFERENCE
            notes.insert(0, below_message("the best SCA iterate", top[0], reference,
                                          metric="continuous",
                                          origin="the start it came from"))  # fmt: skip
    return dict(status=status, waypoints=None if traj is None else traj.waypoints,
                raw_status=raw, iterations=run.iterations, message="; ".join(notes),
                stats=stats, trajectory=traj)  # fmt: skip


def _stats(run: _OCPRunner, start: _Start, stages: list[str], opts: SCAOptions) -> dict[str, Any]:
    """The run's ``stats``: the start, the options, the programme, every subproblem."""
    final = run.final.get("point")
    return {
        **start_record(start.name, start.stats),
        "start_blend": start.blend,
        "start_value": start.value,
        "model": opts.model,
        "acceptance": opts.acceptance,
        "solver": opts.spec.name,
        "formulation": "ocp",
        "vehicle": "double-integrator",
        "transcription": "trapezoidal",
        "h": run.pr.h,
        "n_intervals": run.pr.n,
        "metric": "objective_continuous",
        "betas": list(opts.schedule),
        "stages": stages,
        "history": run.history,
        "penalty": PENALTY,
        "final_beta": run.final.get("beta"),
        "final_stop": run.final.get("stop"),
        "final_surrogate": None if final is None else final.phi * run.obj.scale,
        "final_turn_violation": None if final is None else final.violation,
        **run_counts(run.history, run.iterations, run.conic_time),
        "start_objective": run.start_j,
    }
