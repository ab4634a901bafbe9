"""The NLP surrogate of the paper's other physics (issue 6): mixture LoS/NLoS, crossed dipoles.

Oracles: the docs/model.md formulas typed here in NumPy (P.1410 product, MPLM linear-domain
mixture, dipole pattern) on top of the library's NumPy channel, never the CasADi code;
the exact channel (``trajopt.model.channel``, with the floor of P.1410) and the reference
vectors of ``tests/data/values.json``; central finite differences with a
self-calibrated error estimate; a-priori bounds on the soft LoS probability's error.
"""

from __future__ import annotations

import itertools
import math

import casadi as ca
import numpy as np
import pytest
from finite_differences import EPS, assert_matches_fd
from problems import random_scenario, reference_values
from scipy.special import expit
from tolerances import TOL

import trajopt
from trajopt.formulations.soft_links import (
    backhaul_log_power,
    dipole_gain_sx,
    soft_uav_path_loss_db,
    uav_log_power,
)
from trajopt.formulations.surrogates import CVAR_ALPHA, stage_functions
from trajopt.model.antenna import ANTENNAS, crossed_dipole_gain
from trajopt.model.backhaul import AF_FORMS, SHARE_RULES
from trajopt.model.channel import channel_for, mplm, p1410_los_probability, rma_av, uma_av
from trajopt.model.links import (
    BACKHAUL_LINKS,
    LOS_DB_PER_NEPER,
    UAV_LINKS,
    los_steps,
    soft_los_probability,
)
from trajopt.problem.objectives import OBJECTIVES
from trajopt.status import Status

C_LIGHT = 299_792_458.0

#: The physics variants the NLP surrogate gained (scenario overrides).
VARIANTS = {
    "mixture": {"uav_link": "mixture"},
    "dipole": {"antenna": "dipole"},
    "mixture+dipole": {"uav_link": "mixture", "antenna": "dipole"},
}


#: The second network of each variant (more MBSs and UEs) in the slow tier only.
SEEDS = [0, pytest.param(1, marks=pytest.mark.slow)]


# --------------------------------------------------------------------------- NumPy oracle
def _tau_exact(r_m: np.ndarray, sc: trajopt.Scenario) -> np.ndarray:
    """P.1410 ``tau_L`` typed from docs/model.md, one distance at a time (no vectorised tricks)."""
    out = []
    for r in np.ravel(r_m):
        m = math.floor(r / 1000.0 * math.sqrt(sc.los_alpha * sc.los_beta) - 1.0)
        t = 1.0
        for n in range(m + 1):
            h = sc.h_uav - (n + 0.5) * (sc.h_uav - sc.h_ue) / (m + 1)
            t *= 1.0 - math.exp(-(h * h) / (2.0 * sc.los_gamma**2))
        out.append(t)
    return np.reshape(out, np.shape(r_m))


