"""Mixed-integer backends reached through CVXPY: a small interface and a registry.

A :class:`MIPSolver` says how to hand a built ``cvxpy.Problem`` to one solver:
what to pass as ``solver=``, how to express a time limit and a relative MIP gap
in that solver's options, whether it takes a MIP start, and how to read the MIP
gap, the dual bound and the node count back from ``problem.solver_stats``.
:data:`MIP_SOLVERS` holds the ones installed here (``cp.installed_solvers()``);
HiGHS ships with CVXPY and is the default.

MIP starts in CVXPY 1.9
-----------------------
CVXPY only warm-starts HiGHS from the *previous solve of the same problem object*
(its ``solver_cache``); a value assigned to ``Variable.value`` is not passed on
(cvxpy issues #849 and #2510; pull request #3490, adding it for HiGHS, is still
open). HiGHS itself takes a start through ``Highs.setSolution`` and uses it as
the first incumbent ("MIP start solution is feasible" in its log). So for HiGHS
this module uses a subclass of CVXPY's own HiGHS interface, named
``HIGHS_MIPSTART`` (CVXPY refuses custom solvers under an official name), that
maps a ``{Variable: value}`` start onto the solver's columns through the
compiled problem's ``var_id_to_col`` and hands it over through that same cache
before ``run()``. Everything else (compilation, status map, inversion) is
CVXPY's HiGHS interface unchanged. SciPy's ``milp``, SCIP, GLPK_MI and CBC take
no start through CVXPY 1.9 (their interfaces ignore ``warm_start``): with them a
start is silently unused, and :attr:`MIPSolver.takes_mip_start` says so.

Time limits and logs
--------------------
:func:`solve_cvxpy` takes an absolute ``deadline`` besides a ``time_limit``: the solver
is given what is left of it. For HiGHS the remaining time is measured inside
``solve_via_data``, after CVXPY's compilation, so that a first (slow) compilation
does not push the solve past the deadline. ``verbose=True`` turns the solver's own
log on (HiGHS: ``log_to_console``, without CVXPY's compilation log; the copyright
banner is then not silenced either) and ``solver_options`` are passed on to the
solver, over trajopt's own settings.

Direct path
-----------
``solve_cvxpy(direct=...)`` takes a hook that gives the same result without CVXPY's
per-solve work (:func:`trajopt.solvers.highs_direct.direct_path`, which the MIP method
passes for HiGHS); the hook declines (None) options it cannot pass as CVXPY would.
"""

from __future__ import annotations

import math
import os
import sys
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import cvxpy as cp
import numpy as np
from cvxpy import settings as cps
from cvxpy.reductions.solvers.conic_solvers.highs_conif import HIGHS as _CvxpyHighs
from numpy.typing import ArrayLike

from trajopt.errors import TrajoptError, UnknownNameError
from trajopt.status import Status, from_raw
from trajopt.util.caches import cached
from trajopt.util.limits import C_INT_MAX, Range, max_workers

#: CVXPY's ``problem.status`` strings (every CVXPY solver reports through these).
STATUS_MAP: dict[str, Status] = {
    "optimal": Status.OPTIMAL,
    "optimal_inaccurate": Status.OPTIMAL_INACCURATE,
    "user_limit": Status.USER_LIMIT,
    "infeasible": Status.INFEASIBLE,
    "infeasible_inaccurate": Status.INFEASIBLE,
    "unbounded": Status.UNBOUNDED,
    "unbounded_inaccurate": Status.UNBOUNDED,
    "infeasible_or_unbounded": Status.INFEASIBLE,
    "solver_error": Status.SOLVER_ERROR,
}

__all__ = [
    "KNOWN_MIP_SOLVERS",
    "MIP_SOLVERS",
    "STATUS_MAP",
    "BackendResult",
    "MIPSolver",
    "check_solver_options",
    "get_mip_solver",
    "solve_cvxpy",
]

#: Shortest time [s] handed to a solver: a smaller (or negative) remainder of a deadline
#: is not a solve worth starting (HiGHS refuses a time limit <= 0).
MIN_SOLVER_TIME_S = 1e-3


