r"""The ``sca`` method's steps for side constraints and energy penalties
(:mod:`trajopt.formulations.sca_side`): what the run is judged on and where it starts.

- *Exact judgement*: a candidate keeps a constraint when its exact check as flown
  (:meth:`~trajopt.problem.constraints.base.Constraint.check` on the
  :class:`~trajopt.motion.trajectory.PiecewiseLinear` of its waypoints) says so; the
  objective of an energy-penalised problem is ``J - lambda E``, ``E`` as flown.
- *The start*: the DP (``warm_start="dp"``) is the constrained DP, which keeps every zone
  and budget exactly; the grid DP cannot hold a capacity floor, so with ``MinRate`` the DP
  start is the DP of the problem without the floors, and no reference (its value is an
  upper bound of the floored grid optimum, not a value the answer must reach).
- *Restoration*: a start that breaks a constraint is first moved to one that keeps them
  all, by SCvx on the restoration form of the subproblem (each block's excess an exact
  penalty, the objective's model at weight :data:`RESTORE_WEIGHT`), each step accepted on
  the ratio of the merit ``w phi - sum_c p_c excess_c``; it ends at the first accepted point
  whose exact checks all pass, which is where the run's iterates begin.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import TrajoptError
from trajopt.formulations.sca import subproblem
from trajopt.methods.trust_region import ETA, PRED_FLOOR, converged, next_radius, run_status
from trajopt.motion.energy import segment_energy
from trajopt.problem.problem import Problem
from trajopt.status import Status

if TYPE_CHECKING:
    from trajopt.methods.sca import _Runner

__all__ = [
    "RESTORE_WEIGHT",
    "check_side",
    "exact_value",
    "restore",
    "start_problem",
    "surrogate_name",
    "unrestored",
]

#: Weight of the objective's model in the restoration, against the exact penalties of the
#: excesses (which it should not outweigh): among the steps that restore, a good one.
RESTORE_WEIGHT = 1e-2
#: Objectives whose surrogate the subproblem models (an energy penalty goes on one of them).
SURROGATES: frozenset[str] = frozenset({"pf", "sum", "p5"})


def surrogate_name(problem: Problem) -> str:
    """The objective whose smoothed form the subproblem models: the problem's, or the base
    of its energy penalty."""
    obj = problem.objective_fn
    return obj.base.name if obj.energy_weight and obj.base is not None else problem.objective


def check_side(problem: Problem, formulation: str) -> None:
    """Refuse what ``sca`` cannot honour before anything is built: side constraints or an
    energy penalty on the OCP, and an energy penalty on an objective it has no model of."""
    obj = problem.objective_fn
    if formulation == "ocp" and (problem.constraints or obj.energy_weight):
        what = [c.label() for c in problem.constraints]
        what += [f"the energy-penalised objective {obj.name!r}"] if obj.energy_weight else []
        raise TrajoptError(
            f"sca with formulation='ocp' cannot honour {', '.join(what)}; "
            "formulation='waypoints' (the default) honours them"
        )
    if obj.energy_weight:
        from trajopt.problem.objectives import OBJECTIVES

        base = obj.base
        if base is None or base.name not in SURROGATES or base is not OBJECTIVES[base.name]:
            name = "?" if base is None else base.name
            raise TrajoptError(
                f"sca takes an energy penalty on {', '.join(sorted(SURROGATES))} only; "
                f"got one on {name!r}"
            )


def exact_value(problem: Problem, waypoints: NDArray[np.float64], rates: NDArray) -> float:
    """The exact objective of waypoints ``(N+1, 2)`` [m] from their rates ``(N, K)``: the
    discrete ``J = sum_{i<N} C(r_i)``, less ``lambda E`` (the energy as flown) for an
    energy-penalised objective."""
    obj = problem.objective_fn
    j = float(obj(rates).sum())
    if obj.energy_weight:
        j -= obj.energy_weight * float(
            segment_energy(waypoints, problem.dt, obj.energy_model).sum()
        )
    return j


def start_problem(problem: Problem) -> tuple[Problem, list[str]]:
    """The problem the start is resolved on: ``problem`` without its capacity floors (the
    grid DP holds none), and the labels of the floors left out."""
    floors = [c for c in problem.constraints if _is_floor(c)]
    if not floors:
        return problem, []
    rest = [c for c in problem.constraints if not _is_floor(c)]
    return Problem(problem.scenario, problem.T, problem.objective_fn, rest), [
        c.label() for c in floors
    ]


def _is_floor(c: Any) -> bool:
    form = c.convex_form()
    return form is not None and form.kind == "capacity_floor"


def restore(run: _Runner, beta: float, tol: float, radius_m: float, max_radius_m: float) -> None:
    """The restoration (module docstring): SCvx on the restoration form of the subproblem
    from ``run.current`` (the start, which breaks ``run.start_broken``) to the first
    accepted point that keeps every constraint, then ``run.current`` and ``run.best``;
    ``run.best`` stays None if it stops first (converged on the excesses, ``max_iter``
    or a solver failure). Its subproblems count in ``run.iterations`` and are recorded in
    ``run.restoration``."""
    assert run.side is not None
    sub = subproblem(run.problem.n_steps, run.model,
                     replace(run.side.structure, restore=True))  # fmt: skip
    st = run.state_at(run.current[1] / 1000.0, beta, None, restore=True)
    radius = radius_m
    while run.iterations < run.max_iter:
        step = run.step(sub, st, radius)
        if step is None:
            return
        cand = np.clip(st.wp + step[0], *run.square)
        pred = run.predicted(st, step[0], step[1])
        actual, rho = 0.0, 0.0
        if pred > PRED_FLOOR:
            actual = run.merit(cand, beta, None, True) - st.merit
            rho = actual / pred
        accepted = pred > PRED_FLOOR and rho > ETA[0]
        broken = None
        if accepted:
            st = run.state_at(cand, beta, None, restore=True)
            broken = run.broken(cand * 1000.0)
            run.current = (run.exact(cand * 1000.0), cand * 1000.0)
        run.restoration.append({
            "merit": st.merit, "model_objective": pred, "actual": actual, "rho": rho,
            "trust_radius": radius, "accepted": accepted, "broken": broken,
            "excess": dict(st.side.excess) if st.side is not None else {},
            "time_s": time.perf_counter() - run.t_start,
        })  # fmt: skip
        if accepted and not broken:
            run.best = run.current
            return
        radius = next_radius(rho, radius, max_radius_m, None if accepted else "ratio")
        if converged(pred, abs(st.merit), tol, radius):
            return


def unrestored(run: _Runner, stats: dict[str, Any]) -> dict[str, Any]:
    """The :class:`Solution`'s fields of a run that found no point keeping every side
    constraint (the start broke one and the restoration stopped, or N = 1's only path
    breaks one): no waypoints."""
    broken = run.broken(run.current[1])
    if run.failure:
        status, raw, notes = run_status(run.failure, False, run.iterations, run.max_iter, True)
    elif run.sub is None:
        status, raw = Status.INFEASIBLE, "infeasible"
        notes = [f"infeasible: the only path (N = 1) breaks {', '.join(broken)}"]
    else:
        status, raw = Status.NUMERICAL_ERROR, "restoration"
        notes = [f"no iterate kept every side constraint: the start breaks "
                 f"{', '.join(run.start_broken)}, and the restoration stopped at a point "
                 f"that breaks {', '.join(broken)}"]  # fmt: skip
    return dict(status=status, waypoints=None, raw_status=raw, iterations=run.iterations,
                message="; ".join(notes), stats=stats)  # fmt: skip
