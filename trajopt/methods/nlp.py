r"""The ``"ipopt"`` method: a waypoint NLP transcription (:data:`trajopt.formulations.nlp.
TRANSCRIPTIONS`) run by an NLP backend (:data:`trajopt.solvers.NLP_SOLVERS`), by continuation.

The pipeline of :func:`run_ipopt`:


1. start from the DP waypoints (``warm_start="dp"``, the default: the DP of the problem as
   posed, its no-fly zones and budgets kept), the straight line flown at constant speed
   (``"line"``: a cold start with the solver's defaults), or given waypoints. A problem
   with capacity floors, which the DP cannot hold, starts from the DP without them and
   claims nothing; one whose grid has no path, from the line (``stats["start"]`` says
   which);
2. continuation on the surrogate's sharpness ``beta`` (soft to sharp): the first stage
   starts from the primal point only (IPOPT estimates the multipliers, or, with
   ``first_init="warm"``, its warm-start options are used with zero duals; with a path
   budget's majoriser, its row's multiplier :data:`PATH_FIRST_DUAL`); every later
   stage is started from the previous one, primal *and* dual (``lam_x``, ``lam_g``),
   with IPOPT's warm-start options (``warm_start_init_point``, small ``mu_init``, small
   bound pushes);
3. after every stage, the *exact* discrete objective of its waypoints
   (:meth:`trajopt.model.channel.Channel.rates` + the objective, less an energy penalty)
   is computed, every side constraint is judged on them as flown
   (:meth:`~trajopt.problem.constraints.base.Constraint.check`), and the best stage within
   the limits and the side constraints kept;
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

The side constraints are rows of the transcription (their smooth forms,
:mod:`trajopt.formulations.smooth_side`), and the objective any with a smooth form
(:func:`trajopt.formulations.surrogates.smooth_objective`): the paper's schedulers,
weighted PF, a user's own ``smooth`` form, less an energy penalty.

Build once, solve many: the transcription and every ``nlpsol`` instance are cached
per structure and reused across warm starts, stages and calls; only ``p`` changes.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import TrajoptError, lookup
from trajopt.formulations.altitude_nlp import altitude_transcription
from trajopt.formulations.nlp import TRANSCRIPTIONS
from trajopt.formulations.smoothing import TAU_SCALE, rank_weights
from trajopt.formulations.surrogates import SmoothObjective, smooth_objective
from trajopt.methods.altitude_nlp import altitude_start, check_altitude_options
from trajopt.methods.continuation import (
    Continuation,
    StageResult,
    failed_status,
    is_below,
    keep_start,
    run_continuation,
)
from trajopt.methods.dp import run_dp
from trajopt.methods.dp_start import dp_start
from trajopt.methods.floor_start import DP_FLOORS, FloorStart, floor_start, without_floors
from trajopt.methods.starts import Start, resolve_start
from trajopt.methods.steps import (
    Clock,
    below_message,
    broken_constraints,
    check_betas,
    check_bool,
    check_fleet_options,
    check_int,
    check_positive,
    exact_objective,
    gain,
    start_record,
    violation,
)
from trajopt.methods.window_solve import window_record, windowed_solve
from trajopt.motion.trajectory import PiecewiseLinear
from trajopt.problem.constraints.energy_budget import EnergyBudget
from trajopt.problem.constraints.no_fly import NoFly
from trajopt.problem.constraints.path_length import MaxPathLength
from trajopt.problem.problem import Problem
from trajopt.result import Solution
from trajopt.solvers import get_nlp_solver
from trajopt.solvers.nlpsol import NLPOutcome, NLPSolver, check_solver_options, solve_nlp
from trajopt.status import SOLUTION_PRESENT, Status

__all__ = ["ENERGY_REPICKS", "PATH_FIRST_DUAL", "PATH_REPICKS", "run_ipopt", "solve_stage"]

#: Stages at the last ``beta`` added with an energy budget's majoriser, each re-picked at the
#: last one's answer: the majoriser is looser than the energy off its start, so the last
#: stage ends with some of the budget unspent (50-150 J of 34-36 kJ on four budgets of the
#: paper's and the reference network); one more stage (2-4 iterations) halves it.
ENERGY_REPICKS = 1
#: The multiplier of a path budget's majorised row (scaled: the length over the budget,
#: against the objective per UE) the first stage starts from, IPOPT's warm start with every
#: other dual zero. The majoriser is flat and stiff at the DP's hovers (gradient 0,
#: curvature ``1 / s_min``); from IPOPT's own estimate, about 0 for a row with slack, the
#: first step saw none of that curvature and left the majoriser at five times the budget
#: (the paper network's 1700 m), and the stage stopped at its 50-iteration cap, where from
#: this it takes 8. The grid's price of the budget (the free DP's gain over the budgeted one
#: per metre it flies beyond) is 0.3-12 in these units on the budgets measured; on 12 of them
#: (``docs/posing.md``) 5, 10 and 20 took 530, 518 and 565 iterations against 648 from
#: IPOPT's estimate, 10 no more on any and J no lower.
PATH_FIRST_DUAL = 10.0
#: Stages at the last ``beta`` added with a path budget's majoriser, as
#: :data:`ENERGY_REPICKS`: the majoriser is looser than the length off its start's lengths
#: (a hover's segment, ``s_min`` at the start, most), so the last stage holds a tighter
#: budget than the one posed (the reference network's 1600 m: 10.6 m left unspent). One
#: more stage, re-picked at its answer (0-17 iterations on 12 budgets, 64 in all), raised J
#: on 7 of them, by 0.14-4.0 (2.26 on that 1600 m), and lowered it on none.
PATH_REPICKS = 1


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
    ranked = weights is not None and tr.ranked
    # the data fixed per solve (a polygon's lines, a path's lengths) picked at its start
    at = {"at": tr.unpack(x0)[0]} if getattr(tr, "per_solve_fills", ()) else {}
    p = tr.params(beta, tau, 0.0 if ranked else 1.0, weights if ranked else None, **at)

    def once(x0: Any, lam_x0: Any, lam_g0: Any, mode: str) -> NLPOutcome:
        return solve_nlp(
            tr, get_nlp_solver(solver), x0=x0, p=p,
            bounds=tr.bounds(center, radius, fix_aux=ranked), mode=mode, max_iter=max_iter,
            tol=tol, lam_x0=lam_x0, lam_g0=lam_g0, verbose=verbose, options=solver_options,
        )  # fmt: skip

    # a city's stage: its near-UE window picked at r_0..r_{N-1} [km], checked at the answer
    window = getattr(getattr(tr, "callbacks", None), "window", None)
    nodes = lambda x: tr.unpack(x)[0][:-1, :2].T / 1000.0  # noqa: E731
    out = windowed_solve(window, nodes, once, x0, lam_x0, lam_g0, mode, beta)
    if out.x is None:
        return StageResult.empty(beta, out.status, out.raw_status, 0, out.time, start)
    if not np.all(np.isfinite(out.x)):
        bad = out.status if out.status not in SOLUTION_PRESENT else Status.NUMERICAL_ERROR
        return StageResult.empty(beta, bad, out.raw_status, out.iterations, out.time, start)
    wp, _ = tr.unpack(out.x)
    # The endpoints are fixed bounds; snap them (and the square) to remove float dust (with
    # altitude, (N+1, 3): the plane's columns, the heights snapped by the programme).
    sc = tr.scenario
    wp[0, :2], wp[-1, :2] = sc.start, sc.destination
    np.clip(wp[:, :2], *sc.flight_square, out=wp[:, :2])
    exact = exact_objective(problem, wp)
    broken = broken_constraints(problem, wp)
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
        violation=violation(tr.scenario, out.x, out.g, tr.bounds()),
        start=start,
        stats={
            "t_wall_total": out.stats.get("t_wall_total"),
            "surrogate_per_iteration": _per_iteration(out.stats.get("iterations"), tr),
            "constraints_broken": broken,
            **window_record(out),  # a city's stage: how its near-UE window answered
        },
        constraints_ok=not broken if problem.constraints else None,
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
    """The grid optimum, for the gain over the DP of any start (None off the grid, or when
    the DP cannot take the problem or finds it infeasible)."""
    try:
        value = run_dp(problem).stats.get("dp_value")
    except TrajoptError:
        return None
    return None if value is None else float(value)


#: The start's name when the problem's capacity floors were dropped for the DP (on the
#: paper's grid; ``"dp-fitted-without-floors"`` on the fitted one).
DP_WITHOUT_FLOORS = "dp-without-floors"


def _start(problem: Problem, warm_start: Any) -> Start:
    """Where the run starts (:func:`~trajopt.methods.starts.resolve_start`), what it was in
    ``stats["start"]``. ``"dp"`` (:func:`~trajopt.methods.dp_start.dp_start`: the paper's
    grid, else off it the grid fitted to the mission, else the line) on a problem with side
    constraints is the DP of the problem as posed, its reference the constrained optimum;
    with capacity floors (which the DP cannot hold) the grid path that meets them
    (:func:`~trajopt.methods.floor_start.floor_start`), its reference its own value (it keeps
    every constraint: the run must not end below it, nor end with nothing), else the DP of
    the problem without them, claiming nothing; with no grid path, the straight line."""
    rest = without_floors(problem)
    floors = len(rest.constraints) < len(problem.constraints)
    if not (isinstance(warm_start, str) and warm_start == "dp") or not floors:
        start = resolve_start(problem, warm_start)
        return dataclasses.replace(start, stats={**start.stats, "start": start.name})
    priced = floor_start(problem)
    if priced is not None and priced.met:
        own = exact_objective(problem, priced.waypoints)
        return Start(DP_FLOORS, priced.waypoints, own, {**priced.stats, "start": DP_FLOORS})
    wp, _, stats = dp_start(rest)
    if stats["start"] == "line":
        return Start("line", wp, None, stats)
    name = f"{stats['start']}-without-floors"
    stats["dp_value_without_floors"] = stats.pop("dp_value")
    if priced is not None:
        stats.update(_missed(priced))
    return Start(name, wp, None, {**stats, "start": name})


def _missed(priced: FloorStart) -> dict[str, Any]:
    """What the priced DP's search left: its rounds and the floors' worst shortfall."""
    return {"floor_rounds": priced.stats["floor_rounds"],
            "floor_shortfall": priced.stats["floor_shortfall"]}  # fmt: skip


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
        Bound the waypoints' finite differences per step by ``scenario.a_max`` and
        ``scenario.turn_rate_max_deg_s`` (off by default, as in the paper):
        ``|r_{i+1} - 2 r_i + r_{i-1}| <= a_max delta^2`` (128 m at ``delta = 8`` s) and a
        heading change between consecutive steps of at most
        ``min(omega_max delta, pi)`` (``pi`` at 8 s: only the first binds), for
        ``i = 1 .. N-1``. It does **not** keep the limits as flown: the trajectory is the
        straight segments between the waypoints at constant speed, whose velocity jumps
        at every waypoint, so its acceleration and turn rate as flown are unbounded at the
        corners (``compare``'s ``max_accel``, ``within_limits["accel"]`` is False; what it
        bounds is ``max_accel_per_step`` and ``max_turn_rate_per_step_deg_s``). For limits
        kept as flown, use ``method="ocp"`` (``docs/model.md``, *Kinematics*).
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
        The best feasible stage by the exact objective (within the side constraints as
        flown); ``iterations`` summed over the stages; ``stats["stages"]`` one record per
        stage (with ``constraints_ok`` and ``constraints_broken`` when the problem has side
        constraints); ``stats["start"]`` the start taken (``"dp"``, ``"dp-floors"``,
        ``"dp-without-floors"``, ``"line"``...); ``stats["start_objective"]``,
        ``stats["gain_over_start"]`` and ``stats["gain_over_dp"]`` for every start (None
        where there is no start point or no grid); ``stats["dp_value"]`` and
        ``stats["gain_over_reference"]`` when started from the DP.
    """
    if problem.scenario.uavs:
        return _fleet(problem, warm_start, betas, max_iter, tol, kinematic, solver,
                      transcription, first_init, verbose, solver_options)  # fmt: skip
    clock = Clock()
    opts = _check(
        problem, betas=betas, max_iter=max_iter, tol=tol, kinematic=kinematic, solver=solver,
        transcription=transcription, first_init=first_init, verbose=verbose,
        solver_options=solver_options,
    )  # fmt: skip
    if problem.scenario.altitude is None:
        start = _start(problem, warm_start)
    else:
        start = altitude_start(problem, warm_start, _start)
    with clock.build():
        tr = _transcription(problem, opts, _per_solve(problem, opts, start))
    x_start = _start_point(problem, tr, start)
    wp_start = tr.unpack(x_start)[0]
    duals = _first_duals(opts, tr, start)
    cont = run_continuation(
        _Stages(problem, tr, opts, wp_start), x_start, _schedule(problem, opts, tr),
        tol=opts.tol,
        first_mode=_first_mode(opts, start, duals is not None), start_name=start.name,
        reference=start.reference, ranked=tr.ranked, start_center=wp_start,
        start_duals=duals or (None, None),
    )  # fmt: skip
    stats = _stats(tr, opts, start, cont.stages)
    status, raw, waypoints, message = _verdict(problem, start, cont, stats)
    if problem.scenario.altitude is not None:  # never below the 3D start: else the start
        kept = keep_start(start, cont.best, "the altitude NLP")
        stats["kept_start"] = kept is not None
        if kept is not None:
            stats["objective_exact"], stats["gain_over_reference"] = start.reference, 0.0
            status, raw, waypoints, message = kept
    message = _cap_note(cont.stages, opts.max_iter, stats, message)
    return clock.solution(
        status=status,
        waypoints=waypoints,
        raw_status=raw,
        iterations=sum(s.iterations for s in cont.stages),
        message=message,
        stats=stats,
    )


