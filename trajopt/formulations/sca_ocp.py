r"""The convex subproblem of successive convexification on the double-integrator OCP.

The programme is the OCP's trapezoidal collocation (:mod:`trajopt.formulations.ocp`): node
positions :math:`p_k` [km], velocities :math:`v_k` (in :math:`V_{max}`) and accelerations
:math:`u_k` (in :math:`a_{max}`), :math:`k = 0..n`, on a grid of step :math:`h`. Its
dynamics are linear and its speed and acceleration limits convex, so they are kept
exactly; only the objective and the turn-rate rows are convexified:

.. math::
    \max \sum_{k=1}^{n-1} g_k^\top d_k - \lVert L_k^\top d_k\rVert^2 - \lambda \sum_j s_j
    \quad\text{s.t.}\quad
    \begin{aligned}
    & p_{k+1} - p_k = \tfrac{h V}{2}(v_k + v_{k+1}),\;
      v_{k+1} - v_k = \tfrac{h a_{max}}{2 V}(u_k + u_{k+1}),\\
    & \lVert v_k\rVert \le c,\; \lVert u_k\rVert \le c,\; p_k,\,
      p_k + \tfrac{h V}{2} v_k \in [lo, hi],\; p_0, p_n \text{ fixed},\\
    & \bar\ell_j + G_j^\top (v_k, u_k, u_{k+1}) \le s_j,\; s \ge 0
      \quad\text{(the two turn rows of each interval, linearised)},\\
    & \lVert d_k\rVert_\infty \le \Delta,\; \lVert v_k - \bar v_k\rVert_\infty \le \Delta_v,\;
      \lVert u_k - \bar u_k\rVert_\infty \le \Delta_u,
    \end{aligned}

with :math:`d_k = p_k - \bar p_k`, :math:`c = 1 -` the OCP's margin, and the slacks
:math:`s` the exact-penalty buffers of SCvx (the linearised turn rows may be violated at a
cost :math:`\lambda` per unit). With the trapezoidal rule the velocity is linear and the
acceleration constant on each interval, so node cones bound the speed and the acceleration
everywhere (the midpoint acceleration is a convex combination of the nodes'), the position
is quadratic, so its middle Bernstein point in the square keeps the flight there, and the
turn rows at the interval's smallest speed bound its turn rate (``docs/ocp.md``).

Built once per structure (``n``, ``h``, model): every datum is a :class:`cvxpy.Parameter`
(DPP), as in :mod:`trajopt.formulations.sca`. :func:`turn_rows` gives the rows and their
Jacobians of all intervals in one call of a mapped CasADi function.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any, ClassVar

import casadi as ca
import cvxpy as cp
import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import lookup
from trajopt.formulations.ocp.rows import interval_rows
from trajopt.formulations.sca import MODELS, CompiledProgramme
from trajopt.motion.vehicles import Limits, get_vehicle
from trajopt.util.caches import cached

__all__ = ["BUILD_COUNT", "OCPSubproblem", "ocp_subproblem", "turn_rows"]

#: Subproblems built so far, per structure (for the tests of "built once").
BUILD_COUNT: dict[tuple[int, str], int] = {}
#: Margin [km] of the middle Bernstein points inside the square: far above the conic
#: solver's tolerance (its points are not clipped afterwards, the nodes are).
SQUARE_MARGIN_KM = 1e-6


@cached(16, "(n, h, limits): one per mission and vehicle limits, a few in a process")
def _turn_function(n: int, h: float, v_max: float, a_max: float, omega: float, cap: float) -> Any:
    """``(v_k (2, n), u_k (2, n), u_{k+1} (2, n)) -> (rows (2, n), jac (2, 6 n))``, scaled."""
    veh = get_vehicle("double-integrator")
    lim = Limits(v_max=v_max, a_max=a_max, omega_max=omega)
    z = ca.SX.sym("z", 6)  # (v_k, u_k, u_{k+1}) in V_max and a_max units
    xk = [0.0, 0.0, z[0] * v_max, z[1] * v_max]
    uk, uk1 = [z[2] * a_max, z[3] * a_max], [z[4] * a_max, z[5] * a_max]
    rows = interval_rows(veh, "trapezoidal", h, lim, [cap, cap, cap], xk, uk, None, uk1)
    # The trapezoidal double integrator's rows: speed, mean acceleration, turn +, turn -,
    # node acceleration; the turn rows are the only ones not kept as cones.
    assert len(rows) == 5
    turn = ca.vertcat(rows[2], rows[3])
    f = ca.Function("turn", [z], [turn, ca.jacobian(turn, z)])
    return f.map(n, "serial")


def turn_rows(
    v: NDArray[np.float64], u: NDArray[np.float64], h: float, limits: Limits, cap: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Turn rows ``(n, 2)`` and their Jacobians ``(n, 2, 6)`` in ``(v_k, u_k, u_{k+1})``.

    ``v``, ``u`` ``(n+1, 2)`` scaled (``V_max``, ``a_max`` units); a row is ``<= 0`` when
    the interval keeps the turn-rate limit (times ``cap``).
    """
    n = v.shape[0] - 1
    fn = _turn_function(n, float(h), limits.v_max, limits.a_max, limits.omega_max, float(cap))
    z = np.hstack([v[:-1], u[:-1], u[1:]]).T  # (6, n)
    rows, jac = fn(z)
    jac = np.asarray(jac).reshape(2, n, 6).transpose(1, 0, 2)
    return np.asarray(rows).T, jac


