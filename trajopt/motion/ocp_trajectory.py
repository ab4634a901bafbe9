r"""The trajectory an OCP transcription flies between its nodes, and the formulas it is made of.

One class, :class:`OCPTrajectory` (the :class:`~trajopt.motion.trajectory.Trajectory` protocol plus
``velocity``, ``acceleration``, ``sample_state``, ``sample_control``), and the per-interval
formulas it shares with the CasADi transcriptions (:mod:`trajopt.formulations.ocp`): the
same expressions, on NumPy arrays here and on CasADi SX there, so that what the NLP
integrates and constrains is what the trajectory samples. With ``s = (t - t_k) / h``:

* ``trapezoidal``: double integrator: the exact flight under the piecewise-constant
  acceleration ``(a_k + a_{k+1}) / 2`` (quadratic position, linear velocity);
  unicycle: quadratic position whose velocity is linear from ``f_k`` to ``f_{k+1}``,
  ``v`` and ``phi`` quadratic (the integrals of the linear controls).
* ``hermite-simpson``: double integrator: the exact flight under the quadratic control
  through ``a_k, a_m, a_{k+1}`` (cubic Hermite velocity, its integral the position);
  unicycle: the cubic Hermite polynomial of every state through ``x_k, f_k, x_{k+1},
  f_{k+1}``, controls quadratic (the position's velocity is not ``v (cos phi, sin phi)``:
  the transcription bounds the position's own kinematics).
* ``multiple-shooting``: the exact flight under the constant control ``u_k`` from ``x(0)``
  (double integrator: the quadratic, as RK4 integrates it; unicycle: ``v`` and ``phi``
  linear, the position their closed-form integral :func:`unicycle_displacement`, which
  the NLP's RK4 substeps approximate to about 1e-4 m over a mission).

Details and tolerances in ``docs/ocp.md``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import TrajoptError
from trajopt.motion.vehicles import Vehicle, get_vehicle

__all__ = [
    "OCP_KINDS",
    "OCPTrajectory",
    "hermite",
    "interval_flown",
    "lagrange3",
    "rk4_step",
    "unicycle_displacement",
]

#: Transcription kinds the interpolant knows.
OCP_KINDS: tuple[str, ...] = ("trapezoidal", "hermite-simpson", "multiple-shooting")


def hermite(s: Any, order: int = 0) -> tuple[Any, Any, Any, Any]:
    """Cubic Hermite basis ``(H00, H10, H01, H11)`` on ``s in [0, 1]`` or its derivatives.

    ``x(s) = H00 x_k + H10 h x'_k + H01 x_{k+1} + H11 h x'_{k+1}``. ``order`` is -1 (the
    integral from 0), 0, 1 or 2 (derivatives in ``s``).
    """
    if order == -1:
        return (s**4 / 2 - s**3 + s, s**4 / 4 - 2 * s**3 / 3 + s**2 / 2, -(s**4) / 2 + s**3,
                s**4 / 4 - s**3 / 3)  # fmt: skip
    if order == 0:
        return 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
    if order == 1:
        return 6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1, -6 * s**2 + 6 * s, 3 * s**2 - 2 * s
    return 12 * s - 6, 6 * s - 4, -12 * s + 6, 6 * s - 2


def lagrange3(s: Any, order: int = 0) -> tuple[Any, Any, Any]:
    """Quadratic Lagrange basis on the nodes ``s = 0, 1/2, 1`` (or its first derivative)."""
    if order == 0:
        return 2 * (s - 0.5) * (s - 1), -4 * s * (s - 1), 2 * s * (s - 0.5)
    return 4 * s - 3, -8 * s + 4, 4 * s - 1


def rk4_step(
    veh: Vehicle, x: Sequence[Any], u: Sequence[Any], dt: Any, cos: Callable, sin: Callable
) -> list[Any]:
    """One RK4 step of ``x' = f(x, u)`` with constant ``u`` (components as a list)."""

    def f(z: Sequence[Any]) -> list[Any]:
        return veh.rhs(z, u, cos, sin)

    k1 = f(x)
    k2 = f([xi + 0.5 * dt * ki for xi, ki in zip(x, k1, strict=True)])
    k3 = f([xi + 0.5 * dt * ki for xi, ki in zip(x, k2, strict=True)])
    k4 = f([xi + dt * ki for xi, ki in zip(x, k3, strict=True)])
    return [
        xi + dt / 6.0 * (a + 2 * b + 2 * c + d)
        for xi, a, b, c, d in zip(x, k1, k2, k3, k4, strict=True)
    ]


