"""One scenario, every formulation, one exact metric.

:func:`compare` runs each available row of :data:`trajopt.compare.presets.COMPARE_METHODS` on one
scenario, T and objective, evaluates every trajectory on the exact discrete metric and on the
continuous metric (the trajectory as flown, sampled every second), measures its kinematics
from the trajectory alone (:mod:`trajopt.kinematics`), and reports the gap to the DP.

Kinematics are reported twice: by the verdict's rule (:mod:`trajopt.motion.kinematics`:
``max_speed``, ``max_accel``, ``max_turn_rate_deg_s`` and the ``within_limits`` flags, one
rule for both, every 0.05 s; a corner between straight segments shows as ``|dv| / 0.05 s``)
and at the mission's time step ``delta`` (``max_accel_per_step``,
``max_turn_rate_per_step_deg_s``: the finite differences of the waypoints, the quantities
the NLP's kinematic limits bound).

Sign convention: every objective is maximised, and ``gap_abs = J_method - J_dp``,
``gap_rel = gap_abs / |J_dp|``. A negative gap means worse than the DP; the DP's gap is 0.
"""

from __future__ import annotations

import csv
import io
import math
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from trajopt.api import solve
from trajopt.compare.certify import bound_metrics, certify, describe
from trajopt.compare.figures import (
    convergence,
    convergence_figure,
    draw_network,
    kinematics_figure,
    plot,
    plot_convergence,
    sir_map_db,
    trajectory_figure,
)
from trajopt.compare.fleet import (
    FLEET_CSV_COLUMNS,
    fleet_columns,
    fleet_lines,
    limit_flags,
    plot_fleet,
)
from trajopt.compare.presets import (
    COMPARE_METHODS,
    CompareMethod,
    available_methods,
    default_methods,
    fleet_default_methods,
    fleet_methods,
)
from trajopt.errors import TrajoptError, lookup
from trajopt.methods import get_method
from trajopt.model.network import make_scenario
from trajopt.model.scenario import Scenario
from trajopt.motion.fleet_path import FleetPath
from trajopt.motion.kinematics import (
    LIMITS_SAMPLE_DT,
    kinematic_profile,
    kinematics,
    limits_of,
    within_limits,
)
from trajopt.problem.constraints import Constraint, Verdict, constraints_of
from trajopt.problem.objectives import Objective
from trajopt.problem.problem import Problem
from trajopt.result import Result
from trajopt.util.io import (
    jsonable,
    read_json,
    save_json,
    write_json_atomic,
    write_progress,
    write_text_atomic,
)
from trajopt.util.limits import MemoryLimitError, TimeLimitError
from trajopt.util.lossless import decode, encode

__all__ = [
    "COMPARE_METHODS",
    "CSV_COLUMNS",
    "LIMITS_SAMPLE_DT",
    "CompareMethod",
    "Comparison",
    "aggregate",
    "available_methods",
    "compare",
    "compare_networks",
    "constraint_keys",
    "convergence",
    "convergence_figure",
    "csv_columns",
    "default_methods",
    "draw_network",
    "kinematic_profile",
    "kinematics_figure",
    "limits_of",
    "load_comparison",
    "refusal",
    "sir_map_db",
    "within_limits",
]


#: The ``"format"`` of a saved comparison (:meth:`Comparison.save`), and its version.
COMPARISON_FORMAT = "trajopt-comparison"
COMPARISON_FORMAT_VERSION = 1

#: Columns of ``compare.csv`` (the records without the waypoints), in order.
CSV_COLUMNS: tuple[str, ...] = (
    "network",
    "method",
    "status",
    "ok",
    "objective",
    "objective_continuous",
    "gap_abs",
    "gap_rel",
    "gap_abs_continuous",
    "gap_rel_continuous",
    "certified_gap",
    "certified_gap_continuous",
    "capacity",
    "outage",
    "max_speed",
    "speed_excess",
    "max_accel",
    "max_turn_rate_deg_s",
    "max_accel_per_step",
    "max_turn_rate_per_step_deg_s",
    "endpoint_error_m",
    "in_square",
    "on_time",
    "path_length_m",
    "solve_time_s",
    "build_time_s",
    "iterations",
    "message",
    "within_speed",
    "within_accel",
    "within_turn",
    "within_square",
    "within_endpoints",
    "constraints_ok",
)

