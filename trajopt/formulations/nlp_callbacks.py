"""CasADi callbacks that give IPOPT the waypoint NLP's objective, gradient and Hessian from
one evaluation per point (the mapped per-step SX Hessian function, cached on ``(x, p)``)."""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

__all__ = ["GradCallback", "HessCallback", "SharedEvaluation", "ValueCallback", "block_sparsity"]


def block_sparsity(n: int, d: int) -> ca.Sparsity:
    """Sparsity of ``blockdiag(H_0 .. H_{N-1}, 0_{2x2})`` with dense ``d x d`` blocks.

    Its nonzeros, in CasADi's column-major order, are exactly ``vec([H_0 ... H_{N-1}])``.
    """
    rows = [i * d + r for i in range(n) for c in range(d) for r in range(d)]
    cols = [i * d + c for i in range(n) for c in range(d) for r in range(d)]
    return ca.Sparsity.triplet(n * d + 2, n * d + 2, rows, cols)


def _dense(v: Any) -> NDArray[np.float64]:
    """A flat float array of a CasADi DM (``full()``, fast) or of anything array-like."""
    return v.full().ravel() if isinstance(v, ca.DM) else np.asarray(v, dtype=float).ravel()


class SharedEvaluation:
    """One evaluation of the mapped ``(C~, grad, Hessian)`` per ``(x, p)``, cached."""

    def __init__(
        self,
        e_map: ca.Function,
        n: int,
        d: int,
        n_w: int,
        scale: float,
        sp: ca.Sparsity,
        param_names: tuple[str, ...],
    ) -> None:
        self.e_map, self.n, self.d, self.n_w = e_map, n, d, n_w
        self.scale, self.sparsity = scale, sp
        # p = (named scalars..., p5 rank weights): the stage function takes beta, tau, theta.
        self.n_head = len(param_names)
        self._i = tuple(param_names.index(k) for k in ("beta", "tau", "theta"))
        self.n_p = self.n_head + n * n_w
        self._key: bytes | None = None
        self._value: tuple[float, NDArray[np.float64], NDArray[np.float64]] | None = None
        self._dm: tuple[ca.DM, ca.DM, ca.DM] | None = None
        self.n_evals = 0

    def __call__(self, x: Any, p: Any) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
        xv, pv = _dense(x), _dense(p)
        key = xv.tobytes() + pv.tobytes()
        if key != self._key or self._value is None:
            n, d = self.n, self.d
            z = xv[: n * d].reshape(n, d).T
            a = pv[self.n_head :].reshape(n, self.n_w).T
            ib, it, ith = self._i
            c, g, h = self.e_map(z[:2], z[2:], pv[ib], pv[it], pv[ith], a)
            k = -1.0 / self.scale
            f = float(np.sum(c.full())) * k
            grad = np.concatenate([g.full().T.ravel(), np.zeros(2)]) * k
            hess = h.full().T.ravel() * k
            self._value = (f, grad, hess)
            self._dm = (ca.DM(f), ca.DM(grad), ca.DM(self.sparsity, hess))
            self._key = key
            self.n_evals += 1
        return self._value

    def dm(self, x: Any, p: Any) -> tuple[ca.DM, ca.DM, ca.DM]:
        """The same as CasADi matrices ``(f, grad, Hessian)``, built once per point."""
        self(x, p)
        assert self._dm is not None
        return self._dm


class ValueCallback(ca.Callback):
    """``(x, p) -> f`` from the shared evaluation.

    The objective IPOPT sees: at a trial point it computes the gradient and Hessian too,
    which the next iteration asks for when the point is accepted (IPOPT rarely
    backtracks on this problem), so that each iteration costs one evaluation.
    """

    def __init__(self, name: str, shared: SharedEvaluation) -> None:
        ca.Callback.__init__(self)
        self.shared = shared
        self.n_x = shared.n * shared.d + 2
        self.construct(name, {})

    def get_n_in(self) -> int:
        return 2

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self.n_x if i == 0 else self.shared.n_p, 1)

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(1, 1)

    def eval(self, arg: list[Any]) -> list[Any]:
        return [self.shared.dm(arg[0], arg[1])[0]]

    # CasADi asks for the reverse derivative when it builds the solver's auxiliary
    # functions: the gradient in x from the same cache; none in p (``calc_lam_p`` off).
    def has_reverse(self, nadj: int) -> bool:
        return True

    def get_reverse(
        self, nadj: int, name: str, inames: list[str], onames: list[str], opts: dict[str, Any]
    ) -> ca.Function:
        x = ca.MX.sym("x", self.n_x)
        p = ca.MX.sym("p", self.shared.n_p)
        out = ca.MX.sym("out", 1, nadj)
        adj = ca.MX.sym("adj", 1, nadj)
        _, grad = self.grad_cb(x, p)
        return ca.Function(
            name, [x, p, out, adj], [grad @ adj, ca.MX(self.shared.n_p, nadj)], inames, onames
        )


class _SharedCallback(ca.Callback):
    """A callback of ``(x, p)`` answered from the shared evaluation; subclasses give outputs."""

    def __init__(self, name: str, shared: SharedEvaluation) -> None:
        ca.Callback.__init__(self)
        self.shared = shared
        self.n_x = shared.n * shared.d + 2
        self.construct(name, {})

    def get_n_in(self) -> int:
        return 2

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self.n_x if i == 0 else self.shared.n_p, 1)


class GradCallback(_SharedCallback):
    """``(x, p) -> (f, grad_f)`` from the shared evaluation."""

    def get_n_out(self) -> int:
        return 2

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(1, 1) if i == 0 else ca.Sparsity.dense(self.n_x, 1)

    def eval(self, arg: list[Any]) -> list[Any]:
        f, grad, _ = self.shared.dm(arg[0], arg[1])
        return [f, grad]


class HessCallback(_SharedCallback):
    """``(x, p) -> Hessian of f`` (block diagonal) from the shared evaluation."""

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return self.shared.sparsity

    def eval(self, arg: list[Any]) -> list[Any]:
        return [self.shared.dm(arg[0], arg[1])[2]]
