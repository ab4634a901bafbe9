"""Closed forms that decide the MIP's budgets without a solver: the cheapest start ->
destination walks by their number of moves (hovers aside) on the grid less its no-fly
zones, and from them which budgets no path keeps, alone or with the hover budget."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from trajopt.formulations.arcs import GridCut
from trajopt.formulations.grid import Grid
from trajopt.formulations.mip import FEAS_RTOL, Resource

__all__ = ["WalkCosts", "budget_conflicts", "hover_caps", "no_path_reason"]


@dataclass(frozen=True)
class WalkCosts:
    """The cheapest start -> destination walks by their number of moves, for one resource.

    A path of ``N`` steps is a walk of ``m <= N`` moves padded with ``N - m`` hovers
    (anywhere on it, e.g. at the start, where hovering is allowed), so it spends at least
    ``least[m] + (N - m) hover`` of the resource; a budget and a hover cap ``H`` are
    feasible together iff some ``m >= N - H`` keeps the budget: these closed forms decide
    one budget, the hover caps and the no-fly zones exactly, with no solver.

    Attributes
    ----------
    least : (N+1,)
        ``least[m]``: the least the moves of a walk of exactly ``m`` moves spend (``inf``:
        no such walk).
    hover : float
        What one hover spends.
    n_steps : int
        N.
    """

    least: NDArray[np.float64]
    hover: float
    n_steps: int

    @classmethod
    def build(
        cls,
        grid: Grid,
        n_steps: int,
        start: int,
        destination: int,
        cut: GridCut | None = None,
        cost: NDArray[np.float64] | None = None,
    ) -> WalkCosts:
        """Min-plus recursion over the moves: ``L_{m+1}(h) = min_{(g, a) -> h} L_m(g) + cost_a``.

        ``cost (A,)``: what each move spends (default: its length [m]). Removed nodes and
        moves, and heads off the grid, are ``inf``: one gather per move count over the
        ``(G, A)`` tails of each node.
        """
        cut = GridCut() if cut is None else cut
        g_n = grid.n_nodes
        moving = np.flatnonzero(np.any(grid.actions != 0, axis=1))
        if cost is None:
            cost = grid.spacing * np.hypot(grid.actions[:, 0], grid.actions[:, 1])
        price = np.asarray(cost, dtype=float)[moving]
        # The tail of each move into each node (the move set is symmetric: the head of the
        # opposite move), kept where the cut allows that move from that tail to that node.
        index = {tuple(a): j for j, a in enumerate(grid.actions.tolist())}
        opposite = [index[(-dx, -dy)] for dx, dy in grid.actions[moving].tolist()]
        tails = grid.neighbours[:, opposite]  # (G, A'), G off the grid
        forward = np.vstack([cut.neighbours(grid), np.full((1, grid.n_actions), g_n)])
        ok = forward[tails, moving[None, :]] == np.arange(g_n)[:, None]
        dist = np.full(g_n + 1, np.inf)  # index G: off the grid or removed
        if cut.allowed(grid)[start]:
            dist[start] = 0.0
        out = np.full(n_steps + 1, np.inf)
        out[0] = dist[destination]
        for m in range(1, n_steps + 1):
            dist[:g_n] = np.min(np.where(ok, dist[tails] + price[None, :], np.inf), axis=1)
            out[m] = dist[destination]
        out.setflags(write=False)
        hover = float(np.asarray(cost, dtype=float)[np.all(grid.actions == 0, axis=1)][0])
        return cls(out, hover, int(n_steps))

    def spend(self) -> NDArray[np.float64]:
        """``(N+1,)``: the least a path of ``N`` steps making ``m`` moves spends."""
        m = np.arange(self.n_steps + 1)
        with np.errstate(invalid="ignore"):
            return self.least + (self.n_steps - m) * self.hover

    @property
    def cheapest(self) -> float:
        """The least any path of N steps spends (``inf``: no path)."""
        return float(self.spend().min())

    def most_moves(self, budget: float | None = None) -> int | None:
        """The most moves a path within ``budget`` makes (None: no such path)."""
        s = self.spend()
        ok = np.flatnonzero([math.isfinite(v) and _within(v, budget) for v in s])
        return int(ok[-1]) if ok.size else None

    def cheapest_with(self, max_hover: int | None) -> float:
        """The least a path with at most ``max_hover`` hover steps spends (``inf``: none)."""
        lo = 0 if max_hover is None else max(self.n_steps - int(max_hover), 0)
        return float(self.spend()[lo:].min()) if lo <= self.n_steps else math.inf

    def feasible(self, budget: float | None, max_hover: int | None) -> bool:
        """Whether some path of N steps keeps ``budget`` and the hover cap (None: none)."""
        need = self.cheapest_with(max_hover)
        return math.isfinite(need) and _within(need, budget)


def _within(spent: float, budget: float | None) -> bool:
    """Whether ``spent`` keeps ``budget`` (None: no budget) with the MIP's slack."""
    return budget is None or spent <= budget * (1 + FEAS_RTOL)


