r"""Continuous-time transcription of problem (3) as a smooth NLP in CasADi.

Decision variables are the waypoints ``r_0 .. r_N`` in **kilometres** (IPOPT is
sensitive to scaling; the flight square is about 1.2 km wide), plus ``N`` auxiliary
variables ``t_i`` [bps/Hz] for ``p5``. The objective is divided by ``K`` (per UE).

.. math::
    \max_{r, t} \sum_{i=0}^{N-1} \tilde C_\beta(r_i, t_i)
    \quad\text{s.t.}\quad r_0 = \text{start},\; r_N = \text{destination},\;
    \frac{|r_{i+1} - r_i|^2}{(V_{max}\delta)^2} - 1 \le 0,\;
    r_i \in \text{flight square}.

The endpoints and the flight square are variable bounds; the speed limit is
written squared, so that it is smooth. Optional kinematic limits (``kinematic``
structure; values ``Scenario.a_max`` and ``Scenario.turn_rate_max_deg_s``):

.. math::
    \frac{|r_{i+1} - 2 r_i + r_{i-1}|^2}{(a_{max}\delta^2)^2} - 1 \le 0, \qquad
    \cos\theta_{max}\,\bigl(\sqrt{|v_i|^2 |v_{i+1}|^2 + \epsilon^2} - \epsilon\bigr)
    - v_i \cdot v_{i+1} \le 0,

with ``v_i = (r_i - r_{i-1}) / (V_max delta)`` and ``theta_max = min(omega_max delta, pi)``
the largest heading change in one step (the smoothed product vanishes when the UAV
hovers, where the heading is undefined and any turn is allowed).

The smooth surrogate :math:`\tilde C_\beta` of the per-step objective
--------------------------------------------------------------------
The exact per-step objective (MODEL.md) is piecewise smooth in ``r``: the serving
transmitter of each UE and the cell sizes jump when the UAV's received power
crosses the UE's strongest MBS power. Since the MBS -> UE powers do not depend on
``r``, the strongest MBS ``m_k`` of UE ``k`` is fixed, and the only association that
moves is the choice between ``m_k`` and the UAV. The surrogate replaces it by a
softmax with temperature ``beta`` [1/dB] over the two candidates' received power in dB:

.. math::
    \Delta_k = P^{dB}_{uav,k}(r) - P^{dB}_{m_k,k}, \qquad
    w_k = \frac{e^{\beta P^{dB}_{uav,k}}}{e^{\beta P^{dB}_{uav,k}} + e^{\beta P^{dB}_{m_k,k}}}
        = \sigma(\beta \Delta_k),

(the full softmax over all ``M + 1`` transmitters would also blur the fixed,
r-independent ranking among the MBSs; restricting it to the two candidates is
exact in that part and has the same limit). Soft cell sizes are
``n_uav = sum_k w_k`` and ``n_m = sum_{k: m_k = m} (1 - w_k)``. With
``rho_kj = log2(1 + SIR_kj)`` (SIR of UE k if served by j: MODEL.md), the soft
rate of UE ``k`` is the mean-field round robin

.. math::
    \tilde R_k = \frac{w_k \rho_{k,uav}}{1 + n_{uav} - w_k}
               + \frac{(1 - w_k) \rho_{k,m_k}}{1 + n_{m_k} - (1 - w_k)}

(given that k is in cell j, the cell holds k and, softly, ``n_j - w_kj`` others; the
plain ``w_kj rho_kj / n_j`` would not vanish for an empty cell, since ``w_kj / n_j``
stays O(1) as every ``w_kj -> 0``), and the per-step surrogates are

* ``sum``: :math:`\sum_k \tilde R_k`;
* ``pf``: the expected log-rate under the soft association,
  :math:`\sum_k [w_k \log_{10}\rho_{k,uav} + (1 - w_k)\log_{10}\rho_{k,m_k}]
  - \sum_j n_j \log_{10} n_j`, since the exact pf is
  :math:`\sum_k \log_{10}\rho_{k,s_k} - \sum_j N_j \log_{10} N_j`;
* ``p5``: the conditional value at risk of the soft rates at level
  ``alpha = 0.05`` (Rockafellar-Uryasev), with one auxiliary variable ``t_i`` per
  step and the hinge smoothed by a softplus of temperature ``tau`` [bps/Hz]:
  :math:`t - \frac{1}{\alpha K}\sum_k \tau\,\mathrm{softplus}((t - \tilde R_k)/\tau)`.
  Maximised over ``t`` it is the mean of the lowest ``alpha K`` soft rates
  (as ``tau -> 0``): a concave function of the rates and a lower bound of the 5th
  percentile that raises exactly the lower tail the percentile measures (the usual
  tractable stand-in for a quantile). It does *not* converge to the percentile
  (CVaR <= VaR), so the pipeline ends ``p5`` with the percentile's own local model:
  with the ranks of the exact rates frozen at the current point, ``numpy.percentile``
  is ``sum_k a_k R_k`` with two nonzero weights, smooth nearby (``theta = 0``; the
  weights are parameters), solved in a trust region around that point.

Distance to the exact objective (paper network, 200 random positions, median
``|C~ - C|`` per step; ``pf`` per step is about -100, ``sum`` about 13):
``pf`` 0.66 at beta = 0.5/dB, 0.031 at 4, 2e-6 at 16, 2e-12 at 32; ``sum`` 0.17,
0.0035, 3e-7, 3e-13. The maximum decays more slowly (0.28 and 0.05 at beta = 64):
positions where some UE is within a fraction of a dB of a tie. As ``beta -> inf``,
``|w_k - 1[Delta_k > 0]| <= exp(-beta |Delta_k|)``; ``tests/test_nlp.py`` asserts the
pf error against the bound this implies and exactness once ``beta |Delta_k| >= 40``.
The CVaR of ``p5`` stays about 13 % below the percentile at any beta.
Sigmoids are evaluated as ``(1 + tanh(z/2))/2`` and cell sizes carry a 1e-300 floor
inside logarithms, so nothing overflows or divides by zero for sharp ``beta``.

The paper's other physics (issue 6)
-----------------------------------
Only the UAV -> UE power ``S_uav,k(r)`` depends on ``r``; every model enters the
surrogate through ``ln S_uav,k`` (:func:`uav_log_power`: the link model's gain
:data:`UAV_LINK_SURROGATES` plus the UAV antenna's :data:`ANTENNA_SURROGATES`), and the
soft association, cell sizes and objectives above are unchanged, except in backhaul
mode, which has its own soft state (last item; :data:`LINK_BUILDERS`).

* ``uav_link = "mixture"`` (MPLM). P.1410's ``tau_L`` is piecewise constant in the
  horizontal distance ``h``: ``tau_L(h) = 1 + sum_j Delta_j 1[h >= r_j]`` with jumps
  ``Delta_j <= 0`` at ``r_j = (j + 1) / sqrt(alpha beta)`` (316, 632, 949, 1265,
  1581 m in Table I; :func:`los_steps`, every jump the UAV can reach from the flight
  square plus one). Each step becomes a sigmoid,

  .. math::
      \tilde\tau_L = 1 + \sum_j \Delta_j\,\sigma(z_j), \qquad
      z_j = \beta\kappa\,\frac{h^2 - r_j^2}{2 r_j^2} \approx \beta\kappa\ln\frac{h}{r_j},
      \qquad \kappa = \frac{10\,\alpha_L}{\ln 10} \text{ dB/neper}:

  the temperature is tied to ``beta`` by measuring the distance to a jump in the dB by
  which the LoS term ``d^-alpha_L`` changes over it, so the blend is ``1 / beta`` dB wide
  like the association's (about ``r_j / (9.1 beta)`` m: 70 m at ``r_1`` for beta = 0.5,
  1 m at beta = 32). It is smooth in ``r`` (a polynomial in the position inside
  ``sigma``; no ``sqrt`` at ``h = 0``), stays in ``[0, 1]``, never increases with ``h``,
  and ``|tau~ - tau| <= sum_j |Delta_j| sigma(-|z_j|)``, so it converges to the step
  function as ``beta -> inf`` except on the jumps. The gain stays in the linear domain
  exactly as :func:`trajopt.channel.mplm`:
  ``ln g = -L0 ln10/10 - (alpha_L / 2) ln d^2 + ln(tau~ + (1 - tau~) d^-(alpha_N - alpha_L))``.
* ``antenna = "dipole"``. The MBS -> UE gains are constants (in the channel). The UAV's
  transmit gain towards UE ``k`` is :func:`dipole_gain_sx`, the crossed-dipole formula of
  :mod:`trajopt.antenna` in SX, smooth in the direction (``F_z^2`` is analytic in
  ``1 - |cos theta_z|``; its removable 0/0 straight down is evaluated by its series), so
  the value, gradient and Hessian are right directly above a UE too.

* ``backhaul = True`` (the UAV a two-hop AF relay, :mod:`trajopt.backhaul`). The MBS ->
  UAV powers ``S_m`` (:func:`backhaul_log_power`: TR 36.777 UMa-AV / RMa-AV, log-affine
  in ``ln d^2`` (:data:`SYMBOLIC_BACKHAUL_LINKS`), the channel's frozen shadowing, the
  dipoles at both ends) give a smooth choice of the UAV's MBS, the softmax
  ``q_m = softmax_m(beta S_m^dB)``, and the soft inverse backhaul SIR
  ``1/gamma~_bh = sum_m q_m sum_{j != m} S_j / S_m`` (0 for one MBS, so the AF forms are
  written in inverse SIRs, :data:`SOFT_AF_FORMS`). The relay decision is
  ``v_k = sigma(beta (gamma_e2e,k^dB - gamma_direct,k^dB))``; soft counts:
  ``n_rel = sum_k v_k``, ``D_m = sum_{k: m_k = m} (1 - v_k)`` direct UEs at ``m``, the UAV's
  slot ``q_m`` at ``m``, ``N~_cell(m*) = sum_m q_m (D_m + 1)``. Mean-field rates
  ``R~_k = v_k rho_e2e,k / div_rel,k + (1 - v_k) rho_dir,k / (1 + D_{m_k} + q_{m_k} - (1 - v_k))``
  with ``div_rel = 1 + n_rel - v_k`` (``default``) or ``N~_cell(m*) (1 + n_rel - v_k)``
  (``backhaul_limited``, :data:`SOFT_SHARES`); the pf surrogate is the expected log-rate,
  ``sum_k [v_k log10 rho_e2e + (1 - v_k) log10 rho_dir] - n_rel log10 n_rel
  [- n_rel log10 N~_cell(m*)] - sum_m D_m (q_m log10(D_m + 1) + (1 - q_m) log10 D_m)``, which
  is the exact pf when every ``v_k`` and ``q_m`` is 0/1.

For these models the pf Hessian is CasADi's AD of the SX value (:func:`_pf_structured`
assumes a log-affine path loss and no antenna). Distance to the exact objective, same
200 positions of the paper network, median / max ``|C~ - C|`` per step:

=================  =====  ===========  ===========  ============  ============  ============
model              obj.   beta = 0.5   4            16            32            256
=================  =====  ===========  ===========  ============  ============  ============
hata (reference)   pf     0.66 / 4.9   0.031 / 2.1  2e-6 / 0.39   2e-12 / 0.37  1e-14 / 0.21
mixture            pf     1.5 / 6.9    0.11 / 1.4   0.016 / 0.78  0.003 / 0.71  1.5e-5 / 0.15
mixture            sum    0.18 / 0.89  0.013 / 0.48 0.0017 / 0.45 3e-4 / 0.41   1.6e-6 / 0.08
dipole             pf     0.70 / 3.6   0.016 / 1.2  6e-8 / 1.2    3e-14 / 1.1   1e-14 / 0.41
dipole             sum    0.16 / 0.89  0.0015 / 0.47 3e-9 / 0.45  7e-15 / 0.42  4e-15 / 0.13
mixture + dipole   pf     1.4 / 6.8    0.14 / 2.4   0.017 / 1.0   0.0025 / 0.69 1.1e-5 / 0.46
backhaul           pf     0.89 / 3.8   0.035 / 0.74 2e-5 / 0.51   3e-10 / 0.32  1e-14 / 0.06
backhaul           sum    0.34 / 1.2   0.0038 / 0.48 2e-6 / 0.33  2e-11 / 0.18  4e-15 / 0.004
backhaul, AF exact pf     0.44 / 4.4   0.0017 / 1.3 4e-11 / 0.86  3e-14 / 0.55  1e-14 / 0.46
bh, limited share  pf     0.27 / 3.9   0.031 / 1.3  1e-5 / 0.48   4e-10 / 0.36  1e-14 / 0.06
bh, all options    pf     1.7 / 6.2    0.094 / 1.4  0.017 / 0.46  0.0028 / 0.32 9e-6 / 0.16
=================  =====  ===========  ===========  ============  ============  ============

("all options": RMa-AV with shadowing, dipoles, mixture; the max that stays at large beta
is a position with a near tie, e.g. a UE whose relayed and direct SIRs differ by 3e-5 dB.)

The mixture's median error decays more slowly than the association's: with 100 UEs and
five jumps, some UE is usually within metres of a jump, where the blend is half-way
(a jump is at most 0.9 dB of received power). ``tests/test_nlp_physics.py`` asserts the
``tau_L`` bound, a mean-value bound on ``ln S_uav``, exactness (to 1e-10) once every
sigmoid argument exceeds 40, and the monotone decrease of the median error with beta,
for every model and, in backhaul mode, every AF form and share rule.

Build once, solve many: :func:`stage_functions` (SX functions of one position and
their derivatives, per scenario and objective) and :func:`transcription` (the MX NLP
with them mapped over the ``N`` steps, per scenario, ``N``, objective and kinematic
flag) are cached; ``beta``, ``tau``, ``theta``, the ``p5`` weights and the limits are
parameters ``p``. Variables are interleaved per step, ``x = (r_0, t_0, r_1, t_1, ...,
r_N)``, so that the objective's Hessian is block diagonal. For ``pf`` the per-step
Hessian is assembled from its structure (:func:`_pf_structured`); the others use
CasADi's AD of the SX value.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.antenna import DIPOLE_PEAK_GAIN
from trajopt.channel import SPEED_OF_LIGHT, channel_for, p1410_los_probability
from trajopt.errors import TrajoptError, lookup
from trajopt.objectives import OBJECTIVES
from trajopt.scenario import Scenario

__all__ = [
    "ANTENNA_SURROGATES",
    "CVAR_ALPHA",
    "LAYOUTS",
    "LINK_BUILDERS",
    "LOS_DB_PER_NEPER",
    "SOFT_AF_FORMS",
    "SOFT_SHARES",
    "SURROGATES",
    "SYMBOLIC_BACKHAUL_LINKS",
    "SYMBOLIC_UAV_LINKS",
    "UAV_LINK_SURROGATES",
    "LosSteps",
    "ShootingTranscription",
    "Transcription",
    "dipole_gain_sx",
    "line_waypoints",
    "los_steps",
    "shooting_transcription",
    "soft_los_probability",
    "soft_uav_path_loss_db",
    "surrogate_function",
    "transcription",
    "uav_log_power",
]

#: Tail level of the CVaR surrogate of ``p5``.
CVAR_ALPHA = 0.05
#: Every constraint is ``g <= -G_MARGIN`` (relative, on squared lengths): IPOPT may end up
#: to ~1e-8 beyond a bound (``constr_viol_tol``, ``bound_relax_factor``), so the limits
#: (speed, acceleration, turn) hold exactly, not just to IPOPT's tolerance.
G_MARGIN = 1e-7
#: Smoothing of ``|v_i||v_{i+1}|`` in the turn-rate constraint (normalised speeds).
_TURN_EPS = 1e-3
#: Parameter vector layout of the NLP.
#: (followed, for ``p5``, by the ``(K, N)`` rank weights ``a``, column-major).
PARAM_NAMES: tuple[str, ...] = ("beta", "tau", "inv_step2", "inv_acc2", "cos_turn", "theta")
_LN10 = math.log(10.0)
_LN2 = math.log(2.0)
#: Added to every soft cell size so that ``log n_j`` stays finite when a cell empties.
_N_FLOOR = 1e-300
#: How the per-step functions are mapped over the steps.
_MAP_MODE = "serial"

#: A UAV -> UE path-loss model the NLP supports, written as affine in the log of the
#: squared 3D distance: ``scenario -> (c0, c1)`` with ``L = c0 + c1 ln(d^2 / m^2)`` [dB].
LogAffineLoss = Callable[[Scenario], tuple[float, float]]


def _hata_coeffs(sc: Scenario) -> tuple[float, float]:
    """Okumura-Hata suburban (:func:`trajopt.channel.hata_suburban`) with ``h_b = h_uav``."""
    log_f = math.log10(sc.carrier_mhz)
    log_hb = math.log10(sc.h_uav)
    a_hm = (1.1 * log_f - 0.7) * sc.h_ue - (1.56 * log_f - 0.8)
    slope = 44.9 - 6.55 * log_hb  # dB per decade of d [km]
    c0 = (
        69.55
        + 26.16 * log_f
        - 13.82 * log_hb
        - a_hm
        - 2.0 * math.log10(sc.carrier_mhz / 28.0) ** 2
        - 5.4
        - 3.0 * slope  # d_km = d_m / 1000
    )
    return c0, slope / (2.0 * _LN10)  # log10 d = ln(d^2) / (2 ln 10)


def _fspl_coeffs(sc: Scenario) -> tuple[float, float]:
    """Free space (:func:`trajopt.channel.fspl`): ``20 log d_m + 20 log f_MHz - 27.55``."""
    return 20.0 * math.log10(sc.carrier_mhz) - 27.55, 10.0 / _LN10


#: The UAV -> UE link models of :data:`trajopt.channel.UAV_LINKS` the surrogate supports.
SYMBOLIC_UAV_LINKS: dict[str, LogAffineLoss] = {"hata": _hata_coeffs, "fspl": _fspl_coeffs}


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
    lookup(UAV_LINK_SURROGATES, sc.uav_link, "uav_link (NLP surrogate)")
    lookup(ANTENNA_SURROGATES, sc.antenna, "antenna (NLP surrogate)")
    if sc.backhaul:
        lookup(SYMBOLIC_BACKHAUL_LINKS, sc.backhaul_model, "backhaul_model (NLP surrogate)")
        lookup(SOFT_AF_FORMS, sc.af, "af (NLP surrogate)")
        lookup(SOFT_SHARES, sc.relay_share, "relay_share (NLP surrogate)")


def _is_log_affine(sc: Scenario) -> bool:
    """Whether ``ln S_uav`` is affine in ``ln d^2`` (what :func:`_pf_structured` assumes)."""
    return sc.uav_link in SYMBOLIC_UAV_LINKS and sc.antenna == "omni" and not sc.backhaul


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


def _geometry(sc: Scenario, r_km: Any) -> _Geometry:
    dx = sc.ue[:, 0] - 1000.0 * r_km[0]
    dy = sc.ue[:, 1] - 1000.0 * r_km[1]
    h2 = dx * dx + dy * dy
    dz = float(sc.h_ue - sc.h_uav)
    return _Geometry(dx, dy, dz, h2, ca.log(h2 + dz * dz))


def _ln_gain_log_affine(sc: Scenario, geo: _Geometry, beta: Any) -> Any:
    """``ln 10^(-L/10)`` of a :data:`SYMBOLIC_UAV_LINKS` model, ``L = c0 + c1 ln d^2``."""
    c0, c1 = SYMBOLIC_UAV_LINKS[sc.uav_link](sc)
    g = _LN10 / 10.0
    return -g * c0 - (g * c1) * geo.ln_d2


#: The soft LoS probability is ``beta * LOS_DB_PER_NEPER * alpha_L`` sharp per neper of
#: horizontal distance around each jump of ``tau_L`` (see the module docstring).
LOS_DB_PER_NEPER = 10.0 / _LN10


@dataclass(frozen=True)
class LosSteps:
    """The piecewise-constant P.1410 ``tau_L`` of a scenario as jumps in ``r``.

    ``tau_L(r) = 1 + sum_j (levels[j] - levels[j-1]) 1[r >= radii[j]]`` (``levels[-1] = 1``):
    ``radii[j] = (j + 1) / sqrt(alpha beta)`` [m] is where ``m`` becomes ``j``, and
    ``levels[j]`` is ``tau_L`` for ``m = j``, for every ``j`` the UAV can reach
    from the flight square.
    """

    radii: NDArray[np.float64]
    levels: NDArray[np.float64]

    @property
    def jumps(self) -> NDArray[np.float64]:
        """``levels[j] - levels[j-1]`` (``<= 0``: ``tau_L`` never increases)."""
        return np.diff(np.concatenate([[1.0], self.levels]))


@lru_cache(maxsize=64)
def los_steps(sc: Scenario) -> LosSteps:
    """The :class:`LosSteps` of ``sc``'s UAV -> UE link (UAV anywhere in the flight square)."""
    lo, hi = sc.flight_square
    corners = np.array([[lo, lo], [lo, hi], [hi, lo], [hi, hi]], dtype=float)
    reach_km = np.max(np.linalg.norm(sc.ue[:, None, :] - corners[None], axis=2)) / 1000.0
    rate = math.sqrt(sc.los_alpha * sc.los_beta)  # [1/km]
    m_max = math.floor(reach_km * rate - 1.0) + 1  # one past the reach
    j = np.arange(max(m_max, 0) + 1, dtype=float)
    mid_m = (j + 1.5) / rate * 1000.0  # between the jumps: floor is unambiguous
    levels = p1410_los_probability(
        mid_m, sc.h_uav, sc.h_ue, sc.los_alpha, sc.los_beta, sc.los_gamma
    )
    return LosSteps((j + 1.0) / rate * 1000.0, np.asarray(levels, dtype=float))


