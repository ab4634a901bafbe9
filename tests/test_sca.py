"""The ``sca`` method: successive convexification in CVXPY with SCvx trust regions.

Checked on small networks: the exact objective of its accepted iterates never falls (the
exact filter on top of the ratio test; also on the paper scenario, and for the OCP
formulation), the ratio test alone converges to a first-order stationary point of the
smoothed objective (IPOPT started there finds nothing better), it never ends below the
DP, fails with a status or a clear error, and its subproblem is DPP, built once per
structure and canonicalised once.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from problems import tiny_grid_scenario
from tolerances import TOL

import trajopt
from trajopt.errors import TrajoptError
from trajopt.status import Status

T = 160.0  # N = 20 waypoint steps
#: Relative gain IPOPT may still find from SCA's converged point, on the same surrogate.
STATIONARITY_RTOL = 2e-6


def _net(seed: int) -> trajopt.Scenario:
    return trajopt.make_scenario(seed=seed, n_mbs=2, n_ue=10)


@pytest.mark.parametrize("model", ["second", "first"])
@pytest.mark.parametrize(("seed", "objective"), [(0, "pf"), (2, "sum")])
def test_converges_to_a_stationary_point(seed: int, objective: str, model: str) -> None:
    """The ratio test alone (SCvx): IPOPT started from the converged point, at the same
    beta, gains nothing. With the exact filter (the default) the run stops earlier where
    the model's steps lower the exact objective, which a stationary point of the smoothed
    one need not be (``final_stop == "exact"``; see ``docs/sca.md``)."""
    sc = _net(seed)
    res = trajopt.solve(sc, "sca", objective, T, model=model, acceptance="smoothed")
    assert res.status is Status.OPTIMAL, res.message
    assert res.stats["final_stop"] == "model" and res.stats["n_rejected_exact"] == 0
    beta, mine = res.stats["final_beta"], res.stats["final_surrogate"]
    ipopt = trajopt.solve(
        sc, "ipopt", objective, T, warm_start=res.stats["final_iterate"], betas=[beta]
    )
    theirs = ipopt.stats["stages"][0]["surrogate"]
    assert ipopt.stats["stages"][0]["status"] == "optimal"
    assert theirs <= mine + STATIONARITY_RTOL * abs(mine)


def test_stationarity_check_can_fail() -> None:
    """The same check from a point that is not stationary (the DP's) does see a gain."""
    sc = _net(0)
    res = trajopt.solve(sc, "sca", "pf", T, max_iter=1, acceptance="smoothed")
    beta = res.stats["history"][0]["beta"]
    first = res.stats["history"][0]
    ipopt = trajopt.solve(sc, "ipopt", "pf", T, warm_start="dp", betas=[beta])
    assert first["accepted"]
    mine = first["surrogate"] - first["actual"]  # the start's surrogate
    assert ipopt.stats["stages"][0]["surrogate"] > mine + STATIONARITY_RTOL * abs(mine)


@pytest.mark.parametrize("objective", ["pf", "sum", "p5"])
@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.one_fast
def test_never_below_the_dp(seed: int, objective: str) -> None:
    sc = _net(seed)
    res = trajopt.solve(sc, "sca", objective, T)
    dp = trajopt.solve(sc, "dp", objective, T)
    assert res.ok
    assert res.status is not Status.BELOW_REFERENCE, res.message
    assert res.objective >= dp.objective - 1e-12 * abs(dp.objective)
    assert res.stats["gain_over_reference"] >= 0.0
    assert res.stats["dp_value"] == pytest.approx(dp.objective, rel=1e-12)
    # the limits hold as flown
    steps = np.hypot(*np.diff(res.waypoints, axis=0).T)
    assert np.all(steps <= sc.v_max * sc.delta * (1 + 1e-12))
    lo, hi = sc.flight_square
    assert np.all((res.waypoints >= lo) & (res.waypoints <= hi))


def test_history_and_best_iterate() -> None:
    sc = _net(1)
    res = trajopt.solve(sc, "sca", "pf", T, model="first")  # the linear model has rejections
    hist = res.stats["history"]
    assert len(hist) == res.iterations == res.stats["n_subproblems"]
    keys = {"objective", "best_objective", "candidate_objective", "model_objective",
            "trust_radius", "accepted", "rejected_by", "time_s", "rho", "beta", "stage",
            "surrogate"}  # fmt: skip
    assert all(keys <= set(h) for h in hist)
    assert any(h["accepted"] for h in hist) and not all(h["accepted"] for h in hist)
    # time is cumulative; radii positive; a step is accepted exactly when rho > eta0 and
    # its exact J is not below the current point's; rejected_by says which test failed
    times = [h["time_s"] for h in hist]
    assert times == sorted(times)
    assert all(h["trust_radius"] > 0 for h in hist)
    for h in hist:
        good_ratio = h["model_objective"] > 1e-15 and h["rho"] > 0
        assert h["accepted"] == (h["rejected_by"] is None)
        assert (h["rejected_by"] == "ratio") == (not good_ratio)
        if good_ratio:  # the exact J of the candidate decides
            assert (h["rejected_by"] == "exact") == (h["candidate_objective"] < h["objective"])
        if h["accepted"]:
            assert h["objective"] == h["candidate_objective"]
    assert res.stats["n_rejected_exact"] == sum(h["rejected_by"] == "exact" for h in hist) > 0
    # the best exact J is monotone and is the answer: the last accepted point
    best = [h["best_objective"] for h in hist]
    assert best == sorted(best)
    assert best[-1] == pytest.approx(res.objective, rel=TOL["objective_rel"])
    assert best[-1] == [h["objective"] for h in hist if h["accepted"]][-1]
    # within a stage the smoothed objective of the accepted iterates increases (SCvx)
    for stage in {h["stage"] for h in hist}:
        sur = [h["surrogate"] for h in hist if h["stage"] == stage and h["accepted"]]
        assert all(b > a for a, b in itertools.pairwise(sur))
    # a rejected step leaves the iterate (and its exact J) where it was
    for prev, h in itertools.pairwise(hist):
        if not h["accepted"] and prev["stage"] == h["stage"]:
            assert h["objective"] == prev["objective"]


def _exact_series(res: trajopt.Result) -> list[float | None]:
    """The exact J of the start and of every accepted iterate, in order."""
    accepted = [h["objective"] for h in res.stats["history"] if h["accepted"]]
    return [res.stats["start_objective"], *accepted]


def _non_decreasing(js: list[float | None]) -> bool:
    """Whether ``js`` never falls; None (a point outside the limits, OCP only) ranks below
    every number, so once a point has a J every later one has one too."""
    ranked = [-math.inf if j is None else j for j in js]
    return all(b >= a for a, b in itertools.pairwise(ranked))


@pytest.mark.parametrize("model", ["second", "first"])
@pytest.mark.parametrize("objective", ["pf", "sum", "p5"])
@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.one_fast
def test_accepted_iterates_are_monotone_in_the_exact_objective(
    seed: int, objective: str, model: str
) -> None:
    """Over every stage (beta changes, p5's rank stage): the start's exact J, then the
    accepted iterates', never fall, and the answer is the last of them."""
    sc = _net(seed)
    res = trajopt.solve(sc, "sca", objective, T, model=model)
    assert res.ok, res.message
    js = _exact_series(res)
    assert _non_decreasing(js), js
    assert len(js) > 2 and len({h["stage"] for h in res.stats["history"]}) >= 3
    assert js[-1] == res.stats["objective_exact"]
    assert res.objective == pytest.approx(js[-1], rel=TOL["objective_rel"])
    # the start is the DP's path, so "never below the start" is by construction
    assert js[0] == pytest.approx(res.stats["dp_value"], rel=TOL["objective_rel"])
    # the filter did turn steps down, each one below the current point (the test bites)
    exact = [h for h in res.stats["history"] if h["rejected_by"] == "exact"]
    assert exact and all(h["candidate_objective"] < h["objective"] for h in exact)


@pytest.mark.parametrize("model", ["second", "first"])
def test_accepted_iterates_are_monotone_on_the_paper_scenario(model: str) -> None:
    sc = trajopt.make_scenario(seed=0)
    res = trajopt.solve(sc, "sca", "pf", 240.0, model=model)
    assert res.status is Status.OPTIMAL, res.message
    js = _exact_series(res)
    assert _non_decreasing(js), js
    assert res.stats["gain_over_reference"] >= 0.0
    assert res.objective == pytest.approx(js[-1], rel=TOL["objective_rel"])


def test_monotone_check_can_fail() -> None:
    """The ratio test alone lets the exact J fall (where an association flips) on the paper
    scenario: the check above sees it."""
    sc = trajopt.make_scenario(seed=0)
    res = trajopt.solve(sc, "sca", "pf", 240.0, acceptance="smoothed")
    assert res.ok and res.stats["acceptance"] == "smoothed"
    assert not _non_decreasing(_exact_series(res))
    # the best of them is still what comes back, never below the start
    assert res.stats["objective_exact"] == max(j for j in _exact_series(res))
    assert res.stats["gain_over_reference"] >= 0.0


def test_second_model_needs_fewer_subproblems() -> None:
    sc = _net(0)
    first = trajopt.solve(sc, "sca", "pf", T, model="first")
    second = trajopt.solve(sc, "sca", "pf", T, model="second")
    assert second.iterations < first.iterations
    assert second.objective == pytest.approx(first.objective, rel=1e-3)


def test_line_start_and_given_waypoints() -> None:
    sc = _net(0)
    line = trajopt.solve(sc, "sca", "pf", T, warm_start="line")
    assert line.ok and "gain_over_reference" not in line.stats
    again = trajopt.solve(sc, "sca", "pf", T, warm_start=line.waypoints, betas=[8.0])
    assert again.ok and again.objective >= line.objective - 1e-9 * abs(line.objective)


def test_iteration_cap_is_a_status() -> None:
    res = trajopt.solve(_net(0), "sca", "pf", T, max_iter=1)
    assert res.status in (Status.USER_LIMIT, Status.BELOW_REFERENCE)
    assert "max_iter=1" in res.message
    assert res.iterations == 1 and res.waypoints is not None


def test_conic_failure_is_a_status() -> None:
    res = trajopt.solve(_net(0), "sca", "pf", T, solver_options={"max_iter": 1})
    assert res.status is Status.SOLVER_ERROR and not res.ok
    assert "CLARABEL" in res.message
    # the cached problem keeps no trace of that call's options
    assert trajopt.solve(_net(0), "sca", "pf", T).status is Status.OPTIMAL


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"solver": "NO_SUCH_SOLVER"}, "unknown conic solver 'NO_SUCH_SOLVER'; valid"),
        ({"model": "third"}, "unknown model 'third'; valid: first, second"),
        ({"formulation": "ocp", "h": -3.0}, r"h must be a number in \(0, inf\) s"),
        ({"h": 4.0}, "formulation='ocp' only"),
        ({"formulation": "grid"}, "valid: waypoints, ocp"),
        ({"trust_radius": 0.0}, "trust_radius"),
        ({"betas": []}, "betas"),
        ({"max_iter": 0}, "max_iter"),
        ({"warm_start": "none"}, "warm_start"),
    ],
)
def test_bad_options_are_errors(options: dict, match: str) -> None:
    with pytest.raises(TrajoptError, match=match):
        trajopt.solve(_net(0), "sca", "pf", T, **options)


