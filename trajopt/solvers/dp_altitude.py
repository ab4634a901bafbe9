"""Backward Bellman recursion on the grid x altitude levels: the exact optimum of problem (3)
with the height a decision, for the additive per-step objectives.

.. math::
    V_N(l, g) = 0 \\text{ at the destination else } -\\infty, \\qquad
    V_i(l, g) = C(l, g) + \\max_{dl, a} V_{i+1}(l + dl, \\mathrm{nb}(g, a)),

``dl`` every level change within ``V_z delta``, ``a`` every horizontal grid move within
``V_max delta``; the max is :meth:`~trajopt.formulations.altitude_grid.AltitudeGrid.best_move`
(``O(L G (R + reach))`` per step). The path is rolled forward from the start, taking at each
step the first maximising joint move in the order: horizontal move first (the grid's order,
hover first), then the level change (hold, climb, sink; :func:`~.altitude_grid.level_moves`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import MissionError
from trajopt.formulations.altitude_grid import AltitudeGrid, AltitudeGridProblem

__all__ = ["AltitudeSolution", "bellman_altitude"]


@dataclass(frozen=True, eq=False)
class AltitudeSolution:
    """What :func:`bellman_altitude` returns.

    Attributes
    ----------
    value : float
        ``V_0(start)``, the optimal discrete objective.
    path : (N+1, 2) int
        ``(level, node)`` of every waypoint.
    waypoints : (N+1, 3) [m]
        Their positions ``(x, y, h)``.
    values : (N+1, L, G)
        The value function.
    """

    value: float
    path: NDArray[np.intp]
    waypoints: NDArray[np.float64]
    values: NDArray[np.float64]


def bellman_altitude(problem: AltitudeGridProblem) -> AltitudeSolution:
    """Solve ``problem`` exactly by backward recursion and forward rollout.

    Raises
    ------
    MissionError
        If the destination cannot be reached from the start in ``N`` steps.

    Notes
    -----
    ``O(N L G (R + reach))`` time and ``O(N L G)`` memory: the paper's grid at 8 levels
    (1,352 states, 9 x 5 joint moves, ``N = 30``) takes about a millisecond.
    """
    ag, n = problem.grid, problem.n_steps
    values = np.empty((n + 1, ag.n_levels, ag.grid.n_nodes))
    values[n] = -np.inf
    values[n][problem.destination] = 0.0
    for i in range(n - 1, -1, -1):
        values[i] = problem.rewards + ag.best_move(values[i + 1])
    value = float(values[0][problem.start])
    if not np.isfinite(value):
        raise MissionError(
            f"the destination is not reachable on the grid in N = {n} steps from the start"
        )
    path = _rollout(ag, values, problem.start)
    waypoints = ag.nodes[path[:, 0], path[:, 1]]
    for arr in (path, values, waypoints):
        arr.setflags(write=False)
    return AltitudeSolution(value, path, waypoints, values)


def joint_offsets(ag: AltitudeGrid, m: int) -> NDArray[np.int64]:
    """The flat offsets of every joint move in a ``(L + 2 reach, m, m)`` buffer, in the
    rollout's order: horizontal move outer, level change inner."""
    a = ag.grid.actions
    flat = a[:, 0] * m + a[:, 1]
    return (flat[:, None] + ag.dl[None, :] * (m * m)).ravel()


def _rollout(
    ag: AltitudeGrid, values: NDArray[np.float64], start: tuple[int, int]
) -> NDArray[np.intp]:
    """The optimal path: at each step the first maximiser over the joint moves.

    Each layer is copied into a buffer bordered by ``-inf`` (``reach`` levels below and
    above, ``R`` nodes around), so that every joint move is a flat offset and moves off the
    grid or the levels lose the ``argmax`` without a bounds check.
    """
    g = ag.grid
    n, n_steps, n_l = g.n, values.shape[0] - 1, ag.n_levels
    r, z = g.half_widths.shape[0] - 1, ag.reach
    m = n + 2 * r
    buf = np.full((n_l + 2 * z, m, m), -np.inf)
    inner = buf[z : z + n_l, r : r + n, r : r + n]
    flat = buf.reshape(-1)
    offsets = joint_offsets(ag, m)
    level, node = start
    ix, iy = divmod(int(node), n)
    p = ((level + z) * m + ix + r) * m + iy + r
    path = np.empty((n_steps + 1, 2), dtype=np.intp)
    path[0] = start
    for i in range(n_steps):
        inner[...] = values[i + 1].reshape(n_l, n, n)
        p += int(offsets[int(np.argmax(flat[p + offsets]))])  # ties: the earlier move
        lz, rest = divmod(p, m * m)
        jx, jy = divmod(rest, m)
        path[i + 1] = (lz - z, (jx - r) * n + jy - r)
    return path