def _oracle_steps(sc: trajopt.Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Radii ``r_j = (j + 1) / sqrt(alpha beta)`` [m] and ``tau_L`` on ``[r_j, r_{j+1})``."""
    rate = math.sqrt(sc.los_alpha * sc.los_beta)
    # As many jumps as the library blends (the reachable ones, plus one: checked by
    # test_los_steps_are_p1410); their radii and levels are computed here.
    j = np.arange(los_steps(sc).radii.size)
    radii = (j + 1) / rate * 1000.0
    return radii, _tau_exact((j + 1.5) / rate * 1000.0, sc)


def _tau_soft(r_m: np.ndarray, sc: trajopt.Scenario, beta: float) -> np.ndarray:
    """The documented blend ``1 + sum_j Delta_j sigma(beta kappa (r^2 - r_j^2) / (2 r_j^2))``."""
    radii, levels = _oracle_steps(sc)
    jumps = np.diff(np.concatenate([[1.0], levels]))
    kappa = 10.0 * sc.alpha_los / math.log(10.0)
    r2 = np.asarray(r_m, float)[..., None] ** 2
    z = beta * kappa * (r2 - radii**2) / (2.0 * radii**2)
    return 1.0 + (jumps * expit(z)).sum(axis=-1)


def _soft_uav_power(sc: trajopt.Scenario, pos_m: np.ndarray, beta: float) -> np.ndarray:
    """``S_uav (P, K)`` [mW] with the soft ``tau_L``, MPLM in the linear domain, dipole gain."""
    diff = sc.ue[None, :, :] - pos_m[:, None, :]
    r = np.linalg.norm(diff, axis=2)
    d = np.sqrt(r**2 + (sc.h_uav - sc.h_ue) ** 2)
    if sc.uav_link == "mixture":
        tau = _tau_soft(r, sc, beta)
        g = tau * d ** (-sc.alpha_los) + (1 - tau) * d ** (-sc.alpha_nlos)
        loss = 20 * np.log10(4 * np.pi * sc.carrier_mhz * 1e6 / C_LIGHT) - 10 * np.log10(g)
    else:
        loss = trajopt.model.channel.UAV_LINKS[sc.uav_link](r, sc.h_uav, sc.h_ue, sc)
    gain = 0.0
    if sc.antenna == "dipole":
        u = np.concatenate([diff, np.full((*r.shape, 1), sc.h_ue - sc.h_uav)], axis=2)
        gain = 10 * np.log10(_dipole_oracle(u))
    return 10 ** ((sc.p_uav_dbm - loss + gain) / 10)


def _dipole_oracle(u: np.ndarray) -> np.ndarray:
    """docs/model.md's crossed-dipole gain, with ``F`` of the angle from each axis."""
    n = np.linalg.norm(u, axis=-1)

    def f(c):
        s = np.sqrt(np.maximum(1 - c * c, 0.0))
        return np.where(s > 1e-12, np.cos(np.pi / 2 * c) / np.where(s > 1e-12, s, 1.0), 0.0)

    return 1.64 * (f(u[..., 2] / n) ** 2 + f(u[..., 1] / n) ** 2) / 2


def reference_surrogate(sc, objective, pos_m, beta, t=None, tau=0.01):
    """``C~`` at positions ``(P, 2)`` [m] from the soft powers (module docstring of nlp.py)."""
    ch = channel_for(sc)
    s_uav = _soft_uav_power(sc, np.atleast_2d(pos_m), beta)
    z = beta * (10 * np.log10(s_uav) - 10 * np.log10(ch.s_best_mbs))
    w, wc = expit(z), expit(-z)
    rho_u = np.log2(1 + s_uav / ch.s_all_mbs)
    rho_m = np.log2(1 + ch.s_best_mbs / (ch.s_other_mbs + s_uav))
    cells = [np.flatnonzero(ch.best_mbs == m) for m in range(sc.n_mbs)]
    cells = [c for c in cells if c.size]
    n_u = w.sum(axis=1)
    n_of = np.empty_like(w)
    n_m = []
    for c in cells:
        n_m.append(wc[:, c].sum(axis=1))
        n_of[:, c] = n_m[-1][:, None]
    if objective == "pf":
        mixed = (w * np.log10(rho_u) + wc * np.log10(rho_m)).sum(axis=1)
        return mixed - sum(n * np.log10(n) for n in [n_u, *n_m])
    soft = w * rho_u / (1 + n_u[:, None] - w) + wc * rho_m / (1 + n_of - wc)
    if objective == "sum":
        return soft.sum(axis=1)
    t = np.asarray(t, float).reshape(-1, 1)
    hinge = tau * np.logaddexp(0.0, (t - soft) / tau)
    return t[:, 0] - hinge.sum(axis=1) / (CVAR_ALPHA * sc.n_ue)


def _stage(sc, objective, r_m, beta, t=None, tau=0.01):
    """CasADi (value, grad, hess) at one position [m]; grad/hess in km units."""
    fns = stage_functions(sc, objective)
    tt = np.zeros(0) if t is None else np.atleast_1d(t)
    c, g, h = fns.hessian(np.asarray(r_m) / 1000.0, tt, beta, tau, 1.0, np.zeros(fns.n_weights))
    return float(c), np.asarray(g).ravel(), np.asarray(h)


def _positions(sc, n, seed):
    rng = np.random.default_rng(seed)
    lo, hi = sc.flight_square
    return rng.uniform(lo, hi, size=(n, 2))


@pytest.fixture(scope="module")
def paper():
    return trajopt.make_scenario(0)


@pytest.fixture(scope="module")
def small():
    return random_scenario(11, n_mbs=3, n_ue=15)


# --------------------------------------------------------------------------- P.1410 steps
def test_los_steps_are_p1410(paper):
    sc = paper.replace(uav_link="mixture")
    steps = los_steps(sc)
    radii, levels = _oracle_steps(sc)
    n = steps.radii.size
    np.testing.assert_allclose(steps.radii, radii[:n], rtol=TOL["closed_form_rel"])
    np.testing.assert_allclose(steps.levels, levels[:n], rtol=TOL["closed_form_rel"])
    # The reference tau_L vectors (values.json), at distances off the jumps.
    ref = reference_values()["los_probability"]
    np.testing.assert_allclose(
        _tau_exact(np.asarray(ref["horizontal_m"]), sc), ref["tau_L"], rtol=TOL["reference_rel"]
    )
    assert np.all(steps.jumps <= 0.0)  # tau_L never increases with r
    # Every distance the UAV can reach from the flight square is covered.
    lo, hi = sc.flight_square
    corners = np.array([[lo, lo], [lo, hi], [hi, lo], [hi, hi]])
    reach = np.linalg.norm(sc.ue[:, None] - corners[None], axis=2).max()
    assert steps.radii[-1] > reach


def test_soft_los_converges_to_the_step_within_the_bound(paper):
    """``|tau~ - tau| <= sum_j |Delta_j| sigma(-|z_j|)`` (each sigmoid vs its step)."""
    sc = paper.replace(uav_link="mixture")
    r = np.random.default_rng(0).uniform(0.0, 1700.0, 4000)
    tau = _tau_exact(r, sc)
    np.testing.assert_allclose(tau, p1410_los_probability(r, 120, 2, 0.1, 100, 10), rtol=1e-15)
    radii, levels = los_steps(sc).radii, los_steps(sc).levels
    jumps = np.diff(np.concatenate([[1.0], levels]))
    kappa = LOS_DB_PER_NEPER * sc.alpha_los
    errs = []
    for beta in (0.5, 2.0, 8.0, 32.0, 128.0):
        soft = soft_los_probability(sc, r**2, beta)
        np.testing.assert_allclose(soft, _tau_soft(r, sc, beta), rtol=TOL["closed_form_rel"])
        z = beta * kappa * (r[:, None] ** 2 - radii**2) / (2 * radii**2)
        bound = (np.abs(jumps) * expit(-np.abs(z))).sum(axis=1)
        err = np.abs(soft - tau)
        assert np.all(err <= bound + 4 * EPS)
        assert np.all((soft >= 0) & (soft <= 1))
        order = np.argsort(r)
        assert np.all(np.diff(soft[order]) <= 4 * EPS)  # non-increasing in r, like tau_L
        errs.append(np.median(err))
    assert all(b < a for a, b in itertools.pairwise(errs)), errs


def test_soft_path_loss_is_mplm_away_from_the_jumps():
    """Sharp beta: the soft MPLM equals the reference vectors (none lies near a jump)."""
    ref = reference_values()["path_loss"]
    sc = trajopt.make_scenario(0).replace(uav_link="mixture")
    h = np.asarray(ref["horizontal_m"])
    got = soft_uav_path_loss_db(sc, h, 1e3)
    np.testing.assert_allclose(got, ref["mplm_uav_to_ue"], rtol=TOL["reference_rel"])
    np.testing.assert_allclose(got, mplm(h, sc.h_uav, sc.h_ue, sc), rtol=TOL["closed_form_rel"])


def test_soft_uav_power_error_within_the_derived_bound(paper):
    """``|ln S~ - ln S| <= |tau~ - tau| (d^-aL - d^-aN) / min(g~, g)`` (mean value theorem)."""
    sc = paper.replace(uav_link="mixture")
    pos = _positions(sc, 30, 7)
    r = np.linalg.norm(sc.ue[None] - pos[:, None], axis=2)
    d = np.sqrt(r**2 + (sc.h_uav - sc.h_ue) ** 2)
    exact = np.log(channel_for(sc).uav_power(pos))
    r_sym = ca.SX.sym("r", 2)
    b_sym = ca.SX.sym("b")
    fun = ca.Function("lnS", [r_sym, b_sym], [uav_log_power(sc, r_sym, b_sym)])
    tau = _tau_exact(r, sc)
    for beta in (0.5, 4.0, 32.0):
        soft = np.stack([np.asarray(fun(p / 1000.0, beta)).ravel() for p in pos])
        tau_s = _tau_soft(r, sc, beta)
        lin = d ** (-sc.alpha_los) - d ** (-sc.alpha_nlos)
        g_min = np.minimum(tau, tau_s) * lin + d ** (-sc.alpha_nlos)
        bound = np.abs(tau_s - tau) * lin / g_min
        assert np.all(np.abs(soft - exact) <= bound + 1e-12 * np.abs(exact))


# --------------------------------------------------------------------------- dipole
def test_dipole_gain_sx_equals_numpy_at_random_directions():
    rng = np.random.default_rng(3)
    u = rng.normal(size=(2000, 3))
    u = u[np.abs(u[:, 2]) > 1e-3]  # dz != 0 (UAV above the UEs: dz < 0 always)
    u *= rng.uniform(1.0, 2000.0, size=(u.shape[0], 1))
    x, y, z = ca.SX.sym("x"), ca.SX.sym("y"), ca.SX.sym("z")
    fun = ca.Function("g", [x, y, z], [dipole_gain_sx(x, y, z)]).map(u.shape[0])
    got = np.asarray(fun(u[:, 0], u[:, 1], u[:, 2])).ravel()
    np.testing.assert_allclose(got, crossed_dipole_gain(u), rtol=TOL["dipole_sx_rel"])
    np.testing.assert_allclose(got, _dipole_oracle(u), rtol=TOL["dipole_sx_rel"])
    # docs/model.md's reference directions (straight down is the z dipole's axis: F = 0).
    ref = reference_values()["dipole_gain_dBi"]
    cases = {"down": (0.0, 0.0, -1.0), "+x": (1.0, 0.0, 0.0), "+y": (0.0, 1.0, 0.0)}
    one = ca.Function("g1", [x, y, z], [dipole_gain_sx(x, y, z)])
    for name, v in cases.items():
        if v[2] == 0.0:
            continue  # horizontal: dz = 0 is outside the UAV -> UE geometry
        got1 = 10 * math.log10(float(one(*v)))
        assert got1 == pytest.approx(ref[name], rel=TOL["reference_rel"])
    for elev, az, name in ((-45.0, 0.0, "elev-45_az0"), (-45.0, 90.0, "elev-45_az90")):
        e, a = math.radians(elev), math.radians(az)
        v = (math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e))
        assert 10 * math.log10(float(one(*v))) == pytest.approx(ref[name], rel=TOL["reference_rel"])


