"""Altitude as a decision: the height range, the climb-rate limit and the altitude levels a
scenario's ``altitude`` key sets (docs/model.md, *Altitude as a decision*).

Without the key (``Scenario.altitude is None``) the UAV flies at the fixed ``h_uav`` and its
positions are horizontal ``(x, y)`` pairs. With it, the height ``h(t)`` is a decision in
``[min, max]``, its rate of change at most ``vz_max``, separate from the horizontal ``v_max``;
positions are ``(x, y, h)`` triples, and the start and the destination are at ``h_uav``. The
grid methods fly the levels ``min, min + spacing, ..., max``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import ScenarioError

if TYPE_CHECKING:
    from trajopt.model.links import PathLossModel
    from trajopt.model.scenario import Scenario

__all__ = ["ALTITUDE_KEYS", "ALTITUDE_RANGE", "Altitude", "check_altitude", "position_dims"]

#: The keys of a scenario's ``altitude`` and their defaults.
ALTITUDE_KEYS: dict[str, float] = {"min": 60.0, "max": 200.0, "vz_max": 5.0, "spacing": 20.0}
#: Every height and speed of the key lies in ``(0, ALTITUDE_RANGE]`` [m, m/s].
ALTITUDE_RANGE = 10_000.0
#: Relative tolerance of ``(max - min) / spacing`` being a whole number of levels.
_LEVEL_RTOL = 1e-9


@dataclass(frozen=True)
class Altitude:
    """The height as a decision.

    Parameters
    ----------
    min, max : float [m]
        The heights the UAV may fly at, ``[min, max]`` (60, 200).
    vz_max : float [m/s]
        The most vertical speed, ``|dh/dt| <= vz_max`` (5).
    spacing : float [m]
        Between the grid methods' altitude levels (20); it divides ``max - min``.
    """

    min: float = ALTITUDE_KEYS["min"]
    max: float = ALTITUDE_KEYS["max"]
    vz_max: float = ALTITUDE_KEYS["vz_max"]
    spacing: float = ALTITUDE_KEYS["spacing"]

    @property
    def levels(self) -> NDArray[np.float64]:
        """The altitude levels ``min + l spacing``, ``l = 0 .. L-1``, ``(L,)`` [m]."""
        n = round((self.max - self.min) / self.spacing) + 1
        return self.min + self.spacing * np.arange(n)

    def level_of(self, h: float) -> int | None:
        """The index of the level at height ``h`` (to 1e-6 m), or None if it is none."""
        k = round((h - self.min) / self.spacing)
        if 0 <= k < self.levels.shape[0] and abs(self.min + k * self.spacing - h) <= 1e-6:
            return int(k)
        return None

    def to_dict(self) -> dict[str, float]:
        """``{"min", "max", "vz_max", "spacing"}``, the scenario file's key."""
        return {k: float(getattr(self, k)) for k in ALTITUDE_KEYS}


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ScenarioError(f"altitude.{name} must be a number; got {value!r}")
    try:
        x = float(value)
    except OverflowError:
        x = math.inf
    if not (math.isfinite(x) and 0.0 < x <= ALTITUDE_RANGE):
        unit = "m/s" if name == "vz_max" else "m"
        raise ScenarioError(
            f"altitude.{name} must be a finite number in (0, {ALTITUDE_RANGE:g}] {unit}; "
            f"got {value!r}"
        )
    return x


def _parse(value: Any) -> Altitude:
    """The :class:`Altitude` of a mapping (missing keys take their defaults) or itself."""
    if isinstance(value, Altitude):
        value = value.to_dict()
    if not isinstance(value, Mapping):
        raise ScenarioError(
            "altitude must be null (a fixed height h_uav) or an object with keys "
            f"{', '.join(ALTITUDE_KEYS)}; got {type(value).__name__}"
        )
    unknown = sorted(str(k) for k in set(value) - set(ALTITUDE_KEYS))
    if unknown:
        raise ScenarioError(
            f"unknown altitude key(s) {', '.join(map(repr, unknown))}; valid: "
            f"{', '.join(ALTITUDE_KEYS)}"
        )
    return Altitude(**{k: _number(k, value.get(k, d)) for k, d in ALTITUDE_KEYS.items()})


