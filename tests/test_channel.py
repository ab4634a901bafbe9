"""Path loss, association, SIR and round-robin rates (docs/model.md) against closed forms,
the reference vectors and an independent brute-force implementation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from problems import hata_oracle_db, random_scenario, reference_scenario, reference_values
from tolerances import TOL

import trajopt
from trajopt.errors import ScenarioError
from trajopt.model.channel import UAV_LINKS, Channel, channel_for, fspl, hata_suburban, rate_matrix
from trajopt.model.scenario import Scenario

HYP = settings(max_examples=25, deadline=None)
REL = TOL["reference_rel"]


# ---------------------------------------------------------------- path loss by hand
def _horizontal_for_3d(d_m: float, h_tx: float, h_rx: float) -> float:
    return math.sqrt(d_m**2 - (h_tx - h_rx) ** 2)


def test_hata_suburban_by_hand_at_1km() -> None:
    """f = 1500 MHz, h_b = 30 m, h_m = 2 m, d = 1 km: log d = 0, so the distance term vanishes."""
    lf = math.log10(1500.0)
    a_hm = (1.1 * lf - 0.7) * 2.0 - (1.56 * lf - 0.8)
    urban = 69.55 + 26.16 * lf - 13.82 * math.log10(30.0) - a_hm
    expected = urban - 2.0 * math.log10(1500.0 / 28.0) ** 2 - 5.4
    # Worked out on paper: log f = 3.17609, a(h_m) = 1.43270, urban part
    # 69.55 + 83.08664 - 20.41382 - 1.43270 = 130.79003, minus 2 (1.72893)^2 = 5.97842
    # and 5.4 gives 119.41161 dB.
    assert expected == pytest.approx(119.41161, abs=1e-5)
    sc = reference_scenario()
    got = hata_suburban(np.array([_horizontal_for_3d(1000.0, 30.0, 2.0)]), 30.0, 2.0, sc)
    assert got.shape == (1,)
    assert got[0] == pytest.approx(expected, rel=TOL["closed_form_rel"])


def test_hata_distance_slope() -> None:
    """A decade of distance adds 44.9 - 6.55 log h_b dB (h_b = 120 m for the UAV)."""
    sc = reference_scenario()
    h = np.array([_horizontal_for_3d(d, 120.0, 2.0) for d in (1000.0, 10000.0)])
    loss = hata_suburban(h, 120.0, 2.0, sc)
    slope = 44.9 - 6.55 * math.log10(120.0)
    assert loss[1] - loss[0] == pytest.approx(slope, rel=1e-9)


def test_fspl_by_hand_at_1km() -> None:
    # 20 log10(1000) + 20 log10(1500) - 27.55 = 60 + 63.52182518 - 27.55
    expected = 60.0 + 20.0 * math.log10(1500.0) - 27.55
    assert expected == pytest.approx(95.97182518, abs=1e-7)
    sc = reference_scenario()
    got = fspl(np.array([_horizontal_for_3d(1000.0, 120.0, 2.0)]), 120.0, 2.0, sc)
    assert got[0] == pytest.approx(expected, rel=TOL["closed_form_rel"])


@pytest.mark.parametrize(
    ("key", "model", "h_tx"),
    [
        ("hata_mbs_to_ue", hata_suburban, 30.0),
        ("hata_uav_to_ue", hata_suburban, 120.0),
        ("fspl_uav_to_ue", fspl, 120.0),
    ],
)
def test_path_loss_reference_vectors(key: str, model: object, h_tx: float) -> None:
    ref = reference_values()["path_loss"]
    h = np.asarray(ref["horizontal_m"], dtype=float)
    got = model(h, h_tx, 2.0, reference_scenario())  # type: ignore[operator]
    np.testing.assert_allclose(got, ref[key], rtol=REL, atol=0.0)


def test_path_loss_broadcasts_over_shapes() -> None:
    sc = reference_scenario()
    h = np.arange(12.0).reshape(3, 4) * 100.0
    for model in (hata_suburban, fspl):
        out = model(h, 120.0, 2.0, sc)
        assert out.shape == (3, 4)
        np.testing.assert_allclose(out.ravel(), model(h.ravel(), 120.0, 2.0, sc), rtol=0, atol=0)


def test_a_link_a_user_registers_is_a_scenario_choice(monkeypatch: pytest.MonkeyPatch) -> None:
    """The scenario reads the registry when it is made, not when trajopt was imported."""
    assert set(UAV_LINKS) >= {"hata", "fspl"}
    with pytest.raises(ScenarioError, match="uav_link must be one of"):
        trajopt.make_scenario(0, uav_link="hata-copy")
    monkeypatch.setitem(UAV_LINKS, "hata-copy", UAV_LINKS["hata"])
    mine = trajopt.solve(trajopt.make_scenario(0, uav_link="hata-copy"), "dp")
    assert mine.objective == trajopt.solve(trajopt.make_scenario(0), "dp").objective


# ---------------------------------------------------------------- reference rates
@pytest.mark.parametrize(("case", "link"), [("omni-hata", "hata"), ("fspl", "fspl")])
def test_rates_at_reference_positions(case: str, link: str) -> None:
    ref = reference_values()["network_results"][case]["rates_at_positions"]
    sc = reference_scenario(uav_link=link)
    rates = Channel(sc).rates(np.asarray(ref["positions"], dtype=float))
    assert rates.shape == (3, 100)
    np.testing.assert_allclose(rates.sum(axis=1), ref["sum_rate"], rtol=REL, atol=0)
    np.testing.assert_allclose(rates.min(axis=1), ref["min_rate"], rtol=REL, atol=0)
    np.testing.assert_allclose(np.log10(rates).sum(axis=1), ref["pf"], rtol=REL, atol=0)


def test_rates_of_one_position_match_batch() -> None:
    sc = reference_scenario()
    ch = Channel(sc)
    pos = np.array([[0.0, 0.0], [500.0, 500.0], [300.0, 800.0]])
    batch = ch.rates(pos)
    for p in range(3):
        np.testing.assert_allclose(ch.rates(pos[p]), batch[p : p + 1], rtol=1e-14, atol=0)
    np.testing.assert_allclose(rate_matrix(sc, pos), batch, rtol=1e-14, atol=0)


def test_channel_for_is_cached_per_scenario() -> None:
    a = reference_scenario()
    assert channel_for(a) is channel_for(reference_scenario())
    assert channel_for(a) is not channel_for(a.replace(uav_link="fspl"))


# ---------------------------------------------------------------- independent oracle
def brute_rates(sc: Scenario, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rates and serving transmitters from docs/model.md, written without trajopt.model.channel.

    Transmitters 0..M-1 are MBSs, M is the UAV. For each position and UE, the
    strongest transmitter serves (first index on ties); SIR = S_i / sum_{j != i} S_j;
    rate = log2(1 + SIR) / (number of UEs sharing the transmitter).
    """
    f = sc.carrier_mhz

    def hata(d_m: np.ndarray, hb: float, hm: float) -> np.ndarray:
        return hata_oracle_db(d_m, hb, hm, f)

    def free(d_m: np.ndarray, hb: float, hm: float) -> np.ndarray:
        return 20 * np.log10(d_m) + 20 * math.log10(f) - 27.55

    uav_model = {"hata": hata, "fspl": free}[sc.uav_link]
    M, K = sc.n_mbs, sc.n_ue
    rates = np.empty((len(positions), K))
    serving = np.empty((len(positions), K), dtype=int)
    for p, pos in enumerate(positions):
        s = np.empty((K, M + 1))
        for m in range(M):
            d = np.sqrt(np.sum((sc.ue - sc.mbs[m]) ** 2, axis=1) + (sc.h_mbs - sc.h_ue) ** 2)
            s[:, m] = 10 ** ((sc.p_mbs_dbm - hata(d, sc.h_mbs, sc.h_ue)) / 10)
        d = np.sqrt(np.sum((sc.ue - pos) ** 2, axis=1) + (sc.h_uav - sc.h_ue) ** 2)
        s[:, M] = 10 ** ((sc.p_uav_dbm - uav_model(d, sc.h_uav, sc.h_ue)) / 10)
        best = np.argmax(s, axis=1)
        for k in range(K):
            interference = sum(s[k, j] for j in range(M + 1) if j != best[k])
            sir = s[k, best[k]] / interference
            rates[p, k] = math.log2(1 + sir) / np.count_nonzero(best == best[k])
        serving[p] = best
    return rates, serving


