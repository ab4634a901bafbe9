r"""A certified upper bound on the optimum of problem (3) over every trajectory that keeps
the speed limit, by a DP over cells with optimistic rewards and relaxed moves, refined where
the bounding chains pass (branch and bound); docs/bound.md proves it.

>>> import trajopt
>>> sc = trajopt.make_scenario(0, n_ue=20)
>>> ub = trajopt.upper_bound(sc, "pf", T=240.0)                         # doctest: +SKIP
>>> ub.value >= trajopt.solve(sc, "ipopt", "pf", T=240.0).objective     # doctest: +SKIP
True

The pipeline: the metric's samples as chains (:func:`~trajopt.formulations.bound_cells.
chains_of`); coarse boxes bounded (:mod:`~trajopt.formulations.bound_objectives`); then each
round, every chain's relaxed DP (:func:`~trajopt.solvers.dp_bound.chain_bound`), and the boxes
of the cells whose potential is within ``keep`` of the way from the bound down to the
reference trajectory's value cut in four and bounded afresh (the cells whose best relaxed
chain is below the reference's leave the reach sets for good), until the gap is at most
``tol``, no box may be cut (``min_box``) or ``rounds`` rounds are done; on cells of twice and
four times ``cell`` first, when ``cell`` is below 10 m.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import TrajoptError
from trajopt.formulations.bound_cells import METRICS, Cells, Chain, Leaves, chains_of
from trajopt.formulations.bound_constraints import constraint_use, removed_cells
from trajopt.formulations.bound_links import link_bounds, links_refusal
from trajopt.formulations.bound_objectives import bounded_name, objective_upper
from trajopt.model.channel import Channel
from trajopt.model.scenario import Scenario
from trajopt.motion.energy import least_energy
from trajopt.motion.kinematics import kinematics
from trajopt.motion.trajectory import PiecewiseLinear, Trajectory
from trajopt.problem.constraints import NoFly
from trajopt.problem.evaluate import evaluate
from trajopt.problem.objectives import OBJECTIVES, Objective
from trajopt.problem.problem import Problem
from trajopt.solvers.dp_bound import ChainBound, chain_bound
from trajopt.util.limits import EVAL_CHUNK_ELEMENTS

__all__ = ["UpperBound", "upper_bound"]

Array = NDArray[np.float64]

#: Relative margin added to the bound for the rounding of the sums it is compared with: a
#: metric sums a few hundred terms in another order than the DP (~1e-14 relative).
SUM_RTOL = 1e-12

#: The first phase's cells are the largest ``cell 2^k`` within this side [m]: the cheapest
#: recursion that reaches the defaults' bound (10 m cells: 0.15 s a round on the paper's
#: network), where most of the boxes are cut before the finer cells need them.
FIRST_CELL = 10.0

#: Relative margin below the reference's value on a chain under which a cell is pruned from a
#: sample's reach set: the potentials are sums of a few hundred terms (rounding ~1e-13).
FLOOR_RTOL = 1e-9

#: The first boxes' side when none is given [m] (or the cell's, when larger): bounding them
#: all is cheap, and most are cut once or twice before the cells need them.
COARSE = 80.0

#: The reference trajectory's grid when none is given [m]: the finest of the paper's nested
#: spacings that is cheap (0.2 s on the paper's network) and within 0.1 % of the finest DP.
REFERENCE_SPACING = 20.0


@dataclass(frozen=True)
class UpperBound:
    """A certified upper bound on ``J`` (or ``J_cont``) over every speed-limited trajectory.

    Attributes
    ----------
    value : float
        The bound: no trajectory from the start to the destination in ``T`` seconds at
        speeds up to ``v_max``, inside the flight square, has a larger value on ``metric``.
    objective, metric : str
    T : float [s]
    cell : float [m]
        The cells' side (the relaxed moves' resolution).
    min_box : float [m]
        The smallest box the rewards were refined to.
    rounds : int
        Rounds of refinement done.
    n_boxes : int
        Boxes bounded in all.
    history : tuple of float
        The bound after each round (non-increasing).
    reference : float or None
        The reference trajectory's value on ``metric`` (a feasible value, below ``value``).
    seconds : float [s]
        Wall time of the whole computation (the reference trajectory's included).
    constraints : tuple of (str, str)
        Each side constraint's label and how the bound takes it: ``"cells removed"`` (the
        relaxation sharpened) or ``"relaxed"`` (the bound of the problem without it).
    """

    value: float
    objective: str
    metric: str
    T: float
    cell: float
    min_box: float
    rounds: int
    n_boxes: int
    history: tuple[float, ...]
    reference: float | None
    seconds: float
    constraints: tuple[tuple[str, str], ...] = ()

    def gap_to(self, j: float) -> float:
        """The certified relative gap ``(value - j) / |j|`` of a trajectory of value ``j``
        (``inf`` for ``j = 0`` below the bound)."""
        j = float(j)
        if j == 0.0:
            return math.inf if self.value > 0.0 else 0.0
        return (self.value - j) / abs(j)

    @property
    def gap(self) -> float | None:
        """:meth:`gap_to` of the reference trajectory (None without one)."""
        return None if self.reference is None else self.gap_to(self.reference)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict of every field and the gap."""
        return {**{k: getattr(self, k) for k in self.__dataclass_fields__}, "gap": self.gap,
                "history": list(self.history),
                "constraints": [list(c) for c in self.constraints]}  # fmt: skip


