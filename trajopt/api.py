"""The front door: :func:`solve` (the ``minimize(problem, algorithm)`` of trajopt)."""

from __future__ import annotations

import dataclasses
import time
import traceback
from typing import Any

from trajopt.errors import TrajoptError
from trajopt.methods import get_method
from trajopt.model.scenario import Scenario
from trajopt.motion.bezier import get_smoother
from trajopt.problem.evaluate import evaluate
from trajopt.problem.problem import Problem
from trajopt.result import Result, Solution
from trajopt.status import Status
from trajopt.util.limits import check_request

__all__ = ["solve"]


def solve(
    scenario: Scenario,
    method: str = "dp",
    objective: str = "pf",
    T: float = 240.0,
    smooth: str | None = None,
    max_memory_gb: float | None = None,
    **options: Any,
) -> Result:
    """Solve problem (3) for ``scenario`` with ``method`` and evaluate the answer exactly.

    Parameters
    ----------
    scenario
        The network and mission.
    method
        A key of :data:`trajopt.methods.METHODS` (``"dp"``).
    objective
        A key of :data:`trajopt.problem.objectives.OBJECTIVES` (``"pf"``, ``"sum"``, ``"p5"``).
    T : float [s]
        Mission duration: at least ``scenario.t_min`` and a multiple of ``scenario.delta``.
    smooth
        None (default), or a key of :data:`trajopt.motion.bezier.SMOOTHERS` (``"bezier"``):
        the method's waypoints become the control points of a smooth curve, and the
        result's ``waypoints`` are the curve at ``t_i`` and its ``trajectory`` the
        curve itself (both evaluated exactly; ``stats["control_points"]`` keeps the
        method's waypoints).
    max_memory_gb : float [GiB], optional
        The memory limit of the request (default: ``TRAJOPT_MAX_MEMORY_GB``, else 8 GiB or
        half the physical memory; :func:`trajopt.util.limits.memory_limit_bytes`).
    **options
        Options of the method (see ``METHODS[method].options``).

    Returns
    -------
    Result
        ``result.objective`` is the discrete ``J`` recomputed from the waypoints.

    Raises
    ------
    TrajoptError
        For bad input: an unknown method, objective or option, an infeasible ``T``,
        a start or destination off the grid, a request whose memory estimate exceeds the
        limit (:func:`trajopt.util.limits.check_request`). A backend that fails does not raise:
        the result carries ``Status.SOLVER_ERROR`` and the message.
    """
    m = get_method(method)
    # before anything large is allocated
    check_request(scenario, T, method, options, limit_gb=max_memory_gb)
    problem = Problem(scenario, T, objective)
    m.check_options(options)
    smoother = None if smooth is None else get_smoother(smooth)
    t0 = time.perf_counter()
    try:
        sol = m.run(problem, **options)
    except TrajoptError:
        raise
    except Exception as exc:  # a failing backend reports, it never crashes the run
        sol = Solution(
            status=Status.SOLVER_ERROR,
            raw_status=type(exc).__name__,
            solve_time=time.perf_counter() - t0,
            message=f"{type(exc).__name__}: {exc}",
            stats={"traceback": traceback.format_exc()},
        )
    if smoother is not None and sol.waypoints is not None:
        traj = smoother(sol.waypoints, problem.T)
        sol = dataclasses.replace(
            sol,
            waypoints=traj.waypoints,
            trajectory=traj,
            stats={**sol.stats, "smooth": smooth, "control_points": sol.waypoints},
        )
    ev = None
    if sol.waypoints is not None:
        target = sol.trajectory if sol.trajectory is not None else sol.waypoints
        ev = evaluate(scenario, target, objective, T=problem.T, channel=problem.channel)
    return Result(
        method=m.name,
        status=sol.status,
        objective_name=objective,
        T=problem.T,
        dt=problem.dt,
        waypoints=sol.waypoints,
        objective=None if ev is None else ev.objective,
        evaluation=ev,
        solve_time=sol.solve_time,
        build_time=sol.build_time,
        iterations=sol.iterations,
        raw_status=sol.raw_status,
        message=sol.message,
        stats=sol.stats,
        trajectory_=sol.trajectory,
    )
