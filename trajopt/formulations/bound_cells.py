r"""The relaxed problem the upper bound solves: cells, relaxed moves, reach sets, chains of
samples and the boxes whose bounds make the cells' rewards (docs/bound.md).

- *Cells*: the flight square cut into ``n x n`` square cells of side ``h``.
- *Relaxed moves*: two samples ``dt`` apart lie within ``V_max dt`` of each other, so their
  cells are within that distance of each other (the boxes' own distance). On the cells this
  is the disk of moves of the DP's grid (:class:`~trajopt.formulations.grid.Grid`) on the
  cells' centres, dilated by one cell in both axes: cell offsets ``(dx, dy)`` with
  ``h hypot(max(|dx| - 1, 0), max(|dy| - 1, 0)) <= V_max dt``, exactly (``(dx, dy) = (a + u,
  b + v)`` with ``(a, b)`` in the disk and ``|u|, |v| <= 1``).
- *Reach sets*: a sample at time ``tau`` lies within ``V_max tau`` of the start and
  ``V_max (T - tau)`` of the destination; a cell farther than that from either is out.
- *Chains*: the samples a metric sums, cut into chains of samples a fixed time apart. The
  discrete metric is one chain, the waypoints ``r_0 .. r_{N-1}`` (``r_0`` the start itself).
  The continuous metric's ``M`` samples every ``T / M`` are ``s`` interleaved chains
  (sample ``j`` in chain ``j mod s``), each a sequence ``s T / M`` apart; its value is
  ``(N / M)`` times the sum over the chains, so the sum of the chains' own bounds bounds it.
- *Boxes*: each cell's reward is the largest upper bound of the boxes (*leaves*) that cover
  it, which shrink as the bound is refined (:class:`Leaves`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from trajopt.formulations.grid import Grid
from trajopt.model.scenario import Scenario
from trajopt.motion.kinematics import LIMITS_RTOL

__all__ = ["METRICS", "Cells", "Chain", "Leaves", "chains_of"]

Array = NDArray[np.float64]

#: The metrics a bound is for (docs/model.md, *Time, metrics and results*): the samples' period
#: [s] of the continuous one, None for the waypoints.
METRICS: dict[str, float | None] = {"discrete": None, "continuous": 1.0}


@dataclass(frozen=True)
class Chain:
    """Samples of a trajectory a fixed time apart, and their weight in the metric.

    Attributes
    ----------
    times : (L,) [s]
        Sample times, increasing, ``step_time`` apart; ``times[0] = 0`` is the start itself.
    step : float [m]
        The farthest two consecutive samples can be apart, ``V_max step_time`` (with the
        speed verdict's relative tolerance).
    weight : float
        The metric's weight of each sample.
    """

    times: Array
    step: float
    weight: float


def chains_of(sc: Scenario, T: float, metric: str, stride: int | None = None) -> tuple[Chain, ...]:
    """The chains of samples of ``metric`` for a mission of ``T`` seconds.

    Parameters
    ----------
    stride
        Samples between consecutive members of a chain of the continuous metric (default
        ``M // N``: chains of the waypoints' period ``delta``).
    """
    n = sc.steps(T)
    v = sc.v_max * (1.0 + LIMITS_RTOL)
    period = METRICS[metric]
    if period is None:
        return (Chain(np.arange(n) * (T / n), v * (T / n), 1.0),)
    m = max(n, math.ceil(T / period - 1e-9))  # as trajopt.problem.evaluate samples
    s = max(1, m // n) if stride is None else int(stride)
    dt = T / m
    return tuple(Chain(np.arange(t, m, s) * dt, v * s * dt, n / m) for t in range(min(s, m)))


@dataclass(frozen=True, eq=False)
class Cells:
    """Square cells of side ``size`` covering ``[lo, hi]^2`` (the last row clipped at ``hi``).

    Attributes
    ----------
    edges : (n + 1,) [m]
        Cell edges along each axis; cell ``(ix, iy)`` is
        ``[edges[ix], edges[ix + 1]] x [edges[iy], edges[iy + 1]]``.
    """

    lo: float
    hi: float
    size: float
    edges: Array = field(init=False, repr=False)
    _moves: dict[float, NDArray[np.int64]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        n = max(1, math.ceil((self.hi - self.lo) / self.size - 1e-9))
        edges = np.minimum(self.lo + self.size * np.arange(n + 1), self.hi)
        edges[-1] = self.hi
        edges.setflags(write=False)
        object.__setattr__(self, "edges", edges)
        object.__setattr__(self, "_moves", {})

    @property
    def n(self) -> int:
        """Cells per side."""
        return int(self.edges.shape[0] - 1)

    def distance_to(self, point: tuple[float, float]) -> Array:
        """``(n, n)`` [m]: the distance from each cell to ``point`` (0 in its own cell)."""
        lo, hi = self.edges[:-1], self.edges[1:]
        gx = np.maximum(np.maximum(lo - point[0], point[0] - hi), 0.0)
        gy = np.maximum(np.maximum(lo - point[1], point[1] - hi), 0.0)
        return np.hypot(gx[:, None], gy[None, :])

    def reach(self, sc: Scenario, T: float, chain: Chain) -> NDArray[np.bool_]:
        """``(L, n, n)``: the cells each sample of ``chain`` can lie in (its reach sets)."""
        v = sc.v_max * (1.0 + LIMITS_RTOL)
        d_start = self.distance_to(sc.start)[None]
        d_dest = self.distance_to(sc.destination)[None]
        t = chain.times[:, None, None]
        return (d_start <= v * t) & (d_dest <= v * (T - t))

    def relaxed_max(self, values: Array, step: float) -> Array:
        """The largest of ``values`` over the cells within ``step`` [m] of each cell (box to
        box), ``-inf`` where none is finite: ``values`` of the cells or of a window of them
        (any rectangle; cells beyond it count as ``-inf``)."""
        return _disk_max(values, self.relaxed_widths(step))

    def relaxed_widths(self, step: float) -> NDArray[np.int64]:
        """``w[d]``: the relaxed moves with ``|dx| = d`` cells are exactly ``|dy| <= w[d]``.

        The DP grid's disk of moves on the cells' centres (its ``half_widths``), dilated by
        one cell in both axes: ``w[d] = 1 + disk[max(d - 1, 0)]`` (module docstring).
        """
        widths = self._moves.get(step)
        if widths is None:
            if step < self.size:  # the centres' disk is hover alone
                disk = np.zeros(1, dtype=np.int64)
            else:
                half = 0.5 * self.size
                disk = Grid(self.lo + half, self.lo + half + (self.n - 1) * self.size,
                            self.size, step).half_widths  # fmt: skip
            widths = 1 + disk[np.maximum(np.arange(disk.shape[0] + 1) - 1, 0)]
            widths.setflags(write=False)
            self._moves[step] = widths
        return widths

    def cell_of(self, points: Array) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """``(ix, iy)`` of the cell holding each point ``(P, 2)`` (edges to the upper cell)."""
        at = np.clip(np.searchsorted(self.edges, points, side="right") - 1, 0, self.n - 1)
        return at[:, 0], at[:, 1]

    def boxes(self, ix: NDArray[np.intp], iy: NDArray[np.intp], span: NDArray | int = 1) -> Array:
        """``(B, 4)`` boxes of ``span x span`` cells from cells ``(ix, iy)`` (clipped)."""
        e, last = self.edges, self.n
        ix, iy = np.minimum(ix, last - 1), np.minimum(iy, last - 1)
        jx, jy = np.minimum(ix + span, last), np.minimum(iy + span, last)
        return np.stack([e[ix], e[iy], e[jx], e[jy]], axis=1)


def _disk_max(v: Array, widths: NDArray[np.int64]) -> Array:
    r"""``M[ix, iy] = max {v[ix + dx, iy + dy] : |dy| <= widths[|dx|]}`` for ``v (n, m)``
    (``-inf`` off the array).

    As :meth:`~trajopt.formulations.grid.Grid.best_neighbour`, one max along ``y`` per row
    offset and one shifted max per ``dx``, but with the widths taken from the largest
    ``|dx|`` down, so that each sliding max along ``y`` grows from the last by one cell at
    a time (``H_{w+1}[j] = max(H_w[j - 1], H_w[j], H_w[j + 1])``, two array maxima): the
    widths grow to ``R`` in ``2 R`` maxima in all, three times faster than a sliding max
    per width on the 5 m cells. A max only ever picks one of its inputs: exact.
    """
    n, m = v.shape
    out = np.full_like(v, -np.inf)
    h = v.copy()
    have = 0
    for d in range(min(widths.shape[0], n) - 1, -1, -1):
        while have < min(int(widths[d]), m - 1):
            pair = np.maximum(h[:, :-1], h[:, 1:])
            np.maximum(pair[:, :-1], pair[:, 1:], out=h[:, 1:-1])
            h[:, 0], h[:, -1] = pair[:, 0], pair[:, -1]
            have += 1
        np.maximum(out[: n - d], h[d:], out=out[: n - d])
        if d:
            np.maximum(out[d:], h[: n - d], out=out[d:])
    return out


@dataclass(frozen=True, eq=False)
class Leaves:
    """The boxes whose upper bounds make the cells' rewards.

    A leaf is a box ``(x0, y0, x1, y1)`` with its upper bound ``ub`` of the per-step
    objective; it covers the ``span x span`` cells from ``(ix, iy)`` (``span >= 1``: a block
    of cells), or lies inside cell ``(ix, iy)`` (``span = 1``, a part of it). Every point of
    a cell lies in some leaf of it; a leaf inside a cell whose bound is below the objective's
    value at a point of the same cell (``best``) cannot hold the cell's largest value and is
    left out of its reward (inactive), until the cells are refined.

    Attributes
    ----------
    boxes : (B, 4) [m]
    ub : (B,)
    lb : (B,)
        The objective at the box's centre (NaN until bounded).
    ix, iy : (B,) int
    span : (B,) int
    active : (B,) bool
    best : (n, n)
        The largest value of the objective found at a point of each cell (``-inf``: none).
    """

    boxes: Array
    ub: Array
    lb: Array
    ix: NDArray[np.intp]
    iy: NDArray[np.intp]
    span: NDArray[np.intp]
    active: NDArray[np.bool_]
    best: Array

    @classmethod
    def blocks(cls, cells: Cells, span: int) -> Leaves:
        """Blocks of ``span x span`` cells covering the square, not yet bounded."""
        starts = np.arange(0, cells.n, span)
        ix, iy = (a.ravel() for a in np.meshgrid(starts, starts, indexing="ij"))
        k = ix.shape[0]
        return cls(cells.boxes(ix, iy, span), np.full(k, np.inf), np.full(k, np.nan), ix, iy,
                   np.full(k, span), np.ones(k, dtype=bool),
                   np.full((cells.n, cells.n), -np.inf))  # fmt: skip

    def rewards(self) -> Array:
        """``(n, n)``: each cell's reward, the largest bound of the active leaves over it."""
        n = self.best.shape[0]
        out = np.full((n, n), -np.inf)
        for span in np.unique(self.span[self.active]).tolist():
            k = np.flatnonzero(self.active & (self.span == span))
            off = np.arange(span)
            cx = (self.ix[k, None, None] + off[None, :, None]).clip(max=n - 1)
            cy = (self.iy[k, None, None] + off[None, None, :]).clip(max=n - 1)
            cx, cy = np.broadcast_arrays(cx, cy)
            val = np.broadcast_to(self.ub[k, None, None], cx.shape)
            np.maximum.at(out, (cx.ravel(), cy.ravel()), val.ravel())
        return out

    def _take(self, keep: NDArray[np.bool_], **extra: Array) -> dict[str, Array]:
        out = {f: getattr(self, f)[keep] for f in ("boxes", "ub", "lb", "ix", "iy", "span")}
        out["active"] = self.active[keep]
        for f, v in extra.items():
            out[f] = np.concatenate([out[f], v])
        return out

    def split(self, pick: NDArray[np.bool_], cells: Cells) -> tuple[Leaves, NDArray[np.intp]]:
        """The leaves with each picked one cut into its quarters, and the quarters' indices.

        A block of cells is cut at cell edges (a quarter past the last cell is dropped), a
        part of a cell at its midpoints. The quarters keep their parent's bound, which
        :meth:`bounded` lowers to their own.
        """
        k = np.flatnonzero(pick)
        span, ix, iy = self.span[k], self.ix[k], self.iy[k]
        qx_bit, qy_bit = np.array([0, 1, 0, 1]), np.array([0, 0, 1, 1])
        half = np.maximum(span // 2, 1)
        block = span > 1
        step = np.where(block, half, 0)[:, None]
        qx = (ix[:, None] + step * qx_bit).ravel()
        qy = (iy[:, None] + step * qy_bit).ravel()
        qspan = np.repeat(half, 4)
        x0, y0, x1, y1 = (np.repeat(c, 4) for c in self.boxes[k].T)
        xm, ym = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        hx, hy = np.tile(qx_bit, k.size) == 1, np.tile(qy_bit, k.size) == 1
        part = np.stack([np.where(hx, xm, x0), np.where(hy, ym, y0),
                         np.where(hx, x1, xm), np.where(hy, y1, ym)], axis=1)  # fmt: skip
        of_block = np.repeat(block, 4)
        boxes = np.where(of_block[:, None], cells.boxes(qx, qy, qspan), part)
        alive = ~of_block | ((qx < cells.n) & (qy < cells.n))
        kept = int((~pick).sum())
        fields = self._take(
            ~pick, boxes=boxes[alive], ub=np.repeat(self.ub[k], 4)[alive],
            lb=np.full(int(alive.sum()), np.nan), ix=qx[alive], iy=qy[alive], span=qspan[alive],
            active=np.ones(int(alive.sum()), dtype=bool),
        )  # fmt: skip
        return Leaves(**fields, best=self.best), np.arange(kept, fields["ub"].shape[0])

    def bounded(self, fresh: NDArray[np.intp], ub: Array, lb: Array, cells: Cells) -> Leaves:
        """The leaves with the ``fresh`` ones' bounds (never above their parent's) and centre
        values set, the centres recorded as their cells' best, and the leaves inside a cell
        whose bound is below the cell's best made inactive."""
        new_ub, new_lb = self.ub.copy(), self.lb.copy()
        new_ub[fresh] = np.minimum(new_ub[fresh], ub)
        new_lb[fresh] = lb
        best = self.best.copy()
        at = cells.cell_of(0.5 * (self.boxes[fresh, :2] + self.boxes[fresh, 2:]))
        np.maximum.at(best, at, lb)
        active = self.active & ((self.span > 1) | (new_ub >= best[self.ix, self.iy]))
        return Leaves(self.boxes, new_ub, new_lb, self.ix, self.iy, self.span, active, best)

    def onto(self, fine: Cells) -> Leaves:
        """The same leaves over cells of half the side (``fine``, nested in the present
        ones): a block covers twice the cells, a whole cell becomes a block of four, a part
        of a cell lies in one of its quarters; every leaf is active again unless it is below
        its new cell's best (the centres' values of the leaves in it)."""
        side = np.max(self.boxes[:, 2:] - self.boxes[:, :2], axis=1)
        inner = (self.span == 1) & (side < 1.5 * fine.size)  # a part is at most half a cell
        ix, iy = 2 * self.ix, 2 * self.iy
        ix[inner], iy[inner] = fine.cell_of(0.5 * (self.boxes[inner, :2] + self.boxes[inner, 2:]))
        span = np.where(inner, 1, 2 * self.span)
        best = np.full((fine.n, fine.n), -np.inf)
        known = np.isfinite(self.lb)
        np.maximum.at(best, fine.cell_of(0.5 * (self.boxes[known, :2] + self.boxes[known, 2:])),
                      self.lb[known])  # fmt: skip
        active = (span > 1) | (self.ub >= best[ix, iy])
        return Leaves(self.boxes, self.ub, self.lb, ix, iy, span, active, best)
