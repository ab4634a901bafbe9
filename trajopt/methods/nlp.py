r"""The ``"ipopt"`` method: a waypoint NLP transcription (:data:`trajopt.formulations.nlp.
TRANSCRIPTIONS`) run by an NLP backend (:data:`trajopt.solvers.NLP_SOLVERS`), by continuation.

The pipeline of :func:`run_ipopt`:


1. start from the DP waypoints (``warm_start="dp"``, the default), the straight line
   flown at constant speed (``"line"``: a cold start with the solver's defaults), or
   given waypoints;
2. continuation on the surrogate's sharpness ``beta`` (soft to sharp): the first stage
   starts from the primal point only (IPOPT estimates the multipliers, or, with
   ``first_init="warm"``, its warm-start options are used with zero duals); every later
   stage is started from the previous one, primal *and* dual (``lam_x``, ``lam_g``),
   with IPOPT's warm-start options (``warm_start_init_point``, small ``mu_init``, small
   bound pushes);
3. after every stage, the *exact* discrete objective of its waypoints
   (:meth:`trajopt.model.channel.Channel.rates` + the objective) is computed and the best
   feasible stage kept;
4. ``p5`` only: a last stage on the percentile's own local model (ranks of the exact
   rates frozen at the best point, in a 40 m trust region), since its CVaR surrogate
   is only a lower bound of the percentile;
5. never below the DP: if the best ends below the DP value it started from, the
   pipeline goes on (a sharper ``beta`` from the best point, a restart from the DP at
   that ``beta``, then trust regions of 40, 10 and 2.5 m around the DP, where the sharp
   surrogate is the exact objective's local model); if it still ends below, it returns
   the best trajectory found with :attr:`Status.BELOW_REFERENCE` and a message, never
   the DP's silently.

Options (keyword-only parameters of :func:`run_ipopt`, so ``trajopt.solve(...,
method="ipopt", **options)``): ``warm_start``, ``betas``, ``max_iter``, ``tol``,
``kinematic``, ``solver``, ``transcription``, ``first_init``, ``verbose``,
``solver_options``.

Build once, solve many: the transcription and every ``nlpsol`` instance are cached
per structure and reused across warm starts, stages and calls; only ``p`` changes.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import TrajoptError, lookup
from trajopt.formulations.nlp import TRANSCRIPTIONS
from trajopt.formulations.smoothing import TAU_SCALE, rank_weights
from trajopt.methods.continuation import (
    StageResult,
    failed_status,
    is_below,
    run_continuation,
)
from trajopt.methods.dp import run_dp
from trajopt.methods.starts import resolve_start
from trajopt.methods.steps import (
    below_message,
    check_betas,
    check_bool,
    check_int,
    check_positive,
    exact_objective,
    gain,
)
from trajopt.problem.problem import Problem
from trajopt.result import Solution
from trajopt.solvers import get_nlp_solver
from trajopt.solvers.nlpsol import check_solver_options, solve_nlp
from trajopt.status import SOLUTION_PRESENT, Status

__all__ = ["run_ipopt", "solve_stage"]


def _violation(tr: Any, x: NDArray[np.float64], g: NDArray[np.float64]) -> float:
    """Largest violation of the bounds (relative to the square's width) and of ``g <= 0``."""
    b = tr.bounds()
    width = (tr.scenario.flight_square[1] - tr.scenario.flight_square[0]) / 1000.0
    vb = np.max(np.maximum(b["lbx"] - x, x - b["ubx"]), initial=0.0) / width
    vg = np.max(np.maximum(g - b["ubg"], b["lbg"] - g), initial=0.0)
    return float(max(vb, vg, 0.0))


def solve_stage(
    problem: Problem,
    tr: Any,
    *,
    solver: str,
    mode: str,
    beta: float,
    x0: NDArray[np.float64],
    lam_x0: NDArray[np.float64] | None,
    lam_g0: NDArray[np.float64] | None,
    max_iter: int,
    tol: float,
    start: str = "",
    weights: NDArray[np.float64] | None = None,
    center: NDArray[np.float64] | None = None,
    radius: float | None = None,
    verbose: bool = False,
    solver_options: Mapping[str, Any] | None = None,
) -> StageResult:
    """Solve one stage; never raises (a failure is a status).

    ``weights`` ``(N, K)`` switch ``p5`` from its CVaR surrogate to the frozen-rank
    weighted soft rates (the auxiliaries are then fixed); ``center`` and ``radius``
    [m] add a trust region around ``center``'s waypoints.
    """
    tau = TAU_SCALE / beta
    ranked = weights is not None and tr.n_weights > 0
    p = tr.params(beta, tau, 0.0 if ranked else 1.0, weights if ranked else None)
    out = solve_nlp(
        tr, get_nlp_solver(solver), x0=x0, p=p, bounds=tr.bounds(center, radius, fix_aux=ranked),
        mode=mode, max_iter=max_iter, tol=tol, lam_x0=lam_x0, lam_g0=lam_g0, verbose=verbose,
        options=solver_options,
    )  # fmt: skip
    if out.x is None:
        return StageResult.empty(beta, out.status, out.raw_status, 0, out.time, start)
    if not np.all(np.isfinite(out.x)):
        bad = out.status if out.status not in SOLUTION_PRESENT else Status.NUMERICAL_ERROR
        return StageResult.empty(beta, bad, out.raw_status, out.iterations, out.time, start)
    wp, _ = tr.unpack(out.x)
    # The endpoints are fixed bounds; snap them (and the square) to remove float dust.
    sc = tr.scenario
    wp[0], wp[-1] = sc.start, sc.destination
    np.clip(wp, *sc.flight_square, out=wp)
    exact = exact_objective(problem, wp)
    return StageResult(
        beta=beta,
        status=out.status,
        raw_status=out.raw_status,
        iterations=out.iterations,
        time=out.time,
        x=out.x,
        lam_x=out.lam_x,
        lam_g=out.lam_g,
        waypoints=wp,
        surrogate=tr.surrogate_value(out.x, p),
        exact=exact,
        violation=_violation(tr, out.x, out.g),
        start=start,
        stats={
            "t_wall_total": out.stats.get("t_wall_total"),
            "surrogate_per_iteration": _per_iteration(out.stats.get("iterations"), tr),
        },
    )


def _per_iteration(record: Any, tr: Any) -> list[float] | None:
    """The backend's own objective at each iteration, in the objective's units (the NLP
    minimises the negated surrogate divided by ``obj_scale``); None if it keeps no log."""
    if not record or "obj" not in record:
        return None
    return [-v * tr.obj_scale for v in record["obj"]]


def _aux_start(problem: Problem, tr: Any, wp: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """Auxiliaries at a start: ``t_i`` = the 5th percentile of the exact rates at ``r_i``."""
    if not tr.n_aux:
        return None
    rates = problem.channel.rates(wp[:-1])
    return problem.objective_fn(rates)[:, None]  # the p5 objective: the percentile


def _dp(problem: Problem) -> float | None:
    """The grid optimum, for the gain over the DP of any start (None off the grid)."""
    try:
        return float(run_dp(problem).stats["dp_value"])
    except TrajoptError:
        return None


#: ``first_init`` option -> IPOPT start mode of the first stage.
FIRST_INITS: dict[str, str] = {"ipopt": "cold", "warm": "first"}


def run_ipopt(
    problem: Problem,
    *,
    warm_start: str | ArrayLike = "dp",
    betas: Sequence[float] | None = None,
    max_iter: int = 50,
    tol: float = 1e-4,
    kinematic: bool = False,
    solver: str = "ipopt",
    transcription: str = "direct",
    first_init: str = "ipopt",
    verbose: bool = False,
    solver_options: Mapping[str, Any] | None = None,
) -> Solution:
    """Continuous NLP of problem (3) under the smoothed rate, by continuation on ``beta``.

    Parameters
    ----------
    warm_start : {"dp", "line", "none"}, None, array_like, Result or path
        ``"dp"``: the DP waypoints (and the DP value as the reference the result must
        not end below); ``"line"``: the straight line at constant speed, a cold start
        with the solver's default options; ``"none"`` or None: the solver's own initial
        point; waypoints ``(M, 2)`` [m] of any length (resampled along the path at
        constant speed when ``M != N + 1``), a :class:`~trajopt.result.Result`, or a
        result JSON file (:func:`trajopt.methods.starts.resolve_start`).
    betas : sequence of float [1/dB], optional
        Continuation schedule of the softmax temperature (default
        :data:`DEFAULT_BETAS` of the objective).
    max_iter : int
        Iteration limit of each stage.
    tol : float
        Convergence tolerance of each stage (IPOPT ``tol``; ``sqpmethod`` ``tol_du``).
    kinematic : bool
        Add the acceleration and turn-rate limits ``scenario.a_max``,
        ``scenario.turn_rate_max_deg_s`` (off by default, as in the paper).
    solver : str
        A key of :data:`trajopt.solvers.NLP_SOLVERS` (``"ipopt"``, ``"sqpmethod"``,
        ``"fatrop"``).
    transcription : str
        A key of :data:`trajopt.formulations.nlp.TRANSCRIPTIONS`: ``"direct"`` (default) or
        ``"shooting"`` (stage-wise, what fatrop needs; it has no kinematic limits). Chosen
        apart from the solver; a solver that cannot run it says so.
    first_init : {"ipopt", "warm"}
        How the first stage, started from primal waypoints only, initialises IPOPT:
        ``"ipopt"`` (default) lets IPOPT estimate the multipliers (least squares) and
        push the point off its bounds as usual; ``"warm"`` uses the warm-start options
        (``warm_start_init_point``, ``mu_init = 1e-2``, bound pushes 1e-6) with zero
        duals. On the 10 benchmark networks ``"ipopt"`` took fewer iterations
        (``benchmarks/bench_nlp.py`` prints both). Later stages are always warm-started
        primal and dual.

    verbose : bool
        Print the backend's own log (IPOPT's iteration table) for every stage.
    solver_options : mapping, optional
        Backend options passed through as given (e.g. ``{"ipopt.linear_solver": "ma27"}``);
        they override trajopt's.

    Returns
    -------
    Solution
        The best feasible stage by the exact objective; ``iterations`` summed over the
        stages; ``stats["stages"]`` one record per stage; ``stats["start_objective"]``,
        ``stats["gain_over_start"]`` and ``stats["gain_over_dp"]`` for every start (None
        where there is no start point or no grid); ``stats["dp_value"]`` and
        ``stats["gain_over_reference"]`` when started from the DP.
    """
    t_start = time.perf_counter()
    spec = get_nlp_solver(solver)
    build = lookup(TRANSCRIPTIONS, transcription, "transcription")
    if transcription not in spec.transcriptions:
        raise TrajoptError(
            f"solver {solver!r} runs on the transcription(s) {', '.join(spec.transcriptions)}, "
            f"not {transcription!r}; pass transcription={spec.transcriptions[0]!r}"
        )
    verbose = check_bool("verbose", verbose)
    solver_options = check_solver_options(spec, solver_options)
    schedule = check_betas(betas, problem.objective)
    max_iter = check_int("max_iter", max_iter, 1)
    tol = check_positive("tol", tol)
    kinematic = check_bool("kinematic", kinematic)
    t0 = time.perf_counter()
    tr = build(problem.scenario, problem.n_steps, problem.objective, bool(kinematic))
    build_time = time.perf_counter() - t0

    start = resolve_start(problem, warm_start)
    wp0, reference, start_stats, start_name = (
        start.waypoints,
        start.reference,
        start.stats,
        start.name,
    )
    if wp0 is None:  # "none": the solver's own initial point (CasADi's zeros, clipped)
        x_start = np.zeros(tr.n_x)
    else:
        x_start = tr.pack(wp0, _aux_start(problem, tr, wp0))
    first_mode = lookup(FIRST_INITS, first_init, "first_init")
    if start_name in ("line", "none"):
        first_mode = "cold"  # the cold start: the solver's own initialisation

    ranked = tr.n_weights > 0  # p5: CVaR stages, then frozen-rank stages
    wp_start = tr.unpack(x_start)[0]

    def stage(
        x0: Any, lx: Any, lg: Any, *, mode: str, beta: float, tol: float, start: str,
        ranked: bool = False, center: Any = None, radius: float | None = None,
    ) -> StageResult:  # fmt: skip
        # center: a stage (its waypoints), the start's waypoints, or none (the start)
        origin = center.waypoints if isinstance(center, StageResult) else wp_start
        kw: dict[str, Any] = {}
        if ranked:  # p5's local model: ranks frozen at the origin
            kw["weights"] = rank_weights(problem, origin)
        if radius is not None:
            kw["center"], kw["radius"] = origin, radius
        return solve_stage(
            problem, tr, solver=solver, x0=x0, lam_x0=lx, lam_g0=lg, max_iter=max_iter,
            tol=tol, verbose=verbose, solver_options=solver_options, mode=mode, beta=beta,
            start=start, **kw,
        )  # fmt: skip

    cont = run_continuation(
        stage, x_start, schedule, tol=tol, first_mode=first_mode, start_name=start_name,
        reference=reference, ranked=ranked, start_center=wp_start,
    )  # fmt: skip
    stages, best = cont.stages, cont.best

    total_iter = sum(s.iterations for s in stages)
    stats: dict[str, Any] = {
        **start_stats,
        "warm_start": start_name,
        "solver": solver,
        "transcription": transcription,
        "kinematic": bool(kinematic),
        "first_init": first_init,
        "betas": list(schedule),
        "stages": [s.summary() for s in stages],
        "n_stages": len(stages),
        "nlp_time_s": sum(s.time for s in stages),
        "n_x": tr.n_x,
        "n_g": tr.n_g,
    }
    message = ""
    if best is None:
        last = stages[-1]
        status, raw = failed_status(last), last.raw_status
        message = f"no stage produced a feasible point (last: {last.raw_status})"
        waypoints = None
        stats["constraint_violation"] = last.violation
    else:
        status, raw = best.status, best.raw_status
        waypoints = best.waypoints
        stats["constraint_violation"] = best.violation
        stats["best_stage"] = stages.index(best)
        stats["objective_exact"] = best.exact
        start_value = None if wp0 is None else exact_objective(problem, wp0)
        stats["start_objective"] = start_value
        stats["gain_over_start"] = gain(best.exact, start_value)
        stats["gain_over_dp"] = gain(best.exact, reference if start_name == "dp" else _dp(problem))
        if reference is not None:
            stats["gain_over_reference"] = gain(best.exact, reference)
            if is_below(best, reference):
                status = Status.BELOW_REFERENCE
                message = below_message(
                    "the best NLP stage", best.exact, reference,
                    after=", even after a sharper beta, a restart and trust regions around the DP",
                )  # fmt: skip
    capped = [i for i, st in enumerate(stages) if st.status is Status.USER_LIMIT]
    if capped:
        stats["stages_at_cap"] = capped
        note = (
            f"stage(s) {', '.join(map(str, capped))} of {len(stages)} stopped at the "
            f"iteration cap (max_iter = {max_iter} per stage)"
        )
        message = f"{message}; {note}" if message else note
    return Solution(
        status=status,
        waypoints=waypoints,
        raw_status=raw,
        iterations=total_iter,
        build_time=build_time,
        # everything but the build: the warm start (the DP), the stages, the checks
        solve_time=time.perf_counter() - t_start - build_time,
        message=message,
        stats=stats,
    )
