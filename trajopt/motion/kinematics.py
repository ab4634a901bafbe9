r"""The verdict on a flight: its kinematics as flown against the limits, one rule for every use.

:func:`kinematics` is what ``trajopt compare`` reports (its columns and its ``within_limits``
flags) and what the ``ocp`` method reports (``stats["flown"]``, ``stats["within_limits"]``)
and checks after every solve. The rule (``docs/model.md``, *Kinematics*):

* **samples** every :data:`LIMITS_SAMPLE_DT` (0.05 s): ``t_j = j h``, ``j = 0 .. M``,
  ``M = ceil(T / 0.05)``, ``h = T / M``; for analytic derivatives also just before every
  breakpoint a trajectory declares (``breakpoints``: where ``r''`` may jump, e.g. the
  OCP's nodes) and where the speed crosses 1 m/s between two samples (bisection: a flight
  slowing into a turn turns fastest there);
* **derivatives**: a trajectory with ``velocity`` and ``acceleration`` (the OCP's flights)
  is measured by them, analytically: speed ``|r'|``, turn rate ``|r' x r''| / |r'|^2``;
  any other (straight segments between waypoints, Bezier curves) by finite differences of
  its positions ``r_j``: chord velocities ``c_j = (r_{j+1} - r_j) / h``, speed ``|c_j|``,
  turn rate ``|wrap(phi_{j+1} - phi_j)| / h`` (``phi_j`` the heading of ``c_j``);
* **acceleration**: the one the vehicle limits (:attr:`Vehicle.tangential_accel`):
  ``|r''|`` (``|c_{j+1} - c_j| / h``) for the double integrator and every waypoint method,
  the tangential ``|r'.r''| / |r'|`` (``||c_{j+1}| - |c_j|| / h``) for the unicycle;
  the vehicle is the trajectory's own (its ``vehicle`` attribute), else the double
  integrator;
* **turn rate** only where the speed is at least
  :data:`trajopt.motion.vehicles.TURN_MIN_SPEED` (1 m/s; both speeds of a difference);
* **within**: each maximum at most its limit times ``1 + LIMITS_RTOL``; every sample in
  the flight square (to 1e-6 m); ``r(0)`` and ``r(T)`` at the start and destination (to
  1e-3 m).

A corner between straight segments, turned within one sample, shows as an acceleration of
``|dv| / h`` and a turn rate of ``angle / h``: the numbers carry their ``h``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.model.scenario import Scenario
from trajopt.motion.altitude_path import horizontal, is_3d, vertical_verdict
from trajopt.motion.trajectory import Trajectory, check_sample_dt
from trajopt.motion.vehicles import TURN_MIN_SPEED, Vehicle, get_vehicle

__all__ = [
    "DEFAULT_VEHICLE",
    "LIMITS_RTOL",
    "LIMITS_SAMPLE_DT",
    "LIMIT_KEYS",
    "VERDICT_KEYS",
    "FlightSamples",
    "Kinematics",
    "flight_samples",
    "kinematic_profile",
    "kinematics",
    "limits_of",
    "speed_profile",
    "within_limits",
]

#: Sampling period [s] of the verdict. The OCP's flights keep their limits between the nodes
#: by construction; 0.05 s resolves the rows' polynomials (at ``h = 2 s``, 40 samples an
#: interval) and is what the ``ocp`` method checks after every solve.
LIMITS_SAMPLE_DT = 0.05
#: Relative slack of "within a limit" (float rounding).
LIMITS_RTOL = 1e-9
#: The kinematic limits, in the order of the table's ``limits`` cell.
LIMIT_KEYS = ("speed", "accel", "turn")
#: Every part of the verdict (:attr:`Kinematics.within`).
VERDICT_KEYS = (*LIMIT_KEYS, "square", "endpoints")
#: The vehicle of a trajectory that names none (waypoint methods, Bezier curves).
DEFAULT_VEHICLE = "double-integrator"
#: A breakpoint's left limit is sampled this fraction of a piece before it.
_LEFT_LIMIT = 1e-9
#: Bisection steps locating a crossing of the turn rate's speed floor (0.05 s / 2^40).
_BISECTIONS = 40
_IN_SQUARE_TOL_M = 1e-6
_ON_TIME_TOL_M = 1e-3


@dataclass(frozen=True)
class FlightSamples:
    """Speed, acceleration and turn rate of a flight at the verdict's samples.

    Attributes
    ----------
    t_speed, speed : (M_v,) [s], [m/s]
    t, accel, turn : (M_a,) [s], [m/s^2], [rad/s]
    moving : (M_a,) bool
        Where the turn rate is defined (the speed at least ``TURN_MIN_SPEED``); ``turn`` is
        0 elsewhere.
    positions : (M+1, 2) [m]
        ``r(t_j)`` on the grid.
    sample_dt : float [s]
        ``h``.
    derivatives : {"analytic", "finite differences"}
    """

    t_speed: NDArray[np.float64]
    speed: NDArray[np.float64]
    t: NDArray[np.float64]
    accel: NDArray[np.float64]
    turn: NDArray[np.float64]
    moving: NDArray[np.bool_]
    positions: NDArray[np.float64]
    sample_dt: float
    derivatives: str


def _vehicle(traj: Any, vehicle: str | Vehicle | None) -> Vehicle:
    if isinstance(vehicle, Vehicle):
        return vehicle
    return get_vehicle(vehicle or getattr(traj, "vehicle", DEFAULT_VEHICLE))


def _grid(traj: Trajectory, sample_dt: float) -> NDArray[np.float64]:
    check_sample_dt(sample_dt)
    m = max(1, math.ceil(traj.T / sample_dt - 1e-9))
    return np.linspace(0.0, traj.T, m + 1)


def _floor_crossings(traj: Any, t: NDArray[np.float64]) -> NDArray[np.float64]:
    """Where the speed crosses ``TURN_MIN_SPEED`` between two consecutive samples ``t``
    (sorted), by bisection, on the side at or above it: the turn rate ``~ 1 / |r'|^2`` of
    a flight slowing into a turn is largest there, between the samples."""
    above = np.linalg.norm(traj.velocity(t), axis=1) >= TURN_MIN_SPEED
    j = np.flatnonzero(above[:-1] != above[1:])
    if j.size == 0:
        return np.zeros(0)
    lo, hi = t[j].copy(), t[j + 1].copy()  # lo on the side of above[j]
    up = above[j]
    for _ in range(_BISECTIONS):
        mid = 0.5 * (lo + hi)
        same = (np.linalg.norm(traj.velocity(mid), axis=1) >= TURN_MIN_SPEED) == up
        lo, hi = np.where(same, mid, lo), np.where(same, hi, mid)
    return np.where(up, lo, hi)  # the end at or above the floor


def flight_samples(
    traj: Trajectory,
    vehicle: str | Vehicle | None = None,
    sample_dt: float = LIMITS_SAMPLE_DT,
    *,
    analytic: bool = True,
) -> FlightSamples:
    """The flight's speed, acceleration and turn rate by the rule of this module.

    Parameters
    ----------
    traj
        The trajectory as flown.
    vehicle
        Whose acceleration is limited; default the trajectory's ``vehicle``, else
        :data:`DEFAULT_VEHICLE`.
    sample_dt : float [s]
        The sampling period (the verdict's: :data:`LIMITS_SAMPLE_DT`).
    analytic : bool
        Use the trajectory's ``velocity`` and ``acceleration`` where it has both (False:
        finite differences of positions whatever it has, e.g. the waypoints' per step).
    """
    veh = _vehicle(traj, vehicle)
    grid = _grid(traj, sample_dt)
    h = float(grid[1] - grid[0])
    r = traj.sample(grid)
    if analytic and hasattr(traj, "velocity") and hasattr(traj, "acceleration"):
        bp = np.asarray(getattr(traj, "breakpoints", ()), float)
        t = np.concatenate([grid, bp - _LEFT_LIMIT * (traj.T / max(bp.size, 1))])
        t = np.concatenate([t, _floor_crossings(traj, np.sort(t))])
        fl = veh.flown(traj.velocity(t), traj.acceleration(t))
        moving = fl["speed"] >= TURN_MIN_SPEED
        return FlightSamples(t, fl["speed"], t, fl["accel"], fl["turn"], moving, r, h, "analytic")
    c = np.diff(r, axis=0) / h
    speed = np.linalg.norm(c, axis=1)
    if veh.tangential_accel:
        accel = np.abs(np.diff(speed)) / h
    else:
        accel = np.linalg.norm(np.diff(c, axis=0), axis=1) / h
    head = np.arctan2(c[:, 1], c[:, 0])
    turn = np.abs(np.angle(np.exp(1j * np.diff(head)))) / h  # wrapped to (-pi, pi]
    moving = (speed[:-1] >= TURN_MIN_SPEED) & (speed[1:] >= TURN_MIN_SPEED)
    turn[~moving] = 0.0
    mid = 0.5 * (grid[:-1] + grid[1:])
    return FlightSamples(mid, speed, grid[1:-1], accel, turn, moving, r, h, "finite differences")


@dataclass(frozen=True)
class Kinematics:
    """The verdict on one flight: its kinematics against the scenario's limits.

    Attributes
    ----------
    max_speed : float [m/s]
    speed_excess : float [m/s]
        ``max(0, max_speed - v_max)``.
    max_accel : float [m/s^2]
        Of the acceleration the vehicle limits (``|r''|``, or the unicycle's tangential).
    max_turn_rate_deg_s : float [deg/s]
        Where the speed is at least 1 m/s.
    start_error_m, end_error_m : float [m]
        Distance of ``r(0)`` from the start and of ``r(T)`` from the destination.
    endpoint_error_m : float [m]
        The larger of the two.
    in_square : bool
        Every sample lies in the flight square (to 1e-6 m).
    on_time : bool
        ``r(T)`` is at the destination (to 1e-3 m).
    path_length_m : float [m]
        Length of the sampled path.
    sample_dt : float [s]
        ``h``.
    vehicle : str
        Whose acceleration ``max_accel`` is.
    derivatives : {"analytic", "finite differences"}
    within : dict of str to bool
        Per :data:`VERDICT_KEYS`: each limit kept (to ``LIMITS_RTOL``), ``square`` (=
        ``in_square``), ``endpoints`` (both ends within 1e-3 m); with the height a decision
        also ``climb``, ``heights`` and ``endpoint_heights``
        (:func:`~trajopt.motion.altitude_path.vertical_verdict`).
    vertical : dict or None
        With the height a decision, the vertical verdict
        (:func:`~trajopt.motion.altitude_path.vertical_verdict`); the other fields are then
        of the flight seen from above.
    """

    max_speed: float
    speed_excess: float
    max_accel: float
    max_turn_rate_deg_s: float
    start_error_m: float
    end_error_m: float
    endpoint_error_m: float
    in_square: bool
    on_time: bool
    path_length_m: float
    sample_dt: float
    vehicle: str
    derivatives: str
    within: dict[str, bool]
    vertical: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of the fields (``vertical`` only for a flight with the height)."""
        out = asdict(self)
        if self.vertical is None:
            out.pop("vertical")
        return out


def kinematics(
    scenario: Scenario,
    traj: Trajectory,
    *,
    vehicle: str | Vehicle | None = None,
    sample_dt: float = LIMITS_SAMPLE_DT,
    analytic: bool = True,
) -> Kinematics:
    """The verdict on ``traj`` against ``scenario``'s limits, square and endpoints.

    Parameters
    ----------
    scenario
        Gives ``v_max``, ``a_max``, ``turn_rate_max_deg_s``, the flight square, start and
        destination.
    traj
        The trajectory as flown.
    vehicle, sample_dt, analytic
        As for :func:`flight_samples` (the defaults are the verdict's rule).
    """
    vertical = None
    if is_3d(traj):  # the height a decision: v_max, a_max, the turn rate bound (x, y)
        vertical = vertical_verdict(scenario, traj, sample_dt, LIMITS_RTOL)
        traj = horizontal(traj)
    veh = _vehicle(traj, vehicle)
    fs = flight_samples(traj, veh, sample_dt, analytic=analytic)
    r = fs.positions
    lo, hi = scenario.flight_square
    start_err = float(np.hypot(*(r[0] - np.asarray(scenario.start))))
    end_err = float(np.hypot(*(r[-1] - np.asarray(scenario.destination))))
    max_speed = float(fs.speed.max())
    max_accel = float(fs.accel.max(initial=0.0))
    max_turn = float(np.degrees(fs.turn.max(initial=0.0)))
    in_square = bool(np.all((r >= lo - _IN_SQUARE_TOL_M) & (r <= hi + _IN_SQUARE_TOL_M)))
    tol = 1.0 + LIMITS_RTOL
    within = {
        "speed": max_speed <= scenario.v_max * tol,
        "accel": max_accel <= scenario.a_max * tol,
        "turn": max_turn <= scenario.turn_rate_max_deg_s * tol,
        "square": in_square,
        "endpoints": max(start_err, end_err) <= _ON_TIME_TOL_M,
    }
    if vertical is not None:
        within.update(vertical["within"])
    return Kinematics(
        max_speed=max_speed,
        speed_excess=max(0.0, max_speed - scenario.v_max),
        max_accel=max_accel,
        max_turn_rate_deg_s=max_turn,
        start_error_m=start_err,
        end_error_m=end_err,
        endpoint_error_m=max(start_err, end_err),
        in_square=in_square,
        on_time=end_err <= _ON_TIME_TOL_M,
        path_length_m=float(np.linalg.norm(np.diff(r, axis=0), axis=1).sum()),
        sample_dt=fs.sample_dt,
        vehicle=veh.name,
        derivatives=fs.derivatives,
        within=within,
        vertical=vertical,
    )


def within_limits(
    sc: Scenario, traj: Trajectory, vehicle: str | Vehicle | None = None
) -> dict[str, bool]:
    """The verdict's flags (:attr:`Kinematics.within`, by the rule of this module)."""
    return kinematics(sc, traj, vehicle=vehicle).within


def limits_of(sc: Scenario) -> dict[str, float]:
    """The kinematic limits the records are checked against, and the sampling period."""
    return {
        "v_max": sc.v_max,
        "a_max": sc.a_max,
        "turn_rate_max_deg_s": sc.turn_rate_max_deg_s,
        "sample_dt": LIMITS_SAMPLE_DT,
    }


def speed_profile(
    traj: Trajectory, vehicle: str | Vehicle | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Times ``(M,)`` [s] and speeds ``(M,)`` [m/s] of the verdict's samples (for finite
    differences the chords' midpoints); of the flight seen from above when it flies the
    height."""
    fs = flight_samples(horizontal(traj) if is_3d(traj) else traj, vehicle)
    order = np.argsort(fs.t_speed, kind="stable")
    return fs.t_speed[order], fs.speed[order]


def kinematic_profile(
    traj: Trajectory, vehicle: str | Vehicle | None = None
) -> dict[str, NDArray[np.float64]]:
    """Acceleration [m/s^2] and turn rate [deg/s] of the verdict's samples against time
    (turn rate NaN where the speed is below ``TURN_MIN_SPEED``; seen from above when the
    flight flies the height)."""
    fs = flight_samples(horizontal(traj) if is_3d(traj) else traj, vehicle)
    order = np.argsort(fs.t, kind="stable")
    turn = np.where(fs.moving, np.degrees(fs.turn), np.nan)
    return {"t": fs.t[order], "accel": fs.accel[order], "turn": turn[order]}
