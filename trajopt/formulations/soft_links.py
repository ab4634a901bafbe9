r"""Soft link states of one UAV position for the NLP's surrogates, in CasADi SX.

The UAV -> UE link (its model's smooth gain, the antenna's), the relay through the MBS ->
UAV backhaul, the soft association in a temperature ``beta`` [1/dB] and the cells it makes:
what every surrogate of :mod:`trajopt.formulations.surrogates` is a function of. The
derivation is in ``docs/surrogates.md``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.formulations.soft_network import LN2, LN10, Net, check_supported, constant_net
from trajopt.model.antenna import ANTENNAS
from trajopt.model.backhaul import AF_FORMS, SHARE_RULES
from trajopt.model.links import BACKHAUL_LINKS, UAV_LINKS
from trajopt.model.scenario import Scenario

__all__ = [
    "LINK_BUILDERS",
    "N_FLOOR",
    "backhaul_log_power",
    "dipole_gain_sx",
    "direct_link",
    "geometry",
    "is_log_affine",
    "relay_link",
    "soft_link",
    "soft_uav_path_loss_db",
    "uav_log_power",
]

#: Added to every soft cell size so that ``log n_j`` stays finite when a cell empties.
N_FLOOR = 1e-300


def _sigmoid_pair(z: Any) -> tuple[Any, Any]:
    """``(sigma(z), 1 - sigma(z))`` without overflow or cancellation, for any ``z``."""
    e = ca.exp(-ca.fabs(z))
    inv = 1.0 / (1.0 + e)
    pos = z >= 0
    return ca.if_else(pos, 1.0, e) * inv, ca.if_else(pos, e, 1.0) * inv


@dataclass(frozen=True)
class _Link:
    """Symbolic soft link state of one UAV position (``(K, 1)`` SX unless said).

    Attributes
    ----------
    w, wc
        Soft association to the UAV, ``w_k``, and to the strongest MBS, ``1 - w_k``.
    rho_uav, rho_mbs
        ``ln(1 + SIR)`` of each UE if served by the UAV / by its strongest MBS
        (the spectral efficiency is ``rho / ln 2``).
    n_cells : tuple of SX scalars
        Soft cell sizes, the UAV's first, then every MBS that is some UE's strongest.
    n_of_ue
        ``(K, 1)``: the soft size of each UE's MBS cell.
    """

    w: Any
    wc: Any
    rho_uav: Any
    rho_mbs: Any
    n_cells: tuple[Any, ...]
    n_of_ue: Any

    def soft_rates(self) -> Any:
        """Mean-field soft rates ``(K,)`` [bps/Hz].

        ``R~_k = w_k rho_uav,k / (1 + n_uav - w_k) + (1 - w_k) rho_mbs,k / (1 + n_mk - (1 - w_k))``:
        given that UE k is in cell j, the cell holds k and, softly, ``n_j - w_kj`` others.
        """
        return (
            self.w * self.rho_uav / (1.0 + self.n_cells[0] - self.w)
            + self.wc * self.rho_mbs / (1.0 + self.n_of_ue - self.wc)
        ) / LN2

    def expected_log_rate(self) -> Any:
        """``sum_k E[log10 R_k]`` under the soft association (the pf surrogate)."""
        # sum_k [w log10 rho_uav + (1 - w) log10 rho_mbs] - sum_j n_j log10 n_j, with
        # rho = ln(1 + SIR) / ln 2 and w + (1 - w) = 1; n log n -> 0 as n -> 0.
        ln_u, ln_m = ca.log(self.rho_uav), ca.log(self.rho_mbs)
        mixed = ca.sum1(ln_m + self.w * (ln_u - ln_m))
        n_ln_n = 0
        for n in self.n_cells:
            n_ln_n = n_ln_n + n * ca.log(n + N_FLOOR)
        return (mixed - int(self.w.numel()) * math.log(LN2) - n_ln_n) / LN10


def is_log_affine(sc: Scenario) -> bool:
    """Whether ``ln S_uav`` is affine in ``ln d^2`` (what :func:`pf_structured` assumes)."""
    return (
        UAV_LINKS[sc.uav_link].log_affine is not None and sc.antenna == "omni" and not sc.backhaul
    )


@dataclass(frozen=True)
class _Geometry:
    """Symbolic geometry of one UAV position to every UE (``(K, 1)`` SX each).

    ``dx, dy`` [m] the horizontal offset UE minus UAV, ``dz = h_ue - h_uav`` [m] (a
    float), ``h2`` the squared horizontal distance [m^2], ``ln_d2`` the log of the
    squared 3D distance [ln m^2].
    """

    dx: Any
    dy: Any
    dz: float
    h2: Any
    ln_d2: Any


def geometry(sc: Scenario, r_km: Any, net: Net | None = None) -> _Geometry:
    if net is None:
        net = constant_net(sc)
    dx = net["ue_x"] - 1000.0 * r_km[0]
    dy = net["ue_y"] - 1000.0 * r_km[1]
    h2 = dx * dx + dy * dy
    dz = float(sc.h_ue - sc.h_uav)
    return _Geometry(dx, dy, dz, h2, ca.log(h2 + dz * dz))


def _ln_gain(sc: Scenario, geo: _Geometry, beta: Any) -> Any:
    """``ln 10^(-L/10)`` of the UAV -> UE model: ``L = c0 + c1 ln d^2`` for a log-affine law,
    else the model's own smooth surrogate at temperature ``beta``."""
    model = UAV_LINKS[sc.uav_link]
    if model.log_affine is not None:
        c0, c1 = model.log_affine(sc)
        g = LN10 / 10.0
        return -g * c0 - (g * c1) * geo.ln_d2
    assert model.soft_ln_gain is not None
    return model.soft_ln_gain(sc, geo.h2, geo.ln_d2, beta, ca)


