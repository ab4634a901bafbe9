"""How problem (3) is transcribed: the grid (DP, MIP), and later the NLP."""

from trajopt.formulations.grid import ACTIONS, Grid, GridProblem

__all__ = ["ACTIONS", "Grid", "GridProblem"]