def test_dipole_gain_is_smooth_on_the_axis():
    """Straight down: finite derivatives equal to those of the series, by finite differences."""
    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    dz = -118.0
    g = dipole_gain_sx(x, y, dz)
    hess, grad = ca.hessian(g, ca.vertcat(x, y))
    fun = ca.Function("g", [x, y], [g, grad, hess])
    _, g0, h0 = (np.asarray(v) for v in fun(0.0, 0.0))
    assert np.all(np.isfinite(h0)) and np.all(np.abs(g0) <= 1e-15)

    def value(p):
        return float(fun(p[0], p[1])[0])

    def gradient(p):
        return np.asarray(fun(p[0], p[1])[1]).ravel()

    # Steps of 1 m leave the series branch (eps ~ 4e-5 > 1e-8): both branches agree.
    assert_matches_fd(gradient(np.zeros(2))[None, :], value, np.zeros(2), 1.0, 1.0)
    assert_matches_fd(h0, gradient, np.zeros(2), 1.0, np.abs(h0).max())


# --------------------------------------------------------------------------- surrogate values
@pytest.mark.parametrize("variant", list(VARIANTS))
@pytest.mark.parametrize("objective", ["pf", "sum", "p5"])
@pytest.mark.parametrize("beta", [0.3, 2.0, 25.0])
def test_surrogate_matches_independent_numpy(paper, variant, objective, beta):
    sc = paper.replace(**VARIANTS[variant])
    pos = _positions(sc, 5, 1)
    t = np.full(5, 0.02)
    want = reference_surrogate(sc, objective, pos, beta, t, tau=0.004)
    got = [_stage(sc, objective, p, beta, ti, 0.004)[0] for p, ti in zip(pos, t, strict=True)]
    np.testing.assert_allclose(got, want, rtol=TOL["nlp_surrogate_rel"])


