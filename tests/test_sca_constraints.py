"""``sca`` honours the side constraints as flown (``trajopt.formulations.sca_side``).

On the paper network, for each constraint and for a zone with an energy budget: the answer
keeps it as flown, judged here by checks written in this file (every 0.1 s sample, the
closed-form nearest point of each segment to a disc, the separating axes of a polygon,
the path length and the energy of straight segments from the power formula), and so does
every accepted iterate of ``stats["history"]``; started from the constrained DP it never
ends below it. The free SCA breaks each of these constraints, so the checks can fail. The
review's case: started from a path that avoids the zone, no point of the answer enters
it. The convex forms themselves: the energy model is an upper bound exact at its centre,
the no-fly rows an inner approximation; the direct Clarabel path solves the constrained
subproblems as CVXPY does.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
import pytest
from tolerances import TOL, same_bits

import trajopt
from trajopt.errors import TrajoptError
from trajopt.formulations.sca import BUILD_COUNT, subproblem
from trajopt.formulations.sca_side import side_model
from trajopt.methods.floor_start import DP_FLOORS
from trajopt.methods.starts import resample_path
from trajopt.methods.trust_region import CONIC_TOL
from trajopt.solvers import cvxpy_compiled
from trajopt.solvers.clarabel_direct import ClarabelDirect, dropped_row_offset
from trajopt.status import Status

T = 240.0
#: Sampling period [s] of the checks as flown.
SAMPLE_DT = 0.1
#: The paper network's DP hovers at (100, 700) and flies 2014 m on 37.6 kJ: each binds.
ZONE = trajopt.NoFly(center=(150.0, 650.0), radius=120.0)
POLYGON = trajopt.NoFly(polygon=[(0, 600), (200, 560), (260, 760), (60, 800)])
ENERGY = trajopt.EnergyBudget(36_000.0)
CASES: dict[str, list[Any]] = {
    "disc": [ZONE],
    "polygon": [POLYGON],
    "path length": [trajopt.MaxPathLength(1700.0)],
    "energy": [ENERGY],
    "zone + energy": [ZONE, ENERGY],
}


@pytest.fixture(scope="module")
def sc() -> trajopt.Scenario:
    return trajopt.make_scenario(0)


@pytest.fixture(scope="module")
def free(sc: trajopt.Scenario) -> trajopt.Result:
    return trajopt.solve(sc, "sca", "pf", T)


# ---------------------------------------------------------------------------- the checks
def _samples(wp: np.ndarray, t_end: float) -> np.ndarray:
    """Positions every 0.1 s of the waypoints flown straight at constant speed."""
    times = np.linspace(0.0, t_end, round(t_end / SAMPLE_DT) + 1)
    knots = np.linspace(0.0, t_end, wp.shape[0])
    return np.column_stack([np.interp(times, knots, wp[:, 0]), np.interp(times, knots, wp[:, 1])])


def _disc_intrusion(wp: np.ndarray, zone: trajopt.NoFly) -> float:
    """Deepest point [m] inside the disc: of the samples and of each segment's nearest point."""
    c, r = np.asarray(zone.center), zone.radius
    a, b = wp[:-1], wp[1:]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", c - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab),
                                                                1e-300), 0.0, 1.0)  # fmt: skip
    nearest = a + t[:, None] * ab
    pts = np.vstack([_samples(wp, T), nearest])
    return float(np.max(r - np.hypot(*(pts - c).T)))


def _polygon_intrudes(wp: np.ndarray, zone: trajopt.NoFly) -> bool:
    """Whether a sample lies inside the polygon, or a segment crosses its interior (no
    separating axis among the polygon's edge normals and the segment's)."""
    v = np.asarray(zone.polygon)  # counter-clockwise
    edges = np.roll(v, -1, axis=0) - v
    normals = np.c_[edges[:, 1], -edges[:, 0]]
    unit = normals / np.linalg.norm(normals, axis=1)[:, None]  # outward
    tol = TOL["nofly_abs_m"]
    pts = _samples(wp, T)
    face_distance = np.einsum("fc,sfc->sf", unit, pts[:, None, :] - v[None, :, :])
    if np.any(np.all(face_distance < -tol, axis=1)):
        return True
    for a, b in itertools.pairwise(wp):
        d = b - a
        axes = np.vstack([unit, [d[1], -d[0]]]) if np.any(d) else unit
        axes = axes / np.linalg.norm(axes, axis=1)[:, None]
        pa, pb, pv = axes @ a, axes @ b, v @ axes.T
        lo, hi = np.minimum(pa, pb), np.maximum(pa, pb)
        if not np.any((hi <= pv.min(axis=0) + tol) | (lo >= pv.max(axis=0) - tol)):
            return True
    return False


