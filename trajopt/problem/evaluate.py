"""Exact evaluation of a trajectory: the one metric every method is judged on.

Discrete metric (docs/model.md, *Time, metrics and results*): with waypoints
``r_0 .. r_N`` and interval ``i`` spent at ``r_i``,

.. math::
    J = \\sum_{i=0}^{N-1} C(r_i), \\quad c_k = \\frac1N \\sum_{i<N} R_k(r_i), \\quad
    \\text{capacity} = \\operatorname{mean}_k c_k, \\quad
    \\text{outage} = \\frac{\\#\\{(k, i) : R_k(r_i) < \\text{threshold}\\}}{KN}.

Continuous metric: the trajectory as flown (straight segments between waypoints,
or a smooth curve itself) sampled at ``M = max(N, ceil(T / sample_dt))`` times
``t_j = j T / M``, ``j = 0 .. M-1`` (every ``sample_dt = 1`` s when ``T`` is a whole
number of seconds; the left rule, like the discrete metric), and
``J_cont = (N / M) sum_j C(r(t_j))`` so that ``J`` and ``J_cont`` share one scale.

A capacity objective (max-min, long-term PF) is ``J = f(c)`` and ``J_cont = f(c_cont)``; an
energy penalty subtracts ``lambda E`` from both, ``E`` the propulsion energy as flown
(:func:`trajopt.motion.energy.energy`), which every evaluation reports with the path length.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import TrajoptError
from trajopt.model.channel import Channel, channel_for
from trajopt.model.scenario import Scenario
from trajopt.motion.energy import ROTARY_WING, RotaryWing
from trajopt.motion.fleet_path import FleetPath, check_flown, flown
from trajopt.motion.integrals import time_integrals
from trajopt.motion.trajectory import Trajectory, check_sample_dt
from trajopt.problem.objectives import LONGTERM_OBJECTIVES, Objective, objective_from
from trajopt.problem.rate_map import rate_rows
from trajopt.util.limits import MEMO_ELEMENTS

__all__ = ["Evaluation", "RateMemo", "evaluate"]


def _rates_in_chunks(ch: Channel, positions: NDArray[np.float64], n_ue: int) -> NDArray[np.float64]:
    """``ch.rates(positions)``, filled a chunk of positions at a time
    (:func:`~trajopt.problem.rate_map.rate_rows`: the bits of one call, the channel's
    temporaries within :data:`trajopt.util.limits.EVAL_CHUNK_ELEMENTS` elements)."""
    return rate_rows(ch.rates, positions, n_ue)


def _rates_at(
    ch: Channel | RateMemo, positions: NDArray[np.float64], n_ue: int
) -> NDArray[np.float64]:
    """``ch.rates(positions)``, computed once per distinct position.

    A hovering UAV repeats its position: on the DP's trajectories about four samples in
    five are repeats. Each row depends on its own position only, so the rows of the
    distinct positions, scattered back, are the same bits as one call. A fleet's positions
    ``(P, U, 2)`` are computed as they come.
    """
    if positions.ndim == 3:
        return _rates_in_chunks(ch.channel if isinstance(ch, RateMemo) else ch, positions, n_ue)
    if positions.shape[1] == 3:  # (x, y, h) with altitude: distinct rows, exactly
        base = ch.channel if isinstance(ch, RateMemo) else ch
        wanted3, inverse3 = np.unique(positions, axis=0, return_inverse=True)
        return _rates_in_chunks(base, wanted3, n_ue)[inverse3.reshape(-1)]
    if isinstance(ch, RateMemo):
        return ch.rates(positions)
    wanted, inverse = _distinct(positions)
    if wanted.size == positions.shape[0]:
        return _rates_in_chunks(ch, positions, n_ue)
    return _rates_in_chunks(ch, _positions(wanted), n_ue)[inverse]


def _distinct(positions: NDArray[np.float64]) -> tuple[NDArray[np.complex128], NDArray[np.intp]]:
    """The sorted distinct positions ``(P, 2)`` as keys ``x + iy`` (set exactly, no
    arithmetic) and, for each position, the index of its key."""
    keys = np.empty(positions.shape[0], dtype=np.complex128)
    keys.real, keys.imag = positions[:, 0], positions[:, 1]
    wanted, inverse = np.unique(keys, return_inverse=True)
    return wanted, inverse.reshape(-1)


def _positions(keys: NDArray[np.complex128]) -> NDArray[np.float64]:
    """The positions ``(P, 2)`` of keys made by :func:`_distinct`."""
    return np.column_stack([keys.real, keys.imag])


class RateMemo:
    """The rates of one channel at every position seen so far, for evaluations to share.

    The runs of one network (a DP over many mission durations) fly the same grid paths:
    over one objective's T grid the distinct sampled positions are five to eight times
    fewer than the rows' own. Pass it as :func:`evaluate`'s ``channel``; each row depends
    on its own position only, so the rows are the bits of one :meth:`Channel.rates` call.
    Past ``max_elements`` stored rates it starts afresh, so its memory stays bounded.
    Not thread-safe: one memo per thread.
    """

    def __init__(self, channel: Channel, max_elements: int = MEMO_ELEMENTS) -> None:
        self.channel = channel
        self.n_ue = channel.scenario.n_ue
        self.max_rows = max(1, max_elements // max(1, self.n_ue))
        self._keys = np.empty(0, dtype=np.complex128)  # sorted
        self._slot = np.empty(0, dtype=np.intp)  # row of self._buf of each key
        self._buf = np.empty((0, self.n_ue))  # append-only, grown by doubling

    def __len__(self) -> int:
        return int(self._keys.size)

    def rates(self, positions: ArrayLike) -> NDArray[np.float64]:
        """``channel.rates(positions)``, ``(P, K)`` [bps/Hz], computing unseen positions only."""
        wanted, inverse = _distinct(np.asarray(positions, dtype=float).reshape(-1, 2))
        at = np.searchsorted(self._keys, wanted)
        seen = at < self._keys.size
        seen[seen] = self._keys[at[seen]] == wanted[seen]
        slot = np.empty(wanted.size, dtype=np.intp)
        slot[seen] = self._slot[at[seen]]
        if seen.all():
            return self._buf[slot[inverse]]
        new = wanted[~seen]
        rows = _rates_in_chunks(self.channel, _positions(new), self.n_ue)
        used = self._keys.size
        if used + new.size > self.max_rows:  # full: this call's rates only, kept if they fit
            table = np.empty((wanted.size, self.n_ue))
            table[seen], table[~seen] = self._buf[slot[seen]], rows
            if wanted.size <= self.max_rows:
                self._keys, self._slot, self._buf = wanted, np.arange(wanted.size), table
            return table[inverse]
        if used + new.size > self._buf.shape[0]:
            size = max(2 * self._buf.shape[0], used + new.size, 1024)
            grown = np.empty((min(self.max_rows, size), self.n_ue))
            grown[:used] = self._buf[:used]
            self._buf = grown
        self._buf[used : used + new.size] = rows
        slot[~seen] = np.arange(used, used + new.size)
        where = np.searchsorted(self._keys, new)
        self._keys = np.insert(self._keys, where, new)
        self._slot = np.insert(self._slot, where, slot[~seen])
        return self._buf[slot[inverse]]


@dataclass(frozen=True, eq=False)
class Evaluation:
    """The exact metrics of one trajectory.

    Attributes
    ----------
    objective_name : str
    objective : float
        Discrete ``J``.
    per_step : (N,)
        ``C(r_i)`` (NaN for a capacity objective, which is not a sum over the steps).
    per_ue_capacity : (K,) [bps/Hz]
        ``c_k``.
    per_ue_capacity_continuous : (K,) [bps/Hz]
        ``c_k`` of the continuous metric (the mean over the samples as flown).
    capacity : float [bps/Hz]
        Mean of ``c_k``.
    outage : float
        Fraction of ``(k, i)`` pairs below the outage threshold.
    longterm : mapping
        The long-term objectives of ``c`` (``pf_longterm``, ``p5_longterm``).
    objective_continuous, capacity_continuous, outage_continuous : float
        The same on the trajectory as flown, sampled ``n_samples`` times.
    n_samples : int
        ``M``.
    energy_J : float [J]
        Propulsion energy as flown (the objective's power model; default rotary wing),
        computed on first use with the path length (one pass over the speed); a fleet's is
        the sum over its UAVs.
    path_length_m : float [m]
        Arc length as flown (a fleet's: the sum over its UAVs).
    """

    objective_name: str
    objective: float
    per_step: NDArray[np.float64]
    per_ue_capacity: NDArray[np.float64]
    per_ue_capacity_continuous: NDArray[np.float64]
    capacity: float
    outage: float
    longterm: Mapping[str, float]
    objective_continuous: float
    capacity_continuous: float
    outage_continuous: float
    n_samples: int
    trajectory: Trajectory = field(repr=False)
    energy_model: RotaryWing = field(default=ROTARY_WING, repr=False)

    @cached_property
    def _flight(self) -> tuple[float, float]:
        return time_integrals(self.trajectory, (self.energy_model.power_of_sq, np.sqrt))

    @property
    def energy_J(self) -> float:
        """Propulsion energy as flown [J]."""
        return self._flight[0]

    @property
    def path_length_m(self) -> float:
        """Arc length as flown [m]."""
        return self._flight[1]

    def to_dict(self) -> dict[str, object]:
        """JSON-ready dict (arrays as lists)."""
        return {
            "objective_name": self.objective_name,
            "objective": self.objective,
            "capacity": self.capacity,
            "outage": self.outage,
            "per_ue_capacity": self.per_ue_capacity.tolist(),
            **{k: v for k, v in self.longterm.items()},
            "objective_continuous": self.objective_continuous,
            "capacity_continuous": self.capacity_continuous,
            "outage_continuous": self.outage_continuous,
            "n_samples_continuous": self.n_samples,
            "energy_J": self.energy_J,
            "path_length_m": self.path_length_m,
        }


def _check_uavs(scenario: Scenario, traj: Trajectory) -> None:
    """Refuse a trajectory of another number of UAVs than the scenario's."""
    want = len(scenario.uavs)
    got = traj.n_uavs if isinstance(traj, FleetPath) else 0
    dims = 2 if scenario.altitude is None else 3
    fleet = f"{want}, " if want else ""
    if want == got and traj.waypoints.shape[-1] != dims:
        raise TrajoptError(
            f"the scenario's UAV positions are {'(x, y, h)' if dims == 3 else '(x, y)'}: its "
            f"waypoints have shape (N+1, {fleet}{dims}); got {tuple(traj.waypoints.shape)}"
        )
    if want != got:
        shape = f"(N+1, {fleet}{dims})"
        flies = f"{want} UAVs" if want else "one UAV"
        raise TrajoptError(
            f"the scenario flies {flies}: its waypoints have shape {shape}; got "
            f"{tuple(traj.waypoints.shape)}"
        )


def evaluate(
    scenario: Scenario,
    waypoints: ArrayLike | Trajectory,
    objective: str | Objective = "pf",
    *,
    T: float | None = None,
    sample_dt: float = 1.0,
    channel: Channel | RateMemo | None = None,
) -> Evaluation:
    """Evaluate a trajectory exactly, on the discrete and the continuous metric.

    Parameters
    ----------
    scenario
        The scenario.
    waypoints : (N+1, 2) [m] or Trajectory
        Waypoints at ``t_i = i T / N`` (``(N+1, 3)``, ``(x, y, h)``, with altitude), or a
        trajectory object (whose ``waypoints``
        give the discrete metric and whose ``sample`` gives the continuous one). With
        several UAVs (``scenario.uavs``), ``(N+1, U, 2)`` or a
        :class:`~trajopt.motion.fleet_path.FleetPath`: the rates are those of every UAV at
        its position (docs/model.md, *Several UAVs*), the energy and path length the
        fleet's sums.
    objective
        An objective's name or object (:mod:`trajopt.problem.objectives`).
    T : float [s], optional
        Duration, when ``waypoints`` is an array; default ``N * scenario.delta``.
    sample_dt : float [s]
        Sampling period of the continuous metric.
    channel
        A prebuilt channel of ``scenario`` (default: the cached one), or a
        :class:`RateMemo` of one, shared by the evaluations of one network.
    """
    if not isinstance(scenario, Scenario):
        raise TrajoptError(f"evaluate needs a Scenario; got {type(scenario).__name__}")
    obj = objective_from(objective)
    if isinstance(waypoints, Trajectory):
        traj: Trajectory = waypoints
    else:
        pts, _ = check_flown(waypoints, 1.0)
        traj = flown(pts, (pts.shape[0] - 1) * scenario.delta if T is None else T)
    _check_uavs(scenario, traj)
    check_sample_dt(sample_dt)
    ch = channel_for(scenario) if channel is None else channel
    wp = traj.waypoints
    n = wp.shape[0] - 1
    k = scenario.n_ue
    m = max(n, math.ceil(traj.T / sample_dt - 1e-9))
    samples = traj.sample(np.arange(m) * (traj.T / m))
    # One call for both: the waypoints are among the samples when m is a multiple of N.
    both = _rates_at(ch, np.concatenate([wp[:n], samples]), k)
    rates, rates_c = both[:n], both[n:]  # (N, K), (M, K)
    c, c_cont = rates.mean(axis=0), rates_c.mean(axis=0)
    flight = None
    e = 0.0
    if obj.energy_weight:
        flight = time_integrals(traj, (obj.energy_model.power_of_sq, np.sqrt))
        e = flight[0]
    penalty = obj.energy_weight * e
    if obj.additive:
        per_step = obj(rates)
        j = float(per_step.sum()) - penalty
        j_cont = float(obj(rates_c).sum() * n / m) - penalty
    else:
        per_step = np.full(n, np.nan)
        j, j_cont = obj.value(rates, e), obj.value(rates_c, e)
    thr = scenario.outage_threshold
    for a in (per_step, c, c_cont):
        a.setflags(write=False)
    ev = Evaluation(
        objective_name=obj.name,
        objective=j,
        per_step=per_step,
        per_ue_capacity=c,
        per_ue_capacity_continuous=c_cont,
        capacity=float(c.mean()),
        outage=float(np.mean(rates < thr)),
        longterm={name: fn(c) for name, fn in LONGTERM_OBJECTIVES.items()},
        objective_continuous=j_cont,
        capacity_continuous=float(rates_c.mean()),
        outage_continuous=float(np.mean(rates_c < thr)),
        n_samples=m,
        trajectory=traj,
        energy_model=obj.energy_model,
    )
    if flight is not None:
        ev.__dict__["_flight"] = flight  # already computed for the penalty
    return ev
