"""The front door: :func:`solve` (the ``minimize(problem, algorithm)`` of trajopt)."""

from __future__ import annotations

import dataclasses
import time
import traceback
from collections.abc import Iterable
from typing import Any

from trajopt.errors import OffGridError, TrajoptError
from trajopt.methods import METHODS, Method, get_method
from trajopt.model.scenario import Scenario
from trajopt.motion.bezier import get_smoother
from trajopt.problem.constraints import Constraint
from trajopt.problem.evaluate import evaluate
from trajopt.problem.objectives import Objective
from trajopt.problem.problem import Problem
from trajopt.result import Result, Solution
from trajopt.status import Status
from trajopt.util.limits import check_options, check_request

__all__ = ["solve"]


def solve(
    problem: Problem | Scenario,
    method: str | Method = "dp",
    objective: str | Objective | None = None,
    T: float | None = None,
    smooth: str | None = None,
    max_memory_gb: float | None = None,
    *,
    constraints: Any = None,
    max_seconds: float | None = None,
    **options: Any,
) -> Result:
    """Solve problem (3) with ``method`` and evaluate the answer exactly.

    ``solve(problem, method=...)`` takes a :class:`~trajopt.problem.problem.Problem`;
    ``solve(scenario, method=..., objective=..., T=..., constraints=[...])`` is the short form.

    Parameters
    ----------
    problem
        A :class:`~trajopt.problem.problem.Problem`, or a
        :class:`~trajopt.model.scenario.Scenario` (then ``objective``, ``T`` and
        ``constraints`` pose the problem; defaults ``"pf"``, 240 s, none).
    method
        A key of :data:`trajopt.methods.METHODS` (``"dp"``) or a
        :class:`~trajopt.methods.Method`.
    objective
        A name in :data:`trajopt.problem.objectives.OBJECTIVES` (``"pf"``, ``"sum"``,
        ``"p5"``) or an :class:`~trajopt.problem.objectives.Objective`.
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
    constraints : sequence of Constraint or mapping, optional
        Side constraints (:mod:`trajopt.problem.constraints`), with a scenario.
    max_seconds : float [s], optional
        The time limit of the request's estimate (default: ``TRAJOPT_MAX_SECONDS``, else one
        hour; ``inf`` for none; :func:`trajopt.util.limits.time_limit_seconds`).
    **options
        Options of the method (see ``METHODS[method].options``); the size-like ones
        (``spacing``, ``h``, ``substeps``, ``max_iter``, ``betas``...) are checked against
        their ranges first (:func:`trajopt.util.limits.check_options`) and passed on as
        plain Python numbers.

    Returns
    -------
    Result
        ``result.objective`` is the discrete ``J`` recomputed from the waypoints;
        ``result.verdicts`` judges every constraint on the trajectory as flown. A problem a
        closed form proves infeasible (a no-fly zone over an endpoint, a budget no trajectory
        keeps) comes back :attr:`Status.INFEASIBLE`, its causes in the message.

    Raises
    ------
    TrajoptError
        For bad input: an argument of the wrong type (naming it), an unknown method,
        objective or option, an option out of its range, an infeasible ``T``, a start or
        destination off the grid, a constraint or objective the method cannot honour
        (naming the methods that can), a request whose memory or time estimate exceeds
        its limit (:func:`trajopt.util.limits.check_request`). A backend that fails does
        not raise: the result carries ``Status.SOLVER_ERROR`` and the message.
    """
    m = get_method(method)
    prob = _problem(problem, objective, T, constraints)
    m.check_options(options)
    options = check_options(options)
    # options that alias constraint objects (the MIP's min_rate=...) join the problem
    prob, options = m.posed(prob, options)
    # before anything large is allocated
    check_request(
        prob.scenario, prob.T, m.name, options, objective=prob.objective,
        limit_gb=max_memory_gb, limit_s=max_seconds,
    )  # fmt: skip
    m.check_problem(prob)
    smoother = None if smooth is None else get_smoother(smooth)
    if smoother is not None and prob.scenario.uavs:
        raise TrajoptError(
            f"smooth = {smooth!r} smooths one UAV's waypoints; a fleet's are flown as they are"
        )
    reasons = prob.infeasible_reasons()
    if reasons:
        sol = Solution(
            status=Status.INFEASIBLE,
            raw_status="presolve",
            message="infeasible: " + "; ".join(reasons),
            stats={"infeasible_because": reasons},
        )
    else:
        sol = _run(m, prob, options)
    if smoother is not None and sol.waypoints is not None:
        traj = smoother(sol.waypoints, prob.T)
        sol = dataclasses.replace(
            sol,
            waypoints=traj.waypoints,
            trajectory=traj,
            stats={**sol.stats, "smooth": smooth, "control_points": sol.waypoints},
        )
    return _result(m, prob, sol, options, smooth)


