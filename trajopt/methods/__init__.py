"""The methods layer: a formulation, a solver and a pipeline (continuation, warm starts,
the DP-then-LP start of the MIP) combined into one ``run(problem, **options) -> Solution``.

:data:`METHODS` is the registry :func:`trajopt.solve` looks methods up in; a method's options
are its keyword-only parameters, checked from its signature. Entries name their function as
``"module:function"`` and import it on first use, so that the registry costs nothing to load
and a DP solve never imports CasADi or CVXPY. Adding a method is a module and an entry.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any

from trajopt.errors import TrajoptError, did_you_mean, lookup
from trajopt.model.fleet import MAX_UAVS
from trajopt.result import Solution

if TYPE_CHECKING:
    from trajopt.problem.problem import Problem

__all__ = ["METHODS", "SUPPORT_COLUMNS", "Method", "get_method", "support_matrix"]


@dataclass(frozen=True)
class Method:
    """A named way to solve a :class:`~trajopt.problem.problem.Problem`.

    Parameters
    ----------
    name : str
    target : callable or str
        ``run(problem, **options) -> Solution``, or where to find it as
        ``"package.module:function"`` (imported on first use).
    description : str
    claim : {"none", "grid-optimum", "not-below-start"}
        What the method promises, checked on every entry by the conformance tests:
        ``"grid-optimum"``, a result it calls optimal is the grid's exact optimum;
        ``"not-below-start"``, a result with a solution is never below the preset ``start``
        it began from on ``metric``, or says so (:attr:`Status.BELOW_REFERENCE`).
    start : str or None
        The preset (:data:`trajopt.compare.presets.COMPARE_METHODS`) of its default start.
    metric : str
        The :class:`~trajopt.problem.evaluate.Evaluation` attribute the claim is on.
    constraints : frozenset of str
        The constraint types (:data:`trajopt.problem.constraints.CONSTRAINTS`) it honours.
    objectives : frozenset of str or None
        The objectives it takes, by name (each the one its name makes: a registered
        objective, or a factory's such as ``weighted_pf``); None: every additive objective
        (a per-step law, whatever its name: the grid methods need nothing else).
    energy_penalty : bool
        Whether it takes an energy-penalised objective (of an objective it takes).
    smooth_objectives : bool
        Whether it takes any additive objective that carries its own smooth form
        (:attr:`~trajopt.problem.objectives.Objective.smooth`).
    max_uavs : int
        The most UAVs it flies at once (1: the one-UAV form only; docs/model.md, *Several
        UAVs*).
    fleet_constraints : frozenset of str
        The constraint types it honours for every UAV of a fleet (a fleet's no-fly zones
        hold for all its UAVs).
    fleet_objectives : frozenset of str or None
        The objectives it takes for a fleet, by name, as ``objectives`` does for one UAV
        (its own smooth forms still by ``smooth_objectives``); None: those of one UAV. No
        method takes an energy-penalised objective for a fleet.
    on_grid : bool
        Whether it solves on the DP grid, and so needs ``T`` a whole multiple of ``delta``
        (its moves are the grid's in one ``delta``) and the start and destination on its
        nodes; the others take any endpoints in the flight square and any ``T >= T_min``,
        in ``ceil(T / delta)`` steps of ``T / N``
        (:meth:`~trajopt.model.scenario.Scenario.steps`, ``docs/offgrid.md``).
    altitude : bool
        Whether it takes the height as a decision (``Scenario.altitude``; docs/model.md,
        *Altitude as a decision*).
    fleet_altitude : bool
        Whether it takes the height as a decision for a fleet too (each UAV its own height;
        ``altitude`` is the one UAV's).
    altitude_constraints : frozenset of str
        The constraint types it honours with the height a decision, for one UAV.
    altitude_smooth : bool
        Whether, with altitude, it needs every link's smooth form at a height
        (:attr:`~trajopt.model.links.PathLossModel.height_ln_gain`): the NLP and the SCA.
    capacity_objectives : frozenset of str
        The objectives of the capacities (not additive over the steps, e.g. ``"maxmin"``)
        it takes, by their registered name.
    pose : str or None
        ``"package.module:function"``, ``(problem, options) -> (problem, options)``: the
        options that are thin aliases of constraint objects (the MIP's ``min_rate=``...)
        moved into the problem, so that :func:`trajopt.solve` checks and judges them as
        constraints (None: the method has none).
    """

    name: str
    target: Callable[..., Solution] | str
    description: str
    claim: str = "none"
    start: str | None = None
    metric: str = "objective"
    constraints: frozenset[str] = frozenset()
    objectives: frozenset[str] | None = frozenset({"pf", "sum", "p5"})
    energy_penalty: bool = False
    smooth_objectives: bool = False
    max_uavs: int = 1
    fleet_constraints: frozenset[str] = frozenset()
    fleet_objectives: frozenset[str] | None = None
    on_grid: bool = False
    altitude: bool = False
    fleet_altitude: bool = False
    altitude_constraints: frozenset[str] = frozenset()
    altitude_smooth: bool = False
    capacity_objectives: frozenset[str] = frozenset()
    pose: str | None = None

    @cached_property
    def run(self) -> Callable[..., Solution]:
        """The method's function (imported on first use when given by name)."""
        if callable(self.target):
            return self.target
        module, _, attr = self.target.partition(":")
        return getattr(importlib.import_module(module), attr)

    @cached_property
    def options(self) -> tuple[str, ...]:
        """Names of the keyword-only options ``run`` accepts (from its signature)."""
        params = inspect.signature(self.run).parameters.values()
        return tuple(p.name for p in params if p.kind is p.KEYWORD_ONLY)

    def check_options(self, options: dict[str, Any]) -> None:
        """Raise :class:`TrajoptError` naming any option the method does not take, the
        valid ones and the closest of them (``max_itr``: did you mean ``max_iter``?)."""
        unknown = sorted(set(options) - set(self.options))
        if unknown:
            valid = ", ".join(self.options) or "none"
            raise TrajoptError(
                f"method {self.name!r} takes no option(s) {', '.join(unknown)}; valid: {valid}"
                + did_you_mean(unknown, self.options)
            )

    def posed(self, problem: Problem, options: dict[str, Any]) -> tuple[Problem, dict[str, Any]]:
        """``problem`` with the options that alias constraints moved into it (:attr:`pose`)."""
        if self.pose is None:
            return problem, options
        module, _, attr = self.pose.partition(":")
        return getattr(importlib.import_module(module), attr)(problem, options)

    def refusal(self, problem: Problem) -> str | None:
        """What of ``problem`` the method cannot honour, in a few words (None: it takes it)."""
        n_uavs = max(1, len(problem.scenario.uavs))
        if n_uavs > self.max_uavs:
            return f"{n_uavs} UAVs (it flies at most {self.max_uavs})"
        if self.on_grid and (note := problem.steps_note()) is not None:
            return note
        obj = problem.objective_fn
        if problem.scenario.altitude is not None:
            if not self.altitude:
                return "the height as a decision (altitude)"
            if n_uavs > 1 and not self.fleet_altitude:
                return "the height as a decision (altitude) with several UAVs"
            if self.altitude_smooth and (why := _altitude_smooth(problem)) is not None:
                return why
            for c in problem.constraints:  # a fleet's: none over the height yet
                if n_uavs > 1 or c.type not in self.altitude_constraints:
                    return f"the constraint {c.label()} with altitude"
            if obj.energy_weight:
                return f"the energy-penalised objective {obj.name!r} with altitude"
            if not obj.additive:
                return f"the objective {obj.name!r} with altitude"

        for c in problem.constraints if n_uavs > 1 else ():
            if c.type not in self.fleet_constraints:
                return f"the constraint {c.label()} with several UAVs"
        if n_uavs > 1 and obj.energy_weight:
            return f"the energy-penalised objective {obj.name!r} with several UAVs"
        if n_uavs > 1 and self.fleet_objectives is not None:
            if not (obj.additive and self._takes(obj, self.fleet_objectives)):
                return f"the objective {obj.name!r} with several UAVs"
        if obj.energy_weight and not self.energy_penalty:
            return f"the energy-penalised objective {obj.name!r}"
        if not obj.additive and obj.name in self.capacity_objectives:
            if not _named(obj):
                return f"the objective {obj.name!r}"
        elif self.objectives is None:
            if not obj.additive:
                return f"the objective {obj.name!r}, which is not a sum over the steps"
        elif not self._takes(obj.base if obj.base is not None else obj):
            return f"the objective {obj.name!r}"
        for c in problem.constraints:
            if c.type not in self.constraints:
                return f"the constraint {c.label()}"
        return None

    def _takes(self, obj: Any, names: frozenset[str] | None = None) -> bool:
        """Whether it takes the objective ``obj`` (not a derived one): by its name (one of
        ``names``, default :attr:`objectives`) when it is the objective its name makes, or
        by its own smooth form."""
        names = self.objectives if names is None else names
        assert names is not None
        if obj.name in names and _named(obj):
            return True
        return self.smooth_objectives and obj.smooth is not None and obj.additive

    def check_problem(self, problem: Problem) -> None:
        """Raise :class:`TrajoptError` naming what the method cannot honour and the methods
        that would take the problem, before anything is solved."""
        what = self.refusal(problem)
        if what is not None:
            takers = [m.name for m in METHODS.values() if m.refusal(problem) is None]
            raise TrajoptError(
                f"method {self.name!r} cannot honour {what}; methods that can: "
                + (", ".join(takers) if takers else "none")
            )


def _altitude_smooth(problem: Problem) -> str | None:
    """What of the problem's links has no smooth form at a height (None: all have one)."""
    from trajopt.model.links import height_form_refusal

    return height_form_refusal(problem.scenario)


def _named(obj: Any) -> bool:
    """Whether ``obj`` is the objective its name (and parameters) make: a registered one,
    or what its factory builds from what it writes (``weighted_pf``), not a user's law
    under a taken name."""
    from trajopt.problem.objectives import objective_from

    if obj.params is None:
        return False
    try:
        return bool(objective_from(obj.to_dict()) == obj)
    except TrajoptError:  # a name no registry or factory makes
        return False


#: The objectives a fleet's NLP and SCA optimise: smooth surrogates without auxiliaries or
#: weights (``p5`` has auxiliaries, ``weighted_pf`` weights; docs/model.md, *Several UAVs*).
_FLEET_NLP_OBJECTIVES = frozenset({"pf", "sum"})

#: Registry of methods, keyed by the name given to ``trajopt.solve(method=...)``.
METHODS: dict[str, Method] = {
    "dp": Method(
        "dp",
        "trajopt.methods.dp:run_dp",
        "exact dynamic programme on the grid (the reference); no-fly zones, path-length and "
        "energy budgets and energy penalties exactly; two UAVs jointly, kept apart as flown",
        claim="grid-optimum",
        constraints=frozenset({"no_fly", "max_path_length", "energy_budget"}),
        objectives=None,
        energy_penalty=True,
        max_uavs=2,
        fleet_constraints=frozenset({"no_fly"}),
        on_grid=True,
        altitude=True,
        altitude_constraints=frozenset({"no_fly", "max_path_length"}),
    ),
    "dp-coordinate": Method(
        "dp-coordinate",
        "trajopt.methods.dp_coordinate:run_dp_coordinate",
        "a heuristic for fleets of any size on the grid: coordinate descent of single-UAV "
        "DPs, each against the others' fixed paths, kept apart and out of no-fly zones as "
        "flown; the height as a decision over the altitude levels; no optimum",
        constraints=frozenset({"no_fly"}),
        objectives=None,
        max_uavs=MAX_UAVS,
        fleet_constraints=frozenset({"no_fly"}),
        on_grid=True,
        altitude=True,
        altitude_constraints=frozenset({"no_fly"}),
        fleet_altitude=True,
    ),
    "ipopt": Method(
        "ipopt",
        "trajopt.methods.nlp:run_ipopt",
        "continuous NLP under a smoothed rate (CasADi + IPOPT), beta continuation, DP warm "
        "start; no-fly zones, QoS floors, path-length and energy budgets as rows, every stage "
        "kept only if they hold as flown",
        claim="not-below-start",
        start="dp",
        constraints=frozenset({"no_fly", "min_rate", "max_path_length", "energy_budget"}),
        objectives=frozenset({"pf", "sum", "p5", "weighted_pf"}),
        energy_penalty=True,
        smooth_objectives=True,
        max_uavs=MAX_UAVS,
        fleet_constraints=frozenset({"no_fly", "energy_budget"}),
        fleet_objectives=_FLEET_NLP_OBJECTIVES,
        altitude=True,
        fleet_altitude=True,
        altitude_constraints=frozenset({"no_fly", "max_path_length"}),
        altitude_smooth=True,
    ),
    "ocp": Method(
        "ocp",
        "trajopt.methods.ocp:run_ocp",
        "continuous-time optimal control with UAV dynamics (double integrator or unicycle), "
        "collocation or multiple shooting in CasADi, limits kept as flown; no-fly zones, QoS "
        "floors, path-length and energy budgets as rows on the flight, every stage kept only "
        "if they hold as flown; a fleet jointly, kept apart as flown; the height as a state "
        "of the double integrator, its climb rate kept as flown",
        constraints=frozenset({"no_fly", "min_rate", "max_path_length", "energy_budget"}),
        objectives=frozenset({"pf", "sum", "p5", "weighted_pf"}),
        energy_penalty=True,
        smooth_objectives=True,
        max_uavs=MAX_UAVS,
        fleet_constraints=frozenset({"no_fly", "energy_budget"}),
        fleet_objectives=_FLEET_NLP_OBJECTIVES,
        altitude=True,
        altitude_smooth=True,
    ),
    "mip": Method(
        "mip",
        "trajopt.methods.mip:run_mip",
        "mixed-integer arc formulation of the grid (CVXPY + HiGHS): the DP's optimum, and "
        "exactly on the grid every side constraint (QoS floors, no-fly zones, path-length, "
        "energy and hover budgets), energy penalties, max-min fairness; the long-term PF "
        "through tangents",
        claim="grid-optimum",
        constraints=frozenset({"no_fly", "min_rate", "max_path_length", "energy_budget"}),
        objectives=None,
        energy_penalty=True,
        capacity_objectives=frozenset({"maxmin"}),
        pose="trajopt.methods.mip:pose_aliases",
        on_grid=True,
        altitude=True,
        altitude_constraints=frozenset({"no_fly", "max_path_length"}),
    ),
    "sca": Method(
        "sca",
        "trajopt.methods.sca:run_sca",
        "successive convexification (SCvx trust regions) of the waypoint problem in CVXPY: "
        "exact cone constraints, linear or NSD-quadratic model of the smoothed objective; "
        "no-fly zones, path-length and energy budgets as inner approximations, capacity "
        "floors linearised, every accepted iterate checked as flown (waypoints formulation)",
        claim="not-below-start",
        start="dp",
        metric="objective",
        constraints=frozenset({"no_fly", "min_rate", "max_path_length", "energy_budget"}),
        objectives=frozenset({"pf", "sum", "p5"}),
        energy_penalty=True,
        max_uavs=MAX_UAVS,
        fleet_constraints=frozenset({"no_fly", "energy_budget"}),
        fleet_objectives=_FLEET_NLP_OBJECTIVES,
        altitude=True,
        fleet_altitude=True,
        altitude_smooth=True,
    ),
}


#: The columns of :func:`support_matrix`: the constraint types, the kinds of objective, the
#: height as a decision and the most UAVs flown at once.
SUPPORT_COLUMNS: tuple[str, ...] = (
    "no_fly",
    "min_rate",
    "max_path_length",
    "energy_budget",
    "objectives",
    "energy_penalty",
    "altitude",
    "fleets",
    "uavs",
)


def _objective_names(m: Method, names: frozenset[str] | None) -> list[str]:
    """The objectives column's names: ``names``, or any additive, and the smooth forms."""
    out = ["any additive"] if names is None else sorted(names)
    return [*out, "any smooth"] if m.smooth_objectives else out


def _fleet_cell(m: Method) -> str:
    """What ``m`` takes for a fleet: ``"objectives; constraints"``, then ``"; altitude"`` if
    it takes the height as a decision for a fleet, or ``"-"``."""
    if m.max_uavs == 1:
        return "-"
    names = m.objectives if m.fleet_objectives is None else m.fleet_objectives
    constraints = ", ".join(sorted(m.fleet_constraints)) or "no constraints"
    altitude = "; altitude" if m.fleet_altitude else ""
    return f"{', '.join(_objective_names(m, names))}; {constraints}{altitude}"


def _altitude_cell(m: Method) -> str:
    """Whether ``m`` takes the height as a decision for one UAV, ``"yes"``, then
    ``"; constraints"`` it honours with it, or ``"no"``."""
    if not m.altitude:
        return "no"
    if not m.altitude_constraints:
        return "yes"
    return "yes; " + ", ".join(sorted(m.altitude_constraints))


def support_matrix() -> dict[str, dict[str, str]]:
    """What each registered method honours: ``{method: {column: "yes" | "no" | names}}``,
    the columns :data:`SUPPORT_COLUMNS` (what ``trajopt methods`` prints and the docs show);
    ``uavs`` is how many UAVs it flies (``"1"``, ``"1 to 2"``), ``altitude`` whether it takes
    the height as a decision (for one UAV) and the constraints it honours with it
    (``"yes; no_fly"``), ``fleets`` what it takes for two UAVs or more: its
    objectives, then its constraints, then ``altitude`` if it takes the height as a decision
    for a fleet too, ``"objectives; constraints[; altitude]"`` (``"-"`` for a one-UAV method;
    no energy penalty for any fleet)."""
    out: dict[str, dict[str, str]] = {}
    for name, m in METHODS.items():
        row = {c: "yes" if c in m.constraints else "no" for c in SUPPORT_COLUMNS[:4]}
        names = _objective_names(m, m.objectives)
        row["objectives"] = ", ".join([*names, *sorted(m.capacity_objectives)])
        row["energy_penalty"] = "yes" if m.energy_penalty else "no"
        row["altitude"] = _altitude_cell(m)
        row["fleets"] = _fleet_cell(m)
        row["uavs"] = "1" if m.max_uavs == 1 else f"1 to {m.max_uavs}"
        out[name] = row
    return out


def get_method(name: str | Method) -> Method:
    """Look a method up (a :class:`Method` is taken as it is); an unknown name lists the
    valid ones."""
    if isinstance(name, Method):
        return name
    return lookup(METHODS, name, "method")
