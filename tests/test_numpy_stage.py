"""The NumPy stage Hessian (pf on a log-affine link) against CasADi's mapped SX one, and the
OCP solved with each: the same optimum."""

from __future__ import annotations

import numpy as np
import pytest
from tolerances import TOL

import trajopt
from trajopt.formulations.ocp import _cached, build, derivatives
from trajopt.formulations.structured import NUMPY_CHUNK_ELEMENTS
from trajopt.formulations.surrogates import numpy_stage_hessian, stage_functions

T_SMALL = 96.0


def _small(seed: int) -> trajopt.Scenario:
    return trajopt.make_scenario(seed, n_ue=12, n_mbs=3)


@pytest.mark.parametrize("uav_link", ["hata", "fspl"])
@pytest.mark.parametrize("beta", [0.5, 2.0, 8.0, 32.0])
@pytest.mark.parametrize("n", [57, 400])  # one piece, and in chunks
def test_numpy_stage_equals_the_sx_stage(uav_link: str, beta: float, n: int) -> None:
    sc = trajopt.make_scenario(0).replace(uav_link=uav_link)
    stage = numpy_stage_hessian(sc, "pf")
    assert stage is not None
    assert (n * sc.n_ue > NUMPY_CHUNK_ELEMENTS) == (n == 400)
    rng = np.random.default_rng(7)
    r = rng.uniform(-0.3, 1.3, (2, n))  # km, some points outside the square
    r[:, 0] = sc.ue[0] / 1000.0  # right above a UE
    empty = np.zeros((0, n))
    v_sx, g_sx, h_sx = (m.full() for m in stage_functions(sc, "pf").hessian.map(n)(
        r, empty, beta, 1.0, 1.0, empty))  # fmt: skip
    v, g, h = stage(r, empty, beta, 1.0, 1.0, empty)
    assert v.shape == (n,) and g.shape == (2, n) and h.shape == (2, 2, n)
    h_mapped = h.transpose(0, 2, 1).reshape(2, 2 * n)  # CasADi's blocks side by side
    for ours, ref in ((v, v_sx.ravel()), (g, g_sx), (h_mapped, h_sx)):
        atol = TOL["numpy_stage_rel"] * np.abs(ref).max()
        np.testing.assert_allclose(ours, ref, rtol=0, atol=atol)
    np.testing.assert_array_equal(h[0, 1], h[1, 0])


@pytest.mark.parametrize(
    "case",
    [
        ("pf", {"uav_link": "mixture"}),
        ("pf", {"backhaul": True}),
        ("pf", {"antenna": "dipole"}),
        ("sum", {}),
        ("p5", {}),
    ],
    ids=str,
)
def test_no_numpy_stage_where_it_is_not_written(case: tuple[str, dict]) -> None:
    objective, fields = case
    sc = _small(3).replace(**fields)
    assert numpy_stage_hessian(sc, objective) is None
    assert build(sc, T_SMALL, objective, "double-integrator", "trapezoidal", 2.0).codegen == "off"


@pytest.mark.parametrize("kind", ["trapezoidal", "multiple-shooting"])
@pytest.mark.one_fast
def test_the_ocp_reaches_the_same_optimum_with_either_stage(monkeypatch, kind: str) -> None:
    sc = _small(4)
    _cached.cache_clear()
    with_numpy = trajopt.solve(sc, "ocp", "pf", T_SMALL, transcription=kind)
    assert build(sc, T_SMALL, "pf", "double-integrator", kind, 2.0).codegen == "numpy"
    monkeypatch.setattr(derivatives, "NUMPY_STAGE", False)
    _cached.cache_clear()
    try:
        vm = trajopt.solve(sc, "ocp", "pf", T_SMALL, transcription=kind)
        assert build(sc, T_SMALL, "pf", "double-integrator", kind, 2.0).codegen == "off"
    finally:
        _cached.cache_clear()
    assert with_numpy.status is vm.status is trajopt.Status.OPTIMAL
    assert with_numpy.iterations == vm.iterations
    # rounding apart (TOL["numpy_stage_rel"]), IPOPT takes the same steps to the same point
    assert with_numpy.evaluation.objective_continuous == pytest.approx(
        vm.evaluation.objective_continuous, rel=TOL["objective_rel"]
    )
