"""The fleet's SCA (``method="sca"`` with ``uavs``): never below its grid start, its accepted
iterates rising in the exact objective, the separation kept as flown (sampled every 0.05 s
here) through the linearised planes, whose restriction is checked on its own against
sampled relative paths, and what it refuses."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from problems import random_scenario
from test_dp_coordinate import FIVE
from test_fleet_nlp import check_flown
from tolerances import TOL

import trajopt
from trajopt.formulations.fleet_sca import separation_planes
from trajopt.motion.energy import energy


@pytest.mark.parametrize(
    ("n_uav", "model"), [(2, "second"), pytest.param(3, "first", marks=pytest.mark.slow)]
)
def test_the_fleet_sca_never_ends_below_its_grid_start(n_uav: int, model: str) -> None:
    sc = random_scenario(n_uav, n_ue=40, uavs=FIVE[:n_uav], separation=120.0)
    res = trajopt.solve(sc, "sca", "pf", 160.0, model=model)
    start = trajopt.solve(sc, "dp" if n_uav == 2 else "dp-coordinate", "pf", 160.0)
    assert res.objective >= start.objective - TOL["dp_value_abs"]
    assert res.stats["gain_over_start"] > 0  # it moves
    accepted = [h["exact"] for h in res.stats["history"] if h["accepted"]]
    assert all(b >= a for a, b in itertools.pairwise([start.objective, *accepted]))
    check_flown(res, sc, 160.0)


@pytest.mark.parametrize("seed", range(5))
def test_the_planes_keep_every_point_of_their_sub_interval(seed: int) -> None:
    """Each plane's offsets bound ``n . p`` from below on its whole sub-interval, and at
    least by the sub-interval's least distance: a point keeping the separation is feasible,
    and any point on the planes' right side keeps it (|p| >= n . p)."""
    rng = np.random.default_rng(seed)
    rel = rng.uniform(-300.0, 300.0, (6, 2))
    m = 4
    n, off0, off1 = separation_planes(rel, m)
    assert np.allclose(np.hypot(n[:, 0], n[:, 1]), 1.0)
    tau = np.linspace(0.0, 1.0, 201)
    for k in range(n.shape[0]):
        i, j = divmod(k, m)
        a = rel[i] + (j / m) * (rel[i + 1] - rel[i])
        b = rel[i] + ((j + 1) / m) * (rel[i + 1] - rel[i])
        pts = a + tau[:, None] * (b - a)
        proj = pts @ n[k]
        assert np.all(proj >= min(off0[k], off1[k]) - 1e-9)
        e = b - a  # the origin's projection onto the segment: its least distance
        c = a + np.clip(-(a @ e) / (e @ e), 0.0, 1.0) * e
        least = float(np.hypot(*c))
        assert min(off0[k], off1[k]) >= least - 1e-9
        assert least <= float(np.min(np.hypot(pts[:, 0], pts[:, 1]))) + 1e-9


def test_what_the_fleet_sca_refuses() -> None:
    sc = random_scenario(1, n_ue=30, uavs=FIVE[:2], separation=100.0)
    with pytest.raises(
        trajopt.TrajoptError, match=r"formulation = 'ocp' is an option of one UAV's SCA"
    ):
        trajopt.solve(sc, "sca", "pf", 160.0, formulation="ocp")
    line = trajopt.solve(sc, "sca", "pf", 160.0, warm_start="line")  # the lines cross
    assert line.status is trajopt.Status.SOLVER_ERROR and "does not keep it" in line.message


def test_the_fleet_sca_keeps_an_energy_budget_for_each_uav() -> None:
    """A budget the grid start keeps and the free SCA breaks (UAV 1): kept by every UAV as
    flown, never below the start; a budget the start breaks is refused, naming the UAVs."""
    sc = random_scenario(2, n_ue=40, uavs=FIVE[:2], separation=120.0)
    model = trajopt.EnergyBudget(1.0).model
    start = trajopt.solve(sc, "dp", "pf", 160.0)
    free = trajopt.solve(sc, "sca", "pf", 160.0)
    budget = trajopt.EnergyBudget(1.0001 * max(energy(m, model) for m in start.trajectory.members))
    assert max(energy(m, model) for m in free.trajectory.members) > budget.joules  # it binds
    res = trajopt.solve(sc, "sca", "pf", 160.0, constraints=[budget])
    assert res.ok and res.verdicts[0].satisfied and res.verdicts[0].details["uav"] in (0, 1)
    for m in res.trajectory.members:
        assert energy(m, model) <= budget.joules * (1 + 1e-9)
    assert res.objective >= start.objective - TOL["dp_value_abs"]
    check_flown(res, sc, 160.0)
    tight = trajopt.EnergyBudget(0.999 * min(energy(m, model) for m in start.trajectory.members))
    out = trajopt.solve(sc, "sca", "pf", 160.0, constraints=[tight])
    assert out.status is trajopt.Status.SOLVER_ERROR and "budget of UAV(s) 0, 1" in out.message
