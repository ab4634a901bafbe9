"""Seeded network layouts (docs/model.md, *Network*)."""

from __future__ import annotations

import numpy as np
import pytest

from trajopt.errors import ScenarioError, UnknownNameError
from trajopt.model.network import LAYOUTS, make_scenario


def test_layout_registry() -> None:
    assert set(LAYOUTS) >= {"fixed", "ppp"}


@pytest.mark.parametrize("layout", ["fixed", "ppp"])
def test_same_seed_same_network(layout: str) -> None:
    a = make_scenario(7, layout)
    b = make_scenario(7, layout)
    np.testing.assert_array_equal(a.mbs, b.mbs)
    np.testing.assert_array_equal(a.ue, b.ue)
    assert a == b


@pytest.mark.parametrize("layout", ["fixed", "ppp"])
def test_different_seeds_differ(layout: str) -> None:
    a = make_scenario(1, layout)
    b = make_scenario(2, layout)
    assert a.ue.shape != b.ue.shape or not np.array_equal(a.ue, b.ue)


def test_fixed_is_numpy_default_rng_uniform() -> None:
    """docs/model.md: seeded with default_rng(seed); the same seed, the same network anywhere.

    network.py documents the draw order (MBS positions, then UE positions), so the
    network is reproducible from numpy alone.
    """
    sc = make_scenario(11, "fixed", n_mbs=3, n_ue=20)
    rng = np.random.default_rng(11)
    np.testing.assert_array_equal(sc.mbs, rng.uniform(0.0, 1000.0, size=(3, 2)))
    np.testing.assert_array_equal(sc.ue, rng.uniform(0.0, 1000.0, size=(20, 2)))


@pytest.mark.parametrize(("n_mbs", "n_ue"), [(4, 100), (1, 1), (3, 250)])
def test_fixed_counts(n_mbs: int, n_ue: int) -> None:
    sc = make_scenario(0, "fixed", n_mbs=n_mbs, n_ue=n_ue)
    assert sc.mbs.shape == (n_mbs, 2)
    assert sc.ue.shape == (n_ue, 2)


def test_fixed_default_is_paper_network() -> None:
    sc = make_scenario(3)
    assert (sc.n_mbs, sc.n_ue) == (4, 100)


@pytest.mark.parametrize("layout", ["fixed", "ppp"])
def test_inside_square(layout: str) -> None:
    for seed in range(20):
        sc = make_scenario(seed, layout)
        for pts in (sc.mbs, sc.ue):
            assert np.all((pts >= 0.0) & (pts <= 1000.0))


def test_inside_custom_square() -> None:
    sc = make_scenario(
        5, "fixed", ue_square=(200.0, 400.0), flight_square=(0.0, 600.0), destination=(400.0, 400.0)
    )
    for pts in (sc.mbs, sc.ue):
        assert np.all((pts >= 200.0) & (pts <= 400.0))
    # Positions spread over the square rather than sitting on a corner.
    assert np.ptp(sc.ue[:, 0]) > 100.0 and np.ptp(sc.ue[:, 1]) > 100.0


def test_ppp_counts_plausible() -> None:
    """Counts ~ Poisson(lambda * 1 km^2): over 200 seeds the means sit within 5 sigma."""
    seeds = range(200)
    n_mbs = np.array([make_scenario(s, "ppp").n_mbs for s in seeds])
    n_ue = np.array([make_scenario(s, "ppp").n_ue for s in seeds])
    # Defaults: lambda_mbs = 4, lambda_ue = 100 per km^2 over 1 km^2.
    assert abs(n_ue.mean() - 100.0) < 5 * np.sqrt(100.0 / 200)
    assert abs(n_mbs.mean() - 4.0) < 5 * np.sqrt(4.0 / 200)
    # Poisson: variance equals the mean (loose: 200 samples).
    assert 50.0 < n_ue.var() < 170.0
    assert len(set(n_ue.tolist())) > 10  # counts really vary
    assert n_mbs.min() >= 1 and n_ue.min() >= 1


def test_ppp_intensity_parameters() -> None:
    seeds = range(200)
    n_mbs = np.array([make_scenario(s, "ppp", lambda_mbs=2.0).n_mbs for s in seeds])
    n_ue = np.array([make_scenario(s, "ppp", lambda_ue=30.0).n_ue for s in seeds])
    # Poisson(2) conditioned on >= 1 has mean 2 / (1 - e^-2) = 2.313.
    assert abs(n_mbs.mean() - 2.0 / (1.0 - np.exp(-2.0))) < 5 * np.sqrt(2.0 / 200)
    assert abs(n_ue.mean() - 30.0) < 5 * np.sqrt(30.0 / 200)


def test_scenario_overrides_pass_through() -> None:
    sc = make_scenario(0, "fixed", n_ue=10, p_uav_dbm=20.0, uav_link="fspl")
    assert sc.n_ue == 10 and sc.p_uav_dbm == 20.0 and sc.uav_link == "fspl"


def test_unknown_layout_lists_valid() -> None:
    with pytest.raises(UnknownNameError, match="fixed") as info:
        make_scenario(0, "grid")
    assert "ppp" in str(info.value) and "grid" in str(info.value)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n_mbs": 0}, "n_mbs"),
        ({"n_ue": -3}, "n_ue"),
        ({"n_ue": 2.5}, "n_ue"),
    ],
)
def test_bad_counts(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ScenarioError, match=match):
        make_scenario(0, "fixed", **kwargs)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"lambda_mbs": 0.0}, "lambda_mbs"), ({"lambda_ue": float("nan")}, "lambda_ue")],
)
def test_bad_intensities(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ScenarioError, match=match):
        make_scenario(0, "ppp", **kwargs)


@pytest.mark.parametrize("seed", [-1, 1.5, "0"])
def test_bad_seed(seed: object) -> None:
    with pytest.raises(ScenarioError, match="seed"):
        make_scenario(seed)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("layout", "kwargs", "match"),
    [("fixed", {"p_uav_dmb": 30.0}, "p_uav_dmb"), ("ppp", {"n_ue": 5}, "n_ue")],
)
def test_unknown_parameter_is_a_scenario_error(
    layout: str, kwargs: dict[str, object], match: str
) -> None:
    with pytest.raises(ScenarioError, match=match):
        make_scenario(0, layout, **kwargs)
