"""The rate map in chunks (trajopt.problem.rate_map): linear in the UEs, the bits of one call,
its memory bounded by a chunk, whatever the number of positions."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
from problems import random_scenario
from tolerances import TOL, same_bits

import trajopt
from trajopt.formulations.grid import Grid, grid_problem
from trajopt.model.channel import channel_for, hata_suburban, received_power_mw
from trajopt.model.links import UAV_LINKS
from trajopt.problem import rate_map
from trajopt.problem.evaluate import evaluate
from trajopt.problem.problem import Problem


def brute_rates(sc: trajopt.Scenario, positions: np.ndarray) -> np.ndarray:
    """Rates ``(P, K)`` from every transmitter's power at every UE for every position,
    ``(P, K, M + 1)``: O(P K M), the association, SIR and cells read off that tensor."""
    d_mbs = np.hypot(*(sc.ue[:, None, :] - sc.mbs[None, :, :]).transpose(2, 0, 1))
    s_mbs = received_power_mw(sc.p_mbs_dbm, hata_suburban(d_mbs, sc.h_mbs, sc.h_ue, sc))
    out = np.empty((positions.shape[0], sc.n_ue))
    for p, r in enumerate(positions):
        d_uav = np.hypot(*(sc.ue - r).T)
        s_uav = received_power_mw(
            sc.p_uav_dbm, UAV_LINKS[sc.uav_link](d_uav, sc.h_uav, sc.h_ue, sc)
        )
        s = np.concatenate([s_mbs, s_uav[:, None]], axis=1)  # (K, M + 1), the UAV last
        serving = np.argmax(s, axis=1)  # ties: the lowest index, MBSs before the UAV
        signal = s[np.arange(sc.n_ue), serving]
        sir = signal / (s.sum(axis=1) - signal)
        n_cell = np.bincount(serving, minlength=sc.n_mbs + 1)[serving]
        out[p] = np.log2(1.0 + sir) / n_cell
    return out


@pytest.mark.parametrize("n_mbs", [1, 4, 12])
def test_rates_match_the_brute_force_over_every_transmitter(n_mbs: int) -> None:
    sc = random_scenario(5, n_mbs=n_mbs, n_ue=60)
    nodes = np.stack(np.meshgrid(*[np.linspace(-100, 1100, 7)] * 2), axis=-1).reshape(-1, 2)
    want = brute_rates(sc, nodes)
    got = trajopt.rate_matrix(sc, nodes)
    np.testing.assert_allclose(got, want, rtol=TOL["brute_rate_rel"], atol=0.0)


@pytest.fixture
def tiny_chunks(monkeypatch: pytest.MonkeyPatch) -> int:
    """Chunks of 2^10 rates and threads from two chunks on: every path of the map runs on a
    small network."""
    monkeypatch.setattr(rate_map, "EVAL_CHUNK_ELEMENTS", 1 << 10)
    monkeypatch.setattr(rate_map, "THREADED_MIN_CHUNKS", 2)
    return 1 << 10


@pytest.mark.parametrize("objective", ["pf", "sum", "p5"])
def test_node_rewards_are_the_bits_of_one_call(tiny_chunks: int, objective: str) -> None:
    sc = random_scenario(2, n_mbs=5, n_ue=90)
    ch, obj = channel_for(sc), trajopt.OBJECTIVES[objective]
    nodes = Grid.from_scenario(sc, spacing=50.0).nodes  # 625 nodes: 63 chunks of 10 rows
    assert rate_map.chunk_rows(sc.n_ue) * 4 < nodes.shape[0]
    assert same_bits(rate_map.node_rewards(ch.rates, obj, nodes, sc.n_ue), obj(ch.rates(nodes)))
    assert same_bits(rate_map.rate_rows(ch.rates, nodes, sc.n_ue), ch.rates(nodes))


def test_grid_rewards_and_evaluation_unchanged_by_chunks(tiny_chunks: int) -> None:
    sc = random_scenario(4, n_mbs=3, n_ue=70, grid_spacing=50.0)
    problem = Problem(sc, 240.0, "pf")
    gp = grid_problem(problem)
    assert same_bits(gp.rewards, problem.objective_fn(problem.channel.rates(gp.grid.nodes)))
    wp = np.linspace(sc.start, sc.destination, 31)
    ev = evaluate(sc, wp, "pf")
    samples = ev.trajectory.sample(np.arange(ev.n_samples) * (240.0 / ev.n_samples))
    assert same_bits(ev.per_ue_capacity_continuous, problem.channel.rates(samples).mean(axis=0))


def test_a_chunk_error_reaches_the_caller(tiny_chunks: int) -> None:
    def rates(p: np.ndarray) -> np.ndarray:
        if p[0, 0] > 500:
            raise ValueError("chunk failed")
        return np.zeros((p.shape[0], 8))

    with pytest.raises(ValueError, match="chunk failed"):
        rate_map.rate_rows(rates, np.linspace([0, 0], [1000, 0], 400), 8)


def test_the_map_never_holds_the_rate_matrix(tiny_chunks: int) -> None:
    sc = random_scenario(1, n_mbs=4, n_ue=200)
    ch, obj = channel_for(sc), trajopt.OBJECTIVES["pf"]
    nodes = Grid.from_scenario(sc, spacing=20.0).nodes  # 3721 nodes x 200 UEs: 745 chunks
    full = 8 * nodes.shape[0] * sc.n_ue  # the rate matrix alone: 6 MB
    tracemalloc.start()
    try:
        rate_map.node_rewards(ch.rates, obj, nodes, sc.n_ue)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < full / 10


def test_the_estimate_counts_chunks_not_the_rate_matrix() -> None:
    from trajopt.util import limits

    sc = random_scenario(1, n_mbs=4, n_ue=100)
    big = sc.replace(ue=np.tile(sc.ue, (100, 1)))  # 10,000 UEs
    small, large = (limits.estimate_request(s, 240.0, "dp", {"spacing": 10.0}) for s in (sc, big))
    dp_small, dp_large = ({n: b for n, b in e.parts}["DP grid"] for e in (small, large))
    assert dp_large < 8 * 121 * 121 * big.n_ue  # below one rate matrix at the nodes
    assert dp_large == pytest.approx(dp_small, rel=0.05)  # a chunk's rates, whatever K