def _margins(sc, pos):
    """Association margin [dB] and relative distance to the nearest LoS jump, per position."""
    ch = channel_for(sc)
    assoc = np.abs(10 * np.log10(ch.uav_power(pos)) - 10 * np.log10(ch.s_best_mbs)).min(axis=1)
    if sc.uav_link != "mixture":
        return assoc, np.full(len(pos), np.inf)
    r2 = ((sc.ue[None] - pos[:, None]) ** 2).sum(axis=2)[..., None]
    radii = los_steps(sc).radii
    return assoc, (np.abs(r2 - radii**2) / (2 * radii**2)).min(axis=(1, 2))


@pytest.mark.parametrize("variant", list(VARIANTS))
@pytest.mark.parametrize("objective", ["pf", "sum"])
def test_surrogate_is_exact_for_sharp_beta_away_from_ties_and_jumps(paper, variant, objective):
    """``beta |Delta_k| >= 40`` and ``beta kappa |r^2 - r_j^2| / 2 r_j^2 >= 40`` for every UE
    and jump: every sigmoid is 0/1 to 4e-18, so C~ is the exact objective (floor and all)."""
    sc = paper.replace(**VARIANTS[variant])
    pos = _positions(sc, 80, 4)
    beta = 4000.0
    assoc, jump = _margins(sc, pos)
    kappa = LOS_DB_PER_NEPER * sc.alpha_los
    keep = (beta * assoc >= 40) & (beta * kappa * jump >= 40)
    assert keep.sum() >= 20
    pos = pos[keep]
    exact = trajopt.OBJECTIVES[objective](channel_for(sc).rates(pos))
    sur = np.array([_stage(sc, objective, p, beta)[0] for p in pos])
    np.testing.assert_allclose(sur, exact, rtol=TOL["nlp_surrogate_rel"])


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_surrogate_error_shrinks_as_beta_grows(paper, variant):
    """The measured median ``|C~ - C|`` (pf) falls with beta, to rounding at sharp beta."""
    sc = paper.replace(**VARIANTS[variant])
    pos = _positions(sc, 60, 5)
    exact = trajopt.OBJECTIVES["pf"](channel_for(sc).rates(pos))
    med = []
    for beta in (0.5, 2.0, 8.0, 32.0, 128.0, 2048.0):
        sur = np.array([_stage(sc, "pf", p, beta)[0] for p in pos])
        med.append(np.median(np.abs(sur - exact)))
    assert all(b <= a for a, b in itertools.pairwise(med)), med
    assert med[0] > 1e3 * med[-1], med
    assert med[-1] <= TOL["nlp_surrogate_rel"] * np.abs(exact).max(), med


