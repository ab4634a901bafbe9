r"""Smooth surrogates of the per-step objective of problem (3), in CasADi SX.

The association, cell sizes and rates become soft in a temperature ``beta`` [1/dB]; the
derivation and the measured distance to the exact objective are in ``docs/surrogates.md``.

Build once, solve many: :func:`stage_functions` (SX functions of one position and their
derivatives, per scenario and objective) is cached; every transcription maps them.
:func:`parametric_stage_functions` are the same functions with the network (UE and MBS
positions, the MBS powers at each UE, each UE's strongest MBS) as one more input, ``net``,
built once per :func:`shape_key` (sizes and physics options) and given
:func:`network_data` per network: their values, and pf's derivatives, are those of
:func:`stage_functions` of that network, bit for bit (``tests/test_parametric.py``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.antenna import ANTENNAS
from trajopt.backhaul import AF_FORMS, SHARE_RULES
from trajopt.channel import channel_for
from trajopt.errors import TrajoptError, lookup
from trajopt.links import BACKHAUL_LINKS, UAV_LINKS, los_steps
from trajopt.lru import BuildCache
from trajopt.objectives import P5_LEVEL
from trajopt.scenario import Scenario

__all__ = [
    "CVAR_ALPHA",
    "LINK_BUILDERS",
    "PARAMETRIC_OBJECTIVES",
    "SURROGATES",
    "StageFunctions",
    "Surrogate",
    "backhaul_log_power",
    "dipole_gain_sx",
    "network_data",
    "parametric_stage_functions",
    "shape_key",
    "shared_stage_functions",
    "soft_uav_path_loss_db",
    "stage_functions",
    "surrogate_function",
    "uav_log_power",
]

#: Tail level of the CVaR surrogate of ``p5``: the percentile's own level.
CVAR_ALPHA = P5_LEVEL
_LN10 = math.log(10.0)
_LN2 = math.log(2.0)
#: Differentiate through the links' log powers (:func:`_two_level`) where that pays
#: (:func:`_two_level_pays`) and pf has no written-out derivatives; else CasADi's
#: Hessian of the value.
TWO_LEVEL = True
#: Added to every soft cell size so that ``log n_j`` stays finite when a cell empties.
_N_FLOOR = 1e-300


class _Net:
    """The network data the surrogates read, by name: NumPy constants of one network
    (``symbolic`` False: the functions of :func:`stage_functions`), or SX symbols of a
    shape (``symbolic`` True: :func:`parametric_stage_functions`), ``(K, 1)`` or ``(M, 1)``.

    The cells (each MBS's UEs) are index lists in the first case, a one-hot ``(K, M)``
    matrix in the second, where an empty cell sums to exact zeros: every sum over a cell
    adds the same nonzero terms in the same order either way, so both give the same
    numbers.
    """

    def __init__(
        self,
        values: dict[str, Any],
        members: list[list[int]] | None = None,
        onehot: Any = None,
        data: Any = None,
    ) -> None:
        self._values = values
        self._members = members
        self.onehot = onehot
        self.data = data  # the SX vector a symbolic network is read from
        self.symbolic = onehot is not None

    def __getitem__(self, name: str) -> Any:
        return self._values[name]

    def members(self, m: int) -> list[int]:
        """The UEs whose strongest MBS is ``m`` (constant networks only)."""
        assert self._members is not None
        return self._members[m]

    def cell(self, m: int) -> Any:
        """Column ``m`` of the one-hot membership (symbolic networks only)."""
        return self.onehot[:, m]

    def of_ue(self, per_cell: list[Any]) -> Any:
        """``(K, 1)``: each UE's entry of ``per_cell`` (one SX scalar per MBS), symbolic."""
        return ca.mtimes(self.onehot, ca.vertcat(*per_cell))


def _network_fields(sc: Scenario) -> list[tuple[str, int]]:
    """The names and lengths of :func:`network_data`, in order (set by the shape)."""
    k, m = sc.n_ue, sc.n_mbs
    names = ["ue_x", "ue_y", "ue_km_x", "ue_km_y", "const", "cx", "cy", "db_best", "ln_all"]
    names += ["o", "q"]
    if UAV_LINKS[sc.uav_link].log_affine is not None:
        names += ["a_aff", "b_aff"]
    out = [(n, k) for n in names]
    if sc.backhaul:
        out += [("mbs_x", m), ("mbs_y", m), ("bh0", m)]
    return out


def _network_values(sc: Scenario) -> tuple[dict[str, Any], NDArray[np.int64]]:
    """The NumPy constants of ``sc``'s network the surrogates read, and ``best_mbs``.

    Each is the expression the builders computed inline before they took a network as
    data, evaluated the same way, so that both forms give the same numbers.
    """
    ch = channel_for(sc)
    g = _LN10 / 10.0
    ue_km = sc.ue / 1000.0
    db_best = 10.0 * np.log10(ch.s_best_mbs)
    ln_all = np.log(ch.s_all_mbs)
    vals: dict[str, Any] = {
        "ue_x": sc.ue[:, 0],
        "ue_y": sc.ue[:, 1],
        "ue_km_x": ue_km[:, 0],
        "ue_km_y": ue_km[:, 1],
        # d2_k = 1e6 |r - u_k|^2 + dh^2 [m^2], expanded so that |r|^2 is computed once.
        "const": 1e6 * np.sum(ue_km**2, axis=1) + (sc.h_uav - sc.h_ue) ** 2,
        "cx": 2e6 * ue_km[:, 0],
        "cy": 2e6 * ue_km[:, 1],
        "db_best": db_best,
        "ln_all": ln_all,
        "o": ch.s_other_mbs / ch.s_best_mbs,
        "q": ch.s_all_mbs / ch.s_best_mbs,
    }
    model = UAV_LINKS[sc.uav_link]
    if model.log_affine is not None:
        c0, _ = model.log_affine(sc)
        vals["a_aff"] = sc.p_uav_dbm - c0 - db_best
        vals["b_aff"] = g * (sc.p_uav_dbm - c0) - ln_all
    if sc.backhaul:
        c0, _ = BACKHAUL_LINKS[sc.backhaul_model].log_affine(sc)
        vals["mbs_x"] = sc.mbs[:, 0]
        vals["mbs_y"] = sc.mbs[:, 1]
        vals["bh0"] = g * (sc.p_mbs_dbm - c0 - np.asarray(ch.shadowing_db))
    return vals, np.asarray(ch.best_mbs)


def _constant_net(sc: Scenario) -> _Net:
    vals, best = _network_values(sc)
    members = [[int(k) for k in np.flatnonzero(best == m)] for m in range(sc.n_mbs)]
    return _Net(vals, members=members)


def network_data(scenario: Scenario) -> NDArray[np.float64]:
    """The ``net`` input of :func:`parametric_stage_functions` for ``scenario``'s network.

    The vectors of ``_network_fields`` in order, then the one-hot ``(K, M)`` membership
    of each UE's strongest MBS, column-major.
    """
    _check_supported(scenario)
    vals, best = _network_values(scenario)
    parts = [
        np.broadcast_to(np.asarray(vals[name], dtype=float), (n,))
        for name, n in _network_fields(scenario)
    ]
    onehot = (best[:, None] == np.arange(scenario.n_mbs)[None, :]).astype(float)
    return np.concatenate([*parts, onehot.ravel(order="F")])


def _symbolic_net(sc: Scenario) -> tuple[_Net, Any]:
    """A symbolic network of ``sc``'s shape, and the SX vector it is read from."""
    fields = _network_fields(sc)
    k, m = sc.n_ue, sc.n_mbs
    data = ca.SX.sym("net", sum(n for _, n in fields) + k * m)
    vals, off = {}, 0
    for name, n in fields:
        vals[name] = data[off : off + n]
        off += n
    return _Net(vals, onehot=ca.reshape(data[off:], k, m), data=data), data


def shape_key(scenario: Scenario) -> tuple[Any, ...]:
    """What :func:`parametric_stage_functions` are built for: every Scenario field but the
    MBS and UE positions, the numbers of each, and, for a soft UAV link, the steps of its
    LoS probability (how many UEs' distances reach, :func:`trajopt.links.los_steps`)."""
    fields = {k: v for k, v in scenario.to_dict().items() if k not in ("mbs", "ue")}
    key: tuple[Any, ...] = (tuple(sorted(fields.items(), key=lambda kv: kv[0])),)
    key += (scenario.n_ue, scenario.n_mbs)
    if UAV_LINKS[scenario.uav_link].log_affine is None:
        steps = los_steps(scenario)
        key += (tuple(steps.radii.tolist()), tuple(steps.levels.tolist()))
    return tuple(_hashable(v) for v in key)


def _hashable(value: Any) -> Any:
    if isinstance(value, list | tuple):
        return tuple(_hashable(v) for v in value)
    if isinstance(value, dict):
        return tuple(sorted((k, _hashable(v)) for k, v in value.items()))
    return value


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
        ) / _LN2

    def expected_log_rate(self) -> Any:
        """``sum_k E[log10 R_k]`` under the soft association (the pf surrogate)."""
        # sum_k [w log10 rho_uav + (1 - w) log10 rho_mbs] - sum_j n_j log10 n_j, with
        # rho = ln(1 + SIR) / ln 2 and w + (1 - w) = 1; n log n -> 0 as n -> 0.
        ln_u, ln_m = ca.log(self.rho_uav), ca.log(self.rho_mbs)
        mixed = ca.sum1(ln_m + self.w * (ln_u - ln_m))
        n_ln_n = 0
        for n in self.n_cells:
            n_ln_n = n_ln_n + n * ca.log(n + _N_FLOOR)
        return (mixed - int(self.w.numel()) * math.log(_LN2) - n_ln_n) / _LN10