networks = st.builds(
    lambda seed, m, k, link: random_scenario(seed, m, k, uav_link=link),
    st.integers(0, 2**31 - 1),
    st.integers(1, 6),
    st.integers(1, 60),
    st.sampled_from(["hata", "fspl"]),
)
positions = st.lists(
    st.tuples(st.floats(-100.0, 1100.0), st.floats(-100.0, 1100.0)), min_size=1, max_size=5
).map(lambda ps: np.asarray(ps, dtype=float))


@HYP
@given(sc=networks, pos=positions)
def test_rates_match_brute_force(sc: Scenario, pos: np.ndarray) -> None:
    ch = Channel(sc)
    serving, _sir, _n_cell = ch.link_state(pos)
    want_rates, want_serving = brute_rates(sc, pos)
    # Exact ties (probability zero here) would be the only way the two could differ.
    np.testing.assert_array_equal(serving, want_serving)
    np.testing.assert_allclose(ch.rates(pos), want_rates, rtol=1e-9, atol=0)


@HYP
@given(sc=networks, pos=positions)
def test_rates_positive_finite_and_cells_sum_to_k(sc: Scenario, pos: np.ndarray) -> None:
    ch = Channel(sc)
    rates = ch.rates(pos)
    assert rates.shape == (len(pos), sc.n_ue)
    assert np.all(np.isfinite(rates)) and np.all(rates > 0)
    serving, sir, n_cell = ch.link_state(pos)
    assert serving.shape == sir.shape == n_cell.shape == (len(pos), sc.n_ue)
    assert np.all((serving >= 0) & (serving <= sc.n_mbs))
    assert np.all(np.isfinite(sir)) and np.all(sir > 0)
    for p in range(len(pos)):
        counts = np.bincount(serving[p], minlength=sc.n_mbs + 1)
        assert counts.sum() == sc.n_ue  # every UE in exactly one cell
        np.testing.assert_array_equal(n_cell[p], counts[serving[p]])
        # Sum over UEs of 1/N_cell is the number of non-empty cells.
        assert np.sum(1.0 / n_cell[p]) == pytest.approx(np.count_nonzero(counts), rel=1e-12)


