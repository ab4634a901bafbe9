"""Scenario: Table I defaults, JSON round trip, and validation messages naming the field."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from problems import reference_network, reference_scenario
from tolerances import TOL

from trajopt.errors import MissionError, ScenarioError, TrajoptError
from trajopt.model.scenario import Scenario

MBS = [[100.0, 200.0], [800.0, 900.0]]
UE = [[500.0, 500.0], [10.0, 990.0], [0.0, 0.0]]


def minimal() -> dict[str, object]:
    return {"mbs": [list(p) for p in MBS], "ue": [list(p) for p in UE]}


# ---------------------------------------------------------------- defaults
def test_defaults_are_table_one_and_model_md() -> None:
    sc = Scenario.from_dict(minimal())
    # Table I of the paper and docs/model.md, "Units and geometry", typed here by hand.
    expected = {
        "p_mbs_dbm": 46.0,
        "p_uav_dbm": 30.0,
        "carrier_mhz": 1500.0,
        "alpha_los": 2.09,
        "alpha_nlos": 3.75,
        "h_uav": 120.0,
        "h_mbs": 30.0,
        "h_ue": 2.0,
        "v_max": 17.7,
        "delta": 8.0,
        "start": (0.0, 0.0),
        "destination": (1000.0, 1000.0),
        "ue_square": (0.0, 1000.0),
        "flight_square": (-100.0, 1100.0),
        "grid_spacing": 100.0,
        "los_alpha": 0.1,
        "los_beta": 100.0,
        "los_gamma": 10.0,
        "outage_threshold": 0.05,
        "uav_link": "hata",
    }
    for name, value in expected.items():
        assert getattr(sc, name) == value, name


def test_counts_and_t_min() -> None:
    sc = reference_scenario()
    assert (sc.n_mbs, sc.n_ue) == (4, 100)
    # T_min = |(1000, 1000) - (0, 0)| / 17.7 by hand.
    assert sc.t_min == pytest.approx(1000.0 * math.sqrt(2.0) / 17.7, rel=TOL["closed_form_rel"])


def test_steps_counts_whole_steps() -> None:
    sc = reference_scenario()
    assert sc.steps(240.0) == 30
    assert sc.steps(80) == 10
    assert sc.replace(delta=4.0).steps(240.0) == 60
    assert sc.whole_steps(240.0) and sc.whole_steps(80)


@pytest.mark.parametrize(("T", "n"), [(237.0, 30), (244.0, 31), (241.0, 31), (80.5, 11)])
def test_steps_off_delta_are_the_fewest_no_longer_than_delta(T: float, n: int) -> None:
    """A T that is no multiple of delta takes ceil(T / delta) steps of T / N (by hand:
    237 / 8 = 29.6 -> 30 steps of 7.9 s; 244 / 8 = 30.5 -> 31)."""
    sc = reference_scenario()
    assert sc.steps(T) == n and not sc.whole_steps(T)
    assert T / n <= sc.delta < T / (n - 1)


@pytest.mark.parametrize(
    ("T", "match"),
    [
        (40.0, "T_min"),
        (float("nan"), "T must be a positive"),
        (-8.0, "T must be a positive"),
        ("240", "T must be a positive"),
        (True, "T must be a positive"),
    ],
)
def test_steps_refuses(T: object, match: str) -> None:
    with pytest.raises(MissionError, match=match):
        reference_scenario().steps(T)  # type: ignore[arg-type]


def test_arrays_are_read_only_and_shaped() -> None:
    sc = reference_scenario()
    assert sc.mbs.shape == (4, 2) and sc.ue.shape == (100, 2)
    np.testing.assert_array_equal(sc.ue, np.asarray(reference_network()["ue"], dtype=float))
    with pytest.raises(ValueError):
        sc.ue[0, 0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        sc.p_uav_dbm = 10.0  # type: ignore[misc]


def test_equality_and_hash_follow_content() -> None:
    a = Scenario.from_dict(minimal())
    b = Scenario.from_dict(minimal())
    c = a.replace(p_uav_dbm=20.0)
    assert a == b and hash(a) == hash(b)
    assert a != c
    assert c.p_uav_dbm == 20.0 and a.p_uav_dbm == 30.0


# ---------------------------------------------------------------- I/O
def test_from_dict_needs_only_mbs_and_ue() -> None:
    sc = Scenario.from_dict(minimal())
    np.testing.assert_array_equal(sc.mbs, MBS)
    np.testing.assert_array_equal(sc.ue, UE)


def test_from_dict_overrides() -> None:
    sc = Scenario.from_dict({**minimal(), "p_uav_dbm": 20, "uav_link": "fspl", "delta": 4.0})
    assert sc.p_uav_dbm == 20.0 and isinstance(sc.p_uav_dbm, float)
    assert sc.uav_link == "fspl" and sc.delta == 4.0


def test_json_round_trip(tmp_path: Path) -> None:
    sc = reference_scenario(uav_link="fspl", p_uav_dbm=33.5, start=(-100.0, 0.0))
    path = tmp_path / "sub" / "scen.json"
    sc.to_json(path, mkdir=True)  # a missing folder only when asked
    data = json.loads(path.read_text())
    assert data["uav_link"] == "fspl" and data["p_uav_dbm"] == 33.5
    assert len(data["ue"]) == 100
    back = Scenario.from_json(path)
    assert back == sc
    np.testing.assert_array_equal(back.ue, sc.ue)
    np.testing.assert_array_equal(back.mbs, sc.mbs)
    assert back.start == (-100.0, 0.0)
    assert Scenario.from_dict(sc.to_dict()) == sc


def test_from_json_minimal_file(tmp_path: Path) -> None:
    path = tmp_path / "s.json"
    path.write_text(json.dumps(minimal()))
    assert Scenario.from_json(path) == Scenario.from_dict(minimal())


def test_from_json_reference_network_file() -> None:
    from problems import REFERENCE_DIR

    assert Scenario.from_json(REFERENCE_DIR / "network.json") == reference_scenario()


# ---------------------------------------------------------------- validation
def _with(**changes: object) -> dict[str, object]:
    return {**minimal(), **changes}


@pytest.mark.parametrize(
    ("data", "match"),
    [
        # non-finite
        (_with(ue=[[1.0, float("nan")]]), r"ue\[0\]"),
        (_with(mbs=[[1.0, 2.0], [float("inf"), 3.0]]), r"mbs\[1\]"),
        (_with(p_uav_dbm=float("nan")), "p_uav_dbm"),
        (_with(v_max=float("inf")), "v_max"),
        # non-numeric
        (_with(ue=[["a", 1.0]]), "ue"),
        (_with(mbs=[[1.0, None]]), "mbs"),
        (_with(p_mbs_dbm="46"), "p_mbs_dbm"),
        (_with(delta=None), "delta"),
        (_with(h_uav=True), "h_uav"),
        # wrong shape
        (_with(ue=[[1.0, 2.0, 3.0]]), "ue"),
        (_with(mbs=[1.0, 2.0]), "mbs"),
        # no MBS / no UE
        (_with(mbs=[]), "mbs"),
        (_with(ue=[]), "ue"),
        # outside the UE square
        (_with(ue=[[500.0, 1000.5]]), r"ue\[0\].*ue_square"),
        (_with(mbs=[[-1.0, 5.0]]), r"mbs\[0\].*ue_square"),
        # bad heights and powers, speeds
        (_with(h_uav=-120.0), "h_uav"),
        (_with(h_mbs=0.0), "h_mbs"),
        (_with(h_ue=-2.0), "h_ue"),
        (_with(h_uav=1.0), "h_uav"),  # below the UE height
        (_with(v_max=0.0), "v_max"),
        (_with(delta=-8.0), "delta"),
        (_with(carrier_mhz=0.0), "carrier_mhz"),
        (_with(grid_spacing=-1.0), "grid_spacing"),
        # squares, mission
        (_with(ue_square=[1000.0, 0.0]), "ue_square"),
        (_with(flight_square=[0.0, 900.0]), "flight_square"),
        (_with(start=[-500.0, 0.0]), "start"),
        (_with(destination=[0.0, 5000.0]), "destination"),
        # link model
        (_with(uav_link="okumura"), "uav_link"),
    ],
)
def test_validation_names_the_field(data: dict[str, object], match: str) -> None:
    with pytest.raises(ScenarioError, match=match):
        Scenario.from_dict(data)


def test_validation_states_the_range() -> None:
    with pytest.raises(ScenarioError, match=r"h_uav.*\(0, "):
        Scenario.from_dict(_with(h_uav=-1.0))


def test_unknown_key_is_named_and_valid_keys_listed() -> None:
    with pytest.raises(ScenarioError, match="p_uav_dmb") as info:
        Scenario.from_dict(_with(p_uav_dmb=30.0))
    assert "p_uav_dbm" in str(info.value)


@pytest.mark.parametrize("key", ["mbs", "ue"])
def test_missing_required_key(key: str) -> None:
    data = minimal()
    del data[key]
    with pytest.raises(ScenarioError, match=key):
        Scenario.from_dict(data)


@pytest.mark.parametrize("data", [[1, 2], "mbs", None, 3.0])
def test_not_a_mapping(data: object) -> None:
    with pytest.raises(ScenarioError, match="mbs"):
        Scenario.from_dict(data)  # type: ignore[arg-type]


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nowhere.json"
    with pytest.raises(ScenarioError, match="not found") as info:
        Scenario.from_json(path)
    assert "nowhere.json" in str(info.value)


@pytest.mark.parametrize("text", ['{"mbs": [[1, 2]], "ue": [[3, 4]]', "", "mbs: []", "[1, 2,]"])
def test_malformed_json(tmp_path: Path, text: str) -> None:
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(ScenarioError, match=r"bad\.json.*JSON"):
        Scenario.from_json(path)


def test_errors_are_trajopt_errors() -> None:
    assert issubclass(ScenarioError, TrajoptError)
    assert issubclass(MissionError, TrajoptError)
    assert issubclass(TrajoptError, ValueError)


def test_json_nan_literal_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "nan.json"
    path.write_text('{"mbs": [[1, 2]], "ue": [[3, NaN]]}')
    with pytest.raises(ScenarioError, match=r"ue\[0\].*finite"):
        Scenario.from_json(path)


def test_json_non_numeric_coordinate_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "str.json"
    path.write_text('{"mbs": [["x", 2]], "ue": [[3, 4]]}')
    with pytest.raises(ScenarioError, match="mbs"):
        Scenario.from_json(path)


def test_directory_is_not_a_scenario_file(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match=str(tmp_path.name)):
        Scenario.from_json(tmp_path)


def test_replace_names_an_unknown_field_and_lists_the_valid_ones() -> None:
    sc = Scenario.from_dict(minimal())
    with pytest.raises(ScenarioError, match="foo") as info:
        sc.replace(foo=1)
    assert "p_mbs_dbm" in str(info.value) and "uav_link" in str(info.value)
    with pytest.raises(ScenarioError, match="_hash"):
        sc.replace(_hash=1)
    with pytest.raises(ScenarioError, match="h_uav"):
        sc.replace(h_uav="120")


@pytest.mark.parametrize("path", [None, 123, 1.5, True, b"x.json"])
def test_from_json_refuses_what_is_not_a_path(path: object) -> None:
    with pytest.raises(ScenarioError, match="path"):
        Scenario.from_json(path)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ({"ue": [["1", "2"]]}, r"ue\[0\]\[0\] must be a number.*'1'"),
        ({"ue": [[True, False]]}, r"ue\[0\]\[0\] must be a number.*True"),
        ({"ue": [[1.0, True]]}, r"ue\[0\]\[1\] must be a number"),
        ({"ue": [[1.0, None]]}, r"ue\[0\]\[1\] must be a number"),
        ({"mbs": [[1.0, 2.0], [3.0]]}, r"mbs\[1\] must be an \[x, y\] pair"),
        ({"mbs": "12"}, "mbs must be a list"),
        ({"mbs": {"x": 1}}, "mbs must be a list"),
        ({"p_mbs_dbm": "46"}, "p_mbs_dbm must be a number"),
        ({"h_uav": True}, "h_uav must be a number"),
        ({"h_uav": 10**400}, "h_uav must be a finite number"),
        ({"ue_square": ["0", "1000"]}, "ue_square must be a pair"),
        ({"ue_square": "01"}, "ue_square must be a pair"),
        ({"flight_square": [False, 1100]}, "flight_square must be a pair"),
        ({"start": "00"}, "start must be one"),
        ({"start": [0, "0"]}, r"start\[0\]\[1\] must be a number"),
        ({"destination": [[1000, 1000]]}, "destination must be one"),
        ({"uav_link": ["hata"]}, "uav_link must be one of"),
        ({"backhaul": "true"}, "backhaul must be true or false"),
        ({"shadowing_seed": "1", "backhaul": True}, "shadowing_seed"),
        ({"mbs": [[10**400, 1]]}, r"mbs\[0\]"),
    ],
)
def test_every_field_must_have_its_json_type(data: dict[str, object], match: str) -> None:
    with pytest.raises(ScenarioError, match=match):
        Scenario.from_dict({**minimal(), **data})


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ('{"mbs": [[1, 2]], "ue": [[1' + "0" * 5000 + ", 2]]}", "number of 5001 characters"),
        ('{"mbs": [[1, 2]], "ue": [[1.' + "5" * 200 + ", 2]]}", "the limit is 100"),
        ("[" * 100_000 + "]" * 100_000, "100000 deep; the limit is 64"),
        ('{"mbs": [[1, 2]], "ue": ' + "[" * 70 + "]" * 70 + "}", "71 deep"),
    ],
)
def test_json_of_absurd_size_is_refused_in_one_line(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "big.json"
    path.write_text(text)
    with pytest.raises(ScenarioError, match=match) as info:
        Scenario.from_json(path)
    assert "big.json" in str(info.value) and "\n" not in str(info.value)


def test_brackets_inside_strings_do_not_count_as_nesting(tmp_path: Path) -> None:
    path = tmp_path / "s.json"
    path.write_text(json.dumps({**minimal(), "uav_link": "[" * 100 + '\\"{'}))
    with pytest.raises(ScenarioError, match="uav_link must be one of"):
        Scenario.from_json(path)


def test_a_file_above_the_size_limit_is_refused_unread(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import trajopt.util.io

    path = tmp_path / "s.json"
    path.write_text(json.dumps(minimal()))
    monkeypatch.setattr(trajopt.util.io, "MAX_JSON_BYTES", 10)
    with pytest.raises(ScenarioError, match="larger than the limit"):
        Scenario.from_json(path)


def test_non_utf8_file_is_refused_naming_the_byte(tmp_path: Path) -> None:
    path = tmp_path / "s.json"
    path.write_bytes(b'{"mbs": [[1, 2]], "ue": [[1, 2]], "uav_link": "\xe9"}')
    with pytest.raises(ScenarioError, match=r"not UTF-8.*0xe9"):
        Scenario.from_json(path)
