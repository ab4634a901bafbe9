"""Clarabel re-solved straight from CVXPY's compiled parametric programme.

A DPP ``cvxpy.Problem`` is canonicalised by CVXPY once into a ``ParamConeProg``: sparse
tensors that map the parameter vector (every parameter's values, column-major, and a
trailing 1) affinely onto the conic data ``(P, q, d, A, b)`` handed to Clarabel. After
that first compilation, each ``problem.solve`` still runs CVXPY's per-solve path:
validation of every ``Parameter.value``, ``apply_parameters`` (a sparse product per
tensor, CSC matrices rebuilt and sliced), Clarabel's interface, and the inversion of the
solution through the reduction chain; on the SCA subproblem that costs more than the
interior-point solve itself.

:class:`ClarabelDirect` keeps what it needs of that compiled programme -- the reduced
tensors of ``q``, ``A`` and ``P`` stacked into one CSR matrix, the fixed sparsity
patterns of ``A``, ``b`` and the upper triangle of ``P``, the cone dimensions, the
columns of the requested variables, the objective's offset and its sign for ``Maximize``
-- and goes from parameter values to Clarabel and back with one sparse product and a few
NumPy copies. It repeats CVXPY 1.9's own operations (``ConicSolver.apply``,
``ParamConeProg.apply_parameters``, ``canonInterface.get_matrix_from_tensor``,
``CLARABEL.solve_via_data`` and ``invert``), so Clarabel receives the same numbers, with
the same patterns, as through ``problem.solve(solver="CLARABEL", warm_start=False)``, and
the step comes back bit-identical; :meth:`ClarabelDirect.from_problem` checks this on the
problem's current parameter values before it hands the object out. CVXPY stays the only
statement of the model: nothing of the conic form is written here.

It reads CVXPY internals, so it refuses what it was not written for (another CVXPY
version, parameters or variables replaced by a reduction, parametric variable bounds):
:func:`direct_solver` then returns None and the caller solves through
:func:`trajopt.solvers.conic.solve_conic`. :meth:`ClarabelDirect.solve` never raises on a
solver failure: Clarabel's exceptions are a ``SOLVER_ERROR`` with a one-line message.

Switch: :data:`ENABLED` (``False``: :func:`direct_solver` gives None everywhere), from the
environment variable ``TRAJOPT_CLARABEL_DIRECT`` at import (``0``, ``false``, ``no`` or
``off`` turn it off); tests and callers may set it at run time.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import clarabel
import cvxpy as cp
import numpy as np
import scipy.sparse as sp
from cvxpy import settings as cps
from cvxpy.lin_ops.lin_op import CONSTANT_ID
from cvxpy.reductions.dcp2cone.cone_matrix_stuffing import ParamConeProg
from cvxpy.reductions.flip_objective import FlipObjective
from cvxpy.reductions.solvers.conic_solvers.clarabel_conif import CLARABEL, dims_to_solver_cones
from numpy.typing import NDArray

from trajopt.solvers.conic import KNOWN_CONIC_SOLVERS, ConicOutcome
from trajopt.solvers.cvxpy_backend import STATUS_MAP as CVXPY_STATUS_MAP
from trajopt.status import Status, from_raw

__all__ = [
    "ENABLED",
    "ENV_SWITCH",
    "STATUS_MAP",
    "SUPPORTED_CVXPY",
    "ClarabelDirect",
    "DirectOutcome",
    "UnsupportedProblem",
    "direct_path",
    "direct_solver",
]

#: Environment variable read at import: ``0``/``false``/``no``/``off`` disable the path.
ENV_SWITCH = "TRAJOPT_CLARABEL_DIRECT"
#: Whether :func:`direct_solver` builds fast objects at all (False: callers use CVXPY).
ENABLED: bool = os.environ.get(ENV_SWITCH, "1").strip().lower() not in {"0", "false", "no", "off"}
#: CVXPY versions whose compiled programme this module was written against.
SUPPORTED_CVXPY: tuple[str, ...] = ("1.9.",)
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


class UnsupportedProblem(Exception):
    """The compiled programme is not one this module reproduces (the reason says why)."""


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


def _bits_equal(a: NDArray[Any], b: NDArray[Any]) -> bool:
    """Same shape and the same bits (``-0.0`` is not ``0.0``, NaN equals itself)."""
    a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
    if a.shape != b.shape or a.dtype != b.dtype:
        return False
    if a.dtype.kind == "f":
        return bool(np.array_equal(a.view(np.uint64), b.view(np.uint64)))
    return bool(np.array_equal(a, b))


def _same_csc(mine: sp.csc_array, theirs: Any) -> bool:
    """Whether two CSC matrices hold the same pattern, in the same order, and the same bits."""
    theirs = sp.csc_array(theirs) if not isinstance(theirs, sp.csc_array) else theirs
    return (
        mine.shape == theirs.shape
        and np.array_equal(mine.indptr, theirs.indptr)
        and np.array_equal(mine.indices, theirs.indices)
        and _bits_equal(mine.data, theirs.data)
    )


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
        version = str(cp.__version__)
        if not version.startswith(SUPPORTED_CVXPY):
            raise UnsupportedProblem(f"CVXPY {version}; written for {SUPPORTED_CVXPY}")
        if not problem.is_dpp():
            raise UnsupportedProblem("the problem is not DPP")
        data, chain, inverse = problem.get_problem_data(SOLVER_NAME)
        prog = data.get(cps.PARAM_PROB)
        if not isinstance(prog, ParamConeProg) or not prog.formatted:
            raise UnsupportedProblem("no formatted ParamConeProg in CVXPY's problem data")
        if (prog.lb_tensor is not None or prog.ub_tensor is not None
                or prog.lower_bounds is not None or prog.upper_bounds is not None
                or getattr(prog, "dir_cones", None)):  # fmt: skip
            raise UnsupportedProblem("variable bounds or direct cones in the programme")
        maximize = isinstance(problem.objective, cp.Maximize)
        flips = sum(isinstance(r, FlipObjective) for r in chain.reductions)
        if flips != int(maximize):
            raise UnsupportedProblem("unexpected objective flips in the reduction chain")
        # ``problem.solution.opt_val`` is ``-(obj + d)`` for Maximize (FlipObjective's inverse)
        self._sign = -1.0 if maximize else 1.0
        n = int(prog.x.size)
        self.n_var = n

        # The parameter vector: each original parameter's columns (a reduction that
        # replaced parameters -- DGP's log, complex splits, attribute lowering -- would
        # need its update_parameters, which this path does not run).
        by_id = {p.id: p for p in problem.parameters()}
        size = int(prog.total_param_size)
        if size == 0:
            raise UnsupportedProblem("the problem has no parameters")
        self._vec0 = np.zeros(size + 1)
        slots: list[tuple[cp.Parameter, int, int, tuple[int, ...]]] = []
        for pid, col in prog.param_id_to_col.items():
            if pid == CONSTANT_ID:
                self._vec0[col] = 1.0
                continue
            if pid not in by_id:
                raise UnsupportedProblem("a reduction replaced a parameter")
            p = by_id[pid]
            slots.append((p, int(col), int(p.size), tuple(p.shape)))
        self._slots = tuple(slots)
        self.parameters = tuple(s[0] for s in slots)

        self.variables = tuple(variables)
        cols = []
        for v in self.variables:
            if v.id not in prog.var_id_to_col:
                raise UnsupportedProblem(f"variable {v.name()} is not a column of the programme")
            cols.append((int(prog.var_id_to_col[v.id]), int(v.size), tuple(v.shape)))
        self._cols = tuple(cols)

        # A (and b): ReducedMat's CSR tensor gives the values of a CSC matrix with columns
        # [A | b] and a fixed pattern (problem_data_index); CVXPY hands Clarabel -A.
        red_a = prog.reduced_A
        red_a.cache(False)
        if red_a.problem_data_index is None or red_a.mapping_nonzero is not None:
            raise UnsupportedProblem("A's tensor is not in its reduced form")
        a_ind, a_ptr, a_shape = red_a.problem_data_index
        m = int(a_shape[0])
        if tuple(a_shape) != (m, n + 1):
            raise UnsupportedProblem("A's tensor has an unexpected shape")
        self.n_con = m
        n_a = int(a_ptr[n])  # entries of A; b's follow, in the last column
        tmpl_a = sp.csc_array(
            (np.zeros(n_a), np.asarray(a_ind[:n_a]), np.asarray(a_ptr[: n + 1])), shape=(m, n)
        )
        # index arrays in the dtype scipy picked, so that each solve's matrix reuses them
        self._a_idx = (tmpl_a.indices, tmpl_a.indptr)
        self._b_rows = np.asarray(a_ind[n_a:], dtype=np.intp)

        # P: a CSC pattern from its reduced tensor; Clarabel gets sp.triu(P).tocsc(),
        # whose entries are a fixed selection and order of P's: found once by tagging.
        blocks = [sp.csr_array(prog.q), sp.csr_array(red_a.reduced_mat)]
        if prog.P is not None:
            red_p = prog.reduced_P
            red_p.cache(False)
            if red_p.problem_data_index is None or red_p.mapping_nonzero is not None:
                raise UnsupportedProblem("P's tensor is not in its reduced form")
            p_ind, p_ptr, p_shape = red_p.problem_data_index
            if tuple(p_shape) != (n, n):
                raise UnsupportedProblem("P's tensor has an unexpected shape")
            n_p = int(p_ptr[-1])
            tags = sp.csc_array((np.arange(1.0, n_p + 1.0), p_ind, p_ptr), shape=(n, n))
            upper = sp.triu(tags).tocsc()
            self._p_perm = upper.data.astype(np.intp) - 1
            self._p_idx = (upper.indices, upper.indptr)
            blocks.append(sp.csr_array(red_p.reduced_mat))
        else:  # CVXPY's empty P
            empty = sp.triu(sp.csc_array((n, n))).tocsc()
            self._p_perm = np.zeros(0, dtype=np.intp)
            self._p_idx = (empty.indices, empty.indptr)
        if prog.q.shape[0] != n + 1:
            raise UnsupportedProblem("q's tensor has an unexpected shape")
        # One product gives [q | d | A and b values | P values]: csr_matvec sums each row in
        # its storage order, as CVXPY's own products of these same tensors do.
        self._tensor = sp.vstack(blocks, format="csr")
        if self._tensor.shape[1] != size + 1:
            raise UnsupportedProblem("the tensors' widths differ from the parameter vector")
        self._ranges = (n + 1, n + 1 + n_a, n + 1 + int(red_a.reduced_mat.shape[0]))
        self._cones = dims_to_solver_cones(data[CLARABEL.DIMS])
        self._check_against(data, inverse)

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

    def _param_vector(
        self, values: Mapping[cp.Parameter, Any] | None
    ) -> NDArray[np.float64]:  # fmt: skip
        """CVXPY's parameter vector ``(n_param + 1,)``: each value written column-major
        (``flatten(order="F")``, as ``canonInterface.get_parameter_vector``) into its slice."""
        vec = self._vec0.copy()
        values = values or {}
        for p, col, size, shape in self._slots:
            v = values[p] if p in values else p.value
            if v is None:
                raise ValueError(f"parameter {p.name()} has no value")
            if np.shape(v) != shape:
                raise ValueError(f"parameter {p.name()}: shape {np.shape(v)}, expected {shape}")
            vec[col : col + size].reshape(shape, order="F")[...] = v
        return vec

    def data(
        self, values: Mapping[cp.Parameter, Any] | None = None
    ) -> tuple[sp.csc_array, NDArray, sp.csc_array, NDArray, float]:
        """Clarabel's ``(P upper triangle, q, A, b)`` and the offset ``d`` for ``values``.

        ``values``: ``{Parameter: value}`` in each parameter's shape (one missing: its
        ``.value``). Shapes: ``P (n_var, n_var)``, ``q (n_var,)``, ``A (n_con, n_var)``,
        ``b (n_con,)``.
        """
        n, m = self.n_var, self.n_con
        y = self._tensor @ self._param_vector(values)
        i_a, i_b, i_p = self._ranges
        q = y[:n]
        offset = y[n]
        # CVXPY: A = M[:, :-1] of the CSC [A | b], negated in ConicSolver.apply
        a = sp.csc_array((np.negative(y[i_a:i_b]), *self._a_idx), shape=(m, n))
        # b: M[:, [-1]].toarray(), which adds each entry onto a zero
        b = np.zeros(m)
        b[self._b_rows] += y[i_b:i_p]
        p = sp.csc_array((y[i_p:][self._p_perm], *self._p_idx), shape=(n, n))
        return p, q, a, b, offset

    def _check_against(self, data: Mapping[str, Any], inverse: Sequence[Any]) -> None:
        """Refuse (:class:`UnsupportedProblem`) unless this object's data are CVXPY's."""
        p, q, a, b, offset = self.data()
        theirs_p = data.get(cps.P, sp.csc_array((self.n_var, self.n_var)))
        theirs_offset = np.asarray(inverse[-1][cps.OFFSET], dtype=float)
        same = (
            _same_csc(p, sp.triu(theirs_p).tocsc())
            and _same_csc(a, data[cps.A])
            and _bits_equal(q, np.asarray(data[cps.C], dtype=float))
            and _bits_equal(b, np.asarray(data[cps.B], dtype=float))
            and _bits_equal(np.asarray(offset), theirs_offset.reshape(()))
        )
        if not same:
            raise UnsupportedProblem("the assembled data differ from CVXPY's")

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
                (None,) * len(self._cols), time.perf_counter() - t0, None, None,
                f"{SOLVER_NAME}: {line}".rstrip(),
            )  # fmt: skip
        raw = str(sol.status)
        cvx = CLARABEL.STATUS_MAP.get(raw, cps.SOLVER_ERROR)
        solver_time, iters = float(sol.solve_time), int(sol.iterations)
        value, values, message = math.nan, (None,) * len(self._cols), ""
        if cvx in cps.SOLUTION_PRESENT:
            x = np.asarray(sol.x, dtype=float)
            values = tuple(x[c : c + s].reshape(shape, order="F") for c, s, shape in self._cols)
            value = self._sign * (float(sol.obj_val) + offset)
            value = float(value) if math.isfinite(value) else math.nan
        elif cvx in cps.ERROR:
            cvx, message = "SolverError", f"{SOLVER_NAME}: {_CVXPY_FAILED}"
        return DirectOutcome(
            from_raw(STATUS_MAP, raw), raw, cvx, value, values,
            time.perf_counter() - t0, solver_time, iters, message,
        )  # fmt: skip


def direct_solver(
    problem: cp.Problem, variables: Sequence[cp.Variable]
) -> ClarabelDirect | None:  # fmt: skip
    """A :class:`ClarabelDirect` for ``problem``, or None where it does not apply.

    None when :data:`ENABLED` is off or the compiled programme is not one this module
    reproduces (:class:`UnsupportedProblem`, or CVXPY failing to compile it): the caller
    then solves through :func:`~trajopt.solvers.conic.solve_conic`. ``problem``'s
    parameters must hold values (CVXPY's data for them are the check).
    """
    if not ENABLED:
        return None
    try:
        return ClarabelDirect.from_problem(problem, variables)
    except Exception:  # UnsupportedProblem, or CVXPY internals not as expected
        return None


class _Reusable(Protocol):
    """A subproblem built once per structure that keeps a fast object per solver (as
    :class:`trajopt.formulations.sca.CompiledProgramme` does)."""

    def direct(self, solver: str, build: Any) -> Any: ...


def direct_path(
    sub: _Reusable, solver: str, options: Mapping[str, Any] | None
) -> ClarabelDirect | None:
    """``sub``'s direct CLARABEL object (built once per structure), or None: another solver,
    the path switched off (:data:`ENABLED`), a programme it does not reproduce, or options
    Clarabel does not take as they are (those go through CVXPY, which reports them as it
    always has). Hold the subproblem's lock."""
    if solver != SOLVER_NAME or not ENABLED:
        return None
    direct = sub.direct(solver, direct_solver)
    return direct if direct is not None and direct.accepts_options(options) else None