def _check_supported(sc: Scenario) -> None:
    """Refuse, naming it, a model that has no smooth form (every registered one has one)."""
    if not lookup(UAV_LINKS, sc.uav_link, "uav_link").smooth:
        raise TrajoptError(f"uav_link {sc.uav_link!r} has no smooth form for the NLP")
    antenna = lookup(ANTENNAS, sc.antenna, "antenna")
    if not antenna.isotropic and antenna.smooth_gain is None:
        raise TrajoptError(f"antenna {sc.antenna!r} has no smooth form for the NLP")
    bh = lookup(BACKHAUL_LINKS, sc.backhaul_model, "backhaul_model")
    if sc.backhaul and bh.log_affine is None:
        raise TrajoptError(f"backhaul_model {sc.backhaul_model!r} is not log-affine in d")


def _is_log_affine(sc: Scenario) -> bool:
    """Whether ``ln S_uav`` is affine in ``ln d^2`` (what :func:`_pf_structured` assumes)."""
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


def _geometry(sc: Scenario, r_km: Any, net: _Net | None = None) -> _Geometry:
    if net is None:
        net = _constant_net(sc)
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
        g = _LN10 / 10.0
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
    _check_supported(sc)
    ln_g = _ln_gain(sc, geo, b)
    fun = ca.Function("loss", [h2, b], [-(10.0 / _LN10) * ln_g])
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


