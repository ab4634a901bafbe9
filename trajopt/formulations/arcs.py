r"""The time-expanded arc graph of the grid problem, pruned to the arcs that can lie on a
start -> destination path of ``N`` steps: what the MIP's variables index.

The grid may lose nodes and moves to no-fly zones (:class:`GridCut`, the union of their
grid forms :class:`~trajopt.problem.constraints.base.GridMask`). Longest paths on the arc
graph (:meth:`ArcSet.longest`, forward from the start and backward to the destination)
give each UE's best rate (:meth:`ArcSet.best_mean`), the node potentials of the MIP's
objective and the Lagrangian bound of :mod:`trajopt.formulations.mip_prune`.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from trajopt.formulations.grid import Grid

__all__ = ["ArcSet", "GridCut"]


@dataclass(frozen=True)
class GridCut:
    """Nodes and moves removed from the grid: hashable, the key of the cached arc sets.

    Attributes
    ----------
    forbidden : tuple of int
        Nodes no waypoint may occupy, sorted.
    blocked : tuple of (int, int)
        Moves ``(tail node, action)`` no step may make although both ends are allowed
        (their straight segment enters a no-fly zone), sorted.
    """

    forbidden: tuple[int, ...] = ()
    blocked: tuple[tuple[int, int], ...] = ()

    @classmethod
    def of(
        cls,
        forbidden: Iterable[int] = (),
        blocked_from: Iterable[int] = (),
        blocked_action: Iterable[int] = (),
    ) -> GridCut:
        """The cut of these nodes and moves (duplicates merged)."""
        moves = zip((int(g) for g in blocked_from), (int(a) for a in blocked_action), strict=True)
        return cls(tuple(sorted({int(g) for g in forbidden})), tuple(sorted(set(moves))))

    def union(self, other: GridCut) -> GridCut:
        """Both cuts at once."""
        return GridCut(
            tuple(sorted(set(self.forbidden) | set(other.forbidden))),
            tuple(sorted(set(self.blocked) | set(other.blocked))),
        )

    def __bool__(self) -> bool:
        return bool(self.forbidden or self.blocked)

    def allowed(self, grid: Grid) -> NDArray[np.bool_]:
        """``(G + 1,)``: whether each node may be occupied (index ``G``, off the grid: no)."""
        ok = np.ones(grid.n_nodes + 1, dtype=bool)
        ok[grid.n_nodes] = False
        ok[np.asarray(self.forbidden, dtype=np.intp)] = False
        return ok

    def neighbours(self, grid: Grid) -> NDArray[np.intp]:
        """``(G, A)``: the node each move reaches, ``G`` where it leaves the grid, is
        blocked, or starts or ends at a forbidden node."""
        g_n = grid.n_nodes
        nb = np.array(grid.neighbours)
        if self.blocked:
            tail, action = np.asarray(self.blocked, dtype=np.intp).T
            nb[tail, action] = g_n
        ok = self.allowed(grid)
        nb[~ok[nb]] = g_n
        nb[~ok[:g_n]] = g_n
        return nb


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
        cut: GridCut | None = None,
    ) -> ArcSet:
        r"""Prune the time-expanded graph to the arcs on some feasible path.

        Parameters
        ----------
        grid
            The DP's grid (nodes and moves).
        n_steps
            N.
        start, destination
            Node indices.
        cut
            Nodes and moves removed (no-fly zones).

        Notes
        -----
        Forward reachability ``F_{i+1} = nb(F_i)`` from ``F_0 = {start}`` and backward
        ``B_i = {g : nb(g) \cap B_{i+1} \ne \emptyset}`` from ``B_N = {destination}``,
        both restricted to allowed nodes and moves, vectorised over nodes (one gather per
        step); an arc survives iff its tail is in ``F_i \cap B_i`` and its head in
        ``F_{i+1} \cap B_{i+1}``. The result may have no arc (no feasible path).
        """
        cut = GridCut() if cut is None else cut
        g_n, n = grid.n_nodes, int(n_steps)
        nb = cut.neighbours(grid)  # (G, A), G = off the grid or removed
        allowed = cut.allowed(grid)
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
        n_full = int(n * np.count_nonzero(grid.neighbours < g_n))
        return cls._of(grid, n, n_full, step, tail, head, action)

    @classmethod
    def _of(
        cls,
        grid: Grid,
        n: int,
        n_full: int,
        step: NDArray[np.intp],
        tail: NDArray[np.intp],
        head: NDArray[np.intp],
        action: NDArray[np.intp],
    ) -> ArcSet:
        """The arc set of these arcs (sorted by step; each on a start -> destination path)."""
        g_n, e = grid.n_nodes, step.shape[0]
        moves = grid.actions[action]
        length = grid.spacing * np.hypot(moves[:, 0], moves[:, 1])
        hover = np.all(moves == 0, axis=1)
        # Compact numbering of the waypoints (i, g) the arcs touch.
        vid = np.full((n + 1) * (g_n + 1), -1, dtype=np.intp)
        ends = np.concatenate([step * (g_n + 1) + tail, (step + 1) * (g_n + 1) + head])
        flat_alive = np.unique(ends)
        vid[flat_alive] = np.arange(flat_alive.size)
        t_id, h_id = vid[ends[:e]], vid[ends[e:]]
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
            rhs[vid[tail[0]]] = 1.0
            rhs[vid[n * (g_n + 1) + head[-1]]] = -1.0
        visits = sp.csr_matrix((np.ones(e), (tail, cols)), shape=(g_n, e))
        keys = cls._key(step, tail, head, g_n)
        order = np.argsort(keys, kind="stable")
        arrays = (step, tail, head, action, length, hover, rhs, keys, order)
        for arr in arrays:
            arr.setflags(write=False)
        return cls(n, g_n, n_full, *arrays[:6], incidence, rhs, visits, keys[order], order)

    def subset(self, grid: Grid, keep: ArrayLike) -> ArcSet:
        """The arcs where ``keep (E,)`` is true (each must still lie on a kept path: the
        Lagrangian elimination of :mod:`~trajopt.formulations.mip_prune` keeps whole paths)."""
        k = np.asarray(keep, dtype=bool)
        return ArcSet._of(
            grid, self.n_steps, self.n_full,
            *(np.array(a[k]) for a in (self.step, self.tail, self.head, self.action)),
        )  # fmt: skip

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

    # ------------------------------------------------------------------ longest paths
    @cached_property
    def _groups(
        self,
    ) -> tuple[tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]], ...]:
        """Per step and per end (head, tail): the arcs sorted by that end, the first arc of
        each run of one node, the node of each run, and the other end of each arc."""
        bounds = np.searchsorted(self.step, np.arange(self.n_steps + 1))
        out = []
        for i in range(self.n_steps):
            for end, other in ((self.head, self.tail), (self.tail, self.head)):
                idx = np.arange(bounds[i], bounds[i + 1])
                idx = idx[np.argsort(end[idx], kind="stable")]
                nodes = end[idx]
                first = np.flatnonzero(np.r_[True, nodes[1:] != nodes[:-1]])
                out.append((idx, first, nodes[first], other[idx]))
        return tuple(out)

    def by_tail(
        self, i: int
    ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
        """The arcs of step ``i`` sorted by tail: their indices, the first of each run of one
        tail, the tail of each run, and each arc's head."""
        return self._groups[2 * i + 1]

    def longest(
        self, reward: ArrayLike, *, forward: bool = True, backward: bool = True
    ) -> tuple[NDArray[np.float64] | None, NDArray[np.float64] | None]:
        r"""Longest paths under arc rewards: ``(to, from_)``, each ``(N+1, G, *U)``.

        Parameters
        ----------
        reward : (E,) or (E, U)
            A reward per arc (per column).

        Returns
        -------
        to : (N+1, G[, U]) or None
            ``to[i, g]``: the best reward of a path from the start to waypoint ``(i, g)``,
            ``-inf`` off the arc graph (None when not ``forward``).
        from_ : (N+1, G[, U]) or None
            ``from_[i, g]``: the best reward from ``(i, g)`` to the destination (the exact
            Bellman values of the arc graph; None when not ``backward``).

        Notes
        -----
        ``to_{i+1}(h) = max_{e: (i, g) -> (i+1, h)} to_i(g) + w_e`` and
        ``from_i(g) = max_{e: (i, g) -> (i+1, h)} w_e + from_{i+1}(h)``, one
        ``np.maximum.reduceat`` per step over the arcs sorted by head (tail).
        """
        w = np.asarray(reward, dtype=float)
        n, g_n = self.n_steps, self.n_nodes
        shape = (n + 1, g_n, *w.shape[1:])
        to = frm = None
        if not self.n_arcs:
            empty = np.full(shape, -np.inf)
            return (empty if forward else None), (empty.copy() if backward else None)
        if forward:
            to = np.full(shape, -np.inf)
            to[0, self.tail[0]] = 0.0  # every step-0 arc leaves the start
            for i in range(n):
                idx, first, nodes, tails = self._groups[2 * i]
                to[i + 1, nodes] = np.maximum.reduceat(to[i, tails] + w[idx], first, axis=0)
        if backward:
            frm = np.full(shape, -np.inf)
            frm[n, self.head[-1]] = 0.0
            for i in range(n - 1, -1, -1):
                idx, first, nodes, heads = self._groups[2 * i + 1]
                frm[i, nodes] = np.maximum.reduceat(w[idx] + frm[i + 1, heads], first, axis=0)
        return to, frm

    def best_mean(self, values: ArrayLike) -> NDArray[np.float64]:
        """Best time average ``max_path (1/N) sum_{i<N} values[r_i]``, one per column.

        Parameters
        ----------
        values : (G,) or (G, U)
            A value per grid node, per column (e.g. the rates of U UEs).

        Returns
        -------
        (U,)
            Over the paths of this arc set (so avoiding its removed nodes and moves),
            each column maximised on its own: the most a QoS target ``c_k >= q_k`` can
            ask for (:meth:`longest` forward, the reward of an arc its tail's value).
        """
        v = np.asarray(values, dtype=float)
        v = v[:, None] if v.ndim == 1 else v
        if not self.n_arcs:
            return np.full(v.shape[1], -np.inf)
        to, _ = self.longest(v[self.tail], backward=False)
        assert to is not None
        return to[self.n_steps, self.head[-1]] / self.n_steps