def soft_los_probability(sc: Scenario, h2: Any, beta: Any) -> Any:
    r"""The continuous surrogate of P.1410's ``tau_L`` at squared horizontal distances ``h2``.

    .. math::
        \tilde\tau_L = 1 + \sum_j \Delta_j\,\sigma(z_j), \qquad
        z_j = \beta\,\kappa\,\frac{h^2 - r_j^2}{2 r_j^2}, \qquad
        \kappa = \frac{10\,\alpha_L}{\ln 10}\ \text{dB per neper},

    ``r_j``, ``Delta_j`` the radii and jumps of :func:`los_steps`. Works on CasADi SX/MX
    and on NumPy arrays alike (``h2`` [m^2], ``beta`` [1/dB]).
    """
    steps = los_steps(sc)
    kappa = LOS_DB_PER_NEPER * sc.alpha_los
    tau = 1.0
    tanh = ca.tanh if isinstance(h2, ca.SX | ca.MX) else np.tanh
    for r_j, jump in zip(steps.radii, steps.jumps, strict=True):
        z = (beta * kappa) * (h2 - r_j * r_j) / (2.0 * r_j * r_j)
        tau = tau + jump * (0.5 + 0.5 * tanh(0.5 * z))
    return tau


def _ln_gain_mixture(sc: Scenario, geo: _Geometry, beta: Any) -> Any:
    """``ln g`` of MPLM with the soft LoS probability, ``g`` in the linear domain.

    ``g = 10^(-L0/10) (tau d^-aL + (1 - tau) d^-aN)``, ``L0 = 20 log10(4 pi f / c)``
    (:func:`trajopt.channel.mplm`), as ``-aL/2 ln d^2 + ln(tau + (1 - tau) d^-(aN - aL))``.
    """
    l0 = 20.0 * math.log10(4.0 * math.pi * sc.carrier_mhz * 1e6 / SPEED_OF_LIGHT)
    tau = soft_los_probability(sc, geo.h2, beta)
    half_gap = 0.5 * (sc.alpha_nlos - sc.alpha_los)
    mix = tau + (1.0 - tau) * ca.exp(-half_gap * geo.ln_d2)
    return -(_LN10 / 10.0) * l0 - (0.5 * sc.alpha_los) * geo.ln_d2 + ca.log(mix)


