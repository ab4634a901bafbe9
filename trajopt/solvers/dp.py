"""Backward Bellman recursion on the time-expanded grid: the exact optimum of problem (3)
for the additive per-step objectives.

.. math::
    J_N(g) = 0 \\text{ if } g = \\text{destination else } -\\infty, \\qquad
    J_i(g) = C(g) + \\max_{a \\in \\mathcal{A}} J_{i+1}(\\text{nb}(g, a)),
    \\quad i = N-1, \\dots, 0,

with :math:`\\mathcal{A}` every grid move of at most ``V_max delta``
(:attr:`trajopt.formulations.grid.Grid.actions`). The max over moves is
:meth:`~trajopt.formulations.grid.Grid.best_neighbour`: the move set is a discrete
disk, so it is one 1-D sliding max per row offset, ``O(G R)`` per step for a disk
of radius ``R`` grid steps, not the ``O(G A)`` of a ``(G, A)`` gather (``A ~ pi R^2``).
The path is recovered by a forward rollout that, at each step, looks at the current
node's ``A`` moves only and takes the first maximiser in action order (hover first),
which is the tie-break of an ``argmax`` over the gather.

:func:`bellman_horizons` solves many mission lengths at once: the rewards and moves do
not depend on the step, so the value ``k`` steps before the end is the same for every
``N >= k`` and one recursion to the longest horizon serves them all (proof in its notes).

:func:`bellman_joined` solves the grid fitted to a mission off the paper's grid, joined to
its endpoints by one move each (:class:`~trajopt.formulations.fitted_grid.FittedGrid`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import MissionError, TrajoptError
from trajopt.formulations.fitted_grid import FittedGrid
from trajopt.formulations.grid import Grid, GridProblem

__all__ = ["DPSolution", "JoinedSolution", "bellman", "bellman_horizons", "bellman_joined"]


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
    grid : Grid
        The grid the problem was solved on (for :attr:`policy`).
    """

    value: float
    path: NDArray[np.intp]
    waypoints: NDArray[np.float64]
    values: NDArray[np.float64]
    grid: Grid = field(repr=False)

    @cached_property
    def policy(self) -> NDArray[np.signedinteger]:
        """``(N, G)`` int: the optimal action (index into ``grid.actions``) at each step and node.

        The first maximiser of ``J_{i+1}(nb(g, a))`` in action order, ``0`` (hover)
        where no move reaches the destination in time: what an ``argmax`` over the
        ``(G, A)`` gather gives. Computed on first use from :attr:`values`, in
        ``O(N G A)`` time and ``O(G)`` extra memory (one shifted comparison per move),
        because nothing on the solve path needs it: ``int8`` while ``A <= 127`` (the
        paper's nine moves), ``int16`` beyond.
        """
        grid, values = self.grid, self.values
        n, n_steps = grid.n, values.shape[0] - 1
        a_n = grid.n_actions
        dtype = np.int8 if a_n <= 127 else np.int16 if a_n <= 32767 else np.int32
        policy = np.zeros((n_steps, grid.n_nodes), dtype=dtype)
        for i in range(n_steps):
            head = values[i + 1].reshape(n, n)
            best = np.full((n, n), -np.inf)
            act = policy[i].reshape(n, n)
            for a, (dx, dy) in enumerate(grid.actions.tolist()):
                # Tails (ix, iy) whose head (ix + dx, iy + dy) is on the grid.
                x0, x1 = max(0, -dx), min(n, n - dx)
                y0, y1 = max(0, -dy), min(n, n - dy)
                if x0 >= x1 or y0 >= y1:
                    continue
                cand = head[x0 + dx : x1 + dx, y0 + dy : y1 + dy]
                cur = best[x0:x1, y0:y1]
                better = cand > cur  # strict: an earlier action keeps a tie
                act[x0:x1, y0:y1][better] = a
                np.maximum(cur, cand, out=cur)
        policy.setflags(write=False)
        return policy


