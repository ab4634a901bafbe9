"""The waypoint NLP built once per shape: parametric stage functions (the network as data)
give the per-network functions' numbers bit for bit, and every network of a shape shares
one programme and its solvers."""

from __future__ import annotations

import numpy as np
import pytest

import trajopt
from trajopt.formulations import numpy_stage_map, soft_network, waypoints
from trajopt.formulations import surrogates as sur
from trajopt.formulations.waypoints import transcription
from trajopt.model.channel import channel_for
from trajopt.solvers import get_nlp_solver, nlpsol
from trajopt.util.lru import BuildCache

#: Physics options of the studies' NLP rows (and the other backhaul forms).
PHYSICS = {
    "hata": {},
    "mixture": {"uav_link": "mixture"},
    "fspl": {"uav_link": "fspl"},
    "hata-backhaul": {"backhaul": True},
    "mixture-backhaul": {"backhaul": True, "uav_link": "mixture"},
    "dipole-backhaul": {"backhaul": True, "antenna": "dipole"},
    "exact-af-limited": {"backhaul": True, "af": "exact", "relay_share": "backhaul_limited"},
}


def _network(seed, n_mbs=3, n_ue=12, **fields):
    return trajopt.make_scenario(seed, "fixed", n_mbs=n_mbs, n_ue=n_ue, **fields)


def _args(sc, objective, rng, beta):
    spec = sur.SURROGATES[objective]
    return [
        rng.uniform(-0.1, 1.1, 2),
        np.full(spec.n_aux, 0.04),
        beta,
        0.01 / beta,
        0.7,
        rng.uniform(0, 1, sc.n_ue if spec.weighted else 0),
    ]


@pytest.mark.parametrize("physics", list(PHYSICS))
@pytest.mark.parametrize("objective", ["pf", "sum", "p5"])
@pytest.mark.one_fast
def test_parametric_values_equal_the_networks_own(physics, objective):
    """Built on one network, given another's data: that network's own values, bit for bit
    (and its derivatives for pf, the objective whose programmes are shared)."""
    first = _network(1, **PHYSICS[physics])
    fns = sur.parametric_stage_functions(first, objective)
    rng = np.random.default_rng(3)
    for other in (_network(2, **PHYSICS[physics]), first):
        own = sur.stage_functions(other, objective)
        data = soft_network.network_data(other)
        assert data.size == fns.n_data
        for beta in (0.5, 4.0, 32.0):
            args = _args(other, objective, rng, beta)
            checked = (own.value, own.gradient, own.hessian) if objective == "pf" else (own.value,)
            theirs = (fns.value, fns.gradient, fns.hessian)
            for want_f, got_f in zip(checked, theirs, strict=False):
                for want, got in zip(want_f.call(args), got_f.call([*args, data]), strict=True):
                    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


@pytest.mark.parametrize("physics", ["hata", "mixture-backhaul"])
def test_an_empty_cell_adds_nothing(physics):
    """With more MBSs than some cells have UEs, the one-hot cells sum to exact zeros."""
    sc = _network(7, n_mbs=4, n_ue=3, **PHYSICS[physics])
    assert len(set(np.asarray(channel_for(sc).best_mbs).tolist())) < sc.n_mbs
    # built on another network of its shape (with 3 UEs, MPLM's LoS steps vary)
    template = next(
        t
        for seed in range(8, 40)
        if soft_network.shape_key(t := _network(seed, n_mbs=4, n_ue=3, **PHYSICS[physics]))
        == soft_network.shape_key(sc)
    )
    fns = sur.parametric_stage_functions(template, "pf")
    own = sur.stage_functions(sc, "pf")
    args = _args(sc, "pf", np.random.default_rng(0), 2.0)
    data = soft_network.network_data(sc)
    for want, got in zip(own.hessian.call(args), fns.hessian.call([*args, data]), strict=True):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


def test_shape_key_is_the_shape_not_the_network():
    a, b = _network(1), _network(2)
    assert soft_network.shape_key(a) == soft_network.shape_key(b)
    assert sur.parametric_stage_functions(a, "pf") is sur.parametric_stage_functions(b, "pf")
    for other in (_network(1, n_ue=13), _network(1, n_mbs=2), _network(1, backhaul=True)):
        assert soft_network.shape_key(other) != soft_network.shape_key(a)
    assert soft_network.shape_key(a.replace(p_uav_dbm=33.0)) != soft_network.shape_key(a)
    # MPLM's soft LoS has one step per distance the UEs reach: part of the shape
    keys = {
        soft_network.shape_key(_network(seed, n_ue=3, uav_link="mixture")) for seed in range(40)
    }
    assert len(keys) > 1


@pytest.fixture
def per_shape(monkeypatch):
    """Transcriptions built per shape, as when their functions are compiled (here they are
    not: the shared programme runs in CasADi's virtual machine)."""
    monkeypatch.setattr(waypoints, "share_per_shape", lambda: True)
    waypoints._cached_transcription.cache_clear()
    yield
    waypoints._cached_transcription.cache_clear()