def soft_uav_path_loss_db(
    sc: Scenario, horizontal_m: ArrayLike, beta: float
) -> NDArray[np.float64]:
    """The surrogate's UAV -> UE path loss [dB] at horizontal distances ``horizontal_m`` [m].

    ``-10 log10`` of the :data:`UAV_LINK_SURROGATES` gain of ``sc.uav_link`` at
    temperature ``beta`` [1/dB] (no antenna gain); the exact model's as ``beta -> inf``
    away from the jumps of ``tau_L``. Elementwise over ``horizontal_m`` (any shape).
    """
    h = np.asarray(horizontal_m, dtype=float)
    h2 = ca.SX.sym("h2")
    b = ca.SX.sym("beta")
    dz = float(sc.h_ue - sc.h_uav)
    geo = _Geometry(ca.sqrt(h2), ca.SX(0.0), dz, h2, ca.log(h2 + dz * dz))
    ln_g = lookup(UAV_LINK_SURROGATES, sc.uav_link, "uav_link (NLP surrogate)")(sc, geo, b)
    fun = ca.Function("loss", [h2, b], [-(10.0 / _LN10) * ln_g])
    out = fun.map(max(h.size, 1))(np.resize(h.ravel() ** 2, (1, max(h.size, 1))), float(beta))
    return np.asarray(out, dtype=float).ravel()[: h.size].reshape(h.shape)


#: ``scenario, geometry, beta -> ln`` of the UAV -> UE linear path gain ``10^(-L/10)``,
#: for every :data:`trajopt.channel.UAV_LINKS` model.
UAV_LINK_SURROGATES: dict[str, Callable[[Scenario, _Geometry, Any], Any]] = {
    "hata": _ln_gain_log_affine,
    "fspl": _ln_gain_log_affine,
    "mixture": _ln_gain_mixture,
}

