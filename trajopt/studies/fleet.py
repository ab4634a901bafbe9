r"""Where the UAVs of the fleet-size study start and end: one rule for every fleet size.

The study ``fleet-size`` (:data:`trajopt.studies.definitions.STUDIES`) flies ``U = 1 .. 5``
UAVs over the same networks. Their missions follow one rule, :func:`perimeter_fleet`:

* the square is ``[lo, hi]^2``, by default the UE square ``[0, 1000]^2``, whose opposite
  corners are the paper's start and destination;
* its perimeter :math:`P = 4 (hi - lo)` is walked counter-clockwise from the corner
  ``(lo, lo)``; with ``h`` the DP grid's spacing it is :math:`n = P / h` grid steps (a whole,
  even number);
* UAV ``u`` starts at arc length :math:`s_u = \lfloor u n / U + 1/2 \rfloor\, h` (evenly
  spread, rounded to the nearest grid step, halves up) and flies to the point at
  :math:`s_u + P / 2`, the point opposite through the square's centre.

So every UAV crosses the square through its centre, ``U = 1`` is the paper's mission, from
``(lo, lo)`` to ``(hi, hi)``, ``U = 2`` are two UAVs crossing head-on along the diagonal and
``U = 4`` the four corners; every start and destination is a node of the DP grid whenever
``lo`` is one; and the longest flight is the diagonal, so ``T_min`` is the paper's for every
``U``. Neighbouring starts are at least ``floor(n / U) h`` apart along the perimeter
(800 m for five UAVs on the paper's grid), far beyond the 50 m separation.
"""

from __future__ import annotations

import math
from typing import Any

from trajopt.errors import TrajoptError

__all__ = ["FLEET_SQUARE", "perimeter_fleet", "perimeter_point"]

#: The square the fleet's missions are spread on [m]: the UE square of Table I, whose
#: opposite corners are the paper's start (0, 0) and destination (1000, 1000).
FLEET_SQUARE: tuple[float, float] = (0.0, 1000.0)


def perimeter_point(steps: int, square: tuple[float, float], spacing: float) -> list[float]:
    """The point ``steps`` grid steps of ``spacing`` [m] counter-clockwise along the square's
    perimeter from its corner ``(lo, lo)``, ``[x, y]`` [m] (``steps`` taken modulo the
    perimeter)."""
    lo, hi = square
    side = hi - lo
    per_side = round(side / spacing)
    edge, along = divmod(steps % (4 * per_side), per_side)
    r = along * spacing
    corners = ((lo + r, lo), (hi, lo + r), (hi - r, hi), (lo, hi - r))
    x, y = corners[edge]
    return [float(x), float(y)]


def perimeter_fleet(
    n_uav: int, square: tuple[float, float] = FLEET_SQUARE, spacing: float = 100.0
) -> list[dict[str, Any]]:
    """The missions of ``n_uav`` UAVs by the module's rule: ``uavs`` entries
    ``{"start": [x, y], "destination": [x, y]}`` [m].

    Parameters
    ----------
    n_uav : int
        ``U >= 1``.
    square : (lo, hi) [m]
        The square ``[lo, hi]^2`` whose edges carry the starts and destinations.
    spacing : float [m]
        The DP grid's spacing ``h``; ``hi - lo`` must be a whole number of it.

    Raises
    ------
    TrajoptError
        For ``U < 1``, a side that is not a whole number of ``spacing``, or more UAVs than
        grid steps on the perimeter.
    """
    lo, hi = (float(v) for v in square)
    if isinstance(n_uav, bool) or not isinstance(n_uav, int) or n_uav < 1:
        raise TrajoptError(f"n_uav must be a whole number >= 1; got {n_uav!r}")
    per_side = (hi - lo) / spacing
    if not (spacing > 0 and hi > lo and abs(per_side - round(per_side)) < 1e-9):
        raise TrajoptError(
            f"the square [{lo:g}, {hi:g}] must be a whole number of grid steps of {spacing:g} m"
        )
    n = 4 * round(per_side)
    if n_uav > n:
        raise TrajoptError(f"{n_uav} UAVs do not fit on {n} grid steps of the perimeter")
    out = []
    for u in range(n_uav):
        k = math.floor(u * n / n_uav + 0.5)
        out.append(
            {
                "start": perimeter_point(k, (lo, hi), spacing),
                "destination": perimeter_point(k + n // 2, (lo, hi), spacing),
            }
        )
    return out