#: What ``compare.csv`` holds of each constraint's verdict, one column each, named
#: ``<key>_<field>`` (:func:`constraint_keys`), after :data:`CSV_COLUMNS`.
VERDICT_FIELDS: tuple[str, ...] = ("satisfied", "value", "margin")

#: The status of a row whose method cannot honour the problem (refused before solving).
REFUSED = "refused"
#: The words every refusal of a problem says, :meth:`trajopt.methods.Method.check_problem`'s
#: and a formulation's own (an option the problem rules out): a row that raises them is
#: refused, not in error.
_REFUSAL_WORDS = "cannot honour"
#: The rows whose optimum is the grid's own, in the order they stand in as the gaps'
#: reference: the DP, or the MIP where the DP refuses the problem; for a fleet of three or
#: more, which the DP refuses, the heuristic on the grid.
_REFERENCES = ("dp", "mip", "dp-coordinate")


@dataclass(frozen=True, repr=False)
class Comparison:
    """The records of one comparison.

    Attributes
    ----------
    scenario : Scenario
    T : float [s]
    objective : str
        The objective's name.
    records : list of dict
        One per row, with the keys of :data:`CSV_COLUMNS`, ``waypoints``, ``within_limits``
        and ``verdicts`` (one :meth:`~trajopt.problem.constraints.Verdict.to_dict` per
        constraint; None for a row without a trajectory).
    results : dict of str to Result
        The raw results, by row name (those that produced one).
    constraints : tuple of Constraint
        The problem's side constraints (every record judged against each).
    reference : str or None
        The row the gaps are taken to: ``"dp"``, ``"mip"`` where the DP refuses the
        problem, None where neither ran it.
    bound : dict or None
        The upper bounds on the optimum the rows were certified against, per metric
        (:func:`trajopt.compare.certify.certify`); None when not asked for.
    """

    scenario: Scenario
    T: float
    objective: str
    records: list[dict[str, Any]]
    results: dict[str, Result]
    constraints: tuple[Constraint, ...] = ()
    reference: str | None = "dp"
    bound: dict[str, dict[str, Any]] | None = None

    def to_dict(self) -> dict[str, Any]:
        """The documented ``compare.json`` layout."""
        keys = constraint_keys(self.constraints)
        return {
            "scenario": self.scenario.to_dict(),
            "T": self.T,
            "objective": self.objective,
            "gap_convention": "gap_abs = J_method - J_reference (maximisation: negative is "
            "worse); gap_rel = gap_abs / |J_reference|",
            "gap_reference": self.reference,
            "limits": limits_of(self.scenario),
            "constraints": [
                {"key": k, "label": c.label(), **c.to_dict()}
                for k, c in zip(keys, self.constraints, strict=True)
            ],
            "bound": self.bound,
            "records": self.records,
        }

    def save(self, path: str | Path, *, mkdir: bool = False) -> None:
        """Write the comparison to ``path`` as lossless JSON, atomically: :meth:`to_dict`'s
        layout with ``"exact"`` (the records in lossless JSON) and ``"results"`` (each a saved
        result, :meth:`trajopt.result.Result.save`); :func:`load_comparison` reads it back.
        A missing folder is refused, naming it, unless ``mkdir``."""
        exact = {"T": self.T, "objective": self.objective, "records": self.records,
                 "bound": self.bound}  # fmt: skip
        data = {
            **jsonable(self.to_dict()),
            "format": COMPARISON_FORMAT,
            "format_version": COMPARISON_FORMAT_VERSION,
            "exact": encode(exact, where="records"),
            "results": {name: res.to_dict(exact=True) for name, res in self.results.items()},
        }
        save_json(path, data, mkdir=mkdir)

    def best_within_limits(self, metric: str = "objective_continuous") -> dict[str, Any] | None:
        """The record of highest ``metric`` among those whose flight keeps every kinematic
        limit (``within_limits``, sampled every :data:`LIMITS_SAMPLE_DT`) and every side
        constraint (``constraints_ok``); None if none."""
        ok = [
            r for r in self.records
            if r.get("within_limits") and all(r["within_limits"].values())
            and r.get("constraints_ok") and r.get(metric) is not None
        ]  # fmt: skip
        return max(ok, key=lambda r: r[metric]) if ok else None

    def __repr__(self) -> str:
        """A few lines: what was compared and each row's status and gap (:meth:`table`)."""
        rows = ", ".join(
            f"{r['method']} {r['status']}"
            + ("" if r["gap_rel"] is None else f" {r['gap_rel']:+.2%}")
            for r in self.records
        )
        posed = f", {len(self.constraints)} constraints" if self.constraints else ""
        return (
            f"<Comparison {self.objective}, T = {self.T:g} s{posed}, {len(self.records)} rows>"
            f"\n  {rows}"
        )

    def plot(self) -> Any:
        """The trajectories over the network's SIR map, one panel per family of rows
        (:data:`trajopt.compare.presets.GROUPS`); returns the matplotlib Figure.

        Trajectories that would hide one another (within 10 m everywhere) are drawn dashed
        over the first one and said so in the legend, so that every row stays visible.
        """
        return trajectory_figure(self)

    def table(self) -> str:
        """A terminal table of the records: one line per row, a column per side constraint
        (its margin as flown, ``ok`` or ``NO``), then the limits, the constraints and the
        refusals explained, and the best row within all of them."""
        keys = constraint_keys(self.constraints)
        widths = [max(len(k) + 2, 13) for k in keys]
        certified = [c for c in ("certified_gap", "certified_gap_continuous")
                     if any(r.get(c) is not None for r in self.records)]  # fmt: skip
        cert_head = {"certified_gap": "cert_gap", "certified_gap_continuous": "cert_cont"}
        head = (
            f"{'method':<16}{'status':<18}{'objective':>14}{'gap_rel':>11}"
            + "".join(f"{cert_head[c]:>11}" for c in certified)
            + f"{'J_cont':>14}"
            f"{'capacity':>10}{'outage':>8}{'speed':>7}{'accel':>8}{'turn':>8}{'limits':>8}"
            + "".join(f"{k:>{w}}" for k, w in zip(keys, widths, strict=True))
            + f"{'time_s':>9}"
        )
        lines = [head, "-" * len(head)]
        for r in self.records:
            lines.append(
                f"{r['method']:<16}{r['status']:<18}{_f(r['objective'], 14, '.6g')}"
                f"{_f(r['gap_rel'], 11, '+.3%')}"
                + "".join(_f(r.get(c), 11, ".3%") for c in certified)
                + f"{_f(r['objective_continuous'], 14, '.6g')}"
                f"{_f(r['capacity'], 10, '.4f')}{_f(r['outage'], 8, '.3f')}"
                f"{_f(r['max_speed'], 7, '.2f')}{_f(r['max_accel'], 8, '.2f')}"
                f"{_turn_cell(r, 8)}{_limits_cell(r, 8)}"
                + "".join(_verdict_cell(r, i, w) for i, w in enumerate(widths))
                + f"{_f(r['solve_time_s'], 9, '.4f')}"
            )
        lim = limits_of(self.scenario)
        best = self.best_within_limits()
        lines.append(
            f"limits (as flown, every {lim['sample_dt']:g} s): v <= {lim['v_max']:g} m/s, "
            f"a <= {lim['a_max']:g} m/s^2, turn <= {lim['turn_rate_max_deg_s']:g} deg/s "
            "(column: v a w, square, endpoints kept, - broken; a turn rate marked ! breaks "
            "its limit)"
            + (f"; a fleet: the worst UAV's, p kept {self.scenario.separation:g} m apart"
               if self.scenario.uavs else "")
        )  # fmt: skip
        lines += fleet_lines(self.records)
        for k, c in zip(keys, self.constraints, strict=True):
            lines.append(f"{k}: {c.label()} (column: its margin as flown, ok kept, NO broken)")
        lines += describe(self.bound)
        refused = [r for r in self.records if r["status"] == REFUSED]
        for r in refused:
            lines.append(f"refused: {r['method']}: {r['message']}")
        within = "all limits and constraints" if self.constraints else "all limits"
        lines.append(
            f"best within {within}: "
            + ("none" if best is None
               else f"{best['method']} (J_cont = {best['objective_continuous']:.6g})")
        )  # fmt: skip
        return "\n".join(lines)


