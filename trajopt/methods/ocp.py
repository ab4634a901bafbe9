r"""The ``"ocp"`` method: problem (3) as a continuous-time optimal control problem.

A vehicle model (:data:`trajopt.motion.vehicles.VEHICLES`) transcribed by collocation or multiple
shooting (:data:`trajopt.formulations.ocp.OCP_TRANSCRIPTIONS`) on a control grid of step
``h``, the objective ``(1 / delta) int_0^T C~(r(t)) dt`` by the transcription's quadrature,
solved by an NLP backend through the continuation of :mod:`trajopt.methods.continuation`
(soft to sharp ``beta``, primal-dual warm starts, the ``p5`` frozen-rank stage, never below
the start on the exact continuous metric). After every solve the flight is judged by the
verdict of :mod:`trajopt.motion.kinematics` (every 0.05 s) and, where it exceeds a limit
between the rows, that limit is tightened and the stage solved again (the polish). The
result's ``trajectory`` is the transcription's own flight
(:class:`trajopt.motion.ocp_trajectory.OCPTrajectory`), and ``stats["within_limits"]`` the
verdict on it, as ``trajopt compare`` gives it. See ``docs/ocp.md``.

The problem's side constraints are rows of the programme on that flight
(:mod:`trajopt.formulations.ocp.side`), and its objective any with a smooth form
(:func:`trajopt.formulations.surrogates.smooth_objective`). Every solve's flight is judged by
each constraint's exact check as flown; a broken budget or floor moves its rows in and the
stage is solved again (with the limits, in the polish), and a stage is kept only if every
verdict holds.

The pipeline of :func:`run_ocp`: check the options, build the programme, start (the flight a
run starts from, read off as the programme's point), solve by continuation (each stage
polished), evaluate the best stage's flight, report. With ``Scenario.altitude`` the programme
has the height as a state and the start, the verdict and the never-below rule are those of
:mod:`trajopt.methods.ocp_altitude` (``docs/altitude.md``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import TrajoptError, lookup
from trajopt.formulations.ocp import (
    DEFAULT_TRANSCRIPTION,
    OCP_TRANSCRIPTIONS,
    OCPProgramme,
    build,
    control_step,
)
from trajopt.formulations.ocp.altitude import build_altitude
from trajopt.formulations.ocp.derivatives import stage_window
from trajopt.formulations.smoothing import TAU_SCALE, rank_weights
from trajopt.formulations.surrogates import SmoothObjective, smooth_objective
from trajopt.methods.continuation import (
    Continuation,
    StageResult,
    failed_status,
    run_continuation,
)
from trajopt.methods.ocp_altitude import (
    altitude_flown_report,
    altitude_keeps,
    altitude_start_trajectory,
    check_altitude_ocp,
    kept_start,
)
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
from trajopt.methods.steps import (
    Clock,
    below_message,
    broken,
    check_betas,
    check_bool,
    check_int,
    check_positive,
    gain,
    side_verdicts,
    start_record,
    violation,
)
from trajopt.methods.window_solve import window_record, windowed_solve
from trajopt.motion.kinematics import kinematics
from trajopt.motion.trajectory import Trajectory
from trajopt.motion.vehicles import VEHICLES
from trajopt.problem.constraints import MinRate, NoFly, Verdict
from trajopt.problem.problem import Problem
from trajopt.result import Solution
from trajopt.solvers import get_nlp_solver
from trajopt.solvers.nlpsol import NLPOutcome, NLPSolver, check_solver_options, solve_nlp
from trajopt.status import SOLUTION_PRESENT, Status

__all__ = ["LIMIT_MARGIN", "MAX_TIGHTEN", "run_ocp"]

#: Relative margin of every limit row (the flight keeps this much below each limit).
LIMIT_MARGIN = 1e-4
#: How many times a stage is tightened and solved again when its flight exceeds a limit.
MAX_TIGHTEN = 4
#: A broken budget's or floor's rows move in by what its verdict misses and this share more.
SIDE_SHIFT_EXTRA = 0.1
#: The OCP transcriptions that are stage-wise (states and controls per stage, gaps ordered
#: stage by stage): what a structure-exploiting backend (fatrop) can run.
STAGEWISE: tuple[str, ...] = ("multiple-shooting",)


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
        The start (:func:`start_trajectory`: with side constraints, ``"dp"`` is the DP of
        the problem as posed, or with floors the straight line; files, timed
        samples and OCP states by :func:`trajopt.methods.starts.flight_start`). The result
        never ends below the start's exact continuous metric when the start is within the
        limits and keeps the side constraints as flown (else
        :attr:`Status.BELOW_REFERENCE`); a start that breaks one is named in the message.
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
        ``start_value``, ``gain_over_start``; with side constraints, each stage's
        ``constraints_ok`` and ``constraints_broken``, ``n_side_rows``, ``side_blocks``,
        ``start_constraints_broken`` and ``side_shift_max``.
    """
    clock = Clock()
    opts = _check(
        problem, vehicle=vehicle, transcription=transcription, h=h, end_at_rest=end_at_rest,
        substeps=substeps, solver=solver, betas=betas, max_iter=max_iter, tol=tol,
        verbose=verbose, solver_options=solver_options,
    )  # fmt: skip
    if problem.scenario.uavs:  # a fleet: the joint OCP
        from trajopt.methods.fleet_ocp import run_ocp_fleet

        return run_ocp_fleet(problem, opts, warm_start, clock,
                             lambda mp, m: _Runner(mp, m, opts, None), MAX_TIGHTEN)  # fmt: skip
    with clock.build():
        pr = _build(problem, opts)
    start = _start(problem, pr, warm_start, opts.end_at_rest)
    runner = _Runner(problem, pr, opts, start.x)
    cont = run_continuation(
        runner, start.x, opts.schedule, tol=opts.tol, first_mode="cold", start_name=start.name,
        reference=start.reference, ranked=pr.ranked, start_center="start",
    )  # fmt: skip
    stats = _stats(pr, opts, start, runner, cont.stages)
    return clock.solution(**_report(problem, pr, opts, start, cont, stats))


