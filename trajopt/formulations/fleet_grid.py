r"""One UAV of a fleet on the grid against the other UAVs' fixed paths: the subproblem of the
coordinate descent of single-UAV DPs (docs/model.md, *Several UAVs*, *Coordinate descent*).

UAV ``u`` flies its own grid (its own moves, :class:`~trajopt.formulations.grid.Grid`); every
other UAV ``v`` of the active set flies its fixed waypoints ``q_{i,v}``. The reward of node
``g`` at step ``i`` is the per-step objective with ``u`` at ``g`` and every other UAV at
``q_{i,v}``: a reward per step, ``R_i(g)``, ``(N, G)``. A move ``a`` from ``g`` at step ``i``
is allowed when both straight segments keep ``d_sep`` from each other UAV's segment
``q_{i,v} -> q_{i+1,v}`` throughout (the closed form of
:func:`~trajopt.motion.fleet_verdict.closest_approach`, with the verdict's tolerance). Only
nodes within ``d_sep + |a|_{max} + |q_{i+1,v} - q_{i,v}|`` of ``q_{i,v}`` can break it (beyond,
``|d_0 + \tau e| \ge |d_0| - |e| \ge d_{sep}``), so the blocked moves are listed per step, a
few nodes each, not held as an ``(N, G, A)`` table.

With the height a decision (:class:`FixedOthersAltitudeProblem`) the UAV's states are the
grid x altitude levels, ``R_i(l, g)`` ``(N, L, G)``, and the separation being horizontal, a
move is blocked by its horizontal part at every level: the same per-step lists.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from trajopt.formulations.grid import Grid
from trajopt.motion.fleet_verdict import SEPARATION_TOL_M, closest_approach
from trajopt.util.limits import EVAL_CHUNK_ELEMENTS

if TYPE_CHECKING:
    from trajopt.formulations.altitude_grid import AltitudeGrid
    from trajopt.model.fleet_channel import FleetChannel
    from trajopt.problem.objectives import Objective
    from trajopt.problem.problem import Problem

__all__ = [
    "FixedOthersAltitudeProblem",
    "FixedOthersProblem",
    "blocked_moves",
    "fixed_others_rewards",
    "zone_mask",
]


@dataclass(frozen=True, eq=False)
class FixedOthersProblem:
    """One UAV's grid problem with the others fixed.

    Attributes
    ----------
    grid : Grid
        The UAV's grid (its own moves).
    n_steps : int
        N.
    start, destination : int
        Its nodes.
    rewards : (N, G)
        ``R_i(g)``.
    blocked : tuple of (nodes (B,), actions (B,)) int arrays, one per step
        The moves ``(g, a)`` from step ``i`` that break the separation to some other UAV.
    """

    grid: Grid
    n_steps: int
    start: int
    destination: int
    rewards: NDArray[np.float64]
    blocked: tuple[tuple[NDArray[np.intp], NDArray[np.intp]], ...]


@dataclass(frozen=True, eq=False)
class FixedOthersAltitudeProblem:
    """One UAV's grid x levels problem with the other UAVs fixed.

    Attributes
    ----------
    grid : AltitudeGrid
        The UAV's horizontal grid (its own moves) and the levels.
    n_steps : int
        N.
    start, destination : (int, int)
        ``(level, node)``.
    rewards : (N, L, G)
        ``R_i(l, g)``: the per-step objective with the UAV at state ``(l, g)`` and the others
        at their step-``i`` positions.
    blocked : tuple of (nodes (B,), actions (B,)) int arrays, one per step
        The horizontal moves ``(g, a)`` from step ``i`` that break the separation to some
        other UAV (:func:`~trajopt.formulations.fleet_grid.blocked_moves`), at every level.
    """

    grid: AltitudeGrid
    n_steps: int
    start: tuple[int, int]
    destination: tuple[int, int]
    rewards: NDArray[np.float64]
    blocked: tuple[tuple[NDArray[np.intp], NDArray[np.intp]], ...]


def fixed_others_rewards(
    channel: FleetChannel,
    objective: Objective,
    nodes: NDArray[np.float64],
    own: int,
    others: NDArray[np.float64],
) -> NDArray[np.float64]:
    """``R_i(g)`` ``(N, G)``: the objective with the UAV of index ``own`` (in the channel's
    fleet order) at node ``g`` and the others at their step-``i`` positions.

    Parameters
    ----------
    channel : FleetChannel
        The channel of the active fleet (``U'`` UAVs).
    objective : Objective
        ``rates (P, K) -> C (P,)``.
    nodes : (G, D) [m]
        Where the UAV may be: a grid's nodes ``(x, y)``, or with altitude every state's
        ``(x, y, h)``.
    own : int
        The UAV's index among the ``U'``.
    others : (N+1, U' - 1, D) [m]
        The other UAVs' fixed waypoints, in the channel's order without ``own``.
    """
    n_g = nodes.shape[0]
    n_steps, n_other = others.shape[0] - 1, others.shape[1]
    # each point's powers once: the nodes, then the others' waypoints (step-major)
    points = np.concatenate([nodes, others[:n_steps].reshape(-1, nodes.shape[1])])
    node_powers = channel.node_powers(points)
    cols = [c for c in range(n_other + 1) if c != own]
    k = max(1, int(node_powers[0].shape[1]))
    block = max(1, EVAL_CHUNK_ELEMENTS // (k * (n_other + 1) * n_g))
    out = np.empty((n_steps, n_g))
    for lo in range(0, n_steps, block):
        steps = np.arange(lo, min(n_steps, lo + block))
        index = np.empty((steps.size, n_g, n_other + 1), dtype=np.intp)
        index[:, :, own] = np.arange(n_g)[None, :]
        for j, c in enumerate(cols):
            index[:, :, c] = (n_g + steps * n_other + j)[:, None]
        pw = channel.gather(node_powers, index.reshape(-1, n_other + 1))
        rates = channel.rates_of(pw)
        out[steps] = np.asarray(objective(rates), dtype=float).reshape(steps.size, n_g)
    return out


def blocked_moves(
    grid: Grid, others: NDArray[np.float64], separation: float
) -> tuple[tuple[NDArray[np.intp], NDArray[np.intp]], ...]:
    """Per step, the moves ``(g, a)`` of a UAV on ``grid`` whose segment comes closer than
    ``separation`` [m] to one of the ``others`` ``(N+1, V, 2)`` [m] flying straight, or
    that starts at a node already closer (the module's window: only nodes near each other
    UAV are examined)."""
    nodes = grid.nodes
    moves = grid.actions * grid.spacing  # (A, 2) [m]
    reach = float(np.max(np.hypot(moves[:, 0], moves[:, 1])))
    n_steps = others.shape[0] - 1
    out = []
    for i in range(n_steps):
        bad_g: list[NDArray[np.intp]] = []
        bad_a: list[NDArray[np.intp]] = []
        for v in range(others.shape[1]):
            q0, q1 = others[i, v], others[i + 1, v]
            window = separation + reach + float(np.hypot(*(q1 - q0)))
            near = np.flatnonzero(np.hypot(*(nodes - q0).T) < window)
            if near.size == 0:
                continue
            d0 = (nodes[near] - q0)[:, None, :]  # (B, 1, 2)
            d1 = nodes[near][:, None, :] + moves[None, :, :] - q1  # (B, A, 2)
            dist, _ = closest_approach(np.broadcast_to(d0, d1.shape), d1)
            g_idx, a_idx = np.nonzero(dist < separation - SEPARATION_TOL_M)
            bad_g.append(near[g_idx])
            bad_a.append(a_idx)
        g_all = np.concatenate(bad_g) if bad_g else np.empty(0, dtype=np.intp)
        a_all = np.concatenate(bad_a) if bad_a else np.empty(0, dtype=np.intp)
        out.append((g_all.astype(np.intp), a_all.astype(np.intp)))
    return tuple(out)


def zone_mask(
    problem: Problem, grid: Grid
) -> tuple[NDArray[np.bool_], NDArray[np.intp], NDArray[np.intp]]:
    """What the problem's no-fly zones take from one UAV's grid (every UAV keeps out of
    every zone): the nodes allowed ``(G,)`` and the moves ``(g, a)`` whose segments enter a
    zone between two allowed nodes (the zones' own grid forms)."""
    ok = np.ones(grid.n_nodes, dtype=bool)
    gs, acts = [np.empty(0, dtype=np.intp)], [np.empty(0, dtype=np.intp)]
    for c in problem.constraints:
        if c.type != "no_fly":  # the budgets are not the grid's with a fleet
            continue
        mask = c.grid_form(problem, grid)
        ok &= mask.node_allowed
        gs.append(mask.blocked_from)
        acts.append(mask.blocked_action)
    return ok, np.concatenate(gs).astype(np.intp), np.concatenate(acts).astype(np.intp)