def soft_uav_path_loss_db(
    sc: Scenario, horizontal_m: ArrayLike, beta: float
) -> NDArray[np.float64]:
    """The surrogate's UAV -> UE path loss [dB] at horizontal distances ``horizontal_m`` [m].

    ``-10 log10`` of the smooth gain of the ``sc.uav_link`` model at
    temperature ``beta`` [1/dB] (no antenna gain); the exact model's as ``beta -> inf``
    away from the jumps of ``tau_L``. Elementwise over ``horizontal_m`` (any shape).
    """
    h = np.asarray(horizontal_m, dtype=float)
    h2 = ca.SX.sym("h2")
    b = ca.SX.sym("beta")
    dz = float(sc.h_ue - sc.h_uav)
    geo = _Geometry(ca.sqrt(h2), ca.SX(0.0), dz, h2, ca.log(h2 + dz * dz))
    check_supported(sc)
    ln_g = _ln_gain(sc, geo, b)
    fun = ca.Function("loss", [h2, b], [-(10.0 / LN10) * ln_g])
    out = fun.map(max(h.size, 1))(np.resize(h.ravel() ** 2, (1, max(h.size, 1))), float(beta))
    return np.asarray(out, dtype=float).ravel()[: h.size].reshape(h.shape)


def dipole_gain_sx(dx: Any, dy: Any, dz: Any) -> Any:
    """The crossed dipoles' gain in the direction ``(dx, dy, dz)`` as a CasADi expression."""
    gain = ANTENNAS["dipole"].smooth_gain
    assert gain is not None
    return gain(dx, dy, dz, ca)


def _ln_antenna(sc: Scenario, dx: Any, dy: Any, dz: Any) -> Any:
    """``ln G`` of the scenario's antenna towards ``(dx, dy, dz)`` (0 when isotropic)."""
    antenna = ANTENNAS[sc.antenna]
    if antenna.isotropic:
        return 0.0
    assert antenna.smooth_gain is not None
    return ca.log(antenna.smooth_gain(dx, dy, dz, ca))


def uav_log_power(sc: Scenario, r_km: Any, beta: Any, net: Net | None = None) -> Any:
    """``ln S_uav,k`` [ln mW] ``(K, 1)`` at the UAV position ``r_km`` (SX), soft in ``beta``.

    ``S = 10^(P_uav / 10) g(d) G(u)``: the link model's smooth gain
    and the UAV antenna's (its smooth gain). ``net``: the network (default ``sc``'s own).
    """
    check_supported(sc)
    geo = geometry(sc, r_km, net)
    ln_g = _ln_gain(sc, geo, beta)
    return (LN10 / 10.0) * sc.p_uav_dbm + ln_g + _ln_antenna(sc, geo.dx, geo.dy, geo.dz)


