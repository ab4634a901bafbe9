r"""A path-length budget: the arc length of the trajectory as flown is at most ``L`` metres.

On straight segments the length is ``sum_i |r_{i+1} - r_i|``, exact; a curve's is the
quadrature of its speed (:func:`trajopt.motion.integrals.arc_length`). On the grid every move
spends its own length, a resource the DP carries exactly when the moves have few distinct
lengths (the paper's grid: 0, 100 and 141.4 m) and at a stated resolution otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from trajopt.problem.constraints.base import (
    Constraint,
    ConvexForm,
    GridLike,
    GridResource,
    SmoothContext,
    SmoothRow,
    Verdict,
    finite_number,
)

if TYPE_CHECKING:
    from trajopt.motion.trajectory import Trajectory
    from trajopt.problem.evaluate import Evaluation
    from trajopt.problem.problem import Problem

__all__ = ["LENGTH_RTOL", "MaxPathLength"]

#: A length this much above its budget (relative) keeps it: the rounding of a sum of
#: segment lengths taken in another order.
LENGTH_RTOL = 1e-9


@dataclass(frozen=True)
class MaxPathLength(Constraint):
    """The path as flown is at most ``metres`` long.

    Parameters
    ----------
    metres : float [m]
        The budget (positive).
    """

    metres: float

    type = "max_path_length"

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "metres", finite_number("MaxPathLength metres", self.metres, lo=0.0, lo_open=True)
        )

    def check(
        self, problem: Problem, trajectory: Trajectory, evaluation: Evaluation | None = None
    ) -> Verdict:
        from trajopt.motion.integrals import arc_length

        length = arc_length(trajectory)
        return Verdict(
            constraint=self.label(),
            satisfied=length <= self.metres * (1.0 + LENGTH_RTOL),
            value=length,
            limit=self.metres,
            margin=self.metres - length,
            unit="m",
        )

    def infeasible_reason(self, problem: Problem) -> str | None:
        """Why no trajectory keeps the budget (shorter than the straight line), or None."""
        sc = problem.scenario
        line = math.dist(sc.start, sc.destination)
        if self.metres < line * (1.0 - LENGTH_RTOL):
            return (
                f"{self.label()} is shorter than the straight line from the start to the "
                f"destination ({line:.6g} m)"
            )
        return None

    def grid_form(self, problem: Problem, grid: GridLike) -> GridResource:
        cost = np.hypot(grid.actions[:, 0], grid.actions[:, 1]) * grid.spacing
        return GridResource("path length", cost, self.metres, "m")

    def smooth_form(self, ctx: SmoothContext) -> list[SmoothRow]:
        return [SmoothRow(ctx.path_length(), -math.inf, self.metres, f"{self.label()}")]

    def convex_form(self) -> ConvexForm:
        return ConvexForm("path_length", {"metres": self.metres})

    def to_dict(self) -> dict[str, Any]:
        return {"type": self.type, "metres": self.metres}
