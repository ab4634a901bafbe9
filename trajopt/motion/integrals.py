r"""Integrals over a trajectory as flown: ``\int_0^T f(|v(t)|^2) dt``.

Straight segments flown at constant speed (:class:`~trajopt.motion.trajectory.PiecewiseLinear`)
have a constant speed per segment, so the integral is a closed-form sum; any other trajectory
is integrated with its own ``velocity`` by composite Gauss-Legendre quadrature
(:data:`QUADRATURE`), the panel edges on its waypoint times so that no panel straddles a
seam. The arc length (``f = sqrt``) and the propulsion energy (``f = P``,
:mod:`trajopt.motion.energy`) are both such integrals.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from trajopt.motion.fleet_path import FleetPath
from trajopt.motion.trajectory import PiecewiseLinear, Trajectory

__all__ = ["QUADRATURE", "arc_length", "quadrature_rule", "time_integral", "time_integrals"]

#: Gauss-Legendre rule of :func:`time_integral` on smooth trajectories: nodes per panel and
#: the longest panel [s]. On the paper's Bezier curves (speed a polynomial of degree N - 1)
#: 8 nodes per second agree with 16 nodes per 0.25 s to about 1e-12 relative.
QUADRATURE: tuple[int, float] = (8, 1.0)

#: Central-difference step, as a share of the mission, of a trajectory without ``velocity``
#: (1e-7 of 240 s: truncation ~1e-11 of the speed, rounding ~1e-9 m/s on kilometre positions).
FD_STEP = 1e-7

F = Callable[[NDArray[np.float64]], NDArray[np.float64]]


def time_integral(trajectory: Trajectory, f_of_v2: F) -> float:
    r"""``\int_0^T f(|v(t)|^2) dt`` for a trajectory as flown (:func:`time_integrals`)."""
    return time_integrals(trajectory, (f_of_v2,))[0]


def time_integrals(trajectory: Trajectory, fs: tuple[F, ...]) -> tuple[float, ...]:
    r"""``\int_0^T f(|v(t)|^2) dt`` for each ``f`` of ``fs``, from one pass over the speed.

    Parameters
    ----------
    trajectory
        Straight segments are summed exactly; any other trajectory is integrated with its
        ``velocity(t)``, or central differences of ``sample(t)`` if it has none.
    fs
        Elementwise functions of the squared speed [m^2/s^2].

    A fleet's (:class:`~trajopt.motion.fleet_path.FleetPath`) are the sums over its UAVs.
    """
    if isinstance(trajectory, FleetPath):
        each = [time_integrals(m, fs) for m in trajectory.members]
        return tuple(float(sum(col)) for col in zip(*each, strict=True))
    if isinstance(trajectory, PiecewiseLinear):
        d = np.diff(trajectory.points, axis=0)
        dt = trajectory.T / trajectory.n_steps
        v2 = np.einsum("ij,ij->i", d, d) / dt**2
        return tuple(float(np.sum(f(v2)) * dt) for f in fs)
    velocity = getattr(trajectory, "velocity", None) or _differenced(trajectory)
    t, weights = quadrature_rule(trajectory.T, trajectory.waypoints.shape[0] - 1)
    v = np.asarray(velocity(t.ravel()), dtype=float)
    v2 = np.einsum("ij,ij->i", v, v)
    return tuple(float(np.sum(weights * np.asarray(f(v2)).reshape(t.shape))) for f in fs)


def quadrature_rule(T: float, n_steps: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    r"""The nodes ``t`` and weights ``w`` [s], both ``(P, n)``, of :func:`time_integrals` on a
    smooth trajectory of duration ``T`` [s] with ``n_steps`` waypoint steps:
    ``\int_0^T f dt ~ sum(w * f(t))``, ``n`` = :data:`QUADRATURE`'s nodes on each of the
    ``P`` panels (at most its longest, edges on the waypoint times). A transcription that
    writes an integral with these nodes computes what the exact check of it computes.
    """
    n_nodes, longest = QUADRATURE
    per = max(1, math.ceil(T / n_steps / longest - 1e-12))
    edges = np.linspace(0.0, T, n_steps * per + 1)
    x, w = np.polynomial.legendre.leggauss(n_nodes)
    half = 0.5 * np.diff(edges)
    t = (0.5 * (edges[:-1] + edges[1:]))[:, None] + half[:, None] * x[None, :]
    return t, half[:, None] * w[None, :]


def _differenced(trajectory: Trajectory) -> F:
    """A velocity by central differences of ``sample`` (a trajectory that states none):
    steps of :data:`FD_STEP` of the mission, one-sided at its ends."""
    h = FD_STEP * trajectory.T

    def velocity(t: NDArray[np.float64]) -> NDArray[np.float64]:
        lo = np.clip(t - h, 0.0, trajectory.T)
        hi = np.clip(t + h, 0.0, trajectory.T)
        d = np.asarray(trajectory.sample(hi)) - np.asarray(trajectory.sample(lo))
        return d / (hi - lo)[:, None]

    return velocity


def arc_length(trajectory: Trajectory) -> float:
    """The length [m] of the path as flown, ``int_0^T |v(t)| dt``."""
    return time_integral(trajectory, np.sqrt)