class HighsMipStart(_CvxpyHighs):
    """CVXPY's HiGHS interface plus a MIP start taken from the solve options.

    ``problem.solve(solver=HighsMipStart(), mip_start={x: x0, ...})`` passes
    ``x0`` (any shape, flattened in CVXPY's column-major order) to
    ``Highs.setSolution`` before ``Highs.run()``. Variables not named in the
    start get 0. Without ``mip_start`` it behaves as CVXPY's HiGHS with no warm
    start at all (not even from the previous solve, so repeated solves of a
    cached problem are independent). A ``deadline`` option (``time.perf_counter()``
    seconds) sets HiGHS's ``time_limit`` to what is left of it when HiGHS is called,
    i.e. after CVXPY compiled the problem.
    """

    def name(self) -> str:
        return "HIGHS_MIPSTART"

    def solve_via_data(
        self,
        data: dict[str, Any],
        warm_start: bool,
        verbose: bool,
        solver_opts: dict[str, Any],
        solver_cache: dict[str, Any] | None = None,
    ) -> dict[str, Any]:
        import highspy

        if not (verbose or solver_opts.get("log_to_console")):
            _silence_highs_banner()  # a log asked for begins with the banner: keep it
        start: Mapping[cp.Variable, ArrayLike] | None = solver_opts.pop("mip_start", None)
        deadline: float | None = solver_opts.pop("deadline", None)
        if deadline is not None:
            left = deadline - time.perf_counter()
            solver_opts["time_limit"] = min(
                float(solver_opts.get("time_limit", math.inf)), max(left, MIN_SOLVER_TIME_S)
            )
        cache: dict[str, Any] = {} if solver_cache is None else solver_cache
        cache.pop(self.name(), None)
        if start:
            prog = data[cps.PARAM_PROB]
            vec = np.zeros(prog.x.size)
            for var, value in start.items():
                col = prog.var_id_to_col.get(var.id)
                if col is None:  # eliminated by a reduction: nothing to set
                    continue
                vec[col : col + var.size] = np.asarray(value, dtype=float).ravel(order="F")
            sol = highspy.HighsSolution()
            sol.col_value = vec
            sol.value_valid = True
            # CVXPY's interface calls setSolution() with the cached solution when warm_start.
            cache[self.name()] = (None, None, {"model_status": "kOptimal", "solution": sol})
        return super().solve_via_data(data, bool(start), verbose, solver_opts, cache)


@cached(1, "no argument: once per process")
def _silence_highs_banner() -> None:
    """Create the process's first ``highspy.Highs`` with file descriptor 1 sent to /dev/null.

    HiGHS prints its copyright banner from C++ on the first instance of a process,
    whatever ``output_flag`` says; a library must not write to its caller's stdout.
    """
    import highspy

    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            highspy.Highs()
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def _highs_stats(problem: cp.Problem) -> dict[str, float | int | None]:
    maximize = isinstance(problem.objective, cp.Maximize)
    return highs_stats(problem.solver_stats.extra_stats, problem.value, maximize)


def highs_stats(info: Any, value: Any, maximize: bool) -> dict[str, float | int | None]:
    """MIP gap, dual bound and node count from HiGHS's ``info`` (``getInfo()``) and the
    problem's ``value`` (``problem.value``), for :class:`BackendResult`."""
    if info is None or value is None or not np.isfinite(value):
        return {"mip_gap": None, "mip_dual_bound": None, "mip_node_count": None}
    if int(info.primal_solution_status) != 2:  # kSolutionStatusFeasible: no incumbent
        return {"mip_gap": None, "mip_dual_bound": None, "mip_node_count": None, "feasible": False}
    # HiGHS minimises CVXPY's canonical objective: for Maximize(f) that is -f - offset.
    sense = -1.0 if maximize else 1.0
    offset = sense * value - info.objective_function_value
    bound = sense * (info.mip_dual_bound + offset)
    raw = float(info.mip_gap)
    # HiGHS's gap is relative to the objective it sees, which a constant offset (here the
    # potentials' J_0) changes; report it relative to the problem's own objective too.
    value = float(value)
    gap = abs(value - bound) / abs(value) if value != bound else 0.0
    return {
        "mip_gap": float(gap) if math.isfinite(gap) else None,
        "mip_gap_solver": raw if math.isfinite(raw) else None,
        "mip_dual_bound": float(bound) if math.isfinite(bound) else None,
        "mip_node_count": int(info.mip_node_count),
    }


