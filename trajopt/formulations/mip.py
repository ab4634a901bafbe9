r"""Mixed-integer formulation of the grid problem on the time-expanded graph (CVXPY).

The MIP sees exactly the DP's grid, moves and per-node rewards
(:class:`trajopt.formulations.grid.GridProblem`). Its variables are the arcs of
the time-expanded graph: ``x_e \in \{0, 1\}`` for the arc ``e`` from waypoint
``(i, g)`` to ``(i + 1, h)``, ``h`` reached from grid node ``g`` by one of the
admissible moves. Arcs that cannot lie on a start -> destination path of ``N``
steps (not reachable forward from the start in ``i`` steps, or not able to reach
the destination in the remaining ``N - i - 1``) are pruned before anything is built
(:class:`~trajopt.formulations.arcs.ArcSet`).

With ``D`` the sparse node-arc incidence of the surviving waypoints
(``+1`` where an arc leaves, ``-1`` where it enters) and ``V`` the sparse
``(G, E)`` visit matrix (``V[g, e] = 1`` when arc ``e`` leaves grid node ``g``,
so ``V x`` counts the intervals spent at each node):

.. math::
    \max_x \; w^\top x \quad \text{s.t.} \quad D x = b, \; x \in \{0, 1\}^E,

``w_e = C(\text{tail}(e)) + \rho_{a(e)}`` (interval ``i`` is spent at ``r_i``;
``\rho_a`` the energy penalty's reward of the move, ``-\lambda P(|d_a| / \delta) \delta``)
and ``b`` is ``+1`` at ``(0, \text{start})``, ``-1`` at ``(N, \text{destination})``, 0
elsewhere. That is a longest-path flow: ``D`` is totally unimodular and the LP
relaxation is integral. The side constraints of the problem enter through their grid forms
(:mod:`trajopt.problem.constraints.base`), each exact on the grid:

* a no-fly zone (``GridMask``): its nodes, and every move whose straight segment enters it,
  are removed from the graph before it is built;
* a resource with a budget (``GridResource``: path length, energy; the hover budget
  ``max_hover_steps`` is one too, a hover costing 1): one row ``\kappa^\top x \le B``,
  ``\kappa_e`` what the move of arc ``e`` spends;
* a floor on the capacities (``GridCapacityFloor``, QoS): ``c_k = (1/N) (R^\top V x)_k
  \ge q_k`` for its UEs (``R (G, K)`` the exact rates at the nodes).

Objectives of the capacities replace ``w^\top x`` (:data:`CAPACITY_MILP`):

* max-min fairness, ``\max \min_k c_k``: ``\max t`` with ``t \le c_k`` for every UE (exact);
* long-term PF, ``\max \sum_k \log_{10} c_k``: ``\max \sum_k t_k`` with
  ``t_k \le a_{jk} + b_{jk} c_k`` for ``J`` tangents of ``log10`` at points
  ``c^{(j)}_k`` spread geometrically over the range ``[min_g R_{gk}, max_g R_{gk}]``
  that ``c_k`` can take. Tangents of a concave function lie above it, so the
  MILP's value bounds the true optimum from above; the exact value of the path it
  returns bounds it from below, and the difference is the approximation gap.

The rewards reach the solver as reduced costs ``w_e + J_{i+1}(head) - J_i(tail) <= 0``
with the Bellman values ``J`` of the arc graph as potentials (the DP's value function on
the graph the MIP sees; or shifted by ``max w`` without them): every path scores the same
up to a constant, and HiGHS's dual simplex starts dual feasible (see
:meth:`ArcMIP.set_data`).

Rewards, rates, costs, budgets, floors and tangents are :class:`cvxpy.Parameter` objects,
so one built :class:`ArcMIP` is re-solved for other objectives, networks (with the same
number of UEs) or budget values of the same shape; :func:`formulation_for` caches the built
ones.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Collection
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import cvxpy as cp
import numpy as np
from numpy.typing import NDArray

from trajopt.errors import TrajoptError
from trajopt.formulations.arcs import ArcSet, GridCut
from trajopt.formulations.grid import Grid
from trajopt.formulations.grid_side import move_rewards
from trajopt.problem.constraints.base import GridCapacityFloor, GridMask, GridResource
from trajopt.util.caches import cached

if TYPE_CHECKING:
    from trajopt.problem.problem import Problem

__all__ = [
    "CAPACITY_MILP",
    "FEAS_RTOL",
    "LONGTERM_MILP",
    "ArcMIP",
    "ArcSet",
    "Floor",
    "GridCut",
    "MIPSide",
    "MIPSpec",
    "Resource",
    "Zone",
    "arcs_for",
    "formulation_for",
    "hover_budget",
]

#: Relative slack with which a path is taken to satisfy a budget or a floor.
FEAS_RTOL = 1e-9


# ---------------------------------------------------------------------------- side
@dataclass(frozen=True, eq=False)
class Zone:
    """A no-fly zone on the grid: its ``label`` and the nodes and moves it removes."""

    label: str
    cut: GridCut


@dataclass(frozen=True, eq=False)
class Floor:
    """A QoS floor: ``c_k >= r_min[j]`` for the UEs ``ues[j]`` [bps/Hz]."""

    label: str
    ues: NDArray[np.intp]
    r_min: NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class Resource:
    """A budget on what the moves spend: ``sum_i cost[a_i] <= budget``.

    Attributes
    ----------
    label : str
        The constraint, as its :meth:`~trajopt.problem.constraints.base.Constraint.label`.
    name, unit : str
        What is spent (``"path length"``, ``"energy"``, ``"hover steps"``) and its unit.
    cost : (A,)
        What each move of ``grid.actions`` spends.
    budget : float
    """

    label: str
    name: str
    cost: NDArray[np.float64]
    budget: float
    unit: str

    def hover_cap(self, hover: NDArray[np.bool_]) -> int | None:
        """The most hover steps the budget allows when only hovering spends (a hover
        budget), else None (``hover``: which moves are the hover)."""
        if np.any(self.cost[~hover] != 0) or not np.all(self.cost[hover] > 0):
            return None
        return math.floor(self.budget * (1 + FEAS_RTOL) / float(self.cost[hover][0]))

    def loose(self, n_steps: int) -> Resource:
        """The same resource with a budget no path of ``n_steps`` exceeds (a void one)."""
        big = n_steps * float(np.abs(self.cost).max()) * 2.0 + 1.0
        return replace(self, budget=big)


def hover_budget(grid: Grid, max_hover_steps: int) -> Resource:
    """``max_hover_steps`` as a resource: a hover costs one step, a move nothing."""
    cost = np.all(grid.actions == 0, axis=1).astype(float)
    label = f"max_hover_steps = {max_hover_steps}"
    return Resource(label, "hover steps", cost, float(max_hover_steps), "steps")


@dataclass(frozen=True, eq=False)
class MIPSide:
    """The side constraints of one solve on the grid, each by its label.

    Attributes
    ----------
    zones : tuple of Zone
    floors : tuple of Floor
    resources : tuple of Resource
    move_reward : (A,) or None
        The energy penalty's reward of each move.
    """

    zones: tuple[Zone, ...] = ()
    floors: tuple[Floor, ...] = ()
    resources: tuple[Resource, ...] = ()
    move_reward: NDArray[np.float64] | None = None

    @classmethod
    def of(cls, problem: Problem, grid: Grid, max_hover_steps: int | None = None) -> MIPSide:
        """The grid forms of ``problem``'s constraints (and the hover budget, and the energy
        penalty's move rewards) on ``grid``."""
        zones, floors, resources = [], [], []
        for c in problem.constraints:
            form, label = c.grid_form(problem, grid), c.label()
            if isinstance(form, GridMask):
                removed = np.flatnonzero(~np.asarray(form.node_allowed, dtype=bool))
                zones.append(
                    Zone(label, GridCut.of(removed, form.blocked_from, form.blocked_action))
                )
            elif isinstance(form, GridResource):
                cost = np.asarray(form.cost, dtype=float)
                resources.append(Resource(label, form.name, cost, float(form.budget), form.unit))
            elif isinstance(form, GridCapacityFloor):
                ues = np.asarray(form.ues, dtype=np.intp)
                floors.append(Floor(label, ues, np.asarray(form.r_min, dtype=float)))
            else:
                raise TrajoptError(f"the MIP takes no grid form of {label}")
        if max_hover_steps is not None:
            resources.append(hover_budget(grid, max_hover_steps))
        return cls(tuple(zones), tuple(floors), tuple(resources), move_rewards(problem, grid))

    def arc_rewards(self, arcs: ArcSet, rewards: NDArray[np.float64]) -> NDArray[np.float64]:
        """``w (E,)``: what each arc earns, ``C(tail) + rho_a`` (``rewards (G,)`` the per-step
        objective at the nodes, ``rho_a`` the energy penalty's reward of the move)."""
        w = np.asarray(rewards, dtype=float)[arcs.tail]
        if self.move_reward is not None:
            w = w + self.move_reward[arcs.action]
        return w

    @property
    def cut(self) -> GridCut:
        """Every zone's nodes and moves."""
        out = GridCut()
        for z in self.zones:
            out = out.union(z.cut)
        return out

    @property
    def labels(self) -> tuple[str, ...]:
        """Every side constraint, by its label (zones, floors, budgets)."""
        return tuple(x.label for x in (*self.zones, *self.floors, *self.resources))

    @property
    def any(self) -> bool:
        """Whether any constraint beyond the flow is present."""
        return bool(self.labels)

    @property
    def floor_ues(self) -> NDArray[np.intp]:
        """The UE of every floor row, ``(U,)``."""
        return np.concatenate([f.ues for f in self.floors] or [np.zeros(0, np.intp)])

    @property
    def floor_values(self) -> NDArray[np.float64]:
        """The floor of every row, ``(U,)`` [bps/Hz]."""
        return np.concatenate([f.r_min for f in self.floors] or [np.zeros(0)])

    def relaxed(
        self, drop: Collection[str], n_steps: int, keep_ues: Collection[int] | None = None
    ) -> MIPSide:
        """The same shape with the constraints labelled in ``drop`` made void.

        A dropped floor becomes 0 and a dropped budget one no path exceeds, so an
        :class:`ArcMIP` built for ``self`` takes the result as new parameter values; a
        dropped zone goes (that one changes the arc set). ``keep_ues``: only these UEs
        keep their floors. The energy penalty goes (a re-solve asks for feasibility).
        """
        drop = set(drop)

        def floor(f: Floor) -> Floor:
            on = np.full(f.ues.shape, f.label not in drop)
            if keep_ues is not None:
                on &= np.isin(f.ues, list(keep_ues))
            return replace(f, r_min=np.where(on, f.r_min, 0.0))

        return MIPSide(
            tuple(z for z in self.zones if z.label not in drop),
            tuple(floor(f) for f in self.floors),
            tuple(r.loose(n_steps) if r.label in drop else r for r in self.resources),
        )

    def violations(
        self, path: NDArray[np.intp], grid: Grid, rates: NDArray[np.float64]
    ) -> list[str]:
        """The labels of the constraints a node path ``(N+1,)`` breaks (checked exactly on
        the grid, for the MIP start and the incumbent of the pruning)."""
        n = path.shape[0] - 1
        moves = np.diff(grid.nodes[path], axis=0) / grid.spacing
        index = {tuple(a): j for j, a in enumerate(grid.actions.tolist())}
        acts = np.array([index[(round(dx), round(dy))] for dx, dy in moves], dtype=np.intp)
        taken = set(zip(path[:-1].tolist(), acts.tolist(), strict=True))
        out = []
        for z in self.zones:
            if np.isin(path, z.cut.forbidden).any() or taken & set(z.cut.blocked):
                out.append(z.label)
        c = rates[path[:n]].mean(axis=0)
        for f in self.floors:
            if np.any(c[f.ues] < f.r_min * (1 - FEAS_RTOL)):
                out.append(f.label)
        for r in self.resources:
            if float(r.cost[acts].sum()) > r.budget * (1 + FEAS_RTOL):
                out.append(r.label)
        return out