def _power(v: np.ndarray, m: Any) -> np.ndarray:
    """The rotary-wing power [W] at speeds ``v`` [m/s], typed from docs/model.md."""
    induced = np.sqrt(np.sqrt(1 + v**4 / (4 * m.v0**4)) - v**2 / (2 * m.v0**2))
    return (m.p0 * (1 + 3 * v**2 / m.u_tip**2) + m.p_induced * induced
            + 0.5 * m.d0 * m.rho * m.solidity * m.disc_area * v**3)  # fmt: skip


def broken(problem: trajopt.Problem, wp: np.ndarray) -> list[str]:
    """The constraints of ``problem`` the waypoints flown straight break, by this file's
    checks."""
    wp = np.asarray(wp, dtype=float)
    seg = np.hypot(*np.diff(wp, axis=0).T)
    out = []
    for c in problem.constraints:
        if isinstance(c, trajopt.NoFly):
            bad = (_disc_intrusion(wp, c) > TOL["nofly_abs_m"] if c.is_disc
                   else _polygon_intrudes(wp, c))  # fmt: skip
        elif isinstance(c, trajopt.MaxPathLength):
            bad = seg.sum() > c.metres * (1 + TOL["budget_rel"])
        elif isinstance(c, trajopt.EnergyBudget):
            used = float(np.sum(_power(seg / problem.dt, c.model) * problem.dt))
            bad = used > c.joules * (1 + TOL["budget_rel"])
        else:
            ues, r_min = c.floors(problem.scenario.n_ue)
            cap = problem.channel.rates(wp[:-1]).mean(axis=0)[ues]
            bad = bool(np.any(cap < r_min * (1 - TOL["budget_rel"])))
        if bad:
            out.append(c.label())
    return out


def _accepted_iterates(res: trajopt.Result) -> list[np.ndarray]:
    its = [h["waypoints"] for h in res.stats["history"] if h["accepted"]]
    assert its and all(w is not None for w in its)
    return its


def _check_run(problem: trajopt.Problem, res: trajopt.Result) -> None:
    """The answer and every accepted iterate keep every constraint, by this file's checks
    and by the result's verdicts."""
    assert res.ok and res.waypoints is not None, res.message
    assert broken(problem, res.waypoints) == []
    assert res.constraints_ok and all(v.satisfied for v in res.verdicts)
    for wp in _accepted_iterates(res):
        assert broken(problem, wp) == []
    steps = np.hypot(*np.diff(res.waypoints, axis=0).T)
    assert np.all(steps <= problem.scenario.v_max * problem.dt * (1 + TOL["speed_rel"]))


# ---------------------------------------------------------------------------- the method
@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.one_fast
def test_each_constraint_holds_as_flown_and_the_dp_is_a_floor(
    sc: trajopt.Scenario, free: trajopt.Result, case: str
) -> None:
    problem = trajopt.Problem(sc, T, "pf", CASES[case])
    assert broken(problem, free.waypoints), "the free SCA breaks it: the checks can fail"
    dp = trajopt.solve(problem, "dp")
    assert dp.ok and broken(problem, dp.waypoints) == []
    res = trajopt.solve(problem, "sca")
    assert res.status is Status.OPTIMAL, res.message
    _check_run(problem, res)
    assert res.stats["dp_value"] == pytest.approx(dp.objective, rel=TOL["objective_rel"])
    assert res.objective >= dp.objective - TOL["objective_rel"] * abs(dp.objective)
    assert res.objective > dp.objective, "it improves on the DP"
    # the exact J of the accepted iterates never falls (the filter), from the DP's
    js = [h["objective"] for h in res.stats["history"] if h["accepted"]]
    assert js == sorted(js) and js[0] >= res.stats["start_objective"]


def test_the_review_case_an_avoiding_start_stays_out(sc: trajopt.Scenario) -> None:
    """Started from paths that avoid the zone (the constrained DP's waypoints, given as a
    path; a detour along the square's edge), no point of the answer enters it."""
    problem = trajopt.Problem(sc, T, "pf", [ZONE])
    dp = trajopt.solve(problem, "dp")
    detour = [(0.0, 0.0), (0.0, 1000.0), (1000.0, 1000.0)]
    for start in (dp.waypoints, detour):
        res = trajopt.solve(problem, "sca", warm_start=np.asarray(start))
        assert res.stats["start_broken"] == []
        _check_run(problem, res)
        assert _disc_intrusion(res.waypoints, ZONE) <= 0.0
        assert res.objective >= res.stats["start_objective"]


