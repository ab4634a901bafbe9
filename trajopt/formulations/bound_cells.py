r"""The relaxed problem the upper bound solves: cells, relaxed moves, reach sets, chains of
samples and the boxes whose bounds make the cells' rewards (docs/bound.md).

- *Cells*: the flight square cut into ``n x n`` square cells of side ``h``.
- *Relaxed moves*: two samples ``dt`` apart lie within ``V_max dt`` of each other, so their
  cells are within that distance of each other (the boxes' own distance). On the cells this
  is the disk of moves of the DP's grid (:class:`~trajopt.formulations.grid.Grid`) on the
  cells' centres, dilated by one cell in both axes: cell offsets ``(dx, dy)`` with
  ``h hypot(max(|dx| - 1, 0), max(|dy| - 1, 0)) <= V_max dt``, exactly.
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
from functools import cached_property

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
    _moves: dict[float, Grid] = field(init=False, repr=False)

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
        """``(n, n)``: the largest of ``values`` over the cells within ``step`` [m] of each
        cell (box to box), ``-inf`` where none is finite."""
        if step < self.size:  # no move but hover between centres: the dilation alone
            return _dilate(values)
        grid = self._moves.get(step)
        if grid is None:
            half = 0.5 * self.size
            grid = Grid(self.lo + half, self.lo + half + (self.n - 1) * self.size,
                        self.size, step)  # fmt: skip
            self._moves[step] = grid
        return _dilate(grid.best_neighbour(values.ravel()).reshape(self.n, self.n))

    def boxes(self, ix: NDArray[np.intp], iy: NDArray[np.intp], span: NDArray | int = 1) -> Array:
        """``(B, 4)`` boxes of ``span x span`` cells from cells ``(ix, iy)`` (clipped)."""
        e, last = self.edges, self.n
        ix, iy = np.minimum(ix, last - 1), np.minimum(iy, last - 1)
        jx, jy = np.minimum(ix + span, last), np.minimum(iy + span, last)
        return np.stack([e[ix], e[iy], e[jx], e[jy]], axis=1)


def _dilate(v: Array) -> Array:
    """The max over each cell's 3 x 3 neighbourhood (``-inf`` beyond the edges)."""
    out = v.copy()
    np.maximum(out[1:], v[:-1], out=out[1:])
    np.maximum(out[:-1], v[1:], out=out[:-1])
    wide = out.copy()
    np.maximum(wide[:, 1:], out[:, :-1], out=wide[:, 1:])
    np.maximum(wide[:, :-1], out[:, 1:], out=wide[:, :-1])
    return wide


@dataclass(eq=False)
class Leaves:
    """The boxes whose upper bounds make the cells' rewards.

    A leaf is a box ``(x0, y0, x1, y1)`` with its upper bound ``ub`` of the per-step
    objective; it covers the ``span x span`` cells from ``(ix, iy)`` (``span >= 1``: a block
    of cells), or lies inside cell ``(ix, iy)`` (``span = 1``, a part of it). Every point of
    the flight square lies in some leaf of its cell, except in leaves dropped because their
    bound is below the objective's value at a point of the same cell (``best``).

    Attributes
    ----------
    boxes : (B, 4) [m]
    ub : (B,)
    ix, iy : (B,) int
    span : (B,) int
    best : (n, n)
        The largest value of the objective found at a point of each cell (``-inf``: none).
    """

    boxes: Array
    ub: Array
    ix: NDArray[np.intp]
    iy: NDArray[np.intp]
    span: NDArray[np.intp]
    best: Array

    @cached_property
    def n_cells(self) -> int:
        return int(self.best.shape[0])

    def rewards(self) -> Array:
        """``(n, n)``: each cell's reward, the largest bound of the leaves that cover it."""
        n = self.n_cells
        out = np.full((n, n), -np.inf)
        for span in np.unique(self.span).tolist():
            k = np.flatnonzero(self.span == span)
            off = np.arange(span)
            cx = (self.ix[k, None, None] + off[None, :, None]).clip(max=n - 1)
            cy = (self.iy[k, None, None] + off[None, None, :]).clip(max=n - 1)
            cx, cy = np.broadcast_arrays(cx, cy)
            val = np.broadcast_to(self.ub[k, None, None], cx.shape)
            np.maximum.at(out, (cx.ravel(), cy.ravel()), val.ravel())
        return out

    def split(self, pick: NDArray[np.bool_], cells: Cells) -> tuple[Leaves, NDArray[np.intp]]:
        """The leaves with each picked one cut into its quarters, and the quarters' indices.

        A block of cells is cut at cell edges (a quarter past the last cell is dropped), a
        part of a cell at its midpoints. The quarters keep their parent's bound, which the
        caller lowers to their own.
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
        keep = ~pick
        out = Leaves(
            np.concatenate([self.boxes[keep], boxes[alive]]),
            np.concatenate([self.ub[keep], np.repeat(self.ub[k], 4)[alive]]),
            np.concatenate([self.ix[keep], qx[alive]]),
            np.concatenate([self.iy[keep], qy[alive]]),
            np.concatenate([self.span[keep], qspan[alive]]),
            self.best,
        )
        return out, np.arange(int(keep.sum()), out.ub.shape[0])
