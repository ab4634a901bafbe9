"""Warm starts from anything: a name (``"dp"``, ``"line"``, ``"none"`` or None), waypoints of
any length, timed samples ``(t, xy)``, a :class:`~trajopt.result.Result`, a trajectory, or the
path of a result JSON file, turned into the ``N + 1`` waypoints a continuous method starts
from (:func:`resolve_start`), or into the flight the OCP starts from (:func:`flight_start`).

A timed start is resampled in time: its positions at ``t_i = i delta`` are the flight's at
those times, so a hover keeps its duration. Timed are samples with their times (a pair
``(t (M,), xy (M, 2))``, or a mapping ``{"t", "position"}`` with an optional ``"velocity"``,
as a result file's ``"samples"``), a Result or a trajectory, and a result file (a saved
result, its samples, or its waypoints with its ``T``). Between samples the flight is linear,
or the cubic Hermite curve through their positions and velocities when these are given; a
start lasting another time than ``T`` is mapped linearly onto ``[0, T]``. Only untimed
waypoints (a bare list or array) of another length are resampled along their arc length, at
constant speed. What was done, and whether the start keeps the speed limit and the flight
square, is stated in the start's ``stats``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import TrajoptError, lookup
from trajopt.formulations.waypoints import line_waypoints
from trajopt.methods.dp_start import dp_start
from trajopt.motion.ocp_trajectory import hermite
from trajopt.motion.trajectory import Trajectory
from trajopt.motion.vehicles import get_vehicle
from trajopt.problem.problem import Problem
from trajopt.result import Result, is_saved_result
from trajopt.util.io import read_json

__all__ = [
    "WARM_STARTS",
    "RetimedFlight",
    "SampledFlight",
    "Start",
    "flight_start",
    "resample_path",
    "resolve_start",
]

#: Relative slack with which a start is said to keep the speed limit.
_SPEED_RTOL = 1e-9
#: A time this close to a sample's, relative to the spacing of the samples, is the sample's
#: own: the rounding of the same time computed two ways (``i T / M`` and ``i delta``).
_KNOT_RTOL = 1e-9
#: Names the OCP's own start takes (:data:`trajopt.methods.ocp_flight.WARM_STARTS`), passed on.
_OCP_NAMES = frozenset({"dp", "ipopt", "line"})


@dataclass(frozen=True)
class Start:
    """Where a continuous method starts.

    Attributes
    ----------
    name : str
        ``"dp"``, ``"dp-fitted"``, ``"line"``, ``"none"``, ``"waypoints"``, ``"samples"``,
        ``"trajectory"``, ``"result"`` or ``"file"``.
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


