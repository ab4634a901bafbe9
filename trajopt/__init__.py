"""trajopt: UAV trajectory optimisation for a cellular downlink, solved several ways.

The physics is that of *UAV trajectory optimisation in a cellular downlink* (IEEE Aerospace
2019), stated in full in ``docs/model.md``.

>>> import trajopt
>>> sc = trajopt.make_scenario(seed=0)              # 4 MBSs, 100 UEs, Table I defaults
>>> res = trajopt.solve(sc, method="dp", objective="pf", T=240.0)
>>> res.ok, res.waypoints.shape
(True, (31, 2))
"""

from trajopt.api import solve
from trajopt.compare import explain
from trajopt.errors import MissionError, ScenarioError, TrajoptError
from trajopt.methods import METHODS, support_matrix
from trajopt.methods.bound import UpperBound, upper_bound
from trajopt.model.channel import Channel, RelayChannel, channel_for, rate_matrix
from trajopt.model.network import make_scenario
from trajopt.model.scenario import Scenario
from trajopt.motion.bezier import BezierTrajectory
from trajopt.motion.energy import RotaryWing, energy
from trajopt.motion.trajectory import PiecewiseLinear, Trajectory
from trajopt.problem.constraints import (
    CONSTRAINTS,
    Constraint,
    EnergyBudget,
    MaxPathLength,
    MinRate,
    NoFly,
    Verdict,
)
from trajopt.problem.evaluate import Evaluation, evaluate
from trajopt.problem.objectives import OBJECTIVES, Objective, energy_penalised, weighted_pf
from trajopt.problem.problem import Problem
from trajopt.result import Result, load_result
from trajopt.status import SOLUTION_PRESENT, Status
from trajopt.util.caches import clear_caches

__version__ = "0.1.0"

__all__ = [
    "CONSTRAINTS",
    "METHODS",
    "OBJECTIVES",
    "SOLUTION_PRESENT",
    "BezierTrajectory",
    "Channel",
    "Constraint",
    "EnergyBudget",
    "Evaluation",
    "MaxPathLength",
    "MinRate",
    "MissionError",
    "NoFly",
    "Objective",
    "PiecewiseLinear",
    "Problem",
    "RelayChannel",
    "Result",
    "RotaryWing",
    "Scenario",
    "ScenarioError",
    "Status",
    "Trajectory",
    "TrajoptError",
    "UpperBound",
    "Verdict",
    "__version__",
    "channel_for",
    "clear_caches",
    "energy",
    "energy_penalised",
    "evaluate",
    "explain",
    "load_result",
    "make_scenario",
    "rate_matrix",
    "solve",
    "support_matrix",
    "upper_bound",
    "weighted_pf",
]
