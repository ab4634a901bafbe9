r"""An energy budget: the propulsion energy as flown is at most ``joules``
(:mod:`trajopt.motion.energy`, the rotary-wing model of Zeng, Xu and Zhang, 2019).

Straight segments at constant speed spend ``P(|r_{i+1} - r_i| / delta) delta`` each, so on the
grid every move spends a fixed energy, a resource of the DP and the MIP; on the paper's grid
(three move lengths) a path's energy is a function of two move counts and the DP is exact.
No trajectory of duration ``T`` from the start to the destination spends less than
:func:`~trajopt.motion.energy.least_energy`: a budget below it is infeasible before any solve.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from trajopt.motion.energy import ROTARY_WING, RotaryWing
from trajopt.problem.constraints.base import (
    Constraint,
    ConvexForm,
    GridLike,
    GridResource,
    SmoothContext,
    SmoothRow,
    Verdict,
    finite_number,
    worst_member,
)

if TYPE_CHECKING:
    from trajopt.motion.trajectory import Trajectory
    from trajopt.problem.evaluate import Evaluation
    from trajopt.problem.problem import Problem

__all__ = ["ENERGY_RTOL", "EnergyBudget"]

#: Energy this much above its budget (relative) keeps it: the rounding of a sum of segment
#: energies taken in another order.
ENERGY_RTOL = 1e-9


@dataclass(frozen=True)
class EnergyBudget(Constraint):
    """The propulsion energy as flown is at most ``joules``.

    Parameters
    ----------
    joules : float [J]
        The budget (positive).
    model : RotaryWing
        The power model (default: Zeng, Xu and Zhang's parameters).
    """

    joules: float
    model: RotaryWing = field(default=ROTARY_WING)

    type = "energy_budget"

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "joules", finite_number("EnergyBudget joules", self.joules, lo=0.0, lo_open=True)
        )
        if not isinstance(self.model, RotaryWing):
            from trajopt.errors import TrajoptError

            raise TrajoptError(f"EnergyBudget model must be a RotaryWing; got {self.model!r}")

    def check(
        self, problem: Problem, trajectory: Trajectory, evaluation: Evaluation | None = None
    ) -> Verdict:
        from trajopt.motion.energy import energy
        from trajopt.motion.fleet_path import FleetPath

        if isinstance(trajectory, FleetPath):  # a budget for each UAV
            return worst_member([self.check(problem, m) for m in trajectory.members])
        used = energy(trajectory, self.model)
        return Verdict(
            constraint=self.label(),
            satisfied=used <= self.joules * (1.0 + ENERGY_RTOL),
            value=used,
            limit=self.joules,
            margin=self.joules - used,
            unit="J",
        )

    def infeasible_reason(self, problem: Problem) -> str | None:
        """Why no trajectory of duration T keeps the budget (of some UAV of a fleet, each
        UAV's budget), or None."""
        from trajopt.model.fleet import fleet_of
        from trajopt.motion.energy import least_energy

        sc = problem.scenario
        fleet = fleet_of(sc)
        for u in range(fleet.n):
            d = math.dist(fleet.starts[u], fleet.destinations[u])
            least = least_energy(d, problem.T, float(fleet.v_max[u]), self.model)
            if self.joules < least * (1.0 - ENERGY_RTOL):
                whose = f"UAV {u}'s trajectory" if sc.uavs else "trajectory"
                return (
                    f"{self.label()} is below the least energy any {whose} of T = "
                    f"{problem.T:g} s from the start to the destination spends ({least:.6g} J)"
                )
        return None

    def grid_form(self, problem: Problem, grid: GridLike) -> GridResource:
        import numpy as np

        v2 = (grid.actions[:, 0] ** 2 + grid.actions[:, 1] ** 2) * (grid.spacing / problem.dt) ** 2
        cost = np.asarray(self.model.power_of_sq(v2.astype(float))) * problem.dt
        return GridResource("energy", cost, self.joules, "J")

    def smooth_form(self, ctx: SmoothContext) -> list[SmoothRow]:
        major = getattr(ctx, "energy_majoriser", None)
        g = None if major is None else major(self.model.power_of_sq, self.model.lift)
        if g is None:
            g = ctx.energy(self.model.power_of_sq)
        return [SmoothRow(g, -math.inf, self.joules, self.label())]

    def convex_form(self) -> ConvexForm:
        return ConvexForm("energy", {"joules": self.joules, "model": self.model})

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"type": self.type, "joules": self.joules}
        if self.model != ROTARY_WING:
            out["model"] = self.model.to_dict()
        return out
