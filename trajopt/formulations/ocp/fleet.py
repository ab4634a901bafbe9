r"""The joint OCP of a fleet: every UAV its own vehicle state and controls, transcribed as the
one-UAV OCP is, the fleet's smoothed rate at every quadrature point, and the separation of
every pair as flown (``docs/ocp.md``, *Several UAVs*).

UAV ``u``'s part is the one-UAV programme of its own mission
(:meth:`~trajopt.model.fleet.Fleet.member`: its start, destination and ``v_max``), built by
:func:`~trajopt.formulations.ocp.build` with the same vehicle, transcription, ``h`` and side
constraints (its no-fly zones' and energy budget's rows on its own flight): its dynamics,
its limits between the nodes, its bounds. The joint programme stacks them,
``x = (x_0, .., x_{U-1})``, ``p = (p_0, .., p_{U-1})`` (``beta`` is ``p_0[0]``), and adds

* the objective ``-(1 / (delta K)) sum_j w_j C~(r_{0}(t_j), .., r_{U-1}(t_j))``, the fleet's
  per-step surrogate (:func:`~trajopt.formulations.fleet_nlp.fleet_stage_function`, as the
  fleet's NLP) at the transcription's quadrature points, its gradient and Hessian from one
  evaluation of the mapped stage Hessian per iterate (:mod:`~trajopt.formulations.ocp.cached`);
* the separation rows. With ``d(t) = r_a(t) - r_b(t)`` a pair's relative flight, take the
  points ``t_j = j h / S`` (the fixed ends left out). Between two consecutive points
  ``|d''| <= A_a + A_b =: A`` (each ``A`` the largest ``|r''|`` its limits allow,
  :func:`~trajopt.formulations.ocp.side.accel_bound`), so ``d`` strays from the chord of its
  two points by at most ``b = A dt^2 / 8`` (``dt = h / S``); the chord is at most
  ``L = (V_a + V_b) dt + 2 s`` long (``V`` the speed limits as the verdict holds them, ``s``
  how far the points may lie from the flight). A chord whose ends are both at least
  ``rho`` from the origin comes nearest it at the foot of the perpendicular, at most
  ``L / 2`` from one end, so at no less than ``sqrt(rho^2 - L^2 / 4)``. The rows

  .. math::
      |d(t_j)|^2 \ge \rho^2 = (d_{sep} + b + 2 s)^2 + L^2 / 4

  therefore keep ``|d(t)| >= d_sep`` on every sub-interval between two rows: as flown.
  Where a pair starts (or ends) within ``rho`` of each other (at least ``d_sep``, which the
  scenario demands, but less than ``rho``), the first (last) sub-interval rests on the
  verdict alone. ``S`` is one point every :data:`SEPARATION_DT` seconds: at ``h = 2 s``
  the double integrator's ``rho`` is 50.90 m for ``d_sep = 50 m``.

One UAV is no fleet: the one-UAV form is the one-UAV programme itself, unchanged.
"""

from __future__ import annotations

import itertools
import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.formulations.fleet_nlp import fleet_stage_function
from trajopt.formulations.ocp import DEFAULT_TRANSCRIPTION, build
from trajopt.formulations.ocp.base import KM, MAP_MODE, OCPProgramme, effort, plus
from trajopt.formulations.ocp.derivatives import objective_derivatives
from trajopt.formulations.ocp.side import OCPContext
from trajopt.formulations.surrogates import SmoothObjective, smooth_objective
from trajopt.formulations.waypoints import G_MARGIN
from trajopt.model.fleet import fleet_of
from trajopt.model.scenario import Scenario
from trajopt.motion.fleet_flight import FleetFlight
from trajopt.problem.constraints.base import Constraint
from trajopt.problem.objectives import Objective
from trajopt.util.caches import cached

__all__ = ["SEPARATION_DT", "FleetOCPProgramme", "build_fleet", "separation_radius"]

