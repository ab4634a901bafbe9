r"""Exact longest paths on the arc graph of the grid under side rows, by label setting: the
start of the ``"mip"`` method when the problem has QoS floors, which the DP cannot hold.

The rows are ``K x <= B`` on the arcs (``K (R, E)``): a budget spends ``kappa_e`` on arc
``e``; a floor ``c_k >= q_k`` is ``-sum_e R_k(tail_e) x_e <= -N q_k``. A *label* at waypoint
``(i, g)`` is a path from the start: its reward ``v`` and what it has spent, ``s (R,)``.
Step by step every label is extended along the arcs out of its waypoint, and a new label
goes when

* no completion keeps the rows: ``s_j + \underline{K}_j(i, g) > B_j`` for some row
  (``\underline{K}_j`` the least to go, a longest path under ``-K_j``);
* no completion that keeps the rows reaches the incumbent ``z``:
  ``v + \min_{\lambda \in \Lambda} [F_\lambda(i, g) + \lambda^\top (B - s)] < z``, with
  ``F_\lambda`` the longest path to go under ``w - K^\top \lambda`` (every completion ``p``
  that keeps the rows has ``w(p) \le w(p) - \lambda^\top (K x_p - B + s)``), for a few
  ``\lambda \ge 0`` around the minimiser of the Lagrangian dual
  (:func:`~trajopt.formulations.mip_prune.multipliers`);
* another label at its waypoint dominates it: ``v' \ge v`` and ``s' \le s`` (exactly with
  one or two rows, by a running minimum and by divide and conquer; with more, against a
  few better labels only).

A row every completion keeps (``s_j + \overline{K}_j(i, g) \le B_j``, the most to go) no
longer tells labels apart: its ``s_j`` is set to the level ``B_j - \overline{K}_j(i, g)``
such labels share, so that they compare on the other rows. Each rule removes only labels
no optimal path needs, so the best label at the destination is an optimal path (ties: one
of them). A beam pass (the few labels of best bound at each waypoint) finds the incumbent
first.

Floors are added lazily: the rows solved are the budgets and, one per round, the floor the
current best path breaks most, until the best path keeps every floor (then it is optimal
for all of them, being optimal with fewer); most floors of a
:class:`~trajopt.problem.constraints.MinRate` on every UE never bind. The labels are capped
(:data:`LABEL_CAP`): beyond it the answer is "gave up" with the best path seen that keeps
every row, and the MIP solves the request from it.

On the paper's network (seed 0, T = 240 s) one binding floor, alone or in a MinRate on
every UE, takes 0.1-0.4 s and 14,000 to 53,000 labels, where the MIP alone needs 30 s to
minutes (branch and bound over the Lagrangian gap of the floor); two binding floors of the
three worst-served UEs at 0.03 bps/Hz take 10 s and 700,000 labels (the MIP alone: over a
minute, unproved); two floors and an energy budget exceed the cap (three rows, partial
dominance), and the MIP branches.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from trajopt.formulations.arcs import ArcSet
from trajopt.formulations.mip_prune import multipliers

__all__ = ["BEAM_WIDTH", "LABEL_CAP", "LabelPath", "best_path"]

#: Most labels made over all passes (about 10 s of work at paper scale; one binding floor
#: there needs at most 60,000, two 700,000).
LABEL_CAP = 1_000_000
#: Labels kept per waypoint by the beam pass that finds the incumbent.
BEAM_WIDTH = 4
#: With three rows or more, a label is compared with this many better ones at its waypoint
#: (a partial dominance test: it removes only dominated labels, not all of them).
DOMINANCE_WINDOW = 4
#: Most rounds of floors added to the rows.
MAX_ROUNDS = 8
#: Multiples of the dual minimiser ``lambda*`` whose bounds a label must pass.
LAMBDA_FACTORS = (0.0, 0.5, 0.8, 1.0, 1.25, 2.0)
#: Relative slack of the bound and feasibility tests (the rounding of sums of N terms).
LABEL_RTOL = 1e-9


@dataclass(frozen=True)
class LabelPath:
    """What :func:`best_path` found.

    Attributes
    ----------
    status : {"optimal", "infeasible", "gave up"}
        ``"infeasible"``: no path keeps the rows (a proof); ``"gave up"``: the labels
        exceeded :data:`LABEL_CAP` or the rounds :data:`MAX_ROUNDS`.
    arcs : (N,) int or None
        The optimal path, by its arcs; when the labels gave up, the best path seen that
        keeps every row (not proved optimal), if any.
    value : float
        Its reward ``w^T x`` (``-inf`` without a path).
    keep : (E,) bool or None
        The arcs of every optimal path the labels found (ties), the optimal one's among them.
    n_labels : int
        Labels created over every pass.
    rows : int
        Rows solved in the last pass (budgets and the floors added).
    """

    status: str
    arcs: NDArray[np.intp] | None
    value: float
    keep: NDArray[np.bool_] | None
    n_labels: int
    rows: int


def best_path(
    arcs: ArcSet,
    reward: NDArray[np.float64],
    cost: NDArray[np.float64],
    budget: NDArray[np.float64],
    lazy: NDArray[np.bool_],
) -> LabelPath:
    """The best path of the arc graph under ``cost x <= budget``.

    Parameters
    ----------
    arcs
        The arc graph (at least one arc).
    reward : (E,)
        ``w``.
    cost : (R, E)
        ``K``.
    budget : (R,)
        ``B`` (already with the slack the caller allows).
    lazy : (R,) bool
        Rows added only once a best path breaks them (the floors).
    """
    w = np.asarray(reward, dtype=float)
    k = np.asarray(cost, dtype=float).reshape(-1, w.shape[0])
    b = np.asarray(budget, dtype=float).reshape(-1)
    active = ~np.asarray(lazy, dtype=bool)
    free = _sweep(arcs, w, k[:0], b[:0], math.inf, None, -math.inf)
    assert free is not None and free.path_arcs is not None
    lazy = np.asarray(lazy, dtype=bool)
    active |= _worst(k, b, free.path_arcs, lazy)
    total, kept = free.n_labels, _Kept(w, k, b)
    kept.offer(free.path_arcs)
    for _ in range(MAX_ROUNDS):
        rows = np.flatnonzero(active)
        found = _solve(arcs, w, k[rows], b[rows], LABEL_CAP - total, kept)
        total += LABEL_CAP - total if found is None else found.n_labels
        if found is None:
            break
        if found.path_arcs is None:
            return LabelPath("infeasible", None, -math.inf, None, total, rows.size)
        broken = _worst(k, b, found.path_arcs, ~active)
        if not broken.any():
            value = float(w[found.path_arcs].sum())
            return LabelPath("optimal", found.path_arcs, value, found.keep, total, rows.size)
        active |= broken
    return LabelPath("gave up", kept.arcs, kept.value, None, total, int(active.sum()))


class _Kept:
    """The best path seen that keeps every row (an incumbent when the labels give up)."""

    def __init__(self, w: NDArray[np.float64], k: NDArray[np.float64],
                 b: NDArray[np.float64]) -> None:  # fmt: skip
        self.w, self.k, self.b = w, k, b
        self.arcs: NDArray[np.intp] | None = None
        self.value = -math.inf

    def offer(self, path_arcs: NDArray[np.intp] | None) -> None:
        if path_arcs is None or _breaks(self.k, self.b, path_arcs).any():
            return
        value = float(self.w[path_arcs].sum())
        if value > self.value:
            self.arcs, self.value = path_arcs, value


def _breaks(
    k: NDArray[np.float64], b: NDArray[np.float64], path_arcs: NDArray[np.intp] | None
) -> NDArray[np.bool_]:
    """``(R,)``: the rows a path (by its arcs) breaks."""
    if path_arcs is None:
        return np.zeros(b.shape, dtype=bool)
    return k[:, path_arcs].sum(axis=1) > b + LABEL_RTOL * np.abs(b)


def _worst(
    k: NDArray[np.float64], b: NDArray[np.float64], path_arcs: NDArray[np.intp],
    among: NDArray[np.bool_],
) -> NDArray[np.bool_]:  # fmt: skip
    """``(R,)``: the row of ``among`` the path breaks most, relative to its scale (none
    when it breaks none of them)."""
    over = (k[:, path_arcs].sum(axis=1) - b) / (np.abs(b) + 1e-300)
    out = np.zeros(b.shape, dtype=bool)
    hit = among & _breaks(k, b, path_arcs)
    if hit.any():
        out[np.flatnonzero(hit)[np.argmax(over[hit])]] = True
    return out


# ---------------------------------------------------------------------------- one pass
@dataclass(frozen=True)
class _Bounds:
    """What a label's tests read at each waypoint ``(N+1, G, ...)``: the least and most of
    each row to go, and the Lagrangian bounds of the rewards to go."""

    least: NDArray[np.float64]  # (N+1, G, R)
    most: NDArray[np.float64]  # (N+1, G, R)
    lams: NDArray[np.float64]  # (M, R)
    to_go: NDArray[np.float64]  # (M, N+1, G)

    @classmethod
    def of(
        cls, arcs: ArcSet, w: NDArray[np.float64], k: NDArray[np.float64], b: NDArray[np.float64]
    ) -> _Bounds:
        r = k.shape[0]
        shape = (arcs.n_steps + 1, arcs.n_nodes, r)
        least = most = np.zeros(shape)
        if r:
            _, lo = arcs.longest(-k.T, forward=False)
            _, hi = arcs.longest(k.T, forward=False)
            assert lo is not None and hi is not None
            least, most = -lo, hi
        star = multipliers(arcs, w, k, b)
        lams = np.array([f * star for f in LAMBDA_FACTORS]) if r else np.zeros((1, 0))
        to_go = np.stack([arcs.longest(w - lam @ k, forward=False)[1] for lam in lams])
        return cls(least, most, lams, to_go)


@dataclass(frozen=True)
class _Found:
    """The result of one pass: the best path's arcs (None: no label reached the end),
    the arcs of the best paths, and the labels made."""

    path_arcs: NDArray[np.intp] | None
    keep: NDArray[np.bool_] | None
    n_labels: int


def _solve(
    arcs: ArcSet, w: NDArray[np.float64], k: NDArray[np.float64], b: NDArray[np.float64],
    cap: int, kept: _Kept,
) -> _Found | None:  # fmt: skip
    """A beam pass for the incumbent, then the exact pass (None: over ``cap`` labels);
    ``kept`` is offered both paths."""
    bounds = _Bounds.of(arcs, w, k, b)
    beam = _sweep(arcs, w, k, b, cap, bounds, -math.inf, BEAM_WIDTH)
    if beam is None:
        return None
    kept.offer(beam.path_arcs)
    z = -math.inf if beam.path_arcs is None else float(w[beam.path_arcs].sum())
    exact = _sweep(arcs, w, k, b, cap - beam.n_labels, bounds, z)
    if exact is None:
        return None
    kept.offer(exact.path_arcs)
    return _Found(exact.path_arcs, exact.keep, beam.n_labels + exact.n_labels)


def _sweep(
    arcs: ArcSet, w: NDArray[np.float64], k: NDArray[np.float64], b: NDArray[np.float64],
    cap: float, bounds: _Bounds | None, z: float, beam: int | None = None,
) -> _Found | None:  # fmt: skip
    """One forward pass of labels (``bounds`` None: no rows, the plain longest path;
    ``beam``: keep that many per waypoint, by bound, instead of the exact tests)."""
    n_rows = k.shape[0]
    if bounds is None:
        bounds = _Bounds(*(np.zeros((arcs.n_steps + 1, arcs.n_nodes, 0)),) * 2,
                         np.zeros((1, 0)), arcs.longest(w, forward=False)[1][None])  # fmt: skip
    node = arcs.tail[:1].copy()
    val, spent = np.zeros(1), np.zeros((1, n_rows))
    history: list[tuple[NDArray[np.intp], NDArray[np.intp]]] = []
    made = 0
    for i in range(arcs.n_steps):
        parent, arc = _expand(arcs, i, node)
        head, v, s = arcs.head[arc], val[parent] + w[arc], spent[parent] + k[:, arc].T
        ub, ok = _tests(bounds, i + 1, head, v, s, b, z)
        s = np.where(s + bounds.most[i + 1, head] <= b, b - bounds.most[i + 1, head], s)
        keep = np.flatnonzero(ok)
        keep = keep[_best(head[keep], v[keep], s[keep], ub[keep], beam)]
        history.append((parent[keep], arc[keep]))
        node, val, spent = head[keep], v[keep], s[keep]
        made += keep.size
        if made > cap:
            return None
    if not node.size:
        return _Found(None, None, made)
    top = float(val.max())
    best = np.flatnonzero(val >= top - LABEL_RTOL * (abs(top) + 1.0))
    path, keep_arcs = _backtrack(history, int(np.argmax(val)), best, arcs.n_arcs)
    return _Found(path, keep_arcs, made)


def _expand(arcs: ArcSet, i: int, node: NDArray[np.intp]) -> tuple[NDArray[np.intp], ...]:
    """Every label (at ``node``) along every arc of step ``i`` out of its node: the label's
    index and the arc of each extension."""
    order, first, nodes, _ = arcs.by_tail(i)
    count = np.zeros(arcs.n_nodes, dtype=np.intp)
    start = np.zeros(arcs.n_nodes, dtype=np.intp)
    ends = np.r_[first[1:], order.size]
    count[nodes], start[nodes] = ends - first, first
    c = count[node]
    parent = np.repeat(np.arange(node.size), c)
    offset = np.arange(parent.size) - np.repeat(np.cumsum(c) - c, c)
    return parent, order[start[node][parent] + offset]


def _tests(
    bounds: _Bounds, i: int, head: NDArray[np.intp], v: NDArray[np.float64],
    s: NDArray[np.float64], b: NDArray[np.float64], z: float,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:  # fmt: skip
    """The bound of each new label at step ``i`` and whether it may still beat ``z`` on
    a path that keeps the rows."""
    slack = b[None, :] - s
    ok = np.all(slack - bounds.least[i, head] >= -LABEL_RTOL * (1.0 + np.abs(b)), axis=1)
    ub = v + np.min(bounds.to_go[:, i, head] + bounds.lams @ slack.T, axis=0)
    if math.isfinite(z):
        ok &= ub >= z - LABEL_RTOL * (abs(z) + 1.0)
    return ub, ok & np.isfinite(ub)


def _best(
    head: NDArray[np.intp], v: NDArray[np.float64], s: NDArray[np.float64],
    ub: NDArray[np.float64], beam: int | None,
) -> NDArray[np.intp]:  # fmt: skip
    """The labels kept (indices, grouped by waypoint): the ``beam`` of best bound at each,
    or the ones no other dominates (by the tests of the module docstring)."""
    # by waypoint, then best first (ties: least spent first, so that one label of equals
    # dominates the rest)
    spent = [] if beam is not None else [s[:, j] for j in range(s.shape[1] - 1, -1, -1)]
    order = np.lexsort((*spent, -(ub if beam is not None else v), head))
    h = head[order]
    first = np.r_[True, h[1:] != h[:-1]] if h.size else np.zeros(0, dtype=bool)
    gid = np.cumsum(first) - 1
    if beam is not None:
        rank = np.arange(h.size) - np.flatnonzero(first)[gid]
        return order[rank < beam]
    s, v = s[order], v[order]
    if s.shape[1] == 0:  # no rows: the best label at each waypoint
        return order[first]
    if s.shape[1] == 1:
        # one row: kept iff it spends less than every better label at its waypoint
        # (a running minimum per group, on exact integer ranks)
        _, rank = np.unique(-s[:, 0], return_inverse=True)
        key = gid.astype(np.int64) * (h.size + 1) + rank
        prev = np.r_[-1, np.maximum.accumulate(key)[:-1]]
        return order[first | (key > prev)]
    if s.shape[1] == 2:
        return order[~_dominated_2(gid, s)]
    keep = np.ones(h.size, dtype=bool)
    for o in range(1, DOMINANCE_WINDOW + 1):
        dom = (h[o:] == h[:-o]) & (v[:-o] >= v[o:]) & np.all(s[:-o] <= s[o:], axis=1)
        keep[o:] &= ~dom
    return order[keep]


def _dominated_2(gid: NDArray[np.intp], s: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Two rows: whether each label has an earlier one of its group (``gid``, sorted; within
    it best first) that spends no more on both, by divide and conquer over the order.

    At the level of half-size ``b`` the labels split into blocks of ``2 b``; a label in a
    block's right half is dominated by one of the left half with ``s_1' <= s_1`` and
    ``s_2' <= s_2``, found as a running minimum of ``s_2`` over the left half sorted by
    (group, ``s_1``). Every earlier label meets each later one at exactly one level;
    ``O(L log^2 L)``, on exact integer ranks of ``s``."""
    n = gid.size
    out = np.zeros(n, dtype=bool)
    if n < 2:
        return out
    _, r1 = np.unique(s[:, 0], return_inverse=True)
    _, r2 = np.unique(s[:, 1], return_inverse=True)
    span1, span2 = np.int64(r1.max() + 1), np.int64(r2.max() + 1)
    idx = np.arange(n, dtype=np.int64)
    n_groups = np.int64(gid[-1] + 1)
    b = 1
    while b < n:
        side = (idx // b) & 1
        seg = (idx // (2 * b)) * n_groups + gid  # (block, group)
        key = seg * span1 + r1
        left, right = np.flatnonzero(side == 0), np.flatnonzero(side == 1)
        order = left[np.argsort(key[left], kind="stable")]
        lk, lseg = key[order], seg[order]
        first = np.r_[True, lseg[1:] != lseg[:-1]]
        run = np.cumsum(first) - 1  # segment index, ascending: lower offsets later
        low = np.minimum.accumulate(r2[order] - run * span2) + run * span2
        pos = np.searchsorted(lk, key[right], side="right") - 1
        hit = pos >= 0
        pos = np.maximum(pos, 0)
        hit &= lseg[pos] == seg[right]
        out[right] |= hit & (low[pos] <= r2[right])
        b *= 2
    return out


def _backtrack(
    history: list[tuple[NDArray[np.intp], NDArray[np.intp]]], best: int,
    ties: NDArray[np.intp], n_arcs: int,
) -> tuple[NDArray[np.intp], NDArray[np.bool_]]:  # fmt: skip
    """The arcs of the final label ``best``, and the arcs of every label in ``ties``."""
    path = np.empty(len(history), dtype=np.intp)
    keep = np.zeros(n_arcs, dtype=bool)
    j, group = best, ties
    for i in range(len(history) - 1, -1, -1):
        parent, arc = history[i]
        path[i] = arc[j]
        keep[arc[group]] = True
        j, group = int(parent[j]), np.unique(parent[group])
    return path, keep
