"""What the ``ipopt`` and ``sca`` pipelines do differently when the height is a decision
(``Scenario.altitude``; docs/altitude.md, *The NLP and the SCA*): their start in 3D, and the
rule that they never end below it.

The start ``"dp"`` is the exact DP over the grid x altitude levels (``(N+1, 3)`` waypoints,
its optimum the reference). A start in the plane (the DP of the fitted grid off the paper's,
the straight line, given ``(M, 2)`` waypoints) is flown at ``h_uav``, a height the range
holds, so that the fixed-height DP's value remains a reference the 3D answer must reach.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import TrajoptError
from trajopt.methods.starts import Start
from trajopt.problem.problem import Problem
from trajopt.result import Result

__all__ = ["altitude_start", "check_altitude_options", "lift_start"]

#: Relative slack with which a 3D start is said to keep the speed and climb limits.
_LIMIT_RTOL = 1e-9


def altitude_start(
    problem: Problem, warm_start: Any, resolve: Callable[[Problem, Any], Start]
) -> Start:
    """The start of a run with altitude: given 3D waypoints ``(N+1, 3)`` [m] (an array, or a
    :class:`~trajopt.result.Result` of this ``N``) as they are, with ``stats
    ["warm_start_feasible"]`` whether they keep both speed limits, the square, the height
    range and the endpoints; anything else by ``resolve`` (a name, a planar start), lifted
    to 3D (:func:`lift_start`).

    Raises
    ------
    TrajoptError
        For 3D waypoints of another length than ``N + 1``.
    """
    wp = _given_3d(warm_start)
    if wp is None:
        return lift_start(problem, resolve(problem, warm_start))
    n = problem.n_steps
    if wp.shape != (n + 1, 3) or not np.all(np.isfinite(wp)):
        raise TrajoptError(
            f"3D warm start waypoints must be finite, of shape ({n + 1}, 3) (N + 1 = "
            f"{n + 1} at T = {problem.T:g} s); got {wp.shape}"
        )
    name = "result" if isinstance(warm_start, Result) else "waypoints"
    return Start(name, wp, None, {"start": name, "warm_start_feasible": _keeps(problem, wp)})


def _given_3d(warm_start: Any) -> NDArray[np.float64] | None:
    """The waypoints of a start given in 3D, or None for any other start."""
    if isinstance(warm_start, Result):
        warm_start = warm_start.waypoints
    if warm_start is None or isinstance(warm_start, str):
        return None
    try:
        wp = np.asarray(warm_start, dtype=float)
    except (TypeError, ValueError):
        return None
    return wp if wp.ndim == 2 and wp.shape[1] == 3 else None


def _keeps(problem: Problem, wp: NDArray[np.float64]) -> bool:
    """Whether waypoints ``(N+1, 3)`` keep both speed limits, the square, the height range
    and the endpoints (at ``h_uav``)."""
    sc, alt = problem.scenario, problem.scenario.altitude
    step = np.diff(wp, axis=0)
    slack = 1.0 + _LIMIT_RTOL
    lo, hi = sc.flight_square
    ends = np.array([[*sc.start, sc.h_uav], [*sc.destination, sc.h_uav]])
    return bool(
        np.all(np.hypot(step[:, 0], step[:, 1]) <= sc.v_max * problem.dt * slack)
        and np.all(np.abs(step[:, 2]) <= alt.vz_max * problem.dt * slack)
        and np.all((wp[:, :2] >= lo) & (wp[:, :2] <= hi))
        and np.all((wp[:, 2] >= alt.min) & (wp[:, 2] <= alt.max))
        and np.allclose(wp[[0, -1]], ends, rtol=0.0, atol=1e-6)
    )


def lift_start(problem: Problem, start: Start) -> Start:
    """``start`` with waypoints ``(N+1, 3)``: a planar start at ``h_uav`` (``stats
    ["start_height"]`` says so), the endpoints at ``h_uav``."""
    if start.waypoints is None:
        return start
    wp = np.asarray(start.waypoints, dtype=float)
    stats = dict(start.stats)
    if wp.shape[1] == 2:
        wp = np.column_stack([wp, np.full(wp.shape[0], problem.scenario.h_uav)])
        stats["start_height"] = f"flown at h_uav = {problem.scenario.h_uav:g} m"
    return dataclasses.replace(start, waypoints=wp, stats=stats)


def check_altitude_options(method: str, given: list[tuple[str, Any, tuple[Any, ...]]]) -> None:
    """Refuse, naming it, an option the altitude programme has no form of (a refusal, as
    :meth:`~trajopt.methods.Method.check_problem`'s): ``given`` holds ``(name, value, values
    it takes)``."""
    for name, value, allowed in given:
        if value not in allowed:
            raise TrajoptError(
                f"method {method!r} cannot honour {name} = {value!r} with altitude (it has no "
                f"form at a height); it takes {name} = {', '.join(map(repr, allowed))}"
            )
