"""The joint OCP of a fleet (``method="ocp"`` with ``uavs``): never below its grid start on
the exact ``J``, the separation and every UAV's limits kept as flown (sampled here, finite
differences every 0.01 s), the result's shapes, zones and energy budgets for every UAV, what
it refuses, and one UAV unchanged."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest
from problems import random_scenario, reference_scenario
from test_dp_coordinate import FIVE
from test_ocp import _flown_fd
from tolerances import TOL

import trajopt
from trajopt.formulations.ocp.fleet import separation_radius
from trajopt.formulations.ocp.side import OCPContext
from trajopt.methods import METHODS, support_matrix
from trajopt.motion.energy import energy
from trajopt.motion.fleet_flight import FleetFlight
from trajopt.motion.vehicles import get_vehicle
from trajopt.problem.constraints import EnergyBudget, MinRate, NoFly
from trajopt.util.limits import estimate_request

T, H = 96.0, 4.0  # 12 steps of 8 s, 24 intervals: cheap


def fleet(n_uav: int, **kw: object) -> trajopt.Scenario:
    return random_scenario(2, n_ue=20, uavs=FIVE[:n_uav], separation=120.0, **kw)


def sampled_separation(traj: FleetFlight, dt: float = 0.1) -> float:
    """The least distance [m] between any two UAVs, every ``dt`` seconds."""
    pos = traj.sample(np.arange(0.0, traj.T + dt / 2, dt))
    return min(float(np.min(np.hypot(*(pos[:, a] - pos[:, b]).T)))
               for a in range(pos.shape[1]) for b in range(a + 1, pos.shape[1]))  # fmt: skip


def check_flown(res: trajopt.Result, sc: trajopt.Scenario) -> None:
    """The separation every 0.1 s and each UAV's limits by finite differences every 0.01 s."""
    assert res.ok, res.message
    traj = res.trajectory
    assert isinstance(traj, FleetFlight)
    least = sampled_separation(traj)
    assert least >= sc.separation - TOL["separation_abs_m"]
    assert res.stats["separation"]["satisfied"]  # its verdict samples every 0.01 s
    assert res.stats["separation"]["min_distance_m"] <= least + TOL["separation_abs_m"]
    tol = 1.0 + TOL["flown_fd_rel"]
    for u, flight in enumerate(traj.members):
        fd = _flown_fd("double-integrator", flight)
        v_max = sc.v_max if sc.uavs[u].v_max is None else sc.uavs[u].v_max
        assert fd["speed"] <= v_max * tol and fd["accel"] <= sc.a_max * tol, (u, fd)
        assert res.stats["kinematics"][u]["within"] == {
            k: True for k in res.stats["kinematics"][u]["within"]
        }


@pytest.fixture(scope="module")
def two() -> trajopt.Result:
    """The joint OCP of two crossing UAVs, free."""
    return trajopt.solve(fleet(2), "ocp", "pf", T, h=H)


@pytest.mark.parametrize("n_uav", [2, 3])
def test_the_joint_ocp_never_ends_below_its_grid_start(n_uav: int, two: trajopt.Result) -> None:
    sc = fleet(n_uav)
    res = two if n_uav == 2 else trajopt.solve(sc, "ocp", "pf", T, h=H)
    grid = trajopt.solve(sc, "dp" if n_uav == 2 else "dp-coordinate", "pf", T)
    assert res.stats["start"] == ("dp" if n_uav == 2 else "dp-coordinate")
    assert res.stats["start_objective"] == pytest.approx(grid.objective, rel=TOL["objective_rel"])
    assert res.objective >= grid.objective - TOL["dp_value_abs"]
    assert not res.stats["kept_start"]  # the flight itself, not the start handed back
    check_flown(res, sc)
    # shapes: (N+1, U, 2) waypoints, the flight at t_i; (len(t), U, 2) samples
    assert res.waypoints.shape == (13, n_uav, 2)
    np.testing.assert_allclose(res.waypoints, res.trajectory.sample(np.arange(13) * 8.0),
                               atol=1e-9)  # fmt: skip
    assert res.trajectory.sample([0.5, 1.5, 2.5]).shape == (3, n_uav, 2)
    np.testing.assert_allclose(res.waypoints[0], [u.start for u in sc.uavs], atol=1e-9)


def test_a_fleet_flight_is_saved_and_read_back_exactly(two: trajopt.Result, tmp_path: Path) -> None:
    path = tmp_path / "fleet.json"
    two.save(path)
    back = trajopt.load_result(path)
    t = np.linspace(0.0, T, 97)
    assert isinstance(back.trajectory, FleetFlight) and back.objective == two.objective
    assert np.array_equal(back.trajectory.sample(t), two.trajectory.sample(t))
    again = pickle.loads(pickle.dumps(two.trajectory))
    assert np.array_equal(again.sample(t), two.trajectory.sample(t))