def test_without_compiled_code_the_network_stays_in_the_programme(monkeypatch):
    from trajopt.formulations import codegen

    monkeypatch.delenv(codegen.ENABLE_ENV, raising=False)
    waypoints._cached_transcription.cache_clear()
    a, b = _network(1), _network(2)
    ta, tb = transcription(a, 10, "pf"), transcription(b, 10, "pf")
    assert ta.n_data == 0 and ta.solver_programme is not tb.solver_programme
    assert ta.params(2.0).size == len(waypoints.PARAM_NAMES)


def test_networks_of_one_shape_share_the_programme_and_its_solvers(per_shape):
    a, b = _network(1), _network(2)
    ta, tb = transcription(a, 10, "pf"), transcription(b, 10, "pf")
    assert ta is not tb and ta.scenario is a and tb.scenario is b
    assert ta.solver_programme is tb.solver_programme and ta.nlp is tb.nlp
    assert ta.n_data > 0 and not np.array_equal(ta.data, tb.data)
    spec = get_nlp_solver("ipopt")
    assert nlpsol.nlp_solver(ta, spec, "warm", 20, 1e-4) is nlpsol.nlp_solver(
        tb, spec, "warm", 20, 1e-4
    )
    # sum and p5 keep their network in the programme: one per scenario
    sa, sb = transcription(a, 10, "sum"), transcription(b, 10, "sum")
    assert sa.n_data == 0 and sa.solver_programme is not sb.solver_programme


@pytest.mark.parametrize("physics", ["hata", "dipole-backhaul"])
@pytest.mark.one_fast
def test_a_shared_programme_solves_each_network_as_its_own(physics, monkeypatch, per_shape):
    """A network solved on the programme another network built gives the result of a
    programme built on it first: the same iterates, bit for bit."""
    a, b = _network(1, **PHYSICS[physics]), _network(2, **PHYSICS[physics])
    trajopt.solve(a, "ipopt", "pf", 160.0)  # builds the shape's programme on a
    shared = trajopt.solve(b, "ipopt", "pf", 160.0)
    waypoints._cached_transcription.cache_clear()
    monkeypatch.setattr(waypoints, "_SHAPES", BuildCache(waypoints.SHAPE_CACHE_SIZE))
    monkeypatch.setattr(sur, "_parametric", BuildCache(sur.PARAMETRIC_CACHE_SIZE))
    fresh = trajopt.solve(b, "ipopt", "pf", 160.0)
    assert transcription(b, 20, "pf").solver_programme.scenario is b  # built on b this time
    np.testing.assert_array_equal(shared.waypoints, fresh.waypoints)
    assert shared.objective == fresh.objective and shared.iterations == fresh.iterations
    assert transcription(b, 20, "pf").n_data > 0
    # and as the programme with b's network in its SX functions (its NumPy stage, the
    # default, gives these numbers to rounding only: test_numpy_stage_map.py)
    monkeypatch.setattr(waypoints, "share_per_shape", lambda: False)
    monkeypatch.setattr(numpy_stage_map, "NUMPY_STAGE", False)
    waypoints._cached_transcription.cache_clear()
    own = trajopt.solve(b, "ipopt", "pf", 160.0)
    assert transcription(b, 20, "pf").n_data == 0
    np.testing.assert_array_equal(shared.waypoints, own.waypoints)
    assert shared.objective == own.objective and shared.iterations == own.iterations


def test_codegen_compiles_the_shared_programmes_only(tmp_path, monkeypatch):
    """With codegen on, pf is built per shape and its functions compiled; a per-network
    programme (sum) is not compiled (it would compile a library per network)."""
    from trajopt.formulations import codegen

    monkeypatch.setenv(codegen.CACHE_ENV, str(tmp_path))
    monkeypatch.setenv(codegen.ENABLE_ENV, "1")
    monkeypatch.setenv("CC", "false")  # a "compiler" that fails at once: the attempt shows
    waypoints._cached_transcription.cache_clear()
    sc = _network(3, n_mbs=2, n_ue=5)
    pf = transcription(sc, 7, "pf")
    assert pf.n_data > 0 and pf.codegen.startswith("failed")
    assert transcription(sc, 7, "sum").codegen == "off"
    waypoints._cached_transcription.cache_clear()


def test_file_lock_excludes_another_holder(tmp_path):
    """Two holders of one lock file take turns (each open is its own lock owner)."""
    import threading
    import time

    from trajopt.formulations import codegen

    path = tmp_path / "lib.lock"
    held = threading.Event()
    events = []

    def hold():
        with codegen._file_lock(path):
            held.set()
            time.sleep(0.3)
            events.append("released")

    thread = threading.Thread(target=hold)
    thread.start()
    held.wait()
    with codegen._file_lock(path):
        events.append("acquired")
    thread.join()
    assert events == ["released", "acquired"]
