"""The grid DP: exact against brute force and an independent shortest-path solve,
the reference optima, path properties, and its refusals."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from problems import random_scenario, reference_scenario, reference_values, tiny_grid_scenario
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from tolerances import TOL

import trajopt
from trajopt.channel import Channel
from trajopt.errors import MissionError, TrajoptError
from trajopt.formulations.grid import Grid, GridProblem
from trajopt.objectives import OBJECTIVES
from trajopt.scenario import Scenario
from trajopt.solvers.dp import bellman

HYP = settings(max_examples=25, deadline=None)
OBJ_NAMES = ("pf", "sum", "p5")


def close(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=TOL["dp_value_rel"], abs_tol=TOL["dp_value_abs"])


# ---------------------------------------------------------------- independent helpers
def node_grid(sc: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Node coordinates along an axis and all nodes (x-major), from the scenario alone."""
    lo, hi = sc.flight_square
    n = round((hi - lo) / sc.grid_spacing) + 1
    coords = lo + sc.grid_spacing * np.arange(n)
    assert coords[-1] == pytest.approx(hi)
    xs, ys = np.meshgrid(coords, coords, indexing="ij")
    return coords, np.column_stack([xs.ravel(), ys.ravel()])


def admissible_moves(sc: Scenario) -> list[tuple[int, int]]:
    """Grid-step moves of at most V_max * delta (hover, axial, diagonal)."""
    reach = sc.v_max * sc.delta
    return [
        (dx, dy)
        for dx in (-1, 0, 1)
        for dy in (-1, 0, 1)
        if math.hypot(dx, dy) * sc.grid_spacing <= reach * (1 + 1e-12)
    ]


def node_rewards(sc: Scenario, objective: str) -> np.ndarray:
    """C at every node, (n, n) indexed [ix, iy]."""
    coords, nodes = node_grid(sc)
    c = OBJECTIVES[objective](Channel(sc).rates(nodes))
    return c.reshape(len(coords), len(coords))


def brute_force(sc: Scenario, n_steps: int, reward: np.ndarray) -> tuple[float, np.ndarray]:
    """Best total reward over every admissible path of n_steps moves, by enumeration.

    ``reward[ix, iy]`` is earned at r_0 .. r_{N-1}. Returns the optimum and the
    number of feasible paths' values (for sanity checks).
    """
    coords, _ = node_grid(sc)
    n = len(coords)
    lo = sc.flight_square[0]
    s = np.rint((np.asarray(sc.start) - lo) / sc.grid_spacing).astype(int)
    d = np.rint((np.asarray(sc.destination) - lo) / sc.grid_spacing).astype(int)
    moves = np.array(admissible_moves(sc))
    seqs = np.array(list(itertools.product(range(len(moves)), repeat=n_steps)))
    steps = moves[seqs]  # (S, N, 2)
    pos = s + np.concatenate([np.zeros((len(seqs), 1, 2), int), np.cumsum(steps, axis=1)], axis=1)
    inside = np.all((pos >= 0) & (pos < n), axis=(1, 2))
    ends = np.all(pos[:, -1] == d, axis=1)
    ok = inside & ends
    pos = pos[ok]
    values = reward[pos[:, :-1, 0], pos[:, :-1, 1]].sum(axis=1)
    return float(values.max()), values


def path_value(sc: Scenario, waypoints: np.ndarray, reward: np.ndarray) -> float:
    lo = sc.flight_square[0]
    idx = np.rint((waypoints[:-1] - lo) / sc.grid_spacing).astype(int)
    return float(reward[idx[:, 0], idx[:, 1]].sum())