#: Below this ``1 - |cos theta_z|``, ``F(theta_z)^2`` is evaluated by its series (0/0 on the axis).
_AXIS_EPS = 1e-8


def dipole_gain_sx(dx: Any, dy: Any, dz: Any) -> Any:
    r"""The crossed-dipole gain :func:`trajopt.antenna.crossed_dipole_gain` in CasADi.

    For the direction ``u = (dx, dy, dz)`` (any length, ``dz != 0``),
    ``G = 1.64 (F_z^2 + F_y^2) / 2`` with ``F^2 = cos^2(pi c / 2) / (1 - c^2)``.
    ``F_y^2 = cos^2(pi u_y / 2|u|) |u|^2 / (dx^2 + dz^2)`` has no singularity for
    ``dz != 0``. For ``F_z``, with ``eps = 1 - |c_z| = h^2 / (|u| (|u| + |dz|))``
    computed without cancellation, ``cos(pi c_z / 2) = sin(pi eps / 2)`` and
    ``1 - c_z^2 = eps (2 - eps)``: ``F_z^2 = sin^2(pi eps / 2) / (eps (2 - eps))``, an
    analytic function of ``eps`` with a removable 0/0 on the axis (straight down). Below
    :data:`_AXIS_EPS` it is evaluated as its series ``(pi^2 / 4) eps (1 - x^2 / 3) /
    (2 - eps)``, ``x = pi eps / 2`` (truncation ``O(x^4) < 1e-31``), so that the value and
    its first two derivatives are right on the axis too.
    """
    h2 = dx * dx + dy * dy
    n2 = h2 + dz * dz
    n = ca.sqrt(n2)
    c_y = dy / n
    cy = ca.cos(0.5 * math.pi * c_y)
    f_y2 = cy * cy * n2 / (dx * dx + dz * dz)
    eps = h2 / (n * (n + ca.fabs(dz)))
    near = eps < _AXIS_EPS
    safe = ca.if_else(near, 1.0, eps)  # keeps the unused branch finite
    sz = ca.sin(0.5 * math.pi * safe)
    x2 = (0.5 * math.pi * eps) ** 2
    series = (0.25 * math.pi**2) * eps * (1.0 - x2 / 3.0) / (2.0 - eps)
    f_z2 = ca.if_else(near, series, sz * sz / (safe * (2.0 - safe)))
    return (0.5 * DIPOLE_PEAK_GAIN) * (f_z2 + f_y2)


def _ln_antenna_omni(sc: Scenario, geo: _Geometry) -> Any:
    return 0.0


def _ln_antenna_dipole(sc: Scenario, geo: _Geometry) -> Any:
    return ca.log(dipole_gain_sx(geo.dx, geo.dy, geo.dz))


#: ``scenario, geometry -> ln G`` of the UAV's transmit antenna towards each UE, for every
#: :data:`trajopt.antenna.ANTENNAS` model (the MBS -> UE gains are constant, in the channel).
ANTENNA_SURROGATES: dict[str, Callable[[Scenario, _Geometry], Any]] = {
    "omni": _ln_antenna_omni,
    "dipole": _ln_antenna_dipole,
}


def uav_log_power(sc: Scenario, r_km: Any, beta: Any) -> Any:
    """``ln S_uav,k`` [ln mW] ``(K, 1)`` at the UAV position ``r_km`` (SX), soft in ``beta``.

    ``S = 10^(P_uav / 10) g(d) G(u)``: the link model's gain (:data:`UAV_LINK_SURROGATES`)
    and the UAV antenna's (:data:`ANTENNA_SURROGATES`).
    """
    _check_supported(sc)
    geo = _geometry(sc, r_km)
    ln_g = UAV_LINK_SURROGATES[sc.uav_link](sc, geo, beta)
    return (_LN10 / 10.0) * sc.p_uav_dbm + ln_g + ANTENNA_SURROGATES[sc.antenna](sc, geo)


def _direct_link(sc: Scenario, r_km: Any, beta: Any) -> _Link:
    _check_supported(sc)
    ch = channel_for(sc)
    g = _LN10 / 10.0
    if _is_log_affine(sc):
        c0, c1 = SYMBOLIC_UAV_LINKS[sc.uav_link](sc)
        ue_km = sc.ue / 1000.0
        # d2_k = 1e6 |r - u_k|^2 + dh^2 [m^2], expanded so that |r|^2 is computed once.
        r2 = 1e6 * (r_km[0] ** 2 + r_km[1] ** 2)
        const = 1e6 * np.sum(ue_km**2, axis=1) + (sc.h_uav - sc.h_ue) ** 2
        ln_d2 = ca.log(r2 + (const - 2e6 * ue_km[:, 0] * r_km[0] - 2e6 * ue_km[:, 1] * r_km[1]))
        # Delta_k = P_uav,k - P_best,k [dB], P_uav = p_uav - c0 - c1 ln d2.
        c1_ln_d2 = c1 * ln_d2
        delta_db = (sc.p_uav_dbm - c0 - 10.0 * np.log10(ch.s_best_mbs)) - c1_ln_d2
        # S_uav / S_all,mbs = exp(ln10/10 P_uav - ln S_all).
        sir_uav = ca.exp((g * (sc.p_uav_dbm - c0) - np.log(ch.s_all_mbs)) - g * c1_ln_d2)
    else:
        ln_s = uav_log_power(sc, r_km, beta)
        delta_db = ln_s / g - 10.0 * np.log10(ch.s_best_mbs)
        sir_uav = ca.exp(ln_s - np.log(ch.s_all_mbs))
    half = 0.5 * ca.tanh((0.5 * beta) * delta_db)  # sigma(z) = 1/2 + tanh(z / 2) / 2
    w, wc = 0.5 + half, 0.5 - half
    # SIR_mbs = 1 / (o + SIR_uav q).
    sir_mbs = 1.0 / (ch.s_other_mbs / ch.s_best_mbs + sir_uav * (ch.s_all_mbs / ch.s_best_mbs))
    n_cells = [ca.sum1(w)]
    n_of_ue: list[Any] = [None] * sc.n_ue
    for m in range(sc.n_mbs):
        members = [int(k) for k in np.flatnonzero(ch.best_mbs == m)]
        if not members:
            continue
        n_m = ca.sum1(wc[members])
        n_cells.append(n_m)
        for k in members:
            n_of_ue[k] = n_m
    return _Link(w, wc, ca.log1p(sir_uav), ca.log1p(sir_mbs), tuple(n_cells), ca.vertcat(*n_of_ue))


def _uma_coeffs(sc: Scenario) -> tuple[float, float]:
    """TR 36.777 UMa-AV (:func:`trajopt.channel.uma_av`): ``28 + 22 log d + 20 log f_GHz``."""
    return 28.0 + 20.0 * math.log10(sc.carrier_mhz / 1000.0), 11.0 / _LN10


def _rma_coeffs(sc: Scenario) -> tuple[float, float]:
    """TR 36.777 RMa-AV (:func:`trajopt.channel.rma_av`), ``h_UT = h_uav``."""
    slope = max(23.9 - 1.8 * math.log10(sc.h_uav), 20.0)
    c0 = 20.0 * math.log10(40.0 * math.pi * (sc.carrier_mhz / 1000.0) / 3.0)
    return c0, slope / (2.0 * _LN10)


#: The MBS -> UAV models of :data:`trajopt.channel.BACKHAUL_LINKS`, log-affine in
#: ``ln d^2``: ``scenario -> (c0, c1)``, ``L = c0 + c1 ln(d^2 / m^2)`` [dB].
SYMBOLIC_BACKHAUL_LINKS: dict[str, LogAffineLoss] = {"uma": _uma_coeffs, "rma": _rma_coeffs}


def _af_paper_soft(inv_bh: Any, inv_acc: Any) -> Any:
    return 2.0 / (inv_bh + inv_acc)


def _af_exact_soft(inv_bh: Any, inv_acc: Any) -> Any:
    return 1.0 / (inv_bh + inv_acc + inv_bh * inv_acc)


#: :data:`trajopt.backhaul.AF_FORMS` in terms of the inverse hop SIRs
#: ``(1 / gamma_bh, 1 / gamma_acc) -> gamma`` (finite for a single MBS, ``1/gamma_bh = 0``).
SOFT_AF_FORMS: dict[str, Callable[[Any, Any], Any]] = {
    "paper": _af_paper_soft,
    "exact": _af_exact_soft,
}


def _share_default_soft(n_cell_star: Any, n_rel: Any, v: Any) -> tuple[Any, Any]:
    others = 1.0 + n_rel - v
    return others, n_rel * ca.log(n_rel + _N_FLOOR)


def _share_limited_soft(n_cell_star: Any, n_rel: Any, v: Any) -> tuple[Any, Any]:
    others = 1.0 + n_rel - v
    return n_cell_star * others, n_rel * (ca.log(n_rel + _N_FLOOR) + ca.log(n_cell_star))