def test_every_scenario_option_has_a_surrogate():
    """The NLP refuses no physics the scenario accepts (its registries cover every name)."""
    from trajopt.formulations import soft_links
    from trajopt.formulations import surrogates as nlp

    assert all(m.smooth for m in UAV_LINKS.values())
    assert all(a.isotropic or a.smooth_gain is not None for a in ANTENNAS.values())
    assert all(m.log_affine is not None for m in BACKHAUL_LINKS.values())
    assert AF_FORMS and SHARE_RULES  # the scenario takes exactly the registered names
    assert set(soft_links.LINK_BUILDERS) == {False, True}
    # every per-step objective has its smooth form (maxmin, of the capacities, is the MIP's)
    assert set(nlp.SURROGATES) == {n for n, o in OBJECTIVES.items() if o.additive}


# --------------------------------------------------------------------------- derivatives
@pytest.mark.parametrize("variant", list(VARIANTS))
@pytest.mark.parametrize("objective", ["pf", "sum", "p5"])
@pytest.mark.parametrize("beta", [0.5, 4.0])
def test_gradient_and_hessian_match_finite_differences(small, variant, objective, beta):
    sc = small.replace(**VARIANTS[variant])
    tau = 0.01 / beta
    rng = np.random.default_rng(2)
    pos = _positions(sc, 3, 2)
    if sc.uav_link == "mixture":  # and one position 0.5 m outside a LoS jump of some UE
        r_j = los_steps(sc).radii[1]
        ang = rng.uniform(0, 2 * np.pi)
        near = sc.ue[0] + (r_j + 0.5) * np.array([np.cos(ang), np.sin(ang)])
        pos = np.vstack([pos, np.clip(near, *sc.flight_square)])
    if sc.antenna == "dipole":  # and one 3 cm from straight above a UE
        pos = np.vstack([pos, sc.ue[1] + [0.03, 0.0]])
    for r in pos:
        t0 = np.array([0.05]) if objective == "p5" else np.zeros(0)
        z0 = np.concatenate([r / 1000.0, t0])

        def value(z):
            tt = z[2:] if objective == "p5" else None
            return reference_surrogate(sc, objective, z[None, :2] * 1000.0, beta, tt, tau)[0]

        def grad(z):
            return _stage(sc, objective, z[:2] * 1000.0, beta, z[2:] if z.size > 2 else None, tau)[
                1
            ]

        c, g, hess = _stage(sc, objective, r, beta, t0 if t0.size else None, tau)
        h = 1e-6 if np.min(np.abs(sc.ue - r).sum(axis=1)) < 1.0 else 1e-5  # km
        assert_matches_fd(g[None, :], value, z0, h, abs(c) + 1.0)
        assert_matches_fd(hess, grad, z0, h, np.abs(g).max() + 1.0)
        np.testing.assert_allclose(hess, hess.T, rtol=0, atol=1e-12 * np.abs(hess).max())


