r"""Independent checks of the constraint verdicts, written from ``docs/posing.md`` and
``docs/model.md`` without the package's code.

- :func:`flight`: the straight-segment flight of waypoints ``r_i`` at ``t_i = i delta``,
  sampled every :data:`SAMPLE_DT` by linear interpolation;
- :func:`judge`: each constraint of a scenario file's ``"constraints"`` judged on those
  samples: a no-fly zone's deepest intrusion (disc ``R - |p - c|``, convex polygon the least
  distance to its edge lines), the path length (the sum of the sample chords), the energy
  (the rotary-wing power of each chord's speed, times its duration), each with the bound of
  what sampling can miss, so a verdict outside the bounds is a contradiction;
- :func:`grid_feasible`: whether any path of the paper's grid (nodes 100 m apart over the
  flight square, the nine moves, hover included) of ``N`` steps from the start to the
  destination keeps the zones and the budgets: a breadth-first sweep over (node, axial
  moves, diagonal moves), since on this grid a path's length and energy are functions of
  those two counts.

A zone's ``NOFLY_TOL_M`` and the budgets' relative tolerance are the documented ones: a
flight whose deepest point lies at most 1e-6 m inside keeps a zone.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

#: Sampling period of the independent check [s].
SAMPLE_DT = 0.01
#: A zone is kept when the deepest point lies at most this far inside [m] (docs/posing.md).
NOFLY_TOL_M = 1e-6

#: The rotary-wing model's parameters (Zeng, Xu and Zhang 2019, Table I; docs/model.md,
#: *Propulsion energy*): the default of an ``energy_budget`` entry without a ``"model"``.
ROTARY_WING = {
    "p0": 79.86, "p_induced": 88.63, "u_tip": 120.0, "v0": 4.03, "d0": 0.6, "rho": 1.225,
    "solidity": 0.05, "disc_area": 0.503,
}  # fmt: skip


def power_w(speed: NDArray[np.float64], model: Mapping[str, float]) -> NDArray[np.float64]:
    """Level-flight power [W] at ``speed`` [m/s] (Zeng, Xu and Zhang 2019, eq. 12)."""
    m = {**ROTARY_WING, **model}
    v = np.asarray(speed, dtype=float)
    blade = m["p0"] * (1.0 + 3.0 * v**2 / m["u_tip"] ** 2)
    induced = m["p_induced"] * np.sqrt(
        np.sqrt(1.0 + v**4 / (4.0 * m["v0"] ** 4)) - v**2 / (2.0 * m["v0"] ** 2)
    )
    parasite = 0.5 * m["d0"] * m["rho"] * m["solidity"] * m["disc_area"] * v**3
    return blade + induced + parasite


@dataclass(frozen=True)
class Flight:
    """The flight sampled: times ``(S,)`` [s], positions ``(S, 2)`` [m], and the waypoint
    times that fall between samples (where a chord cuts a corner)."""

    t: NDArray[np.float64]
    p: NDArray[np.float64]
    corners_off_grid: int
    v_max: float


def flight(waypoints: Sequence[Sequence[float]], dt: float, v_max: float) -> Flight:
    """The straight-segment flight through ``waypoints`` ``(N+1, 2)`` at ``t_i = i dt``."""
    wp = np.asarray(waypoints, dtype=float)
    times = dt * np.arange(wp.shape[0])
    T = float(times[-1])
    n = max(1, math.ceil(T / SAMPLE_DT - 1e-9))
    t = np.linspace(0.0, T, n + 1)
    p = np.stack([np.interp(t, times, wp[:, 0]), np.interp(t, times, wp[:, 1])], axis=1)
    k = times[1:-1] / (T / n)
    off = int(np.sum(np.abs(k - np.rint(k)) > 1e-6))
    return Flight(t, p, off, v_max)


def zone_depth(entry: Mapping[str, Any], p: NDArray[np.float64]) -> NDArray[np.float64]:
    """How far inside the zone each point lies [m] (negative outside)."""
    if "polygon" in entry:
        v = np.asarray(entry["polygon"], dtype=float)
        e = np.roll(v, -1, axis=0) - v
        area2 = float(np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]))
        inward = np.stack([-e[:, 1], e[:, 0]], axis=1) * (1.0 if area2 > 0 else -1.0)
        inward /= np.linalg.norm(inward, axis=1, keepdims=True)
        # signed distance to each edge's line, positive on the polygon's side
        return (p @ inward.T - np.einsum("ij,ij->i", v, inward)[None, :]).min(axis=1)
    c = np.asarray(entry["center"], dtype=float)
    return float(entry["radius"]) - np.hypot(p[:, 0] - c[0], p[:, 1] - c[1])


@dataclass(frozen=True)
class Judged:
    """The independent value of one constraint on a flight: ``lo <= true value <= hi``, and
    whether it is surely kept, surely broken, or too close to tell from the samples."""

    kind: str
    lo: float
    hi: float
    kept: bool | None


def _budget(kind: str, value: float, slack: float, limit: float, rel: float) -> Judged:
    lo, hi = value - slack, value + slack
    tol = limit * rel
    kept = True if hi <= limit + tol else (False if lo > limit + tol else None)
    return Judged(kind, lo, hi, kept)


def judge(entry: Mapping[str, Any], f: Flight, rel: float) -> Judged:
    """The independent verdict of one scenario-file constraint entry on the flight ``f``;
    ``rel`` the budgets' relative tolerance."""
    chords = np.diff(f.p, axis=0)
    lengths = np.hypot(chords[:, 0], chords[:, 1])
    h = np.diff(f.t)
    kind = entry["type"]
    if kind == "no_fly":
        d = zone_depth(entry, f.p)
        # depth is 1-Lipschitz in the position: between samples it rises by at most half
        # a chord
        lo = max(0.0, float(d.max()))
        hi = max(0.0, float(np.max(np.maximum(d[:-1], d[1:]) + lengths / 2.0)))
        kept = True if hi <= NOFLY_TOL_M else (False if lo > NOFLY_TOL_M else None)
        return Judged(kind, lo, hi, kept)
    if kind == "max_path_length":
        # a chord across a corner is shorter than the two pieces by at most twice its own
        # length; elsewhere the chords are the segments
        slack = f.corners_off_grid * 2.0 * f.v_max * SAMPLE_DT
        return _budget(kind, float(lengths.sum()) + slack / 2, slack / 2, entry["metres"], rel)
    if kind == "energy_budget":
        model = entry.get("model") or {}
        e = power_w(lengths / h, model) * h
        u = np.linspace(0.0, f.v_max, 201)
        pw = power_w(u, model)
        slack = f.corners_off_grid * 2.0 * SAMPLE_DT * float(pw.max() - pw.min())
        return _budget(kind, float(e.sum()), slack, entry["joules"], rel)
    raise ValueError(f"no independent check of {kind!r}")


