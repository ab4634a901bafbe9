r"""Propulsion energy of a rotary-wing UAV (Zeng, Xu and Zhang, IEEE TWC 2019, eq. 12).

The power needed to fly level at horizontal speed ``V`` [m/s] is

.. math::
    P(V) = P_0 \left(1 + \frac{3 V^2}{U_{tip}^2}\right)
         + P_i \sqrt{\sqrt{1 + \frac{V^4}{4 v_0^4}} - \frac{V^2}{2 v_0^2}}
         + \frac{1}{2} d_0 \rho s A V^3,

blade profile, induced and parasite power; hovering costs ``P(0) = P_0 + P_i`` (168.49 W
with the defaults), more than cruising at 12.5 m/s (128.93 W). The energy of a trajectory
is ``E = \int_0^T P(|v(t)|) dt`` (acceleration ignored, as in the model). For waypoints
flown straight at constant speed it is exact in closed form,
``E = \sum_i P(|r_{i+1} - r_i| / \delta) \delta``; a smooth trajectory is integrated by
quadrature of its own velocity (:mod:`trajopt.motion.integrals`; ``docs/model.md``,
*Propulsion energy*).

:meth:`RotaryWing.power_of_sq` takes the squared speed and any array namespace with
``sqrt`` (NumPy, CasADi): ``V^3 = (V^2)^{3/2}`` and the induced term are smooth in ``V^2``,
so one written law serves the exact check and the NLP.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import TrajoptError
from trajopt.motion.integrals import time_integral
from trajopt.motion.trajectory import Trajectory
from trajopt.util.caches import cached

__all__ = ["ROTARY_WING", "RotaryWing", "energy", "least_energy", "segment_energy"]


#: Step [m/s] of the central differences of :meth:`RotaryWing.lift`.
LIFT_STEP = 1e-3


@dataclass(frozen=True)
class RotaryWing:
    """The rotary-wing power model and its parameters (defaults: Zeng, Xu and Zhang, Table I).

    Parameters
    ----------
    p0 : float [W]
        Blade profile power in hover.
    p_induced : float [W]
        Induced power in hover.
    u_tip : float [m/s]
        Tip speed of the rotor blade.
    v0 : float [m/s]
        Mean rotor induced velocity in hover.
    d0 : float
        Fuselage drag ratio.
    rho : float [kg/m^3]
        Air density.
    solidity : float
        Rotor solidity ``s``.
    disc_area : float [m^2]
        Rotor disc area ``A``.
    """

    p0: float = 79.86
    p_induced: float = 88.63
    u_tip: float = 120.0
    v0: float = 4.03
    d0: float = 0.6
    rho: float = 1.225
    solidity: float = 0.05
    disc_area: float = 0.503

    def __post_init__(self) -> None:
        for name in ("p0", "p_induced", "u_tip", "v0", "d0", "rho", "solidity", "disc_area"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise TrajoptError(f"RotaryWing.{name} must be a finite number; got {v!r}")
            if v < 0 or (v == 0 and name in ("u_tip", "v0")):
                bound = "positive" if name in ("u_tip", "v0") else "non-negative"
                raise TrajoptError(f"RotaryWing.{name} must be {bound}; got {v!r}")

    @property
    def hover_power(self) -> float:
        """``P(0) = P_0 + P_i`` [W]."""
        return self.p0 + self.p_induced

    def power_of_sq(self, v2: Any, xp: Any = np) -> Any:
        """``P`` [W] as a function of the squared speed ``V^2`` [m^2/s^2].

        ``xp`` is the namespace of ``sqrt`` (``numpy`` or ``casadi``); elementwise.
        """
        c = 2.0 * self.v0**2
        induced = xp.sqrt(xp.sqrt(1.0 + (v2 / c) ** 2) - v2 / c)
        parasite = 0.5 * self.d0 * self.rho * self.solidity * self.disc_area * v2 * xp.sqrt(v2)
        return self.p0 * (1.0 + 3.0 * v2 / self.u_tip**2) + self.p_induced * induced + parasite

    def lift(self, speed: ArrayLike) -> NDArray[np.float64]:
        r"""The least ``k >= 0`` [W s^2/m^2] with ``P(|v|) + k |v|^2`` convex in the
        velocity ``v`` near a velocity of speed ``V`` [m/s] (any shape): half the most
        negative of its curvatures along the velocity, ``P''(V)``, and across it,
        ``P'(V) / V`` (``P''(0)`` at a hover), by central differences of ``P``.

        ``P`` falls from the hover (``P''(0) = -2.70`` with the defaults: ``k = 1.35``) to
        about 10 m/s, where both curvatures turn positive and ``k = 0``.
        """
        v = np.asarray(speed, dtype=float)
        h = LIFT_STEP
        hi, mid, lo = self.power(v + h), self.power(v), self.power(np.abs(v - h))
        along = (hi - 2.0 * mid + lo) / h**2
        across = np.where(v > h, (hi - lo) / (2.0 * h) / np.maximum(v, h), along)
        return np.maximum(0.0, -np.minimum(along, across) / 2.0)

    def power(self, speed: ArrayLike) -> NDArray[np.float64]:
        """``P(V)`` [W] at speeds ``V`` [m/s] (any shape)."""
        v = np.asarray(speed, dtype=float)
        return np.asarray(self.power_of_sq(v * v))

    def to_dict(self) -> dict[str, float]:
        """The parameters, by field name."""
        return {k: float(getattr(self, k)) for k in self.__dataclass_fields__}

    @classmethod
    def from_dict(cls, entry: Any, field: str = "model") -> RotaryWing:
        """The model of a file's ``{parameter: value}`` entry (``field`` names it in errors).

        Raises
        ------
        TrajoptError
            If ``entry`` is not an object, or names a parameter the model does not have.
        """
        if isinstance(entry, cls):
            return entry
        if not isinstance(entry, Mapping):
            raise TrajoptError(
                f"{field} must be an object of rotary-wing parameters; got {entry!r}"
            )
        unknown = sorted(set(map(str, entry)) - set(cls.__dataclass_fields__))
        if unknown:
            raise TrajoptError(
                f"{field} has unknown parameter(s) {', '.join(unknown)}; valid: "
                f"{', '.join(cls.__dataclass_fields__)}"
            )
        return cls(**entry)


#: The default UAV: the parameters of Zeng, Xu and Zhang (2019).
ROTARY_WING = RotaryWing()


def segment_energy(
    waypoints: ArrayLike, dt: float, model: RotaryWing = ROTARY_WING
) -> NDArray[np.float64]:
    """Energy [J] of each straight segment ``(N,)`` of waypoints ``(N+1, 2)`` [m] flown at
    constant speed in ``dt`` [s] each: ``P(|r_{i+1} - r_i| / dt) dt``."""
    d = np.diff(np.asarray(waypoints, dtype=float), axis=0)
    v2 = np.einsum("ij,ij->i", d, d) / dt**2
    return np.asarray(model.power_of_sq(v2)) * dt


def energy(trajectory: Trajectory, model: RotaryWing = ROTARY_WING) -> float:
    """Propulsion energy ``E = int_0^T P(|v(t)|) dt`` [J] of a trajectory as flown.

    Straight segments (:class:`~trajopt.motion.trajectory.PiecewiseLinear`) are summed in
    closed form; any other trajectory is integrated with its own ``velocity``
    (:func:`trajopt.motion.integrals.time_integral`).

    Parameters
    ----------
    trajectory
        Any :class:`~trajopt.motion.trajectory.Trajectory` with a ``velocity(t)`` method.
    model
        The power model (default :data:`ROTARY_WING`).
    """
    if not isinstance(trajectory, Trajectory):
        raise TrajoptError(
            f"energy needs a Trajectory (a result's is res.trajectory); got "
            f"{type(trajectory).__name__}"
        )
    return time_integral(trajectory, model.power_of_sq)


def least_energy(
    distance: float, T: float, v_max: float, model: RotaryWing = ROTARY_WING, samples: int = 2001
) -> float:
    r"""A lower bound [J] on the energy of any trajectory of duration ``T`` [s] that covers
    ``distance`` [m] at speeds up to ``v_max`` [m/s]; attained up to rounding when there is
    room to fly.

    With ``\breve P`` the lower convex envelope of ``P`` on ``[0, v_max]``, Jensen's inequality
    gives ``E = \int P(|v|) \ge \int \breve P(|v|) \ge T \breve P(\bar v)`` with the mean speed
    ``\bar v = L / T \ge distance / T``, so ``E \ge T \min_{u \in [distance / T, v_max]}
    \breve P(u)``; mixing the envelope's two speeds (and a detour, where the least lies beyond
    ``distance / T``) attains it. The envelope is the lower hull of ``samples`` speeds, less
    the bound ``h^2 \max|P''| / 8`` of its interpolation error, so the result stays a bound.
    """
    u, env = _envelope(model, float(v_max), int(samples))
    lo = min(float(distance) / float(T), float(v_max))
    return float(T) * float(np.min(env[u >= lo - 1e-12]))


@cached(8, "(power model, top speed, samples) of the energy budgets in use: a few vehicles")
def _envelope(model: RotaryWing, v_max: float, samples: int) -> tuple[NDArray, NDArray]:
    """The speeds ``u`` and the lower bound ``env`` of the power's convex envelope there
    (:func:`least_energy`), read-only; checked before every solve with an energy budget."""
    u = np.linspace(0.0, v_max, samples)
    p = model.power(u)
    hull = _lower_hull(u, p)
    h = u[1] - u[0]
    curvature = float(np.max(np.abs(np.diff(p, 2)))) / h**2 if u.size > 2 else 0.0
    env = np.interp(u, u[hull], p[hull]) - h**2 * curvature / 8.0
    u.flags.writeable = env.flags.writeable = False
    return u, env


def _lower_hull(x: NDArray[np.float64], y: NDArray[np.float64]) -> list[int]:
    """Indices of the lower convex hull of the points ``(x, y)``, ``x`` increasing."""
    hull: list[int] = []
    for i in range(x.shape[0]):
        while len(hull) >= 2:
            a, b = hull[-2], hull[-1]
            if (x[b] - x[a]) * (y[i] - y[a]) - (y[b] - y[a]) * (x[i] - x[a]) <= 0:
                hull.pop()
            else:
                break
        hull.append(i)
    return hull
