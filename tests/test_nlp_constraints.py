"""The waypoint NLP (``method="ipopt"``) with side constraints and the objectives beyond the
paper: every constraint holds on the trajectory as flown (sampled every 0.1 s and checked
by formulas typed here), a run started from the constrained DP never ends below it, a run
warm-started from a path that avoids a zone stays out of it, and the smooth primitives the
transcription offers the constraints match their closed forms."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from problems import kept_as_flown, reference_scenario, rotary_power
from tolerances import TOL

import trajopt
from trajopt.formulations.smooth_side import (
    ENERGY_SQRT_EPS,
    MAX_SUBNODES,
    PATH_EPS_M,
    SUBNODE_MARGIN_M,
    WaypointContext,
    subnodes_for,
)
from trajopt.formulations.surrogates import smooth_objective, soft_rate_functions, stage_functions
from trajopt.formulations.waypoints import line_waypoints, transcription
from trajopt.methods import METHODS
from trajopt.methods.floor_start import DP_FLOORS
from trajopt.methods.nlp import broken_constraints
from trajopt.motion.energy import ROTARY_WING, least_energy
from trajopt.solvers import NLP_SOLVERS
from trajopt.status import SOLUTION_PRESENT, Status

T = 240.0
#: Sampling period [s] of the checks as flown.
SAMPLE_DT = 0.1


def _kept_as_flown(sc: trajopt.Scenario, res: trajopt.Result, c) -> bool:
    """Whether ``res`` keeps ``c``, sampled every SAMPLE_DT (the waypoint times among
    them: the chords are the segments) and checked by formulas typed in the tests."""
    return kept_as_flown(sc, res, c, (SAMPLE_DT,))


PAPER_DISC = trajopt.NoFly(center=(150.0, 650.0), radius=120.0)
REFERENCE_DISC = trajopt.NoFly(center=(800.0, 250.0), radius=100.0)
#: Per network, each constraint binding on its DP path (the paper network's DP hovers at
#: (100, 700) and flies 2014 m on 37.6 kJ; the reference network's hovers at (800, 200)
#: and flies 1849 m on 36.7 kJ), the QoS floors on UEs the DP leaves at 0.02-0.025 bps/Hz.
CASES: dict[str, dict[str, list]] = {
    "paper": {
        "disc": [PAPER_DISC],
        "polygon": [trajopt.NoFly(polygon=[(0, 600), (200, 560), (260, 760), (60, 800)])],
        "path": [trajopt.MaxPathLength(1700.0)],
        "energy": [trajopt.EnergyBudget(36_000.0)],
        "qos": [trajopt.MinRate(0.04, users=[80, 23])],
        "zone+budget": [PAPER_DISC, trajopt.EnergyBudget(36_000.0)],
    },
    "reference": {
        "disc": [REFERENCE_DISC],
        "polygon": [trajopt.NoFly(polygon=[(700, 150), (900, 150), (900, 300), (700, 300)])],
        "path": [trajopt.MaxPathLength(1600.0)],
        "energy": [trajopt.EnergyBudget(35_500.0)],
        "qos": [trajopt.MinRate(0.04, users=[12])],
        "zone+budget": [REFERENCE_DISC, trajopt.MaxPathLength(1700.0)],
    },
}


def _network(name: str) -> trajopt.Scenario:
    return trajopt.make_scenario(0) if name == "paper" else reference_scenario()


@pytest.fixture(scope="module")
def networks() -> dict[str, trajopt.Scenario]:
    return {name: _network(name) for name in CASES}


#: The reference network's cases repeat the paper network's kinds: the slow tier's.
NET_CASES = [
    pytest.param(net, case, marks=[pytest.mark.slow] if net == "reference" else [])
    for net, cases in CASES.items()
    for case in cases
]


@pytest.mark.parametrize(("net", "case"), NET_CASES)
@pytest.mark.one_fast
def test_every_constraint_holds_as_flown_and_the_dp_is_never_beaten_down(networks, net, case):
    sc = networks[net]
    cons = CASES[net][case]
    problem = trajopt.Problem(sc, T, "pf", cons)
    free = trajopt.solve(sc, "ipopt", "pf", T)
    assert not all(_kept_as_flown(sc, free, c) for c in cons), "the case must bind"
    res = trajopt.solve(problem, "ipopt")
    assert res.ok, res.message
    for c in cons:
        assert _kept_as_flown(sc, res, c), c.label()
    assert res.constraints_ok and all(v.satisfied for v in res.verdicts)
    floors = any(isinstance(c, trajopt.MinRate) for c in cons)
    if floors:  # the DP cannot hold floors: the run starts from the DP of them priced
        assert res.stats["start"] == DP_FLOORS and res.stats["floor_shortfall"] <= 0
        # that start keeps every constraint: the run's reference, never the DP's optimum
        assert "dp_value" not in res.stats and res.status is not Status.BELOW_REFERENCE
        assert res.stats["gain_over_reference"] == res.stats["gain_over_start"]
        assert res.stats["gain_over_start"] >= -TOL["objective_rel"] * abs(res.objective)
        return
    dp = trajopt.solve(problem, "dp")
    assert dp.status is Status.OPTIMAL and dp.constraints_ok
    assert res.stats["start"] == "dp"
    assert res.stats["dp_value"] == pytest.approx(dp.objective, rel=TOL["dp_value_rel"])
    assert res.status is not Status.BELOW_REFERENCE
    assert res.objective >= dp.objective - TOL["objective_rel"] * abs(dp.objective)


@pytest.mark.slow
def test_warm_started_from_an_avoiding_path_the_nlp_stays_out(networks) -> None:
    """The review's case: from the DP's (and, where it honours zones, the MIP's) path around
    a zone, the free NLP flies into the zone; the NLP of the problem with the zone does not."""
    sc = networks["paper"]
    problem = trajopt.Problem(sc, T, "pf", [PAPER_DISC])
    starts = [trajopt.solve(problem, "dp")]
    if METHODS["mip"].refusal(problem) is None:
        starts.append(trajopt.solve(problem, "mip"))
    for start in starts:
        assert start.ok and _kept_as_flown(sc, start, PAPER_DISC), start.method
        free = trajopt.solve(sc, "ipopt", "pf", T, warm_start=start)
        assert not _kept_as_flown(sc, free, PAPER_DISC), "the free NLP enters the zone"
        res = trajopt.solve(problem, "ipopt", warm_start=start)
        assert res.ok and _kept_as_flown(sc, res, PAPER_DISC), start.method
        assert res.verdicts[0].satisfied


@pytest.mark.slow
def test_a_budget_only_the_grid_cannot_keep_starts_from_the_line(networks) -> None:
    """1 % above the least energy of the mission: the DP proves its grid infeasible, the NLP
    starts from the straight line, claims nothing, and keeps the budget as flown."""
    sc = networks["paper"]
    least = least_energy(math.dist(sc.start, sc.destination), T, sc.v_max)
    problem = trajopt.Problem(sc, T, "pf", [trajopt.EnergyBudget(1.01 * least)])
    assert trajopt.solve(problem, "dp").status is Status.INFEASIBLE
    res = trajopt.solve(problem, "ipopt")
    assert res.ok and _kept_as_flown(sc, res, problem.constraints[0])
    assert res.stats["start"] == "line" and res.stats["dp_status"] == "infeasible"
    assert "gain_over_reference" not in res.stats


def test_a_stage_that_breaks_a_constraint_as_flown_is_not_kept(networks) -> None:
    sc = networks["paper"]
    problem = trajopt.Problem(sc, T, "pf", [PAPER_DISC, trajopt.MaxPathLength(1500.0)])
    line = line_waypoints(sc, problem.n_steps)
    assert broken_constraints(problem, line) == []  # 1414 m, far from the zone
    through = trajopt.solve(sc, "dp").waypoints  # hovers at (100, 700), inside the zone
    assert broken_constraints(problem, through) == [c.label() for c in problem.constraints]
    from trajopt.methods.continuation import StageResult

    st = StageResult(8.0, Status.OPTIMAL, "ok", 1, 0.0, np.zeros(1), None, None, through,
                     0.0, -3000.0, 0.0, constraints_ok=False)  # fmt: skip
    assert not st.usable and st.summary()["constraints_ok"] is False


# ------------------------------------------------------------------------ objectives
def test_the_energy_penalised_objective_is_the_exact_one_and_not_below_its_dp(networks):
    sc = networks["paper"]
    lam = 2e-3
    obj = trajopt.energy_penalised("pf", lam)
    res = trajopt.solve(sc, "ipopt", obj, T)
    dp = trajopt.solve(sc, "dp", obj, T)
    assert res.ok and res.status is not Status.BELOW_REFERENCE
    wp = res.waypoints
    step = np.hypot(*np.diff(wp, axis=0).T)
    j = np.log10(trajopt.rate_matrix(sc, wp[:-1])).sum() - lam * np.sum(
        rotary_power(step / 8.0) * 8.0
    )
    assert res.objective == pytest.approx(j, rel=TOL["objective_rel"])
    assert res.objective >= dp.objective - TOL["objective_rel"] * abs(dp.objective)
    # the penalty moves the answer: the unpenalised NLP spends more energy
    plain = trajopt.solve(sc, "ipopt", "pf", T)
    assert res.evaluation.energy_J < plain.evaluation.energy_J


def test_weighted_pf_and_a_users_smooth_objective_are_optimised(networks):
    sc = networks["paper"]
    w = np.linspace(0.5, 1.5, sc.n_ue)
    res = trajopt.solve(sc, "ipopt", trajopt.weighted_pf(w), T)
    dp = trajopt.solve(sc, "dp", trajopt.weighted_pf(w), T)
    assert res.ok and res.status is not Status.BELOW_REFERENCE
    j = float((np.log10(trajopt.rate_matrix(sc, res.waypoints[:-1])) @ w).sum())
    assert res.objective == pytest.approx(j, rel=TOL["objective_rel"])
    assert res.objective >= dp.objective - TOL["objective_rel"] * abs(dp.objective)
    mine = trajopt.Objective(
        "sum_again", lambda r: r.sum(axis=-1), "the sum rate, again",
        smooth=lambda rates, xp: xp.sum1(rates),
    )  # fmt: skip
    res = trajopt.solve(sc, "ipopt", mine, T)
    dp = trajopt.solve(sc, "dp", mine, T)
    assert res.ok and res.objective >= dp.objective - TOL["objective_rel"] * abs(dp.objective)
    assert res.stats["gain_over_dp"] > 0


def test_objectives_without_a_smooth_form_are_refused_and_the_declaration_holds():
    sc = trajopt.make_scenario(0)
    law = trajopt.Objective("least", lambda r: r.min(axis=-1), "the least rate")
    with pytest.raises(trajopt.TrajoptError, match="cannot honour the objective 'least'"):
        trajopt.solve(sc, "ipopt", law, T)
    capacity = trajopt.Objective(
        "cap", None, "mean capacity", of_capacity=lambda c: float(c.mean()),
        smooth=lambda c, xp: xp.sum1(c),
    )  # fmt: skip
    assert METHODS["ipopt"].refusal(trajopt.Problem(sc, T, capacity)) is not None
    # a user's law under a registered name is not that objective
    fake = trajopt.Objective("pf", lambda r: r.sum(axis=-1), "not pf")
    assert METHODS["ipopt"].refusal(trajopt.Problem(sc, T, fake)) is not None
    m = METHODS["ipopt"]
    assert m.constraints == {"no_fly", "min_rate", "max_path_length", "energy_budget"}
    taken = [trajopt.energy_penalised("p5", 1e-3), trajopt.weighted_pf([1.0] * sc.n_ue)]
    for obj in [*m.objectives - {"weighted_pf"}, *taken]:
        assert m.refusal(trajopt.Problem(sc, T, obj)) is None
        smooth_objective(obj)  # every objective it takes has a smooth form


# ------------------------------------------------------------------------ transcriptions
@pytest.mark.slow
def test_fatrop_takes_zones_stage_by_stage_and_refuses_coupled_rows(networks):
    spec = NLP_SOLVERS["fatrop"]
    if not spec.available():
        pytest.skip("CasADi here has no fatrop plugin")
    sc = networks["paper"]
    coupled = trajopt.Problem(sc, T, "pf", [trajopt.EnergyBudget(36_000.0)])
    with pytest.raises(trajopt.TrajoptError, match="couple the stages"):
        trajopt.solve(coupled, "ipopt", solver="fatrop", transcription="shooting")
    res = trajopt.solve(trajopt.Problem(sc, T, "pf", [PAPER_DISC]), "ipopt", solver="fatrop",
                        transcription="shooting")  # fmt: skip
    assert res.status in SOLUTION_PRESENT and _kept_as_flown(sc, res, PAPER_DISC)


@pytest.mark.slow
def test_the_shooting_transcription_honours_a_budget(networks):
    sc = networks["paper"]
    problem = trajopt.Problem(sc, T, "pf", [trajopt.EnergyBudget(36_000.0)])
    res = trajopt.solve(problem, "ipopt", transcription="shooting")
    dp = trajopt.solve(problem, "dp")
    assert res.ok and _kept_as_flown(sc, res, problem.constraints[0])
    assert res.objective >= dp.objective - TOL["objective_rel"] * abs(dp.objective)


def test_the_rows_are_part_of_the_cached_structure(networks):
    sc = networks["paper"]
    cons = (PAPER_DISC, trajopt.MaxPathLength(1700.0))
    tr = transcription(sc, 30, "pf", constraints=cons)
    assert transcription(sc, 30, "pf", constraints=cons) is tr
    assert tr.n_g == 30 + tr.n_side and tr.side.blocks[-1] == (cons[1].label(), 1)
    # the penalty's weight is a parameter: two weights, one programme and its solvers
    a = transcription(sc, 30, trajopt.energy_penalised("pf", 1e-3))
    b = transcription(sc, 30, trajopt.energy_penalised("pf", 5e-3))
    assert a.solver_programme is b.solver_programme and a.params(1.0)[-1] == 1e-3


@pytest.mark.parametrize("objective", ["pf", "p5"])
def test_the_rows_derivatives_are_the_chain_rule_through_the_capacities(networks, objective):
    """The Jacobian and the Lagrangian's Hessian the transcription hands the solver (the side
    rows differentiated through the capacities with the rates' per-step derivatives)
    against CasADi's AD of the rows as written."""
    sc = networks["paper"]
    cons = (trajopt.MinRate(0.03, users=[80, 23, 4]), PAPER_DISC,
            trajopt.EnergyBudget(36_000.0), trajopt.MaxPathLength(1800.0))  # fmt: skip
    tr = transcription(sc, 30, objective, constraints=cons)
    rng = np.random.default_rng(1)
    wp = trajopt.solve(sc, "dp").waypoints + rng.uniform(-20, 20, (31, 2))
    x0 = tr.pack(wp, np.full((30, tr.n_aux), 0.1) if tr.n_aux else None)
    p0, lam = tr.params(2.0, 0.005), rng.normal(size=tr.n_g)
    x, p, g = tr.nlp["x"], tr.nlp["p"], tr.nlp["g"]
    _, jac = tr.derivatives["jac_g"](x0, p0)
    hess = tr.derivatives["hess_lag_full"](x0, p0, 0.0, lam)
    want_jac = ca.Function("j", [x, p], [ca.jacobian(g, x)])(x0, p0)
    want_hess = ca.Function("h", [x, p], [ca.hessian(ca.dot(lam, g), x)[0]])(x0, p0)
    for got, want in ((jac, want_jac), (hess, want_hess)):
        got, want = np.asarray(ca.DM(got).full()), np.asarray(ca.DM(want).full())
        scale = np.abs(want).max()
        np.testing.assert_allclose(got, want, rtol=0, atol=TOL["nlp_derivative_rel"] * scale)


def _numeric(sc: trajopt.Scenario, wp: np.ndarray, subnodes: int = 1) -> WaypointContext:
    """The primitives on numbers: the positions and steps of ``wp`` as constants."""
    pos = ca.MX(ca.DM(wp.T / 1000.0))
    n = wp.shape[0] - 1
    rates = soft_rate_functions(sc).value.map(n)
    return WaypointContext(
        pos_km=pos, steps_km=pos[:, 1:] - pos[:, :-1], step_m=sc.v_max * sc.delta,
        dt=sc.delta, n_ue=sc.n_ue, capacities=lambda: ca.sum2(rates(pos[:, :n], 2.0)) / n,
        subnodes=subnodes,
    )  # fmt: skip


def _value(expr) -> np.ndarray:
    return np.asarray(ca.evalf(expr), dtype=float)


def test_the_primitives_match_their_closed_forms(networks):
    sc = networks["paper"]
    wp = np.asarray(trajopt.solve(sc, "dp").waypoints, dtype=float)  # hovers: d = 0 steps
    ctx = _numeric(sc, wp, subnodes=4)
    step = np.hypot(*np.diff(wp, axis=0).T)
    length = _value(ctx.path_length()).item()
    assert step.sum() <= length <= step.sum() + len(step) * PATH_EPS_M
    energy = _value(ctx.energy(ROTARY_WING.power_of_sq)).item()
    exact = float(np.sum(rotary_power(step / sc.delta)) * sc.delta)
    # an upper bound, within the guard's few hundredths of a joule
    assert exact <= energy <= exact + 1e5 * ENERGY_SQRT_EPS
    pts = _value(ctx.points)
    assert pts.shape == (4 * len(step) + 1, 2)
    np.testing.assert_allclose(pts[::4], wp, atol=TOL["position_abs"])
    assert np.hypot(*np.diff(pts, axis=0).T).max() <= ctx.point_spacing * (1 + TOL["speed_rel"])
    # the soft capacities, summed over every UE and step, are the sum surrogate
    total = float(_value(ctx.capacity(np.arange(sc.n_ue))).sum()) * len(step)
    value = stage_functions(sc, "sum").value
    want = sum(float(value(wp[i] / 1000.0, [], 2.0, 0.0, 1.0, [])) for i in range(len(step)))
    assert total == pytest.approx(want, rel=TOL["nlp_surrogate_rel"])


def test_a_zone_gets_the_sub_nodes_its_margin_needs():
    step = 17.7 * 8.0
    disc = trajopt.NoFly(center=(500.0, 500.0), radius=120.0)
    s = subnodes_for(disc, step)
    assert disc.margin_for(step / s) <= SUBNODE_MARGIN_M < disc.margin_for(step / (s - 1))
    square = trajopt.NoFly(polygon=[(400, 400), (600, 400), (600, 600), (400, 600)])
    assert subnodes_for(square, step) == MAX_SUBNODES  # half the spacing: never 0.5 m
    assert subnodes_for(trajopt.MaxPathLength(2000.0), step) == 1
