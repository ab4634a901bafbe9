"""The mixed-integer grid formulation (issue 4): equal to the DP, and exact under the side
constraints and the long-term objective the DP cannot carry, against brute force.

Oracles: the DP (an independent exact solver of the unconstrained problem), the
reference optima of ``tests/data/values.json``, and enumeration of every
path on a 4 x 4 grid with N = 5, filtered by each constraint.
"""

from __future__ import annotations

import itertools
import math
import re
import time

import numpy as np
import pytest
from problems import random_scenario, reference_scenario, reference_values, tiny_grid_scenario
from tolerances import TOL

import trajopt
from trajopt.errors import TrajoptError, UnknownNameError
from trajopt.formulations.grid import Grid
from trajopt.formulations.mip import ArcSet, GridCut, formulation_for
from trajopt.formulations.mip_feasibility import WalkCosts
from trajopt.methods.mip import pose_aliases, run_mip
from trajopt.model.channel import Channel
from trajopt.model.scenario import Scenario
from trajopt.problem.objectives import OBJECTIVES
from trajopt.problem.problem import Problem
from trajopt.solvers.cvxpy_backend import MIP_SOLVERS, get_mip_solver
from trajopt.status import Status

N_TINY = 5
T_TINY = N_TINY * 8.0
OBJ_NAMES = ("pf", "sum", "p5")


# ---------------------------------------------------------------- brute force
class Paths:
    """Every admissible path of N moves from start to destination on a tiny grid.

    Built from the scenario's geometry alone (not from trajopt's Grid): nodes at
    ``lo + spacing * k``, the moves of length at most ``v_max delta``.
    """

    def __init__(self, sc: Scenario, n_steps: int) -> None:
        lo, hi = sc.flight_square
        s = sc.grid_spacing
        n = round((hi - lo) / s) + 1
        moves = np.array(
            [
                (dx, dy)
                for dx in (-1, 0, 1)
                for dy in (-1, 0, 1)
                if s * math.hypot(dx, dy) <= sc.v_max * sc.delta
            ]
        )
        start = np.rint((np.asarray(sc.start) - lo) / s).astype(int)
        dest = np.rint((np.asarray(sc.destination) - lo) / s).astype(int)
        seqs = np.array(list(itertools.product(range(len(moves)), repeat=n_steps)))
        steps = moves[seqs]  # (S, N, 2)
        pos = start + np.concatenate(
            [np.zeros((len(seqs), 1, 2), int), np.cumsum(steps, axis=1)], axis=1
        )
        ok = np.all((pos >= 0) & (pos < n), axis=(1, 2)) & np.all(pos[:, -1] == dest, axis=1)
        self.pos = pos[ok]  # (P, N+1, 2) grid indices
        self.steps = steps[ok]
        self.xy = lo + s * self.pos  # (P, N+1, 2) metres
        rates = Channel(sc).rates(self.xy[:, :-1].reshape(-1, 2))  # (P N, K)
        self.rates = rates.reshape(len(self.pos), n_steps, -1)  # (P, N, K)
        self.capacity = self.rates.mean(axis=1)  # (P, K)
        self.length = s * np.hypot(self.steps[..., 0], self.steps[..., 1]).sum(axis=1)
        self.hovers = np.all(self.steps == 0, axis=2).sum(axis=1)

    def value(self, objective: str) -> np.ndarray:
        """J of every path, (P,)."""
        per_step = OBJECTIVES[objective](self.rates.reshape(-1, self.rates.shape[2]))
        return per_step.reshape(self.rates.shape[:2]).sum(axis=1)

    def longterm(self) -> np.ndarray:
        """sum_k log10 c_k of every path, (P,)."""
        return np.log10(self.capacity).sum(axis=1)

    def visits(self, point: tuple[float, float]) -> np.ndarray:
        """Whether each path has a waypoint at ``point``, (P,)."""
        return np.any(np.all(np.abs(self.xy - np.asarray(point)) < 1e-9, axis=2), axis=1)


def tiny(seed: int, n_ue: int = 12) -> tuple[Scenario, Paths]:
    sc = tiny_grid_scenario(seed, n_nodes=4, n_ue=n_ue)
    return sc, Paths(sc, N_TINY)


def assert_equal_opt(value: float, best: float) -> None:
    assert value == pytest.approx(best, rel=TOL["mip_dp_rel"], abs=TOL["dp_value_abs"])


def labels(sc: Scenario, options: dict) -> dict[str, str]:
    """The label of the constraint each alias option of ``options`` stands for (and of the
    hover budget), as the diagnosis names them."""
    out = {}
    for key in ("min_rate", "no_fly", "max_path_length"):
        if key in options:
            (c,) = pose_aliases(Problem(sc, T_TINY), {key: options[key]})[0].constraints
            out[key] = c.label()
    if "max_hover_steps" in options:
        out["max_hover_steps"] = f"max_hover_steps = {options['max_hover_steps']}"
    return out


def path_index(paths: Paths, waypoints: np.ndarray) -> int:
    hit = np.flatnonzero(np.all(np.abs(paths.xy - waypoints[None]) < 1e-9, axis=(1, 2)))
    assert hit.size == 1, "the MIP's waypoints are not one admissible path"
    return int(hit[0])