def _problem(problem: Any, objective: Any, T: Any, constraints: Any) -> Problem:
    """The :class:`Problem` asked for, from a problem or a scenario and its arguments."""
    if isinstance(problem, Problem):
        given = [k for k, v in (("objective", objective), ("T", T), ("constraints", constraints))
                 if v is not None]  # fmt: skip
        if given:
            raise TrajoptError(
                f"solve(problem, ...) takes {', '.join(given)} from the Problem; pass a "
                "scenario to give them here"
            )
        return problem
    if not isinstance(problem, Scenario):
        raise TrajoptError(
            "solve needs a Problem or a Scenario as its problem (trajopt.make_scenario, "
            f"Scenario.from_json); got {type(problem).__name__}"
        )
    if constraints is not None and not isinstance(constraints, Iterable | Constraint):
        raise TrajoptError(
            "solve: constraints must be a sequence of Constraint objects or {'type': ...} "
            f"entries; got {type(constraints).__name__}"
        )
    return Problem(
        problem,
        240.0 if T is None else T,
        "pf" if objective is None else objective,
        () if constraints is None else constraints,
    )


def _run(m: Method, problem: Problem, options: dict[str, Any]) -> Solution:
    """The method's run; a failing backend reports, it never crashes the run."""
    t0 = time.perf_counter()
    try:
        return m.run(problem, **options)
    except OffGridError as exc:
        takers = ", ".join(name for name, other in METHODS.items() if not other.on_grid)
        raise OffGridError(
            f"{exc}; the methods off the grid ({takers}) take any start and destination, "
            "from a DP fitted to them or, with warm_start='line', from no grid"
        ) from None
    except TrajoptError:
        raise
    except Exception as exc:
        return Solution(
            status=Status.SOLVER_ERROR,
            raw_status=type(exc).__name__,
            solve_time=time.perf_counter() - t0,
            message=f"{type(exc).__name__}: {exc}",
            stats={"traceback": traceback.format_exc()},
        )


def _result(
    m: Method, problem: Problem, sol: Solution, options: dict[str, Any], smooth: str | None
) -> Result:
    """Evaluate the solution exactly and judge every constraint on the trajectory as flown."""
    ev, verdicts = None, ()
    stats = sol.stats
    if sol.waypoints is not None:
        from trajopt.motion.fleet_path import FleetPath, flown

        target = sol.trajectory if sol.trajectory is not None else sol.waypoints
        ev = evaluate(
            problem.scenario, target, problem.objective_fn, T=problem.T, channel=problem.channel
        )
        path = sol.trajectory or flown(sol.waypoints, problem.T)
        verdicts = tuple(c.check(problem, path, ev) for c in problem.constraints)
        if isinstance(path, FleetPath):
            stats = {**stats, **_fleet_stats(problem, path)}
        elif problem.scenario.altitude is not None:  # the verdict includes the climb rate
            from trajopt.motion.kinematics import kinematics

            stats = {**stats, "kinematics": kinematics(problem.scenario, path).to_dict()}
    return Result(
        method=m.name,
        status=sol.status,
        objective_name=problem.objective,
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
        stats=stats,
        trajectory_=sol.trajectory,
        verdicts=verdicts,
        problem=problem,
        options=options,
        smooth=smooth,
    )


def _fleet_stats(problem: Problem, path: Any) -> dict[str, Any]:
    """A fleet's verdicts as flown: the separation and each UAV's kinematics."""
    from trajopt.motion.fleet_verdict import fleet_kinematics, separation

    sc = problem.scenario
    return {
        "separation": separation(path, sc.separation).to_dict(),
        "kinematics": [k.to_dict() for k in fleet_kinematics(sc, path)],
    }
