"""The verdict's rule (:mod:`trajopt.motion.kinematics`) against flights whose answers are
known by hand: straight segments (finite differences), circles and breakpoints (analytic
derivatives), each vehicle's acceleration, the turn rate's speed floor, square and ends."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from problems import reference_scenario
from tolerances import TOL

from trajopt.motion.kinematics import (
    LIMITS_SAMPLE_DT,
    VERDICT_KEYS,
    kinematic_profile,
    kinematics,
    speed_profile,
)
from trajopt.motion.trajectory import PiecewiseLinear


def test_straight_line_at_constant_speed() -> None:
    sc = reference_scenario()
    traj = PiecewiseLinear(np.linspace([0.0, 0.0], [1000.0, 1000.0], 31), 240.0)
    kin = kinematics(sc, traj)
    expected = math.hypot(1000.0, 1000.0) / 240.0
    assert kin.derivatives == "finite differences" and kin.sample_dt == LIMITS_SAMPLE_DT
    assert kin.max_speed == pytest.approx(expected, rel=TOL["closed_form_rel"])
    assert kin.speed_excess == 0.0
    assert kin.max_accel == pytest.approx(0.0, abs=TOL["kinematics_abs"])
    assert kin.max_turn_rate_deg_s == pytest.approx(0.0, abs=TOL["kinematics_abs"])
    assert kin.endpoint_error_m == pytest.approx(0.0, abs=TOL["position_abs"])
    assert kin.in_square and kin.on_time
    assert kin.within == dict.fromkeys(VERDICT_KEYS, True)
    assert kin.path_length_m == pytest.approx(
        math.hypot(1000.0, 1000.0), rel=TOL["closed_form_rel"]
    )


def test_square_corner_carries_its_sampling_step() -> None:
    """(0,0) -> (800,0) -> (800,800) in 2 x 50 s: 16 m/s, a 90 degree turn within one
    sample: |dv| / h and 90 deg / h, at the verdict's 0.05 s and at any other step."""
    sc = reference_scenario(destination=(800.0, 800.0))
    traj = PiecewiseLinear([[0.0, 0.0], [800.0, 0.0], [800.0, 800.0]], 100.0)
    for dt in (LIMITS_SAMPLE_DT, 0.5, 1.0):
        kin = kinematics(sc, traj, sample_dt=dt)
        assert kin.max_speed == pytest.approx(16.0, rel=TOL["closed_form_rel"])
        dv = 16.0 * math.sqrt(2.0)
        assert kin.max_accel == pytest.approx(dv / dt, rel=TOL["closed_form_rel"])
        assert kin.max_turn_rate_deg_s == pytest.approx(90.0 / dt, rel=TOL["closed_form_rel"])
        assert kin.sample_dt == dt
    verdict = kinematics(sc, traj).within
    assert verdict["speed"] and not verdict["accel"] and not verdict["turn"]
    # the unicycle's acceleration is the tangential one: the speed does not change
    uni = kinematics(sc, traj, vehicle="unicycle")
    assert uni.vehicle == "unicycle" and uni.within["accel"] and not uni.within["turn"]
    assert uni.max_accel == pytest.approx(0.0, abs=TOL["kinematics_abs"])


def test_hover_has_no_speed_and_no_heading() -> None:
    sc = reference_scenario(destination=(0.0, 0.0))
    traj = PiecewiseLinear(np.zeros((5, 2)), 40.0)
    kin = kinematics(sc, traj)
    assert (kin.max_speed, kin.max_accel, kin.max_turn_rate_deg_s) == (0.0, 0.0, 0.0)
    assert kin.on_time and kin.endpoint_error_m == 0.0


def test_turn_rate_is_not_counted_below_one_metre_per_second() -> None:
    """A corner at 0.9 m/s turns 90 degrees within a sample; the heading is undefined
    below 1 m/s, so no turn rate is counted (at 1.1 m/s it is)."""
    for speed, counted in ((0.9, False), (1.1, True)):
        leg = speed * 40.0
        sc = reference_scenario(destination=(leg, leg))
        traj = PiecewiseLinear([[0.0, 0.0], [leg, 0.0], [leg, leg]], 80.0)
        kin = kinematics(sc, traj)
        assert (kin.max_turn_rate_deg_s > 0) is counted
        prof = kinematic_profile(traj)
        assert bool(np.any(np.isfinite(prof["turn"]))) is counted


def test_violations_are_reported() -> None:
    sc = reference_scenario()
    # too fast (1414 m in 40 s = 35 m/s), outside the square, and not at the destination
    traj = PiecewiseLinear([[0.0, 0.0], [-500.0, 0.0], [990.0, 1000.0]], 80.0)
    kin = kinematics(sc, traj)
    seg = [500.0 / 40.0, math.hypot(1490.0, 1000.0) / 40.0]
    assert kin.max_speed == pytest.approx(max(seg), rel=TOL["closed_form_rel"])
    assert kin.speed_excess == pytest.approx(max(seg) - sc.v_max, rel=TOL["closed_form_rel"])
    assert not kin.in_square
    assert kin.end_error_m == pytest.approx(10.0, rel=TOL["closed_form_rel"])
    assert not kin.on_time
    assert not any(kin.within[k] for k in ("speed", "square", "endpoints"))


