r"""The side constraints in a waypoint transcription: the primitives a constraint's smooth
form is written with (:class:`~trajopt.problem.constraints.base.SmoothContext`), and its
rows, scaled, with bounds that hold exactly.

The transcriptions hold positions ``r_0 .. r_N`` [km] and steps ``d_i`` (``r_{i+1} - r_i``,
or the shooting transcription's controls). :class:`WaypointContext` offers

- ``points``: sub-node points ``r_i + (j / S) d_i``, ``j = 0 .. S-1``, along each straight
  segment, and ``r_N`` [m], ``(N S + 1, 2)``. With the speed limit ``|d_i| <= V_max delta``,
  two consecutive points are at most ``V_max delta / S`` apart (``point_spacing``), which a
  keep-out's margin covers (:meth:`trajopt.problem.constraints.NoFly.margin_for`). ``S`` is
  chosen per constraint (:func:`subnodes_for`): the fewest points whose margin is at most
  :data:`SUBNODE_MARGIN_M`, at most :data:`MAX_SUBNODES`;
- ``capacity(ues)``: ``(1/N) sum_{i<N} R~_k(r_i)`` of the soft rates
  (:func:`~trajopt.formulations.surrogates.soft_rate_functions`) at the stage's ``beta``
  (the direct transcription hands the rows a symbol for them, and differentiates the rows
  through it by the chain rule with the rates' own per-step derivatives);
- ``segment_halfplanes(choose)`` (built with ``per_solve``): ``(a_i . r - b_i) / (V_max
  delta)`` (in steps) at both free ends of every segment, ``(a_i, b_i)`` one line per segment that
  ``choose(tails, heads)`` picks at each solve's start point (:attr:`stage_data`: the
  programme's last parameters, :meth:`~trajopt.formulations.waypoints.Transcription.params`
  fills them). The rows are linear: the line adds no curvature to the Lagrangian;
- ``path_length()``: an upper bound of the length as flown, smooth at a hover. Built with
  ``per_solve``, the majoriser ``sum_i (|d_i|^2 / s_i + s_i) / 2`` (``|d| <= (|d|^2 / s +
  s) / 2`` for any ``s > 0``, equal at ``s = |d|``) with ``s_i = max(|d_i^0|, s_min)`` the
  lengths at the solve's start (:data:`PATH_HOVER_M`): a quadratic, tight at the start
  but at a hover (``s_min / 2``), looser by ``(|d_i| - s_i)^2 / (2 s_i)`` as a segment's
  length moves off its start's; each stage re-picks ``s``. Else
  ``sum_i sqrt(|d_i|^2 + eps^2)`` (:data:`PATH_EPS_M`);
- ``energy(power_of_sq)``: ``sum_i P(|d_i|^2 / delta^2) delta``, the energy of straight
  segments flown at constant speed, with every square root of the power law read as
  ``sqrt(a + eps)`` (:data:`ENERGY_SQRT_EPS`): differentiable at a hover, where ``V^3 =
  V^2 sqrt(V^2)`` has an infinite second factor's derivative, and an upper bound of the
  energy for a law that grows with each of its square roots (the rotary wing's);
- ``energy_majoriser(power_of_sq, lift)`` (built with ``per_solve``): the same energy
  with ``k_i |v_i|^2`` added and taken off, the ``-k_i |v_i|^2`` taken off replaced by its
  tangent at the solve's start velocities
  ``v_i^0 = d_i^0 / delta`` (``-|v|^2 <= |v^0|^2 - 2 v^0 . v``), ``sum_i (P(|v_i|) + k_i
  |v_i|^2 - k_i (2 v_i^0 . v_i - |v_i^0|^2)) delta``: at least the energy for any ``k_i >=
  0``, equal to it at the start, looser by ``k_i |v_i - v_i^0|^2 delta`` off it. ``k_i =
  lift(|v_i^0|)`` makes each segment's term convex around its start
  (:meth:`~trajopt.motion.energy.RotaryWing.lift`: the rotary wing's power falls from the
  hover to about 10 m/s, so a hover's segment is lifted most and a cruising one not at
  all); each stage re-picks ``v^0`` and ``k``.

:func:`side_rows` collects every constraint's rows, each block divided by its magnitude
(its finite bounds, or its largest value on the straight line), so that the solver's
absolute feasibility tolerance means the same in every block, and its bounds tightened by
:data:`~trajopt.formulations.waypoints.G_MARGIN` so that a point the solver calls feasible
keeps them exactly.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from trajopt.errors import TrajoptError
from trajopt.problem.constraints.base import Constraint

__all__ = [
    "ENERGY_SQRT_EPS",
    "GUARDED",
    "MAX_SUBNODES",
    "PATH_EPS_M",
    "PATH_HOVER_M",
    "SUBNODE_MARGIN_M",
    "SideRows",
    "WaypointContext",
    "scaled_rows",
    "side_rows",
    "subnodes_for",
]

#: A keep-out's margin [m] the sub-node points aim at: the fewest points per segment whose
#: margin is at most this (a 120 m disc: 7 points, 0.42 m at 17.7 m/s for 8 s).
SUBNODE_MARGIN_M = 0.5
#: Most sub-node points per segment (a polygon's margin is half their spacing: 2.2 m at 32).
MAX_SUBNODES = 32
#: ``eps`` [m] of the path length ``sqrt(|d|^2 + eps^2)``: a hover step counts 1 m. On the
#: binding budgets of the paper's and the reference network (1500-1700 m) 0.1 m took up to
#: three times the iterations (289 against 107 at 1700 m) and ended lower.
PATH_EPS_M = 1.0
#: ``s_min`` [m] of the majorised path length: a hover step counts 15 cm. On five binding
#: budgets of the paper's and the reference network (with a QoS floor, a disc), IPOPT took
#: 343 iterations in all, against the square root's 646 (0.1 m: 385, 0.03 m: 373).
PATH_HOVER_M = 0.3
#: ``eps`` of the energy's square roots ``sqrt(a + eps)`` (their arguments are O(1) and
#: ``V^2`` [m^2/s^2]): under 0.02 J over a 240 s mission with the default rotary wing.
ENERGY_SQRT_EPS = 1e-6


class GuardedSqrt:
    """CasADi with ``sqrt(a)`` read as ``sqrt(a + ENERGY_SQRT_EPS)``."""

    def __getattr__(self, name: str) -> Any:
        return getattr(ca, name)

    @staticmethod
    def sqrt(a: Any) -> Any:
        return ca.sqrt(a + ENERGY_SQRT_EPS)


#: The namespace a power law is written in for the NLP: CasADi, its square roots guarded.
GUARDED = GuardedSqrt()


def _subnode_maps(n: int, s: int) -> tuple[ca.DM, ca.DM]:
    """Constant ``(N, N S)`` matrices ``E``, ``F`` with ``r E + d F`` the sub-node points
    ``r_i + (j / S) d_i`` (column ``i S + j``)."""
    cols = np.arange(n * s)
    rows = cols // s
    frac = (cols % s) / s
    e = ca.DM(ca.Sparsity.triplet(n, n * s, rows.tolist(), cols.tolist()), 1.0)
    keep = frac > 0
    f_sp = ca.Sparsity.triplet(n, n * s, rows[keep].tolist(), cols[keep].tolist())
    return e, ca.DM(f_sp, frac[keep].tolist())


class WaypointContext:
    """The :class:`~trajopt.problem.constraints.base.SmoothContext` of a waypoint
    transcription (module docstring).

    Parameters
    ----------
    pos_km : MX (2, N+1)
        The positions [km], the fixed endpoints included.
    steps_km : MX (2, N)
        The steps [km].
    step_m : float [m]
        The longest step, ``V_max delta``.
    dt : float [s]
        ``delta``.
    n_ue : int
    capacities : callable
        ``() -> MX (K, 1)``: the soft capacities ``(1/N) sum_{i<N} R~(r_i)``, or a symbol
        standing for them (called once, on first use).
    subnodes : int
        ``S``, points per segment.
    per_solve : bool
        Whether the primitives with data fixed per solve are offered
        (:meth:`segment_halfplanes`, the majorised :meth:`path_length`): a programme that
        fills :attr:`stage_data` at every solve.
    """

    xp = ca

    def __init__(
        self,
        *,
        pos_km: Any,
        steps_km: Any,
        step_m: float,
        dt: float,
        n_ue: int,
        capacities: Callable[[], Any],
        subnodes: int = 1,
        per_solve: bool = False,
    ) -> None:
        self.pos_km, self.steps_km = pos_km, steps_km
        self.per_solve = bool(per_solve)
        self.step_m, self.dt, self.n_ue = float(step_m), float(dt), int(n_ue)
        self.subnodes = int(subnodes)
        self._capacities = capacities
        self._memo: dict[str, Any] = {}  # shared by the copies of :meth:`at`
        self.coupling = False  # whether a primitive that couples the steps was used

    @property
    def n_steps(self) -> int:
        return int(self.steps_km.shape[1])

    def at(self, subnodes: int) -> WaypointContext:
        """This context (of its own class) with ``subnodes`` points per segment (the memo
        shared)."""
        other = type(self)(
            pos_km=self.pos_km, steps_km=self.steps_km, step_m=self.step_m, dt=self.dt,
            n_ue=self.n_ue, capacities=self._capacities, subnodes=subnodes,
            per_solve=self.per_solve,
        )  # fmt: skip
        other._memo = self._memo
        return other

    @property
    def points(self) -> Any:
        """``(N S + 1, 2)`` [m]: the sub-node points and ``r_N``."""
        n, s = self.n_steps, self.subnodes
        e, f = _subnode_maps(n, s)
        inner = ca.mtimes(self.pos_km[:, :n], e) + ca.mtimes(self.steps_km, f)
        return 1000.0 * ca.horzcat(inner, self.pos_km[:, n]).T

    @property
    def point_spacing(self) -> float:
        """The longest distance [m] between consecutive points: ``V_max delta / S``."""
        return self.step_m / self.subnodes

    def capacity(self, ues: NDArray[np.intp]) -> Any:
        """``(1/N) sum_{i<N} R~_k(r_i)`` of the UEs ``ues`` [bps/Hz], ``(L, 1)``."""
        self.coupling = True
        if "capacities" not in self._memo:
            self._memo["capacities"] = self._capacities()
        return self._memo["capacities"][[int(k) for k in np.asarray(ues).ravel()]]

    @property
    def stage_data(self) -> list[tuple[Any, Callable[..., Any]]]:
        """``(symbol (3, N), fill)`` of every :meth:`segment_halfplanes` asked for: the
        lines' normals and offsets [m], ``fill(waypoints (N+1, 2)) -> (a, b)`` per solve."""
        return self._memo.setdefault("stage_data", [])

    def segment_halfplanes(
        self,
        choose: Callable[[NDArray[np.float64], NDArray[np.float64]], tuple[Any, Any]],
    ) -> Any:
        """``a_i . r_i - b_i`` and ``a_i . r_{i+1} - b_i`` of every segment, in steps
        (divided by ``V_max delta``: O(1) rows, as the speed limit's) (its fixed
        ends, ``r_0`` and ``r_N``, left out: ``choose`` must put them beyond their lines),
        ``(2 (N - 1), 1)``, or None when not offered (``per_solve``). A segment both of whose
        ends are beyond one line lies beyond it whole (a half-plane is convex).

        ``choose(tails (N, 2), heads (N, 2)) -> (a (N, 2), b (N,))`` [m] picks the lines
        from the start point of every solve.
        """
        if not self.per_solve:
            return None
        n = self.n_steps
        lines = ca.MX.sym("lines", 3, n)
        self.stage_data.append((lines, lambda wp: choose(wp[:-1], wp[1:])))
        pos = 1000.0 * self.pos_km
        a, b = lines[:2, :], lines[2, :]
        tails = ca.sum1(a[:, 1:] * pos[:, 1:n]) - b[:, 1:]
        heads = ca.sum1(a[:, : n - 1] * pos[:, 1:n]) - b[:, : n - 1]
        # in steps (V_max delta), O(1) like the speed rows: in metres, IPOPT took 65
        # iterations on the paper network's polygon, in steps 23 (in km 33)
        return ca.vertcat(ca.vec(tails), ca.vec(heads)) / self.step_m

    def _sq_steps_m2(self) -> Any:
        """``|d_i|^2`` [m^2], ``(1, N)``."""
        return 1e6 * ca.sum1(self.steps_km**2)

    def path_length(self) -> Any:
        """At least the length as flown [m]: with ``per_solve`` the majoriser
        ``sum_i (|d_i|^2 / s_i + s_i) / 2``, ``s_i`` the start's lengths (module
        docstring), else ``sum_i sqrt(|d_i|^2 + eps^2)``."""
        self.coupling = True
        if not self.per_solve:
            return ca.sum2(ca.sqrt(self._sq_steps_m2() + PATH_EPS_M**2))
        data = ca.MX.sym("lengths", 3, self.n_steps)
        self.stage_data.append((data, _start_lengths))
        s = data[2, :]
        return ca.sum2((self._sq_steps_m2() / s + s) / 2.0)

    def energy(self, power_of_sq: Callable[[Any, Any], Any]) -> Any:
        """``sum_i P(|d_i|^2 / delta^2) delta`` [J] (the square roots guarded)."""
        self.coupling = True
        v2 = self._sq_steps_m2() / self.dt**2
        return ca.sum2(power_of_sq(v2, GUARDED)) * self.dt

    def energy_majoriser(
        self,
        power_of_sq: Callable[[Any, Any], Any],
        lift: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    ) -> Any:
        """At least the energy as flown [J], ``sum_i (P(|v_i|) + k_i |v_i|^2 - k_i (2 v_i^0
        . v_i - |v_i^0|^2)) delta`` (module docstring), ``v_i^0`` the velocities at the
        solve's start and ``k_i = lift(|v_i^0|)``, or None when not offered (``per_solve``)."""
        if not self.per_solve:
            return None
        self.coupling = True
        tangent = ca.MX.sym("velocities", 3, self.n_steps)  # k_i v_i^0, k_i |v_i^0|^2
        lifts = ca.MX.sym("lifts", 3, self.n_steps)  # k_i in the last row
        dt = self.dt

        def fill_tangent(wp: NDArray[np.float64]) -> tuple[Any, Any]:
            v, sq = _start_velocities(wp, dt)
            k = lift(np.sqrt(sq))
            return k[:, None] * v, k * sq

        def fill_lifts(wp: NDArray[np.float64]) -> tuple[Any, Any]:
            v, sq = _start_velocities(wp, dt)
            return np.zeros_like(v), lift(np.sqrt(sq))

        self.stage_data.append((tangent, fill_tangent))
        self.stage_data.append((lifts, fill_lifts))
        v = 1000.0 * self.steps_km / dt  # [m/s]
        v2 = ca.sum1(v**2)
        convex = power_of_sq(v2, GUARDED) + lifts[2, :] * v2
        below = 2.0 * ca.sum1(tangent[:2, :] * v) - tangent[2, :]  # at most k |v|^2
        return ca.sum2(convex - below) * dt


