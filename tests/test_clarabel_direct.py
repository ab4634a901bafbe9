"""The direct Clarabel path (``trajopt.solvers.clarabel_direct``) against CVXPY's own solve.

From CVXPY's compiled parametric programme straight to Clarabel: the data it assembles,
the step and the optimal value it returns are CVXPY's bit for bit (the value as
``problem.solution.opt_val``; ``problem.value``, CVXPY's re-evaluation of the objective at
the solution, agrees to rounding), on the SCA subproblem with random feasible data, on
toy problems with objective offsets (Minimize and Maximize), and on a whole SCA run,
which gives the same waypoints, objective, iterations and history with the path off.
Failures are statuses (infeasible data, a solver exception), never exceptions, and what
the path does not reproduce falls back to CVXPY.
"""

from __future__ import annotations

import math
from typing import Any

import cvxpy as cp
import numpy as np
import pytest
import scipy.sparse as sp
from problems import only_where_direct_backends_apply
from tolerances import TOL, same_bits

import trajopt
from trajopt.formulations.sca import nsd_factor, subproblem
from trajopt.solvers import clarabel_direct as cd
from trajopt.solvers import cvxpy_compiled
from trajopt.solvers.conic import get_conic_solver, solve_conic
from trajopt.status import Status

pytestmark = only_where_direct_backends_apply()
CLARABEL = get_conic_solver("CLARABEL")
#: Subproblem tolerance of the tests (the SCA method's own is CONIC_TOL).
SOLVER_TOL = 1e-9
VALUE_RTOL = TOL["cvxpy_value_rel"]


def _sca_data(rng: np.random.Generator, n: int, model: str) -> dict[str, Any]:
    """Random feasible subproblem data for ``N = n``: a wiggly path whose steps keep the
    speed limit, random gradients and NSD factors, a random trust radius."""
    m = n - 1
    max_step = 0.2  # km
    heading = rng.uniform(0, 2 * np.pi)
    steps = 0.5 * max_step * np.c_[np.cos(heading), np.sin(heading)] * np.ones((n, 1))
    steps += rng.uniform(-0.2, 0.2, size=(n, 2)) * max_step
    path = np.vstack([np.zeros(2), np.cumsum(steps, axis=0)]) + rng.uniform(-1, 1, 2)
    assert np.all(np.hypot(*np.diff(path, axis=0).T) < max_step)
    hess = rng.normal(size=(m, 2, 2))
    return {
        "center_km": path[1:-1],
        "grad": rng.normal(size=(m, 2)),
        "factor": nsd_factor(hess + np.swapaxes(hess, 1, 2)) if model == "second" else None,
        "radius_km": float(rng.uniform(0.005, 0.1)),
        "start_km": path[0],
        "destination_km": path[-1],
        "max_step_km": max_step,
        "square_km": (float(path.min() - 0.05), float(path.max() + 0.05)),
    }


def _compare(problem: cp.Problem, fast: cd.ClarabelDirect, values: dict, variables) -> None:
    """The direct solve against ``solve_conic``'s (CVXPY's) on the same data: same data
    handed to Clarabel, same status, iterations, variables and optimal value."""
    data = problem.get_problem_data("CLARABEL")[0]
    p, q, a, b, _ = fast.data(values)
    theirs_p = sp.triu(data.get("P", sp.csc_array(p.shape))).tocsc()
    for mine, theirs in ((p, theirs_p), (a, sp.csc_array(data["A"]))):
        assert np.array_equal(mine.indptr, theirs.indptr)
        assert np.array_equal(mine.indices, theirs.indices)
        assert same_bits(mine.data, theirs.data)
    assert same_bits(q, data["c"]) and same_bits(b, data["b"])

    out = fast.solve(values, tol=SOLVER_TOL)
    ref = solve_conic(problem, CLARABEL, tol=SOLVER_TOL)
    conic = out.conic()
    assert (conic.status, conic.raw_status) == (ref.status, ref.raw_status)
    assert out.cvxpy_status == problem.status
    assert out.iterations == ref.iterations == problem.solver_stats.num_iters
    for var, mine in zip(variables, out.values, strict=True):
        assert same_bits(mine, var.value), var.name()
    if ref.status in (Status.OPTIMAL, Status.OPTIMAL_INACCURATE):
        assert out.value == problem.solution.opt_val  # bitwise: the same sum
        assert out.value == pytest.approx(problem.value, rel=VALUE_RTOL, abs=VALUE_RTOL)
    else:
        assert math.isnan(out.value)


