r"""The convex subproblem of successive convexification for a fleet, in CVXPY
(docs/model.md, *Several UAVs*, *The fleet's SCA*).

About the current waypoints ``\bar r_{i,u}`` the step ``d_{i,u}`` of every UAV's interior
waypoints maximises the linear model ``\sum g_{i,u} \cdot d_{i,u}`` of the smoothed objective
within a trust region (a box of ``radius`` per coordinate), the flight square, every UAV's
speed cones ``|r_{i+1,u} - r_{i,u}| \le v_u \delta`` (exact), and the separation linearised.

**The separation, a conservative convex restriction.** The distance ``|d|`` is convex, so it
lies above every supporting plane: ``|d| \ge n \cdot d`` for any unit ``n`` (Cauchy-Schwarz).
Each step of a pair's relative path is cut into ``M`` sub-intervals; on each, ``n`` is the
direction of the current relative path's point closest to the origin on that sub-interval,
and the rows ``n \cdot d(\tau) \ge d_{sep}`` at the sub-interval's two ends hold it on the
whole sub-interval (``n \cdot d(\tau)`` is linear in ``\tau``), hence ``|d(\tau)| \ge d_{sep}``
there as flown. The closest point ``c`` is the origin's projection onto the sub-interval's
segment, so every point ``p`` of the current segment has ``n \cdot p \ge |c| \ge d_{sep}``:
the current point is feasible, and each accepted step keeps the separation as flown.

The programme is DPP, built once per ``(N, U, M)``: the directions, the offsets
``n \cdot \bar d(\tau)`` and every centre and gradient are parameters.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any

import cvxpy as cp
import numpy as np
from numpy.typing import NDArray

from trajopt.util.caches import cached

__all__ = ["SUB_INTERVALS", "FleetSubproblem", "fleet_subproblem", "separation_planes"]

#: Sub-intervals per step of a pair's relative path, each with its own separating plane.
SUB_INTERVALS = 4


def _interpolation(n: int, m: int) -> NDArray[np.float64]:
    """``(N M + 1, N + 1)``: the points ``tau = j / M`` of every step as weights of the
    ``N + 1`` waypoints."""
    out = np.zeros((n * m + 1, n + 1))
    for k in range(n * m + 1):
        i, j = divmod(k, m)
        if i == n:
            out[k, n] = 1.0
        else:
            out[k, i], out[k, i + 1] = 1.0 - j / m, j / m
    return out


def separation_planes(
    rel: NDArray[np.float64], m: int
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The planes of the module's restriction about a relative path ``rel`` ``(N+1, 2)``:
    per sub-interval ``(N M,)`` the unit direction ``n`` ``(N M, 2)`` of its point closest to
    the origin, and the offsets ``n . rel(tau)`` at its two ends ``(N M,)`` each."""
    pts = _interpolation(rel.shape[0] - 1, m) @ rel  # (N M + 1, 2)
    a, b = pts[:-1], pts[1:]
    e = b - a
    ee = np.einsum("kc,kc->k", e, e)
    with np.errstate(divide="ignore", invalid="ignore"):
        tau = np.where(ee > 0, np.clip(-np.einsum("kc,kc->k", a, e) / ee, 0.0, 1.0), 0.0)
    c = a + tau[:, None] * e
    norm = np.hypot(c[:, 0], c[:, 1])
    n = np.where(norm[:, None] > 0, c / np.where(norm > 0, norm, 1.0)[:, None], [[1.0, 0.0]])
    return n, np.einsum("kc,kc->k", n, a), np.einsum("kc,kc->k", n, b)


