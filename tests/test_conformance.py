"""Every registry entry on the same tiny problems, against brute force (as cvxpy's
``solver_test_helpers`` check every solver): each method, NLP backend, MIP backend and
objective answers with a status of the shared vocabulary and keeps what it claims.

A new backend or method is checked by adding it to its registry: nothing here names one.
The oracle enumerates every admissible path of a 4 x 4 grid, independently of the DP. An
objective a method does not declare (``Method.objectives``, ``capacity_objectives``) must be
refused before solving, naming it; a declared one must keep the method's claim. So must the
objective objects (weighted PF, the energy penalty) and every constraint type of the
registry (``Method.constraints``), one binding instance each, judged by the oracle's own
formulas (capacities, length and energy as flown, segments sampled against a zone).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from problems import tiny_grid_scenario
from test_dp_constrained import _power

import trajopt
from trajopt.compare.presets import COMPARE_METHODS
from trajopt.errors import TrajoptError
from trajopt.methods import METHODS, Method
from trajopt.model.channel import Channel
from trajopt.problem.constraints import CONSTRAINTS, Constraint
from trajopt.problem.objectives import OBJECTIVES, Objective, energy_penalised, weighted_pf
from trajopt.solvers import NLP_SOLVERS
from trajopt.status import SOLUTION_PRESENT, Status

N_STEPS = 4
#: Relative slack of "equal to the optimum" / "not below the start": float rounding of J
#: summed over a few steps (the exact methods agree to ~1e-12 in practice).
RTOL = 1e-9


def _scenario(seed: int) -> trajopt.Scenario:
    return tiny_grid_scenario(seed, n_nodes=4, n_mbs=2, n_ue=10)


class Oracle:
    """Every path of ``N_STEPS`` grid moves within V_max * delta from the start to the
    destination of a tiny grid, each with its waypoints, per-UE capacities, length and
    energy as flown (straight segments at constant speed; the rotary-wing power typed in
    tests/test_dp_constrained.py), enumerated independently of the grid code."""

    def __init__(self, sc: trajopt.Scenario, n_steps: int = N_STEPS) -> None:
        lo, hi = sc.flight_square
        n = round((hi - lo) / sc.grid_spacing) + 1
        reach = sc.v_max * sc.delta / sc.grid_spacing
        r = math.floor(reach)
        moves = np.array(
            [
                (dx, dy)
                for dx in range(-r, r + 1)
                for dy in range(-r, r + 1)
                if math.hypot(dx, dy) <= reach
            ]
        )
        ix, iy = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        nodes = lo + sc.grid_spacing * np.stack([ix.ravel(), iy.ravel()], axis=1)
        rates = Channel(sc).rates(nodes).reshape(n, n, -1)
        start = np.rint((np.asarray(sc.start) - lo) / sc.grid_spacing).astype(int)
        dest = np.rint((np.asarray(sc.destination) - lo) / sc.grid_spacing).astype(int)
        seqs = np.array(list(itertools.product(range(len(moves)), repeat=n_steps)))
        pos = start + np.concatenate(
            [np.zeros((len(seqs), 1, 2), int), np.cumsum(moves[seqs], axis=1)], axis=1
        )
        ok = np.all((pos >= 0) & (pos < n), axis=(1, 2)) & np.all(pos[:, -1] == dest, axis=1)
        assert ok.sum() > 10, "the oracle's problem must have many feasible paths"
        pos = pos[ok]
        self.xy = lo + sc.grid_spacing * pos.astype(float)  # (P, N+1, 2) [m]
        self.along = rates[pos[:, :-1, 0], pos[:, :-1, 1]]  # (P, N, K)
        self.c = self.along.mean(axis=1)  # (P, K)
        step = np.linalg.norm(np.diff(self.xy, axis=1), axis=2)
        self.length = step.sum(axis=1)
        self.energy = (_power(step / sc.delta) * sc.delta).sum(axis=1)

    def value(self, obj: Objective) -> np.ndarray:
        """``(P,)``: each path's J (per step summed, less the energy penalty; or of the
        capacities)."""
        if not obj.additive:
            return np.array([float(obj.of_capacity(c)) for c in self.c])
        p, n, k = self.along.shape
        return obj(self.along.reshape(-1, k)).reshape(p, n).sum(axis=1) - (
            obj.energy_weight * self.energy
        )

    def avoiding(self, centre: np.ndarray, radius: float) -> np.ndarray:
        """``(P,)``: the paths no segment of which (2001 points each) enters the disc."""
        t = np.linspace(0, 1, 2001)[None, None, :, None]
        a, b = self.xy[:, :-1, None, :], self.xy[:, 1:, None, :]
        d = np.linalg.norm(a + t * (b - a) - centre, axis=-1)
        return ~np.any(d < radius, axis=(1, 2))


def brute_force(sc: trajopt.Scenario, objective: str) -> float:
    """The best discrete J over every path (a per-step objective summed over the steps,
    one of the capacities on their means)."""
    return float(Oracle(sc).value(OBJECTIVES[objective]).max())


def declares(m: Method, objective: str) -> bool:
    """Whether the method's registry entry declares the objective (read from its fields,
    not from :meth:`Method.refusal`, which the test holds to them)."""
    obj = OBJECTIVES[objective]
    if not obj.additive:
        return objective in m.capacity_objectives
    return m.objectives is None or objective in m.objectives


def _check(
    res: trajopt.Result, best: float, claim: str, reference: float | None, metric: str,
    n_steps: int = N_STEPS,
) -> None:  # fmt: skip
    assert isinstance(res.status, Status)
    assert res.ok == (res.status in SOLUTION_PRESENT and res.waypoints is not None)
    if not res.ok:
        assert res.message, "a failure says why"
        return
    assert res.waypoints.shape == (n_steps + 1, 2)
    np.testing.assert_allclose(res.waypoints[[0, -1]], [[0, 0], [300, 300]], atol=1e-6)
    if claim == "grid-optimum" and res.status is Status.OPTIMAL:
        assert res.objective == pytest.approx(best, rel=RTOL, abs=1e-12)
    if claim == "not-below-start" and res.status is not Status.BELOW_REFERENCE:
        assert reference is not None
        value = getattr(res.evaluation, metric)
        assert value >= reference - RTOL * abs(reference)


# The second network in the slow tier: every entry still meets brute force in the fast one.
@pytest.fixture(scope="module", params=[0, pytest.param(1, marks=pytest.mark.slow)])
def case(request: pytest.FixtureRequest) -> tuple[trajopt.Scenario, dict[str, float], Oracle]:
    sc = _scenario(request.param)
    paths = Oracle(sc)
    return sc, {name: float(paths.value(obj).max()) for name, obj in OBJECTIVES.items()}, paths


@pytest.mark.parametrize("objective", sorted(OBJECTIVES))
@pytest.mark.parametrize("method", sorted(METHODS))
def test_every_method_on_every_objective(case, method: str, objective: str) -> None:
    sc, best, _ = case
    m = METHODS[method]
    T = N_STEPS * sc.delta
    if not declares(m, objective):
        with pytest.raises(TrajoptError, match=f"cannot honour the objective '{objective}'"):
            trajopt.solve(sc, method, objective, T)
        return
    res = trajopt.solve(sc, method, objective, T)
    assert res.method == method
    reference = None
    if m.start is not None:
        preset = COMPARE_METHODS[m.start]
        ref = trajopt.solve(sc, preset.method, objective, T, **preset.options)
        reference = getattr(ref.evaluation, m.metric)
    _check(res, best[objective], m.claim, reference, m.metric)
    if m.claim == "grid-optimum":
        assert res.status is Status.OPTIMAL, "an exact method on a tiny grid must prove it"


@pytest.mark.parametrize("objective", sorted(OBJECTIVES))
@pytest.mark.parametrize("solver", sorted(NLP_SOLVERS))
def test_every_nlp_backend(case, solver: str, objective: str) -> None:
    """Each backend, on each transcription it runs, from the DP: never below it."""
    sc, best, _ = case
    spec = NLP_SOLVERS[solver]
    if not spec.available():
        pytest.skip(f"CasADi here has no {spec.plugin} plugin")
    if not declares(METHODS["ipopt"], objective):
        pytest.skip(f"the NLP does not declare {objective!r} (the method test holds it to that)")
    for transcription in spec.transcriptions:
        res = trajopt.solve(
            sc, "ipopt", objective, N_STEPS * sc.delta, solver=solver, transcription=transcription
        )
        assert res.stats["solver"] == solver and res.stats["transcription"] == transcription
        _check(res, best[objective], "not-below-start", best[objective], "objective")


@pytest.mark.parametrize("objective", sorted(OBJECTIVES))
def test_every_mip_backend(case, objective: str) -> None:
    from trajopt.solvers.cvxpy_backend import MIP_SOLVERS

    sc, best, _ = case
    if not declares(METHODS["mip"], objective):
        pytest.skip(f"the MIP does not declare {objective!r} (the method test holds it to that)")
    for solver in MIP_SOLVERS:
        res = trajopt.solve(sc, "mip", objective, N_STEPS * sc.delta, solver=solver)
        _check(res, best[objective], "grid-optimum", None, "objective")
        assert res.status is Status.OPTIMAL, f"{solver}: {res.status} {res.message}"


def test_the_oracle_is_not_the_dp() -> None:
    """The brute force and the DP agree, and a worse path is seen as worse: the oracle can
    tell an optimum from a feasible path."""
    sc = _scenario(0)
    best = brute_force(sc, "pf")
    line = trajopt.evaluate(sc, np.linspace([0, 0], [300, 300], N_STEPS + 1), "pf")
    assert line.objective <= best + RTOL * abs(best)
    dp = trajopt.solve(sc, "dp", "pf", N_STEPS * sc.delta)
    assert dp.objective == pytest.approx(best, rel=RTOL)
    # max-min: the straight line's least capacity is no better than the best path's
    fair = brute_force(sc, "maxmin")
    assert trajopt.evaluate(sc, line.trajectory.waypoints, "maxmin").objective <= fair


# ---------------------------------------------------------------- objects of the problem
def _claim(m: Method, problem: trajopt.Problem) -> tuple[str, float | None]:
    """The method's claim on ``problem`` and its reference (its start preset's value), or
    no claim when that preset cannot pose the problem (a QoS floor for the DP)."""
    if m.start is None:
        return m.claim, None
    preset = COMPARE_METHODS[m.start]
    if METHODS[preset.method].refusal(problem) is not None:
        return "none", None
    ref = trajopt.solve(problem, preset.method, **preset.options)
    return m.claim, getattr(ref.evaluation, m.metric)


#: Objective objects beyond the registry's names, each built for a network of K UEs.
OBJECTIVE_OBJECTS = {
    "weighted_pf": lambda k: weighted_pf(np.linspace(0.5, 2.0, k)),
    "energy_penalised": lambda k: energy_penalised("pf", 2e-3),
}


def declares_object(m: Method, obj: Objective) -> bool:
    """Whether the method's fields declare an objective object (its base's name, and the
    energy penalty when it has one)."""
    base = obj.base if obj.base is not None else obj
    named = m.objectives is None or base.name in m.objectives
    return named and (m.energy_penalty or not obj.energy_weight)


@pytest.mark.parametrize("kind", sorted(OBJECTIVE_OBJECTS))
@pytest.mark.parametrize("method", sorted(METHODS))
def test_every_method_on_every_objective_object(case, method: str, kind: str) -> None:
    """Weighted PF and the energy penalty, against the oracle's J of each path (the energy
    as flown subtracted)."""
    sc, _, paths = case
    m = METHODS[method]
    obj = OBJECTIVE_OBJECTS[kind](sc.n_ue)
    problem = trajopt.Problem(sc, N_STEPS * sc.delta, obj)
    if not declares_object(m, obj):
        with pytest.raises(TrajoptError, match="cannot honour the"):
            trajopt.solve(problem, method)
        return
    res = trajopt.solve(problem, method)
    _check(res, float(paths.value(obj).max()), *_claim(m, problem), m.metric)
    if m.claim == "grid-optimum":
        assert res.status is Status.OPTIMAL, "an exact method on a tiny grid must prove it"


def _zone(paths: Oracle, best: int) -> tuple[Constraint, np.ndarray]:
    """A disc over the free optimum's waypoint farthest from both ends."""
    xy = paths.xy[best]
    far = np.minimum(np.linalg.norm(xy - xy[0], axis=1), np.linalg.norm(xy - xy[-1], axis=1))
    centre = xy[int(np.argmax(far))]
    return trajopt.NoFly(center=tuple(centre), radius=60.0), paths.avoiding(centre, 60.0)


