r"""The pf surrogate's value, gradient and 2x2 Hessian written out from its structure.

Cheaper than CasADi's forward-over-reverse Hessian of the value: the log-affine link
(:func:`pf_structured`), radial soft laws (:func:`pf_radial`) and, through the links' log
powers, the other physics options (:func:`two_level`). ``tests/test_nlp.py`` checks each
against CasADi's AD of the value and finite differences; ``docs/surrogates.md`` derives
them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import casadi as ca
import numpy as np

from trajopt.formulations.soft_links import (
    N_FLOOR,
    direct_link,
    geometry,
    is_log_affine,
    relay_link,
)
from trajopt.formulations.soft_network import (
    LN2,
    LN10,
    Net,
    constant_net,
    network_values,
    symbolic_net,
)
from trajopt.model.links import BACKHAUL_LINKS, UAV_LINKS
from trajopt.model.scenario import Scenario
from trajopt.util.caches import cached

__all__ = [
    "CASADI_OPS",
    "NUMPY_CHUNK_ELEMENTS",
    "NUMPY_OPS",
    "TWO_LEVEL",
    "Ops",
    "has_structured",
    "numpy_net",
    "pf_any_structured",
    "pf_numpy_stage",
    "pf_radial",
    "pf_structured",
    "two_level",
    "two_level_pays",
]

#: Differentiate through the links' log powers (:func:`two_level`) where that pays
#: (:func:`two_level_pays`) and pf has no written-out derivatives; else CasADi's
#: Hessian of the value.
TWO_LEVEL = True


class Ops:
    """The few operations of :func:`pf_structured` that differ between CasADi SX (one
    position, ``(K, 1)`` columns) and NumPy (``n`` positions at once, ``(K, n)`` arrays:
    a sum over UEs is a sum over axis 0), so that one formula serves both."""

    def __init__(self, lib: Any, axis_sum: Any, dot: Any, stack: Any, block2: Any) -> None:
        self.log, self.exp, self.log1p, self.tanh = lib.log, lib.exp, lib.log1p, lib.tanh
        self.sum1, self.dot, self.stack, self.block2 = axis_sum, dot, stack, block2


#: CasADi SX: the symbolic stage functions.
CASADI_OPS = Ops(
    ca,
    ca.sum1,
    ca.dot,
    lambda parts: ca.vertcat(*parts),
    lambda a, b, c: ca.blockcat([[a, b], [b, c]]),
)
#: NumPy over ``n`` positions: values ``(n,)``, gradients ``(2, n)``, Hessians ``(2, 2, n)``.
NUMPY_OPS = Ops(
    np,
    lambda a: np.sum(a, axis=0),
    lambda a, b: np.einsum("kn,kn->n", a, b),
    np.stack,
    lambda a, b, c: np.array([[a, b], [b, c]]),
)


def _cell_psi(n_sum: Any, ops: Ops = CASADI_OPS) -> tuple[Any, Any, Any]:
    """``(Psi(n), Psi'(n), Psi''(n))`` with ``Psi(n) = n log10 n`` of a cell of soft size
    ``n_sum``, floored at :data:`N_FLOOR` where it is differentiated."""
    n = n_sum + N_FLOOR
    ln_n = ops.log(n)
    psi = (n - N_FLOOR) * ln_n / LN10
    dpsi = (ln_n + (n - N_FLOOR) / n) / LN10
    ddpsi = (1.0 + N_FLOOR / n) / (n * LN10)  # never inf, even at n = floor
    return psi, dpsi, ddpsi


def _minus_rank_one(h: tuple[Any, Any, Any], c: Any, gx: Any, gy: Any) -> tuple[Any, Any, Any]:
    """``(hxx, hxy, hyy)`` of ``H - c g g^T``: a cell's rank-one Hessian term."""
    hxx, hxy, hyy = h
    return hxx - c * gx * gx, hxy - c * gx * gy, hyy - c * gy * gy


def _cell_terms(
    sc: Scenario, net: Net, w: Any, d_w: Any, jx: Any, jy: Any, phi: Any, ops: Ops = CASADI_OPS
) -> tuple[Any, tuple[Any, Any, Any], Any]:
    """The pf surrogate's cell terms, shared by both structured Hessians: its value
    ``sum_k phi_k - K log10 ln2 - sum_j n_j log10 n_j``, the rank-one Hessian terms of the
    cells ``-Psi''(n_j) G_j G_j^T`` (``G_j = sum_k dn_j/dl_k J_k``) and
    ``Psi'_uav - Psi'_{m(k)}`` per UE (the cells: the UAV's, then every MBS that is some
    UE's strongest)."""
    if net.symbolic:
        return _cell_terms_symbolic(sc, net, w, d_w, jx, jy, phi)
    k_ue = sc.n_ue
    # the UAV's cell holds every UE: in NumPy a slice, since an index list of K integers,
    # converted at every call, made a call over one position O(K^2) at 10,000 UEs
    every: Any = list(range(k_ue)) if ops is CASADI_OPS else slice(None)
    cells = [(every, w, 1.0)]
    for m in range(sc.n_mbs):
        members = net.members(m)
        if len(members):
            cells.append((members, 1.0 - w[members], -1.0))
    value = ops.sum1(phi) - k_ue * math.log(LN2) / LN10
    dpsi_of_ue: list[Any] = [None] * k_ue if ops is CASADI_OPS else []
    # NumPy: each UE's cell by index, one gather of the cells' rows (the same numbers as
    # stacking K rows, without K Python objects: 0.7 million of them an IPOPT iteration at
    # 3,000 UEs)
    owner, dpsi_cells = np.zeros(k_ue, dtype=np.intp), []
    hxx = hxy = hyy = 0
    for idx, (members, n_terms, sign) in enumerate(cells):
        psi, dpsi, ddpsi = _cell_psi(ops.sum1(n_terms), ops)
        value = value - psi
        if idx == 0:
            dpsi_u = dpsi
        elif ops is CASADI_OPS:
            for k in members:
                dpsi_of_ue[k] = dpsi
        else:
            owner[members] = len(dpsi_cells)
            dpsi_cells.append(dpsi)
        gx = ops.dot(d_w[members], jx[members]) * sign
        gy = ops.dot(d_w[members], jy[members]) * sign
        hxx, hxy, hyy = _minus_rank_one((hxx, hxy, hyy), ddpsi, gx, gy)
    of_ue = ops.stack(dpsi_of_ue) if ops is CASADI_OPS else np.stack(dpsi_cells)[owner]
    dpsi_diff = dpsi_u - of_ue  # Psi'_uav - Psi'_{m(k)}
    return value, (hxx, hxy, hyy), dpsi_diff


def _cell_terms_symbolic(
    sc: Scenario, net: Net, w: Any, d_w: Any, jx: Any, jy: Any, phi: Any
) -> tuple[Any, tuple[Any, Any, Any], Any]:
    """:func:`_cell_terms` with the cells as one-hot data: the same terms in the same
    order, an empty cell adding exact zeros."""
    k_ue = sc.n_ue
    every = list(range(k_ue))
    cells = [(None, w, 1.0)] + [(net.cell(m), 1.0 - w, -1.0) for m in range(sc.n_mbs)]
    gx_terms, gy_terms = d_w * jx, d_w * jy
    value = ca.sum1(phi) - k_ue * math.log(LN2) / LN10
    dpsi_cells: list[Any] = []
    hxx = hxy = hyy = 0
    for idx, (onehot, n_terms, sign) in enumerate(cells):
        psi, dpsi, ddpsi = _cell_psi(
            ca.sum1(n_terms) if onehot is None else ca.dot(onehot, n_terms)
        )
        value = value - psi
        if idx == 0:
            dpsi_u = dpsi
            gx = ca.dot(d_w[every], jx[every]) * sign
            gy = ca.dot(d_w[every], jy[every]) * sign
        else:
            dpsi_cells.append(dpsi)
            gx = ca.dot(onehot, gx_terms) * sign
            gy = ca.dot(onehot, gy_terms) * sign
        hxx, hxy, hyy = _minus_rank_one((hxx, hxy, hyy), ddpsi, gx, gy)
    dpsi_diff = dpsi_u - net.of_ue(dpsi_cells)  # Psi'_uav - Psi'_{m(k)}
    return value, (hxx, hxy, hyy), dpsi_diff


class UETerms(NamedTuple):
    """The per-(position, UE) pieces of pf~ that depend on ``r`` through ``l = ln d^2``
    (:func:`ue_terms`): the soft association ``w`` and its first two derivatives in
    ``l``, the UE's term ``phi`` and its derivatives, ``J = grad l`` [1/km] and
    ``2e6 / d^2``."""

    w: Any
    d_w: Any
    dd_w: Any
    phi: Any
    d_phi: Any
    dd_phi: Any
    jx: Any
    jy: Any
    inv_d2: Any


def ue_terms(net: Any, r_km: Any, beta: Any, c1: float, ops: Ops = CASADI_OPS) -> UETerms:
    """The univariate pieces of pf~ of every (position, UE) pair, elementwise: ``net``'s
    columns broadcast against ``r_km`` (:func:`pf_structured`'s ``(K, 1)`` against
    ``(2, n)``, or flat pairs against ``(2, P)``); ``c1`` the link's slope [dB per ln d^2]."""
    # The position: l_k = ln d_k^2.
    r2 = 1e6 * (r_km[0] ** 2 + r_km[1] ** 2)
    d2 = r2 + (net["const"] - net["cx"] * r_km[0] - net["cy"] * r_km[1])
    ell = ops.log(d2)
    # Univariate pieces and their first two derivatives in l, by hand (' = d/dl):
    # SIR_uav = s = exp(b - gam l), s' = -gam s; rho_u = ln(1 + s), rho_u' = -gam p,
    # rho_u'' = gam^2 p (1 - p) with p = s / (1 + s). SIR_mbs = 1 / D, D = o + e, e = q s;
    # rho_m = ln(1 + 1/D), rho_m' = gam h with h = e / (D (D + 1)), rho_m'' =
    # -gam^2 h (1 - (2D + 1) h). L = ln rho: L' = rho'/rho, L'' = rho''/rho - L'^2.
    # w = (1 + t) / 2, t = tanh(beta (a - c1 l) / 2): w' = -beta c1 (1 - t^2) / 4,
    # w'' = -(beta c1)^2 t (1 - t^2) / 4.
    g = LN10 / 10.0
    gam = g * c1
    a_k = net["a_aff"]
    s_u = ops.exp(net["b_aff"] - gam * ell)
    p_u = s_u / (1.0 + s_u)
    rho_u = ops.log1p(s_u)
    lu = ops.log(rho_u)
    lu1 = -gam * p_u / rho_u
    lu2 = (gam * gam) * p_u * (1.0 - p_u) / rho_u - lu1 * lu1
    e = s_u * net["q"]
    dd = net["o"] + e
    rho_m = ops.log1p(1.0 / dd)
    lm = ops.log(rho_m)
    h = e / (dd * (dd + 1.0))
    lm1 = gam * h / rho_m
    lm2 = -(gam * gam) * h * (1.0 - (2.0 * dd + 1.0) * h) / rho_m - lm1 * lm1
    t = ops.tanh((0.5 * beta) * (a_k - c1 * ell))
    w = 0.5 + 0.5 * t
    bc = beta * c1
    sech2 = 0.25 * (1.0 - t * t)
    d_w = -bc * sech2
    dd_w = -(bc * bc) * t * sech2
    diff, diff1 = lu - lm, lu1 - lm1
    phi = (lm + w * diff) / LN10
    d_phi = (lm1 + d_w * diff + w * diff1) / LN10
    dd_phi = (lm2 + dd_w * diff + 2.0 * d_w * diff1 + w * (lu2 - lm2)) / LN10
    inv_d2 = 2e6 / d2
    jx = inv_d2 * (r_km[0] - net["ue_km_x"])
    jy = inv_d2 * (r_km[1] - net["ue_km_y"])
    return UETerms(w, d_w, dd_w, phi, d_phi, dd_phi, jx, jy, inv_d2)


def pf_structured(
    sc: Scenario, r_km: Any, beta: Any, net: Net | None = None, ops: Ops = CASADI_OPS
) -> tuple[Any, Any, Any]:
    r"""``(pf~, gradient, Hessian)`` at one position, from the structure of pf~.

    pf~ depends on ``r`` only through ``l_k = ln d_k^2`` and is
    ``sum_k phi_k(l_k) - sum_j Psi(n_j)`` with ``Psi(n) = n log10 n`` and the cell sizes
    ``n_j`` sums of univariate ``w_k(l_k)``. Hence, with ``J_k = grad l_k = 2e6 (r - u_k) / d_k^2``
    (km units) and ``grad^2 l_k = (2e6 / d_k^2) I - J_k J_k^T``,

    .. math::
        \nabla C = \sum_k \Phi_k J_k, \qquad
        \nabla^2 C = \sum_k \Big[\frac{2\cdot 10^6\,\Phi_k}{d_k^2} I
            + (D_k - \Phi_k) J_k J_k^T\Big] - \sum_j \Psi''(n_j) G_j G_j^T,

    ``Phi_k = dC/dl_k``, ``D_k`` the diagonal of ``d^2 C / dl^2`` and ``G_j = sum_k
    (dn_j/dl_k) J_k``: a diagonal plus one rank-one term per cell, with the univariate
    derivatives written out, instead of CasADi's forward-over-reverse sweep (less than
    half the instructions). ``tests/test_nlp.py`` checks it against CasADi's AD of the
    value and against finite differences. ``net``: the network (default ``sc``'s own);
    ``ops``: :data:`CASADI_OPS` (SX, one position) or :data:`NUMPY_OPS` (``r_km`` ``(2, n)``
    and a :func:`numpy_net`: ``n`` positions at once, :func:`pf_numpy_stage`).
    """
    if net is None:
        net = constant_net(sc)
    _, c1 = UAV_LINKS[sc.uav_link].log_affine(sc)
    u = ue_terms(net, r_km, beta, c1, ops)
    w, d_w, dd_w, phi, d_phi, dd_phi = u.w, u.d_w, u.dd_w, u.phi, u.d_phi, u.dd_phi
    jx, jy, inv_d2 = u.jx, u.jy, u.inv_d2
    value, (hxx, hxy, hyy), dpsi_diff = _cell_terms(sc, net, w, d_w, jx, jy, phi, ops)
    big_phi = d_phi - dpsi_diff * d_w
    big_d = dd_phi - dpsi_diff * dd_w
    coef = big_d - big_phi
    iso = ops.dot(big_phi, inv_d2)
    hxx = hxx + iso + ops.dot(coef, jx * jx)
    hxy = hxy + ops.dot(coef, jx * jy)
    hyy = hyy + iso + ops.dot(coef, jy * jy)
    grad = ops.stack([ops.dot(big_phi, jx), ops.dot(big_phi, jy)])
    hess = ops.block2(hxx, hxy, hyy)
    return value, grad, hess


#: Positions x UEs per NumPy evaluation of pf: larger arrays fall out of the cache (on
#: the paper network, 8.4 us a point at 121 points, 13.3 us at 241 in one piece, 8.6 us
#: in two), so the points are taken in chunks of about this many entries.
NUMPY_CHUNK_ELEMENTS = 16_384


def numpy_net(sc: Scenario) -> Net:
    """``sc``'s network as NumPy columns ``(K, 1)``, broadcast against ``n`` positions."""
    vals, best = network_values(sc)
    cols = {name: np.asarray(v, dtype=float).reshape(-1, 1) for name, v in vals.items()}
    # index arrays, not lists: each cell's gathers read them without converting K integers
    return Net(cols, members=[np.flatnonzero(best == m) for m in range(sc.n_mbs)])


def pf_numpy_stage(sc: Scenario) -> Callable[..., tuple[Any, Any, Any]] | None:
    """pf's stage Hessian on ``sc`` in NumPy, ``n`` positions at once, if its link is
    log-affine (else None): ``(r (2, n) [km], t, beta, tau, theta, a) -> (C~ (n,),
    gradient (2, n), Hessian (2, 2, n))``, :func:`pf_structured` itself on NumPy arrays
    (about 3x faster than CasADi's virtual machine on the paper network, no compiler)."""
    if not is_log_affine(sc):
        return None
    net = numpy_net(sc)
    per_chunk = max(1, NUMPY_CHUNK_ELEMENTS // sc.n_ue)

    def stage(r: Any, t: Any, beta: Any, tau: Any, theta: Any, a: Any) -> tuple[Any, Any, Any]:
        r = np.asarray(r, dtype=float)
        n = r.shape[1]
        chunks = -(-n // per_chunk)
        if chunks <= 1:
            return pf_structured(sc, r, float(beta), net, NUMPY_OPS)
        size = -(-n // chunks)
        parts = [
            pf_structured(sc, r[:, i : i + size], float(beta), net, NUMPY_OPS)
            for i in range(0, n, size)
        ]
        return tuple(np.concatenate([p[j] for p in parts], axis=-1) for j in range(3))

    return stage


def _is_radial(sc: Scenario) -> bool:
    """Whether ``ln S_uav`` depends on the horizontal distance alone, by a soft law
    (what :func:`pf_radial` assumes: omni antenna, no backhaul, not log-affine)."""
    model = UAV_LINKS[sc.uav_link]
    return (
        model.log_affine is None
        and model.soft_ln_gain is not None
        and sc.antenna == "omni"
        and not sc.backhaul
    )


@cached(64, "per (scenario, K), as stage_functions, whose builds call it")
def _radial_law(sc: Scenario, k_ue: int) -> ca.Function:
    """``(v (K,) [m^2], beta) -> (lam, lam', lam'')``: the link's soft ``ln g`` of squared
    horizontal distances ``v`` and its first two derivatives in ``v``, elementwise.

    Each ``lam_k`` depends on ``v_k`` only, so one forward sweep with unit seeds gives
    every ``lam'_k`` (and a second every ``lam''_k``): CasADi differentiates the law of
    one distance, never the whole objective twice over two directions.
    """
    model = UAV_LINKS[sc.uav_link]
    assert model.soft_ln_gain is not None
    v = ca.SX.sym("v", k_ue)
    beta = ca.SX.sym("beta")
    dz = float(sc.h_ue - sc.h_uav)
    lam = model.soft_ln_gain(sc, v, ca.log(v + dz * dz), beta, ca)
    ones = ca.DM.ones(k_ue)
    lam1 = ca.jtimes(lam, v, ones)
    lam2 = ca.jtimes(lam1, v, ones)
    return ca.Function("radial_law", [v, beta], [lam, lam1, lam2])


def pf_radial(sc: Scenario, r_km: Any, beta: Any, net: Net | None = None) -> tuple[Any, Any, Any]:
    r"""``(pf~, gradient, Hessian)`` at one position for a soft link of the horizontal
    distance (MPLM's soft LoS mixture...), as :func:`pf_structured` does for a
    log-affine one.

    pf~ depends on ``r`` only through the UAV powers ``s_k = ln S_uav,k = P + lam(v_k)``,
    ``v_k = |r - u_k|^2`` [m^2]: with ``a_k = r - u_k`` [km], ``mu_k = 2 10^6 lam'_k``,
    ``omega_k = 4 10^{12} lam''_k`` (so ``grad s_k = mu_k a_k``, ``grad^2 s_k = mu_k I +
    omega_k a_k a_k^T``),

    .. math::
        \nabla C = \sum_k \Phi_k \mu_k a_k, \qquad
        \nabla^2 C = \sum_k \Big[\Phi_k \mu_k I + (\Phi_k \omega_k + D_k \mu_k^2)
            a_k a_k^T\Big] - \sum_j \Psi''(n_j) G_j G_j^T,

    ``Phi_k = dC/ds_k``, ``D_k`` the diagonal of ``d^2 C / ds^2`` (written out, as in
    :func:`pf_structured`, with derivatives in ``s`` instead of ``ln d^2``) and ``G_j =
    sum_k (dn_j/ds_k) mu_k a_k``. ``lam'`` and ``lam''`` come from CasADi's AD of the law
    alone (:func:`_radial_law`): about half the instructions of AD of the whole value.
    ``tests/test_nlp_physics.py`` checks it against finite differences of the NumPy
    surrogate. ``net``: the network (default ``sc``'s own).
    """
    if net is None:
        net = constant_net(sc)
    k_ue = sc.n_ue
    geo = geometry(sc, r_km, net)
    lam, lam1, lam2 = _radial_law(sc, k_ue)(geo.h2, beta)
    g = LN10 / 10.0
    s = g * sc.p_uav_dbm + lam  # ln S_uav [ln mW]
    # Univariate pieces and their first two derivatives in s (' = d/ds), by hand:
    # SIR_uav = e^(s - ln S_all): rho_u = ln(1 + SIR), rho_u' = p, rho_u'' = p (1 - p) with
    # p = SIR / (1 + SIR); SIR_mbs = 1/D, D = o + e, e = q SIR_uav: rho_m = ln(1 + 1/D),
    # rho_m' = -h with h = e / (D (D + 1)), rho_m'' = -h (1 - (2D + 1) h); L = ln rho:
    # L' = rho'/rho, L'' = rho''/rho - L'^2; w = (1 + t) / 2, t = tanh(beta Delta / 2),
    # Delta = s / g - 10 log10 S_best: w' = b (1 - t^2) / 4, w'' = -b^2 t (1 - t^2) / 4,
    # b = beta / g.
    s_u = ca.exp(s - net["ln_all"])
    p_u = s_u / (1.0 + s_u)
    rho_u = ca.log1p(s_u)
    lu = ca.log(rho_u)
    lu1 = p_u / rho_u
    lu2 = p_u * (1.0 - p_u) / rho_u - lu1 * lu1
    e = s_u * net["q"]
    dd = net["o"] + e
    rho_m = ca.log1p(1.0 / dd)
    lm = ca.log(rho_m)
    h = e / (dd * (dd + 1.0))
    lm1 = -h / rho_m
    lm2 = -h * (1.0 - (2.0 * dd + 1.0) * h) / rho_m - lm1 * lm1
    t = ca.tanh((0.5 * beta) * (s / g - net["db_best"]))
    w = 0.5 + 0.5 * t
    b = beta / g
    sech2 = 0.25 * (1.0 - t * t)
    d_w = b * sech2
    dd_w = -(b * b) * t * sech2
    diff, diff1 = lu - lm, lu1 - lm1
    phi = (lm + w * diff) / LN10
    d_phi = (lm1 + d_w * diff + w * diff1) / LN10
    dd_phi = (lm2 + dd_w * diff + 2.0 * d_w * diff1 + w * (lu2 - lm2)) / LN10
    ax = r_km[0] - net["ue_km_x"]
    ay = r_km[1] - net["ue_km_y"]
    mu = 2e6 * lam1
    omega = 4e12 * lam2
    jx, jy = mu * ax, mu * ay  # grad s_k
    value, (hxx, hxy, hyy), dpsi_diff = _cell_terms(sc, net, w, d_w, jx, jy, phi)
    big_phi = d_phi - dpsi_diff * d_w
    big_d = dd_phi - dpsi_diff * dd_w
    curv = big_phi * omega  # Phi_k omega_k, the curvature of s_k itself
    iso = ca.dot(big_phi, mu)
    hxx = hxx + iso + ca.dot(big_d, jx * jx) + ca.dot(curv, ax * ax)
    hxy = hxy + ca.dot(big_d, jx * jy) + ca.dot(curv, ax * ay)
    hyy = hyy + iso + ca.dot(big_d, jy * jy) + ca.dot(curv, ay * ay)
    grad = ca.vertcat(ca.dot(big_phi, jx), ca.dot(big_phi, jy))
    hess = ca.blockcat([[hxx, hxy], [hxy, hyy]])
    return value, grad, hess


def pf_any_structured(
    sc: Scenario, r_km: Any, beta: Any, net: Net | None = None
) -> tuple[Any, Any, Any]:
    """:func:`pf_structured` on a log-affine link, else :func:`pf_radial`."""
    return (pf_structured if is_log_affine(sc) else pf_radial)(sc, r_km, beta, net)


def has_structured(sc: Scenario) -> bool:
    """Whether pf has written-out derivatives on ``sc`` (log-affine or radial link)."""
    return is_log_affine(sc) or _is_radial(sc)


def _links_radial(sc: Scenario) -> bool:
    """Whether every link's log power depends on its own horizontal distance alone: an
    omni antenna and a log-affine or soft UAV link (the backhaul's is log-affine)."""
    model = UAV_LINKS[sc.uav_link]
    return sc.antenna == "omni" and (model.log_affine is not None or model.soft_ln_gain is not None)


def two_level_pays(sc: Scenario) -> bool:
    """Whether :func:`two_level` takes fewer instructions than CasADi's Hessian of the
    value: radial links with a soft UAV law (MPLM: about 20% fewer, measured on the paper's
    networks); on a log-affine law the links are cheap and the two are within 1%."""
    return _links_radial(sc) and UAV_LINKS[sc.uav_link].log_affine is None


def _uav_law(sc: Scenario, v: Any, beta: Any) -> tuple[Any, Any, Any]:
    """``ln S_uav,k`` of squared horizontal distances ``v`` [m^2] and its first two
    derivatives in ``v`` (an omni antenna)."""
    g = LN10 / 10.0
    model = UAV_LINKS[sc.uav_link]
    if model.log_affine is not None:
        c0, c1 = model.log_affine(sc)
        dz = float(sc.h_ue - sc.h_uav)
        inv = 1.0 / (v + dz * dz)
        gc1 = g * c1
        lam = -g * c0 - gc1 * ca.log(v + dz * dz)
        return g * sc.p_uav_dbm + lam, -gc1 * inv, gc1 * inv * inv
    lam, lam1, lam2 = _radial_law(sc, sc.n_ue)(v, beta)
    return g * sc.p_uav_dbm + lam, lam1, lam2


def _backhaul_law(sc: Scenario, r_km: Any, net: Net) -> tuple[Any, Any, Any, Any]:
    """``ln S_m,uav`` (:func:`backhaul_log_power`, omni), its first two derivatives in the
    squared horizontal distance ``v_m`` [m^2], and ``r - mbs_m`` [km] ``(M, 2)``."""
    _, c1 = BACKHAUL_LINKS[sc.backhaul_model].log_affine(sc)
    dx = 1000.0 * r_km[0] - net["mbs_x"]
    dy = 1000.0 * r_km[1] - net["mbs_y"]
    dz = float(sc.h_uav - sc.h_mbs)
    d2 = dx * dx + dy * dy + dz * dz
    g = LN10 / 10.0
    gc1 = g * c1
    value = net["bh0"] - gc1 * ca.log(d2)
    inv = 1.0 / d2
    return value, -gc1 * inv, gc1 * inv * inv, ca.horzcat(dx, dy) / 1000.0


def two_level(
    sc: Scenario,
    sur: Any,
    r: Any,
    t: Any,
    beta: Any,
    tau: Any,
    theta: Any,
    a: Any,
    net: Net | None = None,
) -> tuple[Any, Any, Any]:
    r"""``(C~, gradient, Hessian)`` in ``z = (r, t)`` through the links' log powers.

    ``C~ = F(y(r), t)`` with ``y`` the UAV -> UE powers ``s_k`` (and, with the backhaul,
    the MBS -> UAV powers ``b_m``), each a function of its own squared horizontal
    distance ``v_i``: ``grad y_i = mu_i a_i``, ``grad^2 y_i = mu_i I + omega_i a_i a_i^T``
    (``a_i`` the offset [km], ``mu_i = 2 10^6 y_i'``, ``omega_i = 4 10^{12} y_i''``). With
    ``J = dy/dz``,

    .. math::
        \nabla C = J^T \nabla F, \qquad
        \nabla^2 C = J^T (\nabla^2 F\, J) + \sum_i \partial_i F\, \nabla^2 y_i,

    ``nabla^2 F J`` by CasADi's forward-over-reverse of ``F`` alone in ``d`` directions,
    the links' derivatives by :func:`_uav_law` and :func:`_backhaul_law`: the links are
    never differentiated through the association, cells and relay twice over. ``net``:
    the network (default ``sc``'s own; symbolic, it is one more input of the inner
    function).
    """
    if net is None:
        net = constant_net(sc)
    k_ue = sc.n_ue
    n_aux = int(t.numel())
    ys = ca.SX.sym("s", k_ue)
    # a symbolic network is an input of the inner function too (a constant one is in it)
    inner, inner_data = symbolic_net(sc) if net.symbolic else (net, ca.SX(0, 1))
    if sc.backhaul:
        yb = ca.SX.sym("b", sc.n_mbs)
        link = relay_link(sc, None, beta, ln_s=ys, ln_bh=yb, net=inner)
    else:
        yb = ca.SX(0, 1)
        link = direct_link(sc, None, beta, ln_s=ys, net=inner)
    tt = ca.SX.sym("tt", n_aux)
    f_y = sur.build(link, tt, tau, sc, theta, a)
    y = ca.vertcat(ys, yb, tt)
    d = 2 + n_aux
    jac = ca.SX.sym("J", int(y.numel()), d)
    grad_f = ca.gradient(f_y, y)
    outer = ca.Function(
        "two_level",
        [y, jac, beta, tau, theta, a, inner_data],
        [f_y, grad_f, ca.jtimes(grad_f, y, jac)],
    )
    # the links at r: values, derivatives in v, offsets
    geo = geometry(sc, r, net)
    s_val, s1, s2 = _uav_law(sc, geo.h2, beta)
    offs = [ca.horzcat(-geo.dx, -geo.dy) / 1000.0]  # r - u_k [km]
    vals, d1, d2 = [s_val], [s1], [s2]
    if sc.backhaul:
        b_val, b1, b2, b_off = _backhaul_law(sc, r, net)
        vals.append(b_val)
        d1.append(b1)
        d2.append(b2)
        offs.append(b_off)
    off = ca.vertcat(*offs)  # (n_links, 2)
    mu = 2e6 * ca.vertcat(*d1)
    omega = 4e12 * ca.vertcat(*d2)
    n_links = int(mu.numel())
    j_links = ca.horzcat(mu * off[:, 0], mu * off[:, 1], ca.SX(n_links, n_aux))
    j_aux = ca.horzcat(ca.SX(n_aux, 2), ca.SX.eye(n_aux))
    jac_v = ca.vertcat(j_links, j_aux)
    outer_data = net.data if net.symbolic else ca.SX(0, 1)
    value, g_y, hj = outer(ca.vertcat(*vals, t), jac_v, beta, tau, theta, a, outer_data)
    grad = ca.mtimes(jac_v.T, g_y)
    hess = ca.mtimes(jac_v.T, hj)
    # the links' own curvature, weighted by dF/dy_i (the r block only)
    g_links = g_y[:n_links]
    iso = ca.dot(g_links, mu)
    cw = g_links * omega
    hxx = iso + ca.dot(cw, off[:, 0] * off[:, 0])
    hxy = ca.dot(cw, off[:, 0] * off[:, 1])
    hyy = iso + ca.dot(cw, off[:, 1] * off[:, 1])
    curv = ca.blockcat([[hxx, hxy], [hxy, hyy]])
    hess = hess + ca.diagcat(curv, ca.SX(n_aux, n_aux))
    # symmetric by construction up to rounding; average the two triangles
    return value, grad, 0.5 * (hess + hess.T)
