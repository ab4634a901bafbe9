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

from trajopt.formulations import codegen
from trajopt.formulations.altitude_nlp import altitude_stage_functions
from trajopt.formulations.ocp import trapezoidal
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
from trajopt.formulations.ocp.rows import end_rows, interval_rows
from trajopt.formulations.surrogates import SmoothObjective
from trajopt.model.scenario import Scenario
from trajopt.motion.altitude_ocp import AltitudeOCPTrajectory
from trajopt.motion.vehicles import Limits, get_vehicle
from trajopt.util.caches import cached

__all__ = ["ALTITUDE_KINDS", "HEIGHT_MARGIN_M", "AltitudeOCPProgramme", "build_altitude"]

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
    rows = interval_rows(plane, "multiple-shooting", h, lim, caps, _flat(xk), uk[:2])
    rows.append((end[3] ** 2 + end[4] ** 2) / lim.v_max**2 - caps[0] ** 2)  # v is linear
    rows += _height_rows(alt, xk, h)
    return ca.Function("shoot_altitude", [bk, xk1, caps], [gap, pos, ca.vertcat(*rows)])


class AltitudeOCPProgramme(OCPProgramme):
    """The OCP with the height a state (:func:`build_altitude`): the planar programme's
    interface (``pack``, ``params``, ``positions`` ``(n_q, 3)``...), with its own bounds
    and flight (:class:`~trajopt.motion.altitude_ocp.AltitudeOCPTrajectory`)."""

    @property
    def rest_columns(self) -> NDArray[np.intp]:
        """The state columns that are zero at rest (``end_at_rest``): the velocity."""
        return np.arange(3, NX)

    def trajectory(self, x: ArrayLike) -> AltitudeOCPTrajectory:
        """The flight of a solution ``x`` (its ends snapped to the mission's points)."""
        xv = np.asarray(x, float).ravel()
        states = xv[self.ix_state] * self.scaling.sx
        sc = self.scenario
        states[0, :3] = [*sc.start, sc.h_uav]
        states[-1, :3] = [*sc.destination, sc.h_uav]
        controls = xv[self.ix_control] * self.scaling.su
        return AltitudeOCPTrajectory(self.T, self.h, sc.delta, states, controls, self.kind)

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
        per_u = node if iu.shape[0] == self.n + 1 else cap  # node or interval controls
        lbx[iu], ubx[iu] = -per_u[1][:, None], per_u[1][:, None]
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


def _stage(vm: ca.Function) -> tuple[Any, str]:
    """The mapped stage Hessian and how it runs: CasADi's virtual machine (``"off"``; 88 ms
    a call at the reference network's 241 points), or with
    :func:`trajopt.formulations.codegen.enabled` compiled C (``"compiled"``, ``"cached"``,
    or why compiling failed)."""
    if not codegen.enabled():
        return _evaluator(vm), "off"
    comp = codegen.compiled(vm)
    return _evaluator(comp.function), comp.status


def build_altitude(
    sc: Scenario, T: float, smooth: SmoothObjective, h: float, end_at_rest: bool,
    kind: str = "multiple-shooting",
) -> AltitudeOCPProgramme:  # fmt: skip
    """The cached programme of one structure (scenario with ``altitude``, ``T``, the
    objective's smooth form, the control step ``h`` dividing ``T``, ``end_at_rest``, the
    transcription ``kind``: :data:`ALTITUDE_KINDS`)."""
    return _build(sc, float(T), smooth, float(h), bool(end_at_rest), kind)


