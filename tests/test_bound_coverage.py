"""trajopt.upper_bound over what it covers, on networks these tests draw afresh: every link law
(Hata, free space, the LoS/NLoS mixture, the crossed dipoles, the relay with backhaul), every
bounded objective (pf, sum, p5) on both metrics, and the side constraints (no-fly cells removed
only when wholly inside a zone, the path-length ellipse, the rest relaxed): never below any
feasible trajectory found (random flights, every method's answers, DPs)."""

from __future__ import annotations

import numpy as np
import pytest
from test_bound import QUICK, continuous_value, random_flight

import trajopt
from trajopt.formulations.bound_cells import Cells
from trajopt.formulations.bound_constraints import removed_cells
from trajopt.motion.trajectory import PiecewiseLinear
from trajopt.problem.constraints.no_fly import NOFLY_TOL_M

#: Seeds of the networks these tests draw, themselves drawn (used by no other test).
SEEDS = np.random.default_rng(20261223).integers(10_000, 1_000_000, 4).tolist()

LINKS = {
    "hata": {},
    "fspl": {"uav_link": "fspl"},
    "mixture-dipole": {"uav_link": "mixture", "antenna": "dipole"},
    "relay": {"backhaul": True},
}


def flights(sc: trajopt.Scenario, T: float, metric: str, rng: np.random.Generator,
            count: int) -> list[np.ndarray]:  # fmt: skip
    """Random feasible flights: waypoints every step (discrete) or corners every second."""
    n = sc.steps(T)
    if metric == "discrete":
        return [random_flight(sc, n, T / n, rng, (0.0, 0.5, 0.9)[i % 3]) for i in range(count)]
    return [random_flight(sc, int(T), 1.0, rng, (0.0, 0.5, 0.9)[i % 3]) for i in range(count)]


def value_of(problem: trajopt.Problem, pts: np.ndarray, metric: str) -> float:
    """The flight's value on ``metric`` (``pts`` as :func:`flights` makes them)."""
    sc, n = problem.scenario, problem.n_steps
    if metric == "discrete":
        return trajopt.evaluate(sc, pts, problem.objective_fn, T=problem.T).objective
    return continuous_value(sc, problem.objective, pts[:-1], n)


def keeps(problem: trajopt.Problem, pts: np.ndarray) -> bool:
    """Whether the flight keeps every side constraint, as flown."""
    traj = PiecewiseLinear(pts, problem.T)
    return all(c.check(problem, traj).satisfied for c in problem.constraints)


def assert_above_every_flight(problem: trajopt.Problem, metric: str, seed: int,
                              results: tuple = ()) -> trajopt.UpperBound:  # fmt: skip
    ub = trajopt.upper_bound(problem, metric=metric, **QUICK)
    rng = np.random.default_rng(seed)
    found = [
        value_of(problem, f, metric)
        for f in flights(problem.scenario, problem.T, metric, rng, 30)
        if keeps(problem, f)
    ]
    for res in results:
        assert res.ok, res.method
        ev = res.evaluation
        found.append(ev.objective if metric == "discrete" else ev.objective_continuous)
    assert len(found) >= 5  # enough feasible flights to mean something
    assert ub.value >= max(found)
    assert ub.reference is None or ub.value >= ub.reference
    return ub


@pytest.mark.parametrize("metric", ["discrete", "continuous"])
@pytest.mark.parametrize("objective", ["pf", "sum", "p5"])
@pytest.mark.one_fast
def test_every_objective_on_both_metrics_on_a_fresh_network(objective: str, metric: str) -> None:
    sc = trajopt.make_scenario(SEEDS[0], n_ue=12)
    dps = tuple(trajopt.solve(sc, "dp", objective, T=240.0, spacing=h) for h in (100.0, 50.0))
    assert_above_every_flight(trajopt.Problem(sc, 240.0, objective), metric, SEEDS[0], dps)


@pytest.mark.slow
@pytest.mark.parametrize("metric", ["discrete", "continuous"])
@pytest.mark.parametrize("objective", ["pf", "sum", "p5"])
@pytest.mark.parametrize("link", list(LINKS))
def test_every_link_objective_and_metric_on_fresh_networks(link: str, objective: str,
                                                           metric: str) -> None:  # fmt: skip
    seed = SEEDS[1 + list(LINKS).index(link) % 3]
    sc = trajopt.make_scenario(seed, n_ue=10, **LINKS[link])
    dps = tuple(trajopt.solve(sc, "dp", objective, T=240.0, spacing=h)
                for h in (100.0, 50.0, 25.0))  # fmt: skip
    assert_above_every_flight(trajopt.Problem(sc, 240.0, objective), metric, seed, dps)


