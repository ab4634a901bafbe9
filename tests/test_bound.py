"""trajopt.upper_bound: never below a feasible trajectory, whichever made it (random flights,
every method's answers, fine DPs), on networks drawn afresh; tighter as the cells shrink;
refusing what it does not cover."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from tolerances import TOL

import trajopt
from trajopt.model.channel import rate_matrix

#: Quick settings: the relaxed moves on 20 m cells, rewards refined down to 5 m boxes.
QUICK = {"cell": 20.0, "min_box": 5.0, "rounds": 4}


def random_flight(sc: trajopt.Scenario, n: int, dt: float, rng: np.random.Generator,
                  hover: float) -> np.ndarray:  # fmt: skip
    """``(n + 1, 2)`` positions ``dt`` apart from the start to the destination, each step at
    most ``v_max dt``, inside the flight square: a random walk that hovers with probability
    ``hover`` and otherwise heads for a random target, always able to arrive in time."""
    lo, hi = sc.flight_square
    reach = sc.v_max * dt * (1 - 1e-9)
    dest = np.asarray(sc.destination)
    pts = [np.asarray(sc.start, dtype=float)]
    target = rng.uniform(lo, hi, 2)
    for i in range(1, n):
        left = (n - i) * reach
        here = pts[-1]
        if rng.random() < 0.1:
            target = rng.uniform(lo, hi, 2)
        if rng.random() < hover:
            step = np.zeros(2)
        else:
            to = target - here
            step = to * min(1.0, reach / max(np.linalg.norm(to), 1e-12))
            step = step * rng.uniform(0.3, 1.0) + rng.normal(0, 0.2 * reach, 2)
            step *= min(1.0, reach / max(np.linalg.norm(step), 1e-12))
        nxt = np.clip(here + step, lo, hi)
        if np.linalg.norm(nxt - dest) > left:  # late: head for the destination
            to = dest - here
            nxt = here + to * min(1.0, reach / max(np.linalg.norm(to), 1e-12))
        pts.append(nxt)
    pts.append(dest.astype(float))
    return np.array(pts)


def continuous_value(sc: trajopt.Scenario, objective: str, samples: np.ndarray, n: int) -> float:
    """``J_cont`` of the samples every ``T / M`` (docs/model.md): ``(N / M) sum_j C(r(t_j))``."""
    c = trajopt.OBJECTIVES[objective](rate_matrix(sc, samples))
    return float(c.sum()) * n / samples.shape[0]


@pytest.fixture(scope="module", params=[1, 2, 3])
def network(request: pytest.FixtureRequest) -> trajopt.Scenario:
    return trajopt.make_scenario(request.param, n_ue=12)


@pytest.mark.parametrize("metric", ["discrete", "continuous"])
@pytest.mark.parametrize("objective", ["pf", "sum", "p5"])
@pytest.mark.one_fast
def test_never_below_a_random_flight(network, objective: str, metric: str) -> None:
    T = 240.0
    ub = trajopt.upper_bound(network, objective, T, metric, **QUICK)
    rng = np.random.default_rng(11)
    n = network.steps(T)
    best = -math.inf
    for trial in range(40):
        hover = (0.0, 0.5, 0.9)[trial % 3]
        if metric == "discrete":
            wp = random_flight(network, n, T / n, rng, hover)
            value = trajopt.evaluate(network, wp, objective, T=T).objective
        else:  # a flight with a corner every second: J_cont of its 1 s samples
            pts = random_flight(network, int(T), 1.0, rng, hover)
            value = continuous_value(network, objective, pts[:-1], n)
        best = max(best, value)
    assert ub.value >= best
    assert ub.reference is not None and ub.value >= ub.reference


@pytest.fixture(scope="module")
def answers(network) -> dict[str, trajopt.Result]:
    """Every method's answer on the network (pf, 240 s), DPs from 100 m down to 20 m."""
    out = {f"dp{h:g}": trajopt.solve(network, "dp", "pf", T=240.0, spacing=h)
           for h in (100.0, 50.0, 25.0, 20.0)}  # fmt: skip
    out["ipopt"] = trajopt.solve(network, "ipopt", "pf", T=240.0)
    out["sca"] = trajopt.solve(network, "sca", "pf", T=240.0)
    return out


