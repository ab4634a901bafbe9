"""The ``ocp`` method: dynamics, limits as flown, the interpolant, safeguards, failures.

Oracles are independent of the transcriptions: ``scipy.integrate.solve_ivp`` integrates the
returned controls; the limits are re-measured from the returned trajectory's positions by
finite differences (every vehicle: its flight, not its states); the objective by
:func:`trajopt.evaluate`.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from tolerances import TOL

import trajopt
from trajopt.formulations.ocp import OCP_TRANSCRIPTIONS, build, control_step
from trajopt.motion.vehicles import VEHICLES, get_vehicle

#: Tolerances of this file (tests/tolerances.py belongs to the rest of the suite).
OCP_TOL = {
    # Dynamics defects in scaled units (km, V_max, rad): IPOPT's constr_viol_tol is 1e-8 on
    # the normalised defects, ~1e-9 of these units; 1e-6 is the brief's bound.
    "defect": 1e-6,
    # Positions of the interpolant against solve_ivp (rtol = atol = 1e-11) of the returned
    # controls: exact flights (the double integrator's polynomials, the unicycle's closed
    # form under multiple shooting) must agree to 1 mm.
    "ivp_m": 1e-3,
    # Collocation and shooting are different discretisations with different local optima:
    # the brief's 0.2 % on the paper network.
    "transcriptions_rel": 2e-3,
}
T_SMALL = 96.0
KINDS = tuple(OCP_TRANSCRIPTIONS)
PAIRS = [(v, k) for v in VEHICLES for k in KINDS]


def small(seed: int = 3) -> trajopt.Scenario:
    return trajopt.make_scenario(seed, n_mbs=2, n_ue=10)


_CACHE: dict[tuple, trajopt.Result] = {}


def solved(vehicle: str, kind: str, seed: int = 3, **opts) -> trajopt.Result:
    key = (vehicle, kind, seed, tuple(sorted(opts.items())))
    if key not in _CACHE:
        _CACHE[key] = trajopt.solve(
            small(seed), "ocp", "pf", T_SMALL, vehicle=vehicle, transcription=kind, **opts
        )
    return _CACHE[key]


@pytest.mark.parametrize(("vehicle", "kind"), PAIRS)
@pytest.mark.one_fast
def test_solves_with_tiny_defects_and_never_below_the_start(vehicle: str, kind: str) -> None:
    res = solved(vehicle, kind)
    assert res.status is trajopt.Status.OPTIMAL, res.message
    assert res.stats["max_defect"] < OCP_TOL["defect"]
    # the continuous metric as evaluated by trajopt.evaluate, from the result's trajectory
    ev = trajopt.evaluate(small(), res.trajectory, "pf", T=T_SMALL)
    assert ev.objective_continuous == res.evaluation.objective_continuous
    assert res.stats["start_within_limits"]
    assert ev.objective_continuous >= res.stats["start_value"]
    assert res.stats["gain_over_start"] >= 0
    # waypoints are the flight at t_i = i delta; the endpoints are the mission's
    np.testing.assert_allclose(res.waypoints, res.trajectory.sample(np.arange(13) * 8.0))
    np.testing.assert_allclose(res.waypoints[[0, -1]], [small().start, small().destination],
                               atol=1e-9)  # fmt: skip


def _flown_fd(vehicle: str, traj, dt: float = 0.01) -> dict[str, float]:
    """Maxima of the speed, the vehicle's acceleration (the unicycle's a_max bounds its
    tangential one) and the turn rate (where both speeds are at least 1 m/s) by finite
    differences of the positions every ``dt``."""
    t = np.linspace(0.0, traj.T, round(traj.T / dt) + 1)
    c = np.diff(traj.sample(t), axis=0) / dt
    speed = np.linalg.norm(c, axis=1)
    if vehicle == "unicycle":
        acc = np.abs(np.diff(speed)) / dt
    else:
        acc = np.linalg.norm(np.diff(c, axis=0), axis=1) / dt
    head = np.arctan2(c[:, 1], c[:, 0])
    turn = np.abs(np.angle(np.exp(1j * np.diff(head)))) / dt
    moving = (speed[:-1] >= 1.0) & (speed[1:] >= 1.0)
    return {
        "speed": float(speed.max()),
        "accel": float(acc.max()),
        "turn": float(np.degrees(turn[moving].max(initial=0.0))),
    }


#: A network whose flights reach the limits (speed, acceleration and, for the unicycle, the
#: turn rate at their caps).
VERDICT_SEED = 2


@pytest.mark.parametrize(("vehicle", "kind"), PAIRS)
@pytest.mark.one_fast
def test_the_verdict_is_the_flight_s_and_the_flight_keeps_the_limits(
    vehicle: str, kind: str
) -> None:
    """``stats["within_limits"]`` and compare's flags and columns on the row are true
    exactly when finite differences of the returned trajectory every 0.01 s keep the
    limits (the scenario's, and 5 % tighter ones, which the flights at their caps break,
    clear of the differences' errors); and every transcription of every vehicle keeps
    them."""
    from trajopt.compare.comparison import _record
    from trajopt.motion.kinematics import LIMIT_KEYS, LIMITS_RTOL, kinematics

    res = solved(vehicle, kind, VERDICT_SEED)
    assert res.ok, res.message
    sc = small(VERDICT_SEED)
    fd = _flown_fd(vehicle, res.trajectory)
    tol = 1.0 + TOL["flown_fd_rel"]
    columns = {"speed": "max_speed", "accel": "max_accel", "turn": "max_turn_rate_deg_s"}
    broken = set()
    for scale in (1.0, 0.95):
        lim = sc.replace(v_max=sc.v_max * scale, a_max=sc.a_max * scale,
                         turn_rate_max_deg_s=sc.turn_rate_max_deg_s * scale)  # fmt: skip
        limit = {"speed": lim.v_max, "accel": lim.a_max, "turn": lim.turn_rate_max_deg_s}
        independent = {k: fd[k] <= limit[k] * tol for k in LIMIT_KEYS}
        verdict = kinematics(lim, res.trajectory).within
        assert {k: verdict[k] for k in LIMIT_KEYS} == independent, (scale, fd, verdict)
        broken |= {k for k, ok in independent.items() if not ok}
        if scale == 1.0:
            assert all(independent.values()), fd
            assert res.stats["within_limits"] == verdict
    assert broken  # the tighter limits are broken somewhere: the check can fail
    # compare's record of the row: the same verdict, its columns by the same rule
    rec = _record(f"ocp/{vehicle}/{kind}", sc, res, None)
    assert rec["within_limits"] == res.stats["within_limits"]
    for k, col in columns.items():
        assert rec[col] == res.stats["flown"][col]
        limit = {"speed": sc.v_max, "accel": sc.a_max, "turn": sc.turn_rate_max_deg_s}[k]
        assert rec[f"within_{k}"] == (rec[col] <= limit * (1 + LIMITS_RTOL))
        assert fd[k] <= rec[col] * tol  # the verdict sees what the differences see
    assert res.stats["flown"]["sample_dt"] == 0.05


def _integrate(vehicle: str, traj) -> float:
    """Largest distance between the interpolant and solve_ivp of its controls from x(0)."""
    veh = get_vehicle(vehicle)
    x = traj.states[0].copy()
    worst = 0.0
    for k in range(traj.n_intervals):
        a, b = k * traj.h, (k + 1) * traj.h

        def rhs(t: float, z: np.ndarray, a: float = a, b: float = b) -> np.ndarray:
            # the control of this interval (it may jump at the nodes)
            return veh.f(z, traj.sample_control([min(max(t, a + 1e-9), b - 1e-9)])[0])

        sol = solve_ivp(rhs, (a, b), x, t_eval=np.linspace(a, b, 5), rtol=1e-11, atol=1e-11,
                        method="DOP853")  # fmt: skip
        worst = max(worst, float(np.abs(sol.y[:2].T - traj.sample(sol.t)).max()))
        x = sol.y[:, -1]  # carried on: an integration of the whole horizon
    return worst


@pytest.mark.parametrize(
    ("vehicle", "kind"),
    [("double-integrator", k) for k in KINDS] + [("unicycle", "multiple-shooting")],
)
@pytest.mark.one_fast
def test_interpolant_is_the_flight_of_its_controls(vehicle: str, kind: str) -> None:
    assert _integrate(vehicle, solved(vehicle, kind).trajectory) <= OCP_TOL["ivp_m"]


@pytest.mark.parametrize("theta", [0.0, 1e-9, 0.3, 1.0 - 1e-6, 1.0 + 1e-6, 2.0, -3.0])
def test_unicycle_displacement_is_the_integral(theta: float) -> None:
    """The closed form of the unicycle's flight under constant controls (its power series
    below ``|theta| = 1``, where the closed form cancels) against quadrature."""
    from scipy.integrate import quad

    from trajopt.motion.ocp_trajectory import unicycle_displacement

    v0, phi0, dv, tau = 7.0, 0.4, -1.5, 2.0
    w = theta / tau

    def speed_along(t: float, i: int) -> float:
        return (v0 + dv * t) * (math.cos, math.sin)[i](phi0 + w * t)

    ref = [quad(speed_along, 0.0, tau, args=(i,), epsabs=0.0, epsrel=1e-13)[0] for i in (0, 1)]
    got = unicycle_displacement([v0], [phi0], [dv], [w], tau)[0]
    np.testing.assert_allclose(got, ref, rtol=0, atol=TOL["quadrature_rel"] * np.abs(ref).max())


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["trapezoidal", "hermite-simpson"])
def test_unicycle_collocation_drift_shrinks_with_h(kind: str) -> None:
    """The unicycle's collocation polynomial is not the exact flight of its controls: the
    drift of an integration of them is the collocation error, and shrinks with h."""
    coarse = _integrate("unicycle", solved("unicycle", kind, h=4.0).trajectory)
    fine = _integrate("unicycle", solved("unicycle", kind, h=1.0).trajectory)
    assert fine < coarse


@pytest.mark.parametrize("kind", KINDS)
def test_quadrature_points_are_the_trajectory(kind: str) -> None:
    """What the NLP integrates is what the trajectory samples."""
    res = solved("double-integrator", kind)
    pr = build(small(), T_SMALL, "pf", "double-integrator", kind, 2.0)
    assert pr.quad_weights.sum() == pytest.approx(T_SMALL)
    x = pr.pack(res.trajectory.states, res.trajectory.controls, res.trajectory.mid_controls)
    np.testing.assert_allclose(pr.positions(x), res.trajectory.sample(pr.quad_times), atol=1e-6)


@pytest.mark.slow
def test_state_control_sampling_and_velocity() -> None:
    traj = solved("unicycle", "hermite-simpson").trajectory
    t = np.linspace(0, T_SMALL, 97)
    assert traj.sample_state(t).shape == (97, 4) and traj.sample_control(t).shape == (97, 2)
    x = traj.sample_state(t)
    np.testing.assert_allclose(traj.sample(t), x[:, :2])
    # the velocity is the derivative of the position (central differences, smooth inside)
    tm = t[1:-1] + 0.3
    d = (traj.sample(tm + 1e-4) - traj.sample(tm - 1e-4)) / 2e-4
    np.testing.assert_allclose(traj.velocity(tm), d, atol=1e-5)


@pytest.mark.slow
def test_warm_starts_line_array_result() -> None:
    sc = small()
    line = trajopt.solve(sc, "ocp", "pf", T_SMALL, transcription="multiple-shooting",
                         warm_start="line")  # fmt: skip
    assert line.ok and line.stats["warm_start"] == "line"
    assert line.evaluation.objective_continuous >= line.stats["start_value"]
    dp = trajopt.solve(sc, "dp", "pf", T_SMALL)
    arr = trajopt.solve(sc, "ocp", "pf", T_SMALL, transcription="multiple-shooting",
                        warm_start=dp.waypoints)  # fmt: skip
    assert arr.ok and arr.stats["warm_start"] == "positions"
    assert not arr.stats["start_within_limits"]  # straight segments turn corners
    from_nlp = trajopt.solve(sc, "ocp", "pf", T_SMALL, warm_start="ipopt")
    assert from_nlp.ok and from_nlp.stats["warm_start"] == "ipopt"
    assert from_nlp.stats["start_within_limits"]  # its Bezier curve, drawn into the limits
    assert from_nlp.evaluation.objective_continuous >= from_nlp.stats["start_value"]
    again = trajopt.solve(sc, "ocp", "pf", T_SMALL, transcription="multiple-shooting",
                          warm_start=line)  # fmt: skip
    assert again.ok and again.stats["warm_start"] == "trajectory"
    assert again.evaluation.objective_continuous >= line.evaluation.objective_continuous * (
        1 + 1e-9 * np.sign(line.evaluation.objective_continuous)
    )


@pytest.mark.slow
def test_p5_runs_with_its_rank_stage() -> None:
    res = trajopt.solve(small(), "ocp", "p5", T_SMALL, transcription="trapezoidal")
    assert res.ok, res.message
    assert any(s["start"] == "rank" for s in res.stats["stages"])
    assert res.evaluation.objective_continuous >= res.stats["start_value"] or (
        res.status is trajopt.Status.BELOW_REFERENCE
    )


def test_iteration_cap_is_a_status_with_a_message() -> None:
    res = trajopt.solve(small(), "ocp", "pf", T_SMALL, max_iter=1)
    assert res.status is not trajopt.Status.OPTIMAL
    if res.status is trajopt.Status.USER_LIMIT:
        assert "iteration cap" in res.message


def test_acceptable_level_is_named_in_the_message() -> None:
    """IPOPT's acceptable-level stop (forced: an acceptable tolerance met at once) is
    ``optimal_inaccurate`` with a message naming the stage and the tolerance missed."""
    opts = {"ipopt.acceptable_iter": 1, "ipopt.acceptable_tol": 1e6,
            "ipopt.acceptable_constr_viol_tol": 1e6, "ipopt.acceptable_dual_inf_tol": 1e10,
            "ipopt.acceptable_compl_inf_tol": 1e6}  # fmt: skip
    res = trajopt.solve(small(), "ocp", "pf", T_SMALL, tol=1e-12, solver_options=opts)
    assert res.status is trajopt.Status.OPTIMAL_INACCURATE, res.status
    assert "acceptable" in res.message and "tol = 1e-12" in res.message


@pytest.mark.parametrize("vehicle", VEHICLES)
@pytest.mark.parametrize("kind", KINDS)
def test_effort_term_is_small_and_only_where_declared(vehicle: str, kind: str) -> None:
    """The NLP's objective is the surrogate's quadrature plus the vehicle's effort term
    (the unicycle's turn-rate control only), and the surrogate reported leaves it out."""
    from trajopt.formulations.ocp.base import EFFORT_WEIGHTS

    pr = build(small(), T_SMALL, "pf", vehicle, kind, 2.0)
    rng = np.random.default_rng(5)
    x = rng.uniform(-1.0, 1.0, pr.n_x)
    p = pr.params(8.0, 0.01)
    f_nlp = float(ca.Function("f", [pr.nlp["x"], pr.nlp["p"]], [pr.nlp["f"]])(x, p))
    extra = f_nlp + pr.surrogate_value(x, p) / pr.scenario.n_ue
    w = EFFORT_WEIGHTS[vehicle]
    u = x[pr.ix_control] if pr.ix_mid is None else np.vstack([x[pr.ix_control], x[pr.ix_mid]])
    expected = sum(wi * np.mean(u[:, i] ** 2) for i, wi in enumerate(w))
    assert extra == pytest.approx(expected, rel=1e-9, abs=1e-15)
    assert (expected > 0) == (vehicle == "unicycle")


@pytest.mark.slow
def test_unicycle_shooting_converges_on_the_paper_network() -> None:
    """Without the effort term the unicycle's heading at rest is a flat direction and
    IPOPT stopped at its acceptable level here (``optimal_inaccurate``)."""
    res = trajopt.solve(trajopt.make_scenario(0), "ocp", "pf", 240.0, vehicle="unicycle",
                        transcription="multiple-shooting")  # fmt: skip
    assert res.status is trajopt.Status.OPTIMAL, (res.status, res.message)


@pytest.mark.slow
def test_compiled_stage_gives_the_same_solve(monkeypatch, tmp_path) -> None:
    """With ``TRAJOPT_NLP_CODEGEN=1`` the stage Hessian runs compiled C (when a compiler is
    there): the same iterates as CasADi's virtual machine, bit for bit (the NumPy stage,
    the default where it exists, is off for both)."""
    from trajopt.formulations import codegen
    from trajopt.formulations.ocp import _cached, derivatives

    if codegen.find_compiler() is None:
        pytest.skip("no C compiler")
    monkeypatch.setattr(derivatives, "NUMPY_STAGE", False)  # compare with the VM itself
    _cached.cache_clear()
    sc = small(4)
    vm = trajopt.solve(sc, "ocp", "pf", T_SMALL)
    assert build(sc, T_SMALL, "pf", "double-integrator", "trapezoidal", 2.0).codegen == "off"
    monkeypatch.setenv(codegen.ENABLE_ENV, "1")
    monkeypatch.setenv(codegen.CACHE_ENV, str(tmp_path))
    _cached.cache_clear()
    try:
        native = trajopt.solve(sc, "ocp", "pf", T_SMALL)
        pr = build(sc, T_SMALL, "pf", "double-integrator", "trapezoidal", 2.0)
        assert pr.codegen in ("compiled", "cached"), pr.codegen
    finally:
        _cached.cache_clear()  # later tests build in the virtual machine again
    assert native.iterations == vm.iterations
    np.testing.assert_array_equal(native.waypoints, vm.waypoints)
    assert native.evaluation.objective_continuous == vm.evaluation.objective_continuous


def test_infeasible_mission_is_a_status() -> None:
    """At rest at both ends with a tiny acceleration, 1.4 km cannot be flown in 96 s."""
    sc = small().replace(a_max=0.05)
    res = trajopt.solve(sc, "ocp", "pf", T_SMALL, end_at_rest=True, max_iter=100)
    assert not res.ok or res.status is trajopt.Status.USER_LIMIT
    assert res.status is not trajopt.Status.OPTIMAL


def test_a_control_step_not_dividing_T_is_the_longest_that_does() -> None:
    """h = 5 s over T = 96 s: ceil(96 / 5) = 20 intervals of 4.8 s (by hand); h = 4 s, which
    divides 96 s, is itself."""
    sc = small()
    pr = build(sc, T_SMALL, "pf", "double-integrator", "trapezoidal", 5.0)
    assert (pr.n, pr.h) == (20, 4.8)
    assert build(sc, T_SMALL, "pf", "double-integrator", "trapezoidal", 4.0).h == 4.0
    assert control_step(T_SMALL, 5.0) == 4.8 and control_step(T_SMALL, 4.0) == 4.0


def test_bad_options_raise_naming_them() -> None:
    sc = small()
    with pytest.raises(trajopt.TrajoptError, match=r"h must be a number in \(0, inf\) s"):
        trajopt.solve(sc, "ocp", "pf", T_SMALL, h=-5.0)
    with pytest.raises(trajopt.TrajoptError, match="double-integrator, unicycle"):
        trajopt.solve(sc, "ocp", "pf", T_SMALL, vehicle="plane")
    with pytest.raises(trajopt.TrajoptError, match="hermite-simpson"):
        trajopt.solve(sc, "ocp", "pf", T_SMALL, transcription="euler")
    with pytest.raises(trajopt.TrajoptError, match="fatrop"):
        trajopt.solve(sc, "ocp", "pf", T_SMALL, transcription="trapezoidal", solver="fatrop")
    with pytest.raises(trajopt.TrajoptError, match="warm_start"):
        trajopt.solve(sc, "ocp", "pf", T_SMALL, warm_start="nowhere")


@pytest.mark.slow
def test_collocation_and_shooting_agree_on_the_paper_network() -> None:
    sc = trajopt.make_scenario(0)
    vals = {
        k: trajopt.solve(sc, "ocp", "pf", 240.0, transcription=k).evaluation.objective_continuous
        for k in KINDS
    }
    ref = vals["multiple-shooting"]
    for k, v in vals.items():
        assert abs(v - ref) <= OCP_TOL["transcriptions_rel"] * abs(ref), (k, vals)


@pytest.mark.slow
def test_continuous_objective_converges_as_h_shrinks() -> None:
    """Refining h from the previous solution does not lower the continuous objective (a
    flight on the grid h is one on h/2, and the method does not end below its start without
    saying so); and the transcription's quadrature of a fixed flight converges to the
    integral as h shrinks (dense oracle)."""
    sc = small(7)
    start: object = "dp"
    for h in (4.0, 2.0, 1.0):
        res = trajopt.solve(sc, "ocp", "pf", T_SMALL, h=h, warm_start=start)
        assert res.ok, res.message
        # never below its start, or said so (the metric samples C every second, the NLP
        # integrates it: the two may disagree by a hair)
        if res.status is not trajopt.Status.BELOW_REFERENCE:
            assert res.evaluation.objective_continuous >= res.stats["start_value"]
        start = res

    from trajopt.formulations.surrogates import stage_functions
    from trajopt.methods.ocp_flight import start_point, start_trajectory
    from trajopt.problem.problem import Problem

    value = stage_functions(sc, "pf").value
    bez, _, _ = start_trajectory(Problem(sc, T_SMALL, "pf"), "dp")
    t = np.linspace(0.0, T_SMALL, 19201)
    for kind in ("trapezoidal", "hermite-simpson"):
        errs = []
        for h in (4.0, 2.0, 1.0):
            pr = build(sc, T_SMALL, "pf", "double-integrator", kind, h)
            x = pr.pack(*start_point(pr, bez))
            p = pr.params(2.0, 0.005)
            r = pr.trajectory(x).sample(t).T / 1000.0
            c = np.asarray(value.map(t.size)(r, np.zeros((0, t.size)), 2.0, 0.005, 1.0,
                                             np.zeros((0, t.size)))).ravel()  # fmt: skip
            dense = float(np.sum(0.5 * (c[1:] + c[:-1]) * np.diff(t))) / sc.delta
            errs.append(abs(pr.surrogate_value(x, p) - dense))
        assert errs[2] < errs[1] < errs[0], (kind, errs)


@pytest.mark.slow
def test_fatrop_runs_multiple_shooting() -> None:
    from trajopt.solvers import NLP_SOLVERS

    if not NLP_SOLVERS["fatrop"].available():
        pytest.skip("CasADi here has no fatrop plugin")
    res = trajopt.solve(small(), "ocp", "pf", T_SMALL, transcription="multiple-shooting",
                        solver="fatrop")  # fmt: skip
    assert res.ok, res.message
    assert res.stats["max_defect"] < OCP_TOL["defect"]
    assert all(res.stats["within_limits"].values())


@pytest.mark.slow
def test_cached_derivatives_are_casadi_s() -> None:
    """The shared evaluation's gradient and Hessian, and the constraints' expanded
    Jacobian, equal CasADi's AD of the plain NLP."""
    import casadi as ca

    for vehicle, kind in (
        ("double-integrator", "hermite-simpson"),
        ("unicycle", "hermite-simpson"),
    ):
        pr = build(small(), T_SMALL, "pf", vehicle, kind, 2.0)
        traj = solved(vehicle, kind).trajectory
        x = pr.pack(traj.states, traj.controls, traj.mid_controls)
        p = pr.params(2.0, 0.005)
        lam = np.random.default_rng(0).normal(size=pr.n_g)
        X, P = pr.nlp["x"], pr.nlp["p"]
        lf, lg = ca.MX.sym("lf"), ca.MX.sym("lg", pr.n_g)
        lag = lf * pr.nlp["f"] + ca.dot(lg, pr.nlp["g"])
        ad = ca.Function("ad", [X, P, lf, lg], [ca.gradient(pr.nlp["f"], X),
                                                ca.triu(ca.hessian(lag, X)[0])])  # fmt: skip
        g_ad, h_ad = (np.array(v) for v in ad(x, p, 0.7, lam))
        _, g = pr.derivatives["grad_f"](x, p)
        h = pr.derivatives["hess_lag"](x, p, 0.7, lam)
        np.testing.assert_allclose(np.array(g).ravel(), g_ad.ravel(), atol=1e-10)
        np.testing.assert_allclose(np.array(h), h_ad, atol=1e-9 * np.abs(h_ad).max())
        # the constraints' Jacobian, from their SX expansion, against MX AD of the graph
        jac_ad = ca.Function("jac_ad", [X, P], [pr.nlp["g"], ca.jacobian(pr.nlp["g"], X)])
        (g_ad, j_ad), (g_sx, j_sx) = jac_ad(x, p), pr.derivatives["jac_g"](x, p)
        for ours, ref in ((np.array(g_sx), np.array(g_ad)), (np.array(j_sx), np.array(j_ad))):
            atol = TOL["nlp_derivative_rel"] * np.abs(ref).max()
            np.testing.assert_allclose(ours, ref, rtol=0, atol=atol)


@pytest.mark.parametrize(
    "physics",
    [{"uav_link": "mixture"}, {"uav_link": "fspl"}, {"antenna": "dipole"}, {"backhaul": True}],
    ids=lambda d: "-".join(f"{k}={v}" for k, v in d.items()),
)
@pytest.mark.one_fast
def test_every_physics_option_of_the_surrogates(physics: dict) -> None:
    sc = small().replace(**physics)
    res = trajopt.solve(sc, "ocp", "sum", T_SMALL)
    assert res.ok, res.message
    assert all(res.stats["within_limits"].values())
    assert res.evaluation.objective_continuous >= res.stats["start_value"]
