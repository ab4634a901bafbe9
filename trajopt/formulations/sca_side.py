r"""The side constraints in the SCA waypoint subproblem: each constraint's convex form
(:meth:`~trajopt.problem.constraints.base.Constraint.convex_form`), linearised at the
current waypoints :math:`\bar r` [km], and what it adds to the merit function.

Every block is an *inner* approximation of its constraint as flown on straight segments
(:class:`~trajopt.motion.trajectory.PiecewiseLinear`), so a step that keeps the block keeps
the constraint; the capacity floors alone are linearised without that guarantee and are
judged exactly by the acceptance test (:mod:`trajopt.methods.sca`).

**No-fly zones** (``"halfplanes"``). Each segment :math:`r_i \to r_{i+1}` carries ``M``
points :math:`q_{i,k} = (1 - k/M) r_i + (k/M) r_{i+1}`, ``k = 0..M-1``, and the destination
closes the list: ``P = N M + 1`` points per zone, an affine map ``q = B r`` of the waypoints.
Each point keeps the half-plane :math:`a_j \cdot q_j \ge b_j + m_j` that ``linearise`` gives at
the current :math:`\bar q_j` (an inner approximation: a point it admits is outside the zone).
Consecutive points are at most :math:`l = V_{max}\delta/M` apart (a segment is at most
:math:`V_{max}\delta` long), and the segments are the chords between them; a chord is
outside when both its ends keep one half-plane (the half-plane is convex), or when both are
at least ``margin_for(l)`` outside the zone (``NoFly.margin_for``). So :math:`m_j = 0` where
both chords at :math:`q_j` join points of the same half-plane (along one face of a polygon)
and :math:`m_j` = ``margin_for(l)`` elsewhere, plus :data:`ROW_MARGIN_KM` for the solver's
tolerance. ``M`` is the least number of points whose margin is at most
:data:`MARGIN_TARGET_M`, at most :data:`MAX_POINTS` (a polygon's margin is half the
spacing: 8.8 m at 8 points of the paper's 141.6 m step, only where the points change face).
A point of the current iterate inside its margin (a DP node on a disc's rim) may not go
deeper along its half-plane than it is: the row is relaxed by its shortfall, so that the
centre is feasible; the chords at it are then judged by the exact check.

**Path length** (``"path_length"``): :math:`\sum_i t_i \le L`, :math:`t_i \ge |r_{i+1} -
r_i|` (second-order cones, exact for straight segments).

**Energy** (``"energy"``, budget or penalty). Flown straight at constant speed, segment
``i`` spends :math:`\delta P(V_i)`, :math:`V_i = |\Delta_i| / \delta`,

.. math::
    P(V) = P_0 \left(1 + \frac{3V^2}{U_{tip}^2}\right) + P_i \sqrt{w(V)}
         + \tfrac12 d_0 \rho s A V^3, \qquad
    w(V) = \sqrt{1 + \tfrac{V^4}{4 v_0^4}} - \tfrac{V^2}{2 v_0^2}.

The blade-profile and parasite terms are convex and increasing in :math:`|\Delta_i|`; the
induced term is not (concave near hover). Zeng, Xu and Zhang's slack reformulation:
:math:`w(V)` is the root in :math:`w > 0` of :math:`w^2 + u w = 1`, :math:`u = V^2/v_0^2`,
i.e. of :math:`1/w - w = u`. With :math:`t_i \ge |\Delta_i|` (the speed cone's epigraph,
:math:`t_i \le s = V_{max}\delta`), a slack :math:`w_i` and, at the current iterate,
:math:`\bar w_i = w(\bar V_i)`, :math:`\bar t_i = |\bar\Delta_i|`, the subproblem holds

.. math::
    \frac{1}{w_i} - w_i \le \frac{2\bar\Delta_i \cdot \Delta_i - |\bar\Delta_i|^2}
        {v_0^2 \delta^2}, \qquad
    e \ge \sum_i \Bigl[\delta P_0 + \beta_q t_i^2
        + \beta_c \bigl(\bar t_i^3 + 3\bar t_i^2 (t_i - \bar t_i)
        + (s + 2\bar t_i)(t_i - \bar t_i)^2\bigr)
        + \delta P_i \Bigl(\sqrt{\bar w_i} + \frac{w_i - \bar w_i}{2\sqrt{\bar w_i}}\Bigr)\Bigr],

:math:`\beta_q t^2 = 3 \delta P_0 V^2 / U_{tip}^2`, :math:`\beta_c t^3 = \tfrac12 \delta d_0
\rho s A V^3`, and bounds :math:`e` by the budget (or charges it to the objective): one
hyperbolic cone per segment and one second-order cone for the quadratics.

*Claim: every point the rows admit spends at most* :math:`e` *as flown.* (i) The right-hand
side of the first row is the tangent of the convex :math:`|\Delta|^2 / (v_0^2\delta^2)` at
:math:`\bar\Delta_i`, below it, so :math:`1/w_i - w_i \le u_i`; :math:`1/w - w` decreases on
:math:`w > 0` and equals :math:`u_i` at :math:`w(V_i)`, so :math:`w_i \ge w(V_i)`. (ii)
:math:`\sqrt{\cdot}` is concave and increasing, so its tangent at :math:`\bar w_i` is above
it: the induced term is at least :math:`\delta P_i \sqrt{w_i} \ge \delta P_i \sqrt{w(V_i)}`.
(iii) :math:`t^3 - \bar t^3 - 3\bar t^2 (t - \bar t) = (t - \bar t)^2 (t + 2\bar t) \le (t -
\bar t)^2 (s + 2\bar t)` for :math:`0 \le t \le s`, so the cubic's bracket is at least
:math:`t_i^3`; and every term increases in :math:`t_i \ge |\Delta_i|`. Summed, :math:`e \ge
E` as flown, so a subproblem whose :math:`e` is within the budget admits only trajectories
within it. At :math:`d = 0` every bound is attained (:math:`w_i = \bar w_i`,
:math:`t_i = \bar t_i`): the model is exact at the current iterate.

**Capacity floors** (``"capacity_floor"``): :math:`c_k(\bar r) + \sum_i \nabla \tilde c_k
\cdot d_i \ge r_{min,k}`, the exact discrete capacity at the current iterate and the
gradient of its smoothed form :math:`\tilde c_k = \frac1N \sum_{i<N} \tilde R_k(r_i)` (the
soft rates of the objective's surrogate). Not an inner approximation: the exact capacities
of a step are checked by the acceptance test.

Budgets and floors are held :data:`BUDGET_RTOL` inside, above the conic solver's tolerance.
Every block is relaxed by its excess at the current iterate (zero at a feasible one; a
no-fly point closer than its margin), so the centre is always feasible. A start that breaks
a constraint is first restored (:mod:`trajopt.methods.sca`) on the *restoration* form of the
same rows (``SideStructure(restore=True)``), where each excess is a variable and an exact
penalty of the objective (:data:`PENALTIES`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import casadi as ca
import cvxpy as cp
import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from trajopt.errors import TrajoptError
from trajopt.formulations.soft_links import LINK_BUILDERS
from trajopt.model.scenario import Scenario
from trajopt.motion.energy import RotaryWing, segment_energy
from trajopt.util.caches import cached

if TYPE_CHECKING:
    from trajopt.problem.problem import Problem

__all__ = [
    "BUDGET_RTOL",
    "CONVEX_KINDS",
    "MARGIN_TARGET_M",
    "MAX_POINTS",
    "PENALTIES",
    "SideModel",
    "SidePoint",
    "SideStructure",
    "add_side",
    "induced_slack",
    "penalty",
    "points_matrix",
    "points_per_segment",
    "rate_jacobian",
    "side_model",
]

#: The convex forms the subproblem takes (:class:`~trajopt.problem.constraints.base.ConvexForm`).
CONVEX_KINDS: tuple[str, ...] = ("halfplanes", "path_length", "energy", "capacity_floor")
#: The no-fly margin [m] the points per segment aim at, and the most points per segment.
MARGIN_TARGET_M = 1.5
MAX_POINTS = 8
#: Relative margin inside the path and energy budgets: above the conic solver's tolerance,
#: so that a solved step keeps the budget exactly.
BUDGET_RTOL = 1e-7
#: Extra no-fly margin [km] of every point, for the solver's tolerance on the rows (1e-5 m).
ROW_MARGIN_KM = 1e-8
#: Exact-penalty weights of each block's excess in the restoration (merit per UE per unit):
#: a no-fly shortfall and a path-length excess per km, an energy excess per hover-mission
#: energy (``P(0) T``), a capacity shortfall per bps/Hz.
PENALTIES: dict[str, float] = {"nofly": 10.0, "length": 10.0, "energy": 10.0, "floor": 10.0}


@dataclass(frozen=True)
class SideStructure:
    """The side blocks of a subproblem (its structure, with ``N`` and the model).

    Attributes
    ----------
    zones : tuple of int
        Points per segment ``M`` of each no-fly zone.
    path_length, energy_budget, energy_penalty : bool
    n_floors : int
        Capacity-floor rows (one per floored UE, over every ``MinRate``).
    restore : bool
        The restoration form: each block's excess a penalised variable.
    """

    zones: tuple[int, ...] = ()
    path_length: bool = False
    energy_budget: bool = False
    energy_penalty: bool = False
    n_floors: int = 0
    restore: bool = False

    @property
    def energy(self) -> bool:
        """Whether the energy model is in the subproblem."""
        return self.energy_budget or self.energy_penalty

    def __bool__(self) -> bool:
        return bool(self.zones or self.path_length or self.energy or self.n_floors)


def points_matrix(n: int, m: int) -> NDArray[np.float64]:
    """``B (N M + 1, N + 1)``: the points ``q = B r`` of the module docstring."""
    b = np.zeros((n * m + 1, n + 1))
    k = np.arange(m) / m
    for i in range(n):
        b[i * m : (i + 1) * m, i] = 1.0 - k
        b[i * m : (i + 1) * m, i + 1] = k
    b[-1, n] = 1.0
    return b


def induced_slack(v2: NDArray[np.float64], v0: float) -> NDArray[np.float64]:
    """``w(V)`` of the module docstring at squared speeds ``v2`` [m^2/s^2], in the form
    ``w = 1 / (sqrt(1 + a^2) + a)``, ``a = V^2 / (2 v0^2)``, free of cancellation."""
    a = np.asarray(v2, dtype=float) / (2.0 * v0**2)
    return 1.0 / (np.sqrt(1.0 + a * a) + a)


# ---------------------------------------------------------------------------- CVXPY rows
def add_side(
    side: SideStructure, n: int, d: cp.Variable, path: Any, params: dict[str, cp.Parameter]
) -> tuple[list[Any], Any, dict[str, cp.Variable]]:
    """The side rows of a subproblem of ``N = n`` steps: ``(constraints, penalty, aux)``.

    ``d (N-1, 2)`` is the step, ``path (N+1, 2)`` the waypoints (an expression); the
    parameters the rows read are added to ``params`` (every datum one, DPP: a parameter
    multiplies the step only, the centre's values enter as offsets). ``penalty`` is what
    the objective loses (the energy penalty, and the exact penalties of the restoration);
    ``aux`` holds the speed epigraph ``"t"`` when the path length or the energy needs it
    (the caller's speed cones are then ``t <= max_step``) and the energy model ``"e"``.
    """
    rows = _Rows(side.restore, params)
    aux: dict[str, cp.Variable] = {}
    if side.path_length or side.energy:
        t = aux["t"] = cp.Variable(n, name="t")
        rows.cons.append(cp.norm(path[1:] - path[:-1], 2, axis=1) <= t)
    for z, m in enumerate(side.zones):
        rows.capped(f"nf{z}", _zone_lin(z, n, m, d, params), n * m + 1)
    if side.path_length:
        budget = params["len_budget"] = cp.Parameter(name="len_budget")
        rows.capped("len", budget - cp.sum(aux["t"]), ())
    if side.energy:
        e = aux["e"] = cp.Variable(name="e")
        rows.cons.extend(_energy_rows(n, d, aux["t"], e, params))
        if side.energy_budget:
            budget = params["e_budget"] = cp.Parameter(name="e_budget")
            rows.capped("e", budget - e, ())
        if side.energy_penalty:
            weight = params["e_weight"] = cp.Parameter(nonneg=True, name="e_weight")
            rows.penalty = rows.penalty + weight * e
    if side.n_floors:
        rows.capped("f", _floor_lin(side.n_floors, n, d, params), side.n_floors)
    return rows.cons, rows.penalty, aux


@dataclass
class _Rows:
    """The side rows being built: ``lin >= -cap`` per block, and in the restoration form
    the excess ``s >= -lin, s >= 0`` with ``pen * sum(s)`` in the penalty."""

    restore: bool
    params: dict[str, cp.Parameter]
    cons: list[Any] = field(default_factory=list)
    penalty: Any = 0

    def capped(self, name: str, lin: Any, shape: Any) -> None:
        cap = self.params[f"{name}_cap"] = cp.Parameter(shape, nonneg=True, name=f"{name}_cap")
        self.cons.append(lin >= -cap)
        if self.restore:
            pen = self.params[f"{name}_pen"] = cp.Parameter(nonneg=True, name=f"{name}_pen")
            s = cp.Variable(shape, name=f"{name}_s")
            self.cons.extend([s >= -lin, s >= 0])
            self.penalty = self.penalty + pen * cp.sum(s)


def _zone_lin(z: int, n: int, m: int, d: cp.Variable, params: dict[str, cp.Parameter]) -> Any:
    """Zone ``z``'s half-planes at its ``N M + 1`` points, ``l0 + a . (B d)`` (>= 0 kept)."""
    p = n * m + 1
    b_free = sp.csr_array(points_matrix(n, m)[:, 1:n])
    a = params[f"nf{z}_a"] = cp.Parameter((p, 2), name=f"nf{z}_a")
    l0 = params[f"nf{z}_l0"] = cp.Parameter(p, name=f"nf{z}_l0")
    q = b_free @ d
    return cp.multiply(a[:, 0], q[:, 0]) + cp.multiply(a[:, 1], q[:, 1]) + l0


def _steps_of(d: cp.Variable, n: int) -> Any:
    """``(N, 2)``: the segments' change ``Delta_i - bar Delta_i`` under the step ``d``."""
    if n == 2:
        return cp.vstack([d, -d])
    return cp.vstack([d[:1], d[1:] - d[:-1], -d[-1:]])


def _energy_rows(n: int, d: cp.Variable, t: cp.Variable, e: cp.Variable,
                 params: dict[str, cp.Parameter]) -> list[Any]:  # fmt: skip
    """The induced slack rows and the energy epigraph ``e`` (module docstring), normalised:
    ``1/w - w <= g . (Delta - bar Delta) + u``, ``e >= c0 + |sqrt(a) t - nu|^2 + k . w``
    (the quadratics in ``t`` as one square, completed)."""
    w = cp.Variable(n, name="w")
    for key, shape in (("e_g", (n, 2)), ("e_u", n), ("e_ra", n), ("e_nu", n)):
        params[key] = cp.Parameter(shape, name=key)
    params["e_k"] = cp.Parameter(n, nonneg=True, name="e_k")
    params["e_c0"] = cp.Parameter(name="e_c0")
    p = params
    induced = cp.inv_pos(w) - w <= cp.sum(cp.multiply(p["e_g"], _steps_of(d, n)), axis=1) + p["e_u"]
    quad = cp.sum_squares(cp.multiply(p["e_ra"], t) - p["e_nu"])
    return [induced, e >= p["e_c0"] + quad + p["e_k"] @ w]


def _floor_lin(k: int, n: int, d: cp.Variable, params: dict[str, cp.Parameter]) -> Any:
    """``f0 + G0 d_x + G1 d_y`` (>= 0 kept): the linearised capacity floors."""
    m = n - 1
    g0 = params["f_g0"] = cp.Parameter((k, m), name="f_g0")
    g1 = params["f_g1"] = cp.Parameter((k, m), name="f_g1")
    f0 = params["f_l0"] = cp.Parameter(k, name="f_l0")
    return f0 + g0 @ d[:, 0] + g1 @ d[:, 1]


# ---------------------------------------------------------------------------- linearisation
Linearise = Callable[[NDArray[np.float64]], tuple[NDArray[np.float64], NDArray[np.float64]]]


@dataclass(frozen=True, eq=False)
class _Zone:
    linearise: Linearise  # points [km] -> (a, b [km])
    margin_km: float  # margin_for(l), with the rows' own
    points: NDArray[np.float64]  # B (P, N+1)

    def rows(self, wp: NDArray[np.float64]) -> tuple[NDArray, NDArray, NDArray]:
        """``(q, a, l0)`` at waypoints ``wp`` [km]: the points, their half-planes and the
        rows' values ``a . q - b - m`` (module docstring: no margin along one half-plane)."""
        q = self.points @ wp
        a, b = self.linearise(q)
        same = np.all(a[1:] == a[:-1], axis=1) & (b[1:] == b[:-1])  # chord j, j+1
        along = np.ones(q.shape[0], dtype=bool)  # both chords at the point along one plane
        along[:-1] &= same
        along[1:] &= same
        margin = np.where(along, 0.0, self.margin_km - ROW_MARGIN_KM) + ROW_MARGIN_KM
        return q, a, np.einsum("pc,pc->p", a, q) - b - margin


@dataclass(frozen=True, eq=False)
class _Energy:
    model: RotaryWing
    dt: float  # [s]
    max_step_km: float  # s of the module docstring
    scale: float  # [J]: P(0) T
    budget: float | None  # normalised, BUDGET_RTOL inside
    weight: float  # merit per UE per unit of normalised energy (the penalty's lambda)


@dataclass(frozen=True, eq=False)
class SidePoint:
    """The side blocks linearised at one iterate.

    Attributes
    ----------
    values : dict
        The parameters' values by name (:func:`add_side`).
    excess : dict of str to float
        Each block's excess at the iterate (the model's at ``d = 0``, exactly).
    energy : float
        The normalised energy at the iterate (0 without the energy model).
    zones, floors
        The rows' data the model's excess of a step reads (:meth:`SideModel.model_excess`).
    """

    values: dict[str, Any]
    excess: dict[str, float]
    energy: float
    zones: tuple[tuple[NDArray[np.float64], NDArray[np.float64]], ...] = ()
    floors: tuple[NDArray[np.float64], ...] = ()


@dataclass(frozen=True, eq=False)
class SideModel:
    """The side constraints of one problem as the subproblem sees them (module docstring).

    Build with :func:`side_model`. Positions in km; ``rates`` the exact rates ``(N, K)`` at
    ``r_0 .. r_{N-1}`` (read by the floors only).
    """

    structure: SideStructure
    n_steps: int
    zones: tuple[_Zone, ...] = ()
    length_km: float | None = None
    energy: _Energy | None = None
    floor_ues: NDArray[np.intp] = field(default_factory=lambda: np.zeros(0, np.intp))
    floor_r: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    rate_jacobian: Any = None

    def describe(self) -> dict[str, Any]:
        """The blocks, JSON-ready: each zone's points per segment and margin [m], the
        budgets (with their inner margins), the energy penalty and the floors' rows."""
        out: dict[str, Any] = {
            "zones": [{"points_per_segment": m, "margin_m": z.margin_km * 1000.0}
                      for m, z in zip(self.structure.zones, self.zones, strict=True)],
        }  # fmt: skip
        if self.length_km is not None:
            out["path_length_m"] = self.length_km * 1000.0
        if self.energy is not None:
            if self.energy.budget is not None:
                out["energy_budget_j"] = self.energy.budget * self.energy.scale
            out["energy_penalty"] = self.structure.energy_penalty
        out["floor_rows"] = self.structure.n_floors
        return out

    # -------------------------------------------------------------- at an iterate
    def linearise(
        self, wp: NDArray[np.float64], beta: float, rates: NDArray[np.float64] | None
    ) -> SidePoint:
        """The blocks at waypoints ``wp (N+1, 2)`` [km] (``beta``: the floors' gradient)."""
        values: dict[str, Any] = {}
        excess = self.excess(wp, rates)
        zones = []
        for z, zone in enumerate(self.zones):
            _, a, l0 = zone.rows(wp)
            values.update({f"nf{z}_a": a, f"nf{z}_l0": l0, f"nf{z}_cap": np.maximum(-l0, 0.0),
                           f"nf{z}_pen": PENALTIES["nofly"]})  # fmt: skip
            zones.append((a, l0))
        if self.length_km is not None:
            values.update(len_budget=self.length_km, len_cap=excess["length"],
                          len_pen=PENALTIES["length"])  # fmt: skip
        if self.energy is not None:
            values.update(self._energy_values(wp, excess))
        floors: tuple[NDArray[np.float64], ...] = ()
        if self.floor_ues.size:
            assert rates is not None
            floors = self._floor_values(wp, beta, rates, values)
        return SidePoint(values, excess, self.energy_of(wp), tuple(zones), floors)

    def _energy_values(self, wp: NDArray, excess: dict[str, float]) -> dict[str, Any]:
        """The energy rows' data at ``wp`` (module docstring), divided by the scale."""
        en = self.energy
        assert en is not None
        m, dt, s = en.model, en.dt, en.max_step_km
        delta = np.diff(wp, axis=0)  # km
        tbar = np.hypot(delta[:, 0], delta[:, 1])
        v2 = (tbar * 1e3 / dt) ** 2
        wbar = induced_slack(v2, m.v0)
        ybar = np.sqrt(wbar)
        k_u = 1e6 / (m.v0**2 * dt**2)  # |Delta|^2 k_u = V^2 / v0^2 [1/km^2]
        beta_q = 3.0 * m.p0 * 1e6 / (m.u_tip**2 * dt)
        beta_c = 0.5 * m.d0 * m.rho * m.solidity * m.disc_area * 1e9 / dt**2
        a = beta_q + beta_c * (s + 2.0 * tbar)  # a t^2 + b t + c: blade and cubic majorant
        b = 3.0 * beta_c * tbar**2 - 2.0 * beta_c * (s + 2.0 * tbar) * tbar
        c = beta_c * (s + 2.0 * tbar) * tbar**2 - 2.0 * beta_c * tbar**3
        mu = -b / (2.0 * a)  # a t^2 + b t = a (t - mu)^2 - a mu^2
        k_w = dt * m.p_induced / (2.0 * ybar)
        c0 = np.sum(dt * m.p0 + c - a * mu**2 + dt * m.p_induced * ybar / 2.0)
        out: dict[str, Any] = dict(
            e_g=2.0 * k_u * delta, e_u=v2 / m.v0**2, e_ra=np.sqrt(a / en.scale),
            e_nu=np.sqrt(a / en.scale) * mu, e_k=k_w / en.scale,
            e_c0=float(c0) / en.scale,
        )  # fmt: skip
        if en.budget is not None:
            out.update(e_budget=en.budget, e_cap=excess["energy"], e_pen=PENALTIES["energy"])
        if self.structure.energy_penalty:
            out["e_weight"] = en.weight
        return out

    def _floor_values(self, wp: NDArray, beta: float, rates: NDArray, values: dict[str, Any]
                      ) -> tuple[NDArray, ...]:  # fmt: skip
        n = self.n_steps
        jac = np.asarray(self.rate_jacobian(wp[1:n].T, beta))  # (K, 2 (N-1))
        jac = jac.reshape(jac.shape[0], n - 1, 2)[self.floor_ues] / n
        f0 = rates.mean(axis=0)[self.floor_ues] - self.floor_r
        values.update(f_g0=jac[:, :, 0], f_g1=jac[:, :, 1], f_l0=f0,
                      f_cap=np.maximum(-f0, 0.0), f_pen=PENALTIES["floor"])  # fmt: skip
        return f0, jac[:, :, 0], jac[:, :, 1]

    def energy_of(self, wp: NDArray[np.float64]) -> float:
        """The energy as flown of waypoints ``wp`` [km], normalised (0 without the model)."""
        en = self.energy
        if en is None:
            return 0.0
        return float(segment_energy(wp * 1000.0, en.dt, en.model).sum()) / en.scale

    def excess(self, wp: NDArray[np.float64], rates: NDArray[np.float64] | None
               ) -> dict[str, float]:  # fmt: skip
        """Each block's excess at waypoints ``wp`` [km]: the zones' shortfalls [km] (each
        point against its own half-plane and margin there), the length's [km], the
        energy's (normalised) and the floors' [bps/Hz]; 0 where the block keeps its
        margin."""
        out: dict[str, float] = {}
        if self.zones:
            out["nofly"] = sum(float(np.maximum(-zone.rows(wp)[2], 0.0).sum())
                               for zone in self.zones)  # fmt: skip
        if self.length_km is not None:
            out["length"] = max(0.0, _length(wp) - self.length_km)
        if self.energy is not None and self.energy.budget is not None:
            out["energy"] = max(0.0, self.energy_of(wp) - self.energy.budget)
        if self.floor_ues.size:
            assert rates is not None
            c = rates.mean(axis=0)[self.floor_ues]
            out["floor"] = float(np.maximum(self.floor_r - c, 0.0).sum())
        return out

    def model_excess(self, pt: SidePoint, wp: NDArray[np.float64], step: NDArray[np.float64],
                     e: float | None) -> dict[str, float]:  # fmt: skip
        """Each block's excess as the subproblem models it at the step ``step (N+1, 2)``
        [km] from ``wp`` (``e``: the energy model's value there, normalised)."""
        out: dict[str, float] = {}
        if self.zones:
            out["nofly"] = sum(
                float(np.maximum(-(np.einsum("pc,pc->p", a, zone.points @ step) + l0), 0.0).sum())
                for zone, (a, l0) in zip(self.zones, pt.zones, strict=True)
            )
        if self.length_km is not None:
            out["length"] = max(0.0, _length(wp + step) - self.length_km)
        if self.energy is not None and self.energy.budget is not None:
            assert e is not None
            out["energy"] = max(0.0, e - self.energy.budget)
        if self.floor_ues.size:
            f0, g0, g1 = pt.floors
            out["floor"] = float(np.maximum(-(f0 + g0 @ step[1:-1, 0] + g1 @ step[1:-1, 1]),
                                            0.0).sum())  # fmt: skip
        return out


def penalty(excess: dict[str, float]) -> float:
    """The restoration's exact penalty ``sum_c w_c excess_c`` (:data:`PENALTIES`)."""
    return sum(PENALTIES[k] * v for k, v in excess.items())


def _length(wp: NDArray[np.float64]) -> float:
    return float(np.hypot(*np.diff(wp, axis=0).T).sum())


# ---------------------------------------------------------------------------- building
def side_model(problem: Problem) -> SideModel | None:
    """The :class:`SideModel` of ``problem``'s constraints and energy penalty, or None when
    it has neither.

    Raises
    ------
    TrajoptError
        For a constraint without a convex form this subproblem takes.
    """
    obj = problem.objective_fn
    if not problem.constraints and not obj.energy_weight:
        return None
    parts = _Parts(problem, obj.energy_model if obj.energy_weight else None)
    for c in problem.constraints:
        parts.add(c)
    return parts.model()


@dataclass
class _Parts:
    """The blocks of :func:`side_model`, gathered constraint by constraint."""

    problem: Problem
    energy_model: RotaryWing | None
    zones: list[_Zone] = field(default_factory=list)
    length_km: float | None = None
    joules: float | None = None
    ues: list[NDArray[np.intp]] = field(default_factory=list)
    floors: list[NDArray[np.float64]] = field(default_factory=list)

    def add(self, c: Any) -> None:
        form = c.convex_form()
        if form is None or form.kind not in CONVEX_KINDS:
            raise TrajoptError(
                f"method 'sca' has no convex form of the constraint {c.label()} "
                f"(it takes {', '.join(CONVEX_KINDS)})"
            )
        prob = self.problem
        if form.kind == "halfplanes":
            max_step_m = prob.scenario.v_max * prob.dt
            m = points_per_segment(form.data["margin_for"], max_step_m)
            margin = form.data["margin_for"](max_step_m / m) / 1000.0
            self.zones.append(_Zone(_in_km(form.linearise), margin * (1 + 1e-6) + ROW_MARGIN_KM,
                                    points_matrix(prob.n_steps, m)))  # fmt: skip
        elif form.kind == "path_length":
            km = float(form.data["metres"]) * (1.0 - BUDGET_RTOL) / 1000.0
            self.length_km = km if self.length_km is None else min(self.length_km, km)
        elif form.kind == "energy":
            if self.energy_model is not None and self.energy_model != form.data["model"]:
                raise TrajoptError(
                    f"method 'sca' takes one power model; {c.label()} has another than the "
                    "problem's other energy terms"
                )
            self.energy_model = form.data["model"]
            j = float(form.data["joules"])
            self.joules = j if self.joules is None else min(self.joules, j)
        else:
            u, r = form.data["floors"](prob.scenario.n_ue)
            self.ues.append(u)
            self.floors.append(r)

    def model(self) -> SideModel:
        prob = self.problem
        obj, sc, n = prob.objective_fn, prob.scenario, prob.n_steps
        energy = None
        if self.energy_model is not None:
            scale = self.energy_model.hover_power * prob.T
            budget = None if self.joules is None else self.joules * (1 - BUDGET_RTOL) / scale
            energy = _Energy(self.energy_model, prob.dt, sc.v_max * prob.dt / 1000.0, scale,
                             budget, obj.energy_weight * scale / sc.n_ue)  # fmt: skip
        u = np.concatenate(self.ues).astype(np.intp) if self.ues else np.zeros(0, np.intp)
        r = np.concatenate(self.floors) if self.floors else np.zeros(0)
        structure = SideStructure(
            zones=tuple(z.points.shape[0] // n for z in self.zones),
            path_length=self.length_km is not None,
            energy_budget=self.joules is not None,
            energy_penalty=bool(obj.energy_weight),
            n_floors=int(u.size),
        )
        jac = rate_jacobian(sc, n - 1) if u.size and n >= 2 else None
        return SideModel(structure, n, tuple(self.zones), self.length_km, energy, u, r, jac)


def points_per_segment(margin_for: Callable[[float], float], max_step_m: float) -> int:
    """The least ``M <= MAX_POINTS`` with ``margin_for(max_step / M) <= MARGIN_TARGET_M``
    (else :data:`MAX_POINTS`)."""
    for m in range(1, MAX_POINTS + 1):
        if margin_for(max_step_m / m) <= MARGIN_TARGET_M:
            return m
    return MAX_POINTS


def _in_km(linearise: Callable[..., Any]) -> Linearise:
    """A zone's ``linearise`` (metres) on points in km: ``a`` unchanged, ``b`` in km."""

    def km(q: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        a, b = linearise(q * 1000.0)
        return np.asarray(a, float), np.asarray(b, float) / 1000.0

    return km


@cached(16, "(scenario, N) of the SCA runs with capacity floors, as the objective's rows")
def rate_jacobian(sc: Scenario, n: int) -> ca.Function:
    """``(r (2, n) [km], beta) -> dR~/dr (K, 2 n)``: the soft rates' Jacobian at ``n``
    positions (one mapped CasADi call)."""
    r, beta = ca.SX.sym("r", 2), ca.SX.sym("beta")
    rates = LINK_BUILDERS[sc.backhaul](sc, r, beta).soft_rates()
    return ca.Function("soft_rate_jacobian", [r, beta], [ca.jacobian(rates, r)]).map(n, "serial")
