r"""The SCvx trust-region rules shared by the ``sca`` method's formulations.

A step with predicted improvement ``pred = m(d) - m(0)`` of the model and actual
improvement ``actual`` of the merit function has the ratio ``rho = actual / pred``; it is
accepted if ``rho > eta0``, and the radius is halved if ``rho < eta1`` and doubled (up to a
cap) if ``rho > eta2`` (Mao, Szmuk and Acikmese's SCvx).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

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
    "run_counts",
    "run_status",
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


def next_radius(rho: float, radius: float, max_radius: float) -> float:
    """The trust radius after a step of ratio ``rho`` (same unit as ``radius``)."""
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
    were accepted, the conic solver's time and its time per subproblem."""
    n = iterations
    return {
        "n_subproblems": n,
        "n_accepted": sum(1 for h in history if h["accepted"]),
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
