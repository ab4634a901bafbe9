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
        The best relaxed chain through each cell, at any sample (``-inf`` through none).
    reach : (L, n, n) bool
        The reach sets less the cells whose best relaxed chain at that sample is below
        ``floor`` (the reach sets themselves without one).
    """

    value: float
    potential: Array
    reach: NDArray[np.bool_]


def _window(mask: NDArray[np.bool_]) -> tuple[int, int, int, int] | None:
    """``(x0, x1, y0, y1)``: the bounding rectangle of ``mask``'s cells, None if empty."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return None
    return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1


def _union(a: tuple[int, int, int, int] | None,
           b: tuple[int, int, int, int] | None) -> tuple[slice, slice] | None:  # fmt: skip
    if a is None or b is None:  # nothing to move to, or nothing to move from
        return None
    return slice(min(a[0], b[0]), max(a[1], b[1])), slice(min(a[2], b[2]), max(a[3], b[3]))


def _sweep(
    rewards: Array, reach: NDArray[np.bool_], relaxed_max: Callable[[Array], Array],
    order: range, seed: Array, windows: list[tuple[int, int, int, int] | None], step: int,
) -> Array:  # fmt: skip
    """One recursion over the samples of ``order`` (backward, ``step = +1`` from the next
    sample; forward, ``step = -1`` from the previous), from ``seed`` on its first sample. Each
    sample's max over moves runs on the rectangle holding both samples' reach sets: every
    value beyond it is ``-inf`` in the one and unused in the other."""
    out = np.full((reach.shape[0], *rewards.shape), -np.inf)
    first = order[0]
    out[first] = seed
    for i in order[1:]:
        w = _union(windows[i], windows[i + step])
        if w is None:
            continue
        moved = relaxed_max(out[i + step][w])
        out[i][w] = np.where(reach[i][w], rewards[w] + moved, -np.inf)
    return out


def chain_bound(
    rewards: Array,
    reach: NDArray[np.bool_],
    relaxed_max: Callable[[Array], Array],
    start_reward: float | None,
    floor: float | None = None,
) -> ChainBound:
    """Backward and forward recursions over the cells for one chain.

    Parameters
    ----------
    rewards : (n, n)
        Upper bounds of the per-step objective over each cell.
    reach : (L, n, n) bool
        Reach set of each sample.
    relaxed_max
        ``values -> same shape``, the max over each cell's relaxed moves (on any rectangle of
        cells, the cells beyond it taken as ``-inf``).
    start_reward
        ``C(start)`` when sample 0 is the start itself (then ``reach[0]`` is not read).
    floor
        A value some feasible chain reaches: a cell whose best relaxed chain at a sample is
        below it holds no better chain (nor will after any refinement, which only lowers
        the rewards), and leaves that sample's reach set in :attr:`ChainBound.reach`.
    """
    n_samples = reach.shape[0]
    first = 0 if start_reward is None else 1
    if first == n_samples:  # one sample, the start
        return ChainBound(float(start_reward), np.full(rewards.shape, -np.inf), reach)
    windows = [_window(reach[i]) if i >= first else None for i in range(n_samples)]
    head = 0.0 if start_reward is None else start_reward
    back = _sweep(rewards, reach, relaxed_max, range(n_samples - 1, first - 1, -1),
                  np.where(reach[-1], rewards, -np.inf), windows, 1)  # fmt: skip
    value = head + float(back[first].max())
    fwd = _sweep(rewards, reach, relaxed_max, range(first, n_samples),
                 np.where(reach[first], rewards + head, -np.inf), windows, -1)  # fmt: skip
    through = fwd + back - rewards  # (L, n, n): the best relaxed chain through (i, cell)
    through[:first] = -np.inf
    pruned = reach if floor is None else reach & (through >= floor)
    if first:
        pruned[0] = reach[0]
    return ChainBound(value, through.max(axis=0), pruned)