# ----------------------------------------------------------------- side constraints


def test_a_cell_is_removed_only_when_wholly_inside_a_zone() -> None:
    """Every removed cell's points (corners and draws) lie inside the zone; every kept cell
    that the zone overlaps has a point outside it (a corner or a draw)."""
    rng = np.random.default_rng(SEEDS[2])
    sc = trajopt.make_scenario(SEEDS[2], n_ue=6)
    zones = [trajopt.NoFly(center=(430.0, 610.0), radius=137.0),
             trajopt.NoFly(polygon=[(600, 100), (900, 150), (820, 420), (640, 380)])]  # fmt: skip
    for zone in zones:
        problem = trajopt.Problem(sc, 240.0, "pf", [zone])
        cells = Cells(*sc.flight_square, 20.0)
        removed = removed_cells(problem, cells)
        assert removed.any() and not removed.all()
        ix, iy = np.meshgrid(np.arange(cells.n), np.arange(cells.n), indexing="ij")
        boxes = cells.boxes(ix.ravel(), iy.ravel())
        u = rng.uniform(0.0, 1.0, (boxes.shape[0], 40, 2))
        u[:, :4] = [[0, 0], [0, 1], [1, 0], [1, 1]]  # the corners first
        pts = boxes[:, None, :2] + u * (boxes[:, None, 2:] - boxes[:, None, :2])
        depth = zone.depth(pts.reshape(-1, 2)).reshape(pts.shape[:2])
        inside = depth > NOFLY_TOL_M
        flat = removed.ravel()
        assert inside[flat].all()
        assert not inside[~flat].all(axis=1).any()


@pytest.mark.slow
def test_a_no_fly_zone_on_the_best_path_sharpens_the_bound_above_every_flight_keeping_it(
) -> None:  # fmt: skip
    sc = trajopt.make_scenario(SEEDS[3], n_ue=12)
    free = trajopt.upper_bound(sc, "pf", cell=20.0, min_box=20.0, coarse=20.0, rounds=0,
                               reference=False)  # fmt: skip
    path = trajopt.solve(sc, "dp", "pf", T=240.0, spacing=20.0).waypoints
    zone = trajopt.NoFly(center=tuple(path[12]), radius=150.0)
    problem = trajopt.Problem(sc, 240.0, "pf", [zone])
    posed = trajopt.upper_bound(problem, cell=20.0, min_box=20.0, coarse=20.0, rounds=0,
                                reference=False)  # fmt: skip
    assert posed.value < free.value  # the zone removes cells the free bound's chain used
    assert posed.constraints == ((zone.label(), "cells removed"),)
    answers = (trajopt.solve(problem, "dp", spacing=25.0), trajopt.solve(problem, "ipopt"))
    for metric in ("discrete", "continuous"):
        assert_above_every_flight(problem, metric, SEEDS[3], answers)


def test_a_path_budget_removes_the_cells_beyond_its_ellipse() -> None:
    sc = trajopt.make_scenario(SEEDS[1], n_ue=12)
    budget = trajopt.MaxPathLength(1500.0)
    problem = trajopt.Problem(sc, 240.0, "pf", [budget])
    cells = Cells(*sc.flight_square, 20.0)
    removed = removed_cells(problem, cells)
    # the straight line's cells stay; the far corners (0, 1000) and (1000, 0) go
    line = np.linspace(sc.start, sc.destination, problem.n_steps + 1)
    assert not removed[cells.cell_of(line)].any()
    assert removed[cells.cell_of(np.array([[0.0, 1000.0], [1000.0, 0.0]]))].all()
    ub = assert_above_every_flight(problem, "discrete", SEEDS[1])
    free = trajopt.upper_bound(sc, "pf", **QUICK)
    assert ub.value <= free.value + 1e-9 * abs(free.value)
    assert keeps(problem, line) and ub.value >= value_of(problem, line, "discrete")


