r"""The convex subproblem of successive convexification (SCA / SCvx) on the waypoints.

Around the current waypoints :math:`\bar r_0 .. \bar r_N` [km] the method maximises a
concave model of the smoothed objective over the step :math:`d_i = r_i - \bar r_i` of the
free waypoints :math:`i = 1 .. N-1`, with every constraint kept exactly:

.. math::
    \max_{d} \sum_{i=1}^{N-1} g_i^\top d_i - \lVert L_i^\top d_i \rVert_2^2
    \quad\text{s.t.}\quad
    \lVert r_{i+1} - r_i \rVert_2 \le V_{max}\delta \;(i = 0..N-1),\;
    lo \le \bar r_i + d_i \le hi,\;
    \lVert d_i \rVert_\infty \le \Delta,

with :math:`r_0`, :math:`r_N` the fixed end points, :math:`g_i` the gradient of the
smoothed per-step objective :math:`\phi` at :math:`\bar r_i` and :math:`L_i L_i^\top =
-\tfrac12 [\nabla^2 \phi(\bar r_i)]_-` the factor of its Hessian projected onto the
negative semidefinite cone (``model="second"``), or :math:`L_i = 0` (``model="first"``,
the linear model of classic SCA/SCvx). The speed limits are second-order cones, the
square and the trust region (radius :math:`\Delta`) bounds.

Built once, solved many: :func:`subproblem` builds one CVXPY problem per structure
(``N``, model) in which every datum -- gradient, factor, centre, radius, end points, step
length, square -- is a :class:`cvxpy.Parameter`. The problem is DPP, so CVXPY
canonicalises it once, on its first solve, and afterwards only refills the data; with
CLARABEL, the object :meth:`Subproblem.direct` keeps goes from the parameter values through
that compiled map to Clarabel and back without CVXPY's per-solve path
(:mod:`trajopt.solvers.clarabel_direct`, the same data and the same step).

:class:`SmoothedObjective` gives :math:`\phi`, :math:`\nabla\phi` and
:math:`\nabla^2\phi` at all waypoints in one call of the per-step CasADi functions of
:mod:`trajopt.formulations.surrogates` mapped over the steps. For ``p5`` the
auxiliary :math:`t_i` (unconstrained, separable, and concave in :math:`t_i`) is
eliminated exactly, :math:`\phi(r) = \max_t \tilde C(r, t)`: :math:`t_i^*` by a
safeguarded Newton iteration vectorised over the waypoints, the gradient by the
envelope theorem, :math:`\nabla\phi = \partial_r \tilde C(r, t^*)`, and the Hessian by
the Schur complement :math:`H_{rr} - H_{rt} H_{tr} / H_{tt}`, so that every model is
in positions alone (2 x 2 blocks) and no trust region in mixed units is needed.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar, cast

import casadi as ca
import cvxpy as cp
import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import lookup
from trajopt.formulations.sca_side import SideStructure, add_side
from trajopt.formulations.soft_links import LINK_BUILDERS
from trajopt.formulations.surrogates import CVAR_ALPHA, StageFunctions, stage_functions
from trajopt.model.scenario import Scenario
from trajopt.util.caches import cached

_T = TypeVar("_T")

__all__ = [
    "MODELS",
    "CompiledProgramme",
    "SmoothedObjective",
    "Subproblem",
    "mapped_objective",
    "nsd_factor",
    "smoothed_objective",
    "subproblem",
]

#: Objective models of the subproblem, by the name given to ``model=``.
MODELS: dict[str, str] = {
    "first": "linear model (classic SCA / SCvx)",
    "second": "quadratic model, Hessian projected onto the NSD cone per waypoint",
}
#: How the per-step functions are mapped over the steps.
MAP_MODE = "serial"
#: Bisections of the p5 auxiliary's root (the bracket shrinks to a few ulps).
AUX_BISECTIONS = 64


def nsd_factor(hess: ArrayLike) -> NDArray[np.float64]:
    r"""Factors ``L_i`` with ``L_i L_i^T = -1/2 [H_i]_-``, for stacked ``(n, 2, 2)`` Hessians.

    ``[H]_- = V \min(\Lambda, 0) V^T`` is the projection of the symmetric ``H`` onto the
    negative semidefinite cone (its positive eigenvalues clipped to 0), so that
    ``g^T d + 1/2 d^T [H]_- d = g^T d - |L^T d|^2`` is concave. Vectorised (``eigh`` on
    the stack). Returns ``(n, 2, 2)``.
    """
    h = np.asarray(hess, dtype=float)
    h = 0.5 * (h + np.swapaxes(h, -1, -2))
    lam, vec = np.linalg.eigh(h)
    return vec * np.sqrt(np.maximum(-lam, 0.0) / 2.0)[..., None, :]


@dataclass(frozen=True, eq=False)
class SmoothedObjective:
    """The smoothed objective ``phi(r) = sum_{i<N} C~(r_i) / K`` of one structure, vectorised.

    Positions in km; values divided by ``K`` (per UE, so that gradients are O(1), as in
    the waypoint NLP). Built once per (scenario, objective, N) by :func:`smoothed_objective`.

    Attributes
    ----------
    n_steps : int
        ``N``: the objective sums over ``r_0 .. r_{N-1}``.
    n_aux, n_weights : int
        ``1`` and ``K`` for ``p5`` (its CVaR auxiliary and rank weights), else 0.
    scale : float
        ``K``.
    """

    n_steps: int
    n_aux: int
    n_weights: int
    scale: float
    grad_fn: ca.Function
    hess_fn: ca.Function
    value_fn: ca.Function
    rates_fn: ca.Function | None = None
    cvar_alpha: float = CVAR_ALPHA
    #: Coordinates of one position: 2, or 3 ``(x, y, h)`` with altitude.
    dims: int = 2

    def _args(
        self, r_km: NDArray[np.float64], t: NDArray[np.float64], beta: float, tau: float,
        weights: NDArray[np.float64] | None,
    ) -> tuple[Any, ...]:  # fmt: skip
        theta = 0.0 if weights is not None else 1.0
        a = np.zeros((self.n_weights, self.n_steps)) if weights is None else weights.T
        return (r_km.T, t.reshape(self.n_aux, self.n_steps), beta, tau, theta, a)

    def _hess(self, *args: Any) -> tuple[NDArray, NDArray, NDArray]:
        c, g, h = self.hess_fn(*args)
        d, n = self.dims + self.n_aux, self.n_steps
        hh = np.asarray(h).reshape(d, n, d).transpose(1, 0, 2)
        return np.asarray(c).ravel(), np.asarray(g).T, hh

    def solve_aux(self, r_km: NDArray[np.float64], beta: float, tau: float) -> NDArray[np.float64]:
        r"""``t_i^* = argmax_t C~(r_i, t)`` for every waypoint, ``(N,)`` [bps/Hz] (``p5``).

        ``dC~/dt = 1 - sum_k sigma((t - R~_k)/tau) / (alpha K)`` decreases from 1 to
        ``1 - 1/alpha``: its root is unique and lies in ``[min R~ - 40 tau, max R~ +
        40 tau]``. Found on the soft rates ``R~ (N, K)`` (one CasADi call) in NumPy, by
        bisection to a few ulps, then two Newton steps; vectorised over the waypoints.
        """
        rates = np.asarray(self.rates_fn(r_km.T, beta)).T  # (N, K)
        target = self.cvar_alpha * rates.shape[1]
        lo = rates.min(axis=1) - 40.0 * tau
        hi = rates.max(axis=1) + 40.0 * tau

        def count(t: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
            sig = 0.5 * (1.0 + np.tanh(0.5 * (t[:, None] - rates) / tau))
            return sig.sum(axis=1), (sig * (1.0 - sig)).sum(axis=1) / tau

        for _ in range(AUX_BISECTIONS):
            mid = 0.5 * (lo + hi)
            more = count(mid)[0] > target  # past the root
            hi = np.where(more, mid, hi)
            lo = np.where(more, lo, mid)
        t = 0.5 * (lo + hi)
        for _ in range(2):
            c, dc = count(t)
            step = np.where(dc > 0, (c - target) / np.where(dc > 0, dc, 1.0), 0.0)
            t = np.clip(t - step, lo - (hi - lo), hi + (hi - lo))
        return t

    def evaluate(
        self,
        r_km: NDArray[np.float64],
        beta: float,
        tau: float,
        *,
        order: int = 1,
        weights: NDArray[np.float64] | None = None,
        row_weights: NDArray[np.float64] | None = None,
    ) -> tuple[float, NDArray | None, NDArray | None, NDArray | None]:
        """``(phi, grad (N, D), hess (N, D, D) or None, t* (N,) or None)`` at ``r (N, D)``
        [km], ``D`` = :attr:`dims`.

        ``order``: 0 the value only, 1 the gradient too, 2 the Hessian too. ``weights``
        ``(N, K)``: ``p5``'s frozen-rank model ``sum_k a_ik R~_k`` instead of its CVaR
        (no auxiliary then). ``row_weights`` ``(N,)``: ``phi = sum_i w_i C~(r_i) / K``
        (a quadrature; default all 1).
        """
        r_km = np.asarray(r_km, dtype=float)
        w = np.ones(self.n_steps) if row_weights is None else np.asarray(row_weights, float)
        wg, wh = w[:, None] / self.scale, w[:, None, None] / self.scale
        if self.n_aux and weights is None:
            t = self.solve_aux(r_km, beta, tau)
            c, g, h = self._hess(*self._args(r_km, t, beta, tau, None))
            # The Schur complement: the Hessian of t -> max eliminated (H_tt < 0).
            k = self.dims
            htt = np.minimum(h[:, k, k], -1e-300)
            hrt = h[:, :k, k]
            hess = h[:, :k, :k] - hrt[:, :, None] * hrt[:, None, :] / htt[:, None, None]
            return float(w @ c) / self.scale, g[:, :k] * wg, hess * wh, t
        t = np.zeros((self.n_steps, self.n_aux))
        args = self._args(r_km, t, beta, tau, weights)
        if order == 0:
            return (
                float(w @ np.asarray(self.value_fn(*args)).ravel()) / self.scale,
                None,
                None,
                None,
            )
        if order == 1:
            c, g = self.grad_fn(*args)
            grad = np.asarray(g).T[:, : self.dims] * wg
            return float(w @ np.asarray(c).ravel()) / self.scale, grad, None, None
        c, g, h = self._hess(*args)
        k = self.dims
        return float(w @ c) / self.scale, g[:, :k] * wg, h[:, :k, :k] * wh, None


def smoothed_objective(scenario: Scenario, objective: str, n_steps: int) -> SmoothedObjective:
    """The cached :class:`SmoothedObjective` of one structure (scenario, objective, N)."""
    return _cached_objective(scenario, str(objective), int(n_steps))


@cached(32, "(scenario, objective, N) of the SCA rows in use, as the NLP transcriptions")
def _cached_objective(sc: Scenario, objective: str, n: int) -> SmoothedObjective:
    fns = stage_functions(sc, objective)
    rates_fn = None
    if fns.n_aux:  # the soft rates R~(r) (K,), for the auxiliary's root
        r, beta = ca.SX.sym("r", 2), ca.SX.sym("beta")
        rates = LINK_BUILDERS[sc.backhaul](sc, r, beta).soft_rates()
        rates_fn = ca.Function("soft_rates", [r, beta], [rates])
    return mapped_objective(fns, n, float(sc.n_ue), rates_fn)


def mapped_objective(
    fns: StageFunctions, n: int, scale: float, rates_fn: ca.Function | None, dims: int = 2
) -> SmoothedObjective:
    """The :class:`SmoothedObjective` of the per-step functions ``fns`` (positions of ``dims``
    coordinates [km]) and soft rates ``rates_fn`` (``(r, beta) -> R~ (K,)``, None without an
    auxiliary), mapped over ``n`` steps; ``scale`` is ``K``."""
    return SmoothedObjective(
        n_steps=n,
        n_aux=fns.n_aux,
        n_weights=fns.n_weights,
        scale=scale,
        grad_fn=fns.gradient.map(n, MAP_MODE),
        hess_fn=fns.hessian.map(n, MAP_MODE),
        value_fn=fns.value.map(n, MAP_MODE),
        rates_fn=None if rates_fn is None else rates_fn.map(n, MAP_MODE),
        dims=dims,
    )


class CompiledProgramme:
    """What a DPP subproblem built once per structure keeps per conic solver: CVXPY's
    canonicalisation (:meth:`compile`) and a fast re-solve object (:meth:`direct`).

    Mixed into the subproblem dataclasses, which hold ``problem``, ``compiled`` (solver
    names) and ``fast`` (objects by solver name), say which variables a solve returns
    (:attr:`solution_variables`) and how their data become parameter values
    (:meth:`values`).
    """

    problem: cp.Problem
    compiled: set[str]
    fast: dict[str, Any]

    @property
    def solution_variables(self) -> tuple[cp.Variable, ...]:
        raise NotImplementedError

    def values(self, **data: Any) -> dict[cp.Parameter, Any]:
        """``{Parameter: value}`` of the subproblem's data, each in its parameter's shape."""
        raise NotImplementedError

    def set(self, **data: Any) -> None:
        """Set every parameter (as :meth:`values` gives them) through ``Parameter.value``,
        which validates them; values only, the canonicalised problem is reused. Hold the
        subproblem's lock."""
        for param, value in self.values(**data).items():
            param.value = value

    def compile(self, solver: str) -> bool:
        """Canonicalise the problem for ``solver`` now (CVXPY caches the parametrised
        programme), once per solver; later solves only refill the data. The parameters
        must hold values. Returns whether it compiled (False: it already had)."""
        if solver in self.compiled:
            return False
        self.problem.get_problem_data(solver)
        self.compiled.add(solver)
        return True

    def direct(
        self, solver: str, build: Callable[[cp.Problem, tuple[cp.Variable, ...]], _T | None]
    ) -> _T | None:
        """A fast re-solve object for ``solver``: ``build(problem, solution_variables)``,
        built once (lazily) and kept per solver name; None where ``build`` gives none.

        For CLARABEL the method layer builds
        :class:`~trajopt.solvers.clarabel_direct.ClarabelDirect`: from CVXPY's compiled
        programme straight to Clarabel, the same data and solution as
        :func:`~trajopt.solvers.conic.solve_conic`. Compiles first; the parameters must
        hold values. Call with the subproblem's lock held.
        """
        if solver not in self.fast:
            self.compile(solver)
            self.fast[solver] = build(self.problem, self.solution_variables)
        return cast("_T | None", self.fast[solver])


