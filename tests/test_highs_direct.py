"""The direct HiGHS path (``trajopt.solvers.highs_direct``) against CVXPY's own solve.

From CVXPY's compiled parametric programme straight to HiGHS: the data it assembles are
CVXPY's bit for bit, and a whole MIP run (the LP relaxation and the MIP with the DP path
as MIP start) gives the same status, waypoints, objective and the MIP statistics HiGHS
reports, with and without side constraints, with the path on and off. Limits and
infeasibility are statuses, never exceptions, and what the path does not reproduce (the
switch off, options it does not pass as CVXPY would, another solver) goes through CVXPY.
"""

from __future__ import annotations

import math
import subprocess
import sys
import time
from collections.abc import Iterator
from typing import Any

import cvxpy as cp
import numpy as np
import pytest
from cvxpy.reductions.solvers.conic_solvers.highs_conif import HIGHS as CvxpyHighs
from problems import only_where_direct_backends_apply
from tolerances import same_bits

import trajopt
import trajopt.methods.mip as mip_method
from trajopt.solvers import cvxpy_backend as cb
from trajopt.solvers import cvxpy_compiled
from trajopt.solvers import highs_direct as hd
from trajopt.status import Status, from_raw

pytestmark = only_where_direct_backends_apply()
HIGHS = cb.get_mip_solver("HIGHS")
#: stats that are wall times, or say whether the formulation was already built
_VOLATILE = ("formulation_cached",)


def _compare(on: trajopt.Solution, off: trajopt.Solution) -> None:
    """Two runs of the same request: the same status, waypoints (bitwise), objective and
    every statistic that is not a wall time (LP relaxation value, MIP value, gap, dual
    bound, node count, diagnosis)."""
    assert (on.status, on.raw_status, on.message) == (off.status, off.raw_status, off.message)
    assert on.iterations == off.iterations
    assert same_bits(on.waypoints, off.waypoints)
    assert repr(on.objective) == repr(off.objective)
    keys = {k for k in on.stats.keys() | off.stats.keys() if not k.endswith("time_s")}
    for key in sorted(keys - set(_VOLATILE)):
        assert repr(on.stats.get(key)) == repr(off.stats.get(key)), key


@pytest.fixture
def served(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[bool]]:
    """Whether each solver call of a run went the direct way (True) or through CVXPY."""
    calls: list[bool] = []
    direct = hd.HighsDirect.backend_solve
    cvxpy_solve = cp.Problem.solve

    def fast(self: hd.HighsDirect, *args: Any, **kw: Any) -> Any:
        out = direct(self, *args, **kw)
        if out is not None:
            calls.append(True)
        return out

    def slow(self: cp.Problem, *args: Any, **kw: Any) -> Any:
        calls.append(False)
        return cvxpy_solve(self, *args, **kw)

    monkeypatch.setattr(hd.HighsDirect, "backend_solve", fast)
    monkeypatch.setattr(cp.Problem, "solve", slow)
    yield calls


def _both(
    monkeypatch: pytest.MonkeyPatch, served: list[bool], scenario: Any, horizon: float, **kw: Any
) -> tuple[trajopt.Solution, trajopt.Solution]:
    """The same request with the path on (every solve direct) and off (every one CVXPY's).

    Run once first: a problem's first solve is CVXPY's (the direct object is built at its
    second)."""
    monkeypatch.setattr(cvxpy_compiled, "ENABLED", True)
    trajopt.solve(scenario, "mip", "pf", horizon, **kw)
    served.clear()
    on = trajopt.solve(scenario, "mip", "pf", horizon, **kw)
    on_calls = list(served)
    served.clear()
    monkeypatch.setattr(cvxpy_compiled, "ENABLED", False)
    off = trajopt.solve(scenario, "mip", "pf", horizon, **kw)
    assert all(on_calls) and not any(served)
    assert len(on_calls) == len(served)
    return on, off