#: Terms of the power series of :func:`_phase_integrals`, summed where ``|theta| < 1`` (the
#: closed forms cancel there); the first term left out is below ``1 / 22! ~ 1e-21``.
_SERIES_TERMS = 20


def _phase_integrals(theta: NDArray[np.float64]) -> tuple[NDArray[np.complex128], ...]:
    """``G1 = int_0^1 e^{i theta s} ds`` and ``G2 = int_0^1 s e^{i theta s} ds``."""
    th = np.asarray(theta, float)
    small = np.abs(th) < 1.0
    z = 1j * np.where(small, th, 0.0)
    g1 = np.zeros(th.shape, complex)
    g2 = np.zeros(th.shape, complex)
    for n in range(_SERIES_TERMS, -1, -1):  # Horner: sum_n z^n / (n+1)!, z^n / (n! (n+2))
        g1 = g1 * z + 1.0 / math.factorial(n + 1)
        g2 = g2 * z + 1.0 / (math.factorial(n) * (n + 2))
    big = np.where(small, 1.0, th)
    e = np.exp(1j * big)
    return np.where(small, g1, (e - 1) / (1j * big)), np.where(
        small, g2, e / (1j * big) + (e - 1) / big**2
    )


def unicycle_displacement(
    v0: ArrayLike, phi0: ArrayLike, dv: ArrayLike, dphi: ArrayLike, tau: ArrayLike
) -> NDArray[np.float64]:
    r"""Exact displacement ``(M, 2)`` [m] of the unicycle in ``tau`` [s] under constant
    controls: ``int_0^tau (v_0 + dv t) (cos, sin)(phi_0 + dphi t) dt
    = e^{i phi_0} (v_0 tau G_1(dphi tau) + dv tau^2 G_2(dphi tau))``."""
    tau, v0, dv = np.asarray(tau, float), np.asarray(v0, float), np.asarray(dv, float)
    g1, g2 = _phase_integrals(np.asarray(dphi, float) * tau)
    z = np.exp(1j * np.asarray(phi0, float)) * (v0 * tau * g1 + dv * tau**2 * g2)
    return np.column_stack([z.real, z.imag])


def _lin(a: Sequence[Any], b: Sequence[Any], ca_: Any, cb: Any) -> list[Any]:
    return [ca_ * ai + cb * bi for ai, bi in zip(a, b, strict=True)]


