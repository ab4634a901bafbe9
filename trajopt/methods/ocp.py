r"""The ``"ocp"`` method: problem (3) as a continuous-time optimal control problem.

A vehicle model (:data:`trajopt.vehicles.VEHICLES`) transcribed by collocation or multiple
shooting (:data:`trajopt.formulations.ocp.OCP_TRANSCRIPTIONS`) on a control grid of step
``h``, the objective ``(1 / delta) int_0^T C~(r(t)) dt`` by the transcription's quadrature,
solved by an NLP backend through the continuation of :mod:`trajopt.methods.continuation`
(soft to sharp ``beta``, primal-dual warm starts, the ``p5`` frozen-rank stage, never below
the start on the exact continuous metric). After every solve the flight is checked every
0.05 s against the limits and, where it exceeds one between the rows, that limit is
tightened and the stage solved again. The result's ``trajectory`` is the transcription's
own interpolant (:class:`trajopt.ocp_trajectory.OCPTrajectory`). See ``docs/ocp.md``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.bezier import BezierTrajectory
from trajopt.errors import TrajoptError, lookup
from trajopt.evaluate import evaluate
from trajopt.formulations.ocp import OCP_TRANSCRIPTIONS, OCPProgramme, build
from trajopt.formulations.waypoints import line_waypoints
from trajopt.methods.continuation import run_continuation
from trajopt.methods.dp import run_dp
from trajopt.methods.nlp import (
    TAU_SCALE,
    StageResult,
    _check_betas,
    _check_int,
    _check_solver_options,
    rank_weights,
)
from trajopt.ocp_trajectory import OCPTrajectory
from trajopt.problem import Problem
from trajopt.result import Result, Solution
from trajopt.solvers import get_nlp_solver
from trajopt.solvers.nlpsol import NLPSolver, solve_nlp
from trajopt.status import SOLUTION_PRESENT, Status
from trajopt.trajectory import PiecewiseLinear, Trajectory
from trajopt.vehicles import VEHICLES, Limits

__all__ = ["CHECK_DT", "LIMIT_MARGIN", "WARM_STARTS", "run_ocp", "start_trajectory"]

#: Sampling period [s] of the check of the limits as flown after every solve.
CHECK_DT = 0.05
#: Relative margin of every limit row (the flight keeps this much below each limit).
LIMIT_MARGIN = 1e-4
#: How many times a stage is tightened and solved again when its flight exceeds a limit.
MAX_TIGHTEN = 4
#: Relative excess over a limit as flown still counted as within (float rounding).
LIMIT_RTOL = 1e-9
#: Names of the warm starts (besides a Trajectory, a Result or an (M, 2) array).
WARM_STARTS: tuple[str, ...] = ("dp", "ipopt", "line")


# ---------------------------------------------------------------------------- starts
def _derivatives(traj: Trajectory, t: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
    """Position, velocity and acceleration ``(M, 2)`` of ``traj`` at ``t`` (analytic where
    the trajectory has them, else central differences on its samples)."""
    eps = 1e-3
    tt = np.clip(t, 0.0, traj.T)
    p = traj.sample(tt)
    if hasattr(traj, "acceleration") and hasattr(traj, "velocity"):
        return p, traj.velocity(tt), traj.acceleration(tt)
    if hasattr(traj, "velocity"):
        v = traj.velocity(tt)
        lo, hi = np.clip(tt - eps, 0, traj.T), np.clip(tt + eps, 0, traj.T)
        a = (traj.velocity(hi) - traj.velocity(lo)) / (hi - lo)[:, None]
        return p, v, a
    lo, hi = np.clip(tt - eps, 0, traj.T), np.clip(tt + eps, 0, traj.T)
    pl, ph = traj.sample(lo), traj.sample(hi)
    v = (ph - pl) / (hi - lo)[:, None]
    a = (ph - 2 * p + pl) / (0.5 * (hi - lo)[:, None]) ** 2
    return p, v, a


def start_trajectory(problem: Problem, warm_start: Any) -> tuple[Trajectory, str, dict[str, Any]]:
    """The flight a run starts from, its name, and statistics (``dp_value``...).

    ``"dp"``: the DP's waypoints as Bezier control points (within ``V_max``);
    ``"ipopt"``: the same of the waypoint NLP's solution; ``"line"``: the straight line at
    constant speed; a :class:`~trajopt.trajectory.Trajectory` or a
    :class:`~trajopt.result.Result` (its trajectory); an ``(M, 2)`` array: positions at
    ``M`` equally spaced times over ``[0, T]``, flown straight between them.
    """
    sc, T = problem.scenario, problem.T
    if isinstance(warm_start, str):
        name = lookup({k: k for k in WARM_STARTS}, warm_start, "warm_start")
        if name == "dp":
            t0 = time.perf_counter()
            dp = run_dp(problem)
            stats = {"dp_value": float(dp.stats["dp_value"]),
                     "dp_time_s": time.perf_counter() - t0}  # fmt: skip
            return BezierTrajectory(dp.waypoints, T), name, stats
        if name == "ipopt":
            from trajopt.methods.nlp import run_ipopt

            t0 = time.perf_counter()
            sol = run_ipopt(problem)
            if sol.waypoints is None:
                raise TrajoptError(f"warm_start='ipopt': the waypoint NLP failed ({sol.status})")
            stats = {"ipopt_status": str(sol.status), "ipopt_time_s": time.perf_counter() - t0}
            return BezierTrajectory(sol.waypoints, T), name, stats
        return PiecewiseLinear(line_waypoints(sc, problem.n_steps), T), name, {}
    if isinstance(warm_start, Result):
        if warm_start.trajectory is None:
            raise TrajoptError("warm_start: the Result given has no trajectory")
        warm_start = warm_start.trajectory
    if isinstance(warm_start, Trajectory):
        if abs(warm_start.T - T) > 1e-9 * T:
            raise TrajoptError(
                f"warm_start: the trajectory lasts {warm_start.T:g} s, not T = {T:g} s"
            )
        return warm_start, "trajectory", {}
    try:
        pts = np.asarray(warm_start, dtype=float)
    except (TypeError, ValueError):
        pts = np.zeros((0,))
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 2 or not np.all(np.isfinite(pts)):
        raise TrajoptError(
            "warm_start must be 'dp', 'ipopt', 'line', a Trajectory, a Result or an (M, 2) "
            f"array of finite positions [m] with M >= 2; got {warm_start!r:.80}"
        )
    return PiecewiseLinear(pts, T), "positions", {}


@dataclass(frozen=True, eq=False)
class _AtSteps:
    """A trajectory whose ``waypoints`` are its positions at ``t_i = i delta`` (the discrete
    and continuous metrics read ``N`` from them)."""

    base: Trajectory
    n_steps: int

    @property
    def T(self) -> float:
        return self.base.T

    @property
    def waypoints(self) -> NDArray[np.float64]:
        return self.base.sample(np.linspace(0.0, self.T, self.n_steps + 1))

    def sample(self, t: Any) -> NDArray[np.float64]:
        return self.base.sample(t)


def continuous_metric(problem: Problem, traj: Trajectory) -> float:
    """The exact continuous metric of ``traj`` (:func:`trajopt.evaluate`, 1 s samples)."""
    ev = evaluate(problem.scenario, _AtSteps(traj, problem.n_steps), problem.objective,
                  T=problem.T, channel=problem.channel)  # fmt: skip
    return float(ev.objective_continuous)


@dataclass(frozen=True, eq=False)
class BlendedTrajectory:
    """``r(t) = l(t) + lam (b(t) - l(t))``: a trajectory ``b`` drawn towards the straight
    line ``l`` flown at constant speed (``lam = 1``: ``b`` itself). Speeds and
    accelerations are convex combinations of the two, so they shrink with ``lam``."""

    base: Trajectory
    lam: float
    start: NDArray[np.float64]
    end: NDArray[np.float64]

    @property
    def T(self) -> float:
        return self.base.T

    @property
    def waypoints(self) -> NDArray[np.float64]:
        n = self.base.waypoints.shape[0] - 1
        return self.sample(np.linspace(0.0, self.T, n + 1))

    def _line(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        return self.start + (np.clip(t, 0.0, self.T) / self.T)[:, None] * (self.end - self.start)

    def sample(self, t: Any) -> NDArray[np.float64]:
        tt = np.atleast_1d(np.asarray(t, float))
        line = self._line(tt)
        return line + self.lam * (self.base.sample(tt) - line)

    def velocity(self, t: Any) -> NDArray[np.float64]:
        tt = np.atleast_1d(np.asarray(t, float))
        vl = (self.end - self.start) / self.T
        return vl + self.lam * (_derivatives(self.base, tt)[1] - vl)

    def acceleration(self, t: Any) -> NDArray[np.float64]:
        return self.lam * _derivatives(self.base, np.atleast_1d(np.asarray(t, float)))[2]


def _into_limits(traj: Trajectory, pr: OCPProgramme, limits: Limits) -> tuple[Trajectory, float]:
    """``traj`` drawn towards the straight line just enough to keep every limit as flown
    (bisection on ``lam``; ``lam = 1`` when it keeps them already)."""
    if _flyable(traj, pr, limits):
        return traj, 1.0
    sc = pr.scenario
    s, e = np.asarray(sc.start, float), np.asarray(sc.destination, float)
    lo, hi = 0.0, 1.0
    for _ in range(14):
        mid = 0.5 * (lo + hi)
        if _flyable(BlendedTrajectory(traj, mid, s, e), pr, limits):
            lo = mid
        else:
            hi = mid
    return BlendedTrajectory(traj, lo, s, e), lo


def _start_point(
    pr: OCPProgramme, traj: Trajectory
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64] | None]:
    """Node states, controls (and midpoint controls) of ``pr`` read off ``traj``."""
    veh, h, n = pr.vehicle, pr.h, pr.n
    t = np.arange(n + 1) * h
    p, v, a = _derivatives(traj, t)
    states = veh.state_from(p, v)
    if pr.kind == "multiple-shooting":
        tm = (np.arange(n) + 0.5) * h
        _, vm, am = _derivatives(traj, tm)
        if veh.name == "double-integrator":
            controls = np.diff(v, axis=0) / h  # closes the velocity gaps exactly
        else:
            controls = veh.control_from(vm, am)
        return states, controls, None
    controls = veh.control_from(v, a)
    mid = None
    if pr.ix_mid is not None:
        _, vm, am = _derivatives(traj, (np.arange(n) + 0.5) * h)
        mid = veh.control_from(vm, am)
    return states, controls, mid


def _clip_controls(pr: OCPProgramme, u: NDArray[np.float64] | None) -> Any:
    """Controls scaled into their limits (a start outside them is brought inside)."""
    if u is None:
        return None
    lim = pr.scaling.limits
    out = np.array(u, float)
    if pr.vehicle.name == "double-integrator":
        norm = np.linalg.norm(out, axis=1, keepdims=True)
        out *= np.minimum(1.0, lim.a_max / np.maximum(norm, 1e-12))
    else:
        out[:, 0] = np.clip(out[:, 0], -lim.a_max, lim.a_max)
        out[:, 1] = np.clip(out[:, 1], -lim.omega_max, lim.omega_max)
    return out


# ---------------------------------------------------------------------------- checks
_KEYS = ("speed", "accel", "turn")


def flown_report(
    traj: OCPTrajectory, limits: Limits, sample_dt: float = CHECK_DT
) -> dict[str, Any]:
    """Maxima of speed, acceleration and turn rate as flown every ``sample_dt``, their
    relative excess over the limits overall (``excess``) and per interval
    (``interval_excess``, ``(3, n)``), and the positions sampled."""
    t, fl = traj.flown(sample_dt)
    caps = np.array([limits.v_max, limits.a_max, limits.omega_max])
    k = traj.interval_of(t)
    per = np.full((3, traj.n_intervals), -1.0)
    for i, key in enumerate(_KEYS):
        np.maximum.at(per[i], k, fl[key] / caps[i] - 1.0)
    m = max(1, math.ceil(traj.T / sample_dt - 1e-9))
    return {
        "sample_dt": sample_dt,
        "max_speed": float(fl["speed"].max()),
        "max_accel": float(fl["accel"].max()),
        "max_turn_rate_deg_s": float(np.degrees(fl["turn"].max())),
        "excess": {key: float(per[i].max()) for i, key in enumerate(_KEYS)},
        "interval_excess": per,
        "positions": traj.sample(np.linspace(0.0, traj.T, m + 1)),
    }


def _square_overshoot(pr: OCPProgramme, pos: NDArray[np.float64]) -> float:
    lo, hi = pr.scenario.flight_square
    return float(max(lo - pos.min(), pos.max() - hi, 0.0))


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
            over = _square_overshoot(pr, rep["positions"])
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
    transcription: str = "trapezoidal",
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
        The vehicle model (:data:`trajopt.vehicles.VEHICLES`).
    transcription : {"trapezoidal", "hermite-simpson", "multiple-shooting"}
        The transcription (:data:`trajopt.formulations.ocp.OCP_TRANSCRIPTIONS`);
        trapezoidal by default: for the double integrator its flight is exact (a constant
        acceleration per interval) and keeps every limit between the nodes by
        construction, and it was the fastest with the largest gains in
        ``benchmarks/bench_ocp.py``.
    h : float [s]
        Control step; ``T`` must be a whole multiple of it.
    warm_start : "dp", "ipopt", "line", Trajectory, Result or (M, 2) array_like
        The start (see :func:`start_trajectory`). The result never ends below the start's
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
        (maxima at 0.05 s), ``within_limits``, ``max_defect``, ``h``, ``n_intervals``,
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
    options = _check_solver_options(solver_options)
    t0 = time.perf_counter()
    pr = build(problem.scenario, problem.T, problem.objective, vehicle, transcription, h,
               bool(end_at_rest), substeps)  # fmt: skip
    build_time = time.perf_counter() - t0

    limits = pr.scaling.limits
    traj0, start_name, start_stats = start_trajectory(problem, warm_start)
    if start_name in ("dp", "ipopt"):
        # A Bezier curve keeps V_max but not always a_max: make the start flyable.
        traj0, lam = _into_limits(traj0, pr, limits)
        start_stats["start_blend"] = lam
    states, controls, mid = _start_point(pr, traj0)
    if end_at_rest:
        rest = np.flatnonzero(pr.vehicle.rest_state_mask())
        states[np.ix_([0, -1], rest)] = 0.0
    x_start = pr.pack(states, _clip_controls(pr, controls), _clip_controls(pr, mid))
    if pr.n_aux:
        rates = problem.channel.rates(pr.positions(x_start))
        x_start[pr.ix_aux] = problem.objective_fn(rates).reshape(pr.ix_aux.shape)
    # The start is a reference only when it is itself flyable within the limits.
    start_value = continuous_metric(problem, traj0)
    start_flyable = _flyable(traj0, pr, limits) and not end_at_rest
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
        "vehicle": vehicle,
        "transcription": transcription,
        "solver": solver,
        "h": float(h),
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
        status, raw = last.status, last.raw_status
        if status in SOLUTION_PRESENT and status is not Status.USER_LIMIT:
            status = Status.NUMERICAL_ERROR  # "converged" to a point that is not feasible
        if status is Status.USER_LIMIT:
            message = f"stopped at the iteration cap (max_iter = {max_iter}) with no feasible point"
        else:
            message = f"no stage produced a feasible flight within the limits ({last.raw_status})"
        waypoints = None
    else:
        status, raw = best.status, best.raw_status
        traj = pr.trajectory(best.x)
        waypoints = traj.waypoints
        rep = best.stats["flown"]
        stats.update(
            best_stage=stages.index(best),
            objective_continuous_exact=best.exact,
            max_defect=best.stats["max_defect"],
            flown={k: rep[k] for k in ("sample_dt", "max_speed", "max_accel",
                                        "max_turn_rate_deg_s")},
            within_limits={k: rep["excess"][k] <= LIMIT_RTOL for k in ("speed", "accel", "turn")},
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


def _flyable(traj: Trajectory, pr: OCPProgramme, limits: Limits) -> bool:
    """Whether a start keeps the vehicle's limits as flown (sampled every ``CHECK_DT``)."""
    t = np.linspace(0.0, traj.T, max(2, math.ceil(traj.T / CHECK_DT) + 1))
    _, v, a = _derivatives(traj, t)
    veh = pr.vehicle
    fl = veh.flown(v, a)
    if veh.name == "unicycle":
        u = veh.control_from(v, a)
        fl = {"speed": fl["speed"], "accel": np.abs(u[:, 0]), "turn": np.abs(u[:, 1])}
    return all(e <= 1e-6 for e in veh.limit_excess(limits, fl).values())
