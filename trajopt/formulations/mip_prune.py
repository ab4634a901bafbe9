r"""Lagrangian elimination of arcs: the arcs no path better than a known one can use,
removed before the MIP is built (Beasley and Christofides, *An algorithm for the resource
constrained shortest path problem*, Networks 1989).

With budget rows ``K x <= B`` (``K (R, E)``, one row per resource) and multipliers
``lambda >= 0``, every path ``p`` that keeps the budgets has

.. math::
    w(p) \le w(p) - \lambda^\top (K x_p - B) = w_\lambda(p) + \lambda^\top B, \qquad
    w_\lambda = w - K^\top \lambda,

so the best such path through arc ``e`` is worth at most
``F_\lambda(e) = \text{to}_\lambda(\text{tail}) + w_\lambda(e) + \text{from}_\lambda(\text{head})
+ \lambda^\top B`` (longest paths of the arc graph under ``w_\lambda``,
:meth:`~trajopt.formulations.arcs.ArcSet.longest`). Given an incumbent, a path that keeps
every side constraint and is worth ``z``, an arc with ``F_\lambda(e) < z`` lies on no path
better than the incumbent: removing it leaves the optimum (and every optimal path) in place,
whatever ``lambda``. The QoS floors are relaxed (multiplier 0), so the bound holds for them
too. The multipliers minimise the Lagrangian dual ``phi(lambda) = max_p w_lambda(p) +
lambda^T B`` (convex, piecewise linear), one coordinate at a time by golden section; they
only decide how many arcs go, never whether the result is exact. Every arc of a path that
attains ``F_\lambda(e)`` has at least that bound, so the arcs kept are whole paths.

On the paper's grid a binding path-length or energy budget leaves 50 to 900 of the 21,700
arcs (and a MIP that solves in milliseconds instead of seconds).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from trajopt.formulations.arcs import ArcSet

__all__ = ["GOLDEN_STEPS", "PRUNE_RTOL", "Pruning", "multipliers", "prune"]

#: An arc is removed when its bound is below the incumbent by more than this (relative to
#: the magnitude of a path's reward): the rounding of sums of N rewards.
PRUNE_RTOL = 1e-9
#: Golden-section steps per coordinate (the bracket shrinks by 0.618 each step).
GOLDEN_STEPS = 24
#: Rounds over the coordinates (one suffices for a single budget).
ROUNDS = 2
_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


@dataclass(frozen=True, eq=False)
class Pruning:
    """What the elimination kept.

    Attributes
    ----------
    keep : (E,) bool
        The arcs left.
    multipliers : (R,)
        ``lambda`` of each budget row.
    bound : float
        ``phi(lambda)``: no path that keeps the budgets is worth more.
    incumbent : float
        The worth of the known path.
    """

    keep: NDArray[np.bool_]
    multipliers: NDArray[np.float64]
    bound: float
    incumbent: float


def prune(
    arcs: ArcSet,
    reward: NDArray[np.float64],
    cost: NDArray[np.float64],
    budget: NDArray[np.float64],
    incumbent: NDArray[np.float64],
) -> Pruning:
    """The arcs on which some path keeping the budgets can beat ``incumbent``.

    Parameters
    ----------
    arcs
        The arc graph.
    reward : (E,)
        ``w``, what each arc earns.
    cost : (R, E)
        What each arc spends of each resource.
    budget : (R,)
        The budgets.
    incumbent : (E,)
        ``x`` of a path that keeps every side constraint.
    """
    w = np.asarray(reward, dtype=float)
    k = np.asarray(cost, dtype=float).reshape(-1, w.shape[0])
    b = np.asarray(budget, dtype=float).reshape(-1)
    lam = multipliers(arcs, w, k, b)
    wl = w - lam @ k
    to, frm = arcs.longest(wl)
    assert to is not None and frm is not None
    shift = float(lam @ b)
    through = to[arcs.step, arcs.tail] + wl + frm[arcs.step + 1, arcs.head] + shift
    z = float(w @ incumbent)
    tol = PRUNE_RTOL * (abs(z) + arcs.n_steps * float(np.abs(wl).max(initial=0.0)))
    keep = (through >= z - tol) | (np.asarray(incumbent) > 0.5)
    bound = float(frm[0, arcs.tail[0]]) + shift if arcs.n_arcs else -math.inf
    return Pruning(keep, lam, bound, z)


def multipliers(
    arcs: ArcSet, w: NDArray[np.float64], k: NDArray[np.float64], b: NDArray[np.float64]
) -> NDArray[np.float64]:
    """``lambda >= 0`` near the minimiser of the Lagrangian dual ``phi`` of the rows
    ``k x <= b`` (``k (R, E)``), by coordinate descent (any ``lambda >= 0`` gives a valid
    bound; these a tight one)."""
    lam = np.zeros(b.shape[0])
    if not arcs.n_arcs:
        return lam

    def phi(x: NDArray[np.float64]) -> float:
        _, frm = arcs.longest(w - x @ k, forward=False)
        assert frm is not None
        return float(frm[0, arcs.tail[0]] + x @ b)

    span = float(w.max() - w.min()) + 1e-12
    for _ in range(ROUNDS if b.shape[0] > 1 else 1):
        for j in range(b.shape[0]):
            scale = span / max(float(k[j].max() - k[j].min()), 1e-12)
            lam[j] = _golden(lambda s, j=j: phi(_with(lam, j, s)), scale)
    return lam


def _with(lam: NDArray[np.float64], j: int, s: float) -> NDArray[np.float64]:
    out = lam.copy()
    out[j] = s
    return out


def _golden(f: Callable[[float], float], scale: float) -> float:
    """The minimiser in ``[0, inf)`` of a convex ``f``: a bracket by doubling from
    ``scale`` (``0, scale, 2 scale, ...`` until ``f`` stops falling), then golden section
    (the bracket's best point)."""
    prev, lo, hi = 0.0, 0.0, scale
    f_lo, f_hi = f(lo), f(hi)
    while f_hi < f_lo and hi < 1e12 * scale:  # still falling: widen
        prev, lo, f_lo = lo, hi, f_hi
        hi *= 2.0
        f_hi = f(hi)
    a, c = prev, hi
    x1, x2 = c - _GOLDEN * (c - a), a + _GOLDEN * (c - a)
    f1, f2 = f(x1), f(x2)
    for _ in range(GOLDEN_STEPS):
        if f1 <= f2:
            c, x2, f2 = x2, x1, f1
            x1 = c - _GOLDEN * (c - a)
            f1 = f(x1)
        else:
            a, x1, f1 = x1, x2, f2
            x2 = a + _GOLDEN * (c - a)
            f2 = f(x2)
    best = min(((f1, x1), (f2, x2), (f_lo, lo)), key=lambda p: p[0])
    return best[1]
