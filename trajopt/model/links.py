"""Path-loss models, one object each: the exact NumPy law, what the NLP needs (its
coefficients when the loss is affine in ``ln d``, else a smooth surrogate written against a
math namespace, NumPy's or CasADi's), its name and, for the backhaul, its validity and
shadowing. :data:`UAV_LINKS` and :data:`BACKHAUL_LINKS` are the registries the scenario
validates its names against; adding a model is one entry here (docs/model.md, *Path loss*).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import lookup
from trajopt.util.caches import cached

if TYPE_CHECKING:
    from trajopt.model.scenario import Scenario

__all__ = [
    "BACKHAUL_LINKS",
    "LOS_DB_PER_NEPER",
    "SPEED_OF_LIGHT",
    "UAV_LINKS",
    "LosSteps",
    "PathLoss",
    "PathLossModel",
    "fspl",
    "hata_suburban",
    "height_form_refusal",
    "los_steps",
    "mplm",
    "p1410_los_probability",
    "rma_av",
    "shadowing_sigma_db",
    "soft_los_probability",
    "uma_av",
    "uma_av_los_probability",
    "uma_av_mixed",
    "uma_av_nlos",
]

_LN10 = math.log(10.0)

#: Speed of light [m/s].
SPEED_OF_LIGHT = 299_792_458.0

#: A path-loss model: ``(horizontal_m, h_tx, h_rx, scenario) -> loss [dB]``,
#: elementwise over ``horizontal_m`` (any shape), heights in metres.
PathLoss = Callable[[NDArray[np.float64], float, float, "Scenario"], NDArray[np.float64]]


def _distance_3d(
    horizontal_m: NDArray[np.float64], h_tx: float, h_rx: float
) -> NDArray[np.float64]:
    return np.sqrt(np.square(horizontal_m) + (h_tx - h_rx) ** 2)


def hata_suburban(
    horizontal_m: NDArray[np.float64], h_tx: float, h_rx: float, sc: Scenario
) -> NDArray[np.float64]:
    r"""Okumura-Hata path loss, suburban correction [dB].

    .. math::
        L = 69.55 + 26.16\log f - 13.82\log h_b - a(h_m)
            + (44.9 - 6.55\log h_b)\log d - 2(\log(f/28))^2 - 5.4,

    with :math:`a(h_m) = (1.1\log f - 0.7)h_m - (1.56\log f - 0.8)`, ``f`` the
    carrier in MHz, ``d`` the 3D distance in km, ``h_b = h_tx`` and ``h_m = h_rx``
    in metres.
    """
    f = sc.carrier_mhz
    log_f = np.log10(f)
    d_km = _distance_3d(horizontal_m, h_tx, h_rx) / 1000.0
    a_hm = (1.1 * log_f - 0.7) * h_rx - (1.56 * log_f - 0.8)
    log_hb = np.log10(h_tx)
    return (
        69.55
        + 26.16 * log_f
        - 13.82 * log_hb
        - a_hm
        + (44.9 - 6.55 * log_hb) * np.log10(d_km)
        - 2.0 * np.log10(f / 28.0) ** 2
        - 5.4
    )


def fspl(
    horizontal_m: NDArray[np.float64], h_tx: float, h_rx: float, sc: Scenario
) -> NDArray[np.float64]:
    r"""Free-space path loss [dB]: :math:`20\log d_m + 20\log f_{MHz} - 27.55`."""
    d_m = _distance_3d(horizontal_m, h_tx, h_rx)
    return 20.0 * np.log10(d_m) + 20.0 * np.log10(sc.carrier_mhz) - 27.55


def p1410_los_probability(
    horizontal_m: NDArray[np.float64],
    h_tx: float,
    h_rx: float,
    alpha: float,
    beta: float,
    gamma: float,
) -> NDArray[np.float64]:
    r"""ITU-R P.1410 line-of-sight probability :math:`\tau_L` (docs/model.md, *MPLM*).

    With :math:`r` the horizontal distance in km and
    :math:`m = \lfloor r\sqrt{\alpha\beta} - 1 \rfloor`,

    .. math::
        \tau_L = \prod_{n=0}^{m}\left[1 - \exp\left(-\frac{\left(h_{tx}
            - (n + \tfrac12)(h_{tx} - h_{rx})/(m + 1)\right)^2}{2\gamma^2}\right)\right],

    and :math:`\tau_L = 1` when :math:`m < 0` (:math:`r < 1/\sqrt{\alpha\beta}`).
    Piecewise constant in ``r`` (the floor), non-increasing, in ``[0, 1]``.

    Parameters
    ----------
    horizontal_m : array_like [m]
        Horizontal distances, any shape.
    h_tx, h_rx : float [m]
        Heights of the two ends (``h_tx >= h_rx``).
    alpha : float
        Ratio of built-up land to total land (0.1).
    beta : float [1/km^2]
        Buildings per unit area (100).
    gamma : float [m]
        Rayleigh scale of the building heights (10).

    Returns
    -------
    ndarray
        ``tau_L``, the shape of ``horizontal_m``.
    """
    r_km = np.asarray(horizontal_m, dtype=float) / 1000.0
    m = np.floor(r_km * np.sqrt(alpha * beta) - 1.0).astype(np.int64)
    m_max = int(m.max(initial=-1))
    if m_max < 0:
        return np.ones_like(r_km)
    # All products at once: terms n = 0 .. m_max, with the factor 1 for n > m.
    n = np.arange(m_max + 1)
    shape = (1,) * r_km.ndim + (m_max + 1,)
    n = n.reshape(shape)
    mm = m[..., None]
    if np.ndim(h_tx):  # a height per position (altitude as a decision): beside the terms' axis
        h_tx = np.asarray(h_tx, dtype=float)[..., None]
    h = h_tx - (n + 0.5) * (h_tx - h_rx) / np.maximum(mm + 1, 1)
    terms = np.where(n <= mm, -np.expm1(-(h * h) / (2.0 * gamma * gamma)), 1.0)
    return np.prod(terms, axis=-1)


def mplm(
    horizontal_m: NDArray[np.float64], h_tx: float, h_rx: float, sc: Scenario
) -> NDArray[np.float64]:
    r"""Mixture LoS/NLoS path loss (MPLM, Azari et al.) [dB].

    .. math::
        g = \tau_L d^{-\alpha_L} + (1 - \tau_L) d^{-\alpha_N}, \qquad
        L = 20\log(4\pi f / c) - 10\log g,

    ``d`` the 3D distance in metres (free-space loss at 1 m as the intercept), ``f``
    the carrier in Hz, :math:`\tau_L` from :func:`p1410_los_probability` with the
    scenario's ``los_alpha``, ``los_beta``, ``los_gamma``, and :math:`\alpha_L`,
    :math:`\alpha_N` the scenario's ``alpha_los``, ``alpha_nlos``.
    """
    tau = p1410_los_probability(horizontal_m, h_tx, h_rx, sc.los_alpha, sc.los_beta, sc.los_gamma)
    d_m = _distance_3d(horizontal_m, h_tx, h_rx)
    g = tau * np.power(d_m, -sc.alpha_los) + (1.0 - tau) * np.power(d_m, -sc.alpha_nlos)
    f_hz = sc.carrier_mhz * 1e6
    return 20.0 * np.log10(4.0 * np.pi * f_hz / SPEED_OF_LIGHT) - 10.0 * np.log10(g)


def uma_av(
    horizontal_m: NDArray[np.float64], h_tx: float, h_rx: Any, sc: Scenario
) -> NDArray[np.float64]:
    r"""TR 36.777 Annex B UMa-AV [dB]: line of sight above ``h_UT`` = 100 m, below it the
    mean gain of its LoS and NLoS laws (:func:`uma_av_mixed`).

    :math:`L = 28.0 + 22\log d_{3D} + 20\log f_{GHz}`, ``d_3D`` in metres between
    the MBS (``h_tx``) and the UAV (``h_rx = h_UT``, a float or one height per row of
    ``horizontal_m``, as ``(P, 1)``).
    """
    d_m = _distance_3d(horizontal_m, h_tx, h_rx)
    f_ghz = sc.carrier_mhz / 1000.0
    los = 28.0 + 22.0 * np.log10(d_m) + 20.0 * np.log10(f_ghz)
    if np.all(np.asarray(h_rx) > UMA_LOS_HEIGHT):
        return los
    return np.where(
        np.asarray(h_rx) > UMA_LOS_HEIGHT, los, uma_av_mixed(horizontal_m, h_tx, h_rx, sc)
    )


#: Above this UAV height [m] the UMa-AV link is line of sight with probability 1 (Table B-1).
UMA_LOS_HEIGHT = 100.0


def uma_av_los_probability(horizontal_m: NDArray[np.float64], h_ut: Any) -> NDArray[np.float64]:
    r"""TR 36.777 Table B-1, UMa-AV, :math:`22.5 < h_{UT} \le 100` m:

    .. math::
        P_{LoS} = \begin{cases} 1 & d_{2D} \le d_1, \\
            \frac{d_1}{d_{2D}} + \exp\left(-\frac{d_{2D}}{p_1}\right)
            \left(1 - \frac{d_1}{d_{2D}}\right) & d_{2D} > d_1, \end{cases}
        \qquad p_1 = 4300 \log h_{UT} - 3800, \quad
        d_1 = \max(460 \log h_{UT} - 700,\ 18),

    ``d_2D`` the horizontal distance [m], ``p_1`` and ``d_1`` in metres.
    """
    log_h = np.log10(h_ut)
    p1 = 4300.0 * log_h - 3800.0
    d1 = np.maximum(460.0 * log_h - 700.0, 18.0)
    r = np.maximum(np.asarray(horizontal_m, dtype=float), 1e-300)  # d1 / 0 never taken
    far = d1 / r + np.exp(-r / p1) * (1.0 - d1 / r)
    return np.where(r <= d1, 1.0, far)


def uma_av_nlos(
    horizontal_m: NDArray[np.float64], h_tx: float, h_rx: Any, sc: Scenario
) -> NDArray[np.float64]:
    r"""TR 36.777 Table B-2, UMa-AV NLoS (:math:`10 < h_{UT} \le 100` m) [dB]:
    :math:`L = -17.5 + (46 - 7 \log h_{UT}) \log d_{3D} + 20 \log(40 \pi f_{GHz} / 3)`."""
    d_m = _distance_3d(horizontal_m, h_tx, h_rx)
    f_ghz = sc.carrier_mhz / 1000.0
    return (
        -17.5
        + (46.0 - 7.0 * np.log10(h_rx)) * np.log10(d_m)
        + 20.0 * np.log10(40.0 * np.pi * f_ghz / 3.0)
    )


def uma_av_mixed(
    horizontal_m: NDArray[np.float64], h_tx: float, h_rx: Any, sc: Scenario
) -> NDArray[np.float64]:
    r"""UMa-AV at :math:`22.5 < h_{UT} \le 100` m [dB]: the LoS and NLoS laws mixed in the
    linear domain by the LoS probability, as MPLM mixes its two,

    .. math::
        L = -10 \log\left(P_{LoS}\, 10^{-L_{LoS}/10} + (1 - P_{LoS})\, 10^{-L_{NLoS}/10}\right).
    """
    d_m = _distance_3d(horizontal_m, h_tx, h_rx)
    f_ghz = sc.carrier_mhz / 1000.0
    los = 28.0 + 22.0 * np.log10(d_m) + 20.0 * np.log10(f_ghz)
    p = uma_av_los_probability(horizontal_m, h_rx)
    nlos = uma_av_nlos(horizontal_m, h_tx, h_rx, sc)
    return -10.0 * np.log10(p * 10.0 ** (-los / 10.0) + (1.0 - p) * 10.0 ** (-nlos / 10.0))


def rma_av(
    horizontal_m: NDArray[np.float64], h_tx: float, h_rx: float, sc: Scenario
) -> NDArray[np.float64]:
    r"""TR 36.777 Annex B RMa-AV, line of sight (``h_UT`` above 40 m) [dB].

    :math:`L = \max(23.9 - 1.8\log h_{UT}, 20)\log d_{3D} + 20\log(40\pi f_{GHz}/3)`,
    ``d_3D`` in metres, ``h_UT = h_rx`` the UAV's height in metres.
    """
    d_m = _distance_3d(horizontal_m, h_tx, h_rx)
    f_ghz = sc.carrier_mhz / 1000.0
    slope = np.maximum(23.9 - 1.8 * np.log10(h_rx), 20.0)  # one per height with altitude
    return slope * np.log10(d_m) + 20.0 * np.log10(40.0 * np.pi * f_ghz / 3.0)


def shadowing_sigma_db(model: str, h_ut: float) -> float:
    """Table B-3 shadowing sigma [dB] of the LoS backhaul ``model`` at UAV height ``h_ut`` [m]."""
    sigma = lookup(BACKHAUL_LINKS, model, "backhaul_model").shadowing_sigma_db
    assert sigma is not None
    return sigma(float(h_ut))


def _hata_coeffs(sc: Scenario) -> tuple[float, float]:
    """Okumura-Hata suburban (:func:`trajopt.model.channel.hata_suburban`) with ``h_b = h_uav``."""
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
    """Free space (:func:`trajopt.model.channel.fspl`): ``20 log d_m + 20 log f_MHz - 27.55``."""
    return 20.0 * math.log10(sc.carrier_mhz) - 27.55, 10.0 / _LN10


def _uma_coeffs(sc: Scenario) -> tuple[float, float]:
    """TR 36.777 UMa-AV (:func:`trajopt.model.channel.uma_av`): ``28 + 22 log d + 20 log f_GHz``."""
    return 28.0 + 20.0 * math.log10(sc.carrier_mhz / 1000.0), 11.0 / _LN10


def _rma_coeffs(sc: Scenario) -> tuple[float, float]:
    """TR 36.777 RMa-AV (:func:`trajopt.model.channel.rma_av`), ``h_UT = h_uav``."""
    slope = max(23.9 - 1.8 * math.log10(sc.h_uav), 20.0)
    c0 = 20.0 * math.log10(40.0 * math.pi * (sc.carrier_mhz / 1000.0) / 3.0)
    return c0, slope / (2.0 * _LN10)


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


@cached(64, "one per scenario, as channel_for (a few arrays of the steps)")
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


def soft_los_probability(sc: Scenario, h2: Any, beta: Any, xp: Any = np) -> Any:
    r"""The continuous surrogate of P.1410's ``tau_L`` at squared horizontal distances ``h2``.

    .. math::
        \tilde\tau_L = 1 + \sum_j \Delta_j\,\sigma(z_j), \qquad
        z_j = \beta\,\kappa\,\frac{h^2 - r_j^2}{2 r_j^2}, \qquad
        \kappa = \frac{10\,\alpha_L}{\ln 10}\ \text{dB per neper},

    ``r_j``, ``Delta_j`` the radii and jumps of :func:`los_steps`. Works on CasADi SX/MX
    and on NumPy arrays alike, through the math namespace ``xp`` (``numpy``, or ``casadi``
    for SX/MX; ``h2`` [m^2], ``beta`` [1/dB]).
    """
    return _soft_steps(sc, h2, los_steps(sc).jumps, beta, xp)


def _soft_steps(sc: Scenario, h2: Any, jumps: Any, beta: Any, xp: Any) -> Any:
    """``1 + sum_j jumps[j] sigma(z_j)`` at the radii of :func:`los_steps` (the sum of
    :func:`soft_los_probability`), the jumps numbers or symbols."""
    kappa = LOS_DB_PER_NEPER * sc.alpha_los
    tau = 1.0
    for r_j, jump in zip(los_steps(sc).radii, jumps, strict=True):
        z = (beta * kappa) * (h2 - r_j * r_j) / (2.0 * r_j * r_j)
        tau = tau + jump * (0.5 + 0.5 * xp.tanh(0.5 * z))
    return tau


def _p1410_level(sc: Scenario, m: int, h_uav: Any, xp: Any) -> Any:
    """P.1410's ``tau_L`` where its floor is ``m`` (:func:`p1410_los_probability`), the UAV
    at height ``h_uav`` [m] (a number or a symbol), written with the namespace ``xp``."""
    out = 1.0
    for n in range(m + 1):
        h = h_uav - (n + 0.5) * (h_uav - sc.h_ue) / (m + 1)
        out = out * -xp.expm1(-(h * h) / (2.0 * sc.los_gamma * sc.los_gamma))
    return out


def soft_los_probability_at(sc: Scenario, h2: Any, h_uav: Any, beta: Any, xp: Any = np) -> Any:
    r""":func:`soft_los_probability` with the UAV at height ``h_uav`` [m] (a decision): the
    same sigmoids at the radii of :func:`los_steps`, which do not depend on the height, and
    the jumps :math:`\Delta_j(h) = \tau_L^{(j)}(h) - \tau_L^{(j-1)}(h)` of the levels at
    that height (:math:`\tau_L^{(-1)} = 1`)."""
    levels = [_p1410_level(sc, j, h_uav, xp) for j in range(los_steps(sc).radii.size)]
    jumps = [lv - prev for lv, prev in zip(levels, [1.0, *levels[:-1]], strict=True)]
    return _soft_steps(sc, h2, jumps, beta, xp)


def _soft_ln_gain_mixture(sc: Scenario, h2: Any, ln_d2: Any, beta: Any, xp: Any) -> Any:
    """``ln g`` of MPLM with the soft LoS probability, ``g`` in the linear domain.

    ``g = 10^(-L0/10) (tau d^-aL + (1 - tau) d^-aN)``, ``L0 = 20 log10(4 pi f / c)``
    (:func:`trajopt.model.channel.mplm`), as ``-aL/2 ln d^2 + ln(tau + (1 - tau) d^-(aN - aL))``.
    """
    return _mixture_ln_gain(sc, soft_los_probability(sc, h2, beta, xp), ln_d2, xp)


def _mixture_ln_gain(sc: Scenario, tau: Any, ln_d2: Any, xp: Any) -> Any:
    """``ln g`` of MPLM for the LoS probability ``tau`` (:func:`_soft_ln_gain_mixture`)."""
    l0 = 20.0 * math.log10(4.0 * math.pi * sc.carrier_mhz * 1e6 / SPEED_OF_LIGHT)
    half_gap = 0.5 * (sc.alpha_nlos - sc.alpha_los)
    mix = tau + (1.0 - tau) * xp.exp(-half_gap * ln_d2)
    return -(_LN10 / 10.0) * l0 - (0.5 * sc.alpha_los) * ln_d2 + xp.log(mix)


# ------------------------------------------------------- the laws at a height as a decision
# Each is ``(scenario, h2 [m^2], ln_d2 [ln m^2], h [m], beta [1/dB], xp) -> ln g``: the smooth
# ``ln 10^(-L/10)`` of its law with the UAV at height ``h`` (a symbol of the NLP), ``h2`` the
# squared horizontal and ``ln_d2`` the log of the squared 3D distance between the two ends,
# written with the namespace ``xp`` (``numpy``, or ``casadi`` for SX/MX).

_DB_TO_LN = _LN10 / 10.0  # ln g per dB of loss


def _hata_ln_gain_at(sc: Scenario, h2: Any, ln_d2: Any, h: Any, beta: Any, xp: Any) -> Any:
    """:func:`hata_suburban` with ``h_b = h``: exact at every ``beta``."""
    log_f = math.log10(sc.carrier_mhz)
    log_hb = xp.log(h) / _LN10
    a_hm = (1.1 * log_f - 0.7) * sc.h_ue - (1.56 * log_f - 0.8)
    log_d_km = ln_d2 / (2.0 * _LN10) - 3.0
    loss = (
        69.55 + 26.16 * log_f - 13.82 * log_hb - a_hm + (44.9 - 6.55 * log_hb) * log_d_km
        - 2.0 * math.log10(sc.carrier_mhz / 28.0) ** 2 - 5.4
    )  # fmt: skip
    return -_DB_TO_LN * loss


def _fspl_ln_gain_at(sc: Scenario, h2: Any, ln_d2: Any, h: Any, beta: Any, xp: Any) -> Any:
    """:func:`fspl` (the height enters through the 3D distance only): exact."""
    c0, c1 = _fspl_coeffs(sc)
    return -_DB_TO_LN * (c0 + c1 * ln_d2)


def _mixture_ln_gain_at(sc: Scenario, h2: Any, ln_d2: Any, h: Any, beta: Any, xp: Any) -> Any:
    """:func:`mplm` with the soft LoS probability at height ``h``
    (:func:`soft_los_probability_at`); the law as ``beta -> inf`` away from its jumps."""
    return _mixture_ln_gain(sc, soft_los_probability_at(sc, h2, h, beta, xp), ln_d2, xp)


#: The soft switch of UMa-AV at ``UMA_LOS_HEIGHT`` is ``beta`` times this sharp per neper of
#: height: the LoS law's 22 dB per decade of distance, per neper.
UMA_SWITCH_DB_PER_NEPER = 22.0 / _LN10
#: Horizontal distances below this [m] are taken at it in the smooth UMa-AV law (the LoS
#: probability is 1 there: ``d_1 >= 18`` m), so that ``d_1 / d_2D`` stays finite.
_UMA_MIN_RANGE_M = 1.0


def _uma_ln_gain_at(sc: Scenario, h2: Any, ln_d2: Any, h: Any, beta: Any, xp: Any) -> Any:
    r""":func:`uma_av` with ``h_UT = h``: the LoS and NLoS laws mixed in the linear domain
    by :math:`P = s + (1 - s) P_{LoS}` (:func:`uma_av_los_probability`, exact), the LoS
    switch above 100 m made soft, :math:`s = \sigma(\beta \kappa \ln(h / 100))`,
    :math:`\kappa` = :data:`UMA_SWITCH_DB_PER_NEPER`; the law as ``beta -> inf``."""
    f_ghz = sc.carrier_mhz / 1000.0
    log_d = ln_d2 / (2.0 * _LN10)
    log_h = xp.log(h) / _LN10
    los = 28.0 + 22.0 * log_d + 20.0 * math.log10(f_ghz)
    nlos = -17.5 + (46.0 - 7.0 * log_h) * log_d + 20.0 * math.log10(40.0 * math.pi * f_ghz / 3.0)
    p1 = 4300.0 * log_h - 3800.0
    d1 = xp.fmax(460.0 * log_h - 700.0, 18.0)
    r = xp.sqrt(xp.fmax(h2, _UMA_MIN_RANGE_M**2))
    p_los = xp.fmin(d1 / r + xp.exp(-r / p1) * (1.0 - d1 / r), 1.0)
    switch = 0.5 + 0.5 * xp.tanh(
        (0.5 * UMA_SWITCH_DB_PER_NEPER) * beta * xp.log(h / UMA_LOS_HEIGHT)
    )
    p = switch + (1.0 - switch) * p_los
    return -_DB_TO_LN * los + xp.log(p + (1.0 - p) * xp.exp(-_DB_TO_LN * (nlos - los)))


def _rma_ln_gain_at(sc: Scenario, h2: Any, ln_d2: Any, h: Any, beta: Any, xp: Any) -> Any:
    """:func:`rma_av` with ``h_UT = h``: exact."""
    slope = xp.fmax(23.9 - 1.8 * (xp.log(h) / _LN10), 20.0)
    c0 = 20.0 * math.log10(40.0 * math.pi * (sc.carrier_mhz / 1000.0) / 3.0)
    return -_DB_TO_LN * (slope * (ln_d2 / (2.0 * _LN10)) + c0)


#: ``(scenario, h2, ln_d2, h, beta, xp) -> ln g``: a law's smooth form at the UAV height ``h``.
HeightLnGain = Callable[["Scenario", Any, Any, Any, Any, Any], Any]


#: ``scenario -> (c0, c1)`` with ``L = c0 + c1 ln(d^2 / m^2)`` [dB]: a loss affine in ``ln d``.
LogAffine = Callable[["Scenario"], tuple[float, float]]
#: ``(scenario, h2 [m^2], ln_d2 [ln m^2], beta [1/dB], xp) -> ln g``: the smooth surrogate of
#: the linear path gain ``g = 10^(-L/10)``, written with the functions of the namespace ``xp``.
SoftLnGain = Callable[["Scenario", Any, Any, Any, Any], Any]


@dataclass(frozen=True)
class PathLossModel:
    """One path-loss model.

    Attributes
    ----------
    name : str
        Registry key (``Scenario.uav_link`` or ``Scenario.backhaul_model``).
    loss : PathLoss
        The exact law ``(horizontal_m, h_tx, h_rx, scenario) -> L`` [dB], elementwise.
    description : str
    log_affine : callable or None
        For a loss affine in ``ln d`` at the scenario's heights, its coefficients (what the
        NLP's structured derivatives use); the NLP's surrogate is then the law itself.
    soft_ln_gain : callable or None
        Otherwise, a smooth surrogate of ``ln g`` that tends to the law as ``beta -> inf``.
    los_heights : (float, float) or None
        Backhaul models: the UAV heights ``(lo, hi]`` [m] where the link is line of sight.
    shadowing_sigma_db : callable or None
        Backhaul models: the shadowing standard deviation [dB] at UAV height ``h_ut`` [m].
    heights : (float, float) or None
        The UAV heights ``[lo, hi]`` [m] its law is valid for, which a height as a decision
        (``Scenario.altitude``) must keep (None: any height).
    heights_open_below : bool
        Whether ``lo`` itself is outside (``(lo, hi]``, as TR 36.777 states its ranges).
    height_ln_gain : callable or None
        What the NLP and the SCA need when the height is a decision: the smooth ``ln g`` of
        the law with the UAV at a symbolic height, ``(scenario, h2 [m^2], ln_d2 [ln m^2],
        h [m], beta [1/dB], xp) -> ln g`` (None: they cannot take ``altitude`` on it).
    """

    name: str
    loss: PathLoss
    description: str
    log_affine: LogAffine | None = None
    soft_ln_gain: SoftLnGain | None = None
    los_heights: tuple[float, float] | None = None
    shadowing_sigma_db: Callable[[float], float] | None = None
    heights: tuple[float, float] | None = None
    heights_open_below: bool = False
    height_ln_gain: HeightLnGain | None = None

    def __call__(
        self, horizontal_m: NDArray[np.float64], h_tx: float, h_rx: float, sc: Scenario
    ) -> NDArray[np.float64]:
        return self.loss(horizontal_m, h_tx, h_rx, sc)

    @property
    def altitude_smooth(self) -> bool:
        """Whether the NLP has a form of it at a height that is a decision."""
        return self.height_ln_gain is not None

    @property
    def smooth(self) -> bool:
        """Whether the NLP has a form of it (coefficients or a surrogate)."""
        return self.log_affine is not None or self.soft_ln_gain is not None


#: Registry of UAV -> UE path-loss models, keyed by ``Scenario.uav_link``.
UAV_LINKS: dict[str, PathLossModel] = {
    m.name: m
    for m in (
        PathLossModel(
            "hata",
            hata_suburban,
            "Okumura-Hata suburban",
            log_affine=_hata_coeffs,
            heights=(30.0, 200.0),
            height_ln_gain=_hata_ln_gain_at,
        ),
        PathLossModel(
            "fspl",
            fspl,
            "free space",
            log_affine=_fspl_coeffs,
            height_ln_gain=_fspl_ln_gain_at,
        ),
        PathLossModel(
            "mixture",
            mplm,
            "LoS/NLoS mixture with the ITU-R P.1410 LoS probability (MPLM)",
            soft_ln_gain=_soft_ln_gain_mixture,
            height_ln_gain=_mixture_ln_gain_at,
        ),
    )
}

#: Registry of MBS -> UAV (backhaul) path-loss models, keyed by ``Scenario.backhaul_model``,
#: called as ``loss(horizontal_m, h_mbs, h_uav, scenario)``. Heights: TR 36.777 Table B-1
#: (LoS with probability 1; only the LoS formulas are modelled). Shadowing: Table B-3, LoS
#: rows (at h_UT = 120 m: UMa-AV 2.10 dB, RMa-AV 2.42 dB).
BACKHAUL_LINKS: dict[str, PathLossModel] = {
    m.name: m
    for m in (
        PathLossModel(
            "uma",
            uma_av,
            "TR 36.777 UMa-AV (line of sight above 100 m, LoS/NLoS mixed below)",
            log_affine=_uma_coeffs,
            los_heights=(100.0, 300.0),
            shadowing_sigma_db=lambda h_ut: 4.64 * float(np.exp(-0.0066 * h_ut)),
            heights=(22.5, 300.0),
            heights_open_below=True,
            height_ln_gain=_uma_ln_gain_at,
        ),
        PathLossModel(
            "rma",
            rma_av,
            "TR 36.777 RMa-AV, line of sight",
            log_affine=_rma_coeffs,
            los_heights=(40.0, 300.0),
            shadowing_sigma_db=lambda h_ut: 4.2 * float(np.exp(-0.0046 * h_ut)),
            heights=(40.0, 300.0),
            heights_open_below=True,
            height_ln_gain=_rma_ln_gain_at,
        ),
    )
}


def height_form_refusal(sc: Scenario) -> str | None:
    """What of ``sc``'s links has no smooth form at a height that is a decision
    (:attr:`PathLossModel.height_ln_gain`), in a few words; None when every one has one."""
    if not UAV_LINKS[sc.uav_link].altitude_smooth:
        return f"uav_link {sc.uav_link!r} with altitude (no smooth form at a height)"
    if sc.backhaul and not BACKHAUL_LINKS[sc.backhaul_model].altitude_smooth:
        return f"backhaul_model {sc.backhaul_model!r} with altitude (no smooth form at a height)"
    return None
