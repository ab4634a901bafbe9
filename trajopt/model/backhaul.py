"""The UAV as a two-hop amplify-and-forward relay (docs/model.md, *Backhaul*).

Pure, vectorised functions of received powers; :class:`trajopt.model.channel.RelayChannel`
feeds them from the path-loss models. Shapes: ``P`` UAV positions, ``K`` UEs,
``M`` MBSs; powers in mW.

- The UAV's MBS ``m*`` is the MBS of largest power at the UAV (lowest index on
  ties); ``gamma_bh = S_{m*,uav} / sum_{j != m*} S_{j,uav}`` (MBSs only; ``inf``
  with a single MBS).
- Access link: ``gamma_acc,k = S_{uav,k} / sum_m S_{m,k}``.
- End to end: :data:`AF_FORMS` (the paper's ``2 a b / (a + b)`` or the exact
  ``a b / (a + b + 1)``).
- Direct SIR from the strongest MBS ``m``: ``S_mk / (sum_{j != m} S_jk + S_{uav,k})``.
  UE ``k`` is relayed iff its end-to-end SIR exceeds its direct SIR (strictly).
- Shares: the UAV takes one round-robin slot of ``m*`` (counted in ``N_cell(m*)``
  whether or not it relays anyone); a relayed UE's divisor is given by
  :data:`SHARE_RULES` (``N_relayed``, or ``N_cell(m*) N_relayed``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "AF_FORMS",
    "SHARE_RULES",
    "AfForm",
    "RelayState",
    "ShareRule",
    "af_exact",
    "af_paper",
    "backhaul_sir",
    "relay_state",
    "share_backhaul_limited",
    "share_default",
]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class AfForm:
    """An end-to-end SIR form of the AF relay, exact and as the NLP needs it.

    Attributes
    ----------
    name : str
        Registry key (``Scenario.af``).
    exact : callable
        ``(gamma_bh, gamma_acc) -> gamma`` (broadcasting), NumPy.
    soft : callable
        The same in the inverse hop SIRs, ``(1 / gamma_bh, 1 / gamma_acc) -> gamma``, plain
        arithmetic (finite for a single MBS, ``1 / gamma_bh = 0``), for symbolic arguments.
    description : str
    """

    name: str
    exact: Callable[[Array, Array], Array]
    soft: Callable[[Any, Any], Any]
    description: str

    def __call__(self, gamma_bh: Array, gamma_acc: Array) -> Array:
        return self.exact(gamma_bh, gamma_acc)


@dataclass(frozen=True)
class ShareRule:
    """How the relayed UEs share the UAV, exact and as the NLP needs it.

    Attributes
    ----------
    name : str
        Registry key (``Scenario.relay_share``).
    divisor : callable
        ``(n_cell_mstar, n_relayed) -> divisor`` of a relayed UE's rate (broadcasting).
    soft : callable
        ``(E[N_cell(m*)], n_relayed, v, safe_log) -> (divisor of each relayed UE, sum over
        the relayed UEs of ln divisor)`` with soft counts, ``safe_log`` the caller's ``ln``
        (floored so that an empty cell stays finite).
    description : str
    """

    name: str
    divisor: Callable[[NDArray[np.int64], NDArray[np.int64]], NDArray[np.int64]]
    soft: Callable[[Any, Any, Any, Callable[[Any], Any]], tuple[Any, Any]]
    description: str

    def __call__(
        self, n_cell_mstar: NDArray[np.int64], n_relayed: NDArray[np.int64]
    ) -> NDArray[np.int64]:
        return self.divisor(n_cell_mstar, n_relayed)


def af_paper(gamma_bh: Array, gamma_acc: Array) -> Array:
    r"""The paper's end-to-end SIR, twice the harmonic mean halved:
    :math:`\gamma = 2\gamma_{bh}\gamma_{acc} / (\gamma_{bh} + \gamma_{acc})`.

    Computed as :math:`2 / (1/\gamma_{bh} + 1/\gamma_{acc})`, which also holds for
    :math:`\gamma_{bh} = \infty` (a single MBS: no backhaul interference), where it is
    :math:`2\gamma_{acc}`. Never above twice the weaker hop.
    """
    with np.errstate(divide="ignore"):
        return 2.0 / (1.0 / gamma_bh + 1.0 / gamma_acc)


def af_exact(gamma_bh: Array, gamma_acc: Array) -> Array:
    r"""The exact variable-gain AF SIR
    :math:`\gamma = \gamma_{bh}\gamma_{acc} / (\gamma_{bh} + \gamma_{acc} + 1)`.

    Computed as :math:`1 / (1/\gamma_{bh} + 1/\gamma_{acc} + 1/(\gamma_{bh}\gamma_{acc}))`
    (valid for :math:`\gamma_{bh} = \infty`, where it is :math:`\gamma_{acc}`).
    Never above the weaker hop.
    """
    with np.errstate(divide="ignore"):
        inv_bh = 1.0 / gamma_bh
        inv_acc = 1.0 / gamma_acc
        return 1.0 / (inv_bh + inv_acc + inv_bh * inv_acc)


#: Registry of end-to-end SIR forms, keyed by ``Scenario.af``.
AF_FORMS: dict[str, AfForm] = {
    f.name: f
    for f in (
        AfForm("paper", af_paper, lambda ib, ia: 2.0 / (ib + ia), "the paper's 2 a b / (a + b)"),
        AfForm(
            "exact",
            af_exact,
            lambda ib, ia: 1.0 / (ib + ia + ib * ia),
            "variable-gain AF, a b / (a + b + 1)",
        ),
    )
}


def share_default(
    n_cell_mstar: NDArray[np.int64], n_relayed: NDArray[np.int64]
) -> NDArray[np.int64]:
    """The relayed UEs share the UAV's time in round robin: divisor ``N_relayed``."""
    return np.broadcast_to(n_relayed, np.broadcast_shapes(n_cell_mstar.shape, n_relayed.shape))