def _fleet(
    problem: Problem, warm_start: Any, betas: Any, max_iter: Any, tol: Any, kinematic: Any,
    solver: str, transcription: str, first_init: str, verbose: Any, solver_options: Any,
) -> Solution:  # fmt: skip
    """A fleet's run (:func:`~trajopt.methods.fleet_nlp.run_ipopt_fleet`), refusing the
    options it does not take."""
    from trajopt.methods.fleet_nlp import run_ipopt_fleet

    check_fleet_options("NLP", [("kinematic", kinematic, (False,)),
                                ("transcription", transcription, ("direct",)),
                                ("first_init", first_init, ("ipopt",))])  # fmt: skip
    return run_ipopt_fleet(
        problem, warm_start=warm_start, betas=betas, max_iter=max_iter, tol=tol, solver=solver,
        verbose=verbose, solver_options=solver_options,
    )  # fmt: skip


@dataclass(frozen=True)
class _Options:
    """The options of one :func:`run_ipopt` call, checked."""

    solver: str
    spec: NLPSolver
    transcription: str
    build: Callable[..., Any]
    schedule: tuple[float, ...]
    max_iter: int
    tol: float
    kinematic: bool
    first_init: str
    verbose: bool
    solver_options: dict[str, Any]
    smooth: SmoothObjective


