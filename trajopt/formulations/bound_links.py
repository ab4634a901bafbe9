r"""Interval bounds, over a box of UAV positions, on every quantity the rates depend on
(docs/bound.md, *Links over a box*).

A box is ``[x0, x1] x [y0, y1]`` [m] of horizontal UAV positions; ``boxes`` is ``(B, 4)``,
rows ``(x0, y0, x1, y1)``. For a point ``q`` (a UE, an MBS) the horizontal distance from the
box's points to ``q`` spans exactly ``[near, far]``: the box's nearest point and its farthest
corner. Every path-loss law the bound accepts is non-decreasing in the distance
(:data:`MONOTONE_UAV_LINKS`, :data:`MONOTONE_BACKHAUL`, each with its certificate), so the
received power spans ``[S(far), S(near)]`` over the box, attained at those two points; the
crossed dipoles' gain is bounded by the extremes of the two direction cosines over the box
(:data:`GAIN_BOUNDS`). From the powers follow, elementwise and monotonically:

- without backhaul, UE ``k`` is served by the UAV iff ``S_uav,k > S_best,k``: *certainly*
  when ``S_lo > S_best``, *certainly not* when ``S_hi <= S_best``, else undecided; the SIR on
  the UAV is at most ``S_hi / S_all`` and from its MBS at most ``S_best / (S_other + S_lo)``;
- with backhaul, the backhaul SIR ``gamma_bh = max_m S_m / sum_{j != m} S_j`` spans
  ``[max_m lo_m / sum_{j != m} hi_j, max_m hi_m / sum_{j != m} lo_j]``, the end-to-end SIR
  (increasing in both hops) spans ``[af(lo), af(hi)]``, the direct SIR
  ``S_best / (S_other + S_uav)`` spans its two ends, and UE ``k`` is relayed iff its
  end-to-end SIR exceeds its direct one: certainly, certainly not or undecided as above. The
  UAV's MBS ``m*`` can be ``m`` only if ``hi_m >= max_j lo_j``.

Every power bound is rounded outwards by :data:`OUTWARD_RTOL`, so that rounding in the laws
never puts a computed value outside its computed interval.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import TrajoptError
from trajopt.model.antenna import (
    ANTENNAS,
    DIPOLE_PEAK_GAIN,
    crossed_dipole_gain,
    half_wave_dipole_pattern,
)
from trajopt.model.backhaul import (
    AF_FORMS,
    SHARE_RULES,
    ShareRule,
    af_exact,
    af_paper,
    share_backhaul_limited,
    share_default,
)
from trajopt.model.channel import Channel, RelayChannel, received_power_mw
from trajopt.model.links import BACKHAUL_LINKS, UAV_LINKS, los_steps
from trajopt.model.scenario import Scenario

__all__ = [
    "GAIN_BOUNDS",
    "MONOTONE_BACKHAUL",
    "MONOTONE_UAV_LINKS",
    "OUTWARD_RTOL",
    "LinkBounds",
    "box_distances",
    "link_bounds",
    "links_refusal",
]

Array = NDArray[np.float64]
Mask = NDArray[np.bool_]

#: Relative outward rounding of every power bound: the laws are a few dozen float64
#: operations (relative rounding ~1e-14 at most), so 1e-12 keeps every computed power of a
#: point of the box inside its box's computed interval, at no visible cost to the bound.
OUTWARD_RTOL = 1e-12


def box_distances(boxes: Array, points: Array) -> tuple[Array, Array]:
    """Horizontal distances ``(near, far)`` ``(B, P)`` [m] from each box to each point.

    ``near`` is the distance from ``points[p]`` to the box's nearest point (0 inside it),
    ``far`` to its farthest corner: every point of the box lies within ``[near, far]``, and
    both ends are attained.
    """
    x0, y0, x1, y1 = (boxes[:, i, None] for i in range(4))
    px, py = points[None, :, 0], points[None, :, 1]
    gap_x = np.maximum(np.maximum(x0 - px, px - x1), 0.0)
    gap_y = np.maximum(np.maximum(y0 - py, py - y1), 0.0)
    far_x = np.maximum(np.abs(px - x0), np.abs(px - x1))
    far_y = np.maximum(np.abs(py - y0), np.abs(py - y1))
    return np.hypot(gap_x, gap_y), np.hypot(far_x, far_y)


# ----------------------------------------------------------------- monotone laws


def _hata_monotone(sc: Scenario) -> str | None:
    slope = 44.9 - 6.55 * math.log10(sc.h_uav)
    if slope > 0:
        return None
    return f"Okumura-Hata's slope 44.9 - 6.55 log h_uav is {slope:g} <= 0 at h_uav = {sc.h_uav:g} m"


def _fspl_monotone(sc: Scenario) -> str | None:
    return None  # 20 log d: increasing


def _mixture_monotone(sc: Scenario) -> str | None:
    """``g = tau d^-aL + (1 - tau) d^-aN`` is non-increasing in ``r`` when ``tau`` is, and
    ``d^-aL >= d^-aN`` (``aN >= aL`` and ``d >= 1`` m): see docs/bound.md."""
    if sc.alpha_nlos < sc.alpha_los:
        return f"alpha_nlos = {sc.alpha_nlos:g} < alpha_los = {sc.alpha_los:g}"
    if sc.h_uav - sc.h_ue < 1.0:
        return f"h_uav - h_ue = {sc.h_uav - sc.h_ue:g} m < 1 m (the mixture needs d >= 1 m)"
    levels = los_steps(sc).levels
    if np.any(np.diff(np.concatenate([[1.0], levels])) > 0):
        return "the P.1410 LoS probability rises with the distance for these parameters"
    return None


def _always_monotone(sc: Scenario) -> str | None:
    return None  # TR 36.777 LoS: 22 log d (UMa-AV), >= 20 log d (RMa-AV), shadowing constant


#: ``scenario -> None`` when the UAV -> UE law is non-increasing in the distance as the code
#: computes it (else the reason), keyed by ``Scenario.uav_link``; a law not listed is refused.
MONOTONE_UAV_LINKS: dict[str, Callable[[Scenario], str | None]] = {
    "hata": _hata_monotone,
    "fspl": _fspl_monotone,
    "mixture": _mixture_monotone,
}

#: The same for the MBS -> UAV laws, keyed by ``Scenario.backhaul_model``.
MONOTONE_BACKHAUL: dict[str, Callable[[Scenario], str | None]] = {
    "uma": _always_monotone,
    "rma": _always_monotone,
}


# ----------------------------------------------------------------- antenna gains


def _omni_bounds(near: Array, far: Array, dx: tuple[Array, Array], dy: tuple[Array, Array],
                 dz: float) -> tuple[Array, Array]:  # fmt: skip
    return np.zeros_like(near), np.zeros_like(near)


def _dipole_bounds(near: Array, far: Array, dx: tuple[Array, Array], dy: tuple[Array, Array],
                   dz: float) -> tuple[Array, Array]:  # fmt: skip
    r"""Gain bounds [dBi] of the crossed dipoles over a box.

    ``G = 1.64 (F(c_z)^2 + F(c_y)^2) / 2`` with ``F`` non-increasing in ``|c|`` (docs/bound.md),
    ``|c_z| = |dz| / d`` spanning ``[|dz| / d(far), |dz| / d(near)]`` and
    ``|c_y| = |Dy| / sqrt(Dx^2 + Dy^2 + dz^2)`` (increasing in ``|Dy|``, decreasing in
    ``|Dx|``) spanning ``[c(|Dx|max, |Dy|min), c(|Dx|min, |Dy|max)]``.
    """
    (dx_min, dx_max), (dy_min, dy_max) = dx, dy
    z2 = dz * dz
    cz_lo = abs(dz) / np.sqrt(far * far + z2)
    cz_hi = abs(dz) / np.sqrt(near * near + z2)
    cy_lo = dy_min / np.sqrt(dx_max * dx_max + dy_min * dy_min + z2)
    cy_hi = dy_max / np.sqrt(dx_min * dx_min + dy_max * dy_max + z2)

    def gain_db(cz: Array, cy: Array) -> Array:
        fz, fy = half_wave_dipole_pattern(cz), half_wave_dipole_pattern(cy)
        return 10.0 * np.log10(DIPOLE_PEAK_GAIN * 0.5 * (fz * fz + fy * fy))

    return gain_db(cz_hi, cy_hi), gain_db(cz_lo, cy_lo)


#: ``(near, far, (|dx| min, max), (|dy| min, max), dz) -> (lowest, highest)`` gain [dBi] of a
#: transmitter's antenna over a box, keyed by ``Scenario.antenna``; with the gain law it was
#: derived for, which the scenario's antenna must be.
GAIN_BOUNDS: dict[str, tuple[Callable[..., tuple[Array, Array]], object]] = {
    "omni": (_omni_bounds, None),
    "dipole": (_dipole_bounds, crossed_dipole_gain),
}


#: The end-to-end forms known to increase in both hop SIRs, and the share rules whose divisor
#: is non-decreasing in both counts: what the relay's bounds rely on.
_MONOTONE_AF = (af_paper, af_exact)
_MONOTONE_SHARES = (share_default, share_backhaul_limited)


def links_refusal(sc: Scenario) -> str | None:
    """Why the links of ``sc`` cannot be bounded over a box, or None when they can."""
    checks = [("uav_link", sc.uav_link, MONOTONE_UAV_LINKS)]
    if sc.backhaul:
        checks.append(("backhaul_model", sc.backhaul_model, MONOTONE_BACKHAUL))
    for field, name, registry in checks:
        if name not in registry:
            known = ", ".join(registry)
            return f"{field} = {name!r} has no monotonicity certificate (bounded: {known})"
        reason = registry[name](sc)
        if reason is not None:
            return f"{field} = {name!r} is not monotone in the distance: {reason}"
    entry = GAIN_BOUNDS.get(sc.antenna)
    if entry is None or ANTENNAS[sc.antenna].gain is not entry[1]:
        known = ", ".join(GAIN_BOUNDS)
        return f"antenna = {sc.antenna!r} has no gain bound over a box (bounded: {known})"
    if sc.backhaul and AF_FORMS[sc.af].exact not in _MONOTONE_AF:
        return f"af = {sc.af!r} is not a built-in form (bounded: increasing in both hops)"
    if sc.backhaul and SHARE_RULES[sc.relay_share].divisor not in _MONOTONE_SHARES:
        return f"relay_share = {sc.relay_share!r} is not a built-in rule (bounded: monotone ones)"
    return None


# ----------------------------------------------------------------- powers over boxes


def _power_bounds(
    boxes: Array, points: Array, law: Callable[[Array], Array], p_dbm: float, dz: float,
    antenna: str, both_ends: bool,
) -> tuple[Array, Array]:  # fmt: skip
    """``(lo, hi)`` ``(B, P)`` [mW]: received power at (or from) each point over each box.

    ``law(r)`` is the path loss [dB] at horizontal distance ``r`` (non-decreasing), ``dz``
    the receiver's height minus the transmitter's, the gain that of the transmitter (and
    of the receiver too with ``both_ends``, the same pattern).
    """
    near, far = box_distances(boxes, points)
    x0, y0, x1, y1 = (boxes[:, i, None] for i in range(4))
    px, py = points[None, :, 0], points[None, :, 1]
    dx = (np.maximum(np.maximum(x0 - px, px - x1), 0.0),
          np.maximum(np.abs(px - x0), np.abs(px - x1)))  # fmt: skip
    dy = (np.maximum(np.maximum(y0 - py, py - y1), 0.0),
          np.maximum(np.abs(py - y0), np.abs(py - y1)))  # fmt: skip
    g_lo, g_hi = GAIN_BOUNDS[antenna][0](near, far, dx, dy, dz)
    if both_ends:
        g_lo, g_hi = 2.0 * g_lo, 2.0 * g_hi
    hi = received_power_mw(p_dbm, law(near), g_hi) * (1.0 + OUTWARD_RTOL)
    lo = received_power_mw(p_dbm, law(far), g_lo) * (1.0 - OUTWARD_RTOL)
    return lo, hi


def uav_power_bounds(channel: Channel, boxes: Array) -> tuple[Array, Array]:
    """``(lo, hi)`` ``(B, K)`` [mW] of the power each UE receives from the UAV over each box."""
    sc = channel.scenario
    law = UAV_LINKS[sc.uav_link]
    return _power_bounds(
        boxes, sc.ue, lambda r: law(r, sc.h_uav, sc.h_ue, sc), sc.p_uav_dbm,
        sc.h_ue - sc.h_uav, sc.antenna, False,
    )  # fmt: skip


def backhaul_power_bounds(channel: RelayChannel, boxes: Array) -> tuple[Array, Array]:
    """``(lo, hi)`` ``(B, M)`` [mW] of the power the UAV receives from each MBS over each box."""
    sc = channel.scenario
    law = BACKHAUL_LINKS[sc.backhaul_model]
    shadow = channel.shadowing_db[None, :]
    return _power_bounds(
        boxes, sc.mbs, lambda r: law(r, sc.h_mbs, sc.h_uav, sc) + shadow, sc.p_mbs_dbm,
        sc.h_uav - sc.h_mbs, sc.antenna, True,
    )  # fmt: skip


# ----------------------------------------------------------------- association and SIRs


@dataclass(frozen=True, eq=False)
class LinkBounds:
    """What every UE's rate can be, over each of ``B`` boxes (docs/bound.md).

    "On the UAV" means served by the UAV (without backhaul) or relayed (with it).

    Attributes
    ----------
    uav_sir : (B, K)
        Upper bound on the SIR of each UE if it is on the UAV (end to end when relayed).
    mbs_sir : (B, K)
        Upper bound on its SIR from its strongest MBS (the UAV interfering).
    on_uav, on_mbs : (B, K) bool
        On the UAV at every point of the box; on its MBS at every point. Neither: undecided.
    group : (K,) int
        Each UE's strongest MBS.
    slot : (B, M) bool
        With backhaul, whether MBS ``m`` can be the UAV's ``m*`` somewhere in the box (the
        UAV then takes one of its round-robin slots); all False without backhaul.
    share : ShareRule or None
        The relayed UEs' divisor rule with backhaul, else None (the UAV's cell size).
    """

    uav_sir: Array
    mbs_sir: Array
    on_uav: Mask
    on_mbs: Mask
    group: NDArray[np.intp]
    slot: Mask
    share: ShareRule | None

    @property
    def undecided(self) -> Mask:
        """``(B, K)``: on the UAV at some points of the box and on its MBS at others."""
        return ~self.on_uav & ~self.on_mbs

    @property
    def n_mbs(self) -> int:
        return int(self.slot.shape[1])


def _others(s: Array) -> Array:
    """``sum_{j != m} s_j`` ``(B, M)``, from prefix and suffix sums (no cancellation)."""
    zero = np.zeros((s.shape[0], 1))
    before = np.cumsum(np.concatenate([zero, s[:, :-1]], axis=1), axis=1)
    after = np.cumsum(np.concatenate([zero, s[:, :0:-1]], axis=1), axis=1)[:, ::-1]
    return before + after


def _backhaul_sir_bounds(lo: Array, hi: Array) -> tuple[Array, Array, Mask]:
    """``(gamma_bh lo, gamma_bh hi, slot)`` over each box from the MBS powers at the UAV.

    ``gamma_bh = S_m* / sum_{j != m*} S_j = max_m S_m / sum_{j != m} S_j`` (``x / (T - x)``
    grows with ``x``); ``inf`` with one MBS. ``slot[b, m]``: ``hi_m >= max_j lo_j``.
    """
    with np.errstate(divide="ignore"):
        g_hi = np.max(hi / _others(lo), axis=1)
        g_lo = np.max(lo / _others(hi), axis=1)
    slot = hi >= lo.max(axis=1, keepdims=True)
    return g_lo, g_hi, slot


def link_bounds(channel: Channel, boxes: Array) -> LinkBounds:
    """The :class:`LinkBounds` of ``channel`` over ``boxes (B, 4)``.

    Raises
    ------
    TrajoptError
        If the scenario's links cannot be bounded (:func:`links_refusal`).
    """
    sc = channel.scenario
    reason = links_refusal(sc)
    if reason is not None:
        raise TrajoptError(f"upper bound: {reason}")
    lo, hi = uav_power_bounds(channel, boxes)
    s_best, s_other, s_all = channel.s_best_mbs, channel.s_other_mbs, channel.s_all_mbs
    mbs_sir = s_best / (s_other + lo)
    if not isinstance(channel, RelayChannel):
        return LinkBounds(
            uav_sir=hi / s_all,
            mbs_sir=mbs_sir,
            on_uav=lo > s_best,
            on_mbs=hi <= s_best,
            group=channel.best_mbs,
            slot=np.zeros((boxes.shape[0], sc.n_mbs), dtype=bool),
            share=None,
        )
    af = AF_FORMS[sc.af]
    b_lo, b_hi = backhaul_power_bounds(channel, boxes)
    g_lo, g_hi, slot = _backhaul_sir_bounds(b_lo, b_hi)
    e2e_hi = af(g_hi[:, None], hi / s_all)
    e2e_lo = af(g_lo[:, None], lo / s_all)
    direct_lo = s_best / (s_other + hi)
    return LinkBounds(
        uav_sir=e2e_hi,
        mbs_sir=mbs_sir,
        on_uav=e2e_lo > mbs_sir,
        on_mbs=e2e_hi <= direct_lo,
        group=channel.best_mbs,
        slot=slot,
        share=SHARE_RULES[sc.relay_share],
    )
