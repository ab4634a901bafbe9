r"""The ``"ocp"`` method for a fleet: the joint OCP (:mod:`trajopt.formulations.ocp.fleet`)
by the one-UAV OCP's steps (``docs/ocp.md``, *Several UAVs*).

1. start (:func:`~trajopt.methods.fleet_start.resolve_fleet_start`): the joint DP of two
   UAVs, the coordinate-descent heuristic of more, or the lines; each UAV's waypoints as
   Bezier control points drawn into its limits (:func:`~trajopt.methods.ocp_flight.into_limits`)
   give the programme's first point;
2. beta continuation with its safeguards (:func:`~trajopt.methods.continuation.run_continuation`),
   every solve polished per UAV as the one-UAV OCP's (each UAV's limits tightened on the
   intervals where its flight exceeds them, its budget's rows moved in), every stage judged
   on the exact ``J`` of its waypoints and kept only if the separation
   (:func:`~trajopt.motion.fleet_verdict.separation`, sampled), every UAV's limits and
   every side constraint hold as flown;
3. never below the start on the exact ``J``: when no stage ends at or above a start that
   keeps the separation and the limits, the start itself is returned
   (:func:`~trajopt.methods.continuation.keep_start`, :attr:`Status.FEASIBLE`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import TrajoptError
from trajopt.formulations.ocp import OCPProgramme
from trajopt.formulations.ocp.fleet import FleetOCPProgramme, build_fleet
from trajopt.formulations.smoothing import TAU_SCALE
from trajopt.methods.continuation import (
    Continuation,
    StageResult,
    failed_status,
    keep_start,
    run_continuation,
)
from trajopt.methods.fleet_start import resolve_fleet_start
from trajopt.methods.ocp_flight import (
    clip_controls,
    flown_report,
    into_limits,
    square_overshoot,
    start_point,
)
from trajopt.methods.starts import Start
from trajopt.methods.steps import (
    Clock,
    broken,
    exact_objective,
    gain,
    side_verdicts,
    start_record,
    violation,
)
from trajopt.model.fleet import fleet_of
from trajopt.motion.bezier import BezierTrajectory
from trajopt.motion.fleet_flight import FleetFlight
from trajopt.motion.fleet_path import FleetPath
from trajopt.motion.fleet_verdict import fleet_kinematics, separation
from trajopt.problem.problem import Problem
from trajopt.result import Solution
from trajopt.solvers.nlpsol import solve_nlp
from trajopt.status import SOLUTION_PRESENT, Status

__all__ = ["Polisher", "run_ocp_fleet"]

#: ``(member problem, member programme) -> polish``: one UAV's one-UAV polish, whose
#: ``caps``, ``square_margin``, ``side_shift``, ``n_tightened`` and ``_polish(excess,
#: overshoot, missed)`` are the one-UAV OCP's (:class:`trajopt.methods.ocp._Runner`).
Polisher = Callable[[Problem, OCPProgramme], Any]


def run_ocp_fleet(
    problem: Problem, opts: Any, warm_start: Any, clock: Clock, polisher: Polisher,
    max_tighten: int,
) -> Solution:  # fmt: skip
    """The joint OCP of ``problem``'s fleet (the module's steps), with the checked options
    of :func:`~trajopt.methods.ocp.run_ocp`; ``polisher(member problem, member programme)``
    makes a UAV's one-UAV polish (its caps, square margin and side shifts, and ``_polish``),
    ``max_tighten`` the re-solves a stage may take."""
    if opts.spec.structure_options is not None:
        raise TrajoptError(
            f"solver {opts.solver!r} runs stage-wise programmes only, and a fleet's OCP couples "
            "its UAVs at every point (the rate and the separation); use solver ipopt or sqpmethod"
        )
    with clock.build():
        pr = build_fleet(problem.step_scenario, problem.T, opts.smooth, opts.vehicle,
                         opts.transcription, opts.h, opts.end_at_rest, opts.substeps,
                         problem.constraints)  # fmt: skip
    start = _start(problem, warm_start)
    assert start.waypoints is not None
    runner = _FleetRunner(problem, pr, opts, polisher, max_tighten)
    x0, blends = runner.start_point(start.waypoints)
    runner.x_start = x0
    cont = run_continuation(
        runner, x0, opts.schedule, tol=opts.tol, first_mode="cold", start_name=start.name,
        reference=start.reference, ranked=False, start_center="start",
    )  # fmt: skip
    stats = _stats(pr, opts, start, runner, cont, blends)
    return clock.solution(**_report(problem, pr, start, cont, stats))


def _start(problem: Problem, warm_start: Any) -> Start:
    """The fleet's start (:func:`~trajopt.methods.fleet_start.resolve_fleet_start`), no
    reference when it breaks a side constraint as flown (the grid starts ignore budgets):
    then there is no claim, and ``stats["start_constraints_broken"]`` names them."""
    start = resolve_fleet_start(problem, warm_start)
    assert start.waypoints is not None
    bad = broken(side_verdicts(problem, FleetPath(start.waypoints, problem.T)))
    start.stats["start_constraints_broken"] = bad
    return dataclasses.replace(start, reference=None) if bad else start


class _FleetRunner:
    """The continuation's ``stage``: one solve of the joint programme, polished per UAV by
    that UAV's one-UAV runner (its caps, square margin and side shifts)."""

    def __init__(
        self, problem: Problem, pr: FleetOCPProgramme, opts: Any, polisher: Polisher,
        max_tighten: int,
    ) -> None:  # fmt: skip
        self.problem, self.pr, self.opts, self.max_tighten = problem, pr, opts, max_tighten
        fleet = fleet_of(problem.scenario)
        self.members = [
            Problem(fleet.member(problem.scenario, u), problem.T, problem.objective_fn,
                    problem.constraints)
            for u in range(fleet.n)
        ]  # fmt: skip
        self.uavs = [polisher(mp, m) for mp, m in zip(self.members, pr.members, strict=True)]
        self.x_start: NDArray[np.float64] | None = None

    def start_point(self, wp: NDArray[np.float64]) -> tuple[NDArray[np.float64], list[float]]:
        """The programme's point on each UAV's waypoints flown as a Bezier curve drawn into
        its limits, and each curve's blend ``lambda``."""
        parts, blends = [], []
        for u, m in enumerate(self.pr.members):
            traj, lam = into_limits(BezierTrajectory(wp[:, u], self.problem.T), m,
                                    m.scaling.limits)  # fmt: skip
            states, controls, mid = start_point(m, traj)
            if m.end_at_rest:
                rest = m.rest_columns
                states[np.ix_([0, -1], rest)] = 0.0
            parts.append(m.pack(states, clip_controls(m, controls), clip_controls(m, mid)))
            blends.append(lam)
        return self.pr.pack(parts), blends

    def __call__(
        self, x0: Any, lx: Any, lg: Any, *, mode: str, beta: float, tol: float, start: str,
        ranked: bool = False, center: Any = None, radius: float | None = None,
    ) -> StageResult:  # fmt: skip
        pr, o = self.pr, self.opts
        centers = None
        if radius is not None:
            ref = center.x if isinstance(center, StageResult) else self.x_start
            centers = [np.asarray(xu)[m.ix_state[:, :2]] * 1000.0
                       for m, xu in zip(pr.members, pr.split(ref), strict=True)]  # fmt: skip
        total_iter, total_time = 0, 0.0
        for attempt in range(self.max_tighten + 1):
            caps = [r.caps for r in self.uavs]
            p = pr.params(beta, TAU_SCALE / beta, 1.0, caps)
            b = pr.bounds(caps, [r.square_margin for r in self.uavs], centers, radius,
                          [r.side_shift for r in self.uavs])  # fmt: skip
            out = solve_nlp(
                pr, o.spec, x0=x0, p=p, bounds=b, mode=mode, max_iter=o.max_iter, tol=tol,
                lam_x0=lx, lam_g0=lg, verbose=o.verbose, options=o.solver_options,
            )  # fmt: skip
            total_iter += out.iterations
            total_time += out.time
            if out.x is None or not np.all(np.isfinite(out.x)):
                bad = out.status if out.status not in SOLUTION_PRESENT else Status.NUMERICAL_ERROR
                return StageResult.empty(beta, bad, out.raw_status, total_iter, total_time, start)
            flight = pr.trajectory(out.x)
            reps, polished = self._polish(flight, out)
            if attempt == self.max_tighten or not polished:
                break
            x0, lx, lg, mode = out.x, out.lam_x, out.lam_g, "warm"  # solve again from here
        excess = max(max(max(r["excess"].values()) for r in reps), 0.0)
        sep = separation(flight, self.problem.scenario.separation)
        bad = ([] if sep.satisfied else ["separation"]) + broken(
            side_verdicts(self.problem, flight)
        )
        return StageResult(
            beta=beta, status=out.status, raw_status=out.raw_status, iterations=total_iter,
            time=total_time, x=out.x, lam_x=out.lam_x, lam_g=out.lam_g,
            waypoints=np.asarray(flight.points), surrogate=pr.surrogate_value(out.x, p),
            exact=exact_objective(self.problem, np.asarray(flight.points)),
            violation=max(violation(pr.scenario, out.x, out.g, b), excess), start=start,
            stats={"attempts": attempt + 1, "max_defect": pr.max_defect(out.x),
                   "min_separation_m": sep.min_distance_m, "constraints_broken": bad},
            constraints_ok=not bad,
        )  # fmt: skip

    def _polish(self, flight: FleetFlight, out: Any) -> tuple[list[dict[str, Any]], bool]:
        """Each UAV's flown report, and whether any UAV's runner tightened its limits or
        moved its rows (then the stage is solved again)."""
        reps, polished = [], False
        for u, (r, m) in enumerate(zip(self.uavs, self.pr.members, strict=True)):
            fl = flight.members[u]
            rep = flown_report(fl, m.scaling.limits)
            over = square_overshoot(m, rep["positions"])
            verdicts = side_verdicts(self.members[u], fl)
            g_u = out.g[self.pr.g_slices[u]] if out.g is not None else None
            missed = (verdicts, fl, g_u) if out.status in SOLUTION_PRESENT else None
            polished = r._polish(rep["interval_excess"], over, missed) or polished
            reps.append(rep)
        return reps, polished


