r"""The study "does altitude pay": the height as a decision against the paper's fixed 120 m.

For each UAV -> UE link model of the ``pathloss`` study (Okumura-Hata, FSPL, the mixture
link) without and with the backhaul of the ``backhaul`` studies (the UAV as a two-hop AF
relay, TR 36.777 UMa-AV on the MBS -> UAV hop), two flights of the same networks by the exact
DP with the ``pf`` scheduler:

* ``fixed``: the paper's flight at ``h_uav`` = 120 m (:class:`~trajopt.model.scenario.Scenario`
  without ``altitude``);
* ``free``: the height a decision, :data:`ALTITUDE` (60 to 200 m, 5 m/s, levels every 20 m:
  the model's defaults), by the DP over the grid x 8 levels (docs/altitude.md).

Both are exact on their grids and the fixed flight's grid is the free one's at the level of
120 m, so on every network the free flight's ``J`` is at least the fixed one's: the gain
:math:`(J_{free} - J_{fixed}) / |J_{fixed}|` is what choosing the height is worth. Hata's
validity range (30 to 200 m) holds the whole range. The study runs over the sweep's T grid.

The module holds the study as plain data (:data:`ALTITUDE_STUDY`, :func:`altitude_variants`),
which the registry (:data:`trajopt.studies.definitions.STUDIES`) turns into its entry.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from trajopt.model.altitude import ALTITUDE_KEYS

__all__ = [
    "ALTITUDE",
    "ALTITUDE_STUDY",
    "BACKHAUL_CASES",
    "FLIGHTS",
    "LINKS",
    "altitude_variants",
    "case_of",
]

#: The free flight's height range and levels: the model's defaults (60 to 200 m, 5 m/s,
#: levels every 20 m, 8 of them, 120 m among them).
ALTITUDE: dict[str, float] = dict(ALTITUDE_KEYS)
#: The UAV -> UE link models (``Scenario.uav_link``) and their legend names, the
#: ``pathloss`` study's.
LINKS: dict[str, str] = {"hata": "OHPLM", "fspl": "FSPL", "mixture": "MPLM"}
#: Without and with the backhaul (``Scenario.backhaul``), the ``backhaul`` study's settings.
BACKHAUL_CASES: dict[str, bool] = {"no backhaul": False, "backhaul": True}
#: The two flights: their variant-name suffix and the Scenario fields they add.
FLIGHTS: dict[str, Mapping[str, Any]] = {"fixed": {}, "free": {"altitude": ALTITUDE}}


def case_of(scenario: Mapping[str, Any]) -> tuple[str, bool, str]:
    """``(uav_link, backhaul, flight)`` of the Scenario fields of one of the study's variants."""
    flight = "free" if scenario.get("altitude") is not None else "fixed"
    return str(scenario["uav_link"]), bool(scenario["backhaul"]), flight


def altitude_variants() -> tuple[dict[str, Any], ...]:
    """The study's variants, as the fields of each
    :class:`~trajopt.studies.definitions.Variant`: every link model x backhaul, the fixed and
    the free flight, by the exact DP (``pf``)."""
    out = []
    for link, link_label in LINKS.items():
        for bh_label, backhaul in BACKHAUL_CASES.items():
            for flight, extra in FLIGHTS.items():
                height = "free altitude" if extra else "120 m"
                out.append(
                    {
                        "name": f"{link}{'-backhaul' if backhaul else ''}-{flight}",
                        "label": f"{link_label}, {bh_label}, {height}",
                        "method": "dp",
                        "scenario": {"uav_link": link, "backhaul": backhaul, **extra},
                        "extra": False,
                    }
                )
    return tuple(out)


#: The fields of the study's :class:`~trajopt.studies.definitions.Study` but its variants
#: (:func:`altitude_variants`): it runs when named, over the sweep's T grid, with no extra rows.
ALTITUDE_STUDY: dict[str, Any] = {
    "name": "altitude",
    "title": "Does altitude pay: the height as a decision against the fixed 120 m",
    "paper_figure": "(none: beyond the paper, altitude as a decision)",
    "trajectories": False,
    "extras": False,
    "default": False,
    "question": "the gain in J (PF) of the exact DP over the grid x 8 altitude levels "
    "(60-200 m, 5 m/s) over the exact DP at the fixed 120 m, on the same networks, for each "
    "UAV -> UE link model (OHPLM, FSPL, MPLM) without and with the backhaul, with the height "
    "flown",
}
