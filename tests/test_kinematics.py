"""Kinematic metrics against trajectories whose answers are known by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
from problems import reference_scenario
from tolerances import TOL

from trajopt.motion.kinematics import kinematics, speed_profile
from trajopt.motion.trajectory import PiecewiseLinear


def test_straight_line_at_constant_speed() -> None:
    sc = reference_scenario()
    traj = PiecewiseLinear(np.linspace([0.0, 0.0], [1000.0, 1000.0], 31), 240.0)
    kin = kinematics(sc, traj)
    expected = math.hypot(1000.0, 1000.0) / 240.0
    assert kin.max_speed == pytest.approx(expected, rel=TOL["closed_form_rel"])
    assert kin.speed_excess == 0.0
    assert kin.max_accel == pytest.approx(0.0, abs=TOL["kinematics_abs"])
    assert kin.max_turn_rate_deg_s == pytest.approx(0.0, abs=TOL["kinematics_abs"])
    assert kin.endpoint_error_m == pytest.approx(0.0, abs=TOL["position_abs"])
    assert kin.in_square and kin.on_time
    assert kin.path_length_m == pytest.approx(
        math.hypot(1000.0, 1000.0), rel=TOL["closed_form_rel"]
    )


def test_square_corner() -> None:
    """(0,0) -> (800,0) -> (800,800) in 2 x 50 s: 16 m/s, a 90 degree turn within 1 s."""
    sc = reference_scenario(destination=(800.0, 800.0))
    traj = PiecewiseLinear([[0.0, 0.0], [800.0, 0.0], [800.0, 800.0]], 100.0)
    kin = kinematics(sc, traj)
    assert kin.max_speed == pytest.approx(16.0, rel=TOL["closed_form_rel"])
    # velocity jumps from (16, 0) to (0, 16) between two 1 s samples
    assert kin.max_accel == pytest.approx(16.0 * math.sqrt(2.0), rel=TOL["closed_form_rel"])
    assert kin.max_turn_rate_deg_s == pytest.approx(90.0, rel=TOL["closed_form_rel"])
    # with 0.5 s samples the same corner reads twice as sharp: the numbers carry their h
    fine = kinematics(sc, traj, sample_dt=0.5)
    assert fine.max_turn_rate_deg_s == pytest.approx(180.0, rel=TOL["closed_form_rel"])
    assert fine.sample_dt == 0.5


def test_hover_has_no_speed_and_no_heading() -> None:
    sc = reference_scenario(destination=(0.0, 0.0))
    traj = PiecewiseLinear(np.zeros((5, 2)), 40.0)
    kin = kinematics(sc, traj)
    assert (kin.max_speed, kin.max_accel, kin.max_turn_rate_deg_s) == (0.0, 0.0, 0.0)
    assert kin.on_time and kin.endpoint_error_m == 0.0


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


def test_speed_profile_is_the_segment_speed() -> None:
    traj = PiecewiseLinear([[0.0, 0.0], [80.0, 0.0], [80.0, 0.0]], 16.0)
    t, v = speed_profile(traj)
    np.testing.assert_allclose(t, np.arange(16) + 0.5)
    np.testing.assert_allclose(v, [10.0] * 8 + [0.0] * 8, atol=1e-12)