# ---------------------------------------------------------------------------- timed starts
@dataclass(frozen=True, eq=False)
class SampledFlight:
    r"""The flight through timed samples, over ``[0, T]``.

    On ``[t_j, t_{j+1}]``, ``s = (t - t_j) / h_j``, the position is linear,
    ``p_j + s (p_{j+1} - p_j)``, or, with velocities, the cubic Hermite curve
    ``H_00 p_j + H_10 h_j v_j + H_01 p_{j+1} + H_11 h_j v_{j+1}``
    (:func:`~trajopt.motion.ocp_trajectory.hermite`), which flies a quadratic or cubic
    flight (an OCP's between its nodes) exactly. At a sample's time (to within
    :data:`_KNOT_RTOL` of the spacing) the position is the sample's, bit for bit.

    Parameters
    ----------
    T : float [s]
    t : (M,) [s]
        Strictly increasing, from 0 to ``T``.
    positions : (M, 2) [m]
    velocities : (M, 2) [m/s] or None
    """

    T: float
    t: NDArray[np.float64]
    positions: NDArray[np.float64]
    velocities: NDArray[np.float64] | None = None

    @property
    def waypoints(self) -> NDArray[np.float64]:
        """Positions at ``M`` equally spaced times, ``(M, 2)`` [m]."""
        return self.sample(np.linspace(0.0, self.T, self.t.shape[0]))

    def _locate(self, t: ArrayLike) -> tuple[NDArray[np.float64], ...]:
        q = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.T)
        j = np.clip(np.searchsorted(self.t, q, side="right") - 1, 0, self.t.shape[0] - 2)
        h = self.t[j + 1] - self.t[j]
        s = (q - self.t[j]) / h
        return j, s, h

    def _snap(self, j: NDArray[np.intp], s: NDArray[np.float64], out: NDArray[np.float64],
              at: NDArray[np.float64]) -> NDArray[np.float64]:  # fmt: skip
        """``out`` with the rows at a sample's time replaced by ``at``'s rows there."""
        lo, hi = np.abs(s) <= _KNOT_RTOL, np.abs(s - 1.0) <= _KNOT_RTOL
        out[lo], out[hi] = at[j[lo]], at[j[hi] + 1]
        return out

    def sample(self, t: ArrayLike) -> NDArray[np.float64]:
        """Positions ``(len(t), 2)`` [m] at ``t`` [s] (clipped to ``[0, T]``)."""
        j, s, h = self._locate(t)
        p, sc = self.positions, s[:, None]
        if self.velocities is None:
            out = p[j] + sc * (p[j + 1] - p[j])
        else:
            v, hc = self.velocities, h[:, None]
            b = hermite(sc)
            out = b[0] * p[j] + b[1] * hc * v[j] + b[2] * p[j + 1] + b[3] * hc * v[j + 1]
        return self._snap(j, s, out, p)

    def velocity(self, t: ArrayLike) -> NDArray[np.float64]:
        """Velocities ``(len(t), 2)`` [m/s] (the linear flight's: its segment's slope)."""
        j, s, h = self._locate(t)
        p, sc, hc = self.positions, s[:, None], h[:, None]
        if self.velocities is None:
            return (p[j + 1] - p[j]) / hc
        v = self.velocities
        b = hermite(sc, 1)
        out = (b[0] * p[j] + b[2] * p[j + 1]) / hc + b[1] * v[j] + b[3] * v[j + 1]
        return self._snap(j, s, out, v)

    def acceleration(self, t: ArrayLike) -> NDArray[np.float64]:
        """Accelerations ``(len(t), 2)`` [m/s^2] (zero on the linear flight's segments)."""
        j, s, h = self._locate(t)
        if self.velocities is None:
            return np.zeros((j.shape[0], 2))
        p, v, sc, hc = self.positions, self.velocities, s[:, None], h[:, None]
        b = hermite(sc, 2)
        return (b[0] * p[j] + b[2] * p[j + 1]) / hc**2 + (b[1] * v[j] + b[3] * v[j + 1]) / hc


@dataclass(frozen=True, eq=False)
class RetimedFlight:
    """A flight of another duration flown over ``[0, T]`` at the same fractions of it:
    ``r(t) = b(t T_b / T)``, its velocity scaled by ``T_b / T`` (the OCP's start from a
    result of another ``T``; its acceleration is the velocity's central difference, as for
    any trajectory without one).

    Parameters
    ----------
    base : Trajectory with ``velocity(t)``
    T : float [s]
    """

    base: Any
    T: float

    @property
    def waypoints(self) -> NDArray[np.float64]:
        """Positions at as many equally spaced times as the base has waypoints."""
        return self.sample(np.linspace(0.0, self.T, self.base.waypoints.shape[0]))

    def _at(self, t: ArrayLike) -> NDArray[np.float64]:
        tt = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.T)
        return tt * (self.base.T / self.T)

    def sample(self, t: ArrayLike) -> NDArray[np.float64]:
        """Positions ``(len(t), 2)`` [m]."""
        return np.asarray(self.base.sample(self._at(t)))

    def velocity(self, t: ArrayLike) -> NDArray[np.float64]:
        """Velocities ``(len(t), 2)`` [m/s]."""
        return np.asarray(self.base.velocity(self._at(t))) * (self.base.T / self.T)


