"""The start of the ``"mip"`` method (:mod:`trajopt.methods.mip`): the DP's path on the grid
under the side constraints the DP holds (no-fly zones, budgets, the energy penalty), or,
when that path breaks a QoS floor, the labelled DP's under every constraint
(:mod:`trajopt.solvers.dp_labels`), offered as a MIP start when it keeps every constraint;
and the elimination of the arcs no path better than it can use: a Lagrangian bound
(:mod:`trajopt.formulations.mip_prune`), or every arc off the optimal paths the labelled DP
proved."""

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
from trajopt.solvers.dp_labels import best_path

__all__ = ["DP_START_CELLS", "DPStart", "dp_start", "eliminate", "labelled_path"]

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
    costs (per-step objective); ``keep``: the arcs of the optimal paths the labelled DP
    proved (None: it did not run or gave up); ``floors``: the floor rows the DP's own path
    broke (dualised in the Lagrangian elimination)."""

    path: NDArray[np.intp] | None
    potentials: bool
    offer: bool
    fallback: NDArray[np.intp] | None
    keep: NDArray[np.bool_] | None = None
    floors: NDArray[np.intp] = dataclasses.field(default_factory=lambda: np.zeros(0, np.intp))


def dp_start(req: Request, use_dp: bool, takes_start: bool, backend: str,
             stats: dict[str, Any]) -> DPStart:  # fmt: skip
    """Run the DP on the grid (on the per-step objective of a capacity objective) when asked
    for a start or a comparison, and, when its path breaks a QoS floor, the labelled DP
    (:func:`~trajopt.solvers.dp_labels.best_path`); say in ``stats["warm_start"]`` what is
    done with the path."""
    t_dp = time.perf_counter()
    cap = req.capacity
    run = use_dp or (cap is not None and not cap.exact)
    path = _dp_path(req) if run else None
    broken = [] if path is None else req.side.violations(path, req.grid, req.rates)
    keep, floors = None, np.zeros(0, np.intp)
    labelled = use_dp and cap is None and path is not None and _breaks_floor(req, broken)
    if labelled:
        assert path is not None
        floors = _broken_floors(req, path)
        path, keep = labelled_path(req, stats)
        broken = [] if path is None else req.side.violations(path, req.grid, req.rates)
    stats["dp_time_s"] = time.perf_counter() - t_dp
    stats["warm_start"] = _note(use_dp, takes_start, backend, path is None and run, broken,
                                labelled)  # fmt: skip
    potentials = use_dp and cap is None
    stats["dp_potentials"] = potentials
    offer = use_dp and takes_start and path is not None and not broken
    fallback = path if (path is not None and not broken) else None
    return DPStart(path, potentials, offer, fallback, keep, floors)


def _breaks_floor(req: Request, broken: list[str]) -> bool:
    """Whether the constraints ``broken`` include a QoS floor."""
    return any(f.label in broken for f in req.side.floors)


def _broken_floors(req: Request, path: NDArray[np.intp]) -> NDArray[np.intp]:
    """The floor rows (indices into ``side.floor_ues``) that ``path`` breaks."""
    c = req.rates[path[: req.n]].mean(axis=0)
    side = req.side
    return np.flatnonzero(c[side.floor_ues] < side.floor_values * (1 - FEAS_RTOL))


def _rows(
    req: Request, floors: NDArray[np.intp] | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """The side rows ``K x <= B`` on the arcs, as the MIP holds them: every budget, then
    the floor rows ``floors`` (default all), ``-sum_e R_k(tail_e) x_e <= -N q_k``; and
    which rows are floors. ``K (R, E)``, ``B (R,)``."""
    arcs, side = req.arcs, req.side
    rows = np.arange(side.floor_ues.size) if floors is None else floors
    budgets = [r.cost[arcs.action] for r in side.resources]
    shares = -req.rates[arcs.tail][:, side.floor_ues[rows]].T  # (U, E)
    k = np.concatenate([np.array(budgets).reshape(-1, arcs.n_arcs), shares])
    b = np.concatenate([
        np.array([r.budget for r in side.resources]) * (1 + FEAS_RTOL),
        -req.n * side.floor_values[rows] * (1 - FEAS_RTOL),
    ])  # fmt: skip
    lazy = np.arange(b.size) >= len(budgets)
    return k, b, lazy


def labelled_path(
    req: Request, stats: dict[str, Any]
) -> tuple[NDArray[np.intp] | None, NDArray[np.bool_] | None]:
    """The labelled DP's path under every row (optimal, or the best it saw when it gave
    up; None when no path keeps the rows) and, when optimal, the arcs of its optimal paths
    (which the MIP then keeps alone)."""
    arcs = req.arcs
    found = best_path(arcs, req.side.arc_rewards(arcs, req.gp.rewards), *_rows(req))
    stats.update(labels_status=found.status, labels_made=found.n_labels,
                 labels_rows=found.rows)  # fmt: skip
    if found.arcs is None:
        return None, None
    path = np.concatenate([arcs.tail[found.arcs], arcs.head[found.arcs[-1:]]])
    return path, found.keep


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


def _note(use_dp: bool, takes_start: bool, backend: str, none: bool, broken: list[str],
          labelled: bool) -> str:  # fmt: skip
    """What is done with the DP's path, in words (``broken``: the constraints it breaks;
    ``labelled``: the path is the labelled DP's, under the floors too)."""
    dp = "the labelled DP" if labelled else "the DP"
    if not use_dp:
        return "off"
    if not takes_start:
        return f"not passed: {backend} takes no MIP start through CVXPY"
    if none:
        held = "constraints" if labelled else "zones and budgets"
        return f"not passed: {dp} found no path within the {held}"
    if broken:
        return f"not passed: {dp} path violates {', '.join(broken)}"
    return ("labelled DP" if labelled else "DP") + " path passed as MIP start"


def eliminate(req: Request, dp: DPStart, stats: dict[str, Any]) -> bytes | None:
    """The arcs the MIP keeps (``np.packbits`` of a mask over ``req.arcs``), after the
    Lagrangian elimination against the DP's path, or None (all: a pure flow, a capacity
    objective, or no path that keeps every constraint to prune against). Reports
    ``stats["arcs_eliminated"]`` and ``stats["lagrangian_bound"]``."""
    arcs = req.arcs
    stats["arcs_eliminated"] = 0
    if req.spec.network or req.capacity is not None or dp.fallback is None:
        return None
    incumbent = arcs.indicator(dp.fallback)
    if incumbent is None:  # pragma: no cover - the DP's moves are the arcs'
        return None
    if dp.keep is not None:  # the labelled DP proved these arcs hold an optimal path
        keep = dp.keep | (incumbent > 0.5)
    else:
        w = req.side.arc_rewards(arcs, req.gp.rewards)
        # the floors the DP's path breaks are dualised too; the others relaxed
        cut = prune(arcs, w, *_rows(req, dp.floors)[:2], incumbent)
        keep = cut.keep
        stats["lagrangian_bound"] = cut.bound
    stats["arcs_eliminated"] = int(arcs.n_arcs - keep.sum())
    return np.packbits(keep).tobytes()
