"""The ``"mip"`` method: the arc formulation of the grid (:mod:`trajopt.formulations.mip`)
solved by a CVXPY MIP backend, started from the DP (its path as a MIP start, its value
function as node potentials) after the LP relaxation, when asked."""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import TrajoptError, lookup
from trajopt.formulations.grid import GridProblem
from trajopt.formulations.mip import (
    LONGTERM_MILP,
    MIPSpec,
    SideConstraints,
    formulation_for,
)
from trajopt.objectives import LONGTERM_OBJECTIVES, OBJECTIVES
from trajopt.problem import Problem
from trajopt.result import Solution
from trajopt.solvers.cvxpy_backend import BackendResult, get_mip_solver, solve_cvxpy
from trajopt.solvers.dp import bellman
from trajopt.status import SOLUTION_PRESENT, Status

__all__ = ["run_mip"]

#: A relaxation whose variables are all within this of 0 or 1 is called integral.
_INTEGRAL_TOL = 1e-6


def _stats_of(prefix: str, res: BackendResult) -> dict[str, Any]:
    return {
        f"{prefix}_status": str(res.status),
        f"{prefix}_raw_status": res.raw_status,
        f"{prefix}_value": res.value,
        f"{prefix}_time_s": res.solve_time,
    }


def run_mip(
    problem: Problem,
    *,
    solver: str = "HIGHS",
    warm_start: str | None = "dp",
    time_limit: float | None = None,
    min_rate: Mapping[int, float] | None = None,
    no_fly: Sequence[ArrayLike] | None = None,
    max_path_length: float | None = None,
    max_hover_steps: int | None = None,
    longterm: str | None = None,
    n_tangents: int = 24,
    relaxation: bool = True,
    mip_rel_gap: float = 1e-9,
    spacing: float | None = None,
) -> Solution:
    """Mixed-integer programme on the DP's grid (CVXPY), with optional side constraints.

    Without side constraints and with a per-step objective it returns the DP's
    optimum (the same value; on ties possibly another path).

    Parameters
    ----------
    solver
        A key of :data:`trajopt.solvers.cvxpy_backend.MIP_SOLVERS` (``"HIGHS"``).
    warm_start : {"dp", None}
        ``"dp"`` (default): pass the DP's path as a MIP start when it satisfies the side constraints
        and the solver takes one (HiGHS does; see ``stats["warm_start"]``), and, for
        a per-step objective, the DP's value function as node potentials (the arc
        rewards become reduced costs; an exact reformulation, see
        :meth:`ArcMIP.set_data`; ``stats["dp_potentials"]``).
    time_limit : float [s], optional
        Wall-time limit of each solver call (the LP relaxation, then the MIP); at
        the limit the MIP's incumbent is returned with ``Status.USER_LIMIT``.
    min_rate : {ue_index: bps_per_hz}, optional
        Minimum time-averaged rate ``c_k = (1/N) sum_{i<N} R_k(r_i)`` of chosen UEs.
    no_fly : list of [x, y] [m], optional
        Grid nodes no waypoint ``r_0 .. r_N`` may occupy.
    max_path_length : float [m], optional
        Budget on the length flown, ``sum_i |r_{i+1} - r_i|``.
    max_hover_steps : int, optional
        Budget on the number of steps with ``r_{i+1} = r_i``.
    longterm : str, optional
        Maximise a long-term objective of the per-UE capacities instead of the
        per-step one (a key of :data:`LONGTERM_MILP`: ``"pf_longterm"``, i.e.
        ``sum_k log10 c_k``) through ``n_tangents`` tangents. The result's
        ``objective`` stays the per-step ``J`` of ``problem.objective``; the exact
        long-term value is ``evaluation.longterm[longterm]`` and ``stats`` holds the
        approximation gap and the DP comparison.
    n_tangents : int
        Tangents of ``log10`` per UE (``longterm`` only), >= 2.
    relaxation
        Also solve the LP relaxation and report its value and integrality.
    mip_rel_gap
        Relative gap at which branch and bound stops (tight by default, so that
        the MIP matches the DP to 1e-7).
    spacing : float [m], optional
        Grid spacing, as for the DP (default ``scenario.grid_spacing``).

    Returns
    -------
    Solution
        ``status`` is CVXPY's ``problem.status`` mapped through
        :data:`trajopt.solvers.cvxpy_backend.STATUS_MAP` (``INFEASIBLE`` also when pruning leaves
        no path). ``stats`` holds: ``n_arcs`` / ``n_arcs_unpruned`` / ``n_rows`` (size),
        ``formulation_cached``, ``warm_start`` (what was done with the DP's path, in
        words) and ``mip_start_passed``; ``mip_value``, ``mip_gap``, ``mip_dual_bound``,
        ``mip_node_count``, ``mip_time_s``; ``lp_relaxation_value`` / ``_status`` /
        ``_time_s`` / ``_integral`` / ``_max_fractionality``; ``path_length_m``,
        ``hover_steps``, ``min_rate_achieved``; with ``longterm``: ``longterm_exact``
        (the returned path, evaluated exactly), ``longterm_milp_value`` and
        ``longterm_upper_bound`` (the MILP's value and dual bound: upper bounds on the
        true optimum), ``longterm_approx_gap`` (MILP value minus exact value),
        ``longterm_certified_gap`` (upper bound minus exact value: the true optimum is
        at most this far above the path returned), ``dp_longterm_exact`` (the per-step
        DP's path on the long-term objective) and ``longterm_gain_over_dp``.
    """
    t_start = time.perf_counter()
    backend = get_mip_solver(solver)
    if warm_start not in ("dp", None):
        raise TrajoptError(f"warm_start must be 'dp' or None; got {warm_start!r}")
    use_dp = warm_start == "dp"
    if not isinstance(relaxation, bool):
        raise TrajoptError(f"relaxation must be True or False; got {relaxation!r}")
    if time_limit is not None and not (
        isinstance(time_limit, int | float)
        and not isinstance(time_limit, bool)
        and math.isfinite(time_limit)
        and time_limit > 0
    ):
        raise TrajoptError(f"time_limit must be a positive number of seconds; got {time_limit!r}")
    if not (isinstance(mip_rel_gap, int | float) and 0 <= mip_rel_gap < 1):
        raise TrajoptError(f"mip_rel_gap must be a number in [0, 1); got {mip_rel_gap!r}")
    lt = None if longterm is None else lookup(LONGTERM_MILP, longterm, "longterm objective")
    if lt is not None and (
        isinstance(n_tangents, bool) or not isinstance(n_tangents, int) or n_tangents < 2
    ):
        raise TrajoptError(f"n_tangents must be a whole number >= 2; got {n_tangents!r}")

    sc, n = problem.scenario, problem.n_steps
    channel, objective = problem.channel, problem.objective_fn
    cache: dict[str, NDArray[np.float64]] = {}

    def rewards_of(nodes: NDArray[np.float64]) -> NDArray[np.float64]:
        cache["rates"] = channel.rates(nodes)
        return objective(cache["rates"])

    gp = GridProblem.build(sc, n, rewards_of, spacing=spacing)
    rates = cache["rates"]  # (G, K)
    grid = gp.grid
    side = SideConstraints.parse(
        grid,
        sc.n_ue,
        min_rate=min_rate,
        no_fly=no_fly,
        max_path_length=max_path_length,
        max_hover_steps=max_hover_steps,
    )
    spec = MIPSpec(
        min_rate_ues=tuple(k for k, _ in side.min_rate),
        path_length=side.max_path_length is not None,
        hover=side.max_hover_steps is not None,
        longterm=None if lt is None else lt.name,
        n_tangents=n_tangents if lt is not None else 0,
        n_ue=sc.n_ue if (lt is not None or side.min_rate) else 0,
    )
    hits = formulation_for.cache_info().hits
    form = formulation_for(
        (grid.lo, grid.hi, grid.spacing, grid.max_step),
        n,
        gp.start,
        gp.destination,
        side.no_fly,
        spec,
    )
    stats: dict[str, Any] = {
        "solver": backend.name,
        "formulation_cached": formulation_for.cache_info().hits > hits,
        "n_nodes": grid.n_nodes,
        "grid_spacing_m": grid.spacing,
    }
    if form is None:
        return Solution(
            status=Status.INFEASIBLE,
            raw_status="no_path",
            build_time=time.perf_counter() - t_start,
            message="no start -> destination path of N steps avoids the no-fly cells",
            stats={**stats, "n_arcs": 0},
        )
    arcs = form.arcs
    stats.update(
        n_arcs=arcs.n_arcs,
        n_arcs_unpruned=arcs.n_full,
        n_rows=int(arcs.incidence.shape[0]),
    )

    # The DP's path: MIP start, and the per-step trajectory the long-term one is compared with.
    t_dp = time.perf_counter()
    dp_gp = gp
    if lt is not None and lt.per_step != problem.objective:
        dp_gp = GridProblem(grid, n, gp.start, gp.destination, OBJECTIVES[lt.per_step](rates))
    dp_sol = bellman(dp_gp) if (use_dp or lt is not None) else None
    dp_path = None if dp_sol is None else dp_sol.path
    # The DP's value function as potentials (a dual warm start) for a per-step objective.
    potentials = dp_sol.values if (use_dp and lt is None and dp_sol is not None) else None
    stats["dp_time_s"] = time.perf_counter() - t_dp
    broken: list[str] = []
    if not use_dp:
        stats["warm_start"] = "off"
    elif not backend.takes_mip_start:
        stats["warm_start"] = f"not passed: {backend.name} takes no MIP start through CVXPY"
    else:
        broken = side.violations(dp_path, arcs, rates, grid)
        stats["warm_start"] = (
            f"not passed: the DP path violates {', '.join(broken)}"
            if broken
            else "DP path passed as MIP start"
        )
    stats["dp_potentials"] = potentials is not None
    offer_start = use_dp and backend.takes_mip_start and not broken

    network = spec.network
    # A cached formulation is shared: one solve at a time fills its parameters and reads
    # its variables (threads of one process, e.g. a study's workers).
    with form.lock:
        form.set_data(gp.rewards, rates, side, potentials)
        mip_start = form.start_values(dp_path, rates) if offer_start else None
        build_time = time.perf_counter() - t_start
        if relaxation:
            lp = solve_cvxpy(
                form.lp, backend, time_limit=time_limit, mip_rel_gap=None, network=network
            )
            stats.update(_stats_of("lp_relaxation", lp))
            frac = None
            if lp.status in SOLUTION_PRESENT and form.x_lp.value is not None:
                xv = form.x_lp.value
                frac = float(np.max(np.abs(xv - np.round(xv)))) if xv.size else 0.0
            stats["lp_relaxation_max_fractionality"] = frac
            stats["lp_relaxation_integral"] = None if frac is None else frac <= _INTEGRAL_TOL
        res = solve_cvxpy(
            form.mip,
            backend,
            time_limit=time_limit,
            mip_rel_gap=mip_rel_gap,
            mip_start=mip_start,
            network=network,
        )
        x_value = None if form.x.value is None else np.array(form.x.value)
    stats.update(
        mip_value=res.value,
        mip_gap=res.mip_gap,
        mip_gap_solver=res.mip_gap_solver,
        mip_dual_bound=res.mip_dual_bound,
        mip_node_count=res.mip_node_count,
        mip_time_s=res.solve_time,
        mip_start_passed=res.mip_start_passed,
    )
    solve_time = res.solve_time + (stats.get("lp_relaxation_time_s") or 0.0)
    waypoints = None
    status, message = res.status, res.message
    if status in SOLUTION_PRESENT:
        usable = x_value is not None and res.feasible is not False
        path = arcs.path_of(x_value) if usable else None
        if path is None and status is Status.USER_LIMIT:
            message = message or "stopped at the limit before finding a feasible path"
        elif path is None:
            status = Status.NUMERICAL_ERROR
            message = message or "the solver's arc values do not form one path"
        else:
            waypoints = grid.nodes[path]
            moves = np.diff(waypoints, axis=0)
            stats.update(
                path_length_m=float(np.hypot(moves[:, 0], moves[:, 1]).sum()),
                hover_steps=int(np.count_nonzero(np.all(moves == 0, axis=1))),
            )
            c = rates[path[:n]].mean(axis=0)
            if side.min_rate:
                stats["min_rate_achieved"] = {k: float(c[k]) for k, _ in side.min_rate}
            if lt is not None:
                exact = LONGTERM_OBJECTIVES[lt.name](c)
                c_dp = rates[dp_path[:n]].mean(axis=0)
                dp_exact = LONGTERM_OBJECTIVES[lt.name](c_dp)
                bound = res.mip_dual_bound  # None where the backend reports no bound
                stats.update(
                    longterm=lt.name,
                    n_tangents=n_tangents,
                    longterm_exact=exact,
                    longterm_milp_value=res.value,
                    longterm_upper_bound=bound,
                    longterm_approx_gap=None if res.value is None else res.value - exact,
                    longterm_certified_gap=None if bound is None else bound - exact,
                    dp_per_step=lt.per_step,
                    dp_longterm_exact=dp_exact,
                    longterm_gain_over_dp=exact - dp_exact,
                )
    return Solution(
        status=status,
        waypoints=waypoints,
        raw_status=res.raw_status,
        iterations=res.iterations,
        build_time=build_time,
        solve_time=solve_time,
        message=message,
        stats=stats,
    )