def interval_flown(
    veh: Vehicle,
    kind: str,
    s: Any,
    h: float,
    xk: Sequence[Any],
    uk: Sequence[Any],
    xk1: Sequence[Any] | None = None,
    uk1: Sequence[Any] | None = None,
    um: Sequence[Any] | None = None,
    cos: Callable = np.cos,
    sin: Callable = np.sin,
) -> tuple[list[Any], list[Any], list[Any], list[Any], list[Any]]:
    """State, control, position, velocity and acceleration at ``s`` of one interval.

    Parameters
    ----------
    veh, kind
        The vehicle and the transcription kind (:data:`OCP_KINDS`; for
        ``multiple-shooting`` only the double integrator, whose flight is polynomial).
    s : float or array
        ``(t - t_k) / h`` in ``[0, 1]``.
    h : float [s]
    xk, uk, xk1, uk1, um
        Node states and controls (SI units) as component lists; ``um`` the midpoint
        control (Hermite-Simpson).

    Returns
    -------
    x, u, p, dp, ddp : lists of components
        The state, the control, ``r``, ``r'`` and ``r''`` as flown.
    """
    fk = veh.rhs(xk, uk, cos, sin)
    if veh.name == "double-integrator":
        if kind in ("trapezoidal", "multiple-shooting"):
            a = uk if kind == "multiple-shooting" else _lin(uk, uk1, 0.5, 0.5)
            tau = s * h
            v = [xk[2] + a[0] * tau, xk[3] + a[1] * tau]
            p = [
                xk[0] + xk[2] * tau + 0.5 * a[0] * tau**2,
                xk[1] + xk[3] * tau + 0.5 * a[1] * tau**2,
            ]
            return [*p, *v], list(a), p, v, list(a)
        h00, h10, h01, h11 = hermite(s)
        g00, g10, g01, g11 = hermite(s, -1)
        l0, lm, l1 = lagrange3(s)
        v, p, a = [], [], []
        for i in range(2):
            vk, vk1, ak, ak1 = xk[2 + i], xk1[2 + i], uk[i], uk1[i]
            v.append(h00 * vk + h10 * h * ak + h01 * vk1 + h11 * h * ak1)
            p.append(xk[i] + h * (g00 * vk + g10 * h * ak + g01 * vk1 + g11 * h * ak1))
            a.append(l0 * ak + lm * um[i] + l1 * ak1)
        return [*p, *v], a, p, v, a
    if kind == "trapezoidal":
        fk1 = veh.rhs(xk1, uk1, cos, sin)
        tau = s * h
        x = [xk[i] + fk[i] * tau + (fk1[i] - fk[i]) * tau**2 / (2 * h) for i in range(4)]
        u = _lin(uk, uk1, 1 - s, s)
        dp = [fk[i] + (fk1[i] - fk[i]) * s for i in range(2)]
        ddp = [(fk1[i] - fk[i]) / h for i in range(2)]
        return x, u, x[:2], dp, ddp
    if kind == "hermite-simpson":
        fk1 = veh.rhs(xk1, uk1, cos, sin)
        b0, b1, b2 = hermite(s), hermite(s, 1), hermite(s, 2)

        def herm(b: tuple[Any, ...], i: int, scale: float) -> Any:
            return (b[0] * xk[i] + b[1] * h * fk[i] + b[2] * xk1[i] + b[3] * h * fk1[i]) * scale

        x = [herm(b0, i, 1.0) for i in range(4)]
        dp = [herm(b1, i, 1.0 / h) for i in range(2)]
        ddp = [herm(b2, i, 1.0 / h**2) for i in range(2)]
        l0, lm, l1 = lagrange3(s)
        u = [l0 * uk[i] + lm * um[i] + l1 * uk1[i] for i in range(2)]
        return x, u, x[:2], dp, ddp
    raise TrajoptError(f"no polynomial flight for {veh.name} with {kind}")


def unicycle_accel(x: Sequence[Any], u: Sequence[Any], cos: Callable, sin: Callable) -> list[Any]:
    """``r''`` of the unicycle: ``v' (cos phi, sin phi) + v phi' (-sin phi, cos phi)``."""
    c, s_ = cos(x[3]), sin(x[3])
    return [u[0] * c - x[2] * u[1] * s_, u[0] * s_ + x[2] * u[1] * c]