def _stats(
    pr: FleetOCPProgramme, opts: Any, start: Start, runner: _FleetRunner,
    cont: Continuation, blends: list[float],
) -> dict[str, Any]:  # fmt: skip
    """The run's ``stats``: the start, the options, the programme, every stage."""
    lead = pr.members[0]
    return {
        **start_record(start.name, start.stats),
        "start_blend": blends,
        "vehicle": opts.vehicle,
        "transcription": opts.transcription,
        "solver": opts.solver,
        "h": lead.h,
        "n_intervals": lead.n,
        "substeps": lead.substeps,
        "end_at_rest": opts.end_at_rest,
        "betas": list(opts.schedule),
        "stages": [{**s.summary(), **s.stats} for s in cont.stages],
        "iterations_per_stage": [s.iterations for s in cont.stages],
        "n_stages": len(cont.stages),
        "nlp_time_s": sum(s.time for s in cont.stages),
        "n_x": pr.n_x,
        "n_g": pr.n_g,
        "n_separation_rows": pr.n_sep,
        "separation_rows_dt": float(pr.sep_times[0]) if pr.sep_times.size else lead.h,
        "separation_rho_m": pr.rho.tolist(),
        "n_tightened": [r.n_tightened for r in runner.uavs],
    }


def _report(
    problem: Problem, pr: FleetOCPProgramme, start: Start, cont: Continuation,
    stats: dict[str, Any],
) -> dict[str, Any]:  # fmt: skip
    """The :class:`Solution`'s fields: the best stage's flight, or the start when the best
    ends below it (never below the start), or the failure."""
    best, stages = cont.best, cont.stages
    iterations = sum(s.iterations for s in stages)
    kept = keep_start(start, best, "the joint OCP")
    stats["kept_start"] = kept is not None
    if kept is not None:
        status, raw, wp, message = kept
        stats.update(objective_exact=start.reference, gain_over_start=0.0)
        return dict(status=status, waypoints=wp, raw_status=raw, iterations=iterations,
                    message=message, stats=stats, trajectory=None)  # fmt: skip
    if best is None:
        last = stages[-1]
        broke = sorted({c for st in stages for c in st.stats.get("constraints_broken", [])})
        message = f"no stage produced a flight within the limits ({last.raw_status})"
        if broke:
            message += "; the stages broke, as flown: " + ", ".join(broke)
        return dict(status=failed_status(last), waypoints=None, raw_status=last.raw_status,
                    iterations=iterations, message=message, stats=stats,
                    trajectory=None)  # fmt: skip
    flight = pr.trajectory(best.x)
    kin = fleet_kinematics(problem.scenario, flight)
    stats.update(
        best_stage=stages.index(best),
        objective_exact=best.exact,
        gain_over_start=gain(best.exact, start.stats.get("start_objective")),
        max_defect=best.stats["max_defect"],
        flown=[{k: getattr(kv, k) for k in ("max_speed", "max_accel", "max_turn_rate_deg_s")}
               for kv in kin],
        within_limits={key: all(kv.within[key] for kv in kin) for key in kin[0].within},
        constraint_violation=best.violation,
    )  # fmt: skip
    message = ""
    if best.status is Status.USER_LIMIT:
        message = (
            f"stage {stages.index(best)} (beta = {best.beta:g}) stopped at its iteration cap; "
            "its flight is feasible and returned"
        )
    return dict(status=best.status, waypoints=np.asarray(flight.points), raw_status=best.raw_status,
                iterations=iterations, message=message, stats=stats,
                trajectory=flight)  # fmt: skip