def _check(
    problem: Problem, *, betas: Any, max_iter: Any, tol: Any, kinematic: Any, solver: str,
    transcription: str, first_init: str, verbose: Any, solver_options: Any,
) -> _Options:  # fmt: skip
    """Check :func:`run_ipopt`'s options (bad input: :class:`TrajoptError`) before anything
    is built."""
    spec = get_nlp_solver(solver)
    build = lookup(TRANSCRIPTIONS, transcription, "transcription")
    if transcription not in spec.transcriptions:
        raise TrajoptError(
            f"solver {solver!r} runs on the transcription(s) {', '.join(spec.transcriptions)}, "
            f"not {transcription!r}; pass transcription={spec.transcriptions[0]!r}"
        )
    verbose = check_bool("verbose", verbose)
    options = check_solver_options(spec, solver_options)
    smooth = smooth_objective(problem.objective_fn)
    schedule = check_betas(betas, smooth.schedule)
    max_iter = check_int("max_iter", max_iter, 1)
    tol = check_positive("tol", tol)
    kinematic = check_bool("kinematic", kinematic)
    lookup(FIRST_INITS, first_init, "first_init")
    return _Options(
        solver, spec, transcription, build, schedule, max_iter, tol, kinematic, first_init,
        verbose, options, smooth,
    )  # fmt: skip