def _build(problem: Problem, opts: _Options) -> OCPProgramme:
    """The programme: the planar one, or with altitude the height a state."""
    if problem.scenario.altitude is not None:
        h = control_step(problem.T, opts.h)
        return build_altitude(problem.step_scenario, problem.T, opts.smooth, h, opts.end_at_rest,
                              opts.transcription)  # fmt: skip
    return build(problem.step_scenario, problem.T, opts.smooth, opts.vehicle,
                 opts.transcription, opts.h, opts.end_at_rest, opts.substeps,
                 problem.constraints)  # fmt: skip


# ---------------------------------------------------------------------------- check
@dataclass(frozen=True)
class _Options:
    """The options of one :func:`run_ocp` call, checked."""

    vehicle: str
    transcription: str
    h: Any
    end_at_rest: bool
    substeps: int | None
    solver: str
    spec: NLPSolver
    schedule: tuple[float, ...]
    max_iter: int
    tol: float
    verbose: bool
    solver_options: dict[str, Any]
    smooth: SmoothObjective


def _check(
    problem: Problem, *, vehicle: str, transcription: str, h: Any, end_at_rest: Any,
    substeps: Any, solver: str, betas: Any, max_iter: Any, tol: Any, verbose: Any,
    solver_options: Any,
) -> _Options:  # fmt: skip
    """Check :func:`run_ocp`'s options (bad input: :class:`TrajoptError`) before anything is
    built (``h`` by the build)."""
    lookup(VEHICLES, vehicle, "vehicle")
    lookup(OCP_TRANSCRIPTIONS, transcription, "OCP transcription")
    spec = _solver_for(solver, transcription, problem)
    if problem.scenario.altitude is not None:
        check_altitude_ocp(vehicle, transcription, spec.structure_options is not None)
    verbose = check_bool("verbose", verbose)
    end_at_rest = check_bool("end_at_rest", end_at_rest)
    smooth = smooth_objective(problem.objective_fn)
    schedule = check_betas(betas, smooth.schedule)
    max_iter = check_int("max_iter", max_iter, 1)
    tol = check_positive("tol", tol)
    if substeps is not None:
        substeps = check_int("substeps", substeps, 1)
    options = check_solver_options(spec, solver_options)
    return _Options(
        vehicle, transcription, h, end_at_rest, substeps, solver, spec, schedule, max_iter,
        tol, verbose, options, smooth,
    )  # fmt: skip


