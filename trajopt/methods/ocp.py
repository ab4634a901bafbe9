r"""The ``"ocp"`` method: problem (3) as a continuous-time optimal control problem.

A vehicle model (:data:`trajopt.motion.vehicles.VEHICLES`) transcribed by collocation or multiple
shooting (:data:`trajopt.formulations.ocp.OCP_TRANSCRIPTIONS`) on a control grid of step
``h``, the objective ``(1 / delta) int_0^T C~(r(t)) dt`` by the transcription's quadrature,
solved by an NLP backend through the continuation of :mod:`trajopt.methods.continuation`
(soft to sharp ``beta``, primal-dual warm starts, the ``p5`` frozen-rank stage, never below
the start on the exact continuous metric). After every solve the flight is judged by the
verdict of :mod:`trajopt.motion.kinematics` (every 0.05 s) and, where it exceeds a limit
between the rows, that limit is tightened and the stage solved again. The result's
``trajectory`` is the transcription's own flight
(:class:`trajopt.motion.ocp_trajectory.OCPTrajectory`), and ``stats["within_limits"]`` the
verdict on it, as ``trajopt compare`` gives it. See ``docs/ocp.md``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import TrajoptError, lookup
from trajopt.formulations.ocp import (
    DEFAULT_TRANSCRIPTION,
    OCP_TRANSCRIPTIONS,
    OCPProgramme,
    build,
)
from trajopt.formulations.smoothing import TAU_SCALE, rank_weights
from trajopt.methods.continuation import StageResult, failed_status, run_continuation
from trajopt.methods.ocp_flight import (
    LIMIT_RTOL,
    clip_controls,
    continuous_metric,
    flown_report,
    flyable,
    into_limits,
    square_overshoot,
    start_point,
    start_trajectory,
)
from trajopt.methods.starts import flight_start
from trajopt.methods.steps import check_betas as _check_betas
from trajopt.methods.steps import check_int as _check_int
from trajopt.motion.kinematics import kinematics
from trajopt.motion.trajectory import Trajectory
from trajopt.motion.vehicles import VEHICLES
from trajopt.problem.problem import Problem
from trajopt.result import Solution
from trajopt.solvers import get_nlp_solver
from trajopt.solvers.nlpsol import NLPSolver, check_solver_options, solve_nlp
from trajopt.status import SOLUTION_PRESENT, Status

__all__ = ["LIMIT_MARGIN", "MAX_TIGHTEN", "run_ocp"]

#: Relative margin of every limit row (the flight keeps this much below each limit).
LIMIT_MARGIN = 1e-4
#: How many times a stage is tightened and solved again when its flight exceeds a limit.
MAX_TIGHTEN = 4


def _violation(
    pr: OCPProgramme, x: NDArray[np.float64], g: NDArray[np.float64], b: Mapping[str, Any]
) -> float:
    """Largest violation of the bounds (relative to the square's width, in scaled units)
    and of the rows of ``g`` (scaled)."""
    width = (pr.scenario.flight_square[1] - pr.scenario.flight_square[0]) / 1000.0
    vb = np.max(np.maximum(b["lbx"] - x, x - b["ubx"]), initial=0.0) / width
    vg = np.max(np.maximum(g - b["ubg"], b["lbg"] - g), initial=0.0)
    return float(max(vb, vg, 0.0))


class _Runner:
    """One run's state: the programme, the solver, the limits' caps (tightened as needed)."""

    def __init__(
        self, problem: Problem, pr: OCPProgramme, spec: NLPSolver, start: Any,
        max_iter: int, verbose: bool, solver_options: dict[str, Any],
    ) -> None:  # fmt: skip
        self.problem, self.pr, self.spec, self.start = problem, pr, spec, start
        self.max_iter, self.verbose, self.solver_options = max_iter, verbose, solver_options
        self.caps = np.full((3, pr.n), 1.0 - LIMIT_MARGIN)  # per interval, tightened as needed
        self.square_margin = 0.0
        self.limits = pr.scaling.limits
        self.n_tightened = 0
        # A structure-exploiting backend reads the plain symbolic NLP.
        self.programme = pr.plain if spec.structure_options is not None else pr

    def exact(self, traj: Trajectory) -> float:
        return continuous_metric(self.problem, traj)

    def weights(self, center: Any, x0: Any) -> NDArray[np.float64]:
        """Frozen-rank weights ``(n_q, K)`` at the quadrature points of a point."""
        x = center.x if isinstance(center, StageResult) else x0
        pos = self.pr.positions(x)
        return rank_weights(self.problem, np.vstack([pos, pos[-1:]]))

    def __call__(
        self, x0: Any, lx: Any, lg: Any, *, mode: str, beta: float, tol: float, start: str,
        ranked: bool = False, center: Any = None, radius: float | None = None,
    ) -> StageResult:  # fmt: skip
        pr = self.pr
        ranked = ranked and pr.n_weights > 0
        weights = self.weights(center, x0) if ranked else None
        center_m = None
        if radius is not None:
            ref = center.x if isinstance(center, StageResult) else self.start
            center_m = np.asarray(ref, float)[pr.ix_state[:, :2]] * 1000.0
        total_iter, total_time = 0, 0.0
        for attempt in range(MAX_TIGHTEN + 1):
            p = pr.params(beta, TAU_SCALE / beta, 0.0 if ranked else 1.0, self.caps, weights)
            b = pr.bounds(self.caps, self.square_margin, center_m, radius, fix_aux=ranked)
            out = solve_nlp(
                self.programme, self.spec, x0=x0, p=p, bounds=b, mode=mode, max_iter=self.max_iter,
                tol=tol, lam_x0=lx, lam_g0=lg, verbose=self.verbose, options=self.solver_options,
            )  # fmt: skip
            total_iter += out.iterations
            total_time += out.time
            if out.x is None or not np.all(np.isfinite(out.x)):
                bad = out.status if out.status not in SOLUTION_PRESENT else Status.NUMERICAL_ERROR
                return StageResult.empty(beta, bad, out.raw_status, total_iter, total_time, start)
            traj = pr.trajectory(out.x)
            rep = flown_report(traj, self.limits)
            excess, per = rep["excess"], rep["interval_excess"]
            over = square_overshoot(pr, rep["positions"])
            bad = per > LIMIT_RTOL
            if (not bad.any() and over <= 1e-9) or attempt == MAX_TIGHTEN:
                break
            # Between the rows the flight exceeds a limit: tighten that limit on the
            # intervals where it does, by the excess seen, and solve again from here.
            self.caps[bad] *= (1.0 - LIMIT_MARGIN) / (1.0 + per[bad])
            if over > 1e-9:
                self.square_margin += over + 1e-3
            self.n_tightened += 1
            x0, lx, lg, mode = out.x, out.lam_x, out.lam_g, "warm"
        flown_excess = max(max(excess.values()), over / 1000.0, 0.0)
        violation = max(_violation(pr, out.x, out.g, b), flown_excess)
        return StageResult(
            beta=beta, status=out.status, raw_status=out.raw_status, iterations=total_iter,
            time=total_time, x=out.x, lam_x=out.lam_x, lam_g=out.lam_g,
            waypoints=traj.waypoints, surrogate=pr.surrogate_value(out.x, p),
            exact=self.exact(traj), violation=violation, start=start,
            stats={"attempts": attempt + 1, "max_defect": pr.max_defect(out.x),
                   "flown": {k: v for k, v in rep.items()
                             if k not in ("positions", "interval_excess")}},
        )  # fmt: skip


# ---------------------------------------------------------------------------- the method
#: The OCP transcriptions that are stage-wise (states and controls per stage, gaps ordered
#: stage by stage): what a structure-exploiting backend (fatrop) can run.
STAGEWISE: tuple[str, ...] = ("multiple-shooting",)


def _solver_for(name: str, transcription: str) -> NLPSolver:
    spec = get_nlp_solver(name)
    # General NLP solvers run any programme; a structure-exploiting one only stage-wise ones.
    if spec.structure_options is not None and transcription not in STAGEWISE:
        raise TrajoptError(
            f"solver {name!r} needs a stage-wise programme: of the OCP transcriptions only "
            f"{', '.join(STAGEWISE)}, not {transcription!r}; pass "
            f"transcription={STAGEWISE[0]!r} or solver='ipopt'"
        )
    return spec


def run_ocp(
    problem: Problem,
    *,
    vehicle: str = "double-integrator",
    transcription: str = DEFAULT_TRANSCRIPTION,
    h: float = 2.0,
    warm_start: Any = "dp",
    end_at_rest: bool = False,
    substeps: int | None = None,
    solver: str = "ipopt",
    betas: Sequence[float] | None = None,
    max_iter: int = 500,
    tol: float = 1e-5,
    verbose: bool = False,
    solver_options: Mapping[str, Any] | None = None,
) -> Solution:
    """Problem (3) as an OCP with UAV dynamics, by collocation or multiple shooting.

    Parameters
    ----------
    vehicle : {"double-integrator", "unicycle"}
        The vehicle model (:data:`trajopt.motion.vehicles.VEHICLES`).
    transcription : {"trapezoidal", "hermite-simpson", "multiple-shooting"}
        The transcription (:data:`trajopt.formulations.ocp.OCP_TRANSCRIPTIONS`);
        multiple shooting by default
        (:data:`~trajopt.formulations.ocp.DEFAULT_TRANSCRIPTION`): the flight of its
        controls for both vehicles, and the largest median gain in
        ``benchmarks/bench_ocp.py``; ``"trapezoidal"`` is about 1.3x faster for 0.03
        points less gain.
    h : float [s]
        Control step: ``h`` when it divides ``T``, else ``T / ceil(T / h)``, the longest
        that does (:func:`~trajopt.formulations.ocp.base.control_step`; ``stats["h"]``).
    warm_start : "dp", "ipopt", "line", Trajectory, Result, (M, 2) array_like or more
        The start (:func:`start_trajectory`; files, timed samples and OCP states by
        :func:`trajopt.methods.starts.flight_start`). The result never ends below the start's
        exact continuous metric when the start is within the limits (else
        :attr:`Status.BELOW_REFERENCE`).
    end_at_rest : bool
        Pin the speed at 0 at both ends (default: free end velocities).
    substeps : int, optional
        RK4 steps per interval of multiple shooting (1 for the double integrator, 4 for
        the unicycle).
    solver : str
        An NLP backend (:data:`trajopt.solvers.NLP_SOLVERS`); fatrop runs multiple shooting.
    betas, max_iter, tol, verbose, solver_options
        As for the ``ipopt`` method (``max_iter`` and ``tol`` per stage).

    Returns
    -------
    Solution
        ``trajectory`` the transcription's interpolant, ``waypoints`` its positions at
        ``t_i = i delta``; ``stats``: ``stages``, ``iterations_per_stage``, ``flown``
        (its maxima) and ``within_limits`` (the verdict of
        :func:`trajopt.motion.kinematics.kinematics` on ``trajectory``, as ``trajopt
        compare`` gives it), ``max_defect``, ``h``, ``n_intervals``,
        ``start_value``, ``gain_over_start``.
    """
    t_start = time.perf_counter()
    lookup(VEHICLES, vehicle, "vehicle")
    lookup(OCP_TRANSCRIPTIONS, transcription, "OCP transcription")
    spec = _solver_for(solver, transcription)
    for name, flag in (("verbose", verbose), ("end_at_rest", end_at_rest)):
        if not isinstance(flag, bool | np.bool_):
            raise TrajoptError(f"{name} must be true or false; got {flag!r}")
    schedule = _check_betas(betas, problem.objective)
    max_iter = _check_int("max_iter", max_iter, 1)
    if not (isinstance(tol, int | float) and math.isfinite(tol) and tol > 0):
        raise TrajoptError(f"tol must be a positive number; got {tol!r}")
    if substeps is not None:
        substeps = _check_int("substeps", substeps, 1)
    options = check_solver_options(spec, solver_options)
    t0 = time.perf_counter()
    pr = build(problem.step_scenario, problem.T, problem.objective, vehicle, transcription, h,
               bool(end_at_rest), substeps)  # fmt: skip
    build_time = time.perf_counter() - t0

    limits = pr.scaling.limits
    warm_start, given = flight_start(problem, warm_start, vehicle)  # a file, samples, states
    traj0, start_name, start_stats = start_trajectory(problem, warm_start)
    start_name = given or start_name
    if start_name in ("dp", "ipopt"):
        # A Bezier curve keeps V_max but not always a_max: make the start flyable.
        traj0, lam = into_limits(traj0, pr, limits)
        start_stats["start_blend"] = lam
    states, controls, mid = start_point(pr, traj0)
    if end_at_rest:
        rest = np.flatnonzero(pr.vehicle.rest_state_mask())
        states[np.ix_([0, -1], rest)] = 0.0
    x_start = pr.pack(states, clip_controls(pr, controls), clip_controls(pr, mid))
    if pr.n_aux:
        rates = problem.channel.rates(pr.positions(x_start))
        x_start[pr.ix_aux] = problem.objective_fn(rates).reshape(pr.ix_aux.shape)
    # The start is a reference only when it is itself flyable within the limits.
    start_value = continuous_metric(problem, traj0)
    start_flyable = flyable(traj0, pr, limits) and not end_at_rest
    reference = start_value if start_flyable else None

    runner = _Runner(problem, pr, spec, x_start, max_iter, verbose, options)
    cont = run_continuation(
        runner, x_start, schedule, tol=tol, first_mode="cold", start_name=start_name,
        reference=reference, ranked=pr.n_weights > 0, start_center="start",
    )  # fmt: skip
    stages, best = cont.stages, cont.best
    stats: dict[str, Any] = {
        **start_stats,
        "warm_start": start_name,
        "start": start_stats.get("start", start_name),
        "vehicle": vehicle,
        "transcription": transcription,
        "solver": solver,
        "h": pr.h,
        "n_intervals": pr.n,
        "substeps": pr.substeps,
        "end_at_rest": bool(end_at_rest),
        "betas": list(schedule),
        "stages": [{**s.summary(), **s.stats} for s in stages],
        "iterations_per_stage": [s.iterations for s in stages],
        "n_stages": len(stages),
        "nlp_time_s": sum(s.time for s in stages),
        "n_x": pr.n_x,
        "n_g": pr.n_g,
        "start_value": start_value,
        "start_within_limits": start_flyable,
        "limits": {
            "v_max": limits.v_max,
            "a_max": limits.a_max,
            "turn_rate_max_deg_s": math.degrees(limits.omega_max),
        },
        "caps_min": runner.caps.min(axis=1).tolist(),
        "n_tightened_intervals": int(np.sum(runner.caps.min(axis=0) < 1.0 - LIMIT_MARGIN)),
        "n_tightened": runner.n_tightened,
    }
    traj = None
    message = ""
    if best is None:
        last = stages[-1]
        status, raw = failed_status(last), last.raw_status
        if status is Status.USER_LIMIT:
            message = f"stopped at the iteration cap (max_iter = {max_iter}) with no feasible point"
        else:
            message = f"no stage produced a feasible flight within the limits ({last.raw_status})"
        waypoints = None
    else:
        status, raw = best.status, best.raw_status
        traj = pr.trajectory(best.x)
        waypoints = traj.waypoints
        kin = kinematics(problem.scenario, traj)  # the verdict, as compare gives it
        stats.update(
            best_stage=stages.index(best),
            objective_continuous_exact=best.exact,
            max_defect=best.stats["max_defect"],
            flown={k: getattr(kin, k) for k in ("sample_dt", "max_speed", "max_accel",
                                                 "max_turn_rate_deg_s")},
            within_limits=kin.within,
            constraint_violation=best.violation,
            gain_over_start=(best.exact - start_value) / abs(start_value) if start_value else None,
        )  # fmt: skip
        if "dp_value" in start_stats:
            stats["gain_over_reference"] = stats["gain_over_start"]
        if status is Status.USER_LIMIT:
            message = (
                f"stage {stages.index(best)} (beta = {best.beta:g}) stopped at its iteration "
                f"cap (max_iter = {max_iter}); its flight is feasible and returned"
            )
        elif status is Status.OPTIMAL_INACCURATE:
            message = (
                f"stage {stages.index(best)} (beta = {best.beta:g}) met only the solver's "
                f"acceptable tolerances ({raw}), not tol = {tol:g}; its flight is feasible "
                f"and returned"
            )
        if cont.below:
            status = Status.BELOW_REFERENCE
            message = (
                f"the best OCP stage (continuous J = {best.exact:.10g}) ends below the start "
                f"it came from ({start_value:.10g}), even after a sharper beta, a restart and "
                f"trust regions around the start"
            )
    return Solution(
        status=status,
        waypoints=waypoints,
        raw_status=raw,
        iterations=sum(s.iterations for s in stages),
        build_time=build_time,
        solve_time=time.perf_counter() - t_start - build_time,
        message=message,
        stats=stats,
        trajectory=traj,
    )
