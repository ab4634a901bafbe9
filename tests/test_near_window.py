"""The near-UE window of pf's NumPy stage against the full stage: within the derived bound
inside and at the margin, exact at the start, and re-picked when a solve leaves it."""

from __future__ import annotations

import re

import numpy as np
import pytest
from tolerances import TOL

import trajopt
from trajopt.formulations.near_window import (
    WINDOW_EPS,
    WindowedStage,
    error_bound,
    far_bound,
    near_radii,
)
from trajopt.formulations.ocp import build
from trajopt.formulations.ocp.derivatives import stage_window
from trajopt.formulations.surrogates import numpy_stage_hessian
from trajopt.methods.window_solve import windowed_solve
from trajopt.model.network import make_scenario
from trajopt.solvers.nlpsol import NLPOutcome
from trajopt.status import Status
from trajopt.util import limits

MARGIN_M = 200.0
N_POINTS = 40


@pytest.fixture(scope="module")
def town() -> trajopt.Scenario:
    """3,000 UEs and 12 MBSs over 3 km: most pairs of a point are beyond its window."""
    return make_scenario(
        3, n_mbs=12, n_ue=3000, ue_square=(0.0, 3000.0), flight_square=(-100.0, 3100.0),
        start=(0.0, 0.0), destination=(3000.0, 3000.0),
    )  # fmt: skip


def _path() -> np.ndarray:
    s = np.linspace(0.0, 1.0, N_POINTS)
    return np.vstack([3.0 * s, 3.0 * s + 0.3 * np.sin(6.0 * s)])  # km


def _moved(r0: np.ndarray, seed: int) -> np.ndarray:
    """Points inside their margin of ``r0``, every fourth one on it."""
    rng = np.random.default_rng(seed)
    angle = rng.uniform(0.0, 2.0 * np.pi, N_POINTS)
    rad = MARGIN_M / 1000.0 * np.sqrt(rng.uniform(0.0, 1.0, N_POINTS))
    rad[::4] = MARGIN_M / 1000.0
    return r0 + np.vstack([rad * np.cos(angle), rad * np.sin(angle)])


@pytest.mark.parametrize("beta", [0.5, 8.0])
def test_window_within_its_bound(town: trajopt.Scenario, beta: float) -> None:
    full = numpy_stage_hessian(town, "pf")
    stage = WindowedStage(town, full)
    r0 = _path()
    assert stage.pick(r0, beta, MARGIN_M, min_cut=1.0)
    assert stage.window is not None and stage.window.cut > 1.5
    empty = np.zeros((0, N_POINTS))
    # at the start: the far models are exact, only rounding is left
    for r in (r0, _moved(r0, 1)):
        ours = stage(r, empty, beta, 1.0, 1.0, empty)
        ref = full(r, empty, beta, 1.0, 1.0, empty)
        bound = error_bound(stage, r)
        errs = (
            np.abs(ours[0] - ref[0]),
            np.linalg.norm(ours[1] - ref[1], axis=0),
            np.abs(ours[2] - ref[2]).max(axis=(0, 1)),
        )
        for i, err in enumerate(errs):
            rounding = TOL["window_rounding_rel"] * np.abs(ref[i]).max()
            assert np.all(err <= bound[i] + rounding), (i, (err / (bound[i] + rounding)).max())
        if r is r0:
            assert np.all(bound == 0.0)
        else:  # the bound is not vacuous: a few per cent of the stage's gradient at most
            assert np.median(bound[1] / np.linalg.norm(ref[1], axis=0)) < 0.05
    np.testing.assert_array_equal(ours[2][0, 1], ours[2][1, 0])
    stage.release()
    assert stage(r0, empty, beta, 1.0, 1.0, empty)[0] is not None