def _solver_for(name: str, transcription: str, problem: Problem) -> NLPSolver:
    """The backend ``name``; a structure-exploiting one only for a stage-wise programme
    (which the side constraints' rows, after every stage, are not)."""
    spec = get_nlp_solver(name)
    if spec.structure_options is not None and transcription not in STAGEWISE:
        raise TrajoptError(
            f"solver {name!r} needs a stage-wise programme: of the OCP transcriptions only "
            f"{', '.join(STAGEWISE)}, not {transcription!r}; pass "
            f"transcription={STAGEWISE[0]!r} or solver='ipopt'"
        )
    if spec.structure_options is not None and problem.constraints:
        raise TrajoptError(
            f"solver {name!r} runs stage-wise programmes only, and the OCP holds the side "
            "constraints in rows after every stage; use solver ipopt or sqpmethod"
        )
    return spec


# ---------------------------------------------------------------------------- start
@dataclass(frozen=True)
class _Start:
    """Where a run starts: the flight ``traj``, its name, what it did (``stats``), the
    programme's point ``x`` read off it, its exact continuous metric ``value``, whether it
    keeps the limits as flown (``flyable``), the side constraints it breaks as flown
    (``broken``), and the value the result must not end below (``reference``: ``value``
    when it keeps both, else None)."""

    traj: Trajectory
    name: str
    stats: dict[str, Any]
    x: NDArray[np.float64]
    value: float
    flyable: bool
    reference: float | None
    broken: tuple[str, ...] = ()


#: The starts drawn into the limits (a Bezier curve keeps V_max but not always a_max).
_BLENDED = ("dp", "ipopt")


def _start(problem: Problem, pr: OCPProgramme, warm_start: Any, end_at_rest: bool) -> _Start:
    """The :class:`_Start` of ``warm_start`` (a DP or NLP start drawn into the limits;
    with altitude a flight ``(x, y, h)``: :mod:`trajopt.methods.ocp_altitude`)."""
    altitude = problem.scenario.altitude is not None
    warm_start, given = flight_start(problem, warm_start, None if altitude else pr.vehicle.name)
    if altitude:  # files, results, flights; positions (M, 2) or (M, 3)
        traj0, name, stats = altitude_start_trajectory(problem, warm_start)
        within = altitude_keeps(problem.scenario, pr)
    else:
        traj0, name, stats = start_trajectory(problem, warm_start)
        within = None
    name = given or name
    if name in _BLENDED:
        traj0, stats["start_blend"] = into_limits(traj0, pr, pr.scaling.limits, within)
    value = continuous_metric(problem, traj0)
    if within is None:
        keeps = flyable(traj0, pr, pr.scaling.limits) and not end_at_rest
    else:
        keeps = within(traj0) and not end_at_rest
    bad = tuple(broken(side_verdicts(problem, traj0)))
    x = _start_point(problem, pr, traj0, end_at_rest)
    ref = value if keeps and not bad else None
    return _Start(traj0, name, stats, x, value, keeps, ref, bad)


