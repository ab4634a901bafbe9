"""Shared canonical problems with known answers, for every test module.

The reference vectors live in ``tests/data`` (see its README): the paper's network
``network.json`` and the independent test vectors ``values.json``. They are located
from this file, never from an absolute path or the working directory, so the suite
runs from any clone, wherever it is checked out and wherever pytest is started.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
from collections.abc import Iterator
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from trajopt.model.scenario import Scenario
from trajopt.problem.constraints import NoFly

#: The repository root (this file is ``<repo>/tests/problems.py``).
REPO_ROOT: Path = Path(__file__).resolve().parents[1]
#: The reference vectors, committed with the tests (``tests/data``).
REFERENCE_DIR: Path = Path(__file__).resolve().parent / "data"


@lru_cache(maxsize=1)
def reference_values() -> dict[str, Any]:
    """The parsed ``tests/data/values.json`` (test vectors of the formulas of docs/model.md)."""
    return json.loads((REFERENCE_DIR / "values.json").read_text(encoding="utf-8"))


@lru_cache(maxsize=1)
def reference_network() -> dict[str, Any]:
    """The parsed ``tests/data/network.json``, the paper's network (4 MBSs, 100 UEs)."""
    return json.loads((REFERENCE_DIR / "network.json").read_text(encoding="utf-8"))


@lru_cache(maxsize=1)
def reference_beyond() -> dict[str, Any]:
    """The parsed ``tests/data/beyond.json`` (test vectors of docs/model.md's *Beyond the
    paper*: the power law, constrained DP optima, several UAVs, altitude)."""
    return json.loads((REFERENCE_DIR / "beyond.json").read_text(encoding="utf-8"))


def reference_scenario(**overrides: Any) -> Scenario:
    """The reference network with Table I defaults, plus ``overrides`` (e.g. ``uav_link``)."""
    net = reference_network()
    return Scenario(mbs=net["mbs"], ue=net["ue"], **overrides)


def random_scenario(seed: int, n_mbs: int = 4, n_ue: int = 100, **overrides: Any) -> Scenario:
    """A network drawn independently of ``trajopt.model.network`` (its own seeded generator).

    MBSs and UEs are uniform in the default UE square ``[0, 1000]^2`` m.
    """
    rng = np.random.default_rng(seed)
    lo, hi = overrides.get("ue_square", (0.0, 1000.0))
    mbs = rng.uniform(lo, hi, size=(n_mbs, 2))
    ue = rng.uniform(lo, hi, size=(n_ue, 2))
    return Scenario(mbs=mbs, ue=ue, **overrides)


def tiny_grid_scenario(
    seed: int = 0,
    *,
    n_nodes: int = 4,
    spacing: float = 100.0,
    n_mbs: int = 2,
    n_ue: int = 12,
    **overrides: Any,
) -> Scenario:
    """A scenario whose DP grid has ``n_nodes x n_nodes`` nodes, for brute force.

    The flight square is ``[0, (n_nodes - 1) spacing]^2`` and equals the UE square;
    start is the corner (0, 0) and destination the opposite corner. ``v_max`` is
    chosen so diagonal moves (``spacing * sqrt 2`` per ``delta``) are allowed, and
    ``T = N delta`` with ``N >= n_nodes - 1`` is feasible.
    """
    side = (n_nodes - 1) * spacing
    rng = np.random.default_rng(seed)
    params: dict[str, Any] = {
        "ue_square": (0.0, side),
        "flight_square": (0.0, side),
        "grid_spacing": spacing,
        "start": (0.0, 0.0),
        "destination": (side, side),
        "delta": 8.0,
        "v_max": 17.7 * spacing / 100.0,
    }
    params.update(overrides)
    lo, hi = params["ue_square"]
    mbs = rng.uniform(lo, hi, size=(n_mbs, 2))
    ue = rng.uniform(lo, hi, size=(n_ue, 2))
    return Scenario(mbs=mbs, ue=ue, **params)