#: :data:`trajopt.backhaul.SHARE_RULES`, soft: ``(E[N_cell(m*)], n_relayed, v) ->
#: (divisor of each relayed UE (K,), sum over the relayed UEs of ln divisor)``.
SOFT_SHARES: dict[str, Callable[[Any, Any, Any], tuple[Any, Any]]] = {
    "default": _share_default_soft,
    "backhaul_limited": _share_limited_soft,
}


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


def backhaul_log_power(sc: Scenario, r_km: Any) -> Any:
    """``ln S_m,uav`` [ln mW] ``(M, 1)``: every MBS's power at the UAV (SX).

    ``S = 10^((P_mbs - L(d) - X_m) / 10) G(u)^2``: the TR 36.777 loss
    (:data:`SYMBOLIC_BACKHAUL_LINKS`), the frozen shadowing ``X_m`` of the channel, and the
    antennas at both ends (``G(-u) = G(u)`` for the crossed dipoles, whose pattern is even).
    """
    ch = channel_for(sc)
    c0, c1 = SYMBOLIC_BACKHAUL_LINKS[sc.backhaul_model](sc)
    dx = 1000.0 * r_km[0] - sc.mbs[:, 0]
    dy = 1000.0 * r_km[1] - sc.mbs[:, 1]
    dz = float(sc.h_uav - sc.h_mbs)
    ln_d2 = ca.log(dx * dx + dy * dy + dz * dz)
    g = _LN10 / 10.0
    out = g * (sc.p_mbs_dbm - c0 - np.asarray(ch.shadowing_db)) - (g * c1) * ln_d2
    if sc.antenna != "omni":
        out = out + 2.0 * ca.log(dipole_gain_sx(dx, dy, dz))
    return out


def _relay_link(sc: Scenario, r_km: Any, beta: Any) -> _RelayLink:
    r"""The soft relay state (module docstring, *Backhaul*)."""
    _check_supported(sc)
    ch = channel_for(sc)
    g = _LN10 / 10.0
    n_mbs = sc.n_mbs
    # The UAV's MBS: softmax over the backhaul powers in dB, temperature beta.
    ln_bh = backhaul_log_power(sc, r_km)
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
    ln_s = uav_log_power(sc, r_km, beta)
    ln_acc = ln_s - np.log(ch.s_all_mbs)
    sir_acc = ca.exp(ln_acc)
    direct = 1.0 / (ch.s_other_mbs / ch.s_best_mbs + sir_acc * (ch.s_all_mbs / ch.s_best_mbs))
    e2e = SOFT_AF_FORMS[sc.af](inv_bh, ca.exp(-ln_acc))
    v = 0.5 + 0.5 * ca.tanh((0.5 * beta / g) * (ca.log(e2e) - ca.log(direct)))
    vc = 1.0 - v
    # Soft counts: direct UEs per MBS (D_m), the UAV's slot at m* (q_m), the relayed UEs.
    n_rel = ca.sum1(v)
    n_dir_of_ue: list[Any] = [None] * sc.n_ue
    n_cell_star = 0
    ln_div = 0
    for m in range(n_mbs):
        members = [int(k) for k in np.flatnonzero(ch.best_mbs == m)]
        d_m = ca.sum1(vc[members]) if members else ca.SX(0.0)
        n_cell_star = n_cell_star + q[m] * (d_m + 1.0)
        for k in members:
            n_dir_of_ue[k] = d_m + q[m]
        # E[sum over m's direct UEs of ln N_cell(m)] = D_m [q_m ln(D_m + 1) + (1 - q_m) ln D_m].
        ln_div = ln_div + d_m * (q[m] * ca.log1p(d_m) + (1.0 - q[m]) * ca.log(d_m + _N_FLOOR))
    div_rel, ln_rel = SOFT_SHARES[sc.relay_share](n_cell_star, n_rel, v)
    div_dir = 1.0 + ca.vertcat(*n_dir_of_ue) - vc
    return _RelayLink(v, ca.log1p(e2e), ca.log1p(direct), div_rel, div_dir, ln_div + ln_rel)


#: How the soft link state of one position is built, keyed by ``Scenario.backhaul``.
LINK_BUILDERS: dict[bool, Callable[[Scenario, Any, Any], Any]] = {
    False: _direct_link,
    True: _relay_link,
}


def _link(sc: Scenario, r_km: Any, beta: Any) -> Any:
    return LINK_BUILDERS[sc.backhaul](sc, r_km, beta)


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


