"""The MIP over the grid x altitude levels equals the 3D DP."""

from __future__ import annotations

import numpy as np
import pytest
from problems import TINY_ZONES, reference_scenario, tiny_grid_scenario
from tolerances import TOL

import trajopt
from trajopt.errors import TrajoptError
from trajopt.formulations.altitude_grid import altitude_grid_problem
from trajopt.problem.problem import Problem
from trajopt.status import Status

TINY_ALT = {"min": 80, "max": 160, "vz_max": 2.5, "spacing": 20}


@pytest.mark.parametrize(("seed", "objective", "n_steps"),
                         [(0, "pf", 3), (1, "sum", 4), (2, "p5", 4), (3, "pf", 5)])  # fmt: skip
def test_mip_equals_the_dp_on_tiny_3d_grids(seed: int, objective: str, n_steps: int) -> None:
    sc = tiny_grid_scenario(seed, n_nodes=3, altitude=TINY_ALT, h_uav=120.0)
    prob = Problem(sc, n_steps * sc.delta, objective)
    dp = trajopt.solve(prob, "dp")
    mip = trajopt.solve(prob, "mip")
    assert mip.ok and mip.waypoints.shape == (n_steps + 1, 3)
    assert mip.objective == pytest.approx(dp.objective, rel=TOL["mip_dp_rel"])
    assert mip.stats["n_states"] == 9 * 5
    # its path is one of the grid's: every step a grid move and a level change within V_z
    ap = altitude_grid_problem(prob)
    steps = np.diff(mip.waypoints, axis=0)
    assert np.all(np.abs(steps[:, 2]) <= ap.grid.reach * 20.0)
    assert np.all(np.hypot(steps[:, 0], steps[:, 1]) <= sc.v_max * sc.delta)


@pytest.mark.parametrize("zone", TINY_ZONES.values(), ids=TINY_ZONES.keys())
def test_mip_with_a_no_fly_zone_equals_the_dp_on_a_tiny_3d_grid(zone: trajopt.NoFly) -> None:
    sc = tiny_grid_scenario(0, n_nodes=3, altitude=TINY_ALT, h_uav=120.0)
    prob = Problem(sc, 4 * sc.delta, "pf", constraints=(zone,))
    dp = trajopt.solve(prob, "dp")  # equal to brute force (test_altitude_dp)
    mip = trajopt.solve(prob, "mip")
    free = trajopt.solve(Problem(sc, 4 * sc.delta, "pf"), "mip")
    assert mip.ok and mip.verdicts[0].satisfied and mip.waypoints.shape == (5, 3)
    assert mip.objective == pytest.approx(dp.objective, rel=TOL["mip_dp_rel"])
    assert mip.objective < free.objective  # the zone binds


@pytest.mark.parametrize(
    ("zone", "budget"), [(None, 290.0), (TINY_ZONES["two diagonals, no node"], 345.0)]
)
def test_mip_with_a_3d_path_budget_equals_the_dp(zone: trajopt.NoFly | None, budget: float) -> None:
    sc = tiny_grid_scenario(0, n_nodes=3, altitude=TINY_ALT, h_uav=120.0)
    cons = (trajopt.MaxPathLength(budget), *([zone] if zone else []))
    prob = Problem(sc, 3 * sc.delta, "pf", constraints=cons)
    dp = trajopt.solve(prob, "dp")  # equal to brute force (test_altitude_dp)
    mip = trajopt.solve(prob, "mip")
    free = trajopt.solve(Problem(sc, 3 * sc.delta, "pf", constraints=cons[1:]), "mip")
    assert mip.ok and all(v.satisfied for v in mip.verdicts)
    assert mip.objective == pytest.approx(dp.objective, rel=TOL["mip_dp_rel"])
    assert mip.objective < free.objective  # the budget binds


def test_mip_with_a_no_fly_zone_across_every_path_is_infeasible_with_altitude() -> None:
    sc = tiny_grid_scenario(0, n_nodes=3, altitude=TINY_ALT, h_uav=120.0)
    wall = trajopt.NoFly(polygon=[(-50.0, 40.0), (250.0, 40.0), (250.0, 60.0), (-50.0, 60.0)])
    for method in ("mip", "dp"):
        res = trajopt.solve(sc, method, "pf", 4 * sc.delta, constraints=[wall])
        assert res.status is Status.INFEASIBLE and "clear of the no-fly zones" in res.message


def test_mip_refuses_what_it_cannot_hold_with_altitude() -> None:
    sc = tiny_grid_scenario(0, n_nodes=3, altitude=TINY_ALT, h_uav=120.0)
    with pytest.raises(TrajoptError, match="max_hover_steps cannot be held with the height"):
        trajopt.solve(sc, "mip", "pf", 24.0, max_hover_steps=1)


@pytest.mark.slow
def test_mip_equals_the_dp_on_the_paper_grid_at_eight_levels() -> None:
    sc = reference_scenario(altitude={"min": 60, "max": 200, "vz_max": 5, "spacing": 20})
    dp = trajopt.solve(sc, "dp", "pf", 240.0)
    mip = trajopt.solve(sc, "mip", "pf", 240.0)
    assert mip.ok and mip.objective == pytest.approx(dp.objective, rel=TOL["mip_dp_rel"])
