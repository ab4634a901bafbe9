"""The registry of the paper's studies (its figures of sections 3 to 7).

A :class:`Study` compares a few :class:`Variant` s (schedulers, UAV -> UE path-loss
models, backhaul settings, antennas, or the DP against its Bezier smoothing) over
seeded random networks and a grid of mission durations ``T``. Each variant fixes the
per-step objective, the comparison row that solves it (a key of
:data:`trajopt.compare.presets.COMPARE_METHODS`) and the :class:`~trajopt.model.scenario.Scenario`
fields it overrides. Adding a study is adding one entry to :data:`STUDIES`.

Settings follow the paper's text: sections 3 and 4 use the DP on the Okumura-Hata
UAV -> UE link; "for the following sections, we will consider trajectories smoothed
by Bezier curves" (end of section 4), so sections 5 to 7 use ``dp+bezier``; the
backhaul study uses "OHPLM for MBS-to-UE link and MPLM for UAV-to-UE link" (end of
section 5); the antenna study is "under backhaul, considering OHPLM" (figure
``pf_cap_ant2``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from trajopt.errors import TrajoptError, lookup
from trajopt.studies import city
from trajopt.studies.altitude import ALTITUDE_STUDY, altitude_variants
from trajopt.studies.fleet import FLEET_SQUARE, perimeter_fleet

__all__ = [
    "AXES",
    "BOUND_ROW",
    "DEFAULT_STUDIES",
    "EXTRA_METHODS",
    "FLEET_SIZES",
    "FULL_T_GRID",
    "QUICK_T_GRID",
    "SATURATION_T_EXTRA",
    "STUDIES",
    "STUDY_BOUND_SETTINGS",
    "T_MAIN",
    "Study",
    "Variant",
    "check_t_grid",
    "get_study",
]

#: Mission duration [s] of the paper's trajectory panels and of the NLP/MIP runs.
T_MAIN: float = 240.0

#: Default grid of mission durations [s]: from just above T_min = 1414.2 / 17.7 = 79.9 s
#: (80 s, the first multiple of delta = 8 s above it) to 800 s, where the mean pf capacity
#: of the DP has made about 95% of its gain from 80 s to 1600 s (measured on seeds 0..4,
#: 4 MBSs, before choosing; the ``saturation`` study measures it again on every full run
#: and the report states it from those numbers). Every value is a multiple of delta.
FULL_T_GRID: tuple[float, ...] = (
    80.0,
    120.0,
    160.0,
    200.0,
    240.0,
    320.0,
    400.0,
    480.0,
    640.0,
    800.0,
)
#: The ``--quick`` grid: T_min's neighbour and the paper's T = 240 s.
QUICK_T_GRID: tuple[float, ...] = (80.0, 240.0)
#: Longer durations [s] the ``saturation`` study adds to the grid (full runs only).
SATURATION_T_EXTRA: tuple[float, ...] = (960.0, 1200.0, 1600.0)

#: Comparison rows also run at ``T_MAIN`` on every variant whose ``extra`` is true (when
#: registered), so the report can say whether the continuous optimum (NLP warm-started
#: from the DP, or successive convexification, the method most of the field uses) or the
#: MIP changes a study's conclusion. ``dp`` is there so that studies swept with
#: ``dp+bezier`` have the unsmoothed reference as well. The OCP rows (seconds each) and
#: :data:`BOUND_ROW` (``trajopt reproduce --bound``) are left to
#: ``SweepConfig(extra_methods=...)``.
EXTRA_METHODS: tuple[str, ...] = ("dp", "ipopt-warm", "sca", "mip")

#: The extra "method" that is no trajectory but the certified upper bound on the optimum
#: (:func:`trajopt.upper_bound`): its row's ``objective`` is the bound, and the report gives
#: every other method's certified gap ``(UB - J) / |J|`` on the same networks.
BOUND_ROW = "bound"
#: The bound's settings in the studies: 10 m cells, 1.2 s and within 0.16 % of the best
#: trajectory known on the paper's network (docs/bound.md), a third of the 5 m default's time.
STUDY_BOUND_SETTINGS: dict[str, Any] = {"cell": 10.0}


#: What a study sweeps: the mission duration T over the sweep's T grid (the paper's
#: figures), the fleet size U (one variant per U, every run at ``t_main``), or nothing but
#: the networks (its variants side by side on each, every run at ``t_main``).
AXES: tuple[str, ...] = ("T", "uavs", "networks")


def _frozen(mapping: Mapping[str, Any] | None) -> Mapping[str, Any]:
    return MappingProxyType(dict(mapping or {}))


@dataclass(frozen=True)
class Variant:
    """One line of a study's figures.

    Attributes
    ----------
    name : str
        The ``variant`` column of ``runs.csv`` (``"pf"``, ``"mixture"``, ``"backhaul"``...).
    label : str
        Legend text.
    objective : str
        Per-step objective (key of :data:`trajopt.problem.objectives.OBJECTIVES`).
    method : str
        Comparison row swept over T (key of :data:`trajopt.compare.presets.COMPARE_METHODS`).
    scenario : mapping
        :class:`~trajopt.model.scenario.Scenario` fields this variant sets (on top of the
        study's ``base``).
    extra : bool
        Whether :data:`EXTRA_METHODS` also run on this variant at ``T_MAIN``.
    """

    name: str
    label: str
    objective: str = "pf"
    method: str = "dp"
    scenario: Mapping[str, Any] = field(default_factory=dict)
    extra: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "scenario", _frozen(self.scenario))


@dataclass(frozen=True)
class Study:
    """One figure of the paper: variants compared over networks and mission durations.

    Attributes
    ----------
    name : str
        Registry key and the ``study`` column.
    title : str
    paper_figure : str
        The figure's LaTeX label in the paper (``pf_cap_sch``...).
    variants : tuple of Variant
        In legend order; the first is the study's default (main) case.
    base : mapping
        Scenario fields shared by every variant.
    n_mbs : tuple of int
        Network sizes swept (fixed layout: exactly that many MBSs).
    trajectories : bool
        Whether the study has the "(a) trajectories over the SIR map" panel.
    saturation : bool
        Whether the T grid is extended by :data:`SATURATION_T_EXTRA` (full runs).
    extras : bool
        Whether :data:`EXTRA_METHODS` run at ``T_MAIN`` on its variants.
    main_n_mbs : int
        Network size of the main case (trajectory panel, extra methods): 4, the paper's.
    question : str
        What the figure compares, for the report.
    axis : str
        What the study sweeps (:data:`AXES`): ``"T"``, its variants over the sweep's T grid;
        ``"uavs"``, one variant per fleet size, every run at ``t_main``.
    extra_methods : tuple of str or None
        The comparison rows run at ``t_main`` on its variants besides their own, in place of
        the sweep's ``extra_methods`` (None: the sweep's).
    quick_variants : tuple of Variant or None
        The variants of a ``--quick`` run (None: ``variants``).
    default : bool
        Whether a sweep that names no study runs it (:data:`DEFAULT_STUDIES`); the others
        run when named (``trajopt reproduce --studies NAME``).
    n_ue, quick_n_ue : int or None
        UEs per network of a full and of a quick run (None: the sweep's ``n_ue``).
    t_main : float or None [s]
        The one mission duration of a study over another axis than T (None: the sweep's
        ``t_main``).
    """

    name: str
    title: str
    paper_figure: str
    variants: tuple[Variant, ...]
    base: Mapping[str, Any] = field(default_factory=dict)
    n_mbs: tuple[int, ...] = (4,)
    trajectories: bool = True
    saturation: bool = False
    extras: bool = True
    main_n_mbs: int = 4
    question: str = ""
    axis: str = "T"
    extra_methods: tuple[str, ...] | None = None
    quick_variants: tuple[Variant, ...] | None = None
    default: bool = True
    n_ue: int | None = None
    quick_n_ue: int | None = None
    t_main: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "base", _frozen(self.base))
        lookup({a: a for a in AXES}, self.axis, f"axis of study {self.name!r}")
        for variants in (self.variants, self.quick_variants or self.variants):
            names = [v.name for v in variants]
            if not names or len(set(names)) != len(names):
                raise TrajoptError(f"study {self.name!r} needs distinct variant names; got {names}")
        if self.main_n_mbs not in self.n_mbs:
            raise TrajoptError(
                f"study {self.name!r}: main_n_mbs = {self.main_n_mbs} must be one of {self.n_mbs}"
            )

    def variant(self, name: str) -> Variant:
        """The variant called ``name``."""
        return lookup({v.name: v for v in self.variants}, name, f"variant of {self.name!r}")

    def scenario_fields(self, variant: Variant) -> dict[str, Any]:
        """The Scenario fields of ``variant``: the study's ``base`` updated by the variant's."""
        return {**self.base, **variant.scenario}

    def t_grid(self, grid: tuple[float, ...], quick: bool) -> tuple[float, ...]:
        """The mission durations of this study for the sweep's ``grid``."""
        if self.saturation and not quick:
            return tuple(sorted({*grid, *SATURATION_T_EXTRA}))
        return tuple(grid)

    def run_grid(self, grid: tuple[float, ...], t_main: float, quick: bool) -> tuple[float, ...]:
        """The mission durations this study runs: :meth:`t_grid`, or ``(t_main,)`` (its own,
        :meth:`main_t`) for a study over another axis."""
        if self.axis == "T":
            return self.t_grid(grid, quick)
        return (self.main_t(t_main),)

    def main_t(self, t_main: float) -> float:
        """The duration [s] of the trajectory panel and of the extra methods: the study's own
        (over another axis than T), else the sweep's ``t_main``."""
        return float(t_main if self.t_main is None or self.axis == "T" else self.t_main)

    def run_n_ue(self, n_ue: int, quick: bool) -> int:
        """The UEs per network of a run: the study's own, else the sweep's ``n_ue``."""
        own = self.quick_n_ue if quick else self.n_ue
        return int(n_ue if own is None else own)

    def run_variants(self, quick: bool) -> tuple[Variant, ...]:
        """The variants of a run: :attr:`quick_variants` in a quick one (when given)."""
        return self.quick_variants if quick and self.quick_variants else self.variants

    def extras_of(self, sweep_extras: tuple[str, ...]) -> tuple[str, ...]:
        """The rows run at ``t_main`` besides the variants' own: the study's, else the
        sweep's."""
        return sweep_extras if self.extra_methods is None else self.extra_methods


_SCHED = Study(
    name="schedulers",
    title="Scheduling criteria: PF rate, max sum-rate and 5th-percentile rate",
    paper_figure="pf_cap_sch",
    variants=(
        Variant("pf", "PF rate", objective="pf"),
        Variant("sum", "Max sum-rate", objective="sum"),
        Variant("p5", "5pSE rate", objective="p5"),
    ),
    n_mbs=(2, 3, 4),
    question="per-UE capacity and outage of the three schedulers' optimal DP trajectories "
    "against T, for 2, 3 and 4 MBSs (Okumura-Hata on every link)",
)

_BEZIER = Study(
    name="bezier",
    title="UAV mobility constraint: DP trajectory against its Bezier smoothing",
    paper_figure="pf_cap_bez",
    variants=(
        Variant("dp", "PF rate (DP)", method="dp"),
        Variant("bezier", "Smooth PF (Bezier)", method="dp+bezier", extra=False),
    ),
    question="capacity and outage of the PF DP trajectory and of the Bezier curve with the "
    "DP waypoints as control points, against T (Okumura-Hata)",
)

#: The three UAV -> UE path-loss models, Bezier-smoothed DP (used with and without backhaul).
_PATHLOSS_VARIANTS = (
    Variant("hata", "OHPLM", method="dp+bezier", scenario={"uav_link": "hata"}),
    Variant("mixture", "MPLM", method="dp+bezier", scenario={"uav_link": "mixture"}),
    Variant("fspl", "FSPL", method="dp+bezier", scenario={"uav_link": "fspl"}),
)

_PATHLOSS = Study(
    name="pathloss",
    title="Path-loss models on the UAV -> UE link: OHPLM, MPLM and FSPL",
    paper_figure="pf_cap_pl",
    variants=_PATHLOSS_VARIANTS,
    question="capacity and outage of the Bezier-smoothed PF trajectories with each UAV -> UE "
    "path-loss model (MBS -> UE always Okumura-Hata), against T",
)

_BACKHAUL = Study(
    name="backhaul",
    title="Backhaul constraint: the UAV as an amplify-and-forward relay",
    paper_figure="pf_cap_back",
    base={"uav_link": "mixture"},
    variants=(
        Variant(
            "no-backhaul", "Without backhaul", method="dp+bezier", scenario={"backhaul": False}
        ),
        Variant("backhaul", "With backhaul", method="dp+bezier", scenario={"backhaul": True}),
    ),
    question="capacity and outage of the Bezier-smoothed PF trajectories with an ideal backhaul "
    "and with the UAV as a two-hop AF relay (TR 36.777 UMa-AV backhaul; MPLM on UAV -> UE)",
)

_BACKHAUL_PL = Study(
    name="backhaul-pathloss",
    title="Backhaul constraint with each UAV -> UE path-loss model",
    paper_figure="pf_cap_back2",
    base={"backhaul": True},
    trajectories=False,
    variants=_PATHLOSS_VARIANTS,
    question="capacity and outage of the Bezier-smoothed PF trajectories under backhaul, for "
    "each UAV -> UE path-loss model, against T",
)

_ANTENNA = Study(
    name="antenna",
    title="3D antenna radiation: omnidirectional against crossed dipoles, under backhaul",
    paper_figure="pf_cap_ant2",
    base={"backhaul": True, "uav_link": "hata"},
    variants=(
        Variant("omni", "Omnidirectional", method="dp+bezier", scenario={"antenna": "omni"}),
        Variant("dipole", "Crossed dipoles", method="dp+bezier", scenario={"antenna": "dipole"}),
    ),
    question="capacity and outage of the Bezier-smoothed PF trajectories under backhaul with "
    "omnidirectional antennas and with crossed dipoles at the UAV and MBSs (OHPLM), against T",
)

_SATURATION = Study(
    name="saturation",
    title="Where capacity saturates in T (choice of the T grid)",
    paper_figure="(none: supports the T grid)",
    variants=(Variant("pf", "PF rate (DP)", objective="pf"),),
    trajectories=False,
    saturation=True,
    extras=False,
    question="mean PF capacity of the DP against T up to 1600 s, to show where it saturates",
)

#: Fleet sizes of the fleet-size study, and of its quick run.
FLEET_SIZES: tuple[int, ...] = (1, 2, 3, 4, 5)
_QUICK_FLEET_SIZES: tuple[int, ...] = (1, 2, 3)
#: The quick run's coarse grid: 200 m nodes (8 x 8 over [-200, 1200]^2, the UE square's
#: corners among them) and 16 s steps (so that a step still reaches the diagonal neighbour,
#: 283 m <= 17.7 m/s x 16 s), N = 15 at T = 240 s.
_QUICK_FLEET_GRID: dict[str, Any] = {
    "grid_spacing": 200.0,
    "flight_square": (-200.0, 1200.0),
    "delta": 16.0,
}


def _fleet_variant(n_uav: int, grid: Mapping[str, Any]) -> Variant:
    """The fleet-size study's variant of ``U = n_uav`` on the grid fields ``grid``: the UAVs of
    :func:`~trajopt.studies.fleet.perimeter_fleet`; the exact DP for one and two UAVs (the
    joint DP), the coordinate-descent heuristic beyond."""
    spacing = float(grid.get("grid_spacing", 100.0))
    uavs = perimeter_fleet(n_uav, FLEET_SQUARE, spacing)
    mission: dict[str, Any] = (
        {"start": tuple(uavs[0]["start"]), "destination": tuple(uavs[0]["destination"])}
        if n_uav == 1  # the one-UAV form: the paper's mission, its runs shared
        else {"uavs": uavs}
    )
    return Variant(
        f"U{n_uav}",
        f"{n_uav} UAV" + ("s" if n_uav > 1 else ""),
        method="dp" if n_uav <= 2 else "dp-coordinate",
        scenario={**grid, **mission},
    )


_FLEET = Study(
    name="fleet-size",
    title="How many UAVs pay: J and capacity against the fleet size",
    paper_figure="(none: beyond the paper, several UAVs)",
    variants=tuple(_fleet_variant(u, {}) for u in FLEET_SIZES),
    quick_variants=tuple(_fleet_variant(u, _QUICK_FLEET_GRID) for u in _QUICK_FLEET_SIZES),
    axis="uavs",
    extra_methods=("ipopt-warm",),
    default=False,
    question="J (PF), the sum and the least per-UE capacity against the number of UAVs "
    "U = 1..5, each crossing the square through its centre from a point of its edge "
    "(trajopt/studies/fleet.py), 50 m apart as flown: the exact DP for U = 1 and 2 (the "
    "joint DP), the coordinate-descent heuristic beyond, and the joint NLP warm-started "
    "from them",
)

_CITY = Study(
    name="city",
    title="A city district: the DP against its Bezier smoothing on 5 km x 5 km networks",
    paper_figure="(none: beyond the paper, the city preset)",
    variants=(
        Variant("dp", "PF rate (DP)", method="dp", scenario=city.CITY_FIELDS),
        Variant("bezier", "Smooth PF (Bezier)", method="dp+bezier", scenario=city.CITY_FIELDS),
    ),
    quick_variants=(
        Variant("dp", "PF rate (DP)", method="dp", scenario=city.QUICK_CITY_FIELDS),
        Variant(
            "bezier", "Smooth PF (Bezier)", method="dp+bezier", scenario=city.QUICK_CITY_FIELDS
        ),
    ),
    n_mbs=(city.CITY_N_MBS,),
    main_n_mbs=city.CITY_N_MBS,
    n_ue=city.CITY_N_UE,
    quick_n_ue=city.QUICK_CITY_N_UE,
    t_main=city.CITY_T,
    axis="networks",
    extra_methods=(),
    default=False,
    question=city.CITY_QUESTION,
)

#: The studies, by name, in report order.
STUDIES: dict[str, Study] = {
    s.name: s
    for s in (
        _SCHED,
        _BEZIER,
        _PATHLOSS,
        _BACKHAUL,
        _BACKHAUL_PL,
        _ANTENNA,
        _SATURATION,
        _FLEET,
        Study(**ALTITUDE_STUDY, variants=tuple(Variant(**v) for v in altitude_variants())),
        _CITY,
    )
}
#: The studies a sweep runs when it names none: the paper's (``fleet-size`` takes minutes per
#: network and runs when named).
DEFAULT_STUDIES: tuple[str, ...] = tuple(n for n, s in STUDIES.items() if s.default)


def get_study(name: str) -> Study:
    """Look a study up; an unknown name lists the valid ones."""
    return lookup(STUDIES, name, "study")


def check_t_grid(grid: tuple[float, ...], t_min: float, delta: float) -> tuple[float, ...]:
    """Validate a T grid: sorted distinct multiples of ``delta`` [s], each at least ``t_min``.

    Raises
    ------
    TrajoptError
        Naming the first bad value.
    """
    out = []
    for T in grid:
        if not (isinstance(T, int | float) and math.isfinite(T) and T >= t_min):
            raise TrajoptError(
                f"T grid values must be finite and >= T_min = {t_min:.4g} s; got {T!r}"
            )
        if abs(T / delta - round(T / delta)) > 1e-9:
            raise TrajoptError(f"T grid values must be multiples of delta = {delta:g} s; got {T!r}")
        out.append(float(T))
    if not out or sorted(set(out)) != out:
        raise TrajoptError(f"the T grid must be non-empty, sorted and distinct; got {list(grid)}")
    return tuple(out)
