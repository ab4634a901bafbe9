"""MPLM (ITU-R P.1410 LoS probability) and TR 36.777 Annex B aerial path loss, against
hand computations from the formulas of docs/model.md and the reference vectors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from problems import reference_scenario, reference_values
from tolerances import TOL

from trajopt.errors import ScenarioError, UnknownNameError
from trajopt.model.channel import (
    BACKHAUL_LINKS,
    SPEED_OF_LIGHT,
    UAV_LINKS,
    mplm,
    p1410_los_probability,
    rma_av,
    shadowing_sigma_db,
    uma_av,
)
from trajopt.model.scenario import Scenario

REL = TOL["reference_rel"]
HAND = TOL["closed_form_rel"]
SC = reference_scenario()


def _tau_by_hand(r_m: float, h_tx: float = 120.0, h_rx: float = 2.0) -> float:
    """P.1410 with alpha = 0.1, beta = 100 /km^2, gamma = 10 m, written out term by term."""
    m = math.floor(r_m / 1000.0 * math.sqrt(0.1 * 100.0) - 1.0)
    tau = 1.0
    for n in range(m + 1):
        h = h_tx - (n + 0.5) * (h_tx - h_rx) / (m + 1)
        tau *= 1.0 - math.exp(-(h**2) / (2.0 * 10.0**2))
    return tau


# ---------------------------------------------------------------- P.1410 by hand
def test_p1410_one_building_row_at_400m() -> None:
    """r = 0.4 km: r sqrt(10) = 1.26, m = 0: one term at the mid height (120 + 2) / 2 = 61 m."""
    want = 1.0 - math.exp(-(61.0**2) / 200.0)
    got = p1410_los_probability(np.array([400.0]), 120.0, 2.0, 0.1, 100.0, 10.0)[0]
    assert got == pytest.approx(want, rel=HAND)


def test_p1410_three_rows_at_1km() -> None:
    """r = 1 km: r sqrt(10) = 3.16, m = 2: heights 120 - (n + 1/2) 118 / 3 = 100.33, 61, 21.67 m."""
    heights = [120.0 - (n + 0.5) * 118.0 / 3.0 for n in range(3)]
    assert heights[1] == pytest.approx(61.0)
    want = math.prod(1.0 - math.exp(-(h**2) / 200.0) for h in heights)
    got = p1410_los_probability(np.array([1000.0]), 120.0, 2.0, 0.1, 100.0, 10.0)[0]
    assert got == pytest.approx(want, rel=HAND)
    # The lowest height dominates: 1 - exp(-21.67^2 / 200) = 0.904.
    assert got == pytest.approx(0.9044, abs=1e-4)


def test_p1410_is_one_below_first_row() -> None:
    """r < 1 / sqrt(alpha beta) = 316.2 m: m < 0 and tau_L = 1 exactly."""
    r = np.array([0.0, 1.0, 100.0, 316.0])
    np.testing.assert_array_equal(p1410_los_probability(r, 120.0, 2.0, 0.1, 100.0, 10.0), 1.0)


def test_p1410_reference_vector() -> None:
    ref = reference_values()["los_probability"]
    r = np.asarray(ref["horizontal_m"], dtype=float)
    got = p1410_los_probability(r, 120.0, 2.0, SC.los_alpha, SC.los_beta, SC.los_gamma)
    np.testing.assert_allclose(got, ref["tau_L"], rtol=REL, atol=0)
    np.testing.assert_allclose(got, [_tau_by_hand(x) for x in r], rtol=HAND, atol=0)


def test_p1410_broadcasts_over_shapes() -> None:
    r = np.linspace(0.0, 2500.0, 12).reshape(3, 4)
    got = p1410_los_probability(r, 120.0, 2.0, 0.1, 100.0, 10.0)
    assert got.shape == (3, 4)
    np.testing.assert_allclose(got.ravel(), [_tau_by_hand(x) for x in r.ravel()], rtol=HAND)


@settings(max_examples=60, deadline=None)
@given(
    r=st.lists(st.floats(0.0, 5000.0), min_size=2, max_size=30),
    alpha=st.floats(0.01, 1.0),
    beta=st.floats(1.0, 800.0),
    gamma=st.floats(1.0, 50.0),
    h_rx=st.floats(0.0, 30.0),
    dh=st.floats(0.1, 400.0),
)
def test_p1410_properties(
    r: list[float], alpha: float, beta: float, gamma: float, h_rx: float, dh: float
) -> None:
    """tau_L = 1 below 1/sqrt(alpha beta) km, never increases with r, stays in [0, 1]."""
    rr = np.sort(np.asarray(r))
    tau = p1410_los_probability(rr, h_rx + dh, h_rx, alpha, beta, gamma)
    assert np.all((tau >= 0.0) & (tau <= 1.0))
    assert np.all(np.diff(tau) <= 0.0)
    below = rr / 1000.0 < 1.0 / math.sqrt(alpha * beta)
    np.testing.assert_array_equal(tau[below], 1.0)


# ---------------------------------------------------------------- MPLM
def test_mplm_by_hand_at_1km() -> None:
    """L = 20 log(4 pi f / c) - 10 log(tau d^-2.09 + (1 - tau) d^-3.75), d the 3D distance."""
    r = 1000.0
    d = math.hypot(r, 118.0)
    tau = _tau_by_hand(r)
    g = tau * d**-2.09 + (1.0 - tau) * d**-3.75
    want = 20.0 * math.log10(4.0 * math.pi * 1.5e9 / 299_792_458.0) - 10.0 * math.log10(g)
    assert SPEED_OF_LIGHT == 299_792_458.0
    assert mplm(np.array([r]), 120.0, 2.0, SC)[0] == pytest.approx(want, rel=HAND)


def test_mplm_is_free_space_slope_when_los() -> None:
    """With tau_L = 1 (r < 316 m) MPLM is 20 log(4 pi f / c) + 10 alpha_L log d."""
    r = np.array([0.0, 150.0, 300.0])
    d = np.hypot(r, 118.0)
    want = 20.0 * np.log10(4.0 * np.pi * 1.5e9 / 299_792_458.0) + 20.9 * np.log10(d)
    np.testing.assert_allclose(mplm(r, 120.0, 2.0, SC), want, rtol=HAND)


def test_mplm_reference_vector() -> None:
    ref = reference_values()["path_loss"]
    h = np.asarray(ref["horizontal_m"], dtype=float)
    np.testing.assert_allclose(mplm(h, 120.0, 2.0, SC), ref["mplm_uav_to_ue"], rtol=REL, atol=0)
    assert UAV_LINKS["mixture"].loss is mplm


def test_mplm_uses_scenario_exponents() -> None:
    """A larger NLoS exponent raises the loss only where tau_L < 1."""
    sc2 = SC.replace(alpha_nlos=4.5)
    h = np.array([100.0, 1000.0])
    base, more = mplm(h, 120.0, 2.0, SC), mplm(h, 120.0, 2.0, sc2)
    assert more[0] == base[0]
    assert more[1] > base[1]


# ---------------------------------------------------------------- TR 36.777
def test_uma_av_by_hand() -> None:
    """UMa-AV LoS at d_3D = 1000 m, 1.5 GHz: 28 + 22 * 3 + 20 log 1.5."""
    h = math.sqrt(1000.0**2 - 90.0**2)
    want = 28.0 + 66.0 + 20.0 * math.log10(1.5)
    assert uma_av(np.array([h]), 30.0, 120.0, SC)[0] == pytest.approx(want, rel=HAND)


def test_rma_av_by_hand() -> None:
    """RMa-AV at h_UT = 120 m: slope 23.9 - 1.8 log 120 = 20.157 (above the floor of 20)."""
    h = math.sqrt(1000.0**2 - 90.0**2)
    slope = 23.9 - 1.8 * math.log10(120.0)
    assert slope > 20.0
    want = slope * 3.0 + 20.0 * math.log10(40.0 * math.pi * 1.5 / 3.0)
    assert rma_av(np.array([h]), 30.0, 120.0, SC)[0] == pytest.approx(want, rel=HAND)


def test_rma_av_slope_floor_at_high_uav() -> None:
    """At h_UT = 300 m, 23.9 - 1.8 log 300 = 19.44 < 20: the slope is max(., 20) = 20."""
    assert 23.9 - 1.8 * math.log10(300.0) < 20.0
    h = math.sqrt(1000.0**2 - 270.0**2)
    want = 20.0 * 3.0 + 20.0 * math.log10(40.0 * math.pi * 1.5 / 3.0)
    assert rma_av(np.array([h]), 30.0, 300.0, SC)[0] == pytest.approx(want, rel=HAND)


@pytest.mark.parametrize(
    ("key", "model"), [("uma_av_mbs_to_uav", uma_av), ("rma_av_mbs_to_uav", rma_av)]
)
def test_3gpp_reference_vectors(key: str, model: object) -> None:
    ref = reference_values()["path_loss"]
    h = np.asarray(ref["horizontal_m"], dtype=float)
    got = model(h, SC.h_mbs, SC.h_uav, SC)  # type: ignore[operator]
    np.testing.assert_allclose(got, ref[key], rtol=REL, atol=0)


def test_backhaul_registry_matches_scenario() -> None:
    assert set(BACKHAUL_LINKS) == {"uma", "rma"}


def test_shadowing_sigma_table_b3_by_hand() -> None:
    """Table B-3 LoS: UMa-AV 4.64 exp(-0.0066 h_UT), RMa-AV 4.2 exp(-0.0046 h_UT) dB."""
    assert shadowing_sigma_db("uma", 120.0) == pytest.approx(4.64 * math.exp(-0.792), rel=HAND)
    assert shadowing_sigma_db("rma", 120.0) == pytest.approx(4.2 * math.exp(-0.552), rel=HAND)
    assert shadowing_sigma_db("uma", 120.0) == pytest.approx(2.102, abs=1e-3)
    with pytest.raises(UnknownNameError, match="rma, uma"):
        shadowing_sigma_db("umi", 120.0)


@pytest.mark.parametrize(("model", "h_bad"), [("uma", 100.0), ("uma", 60.0), ("rma", 40.0)])
def test_backhaul_requires_a_los_uav_height(model: str, h_bad: float) -> None:
    """Only the LoS rows of TR 36.777 are modelled: UMa-AV needs h_UT > 100 m, RMa-AV > 40 m."""
    with pytest.raises(ScenarioError, match="h_uav"):
        reference_scenario(backhaul=True, backhaul_model=model, h_uav=h_bad)
    # The same height is fine without backhaul, and a LoS height is fine with it.
    reference_scenario(backhaul=False, backhaul_model=model, h_uav=h_bad)
    reference_scenario(backhaul=True, backhaul_model=model, h_uav=150.0)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("uav_link", "mplm", "uav_link must be one of hata, fspl, mixture"),
        ("antenna", "patch", "antenna must be one of omni, dipole"),
        ("backhaul_model", "umi", "backhaul_model must be one of uma, rma"),
        ("af", "df", "af must be one of paper, exact"),
        ("relay_share", "backhaul-limited", "relay_share must be one of default, backhaul_limited"),
        ("backhaul", "yes", "backhaul must be true or false"),
    ],
)
def test_option_validation_names_field_and_choices(field: str, value: object, match: str) -> None:
    with pytest.raises(ScenarioError, match=match):
        reference_scenario(**{field: value})


@pytest.mark.parametrize("seed", [-1, 1.5, True, "3"])
def test_shadowing_seed_validation(seed: object) -> None:
    with pytest.raises(ScenarioError, match="shadowing_seed"):
        reference_scenario(backhaul=True, shadowing_seed=seed)


def test_shadowing_needs_backhaul() -> None:
    with pytest.raises(ScenarioError, match=r"shadowing_seed.*backhaul"):
        reference_scenario(shadowing_seed=3)


def test_new_options_round_trip_json(tmp_path: object) -> None:
    sc = reference_scenario(
        uav_link="mixture",
        antenna="dipole",
        backhaul=True,
        backhaul_model="rma",
        af="exact",
        relay_share="backhaul_limited",
        shadowing_seed=7,
    )
    back = Scenario.from_dict(sc.to_dict())
    assert back == sc and hash(back) == hash(sc)
    assert back.shadowing_seed == 7 and back.backhaul is True
    assert sc != reference_scenario()


def test_backhaul_requires_uav_above_mbs() -> None:
    with pytest.raises(ScenarioError, match="h_uav must exceed h_mbs"):
        reference_scenario(backhaul=True, h_mbs=200.0, h_uav=150.0)
    reference_scenario(backhaul=False, h_mbs=200.0, h_uav=150.0)
