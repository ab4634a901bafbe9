"""HiGHS re-solved straight from CVXPY's compiled parametric programme.

After CVXPY's first compilation of a DPP problem, each ``problem.solve`` still runs its
per-solve path (validation of every ``Parameter.value``, ``apply_parameters``, HiGHS's
interface, which builds the integrality list column by column on every call, and the
inversion of the solution through the reduction chain); on the MIP method's paper-size
problem that is about as long as HiGHS.

:class:`HighsDirect` assembles ``(c, d, A, b)`` of ``min c'x + d, A x + s = b`` (``s`` in
the zero and nonnegative cones) from the parameter values with
:class:`~trajopt.solvers.cvxpy_compiled.CompiledData` (CVXPY's numbers bit for bit), and
does once what ``HIGHS.solve_via_data`` redoes per call: the rows' split into equalities
and inequalities, the constant column bounds and the integrality. HiGHS then receives
the same model, the same options in the same order and the same MIP start (trajopt's
``HighsMipStart``) as through ``problem.solve(solver=HighsMipStart(), ...)``, and returns
the same solution; :meth:`HighsDirect.from_problem` checks the data and the model HiGHS
holds before it hands the object out. CVXPY stays the only statement of the model.

Where the compiled programme is not one it reproduces
(:class:`~trajopt.solvers.cvxpy_compiled.UnsupportedProblem`; here also cones other than
the zero and nonnegative ones), :func:`direct_solver` returns None and the caller solves
through :func:`trajopt.solvers.cvxpy_backend.solve_cvxpy`'s CVXPY path. Neither does it
take options it cannot pass as CVXPY would (``highs_options``, ``write_model_file``,
nested mappings, CVXPY's own keywords): :meth:`HighsDirect.backend_solve` returns None
for those. :meth:`HighsDirect.solve` never raises on a solver failure.

What it does not reproduce, since trajopt reads none of it: the constraints' dual values
of an LP (CVXPY stores them on the constraints), ``problem.status`` / ``problem.value`` /
``problem.solver_stats`` (the result carries them), and CVXPY's solver cache.

Switch: the direct backends' one, :data:`trajopt.solvers.cvxpy_compiled.ENABLED`, from
the environment variable ``TRAJOPT_DIRECT_BACKENDS`` at import (``0``, ``false``, ``no`` or
``off`` turn it off) and looked up at each use: off, :func:`direct_solver` gives None
everywhere and CVXPY solves.
"""

from __future__ import annotations

import functools
import math
import threading
import time
import weakref
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import highspy
import numpy as np
import scipy.sparse as sp
from cvxpy import settings as cps
from cvxpy.reductions.solvers.conic_solvers.conic_solver import dims_to_solver_dict
from cvxpy.reductions.solvers.conic_solvers.highs_conif import HIGHS as CvxpyHighs
from numpy.typing import ArrayLike, NDArray

from trajopt.solvers import cvxpy_compiled
from trajopt.solvers.cvxpy_backend import (
    MIN_SOLVER_TIME_S,
    BackendResult,
    HighsMipStart,
    _silence_highs_banner,
    highs_stats,
)
from trajopt.solvers.cvxpy_compiled import CompiledData, UnsupportedProblem, bits_equal
from trajopt.status import Status, from_raw
from trajopt.util.caches import register

__all__ = [
    "STATUS_MAP",
    "DirectOutcome",
    "HighsDirect",
    "UnsupportedProblem",
    "direct_for",
    "direct_path",
    "direct_solver",
]


#: HiGHS's ``HighsModelStatus`` names to trajopt's statuses: CVXPY's ``HIGHS.STATUS_MAP``
#: read through :data:`trajopt.solvers.cvxpy_backend.STATUS_MAP`; a name CVXPY does not map
#: (``kInterrupt``, ``kMemoryLimit``, ``kUnknown``, ...) makes CVXPY raise, a solver error.
STATUS_MAP: dict[str, Status] = {
    "kNotset": Status.SOLVER_ERROR,
    "kModelError": Status.SOLVER_ERROR,
    "kSolveError": Status.SOLVER_ERROR,
    "kOptimal": Status.OPTIMAL,
    "kInfeasible": Status.INFEASIBLE,
    "kUnboundedOrInfeasible": Status.INFEASIBLE,
    "kUnbounded": Status.UNBOUNDED,
    "kObjectiveBound": Status.USER_LIMIT,
    "kObjectiveTarget": Status.USER_LIMIT,
    "kTimeLimit": Status.USER_LIMIT,
    "kIterationLimit": Status.USER_LIMIT,
    "kSolutionLimit": Status.USER_LIMIT,
}
#: Keys ``problem.solve`` consumes itself, or that CVXPY's HiGHS interface treats other
#: than by ``setOptionValue``: options with them go through CVXPY.
_NOT_DIRECT = frozenset({
    "highs_options", "write_model_file", "warm_start", "verbose", "bibtex", "gp", "qcp",
    "requires_grad", "enforce_dpp", "ignore_dpp", "canon_backend", "nlp",
})  # fmt: skip