def constraint_keys(constraints: Sequence[Constraint]) -> list[str]:
    """The name of each constraint's columns: its type (``no_fly``), numbered from 1 when
    the problem has several of that type (``no_fly_1``, ``no_fly_2``)."""
    types = [c.type for c in constraints]
    seen: dict[str, int] = {}
    out = []
    for t in types:
        seen[t] = seen.get(t, 0) + 1
        out.append(t if types.count(t) == 1 else f"{t}_{seen[t]}")
    return out


def csv_columns(constraints: Sequence[Constraint] = ()) -> list[str]:
    """The columns of ``compare.csv``: :data:`CSV_COLUMNS`, then ``<key>_<field>`` for each
    constraint's key (:func:`constraint_keys`) and each of :data:`VERDICT_FIELDS`."""
    extra = [f"{k}_{f}" for k in constraint_keys(constraints) for f in VERDICT_FIELDS]
    return [*CSV_COLUMNS, *extra]


def load_comparison(path: str | Path) -> Comparison:
    """The comparison :meth:`Comparison.save` wrote to ``path``, equal field by field.

    Raises
    ------
    TrajoptError
        If the file is missing, not JSON within the reader's limits, or not a saved
        comparison of this version.
    """
    data = read_json(path, "comparison file")
    if not (isinstance(data, dict) and data.get("format") == COMPARISON_FORMAT):
        raise TrajoptError(f'{str(path)!r} is not a saved comparison (no "format": '
                           f'"{COMPARISON_FORMAT}"; write one with Comparison.save)')  # fmt: skip
    if data.get("format_version") != COMPARISON_FORMAT_VERSION:
        raise TrajoptError(
            f"{str(path)!r}: saved comparison of format version {data.get('format_version')!r}; "
            f"this version of trajopt reads version {COMPARISON_FORMAT_VERSION}"
        )
    try:
        exact = decode(data["exact"])
        results = {name: Result.from_dict(r) for name, r in data["results"].items()}
        entries = [
            {k: v for k, v in c.items() if k not in ("key", "label")}
            for c in data.get("constraints", ())
        ]
        return Comparison(
            Scenario.from_dict(data["scenario"]), exact["T"], exact["objective"],
            exact["records"], results, constraints_of(entries),
            data.get("gap_reference", "dp"), exact.get("bound"),
        )  # fmt: skip
    except (KeyError, TypeError, AttributeError) as exc:
        raise TrajoptError(f"{str(path)!r}: malformed saved comparison: {exc}") from None


