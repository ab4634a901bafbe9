r"""The SCvx trust-region rules shared by the ``sca`` method's formulations.

A step with predicted improvement ``pred = m(d) - m(0)`` of the model and actual
improvement ``actual`` of the merit function has the ratio ``rho = actual / pred``; it is
accepted if ``rho > eta0``, and the radius is halved if ``rho < eta1`` and doubled (up to a
cap) if ``rho > eta2`` (Mao, Szmuk and Acikmese's SCvx).

On top of the ratio test sits a filter on the exact objective: a step is accepted only if
the candidate's exact objective is also not below the incumbent's (the last accepted point,
or the start), and a step it turns down is rejected like a bad-ratio step (radius halved).
The ratio test makes the smoothed merit a descent function of the method; the filter makes
the exact objective of the accepted iterates monotone, which the smoothed one alone is not
(it moves where the exact one jumps, at an association flip). The run's answer is then its
last accepted point, and never below its start.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.status import Status

__all__ = [
    "CONIC_TOL",
    "ETA",
    "GROW",
    "INTERMEDIATE_TOL",
    "PRED_FLOOR",
    "RADIUS_TOL_M",
    "SHRINK",
    "converged",
    "next_radius",
    "not_below",
    "repair_step",
    "run_counts",
    "run_status",
    "step_verdict",
]

#: SCvx ratio thresholds ``(eta0, eta1, eta2)``: accept, keep, grow.
ETA: tuple[float, float, float] = (0.0, 0.25, 0.7)
#: Radius factors on a poor (``rho < eta1``) and a very good (``rho > eta2``) step.
SHRINK, GROW = 0.5, 2.0
#: A stage has converged when the trust radius falls below this [m].
RADIUS_TOL_M = 1e-3
#: Relative tolerance of the continuation stages before the last (they only lead into a
#: basin).
INTERMEDIATE_TOL = 1e-4
#: Conic solver tolerance: well below any step the trust region allows.
CONIC_TOL = 1e-9
#: A step predicted to gain less than this (merit per UE) is no step.
PRED_FLOOR = 1e-15


def not_below(exact: float | None, incumbent: float | None) -> bool:
    """Whether a candidate's exact objective ``exact`` is not below ``incumbent``'s.

    None is a point with no exact objective (outside the limits, for the OCP), below every
    number: an incumbent without one is beaten by any candidate, a candidate without one
    beats none that has one.
    """
    if incumbent is None:
        return True
    return exact is not None and exact >= incumbent


def step_verdict(
    pred: float, rho: float, exact: float | None, incumbent: float | None
) -> str | None:
    """None if a step is accepted, else why not: ``"ratio"`` (``rho <= eta0``, or a step
    predicted to gain nothing) or ``"exact"`` (its exact objective, ``exact``, is below the
    ``incumbent``'s; only asked once the ratio test passed)."""
    if not (pred > PRED_FLOOR and rho > ETA[0]):
        return "ratio"
    if not not_below(exact, incumbent):
        return "exact"
    return None


def next_radius(
    rho: float, radius: float, max_radius: float, rejected_by: str | None = None,
    step: float = float("inf"),
) -> float:  # fmt: skip
    """The trust radius after a step of ratio ``rho`` (same unit as ``radius``).

    A step the exact filter rejected shrinks it whatever its ratio, from the step's own
    length ``step`` (infinity norm) if that is shorter: the model is good on the smoothed
    objective, so the radius did not bind, and halving a radius the step stays well
    inside would only solve the same subproblem again.
    """
    if rejected_by == "exact":
        return min(radius, step) * SHRINK
    if rho < ETA[1]:
        return radius * SHRINK
    if rho > ETA[2]:
        return min(radius * GROW, max_radius)
    return radius


def converged(pred: float, value: float, tol: float, radius_m: float) -> bool:
    """Whether a stage stops: predicted improvement below ``tol (1 + |value|)`` or the
    radius [m] below :data:`RADIUS_TOL_M`."""
    return pred <= tol * (1.0 + abs(value)) or radius_m < RADIUS_TOL_M


def run_counts(
    history: Sequence[dict[str, Any]], iterations: int, conic_time: float
) -> dict[str, Any]:
    """The stats every SCA run reports of its subproblems: their number, how many steps
    were accepted and how many the exact filter rejected, the conic solver's time and its
    time per subproblem."""
    n = iterations
    return {
        "n_subproblems": n,
        "n_accepted": sum(1 for h in history if h["accepted"]),
        "n_rejected_exact": sum(1 for h in history if h["rejected_by"] == "exact"),
        "subproblem_time_s": conic_time,
        "time_per_subproblem_s": conic_time / n if n else None,
    }


def run_status(
    failure: tuple[Status, str] | None,
    kept: bool,
    iterations: int,
    max_iter: int,
    done: bool,
    what: str = "iterate",
) -> tuple[Status, str, list[str]]:
    """``(status, raw status, notes)`` of an SCA run: the conic solver's failure (a best
    ``what`` ``kept`` so far makes it :attr:`Status.FEASIBLE`), the iteration cap reached
    before converging, or converged."""
    if failure:
        status, raw = failure
        notes = [f"the conic solver failed on subproblem {iterations}: {raw}"]
        if kept:
            status = Status.FEASIBLE
            notes.append(f"the best {what} so far is returned")
        return status, raw, notes
    if iterations >= max_iter and not done:
        note = f"stopped at the iteration cap max_iter={max_iter} before converging"
        return Status.USER_LIMIT, "max_iter", [note]
    return Status.OPTIMAL, "converged", []


def repair_step(center: NDArray, step: NDArray, max_step: float) -> float:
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
