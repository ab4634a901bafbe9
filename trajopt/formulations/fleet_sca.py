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

**No-fly zones**, for every UAV: the one-UAV SCA's inner approximation
(:mod:`trajopt.formulations.sca_side`), each point of a UAV's segments on the zone's
half-plane through the incumbent's point, with the margin that keeps the chords between
the points outside.

**An energy budget for each UAV**: the one-UAV SCA's convex upper model of the energy as
flown on each UAV's own segments (:mod:`trajopt.formulations.sca_side`, *Energy*: exact at
the incumbent, above the energy everywhere on the speed discs), ``e_u <= budget_u + cap_u``
with ``cap_u`` the UAV's excess at the incumbent (0 at a feasible one): an inner
approximation, so every step the programme allows keeps each UAV's budget as flown.

**With the height a decision** (``dims = 3``) every UAV's step is ``(dx, dy, dh)``: the speed
cones and the separation planes are on ``(x, y)`` as above, the heights keep their range and
the climb rows ``|h_{i+1,u} - h_{i,u}| \le V_z \delta``, linear, exact as flown on straight
segments.

The programme is DPP, built once per ``(N, U, M)`` and zone structure: the directions, the
offsets ``n \cdot \bar d(\tau)``, the half-planes and every centre and gradient are
parameters.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any

import cvxpy as cp
import numpy as np
from numpy.typing import NDArray

from trajopt.formulations.sca_side import energy_epigraph, points_matrix
from trajopt.util.caches import cached

__all__ = [
    "SUB_INTERVALS",
    "FleetSubproblem",
    "fleet_subproblem",
    "separation_planes",
    "zone_rows",
]

#: Sub-intervals per step of a pair's relative path, each with its own separating plane.
SUB_INTERVALS = 4


