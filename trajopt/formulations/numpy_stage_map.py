r"""The waypoint NLP's mapped stage functions evaluated in NumPy, where the stage has that form.

CasADi's virtual machine runs the ``pf`` stage Hessian at 119 instructions per (step, UE):
the value, the gradient and the Hessian IPOPT asks at each point are three passes of it.
:func:`~trajopt.formulations.surrogates.numpy_stage_hessian` gives the same value, gradient
and ``2 x 2`` Hessian of all ``n`` steps at once in NumPy (the OCP's stage), and here one
evaluation per point ``(r, beta)`` serves the three mapped functions IPOPT calls (value,
``(C, grad)``, ``(C, grad, H)``) as CasADi callbacks of the mapped functions' own inputs and
outputs.

On the paper's network (100 UEs, 30 steps) one NumPy evaluation takes 0.23 ms and an IPOPT
iteration 1.0 ms, against 2.0 ms with the SX functions, in as many iterations to the same
objective; on 10,000 UEs over 30 steps a whole solve takes 68.5 s against 111 s
(``docs/scaling.md``). Its numbers are those of the SX functions to rounding
(``tests/tolerances.py``, ``numpy_stage_rel``), not bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import casadi as ca
import numpy as np

from trajopt.formulations.near_window import WINDOW_MIN_TERMS, WindowedStage
from trajopt.formulations.surrogates import numpy_stage_hessian
from trajopt.model.scenario import Scenario

__all__ = ["NUMPY_STAGE", "StageMaps", "numpy_stage_maps"]

#: Evaluate pf's stage in NumPy wherever it is written (False: CasADi's SX functions, the
#: virtual machine or compiled code, as :func:`~trajopt.formulations.waypoints.
#: objective_functions` builds them).
NUMPY_STAGE = True


class _Shared:
    """``(r (2, n), beta) -> (C (n,), G (2, n), H (2, 2n))``, the last point's kept."""

    def __init__(self, stage: Callable[..., tuple[Any, Any, Any]], n: int) -> None:
        self.stage, self.n = stage, n
        self._key: bytes | None = None
        self._out: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.n_evals = 0

    def __call__(self, r: np.ndarray, beta: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        key = r.tobytes() + np.float64(beta).tobytes() + bytes(getattr(self.stage, "key", b""))
        if key != self._key or self._out is None:
            v, g, h = self.stage(r, np.zeros((0, self.n)), beta, 0.0, 1.0, np.zeros((0, self.n)))
            # CasADi's mapped layout: the 2 x 2 blocks side by side, (2, 2n)
            hess = np.asarray(h).transpose(0, 2, 1).reshape(2, 2 * self.n)
            self._out = (np.asarray(v, dtype=float).reshape(1, -1), np.asarray(g, float), hess)
            self._key = key
            self.n_evals += 1
        return self._out


class _StageMap(ca.Callback):
    """One of the mapped functions: inputs ``(r (2, n), t (0, n), beta, tau, theta,
    a (0, n))``, outputs the first ``n_out`` of ``(C (1, n), G (2, n), H (2, 2n))``."""

    def __init__(self, name: str, shared: _Shared, n_out: int, grad: Any = None) -> None:
        ca.Callback.__init__(self)
        self.shared, self.n_out, self.grad = shared, n_out, grad
        self.construct(name, {})

    def get_n_in(self) -> int:
        return 6

    def get_n_out(self) -> int:
        return self.n_out

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        n = self.shared.n
        return ca.Sparsity.dense(*((2, n), (0, n), (1, 1), (1, 1), (1, 1), (0, n))[i])

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        n = self.shared.n
        return ca.Sparsity.dense(*((1, n), (2, n), (2, 2 * n))[i])

    def eval(self, arg: list[Any]) -> list[Any]:
        out = self.shared(np.asarray(arg[0].full(), dtype=float), float(arg[2]))
        return [ca.DM(a) for a in out[: self.n_out]]

    def has_reverse(self, nadj: int) -> bool:
        return self.grad is not None and nadj == 1

    def get_reverse(
        self, nadj: int, name: str, inames: list[str], onames: list[str], opts: dict[str, Any]
    ) -> ca.Function:
        """The value's reverse derivative: ``adj_r = seed * G`` (the gradient callback)."""
        n = self.shared.n
        ins = [ca.MX.sym(f"i{i}", self.get_sparsity_in(i)) for i in range(6)]
        out, seed = ca.MX.sym("out", 1, n), ca.MX.sym("seed", 1, n)
        _, g = self.grad(*ins)
        zeros = [ca.MX(ins[i].size1(), ins[i].size2()) for i in range(1, 6)]
        adj = [ca.repmat(seed, 2, 1) * g, *zeros]
        return ca.Function(name, [*ins, out, seed], adj, inames, onames)


class StageMaps:
    """The three mapped functions (``value``, ``gradient``, ``hessian``) on one NumPy
    evaluation per point; hold this object as long as a solver uses them."""

    def __init__(self, stage: Callable[..., tuple[Any, Any, Any]], n: int) -> None:
        self.shared = _Shared(stage, n)
        #: The stage's near-UE window, picked per solve by the method (or None).
        self.window = stage if isinstance(stage, WindowedStage) else None
        self.gradient = _StageMap("dC_pf_numpy", self.shared, 2)
        self.hessian = _StageMap("d2C_pf_numpy", self.shared, 3)
        self.value = _StageMap("C_pf_numpy", self.shared, 1, grad=self.gradient)

    @property
    def maps(self) -> tuple[Any, Any, Any]:
        return self.value, self.gradient, self.hessian


def numpy_stage_maps(
    sc: Scenario, surrogate: Any, n: int, *, window_terms: int | None = None
) -> StageMaps | None:
    """The NumPy stage maps of ``sc``'s programme of ``n`` steps for ``surrogate`` when it
    has them (the registered ``pf``, on a log-affine link: no auxiliaries or weights;
    :data:`NUMPY_STAGE`), else None; a programme built per shape (the network in its
    parameters) has none. From ``window_terms`` (step, UE) pairs on (default
    :data:`~trajopt.formulations.near_window.WINDOW_MIN_TERMS`) their stage carries a
    near-UE window (:class:`~trajopt.formulations.near_window.WindowedStage`, full until
    the method picks it for a solve)."""
    if not NUMPY_STAGE or surrogate != "pf":
        return None
    stage = numpy_stage_hessian(sc, "pf")
    if stage is None:
        return None
    limit = WINDOW_MIN_TERMS if window_terms is None else window_terms
    return StageMaps(WindowedStage(sc, stage) if sc.n_ue * n >= limit else stage, n)