def test_solver_not_installed_is_an_error() -> None:
    from trajopt.solvers.conic import CONIC_SOLVERS, KNOWN_CONIC_SOLVERS

    missing = [s for s in KNOWN_CONIC_SOLVERS if s not in CONIC_SOLVERS]
    if not missing:
        pytest.skip("every known conic solver is installed here")
    with pytest.raises(
        TrajoptError, match=f"'{missing[0]}' is not installed here .*; installed: CLARABEL"
    ):
        trajopt.solve(_net(0), "sca", "pf", T, solver=missing[0])


@pytest.mark.parametrize("solver", ["SCS"])
@pytest.mark.slow
def test_other_conic_solvers(solver: str) -> None:
    from trajopt.solvers.conic import CONIC_SOLVERS

    if solver not in CONIC_SOLVERS:
        pytest.skip(f"{solver} is not installed")
    sc = _net(0)
    res = trajopt.solve(sc, "sca", "pf", T, solver=solver)
    ref = trajopt.solve(sc, "sca", "pf", T)
    assert res.ok and res.stats["solver"] == solver
    assert res.objective == pytest.approx(ref.objective, rel=1e-3)


@pytest.mark.parametrize("model", ["first", "second"])
def test_subproblem_is_dpp_and_compiled_once(model: str) -> None:
    from trajopt.formulations import sca

    sc = tiny_grid_scenario(0, n_nodes=4, n_mbs=2, n_ue=10)
    n = 7
    sub = sca.subproblem(n, model)
    assert sub.problem.is_dpp()
    before = sca.BUILD_COUNT.get((n, model), 0)
    trajopt.solve(sc, "sca", "pf", n * sc.delta, model=model)
    chain = sub.problem._cache.param_prog
    assert chain is not None, "CVXPY compiled the parametrised programme"
    assert "CLARABEL" in sub.compiled
    res = trajopt.solve(sc, "sca", "sum", n * sc.delta, model=model)
    assert res.iterations > 1
    assert sca.subproblem(n, model) is sub
    assert sca.BUILD_COUNT[(n, model)] == max(before, 1)
    assert sub.problem._cache.param_prog is chain, "no second canonicalisation"
    assert sub.compile("CLARABEL") is False