def _start_point(
    problem: Problem, pr: OCPProgramme, traj: Trajectory, end_at_rest: bool
) -> NDArray[np.float64]:
    """The programme's primal point on ``traj``: its states and controls (clipped into the
    limits; at rest at both ends if asked), the ``p5`` auxiliaries at its exact rates."""
    states, controls, mid = start_point(pr, traj)
    if end_at_rest:
        states[np.ix_([0, -1], pr.rest_columns)] = 0.0
    x = pr.pack(states, clip_controls(pr, controls), clip_controls(pr, mid))
    if pr.n_aux:
        rates = problem.channel.rates(pr.positions(x))
        x[pr.ix_aux] = problem.objective_fn(rates).reshape(pr.ix_aux.shape)
    return x


# ---------------------------------------------------------------------------- solve
class _Runner:
    """The continuation's ``stage``: one solve of the programme, polished (the limits'
    caps tightened where the flight exceeds them, a budget's or a floor's rows moved in by
    what its exact verdict misses, and solved again)."""

    def __init__(self, problem: Problem, pr: OCPProgramme, opts: _Options, start: Any) -> None:
        self.problem, self.pr, self.opts, self.start = problem, pr, opts, start
        self.caps = np.full((3, pr.n), 1.0 - LIMIT_MARGIN)  # per interval, tightened as needed
        self.square_margin = 0.0
        self.side_shift = np.zeros(pr.n_side)  # scaled, moved in as needed
        self.n_tightened = 0
        # A structure-exploiting backend reads the plain symbolic NLP.
        self.programme = pr.plain if opts.spec.structure_options is not None else pr
        # the near-UE window of the shared stage (city scale), picked per solve
        plain = self.programme is not pr
        self.window = None if plain else stage_window(pr.callbacks)
        sc, limits = problem.scenario, pr.scaling.limits
        if sc.altitude is None:
            self.report: Any = lambda traj: flown_report(traj, limits)
        else:  # the climb rate and the heights judged too
            self.report = lambda traj: altitude_flown_report(sc, traj, limits)

    def __call__(
        self, x0: Any, lx: Any, lg: Any, *, mode: str, beta: float, tol: float, start: str,
        ranked: bool = False, center: Any = None, radius: float | None = None,
    ) -> StageResult:  # fmt: skip
        pr = self.pr
        ranked = ranked and pr.ranked
        weights = self._weights(center, x0) if ranked else self.opts.smooth.weights
        center_m = None
        if radius is not None:
            ref = center.x if isinstance(center, StageResult) else self.start
            center_m = np.asarray(ref, float)[pr.ix_state[:, :2]] * 1000.0
        total_iter, total_time = 0, 0.0
        for attempt in range(MAX_TIGHTEN + 1):
            p = pr.params(beta, TAU_SCALE / beta, 0.0 if ranked else 1.0, self.caps, weights,
                          self.opts.smooth.energy_weight)  # fmt: skip
            b = pr.bounds(self.caps, self.square_margin, center_m, radius, fix_aux=ranked,
                          side_shift=self.side_shift)  # fmt: skip
            out = self._solve(x0, lx, lg, p, b, mode, tol)
            total_iter += out.iterations
            total_time += out.time
            if out.x is None or not np.all(np.isfinite(out.x)):
                bad = out.status if out.status not in SOLUTION_PRESENT else Status.NUMERICAL_ERROR
                return StageResult.empty(beta, bad, out.raw_status, total_iter, total_time, start)
            traj = pr.trajectory(out.x)
            rep = self.report(traj)
            over = square_overshoot(pr, rep["positions"])
            verdicts = side_verdicts(self.problem, traj)
            # rows are moved in only from a point the solver calls a solution
            missed = (verdicts, traj, out.g) if out.status in SOLUTION_PRESENT else None
            if attempt == MAX_TIGHTEN or not self._polish(rep["interval_excess"], over, missed):
                break
            x0, lx, lg, mode = out.x, out.lam_x, out.lam_g, "warm"  # solve again from here
        flown_excess = max(max(rep["excess"].values()), over / 1000.0, 0.0)
        return StageResult(
            beta=beta, status=out.status, raw_status=out.raw_status, iterations=total_iter,
            time=total_time, x=out.x, lam_x=out.lam_x, lam_g=out.lam_g,
            waypoints=traj.waypoints, surrogate=pr.surrogate_value(out.x, p),
            exact=continuous_metric(self.problem, traj),
            violation=max(violation(pr.scenario, out.x, out.g, b), flown_excess), start=start,
            stats={**_stage_stats(pr, out.x, attempt, rep, verdicts), **window_record(out)},
            constraints_ok=all(v.satisfied for v in verdicts) if verdicts else None,
        )  # fmt: skip

    def _weights(self, center: Any, x0: Any) -> NDArray[np.float64]:
        """Frozen-rank weights ``(n_q, K)`` at the quadrature points of a point."""
        x = center.x if isinstance(center, StageResult) else x0
        pos = self.pr.positions(x)
        return rank_weights(self.problem, np.vstack([pos, pos[-1:]]))

    def _solve(
        self, x0: Any, lx: Any, lg: Any, p: Any, b: Any, mode: str, tol: float
    ) -> NLPOutcome:
        """One solve of the programme at parameters ``p`` and bounds ``b`` (on a stage with
        a near-UE window, picked at ``x0`` and checked at the answer:
        :func:`~trajopt.methods.window_solve.windowed_solve`)."""
        o = self.opts

        def once(x0: Any, lx: Any, lg: Any, mode: str) -> NLPOutcome:
            return solve_nlp(
                self.programme, o.spec, x0=x0, p=p, bounds=b, mode=mode, max_iter=o.max_iter,
                tol=tol, lam_x0=lx, lam_g0=lg, verbose=o.verbose, options=o.solver_options,
            )  # fmt: skip

        return windowed_solve(self.window, self._positions_km, once, x0, lx, lg, mode,
                              float(p[0]))  # fmt: skip

    def _positions_km(self, x: Any) -> NDArray[np.float64]:
        """The quadrature points of ``x``, ``(2, n_q)`` [km]: what the stage evaluates."""
        return self.pr.positions(x).T / 1000.0

    def _polish(
        self, per: NDArray[np.float64], over: float, missed: tuple[Any, ...] | None
    ) -> bool:
        """Tighten what the flight exceeds between the rows: each limit on the intervals
        where it does, by the excess seen (``per``, ``(3, n)``), the square by its
        overshoot ``over`` [m], and the rows of every budget or floor whose verdict
        ``missed`` (``(verdicts, flight, g)`` of a solution, or None) finds broken.
        Whether anything was (then the stage is solved again)."""
        bad = per > LIMIT_RTOL
        moved = missed is not None and self._move_side_rows(*missed)
        if not bad.any() and over <= 1e-9 and not moved:
            return False
        self.caps[bad] *= (1.0 - LIMIT_MARGIN) / (1.0 + per[bad])
        if over > 1e-9:
            self.square_margin += over + 1e-3
        self.n_tightened += 1
        return True

    def _move_side_rows(
        self, verdicts: Sequence[Verdict], flight: Trajectory, g: NDArray[np.float64]
    ) -> bool:
        """Move the rows of every broken budget or floor in, and :data:`SIDE_SHIFT_EXTRA`
        more: a floor's rows to where the soft capacities exceed the exact ones at this
        flight (each UE's gap), a budget's by what its verdict misses. A keep-out is not
        moved: its margin is proven (``docs/ocp.md``), and a zone broken all the same
        breaks the stage. Whether any row moved."""
        side, moved = self.pr.side, False
        rows_g = g[-self.pr.n_side :]
        for i, v in enumerate(verdicts):
            c = self.problem.constraints[i]
            if v.satisfied or isinstance(c, NoFly):
                continue
            for rows, owner, scale in zip(side.slices, side.owners, side.scales, strict=True):
                if owner != i:
                    continue
                if isinstance(c, MinRate):
                    gap = rows_g[rows] - _floor_slack(self.problem, c, flight) / scale
                    want = gap * (1.0 + SIDE_SHIFT_EXTRA)
                    self.side_shift[rows] = np.maximum(self.side_shift[rows], want)
                else:
                    self.side_shift[rows] += -v.margin * (1.0 + SIDE_SHIFT_EXTRA) / scale
                moved = True
        return moved


