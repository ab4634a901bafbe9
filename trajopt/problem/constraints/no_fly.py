r"""A no-fly zone: an open disc or the interior of a convex polygon the UAV may not enter.

The trajectory may touch the zone's boundary, never enter it (``docs/model.md``, *Side
constraints*). Its depth at a point ``p`` is how far inside ``p`` lies,

.. math::
    d(p) = R - |p - c| \quad\text{(disc)}, \qquad
    d(p) = \min_j \left(b_j - n_j \cdot p\right) \quad\text{(polygon, outward unit normals)},

positive inside, and the intrusion of a trajectory is ``max(0, max_t d(r(t)))``. On a
straight segment the depth's maximum has a closed form (the disc's nearest point; for the
polygon, ``d`` is concave and piecewise linear along the segment, so its maximum lies at an
end or where two faces' lines cross), which the check as flown and the grid form use.

Smooth and convex forms hold the constraint at points the transcription places along the
flight, with a margin proven to cover the path between them: if two consecutive points are
at most ``l`` apart and both at distance at least ``m`` outside, then for a disc every point
of the chord between them is outside when ``m >= sqrt(R^2 + l^2 / 4) - R`` (the chord's
midpoint is the worst), and for a polygon when ``m >= l / 2`` (the face distance
``max_j (n_j . p - b_j)`` is 1-Lipschitz). The polygon's smooth form is the log-sum-exp of
the face distances less ``log(F) / kappa``, a lower bound of their maximum. Where the
transcription offers lines fixed per solve (``segment_halfplanes``), a polygon's form is
instead both ends of every segment beyond one supporting line of the zone, picked at the
solve's start point (:meth:`NoFly.separating_lines`): exact on the segments, with no
sub-node points, no margin and linear rows.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import TrajoptError
from trajopt.problem.constraints.base import (
    CONSTRAINT_SAMPLE_DT,
    Constraint,
    ConvexForm,
    GridLike,
    GridMask,
    SmoothContext,
    SmoothRow,
    Verdict,
    finite_number,
    worst_member,
)

if TYPE_CHECKING:
    from trajopt.motion.trajectory import Trajectory
    from trajopt.problem.evaluate import Evaluation
    from trajopt.problem.problem import Problem

__all__ = ["NOFLY_TOL_M", "NoFly"]

#: A trajectory whose deepest point lies at most this far inside a zone keeps it [m]: the
#: float dust of positions that touch the boundary (a grid node on a disc's rim).
NOFLY_TOL_M = 1e-6
#: Directions [rad] a separating line is picked among, besides the faces' normals and each
#: segment's own (every 5 degrees).
LINE_FAN = np.linspace(0.0, 2.0 * math.pi, 72, endpoint=False)
#: Lines whose clearance of a segment is within this of the best tie [m]: at a segment
#: that touches the zone, the middle of the lines that keep it is taken.
LINE_TIE_M = 1e-7
#: Sharpness [1/m] of the polygon's smooth form: the log-sum-exp of the face distances
#: stands ``log(F) / kappa`` (at most 1.4 m for a quadrilateral) inside their maximum.
SMOOTH_KAPPA = 1.0


@dataclass(frozen=True, eq=False)
class NoFly(Constraint):
    """A no-fly zone: ``NoFly(center=(x, y), radius=r)`` or ``NoFly(polygon=[(x, y), ...])``.

    Parameters
    ----------
    center : (2,) [m], optional
        Centre of an open disc.
    radius : float [m], optional
        Its radius (positive).
    polygon : (V, 2) [m], optional
        The vertices of a convex polygon, in either orientation (at least three, no three
        consecutive ones collinear); a non-convex polygon is refused.
    """

    center: tuple[float, float] | None = None
    radius: float | None = None
    polygon: tuple[tuple[float, float], ...] | None = None
    normals: NDArray[np.float64] = field(init=False, repr=False)
    offsets: NDArray[np.float64] = field(init=False, repr=False)

    type = "no_fly"

    def __post_init__(self) -> None:
        if (self.polygon is None) == (self.center is None):
            raise TrajoptError("NoFly takes either center and radius, or polygon")
        if self.polygon is None:
            if self.radius is None:
                raise TrajoptError("NoFly(center=...) needs a radius [m]")
            object.__setattr__(self, "center", _point("NoFly center", self.center))
            object.__setattr__(
                self, "radius", finite_number("NoFly radius", self.radius, lo=0.0, lo_open=True)
            )
            empty = np.zeros((0, 2))
            object.__setattr__(self, "normals", empty)
            object.__setattr__(self, "offsets", empty[:, 0])
            return
        if self.radius is not None:
            raise TrajoptError("NoFly takes either center and radius, or polygon")
        verts = _convex_ccw(self.polygon)
        edges = np.roll(verts, -1, axis=0) - verts
        normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        offsets = np.einsum("ij,ij->i", normals, verts)
        for a in (normals, offsets):
            a.setflags(write=False)
        object.__setattr__(self, "polygon", tuple(map(tuple, verts.tolist())))
        object.__setattr__(self, "normals", normals)
        object.__setattr__(self, "offsets", offsets)

    # ------------------------------------------------------------------ geometry
    @property
    def is_disc(self) -> bool:
        """Whether the zone is a disc."""
        return self.polygon is None

    def depth(self, points: ArrayLike) -> NDArray[np.float64]:
        """How far inside each point ``(P, 2)`` lies [m] (negative outside)."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        if self.is_disc:
            return self.radius - np.hypot(p[:, 0] - self.center[0], p[:, 1] - self.center[1])
        return np.min(self.offsets[None, :] - p @ self.normals.T, axis=1)

    def segment_depth(self, a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
        """The deepest point of each straight segment ``a (S, 2) -> b (S, 2)`` [m]."""
        a = np.asarray(a, dtype=float).reshape(-1, 2)
        b = np.asarray(b, dtype=float).reshape(-1, 2)
        d = b - a
        if self.is_disc:
            c = np.asarray(self.center)
            dd = np.einsum("ij,ij->i", d, d)
            with np.errstate(invalid="ignore", divide="ignore"):
                t = np.where(dd > 0, np.einsum("ij,ij->i", c - a, d) / dd, 0.0)
            near = a + np.clip(t, 0.0, 1.0)[:, None] * d
            return self.depth(near)
        # depth along the segment: min_j (alpha_j + beta_j t), concave piecewise linear in t
        alpha = self.offsets[None, :] - a @ self.normals.T  # (S, F)
        beta = -(d @ self.normals.T)
        with np.errstate(invalid="ignore", divide="ignore"):
            t = (alpha[:, :, None] - alpha[:, None, :]) / (beta[:, None, :] - beta[:, :, None])
        t = np.where(np.isfinite(t) & (t > 0) & (t < 1), t, 0.0).reshape(t.shape[0], -1)
        cand = np.concatenate([np.zeros((t.shape[0], 1)), np.ones((t.shape[0], 1)), t], axis=1)
        vals = np.min(alpha[:, None, :] + beta[:, None, :] * cand[:, :, None], axis=2)
        return vals.max(axis=1)

    def margin_for(self, spacing: float) -> float:
        """The margin [m] that keeps the chord between two points at most ``spacing`` apart
        outside when both points keep it (module docstring)."""
        if self.is_disc:
            return math.sqrt(self.radius**2 + spacing**2 / 4.0) - self.radius
        return spacing / 2.0

    # ------------------------------------------------------------------ the check
    def check(
        self, problem: Problem, trajectory: Trajectory, evaluation: Evaluation | None = None
    ) -> Verdict:
        """The deepest intrusion as flown: exact on straight segments, chords of samples
        every :data:`~trajopt.problem.constraints.base.CONSTRAINT_SAMPLE_DT` on a curve; of a
        fleet, the deepest of its UAVs (``details["uav"]``)."""
        from trajopt.motion.fleet_path import FleetPath
        from trajopt.motion.trajectory import PiecewiseLinear

        if isinstance(trajectory, FleetPath):
            return worst_member([self.check(problem, m) for m in trajectory.members])
        if isinstance(trajectory, PiecewiseLinear):
            pts = trajectory.points
            times = trajectory.times
        else:
            m = max(1, math.ceil(trajectory.T / CONSTRAINT_SAMPLE_DT - 1e-9))
            times = np.linspace(0.0, trajectory.T, m + 1)
            pts = np.asarray(trajectory.sample(times), dtype=float)
        pts = pts[:, :2]  # with altitude the zone is the prism over it: the plane's path
        seg = self.segment_depth(pts[:-1], pts[1:])
        worst = int(np.argmax(seg))
        deepest = max(0.0, float(seg[worst]))
        return Verdict(
            constraint=self.label(),
            satisfied=deepest <= NOFLY_TOL_M,
            value=deepest,
            limit=0.0,
            margin=-deepest if deepest > 0 else float(-seg.max()),
            unit="m",
            details={"deepest_at_s": float(times[worst]) if deepest > 0 else None},
        )

    def infeasible_reason(self, problem: Problem) -> str | None:
        """The zone covers the start or the destination (of some UAV of a fleet)."""
        from trajopt.model.fleet import fleet_of

        sc = problem.scenario
        fleet = fleet_of(sc)
        for u in range(fleet.n):
            for what, p in (("start", fleet.starts[u]), ("destination", fleet.destinations[u])):
                if float(self.depth([p])[0]) > NOFLY_TOL_M:
                    whose = f"UAV {u}'s {what}" if sc.uavs else f"the {what}"
                    return f"{self.label()} covers {whose} [{p[0]:g}, {p[1]:g}]"
        return None

    # ------------------------------------------------------------------ forms
    def grid_form(self, problem: Problem, grid: GridLike) -> GridMask:
        """Nodes strictly inside removed, and every move whose segment enters the interior."""
        nodes = grid.nodes
        node_ok = self.depth(nodes) <= NOFLY_TOL_M
        reach = float(np.hypot(*np.abs(grid.actions).max(axis=0))) * grid.spacing
        # Only tails within one move of the zone can have a move that crosses it.
        near = np.flatnonzero(self._distance_bound(nodes) <= reach + NOFLY_TOL_M)
        n = grid.n
        ix, iy = np.divmod(near, n)
        jx = ix[:, None] + grid.actions[None, :, 0]
        jy = iy[:, None] + grid.actions[None, :, 1]
        on = (jx >= 0) & (jx < n) & (jy >= 0) & (jy < n)
        g, a = np.nonzero(on)
        heads = nodes[(jx * n + jy)[g, a]]
        crosses = self.segment_depth(nodes[near[g]], heads) > NOFLY_TOL_M
        return GridMask(
            node_allowed=node_ok,
            blocked_from=near[g[crosses]].astype(np.intp),
            blocked_action=a[crosses].astype(np.intp),
        )

    def _distance_bound(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """A lower bound of each point's distance to the zone [m] (0 inside)."""
        return np.maximum(-self.depth(points), 0.0) if self.is_disc else self._outside(points)

    def _outside(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        # the largest face distance is a lower bound of the distance to a convex polygon
        return np.maximum(np.max(points @ self.normals.T - self.offsets[None, :], axis=1), 0.0)

    def smooth_form(self, ctx: SmoothContext) -> list[SmoothRow]:
        """A polygon, where the transcription offers per-solve lines: every segment beyond
        its :meth:`separating_lines`; else every point the transcription holds keeps the
        zone plus :meth:`margin_for`."""
        cuts = getattr(ctx, "segment_halfplanes", None)
        rows = None if self.is_disc or cuts is None else cuts(self.separating_lines)
        if rows is not None:
            return [SmoothRow(rows, 0.0, math.inf, f"{self.label()}: segments beyond a line")]
        xp, p = ctx.xp, ctx.points
        m = self.margin_for(ctx.point_spacing)
        if self.is_disc:
            cx, cy = self.center
            g = (p[:, 0] - cx) ** 2 + (p[:, 1] - cy) ** 2 - (self.radius + m) ** 2
            return [SmoothRow(g, 0.0, math.inf, f"{self.label()}: points outside")]
        k, faces = SMOOTH_KAPPA, self.normals.shape[0]
        dist = [
            k * (p[:, 0] * nx + p[:, 1] * ny - b)
            for (nx, ny), b in zip(self.normals.tolist(), self.offsets.tolist(), strict=True)
        ]
        # log sum exp(d_j) = d* + log sum exp(d_j - d*), d* the largest: the same function,
        # without overflow at points hundreds of metres from a face
        top = dist[0]
        for d in dist[1:]:
            top = xp.fmax(top, d)
        total = xp.exp(dist[0] - top)
        for d in dist[1:]:
            total = total + xp.exp(d - top)
        g = (top + xp.log(total)) / k - math.log(faces) / k - m
        return [SmoothRow(g, 0.0, math.inf, f"{self.label()}: points outside")]

    def separating_lines(
        self, tails: ArrayLike, heads: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Per segment ``tails (S, 2) -> heads (S, 2)`` [m], a supporting line of the zone
        ``a . p = b`` (``a`` a unit normal, the zone in ``a . p <= b``) with the segment's
        clearance ``min(a . tail, a . head) - b`` as large as it can be: among the faces'
        normals, the segment's two normals and :data:`LINE_FAN`. Its ends beyond the line
        put the whole segment outside. At a segment that touches the zone (the best
        clearance 0, a whole arc of normals), the middle of that arc: the line leaves the
        segment room to turn both ways. A segment that enters the zone gets the line it
        crosses least.

        Returns
        -------
        a : (S, 2)
        b : (S,) [m]
        """
        t = np.asarray(tails, dtype=float).reshape(-1, 2)
        h = np.asarray(heads, dtype=float).reshape(-1, 2)
        verts = np.asarray(self.polygon, dtype=float)
        fan = np.stack([np.cos(LINE_FAN), np.sin(LINE_FAN)], axis=1)
        d = h - t
        norm = np.hypot(d[:, 0], d[:, 1])[:, None]
        perp = np.where(norm > 0, np.stack([d[:, 1], -d[:, 0]], 1) / np.where(norm > 0, norm, 1), 0)
        fixed = np.concatenate([self.normals, fan])  # (D, 2)
        cand = np.concatenate(
            [np.broadcast_to(fixed, (t.shape[0], *fixed.shape)), perp[:, None], -perp[:, None]],
            axis=1,
        )  # (S, D + 2, 2)
        cand = np.where(np.hypot(cand[..., 0], cand[..., 1])[..., None] > 0, cand, fixed[0])
        support = np.einsum("sdk,vk->sdv", cand, verts).max(axis=2)
        clear = np.minimum(np.einsum("sdk,sk->sd", cand, t), np.einsum("sdk,sk->sd", cand, h))
        clear = clear - support
        best = clear.max(axis=1)
        tie = (clear >= best[:, None] - LINE_TIE_M) & (best[:, None] >= -LINE_TIE_M)
        mid = np.einsum("sd,sdk->sk", tie.astype(float), cand)
        mid_norm = np.hypot(mid[:, 0], mid[:, 1])
        a = cand[np.arange(t.shape[0]), clear.argmax(axis=1)]
        a = np.where((mid_norm > 1e-9)[:, None], mid / np.maximum(mid_norm, 1e-300)[:, None], a)
        b = (a @ verts.T).max(axis=1)
        return a, b

    def convex_form(self) -> ConvexForm:
        """Half-planes through each point's nearest boundary direction (an inner
        approximation at every linearisation point)."""
        return ConvexForm("halfplanes", {"margin_for": self.margin_for}, self.halfplanes)

    def halfplanes(self, p0: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``a (P, 2), b (P,)`` with ``a_j . p >= b_j`` implying ``p`` outside the zone.

        Disc: the unit vector from the centre through ``p0_j`` (the tangent half-plane;
        ``a_j . (p - c) <= |p - c|``); polygon: the face of largest distance at ``p0_j``.
        """
        p = np.asarray(p0, dtype=float).reshape(-1, 2)
        if self.is_disc:
            c = np.asarray(self.center)
            d = p - c
            norm = np.linalg.norm(d, axis=1, keepdims=True)
            a = np.where(norm > 0, d / np.where(norm > 0, norm, 1.0), np.array([1.0, 0.0]))
            return a, a @ c + self.radius
        j = np.argmax(p @ self.normals.T - self.offsets[None, :], axis=1)
        return self.normals[j].copy(), self.offsets[j].copy()

    def to_dict(self) -> dict[str, Any]:
        if self.is_disc:
            return {"type": self.type, "center": list(self.center), "radius": self.radius}
        return {"type": self.type, "polygon": [list(v) for v in self.polygon]}

    def __eq__(self, other: object) -> bool:
        return isinstance(other, NoFly) and self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash(repr(self.to_dict()))


def _point(name: str, value: Any) -> tuple[float, float]:
    try:
        p = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise TrajoptError(f"{name} must be a pair [x, y] of numbers [m]; got {value!r}") from None
    if p.shape != (2,) or not np.all(np.isfinite(p)) or isinstance(value, str):
        raise TrajoptError(f"{name} must be a pair [x, y] of finite numbers [m]; got {value!r}")
    return float(p[0]), float(p[1])


def _convex_ccw(polygon: Sequence[Any]) -> NDArray[np.float64]:
    """The vertices ``(V, 2)`` counter-clockwise, or a one-line error unless convex."""
    try:
        v = np.asarray(polygon, dtype=float)
    except (TypeError, ValueError):
        raise TrajoptError("NoFly polygon must be a list of [x, y] vertices [m]") from None
    if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 3 or not np.all(np.isfinite(v)):
        raise TrajoptError(
            "NoFly polygon must be at least three [x, y] vertices of finite numbers; "
            f"got {polygon!r}"
        )
    e = np.roll(v, -1, axis=0) - v
    cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
    scale = float(np.abs(e).max()) ** 2
    if np.any(np.abs(cross) <= 1e-12 * scale):
        raise TrajoptError("NoFly polygon has repeated or collinear consecutive vertices")
    if not (np.all(cross > 0) or np.all(cross < 0)):
        raise TrajoptError(
            "NoFly polygon must be convex (its vertices turn both ways); split a non-convex "
            "zone into convex NoFly polygons"
        )
    area2 = float(
        np.sum(v[:, 0] * np.roll(v, -1, axis=0)[:, 1] - np.roll(v, -1, axis=0)[:, 0] * v[:, 1])
    )
    # a convex polygon whose edges turn one way but wind more than once is a star: refuse
    turning = np.sum(np.arctan2(cross, np.einsum("ij,ij->i", e, np.roll(e, -1, axis=0))))
    if abs(abs(turning) - 2 * math.pi) > 1e-6:
        raise TrajoptError(
            "NoFly polygon must be simple and convex (its edges wind more than once)"
        )
    return v if area2 > 0 else v[::-1].copy()
