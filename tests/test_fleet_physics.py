"""Several UAVs serving one network (docs/model.md, *Several UAVs*): the rates against the
independent reference vectors of ``beyond.json`` and against a per-UE loop typed here from
the formulas, the one-UAV reduction bit for bit, and the exact evaluation of a fleet."""

from __future__ import annotations

import math

import numpy as np
import pytest
from problems import random_scenario, reference_beyond, reference_scenario
from tolerances import TOL, same_bits

import trajopt
from trajopt.model.channel import Channel, RelayChannel, channel_for
from trajopt.model.fleet_channel import FleetChannel
from trajopt.motion.energy import ROTARY_WING
from trajopt.motion.fleet_path import FleetPath
from trajopt.motion.trajectory import PiecewiseLinear
from trajopt.problem.objectives import get_objective

TWO = [
    {"start": [0.0, 0.0], "destination": [1000.0, 1000.0]},
    {"start": [1000.0, 0.0], "destination": [0.0, 1000.0]},
]


# ---------------------------------------------------------------------------- the oracle
def _hata(d3_m: float, hb: float, hm: float, f: float) -> float:
    """Okumura-Hata suburban [dB], docs/model.md, typed in plain floats."""
    lf = math.log10(f)
    a = (1.1 * lf - 0.7) * hm - (1.56 * lf - 0.8)
    return (69.55 + 26.16 * lf - 13.82 * math.log10(hb) - a
            + (44.9 - 6.55 * math.log10(hb)) * math.log10(d3_m / 1000.0)
            - 2 * math.log10(f / 28) ** 2 - 5.4)  # fmt: skip


def _mw(p_dbm: float, loss_db: float) -> float:
    return 10.0 ** ((p_dbm - loss_db) / 10.0)


def _d3(a: list[float], b: list[float], dh: float) -> float:
    return math.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + dh * dh)


def _first_max(values: list[float]) -> int:
    best = 0
    for i, v in enumerate(values):
        if v > values[best]:
            best = i
    return best


def oracle_rates(sc: trajopt.Scenario, fleet: list[list[float]]) -> list[float]:
    """Every UE's round-robin rate with the UAVs at ``fleet`` (``U`` positions), one UE at a
    time: Hata on MBS -> UE and UAV -> UE, omni antennas, UMa-AV backhaul."""
    f, mbs, ues = sc.carrier_mhz, sc.mbs.tolist(), sc.ue.tolist()
    n_m, n_u = len(mbs), len(fleet)
    s_m = [[_mw(sc.p_mbs_dbm, _hata(_d3(k, m, sc.h_mbs - sc.h_ue), sc.h_mbs, sc.h_ue, f))
            for m in mbs] for k in ues]  # fmt: skip
    s_u = [[_mw(sc.p_uav_dbm, _hata(_d3(k, u, sc.h_uav - sc.h_ue), sc.h_uav, sc.h_ue, f))
            for u in fleet] for k in ues]  # fmt: skip
    if not sc.backhaul:
        serving, sir = [], []
        for k in range(len(ues)):
            powers = s_m[k] + s_u[k]  # MBSs first, then the UAVs in order
            i = _first_max(powers)
            serving.append(i)
            sir.append(powers[i] / sum(p for j, p in enumerate(powers) if j != i))
        return [math.log2(1 + sir[k]) / serving.count(serving[k]) for k in range(len(ues))]
    # each UAV relays its own strongest MBS over UMa-AV (line of sight at 120 m)
    f_ghz = f / 1000.0
    m_star, g_bh = [], []
    for u in fleet:
        s_bh = [_mw(sc.p_mbs_dbm, 28.0 + 22 * math.log10(_d3(m, u, sc.h_uav - sc.h_mbs))
                    + 20 * math.log10(f_ghz)) for m in mbs]  # fmt: skip
        ms = _first_max(s_bh)
        m_star.append(ms)
        others = sum(p for j, p in enumerate(s_bh) if j != ms)
        g_bh.append(s_bh[ms] / others if others else math.inf)
    choice, sir = [], []
    for k in range(len(ues)):
        best = _first_max(s_m[k])
        direct = s_m[k][best] / (sum(p for j, p in enumerate(s_m[k]) if j != best) + sum(s_u[k]))
        e2e = []
        for u in range(n_u):
            acc = s_u[k][u] / (sum(s_m[k]) + sum(p for v, p in enumerate(s_u[k]) if v != u))
            if sc.af == "paper":
                e2e.append(2.0 / (1.0 / g_bh[u] + 1.0 / acc))
            else:
                e2e.append(1.0 / (1.0 / g_bh[u] + 1.0 / acc + 1.0 / (g_bh[u] * acc)))
        via = _first_max(e2e)
        relayed = e2e[via] > direct
        choice.append(n_m + via if relayed else best)
        sir.append(e2e[via] if relayed else direct)
    n_cell = [choice.count(i) for i in range(n_m + n_u)]
    for ms in m_star:
        n_cell[ms] += 1  # each UAV's command-and-control slot at its MBS
    rates = []
    for k, c in enumerate(choice):
        div = n_cell[c]
        if c >= n_m and sc.relay_share == "backhaul_limited":
            div *= n_cell[m_star[c - n_m]]
        rates.append(math.log2(1 + sir[k]) / div)
    return rates