@dataclass(frozen=True, eq=False)
class Subproblem(CompiledProgramme):
    """The parametrised convex subproblem of one structure (``N``, model), built once.

    Attributes
    ----------
    n_steps : int
        ``N``; the free waypoints are ``r_1 .. r_{N-1}`` (``n_free = N - 1 >= 1``).
    model : str
        A key of :data:`MODELS`.
    problem : cvxpy.Problem
        DPP (``problem.is_dpp()``), maximising the model of the step.
    step : cvxpy.Variable
        ``d`` ``(n_free, 2)`` [km].
    params : dict of str to cvxpy.Parameter
        ``grad (n_free, 2)``, ``factor (4, n_free)`` (rows ``L_00, L_01, L_10, L_11``;
        second model only), ``center (n_free, 2)`` [km], ``radius`` [km], ``start`` and
        ``destination`` (2,) [km], ``max_step`` [km], ``lo``, ``hi`` [km].
    lock : threading.Lock
        Held by a caller between setting the parameters and reading the solution, since
        the problem is shared by every solve of its structure; and around :meth:`compile`
        and :meth:`direct`. A solve through :meth:`direct`'s object touches neither the
        parameters nor the solution, and needs no lock.
    """

    n_steps: int
    model: str
    problem: cp.Problem
    step: cp.Variable
    params: dict[str, cp.Parameter]
    side: SideStructure = field(default_factory=SideStructure)
    #: The side rows' variables a solve returns besides the step (``"e"``: the energy model).
    aux: dict[str, cp.Variable] = field(default_factory=dict, repr=False)
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)
    compiled: set[str] = field(default_factory=set, repr=False)
    #: :meth:`direct`'s objects (None: that solver has none), by solver name.
    fast: dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def n_free(self) -> int:
        return self.n_steps - 1

    @property
    def solution_variables(self) -> tuple[cp.Variable, ...]:
        """``(step,)``, then ``e`` when the energy model is in: what a solve returns."""
        return (self.step,) + ((self.aux["e"],) if "e" in self.aux else ())

    def values(
        self,
        *,
        center_km: NDArray[np.float64],
        grad: NDArray[np.float64],
        factor: NDArray[np.float64] | None,
        radius_km: float,
        start_km: ArrayLike,
        destination_km: ArrayLike,
        max_step_km: float,
        square_km: tuple[float, float],
        side: Mapping[str, Any] | None = None,
    ) -> dict[cp.Parameter, Any]:
        """Every parameter's value, ``{Parameter: value}`` in its shape (``center`` and
        ``grad`` ``(n_free, 2)``, ``factor`` ``(n_free, 2, 2)`` given, stored ``(4,
        n_free)``; ``side`` the side rows' by name,
        :attr:`trajopt.formulations.sca_side.SidePoint.values`); what :meth:`set` assigns
        and :meth:`direct`'s object takes as is."""
        p = self.params
        out: dict[cp.Parameter, Any] = {p["center"]: center_km, p["grad"]: grad}
        if "factor" in p:
            f = np.zeros((self.n_free, 2, 2)) if factor is None else factor
            out[p["factor"]] = f.reshape(self.n_free, 4).T
        out[p["radius"]] = float(radius_km)
        out[p["start"]] = np.asarray(start_km, dtype=float)
        out[p["destination"]] = np.asarray(destination_km, dtype=float)
        out[p["max_step"]] = float(max_step_km)
        out[p["lo"]], out[p["hi"]] = (float(v) for v in square_km)
        for name, value in (side or {}).items():
            if name in p:
                out[p[name]] = value
            elif not name.endswith("_pen"):  # the restoration's penalties: its form only
                raise KeyError(f"the subproblem has no side parameter {name!r}")
        return out


