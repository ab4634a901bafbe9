"""trajopt.solve, Result, the METHODS registry and the Status vocabulary."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from problems import RESULT_KEYS, reference_scenario
from tolerances import TOL

import trajopt
from trajopt.errors import MissionError, TrajoptError, UnknownNameError
from trajopt.formulations.grid import GridProblem
from trajopt.methods import METHODS, Method
from trajopt.motion.trajectory import PiecewiseLinear
from trajopt.problem.evaluate import evaluate
from trajopt.problem.objectives import OBJECTIVES
from trajopt.problem.problem import Problem
from trajopt.result import Solution
from trajopt.solvers.cvxpy_backend import STATUS_MAP as CVXPY_STATUS
from trajopt.solvers.dp import bellman
from trajopt.solvers.ipopt import STATUS_MAP as IPOPT_STATUS
from trajopt.status import SOLUTION_PRESENT, Status, from_raw

REL = TOL["objective_rel"]


@pytest.fixture(scope="module")
def result() -> trajopt.Result:
    return trajopt.solve(reference_scenario(), method="dp", objective="pf", T=240.0)


# ---------------------------------------------------------------- Result of the DP
def test_result_fields(result: trajopt.Result) -> None:
    assert result.method == "dp"
    assert result.status is Status.OPTIMAL
    assert result.ok is True
    assert result.objective_name == "pf"
    assert result.T == 240.0 and result.dt == 8.0
    assert result.waypoints.shape == (31, 2)
    assert result.n_steps == 30
    assert isinstance(result.objective, float)
    assert result.iterations is None
    assert result.solve_time >= 0.0 and result.build_time >= 0.0
    assert result.stats["n_nodes"] == 169 and result.stats["n_actions"] == 9
    assert result.evaluation is not None and result.evaluation.objective_name == "pf"


def test_defaults_are_dp_pf_240() -> None:
    a = trajopt.solve(reference_scenario())
    assert (a.method, a.objective_name, a.T) == ("dp", "pf", 240.0)


@pytest.mark.parametrize("objective", ["pf", "sum", "p5"])
def test_objective_equals_dp_value(objective: str) -> None:
    sc = reference_scenario()
    res = trajopt.solve(sc, "dp", objective, 240.0)
    problem = Problem(sc, 240.0, objective)
    gp = GridProblem.build(
        sc, 30, lambda nodes: OBJECTIVES[objective](problem.channel.rates(nodes))
    )
    dp = bellman(gp)
    assert res.objective == pytest.approx(dp.value, rel=REL)
    assert res.objective == pytest.approx(res.stats["dp_value"], rel=REL)
    np.testing.assert_allclose(res.waypoints, dp.waypoints, rtol=0, atol=TOL["position_abs"])
    # And it is the discrete J of the waypoints, recomputed.
    assert res.objective == pytest.approx(evaluate(sc, res.waypoints, objective).objective, rel=REL)


def test_result_is_frozen(result: trajopt.Result) -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.objective = 0.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        result.waypoints[0, 0] = 5.0
    with pytest.raises(TypeError):
        result.stats["n_nodes"] = 1  # type: ignore[index]


def test_trajectory_is_the_flight(result: trajopt.Result) -> None:
    traj = result.trajectory
    assert isinstance(traj, PiecewiseLinear)
    assert traj.T == 240.0
    np.testing.assert_array_equal(traj.waypoints, result.waypoints)


def test_to_dict_has_cli_keys_and_is_json(result: trajopt.Result) -> None:
    d = result.to_dict()
    missing = RESULT_KEYS - set(d)
    assert not missing, missing
    back = json.loads(json.dumps(d, allow_nan=False))
    assert back["status"] == "optimal" and back["method"] == "dp"
    assert back["objective"] == result.objective
    assert len(back["waypoints"]) == 31 and len(back["per_ue_capacity"]) == 100
    assert back["capacity"] == result.evaluation.capacity


def test_summary_mentions_the_essentials(result: trajopt.Result) -> None:
    text = result.summary()
    assert "dp" in text and "optimal" in text and "pf" in text
    assert f"{result.objective:.10g}" in text
    assert len(text.splitlines()) <= 25  # one screen


def test_spacing_option() -> None:
    res = trajopt.solve(reference_scenario(), "dp", "pf", 240.0, spacing=50.0)
    assert res.ok and res.stats["n_nodes"] == 25 * 25 and res.stats["grid_spacing_m"] == 50.0
    k = (res.waypoints + 100.0) / 50.0
    np.testing.assert_allclose(k, np.rint(k), atol=TOL["position_abs"])


def test_problem() -> None:
    p = Problem(reference_scenario(), 240, "sum")
    assert p.n_steps == 30 and p.dt == 8.0 and p.T == 240.0 and isinstance(p.T, float)
    with pytest.raises(MissionError, match="T_min"):
        Problem(reference_scenario(), 16.0, "sum")


# ---------------------------------------------------------------- unknown names
def test_unknown_method_lists_valid_names() -> None:
    with pytest.raises(UnknownNameError, match="simplex") as info:
        trajopt.solve(reference_scenario(), method="simplex")
    for name in METHODS:
        assert name in str(info.value)


def test_unknown_objective_lists_valid_names() -> None:
    with pytest.raises(UnknownNameError, match="maxmean") as info:
        trajopt.solve(reference_scenario(), objective="maxmean")
    for name in ("pf", "sum", "p5"):
        assert name in str(info.value)


def test_unknown_option_lists_valid_names() -> None:
    with pytest.raises(TrajoptError, match="spacng") as info:
        trajopt.solve(reference_scenario(), spacng=50.0)
    assert "spacing" in str(info.value)


def test_method_options_come_from_signature() -> None:
    def run(problem: Problem, *, alpha: float = 1.0, beta: int = 2) -> Solution:
        return Solution(status=Status.SOLVER_ERROR)

    m = Method("x", run, "test")
    assert m.options == ("alpha", "beta")
    m.check_options({"alpha": 3.0})
    with pytest.raises(TrajoptError, match="gamma"):
        m.check_options({"gamma": 1})


def test_registry_holds_dp() -> None:
    assert "dp" in METHODS and METHODS["dp"].name == "dp" and METHODS["dp"].description


# ---------------------------------------------------------------- backends that fail
def test_failing_backend_gives_solver_error(monkeypatch: pytest.MonkeyPatch) -> None:
    def run(problem: Problem, *, knob: int = 0) -> Solution:
        raise RuntimeError(f"backend exploded at knob={knob}")

    monkeypatch.setitem(METHODS, "boom", Method("boom", run, "always fails"))
    res = trajopt.solve(reference_scenario(), method="boom", knob=3)
    assert res.status is Status.SOLVER_ERROR
    assert res.ok is False
    assert res.method == "boom"
    assert res.waypoints is None and res.objective is None and res.evaluation is None
    assert "backend exploded at knob=3" in res.message
    assert "RuntimeError" in res.raw_status or "RuntimeError" in res.message
    json.dumps(res.to_dict(), allow_nan=False)
    assert "solver_error" in res.summary()


def test_infeasible_backend_is_not_ok(monkeypatch: pytest.MonkeyPatch) -> None:
    def run(problem: Problem) -> Solution:
        return Solution(status=Status.INFEASIBLE, raw_status="infeasible", message="no way")

    monkeypatch.setitem(METHODS, "nope", Method("nope", run, "reports infeasible"))
    res = trajopt.solve(reference_scenario(), method="nope")
    assert res.status is Status.INFEASIBLE and not res.ok and res.objective is None


def test_objective_is_recomputed_not_trusted(monkeypatch: pytest.MonkeyPatch) -> None:
    """A backend's own claim about its value is ignored: J comes from the waypoints."""
    wp = np.linspace(0.0, 1.0, 31)[:, None] * np.array([1000.0, 1000.0])

    def run(problem: Problem) -> Solution:
        return Solution(status=Status.FEASIBLE, waypoints=wp, stats={"dp_value": 1e9})

    monkeypatch.setitem(METHODS, "liar", Method("liar", run, "claims too much"))
    sc = reference_scenario()
    res = trajopt.solve(sc, method="liar", objective="sum")
    assert res.ok
    assert res.objective == pytest.approx(evaluate(sc, wp, "sum", T=240.0).objective, rel=REL)
    assert res.objective < 1e3


