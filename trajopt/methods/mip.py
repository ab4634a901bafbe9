"""The ``"mip"`` method: the arc formulation of the grid (:mod:`trajopt.formulations.mip`)
solved by a CVXPY MIP backend, started from the DP (its path as a MIP start, its value
function as node potentials) after the LP relaxation, when asked.

The pipeline runs against one deadline (``time_limit``, from the start of
:func:`run_mip`): closed-form checks that refuse an infeasible request before any
solve (a QoS target above the UE's best path, budgets no path keeps, no-fly nodes
that cut the route), the LP relaxation (at most :data:`RELAXATION_SHARE` of the time
left; its infeasibility ends the solve), the MIP (the rest), and, when the MIP is
infeasible, a diagnosis that re-solves with each side-constraint family dropped in
turn to name the ones responsible.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Collection, Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import TrajoptError, lookup
from trajopt.formulations.grid import Grid, GridProblem
from trajopt.formulations.mip import (
    LONGTERM_MILP,
    ArcMIP,
    ArcSet,
    MIPSpec,
    SideConstraints,
    arcs_for,
    formulation_for,
)
from trajopt.formulations.mip_feasibility import WalkLengths, budget_conflicts, no_path_reason
from trajopt.methods.steps import check_bool, check_int
from trajopt.problem.objectives import LONGTERM_OBJECTIVES, OBJECTIVES
from trajopt.problem.problem import Problem
from trajopt.result import Solution
from trajopt.solvers.cvxpy_backend import (
    MIN_SOLVER_TIME_S,
    BackendResult,
    check_solver_options,
    get_mip_solver,
    solve_cvxpy,
)
from trajopt.solvers.dp import bellman
from trajopt.status import SOLUTION_PRESENT, Status

__all__ = ["run_mip"]

#: A relaxation whose variables are all within this of 0 or 1 is called integral.
_INTEGRAL_TOL = 1e-6

#: Default wall-time limit [s] of a solve with a per-step objective. The paper-scale
#: problems, side constraints included, finish in seconds; the limit only bounds a
#: hard (or hung) one, which then returns its incumbent with ``Status.USER_LIMIT``.
DEFAULT_TIME_LIMIT_S = 300.0
#: Default wall-time limit [s] with a long-term objective: at paper scale its MILP needs
#: about 7 minutes to close the gap; the incumbent of 2 minutes is returned instead, with
#: its certified gap (``stats["longterm_certified_gap"]``).
LONGTERM_TIME_LIMIT_S = 120.0
#: Share of the time left that the LP relaxation may take (it is a report; a stalled
#: relaxation must not starve the MIP).
RELAXATION_SHARE = 0.2
#: Cap [s] on the LP relaxation when the solve has no time limit.
RELAXATION_CAP_S = 30.0
#: Cap [s] on the diagnosis of an infeasible MIP (it also stops at the deadline): its
#: re-solves are feasibility checks, most of them closed forms or LPs.
DIAGNOSIS_CAP_S = 60.0
#: A QoS target is refused before solving when above the UE's best achievable rate by
#: more than this (relative; plus 1e-9 absolute), clear of the solver's tolerances.
_QOS_RTOL = 1e-7
#: UEs named one by one in a message (the rest are counted; ``stats`` has them all).
_NAMED_UES = 5


def _stats_of(prefix: str, res: BackendResult) -> dict[str, Any]:
    return {
        f"{prefix}_status": str(res.status),
        f"{prefix}_raw_status": res.raw_status,
        f"{prefix}_value": res.value,
        f"{prefix}_time_s": res.solve_time,
    }


def run_mip(
    problem: Problem,
    *,
    solver: str = "HIGHS",
    warm_start: str | None = "dp",
    time_limit: float | None = None,
    min_rate: Mapping[int, float] | None = None,
    no_fly: Sequence[ArrayLike] | None = None,
    max_path_length: float | None = None,
    max_hover_steps: int | None = None,
    longterm: str | None = None,
    n_tangents: int = 24,
    relaxation: bool = True,
    mip_rel_gap: float = 1e-9,
    spacing: float | None = None,
    diagnose: bool = True,
    verbose: bool = False,
    solver_options: Mapping[str, Any] | None = None,
) -> Solution:
    """Mixed-integer programme on the DP's grid (CVXPY), with optional side constraints.

    Without side constraints and with a per-step objective it returns the DP's
    optimum (the same value; on ties possibly another path).

    Parameters
    ----------
    solver
        A key of :data:`trajopt.solvers.cvxpy_backend.MIP_SOLVERS` (``"HIGHS"``).
    warm_start : {"dp", None}
        ``"dp"`` (default): pass the DP's path as a MIP start when it satisfies the side constraints
        and the solver takes one (HiGHS does; see ``stats["warm_start"]``), and, for
        a per-step objective, the DP's value function as node potentials (the arc
        rewards become reduced costs; an exact reformulation, see
        :meth:`ArcMIP.set_data`; ``stats["dp_potentials"]``).
    time_limit : float [s], optional
        Wall-time limit of the whole call, counted from its start: the checks, the LP
        relaxation, the MIP and the diagnosis share it (each solver call gets what is
        left). None (default): :data:`DEFAULT_TIME_LIMIT_S` (300 s), or
        :data:`LONGTERM_TIME_LIMIT_S` (120 s) with ``longterm``; ``math.inf``: no
        limit. At the limit the MIP's incumbent (else the DP path, when it keeps the
        side constraints) is returned with ``Status.USER_LIMIT`` and a message.
    min_rate : {ue_index: bps_per_hz}, optional
        Minimum time-averaged rate ``c_k = (1/N) sum_{i<N} R_k(r_i)`` of chosen UEs.
    no_fly : list of [x, y] [m], optional
        Grid nodes no waypoint ``r_0 .. r_N`` may occupy.
    max_path_length : float [m], optional
        Budget on the length flown, ``sum_i |r_{i+1} - r_i|``.
    max_hover_steps : int, optional
        Budget on the number of steps with ``r_{i+1} = r_i``.
    longterm : str, optional
        Maximise a long-term objective of the per-UE capacities instead of the
        per-step one (a key of :data:`LONGTERM_MILP`: ``"pf_longterm"``, i.e.
        ``sum_k log10 c_k``) through ``n_tangents`` tangents. The result's
        ``objective`` stays the per-step ``J`` of ``problem.objective``; the exact
        long-term value is ``evaluation.longterm[longterm]`` and ``stats`` holds the
        approximation gap and the DP comparison.
    n_tangents : int
        Tangents of ``log10`` per UE (``longterm`` only), >= 2.
    relaxation
        Also solve the LP relaxation and report its value and integrality. It gets at
        most :data:`RELAXATION_SHARE` of the time left (:data:`RELAXATION_CAP_S`
        without a limit); stopped or stalled, the solve goes on to the MIP; infeasible,
        it proves the MIP infeasible and the MIP is not solved.
    mip_rel_gap
        Relative gap at which branch and bound stops (tight by default, so that
        the MIP matches the DP to 1e-7).
    spacing : float [m], optional
        Grid spacing, as for the DP (default ``scenario.grid_spacing``).
    diagnose
        When the MIP is infeasible, re-solve (within the time left, and at most
        :data:`DIAGNOSIS_CAP_S`) with each side constraint family dropped, and each QoS
        UE's target alone, to say which are responsible.
    verbose
        The solver's own log (HiGHS's) on stdout.
    solver_options : mapping, optional
        Options passed to the solver, over trajopt's settings (e.g. HiGHS's
        ``{"presolve": "on", "mip_rel_gap": 1e-4}``); a misspelt HiGHS option is
        refused before solving, and the time limit is ``time_limit`` only.

    Returns
    -------
    Solution
        ``status`` is CVXPY's ``problem.status`` mapped through
        :data:`trajopt.solvers.cvxpy_backend.STATUS_MAP`; ``INFEASIBLE`` also when a
        check refuses the request before solving (``raw_status`` ``"presolve"``, or
        ``"no_path"`` when pruning leaves no path) or the LP relaxation is infeasible
        (``"lp_relaxation_infeasible"``). An infeasible result's ``message`` and
        ``stats["infeasible_because"]`` (a list of sentences) name the side
        constraints responsible; ``stats["diagnosis"]`` maps each re-solve
        (``"without max_path_length"``, ``"UE 3 alone"``) to ``"feasible"``,
        ``"infeasible"`` or ``"undecided"``. ``stats`` also holds: ``time_limit_s``
        (None: no limit); ``n_arcs`` / ``n_arcs_unpruned`` / ``n_rows`` (size),
        ``formulation_cached``, ``warm_start`` (what was done with the DP's path, in
        words) and ``mip_start_passed``; ``mip_value``, ``mip_gap``, ``mip_dual_bound``,
        ``mip_node_count``, ``mip_time_s``; ``lp_relaxation_value`` / ``_status`` /
        ``_time_s`` / ``_integral`` / ``_max_fractionality``; ``path_length_m``,
        ``hover_steps``, ``min_rate_achieved``, ``min_rate_best_achievable`` (each QoS
        UE's best rate over the paths avoiding the no-fly nodes); with ``longterm``:
        ``longterm_exact`` (the returned path, evaluated exactly), ``longterm_milp_value``
        and ``longterm_upper_bound`` (the MILP's value and dual bound: upper bounds on the
        true optimum), ``longterm_approx_gap`` (MILP value minus exact value),
        ``longterm_certified_gap`` (upper bound minus exact value: the true optimum is
        at most this far above the path returned), ``dp_longterm_exact`` (the per-step
        DP's path on the long-term objective) and ``longterm_gain_over_dp``.
    """
    t_start = time.perf_counter()
    backend = get_mip_solver(solver)
    if warm_start not in ("dp", None):
        raise TrajoptError(f"warm_start must be 'dp' or None; got {warm_start!r}")
    use_dp = warm_start == "dp"
    relaxation = check_bool("relaxation", relaxation)
    diagnose = check_bool("diagnose", diagnose)
    verbose = check_bool("verbose", verbose)
    if time_limit is not None and not (
        isinstance(time_limit, int | float)
        and not isinstance(time_limit, bool)
        and not math.isnan(time_limit)
        and time_limit > 0
    ):
        raise TrajoptError(
            f"time_limit must be a positive number of seconds (math.inf: none); got {time_limit!r}"
        )
    if not (isinstance(mip_rel_gap, int | float) and 0 <= mip_rel_gap < 1):
        raise TrajoptError(f"mip_rel_gap must be a number in [0, 1); got {mip_rel_gap!r}")
    lt = None if longterm is None else lookup(LONGTERM_MILP, longterm, "longterm objective")
    if lt is not None:
        n_tangents = check_int("n_tangents", n_tangents, 2)
    options = check_solver_options(backend, solver_options)
    if time_limit is None:
        limit = DEFAULT_TIME_LIMIT_S if lt is None else LONGTERM_TIME_LIMIT_S
    else:
        limit = float(time_limit)
    deadline = t_start + limit

    def solve(prog: Any, stop: float = deadline, **kw: Any) -> BackendResult:
        # HiGHS straight from CVXPY's compiled programme where it gives CVXPY's result
        # (built once per problem; called under the formulation's lock, as is this)
        direct = None
        if backend.name == "HIGHS":
            from trajopt.solvers.highs_direct import direct_path  # loads highspy

            direct = direct_path(prog, backend)
        return solve_cvxpy(
            prog, backend, deadline=stop, verbose=verbose, solver_options=options,
            direct=direct, **kw,
        )  # fmt: skip

    sc, n = problem.scenario, problem.n_steps
    channel, objective = problem.channel, problem.objective_fn
    cache: dict[str, NDArray[np.float64]] = {}

    def rewards_of(nodes: NDArray[np.float64]) -> NDArray[np.float64]:
        cache["rates"] = channel.rates(nodes)
        return objective(cache["rates"])

    gp = GridProblem.build(sc, n, rewards_of, spacing=spacing)
    rates = cache["rates"]  # (G, K)
    grid = gp.grid
    side = SideConstraints.parse(
        grid,
        sc.n_ue,
        min_rate=min_rate,
        no_fly=no_fly,
        max_path_length=max_path_length,
        max_hover_steps=max_hover_steps,
    )
    spec = MIPSpec(
        min_rate_ues=tuple(k for k, _ in side.min_rate),
        path_length=side.max_path_length is not None,
        hover=side.max_hover_steps is not None,
        longterm=None if lt is None else lt.name,
        n_tangents=n_tangents if lt is not None else 0,
        n_ue=sc.n_ue if (lt is not None or side.min_rate) else 0,
    )
    grid_key = (grid.lo, grid.hi, grid.spacing, grid.max_step)
    stats: dict[str, Any] = {
        "solver": backend.name,
        "n_nodes": grid.n_nodes,
        "grid_spacing_m": grid.spacing,
        "time_limit_s": limit if math.isfinite(limit) else None,
    }

    def refuse(raw: str, reasons: list[str]) -> Solution:
        stats["infeasible_because"] = reasons
        return Solution(
            status=Status.INFEASIBLE,
            raw_status=raw,
            build_time=time.perf_counter() - t_start,
            message="infeasible: " + "; ".join(reasons),
            stats=stats,
        )

    arcs = arcs_for(grid_key, n, gp.start, gp.destination, side.no_fly)
    stats.update(
        n_arcs=arcs.n_arcs,
        n_arcs_unpruned=arcs.n_full,
        n_rows=int(arcs.incidence.shape[0]),
    )
    if not arcs.n_arcs:
        return refuse("no_path", [no_path_reason(grid, n, gp.start, gp.destination, side.no_fly)])
    # Requests infeasible on their face are refused before any solve (and before the
    # CVXPY problem is built): the closed forms are exact, and an LP or MIP can take
    # minutes to prove the same.
    reasons = _face_checks(grid, n, gp.start, gp.destination, side, rates, arcs, stats)
    if reasons:
        return refuse("presolve", reasons)
    hits = formulation_for.cache_info().hits
    form = formulation_for(grid_key, n, gp.start, gp.destination, side.no_fly, spec)
    assert form is not None  # the arc set has arcs
    stats["formulation_cached"] = formulation_for.cache_info().hits > hits

    # The DP's path: MIP start, and the per-step trajectory the long-term one is compared with.
    t_dp = time.perf_counter()
    dp_gp = gp
    if lt is not None and lt.per_step != problem.objective:
        dp_gp = GridProblem(grid, n, gp.start, gp.destination, OBJECTIVES[lt.per_step](rates))
    dp_sol = bellman(dp_gp) if (use_dp or lt is not None) else None
    dp_path = None if dp_sol is None else dp_sol.path
    # The DP's value function as potentials (a dual warm start) for a per-step objective.
    potentials = dp_sol.values if (use_dp and lt is None and dp_sol is not None) else None
    stats["dp_time_s"] = time.perf_counter() - t_dp
    broken: list[str] = []
    if dp_path is not None:
        broken = side.violations(dp_path, arcs, rates, grid)
    if not use_dp:
        stats["warm_start"] = "off"
    elif not backend.takes_mip_start:
        stats["warm_start"] = f"not passed: {backend.name} takes no MIP start through CVXPY"
    else:
        stats["warm_start"] = (
            f"not passed: the DP path violates {', '.join(broken)}"
            if broken
            else "DP path passed as MIP start"
        )
    stats["dp_potentials"] = potentials is not None
    offer_start = use_dp and backend.takes_mip_start and not broken
    # A feasible path to fall back on when the limit leaves the MIP without an incumbent.
    fallback = dp_path if (dp_path is not None and not broken) else None

    network = spec.network
    lp_infeasible = False
    # A cached formulation is shared: one solve at a time fills its parameters and reads
    # its variables (threads of one process, e.g. a study's workers).
    with form.lock:
        form.set_data(gp.rewards, rates, side, potentials)
        mip_start = form.start_values(dp_path, rates) if offer_start else None
        build_time = time.perf_counter() - t_start
        if relaxation:
            left = deadline - time.perf_counter()
            share = RELAXATION_SHARE * left if math.isfinite(left) else RELAXATION_CAP_S
            form.x_lp.value = None  # not a stale value of an earlier solve
            lp = solve(form.lp, time_limit=share, mip_rel_gap=None, network=network)
            stats.update(_stats_of("lp_relaxation", lp))
            frac = None
            if lp.status in (Status.OPTIMAL, Status.OPTIMAL_INACCURATE) and (
                form.x_lp.value is not None
            ):
                xv = form.x_lp.value
                frac = float(np.max(np.abs(xv - np.round(xv)))) if xv.size else 0.0
            else:
                stats["lp_relaxation_value"] = None
            stats["lp_relaxation_max_fractionality"] = frac
            stats["lp_relaxation_integral"] = None if frac is None else frac <= _INTEGRAL_TOL
            lp_infeasible = lp.status is Status.INFEASIBLE
            if not lp_infeasible and frac is None:
                stats["lp_relaxation_note"] = (
                    f"not solved within {share:.3g} s ({lp.raw_status}); went on to the MIP"
                )
        if lp_infeasible:
            res = BackendResult(Status.INFEASIBLE, "lp_relaxation_infeasible", None, 0.0)
        else:
            form.x.value = None
            res = solve(
                form.mip,
                mip_rel_gap=mip_rel_gap,
                mip_start=mip_start,
                network=network,
            )
        x_value = None if form.x.value is None else np.array(form.x.value)
    stats.update(
        mip_value=res.value,
        mip_gap=res.mip_gap,
        mip_gap_solver=res.mip_gap_solver,
        mip_dual_bound=res.mip_dual_bound,
        mip_node_count=res.mip_node_count,
        mip_time_s=res.solve_time,
        mip_start_passed=res.mip_start_passed,
    )
    waypoints = None
    status, message = res.status, res.message
    # USER_LIMIT is also a limit of the solver's own (solver_options): say which one.
    at_deadline = time.perf_counter() >= deadline - 0.05
    limit_text = f"the time limit ({limit:g} s)" if at_deadline else "a solver limit"
    path = None
    if status in SOLUTION_PRESENT:
        usable = x_value is not None and res.feasible is not False
        path = arcs.path_of(x_value) if usable else None
        if path is None and status is Status.USER_LIMIT and fallback is not None:
            path = fallback
            stats["incumbent"] = "dp"
            message = (
                f"stopped at {limit_text} before the MIP had a path: the DP path "
                "(which keeps the side constraints) is returned"
            )
        elif path is None and status is Status.USER_LIMIT:
            message = f"stopped at {limit_text} before finding a feasible path"
        elif path is None:
            status = Status.NUMERICAL_ERROR
            message = message or "the solver's arc values do not form one path"
        elif status is Status.USER_LIMIT:
            stats["incumbent"] = "mip"
            gap = "" if res.mip_gap is None else f", relative gap {res.mip_gap:.3g}"
            message = f"stopped at {limit_text}: the incumbent is returned{gap}"
    elif status is Status.INFEASIBLE:
        proof = "the LP relaxation" if lp_infeasible else "the MIP"
        stats["infeasible_proved_by"] = proof
        because: list[str] = []
        if diagnose and side.any:
            t_diag = time.perf_counter()
            because, stats["diagnosis"] = _diagnose(
                grid, n, gp.start, gp.destination, side, rates, sc.n_ue, solve, deadline
            )
            stats["diagnosis_time_s"] = time.perf_counter() - t_diag
        stats["infeasible_because"] = because
        message = f"infeasible (proved by {proof})" + (": " + "; ".join(because) if because else "")
    if path is not None:
        waypoints = grid.nodes[path]
        moves = np.diff(waypoints, axis=0)
        stats.update(
            path_length_m=float(np.hypot(moves[:, 0], moves[:, 1]).sum()),
            hover_steps=int(np.count_nonzero(np.all(moves == 0, axis=1))),
        )
        c = rates[path[:n]].mean(axis=0)
        if side.min_rate:
            stats["min_rate_achieved"] = {k: float(c[k]) for k, _ in side.min_rate}
        if lt is not None:
            exact = LONGTERM_OBJECTIVES[lt.name](c)
            c_dp = rates[dp_path[:n]].mean(axis=0)
            dp_exact = LONGTERM_OBJECTIVES[lt.name](c_dp)
            bound = res.mip_dual_bound  # None where the backend reports no bound
            value = res.value if stats.get("incumbent") != "dp" else None
            stats.update(
                longterm=lt.name,
                n_tangents=n_tangents,
                longterm_exact=exact,
                longterm_milp_value=value,
                longterm_upper_bound=bound,
                longterm_approx_gap=None if value is None else value - exact,
                longterm_certified_gap=None if bound is None else bound - exact,
                dp_per_step=lt.per_step,
                dp_longterm_exact=dp_exact,
                longterm_gain_over_dp=exact - dp_exact,
            )
    return Solution(
        status=status,
        waypoints=waypoints,
        raw_status=res.raw_status,
        iterations=res.iterations,
        build_time=build_time,
        solve_time=time.perf_counter() - t_start - build_time,
        message=message,
        stats=stats,
    )


# ---------------------------------------------------------------------------- checks
def _face_checks(
    grid: Grid,
    n: int,
    start: int,
    destination: int,
    side: SideConstraints,
    rates: NDArray[np.float64],
    arcs: ArcSet,
    stats: dict[str, Any],
) -> list[str]:
    """Reasons a request is infeasible on its face (exact closed forms; empty: none found).

    A QoS target above the UE's best time-averaged rate over the paths avoiding the
    no-fly nodes (:meth:`ArcSet.best_mean`, each UE on its own), and path-length and
    hover budgets no path keeps (:func:`budget_conflicts`). Fills
    ``stats["min_rate_best_achievable"]``.
    """
    out: list[str] = []
    if side.min_rate:
        ues = [k for k, _ in side.min_rate]
        best = arcs.best_mean(rates[:, ues])
        stats["min_rate_best_achievable"] = {k: float(b) for k, b in zip(ues, best, strict=True)}
        short = [
            (k, q, float(b))
            for (k, q), b in zip(side.min_rate, best, strict=True)
            if q > b * (1 + _QOS_RTOL) + 1e-9
        ]
        if short:
            free: dict[int, float] = {}
            if side.no_fly:  # would the targets be reachable without the no-fly nodes?
                whole = ArcSet.build(grid, n, start, destination)
                bad = [k for k, _, _ in short]
                free = dict(zip(bad, whole.best_mean(rates[:, bad]).tolist(), strict=True))
            avoid = " avoiding the no-fly nodes" if side.no_fly else ""
            parts = []
            for k, q, b in short[:_NAMED_UES]:
                text = f"UE {k} asks {q:g}, its best is {b:.4g}"
                if k in free and q <= free[k] * (1 + _QOS_RTOL) + 1e-9:
                    text += f" ({free[k]:.4g} without the no-fly nodes)"
                parts.append(text)
            more = len(short) - _NAMED_UES
            tail = f"; and {more} more UEs (stats['min_rate_best_achievable'])" if more > 0 else ""
            who = "UE's target is" if len(short) == 1 else f"{len(short)} UEs' targets are"
            out.append(
                f"min_rate: {who} above the best rate a path of {n} steps{avoid} gives "
                f"(bps/Hz): " + "; ".join(parts) + tail
            )
    if side.max_path_length is not None or side.max_hover_steps is not None:
        walks = WalkLengths.build(grid, n, start, destination, side.no_fly)
        free_walks = WalkLengths.build(grid, n, start, destination) if side.no_fly else None
        out += budget_conflicts(walks, side, free_walks)
    return out


def _diagnose(
    grid: Grid,
    n: int,
    start: int,
    destination: int,
    side: SideConstraints,
    rates: NDArray[np.float64],
    n_ue: int,
    solve: Callable[..., BackendResult],
    deadline: float,
) -> tuple[list[str], dict[str, str]]:
    """Which side-constraint families make an infeasible MIP infeasible.

    Re-solves for feasibility (the first incumbent ends the solve) with each family
    dropped in turn, then with each QoS UE's target alone, then, if
    no single family is to blame, with pairs dropped; every solve gets the time left
    before ``deadline`` or :data:`DIAGNOSIS_CAP_S` after the start of the diagnosis,
    whichever comes first. Without a QoS target the closed forms of
    :class:`WalkLengths` decide at once (the budgets and the no-fly nodes alone need no
    solver). Budgets are dropped through the parameters of the formulation built for
    ``side`` (no rebuild); a dropped ``no_fly`` uses the formulation of the whole grid.

    Returns
    -------
    reasons : list of str
        Sentences for ``stats["infeasible_because"]``.
    verdicts : dict
        ``{"without max_path_length": "feasible" | "infeasible" | "undecided", ...}``.
    """
    fams = side.families
    ues = [k for k, _ in side.min_rate]
    stop = min(deadline, time.perf_counter() + DIAGNOSIS_CAP_S)

    def solve_by_stop(prog: Any, **kw: Any) -> BackendResult:
        return solve(prog, stop=stop, **kw)

    walks = {
        True: WalkLengths.build(grid, n, start, destination, side.no_fly),
        False: WalkLengths.build(grid, n, start, destination),
    }
    spec = MIPSpec(
        min_rate_ues=tuple(ues),
        path_length=side.max_path_length is not None,
        hover=side.max_hover_steps is not None,
        n_ue=n_ue if ues else 0,
    )
    grid_key = (grid.lo, grid.hi, grid.spacing, grid.max_step)
    # Longer than any path of N moves: a void length budget.
    loose_length = n * grid.max_step * 2.0 + grid.spacing

    def feasible(drop: Collection[str], keep_ues: Collection[int] | None = None) -> bool | None:
        rest = set(fams) - set(drop)
        length = side.max_path_length if "max_path_length" in rest else None
        hover = side.max_hover_steps if "max_hover_steps" in rest else None
        if not walks["no_fly" in rest].feasible(length, hover):
            return False
        if "min_rate" not in rest or (keep_ues is not None and not keep_ues):
            return True
        no_fly = side.no_fly if "no_fly" in rest else ()
        if stop - time.perf_counter() < MIN_SOLVER_TIME_S:
            return None
        form: ArcMIP | None = formulation_for(grid_key, n, start, destination, no_fly, spec)
        if form is None:
            return False
        relaxed = side.relaxed(drop, loose_length=loose_length, loose_hover=n, keep_ues=keep_ues)
        # The objective only guides the search: each kept target's UE rate, relative to
        # the target. With none (a zero objective) HiGHS's root vertex is arbitrary and
        # its first incumbent takes ~30x longer at paper scale.
        kept = [(k, q) for k, q in relaxed.min_rate if q > 0]
        guide = sum((rates[:, k] / q for k, q in kept), np.zeros(grid.n_nodes))
        with form.lock:
            form.set_data(guide, rates, relaxed)
            # The relaxation first: its infeasibility is a proof, found in a fraction of
            # the time branch and bound takes to prove the same.
            lp = solve_by_stop(form.lp, mip_rel_gap=None)
            if lp.status is Status.INFEASIBLE:
                return False
            res = solve_by_stop(form.mip, mip_rel_gap=None, feasibility=True)
        if res.status is Status.INFEASIBLE:
            return False
        found = res.value is not None and res.feasible is not False
        if res.status in SOLUTION_PRESENT and found:
            return True
        return None

    words = {True: "feasible", False: "infeasible", None: "undecided"}
    verdicts: dict[str, str] = {}
    reasons: list[str] = []
    drop_one = {f: feasible({f}) for f in fams}
    verdicts.update({f"without {f}": words[v] for f, v in drop_one.items()})
    fixes = [f for f, v in drop_one.items() if v]
    stays = [f for f, v in drop_one.items() if v is False]
    open_ = [f for f, v in drop_one.items() if v is None]
    if fixes:
        text = "dropping " + " or ".join(fixes) + " makes it feasible"
        if stays:
            text += "; without " + " or ".join(stays) + " it stays infeasible"
        reasons.append(text)
    elif stays and len(fams) > 1:
        reasons.append("dropping any one of " + ", ".join(stays) + " leaves it infeasible")
    others = [f for f in fams if f != "min_rate"]
    with_others = " with " + " and ".join(others) if others else ""
    if "min_rate" in fams:
        q_of = dict(side.min_rate)
        if len(ues) == 1:
            alone = {ues[0]: False}  # the UE alone is the request itself
        elif side.max_path_length is None and side.max_hover_steps is None:
            # No budget: each UE's best path (the checks before solving) met its target.
            alone = dict.fromkeys(ues, True)
        else:
            alone = {}
            for k in ues:
                alone[k] = feasible((), keep_ues={k})
                verdicts[f"UE {k} alone"] = words[alone[k]]
        bad = [k for k, v in alone.items() if v is False]
        if bad:
            named = ", ".join(f"UE {k} ({q_of[k]:g} bps/Hz)" for k in bad[:_NAMED_UES])
            more = f" and {len(bad) - _NAMED_UES} more" if len(bad) > _NAMED_UES else ""
            if len(bad) == 1:
                text = f"the target of {named} is out of reach{with_others}"
                text += ", even alone" if len(ues) > 1 else ""
            else:
                text = f"the targets of {named}{more} are out of reach{with_others}, each alone"
            reasons.append(f"min_rate: {text}")
        elif all(v is True for v in alone.values()):
            reasons.append(
                f"min_rate: each UE's target is reachable alone{with_others}, "
                "but not all of them together"
            )
    if not fixes and len(fams) > 2:
        for pair in itertools.combinations(fams, 2):
            v = feasible(pair)
            verdicts[f"without {' and '.join(pair)}"] = words[v]
            if v:
                reasons.append(f"dropping {' and '.join(pair)} together makes it feasible")
    if open_ or "undecided" in verdicts.values():
        reasons.append("the diagnosis ran out of time before deciding every case")
    return reasons, verdicts