@pytest.mark.slow
def test_a_start_through_the_zone_is_restored_first(sc: trajopt.Scenario) -> None:
    """The straight line crosses the zone: the restoration moves it out, and from there
    every accepted iterate keeps it."""
    zone = trajopt.NoFly(center=(500.0, 500.0), radius=100.0)
    problem = trajopt.Problem(sc, T, "pf", [zone, ENERGY])
    res = trajopt.solve(problem, "sca", warm_start="line")
    assert broken(problem, np.linspace(sc.start, sc.destination, problem.n_steps + 1))
    assert res.stats["start_broken"] == [zone.label()]
    rest = res.stats["restoration"]
    assert rest and rest[-1]["accepted"] and not rest[-1]["broken"]
    assert all(r["broken"] for r in rest[:-1] if r["accepted"])
    assert res.status is Status.OPTIMAL, res.message
    _check_run(problem, res)


@pytest.mark.slow
def test_capacity_floors(sc: trajopt.Scenario, free: trajopt.Result) -> None:
    """A floor the DP keeps and the free SCA breaks: kept by every iterate, never below
    the DP (the start); a floor 2% above the DP's capacities of three UEs, started from the
    DP that breaks it: restored first."""
    dp = trajopt.solve(sc, "dp")
    floor = trajopt.MinRate(0.0194)
    problem = trajopt.Problem(sc, T, "pf", [floor])
    assert broken(problem, free.waypoints) and not broken(problem, dp.waypoints)
    res = trajopt.solve(problem, "sca")
    _check_run(problem, res)
    # the DP meets this floor unpriced: the priced search's first path is the DP's
    assert res.stats["start"] == DP_FLOORS and res.stats["floor_rounds"] == 1
    assert "dp_value" not in res.stats
    assert res.stats["start_broken"] == [] and res.objective >= dp.objective

    raised = np.argsort(free.evaluation.per_ue_capacity / dp.evaluation.per_ue_capacity)[-3:]
    users = tuple(int(u) for u in raised)
    r_min = tuple(float(1.02 * dp.evaluation.per_ue_capacity[u]) for u in users)
    problem = trajopt.Problem(sc, T, "pf", [trajopt.MinRate(r_min, users=users)])
    res = trajopt.solve(problem, "sca", warm_start=dp.waypoints)  # a start that breaks them
    assert res.stats["start_broken"] and res.stats["restoration"][-1]["broken"] == []
    _check_run(problem, res)


@pytest.mark.parametrize("base", ["pf", "sum"])
@pytest.mark.one_fast
def test_energy_penalised_objective(sc: trajopt.Scenario, base: str) -> None:
    """``J - lambda E``: never below the DP of the same objective, the answer's objective
    the exact one (the energy as flown), with a zone kept."""
    obj = trajopt.energy_penalised(base, 1e-3)
    problem = trajopt.Problem(sc, T, obj, [ZONE])
    dp = trajopt.solve(problem, "dp")
    res = trajopt.solve(problem, "sca")
    assert res.status is Status.OPTIMAL, res.message
    _check_run(problem, res)
    assert res.objective >= dp.objective - TOL["objective_rel"] * abs(dp.objective)
    seg = np.hypot(*np.diff(res.waypoints, axis=0).T)
    energy = float(np.sum(_power(seg / problem.dt, obj.energy_model) * problem.dt))
    plain = trajopt.evaluate(sc, res.waypoints, objective=base).objective
    assert res.objective == pytest.approx(plain - 1e-3 * energy, rel=TOL["objective_rel"])
    assert res.stats["objective_exact"] == pytest.approx(res.objective, rel=TOL["objective_rel"])


def test_what_it_refuses(sc: trajopt.Scenario) -> None:
    """The OCP formulation holds no side rows: refused with a line naming the one that
    does; an energy penalty on an objective it has no model of, too."""
    with pytest.raises(TrajoptError, match="formulation='waypoints'"):
        trajopt.solve(sc, "sca", "pf", T, constraints=[ZONE], formulation="ocp")
    with pytest.raises(TrajoptError, match="formulation='waypoints'"):
        trajopt.solve(sc, "sca", trajopt.energy_penalised("pf", 1e-3), T, formulation="ocp")
    weighted = trajopt.energy_penalised(trajopt.weighted_pf(np.ones(sc.n_ue)), 1e-3)
    with pytest.raises(TrajoptError, match="cannot honour the objective 'energy_penalised'"):
        trajopt.solve(sc, "sca", weighted, T)
    row = trajopt.METHODS["sca"]
    assert row.constraints == {"no_fly", "min_rate", "max_path_length", "energy_budget"}
    assert row.energy_penalty