def _pf_structured(sc: Scenario, r_km: Any, beta: Any) -> tuple[Any, Any, Any]:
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
    value and against finite differences.
    """
    ch = channel_for(sc)
    c0, c1 = lookup(SYMBOLIC_UAV_LINKS, sc.uav_link, "uav_link (NLP surrogate)")(sc)
    k_ue = sc.n_ue
    ue_km = sc.ue / 1000.0
    # The position: l_k = ln d_k^2.
    r2 = 1e6 * (r_km[0] ** 2 + r_km[1] ** 2)
    const = 1e6 * np.sum(ue_km**2, axis=1) + (sc.h_uav - sc.h_ue) ** 2
    d2 = r2 + (const - 2e6 * ue_km[:, 0] * r_km[0] - 2e6 * ue_km[:, 1] * r_km[1])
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
    a_k = sc.p_uav_dbm - c0 - 10.0 * np.log10(ch.s_best_mbs)
    s_u = ca.exp((g * (sc.p_uav_dbm - c0) - np.log(ch.s_all_mbs)) - gam * ell)
    p_u = s_u / (1.0 + s_u)
    rho_u = ca.log1p(s_u)
    lu = ca.log(rho_u)
    lu1 = -gam * p_u / rho_u
    lu2 = (gam * gam) * p_u * (1.0 - p_u) / rho_u - lu1 * lu1
    e = s_u * (ch.s_all_mbs / ch.s_best_mbs)
    dd = ch.s_other_mbs / ch.s_best_mbs + e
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
    jx = inv_d2 * (r_km[0] - ue_km[:, 0])
    jy = inv_d2 * (r_km[1] - ue_km[:, 1])
    # Cells: the UAV's, then every MBS that is some UE's strongest.
    cells = [(list(range(k_ue)), w, 1.0)]
    for m in range(sc.n_mbs):
        members = [int(k) for k in np.flatnonzero(ch.best_mbs == m)]
        if members:
            cells.append((members, 1.0 - w[members], -1.0))
    value = ca.sum1(phi) - k_ue * math.log(_LN2) / _LN10
    dpsi_of_ue: list[Any] = [None] * k_ue
    hxx = hxy = hyy = 0
    for idx, (members, n_terms, sign) in enumerate(cells):
        n = ca.sum1(n_terms) + _N_FLOOR
        ln_n = ca.log(n)
        value = value - (n - _N_FLOOR) * ln_n / _LN10
        dpsi = (ln_n + (n - _N_FLOOR) / n) / _LN10
        ddpsi = (1.0 + _N_FLOOR / n) / (n * _LN10)  # never inf, even at n = floor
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


@dataclass(frozen=True)
class Surrogate:
    """A smooth per-step surrogate: ``n_aux`` auxiliary variables per step and its builder."""

    name: str
    n_aux: int
    build: Callable[[Any, Any, Any, Scenario, Any, Any], Any]
    description: str
    weighted: bool = False
    structured: Callable[[Scenario, Any, Any], tuple[Any, Any, Any]] | None = None


#: Registry of per-step surrogates, keyed like :data:`trajopt.objectives.OBJECTIVES`.
SURROGATES: dict[str, Surrogate] = {
    "pf": Surrogate(
        "pf",
        0,
        _sur_pf,
        "expected log-rate under the soft association",
        structured=_pf_structured,
    ),
    "sum": Surrogate("sum", 0, _sur_sum, "sum of soft round-robin rates"),
    "p5": Surrogate(
        "p5",
        1,
        _sur_p5,
        "CVaR_0.05 of the soft rates (theta = 1) or frozen-rank percentile (theta = 0)",
        weighted=True,
    ),
}
assert set(SURROGATES) == set(OBJECTIVES), "every objective needs a surrogate"


@dataclass(frozen=True, eq=False)
class StageFunctions:
    """The per-step surrogate of one position and its derivatives, SX functions.

    Each maps ``(r (2,) [km], t (n_aux,) [bps/Hz], beta [1/dB], tau [bps/Hz], theta,
    a (n_weights,))`` to

    * ``value``: ``C~`` (scalar);
    * ``gradient``: ``(C~, dC~/dz)`` with ``z = (r, t)``, ``(d,)``;
    * ``hessian``: ``(C~, dC~/dz, d2C~/dz2)``, the Hessian ``(d, d)`` dense;

    ``d = 2 + n_aux``. Built once per scenario and objective, then mapped over steps.
    """

    value: ca.Function
    gradient: ca.Function
    hessian: ca.Function
    n_aux: int
    n_weights: int


@lru_cache(maxsize=64)
def stage_functions(scenario: Scenario, objective: str) -> StageFunctions:
    """The cached :class:`StageFunctions` of ``scenario`` and ``objective``."""
    sur = lookup(SURROGATES, objective, "objective")
    r = ca.SX.sym("r", 2)
    t = ca.SX.sym("t", sur.n_aux)
    beta = ca.SX.sym("beta")
    tau = ca.SX.sym("tau")
    theta = ca.SX.sym("theta")
    a = ca.SX.sym("a", scenario.n_ue if sur.weighted else 0)
    value = sur.build(_link(scenario, r, beta), t, tau, scenario, theta, a)
    z = ca.vertcat(r, t)
    if sur.structured is not None and sur.n_aux == 0 and _is_log_affine(scenario):
        value_s, grad, hess = sur.structured(scenario, r, beta)
    else:
        hess, grad = ca.hessian(value, z)
        value_s = value
    ins, names = [r, t, beta, tau, theta, a], ["r", "t", "beta", "tau", "theta", "a"]
    return StageFunctions(
        ca.Function(f"C_{objective}", ins, [value], names, ["C"]),
        ca.Function(f"dC_{objective}", ins, [value_s, grad], names, ["C", "grad"]),
        ca.Function(f"d2C_{objective}", ins, [value_s, grad, hess], names, ["C", "grad", "hess"]),
        sur.n_aux,
        int(a.numel()),
    )


def surrogate_function(scenario: Scenario, objective: str) -> ca.Function:
    """The per-step surrogate ``C~(r, t; beta, tau)`` of one position (SX, cached).

    Inputs: ``r`` (2,) [km], ``t`` (n_aux,) [bps/Hz], ``beta`` [1/dB], ``tau`` [bps/Hz],
    ``theta`` and ``a`` (n_weights,) (``p5`` only: 1 and zeros give the CVaR surrogate).
    Output: the scalar surrogate, in the units of the objective.
    """
    return stage_functions(scenario, objective).value


def _kinematic_function() -> ca.Function:
    """``(r_prev, r, r_next, inv_acc2, cos_turn, inv_step2) -> (g_acc, g_turn)`` (SX)."""
    r0, r1, r2 = (ca.SX.sym(n, 2) for n in ("r0", "r1", "r2"))
    inv_acc2, cos_turn, inv_step2 = ca.SX.sym("ia"), ca.SX.sym("ct"), ca.SX.sym("is")
    g_acc = ca.sumsqr(r2 - 2 * r1 + r0) * inv_acc2 - 1.0
    scale = ca.sqrt(inv_step2)
    v1, v2 = (r1 - r0) * scale, (r2 - r1) * scale
    prod = ca.sqrt(ca.sumsqr(v1) * ca.sumsqr(v2) + _TURN_EPS**2) - _TURN_EPS
    g_turn = cos_turn * prod - ca.dot(v1, v2)
    return ca.Function("kin", [r0, r1, r2, inv_acc2, cos_turn, inv_step2], [g_acc, g_turn])


@dataclass(frozen=True, eq=False)
class Transcription:
    """The NLP of one structure (scenario, N, objective, kinematic), built once.

    ``x`` interleaves each step's position and auxiliaries,
    ``x = (r_0, t_0, r_1, t_1, ..., r_{N-1}, t_{N-1}, r_N)`` [km, bps/Hz], so that the
    objective's Hessian is block diagonal with dense ``d x d`` blocks, ``d = 2 + n_aux``.

    Attributes
    ----------
    nlp : dict
        CasADi NLP ``{"x", "p", "f", "g"}`` (MX); ``f`` is the *negated* surrogate
        divided by ``obj_scale`` (solvers minimise), the per-step SX value function
        mapped over the steps.
    nlp_cached : dict
        The same NLP with ``f`` read from the cached evaluation that also gives the
        gradient and the Hessian (what the solvers are built on, with ``derivatives``).
    derivatives : dict
        ``{"grad_f", "hess_lag", "hess_lag_full"}`` passed to ``nlpsol`` instead of its
        autogenerated ones (``hess_lag`` is the upper triangle IPOPT takes,
        ``hess_lag_full`` the symmetric matrix ``sqpmethod`` takes): the objective's
        value, gradient and block-diagonal Hessian come from one evaluation
        of the mapped per-step SX Hessian function, cached on ``(x, p)``
        (IPOPT asks for the gradient and the Hessian at the same point), through two
        :class:`casadi.Callback` objects; the constraints' Hessian is MX.
    derivatives_mx : dict
        The same two functions as plain MX graphs of the mapped per-step SX gradient
        and Hessian (no cache): the reference the tests compare the cached ones with.
    n_steps, n_aux, n_x, n_g : int
    n_weights : int
        ``K`` for ``p5`` (its frozen-rank weights are parameters), else 0.
    obj_scale : float
        ``K``: the objective is per UE, so that its gradients are O(1).
    lock : threading.Lock
        Held while one of its solvers runs: the solvers and the cached evaluation are
        shared, so concurrent solves of one structure (threads) take turns.
    """

    scenario: Scenario
    n_steps: int
    objective: str
    kinematic: bool
    nlp: dict[str, Any]
    nlp_cached: dict[str, Any]
    derivatives: dict[str, ca.Function]
    derivatives_mx: dict[str, ca.Function]
    callbacks: tuple[Any, ...]
    n_aux: int
    n_weights: int
    n_x: int
    n_g: int
    obj_scale: float
    f_fun: ca.Function
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    @property
    def block(self) -> int:
        """``d = 2 + n_aux``: variables per step."""
        return 2 + self.n_aux

    def pack(self, waypoints_m: ArrayLike, aux: ArrayLike | None = None) -> NDArray[np.float64]:
        """``x`` from waypoints ``(N+1, 2)`` [m] and auxiliaries ``(N, n_aux)``."""
        wp = np.asarray(waypoints_m, dtype=float)
        n = self.n_steps
        if wp.shape != (n + 1, 2):
            raise TrajoptError(f"warm start waypoints must have shape ({n + 1}, 2); got {wp.shape}")
        if not np.all(np.isfinite(wp)):
            raise TrajoptError("warm start waypoints must be finite numbers (metres)")
        z = np.zeros((n, 2 + self.n_aux))  # the direct layout (subclasses rearrange it)
        z[:, :2] = wp[:n] / 1000.0
        if self.n_aux and aux is not None:
            z[:, 2:] = np.asarray(aux, dtype=float).reshape(n, self.n_aux)
        return np.concatenate([z.ravel(), wp[n] / 1000.0])

    def unpack(self, x: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Waypoints ``(N+1, 2)`` [m] and auxiliaries ``(N, n_aux)`` from ``x``."""
        x = np.asarray(x, dtype=float).ravel()
        n = self.n_steps
        z = x[: n * self.block].reshape(n, self.block)
        wp = np.vstack([z[:, :2], x[n * self.block :][None, :]]) * 1000.0
        return wp, z[:, 2:].copy()

    def bounds(
        self,
        center_m: ArrayLike | None = None,
        radius_m: float | None = None,
        fix_aux: bool = False,
    ) -> dict[str, NDArray[np.float64]]:
        """``lbx, ubx, lbg, ubg``: the flight square, the fixed endpoints, ``g <= -G_MARGIN``.

        Parameters
        ----------
        center_m, radius_m : (N+1, 2) [m] and float [m], optional
            A trust region: each waypoint also within ``radius_m`` (per axis) of
            ``center_m`` (used by the pipeline's local restarts).
        fix_aux : bool
            Fix the auxiliaries at 0 (when the objective does not use them).
        """
        sc = self.scenario
        lo, hi = (v / 1000.0 for v in sc.flight_square)
        n, d = self.n_steps, 2 + self.n_aux  # the direct layout (subclasses rearrange it)
        lbx = np.full((n, d), -np.inf)
        ubx = np.full((n, d), np.inf)
        lbx[:, :2], ubx[:, :2] = lo, hi
        if center_m is not None and radius_m is not None:
            c = np.asarray(center_m, dtype=float)[:n] / 1000.0
            lbx[:, :2] = np.maximum(lbx[:, :2], c - radius_m / 1000.0)
            ubx[:, :2] = np.minimum(ubx[:, :2], c + radius_m / 1000.0)
        if fix_aux:
            lbx[:, 2:] = ubx[:, 2:] = 0.0
        lbx[0, :2] = ubx[0, :2] = np.asarray(sc.start) / 1000.0
        end = np.asarray(sc.destination) / 1000.0
        return {
            "lbx": np.concatenate([lbx.ravel(), end]),
            "ubx": np.concatenate([ubx.ravel(), end]),
            "lbg": np.full(self.n_g, -np.inf),
            "ubg": np.full(self.n_g, -G_MARGIN),
        }

    def params(
        self,
        beta: float,
        tau: float = 0.01,
        theta: float = 1.0,
        weights: ArrayLike | None = None,
    ) -> NDArray[np.float64]:
        """The parameter vector ``p`` of one stage (layout :data:`PARAM_NAMES`, then ``a``).

        ``theta`` and ``weights`` (``(N, K)``, the frozen-rank weights of ``p5``) only
        matter for ``p5``: ``theta = 1`` is the CVaR surrogate, ``theta = 0`` the
        weighted soft rates ``sum_k a_ik R~_k(r_i)``.
        """
        sc = self.scenario
        step = sc.v_max * sc.delta / 1000.0  # km per step
        acc = sc.a_max * sc.delta**2 / 1000.0  # km per step^2
        turn = min(math.radians(sc.turn_rate_max_deg_s) * sc.delta, math.pi)
        head = [beta, tau, 1.0 / step**2, 1.0 / acc**2, math.cos(turn), theta]
        a = np.zeros((self.n_steps, self.n_weights))
        if weights is not None and self.n_weights:
            a[:] = np.asarray(weights, dtype=float).reshape(self.n_steps, self.n_weights)
        return np.concatenate([np.asarray(head, dtype=float), a.ravel()])

    def surrogate_value(self, x: ArrayLike, p: ArrayLike) -> float:
        """``sum_{i<N} C~(r_i, t_i)`` at ``x`` for parameters ``p`` (units of the objective)."""
        return -float(self.f_fun(np.asarray(x, float), np.asarray(p, float))) * self.obj_scale