def _turn_cell(r: dict[str, Any], width: int) -> str:
    """The turn rate as flown, marked ``!`` where the verdict says it breaks its limit: the
    column and the ``w`` of the limits cell by one rule (:func:`kinematics`), so that a value
    rounded to the limit still shows which side of it it lies."""
    x = r.get("max_turn_rate_deg_s")
    if x is None or not math.isfinite(x):
        return f"{'-':>{width}}"
    broken = r.get("within_turn") is False
    return f"{format(x, '.1f') + ('!' if broken else ' '):>{width}}"


def _verdict_cell(r: dict[str, Any], i: int, width: int) -> str:
    """Constraint ``i``'s margin as flown, with ``ok`` or ``NO``; ``-`` without a verdict."""
    verdicts = r.get("verdicts")
    if not verdicts:
        return f"{'-':>{width}}"
    v = verdicts[i]
    text = ("ok " if v["satisfied"] else "NO ") + format(v["margin"], "+.4g")
    return f" {text:>{width - 1}}"  # a space apart from the cell before, however long


def _limits_cell(r: dict[str, Any], width: int) -> str:
    w = r.get("within_limits")
    if not w:
        return f"{'-':>{width}}"
    return f"{limit_flags(w):>{width}}"


def _f(x: Any, width: int, spec: str) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return f"{'-':>{width}}"
    return f"{format(x, spec):>{width}}"