@dataclass(frozen=True, eq=False)
class OCPTrajectory:
    """The flight of an OCP solution, sampled at any time.

    ``res.trajectory`` of ``trajopt.solve(..., method="ocp")`` (and of ``sca`` with
    ``formulation="ocp"``). Its node data are the NLP's solution itself, in SI units, on the
    control grid ``t_k = k h``, ``k = 0 .. n`` (:attr:`times`, ``n = T / h`` =
    :attr:`n_intervals`); between the nodes it flies the transcription's own interpolant
    (the module's docstring), which :meth:`sample`, :meth:`velocity`,
    :meth:`acceleration`, :meth:`sample_state` and :meth:`sample_control` evaluate.

    Attributes
    ----------
    vehicle : str
        A key of :data:`trajopt.motion.vehicles.VEHICLES`: ``"double-integrator"`` or
        ``"unicycle"``.
    kind : str
        The transcription (:data:`OCP_KINDS`).
    T, h : float [s]
        Duration and interval length (``T = n h``).
    delta : float [s]
        The discrete metric's time step: :attr:`waypoints` are at ``t_i = i delta``.
    states : (n+1, n_x) float, read-only
        ``states[k]`` is the state at node ``t_k``, in the order of the vehicle's
        ``states``: the double integrator's ``(p_x, p_y, v_x, v_y)`` [m, m, m/s, m/s], the
        unicycle's ``(p_x, p_y, v, phi)`` [m, m, m/s, rad]. ``states[0, :2]`` is the start
        and ``states[-1, :2]`` the destination.
    controls : (n+1, n_u) or (n, n_u) float, read-only
        The vehicle's ``controls``: the double integrator's acceleration ``(a_x, a_y)``
        [m/s^2], the unicycle's ``(dv, dphi)`` [m/s^2, rad/s]. Collocation
        (``trapezoidal``, ``hermite-simpson``): ``n+1`` rows, ``controls[k]`` the control
        at node ``t_k``. Multiple shooting: ``n`` rows, ``controls[k]`` held constant on
        ``[t_k, t_{k+1})``. (The trapezoidal double integrator flies the mean
        ``(a_k + a_{k+1}) / 2`` on each interval; :meth:`sample_control` returns what is
        flown.)
    mid_controls : (n, n_u) float or None, read-only
        Hermite-Simpson's control at each interval's midpoint ``t_k + h / 2`` (units as
        :attr:`controls`); None for the other transcriptions.
    substeps : int
        RK4 steps per interval of the NLP (multiple shooting; the flight is exact).
    """

    vehicle: str
    kind: str
    T: float
    h: float
    delta: float
    states: NDArray[np.float64]
    controls: NDArray[np.float64]
    mid_controls: NDArray[np.float64] | None = None
    substeps: int = 1
    _nodes: NDArray[np.float64] | None = field(default=None, init=False, repr=False)

    #: Its ``"type"`` in :meth:`to_dict`.
    type: ClassVar[str] = "ocp"

    def __post_init__(self) -> None:
        veh = get_vehicle(self.vehicle)
        if self.kind not in OCP_KINDS:
            raise TrajoptError(f"unknown OCP kind {self.kind!r}; valid: {', '.join(OCP_KINDS)}")
        x = np.array(self.states, float)
        u = np.array(self.controls, float)
        n = round(self.T / self.h)
        if x.shape != (n + 1, veh.n_x):
            raise TrajoptError(f"states must have shape ({n + 1}, {veh.n_x}); got {x.shape}")
        n_u = n if self.kind == "multiple-shooting" else n + 1
        if u.shape != (n_u, veh.n_u):
            raise TrajoptError(f"controls must have shape ({n_u}, {veh.n_u}); got {u.shape}")
        for a in (x, u):
            a.setflags(write=False)
        object.__setattr__(self, "states", x)
        object.__setattr__(self, "controls", u)
        if self.mid_controls is not None:
            m = np.array(self.mid_controls, float)
            m.setflags(write=False)
            object.__setattr__(self, "mid_controls", m)
        elif self.kind == "hermite-simpson":
            raise TrajoptError("hermite-simpson needs mid_controls (n, n_u)")
        if self.kind == "multiple-shooting" and veh.name != "double-integrator":
            object.__setattr__(self, "_nodes", self._flown_nodes())

    def __reduce__(self) -> tuple[Any, ...]:
        # through the constructor: the copy's arrays are read-only too
        return type(self), self._fields()

    def _fields(self) -> tuple[Any, ...]:
        return (self.vehicle, self.kind, self.T, self.h, self.delta, self.states, self.controls,
                self.mid_controls, self.substeps)  # fmt: skip

    def to_dict(self) -> dict[str, Any]:
        """``{"type": "ocp", "vehicle", "kind", "T", "h", "delta", "states", "controls",
        "mid_controls", "substeps"}``: the node data :meth:`from_dict` rebuilds the flight
        from exactly (the interpolant between the nodes is a function of them)."""
        mid = None if self.mid_controls is None else self.mid_controls.tolist()
        return {
            "type": self.type,
            "vehicle": self.vehicle,
            "kind": self.kind,
            "T": self.T,
            "h": self.h,
            "delta": self.delta,
            "states": self.states.tolist(),
            "controls": self.controls.tolist(),
            "mid_controls": mid,
            "substeps": self.substeps,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> OCPTrajectory:
        """The flight :meth:`to_dict` wrote."""
        return cls(**{k: v for k, v in data.items() if k != "type"})

    # ------------------------------------------------------------------ structure
    @property
    def n_intervals(self) -> int:
        """``n = T / h``."""
        return self.states.shape[0] - 1

    @property
    def times(self) -> NDArray[np.float64]:
        """Node times ``t_k = k h``, ``(n+1,)`` [s]."""
        return np.linspace(0.0, self.T, self.n_intervals + 1)

    @property
    def breakpoints(self) -> NDArray[np.float64]:
        """Times ``t_1 .. t_n`` [s] where ``r''`` may jump (the verdict of
        :mod:`trajopt.motion.kinematics` also samples just before each)."""
        return self.times[1:]

    @property
    def waypoints(self) -> NDArray[np.float64]:
        """Positions at ``t_i = i delta``, ``(N+1, 2)`` [m] (what the discrete metric reads)."""
        n_steps = round(self.T / self.delta)
        return self.sample(np.linspace(0.0, self.T, n_steps + 1))

    def _flown_nodes(self) -> NDArray[np.float64]:
        """Positions ``(n+1, 2)`` [m] of the exact flight at the nodes, from ``x(0)``: one
        continuous flight, not restarted at the NLP's RK4 node positions."""
        X, U = self.states, self.controls
        d = unicycle_displacement(X[:-1, 2], X[:-1, 3], U[:, 0], U[:, 1], self.h)
        return X[0, :2] + np.vstack([np.zeros((1, 2)), np.cumsum(d, axis=0)])

    def _locate(self, t: ArrayLike) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
        tt = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.T)
        n = self.n_intervals
        k = np.minimum(np.floor(tt / self.h + 1e-12).astype(int), n - 1)
        s = np.clip((tt - k * self.h) / self.h, 0.0, 1.0)
        return k, s

    def _eval(self, t: ArrayLike) -> tuple[NDArray[np.float64], ...]:
        """``(x, u, p, dp, ddp)`` at ``t``, each ``(M, .)``."""
        veh = get_vehicle(self.vehicle)
        k, s = self._locate(t)
        X, U = self.states, self.controls
        if self.kind == "multiple-shooting" and veh.name != "double-integrator":
            tau = s * self.h
            uu = U[k]
            v, phi = X[k, 2] + uu[:, 0] * tau, X[k, 3] + uu[:, 1] * tau
            p = self._nodes[k] + unicycle_displacement(X[k, 2], X[k, 3], uu[:, 0], uu[:, 1], tau)
            x = np.column_stack([p, v, phi])
            dp = np.column_stack(veh.velocity([p[:, 0], p[:, 1], v, phi]))
            ddp = np.column_stack(unicycle_accel(list(x.T), list(uu.T), np.cos, np.sin))
            return x, uu, p, dp, ddp
        uk = U[k]
        uk1 = None if self.kind == "multiple-shooting" else U[k + 1]
        um = None if self.mid_controls is None else self.mid_controls[k]
        out = interval_flown(
            veh, self.kind, s, self.h, list(X[k].T), list(uk.T), list(X[k + 1].T),
            None if uk1 is None else list(uk1.T), None if um is None else list(um.T),
        )  # fmt: skip
        return tuple(np.column_stack(np.broadcast_arrays(*c, s)[:-1]) for c in out)

    # ------------------------------------------------------------------ sampling
    def sample(self, t: ArrayLike) -> NDArray[np.float64]:
        """Positions ``(len(t), 2)`` [m] at times ``t`` [s] (clipped to ``[0, T]``)."""
        return self._eval(t)[2]

    def velocity(self, t: ArrayLike) -> NDArray[np.float64]:
        """``r'(t)``, ``(len(t), 2)`` [m/s]."""
        return self._eval(t)[3]

    def acceleration(self, t: ArrayLike) -> NDArray[np.float64]:
        """``r''(t)``, ``(len(t), 2)`` [m/s^2] (one-sided at a node: the interval after it)."""
        return self._eval(t)[4]

    def speed(self, t: ArrayLike) -> NDArray[np.float64]:
        """``|r'(t)|``, ``(len(t),)`` [m/s]."""
        return np.linalg.norm(self.velocity(t), axis=1)

    def sample_state(self, t: ArrayLike) -> NDArray[np.float64]:
        """States ``(len(t), n_x)`` at ``t`` (SI units; the vehicle's ``states`` order)."""
        return self._eval(t)[0]

    def sample_control(self, t: ArrayLike) -> NDArray[np.float64]:
        """Controls ``(len(t), n_u)`` as flown at ``t`` (for the trapezoidal double
        integrator the interval's mean ``(a_k + a_{k+1}) / 2``, the acceleration flown)."""
        return self._eval(t)[1]

    def interval_of(self, t: ArrayLike) -> NDArray[np.intp]:
        """The interval ``k`` holding each time (a node belongs to the interval after it)."""
        return self._locate(t)[0]