def _scipy_stats(problem: cp.Problem) -> dict[str, float | int | None]:
    res = problem.solver_stats.extra_stats
    get = (lambda k: getattr(res, k, None)) if res is not None else (lambda k: None)
    gap, nodes = get("mip_gap"), get("mip_node_count")
    return {
        "mip_gap": None if gap is None else float(gap),
        "mip_dual_bound": None,  # SciPy reports it in the minimised sense only; not mapped
        "mip_node_count": None if nodes is None else int(nodes),
    }


def _no_stats(problem: cp.Problem) -> dict[str, float | int | None]:
    return {"mip_gap": None, "mip_dual_bound": None, "mip_node_count": None}


@dataclass(frozen=True)
class MIPSolver:
    """How one MIP solver is driven through CVXPY.

    Attributes
    ----------
    name : str
        Registry key (CVXPY's name of the solver).
    description : str
    solver : str or cvxpy Solver
        What ``problem.solve(solver=...)`` receives.
    takes_mip_start : bool
        Whether a MIP start reaches the solver through this interface.
    options : callable
        ``(time_limit [s] or None, mip_rel_gap or None) -> dict`` of solver options
        (``mip_rel_gap`` is None for a continuous problem, the LP relaxation).
    tuning : mapping
        Options always applied (for HiGHS: presolve off; on this formulation its
        probing of the ~20,000 binaries takes seconds and removes a few percent).
    network_options : mapping
        Extra options for a pure network-flow MIP (totally unimodular constraint
        matrix, so the root LP is integral and primal heuristics only cost time).
    stats : callable
        ``problem -> {"mip_gap", "mip_dual_bound", "mip_node_count"}`` after a solve.
    reserved : tuple of str
        Option names trajopt sets itself and ``solver_options`` may not (the time
        limit, which :func:`trajopt.methods.mip.run_mip` spreads over its solver calls).
    log_options : mapping or None
        Options that turn the solver's own log on for ``verbose`` (HiGHS: its log
        alone); None: CVXPY's ``verbose=True`` (its compilation log and the solver's).
    feasibility_options : mapping
        Options for a solve that only asks whether a feasible point exists (stop at
        the first incumbent).
    takes_deadline : bool
        Whether the interface reads a ``deadline`` option (the time left is measured
        after CVXPY's compilation; otherwise at the call).
    validate : callable or None
        ``(name, value) -> bool``: whether the solver accepts an option (checked before
        solving, so that a misspelt option is bad input rather than a solver failure).
    option_ranges : mapping
        Option name -> the :class:`~trajopt.util.limits.Range` the solver documents for
        it (narrowed where the machine bounds it), checked before ``validate``.
    """

    name: str
    description: str
    solver: Any
    takes_mip_start: bool
    options: Callable[[float | None, float | None], dict[str, Any]]
    tuning: Mapping[str, Any] = field(default_factory=dict)
    network_options: Mapping[str, Any] = field(default_factory=dict)
    stats: Callable[[cp.Problem], dict[str, float | int | None]] = _no_stats
    reserved: tuple[str, ...] = ()
    log_options: Mapping[str, Any] | None = None
    feasibility_options: Mapping[str, Any] = field(default_factory=dict)
    takes_deadline: bool = False
    validate: Callable[[str, Any], bool] | None = None
    option_ranges: Mapping[str, Range] = field(default_factory=dict)


def _highs_accepts(name: str, value: Any) -> bool:
    """Whether HiGHS takes option ``name = value`` (tried on a scratch, silent instance)."""
    import highspy

    _silence_highs_banner()
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    try:
        return bool(h.setOptionValue(name, value) != highspy.HighsStatus.kError)
    except (TypeError, ValueError):  # a value highspy cannot convert
        return False