# ---------------------------------------------------------------- equal to the DP
@pytest.mark.parametrize("warm_start", ["dp", None], ids=["dp-start", "cold"])
# Seed 11 in the fast tier; the further networks in the slow one.
@pytest.mark.parametrize("seed", [11, *(pytest.param(s, marks=pytest.mark.slow) for s in (12, 13))])
@pytest.mark.parametrize("objective", OBJ_NAMES)
@pytest.mark.one_fast
def test_mip_equals_dp_random_networks(seed: int, objective: str, warm_start: str | None) -> None:
    sc = random_scenario(seed, n_mbs=3, n_ue=20)
    dp = trajopt.solve(sc, "dp", objective, 240.0)
    res = trajopt.solve(sc, "mip", objective, 240.0, warm_start=warm_start)
    assert res.status is Status.OPTIMAL and res.ok
    assert res.stats["dp_potentials"] is (warm_start == "dp")
    assert res.objective == pytest.approx(dp.objective, rel=TOL["mip_dp_rel"])
    # The solver's own optimum (shifted rewards plus offset) is the same number.
    assert res.stats["mip_value"] == pytest.approx(dp.objective, rel=TOL["mip_dp_rel"])


@pytest.mark.parametrize("objective", OBJ_NAMES)
def test_mip_equals_reference_dp_optimum(objective: str) -> None:
    ref = reference_values()["network_results"]["omni-hata"][f"dp_T240_{objective}"]
    res = trajopt.solve(reference_scenario(), "mip", objective, 240.0)
    assert res.status is Status.OPTIMAL
    assert res.objective == pytest.approx(ref["objective"], rel=TOL["mip_dp_rel"])
    # Pure flow: totally unimodular, so the LP relaxation is integral and equal.
    assert res.stats["lp_relaxation_integral"] is True
    assert res.stats["lp_relaxation_value"] == pytest.approx(
        ref["objective"], rel=TOL["mip_dp_rel"]
    )
    assert res.stats["mip_gap"] is not None and res.stats["mip_gap"] <= TOL["mip_dp_rel"]


@pytest.mark.parametrize("objective", OBJ_NAMES)
def test_mip_equals_brute_force_tiny_grid(objective: str) -> None:
    sc, paths = tiny(1)
    res = trajopt.solve(sc, "mip", objective, T_TINY)
    assert_equal_opt(res.objective, float(paths.value(objective).max()))


def test_formulation_is_reused_across_objectives() -> None:
    sc = random_scenario(21, n_mbs=2, n_ue=15)
    first = trajopt.solve(sc, "mip", "pf", 240.0)
    second = trajopt.solve(sc, "mip", "sum", 240.0)
    dp = trajopt.solve(sc, "dp", "sum", 240.0)
    assert first.ok and second.stats["formulation_cached"] is True
    assert second.objective == pytest.approx(dp.objective, rel=TOL["mip_dp_rel"])


# ---------------------------------------------------------------- the pruned graph
def test_pruned_arcs_are_exactly_those_on_some_path() -> None:
    sc, paths = tiny(2)
    grid = Grid.from_scenario(sc)
    arcs = ArcSet.build(grid, N_TINY, grid.index_of(sc.start), grid.index_of(sc.destination))
    n = grid.n
    node = paths.pos[..., 0] * n + paths.pos[..., 1]  # (P, N+1)
    used = {(i, int(a), int(b)) for p in node for i, (a, b) in enumerate(itertools.pairwise(p))}
    built = set(zip(arcs.step.tolist(), arcs.tail.tolist(), arcs.head.tolist(), strict=True))
    assert built == used
    # Incidence: every arc leaves one waypoint (+1) and enters one (-1).
    d = arcs.incidence.toarray()
    assert np.all((d == 1).sum(axis=0) == 1) and np.all((d == -1).sum(axis=0) == 1)


def test_path_roundtrip_through_arc_vector() -> None:
    sc, paths = tiny(2)
    grid = Grid.from_scenario(sc)
    arcs = ArcSet.build(grid, N_TINY, grid.index_of(sc.start), grid.index_of(sc.destination))
    path = paths.pos[7, :, 0] * grid.n + paths.pos[7, :, 1]
    x = arcs.indicator(path)
    assert x is not None and x.sum() == N_TINY
    assert np.array_equal(arcs.path_of(x), path)
    bad = path.copy()
    bad[2] = (bad[2] + 2 * grid.n) % grid.n_nodes  # a jump no move makes
    assert arcs.indicator(bad) is None


# ---------------------------------------------------------------- side constraints
def _binding_case(pick, seeds=range(12)):
    """First seed (deterministic) whose constraint from ``pick`` cuts off the optimum."""
    for seed in seeds:
        sc, paths = tiny(seed)
        value = paths.value("pf")
        got = pick(paths, int(np.argmax(value)))
        if got is None:
            continue
        options, keep = got
        if keep.any() and value[keep].max() < value.max() - 1e-6:
            return sc, paths, options, keep
    raise AssertionError("no seed gives a binding constraint")  # pragma: no cover


def _min_rate(paths: Paths, best: int):
    k = int(np.argmin(paths.capacity[best]))
    q = 0.5 * (paths.capacity[best, k] + paths.capacity[:, k].max())
    return {"min_rate": {k: float(q)}}, paths.capacity[:, k] >= q


def _no_fly(paths: Paths, best: int):
    cells = [tuple(paths.xy[best, 2]), tuple(paths.xy[best, 3])]
    keep = ~(paths.visits(cells[0]) | paths.visits(cells[1]))
    return {"no_fly": [list(c) for c in cells]}, keep


