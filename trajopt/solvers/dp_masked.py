r"""Backward Bellman recursion of one UAV with a reward per step and some moves blocked per
step: the exact optimum of :class:`~trajopt.formulations.fleet_grid.FixedOthersProblem`.

.. math::
    V_N(g) = 0 \text{ if } g = b \text{ else } -\infty, \qquad
    V_i(g) = R_i(g) + \max_{a \text{ allowed at } (i, g)} V_{i+1}(\text{nb}(g, a)).

Every node takes the grid's sliding max (:meth:`~trajopt.formulations.grid.Grid.best_neighbour`,
``O(G R)`` per step); the few nodes with a blocked move at step ``i`` are then recomputed over
their allowed moves only. A max only picks one of its inputs, so the values are exactly those
of a gather over the allowed moves. The path is rolled forward from the start taking the
first maximising allowed move (hover first), the single-UAV DP's tie-break.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from trajopt.formulations.fleet_grid import FixedOthersProblem
from trajopt.formulations.grid import Grid

__all__ = ["MaskedSolution", "NoMaskedPath", "allowed_moves", "bellman_masked"]


class NoMaskedPath(Exception):
    """No path of ``N`` steps reaches the destination keeping clear of the others."""


@dataclass(frozen=True, eq=False)
class MaskedSolution:
    """``value`` (``V_0(start)``), ``path`` ``(N+1,)`` node indices, ``waypoints``
    ``(N+1, 2)`` [m]."""

    value: float
    path: NDArray[np.intp]
    waypoints: NDArray[np.float64]


def allowed_moves(
    grid: Grid, blocked: tuple[NDArray[np.intp], NDArray[np.intp]], nodes: NDArray[np.intp]
) -> NDArray[np.bool_]:
    """``(len(nodes), A)``: which moves from ``nodes`` stay on ``grid`` and are not among
    ``blocked`` (one step's ``(g, a)`` pairs)."""
    nb = grid.neighbours[nodes]
    ok = nb < grid.n_nodes
    g_b, a_b = blocked
    if g_b.size:
        pos = {int(g): r for r, g in enumerate(nodes.tolist())}
        rows = np.array([pos.get(int(g), -1) for g in g_b.tolist()], dtype=np.intp)
        keep = rows >= 0
        ok[rows[keep], a_b[keep]] = False
    return ok


def bellman_masked(problem: FixedOthersProblem) -> MaskedSolution:
    """Solve ``problem`` exactly (the module's recursion and rollout).

    Raises
    ------
    NoMaskedPath
        When no allowed path of ``N`` steps reaches the destination.
    """
    grid, n = problem.grid, problem.n_steps
    values = np.empty((n + 1, grid.n_nodes))
    values[n] = -np.inf
    values[n, problem.destination] = 0.0
    pad = np.empty(grid.n_nodes + 1)
    pad[-1] = -np.inf  # the neighbour index of a move off the grid
    for i in range(n - 1, -1, -1):
        best = grid.best_neighbour(values[i + 1])
        tails = np.unique(problem.blocked[i][0])
        if tails.size:
            pad[:-1] = values[i + 1]
            cand = np.where(
                allowed_moves(grid, problem.blocked[i], tails), pad[grid.neighbours[tails]], -np.inf
            )
            best[tails] = np.max(cand, axis=1)
        values[i] = problem.rewards[i] + best
    value = float(values[0, problem.start])
    if not np.isfinite(value):
        raise NoMaskedPath(
            f"no path of N = {n} steps reaches the destination clear of the other UAVs"
        )
    path = np.empty(n + 1, dtype=np.intp)
    path[0] = problem.start
    for i in range(n):
        g = np.array([path[i]], dtype=np.intp)
        pad[:-1] = values[i + 1]
        cand = np.where(
            allowed_moves(grid, problem.blocked[i], g)[0], pad[grid.neighbours[g[0]]], -np.inf
        )
        path[i + 1] = grid.neighbours[g[0], int(np.argmax(cand))]  # ties: the earlier move
    path.setflags(write=False)
    return MaskedSolution(value, path, grid.nodes[path])