def test_chunks_that_split_a_cell_sum_it_whole(
    town: trajopt.Scenario, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Chunks of a prime number of pairs cut most cells in two: their runs still add up to
    the one-chunk stage, to rounding."""
    from trajopt.formulations import near_window

    full = numpy_stage_hessian(town, "pf")
    r0, empty = _path(), np.zeros((0, N_POINTS))
    r = _moved(r0, 2)
    outs = []
    for chunk in (10**9, 997):
        monkeypatch.setattr(near_window, "PAIR_CHUNK", chunk)
        stage = WindowedStage(town, full)
        assert stage.pick(r0, 2.0, MARGIN_M, min_cut=1.0)
        outs.append((stage(r, empty, 2.0, 1.0, 1.0, empty), len(stage.window.chunks)))
    (one, n_one), (many, n_many) = outs
    assert n_one == 1 and n_many > 20
    split = sum(
        int(np.any(stage.window.cell[a - 1] == stage.window.cell[a]))
        for a, *_ in stage.window.chunks[1:]
    )
    assert split > n_many // 2  # most chunk boundaries fall inside a cell
    for a, b in zip(one, many, strict=True):
        np.testing.assert_allclose(b, a, rtol=0, atol=TOL["window_rounding_rel"] * np.abs(a).max())


def test_radii_keep_every_far_ue_within_eps(town: trajopt.Scenario) -> None:
    """The closed-form radii: a UE beyond ``R_k`` of a point's start has a model error of at
    most ``eps`` anywhere within the margin."""
    beta = 0.5
    radii = near_radii(town, beta, MARGIN_M)
    r0 = _path() * 1000.0
    rho = np.hypot(town.ue[:, :1] - r0[0], town.ue[:, 1:] - r0[1])  # (K, n) m
    far = rho > radii[:, None]
    assert far.mean() > 0.3
    dz = town.h_uav - town.h_ue
    d_min = np.sqrt((rho - MARGIN_M) ** 2 + dz**2)
    ues = np.broadcast_to(np.arange(town.n_ue)[:, None], rho.shape)
    m3 = far_bound(town, beta, d_min[far], ues[far])
    assert np.all(m3 * MARGIN_M / 1000.0 <= WINDOW_EPS * (1.0 + 1e-9))


def _outcome(x: np.ndarray) -> NLPOutcome:
    return NLPOutcome(Status.OPTIMAL, "ok", 3, 0.01, x=x, lam_x=x * 0, lam_g=np.zeros(1))


def test_repick_when_a_point_leaves_its_margin(town: trajopt.Scenario) -> None:
    stage = WindowedStage(town, numpy_stage_hessian(town, "pf"))
    stage.min_cut = 1.0  # a town: the window pays only in a city, but holds here too
    r0 = _path()
    far_out = r0.copy()
    far_out[:, 7] += 1.5 * MARGIN_M / 1000.0  # one point beyond its margin
    inside = far_out.copy()
    inside[:, 3] += 0.5 * MARGIN_M / 1000.0
    answers = iter([far_out.ravel(), inside.ravel()])
    starts: list[np.ndarray] = []

    def solve(x0: np.ndarray, lx: object, lg: object, mode: str) -> NLPOutcome:
        assert stage.window is not None  # every solve here is windowed
        starts.append(np.array(stage.window.r0))
        return _outcome(next(answers))

    def positions(x: np.ndarray) -> np.ndarray:
        return np.asarray(x).reshape(2, N_POINTS)

    out = windowed_solve(stage, positions, solve, r0.ravel(), None, None, "cold", 2.0)
    assert out.stats["window"]["picks"] == 2 and out.stats["window"]["windowed"]
    assert out.iterations == 6
    np.testing.assert_array_equal(starts[0], r0)
    np.testing.assert_array_equal(starts[1], far_out)  # picked again at the answer
    assert stage.window is None  # released after the solve
    np.testing.assert_array_equal(out.x, inside.ravel())


def test_no_window_below_city_scale() -> None:
    """The paper's network (241 points x 100 UEs) keeps the plain NumPy stage."""
    sc = trajopt.make_scenario(0)
    pr = build(sc, 240.0, "pf", "double-integrator", "trapezoidal", 2.0)
    assert stage_window(pr.callbacks) is None


def test_the_estimates_share_of_the_pairs_is_the_windows_on_the_city() -> None:
    """The request estimates (trajopt.util.limits) count the pairs a window keeps as a share
    of the flight square within a fixed reach: on the city, what the window itself keeps
    along the diagonal, at most 1.5 times over; on the paper's network, no window."""
    from trajopt.problem.presets import get_preset

    city = get_preset("city").scenario()
    s = np.linspace(0.0, 1.0, 101)
    r0 = np.vstack([5.0 * s, 5.0 * s])  # km, the start-destination diagonal
    stage = WindowedStage(city, numpy_stage_hessian(city, "pf"))
    estimate = limits.estimate_request(city, 800.0, "ipopt", {}, "pf")
    share = float(re.search(r"\((\d+)% near\)", estimate.detail).group(1)) / 100.0
    for beta in (0.5, 2.0, 8.0):
        assert stage.pick(r0, beta)  # taken: it cuts the pairs at least WINDOW_MIN_CUT times
        kept = 1.0 / stage.window.cut
        stage.release()
        assert kept <= share + 0.005 <= 1.5 * kept + 0.005, (beta, kept, share)
    assert "near" not in limits.estimate_request(city, 800.0, "ipopt", {}, "sum").detail
    paper = trajopt.make_scenario(0)
    assert "near" not in limits.estimate_request(paper, 240.0, "ocp", {}, "pf").detail


def test_the_nlps_stages_record_their_window() -> None:
    """On a district large enough for the window (2,500 UEs, 50 MBSs, 5 km, 100 steps), each
    stage of ipopt says how its window answered; on the paper's network none has one."""
    district = make_scenario(
        4, n_mbs=50, n_ue=2500, ue_square=(0.0, 5000.0), flight_square=(-100.0, 5100.0),
        start=(0.0, 0.0), destination=(5000.0, 5000.0),
    )  # fmt: skip
    assert district.n_ue * district.steps(800.0) >= limits.WINDOW_MIN_TERMS
    res = trajopt.solve(district, "ipopt", "pf", 800.0)
    assert res.ok and res.stats["stages"]
    for stage in res.stats["stages"]:
        window = stage["window"]
        assert window["picks"] >= 1 and window["cut"] >= limits.WINDOW_MIN_CUT, window
    paper = trajopt.solve(trajopt.make_scenario(0), "ipopt", "pf", 240.0)
    assert all("window" not in stage for stage in paper.stats["stages"])