def _max_length(paths: Paths, best: int):
    if paths.length[best] <= paths.length.min() + 1e-9:
        return None
    budget = 0.5 * (paths.length[best] + paths.length.min())
    return {"max_path_length": float(budget)}, paths.length <= budget


def _max_hover(paths: Paths, best: int):
    if paths.hovers[best] == 0:
        return None
    h = int(paths.hovers[best]) - 1
    return {"max_hover_steps": h}, paths.hovers <= h


def _all_four(paths: Paths, best: int):
    """Loose budgets on all four at once; the cell on the optimum makes them bind."""
    k = int(np.argmin(paths.capacity[best]))
    q = float(np.quantile(paths.capacity[:, k], 0.25))
    budget = float(np.median(paths.length))
    h = int(np.median(paths.hovers))
    cell = tuple(paths.xy[best, 2])
    options = {
        "min_rate": {k: q},
        "max_path_length": budget,
        "max_hover_steps": h,
        "no_fly": [list(cell)],
    }
    keep = (
        (paths.capacity[:, k] >= q)
        & (paths.length <= budget)
        & (paths.hovers <= h)
        & ~paths.visits(cell)
    )
    return options, keep


@pytest.mark.parametrize(
    "pick", [_min_rate, _no_fly, _max_length, _max_hover, _all_four], ids=lambda f: f.__name__
)
@pytest.mark.parametrize("warm_start", ["dp", None], ids=["dp-start", "cold"])
@pytest.mark.one_fast
def test_side_constraint_equals_brute_force(pick, warm_start: str | None) -> None:
    sc, paths, options, keep = _binding_case(pick)
    value = paths.value("pf")
    res = trajopt.solve(sc, "mip", "pf", T_TINY, warm_start=warm_start, **options)
    assert res.status is Status.OPTIMAL
    assert_equal_opt(res.objective, float(value[keep].max()))
    assert keep[path_index(paths, res.waypoints)], "the MIP's path breaks the constraint"
    if warm_start is None:
        assert res.stats["warm_start"] == "off" and res.stats["arcs_eliminated"] == 0
    elif pick is _min_rate:
        # The free DP's path breaks the floor, which the DP cannot hold: the labelled DP's
        # path is the start, optimal, and the MIP keeps its arcs alone.
        assert res.stats["warm_start"] == "labelled DP path passed as MIP start"
        assert res.stats["labels_status"] == "optimal"
        assert res.stats["n_arcs"] - res.stats["arcs_eliminated"] == N_TINY
    elif pick is not _all_four:
        # The DP holds zones and budgets: its path is the start, and prunes the arcs of a
        # programme with budget rows (a zone alone leaves a pure flow, left whole).
        assert res.stats["warm_start"] == "DP path passed as MIP start"
        assert (res.stats["arcs_eliminated"] > 0) is (pick is not _no_fly)


def test_no_fly_off_the_optimum_keeps_the_dp_start() -> None:
    sc, paths = tiny(3)
    value = paths.value("sum")
    best = int(np.argmax(value))
    spare = [(x, y) for x in (0.0, 300.0) for y in (0.0, 300.0)]
    cell = next(c for c in spare[1:3] if not paths.visits(c)[best])
    res = trajopt.solve(sc, "mip", "sum", T_TINY, no_fly=[cell])
    assert res.stats["warm_start"] == "DP path passed as MIP start"
    assert_equal_opt(res.objective, float(value[~paths.visits(cell)].max()))


# ---------------------------------------------------------------- long-term PF
@pytest.mark.parametrize("seed", [4, 5])
def test_pf_longterm_within_its_gap_of_brute_force(seed: int) -> None:
    sc, paths = tiny(seed, n_ue=10)
    lt = paths.longterm()
    best = float(lt.max())
    res = trajopt.solve(sc, "mip", "pf", T_TINY, longterm="pf_longterm", n_tangents=48)
    assert res.ok and res.evaluation is not None
    st = res.stats
    exact = res.evaluation.longterm["pf_longterm"]
    assert st["longterm_exact"] == pytest.approx(exact, rel=TOL["objective_rel"])
    assert exact == pytest.approx(lt[path_index(paths, res.waypoints)], rel=TOL["objective_rel"])
    slack = TOL["mip_dp_rel"] * abs(best)
    # A feasible path cannot beat the optimum; the MILP (outer approximation) bounds it above.
    assert exact <= best + slack
    assert st["longterm_upper_bound"] >= best - slack
    assert best - exact <= st["longterm_certified_gap"] + slack
    # The per-step PF DP, evaluated on the long-term objective, for comparison.
    dp = trajopt.solve(sc, "dp", "pf", T_TINY)
    assert st["dp_longterm_exact"] == pytest.approx(
        dp.evaluation.longterm["pf_longterm"], rel=TOL["objective_rel"]
    )
    assert st["dp_longterm_exact"] <= best + slack


def test_pf_longterm_gap_shrinks_with_tangents() -> None:
    sc, paths = tiny(6, n_ue=10)
    best = float(paths.longterm().max())
    gaps = []
    for j in (3, 64):
        res = trajopt.solve(sc, "mip", "pf", T_TINY, longterm="pf_longterm", n_tangents=j)
        gaps.append(res.stats["longterm_upper_bound"] - best)
    assert gaps[0] > gaps[1] >= -TOL["mip_dp_rel"] * abs(best)


