"""The NLP and the SCA with the height a decision: each law's smooth form at a height against
its NumPy law, the link powers against the channel's, the surrogate at h_uav against the
fixed-height one, derivatives by finite differences, ipopt and sca never below their 3D-DP
start with every limit as flown, and the fixed-height answers unchanged bit for bit."""

from __future__ import annotations

import json
import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from finite_differences import assert_matches_fd
from problems import reference_scenario, tiny_grid_scenario
from tolerances import TOL, same_bits

import trajopt
from trajopt.errors import TrajoptError
from trajopt.formulations.altitude_nlp import altitude_log_powers, altitude_stage_functions
from trajopt.formulations.surrogates import smooth_objective, stage_functions
from trajopt.model.channel import channel_for
from trajopt.model.links import BACKHAUL_LINKS, UAV_LINKS, PathLossModel, los_steps
from trajopt.motion.kinematics import LIMITS_RTOL

TINY_ALT = {"min": 80, "max": 160, "vz_max": 2.5, "spacing": 20}
#: A sharpness at which every soft step of the laws is its jump, to rounding (1/dB).
SHARP = 1e8
DATA = Path(__file__).parent / "data" / "fixed_height_nlp.json"


def _tiny(**over: object) -> trajopt.Scenario:
    return tiny_grid_scenario(0, n_nodes=4, altitude=TINY_ALT, h_uav=120.0, **over)


def _height_form(model: PathLossModel, sc: trajopt.Scenario, hor: np.ndarray, h: np.ndarray,
                 other: float) -> np.ndarray:  # fmt: skip
    """The loss [dB] of ``model``'s CasADi height form at horizontal distances ``hor`` and UAV
    heights ``h``, the other end at height ``other``."""
    h2, hh = ca.SX.sym("h2"), ca.SX.sym("h")
    assert model.height_ln_gain is not None
    ln_g = model.height_ln_gain(sc, h2, ca.log(h2 + (hh - other) ** 2), hh, SHARP, ca)
    fun = ca.Function("loss", [h2, hh], [-(10.0 / math.log(10.0)) * ln_g])
    return np.array([float(fun(a * a, b)) for a, b in zip(hor, h, strict=True)])


def _between_jumps(sc: trajopt.Scenario) -> np.ndarray:
    """Horizontal distances [m] half-way between the jumps of P.1410 (and before the first)."""
    radii = los_steps(sc).radii
    return np.concatenate([[0.5 * radii[0]], 0.5 * (radii[1:] + radii[:-1])])


@pytest.mark.parametrize("name", sorted(UAV_LINKS))
def test_every_uav_link_at_a_height_is_its_numpy_law(name: str) -> None:
    model = UAV_LINKS[name]
    if not model.altitude_smooth:
        pytest.skip(f"{name} declares no height form")
    sc = _tiny(uav_link=name)
    hor = np.repeat(_between_jumps(sc), 3)
    h = np.resize([80.0, 117.0, 160.0], hor.size)
    exact = np.array([float(model.loss(np.array([a]), b, sc.h_ue, sc)[0])
                      for a, b in zip(hor, h, strict=True)])  # fmt: skip
    got = _height_form(model, sc, hor, h, sc.h_ue)
    np.testing.assert_allclose(got, exact, rtol=TOL["height_form_rel"], atol=0.0)


@pytest.mark.parametrize("name", sorted(BACKHAUL_LINKS))
def test_every_backhaul_link_at_a_height_is_its_numpy_law(name: str) -> None:
    model = BACKHAUL_LINKS[name]
    if not model.altitude_smooth:
        pytest.skip(f"{name} declares no height form")
    sc = _tiny(backhaul=True, backhaul_model=name)
    hor = np.array([0.3, 10.0, 150.0, 400.0, 900.0, 2000.0] * 2)
    h = np.array([60.0, 80.0, 99.0, 101.0, 150.0, 200.0] * 2)[::-1]  # both sides of 100 m
    exact = np.array([float(model.loss(np.array([a]), sc.h_mbs, np.array([[b]]), sc).ravel()[0])
                      for a, b in zip(hor, h, strict=True)])  # fmt: skip
    got = _height_form(model, sc, hor, h, sc.h_mbs)
    np.testing.assert_allclose(got, exact, rtol=TOL["height_form_rel"], atol=0.0)


@pytest.mark.parametrize(
    "over",
    [{}, {"uav_link": "mixture", "antenna": "dipole"},
     {"antenna": "dipole", "backhaul": True, "backhaul_model": "uma"},
     {"uav_link": "fspl", "backhaul": True, "backhaul_model": "rma"}],
)  # fmt: skip
def test_the_link_powers_at_a_height_are_the_channels(over: dict) -> None:
    sc = _tiny(**over)
    rng = np.random.default_rng(3)
    pos = np.column_stack([rng.uniform(0, 300, (6, 2)), rng.uniform(80, 160, 6)])
    ch = channel_for(sc)
    r = ca.SX.sym("r", 3)
    ln_s, ln_bh = altitude_log_powers(sc, r, SHARP)
    for p in pos:
        got = np.asarray(ca.Function("s", [r], [ln_s])(p / 1000.0)).ravel()
        np.testing.assert_allclose(got, np.log(ch.uav_power(p[None])[0]),
                                   rtol=TOL["height_form_rel"])  # fmt: skip
        if sc.backhaul:
            got = np.asarray(ca.Function("b", [r], [ln_bh])(p / 1000.0)).ravel()
            np.testing.assert_allclose(got, np.log(ch.backhaul_power(p[None])[0]),
                                       rtol=TOL["height_form_rel"])  # fmt: skip