def _record(
    name: str,
    sc: Scenario,
    res: Result | None,
    reference: Result | None,
    error: str = "",
    status: str = "error",
) -> dict[str, Any]:
    """The record of one row: ``res`` judged exactly (kinematics as flown, every constraint
    of its problem), its gaps to ``reference``; without a result, ``status`` (``"error"`` or
    ``"refused"``) and ``error`` as the message."""
    rec: dict[str, Any] = {c: None for c in CSV_COLUMNS if c != "network"}
    rec.update(method=name, status=status if res is None else str(res.status), ok=False)
    rec["message"] = error if res is None else res.message
    rec["waypoints"] = None
    rec["verdicts"] = None
    if res is None:
        return rec
    rec.update(
        ok=res.ok,
        solve_time_s=res.solve_time,
        build_time_s=res.build_time,
        iterations=res.iterations,
    )
    ev, traj = res.evaluation, res.trajectory
    if ev is None or traj is None:
        return rec
    rec.update(
        objective=ev.objective,
        objective_continuous=ev.objective_continuous,
        capacity=ev.capacity,
        outage=ev.outage,
        waypoints=np.asarray(traj.waypoints).tolist(),
    )
    if isinstance(traj, FleetPath):  # the worst UAV's columns, each UAV's verdict
        rec.update(fleet_columns(sc, traj))
    else:
        kin = kinematics(sc, traj)  # the verdict: the columns and the flags by one rule
        per_step = kinematics(sc, traj, sample_dt=sc.delta, analytic=False)
        rec.update(
            **{k: v for k, v in kin.to_dict().items() if k in rec},
            max_accel_per_step=per_step.max_accel,
            max_turn_rate_per_step_deg_s=per_step.max_turn_rate_deg_s,
        )
        rec["within_limits"] = kin.within
    rec.update({f"within_{k}": v for k, v in rec["within_limits"].items()})
    rec["verdicts"] = [_verdict(v) for v in res.verdicts]
    rec["constraints_ok"] = all(v.satisfied for v in res.verdicts)
    keys = constraint_keys(res.problem.constraints) if res.problem is not None else []
    for key, v in zip(keys, res.verdicts, strict=True):
        rec.update({f"{key}_{f}": getattr(v, f) for f in VERDICT_FIELDS})
    ref = None if reference is None else reference.evaluation
    if ref is not None:
        for suffix, mine, theirs in (
            ("", ev.objective, ref.objective),
            ("_continuous", ev.objective_continuous, ref.objective_continuous),
        ):
            rec["gap_abs" + suffix] = mine - theirs
            rec["gap_rel" + suffix] = (mine - theirs) / abs(theirs) if theirs != 0 else None
    return rec


def _verdict(v: Verdict) -> dict[str, Any]:
    """A record's view of a verdict: what the constraint is, whether it holds, its worst
    value as flown, the limit, the margin and the unit."""
    d = v.to_dict()
    return {k: d[k] for k in ("constraint", "satisfied", "value", "limit", "margin", "unit")}


def _as_problem(problem: Problem | Scenario, T: Any, objective: Any, constraints: Any) -> Problem:
    """The problem compared: ``problem`` itself, or a scenario posed by the arguments (as
    :func:`trajopt.solve` takes them; defaults 240 s, ``"pf"``, no constraints)."""
    if isinstance(problem, Problem):
        given = [k for k, v in (("T", T), ("objective", objective), ("constraints", constraints))
                 if v is not None]  # fmt: skip
        if given:
            raise TrajoptError(
                f"compare(problem, ...) takes {', '.join(given)} from the Problem; pass a "
                "scenario to give them here"
            )
        return problem
    if not isinstance(problem, Scenario):
        raise TrajoptError(
            "compare needs a Problem or a Scenario (trajopt.make_scenario, Scenario.from_json); "
            f"got {type(problem).__name__}"
        )
    return Problem(
        problem,
        240.0 if T is None else T,
        "pf" if objective is None else objective,
        () if constraints is None else constraints,
    )