def upper_bound(
    scenario: Scenario | Problem,
    objective: str | Objective | None = None,
    T: float | None = None,
    metric: str = "discrete",
    *,
    constraints: Any = (),
    cell: float = 5.0,
    min_box: float | None = None,
    coarse: float | None = None,
    rounds: int = 40,
    keep: float = 0.02,
    tol: float = 0.0,
    reference: Any = None,
    stride: int | None = None,
) -> UpperBound:
    """A certified upper bound on the optimum of problem (3) (docs/bound.md).

    Parameters
    ----------
    scenario
        The network and the mission, or a :class:`~trajopt.problem.problem.Problem` (its
        ``T``, objective and constraints; then leave ``objective``, ``T`` and
        ``constraints`` out).
    objective
        ``"pf"`` (default), ``"sum"``, ``"p5"`` (or their objects, or an energy penalty of
        one).
    T : float [s]
        Mission duration (default 240 s; as :class:`~trajopt.problem.problem.Problem`
        checks it).
    metric : {"discrete", "continuous"}
        ``J`` (the waypoints every ``delta``) or ``J_cont`` (the flight sampled every second).
    cell : float [m]
        Side of the cells the relaxed moves are on, at most ``v_max`` times the chains' period.
        Below 10 m, the bound is refined on cells of twice and four times the side first
        (when they nest in the flight square), the recursion there being cheaper.
    min_box : float [m], optional
        The smallest box a reward is refined to, at most ``cell`` (default ``cell / 8``).
    coarse : float [m], optional
        Side of the first boxes, blocks of ``2^k`` cells (at least ``cell``; default 80 m,
        or ``cell`` when larger).
    rounds : int
        The most rounds of refinement (0: the coarse bound).
    keep : float in [0, 1]
        Which cells to refine: those whose potential is within ``keep`` of the way from the
        bound down to the reference (0: the bounding chains' cells only; 1: every cell that
        a trajectory better than the reference could use).
    tol : float
        Stop once the gap to the reference is at most ``tol`` (relative).
    reference
        A feasible trajectory to measure the gap against and guide the refinement: a
        :class:`~trajopt.result.Result`, a :class:`~trajopt.motion.trajectory.Trajectory` or
        waypoints ``(N + 1, 2)``; None: the DP on the 20 m grid (else the continuous methods'
        DP start, :func:`~trajopt.methods.dp_start.dp_start`); False: none (every cell the
        chains can reach is refined).
    stride : int, optional
        Continuous metric: samples between the members of a chain (default ``M // N``).
    constraints
        Side constraints (as :class:`~trajopt.problem.problem.Problem` takes them). A no-fly
        zone removes the cells wholly inside it, a path-length budget the cells beyond its
        ellipse; every other constraint is relaxed (the bound of the problem without it,
        still valid). A given ``reference`` must keep them all.

    Raises
    ------
    TrajoptError
        For bad input, naming the argument and its range, and for what the bound does not
        cover, naming it (a link law without a monotonicity certificate, an objective other
        than the built-in per-step ones), and for a ``reference`` that is not feasible.
    """
    t0 = time.perf_counter()
    problem = _problem(scenario, objective, T, constraints)
    name = _refusal_check(problem.scenario, problem.objective_fn, metric)
    min_box = cell / 8.0 if min_box is None else min_box
    coarse = max(COARSE, cell) if coarse is None and _is_number(cell) else coarse
    _check_settings(problem, cell, min_box, coarse, rounds, keep, tol, stride, metric)
    ref = _reference(problem, reference)
    guide = ref if ref is not None or reference is False else _guide(problem)
    run = _Run.build(problem, name, metric, stride, ref, guide)
    phases = _phases(problem.scenario, float(cell))
    leaves = _coarse_leaves(run, phases[0], float(coarse))
    history, done, n_boxes = run.refine(leaves, phases, rounds, keep, tol, float(min_box))
    penalty = _least_penalty(problem)
    bound = history[-1] - penalty
    return UpperBound(
        value=bound + SUM_RTOL * abs(bound),
        objective=problem.objective,
        metric=metric,
        T=problem.T,
        cell=float(cell),
        min_box=float(min_box),
        rounds=done,
        n_boxes=n_boxes,
        history=tuple(h - penalty for h in history),
        reference=run.reference_value(),
        seconds=time.perf_counter() - t0,
        constraints=constraint_use(problem.constraints),
    )