@pytest.mark.parametrize("objective", ["pf", "sum", "p5"])
@pytest.mark.parametrize(
    "over", [{}, {"uav_link": "mixture", "antenna": "dipole", "backhaul": True}]
)
def test_at_h_uav_the_surrogate_is_the_fixed_heights(objective: str, over: dict) -> None:
    # at a beta where UMa-AV's soft switch at 100 m is the LoS law at 120 m (1 - 1e-38)
    beta = 50.0
    sc = _tiny(**over)
    flat = stage_functions(sc.replace(altitude=None), objective)
    free = altitude_stage_functions(sc, smooth_objective(objective))
    t = [0.4] * flat.n_aux
    for xy in ([0.05, 0.21], [0.18, 0.09], [0.29, 0.3]):
        want = float(flat.value(xy, t, beta, 0.005, 1.0, []))
        got = float(free.value([*xy, sc.h_uav / 1000.0], t, beta, 0.005, 1.0, []))
        assert got == pytest.approx(want, rel=TOL["nlp_surrogate_rel"], abs=0.0)


@pytest.mark.parametrize(
    "over", [{}, {"uav_link": "mixture", "antenna": "dipole", "backhaul": True}]
)
def test_the_stage_gradient_and_hessian_match_finite_differences(over: dict) -> None:
    sc = _tiny(**over)
    fns = altitude_stage_functions(sc, smooth_objective("pf"))
    z = np.array([0.12, 0.2, 0.105])
    value = lambda v: float(fns.value(v, [], 2.0, 0.005, 1.0, []))  # noqa: E731
    grad = lambda v: np.asarray(fns.gradient(v, [], 2.0, 0.005, 1.0, [])[1]).ravel()  # noqa: E731
    c, g, h = (np.asarray(v) for v in fns.hessian(z, [], 2.0, 0.005, 1.0, []))
    assert_matches_fd(g.ravel(), value, z, 1e-4, abs(float(c.item())))
    assert_matches_fd(h, grad, z, 1e-4, float(np.abs(g).max()))


def _within_as_flown(sc: trajopt.Scenario, res: trajopt.Result) -> None:
    """Every limit on the straight segments as flown, checked from the waypoints themselves."""
    wp, alt = res.waypoints, sc.altitude
    assert wp.shape[1] == 3
    step = np.diff(wp, axis=0)
    assert np.hypot(step[:, 0], step[:, 1]).max() <= sc.v_max * sc.delta * (1 + LIMITS_RTOL)
    assert np.abs(step[:, 2]).max() <= alt.vz_max * sc.delta * (1 + LIMITS_RTOL)
    assert alt.min <= wp[:, 2].min() and wp[:, 2].max() <= alt.max
    assert wp[0, 2] == wp[-1, 2] == sc.h_uav
    within = res.stats["kinematics"]["within"]
    assert all(within[k] for k in ("speed", "square", "climb", "heights", "endpoint_heights"))


@pytest.mark.one_fast
@pytest.mark.parametrize("method", ["ipopt", "sca"])
@pytest.mark.parametrize(("objective", "over"), [("pf", {}), ("p5", {}),
                                                 ("sum", {"uav_link": "mixture"})])  # fmt: skip
def test_never_below_the_3d_dp_start_and_within_every_limit(
    method: str, objective: str, over: dict
) -> None:
    sc = _tiny(**over)
    T = 6 * sc.delta
    dp = trajopt.solve(sc, "dp", objective, T)
    res = trajopt.solve(sc, method, objective, T)
    assert res.ok and res.stats["start"] == "dp"
    assert res.objective >= dp.objective
    again = trajopt.evaluate(sc, res.waypoints, objective, T=T).objective
    assert res.objective == pytest.approx(again, rel=TOL["objective_rel"])
    _within_as_flown(sc, res)


ZONES_3D = {
    "disc": trajopt.NoFly((800.0, 300.0), 150.0),  # over the free 3D optimum's hover
    "polygon": trajopt.NoFly(polygon=[(700, 200), (900, 200), (900, 400), (700, 400)]),
}


@pytest.mark.parametrize("zone", ZONES_3D.values(), ids=ZONES_3D.keys())
def test_a_no_fly_zone_holds_as_flown_never_below_the_zoned_3d_dp(zone: trajopt.NoFly) -> None:
    sc = reference_scenario(altitude={"min": 60, "max": 200, "vz_max": 5, "spacing": 20})
    dp = trajopt.solve(sc, "dp", "pf", 240.0, constraints=[zone])
    res = trajopt.solve(sc, "ipopt", "pf", 240.0, constraints=[zone])
    assert res.ok and res.stats["start"] == "dp" and res.waypoints.shape == (31, 3)
    assert res.verdicts[0].satisfied and not res.stats["kept_start"]
    pts = res.trajectory.sample(np.arange(0.0, 240.0 + 1e-9, 0.1))
    assert float(zone.depth(pts[:, :2]).max()) <= TOL["nofly_abs_m"]
    assert res.objective > dp.objective  # above its start, the zoned DP
    _within_as_flown(sc, res)