@cached(8, "altitude OCP programmes in use: a few networks")
def _build(
    sc: Scenario, T: float, smooth: SmoothObjective, h: float, end_at_rest: bool, kind: str
) -> AltitudeOCPProgramme:
    n = check_grid(T, h)
    scale = _scaling(sc, h)
    fns = altitude_stage_functions(sc, smooth)
    n_q = 2 * n + 1 if kind == "multiple-shooting" else n + 1
    p = ca.MX.sym("p", weights_offset(n) + n_q * fns.n_weights)
    caps = ca.reshape(p[len(PARAM_NAMES) : weights_offset(n)], 3, n)
    parts = ALTITUDE_KINDS[kind](sc, scale, h, n, fns.n_aux, caps)
    x, z, g = parts["x"], parts["z"], parts["g"]
    weights = parts["weights"]
    c = weights / (sc.delta * sc.n_ue)
    a = stage_weights(p, n, n_q, fns.n_weights)
    vals = fns.value.map(n_q, MAP_MODE)(z[:3, :], z[3:, :], p[0], p[1], p[2], a)
    f = -ca.sum2(vals * ca.DM(c).T)
    stage = _stage(fns.hessian.map(n_q, MAP_MODE))
    derivs, f_cached, callbacks = objective_derivatives(
        sc, smooth.surrogate, x, p, z, c, g, n, None, stage=stage, n_weights=fns.n_weights
    )
    return AltitudeOCPProgramme(
        scenario=sc,
        vehicle=get_vehicle("double-integrator"),
        kind=kind,
        objective_name=smooth.spec.name,
        T=float(T),
        h=float(h),
        n=n,
        substeps=1,
        end_at_rest=end_at_rest,
        scaling=scale,
        nlp={"x": x, "p": p, "f": f, "g": g},
        equality=parts["equality"],
        ix_state=parts["ix_state"],
        ix_control=parts["ix_control"],
        ix_mid=None,
        ix_aux=parts["ix_aux"],
        ix_unused=parts["ix_unused"],
        quad_times=parts["times"],
        quad_weights=weights,
        n_aux=fns.n_aux,
        n_weights=fns.n_weights,
        quad_positions=ca.Function("quad_positions", [x, p], [z[:3, :]]),
        defects=ca.Function("defects", [x, p], [parts["defects"]]),
        f_fun=ca.Function("f", [x, p], [f]),
        derivatives=derivs,
        cached_nlp={"x": x, "p": p, "f": f_cached, "g": g},
        callbacks=callbacks,
        ranked=smooth.spec.ranked,
    )


def _shooting(sc: Scenario, scale: Scaling, h: float, n: int, na: int, caps: Any) -> dict[str, Any]:
    """Multiple shooting: blocks ``(x_k, u_k, t_k0, t_k1, t_k2)`` then ``x_n``; ``g`` stage
    by stage (gap, rows); Simpson on each interval's start, flown middle and end, each end
    shared with the next start (the planar layout: every point its own stage's)."""
    d = NX + NU + 3 * na
    x = ca.MX.sym("x", d * n + NX)
    B = ca.reshape(x[: d * n], d, n)
    X = ca.horzcat(B[:NX, :], x[d * n :])
    gap, pos, rows = _stage_function(sc, scale, h, d).map(n, "serial")(B, X[:, 1:], caps)
    idx = np.arange(d * n).reshape(n, d)
    sel = [3 * k + j for k in range(n) for j in (0, 1)] + [3 * n - 1]
    aux = ca.reshape(B[NX + NU :, :], na, 3 * n)[:, sel] if na else ca.MX(0, 2 * n + 1)
    weights = np.append(np.tile([h / 3, 2 * h / 3], n), h / 6)
    weights[0] = h / 6
    unused = idx[:, NX + NU :].reshape(n * 3, na)
    return {
        "x": x,
        "g": ca.vec(ca.vertcat(gap, rows)),
        "equality": ((True,) * NX + (False,) * int(rows.size1())) * n,
        "defects": gap,
        "z": ca.vertcat(ca.reshape(pos, 3, 3 * n)[:, sel], aux),
        "weights": weights,
        "times": np.append((np.arange(2 * n) / 2) * h, n * h),
        "ix_state": np.vstack([idx[:, :NX], d * n + np.arange(NX)[None, :]]),
        "ix_control": idx[:, NX : NX + NU],
        "ix_aux": unused[sel] if na else np.zeros((2 * n + 1, 0), np.intp),
        "ix_unused": np.delete(unused, sel, axis=0).ravel() if na else np.zeros(0, np.intp),
    }