def longest_path_csgraph(sc: Scenario, n_steps: int, reward: np.ndarray) -> float:
    """Longest start -> destination path on the time-expanded DAG, via Dijkstra.

    Layers i = 0..N of the grid's nodes; an arc (i, g) -> (i + 1, g') for every
    admissible move earns reward[g]. Every path has exactly N arcs, so with
    weight B - reward[g] (B > max reward: all weights positive) the shortest path
    is the longest one: J* = N B - dist.
    """
    coords, _ = node_grid(sc)
    n = len(coords)
    g_count = n * n
    lo = sc.flight_square[0]
    moves = admissible_moves(sc)
    big = float(reward.max()) + 1.0
    rows, cols, weights = [], [], []
    for ix in range(n):
        for iy in range(n):
            for dx, dy in moves:
                jx, jy = ix + dx, iy + dy
                if 0 <= jx < n and 0 <= jy < n:
                    rows.append(ix * n + iy)
                    cols.append(jx * n + jy)
                    weights.append(big - reward[ix, iy])
    rows_a, cols_a, w_a = np.array(rows), np.array(cols), np.array(weights)
    layers = np.arange(n_steps)[:, None]
    src = (layers * g_count + rows_a).ravel()
    dst = ((layers + 1) * g_count + cols_a).ravel()
    w = np.broadcast_to(w_a, (n_steps, len(w_a))).ravel()
    size = (n_steps + 1) * g_count
    graph = csr_matrix((w, (src, dst)), shape=(size, size))
    s = np.rint((np.asarray(sc.start) - lo) / sc.grid_spacing).astype(int)
    d = np.rint((np.asarray(sc.destination) - lo) / sc.grid_spacing).astype(int)
    source = s[0] * n + s[1]
    target = n_steps * g_count + d[0] * n + d[1]
    dist = dijkstra(graph, directed=True, indices=source)
    assert np.isfinite(dist[target])
    return n_steps * big - float(dist[target])


# ---------------------------------------------------------------- the grid itself
def test_paper_grid_is_13_by_13_with_nine_actions() -> None:
    grid = Grid.from_scenario(reference_scenario())
    assert grid.n == 13 and grid.n_nodes == 169
    np.testing.assert_allclose(grid.coords, -100.0 + 100.0 * np.arange(13), rtol=0, atol=0)
    assert grid.actions.shape == (9, 2) and grid.diagonal
    # Every node's neighbours are one grid step away (or off the grid, index G).
    nb = grid.neighbours
    for g in (0, 6 * 13 + 6, 168):
        for a, h in zip(grid.actions, nb[g], strict=True):
            if h < grid.n_nodes:
                np.testing.assert_allclose(grid.nodes[h] - grid.nodes[g], 100.0 * a, atol=1e-9)
            else:
                x, y = grid.nodes[g] + 100.0 * a
                assert not (-100 <= x <= 1100 and -100 <= y <= 1100)


def test_slow_uav_grid_has_no_diagonals() -> None:
    grid = Grid.from_scenario(reference_scenario(v_max=15.0))
    assert grid.actions.shape == (5, 2) and not grid.diagonal


# ---------------------------------------------------------------- brute force
@pytest.mark.parametrize("objective", OBJ_NAMES)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dp_equals_brute_force_on_tiny_grid(objective: str, seed: int) -> None:
    sc = tiny_grid_scenario(seed, n_nodes=4)
    assert Grid.from_scenario(sc).n_nodes == 16
    n_steps = 5
    reward = node_rewards(sc, objective)
    best, values = brute_force(sc, n_steps, reward)
    assert len(values) > 10  # many feasible paths, not a forced one
    res = trajopt.solve(sc, method="dp", objective=objective, T=n_steps * sc.delta)
    assert res.ok
    assert close(res.stats["dp_value"], best)
    assert close(res.objective, best)
    assert close(path_value(sc, res.waypoints, reward), best)


@pytest.mark.parametrize("objective", OBJ_NAMES)
def test_dp_equals_brute_force_without_diagonals(objective: str) -> None:
    # v_max * delta = 104 m: axial moves only; the corner is 6 moves away.
    sc = tiny_grid_scenario(3, n_nodes=4, v_max=13.0)
    assert admissible_moves(sc) == [(-1, 0), (0, -1), (0, 0), (0, 1), (1, 0)]
    reward = node_rewards(sc, objective)
    best, _ = brute_force(sc, 7, reward)
    res = trajopt.solve(sc, method="dp", objective=objective, T=56.0)
    assert close(res.objective, best)
    steps = np.abs(np.diff(res.waypoints, axis=0))
    assert np.all(np.min(steps, axis=1) <= TOL["position_abs"])  # never diagonal


