"""The start of the ``"mip"`` method (:mod:`trajopt.methods.mip`): the DP's path on the grid
under the side constraints the DP holds (no-fly zones, budgets, the energy penalty), offered
as a MIP start when it keeps every constraint, and the Lagrangian elimination of the arcs
no path better than it can use (:mod:`trajopt.formulations.mip_prune`)."""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import TrajoptError
from trajopt.formulations.grid import GridProblem
from trajopt.formulations.grid_side import GridSide, labels_for
from trajopt.formulations.mip import FEAS_RTOL
from trajopt.formulations.mip_prune import prune
from trajopt.methods.mip_diagnosis import Request
from trajopt.problem.constraints.base import GridResource
from trajopt.problem.objectives import get_objective
from trajopt.solvers.dp import bellman
from trajopt.solvers.dp_constrained import Infeasible, bellman_side

__all__ = ["DP_START_CELLS", "DPStart", "dp_start", "eliminate"]

#: Largest value array (cells, ``(N + 1) G L``, ``L`` the labels of the budgets) of the
#: DP run for the MIP start: 20 million cells (160 MB; the paper's grid with two budgets
#: needs 5 million). Beyond it the budgets are left out of the start's DP.
DP_START_CELLS = 20_000_000


@dataclass(frozen=True)
class DPStart:
    """The DP's path (None: not run, or no path within the constraints it holds): the MIP
    start (``offer``) when it keeps every side constraint, the fallback of a solve stopped
    without a path and the incumbent of the elimination (``fallback``), and the per-step
    trajectory a long-term one is compared with; ``potentials``: pass the rewards as reduced
    costs (per-step objective)."""

    path: NDArray[np.intp] | None
    potentials: bool
    offer: bool
    fallback: NDArray[np.intp] | None


def dp_start(req: Request, use_dp: bool, takes_start: bool, backend: str,
             stats: dict[str, Any]) -> DPStart:  # fmt: skip
    """Run the DP on the grid (on the per-step objective of a capacity objective) when asked
    for a start or a comparison; say in ``stats["warm_start"]`` what is done with it."""
    t_dp = time.perf_counter()
    cap = req.capacity
    run = use_dp or (cap is not None and not cap.exact)
    path = _dp_path(req) if run else None
    stats["dp_time_s"] = time.perf_counter() - t_dp
    broken = [] if path is None else req.side.violations(path, req.grid, req.rates)
    stats["warm_start"] = _note(use_dp, takes_start, backend, path is None and run, broken)
    potentials = use_dp and cap is None
    stats["dp_potentials"] = potentials
    offer = use_dp and takes_start and path is not None and not broken
    fallback = path if (path is not None and not broken) else None
    return DPStart(path, potentials, offer, fallback)


def _dp_path(req: Request) -> NDArray[np.intp] | None:
    """The DP's optimal path under the zones, the budgets (when their labels fit in
    :data:`DP_START_CELLS`) and the energy penalty; None when no path keeps them."""
    gp, side, cap = req.gp, req.side, req.capacity
    rewards = gp.rewards if cap is None else get_objective(cap.per_step)(req.rates)
    plain = GridProblem(gp.grid, gp.n_steps, gp.start, gp.destination, rewards)
    move_reward = side.move_reward if cap is None else None
    if not side.zones and not side.resources and move_reward is None:
        return bellman(plain).path
    grid_side = _grid_side(req, move_reward)
    try:
        return bellman_side(dataclasses.replace(plain, side=grid_side)).path
    except Infeasible:
        return None


def _grid_side(req: Request, move_reward: NDArray[np.float64] | None) -> GridSide:
    """The side constraints the DP holds, as its :class:`GridSide`."""
    cut, grid, n = req.side.cut, req.grid, req.n
    blocked = np.asarray(cut.blocked, dtype=np.intp).reshape(-1, 2)
    labels = None
    if req.side.resources:
        res = tuple(GridResource(r.name, r.cost, r.budget, r.unit) for r in req.side.resources)
        try:
            labels = labels_for(res, n)
        except TrajoptError:  # more budgets than the DP carries on this grid
            labels = None
        if labels is not None and (n + 1) * grid.n_nodes * math.prod(labels.shape) > DP_START_CELLS:
            labels = None
    return GridSide(
        node_allowed=cut.allowed(grid)[: grid.n_nodes] if cut.forbidden else None,
        blocked_from=blocked[:, 0].copy(),
        blocked_action=blocked[:, 1].copy(),
        move_reward=move_reward,
        labels=labels,
    )


def _note(use_dp: bool, takes_start: bool, backend: str, none: bool, broken: list[str]) -> str:
    """What is done with the DP's path, in words (``broken``: the constraints it breaks)."""
    if not use_dp:
        return "off"
    if not takes_start:
        return f"not passed: {backend} takes no MIP start through CVXPY"
    if none:
        return "not passed: the DP finds no path within the zones and budgets"
    if broken:
        return f"not passed: the DP path violates {', '.join(broken)}"
    return "DP path passed as MIP start"


def eliminate(req: Request, dp: DPStart, stats: dict[str, Any]) -> bytes | None:
    """The arcs the MIP keeps (``np.packbits`` of a mask over ``req.arcs``), after the
    Lagrangian elimination against the DP's path, or None (all: a pure flow, a capacity
    objective, or no path that keeps every constraint to prune against). Reports
    ``stats["arcs_eliminated"]`` and ``stats["lagrangian_bound"]``."""
    arcs, side = req.arcs, req.side
    if req.spec.network or req.capacity is not None or dp.fallback is None:
        stats["arcs_eliminated"] = 0
        return None
    incumbent = arcs.indicator(dp.fallback)
    if incumbent is None:  # pragma: no cover - the DP's moves are the arcs'
        stats["arcs_eliminated"] = 0
        return None
    w = req.gp.rewards[arcs.tail]
    if side.move_reward is not None:
        w = w + side.move_reward[arcs.action]
    cost = np.array([r.cost[arcs.action] for r in side.resources]).reshape(-1, arcs.n_arcs)
    budget = np.array([r.budget for r in side.resources]) * (1 + FEAS_RTOL)
    cut = prune(arcs, w, cost, budget, incumbent)
    stats["arcs_eliminated"] = int(arcs.n_arcs - cut.keep.sum())
    stats["lagrangian_bound"] = cut.bound
    return np.packbits(cut.keep).tobytes()