def subproblem(n_steps: int, model: str, side: SideStructure | None = None) -> Subproblem:
    """The cached :class:`Subproblem` of ``N = n_steps >= 2`` waypoint steps, ``model``
    and the side rows ``side`` (:mod:`trajopt.formulations.sca_side`; None: none).

    Raises
    ------
    UnknownNameError
        For a model not in :data:`MODELS`.
    """
    lookup(MODELS, model, "model")
    return _cached_subproblem(int(n_steps), str(model), side or SideStructure())


#: Subproblems built so far (the cache's misses), for the tests of "built once": by
#: ``(N, model)``, and ``(N, model, side)`` for one with side rows.
BUILD_COUNT: dict[tuple[Any, ...], int] = {}


@cached(32, "(N, model, side rows) with no network: one N per mission length, two models")
def _cached_subproblem(n: int, model: str, side: SideStructure) -> Subproblem:
    key = (n, model, side) if side else (n, model)
    BUILD_COUNT[key] = BUILD_COUNT.get(key, 0) + 1
    m = n - 1
    d = cp.Variable((m, 2), name="d")
    p = {
        "grad": cp.Parameter((m, 2), name="grad"),
        "center": cp.Parameter((m, 2), name="center"),
        "radius": cp.Parameter(nonneg=True, name="radius"),
        "start": cp.Parameter(2, name="start"),
        "destination": cp.Parameter(2, name="destination"),
        "max_step": cp.Parameter(nonneg=True, name="max_step"),
        "lo": cp.Parameter(name="lo"),
        "hi": cp.Parameter(name="hi"),
    }
    r = p["center"] + d
    path = cp.vstack([cp.reshape(p["start"], (1, 2), order="C"), r,
                      cp.reshape(p["destination"], (1, 2), order="C")])  # fmt: skip
    gain = cp.sum(cp.multiply(p["grad"], d))
    if model == "second":
        # -|L_i^T d_i|^2 with L a parameter: parameter times variable inside the square
        # is DPP (a quad_form with a parameter matrix would not be).
        f = p["factor"] = cp.Parameter((4, m), name="factor")
        u0 = cp.multiply(f[0], d[:, 0]) + cp.multiply(f[2], d[:, 1])
        u1 = cp.multiply(f[1], d[:, 0]) + cp.multiply(f[3], d[:, 1])
        gain = gain - cp.sum_squares(u0) - cp.sum_squares(u1)
    side_rows, penalty, aux = add_side(side, n, d, path, p) if side else ([], 0, {})
    # with side rows that need it, the speed cones are the epigraph t of the segments
    speed = aux["t"] if "t" in aux else cp.norm(path[1:] - path[:-1], 2, axis=1)
    constraints = [
        speed <= p["max_step"],
        r >= p["lo"],
        r <= p["hi"],
        # the trust region as two-sided bounds: abs() would add epigraph variables
        d <= p["radius"],
        d >= -p["radius"],
        *side_rows,
    ]
    problem = cp.Problem(cp.Maximize(gain - penalty if side else gain), constraints)
    return Subproblem(n, model, problem, d, p, side, {k: v for k, v in aux.items() if k == "e"})