def direct_link(
    sc: Scenario, r_km: Any, beta: Any, ln_s: Any = None, net: Net | None = None
) -> _Link:
    """The soft link state at ``r_km``, or of given UAV log powers ``ln_s`` (``(K, 1)``);
    ``net``: the network (default ``sc``'s own)."""
    check_supported(sc)
    if net is None:
        net = constant_net(sc)
    g = LN10 / 10.0
    if ln_s is None and is_log_affine(sc):
        _, c1 = UAV_LINKS[sc.uav_link].log_affine(sc)
        # d2_k = 1e6 |r - u_k|^2 + dh^2 [m^2], expanded so that |r|^2 is computed once.
        r2 = 1e6 * (r_km[0] ** 2 + r_km[1] ** 2)
        ln_d2 = ca.log(r2 + (net["const"] - net["cx"] * r_km[0] - net["cy"] * r_km[1]))
        # Delta_k = P_uav,k - P_best,k [dB], P_uav = p_uav - c0 - c1 ln d2.
        c1_ln_d2 = c1 * ln_d2
        delta_db = net["a_aff"] - c1_ln_d2
        # S_uav / S_all,mbs = exp(ln10/10 P_uav - ln S_all).
        sir_uav = ca.exp(net["b_aff"] - g * c1_ln_d2)
    else:
        if ln_s is None:
            ln_s = uav_log_power(sc, r_km, beta, net)
        delta_db = ln_s / g - net["db_best"]
        sir_uav = ca.exp(ln_s - net["ln_all"])
    half = 0.5 * ca.tanh((0.5 * beta) * delta_db)  # sigma(z) = 1/2 + tanh(z / 2) / 2
    w, wc = 0.5 + half, 0.5 - half
    # SIR_mbs = 1 / (o + SIR_uav q).
    sir_mbs = 1.0 / (net["o"] + sir_uav * net["q"])
    n_cells = [ca.sum1(w)]
    if net.symbolic:
        per_cell = [ca.dot(net.cell(m), wc) for m in range(sc.n_mbs)]
        n_cells += per_cell
        n_ue = net.of_ue(per_cell)
    else:
        n_of_ue: list[Any] = [None] * sc.n_ue
        for m in range(sc.n_mbs):
            members = net.members(m)
            if not members:
                continue
            n_m = ca.sum1(wc[members])
            n_cells.append(n_m)
            for k in members:
                n_of_ue[k] = n_m
        n_ue = ca.vertcat(*n_of_ue)
    return _Link(w, wc, ca.log1p(sir_uav), ca.log1p(sir_mbs), tuple(n_cells), n_ue)


@dataclass(frozen=True)
class _RelayLink:
    """Symbolic soft relay state of one UAV position (backhaul mode), ``(K, 1)`` SX unless said.

    Attributes
    ----------
    v
        Soft relay decision of each UE, ``sigma(beta (SIR_e2e - SIR_direct) [dB])``.
    rho_e2e, rho_dir
        ``ln(1 + SIR)`` relayed (end to end) and direct (from the strongest MBS).
    div_rel, div_dir
        Mean-field round-robin divisors if relayed / if direct.
    ln_div_sum
        SX scalar: ``E[sum_k ln divisor_k]`` under the soft decisions.
    """

    v: Any
    rho_e2e: Any
    rho_dir: Any
    div_rel: Any
    div_dir: Any
    ln_div_sum: Any

    def soft_rates(self) -> Any:
        """``R~_k = v rho_e2e / div_rel + (1 - v) rho_dir / div_dir`` [bps/Hz], ``(K,)``."""
        return (
            self.v * self.rho_e2e / self.div_rel + (1.0 - self.v) * self.rho_dir / self.div_dir
        ) / LN2

    def expected_log_rate(self) -> Any:
        """``sum_k E[log10 R_k]``: mixed log spectral efficiencies minus the divisors' logs."""
        ln_e, ln_d = ca.log(self.rho_e2e), ca.log(self.rho_dir)
        mixed = ca.sum1(ln_d + self.v * (ln_e - ln_d))
        k = int(self.v.numel())
        return (mixed - k * math.log(LN2) - self.ln_div_sum) / LN10


def backhaul_log_power(sc: Scenario, r_km: Any, net: Net | None = None) -> Any:
    """``ln S_m,uav`` [ln mW] ``(M, 1)``: every MBS's power at the UAV (SX).

    ``S = 10^((P_mbs - L(d) - X_m) / 10) G(u)^2``: the TR 36.777 loss
    (log-affine in ``ln d^2``: the model's coefficients), the frozen shadowing ``X_m`` of the
    channel, and the
    antennas at both ends (``G(-u) = G(u)`` for the crossed dipoles, whose pattern is even).
    ``net``: the network (default ``sc``'s own).
    """
    if net is None:
        net = constant_net(sc)
    _, c1 = BACKHAUL_LINKS[sc.backhaul_model].log_affine(sc)
    dx = 1000.0 * r_km[0] - net["mbs_x"]
    dy = 1000.0 * r_km[1] - net["mbs_y"]
    dz = float(sc.h_uav - sc.h_mbs)
    ln_d2 = ca.log(dx * dx + dy * dy + dz * dz)
    g = LN10 / 10.0
    out = net["bh0"] - (g * c1) * ln_d2
    out = out + 2.0 * _ln_antenna(sc, dx, dy, dz)
    return out


