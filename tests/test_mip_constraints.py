"""The MIP under the problem's constraint and objective objects: equal to the DP wherever the
DP is exact (the reference optima of tests/data/beyond.json, and random tiny grids against
the brute force of tests/test_dp_constrained.py), and against that brute force, extended
with the capacities, where the DP cannot go (QoS floors, max-min fairness). Infeasible
requests name their cause by the constraints' labels; the old options are thin aliases.

Every MIP case runs from the DP (its path as start and as the incumbent of the Lagrangian
elimination of arcs) and cold (the formulation alone), and both must equal the oracle.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from problems import reference_beyond, reference_scenario
from test_dp_constrained import N_STEPS, REFERENCE, Paths, _constraints, _disc_inside, _scenario
from tolerances import TOL

import trajopt
from trajopt.errors import TrajoptError
from trajopt.formulations.arcs import ArcSet
from trajopt.formulations.grid import Grid
from trajopt.formulations.mip_prune import prune
from trajopt.methods import METHODS, support_matrix
from trajopt.methods.mip import NO_FLY_POINT_RADIUS_M
from trajopt.model.channel import Channel
from trajopt.problem.constraints import EnergyBudget, MaxPathLength, MinRate, NoFly
from trajopt.problem.objectives import OBJECTIVES, energy_penalised
from trajopt.status import Status

T = N_STEPS * 8.0
STARTS = pytest.mark.parametrize("warm_start", ["dp", None], ids=["dp-start", "cold"])


class Capacities(Paths):
    """The brute force of tests/test_dp_constrained.py with each path's per-UE capacities
    ``c_k = (1/N) sum_{i<N} R_k(r_i)`` (computed from the rates at its waypoints)."""

    def __init__(self, sc: trajopt.Scenario, objective: str = "pf") -> None:
        super().__init__(sc, objective)
        rates = Channel(sc).rates(self.xy[:, :-1].reshape(-1, 2))
        self.c = rates.reshape(self.xy.shape[0], N_STEPS, -1).mean(axis=1)  # (P, K)
        self.maxmin = self.c.min(axis=1)


def assert_opt(value: float, best: float) -> None:
    assert value == pytest.approx(best, rel=TOL["mip_dp_rel"], abs=TOL["dp_value_abs"])


def _mip(sc, objective, constraints, warm_start, **kw) -> trajopt.Result:
    return trajopt.solve(
        sc, "mip", objective, T, constraints=constraints, warm_start=warm_start, **kw
    )


# ---------------------------------------------------------------- equal to the DP
@pytest.mark.parametrize("name", REFERENCE)
@pytest.mark.one_fast
def test_reference_optima_equal_the_dp(name: str) -> None:
    """The six constrained optima of beyond.json on the paper's network, from the DP."""
    case = reference_beyond()["constrained_dp_T240_pf"][name]
    res = trajopt.solve(reference_scenario(), "mip", "pf", 240.0, constraints=_constraints(case))
    assert res.status is Status.OPTIMAL and res.constraints_ok, res.message
    assert res.objective == pytest.approx(case["objective"], rel=TOL["mip_dp_rel"])
    assert res.stats["mip_gap"] <= TOL["mip_dp_rel"]


@pytest.mark.slow
def test_reference_energy_budget_cold() -> None:
    """The formulation alone (no DP start, no elimination) on the paper's energy budget."""
    case = reference_beyond()["constrained_dp_T240_pf"]["energy_budget"]
    res = trajopt.solve(
        reference_scenario(), "mip", "pf", 240.0, constraints=_constraints(case), warm_start=None
    )
    assert res.status is Status.OPTIMAL and res.stats["arcs_eliminated"] == 0
    assert res.objective == pytest.approx(case["objective"], rel=TOL["mip_dp_rel"])


def test_energy_penalty_equals_the_dp_at_paper_scale() -> None:
    sc = reference_scenario()
    obj = energy_penalised("pf", 2e-3)
    zone = [NoFly(center=(830.0, 220.0), radius=120.0)]
    for cons in ([], zone):
        dp = trajopt.solve(sc, "dp", obj, 240.0, constraints=cons)
        res = trajopt.solve(sc, "mip", obj, 240.0, constraints=cons)
        assert res.status is Status.OPTIMAL
        assert res.objective == pytest.approx(dp.objective, rel=TOL["mip_dp_rel"])
        assert res.evaluation.energy_J == pytest.approx(dp.evaluation.energy_J, rel=1e-6)


