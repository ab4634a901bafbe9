r"""The waypoint NLP of a fleet: every UAV's positions ``r_{i,u}`` at the steps, in CasADi
(docs/model.md, *Several UAVs*, *The fleet's NLP*).

.. math::
    \max_r \sum_{i=0}^{N-1} \tilde C_\beta(r_{i,0}, \ldots, r_{i,U-1})
    \quad\text{s.t.}\quad r_{0,u} = s_u,\; r_{N,u} = b_u,\;
    \frac{|r_{i+1,u} - r_{i,u}|^2}{(v_u \delta)^2} - 1 \le 0,\; r_{i,u} \in \text{square},

and the separation as flown, between the nodes too. Over step ``i`` the relative position
of UAVs ``a`` and ``b`` is ``d(\tau) = d_i + \tau e_i`` (``e_i = d_{i+1} - d_i``), whose
square ``q(\tau) = |d(\tau)|^2`` is a convex quadratic with ``q'' = 2 |e_i|^2``. On
``[\tau_j, \tau_{j+1}]`` of width ``h``, ``q`` is its chord less
``|e_i|^2 (\tau - \tau_j)(\tau_{j+1} - \tau)``, so ``q(\tau) \ge \min(q_j, q_{j+1}) -
|e_i|^2 h^2 / 4``. The rows, at the ``M + 1`` points ``\tau_j = j / M``,

.. math::
    q(\tau_j) - \frac{|e_i|^2}{4 M^2} \ge d_{sep}^2, \qquad j = 0 \ldots M,

therefore keep ``|d(\tau)| \ge d_{sep}`` on the whole step: a transcription that guarantees
the separation as flown, conservative by at most ``|e_i|^2 / (4 M^2)`` in the square
(:data:`SEPARATION_SAMPLES` ``M = 8``: 313 m² at the largest relative step of two UAVs at
17.7 m/s head-on, 283 m). Positions in km, the objective per UE; the per-step surrogate is
that of :mod:`trajopt.formulations.fleet_soft`, built once per structure (scenario, N,
objective) as an SX function mapped over the steps.

With the height a decision (``scenario.altitude``) every UAV's position is ``(x, y, h)``, its
height within ``[h_min, h_max]`` (bounds) and at ``h_uav`` at both ends; each UAV adds the
climb rows ``(h_{i+1,u} - h_{i,u}) / (V_z \delta) \in [-1, 1]``, exact as flown (the height
is linear on a straight segment), and its powers are the one-UAV altitude NLP's at its own
height (:func:`~trajopt.formulations.altitude_nlp.altitude_log_powers`). The speed and the
separation rows are the horizontal ones above, unchanged.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import TrajoptError
from trajopt.formulations.fleet_soft import fleet_link
from trajopt.formulations.smooth_side import SideRows, WaypointContext, side_rows
from trajopt.formulations.surrogates import SmoothObjective, StageFunctions, function_name
from trajopt.formulations.waypoints import G_MARGIN, MAP_MODE
from trajopt.model.altitude import position_dims
from trajopt.model.fleet import fleet_ends, fleet_of
from trajopt.model.scenario import Scenario
from trajopt.problem.constraints.base import Constraint
from trajopt.util.caches import cached

__all__ = [
    "SEPARATION_SAMPLES",
    "FleetProgramme",
    "fleet_programme",
    "fleet_stage_function",
]

#: Points per step at which the separation rows hold (``M``; the margin above follows).
SEPARATION_SAMPLES = 8


@cached(16, "per (scenario, objective): the fleet programmes in use")
def fleet_stage_function(sc: Scenario, smooth: SmoothObjective) -> StageFunctions:
    """The per-step surrogate of the fleet at ``R (DU,)`` [km] (UAV ``u`` at
    ``R[Du : Du + D]``, ``D`` of :func:`~trajopt.model.altitude.position_dims`) and ``beta``,
    with its gradient and dense Hessian, SX (the
    :class:`~trajopt.formulations.surrogates.StageFunctions` of the one-UAV NLP, ``d = DU``).
    Surrogates without auxiliaries or weights only."""
    spec = smooth.spec
    if spec.n_aux or spec.weighted:
        raise TrajoptError(
            f"the fleet's NLP optimises objectives without auxiliaries or weights (pf, sum, a "
            f"smooth form of the rates); not {spec.name!r}"
        )
    n_uav, d = fleet_of(sc).n, position_dims(sc)
    r = ca.SX.sym("R", d * n_uav)
    beta = ca.SX.sym("beta")
    link = fleet_link(sc, [r[d * u : d * u + d] for u in range(n_uav)], beta)
    value = spec.build(link, ca.SX(0, 1), ca.SX(0.0), sc, ca.SX(1.0), ca.SX(0, 1))
    hess, grad = ca.hessian(value, r)
    name = function_name(spec.name)
    return StageFunctions(
        ca.Function(f"C_fleet_{name}", [r, beta], [value]),
        ca.Function(f"dC_fleet_{name}", [r, beta], [value, grad]),
        ca.Function(f"d2C_fleet_{name}", [r, beta], [value, grad, hess]),
        0,
        0,
    )


@dataclass(frozen=True, eq=False)
class FleetProgramme:
    """The fleet's NLP of one structure, built once.

    ``x`` holds every UAV's interior waypoints step-major, ``(r_{1,0}, .., r_{1,U-1}, r_{2,0},
    ..)`` [km], ``D U (N - 1)`` numbers (``D = 3``, ``(x, y, h)``, with altitude); ``p =
    (beta,)``. ``g`` is the speed rows (``U N``), with altitude the climb rows (``U N``,
    within ``[-1 + G_MARGIN, 1 - G_MARGIN]``), then the separation rows (``U (U - 1) / 2``
    pairs x ``N`` steps x ``M + 1`` points); the others ``<= -G_MARGIN``.

    Attributes
    ----------
    nlp_cached : dict
        CasADi's ``{"x", "p", "f", "g"}`` (MX); ``f`` the negated surrogate per UE.
    derivatives : dict
        ``{"grad_f", "hess_lag", "jac_g"}`` passed to the solver instead of its own.
    lock : threading.Lock
        Held while one of its solvers runs (the solvers are shared).
    """

    scenario: Scenario
    n_steps: int
    n_uav: int
    nlp_cached: dict[str, Any]
    derivatives: dict[str, ca.Function]
    n_x: int
    n_g: int
    n_speed: int
    side_lb: NDArray[np.float64]
    side_ub: NDArray[np.float64]
    obj_scale: float
    f_fun: ca.Function
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    @property
    def dims(self) -> int:
        """D, coordinates per UAV position."""
        return position_dims(self.scenario)

    def _ends_km(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        start, end = fleet_ends(self.scenario)
        return start / 1000.0, end / 1000.0

    def pack(self, waypoints_m: ArrayLike) -> NDArray[np.float64]:
        """``x`` of fleet waypoints ``(N+1, U, D)`` [m] (their endpoints are not variables)."""
        wp = np.asarray(waypoints_m, dtype=float)
        want = (self.n_steps + 1, self.n_uav, self.dims)
        if wp.shape != want:
            raise TrajoptError(f"fleet warm start waypoints must have shape {want}; got {wp.shape}")
        if not np.all(np.isfinite(wp)):
            raise TrajoptError("fleet warm start waypoints must be finite numbers (metres)")
        return wp[1:-1].ravel() / 1000.0

    def unpack(self, x: ArrayLike) -> NDArray[np.float64]:
        """Fleet waypoints ``(N+1, U, D)`` [m], the fixed endpoints included (with altitude,
        the heights clipped into the range)."""
        start, end = self._ends_km()
        inner = np.asarray(x, dtype=float).reshape(self.n_steps - 1, self.n_uav, self.dims)
        wp = np.concatenate([start[None], inner, end[None]]) * 1000.0
        alt = self.scenario.altitude
        if alt is not None:
            np.clip(wp[..., 2], alt.min, alt.max, out=wp[..., 2])
        return wp

    def bounds(
        self, center_m: ArrayLike | None = None, radius_m: float | None = None
    ) -> dict[str, NDArray[np.float64]]:
        """``lbx, ubx, lbg, ubg``: the flight square and with altitude the height range (and
        a box of ``radius_m`` [m] about ``center_m``'s waypoints, a trust region), the rows'
        bounds (the class docstring)."""
        lo, hi = (v / 1000.0 for v in self.scenario.flight_square)
        lbx = np.full((self.n_x // self.dims, self.dims), lo)
        ubx = np.full((self.n_x // self.dims, self.dims), hi)
        alt = self.scenario.altitude
        if alt is not None:
            lbx[:, 2], ubx[:, 2] = alt.min / 1000.0, alt.max / 1000.0
        lbx, ubx = lbx.ravel(), ubx.ravel()
        if center_m is not None and radius_m is not None:
            c = np.asarray(center_m, dtype=float)[1:-1].ravel() / 1000.0
            lbx, ubx = (
                np.maximum(lbx, c - radius_m / 1000.0),
                np.minimum(ubx, c + radius_m / 1000.0),
            )
        return {"lbx": lbx, "ubx": ubx, "lbg": self.side_lb, "ubg": self.side_ub}

    def params(self, beta: float) -> NDArray[np.float64]:
        """``p`` of one stage."""
        return np.array([float(beta)])

    def surrogate_value(self, x: ArrayLike, p: ArrayLike) -> float:
        """``sum_{i<N} C~`` at ``x`` (units of the objective)."""
        return -float(self.f_fun(np.asarray(x, float), np.asarray(p, float))) * self.obj_scale


@cached(16, "per (scenario, N, objective, zones): the fleet programmes in use")
def fleet_programme(
    sc: Scenario, n: int, smooth: SmoothObjective, constraints: tuple[Constraint, ...] = ()
) -> FleetProgramme:
    """The cached :class:`FleetProgramme` of one structure (the module's NLP), with its
    derivatives written for the solver: the per-step gradient and Hessian mapped over the
    steps and placed block-diagonally, the rows' Jacobian and Hessian in SX (polynomials).
    ``constraints`` (no-fly zones) hold for every UAV: each UAV's rows are the one-UAV
    transcription's (:func:`~trajopt.formulations.smooth_side.side_rows`, sub-node points
    with their margin) on its own positions."""
    fleet = fleet_of(sc)
    width = position_dims(sc) * fleet.n
    x = ca.MX.sym("x", width * (n - 1))
    p = ca.MX.sym("p", 1)
    scale = float(sc.n_ue)
    fns = fleet_stage_function(sc, smooth)
    start, end = (ca.DM(a.ravel() / 1000.0) for a in fleet_ends(sc))
    pos = ca.reshape(ca.vertcat(start, x, end), width, n + 1)  # column i: every UAV at t_i
    f = -ca.sum2(fns.value.map(n, MAP_MODE)(pos[:, :n], p[0])) / scale
    c, grad = fns.gradient.map(n, MAP_MODE)(pos[:, :n], p[0])
    _, _, hess = fns.hessian.map(n, MAP_MODE)(pos[:, :n], p[0])
    grad_f = ca.vec(grad)[width:] * (-1.0 / scale)  # step 0 is fixed
    hess_f = ca.MX(_blocks(n, width), ca.vec(hess))[width:-width, width:-width] * (-1.0 / scale)
    rows, rows_hess = _rows(sc, fleet.v_max, n, width)
    g, jac_g = rows(x)
    n_rows = int(g.numel())
    rows_lb, rows_ub = np.full(n_rows, -np.inf), np.full(n_rows, -G_MARGIN)
    if sc.altitude is not None:  # the climb rows, after the speed rows
        climb = slice(fleet.n * n, 2 * fleet.n * n)
        rows_lb[climb], rows_ub[climb] = -1.0 + G_MARGIN, 1.0 - G_MARGIN
    side = _side(sc, fleet.v_max, n, pos, x, p, constraints)
    side_g = ca.vertcat(*(s.g for s in side)) if side else ca.MX(0, 1)
    g, jac_g = ca.vertcat(g, side_g), ca.vertcat(jac_g, ca.jacobian(side_g, x))
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.numel())
    hess_l = lam_f * hess_f + rows_hess(x, lam_g[:n_rows])
    if side:
        hess_l = hess_l + ca.hessian(ca.dot(lam_g[n_rows:], side_g), x)[0]
    derivatives = {
        "grad_f": ca.Function("fleet_grad_f", [x, p], [-ca.sum2(c) / scale, grad_f]),
        "hess_lag": ca.Function("fleet_hess_l", [x, p, lam_f, lam_g], [ca.triu(hess_l)]),
        "jac_g": ca.Function("fleet_jac_g", [x, p], [g, jac_g]),
    }
    return FleetProgramme(
        scenario=sc,
        n_steps=n,
        n_uav=fleet.n,
        nlp_cached={"x": x, "p": p, "f": f, "g": g},
        derivatives=derivatives,
        n_x=int(x.numel()),
        n_g=int(g.numel()),
        n_speed=fleet.n * n,
        side_lb=np.concatenate([rows_lb, *(s.lb for s in side)]),
        side_ub=np.concatenate([rows_ub, *(s.ub for s in side)]),
        obj_scale=scale,
        f_fun=ca.Function("f_fleet", [x, p], [f]),
    )


def _side(
    sc: Scenario, v_max: NDArray[np.float64], n: int, pos: Any, x: Any, p: Any,
    constraints: tuple[Constraint, ...],
) -> list[SideRows]:  # fmt: skip
    """Each UAV's rows of ``constraints`` on its own positions (none without any)."""
    if not constraints:
        return []
    x_line = np.concatenate([np.linspace(s, d, n + 1)[1:-1] for s, d in
                             zip(fleet_of(sc).starts, fleet_of(sc).destinations, strict=True)],
                            axis=1).ravel() / 1000.0  # fmt: skip

    def no_capacities() -> Any:
        raise TrajoptError("the fleet's NLP holds no capacity floors")

    out = []
    d = position_dims(sc)
    for u, v in enumerate(v_max):
        own = pos[d * u : d * u + 2, :]
        ctx = WaypointContext(pos_km=own, steps_km=own[:, 1:] - own[:, :-1],
                              step_m=float(v) * sc.delta, dt=sc.delta, n_ue=sc.n_ue,
                              capacities=no_capacities)  # fmt: skip
        out.append(side_rows(ctx, constraints, x, [p], x_line, G_MARGIN))
    return out


def _blocks(n: int, d: int) -> ca.Sparsity:
    """Sparsity of ``blockdiag(H_0 .. H_{N-1}, 0_{d x d})``, dense ``d x d`` blocks, whose
    nonzeros in CasADi's column-major order are ``vec([H_0 ... H_{N-1}])``."""
    rows = [i * d + r for i in range(n) for c in range(d) for r in range(d)]
    cols = [i * d + c for i in range(n) for c in range(d) for r in range(d)]
    return ca.Sparsity.triplet((n + 1) * d, (n + 1) * d, rows, cols)


def _rows(
    sc: Scenario, v_max: NDArray[np.float64], n: int, width: int
) -> tuple[ca.Function, ca.Function]:
    """The rows (speed, with altitude climb, then separation) and their Jacobian, ``x -> (g,
    J)``, and the Hessian of ``lam . g``, ``(x, lam) -> H``: SX functions (the rows are
    polynomials)."""
    xs = ca.SX.sym("x", width * (n - 1))
    fleet, d = fleet_of(sc), position_dims(sc)
    start, end = (ca.DM(a.ravel() / 1000.0) for a in fleet_ends(sc))
    pos = ca.reshape(ca.vertcat(start, xs, end), width, n + 1)
    parts = [_speed_rows(pos, v_max * sc.delta / 1000.0, d)]
    if sc.altitude is not None:
        parts.append(_climb_rows(pos, fleet.n, sc.altitude.vz_max * sc.delta / 1000.0))
    if sc.separation > 0:
        parts.append(_separation_rows(pos, fleet.n, sc.separation / 1000.0, d))
    g = ca.vertcat(*parts)
    lam = ca.SX.sym("lam", g.numel())
    hess, _ = ca.hessian(ca.dot(lam, g), xs)
    rows = ca.Function("fleet_rows", [xs], [g, ca.jacobian(g, xs)])
    return rows, ca.Function("fleet_rows_hess", [xs, lam], [hess])


def _speed_rows(pos: Any, step_km: NDArray[np.float64], dims: int) -> Any:
    """``|r_{i+1,u} - r_{i,u}|^2 / (v_u delta)^2 - 1`` (``U N``, UAV-major), horizontal."""
    d = pos[:, 1:] - pos[:, :-1]
    out = []
    for u, s in enumerate(step_km):
        du = d[dims * u : dims * u + 2, :]
        out.append((ca.sum1(du * du) / float(s) ** 2 - 1.0).T)
    return ca.vertcat(*out)


def _climb_rows(pos: Any, n_uav: int, climb_km: float) -> Any:
    """``(h_{i+1,u} - h_{i,u}) / (V_z delta)`` (``U N``, UAV-major; positions ``(x, y, h)``)."""
    dh = pos[:, 1:] - pos[:, :-1]
    return ca.vertcat(*((dh[3 * u + 2, :] / climb_km).T for u in range(n_uav)))


def _separation_rows(pos: Any, n_uav: int, sep_km: float, dims: int) -> Any:
    """``1 + (|e_i|^2 / (4 M^2) - |d(tau_j)|^2) / d_sep^2`` per pair, step and point (the
    module's rows, scaled by ``d_sep^2``), horizontal."""
    m = SEPARATION_SAMPLES
    out = []
    for a in range(n_uav):
        for b in range(a + 1, n_uav):
            d = pos[dims * a : dims * a + 2, :] - pos[dims * b : dims * b + 2, :]
            d0, e = d[:, :-1], d[:, 1:] - d[:, :-1]
            slack = ca.sum1(e * e) / (4.0 * m * m)
            for j in range(m + 1):
                dj = d0 + (j / m) * e
                out.append((1.0 + (slack - ca.sum1(dj * dj)) / sep_km**2).T)
    return ca.vertcat(*out)
