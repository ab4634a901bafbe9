r"""Hermite-Simpson collocation (compressed form): the defect and the quadrature of one interval.

.. math::
    x_m = \tfrac12 (x_k + x_{k+1}) + \tfrac h8 (f_k - f_{k+1}), \quad
    x_{k+1} - x_k - \tfrac h6 \big(f_k + 4 f(x_m, u_m) + f_{k+1}\big) = 0,

    \int_0^T C\,dt \approx \sum_k \tfrac h6 \big(C(r_k) + 4 C(r_m) + C(r_{k+1})\big),

controls at the nodes and midpoints (quadratic in between), ``r_m`` the flown position at
the midpoint (:func:`trajopt.motion.ocp_trajectory.interval_flown`); assembled by
:mod:`trajopt.formulations.ocp.collocation`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from trajopt.motion.vehicles import Vehicle

__all__ = ["MIDPOINTS", "quadrature", "step"]

#: Hermite-Simpson has midpoint controls (and, for p5, midpoint auxiliaries).
MIDPOINTS = True


def step(
    veh: Vehicle,
    h: float,
    xk: Sequence[Any],
    uk: Sequence[Any],
    xk1: Sequence[Any],
    uk1: Sequence[Any],
    um: Sequence[Any] | None = None,
) -> list[Any]:
    """``x_{k+1} - x_k`` Simpson's rule predicts, through the Hermite midpoint state."""
    fk = veh.rhs(xk, uk, ca.cos, ca.sin)
    fk1 = veh.rhs(xk1, uk1, ca.cos, ca.sin)
    xm = [0.5 * (a + b) + h / 8 * (c - e) for a, b, c, e in zip(xk, xk1, fk, fk1, strict=True)]
    fm = veh.rhs(xm, um, ca.cos, ca.sin)
    return [h / 6 * (a + 4 * m + b) for a, m, b in zip(fk, fm, fk1, strict=True)]


def quadrature(n: int, h: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Times and weights [s]: the nodes (``h/6`` at the ends, ``h/3`` inside), then the
    midpoints (``2h/3``)."""
    wn = np.full(n + 1, h / 3)
    wn[[0, -1]] = h / 6
    times = np.concatenate([np.arange(n + 1) * h, (np.arange(n) + 0.5) * h])
    return times, np.concatenate([wn, np.full(n, 2 * h / 3)])
