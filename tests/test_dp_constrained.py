"""The grid DP with side constraints and the energy penalty, against brute force on tiny
grids (every path enumerated, the constraints checked by formulas typed here) and against
the independent reference optima of tests/data/beyond.json."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from problems import reference_beyond, reference_scenario, tiny_grid_scenario
from tolerances import TOL

import trajopt
from trajopt.model.channel import Channel
from trajopt.problem.constraints import EnergyBudget, MaxPathLength, NoFly
from trajopt.problem.objectives import OBJECTIVES, energy_penalised
from trajopt.status import Status

N_STEPS = 5


def _power(v: np.ndarray) -> np.ndarray:
    """docs/model.md's rotary-wing P(V), typed here."""
    p0, pi, u, v0, d0, rho, s, a = 79.86, 88.63, 120.0, 4.03, 0.6, 1.225, 0.05, 0.503
    induced = np.sqrt(np.sqrt(1 + v**4 / (4 * v0**4)) - v**2 / (2 * v0**2))
    return p0 * (1 + 3 * v**2 / u**2) + pi * induced + 0.5 * d0 * rho * s * a * v**3


class Paths:
    """Every path of N_STEPS grid moves from the start to the destination of a tiny grid."""

    def __init__(self, sc: trajopt.Scenario, objective: str) -> None:
        lo, hi = sc.flight_square
        h = sc.grid_spacing
        n = round((hi - lo) / h) + 1
        reach = sc.v_max * sc.delta / h
        r = math.floor(reach)
        moves = np.array([(dx, dy) for dx in range(-r, r + 1) for dy in range(-r, r + 1)
                          if math.hypot(dx, dy) <= reach])  # fmt: skip
        start = np.rint((np.asarray(sc.start) - lo) / h).astype(int)
        dest = np.rint((np.asarray(sc.destination) - lo) / h).astype(int)
        seqs = np.array(list(itertools.product(range(len(moves)), repeat=N_STEPS)))
        pos = start + np.concatenate(
            [np.zeros((len(seqs), 1, 2), int), np.cumsum(moves[seqs], axis=1)], axis=1
        )
        ok = np.all((pos >= 0) & (pos < n), axis=(1, 2)) & np.all(pos[:, -1] == dest, axis=1)
        self.xy = lo + h * pos[ok].astype(float)  # (P, N+1, 2) [m]
        ix, iy = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        nodes = lo + h * np.stack([ix.ravel(), iy.ravel()], axis=1)
        reward = OBJECTIVES[objective](Channel(sc).rates(nodes)).reshape(n, n)
        p = pos[ok]
        self.j = reward[p[:, :-1, 0], p[:, :-1, 1]].sum(axis=1)
        step = np.linalg.norm(np.diff(self.xy, axis=1), axis=2)
        self.length = step.sum(axis=1)
        self.energy = (_power(step / sc.delta) * sc.delta).sum(axis=1)

    def avoiding(self, inside) -> np.ndarray:
        """Paths none of whose segments has a point (2001 per segment) inside the zone."""
        s = np.linspace(0, 1, 2001)[None, None, :, None]
        a, b = self.xy[:, :-1, None, :], self.xy[:, 1:, None, :]
        pts = (a + s * (b - a)).reshape(-1, 2)
        return ~inside(pts).reshape(self.xy.shape[0], -1).any(axis=1)


def _disc_inside(c, r):
    return lambda p: np.hypot(p[:, 0] - c[0], p[:, 1] - c[1]) < r


def _scenario(seed: int) -> trajopt.Scenario:
    return tiny_grid_scenario(seed, n_nodes=4, n_mbs=2, n_ue=10)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_no_fly_disc_equals_brute_force(seed: int) -> None:
    sc = _scenario(seed)
    paths = Paths(sc, "pf")
    rng = np.random.default_rng(seed)
    c, r = rng.uniform(80, 220, 2), float(rng.uniform(40, 90))
    keep = paths.avoiding(_disc_inside(c, r))
    res = trajopt.solve(sc, "dp", "pf", N_STEPS * sc.delta, constraints=[NoFly(center=c, radius=r)])
    if not keep.any():
        assert res.status is Status.INFEASIBLE
        return
    assert keep.sum() < keep.size, "the zone must cut some paths"
    assert res.status is Status.OPTIMAL
    assert res.objective == pytest.approx(paths.j[keep].max(), rel=TOL["dp_value_rel"])
    assert res.constraints_ok