def _per_solve(problem: Problem, opts: _Options, start: Start) -> bool:
    """Whether the direct transcription offers data fixed per solve, picked at each stage's
    start: a no-fly polygon's lines (every segment beyond a supporting line), a path
    budget's and an energy budget's majorisers (:mod:`~trajopt.formulations.smooth_side`).
    When the problem has any and the start keeps every polygon and every energy budget as
    flown, so that each stage starts, as the continuation keeps it, from a point whose own
    lines it keeps and whose majoriser admits it; a start that enters a polygon or spends
    more than a budget takes the smooth forms, which let the solver find its way out (from
    the straight line, a budget 1 % above the least energy: the majoriser, tight at a start
    beyond the budget, admitted no point)."""
    if opts.transcription != "direct" or start.waypoints is None:
        return False
    if problem.scenario.altitude is not None and any(
        isinstance(c, MaxPathLength) for c in problem.constraints
    ):  # the majoriser's lengths are the plane's: the 3D budget keeps its smooth form
        return False
    zones = [c for c in problem.constraints if isinstance(c, NoFly) and not c.is_disc]
    kept = zones + [c for c in problem.constraints if isinstance(c, EnergyBudget)]
    if not zones and not any(
        isinstance(c, MaxPathLength | EnergyBudget) for c in problem.constraints
    ):
        return False
    path = PiecewiseLinear(np.asarray(start.waypoints, dtype=float)[:, :2], problem.T)
    return all(c.check(problem, path).satisfied for c in kept)