@pytest.mark.parametrize("metric", ["discrete", "continuous"])
@pytest.mark.one_fast
def test_never_below_any_methods_answer(network, answers, metric: str) -> None:
    ub = trajopt.upper_bound(network, "pf", 240.0, metric, **QUICK)
    for name, res in answers.items():
        assert res.ok, name
        ev = res.evaluation
        value = ev.objective if metric == "discrete" else ev.objective_continuous
        assert ub.value >= value, name
    # The DPs nest (100 > 50 > 25 m): the bound sits above the finest, as it must.
    assert ub.value >= max(r.objective for r in answers.values()) or metric == "continuous"


@pytest.mark.one_fast
def test_a_given_reference_is_measured_on_the_metric(network, answers) -> None:
    res = answers["ipopt"]
    for metric, want in (("discrete", res.objective),
                         ("continuous", res.evaluation.objective_continuous)):  # fmt: skip
        ub = trajopt.upper_bound(network, "pf", 240.0, metric, reference=res, **QUICK)
        assert ub.reference == pytest.approx(want, rel=TOL["objective_rel"])
        assert ub.gap == pytest.approx(ub.gap_to(want), rel=TOL["objective_rel"])


def test_tightens_as_the_cells_shrink() -> None:
    """Uniform cells, nested (40, 20, 10 m), no refinement: never looser on the finer."""
    sc = trajopt.make_scenario(5, n_ue=12)
    values = [
        trajopt.upper_bound(sc, "pf", cell=h, min_box=h, coarse=h, rounds=0, reference=False).value
        for h in (40.0, 20.0, 10.0)
    ]
    rel = TOL["dp_value_rel"]
    assert values[0] >= values[1] - rel * abs(values[1])
    assert values[1] >= values[2] - rel * abs(values[2])
    assert values[0] > values[2]  # and strictly tighter over the whole range


def test_every_round_lowers_the_bound_toward_the_reference() -> None:
    sc = trajopt.make_scenario(6, n_ue=12)
    ub = trajopt.upper_bound(sc, "pf", cell=20.0, min_box=2.5, rounds=8)
    assert list(ub.history) == sorted(ub.history, reverse=True)
    assert ub.value == pytest.approx(ub.history[-1], rel=1e-11)
    first, last = ub.history[0] - ub.reference, ub.history[-1] - ub.reference
    assert 0.0 <= last < first / 3  # the refinement took two thirds of the gap at least
    assert ub.gap < 0.05  # 3 % measured: a small network's pf is small (-86 over 30 steps)


@pytest.mark.parametrize(
    "changes",
    [
        {"uav_link": "fspl"},
        {"uav_link": "mixture"},
        {"antenna": "dipole"},
        {"backhaul": True},
        {"backhaul": True, "af": "exact", "relay_share": "backhaul_limited"},
        {"backhaul": True, "backhaul_model": "rma", "shadowing_seed": 2},
    ],
    ids=["fspl", "mixture", "dipole", "relay", "relay-exact-limited", "relay-rma-shadowed"],
)
@pytest.mark.parametrize("objective", ["pf", "sum", "p5"])
@pytest.mark.one_fast
def test_covers_every_link_and_objective(changes: dict, objective: str) -> None:
    sc = trajopt.make_scenario(7, n_ue=10, **changes)
    ub = trajopt.upper_bound(sc, objective, **QUICK)
    rng = np.random.default_rng(3)
    n = sc.steps(240.0)
    flights = [random_flight(sc, n, 8.0, rng, h) for h in (0.0, 0.5, 0.9) for _ in range(5)]
    flights += [trajopt.solve(sc, "dp", objective, T=240.0, spacing=h).waypoints
                for h in (100.0, 50.0)]  # fmt: skip
    best = max(trajopt.evaluate(sc, wp, objective, T=240.0).objective for wp in flights)
    assert ub.value >= best


