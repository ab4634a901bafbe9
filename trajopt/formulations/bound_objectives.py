r"""Upper bounds of the per-step objective over a box of UAV positions (docs/bound.md,
*The objective over a box*), from the :class:`~trajopt.formulations.bound_links.LinkBounds`.

*Per UE* (every objective): at a point of the box, UE ``k`` on the UAV has a rate at most
``log2(1 + uav_sir_k) / n_uav``, ``n_uav`` at least the UEs certainly on the UAV (plus ``k``
itself when undecided); on its MBS ``m`` at most ``log2(1 + mbs_sir_k) / n_m``, ``n_m`` at
least those certainly on ``m`` (plus ``k`` when undecided, plus the UAV's slot when ``m``
is certainly ``m*``); undecided, the larger of the two. The built-in per-step objectives
(``pf``, ``sum``, ``p5``) are non-decreasing in every rate, so each is bounded by its value
at these rates (a percentile of upper bounds bounds the percentile).

*Sharper* for ``pf``: the association is maximised over exactly. With ``alpha_k``,
``beta_k`` the ``log10 log2(1 + SIR)`` bounds on the UAV and on the MBS,

.. math::
    C \le \max_{A_0 \subseteq A \subseteq A_0 \cup U} \sum_{k \in A} \alpha_k
        + \sum_{k \notin A} \beta_k - \psi(|A|) - \sum_m c_m(|G_m \setminus A|),

``c_m(n) = n \log_{10}(n + o_m)`` (``o_m = 1`` for the UAV's slot at ``m = m*``) convex, so
for a given ``|A|`` the best choice takes the largest marginals of the groups greedily, and
the maximum over ``|A|`` is exhaustive (``psi(n) = n log10 n``, or ``n log10`` of the relay's
divisor). With backhaul, the maximum is also over the possible ``m*``. For ``sum``: the
smaller of the per-UE bound and the sum over cells of each cell's largest possible mean.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from trajopt.formulations.bound_links import LinkBounds
from trajopt.model.backhaul import ShareRule
from trajopt.problem.objectives import OBJECTIVES, Objective

__all__ = [
    "OBJECTIVE_BOUNDS",
    "bounded_name",
    "objective_upper",
    "pf_upper",
    "rate_upper",
    "sum_upper",
]

Array = NDArray[np.float64]


def _count(mask: NDArray[np.bool_], group: NDArray[np.intp], n_mbs: int) -> NDArray[np.int64]:
    """``(B, M)``: how many UEs of each group the mask holds, per box."""
    order = np.argsort(group, kind="stable")
    sizes = np.bincount(group, minlength=n_mbs)
    out = np.zeros((mask.shape[0], n_mbs), dtype=np.int64)
    filled = np.flatnonzero(sizes)
    if mask.shape[0] and filled.size:
        starts = (np.cumsum(sizes) - sizes)[filled]
        out[:, filled] = np.add.reduceat(mask[:, order].astype(np.int64), starts, axis=1)
    return out


def _slot_certain(lb: LinkBounds) -> NDArray[np.bool_]:
    """``(B, M)``: ``m`` is ``m*`` at every point of the box (the only candidate)."""
    return lb.slot & (lb.slot.sum(axis=1, keepdims=True) == 1)


def _relay_cell_lo(lb: LinkBounds, n_m0: NDArray[np.int64]) -> NDArray[np.int64]:
    """``(B,)``: a lower bound on ``N_cell(m*)``, one slot plus the UEs certainly on ``m*``."""
    big = np.iinfo(np.int64).max // 4
    return 1 + np.min(np.where(lb.slot, n_m0, big), axis=1)


def _uav_divisor(lb: LinkBounds, n_uav: NDArray[np.int64], n_m0: NDArray[np.int64]) -> NDArray:
    """The divisor of a UE on the UAV, given ``n_uav (B, K)`` UEs on it, at least."""
    n = np.maximum(n_uav, 1)
    if lb.share is None:
        return n
    cell = np.broadcast_to(_relay_cell_lo(lb, n_m0)[:, None], n.shape)
    return lb.share(cell, n)


def rate_upper(lb: LinkBounds) -> Array:
    """``(B, K)`` [bps/Hz]: an upper bound on every UE's rate over each box (per UE)."""
    und = lb.undecided.astype(np.int64)
    n_m0 = _count(lb.on_mbs, lb.group, lb.n_mbs)
    n_uav = lb.on_uav.sum(axis=1)[:, None] + und
    n_mbs = n_m0[:, lb.group] + und + _slot_certain(lb)[:, lb.group]
    r_uav = np.log2(1.0 + lb.uav_sir) / _uav_divisor(lb, n_uav, n_m0)
    r_mbs = np.log2(1.0 + lb.mbs_sir) / np.maximum(n_mbs, 1)
    return np.where(lb.on_uav, r_uav, np.where(lb.on_mbs, r_mbs, np.maximum(r_uav, r_mbs)))