def _floor_slack(problem: Problem, floor: MinRate, flight: Trajectory) -> NDArray[np.float64]:
    """The exact ``c_k - r_min`` [bps/Hz] of the floor's UEs at ``flight``'s waypoints (the
    discrete capacities its verdict reads), in the order of its rows."""
    ues, r_min = floor.floors(problem.scenario.n_ue)
    capacity = problem.channel.rates(flight.waypoints[:-1]).mean(axis=0)
    return capacity[ues] - r_min


def _stage_stats(
    pr: OCPProgramme, x: NDArray[np.float64], attempt: int, rep: Mapping[str, Any],
    verdicts: Sequence[Verdict],
) -> dict[str, Any]:  # fmt: skip
    """A stage's record: its solves, defect and flown maxima (and its broken constraints)."""
    stats: dict[str, Any] = {
        "attempts": attempt + 1,
        "max_defect": pr.max_defect(x),
        "flown": {k: v for k, v in rep.items() if k not in ("positions", "interval_excess")},
    }
    if verdicts:
        stats["constraints_broken"] = broken(verdicts)
    return stats


# ---------------------------------------------------------------------------- report
def _stats(
    pr: OCPProgramme, opts: _Options, start: _Start, runner: _Runner, stages: list[StageResult]
) -> dict[str, Any]:
    """The run's ``stats``: the start, the options, the programme, every stage, the caps."""
    limits, alt = pr.scaling.limits, pr.scenario.altitude
    return {
        **start_record(start.name, start.stats),
        "vehicle": opts.vehicle,
        "transcription": opts.transcription,
        "solver": opts.solver,
        "h": pr.h,
        "n_intervals": pr.n,
        "substeps": pr.substeps,
        "end_at_rest": opts.end_at_rest,
        "betas": list(opts.schedule),
        "stages": [{**s.summary(), **s.stats} for s in stages],
        "iterations_per_stage": [s.iterations for s in stages],
        "n_stages": len(stages),
        "nlp_time_s": sum(s.time for s in stages),
        "n_x": pr.n_x,
        "n_g": pr.n_g,
        "start_value": start.value,
        "start_within_limits": start.flyable,
        "limits": {
            "v_max": limits.v_max,
            "a_max": limits.a_max,
            "turn_rate_max_deg_s": math.degrees(limits.omega_max),
            **({} if alt is None else {"vz_max": alt.vz_max, "heights": [alt.min, alt.max]}),
        },
        "caps_min": runner.caps.min(axis=1).tolist(),
        "n_tightened_intervals": int(np.sum(runner.caps.min(axis=0) < 1.0 - LIMIT_MARGIN)),
        "n_tightened": runner.n_tightened,
        **_side_stats(pr, start, runner),
    }