def _array(value: Any, what: str, ndim: int) -> NDArray[np.float64]:
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise TrajoptError(f"warm start samples: {what} must be numbers") from None
    if a.ndim != ndim or not np.all(np.isfinite(a)):
        raise TrajoptError(f"warm start samples: {what} must be a {ndim}-D array of finite numbers")
    return a


def _sampled(
    T: float, t: Any, positions: Any, velocities: Any = None, states: Any = None,
    vehicle: str | None = None,
) -> tuple[SampledFlight, dict[str, Any]]:  # fmt: skip
    """The :class:`SampledFlight` of timed samples, their times mapped onto ``[0, T]``.

    ``states (M, n_x)`` stand for the positions (their first two columns) and, given the
    ``vehicle``, the velocities.
    """
    tt = _array(t, "t", 1)
    if states is not None:
        x = _array(states, "states", 2)
        positions = x[:, :2]
        if vehicle is not None and velocities is None:
            veh = get_vehicle(vehicle)
            if x.shape[1] != veh.n_x:
                raise TrajoptError(
                    f"warm start states of the {veh.name} must have {veh.n_x} columns "
                    f"({', '.join(veh.states)}); got {x.shape[1]}"
                )
            velocities = np.column_stack(veh.velocity(list(x.T)))
    p = _array(positions, "positions", 2)
    v = None if velocities is None else _array(velocities, "velocities", 2)
    m = tt.shape[0]
    if m < 2 or p.shape != (m, 2) or (v is not None and v.shape != (m, 2)):
        raise TrajoptError(
            f"warm start samples must be at least two times with one [x, y] position (and "
            f"velocity) each; got {m} times, positions {p.shape}"
            + ("" if v is None else f", velocities {v.shape}")
        )
    if not np.all(np.diff(tt) > 0):
        raise TrajoptError("warm start samples: the times t must be strictly increasing")
    stats: dict[str, Any] = {}
    if not (tt[0] == 0.0 and tt[-1] == T):
        span = tt[-1] - tt[0]
        tt = (tt - tt[0]) * (T / span)
        tt[-1] = T
        v = None if v is None else v * (span / T)
        stats["time_scale"] = T / span
    return SampledFlight(T, tt, p, v), stats


def _timed(T: float, value: Any, vehicle: str | None = None) -> Any:
    """``(flight, stats)`` if ``value`` is timed samples (a pair ``(t, xy)`` or ``(t,
    states)``, a mapping with ``"t"``), else None."""
    if isinstance(value, Mapping) and "t" in value:
        key = "position" if "position" in value else "state"
        if key not in value:
            raise TrajoptError('warm start samples need "position" (or "state") beside "t"')
        return _sampled(
            T, value["t"], value.get("position"), value.get("velocity"),
            value.get("state") if key == "state" else None, vehicle,
        )  # fmt: skip
    if isinstance(value, tuple | list) and len(value) == 2:
        try:
            shapes = np.shape(value[0]), np.shape(value[1])
        except ValueError:  # ragged
            return None
        if len(shapes[0]) == 1 and len(shapes[1]) == 2 and shapes[0][0] == shapes[1][0]:
            if shapes[1][1] == 2:
                return _sampled(T, value[0], value[1])
            return _sampled(T, value[0], None, states=value[1], vehicle=vehicle)
    return None


def _read_start_file(path: str | os.PathLike[str]) -> Any:
    """What a start file holds: a saved result (a :class:`Result`), samples with their times
    (a mapping), a result's waypoints with its ``T`` (a mapping of them timed) or a list."""
    if not Path(path).is_file():
        valid = ", ".join(sorted(WARM_STARTS))
        raise TrajoptError(
            f"warm_start must be one of {valid}, waypoints, a Result or a result JSON file; "
            f"no file {str(path)!r}"
        )
    data = read_json(path, "warm start file")
    if is_saved_result(data):
        try:
            return Result.from_dict(data)
        except TrajoptError as exc:
            raise TrajoptError(f"warm start file {str(path)!r}: {exc}") from None
    if not isinstance(data, dict):
        return data
    if isinstance(data.get("samples"), Mapping):
        return data["samples"]
    waypoints = data.get("waypoints")
    if waypoints is None:
        raise TrajoptError(f"warm start file {str(path)!r} holds no waypoints")
    T = data.get("T")
    if isinstance(T, int | float) and not isinstance(T, bool) and math.isfinite(T) and T > 0:
        n = len(waypoints) if isinstance(waypoints, list) else 0
        return {"t": np.linspace(0.0, float(T), n), "position": waypoints}
    return waypoints


