r"""The networks of the ``city`` study: the ``city`` preset's district, and its quick form.

The study (:data:`trajopt.studies.definitions.STUDIES` ``["city"]``) runs the DP and its
Bezier smoothing on seeded networks of the ``city`` preset
(:data:`trajopt.problem.presets.PRESETS`): 50 MBSs and 10,000 UEs in a 5 km square, from
(0, 0) to (5000, 5000) m in ``T`` = 800 s of ``delta`` = 8 s, on the 50 m grid (11,025
nodes, 25 moves). Each network is ``make_scenario(seed, "fixed", n_mbs=50, n_ue=10_000,
**CITY_FIELDS)``, the preset's own scenario for that seed.

Its ``--quick`` form keeps the district, its 50 MBSs, its mission and ``T`` but draws
1,000 UEs and flies a 250 m grid of 20 s steps (the flight square one grid step wider than
the UEs' on each side, so that the corners are nodes; a 20 s step reaches the diagonal
neighbour, :math:`250 \sqrt 2 = 353.6 \le 17.7 \times 20 = 354` m): 529 nodes and 40
steps, a fraction of a second a network.

The smooth methods are not in it: on one city network the waypoint NLP takes minutes
(docs/scaling.md: 359 s, 0.36 GB) and the OCP more than half an hour; a study that wants
them is the same study with ``extra_methods=("ipopt-warm",)`` registered under its own name
(each request is estimated on its worker before it runs, and refused when it would not fit).
"""

from __future__ import annotations

from typing import Any

from trajopt.problem.presets import get_preset

__all__ = [
    "CITY_FIELDS",
    "CITY_N_MBS",
    "CITY_N_UE",
    "CITY_PRESET",
    "CITY_QUESTION",
    "CITY_T",
    "QUICK_CITY_FIELDS",
    "QUICK_CITY_N_UE",
]

#: The preset the study's networks are drawn from.
CITY_PRESET = "city"
_PRESET = get_preset(CITY_PRESET)
#: Scenario fields of a city network (the preset's squares, mission, step and grid).
CITY_FIELDS: dict[str, Any] = dict(_PRESET.fields)
#: MBSs and UEs of a city network, and the mission duration [s].
CITY_N_MBS: int = int(_PRESET.layout["n_mbs"])
CITY_N_UE: int = int(_PRESET.layout["n_ue"])
CITY_T: float = float(_PRESET.T)
#: The quick form: 1,000 UEs, a 250 m grid over a square one step wider, 20 s steps.
QUICK_CITY_N_UE = 1_000
QUICK_CITY_FIELDS: dict[str, Any] = {
    **CITY_FIELDS,
    "flight_square": (-250.0, 5250.0),
    "grid_spacing": 250.0,
    "delta": 20.0,
}
CITY_QUESTION = (
    "J (PF) and the per-UE capacity of the exact DP and of its Bezier smoothing on seeded "
    f"networks of the `{CITY_PRESET}` preset (5 km square, {CITY_N_MBS} MBSs, "
    f"{CITY_N_UE:,} UEs, T = {CITY_T:g} s, 50 m grid), and what each network costs the "
    "workers in time and memory"
)
