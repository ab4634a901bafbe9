"""What runs a formulation: the Bellman recursion, and later IPOPT and HiGHS backends."""

from trajopt.solvers.dp import DPSolution, bellman

__all__ = ["DPSolution", "bellman"]
