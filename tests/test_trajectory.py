"""PiecewiseLinear: the trajectory as flown between waypoints."""

from __future__ import annotations

import numpy as np
import pytest

from trajopt.motion.trajectory import PiecewiseLinear, Trajectory

WP = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 100.0], [100.0, 100.0]])


def test_is_a_trajectory() -> None:
    assert isinstance(PiecewiseLinear(WP, 24.0), Trajectory)


def test_sample_hits_waypoints_and_midpoints() -> None:
    traj = PiecewiseLinear(WP, 24.0)
    np.testing.assert_allclose(traj.sample([0.0, 8.0, 16.0, 24.0]), WP, atol=1e-12)
    np.testing.assert_allclose(traj.sample([4.0, 12.0, 20.0]), [[50, 0], [100, 50], [100, 100]])
    np.testing.assert_allclose(traj.sample([-5.0, 99.0]), [WP[0], WP[-1]])  # clipped
    np.testing.assert_allclose(traj.times, [0, 8, 16, 24])
    assert traj.n_steps == 3


def test_velocity() -> None:
    traj = PiecewiseLinear(WP, 24.0)
    np.testing.assert_allclose(traj.velocity([1.0, 9.0, 20.0]), [[12.5, 0], [0, 12.5], [0, 0]])
    # At a waypoint: the segment ending there.
    np.testing.assert_allclose(traj.velocity([8.0]), [[12.5, 0.0]])


def test_read_only() -> None:
    traj = PiecewiseLinear(WP, 24.0)
    with pytest.raises(ValueError):
        traj.waypoints[0, 0] = 1.0


@pytest.mark.parametrize(
    ("points", "T"),
    [(np.zeros((1, 2)), 8.0), (np.zeros((3, 4)), 8.0), (WP, 0.0), (WP, float("nan"))],
)
def test_rejects_bad_input(points: np.ndarray, T: float) -> None:
    with pytest.raises(ValueError):
        PiecewiseLinear(points, T)
