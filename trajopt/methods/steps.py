r"""The steps the methods' pipelines share, written once.

A method's ``run_*`` reads as a few named steps (check, build, start, solve, report). The
ones several methods take are here: the option checks, the exact re-evaluation of
waypoints, the relative gains, the side constraints' verdicts as flown, the verdict
against the value a run must not end below
(:attr:`~trajopt.status.Status.BELOW_REFERENCE` and its sentence), the run's clock and the
head of its statistics record. Starts are resolved in :mod:`trajopt.methods.starts`, the
beta continuation is :mod:`trajopt.methods.continuation`, the SCvx rules
:mod:`trajopt.methods.trust_region`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import TrajoptError
from trajopt.formulations.smoothing import DEFAULT_BETAS
from trajopt.model.scenario import Scenario
from trajopt.motion.trajectory import PiecewiseLinear, Trajectory
from trajopt.problem.constraints import Verdict
from trajopt.problem.constraints.min_rate import MinRate
from trajopt.problem.problem import Problem
from trajopt.result import Solution
from trajopt.status import Status

__all__ = [
    "REFERENCE_RTOL",
    "Clock",
    "below",
    "below_message",
    "broken",
    "broken_constraints",
    "check_betas",
    "check_bool",
    "check_fleet_options",
    "check_int",
    "check_positive",
    "exact_objective",
    "gain",
    "infeasible",
    "side_verdicts",
    "start_record",
    "violation",
]

#: Relative slack below the reference (the DP value) still reported as "not below"
#: (rounding of ``J``).
REFERENCE_RTOL = 1e-12


# ---------------------------------------------------------------------------- checks
def check_int(name: str, value: Any, lo: int) -> int:
    """``value`` as an ``int`` if it is a whole number ``>= lo`` (not a bool), else a
    :class:`TrajoptError` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < lo:
        raise TrajoptError(f"{name} must be a whole number >= {lo}; got {value!r}")
    return int(value)


def check_bool(name: str, value: Any) -> bool:
    """``value`` as a ``bool`` if it is one (numpy's included), else a :class:`TrajoptError`."""
    if not isinstance(value, bool | np.bool_):
        raise TrajoptError(f"{name} must be true or false; got {value!r}")
    return bool(value)


