"""One evaluation of the mapped stage Hessian per point, shared by ``f``, ``grad f`` and the
Hessian (IPOPT asks for all three at the same ``(x, p)``), through CasADi callbacks.

The surrogate values, gradients and Hessians ``(V, G, H)`` at the quadrature points are
computed once per ``(x, p)`` by the stage evaluator (NumPy where written, else the mapped SX
``hessian`` function: :func:`~trajopt.formulations.ocp.derivatives.stage_evaluator`) and
cached. They become ``f``, its gradient and its Hessian without differentiating the
surrogate again: by two sparse products where the points are linear in ``x``
(:class:`LinearSharedStage`), else by ``assemble``, an MX function of ``(x, p, V, G, H)``
(:func:`trajopt.formulations.ocp.derivatives.objective_derivatives`).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

__all__ = ["GradCallback", "HessCallback", "LinearSharedStage", "SharedStage", "ValueCallback"]


def _nonzeros(arrays: list[np.ndarray]) -> list[np.ndarray]:
    """Contiguous float64 copies (the cache must outlive CasADi's buffers)."""
    return [np.ascontiguousarray(a, dtype=float).ravel(order="F") for a in arrays]


class SharedStage:
    """``(x, p) -> (f, grad f, Hessian of f)`` from one mapped stage evaluation, cached.

    Outputs are NumPy vectors of nonzeros (the Hessian's in the CCS order of
    :meth:`sparsity_out`), written straight into CasADi's buffers by the callbacks:
    building a ``DM`` from NumPy costs about 70 ns an entry, a third of a stage call."""

    #: How the stage function runs (:func:`~trajopt.formulations.ocp.derivatives.stage_evaluator`).
    codegen: str = "off"

    def __init__(self, points: ca.Function, stage: Any, assemble: ca.Function) -> None:
        self.points, self.stage, self.assemble = points, stage, assemble
        self._buffer, self._run = assemble.buffer()  # set to each call's arrays, then run
        self.n_x = assemble.size1_in(0)
        self.n_p = assemble.size1_in(1)
        self._key: bytes | None = None
        self._out: list[np.ndarray] | None = None
        self.n_evals = 0

    def sparsity_out(self, i: int) -> ca.Sparsity:
        """Sparsity of output ``i`` of ``(f, grad f, Hessian of f)``."""
        return self.assemble.sparsity_out(i)

    def compute(self, xv: np.ndarray, pv: np.ndarray) -> list[np.ndarray]:
        r, t, beta, tau, theta, a = (v.full() for v in self.points(xv, pv))
        v, g, h = self.stage(r, t, beta.item(), tau.item(), theta.item(), a)
        args = _nonzeros([xv, pv, v, g, h])
        out = [np.empty(self.assemble.nnz_out(i)) for i in range(3)]
        for i, arg in enumerate(args):
            self._buffer.set_arg(i, memoryview(arg))
        for i, res in enumerate(out):
            self._buffer.set_res(i, memoryview(res))
        self._run()
        return out

    def _stage_key(self) -> bytes:
        """The stage's own part of the cache key: its near-UE window, where it has one
        (:class:`~trajopt.formulations.near_window.WindowedStage`), else nothing."""
        window = getattr(self.stage, "window", None)
        return b"" if window is None else bytes(window.key)

    def __call__(self, x: Any, p: Any) -> list[np.ndarray]:
        xv = np.array(x, dtype=float).ravel()
        pv = np.array(p, dtype=float).ravel()
        key = xv.tobytes() + pv.tobytes() + self._stage_key()
        if key != self._key or self._out is None:
            self._out = self.compute(xv, pv)
            self._key = key
            self.n_evals += 1
        return self._out


class LinearSharedStage(SharedStage):
    """The same when the points are linear in ``x``, ``vec(z) = J x + z_0``: the gradient
    ``J^T vec(c G)`` and the Hessian ``J^T blkdiag(c H) J`` are sparse matrix-vector
    products (the Hessian's nonzeros are linear in the blocks' entries: one map ``M``,
    built once), with no CasADi graph between the stage function and IPOPT."""

    def __init__(
        self,
        jac: Any,
        z0: np.ndarray,
        d: int,
        n_q: int,
        c: np.ndarray,
        head: int,
        n_w: int,
        stage: Any,
        n_x: int,
        n_p: int,
    ) -> None:
        import scipy.sparse as sp

        self.stage = stage
        self.n_x, self.n_p, self.d, self.n_q, self.head, self.n_w = n_x, n_p, d, n_q, head, n_w
        self.jac = sp.csr_matrix(jac)
        self.jac_t = self.jac.T.tocsr()
        self.z0 = np.asarray(z0, float).ravel()
        self.c = np.asarray(c, float)
        self.crep = np.repeat(self.c, d)  # one weight per column of the blocks
        self._key, self._out, self.n_evals = None, None, 0
        # J^T blkdiag(H) J: block entry k = (q, col, row) of H_q (k = (q d + col) d + row)
        # adds H_q[row, col] J[q d + row, i] J[q d + col, j] at (i, j), for every pair of
        # nonzeros of the two rows of J.
        k = np.arange(n_q * d * d)
        ra = (k // (d * d)) * d + k % d  # J's row of the block entry's row
        rb = k // d  # and of its column (q d + col)
        ptr, idx, val = self.jac.indptr, self.jac.indices, self.jac.data
        na, nb = np.diff(ptr)[ra], np.diff(ptr)[rb]
        pairs = na * nb
        kk = np.repeat(k, pairs)
        m = np.arange(int(pairs.sum())) - np.repeat(np.cumsum(pairs) - pairs, pairs)
        nb_k = np.repeat(nb, pairs)
        sa = np.repeat(ptr[ra], pairs) + m // nb_k  # (s, t): s-major, as an outer product
        sb = np.repeat(ptr[rb], pairs) + m % nb_k
        rr, cc_, vv = idx[sa], idx[sb], val[sa] * val[sb]
        self._sp = ca.Sparsity.triplet(n_x, n_x, rr.tolist(), cc_.tolist())
        # Position of each (row, col) among the CCS nonzeros of the sparsity.
        colind, row = np.array(self._sp.colind()), np.array(self._sp.row())
        order = np.repeat(np.arange(n_x), np.diff(colind)) * n_x + row
        pos = np.searchsorted(order, cc_ * n_x + rr)
        self.hmap = sp.csr_matrix((vv, (pos, kk)), shape=(order.size, d * d * n_q))

    def sparsity_out(self, i: int) -> ca.Sparsity:
        if i == 0:
            return ca.Sparsity.dense(1, 1)
        if i == 1:
            return ca.Sparsity.dense(self.n_x, 1)
        return self._sp

    def compute(self, xv: np.ndarray, pv: np.ndarray) -> list[np.ndarray]:
        d, n_q = self.d, self.n_q
        z = (self.jac @ xv + self.z0).reshape(n_q, d).T
        a = pv[self.head : self.head + n_q * self.n_w].reshape(n_q, self.n_w).T
        v, g, h = self.stage(z[:2], z[2:], pv[0], pv[1], pv[2], a)
        f = -float(v @ self.c)
        grad = -(self.jac_t @ (g * self.c).T.ravel())
        hnz = -(self.hmap @ (h * self.crep).T.ravel())
        return [np.array([f]), grad, hnz]


class _Shared(ca.Callback):
    """A callback of ``(x, p)`` answered from the shared evaluation, into CasADi's buffers."""

    outputs: tuple[int, ...] = ()

    def __init__(self, name: str, shared: SharedStage) -> None:
        ca.Callback.__init__(self)
        self.shared = shared
        self.construct(name, {})

    def get_n_in(self) -> int:
        return 2

    def get_n_out(self) -> int:
        return len(self.outputs)

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self.shared.n_x if i == 0 else self.shared.n_p, 1)

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return self.shared.sparsity_out(self.outputs[i])

    def has_eval_buffer(self) -> bool:
        return True

    def eval_buffer(self, arg: list[Any], res: list[Any]) -> int:
        out = self.shared(np.frombuffer(arg[0], dtype=float), np.frombuffer(arg[1], dtype=float))
        for i, buf in zip(self.outputs, res, strict=True):
            if buf is not None:  # an output nobody asked for
                np.frombuffer(buf, dtype=float)[:] = out[i]
        return 0


class GradCallback(_Shared):
    """``(x, p) -> (f, grad f)``."""

    outputs = (0, 1)


class HessCallback(_Shared):
    """``(x, p) -> Hessian of f``."""

    outputs = (2,)


class ValueCallback(_Shared):
    """``(x, p) -> f``; its reverse derivative (asked for when a solver is built) is the
    gradient from the same cache."""

    outputs = (0,)
    grad_cb: GradCallback | None = None

    def has_reverse(self, nadj: int) -> bool:
        return True

    def get_reverse(
        self, nadj: int, name: str, inames: list[str], onames: list[str], opts: dict[str, Any]
    ) -> ca.Function:
        x = ca.MX.sym("x", self.shared.n_x)
        p = ca.MX.sym("p", self.shared.n_p)
        out = ca.MX.sym("out", 1, nadj)
        adj = ca.MX.sym("adj", 1, nadj)
        assert self.grad_cb is not None
        _, grad = self.grad_cb(x, p)
        return ca.Function(
            name, [x, p, out, adj], [grad @ adj, ca.MX(self.shared.n_p, nadj)], inames, onames
        )
