"""The waypoint NLP's NumPy stage maps (pf): the mapped SX functions' numbers to rounding, the
value's reverse derivative its gradient, and the same optimum; only large programmes carry a
near-UE window, and the objectives with no NumPy stage keep their SX functions."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from tolerances import TOL

import trajopt
from trajopt.formulations import near_window, numpy_stage_map, waypoints
from trajopt.formulations.surrogates import stage_functions


def _small() -> trajopt.Scenario:
    # every continuation stage converges (a stage stopped at its cap ends wherever rounding
    # has taken it): 49 iterations either way, objectives 3e-16 apart
    return trajopt.make_scenario(2, n_ue=40, n_mbs=3)


@pytest.fixture
def fresh() -> None:
    """Programmes built afresh before and after."""
    trajopt.clear_caches()
    yield
    trajopt.clear_caches()


def test_small_programmes_take_the_maps_without_a_window() -> None:
    sc = trajopt.make_scenario(0)  # the paper's 100 UEs x 30 steps
    assert sc.n_ue * 30 < near_window.WINDOW_MIN_TERMS
    tr = waypoints.transcription(sc, 30, "pf")
    assert tr.codegen == "numpy" and tr.callbacks is not None and tr.callbacks.window is None
    maps = numpy_stage_map.numpy_stage_maps(sc, "pf", 30, window_terms=1)
    assert maps is not None and isinstance(maps.window, near_window.WindowedStage)
    for objective in ("sum", "p5"):  # no NumPy stage written
        assert numpy_stage_map.numpy_stage_maps(sc, objective, 30) is None
        assert waypoints.transcription(sc, 30, objective).codegen != "numpy"


@pytest.mark.parametrize("beta", [0.5, 8.0])
def test_the_maps_give_the_sx_maps_numbers(beta: float) -> None:
    sc, n = _small(), 25
    fns = stage_functions(sc, "pf")
    maps = numpy_stage_map.numpy_stage_maps(sc, "pf", n)
    assert maps is not None
    r = np.random.default_rng(3).uniform(-0.1, 1.1, (2, n))
    empty = np.zeros((0, n))
    args = (r, empty, beta, 1.0, 1.0, empty)
    sx = [m.full() for m in fns.hessian.map(n)(*args)]
    ours = [m.full() for m in maps.hessian(*args)]
    for a, b in zip(ours, sx, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=TOL["numpy_stage_rel"] * np.abs(b).max())
    c, g = (m.full() for m in maps.gradient(*args))
    assert np.array_equal(c, ours[0]) and np.array_equal(g, ours[1])
    assert np.array_equal(maps.value(*args).full(), ours[0])
    assert maps.shared.n_evals == 1  # one evaluation served the three at one point
    # the value's reverse derivative (what CasADi asks when it builds a solver) is the gradient
    rs = ca.MX.sym("r", 2, n)
    total = ca.sum2(maps.value(rs, ca.MX(0, n), beta, 1.0, 1.0, ca.MX(0, n)))
    jac = ca.Function("j", [rs], [ca.jacobian(total, ca.vec(rs))])(r).full()
    np.testing.assert_allclose(jac.reshape(n, 2).T, g, rtol=0, atol=0)


def test_the_nlp_reaches_the_same_optimum_with_either_stage(
    fresh: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    sc = _small()
    with_numpy = trajopt.solve(sc, "ipopt", "pf", 240.0)
    assert waypoints.transcription(sc, 30, "pf").codegen == "numpy"
    monkeypatch.setattr(numpy_stage_map, "NUMPY_STAGE", False)
    trajopt.clear_caches()
    vm = trajopt.solve(sc, "ipopt", "pf", 240.0)
    assert waypoints.transcription(sc, 30, "pf").codegen != "numpy"
    assert with_numpy.status is vm.status is trajopt.Status.OPTIMAL and not vm.message
    # rounding apart (TOL["numpy_stage_rel"]), IPOPT takes the same steps to the same point
    assert with_numpy.iterations == vm.iterations
    assert with_numpy.objective == pytest.approx(vm.objective, rel=TOL["objective_rel"])
