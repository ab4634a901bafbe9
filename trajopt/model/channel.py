"""Path loss, received power, association, SIR and round-robin rates (docs/model.md).

Every function here is vectorised with NumPy over UAV positions, UEs and
transmitters. The one entry point solvers use is :func:`channel_for`, which builds
(once per scenario) the channel class :data:`CHANNELS` holds for
``scenario.backhaul``: :class:`Channel` (the UAV as a base station with an ideal
backhaul) or :class:`RelayChannel` (the UAV as a two-hop AF relay). Both
precompute the MBS -> UE part, which does not depend on the UAV, and then give
the ``(P, K)`` rate matrix for any ``(P, 2)`` array of UAV positions with
:meth:`Channel.rates`.

Link models are registries of model objects: :data:`trajopt.model.links.UAV_LINKS` (UAV -> UE:
``hata``, ``fspl``, ``mixture``), :data:`trajopt.model.links.BACKHAUL_LINKS` (MBS -> UAV: ``uma``,
``rma``),
:data:`trajopt.model.antenna.ANTENNAS`, :data:`trajopt.model.backhaul.AF_FORMS` and
:data:`trajopt.model.backhaul.SHARE_RULES`.

Conventions (docs/model.md): ``log`` is base 10; Hata and FSPL take the carrier in
MHz, 3GPP in GHz, MPLM in Hz; distances are 3D unless called horizontal; no
thermal noise (interference limited); the UAV always transmits; ties in
association go to the lowest index, MBSs before the UAV.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import ScenarioError, TrajoptError, lookup
from trajopt.model.altitude import position_dims
from trajopt.model.antenna import ANTENNAS, link_gain_dbi
from trajopt.model.backhaul import AF_FORMS, SHARE_RULES, RelayState, relay_state
from trajopt.model.links import (
    BACKHAUL_LINKS,
    SPEED_OF_LIGHT,
    UAV_LINKS,
    PathLoss,
    PathLossModel,
    fspl,
    hata_suburban,
    mplm,
    p1410_los_probability,
    rma_av,
    shadowing_sigma_db,
    uma_av,
)
from trajopt.model.scenario import Scenario
from trajopt.util.caches import cached

__all__ = [
    "BACKHAUL_LINKS",
    "CHANNELS",
    "POWER_RANGE_DBM",
    "SPEED_OF_LIGHT",
    "UAV_LINKS",
    "Channel",
    "PathLoss",
    "RelayChannel",
    "channel_for",
    "check_link_budget",
    "fspl",
    "hata_suburban",
    "mplm",
    "p1410_los_probability",
    "rate_matrix",
    "received_power_mw",
    "rma_av",
    "shadowing_sigma_db",
    "uma_av",
]


def received_power_mw(
    p_dbm: float, loss_db: ArrayLike, gain_dbi: ArrayLike = 0.0
) -> NDArray[np.float64]:
    """Received power ``S = 10^((P - L + G) / 10)`` [mW]."""
    return np.power(10.0, (p_dbm - np.asarray(loss_db) + np.asarray(gain_dbi)) / 10.0)


#: Received powers [dBm] the rates are computed from: within +-1000 dBm (1e+-100 mW) every
#: power, every sum of a million of them and every ratio of two is a finite double, and so
#: are the SIR and ``log2(1 + SIR)``, with 300 dB to spare for antenna gains and shadowing.
#: Any physical link lies within -250 and +100 dBm.
POWER_RANGE_DBM = 1000.0


def _link_budgets(sc: Scenario) -> list[tuple[str, float, float]]:
    """``(link, lowest, highest)`` of ``P_tx - L`` [dBm] of every link of ``sc`` over every
    horizontal distance its geometry allows (0 to the diagonal of its squares); NaN where
    the path-loss law cannot be evaluated."""
    ue_lo, ue_hi = sc.ue_square
    fl_lo, fl_hi = sc.flight_square
    links = [
        ("MBS -> UE (Okumura-Hata)", hata_suburban, sc.p_mbs_dbm, sc.h_mbs, sc.h_ue,
         ue_hi - ue_lo),
        (f"UAV -> UE ({sc.uav_link})", UAV_LINKS[sc.uav_link], sc.p_uav_dbm, sc.h_uav, sc.h_ue,
         fl_hi - fl_lo),
    ]  # fmt: skip
    if sc.backhaul:
        links.append(
            (f"MBS -> UAV ({sc.backhaul_model})", BACKHAUL_LINKS[sc.backhaul_model],
             sc.p_mbs_dbm, sc.h_mbs, sc.h_uav, fl_hi - fl_lo)
        )  # fmt: skip
    if sc.altitude is not None:  # the UAV's links at the two ends of its height range
        for h in (sc.altitude.min, sc.altitude.max):
            _, law, p_dbm, _, h_rx, width = links[1]
            links.append((f"{links[1][0]} at {h:g} m", law, p_dbm, h, h_rx, width))
            if sc.backhaul:
                _, law, p_dbm, h_tx, _, width = links[2]
                links.append((f"{links[2][0]} at {h:g} m", law, p_dbm, h_tx, h, width))
    out = []
    with np.errstate(all="ignore"):  # the check is what reports an overflow, not NumPy
        for name, law, p_dbm, h_tx, h_rx, width in links:
            d = np.concatenate([[0.0], np.geomspace(1e-3, max(width, 1e-3) * math.sqrt(2), 64)])
            budget = p_dbm - np.asarray(law(d, h_tx, h_rx, sc), dtype=float)
            bad = not np.all(np.isfinite(budget))
            out.append((name, math.nan if bad else float(budget.min()), float(budget.max())))
    return out


def _budget_fault(sc: Scenario) -> tuple[str, float, float] | None:
    """The first link whose budget is NaN or outside :data:`POWER_RANGE_DBM`, or None."""
    for name, lo, hi in _link_budgets(sc):
        if not (-POWER_RANGE_DBM <= lo and hi <= POWER_RANGE_DBM):
            return name, lo, hi
    return None


def check_link_budget(sc: Scenario) -> None:
    """Refuse a scenario whose rates cannot be computed: a received power that is not a
    finite number within :data:`POWER_RANGE_DBM` on some link, at some distance.

    Checked once, where the channel is built (:class:`Channel`), so that a scenario valid
    field by field but beyond what the path-loss laws can compute (``carrier_mhz = 1e-100``)
    is bad input naming its field, not NaN rates further on.

    Raises
    ------
    ScenarioError
        Naming the link, the power it reaches and the field(s) that make it so: each field
        set away from its default that, put back alone, makes every budget computable
        (else every such field of the link).
    """
    fault = _budget_fault(sc)
    if fault is None:
        return
    link, lo, hi = fault
    defaults = {f.name: f.default for f in dataclasses.fields(sc) if f.init}
    changed = [k for k, v in defaults.items() if _is_scalar(v) and getattr(sc, k) != v]
    culprits = [k for k in changed if _fixed_by(sc, k, defaults[k])] or changed
    fields = ", ".join(f"{k} = {getattr(sc, k)!r}" for k in culprits)
    reach = "is not a number" if math.isnan(lo) else f"spans {lo:.4g} to {hi:.4g} dBm"
    raise ScenarioError(
        f"{fields or 'this scenario'} leaves the rates incomputable: the received power on "
        f"{link} {reach}, and the rates need every received power within "
        f"[-{POWER_RANGE_DBM:g}, {POWER_RANGE_DBM:g}] dBm"
    )


def _is_scalar(value: object) -> bool:
    return isinstance(value, int | float | tuple) and not isinstance(value, bool)


def _fixed_by(sc: Scenario, name: str, default: object) -> bool:
    """Whether putting ``name`` back to its default makes every link budget computable."""
    try:
        return _budget_fault(sc.replace(**{name: default})) is None
    except TrajoptError:  # the default does not fit the other fields
        return False


def _offsets(points: NDArray[np.float64], sites: NDArray[np.float64]) -> NDArray[np.float64]:
    """Horizontal offsets ``(P, S, 2)`` of ``points (P, 2)`` seen from ``sites (S, 2)``."""
    return points[:, None, :] - sites[None, :, :]


def _norm(diff: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.sqrt(np.einsum("psc,psc->ps", diff, diff))


def _horizontal(points: NDArray[np.float64], sites: NDArray[np.float64]) -> NDArray[np.float64]:
    """Horizontal distances ``(P, S)`` between ``points (P, 2)`` and ``sites (S, 2)``."""
    return _norm(_offsets(points, sites))


class Channel:
    """The downlink of one scenario, the UAV a base station with an ideal backhaul.

    Parameters
    ----------
    scenario
        The scenario; its ``uav_link`` picks the UAV -> UE model from :data:`UAV_LINKS`
        and its ``antenna`` the transmitters' antennas from
        :data:`trajopt.model.antenna.ANTENNAS` (transmitter-side gain on MBS -> UE and
        UAV -> UE; UEs are isotropic).

    Attributes
    ----------
    s_mbs : (K, M) [mW]
        Power received by each UE from each MBS (with the MBS antenna's gain).
    best_mbs : (K,) int
        Index of each UE's strongest MBS (lowest index on ties).
    s_best_mbs, s_other_mbs, s_all_mbs : (K,) [mW]
        Power at each UE from its strongest MBS, from the other MBSs, from all MBSs.
    """

    def __init__(self, scenario: Scenario) -> None:
        _check_scenario(scenario)
        check_link_budget(scenario)
        self.scenario = scenario
        self._uav_loss = lookup(UAV_LINKS, scenario.uav_link, "uav_link")
        self._antenna = lookup(ANTENNAS, scenario.antenna, "antenna")
        sc = scenario
        diff = _offsets(sc.ue, sc.mbs)  # (K, M, 2): from each MBS to each UE
        gain = link_gain_dbi(self._antenna, diff, sc.h_ue - sc.h_mbs)
        self.s_mbs = received_power_mw(
            sc.p_mbs_dbm, hata_suburban(_norm(diff), sc.h_mbs, sc.h_ue, sc), gain
        )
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
        """``M + 1``, every MBS and the UAV (index ``M``)."""
        return self.scenario.n_mbs + 1

    def uav_power(self, positions: ArrayLike) -> NDArray[np.float64]:
        """Power received by every UE from the UAV at each position, ``(P, K)`` [mW]
        (positions ``(P, 3)`` with altitude, each at its own height)."""
        sc = self.scenario
        pos = _as_positions(positions, sc)
        h = uav_heights(pos, sc, self._uav_loss, "uav_link")
        diff = sc.ue[None, :, :] - pos[:, None, :2]  # (P, K, 2): from the UAV to each UE
        loss = self._uav_loss(_norm(diff), h, sc.h_ue, sc)
        gain = link_gain_dbi(self._antenna, diff, sc.h_ue - h)
        return received_power_mw(sc.p_uav_dbm, loss, gain)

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
            Number of UEs served by the same transmitter as each UE (the
            round-robin divisor of its rate).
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


class RelayChannel(Channel):
    """The downlink with the UAV as a two-hop amplify-and-forward relay (docs/model.md, *Backhaul*).

    The MBS -> UE part and :meth:`uav_power` are those of :class:`Channel`; the UAV
    is fed by its strongest MBS ``m*`` over the TR 36.777 link of
    ``scenario.backhaul_model`` (:data:`BACKHAUL_LINKS`), with the antennas of both
    ends and, if ``scenario.shadowing_seed`` is set, a frozen log-normal shadowing
    per MBS (Table B-3 sigma). The association and shares are
    :func:`trajopt.model.backhaul.relay_state`'s.

    :meth:`link_state` keeps the meaning of :class:`Channel`'s for direct UEs;
    ``serving == M`` marks a relayed UE, ``sir`` is its end-to-end SIR and
    ``n_cell`` its round-robin divisor (``N_relayed``, or ``N_cell(m*) N_relayed``).

    Attributes
    ----------
    shadowing_db : (M,) [dB]
        Shadowing added to the loss of each MBS -> UAV link (zeros when off).
    """

    def __init__(self, scenario: Scenario) -> None:
        super().__init__(scenario)
        sc = scenario
        self._bh_loss = lookup(BACKHAUL_LINKS, sc.backhaul_model, "backhaul_model")
        self._af = lookup(AF_FORMS, sc.af, "af")
        self._share = lookup(SHARE_RULES, sc.relay_share, "relay_share")
        if sc.shadowing_seed is None:
            shadow = np.zeros(sc.n_mbs)
        else:
            sigma = shadowing_sigma_db(sc.backhaul_model, sc.h_uav)
            shadow = np.random.default_rng(sc.shadowing_seed).normal(0.0, sigma, sc.n_mbs)
        shadow.setflags(write=False)
        self.shadowing_db = shadow

    def backhaul_power(self, positions: ArrayLike) -> NDArray[np.float64]:
        """Power received at the UAV from each MBS, ``(P, M)`` [mW].

        ``S = 10^((P_mbs - L - X + G_tx(u) + G_rx(-u)) / 10)``, ``L`` the backhaul path
        loss, ``X`` the shadowing [dB], ``u`` the direction from the MBS to the UAV.
        """
        sc = self.scenario
        pos = _as_positions(positions, sc)
        h = uav_heights(pos, sc, self._bh_loss, "backhaul_model")
        diff = _offsets(pos[:, :2], sc.mbs)  # (P, M, 2): from each MBS to the UAV
        loss = self._bh_loss(_norm(diff), sc.h_mbs, h, sc) + self.shadowing_db
        gain = link_gain_dbi(self._antenna, diff, h - sc.h_mbs, both_ends=True)
        return received_power_mw(sc.p_mbs_dbm, loss, gain)

    def relay_state(self, positions: ArrayLike) -> RelayState:
        """Every quantity of the relay association for UAV positions ``(P, 2)``."""
        pos = _as_positions(positions, self.scenario)
        return relay_state(
            self.backhaul_power(pos),
            self.uav_power(pos),
            self.best_mbs,
            self.s_best_mbs,
            self.s_other_mbs,
            self.s_all_mbs,
            self._af,
            self._share,
        )

    def link_state(
        self, positions: ArrayLike
    ) -> tuple[NDArray[np.intp], NDArray[np.float64], NDArray[np.int64]]:
        """Association, SIR and round-robin divisor ``(P, K)`` each (see the class docstring)."""
        st = self.relay_state(positions)
        return st.serving, st.sir, st.divisor


#: Channel classes keyed by ``Scenario.backhaul``.
CHANNELS: dict[bool, type[Channel]] = {False: Channel, True: RelayChannel}


def _as_positions(positions: ArrayLike, sc: Scenario | None = None) -> NDArray[np.float64]:
    """UAV positions ``(P, 2)``, or ``(P, 3)`` ``(x, y, h)`` when ``sc`` has altitude."""
    dims = 2 if sc is None else position_dims(sc)
    try:
        pos = np.asarray(positions, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise TrajoptError(
            f"UAV positions must be a (P, {dims}) array of numbers [m]; got "
            f"{type(positions).__name__}"
        ) from None
    if pos.ndim == 1:
        pos = pos[None, :]
    if pos.ndim != 2 or pos.shape[1] != dims:
        with_alt = " (x, y, h) with altitude" if dims == 3 else ""
        raise TrajoptError(
            f"UAV positions must have shape (P, {dims}){with_alt} [m]; got {pos.shape}"
        )
    return pos


def uav_heights(
    pos: NDArray[np.float64], sc: Scenario, model: PathLossModel, field: str
) -> float | NDArray[np.float64]:
    """The UAV's height: ``sc.h_uav``, or with altitude each position's, ``(P, 1)`` [m].

    Raises
    ------
    TrajoptError
        If a height lies outside the heights ``model`` (the link of ``field``) is valid for.
    """
    if pos.shape[1] == 2:
        return sc.h_uav
    h = pos[:, 2:3]
    if model.heights is not None and h.size:
        lo, hi = model.heights
        bad = (h <= lo) if model.heights_open_below else (h < lo)
        bad |= ~(h <= hi)
        if bad.any():
            i = int(np.argmax(bad.ravel()))
            span = f"({lo:g}, {hi:g}]" if model.heights_open_below else f"[{lo:g}, {hi:g}]"
            raise TrajoptError(
                f"positions[{i}] has height {float(h[i, 0])!r} m, outside {span} m, the "
                f"heights {field} = {model.name!r} is valid for"
            )
    return h


@cached(64, "scenarios in use at once: above a sweep worker's 32 physics, each with its channel")
def channel_for(scenario: Scenario) -> Channel:
    """The channel of ``scenario``, built once and cached (scenarios are hashable).

    A :class:`Channel`, or a :class:`RelayChannel` when ``scenario.backhaul`` (see
    :data:`CHANNELS`); with several UAVs (``scenario.uavs``), the
    :class:`~trajopt.model.fleet_channel.FleetChannel` built on it, whose ``rates`` take fleet
    positions ``(P, U, 2)``.

    Raises
    ------
    TrajoptError
        If ``scenario`` is not a :class:`Scenario`, or its rates cannot be computed
        (:func:`check_link_budget`).
    """
    _check_scenario(scenario)
    channel = CHANNELS[scenario.backhaul](scenario)
    if scenario.uavs:
        from trajopt.model.fleet_channel import FleetChannel

        return FleetChannel(channel)  # type: ignore[return-value]
    return channel


def _check_scenario(scenario: object) -> None:
    if not isinstance(scenario, Scenario):
        raise TrajoptError(
            f"scenario must be a Scenario (trajopt.make_scenario, Scenario.from_json); got "
            f"{type(scenario).__name__}"
        )


def rate_matrix(scenario: Scenario, positions: ArrayLike) -> NDArray[np.float64]:
    """Rates ``(P, K)`` [bps/Hz] of every UE for each of ``P`` UAV positions ``(P, 2)`` [m]
    (with several UAVs, fleet positions ``(P, U, 2)``).

    Raises
    ------
    TrajoptError
        If ``positions`` is not a ``(P, 2)`` (``(P, U, 2)``) array of finite numbers, or as
        :func:`channel_for`.
    """
    _check_scenario(scenario)  # before the cache, which would refuse an unhashable one raw
    channel = channel_for(scenario)
    if scenario.uavs:
        return channel.rates(positions)  # the fleet channel checks its own positions
    pos = _as_positions(positions, scenario)
    if not np.all(np.isfinite(pos)):
        bad = int(np.argwhere(~np.isfinite(pos))[0, 0])
        raise TrajoptError(f"positions[{bad}] must be finite numbers [m]; got {pos[bad].tolist()}")
    return channel.rates(pos)