def _paper(seed: int = 7) -> Any:
    return trajopt.make_scenario(seed, "fixed", n_mbs=4, n_ue=100)


def _small(seed: int = 3) -> Any:
    return trajopt.make_scenario(seed, "fixed", n_mbs=2, n_ue=10)


@pytest.mark.parametrize("relaxation", [True, False])
@pytest.mark.parametrize("seed", [7, 11])
@pytest.mark.one_fast
def test_paper_size_run_is_the_same(
    monkeypatch: pytest.MonkeyPatch, served: list[bool], seed: int, relaxation: bool
) -> None:
    on, off = _both(monkeypatch, served, _paper(seed), 240.0, relaxation=relaxation)
    assert on.status is Status.OPTIMAL
    assert len(served) == (2 if relaxation else 1)
    if relaxation:
        assert on.stats["lp_relaxation_value"] is not None
    _compare(on, off)


@pytest.mark.parametrize(
    "side",
    [
        {},
        {"max_path_length": 2500.0},
        {"max_path_length": 2500.0, "relaxation": False},
    ],
)
@pytest.mark.one_fast
def test_paper_size_with_budgets_is_the_same(
    monkeypatch: pytest.MonkeyPatch, served: list[bool], side: dict
) -> None:
    on, off = _both(monkeypatch, served, _paper(8), 240.0, **side)
    assert on.status in (Status.OPTIMAL, Status.INFEASIBLE)
    _compare(on, off)


def _best_rates(ues: tuple[int, ...]) -> dict[int, float]:
    """Each UE's best time-averaged rate on the small scenario (the checks before solving)."""
    sol = trajopt.solve(_small(), "mip", "pf", 160.0, min_rate=dict.fromkeys(ues, 0.0))
    return sol.stats["min_rate_best_achievable"]


# Both shares branch for seconds: the full run only.
@pytest.mark.slow
@pytest.mark.parametrize("share", [0.5, 0.8])
def test_small_with_qos_is_the_same(
    monkeypatch: pytest.MonkeyPatch, served: list[bool], share: float
) -> None:
    """QoS rows (a MIP that branches): the same nodes, gap, bound and path. Cold: from the
    DP, the labelled DP proves the optimum and leaves the MIP nothing to branch on."""
    best = _best_rates((0, 4, 7))
    served.clear()
    targets = {k: share * b for k, b in best.items()}
    on, off = _both(monkeypatch, served, _small(), 160.0, min_rate=targets, max_hover_steps=3,
                    warm_start=None)  # fmt: skip
    assert on.status is Status.OPTIMAL
    _compare(on, off)


def test_small_plain_is_the_same(monkeypatch: pytest.MonkeyPatch, served: list[bool]) -> None:
    on, off = _both(monkeypatch, served, _small(5), 160.0)
    assert on.status is Status.OPTIMAL
    _compare(on, off)


@pytest.mark.slow  # the diagnosis's re-solves; test_infeasible_parameters_match_cvxpy is fast
def test_infeasible_is_infeasible_as_before(
    monkeypatch: pytest.MonkeyPatch, served: list[bool]
) -> None:
    """Targets each at (nearly) its UE's best, together out of reach: INFEASIBLE, proved by
    a solve, with the same diagnosis either way."""
    best = _best_rates((0, 4, 7))
    served.clear()
    targets = {k: 0.999 * b for k, b in best.items()}
    on, off = _both(monkeypatch, served, _small(), 160.0, min_rate=targets, max_path_length=1e4)
    assert on.status is Status.INFEASIBLE
    assert on.raw_status in ("infeasible", "lp_relaxation_infeasible")
    _compare(on, off)


@pytest.mark.parametrize("limit", [1e-4, 5e-3])
def test_tiny_time_limit_is_a_status(
    monkeypatch: pytest.MonkeyPatch, served: list[bool], limit: float
) -> None:
    """A limit that is gone before (or just at) the solve: a status, no exception."""
    for on in (True, False):
        monkeypatch.setattr(cvxpy_compiled, "ENABLED", on)
        sol = trajopt.solve(_paper(), "mip", "pf", 240.0, time_limit=limit)
        assert sol.status in (Status.USER_LIMIT, Status.OPTIMAL), sol.message