# ---------------------------------------------------------------------------- the forms
def _model_gap(val: dict[str, Any], centre: np.ndarray, d: np.ndarray, problem: Any) -> float:
    """The energy the rows at ``centre`` [km] admit at the step ``d`` [km] (the least
    ``e``), relative to the energy flown there, less one."""
    seg = np.hypot(*np.diff(centre + d, axis=0).T)
    model = val["e_c0"] + np.sum((val["e_ra"] * np.diff(d, axis=0) + val["e_nu"]) ** 2)
    flown = np.sum(_power(seg * 1000.0 / problem.dt, ENERGY.model) * problem.dt)
    return float(model * ENERGY.model.hover_power * problem.T / flown - 1.0)


def test_the_energy_model_is_an_upper_bound_exact_at_its_centre(sc: trajopt.Scenario) -> None:
    """At random steps within the speed limit, the least energy the rows admit is at least
    the energy flown (``_power``), equal at the centre and tight to second order (halving
    a step divides the gap by about four)."""
    problem = trajopt.Problem(sc, T, "pf", [ENERGY])
    side = side_model(problem)
    assert side is not None and side.energy is not None
    assert side.energy.scale == ENERGY.model.hover_power * T
    s = sc.v_max * problem.dt / 1000.0
    rng = np.random.default_rng(5)
    dp = trajopt.solve(problem, "dp").waypoints / 1000.0
    line = np.linspace(sc.start, sc.destination, problem.n_steps + 1) / 1000.0
    for centre in (dp, line):
        val = side.linearise(centre, 8.0, None).values
        assert (
            abs(_model_gap(val, centre, np.zeros_like(centre), problem)) <= TOL["energy_model_rel"]
        )
        for _ in range(100):
            d = np.zeros_like(centre)
            d[1:-1] = rng.uniform(-1, 1, size=(problem.n_steps - 1, 2)) * rng.uniform(0, 0.06)
            while np.any(np.hypot(*np.diff(centre + d, axis=0).T) > s):
                d *= 0.5  # back along the step, into the speed limit
            half, quarter = (_model_gap(val, centre, d / k, problem) for k in (2, 4))
            assert _model_gap(val, centre, d, problem) >= -TOL["energy_model_rel"]
            assert quarter <= half / 3 + TOL["energy_model_rel"]


def _around(zone: trajopt.NoFly, offset: float, n_steps: int) -> np.ndarray:
    """A path from (0, 0) to (1000, 1000) m around the zone's right side, ``offset`` m
    outside its vertices, resampled to ``n_steps + 1`` points at constant speed."""
    v = np.asarray(zone.polygon)
    c = v.mean(axis=0)
    ring = c + (v - c) * (1 + offset / np.linalg.norm(v - c, axis=1))[:, None]
    low, high = int(np.argmin(ring[:, 1])), int(np.argmax(ring[:, 1]))
    side = [ring[(low + k) % len(ring)] for k in range((high - low) % len(ring) + 1)]
    return resample_path([(0.0, 0.0), *side, (1000.0, 1000.0)], n_steps)


@pytest.mark.parametrize("zone", [ZONE, POLYGON], ids=["disc", "polygon"])
@pytest.mark.one_fast
def test_the_nofly_rows_are_an_inner_approximation(sc: trajopt.Scenario, zone: Any) -> None:
    """Random steps that keep every half-plane row: none enters the zone, and some come
    within metres of it (the rows are exercised near the boundary)."""
    problem = trajopt.Problem(sc, T, "pf", [zone])
    side = side_model(problem)
    assert side is not None
    if zone.is_disc:  # the DP keeps the disc's margins; a detour keeps the polygon's
        centre = trajopt.solve(problem, "dp").waypoints / 1000.0
    else:
        centre = _around(zone, 40.0, problem.n_steps) / 1000.0
    pt = side.linearise(centre, 8.0, None)
    (z,) = side.zones
    a, l0 = pt.zones[0]
    assert np.all(l0 >= 0), "the centre keeps every margin"
    rng = np.random.default_rng(11)
    kept, closest = 0, math.inf
    for _ in range(3000):
        d = np.zeros_like(centre)
        d[1:-1] = rng.uniform(-1, 1, size=(problem.n_steps - 1, 2)) * rng.uniform(0.001, 0.08)
        rows = np.einsum("pc,pc->p", a, z.points @ d) + l0
        if np.any(rows < 0):
            continue
        wp = (centre + d) * 1000.0
        kept += 1
        depth = zone.segment_depth(wp[:-1], wp[1:])
        assert depth.max() <= TOL["nofly_abs_m"]
        assert broken(problem, wp) == []
        closest = min(closest, -depth.max())
    assert kept > 100 and closest < 5.0


