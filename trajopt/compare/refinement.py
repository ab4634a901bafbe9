r"""Grid-refinement study of the DP: its optimum as the grid spacing ``h`` shrinks.

The DP is exact on its grid; the grid is the approximation. With every move of at
most ``V_max delta`` admissible (:func:`trajopt.formulations.grid.disk_moves`),
refining a grid into one that contains it (``h`` to ``h / m``, the same corner)
keeps every old node and every old move, so the optimum can only rise:

.. math::
    J^*_{h} \le J^*_{h/m} \le J^*_{\text{continuous}}, \qquad m \in \{2, 3, \dots\},

and the table shows how fast it approaches the continuous problem's (e.g. the NLP's,
``reference=["ipopt"]``). Spacings that do not nest (25 m and 20 m) carry no such
order. Every spacing must put the start and the destination on nodes.

With ``bound=True`` each spacing ``h`` also gets the certified upper bound ``UB(h)`` on cells
of side ``h`` (:func:`trajopt.upper_bound`, docs/bound.md), which falls as the cells shrink:

.. math::
    J^*_{h} \le J^*_{\text{continuous}} \le UB(h),

so the two close in on the optimum from both sides, and ``(UB(h) - J^*_h) / |J^*_h|`` is the
DP's certified gap at ``h`` (:func:`trajopt.compare.figures.refinement_figure` draws both).

This module imports no solver back end at import time; :func:`refine` imports
:func:`trajopt.solve` when it runs.

>>> from trajopt import make_scenario
>>> r = refine(make_scenario(seed=0), spacings=(100, 50))    # doctest: +SKIP
>>> print(r.table())                                           # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import numbers
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from trajopt.errors import MissionError, TrajoptError
from trajopt.formulations.grid import Grid, fitting_spacings
from trajopt.model.scenario import Scenario

__all__ = [
    "DEFAULT_SPACINGS",
    "ReferenceRow",
    "Refinement",
    "RefinementRow",
    "allowed_spacings",
    "check_spacing",
    "refine",
]

#: The default spacings [m]: the paper's 100 m, then nested and non-nested refinements.
DEFAULT_SPACINGS: tuple[float, ...] = (100.0, 50.0, 25.0, 20.0, 10.0)

#: How close an offset [m] must be to a whole number of metres to count as one.
_WHOLE_M_TOL = 1e-6


@dataclass(frozen=True)
class RefinementRow:
    """The DP at one spacing.

    Attributes
    ----------
    spacing : float [m]
    n_nodes : int
        G, nodes of the grid.
    n_moves : int
        A, moves of at most ``V_max delta`` (hover included).
    objective : float
        The DP optimum ``J`` (recomputed exactly from its waypoints by :func:`trajopt.solve`).
    time_s : float [s]
        Wall time of the solve (grid, rates at every node, recursion, evaluation).
    bound : float or None
        The certified upper bound on cells of side ``spacing`` (None: not asked for).
    bound_time_s : float [s] or None
        Its wall time.
    """

    spacing: float
    n_nodes: int
    n_moves: int
    objective: float
    time_s: float
    bound: float | None = None
    bound_time_s: float | None = None

    @property
    def certified_gap(self) -> float | None:
        """``(bound - objective) / |objective|``: how far the DP at this spacing is at most
        from the optimum (None without the bound)."""
        if self.bound is None or self.objective == 0.0:
            return None
        return (self.bound - self.objective) / abs(self.objective)


@dataclass(frozen=True)
class ReferenceRow:
    """A reference method's answer to the same problem.

    Attributes
    ----------
    method : str
    status : str
    objective : float or None
        Its ``J`` (None without a solution).
    time_s : float [s]
        Wall time of the solve.
    """

    method: str
    status: str
    objective: float | None
    time_s: float


@dataclass(frozen=True)
class Refinement:
    """The DP optimum at each spacing, and the reference methods beside it.

    Attributes
    ----------
    objective_name : str
    T : float [s]
    rows : tuple of RefinementRow
        One per spacing, in the order asked.
    reference : tuple of ReferenceRow
    """

    objective_name: str
    T: float
    rows: tuple[RefinementRow, ...]
    reference: tuple[ReferenceRow, ...] = ()

    def optimum(self, spacing: float) -> float:
        """The DP optimum at ``spacing`` [m]; :class:`KeyError` if it was not solved."""
        for row in self.rows:
            if row.spacing == float(spacing):
                return row.objective
        raise KeyError(spacing)

    @property
    def bounded(self) -> bool:
        """Whether the rows carry the upper bound."""
        return any(r.bound is not None for r in self.rows)

    def certified(self) -> tuple[float, float] | None:
        """``(best J, least UB)``: the interval the optimum is certified to lie in, the best
        feasible value found (the DPs and the references) and the least bound; None without
        the bound."""
        if not self.bounded:
            return None
        found = [r.objective for r in self.rows]
        found += [ref.objective for ref in self.reference if ref.objective is not None]
        return max(found), min(r.bound for r in self.rows if r.bound is not None)

    def table(self) -> str:
        """The study as aligned text: one line per spacing, then one per reference method,
        and with the bound the interval the optimum lies in."""
        head = f"DP grid refinement: objective {self.objective_name}, T = {self.T:g} s"
        extra = f"  {'UB(h), cells h':>14}  {'cert. gap':>9}  {'UB [s]':>7}" if self.bounded else ""
        cols = (
            f"{'spacing [m]':>11}  {'nodes':>7}  {'moves':>6}  {'DP optimum J':>14}  "
            f"{'time [s]':>8}" + extra
        )
        lines = [head, cols]
        for r in self.rows:
            more = ""
            if self.bounded:
                more = (f"  {r.bound:>14.4f}  {r.certified_gap:>9.3%}  "
                        f"{r.bound_time_s:>7.2f}")  # fmt: skip
            lines.append(
                f"{r.spacing:>11g}  {r.n_nodes:>7d}  {r.n_moves:>6d}  "
                f"{r.objective:>14.4f}  {r.time_s:>8.3f}" + more
            )
        for ref in self.reference:
            j = "-" if ref.objective is None else f"{ref.objective:.4f}"
            lines.append(
                f"{'reference':>11}  {ref.method:>16}  {j:>14}  {ref.time_s:>8.3f}  ({ref.status})"
            )
        band = self.certified()
        if band is not None:
            best, ub = band
            lines.append(
                f"certified: the optimum lies in [{best:.4f}, {ub:.4f}] (best J found, least "
                f"UB), within {(ub - best) / abs(best):.3%} of the best J"
            )
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (what a ``--refine`` command would write)."""
        band = self.certified()
        return {
            "objective_name": self.objective_name,
            "T": self.T,
            "rows": [{**vars(r), "certified_gap": r.certified_gap} for r in self.rows],
            "reference": [vars(r).copy() for r in self.reference],
            "certified": None if band is None else {"best": band[0], "upper_bound": band[1]},
        }