#: The ranges HiGHS's options reference documents: ``threads`` in {0, 2147483647} (0:
#: automatic), narrowed to this machine's cores (more threads only cost memory: a million
#: ended in ``std::bad_alloc``); ``time_limit`` and ``mip_rel_gap`` in [0, inf].
HIGHS_OPTION_RANGES: dict[str, Range] = {
    "threads": Range(
        0, min(C_INT_MAX, max_workers()), whole=True,
        note=f"0: automatic; HiGHS takes up to {C_INT_MAX}, this machine has "
        f"{max_workers()} core(s), os.cpu_count()",
    ),
    "time_limit": Range(0.0, math.inf, note="HiGHS: [0, inf]"),
    "mip_rel_gap": Range(0.0, math.inf, note="HiGHS: [0, inf]"),
}  # fmt: skip


def _highs_options(time_limit: float | None, gap: float | None) -> dict[str, Any]:
    opts: dict[str, Any] = {} if gap is None else {"mip_rel_gap": gap}
    if time_limit is not None:
        opts["time_limit"] = float(time_limit)
    return opts


def _scipy_options(time_limit: float | None, gap: float | None) -> dict[str, Any]:
    opts: dict[str, Any] = {} if gap is None else {"mip_rel_gap": gap}
    if time_limit is not None:
        opts["time_limit"] = float(time_limit)
    return {"scipy_options": opts}


def _scip_options(time_limit: float | None, gap: float | None) -> dict[str, Any]:
    params: dict[str, Any] = {} if gap is None else {"limits/gap": gap}
    if time_limit is not None:
        params["limits/time"] = float(time_limit)
    return {"scip_params": params}


def _glpk_options(time_limit: float | None, gap: float | None) -> dict[str, Any]:
    opts: dict[str, Any] = {} if gap is None else {"mip_gap": gap}
    if time_limit is not None:
        opts["tm_lim"] = max(1, round(1000 * time_limit))  # milliseconds
    return opts


def _cbc_options(time_limit: float | None, gap: float | None) -> dict[str, Any]:
    opts: dict[str, Any] = {} if gap is None else {"allowableFractionGap": gap}
    if time_limit is not None:
        opts["maximumSeconds"] = max(1, math.ceil(time_limit))
    return opts


#: Every MIP solver this module knows how to drive (installed or not).
KNOWN_MIP_SOLVERS: dict[str, MIPSolver] = {
    "HIGHS": MIPSolver(
        "HIGHS",
        "HiGHS branch and cut (ships with CVXPY); takes the DP path as a MIP start",
        HighsMipStart(),
        True,
        _highs_options,
        {"presolve": "off"},
        {"mip_heuristic_effort": 0.0, "mip_heuristic_run_feasibility_jump": False},
        _highs_stats,
        reserved=("time_limit", "deadline", "mip_start"),
        log_options={"output_flag": True, "log_to_console": True},
        feasibility_options={"mip_max_improving_sols": 1},
        takes_deadline=True,
        validate=_highs_accepts,
        option_ranges=HIGHS_OPTION_RANGES,
    ),
    "SCIPY": MIPSolver(
        "SCIPY",
        "scipy.optimize.milp (HiGHS inside SciPy); no MIP start through CVXPY",
        "SCIPY",
        False,
        _scipy_options,
        stats=_scipy_stats,
        reserved=("mip_start",),
    ),
    "SCIP": MIPSolver(
        "SCIP", "SCIP via PySCIPOpt; no MIP start through CVXPY", "SCIP", False, _scip_options
    ),
    "GLPK_MI": MIPSolver(
        "GLPK_MI", "GLPK via CVXOPT; no MIP start through CVXPY", "GLPK_MI", False, _glpk_options
    ),
    "CBC": MIPSolver(
        "CBC", "COIN-OR CBC via cylp; no MIP start through CVXPY", "CBC", False, _cbc_options
    ),
}

