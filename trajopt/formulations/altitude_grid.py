"""The grid times the altitude levels (docs/model.md, *Altitude as a decision*).

A state is a node ``g`` of the horizontal :class:`~trajopt.formulations.grid.Grid` at a level
``l`` of ``scenario.altitude`` (heights ``min + l s_z``). In one step the UAV makes a
horizontal grid move (every move of at most ``V_max delta``) and, independently, changes its
level by any ``dl`` with ``|dl| s_z <= V_z delta``: the joint moves are the product of the
two sets, so the best joint move is the horizontal best of the vertical best (or the other
way round), each a sliding maximum. Rewards are the per-step objective at ``(x, y, h)``,
``(L, G)``. The DP and the MIP both read this object.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import MissionError, OffGridError, TrajoptError
from trajopt.formulations.grid import Grid, _sliding_max, spacing_hint

if TYPE_CHECKING:
    from trajopt.model.altitude import Altitude
    from trajopt.model.scenario import Scenario
    from trajopt.problem.problem import Problem

__all__ = [
    "AltitudeGrid",
    "AltitudeGridProblem",
    "StateGraph",
    "altitude_grid_problem",
    "level_moves",
    "start_level",
]

#: Relative slack on ``V_z delta``, as the horizontal moves' (:data:`~.grid._REACH_RTOL`).
_REACH_RTOL = 1e-12


def level_moves(reach: int) -> NDArray[np.int64]:
    """The level changes ``0, +1, -1, +2, -2, ..., +reach, -reach``: hold first, then by
    size, climbing before sinking (the DP's tie-break order)."""
    d = np.arange(1, reach + 1)
    return np.concatenate([[0], np.stack([d, -d], axis=1).ravel()]).astype(np.int64)


@dataclass(frozen=True, eq=False)
class AltitudeGrid:
    """The horizontal grid and the altitude levels.

    Parameters
    ----------
    grid : Grid
        The horizontal grid and its moves.
    levels : (L,) [m]
        The altitude levels, ``min + l s_z``.
    reach : int
        The most levels one step may climb or sink, ``floor(V_z delta / s_z)``.

    Attributes
    ----------
    dl : (D,) int
        The level changes of one step (:func:`level_moves`), ``D = 2 reach + 1``.
    """

    grid: Grid
    levels: NDArray[np.float64]
    reach: int
    dl: NDArray[np.int64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        dl = level_moves(self.reach)
        dl.setflags(write=False)
        object.__setattr__(self, "dl", dl)

    @classmethod
    def of(cls, grid: Grid, alt: Altitude, dt: float) -> AltitudeGrid:
        """The levels of ``alt`` on ``grid`` with steps of ``dt`` seconds."""
        reach = math.floor(alt.vz_max * dt * (1 + _REACH_RTOL) / alt.spacing)
        levels = np.array(alt.levels, dtype=float)
        levels.setflags(write=False)
        return cls(grid, levels, min(reach, levels.shape[0] - 1))

    @property
    def n_levels(self) -> int:
        """L."""
        return int(self.levels.shape[0])

    @property
    def n_states(self) -> int:
        """``L G``."""
        return self.n_levels * self.grid.n_nodes

    @cached_property
    def nodes(self) -> NDArray[np.float64]:
        """``(L, G, 3)`` [m]: the position ``(x, y, h)`` of every state."""
        g, n_l = self.grid, self.n_levels
        xy = np.broadcast_to(g.nodes, (n_l, g.n_nodes, 2))
        h = np.broadcast_to(self.levels[:, None, None], (n_l, g.n_nodes, 1))
        out = np.concatenate([xy, h], axis=2)
        out.setflags(write=False)
        return out

    def best_move(self, values: NDArray[np.float64]) -> NDArray[np.float64]:
        r"""``M(l, g) = max_{dl, a} values(l + dl, nb(g, a))`` over the moves on the grid.

        The joint moves are the product of the level changes and the horizontal moves, so
        the max is taken in two passes: along the levels, a sliding max of half-width
        ``reach`` (``-inf`` beyond the lowest and highest levels), then on each level the
        horizontal disk's max of :meth:`~trajopt.formulations.grid.Grid.best_neighbour`
        (one 1-D sliding max per distinct width along ``y``, one shifted max per ``dx``),
        every level at once. A max only ever picks one of its inputs: the bits of a gather
        over every joint move.

        Parameters
        ----------
        values : (L, G)

        Returns
        -------
        (L, G)
        """
        g = self.grid
        n, n_l = g.n, self.n_levels
        v = _sliding_max(np.asarray(values, dtype=float).reshape(n_l, -1).T, self.reach).T
        v = np.ascontiguousarray(v).reshape(n_l, n, n)
        out = np.full((n_l, n, n), -np.inf)
        h = v
        last_w = -1
        for d in range(min(g.half_widths.shape[0], n)):
            w = int(g.half_widths[d])
            if w != last_w:  # widths only shrink with |dx|: each once, every level at once
                h = _sliding_max(v.reshape(n_l * n, n), w).reshape(n_l, n, n)
                last_w = w
            np.maximum(out[:, : n - d], h[:, d:], out=out[:, : n - d])  # dx = +d
            if d:
                np.maximum(out[:, d:], h[:, : n - d], out=out[:, d:])  # dx = -d
        return out.reshape(n_l, n * n)

    def state(self, level: int, node: int) -> int:
        """The index ``l G + g`` of state ``(l, g)`` in :meth:`graph`."""
        return int(level) * self.grid.n_nodes + int(node)

    @cached_property
    def graph(self) -> StateGraph:
        """The states and joint moves as one graph (:class:`StateGraph`), what the MIP's arc
        set (:class:`~trajopt.formulations.arcs.ArcSet`) is built on."""
        g = self.grid
        n_l, g_n, d_n = self.n_levels, g.n_nodes, self.dl.shape[0]
        level = np.repeat(np.arange(n_l), g_n)  # (S,)
        node = np.tile(np.arange(g_n), n_l)
        to_level = level[:, None, None] + self.dl[None, None, :]  # (S, 1, D)
        to_node = g.neighbours[node][:, :, None]  # (S, A, 1)
        inside = (to_level >= 0) & (to_level < n_l) & (to_node < g_n)
        nb = np.where(inside, to_level * g_n + to_node, n_l * g_n).reshape(n_l * g_n, -1)
        actions = np.repeat(g.actions, d_n, axis=0)  # horizontal move outer, as the DP's
        for a in (nb, actions):
            a.setflags(write=False)
        return StateGraph(n_l * g_n, nb.astype(np.intp), actions, g.spacing)

    def min_steps(self, a: tuple[int, int], b: tuple[int, int]) -> int:
        """Fewest steps from state ``a = (l, g)`` to ``b``: the horizontal and the vertical
        moves are independent (each may hold), so the larger of the two counts."""
        flat = self.grid.min_steps(a[1], b[1])
        dz = abs(a[0] - b[0])
        up = 0 if dz == 0 else (math.inf if self.reach == 0 else math.ceil(dz / self.reach))
        return int(max(flat, up)) if math.isfinite(up) else -1


@dataclass(frozen=True, eq=False)
class StateGraph:
    """The grid x levels as one graph of ``S = L G`` states, in the form the MIP's arc set
    reads a :class:`~trajopt.formulations.grid.Grid`.

    Attributes
    ----------
    n_nodes : int
        ``S``; state ``s = l G + g``.
    neighbours : (S, A D) int
        The state each joint move reaches, ``S`` off the grid or the levels.
    actions : (A D, 2) int
        Each joint move's horizontal part [grid steps] (its length and hover are the
        horizontal move's).
    spacing : float [m]
        The horizontal grid's.
    """

    n_nodes: int
    neighbours: NDArray[np.intp]
    actions: NDArray[np.int64]
    spacing: float


@dataclass(frozen=True, eq=False)
class AltitudeGridProblem:
    """Problem (3) with the height a decision, on the time-expanded grid x levels.

    Attributes
    ----------
    grid : AltitudeGrid
    n_steps : int
        N.
    start, destination : (int, int)
        ``(level, node)``.
    rewards : (L, G)
        The per-step objective ``C`` at every state.
    """

    grid: AltitudeGrid
    n_steps: int
    start: tuple[int, int]
    destination: tuple[int, int]
    rewards: NDArray[np.float64]


def _level(alt: Altitude, h: float, name: str) -> int:
    level = alt.level_of(h)
    if level is None:
        raise OffGridError(
            f"the {name} height h_uav = {h:g} m is not an altitude level (levels at "
            f"{alt.min:g} + k * {alt.spacing:g} m up to {alt.max:g} m)"
        )
    return level


def start_level(sc: Scenario) -> int:
    """The altitude level of ``h_uav``, where every UAV starts and ends.

    Raises
    ------
    OffGridError
        If ``h_uav`` is not a level of ``sc.altitude``.
    """
    assert sc.altitude is not None
    return _level(sc.altitude, sc.h_uav, "start and destination")


def altitude_grid_problem(problem: Problem, *, spacing: float | None = None) -> AltitudeGridProblem:
    """The time-expanded grid x levels of ``problem``, with the exact rewards at every state.

    Raises
    ------
    MissionError
        If ``T`` is not a whole number of steps, an endpoint is off the nodes or levels, the
        destination cannot be reached in ``N`` steps, or side constraints are posed.
    """
    note = problem.steps_note()
    if note is not None:
        raise MissionError(f"the grid cannot take {note}")
    sc = problem.scenario
    alt = sc.altitude
    if alt is None:
        raise TrajoptError("altitude_grid_problem needs a scenario with altitude")
    grid = Grid.from_scenario(sc, spacing=spacing)
    try:
        g0 = grid.index_of(sc.start, "start")
        g1 = grid.index_of(sc.destination, "destination")
    except OffGridError as exc:
        raise OffGridError(f"{exc}; {spacing_hint(sc, problem.n_steps, grid.spacing)}") from None
    ag = AltitudeGrid.of(grid, alt, problem.dt)
    level = start_level(sc)
    start, dest = (level, g0), (level, g1)
    need = ag.min_steps(start, dest)
    if need > problem.n_steps:
        raise MissionError(
            f"the destination is not reachable on the grid in N = {problem.n_steps} steps "
            f"(it needs at least {need} steps, i.e. T >= {need * sc.delta:g} s)"
        )
    channel, objective = problem.channel, problem.objective_fn
    pos = ag.nodes.reshape(-1, 3)
    rewards = np.asarray(objective(channel.rates(pos)), dtype=float).reshape(ag.n_levels, -1)
    rewards.setflags(write=False)
    return AltitudeGridProblem(ag, problem.n_steps, start, dest, rewards)