@dataclass(frozen=True, eq=False)
class OCPSubproblem(CompiledProgramme):
    """The parametrised subproblem of one structure (``n`` intervals, model), built once.

    Attributes
    ----------
    problem : cvxpy.Problem
        DPP.
    variables : dict
        ``d (n+1, 2)`` [km], ``v``, ``u`` ``(n+1, 2)`` scaled, ``s (2 n,)``.
    params : dict of str to cvxpy.Parameter
    """

    n: int
    model: str
    problem: cp.Problem
    variables: dict[str, cp.Variable]
    params: dict[str, cp.Parameter]
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)
    compiled: set[str] = field(default_factory=set, repr=False)
    #: :meth:`direct`'s objects (None: that solver has none), by solver name.
    fast: dict[str, Any] = field(default_factory=dict, repr=False)

    #: The variables a solve returns, in this order.
    SOLUTION: ClassVar[tuple[str, ...]] = ("d", "v", "u", "s")

    @property
    def solution_variables(self) -> tuple[cp.Variable, ...]:
        """``d, v, u, s``: what a solve returns."""
        return tuple(self.variables[k] for k in self.SOLUTION)

    def values(self, **values: Any) -> dict[cp.Parameter, Any]:
        """``{Parameter: value}`` from values by name (``factor`` as ``(n+1, 2, 2)``,
        ``turn_jac`` as ``(n, 2, 6)``, ``turn_offset`` as ``(n, 2)``): what :meth:`set`
        assigns and :meth:`direct`'s object takes as is."""
        p = self.params
        out: dict[cp.Parameter, Any] = {}
        for key, value in values.items():
            if key == "factor":
                if "factor" in p:
                    out[p["factor"]] = np.asarray(value).reshape(self.n + 1, 4).T
            elif key == "turn_jac":
                out[p["turn_jac"]] = np.asarray(value).transpose(1, 2, 0).reshape(12, self.n)
            elif key == "turn_offset":
                out[p["turn_offset"]] = np.asarray(value).T
            else:
                out[p[key]] = value
        return out


def ocp_subproblem(n: int, model: str) -> OCPSubproblem:
    """The cached :class:`OCPSubproblem` of ``n >= 1`` intervals and ``model``."""
    lookup(MODELS, model, "model")
    return _cached(int(n), str(model))


