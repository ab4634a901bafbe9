r"""Beta continuation with "never below the start" safeguards, for any programme.

The schedule and safeguards of :func:`trajopt.methods.nlp.run_ipopt`, written once over a
``stage`` callable so that another transcription (the OCP of :mod:`trajopt.methods.ocp`)
can use them: soft to sharp ``beta`` with primal-dual warm starts, a loose tolerance
before the last stage, the ``p5`` frozen-rank stage, then, if the best stage ends below
the reference, a sharper ``beta`` from the best point, a restart from the start at that
``beta`` and trust regions around the start. The constants are those of
:mod:`trajopt.methods.nlp`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from trajopt.methods.nlp import (
    INTERMEDIATE_TOL,
    REFERENCE_RTOL,
    SHARPEN,
    TRUST_RADII_M,
    StageResult,
)

__all__ = ["Continuation", "run_continuation"]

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
    return (
        reference is not None
        and best is not None
        and best.exact < reference - REFERENCE_RTOL * abs(reference)
    )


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
) -> Continuation:
    """Run the schedule, the ``p5`` rank stage and the safeguards; see the module docstring.

    Parameters
    ----------
    stage
        Solves one stage and returns its :class:`~trajopt.methods.nlp.StageResult` (whose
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
    """
    out = Continuation()

    def run(x0: Any, lx: Any, lg: Any, **kw: Any) -> StageResult:
        st = stage(x0, lx, lg, **kw)
        out.stages.append(st)
        return st

    x, lam_x, lam_g = x_start, None, None
    for j, beta in enumerate(schedule):
        last = j == len(schedule) - 1
        st = run(
            x, lam_x, lam_g, mode=first_mode if j == 0 else "warm", beta=beta,
            tol=tol if last else max(tol, INTERMEDIATE_TOL), start=start_name,
        )  # fmt: skip
        if st.x is not None:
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
            if not is_below(best, reference):
                break
    out.best = best
    out.below = reference is not None and (best is None or is_below(best, reference))
    return out