@dataclass(frozen=True)
class DirectOutcome:
    """One direct HiGHS solve.

    Attributes
    ----------
    status : Status
        Through :data:`STATUS_MAP` (SOLVER_ERROR where CVXPY's solve would raise).
    raw_status : str
        ``problem.status`` as CVXPY would set it (``HIGHS.STATUS_MAP``), or the name of
        the exception ``problem.solve`` would raise (``SolverError``, ``ValueError``).
    model_status : str
        HiGHS's ``HighsModelStatus`` name ("" when HiGHS did not run).
    opt_val : float
        CVXPY's ``problem.solution.opt_val``: HiGHS's objective plus the constant offset,
        in the problem's own sense (``Maximize`` included); ``nan`` without a solution
        (``problem.value`` is the objective re-evaluated at the solution:
        :meth:`HighsDirect.backend_solve`).
    values : tuple of ndarray or None
        The value of each of :attr:`HighsDirect.variables`, in its shape, as CVXPY's
        inversion gives it; None without a solution.
    info : highspy.HighsInfo or None
        HiGHS's ``getInfo()`` (``problem.solver_stats.extra_stats``).
    iterations : int or None
        CVXPY's ``num_iters`` (the sum of HiGHS's iteration counts), with a solution.
    time : float [s]
        Wall time of :meth:`HighsDirect.solve`.
    solver_time : float [s] or None
        HiGHS's ``getRunTime()``.
    message : str
        One line, as ``solve_cvxpy`` words CVXPY's exception (without the solver's name);
        empty unless the solve failed.
    """

    status: Status
    raw_status: str
    model_status: str
    opt_val: float
    values: tuple[NDArray[np.float64], ...] | None
    info: Any
    iterations: int | None
    time: float
    solver_time: float | None
    message: str = ""


def _lp_fields(lp: Any) -> dict[str, NDArray[Any]]:
    """Every field of a ``highspy.HighsLp`` that a model passed to HiGHS sets, as arrays."""
    m = lp.a_matrix_
    out = {
        "dims": np.array([lp.num_col_, lp.num_row_, m.num_col_, m.num_row_]),
        "kinds": np.array([int(lp.sense_), int(m.format_)]),
        "offset": np.array(float(lp.offset_)),
        "integrality": np.array([int(v) for v in lp.integrality_], dtype=np.int64),
    }
    for name in ("col_cost_", "col_lower_", "col_upper_", "row_lower_", "row_upper_"):
        out[name] = np.array(getattr(lp, name), dtype=float)
    out["start"] = np.array(m.start_, dtype=np.int64)
    out["index"] = np.array(m.index_, dtype=np.int64)
    out["value"] = np.array(m.value_, dtype=float)
    return out


