r"""The limit rows (``<= 0``) of one interval, for every vehicle and transcription.

How each limit is kept *between* the nodes (``docs/ocp.md`` has the proofs):

* linear velocity (double integrator, trapezoidal and multiple shooting): ``|v|`` is
  convex, so the nodes bound it; ``a`` is constant; the turn rate ``|v x a| / |v|^2`` has
  a constant numerator, so the row at the interval's smallest speed
  ``min_s |v_k + s h a|^2`` (closed form) bounds it everywhere;
* polynomials of higher degree (Hermite-Simpson's cubic velocity and quadratic
  acceleration, the unicycle's quadratic or cubic ``v`` and quadratic controls): their
  Bernstein control points are bounded (convex hull property);
* the turn rate of the double integrator under Hermite-Simpson: rows at
  :data:`TURN_FRACTIONS`, the flight checked after the solve and the interval's cap
  tightened where it exceeds the limit.

``caps`` ``(3,)`` are the fractions of the speed, acceleration and turn limits imposed on
the interval (tightened by the method where needed).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca

from trajopt.motion.vehicles import TURN_MIN_SPEED, Limits, Vehicle, turn_floor

__all__ = ["TURN_FRACTIONS", "end_rows", "interval_rows", "turn_rows"]

#: Fractions of an interval with turn-rate rows (double integrator, Hermite-Simpson).
TURN_FRACTIONS: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75)


def _speed2(v: Sequence[Any], lim: Limits) -> Any:
    return (v[0] ** 2 + v[1] ** 2) / lim.v_max**2


def turn_rows(q: Any, cross: Any, lim: Limits, cw: Any) -> list[Any]:
    """``+-cross / (omega V^2) - c_w g(q) <= 0`` with ``q = |v / V|^2`` (see
    :func:`trajopt.motion.vehicles.turn_floor`): exact above 1 m/s, looser only below."""
    c = cross / (lim.omega_max * lim.v_max**2)
    floor = turn_floor(q, (TURN_MIN_SPEED / lim.v_max) ** 2, ca.fmax)
    return [c - cw * floor, -c - cw * floor]


def _cross(v: Sequence[Any], a: Sequence[Any]) -> Any:
    return v[0] * a[1] - v[1] * a[0]


def _linear_velocity_rows(
    v0: Sequence[Any], a: Sequence[Any], h: float, lim: Limits, caps: Any
) -> list[Any]:
    """Rows of ``v(s) = v_0 + s h a``: speed at ``s = 0``, ``|a|``, and the turn rate at the
    smallest speed of the interval."""
    a2 = a[0] ** 2 + a[1] ** 2
    s = ca.fmin(ca.fmax(-(v0[0] * a[0] + v0[1] * a[1]) / (h * a2 + 1e-12), 0.0), 1.0)
    vmin = [v0[0] + s * h * a[0], v0[1] + s * h * a[1]]
    return [
        _speed2(v0, lim) - caps[0] ** 2,
        a2 / lim.a_max**2 - caps[1] ** 2,
        *turn_rows(_speed2(vmin, lim), _cross(v0, a), lim, caps[2]),
    ]


def interval_rows(
    veh: Vehicle,
    kind: str,
    h: float,
    lim: Limits,
    caps: Any,
    xk: Sequence[Any],
    uk: Sequence[Any],
    xk1: Sequence[Any] | None = None,
    uk1: Sequence[Any] | None = None,
    um: Sequence[Any] | None = None,
) -> list[Any]:
    """Rows of interval ``k`` (SI components; the state at its end is ``xk1``; for multiple
    shooting ``xk1`` is the integrated end). Node rows are at the interval's start; the
    last node's are :func:`end_rows`."""
    if veh.name == "double-integrator":
        vk = [xk[2], xk[3]]
        if kind == "multiple-shooting":
            return _linear_velocity_rows(vk, uk, h, lim, caps)
        if kind == "trapezoidal":
            abar = [0.5 * (uk[0] + uk1[0]), 0.5 * (uk[1] + uk1[1])]
            rows = _linear_velocity_rows(vk, abar, h, lim, caps)
            return [*rows, (uk[0] ** 2 + uk[1] ** 2) / lim.a_max**2 - caps[1] ** 2]
        from trajopt.motion.ocp_trajectory import hermite, lagrange3

        vk1 = [xk1[2], xk1[3]]
        b1 = [vk[i] + h * uk[i] / 3 for i in range(2)]  # cubic Bernstein of v
        b2 = [vk1[i] - h * uk1[i] / 3 for i in range(2)]
        c1 = [2 * um[i] - 0.5 * (uk[i] + uk1[i]) for i in range(2)]  # quadratic Bernstein of a
        rows = [_speed2(v, lim) - caps[0] ** 2 for v in (vk, b1, b2)]
        rows += [(a[0] ** 2 + a[1] ** 2) / lim.a_max**2 - caps[1] ** 2 for a in (uk, c1)]
        for s in TURN_FRACTIONS:
            h00, h10, h01, h11 = hermite(s)
            l0, lm, l1 = lagrange3(s)
            v = [h00 * vk[i] + h10 * h * uk[i] + h01 * vk1[i] + h11 * h * uk1[i] for i in range(2)]
            a = [l0 * uk[i] + lm * um[i] + l1 * uk1[i] for i in range(2)]
            rows += turn_rows(_speed2(v, lim), _cross(v, a), lim, caps[2])
        return rows
    # Unicycle: the nodes are box bounds; between them the Bernstein points of v and u.
    if kind == "multiple-shooting":
        return []  # v linear, controls constant: the bounds hold throughout
    v, cv = lim.v_max, caps[0]
    if kind == "trapezoidal":
        inner = [xk[2] + h * uk[0] / 2]  # v quadratic (v' linear)
        return [b / v - cv for b in inner] + [-b / v for b in inner]
    inner = [xk[2] + h * uk[0] / 3, xk1[2] - h * uk1[0] / 3]  # v cubic
    rows = [b / v - cv for b in inner] + [-b / v for b in inner]
    for i, (scale, cap) in enumerate(((lim.a_max, caps[1]), (lim.omega_max, caps[2]))):
        c1 = (2 * um[i] - 0.5 * (uk[i] + uk1[i])) / scale
        rows += [c1 - cap, -c1 - cap]
    return rows


def end_rows(veh: Vehicle, kind: str, lim: Limits, caps: Any, xn: Sequence[Any],
             un: Sequence[Any] | None) -> list[Any]:  # fmt: skip
    """Rows of the last node (collocation: the speed and the control norm of the double
    integrator; its turn rate under Hermite-Simpson)."""
    if veh.name != "double-integrator" or kind == "multiple-shooting":
        return []
    vn = [xn[2], xn[3]]
    rows = [
        _speed2(vn, lim) - caps[0] ** 2,
        (un[0] ** 2 + un[1] ** 2) / lim.a_max**2 - caps[1] ** 2,
    ]
    if kind == "hermite-simpson":
        rows += turn_rows(_speed2(vn, lim), _cross(vn, un), lim, caps[2])
    return rows