def test_speed_profile_is_the_segment_speed() -> None:
    traj = PiecewiseLinear([[0.0, 0.0], [80.0, 0.0], [80.0, 0.0]], 16.0)
    t, v = speed_profile(traj)
    m = round(16.0 / LIMITS_SAMPLE_DT)
    np.testing.assert_allclose(t, (np.arange(m) + 0.5) * LIMITS_SAMPLE_DT)
    np.testing.assert_allclose(v, [10.0] * (m // 2) + [0.0] * (m // 2), atol=1e-12)


@dataclass(frozen=True)
class Circle:
    """``r(t) = c + R (cos w t, sin w t)``: speed ``R w``, ``|r''| = R w^2``, no tangential
    acceleration, turn rate ``w``; analytic derivatives."""

    radius: float
    rate: float
    T: float
    vehicle: str = "double-integrator"

    def sample(self, t: np.ndarray) -> np.ndarray:
        a = self.rate * np.atleast_1d(t)
        return 500.0 + self.radius * np.column_stack([np.cos(a), np.sin(a)])

    def velocity(self, t: np.ndarray) -> np.ndarray:
        a = self.rate * np.atleast_1d(t)
        return self.radius * self.rate * np.column_stack([-np.sin(a), np.cos(a)])

    def acceleration(self, t: np.ndarray) -> np.ndarray:
        return -(self.rate**2) * (self.sample(t) - 500.0)


def test_circle_by_analytic_derivatives_and_each_vehicle() -> None:
    """At 0.6 rad/s on a 10 m circle: 6 m/s, |r''| = 3.6 m/s^2 (above a_max for the double
    integrator), no tangential acceleration (the unicycle keeps a_max), 34.4 deg/s (above
    30 for both)."""
    circ = Circle(10.0, 0.6, 30.0)
    sc = reference_scenario(
        start=tuple(circ.sample(0.0)[0]), destination=tuple(circ.sample(30.0)[0])
    )
    for vehicle, accel in (("double-integrator", 3.6), ("unicycle", 0.0)):
        kin = kinematics(sc, Circle(10.0, 0.6, 30.0, vehicle))
        assert kin.derivatives == "analytic" and kin.vehicle == vehicle
        assert kin.max_speed == pytest.approx(6.0, rel=TOL["closed_form_rel"])
        assert kin.max_accel == pytest.approx(accel, abs=TOL["kinematics_abs"])
        assert kin.max_turn_rate_deg_s == pytest.approx(
            math.degrees(0.6), rel=TOL["closed_form_rel"]
        )
        assert kin.within == {"speed": True, "accel": vehicle == "unicycle", "turn": False,
                              "square": True, "endpoints": True}  # fmt: skip


@dataclass(frozen=True)
class Burst:
    """Along x at 5 m/s, accelerating at 3 m/s^2 on ``[4.99, 5)`` only: no sample of the
    0.05 s grid falls inside the burst; its left limit at the breakpoint 5 s does."""

    T: float = 10.0
    breakpoints: tuple[float, ...] = (4.99, 5.0)

    def _tau(self, t: np.ndarray) -> np.ndarray:
        return np.clip(np.atleast_1d(t) - 4.99, 0.0, 0.01)

    def sample(self, t: np.ndarray) -> np.ndarray:
        t = np.atleast_1d(t)
        tau = self._tau(t)
        x = 5.0 * t + 1.5 * tau**2 + 3.0 * tau * (t - 4.99 - tau)
        return np.column_stack([x, np.zeros_like(x)])

    def velocity(self, t: np.ndarray) -> np.ndarray:
        v = 5.0 + 3.0 * self._tau(t)
        return np.column_stack([v, np.zeros_like(v)])

    def acceleration(self, t: np.ndarray) -> np.ndarray:
        t = np.atleast_1d(t)
        a = np.where((t >= 4.99) & (t < 5.0), 3.0, 0.0)
        return np.column_stack([a, np.zeros_like(a)])


def test_breakpoints_are_sampled_from_the_left() -> None:
    sc = reference_scenario(start=(0.0, 0.0), destination=tuple(Burst().sample(10.0)[0]))
    kin = kinematics(sc, Burst())
    assert kin.max_accel == pytest.approx(3.0, rel=TOL["closed_form_rel"])
    assert not kin.within["accel"]
    # undeclared, the burst falls between two samples
    assert kinematics(sc, Burst(breakpoints=())).within["accel"]


def test_the_unicycle_is_judged_on_its_flight_not_its_states() -> None:
    """Trapezoidal collocation of a unicycle at V_max turning 60 degrees in h = 2 s: its
    states keep every limit (constant speed, 30 deg/s), but the flight it returns flies the
    chord of the two velocities: tangential acceleration ``V (1 - cos 60) / h`` at the
    ends and turn rate ``2 tan(30 deg) / h`` at the chord's middle, both above the limits."""
    from trajopt.motion.ocp_trajectory import OCPTrajectory

    sc = reference_scenario()
    v, theta, h = sc.v_max, math.radians(60.0), 2.0
    f0, f1 = v * np.array([1.0, 0.0]), v * np.array([math.cos(theta), math.sin(theta)])
    p0 = np.array(sc.start, float)
    p1 = p0 + h / 2 * (f0 + f1)
    states = [[*p0, v, 0.0], [*p1, v, theta]]
    controls = [[0.0, theta / h], [0.0, theta / h]]  # within a_max and omega_max
    traj = OCPTrajectory("unicycle", "trapezoidal", h, h, h, states, controls)
    kin = kinematics(sc.replace(destination=tuple(p1)), traj)
    assert kin.vehicle == "unicycle" and kin.derivatives == "analytic"
    assert kin.max_speed == pytest.approx(v, rel=TOL["closed_form_rel"])
    assert kin.max_accel == pytest.approx(v * (1 - math.cos(theta)) / h, rel=TOL["closed_form_rel"])
    turn = math.degrees(2 * math.tan(theta / 2) / h)
    assert kin.max_turn_rate_deg_s == pytest.approx(
        turn, rel=TOL["closed_form_rel"]
    )  # s = 1/2 sampled
    assert kin.within == {"speed": True, "accel": False, "turn": False,
                          "square": True, "endpoints": True}  # fmt: skip