def uav_log_power(sc: Scenario, r_km: Any, beta: Any, net: _Net | None = None) -> Any:
    """``ln S_uav,k`` [ln mW] ``(K, 1)`` at the UAV position ``r_km`` (SX), soft in ``beta``.

    ``S = 10^(P_uav / 10) g(d) G(u)``: the link model's smooth gain
    and the UAV antenna's (its smooth gain). ``net``: the network (default ``sc``'s own).
    """
    _check_supported(sc)
    geo = _geometry(sc, r_km, net)
    ln_g = _ln_gain(sc, geo, beta)
    return (_LN10 / 10.0) * sc.p_uav_dbm + ln_g + _ln_antenna(sc, geo.dx, geo.dy, geo.dz)


def _direct_link(
    sc: Scenario, r_km: Any, beta: Any, ln_s: Any = None, net: _Net | None = None
) -> _Link:
    """The soft link state at ``r_km``, or of given UAV log powers ``ln_s`` (``(K, 1)``);
    ``net``: the network (default ``sc``'s own)."""
    _check_supported(sc)
    if net is None:
        net = _constant_net(sc)
    g = _LN10 / 10.0
    if ln_s is None and _is_log_affine(sc):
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
        ) / _LN2

    def expected_log_rate(self) -> Any:
        """``sum_k E[log10 R_k]``: mixed log spectral efficiencies minus the divisors' logs."""
        ln_e, ln_d = ca.log(self.rho_e2e), ca.log(self.rho_dir)
        mixed = ca.sum1(ln_d + self.v * (ln_e - ln_d))
        k = int(self.v.numel())
        return (mixed - k * math.log(_LN2) - self.ln_div_sum) / _LN10


def backhaul_log_power(sc: Scenario, r_km: Any, net: _Net | None = None) -> Any:
    """``ln S_m,uav`` [ln mW] ``(M, 1)``: every MBS's power at the UAV (SX).

    ``S = 10^((P_mbs - L(d) - X_m) / 10) G(u)^2``: the TR 36.777 loss
    (log-affine in ``ln d^2``: the model's coefficients), the frozen shadowing ``X_m`` of the
    channel, and the
    antennas at both ends (``G(-u) = G(u)`` for the crossed dipoles, whose pattern is even).
    ``net``: the network (default ``sc``'s own).
    """
    if net is None:
        net = _constant_net(sc)
    _, c1 = BACKHAUL_LINKS[sc.backhaul_model].log_affine(sc)
    dx = 1000.0 * r_km[0] - net["mbs_x"]
    dy = 1000.0 * r_km[1] - net["mbs_y"]
    dz = float(sc.h_uav - sc.h_mbs)
    ln_d2 = ca.log(dx * dx + dy * dy + dz * dz)
    g = _LN10 / 10.0
    out = net["bh0"] - (g * c1) * ln_d2
    out = out + 2.0 * _ln_antenna(sc, dx, dy, dz)
    return out


