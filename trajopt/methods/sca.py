r"""The ``"sca"`` method: successive convexification of the waypoint problem (SCA / SCvx).

Each iteration solves the convex subproblem of :mod:`trajopt.formulations.sca` (constraints
exact, a concave model of the smoothed objective :math:`\phi`, a trust region of radius
:math:`\Delta` per waypoint) in CVXPY with a conic backend of
:data:`trajopt.solvers.conic.CONIC_SOLVERS`, and judges the step as SCvx does (Mao, Szmuk
and Acikmese) on the ratio of the actual to the predicted improvement,

.. math::
    \rho = \frac{\phi(\bar r + d) - \phi(\bar r)}{m(d) - m(0)}:

the step passes if :math:`\rho > \eta_0`, the radius is halved if :math:`\rho < \eta_1` and
doubled if :math:`\rho > \eta_2` (:data:`ETA`). With ``acceptance="exact"`` (the default) a
step that passes is accepted only if its exact objective is also not below the current
point's; one that fails this filter is rejected and the radius halved (from the step's
length if shorter), so the exact objective of the accepted iterates never falls, over the
whole run. A stage converges when the predicted improvement falls below ``tol``
(relative) or the radius below :data:`RADIUS_TOL_M`; under the filter that may be where
the model's steps lower the exact objective rather than a stationary point of
:math:`\phi` (``stats["final_stop"]``).

Side constraints and an energy penalty (:mod:`trajopt.formulations.sca_side`) are rows of
the same subproblem: no-fly half-planes at points along every segment, the path length as
cones, the energy by a convex upper model, all inner approximations, and the capacity
floors linearised. On top of the ratio test and the filter, a step is accepted only if its
waypoints, flown straight, keep every constraint by its exact check
(``rejected_by="constraint"`` otherwise, the radius shrunk as for the filter), so every
accepted iterate keeps them all; the merit and the exact objective of an energy-penalised
problem are less ``lambda E``, ``E`` the energy as flown. With CLARABEL, each solve leaves
out the linear rows its trust box cannot reach
(:meth:`~trajopt.formulations.sca_side.SidePoint.within`): the same optimum, a smaller
programme.

The pipeline of :func:`run_sca`, as the NLP's (:mod:`trajopt.methods.nlp`):

1. start from the DP waypoints (``warm_start="dp"``: the constrained DP, without the
   capacity floors it cannot hold), the straight line (``"line"``) or given waypoints; a
   start that breaks a side constraint is restored first
   (:func:`trajopt.methods.sca_side.restore`);
2. continuation on the surrogate's sharpness ``beta`` (soft to sharp, the radius reset
   at each stage, each stage from the last accepted point), loose tolerance on the
   stages before the last;
3. ``p5`` only: a last stage on the frozen-rank model of the percentile at the best
   point (its CVaR surrogate is only a lower bound), the radius capped at 40 m;
4. the answer is the best of the start and the accepted iterates on the *exact*
   objective (under the filter, the last accepted point), so never below the start; a
   start itself below the DP value it came from (rounding beyond
   :data:`~trajopt.methods.steps.REFERENCE_RTOL`) would be :attr:`Status.BELOW_REFERENCE`.

Status: ``optimal`` when the last stage converged, ``user_limit`` when ``max_iter``
subproblems were solved first, ``numerical_error`` (no waypoints) when no point kept every
side constraint (the restoration stopped first). ``stats["history"]`` has one record per
subproblem of the stages, ``stats["restoration"]`` one per subproblem of the restoration.

``formulation="ocp"`` runs the same rules on the double-integrator OCP, judged on the
continuous metric (:mod:`trajopt.methods.sca_ocp`). See ``docs/sca.md``.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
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
from trajopt.formulations.sca_side import SideModel, SidePoint, penalty, side_model
from trajopt.formulations.smoothing import TAU_SCALE, rank_weights
from trajopt.methods.continuation import TRUST_RADII_M, stage_tolerances
from trajopt.methods.floor_start import DP_FLOORS, floor_start
from trajopt.methods.sca_side import (
    RESTORE_WEIGHT,
    check_side,
    exact_value,
    restore,
    start_problem,
    surrogate_name,
    unrestored,
)
from trajopt.methods.starts import Start, resolve_start
from trajopt.methods.steps import (
    Clock,
    below,
    below_message,
    broken_constraints,
    check_betas,
    check_bool,
    check_fleet_options,
    check_int,
    check_positive,
    exact_objective,
    gain,
    start_record,
)
from trajopt.methods.trust_region import (
    CONIC_TOL,
    ETA,
    INTERMEDIATE_TOL,
    PRED_FLOOR,
    RADIUS_TOL_M,
    converged,
    next_radius,
    repair_step,
    run_counts,
    run_status,
    step_verdict,
)
from trajopt.problem.problem import Problem
from trajopt.result import Solution
from trajopt.solvers.clarabel_direct import (
    ClarabelDirect,
    dropped_row_offset,
    prepare_subproblem,
    solve_subproblem,
)
from trajopt.solvers.conic import (
    DEFAULT_CONIC_SOLVER,
    ConicSolver,
    check_conic_options,
    get_conic_solver,
)
from trajopt.status import Status

__all__ = ["ACCEPTANCE", "ETA", "FORMULATIONS", "RADIUS_TOL_M", "SCAOptions", "run_sca"]

#: Relative margin of the subproblem's speed cones, above the conic tolerance, so that a
#: step rarely needs :func:`repair_step` to meet the limit itself (which holds exactly).
STEP_MARGIN = 1e-8
#: Formulations of ``formulation=``: the waypoints at the DP's step, or the
#: double-integrator OCP (:mod:`trajopt.methods.sca_ocp`).
FORMULATIONS: tuple[str, ...] = ("waypoints", "ocp")
#: Step acceptance rules of ``acceptance=``.
ACCEPTANCE: dict[str, str] = {
    "exact": "ratio test on the smoothed objective and the exact objective not below the "
    "last accepted point's: accepted iterates monotone in the exact objective",
    "smoothed": "ratio test on the smoothed objective only (SCvx): a first-order stationary "
    "point of the smoothed objective, the exact one not monotone",
}


@dataclass
class _State:
    """The current iterate of one stage: waypoints [km], ``phi`` and its model; with side
    rows, their linearisation and the merit the ratio test reads (``phi`` without)."""

    wp: NDArray[np.float64]
    value: float
    grad: NDArray[np.float64]
    factor: NDArray[np.float64] | None
    side: SidePoint | None = None
    merit: float = 0.0
    restore: bool = False


class _Runner:
    """One run of SCvx on one problem: the iterates, the candidates and the history.

    Positions are in km inside (the subproblem's and the surrogate's unit), in metres
    in the history, the iterates kept and the result. With side constraints (``side``),
    every accepted iterate keeps each of them exactly (their checks as flown), and a start
    that does not is restored first (:func:`~trajopt.methods.sca_side.restore`); ``best``
    is None until a point keeps them all.
    """

    def __init__(
        self, problem: Problem, sub: Subproblem | None, obj: SmoothedObjective,
        opts: SCAOptions, *, side: SideModel | None, start_m: NDArray[np.float64],
        t_start: float,
    ) -> None:  # fmt: skip
        sc = problem.scenario
        self.problem, self.sub, self.obj, self.spec = problem, sub, obj, opts.spec
        self.model, self.max_iter, self.verbose = opts.model, opts.max_iter, opts.verbose
        self.exact_filter = opts.acceptance == "exact"
        self.solver_options, self.t_start = opts.solver_options, t_start
        self.max_step = sc.v_max * problem.step_scenario.delta / 1000.0  # km per step
        self.square = (sc.flight_square[0] / 1000.0, sc.flight_square[1] / 1000.0)
        self.side = side
        # rows the trust region leaves slack are dropped from each solve, where the solver can
        self.drop_offset = dropped_row_offset(opts.spec.name, opts.solver_options)
        self._rates: tuple[bytes, NDArray[np.float64]] | None = None
        self.history: list[dict[str, Any]] = []
        self.restoration: list[dict[str, Any]] = []
        # (exact J, wp [m]) of the last accepted point (or the start), and of the best of
        # them: the same point under the exact filter, which keeps their J monotone
        self.current = (self.exact(start_m), start_m)
        self.start_broken = self.broken(start_m)
        self.best: tuple[float, NDArray[np.float64]] | None = (
            None if self.start_broken else self.current
        )
        self.start_j = self.current[0]
        self.iterations = 0
        self.conic_time = 0.0
        self.failure: tuple[Status, str] | None = None
        self.final: dict[str, Any] = {}  # the last iterate of the last stage run
        # per subproblem: CLARABEL from CVXPY's compiled data (Subproblem.direct) or None,
        # set by compile()
        self.direct: dict[Subproblem, ClarabelDirect | None] = {}

    # ------------------------------------------------------------------ exact judgement
    def rates(self, wp_m: NDArray[np.float64]) -> NDArray[np.float64]:
        """The exact rates ``(N, K)`` at ``wp_m[:-1]`` [m] (the last point's kept)."""
        key = wp_m.tobytes()
        if self._rates is None or self._rates[0] != key:
            self._rates = (key, self.problem.channel.rates(wp_m[:-1]))
        return self._rates[1]

    def exact(self, wp_m: NDArray[np.float64]) -> float:
        """The exact objective of waypoints [m] (less ``lambda E`` if energy-penalised)."""
        if self.side is None:
            return exact_objective(self.problem, wp_m)
        return exact_value(self.problem, wp_m, self.rates(wp_m))

    def broken(self, wp_m: NDArray[np.float64]) -> list[str]:
        """The side constraints waypoints [m] break as flown (empty: all kept)."""
        if not self.problem.constraints:
            return []
        floors = self.side is not None and self.side.floor_ues.size
        return broken_constraints(self.problem, wp_m, self.rates(wp_m) if floors else None)

    # ------------------------------------------------------------------ models
    def state_at(
        self, wp: NDArray, beta: float, weights: NDArray | None, *, restore: bool = False
    ) -> _State:
        """``phi``, its gradient and (second model) NSD factors at waypoints ``wp`` [km];
        with side rows, their linearisation and the merit."""
        order = 2 if self.model == "second" else 1
        v, g, h, _ = self.obj.evaluate(wp[:-1], beta, TAU_SCALE / beta, order=order,
                                       weights=weights)  # fmt: skip
        factor = nsd_factor(h[1:]) if order == 2 and h is not None else None
        if self.side is None:
            return _State(wp, v, g, factor, merit=v)
        rates = self.rates(wp * 1000.0) if self.side.floor_ues.size else None
        pt = self.side.linearise(wp, beta, rates)
        merit = self._merit(v, pt.energy, pt.excess, restore)
        return _State(wp, v, g, factor, pt, merit, restore)

    def _energy_weight(self) -> float:
        en = self.side.energy if self.side is not None else None
        return en.weight if en is not None and self.side.structure.energy_penalty else 0.0

    def _merit(self, value: float, energy: float, excess: dict[str, float], restore: bool
               ) -> float:  # fmt: skip
        """``phi - lambda E`` (per UE), and in the restoration ``w (phi - lambda E) - sum_c
        p_c excess_c`` (:data:`~trajopt.methods.sca_side.RESTORE_WEIGHT`)."""
        merit = value - self._energy_weight() * energy
        return RESTORE_WEIGHT * merit - penalty(excess) if restore else merit

    def merit(self, wp: NDArray, beta: float, weights: NDArray | None, restore: bool) -> float:
        """The merit of a candidate ``wp`` [km] (``phi`` itself without side rows)."""
        v = self.obj.evaluate(wp[:-1], beta, TAU_SCALE / beta, order=0, weights=weights)[0]
        if self.side is None:
            return v
        excess: dict[str, float] = {}
        if restore:
            rates = self.rates(wp * 1000.0) if self.side.floor_ues.size else None
            excess = self.side.excess(wp, rates)
        energy = self.side.energy_of(wp) if self._energy_weight() else 0.0  # read if penalised
        return self._merit(v, energy, excess, restore)

    def predicted(self, st: _State, d: NDArray, e: float | None) -> float:
        """The model's improvement ``m(d) - m(0)`` of the merit at the step ``d`` [km]."""
        pred = float(np.sum(st.grad[1:] * d[1:-1]))
        if st.factor is not None:
            u = np.einsum("nab,na->nb", st.factor, d[1:-1])
            pred -= float(np.sum(u * u))
        if st.side is None or self.side is None:
            return pred
        if e is not None and self._energy_weight():
            pred -= self._energy_weight() * (e - st.side.energy)
        if not st.restore:
            return pred
        after = penalty(self.side.model_excess(st.side, st.wp, d, e))
        return RESTORE_WEIGHT * pred - (after - penalty(st.side.excess))

    # ------------------------------------------------------------------ subproblems
    def data(self, st: _State, radius_m: float) -> dict[str, Any]:
        """The subproblem's data around ``st`` (keywords of :meth:`Subproblem.values`);
        in the restoration the objective's model at :data:`RESTORE_WEIGHT`."""
        grad, factor = st.grad[1:], st.factor
        out: dict[str, Any] = dict(
            center_km=st.wp[1:-1], grad=grad, factor=factor,
            radius_km=radius_m / 1000.0, start_km=st.wp[0], destination_km=st.wp[-1],
            max_step_km=self.max_step * (1.0 - STEP_MARGIN), square_km=self.square,
        )  # fmt: skip
        if st.side is not None:
            side = out["side"] = (
                st.side.values
                if self.drop_offset is None
                else st.side.within(radius_m / 1000.0, self.drop_offset)
            )
            if st.restore:
                w = RESTORE_WEIGHT
                out.update(grad=grad * w, factor=None if factor is None else factor * w**0.5)
                if "e_weight" in side:
                    out["side"] = {**side, "e_weight": side["e_weight"] * w}
        return out

    def compile(self, sub: Subproblem, st: _State, radius_m: float) -> None:
        """Canonicalise ``sub`` for the solver (once per structure), with the data at
        ``st``.

        CVXPY would do it on the first solve; done before the first stage it is counted as
        build time, as is the fast path's (:meth:`Subproblem.direct`), used when it takes
        the options.
        """
        direct, refused = prepare_subproblem(sub, self.spec.name, self.data(st, radius_m),
                                             self.solver_options)  # fmt: skip
        self.direct[sub] = direct
        if refused is not None:  # the solver's refusal of the data: a status
            self.failure = (Status.SOLVER_ERROR, refused)

    def step(self, sub: Subproblem, st: _State, radius_m: float
              ) -> tuple[NDArray[np.float64], float | None] | None:  # fmt: skip
        """Solve one subproblem: the step ``d`` ``(N+1, 2)`` [km] (zero at the ends) and the
        energy model there (normalised; None without it), or None."""
        if sub not in self.direct:
            self.compile(sub, st, radius_m)
            if self.failure:
                return None
        out, vals = solve_subproblem(sub, self.spec, self.data(st, radius_m),
                                     self.direct[sub], tol=CONIC_TOL,
                                     options=self.solver_options)  # fmt: skip
        self.iterations += 1
        self.conic_time += out.time
        if vals[0] is None or out.status not in (Status.OPTIMAL, Status.OPTIMAL_INACCURATE):
            # Unsolved (a status, or no point): the run cannot go on; the best so far stays.
            self.failure = (Status.SOLVER_ERROR,
                            f"{self.spec.name} {out.raw_status} {out.message}".strip())  # fmt: skip
            return None
        d = np.zeros_like(st.wp)
        d[1:-1] = vals[0]
        s = repair_step(st.wp, d, self.max_step)
        e = None
        if len(vals) > 1 and st.side is not None:  # the energy model along the pulled-back step
            e = st.side.energy + s * (float(vals[1]) - st.side.energy)
        return d * s, e

    # ------------------------------------------------------------------ stages
    def stage(
        self, start: tuple[float, NDArray], beta: float, tol: float, name: str, *,
        radius_m: float, max_radius_m: float, weights: NDArray | None = None,
    ) -> bool:  # fmt: skip
        """SCvx at one ``beta`` from ``start`` ``(exact J, wp [m])``; whether it converged."""
        assert self.sub is not None and self.best is not None
        j_now, wp_m = start
        st = self.state_at(wp_m / 1000.0, beta, weights)
        radius = radius_m
        self.final = {"waypoints": wp_m, "surrogate": st.value * self.obj.scale, "beta": beta}
        while self.iterations < self.max_iter:
            step = self.step(self.sub, st, radius)
            if step is None:
                return False
            cand = np.clip(st.wp + step[0], *self.square)
            pred = self.predicted(st, step[0], step[1])
            actual, rho, j_cand, rejected_by, broken = self._judge(st, cand, pred, beta,
                                                                   weights, j_now)  # fmt: skip
            used = radius
            if rejected_by is None:
                assert j_cand is not None
                st = self.state_at(cand, beta, weights)
                j_now = j_cand
                self.current = (j_now, cand * 1000.0)
                if j_now >= self.best[0]:  # ties: the later point, where the run went on
                    self.best = self.current
                self.final.update(waypoints=cand * 1000.0, surrogate=st.value * self.obj.scale)
            # a step the exact checks turned down shrinks the radius as the filter's does
            rule = "exact" if rejected_by == "constraint" else rejected_by
            radius = next_radius(rho, radius, max_radius_m, rule,
                                 step=float(np.max(np.abs(step[0]))) * 1000.0)  # fmt: skip
            self._record(name, beta, j_now, j_cand, pred, actual, rho, used, rejected_by, st,
                         broken)  # fmt: skip
            if converged(pred, st.merit, tol, radius):
                # "exact": the filter, not the model, stopped it (not a stationary point of phi)
                self.final["stop"] = "exact" if rejected_by == "exact" else "model"
                return True
        return False

    def _judge(
        self, st: _State, cand: NDArray, pred: float, beta: float, weights: NDArray | None,
        j_now: float,
    ) -> tuple[float, float, float | None, str | None, list[str]]:  # fmt: skip
        """``(actual, rho, exact J, rejected_by, broken)`` of a candidate [km]: the ratio
        test, the exact filter, then the exact checks of the side constraints as flown."""
        actual, rho, j_cand = 0.0, 0.0, None
        if pred > PRED_FLOOR:
            actual = self.merit(cand, beta, weights, False) - st.merit
            rho = actual / pred
            if rho > ETA[0]:  # the exact filter is asked only of a good-ratio step
                j_cand = self.exact(cand * 1000.0)
        rejected_by = step_verdict(pred, rho, j_cand, j_now if self.exact_filter else None)
        broken: list[str] = []
        if rejected_by is None:
            broken = self.broken(cand * 1000.0)
            rejected_by = "constraint" if broken else None
        return actual, rho, j_cand, rejected_by, broken

    def _record(
        self, name: str, beta: float, j: float, j_cand: float | None, pred: float,
        actual: float, rho: float, radius_m: float, rejected_by: str | None, st: _State,
        broken: list[str],
    ) -> None:  # fmt: skip
        assert self.best is not None
        accepted = rejected_by is None
        self.history.append({
            "stage": name, "beta": beta, "objective": j, "best_objective": self.best[0],
            "candidate_objective": j_cand, "model_objective": pred, "actual": actual,
            "rho": rho, "trust_radius": radius_m, "accepted": accepted,
            "rejected_by": rejected_by, "surrogate": st.value * self.obj.scale,
            "time_s": time.perf_counter() - self.t_start,
        })  # fmt: skip
        if self.side is not None:  # what the test as flown saw: the iterate, or what broke
            self.history[-1].update(waypoints=st.wp * 1000.0 if accepted else None,
                                    broken=broken or None)  # fmt: skip
        if self.verbose:
            verdict = "accepted" if rejected_by is None else f"rejected ({rejected_by})"
            print(f"sca {self.iterations:4d} {name:>8} beta={beta:<5g} J={j:.10g} "
                  f"pred={pred:.3e} rho={rho:+.3f} radius={radius_m:.3g} m {verdict}")  # fmt: skip


def run_sca(
    problem: Problem,
    *,
    warm_start: str | ArrayLike = "dp",
    model: str = "second",
    acceptance: str = "exact",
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
        end below (the constrained DP; without the capacity floors, and then no
        reference); ``"line"``: the straight line at constant speed; an array: those
        waypoints (feasible: within the square and the speed limit; no reference). A
        start that breaks a side constraint is restored first.
    model : {"first", "second"}
        The objective model (:data:`trajopt.formulations.sca.MODELS`): linear, or
        quadratic with each waypoint's 2 x 2 Hessian projected onto the NSD cone.
    acceptance : {"exact", "smoothed"}
        :data:`ACCEPTANCE`. ``"exact"``: the ratio test on the smoothed objective and the
        exact objective not below the current point's (accepted iterates monotone in it).
        ``"smoothed"``: the ratio test alone (SCvx's rule: a first-order stationary point of
        the smoothed objective; the exact one of the iterates may fall, the best is kept).
    betas : sequence of float [1/dB], optional
        Continuation schedule (default :data:`trajopt.formulations.smoothing.DEFAULT_BETAS`).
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
        ``formulation="ocp"`` only: the control step (default 2 s; ``T / ceil(T / h)``
        when it does not divide ``T``, as for the ``ocp`` method).
    verbose : bool
        Print one line per subproblem (the conic solver's own log is not printed).
    solver_options : mapping, optional
        The conic solver's own options, passed through; ones it refuses (unknown name,
        wrong type, value out of range) are a :class:`~trajopt.errors.TrajoptError`
        before anything is built (:func:`~trajopt.solvers.conic.check_conic_options`).

    Returns
    -------
    Solution
        The best of the start and the accepted iterates by the exact objective (with side
        constraints, of those that keep them all);
        ``iterations`` the subproblems solved; ``stats["history"]`` one record per
        subproblem (``objective``: exact objective of the current iterate after it,
        ``candidate_objective``: the step's, when its ratio passed, ``best_objective``,
        ``model_objective``: predicted improvement of ``phi`` per UE, ``actual``, ``rho``,
        ``trust_radius`` [m] of the subproblem, ``accepted``, ``rejected_by``: None,
        ``"ratio"`` or ``"exact"``, ``beta``, ``stage``, ``time_s`` since the start);
        ``stats["start_objective"]``, ``stats["n_rejected_exact"]``, and
        ``stats["final_stop"]``: ``"model"`` if the last stage converged on the SCvx test,
        ``"exact"`` if on a step the filter rejected, None if it did not converge. With
        side constraints or an energy penalty, each history record also has
        ``waypoints`` (the accepted iterate [m], None on a rejected step) and ``broken``
        (the constraints a candidate broke as flown, ``rejected_by="constraint"``), and
        ``stats`` has ``side_rows`` (the rows: points per segment and margin of each zone,
        the budgets held), ``start_broken``, ``restoration`` (per subproblem: ``merit``,
        ``model_objective``, ``actual``, ``rho``, ``trust_radius``, ``accepted``,
        ``broken``, ``excess``) and ``n_rejected_constraint``; with ``MinRate``,
        ``start_without`` (the floors the start was resolved without) and
        ``dp_value_without_floors`` for ``dp_value``.

    Raises
    ------
    TrajoptError
        For a bad option value or an unknown or not-installed solver; for side constraints
        or an energy penalty with ``formulation="ocp"``, or an energy penalty on another
        objective than pf, sum or p5.
    """
    if problem.scenario.uavs:
        return _fleet(problem, warm_start, model, acceptance, betas, max_iter, tol,
                      trust_radius, solver, formulation, h, solver_options)  # fmt: skip
    clock = Clock()
    opts = _check(
        problem, model=model, acceptance=acceptance, betas=betas, max_iter=max_iter, tol=tol,
        trust_radius=trust_radius, solver=solver, formulation=formulation, h=h,
        verbose=verbose, solver_options=solver_options,
    )  # fmt: skip
    if problem.scenario.altitude is not None:  # the height per node
        from trajopt.methods.sca_altitude import run_sca_altitude

        return run_sca_altitude(problem, opts, warm_start, clock)
    if formulation == "ocp":
        from trajopt.methods.sca_ocp import run_sca_ocp

        return run_sca_ocp(problem, opts, warm_start, clock)
    sc, n = problem.scenario, problem.n_steps
    with clock.build():
        obj = smoothed_objective(sc, surrogate_name(problem), n)
        side = side_model(problem)
        sub = subproblem(n, model, None if side is None else side.structure) if n >= 2 else None
    start = _start(problem, warm_start)
    run = _Runner(problem, sub, obj, opts, side=side, start_m=start.waypoints,
                  t_start=clock.t_start)  # fmt: skip
    stages: list[str] = []
    done = True  # whether the last stage run converged
    if sub is not None:  # N = 1: the only path, nothing to optimise
        with clock.build():
            st = run.state_at(run.current[1] / 1000.0, opts.schedule[0], None)
            run.compile(sub, st, opts.trust_radius)
        if run.best is None and not run.failure:  # the start breaks a side constraint
            width = sc.flight_square[1] - sc.flight_square[0]
            restore(run, opts.schedule[-1], opts.tol, opts.trust_radius, width)
        if run.best is not None:
            stages, done = _stages(run, opts)
    return clock.solution(**_report(run, start, stages, done, opts))


def _fleet(
    problem: Problem, warm_start: Any, model: str, acceptance: str, betas: Any, max_iter: Any,
    tol: Any, trust_radius: Any, solver: str, formulation: str, h: Any, solver_options: Any,
) -> Solution:  # fmt: skip
    """A fleet's run (:func:`~trajopt.methods.fleet_sca.run_sca_fleet`), refusing the
    options it does not take."""
    from trajopt.methods.fleet_sca import FLEET_MODELS, run_sca_fleet

    check_fleet_options("SCA", [("model", model, FLEET_MODELS),
                                ("acceptance", acceptance, ("exact",)),
                                ("formulation", formulation, ("waypoints",)),
                                ("h", h, (None,)),
                                ("solver_options", solver_options, (None,))])  # fmt: skip
    return run_sca_fleet(
        problem, warm_start=warm_start, model=model, betas=betas, max_iter=max_iter, tol=tol,
        trust_radius=trust_radius, solver=solver,
    )  # fmt: skip


@dataclass(frozen=True)
class SCAOptions:
    """The options of one ``sca`` run, checked (:func:`run_sca`'s, ``h`` and ``verbose``
    as used, the solver's options as it takes them)."""

    model: str
    acceptance: str
    schedule: tuple[float, ...]
    max_iter: int
    tol: float
    trust_radius: float
    spec: ConicSolver
    formulation: str
    h: float | None
    verbose: bool
    solver_options: dict[str, Any]


def _check(
    problem: Problem, *, model: str, acceptance: str, betas: Any, max_iter: Any, tol: Any,
    trust_radius: Any, solver: str, formulation: str, h: Any, verbose: Any,
    solver_options: Any,
) -> SCAOptions:  # fmt: skip
    """Check :func:`run_sca`'s options (bad input: :class:`TrajoptError`) before anything
    is built; ``h`` defaults to 2 s with ``formulation="ocp"``, and is refused without;
    side constraints and energy penalties are the waypoints' (:func:`check_side`)."""
    if formulation in FORMULATIONS:
        check_side(problem, formulation)
    schedule = check_betas(betas, surrogate_name(problem))
    tol = check_positive("tol", tol)
    trust_radius = check_positive("trust_radius", trust_radius)
    max_iter = check_int("max_iter", max_iter, 1)
    verbose = check_bool("verbose", verbose)
    lookup(MODELS, model, "model")
    lookup(ACCEPTANCE, acceptance, "acceptance")
    spec = get_conic_solver(solver)
    options = check_conic_options(spec, solver_options)
    if formulation not in FORMULATIONS:
        raise TrajoptError(f"unknown formulation {formulation!r}; valid: {', '.join(FORMULATIONS)}")
    if formulation == "ocp":
        h = 2.0 if h is None else check_positive("h", h)
    elif h is not None:
        raise TrajoptError("h (the control step) is an option of formulation='ocp' only")
    return SCAOptions(
        model, acceptance, schedule, max_iter, tol, trust_radius, spec, formulation, h,
        verbose, options,
    )  # fmt: skip


def _start(problem: Problem, warm_start: Any) -> Start:
    """The resolved start, its end points snapped to the mission's; bad input if it gives no
    point or one outside the limits (the first subproblem is built around it). With capacity
    floors, ``"dp"`` is the DP of the floors priced if it meets them
    (:func:`~trajopt.methods.floor_start.floor_start`), else the start resolved without them
    (:func:`~trajopt.methods.sca_side.start_problem`); then the DP's value is no reference."""
    base, floors = start_problem(problem)
    priced = (
        floor_start(problem)
        if floors and isinstance(warm_start, str) and warm_start == "dp"
        else None
    )
    if priced is not None and priced.met:
        start = Start(DP_FLOORS, priced.waypoints, None, {**priced.stats, "start": DP_FLOORS})
    else:
        start = resolve_start(base, warm_start)
    if floors and start.name != DP_FLOORS:
        stats = {**start.stats, "start_without": floors}
        if "dp_value" in stats:
            stats["dp_value_without_floors"] = stats.pop("dp_value")
        start = replace(start, reference=None, stats=stats)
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
    sc = problem.scenario
    wp0 = np.array(start.waypoints, dtype=float)
    wp0[0], wp0[-1] = sc.start, sc.destination
    return replace(start, waypoints=wp0)


def _stages(run: _Runner, opts: SCAOptions) -> tuple[list[str], bool]:
    """The continuation on ``beta``, each stage from the last accepted point, then (``p5``)
    the frozen-rank stage at the best point: the stages' names, and whether the last
    converged."""
    sc = run.problem.scenario
    width = sc.flight_square[1] - sc.flight_square[0]
    stages: list[str] = []
    done = True
    for j, beta, stage_tol in stage_tolerances(opts.schedule, opts.tol, INTERMEDIATE_TOL):
        if run.failure:
            break
        stages.append(f"beta{j}")
        done = run.stage(run.current, beta, stage_tol, stages[-1], radius_m=opts.trust_radius,
                         max_radius_m=width)  # fmt: skip
    if run.obj.n_weights and not run.failure:
        # p5: the percentile's own local model, ranks frozen at the best point.
        stages.append("rank")
        done = run.stage(run.best, opts.schedule[-1], opts.tol, "rank",
                         radius_m=min(opts.trust_radius, TRUST_RADII_M[0]),
                         max_radius_m=TRUST_RADII_M[0],
                         weights=rank_weights(run.problem, run.best[1]))  # fmt: skip
    return stages, done


def _report(
    run: _Runner, start: Start, stages: list[str], done: bool, opts: SCAOptions
) -> dict[str, Any]:
    """The :class:`Solution`'s fields of a run: the best exact iterate, its status and
    stats; :attr:`Status.BELOW_REFERENCE` if it ends below the DP it started from."""
    stats = _stats(run, start, stages, opts)
    if run.best is None:
        return unrestored(run, stats)
    # N = 1 has no step to accept: its only path counts as kept; so does a restored start
    kept = stats["n_accepted"] > 0 or run.sub is None or bool(run.start_broken)
    status, raw, notes = run_status(run.failure, kept, run.iterations, run.max_iter, done)
    waypoints: NDArray[np.float64] | None = None
    j_best, wp_best = run.best
    if kept or not run.failure:
        sc = run.problem.scenario
        waypoints = wp_best.copy()
        waypoints[0], waypoints[-1] = sc.start, sc.destination
        stats["objective_exact"] = j_best
        if not kept:
            notes.append("no step was accepted: the start is returned")
    reference = start.reference
    if reference is not None and waypoints is not None:
        stats["gain_over_reference"] = gain(j_best, reference)
        if below(j_best, reference):
            # the filter keeps every accepted point at or above the start: only a start
            # below its own reference (rounding beyond REFERENCE_RTOL) gets here
            status = Status.BELOW_REFERENCE
            notes.insert(0, below_message("the SCA answer", j_best, reference))
    return dict(status=status, waypoints=waypoints, raw_status=raw, iterations=run.iterations,
                message="; ".join(notes), stats=stats)  # fmt: skip


def _stats(run: _Runner, start: Start, stages: list[str], opts: SCAOptions) -> dict[str, Any]:
    """The run's ``stats``: the start, the options, the stages, every subproblem (and with
    side constraints, the restoration's and the rows')."""
    side: dict[str, Any] = {}
    if run.side is not None:
        side = {
            "side_rows": run.side.describe(),
            "start_broken": run.start_broken,
            "restoration": run.restoration,
            "n_rejected_constraint": sum(h["rejected_by"] == "constraint" for h in run.history),
        }
    return {
        **side,
        **start_record(start.name, start.stats),
        "model": opts.model,
        "acceptance": opts.acceptance,
        "solver": opts.spec.name,
        "formulation": opts.formulation,
        "betas": list(opts.schedule),
        "stages": stages,
        "history": run.history,
        "final_iterate": run.final.get("waypoints"),
        "final_surrogate": run.final.get("surrogate"),
        "final_beta": run.final.get("beta"),
        "final_stop": run.final.get("stop"),
        **run_counts(run.history, run.iterations, run.conic_time),
        "start_objective": run.start_j,
    }