#: The longest time [s] between two separation rows of a pair: ``S = ceil(h / 0.5)`` rows
#: per interval, about 0.9 m of margin for the double integrator at ``V_max = 17.7 m/s``
#: (mostly the chord's ``L^2 / (8 d_sep)``), as the zones' densest spacing.
SEPARATION_DT = 0.5


def separation_radius(a: OCPContext, b: OCPContext, d_sep: float, dt: float) -> float:
    """``rho`` [m] of the module's rows of two UAVs whose contexts give their speed limit as
    flown, their ``A`` and their points' slack, with rows ``dt`` seconds apart."""
    bulge = (a.accel + b.accel) * dt**2 / 8.0
    slack = a.slack + b.slack
    chord = (a.speed + b.speed) * dt + 2.0 * slack
    return math.sqrt((d_sep + bulge + 2.0 * slack) ** 2 + chord**2 / 4.0)


@dataclass(frozen=True, eq=False)
class FleetOCPProgramme:
    """The joint OCP of one structure (a *programme* for
    :func:`trajopt.solvers.nlpsol.solve_nlp`).

    Attributes
    ----------
    members : tuple of OCPProgramme
        UAV ``u``'s one-UAV programme; its variables are ``x[x_slices[u]]``, its
        parameters ``p[p_slices[u]]``, its rows ``g[g_slices[u]]``.
    n_sep : int
        Separation rows, the last of ``g``: pairs ``(a, b)`` in order, each at the
        ``sep_times`` [s].
    rho : (pairs,) [m]
        Each pair's ``rho``.
    """

    scenario: Scenario
    members: tuple[OCPProgramme, ...]
    x_slices: tuple[slice, ...]
    p_slices: tuple[slice, ...]
    g_slices: tuple[slice, ...]
    nlp_cached: dict[str, Any]
    derivatives: dict[str, Any]
    equality: tuple[bool, ...]
    n_sep: int
    sep_times: NDArray[np.float64]
    rho: NDArray[np.float64]
    f_fun: ca.Function
    callbacks: tuple[Any, ...] = ()
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    @property
    def n_uav(self) -> int:
        return len(self.members)

    @property
    def n(self) -> int:
        """Intervals (every UAV's)."""
        return self.members[0].n

    @property
    def n_x(self) -> int:
        return int(self.nlp_cached["x"].numel())

    @property
    def n_g(self) -> int:
        return int(self.nlp_cached["g"].numel())

    def split(self, x: ArrayLike) -> list[NDArray[np.float64]]:
        """Each UAV's part of ``x``."""
        xv = np.asarray(x, float).ravel()
        return [xv[s] for s in self.x_slices]

    def pack(self, parts: Sequence[ArrayLike]) -> NDArray[np.float64]:
        """``x`` of every UAV's one-UAV point."""
        return np.concatenate([np.asarray(p, float).ravel() for p in parts])

    def trajectory(self, x: ArrayLike) -> FleetFlight:
        """The fleet's flight of a solution ``x`` (each UAV's the one-UAV interpolant)."""
        flights = tuple(m.trajectory(xu) for m, xu in zip(self.members, self.split(x), strict=True))
        return FleetFlight.of(flights, self.members[0].T)

    def bounds(
        self,
        caps: Sequence[ArrayLike],
        square_margin_m: Sequence[float],
        center_m: Sequence[ArrayLike] | None = None,
        radius_m: float | None = None,
        side_shift: Sequence[ArrayLike | None] | None = None,
    ) -> dict[str, NDArray[np.float64]]:
        """Every UAV's :meth:`~trajopt.formulations.ocp.base.OCPProgramme.bounds` (per UAV:
        ``caps``, ``square_margin_m``, ``center_m``, ``side_shift``), then the separation
        rows held ``G_MARGIN`` inside."""
        parts = [
            m.bounds(caps[u], square_margin_m[u], None if center_m is None else center_m[u],
                     radius_m, side_shift=None if side_shift is None else side_shift[u])
            for u, m in enumerate(self.members)
        ]  # fmt: skip
        out = {k: np.concatenate([b[k] for b in parts]) for k in ("lbx", "ubx", "lbg", "ubg")}
        out["lbg"] = np.concatenate([out["lbg"], np.full(self.n_sep, -np.inf)])
        out["ubg"] = np.concatenate([out["ubg"], np.full(self.n_sep, -G_MARGIN)])
        return out

    def params(
        self, beta: float, tau: float, theta: float, caps: Sequence[ArrayLike]
    ) -> NDArray[np.float64]:
        """``p`` of one stage: every UAV's parameters with its own ``caps``."""
        return np.concatenate(
            [m.params(beta, tau, theta, caps[u]) for u, m in enumerate(self.members)]
        )

    def surrogate_value(self, x: ArrayLike, p: ArrayLike) -> float:
        """``(1 / delta) int C~ dt`` of the fleet by the quadrature (units of the objective)."""
        return -float(self.f_fun(np.asarray(x, float), np.asarray(p, float))) * self.scenario.n_ue

    def max_defect(self, x: ArrayLike) -> float:
        """The largest dynamics defect of any UAV (scaled state units)."""
        return max(m.max_defect(xu) for m, xu in zip(self.members, self.split(x), strict=True))


