r"""The Bellman recursion over cells that bounds a chain of samples from above (docs/bound.md,
*The relaxed DP*).

For a chain of ``L`` samples with reach sets ``A_i`` (cells), cell rewards ``U`` and the
relaxed max over moves ``Mx`` (:meth:`~trajopt.formulations.bound_cells.Cells.relaxed_max`),

.. math::
    B_{L-1} = U \text{ on } A_{L-1}, \qquad
    B_i = U + Mx(B_{i+1}) \text{ on } A_i \quad (-\infty \text{ off them}),

the recursion of :func:`trajopt.solvers.dp.bellman` with a reach set per step in place of its
fixed destination (the cells' rewards and moves do not fit its grid of nodes). The chain's
bound is ``max B_0`` or, when sample 0 is the start itself, ``C(start) + max B_1``. The
forward recursion ``F`` (the same moves: box distances are symmetric) gives each cell's
*potential*, ``max_i F_i + B_i - U``: the best relaxed chain through the cell, which says
where refining the rewards can lower the bound.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["ChainBound", "chain_bound"]

Array = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class ChainBound:
    """The relaxed DP of one chain.

    Attributes
    ----------
    value : float
        Its upper bound on the chain's sum (``-inf``: no relaxed chain exists).
    potential : (n, n)
        The best relaxed chain through each cell (``-inf`` through none).
    """

    value: float
    potential: Array


def chain_bound(
    rewards: Array,
    reach: NDArray[np.bool_],
    relaxed_max: Callable[[Array], Array],
    start_reward: float | None,
) -> ChainBound:
    """Backward and forward recursions over the cells for one chain.

    Parameters
    ----------
    rewards : (n, n)
        Upper bounds of the per-step objective over each cell.
    reach : (L, n, n) bool
        Reach set of each sample.
    relaxed_max
        ``values (n, n) -> (n, n)``, the max over each cell's relaxed moves.
    start_reward
        ``C(start)`` when sample 0 is the start itself (then ``reach[0]`` is not read).
    """
    n_samples = reach.shape[0]
    first = 0 if start_reward is None else 1
    if first == n_samples:  # one sample, the start
        return ChainBound(float(start_reward), np.full(rewards.shape, -np.inf))
    back = np.empty((n_samples, *rewards.shape))
    back[-1] = np.where(reach[-1], rewards, -np.inf)
    for i in range(n_samples - 2, first - 1, -1):
        back[i] = np.where(reach[i], rewards + relaxed_max(back[i + 1]), -np.inf)
    head = 0.0 if start_reward is None else start_reward
    value = head + float(back[first].max())
    fwd = np.where(reach[first], rewards + head, -np.inf)
    potential = fwd + back[first] - rewards
    for i in range(first + 1, n_samples):
        fwd = np.where(reach[i], rewards + relaxed_max(fwd), -np.inf)
        np.maximum(potential, fwd + back[i] - rewards, out=potential)
    return ChainBound(value, potential)
