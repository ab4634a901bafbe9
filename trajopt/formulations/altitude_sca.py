r"""The convex subproblem of the SCA with the height a decision (docs/altitude.md, *The NLP
and the SCA*), and the smoothed objective it models.

Around the current waypoints :math:`\bar p_i = (\bar x_i, \bar y_i, \bar h_i)` [km] the step
:math:`d_i` of the free waypoints maximises the concave model of the smoothed objective,

.. math::
    \max_d \sum_{i=1}^{N-1} g_i^\top d_i - \lVert L_i^\top d_i \rVert_2^2
    \quad\text{s.t.}\quad
    \lVert (p_{i+1} - p_i)_{xy} \rVert_2 \le V_{max}\delta,\;
    |(p_{i+1} - p_i)_h| \le V_z\delta,\;
    p_i \in \text{square} \times [h_{min}, h_{max}],\;
    \lVert d_i \rVert_\infty \le \Delta,

``g_i`` the gradient of the smoothed per-step objective in ``(x, y, h)`` at :math:`\bar p_i`
and :math:`L_i L_i^\top = -\tfrac12 [\nabla^2\phi]_-` of its 3 x 3 Hessian (``model="second"``;
0 for ``"first"``): the fixed-height subproblem of :mod:`trajopt.formulations.sca` with the
height as a third coordinate, its climb limit two linear rows per step. Every constraint is
kept exactly; one CVXPY problem per ``(N, model)``, DPP, its data parameters.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import cvxpy as cp
import numpy as np
from numpy.typing import NDArray

from trajopt.formulations.altitude_nlp import DIMS, altitude_link, altitude_stage_functions
from trajopt.formulations.sca import SmoothedObjective, mapped_objective
from trajopt.formulations.surrogates import SmoothObjective
from trajopt.model.scenario import Scenario
from trajopt.util.caches import cached

__all__ = ["AltitudeSubproblem", "altitude_smoothed_objective", "altitude_subproblem"]


@cached(16, "per (scenario, objective, N), as the fixed-height SCA's")
def altitude_smoothed_objective(sc: Scenario, smooth: SmoothObjective, n: int) -> SmoothedObjective:
    """The :class:`~trajopt.formulations.sca.SmoothedObjective` of positions ``(x, y, h)``
    [km] (``dims = 3``), on :func:`~trajopt.formulations.altitude_nlp.altitude_stage_functions`."""
    fns = altitude_stage_functions(sc, smooth)
    rates_fn = None
    if fns.n_aux:  # the soft rates, for p5's auxiliary root
        r, beta = ca.SX.sym("r", DIMS), ca.SX.sym("beta")
        rates = altitude_link(sc, r, beta).soft_rates()
        rates_fn = ca.Function("soft_rates_alt", [r, beta], [rates])
    return mapped_objective(fns, n, float(sc.n_ue), rates_fn, DIMS)


@dataclass(frozen=True, eq=False)
class AltitudeSubproblem:
    """The parametrised subproblem of one ``(N, model)``: ``step`` ``d (N-1, 3)`` [km],
    ``params`` by name (``grad``, ``center`` ``(N-1, 3)``, ``factor`` ``(9, N-1)``, rows
    ``L_ij`` at ``3 i + j``, for the second model; ``radius``, ``start``, ``destination``
    (3,), ``max_step``, ``max_climb``, ``lo``, ``hi``, ``h_lo``, ``h_hi``, all km)."""

    n_steps: int
    model: str
    problem: cp.Problem
    step: cp.Variable
    params: dict[str, cp.Parameter]
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def set(self, factor: NDArray[np.float64] | None = None, **values: Any) -> None:
        """Set the parameters: ``values`` by name, ``factor`` ``(N-1, 3, 3)`` (None: 0)."""
        for name, value in values.items():
            self.params[name].value = value
        if "factor" in self.params:
            m = self.n_steps - 1
            f = np.zeros((m, DIMS, DIMS)) if factor is None else factor
            self.params["factor"].value = f.reshape(m, DIMS * DIMS).T


@cached(16, "(N, model): one per mission length and model")
def altitude_subproblem(n: int, model: str) -> AltitudeSubproblem:
    """The cached :class:`AltitudeSubproblem` of ``N >= 2`` steps and ``model``."""
    m = n - 1
    d = cp.Variable((m, DIMS), name="d")
    names = ("radius", "max_step", "max_climb")
    p: dict[str, cp.Parameter] = {k: cp.Parameter(nonneg=True, name=k) for k in names}
    p.update({k: cp.Parameter(name=k) for k in ("lo", "hi", "h_lo", "h_hi")})
    p.update({k: cp.Parameter((m, DIMS), name=k) for k in ("grad", "center")})
    p.update({k: cp.Parameter(DIMS, name=k) for k in ("start", "destination")})
    r = p["center"] + d
    path = cp.vstack([cp.reshape(p["start"], (1, DIMS), order="C"), r,
                      cp.reshape(p["destination"], (1, DIMS), order="C")])  # fmt: skip
    gain = cp.sum(cp.multiply(p["grad"], d))
    if model == "second":
        f = p["factor"] = cp.Parameter((DIMS * DIMS, m), name="factor")
        for j in range(DIMS):  # (L^T d)_j = sum_i L_ij d_i: parameter times variable, DPP
            u = sum(cp.multiply(f[DIMS * i + j], d[:, i]) for i in range(DIMS))
            gain = gain - cp.sum_squares(u)
    rise = path[1:, 2] - path[:-1, 2]
    constraints = [
        cp.norm(path[1:, :2] - path[:-1, :2], 2, axis=1) <= p["max_step"],
        rise <= p["max_climb"],
        rise >= -p["max_climb"],
        r[:, :2] >= p["lo"],
        r[:, :2] <= p["hi"],
        r[:, 2] >= p["h_lo"],
        r[:, 2] <= p["h_hi"],
        d <= p["radius"],
        d >= -p["radius"],
    ]
    return AltitudeSubproblem(n, model, cp.Problem(cp.Maximize(gain), constraints), d, p)
