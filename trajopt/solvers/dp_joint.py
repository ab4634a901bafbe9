r"""Backward Bellman recursion on the joint grid of two UAVs: the exact optimum of problem (3)
for a fleet of two, the separation held on every segment as flown.

.. math::
    V_N(s) = 0 \text{ if } s = (b_0, b_1) \text{ else } -\infty, \qquad
    V_i(g_0, g_1) = C(g_0, g_1) + \max_{(a_0, a_1) \text{ allowed at } (g_0, g_1)}
        V_{i+1}(\text{nb}(g_0, a_0), \text{nb}(g_1, a_1)),

over the joint moves of :class:`~trajopt.formulations.joint_grid.JointGrid`. One step is a
loop over the ``J`` joint moves and none over the states: ``V_{i+1}`` sits in an
``(n + 2r)^4`` array padded with ``-inf`` off the grid (``r`` the longest axial move), so a
joint move is one constant shift of the flat index, and its candidates for every state are
one contiguous slice; their elementwise maximum keeps the best (the padding's own slots
are computed and dropped). The separation: the states whose nodes are too close get
``-inf`` in every layer (so no move enters or leaves them), and a move whose segments come
too close between two states that keep it (a swap, crossing diagonals) is set to ``-inf``
in a copy at its few blocked tails. ``O(N J G^2)`` time and ``O(N G^2)`` memory for the
value function; a max only picks one of its inputs, so the values are exactly those of a
gather over every joint move. The path is rolled forward from the start, taking at each step
the first maximising allowed joint move (UAV 0's move major, hover first).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from trajopt.formulations.joint_grid import JointGridProblem

__all__ = ["JointDPSolution", "NoJointPath", "bellman_joint"]


class NoJointPath(Exception):
    """No joint path of ``N`` steps takes both UAVs to their destinations apart."""


@dataclass(frozen=True, eq=False)
class JointDPSolution:
    """What the joint recursion returns.

    Attributes
    ----------
    value : float
        ``V_0(start)``, the optimal discrete objective.
    path : (N+1, 2) int
        Each UAV's node at each step.
    waypoints : (N+1, 2, 2) [m]
        Their positions, ``(step, UAV, xy)``.
    values : (N+1, G^2)
        The value function (``-inf`` where no joint path is left).
    """

    value: float
    path: NDArray[np.intp]
    waypoints: NDArray[np.float64]
    values: NDArray[np.float64]


def bellman_joint(problem: JointGridProblem) -> JointDPSolution:
    """Solve the two-UAV ``problem`` exactly (the module's recursion and rollout).

    Raises
    ------
    NoJointPath
        When no joint path of ``N`` steps keeps the separation to both destinations.
    """
    jg = problem.grid
    n, n_steps = jg.n, problem.n_steps
    values = np.empty((n_steps + 1, jg.n_states))
    values[n_steps] = -np.inf
    values[n_steps, problem.state(*problem.destination)] = 0.0
    r = jg.radius
    side = n + 2 * r
    padded = np.full(side**4, -np.inf)
    grid = np.arange(n) + r
    at = (((grid[:, None, None, None] * side + grid[None, :, None, None]) * side
           + grid[None, None, :, None]) * side + grid[None, None, None, :]).ravel()  # fmt: skip
    lo, span = int(at[0]), int(at[-1] - at[0] + 1)
    shifts = [lo + ((dx0 * side + dy0) * side + dx1) * side + dy1
              for dx0, dy0, dx1, dy1 in jg.moves.tolist()]  # fmt: skip
    blocked = [at[b] - lo for b in jg.blocked]
    close = jg.close
    if problem.off_moves:  # no-fly zones: their states off every layer, their moves blocked
        close = np.union1d(close, problem.off_states)
        blocked = [at[np.union1d(b, z)] - lo for b, z in
                   zip(jg.blocked, problem.off_moves, strict=True)]  # fmt: skip
    best = np.empty(span)
    buf = np.empty(span)
    for i in range(n_steps - 1, -1, -1):
        padded[at] = values[i + 1]
        best.fill(-np.inf)
        for shift, stop in zip(shifts, blocked, strict=True):
            cand = padded[shift : shift + span]
            if stop.size:
                np.copyto(buf, cand)
                buf[stop] = -np.inf
                cand = buf
            np.maximum(best, cand, out=best)
        np.add(problem.rewards, best[at - lo], out=values[i])
        values[i, close] = -np.inf
    value = float(values[0, problem.state(*problem.start)])
    if not np.isfinite(value):
        raise NoJointPath(
            f"no joint path of N = {n_steps} steps takes both UAVs to their destinations at "
            f"least separation = {jg.separation:g} m apart"
        )
    path = _rollout(problem, values)
    nodes = jg.grids[0].nodes
    for arr in (path, values):
        arr.setflags(write=False)
    return JointDPSolution(value, path, nodes[path], values)


def _rollout(problem: JointGridProblem, values: NDArray[np.float64]) -> NDArray[np.intp]:
    """The optimal joint path from the start: at each step the first maximising allowed joint
    move (``O(J)`` per step)."""
    jg = problem.grid
    n, g_count = jg.n, jg.grids[0].n_nodes
    moves = jg.moves
    path = np.empty((problem.n_steps + 1, 2), dtype=np.intp)
    path[0] = problem.start
    for i in range(problem.n_steps):
        (x0, y0), (x1, y1) = divmod(int(path[i, 0]), n), divmod(int(path[i, 1]), n)
        hx0, hy0 = x0 + moves[:, 0], y0 + moves[:, 1]
        hx1, hy1 = x1 + moves[:, 2], y1 + moves[:, 3]
        on = (np.minimum.reduce([hx0, hy0, hx1, hy1]) >= 0) & (
            np.maximum.reduce([hx0, hy0, hx1, hy1]) < n
        )
        head = np.where(on, (hx0 * n + hy0) * g_count + hx1 * n + hy1, 0)
        ok = on & jg.allowed_from((x0 - x1, y0 - y1))
        if problem.off_moves:
            tail = problem.state(*path[i])
            ok &= np.array([not _holds(z, tail) for z in problem.off_moves])
        cand = np.where(ok, values[i + 1][head], -np.inf)
        j = int(np.argmax(cand))  # ties: the earlier joint move
        path[i + 1] = divmod(int(head[j]), g_count)
    return path


def _holds(sorted_states: NDArray[np.intp], state: int) -> bool:
    """Whether ``state`` is one of ``sorted_states`` (sorted: binary search)."""
    k = int(np.searchsorted(sorted_states, state))
    return k < sorted_states.size and int(sorted_states[k]) == state
