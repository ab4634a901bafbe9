"""Exact evaluation: discrete J, capacity, outage, per-UE capacity and the continuous metric."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from problems import random_scenario, reference_scenario
from tolerances import TOL

import trajopt
from trajopt.errors import TrajoptError, UnknownNameError
from trajopt.model.channel import Channel
from trajopt.motion.bezier import get_smoother
from trajopt.motion.trajectory import PiecewiseLinear
from trajopt.problem.evaluate import RateMemo, evaluate
from trajopt.problem.objectives import OBJECTIVES

HYP = settings(max_examples=25, deadline=None)
OBJ_NAMES = ("pf", "sum", "p5")
REL = TOL["objective_rel"]


def straight_line(n_steps: int) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n_steps + 1)[:, None]
    return s * np.array([1000.0, 1000.0])


@pytest.mark.parametrize("objective", OBJ_NAMES)
def test_discrete_metrics_by_hand(objective: str) -> None:
    sc = reference_scenario()
    rng = np.random.default_rng(5)
    wp = rng.uniform(-100.0, 1100.0, size=(31, 2))
    ev = evaluate(sc, wp, objective, T=240.0)
    rates = Channel(sc).rates(wp[:30])  # interval i is spent at r_i, i < N
    c_step = OBJECTIVES[objective](rates)
    np.testing.assert_allclose(ev.per_step, c_step, rtol=1e-12)
    assert ev.objective == pytest.approx(math.fsum(c_step), rel=REL)
    np.testing.assert_allclose(ev.per_ue_capacity, rates.sum(axis=0) / 30, rtol=1e-12)
    assert ev.per_ue_capacity.shape == (100,)
    assert ev.capacity == pytest.approx(rates.sum() / 3000.0, rel=REL)
    assert ev.outage == np.count_nonzero(rates < 0.05) / 3000.0
    assert 0.0 < ev.outage < 1.0  # the threshold actually splits this case
    c = rates.mean(axis=0)
    assert ev.longterm["pf_longterm"] == pytest.approx(np.log10(c).sum(), rel=REL)
    assert ev.longterm["p5_longterm"] == pytest.approx(np.percentile(c, 5), rel=REL)
    assert ev.objective_name == objective


def test_last_waypoint_does_not_count_in_discrete_metric() -> None:
    sc = reference_scenario()
    wp = straight_line(30)
    other = wp.copy()
    other[-1] = [-100.0, 1100.0]
    a, b = evaluate(sc, wp, "pf"), evaluate(sc, other, "pf")
    assert a.objective == b.objective and a.capacity == b.capacity and a.outage == b.outage
    assert a.objective_continuous != b.objective_continuous  # but the flight differs


def test_outage_threshold_is_a_parameter() -> None:
    wp = straight_line(30)
    lo = evaluate(reference_scenario(outage_threshold=1e-6), wp, "pf")
    hi = evaluate(reference_scenario(outage_threshold=100.0), wp, "pf")
    assert lo.outage == 0.0 and hi.outage == 1.0


@HYP
@given(
    seed=st.integers(0, 2**31 - 1),
    x=st.floats(-100.0, 1100.0),
    y=st.floats(-100.0, 1100.0),
    n_steps=st.integers(1, 40),
    objective=st.sampled_from(OBJ_NAMES),
)
def test_constant_trajectory_continuous_equals_discrete(
    seed: int, x: float, y: float, n_steps: int, objective: str
) -> None:
    """Hovering at one point: every sample equals every step, so J_cont = J = N C(p)."""
    sc = random_scenario(seed, 3, 30)
    wp = np.tile([x, y], (n_steps + 1, 1))
    ev = evaluate(sc, wp, objective)
    c = float(OBJECTIVES[objective](Channel(sc).rates(np.array([[x, y]])))[0])
    assert ev.objective == pytest.approx(n_steps * c, rel=REL, abs=1e-12)
    assert ev.objective_continuous == pytest.approx(ev.objective, rel=TOL["continuous_rel"])
    assert ev.capacity_continuous == pytest.approx(ev.capacity, rel=TOL["continuous_rel"])
    assert ev.outage_continuous == ev.outage


@pytest.mark.parametrize("objective", OBJ_NAMES)
def test_continuous_metric_by_hand_on_straight_line(objective: str) -> None:
    """Samples every 1 s at t = 0..239 on the segment start -> destination, J_cont = (N/M) sum C."""
    sc = reference_scenario()
    ev = evaluate(sc, straight_line(30), objective, T=240.0)
    t = np.arange(240.0)
    samples = (t / 240.0)[:, None] * np.array([1000.0, 1000.0])
    rates = Channel(sc).rates(samples)
    want = 30.0 / 240.0 * math.fsum(OBJECTIVES[objective](rates))
    assert ev.n_samples == 240
    assert ev.objective_continuous == pytest.approx(want, rel=TOL["continuous_rel"])
    assert ev.capacity_continuous == pytest.approx(rates.mean(), rel=TOL["continuous_rel"])
    assert ev.outage_continuous == np.count_nonzero(rates < 0.05) / rates.size
    # Moving, the samples see positions the waypoints do not: J_cont differs from J.
    assert not math.isclose(ev.objective_continuous, ev.objective, rel_tol=1e-6)


def test_continuous_metric_on_a_zigzag_by_hand() -> None:
    """Waypoints alternating between two corners, T = 16 s, N = 2: samples at t = 0..15."""
    sc = reference_scenario()
    wp = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 100.0]])
    ev = evaluate(sc, wp, "sum", T=16.0)
    t = np.arange(16.0)
    first = t < 8
    samples = np.where(
        first[:, None],
        np.column_stack([100.0 * t / 8, 0.0 * t]),
        np.column_stack([100.0 + 0.0 * t, 100.0 * (t - 8) / 8]),
    )
    rates = Channel(sc).rates(samples)
    want = 2.0 / 16.0 * rates.sum()
    assert ev.n_samples == 16
    assert ev.objective_continuous == pytest.approx(want, rel=TOL["continuous_rel"])


@pytest.mark.parametrize(
    ("T", "sample_dt", "m"),
    [(240.0, 1.0, 240), (240.0, 0.5, 480), (240.0, 20.0, 30), (120.0, 1.0, 120)],
)
def test_number_of_samples(T: float, sample_dt: float, m: int) -> None:
    ev = evaluate(reference_scenario(), straight_line(30), "pf", T=T, sample_dt=sample_dt)
    assert ev.n_samples == m


def test_default_T_is_n_delta() -> None:
    sc = reference_scenario()
    a = evaluate(sc, straight_line(30), "pf")
    b = evaluate(sc, straight_line(30), "pf", T=240.0)
    assert a.objective_continuous == b.objective_continuous and a.n_samples == 240


def test_trajectory_object_gives_same_as_waypoints() -> None:
    sc = reference_scenario()
    rng = np.random.default_rng(1)
    wp = rng.uniform(0.0, 1000.0, size=(11, 2))
    a = evaluate(sc, wp, "p5", T=80.0)
    b = evaluate(sc, PiecewiseLinear(wp, 80.0), "p5")
    assert a.objective == b.objective
    assert a.objective_continuous == b.objective_continuous


@dataclass(frozen=True)
class Circle:
    """A smooth trajectory: a circle of radius 200 m about (500, 500), once round in T."""

    T: float
    n: int

    @property
    def waypoints(self) -> np.ndarray:
        return self.sample(np.linspace(0.0, self.T, self.n + 1))

    def sample(self, t: np.ndarray) -> np.ndarray:
        a = 2 * np.pi * np.asarray(t, dtype=float) / self.T
        return np.column_stack([500 + 200 * np.cos(a), 500 + 200 * np.sin(a)])


def test_smooth_trajectory_is_sampled_itself() -> None:
    sc = reference_scenario()
    traj = Circle(T=40.0, n=5)
    ev = evaluate(sc, traj, "sum")
    pts = traj.sample(np.arange(40.0))  # not the chords between waypoints
    want = 5.0 / 40.0 * Channel(sc).rates(pts).sum()
    assert ev.objective_continuous == pytest.approx(want, rel=TOL["continuous_rel"])
    chords = evaluate(sc, traj.waypoints, "sum", T=40.0)
    assert chords.objective == pytest.approx(ev.objective, rel=REL)
    assert chords.objective_continuous != ev.objective_continuous


def test_to_dict_is_json_ready() -> None:
    import json

    d = evaluate(reference_scenario(), straight_line(30), "pf").to_dict()
    text = json.dumps(d, allow_nan=False)
    assert '"per_ue_capacity"' in text and '"objective_continuous"' in text


def test_unknown_objective() -> None:
    with pytest.raises(UnknownNameError, match="pf"):
        evaluate(reference_scenario(), straight_line(3), "maxmean")


@pytest.mark.parametrize(
    ("waypoints", "kwargs"),
    [
        (np.zeros((1, 2)), {}),
        (np.zeros((5, 3)), {}),
        (np.zeros((5, 2)), {"sample_dt": 0.0}),
        (np.full((5, 2), np.nan), {}),
    ],
)
def test_bad_input_is_a_trajopt_error(waypoints: np.ndarray, kwargs: dict[str, float]) -> None:
    with pytest.raises(TrajoptError):
        evaluate(reference_scenario(), waypoints, "pf", **kwargs)


@pytest.mark.parametrize(
    ("waypoints", "kwargs", "match"),
    [
        (np.zeros((1, 2)), {}, "waypoints"),
        (np.zeros((5, 3)), {}, "waypoints"),
        (np.zeros((5, 2)), {"sample_dt": 0.0}, "sample_dt"),
        (np.full((5, 2), np.nan), {}, "finite"),
    ],
)
def test_bad_input_names_the_field(
    waypoints: np.ndarray, kwargs: dict[str, float], match: str
) -> None:
    with pytest.raises(ValueError, match=match):
        evaluate(reference_scenario(), waypoints, "pf", **kwargs)


class _Counting:
    """A channel that counts the positions it is asked for."""

    def __init__(self, channel: Channel) -> None:
        self.inner, self.scenario, self.asked = channel, channel.scenario, 0

    def rates(self, positions: np.ndarray) -> np.ndarray:
        self.asked += len(positions)
        return self.inner.rates(positions)


@pytest.mark.parametrize("max_rows", [10_000, 7, 1])
def test_rate_memo_gives_the_bits_of_one_call_and_computes_each_position_once(
    max_rows: int,
) -> None:
    """Repeated and overlapping batches (grid points, their midpoints, -0.0): every answer
    is the bits of ``Channel.rates`` on the batch; unseen positions only are computed while
    the memo has room, and past ``max_elements`` it stays within it."""
    sc = random_scenario(5, 3, 23)
    ch = Channel(sc)
    rng = np.random.default_rng(11)
    lattice = 125.0 * rng.integers(0, 9, size=(60, 2)).astype(float)
    lattice[:3] = [[0.0, 0.0], [-0.0, 0.0], [0.0, -0.0]]
    counting = _Counting(ch)
    memo = RateMemo(counting, max_elements=max_rows * sc.n_ue)  # type: ignore[arg-type]
    distinct_seen: set[tuple[float, float]] = set()
    for _ in range(6):
        batch = lattice[rng.integers(0, len(lattice), size=40)]
        before = counting.asked
        got = memo.rates(batch)
        assert np.array_equal(got, ch.rates(batch))
        assert got.shape == (40, sc.n_ue)
        distinct = {(float(x) + 0.0, float(y) + 0.0) for x, y in batch}
        if max_rows >= len(lattice):
            assert counting.asked - before == len(distinct - distinct_seen)
        distinct_seen |= distinct
        assert len(memo) <= max_rows
    assert memo.rates(np.empty((0, 2))).shape == (0, sc.n_ue)


def test_evaluation_on_a_rate_memo_is_the_same_bits() -> None:
    sc = reference_scenario()
    memo = RateMemo(Channel(sc))
    for T in (80.0, 240.0, 400.0):
        wp = np.array(trajopt.solve(sc, "dp", "pf", T).waypoints)
        for target in (wp, get_smoother("bezier")(wp, T)):
            plain = evaluate(sc, target, "pf", T=T)
            shared = evaluate(sc, target, "pf", T=T, channel=memo)
            assert plain.to_dict() == shared.to_dict()
            assert np.array_equal(plain.per_step, shared.per_step)
