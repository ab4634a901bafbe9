r"""The SCvx trust-region rules shared by the ``sca`` method's formulations.

A step with predicted improvement ``pred = m(d) - m(0)`` of the model and actual
improvement ``actual`` of the merit function has the ratio ``rho = actual / pred``; it is
accepted if ``rho > eta0``, and the radius is halved if ``rho < eta1`` and doubled (up to a
cap) if ``rho > eta2`` (Mao, Szmuk and Acikmese's SCvx).
"""

from __future__ import annotations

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