def _captured(monkeypatch: pytest.MonkeyPatch, **kw: Any) -> list[tuple[cp.Problem, dict]]:
    """The problems (and keywords) a paper-size run hands to ``solve_cvxpy``."""
    seen: list[tuple[cp.Problem, dict]] = []
    orig = mip_method.solve_cvxpy

    def spy(problem: cp.Problem, solver: Any, **opts: Any) -> Any:
        seen.append((problem, opts))
        return orig(problem, solver, **opts)

    monkeypatch.setattr(mip_method, "solve_cvxpy", spy)
    trajopt.solve(_paper(), "mip", "pf", 240.0, **kw)
    monkeypatch.setattr(mip_method, "solve_cvxpy", orig)
    return seen


@pytest.mark.filterwarnings("ignore:Solution may be inaccurate")
def test_past_deadline_and_iteration_limit_match_cvxpy(monkeypatch: pytest.MonkeyPatch) -> None:
    """A deadline already past (HiGHS gets the shortest limit) and an iteration limit of
    one (deterministic): the same status as CVXPY's solve with the same keywords."""
    (lp, _), (mip, kw) = _captured(monkeypatch)
    start = kw["mip_start"]
    for prob in (lp, mip):
        fast = hd.HighsDirect.from_problem(prob, HIGHS.solver)
        out = fast.solve(deadline=time.perf_counter() - 1.0, options={"presolve": "off"})
        assert out.status in (Status.USER_LIMIT, Status.OPTIMAL)
        opts = {"simplex_iteration_limit": 1, "presolve": "off"}
        out = fast.solve(options=opts, mip_start=start if prob is mip else None)
        if prob is mip:
            prob.solve(solver=HIGHS.solver, **opts, mip_start=start)
        else:
            prob.solve(solver=HIGHS.solver, **opts)
        assert out.raw_status == prob.status
        assert out.status is from_raw(cb.STATUS_MAP, prob.status)
        if out.values is not None:
            for var, mine in zip(fast.variables, out.values, strict=True):
                assert same_bits(mine, var.value), var.name()
            assert out.opt_val == prob.solution.opt_val


def test_infeasible_parameters_match_cvxpy(monkeypatch: pytest.MonkeyPatch) -> None:
    """A path-length budget no path keeps, set straight on the parameter: HiGHS says
    infeasible on both paths, and the variables are cleared as CVXPY clears them."""
    seen = _captured(monkeypatch, max_path_length=3000.0)
    _, (mip, _) = seen
    budget = next(p for p in mip.parameters() if p.name() == "budget")
    fast = hd.HighsDirect.from_problem(mip, HIGHS.solver)
    res = fast.backend_solve(mip, {"presolve": "off"}, time.perf_counter(), "HIGHS")
    assert res is not None and res.status is Status.OPTIMAL
    old = budget.value
    try:
        budget.value = np.array([1.0])
        res = fast.backend_solve(mip, {"presolve": "off"}, time.perf_counter(), "HIGHS")
        assert res is not None and res.status is Status.INFEASIBLE
        assert all(v.value is None for v in mip.variables())
        ref = cb.solve_cvxpy(mip, HIGHS, mip_rel_gap=1e-9)
        assert (res.status, res.raw_status, res.value) == (ref.status, ref.raw_status, ref.value)
    finally:
        budget.value = old


