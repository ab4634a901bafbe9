"""Per-step objectives ``C(r)`` of problem (3) and their registry (docs/model.md, *Objectives*).

Each per-step objective maps a rate matrix ``R`` of shape ``(P, K)`` [bps/Hz]
(one row per UAV position) to ``(P,)`` values. They are additive over time, so
``J = sum_{i<N} C(r_i)`` and the grid DP is exact for them.

Long-term variants act on the per-UE capacities ``c`` of shape ``(K,)``
(time-averaged rates); they are not additive over time.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import lookup

__all__ = ["LONGTERM_OBJECTIVES", "OBJECTIVES", "P5_LEVEL", "Objective", "get_objective"]

Array = NDArray[np.float64]

#: The tail level of the ``p5`` scheduler: the 5th percentile of the rates (and the level of
#: the CVaR that stands in for it in the smooth surrogate).
P5_LEVEL = 0.05


@dataclass(frozen=True)
class Objective:
    """A per-step objective.

    Attributes
    ----------
    name
        Registry key.
    per_step
        ``R (P, K) -> C (P,)``.
    description
        The formula, for summaries and docs.
    """

    name: str
    per_step: Callable[[Array], Array]
    description: str

    def __call__(self, rates: Array) -> Array:
        return self.per_step(np.atleast_2d(rates))


def _pf(rates: Array) -> Array:
    return np.log10(rates).sum(axis=-1)


def _sum(rates: Array) -> Array:
    return rates.sum(axis=-1)


def _p5(rates: Array) -> Array:
    return np.percentile(rates, 100.0 * P5_LEVEL, axis=-1)


#: Registry of the per-step objectives (the paper's schedulers).
OBJECTIVES: dict[str, Objective] = {
    "pf": Objective("pf", _pf, "proportional fair: sum_k log10 R_k"),
    "sum": Objective("sum", _sum, "sum rate: sum_k R_k"),
    "p5": Objective("p5", _p5, "5th percentile of R_k (linear interpolation)"),
}

#: Long-term objectives of the per-UE capacities ``c (K,)`` (beyond the paper).
LONGTERM_OBJECTIVES: dict[str, Callable[[Array], float]] = {
    "pf_longterm": lambda c: float(np.log10(c).sum()),
    "p5_longterm": lambda c: float(np.percentile(c, 100.0 * P5_LEVEL)),
}


def get_objective(name: str) -> Objective:
    """Look a per-step objective up by name; an unknown name lists the valid ones."""
    return lookup(OBJECTIVES, name, "objective")