def _xlog(n: NDArray, inside: NDArray) -> Array:
    """``n log10(inside)``, 0 where ``n = 0`` (``inside >= 1`` wherever ``n >= 1``)."""
    return n * np.log10(np.maximum(inside, 1))


def _segments(key: NDArray[np.int64]) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """For a sorted ``key``: the start of each run of equal keys, and each element's rank in
    its run (1-based)."""
    starts = np.flatnonzero(np.concatenate([[True], key[1:] != key[:-1]]))
    lengths = np.diff(np.concatenate([starts, [key.size]]))
    return starts, np.arange(key.size) - np.repeat(starts, lengths) + 1


def _pf_greedy(
    lb: LinkBounds,
    alpha: Array,
    beta: Array,
    offsets: NDArray[np.int64],
    relay_cost: Callable[[NDArray[np.int64], NDArray[np.intp]], Array],
) -> Array:
    """``(B,)``: the exact maximum over the associations of the module docstring's bound.

    ``offsets (B, M)`` is ``o_m`` (the UAV's slot); ``relay_cost(n, rows)`` is ``psi(n)``
    for counts ``n`` of the boxes ``rows`` (flat arrays). The undecided UEs are handled as
    a flat list, sorted by box, group and decreasing gain: ``O(B K + U log U)`` for ``U``
    undecided pairs.
    """
    und = lb.undecided
    n_m0 = _count(lb.on_mbs, lb.group, lb.n_mbs)
    n_all = n_m0 + _count(und, lb.group, lb.n_mbs)  # (B, M): every UE not certainly on the UAV
    n_uav0 = lb.on_uav.sum(axis=1)
    rows_all = np.arange(alpha.shape[0])
    base = np.where(lb.on_uav, alpha, beta).sum(axis=1) - _xlog(n_all, n_all + offsets).sum(1)
    best = -relay_cost(n_uav0, rows_all)  # u = 0: no undecided UE on the UAV
    rb, kb = np.nonzero(und)
    if rb.size:
        grp = lb.group[kb]
        gain = alpha[rb, kb] - beta[rb, kb]
        order = np.lexsort((-gain, grp, rb))
        rb, grp, gain = rb[order], grp[order], gain[order]
        _, rank = _segments(rb * lb.n_mbs + grp)
        n_g, o_g = n_all[rb, grp], offsets[rb, grp]
        left = n_g - rank  # in the group once the first ``rank`` of its undecided have left
        marginal = gain + _xlog(left + 1, left + 1 + o_g) - _xlog(left, left + o_g)
        order = np.lexsort((-marginal, rb))
        rb, marginal = rb[order], marginal[order]
        starts, u = _segments(rb)
        total = np.cumsum(marginal)
        prefix = total - np.repeat(total[starts] - marginal[starts], np.diff(
            np.concatenate([starts, [rb.size]])))  # fmt: skip
        value = prefix - relay_cost(n_uav0[rb] + u, rb)
        np.maximum.at(best, rb, value)
    return base + best