def _problem(scenario: Scenario | Problem, objective: Any, T: Any, constraints: Any) -> Problem:
    """The problem bounded: ``scenario`` itself when it is a Problem (then ``objective``,
    ``T`` and ``constraints`` must be left out), else the scenario with them."""
    if not isinstance(scenario, Problem):
        return Problem(scenario, 240.0 if T is None else T,
                       "pf" if objective is None else objective, constraints)  # fmt: skip
    if objective is not None or T is not None or len(constraints):
        raise TrajoptError(
            "upper_bound of a Problem takes its T, objective and constraints; pass them in the "
            "Problem, not beside it"
        )
    return scenario


def _phases(sc: Scenario, cell: float) -> list[Cells]:
    """The cells of each phase, coarsest first: halving from the largest ``cell 2^k`` within
    :data:`FIRST_CELL` down to ``cell``, when those cells nest in the flight square (its side
    a whole number of the coarsest), else ``cell`` alone."""
    lo, hi = sc.flight_square
    k = max(0, math.floor(math.log2(max(FIRST_CELL, cell) / cell + 1e-9)))
    ratio = (hi - lo) / (cell * 2**k)
    if abs(ratio - round(ratio)) > 1e-9 * ratio:
        k = 0
    return [Cells(lo, hi, cell * 2**j) for j in range(k, -1, -1)]


@dataclass(frozen=True, eq=False)
class _Run:
    """What one bound computes with: the problem, its chains, the start's exact reward and
    the reference trajectory's value on each chain."""

    problem: Problem
    name: str
    metric: str
    chains: tuple[Chain, ...]
    start_reward: float
    ref_traj: Trajectory | None
    ref_chains: Array | None
    guide_chains: Array | None

    @classmethod
    def build(cls, problem: Problem, name: str, metric: str, stride: int | None,
              ref_traj: Trajectory | None, guide: Trajectory | None) -> _Run:  # fmt: skip
        sc, obj, channel = problem.scenario, problem.objective_fn, problem.channel
        chains = chains_of(sc, problem.T, metric, stride)
        start = float(obj(channel.rates(np.array([sc.start])))[0])
        ref = None if ref_traj is None else _chain_values(channel, obj, ref_traj, chains)
        steer = ref if guide is ref_traj else None if guide is None else _chain_values(
            channel, obj, guide, chains)  # fmt: skip
        return cls(problem, name, metric, chains, start, ref_traj, ref, steer)

    def solve(self, leaves: Leaves, cells: Cells,
              reach: list[NDArray[np.bool_]]) -> tuple[float, list[ChainBound]]:  # fmt: skip
        """The bound of the rewards of ``leaves`` (weighted sum of the chains' bounds), each
        chain's reach sets pruned below the reference's value on it."""
        rewards = leaves.rewards()
        floors = [None] * len(self.chains) if self.ref_chains is None else [
            r - FLOOR_RTOL * abs(r) for r in self.ref_chains.tolist()]  # fmt: skip
        solved = [
            chain_bound(rewards, r, lambda v, s=c.step: cells.relaxed_max(v, s),
                        self.start_reward if c.times[0] == 0.0 else None, f)
            for c, r, f in zip(self.chains, reach, floors, strict=True)
        ]  # fmt: skip
        value = math.fsum(c.weight * s.value for c, s in zip(self.chains, solved, strict=True))
        return value, solved

    def refine(self, leaves: Leaves, phases: list[Cells], rounds: int, keep: float, tol: float,
               min_box: float) -> tuple[list[float], int, int]:  # fmt: skip
        """Branch and bound over the phases' cells: ``(bound after each round, rounds done,
        boxes bounded)``. A phase ends when no leaf over a flagged cell may be cut."""
        history: list[float] = []
        n_boxes, done = int(leaves.ub.shape[0]), 0
        reach: list[NDArray[np.bool_]] = []
        for p, cells in enumerate(phases):
            if p:
                leaves = leaves.onto(cells)
            sc, T = self.problem.scenario, self.problem.T
            allowed = ~removed_cells(self.problem, cells)
            fresh_reach = [cells.reach(sc, T, c) & allowed for c in self.chains]
            reach = (
                fresh_reach
                if not reach
                else [_halved(old, new) for old, new in zip(reach, fresh_reach, strict=True)]
            )
            while True:
                value, solved = self.solve(leaves, cells, reach)
                reach = [s.reach for s in solved]
                history.append(value)
                if done >= rounds or (self.ref_chains is not None and self.gap(value) <= tol):
                    return history, done, n_boxes
                pick = _splittable(leaves, _flagged(solved, self.guide_chains, keep), min_box)
                if not pick.any():
                    break
                leaves, fresh = leaves.split(pick, cells)
                leaves = _bound(leaves, fresh, cells, self)
                n_boxes += int(fresh.size)
                done += 1
        return history, done, n_boxes

    def gap(self, value: float) -> float:
        """The relative gap of ``value`` to the reference's value on the chains."""
        assert self.ref_chains is not None
        total = math.fsum(c.weight * r for c, r in zip(self.chains, self.ref_chains, strict=True))
        return (value - total) / abs(total)

    def reference_value(self) -> float | None:
        """The reference trajectory's value on the metric, by the exact evaluation."""
        if self.ref_traj is None:
            return None
        p = self.problem
        ev = evaluate(p.scenario, self.ref_traj, p.objective_fn, T=p.T, channel=p.channel)
        return ev.objective if self.metric == "discrete" else ev.objective_continuous