#: No-fly zones on the 3 x 3 grid of :func:`tiny_grid_scenario` (nodes 0, 100, 200 m) that
#: bind on seed 0, whose free optimum flies the diagonal through the centre: one removes the
#: centre node, one only the two diagonals about (150, 150), one (a triangle) only moves.
TINY_ZONES = {
    "the centre node": NoFly((100.0, 100.0), 60.0),
    "two diagonals, no node": NoFly((150.0, 150.0), 40.0),
    "a triangle": NoFly(polygon=[(20.0, 60.0), (90.0, 30.0), (90.0, 130.0)]),
}


#: Scenario overrides of every case of ``values.json["network_results"]`` (how the
#: independent implementation named its options; docs/model.md for their meaning).
REFERENCE_CASES: dict[str, dict[str, Any]] = {
    "omni-hata": {},
    "fspl": {"uav_link": "fspl"},
    "mixture": {"uav_link": "mixture"},
    "dipole": {"antenna": "dipole"},
    "backhaul": {"backhaul": True},
    "backhaul-af-exact": {"backhaul": True, "af": "exact"},
    "backhaul-limited-share": {"backhaul": True, "relay_share": "backhaul_limited"},
    "backhaul-rma": {"backhaul": True, "backhaul_model": "rma"},
    "backhaul-mixture-dipole": {"backhaul": True, "uav_link": "mixture", "antenna": "dipole"},
}


def reference_case_scenario(case: str) -> Scenario:
    """The reference network with the options of ``network_results[case]``."""
    return reference_scenario(**REFERENCE_CASES[case])


def hata_oracle_db(d_m: Any, hb: float, hm: float, f_mhz: float) -> Any:
    """Okumura-Hata suburban loss [dB] typed from docs/model.md, independent of the channel.

    ``d_m``: 3D distance in metres (scalar or array); heights in metres; carrier in MHz.
    """
    lf = np.log10(f_mhz)
    a = (1.1 * lf - 0.7) * hm - (1.56 * lf - 0.8)
    return (
        69.55
        + 26.16 * lf
        - 13.82 * np.log10(hb)
        - a
        + (44.9 - 6.55 * np.log10(hb)) * np.log10(np.asarray(d_m) / 1000.0)
        - 2 * np.log10(f_mhz / 28) ** 2
        - 5.4
    )


def rotary_power(v: Any) -> Any:
    """docs/model.md's rotary-wing ``P(V)`` [W] at speeds ``v`` [m/s], typed from the page
    (Zeng, Xu and Zhang's parameters), independent of :mod:`trajopt.motion.energy`."""
    p0, pi, u, v0, d0, rho, s, a = 79.86, 88.63, 120.0, 4.03, 0.6, 1.225, 0.05, 0.503
    induced = np.sqrt(np.sqrt(1 + v**4 / (4 * v0**4)) - v**2 / (2 * v0**2))
    return p0 * (1 + 3 * v**2 / u**2) + pi * induced + 0.5 * d0 * rho * s * a * v**3


def polygon_depth(pts: Any, verts: Any) -> Any:
    """How far inside the convex polygon ``verts`` each point ``(P, 2)`` lies [m] (negative
    outside), from its faces' outward normals, independent of :class:`trajopt.NoFly`."""
    v = np.asarray(verts, dtype=float)
    if np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]) < 0:
        v = v[::-1]  # counter-clockwise
    e = np.roll(v, -1, axis=0) - v
    n = np.stack([e[:, 1], -e[:, 0]], axis=1) / np.linalg.norm(e, axis=1)[:, None]
    return np.min(np.einsum("fj,fj->f", n, v)[None, :] - np.asarray(pts) @ n.T, axis=1)


def flown_samples(res: Any, dt: float) -> Any:
    """A result's trajectory as flown, its positions ``(M+1, 2)`` every ``dt`` [s]."""
    m = round(res.T / dt)
    return np.asarray(res.trajectory.sample(np.linspace(0.0, res.T, m + 1)))


