r"""Backward Bellman recursion of one UAV over the grid x altitude levels with a reward per
step and some horizontal moves blocked per step: the exact optimum of
:class:`~trajopt.formulations.fleet_grid.FixedOthersAltitudeProblem`, the coordinate
descent's subproblem with the height a decision (docs/model.md, *Several UAVs*, *Altitude as
a decision*).

.. math::
    V_N(l, g) = 0 \text{ at the destination else } -\infty, \qquad
    V_i(l, g) = R_i(l, g) + \max_{dl,\ a \text{ allowed at } (i, g)}
    V_{i+1}(l + dl, \mathrm{nb}(g, a)).

The separation is horizontal, so a move is blocked by its horizontal part alone, at every
level: every state takes the unmasked joint max
(:meth:`~trajopt.formulations.altitude_grid.AltitudeGrid.best_move`); the few nodes with a
blocked move at step ``i`` are recomputed, at every level, over their allowed horizontal moves
of the vertical best (the joint moves are a product, so the max over them is the horizontal
max of the sliding max along the levels). A max only picks one of its inputs: the values are
those of a gather over the allowed joint moves. The path is rolled forward from the start
taking the first maximising allowed joint move, horizontal move outer (hover first), level
change inner (hold, climb, sink): the tie-break of :mod:`trajopt.solvers.dp_altitude`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from trajopt.formulations.altitude_grid import AltitudeGrid
from trajopt.formulations.fleet_grid import FixedOthersAltitudeProblem
from trajopt.formulations.grid import _sliding_max
from trajopt.solvers.dp_altitude import AltitudeSolution
from trajopt.solvers.dp_masked import NoMaskedPath, allowed_moves

__all__ = ["bellman_altitude_masked"]


def _vertical_best(ag: AltitudeGrid, values: NDArray[np.float64]) -> NDArray[np.float64]:
    """``max_{dl} values(l + dl, g)`` ``(L, G)``, ``-inf`` beyond the levels."""
    return _sliding_max(values.T, ag.reach).T


def bellman_altitude_masked(problem: FixedOthersAltitudeProblem) -> AltitudeSolution:
    """Solve ``problem`` exactly (the module's recursion and rollout).

    Raises
    ------
    NoMaskedPath
        When no allowed path of ``N`` steps reaches the destination.
    """
    ag, n = problem.grid, problem.n_steps
    g = ag.grid
    n_l, n_g = ag.n_levels, g.n_nodes
    values = np.empty((n + 1, n_l, n_g))
    values[n] = -np.inf
    values[n][problem.destination] = 0.0
    pad = np.full((n_l, n_g + 1), -np.inf)  # the last column: a move off the grid
    for i in range(n - 1, -1, -1):
        best = ag.best_move(values[i + 1])
        tails = np.unique(problem.blocked[i][0])
        if tails.size:
            pad[:, :-1] = _vertical_best(ag, values[i + 1])
            ok = allowed_moves(g, problem.blocked[i], tails)  # (T, A)
            cand = np.where(ok[None], pad[:, g.neighbours[tails]], -np.inf)  # (L, T, A)
            best[:, tails] = np.max(cand, axis=2)
        values[i] = problem.rewards[i] + best
    value = float(values[0][problem.start])
    if not np.isfinite(value):
        raise NoMaskedPath(
            f"no path of N = {n} steps reaches the destination clear of the other UAVs"
        )
    path = _rollout(problem, values)
    waypoints = ag.nodes[path[:, 0], path[:, 1]]
    for arr in (path, values, waypoints):
        arr.setflags(write=False)
    return AltitudeSolution(value, path, waypoints, values)


def _rollout(problem: FixedOthersAltitudeProblem, values: NDArray[np.float64]) -> NDArray[np.intp]:
    """The optimal path: at each step the first maximiser over the allowed joint moves
    (horizontal move outer, level change inner)."""
    ag = problem.grid
    g = ag.grid
    n_l, n_g = ag.n_levels, g.n_nodes
    path = np.empty((problem.n_steps + 1, 2), dtype=np.intp)
    path[0] = problem.start
    for i in range(problem.n_steps):
        level, node = int(path[i, 0]), int(path[i, 1])
        ok = allowed_moves(g, problem.blocked[i], np.array([node], dtype=np.intp))[0]  # (A,)
        to_node = g.neighbours[node]  # (A,)
        to_level = level + ag.dl  # (D,)
        inside = ok[:, None] & ((to_level >= 0) & (to_level < n_l))[None, :]
        cand = np.where(
            inside,
            values[i + 1][
                np.clip(to_level, 0, n_l - 1)[None, :], np.minimum(to_node, n_g - 1)[:, None]
            ],
            -np.inf,
        )  # (A, D)
        a, d = divmod(int(np.argmax(cand)), ag.dl.shape[0])  # ties: the earlier move
        path[i + 1] = (to_level[d], to_node[a])
    return path
