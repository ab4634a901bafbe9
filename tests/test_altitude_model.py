"""Altitude as a decision, the model: the scenario key, every UAV link at the current height,
the TR 36.777 UMa-AV law below 100 m, and nothing changed without the key."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from problems import reference_beyond, reference_scenario
from tolerances import TOL, same_bits

import trajopt
from trajopt.errors import ScenarioError, TrajoptError
from trajopt.model.altitude import Altitude
from trajopt.model.links import (
    BACKHAUL_LINKS,
    uma_av,
    uma_av_los_probability,
    uma_av_nlos,
)
from trajopt.model.scenario import Scenario

ALT = {"min": 60, "max": 200, "vz_max": 5, "spacing": 20}
REL = TOL["reference_rel"]

OPTION_SETS: list[dict[str, Any]] = [
    {},
    {"uav_link": "fspl"},
    {"uav_link": "mixture"},
    {"antenna": "dipole"},
    {"backhaul": True},
    {"backhaul": True, "af": "exact", "relay_share": "backhaul_limited"},
    {"backhaul": True, "backhaul_model": "rma", "uav_link": "mixture", "antenna": "dipole"},
]


def test_rates_at_heights_match_the_reference_vectors() -> None:
    ref = reference_beyond()["altitude"]
    sc = reference_scenario(altitude=ALT)
    rates = trajopt.rate_matrix(sc, ref["positions_xyz"])
    np.testing.assert_allclose(rates.sum(axis=1), ref["sum_rate"], rtol=REL, atol=0)
    np.testing.assert_allclose(np.log10(rates).sum(axis=1), ref["pf"], rtol=REL, atol=0)


@pytest.mark.parametrize("opts", OPTION_SETS, ids=lambda o: ",".join(o) or "default")
def test_a_position_at_h_uav_has_the_rates_of_the_fixed_height(opts: dict[str, Any]) -> None:
    fixed = reference_scenario(**opts)
    free = fixed.replace(altitude=ALT)
    xy = np.array([[0.0, 0.0], [500.0, 500.0], [300.0, 800.0], [1100.0, -100.0]])
    xyz = np.column_stack([xy, np.full(len(xy), fixed.h_uav)])
    assert same_bits(trajopt.rate_matrix(free, xyz), trajopt.rate_matrix(fixed, xy))


@pytest.mark.parametrize("h", [60.0, 90.0, 150.0, 200.0])
@pytest.mark.parametrize(
    "opts",
    [{}, {"uav_link": "fspl"}, {"uav_link": "mixture", "antenna": "dipole"},
     {"backhaul": True, "backhaul_model": "rma", "antenna": "dipole"}],
    ids=lambda o: ",".join(o) or "default",
)  # fmt: skip
def test_every_link_takes_the_current_height(h: float, opts: dict[str, Any]) -> None:
    """At height h, the rates of a fixed-height scenario flown at h: Hata's h_b and the 3D
    distance, P.1410, the dipoles' angles and the backhaul all see h."""
    free = reference_scenario(altitude=ALT, **opts)
    fixed = reference_scenario(h_uav=h, **opts)
    xy = np.array([[0.0, 0.0], [500.0, 500.0], [300.0, 800.0]])
    xyz = np.column_stack([xy, np.full(len(xy), h)])
    assert same_bits(trajopt.rate_matrix(free, xyz), trajopt.rate_matrix(fixed, xy))


def test_heights_in_one_call_are_each_their_own() -> None:
    sc = reference_scenario(altitude=ALT, uav_link="mixture", antenna="dipole", backhaul=True)
    pts = np.array([[500.0, 500.0, 60.0], [500.0, 500.0, 140.0], [300.0, 800.0, 200.0]])
    together = trajopt.rate_matrix(sc, pts)
    alone = np.vstack([trajopt.rate_matrix(sc, p[None]) for p in pts])
    assert same_bits(together, alone)
    assert not np.array_equal(together[0], together[1])


def uma_los_probability_oracle(d2d: float, h: float) -> float:
    """TR 36.777 Table B-1 UMa-AV, 22.5 < h <= 100 m, typed from the table."""
    p1 = 4300.0 * math.log10(h) - 3800.0
    d1 = max(460.0 * math.log10(h) - 700.0, 18.0)
    if d2d <= d1:
        return 1.0
    return d1 / d2d + math.exp(-d2d / p1) * (1.0 - d1 / d2d)


@pytest.mark.parametrize("h", [23.0, 40.0, 60.0, 99.0, 100.0])
def test_uma_av_los_probability_is_the_table(h: float) -> None:
    d = np.array([0.0, 10.0, 17.9, 18.0, 50.0, 118.0, 200.0, 700.0, 1700.0])
    got = uma_av_los_probability(d, h)
    want = [uma_los_probability_oracle(float(x), h) for x in d]
    np.testing.assert_allclose(got, want, rtol=TOL["closed_form_rel"], atol=0)
    assert np.all(np.diff(got) <= 0) and got[0] == 1.0 and np.all((got > 0) & (got <= 1))


