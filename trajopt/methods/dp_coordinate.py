r"""The ``"dp-coordinate"`` method: a heuristic for fleets of any size, coordinate descent of
single-UAV DPs, each against the others' fixed paths (docs/model.md, *Several UAVs*,
*Coordinate descent*). It is no optimum: its status is :attr:`Status.FEASIBLE`.

1. **Greedy start.** UAV 0 alone is the single-UAV DP; UAV ``k`` is then the DP of the fleet
   ``0 .. k`` with UAVs ``0 .. k-1`` fixed (the others not flying yet), its moves that
   come too close to them blocked (:mod:`trajopt.formulations.fleet_grid`).
2. **Sweeps.** For ``u = 0 .. U-1`` in turn, UAV ``u``'s DP against every other UAV's fixed
   path, the reward of each step that of the whole fleet with ``u`` at the node. The current
   path of ``u`` is a path of that DP (the fleet kept the separation), so the DP's optimum
   is at least the fleet's ``J``, and ``J`` never falls; a path is replaced only when the
   DP gains beyond rounding (:data:`~trajopt.methods.steps.REFERENCE_RTOL`), so the sweeps
   end, at the latest after ``max_sweeps``, at a point no single UAV can improve alone.

With the height a decision (``scenario.altitude``) each UAV's DP is over its grid x the
altitude levels (:class:`~trajopt.formulations.altitude_grid.AltitudeGrid`, the one-UAV 3D
DP's moves), against the others' fixed ``(x, y, h)`` paths, kept apart horizontally
(:func:`~trajopt.solvers.dp_altitude_masked.bellman_altitude_masked`); every UAV starts and
ends at the level of ``h_uav``.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.formulations.altitude_grid import AltitudeGrid, start_level
from trajopt.formulations.fleet_grid import (
    FixedOthersAltitudeProblem,
    FixedOthersProblem,
    blocked_moves,
    fixed_others_rewards,
    zone_mask,
)
from trajopt.formulations.grid import Grid
from trajopt.formulations.joint_grid import member_grids
from trajopt.methods.dp import run_dp
from trajopt.methods.steps import REFERENCE_RTOL, check_int, infeasible
from trajopt.model.channel import channel_for
from trajopt.model.fleet import fleet_of
from trajopt.model.fleet_channel import FleetChannel
from trajopt.problem.problem import Problem
from trajopt.result import Solution
from trajopt.solvers.dp_altitude_masked import bellman_altitude_masked
from trajopt.solvers.dp_masked import NoMaskedPath, bellman_masked
from trajopt.status import Status

__all__ = ["HEURISTIC_NAME", "run_dp_coordinate"]

#: The method's registry name (what the exact DP names when it refuses a fleet).
HEURISTIC_NAME = "dp-coordinate"


def _channel(problem: Problem, active: int) -> FleetChannel:
    """The channel of the fleet's first ``active`` UAVs (a fleet of one for ``active = 1``)."""
    sc = problem.scenario
    if active == len(sc.uavs):
        sub = sc
    elif active >= 2:
        sub = sc.replace(uavs=sc.uavs[:active])
    else:
        sub = fleet_of(sc).member(sc, 0)
    ch = channel_for(sub)
    return ch if isinstance(ch, FleetChannel) else FleetChannel(ch)


def _best_path(
    problem: Problem,
    grid: Grid | AltitudeGrid,
    ends: tuple[int, int],
    u: int,
    paths: NDArray[np.float64],
    active: int,
) -> tuple[float, NDArray[np.float64]]:
    """UAV ``u``'s DP against the fixed ``paths`` ``(N+1, active, D)`` of the first
    ``active`` UAVs (its own column not read): its value and waypoints. On an
    :class:`AltitudeGrid`, over its levels too (``ends`` its start and destination nodes,
    both at the level of ``h_uav``)."""
    others = np.delete(paths[:, :active], u, axis=1)
    channel = _channel(problem, active)
    flat = grid.grid if isinstance(grid, AltitudeGrid) else grid
    blocked = blocked_moves(flat, others[:, :, :2], problem.scenario.separation)
    if isinstance(grid, AltitudeGrid):
        nodes = grid.nodes.reshape(-1, 3)
        rewards = fixed_others_rewards(channel, problem.objective_fn, nodes, u, others)
        level = start_level(problem.scenario)
        alt = bellman_altitude_masked(
            FixedOthersAltitudeProblem(
                grid=grid,
                n_steps=problem.n_steps,
                start=(level, ends[0]),
                destination=(level, ends[1]),
                rewards=rewards.reshape(problem.n_steps, grid.n_levels, -1),
                blocked=blocked,
            )
        )
        return alt.value, alt.waypoints
    rewards = fixed_others_rewards(channel, problem.objective_fn, grid.nodes, u, others)
    if problem.constraints:  # no-fly zones: nodes lost, moves blocked at every step
        ok, zone_g, zone_a = zone_mask(problem, grid)
        rewards[:, ~ok] = -np.inf
        blocked = tuple((np.concatenate([g, zone_g]), np.concatenate([a, zone_a]))
                        for g, a in blocked)  # fmt: skip
    sub = FixedOthersProblem(
        grid=grid,
        n_steps=problem.n_steps,
        start=ends[0],
        destination=ends[1],
        rewards=rewards,
        blocked=blocked,
    )
    sol = bellman_masked(sub)
    return sol.value, sol.waypoints


