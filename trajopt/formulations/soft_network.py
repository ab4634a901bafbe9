r"""The network as data for the NLP's surrogates: its numbers, their layout, its shape.

:func:`network_data` is the vector a parametric stage function reads last (each UE's
position and MBS powers, then the one-hot cells of the UEs' strongest MBSs); :class:`Net`
reads the same numbers as constants (one network's functions) or as symbols (one shape's);
:func:`shape_key` is what the functions of one shape share. See ``docs/surrogates.md``.
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from trajopt.errors import TrajoptError, lookup
from trajopt.model.antenna import ANTENNAS
from trajopt.model.channel import channel_for
from trajopt.model.links import BACKHAUL_LINKS, UAV_LINKS, los_steps
from trajopt.model.scenario import Scenario

__all__ = [
    "LN2",
    "LN10",
    "Net",
    "check_supported",
    "constant_net",
    "network_data",
    "network_fields",
    "network_values",
    "shape_key",
    "symbolic_net",
]

#: ``ln 10`` and ``ln 2``, the surrogates' conversions between dB, decades and bits.
LN10 = math.log(10.0)
LN2 = math.log(2.0)


def check_supported(sc: Scenario) -> None:
    """Refuse, naming it, a model that has no smooth form (every registered one has one)."""
    if not lookup(UAV_LINKS, sc.uav_link, "uav_link").smooth:
        raise TrajoptError(f"uav_link {sc.uav_link!r} has no smooth form for the NLP")
    antenna = lookup(ANTENNAS, sc.antenna, "antenna")
    if not antenna.isotropic and antenna.smooth_gain is None:
        raise TrajoptError(f"antenna {sc.antenna!r} has no smooth form for the NLP")
    bh = lookup(BACKHAUL_LINKS, sc.backhaul_model, "backhaul_model")
    if sc.backhaul and bh.log_affine is None:
        raise TrajoptError(f"backhaul_model {sc.backhaul_model!r} is not log-affine in d")


class Net:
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
        members: list[Any] | None = None,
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

    def members(self, m: int) -> Any:
        """The UEs whose strongest MBS is ``m`` (constant networks only): a list of indices
        (SX), or an index array (NumPy, :func:`~trajopt.formulations.structured.numpy_net`)."""
        assert self._members is not None
        return self._members[m]

    def cell(self, m: int) -> Any:
        """Column ``m`` of the one-hot membership (symbolic networks only)."""
        return self.onehot[:, m]

    def of_ue(self, per_cell: list[Any]) -> Any:
        """``(K, 1)``: each UE's entry of ``per_cell`` (one SX scalar per MBS), symbolic."""
        return ca.mtimes(self.onehot, ca.vertcat(*per_cell))


def network_fields(sc: Scenario) -> list[tuple[str, int]]:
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


def network_values(sc: Scenario) -> tuple[dict[str, Any], NDArray[np.int64]]:
    """The NumPy constants of ``sc``'s network the surrogates read, and ``best_mbs``.

    Each is the expression the builders computed inline before they took a network as
    data, evaluated the same way, so that both forms give the same numbers.
    """
    ch = channel_for(sc)
    g = LN10 / 10.0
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


def constant_net(sc: Scenario) -> Net:
    vals, best = network_values(sc)
    members = [[int(k) for k in np.flatnonzero(best == m)] for m in range(sc.n_mbs)]
    return Net(vals, members=members)


def network_data(scenario: Scenario) -> NDArray[np.float64]:
    """The ``net`` input of :func:`parametric_stage_functions` for ``scenario``'s network.

    The vectors of ``network_fields`` in order, then the one-hot ``(K, M)`` membership
    of each UE's strongest MBS, column-major.
    """
    check_supported(scenario)
    vals, best = network_values(scenario)
    parts = [
        np.broadcast_to(np.asarray(vals[name], dtype=float), (n,))
        for name, n in network_fields(scenario)
    ]
    onehot = (best[:, None] == np.arange(scenario.n_mbs)[None, :]).astype(float)
    return np.concatenate([*parts, onehot.ravel(order="F")])


def symbolic_net(sc: Scenario) -> tuple[Net, Any]:
    """A symbolic network of ``sc``'s shape, and the SX vector it is read from."""
    fields = network_fields(sc)
    k, m = sc.n_ue, sc.n_mbs
    data = ca.SX.sym("net", sum(n for _, n in fields) + k * m)
    vals, off = {}, 0
    for name, n in fields:
        vals[name] = data[off : off + n]
        off += n
    return Net(vals, onehot=ca.reshape(data[off:], k, m), data=data), data


def shape_key(scenario: Scenario) -> tuple[Any, ...]:
    """What :func:`parametric_stage_functions` are built for: every Scenario field but the
    MBS and UE positions, the numbers of each, and, for a soft UAV link, the steps of its
    LoS probability (how many UEs' distances reach, :func:`trajopt.model.links.los_steps`)."""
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
