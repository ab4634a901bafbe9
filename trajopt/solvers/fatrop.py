"""fatrop (a structure-exploiting interior point for optimal control) through CasADi: it
runs on stage-wise programmes only; its statuses mapped into the shared vocabulary."""

from __future__ import annotations

from typing import Any

from trajopt.solvers.nlpsol import QUIET, NLPSolver
from trajopt.status import Status

__all__ = ["FATROP", "STATUS_MAP"]

#: CasADi's unified return statuses as fatrop reports them. An iteration limit comes back
#: as ``SOLVER_RET_UNKNOWN`` (fatrop's flag 1): the caller tells it by the count.
STATUS_MAP: dict[str | None, Status] = {
    "SOLVER_RET_SUCCESS": Status.OPTIMAL,
    "SOLVER_RET_LIMITED": Status.USER_LIMIT,
    "SOLVER_RET_NAN": Status.NUMERICAL_ERROR,
    "SOLVER_RET_INFEASIBLE": Status.INFEASIBLE,
    "SOLVER_RET_UNKNOWN": Status.SOLVER_ERROR,
}


def _options(mode: str, max_iter: int, tol: float, verbose: bool) -> dict[str, Any]:
    return {
        **QUIET,
        "structure_detection": "auto",
        "fatrop": {"print_level": 10 if verbose else 0, "max_iter": int(max_iter), "tol": tol},
    }


def _status(stats: dict[str, Any]) -> tuple[Status, str]:
    raw = f"{stats.get('unified_return_status')} (fatrop {stats.get('return_status')})"
    if stats.get("success"):
        return Status.OPTIMAL, raw
    return STATUS_MAP.get(stats.get("unified_return_status"), Status.SOLVER_ERROR), raw


FATROP = NLPSolver(
    "fatrop",
    "fatrop",
    _options,
    _status,
    False,
    "fatrop (structure-exploiting interior point) on a stage-wise transcription",
    {},
    ("shooting",),
    lambda programme: {"equality": list(programme.equality)},
)