def _trapezoidal_function(sc: Scenario, scale: Scaling, h: float, d: int) -> ca.Function:
    """``(b_k, b_{k+1}, caps) -> (defect^, normalised defect, rows)`` of one interval: the
    trapezoidal defect (exact for the flight under ``(u_k + u_{k+1}) / 2``), the planar
    trapezoidal rows on ``(x, y)`` and the two rows of the height's middle Bernstein
    coefficient."""
    alt = sc.altitude
    bk, bk1 = ca.SX.sym("bk", d), ca.SX.sym("bk1", d)
    caps = ca.SX.sym("caps", 3)
    xk, xk1 = scale.x(bk[:NX]), scale.x(bk1[:NX])
    uk, uk1 = scale.u(bk[NX : NX + NU]), scale.u(bk1[NX : NX + NU])
    fk, fk1 = [*xk[3:], *uk], [*xk1[3:], *uk1]
    defect = ca.vertcat(*[(xk1[i] - xk[i] - 0.5 * h * (fk[i] + fk1[i])) / float(scale.sx[i])
                          for i in range(NX)])  # fmt: skip
    plane = get_vehicle("double-integrator")
    rows = interval_rows(plane, "trapezoidal", h, scale.limits, caps, _flat(xk), uk[:2],
                         _flat(xk1), uk1[:2])  # fmt: skip
    rows += _height_rows(alt, xk, h)
    return ca.Function("colloc_trapezoidal_altitude", [bk, bk1, caps],
                       [defect, defect / ca.DM(h * scale.rates), ca.vertcat(*rows)])  # fmt: skip


def _trapezoidal(
    sc: Scenario, scale: Scaling, h: float, n: int, na: int, caps: Any
) -> dict[str, Any]:
    """Trapezoidal collocation: node blocks ``(x_k, u_k, t_k)``; ``g`` the defects, the
    interval rows and the last node's; the trapezoid on the nodes."""
    d = NX + NU + na
    x = ca.MX.sym("x", d * (n + 1))
    B = ca.reshape(x, d, n + 1)
    fun = _trapezoidal_function(sc, scale, h, d).map(n, "serial")
    defect, norm, rows = fun(B[:, :-1], B[:, 1:], caps)
    xn, un = scale.x(B[:NX, -1]), scale.u(B[NX : NX + NU, -1])
    plane = get_vehicle("double-integrator")
    g_end = ca.vertcat(*end_rows(plane, "trapezoidal", scale.limits, caps[:, -1], _flat(xn),
                                 un[:2]))  # fmt: skip
    g = ca.vertcat(ca.vec(norm), ca.vec(rows), g_end)
    idx = np.arange(d * (n + 1)).reshape(n + 1, d)
    times, weights = trapezoidal.quadrature(n, h)
    return {
        "x": x,
        "g": g,
        "equality": (True,) * (NX * n) + (False,) * (int(g.numel()) - NX * n),
        "defects": defect,
        "z": ca.vertcat(B[:3, :], B[NX + NU :, :]),
        "weights": weights,
        "times": times,
        "ix_state": idx[:, :NX],
        "ix_control": idx[:, NX : NX + NU],
        "ix_aux": idx[:, NX + NU :],
        "ix_unused": np.zeros(0, np.intp),
    }


def _flat(state: list[Any]) -> list[Any]:
    """The planar double integrator's state ``(x, y, v_x, v_y)`` of a 3D one."""
    return [state[0], state[1], state[3], state[4]]


def _height_rows(alt: Any, xk: list[Any], h: float) -> list[Any]:
    """``<= 0`` rows of the middle Bernstein coefficient ``h_k + h v_{h,k} / 2`` of the
    interval's height (a quadratic whose ends are nodes, held by bounds): within
    ``[min, max]`` less :data:`HEIGHT_MARGIN_M` [km]."""
    b1 = (xk[2] + 0.5 * h * xk[5]) / KM
    lo, hi = (alt.min + HEIGHT_MARGIN_M) / KM, (alt.max - HEIGHT_MARGIN_M) / KM
    return [b1 - hi, lo - b1]


#: The transcriptions of the OCP with the height a state: ``(scenario, scaling, h, n,
#: n_aux, caps) -> parts`` (variables, rows, quadrature, layout).
ALTITUDE_KINDS: dict[str, Any] = {"multiple-shooting": _shooting, "trapezoidal": _trapezoidal}
