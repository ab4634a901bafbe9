r"""Side constraints on an OCP's flight: the transcription's
:class:`~trajopt.problem.constraints.base.SmoothContext` (:class:`OCPContext`) and the rows
it gives (:func:`ocp_side_rows`). The derivation of the margins is in ``docs/ocp.md``,
*Side constraints*.

Every primitive reads the flight the result returns
(:class:`~trajopt.motion.ocp_trajectory.OCPTrajectory`), written in the programme's
variables by its transcription as ``flight(k, s)``: the position and velocity at the
fraction ``s`` of interval ``k`` (the interpolant's own formulas; for the unicycle under
multiple shooting the velocity exactly, the position by the NLP's RK4 from the node, within
:data:`POSITION_SLACK_M` of the flight):

* ``points``: the flight every ``dt = h / S`` seconds, its fixed ends left out, ``S`` per
  constraint (:func:`~trajopt.formulations.smooth_side.subnodes_for`: the fewest whose
  margin is at most :data:`~trajopt.formulations.smooth_side.SUBNODE_MARGIN_M`). Between
  two consecutive points the chord is at most ``l = V dt`` long (``V`` the speed limit as
  the verdict holds it) and the flight strays from the chord by at most
  ``A dt^2 / 8`` (``A`` the largest ``|r''|`` the limits allow: :func:`accel_bound`), so a
  keep-out whose chord margin is ``margin_for(l)`` is never entered when both points keep
  ``margin_for(l) + A dt^2 / 8 + slack``: the constraint is handed, as its
  ``point_spacing``, the chord whose own margin is that (:func:`covering_spacing`);
* ``path_length()`` and ``energy(P)``: the Gauss-Legendre rule of the exact check
  (:func:`trajopt.motion.integrals.quadrature_rule`) on the flight's velocity, of
  ``sqrt(|v|^2 + eps^2)`` (:data:`PATH_EPS_MS`) and of ``P(|v|^2)`` with its square roots
  guarded (:data:`~trajopt.formulations.smooth_side.GUARDED`): each at least what the
  check computes, so a row within its budget keeps it as flown;
* ``capacity(ues)``: ``(1 / N) sum_{i<N} R~_k(r(t_i))``, the soft rates
  (:func:`~trajopt.formulations.surrogates.soft_rate_functions`, at the stage's ``beta``,
  ``p[0]``) at the waypoints ``t_i = i delta``: the discrete capacity the verdict reads,
  smoothed (checked on the exact rates after every solve).

The rows are scaled and held inside their bounds as the waypoint NLP's are
(:func:`~trajopt.formulations.smooth_side.scaled_rows`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from trajopt.formulations.smooth_side import GUARDED, SideRows, scaled_rows, subnodes_for
from trajopt.formulations.surrogates import SmoothObjective, soft_rate_functions
from trajopt.formulations.waypoints import G_MARGIN
from trajopt.model.scenario import Scenario
from trajopt.motion.integrals import quadrature_rule
from trajopt.motion.kinematics import LIMITS_RTOL
from trajopt.motion.vehicles import Limits, Vehicle
from trajopt.problem.constraints.base import Constraint

__all__ = [
    "PATH_EPS_MS",
    "POINT_DT_MIN",
    "POSITION_SLACK_M",
    "Flight",
    "OCPContext",
    "accel_bound",
    "covering_spacing",
    "ocp_side_rows",
    "side_and_penalty",
]

#: ``eps`` [m/s] of the path length ``int sqrt(|v|^2 + eps^2) dt``: at most ``eps T`` long
#: (24 m over 240 s spent hovering), far less where the UAV moves (``eps^2 / 2 |v|``).
PATH_EPS_MS = 0.1
#: The shortest time [s] between two points of a keep-out: a polygon's margin is half the
#: chord, 4.4 m here at 17.7 m/s. On the paper network at 0.25 s (the waypoint NLP's
#: density) a polygon's last stage ran to its 500-iteration cap (the points' rows, nearly
#: parallel where the flight follows a face, crowd each other); at 0.5 s it took 185.
POINT_DT_MIN = 0.5
#: How far [m] the points may lie from the flight, per (vehicle, transcription): the
#: interpolant's own formulas (rounding), or, for the unicycle under multiple shooting, the
#: NLP's RK4 from each node against the exact flight from the start (1.3e-5 m measured on
#: the paper's and a small network's flights).
POSITION_SLACK_M: dict[tuple[str, str], float] = {("unicycle", "multiple-shooting"): 1e-3}
#: The slack of every other pair [m].
_ROUNDING_M = 1e-6

#: ``flight(k, s) -> (positions (2, M) [m], velocities (2, M) [m/s])`` MX, at the fractions
#: ``s (M,)`` of the intervals ``k (M,)``.
Flight = Callable[[Sequence[int], Sequence[float]], tuple[Any, Any]]


def accel_bound(veh: Vehicle, limits: Limits) -> float:
    """The largest ``|r''|`` [m/s^2] the vehicle's limits allow: ``a_max`` for the double
    integrator; ``sqrt(a_max^2 + (V_max omega_max)^2)`` for the unicycle (tangential and
    normal parts)."""
    if not veh.tangential_accel:
        return limits.a_max
    return math.hypot(limits.a_max, limits.v_max * limits.omega_max)


def covering_spacing(constraint: Constraint, margin: float) -> float:
    """The chord length ``l`` [m] whose ``constraint.margin_for(l)`` is ``margin`` (to 1e-12
    relative, from above): the keep-outs' margins grow with the chord."""
    margin_for = constraint.margin_for  # type: ignore[attr-defined]
    lo, hi = 0.0, max(2.0 * margin, 1e-9)
    while margin_for(hi) < margin:
        lo, hi = hi, 2.0 * hi
    while hi - lo > 1e-12 * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if margin_for(mid) >= margin else (mid, hi)
    return hi


