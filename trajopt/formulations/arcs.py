"""The time-expanded arc graph of the grid problem, pruned to the arcs that can lie on a
start -> destination path of ``N`` steps: what the MIP's variables index."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from trajopt.formulations.grid import Grid

__all__ = ["ArcSet"]


@dataclass(frozen=True, eq=False)
class ArcSet:
    """The arcs of the time-expanded grid that lie on a start -> destination path.

    Attributes
    ----------
    n_steps : int
        N.
    n_nodes : int
        G, nodes of the grid.
    n_full : int
        Arcs of the unpruned time-expanded graph (moves that stay on the grid).
    step, tail, head, action : (E,) int
        Arc ``e`` goes from waypoint ``(step[e], tail[e])`` to ``(step[e] + 1, head[e])``
        by ``grid.actions[action[e]]``. Sorted by step.
    length : (E,) [m]
        Length of each move.
    hover : (E,) bool
        Whether the move is the hover.
    incidence : (V, E) sparse
        ``D``: +1 where an arc leaves a waypoint, -1 where it enters one (V alive waypoints).
    rhs : (V,)
        ``b``: +1 at the start waypoint, -1 at the destination waypoint.
    visits : (G, E) sparse
        ``V[g, e] = 1`` if arc ``e`` leaves grid node ``g``.
    """

    n_steps: int
    n_nodes: int
    n_full: int
    step: NDArray[np.intp]
    tail: NDArray[np.intp]
    head: NDArray[np.intp]
    action: NDArray[np.intp]
    length: NDArray[np.float64]
    hover: NDArray[np.bool_]
    incidence: sp.csr_matrix
    rhs: NDArray[np.float64]
    visits: sp.csr_matrix
    _keys: NDArray[np.int64] = field(repr=False, default_factory=lambda: np.zeros(0, np.int64))
    _order: NDArray[np.intp] = field(repr=False, default_factory=lambda: np.zeros(0, np.intp))

    @property
    def n_arcs(self) -> int:
        """E."""
        return int(self.step.shape[0])

    @classmethod
    def build(
        cls,
        grid: Grid,
        n_steps: int,
        start: int,
        destination: int,
        forbidden: Sequence[int] | None = None,
    ) -> ArcSet:
        """Prune the time-expanded graph to the arcs on some feasible path.

        Parameters
        ----------
        grid
            The DP's grid (nodes and moves).
        n_steps
            N.
        start, destination
            Node indices.
        forbidden
            Nodes no waypoint may occupy (no-fly cells).

        Notes
        -----
        Forward reachability ``F_{i+1} = nb(F_i)`` from ``F_0 = {start}`` and backward
        ``B_i = {g : nb(g) \\cap B_{i+1} \\ne \\emptyset}`` from ``B_N = {destination}``,
        both restricted to allowed nodes, vectorised over nodes (one gather per step);
        an arc survives iff its tail is in ``F_i \\cap B_i`` and its head in
        ``F_{i+1} \\cap B_{i+1}``. The result may have no arc (no feasible path).
        """
        g_n, n = grid.n_nodes, int(n_steps)
        nb = grid.neighbours  # (G, A), G = off the grid
        allowed = np.ones(g_n + 1, dtype=bool)
        allowed[g_n] = False
        if forbidden is not None and len(forbidden):
            allowed[np.asarray(forbidden, dtype=np.intp)] = False
        fwd = np.zeros((n + 1, g_n + 1), dtype=bool)
        fwd[0, start] = allowed[start]
        for i in range(n):
            fwd[i + 1, nb[fwd[i, :g_n]].ravel()] = True
            fwd[i + 1] &= allowed
        bwd = np.zeros((n + 1, g_n + 1), dtype=bool)
        bwd[n, destination] = allowed[destination]
        for i in range(n - 1, -1, -1):
            bwd[i, :g_n] = bwd[i + 1][nb].any(axis=1) & allowed[:g_n]
        alive = fwd & bwd  # (N+1, G+1), column G always False
        mask = alive[:n, :g_n, None] & alive[1:, :][:, nb]  # (N, G, A)
        step, tail, action = np.nonzero(mask)
        head = nb[tail, action]
        e = step.shape[0]
        moves = grid.actions[action]
        length = grid.spacing * np.hypot(moves[:, 0], moves[:, 1])
        hover = np.all(moves == 0, axis=1)
        # Compact numbering of the alive waypoints (i, g).
        vid = np.full((n + 1) * (g_n + 1), -1, dtype=np.intp)
        flat_alive = np.flatnonzero(alive.ravel())
        vid[flat_alive] = np.arange(flat_alive.size)
        t_id = vid[step * (g_n + 1) + tail]
        h_id = vid[(step + 1) * (g_n + 1) + head]
        cols = np.arange(e)
        incidence = sp.csr_matrix(
            (
                np.concatenate([np.ones(e), -np.ones(e)]),
                (np.concatenate([t_id, h_id]), np.concatenate([cols, cols])),
            ),
            shape=(flat_alive.size, e),
        )
        rhs = np.zeros(flat_alive.size)
        if e:
            rhs[vid[start]] = 1.0
            rhs[vid[n * (g_n + 1) + destination]] = -1.0
        visits = sp.csr_matrix((np.ones(e), (tail, cols)), shape=(g_n, e))
        n_full = int(n * np.count_nonzero(nb < g_n))
        keys = cls._key(step, tail, head, g_n)
        order = np.argsort(keys, kind="stable")
        arrays = (step, tail, head, action, length, hover, rhs, keys, order)
        for arr in arrays:
            arr.setflags(write=False)
        return cls(n, g_n, n_full, *arrays[:6], incidence, rhs, visits, keys[order], order)

    @staticmethod
    def _key(
        step: NDArray[np.intp], tail: NDArray[np.intp], head: NDArray[np.intp], g_n: int
    ) -> NDArray[np.int64]:
        return (step.astype(np.int64) * (g_n + 1) + tail) * (g_n + 1) + head

    def indicator(self, path: ArrayLike) -> NDArray[np.float64] | None:
        """``x`` of a node path ``(N+1,)``, or None if one of its arcs was pruned."""
        p = np.asarray(path, dtype=np.intp)
        want = self._key(np.arange(self.n_steps), p[:-1], p[1:], self.n_nodes)
        pos = np.searchsorted(self._keys, want)
        if np.any(pos >= self._keys.size) or not np.array_equal(self._keys[pos], want):
            return None
        x = np.zeros(self.n_arcs)
        x[self._order[pos]] = 1.0
        return x

    def path_of(self, x: ArrayLike) -> NDArray[np.intp] | None:
        """Node path ``(N+1,)`` of a 0/1 arc vector, or None if ``x`` is not one path."""
        chosen = np.flatnonzero(np.asarray(x, dtype=float) > 0.5)
        if chosen.size != self.n_steps or not np.array_equal(
            self.step[chosen], np.arange(self.n_steps)
        ):
            return None
        tails, heads = self.tail[chosen], self.head[chosen]
        if not np.array_equal(tails[1:], heads[:-1]):
            return None
        return np.concatenate([tails, heads[-1:]])

    def best_mean(self, values: ArrayLike) -> NDArray[np.float64]:
        """Best time average ``max_path (1/N) sum_{i<N} values[r_i]``, one per column.

        Parameters
        ----------
        values : (G,) or (G, U)
            A value per grid node, per column (e.g. the rates of U UEs).

        Returns
        -------
        (U,)
            Over the paths of this arc set (so avoiding its forbidden nodes), each column
            maximised on its own: the most a QoS target ``c_k >= q_k`` can ask for.

        Notes
        -----
        Longest path on the time-expanded graph, one step at a time, all columns at once:
        ``B_{i+1}(h) = max_{e: i, g -> h} B_i(g) + values[g]``, the max over the arcs
        into each head taken by ``np.maximum.reduceat`` on the arcs sorted by head.
        """
        v = np.asarray(values, dtype=float)
        v = v[:, None] if v.ndim == 1 else v
        if not self.n_arcs:
            return np.full(v.shape[1], -np.inf)
        n = self.n_steps
        best = np.full((self.n_nodes, v.shape[1]), -np.inf)
        best[self.tail[0]] = 0.0  # every step-0 arc leaves the start
        bounds = np.searchsorted(self.step, np.arange(n + 1))
        for i in range(n):
            tail, head = self.tail[bounds[i] : bounds[i + 1]], self.head[bounds[i] : bounds[i + 1]]
            order = np.argsort(head, kind="stable")
            heads = head[order]
            first = np.flatnonzero(np.r_[True, heads[1:] != heads[:-1]])
            cand = (best[tail] + v[tail])[order]
            best = np.full_like(best, -np.inf)
            best[heads[first]] = np.maximum.reduceat(cand, first, axis=0)
        return best[self.head[-1]] / n
