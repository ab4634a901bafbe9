r"""Direct collocation of the OCP, assembled for either kind: trapezoidal
(:mod:`~trajopt.formulations.ocp.trapezoidal`) or Hermite-Simpson
(:mod:`~trajopt.formulations.ocp.hermite_simpson`), which give the defect and the quadrature.

The limit rows are :func:`trajopt.formulations.ocp.rows.interval_rows`. Layout: node
blocks ``(x_k, u_k, t_k)`` then, for Hermite-Simpson, midpoint
blocks ``(u_m, t_m)``; ``t`` the quadrature points' auxiliaries (``p5``). See ``docs/ocp.md``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from trajopt.formulations.ocp import hermite_simpson, trapezoidal
from trajopt.formulations.ocp.assemble import assemble
from trajopt.formulations.ocp.base import PARAM_NAMES, OCPProgramme, Scaling, check_grid
from trajopt.formulations.ocp.rows import end_rows, interval_rows
from trajopt.formulations.surrogates import SmoothObjective
from trajopt.model.scenario import Scenario
from trajopt.motion.ocp_trajectory import interval_flown
from trajopt.motion.vehicles import Vehicle
from trajopt.problem.constraints.base import Constraint

__all__ = ["KINDS", "build_collocation"]

#: The collocation kinds: modules with ``MIDPOINTS``, ``step`` and ``quadrature``.
KINDS = {"trapezoidal": trapezoidal, "hermite-simpson": hermite_simpson}


def _interval_function(
    veh: Vehicle, sc: Scaling, kind: str, h: float, d: int, dm: int
) -> ca.Function:
    """``(b_k, b_{k+1}, m_k, caps_k) -> (defect^, normalised defect, mid position [km], rows)``."""
    nx, nu = veh.n_x, veh.n_u
    bk, bk1 = ca.SX.sym("bk", d), ca.SX.sym("bk1", d)
    mk = ca.SX.sym("mk", dm)
    caps = ca.SX.sym("caps", 3)
    xk, xk1 = sc.x(bk[:nx]), sc.x(bk1[:nx])
    uk, uk1 = sc.u(bk[nx : nx + nu]), sc.u(bk1[nx : nx + nu])
    um = sc.u(mk[:nu]) if dm else None
    step = KINDS[kind].step(veh, h, xk, uk, xk1, uk1, um)
    defect = ca.vertcat(*[(xk1[i] - xk[i] - step[i]) / float(sc.sx[i]) for i in range(nx)])
    norm = defect / ca.DM(h * sc.rates)
    rows = interval_rows(veh, kind, h, sc.limits, caps, xk, uk, xk1, uk1, um)
    if dm:
        _, _, pm, _, _ = interval_flown(veh, kind, 0.5, h, xk, uk, xk1, uk1, um, ca.cos, ca.sin)
    else:
        pm = [0.0, 0.0]
    name = "colloc_" + (kind + "_" + veh.name).replace("-", "_")
    out = ca.vertcat(*rows) if rows else ca.SX(0, 1)
    return ca.Function(name, [bk, bk1, mk, caps], [defect, norm, ca.vertcat(*pm) / 1000.0, out])


def _flight_function(
    veh: Vehicle, sc: Scaling, kind: str, h: float, d: int, dm: int
) -> ca.Function:
    """``(b_k, b_{k+1}, m_k, s) -> (position [m], velocity [m/s])`` of the interpolant at
    the fraction ``s`` of an interval (what the side constraints read)."""
    nx, nu = veh.n_x, veh.n_u
    bk, bk1 = ca.SX.sym("bk", d), ca.SX.sym("bk1", d)
    mk = ca.SX.sym("mk", dm)
    s = ca.SX.sym("s")
    xk, xk1 = sc.x(bk[:nx]), sc.x(bk1[:nx])
    uk, uk1 = sc.u(bk[nx : nx + nu]), sc.u(bk1[nx : nx + nu])
    um = sc.u(mk[:nu]) if dm else None
    _, _, pos, vel, _ = interval_flown(veh, kind, s, h, xk, uk, xk1, uk1, um, ca.cos, ca.sin)
    name = "flight_" + (kind + "_" + veh.name).replace("-", "_")
    return ca.Function(name, [bk, bk1, mk, s], [ca.vertcat(*pos), ca.vertcat(*vel)])


def build_collocation(
    scenario: Scenario,
    T: float,
    smooth: SmoothObjective,
    veh: Vehicle,
    kind: str,
    h: float,
    end_at_rest: bool,
    substeps: int = 1,
    constraints: tuple[Constraint, ...] = (),
) -> OCPProgramme:
    """The trapezoidal or Hermite-Simpson programme of one structure (uncached)."""
    from trajopt.formulations.surrogates import stage_functions

    n = check_grid(T, h)
    sc = Scaling.of(veh, scenario)
    fns = stage_functions(scenario, smooth.surrogate)
    nx, nu, na = veh.n_x, veh.n_u, fns.n_aux
    hs = KINDS[kind].MIDPOINTS
    d = nx + nu + na  # node block (x_k, u_k, t_k)
    dm = nu + na if hs else 0  # midpoint block (u_m, t_m)
    n_node = d * (n + 1)
    x = ca.MX.sym("x", n_node + dm * n)
    n_head = len(PARAM_NAMES) + 3 * n
    n_q = (2 * n + 1) if hs else (n + 1)
    penalised = smooth.energy_model is not None
    p = ca.MX.sym("p", n_head + n_q * fns.n_weights + int(penalised))
    caps = ca.reshape(p[3 : 3 + 3 * n], 3, n)  # one column per interval
    B = ca.reshape(x[:n_node], d, n + 1)
    M = ca.reshape(x[n_node:], dm, n) if hs else ca.MX(0, n)
    fun = _interval_function(veh, sc, kind, h, d, dm).map(n, "serial")
    defect, norm, pm, rows = fun(B[:, :-1], B[:, 1:], M, caps)
    xn, un = sc.x(B[:nx, -1]), sc.u(B[nx : nx + nu, -1])
    g_end = ca.vertcat(*end_rows(veh, kind, sc.limits, caps[:, -1], xn, un))
    g = ca.vertcat(ca.vec(norm), ca.vec(rows), g_end)

    idx = np.arange(n_node).reshape(n + 1, d)
    ix_mid = ix_mid_aux = None
    if hs:
        midx = n_node + np.arange(dm * n).reshape(n, dm)
        ix_mid, ix_mid_aux = midx[:, :nu], midx[:, nu:]
    ix_aux = idx[:, nx + nu :]
    if hs:
        ix_aux = np.vstack([ix_aux, ix_mid_aux])

    def flight(ks: list[int], ss: list[float]) -> tuple[ca.MX, ca.MX]:
        fn = _flight_function(veh, sc, kind, h, d, dm).map(len(ks), "serial")
        nxt = [k + 1 for k in ks]
        mid = M[:, ks] if hs else ca.MX(0, len(ks))
        return fn(B[:, ks], B[:, nxt], mid, ca.DM(ss).T)

    node_pos = B[:2, :]
    node_aux = B[nx + nu :, :]
    # Quadrature points: the nodes, then (Hermite-Simpson) the midpoints.
    z = ca.vertcat(node_pos, node_aux)
    if hs:
        z = ca.horzcat(z, ca.vertcat(pm, M[nu:, :]))
    times, weights = KINDS[kind].quadrature(n, h)
    return assemble(
        scenario, T, smooth, veh, kind, h, n, 1, end_at_rest, constraints,
        sc=sc, x=x, p=p, g=g, equality=(True,) * (nx * n) + (False,) * (int(g.numel()) - nx * n),
        flight=flight, z=z, times=times, weights=weights,
        controls=ca.horzcat(B[nx : nx + nu, :], M[:nu, :]) if hs else B[nx : nx + nu, :],
        defect=defect, n_aux=na, n_weights=fns.n_weights, ix_state=idx[:, :nx],
        ix_control=idx[:, nx : nx + nu], ix_aux=ix_aux, ix_mid=ix_mid,
    )  # fmt: skip