def relay_link(
    sc: Scenario,
    r_km: Any,
    beta: Any,
    ln_s: Any = None,
    ln_bh: Any = None,
    net: Net | None = None,
) -> _RelayLink:
    r"""The soft relay state (module docstring, *Backhaul*), at ``r_km`` or of given log
    powers ``ln_s`` (UAV -> UE, ``(K, 1)``) and ``ln_bh`` (MBS -> UAV, ``(M, 1)``);
    ``net``: the network (default ``sc``'s own)."""
    check_supported(sc)
    if net is None:
        net = constant_net(sc)
    g = LN10 / 10.0
    n_mbs = sc.n_mbs
    # The UAV's MBS: softmax over the backhaul powers in dB, temperature beta.
    if ln_bh is None:
        ln_bh = backhaul_log_power(sc, r_km, net)
    top = ca.mmax(ln_bh)
    e = ca.exp((beta / g) * (ln_bh - top))
    q = e / ca.sum1(e)
    # 1 / gamma_bh if m feeds the UAV: sum_{j != m} S_j / S_m (0 with one MBS).
    inv_bh_m = []
    for m in range(n_mbs):
        others = [ca.exp(ln_bh[j] - ln_bh[m]) for j in range(n_mbs) if j != m]
        inv_bh_m.append(ca.sum1(ca.vertcat(*others)) if others else ca.SX(0.0))
    inv_bh = ca.dot(q, ca.vertcat(*inv_bh_m))
    # Access hop and direct link (the UAV always interferes).
    if ln_s is None:
        ln_s = uav_log_power(sc, r_km, beta, net)
    ln_acc = ln_s - net["ln_all"]
    sir_acc = ca.exp(ln_acc)
    direct = 1.0 / (net["o"] + sir_acc * net["q"])
    e2e = AF_FORMS[sc.af].soft(inv_bh, ca.exp(-ln_acc))
    v = 0.5 + 0.5 * ca.tanh((0.5 * beta / g) * (ca.log(e2e) - ca.log(direct)))
    vc = 1.0 - v
    # Soft counts: direct UEs per MBS (D_m), the UAV's slot at m* (q_m), the relayed UEs.
    n_rel = ca.sum1(v)
    n_dir_of_ue: list[Any] = [None] * sc.n_ue
    per_cell: list[Any] = []
    n_cell_star = 0
    ln_div = 0
    for m in range(n_mbs):
        if net.symbolic:
            members: list[int] = []
            d_m = ca.dot(net.cell(m), vc)
        else:
            members = net.members(m)
            d_m = ca.sum1(vc[members]) if members else ca.SX(0.0)
        n_cell_star = n_cell_star + q[m] * (d_m + 1.0)
        if net.symbolic:
            per_cell.append(d_m + q[m])
        for k in members:
            n_dir_of_ue[k] = d_m + q[m]
        # E[sum over m's direct UEs of ln N_cell(m)] = D_m [q_m ln(D_m + 1) + (1 - q_m) ln D_m].
        ln_div = ln_div + d_m * (q[m] * ca.log1p(d_m) + (1.0 - q[m]) * ca.log(d_m + N_FLOOR))
    div_rel, ln_rel = SHARE_RULES[sc.relay_share].soft(
        n_cell_star, n_rel, v, lambda n: ca.log(n + N_FLOOR)
    )
    n_dir = net.of_ue(per_cell) if net.symbolic else ca.vertcat(*n_dir_of_ue)
    div_dir = 1.0 + n_dir - vc
    return _RelayLink(v, ca.log1p(e2e), ca.log1p(direct), div_rel, div_dir, ln_div + ln_rel)


#: How the soft link state of one position is built, keyed by ``Scenario.backhaul``.
LINK_BUILDERS: dict[bool, Callable[[Scenario, Any, Any], Any]] = {
    False: direct_link,
    True: relay_link,
}


def soft_link(sc: Scenario, r_km: Any, beta: Any, net: Net | None = None) -> Any:
    return LINK_BUILDERS[sc.backhaul](sc, r_km, beta, net=net)
