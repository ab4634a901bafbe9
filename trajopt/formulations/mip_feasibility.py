"""Closed forms that decide the MIP's side constraints without a solver: the shortest
start -> destination walks by their number of moves (hovers aside) on the grid with its
no-fly nodes, and from them which path-length and hover budgets no path keeps."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from trajopt.formulations.grid import Grid
from trajopt.formulations.mip import FEAS_RTOL, SideConstraints

__all__ = ["WalkLengths", "budget_conflicts", "no_path_reason"]


@dataclass(frozen=True)
class WalkLengths:
    """Shortest start -> destination walks by their number of moves (hovers aside).

    A path of ``N`` steps is a walk of ``m <= N`` moves padded with ``N - m`` hovers
    (anywhere on it, e.g. at the start), so the path-length and hover budgets are
    feasible together iff some ``m >= N - H`` has ``lengths[m] <= L``: these closed
    forms decide the budgets and the no-fly nodes exactly, with no solver.

    Attributes
    ----------
    lengths : (N+1,) [m]
        ``lengths[m]``: the shortest walk of exactly ``m`` moves (``inf``: none).
    n_steps : int
        N.
    """

    lengths: NDArray[np.float64]
    n_steps: int

    @classmethod
    def build(
        cls, grid: Grid, n_steps: int, start: int, destination: int, forbidden: Sequence[int] = ()
    ) -> WalkLengths:
        """Min-plus recursion over the moves: ``L_{m+1}(h) = min_a L_m(h - a) + |a|``.

        The move set is symmetric, so ``h - a`` is ``nb(h, -a)``, one gather per move
        count over ``(G, A)``; forbidden nodes and off-grid heads are ``inf``.
        """
        g_n = grid.n_nodes
        moving = np.any(grid.actions != 0, axis=1)
        nb = grid.neighbours[:, moving]
        step = grid.spacing * np.hypot(grid.actions[moving, 0], grid.actions[moving, 1])
        allowed = np.ones(g_n, dtype=bool)
        if len(forbidden):
            allowed[np.asarray(forbidden, dtype=np.intp)] = False
        dist = np.full(g_n + 1, np.inf)  # index G: off the grid
        if allowed[start]:
            dist[start] = 0.0
        out = np.full(n_steps + 1, np.inf)
        out[0] = dist[destination]
        for m in range(1, n_steps + 1):
            dist[:g_n] = np.where(allowed, np.min(dist[nb] + step[None, :], axis=1), np.inf)
            out[m] = dist[destination]
        out.setflags(write=False)
        return cls(out, int(n_steps))

    @property
    def shortest(self) -> float:
        """The shortest path of at most N moves [m] (``inf``: none)."""
        return float(self.lengths.min())

    def most_moves(self, max_length: float | None = None) -> int | None:
        """The most moves a path within ``max_length`` makes (None: no such path)."""
        ok = np.flatnonzero([np.isfinite(ln) and _within(ln, max_length) for ln in self.lengths])
        return int(ok[-1]) if ok.size else None

    def shortest_with(self, max_hover: int | None) -> float:
        """The shortest path [m] with at most ``max_hover`` hover steps (``inf``: none)."""
        lo = 0 if max_hover is None else max(self.n_steps - int(max_hover), 0)
        return float(self.lengths[lo:].min()) if lo <= self.n_steps else math.inf

    def feasible(self, max_length: float | None, max_hover: int | None) -> bool:
        """Whether some path of N steps keeps both budgets (None: no budget)."""
        need = self.shortest_with(max_hover)
        return math.isfinite(need) and _within(need, max_length)


def _within(length: float, budget: float | None) -> bool:
    """Whether ``length`` keeps ``budget`` (None: no budget) with the MIP's slack."""
    return budget is None or length <= budget * (1 + FEAS_RTOL)


def budget_conflicts(
    walks: WalkLengths, side: SideConstraints, free: WalkLengths | None = None
) -> list[str]:
    """Why the path-length and hover budgets admit no path, in words (empty: they do).

    Parameters
    ----------
    walks
        Of the grid less the no-fly nodes.
    side
        The budgets (``max_path_length``, ``max_hover_steps``; None: absent).
    free
        Of the whole grid, to say when the no-fly nodes are what makes a budget too
        short (only read when ``side.no_fly``).
    """
    n, length, hover = walks.n_steps, side.max_path_length, side.max_hover_steps
    out: list[str] = []
    avoid = " avoiding the no-fly nodes" if side.no_fly else ""
    if length is not None and not _within(walks.shortest, length):
        text = (
            f"max_path_length = {length:g} m is below the shortest start -> destination "
            f"path{avoid} ({walks.shortest:.1f} m)"
        )
        if side.no_fly and free is not None and _within(free.shortest, length):
            text += f"; without the no-fly nodes {free.shortest:.1f} m would do"
        out.append(text)
    most = walks.most_moves()
    if hover is not None and most is not None and n - most > hover:
        out.append(
            f"max_hover_steps = {hover} is below the {n - most} hover steps every path of "
            f"{n} steps needs (it makes at most {most} moves{avoid})"
        )
    if out or length is None or hover is None or walks.feasible(length, hover):
        return out
    need = walks.shortest_with(hover)
    fit = walks.most_moves(length)
    shortest = f"{need:.1f} m at the shortest" if math.isfinite(need) else "no such path exists"
    text = (
        f"max_path_length = {length:g} m and max_hover_steps = {hover} conflict: with at "
        f"most {hover} hover steps the {n} steps make at least {n - hover} moves "
        f"({shortest}{avoid})"
    )
    if fit is not None:
        text += (
            f", while a path within {length:g} m makes at most {fit} moves and so hovers "
            f"at least {n - fit} steps"
        )
    out.append(text)
    return out


def no_path_reason(
    grid: Grid, n_steps: int, start: int, destination: int, forbidden: Sequence[int]
) -> str:
    """Why no start -> destination path of ``n_steps`` avoids the ``forbidden`` nodes."""
    bad = set(int(g) for g in forbidden)

    def at(g: int) -> str:
        x, y = grid.nodes[g]
        return f"({x:g}, {y:g})"

    if start in bad:
        return f"no_fly: the start {at(start)} is a no-fly node"
    if destination in bad:
        return f"no_fly: the destination {at(destination)} is a no-fly node"
    # Breadth-first search on the allowed nodes, for the fewest moves of a detour.
    allowed = np.ones(grid.n_nodes + 1, dtype=bool)
    allowed[list(bad)] = False
    allowed[grid.n_nodes] = False
    nb = grid.neighbours
    reached = np.zeros(grid.n_nodes + 1, dtype=bool)
    reached[start] = True
    frontier = np.array([start])
    k = 0
    while frontier.size and not reached[destination]:
        k += 1
        nxt = np.unique(nb[frontier].ravel())
        nxt = nxt[allowed[nxt] & ~reached[nxt]]
        reached[nxt] = True
        frontier = nxt
    if not reached[destination]:
        return "no_fly: the no-fly nodes cut the start off from the destination"
    return (
        f"no_fly: the shortest path avoiding the no-fly nodes takes {k} moves, "
        f"more than the N = {n_steps} steps of the mission"
    )
