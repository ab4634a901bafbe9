r"""The objective's gradient and Hessian of an OCP programme, from the per-point stage functions.

With ``f(x) = sum_j c_j C~(z_j(x))`` over the quadrature points (``z_j = (r_j, t_j)``),

.. math::
    \nabla f = J^T \operatorname{vec}(c \odot G), \qquad
    \nabla^2 f = J^T \operatorname{blkdiag}(c_j H_j) J
        + \sum_j c_j \sum_i G_{ij} \nabla^2 z_{ij},

``J = dz/dx`` (constant where the points are linear in ``x``: every double-integrator
transcription and the nodes), ``G_j``, ``H_j`` the mapped stage ``gradient`` and
``hessian`` (:func:`trajopt.formulations.surrogates.stage_functions`, which for ``pf``
writes them out from the objective's structure): CasADi never differentiates the
surrogate itself, and the stage functions are evaluated once per point for all three
(:mod:`trajopt.formulations.ocp.cached`). The constraints' Hessian is CasADi's.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import casadi as ca
import numpy as np

from trajopt.formulations import codegen
from trajopt.formulations.near_window import WINDOW_MIN_TERMS, WindowedStage
from trajopt.formulations.ocp.base import MAP_MODE, stage_weights, weights_offset
from trajopt.formulations.ocp.cached import (
    GradCallback,
    HessCallback,
    LinearSharedStage,
    SharedStage,
    ValueCallback,
)
from trajopt.formulations.surrogates import (
    Surrogate,
    function_name,
    numpy_stage_hessian,
    stage_functions,
)
from trajopt.model.scenario import Scenario
from trajopt.util.caches import build_cache
from trajopt.util.lru import BuildCache

__all__ = [
    "NUMPY_STAGE",
    "WINDOW",
    "StageEvaluator",
    "constraint_derivatives",
    "objective_derivatives",
    "stage_evaluator",
    "stage_window",
]

#: Compiled mapped stage Hessians kept per process, by network, objective and points.
_COMPILED: BuildCache[codegen.Compiled] = build_cache(
    f"{__name__}._COMPILED", 16, "per network, and only when compiling is asked for: a few"
)

#: Evaluate the stage Hessian in NumPy where the surrogate has that form
#: (:func:`~trajopt.formulations.surrogates.numpy_stage_hessian`: pf on a log-affine link)
#: unless compiled C was asked for: 1.5 ms a call on the paper network's 121 points
#: against 4.2 ms in CasADi's virtual machine and 1.4 ms compiled, with no compiler.
NUMPY_STAGE = True

#: From :data:`~trajopt.formulations.near_window.WINDOW_MIN_TERMS` (point, UE)
#: pairs on, the NumPy stage carries a near-UE window
#: (:class:`~trajopt.formulations.near_window.WindowedStage`) that the ``ocp`` method picks
#: per solve: full until picked, so every smaller programme keeps its numbers.
WINDOW = True

#: ``(r (2, n), t (n_aux, n), beta, tau, theta, a (n_w, n)) -> (V (n,), G (d, n),
#: H (d, d n))`` in NumPy, the ``d x d`` blocks side by side (CasADi's mapped layout).
StageEvaluator = Callable[..., tuple[np.ndarray, np.ndarray, np.ndarray]]


def _from_casadi(fn: ca.Function) -> StageEvaluator:
    def run(*args: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        v, g, h = fn(*args)
        return v.full().ravel(), g.full(), h.full()

    return run


def _from_numpy(stage: Callable[..., tuple[Any, Any, Any]], n_q: int) -> StageEvaluator:
    def run(*args: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        v, g, h = stage(*args)
        d = h.shape[0]
        return v, g, h.transpose(0, 2, 1).reshape(d, d * n_q)

    return run


def stage_evaluator(
    sc: Scenario, objective_name: str | Surrogate, n_q: int
) -> tuple[StageEvaluator, str]:
    """The stage Hessian over ``n_q`` points that the callbacks evaluate, and how it runs:
    ``"numpy"`` (:data:`NUMPY_STAGE`, where written), ``"off"`` (CasADi's virtual
    machine), or with :func:`trajopt.formulations.codegen.enabled` compiled C,
    ``"compiled"`` or ``"cached"`` (on disk), or why compiling failed (the virtual
    machine then runs it).

    Compiled per network: the per-shape functions with the network as data
    (:func:`~trajopt.formulations.surrogates.parametric_stage_functions`) ran slower
    compiled (5.8 ms a call on the paper network) than the network's own function in the
    virtual machine (4.2 ms); compiled, the latter takes 1.4 ms, after about 2 s of
    compiling (``docs/ocp.md``).
    """
    compiled = codegen.enabled()
    numpy_stage = numpy_stage_hessian(sc, objective_name) if NUMPY_STAGE and not compiled else None
    if numpy_stage is not None:
        if not WINDOW or n_q * sc.n_ue < WINDOW_MIN_TERMS:
            return _from_numpy(numpy_stage, n_q), "numpy"
        window = WindowedStage(sc, numpy_stage)
        run = _from_numpy(window, n_q)
        run.window = window  # type: ignore[attr-defined]
        return run, "numpy"
    vm = stage_functions(sc, objective_name).hessian.map(n_q, MAP_MODE)
    if not compiled:
        return _from_casadi(vm), "off"
    comp = _COMPILED.get((sc, objective_name, int(n_q)), lambda: codegen.compiled(vm))
    return _from_casadi(comp.function), comp.status


def stage_window(callbacks: tuple[Any, ...]) -> WindowedStage | None:
    """The near-UE window of a programme's shared stage (its ``callbacks``), if it has one."""
    shared = callbacks[0] if callbacks else None
    return getattr(getattr(shared, "stage", None), "window", None)