def _start_line(problem: Problem) -> tuple[NDArray[np.float64], float | None, dict[str, Any]]:
    return line_waypoints(problem.scenario, problem.n_steps), None, {}


#: A named start: ``problem -> (waypoints (N+1, 2) or None, reference or None, stats)``;
#: ``stats["start"]``, if there, names the start it took (the :class:`Start`'s name).
WarmStart = Callable[[Problem], tuple[NDArray[np.float64] | None, float | None, dict[str, Any]]]

#: Named warm starts. ``"dp"`` is the DP on the paper's grid, or off it the DP on the grid
#: fitted to the mission, or the line (:func:`~trajopt.methods.dp_start.dp_start`);
#: ``"none"`` hands the solver no point: it starts from its own (CasADi's zero vector,
#: clipped into the bounds).
WARM_STARTS: dict[str, WarmStart] = {
    "dp": dp_start,
    "line": _start_line,
    "none": lambda problem: (None, None, {}),
}


def _flight_of(res: Result) -> Trajectory:
    """A result's flight: its own trajectory, or its waypoints at their times (flown
    straight between them, and exactly themselves at their times)."""
    if res.waypoints is None or res.trajectory is None:
        raise TrajoptError(
            f"warm start result of method {res.method!r} has no waypoints (status {res.status})"
        )
    if res.trajectory_ is not None:
        return res.trajectory_
    wp = res.waypoints
    return SampledFlight(res.T, np.linspace(0.0, res.T, wp.shape[0]), wp)


def _in_time(
    problem: Problem, flight: Trajectory, mapped: dict[str, Any]
) -> tuple[NDArray[np.float64], dict[str, Any] | None]:
    """A timed start's positions at ``t_i = i delta``, and how it was resampled (None: its
    own times are those, or it is a trajectory of duration ``T``)."""
    n = problem.n_steps
    times = problem.dt * np.arange(n + 1)
    info = dict(mapped)
    if not math.isclose(flight.T, problem.T):
        times = times * (flight.T / problem.T)
        info["time_scale"] = problem.T / flight.T
    if isinstance(flight, SampledFlight):
        tol = _KNOT_RTOL * problem.dt
        if not (flight.t.shape == times.shape and np.allclose(flight.t, times, rtol=0, atol=tol)):
            info["from_points"] = int(flight.t.shape[0])
    wp = np.asarray(flight.sample(times), dtype=float)
    if not info:
        return wp, None
    if not isinstance(flight, SampledFlight):
        between = ""
    elif flight.velocities is None:
        between = ", linear between the samples"
    else:
        between = ", cubic Hermite through the samples' positions and velocities"
    return wp, {**info, "to_points": n + 1, "rule": "in time" + between}