class HighsDirect:
    """HiGHS on a DPP problem's compiled programme, without CVXPY's per-solve path.

    Build with :meth:`from_problem` (or :func:`direct_solver`, which gives None where this
    path does not apply). Immutable once built (but for a reference to the last solve's
    ``Highs``) and every solve allocates its own model and solver, so :meth:`solve` may
    run from several threads at once; it never touches the
    ``cvxpy.Problem`` (:meth:`backend_solve` does, as CVXPY's solve would).

    Attributes
    ----------
    parameters : tuple of cvxpy.Parameter
        Those the compiled programme reads, in the order of its parameter vector.
    variables : tuple of cvxpy.Variable
        Every variable of the problem (``problem.variables()``), whose values
        :meth:`solve` returns.
    n_var, n_con : int
        Columns and rows of HiGHS's model.
    is_mip : bool
        Whether some column is integer.
    """

    def __init__(self, problem: cp.Problem, solver: Any = None) -> None:
        solver = HighsMipStart() if solver is None else solver
        if not isinstance(solver, HighsMipStart):
            raise UnsupportedProblem("only trajopt's HighsMipStart interface is reproduced")
        self._solver_name = solver.name()
        # CVXPY's unpack sets every variable of the problem from the solver's x.
        self._prog = CompiledData(
            problem, solver, problem.variables(), quadratic=False, constant_bounds=True
        )
        prog = self._prog
        self.parameters, self.variables = prog.parameters, prog.variables
        self.n_var, self.n_con = n, m = prog.n_var, prog.n_con
        data = prog.data
        tmpl_a = prog.a_template
        n_a = int(tmpl_a.nnz)

        # Rows: the zero cone's (equalities), then the nonnegative cone's (A x <= b).
        dims = dims_to_solver_dict(data[cps.DIMS])
        n_eq, n_leq = int(dims[cps.EQ_DIM]), int(dims[cps.LEQ_DIM])
        others = (dims.get(k) for k in (cps.SOC_DIM, cps.PSD_DIM, cps.EXP_DIM, "p3"))
        if n_eq + n_leq != m or any(others):
            raise UnsupportedProblem("cones other than the zero and nonnegative ones")
        self._n_eq, self._n_leq = n_eq, n_leq

        # Column bounds and integrality are constants of the programme: what
        # HIGHS.solve_via_data derives from them on every call is done once here.
        inf = highspy.kHighsInf
        c0 = np.asarray(data[cps.C])
        lb, ub = data[cps.LOWER_BOUNDS], data[cps.UPPER_BOUNDS]
        col_lower = np.full(n, -inf, dtype=c0.dtype) if lb is None else np.array(lb)
        col_upper = np.full(n, inf, dtype=c0.dtype) if ub is None else np.array(ub)
        bool_idx = list(data[cps.BOOL_IDX])
        int_idx = list(data[cps.INT_IDX])
        self.is_mip = bool(bool_idx or int_idx)
        self._integrality: NDArray[np.int32] | None = None
        if self.is_mip:
            kinds = np.zeros(n, dtype=np.int32)  # HighsVarType: 0 continuous, 1 integer
            kinds[np.asarray(bool_idx + int_idx, dtype=np.intp)] = int(
                highspy.HighsVarType.kInteger
            )
            self._integrality = kinds
            if bool_idx:
                mask = np.array(bool_idx, dtype=int)
                col_lower[mask] = np.maximum(col_lower[mask], 0)
                col_upper[mask] = np.minimum(col_upper[mask], 1)
        if n_a > np.iinfo(np.int32).max:
            raise UnsupportedProblem("more nonzeros than HiGHS's 32-bit indices hold")
        # HiGHS's own index type, converted once (its array overload of passModel takes
        # the column starts without the last, which is the number of nonzeros)
        self._start32 = np.ascontiguousarray(tmpl_a.indptr[:-1], dtype=np.int32)
        self._index32 = np.ascontiguousarray(tmpl_a.indices, dtype=np.int32)
        self._col_lower, self._col_upper = col_lower, col_upper
        self._last: Any = None  # the last solve's Highs instance (see solve)
        prog.check()
        self._check_model()

    @classmethod
    def from_problem(cls, problem: cp.Problem, solver: Any = None) -> HighsDirect:
        """Build from a DPP ``problem`` whose parameters hold values.

        Calls ``problem.get_problem_data(solver)`` (CVXPY's cached canonicalisation after
        the first; ``solver`` a :class:`~trajopt.solvers.cvxpy_backend.HighsMipStart`,
        a new one by default), then checks that the data this object assembles from the
        current parameter values are CVXPY's, bit for bit.

        Raises
        ------
        UnsupportedProblem
            Where this path does not reproduce CVXPY's (the message says why).
        """
        return cls(problem, solver)

    # -- data -------------------------------------------------------------------------

    def data(
        self, values: Mapping[cp.Parameter, Any] | None = None
    ) -> tuple[NDArray[np.float64], sp.csc_array, NDArray[np.float64], float]:
        """CVXPY's ``(c, A, b)`` (``data["c"]``, ``data["A"]``, ``data["b"]``) and offset ``d``
        (:meth:`~trajopt.solvers.cvxpy_compiled.CompiledData.assemble`).

        ``values``: ``{Parameter: value}`` in each parameter's shape (one missing: its
        ``.value``). Shapes: ``c (n_var,)``, ``A (n_con, n_var)``, ``b (n_con,)``.
        """
        _, c, a, b, offset = self._prog.assemble(values)
        return c, a, b, offset

    def _model(self, values: Mapping[cp.Parameter, Any] | None) -> tuple[Any, float]:
        """What ``passModel`` receives for these values, and CVXPY's objective offset ``d``.

        For a MIP the arrays of ``Highs.passModel``'s array overload (one call, no
        element-wise conversion: the model HiGHS then holds is the ``HighsLp`` that
        HIGHS.solve_via_data fills, field by field, which :meth:`_check_model` verifies
        when the object is built); for an LP that ``highspy.HighsModel`` itself (the array
        overload would store an all-continuous integrality where CVXPY leaves none).
        """
        c, a, b, offset = self.data(values)
        if self._integrality is not None:
            arrays = (
                self.n_var, self.n_con, int(a.nnz), int(highspy.MatrixFormat.kColwise),
                int(highspy.ObjSense.kMinimize), 0.0, c, self._col_lower, self._col_upper,
                self._row_lower(b), b, self._start32, self._index32, a.data, self._integrality,
            )  # fmt: skip
            return arrays, offset
        return self._cvxpy_model(c, a, b), offset

    def _row_lower(self, b: NDArray[np.float64]) -> NDArray[np.float64]:
        """The rows' lower bounds: ``b`` on the equalities, ``-inf`` on ``A x <= b``."""
        return np.concatenate([b[: self._n_eq], -highspy.kHighsInf * np.ones(self._n_leq)])

    def _cvxpy_model(
        self, c: NDArray[np.float64], a: sp.csc_array, b: NDArray[np.float64],
        integrality: list[Any] | None = None,
    ) -> Any:  # fmt: skip
        """The ``highspy.HighsModel`` HIGHS.solve_via_data fills, field by field."""
        model = highspy.HighsModel()
        lp = model.lp_
        lp.num_col_ = self.n_var
        lp.num_row_ = self.n_con
        lp.offset_ = 0  # the offset is CVXPY's (added back on the way out)
        lp.col_cost_ = c
        lp.row_lower_ = self._row_lower(b)
        lp.row_upper_ = b
        matrix = lp.a_matrix_
        matrix.format_ = highspy.MatrixFormat.kColwise
        # lists: highspy converts them to its vectors several times faster than arrays
        matrix.start_ = a.indptr.tolist()
        matrix.index_ = a.indices.tolist()
        matrix.value_ = a.data.tolist()
        if integrality is not None:
            lp.integrality_ = integrality
        lp.col_lower_ = self._col_lower  # copied into HiGHS's own vectors
        lp.col_upper_ = self._col_upper
        return model

    @staticmethod
    def _pass(h: Any, model: Any) -> Any:
        """``h.passModel`` with what :meth:`_model` gave."""
        return h.passModel(*model) if isinstance(model, tuple) else h.passModel(model)

    def _check_model(self) -> None:
        """Refuse unless the model HiGHS holds after :meth:`_pass` is, field by field, the
        one it holds after CVXPY's ``HighsModel`` (a MIP's; an LP's goes that way)."""
        if self._integrality is None:
            return
        c, a, b, _ = self.data()
        kinds = (highspy.HighsVarType.kContinuous, highspy.HighsVarType.kInteger)
        model = self._cvxpy_model(c, a, b, [kinds[k] for k in self._integrality.tolist()])
        _silence_highs_banner()
        held = []
        for route in (model, self._model(None)[0]):
            h = highspy.Highs()
            h.setOptionValue("output_flag", False)
            if self._pass(h, route) != highspy.HighsStatus.kOk:
                raise UnsupportedProblem("HiGHS refused the model")
            held.append(_lp_fields(h.getLp()))
        if held[0].keys() != held[1].keys() or not all(
            bits_equal(held[0][k], held[1][k]) for k in held[0]
        ):
            raise UnsupportedProblem("HiGHS holds another model through the array route")

    def _start_vector(self, start: Mapping[cp.Variable, ArrayLike]) -> NDArray[np.float64]:
        """``HighsMipStart``'s start: each variable's value column-major at its columns."""
        vec = np.zeros(self.n_var)
        for var, value in start.items():
            col = self._prog.var_cols.get(var.id)
            if col is None:  # not a column of the programme: nothing to set
                continue
            vec[col : col + var.size] = np.asarray(value, dtype=float).ravel(order="F")
        return vec

    # -- solve ------------------------------------------------------------------------

    def solve(
        self,
        param_values: Mapping[cp.Parameter, Any] | None = None,
        *,
        deadline: float | None = None,
        time_limit: float | None = None,
        mip_rel_gap: float | None = None,
        mip_start: Mapping[cp.Variable, ArrayLike] | None = None,
        verbose: bool = False,
        options: Mapping[str, Any] | None = None,
    ) -> DirectOutcome:
        """Solve for ``param_values``; never raises on a solver failure.

        The same as ``problem.solve(solver=HighsMipStart(), verbose=verbose, **opts)``
        with ``opts = {"mip_rel_gap": mip_rel_gap, "time_limit": time_limit, **options,
        "mip_start": mip_start, "deadline": deadline}`` (None entries left out), which is
        the order in which ``solve_cvxpy`` builds them.

        Parameters
        ----------
        param_values : mapping of cvxpy.Parameter to array_like, optional
            Each parameter's value in its shape (not validated as ``Parameter.value``'s
            setter does); one missing: its ``.value``.
        deadline : float, optional
            ``time.perf_counter()`` by which HiGHS must stop: its ``time_limit`` becomes
            the smaller of ``time_limit`` and what is left when the model is handed over
            (at least :data:`~trajopt.solvers.cvxpy_backend.MIN_SOLVER_TIME_S`).
        time_limit : float [s], optional
        mip_rel_gap : float, optional
        mip_start : mapping of cvxpy.Variable to array_like, optional
            Passed to ``Highs.setSolution`` (variables not named get 0).
        verbose : bool
            CVXPY's ``verbose`` (HiGHS's ``log_to_console``, set before ``options``).
        options : mapping, optional
            HiGHS options by name, in the order they are set (see :meth:`accepts_options`).

        Raises
        ------
        ValueError
            For a parameter without a value or of the wrong shape (bad input, before any
            solve).
        """
        t0 = time.perf_counter()
        opts: dict[str, Any] = {} if mip_rel_gap is None else {"mip_rel_gap": mip_rel_gap}
        if time_limit is not None:
            opts["time_limit"] = time_limit
        opts.update(options or {})
        model, offset = self._model(param_values)
        # HighsMipStart.solve_via_data: the banner, the deadline, the start
        if not (verbose or opts.get("log_to_console")):
            _silence_highs_banner()
        if deadline is not None:
            left = deadline - time.perf_counter()
            opts["time_limit"] = min(
                float(opts.get("time_limit", math.inf)), max(left, MIN_SOLVER_TIME_S)
            )
        h = highspy.Highs()
        h.setOptionValue("log_to_console", verbose)
        for name, value in opts.items():
            if h.setOptionValue(name, value) == highspy.HighsStatus.kError:
                msg = f"HIGHS returned status kError for option (name, value): ({name}, {value})"
                return self._failed("ValueError", "", msg, t0)
        self._pass(h, model)
        if mip_start:
            sol = highspy.HighsSolution()
            sol.col_value = self._start_vector(mip_start)
            sol.value_valid = True
            h.setSolution(sol)
        try:
            h.run()
            # Kept until the next solve, as CVXPY's solver cache keeps its last solver:
            # freeing HiGHS's buffers at once and allocating them afresh for the next
            # model made run() measurably slower (about 15-30% at paper size).
            self._last = h
            solution, info = h.getSolution(), h.getInfo()
            model_status, run_time = h.getModelStatus().name, float(h.getRunTime())
        except ValueError as exc:  # CVXPY: SolverError(exc)
            return self._failed("SolverError", "", str(exc), t0)
        raw = CvxpyHighs.STATUS_MAP.get(model_status, cps.UNKNOWN)
        if raw in cps.ERROR:
            msg = (
                f"Solver '{self._solver_name}' failed. Try another solver, or solve with "
                "verbose=True for more information."
            )
            return self._failed("SolverError", model_status, msg, t0, info, run_time)
        if raw not in cps.SOLUTION_PRESENT and raw not in cps.INF_OR_UNB:
            # CVXPY's unpack raises ValueError("Cannot unpack invalid solution: ...")
            msg = f"Cannot unpack invalid solution: HiGHS model status {model_status}"
            return self._failed("ValueError", model_status, msg, t0, info, run_time)
        values, opt_val, iters = None, math.nan, None
        if raw in cps.SOLUTION_PRESENT:
            x = np.array(solution.col_value)
            try:  # CVXPY's inversion: an empty col_value fails the reshape
                values = self._prog.unpack(x)
            except ValueError as exc:
                return self._failed("ValueError", model_status, str(exc), t0, info, run_time)
            opt_val = self._prog.sign * (info.objective_function_value + offset)
            iters = int(
                info.ipm_iteration_count + info.crossover_iteration_count
                + info.pdlp_iteration_count + info.qp_iteration_count
                + info.simplex_iteration_count
            )  # fmt: skip
        return DirectOutcome(
            from_raw(STATUS_MAP, model_status), raw, model_status, float(opt_val), values,
            info, iters, time.perf_counter() - t0, run_time,
        )  # fmt: skip

    def _failed(
        self, raw: str, model_status: str, message: str, t0: float,
        info: Any = None, run_time: float | None = None,
    ) -> DirectOutcome:  # fmt: skip
        line = (message.strip().splitlines() or [""])[0]
        return DirectOutcome(
            Status.SOLVER_ERROR, raw, model_status, math.nan, None, info, None,
            time.perf_counter() - t0, run_time, line,
        )  # fmt: skip

    # -- solve_cvxpy's fast path --------------------------------------------------------

    @staticmethod
    def accepts_options(opts: Mapping[str, Any]) -> bool:
        """Whether ``opts`` (``problem.solve``'s keywords) are passed exactly as CVXPY would:
        plain ``setOptionValue`` names and values, ``mip_start`` and ``deadline``."""
        return not any(
            k in _NOT_DIRECT or isinstance(v, Mapping)
            for k, v in opts.items()
            if k not in ("mip_start", "deadline")
        )

    def backend_solve(
        self, problem: cp.Problem, opts: Mapping[str, Any], t0: float, solver_name: str
    ) -> BackendResult | None:
        """``solve_cvxpy``'s result for ``problem.solve(solver=HighsMipStart(), **opts)``.

        ``opts`` as ``solve_cvxpy`` builds them (HiGHS options in order, then
        ``mip_start`` and ``deadline``); ``t0`` the call's start (``perf_counter``), from
        which ``solve_time`` counts; ``solver_name`` the backend's name for messages.
        Reads the parameter values CVXPY would read (their ``.value``) and, as CVXPY's
        unpack, stores each variable's value (None when infeasible or unbounded) and
        re-evaluates the objective there (``problem.value``). None, with nothing done,
        for options this path does not pass (:meth:`accepts_options`).
        """
        if not self.accepts_options(opts):
            return None
        options = dict(opts)
        start = options.pop("mip_start", None)
        deadline = options.pop("deadline", None)
        out = self.solve(deadline=deadline, mip_start=start, options=options)
        passed = bool(start)
        if out.status is Status.SOLVER_ERROR and out.values is None and out.message:
            return BackendResult(
                Status.SOLVER_ERROR, out.raw_status, None, time.perf_counter() - t0,
                mip_start_passed=passed, message=f"{solver_name}: {out.message}",
            )  # fmt: skip
        value: float | None = None
        if out.values is not None:
            for var, val in zip(self.variables, out.values, strict=True):
                var.save_value(val)
            value = problem.objective.value  # CVXPY's unpack: problem.value
        else:  # infeasible or unbounded: CVXPY clears the variables
            for var in self.variables:
                var.save_value(None)
        elapsed = time.perf_counter() - t0
        maximize = self._prog.sign < 0
        stats = highs_stats(out.info if out.values is not None else None, value, maximize)
        value = float(value) if value is not None and np.isfinite(value) else None
        iters = out.iterations
        return BackendResult(
            out.status, out.raw_status, value, elapsed,
            iterations=None if iters is None or iters < 0 else int(iters),
            mip_start_passed=passed, **stats,
        )  # fmt: skip