def refusal(name: str, problem: Problem) -> str | None:
    """Why row ``name`` cannot run ``problem`` (the method's own words, naming the methods
    that can), or None if its method takes it."""
    try:
        get_method(COMPARE_METHODS[name].method).check_problem(problem)
    except TrajoptError as exc:
        return str(exc)
    return None


def _run_row(
    name: str, problem: Problem, max_memory_gb: float | None
) -> tuple[Result | None, str, str]:
    """Row ``name`` solved: its result, or None with why and the status (``"refused"``:
    its method cannot honour the problem; ``"error"``: the row could not run)."""
    why = refusal(name, problem)
    spec = COMPARE_METHODS[name]
    if why is None and problem.scenario.uavs and not spec.fleet:
        why = f"row {name!r} flies one UAV; the rows that fly a fleet: {', '.join(fleet_methods())}"
    if why is not None:
        return None, why, REFUSED
    try:
        return solve(problem, spec.method, max_memory_gb=max_memory_gb, **spec.options), "", ""
    except (MemoryLimitError, TimeLimitError) as exc:  # refused by its estimate, unallocated
        return None, str(exc), REFUSED
    except TrajoptError as exc:  # a row that cannot run is reported, not fatal
        return None, str(exc), REFUSED if _REFUSAL_WORDS in str(exc) else "error"


def compare(
    problem: Problem | Scenario,
    T: float | None = None,
    objective: str | Objective | None = None,
    methods: Sequence[str] | None = None,
    *,
    constraints: Sequence[Constraint | dict[str, Any]] | None = None,
    max_memory_gb: float | None = None,
    bound: bool | str | Sequence[str] = False,
    bound_settings: dict[str, Any] | None = None,
) -> Comparison:
    """Run every row on one problem and judge each on the exact metrics.

    ``compare(problem)`` takes a :class:`~trajopt.problem.problem.Problem`;
    ``compare(scenario, T, objective, constraints=[...])`` is the short form, as for
    :func:`trajopt.solve`.

    Parameters
    ----------
    problem
        The problem, or a scenario (then ``T``, ``objective`` and ``constraints`` pose it;
        defaults 240 s, ``"pf"``, none).
    T : float [s]
        Mission duration.
    objective
        Per-step objective, by name or as an object.
    methods
        Row names of :data:`COMPARE_METHODS` (default: :func:`default_methods`, every
        available row marked default; for a fleet :func:`fleet_default_methods`). The DP
        always runs: it is the reference of the gaps (the MIP where the DP refuses the
        problem and the MIP is a row).
    constraints
        Side constraints, with a scenario (:mod:`trajopt.problem.constraints`).
    max_memory_gb : float [GiB], optional
        The memory limit of each solve (:func:`trajopt.solve`).
    bound : bool, str or sequence of str
        Certify the rows against an upper bound on the optimum (:func:`trajopt.upper_bound`):
        True for the discrete metric (about 3 s on the paper's network), or the metrics
        named, ``"discrete"`` and/or ``"continuous"`` (about 17 s); each row within the
        bound's assumptions gets its ``certified_gap`` (``_continuous``), ``(UB - J) / |J|``
        (:mod:`trajopt.compare.certify`). A problem the bound does not cover is said so in
        :attr:`Comparison.bound`, not raised.
    bound_settings : dict, optional
        Keyword arguments of :func:`trajopt.upper_bound` (``cell``, ``rounds``, ...).

    Returns
    -------
    Comparison
        One record per row. A row whose method cannot honour the problem is not solved:
        its record has status ``"refused"`` and the method's reason as ``message``.

    Raises
    ------
    TrajoptError
        For an unknown row name or a bad problem (an infeasible ``T``, a constraint that
        does not fit the network), checked before any solve. A method that fails gives a
        record with its status; the others still run.
    """
    prob = _as_problem(problem, T, objective, constraints)
    fleet = bool(prob.scenario.uavs)
    metrics = bound_metrics(bound)
    if methods is None:
        names = fleet_default_methods() if fleet else default_methods()
    else:
        names = _row_names(methods)
    for name in names:
        spec = lookup(COMPARE_METHODS, name, "comparison method")
        if not spec.available():
            raise TrajoptError(
                f"comparison method {name!r} is not available in this installation; "
                f"available: {', '.join(available_methods())}"
            )
    if "dp" not in names:
        names = ["dp", *names]
    results: dict[str, Result] = {}
    runs: dict[str, tuple[Result | None, str, str]] = {}
    for name in names:
        runs[name] = _run_row(name, prob, max_memory_gb)
        if runs[name][0] is not None:
            results[name] = runs[name][0]
    ref_name = next((n for n in _REFERENCES if runs.get(n, (None,))[0] is not None), None)
    reference = None if ref_name is None else results[ref_name]
    records = [
        _record(name, prob.scenario, res, reference, err, status or "error")
        for name, (res, err, status) in runs.items()
    ]
    bounds = certify(prob, records, metrics, bound_settings) if metrics else None
    return Comparison(
        prob.scenario,
        prob.T,
        prob.objective,
        records,
        results,
        prob.constraints,
        ref_name,
        bounds,
    )