def _cases(paths: Capacities, rng: np.random.Generator) -> list[tuple[str, list, np.ndarray]]:
    """Constraints drawn for one tiny network, each with the paths that keep it."""
    c, r = rng.uniform(80, 220, 2), float(rng.uniform(40, 90))
    zone = NoFly(center=c, radius=r)
    in_zone = paths.avoiding(_disc_inside(c, r))
    tri = NoFly(polygon=[(60.0, 150.0), (240.0, 90.0), (180.0, 260.0)])
    in_tri = paths.avoiding(lambda p: tri.depth(p) > 0)
    share = rng.uniform(0.2, 0.8)
    length = paths.length.min() + share * (paths.length.max() - paths.length.min())
    joules = paths.energy.min() + share * (paths.energy.max() - paths.energy.min())
    k = int(rng.integers(paths.c.shape[1]))
    q = float(np.quantile(paths.c[:, k], 0.7))
    floor_all = float(np.quantile(paths.maxmin, 0.6))
    return [
        ("disc", [zone], in_zone),
        ("polygon", [tri], in_tri),
        ("length", [MaxPathLength(length)], paths.length <= length),
        ("energy", [EnergyBudget(joules)], paths.energy <= joules),
        ("both budgets", [MaxPathLength(length), EnergyBudget(joules)],
         (paths.length <= length) & (paths.energy <= joules)),
        ("zone + energy", [zone, EnergyBudget(joules)], in_zone & (paths.energy <= joules)),
        ("floor", [MinRate(q, users=[k])], paths.c[:, k] >= q),
        ("floor on all", [MinRate(floor_all)], paths.maxmin >= floor_all),
        ("floor + length", [MinRate(q, users=[k]), MaxPathLength(length)],
         (paths.c[:, k] >= q) & (paths.length <= length)),
    ]  # fmt: skip


@STARTS
@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.one_fast
def test_every_constraint_equals_brute_force(seed: int, warm_start: str | None) -> None:
    sc = _scenario(seed)
    paths = Capacities(sc, "pf")
    for what, cons, keep in _cases(paths, np.random.default_rng(seed)):
        res = _mip(sc, "pf", cons, warm_start)
        if not keep.any():
            assert res.status is Status.INFEASIBLE, what
            continue
        assert res.status is Status.OPTIMAL, (what, res.message)
        assert_opt(res.objective, float(paths.j[keep].max()))
        assert res.constraints_ok, what


@STARTS
@pytest.mark.parametrize("seed", [3, 4])
@pytest.mark.one_fast
def test_maxmin_equals_brute_force(seed: int, warm_start: str | None) -> None:
    """max min_k c_k, alone and with a zone, an energy budget and a floor."""
    sc = _scenario(seed)
    paths = Capacities(sc, "pf")
    rng = np.random.default_rng(seed)
    for what, cons, keep in [("free", [], np.ones(paths.j.shape, bool)), *_cases(paths, rng)]:
        res = _mip(sc, "maxmin", cons, warm_start)
        if not keep.any():
            assert res.status is Status.INFEASIBLE, what
            continue
        assert res.status is Status.OPTIMAL, (what, res.message)
        assert res.objective == pytest.approx(res.evaluation.per_ue_capacity.min(), rel=1e-15)
        assert_opt(res.objective, float(paths.maxmin[keep].max()))


@STARTS
def test_energy_penalty_equals_brute_force(warm_start: str | None) -> None:
    sc = _scenario(5)
    paths = Capacities(sc, "pf")
    lam = 2e-3
    joules = float(np.quantile(paths.energy, 0.5))
    for cons, keep in (([], np.ones(paths.j.shape, bool)),
                       ([EnergyBudget(joules)], paths.energy <= joules)):  # fmt: skip
        res = _mip(sc, energy_penalised("pf", lam), cons, warm_start)
        dp = trajopt.solve(sc, "dp", energy_penalised("pf", lam), T, constraints=cons)
        assert_opt(res.objective, float((paths.j - lam * paths.energy)[keep].max()))
        assert_opt(res.objective, dp.objective)


def test_a_zone_between_nodes_blocks_the_moves_through_it() -> None:
    """A disc on the middle of a diagonal of the free optimum removes no node but the
    diagonals through it: the MIP avoids those moves, as flown (the brute force samples
    every segment)."""
    sc = _scenario(6)
    paths = Capacities(sc, "sum")
    best = paths.xy[int(np.argmax(paths.j))]
    steps = np.diff(best, axis=0)
    i = int(np.flatnonzero(np.all(np.abs(steps) > 0, axis=1))[0])  # its first diagonal
    centre = tuple(0.5 * (best[i] + best[i + 1]))
    zone = NoFly(center=centre, radius=40.0)
    form = zone.grid_form(trajopt.Problem(sc, T, "sum"), Grid.from_scenario(sc))
    assert form.node_allowed.all() and form.blocked_from.size > 0
    keep = paths.avoiding(_disc_inside(centre, 40.0))
    assert not keep[int(np.argmax(paths.j))]
    for warm_start in ("dp", None):
        res = _mip(sc, "sum", [zone], warm_start)
        assert_opt(res.objective, float(paths.j[keep].max()))
        assert res.objective < paths.j.max() - 1e-9 and res.constraints_ok


