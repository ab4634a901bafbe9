"""Crossed half-wave dipoles (docs/model.md, *3D antenna radiation*): gains at reference
directions, the pattern written with explicit angles, and the gains inside the channel."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from problems import reference_scenario, reference_values
from tolerances import TOL

from trajopt.errors import UnknownNameError
from trajopt.model.antenna import (
    ANTENNAS,
    crossed_dipole_gain,
    get_antenna,
    half_wave_dipole_pattern,
    link_gain_dbi,
)
from trajopt.model.channel import Channel, RelayChannel
from trajopt.model.scenario import Scenario

HAND = TOL["closed_form_rel"]
REL = TOL["reference_rel"]
DIPOLE = ANTENNAS["dipole"]


def _direction(elev_deg: float, az_deg: float) -> np.ndarray:
    e, p = math.radians(elev_deg), math.radians(az_deg)
    return np.array([math.cos(e) * math.cos(p), math.cos(e) * math.sin(p), math.sin(e)])


def _gain_by_angles(elev_deg: float, az_deg: float) -> float:
    """G = 1.64 (F(theta_z)^2 + F(theta_y)^2) / 2 with the angles from each axis taken by acos."""

    def f(theta: float) -> float:
        s = math.sin(theta)
        return 0.0 if abs(s) < 1e-12 else math.cos(math.pi / 2 * math.cos(theta)) / s

    e, p = math.radians(elev_deg), math.radians(az_deg)
    theta_z = math.acos(max(-1.0, min(1.0, math.sin(e))))
    theta_y = math.acos(max(-1.0, min(1.0, math.cos(e) * math.sin(p))))
    return 1.64 * (f(theta_z) ** 2 + f(theta_y) ** 2) / 2


@pytest.mark.parametrize(
    ("u", "dbi"),
    [
        ([0.0, 0.0, -1.0], -0.86),  # straight down: on the z dipole's axis, broadside to y
        ([1.0, 0.0, 0.0], 2.15),  # horizontal along x: broadside to both
        ([0.0, 1.0, 0.0], -0.86),  # horizontal along y: on the y dipole's axis
    ],
)
def test_gain_at_reference_directions(u: list[float], dbi: float) -> None:
    """The issue's reference directions, to the two decimals it states."""
    assert float(DIPOLE.gain_dbi(np.array(u))) == pytest.approx(dbi, abs=5e-3)


def test_gain_closed_forms() -> None:
    """Peak 10 log 1.64 and the single-dipole value 10 log 0.82, by hand."""
    assert float(DIPOLE.gain_dbi(np.array([1.0, 0.0, 0.0]))) == pytest.approx(
        10 * math.log10(1.64), rel=HAND
    )
    for u in ([0.0, 0.0, -1.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0]):
        assert float(DIPOLE.gain_dbi(np.array(u))) == pytest.approx(10 * math.log10(0.82), rel=HAND)


@pytest.mark.parametrize(
    ("key", "elev", "az"),
    [
        ("down", -90.0, 0.0),
        ("+x", 0.0, 0.0),
        ("+y", 0.0, 90.0),
        ("elev-45_az0", -45.0, 0.0),
        ("elev-45_az90", -45.0, 90.0),
        ("elev-10_az30", -10.0, 30.0),
    ],
)
def test_gain_reference_vectors(key: str, elev: float, az: float) -> None:
    ref = reference_values()["dipole_gain_dBi"][key]
    assert float(DIPOLE.gain_dbi(_direction(elev, az))) == pytest.approx(ref, rel=REL)


@settings(max_examples=80, deadline=None)
@given(elev=st.floats(-90.0, 90.0), az=st.floats(-180.0, 180.0), scale=st.floats(1e-3, 1e4))
def test_gain_matches_angle_formula(elev: float, az: float, scale: float) -> None:
    """Any direction, any length: the vectorised gain equals the formula with explicit angles,
    is positive, at most the 1.64 peak, and symmetric under u -> -u."""
    u = _direction(elev, az) * scale
    g = float(crossed_dipole_gain(u))
    assert g == pytest.approx(_gain_by_angles(elev, az), rel=1e-9, abs=1e-12)
    assert 0.0 < g <= 1.64 * (1 + HAND)
    assert float(crossed_dipole_gain(-u)) == pytest.approx(g, rel=HAND)


def test_pattern_limits() -> None:
    """F is 0 on the axis (the limit of cos(pi/2 cos t) / sin t), 1 broadside, continuous."""
    np.testing.assert_array_equal(half_wave_dipole_pattern([1.0, -1.0]), 0.0)
    assert float(half_wave_dipole_pattern(0.0)) == 1.0
    near = half_wave_dipole_pattern(np.cos(1e-6))
    assert 0.0 < float(near) < 1e-5


