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
``i`` spends :math:`F(\Delta_i) = \delta P(|\Delta_i| / \delta)`, the rotary-wing power

.. math::
    P(V) = P_0 \left(1 + \frac{3V^2}{U_{tip}^2}\right) + P_i\, y\!\left(\frac{V}{v_0}\right)
         + c_3 V^3, \qquad
    y(x) = \Bigl(\sqrt{1 + x^4/4} - x^2/2\Bigr)^{1/2}, \quad c_3 = \tfrac12 d_0 \rho s A.

The induced term is concave near hover, so :math:`F` is not convex. It is written as a
convex part plus a linearised concave part: if :math:`\lambda_{max}(\nabla^2 F) \le L` on the
disc :math:`|\Delta| \le s = V_{max}\delta`, then :math:`G = \tfrac L2 |\Delta|^2 - F` is
convex there, :math:`F = \tfrac L2 |\Delta|^2 - G`, and :math:`G` above its tangent at
:math:`\bar\Delta_i` gives

.. math::
    F(\Delta) \le F(\bar\Delta) + \nabla F(\bar\Delta) \cdot (\Delta - \bar\Delta)
        + \tfrac L2 |\Delta - \bar\Delta|^2
    \quad (|\Delta|, |\bar\Delta| \le s),

exact at :math:`\bar\Delta`, with :math:`\nabla F(\bar\Delta) = P'(\bar V)\, \bar\Delta /
|\bar\Delta|` (0 at hover). The bound :math:`L` is the sum of the terms' (the largest
eigenvalue of a sum is at most the sum of the largest). For a radial function
:math:`\phi(|\Delta|)` the Hessian's eigenvalues are :math:`\phi''` (radially) and
:math:`\phi'/\rho` (across). *Blade:* :math:`6 P_0 / (\delta U_{tip}^2)`, both, exact.
*Parasite:* :math:`c_3 \rho^3 / \delta^2` has :math:`6 c_3 \rho / \delta^2` and
:math:`3 c_3 \rho/\delta^2`, at most :math:`6 c_3 V_{max} / \delta` on the disc.
*Induced:* :math:`\delta P_i y(\rho / (\delta v_0))` decreases (:math:`y' < 0`: the across
eigenvalue is negative), and radially it is :math:`P_i y''(x) / (\delta v_0^2)`. From
:math:`y^4 + x^2 y^2 = 1`, :math:`y' = -x y / (2y^2 + x^2)` and, eliminating
:math:`x^2 = (1 - y^4) / y^2`,

.. math::
    y''(x) = \frac{2 y^3 (1 - 3 y^4)}{(1 + y^4)^3},

whose largest value over :math:`y \in (0, 1]` is at :math:`z = y^4` solving
:math:`z^2 - 2z + 1/5 = 0`, :math:`z^* = 1 - \sqrt{4/5}`:
:math:`y''_{max} = 2 z^{*3/4} (1 - 3z^*) / (1 + z^*)^3 = 0.18730` (:func:`induced_curvature`),
so :math:`L_{ind} = P_i y''_{max} / (\delta v_0^2)`. Summed over the segments, with the
speed cones keeping every segment within the disc, :math:`e \ge E` as flown: a subproblem
whose :math:`e` is within the budget admits only trajectories within it. The model is one
second-order cone (the squares completed), tight to second order in the step.