def test_backend_results_are_the_same(monkeypatch: pytest.MonkeyPatch) -> None:
    """``solve_cvxpy`` with and without the hook, on the same problems and keywords."""
    monkeypatch.setattr(cvxpy_compiled, "ENABLED", True)
    for prob, kw in _captured(monkeypatch, max_path_length=3000.0):
        kw = {k: v for k, v in kw.items() if k not in ("deadline", "direct")}
        hook = hd.direct_path(prob, HIGHS)
        assert hook is not None
        fast = cb.solve_cvxpy(prob, HIGHS, direct=hook, **kw)
        fast_x = [None if v.value is None else v.value.copy() for v in prob.variables()]
        slow = cb.solve_cvxpy(prob, HIGHS, **kw)
        for name in ("status", "raw_status", "value", "iterations", "mip_gap",
                     "mip_gap_solver", "mip_dual_bound", "mip_node_count",
                     "mip_start_passed", "feasible", "message"):  # fmt: skip
            assert repr(getattr(fast, name)) == repr(getattr(slow, name)), name
        for mine, var in zip(fast_x, prob.variables(), strict=True):
            assert same_bits(mine, var.value)


def test_assembled_data_are_cvxpys_and_the_check_can_fail(monkeypatch: pytest.MonkeyPatch) -> None:
    """The data handed to HiGHS equal CVXPY's bit for bit; one reward changed by an ulp
    (or a wrong tensor entry) is seen, and the object is refused."""
    (lp, _), (mip, _) = _captured(monkeypatch, max_path_length=3000.0)
    for prob in (lp, mip):
        fast = hd.HighsDirect.from_problem(prob, HIGHS.solver)
        data = prob.get_problem_data(HIGHS.solver)[0]
        c, a, b, _ = fast.data()
        assert same_bits(c, data["c"]) and same_bits(b, data["b"])
        assert np.array_equal(a.indptr, data["A"].indptr)
        assert np.array_equal(a.indices, data["A"].indices)
        assert same_bits(a.data, data["A"].data)

        reward = next(p for p in prob.parameters() if p.name() == "reward")
        bumped = reward.value.copy()
        bumped[0] = np.nextafter(bumped[0], -np.inf)
        c2, *_ = fast.data({reward: bumped})
        assert not same_bits(c2, data["c"])

        broken = hd.HighsDirect.from_problem(prob, HIGHS.solver)._prog
        tensor = broken._tensor.copy()
        tensor.data[-1] = np.nextafter(tensor.data[-1], np.inf)
        broken._tensor = tensor
        with pytest.raises(hd.UnsupportedProblem):
            broken.check()


def test_the_run_comparison_can_fail(monkeypatch: pytest.MonkeyPatch, served: list[bool]) -> None:
    """A one-ulp change of a waypoint, or of the LP relaxation value, fails the comparison."""
    on, off = _both(monkeypatch, served, _small(5), 160.0)
    wp = off.waypoints.copy()
    wp[1, 0] = np.nextafter(wp[1, 0], np.inf)
    with pytest.raises(AssertionError):
        _compare(on, type(off)(**{**off.__dict__, "waypoints": wp}))
    stats = dict(off.stats)
    stats["lp_relaxation_value"] = np.nextafter(stats["lp_relaxation_value"], np.inf)
    with pytest.raises(AssertionError):
        _compare(on, type(off)(**{**off.__dict__, "stats": stats}))


def test_status_map_is_cvxpys() -> None:
    """Every HiGHS model status: this path's status is CVXPY's read through trajopt's map."""
    import highspy

    for name in dir(highspy.HighsModelStatus):
        if not name.startswith("k"):
            continue
        cvx = CvxpyHighs.STATUS_MAP.get(name)
        expected = Status.SOLVER_ERROR if cvx is None else from_raw(cb.STATUS_MAP, cvx)
        assert from_raw(hd.STATUS_MAP, name) is expected, name


