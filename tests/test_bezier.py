"""Bezier smoothing (docs/model.md, *Bezier smoothing*): endpoints, the explicit Bernstein sum,
de Casteljau, the derivative, speed <= V_max over random DP paths, stability at N = 300,
and ``solve(..., smooth="bezier")``."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from problems import random_scenario, reference_scenario
from scipy.spatial import ConvexHull
from tolerances import TOL

import trajopt
from trajopt.errors import UnknownNameError
from trajopt.formulations.grid import Grid
from trajopt.motion.bezier import (
    SMOOTHERS,
    BezierTrajectory,
    bernstein_weights,
    bezier_curve,
    bezier_derivative,
    de_casteljau,
    get_smoother,
)
from trajopt.motion.trajectory import Trajectory

ABS = TOL["bezier_abs_m"]
SPEED = TOL["speed_rel"]


def explicit_bernstein(control: np.ndarray, s: np.ndarray) -> np.ndarray:
    """sum_i C(N, i) s^i (1 - s)^(N - i) P_i with integer binomials (small N only)."""
    n = control.shape[0] - 1
    out = np.zeros((s.size, control.shape[1]))
    for j, sj in enumerate(s):
        for i in range(n + 1):
            out[j] += math.comb(n, i) * sj**i * (1 - sj) ** (n - i) * control[i]
    return out


def random_walk(rng: np.random.Generator, grid: Grid, start: int, dest: int, n: int) -> np.ndarray:
    """A random feasible DP path: N admissible moves from start that end at dest."""
    nodes = [start]
    g = start
    for step in range(n):
        left = n - step - 1
        options = [
            nb
            for nb in grid.neighbours[g]
            if nb < grid.n_nodes and grid.min_steps(int(nb), dest) <= left
        ]
        g = int(rng.choice(options))
        nodes.append(g)
    assert g == dest
    return grid.nodes[np.asarray(nodes)]


# ---------------------------------------------------------------- the curve
@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 300))
def test_endpoints_exact(seed: int, n: int) -> None:
    p = np.random.default_rng(seed).uniform(-100, 1100, size=(n + 1, 2))
    b = BezierTrajectory(p, 8.0 * n)
    ends = b.sample([0.0, b.T])
    np.testing.assert_array_equal(ends, p[[0, -1]])
    np.testing.assert_array_equal(b.waypoints[[0, -1]], p[[0, -1]])


@pytest.mark.parametrize("n", [1, 2, 3, 5, 10, 20])
def test_equals_explicit_bernstein_sum(n: int) -> None:
    rng = np.random.default_rng(n)
    p = rng.uniform(-100, 1100, size=(n + 1, 2))
    s = np.concatenate([[0.0, 1.0], rng.uniform(0, 1, 50)])
    np.testing.assert_allclose(bezier_curve(p, s), explicit_bernstein(p, s), rtol=0, atol=ABS)
    np.testing.assert_allclose(de_casteljau(p, s), explicit_bernstein(p, s), rtol=0, atol=ABS)


def test_linear_and_quadratic_by_hand() -> None:
    """N = 1 is the straight segment; N = 2 at s = 1/2 is (P0 + 2 P1 + P2) / 4."""
    p1 = np.array([[0.0, 0.0], [100.0, 50.0]])
    np.testing.assert_allclose(bezier_curve(p1, [0.25]), [[25.0, 12.5]], rtol=0, atol=ABS)
    p2 = np.array([[0.0, 0.0], [100.0, 100.0], [200.0, 0.0]])
    np.testing.assert_allclose(bezier_curve(p2, [0.5]), [[100.0, 50.0]], rtol=0, atol=ABS)


@pytest.mark.parametrize("n", [0, 1, 7, 40, 300])
def test_weights_are_a_partition_of_unity(n: int) -> None:
    w = bernstein_weights(np.linspace(0, 1, 101), n)
    assert w.shape == (101, n + 1)
    assert np.all(w >= 0)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, rtol=0, atol=1e-14)


def test_derivative_by_finite_differences_and_by_hand() -> None:
    rng = np.random.default_rng(3)
    p = rng.uniform(0, 1000, size=(13, 2))
    s = rng.uniform(0.05, 0.95, 20)
    h = 1e-6
    fd = (bezier_curve(p, s + h) - bezier_curve(p, s - h)) / (2 * h)
    np.testing.assert_allclose(bezier_derivative(p, s), fd, rtol=1e-6, atol=1e-4)
    # b'(0) = N (P1 - P0), b'(1) = N (P_N - P_{N-1}).
    d = bezier_derivative(p, [0.0, 1.0])
    np.testing.assert_allclose(d, [12 * (p[1] - p[0]), 12 * (p[-1] - p[-2])], rtol=1e-12)


def test_velocity_is_derivative_over_T() -> None:
    p = np.random.default_rng(5).uniform(0, 1000, size=(9, 2))
    b = BezierTrajectory(p, 64.0)
    t = np.linspace(0, 64, 17)
    np.testing.assert_allclose(b.velocity(t), bezier_derivative(p, t / 64) / 64, rtol=1e-12)
    np.testing.assert_allclose(b.speed(t), np.linalg.norm(b.velocity(t), axis=1), rtol=1e-12)


def test_is_a_trajectory() -> None:
    p = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 100.0]])
    b = BezierTrajectory(p, 16.0)
    assert isinstance(b, Trajectory)
    assert b.waypoints.shape == (3, 2) and b.n_steps == 2
    np.testing.assert_allclose(b.waypoints[1], [75.0, 25.0], rtol=0, atol=ABS)
    np.testing.assert_array_equal(b.control_points, p)
    with pytest.raises(ValueError, match="waypoints"):
        BezierTrajectory(np.zeros((1, 2)), 8.0)
    with pytest.raises(ValueError, match="T must be"):
        BezierTrajectory(p, -1.0)


# ---------------------------------------------------------------- speed
_GRID = Grid.from_scenario(reference_scenario())
_START = _GRID.index_of((0.0, 0.0))
_DEST = _GRID.index_of((1000.0, 1000.0))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(10, 60))
def test_speed_never_above_vmax_random_grid_paths(seed: int, n: int) -> None:
    """Random feasible paths on the paper's grid (moves <= V_max delta): |b'| / T <= V_max."""
    sc = reference_scenario()
    wp = random_walk(np.random.default_rng(seed), _GRID, _START, _DEST, n)
    steps = np.linalg.norm(np.diff(wp, axis=0), axis=1)
    assert np.all(steps <= sc.v_max * sc.delta)
    b = BezierTrajectory(wp, n * sc.delta)
    t = np.linspace(0.0, b.T, 4 * n + 1)
    assert np.all(b.speed(t) <= sc.v_max * (1 + SPEED))


@settings(max_examples=8, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    objective=st.sampled_from(["pf", "sum", "p5"]),
    T=st.sampled_from([168.0, 240.0, 400.0]),
    backhaul=st.booleans(),
)
def test_speed_never_above_vmax_dp_paths(
    seed: int, objective: str, T: float, backhaul: bool
) -> None:
    """The DP's own optimal paths on random networks, smoothed by solve(smooth='bezier')."""
    sc = random_scenario(seed, 4, 60, backhaul=backhaul)
    res = trajopt.solve(sc, "dp", objective, T, smooth="bezier")
    traj = res.trajectory
    assert isinstance(traj, BezierTrajectory)
    t = np.linspace(0.0, T, 2001)
    assert np.all(traj.speed(t) <= sc.v_max * (1 + SPEED))