def test_the_elimination_keeps_every_path_better_than_the_incumbent() -> None:
    """Every path that keeps the budget and is worth at least the incumbent has all its
    arcs kept (brute force over the paths), and some arcs go."""
    sc = _scenario(3)
    paths = Capacities(sc, "pf")
    grid = Grid.from_scenario(sc)
    start, dest = grid.index_of(sc.start), grid.index_of(sc.destination)
    arcs = ArcSet.build(grid, N_STEPS, start, dest)
    rewards = OBJECTIVES["pf"](Channel(sc).rates(grid.nodes))
    length = float(np.median(paths.length))
    keep_paths = paths.length <= length
    cost = grid.spacing * np.hypot(grid.actions[:, 0], grid.actions[:, 1])
    idx = np.rint(paths.xy / grid.spacing).astype(int)
    nodes = idx[..., 0] * grid.n + idx[..., 1]  # (P, N+1)
    # the incumbent: the sixth best path within the budget
    worse = np.flatnonzero(keep_paths)[np.argsort(-paths.j[keep_paths])[5]]
    incumbent = arcs.indicator(nodes[worse])
    cut = prune(arcs, rewards[arcs.tail], cost[arcs.action][None, :], np.array([length]),
                incumbent)  # fmt: skip
    assert 0 < cut.keep.sum() < arcs.n_arcs
    assert cut.bound >= paths.j[keep_paths].max() - 1e-9
    for p in np.flatnonzero(keep_paths & (paths.j >= paths.j[worse])):
        x = arcs.indicator(nodes[p])
        assert cut.keep[x > 0.5].all(), "an arc of a path better than the incumbent went"


# ---------------------------------------------------------------- infeasible, with the cause
def test_a_floor_above_the_best_path_is_refused_naming_it() -> None:
    sc = _scenario(2)
    paths = Capacities(sc)
    k = 3
    floor = MinRate(1.01 * float(paths.c[:, k].max()), users=[k])
    res = _mip(sc, "pf", [floor], "dp")
    assert res.status is Status.INFEASIBLE and res.raw_status == "presolve"
    (reason,) = res.stats["infeasible_because"]
    assert reason.startswith(floor.label()) and f"UE {k} asks" in reason


def test_a_floor_and_an_energy_budget_that_conflict_are_diagnosed() -> None:
    """Each keepable alone, not together: the diagnosis' verdicts are the brute force's,
    each constraint named by its label."""
    sc = _scenario(0)
    paths = Capacities(sc)
    joules = float(np.quantile(paths.energy, 0.3))
    cheap = paths.energy <= joules
    gap = paths.c.max(axis=0) - paths.c[cheap].max(axis=0)
    k = int(np.argmax(gap))
    assert gap[k] > 0
    q = 0.5 * (paths.c[cheap, k].max() + paths.c[:, k].max())
    floor, budget = MinRate(q, users=[k]), EnergyBudget(joules)
    res = _mip(sc, "pf", [floor, budget], "dp")
    assert res.status is Status.INFEASIBLE
    assert res.stats["diagnosis"] == {
        f"without {floor.label()}": "feasible",
        f"without {budget.label()}": "feasible",
    }
    because = res.stats["infeasible_because"]
    assert f"dropping {floor.label()} or {budget.label()} makes it feasible" in because
    assert any(f"UE {k}" in b and f"with {budget.label()}" in b for b in because)


def test_an_energy_budget_no_grid_path_keeps_is_refused_by_the_closed_form() -> None:
    from trajopt.motion.energy import least_energy

    sc = _scenario(3)
    paths = Capacities(sc)
    least = least_energy(math.dist(sc.start, sc.destination), T, sc.v_max)
    joules = 0.5 * (least + paths.energy.min())  # above any flight's least, below the grid's
    budget = EnergyBudget(joules)
    res = _mip(sc, "pf", [budget], "dp")
    assert res.status is Status.INFEASIBLE and res.raw_status == "presolve"
    assert res.message == (
        f"infeasible: {budget.label()} is below the least energy of any path of {N_STEPS} "
        f"steps ({paths.energy.min():.1f} J)"
    )


