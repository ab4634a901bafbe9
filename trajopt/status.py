"""One status vocabulary for every backend.

Modelled on cvxpy's ``settings.py``: a small set of statuses and a group of those
that carry a usable solution (:data:`SOLUTION_PRESENT`). Each backend in
:mod:`trajopt.solvers` holds its own ``STATUS_MAP`` from its raw status strings.
"""

from __future__ import annotations

from enum import StrEnum

__all__ = ["SOLUTION_PRESENT", "Status", "from_raw"]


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


def from_raw(table: dict[str, Status], raw: str | None) -> Status:
    """Map a backend's raw status through ``table``; anything unknown is a solver error."""
    if raw is None:
        return Status.SOLVER_ERROR
    return table.get(raw, Status.SOLVER_ERROR)
