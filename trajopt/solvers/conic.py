"""Conic backends reached through CVXPY, for convex (SOCP / QP) programmes: a registry.

A :class:`ConicSolver` says how to hand a built, parametrised ``cvxpy.Problem`` to one
conic solver: the name ``problem.solve(solver=...)`` takes and how its verbosity,
tolerance and time limit are spelled in that solver's options. :data:`KNOWN_CONIC_SOLVERS`
holds every solver trajopt knows how to drive (CLARABEL, ECOS, SCS, MOSEK);
:data:`CONIC_SOLVERS` the ones installed here (``cvxpy.installed_solvers()``). CLARABEL,
an interior-point solver that ships with CVXPY, is the default.

:func:`solve_conic` never raises: a solver that fails is a :class:`~trajopt.status.Status`
(through CVXPY's status strings, :data:`trajopt.solvers.cvxpy_backend.STATUS_MAP`).
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import cvxpy as cp

from trajopt.errors import UnknownNameError, checked_options
from trajopt.solvers.cvxpy_backend import STATUS_MAP
from trajopt.status import Status, from_raw
from trajopt.util.caches import cached

__all__ = [
    "CONIC_SOLVERS",
    "DEFAULT_CONIC_SOLVER",
    "KNOWN_CONIC_SOLVERS",
    "ConicOutcome",
    "ConicSolver",
    "check_conic_options",
    "get_conic_solver",
    "solve_conic",
]

#: Solver options as ``(tol or None, time_limit [s] or None) -> dict``.
OptionBuilder = Callable[[float | None, float | None], dict[str, Any]]


def _clarabel(tol: float | None, time_limit: float | None) -> dict[str, Any]:
    out: dict[str, Any] = {}
    if tol is not None:
        out.update(tol_gap_abs=tol, tol_gap_rel=tol, tol_feas=tol)
    if time_limit is not None:
        out["time_limit"] = float(time_limit)
    return out


def _ecos(tol: float | None, time_limit: float | None) -> dict[str, Any]:
    # ECOS has no time limit; its iteration cap is what bounds a run.
    return {} if tol is None else {"abstol": tol, "reltol": tol, "feastol": tol}


def _scs(tol: float | None, time_limit: float | None) -> dict[str, Any]:
    out: dict[str, Any] = {}
    if tol is not None:
        out.update(eps_abs=tol, eps_rel=tol)
    if time_limit is not None:
        out["time_limit_secs"] = float(time_limit)
    return out


def _mosek(tol: float | None, time_limit: float | None) -> dict[str, Any]:
    params: dict[str, Any] = {}
    if tol is not None:
        params.update(
            MSK_DPAR_INTPNT_CO_TOL_REL_GAP=tol,
            MSK_DPAR_INTPNT_CO_TOL_PFEAS=tol,
            MSK_DPAR_INTPNT_CO_TOL_DFEAS=tol,
        )
    if time_limit is not None:
        params["MSK_DPAR_OPTIMIZER_MAX_TIME"] = float(time_limit)
    return {"mosek_params": params} if params else {}


@dataclass(frozen=True)
class ConicSolver:
    """How one conic solver is driven through CVXPY.

    Attributes
    ----------
    name : str
        Registry key, CVXPY's name of the solver (what ``solve(solver=...)`` takes).
    description : str
    options : callable
        ``(tol, time_limit [s]) -> dict`` of the solver's own options (None: its default).
    defaults : mapping
        Options always applied (overridden by the caller's ``solver_options``).
    """

    name: str
    description: str
    options: OptionBuilder
    defaults: Mapping[str, Any] | None = None

    def installed(self) -> bool:
        """Whether CVXPY can reach this solver in this installation."""
        return self.name in _installed()


@cached(1, "no argument: once per process")
def _installed() -> frozenset[str]:
    return frozenset(cp.installed_solvers())


#: Every conic solver trajopt knows how to drive, installed or not.
KNOWN_CONIC_SOLVERS: dict[str, ConicSolver] = {
    s.name: s
    for s in (
        ConicSolver("CLARABEL", "interior point (Rust), ships with CVXPY", _clarabel),
        ConicSolver("ECOS", "interior point for SOCPs", _ecos),
        ConicSolver("SCS", "first-order splitting (ADMM); low accuracy", _scs),
        ConicSolver("MOSEK", "commercial interior point (needs a licence)", _mosek),
    )
}
#: The conic solvers installed here.
CONIC_SOLVERS: dict[str, ConicSolver] = {
    k: s for k, s in KNOWN_CONIC_SOLVERS.items() if s.installed()
}
DEFAULT_CONIC_SOLVER = "CLARABEL"


def get_conic_solver(name: str) -> ConicSolver:
    """Look a conic solver up; an unknown or not-installed name lists the installed ones.

    Raises
    ------
    UnknownNameError
        (a :class:`~trajopt.errors.TrajoptError`) naming the option and its valid values.
    """
    installed = ", ".join(sorted(CONIC_SOLVERS)) or "none"
    if name in CONIC_SOLVERS:
        return CONIC_SOLVERS[name]
    if isinstance(name, str) and name in KNOWN_CONIC_SOLVERS:
        raise UnknownNameError(
            f"conic solver {name!r} is not installed here (cvxpy.installed_solvers()); "
            f"installed: {installed}"
        )
    raise UnknownNameError(f"unknown conic solver {name!r}; valid (installed): {installed}")


def check_conic_options(solver: ConicSolver, options: Any) -> dict[str, Any]:
    """``options`` as a dict, or a one-line :class:`~trajopt.errors.TrajoptError`: not a
    mapping of option names, or options ``solver`` refuses (an unknown name, a wrong type,
    a value out of range), found before anything is built. CVXPY passes them on at the
    first solve, which a run would report as a failed subproblem.

    Probed on a one-variable programme (once per solver and options in a process); a
    probe that fails for another reason (``SolverError``: a status) refuses nothing.
    """

    def refusal(opts: dict[str, Any]) -> str | None:
        try:
            return _probe(solver.name, tuple(sorted(opts.items())))
        except TypeError:  # an unhashable value: probed without the cache
            return _probe.__wrapped__(solver.name, tuple(sorted(opts.items())))

    return checked_options(options, solver.name, refusal)


@cached(32, "4 known solvers x the few option sets of a process's requests")
def _probe(name: str, options: tuple[tuple[str, Any], ...]) -> str | None:
    """Why ``name`` refuses ``options`` on ``min x s.t. x >= 1`` (None: it takes them)."""
    x = cp.Variable()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cp.Problem(cp.Minimize(x), [x >= 1]).solve(
                solver=name, warm_start=False, **dict(options)
            )
    except cp.error.SolverError:
        return None
    except Exception as exc:  # the backend's own refusal: any type, one line of it
        return (str(exc).strip().splitlines() or [type(exc).__name__])[0]
    return None


@dataclass(frozen=True)
class ConicOutcome:
    """One conic solve.

    Attributes
    ----------
    status : Status
    raw_status : str
        CVXPY's status string (or the exception's name when the solver raised).
    value : float
        The programme's optimal value (``nan`` without a solution).
    time : float [s]
        Wall time of ``problem.solve`` (CVXPY's data update included).
    solver_time : float [s] or None
        The solver's own time, as CVXPY reports it.
    iterations : int or None
    message : str
    """

    status: Status
    raw_status: str
    value: float
    time: float
    solver_time: float | None
    iterations: int | None
    message: str = ""


def solve_conic(
    problem: cp.Problem,
    solver: ConicSolver,
    *,
    tol: float | None = None,
    time_limit: float | None = None,
    verbose: bool = False,
    options: Mapping[str, Any] | None = None,
) -> ConicOutcome:
    """Solve ``problem`` with ``solver``; never raises (a failure is a status).

    Parameters
    ----------
    problem
        A built CVXPY problem; when it is DPP, CVXPY canonicalises it on its first solve
        and only refills the data afterwards.
    solver
        From :func:`get_conic_solver`.
    tol, time_limit : float, optional
        Tolerance and time limit [s], in the solver's own option names.
    verbose : bool
        Print the solver's log.
    options : mapping, optional
        The solver's own options, passed through; they override trajopt's.
    """
    opts = {**(solver.defaults or {}), **solver.options(tol, time_limit), **dict(options or {})}
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            # "Solution may be inaccurate": the status (optimal_inaccurate) says so.
            warnings.simplefilter("ignore", UserWarning)
            # warm_start=False: with it CVXPY reuses the solver object of the problem's last
            # solve and keeps that call's settings (a max_iter=1 would stick to the cached
            # problem); each solve is independent of the one before (an interior-point
            # method gains nothing from a warm start anyway).
            problem.solve(solver=solver.name, verbose=bool(verbose), warm_start=False, **opts)
    except (cp.error.SolverError, ValueError, ArithmeticError) as exc:
        return ConicOutcome(
            Status.SOLVER_ERROR,
            type(exc).__name__,
            math.nan,
            time.perf_counter() - t0,
            None,
            None,
            f"{solver.name}: {exc}",
        )
    elapsed = time.perf_counter() - t0
    raw = str(problem.status)
    value = problem.value
    stats = problem.solver_stats
    return ConicOutcome(
        from_raw(STATUS_MAP, raw),
        raw,
        float(value) if value is not None and math.isfinite(float(value)) else math.nan,
        elapsed,
        getattr(stats, "solve_time", None),
        getattr(stats, "num_iters", None),
    )