@pytest.mark.parametrize("model", ["first", "second"])
@pytest.mark.parametrize("n", [2, 7, 30])
def test_sca_subproblem_bit_identical(n: int, model: str) -> None:
    sub = subproblem(n, model)
    rng = np.random.default_rng(1000 * n + len(model))
    with sub.lock:
        sub.set(**_sca_data(rng, n, model))
        fast = cd.ClarabelDirect.from_problem(sub.problem, (sub.step,))
        for k in range(4):
            data = _sca_data(rng, n, model)
            if k == 3:  # explicit zeros in the data: the patterns must not move
                data["grad"] = np.zeros_like(data["grad"])
                data["factor"] = None
            sub.set(**data)
            _compare(sub.problem, fast, sub.values(**data), (sub.step,))


def test_the_comparison_can_fail() -> None:
    """Other data than CVXPY's (one gradient entry changed by an ulp) is seen."""
    n, model = 7, "second"
    sub = subproblem(n, model)
    rng = np.random.default_rng(7)
    with sub.lock:
        data = _sca_data(rng, n, model)
        sub.set(**data)
        fast = cd.ClarabelDirect.from_problem(sub.problem, (sub.step,))
        values = sub.values(**data)
        grad = values[sub.params["grad"]].copy()
        grad[0, 0] = np.nextafter(grad[0, 0], np.inf)
        values[sub.params["grad"]] = grad
        with pytest.raises(AssertionError):
            _compare(sub.problem, fast, values, (sub.step,))


def test_infeasible_is_a_status() -> None:
    """End points farther apart than N steps at the speed limit: infeasible, no exception."""
    n = 5
    sub = subproblem(n, "second")
    rng = np.random.default_rng(3)
    with sub.lock:
        data = _sca_data(rng, n, "second")
        sub.set(**data)
        fast = cd.ClarabelDirect.from_problem(sub.problem, (sub.step,))
        data["destination_km"] = data["start_km"] + np.array([(n + 1) * data["max_step_km"], 0])
        sub.set(**data)
        out = fast.solve(sub.values(**data), tol=SOLVER_TOL)
        assert out.status is Status.INFEASIBLE and out.raw_status == "PrimalInfeasible"
        assert out.values == (None,) and math.isnan(out.value)
        _compare(sub.problem, fast, sub.values(**data), (sub.step,))


def test_solver_exception_is_a_status(monkeypatch: pytest.MonkeyPatch) -> None:
    x, a = cp.Variable(2), cp.Parameter(2, value=np.ones(2))
    fast = cd.ClarabelDirect.from_problem(cp.Problem(cp.Minimize(cp.sum_squares(x - a))), (x,))

    def boom(*args: Any, **kwargs: Any) -> None:
        raise RuntimeError("the solver broke\nwith a traceback below")

    monkeypatch.setattr(cd.clarabel, "DefaultSolver", boom)
    out = fast.solve()
    assert out.status is Status.SOLVER_ERROR and out.raw_status == "RuntimeError"
    assert out.message == "CLARABEL: the solver broke" and out.values == (None,)
    conic = out.conic()
    assert conic.status is Status.SOLVER_ERROR and conic.raw_status == "RuntimeError"


def test_failed_status_reads_as_cvxpy_reports_it() -> None:
    """A Clarabel status CVXPY raises on (NumericalError) reads as solve_conic's."""
    x, a = cp.Variable(2), cp.Parameter(2, value=np.ones(2))
    problem = cp.Problem(cp.Minimize(cp.sum_squares(x - a)), [x >= 0])
    fast = cd.ClarabelDirect.from_problem(problem, (x,))
    opts = {"max_step_fraction": 2.0}  # steps past the boundary: NumericalError
    out = fast.solve(options=opts)
    ref = solve_conic(problem, CLARABEL, options=opts)
    assert out.raw_status == "NumericalError" and out.status is Status.SOLVER_ERROR
    conic = out.conic()
    assert (conic.status, conic.raw_status, conic.message) == (
        ref.status, ref.raw_status, ref.message,
    )  # fmt: skip


def test_status_map_is_cvxpys() -> None:
    """Every Clarabel status maps as CVXPY's status string read by trajopt's CVXPY map."""
    import clarabel
    from cvxpy.reductions.solvers.conic_solvers.clarabel_conif import CLARABEL as CVX

    from trajopt.solvers.cvxpy_backend import STATUS_MAP

    names = [s for s in dir(clarabel.SolverStatus) if not s.startswith("_")]
    assert set(names) == set(cd.STATUS_MAP)
    for name in names:
        assert cd.STATUS_MAP[name] is STATUS_MAP[CVX.STATUS_MAP.get(name, "solver_error")], name


