r"""The joint grid of two UAVs: problem (3) for a fleet on the time-expanded product graph
(docs/model.md, *Several UAVs*, *The joint DP*).

Each UAV ``u`` flies the grid of :mod:`trajopt.formulations.grid` with its own moves
``A_u`` (every grid move within its ``v_max delta``). A joint state is a pair of nodes
``(g_0, g_1)``, ``G^2`` of them (28,561 on the paper's grid), with the reward
``C(g_0, g_1)``, the per-step objective with both UAVs there. A joint move is a pair of moves
``(a_0, a_1)`` (``A_0 A_1``, 81 on the paper's grid), allowed when the two straight segments
keep the separation throughout: with ``o`` the offset of UAV 0 from UAV 1 and
``e = a_0 - a_1`` the change of it over the step (grid steps of ``h``),

.. math::
    \min_{\tau \in [0, 1]} h\,|o + \tau e| \ge d_{sep}

(the closed form of :func:`trajopt.motion.fleet_verdict.closest_approach`, judged with the
verdict's own tolerance). Whether a joint move is allowed depends on ``o`` and the move
only, so it is one table per joint move over the offsets near zero: a move can only break
the separation when ``h |o| < d_sep + h |e|``, and every offset beyond that window keeps it.
A state closer than ``d_sep`` is no state of a path (``close``); a joint move is *blocked*
only where both its ends are states and its segments still come too close between them
(two UAVs swapping nodes, or crossing diagonals), a few offsets of a few moves.

Joint moves are ordered UAV 0's move first, then UAV 1's, each in the grid's order (hover
first): the DP's ties follow it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import MissionError
from trajopt.formulations.grid import Grid
from trajopt.model.fleet import fleet_of
from trajopt.motion.fleet_verdict import SEPARATION_TOL_M, closest_approach
from trajopt.util.limits import EVAL_CHUNK_ELEMENTS

if TYPE_CHECKING:
    from trajopt.model.scenario import Scenario
    from trajopt.problem.problem import Problem

__all__ = ["JointGrid", "JointGridProblem", "joint_grid_problem", "member_grids"]


@dataclass(frozen=True, eq=False)
class JointGrid:
    """Two UAVs on one grid of nodes, each with its own moves, kept ``separation`` apart.

    Parameters
    ----------
    grids : (Grid, Grid)
        Each UAV's grid: the same nodes (square and spacing), its own ``actions``.
    separation : float [m]
        ``d_sep``.

    Attributes
    ----------
    moves : (J, 4) int
        The joint moves ``(dx_0, dy_0, dx_1, dy_1)`` [grid steps], ``J = A_0 A_1``, UAV 0's
        move major.
    window : int
        ``w``: offsets with ``|o_x|`` or ``|o_y|`` above it keep the separation under every
        joint move.
    keeps : (J, 2w + 1, 2w + 1) bool
        ``keeps[j, o_x + w, o_y + w]``: joint move ``j`` from offset ``o`` keeps it.
    near : (2w + 1, 2w + 1) bool
        ``near[o_x + w, o_y + w]``: the nodes themselves are closer than ``d_sep``.
    """

    grids: tuple[Grid, Grid]
    separation: float
    moves: NDArray[np.int64] = field(init=False, repr=False)
    window: int = field(init=False)
    keeps: NDArray[np.bool_] = field(init=False, repr=False)
    near: NDArray[np.bool_] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        g0, g1 = self.grids
        a0, a1 = g0.actions, g1.actions
        moves = np.concatenate(
            [np.repeat(a0, a1.shape[0], axis=0), np.tile(a1, (a0.shape[0], 1))], axis=1
        )
        e = moves[:, :2] - moves[:, 2:]  # (J, 2): the change of the offset over a step
        reach = float(np.max(np.hypot(e[:, 0], e[:, 1])))
        w = min(g0.n - 1, math.ceil(self.separation / g0.spacing + reach))
        o = np.arange(-w, w + 1)
        off = np.stack(np.meshgrid(o, o, indexing="ij"), axis=-1)  # (W, W, 2)
        h = g0.spacing
        d0 = off[None] * h
        d1 = (off[None] + e[:, None, None, :]) * h
        dist, _ = closest_approach(d0, d1)
        keeps = dist >= self.separation - SEPARATION_TOL_M
        near = np.hypot(off[..., 0], off[..., 1]) * h < self.separation - SEPARATION_TOL_M
        for name, value in (("moves", moves), ("window", w), ("keeps", keeps), ("near", near)):
            if isinstance(value, np.ndarray):
                value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def n(self) -> int:
        """Nodes per side."""
        return self.grids[0].n

    @property
    def n_states(self) -> int:
        """``G^2``: joint states ``s = g_0 G + g_1``."""
        return self.grids[0].n_nodes ** 2

    @property
    def n_moves(self) -> int:
        """``J = A_0 A_1``."""
        return int(self.moves.shape[0])

    @property
    def radius(self) -> int:
        """The longest axial component of any move [grid steps]."""
        return int(np.max(np.abs(self.moves)))

    def allowed_from(self, offset: tuple[int, int]) -> NDArray[np.bool_]:
        """``(J,)``: which joint moves keep the separation from the node offset ``offset``
        (UAV 0's node less UAV 1's, in grid steps)."""
        w = self.window
        ox, oy = offset
        if abs(ox) > w or abs(oy) > w:
            return np.ones(self.n_moves, dtype=bool)
        return self.keeps[:, ox + w, oy + w]

    def _states_at(self, offsets: NDArray[np.intp]) -> NDArray[np.intp]:
        """The flat indices into the ``(n, n, n, n)`` states ``(x_0, y_0, x_1, y_1)`` whose
        node offset is one of ``offsets`` (``(L, 2)`` window indices, ``o + w``)."""
        n, w = self.n, self.window
        parts = [np.empty(0, dtype=np.intp)]
        for ix, iy in offsets.tolist():
            ox, oy = ix - w, iy - w
            x1 = np.arange(max(0, -ox), min(n, n - ox))
            y1 = np.arange(max(0, -oy), min(n, n - oy))
            xx, yy = np.meshgrid(x1, y1, indexing="ij")
            parts.append(((((xx + ox) * n + yy + oy) * n + xx) * n + yy).ravel())
        flat = np.concatenate(parts).astype(np.intp)
        flat.setflags(write=False)
        return flat

    @cached_property
    def close(self) -> NDArray[np.intp]:
        """The states whose two nodes are closer than ``d_sep`` (flat indices): no path
        visits them."""
        return self._states_at(np.argwhere(self.near))

    @cached_property
    def blocked(self) -> tuple[NDArray[np.intp], ...]:
        """Per joint move, the states (flat indices) from which it breaks the separation
        between two states that keep it: its tail and its head are not :attr:`close`
        (whether the head is on the grid is the recursion's affair)."""
        w = self.window
        out = []
        for j, (dx0, dy0, dx1, dy1) in enumerate(self.moves.tolist()):
            bad = ~self.keeps[j] & ~self.near
            ix, iy = np.nonzero(bad)
            hx, hy = ix + dx0 - dx1, iy + dy0 - dy1  # the head's offset, window indices
            inside = (hx >= 0) & (hx <= 2 * w) & (hy >= 0) & (hy <= 2 * w)
            head_near = np.zeros(ix.shape, dtype=bool)
            head_near[inside] = self.near[hx[inside], hy[inside]]
            out.append(self._states_at(np.stack([ix, iy], axis=1)[~head_near]))
        return tuple(out)


@dataclass(frozen=True, eq=False)
class JointGridProblem:
    """Problem (3) of two UAVs on the joint time-expanded grid: what the joint DP solves.

    Attributes
    ----------
    grid : JointGrid
    n_steps : int
        N.
    start, destination : (int, int)
        Each UAV's node.
    rewards : (G^2,)
        ``C`` at every joint state ``s = g_0 G + g_1``.
    off_states : (L,) int
        The joint states a UAV's node of which lies in a no-fly zone (no path visits them).
    off_moves : tuple of (B_j,) int, one per joint move
        The states from which joint move ``j`` flies a UAV's segment into a zone.
    """

    grid: JointGrid
    n_steps: int
    start: tuple[int, int]
    destination: tuple[int, int]
    rewards: NDArray[np.float64]
    off_states: NDArray[np.intp] = field(default_factory=lambda: np.empty(0, dtype=np.intp))
    off_moves: tuple[NDArray[np.intp], ...] = ()

    def state(self, g0: int, g1: int) -> int:
        """The joint state of UAV 0 at node ``g0`` and UAV 1 at ``g1``."""
        return int(g0) * self.grid.grids[0].n_nodes + int(g1)


def joint_grid_problem(problem: Problem, *, spacing: float | None = None) -> JointGridProblem:
    """The joint grid of a two-UAV ``problem``: each UAV's grid and nodes, the joint rewards.

    Raises
    ------
    MissionError
        As :func:`member_grids`.
    """
    sc = problem.scenario
    grids, ends = member_grids(problem, spacing=spacing)
    jg = JointGrid((grids[0], grids[1]), sc.separation)
    rewards = _joint_rewards(problem, grids[0].nodes)
    rewards.setflags(write=False)
    start = (ends[0][0], ends[1][0])
    destination = (ends[0][1], ends[1][1])
    jp = JointGridProblem(jg, problem.n_steps, start, destination, rewards)
    return _with_zones(problem, jp) if problem.constraints else jp


def _with_zones(problem: Problem, jp: JointGridProblem) -> JointGridProblem:
    """``jp`` with the no-fly zones of ``problem`` for both UAVs: the joint states with a
    node inside one, and per joint move the states from which a UAV's segment enters one
    (each UAV's grid form, :func:`~trajopt.formulations.fleet_grid.zone_mask`)."""
    from trajopt.formulations.fleet_grid import zone_mask

    g0, g1 = jp.grid.grids
    n_g = g0.n_nodes
    every = np.arange(n_g)
    (ok0, b0, a0), (ok1, b1, a1) = zone_mask(problem, g0), zone_mask(problem, g1)
    off = np.union1d(np.flatnonzero(~ok0)[:, None] * n_g + every, every[:, None] * n_g
                     + np.flatnonzero(~ok1)).astype(np.intp)  # fmt: skip
    n_a1 = g1.n_actions
    moves = []
    for j in range(jp.grid.n_moves):
        i0, i1 = divmod(j, n_a1)
        tails0 = b0[a0 == i0]
        tails1 = b1[a1 == i1]
        states = np.union1d(tails0[:, None] * n_g + every, every[:, None] * n_g + tails1)
        moves.append(states.astype(np.intp))
    return dataclasses.replace(jp, off_states=off, off_moves=tuple(moves))


def member_grids(
    problem: Problem, *, spacing: float | None = None
) -> tuple[tuple[Grid, ...], list[tuple[int, int]]]:
    """Each UAV's grid (its own moves) and its start and destination nodes.

    Raises
    ------
    MissionError
        If a UAV's start or destination is not a node, no move of a UAV fits in one step,
        or a UAV cannot reach its destination in ``N`` steps on its own (naming the UAV).
    """
    sc = problem.scenario
    fleet = fleet_of(sc)
    members = [fleet.member(sc, u) for u in range(fleet.n)]
    grids = tuple(_grid_of(u, m, spacing) for u, m in enumerate(members))
    ends = []
    for u, (m, g) in enumerate(zip(members, grids, strict=True)):
        a = g.index_of(m.start, f"uavs[{u}].start")
        b = g.index_of(m.destination, f"uavs[{u}].destination")
        need = g.min_steps(a, b)
        if need > problem.n_steps:
            raise MissionError(
                f"UAV {u} cannot reach its destination on the grid in N = {problem.n_steps} "
                f"steps (it needs at least {need} steps, i.e. T >= {need * sc.delta:g} s)"
            )
        ends.append((a, b))
    return grids, ends


def _grid_of(u: int, member: Scenario, spacing: float | None) -> Grid:
    """UAV ``u``'s grid (its own moves), a refusal naming the UAV."""
    try:
        return Grid.from_scenario(member, spacing=spacing)
    except MissionError as exc:
        raise MissionError(f"UAV {u}: {exc}") from None


def _joint_rewards(problem: Problem, nodes: NDArray[np.float64]) -> NDArray[np.float64]:
    """``C(g_0, g_1)`` at every joint state ``(G^2,)``: the rates of both UAVs at their
    nodes, from each node's powers computed once and gathered, a block of states at a time
    (within :data:`~trajopt.util.limits.EVAL_CHUNK_ELEMENTS` per UAV).

    The UAVs are alike transmitters (one power, height and antenna), so swapping them swaps
    only their indices: every sum of the association adds the same two numbers (``a + b``
    is ``b + a`` in floating point), a tie goes to the same power, and the cell sizes swap
    with the UAVs. So ``C(g_1, g_0)`` is ``C(g_0, g_1)`` bit for bit, and only the pairs
    ``g_0 <= g_1`` are computed.
    """
    channel, objective = problem.channel, problem.objective_fn
    node_powers = channel.node_powers(nodes)
    g = nodes.shape[0]
    first, second = np.triu_indices(g)
    block = max(1, EVAL_CHUNK_ELEMENTS // max(1, problem.scenario.n_ue))
    half = np.empty(first.size)
    for lo in range(0, first.size, block):
        pairs = np.stack([first[lo : lo + block], second[lo : lo + block]], axis=1)
        half[lo : lo + block] = objective(channel.rates_of(channel.gather(node_powers, pairs)))
    out = np.empty(g * g)
    out[first * g + second] = half
    out[second * g + first] = half
    return out