def _least_penalty(problem: Problem) -> float:
    """``lambda E_min``: the least energy penalty any trajectory of the mission pays."""
    obj, sc = problem.objective_fn, problem.scenario
    if not obj.energy_weight:
        return 0.0
    distance = float(np.hypot(*np.subtract(sc.destination, sc.start)))
    return obj.energy_weight * least_energy(distance, problem.T, sc.v_max, obj.energy_model)


# ----------------------------------------------------------------- checks


def _refusal_check(sc: Scenario, obj: Objective, metric: str) -> str:
    """The bounded objective's name; refuse what the bound does not cover, with the reason."""
    if metric not in METRICS:
        raise TrajoptError(f"metric must be one of {', '.join(METRICS)}; got {metric!r}")
    if sc.uavs:
        raise TrajoptError(
            f"upper_bound bounds one UAV; this scenario flies {len(sc.uavs)} (uavs): the "
            "bound of a fleet is not implemented"
        )
    reason = links_refusal(sc)
    if reason is not None:
        raise TrajoptError(f"upper_bound does not cover this scenario: {reason}")
    name = bounded_name(obj)
    if name is None:
        raise TrajoptError(
            f"upper_bound does not cover the objective {obj.name!r}: bounded are the built-in "
            f"per-step objectives {', '.join(sorted(OBJECTIVES))} (and their energy penalties)"
        )
    return name


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _number(field: str, value: Any, lo: float, hi: float, *, closed_lo: bool = False) -> None:
    """Refuse ``value`` unless it is a finite number in ``(lo, hi]`` (``[lo, hi]``)."""
    if not (_is_number(value) and (lo <= value if closed_lo else lo < value) and value <= hi):
        bracket = "[" if closed_lo else "("
        raise TrajoptError(f"{field} must be a number in {bracket}{lo:g}, {hi:g}]; got {value!r}")