def test_the_other_constraints_are_relaxed_and_say_so() -> None:
    """A QoS floor and an energy budget: the bound is the free problem's, still above every
    flight that keeps them."""
    sc = trajopt.make_scenario(SEEDS[0], n_ue=12)
    cons = [trajopt.MinRate(0.02, users=[0]), trajopt.EnergyBudget(60_000.0)]
    problem = trajopt.Problem(sc, 240.0, "pf", cons)
    ub = trajopt.upper_bound(problem, **QUICK)
    assert [use for _, use in ub.constraints] == ["relaxed", "relaxed"]
    free = trajopt.upper_bound(sc, "pf", **QUICK)
    # the free DP keeps both (loose ones): the same reference, the same computation
    assert ub.reference == free.reference and ub.value == free.value
    assert_above_every_flight(problem, "discrete", SEEDS[0])


def test_a_reference_that_is_not_feasible_is_refused_naming_what_it_breaks() -> None:
    sc = trajopt.make_scenario(SEEDS[2], n_ue=6)
    n = sc.steps(240.0)
    jump = np.linspace(sc.start, sc.destination, n + 1)
    jump[5] = (1000.0, 0.0)  # far beyond one step's reach
    with pytest.raises(trajopt.TrajoptError, match="breaks speed"):
        trajopt.upper_bound(sc, "pf", reference=jump, **QUICK)
    line = np.linspace(sc.start, sc.destination, n + 1)
    zone = trajopt.NoFly(center=(500.0, 500.0), radius=100.0)
    with pytest.raises(trajopt.TrajoptError, match=r"breaks no_fly\(center=\[500, 500\]"):
        trajopt.upper_bound(trajopt.Problem(sc, 240.0, "pf", [zone]), reference=line, **QUICK)


def test_a_problem_is_taken_whole_and_not_beside_its_arguments() -> None:
    sc = trajopt.make_scenario(SEEDS[2], n_ue=6)
    problem = trajopt.Problem(sc, 160.0, "sum")
    ub = trajopt.upper_bound(problem, **QUICK)
    assert (ub.T, ub.objective) == (160.0, "sum")
    assert ub.value == trajopt.upper_bound(sc, "sum", 160.0, **QUICK).value
    with pytest.raises(trajopt.TrajoptError, match="takes its T, objective and constraints"):
        trajopt.upper_bound(problem, "pf")


@pytest.mark.slow
def test_without_a_feasible_reference_the_free_dp_guides_the_refinement() -> None:
    """A QoS floor the 20 m DP breaks: no reference keeps it, so nothing is pruned, but the
    free DP still says which cells to refine: the same boxes and the same bound as the free
    problem's (pruning never changes the value), not every cell refined."""
    sc = trajopt.make_scenario(SEEDS[3], n_ue=12)
    free = trajopt.upper_bound(sc, "pf", **QUICK)
    dp = trajopt.solve(sc, "dp", "pf", T=240.0, spacing=20.0)
    k = int(np.argmin(dp.evaluation.per_ue_capacity))
    floor = trajopt.MinRate(1.5 * float(dp.evaluation.per_ue_capacity[k]), users=[k])
    ub = trajopt.upper_bound(trajopt.Problem(sc, 240.0, "pf", [floor]), **QUICK)
    assert ub.reference is None and free.reference is not None
    assert ub.value == free.value and ub.n_boxes == free.n_boxes
    blind = trajopt.upper_bound(trajopt.Problem(sc, 240.0, "pf", [floor]), reference=False,
                                **QUICK)  # fmt: skip
    assert blind.n_boxes > 2 * ub.n_boxes  # unguided, every reachable cell is refined


@pytest.mark.slow
def test_never_below_the_ocp_the_mip_and_the_smoothed_dp() -> None:
    """The methods the other tests leave out, on a fresh network: the OCP's flight with UAV
    dynamics (a curve, sampled as flown), the MIP's and the Bezier-smoothed DP's."""
    sc = trajopt.make_scenario(SEEDS[1], n_ue=12)
    answers = (
        trajopt.solve(sc, "ocp", "pf", T=240.0),
        trajopt.solve(sc, "mip", "pf", T=240.0, time_limit=60.0),
        trajopt.solve(sc, "dp", "pf", T=240.0, smooth="bezier"),
    )
    for metric in ("discrete", "continuous"):
        assert_above_every_flight(trajopt.Problem(sc, 240.0, "pf"), metric, SEEDS[1], answers)
