"""The OCP (``method="ocp"``) with side constraints and the objectives beyond the paper, one
cell of the support matrix at a time: every constraint holds on the flight as flown (its
positions sampled every 0.1 s, and every 0.01 s, and checked by formulas typed here), a
run keeps only stages whose exact verdicts hold and says which constraint broke, and the
transcription's primitives match the flight the result returns."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from problems import flown_samples, kept_as_flown, rotary_power
from tolerances import TOL

import trajopt
from trajopt.formulations.ocp import build
from trajopt.formulations.ocp.side import (
    PATH_EPS_MS,
    OCPContext,
    accel_bound,
    covering_spacing,
)
from trajopt.formulations.smooth_side import ENERGY_SQRT_EPS
from trajopt.methods import support_matrix
from trajopt.methods.ocp_flight import clip_controls, start_point
from trajopt.motion.energy import ROTARY_WING, least_energy
from trajopt.motion.integrals import arc_length
from trajopt.motion.vehicles import Limits, get_vehicle
from trajopt.status import Status

T = 96.0
#: Sampling periods [s] of the checks as flown: the brief's 0.1 s, and ten times finer.
SAMPLE_DTS = (0.1, 0.01)


def small() -> trajopt.Scenario:
    """2 MBSs, 10 UEs: the free OCP flies 1473 m on 14.8 kJ and hovers at (382, 581)."""
    return trajopt.make_scenario(3, n_mbs=2, n_ue=10)


def _kept_as_flown(sc: trajopt.Scenario, res: trajopt.Result, c) -> bool:
    """Whether ``res`` keeps ``c``, sampled every 0.1 s and 0.01 s and checked by formulas
    typed in the tests (lengths and energies from the chords 0.01 s apart)."""
    return kept_as_flown(sc, res, c, SAMPLE_DTS, TOL["energy_sampled_rel"])


DISC = trajopt.NoFly(center=(381.9, 581.3), radius=60.0)
#: One case per constraint type, each binding on the free OCP (asserted).
CASES: dict[str, list] = {
    "disc": [DISC],
    "polygon": [trajopt.NoFly(polygon=[(330, 540), (440, 530), (450, 640), (340, 650)])],
    "path": [trajopt.MaxPathLength(1450.0)],
    "energy": [trajopt.EnergyBudget(14_400.0)],
    "qos": [trajopt.MinRate(0.3, users=[3, 6])],
    "zone+budget": [DISC, trajopt.EnergyBudget(14_600.0)],
}
#: The cells run for every transcription and vehicle (the rest on the default only).
EVERY_FLIGHT = ("disc", "energy")
FLIGHTS = [
    (v, k)
    for v in ("double-integrator", "unicycle")
    for k in ("multiple-shooting", "trapezoidal", "hermite-simpson")
]


def _params() -> list:
    out = [pytest.param(case, "double-integrator", "multiple-shooting") for case in CASES]
    for case in EVERY_FLIGHT:
        for v, k in FLIGHTS[1:]:
            slow = v == "unicycle" or k == "hermite-simpson"
            out.append(pytest.param(case, v, k, marks=[pytest.mark.slow] if slow else []))
    return out


_FREE: dict[tuple[str, str], trajopt.Result] = {}


def _free(vehicle: str, kind: str) -> trajopt.Result:
    if (vehicle, kind) not in _FREE:
        _FREE[vehicle, kind] = trajopt.solve(
            small(), "ocp", "pf", T, vehicle=vehicle, transcription=kind
        )
    return _FREE[vehicle, kind]


@pytest.mark.parametrize(("case", "vehicle", "kind"), _params())
@pytest.mark.one_fast
def test_every_constraint_holds_as_flown(case: str, vehicle: str, kind: str) -> None:
    sc, cons = small(), CASES[case]
    free = _free(vehicle, kind)
    assert not all(_kept_as_flown(sc, free, c) for c in cons), "the case must bind"
    problem = trajopt.Problem(sc, T, "pf", cons)
    res = trajopt.solve(problem, "ocp", vehicle=vehicle, transcription=kind)
    assert res.ok and res.status is not Status.BELOW_REFERENCE, res.message
    for c in cons:
        assert _kept_as_flown(sc, res, c), c.label()
    assert res.constraints_ok and len(res.verdicts) == len(cons)
    assert res.stats["within_limits"]
    # every stage it kept held its verdicts; the best is one of them
    best = res.stats["stages"][res.stats["best_stage"]]
    assert best["constraints_ok"] is True and best["constraints_broken"] == []
    _claim_or_why(res)


def _claim_or_why(res: trajopt.Result) -> None:
    """Not below the start on the continuous metric when the start keeps everything as
    flown; otherwise the message says which constraint the start breaks."""
    broke = res.stats["start_constraints_broken"]
    if broke:
        assert "no claim against the start" in res.message
        assert all(label in res.message for label in broke)
        assert "gain_over_reference" not in res.stats
    elif res.stats["start_within_limits"]:
        start = res.stats["start_value"]
        assert res.evaluation.objective_continuous >= start - TOL["objective_rel"] * abs(start)


@pytest.mark.slow
def test_the_dp_start_is_the_constrained_dp_and_floors_start_from_the_line() -> None:
    sc = small()
    budget = trajopt.Problem(sc, T, "pf", CASES["energy"])
    res = trajopt.solve(budget, "ocp")
    dp = trajopt.solve(budget, "dp")
    assert dp.ok and dp.constraints_ok
    assert res.stats["start"] == "dp" and res.stats["dp_value"] == pytest.approx(dp.objective)
    floors = trajopt.solve(trajopt.Problem(sc, T, "pf", CASES["qos"]), "ocp")
    assert floors.stats["start"] == "line" and "start_because" in floors.stats
    assert "dp_value" not in floors.stats and floors.ok and floors.constraints_ok


@pytest.mark.slow
def test_a_budget_only_the_grid_cannot_keep_starts_from_the_line() -> None:
    """1 % above the least energy: the DP proves its grid infeasible, the OCP starts from
    the straight line and keeps the budget as flown."""
    sc = small()
    least = least_energy(math.dist(sc.start, sc.destination), T, sc.v_max)
    problem = trajopt.Problem(sc, T, "pf", [trajopt.EnergyBudget(1.01 * least)])
    assert trajopt.solve(problem, "dp").status is Status.INFEASIBLE
    res = trajopt.solve(problem, "ocp")
    assert res.ok and _kept_as_flown(sc, res, problem.constraints[0]), res.message
    assert res.stats["start"] == "line" and res.stats["dp_status"] == "infeasible"


def test_a_run_no_stage_of_which_keeps_the_constraints_says_which_broke() -> None:
    """A floor no flight can reach in one stage's iterations: no stage is kept, the status
    is a failure and the message names the constraint."""
    sc = small()
    problem = trajopt.Problem(sc, T, "pf", [trajopt.MinRate(0.9, users=[8])])
    res = trajopt.solve(problem, "ocp", max_iter=3, betas=[8.0])
    assert not res.ok and res.waypoints is None
    assert "min_rate(r_min=0.9, users=[8])" in res.message
    assert all(st["constraints_ok"] is False for st in res.stats["stages"])


def test_fatrop_refuses_side_rows_and_the_declaration_is_the_matrix() -> None:
    sc = small()
    with pytest.raises(trajopt.TrajoptError, match="rows after every stage"):
        trajopt.solve(trajopt.Problem(sc, T, "pf", [DISC]), "ocp", solver="fatrop")
    row = support_matrix()["ocp"]
    assert [row[c] for c in ("no_fly", "min_rate", "max_path_length", "energy_budget")] == [
        "yes"
    ] * 4
    assert row["energy_penalty"] == "yes" and "any smooth" in row["objectives"]


# ------------------------------------------------------------------------ objectives
def test_an_energy_penalty_is_the_exact_one_and_spends_less():
    sc, lam = small(), 2e-3
    res = trajopt.solve(sc, "ocp", trajopt.energy_penalised("pf", lam), T)
    plain = _free("double-integrator", "multiple-shooting")
    assert res.ok and res.status is not Status.BELOW_REFERENCE, res.message
    dt = SAMPLE_DTS[-1]
    step = np.hypot(*np.diff(flown_samples(res, dt), axis=0).T)
    energy = float(np.sum(rotary_power(step / dt)) * dt)
    j = np.log10(trajopt.rate_matrix(sc, res.waypoints[:-1])).sum() - lam * energy
    assert res.objective == pytest.approx(j, rel=TOL["energy_sampled_rel"])
    assert res.evaluation.energy_J < plain.evaluation.energy_J
    assert res.evaluation.objective_continuous >= res.stats["start_value"]


@pytest.mark.slow
def test_weighted_pf_and_a_users_smooth_objective_are_optimised():
    sc = small()
    w = np.linspace(0.5, 1.5, sc.n_ue)
    res = trajopt.solve(sc, "ocp", trajopt.weighted_pf(w), T)
    assert res.ok and res.status is not Status.BELOW_REFERENCE, res.message
    j = float((np.log10(trajopt.rate_matrix(sc, res.waypoints[:-1])) @ w).sum())
    assert res.objective == pytest.approx(j, rel=TOL["objective_rel"])
    assert res.evaluation.objective_continuous > res.stats["start_value"]
    # the weights move the answer: the PF flight is worse on the weighted metric
    plain = _free("double-integrator", "multiple-shooting")
    wj = float((np.log10(trajopt.rate_matrix(sc, plain.waypoints[:-1])) @ w).sum())
    assert res.objective > wj
    mine = trajopt.Objective(
        "sum_again", lambda r: r.sum(axis=-1), "the sum rate, again",
        smooth=lambda rates, xp: xp.sum1(rates),
    )  # fmt: skip
    res = trajopt.solve(sc, "ocp", mine, T)
    assert res.ok and res.stats["gain_over_start"] > 0
    assert res.objective == pytest.approx(
        float(trajopt.rate_matrix(sc, res.waypoints[:-1]).sum()), rel=TOL["objective_rel"]
    )


def test_objectives_without_a_smooth_form_are_refused():
    """Refused before anything runs: a per-step law with no smooth form, an objective of
    the capacities even with one, a user's law under a registered name; and by the method
    itself when called directly."""
    sc = small()
    refused = {
        "least": trajopt.Objective("least", lambda r: r.min(axis=-1), "the least rate"),
        "cap": trajopt.Objective(
            "cap",
            None,
            "mean capacity",
            of_capacity=lambda c: float(c.mean()),
            smooth=lambda c, xp: xp.sum1(c),
        ),
        "pf": trajopt.Objective("pf", lambda r: r.sum(axis=-1), "not pf"),
    }
    for name, obj in refused.items():
        with pytest.raises(trajopt.TrajoptError, match=f"cannot honour the objective '{name}'"):
            trajopt.solve(sc, "ocp", obj, T)
    from trajopt.methods.ocp import run_ocp

    with pytest.raises(trajopt.TrajoptError, match="no smooth form"):
        run_ocp(trajopt.Problem(sc, T, refused["least"]))


# ------------------------------------------------------------------------ the primitives
def _numbers(expr, pr, x) -> np.ndarray:
    f = ca.Function("e", [pr.nlp["x"], pr.nlp["p"]], [expr])
    return np.asarray(f(x, pr.params(2.0, 0.005)), dtype=float)


@pytest.mark.parametrize(("vehicle", "kind"), FLIGHTS)
@pytest.mark.one_fast
def test_the_primitives_are_the_flight_the_result_returns(vehicle: str, kind: str) -> None:
    """On the free flight's own point: the points are the flight's positions, the length
    and the energy at least the exact checks' (and within their smoothing), and the keep-out
    margin covers the chord and the curve's bulge."""
    sc = small()
    res = _free(vehicle, kind)
    pr = build(sc, T, "pf", vehicle, kind)
    states, controls, mid = start_point(pr, res.trajectory)
    x = pr.pack(states, clip_controls(pr, controls), clip_controls(pr, mid))
    traj = pr.trajectory(x)
    flight = _flight_of(pr)
    ctx = OCPContext(sc, pr.vehicle, kind, T, pr.h, pr.n, flight, pr.nlp["p"][0], subnodes=3)
    pts = _numbers(ctx.points, pr, x)
    times = np.arange(1, 3 * pr.n) * (pr.h / 3)
    # the interpolant's own formulas; the unicycle's RK4 from each node (its flight is exact)
    slack = 1e-4 if (vehicle, kind) == ("unicycle", "multiple-shooting") else 1e-9
    assert np.abs(pts - traj.sample(times)).max() <= min(slack, ctx.slack)
    length = _numbers(ctx.path_length(), pr, x).item()
    assert arc_length(traj) <= length <= arc_length(traj) + PATH_EPS_MS * T
    energy = _numbers(ctx.energy(ROTARY_WING.power_of_sq), pr, x).item()
    # an upper bound, within the square-root guard's few hundredths of a joule
    assert trajopt.energy(traj) <= energy <= trajopt.energy(traj) + 1e5 * ENERGY_SQRT_EPS
    lim = Limits.of(sc)
    assert ctx.accel == accel_bound(get_vehicle(vehicle), lim) >= lim.a_max
    for zone in (DISC, CASES["polygon"][0]):
        want = zone.margin_for(ctx.chord) + ctx.bulge(ctx.chord)
        assert zone.margin_for(ctx.point_spacing_for(zone)) == pytest.approx(want, rel=1e-9)


