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
from trajopt.errors import MissionError, TrajoptError
from trajopt.formulations.grid import Grid, GridProblem
from trajopt.methods.dp import run_dp
from trajopt.model.channel import Channel
from trajopt.model.scenario import Scenario
from trajopt.problem.objectives import OBJECTIVES
from trajopt.problem.problem import Problem
from trajopt.solvers.dp import bellman, bellman_horizons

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


def disk(spacing: float, reach: float) -> list[tuple[int, int]]:
    """Every integer offset of length at most ``reach`` [m] on a grid of ``spacing`` [m],
    in (dx, dy) lexicographic order."""
    r = int(reach // spacing) + 1
    return [
        (dx, dy)
        for dx in range(-r, r + 1)
        for dy in range(-r, r + 1)
        if math.hypot(dx, dy) * spacing <= reach * (1 + 1e-12)
    ]


def in_dp_order(moves: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """The DP's tie-break order: by length, then by angle from +x in degrees, [0, 360)."""
    return sorted(
        moves, key=lambda m: (m[0] ** 2 + m[1] ** 2, math.degrees(math.atan2(*m[::-1])) % 360)
    )


def admissible_moves(sc: Scenario) -> list[tuple[int, int]]:
    """Grid moves of at most V_max * delta (on the paper's grid: hover, axial, diagonal)."""
    return disk(sc.grid_spacing, sc.v_max * sc.delta)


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
@pytest.mark.slow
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
    """The grid's moves are its moves in one delta: a T of no whole number of deltas is
    refused, naming the nearest multiples and the methods that take it."""
    for method in ("dp", "mip"):
        with pytest.raises(TrajoptError, match="multiple of delta") as info:
            trajopt.solve(reference_scenario(), method, "pf", T=244.0)
        assert "240 s and 248 s" in str(info.value) and "ipopt, ocp, sca" in str(info.value)
    with pytest.raises(MissionError, match="multiple of delta"):  # the DP itself, directly
        run_dp(Problem(reference_scenario(), 244.0))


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


# ---------------------------------------------------------------- every move within V_max delta
# Oracles written here from the definitions, independent of trajopt.formulations.grid
# and trajopt.solvers.dp: the move set, a gather recursion over it, path enumeration
# and breadth-first search.
PAPER_NINE = [(0, 0), (1, 0), (0, 1), (-1, 0), (0, -1), (1, 1), (-1, 1), (-1, -1), (1, -1)]
REACH = 17.7 * 8.0  # the paper's V_max delta [m]


def neighbour_table(n: int, moves: list[tuple[int, int]]) -> np.ndarray:
    """(G, A): node g = ix n + iy moved by moves[a], or G off the grid."""
    nb = np.full((n * n, len(moves)), n * n, dtype=np.intp)
    for ix in range(n):
        for iy in range(n):
            for a, (dx, dy) in enumerate(moves):
                if 0 <= ix + dx < n and 0 <= iy + dy < n:
                    nb[ix * n + iy, a] = (ix + dx) * n + iy + dy
    return nb


def gather_bellman(
    n: int, moves: list[tuple[int, int]], rewards: np.ndarray, n_steps: int, start: int, dest: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The (G, A) gather recursion: J_i = C + max_a J_{i+1}[nb(., a)], argmax's first maximiser.

    Returns the values (N+1, G), the policy (N, G) and the path (N+1,).
    """
    g_n = n * n
    nb = neighbour_table(n, moves)
    values = np.full((n_steps + 1, g_n + 1), -np.inf)
    values[n_steps, dest] = 0.0
    policy = np.empty((n_steps, g_n), dtype=np.int64)
    rows = np.arange(g_n)
    for i in range(n_steps - 1, -1, -1):
        q = values[i + 1][nb]
        policy[i] = np.argmax(q, axis=1)
        values[i, :g_n] = rewards + q[rows, policy[i]]
    path = [start]
    for i in range(n_steps):
        path.append(int(nb[path[-1], policy[i, path[-1]]]))
    return values[:, :g_n], policy, np.array(path)


def enumerate_paths(
    n: int, spacing: float, reach: float, rewards: np.ndarray, n_steps: int, start: int, dest: int
) -> np.ndarray:
    """Values of every node sequence start, g_1, .., g_{N-1}, dest whose every hop is at
    most ``reach`` [m] (the sum of rewards at r_0 .. r_{N-1}); empty if there is none."""
    g_n = n * n
    inner = np.array(list(itertools.product(range(g_n), repeat=n_steps - 1)), dtype=np.intp)
    inner = inner.reshape(g_n ** (n_steps - 1), n_steps - 1)  # N = 1: one empty middle
    seqs = np.concatenate(
        [np.full((len(inner), 1), start), inner, np.full((len(inner), 1), dest)], axis=1
    )
    ix, iy = np.divmod(seqs, n)
    hop = np.hypot(np.diff(ix, axis=1), np.diff(iy, axis=1)) * spacing
    ok = np.all(hop <= reach * (1 + 1e-12), axis=1)
    return rewards[seqs[ok, :-1]].sum(axis=1)


def bfs_steps(n: int, moves: list[tuple[int, int]], a: int) -> dict[int, int]:
    """Fewest moves from node a to every node, by breadth-first search on the grid."""
    dist = {a: 0}
    frontier = [a]
    while frontier:
        nxt = []
        for g in frontier:
            ix, iy = divmod(g, n)
            for dx, dy in moves:
                jx, jy = ix + dx, iy + dy
                h = jx * n + jy
                if 0 <= jx < n and 0 <= jy < n and h not in dist:
                    dist[h] = dist[g] + 1
                    nxt.append(h)
        frontier = nxt
    return dist


def test_paper_grid_moves_are_the_nine_in_order() -> None:
    grid = Grid.from_scenario(reference_scenario())
    assert grid.actions.tolist() == [list(m) for m in PAPER_NINE]
    assert in_dp_order(disk(100.0, REACH)) == PAPER_NINE


@pytest.mark.parametrize(
    ("spacing", "v_max", "delta", "count"),
    [
        (100.0, 17.7, 8.0, 9),
        (50.0, 17.7, 8.0, 25),
        (25.0, 17.7, 8.0, 101),
        (20.0, 17.7, 8.0, 161),
        (10.0, 17.7, 8.0, 633),
        (100.0, 15.0, 8.0, 5),
        (10.0, 17.7, 0.8, 9),
        (40.0, 17.7, 8.0, 37),
    ],
)
def test_moves_are_every_offset_within_vmax_delta(
    spacing: float, v_max: float, delta: float, count: int
) -> None:
    grid = Grid(-100.0, 1100.0, spacing, v_max * delta)
    want = in_dp_order(disk(spacing, v_max * delta))
    assert len(want) == count  # the disk's lattice-point count, so the oracle is not vacuous
    assert grid.actions.tolist() == [list(m) for m in want]
    lengths = np.hypot(*grid.actions.T) * spacing
    assert np.all(lengths <= v_max * delta * (1 + 1e-12))
    assert np.all(np.diff(lengths) >= 0)  # shortest first: hover, then the axial steps


@pytest.mark.parametrize("objective", OBJ_NAMES)
def test_bellman_equals_gather_recursion_paper_grid(objective: str) -> None:
    """On the paper's grid the nine moves and every output are those of the gather."""
    sc = reference_scenario()
    gp = GridProblem.build(sc, 30, lambda nodes: OBJECTIVES[objective](Channel(sc).rates(nodes)))
    values, policy, path = gather_bellman(13, PAPER_NINE, gp.rewards, 30, gp.start, gp.destination)
    sol = bellman(gp)
    assert sol.values.shape == (31, 169)
    np.testing.assert_array_equal(sol.values, values)  # bit for bit (max is exact)
    np.testing.assert_array_equal(sol.path, path)
    np.testing.assert_array_equal(sol.policy, policy)
    assert sol.policy.dtype == np.int8
    assert sol.value == values[0, gp.start]


@pytest.mark.parametrize("seed", [0, 1])
def test_bellman_equals_gather_recursion_fine_grid_with_ties(seed: int) -> None:
    """20 m grid (161 moves), rewards in {0, 1, 2}: many ties, so the tie-break is tested."""
    spacing, n, n_steps = 20.0, 61, 12
    grid = Grid(-100.0, 1100.0, spacing, REACH)
    rng = np.random.default_rng(seed)
    rewards = rng.integers(0, 3, size=n * n).astype(float)
    start, dest = 5 * n + 5, 30 * n + 40
    gp = GridProblem(grid, n_steps, start, dest, rewards)
    moves = in_dp_order(disk(spacing, REACH))
    values, policy, path = gather_bellman(n, moves, rewards, n_steps, start, dest)
    sol = bellman(gp)
    np.testing.assert_array_equal(sol.values, values)
    np.testing.assert_array_equal(sol.path, path)
    np.testing.assert_array_equal(sol.policy, policy)
    assert sol.policy.dtype == np.int16  # 161 moves do not fit int8


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    shape=st.sampled_from([(4, 40.0), (6, 30.0), (5, 45.0)]),
    n_steps=st.integers(1, 4),
    ends=st.tuples(st.integers(0, 35), st.integers(0, 35)),
)
def test_bellman_equals_path_enumeration_full_moves(
    seed: int, shape: tuple[int, float], n_steps: int, ends: tuple[int, int]
) -> None:
    """Tiny grids whose disk of moves has radius 3.1 to 4.7 nodes (29 to 69 moves)."""
    n, spacing = shape
    start, dest = ends[0] % (n * n), ends[1] % (n * n)
    side = (n - 1) * spacing
    grid = Grid(0.0, side, spacing, REACH)
    rewards = np.random.default_rng(seed).normal(size=n * n) * 10.0
    values = enumerate_paths(n, spacing, REACH, rewards, n_steps, start, dest)
    if grid.min_steps(start, dest) > n_steps:
        assert values.size == 0
        return
    assert values.size > 0
    sol = bellman(GridProblem(grid, n_steps, start, dest, rewards))
    assert close(sol.value, float(values.max()))
    assert close(float(rewards[sol.path[:-1]].sum()), float(values.max()))
    assert sol.path[0] == start and sol.path[-1] == dest
    hops = np.linalg.norm(np.diff(grid.nodes[sol.path], axis=0), axis=1)
    assert np.all(hops <= REACH * (1 + 1e-12))


@pytest.mark.parametrize("objective", OBJ_NAMES)
def test_solve_equals_path_enumeration_fine_tiny_grid(objective: str) -> None:
    # 4 x 4 nodes 40 m apart, V_max delta = 141.6 m: 37 moves, the corner (170 m) is 2 away.
    sc = tiny_grid_scenario(4, n_nodes=4, spacing=40.0, v_max=17.7)
    assert len(admissible_moves(sc)) == 37
    _, nodes = node_grid(sc)
    reward = OBJECTIVES[objective](Channel(sc).rates(nodes))
    values = enumerate_paths(4, 40.0, REACH, reward, 4, 0, 15)
    assert values.size > 100
    res = trajopt.solve(sc, "dp", objective, T=32.0)
    assert close(res.objective, float(values.max()))


@pytest.mark.parametrize(
    ("n", "spacing"),
    [(4, 40.0), (6, 30.0), (13, 100.0), pytest.param(49, 25.0, marks=pytest.mark.slow)],
)
def test_min_steps_equals_breadth_first_search(n: int, spacing: float) -> None:
    grid = Grid(0.0, (n - 1) * spacing, spacing, REACH)
    moves = disk(spacing, REACH)
    rng = np.random.default_rng(n)
    for a in [*rng.integers(0, n * n, size=4).tolist(), 0, n * n - 1]:
        dist = bfs_steps(n, moves, a)
        assert len(dist) == n * n
        want = np.array([dist[g] for g in range(n * n)])
        got = np.array([grid.min_steps(a, g) for g in range(n * n)])
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(grid.steps_to(a), want)  # symmetric moves


def test_refusal_names_the_needed_T_on_a_finer_grid() -> None:
    # Destination 1000 m along x. On the 50 m grid no move advances more than 2 nodes in x
    # ((3, 0) is 150 m > 141.6 m), so 20 nodes need >= 10 moves (T >= 80 s), and
    # (2, 0) ten times achieves it. On the 25 m grid (5, 0) is 125 m: 8 moves (T = 64 s).
    sc = reference_scenario(destination=(1000.0, 0.0))
    assert sc.t_min < 64.0
    with pytest.raises(MissionError, match=r"at least 10 steps, i\.e\. T >= 80 s"):
        trajopt.solve(sc, "dp", "pf", T=64.0, spacing=50.0)
    assert trajopt.solve(sc, "dp", "pf", T=80.0, spacing=50.0).ok
    assert trajopt.solve(sc, "dp", "pf", T=64.0, spacing=25.0).ok


@pytest.mark.parametrize(
    ("sc", "objective"),
    [(reference_scenario(), "pf"), (random_scenario(7, 3, 60), "sum")],
    ids=["reference-pf", "random-sum"],
)
def test_finer_nested_grid_is_never_worse(sc: Scenario, objective: str) -> None:
    """DP optimum at 100 m <= at 50 m <= at 25 m, every hop within V_max delta.

    Why it must hold: with spacing h and h/2 over the same square from the same corner,
    node ``lo + h k`` of the coarse grid is node ``lo + (h/2) 2k`` of the fine one, and a
    coarse move ``(dx, dy)`` of length ``h hypot(dx, dy) <= V_max delta`` is the fine move
    ``(2 dx, 2 dy)`` of the same length, landing on a coarse node, hence on the grid. So
    every coarse path (same start, destination and N) is a fine path, with the same
    objective since ``C`` depends on the position only; the fine optimum is a max over a
    superset. (Not so for 25 m vs 20 m: neither grid contains the other.)
    """
    reach = sc.v_max * sc.delta
    best = []
    for spacing in (100.0, 50.0, 25.0):
        res = trajopt.solve(sc, "dp", objective, T=240.0, spacing=spacing)
        assert res.ok  # 25 m at T = 240 s is reachable (one grid step per move would not be)
        assert res.stats["n_actions"] == len(disk(spacing, reach))
        wp = res.waypoints
        hops = np.linalg.norm(np.diff(wp, axis=0), axis=1)
        assert np.all(hops <= reach + TOL["position_abs"])
        k = (wp - sc.flight_square[0]) / spacing
        np.testing.assert_allclose(k, np.rint(k), rtol=0, atol=TOL["position_abs"])
        best.append(res.objective)
    slack = TOL["dp_value_rel"] * max(abs(v) for v in best)  # J is summed in path order
    assert best[0] <= best[1] + slack
    assert best[1] <= best[2] + slack


def test_25m_grid_needs_ten_moves_not_forty() -> None:
    # (4, 4) nodes at 25 m is 141.4 m <= 141.6 m: ten moves cross the 40-node diagonal.
    grid = Grid.from_scenario(reference_scenario(), spacing=25.0)
    sc = reference_scenario()
    assert grid.min_steps(grid.index_of(sc.start), grid.index_of(sc.destination)) == 10
    assert trajopt.solve(sc, "dp", "pf", T=240.0, spacing=25.0).ok


def test_policy_rolls_out_to_the_path() -> None:
    """The lazily computed policy, followed from the start, reproduces the rollout's path."""
    sc = reference_scenario()
    gp = GridProblem.build(
        sc, 12, lambda nodes: OBJECTIVES["pf"](Channel(sc).rates(nodes)), spacing=50.0
    )
    sol = bellman(gp)
    assert sol.policy.shape == (12, gp.grid.n_nodes)
    g = gp.start
    for i in range(12):
        g = int(gp.grid.neighbours[g, sol.policy[i, g]])
        assert g == sol.path[i + 1]


# ---------------------------------------------------------------- every horizon at once
def _same_solution(a, b) -> None:
    """Two DP solutions agree exactly: value, path (ties included) and value function."""
    assert a.value == b.value
    np.testing.assert_array_equal(a.path, b.path)
    np.testing.assert_array_equal(a.waypoints, b.waypoints)
    np.testing.assert_array_equal(a.values, b.values)


@pytest.mark.parametrize(
    ("sc", "objective"),
    [(reference_scenario(), "pf"), (random_scenario(7, 3, 60), "sum"), (random_scenario(2), "p5")],
    ids=["reference-pf", "random-sum", "random-p5"],
)
def test_bellman_horizons_equals_one_solve_per_horizon(sc: Scenario, objective: str) -> None:
    """One recursion to max N, rolled out from each horizon's own start layer, is each
    horizon's own solve bit for bit (the T grid of the studies, out of order, repeated)."""
    fn = OBJECTIVES[objective]
    horizons = [30, 10, 100, 15, 60, 30, 200]
    gp = GridProblem.build(sc, max(horizons), lambda nodes: fn(Channel(sc).rates(nodes)))
    sols = bellman_horizons(gp, horizons)
    assert sorted(sols) == sorted(set(horizons))
    for n, sol in sols.items():
        alone = bellman(GridProblem(gp.grid, n, gp.start, gp.destination, gp.rewards))
        _same_solution(sol, alone)
        assert sol.values.shape == (n + 1, gp.grid.n_nodes) and not sol.values.flags.writeable


def test_bellman_horizons_keeps_the_tie_breaks_of_separate_solves() -> None:
    """Rewards with many ties (all equal, then a few levels): every path of a length ties,
    so the path is decided by the tie-break alone, which must be bellman's for every N."""
    sc = tiny_grid_scenario(1, n_nodes=6)
    grid = Grid.from_scenario(sc)
    start, dest = grid.index_of(sc.start), grid.index_of(sc.destination)
    rng = np.random.default_rng(5)
    for rewards in (np.zeros(grid.n_nodes), rng.integers(0, 3, grid.n_nodes).astype(float)):
        gp = GridProblem(grid, 12, start, dest, rewards)
        sols = bellman_horizons(gp, range(5, 13))
        for n, sol in sols.items():
            alone = bellman(GridProblem(grid, n, start, dest, rewards))
            _same_solution(sol, alone)
            np.testing.assert_array_equal(sol.policy, alone.policy)


@HYP
@given(
    seed=st.integers(0, 10_000),
    horizons=st.lists(st.integers(0, 14), min_size=1, max_size=6),
    levels=st.integers(1, 4),
)
def test_bellman_horizons_property(seed: int, horizons: list[int], levels: int) -> None:
    """Random integer rewards (ties likely) and horizons, reachable or not: the same
    solutions as separate solves, and MissionError exactly when one of them raises."""
    sc = tiny_grid_scenario(0, n_nodes=5)
    grid = Grid.from_scenario(sc)
    start, dest = grid.index_of(sc.start), grid.index_of(sc.destination)
    rewards = np.random.default_rng(seed).integers(0, levels, grid.n_nodes).astype(float)
    separate = {}
    unreachable = []
    for n in sorted(set(horizons)):
        try:
            separate[n] = bellman(GridProblem(grid, n, start, dest, rewards))
        except MissionError:
            unreachable.append(n)
    gp = GridProblem(grid, max(horizons), start, dest, rewards)
    if unreachable:
        with pytest.raises(MissionError, match=f"N = {unreachable[0]} steps"):
            bellman_horizons(gp, horizons)
        return
    sols = bellman_horizons(gp, horizons)
    assert sols.keys() == separate.keys()
    for n, sol in sols.items():
        _same_solution(sol, separate[n])


def test_bellman_horizons_refuses_bad_horizons() -> None:
    sc = tiny_grid_scenario(0, n_nodes=4)
    gp = GridProblem.build(sc, 3, lambda nodes: np.ones(len(nodes)))
    assert bellman_horizons(gp, []) == {}
    for bad in (-1, 2.5, True, "3"):
        with pytest.raises(TrajoptError, match="horizons must be whole numbers"):
            bellman_horizons(gp, [3, bad])
    with pytest.raises(MissionError, match="N = 2 steps"):
        bellman_horizons(gp, [3, 2])


@pytest.mark.parametrize("w", [0, 1, 2, 3, 5])  # shifts, then scipy past SHIFT_MAX_WIDTH
@pytest.mark.parametrize("n", [1, 2, 4, 11])
def test_sliding_max_is_scipys(n: int, w: int) -> None:
    from scipy.ndimage import maximum_filter1d

    from trajopt.formulations.grid import _sliding_max

    rng = np.random.default_rng(n * 10 + w)
    v = rng.normal(size=(n, n))
    v[rng.random((n, n)) < 0.3] = -np.inf
    ref = maximum_filter1d(v, size=2 * w + 1, axis=1, mode="constant", cval=-np.inf)
    np.testing.assert_array_equal(_sliding_max(v, w), ref)
