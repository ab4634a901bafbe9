r"""The grid fitted to a mission off the paper's grid: what the continuous methods' DP start
solves when the paper's grid cannot take the problem (``docs/offgrid.md``).

The paper's grid needs the start and the destination on its nodes and ``T`` a whole number
of steps of ``delta``. The fitted grid needs neither. Its step is the problem's,
``dt = T / N`` (:meth:`~trajopt.model.scenario.Scenario.steps`); its spacing is

.. math::
    h = \min\left(h_0, \frac{V_{max}\, dt}{\sqrt 2}\right),

``h_0`` the scenario's ``grid_spacing``: the coarsest spacing not above the paper's whose
diagonal move still fits in one step, so that the paper's nine moves (hover, four axial,
four diagonal) stay moves (at ``dt = delta = 8`` s, ``V_max dt / sqrt 2 = 100.1`` m and
``h = 100`` m: the paper's own grid). Its nodes are the paper's lattice, ``lo + k h``; the
start and the destination are joined to it by one move each, as a roadmap joins a query's
endpoints to its nearest nodes:

.. math::
    r_0 = \text{start}, \qquad r_1, \dots, r_{N-1} \in \text{nodes}, \qquad
    r_N = \text{destination}, \qquad |r_{i+1} - r_i| \le V_{max}\, dt,

the moves between nodes those of the grid (:func:`~trajopt.formulations.grid.disk_moves`),
the first and the last any node within one step of the endpoint. Every point of the square
is within ``sqrt 2 h <= V_max dt`` of a node, so each endpoint has a node to join.
``J = C(start) + sum_{i=1}^{N-1} C(r_i)`` is the paper's objective on this graph, which
:func:`trajopt.solvers.dp.bellman_joined` maximises exactly. With one step (``N = 1``) the
only path is the straight flight, and no grid is laid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from trajopt.formulations.grid import Grid
from trajopt.model.scenario import Scenario
from trajopt.problem.problem import Problem
from trajopt.problem.rate_map import node_rewards

__all__ = ["FittedGrid", "fitted_spacing"]

#: Relative slack on ``V_max dt`` of a joining move (the grid's own on its moves).
_REACH_RTOL = 1e-12


def fitted_spacing(sc: Scenario, dt: float) -> float:
    """The fitted grid's spacing ``min(grid_spacing, V_max dt / sqrt 2)`` [m] at the step
    ``dt`` [s]."""
    return min(float(sc.grid_spacing), sc.v_max * dt / math.sqrt(2.0))


@dataclass(frozen=True, eq=False)
class FittedGrid:
    """The time-expanded fitted grid of one problem, joined to its endpoints.

    Attributes
    ----------
    grid : Grid or None
        The lattice (None for a single step: the straight flight is the only path).
    n_steps : int
        ``N``.
    dt : float [s]
        The step ``T / N``.
    start, destination : (2,) [m]
    rewards : (G,)
        ``C`` at every node.
    start_reward : float
        ``C(start)`` (the first interval is spent at the start).
    first : (F,) int
        The nodes within one step of the start, nearest first (ties: lowest index).
    last : (G,) bool
        The nodes within one step of the destination.
    """

    grid: Grid | None
    n_steps: int
    dt: float
    start: NDArray[np.float64]
    destination: NDArray[np.float64]
    rewards: NDArray[np.float64]
    start_reward: float
    first: NDArray[np.intp]
    last: NDArray[np.bool_]

    @classmethod
    def build(cls, problem: Problem) -> FittedGrid:
        """Lay the fitted grid of ``problem`` (its side constraints are not carried: the
        caller takes this grid only for a problem without them) and compute its rewards."""
        sc, dt, n = problem.scenario, problem.dt, problem.n_steps
        start = np.asarray(sc.start, dtype=float)
        dest = np.asarray(sc.destination, dtype=float)
        objective, channel = problem.objective_fn, problem.channel
        start_reward = float(objective(channel.rates(start[None, :]))[0])
        empty = np.zeros(0)
        if n == 1:
            return cls(None, 1, dt, start, dest, empty, start_reward, np.zeros(0, np.intp),
                       np.zeros(0, bool))  # fmt: skip
        lo, hi = sc.flight_square
        grid = Grid(lo, hi, fitted_spacing(sc, dt), sc.v_max * dt)
        reach = grid.max_step * (1 + _REACH_RTOL)
        d_start = np.hypot(*(grid.nodes - start).T)
        near = np.flatnonzero(d_start <= reach)
        first = near[np.argsort(d_start[near], kind="stable")]
        last = np.hypot(*(grid.nodes - dest).T) <= reach
        rewards = node_rewards(channel.rates, objective, grid.nodes, sc.n_ue)
        for a in (first, last, rewards):
            a.setflags(write=False)
        return cls(grid, int(n), dt, start, dest, rewards, start_reward, first, last)

    def describe(self) -> dict[str, object]:
        """What a start's ``stats["dp_grid"]`` says of the grid: ``spacing_m`` (None
        without a lattice), ``step_s``, ``n_nodes``, ``n_moves``."""
        g = self.grid
        return {
            "spacing_m": None if g is None else g.spacing,
            "step_s": self.dt,
            "n_nodes": 0 if g is None else g.n_nodes,
            "n_moves": 0 if g is None else g.n_actions,
        }
