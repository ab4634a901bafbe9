"""Where a continuous method starts a fleet: the joint DP of two UAVs, the coordinate-descent
heuristic for more (``"dp"``), every UAV's straight line (``"line"``), or given fleet
waypoints ``(N+1, U, 2)`` or a fleet's :class:`~trajopt.result.Result`.

The grid start needs the problem on the grid (``T`` a whole multiple of ``delta``, every
endpoint a node); off it, or when the grid finds no path, the start is the line, and
``stats["start"]`` says so. A start that keeps the separation and the speed limits as flown
is the reference the method must not end below.

With the height a decision every start is ``(N+1, U, 3)``: ``"dp"`` is the coordinate descent
over each UAV's grid x altitude levels (the joint DP has no 3D form), the lines and a planar
start given ``(N+1, U, 2)`` fly at ``h_uav``, and the reference also asks the climb rate and
the heights to hold as flown.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import TrajoptError
from trajopt.methods.starts import Start
from trajopt.methods.steps import exact_objective
from trajopt.model.altitude import position_dims
from trajopt.model.fleet import fleet_of
from trajopt.motion.fleet_path import FleetPath
from trajopt.motion.fleet_verdict import fleet_kinematics, separation
from trajopt.problem.problem import Problem
from trajopt.result import Result, Solution

__all__ = ["FLEET_STARTS", "fleet_line", "resolve_fleet_start"]

#: The names a fleet's warm start takes.
FLEET_STARTS = ("dp", "line")


def fleet_line(problem: Problem) -> NDArray[np.float64]:
    """Every UAV's straight line at constant speed, ``(N+1, U, 2)`` [m] (at ``h_uav``,
    ``(N+1, U, 3)``, with altitude)."""
    fleet = fleet_of(problem.scenario)
    s = np.linspace(0.0, 1.0, problem.n_steps + 1)[:, None, None]
    return _lifted(problem, fleet.starts[None] + s * (fleet.destinations - fleet.starts)[None])


def _lifted(problem: Problem, wp: NDArray[np.float64]) -> NDArray[np.float64]:
    """Planar fleet waypoints ``(N+1, U, 2)`` flown at ``h_uav`` when the height is a
    decision; anything else as it is."""
    sc = problem.scenario
    if sc.altitude is None or wp.ndim != 3 or wp.shape[2] != 2:
        return wp
    return np.concatenate([wp, np.full((*wp.shape[:2], 1), sc.h_uav)], axis=2)


def _grid_start(problem: Problem) -> tuple[Solution | None, str]:
    """The grid's fleet solution (joint DP for two UAVs, the heuristic beyond), or None
    and why not."""
    from trajopt.methods.dp_coordinate import run_dp_coordinate
    from trajopt.methods.dp_joint import run_dp_joint

    sc = problem.scenario
    run = run_dp_joint if len(sc.uavs) == 2 and sc.altitude is None else run_dp_coordinate
    if problem.steps_note() is not None:
        return None, "T is not a whole multiple of delta"
    try:
        sol = run(problem)
    except TrajoptError as exc:
        return None, str(exc)
    if sol.waypoints is None:
        return None, sol.message
    return sol, ""


def _keeps(problem: Problem, wp: NDArray[np.float64]) -> bool:
    """Whether fleet waypoints keep the separation and every UAV's limits as flown (with
    altitude, its climb rate, heights and end heights too)."""
    path = FleetPath(wp, problem.T)
    sep = separation(path, problem.scenario.separation)
    kin = fleet_kinematics(problem.scenario, path)
    limits = ["speed", "square"]
    if problem.scenario.altitude is not None:
        limits += ["climb", "heights", "endpoint_heights"]
    return sep.satisfied and all(k.within[w] for k in kin for w in limits)


def resolve_fleet_start(problem: Problem, warm_start: Any) -> Start:
    """The fleet's start (the module's rules); its ``reference`` is its exact ``J`` when it
    keeps the separation and the limits as flown (None otherwise: nothing to stay above)."""
    n_uav = len(problem.scenario.uavs)
    stats: dict[str, Any] = {}
    if isinstance(warm_start, str) and warm_start == "dp":
        sol, why = _grid_start(problem)
        if sol is None:
            name, wp = "line", fleet_line(problem)
            stats["start_fallback"] = why
        else:
            joint = n_uav == 2 and problem.scenario.altitude is None
            name, wp = ("dp" if joint else "dp-coordinate"), np.asarray(sol.waypoints)
            stats["start_status"] = str(sol.status)
    elif isinstance(warm_start, str) and warm_start == "line":
        name, wp = "line", fleet_line(problem)
    elif isinstance(warm_start, Result):
        name, wp = "result", np.asarray(warm_start.waypoints, dtype=float)
    elif isinstance(warm_start, str):
        raise TrajoptError(
            f"warm_start of a fleet must be one of {', '.join(FLEET_STARTS)}, fleet waypoints "
            f"(N+1, U, 2) (or (N+1, U, 3) with altitude) or a fleet's Result; got "
            f"{warm_start!r}"
        )
    else:
        try:
            name, wp = "waypoints", np.asarray(warm_start, dtype=float)
        except (TypeError, ValueError):
            raise TrajoptError("warm_start of a fleet must be (N+1, U, 2) numbers [m]") from None
    wp = _lifted(problem, wp)
    want = (problem.n_steps + 1, n_uav, position_dims(problem.scenario))
    if wp.shape != want or not np.all(np.isfinite(wp)):
        raise TrajoptError(
            f"fleet warm start waypoints must be finite, shape {want}; got {wp.shape}"
        )
    value = exact_objective(problem, wp)
    reference = value if _keeps(problem, wp) else None
    stats.update(start=name, start_objective=value, start_keeps_limits=reference is not None)
    return Start(name, wp, reference, stats)
