"""What the problem *is*: the network, the radio parameters and the mission.

A :class:`Scenario` is a frozen dataclass whose defaults are the paper's Table I,
as ``docs/model.md`` states them. It holds no solver setting and no
discretisation choice except the ones the paper itself fixes (the time step
``delta`` and the DP grid's ``grid_spacing``), which solvers may override.

Units: metres, seconds, dBm, MHz. Positions are horizontal ``(x, y)`` pairs, or ``(x, y, h)``
triples when the height is a decision (``altitude``).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import MissionError, ScenarioError
from trajopt.model.altitude import Altitude, check_altitude
from trajopt.model.antenna import ANTENNAS
from trajopt.model.backhaul import AF_FORMS, SHARE_RULES
from trajopt.model.fleet import DEFAULT_SEPARATION, UAV, check_fleet, fleet_dict, fleet_of
from trajopt.model.links import BACKHAUL_LINKS, UAV_LINKS
from trajopt.util.limits import check_network_counts

__all__ = [
    "SCENARIO_FIELDS",
    "Scenario",
]

#: The names the scenario accepts are the keys of the model registries, one object per model
#: (adding a model there is all it takes for the scenario to accept its name).

# Relative tolerance used to decide that T is a whole number of steps.
_STEP_RTOL = 1e-9


def _is_number(x: Any) -> bool:
    """A real number (a JSON number): bool, strings and None are not."""
    return isinstance(x, int | float | np.integer | np.floating) and not isinstance(
        x, bool | np.bool_
    )


def _plain_pairs(value: list[Any] | tuple[Any, ...]) -> bool:
    """Whether ``value`` is rows of two plain floats or ints: checked at C speed (type sets),
    since a network may hold a million points."""
    if not set(map(type, value)) <= {list, tuple} or not set(map(len, value)) <= {2}:
        return False
    kinds = set(map(type, itertools.chain.from_iterable(value)))
    if not kinds <= {float, int}:
        return False
    ints = (x for x in itertools.chain.from_iterable(value) if type(x) is int)
    return int not in kinds or max(map(abs, ints)).bit_length() <= 1023


def _check_pairs(name: str, value: Any) -> None:
    """Refuse anything but a sequence of ``[x, y]`` pairs of numbers, naming the element."""
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "iuf":
            raise ScenarioError(
                f"{name} must be a list of [x, y] pairs of numbers (metres); got an array of "
                f"{value.dtype}"
            )
        return
    if isinstance(value, str | bytes) or not isinstance(value, list | tuple):
        raise ScenarioError(
            f"{name} must be a list of [x, y] pairs of numbers (metres); got {type(value).__name__}"
        )
    if _plain_pairs(value):
        return
    for i, row in enumerate(value):  # the slow path: find and name the first bad element
        if isinstance(row, np.ndarray) and row.dtype.kind in "iuf" and row.shape == (2,):
            continue
        if not isinstance(row, list | tuple | np.ndarray) or len(row) != 2:
            raise ScenarioError(f"{name}[{i}] must be an [x, y] pair of numbers; got {row!r}")
        for j, x in enumerate(row):
            if not _is_number(x):
                raise ScenarioError(f"{name}[{i}][{j}] must be a number (metres); got {x!r}")
            if isinstance(x, int) and x.bit_length() > 1023:
                raise ScenarioError(
                    f"{name}[{i}][{j}] must be a finite number (metres); got an integer beyond "
                    "the float range"
                )


def _points(name: str, value: Any) -> NDArray[np.float64]:
    """Convert ``value`` to a read-only ``(n, 2)`` float array or raise naming ``name``."""
    _check_pairs(name, value)
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise ScenarioError(f"{name} must be a list of [x, y] pairs of numbers (metres)") from None
    if arr.size == 0:
        raise ScenarioError(f"{name} must hold at least one [x, y] position; got none")
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ScenarioError(
            f"{name} must be a list of [x, y] pairs (metres); got an array of shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        bad = int(np.argwhere(~np.isfinite(arr))[0, 0])
        raise ScenarioError(f"{name}[{bad}] must be finite numbers; got {arr[bad].tolist()}")
    arr.setflags(write=False)
    return arr


def _point(name: str, value: Any) -> tuple[float, float]:
    if not isinstance(value, list | tuple | np.ndarray) or np.ndim(value) != 1:
        raise ScenarioError(f"{name} must be one [x, y] pair of numbers (metres); got {value!r}")
    arr = _points(name, [value])
    return float(arr[0, 0]), float(arr[0, 1])


def _interval(name: str, value: Any) -> tuple[float, float]:
    if (
        not isinstance(value, list | tuple | np.ndarray)
        or len(value) != 2
        or not all(_is_number(v) for v in value)
    ):
        raise ScenarioError(f"{name} must be a pair [lo, hi] of numbers (metres); got {value!r}")
    try:
        lo, hi = (float(v) for v in value)
    except OverflowError:
        raise ScenarioError(f"{name} must be finite with lo < hi; got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ScenarioError(f"{name} must be finite with lo < hi; got [{lo}, {hi}]")
    return lo, hi


@dataclass(frozen=True, eq=False)
class Scenario:
    """One network and one mission: everything problem (3) of the paper depends on.

    Parameters
    ----------
    mbs : (M, 2) array_like [m]
        Horizontal positions of the macro base stations, inside ``ue_square``.
    ue : (K, 2) array_like [m]
        Horizontal positions of the ground users, inside ``ue_square``.
    p_mbs_dbm, p_uav_dbm : float [dBm]
        Transmit powers of every MBS (46) and of the UAV (30).
    h_uav, h_mbs, h_ue : float [m]
        Heights of the UAV (120), the MBSs (30) and the UEs (2).
    carrier_mhz : float [MHz]
        Carrier frequency (1500).
    v_max : float [m/s]
        Maximum horizontal speed of the UAV (17.7).
    delta : float [s]
        Time step of the discretisation (8): waypoints are ``delta`` apart in time when
        ``T`` is a whole multiple of it, else ``T / ceil(T / delta)`` (:meth:`steps`).
    start, destination : (2,) [m]
        Where the mission starts, (0, 0), and where it must end, (1000, 1000).
    ue_square : (lo, hi) [m]
        The square ``[lo, hi]^2`` holding MBSs and UEs, (0, 1000).
    flight_square : (lo, hi) [m]
        The square ``[lo, hi]^2`` the UAV must stay in, (-100, 1100).
    grid_spacing : float [m]
        Spacing of the DP grid over ``flight_square`` (100: 13 x 13 = 169 nodes).
    alpha_los, alpha_nlos : float
        Path-loss exponents of the LoS and NLoS parts of the mixture model (2.09, 3.75).
    los_alpha, los_beta, los_gamma : float
        ITU-R P.1410 built-up parameters: ratio of built-up land (0.1), buildings
        per km^2 (100), and the Rayleigh scale of building heights in metres (10).
    outage_threshold : float [bps/Hz]
        A UE is in outage at a step when its rate is below this (0.05).
    uav_link : str
        Path-loss model of the UAV -> UE link: ``"hata"`` (default), ``"fspl"`` or
        ``"mixture"`` (MPLM: P.1410 LoS probability, LoS/NLoS mixed in the linear
        domain). MBS -> UE always uses Okumura-Hata suburban.
    antenna : str
        ``"omni"`` (default, 0 dBi) or ``"dipole"``: crossed half-wave dipoles at the
        UAV and every MBS (transmitter side on the downlinks, both ends on MBS -> UAV).
    backhaul : bool
        False (default): the UAV is a base station with an ideal backhaul. True: it is
        a two-hop amplify-and-forward relay of its strongest MBS (docs/model.md, *Backhaul*);
        needs ``h_uav`` in the LoS range of ``backhaul_model`` (UMa-AV (100, 300] m,
        RMa-AV (40, 300] m).
    backhaul_model : str
        MBS -> UAV path loss, TR 36.777 Annex B: ``"uma"`` (UMa-AV, default) or ``"rma"``.
    af : str
        End-to-end SIR of a relayed UE: ``"paper"`` (default, ``2ab/(a+b)``) or
        ``"exact"`` (``ab/(a+b+1)``).
    relay_share : str
        Round-robin divisor of a relayed UE: ``"default"`` (``N_relayed``) or
        ``"backhaul_limited"`` (``N_cell(m*) N_relayed``).
    shadowing_seed : int or None
        None (default): no shadowing. An integer ``>= 0``: seed of the log-normal
        shadowing of the MBS -> UAV links (Table B-3 sigma, one frozen draw per MBS);
        only with ``backhaul``.
    a_max : float [m/s^2]
        Maximum acceleration of the UAV (2), used only by the NLP's optional
        kinematic limits (``method="ipopt", kinematic=True``).
    turn_rate_max_deg_s : float [deg/s]
        Maximum turn rate of the UAV (30), used only by the same kinematic limits.
    uavs : sequence of UAV or mapping
        Several UAVs (docs/model.md, *Several UAVs*; :mod:`trajopt.model.fleet`): entries
        ``{"start", "destination"[, "v_max"]}``, in place of ``start`` and ``destination``.
        Empty (default): the one UAV of ``start``, ``destination`` and ``v_max``; one entry
        is that form (the scenario holds it there).
    separation : float [m]
        Least horizontal distance between any two UAVs at every instant as flown (50).
    altitude : Altitude or mapping or None
        None (default): the UAV flies at ``h_uav``. ``{"min", "max", "vz_max", "spacing"}``
        (:class:`~trajopt.model.altitude.Altitude`; 60, 200 m, 5 m/s, 20 m): the height is
        a decision in ``[min, max]``, climbing or sinking at most ``vz_max``, positions are
        ``(x, y, h)`` and the start and destination are at ``h_uav`` (docs/model.md,
        *Altitude as a decision*).

    Notes
    -----
    Validation happens in ``__post_init__`` and raises :class:`ScenarioError`
    naming the field and its allowed range. Arrays are stored read-only.
    """

    mbs: NDArray[np.float64]
    ue: NDArray[np.float64]
    p_mbs_dbm: float = 46.0
    p_uav_dbm: float = 30.0
    h_uav: float = 120.0
    h_mbs: float = 30.0
    h_ue: float = 2.0
    carrier_mhz: float = 1500.0
    v_max: float = 17.7
    delta: float = 8.0
    start: tuple[float, float] = (0.0, 0.0)
    destination: tuple[float, float] = (1000.0, 1000.0)
    ue_square: tuple[float, float] = (0.0, 1000.0)
    flight_square: tuple[float, float] = (-100.0, 1100.0)
    grid_spacing: float = 100.0
    alpha_los: float = 2.09
    alpha_nlos: float = 3.75
    los_alpha: float = 0.1
    los_beta: float = 100.0
    los_gamma: float = 10.0
    outage_threshold: float = 0.05
    uav_link: str = "hata"
    antenna: str = "omni"
    backhaul: bool = False
    backhaul_model: str = "uma"
    af: str = "paper"
    relay_share: str = "default"
    shadowing_seed: int | None = None
    a_max: float = 2.0
    turn_rate_max_deg_s: float = 30.0
    uavs: tuple[UAV, ...] = ()
    separation: float = DEFAULT_SEPARATION
    altitude: Altitude | None = None
    _hash: int = field(init=False, repr=False, compare=False, default=0)

    # ------------------------------------------------------------------ validation
    def __post_init__(self) -> None:
        setv = object.__setattr__
        setv(self, "ue_square", _interval("ue_square", self.ue_square))
        setv(self, "flight_square", _interval("flight_square", self.flight_square))
        for name, lo, hi, unit in _SCALARS:
            value = getattr(self, name)
            if not _is_number(value):
                raise ScenarioError(f"{name} must be a number; got {value!r}")
            try:
                value = float(value)
            except OverflowError:  # an integer beyond any float
                value = math.inf
            if not (math.isfinite(value) and lo < value <= hi):
                raise ScenarioError(
                    f"{name} must be a finite number in ({lo:g}, {hi:g}] {unit}; got {value!r}"
                )
            setv(self, name, value)
        if not self.h_uav > self.h_ue:
            raise ScenarioError(f"h_uav must exceed h_ue ({self.h_ue:g} m); got {self.h_uav:g} m")
        if not self.h_mbs > self.h_ue:
            raise ScenarioError(f"h_mbs must exceed h_ue ({self.h_ue:g} m); got {self.h_mbs:g} m")
        for name, registry in _CHOICES:
            if not isinstance(getattr(self, name), str) or getattr(self, name) not in registry:
                raise ScenarioError(
                    f"{name} must be one of {', '.join(registry)}; got {getattr(self, name)!r}"
                )
        if not isinstance(self.backhaul, bool | np.bool_):
            raise ScenarioError(f"backhaul must be true or false; got {self.backhaul!r}")
        setv(self, "backhaul", bool(self.backhaul))
        if self.backhaul and self.altitude is None:  # with it, checked by check_altitude
            h_lo, h_hi = BACKHAUL_LINKS[self.backhaul_model].los_heights
            if not h_lo < self.h_uav <= h_hi:
                raise ScenarioError(
                    f"h_uav must be in ({h_lo:g}, {h_hi:g}] m with backhaul_model = "
                    f"{self.backhaul_model!r} (the LoS range of TR 36.777); got {self.h_uav:g} m"
                )
            if not self.h_uav > self.h_mbs:
                raise ScenarioError(
                    f"h_uav must exceed h_mbs ({self.h_mbs:g} m) with backhaul (the UAV is the "
                    f"aerial UE of TR 36.777); got {self.h_uav:g} m"
                )
        seed = self.shadowing_seed
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
                raise ScenarioError(
                    f"shadowing_seed must be null (no shadowing) or a whole number >= 0; "
                    f"got {seed!r}"
                )
            if not self.backhaul:
                raise ScenarioError(
                    "shadowing_seed applies to the MBS -> UAV backhaul link: it needs backhaul "
                    "= true"
                )
            setv(self, "shadowing_seed", int(seed))
        lo, hi = self.ue_square
        for name in ("mbs", "ue"):
            arr = _points(name, getattr(self, name))
            check_network_counts(**{name: arr.shape[0]})
            outside = np.flatnonzero(np.any((arr < lo) | (arr > hi), axis=1))
            if outside.size:
                i = int(outside[0])
                raise ScenarioError(
                    f"{name}[{i}] = {arr[i].tolist()} lies outside ue_square [{lo:g}, {hi:g}]^2 m"
                )
            setv(self, name, arr)
        flo, fhi = self.flight_square
        for name in ("start", "destination"):
            setv(self, name, _point(name, getattr(self, name)))
        self._settle_fleet()
        if not self.uavs:  # a fleet's entries are checked in it; these then go unused
            for name in ("start", "destination"):
                self._in_flight_square(name, getattr(self, name))
        if not (flo <= lo and hi <= fhi):
            raise ScenarioError(
                f"flight_square [{flo:g}, {fhi:g}] must contain ue_square [{lo:g}, {hi:g}]"
            )
        setv(self, "altitude", check_altitude(self))
        setv(self, "_hash", self._content_hash())

    def _settle_fleet(self) -> None:
        """Check ``uavs`` and ``separation``; one UAV given in ``uavs`` moves to ``start``,
        ``destination`` (and ``v_max``), the one-UAV form (:func:`~.fleet.check_fleet`)."""
        cls = type(self)
        uavs, sep, alone = check_fleet(
            self.uavs,
            self.separation,
            (self.start, self.destination),
            (cls.start, cls.destination),
            point=lambda name, value: self._in_flight_square(name, _point(name, value)),
            v_bounds=next((lo, hi) for name, lo, hi, _ in _SCALARS if name == "v_max"),
        )
        if alone is not None:
            object.__setattr__(self, "start", alone.start)
            object.__setattr__(self, "destination", alone.destination)
            if alone.v_max is not None:
                object.__setattr__(self, "v_max", alone.v_max)
        object.__setattr__(self, "uavs", uavs)
        object.__setattr__(self, "separation", sep)

    def _in_flight_square(self, name: str, xy: tuple[float, float]) -> tuple[float, float]:
        flo, fhi = self.flight_square
        if not (flo <= xy[0] <= fhi and flo <= xy[1] <= fhi):
            raise ScenarioError(
                f"{name} = [{xy[0]:g}, {xy[1]:g}] lies outside flight_square [{flo:g}, {fhi:g}]^2 m"
            )
        return xy

    # ------------------------------------------------------------------ identity
    def _content_hash(self) -> int:
        return hash(json.dumps(self.to_dict(), sort_keys=True))

    def __setstate__(self, state: dict[str, Any]) -> None:
        # A str's hash differs between processes: a copy unpickled elsewhere (Dask,
        # multiprocessing) hashes its content again, so equal scenarios hash alike there.
        self.__dict__.update(state)
        object.__setattr__(self, "_hash", self._content_hash())

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Scenario):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return self._hash

    # ------------------------------------------------------------------ derived
    @property
    def n_mbs(self) -> int:
        """Number of MBSs, M."""
        return int(self.mbs.shape[0])

    @property
    def n_ue(self) -> int:
        """Number of UEs, K."""
        return int(self.ue.shape[0])

    @property
    def t_min(self) -> float:
        """Shortest mission duration, ``|destination - start| / v_max`` [s] (of the slowest
        to arrive of several UAVs)."""
        if self.uavs:
            return fleet_of(self).t_min
        dx = self.destination[0] - self.start[0]
        dy = self.destination[1] - self.start[1]
        return math.hypot(dx, dy) / self.v_max

    def steps(self, T: float) -> int:
        """Number of steps ``N`` of a mission of duration ``T``, each ``T / N`` long.

        ``N = T / delta`` when ``T`` is a whole multiple of ``delta`` (to a relative 1e-9);
        otherwise ``N = ceil(T / delta)``, the fewest equal steps no longer than ``delta``
        (docs/model.md, *Time, metrics and results*).

        Raises
        ------
        MissionError
            If ``T`` is not a positive finite number or is below :attr:`t_min`.
        """
        return self._steps(T)[0]

    def whole_steps(self, T: float) -> bool:
        """Whether ``T`` is a whole multiple of ``delta`` (the step of the grid methods),
        checked as :meth:`steps` checks ``T``."""
        return self._steps(T)[1]

    def _steps(self, T: float) -> tuple[int, bool]:
        """``(N, whole)`` of :meth:`steps` and :meth:`whole_steps`."""
        if isinstance(T, bool) or not isinstance(T, int | float | np.number):
            raise MissionError(f"T must be a positive number of seconds; got {T!r}")
        T = float(T)
        if not (math.isfinite(T) and T > 0):
            raise MissionError(f"T must be a positive finite number of seconds; got {T!r}")
        if T < self.t_min:
            raise MissionError(
                f"T = {T:g} s is below T_min = {self.t_min:.4g} s "
                f"(|destination - start| / v_max): the mission is infeasible"
            )
        n = T / self.delta
        if not math.isfinite(n):  # a delta of a few denormals: more steps than a float holds
            raise MissionError(
                f"T = {T:g} s is more than {sys.float_info.max:.3g} steps of delta = "
                f"{self.delta:g} s; delta must be larger"
            )
        n_int = round(n)
        if n_int >= 1 and abs(n - n_int) <= _STEP_RTOL * max(1.0, n):
            return int(n_int), True
        return max(1, math.ceil(n)), False

    def replace(self, **changes: Any) -> Scenario:
        """Return a copy with some fields changed (validated again). New ``uavs`` replace
        every UAV: ``start`` and ``destination`` go back to their defaults unless given.

        Raises
        ------
        ScenarioError
            Naming an unknown field (and listing the valid ones) or a bad value.
        """
        unknown = sorted(set(changes) - SCENARIO_FIELDS)
        if unknown:
            raise ScenarioError(
                f"unknown scenario field(s) {', '.join(unknown)}; valid: "
                f"{', '.join(sorted(SCENARIO_FIELDS))}"
            )
        if "uavs" in changes:
            changes = {"start": type(self).start, "destination": type(self).destination} | changes
        return dataclasses.replace(self, **changes)

    # ------------------------------------------------------------------ I/O
    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict with every field; :meth:`from_dict` inverts it."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            if not f.init:
                continue
            value = getattr(self, f.name)
            if isinstance(value, np.ndarray):
                value = value.tolist()
            elif isinstance(value, tuple):
                value = list(value)
            out[f.name] = value
        if self.altitude is None:  # the dict of a scenario without the field
            out.pop("altitude")
        else:
            out["altitude"] = self.altitude.to_dict()
        return fleet_dict(self, out)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Scenario:
        """Build a scenario from a mapping.

        Only ``"mbs"`` and ``"ue"`` (lists of ``[x, y]`` in metres) are required;
        every other key overrides the default of the field of the same name.
        """
        if not isinstance(data, Mapping):
            raise ScenarioError(
                f"a scenario must be a JSON object with keys 'mbs' and 'ue'; "
                f"got {type(data).__name__}"
            )
        missing = [k for k in ("mbs", "ue") if k not in data]
        if missing:
            raise ScenarioError(f"scenario is missing the required key(s): {', '.join(missing)}")
        unknown = sorted((str(k) for k in set(data) - SCENARIO_FIELDS), key=str)
        if unknown:  # quoted: a key may be empty or end in a space
            raise ScenarioError(
                f"unknown scenario key(s) {', '.join(map(repr, unknown))}; valid: "
                f"{', '.join(sorted(SCENARIO_FIELDS))}"
            )
        return cls(**dict(data))

    @classmethod
    def from_json(cls, path: str | os.PathLike[str]) -> Scenario:
        """Read a scenario from a JSON file (see :meth:`from_dict`).

        The file is read with :func:`trajopt.util.io.read_json`: at most
        :data:`~trajopt.util.io.MAX_JSON_BYTES`, numbers of at most
        :data:`~trajopt.util.io.MAX_JSON_DIGITS` characters, nesting at most
        :data:`~trajopt.util.io.MAX_JSON_DEPTH` deep; every coordinate and numeric field must
        be a JSON number (a string or ``true`` is refused, naming the field).
        """
        from trajopt.util.io import JSONInputError, read_json

        if isinstance(path, bool) or not isinstance(path, str | os.PathLike):
            raise ScenarioError(
                f"a scenario file must be a path (str or os.PathLike); got {type(path).__name__}"
            )
        try:
            data = read_json(path, "scenario file")
        except JSONInputError as exc:
            raise ScenarioError(str(exc)) from None
        return cls.from_dict(data)

    def to_json(self, path: str | os.PathLike[str], *, mkdir: bool = False) -> None:
        """Write the scenario to ``path`` as JSON, atomically; a missing folder is refused,
        naming it, unless ``mkdir``."""
        from trajopt.util.io import save_json

        save_json(path, self.to_dict(), mkdir=mkdir)


# (field, exclusive lower bound, inclusive upper bound, unit) of every scalar field.
_SCALARS: tuple[tuple[str, float, float, str], ...] = (
    ("p_mbs_dbm", -100.0, 100.0, "dBm"),
    ("p_uav_dbm", -100.0, 100.0, "dBm"),
    ("h_uav", 0.0, 10_000.0, "m"),
    ("h_mbs", 0.0, 10_000.0, "m"),
    ("h_ue", 0.0, 10_000.0, "m"),
    ("carrier_mhz", 0.0, 1e6, "MHz"),
    ("v_max", 0.0, 1e4, "m/s"),
    ("delta", 0.0, 1e6, "s"),
    ("grid_spacing", 0.0, 1e6, "m"),
    ("alpha_los", 0.0, 10.0, ""),
    ("alpha_nlos", 0.0, 10.0, ""),
    ("los_alpha", 0.0, 1.0, ""),
    ("los_beta", 0.0, 1e6, "per km^2"),
    ("los_gamma", 0.0, 1e4, "m"),
    ("outage_threshold", 0.0, 1e3, "bps/Hz"),
    ("a_max", 0.0, 1e4, "m/s^2"),
    ("turn_rate_max_deg_s", 0.0, 3600.0, "deg/s"),
)

# (field, registry) of every field chosen from a registry.
#: The registries themselves, read when a scenario is made: a model a user registers
#: (``UAV_LINKS["mine"] = ...``) is a valid choice from then on.
_CHOICES: tuple[tuple[str, Mapping[str, Any]], ...] = (
    ("uav_link", UAV_LINKS),
    ("antenna", ANTENNAS),
    ("backhaul_model", BACKHAUL_LINKS),
    ("af", AF_FORMS),
    ("relay_share", SHARE_RULES),
)

#: Names of every field a scenario file or :meth:`Scenario.from_dict` may set.
SCENARIO_FIELDS: frozenset[str] = frozenset(f.name for f in dataclasses.fields(Scenario) if f.init)
