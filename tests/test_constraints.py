"""The side-constraint objects (trajopt.problem.constraints): their geometry against dense
sampling, their checks as flown, their grid forms against brute force, their smooth and
convex forms' guarantees, and their files."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tolerances import TOL

import trajopt
from trajopt.formulations.grid import Grid
from trajopt.motion.bezier import BezierTrajectory
from trajopt.motion.trajectory import PiecewiseLinear
from trajopt.problem.constraints import (
    CONSTRAINTS,
    EnergyBudget,
    MaxPathLength,
    MinRate,
    NoFly,
    constraint_from_dict,
)
from trajopt.problem.problem import Problem

DISC = NoFly(center=(500.0, 420.0), radius=130.0)
SQUARE = NoFly(polygon=[(300, 300), (300, 600), (600, 600), (600, 300)])  # clockwise
KITE = NoFly(polygon=[(820, 70), (950, 220), (820, 350), (690, 220)])


def _inside_oracle(zone: NoFly, p: np.ndarray) -> np.ndarray:
    """Strict interior, typed from the definitions (disc: distance; polygon: every edge turns
    the point to the left of a counter-clockwise boundary)."""
    if zone.is_disc:
        return np.hypot(p[:, 0] - zone.center[0], p[:, 1] - zone.center[1]) < zone.radius
    v = np.asarray(zone.polygon)
    inside = np.ones(p.shape[0], bool)
    for a, b in zip(v, np.roll(v, -1, axis=0), strict=True):
        inside &= (b[0] - a[0]) * (p[:, 1] - a[1]) - (b[1] - a[1]) * (p[:, 0] - a[0]) > 0
    return inside


@pytest.mark.parametrize("zone", [DISC, SQUARE, KITE], ids=["disc", "square", "kite"])
@pytest.mark.one_fast
def test_segment_depth_against_dense_sampling(zone: NoFly) -> None:
    rng = np.random.default_rng(11)
    a, b = rng.uniform(100, 1000, (300, 2)), rng.uniform(100, 1000, (300, 2))
    s = np.linspace(0, 1, 10_001)
    got = zone.segment_depth(a, b)
    for i in range(a.shape[0]):
        pts = a[i] + s[:, None] * (b[i] - a[i])
        want = zone.depth(pts).max()
        # the depth is 1-Lipschitz: the samples' maximum is within half a step below the true
        half_step = np.linalg.norm(b[i] - a[i]) / (2 * (s.size - 1))
        assert want - TOL["position_abs"] <= got[i] <= want + half_step + TOL["position_abs"]
        enters = _inside_oracle(zone, pts).any()
        if abs(want) > 1e-2:  # away from grazing, the sign says whether it enters
            assert (got[i] > 0) == enters


def test_depth_is_the_distance_to_the_boundary_inside() -> None:
    p = np.array([[450.0, 450.0], [310.0, 500.0], [700.0, 700.0]])
    np.testing.assert_allclose(SQUARE.depth(p)[:2], [150.0, 10.0], rtol=1e-12)
    assert SQUARE.depth(p)[2] < 0
    np.testing.assert_allclose(DISC.depth([[500.0, 420.0]]), [130.0], rtol=1e-12)


@pytest.mark.parametrize(
    ("polygon", "match"),
    [
        ([(0, 0), (10, 0), (5, 1), (10, 10), (0, 10)], "convex"),
        ([(0, 0), (10, 0)], "three"),
        ([(0, 0), (5, 0), (10, 0), (5, 5)], "collinear"),
        ([(0, 0), (10, 0), (0, 10), (10, 10)], "convex"),  # a bow tie
    ],
)
def test_a_non_convex_or_degenerate_polygon_is_refused(polygon, match: str) -> None:
    with pytest.raises(trajopt.TrajoptError, match=match):
        NoFly(polygon=polygon)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"center": (0, 0)}, "radius"),
        ({"center": (0, 0), "radius": -1}, "radius"),
        ({"center": (0, 0), "radius": True}, "radius"),
        ({"center": "ab", "radius": 3}, "center"),
        ({"polygon": [(0, 0), (1, 0), (0, 1)], "radius": 3}, "either"),
        ({}, "either"),
    ],
)
def test_bad_no_fly_arguments_are_refused(kwargs, match: str) -> None:
    with pytest.raises(trajopt.TrajoptError, match=match):
        NoFly(**kwargs)


def test_check_as_flown_finds_an_intrusion_between_waypoints() -> None:
    """A straight segment whose ends lie outside the disc but which crosses it."""
    sc = trajopt.make_scenario(0)
    prob = Problem(sc, 240.0, "pf", [DISC])
    wp = np.array([[300.0, 380.0], [700.0, 380.0]])  # both 204 m from the centre
    flown = PiecewiseLinear(wp, 8.0)
    assert np.all(DISC.depth(wp) < 0)
    v = DISC.check(prob, flown)
    assert not v.satisfied and v.value == pytest.approx(130.0 - 40.0, rel=1e-12)
    assert v.details["deepest_at_s"] == 0.0  # the segment that starts at t = 0
    # A smooth curve is checked on its samples: the Bezier of a path that keeps away.
    far = NoFly(center=(900.0, 100.0), radius=50.0)
    assert far.check(prob, BezierTrajectory(np.linspace([0, 0], [1000, 1000], 31), 240.0)).satisfied


@pytest.mark.slow
def test_grid_form_removes_inside_nodes_and_crossing_moves() -> None:
    sc = trajopt.make_scenario(0)
    prob = Problem(sc, 240.0)
    grid = Grid.from_scenario(sc)
    for zone in (DISC, SQUARE, KITE):
        form = zone.grid_form(prob, grid)
        np.testing.assert_array_equal(form.node_allowed, ~_inside_oracle(zone, grid.nodes))
        blocked = set(zip(form.blocked_from.tolist(), form.blocked_action.tolist(), strict=True))
        s = np.linspace(0, 1, 2001)
        for g in range(grid.n_nodes):
            for a, (dx, dy) in enumerate(grid.actions.tolist()):
                ix, iy = divmod(g, grid.n)
                jx, jy = ix + dx, iy + dy
                if not (0 <= jx < grid.n and 0 <= jy < grid.n):
                    continue
                h = jx * grid.n + jy
                pts = grid.nodes[g] + s[:, None] * (grid.nodes[h] - grid.nodes[g])
                enters = _inside_oracle(zone, pts).any()
                ends_ok = form.node_allowed[g] and form.node_allowed[h]
                assert ((g, a) in blocked) == (enters and ends_ok) or not ends_ok


def test_convex_form_is_an_inner_approximation() -> None:
    """Every point a half-plane admits lies outside the zone, at any linearisation point."""
    rng = np.random.default_rng(5)
    for zone in (DISC, SQUARE, KITE):
        p0 = rng.uniform(0, 1000, (200, 2))
        a, b = zone.halfplanes(p0)
        q = rng.uniform(0, 1000, (200, 2000, 2))
        admitted = np.einsum("ij,ikj->ik", a, q) >= b[:, None]
        assert not np.any(admitted & (zone.depth(q.reshape(-1, 2)).reshape(200, 2000) > 1e-9))


@pytest.mark.parametrize("zone", [DISC, KITE], ids=["disc", "kite"])
def test_the_margin_covers_the_chord_between_points(zone: NoFly) -> None:
    """Two points at most l apart, each outside by margin_for(l), span a chord outside."""
    rng = np.random.default_rng(2)
    spacing = 20.0
    m = zone.margin_for(spacing)
    c = np.asarray(zone.center) if zone.is_disc else np.asarray(zone.polygon).mean(axis=0)
    theta = rng.uniform(0, 2 * np.pi, 20_000)
    a = c + 400 * rng.uniform(0, 1, (20_000, 1)) * np.stack([np.cos(theta), np.sin(theta)], 1)
    phi = rng.uniform(0, 2 * np.pi, 20_000)
    b = a + spacing * rng.uniform(0, 1, (20_000, 1)) * np.stack([np.cos(phi), np.sin(phi)], 1)
    keep = (zone.depth(a) <= -m) & (zone.depth(b) <= -m)
    assert keep.sum() > 1000
    assert np.all(zone.segment_depth(a[keep], b[keep]) <= 1e-9)
    if zone.is_disc:  # and the margin is tight: a chord of length l tangent-centred dips in
        r = zone.radius + m * 0.99
        half = spacing / 2
        a2 = c + np.array([-half, math.sqrt(r**2 - half**2)])
        b2 = c + np.array([half, math.sqrt(r**2 - half**2)])
        assert zone.segment_depth([a2], [b2])[0] > 0


def test_min_rate_checks_users_and_floors() -> None:
    sc = trajopt.make_scenario(0)
    res = trajopt.solve(sc, "dp")
    c = res.evaluation.per_ue_capacity
    k = int(np.argmin(c))
    prob = Problem(sc, 240.0, "pf", [MinRate(float(c[k]) * 1.01, users=[k])])
    v = prob.constraints[0].check(prob, res.trajectory, res.evaluation)
    assert not v.satisfied and v.details["worst_ue"] == k and v.margin < 0
    ok = MinRate([float(c[k]) * 0.99, 0.0], users=[k, 3]).check(
        prob, res.trajectory, res.evaluation
    )
    assert ok.satisfied and ok.margin == pytest.approx(float(c[k]) * 0.01, rel=1e-9)
    for bad, match in (({"r_min": -1}, "r_min"), ({"r_min": [1, 2]}, "one per"),
                       ({"r_min": 0.1, "users": [1, 1]}, "distinct"),
                       ({"r_min": 0.1, "users": [True]}, "indices")):  # fmt: skip
        with pytest.raises(trajopt.TrajoptError, match=match):
            MinRate(**bad)
    with pytest.raises(trajopt.TrajoptError, match=r"0\.\.99"):
        Problem(sc, 240.0, "pf", [MinRate(0.1, users=[100])])


def test_budgets_check_the_flight() -> None:
    sc = trajopt.make_scenario(0)
    res = trajopt.solve(sc, "dp")
    prob = Problem(sc, 240.0)
    length = np.linalg.norm(np.diff(res.waypoints, axis=0), axis=1).sum()
    assert MaxPathLength(length).check(prob, res.trajectory).satisfied
    assert not MaxPathLength(length - 1e-3).check(prob, res.trajectory).satisfied
    e = res.evaluation.energy_J
    assert EnergyBudget(e).check(prob, res.trajectory).satisfied
    v = EnergyBudget(e * 0.99).check(prob, res.trajectory)
    assert not v.satisfied and v.margin == pytest.approx(-0.01 * e, rel=1e-9)


def test_infeasible_reasons_name_their_cause() -> None:
    sc = trajopt.make_scenario(0)
    cases = [
        (NoFly(center=(1000, 1000), radius=10), "covers the destination"),
        (MaxPathLength(1000.0), "shorter than the straight line"),
        (EnergyBudget(25_000.0), "least energy"),
    ]
    for c, why in cases:
        res = trajopt.solve(sc, "dp", constraints=[c])
        assert res.status is trajopt.Status.INFEASIBLE and why in res.message
        assert res.stats["infeasible_because"] and res.waypoints is None


def test_files_round_trip_every_constraint() -> None:
    items = [DISC, KITE, MinRate(0.2, users=[3, 7]), MinRate([0.1, 0.3], users=[1, 2]),
             MaxPathLength(2000.0), EnergyBudget(35_000.0)]  # fmt: skip
    for c in items:
        back = constraint_from_dict(c.to_dict())
        assert back == c and back.to_dict() == c.to_dict()
    assert set(CONSTRAINTS) == {"no_fly", "min_rate", "max_path_length", "energy_budget"}
    with pytest.raises(trajopt.TrajoptError, match="valid: energy_budget, max_path_length"):
        constraint_from_dict({"type": "nofly"})
    with pytest.raises(trajopt.TrajoptError, match="unexpected keyword argument 'meters'"):
        constraint_from_dict({"type": "max_path_length", "meters": 3})


def test_a_problem_file_poses_objective_and_constraints(tmp_path) -> None:
    sc = trajopt.make_scenario(0)
    prob = Problem(sc, 240.0, "sum", [DISC, EnergyBudget(35_000.0)])
    data = prob.to_dict()
    assert data["constraints"][0] == {"type": "no_fly", "center": [500.0, 420.0], "radius": 130.0}
    back = Problem.from_dict(data)
    assert back.objective == "sum" and back.constraints == prob.constraints and back.T == 240.0
    path = tmp_path / "p.json"
    import json

    path.write_text(json.dumps(data))
    assert Problem.from_json(path).constraints == prob.constraints