#: Constraint derivatives in SX, by the serialised constraint function: the constraints
#: (dynamics, limits, boundary conditions) are the same for every network of a mission.
_CONSTRAINTS: BuildCache[tuple[ca.Function, ca.Function, ca.Function]] = build_cache(
    f"{__name__}._CONSTRAINTS",
    16,
    "per constraint structure (mission, vehicle), whatever the network",
)


def constraint_derivatives(
    x: ca.MX, p: ca.MX, g: ca.MX
) -> tuple[ca.Function, ca.Function, ca.Function]:
    """``(jac_g, hess_g, g_sx)``: ``(x, p) -> (g, dg/dx)``, ``(x, p, lam_g) -> Hessian of
    lam_g^T g`` and ``(x, p) -> g``, SX functions of the constraints expanded (a third of
    the time of CasADi's MX derivatives of the mapped graph on the paper network: 0.45 ms
    against 1.4 ms per iteration), built once per constraint structure."""
    g_fun = ca.Function("g", [x, p], [g])

    def make() -> tuple[ca.Function, ca.Function, ca.Function]:
        g_sx = g_fun.expand()
        xs = ca.SX.sym("x", int(x.numel()))
        ps = ca.SX.sym("p", int(p.numel()))
        ls = ca.SX.sym("lam_g", int(g.numel()))
        gs = g_sx(xs, ps)
        jac = ca.Function("nlp_jac_g", [xs, ps], [gs, ca.jacobian(gs, xs)])
        hess = ca.Function("hess_g", [xs, ps, ls], [ca.hessian(ca.dot(ls, gs), xs)[0]])
        return jac, hess, ca.Function("g_sx", [xs, ps], [gs])

    return _CONSTRAINTS.get(g_fun.serialize(), make)


def _blocks(n: int, d: int) -> ca.Sparsity:
    """``blkdiag`` of ``n`` dense ``d x d`` blocks, nonzeros in ``vec([H_0 .. H_{n-1}])`` order."""
    rows = [i * d + r for i in range(n) for c in range(d) for r in range(d)]
    cols = [i * d + c for i in range(n) for c in range(d) for r in range(d)]
    return ca.Sparsity.triplet(n * d, n * d, rows, cols)


def _assemble(
    x: ca.MX, p: ca.MX, zv: ca.MX, jac: ca.MX, cw: np.ndarray, d: int, n_q: int
) -> ca.Function:
    """``(x, p, V, G, H) -> (f, grad f, Hessian of f)`` for points nonlinear in ``x`` (the
    unicycle's midpoints): ``J^T blkdiag(c H) J`` plus the points' own curvature weighted
    by ``c G``."""
    cneg = ca.DM(cw).T
    cmat = ca.repmat(cneg, d, 1)  # (d, n_q): MX does not broadcast
    vals, grad, hess = (ca.MX.sym(k, *sp) for k, sp in (
        ("V", (1, n_q)), ("G", (d, n_q)), ("H", (d, d * n_q))))  # fmt: skip
    hb = ca.MX(_blocks(n_q, d), ca.vec(hess * ca.repmat(ca.DM(np.repeat(cw, d)).T, d, 1)))
    hess_f = ca.mtimes(jac.T, ca.mtimes(hb, jac))
    w = ca.MX.sym("w", zv.numel())
    curv, _ = ca.hessian(ca.dot(w, zv), x)
    if curv.nnz():
        curv_fun = ca.Function("z_curvature", [x, p, w], [curv])
        hess_f = hess_f + curv_fun(x, p, ca.vec(grad * cmat))
    grad_f = ca.densify(ca.mtimes(jac.T, ca.vec(grad * cmat)))
    return ca.Function("assemble", [x, p, vals, grad, hess], [ca.dot(vals, cneg), grad_f, hess_f])


