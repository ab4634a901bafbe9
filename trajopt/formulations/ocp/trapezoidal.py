r"""Trapezoidal collocation: the defect and the quadrature of one interval.

.. math::
    x_{k+1} - x_k - \tfrac h2 (f_k + f_{k+1}) = 0, \qquad
    \int_0^T C\,dt \approx \sum_k \tfrac h2 (C(r_k) + C(r_{k+1})).

The flight between nodes is :func:`trajopt.motion.ocp_trajectory.interval_flown` (double
integrator: the exact flight under the acceleration ``(a_k + a_{k+1}) / 2``); the
programme is assembled by :mod:`trajopt.formulations.ocp.collocation`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from trajopt.motion.vehicles import Vehicle

__all__ = ["MIDPOINTS", "quadrature", "step"]

#: Trapezoidal collocation has no midpoint variables.
MIDPOINTS = False


def step(
    veh: Vehicle,
    h: float,
    xk: Sequence[Any],
    uk: Sequence[Any],
    xk1: Sequence[Any],
    uk1: Sequence[Any],
    um: Sequence[Any] | None = None,
) -> list[Any]:
    """``x_{k+1} - x_k`` the trapezoidal rule predicts: ``h/2 (f_k + f_{k+1})``."""
    fk = veh.rhs(xk, uk, ca.cos, ca.sin)
    fk1 = veh.rhs(xk1, uk1, ca.cos, ca.sin)
    return [0.5 * h * (a + b) for a, b in zip(fk, fk1, strict=True)]


def quadrature(n: int, h: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Times and weights [s] of the quadrature points: the nodes, ``h/2, h, ..., h, h/2``."""
    w = np.full(n + 1, h)
    w[[0, -1]] = h / 2
    return np.arange(n + 1) * h, w
