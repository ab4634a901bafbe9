r"""Direct multiple shooting of the OCP with an RK4 integrator, stage-wise (what fatrop needs).

Piecewise-constant controls ``u_k`` on ``[t_k, t_{k+1})``; ``F(x_k, u_k)`` is ``substeps`` RK4
steps of length ``h / substeps`` (one step is exact for the double integrator, whose flight
under a constant acceleration is a quadratic); the gap-closing constraints are
``x_{k+1} - F(x_k, u_k) = 0``. The objective is Simpson's rule on the integrated state,

.. math::
    \int_{t_k}^{t_{k+1}} C\,dt \approx
    \tfrac h6 \big(C(r_k) + 4 C(r(t_k + h/2)) + C(F_r(x_k, u_k))\big),

each interval's end shared with the next one's start (once the gaps close they are
equal), so that every point belongs to one stage. Limits:
:func:`trajopt.formulations.ocp.rows.interval_rows` (exact between the nodes: the velocity
is linear in an interval, the controls constant). Layout ``(x_0, u_0, t_0, ..., x_{n-1},
u_{n-1}, t_{n-1}, x_n)`` with three auxiliaries per interval for ``p5``; ``g`` stage by
stage (gap, limits).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from trajopt.errors import TrajoptError
from trajopt.formulations.ocp.assemble import assemble
from trajopt.formulations.ocp.base import (
    PARAM_NAMES,
    OCPProgramme,
    Scaling,
    check_grid,
    weights_offset,
)
from trajopt.formulations.ocp.rows import interval_rows
from trajopt.formulations.surrogates import SmoothObjective
from trajopt.model.scenario import Scenario
from trajopt.motion.ocp_trajectory import interval_flown, rk4_step
from trajopt.motion.vehicles import Vehicle
from trajopt.problem.constraints.base import Constraint

__all__ = ["build_shooting", "default_substeps"]


def default_substeps(veh: Vehicle) -> int:
    """RK4 steps per interval: 1 for the double integrator (exact), 4 for the unicycle."""
    return 1 if veh.name == "double-integrator" else 4


def _stage_function(veh: Vehicle, sc: Scaling, h: float, d: int, substeps: int) -> ca.Function:
    """``(b_k, x_{k+1}, caps) -> (gap, positions (2, 3) [km], rows)``."""
    nx, nu = veh.n_x, veh.n_u
    bk = ca.SX.sym("bk", d)
    xk1 = ca.SX.sym("xk1", nx)
    caps = ca.SX.sym("caps", 3)
    xk, uk = sc.x(bk[:nx]), sc.u(bk[nx : nx + nu])
    dt = h / substeps
    x, mid = list(xk), None
    for j in range(substeps):
        x = rk4_step(veh, x, uk, dt, ca.cos, ca.sin)
        if 2 * (j + 1) == substeps:
            mid = x
    if mid is None:  # one step: half an interval in one RK4 step (exact for the DI)
        mid = rk4_step(veh, list(xk), uk, h / 2, ca.cos, ca.sin)
    gap = ca.vertcat(*[xk1[i] - x[i] / float(sc.sx[i]) for i in range(nx)])
    pos = ca.horzcat(ca.vertcat(*xk[:2]), ca.vertcat(*mid[:2]), ca.vertcat(*x[:2])) / 1000.0
    rows = interval_rows(veh, "multiple-shooting", h, sc.limits, caps, xk, uk)
    if veh.name == "double-integrator":  # the speed at the interval's end (v is linear)
        rows.append((x[2] ** 2 + x[3] ** 2) / sc.limits.v_max**2 - caps[0] ** 2)
    out = ca.vertcat(*rows) if rows else ca.SX(0, 1)
    return ca.Function("shoot_" + veh.name.replace("-", "_"), [bk, xk1, caps], [gap, pos, out])


def _flight_function(veh: Vehicle, sc: Scaling, h: float, d: int, substeps: int) -> ca.Function:
    """``(b_k, s) -> (position [m], velocity [m/s])`` at the fraction ``s`` of an interval:
    the double integrator's exact quadratic; the unicycle's exact velocity (``v`` and
    ``phi`` linear) and its position by ``substeps`` RK4 steps from the node."""
    nx, nu = veh.n_x, veh.n_u
    bk = ca.SX.sym("bk", d)
    s = ca.SX.sym("s")
    xk, uk = sc.x(bk[:nx]), sc.u(bk[nx : nx + nu])
    if veh.name == "double-integrator":
        _, _, pos, vel, _ = interval_flown(veh, "multiple-shooting", s, h, xk, uk)
    else:
        tau = s * h
        state, dt = list(xk), tau / substeps
        for _ in range(substeps):
            state = rk4_step(veh, state, uk, dt, ca.cos, ca.sin)
        pos = state[:2]
        vel = veh.velocity([0.0, 0.0, xk[2] + uk[0] * tau, xk[3] + uk[1] * tau], ca.cos, ca.sin)
    name = "flight_shoot_" + veh.name.replace("-", "_")
    return ca.Function(name, [bk, s], [ca.vertcat(*pos), ca.vertcat(*vel)])


def build_shooting(
    scenario: Scenario,
    T: float,
    smooth: SmoothObjective,
    veh: Vehicle,
    kind: str,
    h: float,
    end_at_rest: bool,
    substeps: int | None = None,
    constraints: tuple[Constraint, ...] = (),
) -> OCPProgramme:
    """The multiple-shooting programme of one structure (uncached)."""
    from trajopt.formulations.surrogates import stage_functions

    n = check_grid(T, h)
    m = default_substeps(veh) if substeps is None else int(substeps)
    if m < 1 or (m > 1 and m % 2):
        raise TrajoptError(f"substeps must be 1 or an even whole number; got {substeps!r}")
    sc = Scaling.of(veh, scenario)
    fns = stage_functions(scenario, smooth.surrogate)
    nx, nu, na = veh.n_x, veh.n_u, fns.n_aux
    d = nx + nu + 3 * na
    x = ca.MX.sym("x", d * n + nx)
    n_q = 2 * n + 1
    penalised = smooth.energy_model is not None
    p = ca.MX.sym("p", weights_offset(n) + n_q * fns.n_weights + int(penalised))
    caps = ca.reshape(p[len(PARAM_NAMES) : weights_offset(n)], 3, n)  # one column per interval
    B = ca.reshape(x[: d * n], d, n)
    X = ca.horzcat(B[:nx, :], x[d * n :])
    fun = _stage_function(veh, sc, h, d, m).map(n, "serial")
    gap, pos, rows = fun(B, X[:, 1:], caps)
    n_rows = int(rows.size1())
    g = ca.vec(ca.vertcat(gap, rows)) if n_rows else ca.vec(gap)
    equality = ((True,) * nx + (False,) * n_rows) * n
    idx = np.arange(d * n).reshape(n, d)
    ix_state = np.vstack([idx[:, :nx], d * n + np.arange(nx)[None, :]])

    def flight(ks: list[int], ss: list[float]) -> tuple[ca.MX, ca.MX]:
        fn = _flight_function(veh, sc, h, d, m).map(len(ks), "serial")
        return fn(B[:, ks], ca.DM(ss).T)

    # Simpson on every interval, its end shared with the next one's start (equal once the
    # gaps close): the points are each stage's start and middle, and the last stage's end;
    # each point is its own stage's (what fatrop's structure needs). Auxiliaries (t_k0,
    # t_k1, t_k2) per stage; t_k2 is used by the last stage only, the others fixed at 0.
    sel = [3 * k + j for k in range(n) for j in (0, 1)] + [3 * n - 1]
    pts = ca.reshape(pos, 2, 3 * n)[:, sel]
    aux = ca.reshape(B[nx + nu :, :], na, 3 * n)[:, sel] if na else ca.MX(0, n_q)
    weights = np.tile([h / 3, 2 * h / 3], n)
    weights[0] = h / 6
    weights = np.append(weights, h / 6)
    times = np.append((np.arange(2 * n) / 2) * h, n * h)
    aux_ix = idx[:, nx + nu :].reshape(n * 3, na)
    return assemble(
        scenario, T, smooth, veh, kind, h, n, m, end_at_rest, constraints,
        sc=sc, x=x, p=p, g=g, equality=equality, flight=flight, z=ca.vertcat(pts, aux),
        times=times, weights=weights, controls=B[nx : nx + nu, :], defect=gap, n_aux=na,
        n_weights=fns.n_weights, ix_state=ix_state, ix_control=idx[:, nx : nx + nu],
        ix_aux=aux_ix[sel], ix_unused=np.delete(aux_ix, sel, axis=0).ravel(),
    )  # fmt: skip
