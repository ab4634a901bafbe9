r"""Side constraints in the upper bound's relaxation (docs/bound.md, *Side constraints*).

A side constraint only shrinks the set of feasible trajectories, so the bound of the problem
without it still bounds the problem with it. Two constraints sharpen the relaxation by
removing cells from every sample's reach set, and only cells no feasible sample can lie in:

- :class:`~trajopt.problem.constraints.NoFly`: a cell wholly inside the zone. The zone is
  convex (a disc or a convex polygon) and its depth ``d(p)`` concave, so the least depth
  over a cell's closed box is at one of its four corners; when every corner is deeper than
  :data:`~trajopt.problem.constraints.no_fly.NOFLY_TOL_M`, so is every point of the cell,
  and a trajectory that keeps the zone (as the check judges it) has no sample there;
- :class:`~trajopt.problem.constraints.MaxPathLength`: a cell whose distances to the start
  and to the destination sum to more than the budget. A sample ``r(tau)`` of a path of
  length ``l`` has ``|r(tau) - A| + |B - r(tau)| <= l``, and the cell's box distances are at
  most the sample's own.

Every other constraint (``MinRate``, ``EnergyBudget``, a user's own) is *relaxed*: the bound
is that of the problem without it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from trajopt.formulations.bound_cells import Cells
from trajopt.problem.constraints import Constraint, MaxPathLength, NoFly
from trajopt.problem.constraints.no_fly import NOFLY_TOL_M
from trajopt.problem.constraints.path_length import LENGTH_RTOL
from trajopt.problem.problem import Problem

__all__ = ["CELL_RULES", "constraint_use", "removed_cells"]


def _inside_zone(zone: NoFly, problem: Problem, cells: Cells) -> NDArray[np.bool_]:
    """``(n, n)``: the cells every corner of which lies deeper than the tolerance."""
    e = cells.edges
    gx, gy = np.meshgrid(e, e, indexing="ij")
    depth = zone.depth(np.stack([gx.ravel(), gy.ravel()], axis=1)).reshape(gx.shape)
    deep = depth > NOFLY_TOL_M
    return deep[:-1, :-1] & deep[1:, :-1] & deep[:-1, 1:] & deep[1:, 1:]


def _beyond_budget(budget: MaxPathLength, problem: Problem, cells: Cells) -> NDArray[np.bool_]:
    """``(n, n)``: the cells no path within the budget through them reaches."""
    sc = problem.scenario
    around = cells.distance_to(sc.start) + cells.distance_to(sc.destination)
    return around > budget.metres * (1.0 + LENGTH_RTOL)


#: ``(constraint, problem, cells) -> (n, n) bool``: the cells no sample of a trajectory that
#: keeps the constraint lies in, keyed by the constraint's class; every other class is
#: relaxed (the bound of the problem without it).
CELL_RULES = {NoFly: _inside_zone, MaxPathLength: _beyond_budget}


def removed_cells(problem: Problem, cells: Cells) -> NDArray[np.bool_]:
    """``(n, n)``: the cells removed from every reach set by the problem's constraints."""
    out = np.zeros((cells.n, cells.n), dtype=bool)
    for c in problem.constraints:
        rule = CELL_RULES.get(type(c))
        if rule is not None:
            out |= rule(c, problem, cells)
    return out


def constraint_use(constraints: tuple[Constraint, ...]) -> tuple[tuple[str, str], ...]:
    """``(label, use)`` of each constraint: ``"cells removed"`` or ``"relaxed"``."""
    return tuple(
        (c.label(), "cells removed" if type(c) in CELL_RULES else "relaxed") for c in constraints
    )
