r"""NLP backends (IPOPT; CasADi's ``sqpmethod`` and ``fatrop``) and the continuation pipeline.

:data:`NLP_SOLVERS` is the registry of CasADi ``nlpsol`` plugins that run on the
transcription of :mod:`trajopt.formulations.nlp`. Each entry knows its options for a
cold start, for a warm-started stage, how to read its raw status into the one
:class:`~trajopt.status.Status` vocabulary, and whether it takes dual warm starts.

:func:`run_ipopt` is the ``"ipopt"`` method of :data:`trajopt.methods.METHODS`:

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
   (:meth:`trajopt.channel.Channel.rates` + the objective) is computed and the best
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
``kinematic``, ``solver``, ``first_init``.

Build once, solve many: the transcription and every ``nlpsol`` instance are cached
per structure and reused across warm starts, stages and calls; only ``p`` changes.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import TrajoptError, lookup
from trajopt.problem import Problem
from trajopt.result import Solution
from trajopt.status import IPOPT_STATUS, SOLUTION_PRESENT, Status, from_raw

__all__ = [
    "DEFAULT_BETAS",
    "NLP_SOLVERS",
    "NLPSolver",
    "StageResult",
    "nlp_solver",
    "run_ipopt",
    "solve_stage",
]

#: Default continuation schedules of ``beta`` [1/dB], per objective (soft to sharp).
DEFAULT_BETAS: dict[str, tuple[float, ...]] = {
    "pf": (0.5, 2.0, 8.0),
    "sum": (0.5, 2.0, 8.0),
    "p5": (0.5, 2.0, 8.0),
}
#: Softplus temperature of the p5 hinge [bps/Hz] is ``TAU_SCALE / beta``.
TAU_SCALE = 0.01
#: How much sharper the extra stage is when the best stage ends below the DP.
SHARPEN = 4.0
#: A stage whose speed / square / endpoint violation exceeds this (relative) is not kept.
FEASIBILITY_TOL = 1e-6
#: Convergence tolerance of the continuation stages before the last.
INTERMEDIATE_TOL = 1e-2
#: Trust-region radii [m] of the last local restarts from the DP.
TRUST_RADII_M: tuple[float, ...] = (40.0, 10.0, 2.5)
#: Relative slack below the DP value still reported as "not below" (rounding of J).
REFERENCE_RTOL = 1e-12

_QUIET = {"print_time": False, "calc_lam_p": False}
_IPOPT_QUIET = {"ipopt.print_level": 0, "ipopt.sb": "yes"}
#: IPOPT options of a warm-started stage (primal-dual start near a solution).
_IPOPT_WARM = {
    "ipopt.warm_start_init_point": "yes",
    "ipopt.mu_init": 1e-4,
    "ipopt.warm_start_bound_push": 1e-6,
    "ipopt.warm_start_bound_frac": 1e-6,
    "ipopt.warm_start_slack_bound_push": 1e-6,
    "ipopt.warm_start_slack_bound_frac": 1e-6,
    "ipopt.warm_start_mult_bound_push": 1e-6,
}


def _status_ipopt(stats: dict[str, Any]) -> tuple[Status, str]:
    raw = stats.get("return_status")
    return from_raw(IPOPT_STATUS, raw), str(raw)


#: ``sqpmethod``'s return statuses that are not IPOPT's.
_SQP_STATUS: dict[str, Status] = {
    **IPOPT_STATUS,
    "Maximum_Iterations_Exceeded": Status.USER_LIMIT,
    "Search_Direction_Becomes_Too_Small": Status.NUMERICAL_ERROR,
}


def _status_sqp(stats: dict[str, Any]) -> tuple[Status, str]:
    raw = stats.get("return_status")
    status = from_raw(_SQP_STATUS, raw)
    if status is Status.SOLVER_ERROR and stats.get("success"):
        status = Status.OPTIMAL
    return status, str(raw)


@dataclass(frozen=True)
class NLPSolver:
    """One CasADi ``nlpsol`` plugin as the pipeline uses it.

    Attributes
    ----------
    name : str
        Registry key.
    plugin : str
        CasADi plugin name.
    options : callable
        ``(mode, max_iter, tol) -> dict`` of ``nlpsol`` options, ``mode`` one of
        ``"cold"`` (the solver's defaults), ``"warm"`` (a warm-started stage).
    status : callable
        ``stats -> (Status, raw status string)``.
    dual_warm_start : bool
        Whether ``lam_x0`` / ``lam_g0`` are passed on between stages.
    description : str
    derivatives : mapping
        ``nlpsol`` option name -> key of ``Transcription.derivatives`` to pass under it.
    layout : str
        The transcription it runs on, a key of :data:`trajopt.formulations.nlp.LAYOUTS`
        (``"direct"``, or ``"shooting"`` for fatrop's stage structure).
    structure_options : callable or None
        ``transcription -> dict`` of options that depend on it (fatrop's ``equality``).
    """

    name: str
    plugin: str
    options: Callable[[str, int, float], dict[str, Any]]
    status: Callable[[dict[str, Any]], tuple[Status, str]]
    dual_warm_start: bool
    description: str
    derivatives: dict[str, str] = field(default_factory=dict)
    layout: str = "direct"
    structure_options: Callable[[Any], dict[str, Any]] | None = None


#: IPOPT options of the first stage from a primal-only warm start (the DP waypoints).
_IPOPT_FIRST = {**_IPOPT_WARM, "ipopt.mu_init": 1e-2}
#: IPOPT options per start mode: ``"cold"``, IPOPT's own initialisation of a primal start
#: (least-squares constraint multipliers, default bound pushes); ``"first"``, the warm-start
#: options on a primal-only start; ``"warm"``, a primal-dual warm-started stage.
_IPOPT_MODES: dict[str, dict[str, Any]] = {"cold": {}, "first": _IPOPT_FIRST, "warm": _IPOPT_WARM}
#: Options of every IPOPT solve. The adaptive barrier update took fewer iterations than the
#: monotone one from the DP on 10 networks (benchmarks/bench_nlp.py); the primal tolerance
#: is kept tight (speed limits hold to 1e-8) while the overall tolerance ``tol`` is loose.
_IPOPT_COMMON = {"ipopt.mu_strategy": "adaptive", "ipopt.constr_viol_tol": 1e-8}


def _ipopt_options(mode: str, max_iter: int, tol: float) -> dict[str, Any]:
    return {
        **_QUIET,
        **_IPOPT_QUIET,
        "ipopt.max_iter": int(max_iter),
        "ipopt.tol": tol,
        **_IPOPT_COMMON,
        **lookup(_IPOPT_MODES, mode, "IPOPT start mode"),
    }


def _sqp_options(mode: str, max_iter: int, tol: float) -> dict[str, Any]:
    return {
        **_QUIET,
        "max_iter": int(max_iter),
        "print_header": False,
        "print_iteration": False,
        "print_status": False,
        "tol_du": tol,
        "convexify_strategy": "regularize",
        "qpsol": "qrqp",
        "qpsol_options": {"print_iter": False, "print_header": False, "error_on_fail": False},
        "error_on_fail": False,
    }


def _fatrop_options(mode: str, max_iter: int, tol: float) -> dict[str, Any]:
    return {
        **_QUIET,
        "structure_detection": "auto",
        "fatrop": {"print_level": 0, "max_iter": int(max_iter), "tol": tol},
    }


def _status_fatrop(stats: dict[str, Any]) -> tuple[Status, str]:
    raw = f"{stats.get('unified_return_status')} (fatrop {stats.get('return_status')})"
    if stats.get("success"):
        return Status.OPTIMAL, raw
    return _FATROP_STATUS.get(stats.get("unified_return_status"), Status.SOLVER_ERROR), raw


#: CasADi's unified return statuses as fatrop reports them. An iteration limit comes back
#: as ``SOLVER_RET_UNKNOWN`` (fatrop's flag 1): the pipeline tells it by the count.
_FATROP_STATUS: dict[str | None, Status] = {
    "SOLVER_RET_SUCCESS": Status.OPTIMAL,
    "SOLVER_RET_LIMITED": Status.USER_LIMIT,
    "SOLVER_RET_NAN": Status.NUMERICAL_ERROR,
    "SOLVER_RET_INFEASIBLE": Status.INFEASIBLE,
    "SOLVER_RET_UNKNOWN": Status.SOLVER_ERROR,
}


#: Registry of NLP backends that run on the transcription.
NLP_SOLVERS: dict[str, NLPSolver] = {
    "ipopt": NLPSolver(
        "ipopt",
        "ipopt",
        _ipopt_options,
        _status_ipopt,
        True,
        "interior point (IPOPT, MUMPS)",
        {"grad_f": "grad_f", "hess_lag": "hess_lag"},
    ),
    "sqpmethod": NLPSolver(
        "sqpmethod",
        "sqpmethod",
        _sqp_options,
        _status_sqp,
        True,
        "CasADi SQP, exact Hessian regularised to convexity, qrqp QPs",
        {"hess_lag": "hess_lag_full"},
    ),
    "fatrop": NLPSolver(
        "fatrop",
        "fatrop",
        _fatrop_options,
        _status_fatrop,
        False,
        "fatrop (structure-exploiting interior point) on the multiple-shooting form",
        {},
        "shooting",
        lambda tr: {"equality": list(tr.equality)},
    ),
}


@lru_cache(maxsize=64)
def nlp_solver(tr: Any, solver: str, mode: str, max_iter: int, tol: float) -> Any:
    """The cached ``nlpsol`` of transcription ``tr`` for one solver, mode and limits."""
    import casadi as ca

    spec = lookup(NLP_SOLVERS, solver, "NLP solver")
    opts = {**spec.options(mode, max_iter, tol)}
    if spec.structure_options is not None:
        opts.update(spec.structure_options(tr))
    opts.update({opt: tr.derivatives[key] for opt, key in spec.derivatives.items()})
    return ca.nlpsol(f"{solver}_{mode}", spec.plugin, tr.nlp_cached, opts)


@dataclass(frozen=True, eq=False)
class StageResult:
    """One solve of the NLP.

    Attributes
    ----------
    beta : float [1/dB]
    status : Status
    raw_status : str
    iterations : int
    time : float [s]
    x, lam_x, lam_g : ndarray or None
        Primal and dual solution (None if the solver produced nothing usable).
    waypoints : (N+1, 2) [m] or None
    surrogate : float
        ``sum_i C~(r_i)`` at the solution.
    exact : float
        Exact discrete objective ``J`` of the waypoints (``-inf`` if none).
    violation : float
        Largest relative violation of the speed, square, endpoint (and kinematic) limits.
    """

    beta: float
    status: Status
    raw_status: str
    iterations: int
    time: float
    x: NDArray[np.float64] | None
    lam_x: NDArray[np.float64] | None
    lam_g: NDArray[np.float64] | None
    waypoints: NDArray[np.float64] | None
    surrogate: float
    exact: float
    violation: float
    start: str = ""
    stats: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def empty(
        cls, beta: float, status: Status, raw: str, iterations: int, time_s: float, start: str
    ) -> StageResult:
        """A stage that produced no usable point (no solution, objective ``-inf``)."""
        return cls(
            beta, status, raw, iterations, time_s, None, None, None, None,
            math.nan, -math.inf, math.inf, start,
        )  # fmt: skip

    @property
    def usable(self) -> bool:
        """A solution is present, finite and feasible (within :data:`FEASIBILITY_TOL`)."""
        return (
            self.waypoints is not None
            and self.status in SOLUTION_PRESENT
            and math.isfinite(self.exact)
            and self.violation <= FEASIBILITY_TOL
        )

    def summary(self) -> dict[str, Any]:
        """JSON-ready record of the stage."""
        return {
            "start": self.start,
            "beta": self.beta,
            "status": str(self.status),
            "raw_status": self.raw_status,
            "iterations": self.iterations,
            "time_s": self.time,
            "surrogate": self.surrogate,
            "exact": self.exact,
            "violation": self.violation,
        }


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
) -> StageResult:
    """Solve one stage; never raises (a failure is a status).

    ``weights`` ``(N, K)`` switch ``p5`` from its CVaR surrogate to the frozen-rank
    weighted soft rates (the auxiliaries are then fixed); ``center`` and ``radius``
    [m] add a trust region around ``center``'s waypoints.
    """
    t0 = time.perf_counter()
    tau = TAU_SCALE / beta
    ranked = weights is not None and tr.n_weights > 0
    try:
        spec = lookup(NLP_SOLVERS, solver, "NLP solver")
        sol_fn = nlp_solver(tr, solver, mode, int(max_iter), float(tol))
        p = tr.params(beta, tau, 0.0 if ranked else 1.0, weights if ranked else None)
        bounds = tr.bounds(center, radius, fix_aux=ranked)
        x0 = np.clip(x0, bounds["lbx"], bounds["ubx"])
        args: dict[str, Any] = {"x0": x0, "p": p, **bounds}
        if spec.dual_warm_start and lam_x0 is not None and lam_g0 is not None:
            args["lam_x0"], args["lam_g0"] = lam_x0, lam_g0
        with tr.lock:
            out = sol_fn(**args)
            stats = dict(sol_fn.stats())
        status, raw = spec.status(stats)
        if status is Status.SOLVER_ERROR and int(stats.get("iter_count", -1)) >= max_iter:
            status = Status.USER_LIMIT  # a backend that reports its iteration limit vaguely
        x = np.asarray(out["x"], dtype=float).ravel()
        lam_x = np.asarray(out["lam_x"], dtype=float).ravel()
        lam_g = np.asarray(out["lam_g"], dtype=float).ravel()
        g = np.asarray(out["g"], dtype=float).ravel()
        iterations = int(stats.get("iter_count", 0))
    except Exception as exc:  # a failing backend reports, it never crashes the pipeline
        return StageResult.empty(
            beta, Status.SOLVER_ERROR, f"{type(exc).__name__}: {exc}", 0,
            time.perf_counter() - t0, start,
        )  # fmt: skip
    elapsed = time.perf_counter() - t0
    if not np.all(np.isfinite(x)):
        bad = status if status not in SOLUTION_PRESENT else Status.NUMERICAL_ERROR
        return StageResult.empty(beta, bad, raw, iterations, elapsed, start)
    wp, _ = tr.unpack(x)
    # The endpoints are fixed bounds; snap them (and the square) to remove float dust.
    sc = tr.scenario
    wp[0], wp[-1] = sc.start, sc.destination
    np.clip(wp, *sc.flight_square, out=wp)
    exact = float(problem.objective_fn(problem.channel.rates(wp[:-1])).sum())
    return StageResult(
        beta=beta,
        status=status,
        raw_status=raw,
        iterations=iterations,
        time=elapsed,
        x=x,
        lam_x=lam_x,
        lam_g=lam_g,
        waypoints=wp,
        surrogate=tr.surrogate_value(x, p),
        exact=exact,
        violation=_violation(tr, x, g),
        start=start,
        stats={"t_wall_total": stats.get("t_wall_total")},
    )


def _aux_start(problem: Problem, tr: Any, wp: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """Auxiliaries at a start: ``t_i`` = the 5th percentile of the exact rates at ``r_i``."""
    if not tr.n_aux:
        return None
    rates = problem.channel.rates(wp[:-1])
    return np.percentile(rates, 5.0, axis=1)[:, None]


def rank_weights(problem: Problem, wp: NDArray[np.float64]) -> NDArray[np.float64]:
    """Frozen-rank weights ``(N, K)`` of the 5th percentile at waypoints ``wp``.

    ``numpy.percentile(R, 5)`` with linear interpolation is ``(1 - f) R_(j) + f R_(j+1)``
    over the sorted rates, ``q = 0.05 (K - 1)``, ``j = floor(q)``, ``f = q - j``. Holding
    the ranks of the exact rates at ``wp`` fixed, ``sum_k a_ik R_k`` is the percentile
    at ``r_i`` and a smooth function of the rates nearby.
    """
    rates = problem.channel.rates(wp[:-1])  # (N, K)
    n, k = rates.shape
    order = np.argsort(rates, axis=1, kind="stable")
    q = 0.05 * (k - 1)
    j = math.floor(q)
    f = q - j
    a = np.zeros((n, k))
    rows = np.arange(n)
    a[rows, order[:, j]] = 1.0 - f
    if j + 1 < k:
        a[rows, order[:, j + 1]] += f
    return a


def _check_betas(betas: Sequence[float] | None, objective: str) -> tuple[float, ...]:
    if betas is None:
        return DEFAULT_BETAS[objective]
    try:
        out = tuple(float(b) for b in betas)
    except (TypeError, ValueError):
        raise TrajoptError(
            f"betas must be a sequence of positive numbers [1/dB]; got {betas!r}"
        ) from None
    if not out or not all(math.isfinite(b) and b > 0 for b in out):
        raise TrajoptError(f"betas must be a non-empty sequence of positive numbers; got {betas!r}")
    return out


def _check_int(name: str, value: Any, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < lo:
        raise TrajoptError(f"{name} must be a whole number >= {lo}; got {value!r}")
    return int(value)


#: Warm-start names and how they give ``(waypoints, reference value or None, stats)``.
WarmStart = Callable[[Problem], tuple[NDArray[np.float64], float | None, dict[str, Any]]]


def _start_dp(problem: Problem) -> tuple[NDArray[np.float64], float | None, dict[str, Any]]:
    from trajopt.methods import run_dp

    t0 = time.perf_counter()
    dp = run_dp(problem)
    value = float(dp.stats["dp_value"])
    return (
        np.asarray(dp.waypoints, float),
        value,
        {
            "dp_value": value,
            "dp_time_s": time.perf_counter() - t0,
        },
    )


def _start_line(problem: Problem) -> tuple[NDArray[np.float64], float | None, dict[str, Any]]:
    from trajopt.formulations.nlp import line_waypoints

    return line_waypoints(problem.scenario, problem.n_steps), None, {}


WARM_STARTS: dict[str, WarmStart] = {"dp": _start_dp, "line": _start_line}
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
    first_init: str = "ipopt",
) -> Solution:
    """Continuous NLP of problem (3) under the smoothed rate, by continuation on ``beta``.

    Parameters
    ----------
    warm_start : {"dp", "line"} or (N+1, 2) array_like [m]
        ``"dp"``: the DP waypoints (and the DP value as the reference the result must
        not end below); ``"line"``: the straight line at constant speed, a cold start
        with the solver's default options; an array: those waypoints (no reference).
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
        A key of :data:`NLP_SOLVERS` (``"ipopt"``, ``"sqpmethod"``, ``"fatrop"``; fatrop
        runs on the multiple-shooting form and has no kinematic limits).
    first_init : {"ipopt", "warm"}
        How the first stage, started from primal waypoints only, initialises IPOPT:
        ``"ipopt"`` (default) lets IPOPT estimate the multipliers (least squares) and
        push the point off its bounds as usual; ``"warm"`` uses the warm-start options
        (``warm_start_init_point``, ``mu_init = 1e-2``, bound pushes 1e-6) with zero
        duals. On the 10 benchmark networks ``"ipopt"`` took fewer iterations
        (``benchmarks/bench_nlp.py`` prints both). Later stages are always warm-started
        primal and dual.

    Returns
    -------
    Solution
        The best feasible stage by the exact objective; ``iterations`` summed over the
        stages; ``stats["stages"]`` one record per stage; ``stats["dp_value"]``,
        ``stats["gain_over_reference"]`` when started from the DP.
    """
    t_start = time.perf_counter()
    from trajopt.formulations.nlp import LAYOUTS

    spec = lookup(NLP_SOLVERS, solver, "NLP solver")
    schedule = _check_betas(betas, problem.objective)
    max_iter = _check_int("max_iter", max_iter, 1)
    if not (isinstance(tol, int | float) and math.isfinite(tol) and tol > 0):
        raise TrajoptError(f"tol must be a positive number; got {tol!r}")
    if not isinstance(kinematic, bool | np.bool_):
        raise TrajoptError(f"kinematic must be true or false; got {kinematic!r}")
    t0 = time.perf_counter()
    build = LAYOUTS[spec.layout]
    tr = build(problem.scenario, problem.n_steps, problem.objective, bool(kinematic))
    build_time = time.perf_counter() - t0

    if isinstance(warm_start, str):
        wp0, reference, start_stats = lookup(WARM_STARTS, warm_start, "warm_start")(problem)
        start_name = warm_start
    else:
        wp0, reference, start_stats = np.asarray(warm_start, dtype=float), None, {}
        start_name = "waypoints"
    x_start = tr.pack(wp0, _aux_start(problem, tr, wp0))
    first_mode = lookup(FIRST_INITS, first_init, "first_init")
    if start_name == "line":
        first_mode = "cold"  # the cold start: the solver's own initialisation

    stages: list[StageResult] = []
    ranked = tr.n_weights > 0  # p5: CVaR stages, then frozen-rank stages

    def stage(x0: Any, lx: Any, lg: Any, stage_tol: float = tol, **kw: Any) -> StageResult:
        st = solve_stage(
            problem, tr, solver=solver, x0=x0, lam_x0=lx, lam_g0=lg, max_iter=max_iter,
            tol=stage_tol, **kw,
        )  # fmt: skip
        stages.append(st)
        return st

    x, lam_x, lam_g = x_start, None, None
    for j, beta in enumerate(schedule):
        mode = first_mode if j == 0 else "warm"
        # Intermediate stages only bring the next one into its basin: a loose tolerance.
        last = j == len(schedule) - 1
        st_tol = tol if last else max(tol, INTERMEDIATE_TOL)
        st = stage(x, lam_x, lam_g, st_tol, mode=mode, beta=beta, start=start_name)
        if st.x is not None:
            x, lam_x, lam_g = st.x, st.lam_x, st.lam_g

    def best_of() -> StageResult | None:
        usable = [s for s in stages if s.usable]
        return max(usable, key=lambda s: s.exact) if usable else None

    def below(s: StageResult | None) -> bool:
        return (
            reference is not None
            and s is not None
            and s.exact < reference - REFERENCE_RTOL * abs(reference)
        )

    best = best_of()
    if ranked and best is not None:
        # p5: the exact percentile's own local model, ranks frozen at the best point.
        stage(
            best.x, best.lam_x, best.lam_g, mode="warm", beta=schedule[-1], start="rank",
            weights=rank_weights(problem, best.waypoints), center=best.waypoints,
            radius=TRUST_RADII_M[0],
        )  # fmt: skip
        best = best_of()
    if reference is not None and (best is None or below(best)):
        # Try more: a sharper beta from the best point, the start again at that beta,
        # then ever smaller trust regions around the start (where the sharp surrogate
        # is the exact objective's local model, so the step cannot lose much).
        sharp = schedule[-1] * SHARPEN
        wp_start = tr.unpack(x_start)[0]
        tries: list[tuple[Any, Any, Any, dict[str, Any]]] = []
        if best is not None:
            tries.append((best.x, best.lam_x, best.lam_g, {"start": "sharpen"}))
        tries.append((x_start, None, None, {"start": f"{start_name}-restart"}))
        for radius in TRUST_RADII_M:
            tries.append(
                (x_start, None, None, {"start": f"trust-{radius:g}m", "center": wp_start,
                                       "radius": radius})
            )  # fmt: skip
        for x0, lx, lg, kw in tries:
            origin = best.waypoints if kw["start"] == "sharpen" and best else wp_start
            if ranked:
                kw["weights"] = rank_weights(problem, origin)
            stage(x0, lx, lg, mode="warm", beta=sharp, **kw)
            best = best_of()
            if not below(best):
                break

    total_iter = sum(s.iterations for s in stages)
    stats: dict[str, Any] = {
        **start_stats,
        "warm_start": start_name,
        "solver": solver,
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
        status, raw = last.status, last.raw_status
        if status in SOLUTION_PRESENT and status is not Status.USER_LIMIT:
            status = Status.NUMERICAL_ERROR  # "converged" to a point that is not feasible
        message = f"no stage produced a feasible point (last: {last.raw_status})"
        waypoints = None
        stats["constraint_violation"] = last.violation
    else:
        status, raw = best.status, best.raw_status
        waypoints = best.waypoints
        stats["constraint_violation"] = best.violation
        stats["best_stage"] = stages.index(best)
        stats["objective_exact"] = best.exact
        if reference is not None:
            stats["gain_over_reference"] = (best.exact - reference) / abs(reference)
            if below(best):
                status = Status.BELOW_REFERENCE
                message = (
                    f"the best NLP stage (exact J = {best.exact:.10g}) ends below the DP "
                    f"optimum it started from ({reference:.10g}), even after a sharper beta, "
                    f"a restart and trust regions around the DP"
                )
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
