r"""The side constraints and the energy penalty on the grid: what the DP and the MIP add to
the time-expanded graph (``docs/posing.md``, *On the grid*).

Each constraint's grid form (:meth:`~trajopt.problem.constraints.base.Constraint.grid_form`)
becomes one of:

- forbidden nodes and moves (a no-fly zone): exact, the graph loses them;
- a resource the moves spend with a budget over the mission (path length, energy): the DP
  carries what has been spent in its state. On a grid whose moves spend at most three
  distinct cost vectors (the paper's grid: hover, axial and diagonal moves) the spent amount
  is a function of how many moves of each non-hover class the path has made, so the state
  holds those counts and the DP is exact (:attr:`GridLabels.exact`). Otherwise each resource
  is held in whole units of a stated resolution, every move's cost rounded up, so every path
  the DP keeps keeps the budget, and the optimum is within one unit per resource of the
  grid's (:attr:`GridLabels.resolution`);
- a floor on the per-UE capacities: the MIP's alone.

An energy penalty ``-lambda E`` is a reward per move, ``-lambda P(|d_a| / delta) delta``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import TrajoptError
from trajopt.problem.constraints.base import GridCapacityFloor, GridMask, GridResource

if TYPE_CHECKING:
    from trajopt.formulations.grid import Grid
    from trajopt.problem.problem import Problem

__all__ = [
    "EXACT_LABELS_MAX",
    "RESOLUTION_LEVELS",
    "GridLabels",
    "GridSide",
    "infeasible_on_grid",
    "labels_for",
    "move_rewards",
    "side_of",
]

#: Largest label space ``(N + 1)^d`` the exact move-count state may take (the paper's grid,
#: two classes and N = 30, needs 961).
EXACT_LABELS_MAX = 40_000
#: Units per resource of the rounded state: one resource, or each of two.
RESOLUTION_LEVELS: dict[int, int] = {1: 2000, 2: 150}
#: Costs within this (relative) are one class of the exact state.
_CLASS_RTOL = 1e-12


@dataclass(frozen=True, eq=False)
class GridLabels:
    """How the DP's state carries the resources.

    Attributes
    ----------
    step : (A, d) int
        What each move adds to the label.
    shape : (d,) int
        The label space (a label beyond it is infeasible).
    feasible : (*shape) bool
        Which final labels keep every budget.
    spent : (*shape, R) float
        What each final label has spent of each resource (exact mode), or an upper bound
        (rounded mode).
    exact : bool
        Move counts (exact) or rounded units.
    resolution : tuple of float
        The unit of each resource in rounded mode (empty when exact).
    resources : tuple of GridResource
    """

    step: NDArray[np.intp]
    shape: tuple[int, ...]
    feasible: NDArray[np.bool_]
    spent: NDArray[np.float64]
    exact: bool
    resolution: tuple[float, ...]
    resources: tuple[GridResource, ...]

    def describe(self) -> dict[str, object]:
        """For ``stats``: the mode and, when rounded, each resource's unit."""
        out: dict[str, object] = {"resource_state": "exact" if self.exact else "rounded"}
        if not self.exact:
            out["resource_resolution"] = {
                r.name: q for r, q in zip(self.resources, self.resolution, strict=True)
            }
        return out


@dataclass(frozen=True, eq=False)
class GridSide:
    """The side constraints of a grid problem.

    Attributes
    ----------
    node_allowed : (G,) bool or None
    blocked_from, blocked_action : (M,) int
        Forbidden moves ``(tail node, action)``.
    move_reward : (A,) or None
        Reward of each move (the energy penalty), added to the node rewards.
    labels : GridLabels or None
    capacity_floors : tuple of GridCapacityFloor
        Floors the DP cannot hold (the MIP's).
    """

    node_allowed: NDArray[np.bool_] | None = None
    blocked_from: NDArray[np.intp] = field(default_factory=lambda: np.zeros(0, np.intp))
    blocked_action: NDArray[np.intp] = field(default_factory=lambda: np.zeros(0, np.intp))
    move_reward: NDArray[np.float64] | None = None
    labels: GridLabels | None = None
    capacity_floors: tuple[GridCapacityFloor, ...] = ()

    @property
    def empty(self) -> bool:
        """Nothing to add: the plain grid problem."""
        return (
            self.node_allowed is None
            and not self.blocked_from.size
            and self.move_reward is None
            and self.labels is None
            and not self.capacity_floors
        )

    @property
    def needs_actions(self) -> bool:
        """Whether the recursion must look at each move (rewards per move or a label)."""
        return self.move_reward is not None or self.labels is not None