def kept_as_flown(
    sc: Scenario, res: Any, c: Any, sample_dts: tuple[float, ...] = (0.1,),
    energy_rel: float | None = None,
) -> bool:  # fmt: skip
    """Whether a result keeps the constraint ``c`` as flown, by the samples of its flight
    every ``sample_dts`` [s] and formulas typed here: a zone at every sample of each; the
    length and the energy from the chords between the finest ones (a chord is never longer
    than its arc; the energy of the chords' speeds is within ``energy_rel``, default
    ``budget_rel``, of the flight's); a floor on the rates at the waypoints."""
    from tolerances import TOL

    import trajopt

    if isinstance(c, trajopt.NoFly):
        for dt in sample_dts:
            pts = flown_samples(res, dt)
            if c.is_disc:
                depth = c.radius - np.hypot(pts[:, 0] - c.center[0], pts[:, 1] - c.center[1])
            else:
                depth = polygon_depth(pts, c.polygon)
            if depth.max() > TOL["nofly_abs_m"]:
                return False
        return True
    dt = min(sample_dts)
    step = np.hypot(*np.diff(flown_samples(res, dt), axis=0).T)
    if isinstance(c, trajopt.MaxPathLength):
        return bool(step.sum() <= c.metres * (1 + TOL["budget_rel"]))
    if isinstance(c, trajopt.EnergyBudget):
        used = float(np.sum(rotary_power(step / dt)) * dt)
        return used <= c.joules * (1 + (TOL["budget_rel"] if energy_rel is None else energy_rel))
    if isinstance(c, trajopt.MinRate):
        capacity = trajopt.rate_matrix(sc, res.waypoints[:-1]).mean(axis=0)
        ues = np.arange(sc.n_ue) if c.users is None else np.asarray(c.users)
        return bool(np.all(capacity[ues] >= np.asarray(c.r_min) * (1 - TOL["budget_rel"])))
    raise AssertionError(f"no check typed for {c!r}")


#: The keys a result JSON (``Result.to_dict``, ``trajopt solve --out``) must hold (issue 2).
RESULT_KEYS: frozenset[str] = frozenset(
    {"method", "status", "objective", "waypoints", "dt", "capacity", "outage",
     "per_ue_capacity", "solve_time_s"}
)  # fmt: skip


@contextlib.contextmanager
def held_elsewhere(code: str, *args: str) -> Iterator[subprocess.Popen[str]]:
    """Run ``code`` (``sys.argv[1:]`` = ``args``) in a fresh interpreter until it prints
    ``held`` (it then holds a lock, and sleeps); yield the process, killed with SIGKILL
    on exit (the operating system drops its locks)."""
    proc = subprocess.Popen([sys.executable, "-c", code, *args], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "held"
        yield proc
    finally:
        proc.kill()
        proc.wait()


def only_where_direct_backends_apply() -> Any:
    """A ``pytestmark`` that skips a module's tests where the installed CVXPY is not one the
    direct backends read (``trajopt.solvers.cvxpy_compiled.SUPPORTED_CVXPY``): there they
    build nothing, and ``tests/test_direct_switch.py`` checks that the methods run as
    they do with the backends switched off."""
    import pytest

    from trajopt.solvers import cvxpy_compiled

    return pytest.mark.skipif(
        not cvxpy_compiled.version_supported(),
        reason=f"the direct backends are written for CVXPY {cvxpy_compiled.SUPPORTED_CVXPY}",
    )


def synthetic_sweep(cap: dict[str, float], spread: float, networks: int = 3) -> Any:
    """A :class:`trajopt.studies.engine.SweepResult` of the bezier study without solving: on
    ``networks`` networks, capacity ``cap[variant] + spread * seed``, outage ``1 -`` that,
    at T = 80 and 240 s (the report's inputs, with known statistics)."""
    from trajopt.studies import engine as eng

    config = eng.SweepConfig(
        studies=("bezier",), networks=networks, n_ue=10, t_grid=(80.0, 240.0),
        extra_methods=(),
    )  # fmt: skip
    rows = []
    for t in eng.build_tasks(config):
        c = cap[t.variant] + spread * t.seed
        rows.append(
            {
                **{col: None for col in eng.COLUMNS},
                **t.labels,
                "status": "optimal",
                "ok": True,
                "capacity": c,
                "outage": 1.0 - c,
                "objective": c,
                "error": "",
                "key": "k",
                "waypoints": None,
            }
        )
    rows.sort(key=eng.sort_key)
    return eng.SweepResult(rows, config, len(rows), len(rows), 0, 0)