def test_a_binding_separation_is_kept_between_the_nodes() -> None:
    """Two UAVs swapping ends along one line must pass each other 300 m apart."""
    uavs = [{"start": [200, 500], "destination": [800, 500]},
            {"start": [800, 500], "destination": [200, 500]}]  # fmt: skip
    sc = random_scenario(5, n_ue=20, uavs=uavs, separation=300.0)
    res = trajopt.solve(sc, "ocp", "sum", T, h=H)
    check_flown(res, sc)
    assert res.stats["separation"]["min_distance_m"] < 310.0  # it binds
    assert res.objective >= res.stats["start_objective"] - TOL["dp_value_abs"]


def test_the_rows_radius_covers_the_flight_between_them() -> None:
    """``rho`` is what the chord argument needs: about 0.9 m above ``d_sep`` for the double
    integrator at 17.7 m/s and one row every 0.5 s, and it grows with the spacing."""
    sc = reference_scenario()
    veh = get_vehicle("double-integrator")
    ctx = OCPContext(sc, veh, "multiple-shooting", 240.0, 2.0, 120, None, None)
    rho = separation_radius(ctx, ctx, 50.0, 0.5)
    bulge, chord = 2 * sc.a_max * 0.25 / 8, 2 * ctx.speed * 0.5
    assert rho**2 - chord**2 / 4 >= (50.0 + bulge) ** 2
    assert 50.8 < rho < 51.0 and separation_radius(ctx, ctx, 50.0, 1.0) > rho


def test_zones_and_energy_budgets_hold_for_every_uav(two: trajopt.Result) -> None:
    """A disc both crossing UAVs fly through when free, and a budget below what each spends
    free: both kept by every UAV as flown, each UAV judged alone too."""
    sc = fleet(2)
    zone = NoFly(center=(500.0, 500.0), radius=100.0)
    free = two
    model = EnergyBudget(1.0).model
    spent = [energy(f, model) for f in free.trajectory.members]
    one = sc.replace(uavs=())
    budget = EnergyBudget(0.995 * min(spent))  # binds on both UAVs
    res = trajopt.solve(sc, "ocp", "pf", T, h=H, constraints=[zone, budget])
    check_flown(res, sc)
    assert res.constraints_ok, [v.to_dict() for v in res.verdicts]
    assert not zone.check(trajopt.Problem(sc, T, "pf"), free.trajectory).satisfied
    for flight in res.trajectory.members:  # each UAV, judged alone
        alone = trajopt.Problem(one, T, "pf", [zone, budget])
        assert all(c.check(alone, flight).satisfied for c in alone.constraints)


def test_the_support_matrix_is_what_the_method_does() -> None:
    m = METHODS["ocp"]
    assert support_matrix()["ocp"]["uavs"] == f"1 to {m.max_uavs}" == "1 to 16"
    sixteen = [{"start": [60.0 * i, 0.0], "destination": [60.0 * i, 1000.0]} for i in range(16)]
    assert m.refusal(trajopt.Problem(reference_scenario(uavs=sixteen), 240.0, "pf")) is None
    floors = trajopt.Problem(fleet(2), T, "pf", [MinRate(0.01, (0,))])
    assert "with several UAVs" in m.refusal(floors)
    with pytest.raises(trajopt.TrajoptError, match=r"with several UAVs; methods that can: none$"):
        trajopt.solve(fleet(2), "ocp", "pf", T, constraints=[MinRate(0.01, (0,))])
    with pytest.raises(trajopt.TrajoptError, match="couples its UAVs"):
        trajopt.solve(fleet(2), "ocp", "pf", T, h=H, solver="fatrop")
    # its request estimate grows with the fleet (U^2 per point, as the fleet's NLP's)
    one = estimate_request(reference_scenario(), 240.0, "ocp")
    five = estimate_request(reference_scenario(uavs=FIVE), 240.0, "ocp")
    assert five.seconds > 20 * one.seconds and "x 5 UAVs" in five.detail


def test_one_uav_is_the_one_uav_ocp_bit_for_bit() -> None:
    """A list of one UAV is the one-UAV form: the same programme and numbers exactly."""
    one = random_scenario(2, n_ue=20)
    listed = random_scenario(2, n_ue=20, uavs=[{"start": list(one.start),
                                                "destination": list(one.destination)}])  # fmt: skip
    a = trajopt.solve(one, "ocp", "pf", T, h=H)
    b = trajopt.solve(listed, "ocp", "pf", T, h=H)
    assert a.waypoints.shape == (13, 2) and a.objective == b.objective
    assert np.array_equal(a.waypoints, b.waypoints)
    assert a.evaluation.objective_continuous == b.evaluation.objective_continuous
