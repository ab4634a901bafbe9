"""One status vocabulary for every backend, and maps from each backend's raw status.

Modelled on cvxpy's ``settings.py``: a small set of statuses, a group of those
that carry a usable solution (:data:`SOLUTION_PRESENT`), and one dict per
backend from its raw status string to a :class:`Status`.
"""

from __future__ import annotations

from enum import StrEnum

__all__ = ["CVXPY_STATUS", "IPOPT_STATUS", "SOLUTION_PRESENT", "Status", "from_raw"]


class Status(StrEnum):
    """Outcome of a solve, shared by every method."""

    OPTIMAL = "optimal"
    """Solved to the backend's tolerances (for the DP: the exact optimum)."""
    OPTIMAL_INACCURATE = "optimal_inaccurate"
    """Solved to relaxed tolerances (IPOPT's acceptable level)."""
    FEASIBLE = "feasible"
    """A feasible point with no optimality certificate."""
    BELOW_REFERENCE = "below_reference"
    """A feasible point whose exact objective is below the reference it started from."""
    USER_LIMIT = "user_limit"
    """Stopped by an iteration or time limit; the last iterate is returned."""
    INFEASIBLE = "infeasible"
    UNBOUNDED = "unbounded"
    NUMERICAL_ERROR = "numerical_error"
    SOLVER_ERROR = "solver_error"
    """The backend failed or raised; the message says why."""

    def __str__(self) -> str:
        return self.value


#: Statuses whose result carries waypoints worth using.
SOLUTION_PRESENT: frozenset[Status] = frozenset(
    {
        Status.OPTIMAL,
        Status.OPTIMAL_INACCURATE,
        Status.FEASIBLE,
        Status.BELOW_REFERENCE,
        Status.USER_LIMIT,
    }
)

#: IPOPT's ``return_status`` strings (as CasADi's ``stats()`` reports them).
IPOPT_STATUS: dict[str, Status] = {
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

#: CVXPY's ``problem.status`` strings.
CVXPY_STATUS: dict[str, Status] = {
    "optimal": Status.OPTIMAL,
    "optimal_inaccurate": Status.OPTIMAL_INACCURATE,
    "user_limit": Status.USER_LIMIT,
    "infeasible": Status.INFEASIBLE,
    "infeasible_inaccurate": Status.INFEASIBLE,
    "unbounded": Status.UNBOUNDED,
    "unbounded_inaccurate": Status.UNBOUNDED,
    "infeasible_or_unbounded": Status.INFEASIBLE,
    "solver_error": Status.SOLVER_ERROR,
}


def from_raw(table: dict[str, Status], raw: str | None) -> Status:
    """Map a backend's raw status through ``table``; anything unknown is a solver error."""
    if raw is None:
        return Status.SOLVER_ERROR
    return table.get(raw, Status.SOLVER_ERROR)
