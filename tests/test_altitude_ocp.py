"""The OCP with the height a state: every limit kept as flown (horizontal speed and
acceleration, climb rate, height range) by finite differences of its flight sampled finely,
never below its 3D-DP Bezier start, the fixed-height OCP's objective where the height cannot
change, and one-line refusals of what it does not take."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from problems import tiny_grid_scenario
from tolerances import TOL

import trajopt
from trajopt.compare import compare
from trajopt.compare.altitude_figure import altitude_figure
from trajopt.compare.presets import COMPARE_METHODS
from trajopt.errors import TrajoptError
from trajopt.formulations.ocp import build
from trajopt.formulations.ocp.altitude import build_altitude
from trajopt.formulations.smoothing import TAU_SCALE
from trajopt.formulations.surrogates import smooth_objective
from trajopt.motion.altitude_ocp import AltitudeOCPTrajectory
from trajopt.motion.bezier import BezierTrajectory
from trajopt.motion.kinematics import LIMITS_RTOL
from trajopt.result import trajectory_from_dict

TINY_ALT = {"min": 80, "max": 160, "vz_max": 2.5, "spacing": 20}
#: A short mission on a coarse control grid: 12 intervals.
T, H = 48.0, 4.0


def _tiny(**alt: float) -> trajopt.Scenario:
    return tiny_grid_scenario(0, n_nodes=4, altitude={**TINY_ALT, **alt}, h_uav=120.0)


@pytest.fixture(scope="module", params=["multiple-shooting", "trapezoidal"])
def flight(request: pytest.FixtureRequest) -> tuple[trajopt.Scenario, trajopt.Result]:
    sc = _tiny()
    return sc, trajopt.solve(sc, "ocp", "pf", T, h=H, transcription=request.param)


def test_the_altitude_ocp_keeps_every_limit_as_flown(flight: tuple) -> None:
    sc, res = flight
    assert res.ok and res.waypoints.shape == (round(T / sc.delta) + 1, 3)
    dt = 0.01
    t = np.linspace(0.0, T, round(T / dt) + 1)
    r = res.trajectory.sample(t)
    assert r.shape == (t.size, 3)
    v = np.diff(r, axis=0) / dt  # chords: the mean velocity over each sample step
    a = np.diff(v, axis=0) / dt
    slack, over = 1.0 + TOL["flown_fd_rel"], TOL["altitude_height_abs_m"]
    assert np.hypot(v[:, 0], v[:, 1]).max() <= sc.v_max * (1.0 + LIMITS_RTOL)
    assert np.abs(v[:, 2]).max() <= TINY_ALT["vz_max"] * (1.0 + LIMITS_RTOL)
    assert np.hypot(a[:, 0], a[:, 1]).max() <= sc.a_max * slack
    assert TINY_ALT["min"] - over <= r[:, 2].min() and r[:, 2].max() <= TINY_ALT["max"] + over
    ends = [[0.0, 0.0, 120.0], [300.0, 300.0, 120.0]]
    assert np.allclose(r[[0, -1]], ends, rtol=0.0, atol=TOL["ocp_endpoint_abs_m"])
    # the height is a decision here: the flight leaves h_uav for the lowest heights
    assert r[:, 2].min() < 100.0
    kin = res.stats["kinematics"]
    assert all(kin["within"].values()) and all(res.stats["within_limits"].values())
    again = trajectory_from_dict(res.trajectory.to_dict())
    assert np.array_equal(again.sample(t), r)


def test_the_altitude_ocp_never_ends_below_its_3d_dp_bezier_start(flight: tuple) -> None:
    sc, res = flight
    dp = trajopt.solve(sc, "dp", "pf", T)
    assert dp.waypoints.shape[1] == 3
    bezier = BezierTrajectory(dp.waypoints, T)
    start = trajopt.evaluate(sc, bezier, "pf", T=T).objective_continuous
    assert res.stats["start_blend"] == 1.0 and res.stats["start_within_limits"]
    assert res.stats["start_value"] == pytest.approx(start, rel=TOL["objective_rel"])
    assert res.evaluation.objective_continuous >= start * (1.0 - TOL["objective_rel"])


def test_at_h_uav_the_programme_is_the_fixed_height_one(flight: tuple) -> None:
    """The planar OCP's answer flown at h_uav: the same surrogate and the same horizontal
    defects and limit rows in the programme with the height a state (its own rows besides)."""
    sc, res = flight
    kind = res.stats["transcription"]
    fixed = trajopt.solve(sc.replace(altitude=None), "ocp", "pf", T, h=H, transcription=kind)
    smooth = smooth_objective(fixed.problem.objective_fn)
    flat = build(sc.replace(altitude=None), T, smooth, transcription=kind, h=H)
    tall = build_altitude(sc, T, smooth, H, False, kind)
    st, u = fixed.trajectory.states, fixed.trajectory.controls
    x2 = flat.pack(st, u)
    x3 = tall.pack(np.column_stack([st[:, :2], np.full(st.shape[0], 120.0), st[:, 2:],
                                    np.zeros(st.shape[0])]),
                   np.column_stack([u, np.zeros(u.shape[0])]))  # fmt: skip
    for beta in (0.5, 8.0):
        v2 = flat.surrogate_value(x2, flat.params(beta, TAU_SCALE / beta))
        v3 = tall.surrogate_value(x3, tall.params(beta, TAU_SCALE / beta))
        assert v3 == pytest.approx(v2, rel=TOL["closed_form_rel"])

    def rows(pr: object, x: np.ndarray) -> np.ndarray:
        g = ca.Function("g", [pr.nlp["x"], pr.nlp["p"]], [pr.nlp["g"]])
        return np.asarray(g(x, pr.params(8.0, TAU_SCALE / 8.0))).ravel()

    g2, g3, n = rows(flat, x2), rows(tall, x3), flat.n
    if kind == "multiple-shooting":  # stage by stage: the gaps, then the rows
        g2, g3 = g2.reshape(n, -1), g3.reshape(n, -1)
        k = g2.shape[1] - 4
        pairs = [(g3[:, [0, 1, 3, 4]], g2[:, :4]), (g3[:, 6 : 6 + k], g2[:, 4:])]
        own = [g3[:, [2, 5]], g3[:, 6 + k :]]
    else:  # the defects, the interval rows, the last node's
        d2, d3 = g2[: 4 * n].reshape(n, 4), g3[: 6 * n].reshape(n, 6)
        r2, r3 = g2[4 * n : -2].reshape(n, -1), g3[6 * n : -2].reshape(n, -1)
        k = r2.shape[1]
        pairs = [(d3[:, [0, 1, 3, 4]], d2), (r3[:, :k], r2), (g3[-2:], g2[-2:])]
        own = [d3[:, [2, 5]], r3[:, k:]]
    for a, b in pairs:  # O(1) rows, the same operations but for the order
        assert np.allclose(a, b, rtol=0.0, atol=TOL["closed_form_rel"])
    assert np.all(own[0] == 0.0) and np.all(own[1] < 0.0)


def test_a_dip_below_the_range_between_two_nodes_within_it_breaks_a_row(flight: tuple) -> None:
    """The height is a quadratic between the nodes: the rows must refuse one that dips below
    ``min`` while both its nodes lie inside, and pass the same flight held level."""
    sc, res = flight
    kind = res.stats["transcription"]
    tall = build_altitude(sc, T, smooth_objective(res.problem.objective_fn), H, False, kind)
    n, low = tall.n, TINY_ALT["min"] + 0.5
    t = np.arange(n + 1) * H
    line = np.outer(t / T, [300.0, 300.0])
    states = np.column_stack([line, np.full(n + 1, low), np.full((n + 1, 2), 300.0 / T),
                              np.zeros(n + 1)])  # fmt: skip
    controls = np.zeros((tall.ix_control.shape[0], 3))
    ineq = ~np.asarray(tall.equality)

    def rows(st: np.ndarray, u: np.ndarray) -> np.ndarray:
        g = ca.Function("g", [tall.nlp["x"], tall.nlp["p"]], [tall.nlp["g"]])
        return np.asarray(g(tall.pack(st, u), tall.params(8.0, TAU_SCALE / 8.0))).ravel()[ineq]

    assert rows(states, controls).max() < 0.0
    k = 5  # h = low - 2 tau + tau^2 / 2 on interval k: back at low at its end, min - 1.5 m between
    states[k, 5] = -2.0
    controls[k : k + 2 if kind == "trapezoidal" else k + 1, 2] = 1.0
    flown = AltitudeOCPTrajectory(T, H, sc.delta, states, controls, kind)
    tau = np.linspace(0.0, H, 81)
    h = flown.sample(k * H + tau[:-1])[:, 2]
    assert h.min() == pytest.approx(TINY_ALT["min"] - 1.5) and h[0] == low
    assert flown.sample([(k + 1) * H - 1e-9])[0, 2] == pytest.approx(low)
    assert rows(states, controls).max() > 0.0


def test_where_the_height_cannot_change_it_is_the_fixed_height_ocp() -> None:
    sc = _tiny(vz_max=1e-6)  # 24 micrometres at most over the mission: the height is fixed
    fixed = trajopt.solve(sc.replace(altitude=None), "ocp", "pf", T, h=H, betas=[8.0])
    res = trajopt.solve(sc, "ocp", "pf", T, h=H, warm_start=fixed, betas=[8.0])
    assert res.ok and fixed.ok and res.stats["start"] == "trajectory"
    most = sc.altitude.vz_max * T / 2 * (1.0 + LIMITS_RTOL)  # down and back up at V_z
    assert np.abs(res.waypoints[:, 2] - 120.0).max() <= most
    rel = abs(res.objective - fixed.objective) / abs(fixed.objective)
    assert rel <= TOL["altitude_ocp_fixed_rel"]


def test_a_run_whose_stages_all_end_below_its_start_returns_the_start() -> None:
    """From the planar OCP's answer (its best stage at beta = 2) the sharper stages end a hair
    below it on the exact continuous metric, as do the safeguards: the start is returned."""
    sc = _tiny(vz_max=1e-6)
    fixed = trajopt.solve(sc.replace(altitude=None), "ocp", "pf", T, h=H)
    res = trajopt.solve(sc, "ocp", "pf", T, h=H, warm_start=fixed)
    start = res.stats["start_value"]
    assert start == pytest.approx(fixed.evaluation.objective_continuous, rel=TOL["objective_rel"])
    stages = [st["exact"] for st in res.stats["stages"]]
    assert len(stages) > 3 and max(stages) < start  # the continuation and its safeguards ran
    assert res.stats["kept_start"] and res.status is trajopt.Status.FEASIBLE
    assert res.evaluation.objective_continuous == pytest.approx(start, rel=TOL["objective_rel"])
    assert np.allclose(res.waypoints[:, :2], fixed.waypoints, rtol=0.0, atol=TOL["position_abs"])


@pytest.mark.parametrize(
    ("options", "what"),
    [
        ({"vehicle": "unicycle"}, "vehicle='unicycle' \\(a planar model\\)"),
        ({"transcription": "hermite-simpson"}, "transcription='hermite-simpson'"),
        ({"solver": "fatrop"}, "a stage-wise backend \\(.*\\)"),
    ],
)
def test_what_the_altitude_ocp_does_not_take_is_refused_naming_what_works(
    options: dict, what: str
) -> None:
    works = "vehicle='double-integrator' with transcription='multiple-shooting' or 'trapezoidal'"
    with pytest.raises(TrajoptError, match=rf"cannot honour {what} with altitude.*{works}"):
        trajopt.solve(_tiny(), "ocp", "pf", T, h=H, **options)


def test_the_support_matrix_and_compare_take_the_altitude_ocp() -> None:
    import matplotlib.pyplot as plt

    assert trajopt.support_matrix()["ocp"]["altitude"] == "yes"
    comp = compare(_tiny(), T=T, methods=["ocp", "ocp-ms"])
    for name in ("ocp", "ocp-ms"):
        res = comp.results[name]
        assert res.ok and res.trajectory.kind == COMPARE_METHODS[name].options["transcription"]
        assert all(res.stats["kinematics"]["within"].values())
    fig = altitude_figure(comp, {"ocp": "C0", "ocp-ms": "C1"})
    drawn = [ln.get_label() for ln in fig.axes[0].lines]
    assert "ocp" in drawn and "ocp-ms" in drawn
    plt.close(fig)
