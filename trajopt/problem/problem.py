"""A problem instance: one scenario, one mission duration, one objective, side constraints."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

from trajopt.errors import TrajoptError
from trajopt.model.channel import Channel, channel_for
from trajopt.model.scenario import Scenario
from trajopt.problem.constraints import Constraint, constraints_of
from trajopt.problem.objectives import Objective, get_objective

__all__ = ["PROBLEM_KEYS", "Problem"]

#: Keys of a scenario file that pose the problem rather than describe the world.
PROBLEM_KEYS = frozenset({"constraints", "objective", "T"})


@dataclass(frozen=True, eq=False)
class Problem:
    """Problem (3) of the paper, discretised in time: maximise ``sum_{i<N} C(r_i)`` subject
    to the side constraints, every one judged on the trajectory as flown.

    Parameters
    ----------
    scenario
        The network and the mission.
    T : float [s]
        Mission duration; must be at least ``scenario.t_min`` (validated here). A whole
        multiple of ``scenario.delta`` is ``N = T / delta`` steps of ``delta``; any other
        ``T`` is ``N = ceil(T / delta)`` steps of ``T / N`` (:meth:`Scenario.steps`), which
        the continuous methods take and the grid methods refuse (:meth:`steps_note`).
    objective : str or Objective
        A key of :data:`trajopt.problem.objectives.OBJECTIVES` or an
        :class:`~trajopt.problem.objectives.Objective` object.
    constraints : sequence of Constraint or mapping
        Side constraints (:mod:`trajopt.problem.constraints`), as objects or as scenario-file
        entries ``{"type": "no_fly", ...}``.

    Attributes
    ----------
    n_steps : int
        ``N``: ``T / delta``, or ``ceil(T / delta)`` when ``T`` is not a multiple of it.
    dt : float [s]
        The step ``T / N`` (``delta`` when ``T`` is a whole multiple of it).
    whole_steps : bool
        Whether ``T`` is a whole multiple of ``delta``.
    step_scenario : Scenario
        The scenario at the problem's step: ``scenario`` itself when ``whole_steps``, else
        a copy with ``delta = dt`` (what the continuous formulations are built on, so that
        their speed, acceleration and quadrature per step are those of ``dt``).
    objective : str
        The objective's name (the key the formulations look their surrogates up by).
    objective_fn : Objective
        The objective object.
    """

    scenario: Scenario
    T: float
    objective: str = "pf"
    constraints: tuple[Constraint, ...] = ()
    n_steps: int = field(init=False)
    objective_fn: Objective = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.scenario, Scenario):
            raise TrajoptError(
                f"a problem needs a Scenario (trajopt.make_scenario, Scenario.from_json); "
                f"got {type(self.scenario).__name__}"
            )
        obj = self.objective if isinstance(self.objective, Objective) else None
        if obj is None:
            if not isinstance(self.objective, str):
                raise TrajoptError(
                    f"objective must be a name or an Objective; got {self.objective!r}"
                )
            obj = get_objective(self.objective)
        object.__setattr__(self, "objective_fn", obj)
        object.__setattr__(self, "objective", obj.name)
        object.__setattr__(self, "constraints", constraints_of(self.constraints))
        object.__setattr__(self, "n_steps", self.scenario.steps(self.T))
        object.__setattr__(self, "T", float(self.T))
        for c in self.constraints:
            c.validate(self)

    @property
    def dt(self) -> float:
        """Time step [s]."""
        return self.T / self.n_steps

    @property
    def whole_steps(self) -> bool:
        """Whether ``T`` is a whole multiple of ``scenario.delta``."""
        return self.scenario.whole_steps(self.T)

    @cached_property
    def step_scenario(self) -> Scenario:
        """The scenario with ``delta = dt`` (itself when ``T`` is a whole multiple of it)."""
        if self.whole_steps:
            return self.scenario
        return self.scenario.replace(delta=self.dt)

    def steps_note(self) -> str | None:
        """None when ``T`` is a whole multiple of ``delta``; else the words that say it is
        not, with the nearest multiples that are missions (at least ``T_min``)."""
        if self.whole_steps:
            return None
        sc = self.scenario
        below = math.floor(self.T / sc.delta) * sc.delta
        near = [t for t in (below, below + sc.delta) if t >= sc.t_min and t > 0]
        return (
            f"T = {self.T:g} s, not a whole multiple of delta = {sc.delta:g} s (the grid's "
            f"step; {' and '.join(f'{t:g} s' for t in near)} {'are' if len(near) > 1 else 'is'})"
        )

    @property
    def channel(self) -> Channel:
        """The scenario's channel (built once per scenario and cached)."""
        return channel_for(self.scenario)

    def infeasible_reasons(self) -> list[str]:
        """What makes the problem infeasible before any solve, one line per cause (closed-form
        checks of the constraints: a zone over an endpoint, a budget no trajectory keeps)."""
        return [r for c in self.constraints if (r := c.infeasible_reason(self)) is not None]

    # ------------------------------------------------------------------ I/O
    def to_dict(self) -> dict[str, Any]:
        """The scenario's fields with ``T``, ``objective`` and ``constraints``: a problem file
        that :meth:`from_dict` reads back."""
        if self.objective_fn.to_dict is None:
            raise TrajoptError(f"objective {self.objective!r} cannot be written to a file")
        return {
            **self.scenario.to_dict(),
            "T": self.T,
            "objective": self.objective_fn.to_dict(),
            "constraints": [c.to_dict() for c in self.constraints],
        }

    @classmethod
    def from_dict(
        cls, data: Mapping[str, Any], *, T: float | None = None, objective: Any = None
    ) -> Problem:
        """A problem from a scenario mapping that may also hold ``"T"``, ``"objective"`` and
        ``"constraints"`` (the arguments, when given, take precedence over the file's)."""
        if not isinstance(data, Mapping):
            raise TrajoptError(f"a problem must be a JSON object; got {type(data).__name__}")
        world = {k: v for k, v in data.items() if k not in PROBLEM_KEYS}
        from trajopt.problem.objectives import objective_from

        return cls(
            Scenario.from_dict(world),
            data.get("T", 240.0) if T is None else T,
            objective_from(data.get("objective", "pf") if objective is None else objective),
            data.get("constraints", ()),
        )

    def to_json(self, path: str | os.PathLike[str], *, mkdir: bool = False) -> None:
        """Write :meth:`to_dict` to ``path`` as JSON, atomically: a problem file that
        :meth:`from_json` reads back equal (floats bit for bit). A missing folder is refused,
        naming it, unless ``mkdir``."""
        from trajopt.util.io import save_json

        save_json(path, self.to_dict(), mkdir=mkdir)

    @classmethod
    def from_json(cls, path: str | os.PathLike[str], **kw: Any) -> Problem:
        """Read a problem (a scenario file, perhaps with ``constraints`` and ``objective``)."""
        from trajopt.util.io import JSONInputError, read_json

        try:
            data = read_json(path, "scenario file")
        except JSONInputError as exc:
            raise TrajoptError(str(exc)) from None
        return cls.from_dict(data, **kw)