def _flight_of(pr):
    """The programme's ``flight(k, s)``, rebuilt as the builders write it."""
    from trajopt.formulations.ocp import collocation, multiple_shooting

    x = pr.nlp["x"]
    veh, sc, h = pr.vehicle, pr.scaling, pr.h
    nx, nu = veh.n_x, veh.n_u
    if pr.kind == "multiple-shooting":
        d = (pr.n_x - nx) // pr.n
        B = ca.reshape(x[: d * pr.n], d, pr.n)

        def flight(ks, ss):
            fn = multiple_shooting._flight_function(veh, sc, h, d, pr.substeps)
            return fn.map(len(ks))(B[:, ks], ca.DM(ss).T)

        return flight
    hs = pr.ix_mid is not None
    d = nx + nu + pr.n_aux
    dm = nu + pr.n_aux if hs else 0
    n_node = d * (pr.n + 1)
    B = ca.reshape(x[:n_node], d, pr.n + 1)
    M = ca.reshape(x[n_node:], dm, pr.n) if hs else ca.MX(0, pr.n)

    def flight(ks, ss):
        fn = collocation._flight_function(veh, sc, pr.kind, h, d, dm).map(len(ks))
        mid = M[:, ks] if hs else ca.MX(0, len(ks))
        return fn(B[:, ks], B[:, [k + 1 for k in ks]], mid, ca.DM(ss).T)

    return flight


def test_the_covering_spacing_inverts_the_margin() -> None:
    for zone in (DISC, CASES["polygon"][0]):
        for m in (0.01, 0.3, 4.0):
            l_ = covering_spacing(zone, m)
            assert zone.margin_for(l_) >= m and zone.margin_for(l_ * (1 - 1e-9)) < m * 1.001


def test_the_rows_are_part_of_the_cached_structure() -> None:
    sc = small()
    cons = (DISC, trajopt.MaxPathLength(1450.0))
    pr = build(sc, T, "pf", constraints=cons)
    assert build(sc, T, "pf", constraints=cons) is pr
    assert pr.n_g == build(sc, T, "pf").n_g + pr.n_side
    assert [what for what, _ in pr.side.blocks][-1] == cons[1].label()
    a = build(sc, T, trajopt.energy_penalised("pf", 1e-3))
    assert build(sc, T, trajopt.energy_penalised("pf", 5e-3)) is a
    assert a.params(1.0, 0.01, energy_weight=5e-3)[-1] == 5e-3