def _relay_link(
    sc: Scenario,
    r_km: Any,
    beta: Any,
    ln_s: Any = None,
    ln_bh: Any = None,
    net: _Net | None = None,
) -> _RelayLink:
    r"""The soft relay state (module docstring, *Backhaul*), at ``r_km`` or of given log
    powers ``ln_s`` (UAV -> UE, ``(K, 1)``) and ``ln_bh`` (MBS -> UAV, ``(M, 1)``);
    ``net``: the network (default ``sc``'s own)."""
    _check_supported(sc)
    if net is None:
        net = _constant_net(sc)
    g = _LN10 / 10.0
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
        ln_div = ln_div + d_m * (q[m] * ca.log1p(d_m) + (1.0 - q[m]) * ca.log(d_m + _N_FLOOR))
    div_rel, ln_rel = SHARE_RULES[sc.relay_share].soft(
        n_cell_star, n_rel, v, lambda n: ca.log(n + _N_FLOOR)
    )
    n_dir = net.of_ue(per_cell) if net.symbolic else ca.vertcat(*n_dir_of_ue)
    div_dir = 1.0 + n_dir - vc
    return _RelayLink(v, ca.log1p(e2e), ca.log1p(direct), div_rel, div_dir, ln_div + ln_rel)


#: How the soft link state of one position is built, keyed by ``Scenario.backhaul``.
LINK_BUILDERS: dict[bool, Callable[[Scenario, Any, Any], Any]] = {
    False: _direct_link,
    True: _relay_link,
}


def _link(sc: Scenario, r_km: Any, beta: Any, net: _Net | None = None) -> Any:
    return LINK_BUILDERS[sc.backhaul](sc, r_km, beta, net=net)


def _sur_sum(lk: Any, t: Any, tau: Any, sc: Scenario, theta: Any, a: Any) -> Any:
    return ca.sum1(lk.soft_rates())


def _sur_pf(lk: Any, t: Any, tau: Any, sc: Scenario, theta: Any, a: Any) -> Any:
    return lk.expected_log_rate()


def _sur_p5(lk: Any, t: Any, tau: Any, sc: Scenario, theta: Any, a: Any) -> Any:
    r = lk.soft_rates()
    z = (t - r) / tau
    hinge = tau * (ca.fmax(z, 0) + ca.log1p(ca.exp(-ca.fabs(z))))  # tau softplus(z / tau)
    cvar = t - ca.sum1(hinge) / (CVAR_ALPHA * sc.n_ue)
    return theta * cvar + (1.0 - theta) * ca.dot(a, r)


def _cell_psi(n_sum: Any) -> tuple[Any, Any, Any]:
    """``(Psi(n), Psi'(n), Psi''(n))`` with ``Psi(n) = n log10 n`` of a cell of soft size
    ``n_sum``, floored at :data:`_N_FLOOR` where it is differentiated."""
    n = n_sum + _N_FLOOR
    ln_n = ca.log(n)
    psi = (n - _N_FLOOR) * ln_n / _LN10
    dpsi = (ln_n + (n - _N_FLOOR) / n) / _LN10
    ddpsi = (1.0 + _N_FLOOR / n) / (n * _LN10)  # never inf, even at n = floor
    return psi, dpsi, ddpsi