@cached(16, "(n, model) with no network: a few mission lengths, two models")
def _cached(n: int, model: str) -> OCPSubproblem:
    BUILD_COUNT[(n, model)] = BUILD_COUNT.get((n, model), 0) + 1
    m = n + 1
    d = cp.Variable((m, 2), name="d")
    v = cp.Variable((m, 2), name="v")
    u = cp.Variable((m, 2), name="u")
    # s >= 0 as a constraint, not an attribute: CVXPY would swap s for a new variable
    s = cp.Variable((2, n), name="s")
    par = {
        "grad": cp.Parameter((m, 2), name="grad"),
        "center": cp.Parameter((m, 2), name="center"),
        "v_center": cp.Parameter((m, 2), name="v_center"),
        "u_center": cp.Parameter((m, 2), name="u_center"),
        "radius": cp.Parameter(nonneg=True, name="radius"),
        "radius_v": cp.Parameter(nonneg=True, name="radius_v"),
        "radius_u": cp.Parameter(nonneg=True, name="radius_u"),
        "start": cp.Parameter(2, name="start"),
        "destination": cp.Parameter(2, name="destination"),
        "k_pos": cp.Parameter(nonneg=True, name="k_pos"),  # h V / 2 [km per V unit]
        "k_vel": cp.Parameter(nonneg=True, name="k_vel"),  # h a_max / (2 V)
        "cap": cp.Parameter(nonneg=True, name="cap"),
        "lo": cp.Parameter(name="lo"),
        "hi": cp.Parameter(name="hi"),
        "penalty": cp.Parameter(nonneg=True, name="penalty"),
        # rows = offset + sum_c jac_c * z_c, rows 0..5 the '+' row's columns, 6..11 the '-'
        "turn_offset": cp.Parameter((2, n), name="turn_offset"),
        "turn_jac": cp.Parameter((12, n), name="turn_jac"),
    }
    p = par["center"] + d
    z = [v[:-1, 0], v[:-1, 1], u[:-1, 0], u[:-1, 1], u[1:, 0], u[1:, 1]]
    jac = par["turn_jac"]
    cons = [
        p[0] == par["start"],
        p[n] == par["destination"],
        p[1:] - p[:-1] == par["k_pos"] * (v[1:] + v[:-1]),
        v[1:] - v[:-1] == par["k_vel"] * (u[1:] + u[:-1]),
        cp.norm(v, 2, axis=1) <= par["cap"],
        cp.norm(u, 2, axis=1) <= par["cap"],
        p >= par["lo"],
        p <= par["hi"],
        # the flight between the nodes, a quadratic, lies in the hull of its Bernstein
        # points p_k, p_k + h v_k / 2, p_{k+1}: the middle one in the square keeps it there
        p[:-1] + par["k_pos"] * v[:-1] >= par["lo"] + SQUARE_MARGIN_KM,
        p[:-1] + par["k_pos"] * v[:-1] <= par["hi"] - SQUARE_MARGIN_KM,
        # the trust region as two-sided bounds: abs() would add epigraph variables
        d <= par["radius"],
        d >= -par["radius"],
        v - par["v_center"] <= par["radius_v"],
        v - par["v_center"] >= -par["radius_v"],
        u - par["u_center"] <= par["radius_u"],
        u - par["u_center"] >= -par["radius_u"],
    ]
    for r in range(2):
        lin = par["turn_offset"][r] + sum(cp.multiply(jac[6 * r + c], z[c]) for c in range(6))
        cons.append(lin <= s[r])
    cons.append(s >= 0)
    gain = cp.sum(cp.multiply(par["grad"], d)) - par["penalty"] * cp.sum(s)
    if model == "second":
        f = par["factor"] = cp.Parameter((4, m), name="factor")
        u0 = cp.multiply(f[0], d[:, 0]) + cp.multiply(f[2], d[:, 1])
        u1 = cp.multiply(f[1], d[:, 0]) + cp.multiply(f[3], d[:, 1])
        gain = gain - cp.sum_squares(u0) - cp.sum_squares(u1)
    problem = cp.Problem(cp.Maximize(gain), cons)
    return OCPSubproblem(n, model, problem, {"d": d, "v": v, "u": u, "s": s}, par)


def linear_offset(
    rows: NDArray[np.float64], jac: NDArray[np.float64], v: ArrayLike, u: ArrayLike
) -> NDArray[np.float64]:
    """``rows - jac z_bar`` ``(n, 2)``: the constant of the linearised rows in ``z``."""
    va, ua = np.asarray(v, float), np.asarray(u, float)
    zbar = np.hstack([va[:-1], ua[:-1], ua[1:]])  # (n, 6)
    return rows - np.einsum("nrc,nc->nr", jac, zbar)