def _block_sparsity(n: int, d: int) -> ca.Sparsity:
    """Sparsity of ``blockdiag(H_0 .. H_{N-1}, 0_{2x2})`` with dense ``d x d`` blocks.

    Its nonzeros, in CasADi's column-major order, are exactly ``vec([H_0 ... H_{N-1}])``.
    """
    rows = [i * d + r for i in range(n) for c in range(d) for r in range(d)]
    cols = [i * d + c for i in range(n) for c in range(d) for r in range(d)]
    return ca.Sparsity.triplet(n * d + 2, n * d + 2, rows, cols)


def _dense(v: Any) -> NDArray[np.float64]:
    """A flat float array of a CasADi DM (``full()``, fast) or of anything array-like."""
    return v.full().ravel() if isinstance(v, ca.DM) else np.asarray(v, dtype=float).ravel()


class _SharedEvaluation:
    """One evaluation of the mapped ``(C~, grad, Hessian)`` per ``(x, p)``, cached."""

    def __init__(
        self, e_map: ca.Function, n: int, d: int, n_w: int, scale: float, sp: ca.Sparsity
    ) -> None:
        self.e_map, self.n, self.d, self.n_w, self.scale, self.sparsity = (
            e_map,
            n,
            d,
            n_w,
            scale,
            sp,
        )
        self.n_p = len(PARAM_NAMES) + n * n_w
        self._key: bytes | None = None
        self._value: tuple[float, NDArray[np.float64], NDArray[np.float64]] | None = None
        self._dm: tuple[ca.DM, ca.DM, ca.DM] | None = None
        self.n_evals = 0

    def __call__(self, x: Any, p: Any) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
        xv, pv = _dense(x), _dense(p)
        key = xv.tobytes() + pv.tobytes()
        if key != self._key or self._value is None:
            n, d = self.n, self.d
            z = xv[: n * d].reshape(n, d).T
            a = pv[len(PARAM_NAMES) :].reshape(n, self.n_w).T
            c, g, h = self.e_map(z[:2], z[2:], pv[0], pv[1], pv[5], a)
            k = -1.0 / self.scale
            f = float(np.sum(c.full())) * k
            grad = np.concatenate([g.full().T.ravel(), np.zeros(2)]) * k
            hess = h.full().T.ravel() * k
            self._value = (f, grad, hess)
            self._dm = (ca.DM(f), ca.DM(grad), ca.DM(self.sparsity, hess))
            self._key = key
            self.n_evals += 1
        return self._value

    def dm(self, x: Any, p: Any) -> tuple[ca.DM, ca.DM, ca.DM]:
        """The same as CasADi matrices ``(f, grad, Hessian)``, built once per point."""
        self(x, p)
        assert self._dm is not None
        return self._dm


class _ValueCallback(ca.Callback):
    """``(x, p) -> f`` from the shared evaluation.

    The objective IPOPT sees: at a trial point it computes the gradient and Hessian too,
    which the next iteration asks for when the point is accepted (IPOPT rarely
    backtracks on this problem), so that each iteration costs one evaluation.
    """

    def __init__(self, name: str, shared: _SharedEvaluation) -> None:
        ca.Callback.__init__(self)
        self.shared = shared
        self.n_x = shared.n * shared.d + 2
        self.construct(name, {})

    def get_n_in(self) -> int:
        return 2

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self.n_x if i == 0 else self.shared.n_p, 1)

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(1, 1)

    def eval(self, arg: list[Any]) -> list[Any]:
        return [self.shared.dm(arg[0], arg[1])[0]]

    # CasADi asks for the reverse derivative when it builds the solver's auxiliary
    # functions: the gradient in x from the same cache; none in p (``calc_lam_p`` off).
    def has_reverse(self, nadj: int) -> bool:
        return True

    def get_reverse(
        self, nadj: int, name: str, inames: list[str], onames: list[str], opts: dict[str, Any]
    ) -> ca.Function:
        x = ca.MX.sym("x", self.n_x)
        p = ca.MX.sym("p", self.shared.n_p)
        out = ca.MX.sym("out", 1, nadj)
        adj = ca.MX.sym("adj", 1, nadj)
        _, grad = self.grad_cb(x, p)
        return ca.Function(
            name, [x, p, out, adj], [grad @ adj, ca.MX(self.shared.n_p, nadj)], inames, onames
        )


class _SharedCallback(ca.Callback):
    """A callback of ``(x, p)`` answered from the shared evaluation; subclasses give outputs."""

    def __init__(self, name: str, shared: _SharedEvaluation) -> None:
        ca.Callback.__init__(self)
        self.shared = shared
        self.n_x = shared.n * shared.d + 2
        self.construct(name, {})

    def get_n_in(self) -> int:
        return 2

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self.n_x if i == 0 else self.shared.n_p, 1)


class _GradCallback(_SharedCallback):
    """``(x, p) -> (f, grad_f)`` from the shared evaluation."""

    def get_n_out(self) -> int:
        return 2

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(1, 1) if i == 0 else ca.Sparsity.dense(self.n_x, 1)

    def eval(self, arg: list[Any]) -> list[Any]:
        f, grad, _ = self.shared.dm(arg[0], arg[1])
        return [f, grad]


class _HessCallback(_SharedCallback):
    """``(x, p) -> Hessian of f`` (block diagonal) from the shared evaluation."""

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return self.shared.sparsity

    def eval(self, arg: list[Any]) -> list[Any]:
        return [self.shared.dm(arg[0], arg[1])[2]]