def side_of(problem: Problem, grid: Grid) -> GridSide | None:
    """The grid forms of ``problem``'s constraints and energy penalty, or None if none."""
    obj = problem.objective_fn
    forms = [c.grid_form(problem, grid) for c in problem.constraints]
    if any(f is None for f in forms):
        bad = [c.label() for c, f in zip(problem.constraints, forms, strict=True) if f is None]
        raise TrajoptError(f"no grid form for {', '.join(bad)}")
    if not forms and not obj.energy_weight:
        return None
    allowed = None
    blocked_f, blocked_a = [], []
    resources: list[GridResource] = []
    floors: list[GridCapacityFloor] = []
    for f in forms:
        if isinstance(f, GridMask):
            allowed = f.node_allowed if allowed is None else allowed & f.node_allowed
            blocked_f.append(f.blocked_from)
            blocked_a.append(f.blocked_action)
        elif isinstance(f, GridResource):
            resources.append(f)
        elif isinstance(f, GridCapacityFloor):
            floors.append(f)
    move_reward = move_rewards(problem, grid)
    cat = np.concatenate
    return GridSide(
        node_allowed=allowed,
        blocked_from=cat(blocked_f).astype(np.intp) if blocked_f else np.zeros(0, np.intp),
        blocked_action=cat(blocked_a).astype(np.intp) if blocked_a else np.zeros(0, np.intp),
        move_reward=move_reward,
        labels=labels_for(tuple(resources), problem.n_steps) if resources else None,
        capacity_floors=tuple(floors),
    )


def move_rewards(problem: Problem, grid: Grid) -> NDArray[np.float64] | None:
    """The energy penalty's reward of each move ``(A,)``, ``-lambda P(|d_a| / delta) delta``
    (None: the objective has no penalty)."""
    obj = problem.objective_fn
    if not obj.energy_weight:
        return None
    d2 = (grid.actions[:, 0] ** 2 + grid.actions[:, 1] ** 2).astype(float)
    e = np.asarray(obj.energy_model.power_of_sq(d2 * (grid.spacing / problem.dt) ** 2))
    return -obj.energy_weight * e * problem.dt


def labels_for(resources: tuple[GridResource, ...], n_steps: int) -> GridLabels:
    """The DP's resource state: move counts when few move classes, else rounded units."""
    cost = np.stack([r.cost for r in resources], axis=1)  # (A, R)
    budget = np.array([r.budget for r in resources])
    classes, of_action = _classes(cost)
    base = int(of_action[0])  # hover's class: its count is what the others leave
    dims = [c for c in range(classes.shape[0]) if c != base]
    if (n_steps + 1) ** len(dims) <= EXACT_LABELS_MAX:
        step = np.zeros((cost.shape[0], len(dims)), dtype=np.intp)
        for j, c in enumerate(dims):
            step[of_action == c, j] = 1
        shape = (n_steps + 1,) * len(dims)
        counts = np.indices(shape).reshape(len(dims), -1).T  # (L, d)
        base_count = n_steps - counts.sum(axis=1)
        spent = base_count[:, None] * classes[base] + counts @ classes[dims]
        feasible = (base_count >= 0) & np.all(spent <= budget * (1.0 + 1e-12) + 1e-9, axis=1)
        return GridLabels(
            step, shape, feasible.reshape(shape), spent.reshape(*shape, -1), True, (), resources
        )
    return _rounded(resources, cost, budget, n_steps)


def _classes(cost: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """Distinct cost rows (to :data:`_CLASS_RTOL`) and each action's class."""
    scale = np.maximum(np.abs(cost).max(axis=0), 1e-300)
    key = np.round(cost / scale / _CLASS_RTOL).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    return cost[first], inverse.reshape(-1).astype(np.intp)


def _rounded(
    resources: tuple[GridResource, ...],
    cost: NDArray[np.float64],
    budget: NDArray[np.float64],
    n_steps: int,
) -> GridLabels:
    """Each resource in whole units above its cheapest move, costs rounded up."""
    m = cost.shape[1]
    levels = RESOLUTION_LEVELS.get(m)
    if levels is None:
        raise TrajoptError(
            f"the DP carries at most {max(RESOLUTION_LEVELS)} resources on this grid; got {m}"
        )
    floor = cost.min(axis=0)
    spare = budget - n_steps * floor  # what the moves may spend above the cheapest
    unit = np.where(spare > 0, spare / levels, 1.0)
    step = np.ceil((cost - floor) / unit - 1e-9).astype(np.intp)
    shape = (levels + 1,) * m
    grid_pts = np.indices(shape).reshape(m, -1).T
    ok = np.all(spare >= 0) & np.ones(grid_pts.shape[0], dtype=bool)
    spent = n_steps * floor + grid_pts * unit
    return GridLabels(
        step,
        shape,
        ok.reshape(shape),
        spent.reshape(*shape, m),
        False,
        tuple(float(u) for u in unit),
        resources,
    )


def infeasible_on_grid(side: GridSide) -> str | None:
    """A budget even the cheapest moves exceed (rounded mode), or None."""
    lab = side.labels
    if lab is not None and not lab.feasible.any():
        names = ", ".join(r.name for r in lab.resources)
        return f"no path of the grid keeps the budget of {names}"
    return None