# ---------------------------------------------------------------------------- the rates
def test_two_uavs_match_the_reference_vectors() -> None:
    ref = reference_beyond()["two_uavs"]
    sc = reference_scenario(uavs=TWO, h_uav=ref["height_m"])
    rates = trajopt.rate_matrix(sc, ref["positions"])
    rel = TOL["reference_rel"]
    np.testing.assert_allclose(rates.sum(axis=1), ref["sum_rate"], rtol=rel, atol=0)
    np.testing.assert_allclose(rates.min(axis=1), ref["min_rate"], rtol=rel, atol=0)
    np.testing.assert_allclose(np.log10(rates).sum(axis=1), ref["pf"], rtol=rel, atol=0)


CASES = {
    "ideal": {},
    "relay": {"backhaul": True},
    "relay-exact-limited": {"backhaul": True, "af": "exact", "relay_share": "backhaul_limited"},
}


@pytest.mark.parametrize("n_uavs", [2, 3])
@pytest.mark.parametrize("case", sorted(CASES))
def test_rates_equal_a_per_ue_loop(case: str, n_uavs: int) -> None:
    rng = np.random.default_rng(11 + n_uavs)
    uavs = [{"start": [300.0 * u, 0.0], "destination": [1000.0, 300.0 * u]} for u in range(n_uavs)]
    sc = random_scenario(5, n_mbs=3, n_ue=25, uavs=uavs, **CASES[case])
    fleets = rng.uniform(-100, 1100, size=(6, n_uavs, 2))
    fleets[0, 1] = sc.ue[3]  # a UAV right above a UE
    fleets[1, :] = fleets[1, 0]  # every UAV at one point: equal powers, ties to the first
    got = trajopt.rate_matrix(sc, fleets)
    assert got.shape == (6, 25)
    for p, fleet in enumerate(fleets):
        want = oracle_rates(sc, fleet.tolist())
        np.testing.assert_allclose(got[p], want, rtol=TOL["loop_oracle_rel"], atol=0)


@pytest.mark.parametrize("backhaul", [False, True])
def test_a_fleet_of_one_is_the_one_uav_channel_bit_for_bit(backhaul: bool) -> None:
    sc = random_scenario(2, n_mbs=4, n_ue=40, backhaul=backhaul)
    one = channel_for(sc)
    assert isinstance(one, RelayChannel if backhaul else Channel)
    pos = np.random.default_rng(0).uniform(-100, 1100, size=(50, 2))
    pos[0] = sc.mbs[1]  # above an MBS
    fleet = FleetChannel(one)
    assert same_bits(fleet.rates(pos[:, None, :]), one.rates(pos))
    serving, _, div = fleet.link_state(pos[:, None, :])
    s1, _, d1 = one.link_state(pos)
    assert np.array_equal(serving, s1) and np.array_equal(div, d1)


def test_the_uavs_order_only_renames_them() -> None:
    sc = random_scenario(4, n_ue=30, uavs=TWO, backhaul=True)
    fleets = np.random.default_rng(3).uniform(-100, 1100, size=(20, 2, 2))
    a = trajopt.rate_matrix(sc, fleets)
    b = trajopt.rate_matrix(sc, fleets[:, ::-1])
    np.testing.assert_allclose(a, b, rtol=TOL["loop_oracle_rel"], atol=0)


def test_a_uav_serving_nobody_still_interferes() -> None:
    """Far from every UE a UAV serves nobody, yet every other SIR falls by its power."""
    sc = reference_scenario(uavs=TWO)
    near = np.array([[500.0, 500.0], [1100.0, 1100.0]])
    one = channel_for(reference_scenario()).rates(near[:1])[0]
    both = trajopt.rate_matrix(sc, near)[0]
    serving, _, _ = channel_for(sc).link_state(near)
    assert not np.any(serving == sc.n_mbs + 1)  # nobody is served by the far UAV
    assert np.all(both < one)