def _build(sc: Scenario, n: int, objective: str, kinematic: bool) -> Transcription:
    fns = stage_functions(sc, objective)
    d = 2 + fns.n_aux
    n_z = d * n
    x = ca.MX.sym("x", n_z + 2)
    n_w = fns.n_weights
    n_head = len(PARAM_NAMES)
    p = ca.MX.sym("p", n_head + n * n_w)
    beta, tau, inv_step2, inv_acc2, cos_turn, theta = ca.vertsplit(p[:n_head])
    weights = ca.reshape(p[n_head:], n_w, n) if n_w else ca.MX(0, n)
    z = ca.reshape(x[:n_z], d, n)  # column i = (r_i, t_i)
    pos = ca.horzcat(z[:2, :], x[n_z:])  # (2, N+1), column i = r_i
    aux = z[2:, :]
    scale = float(sc.n_ue)
    args = (z[:2, :], aux, beta, tau, theta, weights)
    f = -ca.sum2(fns.value.map(n, _MAP_MODE)(*args)) / scale
    c_g, grad = fns.gradient.map(n, _MAP_MODE)(*args)
    grad_f = ca.vertcat(ca.vec(grad), ca.MX(2, 1)) * (-1.0 / scale)
    _, _, hess = fns.hessian.map(n, _MAP_MODE)(*args)  # (d, d N)
    sp = _block_sparsity(n, d)
    hess_f = ca.MX(sp, ca.vec(hess)) * (-1.0 / scale)
    shared = _SharedEvaluation(fns.hessian.map(n, _MAP_MODE), n, d, n_w, scale, sp)
    grad_cb = _GradCallback(f"grad_{objective}_{n}", shared)
    value_cb = _ValueCallback(f"f_{objective}_{n}", shared)
    value_cb.grad_cb = grad_cb
    hess_cb = _HessCallback(f"hess_{objective}_{n}", shared)

    step = pos[:, 1:] - pos[:, :-1]
    g_parts = [(ca.sum1(step**2) * inv_step2 - 1.0).T]
    if kinematic and n >= 2:
        kin = _kinematic_function().map(n - 1, _MAP_MODE)
        g_acc, g_turn = kin(pos[:, :-2], pos[:, 1:-1], pos[:, 2:], inv_acc2, cos_turn, inv_step2)
        g_parts += [g_acc.T, g_turn.T]
    g = ca.vertcat(*g_parts)
    n_g = int(g.numel())
    lam_f = ca.MX.sym("lam_f")
    lam_g = ca.MX.sym("lam_g", n_g)
    hess_g, _ = ca.hessian(ca.dot(lam_g, g), x)
    ins = [x, p, lam_f, lam_g]
    hess_full = lam_f * hess_cb(x, p) + hess_g
    derivatives = {
        "grad_f": ca.Function("nlp_grad_f", [x, p], list(grad_cb(x, p))),
        "hess_lag": ca.Function("nlp_hess_l", ins, [ca.triu(hess_full)]),
        "hess_lag_full": ca.Function("nlp_hess_l", ins, [hess_full]),
    }
    derivatives_mx = {
        "grad_f": ca.Function("nlp_grad_f", [x, p], [-ca.sum2(c_g) / scale, grad_f]),
        "hess_lag": ca.Function("nlp_hess_l", ins, [ca.triu(lam_f * hess_f + hess_g)]),
    }
    return Transcription(
        scenario=sc,
        n_steps=n,
        objective=objective,
        kinematic=kinematic,
        nlp={"x": x, "p": p, "f": f, "g": g},
        nlp_cached={"x": x, "p": p, "f": value_cb(x, p), "g": g},
        derivatives=derivatives,
        derivatives_mx=derivatives_mx,
        callbacks=(shared, grad_cb, hess_cb, value_cb),
        n_aux=fns.n_aux,
        n_weights=n_w,
        n_x=int(x.numel()),
        n_g=n_g,
        obj_scale=scale,
        f_fun=ca.Function("f", [x, p], [f]),
    )


def transcription(
    scenario: Scenario, n_steps: int, objective: str, kinematic: bool = False
) -> Transcription:
    """The cached :class:`Transcription` of one structure (scenario, N, objective, kinematic)."""
    return _cached_transcription(scenario, int(n_steps), str(objective), bool(kinematic))


@lru_cache(maxsize=32)
def _cached_transcription(sc: Scenario, n: int, objective: str, kinematic: bool) -> Transcription:
    return _build(sc, n, objective, kinematic)


@dataclass(frozen=True, eq=False)
class ShootingTranscription(Transcription):
    """The same NLP in optimal-control (multiple-shooting) form, for ``fatrop``.

    States ``r_k``, controls ``u_k = (r_{k+1} - r_k, t_k)``, dynamics ``r_{k+1} = r_k +
    u_k[:2]`` as equality constraints, the speed limit a path constraint on ``u_k``:
    ``x = (r_0, u_0, r_1, u_1, ..., r_N)``, constraints ordered stage by stage (dynamics,
    then the path constraint), which is what fatrop's structure detection needs.
    Derivatives are CasADi's (no cached evaluation; ``nlp_cached`` is ``nlp``). No
    kinematic limits.
    """

    equality: tuple[bool, ...] = ()

    @property
    def block(self) -> int:
        """Variables per stage: ``r`` (2), the step (2), the auxiliaries."""
        return 4 + self.n_aux

    def pack(self, waypoints_m: ArrayLike, aux: ArrayLike | None = None) -> NDArray[np.float64]:
        x = super().pack(waypoints_m, aux)  # validates; interleaved (r_k, t_k), r_N
        n, d0 = self.n_steps, 2 + self.n_aux
        z0 = x[: n * d0].reshape(n, d0)
        wp = np.vstack([z0[:, :2], x[n * d0 :][None, :]])
        z = np.zeros((n, self.block))
        z[:, :2] = wp[:-1]
        z[:, 2:4] = np.diff(wp, axis=0)
        z[:, 4:] = z0[:, 2:]
        return np.concatenate([z.ravel(), wp[-1]])

    def unpack(self, x: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        x = np.asarray(x, dtype=float).ravel()
        n = self.n_steps
        z = x[: n * self.block].reshape(n, self.block)
        wp = np.vstack([z[:, :2], x[n * self.block :][None, :]]) * 1000.0
        return wp, z[:, 4:].copy()

    def bounds(
        self,
        center_m: ArrayLike | None = None,
        radius_m: float | None = None,
        fix_aux: bool = False,
    ) -> dict[str, NDArray[np.float64]]:
        base = super().bounds(center_m, radius_m, fix_aux)
        n, d0 = self.n_steps, 2 + self.n_aux
        out = {}
        for key in ("lbx", "ubx"):
            b0 = base[key][: n * d0].reshape(n, d0)
            b = np.full((n, self.block), -np.inf if key == "lbx" else np.inf)
            b[:, :2] = b0[:, :2]
            b[:, 4:] = b0[:, 2:]
            out[key] = np.concatenate([b.ravel(), base[key][n * d0 :]])
        eq = np.asarray(self.equality, dtype=bool)
        out["lbg"] = np.where(eq, 0.0, -np.inf)
        out["ubg"] = np.where(eq, 0.0, -G_MARGIN)
        return out


def _build_shooting(sc: Scenario, n: int, objective: str) -> ShootingTranscription:
    fns = stage_functions(sc, objective)
    n_aux, n_w = fns.n_aux, fns.n_weights
    d = 4 + n_aux
    x = ca.MX.sym("x", d * n + 2)
    n_head = len(PARAM_NAMES)
    p = ca.MX.sym("p", n_head + n * n_w)
    beta, tau, inv_step2, _, _, theta = ca.vertsplit(p[:n_head])
    weights = ca.reshape(p[n_head:], n_w, n) if n_w else ca.MX(0, n)
    z = ca.reshape(x[: d * n], d, n)
    pos = ca.horzcat(z[:2, :], x[d * n :])
    step, aux = z[2:4, :], z[4:, :]
    scale = float(sc.n_ue)
    f = -ca.sum2(fns.value.map(n, _MAP_MODE)(pos[:, :n], aux, beta, tau, theta, weights)) / scale
    g_parts, equality = [], []
    for k in range(n):
        g_parts += [pos[:, k + 1] - pos[:, k] - step[:, k], ca.sumsqr(step[:, k]) * inv_step2 - 1.0]
        equality += [True, True, False]
    g = ca.vertcat(*g_parts)
    nlp = {"x": x, "p": p, "f": f, "g": g}
    return ShootingTranscription(
        scenario=sc,
        n_steps=n,
        objective=objective,
        kinematic=False,
        nlp=nlp,
        nlp_cached=nlp,
        derivatives={},
        derivatives_mx={},
        callbacks=(),
        n_aux=n_aux,
        n_weights=n_w,
        n_x=int(x.numel()),
        n_g=int(g.numel()),
        obj_scale=scale,
        f_fun=ca.Function("f", [x, p], [f]),
        equality=tuple(equality),
    )


def shooting_transcription(
    scenario: Scenario, n_steps: int, objective: str, kinematic: bool = False
) -> ShootingTranscription:
    """The cached :class:`ShootingTranscription` (``kinematic`` must be False)."""
    if kinematic:
        raise TrajoptError(
            "kinematic limits are not available in the shooting form (solver fatrop); "
            "use solver ipopt or sqpmethod"
        )
    return _cached_shooting(scenario, int(n_steps), str(objective))


@lru_cache(maxsize=32)
def _cached_shooting(sc: Scenario, n: int, objective: str) -> ShootingTranscription:
    return _build_shooting(sc, n, objective)


#: Transcription layouts, by the name an NLP backend asks for.
LAYOUTS: dict[str, Callable[..., Transcription]] = {
    "direct": transcription,
    "shooting": shooting_transcription,
}


def line_waypoints(scenario: Scenario, n_steps: int) -> NDArray[np.float64]:
    """The straight line from start to destination flown at constant speed, ``(N+1, 2)`` [m]."""
    s = np.asarray(scenario.start, float)
    e = np.asarray(scenario.destination, float)
    return s + np.linspace(0.0, 1.0, n_steps + 1)[:, None] * (e - s)
