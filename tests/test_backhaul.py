"""The UAV as a two-hop AF relay (docs/model.md, *Backhaul*): AF bounds, the relay rule, the
shares, shadowing, and every option against a loop-by-loop oracle written from docs/model.md."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from problems import hata_oracle_db, random_scenario, reference_scenario
from tolerances import TOL

from trajopt.model.backhaul import (
    AF_FORMS,
    SHARE_RULES,
    af_exact,
    af_paper,
    backhaul_sir,
)
from trajopt.model.channel import CHANNELS, Channel, RelayChannel, channel_for, shadowing_sigma_db
from trajopt.model.scenario import Scenario

SLACK = TOL["sir_rel"]
HAND = TOL["closed_form_rel"]
HYP = settings(max_examples=25, deadline=None)

sirs = st.floats(1e-6, 1e6)


# ---------------------------------------------------------------- AF forms
@settings(max_examples=200, deadline=None)
@given(a=sirs, b=sirs)
def test_af_bounds(a: float, b: float) -> None:
    """Paper form <= twice the weaker hop; exact form <= the weaker hop, and <= the paper form."""
    ga, gb = np.array([a]), np.array([b])
    paper = float(af_paper(ga, gb)[0])
    exact = float(af_exact(ga, gb)[0])
    weaker = min(a, b)
    assert 0.0 < paper <= 2.0 * weaker * (1 + SLACK)
    assert 0.0 < exact <= weaker * (1 + SLACK)
    assert exact <= paper * (1 + SLACK)
    # The closed forms as docs/model.md writes them.
    assert paper == pytest.approx(2 * a * b / (a + b), rel=HAND)
    assert exact == pytest.approx(a * b / (a + b + 1), rel=HAND)


def test_af_equal_hops_and_single_mbs() -> None:
    """Equal hops: the paper form is the hop's SIR (harmonic mean); gamma_bh = inf (one MBS):
    the paper form is 2 gamma_acc and the exact one gamma_acc."""
    g = np.array([3.0])
    assert float(af_paper(g, g)[0]) == pytest.approx(3.0, rel=HAND)
    assert float(af_exact(g, g)[0]) == pytest.approx(9.0 / 7.0, rel=HAND)
    inf = np.array([np.inf])
    assert float(af_paper(inf, g)[0]) == pytest.approx(6.0, rel=HAND)
    assert float(af_exact(inf, g)[0]) == pytest.approx(3.0, rel=HAND)


def test_registries_match_scenario() -> None:
    assert set(AF_FORMS) == {"paper", "exact"}
    assert set(SHARE_RULES) == {"default", "backhaul_limited"}
    assert CHANNELS[False] is Channel and CHANNELS[True] is RelayChannel


def test_backhaul_sir_by_hand() -> None:
    s = np.array([[1.0, 4.0, 2.0], [3.0, 3.0, 1.0]])
    m, g = backhaul_sir(s)
    np.testing.assert_array_equal(m, [1, 0])  # ties go to the lowest index
    np.testing.assert_allclose(g, [4.0 / 3.0, 3.0 / 4.0], rtol=HAND)
    m1, g1 = backhaul_sir(np.array([[5.0]]))
    assert m1[0] == 0 and g1[0] == np.inf


# ---------------------------------------------------------------- oracle
def _hata(d_m: float, hb: float, hm: float, f: float) -> float:
    return float(hata_oracle_db(d_m, hb, hm, f))


def _uav_loss(sc: Scenario, r_m: float) -> float:
    d = math.hypot(r_m, sc.h_uav - sc.h_ue)
    f = sc.carrier_mhz
    if sc.uav_link == "hata":
        return _hata(d, sc.h_uav, sc.h_ue, f)
    if sc.uav_link == "fspl":
        return 20 * math.log10(d) + 20 * math.log10(f) - 27.55
    m = math.floor(r_m / 1000 * math.sqrt(sc.los_alpha * sc.los_beta) - 1)
    tau = 1.0
    for n in range(m + 1):
        h = sc.h_uav - (n + 0.5) * (sc.h_uav - sc.h_ue) / (m + 1)
        tau *= 1 - math.exp(-(h**2) / (2 * sc.los_gamma**2))
    g = tau * d**-sc.alpha_los + (1 - tau) * d**-sc.alpha_nlos
    return 20 * math.log10(4 * math.pi * f * 1e6 / 299_792_458) - 10 * math.log10(g)


def _bh_loss(sc: Scenario, r_m: float) -> float:
    d = math.hypot(r_m, sc.h_uav - sc.h_mbs)
    fg = sc.carrier_mhz / 1000
    if sc.backhaul_model == "uma":
        return 28.0 + 22 * math.log10(d) + 20 * math.log10(fg)
    slope = max(23.9 - 1.8 * math.log10(sc.h_uav), 20.0)
    return slope * math.log10(d) + 20 * math.log10(40 * math.pi * fg / 3)


def _gain_db(sc: Scenario, dx: float, dy: float, dz: float) -> float:
    """Transmitter-side crossed-dipole gain from elevation e and azimuth p (acos of each axis)."""
    if sc.antenna == "omni":
        return 0.0
    e = math.atan2(dz, math.hypot(dx, dy))
    p = math.atan2(dy, dx)

    def f(theta: float) -> float:
        s = math.sin(theta)
        return 0.0 if abs(s) < 1e-12 else math.cos(math.pi / 2 * math.cos(theta)) / s

    tz = math.acos(max(-1.0, min(1.0, math.sin(e))))
    ty = math.acos(max(-1.0, min(1.0, math.cos(e) * math.sin(p))))
    return 10 * math.log10(1.64 * (f(tz) ** 2 + f(ty) ** 2) / 2)


def oracle_rates(sc: Scenario, pos: tuple[float, float]) -> tuple[list[float], list[bool]]:
    """Backhaul-mode rates of every UE for one UAV position, loop by loop from docs/model.md."""
    M, K = sc.n_mbs, sc.n_ue
    ux, uy = pos
    s_mk = [[0.0] * M for _ in range(K)]
    s_uk = [0.0] * K
    for k in range(K):
        x, y = sc.ue[k]
        for m in range(M):
            mx, my = sc.mbs[m]
            loss = _hata(math.hypot(math.hypot(x - mx, y - my), sc.h_mbs - sc.h_ue), sc.h_mbs,
                         sc.h_ue, sc.carrier_mhz)  # fmt: skip
            g = _gain_db(sc, x - mx, y - my, sc.h_ue - sc.h_mbs)
            s_mk[k][m] = 10 ** ((sc.p_mbs_dbm - loss + g) / 10)
        loss = _uav_loss(sc, math.hypot(x - ux, y - uy))
        g = _gain_db(sc, x - ux, y - uy, sc.h_ue - sc.h_uav)
        s_uk[k] = 10 ** ((sc.p_uav_dbm - loss + g) / 10)
    s_bh = []
    for m in range(M):
        mx, my = sc.mbs[m]
        loss = _bh_loss(sc, math.hypot(ux - mx, uy - my))
        g = _gain_db(sc, ux - mx, uy - my, sc.h_uav - sc.h_mbs)
        g_rx = _gain_db(sc, mx - ux, my - uy, sc.h_mbs - sc.h_uav)
        s_bh.append(10 ** ((sc.p_mbs_dbm - loss + g + g_rx) / 10))
    m_star = max(range(M), key=lambda j: (s_bh[j], -j))
    others = sum(s_bh[j] for j in range(M) if j != m_star)
    gamma_bh = math.inf if others == 0 else s_bh[m_star] / others
    relayed, sir, best = [], [], []
    for k in range(K):
        b = max(range(M), key=lambda j: (s_mk[k][j], -j))
        direct = s_mk[k][b] / (sum(s_mk[k][j] for j in range(M) if j != b) + s_uk[k])
        acc = s_uk[k] / sum(s_mk[k])
        if sc.af == "paper":
            e2e = 2 * acc if math.isinf(gamma_bh) else 2 * gamma_bh * acc / (gamma_bh + acc)
        else:
            e2e = acc if math.isinf(gamma_bh) else gamma_bh * acc / (gamma_bh + acc + 1)
        relayed.append(e2e > direct)
        sir.append(e2e if e2e > direct else direct)
        best.append(b)
    n_rel = sum(relayed)
    n_cell = [sum(1 for k in range(K) if not relayed[k] and best[k] == m) for m in range(M)]
    n_cell[m_star] += 1  # the UAV's command-and-control slot
    rates = []
    for k in range(K):
        if relayed[k]:
            div = n_rel if sc.relay_share == "default" else n_cell[m_star] * n_rel
        else:
            div = n_cell[best[k]]
        rates.append(math.log2(1 + sir[k]) / div)
    return rates, relayed


relay_networks = st.builds(
    lambda seed, m, k, link, ant, model, af, share: random_scenario(
        seed,
        m,
        k,
        backhaul=True,
        uav_link=link,
        antenna=ant,
        backhaul_model=model,
        af=af,
        relay_share=share,
    ),
    st.integers(0, 2**31 - 1),
    st.integers(1, 5),
    st.integers(1, 40),
    st.sampled_from(["hata", "fspl", "mixture"]),
    st.sampled_from(["omni", "dipole"]),
    st.sampled_from(["uma", "rma"]),
    st.sampled_from(["paper", "exact"]),
    st.sampled_from(["default", "backhaul_limited"]),
)
uav_positions = st.lists(
    st.tuples(st.floats(-100.0, 1100.0), st.floats(-100.0, 1100.0)), min_size=1, max_size=4
)


@HYP
@given(sc=relay_networks, pos=uav_positions)
def test_relay_rates_match_oracle(sc: Scenario, pos: list[tuple[float, float]]) -> None:
    ch = RelayChannel(sc)
    rates = ch.rates(np.asarray(pos))
    st_ = ch.relay_state(np.asarray(pos))
    for p, xy in enumerate(pos):
        want, relayed = oracle_rates(sc, xy)
        np.testing.assert_allclose(rates[p], want, rtol=1e-9, atol=0)
        np.testing.assert_array_equal(st_.relayed[p], relayed)


@HYP
@given(sc=relay_networks, pos=uav_positions)
def test_relay_rule_and_shares(sc: Scenario, pos: list[tuple[float, float]]) -> None:
    """Relayed iff the end-to-end SIR beats the direct one; the UAV holds one slot of m*;
    the direct UEs of each MBS and the relayed UEs each share one unit of time."""
    ch = RelayChannel(sc)
    s = ch.relay_state(np.asarray(pos))
    m = sc.n_mbs
    assert np.all(s.gamma_e2e[s.relayed] > s.direct[s.relayed])
    assert np.all(s.gamma_e2e[~s.relayed] <= s.direct[~s.relayed])
    np.testing.assert_array_equal(s.sir, np.maximum(s.direct, np.where(s.relayed, s.gamma_e2e, 0)))
    np.testing.assert_array_equal(s.serving[s.relayed], m)
    for p in range(len(pos)):
        rel = s.relayed[p]
        assert s.n_relayed[p] == rel.sum()
        for j in range(m):
            direct_j = (~rel) & (s.serving[p] == j)
            n_j = int(direct_j.sum())
            slot = int(j == s.m_star[p])  # the UAV's slot at its MBS
            # round robin over the direct UEs of MBS j and, at m*, the UAV
            np.testing.assert_array_equal(s.divisor[p, direct_j], n_j + slot)
            if n_j:
                used = float(np.sum(1.0 / s.divisor[p, direct_j]))
                assert used == pytest.approx(n_j / (n_j + slot), rel=1e-12)
        if rel.any():
            share = np.sum(1.0 / s.divisor[p, rel])
            n_cell_mstar = 1 + np.sum((~rel) & (s.serving[p] == s.m_star[p]))
            want = 1.0 if sc.relay_share == "default" else 1.0 / n_cell_mstar
            assert share == pytest.approx(want, rel=1e-12)


@HYP
@given(sc=relay_networks, pos=uav_positions)
def test_relay_rates_positive_finite(sc: Scenario, pos: list[tuple[float, float]]) -> None:
    r = channel_for(sc).rates(np.asarray(pos))
    assert r.shape == (len(pos), sc.n_ue)
    assert np.all(np.isfinite(r) & (r > 0))


def test_uav_slot_taken_even_when_relaying_nobody() -> None:
    """A UAV far from every UE relays nobody, yet the UEs of m* share their MBS with it."""
    sc = Scenario(mbs=[[0.0, 0.0], [1000.0, 1000.0]], ue=[[10.0, 10.0], [20.0, 0.0]], backhaul=True)
    s = RelayChannel(sc).relay_state(np.array([[-100.0, -100.0]]))
    assert not s.relayed.any() and s.m_star[0] == 0
    np.testing.assert_array_equal(s.divisor[0], [3, 3])  # two UEs + the UAV
    s2 = RelayChannel(sc).relay_state(np.array([[1100.0, 1100.0]]))
    assert not s2.relayed.any() and s2.m_star[0] == 1
    np.testing.assert_array_equal(s2.divisor[0], [2, 2])


def test_ue_under_uav_far_from_mbss_is_relayed() -> None:
    """A UE under the UAV, its MBS far away: the relay beats the direct link."""
    sc = Scenario(mbs=[[0.0, 0.0], [1000.0, 0.0]], ue=[[500.0, 1000.0]], backhaul=True)
    s = RelayChannel(sc).relay_state(np.array([[500.0, 1000.0]]))
    assert s.relayed[0, 0] and s.serving[0, 0] == 2
    assert s.sir[0, 0] > s.direct[0, 0]


def test_backhaul_limited_never_beats_default() -> None:
    sc = reference_scenario(backhaul=True)
    pos = np.array([[x, y] for x in range(-100, 1101, 200) for y in range(-100, 1101, 200)], float)
    r_def = channel_for(sc).rates(pos)
    r_lim = channel_for(sc.replace(relay_share="backhaul_limited")).rates(pos)
    assert np.all(r_lim <= r_def)
    assert np.any(r_lim < r_def)


# ---------------------------------------------------------------- shadowing
def test_shadowing_is_off_by_default_and_seeded_when_on() -> None:
    sc = reference_scenario(backhaul=True)
    np.testing.assert_array_equal(RelayChannel(sc).shadowing_db, 0.0)
    a = RelayChannel(sc.replace(shadowing_seed=1)).shadowing_db
    b = RelayChannel(sc.replace(shadowing_seed=1)).shadowing_db
    c = RelayChannel(sc.replace(shadowing_seed=2)).shadowing_db
    np.testing.assert_array_equal(a, b)
    assert a.shape == (sc.n_mbs,) and not np.array_equal(a, c)


def test_shadowing_shifts_the_backhaul_power_by_its_draw() -> None:
    sc = reference_scenario(backhaul=True)
    pos = np.array([[0.0, 0.0], [700.0, 300.0]])
    plain = RelayChannel(sc).backhaul_power(pos)
    ch = RelayChannel(sc.replace(shadowing_seed=5))
    np.testing.assert_allclose(
        ch.backhaul_power(pos), plain * 10.0 ** (-ch.shadowing_db / 10.0), rtol=HAND
    )
    # Shadowing acts only on MBS -> UAV: the downlink powers are unchanged.
    np.testing.assert_array_equal(ch.uav_power(pos), RelayChannel(sc).uav_power(pos))


@pytest.mark.parametrize("model", ["uma", "rma"])
def test_shadowing_spread_is_table_b3_sigma(model: str) -> None:
    """Over 4000 MBSs the draws have mean ~0 and the Table B-3 standard deviation."""
    rng = np.random.default_rng(11)
    mbs = rng.uniform(0, 1000, size=(4000, 2))
    sc = Scenario(mbs=mbs, ue=[[500.0, 500.0]], backhaul=True, backhaul_model=model,
                  shadowing_seed=3)  # fmt: skip
    x = RelayChannel(sc).shadowing_db
    sigma = shadowing_sigma_db(model, sc.h_uav)
    assert abs(x.mean()) < 4 * sigma / math.sqrt(x.size)
    assert x.std() == pytest.approx(sigma, rel=0.05)