#: The MIP solvers installed here, keyed by the name given to ``solver=``.
MIP_SOLVERS: dict[str, MIPSolver] = {
    name: spec for name, spec in KNOWN_MIP_SOLVERS.items() if name in cp.installed_solvers()
}


def get_mip_solver(name: str) -> MIPSolver:
    """Look an installed MIP solver up; an unknown or missing one lists the valid names."""
    key = name.upper() if isinstance(name, str) else name
    if key in MIP_SOLVERS:
        return MIP_SOLVERS[key]
    valid = ", ".join(sorted(MIP_SOLVERS))
    missing = sorted(set(KNOWN_MIP_SOLVERS) - set(MIP_SOLVERS))
    note = f" (known but not installed: {', '.join(missing)})" if missing else ""
    raise UnknownNameError(f"unknown MIP solver {name!r}; valid: {valid}{note}")


def check_solver_options(solver: MIPSolver, options: Mapping[str, Any] | None) -> dict[str, Any]:
    """Validate ``solver_options`` for ``solver``; bad input raises :class:`TrajoptError`.

    Returns a plain dict (empty for None). Refused: a non-mapping, a key that is not a
    string, a key in :attr:`MIPSolver.reserved` (the time limit is ``time_limit=`` of
    the method, which bounds the whole solve), a value outside the range in
    :attr:`MIPSolver.option_ranges` (naming it), and for a solver with
    :attr:`MIPSolver.validate` an option name or value it does not take.
    """
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise TrajoptError(
            f"solver_options must be a mapping {{name: value}}; got {type(options).__name__}"
        )
    out: dict[str, Any] = {}
    for key, value in options.items():
        if not isinstance(key, str) or not key:
            raise TrajoptError(f"solver_options keys must be option names; got {key!r}")
        if key in solver.reserved:
            hint = " (use time_limit=, which bounds the whole solve)" if "time" in key else ""
            raise TrajoptError(f"solver_options: {key!r} is set by trajopt itself{hint}")
        if key in solver.option_ranges:
            value = solver.option_ranges[key].check(f"solver_options {key} of {solver.name}", value)
        if solver.validate is not None and not isinstance(value, Mapping):
            if not solver.validate(key, value):
                raise TrajoptError(f"solver_options: {solver.name} does not take {key} = {value!r}")
        out[key] = value
    return out