def _row_names(methods: Any) -> list[str]:
    """The rows asked for: one name, or a sequence of distinct names."""
    names = [methods] if isinstance(methods, str) else list(methods)
    twice = sorted({n for n in names if names.count(n) > 1}, key=str)
    if twice:
        raise TrajoptError(f"comparison methods must be distinct; given twice: {twice}")
    return names


# ---------------------------------------------------------------------------- many networks
def _progress(i: int, n: int, started: float, stream: Any) -> None:
    """Progress after ``i`` of ``n`` networks: redrawn on a terminal, every 5 % elsewhere."""
    width = 30
    done = int(width * i / n)
    elapsed = time.perf_counter() - started
    eta = elapsed / i * (n - i) if i else float("nan")
    text = f"[{'#' * done}{'.' * (width - done)}] {i}/{n} networks  {elapsed:6.1f} s elapsed"
    write_progress(
        stream, text + (f", ~{eta:5.1f} s left" if i else ""), i, n, i - 1 if i else None
    )


def compare_networks(
    n_networks: int,
    seed: int = 0,
    T: float = 240.0,
    objective: str | Objective = "pf",
    methods: Sequence[str] | None = None,
    *,
    constraints: Sequence[Constraint | dict[str, Any]] | None = None,
    make: Callable[[int], Scenario] = make_scenario,
    progress: bool = True,
    stream: Any = None,
    max_memory_gb: float | None = None,
    bound: bool | str | Sequence[str] = False,
) -> list[Comparison]:
    """:func:`compare` on the networks of seeds ``seed`` to ``seed + n_networks - 1``, each
    posed with ``T``, ``objective`` and ``constraints`` (and certified with ``bound``)."""
    if isinstance(n_networks, bool) or not isinstance(n_networks, int) or n_networks < 1:
        raise TrajoptError(f"networks must be a whole number >= 1; got {n_networks!r}")
    out = []
    stream = sys.stderr if stream is None else stream
    started = time.perf_counter()
    if progress:
        _progress(0, n_networks, started, stream)
    for i in range(n_networks):
        out.append(
            compare(
                make(seed + i),
                T,
                objective,
                methods,
                constraints=constraints,
                max_memory_gb=max_memory_gb,
                bound=bound,
            )
        )
        if progress:
            _progress(i + 1, n_networks, started, stream)
    return out


