r"""The soft link state of a fleet at one instant, in CasADi SX: the smoothed form of
:class:`~trajopt.model.fleet_channel.FleetChannel` (ideal backhaul) that the fleet's NLP
optimises (docs/surrogates.md, *Several UAVs*).

Each UE ``k`` chooses softly among its strongest MBS (``j = 0``) and the ``U`` UAVs
(``j = 1 .. U``) by a softmax over the received powers in dB at temperature ``beta``,

.. math::
    w_{kj} = \frac{e^{\beta P_{kj}}}{\sum_l e^{\beta P_{kl}}},

with the SIRs of the exact model (every other transmitter interfering): with
``a_{ku} = S_{ku} / S_{all,k}`` (``S_all`` the MBSs' sum),
``SIR_{ku} = a_{ku} / (1 + \sum_{v \ne u} a_{kv})`` and
``SIR_{k0} = 1 / (o_k + q_k \sum_u a_{ku})`` (``o = S_other / S_best``,
``q = S_all / S_best``). The soft cells are ``n_u = \sum_k w_{ku}`` and
``n_m = \sum_{k \in m} w_{k0}``, and the mean-field rates and the expected log-rate are
those of the one-UAV surrogate with a term per transmitter. With one UAV the softmax of two
is the one-UAV sigmoid and every formula is the one-UAV surrogate's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca

from trajopt.errors import TrajoptError
from trajopt.formulations.soft_links import N_FLOOR, uav_log_power
from trajopt.formulations.soft_network import LN2, LN10, Net, check_supported, constant_net
from trajopt.model.fleet import fleet_of
from trajopt.model.scenario import Scenario

__all__ = ["FleetLink", "fleet_link"]


@dataclass(frozen=True)
class FleetLink:
    """Soft link state of a fleet at one instant (``(K, 1)`` SX unless said).

    Attributes
    ----------
    w : list of SX
        ``w[0]`` the soft association to each UE's strongest MBS, ``w[u + 1]`` to UAV ``u``.
    rho : list of SX
        ``ln(1 + SIR)`` if served by that transmitter.
    n_uav : list of SX scalars
        Each UAV's soft cell size.
    n_mbs : list of SX scalars
        Each non-empty MBS cell's soft size.
    n_of_ue : SX
        The soft size of each UE's MBS cell.
    """

    w: list[Any]
    rho: list[Any]
    n_uav: list[Any]
    n_mbs: list[Any]
    n_of_ue: Any

    def soft_rates(self) -> Any:
        """Mean-field soft rates ``(K,)`` [bps/Hz]: ``sum_j w_kj rho_kj / (1 + n_j - w_kj)``
        over the MBS and the UAVs, divided by ``ln 2``."""
        out = self.w[0] * self.rho[0] / (1.0 + self.n_of_ue - self.w[0])
        for u, n_u in enumerate(self.n_uav):
            w = self.w[u + 1]
            out = out + w * self.rho[u + 1] / (1.0 + n_u - w)
        return out / LN2

    def expected_log_rate(self) -> Any:
        """``sum_k E[log10 R_k]`` under the soft association (the pf surrogate)."""
        mixed = 0
        for w, rho in zip(self.w, self.rho, strict=True):
            mixed = mixed + ca.sum1(w * ca.log(rho))
        n_ln_n = 0
        for n in (*self.n_uav, *self.n_mbs):
            n_ln_n = n_ln_n + n * ca.log(n + N_FLOOR)
        k = int(self.w[0].numel())
        return (mixed - k * math.log(LN2) - n_ln_n) / LN10


def fleet_link(sc: Scenario, r_km: list[Any], beta: Any, net: Net | None = None) -> FleetLink:
    """The soft fleet state with UAV ``u`` at ``r_km[u]`` (each ``(2,)`` SX [km], or
    ``(3,)`` ``(x, y, h)`` with altitude).

    Raises
    ------
    TrajoptError
        Under ``backhaul`` (the fleet's relays have no smooth form here).
    """
    check_supported(sc)
    if sc.backhaul:
        raise TrajoptError(
            "the fleet's NLP has no smooth form of the two-hop relays (backhaul = true); "
            "the grid methods (dp, dp-coordinate) fly a relaying fleet"
        )
    if net is None:  # the MBSs' part, which every UAV shares: that of UAV 0 alone
        net = constant_net(fleet_of(sc).member(sc, 0) if sc.uavs else sc)
    g = LN10 / 10.0
    if sc.altitude is None:
        ln_s = [uav_log_power(sc, r, beta, net) for r in r_km]
    else:  # each UAV at its own height: the one-UAV altitude NLP's powers
        from trajopt.formulations.altitude_nlp import altitude_log_powers

        ln_s = [altitude_log_powers(sc, r, beta, net)[0] for r in r_km]
    # the softmax over {strongest MBS, UAVs} in dB, its largest logit taken out
    logits = [beta * net["db_best"], *(beta * (ls / g) for ls in ln_s)]
    top = logits[0]
    for z in logits[1:]:
        top = ca.fmax(top, z)
    e = [ca.exp(z - top) for z in logits]
    total = e[0]
    for x in e[1:]:
        total = total + x
    w = [x / total for x in e]
    a = [ca.exp(ls - net["ln_all"]) for ls in ln_s]  # S_ku / S_all,k
    rho = [ca.log1p(1.0 / (net["o"] + net["q"] * _sum(a)))]
    for u in range(len(a)):
        others = [a[v] for v in range(len(a)) if v != u]
        rho.append(ca.log1p(a[u] / (1.0 + _sum(others)) if others else a[u]))
    n_uav = [ca.sum1(wu) for wu in w[1:]]
    n_mbs: list[Any] = []
    n_of_ue: list[Any] = [None] * sc.n_ue
    for m in range(sc.n_mbs):
        members = net.members(m)
        if not members:
            continue
        n_m = ca.sum1(w[0][members])
        n_mbs.append(n_m)
        for k in members:
            n_of_ue[k] = n_m
    return FleetLink(w, rho, n_uav, n_mbs, ca.vertcat(*n_of_ue))


def _sum(terms: list[Any]) -> Any:
    """``terms[0] + terms[1] + ...`` (0 for none)."""
    total: Any = 0
    for t in terms:
        total = total + t
    return total
