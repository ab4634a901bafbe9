"""The vehicle models: dynamics, conversions between states and flights, the turn floor."""

from __future__ import annotations

import math

import numpy as np
import pytest

import trajopt
from trajopt.motion.vehicles import TURN_MIN_SPEED, VEHICLES, Limits, get_vehicle, turn_floor


def test_registry_states_and_controls() -> None:
    assert set(VEHICLES) == {"double-integrator", "unicycle"}
    di, uni = VEHICLES["double-integrator"], VEHICLES["unicycle"]
    assert (di.n_x, di.n_u, uni.n_x, uni.n_u) == (4, 2, 4, 2)
    assert uni.states == ("p_x", "p_y", "v", "phi")
    with pytest.raises(trajopt.TrajoptError, match="double-integrator, unicycle"):
        get_vehicle("fixed-wing")


def test_dynamics_by_hand() -> None:
    di, uni = VEHICLES["double-integrator"], VEHICLES["unicycle"]
    np.testing.assert_allclose(di.f([1, 2, 3, 4], [5, 6]), [3, 4, 5, 6])
    phi = math.pi / 6
    np.testing.assert_allclose(
        uni.f([0, 0, 10.0, phi], [0.5, 0.1]), [10 * math.cos(phi), 10 * math.sin(phi), 0.5, 0.1]
    )


def test_unicycle_state_and_control_from_a_flight() -> None:
    """A circle flown at speed s and rate w: v = s, phi' = w, v' = 0, and back again."""
    uni = VEHICLES["unicycle"]
    s, w = 12.0, 0.3
    t = np.linspace(0.0, 20.0, 41)
    p = (s / w) * np.column_stack([np.sin(w * t), 1 - np.cos(w * t)])
    v = s * np.column_stack([np.cos(w * t), np.sin(w * t)])
    a = s * w * np.column_stack([-np.sin(w * t), np.cos(w * t)])
    x = uni.state_from(p, v)
    np.testing.assert_allclose(x[:, 2], s)
    np.testing.assert_allclose(x[:, 3], w * t, atol=1e-12)  # unwrapped past pi
    u = uni.control_from(v, a)
    np.testing.assert_allclose(u, np.column_stack([np.zeros_like(t), np.full_like(t, w)]),
                               atol=1e-12)  # fmt: skip
    fl = uni.flown(v, a)
    np.testing.assert_allclose(fl["turn"], w)
    np.testing.assert_allclose(fl["accel"], 0.0, atol=1e-12)  # tangential


def test_double_integrator_flown_and_excess() -> None:
    di = VEHICLES["double-integrator"]
    lim = Limits(17.7, 2.0, math.radians(30))
    v = np.array([[10.0, 0.0], [0.5, 0.0]])
    a = np.array([[0.0, 3.0], [0.0, 1.0]])
    fl = di.flown(v, a)
    np.testing.assert_allclose(fl["speed"], [10.0, 0.5])
    np.testing.assert_allclose(fl["accel"], [3.0, 1.0])
    np.testing.assert_allclose(fl["turn"], [0.3, 0.0])  # below 1 m/s the heading is not counted
    ex = di.limit_excess(lim, fl)
    assert ex["accel"] == pytest.approx(0.5) and ex["speed"] < 0 and ex["turn"] < 0


def test_turn_floor_is_never_looser_above_one_metre_per_second() -> None:
    q1 = TURN_MIN_SPEED**2
    q = np.linspace(0.0, 4.0, 4001)
    g = turn_floor(q, q1)
    assert np.all(g >= q)
    np.testing.assert_array_equal(g[q >= q1], q[q >= q1])
    assert g[0] == pytest.approx(q1 / 2)
    # C^1 at q1: the slope from the left tends to 1
    eps = 1e-6
    assert (turn_floor(q1, q1) - turn_floor(q1 - eps, q1)) / eps == pytest.approx(1.0, abs=1e-5)
    assert np.all(np.diff(g) >= 0)  # increasing: the minimum speed bounds the rate