def test_rows_the_trust_box_leaves_slack_are_dropped_and_the_optimum_stays(
    sc: trajopt.Scenario,
) -> None:
    """A zone and a floor on every UE, at the zone's DP: for radii of 10 m to 500 m, the
    subproblem without the rows :meth:`SidePoint.within` drops (fewer the wider the box:
    all of the zone's at 10 m, some at 500 m) has the optimum of the one with every row,
    and its step keeps each dropped row (so it is the full subproblem's optimum too). Only
    CLARABEL with its presolve drops."""
    problem = trajopt.Problem(sc, T, "pf", [ZONE, trajopt.MinRate(0.02)])
    side = side_model(problem)
    assert side is not None and side.zones and side.floor_ues.size == sc.n_ue
    n = problem.n_steps
    centre = trajopt.solve(trajopt.Problem(sc, T, "pf", [ZONE]), "dp").waypoints / 1000.0
    pt = side.linearise(centre, 8.0, problem.channel.rates(centre[:-1] * 1000.0))
    sub = subproblem(n, "first", side.structure)
    offset = dropped_row_offset("CLARABEL", None)
    assert offset is not None
    assert dropped_row_offset("CLARABEL", {"presolve_enable": False}) is None
    assert dropped_row_offset("ECOS", None) is None
    rng = np.random.default_rng(3)
    direct, n_dropped = None, []
    for radius in (0.01, 0.1, 0.5):  # km
        data = dict(
            center_km=centre[1:-1], grad=rng.normal(size=(n - 1, 2)), factor=None,
            radius_km=radius, start_km=centre[0], destination_km=centre[-1],
            max_step_km=sc.v_max * problem.dt / 1000.0 * (1 - 1e-8),
            square_km=(sc.flight_square[0] / 1000.0, sc.flight_square[1] / 1000.0),
        )  # fmt: skip
        if direct is None:
            with sub.lock:
                sub.set(**data, side=pt.values)
                direct = ClarabelDirect.from_problem(sub.problem, sub.solution_variables)
        kept = pt.within(radius, offset)
        full = direct.solve(sub.values(**data, side=pt.values), tol=CONIC_TOL)
        cut = direct.solve(sub.values(**data, side=kept), tol=CONIC_TOL)
        assert full.status is Status.OPTIMAL and cut.status is Status.OPTIMAL
        assert cut.value == pytest.approx(full.value, rel=TOL["conic_optimum_rel"])
        step = np.zeros_like(centre)
        step[1:-1] = cut.values[0]
        (zone,), (a, l0) = side.zones, pt.zones[0]
        dropped = kept["nf0_l0"] == offset
        n_dropped.append(int(dropped.sum()))
        rows = np.einsum("pc,pc->p", a, zone.points @ step) + l0 + pt.values["nf0_cap"]
        assert np.all(rows[dropped] >= 0)
        f0, g0, g1 = pt.floors
        floors = f0 + g0 @ step[1:-1, 0] + g1 @ step[1:-1, 1] + pt.values["f_cap"]
        assert np.all(floors[kept["f_l0"] == offset] >= 0)
    assert n_dropped == sorted(n_dropped, reverse=True) and 0 < n_dropped[-1] < len(a)


@pytest.mark.slow
def test_built_once_and_solved_as_cvxpy_does(
    sc: trajopt.Scenario, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The constrained subproblem is DPP and built once per structure; the run through the
    direct Clarabel path is the run through CVXPY's own, bit for bit."""
    problem = trajopt.Problem(sc, T, "pf", [ZONE, ENERGY])
    side = side_model(problem)
    assert side is not None
    sub = subproblem(problem.n_steps, "second", side.structure)
    assert sub.problem.is_dpp()
    monkeypatch.setattr(cvxpy_compiled, "ENABLED", True)
    fast = trajopt.solve(problem, "sca")
    key = (problem.n_steps, "second", side.structure)
    assert BUILD_COUNT[key] == 1
    monkeypatch.setattr(cvxpy_compiled, "ENABLED", False)
    plain = trajopt.solve(problem, "sca")
    assert BUILD_COUNT[key] == 1
    assert same_bits(fast.waypoints, plain.waypoints) and fast.objective == plain.objective
    assert fast.iterations == plain.iterations
    for a, b in zip(fast.stats["history"], plain.stats["history"], strict=True):
        assert same_bits(a["waypoints"], b["waypoints"]) and a["objective"] == b["objective"]