def _cell_terms(
    sc: Scenario, net: _Net, w: Any, d_w: Any, jx: Any, jy: Any, phi: Any
) -> tuple[Any, tuple[Any, Any, Any], Any]:
    """The pf surrogate's cell terms, shared by both structured Hessians: its value
    ``sum_k phi_k - K log10 ln2 - sum_j n_j log10 n_j``, the rank-one Hessian terms of the
    cells ``-Psi''(n_j) G_j G_j^T`` (``G_j = sum_k dn_j/dl_k J_k``) and
    ``Psi'_uav - Psi'_{m(k)}`` per UE (the cells: the UAV's, then every MBS that is some
    UE's strongest)."""
    if net.symbolic:
        return _cell_terms_symbolic(sc, net, w, d_w, jx, jy, phi)
    k_ue = sc.n_ue
    cells = [(list(range(k_ue)), w, 1.0)]
    for m in range(sc.n_mbs):
        members = net.members(m)
        if members:
            cells.append((members, 1.0 - w[members], -1.0))
    value = ca.sum1(phi) - k_ue * math.log(_LN2) / _LN10
    dpsi_of_ue: list[Any] = [None] * k_ue
    hxx = hxy = hyy = 0
    for idx, (members, n_terms, sign) in enumerate(cells):
        psi, dpsi, ddpsi = _cell_psi(ca.sum1(n_terms))
        value = value - psi
        if idx == 0:
            dpsi_u = dpsi
        else:
            for k in members:
                dpsi_of_ue[k] = dpsi
        gx = ca.dot(d_w[members], jx[members]) * sign
        gy = ca.dot(d_w[members], jy[members]) * sign
        hxx = hxx - ddpsi * gx * gx
        hxy = hxy - ddpsi * gx * gy
        hyy = hyy - ddpsi * gy * gy
    dpsi_diff = dpsi_u - ca.vertcat(*dpsi_of_ue)  # Psi'_uav - Psi'_{m(k)}
    return value, (hxx, hxy, hyy), dpsi_diff


def _cell_terms_symbolic(
    sc: Scenario, net: _Net, w: Any, d_w: Any, jx: Any, jy: Any, phi: Any
) -> tuple[Any, tuple[Any, Any, Any], Any]:
    """:func:`_cell_terms` with the cells as one-hot data: the same terms in the same
    order, an empty cell adding exact zeros."""
    k_ue = sc.n_ue
    every = list(range(k_ue))
    cells = [(None, w, 1.0)] + [(net.cell(m), 1.0 - w, -1.0) for m in range(sc.n_mbs)]
    gx_terms, gy_terms = d_w * jx, d_w * jy
    value = ca.sum1(phi) - k_ue * math.log(_LN2) / _LN10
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
        hxx = hxx - ddpsi * gx * gx
        hxy = hxy - ddpsi * gx * gy
        hyy = hyy - ddpsi * gy * gy
    dpsi_diff = dpsi_u - net.of_ue(dpsi_cells)  # Psi'_uav - Psi'_{m(k)}
    return value, (hxx, hxy, hyy), dpsi_diff