# --------------------------------------------------------------------------- pipeline
@pytest.mark.parametrize("variant", list(VARIANTS))
@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("objective", ["pf", "sum", "p5"])
@pytest.mark.one_fast
def test_warm_started_nlp_never_below_the_dp(variant, seed, objective):
    sc = random_scenario(200 + seed, n_mbs=2 + seed, n_ue=12 + 4 * seed, **VARIANTS[variant])
    T = 160.0
    dp = trajopt.solve(sc, "dp", objective, T)
    res = trajopt.solve(sc, "ipopt", objective, T, warm_start="dp")
    assert res.status is not Status.BELOW_REFERENCE, res.message
    assert res.waypoints is not None
    wp = res.waypoints
    np.testing.assert_allclose(wp[0], sc.start, atol=TOL["position_abs"])
    np.testing.assert_allclose(wp[-1], sc.destination, atol=TOL["position_abs"])
    lo, hi = sc.flight_square
    assert np.all(wp >= lo) and np.all(wp <= hi)
    assert np.all(
        np.linalg.norm(np.diff(wp, axis=0), axis=1) <= sc.v_max * sc.delta * (1 + TOL["speed_rel"])
    )
    exact = trajopt.evaluate(sc, wp, objective, T=T).objective
    assert res.objective == pytest.approx(exact, rel=TOL["objective_rel"])
    assert res.objective >= dp.objective - TOL["objective_rel"] * abs(dp.objective)


# --------------------------------------------------------------------------- backhaul
#: Backhaul-mode variants (scenario overrides): the AF forms, the share rules, the RMa link
#: with shadowing, and everything at once.
RELAY_VARIANTS = {
    "paper": {"backhaul": True},
    "af_exact": {"backhaul": True, "af": "exact"},
    "limited": {"backhaul": True, "relay_share": "backhaul_limited"},
    "rma+shadow+dipole+mixture": {
        "backhaul": True,
        "backhaul_model": "rma",
        "shadowing_seed": 3,
        "antenna": "dipole",
        "uav_link": "mixture",
    },
}


def reference_relay_surrogate(sc, objective, pos_m, beta, t=None, tau=0.01):
    """``C~`` in backhaul mode at positions ``(P, 2)`` [m] (module docstring of nlp.py),
    from the library's NumPy backhaul powers and the soft UAV -> UE powers above."""
    ch = channel_for(sc)
    pos_m = np.atleast_2d(pos_m)
    s_bh = ch.backhaul_power(pos_m)  # (P, M)
    x = beta * 10 * np.log10(s_bh)
    q = np.exp(x - x.max(axis=1, keepdims=True))
    q /= q.sum(axis=1, keepdims=True)
    m_all = np.arange(sc.n_mbs)
    inv_bh_m = np.stack(
        [s_bh[:, m_all != m].sum(axis=1) / s_bh[:, m] for m in m_all], axis=1
    )  # sum of the others / S_m (0 with one MBS)
    inv_bh = (q * inv_bh_m).sum(axis=1, keepdims=True)
    s_uav = _soft_uav_power(sc, pos_m, beta)
    acc = s_uav / ch.s_all_mbs
    direct = ch.s_best_mbs / (ch.s_other_mbs + s_uav)
    if sc.af == "paper":
        e2e = 2 / (inv_bh + 1 / acc)
    else:
        e2e = 1 / (inv_bh + 1 / acc + inv_bh / acc)
    v = expit(beta * 10 * (np.log10(e2e) - np.log10(direct)))
    n_rel = v.sum(axis=1)
    d = np.stack([(1 - v)[:, ch.best_mbs == m].sum(axis=1) for m in m_all], axis=1)  # (P, M)
    n_star = (q * (d + 1)).sum(axis=1)
    div_rel = 1 + n_rel[:, None] - v
    if sc.relay_share == "backhaul_limited":
        div_rel = div_rel * n_star[:, None]
    div_dir = 1 + d[:, ch.best_mbs] + q[:, ch.best_mbs] - (1 - v)
    rho_e, rho_d = np.log2(1 + e2e), np.log2(1 + direct)
    if objective == "pf":
        mixed = (v * np.log10(rho_e) + (1 - v) * np.log10(rho_d)).sum(axis=1)
        rel = n_rel * np.log10(n_rel)
        if sc.relay_share == "backhaul_limited":
            rel = rel + n_rel * np.log10(n_star)
        with np.errstate(divide="ignore", invalid="ignore"):
            cells = np.where(d > 0, d * (q * np.log10(d + 1) + (1 - q) * np.log10(d)), 0.0)
        return mixed - rel - cells.sum(axis=1)
    soft = v * rho_e / div_rel + (1 - v) * rho_d / div_dir
    if objective == "sum":
        return soft.sum(axis=1)
    t = np.asarray(t, float).reshape(-1, 1)
    hinge = tau * np.logaddexp(0.0, (t - soft) / tau)
    return t[:, 0] - hinge.sum(axis=1) / (CVAR_ALPHA * sc.n_ue)


