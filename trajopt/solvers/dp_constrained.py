r"""The Bellman recursion with side constraints: forbidden nodes and moves, a reward per move
(the energy penalty) and a resource state (path-length and energy budgets).

With labels ``l`` (:class:`~trajopt.formulations.grid_side.GridLabels`: move counts, or
rounded units of each resource), the value of being at node ``g`` after step ``i`` having
spent ``l`` is

.. math::
    V_N(g, l) = 0 \text{ if } g = \text{destination and } l \text{ keeps every budget, else }
    -\infty, \qquad
    V_i(g, l) = C(g) + \max_{a \text{ allowed at } g} \left[ w_a + V_{i+1}(\text{nb}(g, a),
    l + \kappa_a) \right],

``w_a`` the move's reward and ``kappa_a`` what it adds to the label (a label beyond the
state's bounds is infeasible). Each step is one shifted maximum per move over the
``(n, n, *labels)`` array, over the labels reachable in ``i`` steps only (a box that grows
with ``i``: a third of the whole for move counts): ``O(N G A L)`` time and ``O(N G L)``
memory; forbidden moves are masked per move, at their tails (the few buffer cells those
tails read are -inf while the move is taken, rather than a mask over the whole array). The
path is rolled out forward, the first maximiser in move order (hover first), as in
:func:`trajopt.solvers.dp.bellman`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from trajopt.formulations.grid import GridProblem
from trajopt.formulations.grid_side import GridSide

__all__ = ["Infeasible", "SideSolution", "bellman_side"]


class Infeasible(Exception):
    """No path of the grid keeps the side constraints; the message says why."""


class SideSolution:
    """What :func:`bellman_side` returns: value, path, waypoints and the final label.

    Attributes
    ----------
    value : float
    path : (N+1,) int
    waypoints : (N+1, 2) [m]
    label : tuple of int
        The final label (move counts or units) of the path.
    spent : (R,) float
        What the path spends of each resource (exact: the counts' cost; rounded: a bound).
    """

    def __init__(self, value: float, path: NDArray[np.intp], waypoints: NDArray[np.float64],
                 label: tuple[int, ...], spent: NDArray[np.float64]) -> None:  # fmt: skip
        self.value, self.path, self.waypoints = value, path, waypoints
        self.label, self.spent = label, spent


def bellman_side(problem: GridProblem) -> SideSolution:
    """The exact optimum of ``problem`` under its side constraints (``problem.side``).

    Raises
    ------
    Infeasible
        When no path from the start reaches the destination in ``N`` steps within them.
    """
    side = problem.side
    assert side is not None
    grid, n_steps = problem.grid, problem.n_steps
    n, a_n = grid.n, grid.n_actions
    rewards = np.array(problem.rewards, dtype=float)
    if side.node_allowed is not None:
        rewards[~side.node_allowed] = -np.inf
    labels = side.labels
    lshape = labels.shape if labels is not None else ()
    step = labels.step if labels is not None else np.zeros((a_n, 0), dtype=np.intp)
    w = side.move_reward if side.move_reward is not None else np.zeros(a_n)
    blocked = _blocked_masks(side, n, a_n)
    # per step, the values of the labels reachable by then (the box below): a third of the
    # whole array for move counts, and no fill of the rest
    values: list[NDArray[np.float64]] = [np.empty(0)] * n_steps
    values.append(np.full((n, n, *lshape), -np.inf))
    dx, dy = divmod(problem.destination, n)
    values[n_steps][dx, dy] = np.where(labels.feasible, 0.0, -np.inf) if labels else 0.0
    r = int(np.abs(grid.actions).max())
    # per move, the buffer cells its blocked tails read: -inf there while the move is taken
    heads = [None if b is None else _heads(grid.actions[a], r, b) for a, b in enumerate(blocked)]
    smax = step.max(axis=0) if step.size else np.zeros(0, dtype=np.intp)
    buf = np.full((n + 2 * r, n + 2 * r, *(np.array(lshape) + smax)), -np.inf)
    inner = buf[(slice(r, r + n), slice(r, r + n), *(slice(0, s) for s in lshape))]
    rew = rewards.reshape(n, n, *([1] * len(lshape)))
    for i in range(n_steps - 1, -1, -1):
        # step i reads labels below box(i) + smax <= box(i + 1) only: what lies beyond in the
        # buffer (a later step's values, or the padding) is never read
        later = values[i + 1]
        inner[(slice(None), slice(None), *(slice(0, b) for b in later.shape[2:]))] = later
        # labels reachable in i steps from the start: at most i times the largest increment
        box = tuple(min(s, i * int(m) + 1) for s, m in zip(lshape, smax, strict=True))
        best = np.empty(0)
        for a in range(a_n):
            window = _window(grid.actions[a], step[a], r, n, box)
            kept = None
            if heads[a] is not None:  # a blocked tail reads -inf: as masking it, bit for bit
                cells = (*heads[a], *window[2:])
                kept = buf[cells].copy()
                buf[cells] = -np.inf
            cand = buf[window]
            if a == 0:  # the first move's values start the maximum (-inf elsewhere)
                best = cand + w[a] if w[a] else cand.copy()
            else:
                np.maximum(best, cand + w[a] if w[a] else cand, out=best)
            if kept is not None:
                buf[cells] = kept
        values[i] = np.add(best, rew, out=best)
    sx, sy = divmod(problem.start, n)
    origin = (sx, sy, *([0] * len(lshape)))
    value = float(values[0][origin])
    if not np.isfinite(value):
        raise Infeasible(_why(problem))
    path, label = _rollout(problem, values, step, w, blocked, origin)
    spent = labels.spent[label] if labels is not None else np.zeros(0)
    return SideSolution(value, path, grid.nodes[path], label, np.asarray(spent, dtype=float))


def _window(move: NDArray[np.int64], kappa: NDArray[np.intp], r: int, n: int,
            lshape: tuple[int, ...]) -> tuple[slice, ...]:  # fmt: skip
    """The slice of the padded buffer holding ``V(nb(g, a), l + kappa_a)`` for every tail."""
    ddx, ddy = int(move[0]), int(move[1])
    return (
        slice(r + ddx, r + ddx + n),
        slice(r + ddy, r + ddy + n),
        *(slice(int(k), int(k) + s) for k, s in zip(kappa, lshape, strict=True)),
    )


def _heads(move: NDArray[np.int64], r: int, blocked: NDArray[np.bool_]) -> tuple[NDArray, NDArray]:
    """The padded buffer's ``(x, y)`` indices of the heads of ``move`` from its blocked
    tails (distinct: one move from distinct tails)."""
    ix, iy = np.nonzero(blocked)
    return ix + r + int(move[0]), iy + r + int(move[1])


def _blocked_masks(side: GridSide, n: int, a_n: int) -> list[NDArray[np.bool_] | None]:
    """Per move, the ``(n, n)`` tails it is forbidden from (None: none)."""
    out: list[NDArray[np.bool_] | None] = [None] * a_n
    for a in np.unique(side.blocked_action).tolist():
        m = np.zeros(n * n, dtype=bool)
        m[side.blocked_from[side.blocked_action == a]] = True
        out[a] = m.reshape(n, n)
    return out


def _rollout(
    problem: GridProblem,
    values: list[NDArray[np.float64]],
    step: NDArray[np.intp],
    w: NDArray[np.float64],
    blocked: list[NDArray[np.bool_] | None],
    origin: tuple[int, ...],
) -> tuple[NDArray[np.intp], tuple[int, ...]]:
    """The optimal path: at each step the first maximiser over the moves (hover first)."""
    grid, n = problem.grid, problem.grid.n
    acts = grid.actions
    x, y, lab = origin[0], origin[1], np.array(origin[2:], dtype=np.intp)
    path = np.empty(problem.n_steps + 1, dtype=np.intp)
    path[0] = problem.start
    for i in range(problem.n_steps):
        jx, jy = x + acts[:, 0], y + acts[:, 1]
        nl = lab[None, :] + step
        lshape = values[i + 1].shape[2:]  # the labels reachable after step i + 1
        ok = (jx >= 0) & (jx < n) & (jy >= 0) & (jy < n)
        ok &= np.all(nl < np.array(lshape, dtype=np.intp), axis=1) if lshape else True
        ok &= np.array([b is None or not b[x, y] for b in blocked])
        cand = np.full(acts.shape[0], -np.inf)
        idx = np.flatnonzero(ok)
        cand[idx] = values[i + 1][(jx[idx], jy[idx], *nl[idx].T)] + w[idx]
        a = int(np.argmax(cand))  # ties: the earlier move
        x, y, lab = int(jx[a]), int(jy[a]), nl[a]
        path[i + 1] = x * n + y
    return path, tuple(int(v) for v in lab)


def _why(problem: GridProblem) -> str:
    """Which side constraint leaves no path, as far as a closed look can tell."""
    side = problem.side
    assert side is not None
    grid = problem.grid
    if side.node_allowed is not None:
        for what, g in (("start", problem.start), ("destination", problem.destination)):
            if not side.node_allowed[g]:
                return f"the {what} lies in a no-fly zone"
    names = []
    if side.node_allowed is not None or side.blocked_from.size:
        names.append("the no-fly zones")
    if side.labels is not None:
        names += [r.name + " budget" for r in side.labels.resources]
    return (
        f"no path of the {grid.spacing:g} m grid reaches the destination in N = "
        f"{problem.n_steps} steps within {' and '.join(names) or 'the side constraints'}"
    )
