"""The labelled DP (trajopt.solvers.dp_labels) against brute force on tiny grids: every path
enumerated, its capacities and length computed from its waypoints, the rows checked on them.
QoS floors (one UE, two, every UE), a floor with a length budget, a floor no path meets, and
the incumbent it returns when it gives up."""

from __future__ import annotations

import numpy as np
import pytest
from test_dp_constrained import N_STEPS, _scenario
from test_mip_constraints import Capacities

import trajopt
from trajopt.formulations.arcs import ArcSet
from trajopt.formulations.grid import Grid
from trajopt.model.channel import Channel
from trajopt.problem.objectives import OBJECTIVES
from trajopt.solvers import dp_labels
from trajopt.solvers.dp_labels import best_path

#: Relative slack of "equal to the brute force" (sums of N_STEPS rewards).
RTOL = 1e-9


class Case:
    """A tiny network's arc graph, rewards, per-arc rates and every path by its arcs."""

    def __init__(self, seed: int) -> None:
        sc = _scenario(seed)
        self.paths = Capacities(sc, "pf")
        grid = Grid.from_scenario(sc)
        self.arcs = ArcSet.build(
            grid, N_STEPS, grid.index_of(sc.start), grid.index_of(sc.destination)
        )
        rates = Channel(sc).rates(grid.nodes)
        self.w = OBJECTIVES["pf"](rates)[self.arcs.tail]
        self.rate = rates[self.arcs.tail]  # (E, K)
        idx = np.rint((self.paths.xy - grid.lo) / grid.spacing).astype(int)
        self.nodes = idx[..., 0] * grid.n + idx[..., 1]  # (P, N+1)

    def floors(self, ues: list[int], q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows ``-sum_e R_k(tail_e) x_e <= -N q_k``."""
        return -self.rate[:, ues].T, -N_STEPS * np.asarray(q, dtype=float)

    def index(self, arcs_of_path: np.ndarray) -> int:
        """The brute force's index of a path given by its arcs."""
        nodes = np.r_[self.arcs.tail[arcs_of_path], self.arcs.head[arcs_of_path[-1]]]
        (hit,) = np.flatnonzero(np.all(self.nodes == nodes, axis=1))
        return int(hit)


def _check(case: Case, found, keep: np.ndarray) -> None:
    """``found`` is the brute force's optimum over the paths ``keep``."""
    assert found.status == "optimal"
    best = float(case.paths.j[keep].max())
    assert found.value == pytest.approx(best, rel=RTOL)
    p = case.index(found.arcs)
    assert keep[p] and case.paths.j[p] == pytest.approx(best, rel=RTOL)
    assert found.keep[found.arcs].all(), "the kept arcs hold the optimal path"


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_floors_equal_brute_force(seed: int) -> None:
    """Floors between what the free optimum gives the UEs it serves worst and their best."""
    case = Case(seed)
    c = case.paths.c
    free = c[int(np.argmax(case.paths.j))]
    k, j = (int(x) for x in np.argsort(free - c.max(axis=0))[:2])
    share = np.random.default_rng(seed).uniform(0.2, 0.8, 2)
    floor = free[[k, j]] + share * (c[:, [k, j]].max(axis=0) - free[[k, j]])
    for ues, q, keep in (
        ([k], floor[:1], c[:, k] >= floor[0]),
        ([k, j], floor, np.all(c[:, [k, j]] >= floor, axis=1)),
    ):
        cost, budget = case.floors(ues, q)
        assert not keep[int(np.argmax(case.paths.j))], "the floors must bind"
        _check(case, best_path(case.arcs, case.w, cost, budget, np.ones(len(ues), bool)), keep)


def test_a_floor_on_every_ue_and_a_length_budget_equal_brute_force() -> None:
    """Every UE's floor lazily (only the ones the best path breaks are solved), then with a
    length budget that is always solved."""
    case = Case(4)
    c, length = case.paths.c, case.paths.length
    q = float(np.quantile(c.min(axis=1), 0.7))
    cost, budget = case.floors(list(range(c.shape[1])), np.full(c.shape[1], q))
    lazy = np.ones(c.shape[1], bool)
    found = best_path(case.arcs, case.w, cost, budget, lazy)
    _check(case, found, c.min(axis=1) >= q)
    assert found.rows < c.shape[1], "the floors that never bind are not solved"
    metres = float(np.quantile(length, 0.4))
    found = best_path(case.arcs, case.w, np.vstack([case.arcs.length, cost]),
                      np.r_[metres * (1 + 1e-12), budget], np.r_[False, lazy])  # fmt: skip
    _check(case, found, (c.min(axis=1) >= q) & (length <= metres * (1 + 1e-12)))


def test_a_floor_no_path_meets_is_infeasible() -> None:
    case = Case(5)
    k = 2
    cost, budget = case.floors([k], [1.01 * case.paths.c[:, k].max()])
    found = best_path(case.arcs, case.w, cost, budget, np.array([True]))
    assert found.status == "infeasible" and found.arcs is None and found.keep is None


def test_giving_up_returns_the_best_path_seen_that_keeps_the_rows(monkeypatch) -> None:
    """One label short of what the exact passes need: the beam's path comes back, keeping
    the rows, worth no more than the optimum."""
    case = Case(0)
    c = case.paths.c
    free = c[int(np.argmax(case.paths.j))]
    ues = [int(x) for x in np.argsort(free - c.max(axis=0))[:3]]
    q = 0.5 * (free[ues] + c[:, ues].max(axis=0))
    keep = np.all(c[:, ues] >= q, axis=1)
    cost, budget = case.floors(ues, q)
    whole = best_path(case.arcs, case.w, cost, budget, np.zeros(3, bool))
    assert whole.status == "optimal"
    monkeypatch.setattr(dp_labels, "LABEL_CAP", whole.n_labels - 1)
    found = best_path(case.arcs, case.w, cost, budget, np.zeros(3, bool))
    assert found.status == "gave up" and found.keep is None and found.arcs is not None
    p = case.index(found.arcs)
    assert keep[p] and found.value == pytest.approx(case.paths.j[p], rel=RTOL)
    assert found.value <= whole.value


def test_the_mip_takes_the_labelled_path_and_equals_brute_force() -> None:
    """Through the method: the labelled DP's path is the MIP's start, and the MIP on its
    arcs returns the brute force's optimum."""
    case = Case(6)
    c = case.paths.c
    k = int(np.argmax(c.max(axis=0) - c[int(np.argmax(case.paths.j))]))
    q = float(np.quantile(c[:, k], 0.85))
    sc = _scenario(6)
    res = trajopt.solve(sc, "mip", "pf", N_STEPS * sc.delta,
                        constraints=[trajopt.MinRate(q, users=[k])])  # fmt: skip
    assert res.stats["labels_status"] == "optimal"
    assert res.stats["warm_start"] == "labelled DP path passed as MIP start"
    assert res.objective == pytest.approx(case.paths.j[c[:, k] >= q].max(), rel=RTOL)


@pytest.mark.parametrize("n_rows", [0, 1, 2, 3])
@pytest.mark.parametrize("n", [2, 3, 400, 1000])
def test_dominance_removes_only_dominated_labels(n_rows: int, n: int) -> None:
    """Random labels at a few waypoints, against the pairwise definition: a label goes only
    if another at its waypoint has ``v' >= v`` and ``s' <= s``; every Pareto point keeps one
    of its labels; with two rows or fewer, exactly one label of each Pareto point stays."""
    rng = np.random.default_rng(n_rows + n)
    head = rng.integers(0, 5, n)
    v = rng.integers(0, 12, n).astype(float)  # ties on purpose
    s = rng.integers(0, 12, (n, n_rows)).astype(float)
    kept = np.zeros(n, bool)
    kept[dp_labels._best(head, v, s, v, None)] = True
    same = head[:, None] == head[None, :]
    weakly = same & (v[:, None] >= v[None, :]) & np.all(s[:, None] <= s[None, :], axis=2)
    equal = same & (v[:, None] == v[None, :]) & np.all(s[:, None] == s[None, :], axis=2)
    dominated = (weakly & ~equal).any(axis=0)  # some label is at least as good, and better
    assert (equal & kept[:, None]).any(axis=0)[~dominated].all(), "a Pareto point went"
    assert 0 < kept.sum() and (dominated.any() or n < 10)
    if n_rows <= 2:
        assert not kept[dominated].any(), "a dominated label stayed"
        assert (equal & kept[:, None] & kept[None, :]).sum() == kept.sum(), "twins stayed"


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_floors_equal_brute_force_with_weak_bounds(seed: int, monkeypatch) -> None:
    """No Lagrangian bound and a beam of one: the labels' dominance carries the search."""
    monkeypatch.setattr(dp_labels, "LAMBDA_FACTORS", (0.0,))
    monkeypatch.setattr(dp_labels, "BEAM_WIDTH", 1)
    test_floors_equal_brute_force(seed)