def test_nsd_factor() -> None:
    from trajopt.formulations.sca import nsd_factor

    rng = np.random.default_rng(0)
    a = rng.normal(size=(50, 2, 2))
    h = a + np.swapaxes(a, 1, 2)
    h[0] = np.diag([-3.0, 2.0])  # one positive eigenvalue: clipped
    h[1] = np.eye(2)  # convex block: no curvature kept
    lf = nsd_factor(h)
    lam, vec = np.linalg.eigh(h)
    proj = np.einsum("nij,nj,nkj->nik", vec, np.minimum(lam, 0.0), vec)
    np.testing.assert_allclose(lf @ np.swapaxes(lf, 1, 2), -0.5 * proj, atol=1e-12)
    np.testing.assert_allclose(lf[0] @ lf[0].T, np.diag([1.5, 0.0]), atol=1e-12)
    np.testing.assert_allclose(lf[1], 0.0, atol=1e-12)


def test_p5_auxiliary_is_eliminated_exactly() -> None:
    """t* zeroes dC~/dt, and the reduced gradient and Hessian match finite differences
    of phi(r) = max_t C~(r, t) (the envelope theorem and the Schur complement)."""
    from trajopt.formulations.sca import smoothed_objective

    sc = _net(0)
    n, beta = 5, 2.0
    tau = 0.01 / beta
    obj = smoothed_objective(sc, "p5", n)
    r = np.random.default_rng(1).uniform(0.1, 0.9, size=(n, 2))
    v, g, hess, t = obj.evaluate(r, beta, tau, order=2)
    _, gz, _ = obj._hess(*obj._args(r, t, beta, tau, None))
    assert np.max(np.abs(gz[:, 2])) < 1e-9
    h = 1e-5
    for i, j in [(0, 0), (3, 1)]:
        e = np.zeros_like(r)
        e[i, j] = h
        vp, gp, _, _ = obj.evaluate(r + e, beta, tau, order=2)
        vm, gm, _, _ = obj.evaluate(r - e, beta, tau, order=2)
        assert (vp - vm) / (2 * h) == pytest.approx(g[i, j], rel=1e-5, abs=1e-8)
        np.testing.assert_allclose((gp[i] - gm[i]) / (2 * h), hess[i, :, j], rtol=1e-3, atol=1e-5)
    # the CVaR at t* is at least its value at any other t (t* maximises)
    for shift in (-0.05, 0.05):
        c, _, _ = obj._hess(*obj._args(r, t + shift, beta, tau, None))
        assert c.sum() / obj.scale <= v + 1e-12


