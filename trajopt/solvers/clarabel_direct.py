"""Clarabel re-solved straight from CVXPY's compiled parametric programme.

After CVXPY's first compilation of a DPP problem, each ``problem.solve`` still runs its
per-solve path (validation of every ``Parameter.value``, ``apply_parameters``, Clarabel's
interface, the inversion of the solution through the reduction chain); on the SCA
subproblem that costs more than the interior-point solve itself.

:class:`ClarabelDirect` assembles Clarabel's data from the parameter values with
:class:`~trajopt.solvers.cvxpy_compiled.CompiledData` (one sparse product, CVXPY's
numbers and patterns bit for bit), hands them over with the cone dimensions as
``CLARABEL.solve_via_data`` does, and reads the step back as ``invert`` does, so the step
is the one ``problem.solve(solver="CLARABEL", warm_start=False)`` gives;
:meth:`ClarabelDirect.from_problem` checks the data on the problem's current parameter
values before it hands the object out. CVXPY stays the only statement of the model.

Where the compiled programme is not one it reproduces
(:class:`~trajopt.solvers.cvxpy_compiled.UnsupportedProblem`), :func:`direct_solver`
returns None and the caller solves through :func:`trajopt.solvers.conic.solve_conic`.
:meth:`ClarabelDirect.solve` never raises on a solver failure: Clarabel's exceptions are a
``SOLVER_ERROR`` with a one-line message.

Switch: the direct backends' one, :data:`trajopt.solvers.cvxpy_compiled.ENABLED`, from
the environment variable ``TRAJOPT_DIRECT_BACKENDS`` at import (``0``, ``false``, ``no`` or
``off`` turn it off) and looked up at each use: off, :func:`direct_solver` gives None
everywhere and CVXPY solves.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import clarabel
import cvxpy as cp
import numpy as np
import scipy.sparse as sp
from cvxpy import settings as cps
from cvxpy.reductions.solvers.conic_solvers.clarabel_conif import CLARABEL, dims_to_solver_cones
from numpy.typing import NDArray

from trajopt.solvers import cvxpy_compiled
from trajopt.solvers.conic import KNOWN_CONIC_SOLVERS, ConicOutcome, ConicSolver, solve_conic
from trajopt.solvers.cvxpy_backend import STATUS_MAP as CVXPY_STATUS_MAP
from trajopt.solvers.cvxpy_compiled import CompiledData, UnsupportedProblem
from trajopt.status import Status, from_raw

__all__ = [
    "STATUS_MAP",
    "ClarabelDirect",
    "DirectOutcome",
    "Reusable",
    "UnsupportedProblem",
    "direct_path",
    "direct_solver",
    "dropped_row_offset",
    "prepare_subproblem",
    "solve_subproblem",
]

SOLVER_NAME = "CLARABEL"

#: Clarabel's ``SolverStatus`` names to trajopt's statuses; the same as CVXPY's status
#: (``CLARABEL.STATUS_MAP``) read through :data:`trajopt.solvers.cvxpy_backend.STATUS_MAP`.
STATUS_MAP: dict[str, Status] = {
    "Solved": Status.OPTIMAL,
    "AlmostSolved": Status.OPTIMAL_INACCURATE,
    "PrimalInfeasible": Status.INFEASIBLE,
    "AlmostPrimalInfeasible": Status.INFEASIBLE,
    "DualInfeasible": Status.UNBOUNDED,
    "AlmostDualInfeasible": Status.UNBOUNDED,
    "MaxIterations": Status.USER_LIMIT,
    "MaxTime": Status.USER_LIMIT,
    "NumericalError": Status.SOLVER_ERROR,
    "InsufficientProgress": Status.SOLVER_ERROR,
    "Unsolved": Status.SOLVER_ERROR,
    "CallbackTerminated": Status.SOLVER_ERROR,
}
#: What ``problem.solve`` raises (``cvxpy.error.SolverError``) on a Clarabel status CVXPY
#: maps to ``solver_error``; repeated so that a failed step reads the same on both paths.
_CVXPY_FAILED = (
    "Solver 'CLARABEL' failed. Try another solver, or solve with verbose=True for more information."
)


@dataclass(frozen=True)
class DirectOutcome:
    """One direct Clarabel solve.

    Attributes
    ----------
    status : Status
        Through :data:`STATUS_MAP`.
    raw_status : str
        Clarabel's ``SolverStatus`` name, or the exception's type name when it raised.
    cvxpy_status : str
        ``problem.status`` as CVXPY would set it for this result (``CLARABEL.STATUS_MAP``),
        or the name of the exception ``problem.solve`` would raise (``SolverError``).
    value : float
        The optimal value in the problem's own sense (``Maximize`` included): the solver's
        objective plus CVXPY's constant offset, as CVXPY's ``problem.solution.opt_val``
        (``problem.value`` is the objective re-evaluated by CVXPY at the solution, equal to
        rounding). ``nan`` without a solution.
    values : tuple of ndarray or None
        The value of each requested variable (:attr:`ClarabelDirect.variables`), in its
        shape; None each without a solution (where CVXPY would set ``None``).
    time : float [s]
        Wall time of :meth:`ClarabelDirect.solve` (data update, Clarabel, unpacking).
    solver_time : float [s] or None
        Clarabel's own time.
    iterations : int or None
    message : str
        One line, empty unless the solve failed.
    """

    status: Status
    raw_status: str
    cvxpy_status: str
    value: float
    values: tuple[NDArray[np.float64] | None, ...]
    time: float
    solver_time: float | None
    iterations: int | None
    message: str = ""

    def conic(self) -> ConicOutcome:
        """This result as :func:`~trajopt.solvers.conic.solve_conic` reports a CVXPY solve.

        Status, raw status (CVXPY's string) and message as that path gives them, so that
        a caller reports the same either way; ``value`` is :attr:`value`.
        """
        if self.cvxpy_status in CVXPY_STATUS_MAP:
            return ConicOutcome(
                from_raw(CVXPY_STATUS_MAP, self.cvxpy_status), self.cvxpy_status,
                self.value, self.time, self.solver_time, self.iterations, self.message,
            )  # fmt: skip
        return ConicOutcome(
            Status.SOLVER_ERROR, self.cvxpy_status, math.nan, self.time, None, None, self.message
        )


def _solver_failure(exc: BaseException) -> bool:
    """Whether ``exc`` is the solver's failure rather than an interrupt: any ``Exception``,
    or a Rust panic, which pyo3 raises as ``PanicException`` (a ``BaseException``)."""
    return isinstance(exc, Exception) or type(exc).__name__ == "PanicException"


class ClarabelDirect:
    """Clarabel on a DPP problem's compiled programme, without CVXPY's per-solve path.

    Build with :meth:`from_problem` (or :func:`direct_solver`, which gives None where this
    path does not apply). Immutable once built, and every solve allocates its own arrays,
    so :meth:`solve` may run from several threads at once; it never touches the
    ``cvxpy.Problem`` (no ``Parameter.value`` or ``Variable.value`` is read or written).

    Attributes
    ----------
    parameters : tuple of cvxpy.Parameter
        Those the compiled programme reads, in the order of its parameter vector.
    variables : tuple of cvxpy.Variable
        Those whose values :meth:`solve` returns (:attr:`DirectOutcome.values`).
    n_var, n_con : int
        Columns of Clarabel's ``x`` and rows of its ``A`` (the programme's size).
    """

    def __init__(self, problem: cp.Problem, variables: Sequence[cp.Variable]) -> None:
        self._prog = CompiledData(
            problem, SOLVER_NAME, variables, quadratic=True, constant_bounds=False
        )
        prog = self._prog
        self.parameters, self.variables = prog.parameters, prog.variables
        self.n_var, self.n_con = prog.n_var, prog.n_con
        self._cones = dims_to_solver_cones(prog.data[CLARABEL.DIMS])
        prog.check()

    @classmethod
    def from_problem(cls, problem: cp.Problem, variables: Sequence[cp.Variable]) -> ClarabelDirect:
        """Build from a DPP ``problem`` whose parameters hold values.

        Calls ``problem.get_problem_data("CLARABEL")`` (CVXPY's cached canonicalisation
        after the first), then checks that the data this object assembles from the
        current parameter values are CVXPY's, bit for bit.

        Raises
        ------
        UnsupportedProblem
            Where this path does not reproduce CVXPY's (the message says why).
        """
        return cls(problem, variables)

    # -- data -------------------------------------------------------------------------

    def data(
        self, values: Mapping[cp.Parameter, Any] | None = None
    ) -> tuple[sp.csc_array, NDArray, sp.csc_array, NDArray, float]:
        """Clarabel's ``(P upper triangle, q, A, b)`` and the offset ``d`` for ``values``
        (:meth:`~trajopt.solvers.cvxpy_compiled.CompiledData.assemble`)."""
        return self._prog.assemble(values)

    # -- options ----------------------------------------------------------------------

    @staticmethod
    def _settings(verbose: bool, options: Mapping[str, Any]) -> Any:
        # as CLARABEL.parse_solver_opts: defaults, verbosity, then each option by name
        settings = clarabel.DefaultSettings()
        settings.verbose = bool(verbose)
        for key, value in options.items():
            setattr(settings, key, value)
        return settings

    @classmethod
    def accepts_options(cls, options: Mapping[str, Any] | None) -> bool:
        """Whether every option is a Clarabel setting with a value it takes.

        Probed on a one-variable programme (Clarabel checks its settings when a solver is
        built). False for CVXPY's own keys (``use_quad_obj`` changes the
        canonicalisation, ``accept_unknown`` the status map) and anything Clarabel
        refuses: the caller then solves through CVXPY, which treats them as before.
        """
        try:
            settings = cls._settings(False, dict(options or {}))
            one = sp.csc_array(np.ones((1, 1)))
            clarabel.DefaultSolver(
                sp.csc_array((1, 1)), np.zeros(1), one, np.ones(1),
                [clarabel.NonnegativeConeT(1)], settings,
            )  # fmt: skip
        except BaseException as exc:  # no such setting, its type, its value (or a panic)
            if not _solver_failure(exc):
                raise
            return False
        return True

    # -- solve ------------------------------------------------------------------------

    def solve(
        self,
        param_values: Mapping[cp.Parameter, Any] | None = None,
        *,
        tol: float | None = None,
        time_limit: float | None = None,
        options: Mapping[str, Any] | None = None,
        verbose: bool = False,
    ) -> DirectOutcome:
        """Solve for ``param_values``; never raises on a solver failure.

        Parameters
        ----------
        param_values : mapping of cvxpy.Parameter to array_like, optional
            Each parameter's value in its shape (not validated as ``Parameter.value``'s
            setter does: signs and finiteness are the caller's); one missing: its
            ``.value``.
        tol, time_limit : float, optional
            Tolerance and time limit [s], spelt as :func:`~trajopt.solvers.conic.solve_conic`
            spells them for CLARABEL (its ``ConicSolver.options``).
        options : mapping, optional
            Clarabel settings by name, over trajopt's (see :meth:`accepts_options`).
        verbose : bool
            Clarabel's log.

        Raises
        ------
        ValueError
            For a parameter without a value or of the wrong shape (bad input, before any
            solve).
        """
        t0 = time.perf_counter()
        spec = KNOWN_CONIC_SOLVERS[SOLVER_NAME]
        opts = {**(spec.defaults or {}), **spec.options(tol, time_limit), **dict(options or {})}
        p, q, a, b, offset = self.data(param_values)
        try:
            settings = self._settings(verbose, opts)
            sol = clarabel.DefaultSolver(p, q, a, b, self._cones, settings).solve()
        except BaseException as exc:
            if not _solver_failure(exc):
                raise
            line = (str(exc).strip().splitlines() or [""])[0]
            return DirectOutcome(
                Status.SOLVER_ERROR, type(exc).__name__, type(exc).__name__, math.nan,
                (None,) * len(self.variables), time.perf_counter() - t0, None, None,
                f"{SOLVER_NAME}: {line}".rstrip(),
            )  # fmt: skip
        raw = str(sol.status)
        cvx = CLARABEL.STATUS_MAP.get(raw, cps.SOLVER_ERROR)
        solver_time, iters = float(sol.solve_time), int(sol.iterations)
        value, values, message = math.nan, (None,) * len(self.variables), ""
        if cvx in cps.SOLUTION_PRESENT:
            x = np.asarray(sol.x, dtype=float)
            values = self._prog.unpack(x)
            value = self._prog.sign * (float(sol.obj_val) + offset)
            value = float(value) if math.isfinite(value) else math.nan
        elif cvx in cps.ERROR:
            cvx, message = "SolverError", f"{SOLVER_NAME}: {_CVXPY_FAILED}"
        return DirectOutcome(
            from_raw(STATUS_MAP, raw), raw, cvx, value, values,
            time.perf_counter() - t0, solver_time, iters, message,
        )  # fmt: skip


def dropped_row_offset(solver: str, options: Mapping[str, Any] | None) -> float | None:
    """An offset ``b_j`` that makes a row ``(A x + s = b)_j, s_j >= 0`` of a nonnegative cone
    one CLARABEL's presolve removes before it starts (``b_j`` above its infinity,
    ``clarabel.get_infinity()``): the row is then no part of the interior-point solve.
    None for another solver, or with the presolve turned off in ``options``."""
    if solver != SOLVER_NAME or not dict(options or {}).get("presolve_enable", True):
        return None
    return 10.0 * clarabel.get_infinity()


def direct_solver(
    problem: cp.Problem, variables: Sequence[cp.Variable]
) -> ClarabelDirect | None:  # fmt: skip
    """A :class:`ClarabelDirect` for ``problem``, or None where it does not apply.

    None when the direct backends are switched off
    (:data:`~trajopt.solvers.cvxpy_compiled.ENABLED`) or the compiled programme is not one
    this module reproduces (:class:`UnsupportedProblem`, or CVXPY failing to compile it): the caller
    then solves through :func:`~trajopt.solvers.conic.solve_conic`. ``problem``'s
    parameters must hold values (CVXPY's data for them are the check).
    """
    if not cvxpy_compiled.ENABLED:
        return None
    try:
        return ClarabelDirect.from_problem(problem, variables)
    except Exception:  # UnsupportedProblem, or CVXPY internals not as expected
        return None


class Reusable(Protocol):
    """A DPP subproblem built once per structure whose data are set per solve, and that
    keeps a fast object per solver (:class:`trajopt.formulations.sca.CompiledProgramme`)."""

    lock: Any
    problem: cp.Problem

    @property
    def solution_variables(self) -> tuple[cp.Variable, ...]: ...

    def values(self, **data: Any) -> dict[cp.Parameter, Any]: ...

    def set(self, **data: Any) -> None: ...

    def compile(self, solver: str) -> bool: ...

    def direct(self, solver: str, build: Any) -> Any: ...


def direct_path(
    sub: Reusable, solver: str, options: Mapping[str, Any] | None
) -> ClarabelDirect | None:
    """``sub``'s direct CLARABEL object (built once per structure), or None: another solver,
    the path switched off (:data:`~trajopt.solvers.cvxpy_compiled.ENABLED`), a programme it
    does not reproduce, or options Clarabel does not take as they are (those go through
    CVXPY, which reports them as it always has). Hold the subproblem's lock."""
    if solver != SOLVER_NAME or not cvxpy_compiled.ENABLED:
        return None
    direct = sub.direct(solver, direct_solver)
    return direct if direct is not None and direct.accepts_options(options) else None


def prepare_subproblem(
    sub: Reusable, solver: str, data: Mapping[str, Any], options: Mapping[str, Any] | None
) -> tuple[ClarabelDirect | None, str | None]:
    """Set ``sub``'s parameters to ``data`` (its keywords of ``values``), canonicalise it
    for ``solver`` (once per structure) and build its :func:`direct_path` object, under
    ``sub.lock``: ``(direct or None, None)``, or ``(None, why)`` where the solver refuses
    the data (one line naming the solver and the exception, for a failure status)."""
    with sub.lock:
        sub.set(**data)
        try:
            sub.compile(solver)
        except Exception as exc:  # the solver's refusal of the data
            return None, f"{solver} {type(exc).__name__}: {exc}"
        return direct_path(sub, solver, options), None


def solve_subproblem(
    sub: Reusable,
    spec: ConicSolver,
    data: Mapping[str, Any],
    direct: ClarabelDirect | None,
    *,
    tol: float | None,
    options: Mapping[str, Any] | None,
) -> tuple[ConicOutcome, tuple[NDArray[np.float64] | None, ...]]:
    """One solve of ``sub`` with ``data`` (its keywords of ``values``): through ``direct``
    (:func:`direct_path`'s object, which touches neither the shared problem nor its lock)
    when there is one, else CVXPY's :func:`~trajopt.solvers.conic.solve_conic` with the
    parameters set under ``sub.lock``. The outcome as ``solve_conic`` reports it and the
    value of each of ``sub.solution_variables`` (None without a solution); never raises on
    a solver failure."""
    if direct is not None:
        res = direct.solve(sub.values(**data), tol=tol, options=options)
        return res.conic(), res.values
    with sub.lock:
        sub.set(**data)
        out = solve_conic(sub.problem, spec, tol=tol, options=options)
        return out, tuple(v.value for v in sub.solution_variables)
