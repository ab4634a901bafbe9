"""Backward Bellman recursion on the time-expanded grid: the exact optimum of problem (3)
for the additive per-step objectives.

.. math::
    J_N(g) = 0 \\text{ if } g = \\text{destination else } -\\infty, \\qquad
    J_i(g) = C(g) + \\max_{a} J_{i+1}(\\text{nb}(g, a)), \\quad i = N-1, \\dots, 0.

Vectorised over nodes and actions: each step is one gather ``J_{i+1}[neighbours]``
of shape ``(G, A)`` and one ``argmax`` along the actions (ties go to the first
action in :data:`trajopt.formulations.grid.ACTIONS` order, hover first).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import MissionError
from trajopt.formulations.grid import GridProblem

__all__ = ["DPSolution", "bellman"]


@dataclass(frozen=True, eq=False)
class DPSolution:
    """What the Bellman recursion returns.

    Attributes
    ----------
    value : float
        ``J_0(start)``, the optimal discrete objective.
    path : (N+1,) int
        Node indices of the optimal path.
    waypoints : (N+1, 2) [m]
        Their positions.
    values : (N+1, G)
        Value function ``J_i(g)`` (``-inf`` where the destination cannot be reached).
    policy : (N, G) int8
        Optimal action index at each step and node (into ``grid.actions``).
    """

    value: float
    path: NDArray[np.intp]
    waypoints: NDArray[np.float64]
    values: NDArray[np.float64]
    policy: NDArray[np.int8]


def bellman(problem: GridProblem) -> DPSolution:
    """Solve ``problem`` exactly by backward recursion and forward rollout."""
    grid = problem.grid
    n_nodes, n = grid.n_nodes, problem.n_steps
    nbr = grid.neighbours  # (G, A), index G means "off the grid"
    values = np.full((n + 1, n_nodes + 1), -np.inf)
    values[n, problem.destination] = 0.0
    policy = np.empty((n, n_nodes), dtype=np.int8)
    rows = np.arange(n_nodes)
    for i in range(n - 1, -1, -1):
        q = values[i + 1][nbr]  # (G, A)
        a = np.argmax(q, axis=1)
        policy[i] = a
        values[i, :n_nodes] = problem.rewards + q[rows, a]
    value = float(values[0, problem.start])
    if not np.isfinite(value):
        raise MissionError(
            f"the destination is not reachable on the grid in N = {n} steps from the start"
        )
    path = np.empty(n + 1, dtype=np.intp)
    path[0] = problem.start
    for i in range(n):
        path[i + 1] = nbr[path[i], policy[i, path[i]]]
    values = values[:, :n_nodes]
    for arr in (path, values, policy):
        arr.setflags(write=False)
    return DPSolution(value, path, grid.nodes[path], values, policy)