def _in_link_range(alt: Altitude, model: PathLossModel, field: str) -> None:
    """Refuse a height range beyond what the link model ``model`` is valid for."""
    if model.heights is None:
        return
    lo, hi = model.heights
    below = alt.min <= lo if model.heights_open_below else alt.min < lo
    if below or alt.max > hi:
        span = f"({lo:g}, {hi:g}]" if model.heights_open_below else f"[{lo:g}, {hi:g}]"
        raise ScenarioError(
            f"altitude [{alt.min:g}, {alt.max:g}] m must lie within {span} m with {field} = "
            f"{model.name!r} (the heights its law is valid for)"
        )


def check_altitude(sc: Scenario) -> Altitude | None:
    """Validate ``sc.altitude`` against the rest of the scenario.

    Returns
    -------
    Altitude or None
        The parsed key (None: the height is fixed at ``h_uav``).

    Raises
    ------
    ScenarioError
        Naming the key and its allowed range: a height or speed outside ``(0, 10 000]``,
        ``max <= min``, a ``spacing`` that does not divide ``max - min``, ``h_uav`` (the
        start and destination height) outside ``[min, max]``, ``min`` not above ``h_ue``,
        a range beyond the UAV -> UE link's (Hata: 30 to 200 m) or, with the backhaul,
        the MBS -> UAV link's valid heights or not above ``h_mbs``; shadowing with it. A fleet
        (``uavs``) shares the one key: every UAV flies its own height in the range, starting
        and ending at ``h_uav``.
    """
    from trajopt.model.links import BACKHAUL_LINKS, UAV_LINKS

    if sc.altitude is None:
        return None
    alt = _parse(sc.altitude)
    if not alt.max > alt.min:
        raise ScenarioError(
            f"altitude.max must exceed altitude.min ({alt.min:g} m); got {alt.max:g} m"
        )
    n = (alt.max - alt.min) / alt.spacing
    if not (alt.spacing <= alt.max - alt.min and abs(n - round(n)) <= _LEVEL_RTOL * n):
        raise ScenarioError(
            f"altitude.spacing must divide max - min = {alt.max - alt.min:g} m into whole "
            f"levels (in (0, {alt.max - alt.min:g}] m); got {alt.spacing:g} m"
        )
    if not alt.min > sc.h_ue:
        raise ScenarioError(f"altitude.min must exceed h_ue ({sc.h_ue:g} m); got {alt.min:g} m")
    if not alt.min <= sc.h_uav <= alt.max:
        raise ScenarioError(
            f"h_uav (the start and destination height) must lie within altitude "
            f"[{alt.min:g}, {alt.max:g}] m; got {sc.h_uav:g} m"
        )
    _in_link_range(alt, UAV_LINKS[sc.uav_link], "uav_link")
    if sc.backhaul:
        _in_link_range(alt, BACKHAUL_LINKS[sc.backhaul_model], "backhaul_model")
        if not alt.min > sc.h_mbs:
            raise ScenarioError(
                f"altitude.min must exceed h_mbs ({sc.h_mbs:g} m) with backhaul (the UAV is "
                f"the aerial UE of TR 36.777); got {alt.min:g} m"
            )
    if sc.shadowing_seed is not None:
        raise ScenarioError(
            "shadowing_seed must be null with altitude: the frozen draw per MBS is of one "
            "height (Table B-3's sigma depends on it)"
        )
    return alt


def position_dims(sc: Scenario) -> int:
    """The length of one UAV position of ``sc``: 3 with altitude ``(x, y, h)``, else 2."""
    return 2 if sc.altitude is None else 3
