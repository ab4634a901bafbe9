"""A problem instance: one scenario, one mission duration, one per-step objective."""

from __future__ import annotations

from dataclasses import dataclass, field

from trajopt.model.channel import Channel, channel_for
from trajopt.model.scenario import Scenario
from trajopt.problem.objectives import Objective, get_objective

__all__ = ["Problem"]


@dataclass(frozen=True, eq=False)
class Problem:
    """Problem (3) of the paper, discretised in time: maximise ``sum_{i<N} C(r_i)``.

    Parameters
    ----------
    scenario
        The network and the mission.
    T : float [s]
        Mission duration; must be at least ``scenario.t_min`` and a whole multiple
        of ``scenario.delta`` (validated here).
    objective
        Name of the per-step objective (see :data:`trajopt.problem.objectives.OBJECTIVES`).

    Attributes
    ----------
    n_steps : int
        ``N = T / delta``.
    dt : float [s]
        ``delta``.
    """

    scenario: Scenario
    T: float
    objective: str = "pf"
    n_steps: int = field(init=False)
    objective_fn: Objective = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "objective_fn", get_objective(self.objective))
        object.__setattr__(self, "n_steps", self.scenario.steps(self.T))
        object.__setattr__(self, "T", float(self.T))

    @property
    def dt(self) -> float:
        """Time step [s]."""
        return self.T / self.n_steps

    @property
    def channel(self) -> Channel:
        """The scenario's channel (built once per scenario and cached)."""
        return channel_for(self.scenario)