def _grid(times: NDArray[np.float64], h: float, n: int) -> tuple[list[int], list[float]]:
    """Interval and fraction ``(k, s)`` of each time (the end in the last interval)."""
    k = np.minimum(np.floor(times / h + 1e-9).astype(int), n - 1)
    return k.tolist(), np.clip(times / h - k, 0.0, 1.0).tolist()


class OCPContext:
    """The :class:`~trajopt.problem.constraints.base.SmoothContext` of an OCP transcription
    (module docstring).

    Parameters
    ----------
    sc : Scenario
    veh : Vehicle
    kind : str
        The transcription.
    T, h : float [s]
    n : int
        Intervals.
    flight : Flight
    beta : MX
        The stage's sharpness (the soft rates').
    subnodes : int
        ``S``, points per interval.
    """

    xp = ca

    def __init__(
        self, sc: Scenario, veh: Vehicle, kind: str, T: float, h: float, n: int,
        flight: Flight, beta: Any, subnodes: int = 1,
    ) -> None:  # fmt: skip
        self.sc, self.veh, self.kind, self.T, self.h, self.n = sc, veh, kind, T, h, n
        self.flight, self.beta, self.subnodes = flight, beta, int(subnodes)
        self.n_ue = sc.n_ue
        limits = Limits.of(sc)
        self.speed = limits.v_max * (1.0 + LIMITS_RTOL)
        self.accel = accel_bound(veh, limits)
        self.slack = POSITION_SLACK_M.get((veh.name, kind), _ROUNDING_M)
        self._memo: dict[str, Any] = {}  # shared by the copies of :meth:`at`

    def at(self, subnodes: int) -> OCPContext:
        """This context with ``subnodes`` points per interval (the memo shared)."""
        other = OCPContext(self.sc, self.veh, self.kind, self.T, self.h, self.n, self.flight,
                           self.beta, subnodes)  # fmt: skip
        other._memo = self._memo
        return other

    # ------------------------------------------------------------------ keep-outs
    def bulge(self, spacing: float) -> float:
        """How far [m] the flight may stray from the chord between two points whose times
        are ``spacing / V`` apart: ``A dt^2 / 8`` and the points' slack."""
        dt = spacing / self.speed
        return self.accel * dt**2 / 8.0 + self.slack

    def subnodes_for(self, constraint: Constraint) -> int:
        """Points per interval for ``constraint``: the fewest whose margin is at most the
        target's, at most one every :data:`POINT_DT_MIN`."""
        most = max(1, math.ceil(self.h / POINT_DT_MIN - 1e-9))
        return subnodes_for(constraint, self.speed * self.h, self.bulge, most)

    @property
    def chord(self) -> float:
        """The longest chord [m] between two consecutive points: ``V h / S``."""
        return self.speed * self.h / self.subnodes

    @property
    def points(self) -> Any:
        """``(P, 2)`` [m]: the flight every ``h / S`` seconds, the ends left out."""
        key = f"points_{self.subnodes}"
        if key not in self._memo:
            s = self.subnodes
            times = np.arange(1, self.n * s) * (self.h / s)
            pos, _ = self.flight(*_grid(times, self.h, self.n))
            self._memo[key] = pos.T
        return self._memo[key]

    def point_spacing_for(self, constraint: Constraint) -> float:
        """The chord [m] whose keep-out margin covers the flight between two points: the
        margin of the real chord plus :meth:`bulge`."""
        margin_for = getattr(constraint, "margin_for", None)
        if margin_for is None:
            return self.chord
        return covering_spacing(constraint, margin_for(self.chord) + self.bulge(self.chord))

    # ------------------------------------------------------------------ integrals
    def _velocities(self) -> tuple[Any, Any]:
        """``|v|^2`` ``(1, Q)`` [m^2/s^2] at the exact check's quadrature nodes, and their
        weights ``(Q, 1)`` [s]."""
        if "speed_sq" not in self._memo:
            t, w = quadrature_rule(self.T, self.sc.steps(self.T))
            _, vel = self.flight(*_grid(t.ravel(), self.h, self.n))
            self._memo["speed_sq"] = (ca.sum1(vel**2), ca.DM(w.ravel()))
        return self._memo["speed_sq"]

    def path_length(self) -> Any:
        """``int sqrt(|v|^2 + eps^2) dt`` [m] by the check's rule: at least its length."""
        v2, w = self._velocities()
        return ca.mtimes(ca.sqrt(v2 + PATH_EPS_MS**2), w)

    def energy(self, power_of_sq: Callable[[Any, Any], Any]) -> Any:
        """``int P(|v|^2) dt`` [J] by the check's rule, the square roots guarded."""
        v2, w = self._velocities()
        return ca.mtimes(power_of_sq(v2, GUARDED), w)

    # ------------------------------------------------------------------ capacities
    def capacity(self, ues: NDArray[np.intp]) -> Any:
        """``(1/N) sum_{i<N} R~_k(r(t_i))`` of the UEs ``ues`` [bps/Hz], ``(L, 1)``."""
        if "capacities" not in self._memo:
            n_steps = self.sc.steps(self.T)
            times = np.arange(n_steps) * (self.T / n_steps)
            pos, _ = self.flight(*_grid(times, self.h, self.n))
            rates = soft_rate_functions(self.sc).value.map(n_steps, "serial")
            self._memo["capacities"] = ca.sum2(rates(pos / 1000.0, self.beta)) / n_steps
        return self._memo["capacities"][[int(k) for k in np.asarray(ues).ravel()]]