def share_backhaul_limited(
    n_cell_mstar: NDArray[np.int64], n_relayed: NDArray[np.int64]
) -> NDArray[np.int64]:
    """The UAV relays only during its slot at ``m*``: divisor ``N_cell(m*) N_relayed``."""
    return n_cell_mstar * n_relayed


def _soft_default(n_cell_star: Any, n_rel: Any, v: Any, log: Callable[[Any], Any]) -> Any:
    return 1.0 + n_rel - v, n_rel * log(n_rel)


def _soft_limited(n_cell_star: Any, n_rel: Any, v: Any, log: Callable[[Any], Any]) -> Any:
    return n_cell_star * (1.0 + n_rel - v), n_rel * (log(n_rel) + log(n_cell_star))


#: Registry of relay share rules, keyed by ``Scenario.relay_share``. Softly, a relayed UE
#: shares with ``1 + n_relayed - v`` (itself and, softly, the others) as in the cells.
SHARE_RULES: dict[str, ShareRule] = {
    r.name: r
    for r in (
        ShareRule("default", share_default, _soft_default, "round robin among the relayed"),
        ShareRule(
            "backhaul_limited",
            share_backhaul_limited,
            _soft_limited,
            "relayed only during the UAV's slot at m*",
        ),
    )
}


def backhaul_sir(s_bh: Array) -> tuple[NDArray[np.intp], Array]:
    """The UAV's MBS and the backhaul SIR from the MBS powers at the UAV.

    Parameters
    ----------
    s_bh : (P, M) [mW]
        Power received at the UAV from each MBS, for each UAV position.

    Returns
    -------
    m_star : (P,) int
        The strongest MBS (lowest index on ties).
    gamma_bh : (P,)
        ``S_{m*} / sum_{j != m*} S_j``; ``inf`` when ``M = 1``.
    """
    p = np.arange(s_bh.shape[0])
    m_star = np.argmax(s_bh, axis=1)
    s_star = s_bh[p, m_star]
    others = s_bh.copy()
    others[p, m_star] = 0.0  # summed without cancellation
    with np.errstate(divide="ignore"):
        gamma_bh = s_star / others.sum(axis=1)
    return m_star, gamma_bh