def test_one_step_mission() -> None:
    """N = 1: nothing to optimise; the only path comes back."""
    sc = tiny_grid_scenario(0, n_nodes=2, n_mbs=2, n_ue=10)
    res = trajopt.solve(sc, "sca", "pf", sc.delta)
    assert res.ok and res.iterations == 0
    assert math.isfinite(res.objective)


# ---------------------------------------------------------------------------- formulation="ocp"
def _ocp(seed: int, **options: object) -> trajopt.Result:
    return trajopt.solve(_net(seed), "sca", "pf", T, formulation="ocp", h=4.0, **options)


@pytest.mark.slow
def test_ocp_formulation_keeps_the_limits_and_the_start() -> None:
    from trajopt.methods.ocp_flight import LIMIT_RTOL, flown_report
    from trajopt.motion.vehicles import Limits

    sc = _net(1)
    res = _ocp(1)
    assert res.status is Status.OPTIMAL, res.message
    assert res.trajectory is not None and res.stats["formulation"] == "ocp"
    rep = flown_report(res.trajectory, Limits.of(sc))
    assert max(rep["excess"].values()) <= LIMIT_RTOL, rep["excess"]
    np.testing.assert_allclose(res.trajectory.sample([0.0, T]), [sc.start, sc.destination],
                               atol=1e-6)  # fmt: skip
    # never below the start, on the OCP's metric (the continuous one)
    assert res.stats["gain_over_start"] >= 0.0
    assert res.evaluation.objective_continuous == pytest.approx(
        res.stats["objective_continuous_exact"], rel=1e-9
    )
    best = [h["best_objective"] for h in res.stats["history"] if h["best_objective"] is not None]
    assert best == sorted(best) and best[-1] == res.stats["objective_continuous_exact"]


