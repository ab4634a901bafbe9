r"""Certified gaps: each row of a comparison against the upper bound on the optimum
(:func:`trajopt.upper_bound`, docs/bound.md).

The bound ``UB`` holds for every trajectory that keeps the speed limit, stays in the flight
square, flies from the start to the destination in ``T`` and keeps the problem's side
constraints; for a row whose flight does (its ``within_speed``, ``within_square``,
``within_endpoints`` and ``constraints_ok``), its *certified gap*

.. math::
    \mathrm{certified\_gap} = \frac{UB - J}{|J|} \ge 0

says how far it is at most from the best any trajectory can do, on the metric of ``J``
(``objective``: the discrete bound; ``objective_continuous``: the continuous one). A row
whose flight breaks one of those has none (None): the bound does not cover it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from trajopt.errors import TrajoptError
from trajopt.methods.bound import upper_bound
from trajopt.problem.problem import Problem

__all__ = ["BOUND_METRICS", "bound_metrics", "certified_gap", "certify", "describe"]

#: The metrics a comparison can be certified on: the record field each bounds, and the column
#: its certified gap is written to.
BOUND_METRICS: dict[str, tuple[str, str]] = {
    "discrete": ("objective", "certified_gap"),
    "continuous": ("objective_continuous", "certified_gap_continuous"),
}

#: What a row's flight must keep for the bound to cover it (the record's flags).
_COVERED = ("within_speed", "within_square", "within_endpoints", "constraints_ok")


def bound_metrics(bound: bool | str | Sequence[str]) -> tuple[str, ...]:
    """The metrics asked for: none (False, None, an empty sequence), the discrete one (True),
    or those named (a name, a comma-separated list, a sequence), each a key of
    :data:`BOUND_METRICS`."""
    if bound is False or bound is None or (not isinstance(bound, str | bool) and not bound):
        return ()
    if bound is True:
        return ("discrete",)
    names = bound.split(",") if isinstance(bound, str) else list(bound)
    names = [str(n).strip() for n in names]
    bad = [n for n in names if n not in BOUND_METRICS]
    if bad or not names:
        raise TrajoptError(
            f"bound must be True, False or metrics among {', '.join(BOUND_METRICS)}; got {bound!r}"
        )
    return tuple(dict.fromkeys(names))


def certified_gap(ub: float, j: float | None) -> float | None:
    """``(ub - j) / |j|``; None without a value, ``inf`` for ``j = 0`` below ``ub``."""
    if j is None:
        return None
    if j == 0.0:
        return float("inf") if ub > 0.0 else 0.0
    return (ub - j) / abs(j)


def certify(problem: Problem, records: list[dict[str, Any]], metrics: Sequence[str],
            settings: dict[str, Any] | None = None) -> dict[str, dict[str, Any]]:  # fmt: skip
    """Bound ``problem`` on each of ``metrics`` and write every covered record's certified gap.

    Returns
    -------
    dict
        Per metric, :meth:`~trajopt.methods.bound.UpperBound.to_dict` of its bound, or
        ``{"refused": why}`` when the bound does not cover the problem (an objective or a
        link law it has no certificate for); the records' gaps are then None.
    """
    out: dict[str, dict[str, Any]] = {}
    for metric in metrics:
        field, column = BOUND_METRICS[metric]
        try:
            ub = upper_bound(problem, metric=metric, **(settings or {}))
        except TrajoptError as exc:
            out[metric] = {"refused": str(exc)}
            continue
        out[metric] = ub.to_dict()
        for rec in records:
            covered = all(rec.get(k) for k in _COVERED)
            rec[column] = certified_gap(ub.value, rec.get(field)) if covered else None
    return out


def describe(bounds: dict[str, dict[str, Any]] | None) -> list[str]:
    """One line per bound for the comparison's table."""
    lines = []
    for metric, b in (bounds or {}).items():
        field, column = BOUND_METRICS[metric]
        if "refused" in b:
            lines.append(f"upper bound ({metric}): not computed: {b['refused']}")
            continue
        relaxed = [label for label, use in b.get("constraints", ()) if use == "relaxed"]
        note = f"; relaxed: {', '.join(relaxed)}" if relaxed else ""
        lines.append(
            f"upper bound ({metric}, on {field}): UB = {b['value']:.6g} (cells {b['cell']:g} m, "
            f"{b['seconds']:.1f} s{note}); {column} = (UB - J) / |J| for the rows within "
            "the speed limit, the square, the endpoints and the constraints"
        )
    return lines