def allowed_spacings(sc: Scenario) -> list[int] | None:
    """Whole-metre spacings that put ``sc.start`` and ``sc.destination`` on grid nodes.

    Nodes sit at ``lo + k h`` on both axes (``lo`` the flight square's lower corner), so
    ``h`` works iff it divides the four offsets ``start - lo`` and ``destination - lo``
    (:func:`~trajopt.formulations.grid.fitting_spacings`): the whole-metre ones are the
    divisors of their gcd ``D`` (100 m on the paper's mission: 1, 2, 4, 5, 10, 20, 25, 50,
    100), kept only if at most ``V_max delta`` (a coarser grid has no move). None if an
    offset is not a whole number of metres (or all are 0, when every spacing works).
    """
    whole = [round(h) for h in fitting_spacings(sc) if abs(h - round(h)) <= _WHOLE_M_TOL]
    if not whole:
        return None
    reach = sc.v_max * sc.delta
    return sorted(h for h in whole if h <= reach)


def check_spacing(sc: Scenario, spacing: float) -> Grid:
    """The grid at ``spacing`` [m], refusing one that puts start or destination off the nodes.

    Raises
    ------
    TrajoptError
        Naming the allowed spacings (:func:`allowed_spacings`); also (as its subclasses
        :class:`~trajopt.errors.ScenarioError` / :class:`~trajopt.errors.MissionError`)
        for a spacing that is not a positive number or leaves no move in one step.
    """
    if isinstance(spacing, bool) or not isinstance(spacing, numbers.Real):
        raise TrajoptError(f"a spacing must be a number of metres; got {spacing!r}")
    grid = Grid.from_scenario(sc, spacing=float(spacing))
    try:
        grid.index_of(sc.start, "start")
        grid.index_of(sc.destination, "destination")
    except MissionError as exc:
        ok = allowed_spacings(sc)
        lo = sc.flight_square[0]
        if ok is None:
            hint = f"the spacing must divide start - {lo:g} and destination - {lo:g} on both axes"
        else:
            hint = "allowed spacings [m]: " + ", ".join(str(h) for h in ok)
        raise TrajoptError(
            f"spacing {float(spacing):g} m puts a mission endpoint off the grid ({exc}); {hint}"
        ) from None
    return grid