def direct_solver(problem: cp.Problem, solver: Any = None) -> HighsDirect | None:
    """A :class:`HighsDirect` for ``problem``, or None where it does not apply.

    None when the direct backends are switched off
    (:data:`~trajopt.solvers.cvxpy_compiled.ENABLED`) or the compiled programme is not one
    this module reproduces (:class:`UnsupportedProblem`, or CVXPY failing to compile it).
    ``problem``'s parameters must hold values (CVXPY's data for them are the check).
    """
    if not cvxpy_compiled.ENABLED:
        return None
    try:
        return HighsDirect.from_problem(problem, solver)
    except Exception:  # UnsupportedProblem, or CVXPY internals not as expected
        return None


#: One entry per problem, by ``id``: a weak reference (it tells a live problem from a dead
#: one whose id was reused) and the direct object, None while the problem has had only
#: its first solve (CVXPY's) or when it is not supported, with whether it was built. A dead
#: problem's entry leaves with it; past :data:`CACHE_SIZE` live ones, the least recently
#: solved leaves (its next solve is CVXPY's again, the same result).
_CACHE: OrderedDict[int, tuple[weakref.ref[cp.Problem], HighsDirect | None, bool]] = OrderedDict()
_CACHE_LOCK = threading.Lock()
#: Live problems kept (why: in the registry entry below).
CACHE_SIZE = 64