# ---------------------------------------------------------------- N = 300
@pytest.mark.slow
def test_stable_at_n_300() -> None:
    """The 10 m grid with delta = 0.8 s and T = 240 s (the benchmark's N = 300): finite,
    inside the convex hull of the control points, equal to de Casteljau, speed <= V_max."""
    sc = reference_scenario(grid_spacing=10.0, delta=0.8)
    grid = Grid.from_scenario(sc)
    wp = random_walk(np.random.default_rng(0), grid, grid.index_of(sc.start),
                     grid.index_of(sc.destination), 300)  # fmt: skip
    b = BezierTrajectory(wp, 240.0)
    t = np.linspace(0.0, 240.0, 2401)
    pts = b.sample(t)
    assert np.all(np.isfinite(pts)) and np.all(np.isfinite(b.velocity(t)))
    hull = ConvexHull(wp)
    # A x + c <= 0 inside; allow rounding on a 1 km scale.
    slack = hull.equations[:, :2] @ pts.T + hull.equations[:, 2:3]
    assert slack.max() <= ABS
    np.testing.assert_allclose(pts, de_casteljau(wp, t / 240.0), rtol=0, atol=ABS)
    assert np.all(b.speed(t) <= sc.v_max * (1 + SPEED))


def test_stable_far_beyond_300() -> None:
    """Binomials of N = 2000 overflow float64 (C(2000, 1000) ~ 1e600); log space does not."""
    p = np.random.default_rng(1).uniform(0, 1000, size=(2001, 2))
    s = np.linspace(0, 1, 101)
    out = bezier_curve(p, s)
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out, de_casteljau(p, s), rtol=0, atol=ABS)


