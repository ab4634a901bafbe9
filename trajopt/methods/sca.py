r"""The ``"sca"`` method: successive convexification of the waypoint problem (SCA / SCvx).

Each iteration solves the convex subproblem of :mod:`trajopt.formulations.sca` (constraints
exact, a concave model of the smoothed objective :math:`\phi`, a trust region of radius
:math:`\Delta` per waypoint) in CVXPY with a conic backend of
:data:`trajopt.solvers.conic.CONIC_SOLVERS`, and judges the step as SCvx does (Mao, Szmuk
and Acikmese) on the ratio of the actual to the predicted improvement,

.. math::
    \rho = \frac{\phi(\bar r + d) - \phi(\bar r)}{m(d) - m(0)}:

the step is accepted if :math:`\rho > \eta_0`, the radius halved if :math:`\rho < \eta_1`
and doubled if :math:`\rho > \eta_2` (:data:`ETA`). A stage converges when the predicted
improvement falls below ``tol`` (relative) or the radius below :data:`RADIUS_TOL_M`.

The pipeline of :func:`run_sca`, as the NLP's (:mod:`trajopt.methods.nlp`):

1. start from the DP waypoints (``warm_start="dp"``), the straight line (``"line"``) or
   given waypoints;
2. continuation on the surrogate's sharpness ``beta`` (soft to sharp, the radius reset
   at each stage), loose tolerance on the stages before the last;
3. ``p5`` only: a last stage on the frozen-rank model of the percentile at the best
   point (its CVaR surrogate is only a lower bound), the radius capped at 40 m;
4. every accepted iterate is evaluated on the *exact* objective and the best kept;
5. never below the start: if the best ends below the DP value it started from, a stage
   at a sharper beta from the DP in a 10 m radius; if it is still below, the best
   iterate comes back with :attr:`Status.BELOW_REFERENCE` and a message.

Status: ``optimal`` when the last stage converged, ``user_limit`` when ``max_iter``
subproblems were solved first. ``stats["history"]`` has one record per subproblem.

``formulation="ocp"`` runs the same rules on the double-integrator OCP, judged on the
continuous metric (:mod:`trajopt.methods.sca_ocp`). See ``docs/sca.md``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import TrajoptError, lookup
from trajopt.formulations.sca import (
    MODELS,
    SmoothedObjective,
    Subproblem,
    nsd_factor,
    smoothed_objective,
    subproblem,
)
from trajopt.methods.nlp import (
    DEFAULT_BETAS,
    REFERENCE_RTOL,
    SHARPEN,
    TAU_SCALE,
    TRUST_RADII_M,
    rank_weights,
)
from trajopt.methods.starts import exact_objective, resolve_start
from trajopt.methods.trust_region import (
    CONIC_TOL,
    ETA,
    INTERMEDIATE_TOL,
    PRED_FLOOR,
    RADIUS_TOL_M,
    converged,
    next_radius,
    run_counts,
    run_status,
)
from trajopt.problem import Problem
from trajopt.result import Solution
from trajopt.solvers.conic import (
    DEFAULT_CONIC_SOLVER,
    ConicSolver,
    get_conic_solver,
    solve_conic,
)
from trajopt.status import Status

__all__ = ["ETA", "FORMULATIONS", "RADIUS_TOL_M", "run_sca"]

#: Trust radius [m] of the extra stage from the start when the best ends below it.
FALLBACK_RADIUS_M = 10.0
#: Relative margin of the subproblem's speed cones, above the conic tolerance, so that a
#: step rarely needs :func:`_repair` to meet the limit itself (which holds exactly).
STEP_MARGIN = 1e-8
#: Formulations of ``formulation=``: the waypoints at the DP's step, or the
#: double-integrator OCP (:mod:`trajopt.methods.sca_ocp`).
FORMULATIONS: tuple[str, ...] = ("waypoints", "ocp")


@dataclass
class _State:
    """The current iterate of one stage: waypoints [km], ``phi`` and its model."""

    wp: NDArray[np.float64]
    value: float
    grad: NDArray[np.float64]
    factor: NDArray[np.float64] | None


def _check_betas(betas: Any, objective: str) -> tuple[float, ...]:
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


def _check_positive(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating):
        raise TrajoptError(f"{name} must be a positive number; got {value!r}")
    if not (math.isfinite(value) and value > 0):
        raise TrajoptError(f"{name} must be a positive number; got {value!r}")
    return float(value)


def _check_misc(max_iter: Any, verbose: Any, solver_options: Any) -> dict[str, Any]:
    if isinstance(max_iter, bool) or not isinstance(max_iter, int | np.integer) or max_iter < 1:
        raise TrajoptError(f"max_iter must be a whole number >= 1; got {max_iter!r}")
    if not isinstance(verbose, bool | np.bool_):
        raise TrajoptError(f"verbose must be true or false; got {verbose!r}")
    opts = {} if solver_options is None else solver_options
    if not isinstance(opts, Mapping) or not all(isinstance(k, str) for k in opts):
        raise TrajoptError(f"solver_options must be a mapping of option names; got {opts!r}")
    return dict(opts)


def _repair(center: NDArray, step: NDArray, max_step: float) -> float:
    r"""Largest ``s <= 1`` with ``|(c + s d)_{i+1} - (c + s d)_i| <= max_step`` for all ``i``.

    The solver meets the cones to its tolerance only; ``c`` is feasible and the set is
    convex, so the point ``c + s d`` on the step is, for the root ``s`` of
    ``|a + s b|^2 = max_step^2`` (``a`` the centre's, ``b`` the step's increments).
    """
    a, b = np.diff(center, axis=0), np.diff(step, axis=0)
    aa, ab, bb = (a * a).sum(1), (a * b).sum(1), (b * b).sum(1)
    lim = max_step**2
    over = (aa + 2 * ab + bb > lim) & (bb > 0)
    if not np.any(over):
        return 1.0
    aa, ab, bb = aa[over], ab[over], bb[over]
    disc = np.maximum(ab * ab - bb * (aa - lim), 0.0)
    s = (-ab + np.sqrt(disc)) / bb
    return float(np.clip(np.min(s) * (1.0 - 1e-12), 0.0, 1.0))


class _Runner:
    """One run of SCvx on one problem: the iterates, the candidates and the history.

    Positions are in km inside (the subproblem's and the surrogate's unit), in metres
    in the history, the candidates and the result.
    """

    def __init__(
        self, problem: Problem, sub: Subproblem | None, obj: SmoothedObjective, spec: ConicSolver,
        *, model: str, max_iter: int, solver_options: dict[str, Any], verbose: bool,
        t_start: float,
    ) -> None:  # fmt: skip
        sc = problem.scenario
        self.problem, self.sub, self.obj, self.spec = problem, sub, obj, spec
        self.model, self.max_iter, self.verbose = model, max_iter, verbose
        self.solver_options, self.t_start = solver_options, t_start
        self.max_step = sc.v_max * sc.delta / 1000.0
        self.square = (sc.flight_square[0] / 1000.0, sc.flight_square[1] / 1000.0)
        self.history: list[dict[str, Any]] = []
        self.candidates: list[tuple[float, NDArray[np.float64]]] = []  # (exact J, wp [m])
        self.iterations = 0
        self.conic_time = 0.0
        self.failure: tuple[Status, str] | None = None
        self.best_j = -math.inf  # best exact J of the accepted iterates so far
        self.final: dict[str, Any] = {}  # the last iterate of the last stage run

    def state_at(self, wp: NDArray, beta: float, weights: NDArray | None) -> _State:
        """``phi``, its gradient and (second model) NSD factors at waypoints ``wp`` [km]."""
        order = 2 if self.model == "second" else 1
        v, g, h, _ = self.obj.evaluate(wp[:-1], beta, TAU_SCALE / beta, order=order,
                                       weights=weights)  # fmt: skip
        factor = nsd_factor(h[1:]) if order == 2 and h is not None else None
        return _State(wp, v, g, factor)

    def set_data(self, st: _State, radius_m: float) -> None:
        assert self.sub is not None
        self.sub.set(
            center_km=st.wp[1:-1], grad=st.grad[1:], factor=st.factor,
            radius_km=radius_m / 1000.0, start_km=st.wp[0], destination_km=st.wp[-1],
            max_step_km=self.max_step * (1.0 - STEP_MARGIN), square_km=self.square,
        )  # fmt: skip

    def compile(self, wp: NDArray, beta: float, radius_m: float) -> float:
        """Canonicalise the subproblem for the solver (once per structure); its time [s].

        CVXPY would do it on the first solve; done here it is counted as build time.
        """
        assert self.sub is not None
        t0 = time.perf_counter()
        with self.sub.lock:
            self.set_data(self.state_at(wp, beta, None), radius_m)
            try:
                self.sub.compile(self.spec.name)
            except Exception as exc:  # the solver's refusal of the data: a status
                self.failure = (
                    Status.SOLVER_ERROR,
                    f"{self.spec.name} {type(exc).__name__}: {exc}",
                )
        return time.perf_counter() - t0

    def _step(self, st: _State, radius_m: float) -> NDArray[np.float64] | None:
        """Solve one subproblem; the step ``d`` ``(N+1, 2)`` [km] (zero at the ends), or None."""
        assert self.sub is not None
        with self.sub.lock:
            self.set_data(st, radius_m)
            out = solve_conic(self.sub.problem, self.spec, tol=CONIC_TOL,
                              options=self.solver_options)  # fmt: skip
            value = self.sub.step.value
        self.iterations += 1
        self.conic_time += out.time
        if value is None or out.status not in (Status.OPTIMAL, Status.OPTIMAL_INACCURATE):
            # Unsolved (a status, or no point): the run cannot go on; the best so far stays.
            self.failure = (Status.SOLVER_ERROR,
                            f"{self.spec.name} {out.raw_status} {out.message}".strip())  # fmt: skip
            return None
        d = np.zeros_like(st.wp)
        d[1:-1] = value
        return d * _repair(st.wp, d, self.max_step)

    def stage(
        self, wp: NDArray, beta: float, tol: float, name: str, *, radius_m: float,
        max_radius_m: float, weights: NDArray | None = None,
    ) -> tuple[NDArray[np.float64], bool]:  # fmt: skip
        """SCvx at one ``beta`` from ``wp`` [km]: ``(last iterate [km], converged)``."""
        st = self.state_at(wp, beta, weights)
        radius = radius_m
        j_now = exact_objective(self.problem, st.wp * 1000.0)
        self.final = {"waypoints": st.wp * 1000.0, "surrogate": st.value * self.obj.scale,
                      "beta": beta}  # fmt: skip
        while self.iterations < self.max_iter:
            d = self._step(st, radius)
            if d is None:
                return st.wp, False
            cand = np.clip(st.wp + d, *self.square)
            pred = float(np.sum(st.grad[1:] * d[1:-1]))  # m(d) - m(0)
            if st.factor is not None:
                u = np.einsum("nab,na->nb", st.factor, d[1:-1])
                pred -= float(np.sum(u * u))
            actual, rho = 0.0, 0.0
            if pred > PRED_FLOOR:
                v_new = self.obj.evaluate(cand[:-1], beta, TAU_SCALE / beta, order=0,
                                          weights=weights)[0]  # fmt: skip
                actual = v_new - st.value
                rho = actual / pred
            accepted = bool(pred > PRED_FLOOR and rho > ETA[0])
            used = radius
            if accepted:
                st = self.state_at(cand, beta, weights)
                j_now = exact_objective(self.problem, cand * 1000.0)
                self.candidates.append((j_now, cand * 1000.0))
                self.best_j = max(self.best_j, j_now)
                self.final.update(waypoints=cand * 1000.0, surrogate=st.value * self.obj.scale)
            radius = next_radius(rho, radius, max_radius_m)
            self._record(name, beta, j_now, pred, actual, rho, used, accepted, st)
            if converged(pred, st.value, tol, radius):
                return st.wp, True
        return st.wp, False

    def _record(
        self, name: str, beta: float, j: float, pred: float, actual: float, rho: float,
        radius_m: float, accepted: bool, st: _State,
    ) -> None:  # fmt: skip
        self.history.append({
            "stage": name, "beta": beta, "objective": j, "best_objective": self.best_j,
            "model_objective": pred, "actual": actual, "rho": rho, "trust_radius": radius_m,
            "accepted": accepted, "surrogate": st.value * self.obj.scale,
            "time_s": time.perf_counter() - self.t_start,
        })  # fmt: skip
        if self.verbose:
            print(f"sca {self.iterations:4d} {name:>8} beta={beta:<5g} J={j:.10g} "
                  f"pred={pred:.3e} rho={rho:+.3f} radius={radius_m:.3g} m "
                  f"{'accepted' if accepted else 'rejected'}")  # fmt: skip

    def best(self) -> tuple[float, NDArray[np.float64]] | None:
        """The accepted iterate of highest exact J (None before any)."""
        return max(self.candidates, key=lambda c: c[0]) if self.candidates else None


def _below(value: float | None, reference: float | None) -> bool:
    """Whether ``value`` (None: nothing) ends below ``reference`` beyond rounding."""
    if reference is None:
        return False
    return value is None or value < reference - REFERENCE_RTOL * abs(reference)


def run_sca(
    problem: Problem,
    *,
    warm_start: str | ArrayLike = "dp",
    model: str = "second",
    betas: Sequence[float] | None = None,
    max_iter: int = 300,
    tol: float = 1e-7,
    trust_radius: float = 50.0,
    solver: str = DEFAULT_CONIC_SOLVER,
    formulation: str = "waypoints",
    h: float | None = None,
    verbose: bool = False,
    solver_options: Mapping[str, Any] | None = None,
) -> Solution:
    r"""Successive convexification of problem (3) under the smoothed rate, with trust regions.

    Parameters
    ----------
    warm_start : {"dp", "line"} or (N+1, 2) array_like [m]
        ``"dp"``: the DP waypoints and the DP value as the reference the result must not
        end below; ``"line"``: the straight line at constant speed; an array: those
        waypoints (feasible: within the square and the speed limit; no reference).
    model : {"first", "second"}
        The objective model (:data:`trajopt.formulations.sca.MODELS`): linear, or
        quadratic with each waypoint's 2 x 2 Hessian projected onto the NSD cone.
    betas : sequence of float [1/dB], optional
        Continuation schedule (default :data:`trajopt.methods.nlp.DEFAULT_BETAS`).
    max_iter : int
        Subproblems at most, over every stage.
    tol : float
        A stage converges when the predicted improvement is below
        ``tol * (1 + |phi|)`` (``phi`` per UE).
    trust_radius : float [m]
        Initial trust radius (infinity norm, per waypoint) of every stage.
    solver : str
        A conic solver installed here (:data:`trajopt.solvers.conic.CONIC_SOLVERS`).
    formulation : {"waypoints", "ocp"}
        ``"waypoints"``: positions at the DP's time step. ``"ocp"``: the double-integrator
        OCP under trapezoidal collocation (:mod:`trajopt.methods.sca_ocp`): dynamics and
        speed and acceleration cones exact, turn-rate rows linearised with an exact
        penalty, the best iterate within every limit as flown by the exact continuous
        metric; ``warm_start`` as for the ``ocp`` method (``"dp"``, ``"ipopt"``,
        ``"line"``, a trajectory, a result or positions).
    h : float [s], optional
        ``formulation="ocp"`` only: the control step (default 2 s; ``T`` a multiple of it).
    verbose : bool
        Print one line per subproblem (the conic solver's own log is not printed).
    solver_options : mapping, optional
        The conic solver's own options, passed through.

    Returns
    -------
    Solution
        The best accepted iterate by the exact objective; ``iterations`` the subproblems
        solved; ``stats["history"]`` one record per subproblem (``objective``: exact
        objective of the current iterate after it, ``model_objective``: predicted
        improvement of ``phi`` per UE, ``actual``, ``rho``, ``trust_radius`` [m] of the
        subproblem, ``accepted``, ``beta``, ``stage``, ``time_s`` since the start).

    Raises
    ------
    TrajoptError
        For a bad option value or an unknown or not-installed solver.
    """
    t_start = time.perf_counter()
    schedule = _check_betas(betas, problem.objective)
    tol = _check_positive("tol", tol)
    trust_radius = _check_positive("trust_radius", trust_radius)
    options = _check_misc(max_iter, verbose, solver_options)
    lookup(MODELS, model, "model")
    spec = get_conic_solver(solver)
    if formulation not in FORMULATIONS:
        raise TrajoptError(f"unknown formulation {formulation!r}; valid: {', '.join(FORMULATIONS)}")
    if formulation == "ocp":
        from trajopt.methods.sca_ocp import run_sca_ocp

        return run_sca_ocp(
            problem, spec, warm_start=warm_start, model=model, schedule=schedule,
            max_iter=int(max_iter), tol=tol, trust_radius=trust_radius,
            h=2.0 if h is None else _check_positive("h", h), verbose=bool(verbose),
            options=options, t_start=t_start,
        )  # fmt: skip
    if h is not None:
        raise TrajoptError("h (the control step) is an option of formulation='ocp' only")

    sc, n = problem.scenario, problem.n_steps
    t0 = time.perf_counter()
    obj = smoothed_objective(sc, problem.objective, n)
    sub = subproblem(n, model) if n >= 2 else None
    build_time = time.perf_counter() - t0

    start = resolve_start(problem, warm_start)
    if start.waypoints is None:
        raise TrajoptError(
            "warm_start 'none' gives no point and SCA linearises around one: "
            "pass warm_start='dp', 'line', waypoints, a Result or a result file"
        )
    if not start.stats.get("warm_start_feasible", True):
        raise TrajoptError(
            "warm_start must keep the speed limit, the flight square and the end points "
            "(SCA's first subproblem is built around it); this one does not"
        )
    wp0 = np.array(start.waypoints, dtype=float)
    wp0[0], wp0[-1] = sc.start, sc.destination
    reference = start.reference

    run = _Runner(problem, sub, obj, spec, model=model, max_iter=int(max_iter),
                  solver_options=options, verbose=bool(verbose), t_start=t_start)  # fmt: skip
    width = sc.flight_square[1] - sc.flight_square[0]
    stages: list[str] = []
    done = True  # whether the last stage run converged
    if sub is None:  # N = 1: the only path, nothing to optimise
        run.candidates.append((exact_objective(problem, wp0), wp0))
    else:
        build_time += run.compile(wp0 / 1000.0, schedule[0], trust_radius)
        wp = wp0 / 1000.0
        for j, beta in enumerate(schedule):
            if run.failure:
                break
            # stages before the last only lead into a basin: a looser tolerance
            stage_tol = tol if j == len(schedule) - 1 else max(tol, INTERMEDIATE_TOL)
            stages.append(f"beta{j}")
            wp, done = run.stage(wp, beta, stage_tol, stages[-1], radius_m=trust_radius,
                                      max_radius_m=width)  # fmt: skip
        top = run.best()
        if obj.n_weights and top is not None and not run.failure:
            # p5: the percentile's own local model, ranks frozen at the best point.
            stages.append("rank")
            radius = min(trust_radius, TRUST_RADII_M[0])
            _, done = run.stage(top[1] / 1000.0, schedule[-1], tol, "rank",
                                     radius_m=radius, max_radius_m=TRUST_RADII_M[0],
                                     weights=rank_weights(problem, top[1]))  # fmt: skip
        top = run.best()
        if (
            _below(None if top is None else top[0], reference)
            and not run.failure
            and (run.iterations < run.max_iter)
        ):
            # Never below the start: the sharp surrogate near the DP is the exact
            # objective's local model, so small steps from it cannot lose much.
            stages.append("fallback")
            radius = min(trust_radius, FALLBACK_RADIUS_M)
            weights = rank_weights(problem, wp0) if obj.n_weights else None
            _, done = run.stage(wp0 / 1000.0, schedule[-1] * SHARPEN, tol, "fallback",
                                     radius_m=radius, max_radius_m=radius,
                                     weights=weights)  # fmt: skip
    return _solution(run, problem, wp0, start, reference, stages, done, schedule,
                     formulation, build_time, t_start)  # fmt: skip


def _solution(
    run: _Runner, problem: Problem, wp0: NDArray, start: Any, reference: float | None,
    stages: list[str], done: bool, schedule: tuple[float, ...], formulation: str,
    build_time: float, t_start: float,
) -> Solution:  # fmt: skip
    """The :class:`Solution` of a run: the best exact iterate, its status and stats."""
    top, iters = run.best(), run.iterations
    stats: dict[str, Any] = {
        **start.stats,
        "warm_start": start.name,
        "model": run.model,
        "solver": run.spec.name,
        "formulation": formulation,
        "betas": list(schedule),
        "stages": stages,
        "history": run.history,
        "final_iterate": run.final.get("waypoints"),
        "final_surrogate": run.final.get("surrogate"),
        "final_beta": run.final.get("beta"),
        **run_counts(run.history, iters, run.conic_time),
    }
    status, raw, notes = run_status(run.failure, top is not None, iters, run.max_iter, done)
    waypoints: NDArray[np.float64] | None = None
    if top is not None:
        waypoints = top[1].copy()
        stats["objective_exact"] = top[0]
    elif not run.failure:
        # No step was accepted: the start is the last iterate (and feasible); say so.
        waypoints = wp0.copy()
        stats["objective_exact"] = exact_objective(problem, wp0)
        notes.append("no step was accepted: the start is returned")
    if waypoints is not None:
        waypoints[0], waypoints[-1] = problem.scenario.start, problem.scenario.destination
    if reference is not None and waypoints is not None:
        stats["gain_over_reference"] = (stats["objective_exact"] - reference) / abs(reference)
        if top is not None and _below(top[0], reference):
            status = Status.BELOW_REFERENCE
            tried = (f", even after a sharper beta in a {FALLBACK_RADIUS_M:g} m trust region "
                     "around the DP" if "fallback" in stages else "")  # fmt: skip
            notes.insert(0, f"the best SCA iterate (exact J = {top[0]:.10g}) ends below the DP "
                            f"optimum it started from ({reference:.10g}){tried}")  # fmt: skip
    return Solution(
        status=status,
        waypoints=waypoints,
        raw_status=raw,
        iterations=iters,
        build_time=build_time,
        solve_time=time.perf_counter() - t_start - build_time,
        message="; ".join(notes),
        stats=stats,
    )