class _Handed:
    """An :class:`OCPContext` with the ``point_spacing`` one constraint is handed."""

    def __init__(self, ctx: OCPContext, constraint: Constraint) -> None:
        self._ctx = ctx
        self.point_spacing = ctx.point_spacing_for(constraint)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._ctx, name)


def ocp_side_rows(
    ctx: OCPContext,
    constraints: Sequence[Constraint],
    x: Any,
    p: Any,
    x_ref: NDArray[np.float64],
) -> SideRows:
    """The rows of ``constraints`` (MX of ``x`` and ``p``), scaled, each on the points it
    needs (:meth:`OCPContext.subnodes_for`), bounds held ``G_MARGIN`` inside."""

    def context_of(c: Constraint) -> _Handed:
        return _Handed(ctx.at(ctx.subnodes_for(c)), c)

    return scaled_rows(constraints, context_of, x, (p,), x_ref, G_MARGIN)


def side_and_penalty(
    sc: Scenario, veh: Vehicle, kind: str, T: float, h: float, n: int, flight: Flight,
    smooth: SmoothObjective, constraints: Sequence[Constraint], x: Any, p: Any,
    x_ref: NDArray[np.float64],
) -> tuple[SideRows | None, Any]:  # fmt: skip
    """What a programme adds for its problem: the side constraints' rows (None: none) and,
    for an energy-penalised objective, the term ``lambda E / K`` of its objective (MX, with
    ``lambda = p[-1]``; None: no penalty), ``E`` by the exact check's quadrature."""
    ctx = OCPContext(sc, veh, kind, T, h, n, flight, p[0])
    side = ocp_side_rows(ctx, constraints, x, p, x_ref) if constraints else None
    penalty = None
    if smooth.energy_model is not None:  # the objective is minus the surrogate, per UE
        penalty = p[-1] * ctx.energy(smooth.energy_model.power_of_sq) / sc.n_ue
    return side, penalty
