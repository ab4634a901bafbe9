"""Bezier smoothing of a waypoint sequence (docs/model.md, *Bezier smoothing*; paper section 4).

The ``N + 1`` waypoints ``P_0 .. P_N`` of a trajectory of duration ``T`` are the
control points of the degree-``N`` Bezier curve

.. math::
    b(s) = \\sum_{i=0}^{N} B_{i,N}(s) P_i, \\qquad
    B_{i,N}(s) = \\binom{N}{i} s^i (1 - s)^{N-i}, \\qquad s = t / T,

flown at ``r(t) = b(t / T)``, whose velocity is

.. math::
    \\dot r(t) = \\frac{b'(s)}{T}
    = \\sum_{i=0}^{N-1} B_{i,N-1}(s) \\frac{N (P_{i+1} - P_i)}{T},

a Bezier curve whose control points are the waypoint steps divided by
``delta = T / N``. Both are convex combinations (the Bernstein weights are
non-negative and sum to one), so the curve stays in the convex hull of the
waypoints and its speed never exceeds the longest step over ``delta``: at most
``V_max`` for a feasible waypoint sequence.

The weights are computed in log space,
``log B = log C(N, i) + i log s + (N - i) log(1 - s)`` with ``log C`` from
:func:`scipy.special.gammaln`, then exponentiated and renormalised to sum to
one: no overflow of ``C(N, i)`` and no underflow of ``s^i`` up to (and far beyond)
``N = 300``. :func:`de_casteljau` is the classical recursive evaluation, kept as an
independent reference.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import gammaln, xlog1py, xlogy

from trajopt.errors import lookup
from trajopt.util.limits import EVAL_CHUNK_ELEMENTS

__all__ = [
    "SMOOTHERS",
    "BezierTrajectory",
    "bernstein_weights",
    "bezier_curve",
    "bezier_derivative",
    "de_casteljau",
    "get_smoother",
]


def bernstein_weights(s: ArrayLike, degree: int) -> NDArray[np.float64]:
    """Bernstein weights ``B_{i,n}(s)``, ``i = 0 .. n``, computed in log space.

    Parameters
    ----------
    s : (S,) array_like
        Curve parameters in ``[0, 1]`` (clipped).
    degree : int
        ``n >= 0``.

    Returns
    -------
    (S, n + 1) ndarray
        Non-negative weights; each row sums to one (renormalised). At ``s = 0`` and
        ``s = 1`` the row is exactly the first or last unit vector.
    """
    n = int(degree)
    if n < 0:
        raise ValueError(f"degree must be >= 0; got {degree!r}")
    ss = np.clip(np.atleast_1d(np.asarray(s, dtype=float)), 0.0, 1.0)[:, None]
    i = np.arange(n + 1, dtype=float)[None, :]
    log_binom = gammaln(n + 1.0) - gammaln(i + 1.0) - gammaln(n - i + 1.0)
    log_w = log_binom + xlogy(i, ss) + xlog1py(n - i, -ss)
    # Subtract each row's maximum before exponentiating: the largest weight becomes 1.
    w = np.exp(log_w - log_w.max(axis=1, keepdims=True))
    return w / w.sum(axis=1, keepdims=True)


def _weighted(s: ArrayLike, degree: int, q: NDArray[np.float64]) -> NDArray[np.float64]:
    """``bernstein_weights(s, degree) @ q`` a block of parameters at a time: the weights are
    ``(S, degree + 1)``, 230 MB for a 300-step path sampled every 0.05 s in one piece."""
    ss = np.atleast_1d(np.asarray(s, dtype=float))
    rows = max(1, EVAL_CHUNK_ELEMENTS // (int(degree) + 1))
    if ss.shape[0] <= rows:
        return bernstein_weights(ss, degree) @ q
    out = np.empty((ss.shape[0], q.shape[1]))
    for i in range(0, ss.shape[0], rows):
        out[i : i + rows] = bernstein_weights(ss[i : i + rows], degree) @ q
    return out


def bezier_curve(control: ArrayLike, s: ArrayLike) -> NDArray[np.float64]:
    """``b(s) = sum_i B_{i,N}(s) P_i`` for control points ``(N+1, d)``; returns ``(S, d)``."""
    p = np.asarray(control, dtype=float)
    return _weighted(s, p.shape[0] - 1, p)


def bezier_derivative(control: ArrayLike, s: ArrayLike) -> NDArray[np.float64]:
    """``b'(s) = N sum_{i<N} B_{i,N-1}(s) (P_{i+1} - P_i)``; returns ``(S, d)``.

    Zero for a single control point.
    """
    p = np.asarray(control, dtype=float)
    n = p.shape[0] - 1
    if n == 0:
        return np.zeros((np.atleast_1d(np.asarray(s)).shape[0], p.shape[1]))
    return _weighted(s, n - 1, n * np.diff(p, axis=0))


def de_casteljau(control: ArrayLike, s: ArrayLike) -> NDArray[np.float64]:
    """The Bezier curve by de Casteljau's recursion (O(N^2) per point, vectorised over s).

    ``P^{(r)}_i = (1 - s) P^{(r-1)}_i + s P^{(r-1)}_{i+1}``; ``b(s) = P^{(N)}_0``.

    Parameters
    ----------
    control : (N+1, d)
    s : (S,) array_like in ``[0, 1]``

    Returns
    -------
    (S, d) ndarray
    """
    p = np.asarray(control, dtype=float)
    ss = np.clip(np.atleast_1d(np.asarray(s, dtype=float)), 0.0, 1.0)[:, None, None]
    work = np.broadcast_to(p, (ss.shape[0], *p.shape)).copy()
    for r in range(p.shape[0] - 1, 0, -1):
        work = (1.0 - ss) * work[:, :r] + ss * work[:, 1 : r + 1]
    return work[:, 0]


@dataclass(frozen=True, eq=False)
class BezierTrajectory:
    """The Bezier curve of a waypoint sequence, flown over ``[0, T]``.

    Implements :class:`trajopt.motion.trajectory.Trajectory`: :attr:`waypoints` is the
    *curve* at ``t_i = i T / N`` (what the discrete metric reads), while
    :attr:`control_points` are the waypoints it smooths.

    Parameters
    ----------
    control_points : (N+1, 2) [m]
        The waypoints ``P_0 .. P_N`` at ``t_i = i T / N`` (e.g. the DP's); ``(N+1, 3)``
        with the height, ``(x, y, h)``, smoothed coordinate by coordinate.
    T : float [s]
        Duration.
    """

    control_points: NDArray[np.float64]
    T: float
    _waypoints: NDArray[np.float64] = field(init=False, repr=False)

    #: Its ``"type"`` in :meth:`to_dict`.
    type: ClassVar[str] = "bezier"

    def __post_init__(self) -> None:
        pts = np.array(self.control_points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] not in (2, 3) or pts.shape[0] < 2:  # 3: (x, y, h)
            raise ValueError(f"waypoints must have shape (N+1, 2) with N >= 1; got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ValueError("waypoints must be finite")
        if not (np.isfinite(self.T) and self.T > 0):
            raise ValueError(f"T must be a positive finite number of seconds; got {self.T!r}")
        pts.setflags(write=False)
        object.__setattr__(self, "control_points", pts)
        object.__setattr__(self, "T", float(self.T))
        n = pts.shape[0] - 1
        wp = bezier_curve(pts, np.arange(n + 1) / n)
        wp.setflags(write=False)
        object.__setattr__(self, "_waypoints", wp)

    def __reduce__(self) -> tuple[Any, ...]:
        # through the constructor: the copy's arrays are read-only too
        return type(self), (self.control_points, self.T)

    def to_dict(self) -> dict[str, Any]:
        """``{"type": "bezier", "T", "control_points"}``: what :meth:`from_dict` rebuilds it
        from exactly (the curve is a function of its control points)."""
        return {"type": self.type, "T": self.T, "control_points": self.control_points.tolist()}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> BezierTrajectory:
        """The curve :meth:`to_dict` wrote."""
        return cls(data["control_points"], data["T"])

    @property
    def n_steps(self) -> int:
        """N."""
        return self.control_points.shape[0] - 1

    @property
    def waypoints(self) -> NDArray[np.float64]:
        """The curve at ``t_i = i T / N``, ``(N+1, 2)`` [m], from ``P_0`` to ``P_N``."""
        return self._waypoints

    def sample(self, t: ArrayLike) -> NDArray[np.float64]:
        """Positions ``r(t) = b(t / T)``, ``(len(t), 2)`` [m], ``t`` clipped to ``[0, T]``."""
        tt = np.atleast_1d(np.asarray(t, dtype=float))
        return bezier_curve(self.control_points, tt / self.T)

    def velocity(self, t: ArrayLike) -> NDArray[np.float64]:
        """Velocity ``b'(t / T) / T``, ``(len(t), 2)`` [m/s], ``t`` clipped to ``[0, T]``."""
        tt = np.atleast_1d(np.asarray(t, dtype=float))
        return bezier_derivative(self.control_points, tt / self.T) / self.T

    def speed(self, t: ArrayLike) -> NDArray[np.float64]:
        """``|velocity(t)|``, ``(len(t),)`` [m/s]."""
        return np.linalg.norm(self.velocity(t), axis=1)


#: A smoother: ``(waypoints (N+1, 2) [m], T [s]) -> trajectory``.
Smoother = Callable[[NDArray[np.float64], float], BezierTrajectory]

#: Registry of trajectory smoothers, keyed by ``trajopt.solve(..., smooth=...)``.
SMOOTHERS: dict[str, Smoother] = {"bezier": BezierTrajectory}


def get_smoother(name: str) -> Smoother:
    """Look a smoother up by name; an unknown name lists the valid ones."""
    return lookup(SMOOTHERS, name, "smooth")
