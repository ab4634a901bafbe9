"""The probes of the hostile review, replayed as a table.

Each row is a ``trajopt ...`` command line run in-process through :func:`trajopt.cli.main`,
or a Python call, in the probe process under a hang cap (:mod:`hostile_runner`), with the
outcome it must have: exit status 2 and one line on stderr naming the field (bad input),
1 with the mission's cause (infeasible), 0 (done), or the exception a Python call must
raise, with a one-line message naming the argument; never a traceback, a hang or a crash.
A finding outside the command line's and the checks' code gets its row as a strict
``xfail``, the reproduction for the owners of that code (fixing it fails the row until the
mark goes).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from hostile_runner import (
    Outcome,
    Worker,
    infeasible_cause,
    python_refusal,
    refusal_line,
    solved,
)

pytestmark = pytest.mark.slow

#: The two-MBS network of docs/posing.md's scenario file, without its problem.
NETWORK = {"mbs": [[200, 300], [800, 700]], "ue": [[100, 100], [500, 400], [900, 900]]}


def _file(**changes: Any) -> str:
    return json.dumps({**NETWORK, **changes})


@dataclass(frozen=True)
class Probe:
    """One probe and the outcome it must have.

    ``argv``: a command line (``files`` written in its folder first); or ``python``: source
    run with ``trajopt``, ``np`` and ``math`` imported. ``code``: the exit status of a
    command line; ``raises``: the exception class a Python call must raise (``None``: it
    must return, leaving ``result`` true). ``names``: what the outcome's line must contain;
    ``nowhere``: what must appear in no output, Python-level or from C; ``absent``: paths
    that must not exist afterwards; ``max_chars``: the longest line allowed.
    """

    argv: tuple[str, ...] = ()
    python: str | None = None
    files: Mapping[str, str] = field(default_factory=dict)
    code: int | None = None
    raises: str | None = None
    names: tuple[str, ...] = ()
    nowhere: tuple[str, ...] = ()
    absent: tuple[str, ...] = ()
    max_chars: int = 2000


def _cli(*argv: str, code: int = 2, **kw: Any) -> Probe:
    return Probe(argv=argv, code=code, **kw)


def _py(source: str, raises: str | None = "TrajoptError", **kw: Any) -> Probe:
    return Probe(python=source, raises=raises, **kw)


SC = "sc = trajopt.make_scenario(0)\n"

PROBES: dict[str, Probe] = {
    # requests beyond the limits: refused before anything runs, naming what would fit
    "ocp --h 0.001": _cli("solve", "--method", "ocp", "--h", "0.001",
                          names=("240000 intervals", "h >= ")),
    "ocp substeps=100000": _cli("solve", "--method", "ocp", "--set", "substeps=100000",
                                names=("100000 RK4 substeps", "substeps <= ")),
    "reproduce --workers 1000": _cli("reproduce", "--workers", "1000", "--out", "r",
                                     names=("--workers", "os.cpu_count()")),
    "compare --networks 1000000": _cli("compare", "--networks", "1000000", "--out", "o",
                                       names=("--networks 1000000", "--networks <= ")),
    "solve --T 1e9": _cli("solve", "--T", "1e9", names=("fits: T <= ",)),
    "solve --sample-dt 1e-9": _cli("solve", "--sample-dt", "1e-9", "--out", "r.json",
                                   names=("--sample-dt >= ",)),
    "--max-memory-gb 1e-9": _cli("--max-memory-gb", "1e-9", "solve",
                                 names=("no size of this request alone fits",)),
    # a spacing is a number, and a numpy scalar the number it is
    "--set spacing=true": _cli("solve", "--set", "spacing=true", names=("--set spacing",)),
    "--set spacing=1.0": _cli("solve", "--set", "spacing=1.0", names=("spacing >= ",)),
    "--set spacing='50'": _cli("solve", "--set", 'spacing="50"', names=("--set spacing",)),
    "spacing=True": _py(SC + "trajopt.solve(sc, 'dp', spacing=True)", names=("spacing",)),
    "spacing=1.0": _py(SC + "trajopt.solve(sc, 'dp', spacing=1.0)", raises="MemoryLimitError",
                       names=("spacing >= ",)),
    "spacing='50'": _py(SC + "trajopt.solve(sc, 'dp', spacing='50')", names=("spacing",)),
    "spacing=np.int64(1)": _py(SC + "trajopt.solve(sc, 'dp', spacing=np.int64(1))",
                               raises="MemoryLimitError", names=("spacing >= ",)),
    "spacing=np.float32(50)": _py(
        SC + "result = trajopt.solve(sc, 'dp', spacing=np.float32(50.0)).objective.hex() "
        "== trajopt.solve(sc, 'dp', spacing=50.0).objective.hex()", raises=None),
    # numbers the models cannot compute with
    "grid_spacing 1e-300": _cli("solve", "s.json", files={"s.json": _file(grid_spacing=1e-300)},
                                names=("grid_spacing >= ",), nowhere=("OverflowError",)),
    "carrier_mhz 1e-100": _cli("solve", "s.json", files={"s.json": _file(carrier_mhz=1e-100)},
                               names=("carrier_mhz = 1e-100",), nowhere=("Warning",)),
    "delta 5e-324": _cli("solve", "s.json", files={"s.json": _file(delta=5e-324)},
                         names=("delta must be larger",)),
    "T 1e300 in the file": _cli("solve", "s.json", files={"s.json": _file(T=1e300)},
                                names=("GiB", "fits: T <= "), max_chars=400),
    "rate_matrix nan": _py(SC + "trajopt.rate_matrix(sc, [[math.nan, 0.0]])",
                           names=("positions[0] must be finite",)),
    "rate_matrix 'ab'": _py(SC + "trajopt.rate_matrix(sc, 'ab')", names=("(P, 2)",)),
    "solve(None)": _py("trajopt.solve(None)", names=("got NoneType",)),
    "solve('scen.json')": _py("trajopt.solve('scen.json')", names=("got str",)),
    "--betas 1e300": _cli("solve", "--method", "ipopt", "--betas", "1e300",
                          names=("--betas", "(0, 1000000]"), nowhere=("CasADi",)),
    "--solver-option threads=1000000": _cli(
        "solve", "--method", "mip", "--solver-option", "threads=1000000",
        names=("threads of HIGHS", "os.cpu_count()")),
    # the file itself
    "a key given twice": _cli("solve", "s.json", names=("'h_uav' more than once",), files={
        "s.json": '{"mbs": [[1, 1]], "ue": [[2, 2]], "h_uav": 100, "h_uav": 120}'}),
    "a key given twice, nested": _cli("solve", "s.json", names=("'radius' more than once",),
                                      files={"s.json": _file()[:-1] + ', "constraints": [{"type"'
                                             ': "no_fly", "center": [0, 0], "radius": 1, '
                                             '"radius": 2}]}'}),
    "a number of 120 digits": _cli("solve", "s.json", files={
        "s.json": _file()[:-1] + ', "h_uav": ' + "1" * 120 + "}"}, names=("at line 1, column",)),
    "an empty key": _cli("solve", "s.json", files={"s.json": _file(**{"": 1})},
                         names=("unknown scenario key(s) ''",)),
    "T as a string": _cli("solve", "s.json", files={"s.json": _file(T="240")},
                          names=("T must be a positive number of seconds; got '240'",)),
    "T as true": _cli("solve", "s.json", files={"s.json": _file(T=True)},
                      names=("T must be a positive number of seconds; got True",)),
    "constraints 3": _cli("solve", "s.json", files={"s.json": _file(constraints=3)},
                          names=("constraints must be",)),
    "constraints 'no_fly'": _cli("solve", "s.json", files={"s.json": _file(constraints="no_fly")},
                                 names=("constraints must be",)),
    "an unknown constraint type": _cli("solve", "s.json", names=("constraint type 'nofly'",),
                                       files={"s.json": _file(constraints=[{"type": "nofly"}])}),
    "a zone of radius -1": _cli("solve", "s.json", names=("NoFly radius",), files={
        "s.json": _file(constraints=[{"type": "no_fly", "center": [0, 0], "radius": -1}])}),
    "a non-convex polygon": _cli("solve", "s.json", names=("convex",), files={"s.json": _file(
        constraints=[{"type": "no_fly", "polygon": [[0, 0], [1, 1], [1, 0], [0, 1]]}])}),
    # outputs and lists
    "scenario --out /nonexistent/dir/x.json": _cli(
        "scenario", "--out", "/nonexistent/dir/x.json", names=("--mkdir",),
        absent=("/nonexistent",)),
    "solve --out a folder": _cli("solve", "--out", ".", names=("is a folder",)),
    "--methods dp,dp": _cli("compare", "--methods", "dp,dp", "--out", "o",
                            names=("--methods names dp more than once",)),
    "--studies bezier,bezier": _cli("reproduce", "--studies", "bezier,bezier",
                                    names=("--studies names bezier more than once",)),
    "--cluster http://x": _cli("reproduce", "--cluster", "http://x", "--out", "r",
                               names=("--cluster",)),
    # networks above the point cap: the expected count and the drawn one
    "ppp lambda_ue 1e7": _cli("scenario", "--layout", "ppp", "--lambda-ue", "1e7", "--out",
                              "x.json", names=("lambda_ue", "above the cap")),
    "ppp drawn above the cap": _cli("scenario", "--layout", "ppp", "--lambda-ue", "1e6", "--out",
                                    "x.json", names=("1001639 points", "above the cap")),
    "make_scenario ppp 1e6": _py("trajopt.make_scenario(0, 'ppp', lambda_ue=1e6)",
                                 raises="MemoryLimitError", names=("1001639 points",)),
    # missions without a path: exit 1 and the cause
    "a zone over the start": _cli("solve", "s.json", code=1, names=("covers the start",), files={
        "s.json": _file(constraints=[{"type": "no_fly", "center": [0, 0], "radius": 50}])}),
    "a path budget below the line": _cli(
        "solve", "s.json", code=1, names=("shorter than the straight line",),
        files={"s.json": _file(constraints=[{"type": "max_path_length", "metres": 1000}])}),
    # what must work
    "docs/posing.md's zones and budgets": _cli(
        "solve", "s.json", code=0, names=("kept",), files={"s.json": _file(constraints=[
            {"type": "no_fly", "center": [500, 500], "radius": 150},
            {"type": "max_path_length", "metres": 2000},
            {"type": "energy_budget", "joules": 35000}])}),
    "four threads give the sequential bits": _py("""