@pytest.mark.parametrize("name, fn", [("uma", uma_av), ("rma", rma_av)])
def test_backhaul_links_are_log_affine(paper, name, fn):
    sc = paper.replace(backhaul=True, backhaul_model=name)
    c0, c1 = BACKHAUL_LINKS[name].log_affine(sc)
    h = np.array([0.0, 1.0, 37.5, 100.0, 999.0, 1500.0])
    d2 = h**2 + (sc.h_uav - sc.h_mbs) ** 2
    np.testing.assert_allclose(
        c0 + c1 * np.log(d2), fn(h, sc.h_mbs, sc.h_uav, sc), rtol=TOL["closed_form_rel"]
    )


@pytest.mark.parametrize("variant", list(RELAY_VARIANTS))
def test_backhaul_log_power_is_the_channel(paper, variant):
    sc = paper.replace(**RELAY_VARIANTS[variant])
    r = ca.SX.sym("r", 2)
    fun = ca.Function("lnS", [r], [backhaul_log_power(sc, r)])
    pos = np.vstack([_positions(sc, 20, 8), sc.mbs[:1]])  # and straight above an MBS
    got = np.stack([np.asarray(fun(p / 1000.0)).ravel() for p in pos])
    want = np.log(channel_for(sc).backhaul_power(pos))
    np.testing.assert_allclose(got, want, rtol=TOL["nlp_surrogate_rel"])


@pytest.mark.parametrize("variant", list(RELAY_VARIANTS))
@pytest.mark.parametrize("objective", ["pf", "sum", "p5"])
@pytest.mark.parametrize("beta", [0.3, 2.0, 25.0])
def test_relay_surrogate_matches_independent_numpy(paper, variant, objective, beta):
    sc = paper.replace(**RELAY_VARIANTS[variant])
    pos = _positions(sc, 5, 1)
    t = np.full(5, 0.02)
    want = reference_relay_surrogate(sc, objective, pos, beta, t, tau=0.004)
    got = [_stage(sc, objective, p, beta, ti, 0.004)[0] for p, ti in zip(pos, t, strict=True)]
    np.testing.assert_allclose(got, want, rtol=TOL["nlp_surrogate_rel"])


def _relay_margins(sc, pos):
    """Per position: the dB margin of m*, of every relay decision, and the LoS jump margin."""
    ch = channel_for(sc)
    bh = np.sort(10 * np.log10(ch.backhaul_power(pos)), axis=1)
    m_star = bh[:, -1] - bh[:, -2] if sc.n_mbs > 1 else np.full(len(pos), np.inf)
    st = ch.relay_state(pos)
    relay = np.abs(10 * np.log10(st.gamma_e2e) - 10 * np.log10(st.direct)).min(axis=1)
    return m_star, relay, _margins(sc, pos)[1]


@pytest.mark.parametrize("variant", list(RELAY_VARIANTS))
@pytest.mark.parametrize("objective", ["pf", "sum"])
def test_relay_surrogate_is_exact_for_sharp_beta_away_from_ties(paper, variant, objective):
    """Every sigmoid / softmax argument beyond 40: C~ is the exact backhaul-mode objective."""
    sc = paper.replace(**RELAY_VARIANTS[variant])
    pos = _positions(sc, 80, 4)
    beta = 4000.0
    m_star, relay, jump = _relay_margins(sc, pos)
    kappa = LOS_DB_PER_NEPER * sc.alpha_los
    keep = (beta * m_star >= 40) & (beta * relay >= 40) & (beta * kappa * jump >= 40)
    assert keep.sum() >= 20
    pos = pos[keep]
    exact = trajopt.OBJECTIVES[objective](channel_for(sc).rates(pos))
    sur = np.array([_stage(sc, objective, p, beta)[0] for p in pos])
    np.testing.assert_allclose(sur, exact, rtol=TOL["nlp_surrogate_rel"])


@pytest.mark.parametrize("variant", list(RELAY_VARIANTS))
def test_relay_surrogate_error_shrinks_as_beta_grows(paper, variant):
    sc = paper.replace(**RELAY_VARIANTS[variant])
    pos = _positions(sc, 60, 5)
    exact = trajopt.OBJECTIVES["pf"](channel_for(sc).rates(pos))
    med = []
    for beta in (0.5, 2.0, 8.0, 32.0, 128.0, 4096.0):
        sur = np.array([_stage(sc, "pf", p, beta)[0] for p in pos])
        med.append(np.median(np.abs(sur - exact)))
    assert all(b <= a for a, b in itertools.pairwise(med)), med
    assert med[0] > 1e3 * med[-1], med
    assert med[-1] <= TOL["nlp_surrogate_rel"] * np.abs(exact).max(), med


