r"""The OCP with the height a state: the double integrator in 3D by multiple shooting
(``docs/altitude.md``, *The OCP with the height a state*).

State ``(x, y, h, v_x, v_y, v_h)``, control ``(a_x, a_y, a_h)`` constant on every interval,
``F(x_k, u_k)`` the exact flight over one interval (one RK4 step, exact for a double
integrator), the gaps ``x_{k+1} - F(x_k, u_k) = 0``. On each interval the velocity is linear
and the height the quadratic ``h(s) = h_k + s h v_{h,k} + s^2 h^2 a_{h,k} / 2``, so the limits
hold as flown, between the nodes too:

* the horizontal ones on ``(x, y)`` by the planar rows
  (:func:`~trajopt.formulations.ocp.rows.interval_rows`: the speed at both ends of the
  linear velocity, ``|a_xy|``, the turn rate at the interval's smallest speed);
* the climb rate ``|v_h| <= V_z``: ``v_h`` is linear on the interval, so the node bounds
  hold it everywhere;
* the height range: the quadratic lies in the convex hull of its Bernstein coefficients
  ``h_k, h_k + h v_{h,k} / 2, h_{k+1}``: the nodes by bounds, the middle one by two rows;
* ``|a_h| <= a_max`` by bounds (the control is constant).

Every UAV link is evaluated at the current height through the laws' smooth height forms:
the per-point surrogate is the altitude NLP's
(:func:`~trajopt.formulations.altitude_nlp.altitude_stage_functions`), on Simpson's rule over
each interval's start, flown middle and end, as the planar programme's.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.formulations.altitude_nlp import altitude_stage_functions
from trajopt.formulations.ocp.base import (
    KM,
    MAP_MODE,
    PARAM_NAMES,
    OCPProgramme,
    Scaling,
    check_grid,
    stage_weights,
    weights_offset,
)
from trajopt.formulations.ocp.derivatives import objective_derivatives
from trajopt.formulations.ocp.rows import interval_rows
from trajopt.formulations.surrogates import SmoothObjective
from trajopt.model.scenario import Scenario
from trajopt.motion.altitude_ocp import AltitudeOCPTrajectory
from trajopt.motion.vehicles import Limits, get_vehicle
from trajopt.util.caches import cached

__all__ = ["HEIGHT_MARGIN_M", "AltitudeOCPProgramme", "build_altitude"]

#: The heights the programme keeps inside ``[min, max]`` [m]: IPOPT may end ~1e-8 km beyond
#: a bound or a row (``bound_relax_factor``, ``constr_viol_tol``), 1e-5 m, and the verdict
#: holds the range to 1e-6 m.
HEIGHT_MARGIN_M = 1e-3
#: States and controls per node.
NX, NU = 6, 3


def _scaling(sc: Scenario, h: float) -> Scaling:
    """Positions in km, horizontal speeds in ``V_max``, the climb rate in ``V_z``, the
    horizontal accelerations in ``a_max`` and the vertical one in ``min(a_max, 2 V_z / h)``
    (the most it can do in one interval within the climb limit: a tiny ``V_z`` stays well
    scaled)."""
    lim = Limits.of(sc)
    vz = sc.altitude.vz_max
    az = min(lim.a_max, 2.0 * vz / h)
    sx = np.array([KM, KM, KM, lim.v_max, lim.v_max, vz])
    su = np.array([lim.a_max, lim.a_max, az])
    return Scaling(sx, su, np.concatenate([sx[3:] / KM, su / sx[3:]]), lim)


def _stage_function(sc: Scenario, scale: Scaling, h: float, d: int) -> ca.Function:
    """``(b_k, x_{k+1}, caps) -> (gap (6,), positions (3, 3) [km], rows)``: one interval's
    gap, its start, flown middle and end, and its limit rows (``<= 0``)."""
    alt, lim = sc.altitude, scale.limits
    bk = ca.SX.sym("bk", d)
    xk1 = ca.SX.sym("xk1", NX)
    caps = ca.SX.sym("caps", 3)
    xk, uk = scale.x(bk[:NX]), scale.u(bk[NX : NX + NU])

    def flown(tau: float) -> list[Any]:
        p = [xk[i] + xk[3 + i] * tau + 0.5 * uk[i] * tau**2 for i in range(3)]
        return p + [xk[3 + i] + uk[i] * tau for i in range(3)]

    end, mid = flown(h), flown(h / 2)
    gap = ca.vertcat(*[xk1[i] - end[i] / float(scale.sx[i]) for i in range(NX)])
    pos = ca.horzcat(ca.vertcat(*xk[:3]), ca.vertcat(*mid[:3]), ca.vertcat(*end[:3])) / KM
    plane = get_vehicle("double-integrator")
    rows = interval_rows(plane, "multiple-shooting", h, lim, caps, [xk[0], xk[1], xk[3], xk[4]],
                         uk[:2])  # fmt: skip
    rows.append((end[3] ** 2 + end[4] ** 2) / lim.v_max**2 - caps[0] ** 2)  # v is linear
    b1 = (xk[2] + 0.5 * h * xk[5]) / KM  # the middle Bernstein coefficient of the height
    lo, hi = (alt.min + HEIGHT_MARGIN_M) / KM, (alt.max - HEIGHT_MARGIN_M) / KM
    rows += [b1 - hi, lo - b1]
    return ca.Function("shoot_altitude", [bk, xk1, caps], [gap, pos, ca.vertcat(*rows)])


class AltitudeOCPProgramme(OCPProgramme):
    """The OCP with the height a state (:func:`build_altitude`): the planar programme's
    interface (``pack``, ``params``, ``positions`` ``(n_q, 3)``...), with its own bounds
    and flight (:class:`~trajopt.motion.altitude_ocp.AltitudeOCPTrajectory`)."""

    #: The state columns that are zero at rest (``end_at_rest``): the velocity.
    rest_columns: tuple[int, ...] = (3, 4, 5)

    def trajectory(self, x: ArrayLike) -> AltitudeOCPTrajectory:
        """The flight of a solution ``x`` (its ends snapped to the mission's points)."""
        xv = np.asarray(x, float).ravel()
        states = xv[self.ix_state] * self.scaling.sx
        sc = self.scenario
        states[0, :3] = [*sc.start, sc.h_uav]
        states[-1, :3] = [*sc.destination, sc.h_uav]
        controls = xv[self.ix_control] * self.scaling.su
        return AltitudeOCPTrajectory(self.T, self.h, sc.delta, states, controls)

    def bounds(
        self,
        caps: ArrayLike = (1.0, 1.0, 1.0),
        square_margin_m: float = 0.0,
        center_m: ArrayLike | None = None,
        radius_m: float | None = None,
        fix_aux: bool = False,
        side_shift: ArrayLike | None = None,
    ) -> dict[str, NDArray[np.float64]]:
        """``lbx, ubx, lbg, ubg`` as the planar programme's (``side_shift`` unused: no side
        rows), with the heights of the inner nodes in ``[min, max]`` (less
        :data:`HEIGHT_MARGIN_M`), ``|v_h| <= V_z`` and ``|a_h| <= min(a_max, 2 V_z / h)``
        (less the speed's and the acceleration's caps)."""
        sc, alt = self.scenario, self.scenario.altitude
        cap = self.interval_caps(caps)
        node = np.minimum(np.hstack([cap[:, :1], cap]), np.hstack([cap, cap[:, -1:]]))
        lbx, ubx = np.full(self.n_x, -np.inf), np.full(self.n_x, np.inf)
        ix, iu = self.ix_state, self.ix_control
        ip = ix[:, :2]
        lo, hi = sc.flight_square
        lbx[ip], ubx[ip] = (lo + square_margin_m) / KM, (hi - square_margin_m) / KM
        if center_m is not None and radius_m is not None:
            c = np.asarray(center_m, float)[:, :2] / KM
            lbx[ip], ubx[ip] = (
                np.maximum(lbx[ip], c - radius_m / KM),
                np.minimum(ubx[ip], c + radius_m / KM),
            )
        lbx[ix[:, 2]] = (alt.min + HEIGHT_MARGIN_M) / KM
        ubx[ix[:, 2]] = (alt.max - HEIGHT_MARGIN_M) / KM
        for row, point in ((0, sc.start), (-1, sc.destination)):
            lbx[ix[row, :3]] = ubx[ix[row, :3]] = np.array([*point, sc.h_uav]) / KM
        lbx[ix[:, 3:]], ubx[ix[:, 3:]] = -node[0][:, None], node[0][:, None]
        # the norm of (a_x, a_y) is a row; a_h's scale is min(a_max, 2 V_z / h), a limit
        # it keeps anyway (|a_h| h = |v_h(t_k+1) - v_h(t_k)| <= 2 V_z)
        lbx[iu], ubx[iu] = -cap[1][:, None], cap[1][:, None]
        if self.end_at_rest:
            for row in (0, -1):
                lbx[ix[row, 3:]] = ubx[ix[row, 3:]] = 0.0
        if fix_aux and self.n_aux:
            lbx[self.ix_aux] = ubx[self.ix_aux] = 0.0
        lbx[self.ix_unused] = ubx[self.ix_unused] = 0.0
        eq = np.asarray(self.equality, dtype=bool)
        return {"lbx": lbx, "ubx": ubx, "lbg": np.where(eq, 0.0, -np.inf),
                "ubg": np.zeros(eq.size)}  # fmt: skip


def _evaluator(fn: ca.Function) -> Any:
    """The mapped altitude stage Hessian called as the planar one, ``(r[:2], (h, t), ...)``,
    returning NumPy ``(V (n_q,), G (d, n_q), H (d, d n_q))``."""

    def run(r2: Any, rest: Any, beta: Any, tau: Any, theta: Any, a: Any) -> tuple[Any, ...]:
        r = np.vstack([np.asarray(r2), np.asarray(rest)[:1]])
        v, g, h = fn(r, np.asarray(rest)[1:], beta, tau, theta, a)
        return v.full().ravel(), g.full(), h.full()

    return run


def build_altitude(
    sc: Scenario, T: float, smooth: SmoothObjective, h: float, end_at_rest: bool
) -> AltitudeOCPProgramme:
    """The cached programme of one structure (scenario with ``altitude``, ``T``, the
    objective's smooth form, the control step ``h`` dividing ``T``, ``end_at_rest``)."""
    return _build(sc, float(T), smooth, float(h), bool(end_at_rest))


@cached(8, "altitude OCP programmes in use: a few networks")
def _build(
    sc: Scenario, T: float, smooth: SmoothObjective, h: float, end_at_rest: bool
) -> AltitudeOCPProgramme:
    n = check_grid(T, h)
    scale = _scaling(sc, h)
    fns = altitude_stage_functions(sc, smooth)
    na, n_w = fns.n_aux, fns.n_weights
    d = NX + NU + 3 * na
    x = ca.MX.sym("x", d * n + NX)
    n_q = 2 * n + 1
    p = ca.MX.sym("p", weights_offset(n) + n_q * n_w)
    caps = ca.reshape(p[len(PARAM_NAMES) : weights_offset(n)], 3, n)
    B = ca.reshape(x[: d * n], d, n)
    X = ca.horzcat(B[:NX, :], x[d * n :])
    gap, pos, rows = _stage_function(sc, scale, h, d).map(n, "serial")(B, X[:, 1:], caps)
    n_rows = int(rows.size1())
    g = ca.vec(ca.vertcat(gap, rows))
    equality = ((True,) * NX + (False,) * n_rows) * n
    idx = np.arange(d * n).reshape(n, d)
    ix_state = np.vstack([idx[:, :NX], d * n + np.arange(NX)[None, :]])
    # Simpson on every interval, each end shared with the next start (the planar layout)
    sel = [3 * k + j for k in range(n) for j in (0, 1)] + [3 * n - 1]
    pts = ca.reshape(pos, 3, 3 * n)[:, sel]
    aux = ca.reshape(B[NX + NU :, :], na, 3 * n)[:, sel] if na else ca.MX(0, n_q)
    z = ca.vertcat(pts, aux)
    weights = np.append(np.tile([h / 3, 2 * h / 3], n), h / 6)
    weights[0] = h / 6
    times = np.append((np.arange(2 * n) / 2) * h, n * h)
    c = weights / (sc.delta * sc.n_ue)
    a = stage_weights(p, n, n_q, n_w)
    vals = fns.value.map(n_q, MAP_MODE)(z[:3, :], z[3:, :], p[0], p[1], p[2], a)
    f = -ca.sum2(vals * ca.DM(c).T)
    stage = (_evaluator(fns.hessian.map(n_q, MAP_MODE)), "off")
    derivs, f_cached, callbacks = objective_derivatives(
        sc, smooth.surrogate, x, p, z, c, g, n, None, stage=stage, n_weights=n_w
    )
    unused = idx[:, NX + NU :].reshape(n * 3, na)
    return AltitudeOCPProgramme(
        scenario=sc,
        vehicle=get_vehicle("double-integrator"),
        kind="multiple-shooting",
        objective_name=smooth.spec.name,
        T=float(T),
        h=float(h),
        n=n,
        substeps=1,
        end_at_rest=end_at_rest,
        scaling=scale,
        nlp={"x": x, "p": p, "f": f, "g": g},
        equality=equality,
        ix_state=ix_state,
        ix_control=idx[:, NX : NX + NU],
        ix_mid=None,
        ix_aux=unused[sel] if na else np.zeros((n_q, 0), np.intp),
        ix_unused=np.delete(unused, sel, axis=0).ravel() if na else np.zeros(0, np.intp),
        quad_times=times,
        quad_weights=weights,
        n_aux=na,
        n_weights=n_w,
        quad_positions=ca.Function("quad_positions", [x, p], [pts]),
        defects=ca.Function("defects", [x, p], [gap]),
        f_fun=ca.Function("f", [x, p], [f]),
        derivatives=derivs,
        cached_nlp={"x": x, "p": p, "f": f_cached, "g": g},
        callbacks=callbacks,
        ranked=smooth.spec.ranked,
    )
