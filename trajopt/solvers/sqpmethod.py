"""CasADi's ``sqpmethod`` (exact Hessian regularised to convexity, ``qrqp`` QPs): its options
and its return statuses mapped into the shared :class:`~trajopt.status.Status` vocabulary."""

from __future__ import annotations

from typing import Any

from trajopt.solvers.nlpsol import QUIET, NLPSolver
from trajopt.status import Status, from_raw

__all__ = ["SQPMETHOD", "STATUS_MAP"]

#: ``sqpmethod``'s ``return_status`` strings.
STATUS_MAP: dict[str, Status] = {
    "Solve_Succeeded": Status.OPTIMAL,
    "Maximum_Iterations_Exceeded": Status.USER_LIMIT,
    "Search_Direction_Becomes_Too_Small": Status.NUMERICAL_ERROR,
    "Infeasible_Problem_Detected": Status.INFEASIBLE,
}


def _options(mode: str, max_iter: int, tol: float, verbose: bool) -> dict[str, Any]:
    return {
        **QUIET,
        "max_iter": int(max_iter),
        "print_header": verbose,
        "print_iteration": verbose,
        "print_status": verbose,
        "tol_du": tol,
        "convexify_strategy": "regularize",
        "qpsol": "qrqp",
        "qpsol_options": {"print_iter": False, "print_header": False, "error_on_fail": False},
        "error_on_fail": False,
    }


def _status(stats: dict[str, Any]) -> tuple[Status, str]:
    raw = stats.get("return_status")
    status = from_raw(STATUS_MAP, raw)
    if status is Status.SOLVER_ERROR and stats.get("success"):
        status = Status.OPTIMAL
    return status, str(raw)


SQPMETHOD = NLPSolver(
    "sqpmethod",
    "sqpmethod",
    _options,
    _status,
    True,
    "CasADi SQP, exact Hessian regularised to convexity, qrqp QPs",
    {"hess_lag": "hess_lag_full"},
)