def _check_settings(
    problem: Problem, cell: Any, min_box: Any, coarse: Any, rounds: Any, keep: Any, tol: Any,
    stride: Any, metric: str,
) -> None:  # fmt: skip
    sc = problem.scenario
    if stride is not None and (isinstance(stride, bool) or not isinstance(stride, int)
                               or stride < 1):  # fmt: skip
        raise TrajoptError(f"stride must be a whole number >= 1 or None; got {stride!r}")
    chains = chains_of(sc, problem.T, metric, stride)
    reach = min(c.step for c in chains)
    side = sc.flight_square[1] - sc.flight_square[0]
    _number("cell", cell, 0.0, min(reach, side))
    _number("min_box", min_box, 1e-3, float(cell))
    _number("coarse", coarse, float(cell), side * 2, closed_lo=True)
    if isinstance(rounds, bool) or not isinstance(rounds, int) or not 0 <= rounds <= 1000:
        raise TrajoptError(f"rounds must be a whole number in [0, 1000]; got {rounds!r}")
    _number("keep", keep, 0.0, 1.0, closed_lo=True)
    _number("tol", tol, 0.0, 1.0, closed_lo=True)


# ----------------------------------------------------------------- reference trajectory


def _reference(problem: Problem, reference: Any) -> Trajectory | None:
    """The reference trajectory: given (and refused unless feasible), or the DP's on the
    20 m grid, else the continuous methods' DP start (the paper's grid, the grid fitted to
    the mission, or the line); None when that one is not feasible (side constraints the
    DP cannot hold). The refinement prunes cells below its value: it must be feasible."""
    if reference is False:
        return None
    if reference is None:
        return _default_reference(problem)
    traj = getattr(reference, "trajectory", reference)
    if not isinstance(traj, Trajectory):
        try:
            pts = np.asarray(traj, dtype=float)
        except (TypeError, ValueError):
            pts = np.empty(0)
        if pts.ndim != 2 or pts.shape != (problem.n_steps + 1, 2) or not np.all(np.isfinite(pts)):
            raise TrajoptError(
                "reference must be a Result, a Trajectory or waypoints of shape "
                f"({problem.n_steps + 1}, 2) [m], or None or False; got {type(reference).__name__}"
            )
        traj = PiecewiseLinear(pts, problem.T)
    why = _infeasibility(problem, traj)
    if why is not None:
        raise TrajoptError(f"reference must be a feasible trajectory of the problem; it {why}")
    return traj


def _guide(problem: Problem) -> Trajectory | None:
    """Where to refine when no feasible reference is known (side constraints the DP cannot
    hold): the DP of the problem without them on the 20 m grid, else the straight line. It
    only says which cells to refine (any trajectory may), never which to prune."""
    from trajopt.methods.dp import run_dp

    free = Problem(problem.scenario, problem.T, problem.objective_fn)
    try:
        waypoints = run_dp(free, spacing=REFERENCE_SPACING).waypoints
    except TrajoptError:  # off the 20 m grid
        waypoints = None
    if waypoints is None:
        sc = problem.scenario
        waypoints = np.linspace(sc.start, sc.destination, problem.n_steps + 1)
    return PiecewiseLinear(waypoints, problem.T)


def _default_reference(problem: Problem) -> Trajectory | None:
    """The first feasible of: the DP on the 20 m grid (under the no-fly zones, which cost it
    nothing, but no other side constraint: a budget's labelled DP takes a minute there), the
    continuous methods' DP start (the paper's grid under every constraint the DP holds, the
    grid fitted to the mission, or the line); None if neither is."""
    from trajopt.methods.dp import run_dp
    from trajopt.methods.dp_start import dp_start

    zones = tuple(c for c in problem.constraints if isinstance(c, NoFly))
    cheap = Problem(problem.scenario, problem.T, problem.objective_fn, zones)
    for make in (lambda: run_dp(cheap, spacing=REFERENCE_SPACING).waypoints,
                 lambda: dp_start(problem)[0]):  # fmt: skip
        try:
            waypoints = make()
        except TrajoptError:  # off the 20 m grid (an endpoint, T not whole steps), QoS floors
            continue
        if waypoints is not None:
            traj = PiecewiseLinear(waypoints, problem.T)
            if _infeasibility(problem, traj) is None:
                return traj
    return None


def _infeasibility(problem: Problem, traj: Trajectory) -> str | None:
    """What ``traj`` breaks of what the bound assumes of a trajectory (the speed limit, the
    flight square, the endpoints, the side constraints), or None."""
    if abs(traj.T - problem.T) > 1e-9 * problem.T:
        return f"lasts {traj.T:g} s, not T = {problem.T:g} s"
    within = kinematics(problem.scenario, traj).within
    broken = [k for k in ("speed", "square", "endpoints") if not within[k]]
    broken += [v.constraint for c in problem.constraints
               if not (v := c.check(problem, traj)).satisfied]  # fmt: skip
    return None if not broken else f"breaks {', '.join(broken)}"