def bellman(problem: GridProblem) -> DPSolution:
    """Solve ``problem`` exactly by backward recursion and forward rollout.

    Parameters
    ----------
    problem
        The grid, ``N``, start, destination and per-node rewards ``C (G,)``.

    Returns
    -------
    DPSolution
        The optimum, its path and the value function ``(N+1, G)``.

    Raises
    ------
    MissionError
        If the destination cannot be reached from the start in ``N`` steps.

    Notes
    -----
    ``O(N G R)`` time and ``O(N G)`` memory (the value function): the 10 m grid
    (14,641 nodes, 633 moves, ``N = 30``) takes ~0.04 s, the 5 m grid
    (58,081 nodes, 2,537 moves) ~0.2 s and ~0.3 GiB peak for the whole solve.
    """
    grid = problem.grid
    n_nodes, n = grid.n_nodes, problem.n_steps
    values = np.empty((n + 1, n_nodes))
    values[n] = -np.inf
    values[n, problem.destination] = 0.0
    for i in range(n - 1, -1, -1):
        values[i] = problem.rewards + grid.best_neighbour(values[i + 1])
    value = float(values[0, problem.start])
    if not np.isfinite(value):
        raise MissionError(
            f"the destination is not reachable on the grid in N = {n} steps from the start"
        )
    path = _rollout(grid, values, problem.start)
    for arr in (path, values):
        arr.setflags(write=False)
    return DPSolution(value, path, grid.nodes[path], values, grid)


def bellman_horizons(problem: GridProblem, horizons: Iterable[int]) -> dict[int, DPSolution]:
    """Solve ``problem`` for every mission length in ``horizons`` with one backward recursion.

    Parameters
    ----------
    problem
        The grid, start, destination and per-node rewards ``C (G,)``; its ``n_steps``
        is not used (the horizons replace it).
    horizons
        Mission lengths ``N`` (steps), each a whole number ``>= 0``; repeats are solved once.

    Returns
    -------
    dict
        ``{N: DPSolution}``, each identical (value, path with its tie-breaks, value
        function) to ``bellman`` on the same problem with ``n_steps = N``. The value
        functions are read-only views, newest step first, into one ``(max N + 1, G)``
        array.

    Raises
    ------
    MissionError
        If the destination cannot be reached from the start in one of the ``N`` steps
        (naming the shortest such ``N``).
    TrajoptError
        If a horizon is not a whole number ``>= 0``.

    Notes
    -----
    Why one recursion serves every ``N``: let ``W_0 = 0`` at the destination and
    ``-inf`` elsewhere, and ``W_k = C + M(W_{k-1})`` with ``M`` the max over moves
    (:meth:`~trajopt.formulations.grid.Grid.best_neighbour`). :func:`bellman` for a
    mission of ``N`` steps sets ``J_N = W_0`` and ``J_i = C + M(J_{i+1})``. By
    induction on ``k``, ``J_{N-k} = W_k`` for ``k = 0..N``: true at ``k = 0``, and if
    ``J_{N-k+1} = W_{k-1}`` then ``J_{N-k} = C + M(J_{N-k+1}) = C + M(W_{k-1}) = W_k``.
    The step uses that neither ``C`` nor ``M`` depends on the layer ``i`` (rewards and
    moves are time-invariant), so the value ``k`` steps from the end is the same array
    whatever ``N`` is, computed by the same floating-point operations on the same
    inputs: bit-identical, not only equal in exact arithmetic. So ``W_0 .. W_K``,
    ``K = max N``, hold every horizon's value function (``J^{(N)}_i = W_{N-i}``), and
    each horizon's rollout from its own start layer ``W_N``, which reads only
    ``W_{N-1} .. W_0``, takes the same moves with the same ties as its own solve.
    ``O(K G R)`` time for all horizons instead of ``O(sum N G R)``.
    """
    grid = problem.grid
    wanted = sorted({_horizon(h) for h in horizons})
    if not wanted:
        return {}
    k_max = wanted[-1]
    steps_to_go = np.empty((k_max + 1, grid.n_nodes))
    steps_to_go[0] = -np.inf
    steps_to_go[0, problem.destination] = 0.0
    for k in range(1, k_max + 1):
        steps_to_go[k] = problem.rewards + grid.best_neighbour(steps_to_go[k - 1])
    steps_to_go.setflags(write=False)
    out: dict[int, DPSolution] = {}
    for n in wanted:
        value = float(steps_to_go[n, problem.start])
        if not np.isfinite(value):
            raise MissionError(
                f"the destination is not reachable on the grid in N = {n} steps from the start"
            )
        values = steps_to_go[n::-1]  # values[i] = W_{n-i}: layer i of the n-step mission
        path = _rollout(grid, values, problem.start)
        path.setflags(write=False)
        out[n] = DPSolution(value, path, grid.nodes[path], values, grid)
    return out