def _side_stats(pr: OCPProgramme, start: _Start, runner: _Runner) -> dict[str, Any]:
    """The side constraints' facts (none without them): their rows, the start's verdict,
    how far the rows were moved in."""
    if not pr.constraints:
        return {}
    side = pr.side
    return {
        "n_side_rows": pr.n_side,
        "side_blocks": [{"rows": k, "what": what} for what, k in side.blocks],
        "start_constraints_broken": list(start.broken),
        "side_shift_max": float(np.max(runner.side_shift, initial=0.0)),
    }


def _report(
    problem: Problem, pr: OCPProgramme, opts: _Options, start: _Start, cont: Continuation,
    stats: dict[str, Any],
) -> dict[str, Any]:  # fmt: skip
    """The :class:`Solution`'s fields: the best stage's flight, evaluated by the verdict
    (its facts in ``stats``), its status and message; :attr:`Status.BELOW_REFERENCE` if it
    ends below the start."""
    stages, best = cont.stages, cont.best
    if problem.scenario.altitude is not None:  # never below the 3D start: else the start
        kept = kept_start(problem, start.traj, start.name, start.reference, best, stats)
        if kept is not None:
            return {**kept, "iterations": _iterations(stages)}
    if best is None:
        last = stages[-1]
        status = failed_status(last)
        if status is Status.USER_LIMIT:
            message = (
                f"stopped at the iteration cap (max_iter = {opts.max_iter}) with no feasible point"
            )
        else:
            message = f"no stage produced a feasible flight within the limits ({last.raw_status})"
        broke = sorted({c for st in stages for c in st.stats.get("constraints_broken", [])})
        if broke:
            message += "; the stages broke, as flown: " + ", ".join(broke)
        return dict(status=status, waypoints=None, raw_status=last.raw_status,
                    iterations=_iterations(stages), message=message, stats=stats,
                    trajectory=None)  # fmt: skip
    traj = pr.trajectory(best.x)
    _evaluate(problem, start, stages, best, traj, stats)
    return dict(status=Status.BELOW_REFERENCE if cont.below else best.status,
                waypoints=traj.waypoints, raw_status=best.raw_status,
                iterations=_iterations(stages), message=_message(opts, start, cont),
                stats=stats, trajectory=traj)  # fmt: skip


