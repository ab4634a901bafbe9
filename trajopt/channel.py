"""Path loss, received power, association, SIR and round-robin rates (MODEL.md).

Every function here is vectorised with NumPy over UAV positions, UEs and
transmitters. The one entry point solvers use is :class:`Channel`, built once per
scenario: it precomputes the MBS -> UE part, which does not depend on the UAV,
and then gives the ``(P, K)`` rate matrix for any ``(P, 2)`` array of UAV
positions with :meth:`Channel.rates`.

Conventions (MODEL.md): ``log`` is base 10; Hata and FSPL take the carrier in
MHz; distances are 3D unless called horizontal; no thermal noise (interference
limited); the UAV always transmits; ties in association go to the lowest index,
MBSs before the UAV.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import lookup
from trajopt.scenario import UAV_LINK_NAMES, Scenario

__all__ = [
    "UAV_LINKS",
    "Channel",
    "PathLoss",
    "channel_for",
    "fspl",
    "hata_suburban",
    "rate_matrix",
    "received_power_mw",
]

#: A path-loss model: ``(horizontal_m, h_tx, h_rx, scenario) -> loss [dB]``,
#: elementwise over ``horizontal_m`` (any shape), heights in metres.
PathLoss = Callable[[NDArray[np.float64], float, float, Scenario], NDArray[np.float64]]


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


#: Registry of UAV -> UE path-loss models, keyed by ``Scenario.uav_link``.
UAV_LINKS: dict[str, PathLoss] = {"hata": hata_suburban, "fspl": fspl}
assert set(UAV_LINKS) == set(UAV_LINK_NAMES), "scenario and channel disagree on link names"


def received_power_mw(
    p_dbm: float, loss_db: ArrayLike, gain_dbi: ArrayLike = 0.0
) -> NDArray[np.float64]:
    """Received power ``S = 10^((P - L + G) / 10)`` [mW]."""
    return np.power(10.0, (p_dbm - np.asarray(loss_db) + np.asarray(gain_dbi)) / 10.0)


def _horizontal(points: NDArray[np.float64], sites: NDArray[np.float64]) -> NDArray[np.float64]:
    """Horizontal distances ``(P, S)`` between ``points (P, 2)`` and ``sites (S, 2)``."""
    diff = points[:, None, :] - sites[None, :, :]
    return np.sqrt(np.einsum("psc,psc->ps", diff, diff))


class Channel:
    """The downlink of one scenario, with its UAV-independent part precomputed.

    Parameters
    ----------
    scenario
        The scenario; its ``uav_link`` picks the UAV -> UE model from :data:`UAV_LINKS`.

    Attributes
    ----------
    s_mbs : (K, M) [mW]
        Power received by each UE from each MBS.
    best_mbs : (K,) int
        Index of each UE's strongest MBS (lowest index on ties).
    """

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self._uav_loss = lookup(UAV_LINKS, scenario.uav_link, "uav_link")
        sc = scenario
        d_mbs = _horizontal(sc.ue, sc.mbs)  # (K, M)
        self.s_mbs = received_power_mw(sc.p_mbs_dbm, hata_suburban(d_mbs, sc.h_mbs, sc.h_ue, sc))
        k = np.arange(sc.n_ue)
        self.best_mbs = np.argmax(self.s_mbs, axis=1)
        self.s_best_mbs = self.s_mbs[k, self.best_mbs]
        # Sum over the other MBSs, computed without cancellation (MBS powers span decades).
        others = self.s_mbs.copy()
        others[k, self.best_mbs] = 0.0
        self.s_other_mbs = others.sum(axis=1)
        self.s_all_mbs = self.s_mbs.sum(axis=1)
        for a in (self.s_mbs, self.best_mbs, self.s_best_mbs, self.s_other_mbs, self.s_all_mbs):
            a.setflags(write=False)

    @property
    def n_transmitters(self) -> int:
        """M + 1: every MBS and the UAV (index M)."""
        return self.scenario.n_mbs + 1

    def uav_power(self, positions: ArrayLike) -> NDArray[np.float64]:
        """Power received by every UE from the UAV at each position, ``(P, K)`` [mW]."""
        sc = self.scenario
        pos = _as_positions(positions)
        loss = self._uav_loss(_horizontal(pos, sc.ue), sc.h_uav, sc.h_ue, sc)
        return received_power_mw(sc.p_uav_dbm, loss)

    def link_state(
        self, positions: ArrayLike
    ) -> tuple[NDArray[np.intp], NDArray[np.float64], NDArray[np.int64]]:
        """Association, SIR and cell sizes for UAV positions ``(P, 2)``.

        Returns
        -------
        serving : (P, K) int
            Serving transmitter of each UE: ``0 .. M-1`` an MBS, ``M`` the UAV.
        sir : (P, K)
            ``S_ki / sum_{j != i} S_kj`` of each UE from its serving transmitter.
        n_cell : (P, K) int
            Number of UEs served by the same transmitter as each UE.
        """
        s_uav = self.uav_power(positions)  # (P, K)
        by_uav = s_uav > self.s_best_mbs  # ties go to the MBS
        sir = np.where(
            by_uav,
            s_uav / self.s_all_mbs,
            self.s_best_mbs / (self.s_other_mbs + s_uav),
        )
        m = self.scenario.n_mbs
        serving = np.where(by_uav, m, self.best_mbs)
        n_pos = serving.shape[0]
        flat = serving + (m + 1) * np.arange(n_pos)[:, None]
        counts = np.bincount(flat.ravel(), minlength=n_pos * (m + 1)).reshape(n_pos, m + 1)
        n_cell = np.take_along_axis(counts, serving, axis=1)
        return serving, sir, n_cell

    def rates(self, positions: ArrayLike) -> NDArray[np.float64]:
        """Round-robin rates ``R_k = log2(1 + SIR_k) / N_cell`` [bps/Hz], ``(P, K)``."""
        _, sir, n_cell = self.link_state(positions)
        return np.log2(1.0 + sir) / n_cell


def _as_positions(positions: ArrayLike) -> NDArray[np.float64]:
    pos = np.asarray(positions, dtype=float)
    if pos.ndim == 1:
        pos = pos[None, :]
    if pos.ndim != 2 or pos.shape[1] != 2:
        raise ValueError(f"UAV positions must have shape (P, 2); got {pos.shape}")
    return pos


@lru_cache(maxsize=64)
def channel_for(scenario: Scenario) -> Channel:
    """The :class:`Channel` of ``scenario``, built once and cached (scenarios are hashable)."""
    return Channel(scenario)


def rate_matrix(scenario: Scenario, positions: ArrayLike) -> NDArray[np.float64]:
    """Rates ``(P, K)`` [bps/Hz] of every UE for each of ``P`` UAV positions ``(P, 2)`` [m]."""
    return channel_for(scenario).rates(positions)