@pytest.mark.parametrize("metric", ["discrete", "continuous"])
def test_off_the_grid_too(metric: str) -> None:
    """A start off every grid and T no whole number of steps (13 steps of 7.7 s): the bound
    holds over the NLP's answer and random flights, its reference the fitted grid's DP."""
    sc = trajopt.make_scenario(3, n_ue=12, start=(37.0, 12.0))
    T = 100.0
    ub = trajopt.upper_bound(sc, "pf", T, metric, **QUICK)
    res = trajopt.solve(sc, "ipopt", "pf", T)
    assert res.ok
    assert ub.value >= (res.objective if metric == "discrete" else
                        res.evaluation.objective_continuous)  # fmt: skip
    n = sc.steps(T)
    rng = np.random.default_rng(12)
    for hover in (0.0, 0.5, 0.9):
        wp = random_flight(sc, n, T / n, rng, hover)
        ev = trajopt.evaluate(sc, wp, "pf", T=T)
        assert ub.value >= (ev.objective if metric == "discrete" else ev.objective_continuous)


def test_an_energy_penalty_subtracts_the_least_energy() -> None:
    sc = trajopt.make_scenario(8, n_ue=10)
    obj = trajopt.energy_penalised("pf", 1e-3)
    ub = trajopt.upper_bound(sc, obj, **QUICK)
    plain = trajopt.upper_bound(sc, "pf", **QUICK)
    assert ub.value < plain.value
    for h in (100.0, 50.0, 25.0):
        assert ub.value >= trajopt.solve(sc, "dp", obj, T=240.0, spacing=h).objective


def test_the_result_is_frozen_and_exported() -> None:
    assert "upper_bound" in trajopt.__all__ and "UpperBound" in trajopt.__all__
    sc = trajopt.make_scenario(9, n_ue=6)
    ub = trajopt.upper_bound(sc, "sum", 160.0, **QUICK)
    with pytest.raises(dataclasses.FrozenInstanceError):
        ub.value = 0.0  # type: ignore[misc]
    d = ub.to_dict()
    assert d["value"] == ub.value and d["objective"] == "sum" and d["T"] == 160.0
    assert d["cell"] == 20.0 and d["min_box"] == 5.0 and d["rounds"] == ub.rounds <= 4
    assert ub.seconds > 0 and ub.n_boxes > 0 and d["gap"] == ub.gap


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"metric": "integral"}, "metric must be one of discrete, continuous"),
        ({"objective": "pf_longterm"}, "objective"),
        ({"objective": trajopt.weighted_pf(np.ones(6))}, "'weighted_pf'"),
        ({"cell": 0.0}, r"cell must be a number in \(0, "),
        ({"cell": 200.0}, r"cell must be a number in \(0, "),
        ({"min_box": 50.0}, r"min_box must be a number in \(0.001, 5\]"),
        ({"rounds": -1}, r"rounds must be a whole number in \[0, 1000\]"),
        ({"keep": 2.0}, r"keep must be a number in \[0, 1\]"),
        ({"stride": 0, "metric": "continuous"}, "stride must be a whole number"),
        ({"reference": "dp"}, "reference must be a Result, a Trajectory or waypoints"),
        ({"T": 50.0}, "T_min"),
    ],
)
def test_bad_input_is_refused_naming_it(kwargs: dict, match: str) -> None:
    sc = trajopt.make_scenario(0, n_ue=6)
    with pytest.raises(trajopt.TrajoptError, match=match):
        trajopt.upper_bound(sc, **kwargs)


@pytest.mark.slow
def test_a_tight_bound_is_still_above_the_finest_trajectories() -> None:
    """Fine cells bring the bound within a fraction of a percent of the best trajectories,
    where an error in the bound would show: still above the 5 m DP and the NLP."""
    sc = trajopt.make_scenario(10, n_ue=16)
    ub = trajopt.upper_bound(sc, "pf", cell=5.0, min_box=1.25, keep=0.2)
    fine = trajopt.solve(sc, "dp", "pf", T=240.0, spacing=5.0)
    for res in (fine, trajopt.solve(sc, "ipopt", "pf", T=240.0)):
        assert ub.value >= res.objective
    assert ub.gap_to(fine.objective) < 0.01  # 0.53 % measured


def test_a_fleet_is_refused() -> None:
    sc = trajopt.make_scenario(0, n_ue=6).replace(
        uavs=[{"start": [0, 0], "destination": [1000, 1000]},
              {"start": [1000, 0], "destination": [0, 1000]}]
    )  # fmt: skip
    with pytest.raises(trajopt.TrajoptError, match="bounds one UAV; this scenario flies 2"):
        trajopt.upper_bound(sc)