def objective_derivatives(
    sc: Scenario,
    objective_name: str | Surrogate,
    x: ca.MX,
    p: ca.MX,
    z: ca.MX,
    c: np.ndarray,
    g: ca.MX,
    n: int,
    extra: ca.MX | None = None,
    stage: tuple[StageEvaluator, str] | None = None,
    n_weights: int | None = None,
) -> tuple[dict[str, ca.Function], ca.MX, tuple[Any, ...]]:
    """``({"grad_f", "hess_lag", "hess_lag_full"}, f, callbacks)`` for ``nlpsol``.

    ``z`` is ``(d, n_q)`` MX of ``x`` (and ``p``), ``c`` the ``(n_q,)`` weights of ``-f``
    (``f = -sum_j c_j C~_j``, the sign included here); ``f`` the objective read from the
    shared evaluation (:mod:`trajopt.formulations.ocp.cached`) plus ``extra`` (an MX
    scalar of ``x``, differentiated by CasADi: the effort term), ``callbacks`` what must
    live as long as the solvers. ``stage`` is the stage Hessian and how it runs, of points
    with no per-point weights (a fleet's, whose ``d`` coordinates are every UAV's
    position: called with ``z[:2]`` and ``z[2:]``); by default :func:`stage_evaluator`.
    ``n_weights``: the per-point weights of a given ``stage`` (default none).
    """
    if n_weights is None:
        n_weights = stage_functions(sc, objective_name).n_weights if stage is None else 0
    d, n_q = int(z.size1()), int(z.size2())
    n_head = weights_offset(n)
    a = stage_weights(p, n, n_q, n_weights)
    args = (z[:2, :], z[2:, :], p[0], p[1], p[2], a)
    points = ca.Function("quad_points", [x, p], list(args))
    cw = -np.asarray(c, float)  # f = -sum_j c_j C~_j
    zv = ca.vec(z)
    jac = ca.jacobian(zv, x)
    linear = not ca.depends_on(jac, ca.vertcat(x, p))
    if linear:  # points linear in x: J is a constant
        jfun = ca.Function("J", [x, p], [jac, zv])
        jac_dm, z0 = jfun(np.zeros(x.numel()), np.zeros(p.numel()))
    evaluator, status = stage_evaluator(sc, objective_name, n_q) if stage is None else stage
    if linear:
        shared: SharedStage = LinearSharedStage(
            jac_dm.sparse(), np.asarray(z0).ravel(), d, n_q, -cw, n_head, n_weights,
            evaluator, int(x.numel()), int(p.numel()),
        )  # fmt: skip
    else:
        shared = SharedStage(points, evaluator, _assemble(x, p, zv, jac, cw, d, n_q))
    shared.codegen = status
    name = objective_name if isinstance(objective_name, str) else objective_name.name
    tag = f"{function_name(name)}_{n_q}_{id(shared)}"
    grad_cb = GradCallback(f"ocp_grad_{tag}", shared)
    value_cb = ValueCallback(f"ocp_f_{tag}", shared)
    value_cb.grad_cb = grad_cb
    hess_cb = HessCallback(f"ocp_hess_{tag}", shared)
    lam_f = ca.MX.sym("lam_f")
    lam_g = ca.MX.sym("lam_g", g.numel())
    jac_g, hess_g_fun, g_sx = constraint_derivatives(x, p, g)
    hess_g = hess_g_fun(x, p, lam_g)
    f_val, f_grad = grad_cb(x, p)
    f_hess, f = hess_cb(x, p), value_cb(x, p)
    if extra is not None:
        f_val, f_grad, f = f_val + extra, f_grad + ca.gradient(extra, x), f + extra
        f_hess = f_hess + ca.hessian(extra, x)[0]
    h_full = lam_f * f_hess + hess_g
    ins = [x, p, lam_f, lam_g]
    derivs = {
        "grad_f": ca.Function("nlp_grad_f", [x, p], [f_val, f_grad]),
        "hess_lag": ca.Function("nlp_hess_l", ins, [ca.triu(h_full)]),
        "hess_lag_full": ca.Function("nlp_hess_l", ins, [h_full]),
        "jac_g": jac_g,
        "g": g_sx,
    }
    return derivs, f, (shared, grad_cb, value_cb, hess_cb)