def test_uma_av_below_100_m_mixes_its_los_and_nlos_laws() -> None:
    sc = reference_scenario(backhaul=True)
    d = np.array([5.0, 80.0, 300.0, 900.0, 1600.0])
    h = np.array([[60.0], [99.0]])
    mixed = uma_av(d[None, :], sc.h_mbs, h, sc)
    d3 = np.sqrt(d**2 + (h - sc.h_mbs) ** 2)
    los = 28.0 + 22.0 * np.log10(d3) + 20.0 * np.log10(1.5)
    nlos = -17.5 + (46.0 - 7.0 * np.log10(h)) * np.log10(d3) + 20.0 * np.log10(40 * np.pi * 1.5 / 3)
    np.testing.assert_allclose(
        uma_av_nlos(d[None, :], sc.h_mbs, h, sc), nlos, rtol=TOL["closed_form_rel"]
    )
    p = np.array([[uma_los_probability_oracle(x, float(hh[0])) for x in d] for hh in h])
    want = -10 * np.log10(p * 10 ** (-los / 10) + (1 - p) * 10 ** (-nlos / 10))
    np.testing.assert_allclose(mixed, want, rtol=TOL["closed_form_rel"], atol=0)
    # above 100 m: line of sight, the fixed-height law bit for bit
    at_120 = uma_av(d[None, :], sc.h_mbs, np.array([[120.0]]), sc)[0]
    assert same_bits(uma_av(d, sc.h_mbs, 120.0, sc), at_120)


def test_the_scenario_key_round_trips_and_defaults() -> None:
    sc = reference_scenario(altitude={"min": 80})
    assert sc.altitude == Altitude(80.0, 200.0, 5.0, 20.0)
    assert sc.altitude.levels.tolist() == [80.0 + 20 * k for k in range(7)]
    back = Scenario.from_dict(sc.to_dict())
    assert back == sc and back.altitude == sc.altitude and hash(back) == hash(sc)
    assert "altitude" not in reference_scenario().to_dict()


@pytest.mark.parametrize(
    ("alt", "extra", "words"),
    [
        ({"min": 0}, {}, "altitude.min must be a finite number in (0, 10000] m"),
        ({"vz_max": -1}, {}, "altitude.vz_max must be a finite number in (0, 10000] m/s"),
        ({"spacing": "20"}, {}, "altitude.spacing must be a number"),
        ({"max": math.inf}, {}, "altitude.max must be a finite number"),
        ({"min": 150, "max": 100}, {}, "altitude.max must exceed altitude.min"),
        ({"spacing": 30}, {}, "altitude.spacing must divide max - min = 140 m"),
        ({"floor": 3}, {}, "unknown altitude key(s) 'floor'; valid: min, max, vz_max, spacing"),
        ({"min": 140}, {}, "h_uav (the start and destination height) must lie within"),
        ({"max": 260, "spacing": 20}, {}, "within [30, 200] m with uav_link = 'hata'"),
        ({"min": 20, "max": 120, "spacing": 20}, {"backhaul": True, "uav_link": "fspl"},
         "within (22.5, 300] m with backhaul_model = 'uma'"),
        ({"min": 40, "max": 120, "spacing": 20}, {"backhaul": True, "backhaul_model": "rma"},
         "within (40, 300] m with backhaul_model = 'rma'"),
        ({}, {"backhaul": True, "shadowing_seed": 1}, "shadowing_seed must be null with altitude"),
    ],
)  # fmt: skip
def test_bad_altitude_is_refused_naming_the_field(
    alt: dict[str, Any], extra: dict[str, Any], words: str
) -> None:
    with pytest.raises(ScenarioError) as err:
        reference_scenario(altitude={**ALT, **alt}, **extra)
    assert words in str(err.value)


def test_not_a_mapping_is_refused() -> None:
    with pytest.raises(ScenarioError, match="altitude must be null"):
        reference_scenario(altitude=[60, 200])


def test_a_height_outside_the_link_range_is_refused_at_the_rates() -> None:
    sc = reference_scenario(altitude=ALT)
    with pytest.raises(
        TrajoptError, match=r"positions\[1\] has height 250.0 m, outside \[30, 200\]"
    ):
        trajopt.rate_matrix(sc, [[0.0, 0.0, 120.0], [0.0, 0.0, 250.0]])
    with pytest.raises(TrajoptError, match=r"shape \(P, 3\) \(x, y, h\) with altitude"):
        trajopt.rate_matrix(sc, [[0.0, 0.0]])
    with pytest.raises(TrajoptError, match=r"shape \(P, 2\)"):
        trajopt.rate_matrix(reference_scenario(), [[0.0, 0.0, 120.0]])


def test_backhaul_below_100_m_is_uma_avs_mixed_law() -> None:
    """The relay's MBS -> UAV powers at 60 m come from the mixed law, at 120 m the LoS one."""
    sc = reference_scenario(altitude=ALT, backhaul=True)
    ch = trajopt.channel_for(sc)
    pts = np.array([[500.0, 500.0, 60.0], [500.0, 500.0, 120.0]])
    s = ch.backhaul_power(pts)
    horiz = np.linalg.norm(sc.mbs - pts[0, :2], axis=1)
    law = BACKHAUL_LINKS["uma"]
    for row, h in zip(s, (60.0, 120.0), strict=True):
        want = 10 ** ((sc.p_mbs_dbm - law(horiz, sc.h_mbs, np.float64(h), sc)) / 10)
        np.testing.assert_allclose(row, want, rtol=TOL["closed_form_rel"])