@dataclass(frozen=True, eq=False)
class JoinedSolution:
    """What :func:`bellman_joined` returns.

    Attributes
    ----------
    value : float
        The optimal ``J = C(start) + sum_{i=1}^{N-1} C(r_i)``.
    waypoints : (N+1, 2) [m]
        The start, the path's nodes, the destination.
    """

    value: float
    waypoints: NDArray[np.float64]


def bellman_joined(problem: FittedGrid) -> JoinedSolution:
    r"""Solve the fitted grid joined to its endpoints exactly.

    .. math::
        J_{N-1}(g) = C(g) \text{ if } |g - \text{destination}| \le V_{max} dt
        \text{ else } -\infty, \qquad
        J_i(g) = C(g) + \max_{a} J_{i+1}(\text{nb}(g, a)), \quad i = N-2, \dots, 1,

    and ``J = C(start) + max_{g joined to the start} J_1(g)``: the backward recursion of
    :func:`bellman` on layers ``1 .. N-1``, the joining moves at its two ends. The path's
    first node is the first maximiser among the nodes nearest the start, the rest the
    rollout of :func:`bellman` (hover first).

    Raises
    ------
    MissionError
        If no path of the grid joins start and destination in ``N`` steps.
    """
    start, dest, n = problem.start, problem.destination, problem.n_steps
    grid = problem.grid
    if grid is None:  # one step: the straight flight
        return JoinedSolution(problem.start_reward, np.stack([start, dest]))
    values = np.empty((n - 1, grid.n_nodes))  # layers 1 .. N-1
    values[-1] = np.where(problem.last, problem.rewards, -np.inf)
    for i in range(n - 3, -1, -1):
        values[i] = problem.rewards + grid.best_neighbour(values[i + 1])
    heads = values[0][problem.first]
    if not heads.size or not np.isfinite(heads.max()):
        raise MissionError(
            f"no path of the {grid.spacing:.4g} m grid joins start and destination in N = {n} steps"
        )
    g1 = int(problem.first[int(np.argmax(heads))])
    path = _rollout(grid, values, g1)
    waypoints = np.vstack([start, grid.nodes[path], dest])
    waypoints.setflags(write=False)
    return JoinedSolution(problem.start_reward + float(values[0, g1]), waypoints)


def _horizon(h: object) -> int:
    """A mission length in steps, checked: a whole number >= 0 (``bool`` refused)."""
    if isinstance(h, bool) or not isinstance(h, int | np.integer) or h < 0:
        raise TrajoptError(f"horizons must be whole numbers of steps >= 0; got {h!r}")
    return int(h)


def _rollout(grid: Grid, values: NDArray[np.float64], start: int) -> NDArray[np.intp]:
    """The optimal path from ``start``: at each step the first maximiser over the ``A`` moves.

    ``values[i + 1]`` is copied into a buffer with an ``R``-node border of ``-inf``
    (``R`` the longest axial move), so that every move of the current node is a flat
    offset into the buffer and moves off the grid lose the ``argmax`` without a bounds
    check: ``O(A)`` per step after the ``O(G)`` copy.
    """
    n, n_steps = grid.n, values.shape[0] - 1
    r = grid.half_widths.shape[0] - 1
    m = n + 2 * r
    buf = np.full((m, m), -np.inf)
    inner = buf[r : r + n, r : r + n]
    flat = buf.reshape(-1)
    offsets = grid.actions[:, 0] * m + grid.actions[:, 1]
    ix, iy = divmod(int(start), n)
    p = (ix + r) * m + iy + r
    path = np.empty(n_steps + 1, dtype=np.intp)
    path[0] = start
    for i in range(n_steps):
        inner[...] = values[i + 1].reshape(n, n)
        p += int(offsets[int(np.argmax(flat[p + offsets]))])  # ties: the earlier move
        jx, jy = divmod(p, m)
        path[i + 1] = (jx - r) * n + jy - r
    return path