def pf_upper(lb: LinkBounds) -> Array:
    """``(B,)``: the sharper bound of ``pf = sum_k log10 R_k`` over each box."""
    with np.errstate(divide="ignore"):
        alpha = np.log10(np.log2(1.0 + lb.uav_sir))
        beta = np.log10(np.log2(1.0 + lb.mbs_sir))
    n_boxes = alpha.shape[0]
    if lb.share is None:
        zero = np.zeros((n_boxes, lb.n_mbs), dtype=np.int64)
        return _pf_greedy(lb, alpha, beta, zero, lambda n, rows: _xlog(n, n))
    n_m0 = _count(lb.on_mbs, lb.group, lb.n_mbs)
    out = np.full(n_boxes, -np.inf)
    for m in range(lb.n_mbs):  # the UAV's MBS m* = m; MBSs are few
        rows = np.flatnonzero(lb.slot[:, m])
        if rows.size == 0:
            continue
        sub = _rows(lb, rows)
        offsets = np.zeros((rows.size, lb.n_mbs), dtype=np.int64)
        offsets[:, m] = 1
        cell = 1 + n_m0[rows, m]
        share = lb.share

        def cost(n: NDArray[np.int64], at: NDArray[np.intp], cell: NDArray = cell,
                 share: ShareRule = share) -> Array:  # fmt: skip
            return _xlog(n, share(cell[at], np.maximum(n, 1)))

        out[rows] = np.maximum(out[rows], _pf_greedy(sub, alpha[rows], beta[rows], offsets, cost))
    return out


def _rows(lb: LinkBounds, rows: NDArray[np.intp]) -> LinkBounds:
    """The bounds of the boxes ``rows`` only."""
    return LinkBounds(
        lb.uav_sir[rows], lb.mbs_sir[rows], lb.on_uav[rows], lb.on_mbs[rows], lb.group,
        lb.slot[rows], lb.share,
    )  # fmt: skip


def _best_mean(values: Array, certain: NDArray[np.bool_], optional: NDArray[np.bool_]) -> Array:
    """``(B,)``: the largest mean of ``values`` over a set holding every ``certain`` element
    and any ``optional`` ones (0 for the empty set, allowed when nothing is certain)."""
    s0 = np.where(certain, values, 0.0).sum(axis=1)
    n0 = certain.sum(axis=1)
    extra = -np.sort(-np.where(optional, values, -np.inf), axis=1)
    cum = np.concatenate([np.zeros((values.shape[0], 1)), np.cumsum(np.where(
        np.isfinite(extra), extra, 0.0), axis=1)], axis=1)  # fmt: skip
    j = np.arange(cum.shape[1])[None, :]
    size = n0[:, None] + j
    ok = (j <= optional.sum(axis=1)[:, None]) & (size >= 1)
    mean = np.where(ok, (s0[:, None] + cum) / np.maximum(size, 1), -np.inf)
    return np.maximum(mean.max(axis=1), np.where(n0 == 0, 0.0, -np.inf))


def sum_upper(lb: LinkBounds) -> Array:
    """``(B,)``: the bound of ``sum = sum_k R_k`` over each box, the smaller of the per-UE one
    and (without backhaul) the sum over the cells of each cell's largest possible mean."""
    per_ue = rate_upper(lb).sum(axis=1)
    if lb.share is not None:
        return per_ue
    und = lb.undecided
    cells = _best_mean(np.log2(1.0 + lb.uav_sir), lb.on_uav, und)
    b = np.log2(1.0 + lb.mbs_sir)
    for m in range(lb.n_mbs):  # MBSs are few
        mine = (lb.group == m)[None, :]
        cells = cells + _best_mean(b, lb.on_mbs & mine, und & mine)
    return np.minimum(per_ue, cells)


def _per_ue(name: str) -> Callable[[LinkBounds], Array]:
    law = OBJECTIVES[name].per_step
    assert law is not None

    def bound(lb: LinkBounds) -> Array:
        return law(rate_upper(lb))

    return bound


#: Upper bound of each built-in per-step objective over boxes, keyed by its name:
#: ``LinkBounds -> (B,)``.
OBJECTIVE_BOUNDS: dict[str, Callable[[LinkBounds], Array]] = {
    "pf": pf_upper,
    "sum": sum_upper,
    "p5": _per_ue("p5"),
}


def bounded_name(objective: Objective) -> str | None:
    """The key of :data:`OBJECTIVE_BOUNDS` whose law ``objective`` computes per step (its own,
    or its base's under an energy penalty), or None."""
    for name in OBJECTIVE_BOUNDS:
        if objective.per_step is not None and objective.per_step is OBJECTIVES[name].per_step:
            return name
    return None


def objective_upper(name: str, lb: LinkBounds) -> Array:
    """``(B,)``: the upper bound of objective ``name`` over every box of ``lb``."""
    return OBJECTIVE_BOUNDS[name](lb)