def _floor(paths: Oracle, best: int) -> tuple[Constraint, np.ndarray]:
    """The UE the free optimum serves worst against its best, halfway to its best."""
    k = int(np.argmax(paths.c.max(axis=0) - paths.c[best]))
    q = 0.5 * float(paths.c[best, k] + paths.c[:, k].max())
    return trajopt.MinRate(q, users=[k]), paths.c[:, k] >= q


def _budget(amount: np.ndarray, best: int) -> float:
    """Halfway between the least any path spends and what the free optimum spends."""
    return 0.5 * float(amount.min() + amount[best])


#: A binding instance of each constraint type on the oracle's network, with the paths
#: that keep it (by the oracle's own formulas). A new type needs one here.
BINDING = {
    "no_fly": _zone,
    "min_rate": _floor,
    "max_path_length": lambda paths, best: (
        trajopt.MaxPathLength(_budget(paths.length, best)),
        paths.length <= _budget(paths.length, best),
    ),
    "energy_budget": lambda paths, best: (
        trajopt.EnergyBudget(_budget(paths.energy, best)),
        paths.energy <= _budget(paths.energy, best),
    ),
}


#: Steps of the constrained problems: with 4 the 16 paths of the grid leave an energy budget
#: nothing to bind on.
N_CONSTRAINED = 5


