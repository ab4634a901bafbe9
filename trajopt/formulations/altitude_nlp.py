r"""The waypoint NLP with the height a decision: positions ``(x_i, y_i, h_i)`` at the steps, in
CasADi (docs/altitude.md, *The NLP and the SCA*).

.. math::
    \max_{r, h, t} \sum_{i=0}^{N-1} \tilde C_\beta(r_i, h_i, t_i)
    \quad\text{s.t.}\quad (r, h)_0 = (\text{start}, h_{uav}),\;
    (r, h)_N = (\text{destination}, h_{uav}),\;
    \frac{|r_{i+1} - r_i|^2}{(V_{max}\delta)^2} - 1 \le 0,\;
    \frac{|h_{i+1} - h_i|}{V_z \delta} \le 1,\;
    r_i \in \text{flight square},\; h_i \in [h_{min}, h_{max}].

Flown straight between the nodes (:class:`~trajopt.motion.trajectory.PiecewiseLinear`), the
height is linear on every step, so its rate there is the constant
:math:`(h_{i+1} - h_i)/\delta`, and the node rows are the climb limit as flown, exactly.

The per-step surrogate is the one-UAV surrogate of :mod:`trajopt.formulations.surrogates`
(the paper's schedulers, a user's smooth form) on the soft link state of
:func:`altitude_link`: every UAV link at the height ``h_i``, through each path-loss law's
own height-dependent smooth form (:attr:`~trajopt.model.links.PathLossModel.height_ln_gain`),
the antennas' smooth gain at the 3D offsets. Positions and heights in km, the objective per
UE, as the fixed-height programme.

A no-fly zone over a free-altitude flight is the vertical prism over its region: its rows are
the fixed-height programme's (:mod:`trajopt.formulations.smooth_side`) on the horizontal
coordinates ``(x_i, y_i)`` alone, a disc's sub-node points kept outside with their margin, a
polygon's segments beyond supporting lines picked at each solve's start.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import TrajoptError
from trajopt.formulations.smooth_side import SideRows, WaypointContext, side_rows
from trajopt.formulations.soft_links import _ln_antenna, direct_link, relay_link
from trajopt.formulations.soft_network import LN10, Net, constant_net
from trajopt.formulations.surrogates import (
    SmoothObjective,
    StageFunctions,
    function_name,
    smooth_objective,
)
from trajopt.formulations.waypoints import (
    G_MARGIN,
    MAP_MODE,
    line_waypoints,
    per_solve_data,
    stage_weights,
    with_per_solve,
)
from trajopt.model.links import BACKHAUL_LINKS, UAV_LINKS, height_form_refusal
from trajopt.model.scenario import Scenario
from trajopt.problem.constraints.base import Constraint
from trajopt.util.caches import cached

__all__ = [
    "AltitudeTranscription",
    "altitude_link",
    "altitude_log_powers",
    "altitude_stage_functions",
    "altitude_transcription",
]

#: Coordinates of one position: ``(x, y, h)`` [km].
DIMS = 3


def altitude_log_powers(
    sc: Scenario, r_km: Any, beta: Any, net: Net | None = None
) -> tuple[Any, Any]:
    """``(ln S_uav (K, 1), ln S_bh (M, 1) or None)`` [ln mW] at the UAV position ``r_km``
    ``(x, y, h)`` (SX, km): the UAV -> UE powers and, with the backhaul, every MBS's power at
    the UAV, each law at the height ``h`` (its ``height_ln_gain``), the antennas at the 3D
    offsets (both ends on the backhaul)."""
    if net is None:
        net = constant_net(sc)
    g = LN10 / 10.0
    h = 1000.0 * r_km[2]
    dx = net["ue_x"] - 1000.0 * r_km[0]
    dy = net["ue_y"] - 1000.0 * r_km[1]
    dz = sc.h_ue - h
    h2 = dx * dx + dy * dy
    uav = UAV_LINKS[sc.uav_link].height_ln_gain
    assert uav is not None
    ln_s = g * sc.p_uav_dbm + uav(sc, h2, ca.log(h2 + dz * dz), h, beta, ca)
    ln_s = ln_s + _ln_antenna(sc, dx, dy, dz)
    if not sc.backhaul:
        return ln_s, None
    bx = 1000.0 * r_km[0] - net["mbs_x"]
    by = 1000.0 * r_km[1] - net["mbs_y"]
    bz = h - sc.h_mbs
    b2 = bx * bx + by * by
    bh = BACKHAUL_LINKS[sc.backhaul_model].height_ln_gain
    assert bh is not None
    ln_bh = g * sc.p_mbs_dbm + bh(sc, b2, ca.log(b2 + bz * bz), h, beta, ca)
    return ln_s, ln_bh + 2.0 * _ln_antenna(sc, bx, by, bz)


def altitude_link(sc: Scenario, r_km: Any, beta: Any) -> Any:
    """The soft link state (:func:`~trajopt.formulations.soft_links.direct_link`, or
    :func:`~trajopt.formulations.soft_links.relay_link` with the backhaul) at ``(x, y, h)``
    [km], its powers :func:`altitude_log_powers`' (the MBS -> UE part does not depend on the
    UAV)."""
    net = constant_net(sc)
    ln_s, ln_bh = altitude_log_powers(sc, r_km, beta, net)
    if ln_bh is None:
        return direct_link(sc, r_km[:2], beta, ln_s=ln_s, net=net)
    return relay_link(sc, r_km[:2], beta, ln_s=ln_s, ln_bh=ln_bh, net=net)


def _check(sc: Scenario) -> None:
    why = height_form_refusal(sc)
    if sc.altitude is None or why is not None:
        raise TrajoptError(f"the altitude NLP cannot take {why or 'a fixed height'}")


@cached(32, "per (scenario, objective), as the fixed-height stage functions")
def altitude_stage_functions(sc: Scenario, smooth: SmoothObjective) -> StageFunctions:
    """The per-step surrogate of one position ``r (3,)`` ``(x, y, h)`` [km] and its
    derivatives, SX (:class:`~trajopt.formulations.surrogates.StageFunctions` with
    ``d = 3 + n_aux``): inputs ``(r, t, beta, tau, theta, a)`` as the fixed-height ones."""
    _check(sc)
    sur = smooth.spec
    r = ca.SX.sym("r", DIMS)
    t = ca.SX.sym("t", sur.n_aux)
    beta, tau, theta = ca.SX.sym("beta"), ca.SX.sym("tau"), ca.SX.sym("theta")
    a = ca.SX.sym("a", sc.n_ue if sur.weighted else 0)
    value = sur.build(altitude_link(sc, r, beta), t, tau, sc, theta, a)
    hess, grad = ca.hessian(value, ca.vertcat(r, t))
    ins, names = [r, t, beta, tau, theta, a], ["r", "t", "beta", "tau", "theta", "a"]
    name = function_name(sur.name)
    return StageFunctions(
        ca.Function(f"C_alt_{name}", ins, [value], names, ["C"]),
        ca.Function(f"dC_alt_{name}", ins, [value, grad], names, ["C", "grad"]),
        ca.Function(f"d2C_alt_{name}", ins, [value, grad, hess], names, ["C", "grad", "hess"]),
        sur.n_aux,
        int(a.numel()),
    )


@dataclass(frozen=True, eq=False)
class AltitudeTranscription:
    """The altitude NLP of one structure (scenario, N, objective), built once; the interface
    of :class:`~trajopt.formulations.waypoints.Transcription` that the ``ipopt`` pipeline
    reads (``pack``, ``unpack``, ``bounds``, ``params``, ``surrogate_value``).

    ``x`` interleaves each step's position ``(x, y, h)`` [km] and auxiliaries without the
    fixed endpoints, ``(t_0, r_1, t_1, ..., r_{N-1}, t_{N-1})``; ``p = (beta, tau, theta, a)``
    (``a`` the ``(K, N)`` weights, column-major); ``g`` the horizontal speed rows (``N``,
    ``<= -G_MARGIN``), then the vertical ones (``N``, ``(h_{i+1} - h_i) / (V_z delta)``
    within ``[-1 + G_MARGIN, 1 - G_MARGIN]``), then the no-fly zones' rows (``side``) on
    the horizontal coordinates, as the fixed-height programme holds them (a zone is the
    prism over its region); ``per_solve_fills`` the data those rows pick at each solve's
    start (``p`` ends with it, :func:`~trajopt.formulations.waypoints.per_solve_data`).
    """

    scenario: Scenario
    n_steps: int
    objective: str
    nlp_cached: dict[str, Any]
    derivatives: dict[str, ca.Function]
    n_aux: int
    n_weights: int
    n_x: int
    n_g: int
    obj_scale: float
    f_fun: ca.Function
    ranked: bool = False
    objective_weights: NDArray[np.float64] | None = field(default=None, repr=False)
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)
    codegen: str = "off"
    side: SideRows | None = field(default=None, repr=False)
    constraints: tuple[Constraint, ...] = ()
    per_solve_fills: tuple[Callable[..., Any], ...] = ()

    @property
    def n_side(self) -> int:
        """Rows of the side constraints (the last of ``g``)."""
        return 0 if self.side is None else self.side.n

    @property
    def block(self) -> int:
        """``d = 3 + n_aux``: variables per step."""
        return DIMS + self.n_aux

    def _ends_m(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        sc = self.scenario
        return (np.array([*sc.start, sc.h_uav], dtype=float),
                np.array([*sc.destination, sc.h_uav], dtype=float))  # fmt: skip

    def pack(self, waypoints_m: ArrayLike, aux: ArrayLike | None = None) -> NDArray[np.float64]:
        """``x`` from waypoints ``(N+1, 3)`` [m] and auxiliaries ``(N, n_aux)``."""
        wp = np.asarray(waypoints_m, dtype=float)
        n = self.n_steps
        if wp.shape != (n + 1, DIMS):
            raise TrajoptError(f"warm start waypoints must have shape ({n + 1}, 3); got {wp.shape}")
        if not np.all(np.isfinite(wp)):
            raise TrajoptError("warm start waypoints must be finite numbers (metres)")
        z = np.zeros((n, self.block))
        z[:, :DIMS] = wp[:n] / 1000.0
        if self.n_aux and aux is not None:
            z[:, DIMS:] = np.asarray(aux, dtype=float).reshape(n, self.n_aux)
        return z.ravel()[DIMS:]

    def unpack(self, x: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Waypoints ``(N+1, 3)`` [m] (the endpoints exact, the rest clipped into the square
        and the height range) and auxiliaries ``(N, n_aux)`` from ``x``."""
        n, d = self.n_steps, self.block
        start, end = self._ends_m()
        full = np.concatenate([start / 1000.0, np.asarray(x, dtype=float).ravel()])
        z = full.reshape(n, d)
        wp = np.vstack([z[:, :DIMS] * 1000.0, end[None, :]])
        wp[0] = start
        sc, alt = self.scenario, self.scenario.altitude
        np.clip(wp[:, :2], *sc.flight_square, out=wp[:, :2])
        np.clip(wp[:, 2], alt.min, alt.max, out=wp[:, 2])
        return wp, z[:, DIMS:].copy()

    def bounds(
        self, center_m: ArrayLike | None = None, radius_m: float | None = None,
        fix_aux: bool = False,
    ) -> dict[str, NDArray[np.float64]]:  # fmt: skip
        """``lbx, ubx, lbg, ubg``: the flight square and the height range, the rows'
        bounds; ``center_m`` ``(N+1, 3)`` and ``radius_m`` [m]: a trust region per axis;
        ``fix_aux``: the auxiliaries at 0."""
        sc, alt, n, d = self.scenario, self.scenario.altitude, self.n_steps, self.block
        lo = np.full((n, d), -np.inf)
        hi = np.full((n, d), np.inf)
        lo[:, :2], hi[:, :2] = (v / 1000.0 for v in sc.flight_square)
        lo[:, 2], hi[:, 2] = alt.min / 1000.0, alt.max / 1000.0
        if center_m is not None and radius_m is not None:
            c = np.asarray(center_m, dtype=float)[:n] / 1000.0
            lo[:, :DIMS] = np.maximum(lo[:, :DIMS], c - radius_m / 1000.0)
            hi[:, :DIMS] = np.minimum(hi[:, :DIMS], c + radius_m / 1000.0)
        if fix_aux:
            lo[:, DIMS:] = hi[:, DIMS:] = 0.0
        side_lb, side_ub = (self.side.lb, self.side.ub) if self.side else (np.zeros(0),) * 2
        return {
            "lbx": lo.ravel()[DIMS:],
            "ubx": hi.ravel()[DIMS:],
            "lbg": np.concatenate([np.full(n, -np.inf), np.full(n, -1.0 + G_MARGIN), side_lb]),
            "ubg": np.concatenate([np.full(n, -G_MARGIN), np.full(n, 1.0 - G_MARGIN), side_ub]),
        }

    def params(
        self,
        beta: float,
        tau: float = 0.01,
        theta: float = 1.0,
        weights: ArrayLike | None = None,
        at: ArrayLike | None = None,
    ) -> NDArray[np.float64]:
        """``p`` of one stage: ``beta``, ``tau``, ``theta``, the weights ``(N, K)``
        (``p5``'s frozen ranks; else the objective's own, when weighted) and the data fixed
        per solve, picked on the waypoints ``at`` ``(N+1, 3)`` [m] (required when the
        programme has :attr:`per_solve_fills`)."""
        a = stage_weights(self.n_steps, self.n_weights, weights, self.objective_weights)
        head = np.concatenate([[beta, tau, theta], a.ravel()])
        if not self.per_solve_fills:
            return head
        return np.concatenate([head, per_solve_data(self.per_solve_fills, at)])

    def surrogate_value(self, x: ArrayLike, p: ArrayLike) -> float:
        """``sum_{i<N} C~`` at ``x`` for parameters ``p`` (units of the objective)."""
        return -float(self.f_fun(np.asarray(x, float), np.asarray(p, float))) * self.obj_scale