def test_a_length_and_an_energy_budget_that_conflict_are_diagnosed() -> None:
    """Hovering is the dearest way to spend time on this model: the shortest paths hover,
    so a budget of the shortest length and one of energy only paths that keep moving meet
    are each keepable alone, not together; no closed form decides two budgets, the MIP
    proves it and the diagnosis names both."""
    sc = _scenario(1)
    paths = Capacities(sc)
    shortest = paths.length <= paths.length.min() * (1 + 1e-9)
    joules = 0.5 * (paths.energy.min() + paths.energy[shortest].min())
    length, budget = MaxPathLength(float(paths.length.min())), EnergyBudget(joules)
    assert not (shortest & (paths.energy <= joules)).any() and (paths.energy <= joules).any()
    for warm_start in ("dp", None):
        res = _mip(sc, "pf", [length, budget], warm_start)
        assert res.status is Status.INFEASIBLE and res.raw_status != "presolve"
        assert res.stats["diagnosis"] == {
            f"without {length.label()}": "feasible",
            f"without {budget.label()}": "feasible",
        }
        assert res.stats["infeasible_because"] == [
            f"dropping {length.label()} or {budget.label()} makes it feasible"
        ]


# ---------------------------------------------------------------- aliases and declarations
def test_the_old_options_are_the_objects() -> None:
    sc = _scenario(4)
    paths = Capacities(sc)
    k, q = 2, float(np.quantile(paths.c[:, 2], 0.6))
    length = float(np.median(paths.length))
    cell = (100.0, 200.0)
    old = trajopt.solve(sc, "mip", "pf", T, min_rate={k: q}, max_path_length=length,
                        no_fly=[cell])  # fmt: skip
    objects = [MinRate([q], users=[k]), NoFly(center=cell, radius=NO_FLY_POINT_RADIUS_M),
               MaxPathLength(length)]  # fmt: skip
    new = trajopt.solve(sc, "mip", "pf", T, constraints=objects)
    assert old.objective == new.objective and np.array_equal(old.waypoints, new.waypoints)
    assert [v.constraint for v in old.verdicts] == [c.label() for c in objects]
    assert old.constraints_ok
    keep = (paths.c[:, k] >= q) & (paths.length <= length)
    keep &= ~np.any(np.all(np.abs(paths.xy - np.asarray(cell)) < 1e-9, axis=2), axis=1)
    assert_opt(old.objective, float(paths.j[keep].max()))


def test_a_no_fly_point_off_the_nodes_blocks_the_move_through_it() -> None:
    """(150, 0) is no node of the 100 m grid; the axial move (100, 0) -> (200, 0) passes
    through it and is blocked, as flown."""
    sc = _scenario(5)
    paths = Capacities(sc, "sum")
    res = trajopt.solve(sc, "mip", "sum", T, no_fly=[(150.0, 0.0)])
    keep = paths.avoiding(_disc_inside((150.0, 0.0), NO_FLY_POINT_RADIUS_M))
    assert keep.sum() < keep.size
    assert_opt(res.objective, float(paths.j[keep].max()))


def test_the_declarations_and_the_refusals() -> None:
    sc = _scenario(0)
    assert support_matrix()["mip"] == {
        "no_fly": "yes", "min_rate": "yes", "max_path_length": "yes", "energy_budget": "yes",
        "objectives": "any additive, maxmin", "energy_penalty": "yes",
        "altitude": "yes; max_path_length, no_fly",
        "fleets": "-", "uavs": "1",
    }  # fmt: skip
    takers = [m for m in METHODS if METHODS[m].refusal(trajopt.Problem(sc, T, "maxmin")) is None]
    assert takers == ["mip"]
    with pytest.raises(TrajoptError, match=r"cannot honour the objective 'maxmin'.*can: mip"):
        trajopt.solve(sc, "dp", "maxmin", T)
    with pytest.raises(TrajoptError, match=r"cannot honour the constraint min_rate.*can: .*mip"):
        trajopt.solve(sc, "dp", "pf", T, constraints=[MinRate(0.01)])
    with pytest.raises(TrajoptError, match="longterm replaces a per-step objective"):
        trajopt.solve(sc, "mip", "maxmin", T, longterm="pf_longterm")
    mine = trajopt.Objective("maxmin", None, "not the registered one", of_capacity=np.min)
    with pytest.raises(TrajoptError, match="cannot honour the objective 'maxmin'"):
        trajopt.solve(sc, "mip", mine, T)