import threading
scs = [trajopt.make_scenario(s, n_ue=20) for s in range(4)]
posed = [trajopt.NoFly(center=(500.0, 500.0), radius=150.0), trajopt.MaxPathLength(2000.0)]
def fingerprint(sc, method):
    kw = {"constraints": posed} if method == "dp-posed" else {}
    r = trajopt.solve(sc, method.removesuffix("-posed"), "pf", 160.0 if kw else 80.0, **kw)
    return str(r.status), r.objective.hex(), r.waypoints.tobytes().hex()
jobs = [(i, m) for i in range(4) for m in ("dp", "dp-posed", "ipopt", "sca", "ocp", "mip")]
alone = {j: fingerprint(scs[j[0]], j[1]) for j in jobs}
trajopt.clear_caches()
threaded = {}
def run(share):
    for j in share:
        threaded[j] = fingerprint(scs[j[0]], j[1])
pool = [threading.Thread(target=run, args=(jobs[k::4],)) for k in range(4)]
for t in pool:
    t.start()
for t in pool:
    t.join()
result = threaded == alone and all(s == "optimal" for s, _, _ in alone.values())
""", raises=None),
    "Ctrl-C inside IPOPT's callbacks": _py("""
import contextlib, io, importlib, os, signal
from trajopt.cli import main
cached = importlib.import_module("trajopt.formulations.ocp.cached")
evaluate, calls = cached._Shared.eval_buffer, []
def interrupted(self, *args):  # a real SIGINT, delivered while IPOPT waits on Python
    calls.append(1)
    if len(calls) == 5:
        os.kill(os.getpid(), signal.SIGINT)
    return evaluate(self, *args)