def altitude_transcription(
    sc: Scenario,
    n_steps: int,
    objective: Any,
    *,
    constraints: tuple[Constraint, ...] = (),
    per_solve: bool = False,
) -> AltitudeTranscription:
    """The cached :class:`AltitudeTranscription` of ``sc`` (with ``altitude``), ``N``,
    ``objective`` (a name, an objective or its smooth form) and the no-fly zones and
    path-length budgets ``constraints`` (``per_solve``: data fixed per solve offered to
    them, a polygon's lines; not with a path budget), bound to its weights.

    Raises
    ------
    TrajoptError
        For another side constraint, or a path budget with ``per_solve``.
    """
    for c in constraints:
        if c.type not in ("no_fly", "max_path_length"):
            raise TrajoptError(f"the altitude NLP cannot take the constraint {c.label()}")
        if c.type == "max_path_length" and per_solve:
            raise TrajoptError("the altitude NLP holds a path budget by its smooth form only")
    smooth = smooth_objective(objective)
    if constraints:
        tr = _build(sc, int(n_steps), smooth, tuple(constraints), bool(per_solve))
    else:  # the free programme's cache key as it always was
        tr = _build(sc, int(n_steps), smooth)
    if smooth.weights is None:
        return tr
    w = np.asarray(smooth.weights, dtype=float)
    if w.shape != (tr.n_weights,):
        raise TrajoptError(f"the objective has {w.size} weights for {tr.n_weights} UEs")
    return AltitudeTranscription(**{**tr.__dict__, "objective_weights": w})