# ---------------------------------------------------------------- infeasible, relaxation
@pytest.mark.parametrize(
    "options",
    [
        {"max_path_length": 300.0},  # start -> destination is 424 m
        {"min_rate": {0: 50.0}},
        {"no_fly": [[300.0, 300.0]]},  # the destination itself
        {"no_fly": [[200.0, 0.0], [200.0, 100.0], [200.0, 200.0], [200.0, 300.0]]},  # a wall
    ],
    ids=["length", "rate", "destination", "wall"],
)
def test_infeasible_side_constraints_give_infeasible(options: dict) -> None:
    sc, _ = tiny(0)
    res = trajopt.solve(sc, "mip", "pf", T_TINY, **options)
    assert res.status is Status.INFEASIBLE
    assert not res.ok and res.waypoints is None and res.objective is None


def test_lp_relaxation_report() -> None:
    """Integral for the pure flow; for QoS rows, it bounds the MIP and says when it is not
    (cold: from the DP, the labelled DP leaves the MIP one path, whose relaxation is it)."""
    sc, paths = tiny(7)
    pure = trajopt.solve(sc, "mip", "pf", T_TINY)
    assert pure.stats["lp_relaxation_integral"] is True
    assert pure.stats["lp_relaxation_value"] == pytest.approx(
        pure.stats["mip_value"], rel=TOL["mip_dp_rel"]
    )
    fractional = 0
    value = paths.value("pf")
    for k in range(sc.n_ue):
        q = float(np.quantile(paths.capacity[:, k], 0.9))
        res = trajopt.solve(sc, "mip", "pf", T_TINY, min_rate={k: q}, warm_start=None)
        st = res.stats
        assert_equal_opt(res.objective, float(value[paths.capacity[:, k] >= q].max()))
        assert st["lp_relaxation_value"] >= st["mip_value"] - TOL["mip_dp_rel"] * abs(
            st["mip_value"]
        )
        if not st["lp_relaxation_integral"]:
            fractional += 1
            assert st["lp_relaxation_max_fractionality"] > 1e-6
    assert fractional > 0, "no QoS case had a fractional relaxation: the report is untested"


# ---------------------------------------------------------------- backends, options
def test_unknown_solver_lists_valid_ones() -> None:
    with pytest.raises(UnknownNameError, match="HIGHS"):
        get_mip_solver("NO_SUCH_SOLVER")
    sc, _ = tiny(0)
    with pytest.raises(TrajoptError, match=r"valid: .*HIGHS"):
        trajopt.solve(sc, "mip", "pf", T_TINY, solver="NO_SUCH_SOLVER")


@pytest.mark.parametrize("name", sorted(set(MIP_SOLVERS) - {"HIGHS"}))
def test_other_installed_backends_agree(name: str) -> None:
    sc, paths = tiny(8)
    res = trajopt.solve(sc, "mip", "sum", T_TINY, solver=name, max_hover_steps=1)
    assert res.status is Status.OPTIMAL
    assert_equal_opt(res.objective, float(paths.value("sum")[paths.hovers <= 1].max()))
    if not get_mip_solver(name).takes_mip_start:
        assert "takes no MIP start" in res.stats["warm_start"]


def test_min_rate_accepts_json_string_keys() -> None:
    sc, paths = tiny(2)
    q = float(np.quantile(paths.capacity[:, 3], 0.8))
    res = trajopt.solve(sc, "mip", "pf", T_TINY, min_rate={"3": q})
    assert_equal_opt(res.objective, float(paths.value("pf")[paths.capacity[:, 3] >= q].max()))


def test_warm_start_reported_and_optional() -> None:
    sc, _ = tiny(9)
    on = trajopt.solve(sc, "mip", "p5", T_TINY)
    off = trajopt.solve(sc, "mip", "p5", T_TINY, warm_start=None)
    assert on.stats["mip_start_passed"] is True and off.stats["warm_start"] == "off"
    assert_equal_opt(on.objective, off.objective)


@pytest.mark.parametrize(
    ("options", "error"),
    [
        ({"min_rate": {99: 0.1}}, TrajoptError),
        ({"min_rate": {"x": 0.1}}, TrajoptError),
        ({"min_rate": {0: -1.0}}, TrajoptError),
        ({"min_rate": [0.1]}, TrajoptError),
        ({"no_fly": "500, 500"}, TrajoptError),
        ({"no_fly": [[0.0]]}, TrajoptError),
        ({"no_fly": [[1e308, 1.0]]}, TrajoptError),  # off the flight square
        ({"max_path_length": 0.0}, TrajoptError),
        ({"max_path_length": -1.0}, TrajoptError),
        ({"max_path_length": float("nan")}, TrajoptError),
        ({"max_hover_steps": 1.5}, TrajoptError),
        ({"longterm": "nope"}, UnknownNameError),
        ({"longterm": "pf_longterm", "n_tangents": 1}, TrajoptError),
        ({"time_limit": 0.0}, TrajoptError),
    ],
)
def test_bad_options_raise_naming_the_field(options: dict, error: type) -> None:
    sc, _ = tiny(0)
    field = next(iter(options)) if "n_tangents" not in options else "n_tangents"
    with pytest.raises(error, match=field):
        run_mip(Problem(sc, T_TINY, "pf"), **options)


