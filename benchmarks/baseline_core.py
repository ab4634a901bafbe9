"""The pure-Python baseline of ``bench_core.py`` and its validation against the reference.

A straightforward, unvectorised implementation of the core pipeline in plain Python
(``math`` and lists, no NumPy in the hot loops), written from docs/model.md
independently of ``trajopt.model.channel`` and ``trajopt.solvers.dp``:

* MBS -> UE powers by a loop over UE-MBS pairs (:func:`naive_mbs_powers`);
* the per-step ``pf`` objective at each UAV position by loops over positions, UEs and
  transmitters: association, SIR, round-robin rates (:func:`naive_rewards`);
* the DP grid rebuilt by hand (:class:`NaiveGrid`) and a Bellman recursion with loops
  over steps, nodes and actions, then the rollout (:func:`naive_bellman`).

Constants of the path loss are hoisted out of the loops so the baseline is not a straw
man. :func:`check_baseline_reference` validates it on its own against the reference
vectors committed with the tests (``tests/data/values.json`` and ``network.json``), so
that it is an independent oracle, not a copy of the code it is compared with;
:func:`check_rewards` and :func:`check_values` compare it with trajopt's results.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from trajopt.formulations.grid import ACTIONS
from trajopt.model.scenario import Scenario

#: Relative tolerance of every check.
RTOL = 1e-9
#: Mission duration of the reference DP optimum (``dp_T240_pf``) [s].
REFERENCE_T = 240.0
#: The reference vectors the tests use, located from this file (``<repo>/benchmarks``)
#: so the default holds wherever the repository is cloned and the script is started.
REFERENCE_VALUES = Path(__file__).resolve().parents[1] / "tests" / "data" / "values.json"


def _loss_coefficients(model: str, sc: Scenario, h_tx: float) -> tuple[float, float, float]:
    """Path loss as ``L = a + b log10(d * scale)`` [dB], ``d`` the 3D distance in metres.

    Hata suburban (d in km) or FSPL (d in m), written out from docs/model.md
    independently of ``trajopt.model.channel``.
    """
    f = sc.carrier_mhz
    if model == "hata":
        lf = math.log10(f)
        a_hm = (1.1 * lf - 0.7) * sc.h_ue - (1.56 * lf - 0.8)
        lhb = math.log10(h_tx)
        a = 69.55 + 26.16 * lf - 13.82 * lhb - a_hm - 2.0 * math.log10(f / 28.0) ** 2 - 5.4
        return a, 44.9 - 6.55 * lhb, 1e-3
    if model == "fspl":
        return 20.0 * math.log10(f) - 27.55, 20.0, 1.0
    raise ValueError(f"baseline knows uav_link 'hata' and 'fspl'; got {model!r}")


def naive_mbs_powers(sc: Scenario) -> list[list[float]]:
    """Power [mW] received by each UE from each MBS, ``K`` lists of ``M``, by loops."""
    a, b, scale = _loss_coefficients("hata", sc, sc.h_mbs)
    dh2 = (sc.h_mbs - sc.h_ue) ** 2
    out = []
    for ux, uy in sc.ue.tolist():
        row = []
        for mx, my in sc.mbs.tolist():
            d = math.sqrt((ux - mx) ** 2 + (uy - my) ** 2 + dh2)
            row.append(10.0 ** ((sc.p_mbs_dbm - (a + b * math.log10(d * scale))) / 10.0))
        out.append(row)
    return out


def naive_rewards(
    sc: Scenario, s_mbs: list[list[float]], positions: Sequence[Sequence[float]]
) -> list[float]:
    """Per-step ``pf`` objective ``sum_k log10 R_k`` at each UAV position, by loops.

    For each position: UAV -> UE powers, strongest transmitter (lowest index on
    ties, MBSs before the UAV), SIR against the sum of every other transmitter,
    cell sizes, round-robin rates ``log2(1 + SIR) / N_cell``.
    """
    a, b, scale = _loss_coefficients(sc.uav_link, sc, sc.h_uav)
    dh2 = (sc.h_uav - sc.h_ue) ** 2
    ues = sc.ue.tolist()
    n_tx = sc.n_mbs + 1
    out = []
    for x, y in positions:
        serving = []
        sirs = []
        for k, (ux, uy) in enumerate(ues):
            d = math.sqrt((x - ux) ** 2 + (y - uy) ** 2 + dh2)
            s_uav = 10.0 ** ((sc.p_uav_dbm - (a + b * math.log10(d * scale))) / 10.0)
            powers = [*s_mbs[k], s_uav]
            best = 0
            for j in range(1, n_tx):
                if powers[j] > powers[best]:
                    best = j
            interference = 0.0
            for j in range(n_tx):
                if j != best:
                    interference += powers[j]
            serving.append(best)
            sirs.append(powers[best] / interference)
        counts = [0] * n_tx
        for s in serving:
            counts[s] += 1
        c = 0.0
        for s, sir in zip(serving, sirs, strict=True):
            c += math.log10(math.log2(1.0 + sir) / counts[s])
        out.append(c)
    return out


@dataclass
class NaiveGrid:
    """The DP grid rebuilt by hand: ``n x n`` nodes, node ``g = ix * n + iy``."""

    n: int
    coords: list[float]
    moves: list[tuple[int, int]]
    start: int
    destination: int

    @classmethod
    def of(cls, sc: Scenario) -> NaiveGrid:
        lo, hi = sc.flight_square
        h = sc.grid_spacing
        n = math.floor((hi - lo) / h + 1e-9) + 1
        coords = [lo + h * i for i in range(n)]
        reach = sc.v_max * sc.delta * (1 + 1e-12)
        moves = [(dx, dy) for dx, dy in ACTIONS.tolist() if math.hypot(dx, dy) * h <= reach]

        def node(p: tuple[float, float]) -> int:
            ix, iy = (round((v - lo) / h) for v in p)
            return ix * n + iy

        return cls(n, coords, moves, node(sc.start), node(sc.destination))

    def positions(self) -> list[tuple[float, float]]:
        return [(x, y) for x in self.coords for y in self.coords]


def naive_bellman(
    grid: NaiveGrid, rewards: list[float], n_steps: int, steps: int | None = None
) -> tuple[list[float], list[int] | None]:
    """Backward recursion with Python loops over steps, nodes and actions.

    Parameters
    ----------
    steps
        Run only the last ``steps`` of the ``n_steps`` steps (``None``: all, then roll out).

    Returns
    -------
    values : list of float
        ``J_{n_steps - steps}`` at every node (``J_0`` when ``steps`` is None).
    path : list of int or None
        Optimal node sequence (only after the full recursion).
    """
    n, moves = grid.n, grid.moves
    n_run = n_steps if steps is None else min(steps, n_steps)
    ninf = -math.inf
    nxt = [ninf] * (n * n)
    nxt[grid.destination] = 0.0
    policy: list[list[int]] = []
    for _ in range(n_run):
        cur = [ninf] * (n * n)
        act = [0] * (n * n)
        for ix in range(n):
            for iy in range(n):
                best, best_a = ninf, 0
                for a, (dx, dy) in enumerate(moves):
                    jx, jy = ix + dx, iy + dy
                    if 0 <= jx < n and 0 <= jy < n:
                        v = nxt[jx * n + jy]
                        if v > best:
                            best, best_a = v, a
                g = ix * n + iy
                cur[g] = rewards[g] + best
                act[g] = best_a
        policy.append(act)
        nxt = cur
    if steps is not None:
        return nxt, None
    policy.reverse()  # policy[i] is the action table of step i
    path = [grid.start]
    for i in range(n_steps):
        g = path[-1]
        dx, dy = moves[policy[i][g]]
        path.append((g // n + dx) * n + (g % n + dy))
    return nxt, path


def baseline_pipeline(
    sc: Scenario, T: float, steps: int | None, stages: dict[str, float] | None = None
) -> tuple[list[float], list[float], list[int] | None]:
    """The unvectorised pipeline: MBS powers, rewards at every node, Bellman.

    Parameters
    ----------
    sc
        The scenario.
    T
        Mission duration [s].
    steps
        Run only the last ``steps`` Bellman steps (None: all, and the rollout).
    stages
        If given, filled with the time of each stage [s]: ``channel+grid+rates``,
        ``bellman``.

    Returns
    -------
    rewards : list of float
        At every node.
    values : list of float
        The value function ``J_0`` (or ``J_{N-steps}``).
    path : list of int or None
    """
    n_steps = sc.steps(T)
    t0 = time.perf_counter()
    grid = NaiveGrid.of(sc)
    s_mbs = naive_mbs_powers(sc)
    rewards = naive_rewards(sc, s_mbs, grid.positions())
    t1 = time.perf_counter()
    values, path = naive_bellman(grid, rewards, n_steps, steps)
    t2 = time.perf_counter()
    if stages is not None:
        stages["channel+grid+rates"] = t1 - t0
        stages["bellman"] = t2 - t1
    return rewards, values, path


# --------------------------------------------------------------------------- checks


def check_baseline_reference(values_path: Path) -> dict[str, float]:
    """Validate the baseline itself against the reference vectors (docs/model.md).

    For the network of ``network.json`` (beside ``values_path``) and the UAV links
    ``hata`` and ``fspl``: the baseline ``pf`` at the reference UAV positions and its DP
    optimum (T = 240 s, the paper's grid) must match ``values.json`` to ``RTOL``.
    Returns the largest relative errors.

    Raises
    ------
    FileNotFoundError
        If ``values_path`` or the ``network.json`` beside it is missing: the files are
        part of the repository, so their absence is an error, not a reason to skip.
    """
    network_path = values_path.with_name("network.json")
    for path in (values_path, network_path):
        if not path.is_file():
            raise FileNotFoundError(f"reference vectors not found: {path}")
    ref = json.loads(values_path.read_text())["network_results"]
    net = json.loads(network_path.read_text())
    worst = {"pf_at_positions_max_rel_err": 0.0, "dp_optimum_max_rel_err": 0.0}
    for key, link in (("omni-hata", "hata"), ("fspl", "fspl")):
        sc = Scenario(mbs=net["mbs"], ue=net["ue"], uav_link=link)
        s_mbs = naive_mbs_powers(sc)
        at = ref[key]["rates_at_positions"]
        pf = naive_rewards(sc, s_mbs, at["positions"])
        for got, want in zip(pf, at["pf"], strict=True):
            worst["pf_at_positions_max_rel_err"] = max(
                worst["pf_at_positions_max_rel_err"], rel_err(got, want)
            )
        grid = NaiveGrid.of(sc)
        values, _ = naive_bellman(
            grid, naive_rewards(sc, s_mbs, grid.positions()), sc.steps(REFERENCE_T)
        )
        worst["dp_optimum_max_rel_err"] = max(
            worst["dp_optimum_max_rel_err"],
            rel_err(values[grid.start], ref[key]["dp_T240_pf"]["objective"]),
        )
    for name, err in worst.items():
        assert err <= RTOL, f"baseline disagrees with the reference vectors: {name} = {err:.3g}"
    return worst


def rel_err(a: float, b: float) -> float:
    """``|a - b| / max(|a|, |b|)``."""
    return abs(a - b) / max(abs(a), abs(b), 1e-300)


def check_rewards(naive: list[float], vec: np.ndarray) -> float:
    """Max relative difference of the rewards; asserts it is below ``RTOL``."""
    err = float(np.max(np.abs(np.asarray(naive) - vec) / np.maximum(np.abs(vec), 1e-300)))
    assert err <= RTOL, f"baseline rewards differ from trajopt's: max rel err {err:.3g}"
    return err


def check_values(naive: list[float], vec: np.ndarray) -> float:
    """Max relative difference of two value functions (same ``-inf`` pattern asserted)."""
    nv = np.asarray(naive)
    fin = np.isfinite(vec)
    assert np.array_equal(fin, np.isfinite(nv)), "baseline and DP disagree on reachable nodes"
    assert fin.any(), "no reachable node to compare"
    err = float(np.max(np.abs(nv[fin] - vec[fin]) / np.abs(vec[fin]).clip(1e-300)))
    assert err <= RTOL, f"baseline value function differs from the DP: max rel err {err:.3g}"
    return err
