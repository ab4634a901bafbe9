r"""Vehicle models of the UAV: state, control, dynamics and limits (NumPy, no CasADi).

Two models, in :data:`VEHICLES`:

``double-integrator`` (rotary wing)
    state ``x = (p_x, p_y, v_x, v_y)`` [m, m/s], control ``u = (a_x, a_y)`` [m/s^2],
    ``p' = v``, ``v' = a``; limits ``|v| <= V_max``, ``|a| <= a_max`` and the turn rate
    ``|v x a| / |v|^2 <= omega_max``, imposed as ``|v x a| <= omega_max g(|v|^2)`` with
    ``g(q) = q + (q_1 - q)_+^2 / (2 q_1)``, ``q_1 = (1 m/s)^2``: smooth (C^1), equal to
    ``q`` (the exact limit) wherever ``|v| >= 1 m/s`` and looser only below, where the
    heading is undefined.
``unicycle`` (the paper's mobility model)
    state ``x = (p_x, p_y, v, phi)`` [m, m, m/s, rad], control ``u = (v', phi')``
    [m/s^2, rad/s], ``p' = v (cos phi, sin phi)``; limits ``0 <= v <= V_max``,
    ``|v'| <= a_max`` (tangential), ``|phi'| <= omega_max``. Its total acceleration
    ``sqrt(v'^2 + (v phi')^2)`` is not limited (up to 9.4 m/s^2 at V_max, 30 deg/s).

The limits are the scenario's (``v_max``, ``a_max``, ``turn_rate_max_deg_s``). The CasADi
dynamics are built from :meth:`Vehicle.rhs` by the OCP transcriptions
(:mod:`trajopt.formulations.ocp`); see ``docs/ocp.md``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import lookup
from trajopt.model.scenario import Scenario

__all__ = [
    "TURN_MIN_SPEED",
    "VEHICLES",
    "Limits",
    "Vehicle",
    "get_vehicle",
    "turn_floor",
]

#: Speed [m/s] above which the turn-rate limit holds exactly (below, it is relaxed smoothly).
TURN_MIN_SPEED = 1.0


def turn_floor(q: Any, q1: float, fmax: Callable[[Any, Any], Any] = np.maximum) -> Any:
    """``g(q) = q + max(q_1 - q, 0)^2 / (2 q_1)``: ``>= q``, ``= q`` for ``q >= q_1``, C^1.

    Works on NumPy arrays and (with ``fmax=casadi.fmax``) on CasADi expressions.
    """
    d = fmax(q1 - q, 0.0)
    return q + d * d / (2.0 * q1)


@dataclass(frozen=True)
class Limits:
    """The kinematic limits of a scenario, in SI units.

    Attributes
    ----------
    v_max : float [m/s]
    a_max : float [m/s^2]
    omega_max : float [rad/s]
    """

    v_max: float
    a_max: float
    omega_max: float

    @classmethod
    def of(cls, scenario: Scenario) -> Limits:
        """The limits of ``scenario``."""
        return cls(
            float(scenario.v_max),
            float(scenario.a_max),
            math.radians(float(scenario.turn_rate_max_deg_s)),
        )


@dataclass(frozen=True)
class Vehicle:
    """A vehicle model.

    Attributes
    ----------
    name : str
    states, controls : tuple of str
        Names of the state and control components (SI units in ``state_units``...).
    state_units, control_units : tuple of str
    description : str
    tangential_accel : bool
        ``a_max`` bounds the tangential acceleration ``|r'.r''| / |r'|`` only (else
        ``|r''|``).
    """

    name: str
    states: tuple[str, ...]
    controls: tuple[str, ...]
    state_units: tuple[str, ...]
    control_units: tuple[str, ...]
    description: str
    tangential_accel: bool = False

    @property
    def n_x(self) -> int:
        """Number of states."""
        return len(self.states)

    @property
    def n_u(self) -> int:
        """Number of controls."""
        return len(self.controls)

    # ------------------------------------------------------------------ dynamics
    def rhs(self, x: Any, u: Any, cos: Callable = np.cos, sin: Callable = np.sin) -> list[Any]:
        """``x' = f(x, u)`` as a list of components (SI units).

        ``x[i]``, ``u[i]`` may be NumPy arrays (vectorised) or CasADi expressions (pass
        ``casadi.cos``, ``casadi.sin``).
        """
        if self.name == "double-integrator":
            return [x[2], x[3], u[0], u[1]]
        return [x[2] * cos(x[3]), x[2] * sin(x[3]), u[0], u[1]]

    def f(self, x: ArrayLike, u: ArrayLike) -> NDArray[np.float64]:
        """``f(x, u)`` for one state ``(n_x,)`` and control ``(n_u,)`` (NumPy)."""
        return np.array(self.rhs(np.asarray(x, float), np.asarray(u, float)), dtype=float)

    def velocity(self, x: Any, cos: Callable = np.cos, sin: Callable = np.sin) -> list[Any]:
        """The horizontal velocity ``p'`` [m/s] of state ``x``, as two components."""
        if self.name == "double-integrator":
            return [x[2], x[3]]
        return [x[2] * cos(x[3]), x[2] * sin(x[3])]

    def state_from(self, p: ArrayLike, v: ArrayLike, unwrap: bool = True) -> NDArray[np.float64]:
        """States ``(M, n_x)`` of positions ``(M, 2)`` [m] moving at velocities ``(M, 2)``.

        The unicycle's heading is ``atan2(v_y, v_x)``, unwrapped along the rows (a
        hover keeps the previous heading).
        """
        pp = np.atleast_2d(np.asarray(p, float))
        vv = np.atleast_2d(np.asarray(v, float))
        if self.name == "double-integrator":
            return np.hstack([pp, vv])
        speed = np.hypot(vv[:, 0], vv[:, 1])
        phi = np.arctan2(vv[:, 1], vv[:, 0])
        for i in range(1, len(phi)):  # hovering: no heading, keep the last one
            if speed[i] < 1e-9:
                phi[i] = phi[i - 1]
        if unwrap:
            phi = np.unwrap(phi)
        return np.column_stack([pp, speed, phi])

    def control_from(self, v: ArrayLike, a: ArrayLike) -> NDArray[np.float64]:
        """Controls ``(M, n_u)`` that give acceleration ``a`` ``(M, 2)`` at velocity ``v``.

        The unicycle's are ``v' = v.a / |v|`` and ``phi' = (v x a) / |v|^2`` (0 at rest).
        """
        vv = np.atleast_2d(np.asarray(v, float))
        aa = np.atleast_2d(np.asarray(a, float))
        if self.name == "double-integrator":
            return aa.copy()
        s2 = np.sum(vv * vv, axis=1)
        s = np.sqrt(s2)
        safe = s > 1e-9
        dv = np.where(safe, np.sum(vv * aa, axis=1) / np.where(safe, s, 1.0), 0.0)
        cross = vv[:, 0] * aa[:, 1] - vv[:, 1] * aa[:, 0]
        dphi = np.where(safe, cross / np.where(safe, s2, 1.0), 0.0)
        return np.column_stack([dv, dphi])

    def rest_state_mask(self) -> tuple[bool, ...]:
        """Which state components are zero when the vehicle is at rest (``end_at_rest``)."""
        return (False, False, True, True) if self.name == "double-integrator" else (
            False, False, True, False,
        )  # fmt: skip

    # ------------------------------------------------------------------ limits
    def flown(
        self, dp: ArrayLike, ddp: ArrayLike, min_speed: float = TURN_MIN_SPEED
    ) -> dict[str, NDArray[np.float64]]:
        """The limited quantities of a flight with velocity ``dp`` and acceleration ``ddp``.

        Parameters
        ----------
        dp, ddp : (M, 2) [m/s], [m/s^2]
            ``r'(t)`` and ``r''(t)`` of the trajectory as flown.
        min_speed : float [m/s]
            The turn rate is counted only where the speed is at least this.

        Returns
        -------
        dict
            ``speed`` [m/s], ``accel`` [m/s^2] (``|r''|`` for the double integrator, the
            tangential ``|r'.r''| / |r'|`` for the unicycle) and ``turn`` [rad/s]
            (``|r' x r''| / |r'|^2``, 0 below ``min_speed``), each ``(M,)``.
        """
        v = np.atleast_2d(np.asarray(dp, float))
        a = np.atleast_2d(np.asarray(ddp, float))
        s2 = np.sum(v * v, axis=1)
        speed = np.sqrt(s2)
        cross = np.abs(v[:, 0] * a[:, 1] - v[:, 1] * a[:, 0])
        moving = speed >= min_speed
        turn = np.where(moving, cross / np.where(moving, s2, 1.0), 0.0)
        if not self.tangential_accel:
            accel = np.hypot(a[:, 0], a[:, 1])
        else:
            pos = speed > 1e-9
            accel = np.where(pos, np.abs(np.sum(v * a, axis=1)) / np.where(pos, speed, 1.0), 0.0)
        return {"speed": speed, "accel": accel, "turn": turn}

    def limit_excess(
        self, limits: Limits, flown: dict[str, NDArray[np.float64]]
    ) -> dict[str, float]:
        """Largest relative excess ``max(q) / limit - 1`` of each quantity (<= 0: within)."""
        caps = {"speed": limits.v_max, "accel": limits.a_max, "turn": limits.omega_max}
        return {
            k: float(np.max(flown[k], initial=0.0) / caps[k] - 1.0) if caps[k] > 0 else 0.0
            for k in caps
        }


#: Registry of vehicle models, keyed by the name given to ``vehicle=``.
VEHICLES: dict[str, Vehicle] = {
    v.name: v
    for v in (
        Vehicle(
            "double-integrator",
            ("p_x", "p_y", "v_x", "v_y"),
            ("a_x", "a_y"),
            ("m", "m", "m/s", "m/s"),
            ("m/s^2", "m/s^2"),
            "rotary wing: p' = v, v' = a; |v| <= V_max, |a| <= a_max, "
            "|v x a| / |v|^2 <= omega_max (|v| >= 1 m/s)",
        ),
        Vehicle(
            "unicycle",
            ("p_x", "p_y", "v", "phi"),
            ("dv", "dphi"),
            ("m", "m", "m/s", "rad"),
            ("m/s^2", "rad/s"),
            "speed and heading (the paper's model): p' = v (cos phi, sin phi), v' = dv, "
            "phi' = dphi; 0 <= v <= V_max, |dv| <= a_max, |dphi| <= omega_max",
            tangential_accel=True,
        ),
    )
}


def get_vehicle(name: str) -> Vehicle:
    """Look a vehicle model up; an unknown name lists the valid ones."""
    return lookup(VEHICLES, name, "vehicle")
