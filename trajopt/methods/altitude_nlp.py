"""What the ``ipopt`` and ``sca`` pipelines do differently when the height is a decision
(``Scenario.altitude``; docs/altitude.md, *The NLP and the SCA*): their start in 3D, and the
rule that they never end below it.

The start ``"dp"`` is the exact DP over the grid x altitude levels (``(N+1, 3)`` waypoints,
its optimum the reference). A start in the plane (the DP of the fitted grid off the paper's,
the straight line, given ``(M, 2)`` waypoints) is flown at ``h_uav``, a height the range
holds, so that the fixed-height DP's value remains a reference the 3D answer must reach.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from trajopt.errors import TrajoptError
from trajopt.methods.starts import Start
from trajopt.problem.problem import Problem

__all__ = ["check_altitude_options", "lift_start"]


def lift_start(problem: Problem, start: Start) -> Start:
    """``start`` with waypoints ``(N+1, 3)``: a planar start at ``h_uav`` (``stats
    ["start_height"]`` says so), the endpoints at ``h_uav``."""
    if start.waypoints is None:
        return start
    wp = np.asarray(start.waypoints, dtype=float)
    stats = dict(start.stats)
    if wp.shape[1] == 2:
        wp = np.column_stack([wp, np.full(wp.shape[0], problem.scenario.h_uav)])
        stats["start_height"] = f"flown at h_uav = {problem.scenario.h_uav:g} m"
    return dataclasses.replace(start, waypoints=wp, stats=stats)


def check_altitude_options(method: str, given: list[tuple[str, Any, tuple[Any, ...]]]) -> None:
    """Refuse, naming it, an option the altitude programme has no form of (a refusal, as
    :meth:`~trajopt.methods.Method.check_problem`'s): ``given`` holds ``(name, value, values
    it takes)``."""
    for name, value, allowed in given:
        if value not in allowed:
            raise TrajoptError(
                f"method {method!r} cannot honour {name} = {value!r} with altitude (it has no "
                f"form at a height); it takes {name} = {', '.join(map(repr, allowed))}"
            )