@HYP
@given(
    sc=networks,
    angle=st.floats(0.0, 2 * math.pi),
    dist=st.floats(1e6, 1e7),
)
def test_far_uav_serves_nobody_but_interferes(sc: Scenario, angle: float, dist: float) -> None:
    """A UAV 1000+ km away loses every UE to an MBS."""
    ch = Channel(sc)
    pos = np.array([[500.0 + dist * math.cos(angle), 500.0 + dist * math.sin(angle)]])
    serving, _sir, n_cell = ch.link_state(pos)
    assert np.all(serving < sc.n_mbs)
    assert np.all(n_cell[0] == np.bincount(serving[0], minlength=sc.n_mbs)[serving[0]])
    assert np.all(np.isfinite(ch.rates(pos)))


@pytest.mark.parametrize("link", ["hata", "fspl"])
def test_uav_always_transmits(link: str) -> None:
    """One MBS and a UAV serving nobody: the UAV alone makes the UE's SIR finite."""
    sc = Scenario(mbs=[[500.0, 500.0]], ue=[[450.0, 520.0], [900.0, 100.0]], uav_link=link)
    ch = Channel(sc)
    pos = np.array([[-100.0, 1100.0]])
    serving, sir, _ = ch.link_state(pos)
    np.testing.assert_array_equal(serving, [[0, 0]])
    np.testing.assert_allclose(sir[0], ch.s_mbs[:, 0] / ch.uav_power(pos)[0], rtol=1e-12)


@pytest.mark.parametrize("link", ["hata", "fspl"])
def test_uav_at_corner_with_tiny_power_serves_nobody(link: str) -> None:
    sc = reference_scenario(uav_link=link, p_uav_dbm=-90.0)
    serving, _, _ = Channel(sc).link_state(np.array([[1100.0, 1100.0], [500.0, 500.0]]))
    assert np.all(serving < sc.n_mbs)