def build_fleet(
    scenario: Scenario,
    T: float,
    objective: str | Objective | SmoothObjective = "pf",
    vehicle: str = "double-integrator",
    transcription: str = DEFAULT_TRANSCRIPTION,
    h: float = 2.0,
    end_at_rest: bool = False,
    substeps: int | None = None,
    constraints: Sequence[Constraint] = (),
) -> FleetOCPProgramme:
    """The cached joint programme of a fleet's structure (built once, solved many times);
    the options are :func:`~trajopt.formulations.ocp.build`'s, for every UAV."""
    options = (float(T), smooth_objective(objective), vehicle, transcription, float(h),
               bool(end_at_rest), substeps, tuple(constraints))  # fmt: skip
    return _cached(scenario, options)


@cached(8, "joint OCP programmes in use: a fleet or two x transcriptions")
def _cached(sc: Scenario, options: tuple[Any, ...]) -> FleetOCPProgramme:
    fleet = fleet_of(sc)
    smooth = options[1]
    members = tuple(build(fleet.member(sc, u), *options) for u in range(fleet.n))
    x_sl, p_sl, g_sl = (_slices([f(m) for m in members]) for f in (
        lambda m: m.n_x, lambda m: int(m.nlp["p"].numel()), lambda m: m.n_g))  # fmt: skip
    x = ca.MX.sym("x", x_sl[-1].stop)
    p = ca.MX.sym("p", p_sl[-1].stop)
    xs, ps = [x[s] for s in x_sl], [p[s] for s in p_sl]
    g_parts, z_parts, extra = [], [], None
    for m, xu, pu in zip(members, xs, ps, strict=True):
        mx, mp = m.nlp["x"], m.nlp["p"]
        g_parts.append(ca.Function("g_uav", [mx, mp], [m.nlp["g"]])(xu, pu))
        z_parts.append(m.quad_positions(xu, pu))
        extra = plus(extra, _effort(m, xu))
    sep_g, times, rho = _separation_rows(sc, members, xs)
    g = ca.vertcat(*g_parts, sep_g)
    z = ca.vertcat(*z_parts)  # (2U, n_q) [km]: every UAV at each quadrature point
    lead = members[0]
    c = lead.quad_weights / (sc.delta * sc.n_ue)
    derivs, f_cached, callbacks = objective_derivatives(
        sc, smooth.surrogate, x, p, z, c, g, lead.n, extra,
        stage=(_fleet_stage(sc, smooth, lead.n_q), "off"),
    )  # fmt: skip
    f_plain = ca.Function("f_fleet_ocp", [x, p], [_value(sc, smooth, z, c, p)])
    return FleetOCPProgramme(
        scenario=sc,
        members=members,
        x_slices=x_sl,
        p_slices=p_sl,
        g_slices=g_sl,
        nlp_cached={"x": x, "p": p, "f": f_cached, "g": derivs["g"](x, p)},
        derivatives=derivs,
        equality=tuple(e for m in members for e in m.equality) + (False,) * int(sep_g.numel()),
        n_sep=int(sep_g.numel()),
        sep_times=times,
        rho=rho,
        f_fun=f_plain,
        callbacks=callbacks,
    )