# One case in the fast tier: each is a whole SCA run on the OCP (seconds).
@pytest.mark.parametrize(
    ("seed", "objective", "model"),
    [
        pytest.param(1, "pf", "second", marks=pytest.mark.slow),
        pytest.param(1, "pf", "first", marks=pytest.mark.slow),
        pytest.param(0, "sum", "second", marks=pytest.mark.slow),
        (0, "sum", "first"),
    ],
)
@pytest.mark.slow
def test_ocp_accepted_iterates_are_monotone(seed: int, objective: str, model: str) -> None:
    """The OCP formulation on the continuous metric: a point outside the limits has no
    exact J, so once an accepted point keeps them every later one does, and its J never
    falls; the answer is the last of them."""
    res = trajopt.solve(_net(seed), "sca", objective, T, formulation="ocp", h=4.0, model=model)
    assert res.ok, res.message
    js = _exact_series(res)
    assert _non_decreasing(js), js
    kept = [j for j in js if j is not None]
    assert len(kept) > 2 and kept[-1] == res.stats["objective_continuous_exact"]
    assert any(h["rejected_by"] == "exact" for h in res.stats["history"])


@pytest.mark.slow
def test_ocp_accepted_iterates_are_monotone_on_the_paper_scenario() -> None:
    res = trajopt.solve(trajopt.make_scenario(seed=0), "sca", "pf", 240.0, formulation="ocp")
    assert res.ok, res.message
    assert _non_decreasing(_exact_series(res))
    assert res.stats["gain_over_start"] >= 0.0


