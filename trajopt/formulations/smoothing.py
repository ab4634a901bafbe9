r"""The smoothing's parameters, shared by every continuous formulation.

The continuation schedule of the surrogate's sharpness ``beta`` [1/dB], the temperature of
the ``p5`` hinge, and the frozen-rank weights of the percentile's local model
(``docs/surrogates.md``). Plain NumPy: the CasADi and the CVXPY formulations both read them.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from trajopt.problem.objectives import P5_LEVEL
from trajopt.problem.problem import Problem

__all__ = ["DEFAULT_BETAS", "TAU_SCALE", "rank_weights"]

#: Default continuation schedules of ``beta`` [1/dB], per objective (soft to sharp).
DEFAULT_BETAS: dict[str, tuple[float, ...]] = {
    "pf": (0.5, 2.0, 8.0),
    "sum": (0.5, 2.0, 8.0),
    "p5": (0.5, 2.0, 8.0),
}
#: Softplus temperature of the p5 hinge [bps/Hz] is ``TAU_SCALE / beta``.
TAU_SCALE = 0.01


def rank_weights(problem: Problem, wp: NDArray[np.float64]) -> NDArray[np.float64]:
    """Frozen-rank weights ``(N, K)`` of the 5th percentile at waypoints ``wp``.

    ``numpy.percentile(R, 5)`` with linear interpolation is ``(1 - f) R_(j) + f R_(j+1)``
    over the sorted rates, ``q = P5_LEVEL (K - 1)``, ``j = floor(q)``, ``f = q - j``. Holding
    the ranks of the exact rates at ``wp`` fixed, ``sum_k a_ik R_k`` is the percentile
    at ``r_i`` and a smooth function of the rates nearby.
    """
    rates = problem.channel.rates(wp[:-1])  # (N, K)
    n, k = rates.shape
    order = np.argsort(rates, axis=1, kind="stable")
    q = P5_LEVEL * (k - 1)
    j = math.floor(q)
    f = q - j
    a = np.zeros((n, k))
    rows = np.arange(n)
    a[rows, order[:, j]] = 1.0 - f
    if j + 1 < k:
        a[rows, order[:, j + 1]] += f
    return a