def _blocks(n: int, d: int) -> ca.Sparsity:
    """Sparsity of ``blockdiag(H_0 .. H_{N-1}, 0_{3x3})`` with dense ``d x d`` blocks."""
    rows = [i * d + r for i in range(n) for c in range(d) for r in range(d)]
    cols = [i * d + c for i in range(n) for c in range(d) for r in range(d)]
    return ca.Sparsity.triplet(n * d + DIMS, n * d + DIMS, rows, cols)


@cached(16, "per (scenario, N, objective): the altitude programmes in use")
def _build(
    sc: Scenario,
    n: int,
    smooth: SmoothObjective,
    constraints: tuple[Constraint, ...] = (),
    per_solve: bool = False,
) -> AltitudeTranscription:
    fns = altitude_stage_functions(sc, smooth)
    d = DIMS + fns.n_aux
    n_w = fns.n_weights
    x = ca.MX.sym("x", n * d - DIMS)
    start = ca.DM([sc.start[0] / 1000.0, sc.start[1] / 1000.0, sc.h_uav / 1000.0])
    end = ca.DM([sc.destination[0] / 1000.0, sc.destination[1] / 1000.0, sc.h_uav / 1000.0])
    full = ca.vertcat(start, x, end)
    p = ca.MX.sym("p", 3 + n * n_w)
    beta, tau, theta = p[0], p[1], p[2]
    weights = ca.reshape(p[3:], n_w, n) if n_w else ca.MX(0, n)
    z = ca.reshape(full[: n * d], d, n)  # column i = (r_i, h_i, t_i)
    pos = ca.horzcat(z[:DIMS, :], end)  # (3, N+1)
    args = (z[:DIMS, :], z[DIMS:, :], beta, tau, theta, weights)
    scale = float(sc.n_ue)
    f = -ca.sum2(fns.value.map(n, MAP_MODE)(*args)) / scale
    c_g, grad = fns.gradient.map(n, MAP_MODE)(*args)
    _, _, hess = fns.hessian.map(n, MAP_MODE)(*args)
    grad_f = ca.vec(grad)[DIMS:] * (-1.0 / scale)
    hess_f = ca.MX(_blocks(n, d), ca.vec(hess))[DIMS:-DIMS, DIMS:-DIMS] * (-1.0 / scale)
    step = pos[:, 1:] - pos[:, :-1]
    inv_step2 = (1000.0 / (sc.v_max * sc.delta)) ** 2  # [1/km^2]
    climb = sc.altitude.vz_max * sc.delta / 1000.0  # km per step
    g = ca.vertcat(
        (ca.sum1(step[:2, :] ** 2) * inv_step2 - 1.0).T,
        (step[2, :] / climb).T,
    )
    side, data = None, []
    if constraints:
        side, data = _zone_rows(sc, n, fns.n_aux, constraints, per_solve, x, p, pos)
        g = ca.vertcat(g, side.g)
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", int(g.numel()))
    hess_l = lam_f * hess_f + ca.hessian(ca.dot(lam_g, g), x)[0]
    if data:  # the data fixed per solve joins the parameters, after every other
        p, (f, c_g, grad_f, hess_l, g) = with_per_solve(
            p, [sym for sym, _ in data], [f, c_g, grad_f, hess_l, g]
        )
    ins = [x, p, lam_f, lam_g]
    derivatives = {
        "grad_f": ca.Function("alt_grad_f", [x, p], [-ca.sum2(c_g) / scale, grad_f]),
        "hess_lag": ca.Function("alt_hess_l", ins, [ca.triu(hess_l)]),
        "hess_lag_full": ca.Function("alt_hess_l", ins, [hess_l]),
    }
    return AltitudeTranscription(
        scenario=sc,
        n_steps=n,
        objective=smooth.spec.name,
        nlp_cached={"x": x, "p": p, "f": f, "g": g},
        derivatives=derivatives,
        n_aux=fns.n_aux,
        n_weights=n_w,
        n_x=int(x.numel()),
        n_g=int(g.numel()),
        obj_scale=scale,
        f_fun=ca.Function("f_alt", [x, p], [f]),
        ranked=smooth.spec.ranked,
        side=side,
        constraints=constraints,
        per_solve_fills=tuple(fill for _, fill in data),
    )