@HYP
@given(
    seed=st.integers(0, 2**31 - 1),
    n_mbs=st.integers(1, 5),
    n_ue=st.integers(1, 30),
    link=st.sampled_from(["hata", "fspl"]),
    k=st.integers(0, 29),
)
def test_ue_under_uav_with_far_mbss_is_served_by_uav(
    seed: int, n_mbs: int, n_ue: int, link: str, k: int
) -> None:
    """UEs in [0, 1000]^2, every MBS 10-20 km away: the UAV right above UE k serves it."""
    rng = np.random.default_rng(seed)
    ue = rng.uniform(0.0, 1000.0, size=(n_ue, 2))
    mbs = rng.uniform(10_000.0, 20_000.0, size=(n_mbs, 2))
    sc = Scenario(
        mbs=mbs,
        ue=ue,
        ue_square=(0.0, 20_000.0),
        flight_square=(-100.0, 20_100.0),
        uav_link=link,
    )
    k = k % n_ue
    ch = Channel(sc)
    serving, sir, n_cell = ch.link_state(ue[k])
    assert serving[0, k] == sc.n_mbs
    served = serving[0] == sc.n_mbs
    assert n_cell[0, k] == np.count_nonzero(served)
    rate = ch.rates(ue[k])[0, k]
    assert rate == pytest.approx(math.log2(1.0 + sir[0, k]) / np.count_nonzero(served), rel=1e-12)


def test_single_ue_single_mbs_rate_by_hand() -> None:
    """K = 1, M = 1: the UE's rate is log2(1 + S_mbs / S_uav) when the MBS serves."""
    sc = Scenario(mbs=[[0.0, 0.0]], ue=[[100.0, 0.0]])
    ch = Channel(sc)
    pos = np.array([[900.0, 900.0]])
    h_mbs = math.hypot(100.0, 0.0)
    s_mbs = 10 ** ((46.0 - float(hata_suburban(np.array([h_mbs]), 30.0, 2.0, sc)[0])) / 10)
    h_uav = math.hypot(800.0, 900.0)
    s_uav = 10 ** ((30.0 - float(hata_suburban(np.array([h_uav]), 120.0, 2.0, sc)[0])) / 10)
    assert s_mbs > s_uav
    assert ch.rates(pos)[0, 0] == pytest.approx(math.log2(1 + s_mbs / s_uav), rel=1e-12)
    np.testing.assert_allclose(ch.uav_power(pos), [[s_uav]], rtol=1e-12)
    np.testing.assert_allclose(ch.s_mbs, [[s_mbs]], rtol=1e-12)


# ---------------------------------------------------------------- ties
def test_tie_between_mbss_goes_to_lowest_index() -> None:
    """A UE exactly halfway between two MBSs (equal distances to the bit) joins MBS 0."""
    sc = Scenario(mbs=[[400.0, 500.0], [600.0, 500.0]], ue=[[500.0, 500.0], [500.0, 700.0]])
    ch = Channel(sc)
    assert ch.s_mbs[0, 0] == ch.s_mbs[0, 1] and ch.s_mbs[1, 0] == ch.s_mbs[1, 1]
    np.testing.assert_array_equal(ch.best_mbs, [0, 0])
    serving, _, n_cell = ch.link_state(np.array([[1100.0, -100.0]]))
    np.testing.assert_array_equal(serving, [[0, 0]])
    np.testing.assert_array_equal(n_cell, [[2, 2]])


def test_tie_between_mbs_and_uav_goes_to_the_mbs() -> None:
    """UAV with the MBS's height, power and model, right above MBS 0: equal powers, MBS wins."""
    sc = Scenario(
        mbs=[[300.0, 300.0], [900.0, 900.0]],
        ue=[[350.0, 320.0], [250.0, 200.0], [880.0, 950.0]],
        h_uav=30.0,
        p_uav_dbm=46.0,
        uav_link="hata",
    )
    ch = Channel(sc)
    pos = np.array([[300.0, 300.0]])
    s_uav = ch.uav_power(pos)[0]
    assert np.array_equal(s_uav[:2], ch.s_mbs[:2, 0])  # the constructed tie is exact
    serving, sir, _n_cell = ch.link_state(pos)
    np.testing.assert_array_equal(serving, [[0, 0, 1]])
    # The tied UAV is an interferer as strong as the server: SIR <= 1.
    assert np.all(sir[0, :2] <= 1.0)