def hover_caps(grid: Grid, resources: Sequence[Resource]) -> tuple[int | None, list[Resource]]:
    """The tightest hover cap among ``resources`` (those only hovering spends) and the
    others (None: no cap)."""
    hover = np.all(grid.actions == 0, axis=1)
    caps = [(r, r.hover_cap(hover)) for r in resources]
    found = [h for _, h in caps if h is not None]
    return (min(found) if found else None), [r for r, h in caps if h is None]


def budget_conflicts(
    grid: Grid,
    walks: dict[str, WalkCosts],
    resources: Sequence[Resource],
    avoid: str = "",
    free: dict[str, WalkCosts] | None = None,
) -> list[str]:
    """Why the budgets admit no path, in words (empty: none found).

    Parameters
    ----------
    grid
        The grid (which move is the hover).
    walks
        :class:`WalkCosts` of every budget that is not a hover cap, by its label, on the
        grid less the no-fly zones.
    resources
        The budgets (a hover cap among them is one that only hovering spends).
    avoid
        `` avoiding the no-fly zones`` when there are zones (for the sentences).
    free
        The same walks on the whole grid, to say when the zones make a budget too short.

    Each budget alone against the cheapest path, the hover cap against the most moves a
    path makes, and each budget with the hover cap; two budgets that are not hover caps are
    left to the solver.
    """
    cap, budgets = hover_caps(grid, resources)
    cap_label = next((r.label for r in resources if r not in budgets), "")
    out: list[str] = []
    for r in budgets:
        w = walks[r.label]
        if not _within(w.cheapest, r.budget):
            text = (
                f"{r.label} is below the least {r.name} of any path of {w.n_steps} steps"
                f"{avoid} ({w.cheapest:.1f} {r.unit})"
            )
            if free is not None and _within(free[r.label].cheapest, r.budget):
                text += f"; without the no-fly zones {free[r.label].cheapest:.1f} {r.unit} would do"
            out.append(text)
    some = next(iter(walks.values()), None)
    most = some.most_moves() if some is not None else None
    n = some.n_steps if some is not None else 0
    if cap is not None and most is not None and n - most > cap:
        out.append(
            f"{cap_label} is below the {n - most} hover steps every path of {n} steps needs "
            f"(it makes at most {most} moves{avoid})"
        )
    if out or cap is None:
        return out
    for r in budgets:
        w = walks[r.label]
        if not w.feasible(r.budget, cap):
            out.append(_conflict(w, r, cap, cap_label, avoid))
    return out


def _conflict(w: WalkCosts, r: Resource, cap: int, cap_label: str, avoid: str) -> str:
    """The sentence of a budget and the hover cap that admit no path together."""
    n, need, fit = w.n_steps, w.cheapest_with(cap), w.most_moves(r.budget)
    least = f"{need:.1f} {r.unit} at the least" if math.isfinite(need) else "no such path exists"
    text = (
        f"{r.label} and {cap_label} conflict: with at most {cap} hover steps the {n} steps "
        f"make at least {n - cap} moves ({least}{avoid})"
    )
    if fit is not None:
        text += (
            f", while a path within {r.budget:g} {r.unit} makes at most {fit} moves and so "
            f"hovers at least {n - fit} steps"
        )
    return text


def no_path_reason(grid: Grid, n_steps: int, start: int, destination: int, cut: GridCut) -> str:
    """Why no start -> destination path of ``n_steps`` avoids the removed nodes and moves."""

    def at(g: int) -> str:
        x, y = grid.nodes[g]
        return f"({x:g}, {y:g})"

    allowed = cut.allowed(grid)
    if not allowed[start]:
        return f"no_fly: the start {at(start)} lies in a no-fly zone"
    if not allowed[destination]:
        return f"no_fly: the destination {at(destination)} lies in a no-fly zone"
    # Breadth-first search on the allowed nodes and moves, for the fewest moves of a detour.
    nb = cut.neighbours(grid)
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
        return "no_fly: the no-fly zones cut the start off from the destination"
    return (
        f"no_fly: the shortest path avoiding the no-fly zones takes {k} moves, "
        f"more than the N = {n_steps} steps of the mission"
    )