def separation_planes(
    rel: NDArray[np.float64], m: int
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The planes of the module's restriction about a relative path ``rel`` ``(N+1, 2)``:
    per sub-interval ``(N M,)`` the unit direction ``n`` ``(N M, 2)`` of its point closest to
    the origin, and the offsets ``n . rel(tau)`` at its two ends ``(N M,)`` each."""
    pts = points_matrix(rel.shape[0] - 1, m) @ rel  # (N M + 1, 2)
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


@cached(16, "per (N, U, model, zones): the fleet SCA's structures in use")
def fleet_subproblem(
    n: int,
    n_uav: int,
    model: str = "second",
    m: int = SUB_INTERVALS,
    zones: tuple[tuple[int, ...], ...] = (),
    budgets: bool = False,
    dims: int = 2,
) -> FleetSubproblem:
    """The cached :class:`FleetSubproblem` of ``N`` steps and ``U`` UAVs; ``model``
    ``"first"`` (linear) or ``"second"`` (less ``|L_i^T x_i|^2`` per step, ``x_i`` every
    UAV's step at ``i``, ``L_i`` the parameter ``factor_i`` ``(2U, 2U)``, the factor of the
    NSD part of the Hessian: :func:`~trajopt.formulations.sca.nsd_factor`). ``zones[z][u]``
    is the points per segment of no-fly zone ``z`` for UAV ``u``: its rows
    ``a . q >= rhs`` at the points ``q = B r_u`` (:func:`zone_rows`). ``budgets``: every
    UAV's energy rows (parameters ``e_ra_u``, ``e_nu_u``, ``e_c0_u``, ``e_budget_u``,
    ``e_cap_u``: the one-UAV SCA's ``e_*`` of that UAV). ``dims = 3``: positions ``(x, y, h)``
    (parameters ``h_lo``, ``h_hi`` [km] and ``climb`` [km per step]; the module's rows)."""
    k = n - 1
    p: dict[str, cp.Parameter] = {
        "radius": cp.Parameter(nonneg=True, name="radius"),
        "lo": cp.Parameter(name="lo"),
        "hi": cp.Parameter(name="hi"),
        "sep": cp.Parameter(nonneg=True, name="sep"),
    }
    steps, paths, gain, rows = [], [], 0, []
    if dims == 3:
        for name in ("h_lo", "h_hi", "climb"):
            p[name] = cp.Parameter(nonneg=True, name=name)
    for u in range(n_uav):
        for name, shape in (("center", (k, dims)), ("grad", (k, dims)), ("start", (dims,)),
                            ("destination", (dims,))):  # fmt: skip
            p[f"{name}_{u}"] = cp.Parameter(shape, name=f"{name}_{u}")
        p[f"max_step_{u}"] = cp.Parameter(nonneg=True, name=f"max_step_{u}")
        d = cp.Variable((k, dims), name=f"d_{u}")
        r = p[f"center_{u}"] + d
        path = cp.vstack([cp.reshape(p[f"start_{u}"], (1, dims), order="C"), r,
                          cp.reshape(p[f"destination_{u}"], (1, dims), order="C")])  # fmt: skip
        flat, r_xy = (path, r) if dims == 2 else (path[:, :2], r[:, :2])
        steps.append(d)
        paths.append(path)
        gain = gain + cp.sum(cp.multiply(p[f"grad_{u}"], d))
        rows += [
            cp.norm(flat[1:] - flat[:-1], 2, axis=1) <= p[f"max_step_{u}"],
            r_xy >= p["lo"], r_xy <= p["hi"], d <= p["radius"], d >= -p["radius"],
        ]  # fmt: skip
        if dims == 3:
            rows += [
                r[:, 2] >= p["h_lo"], r[:, 2] <= p["h_hi"],
                cp.abs(path[1:, 2] - path[:-1, 2]) <= p["climb"],
            ]  # fmt: skip
    if model == "second":
        x = cp.hstack(steps)  # (N - 1, DU): row i every UAV's step, UAV u at Du : Du + D
        w = dims * n_uav
        for i in range(k):
            lt = p[f"factor_{i}"] = cp.Parameter((w, w), name=f"factor_{i}")
            gain = gain - cp.sum_squares(lt @ x[i])
    inner = points_matrix(n, m)[:, 1:-1]  # the fixed endpoints move with no step
    for a in range(n_uav):
        for b in range(a + 1, n_uav):
            tag = f"{a}_{b}"
            nrm = p[f"n_{tag}"] = cp.Parameter((n * m, 2), name=f"n_{tag}")
            off0 = p[f"off0_{tag}"] = cp.Parameter(n * m, name=f"off0_{tag}")
            off1 = p[f"off1_{tag}"] = cp.Parameter(n * m, name=f"off1_{tag}")
            rel = steps[a] - steps[b] if dims == 2 else steps[a][:, :2] - steps[b][:, :2]
            moved = inner @ rel  # (N M + 1, 2): the step of rel(tau)
            rows += [
                off0 + cp.sum(cp.multiply(nrm, moved[:-1]), axis=1) >= p["sep"],
                off1 + cp.sum(cp.multiply(nrm, moved[1:]), axis=1) >= p["sep"],
            ]
    for z, per_uav in enumerate(zones):
        for u, points in enumerate(per_uav):
            rows.append(_zone_row(p, f"{z}_{u}", points_matrix(n, points)[:, 1:-1] @ steps[u]))
    for u in range(n_uav) if budgets else ():
        rows += _budget_rows(p, u, n, steps[u])
    return FleetSubproblem(n, n_uav, cp.Problem(cp.Maximize(gain), rows), steps, p)


def _budget_rows(p: dict[str, cp.Parameter], u: int, n: int, d: cp.Variable) -> list[Any]:
    """UAV ``u``'s energy model ``e >= c0 + |ra (Delta - bar Delta) + nu|^2`` (the one-UAV
    SCA's, normalised) within its budget, ``budget - e >= -cap``."""
    e = cp.Variable(name=f"e_{u}")
    own: dict[str, cp.Parameter] = {}
    energy_rows = energy_epigraph(n, d, e, own)
    p.update({f"{name}_{u}": par for name, par in own.items()})  # named for this UAV
    budget = p[f"e_budget_{u}"] = cp.Parameter(name=f"e_budget_{u}")
    cap = p[f"e_cap_{u}"] = cp.Parameter(nonneg=True, name=f"e_cap_{u}")
    return [*energy_rows, budget - e >= -cap]


def _zone_row(p: dict[str, cp.Parameter], tag: str, moved: Any) -> Any:
    """``off + a . (B d) >= rhs`` at a zone's points (``off = a . q`` at the centre)."""
    k = moved.shape[0]
    a = p[f"za_{tag}"] = cp.Parameter((k, 2), name=f"za_{tag}")
    off = p[f"zoff_{tag}"] = cp.Parameter(k, name=f"zoff_{tag}")
    rhs = p[f"zrhs_{tag}"] = cp.Parameter(k, name=f"zrhs_{tag}")
    return off + cp.sum(cp.multiply(a, moved), axis=1) >= rhs


def zone_rows(
    halfplanes: Any, path_km: NDArray[np.float64], points: int, margin_km: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """A zone's rows for one UAV about its path ``(N+1, 2)`` [km]: the half-planes ``a``
    through each point's nearest boundary direction (the zone's ``halfplanes``, metres),
    ``off = a . q`` and ``rhs = b + margin``, never above ``off`` (a point of the incumbent
    inside its margin may not go deeper, so that the incumbent is feasible: its chords are
    then judged by the exact verdict)."""
    q = points_matrix(path_km.shape[0] - 1, points) @ path_km
    a, b = halfplanes(q * 1000.0)
    off = np.einsum("kc,kc->k", a, q)
    return a, off, np.minimum(np.asarray(b, dtype=float) / 1000.0 + margin_km, off)