#: Record fields aggregated over networks, with the direction that is *worst*.
_AGGREGATED: dict[str, str] = {
    "gap_abs": "min",
    "gap_rel": "min",
    "gap_rel_continuous": "min",
    "certified_gap": "max",
    "certified_gap_continuous": "max",
    "capacity": "min",
    "outage": "max",
    "speed_excess": "max",
    "max_speed": "max",
    "max_accel": "max",
    "max_turn_rate_deg_s": "max",
    "max_accel_per_step": "max",
    "max_turn_rate_per_step_deg_s": "max",
    "endpoint_error_m": "max",
    "solve_time_s": "max",
}


def aggregate(comparisons: Iterable[Comparison]) -> dict[str, dict[str, Any]]:
    """Mean, median and worst of gaps and kinematics per method over networks.

    Returns ``{method: {"n": runs, "n_ok", "n_within_limits", "n_constraints_ok",
    "n_refused", field: {"mean", "median", "worst"}}}``; "worst" is the minimum of gaps to the
    DP and capacity and the maximum of the others (certified gaps among them).
    """
    by_method: dict[str, list[dict[str, Any]]] = {}
    for comp in comparisons:
        for rec in comp.records:
            by_method.setdefault(rec["method"], []).append(rec)
    out: dict[str, dict[str, Any]] = {}
    for method, recs in by_method.items():
        entry: dict[str, Any] = {"n": len(recs), "n_ok": sum(bool(r["ok"]) for r in recs)}
        entry["n_within_limits"] = sum(
            bool(r.get("within_limits")) and all(r["within_limits"].values()) for r in recs
        )
        entry["n_constraints_ok"] = sum(bool(r.get("constraints_ok")) for r in recs)
        entry["n_refused"] = sum(r["status"] == REFUSED for r in recs)
        for key, worst in _AGGREGATED.items():
            vals = np.array([r[key] for r in recs if r[key] is not None], dtype=float)
            if vals.size == 0:
                entry[key] = None
                continue
            entry[key] = {
                "mean": float(vals.mean()),
                "median": float(np.median(vals)),
                "worst": float(vals.min() if worst == "min" else vals.max()),
            }
        out[method] = entry
    return out


# ---------------------------------------------------------------------------- output
def to_csv(comparisons: Sequence[Comparison]) -> str:
    """The records of every comparison as CSV (no waypoints), one row per method and network;
    the columns :func:`csv_columns` of the first comparison's constraints (a sweep poses every
    network alike)."""
    buf = io.StringIO()
    constraints = comparisons[0].constraints if comparisons else ()
    columns = csv_columns(constraints)
    if comparisons and comparisons[0].scenario.uavs:
        columns += FLEET_CSV_COLUMNS
    writer = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore")
    writer.writeheader()
    for i, comp in enumerate(comparisons):
        for rec in comp.records:
            writer.writerow({**{k: ("" if v is None else v) for k, v in rec.items()}, "network": i})
    return buf.getvalue()


def write_outputs(
    comparisons: Sequence[Comparison], out_dir: str | Path, *, figures: bool = True
) -> list[Path]:
    """Write ``compare.json``, ``compare.csv`` and the figures of the first network, atomically.

    With one network ``compare.json`` is that comparison's :meth:`Comparison.to_dict`; with
    several it is ``{"networks": [...], "aggregate": ...}`` around the same layout.
    """
    out = Path(out_dir)
    paths = [out / "compare.json", out / "compare.csv"]
    if len(comparisons) == 1:
        data: dict[str, Any] = comparisons[0].to_dict()
    else:
        first = comparisons[0]
        data = {
            "T": first.T,
            "objective": first.objective,
            "n_networks": len(comparisons),
            "aggregate": aggregate(comparisons),
            "networks": [c.to_dict() for c in comparisons],
        }
    write_json_atomic(paths[0], jsonable(data))
    write_text_atomic(paths[1], to_csv(comparisons))
    if figures and comparisons[0].scenario.uavs:
        paths += plot_fleet(comparisons[0], out)
    elif figures:
        paths += plot(comparisons[0], out)
        conv = plot_convergence(comparisons[0], out)
        if conv is not None:
            paths.append(conv)
    return paths