def _slices(sizes: list[int]) -> tuple[slice, ...]:
    ends = np.cumsum([0, *sizes])
    return tuple(slice(int(a), int(b)) for a, b in itertools.pairwise(ends))


def _effort(m: OCPProgramme, xu: Any) -> Any:
    """The one-UAV programme's effort term on its controls (None where it is 0)."""
    cols = m.ix_control if m.ix_mid is None else np.vstack([m.ix_control, m.ix_mid])
    nu = cols.shape[1]
    return effort(m.vehicle, ca.reshape(xu[cols.ravel().tolist()], nu, cols.shape[0]))


def _fleet_stage(sc: Scenario, smooth: SmoothObjective, n_q: int) -> Any:
    """The fleet's stage Hessian over ``n_q`` points in the shared evaluation's form
    (``(r, t, beta, ..) -> (V, G, H)``, ``r`` and ``t`` the rows of every UAV's positions)."""
    vm = fleet_stage_function(sc, smooth).hessian.map(n_q, MAP_MODE)

    def run(r: Any, t: Any, beta: float, *_: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        v, grad, hess = vm(np.vstack([r, t]), beta)
        return v.full().ravel(), grad.full(), hess.full()

    return run


def _value(sc: Scenario, smooth: SmoothObjective, z: Any, c: NDArray[np.float64], p: Any) -> Any:
    """``-sum_j c_j C~(z_j)`` (MX), the objective without its effort term."""
    vals = fleet_stage_function(sc, smooth).value.map(int(z.size2()), MAP_MODE)(z, p[0])
    return -ca.sum2(vals * ca.DM(c).T)


def _separation_rows(
    sc: Scenario, members: tuple[OCPProgramme, ...], xs: list[Any]
) -> tuple[Any, NDArray[np.float64], NDArray[np.float64]]:
    """The rows ``1 - |d(t_j)|^2 / rho^2 <= -G_MARGIN`` of every pair (the module's), their
    times [s] and each pair's ``rho`` [m]."""
    lead = members[0]
    n, h = lead.n, lead.h
    per = max(1, math.ceil(h / SEPARATION_DT - 1e-9))
    dt = h / per
    times = np.arange(1, n * per) * dt
    k = np.minimum(np.floor(times / h + 1e-9).astype(int), n - 1)
    s = np.clip(times / h - k, 0.0, 1.0)
    pos, ctx = [], []
    for m, xu in zip(members, xs, strict=True):
        flown, _ = m.flight(k.tolist(), s.tolist())
        pos.append(ca.Function("sep_points", [m.nlp["x"]], [flown / KM])(xu))
        ctx.append(OCPContext(m.scenario, m.vehicle, m.kind, m.T, h, n, m.flight, None))
    rows, rho = [], []
    a_idx, b_idx = np.triu_indices(len(members), k=1)
    for a, b in zip(a_idx, b_idx, strict=True):
        r = separation_radius(ctx[a], ctx[b], sc.separation, dt)
        d = pos[a] - pos[b]
        rows.append(ca.vec(1.0 - ca.sum1(d * d) / (r / KM) ** 2))
        rho.append(r)
    if sc.separation <= 0:
        return ca.MX(0, 1), times, np.zeros(len(rho))
    return ca.vertcat(*rows), times, np.array(rho)