def _merge(base: dict[str, Any], extra: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` updated by ``extra``; a nested dict (``scipy_options``) is merged one level."""
    out = dict(base)
    for key, value in extra.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = {**out[key], **value}
        else:
            out[key] = value
    return out


@dataclass(frozen=True)
class BackendResult:
    """What one CVXPY solve reported.

    Attributes
    ----------
    status : Status
        ``problem.status`` mapped through :data:`STATUS_MAP`.
    raw_status : str
        CVXPY's status string (or the exception's name).
    value : float or None
        The solver's objective value.
    solve_time : float [s]
        Wall time of ``problem.solve`` (compilation included).
    iterations : int or None
        LP iterations, where the solver reports them.
    mip_gap, mip_dual_bound : float or None
        Relative gap ``|value - bound| / |value|`` and best bound at exit, on the
        problem's own objective.
    mip_gap_solver : float or None
        The gap as the solver reports it (on the objective it sees, without CVXPY's
        constant offset); ``mip_rel_gap`` stops branch and bound on this one.
    mip_node_count : int or None
    mip_start_passed : bool
        Whether a start was handed to the solver.
    feasible : bool or None
        False when the solver says its returned point is not feasible (e.g. it hit
        the time limit before finding an incumbent); None when it does not say.
    message : str
    """

    status: Status
    raw_status: str
    value: float | None
    solve_time: float
    iterations: int | None = None
    mip_gap: float | None = None
    mip_gap_solver: float | None = None
    mip_dual_bound: float | None = None
    mip_node_count: int | None = None
    mip_start_passed: bool = False
    feasible: bool | None = None
    message: str = ""


def solve_cvxpy(
    problem: cp.Problem,
    solver: MIPSolver,
    *,
    time_limit: float | None = None,
    deadline: float | None = None,
    mip_rel_gap: float | None = 1e-9,
    mip_start: Mapping[cp.Variable, ArrayLike] | None = None,
    network: bool = False,
    feasibility: bool = False,
    verbose: bool = False,
    solver_options: Mapping[str, Any] | None = None,
    direct: Callable[[dict[str, Any], float], BackendResult | None] | None = None,
) -> BackendResult:
    """Solve ``problem`` with ``solver``; never raise on a solver failure.

    Parameters
    ----------
    problem
        A built CVXPY problem (parameters set).
    solver
        The backend.
    time_limit : float [s], optional
        Wall-time limit of this call (None: none).
    deadline : float, optional
        ``time.perf_counter()`` by which the solver must stop; the limit handed over
        is the smaller of ``time_limit`` and what is left. Already past: no solve, a
        ``USER_LIMIT`` result at once.
    mip_rel_gap
        Relative optimality gap at which branch and bound stops; None for a
        continuous problem (the LP relaxation) or the solver's default.
    mip_start
        ``{Variable: value}``; used only if ``solver.takes_mip_start``.
    network
        Apply ``solver.network_options`` (for a totally unimodular flow problem).
    feasibility
        Apply ``solver.feasibility_options``: only whether a feasible point exists is
        asked, and the first incumbent ends the solve.
    verbose
        The solver's own log on stdout (:attr:`MIPSolver.log_options`).
    solver_options
        Passed to the solver over trajopt's settings (checked by
        :func:`check_solver_options`).
    direct
        A faster path to the same result (:func:`trajopt.solvers.highs_direct.direct_path`):
        called with the keywords ``problem.solve`` would get and the call's start
        (``perf_counter``); its None means "not these options", and CVXPY solves.
    """
    t0 = time.perf_counter()
    limit = math.inf if time_limit is None else float(time_limit)
    if deadline is not None:
        limit = min(limit, deadline - t0)
        if limit < MIN_SOLVER_TIME_S:
            return BackendResult(
                Status.USER_LIMIT, "deadline", None, 0.0, message="no time left for this solve"
            )
    finite = limit if math.isfinite(limit) else None
    opts = {**solver.options(finite, mip_rel_gap), **solver.tuning}
    if network:
        opts.update(solver.network_options)
    if feasibility:
        opts.update(solver.feasibility_options)
    if verbose and solver.log_options is not None:
        opts.update(solver.log_options)
    if solver_options:
        opts = _merge(opts, solver_options)
    passed = bool(mip_start) and solver.takes_mip_start
    if passed:
        opts["mip_start"] = mip_start
    if finite is not None and solver.takes_deadline:
        opts["deadline"] = t0 + finite
    cvxpy_log = bool(verbose) and solver.log_options is None
    if direct is not None and not cvxpy_log:
        fast = direct(opts, t0)
        if fast is not None:
            return fast
    try:
        with warnings.catch_warnings():
            # CVXPY warns "Solution may be inaccurate" at a time limit: the status says so.
            warnings.simplefilter("ignore", UserWarning)
            problem.solve(solver=solver.solver, verbose=cvxpy_log, **opts)
    except (cp.error.SolverError, ValueError, TypeError, ArithmeticError) as exc:
        return BackendResult(
            Status.SOLVER_ERROR,
            type(exc).__name__,
            None,
            time.perf_counter() - t0,
            mip_start_passed=passed,
            message=f"{solver.name}: {exc}",
        )
    elapsed = time.perf_counter() - t0
    raw = str(problem.status)
    status = from_raw(STATUS_MAP, raw)
    value = problem.value
    value = float(value) if value is not None and np.isfinite(value) else None
    iters = problem.solver_stats.num_iters
    return BackendResult(
        status,
        raw,
        value,
        elapsed,
        # HiGHS reports -1 (or a sum of them) where it ran no simplex, e.g. a MIP closed
        # at the root by its heuristics: no iteration count then.
        iterations=None if iters is None or iters < 0 else int(iters),
        mip_start_passed=passed,
        **solver.stats(problem),
    )
