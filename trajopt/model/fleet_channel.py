r"""The downlink served by several UAVs at once (docs/model.md, *Several UAVs*).

Every MBS (indices ``0 .. M-1``) and every UAV (``M .. M+U-1``) is a transmitter, and every
UAV always transmits in band, so each interferes with every UE it does not serve. With the
powers ``S_km`` of the MBSs (fixed) and ``S_ku`` of the UAVs at their positions:

- *Ideal backhaul* (``backhaul = false``): UE ``k`` is served by the transmitter of largest
  received power (ties to the lowest index: MBSs first, then the UAVs in order), with
  ``SIR_k = S_ki / sum_{j != i} S_kj`` over all ``M + U`` transmitters, and
  ``R_k = log2(1 + SIR_k) / N_cell``, ``N_cell`` the UEs of its transmitter.
- *Two-hop relays* (``backhaul = true``): UAV ``u`` is fed by its own strongest MBS
  ``m*_u`` (TR 36.777 link, ``gamma_bh,u`` over the MBSs only, as for one UAV); its access
  link to UE ``k`` is ``gamma_acc,ku = S_ku / (sum_m S_km + sum_{v != u} S_kv)`` (the other
  UAVs interfere), the end-to-end SIR ``gamma_ku = af(gamma_bh,u, gamma_acc,ku)``; the direct
  SIR from the strongest MBS ``m`` is ``S_km / (sum_{j != m} S_kj + sum_u S_ku)``. **trajopt**:
  UE ``k`` takes the UAV of best end-to-end SIR (ties to the lowest index) and is relayed by
  it iff that SIR strictly exceeds its direct SIR. Each UAV takes one round-robin slot of its
  ``m*_u``; a UE relayed by ``u`` gets ``log2(1 + gamma_ku) / N_relayed,u`` (or divided by
  ``N_cell(m*_u) N_relayed,u`` under ``backhaul_limited``).

With one UAV both reduce, operation for operation, to :class:`~trajopt.model.channel.Channel`
and :class:`~trajopt.model.channel.RelayChannel` (the other UAVs' sums are ``0.0``): the tests
check the bits. Sums of interference are formed without cancellation (the others' powers
added, never the total less one's own). With the height a decision (``scenario.altitude``)
a fleet position is ``(U, 3)``, each UAV ``(x, y, h)`` at its own height, and every UAV's
powers are the one-UAV channel's at that height. Shapes: ``P`` fleet positions, ``U`` UAVs,
``K`` UEs, ``M`` MBSs, ``D`` = 2 or 3 coordinates per UAV; powers in mW.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import TrajoptError, lookup
from trajopt.model.altitude import position_dims
from trajopt.model.backhaul import AF_FORMS, SHARE_RULES, backhaul_sir

if TYPE_CHECKING:
    from trajopt.model.channel import Channel

__all__ = ["FleetChannel", "FleetPowers"]

Array = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class FleetPowers:
    """The UAV-dependent received powers of ``P`` fleet positions, UAV first (each UAV's
    slice contiguous: the association runs over the few UAVs, elementwise over the rest).

    Attributes
    ----------
    s_uav : (U, P, K) [mW]
        Power at each UE from each UAV.
    s_bh : (U, P, M) [mW] or None
        Power at each UAV from each MBS (None without backhaul).
    """

    s_uav: Array
    s_bh: Array | None


def _first_max(arrays: Array) -> tuple[NDArray[np.intp], Array]:
    """The index (ties: the lowest) and the value of the largest of ``arrays[0], arrays[1],
    ...``, elementwise: ``argmax`` and ``max`` over the first axis."""
    index = np.zeros(arrays.shape[1:], dtype=np.intp)
    best = arrays[0]
    for u in range(1, arrays.shape[0]):
        better = arrays[u] > best
        best = np.where(better, arrays[u], best)
        index[better] = u
    return index, best


def _sum(arrays: Array) -> Array:
    """``arrays[0] + arrays[1] + ...`` in that order (one UAV: its own array)."""
    total = arrays[0]
    for u in range(1, arrays.shape[0]):
        total = total + arrays[u]
    return total


def _others(arrays: Array, own: NDArray[np.intp]) -> Array:
    """``sum_{v != own} arrays[v]`` elementwise, formed without cancellation (the others
    added, never the total less one's own): ``0.0`` for one UAV."""
    total = np.where(own == 0, 0.0, arrays[0])
    for v in range(1, arrays.shape[0]):
        total = total + np.where(own == v, 0.0, arrays[v])
    return total


def _cell_counts(serving: NDArray[np.intp], n_tx: int) -> NDArray[np.int64]:
    """``(P, n_tx)``: how many UEs each transmitter serves, per position."""
    n_pos = serving.shape[0]
    flat = serving + n_tx * np.arange(n_pos)[:, None]
    return np.bincount(flat.ravel(), minlength=n_pos * n_tx).reshape(n_pos, n_tx)


class FleetChannel:
    """The downlink of a scenario with several UAVs, built on its one-UAV channel.

    Parameters
    ----------
    base : Channel or RelayChannel
        The scenario's channel (:data:`trajopt.model.channel.CHANNELS`): the MBS -> UE part,
        the UAV -> UE and MBS -> UAV links of one UAV, which every UAV shares (one antenna;
        one height ``h_uav``, or with altitude each UAV's own).
    """

    def __init__(self, base: Channel) -> None:
        sc = base.scenario
        self.base = base
        self.scenario = sc
        self.n_uavs = max(1, len(sc.uavs))  # a one-UAV channel: a fleet of one
        self._relay = bool(sc.backhaul)
        #: MBS -> UAV powers of one UAV, ``(G, 2) -> (G, M)`` (a RelayChannel's), or None.
        self._backhaul_power = getattr(base, "backhaul_power", None) if sc.backhaul else None
        self._af = lookup(AF_FORMS, sc.af, "af")
        self._share = lookup(SHARE_RULES, sc.relay_share, "relay_share")
        #: Coordinates of one UAV position: 2, or 3 ``(x, y, h)`` with altitude.
        self.dims = position_dims(sc)

    # ------------------------------------------------------------------ positions
    def positions(self, positions: ArrayLike) -> Array:
        """``positions`` as a ``(P, U, D)`` float array (one ``(U, D)`` fleet position is
        ``P = 1``), or a :class:`TrajoptError` naming the shape wanted."""
        d = self.dims
        try:
            pos = np.asarray(positions, dtype=float)
        except (TypeError, ValueError, OverflowError):
            raise TrajoptError(
                f"UAV positions of a fleet must be a (P, {self.n_uavs}, {d}) array of numbers [m]"
            ) from None
        if pos.ndim == 2:
            pos = pos[None]
        if pos.ndim != 3 or pos.shape[1:] != (self.n_uavs, d):
            with_alt = " (x, y, h) with altitude" if d == 3 else ""
            raise TrajoptError(
                f"UAV positions of a fleet of {self.n_uavs} must have shape "
                f"(P, {self.n_uavs}, {d}){with_alt} [m]; got {pos.shape}"
            )
        if not np.all(np.isfinite(pos)):
            bad = int(np.argwhere(~np.isfinite(pos))[0, 0])
            raise TrajoptError(f"positions[{bad}] must be finite numbers [m]")
        return pos

    def node_powers(self, points: ArrayLike) -> tuple[Array, Array | None]:
        """One UAV's powers at each of ``points (G, D)``: ``(G, K)`` to the UEs and ``(G, M)``
        from the MBSs (None without backhaul). Each is a function of its own position only,
        so gathering them per UAV (:meth:`gather`) gives the bits of :meth:`powers`."""
        bh = self._backhaul_power
        return self.base.uav_power(points), None if bh is None else bh(points)

    @staticmethod
    def gather(node: tuple[Array, Array | None], index: NDArray[np.intp]) -> FleetPowers:
        """:class:`FleetPowers` of the fleet positions whose UAV ``u`` is at point
        ``index[p, u]`` of :meth:`node_powers`' points (``index`` ``(P, U)``)."""
        s_uav, s_bh = node
        at = np.asarray(index).T
        return FleetPowers(s_uav[at], None if s_bh is None else s_bh[at])

    def powers(self, positions: ArrayLike) -> FleetPowers:
        """The powers of every UAV at fleet positions ``(P, U, D)``."""
        pos = self.positions(positions)
        index = np.arange(pos.shape[0] * self.n_uavs).reshape(pos.shape[:2])
        return self.gather(self.node_powers(pos.reshape(-1, self.dims)), index)

    # ------------------------------------------------------------------ association
    def state(self, pw: FleetPowers) -> tuple[NDArray[np.intp], Array, NDArray[np.int64]]:
        """Serving transmitter (``0 .. M+U-1``), SIR and round-robin divisor, ``(P, K)`` each."""
        if self._relay:
            return self._relay_state(pw)
        b = self.base
        m = self.scenario.n_mbs
        best_u, s_best_u = _first_max(pw.s_uav)
        by_uav = s_best_u > b.s_best_mbs  # ties go to the MBS
        sir = np.where(
            by_uav,
            s_best_u / (b.s_all_mbs + _others(pw.s_uav, best_u)),
            b.s_best_mbs / (b.s_other_mbs + _sum(pw.s_uav)),
        )
        serving = np.where(by_uav, m + best_u, b.best_mbs)
        counts = _cell_counts(serving, m + self.n_uavs)
        return serving, sir, np.take_along_axis(counts, serving, axis=1)

    def _relay_state(self, pw: FleetPowers) -> tuple[NDArray[np.intp], Array, NDArray[np.int64]]:
        """The relay association of the module docstring."""
        assert pw.s_bh is not None
        b = self.base
        n_u, n_pos, _ = pw.s_uav.shape
        m = self.scenario.n_mbs
        backhaul = [backhaul_sir(pw.s_bh[u]) for u in range(n_u)]
        m_star = np.stack([ms for ms, _ in backhaul], axis=1)  # (P, U)
        own = np.arange(n_u)[:, None, None]
        e2e = np.stack(
            [
                self._af(
                    backhaul[u][1][:, None],
                    pw.s_uav[u] / (b.s_all_mbs + _others(pw.s_uav, own[u])),
                )
                for u in range(n_u)
            ]
        )  # (U, P, K)
        via, best_e2e = _first_max(e2e)  # the UAV of best end-to-end SIR, ties the lowest
        direct = b.s_best_mbs / (b.s_other_mbs + _sum(pw.s_uav))
        relayed = best_e2e > direct
        serving = np.where(relayed, m + via, b.best_mbs)
        counts = _cell_counts(serving, m + n_u)
        rows = np.repeat(np.arange(n_pos), n_u)
        np.add.at(counts, (rows, m_star.ravel()), 1)  # each UAV's slot at its MBS
        n_relayed = counts[:, m:]  # (P, U)
        n_cell_mstar = np.take_along_axis(counts, m_star, axis=1)  # (P, U)
        relay_div = self._share(n_cell_mstar, n_relayed)
        div = np.where(
            relayed,
            np.take_along_axis(relay_div, via, axis=1),
            np.take_along_axis(counts, serving, axis=1),
        )
        return serving, np.where(relayed, best_e2e, direct), div

    def link_state(self, positions: ArrayLike) -> tuple[NDArray[np.intp], Array, NDArray[np.int64]]:
        """Association, SIR and round-robin divisor ``(P, K)`` each at fleet positions
        ``(P, U, D)`` [m]."""
        return self.state(self.powers(positions))

    def rates_of(self, pw: FleetPowers) -> Array:
        """``log2(1 + SIR_k) / divisor`` [bps/Hz], ``(P, K)``, from the powers."""
        _, sir, div = self.state(pw)
        return np.log2(1.0 + sir) / div

    def rates(self, positions: ArrayLike) -> Array:
        """Round-robin rates ``(P, K)`` [bps/Hz] at fleet positions ``(P, U, D)`` [m]."""
        return self.rates_of(self.powers(positions))