def _clear_cache() -> None:
    with _CACHE_LOCK:
        _CACHE.clear()


register(
    f"{__name__}._CACHE", CACHE_SIZE,
    "4 x the 16 programmes (a MIP and its LP relaxation) of formulation_for's 8 formulations",
    _CACHE, _clear_cache, _CACHE.__len__,
)  # fmt: skip


def direct_for(problem: cp.Problem, solver: Any = None) -> HighsDirect | None:
    """``problem``'s :class:`HighsDirect`, built at its second solve and kept; None at the
    first (CVXPY's solve compiles the problem, and a problem solved once pays no build
    check), when the direct backends are switched off
    (:data:`~trajopt.solvers.cvxpy_compiled.ENABLED`), or when the problem is not supported
    (remembered: CVXPY's path at once next time). The caller holds whatever lock guards
    the problem's parameters (they are read to build it)."""
    if not cvxpy_compiled.ENABLED:
        return None
    key = id(problem)
    with _CACHE_LOCK:
        hit = _CACHE.get(key)
        if hit is None or hit[0]() is not problem:
            ref = weakref.ref(problem, functools.partial(_forget, key))
            _CACHE[key] = (ref, None, False)
            _CACHE.move_to_end(key)
            while len(_CACHE) > CACHE_SIZE:
                _CACHE.popitem(last=False)
            return None
        _CACHE.move_to_end(key)
    if hit[2]:
        return hit[1]
    direct = direct_solver(problem, solver)
    with _CACHE_LOCK:
        if key in _CACHE and _CACHE[key][0] is hit[0]:  # not cleared or evicted meanwhile
            _CACHE[key] = (hit[0], direct, True)
    return direct


