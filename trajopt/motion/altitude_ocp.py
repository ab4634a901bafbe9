r"""The flight of the OCP with the height a decision: the double integrator in 3D.

States ``(p_x, p_y, h, v_x, v_y, v_h)`` [m, m, m, m/s, m/s, m/s] at the nodes
``t_k = k h``, controls ``(a_x, a_y, a_h)`` [m/s^2]: held constant on ``[t_k, t_{k+1})``
(multiple shooting), or at the nodes with their mean ``a_k = (u_k + u_{k+1}) / 2`` flown on
the interval (trapezoidal); between the nodes the exact flight under that acceleration,

.. math::
    r(t_k + \tau) = r_k + v_k \tau + \tfrac12 a_k \tau^2, \qquad
    \dot r(t_k + \tau) = v_k + a_k \tau,

coordinate by coordinate: its horizontal part is the planar double integrator's flight
(:attr:`AltitudeOCPTrajectory.plane`, an :class:`~trajopt.motion.ocp_trajectory.OCPTrajectory`),
its height a quadratic of the same form. See ``docs/altitude.md``, *The OCP with the height
a state*.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import TrajoptError
from trajopt.motion.ocp_trajectory import OCPTrajectory

__all__ = ["ALTITUDE_STATES", "AltitudeOCPTrajectory"]

#: The state components of the double integrator with the height a state.
ALTITUDE_STATES: tuple[str, ...] = ("p_x", "p_y", "h", "v_x", "v_y", "v_h")
#: Where the horizontal state ``(p_x, p_y, v_x, v_y)`` sits.
_PLANE = [0, 1, 3, 4]
#: The transcriptions whose flight this is.
KINDS: tuple[str, ...] = ("multiple-shooting", "trapezoidal")


@dataclass(frozen=True, eq=False)
class AltitudeOCPTrajectory:
    """The OCP's flight ``(x, y, h)`` with the height a state.

    Attributes
    ----------
    T, h, delta : float [s]
        Duration, control step (``T = n h``) and the discrete metric's step.
    states : (n+1, 6) float, read-only
        :data:`ALTITUDE_STATES` at the nodes.
    controls : (n, 3) or (n+1, 3) float, read-only
        ``(a_x, a_y, a_h)`` [m/s^2]: constant on each interval (multiple shooting), or
        at the nodes (trapezoidal).
    kind : str
        ``"multiple-shooting"`` or ``"trapezoidal"``.
    """

    T: float
    h: float
    delta: float
    states: NDArray[np.float64]
    controls: NDArray[np.float64]
    kind: str = "multiple-shooting"

    type: ClassVar[str] = "ocp-altitude"
    #: The planar model of its horizontal flight (what the verdict's ``a_max`` reads).
    vehicle: ClassVar[str] = "double-integrator"

    def __post_init__(self) -> None:
        x = np.array(self.states, float)
        u = np.array(self.controls, float)
        n = round(self.T / self.h)
        if self.kind not in KINDS:
            raise TrajoptError(f"unknown kind {self.kind!r}; valid: {', '.join(KINDS)}")
        n_u = n if self.kind == "multiple-shooting" else n + 1
        if x.shape != (n + 1, 6) or u.shape != (n_u, 3):
            raise TrajoptError(
                f"states must have shape ({n + 1}, 6) and controls ({n_u}, 3); got {x.shape}, "
                f"{u.shape}"
            )
        for a in (x, u):
            a.setflags(write=False)
        object.__setattr__(self, "states", x)
        object.__setattr__(self, "controls", u)

    def __reduce__(self) -> tuple[Any, ...]:
        return type(self), (self.T, self.h, self.delta, self.states, self.controls, self.kind)

    def to_dict(self) -> dict[str, Any]:
        """``{"type": "ocp-altitude", "T", "h", "delta", "states", "controls", "kind"}``."""
        return {"type": self.type, "T": self.T, "h": self.h, "delta": self.delta,
                "states": self.states.tolist(), "controls": self.controls.tolist(),
                "kind": self.kind}  # fmt: skip

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> AltitudeOCPTrajectory:
        """The flight :meth:`to_dict` wrote."""
        return cls(**{k: v for k, v in data.items() if k != "type"})

    # ------------------------------------------------------------------ structure
    @cached_property
    def plane(self) -> OCPTrajectory:
        """The horizontal flight ``(x, y)``: the planar double integrator's."""
        return OCPTrajectory("double-integrator", self.kind, self.T, self.h, self.delta,
                             self.states[:, _PLANE], self.controls[:, :2])  # fmt: skip

    @property
    def n_intervals(self) -> int:
        return self.states.shape[0] - 1

    @property
    def times(self) -> NDArray[np.float64]:
        return self.plane.times

    @property
    def breakpoints(self) -> NDArray[np.float64]:
        """Times ``t_1 .. t_n`` [s] where the acceleration may jump."""
        return self.plane.breakpoints

    @property
    def waypoints(self) -> NDArray[np.float64]:
        """Positions ``(x, y, h)`` at ``t_i = i delta``, ``(N+1, 3)`` [m]."""
        return self.sample(np.linspace(0.0, self.T, round(self.T / self.delta) + 1))

    def interval_of(self, t: ArrayLike) -> NDArray[np.intp]:
        """The interval ``k`` holding each time (a node belongs to the interval after it)."""
        return self.plane.interval_of(t)

    def _height(self, t: ArrayLike) -> tuple[NDArray[np.float64], ...]:
        """``(h, v_h, a_h)`` at ``t``, each ``(M,)``."""
        tt = np.clip(np.atleast_1d(np.asarray(t, float)), 0.0, self.T)
        k = self.interval_of(tt)
        tau = tt - k * self.h
        z, vz = self.states[k, 2], self.states[k, 5]
        u = self.controls[:, 2]
        az = u[k] if self.kind == "multiple-shooting" else 0.5 * (u[k] + u[k + 1])
        return z + vz * tau + 0.5 * az * tau**2, vz + az * tau, az

    # ------------------------------------------------------------------ sampling
    def sample(self, t: ArrayLike) -> NDArray[np.float64]:
        """Positions ``(len(t), 3)`` [m] at times ``t`` [s] (clipped to ``[0, T]``)."""
        return np.column_stack([self.plane.sample(t), self._height(t)[0]])

    def velocity(self, t: ArrayLike) -> NDArray[np.float64]:
        """``r'(t)``, ``(len(t), 3)`` [m/s]."""
        return np.column_stack([self.plane.velocity(t), self._height(t)[1]])

    def acceleration(self, t: ArrayLike) -> NDArray[np.float64]:
        """``r''(t)``, ``(len(t), 3)`` [m/s^2] (one-sided at a node: the interval after it)."""
        return np.column_stack([self.plane.acceleration(t), self._height(t)[2]])

    def sample_state(self, t: ArrayLike) -> NDArray[np.float64]:
        """States ``(len(t), 6)`` at ``t`` (:data:`ALTITUDE_STATES`)."""
        p, v = self.sample(t), self.velocity(t)
        return np.hstack([p, v])

    def sample_control(self, t: ArrayLike) -> NDArray[np.float64]:
        """Controls ``(len(t), 3)`` as flown at ``t``."""
        return self.acceleration(t)