def test_ocp_turn_rows_jacobian() -> None:
    from trajopt.formulations.sca_ocp import turn_rows
    from trajopt.motion.vehicles import Limits

    lim = Limits(v_max=17.7, a_max=2.0, omega_max=math.radians(30.0))
    rng = np.random.default_rng(3)
    v, u = rng.uniform(-0.6, 0.6, size=(5, 2)), rng.uniform(-0.8, 0.8, size=(5, 2))
    rows, jac = turn_rows(v, u, 2.0, lim, 1.0)
    assert rows.shape == (4, 2) and jac.shape == (4, 2, 6)
    eps = 1e-6
    for k, c in [(0, 0), (1, 3), (3, 5)]:
        vp, up, vm, um = v.copy(), u.copy(), v.copy(), u.copy()
        arr_p, arr_m, row, col = (vp, vm, k, c) if c < 2 else (up, um, k + (c >= 4), c % 2)
        arr_p[row, col] += eps
        arr_m[row, col] -= eps
        fd = (turn_rows(vp, up, 2.0, lim, 1.0)[0] - turn_rows(vm, um, 2.0, lim, 1.0)[0]) / (2 * eps)
        np.testing.assert_allclose(fd[k], jac[k, :, c], rtol=1e-5, atol=1e-7)


def test_ocp_subproblem_is_dpp_and_built_once() -> None:
    from trajopt.formulations import sca_ocp

    n = 40  # T / h
    _ocp(1, max_iter=2)
    sub = sca_ocp.ocp_subproblem(n, "second")
    assert sub.problem.is_dpp() and "CLARABEL" in sub.compiled
    chain = sub.problem._cache.param_prog
    builds = sca_ocp.BUILD_COUNT[(n, "second")]
    _ocp(1, max_iter=2)
    assert sca_ocp.BUILD_COUNT[(n, "second")] == builds == 1
    assert sub.problem._cache.param_prog is chain


@pytest.mark.slow
@pytest.mark.parametrize("model", ["second", "first"])
def test_ocp_formulation_matches_the_ocp_method(model: str) -> None:
    """Same programme (double integrator, trapezoidal, h = 4 s), same start: SCA's gain
    over the start is within a fifth of the OCP method's (IPOPT)."""
    res = _ocp(0, model=model)
    ocp = trajopt.solve(_net(0), "ocp", "pf", T, transcription="trapezoidal", h=4.0)
    assert res.ok and ocp.ok
    assert res.stats["gain_over_start"] >= 0.8 * ocp.stats["gain_over_start"]


@pytest.mark.slow
def test_convergence_series_and_figure(tmp_path) -> None:
    import trajopt.compare.comparison as cmp

    comp = cmp.compare(_net(0), T=T, objective="pf", methods=["ipopt-warm", "sca"])
    sca = cmp.convergence(comp.results["sca"])
    ipopt = cmp.convergence(comp.results["ipopt-warm"])
    assert sca["per"] == "subproblem" and ipopt["per"] == "stage"
    assert len(sca["iteration"]) == comp.results["sca"].iterations
    for c in (sca, ipopt):
        assert np.all(np.diff(c["objective"]) >= 0) and np.all(np.diff(c["time_s"]) >= 0)
    assert sca["objective"][-1] == pytest.approx(comp.results["sca"].objective, rel=1e-12)
    assert cmp.convergence(comp.results["dp"]) is None
    fig = cmp.convergence_figure(comp)
    assert len(fig.axes) == 2 and len(fig.axes[0].get_lines()) >= 2
    assert cmp.plot_convergence(comp, tmp_path).name == "convergence.png"