def test_registering_does_not_leak() -> None:
    assert "boom" not in METHODS and "liar" not in METHODS


# ---------------------------------------------------------------- Status
def test_status_vocabulary() -> None:
    assert str(Status.OPTIMAL) == "optimal"
    assert Status("solver_error") is Status.SOLVER_ERROR
    assert Status.OPTIMAL in SOLUTION_PRESENT
    for s in (Status.INFEASIBLE, Status.UNBOUNDED, Status.SOLVER_ERROR, Status.NUMERICAL_ERROR):
        assert s not in SOLUTION_PRESENT
    assert from_raw(IPOPT_STATUS, "Solve_Succeeded") is Status.OPTIMAL
    assert from_raw(IPOPT_STATUS, "Maximum_Iterations_Exceeded") is Status.USER_LIMIT
    assert from_raw(CVXPY_STATUS, "infeasible") is Status.INFEASIBLE
    assert from_raw(CVXPY_STATUS, "something new") is Status.SOLVER_ERROR
    assert from_raw(IPOPT_STATUS, None) is Status.SOLVER_ERROR
    assert all(isinstance(v, Status) for v in {**IPOPT_STATUS, **CVXPY_STATUS}.values())


def test_public_namespace() -> None:
    for name in ("solve", "evaluate", "make_scenario", "Scenario", "Result", "Status", "METHODS"):
        assert hasattr(trajopt, name), name
