"""One NLP solve on a stage with a near-UE window, picked at the solve's start and checked
at its answer (:class:`~trajopt.formulations.near_window.WindowedStage`).

The window's error bound holds within each point's margin of the position it was picked
at; a solve whose answer leaves the margin is picked again at that answer and solved again
from there, warm, until its answer stays within (at most :data:`WINDOW_REPICKS` times; then
once more on the full stage), so that the bound holds at the answer returned.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.formulations.near_window import WindowedStage
from trajopt.solvers.nlpsol import NLPOutcome

__all__ = ["WINDOW_REPICKS", "window_record", "windowed_solve"]

#: Re-picks of one solve's window before it is solved on the full stage.
WINDOW_REPICKS = 3

#: ``(x0, lam_x0, lam_g0, mode) -> NLPOutcome``: one solve of the programme.
Solve = Callable[[Any, Any, Any, str], NLPOutcome]


def windowed_solve(
    stage: WindowedStage | None,
    positions_km: Callable[[Any], NDArray[np.float64]],
    solve: Solve,
    x0: Any,
    lx: Any,
    lg: Any,
    mode: str,
    beta: float,
) -> NLPOutcome:
    """``solve`` with ``stage``'s window picked at ``positions_km(x0)`` ((2, n) km) for
    ``beta``, re-picked at an answer that left its margin; the stage is full again after
    (no stage: ``solve`` itself).

    The outcome's iterations and time are those of every solve (the picks' time
    included); its ``stats["window"]``
    says how many picks, their least cut of the pairs, and whether the last solve was
    windowed (False: the window did not pay, or the answer kept leaving its margin).
    """
    if stage is None:
        return solve(x0, lx, lg, mode)
    iterations, seconds, picks, cuts = 0, 0.0, 0, []
    out: NLPOutcome | None = None
    windowed = False
    # the window is the cached programme's: one solve at a time, from its pick to release
    with stage.lock:
        try:
            for _ in range(WINDOW_REPICKS + 1):
                t0 = time.perf_counter()
                taken = stage.pick(positions_km(x0), beta)
                seconds += time.perf_counter() - t0  # the pick is part of the solve's cost
                if not taken:
                    break
                picks += 1
                cuts.append(stage.window.cut if stage.window is not None else 1.0)
                out = solve(x0, lx, lg, mode)
                iterations, seconds = iterations + out.iterations, seconds + out.time
                if out.x is None or stage.within(positions_km(out.x)):
                    windowed = True
                    break
                x0, lx, lg, mode = out.x, out.lam_x, out.lam_g, "warm"  # again, from its answer
            stage.release()
            if not windowed:  # never picked, or every answer left its margin: the full stage
                out = solve(x0, lx, lg, mode)
                iterations, seconds = iterations + out.iterations, seconds + out.time
        finally:
            stage.release()
    assert out is not None
    record = {"picks": picks, "cut": min(cuts) if cuts else 1.0, "windowed": windowed}
    return replace(out, iterations=iterations, time=seconds,
                   stats={**out.stats, "window": record})  # fmt: skip


def window_record(out: NLPOutcome) -> dict[str, Any]:
    """``{"window": ...}`` of an outcome :func:`windowed_solve` answered on a window (its
    picks, their least cut, whether the last solve was windowed), else nothing: what a
    stage's record keeps of it."""
    return {"window": out.stats["window"]} if "window" in out.stats else {}