def test_fleet_positions_are_checked() -> None:
    sc = reference_scenario(uavs=TWO)
    with pytest.raises(trajopt.TrajoptError, match=r"shape \(P, 2, 2\)"):
        trajopt.rate_matrix(sc, [[0.0, 0.0]])
    with pytest.raises(trajopt.TrajoptError, match=r"positions\[1\] must be finite"):
        trajopt.rate_matrix(sc, [[[0, 0], [1, 1]], [[0, np.nan], [1, 1]]])


# ---------------------------------------------------------------------------- evaluation
def _crossing(n: int = 30) -> np.ndarray:
    t = np.linspace(0.0, 1.0, n + 1)[:, None]
    return np.stack([t * [1000.0, 1000.0], [1000.0, 0.0] + t * [-1000.0, 1000.0]], axis=1)


@pytest.mark.parametrize("backhaul", [False, True])
def test_evaluation_of_a_fleet_from_its_rates(backhaul: bool) -> None:
    sc = random_scenario(7, n_mbs=3, n_ue=20, uavs=TWO, backhaul=backhaul)
    wp = _crossing()
    T = 240.0
    ev = trajopt.evaluate(sc, wp, "pf", T=T)
    rates = np.array([oracle_rates(sc, w.tolist()) for w in wp[:-1]])  # (N, K)
    rel = TOL["loop_oracle_rel"]
    assert ev.objective == pytest.approx(np.log10(rates).sum(), rel=rel)
    np.testing.assert_allclose(ev.per_ue_capacity, rates.mean(axis=0), rtol=rel, atol=0)
    assert ev.outage == np.mean(rates < sc.outage_threshold)
    # the continuous metric: the fleet as flown, every second
    t = np.arange(240) * 1.0
    flown = np.stack([np.interp(t, np.linspace(0, T, 31), wp[:, u, c]) for u in range(2)
                      for c in range(2)], axis=1).reshape(-1, 2, 2)  # fmt: skip
    cont = np.array([oracle_rates(sc, f.tolist()) for f in flown])
    assert ev.objective_continuous == pytest.approx(np.log10(cont).sum() * 30 / 240, rel=rel)
    # energy and path length: the fleet's sums of each UAV's straight segments
    step = np.linalg.norm(np.diff(wp, axis=0), axis=2)  # (N, U)
    power = ROTARY_WING.power(step / 8.0)
    assert ev.energy_J == pytest.approx(float(np.sum(power * 8.0)), rel=TOL["budget_rel"])
    assert ev.path_length_m == pytest.approx(float(step.sum()), rel=TOL["budget_rel"])


def test_evaluation_takes_a_fleet_path_and_checks_the_count() -> None:
    sc = reference_scenario(uavs=TWO)
    wp = _crossing()
    a = trajopt.evaluate(sc, wp, "sum", T=240.0)
    b = trajopt.evaluate(sc, FleetPath(wp, 240.0), "sum")
    assert a.objective == b.objective and a.objective_continuous == b.objective_continuous
    assert np.array_equal(a.per_step, get_objective("sum")(trajopt.rate_matrix(sc, wp[:-1])))
    with pytest.raises(trajopt.TrajoptError, match=r"flies 2 UAVs: its waypoints have shape"):
        trajopt.evaluate(sc, wp[:, 0], "pf")
    with pytest.raises(trajopt.TrajoptError, match=r"flies one UAV"):
        trajopt.evaluate(reference_scenario(), wp, "pf")
    with pytest.raises(trajopt.TrajoptError, match=r"\(N\+1, U, 2\)"):
        trajopt.evaluate(sc, np.zeros((31, 2, 4)), "pf")
    with pytest.raises(trajopt.TrajoptError, match=r"are \(x, y\): .* shape \(N\+1, 2, 2\)"):
        trajopt.evaluate(sc, np.zeros((31, 2, 3)), "pf")  # (x, y, h) without altitude


def test_fleet_path_samples_each_uav_as_alone() -> None:
    wp = _crossing()
    path = FleetPath(wp, 240.0)
    t = np.linspace(0.0, 240.0, 97)
    xy = path.sample(t)
    assert xy.shape == (97, 2, 2)
    for u in range(2):
        assert same_bits(xy[:, u], PiecewiseLinear(wp[:, u], 240.0).sample(t))
    assert path.velocity(t).shape == (97, 2, 2)
    assert FleetPath.from_dict(path.to_dict()).points.tobytes() == wp.tobytes()