@pytest.fixture(scope="module")
def bound_case() -> tuple[trajopt.Scenario, Oracle]:
    """The first tiny network (seed 0, 1, ...) on which every instance of :data:`BINDING`
    binds: its free optimum breaks each, and some path keeps each."""
    for seed in range(20):
        sc = _scenario(seed)
        paths = Oracle(sc, N_CONSTRAINED)
        best = int(np.argmax(paths.value(OBJECTIVES["pf"])))
        masks = [make(paths, best)[1] for make in BINDING.values()]
        if all(keep.any() and not keep[best] for keep in masks):
            return sc, paths
    raise AssertionError("no tiny network on which every constraint binds")


@pytest.mark.parametrize("ctype", sorted(CONSTRAINTS))
@pytest.mark.parametrize("method", sorted(METHODS))
@pytest.mark.one_fast
def test_every_method_under_every_constraint(bound_case, method: str, ctype: str) -> None:
    """A method refuses a constraint type it does not declare, naming it; one that declares
    it returns a path that keeps it, or says why not, and an exact one the best path that
    keeps it."""
    sc, paths = bound_case
    m = METHODS[method]
    assert ctype in BINDING, f"no binding instance of the constraint type {ctype!r}"
    free = paths.value(OBJECTIVES["pf"])
    cons, keep = BINDING[ctype](paths, int(np.argmax(free)))
    problem = trajopt.Problem(sc, N_CONSTRAINED * sc.delta, "pf", [cons])
    if ctype not in m.constraints:
        with pytest.raises(TrajoptError, match=f"cannot honour the constraint {ctype}"):
            trajopt.solve(problem, method)
        return
    res = trajopt.solve(problem, method)
    _check(res, float(free[keep].max()), *_claim(m, problem), m.metric, N_CONSTRAINED)
    if res.ok and res.status is Status.OPTIMAL:
        assert res.constraints_ok, f"{method} calls optimal a path that breaks {cons.label()}"
    if m.claim == "grid-optimum":
        assert res.status is Status.OPTIMAL, "an exact method on a tiny grid must prove it"