def _zone_rows(
    sc: Scenario,
    n: int,
    n_aux: int,
    constraints: tuple[Constraint, ...],
    per_solve: bool,
    x: Any,
    p: Any,
    pos: Any,
) -> tuple[SideRows, list[tuple[Any, Callable[..., Any]]]]:
    """The side constraints' rows on the positions ``pos`` ``(3, N+1)`` [km]
    (:func:`~trajopt.formulations.smooth_side.side_rows`, the fixed-height programme's
    forms): a no-fly zone's on the horizontal coordinates (the prism over its region: the
    horizontal path keeps it or not at any height), a path budget's on the 3D steps
    (:class:`_HeightContext`); and the data they pick per solve, ``(symbol, fill)``."""

    def no_capacities() -> Any:
        raise TrajoptError("the altitude NLP holds no capacity floor")

    plane = pos[:2, :]
    ctx = _HeightContext(
        pos_km=plane, steps_km=plane[:, 1:] - plane[:, :-1], step_m=sc.v_max * sc.delta,
        dt=sc.delta, n_ue=sc.n_ue, capacities=no_capacities, per_solve=per_solve,
    )  # fmt: skip
    ctx.memo_climbs(pos[2, 1:] - pos[2, :-1])
    line = np.column_stack([line_waypoints(sc, n), np.full(n + 1, sc.h_uav)])
    z = np.zeros((n, DIMS + n_aux))
    z[:, :DIMS] = line[:n] / 1000.0
    side = side_rows(ctx, constraints, x, (p,), z.ravel()[DIMS:], G_MARGIN)
    return side, list(ctx.stage_data)


class _HeightContext(WaypointContext):
    """A :class:`~trajopt.formulations.smooth_side.WaypointContext` on the horizontal
    positions whose squared steps add the climbs (:meth:`memo_climbs`, ``(1, N)`` [km],
    shared by its copies): the path length it offers
    (:meth:`~trajopt.formulations.smooth_side.WaypointContext.path_length`,
    ``sum_i sqrt(|d_i|^2 + dh_i^2 + eps^2)``) is the 3D length as flown, at least."""

    def memo_climbs(self, climbs_km: Any) -> None:
        self._memo["climbs_km"] = climbs_km

    def _sq_steps_m2(self) -> Any:
        return 1e6 * (ca.sum1(self.steps_km**2) + self._memo["climbs_km"] ** 2)
