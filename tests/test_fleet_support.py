"""The support matrix says what a fleet takes (its ``fleets`` column), and the methods do
what it says: every objective and constraint it lists for fleets is solved, every other is
refused before solving, naming it; the comparison's fleet rows are those methods'."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

import trajopt
from trajopt.compare.presets import COMPARE_METHODS, fleet_default_methods, fleet_methods
from trajopt.methods import METHODS, support_matrix

#: Two UAVs flying parallel, 1 km apart, on a coarse grid (200 m nodes, 16 s steps, N = 6):
#: the cheapest fleet every fleet method takes.
T = 96.0
N_UE = 4
UAVS = [
    {"start": [0.0, 0.0], "destination": [0.0, 1000.0]},
    {"start": [1000.0, 0.0], "destination": [1000.0, 1000.0]},
]
GRID = {"grid_spacing": 200.0, "flight_square": (-200.0, 1200.0), "delta": 16.0}
#: The continuous methods stop after one iteration: what is checked is that they take the
#: problem, not where they end.
OPTIONS: dict[str, dict[str, Any]] = {
    "ipopt": {"max_iter": 1},
    "ocp": {"max_iter": 1},
    "sca": {"max_iter": 1},
}


def _fleet() -> trajopt.Scenario:
    return trajopt.make_scenario(0, n_mbs=2, n_ue=N_UE, uavs=UAVS, **GRID)


def _objectives() -> dict[str, Any]:
    """One objective of every kind the matrix distinguishes."""
    return {
        "pf": "pf",
        "sum": "sum",
        "p5": "p5",
        "weighted_pf": trajopt.weighted_pf(np.ones(N_UE)),
        "additive": trajopt.Objective("least", lambda r: r.min(axis=-1), "the least rate"),
        "smooth": trajopt.Objective(
            "total", lambda r: r.sum(axis=-1), "the sum", smooth=lambda rates, xp: xp.sum1(rates)
        ),
        "penalised": trajopt.energy_penalised("pf", 1e-4),
    }


def _declared(cell: str, kind: str) -> bool:
    """Whether the ``fleets`` cell ``"objectives; constraints"`` lists objective ``kind``."""
    names = [n.strip() for n in cell.split(";")[0].split(",")]
    if kind == "penalised":  # no fleet takes an energy penalty (the column's rule)
        return False
    if "any additive" in names:
        return True
    return kind in names or (kind == "smooth" and "any smooth" in names)


FLEET_METHODS = [name for name, row in support_matrix().items() if row["fleets"] != "-"]


def test_the_fleets_column_is_the_registry() -> None:
    matrix = support_matrix()
    for name, m in METHODS.items():
        assert (matrix[name]["fleets"] == "-") == (m.max_uavs == 1)
    assert FLEET_METHODS == ["dp", "dp-coordinate", "ipopt", "ocp", "sca"]
    assert matrix["ipopt"]["fleets"] == "pf, sum, any smooth; energy_budget, no_fly; altitude"
    assert "p5" in matrix["ipopt"]["objectives"]  # one UAV's NLP takes it, a fleet's does not


def test_a_fleets_comparison_rows_run_methods_that_fly_fleets() -> None:
    """Every comparison row marked to fly a fleet runs a method whose ``fleets`` cell says
    it does, and every such method has a default row (the joint OCP's included)."""
    rows = fleet_methods()
    assert {COMPARE_METHODS[r].method for r in rows} == set(FLEET_METHODS)
    assert {COMPARE_METHODS[r].method for r in fleet_default_methods()} == set(FLEET_METHODS)
    assert {"ocp", "ocp-ms"} <= set(rows) and "ocp-ms" not in fleet_default_methods()


@pytest.mark.parametrize("method", FLEET_METHODS)
def test_a_fleet_method_takes_what_the_matrix_says(method: str) -> None:
    sc = _fleet()
    cell = support_matrix()[method]["fleets"]
    for kind, objective in _objectives().items():
        if _declared(cell, kind):
            res = trajopt.solve(sc, method, objective, T, **OPTIONS.get(method, {}))
            assert res.waypoints is not None and res.waypoints.shape == (7, 2, 2), (kind, res)
        else:
            with pytest.raises(
                trajopt.TrajoptError, match=r"cannot honour the (energy-penalised )?objective"
            ):
                trajopt.solve(sc, method, objective, T, **OPTIONS.get(method, {}))


@pytest.mark.parametrize("method", FLEET_METHODS)
def test_a_fleet_method_refuses_the_constraints_the_matrix_leaves_out(method: str) -> None:
    sc = _fleet()
    listed = {c.strip() for c in support_matrix()[method]["fleets"].split(";")[1].split(",")}
    constraints = {
        "no_fly": trajopt.NoFly(center=(500.0, 500.0), radius=100.0),
        "min_rate": trajopt.MinRate(1e-6),
        "energy_budget": trajopt.EnergyBudget(1e9),
        "max_path_length": trajopt.MaxPathLength(1e9),
    }
    for kind, c in constraints.items():
        if kind in listed:
            continue  # taken: tests/test_fleet_constraints.py solves them
        with pytest.raises(trajopt.TrajoptError, match=rf"cannot honour the constraint {kind}"):
            trajopt.solve(sc, method, "pf", T, constraints=[c], **OPTIONS.get(method, {}))
