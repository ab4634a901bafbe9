r"""A grid start that meets capacity floors: the DP of a Lagrangian of the floors.

The DP cannot hold a floor ``c_k >= r_k`` (it couples every step of the path), but it is
exact for any additive objective. Priced at multipliers ``mu_k >= 0``, the floors become one:

.. math::

    J_\mu(r) = J(r) + \sum_k \mu_k c_k(r), \qquad
    c_k = \frac{1}{N} \sum_{i<N} R_k(r_i),

a sum over the steps. A multiplier search on the DP of ``J_mu`` (doubling the multipliers of
the floors a path misses, then bisecting between the last miss and the first path that meets
them all) finds a grid path that meets the floors whenever the priced DP can reach one; it is
a start, not an optimum (the dual of a non-convex grid problem has a gap). Where the gap
hides every path that meets the floors from the priced DP (a floor on every UE of the paper's
network, seed 0, at 0.02 bps/Hz: the priced paths flip between missing UE 80 and missing
UEs 27 and 91, at any multipliers), the labelled DP that starts the MIP
(:mod:`trajopt.solvers.dp_labels`) finds one: the grid's optimum under the floors, exactly.
The continuous methods start from it instead of from the DP without the floors, which can
sit far from every point that keeps them (``docs/posing.md``, *Starts*).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import MissionError
from trajopt.formulations.grid import grid_problem
from trajopt.methods.dp import run_dp
from trajopt.problem.constraints.base import GridCapacityFloor
from trajopt.problem.evaluate import Evaluation, evaluate
from trajopt.problem.objectives import Objective
from trajopt.problem.problem import Problem

__all__ = [
    "DP_FLOORS",
    "FLOOR_ROUNDS",
    "FloorStart",
    "capacity_floors",
    "floor_start",
    "without_floors",
]

#: The name of a start the priced DP found (``stats["start"]`` of the continuous methods).
DP_FLOORS = "dp-floors"
#: DP solves the multiplier search may spend (doublings, then bisections): at 2x per round
#: the multipliers reach about 4000 times their first value, by then the floors dominate
#: any objective the request limits allow.
FLOOR_ROUNDS = 16
#: Bisection rounds between the last multipliers that miss a floor and the first that meet
#: all of them (each halves the gap: the start keeps less of the floors' price).
BISECTIONS = 4
#: The first multiplier of a floor, as a fraction of ``|J|`` per unit of ``c_k / r_k``: the
#: price of meeting a floor starts at 1 % of the objective.
FIRST_PRICE = 1e-2
#: A capacity this close below its floor (relative) meets it (the floor's own tolerance).
_MET_RTOL = 1e-9


@dataclass(frozen=True)
class FloorStart:
    """The outcome of :func:`floor_start`.

    Attributes
    ----------
    waypoints : (N+1, 2) float [m] or None
        The grid path; None if the DP found none (the rest of the constraints).
    met : bool
        It meets every floor.
    stats : dict
        ``floor_rounds`` (DP solves), ``floor_multipliers`` (the ``mu_k`` of the path; zeros
        for the labelled DP's), ``floor_shortfall`` (``max_k (r_k - c_k)``, <= 0 when met),
        ``dp_time_s``, and ``floor_labels`` when the labelled DP ran (its ``labels_status``,
        ``labels_made``, ``labels_rows``).
    """

    waypoints: NDArray[np.float64] | None
    met: bool
    stats: dict[str, Any] = field(default_factory=dict)


def capacity_floors(problem: Problem) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """The UEs and floors of every constraint whose grid form is a capacity floor."""
    floors = [c for c in problem.constraints if _is_floor(c)]
    grid = grid_problem(without_floors(problem)).grid if floors else None
    forms = [f for c in floors if isinstance(f := c.grid_form(problem, grid), GridCapacityFloor)]
    if not forms:
        return np.zeros(0, np.intp), np.zeros(0)
    return (np.concatenate([f.ues for f in forms]).astype(np.intp),
            np.concatenate([f.r_min for f in forms]).astype(float))  # fmt: skip


def _is_floor(c: Any) -> bool:
    form = c.convex_form()
    return form is not None and form.kind == "capacity_floor"


def without_floors(problem: Problem) -> Problem:
    """``problem`` without its capacity floors."""
    kept = tuple(c for c in problem.constraints if not _is_floor(c))
    return Problem(problem.scenario, problem.T, problem.objective_fn, kept)


class _Priced:
    """``J_mu``'s per-step law: the objective's plus ``(R_ues @ mu) / N``."""

    def __init__(self, law: Callable[[Any], Any], ues: NDArray[np.intp], mu: NDArray, n: int):
        self.law, self.ues, self.mu, self.n = law, ues, mu, n

    def __call__(self, rates: Any) -> Any:
        return self.law(rates) + rates[..., self.ues] @ self.mu / self.n


def floor_start(problem: Problem) -> FloorStart | None:
    """A grid path meeting ``problem``'s capacity floors, by the multiplier search of the
    module; None when the problem has no floor, its objective is not additive (no DP), or
    the paper's grid cannot take it (an endpoint off its nodes, a ``T`` of no whole number
    of steps: ``docs/offgrid.md``)."""
    if not problem.objective_fn.additive:
        return None
    try:
        ues, r = capacity_floors(problem)
    except MissionError:  # off the paper's grid: the start is resolved without the floors
        return None
    if ues.size == 0:
        return None
    t0 = time.perf_counter()
    rest = without_floors(problem)
    search = _Search(problem, rest, ues, r)
    path, short = search.solve(np.zeros(r.size))
    if path is None:
        return FloorStart(None, False, search.stats(np.zeros(r.size), np.inf, t0))
    mu_lo, mu_hi, best = np.zeros(r.size), None, (path, short, np.zeros(r.size))
    first = FIRST_PRICE * max(abs(search.value(path)), 1.0) / np.maximum(r, 1e-12)
    mu = np.zeros(r.size)
    while short.max() > 0 and search.rounds < FLOOR_ROUNDS:
        mu_lo = mu.copy()
        mu = np.where(short > 0, np.where(mu > 0, 2.0 * mu, first), mu)
        path, short = search.solve(mu)
        best = min(best, (path, short, mu), key=lambda b: b[1].max())
    if short.max() <= 0 and mu.any():
        mu_hi, best = mu, (path, short, mu)
        for _ in range(BISECTIONS):  # meet the floors at a lower price
            mid = 0.5 * (mu_lo + mu_hi)
            path, short = search.solve(mid)
            if short.max() <= 0:
                mu_hi, best = mid, (path, short, mid)
            else:
                mu_lo = mid
    path, short, mu = best
    if short.max() > 0:  # the priced DPs' gap: the labelled DP holds the floors exactly
        labelled = _labelled(problem, search)
        if labelled is not None:
            short = search.shortfall(labelled)
            return FloorStart(labelled, True, search.stats(np.zeros(r.size), short.max(), t0))
    return FloorStart(path, bool(short.max() <= 0), search.stats(mu, short.max(), t0))


def _labelled(problem: Problem, search: _Search) -> NDArray[np.float64] | None:
    """The grid path of the labelled DP under every floor and budget
    (:func:`~trajopt.methods.mip_start.labelled_path`, the MIP's start: optimal on the grid,
    or the best path it saw that keeps every row), None when it finds none; what it did in
    ``search.labels``."""
    from trajopt.formulations.grid import GridProblem
    from trajopt.formulations.mip import MIPSide, MIPSpec, arcs_for
    from trajopt.methods.mip_diagnosis import Request
    from trajopt.methods.mip_start import labelled_path

    sc, n = problem.scenario, problem.n_steps
    rates: dict[str, NDArray[np.float64]] = {}

    def rewards_of(nodes: NDArray[np.float64]) -> NDArray[np.float64]:
        rates["at_nodes"] = problem.channel.rates(nodes)
        return problem.objective_fn(rates["at_nodes"])

    gp = GridProblem.build(sc, n, rewards_of)
    side = MIPSide.of(problem, gp.grid)
    arcs = arcs_for(gp.grid.key, n, gp.start, gp.destination, side.cut)
    req = Request(gp, rates["at_nodes"], sc.n_ue, side, arcs, MIPSpec.of(side, sc.n_ue))
    path, _ = labelled_path(req, search.labels)
    if path is None:
        return None
    wp = np.asarray(gp.grid.nodes[path], dtype=float)
    return wp if search.shortfall(wp).max() <= 0 else None


class _Search:
    """The priced DP solves of :func:`floor_start` and their count."""

    def __init__(self, problem: Problem, rest: Problem, ues: NDArray[np.intp], r: NDArray):
        self.problem, self.rest, self.ues, self.r = problem, rest, ues, r
        self.rounds = 0
        self.labels: dict[str, Any] = {}  # the labelled DP's stats, when it ran

    def solve(self, mu: NDArray) -> tuple[NDArray[np.float64] | None, NDArray[np.float64]]:
        """The DP path of ``J_mu`` and each floor's shortfall ``r_k - c_k`` on it."""
        self.rounds += 1
        obj = self.problem.objective_fn
        priced = Objective(
            f"{obj.name}+floors", _Priced(obj.per_step, self.ues, mu, self.problem.n_steps),
            "the objective with its capacity floors priced", energy_weight=obj.energy_weight,
            energy_model=obj.energy_model, params=None,
        )  # fmt: skip
        rest = self.rest
        res = run_dp(Problem(rest.scenario, rest.T, priced, rest.constraints))
        if res.waypoints is None:
            return None, np.full(self.r.size, np.inf)
        path = np.asarray(res.waypoints, float)
        return path, self.shortfall(path)

    def _evaluate(self, path: NDArray[np.float64]) -> Evaluation:
        p = self.problem
        return evaluate(p.scenario, path, p.objective_fn, T=p.T, channel=p.channel)

    def shortfall(self, path: NDArray[np.float64]) -> NDArray[np.float64]:
        """Each floor's shortfall ``r_k - c_k`` on ``path`` (<= 0: met, to its tolerance)."""
        return self.r * (1 - _MET_RTOL) - self._evaluate(path).per_ue_capacity[self.ues]

    def value(self, path: NDArray[np.float64]) -> float:
        return float(self._evaluate(path).objective)

    def stats(self, mu: NDArray, shortfall: float, t0: float) -> dict[str, Any]:
        return {
            "floor_rounds": self.rounds,
            "floor_multipliers": [float(m) for m in mu],
            "floor_shortfall": float(shortfall),
            "dp_time_s": time.perf_counter() - t0,
            **({"floor_labels": self.labels} if self.labels else {}),
        }
