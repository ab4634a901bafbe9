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
  tightened where it exceeds the limit;
* the unicycle's collocation flights (the polynomial positions the method returns, whose
  velocity is not the state's ``v (cos phi, sin phi)``): trapezoidal, exact rows on its
  chord velocity (:func:`_trapezoidal_flight_rows`); Hermite-Simpson, Bernstein rows on its
  speed and rows at :data:`FLIGHT_FRACTIONS` on its tangential acceleration and turn rate,
  then the check (:func:`_hermite_flight_rows`). Its multiple shooting flies the exact
  flight of its controls: the bounds hold on it.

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


def _min_speed(v0: Sequence[Any], a: Sequence[Any], a2: Any, h: float) -> list[Any]:
    """The smallest speed's velocity of ``v(s) = v_0 + s h a`` on ``s in [0, 1]`` (closed
    form, ``a2 = |a|^2``): where the turn rate of a constant ``a`` is largest."""
    s = ca.fmin(ca.fmax(-(v0[0] * a[0] + v0[1] * a[1]) / (h * a2 + 1e-12), 0.0), 1.0)
    return [v0[0] + s * h * a[0], v0[1] + s * h * a[1]]


def _linear_velocity_rows(
    v0: Sequence[Any], a: Sequence[Any], h: float, lim: Limits, caps: Any
) -> list[Any]:
    """Rows of ``v(s) = v_0 + s h a``: speed at ``s = 0``, ``|a|``, and the turn rate at the
    smallest speed of the interval."""
    a2 = a[0] ** 2 + a[1] ** 2
    vmin = _min_speed(v0, a, a2, h)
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
        return []  # v linear, controls constant: the bounds hold throughout (exact flight)
    v, cv = lim.v_max, caps[0]
    if kind == "trapezoidal":
        inner = [xk[2] + h * uk[0] / 2]  # v quadratic (v' linear)
        rows = [b / v - cv for b in inner] + [-b / v for b in inner]
        return rows + _trapezoidal_flight_rows(veh, h, lim, caps, xk, xk1)
    inner = [xk[2] + h * uk[0] / 3, xk1[2] - h * uk1[0] / 3]  # v cubic
    rows = [b / v - cv for b in inner] + [-b / v for b in inner]
    for i, (scale, cap) in enumerate(((lim.a_max, caps[1]), (lim.omega_max, caps[2]))):
        c1 = (2 * um[i] - 0.5 * (uk[i] + uk1[i])) / scale
        rows += [c1 - cap, -c1 - cap]
    return rows + _hermite_flight_rows(veh, h, lim, caps, xk, uk, xk1, uk1, um)


def _dot(a: Sequence[Any], b: Sequence[Any]) -> Any:
    return a[0] * b[0] + a[1] * b[1]


def _trapezoidal_flight_rows(
    veh: Vehicle, h: float, lim: Limits, caps: Any, xk: Sequence[Any], xk1: Sequence[Any]
) -> list[Any]:
    """Rows of the unicycle's trapezoidal flight ``r'(s) = f_k + s d``, ``d = f_{k+1} - f_k``
    (its state's ``v``, ``phi`` are not its velocity's): exact.

    The speed is convex in ``s`` (the node bounds hold it). The tangential acceleration
    ``r'.d / (h |r'|)`` is nondecreasing in ``s`` (its derivative is
    ``(|d|^2 |r'|^2 - (r'.d)^2) / (h |r'|^3) >= 0``), so ``a_t(0) >= -a_max`` and
    ``a_t(1) <= a_max`` bound it (multiplied by the node speeds ``v_k = |f_k|``); the turn
    rate has the constant numerator ``f_k x f_{k+1} / h``: one row at the smallest speed.
    """
    fk, fk1 = veh.velocity(xk, ca.cos, ca.sin), veh.velocity(xk1, ca.cos, ca.sin)
    d = [fk1[0] - fk[0], fk1[1] - fk[1]]
    scale = h * lim.a_max * lim.v_max
    rows = [
        -_dot(fk, d) / scale - caps[1] * xk[2] / lim.v_max,
        _dot(fk1, d) / scale - caps[1] * xk1[2] / lim.v_max,
    ]
    a = [d[0] / h, d[1] / h]
    vmin = _min_speed(fk, a, a[0] ** 2 + a[1] ** 2, h)
    return rows + turn_rows(_speed2(vmin, lim), _cross(fk, a), lim, caps[2])


#: Fractions of an interval with the unicycle's Hermite-Simpson flight rows (tangential
#: acceleration and turn rate; ``r''`` jumps at the nodes, so both ends).
FLIGHT_FRACTIONS: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0)
#: Speed [m/s] below which the tangential rows of :func:`_hermite_flight_rows` use the
#: smooth lower bound ``|r'|^2 / sqrt(|r'|^2 + eps^2)`` of ``|r'|`` (5e-5 relative at 1 m/s).
TANGENTIAL_EPS = 0.01


def _hermite_flight_rows(
    veh: Vehicle, h: float, lim: Limits, caps: Any, xk: Sequence[Any], uk: Sequence[Any],
    xk1: Sequence[Any], uk1: Sequence[Any], um: Sequence[Any],
) -> list[Any]:  # fmt: skip
    """Rows of the unicycle's Hermite-Simpson flight (the cubic Hermite position through
    ``p_k, f_k, p_{k+1}, f_{k+1}``; its velocity is the quadratic through ``f_k, f_m,
    f_{k+1}``, not its state's ``v (cos phi, sin phi)``).

    Speed: ``|r'|^2`` is a quartic; its Bernstein coefficients on each half interval
    (de Casteljau at ``s = 1/2``) bound it, the end ones being ``v_k^2, v_m^2, v_{k+1}^2``
    (bounded by the state's rows). Tangential acceleration and turn rate (rational):
    rows at :data:`FLIGHT_FRACTIONS`, then the method's check and tightening.
    """
    from trajopt.motion.ocp_trajectory import interval_flown

    def flown(s: float) -> tuple[list[Any], list[Any]]:
        out = interval_flown(veh, "hermite-simpson", s, h, xk, uk, xk1, uk1, um, ca.cos, ca.sin)
        return out[3], out[4]

    f0, fm, f1 = flown(0.0)[0], flown(0.5)[0], flown(1.0)[0]
    b1 = [2 * fm[i] - 0.5 * (f0[i] + f1[i]) for i in range(2)]  # quadratic Bernstein of r'
    v2, c0 = lim.v_max**2, caps[0] ** 2
    rows = []
    for p0, p1, p2 in ((f0, [(f0[i] + b1[i]) / 2 for i in range(2)], fm),
                       (fm, [(b1[i] + f1[i]) / 2 for i in range(2)], f1)):  # fmt: skip
        inner = [_dot(p0, p1), (2 * _dot(p0, p2) + 4 * _dot(p1, p1)) / 6, _dot(p1, p2)]
        rows += [c / v2 - c0 for c in inner]
    eps2 = (TANGENTIAL_EPS / lim.v_max) ** 2
    for s in FLIGHT_FRACTIONS:
        dp, ddp = flown(s)
        q = _speed2(dp, lim)
        speed_lo = q / ca.sqrt(q + eps2)  # <= |r'| / V_max, smooth at rest
        tang = _dot(dp, ddp) / (lim.a_max * lim.v_max)
        rows += [tang - caps[1] * speed_lo, -tang - caps[1] * speed_lo]
        rows += turn_rows(q, _cross(dp, ddp), lim, caps[2])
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