@dataclass(frozen=True, eq=False)
class FleetSubproblem:
    """The parametrised subproblem of one structure, built once.

    Attributes
    ----------
    steps : list of cvxpy.Variable
        ``d_u`` ``(N - 1, 2)`` [km] per UAV.
    params : dict of str to cvxpy.Parameter
        ``center_u``, ``grad_u`` ``(N - 1, 2)``, ``start_u``, ``destination_u`` (2,),
        ``max_step_u`` per UAV; ``radius``, ``lo``, ``hi``, ``sep`` [km]; per pair ``(a, b)``
        the directions ``n_a_b`` ``(N M, 2)`` and the offsets ``off0_a_b``, ``off1_a_b``;
        ``factor_i`` ``(2U, 2U)`` per interior step (second model: ``L_i^T``).
    """

    n_steps: int
    n_uav: int
    problem: cp.Problem
    steps: list[cp.Variable]
    params: dict[str, cp.Parameter]
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def set(self, values: dict[str, Any]) -> None:
        """Every parameter's value by name."""
        for name, value in values.items():
            self.params[name].value = value


@cached(16, "per (N, U, model): the fleet SCA's structures in use")
def fleet_subproblem(
    n: int, n_uav: int, model: str = "second", m: int = SUB_INTERVALS
) -> FleetSubproblem:
    """The cached :class:`FleetSubproblem` of ``N`` steps and ``U`` UAVs; ``model``
    ``"first"`` (linear) or ``"second"`` (less ``|L_i^T x_i|^2`` per step, ``x_i`` every
    UAV's step at ``i``, ``L_i`` the parameter ``factor_i`` ``(2U, 2U)``, the factor of the
    NSD part of the Hessian: :func:`~trajopt.formulations.sca.nsd_factor`)."""
    k = n - 1
    p: dict[str, cp.Parameter] = {
        "radius": cp.Parameter(nonneg=True, name="radius"),
        "lo": cp.Parameter(name="lo"),
        "hi": cp.Parameter(name="hi"),
        "sep": cp.Parameter(nonneg=True, name="sep"),
    }
    steps, paths, gain, rows = [], [], 0, []
    for u in range(n_uav):
        for name, shape in (("center", (k, 2)), ("grad", (k, 2)), ("start", (2,)),
                            ("destination", (2,))):  # fmt: skip
            p[f"{name}_{u}"] = cp.Parameter(shape, name=f"{name}_{u}")
        p[f"max_step_{u}"] = cp.Parameter(nonneg=True, name=f"max_step_{u}")
        d = cp.Variable((k, 2), name=f"d_{u}")
        r = p[f"center_{u}"] + d
        path = cp.vstack([cp.reshape(p[f"start_{u}"], (1, 2), order="C"), r,
                          cp.reshape(p[f"destination_{u}"], (1, 2), order="C")])  # fmt: skip
        steps.append(d)
        paths.append(path)
        gain = gain + cp.sum(cp.multiply(p[f"grad_{u}"], d))
        rows += [
            cp.norm(path[1:] - path[:-1], 2, axis=1) <= p[f"max_step_{u}"],
            r >= p["lo"], r <= p["hi"], d <= p["radius"], d >= -p["radius"],
        ]  # fmt: skip
    if model == "second":
        x = cp.hstack(steps)  # (N - 1, 2U): row i every UAV's step, UAV u at 2u : 2u + 2
        for i in range(k):
            lt = p[f"factor_{i}"] = cp.Parameter((2 * n_uav, 2 * n_uav), name=f"factor_{i}")
            gain = gain - cp.sum_squares(lt @ x[i])
    inner = _interpolation(n, m)[:, 1:-1]  # the fixed endpoints move with no step
    for a in range(n_uav):
        for b in range(a + 1, n_uav):
            tag = f"{a}_{b}"
            nrm = p[f"n_{tag}"] = cp.Parameter((n * m, 2), name=f"n_{tag}")
            off0 = p[f"off0_{tag}"] = cp.Parameter(n * m, name=f"off0_{tag}")
            off1 = p[f"off1_{tag}"] = cp.Parameter(n * m, name=f"off1_{tag}")
            moved = inner @ (steps[a] - steps[b])  # (N M + 1, 2): the step of rel(tau)
            rows += [
                off0 + cp.sum(cp.multiply(nrm, moved[:-1]), axis=1) >= p["sep"],
                off1 + cp.sum(cp.multiply(nrm, moved[1:]), axis=1) >= p["sep"],
            ]
    return FleetSubproblem(n, n_uav, cp.Problem(cp.Maximize(gain), rows), steps, p)