@dataclass(frozen=True, eq=False)
class RelayState:
    """Association and rates of every UE in backhaul mode, for ``P`` UAV positions.

    Attributes
    ----------
    m_star : (P,) int
        The UAV's MBS.
    gamma_bh : (P,)
        Backhaul SIR.
    gamma_acc : (P, K)
        Access-link SIR ``S_uav,k / sum_m S_mk``.
    gamma_e2e : (P, K)
        End-to-end SIR through the relay.
    direct : (P, K)
        Direct SIR from the strongest MBS, the UAV interfering.
    relayed : (P, K) bool
        Whether each UE is relayed (``gamma_e2e > direct``).
    serving : (P, K) int
        ``best_mbs[k]`` for a direct UE, ``M`` for a relayed one.
    sir : (P, K)
        The SIR each UE gets (``gamma_e2e`` if relayed, else ``direct``).
    divisor : (P, K) int
        The round-robin divisor of each UE's rate: ``N_cell`` of its MBS (with the
        UAV's slot at ``m*``) if direct, the share rule's divisor if relayed.
    n_relayed : (P,) int
    """

    m_star: NDArray[np.intp]
    gamma_bh: Array
    gamma_acc: Array
    gamma_e2e: Array
    direct: Array
    relayed: NDArray[np.bool_]
    serving: NDArray[np.intp]
    sir: Array
    divisor: NDArray[np.int64]
    n_relayed: NDArray[np.int64]

    @property
    def rates(self) -> Array:
        """``log2(1 + sir) / divisor`` [bps/Hz], ``(P, K)``."""
        return np.log2(1.0 + self.sir) / self.divisor


def relay_state(
    s_bh: Array,
    s_uav: Array,
    best_mbs: NDArray[np.intp],
    s_best_mbs: Array,
    s_other_mbs: Array,
    s_all_mbs: Array,
    af: AfForm,
    share: ShareRule,
) -> RelayState:
    """Relay association, SIRs and round-robin divisors (see the module docstring).

    Parameters
    ----------
    s_bh : (P, M) [mW]
        MBS -> UAV powers (3GPP link, antennas at both ends, shadowing).
    s_uav : (P, K) [mW]
        UAV -> UE powers.
    best_mbs : (K,) int
        Each UE's strongest MBS.
    s_best_mbs, s_other_mbs, s_all_mbs : (K,) [mW]
        Power from the strongest MBS, from the others, and from all MBSs at each UE.
    af
        End-to-end SIR form (an entry of :data:`AF_FORMS`).
    share
        Share rule (an entry of :data:`SHARE_RULES`).
    """
    n_pos, n_mbs = s_bh.shape
    m_star, gamma_bh = backhaul_sir(s_bh)
    gamma_acc = s_uav / s_all_mbs
    gamma_e2e = af(gamma_bh[:, None], gamma_acc)
    direct = s_best_mbs / (s_other_mbs + s_uav)
    relayed = gamma_e2e > direct
    serving = np.where(relayed, n_mbs, best_mbs)
    sir = np.where(relayed, gamma_e2e, direct)
    # Cell sizes: direct UEs per MBS (column M collects the relayed ones), plus the UAV's slot.
    flat = serving + (n_mbs + 1) * np.arange(n_pos)[:, None]
    counts = np.bincount(flat.ravel(), minlength=n_pos * (n_mbs + 1)).reshape(n_pos, n_mbs + 1)
    counts[np.arange(n_pos), m_star] += 1
    n_relayed = counts[:, n_mbs]
    n_cell_mstar = counts[np.arange(n_pos), m_star]
    relay_div = share(n_cell_mstar, n_relayed)[:, None]
    direct_div = np.take_along_axis(counts, np.where(relayed, 0, serving), axis=1)
    divisor = np.where(relayed, relay_div, direct_div)
    return RelayState(
        m_star=m_star,
        gamma_bh=gamma_bh,
        gamma_acc=gamma_acc,
        gamma_e2e=gamma_e2e,
        direct=direct,
        relayed=relayed,
        serving=serving,
        sir=sir,
        divisor=divisor,
        n_relayed=n_relayed,
    )