def _forget(
    key: int,
    ref: weakref.ref[cp.Problem],
    table: OrderedDict[int, Any] = _CACHE,
    lock: threading.Lock = _CACHE_LOCK,
) -> None:
    """Drop a dead problem's entry (not a newer problem's that reused its id). The table
    and its lock are bound here: a problem that outlives this module's globals (the
    registry of caches holds the formulations until the interpreter's very end) still
    finds them."""
    with lock:
        if key in table and table[key][0] is ref:
            del table[key]


def direct_path(
    problem: cp.Problem, backend: Any
) -> Callable[[dict[str, Any], float], BackendResult | None] | None:
    """The ``direct=`` hook of :func:`~trajopt.solvers.cvxpy_backend.solve_cvxpy` for
    ``problem`` solved by ``backend`` (a :class:`~trajopt.solvers.cvxpy_backend.MIPSolver`),
    or None: another solver than HiGHS through ``HighsMipStart``, the path switched off
    (:data:`~trajopt.solvers.cvxpy_compiled.ENABLED`), or a problem it does not reproduce.
    Hold the problem's lock."""
    if not cvxpy_compiled.ENABLED or not isinstance(backend.solver, HighsMipStart):
        return None
    direct = direct_for(problem, backend.solver)
    if direct is None:
        return None
    return functools.partial(direct.backend_solve, problem, solver_name=backend.name)
