"""The paper's grid discretisation of problem (3) (MODEL.md, *The DP grid*).

The flight square is covered by a regular grid of nodes ``spacing`` apart; in
each step of ``delta`` seconds the UAV hovers or moves to one of its eight
neighbours, provided the move is at most ``V_max delta`` long and stays on the
grid. Node ``g`` has the coordinates ``nodes[g]``; ``g = ix * ny + iy``.

The time-expanded graph has ``N + 1`` layers of the grid's nodes; an arc from
``(i, g)`` to ``(i + 1, neighbours[g, a])`` earns the reward ``C(nodes[g])``
(interval ``i`` is spent at ``r_i``). Both the DP and the MIP use this object.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import MissionError, ScenarioError
from trajopt.scenario import Scenario

__all__ = ["ACTIONS", "Grid", "GridProblem"]

#: The nine moves in grid steps ``(dx, dy)``: hover, four axial, four diagonal.
ACTIONS: NDArray[np.int64] = np.array(
    [[0, 0], [1, 0], [0, 1], [-1, 0], [0, -1], [1, 1], [-1, 1], [-1, -1], [1, -1]]
)
ACTIONS.setflags(write=False)

_ON_GRID_TOL_M = 1e-6

#: ``nodes (G, 2) [m] -> C (G,)``: the per-step objective at each node.
RewardFn = Callable[[NDArray[np.float64]], NDArray[np.float64]]


@dataclass(frozen=True, eq=False)
class Grid:
    """A regular grid of nodes over a square and its admissible moves.

    Parameters
    ----------
    lo, hi : float [m]
        The square ``[lo, hi]^2``; nodes at ``lo, lo + spacing, ...`` up to ``hi``.
    spacing : float [m]
        Distance between neighbouring nodes.
    max_step : float [m]
        Longest admissible move in one step, ``V_max delta``.

    Attributes
    ----------
    coords : (n,) [m]
        Node coordinates along each axis (the grid is ``n x n``).
    nodes : (G, 2) [m]
        Node positions, ``G = n^2``.
    actions : (A, 2) int
        The admissible moves among :data:`ACTIONS`, in grid steps.
    neighbours : (G, A) int
        ``neighbours[g, a]`` is the node reached from ``g`` by action ``a``, or ``G``
        (an absorbing "off the grid" index) when the move leaves the grid.
    """

    lo: float
    hi: float
    spacing: float
    max_step: float
    coords: NDArray[np.float64] = field(init=False, repr=False)
    nodes: NDArray[np.float64] = field(init=False, repr=False)
    actions: NDArray[np.int64] = field(init=False, repr=False)
    neighbours: NDArray[np.intp] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not (self.spacing > 0 and math.isfinite(self.spacing)):
            raise ScenarioError(
                f"grid_spacing must be a positive finite number of metres; got {self.spacing!r}"
            )
        n = math.floor((self.hi - self.lo) / self.spacing + 1e-9) + 1
        if n < 2:
            raise ScenarioError(
                f"grid_spacing = {self.spacing:g} m leaves fewer than 2 nodes per side of "
                f"[{self.lo:g}, {self.hi:g}]; it must be at most {self.hi - self.lo:g} m"
            )
        coords = self.lo + self.spacing * np.arange(n)
        ix, iy = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        nodes = np.stack([coords[ix.ravel()], coords[iy.ravel()]], axis=1)
        length = np.hypot(*ACTIONS.T) * self.spacing
        actions = ACTIONS[length <= self.max_step * (1 + 1e-12)]
        if actions.shape[0] < 2:
            raise MissionError(
                f"no move fits in one step: grid_spacing = {self.spacing:g} m exceeds "
                f"V_max * delta = {self.max_step:g} m"
            )
        jx = ix.ravel()[:, None] + actions[None, :, 0]
        jy = iy.ravel()[:, None] + actions[None, :, 1]
        inside = (jx >= 0) & (jx < n) & (jy >= 0) & (jy < n)
        neighbours = np.where(inside, jx * n + jy, n * n)
        for name, value in (
            ("coords", coords),
            ("nodes", nodes),
            ("actions", actions),
            ("neighbours", neighbours),
        ):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @classmethod
    def from_scenario(cls, sc: Scenario, *, spacing: float | None = None) -> Grid:
        """The grid of ``sc.flight_square`` with ``sc.grid_spacing`` (or ``spacing``)."""
        lo, hi = sc.flight_square
        return cls(
            lo, hi, sc.grid_spacing if spacing is None else float(spacing), sc.v_max * sc.delta
        )

    @property
    def n(self) -> int:
        """Nodes per side."""
        return int(self.coords.shape[0])

    @property
    def n_nodes(self) -> int:
        """G = n^2."""
        return int(self.nodes.shape[0])

    @property
    def diagonal(self) -> bool:
        """Whether the diagonal moves are admissible."""
        return bool(np.any(np.all(self.actions != 0, axis=1)))

    def index_of(self, point: ArrayLike, name: str = "point") -> int:
        """Index of the node at ``point`` [m]; :class:`MissionError` if it is not a node."""
        x, y = (float(v) for v in np.asarray(point, dtype=float).ravel()[:2])
        i = np.rint((np.array([x, y]) - self.lo) / self.spacing).astype(int)
        if np.all((i >= 0) & (i < self.n)):
            node = self.coords[i]
            if np.all(np.abs(node - [x, y]) <= _ON_GRID_TOL_M):
                return int(i[0] * self.n + i[1])
        raise MissionError(
            f"{name} = [{x:g}, {y:g}] is not a node of the DP grid (nodes at {self.lo:g} + "
            f"k * {self.spacing:g} m, k = 0..{self.n - 1}, on both axes)"
        )

    def min_steps(self, a: int, b: int) -> int:
        """Fewest moves from node ``a`` to node ``b`` (Chebyshev with diagonals, else Manhattan)."""
        da = abs(a // self.n - b // self.n)
        db = abs(a % self.n - b % self.n)
        return max(da, db) if self.diagonal else da + db


@dataclass(frozen=True, eq=False)
class GridProblem:
    """Problem (3) on the time-expanded grid: what the DP and the MIP solve.

    Attributes
    ----------
    grid : Grid
    n_steps : int
        N.
    start, destination : int
        Node indices.
    rewards : (G,)
        Per-step objective ``C`` at every node.
    """

    grid: Grid
    n_steps: int
    start: int
    destination: int
    rewards: NDArray[np.float64]

    @classmethod
    def build(
        cls, sc: Scenario, n_steps: int, rewards_of: RewardFn, *, spacing: float | None = None
    ) -> GridProblem:
        """Lay the grid, locate start and destination, check reachability, compute rewards.

        Parameters
        ----------
        sc
            The scenario.
        n_steps
            N.
        rewards_of
            ``nodes (G, 2) -> C (G,)``, the per-step objective at each node.
        spacing
            Grid spacing override [m].
        """
        grid = Grid.from_scenario(sc, spacing=spacing)
        start = grid.index_of(sc.start, "start")
        dest = grid.index_of(sc.destination, "destination")
        need = grid.min_steps(start, dest)
        if need > n_steps:
            raise MissionError(
                f"the destination is not reachable on the grid in N = {n_steps} steps "
                f"(it needs at least {need} steps, i.e. T >= {need * sc.delta:g} s)"
            )
        rewards = np.asarray(rewards_of(grid.nodes), dtype=float)
        rewards.setflags(write=False)
        return cls(grid, int(n_steps), start, dest, rewards)