def _start_lengths(wp: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``s_i = max(|d_i|, s_min)`` [m] of waypoints ``(N+1, 2)``, in the stage data's layout
    (the first two rows unused)."""
    s = np.maximum(np.hypot(*np.diff(wp, axis=0).T), PATH_HOVER_M)
    return np.zeros((s.size, 2)), s


def _start_velocities(
    wp: NDArray[np.float64], dt: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The velocities ``v_i^0 = d_i / delta`` [m/s] ``(N, 2)`` of waypoints ``(N+1, 2)`` and
    their squared speeds ``(N,)``, in the stage data's layout."""
    v = np.diff(wp, axis=0) / dt
    return v, np.einsum("ij,ij->i", v, v)


def subnodes_for(
    constraint: Constraint,
    step_m: float,
    bulge: Callable[[float], float] | None = None,
    most: int = MAX_SUBNODES,
) -> int:
    """Points per segment for ``constraint``: 1 unless it keeps points out with a margin
    (``margin_for(spacing)``), then the fewest with a margin of at most
    :data:`SUBNODE_MARGIN_M`, at most ``most``.

    ``bulge(spacing)`` [m], when given, is added to the margin: how far a curved flight
    between two points ``spacing`` apart may stray from their chord (the OCP's).
    """
    margin_for = getattr(constraint, "margin_for", None)
    if margin_for is None:
        return 1
    for s in range(1, most + 1):
        spacing = step_m / s
        margin = margin_for(spacing) if bulge is None else margin_for(spacing) + bulge(spacing)
        if margin <= SUBNODE_MARGIN_M:
            return s
    return most


@dataclass(frozen=True, eq=False)
class SideRows:
    """The side constraints' rows of one transcription, scaled.

    Attributes
    ----------
    g : MX (n, 1)
    lb, ub : (n,)
        Their bounds, tightened (module docstring).
    blocks : tuple of (str, int)
        Each block's description and its number of rows, in order.
    stagewise : bool
        Whether every row reads one segment's points only (no capacity, length or energy):
        what a stage-structured solver can take.
    owners : tuple of int
        Per block, the index of its constraint in ``constraints``.
    scales : tuple of float
        Per block, what its rows were divided by (a value in the constraint's units is
        ``scale`` times the row's).
    """

    g: Any
    lb: NDArray[np.float64]
    ub: NDArray[np.float64]
    blocks: tuple[tuple[str, int], ...]
    stagewise: bool
    owners: tuple[int, ...] = ()
    scales: tuple[float, ...] = ()

    @property
    def n(self) -> int:
        return int(self.lb.shape[0])

    @property
    def slices(self) -> list[slice]:
        """Per block, its rows in ``g``."""
        ends = np.cumsum([0, *(k for _, k in self.blocks)]).tolist()
        return [slice(a, b) for a, b in itertools.pairwise(ends)]


def side_rows(
    ctx: WaypointContext,
    constraints: Sequence[Constraint],
    x: Any,
    p: Sequence[Any],
    x_line: NDArray[np.float64],
    margin: float,
) -> SideRows:
    """Every constraint's smooth rows, each block scaled, bounds tightened by ``margin``.

    Parameters
    ----------
    ctx
        The transcription's context.
    constraints
        The problem's side constraints.
    x, p, x_line
        The programme's variables, its other symbols (parameters, a capacities' stand-in),
        and the variables' value on the straight line, where the blocks that read no other
        symbol are measured.
    margin
        How far inside its bounds a scaled row is held.
    """

    def context_of(c: Constraint) -> WaypointContext:
        sub = ctx.at(subnodes_for(c, ctx.step_m))
        subs.append(sub)
        return sub

    subs: list[WaypointContext] = []
    rows = scaled_rows(constraints, context_of, x, p, x_line, margin)
    ctx.coupling = ctx.coupling or any(sub.coupling for sub in subs)
    return dataclasses.replace(rows, stagewise=not ctx.coupling)


def scaled_rows(
    constraints: Sequence[Constraint],
    context_of: Callable[[Constraint], Any],
    x: Any,
    p: Sequence[Any],
    x_ref: NDArray[np.float64],
    margin: float,
) -> SideRows:
    """The rows of every constraint's smooth form, written with the primitives of
    ``context_of(constraint)`` (a :class:`~trajopt.problem.constraints.base.SmoothContext`),
    each block divided by its magnitude (:func:`_magnitude`, measured at ``x_ref``) and its
    bounds tightened by ``margin``; ``stagewise`` is left False (the caller's to say).

    Raises
    ------
    TrajoptError
        For a constraint with no smooth form.
    """
    gs, lbs, ubs, blocks, owners, scales = [], [], [], [], [], []
    for i, c in enumerate(constraints):
        ctx = context_of(c)
        rows = c.smooth_form(ctx)
        symbols = (*p, *(sym for sym, _ in getattr(ctx, "stage_data", ())))
        if rows is None:
            raise TrajoptError(f"the constraint {c.label()} has no smooth form for the NLP")
        for row in rows:
            g = ca.vec(ca.MX(row.g))
            k = int(g.numel())
            lb = np.broadcast_to(np.asarray(row.lb, dtype=float), (k,)).copy()
            ub = np.broadcast_to(np.asarray(row.ub, dtype=float), (k,)).copy()
            scale = _magnitude(g, lb, ub, x, symbols, x_ref)
            inv = 1.0 / scale
            gs.append(g * inv)
            lbs.append(np.where(np.isfinite(lb), lb * inv + margin, -np.inf))
            ubs.append(np.where(np.isfinite(ub), ub * inv - margin, np.inf))
            blocks.append((row.what, k))
            owners.append(i)
            scales.append(scale)
    return SideRows(
        g=ca.vertcat(*gs) if gs else ca.MX(0, 1),
        lb=np.concatenate(lbs) if lbs else np.zeros(0),
        ub=np.concatenate(ubs) if ubs else np.zeros(0),
        blocks=tuple(blocks),
        stagewise=False,
        owners=tuple(owners),
        scales=tuple(scales),
    )


def _magnitude(
    g: Any,
    lb: NDArray[np.float64],
    ub: NDArray[np.float64],
    x: Any,
    p: Sequence[Any],
    x_line: NDArray[np.float64],
) -> float:
    """A block's scale: the largest of 1, its finite bounds and, when it reads no symbol
    of ``p``, its largest value on the straight line."""
    bounds = np.concatenate([lb[np.isfinite(lb)], ub[np.isfinite(ub)]])
    scale = max(1.0, float(np.max(np.abs(bounds), initial=0.0)))
    if not any(ca.depends_on(g, v) for v in p):
        value = np.asarray(ca.Function("row", [x], [g])(x_line), dtype=float)
        if np.all(np.isfinite(value)):
            scale = max(scale, float(np.max(np.abs(value), initial=0.0)))
    return scale if math.isfinite(scale) else 1.0