# ---------------------------------------------------------------- solve(smooth=...)
def test_solve_smooth_bezier_reports_and_evaluates_the_curve() -> None:
    sc = reference_scenario()
    plain = trajopt.solve(sc, "dp", "pf", 240.0)
    smooth = trajopt.solve(sc, "dp", "pf", 240.0, smooth="bezier")
    assert smooth.ok and smooth.waypoints is not None and plain.waypoints is not None
    curve = BezierTrajectory(plain.waypoints, 240.0)
    np.testing.assert_array_equal(smooth.waypoints, curve.waypoints)
    np.testing.assert_array_equal(smooth.stats["control_points"], plain.waypoints)
    assert smooth.stats["smooth"] == "bezier"
    np.testing.assert_array_equal(smooth.waypoints[[0, -1]], [sc.start, sc.destination])
    ev = trajopt.evaluate(sc, curve, "pf")
    assert smooth.objective == pytest.approx(ev.objective, rel=TOL["objective_rel"])
    assert smooth.evaluation is not None
    assert smooth.evaluation.objective_continuous == pytest.approx(
        ev.objective_continuous, rel=TOL["objective_rel"]
    )
    # The DP optimum is the best grid path; the curve's points are off the grid and, for
    # this network, do worse than the optimum on the discrete metric.
    assert smooth.objective is not None and plain.objective is not None
    assert smooth.objective < plain.objective
    assert isinstance(smooth.trajectory, BezierTrajectory)
    d = smooth.to_dict()
    assert d["waypoints"] == smooth.waypoints.tolist()


def test_unknown_smoother_lists_valid_names() -> None:
    assert set(SMOOTHERS) == {"bezier"}
    with pytest.raises(UnknownNameError, match="bezier"):
        get_smoother("spline")
    with pytest.raises(UnknownNameError, match="bezier"):
        trajopt.solve(reference_scenario(), smooth="spline")


def test_long_samplings_are_evaluated_in_blocks_with_the_same_curve() -> None:
    """A degree-60 curve at 10,000 parameters (more weights than one block holds): de
    Casteljau's points and derivative, and the first block's rows bit for bit as alone."""
    from trajopt.util.limits import EVAL_CHUNK_ELEMENTS

    rng = np.random.default_rng(11)
    p = rng.uniform(0.0, 1000.0, size=(61, 2))
    s = np.linspace(0.0, 1.0, 10_000)
    assert s.size * p.shape[0] > EVAL_CHUNK_ELEMENTS  # the blocked path
    np.testing.assert_allclose(bezier_curve(p, s), de_casteljau(p, s), rtol=0, atol=ABS)
    d = bezier_derivative(p, s)
    # N times a curve of differences: its rounding N times the curve's
    np.testing.assert_allclose(d, 60 * de_casteljau(np.diff(p, axis=0), s), rtol=0, atol=60 * ABS)
    rows = EVAL_CHUNK_ELEMENTS // p.shape[0]
    np.testing.assert_array_equal(bezier_curve(p, s)[:rows], bezier_curve(p, s[:rows]))
