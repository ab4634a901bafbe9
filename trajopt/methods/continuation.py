r"""Beta continuation with "never below the start" safeguards, for any programme.

The schedule and safeguards, written once over a ``stage`` callable: soft to sharp
``beta`` with primal-dual warm starts, a loose tolerance before the last stage, the ``p5``
frozen-rank stage, then, if the best stage ends below the reference, a sharper ``beta``
from the best point, a restart from the start at that ``beta`` and trust regions around
the start. Both :func:`trajopt.methods.nlp.run_ipopt` and
the OCP run it; each passes a ``stage`` that solves its own programme.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from trajopt.methods.steps import below
from trajopt.status import SOLUTION_PRESENT, Status

if TYPE_CHECKING:
    from trajopt.methods.starts import Start

__all__ = [
    "FEASIBILITY_TOL",
    "INTERMEDIATE_TOL",
    "SHARPEN",
    "TRUST_RADII_M",
    "Continuation",
    "StageResult",
    "failed_status",
    "is_below",
    "keep_start",
    "run_continuation",
    "stage_tolerances",
]

#: How much sharper the extra stage is when the best stage ends below the DP.
SHARPEN = 4.0
#: A stage whose speed / square / endpoint violation exceeds this (relative) is not kept.
FEASIBILITY_TOL = 1e-6
#: Convergence tolerance of the continuation stages before the last.
INTERMEDIATE_TOL = 1e-2
#: Trust-region radii [m] of the last local restarts from the DP.
TRUST_RADII_M: tuple[float, ...] = (40.0, 10.0, 2.5)


@dataclass(frozen=True, eq=False)
class StageResult:
    """One solve of the NLP.

    Attributes
    ----------
    beta : float [1/dB]
    status : Status
    raw_status : str
    iterations : int
    time : float [s]
    x, lam_x, lam_g : ndarray or None
        Primal and dual solution (None if the solver produced nothing usable).
    waypoints : (N+1, 2) [m] or None
    surrogate : float
        ``sum_i C~(r_i)`` at the solution.
    exact : float
        Exact discrete objective ``J`` of the waypoints (``-inf`` if none).
    violation : float
        Largest relative violation of the speed, square, endpoint (and kinematic) limits.
    constraints_ok : bool or None
        Whether the waypoints keep every side constraint as flown (their exact verdicts;
        None: the problem has none). A stage that breaks one is not usable.
    """

    beta: float
    status: Status
    raw_status: str
    iterations: int
    time: float
    x: NDArray[np.float64] | None
    lam_x: NDArray[np.float64] | None
    lam_g: NDArray[np.float64] | None
    waypoints: NDArray[np.float64] | None
    surrogate: float
    exact: float
    violation: float
    start: str = ""
    stats: dict[str, Any] = field(default_factory=dict)
    constraints_ok: bool | None = None

    @classmethod
    def empty(
        cls, beta: float, status: Status, raw: str, iterations: int, time_s: float, start: str
    ) -> StageResult:
        """A stage that produced no usable point (no solution, objective ``-inf``)."""
        return cls(
            beta, status, raw, iterations, time_s, None, None, None, None,
            math.nan, -math.inf, math.inf, start,
        )  # fmt: skip

    @property
    def usable(self) -> bool:
        """A solution is present, finite and feasible (within :data:`FEASIBILITY_TOL`)."""
        return (
            self.waypoints is not None
            and self.status in SOLUTION_PRESENT
            and math.isfinite(self.exact)
            and self.violation <= FEASIBILITY_TOL
            and self.constraints_ok is not False
        )

    def summary(self) -> dict[str, Any]:
        """JSON-ready record of the stage (with its side constraints' verdict and its near-UE
        window's record, if any)."""
        out = {
            "start": self.start,
            "beta": self.beta,
            "status": str(self.status),
            "raw_status": self.raw_status,
            "iterations": self.iterations,
            "time_s": self.time,
            "surrogate": self.surrogate,
            "exact": self.exact,
            "violation": self.violation,
            # the smoothed objective at each of the backend's iterations (IPOPT's log)
            "surrogate_per_iteration": self.stats.get("surrogate_per_iteration"),
        }
        if self.constraints_ok is not None:
            out["constraints_ok"] = self.constraints_ok
            out["constraints_broken"] = self.stats.get("constraints_broken", [])
        if "window" in self.stats:  # solved on a near-UE window: how it answered
            out["window"] = self.stats["window"]
        return out


#: ``stage(x0, lam_x0, lam_g0, *, mode, beta, tol, start, ranked, center, radius)``.
Stage = Callable[..., StageResult]


@dataclass
class Continuation:
    """What the continuation did: every stage, the best usable one, and whether it is below.

    Attributes
    ----------
    stages : list of StageResult
    best : StageResult or None
        The usable stage of highest ``exact``.
    below : bool
        ``best`` ends below the reference (or nothing usable came out of a referenced run).
    """

    stages: list[StageResult] = field(default_factory=list)
    best: StageResult | None = None
    below: bool = False


def _best(stages: Sequence[StageResult]) -> StageResult | None:
    usable = [s for s in stages if s.usable]
    return max(usable, key=lambda s: s.exact) if usable else None


def is_below(best: StageResult | None, reference: float | None) -> bool:
    """Whether ``best`` (exact) is below ``reference`` beyond rounding."""
    return best is not None and below(best.exact, reference)


def keep_start(
    start: Start, best: StageResult | None, what: str
) -> tuple[Status, str, NDArray[np.float64] | None, str] | None:
    """``(status, raw, waypoints, message)`` of the start itself when ``best`` ends below it
    (or nothing usable came out) and it keeps the limits: never below the start. None when
    ``best`` stands."""
    if start.reference is None or not (best is None or is_below(best, start.reference)):
        return None
    got = "no usable stage" if best is None else f"the best stage (J = {best.exact:.10g})"
    message = (
        f"{what}: {got} ended below the start {start.name!r} (J = {start.reference:.10g}); "
        "the start is returned"
    )
    return Status.FEASIBLE, "kept-start", start.waypoints, message


def stage_tolerances(
    schedule: Sequence[float], tol: float, loose: float
) -> list[tuple[int, float, float]]:
    """``(j, beta, tolerance)`` of every stage of ``schedule``: ``tol`` at the last, and
    ``max(tol, loose)`` before it (those stages only lead into a basin)."""
    last = len(schedule) - 1
    return [(j, beta, tol if j == last else max(tol, loose)) for j, beta in enumerate(schedule)]


def failed_status(last: StageResult) -> Status:
    """The status of a run none of whose stages is usable, from its ``last`` one: a stage
    stopped at its iteration cap stays :attr:`Status.USER_LIMIT`; one that "converged" to a
    point that is not feasible is a :attr:`Status.NUMERICAL_ERROR`."""
    if last.status in SOLUTION_PRESENT and last.status is not Status.USER_LIMIT:
        return Status.NUMERICAL_ERROR
    return last.status


def run_continuation(
    stage: Stage,
    x_start: Any,
    schedule: Sequence[float],
    *,
    tol: float,
    first_mode: str,
    start_name: str,
    reference: float | None,
    ranked: bool,
    start_center: Any = None,
    start_duals: tuple[Any, Any] = (None, None),
) -> Continuation:
    """Run the schedule, the ``p5`` rank stage and the safeguards; see the module docstring.

    Parameters
    ----------
    stage
        Solves one stage and returns its :class:`StageResult` (whose
        ``exact`` is the metric the reference is on); ``ranked=True`` asks for the
        frozen-rank model at ``center`` (the point's own ranks), ``center`` / ``radius``
        [m] for a trust region (``center=None`` with ``ranked``: ranks at the best point).
    x_start
        The start (primal only).
    schedule
        ``beta`` values, soft to sharp.
    reference
        The exact value the result must not end below (None: no safeguard).
    ranked
        Whether the objective has a frozen-rank stage (``p5``).
    start_center
        What ``stage`` takes as ``center`` for a trust region around the start.
    start_duals
        ``(lam_x, lam_g)`` the first stage starts from (default none: the primal start
        only); the restarts from the start take none.
    """
    out = Continuation()

    def run(x0: Any, lx: Any, lg: Any, **kw: Any) -> StageResult:
        st = stage(x0, lx, lg, **kw)
        out.stages.append(st)
        return st

    x, (lam_x, lam_g) = x_start, start_duals
    for j, beta, stage_tol in stage_tolerances(schedule, tol, INTERMEDIATE_TOL):
        st = run(
            x, lam_x, lam_g, mode=first_mode if j == 0 else "warm", beta=beta, tol=stage_tol,
            start=start_name,
        )  # fmt: skip
        # a stage that breaks a side constraint as flown leads nowhere: the next one starts
        # where the last that kept them ended
        if st.x is not None and st.constraints_ok is not False:
            x, lam_x, lam_g = st.x, st.lam_x, st.lam_g
    best = _best(out.stages)
    if ranked and best is not None:
        run(
            best.x, best.lam_x, best.lam_g, mode="warm", beta=schedule[-1], tol=tol,
            start="rank", ranked=True, center=best, radius=TRUST_RADII_M[0],
        )  # fmt: skip
        best = _best(out.stages)
    if reference is not None and (best is None or is_below(best, reference)):
        sharp = schedule[-1] * SHARPEN
        tries: list[tuple[Any, Any, Any, dict[str, Any]]] = []
        if best is not None:
            tries.append((best.x, best.lam_x, best.lam_g, {"start": "sharpen", "center": best}))
        tries.append((x_start, None, None, {"start": f"{start_name}-restart"}))
        for radius in TRUST_RADII_M:
            tries.append(
                (x_start, None, None,
                 {"start": f"trust-{radius:g}m", "center": start_center, "radius": radius})
            )  # fmt: skip
        for x0, lx, lg, kw in tries:
            run(x0, lx, lg, mode="warm", beta=sharp, tol=tol, ranked=ranked, **kw)
            best = _best(out.stages)
            if best is not None and not is_below(best, reference):
                break
    out.best = best
    out.below = reference is not None and (best is None or is_below(best, reference))
    return out
