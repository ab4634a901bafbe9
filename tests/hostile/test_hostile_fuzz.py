"""A seeded fuzz loop over scenario files: ``trajopt solve FILE`` must solve, refuse or find
the mission infeasible, and nothing else.

Each file starts from a valid small network and takes a few mutations drawn by
``numpy.random.default_rng((SEED, i))`` (so file ``i`` is rebuilt alone from its index):
fields of the wrong type or sign, huge and tiny numbers, NaN and infinity as strings and as
bare tokens, missing and extra keys, wrong nesting, a key given twice, and the
``"constraints"`` of ``docs/posing.md`` (valid zones and budgets, and mutated entries). The
outcome of each is one of

- solved: exit 0, and the result file's constraint verdicts agree with the flight sampled
  every 0.01 s (:mod:`hostile_oracles`), the path starts and ends where the file says and
  keeps the speed limit;
- refused: exit 2, one line naming something the mutations touched; a file holding a
  mutation that is surely bad (a string for a number, an unknown key...) must be refused;
- infeasible: exit 1, a status ``infeasible`` with its cause; on the paper's grid, no path
  the independent grid search finds may keep every constraint;

and anything else fails the test: a traceback, an internal error, a hang past the cap, a
verdict the samples contradict, garbage accepted.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hostile_oracles import contradicts, entries_feasible, flight, judge
from hostile_runner import Outcome, Worker, broken, not_infeasible, not_refused
from tolerances import TOL

pytestmark = pytest.mark.slow

SEED = 20240611
N_FILES = 320
#: Mutations per file: none (a valid file, zones and budgets only) up to three.
MAX_MUTATIONS = 3

#: Scalar fields of a scenario with a typical value (docs/model.md, Table I) and whether
#: a value <= 0 is surely bad (every field but the transmit powers is positive).
SCALARS: dict[str, tuple[float, bool]] = {
    "p_mbs_dbm": (46.0, False), "p_uav_dbm": (30.0, False), "h_uav": (120.0, True),
    "h_mbs": (30.0, True), "h_ue": (2.0, True), "carrier_mhz": (1500.0, True),
    "v_max": (17.7, True), "delta": (8.0, True), "grid_spacing": (100.0, True),
    "alpha_los": (2.09, True), "alpha_nlos": (3.75, True), "los_alpha": (0.1, True),
    "los_beta": (100.0, True), "los_gamma": (10.0, True), "outage_threshold": (0.05, True),
    "a_max": (2.0, True), "turn_rate_max_deg_s": (30.0, True),
}  # fmt: skip
CHOICES: dict[str, list[str]] = {
    "uav_link": ["hata", "fspl", "mixture"], "antenna": ["omni", "dipole"],
    "backhaul_model": ["uma", "rma"], "af": ["paper", "exact"],
    "relay_share": ["default", "backhaul_limited"],
}  # fmt: skip
#: What else a refusal may name when a field's value breaks a check stated on another:
#: v_max and delta set T_min and the steps, the grid's spacing and square place its nodes.
ALIASES: dict[str, set[str]] = {
    "v_max": {"T_min", "V_max"}, "delta": {"T_min"}, "grid_spacing": {"DP grid"},
    "flight_square": {"DP grid"}, "start": {"DP grid"}, "destination": {"DP grid"},
    "h_ue": {"h_uav", "h_mbs"}, "h_mbs": {"h_uav"}, "h_uav": {"h_mbs"}, "ue_square": {"mbs", "ue"},
}  # fmt: skip
#: What a refusal of a constraint entry may name.
CONSTRAINT_NAMES = {"constraint", "NoFly", "MaxPathLength", "EnergyBudget", "MinRate", "RotaryWing"}
#: A refusal of the request's size names the sizes that would fit (``... fits``) instead.
SIZE_REFUSAL = "needs about"


class _Token:
    """A bare JSON token that ``json.dumps`` cannot write (NaN, Infinity)."""

    def __init__(self, text: str) -> None:
        self.text = text

    def __repr__(self) -> str:
        return self.text[:20]


@dataclass
class Case:
    """One fuzzed file: the document, and for each top-level key it touched what a refusal
    may name and whether the key's value is surely bad (a later mutation of the same key
    replaces both)."""

    doc: Any
    names_by: dict[str, set[str]] = field(default_factory=dict)
    bad_by: dict[str, bool] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    duplicate: str | None = None  # a key to give twice in the file's text

    def touch(self, name: str, note: str, bad: bool, key: str | None = None) -> None:
        key = name if key is None else key
        self.names_by[key] = {name, *ALIASES.get(name, ())}
        self.bad_by[key] = bad
        self.notes.append(note)

    @property
    def names(self) -> set[str]:
        return set().union(*self.names_by.values())

    @property
    def bad(self) -> bool:
        return any(self.bad_by.values())

    def text(self) -> str:
        tokens: dict[str, str] = {}

        def encode(x: Any) -> Any:
            if isinstance(x, _Token):
                key = f"@@token{len(tokens)}@@"
                tokens[key] = x.text
                return key
            if isinstance(x, dict):
                return {k: encode(v) for k, v in x.items()}
            if isinstance(x, list):
                return [encode(v) for v in x]
            return x

        text = json.dumps(encode(self.doc))
        if self.duplicate is not None and isinstance(self.doc, dict):
            value = json.dumps(encode(self.doc.get(self.duplicate, 1)))
            text = text[:-1] + f', "{self.duplicate}": {value}' + "}"
        for key, token in tokens.items():
            text = text.replace(f'"{key}"', token)
            if len(token) > 100:  # refused by the JSON reader, which names its place
                self.names_by["a long number"] = {"at line"}
        return text


# ---------------------------------------------------------------------------- values
def _hostile_number(rng: np.random.Generator, typical: float) -> tuple[Any, bool | None]:
    """A value for a numeric field, and whether it is surely bad (None: a number, which the
    field's range decides)."""
    pool: list[tuple[Any, bool | None]] = [
        (typical * float(rng.choice([0.5, 0.9, 1.1, 2.0, 10.0])), None),
        (0, None), (-typical, None), (1e-300, None), (5e-324, None), (1e300, None),
        (-1e300, None), (1.7976931348623157e308, None), (10**30, None),
        (int(typical) if typical >= 1 else typical, None),
        ("NaN", True), ("inf", True), ("1e999", True), (str(typical), True), (True, True),
        (False, True), (None, True), ([], True), ({}, True), ([typical], True),
        ({"value": typical}, True), (_Token("NaN"), True), (_Token("Infinity"), True),
        (_Token("-Infinity"), True), (_Token("1" * 120), True),
    ]  # fmt: skip
    return pool[int(rng.integers(len(pool)))]


def _pair(rng: np.random.Generator, lo: float = 0.0, hi: float = 1000.0) -> list[float]:
    return [float(v) for v in np.round(rng.uniform(lo, hi, 2), 1)]


def _hostile_pair(rng: np.random.Generator) -> tuple[Any, bool | None]:
    value, bad = _hostile_number(rng, 500.0)
    pool: list[tuple[Any, bool | None]] = [
        ([value, 500.0], bad), ([500.0], True), ([500.0, 500.0, 0.0], True),
        ("500,500", True), ({"x": 500, "y": 500}, True), ([[500.0, 500.0]], True),
        (_pair(rng, -200.0, 1200.0), None),
    ]  # fmt: skip
    return pool[int(rng.integers(len(pool)))]


# ---------------------------------------------------------------------------- mutations
def _scalar(rng: np.random.Generator, case: Case) -> None:
    name = str(rng.choice(list(SCALARS)))
    typical, positive = SCALARS[name]
    value, bad = _hostile_number(rng, typical)
    if bad is None and positive and isinstance(value, int | float) and value <= 0:
        bad = True
    case.doc[name] = value
    case.touch(name, f"{name} = {value!r}", bool(bad))


def _choice(rng: np.random.Generator, case: Case) -> None:
    name = str(rng.choice(list(CHOICES)))
    pool: list[tuple[Any, bool]] = [(c, False) for c in CHOICES[name]]
    pool += [(CHOICES[name][0].upper(), True), ("", True), (3, True), (None, True),
             ([CHOICES[name][0]], True)]  # fmt: skip
    value, bad = pool[int(rng.integers(len(pool)))]
    case.doc[name] = value
    case.touch(name, f"{name} = {value!r}", bad)


def _backhaul(rng: np.random.Generator, case: Case) -> None:
    pool: list[tuple[str, Any, bool]] = [
        ("backhaul", True, False), ("backhaul", False, False), ("backhaul", "true", True),
        ("backhaul", 1, True), ("backhaul", None, True), ("shadowing_seed", 3, False),
        ("shadowing_seed", -1, True), ("shadowing_seed", 1.5, True), ("shadowing_seed", True, True),
    ]  # fmt: skip
    name, value, bad = pool[int(rng.integers(len(pool)))]
    case.doc[name] = value
    case.touch(name, f"{name} = {value!r}", bad)
    if name == "shadowing_seed":
        case.names_by[name] |= {"backhaul"}


def _points(rng: np.random.Generator, case: Case) -> None:
    name = str(rng.choice(["mbs", "ue"]))
    points = case.doc.get(name)
    if case.bad_by.get(name, name not in case.doc):  # deleted or broken before: start afresh
        points = [_pair(rng) for _ in range(3)]
    points = [list(p) for p in points]
    i = int(rng.integers(len(points)))
    pair, bad = _hostile_pair(rng)
    pool: list[tuple[Any, bool | None]] = [
        ([*points[:i], pair, *points[i + 1 :]], bad), ([], True), ([*points, [1500.0, 20.0]], True),
        ([*points, [-0.5, 20.0]], True), (points[0], True), ("points", True),
        ({"0": points[0]}, True), ([[*p, 0.0] for p in points], True), ([points], True),
    ]  # fmt: skip
    value, bad = pool[int(rng.integers(len(pool)))]
    if bad is None and isinstance(pair, list) and len(pair) == 2:
        inside = all(isinstance(v, float) and 0.0 <= v <= 1000.0 for v in pair)
        bad = None if inside else True
    case.doc[name] = value
    case.touch(name, f"{name} = {str(value)[:60]}", bool(bad))


def _endpoint(rng: np.random.Generator, case: Case) -> None:
    name = str(rng.choice(["start", "destination"]))
    pool: list[tuple[Any, bool | None]] = [
        ([0.0, 0.0] if name == "start" else [1000.0, 1000.0], False),
        ([100.0, 0.0], False), ([1100.0, 1100.0], False), ([-150.0, 0.0], True),
        (_pair(rng, -100.0, 1100.0), None), _hostile_pair(rng),
    ]  # fmt: skip
    value, bad = pool[int(rng.integers(len(pool)))]
    case.doc[name] = value
    case.touch(name, f"{name} = {value!r}", bool(bad))


def _square(rng: np.random.Generator, case: Case) -> None:
    name = str(rng.choice(["ue_square", "flight_square"]))
    lo, hi = (0.0, 1000.0) if name == "ue_square" else (-100.0, 1100.0)
    pool: list[tuple[Any, bool | None]] = [
        ([hi, lo], True), ([lo, lo], True), ([lo], True), ([lo, hi, 0.0], True),
        ([lo, "1000"], True), ([lo - 100.0, hi + 100.0], None), ([lo, 1e300], None),
        ([_Token("NaN"), hi], True), (lo, True),
    ]  # fmt: skip
    value, bad = pool[int(rng.integers(len(pool)))]
    case.doc[name] = value
    case.touch(name, f"{name} = {value!r}", bool(bad))


def _keys(rng: np.random.Generator, case: Case) -> None:
    what = int(rng.integers(5))
    if what == 0:
        name = str(rng.choice(list(case.doc)))
        del case.doc[name]
        case.touch(name, f"without {name}", name in ("mbs", "ue"))
    elif what == 1:
        name = str(rng.choice(["extra", "H_uav", "", "constraint", "t", "mbs "]))
        case.doc[name] = 1.0
        case.touch(name or "''", f"extra key {name!r}", True)
    elif what == 2:
        name = str(rng.choice(list(case.doc)))
        case.duplicate = name
        case.touch(f"'{name}'", f"{name} given twice", True, key="duplicate key")
    elif what == 3:
        case.doc = [case.doc]
        case.touch("JSON object", "wrapped in a list", True, key="the document")
    else:
        case.doc = {"scenario": case.doc}
        case.touch("mbs", "wrapped in an object", True, key="the document")


def _mission(rng: np.random.Generator, case: Case) -> None:
    if rng.random() < 0.5:
        value, bad = [(80, False), (160, False), (240, False), (241, None), (8, None),
                      _hostile_number(rng, 240.0)][int(rng.integers(6))]  # fmt: skip
        case.doc["T"] = value
        case.touch("T", f"T = {value!r}", bool(bad))
        return
    k = len(case.doc["ue"]) if isinstance(case.doc.get("ue"), list) else 3
    number, bad_number = _hostile_number(rng, 1.0)
    pool: list[tuple[Any, bool | None]] = [
        ("pf", False), ("sum", False), ("p5", False), ("max", True), (3, True), (None, True),
        ({"name": "pf"}, True), ({"type": "weighted_pf", "weights": [1.0] * k}, False),
        ({"type": "weighted_pf", "weights": [number] * k}, bad_number),
        ({"type": "weighted_pf", "weights": [1.0] * (k + 1)}, True),
        ({"type": "energy_penalised", "base": "pf", "weight": 1e-3}, False),
        ({"type": "energy_penalised", "base": "sum", "weight": number}, bad_number),
        ({"type": "energy_penalised", "weight": "1e-3"}, True), ({"type": "nope"}, True),
        ({"type": "energy_penalised", "model": {"p0": 80.0, "P0": 1.0}}, True),
        ({"type": "energy_penalised", "model": [80.0]}, True),
    ]  # fmt: skip
    value, bad = pool[int(rng.integers(len(pool)))]
    case.doc["objective"] = value
    case.touch("objective", f"objective = {value!r}", bool(bad))
    case.names_by["objective"] |= {"weighted_pf", "energy_penalised", "energy weight", "RotaryWing"}


def _valid_entry(rng: np.random.Generator) -> dict[str, Any]:
    kind = int(rng.integers(5))
    if kind == 0:
        return {"type": "no_fly", "center": _pair(rng), "radius": float(rng.uniform(20, 300))}
    if kind == 1:
        c, r = np.asarray(_pair(rng, 150.0, 850.0)), float(rng.uniform(40.0, 250.0))
        a = np.sort(rng.uniform(0.0, 2 * math.pi, int(rng.integers(3, 7))))
        v = c + r * np.stack([np.cos(a), np.sin(a)], axis=1)
        return {"type": "no_fly", "polygon": np.round(v, 3).tolist()}
    if kind == 2:
        return {"type": "max_path_length", "metres": float(rng.uniform(1350.0, 3200.0))}
    if kind == 3:
        entry: dict[str, Any] = {"type": "energy_budget", "joules": float(rng.uniform(2e4, 5e4))}
        if rng.random() < 0.3:
            entry["model"] = {"p0": float(rng.uniform(50.0, 100.0))}
        return entry
    return {"type": "min_rate", "r_min": float(rng.uniform(0.0, 0.5))}


def _constraints(rng: np.random.Generator, case: Case, mutate: bool = True) -> None:
    """Valid entries, then maybe one of them mutated, or the list itself malformed (without
    ``mutate``: valid entries only, none the DP refuses)."""
    entries = [_valid_entry(rng) for _ in range(int(rng.integers(1, 4)))]
    if not mutate:
        entries = [e for e in entries if e["type"] != "min_rate"]
    case.doc["constraints"] = entries
    case.touch("constraints", f"constraints {entries}", False)
    case.names_by["constraints"] |= CONSTRAINT_NAMES | {e["type"] for e in entries}
    if not mutate or rng.random() < 0.5:
        return
    e = entries[int(rng.integers(len(entries)))]
    what = int(rng.integers(6))
    if what == 0:
        key = str(rng.choice([k for k in e if k != "type"]))
        if key == "center":
            value, bad = _hostile_pair(rng)
        elif key in ("polygon", "model"):
            value, bad = [[0, 0], [1, 0]], True
        else:
            value, bad = _hostile_number(rng, 200.0 if key != "joules" else 3e4)
        if bad is None and isinstance(value, int | float) and value <= 0 and key != "r_min":
            bad = True
        e[key] = value
        case.touch(key, f"{e['type']}.{key} = {value!r}", bool(bad), key="constraints")
    elif what == 1:
        e.pop("type")
        case.touch("type", "an entry without a type", True, key="constraints")
    elif what == 2:
        e["type"] = str(rng.choice(["nofly", "NoFly", "", "energy"]))
        case.touch("constraint type", f"type {e['type']!r}", True, key="constraints")
    elif what == 3:
        e["extra"] = 1
        case.touch("extra", "an entry with an extra field", True, key="constraints")
    elif what == 4:
        e["model"] = {"p0": 80.0, str(rng.choice(["nope", "P0"])): 1.0}
        case.touch(
            "model", f"{e['type']} with a model of an unknown parameter", True, key="constraints"
        )
    else:
        case.doc["constraints"] = [[entries], {"type": "x"}, "no_fly", 3][int(rng.integers(4))]
        case.touch("constraints", f"constraints = {case.doc['constraints']!r}", True)
    case.names_by["constraints"] |= CONSTRAINT_NAMES | {e["type"] for e in entries if e.get("type")}


MUTATIONS: tuple[Callable[[np.random.Generator, Case], None], ...] = (
    _scalar, _scalar, _choice, _backhaul, _points, _endpoint, _square, _keys, _mission,
    _mission, _constraints, _constraints,
)  # fmt: skip


def make_case(i: int) -> Case:
    """File ``i`` of the loop (its own generator: reproducible alone)."""
    rng = np.random.default_rng((SEED, i))
    doc = {
        "mbs": [_pair(rng) for _ in range(int(rng.integers(1, 4)))],
        "ue": [_pair(rng) for _ in range(int(rng.integers(3, 13)))],
    }
    case = Case(doc)
    n = int(rng.integers(MAX_MUTATIONS + 1))
    if n == 0:
        _constraints(rng, case, mutate=False)
    for _ in range(n):
        if not isinstance(case.doc, dict):
            break
        MUTATIONS[int(rng.integers(len(MUTATIONS)))](rng, case)
    return case


# ---------------------------------------------------------------------------- the checks
def _on_default_grid(doc: dict[str, Any]) -> bool:
    defaults = {"grid_spacing": 100.0, "flight_square": [-100.0, 1100.0], "v_max": 17.7,
                "delta": 8.0, "start": [0.0, 0.0], "destination": [1000.0, 1000.0]}  # fmt: skip
    return all(doc.get(k, v) == v for k, v in defaults.items())


def _check_solved(case: Case, o: Outcome, result: Path) -> str | None:
    """Why a solved file's result is wrong, or None."""
    if case.bad:
        return "garbage accepted: a surely bad file was solved"
    res = json.loads(result.read_text())
    doc = case.doc
    wp = np.asarray(res["waypoints"], dtype=float)
    start, dest = doc.get("start", [0.0, 0.0]), doc.get("destination", [1000.0, 1000.0])
    if not (np.allclose(wp[0], start, atol=TOL["position_abs"], rtol=0)
            and np.allclose(wp[-1], dest, atol=TOL["position_abs"], rtol=0)):  # fmt: skip
        return f"the path runs {wp[0]} -> {wp[-1]}, not {start} -> {dest}"
    v_max = float(doc.get("v_max", 17.7))
    steps = np.hypot(*np.diff(wp, axis=0).T) / res["dt"]
    if steps.max(initial=0.0) > v_max * (1 + TOL["speed_rel"]):
        return f"a step at {steps.max()} m/s > v_max {v_max}"
    if not (res["ok"] and math.isfinite(res["objective"])):
        return f"exit 0 with ok={res['ok']}, objective={res['objective']}"
    entries = doc.get("constraints") or []
    entries = [entries] if isinstance(entries, dict) else entries
    verdicts = res["constraints"]
    if len(verdicts) != len(entries):
        return f"{len(verdicts)} verdicts for {len(entries)} constraints"
    f = flight(wp, res["dt"], v_max)
    for entry, verdict in zip(entries, verdicts, strict=True):
        j = judge(entry, f, TOL["sampled_sum_rel"])
        why = contradicts(j, verdict, TOL["sampled_sum_rel"])
        if why is None and not verdict["satisfied"]:
            why = "a solved DP breaks its constraint"
        if why is not None:
            return f"{verdict['constraint']}: {why}"
    return None


def _check_refused(case: Case, o: Outcome) -> str | None:
    if (why := not_refused(o)) is not None:
        return why
    line = o.err.strip()
    if "internal error" in line:
        return "an internal error"
    if SIZE_REFUSAL in line and "fits" in line:
        return None
    if not any(name in line for name in case.names):
        return f"the refusal names none of {sorted(case.names)}"
    return None


def _check_infeasible(case: Case, o: Outcome) -> str | None:
    if case.bad:
        return "garbage accepted: a surely bad file reached a solve"
    if (why := not_infeasible(o)) is not None:
        return why
    doc = case.doc
    entries = doc.get("constraints") or []
    entries = [entries] if isinstance(entries, dict) else entries
    if not _on_default_grid(doc) or any(
        e["type"] == "min_rate" or (e["type"] == "energy_budget" and e.get("model"))
        for e in entries
    ):
        return None  # the grid search knows the paper's grid and the default power model
    n_steps = round(float(doc.get("T", 240.0)) / 8.0)
    if entries_feasible(entries, n_steps, 8.0, strict=True, rel=TOL["budget_band_rel"]):
        return "the DP says infeasible, but the grid search finds a path keeping everything"
    return None


def classify(case: Case, o: Outcome, result: Path) -> tuple[str, str | None]:
    """The outcome's class and, for a wrong one, why."""
    if o.hang:
        return "hang", o.describe()
    if (why := broken(o)) is not None:
        return "crash or traceback", why
    if o.code == 0:
        return "solved", _check_solved(case, o, result)
    if o.code == 2:
        return "refused", _check_refused(case, o)
    if o.code == 1:
        if "internal error" in o.err:
            return "internal error", o.err.strip()
        return "infeasible", _check_infeasible(case, o)
    return f"exit {o.code}", o.describe()


#: Findings of this loop outside the command line's and the checks' code, each reported with
#: its row in test_hostile_probes (a strict xfail): what, and whether an outcome is it. A
#: file showing one is counted apart; the test then xfails naming them, and passes once they
#: are fixed (remove the entry with its row's mark).
KNOWN: dict[str, Callable[[Case, Outcome], bool]] = {}  # none open


def test_fuzzed_scenario_files_are_solved_refused_or_infeasible(
    worker: Worker, tmp_path: Path
) -> None:
    counts: Counter[str] = Counter()
    known: Counter[str] = Counter()
    wrong: list[str] = []
    for i in range(N_FILES):
        case = make_case(i)
        path, result = tmp_path / f"s{i}.json", tmp_path / f"r{i}.json"
        path.write_text(case.text())
        o = worker.cli(["solve", path.name, "--out", result.name], tmp_path)
        kind, why = classify(case, o, result)
        finding = next((k for k, f in KNOWN.items() if f(case, o)), None) if why else None
        if finding is not None:
            known[finding] += 1
            continue
        counts[kind] += 1
        if counts["crash or traceback"] + counts["hang"] >= 3:  # the rest would repeat it, slowly
            wrong.append(f"stopped at file {i}: the worker keeps dying or hanging")
            break
        if why is not None:
            line = (o.err.strip() or o.out.strip())[:300]
            wrong.append(f"file {i} ({'; '.join(case.notes)[:400]}): {kind}: {why}: {line}")
    print(dict(counts), dict(known))
    assert not wrong, "\n".join(wrong[:20])
    # the loop exercises every accepted outcome, not refusals alone
    assert counts["solved"] >= N_FILES // 8, counts
    assert counts["refused"] >= N_FILES // 4, counts
    assert counts["infeasible"] >= N_FILES // 40, counts
    assert set(counts) == {"solved", "refused", "infeasible"}, counts
    if known:
        pytest.xfail(f"known findings, left to their owners: {dict(known)}")
