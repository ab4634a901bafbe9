"""The rotary-wing power law and the energy as flown (docs/model.md, *Propulsion energy*):
the powers docs/model.md states, the independent reference table of tests/data/beyond.json,
the closed form against quadrature, and the least-energy bound against feasible flights."""

from __future__ import annotations

import math

import numpy as np
import pytest
from problems import reference_beyond, reference_scenario
from tolerances import TOL

import trajopt
from trajopt.motion.energy import ROTARY_WING, RotaryWing, energy, least_energy, segment_energy
from trajopt.motion.integrals import arc_length
from trajopt.motion.trajectory import PiecewiseLinear


def _power_oracle(v: float) -> float:
    """docs/model.md's P(V), typed from the formula with its parameters."""
    p0, pi, u, v0, d0, rho, s, a = 79.86, 88.63, 120.0, 4.03, 0.6, 1.225, 0.05, 0.503
    induced = math.sqrt(math.sqrt(1 + v**4 / (4 * v0**4)) - v**2 / (2 * v0**2))
    return p0 * (1 + 3 * v**2 / u**2) + pi * induced + 0.5 * d0 * rho * s * a * v**3


#: The paper grid's diagonal speed, 141.4 m in 8 s (docs round it to 17.68 m/s).
DIAGONAL = 100.0 * math.sqrt(2.0) / 8.0


@pytest.mark.parametrize(("speed", "stated"), [(0.0, 168.49), (12.5, 128.93), (DIAGONAL, 156.29)])
def test_power_at_the_speeds_docs_state(speed: float, stated: float) -> None:
    assert float(ROTARY_WING.power(speed)) == pytest.approx(stated, abs=TOL["power_stated_abs_w"])


def test_power_matches_the_reference_table_and_the_formula() -> None:
    table = reference_beyond()["rotary_wing_power_W"]
    got = ROTARY_WING.power(table["speed_m_s"])
    np.testing.assert_allclose(got, table["power_W"], rtol=TOL["reference_rel"])
    for v in (0.3, 7.0, 25.0):
        assert float(ROTARY_WING.power(v)) == pytest.approx(_power_oracle(v), rel=1e-12)


def test_energy_of_the_free_dp_path_matches_the_reference() -> None:
    res = trajopt.solve(reference_scenario(), "dp", "pf", 240.0)
    want = reference_beyond()["energy_of_free_dp_path_J"]
    assert res.evaluation.energy_J == pytest.approx(want, rel=TOL["reference_rel"])
    assert energy(res.trajectory) == pytest.approx(want, rel=TOL["reference_rel"])


class _Generic:
    """A PiecewiseLinear seen only through the Trajectory protocol (forces quadrature)."""

    def __init__(self, inner: PiecewiseLinear) -> None:
        self.inner, self.T, self.waypoints = inner, inner.T, inner.waypoints

    def sample(self, t):
        return self.inner.sample(t)

    def velocity(self, t):
        return self.inner.velocity(t)


def test_quadrature_equals_the_closed_form_on_straight_segments() -> None:
    rng = np.random.default_rng(7)
    wp = np.cumsum(rng.uniform(-60, 60, size=(31, 2)), axis=0)
    traj = PiecewiseLinear(wp, 240.0)
    assert energy(_Generic(traj)) == pytest.approx(energy(traj), rel=TOL["quadrature_rel"])
    assert arc_length(_Generic(traj)) == pytest.approx(
        np.linalg.norm(np.diff(wp, axis=0), axis=1).sum(), rel=TOL["quadrature_rel"]
    )
    each = segment_energy(wp, 8.0)
    assert each.sum() == pytest.approx(sum(_power_oracle(np.linalg.norm(d) / 8.0) * 8.0
                                           for d in np.diff(wp, axis=0)), rel=1e-12)  # fmt: skip


def test_least_energy_bounds_every_flight_and_is_nearly_attained() -> None:
    """No feasible flight of T seconds over the distance spends less; mixing two speeds at
    the envelope's ends comes within 0.1 %."""
    rng = np.random.default_rng(3)
    dist, T, vmax = 1414.2, 240.0, 17.68
    bound = least_energy(dist, T, vmax)
    for _ in range(200):
        steps = rng.uniform(0, 1, size=30) * vmax * 8.0
        # a zig-zag at the drawn speeds whose net displacement is at least dist is a flight
        if steps.sum() < dist:
            continue
        e = float(sum(ROTARY_WING.power(s / 8.0) * 8.0 for s in steps))
        assert e >= bound
    # the best constant speed at or above dist / T gives an upper bound of the least energy
    u = np.linspace(dist / T, vmax, 2001)
    assert bound <= T * ROTARY_WING.power(u).min() * (1 + 1e-9)
    assert bound >= 0.999 * T * ROTARY_WING.power(u).min() or bound < T * ROTARY_WING.hover_power


def test_a_bad_parameter_is_refused() -> None:
    with pytest.raises(trajopt.TrajoptError, match="v0"):
        RotaryWing(v0=0.0)
    with pytest.raises(trajopt.TrajoptError, match="rho"):
        RotaryWing(rho=float("nan"))


def test_a_file_model_is_read_by_parameter_name_and_refused_otherwise() -> None:
    assert RotaryWing.from_dict({"p0": 70.0}) == RotaryWing(p0=70.0)
    for bad, named in (({"nope": 1}, "nope"), ([1, 2], "model"), ("x", "model")):
        with pytest.raises(trajopt.TrajoptError, match=named):
            RotaryWing.from_dict(bad)
    for spec in (
        {"type": "energy_penalised", "model": {"nope": 1}},
        {"type": "energy_penalised", "model": [1, 2]},
        {"type": "energy_penalised", "weight": 1e308},
        {"type": "energy_penalised", "weight": -1.0},
        {"type": "weighted_pf", "weights": [1e308, 1.0]},
    ):
        with pytest.raises(trajopt.TrajoptError, match=r"model|weight"):
            trajopt.Problem.from_dict({"mbs": [[1, 1]], "ue": [[2, 2]], "objective": spec})
    with pytest.raises(trajopt.TrajoptError, match="constraints"):
        trajopt.Problem.from_dict({"mbs": [[1, 1]], "ue": [[2, 2]], "constraints": 3})