def resolve_start(problem: Problem, warm_start: Any) -> Start:
    """The :class:`Start` of ``warm_start`` for ``problem``.

    ``warm_start`` is a key of :data:`WARM_STARTS` (or None, as ``"none"``); timed samples
    ``(t (M,), xy (M, 2))`` [s, m] or ``(t, states (M, n_x))`` or a mapping ``{"t",
    "position"[, "velocity"]}``; a :class:`~trajopt.result.Result` or a trajectory (its
    flight at ``t_i``); the path of a JSON file holding a saved result, a result of
    ``trajopt solve --out`` (its ``"samples"`` if it has them, else its waypoints at their
    times) or a list of waypoints; or an array of waypoints ``(M, 2)`` [m] (used as given
    when ``M = N + 1``, else resampled by :func:`resample_path`). Timed starts are resampled
    in time (see the module).
    """
    if warm_start is None:
        warm_start = "none"
    if isinstance(warm_start, str) and warm_start in WARM_STARTS:
        wp, reference, stats = lookup(WARM_STARTS, warm_start, "warm_start")(problem)
        return Start(stats.get("start", warm_start), wp, reference, dict(stats))
    name, given = "waypoints", warm_start
    if isinstance(given, str | os.PathLike):
        name, given = "file", _read_start_file(given)
    elif isinstance(given, Result):
        name = "result"
    elif isinstance(given, Trajectory):
        name = "trajectory"
    if isinstance(given, Result):
        given = _flight_of(given)
    timed = _timed(problem.T, given)
    mapped: dict[str, Any] = {}
    if timed is not None:
        given, mapped = timed
        name = "samples" if name == "waypoints" else name
    if isinstance(given, Trajectory):
        wp, resampled = _in_time(problem, given, mapped)
        stats = {} if resampled is None else {"warm_start_resampled": resampled}
    else:
        wp, stats = _untimed(problem, given)
    sc = problem.scenario
    step = np.hypot(*np.diff(wp, axis=0).T)
    lo, hi = sc.flight_square
    stats["warm_start_feasible"] = bool(
        np.all(step <= sc.v_max * problem.step_scenario.delta * (1 + _SPEED_RTOL))
        and np.all((wp >= lo) & (wp <= hi))
        and np.allclose(wp[[0, -1]], [sc.start, sc.destination], rtol=0, atol=1e-6)
    )
    stats["warm_start_max_speed"] = float(step.max() / problem.dt)
    return Start(name, wp, None, stats)


def _untimed(problem: Problem, points: Any) -> tuple[NDArray[np.float64], dict[str, Any]]:
    """Waypoints without times: as given if ``N + 1`` of them, else along their arc length."""
    n = problem.n_steps
    try:
        given = np.array(points, dtype=float)
    except (TypeError, ValueError):
        raise TrajoptError("warm start waypoints must be [x, y] pairs of numbers [m]") from None
    if given.shape == (n + 1, 2) and np.all(np.isfinite(given)):
        return given, {}
    wp = resample_path(given, n)
    return wp, {
        "warm_start_resampled": {
            "from_points": int(given.shape[0]),
            "to_points": n + 1,
            "rule": "evenly spaced in arc length (constant speed)",
        }
    }


def flight_start(
    problem: Problem, warm_start: Any, vehicle: str | None = None
) -> tuple[Any, str | None]:
    """The OCP's start (``"dp"``, ``"ipopt"``, ``"line"``, a Result, a trajectory or an
    ``(M, 2)`` array, :func:`trajopt.methods.ocp_flight.start_trajectory`) of what a start may
    also be: a file (as for :func:`resolve_start`), timed samples (a flight through them,
    Hermite with their velocities), OCP states ``(M, n_x)`` of ``vehicle`` at equally
    spaced times (or ``(t, states)``: their positions and velocities), or a Result of
    another duration (:class:`RetimedFlight`); and the start's name for the method's stats
    (None: the method's own).
    """
    name, given = None, warm_start
    if isinstance(given, str) and given in _OCP_NAMES:
        return given, None
    if isinstance(given, str | os.PathLike):
        name, given = "file", _read_start_file(given)
    if isinstance(given, Result) and not math.isclose(given.T, problem.T):
        return RetimedFlight(_flight_of(given), problem.T), name  # mapped onto [0, T] in time
    if isinstance(given, Result | Trajectory):
        return given, name
    arr = None
    if isinstance(given, np.ndarray | list) and vehicle is not None:
        try:
            arr = np.asarray(given, dtype=float)
        except (TypeError, ValueError):
            arr = None
    if arr is not None and arr.ndim == 2 and arr.shape[0] >= 2 and arr.shape[1] != 2:
        given = (np.linspace(0.0, problem.T, arr.shape[0]), arr)
        name = name or "states"
    timed = _timed(problem.T, given, vehicle)
    if timed is not None:
        return timed[0], name or "samples"
    return given, name
