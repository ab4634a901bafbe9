"""The waypoint NLP in stage-wise (multiple-shooting) form, the structure fatrop exploits:
states ``r_k``, controls ``u_k = (r_{k+1} - r_k, t_k)``, dynamics ``r_{k+1} = r_k + u_k``.

Side constraints are rows after the stages' own, written with the same primitives as the
direct transcription's (:class:`~trajopt.formulations.smooth_side.WaypointContext`, on the
states and the steps); an energy penalty joins the objective, its ``lambda`` the last
parameter."""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import TrajoptError
from trajopt.formulations.smooth_side import side_rows
from trajopt.formulations.surrogates import SmoothObjective, smooth_objective, stage_functions
from trajopt.formulations.waypoints import (
    G_MARGIN,
    MAP_MODE,
    PARAM_NAMES,
    Transcription,
    _Capacities,
    _context,
    _packed,
    line_waypoints,
)
from trajopt.model.scenario import Scenario
from trajopt.problem.constraints.base import Constraint
from trajopt.problem.objectives import Objective
from trajopt.util.caches import cached

__all__ = ["ShootingTranscription", "shooting_transcription"]


@dataclass(frozen=True, eq=False)
class ShootingTranscription(Transcription):
    """The same NLP in optimal-control (multiple-shooting) form, for ``fatrop``.

    States ``r_k``, controls ``u_k = (r_{k+1} - r_k, t_k)``, dynamics ``r_{k+1} = r_k +
    u_k[:2]`` as equality constraints, the speed limit a path constraint on ``u_k``:
    ``x = (r_0, u_0, r_1, u_1, ..., r_N)``, constraints ordered stage by stage (dynamics,
    then the path constraint), which is what fatrop's structure detection needs.
    Derivatives are CasADi's own (``derivatives`` is empty). No
    kinematic limits. Each side constraint's row follows the stage whose state and step it
    reads (a point of segment ``k``: stage ``k``; ``r_N``: after the last), a row that
    reads several stages (a capacity, a length, an energy) comes last; ``side_at`` holds
    where each row of ``side`` sits in ``g``.
    """

    equality: tuple[bool, ...] = ()
    side_at: tuple[int, ...] = ()

    @property
    def block(self) -> int:
        """Variables per stage: ``r`` (2), the step (2), the auxiliaries."""
        return 4 + self.n_aux

    def pack(self, waypoints_m: ArrayLike, aux: ArrayLike | None = None) -> NDArray[np.float64]:
        self._pack_full(waypoints_m, aux)  # validates
        return self.pack_for(self.n_steps, self.n_aux, np.asarray(waypoints_m, float), aux)

    @staticmethod
    def pack_for(
        n: int, n_aux: int, waypoints_m: NDArray[np.float64], aux: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """``x`` of waypoints ``(N+1, 2)`` [m] and auxiliaries ``(N, n_aux)``."""
        x = _packed(waypoints_m, n_aux, aux)  # interleaved (r_k, t_k), r_N
        d0 = 2 + n_aux
        z0 = x[: n * d0].reshape(n, d0)
        wp = np.vstack([z0[:, :2], x[n * d0 :][None, :]])
        z = np.zeros((n, 4 + n_aux))
        z[:, :2] = wp[:-1]
        z[:, 2:4] = np.diff(wp, axis=0)
        z[:, 4:] = z0[:, 2:]
        return np.concatenate([z.ravel(), wp[-1]])

    def unpack(self, x: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        x = np.asarray(x, dtype=float).ravel()
        n = self.n_steps
        z = x[: n * self.block].reshape(n, self.block)
        wp = np.vstack([z[:, :2], x[n * self.block :][None, :]]) * 1000.0
        return wp, z[:, 4:].copy()

    def bounds(
        self,
        center_m: ArrayLike | None = None,
        radius_m: float | None = None,
        fix_aux: bool = False,
    ) -> dict[str, NDArray[np.float64]]:
        base = self._bounds_full(center_m, radius_m, fix_aux)
        n, d0 = self.n_steps, 2 + self.n_aux
        out = {}
        for key in ("lbx", "ubx"):
            b0 = base[key][: n * d0].reshape(n, d0)
            b = np.full((n, self.block), -np.inf if key == "lbx" else np.inf)
            b[:, :2] = b0[:, :2]
            b[:, 4:] = b0[:, 2:]
            out[key] = np.concatenate([b.ravel(), base[key][n * d0 :]])
        eq = np.asarray(self.equality, dtype=bool)
        n_side = self.n_side
        out["lbg"] = np.where(eq, 0.0, -np.inf)
        out["ubg"] = np.where(eq, 0.0, -G_MARGIN)
        if n_side:
            at = np.asarray(self.side_at, dtype=np.intp)
            out["lbg"][at], out["ubg"][at] = self.side.lb, self.side.ub
        return out


def _build_shooting(
    sc: Scenario,
    n: int,
    objective: str | Objective | SmoothObjective,
    constraints: tuple[Constraint, ...] = (),
) -> ShootingTranscription:
    smooth = smooth_objective(objective)
    fns = stage_functions(sc, smooth.surrogate)
    n_aux, n_w = fns.n_aux, fns.n_weights
    d = 4 + n_aux
    x = ca.MX.sym("x", d * n + 2)
    n_head = len(PARAM_NAMES)
    penalised = smooth.energy_model is not None
    p = ca.MX.sym("p", n_head + n * n_w + int(penalised))
    beta, tau, inv_step2, _, _, theta = ca.vertsplit(p[:n_head])
    weights = ca.reshape(p[n_head : n_head + n * n_w], n_w, n) if n_w else ca.MX(0, n)
    z = ca.reshape(x[: d * n], d, n)
    pos = ca.horzcat(z[:2, :], x[d * n :])
    step, aux = z[2:4, :], z[4:, :]
    scale = float(sc.n_ue)
    f = -ca.sum2(fns.value.map(n, MAP_MODE)(pos[:, :n], aux, beta, tau, theta, weights)) / scale
    ctx = _context(sc, pos, step, lambda: _Capacities(sc, pos, beta, None, n, d).value)
    if penalised:
        f = f + p[-1] * ctx.at(1).energy(smooth.energy_model.power_of_sq) / scale
    side, by_stage = None, [[] for _ in range(n + 1)]
    if constraints:
        probe = ShootingTranscription.pack_for(n, n_aux, line_waypoints(sc, n))
        side = side_rows(ctx, constraints, x, (p,), probe, G_MARGIN)
        by_stage = _rows_by_stage(side.g, x, d, n)
    g_parts, equality, at = [], [], [0] * (0 if side is None else side.n)
    for k in range(n + 1):
        if k < n:
            dyn = pos[:, k + 1] - pos[:, k] - step[:, k]
            g_parts += [dyn, ca.sumsqr(step[:, k]) * inv_step2 - 1.0]
            equality += [True, True, False]
        for j in by_stage[k]:  # the stage's side rows: path constraints, then terminal ones
            at[j] = len(equality)
            g_parts.append(side.g[j])
            equality.append(False)
    g = ca.vertcat(*g_parts)
    nlp = {"x": x, "p": p, "f": f, "g": g}
    return ShootingTranscription(
        scenario=sc,
        n_steps=n,
        objective=smooth.spec.name,
        kinematic=False,
        nlp=nlp,
        nlp_cached=nlp,
        derivatives={},
        n_aux=n_aux,
        n_weights=n_w,
        n_x=int(x.numel()),
        n_g=int(g.numel()),
        obj_scale=scale,
        f_fun=ca.Function("f", [x, p], [f]),
        equality=tuple(equality),
        side_at=tuple(at),
        ranked=smooth.spec.ranked,
        side=side,
        constraints=tuple(constraints),
        penalised=penalised,
    )


def _rows_by_stage(g: ca.MX, x: ca.MX, d: int, n: int) -> list[list[int]]:
    """The rows of ``g`` by the stage they follow: the last stage (``0 .. N``, ``N`` the
    terminal state) of the variables they read, from the sparsity of their Jacobian; rows
    that read several stages, or none, after the last."""
    rows, cols = ca.jacobian(g, x).sparsity().get_triplet()
    lo = np.full(int(g.numel()), n + 1)
    hi = np.full(int(g.numel()), -1)
    stage = np.minimum(np.asarray(cols) // d, n)
    np.minimum.at(lo, np.asarray(rows, dtype=np.intp), stage)
    np.maximum.at(hi, np.asarray(rows, dtype=np.intp), stage)
    out: list[list[int]] = [[] for _ in range(n + 1)]
    for j in range(int(g.numel())):
        out[hi[j] if 0 <= hi[j] == lo[j] else n].append(j)
    return out


def shooting_transcription(
    scenario: Scenario,
    n_steps: int,
    objective: str | Objective | SmoothObjective,
    kinematic: bool = False,
    *,
    constraints: tuple[Constraint, ...] = (),
) -> ShootingTranscription:
    """The cached :class:`ShootingTranscription` (``kinematic`` must be False), bound to the
    objective's weights and penalty like :func:`~trajopt.formulations.waypoints.transcription`."""
    if kinematic:
        raise TrajoptError(
            "kinematic limits are not available in the shooting transcription; "
            "use solver ipopt or sqpmethod"
        )
    smooth = smooth_objective(objective)
    tr = _cached_shooting(scenario, int(n_steps), smooth, tuple(constraints))
    if smooth.weights is None and not smooth.energy_weight:
        return tr
    return tr.with_objective(smooth)


@cached(32, "as the waypoint transcriptions (scenario, N, objective, constraints)")
def _cached_shooting(
    sc: Scenario, n: int, smooth: SmoothObjective, constraints: tuple[Constraint, ...]
) -> ShootingTranscription:
    return _build_shooting(sc, n, smooth, constraints)