def _toys() -> list[tuple[cp.Problem, tuple[cp.Variable, ...], dict]]:
    """A Minimize QP (matrix variable, equality and bounds) and a Maximize SOCP, both with
    constant and parametric objective offsets, and their parameters."""
    x = cp.Variable((2, 3), name="X")
    y = cp.Variable(3, name="y")
    a = cp.Parameter((2, 3), name="a")
    c = cp.Parameter(name="c")
    lo = cp.Parameter(3, name="lo")
    qp = cp.Problem(
        cp.Minimize(cp.sum_squares(x - a) + cp.sum_squares(y) + 2 * c + 5.0),
        [cp.sum(x, axis=0) == y, y >= lo, x[0, :] <= 1.0],
    )
    z = cp.Variable(3, name="z")
    g = cp.Parameter(3, name="g")
    r = cp.Parameter(nonneg=True, name="r")
    socp = cp.Problem(
        cp.Maximize(g @ z - cp.sum_squares(z) + c - 3.0),
        [cp.norm(z, 2) <= r, z[0] >= -0.5],
    )
    return [(qp, (y, x), {"a": a, "c": c, "lo": lo}), (socp, (z,), {"g": g, "c": c, "r": r})]


def test_toy_problems_min_and_max_with_offsets() -> None:
    rng = np.random.default_rng(11)
    for problem, variables, params in _toys():
        assert problem.is_dpp()
        for p in params.values():
            p.value = np.abs(rng.normal(size=p.shape))
        fast = cd.ClarabelDirect.from_problem(problem, variables)
        for _ in range(3):
            values = {}
            for name, p in params.items():
                v = rng.normal(size=p.shape)
                values[p] = np.abs(v) + 0.1 if name == "r" else v - (name == "lo")
                p.value = values[p]
            _compare(problem, fast, values, variables)
            assert problem.status == "optimal"
            # the offset is in: the value is the objective at the step, not the solver's
            assert fast.solve(values, tol=SOLVER_TOL).value == pytest.approx(
                problem.objective.value, rel=VALUE_RTOL, abs=VALUE_RTOL
            )


def test_fallbacks(monkeypatch: pytest.MonkeyPatch) -> None:
    """What the path does not reproduce gives None (the caller uses solve_conic)."""
    monkeypatch.setattr(cvxpy_compiled, "ENABLED", True)
    x = cp.Variable(2)
    a = cp.Parameter(2, value=np.ones(2))
    ok = cp.Problem(cp.Minimize(cp.sum_squares(x - a)), [x >= 0])
    assert cd.direct_solver(ok, (x,)) is not None
    # not DPP: a parameter times a parameter times a variable
    b = cp.Parameter(value=2.0)
    assert cd.direct_solver(cp.Problem(cp.Minimize(cp.sum(b * b * x)), [x >= 0]), (x,)) is None
    # a variable the programme does not hold
    assert cd.direct_solver(ok, (cp.Variable(2),)) is None
    # a parameter without a value
    unset = cp.Problem(cp.Minimize(cp.sum(b * x)), [x >= cp.Parameter(2)])
    assert cd.direct_solver(unset, (x,)) is None
    monkeypatch.setattr(cvxpy_compiled, "SUPPORTED_CVXPY", ("0.0.",))
    assert cd.direct_solver(ok, (x,)) is None
    monkeypatch.setattr(cvxpy_compiled, "SUPPORTED_CVXPY", (cp.__version__,))
    assert cd.direct_solver(ok, (x,)) is not None
    monkeypatch.setattr(cvxpy_compiled, "ENABLED", False)
    assert cd.direct_solver(ok, (x,)) is None


def test_options_it_takes() -> None:
    take = cd.ClarabelDirect.accepts_options
    assert take(None) and take({}) and take({"max_iter": 5, "tol_feas": 1e-7})
    for bad in ({"nope": 1}, {"max_iter": "five"}, {"direct_solve_method": "nonsense"},
                {"use_quad_obj": False}, {"accept_unknown": True}):  # fmt: skip
        assert not take(bad), bad


