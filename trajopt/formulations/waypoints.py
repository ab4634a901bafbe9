r"""The waypoint NLP of problem (3): positions ``r_0 .. r_N`` at the DP's time step, in CasADi.

.. math::
    \max_{r, t} \sum_{i=0}^{N-1} \tilde C_\beta(r_i, t_i)
    \quad\text{s.t.}\quad r_0 = \text{start},\; r_N = \text{destination},\;
    \frac{|r_{i+1} - r_i|^2}{(V_{max}\delta)^2} - 1 \le 0,\;
    r_i \in \text{flight square},

in kilometres (IPOPT is sensitive to scaling), with ``N`` auxiliaries ``t_i`` for ``p5`` and
the objective divided by ``K``; optional finite-difference acceleration and turn limits
(``kinematic``). The derivation of the constraints is in ``docs/surrogates.md``.

Build once, solve many: the programme is built once per scenario, N, objective and
kinematic flag. With compiled functions (:func:`share_per_shape`), that of ``pf`` is built
once per *shape* instead (the sizes and physics options of
:func:`~trajopt.formulations.soft_network.shape_key`), the network as the tail of its
parameters ``p`` (:func:`~trajopt.formulations.soft_network.network_data`): the transcription
of a scenario is that programme with its network's data, so every network of the shape
runs the same compiled code and the same solvers (``sum`` and ``p5`` keep their network in
the programme: :data:`~trajopt.formulations.surrogates.PARAMETRIC_OBJECTIVES` says why).

Side constraints (``docs/posing.md``) are rows of the programme, part of its structure:
each constraint's smooth form written with the primitives of
:class:`~trajopt.formulations.smooth_side.WaypointContext` (sub-node points along every
segment, the soft capacities, the length and the energy of the segments), after the
limits. An energy penalty ``- lambda E`` joins the objective with ``lambda`` the last
parameter but the lines, and weighted PF's weights are parameters too: one build per
structure. Built with ``per_solve``, the context offers data fixed per solve (a no-fly
polygon's lines, a path budget's segment lengths), the last parameters of ``p``, which
:meth:`Transcription.params` picks at the solve's start point.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import TrajoptError
from trajopt.formulations import codegen
from trajopt.formulations.numpy_stage_map import numpy_stage_maps
from trajopt.formulations.smooth_side import SideRows, WaypointContext, side_rows
from trajopt.formulations.soft_network import network_data
from trajopt.formulations.surrogates import (
    SmoothObjective,
    StageFunctions,
    shared_stage_functions,
    shared_stage_key,
    smooth_objective,
    soft_rate_functions,
)
from trajopt.model.scenario import Scenario
from trajopt.problem.constraints.base import Constraint
from trajopt.problem.objectives import Objective
from trajopt.util.caches import build_cache, cached
from trajopt.util.lru import BuildCache

__all__ = [
    "G_MARGIN",
    "PARAM_NAMES",
    "Transcription",
    "block_sparsity",
    "line_waypoints",
    "objective_functions",
    "per_solve_data",
    "share_per_shape",
    "stage_weights",
    "transcription",
    "with_per_solve",
]

#: Every constraint is ``g <= -G_MARGIN`` (relative, on squared lengths): IPOPT may end up
#: to ~1e-8 beyond a bound (``constr_viol_tol``, ``bound_relax_factor``), so the limits
#: (speed, acceleration, turn) hold exactly, not just to IPOPT's tolerance.
G_MARGIN = 1e-7
#: Smoothing of ``|v_i||v_{i+1}|`` in the turn-rate constraint (normalised speeds).
_TURN_EPS = 1e-3
#: Parameter vector layout of the NLP (followed, for ``p5``, by the ``(K, N)`` rank weights
#: ``a``, column-major, then by the network's data, ``n_data`` numbers).
PARAM_NAMES: tuple[str, ...] = ("beta", "tau", "inv_step2", "inv_acc2", "cos_turn", "theta")
#: How the per-step functions are mapped over the steps.
MAP_MODE = "serial"


def block_sparsity(n: int, d: int) -> ca.Sparsity:
    """Sparsity of ``blockdiag(H_0 .. H_{N-1}, 0_{2x2})`` with dense ``d x d`` blocks.

    Its nonzeros, in CasADi's column-major order, are exactly ``vec([H_0 ... H_{N-1}])``.
    """
    rows = [i * d + r for i in range(n) for c in range(d) for r in range(d)]
    cols = [i * d + c for i in range(n) for c in range(d) for r in range(d)]
    return ca.Sparsity.triplet(n * d + 2, n * d + 2, rows, cols)


def objective_functions(
    fns: StageFunctions, n: int, native: bool | None = None
) -> tuple[tuple[ca.Function, ca.Function, ca.Function], str]:
    """The per-step ``value``, ``(C, grad)`` and ``(C, grad, Hessian)`` mapped over ``n`` steps.

    Plain CasADi functions, with no Python on the path; IPOPT calls each at its own
    points (``f`` at every trial point, the gradient and the Hessian at accepted ones).
    With ``native`` (default: :func:`trajopt.formulations.codegen.enabled`; the
    transcriptions ask for it only for the parametric functions they share per shape) the
    three per-step functions are compiled C (:func:`~trajopt.formulations.codegen.compiled`,
    cached on disk), else CasADi's virtual machine evaluates them.

    Returns
    -------
    (value, gradient, hessian), status
        ``status`` is ``"off"`` or the codegen statuses of the three functions
        (``"compiled"``, ``"cached"``, ``"no-compiler"``, ``"failed: ..."``), the
        worst first.
    """
    stage = (fns.value, fns.gradient, fns.hessian)
    if native is None:
        native = codegen.enabled()
    status = "off"
    if native:
        out = [codegen.compiled(f, reverse=f is fns.value) for f in stage]
        if all(c.native for c in out):
            stage = tuple(c.function for c in out)
        # all or nothing: one failure leaves every function in the virtual machine
        worst = sorted({c.status for c in out}, key=lambda t: (t in ("compiled", "cached"), t))
        status = worst[0] if not all(c.native for c in out) else ", ".join(worst)
    value, gradient, hessian = (f.map(n, MAP_MODE) for f in stage)
    return (value, gradient, hessian), status


def _kinematic_function() -> ca.Function:
    """``(r_prev, r, r_next, inv_acc2, cos_turn, inv_step2) -> (g_acc, g_turn)`` (SX)."""
    r0, r1, r2 = (ca.SX.sym(n, 2) for n in ("r0", "r1", "r2"))
    inv_acc2, cos_turn, inv_step2 = ca.SX.sym("ia"), ca.SX.sym("ct"), ca.SX.sym("is")
    g_acc = ca.sumsqr(r2 - 2 * r1 + r0) * inv_acc2 - 1.0
    scale = ca.sqrt(inv_step2)
    v1, v2 = (r1 - r0) * scale, (r2 - r1) * scale
    prod = ca.sqrt(ca.sumsqr(v1) * ca.sumsqr(v2) + _TURN_EPS**2) - _TURN_EPS
    g_turn = cos_turn * prod - ca.dot(v1, v2)
    return ca.Function("kin", [r0, r1, r2, inv_acc2, cos_turn, inv_step2], [g_acc, g_turn])


@dataclass(frozen=True, eq=False)
class Transcription:
    """The NLP of one structure (scenario, N, objective, kinematic), built once.

    ``x`` interleaves each step's position and auxiliaries without the fixed endpoints,
    ``x = (t_0, r_1, t_1, ..., r_{N-1}, t_{N-1})`` [km, bps/Hz] (``2 (N - 1) + N n_aux``
    variables), so that the objective's Hessian is block diagonal with dense ``d x d``
    blocks, ``d = 2 + n_aux``.

    Attributes
    ----------
    nlp : dict
        CasADi NLP ``{"x", "p", "f", "g"}`` (MX); ``f`` is the *negated* surrogate
        divided by ``obj_scale`` (solvers minimise), the per-step SX value function
        mapped over the steps.
    nlp_cached : dict
        The NLP the solvers are built on (the same dict as ``nlp``: the name is the
        solvers' programme interface, shared with the OCP programmes).
    derivatives : dict
        ``{"grad_f", "hess_lag", "hess_lag_full"}`` passed to ``nlpsol`` instead of its
        autogenerated ones (``hess_lag`` is the upper triangle IPOPT takes,
        ``hess_lag_full`` the symmetric matrix ``sqpmethod`` takes): plain CasADi
        functions of the per-step SX gradient and Hessian mapped over the steps
        (:func:`objective_functions`; for ``pf`` on a log-affine link, the hand-derived
        ones of :func:`~trajopt.formulations.surrogates.stage_functions`), the block
        diagonal Hessian placed in its sparsity without any Python on the path; the
        constraints' Hessian is CasADi's exact one of the MX constraints.
    n_steps, n_aux, n_x, n_g : int
    n_weights : int
        ``K`` for a weighted surrogate (``p5``'s frozen-rank weights, weighted PF's own: both
        parameters), else 0.
    n_data : int
        Length of the network's data at the end of ``p`` (0: the network is in the
        programme).
    data : ndarray
        That data for ``scenario``'s network (:meth:`params` appends it).
    shared : Transcription or None
        The programme of the shape this one binds to a network (its ``nlp``,
        ``derivatives`` and ``lock`` are the shared one's): solvers are cached on it, so
        every network of a shape runs the same solver objects. None: this one.
    obj_scale : float
        ``K``: the objective is per UE, so that its gradients are O(1).
    codegen : str
        How the per-step functions are evaluated: ``"off"`` (CasADi's virtual machine),
        else the status of their compiled code (:func:`objective_functions`).
    lock : threading.Lock
        Held while one of its solvers runs: the solvers (and their work memory) are
        shared, so concurrent solves of one structure (threads) take turns.
    ranked : bool
        Whether the weights are a percentile's frozen ranks (``p5``), set per stage.
    side : SideRows or None
        The side constraints' rows, the last ``side.n`` of ``g``
        (:func:`~trajopt.formulations.smooth_side.side_rows`).
    constraints : tuple of Constraint
        The side constraints those rows hold.
    penalised : bool
        Whether ``p`` ends with an energy penalty's ``lambda`` [1/J].
    objective_weights : (K,) or None
        The weights of a weighted surrogate that is not ranked (weighted PF), which
        :meth:`params` sets when no stage weights are given.
    energy_weight : float [1/J]
        The penalty's ``lambda``, which :meth:`params` appends.
    callbacks : StageMaps or None
        The NumPy stage maps of ``pf``
        (:func:`~trajopt.formulations.numpy_stage_map.numpy_stage_maps`), held as long as
        the programme's solvers call them; ``codegen`` is then ``"numpy"``.
    per_solve_fills : tuple of callable
        Per block of data fixed per solve (a polygon's lines, the segments' lengths of a
        path budget: :class:`~trajopt.formulations.smooth_side.WaypointContext`), its
        ``fill(waypoints (N+1, 2)) -> (a (N, 2), b (N,))``: the last ``3 N`` parameters
        each, in order.
    """

    scenario: Scenario
    n_steps: int
    objective: str
    kinematic: bool
    nlp: dict[str, Any]
    nlp_cached: dict[str, Any]
    derivatives: dict[str, ca.Function]
    n_aux: int
    n_weights: int
    n_x: int
    n_g: int
    obj_scale: float
    f_fun: ca.Function
    codegen: str = "off"
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)
    n_data: int = 0
    data: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0), repr=False)
    shared: Transcription | None = field(default=None, repr=False)
    ranked: bool = False
    side: SideRows | None = field(default=None, repr=False)
    constraints: tuple[Constraint, ...] = ()
    penalised: bool = False
    objective_weights: NDArray[np.float64] | None = field(default=None, repr=False)
    energy_weight: float = 0.0
    callbacks: Any = field(default=None, repr=False)
    per_solve_fills: tuple[Callable[..., Any], ...] = ()

    @property
    def n_side(self) -> int:
        """Rows of the side constraints (the last of ``g``)."""
        return 0 if self.side is None else self.side.n

    def with_objective(self, smooth: SmoothObjective) -> Transcription:
        """This programme with ``smooth``'s values: the weights and ``lambda`` its
        :meth:`params` set (the solvers stay the programme's own)."""
        w = None if smooth.weights is None else np.asarray(smooth.weights, dtype=float)
        if w is not None and w.shape != (self.n_weights,):
            raise TrajoptError(f"the objective has {w.size} weights for {self.n_weights} UEs")
        return dataclasses.replace(
            self,
            objective_weights=w,
            energy_weight=float(smooth.energy_weight),
            shared=self.solver_programme,
        )

    @property
    def solver_programme(self) -> Transcription:
        """The programme its solvers are built on and cached by (the shape's)."""
        return self if self.shared is None else self.shared

    def bind(self, scenario: Scenario) -> Transcription:
        """This shape's programme with ``scenario``'s network as its data (none when the
        network is in the programme: ``n_data == 0``)."""
        data = network_data(scenario) if self.n_data else np.zeros(0)
        if data.size != self.n_data:
            raise TrajoptError(
                f"the network has {data.size} data values; the programme takes {self.n_data}"
            )
        return dataclasses.replace(self, scenario=scenario, data=data, shared=self.solver_programme)

    @property
    def block(self) -> int:
        """``d = 2 + n_aux``: variables per step."""
        return 2 + self.n_aux

    def _endpoints_km(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        sc = self.scenario
        return np.asarray(sc.start, float) / 1000.0, np.asarray(sc.destination, float) / 1000.0

    def _pack_full(self, waypoints_m: ArrayLike, aux: ArrayLike | None) -> NDArray[np.float64]:
        """``(r_0, t_0, ..., r_{N-1}, t_{N-1}, r_N)`` [km]: every waypoint, endpoints included."""
        wp = np.asarray(waypoints_m, dtype=float)
        n = self.n_steps
        if wp.shape != (n + 1, 2):
            raise TrajoptError(f"warm start waypoints must have shape ({n + 1}, 2); got {wp.shape}")
        if not np.all(np.isfinite(wp)):
            raise TrajoptError("warm start waypoints must be finite numbers (metres)")
        return _packed(wp, self.n_aux, aux)

    def _unpack_full(self, full: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
        n, d = self.n_steps, 2 + self.n_aux
        z = full[: n * d].reshape(n, d)
        wp = np.vstack([z[:, :2], full[n * d :][None, :]]) * 1000.0
        return wp, z[:, 2:].copy()

    def pack(self, waypoints_m: ArrayLike, aux: ArrayLike | None = None) -> NDArray[np.float64]:
        """``x`` from waypoints ``(N+1, 2)`` [m] and auxiliaries ``(N, n_aux)``.

        The endpoints are not variables (``x`` leaves out ``r_0`` and ``r_N``):
        IPOPT's treatment of fixed variables evaluates the objective's gradient twice
        per iteration, which dropping them from ``x`` avoids, on the same programme.
        """
        return self._pack_full(waypoints_m, aux)[2:-2]

    def unpack(self, x: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Waypoints ``(N+1, 2)`` [m] (the fixed endpoints included) and auxiliaries
        ``(N, n_aux)`` from ``x``."""
        start, end = self._endpoints_km()
        x = np.asarray(x, dtype=float).ravel()
        return self._unpack_full(np.concatenate([start, x, end]))

    def _bounds_full(
        self,
        center_m: ArrayLike | None,
        radius_m: float | None,
        fix_aux: bool,
    ) -> dict[str, NDArray[np.float64]]:
        sc = self.scenario
        lo, hi = (v / 1000.0 for v in sc.flight_square)
        n, d = self.n_steps, 2 + self.n_aux
        lbx = np.full((n, d), -np.inf)
        ubx = np.full((n, d), np.inf)
        lbx[:, :2], ubx[:, :2] = lo, hi
        if center_m is not None and radius_m is not None:
            c = np.asarray(center_m, dtype=float)[:n] / 1000.0
            lbx[:, :2] = np.maximum(lbx[:, :2], c - radius_m / 1000.0)
            ubx[:, :2] = np.minimum(ubx[:, :2], c + radius_m / 1000.0)
        if fix_aux:
            lbx[:, 2:] = ubx[:, 2:] = 0.0
        start, end = self._endpoints_km()
        lbx[0, :2] = ubx[0, :2] = start
        n_limits = self.n_g - self.n_side
        side_lb, side_ub = (self.side.lb, self.side.ub) if self.side else (np.zeros(0),) * 2
        return {
            "lbx": np.concatenate([lbx.ravel(), end]),
            "ubx": np.concatenate([ubx.ravel(), end]),
            "lbg": np.concatenate([np.full(n_limits, -np.inf), side_lb]),
            "ubg": np.concatenate([np.full(n_limits, -G_MARGIN), side_ub]),
        }

    def bounds(
        self,
        center_m: ArrayLike | None = None,
        radius_m: float | None = None,
        fix_aux: bool = False,
    ) -> dict[str, NDArray[np.float64]]:
        """``lbx, ubx, lbg, ubg``: the flight square, the limits ``g <= -G_MARGIN``, the
        side constraints' rows within their tightened bounds.

        Parameters
        ----------
        center_m, radius_m : (N+1, 2) [m] and float [m], optional
            A trust region: each waypoint also within ``radius_m`` (per axis) of
            ``center_m`` (used by the pipeline's local restarts).
        fix_aux : bool
            Fix the auxiliaries at 0 (when the objective does not use them).
        """
        full = self._bounds_full(center_m, radius_m, fix_aux)
        return {**full, "lbx": full["lbx"][2:-2], "ubx": full["ubx"][2:-2]}

    def params(
        self,
        beta: float,
        tau: float = 0.01,
        theta: float = 1.0,
        weights: ArrayLike | None = None,
        at: ArrayLike | None = None,
    ) -> NDArray[np.float64]:
        """The parameter vector ``p`` of one stage (layout :data:`PARAM_NAMES`, then ``a``,
        the network's data, an energy penalty's ``lambda``, and the data fixed per solve,
        picked on the waypoints ``at`` ``(N+1, 2)`` [m], the solve's start: required when
        the programme has :attr:`per_solve_fills`).

        ``theta`` and ``weights`` (``(N, K)``, the frozen-rank weights of ``p5``) only
        matter for ``p5``: ``theta = 1`` is the CVaR surrogate, ``theta = 0`` the
        weighted soft rates ``sum_k a_ik R~_k(r_i)``. Without ``weights``, a weighted
        surrogate that is not ranked reads :attr:`objective_weights` at every step.
        """
        sc = self.scenario
        step = sc.v_max * sc.delta / 1000.0  # km per step
        acc = sc.a_max * sc.delta**2 / 1000.0  # km per step^2
        turn = min(math.radians(sc.turn_rate_max_deg_s) * sc.delta, math.pi)
        head = [beta, tau, 1.0 / step**2, 1.0 / acc**2, math.cos(turn), theta]
        a = stage_weights(self.n_steps, self.n_weights, weights, self.objective_weights)
        tail = [self.energy_weight] if self.penalised else []
        return np.concatenate(
            [np.asarray(head, dtype=float), a.ravel(), self.data, tail, self._per_solve_at(at)]
        )

    def _per_solve_at(self, at: ArrayLike | None) -> NDArray[np.float64]:
        """The data fixed per solve, ``vec([a^T; b^T])`` per block, on the waypoints ``at``."""
        return per_solve_data(self.per_solve_fills, at)

    def surrogate_value(self, x: ArrayLike, p: ArrayLike) -> float:
        """``sum_{i<N} C~(r_i, t_i)`` at ``x`` for parameters ``p`` (units of the objective)."""
        return -float(self.f_fun(np.asarray(x, float), np.asarray(p, float))) * self.obj_scale


def stage_weights(
    n_steps: int, n_weights: int, weights: ArrayLike | None, objective_weights: Any
) -> NDArray[np.float64]:
    """The weights ``a`` ``(N, n_weights)`` of one stage's parameters: ``weights`` (``p5``'s
    frozen ranks) when given, else the objective's own ``objective_weights`` at every step
    (a weighted surrogate), else zeros."""
    a = np.zeros((n_steps, n_weights))
    if weights is None and objective_weights is not None:
        weights = np.broadcast_to(objective_weights, a.shape)
    if weights is not None and n_weights:
        a[:] = np.asarray(weights, dtype=float).reshape(n_steps, n_weights)
    return a


def per_solve_data(
    fills: tuple[Callable[..., Any], ...], at: ArrayLike | None
) -> NDArray[np.float64]:
    """The data fixed per solve of a programme's ``fills``, ``vec([a^T; b^T])`` per block,
    picked on the waypoints ``at`` ``(N+1, 2)`` [m] (their plane's columns, with altitude)."""
    if not fills:
        return np.zeros(0)
    if at is None:
        raise TrajoptError("this programme's data is picked at a start: pass at=waypoints")
    wp = np.asarray(at, dtype=float)[:, :2]
    out = []
    for fill in fills:
        a, b = fill(wp)
        out.append(np.column_stack([a, b]).ravel())
    return np.concatenate(out)


def share_per_shape() -> bool:
    """Whether ``pf`` programmes are built per shape: when their functions are compiled
    (:func:`trajopt.formulations.codegen.enabled` and a compiler), which pays only if the
    code is shared by a shape's networks. In CasADi's virtual machine the one-hot cells of
    the parametric functions cost more per evaluation than the builds they save (pf on the
    paper network: 15 516 instructions in the Hessian instead of 12 016; a repeated solve
    0.158 s instead of 0.124 s, ``benchmarks/bench_nlp.py --quick``), so the network stays
    in the programme."""
    return codegen.enabled() and codegen.find_compiler() is not None


def _build(
    sc: Scenario,
    n: int,
    objective: str | Objective | SmoothObjective,
    kinematic: bool,
    per_shape: bool = False,
    constraints: tuple[Constraint, ...] = (),
    per_solve: bool = False,
) -> Transcription:
    """The programme of ``sc`` (``per_shape``: of its shape, not bound to a network; its
    stage functions: :func:`~trajopt.formulations.surrogates.shared_stage_functions`;
    ``per_solve``: data fixed per solve offered to the constraints)."""
    smooth = smooth_objective(objective)
    # pf's NumPy stage (one pass per point) needs no SX stage functions: built only without it
    numpy_maps = None if per_shape else numpy_stage_maps(sc, smooth.surrogate, n)
    if numpy_maps is not None:
        (value_map, grad_map, hess_map), native = numpy_maps.maps, "numpy"
        n_aux = n_w = n_data = 0
    else:
        fns = shared_stage_functions(sc, smooth.surrogate, per_shape)[0]
        n_aux, n_w, n_data = fns.n_aux, fns.n_weights, fns.n_data
        # Compiled code pays only when shared by a shape's networks: a per-network programme
        # would compile a library per network, seconds to a minute each.
        shared = codegen.enabled() and n_data > 0
        (value_map, grad_map, hess_map), native = objective_functions(fns, n, shared)
    d = 2 + n_aux
    n_z = d * n
    # x leaves the fixed endpoints out (see Transcription.pack); ``full`` puts them back.
    x = ca.MX.sym("x", n_z - 2)
    start = ca.DM(np.asarray(sc.start, float) / 1000.0)
    end = ca.DM(np.asarray(sc.destination, float) / 1000.0)
    full = ca.vertcat(start, x, end)
    n_head = len(PARAM_NAMES)
    penalised = smooth.energy_model is not None
    p = ca.MX.sym("p", n_head + n * n_w + n_data + int(penalised))
    beta, tau, inv_step2, inv_acc2, cos_turn, theta = ca.vertsplit(p[:n_head])
    weights = ca.reshape(p[n_head : n_head + n * n_w], n_w, n) if n_w else ca.MX(0, n)
    # the same for every step: the maps repeat it
    net = p[n_head + n * n_w : n_head + n * n_w + n_data]
    z = ca.reshape(full[:n_z], d, n)  # column i = (r_i, t_i)
    pos = ca.horzcat(z[:2, :], end)  # (2, N+1), column i = r_i
    aux = z[2:, :]
    scale = float(sc.n_ue)
    args = (z[:2, :], aux, beta, tau, theta, weights, *([net] if n_data else []))
    f = -ca.sum2(value_map(*args)) / scale
    c_g, grad = grad_map(*args)
    f_value = -ca.sum2(c_g) / scale
    # Derivatives in the full layout, then the rows and columns of x (r_0 and r_N dropped).
    grad_f = ca.vec(grad)[2:] * (-1.0 / scale)
    _, _, hess = hess_map(*args)
    hess_f = ca.MX(block_sparsity(n, d), ca.vec(hess))[2:-2, 2:-2] * (-1.0 / scale)

    step = pos[:, 1:] - pos[:, :-1]
    # the rows read the capacities through a stand-in, differentiated by the chain rule
    c_sym = ca.MX.sym("c", sc.n_ue)
    ctx = _context(sc, pos, step, lambda: c_sym, per_solve)
    if penalised:  # + lambda E / K: the objective is minus the surrogate, per UE
        penalty = p[-1] * ctx.at(1).energy(smooth.energy_model.power_of_sq) / scale
        f, f_value = f + penalty, f_value + penalty
        grad_f = grad_f + ca.gradient(penalty, x)
        hess_f = hess_f + ca.hessian(penalty, x)[0]
    g_parts = [(ca.sum1(step**2) * inv_step2 - 1.0).T]
    if kinematic and n >= 2:
        kin = _kinematic_function().map(n - 1, MAP_MODE)
        g_acc, g_turn = kin(pos[:, :-2], pos[:, 1:-1], pos[:, 2:], inv_acc2, cos_turn, inv_step2)
        g_parts += [g_acc.T, g_turn.T]
    g = ca.vertcat(*g_parts)
    lam_f = ca.MX.sym("lam_f")
    side, jac_g = None, None
    if constraints:
        x_line = _packed(line_waypoints(sc, n), n_aux)[2:-2]
        side = side_rows(ctx, constraints, x, (p, c_sym), x_line, G_MARGIN)
        caps = _Capacities(sc, pos, beta, net if n_data else None, n, d)
        g, lam_g, hess_g, jac_g = _with_side(g, side.g, x, c_sym, caps)
    else:
        lam_g = ca.MX.sym("lam_g", int(g.numel()))
        hess_g, _ = ca.hessian(ca.dot(lam_g, g), x)
    n_g = int(g.numel())
    hess_full = lam_f * hess_f + hess_g
    if ctx.stage_data:  # the data fixed per solve joins the parameters, after every other
        p, (f, f_value, grad_f, hess_full, g, jac_g) = with_per_solve(
            p, [sym for sym, _ in ctx.stage_data], [f, f_value, grad_f, hess_full, g, jac_g]
        )
    extra = {} if jac_g is None else {"jac_g": ca.Function("nlp_jac_g", [x, p], [g, jac_g])}
    ins = [x, p, lam_f, lam_g]
    derivatives = {
        "grad_f": ca.Function("nlp_grad_f", [x, p], [f_value, grad_f]),
        "hess_lag": ca.Function("nlp_hess_l", ins, [ca.triu(hess_full)]),
        "hess_lag_full": ca.Function("nlp_hess_l", ins, [hess_full]),
        **extra,
    }
    nlp = {"x": x, "p": p, "f": f, "g": g}
    return Transcription(
        scenario=sc,
        n_steps=n,
        objective=smooth.spec.name,
        kinematic=kinematic,
        nlp=nlp,
        nlp_cached=nlp,
        derivatives=derivatives,
        n_aux=n_aux,
        n_weights=n_w,
        n_x=int(x.numel()),
        n_g=n_g,
        obj_scale=scale,
        f_fun=ca.Function("f", [x, p], [f]),
        codegen=native,
        n_data=n_data,
        ranked=smooth.spec.ranked,
        side=side,
        constraints=tuple(constraints),
        penalised=penalised,
        callbacks=numpy_maps,
        per_solve_fills=tuple(fill for _, fill in ctx.stage_data),
    )


def with_per_solve(p: Any, lines: list[Any], exprs: list[Any]) -> tuple[Any, list[Any]]:
    """A parameter vector ``(p, vec(data_0), vec(data_1), ...)`` and ``exprs`` read on it."""
    sizes = [int(p.numel()), *(int(q.numel()) for q in lines)]
    full = ca.MX.sym("p", sum(sizes))
    ends = np.cumsum([0, *sizes]).tolist()
    parts = [full[a:b] for a, b in itertools.pairwise(ends)]
    new = [
        parts[0],
        *(ca.reshape(v, q.shape[0], q.shape[1]) for v, q in zip(parts[1:], lines, strict=True)),
    ]
    return full, ca.substitute(exprs, [p, *lines], new)


def _context(
    sc: Scenario, pos: Any, steps: Any, capacities: Callable[[], Any], per_solve: bool = False
) -> WaypointContext:
    """The side constraints' primitives on positions ``pos`` (2, N+1) and steps ``steps``
    (2, N) [km], the capacities given by ``capacities() -> (K, 1)`` (``per_solve``: data fixed
    per solve offered)."""
    return WaypointContext(
        pos_km=pos, steps_km=steps, step_m=sc.v_max * sc.delta, dt=sc.delta, n_ue=sc.n_ue,
        capacities=capacities, per_solve=per_solve,
    )  # fmt: skip


class _Capacities:
    """The soft capacities ``C(x) = (1/N) sum_{i<N} R~(r_i)`` (K, 1) of positions ``pos``
    (2, N+1) [km] at ``beta``, their Jacobian ``C_x`` (K, n_x) and, for weights ``mu`` (K,),
    ``sum_k mu_k d2C_k/dx2`` (n_x, n_x): the per-step soft rates and their own
    derivatives mapped over the steps, placed at each step's position in ``x`` (block
    ``d`` per step, ``r_0`` and ``r_N`` left out), so that no derivative of a capacity
    costs more than one sweep per position coordinate.
    """

    def __init__(self, sc: Scenario, pos: Any, beta: Any, net: Any, n: int, d: int) -> None:
        fns = soft_rate_functions(sc, parametric=net is not None)
        self._fns, self._r, self._beta, self._n, self._d = fns, pos[:, :n], beta, n, d
        self._net = [] if net is None else [net]
        self._k = sc.n_ue
        self.value = ca.sum2(fns.value.map(n, MAP_MODE)(self._r, beta, *self._net)) / n

    def jacobian(self) -> Any:
        """``C_x``, ``(K, n_x)``."""
        n, d, k = self._n, self._d, self._k
        jac = self._fns.jacobian.map(n, MAP_MODE)(self._r, self._beta, *self._net)  # (K, 2N)
        cols = [i * d + a for i in range(n) for a in range(2) for _ in range(k)]
        rows = [row for _ in range(2 * n) for row in range(k)]
        sp = ca.Sparsity.triplet(k, n * d + 2, rows, cols)
        return ca.MX(sp, ca.vec(jac))[:, 2:-2] / n

    def weighted_hessian(self, mu: Any) -> Any:
        """``sum_k mu_k d2C_k/dx2``, ``(n_x, n_x)``."""
        n, d = self._n, self._d
        h = self._fns.hessian.map(n, MAP_MODE)(self._r, self._beta, mu, *self._net)  # (2, 2N)
        rows = [i * d + r for i in range(n) for c in range(2) for r in range(2)]
        cols = [i * d + c for i in range(n) for c in range(2) for r in range(2)]
        sp = ca.Sparsity.triplet(n * d + 2, n * d + 2, rows, cols)
        return ca.MX(sp, ca.vec(h))[2:-2, 2:-2] / n


def _with_side(
    g_limits: Any, g_side: Any, x: Any, c_sym: Any, caps: _Capacities
) -> tuple[Any, Any, Any, Any]:
    """``g`` (the limits, then the side rows at ``c = C(x)``), the multipliers ``lam_g``,
    the Hessian of ``lam_g . g`` and the Jacobian of ``g``, the side rows ``G(x, c)``
    differentiated through the capacities by the chain rule:
    ``J = G_x + G_c C_x`` and ``H = L_xx + L_xc C_x + C_x^T L_cx + C_x^T L_cc C_x +
    sum_k (dL/dc_k) d2C_k/dx2``, ``L = lam . G``."""
    n_lim, n_x = int(g_limits.numel()), int(x.numel())
    lam_g = ca.MX.sym("lam_g", n_lim + int(g_side.numel()))
    hess_lim, _ = ca.hessian(ca.dot(lam_g[:n_lim], g_limits), x)
    jac = ca.jacobian(g_side, x)
    hess, grad = ca.hessian(ca.dot(lam_g[n_lim:], g_side), ca.vertcat(x, c_sym))
    hess_side = hess[:n_x, :n_x]
    if ca.depends_on(g_side, c_sym):
        cx = caps.jacobian()
        jac = jac + ca.mtimes(ca.jacobian(g_side, c_sym), cx)
        cross = ca.mtimes(hess[:n_x, n_x:], cx)
        hess_side = hess_side + cross + cross.T + ca.mtimes(cx.T, ca.mtimes(hess[n_x:, n_x:], cx))
        hess_side = hess_side + caps.weighted_hessian(grad[n_x:])
    value, jac, hess_side = ca.substitute([g_side, jac, hess_side], [c_sym], [caps.value])
    jac_g = ca.vertcat(ca.jacobian(g_limits, x), jac)
    return ca.vertcat(g_limits, value), lam_g, hess_lim + hess_side, jac_g


def _packed(
    waypoints_m: NDArray[np.float64], n_aux: int, aux: ArrayLike | None = None
) -> NDArray[np.float64]:
    """``(r_0, t_0, ..., r_{N-1}, t_{N-1}, r_N)`` [km] of waypoints ``(N+1, 2)`` [m]."""
    n = waypoints_m.shape[0] - 1
    z = np.zeros((n, 2 + n_aux))
    z[:, :2] = waypoints_m[:n] / 1000.0
    if n_aux and aux is not None:
        z[:, 2:] = np.asarray(aux, dtype=float).reshape(n, n_aux)
    return np.concatenate([z.ravel(), waypoints_m[n] / 1000.0])


def transcription(
    scenario: Scenario,
    n_steps: int,
    objective: str | Objective | SmoothObjective,
    kinematic: bool = False,
    *,
    constraints: tuple[Constraint, ...] = (),
    per_solve: bool = False,
) -> Transcription:
    """The cached :class:`Transcription` of one structure (scenario, N, objective, kinematic,
    side constraints, ``per_solve``: data fixed per solve offered to them): the programme of the
    scenario's shape (built once per shape) bound to its network, and to the objective's
    weights and penalty.

    ``objective``: a name, an :class:`~trajopt.problem.objectives.Objective` or its
    :class:`~trajopt.formulations.surrogates.SmoothObjective`.
    """
    smooth = smooth_objective(objective)
    tr = _cached_transcription(
        scenario, int(n_steps), smooth, bool(kinematic), tuple(constraints), bool(per_solve)
    )
    if smooth.weights is None and not smooth.energy_weight:
        return tr
    return tr.with_objective(smooth)


@cached(32, "bound programmes in use: the NLP rows of a sweep worker's networks, one T each")
def _cached_transcription(
    sc: Scenario,
    n: int,
    smooth: SmoothObjective,
    kinematic: bool,
    constraints: tuple[Constraint, ...],
    per_solve: bool = False,
) -> Transcription:
    per_shape = share_per_shape()
    shape = shared_stage_key(sc, smooth.surrogate, per_shape)
    key = (shape, n, smooth, kinematic, constraints, per_solve)

    def build() -> Transcription:
        return _build(sc, n, smooth, kinematic, per_shape, constraints, per_solve)

    return _SHAPES.get(key, build).bind(sc)


#: Programmes kept per process, by shape (a sweep has about ten shapes).
SHAPE_CACHE_SIZE = 32
_SHAPES: BuildCache[Transcription] = build_cache(
    f"{__name__}._SHAPES", SHAPE_CACHE_SIZE, "a sweep has about ten shapes; a programme is large"
)


def line_waypoints(scenario: Scenario, n_steps: int) -> NDArray[np.float64]:
    """The straight line from start to destination flown at constant speed, ``(N+1, 2)`` [m]."""
    s = np.asarray(scenario.start, float)
    e = np.asarray(scenario.destination, float)
    return s + np.linspace(0.0, 1.0, n_steps + 1)[:, None] * (e - s)