# ---------------------------------------------------------------------------- capacity
@dataclass(frozen=True)
class LongtermMILP:
    """A concave long-term objective ``sum_k log10 c_k`` and its tangent outer approximation.

    Attributes
    ----------
    name : str
        Key of :data:`trajopt.problem.objectives.LONGTERM_OBJECTIVES`.
    per_step : str
        The per-step objective whose DP trajectory starts it and is compared with it.
    exact : bool
        False: the MILP's optimum is an upper bound of the objective's, within the gap.
    """

    name: str
    per_step: str
    exact: bool = False

    def epigraph(self, n_ue: int) -> int:
        """The size of ``t``: one per UE."""
        return n_ue

    def parameters(self, n_ue: int, n_tangents: int) -> dict[str, cp.Parameter]:
        """The tangents' intercepts and slopes ``(J, K)``."""
        return {
            "tan_a": cp.Parameter((n_tangents, n_ue), name="tan_a"),
            "tan_b": cp.Parameter((n_tangents, n_ue), nonneg=True, name="tan_b"),
        }

    def rows(self, c: cp.Variable, t: cp.Variable, p: dict[str, cp.Parameter]) -> list[Any]:
        """``t_k <= a_jk + b_jk c_k`` for every tangent."""
        return [t[None, :] <= p["tan_a"] + cp.multiply(p["tan_b"], c[None, :])]

    def fill(self, p: dict[str, cp.Parameter], lo: NDArray[np.float64],
             hi: NDArray[np.float64], n_tangents: int) -> None:  # fmt: skip
        """The tangents at points spread over ``[lo, hi]`` (the range of each ``c_k``)."""
        p["tan_a"].value, p["tan_b"].value = self.tangents(lo, hi, n_tangents)

    def start(self, c0: NDArray[np.float64], p: dict[str, cp.Parameter]) -> NDArray[np.float64]:
        """``t`` of a start whose capacities are ``c0``."""
        return np.min(p["tan_a"].value + p["tan_b"].value * c0[None, :], axis=0)

    def tangents(
        self, lo: NDArray[np.float64], hi: NDArray[np.float64], n_tangents: int
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Intercepts and slopes ``(J, K)`` of tangents of ``log10`` at geometric points.

        The tangent at ``p`` is ``log10 p + (c - p) / (p ln 10) = a + b c`` with
        ``a = log10 p - 1 / ln 10``, ``b = 1 / (p ln 10)``; points
        ``p_j = lo (hi / lo)^(j / (J - 1))``, ``j = 0 .. J-1``.
        """
        j = np.arange(n_tangents)[:, None] / max(n_tangents - 1, 1)
        p = lo[None, :] * (hi / lo)[None, :] ** j
        return np.log10(p) - 1.0 / math.log(10.0), 1.0 / (p * math.log(10.0))


@dataclass(frozen=True)
class MaxMinMILP:
    """Max-min fairness ``max min_k c_k``: ``max t`` subject to ``t <= c_k`` (exact).

    Attributes
    ----------
    name : str
        Key of :data:`trajopt.problem.objectives.OBJECTIVES`.
    per_step : str
        The per-step objective whose DP trajectory starts it.
    exact : bool
        True: the MILP's optimum is the objective's.
    """

    name: str
    per_step: str
    exact: bool = True

    def epigraph(self, n_ue: int) -> int:
        """The size of ``t``: one."""
        return 1

    def parameters(self, n_ue: int, n_tangents: int) -> dict[str, cp.Parameter]:
        """None besides the rates."""
        return {}

    def rows(self, c: cp.Variable, t: cp.Variable, p: dict[str, cp.Parameter]) -> list[Any]:
        """``t <= c_k`` for every UE."""
        return [t[0] <= c]

    def fill(self, p: dict[str, cp.Parameter], lo: NDArray[np.float64],
             hi: NDArray[np.float64], n_tangents: int) -> None:  # fmt: skip
        """Nothing to fill."""

    def start(self, c0: NDArray[np.float64], p: dict[str, cp.Parameter]) -> NDArray[np.float64]:
        """``t = min_k c0_k``."""
        return np.array([float(c0.min())])


CapacityMILP = LongtermMILP | MaxMinMILP

#: The objectives of the capacities the MIP holds, by name: what it maximises instead of
#: ``w^T x``. ``maxmin`` is the registered objective; ``pf_longterm`` is asked for with the
#: method's ``longterm=`` option (:data:`LONGTERM_MILP`).
CAPACITY_MILP: dict[str, CapacityMILP] = {
    "maxmin": MaxMinMILP("maxmin", "pf"),
    "pf_longterm": LongtermMILP("pf_longterm", "pf"),
}
#: Long-term objectives the MIP's ``longterm=`` option takes.
LONGTERM_MILP: dict[str, LongtermMILP] = {
    k: v for k, v in CAPACITY_MILP.items() if isinstance(v, LongtermMILP)
}


# ---------------------------------------------------------------------------- the shape
@dataclass(frozen=True)
class MIPSpec:
    """Which rows and objective an :class:`ArcMIP` carries (its shape, the cache key).

    Attributes
    ----------
    floor_ues : tuple of int
        The UE of each QoS row.
    n_resources : int
        Budget rows.
    capacity : str or None
        Key of :data:`CAPACITY_MILP`, or None for the per-step objective.
    n_tangents : int
    n_ue : int
        K (shapes the rate parameters when ``floor_ues`` or ``capacity``).
    """

    floor_ues: tuple[int, ...] = ()
    n_resources: int = 0
    capacity: str | None = None
    n_tangents: int = 0
    n_ue: int = 0

    @classmethod
    def of(
        cls, side: MIPSide, n_ue: int, capacity: str | None = None, n_tangents: int = 0
    ) -> MIPSpec:
        """The shape of the programme of ``side`` for ``n_ue`` UEs, maximising the capacity
        objective ``capacity`` (None: the per-step one), tangents where it takes them."""
        lt = capacity is not None and isinstance(CAPACITY_MILP[capacity], LongtermMILP)
        return cls(
            floor_ues=tuple(int(k) for k in side.floor_ues),
            n_resources=len(side.resources),
            capacity=capacity,
            n_tangents=n_tangents if lt else 0,
            n_ue=n_ue if (capacity is not None or side.floors) else 0,
        )

    @property
    def network(self) -> bool:
        """True for the pure flow problem (totally unimodular, integral LP relaxation)."""
        return not (self.floor_ues or self.n_resources or self.capacity)


# ---------------------------------------------------------------------------- model
class ArcMIP:
    """The arc MIP of one :class:`ArcSet` and :class:`MIPSpec`, and its LP relaxation.

    Parameters
    ----------
    arcs
        The pruned time-expanded graph (at least one arc).
    spec
        Which rows and objective to build.

    Attributes
    ----------
    lock : threading.Lock
        Held by :func:`run_mip` from filling the parameters to reading the solution.
    mip, lp : cvxpy.Problem
        The MIP (``x`` boolean) and its relaxation (``0 <= x <= 1``), sharing parameters.
    x, x_lp : cvxpy.Variable (E,)
    v : cvxpy.Variable (G,) or None
        Visit counts ``V x`` (when QoS or capacity rows need them), MIP side.
    c, t : cvxpy.Variable or None
        Per-UE capacities and the epigraph variables of a capacity objective, MIP side.
    reward : Parameter (E,)
        ``w - max(w) <= 0`` or the reduced costs (per-step objective); ``reward_offset`` :
        Parameter () such that ``reward @ x + reward_offset = w @ x`` on every path.
    qos_rates : Parameter (U, G) or None
        ``R^T / N`` rows of the QoS UEs; ``qos`` : Parameter (U,) their floors.
    cost : Parameter (R, E) or None
        What each arc spends of each resource; ``budget`` : Parameter (R,) the budgets.
    rates : Parameter (K, G) or None
        ``R^T / N`` (capacity objective); ``params``: the objective's own (tangents).
    """

    def __init__(self, arcs: ArcSet, spec: MIPSpec) -> None:
        self.arcs, self.spec = arcs, spec
        self.lock = threading.Lock()
        e, g_n = arcs.n_arcs, arcs.n_nodes
        self.reward = cp.Parameter(e, nonpos=True, name="reward")
        self.reward_offset = cp.Parameter(name="reward_offset")
        u, r = len(spec.floor_ues), spec.n_resources
        self.qos_rates = cp.Parameter((u, g_n), name="qos_rates") if u else None
        self.qos = cp.Parameter(u, nonneg=True, name="qos") if u else None
        self.cost = cp.Parameter((r, e), name="cost") if r else None
        self.budget = cp.Parameter(r, name="budget") if r else None
        k = spec.n_ue
        self.objective = None if spec.capacity is None else CAPACITY_MILP[spec.capacity]
        obj = self.objective
        self.rates = cp.Parameter((k, g_n), nonneg=True, name="rates") if obj else None
        self.params = obj.parameters(k, spec.n_tangents) if obj else {}
        m = obj.epigraph(k) if obj else 0

        self.x = cp.Variable(e, boolean=True, name="x")
        self.x_lp = cp.Variable(e, bounds=[0, 1], name="x_lp")
        self.c = cp.Variable(k, name="c") if obj else None
        self.t = cp.Variable(m, name="t") if obj else None
        c_lp = cp.Variable(k, name="c_lp") if obj else None
        t_lp = cp.Variable(m, name="t_lp") if obj else None
        self.mip, self.v = self._problem(self.x, self.c, self.t)
        self.lp, _ = self._problem(self.x_lp, c_lp, t_lp)

    @property
    def tan_a(self) -> cp.Parameter | None:
        """The tangents' intercepts (long-term objective), else None."""
        return self.params.get("tan_a")

    @property
    def tan_b(self) -> cp.Parameter | None:
        """The tangents' slopes (long-term objective), else None."""
        return self.params.get("tan_b")

    def _problem(
        self, x: cp.Variable, c: cp.Variable | None, t: cp.Variable | None
    ) -> tuple[cp.Problem, cp.Variable | None]:
        """One vectorised expression per constraint family (none per step or per node).

        Returns the problem and its visit-count variable (None when not needed).
        """
        a = self.arcs
        cons = [a.incidence @ x == a.rhs]
        visits: cp.Expression = a.visits @ x  # (G,): intervals spent at each node
        v = None
        if self.qos_rates is not None or self.rates is not None:
            # An explicit (G,) variable keeps the rate rows at G nonzeros instead of E
            # (CVXPY would otherwise expand R^T V into a dense (K, E) block).
            v = cp.Variable(a.n_nodes, name="visits")
            cons.append(v == visits)
            visits = v
        if self.qos_rates is not None:
            cons.append(self.qos_rates @ visits >= self.qos)
        if self.cost is not None:
            cons.append(self.cost @ x <= self.budget)
        if self.objective is not None and c is not None and t is not None:
            cons.append(c == self.rates @ visits)
            cons += self.objective.rows(c, t, self.params)
            return cp.Problem(cp.Maximize(cp.sum(t)), cons), v
        return cp.Problem(cp.Maximize(self.reward @ x + self.reward_offset), cons), v

    def set_data(
        self,
        rewards: NDArray[np.float64],
        rates: NDArray[np.float64],
        side: MIPSide,
        *,
        potentials: bool = False,
    ) -> None:
        """Fill the parameters.

        Parameters
        ----------
        rewards : (G,)
            Per-step objective at each node.
        rates : (G, K) [bps/Hz]
            Exact rates at each node.
        side
            Floors, budgets and move rewards (of the spec's shape).
        potentials
            Pass the rewards as reduced costs against the Bellman values of the arc graph
            (:meth:`ArcSet.longest`: a dual warm start), else shifted by their maximum.

        Notes
        -----
        The objective is passed in an equivalent form that every start -> destination
        path scores identically. Along a path the potentials telescope:
        ``sum_e w_e = sum_e (w_e + J_{i+1}(head) - J_i(tail)) + J_0(start) - J_N(dest)``,
        so with the Bellman values the arc rewards become reduced costs, ``<= 0`` by
        Bellman optimality and 0 on the optimal arcs, plus the constant ``J_0``.
        Without potentials, every path having exactly N arcs, all rewards are shifted
        by ``max(w)``. Either way ``w <= 0``, so the slack basis is dual feasible and
        HiGHS's dual simplex starts there (on the paper grid: ~20x fewer iterations
        than the raw rewards; the potentials cut the MIP's root solve a further
        ~5-30x, most at N = 60). On the free grid the Bellman values are the DP's
        value function, bit for bit (a maximum picks one of its inputs).
        """
        a, n = self.arcs, self.arcs.n_steps
        w = side.arc_rewards(a, rewards)
        if potentials:
            _, pot = a.longest(w, forward=False)
            assert pot is not None
            red = w + pot[a.step + 1, a.head] - pot[a.step, a.tail]
            offset = float(pot[0, a.tail[0]] - pot[n, a.head[-1]]) if a.n_arcs else 0.0
        else:
            top = float(w.max())
            red, offset = w - top, n * top
        # Clamp the rounding of the Bellman identity to the sign the parameter has.
        self.reward.value = np.minimum(red, 0.0)
        self.reward_offset.value = offset
        if self.qos_rates is not None and self.qos is not None:
            self.qos_rates.value = rates[:, side.floor_ues].T / n
            self.qos.value = side.floor_values
        if self.cost is not None and self.budget is not None:
            self.cost.value = np.stack([r.cost[a.action] for r in side.resources])
            self.budget.value = np.array([r.budget for r in side.resources]) * (1 + FEAS_RTOL)
        if self.rates is not None and self.objective is not None:
            used = np.unique(a.tail)
            lo, hi = rates[used].min(axis=0), rates[used].max(axis=0)
            self.rates.value = rates.T / n
            self.objective.fill(self.params, lo, hi, self.spec.n_tangents)

    def start_values(
        self, path: NDArray[np.intp], rates: NDArray[np.float64]
    ) -> dict[cp.Variable, NDArray[np.float64]] | None:
        """A complete MIP start ``{variable: value}`` for a node path, or None if pruned."""
        x0 = self.arcs.indicator(path)
        if x0 is None:
            return None
        start: dict[cp.Variable, NDArray[np.float64]] = {self.x: x0}
        if self.v is not None:
            start[self.v] = np.bincount(path[: self.arcs.n_steps], minlength=self.arcs.n_nodes)
        if self.c is not None and self.t is not None and self.objective is not None:
            c0 = rates[path[: self.arcs.n_steps]].mean(axis=0)
            start[self.c], start[self.t] = c0, self.objective.start(c0, self.params)
        return start


@cached(8, "an arc MIP is large; a request and its diagnosis's re-solves reuse a few")
def formulation_for(
    grid_key: tuple[float, float, float, float],
    n_steps: int,
    start: int,
    destination: int,
    cut: GridCut,
    spec: MIPSpec,
    keep: bytes | None = None,
) -> ArcMIP | None:
    """Build (once; cached on the shape) the :class:`ArcMIP`, or None without a feasible path.

    Parameters
    ----------
    grid_key
        ``(lo, hi, spacing, max_step)`` of the :class:`Grid`.
    n_steps, start, destination, cut
        As in :meth:`ArcSet.build`.
    spec
        The rows and the objective.
    keep
        ``np.packbits`` of the arcs of :func:`arcs_for` to keep (the Lagrangian
        elimination of :mod:`~trajopt.formulations.mip_prune`); None: all.
    """
    arcs = arcs_for(grid_key, n_steps, start, destination, cut)
    if keep is not None:
        mask = np.unpackbits(np.frombuffer(keep, dtype=np.uint8), count=arcs.n_arcs)
        arcs = arcs.subset(Grid(*grid_key), mask.astype(bool))
    return ArcMIP(arcs, spec) if arcs.n_arcs else None


@cached(8, "keyed as formulation_for, which builds on it")
def arcs_for(
    grid_key: tuple[float, float, float, float],
    n_steps: int,
    start: int,
    destination: int,
    cut: GridCut,
) -> ArcSet:
    """The pruned :class:`ArcSet` (cached; read-only arrays), as :func:`formulation_for` keys it.

    Cheap next to the :class:`ArcMIP` (milliseconds at paper scale): the checks made
    before any solve read it without building the CVXPY problem.
    """
    return ArcSet.build(Grid(*grid_key), n_steps, start, destination, cut)
