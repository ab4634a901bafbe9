"""The waypoint NLP's energy budget as a form fixed per solve: the energy with ``k |v|^2``
added and its negative replaced by the tangent at the solve's start velocities. The row is
never below the energy as flown (a sum of ``P(V) delta`` typed in the tests), equal to it at
its start but for the guard of its square roots, the lifts make each segment's term convex
around its start, and the pipeline keeps the budget as flown and never ends below its start.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from problems import rotary_power
from tolerances import TOL

import trajopt
from trajopt.formulations.waypoints import transcription
from trajopt.motion.energy import ROTARY_WING
from trajopt.status import Status

T = 240.0
BUDGET = trajopt.EnergyBudget(36_000.0)


def _energy_flown(wp: np.ndarray, dt: float) -> float:
    """``sum_i P(|r_{i+1} - r_i| / delta) delta`` [J], from the tests' own power law."""
    return float(np.sum(rotary_power(np.hypot(*np.diff(wp, axis=0).T) / dt)) * dt)


def _row(sc: trajopt.Scenario, n: int):
    """The budget's row [J] as a function of (waypoints, start waypoints)."""
    tr = transcription(sc, n, "pf", constraints=(BUDGET,), per_solve=True)
    assert len(tr.per_solve_fills) == 2  # the tangent's velocities, the lifts
    g = ca.Function("energy", [tr.nlp["x"], tr.nlp["p"]], [tr.nlp["g"][tr.n_g - 1]])
    scale = tr.side.scales[0]
    return lambda wp, at: float(g(tr.pack(wp), tr.params(2.0, 0.005, at=at))) * scale


def test_the_energy_majoriser_bounds_the_energy_and_is_tight_at_its_start():
    sc = trajopt.make_scenario(0)
    n = 30
    row = _row(sc, n)
    dt = T / n
    dp = np.asarray(trajopt.solve(sc, "dp", T=T).waypoints, dtype=float)
    assert (np.hypot(*np.diff(dp, axis=0).T) == 0).sum() >= 3  # hovers among the starts
    rng = np.random.default_rng(3)
    starts = [dp]
    for _ in range(3):  # random starts, some of their segments hovers
        wp = dp + rng.normal(0.0, 25.0, dp.shape)
        hover = np.flatnonzero(rng.uniform(size=n) < 0.3)
        wp[hover + 1] = wp[hover]
        wp[0], wp[-1] = dp[0], dp[-1]
        starts.append(wp)
    for at in starts:
        exact = _energy_flown(at, dt)
        assert 0.0 <= row(at, at) - exact <= TOL["energy_guard_abs_j"]
        for _ in range(40):  # anywhere else, never below the energy as flown
            wp = at + rng.normal(0.0, rng.choice([2.0, 20.0, 60.0]), at.shape)
            hover = np.flatnonzero(rng.uniform(size=n) < 0.2)
            wp[hover + 1] = wp[hover]
            wp[0], wp[-1] = at[0], at[-1]
            assert row(wp, at) >= _energy_flown(wp, dt) * (1 - TOL["budget_rel"])


def test_the_lifts_make_each_segments_term_convex_around_its_start():
    """The Hessian of ``P(|v|) + k |v|^2`` in the velocity, by differences of the tests'
    power law, at start velocities from the hover to beyond the speed of least power."""
    rng = np.random.default_rng(4)
    h = 1e-3
    for speed in (0.0, 0.5, 2.0, 4.0, 6.0, 8.0, 9.5, 12.0, 17.7):
        k = float(ROTARY_WING.lift(np.array([speed]))[0])
        theta = rng.uniform(0, 2 * np.pi)
        v0 = speed * np.array([np.cos(theta), np.sin(theta)])

        def f(v, k=k):
            return rotary_power(np.hypot(*v)) + k * (v @ v)

        hess = np.empty((2, 2))
        for i in range(2):
            for j in range(2):
                ei, ej = np.eye(2)[i] * h, np.eye(2)[j] * h
                hess[i, j] = (
                    f(v0 + ei + ej) - f(v0 + ei - ej) - f(v0 - ei + ej) + f(v0 - ei - ej)
                ) / (4 * h * h)
        assert np.linalg.eigvalsh(hess).min() >= -1e-3, (speed, k)
    assert ROTARY_WING.lift(np.array([17.7]))[0] == 0.0  # cruising: the exact energy


def test_a_run_keeps_its_budget_as_flown_and_never_ends_below_its_start():
    sc = trajopt.make_scenario(0)
    problem = trajopt.Problem(sc, T, "pf", [BUDGET])
    res = trajopt.solve(problem, "ipopt")
    assert res.ok and res.stats["start"] == "dp", res.message
    flown = _energy_flown(np.asarray(res.waypoints, dtype=float), problem.dt)
    assert flown <= BUDGET.joules * (1 + TOL["budget_rel"]) and res.constraints_ok
    assert res.status is not Status.BELOW_REFERENCE
    assert res.objective >= res.stats["dp_value"] - TOL["objective_rel"] * abs(res.objective)
    major = transcription(sc, problem.n_steps, "pf", constraints=(BUDGET,), per_solve=True)
    assert res.stats["n_g"] == major.n_g and res.stats["n_stages"] == 4  # one re-pick