def test_formulation_cache_is_keyed_on_shape() -> None:
    """Cold (no elimination of arcs, which keys a formulation on the arcs it keeps)."""
    sc, _ = tiny(0)
    formulation_for.cache_clear()
    kw = {"warm_start": None}
    a = trajopt.solve(sc, "mip", "pf", T_TINY, max_hover_steps=2, **kw)
    b = trajopt.solve(
        sc.replace(ue=sc.ue[::-1].copy()), "mip", "pf", T_TINY, max_hover_steps=0, **kw
    )
    c = trajopt.solve(sc, "mip", "pf", T_TINY + 8.0, **kw)
    assert a.stats["formulation_cached"] is False
    assert b.stats["formulation_cached"] is True  # same shape, other network and budget
    assert c.stats["formulation_cached"] is False  # other N
    assert b.stats["hover_steps"] == 0


@pytest.mark.slow
def test_library_prints_nothing_on_stdout() -> None:
    """HiGHS's copyright banner (printed from C++ by a process's first solver) is silenced."""
    import subprocess
    import sys

    code = (
        "import trajopt; sc = trajopt.make_scenario(0, n_mbs=2, n_ue=10); "
        "r = trajopt.solve(sc, 'mip', 'pf', 160.0); assert r.ok"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == ""


# ---------------------------------------------------------------- time limit
def _calls(monkeypatch) -> list[dict]:
    """Record the keyword arguments of every solver call :func:`run_mip` makes."""
    import trajopt.methods.mip as mip_method

    seen: list[dict] = []
    real = mip_method.solve_cvxpy

    def spy(problem, backend, **kw):
        seen.append({"mixed_integer": problem.is_mixed_integer(), **kw})
        return real(problem, backend, **kw)

    monkeypatch.setattr(mip_method, "solve_cvxpy", spy)
    return seen


def test_default_time_limits_and_no_limit() -> None:
    from trajopt.methods.mip import DEFAULT_TIME_LIMIT_S, LONGTERM_TIME_LIMIT_S

    sc, _ = tiny(0, n_ue=10)
    per_step = trajopt.solve(sc, "mip", "pf", T_TINY)
    longterm = trajopt.solve(sc, "mip", "pf", T_TINY, longterm="pf_longterm")
    unlimited = trajopt.solve(sc, "mip", "pf", T_TINY, time_limit=math.inf)
    assert per_step.stats["time_limit_s"] == DEFAULT_TIME_LIMIT_S
    assert longterm.stats["time_limit_s"] == LONGTERM_TIME_LIMIT_S
    assert unlimited.stats["time_limit_s"] is None and unlimited.status is Status.OPTIMAL


def test_one_deadline_shared_by_the_relaxation_and_the_mip(monkeypatch) -> None:
    """Every call gets the same absolute deadline; the relaxation a share of what is left."""
    from trajopt.methods.mip import RELAXATION_SHARE

    calls = _calls(monkeypatch)
    sc, _ = tiny(0, n_ue=10)
    res = trajopt.solve(sc, "mip", "pf", T_TINY, time_limit=50.0, min_rate={0: 0.0})
    assert res.status is Status.OPTIMAL
    lp, mip = calls
    assert not lp["mixed_integer"] and mip["mixed_integer"]
    assert lp["deadline"] == mip["deadline"]
    assert lp["time_limit"] <= RELAXATION_SHARE * 50.0


def test_a_relaxation_that_does_not_finish_goes_on_to_the_mip(monkeypatch) -> None:
    """A stalled relaxation (HiGHS's unknown status) is reported, not waited on."""
    import trajopt.methods.mip as mip_method
    from trajopt.solvers.cvxpy_backend import BackendResult

    real = mip_method.solve_cvxpy

    def stalled(problem, backend, **kw):
        if not problem.is_mixed_integer():
            return BackendResult(Status.SOLVER_ERROR, "UNKNOWN", None, 0.0)
        return real(problem, backend, **kw)

    monkeypatch.setattr(mip_method, "solve_cvxpy", stalled)
    sc, paths = tiny(3)
    res = trajopt.solve(sc, "mip", "pf", T_TINY, max_hover_steps=1)
    assert res.status is Status.OPTIMAL
    assert_equal_opt(res.objective, float(paths.value("pf")[paths.hovers <= 1].max()))
    assert "went on to the MIP" in res.stats["lp_relaxation_note"]
    assert res.stats["lp_relaxation_value"] is None


@pytest.mark.slow
def test_time_limit_bounds_the_whole_solve() -> None:
    """The long-term MILP at paper scale takes minutes; with ``time_limit=T`` it returns
    by ``T`` plus the work after the last solver call, with its incumbent.

    The one wall-time assertion of the suite. It checks a promise of the interface, not
    a speed: the limit bounds the whole call (relaxation, MIP and compilation), where a
    limit per solver call let the same request run for twice ``T`` and more. The margin
    (5 s) is the work outside the solvers (evaluating the path, CVXPY's inversion),
    generous on a loaded machine.
    """
    limit = 5.0
    problem = Problem(reference_scenario(), 240.0, "pf")
    t0 = time.perf_counter()
    sol = run_mip(problem, longterm="pf_longterm", time_limit=limit)
    wall = time.perf_counter() - t0
    assert wall <= limit + 5.0
    assert sol.status is Status.USER_LIMIT and sol.waypoints is not None
    assert "time limit" in sol.message and sol.stats["incumbent"] in ("mip", "dp")
    assert sol.stats["longterm_exact"] >= sol.stats["dp_longterm_exact"] - 1e-9


# ---------------------------------------------------------------- checks before solving
def test_best_mean_is_each_ues_best_path_by_brute_force() -> None:
    sc, paths = tiny(4)
    grid = Grid.from_scenario(sc)
    rates = Channel(sc).rates(grid.nodes)
    start, dest = grid.index_of(sc.start), grid.index_of(sc.destination)
    arcs = ArcSet.build(grid, N_TINY, start, dest)
    np.testing.assert_allclose(arcs.best_mean(rates), paths.capacity.max(axis=0), rtol=1e-12)
    cell = (100.0, 200.0)
    keep = ~paths.visits(cell)
    fenced = ArcSet.build(grid, N_TINY, start, dest, GridCut.of([grid.index_of(cell)]))
    np.testing.assert_allclose(
        fenced.best_mean(rates), paths.capacity[keep].max(axis=0), rtol=1e-12
    )


def test_unreachable_qos_target_is_refused_before_solving(monkeypatch) -> None:
    calls = _calls(monkeypatch)
    sc, paths = tiny(5)
    best = paths.capacity.max(axis=0)
    res = trajopt.solve(sc, "mip", "pf", T_TINY, min_rate={2: 1.01 * best[2], 4: 0.5 * best[4]})
    assert res.status is Status.INFEASIBLE and res.raw_status == "presolve"
    assert calls == [], "an infeasible request on its face reaches no solver"
    (reason,) = res.stats["infeasible_because"]
    assert reason.startswith("min_rate") and "UE 2 asks" in reason and "UE 4" not in reason
    assert f"its best is {best[2]:.4g}" in reason and reason in res.message
    assert res.stats["min_rate_best_achievable"][2] == pytest.approx(best[2], rel=1e-12)
    # Just below the best: solved, and met.
    ok = trajopt.solve(sc, "mip", "pf", T_TINY, min_rate={2: (1 - 1e-6) * best[2]})
    assert ok.status is Status.OPTIMAL
    assert ok.stats["min_rate_achieved"][2] >= (1 - 1e-6) * best[2] * (1 - 1e-9)


def test_unreachable_qos_names_the_no_fly_nodes_when_they_are_the_cause() -> None:
    sc, paths = tiny(5)
    k = 2
    best = int(np.argmax(paths.capacity[:, k]))
    cell = tuple(paths.xy[best, 1]) if paths.pos[best, 1].any() else tuple(paths.xy[best, 2])
    fenced = paths.capacity[~paths.visits(cell), k].max()
    q = 0.5 * (fenced + paths.capacity[best, k])
    assert fenced < q < paths.capacity[best, k]
    res = trajopt.solve(sc, "mip", "pf", T_TINY, min_rate={k: q}, no_fly=[list(cell)])
    assert res.status is Status.INFEASIBLE and res.raw_status == "presolve"
    assert "without the no-fly zones" in res.message and "avoiding the no-fly zones" in res.message


def test_walk_lengths_by_brute_force() -> None:
    sc, paths = tiny(0)
    grid = Grid.from_scenario(sc)
    start, dest = grid.index_of(sc.start), grid.index_of(sc.destination)
    for cells in ([], [(100.0, 100.0), (200.0, 200.0)]):
        forbidden = [grid.index_of(c) for c in cells]
        keep = np.ones(len(paths.pos), dtype=bool)
        for c in cells:
            keep &= ~paths.visits(c)
        walks = WalkCosts.build(grid, N_TINY, start, dest, GridCut.of(forbidden))
        moves = N_TINY - paths.hovers
        for m in range(N_TINY + 1):
            sel = keep & (moves == m)
            want = paths.length[sel].min() if sel.any() else math.inf
            assert walks.least[m] == pytest.approx(want, rel=1e-12)


@pytest.mark.parametrize(
    ("options", "words"),
    [
        ({"max_path_length": 400.0}, ["max_path_length(metres=400) is shorter", "424.264 m"]),
        (
            {"max_path_length": 430.0, "no_fly": [[100.0, 100.0]]},
            [
                "max_path_length(metres=430) is below the least path length of any path of 5",
                "avoiding the no-fly zones",
                "without the no-fly zones 424.3 m would do",
            ],
        ),
        (
            {"max_path_length": 450.0, "max_hover_steps": 0},
            ["conflict", "at least 5 moves", "at most 3 moves", "at least 2 steps"],
        ),
    ],
    ids=["length", "length-no-fly", "length-and-hover"],
)
def test_budgets_no_path_keeps_are_refused_with_the_closed_form(
    options: dict, words: list[str], monkeypatch
) -> None:
    calls = _calls(monkeypatch)
    sc, paths = tiny(0)
    keep = paths.length <= options["max_path_length"]
    keep &= paths.hovers <= options.get("max_hover_steps", N_TINY)
    for c in options.get("no_fly", []):
        keep &= ~paths.visits(tuple(c))
    assert not keep.any(), "the case must be infeasible"
    res = trajopt.solve(sc, "mip", "pf", T_TINY, **options)
    assert res.status is Status.INFEASIBLE and res.raw_status == "presolve" and calls == []
    for w in words:
        assert w in res.message


@pytest.mark.parametrize(
    ("n_steps", "cells", "words"),
    [
        (N_TINY, [[200.0, y] for y in (0.0, 100.0, 200.0, 300.0)], "cut the start off"),
        (3, [[100.0, 100.0]], "takes 4 moves, more than the N = 3 steps"),
    ],
    ids=["wall", "detour"],
)
def test_no_path_says_why(n_steps: int, cells: list, words: str) -> None:
    sc, _ = tiny(0)
    res = trajopt.solve(sc, "mip", "pf", n_steps * 8.0, no_fly=cells)
    assert res.status is Status.INFEASIBLE and res.raw_status == "no_path"
    assert res.stats["infeasible_because"] == [res.message.removeprefix("infeasible: ")]
    assert words in res.message
    # called directly, without the front door's closed forms: the MIP's own say
    sol = run_mip(Problem(sc, n_steps * 8.0), no_fly=cells)
    assert sol.status is Status.INFEASIBLE and words in sol.message


@pytest.mark.parametrize(("cell", "what"), [((300.0, 300.0), "destination"), ((0.0, 0.0), "start")])
def test_a_no_fly_point_on_an_endpoint_says_so(cell: tuple, what: str) -> None:
    sc, _ = tiny(0)
    res = trajopt.solve(sc, "mip", "pf", T_TINY, no_fly=[cell])
    assert res.status is Status.INFEASIBLE and res.raw_status == "presolve"
    assert f"covers the {what}" in res.message
    sol = run_mip(Problem(sc, T_TINY), no_fly=[cell])  # the MIP's own check
    assert sol.raw_status == "no_path" and f"the {what} ({cell[0]:g}, {cell[1]:g}) lies in" in (
        sol.message
    )


# ---------------------------------------------------------------- diagnosis
def test_infeasible_relaxation_ends_the_solve_and_is_diagnosed(monkeypatch) -> None:
    """A budget of exactly the shortest path: every path in the relaxation is a shortest
    one, so a QoS target above what those give makes the relaxation infeasible."""
    calls = _calls(monkeypatch)
    sc, paths = tiny(6)
    budget = 300.0 * math.sqrt(2.0)
    short = paths.length <= budget * (1 + 1e-9)
    k = int(np.argmax(paths.capacity.max(axis=0) - paths.capacity[short].max(axis=0)))
    q = 0.5 * (paths.capacity[short, k].max() + paths.capacity[:, k].max())
    res = trajopt.solve(sc, "mip", "pf", T_TINY, min_rate={k: q}, max_path_length=budget)
    assert res.status is Status.INFEASIBLE and res.raw_status == "lp_relaxation_infeasible"
    assert res.stats["infeasible_proved_by"] == "the LP relaxation"
    assert calls[0]["mixed_integer"] is False
    # The MIP itself is not solved: the only mixed-integer calls are the diagnosis'.
    assert all(c.get("feasibility") for c in calls if c["mixed_integer"])
    d = res.stats["diagnosis"]
    lab = labels(sc, {"min_rate": {k: q}, "max_path_length": budget})
    assert d == {f"without {lab['min_rate']}": "feasible",
                 f"without {lab['max_path_length']}": "feasible"}  # fmt: skip
    because = res.stats["infeasible_because"]
    assert f"dropping {lab['min_rate']} or {lab['max_path_length']} makes it feasible" in because
    assert any(f"UE {k}" in b and f"with {lab['max_path_length']}" in b for b in because)
    assert all(b in res.message for b in because)


def _jointly_unreachable(paths: Paths) -> tuple[int, int, float, float] | None:
    """Two UEs, each with a target some path meets, that no path meets together."""
    cap = paths.capacity
    for a, b in itertools.combinations(range(cap.shape[1]), 2):
        qa, qb = 0.98 * cap[:, a].max(), 0.98 * cap[:, b].max()
        if not np.any((cap[:, a] >= qa) & (cap[:, b] >= qb)):
            return a, b, float(qa), float(qb)
    return None


def test_diagnosis_names_targets_reachable_alone_but_not_together() -> None:
    sc, paths = tiny(7)
    a, b, qa, qb = _jointly_unreachable(paths)
    res = trajopt.solve(sc, "mip", "pf", T_TINY, min_rate={a: qa, b: qb})
    assert res.status is Status.INFEASIBLE
    # Each target alone is met by the UE's best path: no re-solve needed to say so.
    label = labels(sc, {"min_rate": {a: qa, b: qb}})["min_rate"]
    assert res.stats["diagnosis"] == {f"without {label}": "feasible"}
    assert any(
        "reachable alone" in r and "not all of them" in r for r in res.stats["infeasible_because"]
    )


def test_diagnosis_of_the_qos_and_the_budgets_by_brute_force() -> None:
    """Each family dropped in turn; the verdicts are those of enumeration."""
    sc, paths = tiny(8)
    a, b, qa, qb = _jointly_unreachable(paths)
    options = {"min_rate": {a: qa, b: qb}, "max_hover_steps": 3, "no_fly": [[100.0, 200.0]]}
    keep = {
        "min_rate": (paths.capacity[:, a] >= qa) & (paths.capacity[:, b] >= qb),
        "max_hover_steps": paths.hovers <= 3,
        "no_fly": ~paths.visits((100.0, 200.0)),
    }
    assert not np.all(list(keep.values()), axis=0).any()
    res = trajopt.solve(sc, "mip", "pf", T_TINY, **options)
    assert res.status is Status.INFEASIBLE
    lab = labels(sc, options)
    for family in keep:
        others = np.all([v for f, v in keep.items() if f != family], axis=0)
        want = "feasible" if others.any() else "infeasible"
        assert res.stats["diagnosis"][f"without {lab[family]}"] == want, family
    budgets = keep["max_hover_steps"] & keep["no_fly"]
    for k, q in ((a, qa), (b, qb)):
        want = "feasible" if (budgets & (paths.capacity[:, k] >= q)).any() else "infeasible"
        assert res.stats["diagnosis"][f"UE {k} alone"] == want


# ---------------------------------------------------------------- log and solver options
@pytest.mark.slow
def test_verbose_shows_the_highs_log() -> None:
    import subprocess
    import sys

    code = (
        "import trajopt; sc = trajopt.make_scenario(0, n_mbs=2, n_ue=10); "
        "r = trajopt.solve(sc, 'mip', 'pf', 160.0, verbose=True); assert r.ok"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    assert "HiGHS" in proc.stdout and "Solving" in proc.stdout
    assert "CVXPY" not in proc.stdout  # the solver's log, not CVXPY's compilation log


def test_solver_options_reach_the_solver() -> None:
    sc, _ = tiny(0, n_ue=10)
    res = trajopt.solve(
        sc, "mip", "pf", T_TINY, max_hover_steps=1, solver_options={"simplex_iteration_limit": 0}
    )
    assert res.stats["lp_relaxation_status"] == "user_limit"
    assert "time limit" not in res.message  # a solver limit, not the deadline


@pytest.mark.parametrize(
    ("options", "words"),
    [
        ({"no_such_option": 1}, "does not take no_such_option"),
        ({"presolve": "sometimes"}, "does not take presolve"),
        ({"time_limit": 5.0}, "use time_limit="),
        ({"mip_start": {}}, "set by trajopt"),
        ([("presolve", "on")], "must be a mapping"),
    ],
)
def test_bad_solver_options_are_bad_input(options, words: str) -> None:
    sc, _ = tiny(0)
    with pytest.raises(TrajoptError, match=re.escape(words)):
        trajopt.solve(sc, "mip", "pf", T_TINY, solver_options=options)


# ---------------------------------------------------------------- command line
def test_cli_prints_the_diagnosis_and_n(capsys) -> None:
    from trajopt.cli import main

    code = main(
        ["solve", "--method", "mip", "--no-fly", "[[500, 500]]", "--min-rate", '{"3": 0.1}',
         "--max-path-length", "1600", "--max-hover-steps", "2", "--longterm", "pf_longterm",
         "--time-limit", "60"]
    )  # fmt: skip
    captured = capsys.readouterr()
    out, err = captured.out, captured.err
    assert code == 1
    assert "N = 30" in out and "N = None" not in out
    assert "status        infeasible" in out
    # the diagnosis on stderr, the summary alone on stdout
    assert "because" not in out and "conflict" not in out
    assert (
        "trajopt: infeasible because max_path_length(metres=1600) and max_hover_steps = 2 "
        "conflict" in err
    )


def test_cli_time_limit_inf_verbose_and_solver_option(tmp_path, capfd) -> None:
    from trajopt.cli import main

    sc, _ = tiny(0, n_ue=10)
    path = tmp_path / "tiny.json"
    sc.to_json(path)
    args = ["solve", str(path), "--T", str(T_TINY), "--method", "mip"]
    assert main([*args, "--time-limit", "inf", "--solver-option", "presolve=on"]) == 0
    assert "status        optimal" in capfd.readouterr().out
    assert main([*args, "--verbose"]) == 0
    assert "HiGHS" in capfd.readouterr().out
    assert main([*args, "--solver-option", "no_such_option=1"]) == 2
    assert "no_such_option" in capfd.readouterr().err


def test_no_time_left_for_the_mip_returns_the_dp_path() -> None:
    """At the deadline before any solver ran, the DP path (a feasible incumbent) comes back."""
    sc, paths = tiny(1)
    res = trajopt.solve(sc, "mip", "pf", T_TINY, time_limit=1e-9)
    assert res.status is Status.USER_LIMIT and res.ok
    assert res.stats["incumbent"] == "dp" and "DP path" in res.message
    assert_equal_opt(res.objective, float(paths.value("pf").max()))  # the DP's optimum
    # The DP path breaks a QoS floor: the labelled DP's path (optimal) is the incumbent;
    # without the DP there is none to return.
    best = int(np.argmax(paths.value("pf")))
    k = int(np.argmax(paths.capacity.max(axis=0) - paths.capacity[best]))
    q = 0.5 * (paths.capacity[best, k] + paths.capacity[:, k].max())
    assert q > paths.capacity[best, k]
    res = trajopt.solve(sc, "mip", "pf", T_TINY, time_limit=1e-9, min_rate={k: q})
    assert res.status is Status.USER_LIMIT and res.ok and res.stats["incumbent"] == "dp"
    assert_equal_opt(res.objective, float(paths.value("pf")[paths.capacity[:, k] >= q].max()))
    res = trajopt.solve(sc, "mip", "pf", T_TINY, time_limit=1e-9, min_rate={k: q},
                        warm_start=None)  # fmt: skip
    assert res.status is Status.USER_LIMIT and not res.ok
    assert "before finding a feasible path" in res.message