def test_registry_and_lookup() -> None:
    assert set(ANTENNAS) == {"omni", "dipole"}
    assert ANTENNAS["omni"].isotropic and not DIPOLE.isotropic
    np.testing.assert_array_equal(ANTENNAS["omni"].gain_dbi(np.ones((4, 3))), np.zeros(4))
    with pytest.raises(UnknownNameError, match="dipole, omni"):
        get_antenna("yagi")


def test_link_gain_both_ends_doubles_in_db() -> None:
    """Co-oriented antennas at both ends: G_tx(u) G_rx(-u) = G(u)^2 (the pattern is even)."""
    diff = np.array([[[300.0, -200.0]], [[0.0, 0.0]]])
    one = link_gain_dbi(DIPOLE, diff, 90.0)
    two = link_gain_dbi(DIPOLE, diff, 90.0, both_ends=True)
    np.testing.assert_allclose(two, 2 * np.asarray(one), rtol=HAND)
    assert link_gain_dbi(ANTENNAS["omni"], diff, 90.0, both_ends=True) == 0.0


# ---------------------------------------------------------------- in the channel
def _one_ue(antenna: str, **kw: object) -> Scenario:
    return Scenario(mbs=[[1000.0, 1000.0]], ue=[[500.0, 500.0]], antenna=antenna, **kw)


def test_uav_right_above_a_ue_loses_0_86_db() -> None:
    """Straight down the UAV's gain is 0.82: the UE receives 0.82 x the omni power."""
    pos = np.array([[500.0, 500.0]])
    dip = Channel(_one_ue("dipole")).uav_power(pos)[0, 0]
    omni = Channel(_one_ue("omni")).uav_power(pos)[0, 0]
    assert dip / omni == pytest.approx(0.82, rel=HAND)


def test_uav_along_x_of_a_far_ue_gains_nearly_peak() -> None:
    """A UE far along x is almost broadside to both dipoles: close to 1.64 x the omni power."""
    sc_d, sc_o = (
        Scenario(mbs=[[0.0, 0.0]], ue=[[1000.0, 500.0]], antenna=a) for a in ("dipole", "omni")
    )
    pos = np.array([[-100.0, 500.0]])
    ratio = Channel(sc_d).uav_power(pos)[0, 0] / Channel(sc_o).uav_power(pos)[0, 0]
    e = math.degrees(math.atan2(-118.0, 1100.0))
    assert ratio == pytest.approx(_gain_by_angles(e, 0.0), rel=1e-9)
    assert 1.55 < ratio < 1.64


def test_mbs_to_ue_carries_the_transmitter_gain() -> None:
    """The MBS's dipoles on MBS -> UE: a UE along +y from the MBS (at 500 m) gets the gain of
    that direction (on the y dipole's axis, elevated below the horizon)."""
    sc_d = Scenario(mbs=[[500.0, 0.0]], ue=[[500.0, 500.0]], antenna="dipole")
    sc_o = sc_d.replace(antenna="omni")
    ratio = Channel(sc_d).s_mbs[0, 0] / Channel(sc_o).s_mbs[0, 0]
    e = math.degrees(math.atan2(2.0 - 30.0, 500.0))
    assert ratio == pytest.approx(_gain_by_angles(e, 90.0), rel=1e-9)


def test_backhaul_uses_both_ends() -> None:
    """UAV straight above its MBS: both dipole sets look along z, G = 0.82^2 (-1.72 dB)."""
    kw = {"backhaul": True}
    pos = np.array([[200.0, 300.0]])
    sc_d = Scenario(mbs=[[200.0, 300.0], [900.0, 900.0]], ue=[[0.0, 0.0]], antenna="dipole", **kw)
    sc_o = sc_d.replace(antenna="omni")
    ratio = (
        RelayChannel(sc_d).backhaul_power(pos)[0, 0] / RelayChannel(sc_o).backhaul_power(pos)[0, 0]
    )
    assert ratio == pytest.approx(0.82**2, rel=HAND)


def test_omni_default_is_the_plain_link_budget() -> None:
    """The default antenna is omni: S = 10^((P - L) / 10) with no gain term."""
    sc = reference_scenario()
    assert sc.antenna == "omni"
    pos = np.array([[0.0, 0.0], [500.0, 500.0]])
    s_uav = Channel(sc).uav_power(pos)
    d = np.hypot(*(sc.ue[None, :, :] - pos[:, None, :]).transpose(2, 0, 1))
    from trajopt.model.channel import hata_suburban

    want = 10.0 ** ((sc.p_uav_dbm - hata_suburban(d, 120.0, 2.0, sc)) / 10.0)
    np.testing.assert_allclose(s_uav, want, rtol=HAND, atol=0)