def _schedule(problem: Problem, opts: _Options, tr: Any) -> tuple[float, ...]:
    """The stages' ``beta``: the options' schedule, its last ``beta`` once more with an
    energy budget's or a path budget's majoriser (:data:`ENERGY_REPICKS`,
    :data:`PATH_REPICKS`)."""
    schedule = tuple(opts.schedule)
    if not getattr(tr, "per_solve_fills", ()):
        return schedule
    repicks = max(
        (n for kind, n in ((EnergyBudget, ENERGY_REPICKS), (MaxPathLength, PATH_REPICKS))
         if any(isinstance(c, kind) for c in problem.constraints)),
        default=0,
    )  # fmt: skip
    return schedule + (schedule[-1],) * repicks


def _transcription(problem: Problem, opts: _Options, per_solve: bool = False) -> Any:
    """The cached programme of the problem's structure: its objective's surrogate and its
    side constraints' rows (``per_solve``: :func:`_per_solve`). A stage-structured solver (fatrop)
    takes rows that read one segment only (no-fly zones): capacities, lengths and energies
    couple the stages. With altitude, the programme of
    :mod:`trajopt.formulations.altitude_nlp`."""
    if problem.scenario.altitude is not None:
        check_altitude_options(
            "ipopt",
            [
                ("kinematic", opts.kinematic, (False,)),
                ("transcription", opts.transcription, ("direct",)),
            ],
        )
        return altitude_transcription(
            problem.step_scenario, problem.n_steps, opts.smooth,
            constraints=problem.constraints, per_solve=per_solve,
        )  # fmt: skip
    tr = opts.build(
        problem.step_scenario, problem.n_steps, opts.smooth, opts.kinematic,
        constraints=problem.constraints, **({"per_solve": True} if per_solve else {}),
    )  # fmt: skip
    if opts.spec.structure_options is not None and tr.side is not None and not tr.side.stagewise:
        raise TrajoptError(
            f"solver {opts.solver!r} runs stage-wise programmes only, and the capacity, path "
            "or energy constraints couple the stages; use solver ipopt or sqpmethod"
        )
    return tr


def _start_point(problem: Problem, tr: Any, start: Start) -> NDArray[np.float64]:
    """The NLP's primal start ``x`` at the start's waypoints (with their auxiliaries), or
    zeros for ``"none"`` (the solver's own initial point: CasADi's zeros, clipped)."""
    if start.waypoints is None:
        return np.zeros(tr.n_x)
    return tr.pack(start.waypoints, _aux_start(problem, tr, start.waypoints))


def _first_mode(opts: _Options, start: Start, duals: bool = False) -> str:
    """How the first stage starts the solver (:data:`FIRST_INITS`); a cold start (the
    solver's own initialisation) from the line or no point; ``"first"`` (IPOPT's warm
    start) when it is given duals (:func:`_first_duals`)."""
    if start.name in ("line", "none"):
        return "cold"
    return "first" if duals else FIRST_INITS[opts.first_init]