cached._Shared.eval_buffer = interrupted
err = io.StringIO()
try:
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        code = main(["solve", "--method", "ocp"])
finally:
    cached._Shared.eval_buffer = evaluate
result = code == 130 and err.getvalue() == "trajopt: interrupted\\n" and len(calls) == 5
""", raises=None),
    # findings of this tier, fixed where they were
    "an energy model of an unknown parameter": _cli(
        "solve", "s.json", names=("nope",), files={"s.json": _file(constraints=[
            {"type": "energy_budget", "joules": 40000, "model": {"nope": 1}}])}),
    "an objective's energy model of an unknown parameter": _cli(
        "solve", "s.json", names=("nope",), files={"s.json": _file(
            objective={"type": "energy_penalised", "model": {"nope": 1}})}),
    "an objective's energy model that is a list": _cli(
        "solve", "s.json", names=("model",), files={"s.json": _file(
            objective={"type": "energy_penalised", "model": [1, 2]})}),
    "an energy weight of 1e308": _cli(
        "solve", "s.json", names=("weight",), nowhere=("RuntimeWarning",), files={"s.json": _file(
            objective={"type": "energy_penalised", "weight": 1e308})}),
    "pf weights of 1e308": _cli(
        "solve", "s.json", names=("weights",), nowhere=("RuntimeWarning",), files={"s.json": _file(
            objective={"type": "weighted_pf", "weights": [1e308] * 3})}),
    "mip --no-fly [[1e308, 1]]": _cli(
        "solve", "--method", "mip", "--no-fly", "[[1e308, 1]]", names=("no_fly[0]",),
        nowhere=("RuntimeWarning",)),
    "Problem.from_dict constraints 3": _py(
        "trajopt.Problem.from_dict({'mbs': [[1, 1]], 'ue': [[2, 2]], 'constraints': 3})",
        names=("constraints",)),
}  # fmt: skip


def _check(p: Probe, o: Outcome) -> str:
    """The outcome's line (what ``names`` must be found in) once the outcome is right."""
    if p.python is not None:
        if p.raises is None:
            assert not o.hang and o.crash is None and "raised" not in o.reply, o.describe()
            assert o.reply.get("value") is True, o.describe()
            return ""
        return python_refusal(o, p.raises)
    if p.code == 2:
        return refusal_line(o)
    if p.code == 1:
        return "\n".join(infeasible_cause(o))
    assert p.code == 0, p
    return solved(o)