def _pf_structured(
    sc: Scenario, r_km: Any, beta: Any, net: _Net | None = None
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
    value and against finite differences. ``net``: the network (default ``sc``'s own).
    """
    if net is None:
        net = _constant_net(sc)
    _, c1 = UAV_LINKS[sc.uav_link].log_affine(sc)
    # The position: l_k = ln d_k^2.
    r2 = 1e6 * (r_km[0] ** 2 + r_km[1] ** 2)
    d2 = r2 + (net["const"] - net["cx"] * r_km[0] - net["cy"] * r_km[1])
    ell = ca.log(d2)
    # Univariate pieces and their first two derivatives in l, by hand (' = d/dl):
    # SIR_uav = s = exp(b - gam l), s' = -gam s; rho_u = ln(1 + s), rho_u' = -gam p,
    # rho_u'' = gam^2 p (1 - p) with p = s / (1 + s). SIR_mbs = 1 / D, D = o + e, e = q s;
    # rho_m = ln(1 + 1/D), rho_m' = gam h with h = e / (D (D + 1)), rho_m'' =
    # -gam^2 h (1 - (2D + 1) h). L = ln rho: L' = rho'/rho, L'' = rho''/rho - L'^2.
    # w = (1 + t) / 2, t = tanh(beta (a - c1 l) / 2): w' = -beta c1 (1 - t^2) / 4,
    # w'' = -(beta c1)^2 t (1 - t^2) / 4.
    g = _LN10 / 10.0
    gam = g * c1
    a_k = net["a_aff"]
    s_u = ca.exp(net["b_aff"] - gam * ell)
    p_u = s_u / (1.0 + s_u)
    rho_u = ca.log1p(s_u)
    lu = ca.log(rho_u)
    lu1 = -gam * p_u / rho_u
    lu2 = (gam * gam) * p_u * (1.0 - p_u) / rho_u - lu1 * lu1
    e = s_u * net["q"]
    dd = net["o"] + e
    rho_m = ca.log1p(1.0 / dd)
    lm = ca.log(rho_m)
    h = e / (dd * (dd + 1.0))
    lm1 = gam * h / rho_m
    lm2 = -(gam * gam) * h * (1.0 - (2.0 * dd + 1.0) * h) / rho_m - lm1 * lm1
    t = ca.tanh((0.5 * beta) * (a_k - c1 * ell))
    w = 0.5 + 0.5 * t
    bc = beta * c1
    sech2 = 0.25 * (1.0 - t * t)
    d_w = -bc * sech2
    dd_w = -(bc * bc) * t * sech2
    diff, diff1 = lu - lm, lu1 - lm1
    phi = (lm + w * diff) / _LN10
    d_phi = (lm1 + d_w * diff + w * diff1) / _LN10
    dd_phi = (lm2 + dd_w * diff + 2.0 * d_w * diff1 + w * (lu2 - lm2)) / _LN10
    inv_d2 = 2e6 / d2
    jx = inv_d2 * (r_km[0] - net["ue_km_x"])
    jy = inv_d2 * (r_km[1] - net["ue_km_y"])
    value, (hxx, hxy, hyy), dpsi_diff = _cell_terms(sc, net, w, d_w, jx, jy, phi)
    big_phi = d_phi - dpsi_diff * d_w
    big_d = dd_phi - dpsi_diff * dd_w
    coef = big_d - big_phi
    iso = ca.dot(big_phi, inv_d2)
    hxx = hxx + iso + ca.dot(coef, jx * jx)
    hxy = hxy + ca.dot(coef, jx * jy)
    hyy = hyy + iso + ca.dot(coef, jy * jy)
    grad = ca.vertcat(ca.dot(big_phi, jx), ca.dot(big_phi, jy))
    hess = ca.blockcat([[hxx, hxy], [hxy, hyy]])
    return value, grad, hess


def _is_radial(sc: Scenario) -> bool:
    """Whether ``ln S_uav`` depends on the horizontal distance alone, by a soft law
    (what :func:`_pf_radial` assumes: omni antenna, no backhaul, not log-affine)."""
    model = UAV_LINKS[sc.uav_link]
    return (
        model.log_affine is None
        and model.soft_ln_gain is not None
        and sc.antenna == "omni"
        and not sc.backhaul
    )


@lru_cache(maxsize=64)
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


def _pf_radial(sc: Scenario, r_km: Any, beta: Any, net: _Net | None = None) -> tuple[Any, Any, Any]:
    r"""``(pf~, gradient, Hessian)`` at one position for a soft link of the horizontal
    distance (MPLM's soft LoS mixture...), as :func:`_pf_structured` does for a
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
    :func:`_pf_structured`, with derivatives in ``s`` instead of ``ln d^2``) and ``G_j =
    sum_k (dn_j/ds_k) mu_k a_k``. ``lam'`` and ``lam''`` come from CasADi's AD of the law
    alone (:func:`_radial_law`): about half the instructions of AD of the whole value.
    ``tests/test_nlp_physics.py`` checks it against finite differences of the NumPy
    surrogate. ``net``: the network (default ``sc``'s own).
    """
    if net is None:
        net = _constant_net(sc)
    k_ue = sc.n_ue
    geo = _geometry(sc, r_km, net)
    lam, lam1, lam2 = _radial_law(sc, k_ue)(geo.h2, beta)
    g = _LN10 / 10.0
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
    phi = (lm + w * diff) / _LN10
    d_phi = (lm1 + d_w * diff + w * diff1) / _LN10
    dd_phi = (lm2 + dd_w * diff + 2.0 * d_w * diff1 + w * (lu2 - lm2)) / _LN10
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


def _pf_any_structured(
    sc: Scenario, r_km: Any, beta: Any, net: _Net | None = None
) -> tuple[Any, Any, Any]:
    """:func:`_pf_structured` on a log-affine link, else :func:`_pf_radial`."""
    return (_pf_structured if _is_log_affine(sc) else _pf_radial)(sc, r_km, beta, net)


def _has_structured(sc: Scenario) -> bool:
    """Whether pf has written-out derivatives on ``sc`` (log-affine or radial link)."""
    return _is_log_affine(sc) or _is_radial(sc)


def _links_radial(sc: Scenario) -> bool:
    """Whether every link's log power depends on its own horizontal distance alone: an
    omni antenna and a log-affine or soft UAV link (the backhaul's is log-affine)."""
    model = UAV_LINKS[sc.uav_link]
    return sc.antenna == "omni" and (model.log_affine is not None or model.soft_ln_gain is not None)


def _two_level_pays(sc: Scenario) -> bool:
    """Whether :func:`_two_level` takes fewer instructions than CasADi's Hessian of the
    value: radial links with a soft UAV law (MPLM: about 20% fewer, measured on the paper's
    networks); on a log-affine law the links are cheap and the two are within 1%."""
    return _links_radial(sc) and UAV_LINKS[sc.uav_link].log_affine is None


def _uav_law(sc: Scenario, v: Any, beta: Any) -> tuple[Any, Any, Any]:
    """``ln S_uav,k`` of squared horizontal distances ``v`` [m^2] and its first two
    derivatives in ``v`` (an omni antenna)."""
    g = _LN10 / 10.0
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


def _backhaul_law(sc: Scenario, r_km: Any, net: _Net) -> tuple[Any, Any, Any, Any]:
    """``ln S_m,uav`` (:func:`backhaul_log_power`, omni), its first two derivatives in the
    squared horizontal distance ``v_m`` [m^2], and ``r - mbs_m`` [km] ``(M, 2)``."""
    _, c1 = BACKHAUL_LINKS[sc.backhaul_model].log_affine(sc)
    dx = 1000.0 * r_km[0] - net["mbs_x"]
    dy = 1000.0 * r_km[1] - net["mbs_y"]
    dz = float(sc.h_uav - sc.h_mbs)
    d2 = dx * dx + dy * dy + dz * dz
    g = _LN10 / 10.0
    gc1 = g * c1
    value = net["bh0"] - gc1 * ca.log(d2)
    inv = 1.0 / d2
    return value, -gc1 * inv, gc1 * inv * inv, ca.horzcat(dx, dy) / 1000.0


def _two_level(
    sc: Scenario,
    sur: Surrogate,
    r: Any,
    t: Any,
    beta: Any,
    tau: Any,
    theta: Any,
    a: Any,
    net: _Net | None = None,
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
        net = _constant_net(sc)
    k_ue = sc.n_ue
    n_aux = int(t.numel())
    ys = ca.SX.sym("s", k_ue)
    # a symbolic network is an input of the inner function too (a constant one is in it)
    inner, inner_data = _symbolic_net(sc) if net.symbolic else (net, ca.SX(0, 1))
    if sc.backhaul:
        yb = ca.SX.sym("b", sc.n_mbs)
        link = _relay_link(sc, None, beta, ln_s=ys, ln_bh=yb, net=inner)
    else:
        yb = ca.SX(0, 1)
        link = _direct_link(sc, None, beta, ln_s=ys, net=inner)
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
    geo = _geometry(sc, r, net)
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


@dataclass(frozen=True)
class Surrogate:
    """A smooth per-step surrogate: ``n_aux`` auxiliary variables per step and its builder."""

    name: str
    n_aux: int
    build: Callable[[Any, Any, Any, Scenario, Any, Any], Any]
    description: str
    weighted: bool = False
    #: ``(scenario, r, beta, net=None) -> (value, gradient, Hessian)`` written out, if any.
    structured: Callable[..., tuple[Any, Any, Any]] | None = None


#: Registry of per-step surrogates, keyed like :data:`trajopt.objectives.OBJECTIVES`.
SURROGATES: dict[str, Surrogate] = {
    "pf": Surrogate(
        "pf",
        0,
        _sur_pf,
        "expected log-rate under the soft association",
        structured=_pf_any_structured,
    ),
    "sum": Surrogate("sum", 0, _sur_sum, "sum of soft round-robin rates"),
    "p5": Surrogate(
        "p5",
        1,
        _sur_p5,
        "CVaR at P5_LEVEL of the soft rates (theta = 1) or frozen-rank percentile (theta = 0)",
        weighted=True,
    ),
}


@dataclass(frozen=True, eq=False)
class StageFunctions:
    """The per-step surrogate of one position and its derivatives, SX functions.

    Each maps ``(r (2,) [km], t (n_aux,) [bps/Hz], beta [1/dB], tau [bps/Hz], theta,
    a (n_weights,))`` to

    * ``value``: ``C~`` (scalar);
    * ``gradient``: ``(C~, dC~/dz)`` with ``z = (r, t)``, ``(d,)``;
    * ``hessian``: ``(C~, dC~/dz, d2C~/dz2)``, the Hessian ``(d, d)`` dense;

    ``d = 2 + n_aux``. Built once per scenario and objective, then mapped over steps.
    The parametric ones (:func:`parametric_stage_functions`, ``n_data > 0``) take the
    network as a last input, ``net`` (``(n_data,)``, :func:`network_data`).
    """

    value: ca.Function
    gradient: ca.Function
    hessian: ca.Function
    n_aux: int
    n_weights: int
    n_data: int = 0


def _build_stage(scenario: Scenario, objective: str, parametric: bool) -> StageFunctions:
    sur = lookup(SURROGATES, objective, "objective")
    _check_supported(scenario)
    r = ca.SX.sym("r", 2)
    t = ca.SX.sym("t", sur.n_aux)
    beta = ca.SX.sym("beta")
    tau = ca.SX.sym("tau")
    theta = ca.SX.sym("theta")
    a = ca.SX.sym("a", scenario.n_ue if sur.weighted else 0)
    if parametric:
        net, data = _symbolic_net(scenario)
    else:
        net, data = _constant_net(scenario), ca.SX(0, 1)
    value = sur.build(_link(scenario, r, beta, net), t, tau, scenario, theta, a)
    z = ca.vertcat(r, t)
    if sur.structured is not None and sur.n_aux == 0 and _has_structured(scenario):
        value_s, grad, hess = sur.structured(scenario, r, beta, net)
    elif TWO_LEVEL and _two_level_pays(scenario):
        value_s, grad, hess = _two_level(scenario, sur, r, t, beta, tau, theta, a, net)
    else:
        hess, grad = ca.hessian(value, z)
        value_s = value
    ins, names = [r, t, beta, tau, theta, a], ["r", "t", "beta", "tau", "theta", "a"]
    if parametric:
        ins, names = [*ins, data], [*names, "net"]
    return StageFunctions(
        ca.Function(f"C_{objective}", ins, [value], names, ["C"]),
        ca.Function(f"dC_{objective}", ins, [value_s, grad], names, ["C", "grad"]),
        ca.Function(f"d2C_{objective}", ins, [value_s, grad, hess], names, ["C", "grad", "hess"]),
        sur.n_aux,
        int(a.numel()),
        int(data.numel()),
    )


@lru_cache(maxsize=64)
def stage_functions(scenario: Scenario, objective: str) -> StageFunctions:
    """The cached :class:`StageFunctions` of ``scenario`` and ``objective``."""
    return _build_stage(scenario, objective, parametric=False)


#: Parametric stage functions kept per process, by shape and objective.
PARAMETRIC_CACHE_SIZE = 64
_parametric: BuildCache[StageFunctions] = BuildCache(PARAMETRIC_CACHE_SIZE)


def parametric_stage_functions(scenario: Scenario, objective: str) -> StageFunctions:
    """The cached :class:`StageFunctions` of ``scenario``'s shape (:func:`shape_key`) and
    ``objective``, with the network as their last input ``net`` (:func:`network_data`).

    Built once for every network of one shape: given ``network_data(sc)``, the value
    (and, for pf, every output) is what ``stage_functions(sc, objective)`` returns, bit
    for bit (the network's constants are the same numbers, its cells a one-hot matrix
    whose empty cells add exact zeros; CasADi's AD, which sum and p5 differentiate with,
    sums the one-hot terms in another order). The network of ``scenario`` is not read.
    """
    key = (shape_key(scenario), str(objective))
    return _parametric.get(key, lambda: _build_stage(scenario, objective, parametric=True))


#: Objectives whose transcriptions are built per shape on :func:`parametric_stage_functions`.
#: pf's derivatives are written out (or, under backhaul, equal bit for bit on every network
#: tried): the parametric functions give the same numbers. sum and p5 differentiate through
#: the cells by CasADi's AD, which sums the one-hot cells' terms in another order (gradients
#: 1e-15 apart, so IPOPT's iterates drift): they keep the network in the programme.
PARAMETRIC_OBJECTIVES: frozenset[str] = frozenset({"pf"})


def shared_stage_functions(
    scenario: Scenario, objective: str, per_shape: bool = True
) -> tuple[StageFunctions, Any]:
    """The stage functions a transcription of ``scenario`` is built on, and the key of the
    programmes that share them: the shape (:func:`shape_key`, parametric functions) for
    :data:`PARAMETRIC_OBJECTIVES` when ``per_shape``, else the scenario itself (its network
    in the functions)."""
    if per_shape and objective in PARAMETRIC_OBJECTIVES:
        return parametric_stage_functions(scenario, objective), ("shape", shape_key(scenario))
    return stage_functions(scenario, objective), ("scenario", scenario)


def surrogate_function(scenario: Scenario, objective: str) -> ca.Function:
    """The per-step surrogate ``C~(r, t; beta, tau)`` of one position (SX, cached).

    Inputs: ``r`` (2,) [km], ``t`` (n_aux,) [bps/Hz], ``beta`` [1/dB], ``tau`` [bps/Hz],
    ``theta`` and ``a`` (n_weights,) (``p5`` only: 1 and zeros give the CVaR surrogate).
    Output: the scalar surrogate, in the units of the objective.
    """
    return stage_functions(scenario, objective).value