def contradicts(j: Judged, verdict: Mapping[str, Any], rel: float) -> str | None:
    """Why ``verdict`` (a ``constraints`` record of a result file) contradicts ``j``, or None."""
    if j.kept is not None and bool(verdict["satisfied"]) != j.kept:
        return f"verdict says satisfied={verdict['satisfied']}, the samples say kept={j.kept}"
    value = float(verdict["value"])
    tol = rel * max(1.0, abs(value))
    if not (j.lo - tol <= value <= j.hi + tol):
        return f"verdict value {value!r} outside the sampled bounds [{j.lo!r}, {j.hi!r}]"
    return None


# ---------------------------------------------------------------------------- the grid
#: The paper's grid: nodes at -100 + 100 k m, k = 0..12, on both axes; the nine moves.
GRID_COORDS = -100.0 + 100.0 * np.arange(13)
MOVES = [(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1)]


def _segment_depth_bounds(
    entry: Mapping[str, Any], a: NDArray[np.float64], b: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Lower and upper bounds ``(S,)`` of the deepest point of each straight segment
    ``a (S, 2) -> b (S, 2)``: 201 samples, and the depth is 1-Lipschitz between them."""
    s = np.linspace(0.0, 1.0, 201)[None, :, None]
    points = a[:, None, :] + s * (b - a)[:, None, :]
    d = zone_depth(entry, points.reshape(-1, 2)).reshape(a.shape[0], -1).max(axis=1)
    half_gap = np.hypot(*(b - a).T) / 200 / 2
    return d, d + half_gap


def _shift(d: int, n: int) -> tuple[slice, slice]:
    """The indices ``k`` of an axis of ``n`` nodes with ``k + d`` on it, and those ``k + d``."""
    return slice(max(0, -d), n - max(0, d)), slice(max(0, d), n - max(0, -d))


def grid_feasible(
    zones: Sequence[Mapping[str, Any]],
    n_steps: int,
    dt: float,
    metres: float | None = None,
    joules: float | None = None,
    *,
    strict: bool,
    rel: float,
    start: tuple[int, int] = (1, 1),
    goal: tuple[int, int] = (11, 11),
) -> bool:
    """Whether a path of ``n_steps`` moves on the paper's grid from node ``start`` to node
    ``goal`` (grid indices; (0, 0) m and (1000, 1000) m by default) keeps every zone and the
    budgets.

    ``strict``: a move or node too close to a zone to tell is forbidden, a budget is shrunk
    by ``rel``; otherwise both are allowed and the budget grown. The true answer lies
    between the two: strict-feasible implies feasible implies permissive-feasible.
    """
    n = GRID_COORDS.size
    xy = np.stack(np.meshgrid(GRID_COORDS, GRID_COORDS, indexing="ij"), axis=-1)
    node_ok = np.ones((n, n), dtype=bool)
    for z in zones:
        depth = zone_depth(z, xy.reshape(-1, 2)).reshape(n, n)
        node_ok &= depth <= (-NOFLY_TOL_M if strict else NOFLY_TOL_M)
    move_ok = {}
    for dx, dy in MOVES:
        ok = np.zeros((n, n), dtype=bool)
        (si, ti), (sj, tj) = _shift(dx, n), _shift(dy, n)
        free = node_ok[si, sj] & node_ok[ti, tj]
        a, b = xy[si, sj].reshape(-1, 2), xy[ti, tj].reshape(-1, 2)
        for z in zones:
            lo, hi = _segment_depth_bounds(z, a, b)
            blocked = hi > -NOFLY_TOL_M if strict else lo > NOFLY_TOL_M
            free &= ~blocked.reshape(free.shape)
        ok[si, sj] = free
        move_ok[(dx, dy)] = ok
    # reach[i, j, a, d]: node (i, j) reachable with a axial and d diagonal moves so far (the
    # counts only when a budget needs them)
    counted = metres is not None or joules is not None
    size = n_steps + 1 if counted else 1
    reach = np.zeros((n, n, size, size), dtype=bool)
    if not node_ok[start]:
        return False
    reach[(*start, 0, 0)] = True
    for _ in range(n_steps):
        nxt = np.zeros_like(reach)
        for (dx, dy), ok in move_ok.items():
            (si, ti), (sj, tj) = _shift(dx, n), _shift(dy, n)
            src = reach[si, sj] & ok[si, sj, None, None]
            kind = abs(dx) + abs(dy) if counted else 0  # 0 hover, 1 axial, 2 diagonal
            if kind == 0:
                nxt[ti, tj] |= src
            elif kind == 1:
                nxt[ti, tj, 1:, :] |= src[:, :, :-1, :]
            else:
                nxt[ti, tj, :, 1:] |= src[:, :, :, :-1]
        reach = nxt
    counts = np.argwhere(reach[goal])
    if counts.size == 0:
        return False
    a, d = counts[:, 0].astype(float), counts[:, 1].astype(float)
    keep = np.ones(a.shape, dtype=bool)
    grow = 1.0 - rel if strict else 1.0 + rel
    if metres is not None:
        keep &= 100.0 * a + 100.0 * math.sqrt(2.0) * d <= metres * grow
    if joules is not None:
        e0, e1, e2 = power_w(np.array([0.0, 100.0, 100.0 * math.sqrt(2.0)]) / dt, {}) * dt
        keep &= a * e1 + d * e2 + (n_steps - a - d) * e0 <= joules * grow
    return bool(keep.any())


def entries_feasible(
    entries: Sequence[Mapping[str, Any]], n_steps: int, dt: float, *, strict: bool, rel: float
) -> bool:
    """:func:`grid_feasible` of a scenario file's ``"constraints"`` entries (zones, path and
    energy budgets of the default power model; the tightest budget of each kind)."""
    kinds = {e["type"] for e in entries}
    if not kinds <= {"no_fly", "max_path_length", "energy_budget"} or any(
        e.get("model") for e in entries if e["type"] == "energy_budget"
    ):
        raise ValueError(f"no independent grid search for {sorted(kinds)} of other models")
    return grid_feasible(
        [e for e in entries if e["type"] == "no_fly"],
        n_steps,
        dt,
        min([e["metres"] for e in entries if e["type"] == "max_path_length"], default=None),
        min([e["joules"] for e in entries if e["type"] == "energy_budget"], default=None),
        strict=strict,
        rel=rel,
    )
