"""Named problems beyond the paper's square kilometre: a seeded network, its mission and its
duration, by name (:data:`PRESETS`, a registry open to users).

``city`` is a district of 5 km x 5 km at a dense urban load: 50 MBSs and 10,000 UEs (400 per
km^2) uniform in ``[0, 5000]^2`` m, the UAV flying in the square 100 m wider on each side,
from (0, 0) to (5000, 5000) m in ``T`` = 800 s (``T_min`` = 399.5 s) of ``delta`` = 8 s
steps, on a 50 m DP grid (105 x 105 nodes; its 25 moves span up to ``2 sqrt 2`` grid steps,
141.4 m, within ``V_max delta`` = 141.6 m). The paper's physics (Table I) are kept.

A preset is a :class:`~trajopt.problem.problem.Problem` (:meth:`Preset.problem`) and a
scenario file (:meth:`Preset.to_dict`: the scenario's fields with ``T`` and ``objective``,
which ``trajopt solve`` and ``trajopt compare`` read back).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from trajopt.errors import lookup
from trajopt.model.network import make_scenario
from trajopt.model.scenario import Scenario
from trajopt.problem.problem import Problem

__all__ = ["PRESETS", "Preset", "get_preset"]


@dataclass(frozen=True)
class Preset:
    """A named problem: a seeded network of :func:`~trajopt.model.network.make_scenario`,
    the scenario fields that set its squares and mission, a duration and an objective.

    Attributes
    ----------
    name : str
    description : str
    layout : mapping
        The layout's parameters (``n_mbs``, ``n_ue`` of ``fixed``).
    fields : mapping
        Scenario fields (``ue_square``, ``flight_square``, ``start``, ``destination``,
        ``delta``, ``grid_spacing``...).
    T : float [s]
    objective : str
    seed : int
        The network's seed when none is given.
    """

    name: str
    description: str
    layout: Mapping[str, Any]
    fields: Mapping[str, Any]
    T: float
    objective: str = "pf"
    seed: int = 0
    layout_name: str = field(default="fixed")

    def scenario(self, seed: int | None = None, **overrides: Any) -> Scenario:
        """The preset's network, drawn with ``seed`` (default :attr:`seed`); ``overrides``
        change scenario fields."""
        return make_scenario(
            self.seed if seed is None else seed,
            self.layout_name,
            **dict(self.layout),
            **{**dict(self.fields), **overrides},
        )

    def problem(self, seed: int | None = None, **overrides: Any) -> Problem:
        """The preset as a :class:`~trajopt.problem.problem.Problem`."""
        return Problem(self.scenario(seed, **overrides), self.T, self.objective)

    def to_dict(self, seed: int | None = None) -> dict[str, Any]:
        """The preset as a scenario file: every scenario field, ``T`` and ``objective``."""
        return {**self.scenario(seed).to_dict(), "T": self.T, "objective": self.objective}


#: Registry of presets by name.
PRESETS: dict[str, Preset] = {
    "city": Preset(
        "city",
        "5 km x 5 km district: 50 MBSs, 10,000 UEs, (0, 0) -> (5000, 5000) m in 800 s, "
        "50 m DP grid",
        layout={"n_mbs": 50, "n_ue": 10_000},
        fields={
            "ue_square": (0.0, 5000.0),
            "flight_square": (-100.0, 5100.0),
            "start": (0.0, 0.0),
            "destination": (5000.0, 5000.0),
            "delta": 8.0,
            "grid_spacing": 50.0,
        },
        T=800.0,
    ),
}


def get_preset(name: str) -> Preset:
    """The preset ``name``; an unknown name lists the valid ones."""
    return lookup(PRESETS, name, "preset")
