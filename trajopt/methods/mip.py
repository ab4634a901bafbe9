"""The ``"mip"`` method: the arc formulation of the grid (:mod:`trajopt.formulations.mip`)
solved by a CVXPY MIP backend, started from the DP (its path under the side constraints as a
MIP start and as the incumbent of a Lagrangian elimination of arcs, the Bellman values of
the arc graph as node potentials; under QoS floors, the labelled DP's path) after the LP
relaxation, when asked.

The MIP honours every side constraint of the problem exactly on its grid, through their
grid forms (``docs/posing.md``): no-fly zones, QoS floors, path-length and energy budgets;
and the method's ``max_hover_steps``. ``min_rate=``, ``no_fly=`` and ``max_path_length=``
are thin aliases of :class:`~trajopt.problem.constraints.MinRate`,
:class:`~trajopt.problem.constraints.NoFly` and
:class:`~trajopt.problem.constraints.MaxPathLength` (:func:`pose_aliases`).

The pipeline runs against one deadline (``time_limit``, from the start of
:func:`run_mip`): closed-form checks that refuse an infeasible request before any
solve (a QoS target above the UE's best path, budgets no path keeps, no-fly zones
that cut the route), the LP relaxation (at most :data:`RELAXATION_SHARE` of the time
left; its infeasibility ends the solve), the MIP (the rest), and, when the MIP is
infeasible, a diagnosis that re-solves with each side constraint dropped in turn to
name the ones responsible (:mod:`trajopt.methods.mip_diagnosis`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import TrajoptError, lookup
from trajopt.formulations.grid import GridProblem
from trajopt.formulations.mip import (
    CAPACITY_MILP,
    LONGTERM_MILP,
    ArcMIP,
    CapacityMILP,
    LongtermMILP,
    MIPSide,
    MIPSpec,
    arcs_for,
    formulation_for,
)
from trajopt.formulations.mip_feasibility import no_path_reason
from trajopt.methods.mip_diagnosis import Request, diagnose, face_checks
from trajopt.methods.mip_start import DPStart, dp_start, eliminate
from trajopt.methods.steps import Clock, check_bool, check_int
from trajopt.model.scenario import Scenario
from trajopt.problem.constraints import Constraint, MaxPathLength, MinRate, NoFly
from trajopt.problem.objectives import LONGTERM_OBJECTIVES, get_objective
from trajopt.problem.problem import Problem
from trajopt.result import Solution
from trajopt.solvers.cvxpy_backend import (
    BackendResult,
    MIPSolver,
    check_solver_options,
    get_mip_solver,
    solve_cvxpy,
)
from trajopt.status import SOLUTION_PRESENT, Status

__all__ = ["NO_FLY_POINT_RADIUS_M", "pose_aliases", "run_mip"]

#: A relaxation whose variables are all within this of 0 or 1 is called integral.
_INTEGRAL_TOL = 1e-6

#: Default wall-time limit [s] of a solve with a per-step objective. The paper-scale
#: problems, side constraints included, finish in seconds; the limit only bounds a
#: hard (or hung) one, which then returns its incumbent with ``Status.USER_LIMIT``.
DEFAULT_TIME_LIMIT_S = 300.0
#: Default wall-time limit [s] with an objective of the capacities (``longterm``,
#: ``maxmin``): at paper scale the long-term MILP needs about 7 minutes to close the gap,
#: and the max-min one leaves a gap of ~14 % after 2 minutes; the incumbent of 2 minutes is
#: returned instead, with its gap (``stats["mip_gap"]``, ``stats["longterm_certified_gap"]``).
LONGTERM_TIME_LIMIT_S = 120.0
#: Share of the time left that the LP relaxation may take (it is a report; a stalled
#: relaxation must not starve the MIP).
RELAXATION_SHARE = 0.2
#: Cap [s] on the LP relaxation when the solve has no time limit.
RELAXATION_CAP_S = 30.0
#: Radius [m] of the no-fly disc each point of the ``no_fly=`` option stands for: the grid
#: node at the point is removed, and every move through it; no move of a grid of spacing
#: ``h`` and longest move ``l`` passes closer than ``h^2 / l`` (7 cm at 1 m spacing on the
#: paper's speed) without passing through it.
NO_FLY_POINT_RADIUS_M = 1e-3
#: The options that alias constraint objects.
ALIASES: tuple[str, ...] = ("min_rate", "no_fly", "max_path_length")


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
    """Mixed-integer programme on the DP's grid (CVXPY), exact under the problem's side
    constraints (``problem.constraints``) and objective.

    With a per-step objective (any additive one, energy penalty included) and the side
    constraints the DP holds, it returns the DP's optimum (the same value; on ties
    possibly another path); it also holds QoS floors (:class:`MinRate`) and max-min
    fairness (``objective="maxmin"``), which the DP cannot.

    Parameters
    ----------
    solver
        A key of :data:`trajopt.solvers.cvxpy_backend.MIP_SOLVERS` (``"HIGHS"``).
    warm_start : {"dp", None}
        ``"dp"`` (default): pass the DP's path (under the zones, budgets and energy
        penalty; when it breaks a QoS floor, the labelled DP's under every constraint,
        :mod:`trajopt.solvers.dp_labels`) as a MIP start when it keeps every side
        constraint and the solver takes one (HiGHS does; see ``stats["warm_start"]``),
        eliminate the arcs no path better than it can use (``stats["arcs_eliminated"]``;
        when the labelled DP proved its path optimal, every arc off its optimal paths),
        and, for a per-step objective,
        pass the rewards as reduced costs against the Bellman values of the arc graph
        (an exact reformulation, see :meth:`ArcMIP.set_data`; ``stats["dp_potentials"]``).
    time_limit : float [s], optional
        Wall-time limit of the whole call, counted from its start: the checks, the LP
        relaxation, the MIP and the diagnosis share it (each solver call gets what is
        left). None (default): :data:`DEFAULT_TIME_LIMIT_S` (300 s), or
        :data:`LONGTERM_TIME_LIMIT_S` (120 s) with ``longterm`` or ``maxmin``; ``math.inf``: no
        limit. At the limit the MIP's incumbent (else the DP path, when it keeps the
        side constraints) is returned with ``Status.USER_LIMIT`` and a message.
    min_rate : {ue_index: bps_per_hz}, optional
        Alias of ``MinRate([q, ...], users=[ue, ...])``: a minimum time-averaged rate
        ``c_k = (1/N) sum_{i<N} R_k(r_i)`` of chosen UEs.
    no_fly : list of [x, y] [m], optional
        Alias of one ``NoFly(center=(x, y), radius=NO_FLY_POINT_RADIUS_M)`` per point of
        the flight square (a 1 mm disc): no waypoint at the grid node there, and no move
        through the point.
    max_path_length : float [m], optional
        Alias of ``MaxPathLength(max_path_length)``: a budget on the length flown.
    max_hover_steps : int, optional
        Budget on the number of steps with ``r_{i+1} = r_i`` (a resource each hover
        spends one of; named ``max_hover_steps = H`` in messages).
    longterm : str, optional
        Maximise a long-term objective of the per-UE capacities instead of the
        per-step one (a key of :data:`LONGTERM_MILP`: ``"pf_longterm"``, i.e.
        ``sum_k log10 c_k``) through ``n_tangents`` tangents. The result's
        ``objective`` stays the per-step ``J`` of ``problem.objective``; the exact
        long-term value is ``evaluation.longterm[longterm]`` and ``stats`` holds the
        approximation gap and the DP comparison. (Not a registered objective: the MILP
        is an outer approximation, its path optimal within the certified gap only.)
    n_tangents : int
        Tangents of ``log10`` per UE (``longterm`` only), >= 2.
    relaxation
        Also solve the LP relaxation (of the arcs left after the elimination) and report
        its value and integrality. It gets at most :data:`RELAXATION_SHARE` of the time
        left (:data:`RELAXATION_CAP_S` without a limit); stopped or stalled, the solve
        goes on to the MIP; infeasible, it proves the MIP infeasible and the MIP is not
        solved.
    mip_rel_gap
        Relative gap at which branch and bound stops (tight by default, so that
        the MIP matches the DP to 1e-7).
    spacing : float [m], optional
        Grid spacing, as for the DP (default ``scenario.grid_spacing``).
    diagnose
        When the MIP is infeasible, re-solve (within the time left, and at most
        :data:`~trajopt.methods.mip_diagnosis.DIAGNOSIS_CAP_S`) with each side
        constraint dropped, and each QoS UE's target alone, to say which are
        responsible (:func:`~trajopt.methods.mip_diagnosis.diagnose`).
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
        ``"no_path"`` when the zones leave no path) or the LP relaxation is infeasible
        (``"lp_relaxation_infeasible"``). An infeasible result's ``message`` and
        ``stats["infeasible_because"]`` (a list of sentences) name the side
        constraints responsible by their labels; ``stats["diagnosis"]`` maps each
        re-solve (``"without max_path_length(metres=1600)"``, ``"UE 3 alone"``) to
        ``"feasible"``, ``"infeasible"`` or ``"undecided"``. ``stats`` also holds:
        ``time_limit_s`` (None: no limit); ``n_arcs`` / ``n_arcs_unpruned`` / ``n_rows``
        (size), ``arcs_eliminated`` and ``lagrangian_bound`` (the elimination),
        ``labels_status`` / ``_made`` / ``_rows`` (the labelled DP, when it ran),
        ``formulation_cached``, ``warm_start`` (what was done with the DP's path, in
        words) and ``mip_start_passed``; ``mip_value``, ``mip_gap``, ``mip_dual_bound``,
        ``mip_node_count``, ``mip_time_s``; ``lp_relaxation_value`` / ``_status`` /
        ``_time_s`` / ``_integral`` / ``_max_fractionality``; ``path_length_m``,
        ``hover_steps``, ``resources_spent`` (each budget's resource), ``min_rate_achieved``,
        ``min_rate_best_achievable`` (each QoS UE's best rate over the paths avoiding the
        zones); with ``longterm``: ``longterm_exact`` (the returned path, evaluated exactly),
        ``longterm_milp_value`` and ``longterm_upper_bound`` (the MILP's value and dual
        bound: upper bounds on the true optimum), ``longterm_approx_gap`` (MILP value minus
        exact value), ``longterm_certified_gap`` (upper bound minus exact value: the true
        optimum is at most this far above the path returned), ``dp_longterm_exact`` (the
        per-step DP's path on the long-term objective) and ``longterm_gain_over_dp``.
    """
    clock = Clock()
    opts = _check(
        solver=solver, warm_start=warm_start, time_limit=time_limit, longterm=longterm,
        n_tangents=n_tangents, relaxation=relaxation, mip_rel_gap=mip_rel_gap,
        diagnose=diagnose, verbose=verbose, solver_options=solver_options,
        of_capacity=not problem.objective_fn.additive,
    )  # fmt: skip
    if problem.scenario.altitude is not None:  # the arc MIP over the grid x levels
        from trajopt.methods.mip_altitude import refuse_options, run_mip_altitude

        refuse_options(
            {"min_rate": min_rate, "no_fly": no_fly, "longterm": longterm,
             "max_path_length": max_path_length, "max_hover_steps": max_hover_steps}
        )  # fmt: skip
        solve = _Solve(opts, deadline=clock.t_start + opts.limit)
        return run_mip_altitude(problem, opts, solve, clock, spacing)
    problem, _ = pose_aliases(
        problem, {"min_rate": min_rate, "no_fly": no_fly, "max_path_length": max_path_length}
    )
    solve = _Solve(opts, deadline=clock.t_start + opts.limit)
    req = _request(problem, opts, spacing, max_hover_steps)
    stats = _head_stats(req, opts)
    refused = _refusal(req, stats)
    if refused is not None:
        clock.built()
        return clock.solution(**refused)
    dp = dp_start(req, opts.use_dp, opts.backend.takes_mip_start, opts.backend.name, stats)
    form = _formulation(req, eliminate(req, dp, stats), stats)
    res, x_value, lp_infeasible = _solve(form, req, opts, dp, solve, clock, stats)
    status, message, path = _verdict(res, x_value, lp_infeasible, form, req, opts, dp, solve,
                                     stats)  # fmt: skip
    waypoints = None
    if path is not None:
        waypoints = req.grid.nodes[path]
        _path_stats(req, path, waypoints, res, opts, dp, stats)
    return clock.solution(
        status=status,
        waypoints=waypoints,
        raw_status=res.raw_status,
        iterations=res.iterations,
        message=message,
        stats=stats,
    )


# ---------------------------------------------------------------------------- aliases
def pose_aliases(problem: Problem, options: Mapping[str, Any]) -> tuple[Problem, dict[str, Any]]:
    """``problem`` with the constraints the alias options stand for, and the other options.

    ``min_rate={k: q, ...}`` is ``MinRate([q, ...], users=[k, ...])`` (keys may be JSON
    strings of UE indices); ``no_fly=[(x, y), ...]`` is one
    ``NoFly(center=(x, y), radius=NO_FLY_POINT_RADIUS_M)`` per point;
    ``max_path_length=L`` is ``MaxPathLength(L)``. Bad values raise
    :class:`TrajoptError` naming the option. :func:`trajopt.solve` calls this before it
    checks the problem, so that the result judges them as constraints.
    """
    rest = {k: v for k, v in options.items() if k not in ALIASES}
    extra = _alias_constraints(problem.scenario, **{k: options.get(k) for k in ALIASES})
    if not extra:
        return problem, rest
    posed = Problem(problem.scenario, problem.T, problem.objective_fn,
                    (*problem.constraints, *extra))  # fmt: skip
    return posed, rest


def _alias_constraints(
    sc: Scenario, *, min_rate: Any, no_fly: Any, max_path_length: Any
) -> list[Constraint]:
    """The constraint objects of the alias options (bad input: :class:`TrajoptError`)."""
    out: list[Constraint] = []
    if min_rate is not None:
        floors = _min_rate_pairs(sc.n_ue, min_rate)
        if floors:
            out.append(MinRate([q for _, q in floors], users=[k for k, _ in floors]))
    if no_fly is not None:
        out += [NoFly(center=xy, radius=NO_FLY_POINT_RADIUS_M) for xy in _no_fly_points(sc, no_fly)]
    if max_path_length is not None:
        ok = not isinstance(max_path_length, bool) and isinstance(
            max_path_length, int | float | np.number
        )
        if not (ok and math.isfinite(max_path_length) and max_path_length > 0):
            raise TrajoptError(
                f"max_path_length must be a finite length > 0 m; got {max_path_length!r}"
            )
        out.append(MaxPathLength(float(max_path_length)))
    return out


def _no_fly_points(sc: Scenario, no_fly: Any) -> list[tuple[float, float]]:
    """``no_fly``'s points, each a pair of numbers in the flight square (bad input:
    :class:`TrajoptError` naming the point)."""
    if isinstance(no_fly, str | bytes) or not isinstance(no_fly, Sequence | np.ndarray):
        raise TrajoptError("no_fly must be a list of [x, y] points (metres)")
    lo, hi = sc.flight_square
    out = []
    for i, pt in enumerate(no_fly):
        if np.shape(pt) != (2,):
            raise TrajoptError(f"no_fly[{i}] must be one [x, y] pair (metres); got {pt!r}")
        try:
            xy = np.asarray(pt, dtype=float)
        except (TypeError, ValueError):
            raise TrajoptError(f"no_fly[{i}] must be numbers (metres); got {pt!r}") from None
        if not np.all(np.isfinite(xy) & (xy >= lo) & (xy <= hi)):
            raise TrajoptError(
                f"no_fly[{i}] must be a point of the flight square [{lo:g}, {hi:g}]^2 m; got {pt!r}"
            )
        out.append((float(xy[0]), float(xy[1])))
    return out


def _min_rate_pairs(n_ue: int, min_rate: Any) -> list[tuple[int, float]]:
    """``min_rate``'s ``(ue, q)`` pairs, sorted by UE (bad input: :class:`TrajoptError`)."""
    if not isinstance(min_rate, Mapping):
        raise TrajoptError(
            f"min_rate must be a mapping {{ue_index: bps_per_hz}}; got {type(min_rate).__name__}"
        )
    pairs: dict[int, float] = {}
    for key, q in min_rate.items():
        # JSON objects (a scenario file, ``--set``) can only have string keys.
        k = int(key) if isinstance(key, str) and key.strip().isdigit() else key
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or not (0 <= k < n_ue):
            raise TrajoptError(f"min_rate keys must be UE indices in [0, {n_ue - 1}]; got {key!r}")
        if isinstance(q, bool) or not isinstance(q, int | float | np.number):
            raise TrajoptError(f"min_rate[{k}] must be a number of bps/Hz; got {q!r}")
        if not (math.isfinite(q) and q >= 0):
            raise TrajoptError(f"min_rate[{k}] must be a finite rate >= 0 bps/Hz; got {q!r}")
        pairs[int(k)] = float(q)
    return sorted(pairs.items())


# ---------------------------------------------------------------------------- options
@dataclass(frozen=True)
class _Options:
    """The options of one :func:`run_mip` call, checked; ``limit`` [s] the time limit
    (``math.inf``: none), ``lt`` the long-term objective (None: per step)."""

    backend: MIPSolver
    use_dp: bool
    limit: float
    lt: LongtermMILP | None
    n_tangents: int
    relaxation: bool
    mip_rel_gap: float
    diagnose: bool
    verbose: bool
    solver_options: dict[str, Any]


def _check(
    *, solver: str, warm_start: Any, time_limit: Any, longterm: str | None, n_tangents: Any,
    relaxation: Any, mip_rel_gap: Any, diagnose: Any, verbose: Any, solver_options: Any,
    of_capacity: bool,
) -> _Options:  # fmt: skip
    """Check :func:`run_mip`'s options (bad input: :class:`TrajoptError`) before anything
    is built; the default time limit is the objective's (``of_capacity``: the problem's
    objective is one of the capacities)."""
    backend = get_mip_solver(solver)
    if warm_start not in ("dp", None):
        raise TrajoptError(f"warm_start must be 'dp' or None; got {warm_start!r}")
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
        limit = DEFAULT_TIME_LIMIT_S if (lt is None and not of_capacity) else LONGTERM_TIME_LIMIT_S
    else:
        limit = float(time_limit)
    return _Options(
        backend, warm_start == "dp", limit, lt, n_tangents, relaxation, mip_rel_gap, diagnose,
        verbose, options,
    )  # fmt: skip


@dataclass(frozen=True)
class _Solve:
    """The run's solver call: a CVXPY programme solved by the run's backend, with its
    options and log, by ``stop`` (default: the run's ``deadline``)."""

    opts: _Options
    deadline: float

    def __call__(self, prog: Any, stop: float | None = None, **kw: Any) -> BackendResult:
        """Solve ``prog`` (``kw``: :func:`solve_cvxpy`'s); HiGHS straight from CVXPY's
        compiled programme where it gives CVXPY's result (built once per problem; called
        under the formulation's lock, as is this)."""
        backend = self.opts.backend
        direct = None
        if backend.name == "HIGHS":
            from trajopt.solvers.highs_direct import direct_path  # loads highspy

            direct = direct_path(prog, backend)
        return solve_cvxpy(
            prog, backend, deadline=self.deadline if stop is None else stop,
            verbose=self.opts.verbose, solver_options=self.opts.solver_options, direct=direct,
            **kw,
        )  # fmt: skip


# ---------------------------------------------------------------------------- the request
def _capacity(problem: Problem, opts: _Options) -> CapacityMILP | None:
    """The capacity objective the MILP maximises: ``longterm``'s, the problem's (``maxmin``),
    or None (the per-step objective)."""
    obj = problem.objective_fn
    if obj.additive:
        return opts.lt
    if opts.lt is not None:
        raise TrajoptError(
            f"longterm replaces a per-step objective; the problem's {obj.name!r} is already "
            "one of the capacities"
        )
    return lookup(CAPACITY_MILP, obj.name, "objective of the capacities")


def _request(
    problem: Problem, opts: _Options, spacing: float | None, max_hover_steps: Any
) -> Request:
    """The grid (its rewards and the rates at its nodes, computed once), the side
    constraints' grid forms on it (bad input: :class:`TrajoptError`), and the arcs of the
    paths they leave."""
    sc, n = problem.scenario, problem.n_steps
    channel, cap = problem.channel, _capacity(problem, opts)
    per_step = problem.objective_fn if cap is None else get_objective(cap.per_step)
    cache: dict[str, NDArray[np.float64]] = {}

    def rewards_of(nodes: NDArray[np.float64]) -> NDArray[np.float64]:
        cache["rates"] = channel.rates(nodes)
        return per_step(cache["rates"])

    if max_hover_steps is not None:
        max_hover_steps = check_int("max_hover_steps", max_hover_steps, 0)
    gp = GridProblem.build(sc, n, rewards_of, spacing=spacing)
    side = MIPSide.of(problem, gp.grid, max_hover_steps)
    spec = MIPSpec.of(side, sc.n_ue, None if cap is None else cap.name, opts.n_tangents)
    arcs = arcs_for(gp.grid.key, n, gp.start, gp.destination, side.cut)
    return Request(gp, cache["rates"], sc.n_ue, side, arcs, spec)


def _head_stats(req: Request, opts: _Options) -> dict[str, Any]:
    """The first ``stats`` of a run: the solver, the grid, the time limit, the size."""
    return {
        "solver": opts.backend.name,
        "n_nodes": req.grid.n_nodes,
        "grid_spacing_m": req.grid.spacing,
        "time_limit_s": opts.limit if math.isfinite(opts.limit) else None,
        "n_arcs": req.arcs.n_arcs,
        "n_arcs_unpruned": req.arcs.n_full,
        "n_rows": int(req.arcs.incidence.shape[0]),
    }


def _refusal(req: Request, stats: dict[str, Any]) -> dict[str, Any] | None:
    """The :class:`Solution`'s fields of a request refused before any solve (no path is
    left, or a check finds it infeasible on its face), else None."""
    gp, side = req.gp, req.side
    if not req.arcs.n_arcs:
        raw = "no_path"
        reasons = [no_path_reason(req.grid, req.n, gp.start, gp.destination, side.cut)]
    else:
        # Requests infeasible on their face are refused before any solve (and before the
        # CVXPY problem is built): the closed forms are exact, and an LP or MIP can take
        # minutes to prove the same.
        raw, reasons = "presolve", face_checks(req, stats)
        if not reasons:
            return None
    stats["infeasible_because"] = reasons
    return dict(status=Status.INFEASIBLE, raw_status=raw,
                message="infeasible: " + "; ".join(reasons), stats=stats)  # fmt: skip


def _formulation(req: Request, keep: bytes | None, stats: dict[str, Any]) -> ArcMIP:
    """The request's formulation on the arcs ``keep`` (``stats["formulation_cached"]``:
    built by an earlier call)."""
    hits = formulation_for.cache_info().hits
    form = req.formulation(keep=keep)
    assert form is not None  # the arc set has arcs, and the elimination keeps a path
    stats["formulation_cached"] = formulation_for.cache_info().hits > hits
    return form


# ---------------------------------------------------------------------------- the solves
def _solve(
    form: ArcMIP, req: Request, opts: _Options, dp: DPStart, solve: _Solve, clock: Clock,
    stats: dict[str, Any],
) -> tuple[BackendResult, NDArray[np.float64] | None, bool]:  # fmt: skip
    """The LP relaxation (when asked) and the MIP: the MIP's result, its arc values, and
    whether the relaxation proved it infeasible (the MIP is then not solved). Everything
    before is the build."""
    network = req.spec.network
    lp_infeasible = False
    # A cached formulation is shared: one solve at a time fills its parameters and reads
    # its variables (threads of one process, e.g. a study's workers).
    with form.lock:
        form.set_data(req.gp.rewards, req.rates, req.side, potentials=dp.potentials)
        mip_start = form.start_values(dp.path, req.rates) if dp.offer else None
        clock.built()
        if opts.relaxation:
            lp_infeasible = _relaxation(form, solve, network, stats)
        if lp_infeasible:
            res = BackendResult(Status.INFEASIBLE, "lp_relaxation_infeasible", None, 0.0)
        else:
            form.x.value = None
            res = solve(form.mip, mip_rel_gap=opts.mip_rel_gap, mip_start=mip_start,
                        network=network)  # fmt: skip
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
    return res, x_value, lp_infeasible


def _relaxation(form: ArcMIP, solve: _Solve, network: bool, stats: dict[str, Any]) -> bool:
    """Solve the LP relaxation within :data:`RELAXATION_SHARE` of the time left (under the
    formulation's lock) and report it in ``stats``; whether it is infeasible."""
    left = solve.deadline - time.perf_counter()
    share = RELAXATION_SHARE * left if math.isfinite(left) else RELAXATION_CAP_S
    form.x_lp.value = None  # not a stale value of an earlier solve
    lp = solve(form.lp, time_limit=share, mip_rel_gap=None, network=network)
    stats.update(_stats_of("lp_relaxation", lp))
    frac = None
    if lp.status in (Status.OPTIMAL, Status.OPTIMAL_INACCURATE) and form.x_lp.value is not None:
        xv = form.x_lp.value
        frac = float(np.max(np.abs(xv - np.round(xv)))) if xv.size else 0.0
    else:
        stats["lp_relaxation_value"] = None
    stats["lp_relaxation_max_fractionality"] = frac
    stats["lp_relaxation_integral"] = None if frac is None else frac <= _INTEGRAL_TOL
    infeasible = lp.status is Status.INFEASIBLE
    if not infeasible and frac is None:
        stats["lp_relaxation_note"] = (
            f"not solved within {share:.3g} s ({lp.raw_status}); went on to the MIP"
        )
    return infeasible


# ---------------------------------------------------------------------------- the verdict
def _verdict(
    res: BackendResult, x_value: NDArray[np.float64] | None, lp_infeasible: bool,
    form: ArcMIP, req: Request, opts: _Options, dp: DPStart, solve: _Solve,
    stats: dict[str, Any],
) -> tuple[Status, str, NDArray[np.intp] | None]:  # fmt: skip
    """``(status, message, path)`` of the MIP's result; an infeasible one diagnosed."""
    if res.status in SOLUTION_PRESENT:
        path = form.arcs.path_of(x_value) if x_value is not None else None
        return _path_verdict(res, path, x_value is not None, opts, dp, solve.deadline, stats)
    if res.status is Status.INFEASIBLE:
        return res.status, _infeasible_message(lp_infeasible, req, opts, solve, stats), None
    return res.status, res.message, None


def _path_verdict(
    res: BackendResult, path: NDArray[np.intp] | None, valued: bool, opts: _Options,
    dp: DPStart, deadline: float, stats: dict[str, Any],
) -> tuple[Status, str, NDArray[np.intp] | None]:  # fmt: skip
    """The path of a result with a solution: the MIP's (``path``, from arc values when
    ``valued``; its incumbent at a limit), else the DP's at a limit when it keeps the side
    constraints, else none."""
    status, message = res.status, res.message
    # USER_LIMIT is also a limit of the solver's own (solver_options): say which one.
    at_deadline = time.perf_counter() >= deadline - 0.05
    limit_text = f"the time limit ({opts.limit:g} s)" if at_deadline else "a solver limit"
    path = path if (valued and res.feasible is not False) else None
    if path is None and status is Status.USER_LIMIT and dp.fallback is not None:
        path = dp.fallback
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
    return status, message, path


def _infeasible_message(
    lp_infeasible: bool, req: Request, opts: _Options, solve: _Solve, stats: dict[str, Any]
) -> str:
    """The message of an infeasible MIP: what proved it, and the diagnosis' reasons (also
    ``stats["infeasible_because"]``)."""
    proof = "the LP relaxation" if lp_infeasible else "the MIP"
    stats["infeasible_proved_by"] = proof
    because: list[str] = []
    if opts.diagnose and req.side.any:
        t_diag = time.perf_counter()
        because, stats["diagnosis"] = diagnose(req, solve, solve.deadline)
        stats["diagnosis_time_s"] = time.perf_counter() - t_diag
    stats["infeasible_because"] = because
    return f"infeasible (proved by {proof})" + (": " + "; ".join(because) if because else "")


def _path_stats(
    req: Request, path: NDArray[np.intp], waypoints: NDArray[np.float64],
    res: BackendResult, opts: _Options, dp: DPStart, stats: dict[str, Any],
) -> None:  # fmt: skip
    """What the returned path flies and gives: its length, hover steps, what it spends of
    each budget, its QoS rates and, with a long-term objective, its exact value, gaps and
    the DP's."""
    moves = np.diff(waypoints, axis=0)
    stats.update(
        path_length_m=float(np.hypot(moves[:, 0], moves[:, 1]).sum()),
        hover_steps=int(np.count_nonzero(np.all(moves == 0, axis=1))),
    )
    x = req.arcs.indicator(path)
    if req.side.resources and x is not None:
        action = req.arcs.action[x > 0.5]
        stats["resources_spent"] = {
            r.label: float(r.cost[action].sum()) for r in req.side.resources
        }
    c = req.rates[path[: req.n]].mean(axis=0)
    if req.side.floors:
        stats["min_rate_achieved"] = {int(k): float(c[k]) for k in req.side.floor_ues}
    lt = opts.lt
    if lt is None:
        return
    assert dp.path is not None  # the DP runs for the comparison
    _longterm_stats(req, c, dp.path, lt.name, res, opts, stats)


def _longterm_stats(
    req: Request, c: NDArray[np.float64], dp_path: NDArray[np.intp], name: str,
    res: BackendResult, opts: _Options, stats: dict[str, Any],
) -> None:  # fmt: skip
    """The long-term objective of the path (capacities ``c``) and of the DP's, and the
    MILP's gaps."""
    exact = LONGTERM_OBJECTIVES[name](c)
    dp_exact = LONGTERM_OBJECTIVES[name](req.rates[dp_path[: req.n]].mean(axis=0))
    bound = res.mip_dual_bound  # None where the backend reports no bound
    value = res.value if stats.get("incumbent") != "dp" else None
    stats.update(
        longterm=name,
        n_tangents=opts.n_tangents,
        longterm_exact=exact,
        longterm_milp_value=value,
        longterm_upper_bound=bound,
        longterm_approx_gap=None if value is None else value - exact,
        longterm_certified_gap=None if bound is None else bound - exact,
        dp_per_step=LONGTERM_MILP[name].per_step,
        dp_longterm_exact=dp_exact,
        longterm_gain_over_dp=exact - dp_exact,
    )