def _iterations(stages: list[StageResult]) -> int:
    return sum(s.iterations for s in stages)


def _evaluate(
    problem: Problem, start: _Start, stages: list[StageResult], best: StageResult,
    traj: Trajectory, stats: dict[str, Any],
) -> None:  # fmt: skip
    """The best stage's facts in ``stats``: its flight judged by the verdict (as compare
    gives it), its defect and violation, its gain over the start."""
    kin = kinematics(problem.scenario, traj)
    stats.update(
        best_stage=stages.index(best),
        objective_continuous_exact=best.exact,
        max_defect=best.stats["max_defect"],
        flown={k: getattr(kin, k) for k in ("sample_dt", "max_speed", "max_accel",
                                             "max_turn_rate_deg_s")},
        within_limits=kin.within,
        constraint_violation=best.violation,
        gain_over_start=gain(best.exact, start.value),
    )  # fmt: skip
    if "dp_value" in start.stats and not start.broken:
        stats["gain_over_reference"] = stats["gain_over_start"]


def _message(opts: _Options, start: _Start, cont: Continuation) -> str:
    """What the status alone does not say: the best stage stopped at its cap or met only
    the acceptable tolerances, or ended below the start."""
    best = cont.best
    assert best is not None
    which = f"stage {cont.stages.index(best)} (beta = {best.beta:g})"
    if cont.below:
        return below_message(
            "the best OCP stage", best.exact, start.value, metric="continuous",
            origin="the start it came from",
            after=", even after a sharper beta, a restart and trust regions around the start",
        )  # fmt: skip
    if best.status is Status.USER_LIMIT:
        return (
            f"{which} stopped at its iteration cap (max_iter = {opts.max_iter}); its flight "
            "is feasible and returned"
        )
    if best.status is Status.OPTIMAL_INACCURATE:
        return (
            f"{which} met only the solver's acceptable tolerances ({best.raw_status}), not "
            f"tol = {opts.tol:g}; its flight is feasible and returned"
        )
    if start.broken:
        return (
            f"no claim against the start ({start.stats.get('start', start.name)}): its "
            "flight breaks, as flown, " + ", ".join(start.broken)
        )
    return ""
