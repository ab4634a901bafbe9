r"""What the OCP transcriptions of problem (3) share: scaling, the limit rows, the objective
quadrature and the programme object (``pack``, ``unpack``, ``bounds``, ``params``).

Variables are scaled (positions in km, speeds in ``V_max``, controls in ``a_max`` or
``omega_max``, headings in rad), defects are divided by the change a state can make in one
interval (``h`` times its largest rate), and the objective is
``-(1 / (delta K)) sum_j w_j C~(r_j)``: the transcription's quadrature of
``(1 / delta) int_0^T C~(r(t)) dt`` per UE. See ``docs/ocp.md``.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import TrajoptError
from trajopt.model.scenario import Scenario
from trajopt.motion.ocp_trajectory import OCPTrajectory
from trajopt.motion.vehicles import Limits, Vehicle

__all__ = [
    "KM",
    "PARAM_NAMES",
    "OCPProgramme",
    "Scaling",
    "check_grid",
    "control_step",
    "effort",
    "line_point",
    "objective",
    "plus",
    "stage_weights",
    "weights_offset",
]

KM = 1000.0
#: Parameter vector layout: these, then the ``(3, n)`` caps of every interval (column-major:
#: the fractions of the speed, acceleration and turn-rate limits imposed on it), then, for
#: ``p5``, the ``(n_q, K)`` rank weights (row-major).
PARAM_NAMES: tuple[str, ...] = ("beta", "tau", "theta")
#: Map mode of the per-interval SX functions.
MAP_MODE = "serial"
#: Weights ``w_i`` of a small effort term ``sum_i w_i mean_j (u_ij / u_i,max)^2`` added to
#: the NLP's objective (not to the surrogate it reports), per vehicle and control. The
#: unicycle's turn-rate control moves a heading that nothing sees while it hovers: a flat
#: direction along which IPOPT took long steps and stopped at its acceptable level on 2
#: of 6 networks; 1e-4 pins it, at most 1e-4 against an objective of about -30 in these
#: units. The double integrator has no such direction.
EFFORT_WEIGHTS: dict[str, tuple[float, ...]] = {
    "double-integrator": (0.0, 0.0),
    "unicycle": (0.0, 1e-4),
}


def _divides(T: float, h: float) -> int | None:
    """``T / h`` if ``h`` is a positive number dividing ``T`` (to a relative 1e-9), else None;
    :class:`TrajoptError` if ``h`` is not a positive number."""
    if (
        isinstance(h, bool)
        or not isinstance(h, int | float | np.number)
        or not (math.isfinite(h) and h > 0)
    ):
        raise TrajoptError(f"h must be a positive number of seconds; got {h!r}")
    n = round(T / h)
    return n if n >= 1 and abs(n * h - T) <= 1e-9 * max(1.0, T) else None


def control_step(T: float, h: float) -> float:
    """The control step of a flight of ``T`` seconds asked to be ``h``: ``h`` itself when it
    divides ``T``, else ``T / ceil(T / h)``, the longest step no longer than ``h`` that does
    (the rule of the time step, :meth:`~trajopt.model.scenario.Scenario.steps`)."""
    if _divides(T, h) is not None:
        return float(h)
    return T / math.ceil(T / h)


def check_grid(T: float, h: float) -> int:
    """``n = T / h`` intervals, or :class:`TrajoptError` unless ``T`` is a multiple of ``h``."""
    n = _divides(T, h)
    if n is None:
        raise TrajoptError(
            f"T = {T:g} s must be a whole multiple of the control step h = {h:g} s "
            f"(T / h = {T / h:.6g}); choose h dividing T, e.g. 1, 2 or 4 s"
        )
    return n


@dataclass(frozen=True)
class Scaling:
    """Scales of one vehicle and scenario: ``x = Sx x^``, ``u = Su u^`` (SI units)."""

    sx: NDArray[np.float64]
    su: NDArray[np.float64]
    rates: NDArray[np.float64]
    limits: Limits

    @classmethod
    def of(cls, veh: Vehicle, sc: Scenario) -> Scaling:
        lim = Limits.of(sc)
        v, a, w = lim.v_max, lim.a_max, lim.omega_max
        if veh.name == "double-integrator":
            sx, su = [KM, KM, v, v], [a, a]
            rates = [v / KM, v / KM, a / v, a / v]
        else:
            sx, su = [KM, KM, v, 1.0], [a, w]
            rates = [v / KM, v / KM, a / v, w]
        return cls(np.array(sx), np.array(su), np.array(rates), lim)

    def x(self, xs: Any) -> list[Any]:
        """SI components of a scaled state (SX or NumPy)."""
        return [xs[i] * float(self.sx[i]) for i in range(len(self.sx))]

    def u(self, us: Any) -> list[Any]:
        """SI components of a scaled control."""
        return [us[i] * float(self.su[i]) for i in range(len(self.su))]


def effort(veh: Vehicle, controls: Any) -> Any:
    """The effort term (MX scalar) of scaled controls ``(n_u, m)``, or None if it is 0."""
    w = EFFORT_WEIGHTS[veh.name]
    m = int(controls.size2())
    terms = [wi * ca.sumsqr(controls[i, :]) / m for i, wi in enumerate(w) if wi]
    return ca.sum1(ca.vertcat(*terms)) if terms else None


def plus(a: Any, b: Any) -> Any:
    """``a + b`` of two optional MX terms (None: no term)."""
    if a is None or b is None:
        return b if a is None else a
    return a + b


def weights_offset(n: int) -> int:
    """Where the per-point weights start in ``p``: after the names and the caps."""
    return len(PARAM_NAMES) + 3 * n


def stage_weights(p: Any, n: int, n_q: int, n_w: int) -> Any:
    """The per-point weights ``(n_w, n_q)`` MX of ``p`` (``p5``'s frozen ranks, weighted
    PF's own), column ``j`` the weights of point ``j``."""
    head = weights_offset(n)
    return ca.reshape(p[head : head + n_q * n_w], n_w, n_q) if n_w else ca.MX(0, n_q)


def line_point(
    sc: Scenario, veh: Vehicle, scaling: Scaling, T: float, n: int, n_x: int,
    ix_state: NDArray[np.intp],
) -> NDArray[np.float64]:  # fmt: skip
    """The scaled variables ``(n_x,)`` of the straight line from the start to the
    destination flown at constant speed (controls and auxiliaries 0): where the side rows
    are measured for their scale."""
    start, end = np.asarray(sc.start, float), np.asarray(sc.destination, float)
    t = np.linspace(0.0, 1.0, n + 1)[:, None]
    states = veh.state_from(start + t * (end - start), np.tile((end - start) / T, (n + 1, 1)))
    x = np.zeros(n_x)
    x[ix_state] = states / scaling.sx
    return x


def objective(
    sc: Scenario, surrogate: Any, z: Any, weights_s: NDArray[np.float64], p: Any, n: int
) -> Any:
    """``-(1 / (delta K)) sum_j w_j C~(r_j, t_j)`` (MX) from the mapped stage value.

    ``surrogate`` is a name of :data:`~trajopt.formulations.surrogates.SURROGATES` or a
    :class:`~trajopt.formulations.surrogates.Surrogate`, ``z`` ``(2 + n_aux, n_q)`` MX (km,
    bps/Hz), ``weights_s`` the quadrature weights [s], ``n`` the number of intervals.
    """
    from trajopt.formulations.surrogates import stage_functions

    fns = stage_functions(sc, surrogate)
    n_q = int(z.size2())
    beta, tau, theta = p[0], p[1], p[2]
    a = stage_weights(p, n, n_q, fns.n_weights)
    vals = fns.value.map(n_q, MAP_MODE)(z[:2, :], z[2:, :], beta, tau, theta, a)
    w = ca.DM(np.asarray(weights_s, float)).T / (sc.delta * sc.n_ue)
    return -ca.sum2(vals * w)


@dataclass(frozen=True, eq=False)
class PlainProgramme:
    """A programme of the plain symbolic NLP (no derivatives given)."""

    nlp_cached: dict[str, Any]
    equality: tuple[bool, ...]
    lock: threading.Lock
    derivatives: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class OCPProgramme:
    """One transcribed OCP (a *programme* for :func:`trajopt.solvers.nlpsol.solve_nlp`).

    Attributes
    ----------
    nlp, nlp_cached : dict
        CasADi ``{"x", "p", "f", "g"}`` (MX; the same dict twice).
    derivatives : dict
        Empty: CasADi differentiates the mapped SX functions.
    equality : tuple of bool
        Per row of ``g``: a dynamics defect (``= 0``) or a limit (``<= 0``).
    ix_state, ix_control, ix_mid, ix_aux : int arrays
        Where each node state ``(n+1, n_x)``, control, midpoint control and quadrature
        auxiliary ``(n_q, n_aux)`` sit in ``x``.
    quad_times, quad_weights : (n_q,) [s]
        Quadrature points and weights of ``int_0^T``.
    side : SideRows or None
        The side constraints' rows, the last ``side.n`` of ``g``
        (:func:`~trajopt.formulations.ocp.side.ocp_side_rows`).
    constraints : tuple of Constraint
        The side constraints those rows hold.
    ranked : bool
        Whether the per-point weights are a percentile's frozen ranks (``p5``), set per
        stage; else, for a weighted surrogate (weighted PF), the objective's own.
    penalised : bool
        Whether the objective has an energy penalty ``- lambda E`` (``E`` by the exact
        check's quadrature of the flight), ``lambda`` the last entry of ``p``.
    flight : Flight or None
        ``flight(k, s) -> (positions (2, M) [m], velocities (2, M) [m/s])``, MX of ``x``:
        the flight the result returns at the fractions ``s`` of the intervals ``k``
        (:data:`~trajopt.formulations.ocp.side.Flight`; what a fleet's separation rows read).
    """

    scenario: Scenario
    vehicle: Vehicle
    kind: str
    objective_name: str
    T: float
    h: float
    n: int
    substeps: int
    end_at_rest: bool
    scaling: Scaling
    nlp: dict[str, Any]
    equality: tuple[bool, ...]
    ix_state: NDArray[np.intp]
    ix_control: NDArray[np.intp]
    ix_mid: NDArray[np.intp] | None
    ix_aux: NDArray[np.intp]
    quad_times: NDArray[np.float64]
    quad_weights: NDArray[np.float64]
    n_aux: int
    n_weights: int
    quad_positions: ca.Function
    defects: ca.Function
    f_fun: ca.Function
    derivatives: dict[str, Any] = field(default_factory=dict)
    ix_unused: NDArray[np.intp] = field(default_factory=lambda: np.zeros(0, np.intp))
    cached_nlp: dict[str, Any] | None = None
    callbacks: tuple[Any, ...] = ()
    side: Any = None
    constraints: tuple[Any, ...] = ()
    ranked: bool = False
    penalised: bool = False
    flight: Any = None
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    @property
    def nlp_cached(self) -> dict[str, Any]:
        """The NLP the solvers are built on: ``f`` read from the shared evaluation that also
        gives ``derivatives`` (:mod:`trajopt.formulations.ocp.cached`)."""
        return self.nlp if self.cached_nlp is None else self.cached_nlp

    @property
    def codegen(self) -> str:
        """How the stage Hessian runs: ``"off"`` (CasADi's virtual machine), ``"compiled"``
        or ``"cached"`` (compiled code per shape), or why compiling failed."""
        return str(getattr(self.callbacks[0], "codegen", "off")) if self.callbacks else "off"

    @cached_property
    def plain(self) -> PlainProgramme:
        """The same programme with CasADi's own derivatives (what fatrop's structure
        detection reads: a sum of stage terms, not a callback)."""
        return PlainProgramme(self.nlp, self.equality, self.lock)

    @property
    def _p0(self) -> NDArray[np.float64]:
        return np.zeros(int(self.nlp["p"].numel()))

    @property
    def n_x(self) -> int:
        return int(self.nlp["x"].numel())

    @property
    def n_g(self) -> int:
        return int(self.nlp["g"].numel())

    @property
    def n_q(self) -> int:
        return int(self.quad_times.size)

    @property
    def rest_columns(self) -> NDArray[np.intp]:
        """The state columns that are zero at rest (``end_at_rest``)."""
        return np.flatnonzero(self.vehicle.rest_state_mask())

    @property
    def n_side(self) -> int:
        """Rows of the side constraints (the last of ``g``)."""
        return 0 if self.side is None else self.side.n

    # ------------------------------------------------------------------ packing
    def pack(
        self,
        states: ArrayLike,
        controls: ArrayLike,
        mid_controls: ArrayLike | None = None,
        aux: ArrayLike | None = None,
    ) -> NDArray[np.float64]:
        """``x`` from SI node states, controls (and midpoint controls, auxiliaries)."""
        x = np.zeros(self.n_x)
        sx, su = self.scaling.sx, self.scaling.su
        st = np.asarray(states, float)
        if st.shape != self.ix_state.shape or not np.all(np.isfinite(st)):
            raise TrajoptError(f"start states must be finite with shape {self.ix_state.shape}")
        x[self.ix_state] = st / sx
        x[self.ix_control] = np.asarray(controls, float).reshape(self.ix_control.shape) / su
        if self.ix_mid is not None:
            mid = np.zeros(self.ix_mid.shape) if mid_controls is None else mid_controls
            x[self.ix_mid] = np.asarray(mid, float).reshape(self.ix_mid.shape) / su
        if self.n_aux and aux is not None:
            x[self.ix_aux] = np.asarray(aux, float).reshape(self.ix_aux.shape)
        return x

    def trajectory(self, x: ArrayLike) -> OCPTrajectory:
        """The :class:`~trajopt.motion.ocp_trajectory.OCPTrajectory` of a solution ``x``."""
        xv = np.asarray(x, float).ravel()
        sx, su = self.scaling.sx, self.scaling.su
        mid = None if self.ix_mid is None else xv[self.ix_mid] * su
        states = xv[self.ix_state] * sx
        # The ends are fixed bounds: snap them to the mission's points (km -> m rounding).
        states[0, :2], states[-1, :2] = self.scenario.start, self.scenario.destination
        return OCPTrajectory(
            self.vehicle.name, self.kind, self.T, self.h, self.scenario.delta,
            states, xv[self.ix_control] * su, mid, self.substeps,
        )  # fmt: skip

    def positions(self, x: ArrayLike) -> NDArray[np.float64]:
        """Quadrature-point positions ``(n_q, 2)`` [m] of ``x``."""
        return np.asarray(self.quad_positions(np.asarray(x, float), self._p0)).T * KM

    # ------------------------------------------------------------------ bounds, params
    def bounds(
        self,
        caps: ArrayLike = (1.0, 1.0, 1.0),
        square_margin_m: float = 0.0,
        center_m: ArrayLike | None = None,
        radius_m: float | None = None,
        fix_aux: bool = False,
        side_shift: ArrayLike | None = None,
    ) -> dict[str, NDArray[np.float64]]:
        """``lbx, ubx, lbg, ubg``: square, endpoints, box limits, ``g`` rows.

        ``caps`` scale the speed, acceleration and turn limits (the unicycle's are bounds);
        ``square_margin_m`` shrinks the flight square; ``center_m`` ``(n+1, 2)`` and
        ``radius_m`` add a trust region around node positions; ``side_shift`` ``(n_side,)``
        moves the side rows' bounds inwards (scaled units, lower bounds up and upper
        bounds down).
        """
        sc, veh = self.scenario, self.vehicle
        cap = self.interval_caps(caps)
        # A node takes the tighter caps of the intervals on either side.
        node = np.minimum(np.hstack([cap[:, :1], cap]), np.hstack([cap, cap[:, -1:]]))
        lbx = np.full(self.n_x, -np.inf)
        ubx = np.full(self.n_x, np.inf)
        lo = (sc.flight_square[0] + square_margin_m) / KM
        hi = (sc.flight_square[1] - square_margin_m) / KM
        ip = self.ix_state[:, :2]
        lbx[ip], ubx[ip] = lo, hi
        if center_m is not None and radius_m is not None:
            c = np.asarray(center_m, float) / KM
            lbx[ip] = np.maximum(lbx[ip], c - radius_m / KM)
            ubx[ip] = np.minimum(ubx[ip], c + radius_m / KM)
        for row, point in ((0, sc.start), (-1, sc.destination)):
            lbx[ip[row]] = ubx[ip[row]] = np.asarray(point, float) / KM
        iv = self.ix_state[:, 2:]
        iu = self.ix_control
        if veh.name == "double-integrator":
            lbx[iv], ubx[iv] = -node[0][:, None], node[0][:, None]
            ucap = [1, 1]  # the control's norm is a row; its box is implied
        else:
            lbx[iv[:, 0]], ubx[iv[:, 0]] = 0.0, node[0]
            ucap = [1, 2]
        per_u = node if iu.shape[0] == self.n + 1 else cap  # node or interval controls
        for j, c in enumerate(ucap):
            lbx[iu[:, j]], ubx[iu[:, j]] = -per_u[c], per_u[c]
            if self.ix_mid is not None:
                lbx[self.ix_mid[:, j]], ubx[self.ix_mid[:, j]] = -cap[c], cap[c]
        if self.end_at_rest:
            rest = self.rest_columns
            for row in (0, -1):
                lbx[self.ix_state[row, rest]] = ubx[self.ix_state[row, rest]] = 0.0
        if fix_aux and self.n_aux:
            lbx[self.ix_aux] = ubx[self.ix_aux] = 0.0
        lbx[self.ix_unused] = ubx[self.ix_unused] = 0.0  # variables no term reads
        eq = np.asarray(self.equality, dtype=bool)
        lbg, ubg = np.where(eq, 0.0, -np.inf), np.zeros(eq.size)
        if self.n_side:
            shift = 0.0 if side_shift is None else np.asarray(side_shift, float)
            lbg[-self.n_side :] = self.side.lb + shift
            ubg[-self.n_side :] = self.side.ub - shift
        return {"lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg}

    def interval_caps(self, caps: ArrayLike) -> NDArray[np.float64]:
        """``caps`` ``(3,)`` or ``(3, n)`` as ``(3, n)``: one column per interval."""
        c = np.asarray(caps, float)
        return np.broadcast_to(c.reshape(3, -1), (3, self.n)).astype(float)

    def params(
        self,
        beta: float,
        tau: float,
        theta: float = 1.0,
        caps: ArrayLike = (1.0, 1.0, 1.0),
        weights: ArrayLike | None = None,
        energy_weight: float = 0.0,
    ) -> NDArray[np.float64]:
        """``p`` of one stage: :data:`PARAM_NAMES`, the ``(3, n)`` caps (or ``(3,)`` for
        every interval), the ``(n_q, K)`` weights (or ``(K,)`` for every point), then an
        energy penalty's ``lambda`` [1/J]."""
        cap = self.interval_caps(caps)
        head = np.concatenate([[beta, tau, theta], cap.ravel(order="F")])
        a = np.zeros((self.n_q, self.n_weights))
        if weights is not None and self.n_weights:
            w = np.asarray(weights, float)
            a[:] = w if w.ndim == 1 else w.reshape(self.n_q, self.n_weights)
        tail = [float(energy_weight)] if self.penalised else []
        return np.concatenate([head, a.ravel(), tail])

    def max_defect(self, x: ArrayLike) -> float:
        """Largest dynamics defect, in scaled state units (km, ``V_max``, rad)."""
        d = np.asarray(self.defects(np.asarray(x, float), self._p0)).ravel()
        return float(np.max(np.abs(d), initial=0.0))

    def surrogate_value(self, x: ArrayLike, p: ArrayLike) -> float:
        """``(1 / delta) int C~ dt`` by the quadrature (units of the objective)."""
        return -float(self.f_fun(np.asarray(x, float), np.asarray(p, float))) * self.scenario.n_ue


def index_block(start: int, rows: int, cols: int) -> NDArray[np.intp]:
    """Indices ``(rows, cols)`` of a row-major block starting at ``start`` (helper)."""
    return start + np.arange(rows * cols).reshape(rows, cols)