def check_positive(name: str, value: Any) -> float:
    """``value`` as a ``float`` if it is a finite number ``> 0`` (not a bool), else a
    :class:`TrajoptError`."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating):
        raise TrajoptError(f"{name} must be a positive number; got {value!r}")
    if not (math.isfinite(value) and value > 0):
        raise TrajoptError(f"{name} must be a positive number; got {value!r}")
    return float(value)


def check_betas(betas: Any, objective: str) -> tuple[float, ...]:
    """The continuation schedule ``beta`` [1/dB]: ``betas`` as floats, or the objective's
    :data:`~trajopt.formulations.smoothing.DEFAULT_BETAS` for None."""
    if betas is None:
        return DEFAULT_BETAS[objective]
    bad = f"betas must be a non-empty sequence of positive numbers [1/dB]; got {betas!r}"
    try:
        schedule = tuple(float(b) for b in betas)
    except (TypeError, ValueError):
        raise TrajoptError(bad) from None
    if not schedule or not all(math.isfinite(b) and b > 0 for b in schedule):
        raise TrajoptError(bad)
    return schedule


def check_fleet_options(what: str, options: Sequence[tuple[str, Any, Sequence[Any]]]) -> None:
    """Refuse, naming it, an option a fleet's run of method ``what`` does not take: each of
    ``options`` is ``(name, value, allowed values)``."""
    for name, value, allowed in options:
        if value not in allowed:
            raise TrajoptError(
                f"{name} = {value!r} is an option of one UAV's {what}; a fleet's takes {name} "
                f"in {', '.join(map(repr, allowed))}"
            )


# ---------------------------------------------------------------------------- evaluation
def exact_objective(problem: Problem, waypoints: NDArray[np.float64]) -> float:
    """The discrete ``J = sum_{i<N} C(r_i)`` of waypoints ``(N+1, 2)`` [m], less an energy
    penalty's ``lambda E`` (the energy of the straight segments as flown), as
    :func:`~trajopt.problem.evaluate.evaluate` counts it."""
    obj = problem.objective_fn
    value = float(obj(problem.channel.rates(waypoints[:-1])).sum())
    if obj.energy_weight:
        from trajopt.motion.energy import energy
        from trajopt.motion.trajectory import PiecewiseLinear

        value -= obj.energy_weight * energy(PiecewiseLinear(waypoints, problem.T), obj.energy_model)
    return value


def gain(value: float, base: float | None) -> float | None:
    """Relative gain ``(value - base) / |base|`` (None without a finite, nonzero base)."""
    if base is None or not math.isfinite(base) or base == 0:
        return None
    return (value - base) / abs(base)


def violation(
    scenario: Scenario, x: NDArray[np.float64], g: NDArray[np.float64], b: Mapping[str, Any]
) -> float:
    """Largest violation of an NLP's bounds ``b`` (``lbx, ubx, lbg, ubg``) at ``x``, relative
    to the flight square's width in km (positions are held in km), and of its rows ``g``
    (scaled)."""
    width = (scenario.flight_square[1] - scenario.flight_square[0]) / 1000.0
    vb = np.max(np.maximum(b["lbx"] - x, x - b["ubx"]), initial=0.0) / width
    vg = np.max(np.maximum(g - b["ubg"], b["lbg"] - g), initial=0.0)
    return float(max(vb, vg, 0.0))


# ---------------------------------------------------------------------------- verdict
def side_verdicts(problem: Problem, flight: Trajectory) -> tuple[Verdict, ...]:
    """Every side constraint's exact verdict on ``flight`` as flown
    (:meth:`~trajopt.problem.constraints.base.Constraint.check`)."""
    return tuple(c.check(problem, flight) for c in problem.constraints)


def broken(verdicts: Sequence[Verdict]) -> list[str]:
    """The constraints of ``verdicts`` that do not hold, by their labels."""
    return [v.constraint for v in verdicts if not v.satisfied]


def broken_constraints(
    problem: Problem, waypoints: NDArray[np.float64], rates: NDArray[np.float64] | None = None
) -> list[str]:
    """The constraints the waypoints ``(N+1, 2)`` [m] flown straight break, by label; a
    capacity floor judged, as its check does, on the discrete capacities, here from the
    exact ``rates (N, K)`` at ``waypoints[:-1]`` when given (a run that has them already
    skips the check's evaluation of the continuous metric)."""
    flown = PiecewiseLinear(waypoints, problem.T)
    if rates is None:
        return broken(side_verdicts(problem, flown))
    capacities = rates.mean(axis=0)
    return [
        c.label()
        for c in problem.constraints
        if not (
            bool(np.all(c.kept(capacities)))
            if isinstance(c, MinRate)
            else c.check(problem, flown).satisfied
        )
    ]


def below(value: float, reference: float | None) -> bool:
    """Whether ``value`` ends below ``reference`` (None: none) beyond rounding
    (:data:`REFERENCE_RTOL`)."""
    return reference is not None and value < reference - REFERENCE_RTOL * abs(reference)


def below_message(
    what: str,
    value: float,
    reference: float,
    *,
    metric: str = "exact",
    origin: str = "the DP optimum it started from",
    after: str = "",
) -> str:
    """The sentence of a :attr:`~trajopt.status.Status.BELOW_REFERENCE` result: ``what``
    (``"the SCA answer"``) with its ``metric`` ``J = value`` ends below ``origin``'s
    ``reference``, ``after`` what was tried."""
    return f"{what} ({metric} J = {value:.10g}) ends below {origin} ({reference:.10g}){after}"


# ---------------------------------------------------------------------------- record
def infeasible(
    reason: str, build_time: float, t_solve: float, stats: Mapping[str, Any]
) -> Solution:
    """The :attr:`~trajopt.status.Status.INFEASIBLE` solution of a recursion that found no
    path: ``reason`` in its message and in ``stats["infeasible_because"]``, its solve timed
    from ``t_solve`` (a ``time.perf_counter()``) to now."""
    return Solution(
        status=Status.INFEASIBLE,
        raw_status="infeasible",
        build_time=build_time,
        solve_time=time.perf_counter() - t_solve,
        message=f"infeasible: {reason}",
        stats={**stats, "infeasible_because": [reason]},
    )


def start_record(name: str, stats: Mapping[str, Any]) -> dict[str, Any]:
    """The head of a continuous method's ``stats``: what its start did, its name, and the
    start taken (``start``: the start's own word when it fell back, e.g. from ``"dp"`` to
    ``"dp-fitted"`` or ``"line"``, else its name)."""
    return {**stats, "start": stats.get("start", name), "warm_start": name}


class Clock:
    """The wall clock of one run: started at ``t_start``, with its build time.

    ``build_time`` is what :meth:`build` timed (or, set by :meth:`built`, everything up to
    then); the :class:`Solution`'s ``solve_time`` is the rest of the run.
    """

    def __init__(self, t_start: float | None = None) -> None:
        self.t_start = time.perf_counter() if t_start is None else t_start
        self.build_time = 0.0

    @contextmanager
    def build(self) -> Iterator[None]:
        """Count the time of the ``with`` block as build time."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.build_time += time.perf_counter() - t0

    def built(self) -> None:
        """Count everything since the start as build time (the rest is the solve)."""
        self.build_time = time.perf_counter() - self.t_start

    def solution(self, **fields: Any) -> Solution:
        """The run's :class:`Solution` of ``fields``, with its build and solve times."""
        return Solution(
            build_time=self.build_time,
            solve_time=time.perf_counter() - self.t_start - self.build_time,
            **fields,
        )