def _first_duals(
    opts: _Options, tr: Any, start: Start
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """``(lam_x, lam_g)`` the first stage starts from: :data:`PATH_FIRST_DUAL` on the rows
    of every path budget held by its majoriser, zero elsewhere; None (IPOPT's own estimate)
    without one, from the line or no point, with another solver, or beside an energy
    budget (on six path and energy budgets from the DP it took fewer iterations, 299
    against 368, but ended lower on two of the reference network's, by 0.09 and 0.15)."""
    side, constraints = getattr(tr, "side", None), getattr(tr, "constraints", ())
    if (
        opts.solver != "ipopt"
        or start.name in ("line", "none")
        or side is None
        or not getattr(tr, "per_solve_fills", ())
        or any(isinstance(c, EnergyBudget) for c in constraints)
    ):
        return None
    lam_g = np.zeros(tr.n_g)
    offset = tr.n_g - side.n
    budgets = [
        rows
        for owner, rows in zip(side.owners, side.slices, strict=True)
        if isinstance(constraints[owner], MaxPathLength)
    ]
    if not budgets:
        return None
    for rows in budgets:
        lam_g[offset + rows.start : offset + rows.stop] = PATH_FIRST_DUAL
    return np.zeros(tr.n_x), lam_g


@dataclass(frozen=True)
class _Stages:
    """The continuation's ``stage``: :func:`solve_stage` with the run's options, the frozen
    ranks (``p5``) and the trust region taken at a stage's waypoints or the start's."""

    problem: Problem
    tr: Any
    opts: _Options
    wp_start: NDArray[np.float64]

    def __call__(
        self, x0: Any, lx: Any, lg: Any, *, mode: str, beta: float, tol: float, start: str,
        ranked: bool = False, center: Any = None, radius: float | None = None,
    ) -> StageResult:  # fmt: skip
        """Solve one stage; ``center`` a stage (its waypoints), or anything else for the
        start's waypoints."""
        origin = center.waypoints if isinstance(center, StageResult) else self.wp_start
        kw: dict[str, Any] = {}
        if ranked:  # p5's local model: ranks frozen at the origin
            kw["weights"] = rank_weights(self.problem, origin)
        if radius is not None:
            kw["center"], kw["radius"] = origin, radius
        o = self.opts

        return solve_stage(
            self.problem, self.tr, solver=o.solver, x0=x0, lam_x0=lx, lam_g0=lg,
            max_iter=o.max_iter, tol=tol, verbose=o.verbose, solver_options=o.solver_options,
            mode=mode, beta=beta, start=start, **kw,
        )  # fmt: skip


def _stats(tr: Any, opts: _Options, start: Start, stages: list[StageResult]) -> dict[str, Any]:
    """The run's ``stats``: the start, the options, the programme's size, every stage."""
    return {
        **start_record(start.name, start.stats),
        "solver": opts.solver,
        "transcription": opts.transcription,
        "kinematic": opts.kinematic,
        "first_init": opts.first_init,
        "betas": list(opts.schedule),
        "stages": [s.summary() for s in stages],
        "n_stages": len(stages),
        "nlp_time_s": sum(s.time for s in stages),
        "n_x": tr.n_x,
        "n_g": tr.n_g,
    }


def _verdict(
    problem: Problem, start: Start, cont: Continuation, stats: dict[str, Any]
) -> tuple[Status, str, NDArray[np.float64] | None, str]:
    """``(status, raw status, waypoints, message)`` of the best stage, its gains in
    ``stats``; :attr:`Status.BELOW_REFERENCE` if it ends below the DP it started from."""
    stages, best, reference = cont.stages, cont.best, start.reference
    if best is None:
        last = stages[-1]
        stats["constraint_violation"] = last.violation
        message = f"no stage produced a feasible point (last: {last.raw_status})"
        broken = sorted({c for st in stages for c in st.stats.get("constraints_broken", [])})
        if broken:
            message += "; the stages broke, as flown: " + ", ".join(broken)
        return failed_status(last), last.raw_status, None, message
    stats["constraint_violation"] = best.violation
    stats["best_stage"] = stages.index(best)
    stats["objective_exact"] = best.exact
    start_value = None if start.waypoints is None else exact_objective(problem, start.waypoints)
    stats["start_objective"] = start_value
    stats["gain_over_start"] = gain(best.exact, start_value)
    stats["gain_over_dp"] = gain(best.exact, reference if start.name == "dp" else _dp(problem))
    status, message = best.status, ""
    if reference is not None:
        stats["gain_over_reference"] = gain(best.exact, reference)
        if is_below(best, reference):
            status = Status.BELOW_REFERENCE
            message = below_message(
                "the best NLP stage", best.exact, reference,
                after=", even after a sharper beta, a restart and trust regions around the DP",
            )  # fmt: skip
    return status, best.raw_status, best.waypoints, message


def _cap_note(stages: list[StageResult], max_iter: int, stats: dict[str, Any], message: str) -> str:
    """``message`` with a note of the stages stopped at the iteration cap (listed in
    ``stats["stages_at_cap"]``), if any."""
    capped = [i for i, st in enumerate(stages) if st.status is Status.USER_LIMIT]
    if not capped:
        return message
    stats["stages_at_cap"] = capped
    note = (
        f"stage(s) {', '.join(map(str, capped))} of {len(stages)} stopped at the "
        f"iteration cap (max_iter = {max_iter} per stage)"
    )
    return f"{message}; {note}" if message else note