def test_a_3d_path_budget_holds_as_flown_never_below_the_budgeted_3d_dp() -> None:
    """450 m binds only in 3D: the free 3D DP flies 424.3 m in the plane, 488.5 m in 3D."""
    sc = _tiny()
    T, budget = 6 * sc.delta, trajopt.MaxPathLength(450.0)
    free = trajopt.solve(sc, "dp", "pf", T)
    dp = trajopt.solve(sc, "dp", "pf", T, constraints=[budget])
    res = trajopt.solve(sc, "ipopt", "pf", T, constraints=[budget])
    assert dp.objective < free.objective  # it binds
    assert res.ok and res.stats["start"] == "dp" and res.verdicts[0].satisfied
    flown = float(np.sum(np.linalg.norm(np.diff(res.waypoints, axis=0), axis=1)))
    assert flown <= 450.0 and res.verdicts[0].value == pytest.approx(
        flown, rel=TOL["closed_form_rel"]
    )
    assert res.objective >= dp.objective
    _within_as_flown(sc, res)


def test_the_nlp_leaves_the_levels_where_the_height_pays() -> None:
    sc = _tiny(uav_link="mixture")
    T = 6 * sc.delta
    dp = trajopt.solve(sc, "dp", "p5", T)
    res = trajopt.solve(sc, "ipopt", "p5", T)
    off = np.abs(res.waypoints[:, 2:] - sc.altitude.levels[None, :]).min(axis=1)
    assert res.objective > dp.objective and off.max() > 1.0  # a height between the levels


def test_a_planar_start_is_flown_at_h_uav() -> None:
    sc = _tiny()
    res = trajopt.solve(sc, "ipopt", "pf", 6 * sc.delta, warm_start="line")
    assert "h_uav" in res.stats["start_height"]
    _within_as_flown(sc, res)


def test_a_law_without_a_height_form_is_refused_naming_the_takers(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    hata = UAV_LINKS["hata"]
    flat = PathLossModel("flat-hata", hata.loss, "Hata with no height form",
                         log_affine=hata.log_affine, heights=(30.0, 200.0))  # fmt: skip
    monkeypatch.setitem(UAV_LINKS, flat.name, flat)
    sc = _tiny(uav_link=flat.name)
    for method in ("ipopt", "sca"):
        with pytest.raises(
            TrajoptError, match=r"no smooth form at a height.*can: dp, dp-coordinate, mip$"
        ):
            trajopt.solve(sc, method, "pf", 6 * sc.delta)


def test_options_without_a_form_at_a_height_are_refused() -> None:
    sc = _tiny()
    with pytest.raises(TrajoptError, match="kinematic"):
        trajopt.solve(sc, "ipopt", "pf", 6 * sc.delta, kinematic=True)
    with pytest.raises(TrajoptError, match="formulation"):
        trajopt.solve(sc, "sca", "pf", 6 * sc.delta, formulation="ocp")


def test_the_support_matrix_says_ipopt_and_sca_take_altitude() -> None:
    m = trajopt.support_matrix()
    assert m["sca"]["altitude"] == m["ocp"]["altitude"] == "yes"
    assert m["ipopt"]["altitude"] == "yes; max_path_length, no_fly"


@pytest.mark.one_fast
@pytest.mark.parametrize("case", range(len(json.loads(DATA.read_text()))))
def test_fixed_height_answers_are_unchanged_bit_for_bit(case: int) -> None:
    ref = json.loads(DATA.read_text())[case]
    sc = tiny_grid_scenario(1, n_nodes=4, **ref["scenario"])
    res = trajopt.solve(sc, ref["method"], ref["objective"], 6 * sc.delta)
    assert same_bits(res.objective, ref["value"]) and res.iterations == ref["iterations"]
    assert same_bits(res.waypoints, np.array(ref["waypoints"]))


def test_a_3d_start_is_taken_as_given_and_checked() -> None:
    sc = _tiny()
    T = 6 * sc.delta
    dp = trajopt.solve(sc, "dp", "pf", T)
    res = trajopt.solve(sc, "sca", "pf", T, warm_start=dp)
    assert res.stats["start"] == "result" and res.stats["start_objective"] == dp.objective
    assert res.objective >= dp.objective
    steep = dp.waypoints.copy()
    steep[3, 2] = TINY_ALT["max"]  # a climb of 40 m in one 8 s step: beyond 2.5 m/s
    with pytest.raises(TrajoptError, match="keep the limits"):
        trajopt.solve(sc, "sca", "pf", T, warm_start=steep)
    with pytest.raises(TrajoptError, match=r"shape \(7, 3\)"):
        trajopt.solve(sc, "ipopt", "pf", T, warm_start=dp.waypoints[:-1])
