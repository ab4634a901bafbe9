"""Per-step objectives pf, sum, p5 and the long-term variants (docs/model.md, *Objectives*)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from tolerances import TOL

from trajopt.errors import UnknownNameError
from trajopt.problem.objectives import LONGTERM_OBJECTIVES, OBJECTIVES, get_objective

HYP = settings(max_examples=25, deadline=None)
REL = TOL["closed_form_rel"]


def test_registry_names() -> None:
    assert set(OBJECTIVES) == {"pf", "sum", "p5", "maxmin"}
    assert set(LONGTERM_OBJECTIVES) >= {"pf_longterm", "p5_longterm"}
    for name, obj in OBJECTIVES.items():
        assert obj.name == name and obj.description


def test_unknown_objective_lists_valid_names() -> None:
    with pytest.raises(UnknownNameError) as info:
        get_objective("maxmean")
    msg = str(info.value)
    assert "maxmean" in msg
    for name in ("pf", "sum", "p5"):
        assert name in msg


def test_by_hand() -> None:
    rates = np.array([[1.0, 10.0, 100.0, 1000.0, 0.1]])
    assert OBJECTIVES["pf"](rates)[0] == pytest.approx(0 + 1 + 2 + 3 - 1, rel=REL)
    assert OBJECTIVES["sum"](rates)[0] == pytest.approx(1111.1, rel=REL)
    # Sorted: 0.1, 1, 10, 100, 1000; position 0.05 * (5 - 1) = 0.2 -> 0.1 + 0.2 * 0.9 = 0.28.
    assert OBJECTIVES["p5"](rates)[0] == pytest.approx(0.28, rel=REL)


def test_p5_linear_interpolation_on_100_values() -> None:
    # 1, 2, ..., 100: position 0.05 * 99 = 4.95 -> 5 + 0.95 * 1 = 5.95.
    rates = np.arange(100.0, 0.0, -1.0)[None, :]
    assert OBJECTIVES["p5"](rates)[0] == pytest.approx(5.95, rel=REL)


def test_rows_are_positions() -> None:
    rates = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    for obj in (o for o in OBJECTIVES.values() if o.additive):
        out = obj(rates)
        assert out.shape == (2,)
        np.testing.assert_allclose(out, [obj(rates[0])[0], obj(rates[1])[0]], rtol=0, atol=0)
    assert OBJECTIVES["sum"](rates[0]).shape == (1,)


rate_rows = arrays(
    np.float64,
    st.tuples(st.integers(1, 4), st.integers(1, 50)),
    elements=st.floats(1e-4, 10.0),
)


@HYP
@given(rates=rate_rows)
def test_properties(rates: np.ndarray) -> None:
    pf = OBJECTIVES["pf"](rates)
    s = OBJECTIVES["sum"](rates)
    p5 = OBJECTIVES["p5"](rates)
    k = rates.shape[1]
    np.testing.assert_allclose(pf, [sum(math.log10(r) for r in row) for row in rates], rtol=1e-9)
    np.testing.assert_allclose(s, [math.fsum(row) for row in rates], rtol=1e-12)
    assert np.all(p5 >= rates.min(axis=1)) and np.all(p5 <= rates.max(axis=1))
    # p5 interpolates between order statistics floor(0.05 (K-1)) and the next one.
    lower = np.sort(rates, axis=1)[:, : max(1, math.ceil(0.05 * (k - 1)) + 1)]
    assert np.all(p5 <= lower.max(axis=1) * (1 + 1e-12))
    # Scaling every rate by 10 adds K to pf and multiplies sum and p5 by 10.
    np.testing.assert_allclose(OBJECTIVES["pf"](10 * rates), pf + k, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(OBJECTIVES["sum"](10 * rates), 10 * s, rtol=1e-12)
    np.testing.assert_allclose(OBJECTIVES["p5"](10 * rates), 10 * p5, rtol=1e-12)


def test_longterm_by_hand() -> None:
    c = np.array([0.01, 0.1, 1.0, 10.0])
    assert LONGTERM_OBJECTIVES["pf_longterm"](c) == pytest.approx(-2 - 1 + 0 + 1, rel=REL)
    # position 0.05 * 3 = 0.15 -> 0.01 + 0.15 * 0.09 = 0.0235
    assert LONGTERM_OBJECTIVES["p5_longterm"](c) == pytest.approx(0.0235, rel=REL)
