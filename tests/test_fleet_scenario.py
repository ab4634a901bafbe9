"""Several UAVs in a scenario (``uavs``, ``separation``): the one-UAV form unchanged, the
fleet's round trips, its ``T_min`` and members, and bad input named with its range."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest
from problems import reference_scenario

import trajopt
from trajopt.errors import ScenarioError
from trajopt.model.fleet import DEFAULT_SEPARATION, MAX_UAVS, UAV, fleet_of
from trajopt.model.scenario import SCENARIO_FIELDS, Scenario

TWO = [
    {"start": [0.0, 0.0], "destination": [1000.0, 1000.0]},
    {"start": [1000.0, 0.0], "destination": [0.0, 1000.0], "v_max": 15.0},
]


def test_one_uav_in_uavs_is_the_one_uav_form() -> None:
    sc = reference_scenario()
    moved = reference_scenario(start=(100.0, 0.0), v_max=16.0)
    one = sc.replace(uavs=[{"start": [100, 0], "destination": [1000, 1000], "v_max": 16}])
    assert one == moved and hash(one) == hash(moved)
    assert one.uavs == () and one.start == (100.0, 0.0) and one.v_max == 16.0
    assert one.to_dict() == moved.to_dict()
    a = trajopt.solve(one, "dp", "pf", 240.0)
    b = trajopt.solve(moved, "dp", "pf", 240.0)
    assert a.objective == b.objective
    assert np.array_equal(a.waypoints, b.waypoints) and a.waypoints.shape == (31, 2)


def test_the_one_uav_dict_has_no_fleet_keys() -> None:
    """A scenario without ``uavs`` writes the dict it wrote before they existed."""
    d = reference_scenario().to_dict()
    assert set(d) == SCENARIO_FIELDS - {"uavs", "separation", "altitude"}
    # a separation away from its default is written (it is what was asked), and read back
    sep = reference_scenario(separation=80.0)
    assert sep.to_dict()["separation"] == 80.0
    assert Scenario.from_dict(sep.to_dict()) == sep


def test_a_fleet_round_trips_through_a_file(tmp_path: Path) -> None:
    sc = reference_scenario(uavs=TWO, separation=60.0)
    d = sc.to_dict()
    assert "start" not in d and "destination" not in d
    assert d["uavs"] == [
        {"start": [0.0, 0.0], "destination": [1000.0, 1000.0]},
        {"start": [1000.0, 0.0], "destination": [0.0, 1000.0], "v_max": 15.0},
    ]
    assert d["separation"] == 60.0
    path = tmp_path / "fleet.json"
    sc.to_json(path)
    back = Scenario.from_json(path)
    assert back == sc and hash(back) == hash(sc)
    assert back.uavs == (UAV((0.0, 0.0), (1000.0, 1000.0)), UAV((1000.0, 0.0), (0.0, 1000.0), 15.0))
    assert pickle.loads(pickle.dumps(sc)) == sc
    assert json.loads(path.read_text())["uavs"][1]["v_max"] == 15.0


def test_fleet_view_t_min_and_members() -> None:
    sc = reference_scenario(uavs=TWO, v_max=17.7)
    fl = fleet_of(sc)
    assert fl.n == 2 and fl.separation == DEFAULT_SEPARATION
    assert np.array_equal(fl.v_max, [17.7, 15.0])  # a UAV without its own takes the scenario's
    # T_min: the slowest to arrive, |d - s| / v of each
    assert sc.t_min == max(np.hypot(1000, 1000) / 17.7, np.hypot(1000, 1000) / 15.0)
    with pytest.raises(trajopt.TrajoptError, match="T_min"):
        sc.steps(88.0)  # enough for UAV 0 (79.9 s), not for UAV 1 (94.3 s)
    assert sc.steps(96.0) == 12
    m1 = fl.member(sc, 1)
    assert m1.uavs == () and m1.start == (1000.0, 0.0) and m1.destination == (0.0, 1000.0)
    assert m1.v_max == 15.0 and m1.t_min == np.hypot(1000, 1000) / 15.0
    assert fleet_of(m1).n == 1
    assert fleet_of(reference_scenario()).member(reference_scenario(), 0) == reference_scenario()


def test_new_uavs_replace_every_uav() -> None:
    """``replace(uavs=...)`` on a scenario whose one UAV came from ``uavs`` (or any start)."""
    one = reference_scenario(uavs=[{"start": [100, 0], "destination": [0, 1000]}])
    two = one.replace(uavs=TWO)
    assert len(two.uavs) == 2 and two.start == (0.0, 0.0)
    assert two.replace(uavs=()).start == (0.0, 0.0)
    assert two.replace(separation=70.0).uavs == two.uavs


def _bad(**fields: object) -> dict[str, object]:
    return {**reference_scenario().to_dict(), **fields}


def _uav(**entry: object) -> list[dict[str, object]]:
    return [{"start": [0, 0], "destination": [1000, 1000], **entry}, TWO[1]]


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (_bad(uavs="two"), r"uavs must be a list of 1 to 16"),
        (_bad(uavs={"start": [0, 0]}), r"uavs must be a list"),
        (_bad(uavs=[[0, 0], [1, 1]]), r"uavs\[0\] must be an object with keys start"),
        (_bad(uavs=[{"start": [0, 0]}]), r"uavs\[0\] is missing the key\(s\) destination"),
        (_bad(uavs=_uav(speed=3)), r"uavs\[0\] has unknown key\(s\) 'speed'; valid: start"),
        (_bad(uavs=_uav(start=[0, "a"])), r"uavs\[0\]\.start"),
        (_bad(uavs=_uav(start=[0, 0, 0])), r"uavs\[0\]\.start"),
        (_bad(uavs=_uav(destination=[2000, 0])), r"uavs\[0\]\.destination .* flight_square"),
        (_bad(uavs=_uav(v_max=0)), r"uavs\[0\]\.v_max must be a finite number in \(0, 10000\]"),
        (_bad(uavs=_uav(v_max="17")), r"uavs\[0\]\.v_max"),
        (_bad(uavs=_uav(v_max=True)), r"uavs\[0\]\.v_max"),
        (_bad(uavs=_uav(v_max=float("nan"))), r"uavs\[0\]\.v_max"),
        (_bad(separation=-1.0), r"separation must be a finite number in \[0, 10000\] m"),
        (_bad(separation="50"), r"separation"),
        (_bad(separation=float("inf")), r"separation"),
        (_bad(uavs=[TWO[1]] * (MAX_UAVS + 1)), r"uavs must hold 1 to 16 UAVs; got 17"),
        # two UAVs closer than the separation where they start or end: no flight keeps it
        (
            _bad(uavs=[TWO[0], {"start": [30, 40], "destination": [0, 1000]}], separation=60.0),
            r"uavs\[1\]\.start is 50 m from uavs\[0\]\.start; it must be at least separation "
            r"= 60 m",
        ),
        (
            _bad(uavs=[TWO[0], {"start": [500, 0], "destination": [1000, 990]}]),
            r"uavs\[1\]\.destination is 10 m from uavs\[0\]\.destination",
        ),
    ],
)
def test_bad_fleets_are_named_with_their_range(data: dict[str, object], match: str) -> None:
    with pytest.raises(ScenarioError, match=match):
        Scenario.from_dict(data)


def test_start_and_uavs_together_are_refused() -> None:
    with pytest.raises(ScenarioError, match="start and destination are the one-UAV form"):
        reference_scenario(start=(100.0, 100.0), uavs=TWO)
    # repeating UAV 0's start, or leaving the defaults, is no conflict
    assert reference_scenario(start=(0.0, 0.0), uavs=TWO) == reference_scenario(uavs=TWO)


def test_separation_zero_lets_two_uavs_share_a_start() -> None:
    same = [TWO[0], {"start": [0, 0], "destination": [0, 1000]}]
    assert len(reference_scenario(uavs=same, separation=0.0).uavs) == 2
    with pytest.raises(ScenarioError, match=r"uavs\[1\]\.start is 0 m"):
        reference_scenario(uavs=same)


ONE_UAV = sorted(name for name, m in trajopt.METHODS.items() if m.max_uavs == 1)


def test_the_one_uav_methods_are_these() -> None:
    assert ONE_UAV == ["mip"]


@pytest.mark.parametrize("name", ONE_UAV)
def test_methods_for_one_uav_refuse_a_fleet_before_solving(name: str) -> None:
    sc = reference_scenario(uavs=TWO)
    with pytest.raises(trajopt.TrajoptError) as err:
        trajopt.solve(sc, name, "pf", 240.0)
    assert str(err.value) == (
        f"method '{name}' cannot honour 2 UAVs (it flies at most 1); methods that can: "
        "dp, dp-coordinate, ipopt, ocp, sca"
    )


def test_a_fleet_in_a_small_square_leaves_the_unused_one_uav_fields_alone() -> None:
    """The default destination (1000, 1000) lies outside a 200 m square: with ``uavs`` it is
    not used, so it is not judged; without them it is."""
    small = {"mbs": [[100.0, 100.0]], "ue": [[50.0, 50.0]], "flight_square": (0.0, 200.0),
             "ue_square": (0.0, 200.0)}  # fmt: skip
    uavs = [{"start": [0, 0], "destination": [200, 200]},
            {"start": [200, 0], "destination": [0, 200]}]  # fmt: skip
    fleet = Scenario(uavs=uavs, **small)
    assert fleet.destination == (1000.0, 1000.0) and len(fleet.uavs) == 2
    with pytest.raises(ScenarioError, match=r"destination = \[1000, 1000\] lies outside"):
        Scenario(**small)
