"""IPOPT (interior point, MUMPS) through CasADi's ``nlpsol``: its options per start mode
and its return statuses mapped into the shared :class:`~trajopt.status.Status` vocabulary."""

from __future__ import annotations

import math
from typing import Any

from trajopt.errors import lookup
from trajopt.solvers.nlpsol import QUIET, NLPSolver
from trajopt.status import Status, from_raw
from trajopt.util.limits import C_INT_MAX, Range

__all__ = ["IPOPT", "OPTION_RANGES", "STATUS_MAP"]

#: IPOPT's ``return_status`` strings (as CasADi's ``stats()`` reports them).
STATUS_MAP: dict[str, Status] = {
    "Solve_Succeeded": Status.OPTIMAL,
    "Solved_To_Acceptable_Level": Status.OPTIMAL_INACCURATE,
    "Feasible_Point_Found": Status.FEASIBLE,
    "Maximum_Iterations_Exceeded": Status.USER_LIMIT,
    "Maximum_CpuTime_Exceeded": Status.USER_LIMIT,
    "Maximum_WallTime_Exceeded": Status.USER_LIMIT,
    "User_Requested_Stop": Status.USER_LIMIT,
    "Infeasible_Problem_Detected": Status.INFEASIBLE,
    "Diverging_Iterates": Status.UNBOUNDED,
    "Search_Direction_Becomes_Too_Small": Status.NUMERICAL_ERROR,
    "Restoration_Failed": Status.NUMERICAL_ERROR,
    "Error_In_Step_Computation": Status.NUMERICAL_ERROR,
    "Invalid_Number_Detected": Status.NUMERICAL_ERROR,
    "Not_Enough_Degrees_Of_Freedom": Status.SOLVER_ERROR,
    "Invalid_Problem_Definition": Status.SOLVER_ERROR,
    "Invalid_Option": Status.SOLVER_ERROR,
    "Unrecoverable_Exception": Status.SOLVER_ERROR,
    "NonIpopt_Exception_Thrown": Status.SOLVER_ERROR,
    "Insufficient_Memory": Status.SOLVER_ERROR,
    "Internal_Error": Status.SOLVER_ERROR,
}

#: IPOPT options of a warm-started stage (primal-dual start near a solution).
_WARM = {
    "ipopt.warm_start_init_point": "yes",
    "ipopt.mu_init": 1e-4,
    "ipopt.warm_start_bound_push": 1e-6,
    "ipopt.warm_start_bound_frac": 1e-6,
    "ipopt.warm_start_slack_bound_push": 1e-6,
    "ipopt.warm_start_slack_bound_frac": 1e-6,
    "ipopt.warm_start_mult_bound_push": 1e-6,
}
#: IPOPT options per start mode: ``"cold"``, IPOPT's own initialisation of a primal start
#: (least-squares constraint multipliers, default bound pushes); ``"first"``, the warm-start
#: options on a primal-only start; ``"warm"``, a primal-dual warm-started stage.
_MODES: dict[str, dict[str, Any]] = {
    "cold": {},
    "first": {**_WARM, "ipopt.mu_init": 1e-2},
    "warm": _WARM,
}
#: Options of every IPOPT solve. The adaptive barrier update took fewer iterations than the
#: monotone one from the DP on 10 networks (benchmarks/bench_nlp.py); the primal tolerance
#: is kept tight (speed limits hold to 1e-8) while the overall tolerance ``tol`` is loose.
_COMMON = {"ipopt.mu_strategy": "adaptive", "ipopt.constr_viol_tol": 1e-8}


#: The ranges IPOPT's options reference documents (``0 <= max_iter``, a C int;
#: ``0 < tol``; ``0 <= print_level <= 12``), under the names CasADi passes them by.
OPTION_RANGES: dict[str, Range] = {
    "ipopt.max_iter": Range(0, C_INT_MAX, whole=True, note="IPOPT: 0 <= max_iter"),
    "ipopt.tol": Range(0.0, math.inf, lo_open=True, hi_open=True, note="IPOPT: 0 < tol"),
    "ipopt.print_level": Range(0, 12, whole=True, note="IPOPT: 0 <= print_level <= 12"),
}


def _options(mode: str, max_iter: int, tol: float, verbose: bool) -> dict[str, Any]:
    # print_level 5 is IPOPT's iteration table; 0 with sb=yes silences even its banner.
    log = {"ipopt.print_level": 5} if verbose else {"ipopt.print_level": 0, "ipopt.sb": "yes"}
    return {
        **QUIET,
        **log,
        "ipopt.max_iter": int(max_iter),
        "ipopt.tol": tol,
        **_COMMON,
        **lookup(_MODES, mode, "IPOPT start mode"),
    }


def _status(stats: dict[str, Any]) -> tuple[Status, str]:
    raw = stats.get("return_status")
    return from_raw(STATUS_MAP, raw), str(raw)


IPOPT = NLPSolver(
    "ipopt",
    "ipopt",
    _options,
    _status,
    True,
    "interior point (IPOPT, MUMPS)",
    {"grad_f": "grad_f", "hess_lag": "hess_lag", "jac_g": "jac_g"},
    option_ranges=OPTION_RANGES,
)
