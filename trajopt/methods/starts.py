"""Warm starts from anything: a name (``"dp"``, ``"line"``, ``"none"`` or None), waypoints of
any length, a :class:`~trajopt.result.Result`, or the path of a result JSON file, turned into
the ``N + 1`` waypoints a continuous method starts from.

A path of another length is resampled along its arc length at constant speed (the UAV flies
it evenly in ``T``); what was done, and whether the start keeps the speed limit and the
flight square, is stated in the start's ``stats``.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import TrajoptError, lookup
from trajopt.formulations.waypoints import line_waypoints
from trajopt.methods.dp import run_dp
from trajopt.problem.problem import Problem
from trajopt.result import Result
from trajopt.util.io import read_json

__all__ = ["WARM_STARTS", "Start", "resample_path", "resolve_start"]

#: Relative slack with which a start is said to keep the speed limit.
_SPEED_RTOL = 1e-9


@dataclass(frozen=True)
class Start:
    """Where a continuous method starts.

    Attributes
    ----------
    name : str
        ``"dp"``, ``"line"``, ``"none"``, ``"waypoints"``, ``"result"`` or ``"file"``.
    waypoints : (N+1, 2) [m] or None
        The start (None for ``"none"``: the solver's own initial point).
    reference : float or None
        The value the result must not end below (the DP's optimum when started from it).
    stats : dict
        What the start was and did (``dp_value``, ``warm_start_resampled``...).
    """

    name: str
    waypoints: NDArray[np.float64] | None
    reference: float | None = None
    stats: dict[str, Any] = field(default_factory=dict)


def resample_path(points: Any, n_steps: int) -> NDArray[np.float64]:
    """``n_steps + 1`` points along the polyline ``points (M, 2)`` [m], evenly spaced in arc
    length (the path flown at constant speed), its first and last points kept exactly.

    Raises
    ------
    TrajoptError
        Unless ``points`` is at least two finite ``[x, y]`` pairs along a path of positive
        length.
    """
    try:
        pts = np.array(points, dtype=float)
    except (TypeError, ValueError):
        raise TrajoptError("warm start waypoints must be [x, y] pairs of numbers [m]") from None
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 2:
        raise TrajoptError(
            f"warm start waypoints must be at least two [x, y] pairs; got shape {pts.shape}"
        )
    if not np.all(np.isfinite(pts)):
        raise TrajoptError("warm start waypoints must be finite numbers (metres)")
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    if not s[-1] > 0:
        raise TrajoptError("warm start waypoints must span a path of positive length")
    target = np.linspace(0.0, s[-1], n_steps + 1)
    out = np.column_stack([np.interp(target, s, pts[:, 0]), np.interp(target, s, pts[:, 1])])
    out[0], out[-1] = pts[0], pts[-1]
    return out


def _start_dp(problem: Problem) -> tuple[NDArray[np.float64], float | None, dict[str, Any]]:
    t0 = time.perf_counter()
    dp = run_dp(problem)
    value = float(dp.stats["dp_value"])
    return (
        np.asarray(dp.waypoints, float),
        value,
        {"dp_value": value, "dp_time_s": time.perf_counter() - t0},
    )


def _start_line(problem: Problem) -> tuple[NDArray[np.float64], float | None, dict[str, Any]]:
    return line_waypoints(problem.scenario, problem.n_steps), None, {}


#: A named start: ``problem -> (waypoints (N+1, 2) or None, reference or None, stats)``.
WarmStart = Callable[[Problem], tuple[NDArray[np.float64] | None, float | None, dict[str, Any]]]

#: Named warm starts. ``"none"`` hands the solver no point: it starts from its own (CasADi's
#: zero vector, clipped into the bounds).
WARM_STARTS: dict[str, WarmStart] = {
    "dp": _start_dp,
    "line": _start_line,
    "none": lambda problem: (None, None, {}),
}


def _from_result(problem: Problem, res: Result) -> NDArray[np.float64]:
    if res.waypoints is None:
        raise TrajoptError(
            f"warm start result of method {res.method!r} has no waypoints (status {res.status})"
        )
    if math.isclose(res.T, problem.T) and res.trajectory is not None:
        # The trajectory as flown, at this problem's times (a smooth result stays smooth).
        return np.asarray(res.trajectory.sample(problem.dt * np.arange(problem.n_steps + 1)))
    return np.asarray(res.waypoints, dtype=float)


def _from_file(path: str | os.PathLike[str]) -> Any:
    if not Path(path).is_file():
        valid = ", ".join(sorted(WARM_STARTS))
        raise TrajoptError(
            f"warm_start must be one of {valid}, waypoints, a Result or a result JSON file; "
            f"no file {str(path)!r}"
        )
    data = read_json(path, "warm start file")
    waypoints = data.get("waypoints") if isinstance(data, dict) else data
    if waypoints is None:
        raise TrajoptError(f"warm start file {str(path)!r} holds no waypoints")
    return waypoints


def resolve_start(problem: Problem, warm_start: Any) -> Start:
    """The :class:`Start` of ``warm_start`` for ``problem``.

    ``warm_start`` is a key of :data:`WARM_STARTS` (or None, as ``"none"``), an array of
    waypoints ``(M, 2)`` [m] (used as given when ``M = N + 1``, else resampled by
    :func:`resample_path`), a :class:`~trajopt.result.Result`, or the path of a JSON file
    holding a list of waypoints or a result (``{"waypoints": ...}``).
    """
    if warm_start is None:
        warm_start = "none"
    if isinstance(warm_start, str) and warm_start in WARM_STARTS:
        wp, reference, stats = lookup(WARM_STARTS, warm_start, "warm_start")(problem)
        return Start(warm_start, wp, reference, dict(stats))
    if isinstance(warm_start, Result):
        name, points = "result", _from_result(problem, warm_start)
    elif isinstance(warm_start, str | os.PathLike):
        name, points = "file", _from_file(warm_start)
    else:
        name, points = "waypoints", warm_start
    n = problem.n_steps
    try:
        given = np.array(points, dtype=float)
    except (TypeError, ValueError):
        raise TrajoptError("warm start waypoints must be [x, y] pairs of numbers [m]") from None
    stats: dict[str, Any] = {}
    if given.shape == (n + 1, 2) and np.all(np.isfinite(given)):
        wp = given
    else:
        wp = resample_path(given, n)
        stats["warm_start_resampled"] = {
            "from_points": int(given.shape[0]),
            "to_points": n + 1,
            "rule": "evenly spaced in arc length (constant speed)",
        }
    sc = problem.scenario
    step = np.hypot(*np.diff(wp, axis=0).T)
    lo, hi = sc.flight_square
    stats["warm_start_feasible"] = bool(
        np.all(step <= sc.v_max * sc.delta * (1 + _SPEED_RTOL))
        and np.all((wp >= lo) & (wp <= hi))
        and np.allclose(wp[[0, -1]], [sc.start, sc.destination], rtol=0, atol=1e-6)
    )
    stats["warm_start_max_speed"] = float(step.max() / problem.dt)
    return Start(name, wp, None, stats)
