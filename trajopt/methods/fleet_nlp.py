r"""The ``"ipopt"`` method for a fleet: the fleet's waypoint NLP
(:mod:`trajopt.formulations.fleet_nlp`) by the one-UAV pipeline's steps.

1. start (:func:`~trajopt.methods.fleet_start.resolve_fleet_start`): the joint DP of two
   UAVs, the coordinate-descent heuristic of more, or the lines;
2. beta continuation with its safeguards (:func:`~trajopt.methods.continuation.run_continuation`:
   a sharper ``beta``, a restart, trust regions about the start), every stage judged on
   the exact ``J`` of its waypoints and kept only if the separation holds as flown (the
   closed form of :func:`~trajopt.motion.fleet_verdict.separation`) and its rows and
   bounds hold;
3. never below the start: when no stage ends at or above a start that keeps the limits,
   the start itself is returned (:attr:`Status.FEASIBLE`, the message says so).

With the height a decision, the programme holds every UAV's height per node (bounds, climb
rows exact as flown) and the start ``"dp"`` is the coordinate descent over the grid x
altitude levels (:mod:`trajopt.methods.fleet_start`); the stages are judged as above, the
separation horizontal.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.formulations.fleet_nlp import SEPARATION_SAMPLES, FleetProgramme, fleet_programme
from trajopt.formulations.smoothing import DEFAULT_BETAS
from trajopt.formulations.surrogates import smooth_objective
from trajopt.methods.continuation import (
    Continuation,
    StageResult,
    failed_status,
    keep_start,
    run_continuation,
)
from trajopt.methods.fleet_start import resolve_fleet_start
from trajopt.methods.starts import Start
from trajopt.methods.steps import (
    Clock,
    broken,
    check_betas,
    check_bool,
    check_int,
    check_positive,
    exact_objective,
    gain,
    side_verdicts,
    start_record,
    violation,
)
from trajopt.motion.fleet_path import FleetPath
from trajopt.motion.fleet_verdict import separation
from trajopt.problem.problem import Problem
from trajopt.result import Solution
from trajopt.solvers import get_nlp_solver
from trajopt.solvers.nlpsol import check_solver_options, solve_nlp
from trajopt.status import SOLUTION_PRESENT, Status

__all__ = ["fleet_stage_verdict", "run_ipopt_fleet"]


def fleet_stage_verdict(problem: Problem, wp: NDArray[np.float64]) -> tuple[float, list[str]]:
    """The exact ``J`` of fleet waypoints and what they break as flown: ``"separation"``
    and the labels of the side constraints broken (by any UAV)."""
    path = FleetPath(wp, problem.T)
    sep = separation(path, problem.scenario.separation)
    bad = broken(side_verdicts(problem, path))
    return exact_objective(problem, wp), ([] if sep.satisfied else ["separation"]) + bad


@dataclass(frozen=True)
class _Stages:
    """The continuation's ``stage`` for the fleet's programme."""

    problem: Problem
    tr: FleetProgramme
    solver: str
    max_iter: int
    verbose: bool
    solver_options: dict[str, Any]
    wp_start: NDArray[np.float64]

    def __call__(
        self, x0: Any, lx: Any, lg: Any, *, mode: str, beta: float, tol: float, start: str,
        ranked: bool = False, center: Any = None, radius: float | None = None,
    ) -> StageResult:  # fmt: skip
        origin = center.waypoints if isinstance(center, StageResult) else self.wp_start
        tr, p = self.tr, self.tr.params(beta)
        box = tr.bounds(origin if radius is not None else None, radius)
        out = solve_nlp(
            tr, get_nlp_solver(self.solver), x0=x0, p=p, bounds=box, mode=mode,
            max_iter=self.max_iter, tol=tol, lam_x0=lx, lam_g0=lg, verbose=self.verbose,
            options=self.solver_options,
        )  # fmt: skip
        if out.x is None or not np.all(np.isfinite(out.x)):
            bad = out.status if out.status not in SOLUTION_PRESENT else Status.NUMERICAL_ERROR
            return StageResult.empty(beta, bad, out.raw_status, out.iterations, out.time, start)
        wp = tr.unpack(out.x)
        np.clip(wp[..., :2], *self.problem.scenario.flight_square, out=wp[..., :2])
        exact, bad = fleet_stage_verdict(self.problem, wp)
        return StageResult(
            beta=beta, status=out.status, raw_status=out.raw_status, iterations=out.iterations,
            time=out.time, x=out.x, lam_x=out.lam_x, lam_g=out.lam_g, waypoints=wp,
            surrogate=tr.surrogate_value(out.x, p), exact=exact,
            violation=violation(self.problem.scenario, out.x, out.g, tr.bounds()), start=start,
            stats={"constraints_broken": bad}, constraints_ok=not bad,
        )  # fmt: skip


def _verdict(
    problem: Problem, start: Start, cont: Continuation, stats: dict[str, Any]
) -> tuple[Status, str, NDArray[np.float64] | None, str]:
    """The result of the continuation: its best stage, the start, or the failure."""
    best = cont.best
    kept = keep_start(start, best, "the fleet NLP")
    stats["kept_start"] = kept is not None
    if kept is not None:
        stats["objective_exact"] = start.reference
        stats["gain_over_start"] = 0.0
        return kept
    if best is None:
        last = cont.stages[-1]
        return failed_status(last), last.raw_status, None, "no stage produced a usable point"
    stats["best_stage"] = cont.stages.index(best)
    stats["objective_exact"] = best.exact
    stats["gain_over_start"] = gain(best.exact, start.stats.get("start_objective"))
    return best.status, best.raw_status, best.waypoints, ""


def run_ipopt_fleet(
    problem: Problem,
    *,
    warm_start: Any = "dp",
    betas: Sequence[float] | None = None,
    max_iter: int = 50,
    tol: float = 1e-4,
    solver: str = "ipopt",
    verbose: bool = False,
    solver_options: Mapping[str, Any] | None = None,
) -> Solution:
    """The fleet's NLP by continuation (the module's steps); see
    :func:`~trajopt.methods.nlp.run_ipopt` for the options."""
    clock = Clock()
    spec = get_nlp_solver(solver)
    options = check_solver_options(spec, solver_options)
    smooth = smooth_objective(problem.objective_fn)
    schedule = check_betas(betas, smooth.schedule if smooth.schedule in DEFAULT_BETAS else "pf")
    max_iter = check_int("max_iter", max_iter, 1)
    tol = check_positive("tol", tol)
    verbose = check_bool("verbose", verbose)
    with clock.build():
        tr = fleet_programme(problem.step_scenario, problem.n_steps, smooth, problem.constraints)
    start = resolve_fleet_start(problem, warm_start)
    assert start.waypoints is not None
    stage = _Stages(problem, tr, solver, max_iter, verbose, options, start.waypoints)
    cont = run_continuation(
        stage, tr.pack(start.waypoints), schedule, tol=tol,
        first_mode="cold", start_name=start.name,
        reference=start.reference, ranked=False, start_center=start.waypoints,
    )  # fmt: skip
    stats: dict[str, Any] = {
        **start_record(start.name, start.stats),
        "solver": solver,
        "betas": list(schedule),
        "stages": [s.summary() for s in cont.stages],
        "n_stages": len(cont.stages),
        "n_x": tr.n_x,
        "n_g": tr.n_g,
        "separation_samples": SEPARATION_SAMPLES,
    }
    status, raw, waypoints, message = _verdict(problem, start, cont, stats)
    return clock.solution(
        status=status,
        waypoints=waypoints,
        raw_status=raw,
        iterations=sum(s.iterations for s in cont.stages),
        message=message,
        stats=stats,
    )
