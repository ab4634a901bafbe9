"""Every registry entry on the same tiny problems, against brute force (as cvxpy's
``solver_test_helpers`` check every solver): each method, NLP backend, MIP backend and
objective answers with a status of the shared vocabulary and keeps what it claims.

A new backend or method is checked by adding it to its registry: nothing here names one.
The oracle enumerates every admissible path of a 4 x 4 grid, independently of the DP. An
objective a method does not declare (``Method.objectives``, ``capacity_objectives``) must be
refused before solving, naming it; a declared one must keep the method's claim.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from problems import tiny_grid_scenario

import trajopt
from trajopt.compare.presets import COMPARE_METHODS
from trajopt.errors import TrajoptError
from trajopt.methods import METHODS, Method
from trajopt.model.channel import Channel
from trajopt.problem.objectives import OBJECTIVES
from trajopt.solvers import NLP_SOLVERS
from trajopt.status import SOLUTION_PRESENT, Status

N_STEPS = 4
#: Relative slack of "equal to the optimum" / "not below the start": float rounding of J
#: summed over a few steps (the exact methods agree to ~1e-12 in practice).
RTOL = 1e-9


def _scenario(seed: int) -> trajopt.Scenario:
    return tiny_grid_scenario(seed, n_nodes=4, n_mbs=2, n_ue=10)


def brute_force(sc: trajopt.Scenario, objective: str) -> float:
    """The best discrete J over every path of ``N_STEPS`` grid moves within V_max * delta
    (a per-step objective summed over the steps, one of the capacities on their means)."""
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
    obj = OBJECTIVES[objective]
    rates = Channel(sc).rates(nodes).reshape(n, n, -1)
    start = np.rint((np.asarray(sc.start) - lo) / sc.grid_spacing).astype(int)
    dest = np.rint((np.asarray(sc.destination) - lo) / sc.grid_spacing).astype(int)
    seqs = np.array(list(itertools.product(range(len(moves)), repeat=N_STEPS)))
    pos = start + np.concatenate(
        [np.zeros((len(seqs), 1, 2), int), np.cumsum(moves[seqs], axis=1)], axis=1
    )
    ok = np.all((pos >= 0) & (pos < n), axis=(1, 2)) & np.all(pos[:, -1] == dest, axis=1)
    assert ok.sum() > 10, "the oracle's problem must have many feasible paths"
    pos = pos[ok]
    along = rates[pos[:, :-1, 0], pos[:, :-1, 1]]  # (P, N, K)
    if obj.additive:
        return float(obj(along.reshape(-1, along.shape[2])).reshape(along.shape[:2]).sum(1).max())
    return max(float(obj.of_capacity(c)) for c in along.mean(axis=1))


def declares(m: Method, objective: str) -> bool:
    """Whether the method's registry entry declares the objective (read from its fields,
    not from :meth:`Method.refusal`, which the test holds to them)."""
    obj = OBJECTIVES[objective]
    if not obj.additive:
        return objective in m.capacity_objectives
    return m.objectives is None or objective in m.objectives


def _check(res: trajopt.Result, best: float, claim: str, reference: float | None, metric: str):
    assert isinstance(res.status, Status)
    assert res.ok == (res.status in SOLUTION_PRESENT and res.waypoints is not None)
    if not res.ok:
        assert res.message, "a failure says why"
        return
    assert res.waypoints.shape == (N_STEPS + 1, 2)
    np.testing.assert_allclose(res.waypoints[[0, -1]], [[0, 0], [300, 300]], atol=1e-6)
    if claim == "grid-optimum" and res.status is Status.OPTIMAL:
        assert res.objective == pytest.approx(best, rel=RTOL, abs=1e-12)
    if claim == "not-below-start" and res.status is not Status.BELOW_REFERENCE:
        assert reference is not None
        value = getattr(res.evaluation, metric)
        assert value >= reference - RTOL * abs(reference)


# The second network in the slow tier: every entry still meets brute force in the fast one.
@pytest.fixture(scope="module", params=[0, pytest.param(1, marks=pytest.mark.slow)])
def case(request: pytest.FixtureRequest) -> tuple[trajopt.Scenario, dict[str, float]]:
    sc = _scenario(request.param)
    return sc, {obj: brute_force(sc, obj) for obj in OBJECTIVES}


@pytest.mark.parametrize("objective", sorted(OBJECTIVES))
@pytest.mark.parametrize("method", sorted(METHODS))
def test_every_method_on_every_objective(case, method: str, objective: str) -> None:
    sc, best = case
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
    sc, best = case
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

    sc, best = case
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