def run_dp_coordinate(
    problem: Problem, *, spacing: float | None = None, max_sweeps: int = 10
) -> Solution:
    """Coordinate descent of single-UAV DPs for a fleet (the module's steps): waypoints
    ``(N+1, U, 2)`` (``(N+1, U, 3)`` with altitude) that keep the separation on every
    segment as flown, no optimum (:attr:`Status.FEASIBLE`).

    Parameters
    ----------
    spacing : float [m], optional
        Grid spacing; default ``scenario.grid_spacing``.
    max_sweeps : int
        Most sweeps over the UAVs after the greedy start (each re-solves every UAV once).

    Returns
    -------
    Solution
        ``stats["heuristic_value"]`` (its ``J``), ``stats["history"]`` (``J`` after the
        greedy start and after every sweep), ``stats["n_sweeps"]`` and
        ``stats["converged"]`` (a sweep left every path as it was). :attr:`Status.INFEASIBLE`
        when the greedy start finds no path for some UAV (which proves nothing of the
        joint problem: the message says so). One UAV: the DP's own solution (exact).
    """
    max_sweeps = check_int("max_sweeps", max_sweeps, 0)
    if not problem.scenario.uavs:  # one UAV: the descent is its DP, exactly
        return run_dp(problem, spacing=spacing)
    t0 = time.perf_counter()
    flat, ends = member_grids(problem, spacing=spacing)
    n_uav, n = len(flat), problem.n_steps
    alt = problem.scenario.altitude
    grids: tuple[Grid | AltitudeGrid, ...] = (
        flat if alt is None else tuple(AltitudeGrid.of(g, alt, problem.dt) for g in flat)
    )
    paths = np.zeros((n + 1, n_uav, 2 if alt is None else 3))
    t1 = time.perf_counter()
    stats: dict[str, Any] = {
        "n_nodes": flat[0].n_nodes,
        "grid_spacing_m": flat[0].spacing,
        "heuristic": "coordinate descent of single-UAV DPs",
    }
    if alt is not None:
        stats["n_levels"] = grids[0].n_levels  # type: ignore[union-attr]
    value = -np.inf
    for k in range(n_uav):
        try:
            value, paths[:, k] = _best_path(problem, grids[k], ends[k], k, paths, k + 1)
        except NoMaskedPath:
            clear = {0: "", 1: " clear of UAV 0"}.get(k, f" clear of UAVs 0 to {k - 1}")
            zones = " and of the no-fly zones" if problem.constraints else ""
            reason = (
                f"the greedy start found no path for UAV {k}{clear}{zones} (a heuristic: "
                "this does not prove the fleet's problem infeasible)"
            )
            return infeasible(reason, t1 - t0, t1, stats)
    history = [value]
    converged = False
    sweeps = 0
    while sweeps < max_sweeps and not converged:
        sweeps += 1
        converged = True
        for u in range(n_uav):
            gained, wp = _best_path(problem, grids[u], ends[u], u, paths, n_uav)
            if gained > value + REFERENCE_RTOL * abs(value):
                value, paths[:, u], converged = gained, wp, False
        history.append(value)
    stats.update(heuristic_value=value, history=history, n_sweeps=sweeps, converged=converged)
    return Solution(
        status=Status.FEASIBLE,
        waypoints=paths,
        raw_status="coordinate-descent",
        build_time=t1 - t0,
        solve_time=time.perf_counter() - t1,
        message=f"{HEURISTIC_NAME}: a heuristic (coordinate descent), no optimum",
        stats=stats,
    )