def _chain_values(channel: Channel, obj: Objective, traj: Trajectory,
                  chains: tuple[Chain, ...]) -> Array:  # fmt: skip
    """``(S,)``: each chain's sum of the per-step objective along the reference trajectory."""
    return np.array([float(obj(channel.rates(traj.sample(c.times))).sum()) for c in chains])


# ----------------------------------------------------------------- boxes


def _box_bounds(channel: Channel, name: str, boxes: Array) -> Array:
    """``(B,)``: the objective's upper bound over each box, a chunk of boxes at a time."""
    step = max(1, EVAL_CHUNK_ELEMENTS // max(1, channel.scenario.n_ue))
    out = np.empty(boxes.shape[0])
    for i in range(0, boxes.shape[0], step):
        out[i : i + step] = objective_upper(name, link_bounds(channel, boxes[i : i + step]))
    return out


def _centre_values(channel: Channel, obj: Objective, boxes: Array) -> Array:
    """``(B,)``: the per-step objective at each box's centre (a feasible position)."""
    centres = 0.5 * (boxes[:, :2] + boxes[:, 2:])
    step = max(1, EVAL_CHUNK_ELEMENTS // max(1, channel.scenario.n_ue))
    return np.concatenate([obj(channel.rates(centres[i : i + step]))
                           for i in range(0, centres.shape[0], step)])  # fmt: skip


def _halved(coarse: NDArray[np.bool_], fine: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """The fine cells' reach sets, less the quarters of coarse cells pruned from them."""
    up = np.repeat(np.repeat(coarse, 2, axis=1), 2, axis=2)[:, : fine.shape[1], : fine.shape[2]]
    return fine & up


def _coarse_leaves(run: _Run, cells: Cells, coarse: float) -> Leaves:
    """Blocks of ``2^k`` cells, ``2^k cell <= coarse``, each bounded."""
    span = 1 << max(0, math.floor(math.log2(coarse / cells.size + 1e-9)))
    leaves = Leaves.blocks(cells, span)
    return _bound(leaves, np.arange(leaves.ub.shape[0]), cells, run)


def _bound(leaves: Leaves, fresh: NDArray[np.intp], cells: Cells, run: _Run) -> Leaves:
    """Bound the ``fresh`` leaves and evaluate the objective at their centres
    (:meth:`~trajopt.formulations.bound_cells.Leaves.bounded`)."""
    boxes = leaves.boxes[fresh]
    channel, obj = run.problem.channel, run.problem.objective_fn
    ub = _box_bounds(channel, run.name, boxes)
    if not np.all(np.isfinite(ub)):
        raise TrajoptError("upper bound: a box's bound is not finite (rates of zero?)")
    return leaves.bounded(fresh, ub, _centre_values(channel, obj, boxes), cells)


def _flagged(solved: list[ChainBound], ref: Array | None, keep: float) -> NDArray[np.bool_]:
    """``(n, n)``: the cells some chain's potential puts within ``keep`` of its bound's way
    down to the reference's chain value (every reachable cell without a reference)."""
    out = np.zeros(solved[0].potential.shape, dtype=bool)
    for t, s in enumerate(solved):
        if ref is None:
            out |= np.isfinite(s.potential)
        else:
            slack = max(0.0, s.value - float(ref[t]))
            out |= s.potential >= s.value - keep * slack
    return out


def _splittable(leaves: Leaves, flagged: NDArray[np.bool_], min_box: float) -> NDArray[np.bool_]:
    """The leaves over a flagged cell that may still be cut (a block, or a part of a cell
    larger than ``2 min_box``)."""
    n = flagged.shape[0]
    table = np.zeros((n + 1, n + 1), dtype=np.int64)  # summed-area table of the flags
    table[1:, 1:] = np.cumsum(np.cumsum(flagged, axis=0), axis=1)
    x0, y0 = leaves.ix, leaves.iy
    x1, y1 = np.minimum(x0 + leaves.span, n), np.minimum(y0 + leaves.span, n)
    hits = table[x1, y1] - table[x0, y1] - table[x1, y0] + table[x0, y0]
    b = leaves.boxes
    side = np.maximum(b[:, 2] - b[:, 0], b[:, 3] - b[:, 1])
    cuttable = (leaves.span > 1) | (side >= 2.0 * min_box * (1 - 1e-9))
    return leaves.active & (hits > 0) & cuttable