@pytest.mark.parametrize("variant", list(RELAY_VARIANTS))
@pytest.mark.parametrize("objective", ["pf", "sum", "p5"])
@pytest.mark.parametrize("beta", [0.5, 4.0])
def test_relay_gradient_and_hessian_match_finite_differences(small, variant, objective, beta):
    sc = small.replace(**RELAY_VARIANTS[variant])
    tau = 0.01 / beta
    for r in _positions(sc, 3, 9):
        t0 = np.array([0.05]) if objective == "p5" else np.zeros(0)
        z0 = np.concatenate([r / 1000.0, t0])

        def value(z):
            tt = z[2:] if objective == "p5" else None
            return reference_relay_surrogate(sc, objective, z[None, :2] * 1000.0, beta, tt, tau)[0]

        def grad(z):
            return _stage(sc, objective, z[:2] * 1000.0, beta, z[2:] if z.size > 2 else None, tau)[
                1
            ]

        c, g, hess = _stage(sc, objective, r, beta, t0 if t0.size else None, tau)
        assert_matches_fd(g[None, :], value, z0, 1e-5, abs(c) + 1.0)
        assert_matches_fd(hess, grad, z0, 1e-5, np.abs(g).max() + 1.0)
        np.testing.assert_allclose(hess, hess.T, rtol=0, atol=1e-12 * np.abs(hess).max())


@pytest.mark.parametrize("variant", ["paper", "limited", "rma+shadow+dipole+mixture"])
@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("objective", ["pf", "sum", "p5"])
@pytest.mark.one_fast
def test_backhaul_nlp_never_below_the_dp(variant, seed, objective):
    sc = random_scenario(300 + seed, n_mbs=2 + seed, n_ue=12 + 4 * seed, **RELAY_VARIANTS[variant])
    T = 160.0
    dp = trajopt.solve(sc, "dp", objective, T)
    res = trajopt.solve(sc, "ipopt", objective, T, warm_start="dp")
    assert res.status is not Status.BELOW_REFERENCE, res.message
    wp = res.waypoints
    np.testing.assert_allclose(wp[[0, -1]], [sc.start, sc.destination], atol=TOL["position_abs"])
    step = np.linalg.norm(np.diff(wp, axis=0), axis=1)
    assert np.all(step <= sc.v_max * sc.delta * (1 + TOL["speed_rel"]))
    exact = trajopt.evaluate(sc, wp, objective, T=T).objective
    assert res.objective == pytest.approx(exact, rel=TOL["objective_rel"])
    assert res.objective >= dp.objective - TOL["objective_rel"] * abs(dp.objective)


# --------------------------------------------------------------------------- derivative paths
@pytest.mark.parametrize(
    "overrides",
    [
        {"uav_link": "mixture"},
        {"uav_link": "mixture", "backhaul": True},
        {"uav_link": "mixture", "backhaul": True, "relay_share": "backhaul_limited"},
        {"backhaul": True, "af": "exact"},
    ],
)
@pytest.mark.parametrize("objective", ["pf", "sum", "p5"])
def test_link_level_derivatives_equal_casadi_ad(small, overrides, objective):
    """The derivatives through the links' log powers (and pf's written-out ones on a
    radial law) equal CasADi's Hessian of the value, to rounding."""
    from trajopt.formulations import soft_links
    from trajopt.formulations import surrogates as sur

    sc = small.replace(**overrides)
    spec = sur.SURROGATES[objective]
    r, beta = ca.SX.sym("r", 2), ca.SX.sym("beta")
    t, tau, theta = ca.SX.sym("t", spec.n_aux), ca.SX.sym("tau"), ca.SX.sym("theta")
    a = ca.SX.sym("a", sc.n_ue if spec.weighted else 0)
    value = spec.build(soft_links.LINK_BUILDERS[sc.backhaul](sc, r, beta), t, tau, sc, theta, a)
    z = ca.vertcat(r, t)
    hess_ad, grad_ad = ca.hessian(value, z)
    ins = [r, t, beta, tau, theta, a]
    ad = ca.Function("ad", ins, [value, grad_ad, hess_ad])
    ours = sur.stage_functions(sc, objective).hessian
    rng = np.random.default_rng(4)
    for beta_v in (0.5, 4.0, 32.0):
        for pos in _positions(sc, 2, int(beta_v)):
            args = [pos / 1000.0, np.full(spec.n_aux, 0.04), beta_v, 0.01 / beta_v, 0.7,
                    rng.uniform(0, 1, int(a.numel()))]  # fmt: skip
            for got, want in zip(ours.call(args), ad.call(args), strict=True):
                want = np.asarray(want)
                np.testing.assert_allclose(
                    np.asarray(got), want, rtol=0, atol=1e-12 * (np.abs(want).max() + 1.0)
                )