**Capacity floors** (``"capacity_floor"``): :math:`c_k(\bar r) + \sum_i \nabla \tilde c_k
\cdot d_i \ge r_{min,k}`, the exact discrete capacity at the current iterate and the
gradient of its smoothed form :math:`\tilde c_k = \frac1N \sum_{i<N} \tilde R_k(r_i)` (the
soft rates of the objective's surrogate). Not an inner approximation: the exact capacities
of a step are checked by the acceptance test.

*Rows out of reach.* A linear row (a no-fly point's, a floor's) whose slack at the centre
exceeds the most any step within the trust box can take of it cannot bind in that
subproblem; :meth:`SidePoint.within` writes such rows so that a solver whose presolve drops
rows of an infinite offset (Clarabel) solves without them: far from a zone most points,
and above a floor most UEs, are out of reach once the radius is tens of metres, and a floor
on every UE is 100 dense rows over every step.

Budgets and floors are held :data:`BUDGET_RTOL` inside, above the conic solver's tolerance.
Every block is relaxed by its excess at the current iterate (zero at a feasible one; a
no-fly point closer than its margin), so the centre is always feasible. A start that breaks
a constraint is first restored (:mod:`trajopt.methods.sca`) on the *restoration* form of the
same rows (``SideStructure(restore=True)``), where each excess is a variable and an exact
penalty of the objective (:data:`PENALTIES`).
"""

from __future__ import annotations

import math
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
    "energy_epigraph",
    "induced_curvature",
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
#: Relative excess of a row's slack over the most a step can take of it before
#: :meth:`SidePoint.within` drops the row (the solver keeps the trust box to its tolerance).
SLACK_RTOL = 1e-6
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
    """``y(V / v0)^2`` of the module docstring at squared speeds ``v2`` [m^2/s^2], as
    ``1 / (sqrt(1 + a^2) + a)``, ``a = V^2 / (2 v0^2)``, free of cancellation."""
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
    ``aux`` holds the speed epigraph ``"t"`` when the path length needs it (the caller's
    speed cones are then ``t <= max_step``) and the energy model ``"e"``.
    """
    rows = _Rows(side.restore, params)
    aux: dict[str, cp.Variable] = {}
    if side.path_length:
        t = aux["t"] = cp.Variable(n, name="t")
        rows.cons.append(cp.norm(path[1:] - path[:-1], 2, axis=1) <= t)
    for z, m in enumerate(side.zones):
        rows.capped(f"nf{z}", _zone_lin(z, n, m, d, params), n * m + 1)
    if side.path_length:
        budget = params["len_budget"] = cp.Parameter(name="len_budget")
        rows.capped("len", budget - cp.sum(aux["t"]), ())
    if side.energy:
        e = aux["e"] = cp.Variable(name="e")
        rows.cons.extend(energy_epigraph(n, d, e, params))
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


def energy_epigraph(n: int, d: cp.Variable, e: cp.Variable,
                 params: dict[str, cp.Parameter]) -> list[Any]:  # fmt: skip
    """The energy epigraph ``e >= c0 + |ra (Delta - bar Delta) + nu|^2`` (the module
    docstring's bound summed over the segments, its squares completed), normalised."""
    ra = params["e_ra"] = cp.Parameter(nonneg=True, name="e_ra")
    nu = params["e_nu"] = cp.Parameter((n, 2), name="e_nu")
    c0 = params["e_c0"] = cp.Parameter(name="e_c0")
    return [e >= c0 + cp.sum_squares(ra * _steps_of(d, n) + nu)]


def induced_curvature() -> float:
    """``max y''`` over ``y in (0, 1]`` (module docstring): 0.18730 at ``y^4 = 1 - sqrt(4/5)``."""
    z = 1.0 - math.sqrt(0.8)
    return 2.0 * z**0.75 * (1.0 - 3.0 * z) / (1.0 + z) ** 3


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

    def within(self, radius_km: float, offset: float) -> dict[str, Any]:
        r""":attr:`values` with every linear row the trust region leaves slack written as
        ``offset >= 0`` (its coefficients 0): rows that no step of the subproblem can
        reach, for a solver that drops a row of so large an offset before it starts.

        A step keeps :math:`|d_i|_\infty \le \Delta` (``radius_km``) at every free waypoint,
        so a no-fly point :math:`q_j = (B r)_j` (a convex combination of waypoints) moves
        by at most :math:`\Delta` per coordinate and its row ``l0 + a . (B d) >= -cap`` by at
        least :math:`-|a_j|_1 \Delta`; a capacity floor's ``f0 + G_x d_x + G_y d_y >= -cap``
        by at least :math:`-\Delta \sum_i (|G_{x,i}| + |G_{y,i}|)`. Where the row's value
        at the centre exceeds that (by :data:`SLACK_RTOL` of it, for the solver's tolerance
        on the box), no step breaks it: dropping it leaves the subproblem's optimum as it is.
        """
        out = dict(self.values)
        for z, (a, l0) in enumerate(self.zones):
            reach = np.abs(a).sum(axis=1) * radius_km
            slack = l0 + out[f"nf{z}_cap"] > reach * (1.0 + SLACK_RTOL) + ROW_MARGIN_KM
            out[f"nf{z}_a"] = np.where(slack[:, None], 0.0, a)
            out[f"nf{z}_l0"] = np.where(slack, offset, l0)
        if self.floors:
            f0, g0, g1 = self.floors
            reach = (np.abs(g0).sum(axis=1) + np.abs(g1).sum(axis=1)) * radius_km
            slack = f0 + out["f_cap"] > reach * (1.0 + SLACK_RTOL)
            out["f_g0"] = np.where(slack[:, None], 0.0, g0)
            out["f_g1"] = np.where(slack[:, None], 0.0, g1)
            out["f_l0"] = np.where(slack, offset, f0)
        return out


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
        zones = tuple(zone.rows(wp)[1:] for zone in self.zones)
        energy = self.energy_of(wp)
        excess = self._excess(wp, rates, [l0 for _, l0 in zones], energy)
        for z, (a, l0) in enumerate(zones):
            values.update({f"nf{z}_a": a, f"nf{z}_l0": l0, f"nf{z}_cap": np.maximum(-l0, 0.0),
                           f"nf{z}_pen": PENALTIES["nofly"]})  # fmt: skip
        if self.length_km is not None:
            values.update(len_budget=self.length_km, len_cap=excess["length"],
                          len_pen=PENALTIES["length"])  # fmt: skip
        if self.energy is not None:
            values.update(self._energy_values(wp, excess, energy))
        floors: tuple[NDArray[np.float64], ...] = ()
        if self.floor_ues.size:
            assert rates is not None
            floors = self._floor_values(wp, beta, rates, values)
        return SidePoint(values, excess, energy, zones, floors)

    def _energy_values(self, wp: NDArray, excess: dict[str, float], energy: float
                       ) -> dict[str, Any]:  # fmt: skip
        """The energy rows' data at ``wp`` (module docstring), divided by the scale
        (``energy``: the normalised energy there)."""
        en = self.energy
        assert en is not None
        m, dt = en.model, en.dt
        delta = np.diff(wp, axis=0) * 1000.0  # m
        rho = np.hypot(delta[:, 0], delta[:, 1])
        v = rho / dt
        x = v / m.v0
        y = np.sqrt(induced_slack(v * v, m.v0))
        dpdv = (6.0 * m.p0 * v / m.u_tip**2 - m.p_induced * x * y / ((2 * y * y + x * x) * m.v0)
                + 1.5 * m.d0 * m.rho * m.solidity * m.disc_area * v * v)  # fmt: skip
        grad = np.where(rho[:, None] > 0, dpdv[:, None] * delta / np.maximum(rho, 1e-300)[:, None],
                        0.0)  # fmt: skip  # J/m
        curvature = (6.0 * m.p0 / (dt * m.u_tip**2) + m.p_induced * induced_curvature()
                     / (dt * m.v0**2) + 3.0 * m.d0 * m.rho * m.solidity * m.disc_area
                     * en.max_step_km * 1000.0 / dt**2)  # fmt: skip  # L [J/m^2]
        ra = math.sqrt(curvature / 2.0 * 1e6 / en.scale)  # per km, normalised
        g = grad * 1000.0 / en.scale  # per km, normalised
        nu = g / (2.0 * ra)
        out: dict[str, Any] = dict(e_ra=ra, e_nu=nu, e_c0=energy - float(np.sum(nu * nu)))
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
        l0s = [zone.rows(wp)[2] for zone in self.zones]
        budget = self.energy is not None and self.energy.budget is not None
        return self._excess(wp, rates, l0s, self.energy_of(wp) if budget else 0.0)

    def _excess(self, wp: NDArray[np.float64], rates: NDArray[np.float64] | None,
                l0s: list[NDArray[np.float64]], energy: float) -> dict[str, float]:  # fmt: skip
        """:meth:`excess` from the zones' row values ``l0s`` and the normalised ``energy``
        at ``wp``."""
        out: dict[str, float] = {}
        if self.zones:
            out["nofly"] = sum(float(np.maximum(-l0, 0.0).sum()) for l0 in l0s)
        if self.length_km is not None:
            out["length"] = max(0.0, _length(wp) - self.length_km)
        if self.energy is not None and self.energy.budget is not None:
            out["energy"] = max(0.0, energy - self.energy.budget)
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