def test_fallbacks(monkeypatch: pytest.MonkeyPatch) -> None:
    """Switched off, another solver, a problem that is not DPP or has no parameters, or
    options it does not pass as CVXPY would: no direct object, or None from the hook."""
    (lp, _), _ = _captured(monkeypatch)
    monkeypatch.setattr(cvxpy_compiled, "ENABLED", False)
    assert hd.direct_path(lp, HIGHS) is None and hd.direct_solver(lp) is None
    monkeypatch.setattr(cvxpy_compiled, "ENABLED", True)
    assert hd.direct_path(lp, HIGHS) is not None
    if "SCIPY" in cb.MIP_SOLVERS:
        assert hd.direct_path(lp, cb.MIP_SOLVERS["SCIPY"]) is None

    x = cp.Variable(2)
    p = cp.Parameter(2, value=np.ones(2))
    not_dpp = cp.Problem(cp.Minimize(cp.sum(x)), [x >= cp.multiply(p, p), x <= 3])
    assert not not_dpp.is_dpp() and hd.direct_solver(not_dpp) is None
    no_params = cp.Problem(cp.Minimize(cp.sum(x)), [x >= 1])
    assert hd.direct_solver(no_params) is None
    for _ in range(3):  # first seen, then refused, then remembered
        assert hd.direct_for(not_dpp) is None
    assert hd._CACHE[id(not_dpp)][2]

    first = cp.Problem(cp.Minimize(cp.sum(x)), [x >= p])
    assert hd.direct_for(first) is None  # its first solve is CVXPY's
    built = hd.direct_for(first)
    assert built is not None and hd.direct_for(first) is built
    del first
    assert all(entry[0]() is not None for entry in hd._CACHE.values())  # the dead one went

    fast = hd.HighsDirect.from_problem(lp, HIGHS.solver)
    for bad in ({"highs_options": {"presolve": "on"}}, {"write_model_file": "m.lp"}):
        assert fast.backend_solve(lp, bad, time.perf_counter(), "HIGHS") is None


def test_unsupported_options_go_through_cvxpy(
    monkeypatch: pytest.MonkeyPatch, served: list[bool]
) -> None:
    """``highs_options`` (a nested mapping CVXPY unpacks): every solve is CVXPY's, as before."""
    monkeypatch.setattr(cvxpy_compiled, "ENABLED", True)
    nested = {"highs_options": {"mip_feasibility_tolerance": 1e-6}}
    sol = trajopt.solve(_paper(), "mip", "pf", 240.0, solver_options=nested)
    assert sol.status is Status.OPTIMAL
    assert served and not any(served)


@pytest.mark.slow  # the paper-size MIP with presolve on, twice
def test_user_solver_options_are_the_same(
    monkeypatch: pytest.MonkeyPatch, served: list[bool]
) -> None:
    """HiGHS options of the user's (presolve on, an iteration limit): the same either way."""
    for opts in ({"presolve": "on"}, {"simplex_iteration_limit": 3}):
        served.clear()
        on, off = _both(monkeypatch, served, _paper(9), 240.0, solver_options=opts)
        _compare(on, off)


@pytest.mark.slow
def test_import_trajopt_does_not_load_it() -> None:
    code = "import sys, trajopt; print('trajopt.solvers.highs_direct' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_solve_reports_a_solution_value() -> None:
    """``opt_val`` is CVXPY's ``solution.opt_val`` (offset and sign for Maximize)."""
    sc = _small(5)
    seen: list[cp.Problem] = []
    orig = mip_method.solve_cvxpy

    def spy(problem: cp.Problem, solver: Any, **opts: Any) -> Any:
        seen.append(problem)
        return orig(problem, solver, **opts)

    mip_method.solve_cvxpy = spy
    try:
        trajopt.solve(sc, "mip", "pf", 160.0)
    finally:
        mip_method.solve_cvxpy = orig
    for prob in seen:
        fast = hd.HighsDirect.from_problem(prob, HIGHS.solver)
        out = fast.solve(options={"presolve": "off"})
        prob.solve(solver=HIGHS.solver, presolve="off")
        assert out.opt_val == prob.solution.opt_val
        assert math.isfinite(out.opt_val) and out.raw_status == prob.status