@pytest.mark.parametrize("probe", list(PROBES.values()), ids=list(PROBES))
def test_a_probe_has_its_outcome(probe: Probe, worker: Worker, tmp_path: Path) -> None:
    for name, text in probe.files.items():
        (tmp_path / name).write_text(text)
    if probe.python is not None:
        o = worker.python(probe.python, tmp_path)
    else:
        o = worker.cli(list(probe.argv), tmp_path)
    line = _check(probe, o)
    for needle in probe.names:
        assert needle in line, (needle, line)
    assert all(len(x) <= probe.max_chars for x in line.splitlines()), line
    for word in probe.nowhere:
        assert word not in o.texts(), (word, o.describe())
    for path in probe.absent:
        assert not Path(path).exists(), path


# ---------------------------------------------------------------------------- results travel
#: Every method's Result (and the variants whose trajectory carries more), pickled in the
#: probe process; the digest of what each saves exactly and of its flight sampled densely.
_PICKLE = """
import hashlib, json
from pathlib import Path
sc = trajopt.Scenario(mbs=[[200, 300], [800, 700]], ue=[[100, 100], [500, 400], [900, 900]])
runs = {m: (m, {}) for m in trajopt.METHODS}
runs.update({
    "dp+bezier": ("dp", {"smooth": "bezier"}),
    "dp-posed": ("dp", {"constraints": [trajopt.NoFly(center=(500.0, 450.0), radius=120.0),
                                        trajopt.EnergyBudget(30000.0)], "T": 160.0}),
    "ocp-hs": ("ocp", {"transcription": "hermite-simpson"}),
    "ocp-unicycle": ("ocp", {"vehicle": "unicycle", "h": 4.0}),
    "sca-ocp": ("sca", {"formulation": "ocp"}),
})
results = {k: trajopt.solve(sc, m, "pf", **{"T": 80.0, **kw}) for k, (m, kw) in runs.items()}
Path("results.pkl").write_bytes(pickle.dumps(results))
def digest(r):
    h = hashlib.sha256(json.dumps(r.to_dict(exact=True), sort_keys=True).encode())
    t = np.linspace(0.0, r.T, round(r.T / 0.01) + 1)
    h.update(np.ascontiguousarray(r.trajectory.sample(t)).tobytes())
    return [str(r.status), h.hexdigest()]
result = {k: digest(r) for k, r in results.items()}
"""

_UNPICKLE = (
    _PICKLE[: _PICKLE.index("results = ")]
    + ("results = pickle.loads(Path('results.pkl').read_bytes())\n")
    + _PICKLE[_PICKLE.index("def digest") :]
)


def test_every_methods_result_unpickles_in_another_process_to_the_same_bits(
    worker: Worker, tmp_path: Path
) -> None:
    """Pickled in one process and unpickled in a fresh one (a Dask worker's path): the saved
    result and the flight sampled every 0.01 s have the same digest."""
    there = worker.python(_PICKLE, tmp_path)
    assert "value" in there.reply, there.describe()
    saved = there.reply["value"]
    assert all(status == "optimal" for status, _ in saved.values()), saved
    fresh = Worker()
    try:
        here = fresh.python(_UNPICKLE, tmp_path)
    finally:
        fresh.close()
    assert here.reply.get("value") == saved, here.describe()


def test_the_table_covers_the_reviews_probes() -> None:
    """The brief's list, each a row (so dropping one fails)."""
    must = ["ocp --h 0.001", "ocp substeps=100000", "reproduce --workers 1000",
            "compare --networks 1000000", "spacing=True", "spacing=1.0", "spacing='50'",
            "spacing=np.int64(1)", "grid_spacing 1e-300", "carrier_mhz 1e-100", "rate_matrix nan",
            "rate_matrix 'ab'", "solve(None)", "solve('scen.json')", "--betas 1e300",
            "a key given twice", "scenario --out /nonexistent/dir/x.json", "--methods dp,dp",
            "--solver-option threads=1000000", "ppp drawn above the cap",
            "four threads give the sequential bits"]  # fmt: skip
    assert not [m for m in must if m not in PROBES]
