r"""Kinematics of a trajectory as flown, computed from the trajectory alone.

The trajectory is sampled at ``t_j = j h``, ``j = 0 .. M`` with ``M = ceil(T / h)`` and
``h = T / M`` (``h = 1`` s by default, as the continuous metric). With
``r_j = r(t_j)``:

.. math::
    v_j = \frac{r_{j+1} - r_j}{h}, \qquad
    a_j = \frac{|v_{j+1} - v_j|}{h}, \qquad
    \omega_j = \frac{|\operatorname{wrap}(\phi_{j+1} - \phi_j)|}{h},

``phi_j`` the heading of ``v_j``. The turn rate is taken only where both speeds exceed
``min_speed`` (a heading is undefined while hovering). For straight segments between
waypoints, a corner turned within one sample shows as an acceleration of
``|dv| / h`` and a turn rate of ``angle / h``: the numbers are those of the trajectory
as sampled, and they are stated with their ``h``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from trajopt.model.scenario import Scenario
from trajopt.motion.trajectory import Trajectory, check_sample_dt
from trajopt.motion.vehicles import TURN_MIN_SPEED

__all__ = [
    "LIMITS_RTOL",
    "LIMITS_SAMPLE_DT",
    "LIMIT_KEYS",
    "Kinematics",
    "kinematic_profile",
    "kinematics",
    "limits_of",
    "within_limits",
]

_IN_SQUARE_TOL_M = 1e-6
_ON_TIME_TOL_M = 1e-3


@dataclass(frozen=True)
class Kinematics:
    """Kinematic summary of one trajectory.

    Attributes
    ----------
    max_speed : float [m/s]
    speed_excess : float [m/s]
        ``max(0, max_speed - v_max)``.
    max_accel : float [m/s^2]
    max_turn_rate_deg_s : float [deg/s]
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

    def to_dict(self) -> dict[str, float | bool]:
        """Plain dict of the fields."""
        return asdict(self)


def speed_profile(traj: Trajectory, sample_dt: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Times ``(M,)`` [s] (interval midpoints) and speeds ``(M,)`` [m/s] of ``traj`` as sampled."""
    t, r = _samples(traj, sample_dt)
    h = t[1] - t[0]
    return 0.5 * (t[:-1] + t[1:]), np.linalg.norm(np.diff(r, axis=0), axis=1) / h


def _samples(traj: Trajectory, sample_dt: float) -> tuple[np.ndarray, np.ndarray]:
    check_sample_dt(sample_dt)
    m = max(1, math.ceil(traj.T / sample_dt - 1e-9))
    t = np.linspace(0.0, traj.T, m + 1)
    return t, traj.sample(t)


def kinematics(
    scenario: Scenario,
    traj: Trajectory,
    *,
    sample_dt: float = 1.0,
    min_speed: float = 0.1,
) -> Kinematics:
    """Kinematic summary of ``traj`` against ``scenario``'s limits, square and endpoints.

    Parameters
    ----------
    scenario
        Gives ``v_max``, the flight square, start and destination.
    traj
        The trajectory as flown.
    sample_dt : float [s]
        Sampling period ``h``.
    min_speed : float [m/s]
        Below this speed the heading is undefined and no turn rate is counted.
    """
    t, r = _samples(traj, sample_dt)
    h = t[1] - t[0]
    v = np.diff(r, axis=0) / h  # (M, 2)
    speed = np.linalg.norm(v, axis=1)
    accel = np.linalg.norm(np.diff(v, axis=0), axis=1) / h if len(v) > 1 else np.zeros(0)
    heading = np.arctan2(v[:, 1], v[:, 0])
    dphi = np.angle(np.exp(1j * np.diff(heading)))  # wrapped to (-pi, pi]
    moving = (speed[:-1] > min_speed) & (speed[1:] > min_speed)
    turn = np.degrees(np.abs(dphi[moving])) / h
    lo, hi = scenario.flight_square
    start_err = float(np.hypot(*(r[0] - np.asarray(scenario.start))))
    end_err = float(np.hypot(*(r[-1] - np.asarray(scenario.destination))))
    max_speed = float(speed.max())
    return Kinematics(
        max_speed=max_speed,
        speed_excess=max(0.0, max_speed - scenario.v_max),
        max_accel=float(accel.max()) if accel.size else 0.0,
        max_turn_rate_deg_s=float(turn.max()) if turn.size else 0.0,
        start_error_m=start_err,
        end_error_m=end_err,
        endpoint_error_m=max(start_err, end_err),
        in_square=bool(np.all((r >= lo - _IN_SQUARE_TOL_M) & (r <= hi + _IN_SQUARE_TOL_M))),
        on_time=end_err <= _ON_TIME_TOL_M,
        path_length_m=float(speed.sum() * h),
        sample_dt=float(h),
    )


#: Sampling period [s] of the check of the kinematic limits as flown (``within_limits``).
LIMITS_SAMPLE_DT = 0.1
#: Relative slack of "within a limit" (float rounding of finite differences).
LIMITS_RTOL = 1e-9
#: The limits checked, in the order of ``within_limits``.
LIMIT_KEYS = ("speed", "accel", "turn")


def limits_of(sc: Scenario) -> dict[str, float]:
    """The kinematic limits the records are checked against, and the sampling period."""
    return {
        "v_max": sc.v_max,
        "a_max": sc.a_max,
        "turn_rate_max_deg_s": sc.turn_rate_max_deg_s,
        "sample_dt": LIMITS_SAMPLE_DT,
    }


def within_limits(sc: Scenario, traj: Any) -> dict[str, bool]:
    """Whether the flight keeps each limit, by :func:`trajopt.motion.kinematics.kinematics` every
    :data:`LIMITS_SAMPLE_DT` seconds (the turn rate where the speed is at least
    :data:`trajopt.motion.vehicles.TURN_MIN_SPEED`, 1 m/s: below it the heading is undefined)."""
    kin = kinematics(sc, traj, sample_dt=LIMITS_SAMPLE_DT, min_speed=TURN_MIN_SPEED)
    tol = 1.0 + LIMITS_RTOL
    return {
        "speed": kin.max_speed <= sc.v_max * tol,
        "accel": kin.max_accel <= sc.a_max * tol,
        "turn": kin.max_turn_rate_deg_s <= sc.turn_rate_max_deg_s * tol,
    }


def kinematic_profile(
    traj: Any, sample_dt: float = LIMITS_SAMPLE_DT, min_speed: float = TURN_MIN_SPEED
) -> dict[str, np.ndarray]:
    """Acceleration [m/s^2] and turn rate [deg/s] as flown against time, by the finite
    differences of :func:`trajopt.motion.kinematics.kinematics` (turn rate NaN below
    ``min_speed``)."""
    m = max(2, math.ceil(traj.T / sample_dt - 1e-9))
    t = np.linspace(0.0, traj.T, m + 1)
    h = t[1] - t[0]
    v = np.diff(traj.sample(t), axis=0) / h
    speed = np.linalg.norm(v, axis=1)
    head = np.arctan2(v[:, 1], v[:, 0])
    turn = np.degrees(np.abs(np.angle(np.exp(1j * np.diff(head))))) / h
    turn[(speed[:-1] <= min_speed) | (speed[1:] <= min_speed)] = np.nan
    return {
        "t": t[1:-1],
        "accel": np.linalg.norm(np.diff(v, axis=0), axis=1) / h,
        "turn": turn,
    }
