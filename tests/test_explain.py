"""``trajopt.explain``, the teaching API of the notebooks, against independent computations.

Each function is checked against what it stands for, computed another way: the grid's size
and rewards from the scenario and ``trajopt.rate_matrix``, the value function against the
Bellman equation written as a gather and against ``trajopt.solve``, the arc graph against
its definition and a SciPy LP, the surrogate against the exact objective, the built
programme against the surrogate.
"""

from __future__ import annotations

import inspect
import math
import subprocess
import sys

import numpy as np
import pytest

import trajopt
from trajopt import explain


@pytest.fixture(scope="module")
def sc() -> trajopt.Scenario:
    return trajopt.make_scenario(seed=0)


@pytest.fixture(scope="module")
def tiny() -> trajopt.Scenario:
    """A 5 x 5 grid over [0, 400]^2 m, 2 MBSs, 8 UEs (notebook 2's brute-force case)."""
    return trajopt.make_scenario(
        seed=1,
        n_mbs=2,
        n_ue=8,
        ue_square=(0.0, 400.0),
        flight_square=(0.0, 400.0),
        destination=(400.0, 400.0),
    )


def test_import_is_light_and_public() -> None:
    code = (
        "import sys, trajopt\n"
        "assert trajopt.explain is sys.modules['trajopt.compare.explain']\n"
        "print([m for m in ('casadi', 'cvxpy') if m in sys.modules])\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
    assert "explain" in trajopt.__all__


def test_arguments_after_the_scenario_are_keywords_in_one_order() -> None:
    """Every function of the teaching API that takes a scenario takes it first and alone by
    position, then everything by keyword, ``objective`` before ``T`` (the order of
    ``trajopt.solve``), so that ``grid(sc, 240.0, "pf")`` cannot silently swap them."""
    solve_order = [
        p for p in inspect.signature(trajopt.solve).parameters if p in ("objective", "T")
    ]
    assert solve_order == ["objective", "T"]
    checked = []
    for name in explain.__all__:
        fn = getattr(explain, name)
        if not inspect.isfunction(fn):
            continue
        params = list(inspect.signature(fn).parameters.values())
        if not params or params[0].name != "scenario":
            continue
        checked.append(name)
        assert params[0].kind is params[0].POSITIONAL_OR_KEYWORD, name
        rest = params[1:]
        assert all(p.kind is p.KEYWORD_ONLY for p in rest), (name, [str(p) for p in rest])
        names = [p.name for p in rest]
        shared = [n for n in names if n in ("objective", "T")]
        assert shared == sorted(shared, key=solve_order.index), (name, names)  # objective, T
        assert names[: len(shared)] == shared, (name, names)  # and before the rest
    assert {"grid", "value_function", "arc_graph", "surrogate", "transcription"} <= set(checked)
    sc = trajopt.make_scenario(seed=0)
    with pytest.raises(TypeError):
        explain.grid(sc, 240.0, "pf")  # type: ignore[misc]


@pytest.mark.parametrize("spacing", [None, 100.0, 50.0])
def test_grid_size_positions_and_rewards(sc: trajopt.Scenario, spacing: float | None) -> None:
    g = explain.grid(sc, objective="pf", T=240.0, spacing=spacing)
    h = sc.grid_spacing if spacing is None else spacing
    side = 1200.0 / h + 1  # flight square [-100, 1100]^2 m
    assert g.n_nodes == side**2 and g.n == side and g.spacing == h
    assert g.nodes.shape == (g.n_nodes, 2)
    np.testing.assert_array_equal(g.nodes[g.start], sc.start)
    np.testing.assert_array_equal(g.nodes[g.destination], sc.destination)
    assert g.n_steps == round(240.0 / sc.delta)
    np.testing.assert_allclose(
        g.rewards, trajopt.OBJECTIVES["pf"](trajopt.rate_matrix(sc, g.nodes)), rtol=1e-12
    )
    # Moves: hover first, every move within V_max delta, and every one that fits is there.
    np.testing.assert_array_equal(g.moves[0], [0.0, 0.0])
    lengths = np.hypot(*g.moves.T)
    assert np.all(lengths <= sc.v_max * sc.delta * (1 + 1e-12))
    k = int(sc.v_max * sc.delta // h) + 1
    cand = [(dx, dy) for dx in range(-k, k + 1) for dy in range(-k, k + 1)]
    n_fit = sum(h * math.hypot(dx, dy) <= sc.v_max * sc.delta for dx, dy in cand)
    assert g.n_moves == n_fit
    assert not g.nodes.flags.writeable and not g.rewards.flags.writeable


def test_grid_neighbours_are_the_moves(tiny: trajopt.Scenario) -> None:
    g = explain.grid(tiny, T=48.0)
    target = g.nodes[:, None, :] + g.moves[None, :, :]  # (G, A, 2)
    lo, hi = tiny.flight_square
    inside = np.all((target >= lo - 1e-9) & (target <= hi + 1e-9), axis=2)
    assert np.array_equal(g.neighbours < g.n_nodes, inside)
    np.testing.assert_allclose(g.nodes[g.neighbours[inside]], target[inside], atol=1e-9)


def test_value_function_matches_solve_and_bellman(sc: trajopt.Scenario) -> None:
    values, path = explain.value_function(sc, objective="pf", T=240.0)
    g = explain.grid(sc, objective="pf", T=240.0)
    res = trajopt.solve(sc, "dp", "pf", 240.0)
    assert values.shape == (g.n_steps + 1, g.n_nodes) and path.shape == (g.n_steps + 1,)
    assert values[0, g.start] == res.stats["dp_value"]
    assert math.isclose(values[0, g.start], res.objective, rel_tol=1e-9)
    np.testing.assert_array_equal(g.nodes[path], res.waypoints)
    # The Bellman equation, written as a (G, A) gather over the neighbours table.
    padded = np.concatenate([values, np.full((values.shape[0], 1), -np.inf)], axis=1)
    for i in range(g.n_steps):
        best = padded[i + 1][g.neighbours].max(axis=1)
        np.testing.assert_array_equal(values[i], g.rewards + best)
    assert values[-1, g.destination] == 0.0
    assert np.all(np.isneginf(np.delete(values[-1], g.destination)))
    # The path collects the optimum.
    assert math.isclose(g.rewards[path[:-1]].sum(), values[0, g.start], rel_tol=1e-12)


def test_value_function_equals_brute_force(tiny: trajopt.Scenario) -> None:
    import itertools

    n = 4
    values, _ = explain.value_function(tiny, objective="sum", T=n * tiny.delta)
    g = explain.grid(tiny, objective="sum", T=n * tiny.delta)
    nb = np.vstack([g.neighbours, np.full((1, g.n_moves), g.n_nodes)])
    seqs = np.array(list(itertools.product(range(g.n_moves), repeat=n)))
    paths = np.empty((len(seqs), n + 1), dtype=int)
    paths[:, 0] = g.start
    for i in range(n):
        paths[:, i + 1] = nb[paths[:, i], seqs[:, i]]
    paths = paths[paths[:, -1] == g.destination]
    best = g.rewards[paths[:, :n]].sum(axis=1).max()
    assert math.isclose(values[0, g.start], best, rel_tol=1e-12)


def test_arc_graph_structure_and_lp(tiny: trajopt.Scenario) -> None:
    from scipy.optimize import linprog

    T = 7 * tiny.delta
    arcs = explain.arc_graph(tiny, objective="pf", T=T)
    g = explain.grid(tiny, objective="pf", T=T)
    values, path = explain.value_function(tiny, objective="pf", T=T)
    n = g.n_steps
    assert arcs.n_full == n * int(np.count_nonzero(g.neighbours < g.n_nodes))
    assert 0 < arcs.n_arcs < arcs.n_full
    np.testing.assert_array_equal(arcs.head, g.neighbours[arcs.tail, arcs.move])
    np.testing.assert_array_equal(arcs.weights, g.rewards[arcs.tail])
    np.testing.assert_allclose(arcs.length, np.hypot(*g.moves[arcs.move].T))
    np.testing.assert_array_equal(arcs.hover, arcs.move == 0)
    d = arcs.incidence.toarray()
    assert d.shape == (arcs.n_waypoints, arcs.n_arcs)
    assert np.all((d == 1).sum(axis=0) == 1) and np.all((d == -1).sum(axis=0) == 1)
    assert arcs.rhs.sum() == 0 and set(np.unique(arcs.rhs)) == {-1.0, 0.0, 1.0}
    # Every arc of the DP's path survives pruning.
    on_path = {(i, int(path[i]), int(path[i + 1])) for i in range(n)}
    have = set(zip(arcs.step.tolist(), arcs.tail.tolist(), arcs.head.tolist(), strict=True))
    assert on_path <= have
    # The LP relaxation is the longest path: the DP's optimum.
    lp = linprog(-arcs.weights, A_eq=d, b_eq=arcs.rhs, bounds=(0.0, 1.0), method="highs")
    assert lp.status == 0
    assert math.isclose(-lp.fun, values[0, g.start], rel_tol=1e-9)
    np.testing.assert_array_equal(np.asarray(arcs.visits.sum(axis=0)).ravel(), 1.0)


def _margin_db(sc: trajopt.Scenario, pts: np.ndarray) -> np.ndarray:
    """Smallest |UAV power - strongest MBS power| [dB] over the users, per position."""
    ch = trajopt.channel_for(sc)
    s_best = ch.s_mbs.max(axis=1)
    return np.min(np.abs(10 * np.log10(ch.uav_power(pts) / s_best)), axis=1)


@pytest.mark.parametrize("objective", ["pf", "sum"])
def test_surrogate_tends_to_the_exact_objective(sc: trajopt.Scenario, objective: str) -> None:
    rng = np.random.default_rng(3)
    pts = rng.uniform(-100.0, 1100.0, size=(400, 2))
    pts = pts[_margin_db(sc, pts) > 1.0][:100]  # away from association ties
    assert len(pts) >= 50
    exact = trajopt.OBJECTIVES[objective](trajopt.rate_matrix(sc, pts))
    f = explain.surrogate(sc, objective=objective, beta=64.0)
    np.testing.assert_allclose(f(pts), exact, rtol=1e-9, atol=1e-9)
    # Softer is further away, on average.
    err = [
        np.abs(explain.surrogate(sc, objective=objective, beta=b)(pts) - exact).mean()
        for b in (1, 4)
    ]
    assert err[0] > err[1] > 1e-6


def test_surrogate_p5_is_the_cvar_below_the_percentile(sc: trajopt.Scenario) -> None:
    rng = np.random.default_rng(4)
    pts = rng.uniform(0.0, 1000.0, size=(300, 2))
    pts = pts[_margin_db(sc, pts) > 1.0][:60]
    rates = trajopt.rate_matrix(sc, pts)
    got = explain.surrogate(sc, objective="p5", beta=64.0)(pts)
    # CVaR at 5 % with t at the percentile, softplus temperature 0.01 / 64 [bps/Hz].
    t = trajopt.OBJECTIVES["p5"](rates)
    cvar = t - np.maximum(t[:, None] - rates, 0.0).sum(axis=1) / (0.05 * sc.n_ue)
    # The softplus lies above the hinge by at most tau ln 2 per user: a bracket.
    tau = 0.01 / 64.0
    assert np.all(got <= cvar + 1e-12)
    assert np.all(got >= cvar - tau * math.log(2.0) / 0.05 - 1e-12)
    assert np.all(got <= t + 1e-12)


def test_surrogate_input_checks(sc: trajopt.Scenario) -> None:
    f = explain.surrogate(sc, objective="pf")
    assert f(np.zeros((0, 2))).shape == (0,)
    assert f([500.0, 500.0]).shape == (1,)
    with pytest.raises(trajopt.TrajoptError):
        f(np.zeros((3, 3)))
    with pytest.raises(trajopt.TrajoptError):
        explain.surrogate(sc, objective="pf", beta=0.0)
    with pytest.raises(trajopt.TrajoptError):
        explain.surrogate(sc, objective="nope")


@pytest.mark.parametrize(
    ("name", "builder"), [("direct", "_build"), ("shooting", "_build_shooting")]
)
def test_transcription_code_is_the_builder(name: str, builder: str) -> None:
    code = explain.transcription_code(name)
    assert code.lstrip().startswith(f"def {builder}")
    for piece in ("ca.MX.sym", '"x"', '"p"', '"f"', '"g"', "stage_functions"):
        assert piece in code, piece
    compile(code, "<builder>", "exec")
    with pytest.raises(trajopt.TrajoptError):
        explain.transcription_code("nope")


@pytest.mark.parametrize("name", ["direct", "shooting"])
def test_transcription_is_the_surrogate_programme(sc: trajopt.Scenario, name: str) -> None:
    import casadi as ca

    prog = explain.transcription(sc, objective="pf", T=240.0, name=name)
    n = prog.n_steps
    assert n == 30 and prog.n_users == sc.n_ue
    assert set(prog.nlp) == {"x", "p", "f", "g"}
    assert prog.nlp["x"].numel() == prog.n_x and prog.nlp["g"].numel() == prog.n_g
    if name == "direct":
        # the waypoints but the fixed endpoints; one speed limit per step
        assert (prog.n_x, prog.n_g) == (2 * (n - 1), n)
    else:
        assert (prog.n_x, prog.n_g) == (4 * n + 2, 3 * n)  # + steps; dynamics (2) + speed
    assert prog.n_p == len(prog.parameter_names) == 6
    assert repr(prog).startswith(f"Programme(name={name!r}")
    assert len(repr(prog)) < 400
    wp = trajopt.solve(sc, "dp", "pf", 240.0).waypoints
    x, p = prog.pack(wp), prog.parameters(beta=8.0)
    f = ca.Function("f", [prog.nlp["x"], prog.nlp["p"]], [prog.nlp["f"], prog.nlp["g"]])
    fx, gx = (np.asarray(v, dtype=float).ravel() for v in f(x, p))
    want = explain.surrogate(sc, objective="pf", beta=8.0)(wp[:-1]).sum()
    assert math.isclose(-fx[0] * prog.n_users, want, rel_tol=1e-9)
    # The DP path is feasible: every constraint within its bounds.
    assert np.all(gx <= prog.bounds["ubg"] + 1e-7) and np.all(gx >= prog.bounds["lbg"] - 1e-12)
    assert np.all(x >= prog.bounds["lbx"] - 1e-12) and np.all(x <= prog.bounds["ubx"] + 1e-12)


def test_path_loss_and_los_probability(sc: trajopt.Scenario) -> None:
    models = explain.path_loss_models()
    assert set(models) == {"mbs-ue", "uav-ue", "mbs-uav"}
    assert {"hata", "fspl", "mixture"} <= set(models["uav-ue"])
    r = np.array([50.0, 300.0, 1000.0])
    d = np.hypot(r, sc.h_uav - sc.h_ue)
    fspl = 20 * np.log10(d) + 20 * np.log10(sc.carrier_mhz) - 27.55
    np.testing.assert_allclose(
        explain.path_loss(sc, horizontal_m=r, model="fspl"), fspl, rtol=1e-12
    )
    # Hata, MBS -> UE, typed from its formula.
    f, hb, hm = sc.carrier_mhz, sc.h_mbs, sc.h_ue
    lf = math.log10(f)
    a = (1.1 * lf - 0.7) * hm - (1.56 * lf - 0.8)
    dk = np.hypot(r, hb - hm) / 1000.0
    hata = (
        69.55 + 26.16 * lf - 13.82 * math.log10(hb) - a
        + (44.9 - 6.55 * math.log10(hb)) * np.log10(dk) - 2 * math.log10(f / 28) ** 2 - 5.4
    )  # fmt: skip
    np.testing.assert_allclose(
        explain.path_loss(sc, horizontal_m=r, link="mbs-ue"), hata, rtol=1e-12
    )
    # The scenario's own model by default, and the backhaul models at the UAV's height.
    np.testing.assert_array_equal(
        explain.path_loss(sc, horizontal_m=r),
        explain.path_loss(sc, horizontal_m=r, model=sc.uav_link),
    )
    uma = 28.0 + 22 * np.log10(np.hypot(r, sc.h_uav - sc.h_mbs)) + 20 * math.log10(f / 1000)
    np.testing.assert_allclose(
        explain.path_loss(sc, horizontal_m=r, link="mbs-uav", model="uma"), uma, rtol=1e-12
    )
    tau = explain.los_probability(sc, horizontal_m=np.linspace(0.0, 2000.0, 200))
    assert tau[0] == 1.0 and np.all(np.diff(tau) <= 0) and np.all((tau >= 0) & (tau <= 1))
    for bad in ({"link": "nope"}, {"model": "uma"}, {"link": "mbs-ue", "model": "fspl"}):
        with pytest.raises(trajopt.TrajoptError):
            explain.path_loss(sc, horizontal_m=r, **bad)