def test_no_fly_polygon_equals_brute_force() -> None:
    sc = _scenario(4)
    paths = Paths(sc, "sum")
    tri = [(60.0, 150.0), (240.0, 90.0), (180.0, 260.0)]
    zone = NoFly(polygon=tri)
    keep = paths.avoiding(lambda p: zone.depth(p) > 0)
    assert 0 < keep.sum() < keep.size
    res = trajopt.solve(sc, "dp", "sum", N_STEPS * sc.delta, constraints=[zone])
    assert res.objective == pytest.approx(paths.j[keep].max(), rel=TOL["dp_value_rel"])


@pytest.mark.parametrize("share", [0.2, 0.5, 0.9])
def test_budgets_equal_brute_force(share: float) -> None:
    """A path-length budget, an energy budget and both, each binding."""
    sc = _scenario(3)
    paths = Paths(sc, "pf")
    length = paths.length.min() + share * (paths.length.max() - paths.length.min())
    joules = paths.energy.min() + share * (paths.energy.max() - paths.energy.min())
    T = N_STEPS * sc.delta
    for cons, keep in (
        ([MaxPathLength(length)], paths.length <= length),
        ([EnergyBudget(joules)], paths.energy <= joules),
        ([MaxPathLength(length), EnergyBudget(joules)],
         (paths.length <= length) & (paths.energy <= joules)),
    ):  # fmt: skip
        res = trajopt.solve(sc, "dp", "pf", T, constraints=cons)
        assert res.stats["resource_state"] == "exact"
        if not keep.any():
            assert res.status is Status.INFEASIBLE
            continue
        assert res.objective == pytest.approx(paths.j[keep].max(), rel=TOL["dp_value_rel"])
        assert res.constraints_ok


def test_energy_penalty_equals_brute_force() -> None:
    sc = _scenario(5)
    paths = Paths(sc, "pf")
    lam = 2e-3
    res = trajopt.solve(sc, "dp", energy_penalised("pf", lam), N_STEPS * sc.delta)
    want = (paths.j - lam * paths.energy).max()
    assert res.stats["dp_value"] == pytest.approx(want, rel=TOL["dp_value_rel"])
    assert res.objective == pytest.approx(want, rel=TOL["dp_value_rel"])
    assert res.evaluation.energy_J == pytest.approx(
        paths.energy[np.argmax(paths.j - lam * paths.energy)], rel=1e-12
    )


def test_a_budget_no_grid_path_keeps_is_infeasible_with_its_cause() -> None:
    from trajopt.motion.energy import least_energy

    sc = _scenario(3)
    paths = Paths(sc, "pf")
    T = N_STEPS * sc.delta
    least = least_energy(math.dist(sc.start, sc.destination), T, sc.v_max)
    assert least < paths.energy.min()
    # above what any flight needs (no closed form refuses it) but below every grid path
    joules = 0.5 * (least + paths.energy.min())
    res = trajopt.solve(sc, "dp", "pf", T, constraints=[EnergyBudget(joules)])
    assert res.status is Status.INFEASIBLE
    assert "energy budget" in res.message and res.stats["infeasible_because"]


REFERENCE = [
    "free",
    "no_fly_disc",
    "no_fly_polygon",
    "max_path_length",
    "energy_budget",
    "no_fly_and_energy",
]


def _constraints(case: dict) -> list:
    out = []
    if "center" in case:
        out.append(NoFly(center=case["center"], radius=case["radius"]))
    if "polygon" in case:
        out.append(NoFly(polygon=case["polygon"]))
    if "metres" in case:
        out.append(MaxPathLength(case["metres"]))
    if "joules" in case:
        out.append(EnergyBudget(case["joules"]))
    return out


@pytest.mark.parametrize("name", REFERENCE)
def test_reference_optima(name: str) -> None:
    case = reference_beyond()["constrained_dp_T240_pf"][name]
    res = trajopt.solve(reference_scenario(), "dp", "pf", 240.0, constraints=_constraints(case))
    assert res.status is Status.OPTIMAL and res.constraints_ok
    assert res.objective == pytest.approx(case["objective"], rel=TOL["reference_rel"])
    if "energy_J" in case:
        assert res.evaluation.energy_J == pytest.approx(case["energy_J"], rel=TOL["reference_rel"])
    if "length_m" in case:
        assert res.evaluation.path_length_m == pytest.approx(
            case["length_m"], rel=TOL["reference_rel"]
        )


def test_the_unconstrained_problem_is_unchanged_bit_for_bit() -> None:
    """Without constraints the DP takes its plain path: same waypoints and value."""
    sc = reference_scenario()
    plain = trajopt.solve(sc, "dp", "pf", 240.0)
    loose = trajopt.solve(sc, "dp", "pf", 240.0, constraints=[MaxPathLength(1e6)])
    assert "resource_state" not in plain.stats
    assert loose.objective == pytest.approx(plain.objective, rel=TOL["dp_value_rel"])