def refine(
    scenario: Scenario,
    T: float = 240.0,
    objective: str = "pf",
    spacings: Sequence[float] = DEFAULT_SPACINGS,
    reference: Sequence[str] | None = None,
    *,
    bound: bool = False,
    bound_settings: dict[str, Any] | None = None,
) -> Refinement:
    """Solve the DP at each spacing (and optionally reference methods) and tabulate.

    Parameters
    ----------
    scenario
        The network and mission.
    T : float [s]
        Mission duration.
    objective
        A key of :data:`trajopt.problem.objectives.OBJECTIVES`.
    spacings : sequence of float [m]
        Grid spacings, solved in this order. Each must put start and destination on
        nodes (all are checked before anything is solved).
    reference : sequence of str, optional
        Other method names (e.g. ``["ipopt"]``) solved with their defaults via
        :func:`trajopt.solve`, shown beside the DP.
    bound : bool
        Also the certified upper bound at each spacing, on cells of that side
        (:func:`trajopt.upper_bound` with ``cell = h``; guided by the best DP of the
        study), which costs about as much as the DPs' solves and up to 5 times more.
    bound_settings : dict, optional
        Other keyword arguments of :func:`trajopt.upper_bound` (``min_box``, ``rounds``...).

    Returns
    -------
    Refinement

    Raises
    ------
    TrajoptError
        A spacing off the mission's nodes (the message lists the allowed ones), an
        empty ``spacings``, an unknown method or objective, or a mission the grid cannot
        fly in ``T`` (:class:`~trajopt.errors.MissionError`).
    """
    from trajopt.api import solve  # here, not at import: the back ends load lazily

    spacings = list(spacings)
    if not spacings:
        raise TrajoptError("spacings must name at least one grid spacing [m]")
    grids = [check_spacing(scenario, s) for s in spacings]
    rows = []
    best = None
    for grid in grids:
        t0 = time.perf_counter()
        res = solve(scenario, "dp", objective, T, spacing=grid.spacing)
        elapsed = time.perf_counter() - t0
        if not res.ok or res.objective is None:  # the DP either solves or raises
            raise TrajoptError(f"the DP at {grid.spacing:g} m returned {res.status}: {res.message}")
        if best is None or res.objective > best.objective:
            best = res
        rows.append(
            RefinementRow(grid.spacing, grid.n_nodes, grid.n_actions, res.objective, elapsed)
        )
    if bound:
        rows = _bounded(scenario, T, objective, rows, best, bound_settings or {})
    refs = []
    for method in reference or ():
        t0 = time.perf_counter()
        res = solve(scenario, method, objective, T)
        refs.append(ReferenceRow(method, str(res.status), res.objective, time.perf_counter() - t0))
    return Refinement(objective, float(T), tuple(rows), tuple(refs))


def _bounded(scenario: Scenario, T: float, objective: str, rows: list[RefinementRow],
             best: Any, settings: dict[str, Any]) -> list[RefinementRow]:  # fmt: skip
    """The rows with the upper bound on cells of each row's spacing, each guided by the best
    DP's trajectory (a feasible reference: it prunes more than the bound's own 20 m DP)."""
    from trajopt.methods.bound import upper_bound

    out = []
    for r in rows:
        ub = upper_bound(scenario, objective, T, cell=r.spacing, reference=best, **settings)
        out.append(dataclasses.replace(r, bound=ub.value, bound_time_s=ub.seconds))
    return out