@HYP
@given(
    seed=st.integers(0, 2**31 - 1),
    n_steps=st.integers(3, 6),
    start=st.tuples(st.integers(0, 3), st.integers(0, 3)),
)
def test_bellman_equals_brute_force_random_rewards(
    seed: int, n_steps: int, start: tuple[int, int]
) -> None:
    """Arbitrary rewards (signed, spread) make the DP's choices matter more than smooth rates."""
    sc = tiny_grid_scenario(0, n_nodes=4, start=(100.0 * start[0], 100.0 * start[1]))
    rng = np.random.default_rng(seed)
    reward = rng.normal(size=(4, 4)) * 10.0
    gp = GridProblem.build(sc, n_steps, lambda nodes: reward.ravel())
    sol = bellman(gp)
    best, _ = brute_force(sc, n_steps, reward)
    assert close(sol.value, best)
    assert close(path_value(sc, sol.waypoints, reward), best)
    assert sol.path.shape == (n_steps + 1,)
    assert sol.values[0, gp.start] == sol.value


# ---------------------------------------------------------------- csgraph, paper grid
@pytest.mark.parametrize("objective", OBJ_NAMES)
def test_dp_equals_csgraph_longest_path_paper_grid(objective: str) -> None:
    sc = reference_scenario()
    reward = node_rewards(sc, objective)
    expected = longest_path_csgraph(sc, 30, reward)
    res = trajopt.solve(sc, method="dp", objective=objective, T=240.0)
    assert close(res.stats["dp_value"], expected)
    assert close(res.objective, expected)


@pytest.mark.parametrize("objective", OBJ_NAMES)
def test_dp_equals_csgraph_random_network_other_T(objective: str) -> None:
    sc = random_scenario(42, 3, 60)
    reward = node_rewards(sc, objective)
    res = trajopt.solve(sc, method="dp", objective=objective, T=160.0)
    assert close(res.objective, longest_path_csgraph(sc, 20, reward))


# ---------------------------------------------------------------- reference optima
@pytest.mark.parametrize(
    ("case", "link", "objective"),
    [
        ("omni-hata", "hata", "pf"),
        ("omni-hata", "hata", "sum"),
        ("omni-hata", "hata", "p5"),
        ("fspl", "fspl", "pf"),
    ],
)
def test_reference_dp_optima(case: str, link: str, objective: str) -> None:
    ref = reference_values()["network_results"][case][f"dp_T240_{objective}"]
    res = trajopt.solve(reference_scenario(uav_link=link), "dp", objective, 240.0)
    rel = TOL["reference_rel"]
    assert res.objective == pytest.approx(ref["objective"], rel=rel)
    assert res.evaluation is not None
    assert res.evaluation.capacity == pytest.approx(ref["capacity"], rel=rel)
    assert res.evaluation.outage == pytest.approx(ref["outage"], rel=rel)


# ---------------------------------------------------------------- path properties
@HYP
@given(
    seed=st.integers(0, 2**31 - 1),
    n_mbs=st.integers(1, 5),
    n_ue=st.integers(1, 80),
    objective=st.sampled_from(OBJ_NAMES),
    a=st.tuples(st.integers(0, 12), st.integers(0, 12)),
    b=st.tuples(st.integers(0, 12), st.integers(0, 12)),
    extra=st.integers(0, 15),
    link=st.sampled_from(["hata", "fspl"]),
)
def test_dp_waypoints_properties(
    seed: int,
    n_mbs: int,
    n_ue: int,
    objective: str,
    a: tuple[int, int],
    b: tuple[int, int],
    extra: int,
    link: str,
) -> None:
    start = (-100.0 + 100.0 * a[0], -100.0 + 100.0 * a[1])
    dest = (-100.0 + 100.0 * b[0], -100.0 + 100.0 * b[1])
    sc = random_scenario(seed, n_mbs, n_ue, start=start, destination=dest, uav_link=link)
    n_steps = max(1, max(abs(a[0] - b[0]), abs(a[1] - b[1]))) + extra
    res = trajopt.solve(sc, method="dp", objective=objective, T=n_steps * sc.delta)
    assert res.ok
    wp = res.waypoints
    tol = TOL["position_abs"]
    assert wp.shape == (n_steps + 1, 2)
    np.testing.assert_allclose(wp[0], start, rtol=0, atol=tol)
    np.testing.assert_allclose(wp[-1], dest, rtol=0, atol=tol)
    k = (wp + 100.0) / 100.0
    np.testing.assert_allclose(k, np.rint(k), rtol=0, atol=tol)  # on grid nodes
    assert np.all((wp >= -100.0 - tol) & (wp <= 1100.0 + tol))
    step = np.linalg.norm(np.diff(wp, axis=0), axis=1)
    assert np.all(step <= sc.v_max * sc.delta + tol)
    assert np.all(step / res.dt <= sc.v_max + tol)
    # The reported objective is the discrete J of these waypoints.
    assert close(res.objective, float(OBJECTIVES[objective](Channel(sc).rates(wp[:-1])).sum()))


