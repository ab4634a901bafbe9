"""CVXPY's compiled parametric programme of a DPP problem, read once for a direct backend.

A DPP ``cvxpy.Problem`` is canonicalised by CVXPY once into a ``ParamConeProg``: sparse
tensors that map the parameter vector (every parameter's values, column-major, and a
trailing 1) affinely onto the data ``(P, q, d, A, b)`` a conic solver receives.
:class:`CompiledData` keeps those tensors stacked into one CSR matrix, with the fixed
sparsity patterns CVXPY gives ``A``, ``b`` and the upper triangle of ``P``, the columns of
the variables and the objective's sign, and assembles the data for given parameter values
with one sparse product, repeating CVXPY 1.9's own operations (``ConicSolver.apply``,
``ParamConeProg.apply_parameters``, ``canonInterface.get_matrix_from_tensor``) so that
the numbers are CVXPY's, bit for bit (:meth:`CompiledData.check` verifies it). What the
direct backends (:mod:`trajopt.solvers.clarabel_direct`, :mod:`trajopt.solvers.highs_direct`)
share is here; each adds its solver's own hand-over.

It reads CVXPY internals, so it refuses (:class:`UnsupportedProblem`) what it was not
written for: another CVXPY version than :data:`SUPPORTED_CVXPY`, a problem that is not DPP,
parameters or variables replaced by a reduction, parametric variable bounds, direct cones.
A refusal is never an error: the backend's caller solves through CVXPY's own parametrised
path (``problem.solve`` on the same DPP problem, built once), which gives the same result.

Switch: :data:`ENABLED`, from the environment variable :data:`ENV_SWITCH`
(``TRAJOPT_DIRECT_BACKENDS``) at import; ``0``, ``false``, ``no`` or ``off`` turn every
direct backend off (both then build nothing and CVXPY solves); tests and benchmarks may
set it at run time. What they buy is measured by ``benchmarks/bench_sca.py --cvxpy-path``
and ``benchmarks/bench_mip.py --direct-ab`` (the numbers: ``docs/sca.md``,
``docs/methods.md``).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import cvxpy as cp
import numpy as np
import scipy.sparse as sp
from cvxpy import settings as cps
from cvxpy.lin_ops.lin_op import CONSTANT_ID
from cvxpy.reductions.dcp2cone.cone_matrix_stuffing import ParamConeProg
from cvxpy.reductions.flip_objective import FlipObjective
from numpy.typing import NDArray

__all__ = [
    "ENABLED",
    "ENV_SWITCH",
    "SUPPORTED_CVXPY",
    "CompiledData",
    "UnsupportedProblem",
    "bits_equal",
    "same_csc",
    "version_supported",
]

#: CVXPY versions whose compiled programme this module was written against (and tested
#: with); on any other, every direct backend steps aside for CVXPY's own path.
SUPPORTED_CVXPY: tuple[str, ...] = ("1.9.",)
#: The environment variable of the direct backends' one switch, read at import.
ENV_SWITCH = "TRAJOPT_DIRECT_BACKENDS"
#: Whether the direct backends build their objects at all (False: CVXPY solves every
#: problem); off when :data:`ENV_SWITCH` says ``0``, ``false``, ``no`` or ``off``.
ENABLED: bool = os.environ.get(ENV_SWITCH, "1").strip().lower() not in {"0", "false", "no", "off"}


def version_supported(version: str | None = None) -> bool:
    """Whether CVXPY ``version`` (default: the one installed) is one of
    :data:`SUPPORTED_CVXPY`; on any other every direct backend refuses."""
    return str(cp.__version__ if version is None else version).startswith(SUPPORTED_CVXPY)


class UnsupportedProblem(Exception):
    """The compiled programme is not one a direct backend reproduces (the reason says why)."""


def bits_equal(a: NDArray[Any], b: NDArray[Any]) -> bool:
    """Same shape, dtype and bits (``-0.0`` is not ``0.0``, NaN equals itself)."""
    a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
    if a.shape != b.shape or a.dtype != b.dtype:
        return False
    if a.dtype.kind == "f":
        return bool(np.array_equal(a.view(np.uint64), b.view(np.uint64)))
    return bool(np.array_equal(a, b))


def same_csc(mine: sp.csc_array, theirs: Any) -> bool:
    """Whether two CSC matrices hold the same pattern, in the same order, and the same bits."""
    theirs = sp.csc_array(theirs) if not isinstance(theirs, sp.csc_array) else theirs
    return (
        mine.shape == theirs.shape
        and np.array_equal(mine.indptr, theirs.indptr)
        and np.array_equal(mine.indices, theirs.indices)
        and bits_equal(mine.data, theirs.data)
    )


class CompiledData:
    """The compiled programme of one DPP problem for one solver, and its data for any
    parameter values.

    Parameters
    ----------
    problem
        DPP, its parameters holding values.
    solver
        What ``problem.get_problem_data`` takes (a name or a CVXPY solver object).
    variables
        Those whose values :meth:`unpack` reads from the solver's ``x``.
    quadratic
        Whether a quadratic objective (``P``) is reproduced; else one refuses.
    constant_bounds
        Whether constant variable bounds may be in the programme (the caller hands them
        over); parametric ones are always refused.

    Attributes
    ----------
    data, inverse
        CVXPY's ``get_problem_data`` output at build (the dims, bounds, integrality and
        offset a backend reads).
    parameters : tuple of cvxpy.Parameter
        Those the compiled programme reads, in the order of its parameter vector.
    variables : tuple of cvxpy.Variable
    var_cols : dict of int to int
        Each variable id's first column in ``x``.
    n_var, n_con : int
        Columns of ``x`` and rows of ``A``.
    sign : float
        ``-1`` for ``Maximize`` (``problem.solution.opt_val = -(obj + d)``), else ``1``.
    """

    def __init__(
        self,
        problem: cp.Problem,
        solver: Any,
        variables: Sequence[cp.Variable],
        *,
        quadratic: bool,
        constant_bounds: bool,
    ) -> None:
        if not version_supported():
            raise UnsupportedProblem(f"CVXPY {cp.__version__}; written for {SUPPORTED_CVXPY}")
        if not problem.is_dpp():
            raise UnsupportedProblem("the problem is not DPP")
        data, chain, inverse = problem.get_problem_data(solver)
        self.data, self.inverse = data, inverse
        prog = data.get(cps.PARAM_PROB)
        if not isinstance(prog, ParamConeProg) or not prog.formatted:
            raise UnsupportedProblem("no formatted ParamConeProg in CVXPY's problem data")
        if prog.lb_tensor is not None or prog.ub_tensor is not None:
            raise UnsupportedProblem("parametric variable bounds in the programme")
        if not constant_bounds and (prog.lower_bounds is not None or prog.upper_bounds is not None):
            raise UnsupportedProblem("variable bounds in the programme")
        if getattr(prog, "dir_cones", None):
            raise UnsupportedProblem("direct cones in the programme")
        if prog.P is not None and not quadratic:
            raise UnsupportedProblem("a quadratic objective")
        maximize = isinstance(problem.objective, cp.Maximize)
        flips = sum(isinstance(r, FlipObjective) for r in chain.reductions)
        if flips != int(maximize):
            raise UnsupportedProblem("unexpected objective flips in the reduction chain")
        self.sign = -1.0 if maximize else 1.0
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
        self.var_cols = {int(k): int(c) for k, c in prog.var_id_to_col.items()}

        # A (and b): ReducedMat's CSR tensor gives the values of a CSC matrix with columns
        # [A | b] and a fixed pattern (problem_data_index); CVXPY hands the solver -A.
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
        self.a_template = sp.csc_array(
            (np.zeros(n_a), np.asarray(a_ind[:n_a]), np.asarray(a_ptr[: n + 1])), shape=(m, n)
        )
        # index arrays in the dtype scipy picked, so that each solve's matrix reuses them
        self._a_idx = (self.a_template.indices, self.a_template.indptr)
        self._b_rows = np.asarray(a_ind[n_a:], dtype=np.intp)

        # P: a CSC pattern from its reduced tensor; the solver gets sp.triu(P).tocsc(),
        # whose entries are a fixed selection and order of P's: found once by tagging.
        blocks = [sp.csr_array(prog.q), sp.csr_array(red_a.reduced_mat)]
        self.quadratic = prog.P is not None
        if self.quadratic:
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

    def param_vector(self, values: Mapping[cp.Parameter, Any] | None) -> NDArray[np.float64]:
        """CVXPY's parameter vector ``(n_param + 1,)``: each value written column-major
        (``flatten(order="F")``, as ``canonInterface.get_parameter_vector``) into its slice.

        ``values``: ``{Parameter: value}`` in each parameter's shape (not validated as
        ``Parameter.value``'s setter does); one missing: its ``.value``.

        Raises
        ------
        ValueError
            For a parameter without a value or of the wrong shape.
        """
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

    def assemble(
        self, values: Mapping[cp.Parameter, Any] | None = None
    ) -> tuple[sp.csc_array, NDArray[np.float64], sp.csc_array, NDArray[np.float64], float]:
        """The solver's ``(P upper triangle, q, A, b)`` and the offset ``d`` for ``values``.

        Shapes: ``P (n_var, n_var)`` (empty without a quadratic objective), ``q (n_var,)``,
        ``A (n_con, n_var)``, ``b (n_con,)``.
        """
        n, m = self.n_var, self.n_con
        y = self._tensor @ self.param_vector(values)
        i_a, i_b, i_p = self._ranges
        q = y[:n]
        offset = float(y[n])
        # CVXPY: A = M[:, :-1] of the CSC [A | b], negated in ConicSolver.apply
        a = sp.csc_array((np.negative(y[i_a:i_b]), *self._a_idx), shape=(m, n))
        # b: M[:, [-1]].toarray(), which adds each entry onto a zero
        b = np.zeros(m)
        b[self._b_rows] += y[i_b:i_p]
        p = sp.csc_array((y[i_p:][self._p_perm], *self._p_idx), shape=(n, n))
        return p, q, a, b, offset

    def check(self) -> None:
        """Refuse (:class:`UnsupportedProblem`) unless the data assembled from the current
        parameter values are CVXPY's at build, bit for bit."""
        p, q, a, b, offset = self.assemble()
        data = self.data
        theirs_p = data.get(cps.P)
        if theirs_p is None:  # a linear objective: CVXPY's empty P
            theirs_p = sp.csc_array((self.n_var, self.n_var))
        theirs_offset = np.asarray(self.inverse[-1][cps.OFFSET], dtype=float).reshape(())
        same = (
            same_csc(p, sp.triu(theirs_p).tocsc())
            and same_csc(a, data[cps.A])
            and bits_equal(q, np.asarray(data[cps.C], dtype=float))
            and bits_equal(b, np.asarray(data[cps.B], dtype=float))
            and bits_equal(np.asarray(offset), theirs_offset)
        )
        if not same:
            raise UnsupportedProblem("the assembled data differ from CVXPY's")

    def unpack(self, x: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
        """Each of :attr:`variables`' values from the solver's ``x``, in its shape."""
        return tuple(x[c : c + s].reshape(shape, order="F") for c, s, shape in self._cols)
