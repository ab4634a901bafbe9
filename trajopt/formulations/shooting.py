"""The waypoint NLP in stage-wise (multiple-shooting) form, the structure fatrop exploits:
states ``r_k``, controls ``u_k = (r_{k+1} - r_k, t_k)``, dynamics ``r_{k+1} = r_k + u_k``."""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import TrajoptError
from trajopt.formulations.surrogates import stage_functions
from trajopt.formulations.waypoints import G_MARGIN, MAP_MODE, PARAM_NAMES, Transcription
from trajopt.model.scenario import Scenario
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
    kinematic limits.
    """

    equality: tuple[bool, ...] = ()

    @property
    def block(self) -> int:
        """Variables per stage: ``r`` (2), the step (2), the auxiliaries."""
        return 4 + self.n_aux

    def pack(self, waypoints_m: ArrayLike, aux: ArrayLike | None = None) -> NDArray[np.float64]:
        x = self._pack_full(waypoints_m, aux)  # validates; interleaved (r_k, t_k), r_N
        n, d0 = self.n_steps, 2 + self.n_aux
        z0 = x[: n * d0].reshape(n, d0)
        wp = np.vstack([z0[:, :2], x[n * d0 :][None, :]])
        z = np.zeros((n, self.block))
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
        out["lbg"] = np.where(eq, 0.0, -np.inf)
        out["ubg"] = np.where(eq, 0.0, -G_MARGIN)
        return out


def _build_shooting(sc: Scenario, n: int, objective: str) -> ShootingTranscription:
    fns = stage_functions(sc, objective)
    n_aux, n_w = fns.n_aux, fns.n_weights
    d = 4 + n_aux
    x = ca.MX.sym("x", d * n + 2)
    n_head = len(PARAM_NAMES)
    p = ca.MX.sym("p", n_head + n * n_w)
    beta, tau, inv_step2, _, _, theta = ca.vertsplit(p[:n_head])
    weights = ca.reshape(p[n_head:], n_w, n) if n_w else ca.MX(0, n)
    z = ca.reshape(x[: d * n], d, n)
    pos = ca.horzcat(z[:2, :], x[d * n :])
    step, aux = z[2:4, :], z[4:, :]
    scale = float(sc.n_ue)
    f = -ca.sum2(fns.value.map(n, MAP_MODE)(pos[:, :n], aux, beta, tau, theta, weights)) / scale
    g_parts, equality = [], []
    for k in range(n):
        g_parts += [pos[:, k + 1] - pos[:, k] - step[:, k], ca.sumsqr(step[:, k]) * inv_step2 - 1.0]
        equality += [True, True, False]
    g = ca.vertcat(*g_parts)
    nlp = {"x": x, "p": p, "f": f, "g": g}
    return ShootingTranscription(
        scenario=sc,
        n_steps=n,
        objective=objective,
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
    )


def shooting_transcription(
    scenario: Scenario, n_steps: int, objective: str, kinematic: bool = False
) -> ShootingTranscription:
    """The cached :class:`ShootingTranscription` (``kinematic`` must be False)."""
    if kinematic:
        raise TrajoptError(
            "kinematic limits are not available in the shooting transcription; "
            "use solver ipopt or sqpmethod"
        )
    return _cached_shooting(scenario, int(n_steps), str(objective))


@cached(32, "as the waypoint transcriptions (scenario, N, objective)")
def _cached_shooting(sc: Scenario, n: int, objective: str) -> ShootingTranscription:
    return _build_shooting(sc, n, objective)