def test_dp_value_beats_straight_line() -> None:
    """Sanity: the optimum is at least the value of the diagonal flight plus hovering."""
    sc = reference_scenario()
    diag = np.array([[100.0 * i, 100.0 * i] for i in range(11)] + [[1000.0, 1000.0]] * 20)
    straight = float(OBJECTIVES["pf"](Channel(sc).rates(diag[:-1])).sum())
    res = trajopt.solve(sc, "dp", "pf", 240.0)
    assert res.objective >= straight
    assert res.objective > straight + 1.0  # the DP actually detours to serve users


# ---------------------------------------------------------------- refusals
def test_refuses_T_below_T_min() -> None:
    sc = reference_scenario()
    with pytest.raises(MissionError, match="T_min") as info:
        trajopt.solve(sc, "dp", "pf", T=72.0)
    assert f"{sc.t_min:.4g}" in str(info.value)


def test_refuses_T_not_multiple_of_delta() -> None:
    with pytest.raises(MissionError, match="multiple of delta"):
        trajopt.solve(reference_scenario(), "dp", "pf", T=244.0)


@pytest.mark.parametrize(
    ("field", "point"),
    [("start", (50.0, 0.0)), ("destination", (1000.0, 950.0)), ("start", (0.0, 0.5))],
)
def test_refuses_endpoint_off_grid(field: str, point: tuple[float, float]) -> None:
    sc = reference_scenario(**{field: point})
    with pytest.raises(MissionError, match=f"{field}.*not a node of the DP grid"):
        trajopt.solve(sc, "dp", "pf", T=240.0)


def test_refuses_off_grid_start_with_spacing_option() -> None:
    # A 120 m grid from -100 m has nodes at 20, 140, ...: (0, 0) is not one.
    with pytest.raises(MissionError, match="start"):
        trajopt.solve(reference_scenario(), "dp", "pf", T=240.0, spacing=120.0)


def test_refuses_unreachable_destination_slow_uav() -> None:
    # v_max * delta = 120 m: axial moves only; 20 moves needed, T = 152 s gives 19.
    sc = reference_scenario(v_max=15.0)
    assert sc.t_min < 152.0
    with pytest.raises(MissionError, match=r"not reachable.*20 steps"):
        trajopt.solve(sc, "dp", "pf", T=152.0)
    res = trajopt.solve(sc, "dp", "pf", T=160.0)
    assert res.ok
    assert np.sum(np.linalg.norm(np.diff(res.waypoints, axis=0), axis=1)) == pytest.approx(2000.0)


def test_refuses_unreachable_destination_coarse_grid() -> None:
    # 120 m spacing: the 170 m diagonal exceeds V_max delta = 141.6 m; 16 axial moves needed.
    sc = reference_scenario(
        grid_spacing=120.0, flight_square=(0.0, 1200.0), destination=(960.0, 960.0)
    )
    assert not Grid.from_scenario(sc).diagonal
    assert sc.t_min < 120.0
    with pytest.raises(MissionError, match="not reachable"):
        trajopt.solve(sc, "dp", "pf", T=120.0)
    assert trajopt.solve(sc, "dp", "pf", T=128.0).ok


def test_refuses_grid_without_moves() -> None:
    sc = reference_scenario(grid_spacing=200.0)
    with pytest.raises(MissionError, match="grid_spacing"):
        trajopt.solve(sc, "dp", "pf", T=240.0)


def test_refusals_are_trajopt_errors() -> None:
    with pytest.raises(TrajoptError):
        trajopt.solve(reference_scenario(), "dp", "pf", T=8.0)