class _Counter:
    """Wraps ClarabelDirect.solve to count its calls; switches the direct backends on (the
    suite also runs with them off)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        monkeypatch.setattr(cvxpy_compiled, "ENABLED", True)
        self.calls = 0
        inner = cd.ClarabelDirect.solve

        def solve(obj: cd.ClarabelDirect, *args: Any, **kwargs: Any) -> cd.DirectOutcome:
            self.calls += 1
            return inner(obj, *args, **kwargs)

        monkeypatch.setattr(cd.ClarabelDirect, "solve", solve)


def _without_times(history: list[dict]) -> list[dict]:
    return [{k: v for k, v in h.items() if k != "time_s"} for h in history]


@pytest.mark.parametrize("options", [{}, {"solver_options": {"max_iter": 1}}])
def test_whole_sca_run_is_the_same(monkeypatch: pytest.MonkeyPatch, options: dict) -> None:
    """The paper scenario's SCA run, with and without the path: same waypoints, objective,
    iterations, statuses, messages and history (the path off by the direct backends' switch)."""
    sc = trajopt.make_scenario(0, "fixed", n_mbs=4, n_ue=100)
    counter = _Counter(monkeypatch)
    fast = trajopt.solve(sc, "sca", "pf", 240.0, **options)
    assert counter.calls == fast.iterations > 0, "the direct path was used"
    monkeypatch.setattr(cvxpy_compiled, "ENABLED", False)
    plain = trajopt.solve(sc, "sca", "pf", 240.0, **options)
    assert counter.calls == fast.iterations, "switched off, it is not used"
    assert (fast.status, fast.raw_status, fast.message, fast.iterations) == (
        plain.status, plain.raw_status, plain.message, plain.iterations,
    )  # fmt: skip
    if options:
        assert fast.status is Status.SOLVER_ERROR and "CLARABEL user_limit" in fast.message
    else:
        assert fast.status is Status.OPTIMAL
    assert same_bits(fast.waypoints, plain.waypoints)
    assert fast.objective == plain.objective
    assert _without_times(fast.stats["history"]) == _without_times(plain.stats["history"])


@pytest.mark.parametrize("model", ["first", "second"])
@pytest.mark.one_fast
def test_whole_sca_ocp_run_is_the_same(monkeypatch: pytest.MonkeyPatch, model: str) -> None:
    """The OCP formulation's subproblems take the path too (its slack ``s >= 0`` is a
    constraint, not an attribute CVXPY would swap for a new variable), the start's
    projection (always the second model's subproblem) and the stages' each their own: a
    short run on the paper scenario, with and without it, gives the same trajectory and
    history."""
    sc = trajopt.make_scenario(0, "fixed", n_mbs=4, n_ue=100)
    opts = {"formulation": "ocp", "h": 4.0, "max_iter": 12, "model": model}
    counter = _Counter(monkeypatch)
    fast = trajopt.solve(sc, "sca", "pf", 240.0, **opts)
    assert counter.calls >= fast.iterations > 0, "the direct path was used"
    monkeypatch.setattr(cvxpy_compiled, "ENABLED", False)
    calls = counter.calls
    plain = trajopt.solve(sc, "sca", "pf", 240.0, **opts)
    assert counter.calls == calls, "switched off, it is not used"
    assert (fast.status, fast.message, fast.iterations) == (
        plain.status, plain.message, plain.iterations,
    )  # fmt: skip
    assert same_bits(fast.waypoints, plain.waypoints)
    assert fast.objective == plain.objective
    assert _without_times(fast.stats["history"]) == _without_times(plain.stats["history"])


def test_options_it_does_not_take_go_through_cvxpy(monkeypatch: pytest.MonkeyPatch) -> None:
    sc = trajopt.make_scenario(0, "fixed", n_mbs=4, n_ue=100)
    counter = _Counter(monkeypatch)
    res = trajopt.solve(sc, "sca", "pf", 240.0, max_iter=3,
                        solver_options={"accept_unknown": True})  # fmt: skip
    assert res.iterations == 3 and counter.calls == 0


@pytest.mark.parametrize("opts", [{}, {"formulation": "ocp", "h": 4.0, "max_iter": 3}])
def test_a_refused_compilation_is_a_status(monkeypatch: pytest.MonkeyPatch, opts: dict) -> None:
    """When CVXPY refuses to canonicalise a subproblem's data, both formulations report a
    solver error naming the solver and the exception, and build no fast path."""
    from trajopt.formulations.sca import CompiledProgramme

    def refuse(self: Any, solver: str) -> bool:
        raise cp.error.SolverError("no canonical form today")

    monkeypatch.setattr(CompiledProgramme, "compile", refuse)
    monkeypatch.setattr(cvxpy_compiled, "ENABLED", True)
    built: list[Any] = []
    monkeypatch.setattr(cd, "direct_path", lambda *a: built.append(a))
    sc = trajopt.make_scenario(0, "fixed", n_mbs=4, n_ue=100)
    res = trajopt.solve(sc, "sca", "pf", 240.0, **opts)
    assert res.status is Status.SOLVER_ERROR
    assert "CLARABEL SolverError: no canonical form today" in res.message
    assert built == [], "no direct path after a refusal"
