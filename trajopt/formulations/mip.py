r"""Mixed-integer formulation of the grid problem on the time-expanded graph (CVXPY).

The MIP sees exactly the DP's grid, moves and per-node rewards
(:class:`trajopt.formulations.grid.GridProblem`). Its variables are the arcs of
the time-expanded graph: ``x_e \in \{0, 1\}`` for the arc ``e`` from waypoint
``(i, g)`` to ``(i + 1, h)``, ``h`` reached from grid node ``g`` by one of the
admissible moves. Arcs that cannot lie on a start -> destination path of ``N``
steps (not reachable forward from the start in ``i`` steps, or not able to reach
the destination in the remaining ``N - i - 1``) are pruned before anything is built.

With ``D`` the sparse node-arc incidence of the surviving waypoints
(``+1`` where an arc leaves, ``-1`` where it enters) and ``V`` the sparse
``(G, E)`` visit matrix (``V[g, e] = 1`` when arc ``e`` leaves grid node ``g``,
so ``V x`` counts the intervals spent at each node):

.. math::
    \max_x \; w^\top x \quad \text{s.t.} \quad D x = b, \; x \in \{0, 1\}^E,

``w_e = C(\text{tail}(e))`` (interval ``i`` is spent at ``r_i``) and ``b`` is
``+1`` at ``(0, \text{start})``, ``-1`` at ``(N, \text{destination})``, 0
elsewhere. That is a longest-path flow: ``D`` is totally unimodular and the LP
relaxation is integral. Side constraints, each one vectorised expression:

* QoS: ``c_k = (1/N) (R^\top V x)_k \ge q_k`` for chosen UEs ``k`` (``R (G, K)``
  the exact rates at the nodes);
* no-fly nodes: their waypoints (and the arcs touching them) are removed from the graph;
* energy: ``\ell^\top x \le L`` (``\ell_e`` the length of the move, m);
* hover budget: ``h^\top x \le H`` (``h_e = 1`` for a hover arc);
* long-term PF, ``\max \sum_k \log_{10} c_k``: ``\max \sum_k t_k`` with
  ``t_k \le a_{jk} + b_{jk} c_k`` for ``J`` tangents of ``log10`` at points
  ``c^{(j)}_k`` spread geometrically over the range ``[min_g R_{gk}, max_g R_{gk}]``
  that ``c_k`` can take. Tangents of a concave function lie above it, so the
  MILP's value bounds the true optimum from above; the exact value of the path it
  returns bounds it from below, and the difference is the approximation gap.

The rewards reach the solver as reduced costs ``w_e + J_{i+1}(head) - J_i(tail) <= 0``
with the DP's value function ``J`` as potentials (or shifted by ``max w`` without the
DP): every path scores the same up to a constant, and HiGHS's dual simplex starts
dual feasible (see :meth:`ArcMIP.set_data`).

Rewards, rates, tangents and budgets are :class:`cvxpy.Parameter` objects, so one
built :class:`ArcMIP` is re-solved for other objectives, networks (with the same
number of UEs) or budget values of the same shape; :func:`formulation_for` caches
the built ones.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import cvxpy as cp
import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import TrajoptError, lookup
from trajopt.formulations.grid import Grid, GridProblem
from trajopt.objectives import LONGTERM_OBJECTIVES, OBJECTIVES
from trajopt.problem import Problem
from trajopt.result import Solution
from trajopt.solvers.cvxpy_backend import BackendResult, get_mip_solver, solve_cvxpy
from trajopt.solvers.dp import bellman
from trajopt.status import SOLUTION_PRESENT, Status

__all__ = [
    "LONGTERM_MILP",
    "ArcMIP",
    "ArcSet",
    "MIPSpec",
    "SideConstraints",
    "formulation_for",
    "run_mip",
]

_INTEGRAL_TOL = 1e-6
_FEAS_RTOL = 1e-9


# ---------------------------------------------------------------------------- graph
@dataclass(frozen=True, eq=False)
class ArcSet:
    """The arcs of the time-expanded grid that lie on a start -> destination path.

    Attributes
    ----------
    n_steps : int
        N.
    n_nodes : int
        G, nodes of the grid.
    n_full : int
        Arcs of the unpruned time-expanded graph (moves that stay on the grid).
    step, tail, head, action : (E,) int
        Arc ``e`` goes from waypoint ``(step[e], tail[e])`` to ``(step[e] + 1, head[e])``
        by ``grid.actions[action[e]]``. Sorted by step.
    length : (E,) [m]
        Length of each move.
    hover : (E,) bool
        Whether the move is the hover.
    incidence : (V, E) sparse
        ``D``: +1 where an arc leaves a waypoint, -1 where it enters one (V alive waypoints).
    rhs : (V,)
        ``b``: +1 at the start waypoint, -1 at the destination waypoint.
    visits : (G, E) sparse
        ``V[g, e] = 1`` if arc ``e`` leaves grid node ``g``.
    """

    n_steps: int
    n_nodes: int
    n_full: int
    step: NDArray[np.intp]
    tail: NDArray[np.intp]
    head: NDArray[np.intp]
    action: NDArray[np.intp]
    length: NDArray[np.float64]
    hover: NDArray[np.bool_]
    incidence: sp.csr_matrix
    rhs: NDArray[np.float64]
    visits: sp.csr_matrix
    _keys: NDArray[np.int64] = field(repr=False, default_factory=lambda: np.zeros(0, np.int64))
    _order: NDArray[np.intp] = field(repr=False, default_factory=lambda: np.zeros(0, np.intp))

    @property
    def n_arcs(self) -> int:
        """E."""
        return int(self.step.shape[0])

    @classmethod
    def build(
        cls,
        grid: Grid,
        n_steps: int,
        start: int,
        destination: int,
        forbidden: Sequence[int] | None = None,
    ) -> ArcSet:
        """Prune the time-expanded graph to the arcs on some feasible path.

        Parameters
        ----------
        grid
            The DP's grid (nodes and moves).
        n_steps
            N.
        start, destination
            Node indices.
        forbidden
            Nodes no waypoint may occupy (no-fly cells).

        Notes
        -----
        Forward reachability ``F_{i+1} = nb(F_i)`` from ``F_0 = {start}`` and backward
        ``B_i = {g : nb(g) \\cap B_{i+1} \\ne \\emptyset}`` from ``B_N = {destination}``,
        both restricted to allowed nodes, vectorised over nodes (one gather per step);
        an arc survives iff its tail is in ``F_i \\cap B_i`` and its head in
        ``F_{i+1} \\cap B_{i+1}``. The result may have no arc (no feasible path).
        """
        g_n, n = grid.n_nodes, int(n_steps)
        nb = grid.neighbours  # (G, A), G = off the grid
        allowed = np.ones(g_n + 1, dtype=bool)
        allowed[g_n] = False
        if forbidden is not None and len(forbidden):
            allowed[np.asarray(forbidden, dtype=np.intp)] = False
        fwd = np.zeros((n + 1, g_n + 1), dtype=bool)
        fwd[0, start] = allowed[start]
        for i in range(n):
            fwd[i + 1, nb[fwd[i, :g_n]].ravel()] = True
            fwd[i + 1] &= allowed
        bwd = np.zeros((n + 1, g_n + 1), dtype=bool)
        bwd[n, destination] = allowed[destination]
        for i in range(n - 1, -1, -1):
            bwd[i, :g_n] = bwd[i + 1][nb].any(axis=1) & allowed[:g_n]
        alive = fwd & bwd  # (N+1, G+1), column G always False
        mask = alive[:n, :g_n, None] & alive[1:, :][:, nb]  # (N, G, A)
        step, tail, action = np.nonzero(mask)
        head = nb[tail, action]
        e = step.shape[0]
        moves = grid.actions[action]
        length = grid.spacing * np.hypot(moves[:, 0], moves[:, 1])
        hover = np.all(moves == 0, axis=1)
        # Compact numbering of the alive waypoints (i, g).
        vid = np.full((n + 1) * (g_n + 1), -1, dtype=np.intp)
        flat_alive = np.flatnonzero(alive.ravel())
        vid[flat_alive] = np.arange(flat_alive.size)
        t_id = vid[step * (g_n + 1) + tail]
        h_id = vid[(step + 1) * (g_n + 1) + head]
        cols = np.arange(e)
        incidence = sp.csr_matrix(
            (
                np.concatenate([np.ones(e), -np.ones(e)]),
                (np.concatenate([t_id, h_id]), np.concatenate([cols, cols])),
            ),
            shape=(flat_alive.size, e),
        )
        rhs = np.zeros(flat_alive.size)
        if e:
            rhs[vid[start]] = 1.0
            rhs[vid[n * (g_n + 1) + destination]] = -1.0
        visits = sp.csr_matrix((np.ones(e), (tail, cols)), shape=(g_n, e))
        n_full = int(n * np.count_nonzero(nb < g_n))
        keys = cls._key(step, tail, head, g_n)
        order = np.argsort(keys, kind="stable")
        arrays = (step, tail, head, action, length, hover, rhs, keys, order)
        for arr in arrays:
            arr.setflags(write=False)
        return cls(n, g_n, n_full, *arrays[:6], incidence, rhs, visits, keys[order], order)

    @staticmethod
    def _key(
        step: NDArray[np.intp], tail: NDArray[np.intp], head: NDArray[np.intp], g_n: int
    ) -> NDArray[np.int64]:
        return (step.astype(np.int64) * (g_n + 1) + tail) * (g_n + 1) + head

    def indicator(self, path: ArrayLike) -> NDArray[np.float64] | None:
        """``x`` of a node path ``(N+1,)``, or None if one of its arcs was pruned."""
        p = np.asarray(path, dtype=np.intp)
        want = self._key(np.arange(self.n_steps), p[:-1], p[1:], self.n_nodes)
        pos = np.searchsorted(self._keys, want)
        if np.any(pos >= self._keys.size) or not np.array_equal(self._keys[pos], want):
            return None
        x = np.zeros(self.n_arcs)
        x[self._order[pos]] = 1.0
        return x

    def path_of(self, x: ArrayLike) -> NDArray[np.intp] | None:
        """Node path ``(N+1,)`` of a 0/1 arc vector, or None if ``x`` is not one path."""
        chosen = np.flatnonzero(np.asarray(x, dtype=float) > 0.5)
        if chosen.size != self.n_steps or not np.array_equal(
            self.step[chosen], np.arange(self.n_steps)
        ):
            return None
        tails, heads = self.tail[chosen], self.head[chosen]
        if not np.array_equal(tails[1:], heads[:-1]):
            return None
        return np.concatenate([tails, heads[-1:]])


# ---------------------------------------------------------------------------- long-term
@dataclass(frozen=True)
class LongtermMILP:
    """A concave long-term objective ``sum_k f(c_k)`` and its tangent outer approximation.

    Attributes
    ----------
    name : str
        Key of :data:`trajopt.objectives.LONGTERM_OBJECTIVES`.
    per_step : str
        The per-step objective whose DP trajectory it is compared with.
    """

    name: str
    per_step: str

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


#: Long-term objectives the MIP handles, keyed by the name given to ``longterm=``.
LONGTERM_MILP: dict[str, LongtermMILP] = {"pf_longterm": LongtermMILP("pf_longterm", "pf")}


# ---------------------------------------------------------------------------- options
@dataclass(frozen=True)
class SideConstraints:
    """Validated side constraints of one solve.

    Attributes
    ----------
    min_rate : tuple of (int, float)
        ``(ue, q)`` pairs: ``c_ue >= q`` [bps/Hz], sorted by UE.
    no_fly : tuple of int
        Grid nodes no waypoint may occupy, sorted.
    max_path_length : float [m] or None
    max_hover_steps : int or None
    """

    min_rate: tuple[tuple[int, float], ...] = ()
    no_fly: tuple[int, ...] = ()
    max_path_length: float | None = None
    max_hover_steps: int | None = None

    @classmethod
    def parse(
        cls,
        grid: Grid,
        n_ue: int,
        *,
        min_rate: Mapping[int, float] | None = None,
        no_fly: Sequence[ArrayLike] | None = None,
        max_path_length: float | None = None,
        max_hover_steps: int | None = None,
    ) -> SideConstraints:
        """Check the user's options; bad input raises :class:`TrajoptError` naming the field."""
        rates: list[tuple[int, float]] = []
        if min_rate is not None:
            if not isinstance(min_rate, Mapping):
                raise TrajoptError(
                    "min_rate must be a mapping {ue_index: bps_per_hz}; "
                    f"got {type(min_rate).__name__}"
                )
            for key, q in min_rate.items():
                # JSON objects (a scenario file, ``--set``) can only have string keys.
                k = int(key) if isinstance(key, str) and key.strip().isdigit() else key
                if (
                    isinstance(k, bool)
                    or not isinstance(k, int | np.integer)
                    or not (0 <= k < n_ue)
                ):
                    raise TrajoptError(
                        f"min_rate keys must be UE indices in [0, {n_ue - 1}]; got {key!r}"
                    )
                if isinstance(q, bool) or not isinstance(q, int | float | np.number):
                    raise TrajoptError(f"min_rate[{k}] must be a number of bps/Hz; got {q!r}")
                if not (math.isfinite(q) and q >= 0):
                    raise TrajoptError(
                        f"min_rate[{k}] must be a finite rate >= 0 bps/Hz; got {q!r}"
                    )
                rates.append((int(k), float(q)))
        cells: list[int] = []
        if no_fly is not None:
            if isinstance(no_fly, str | bytes) or not isinstance(no_fly, Sequence | np.ndarray):
                raise TrajoptError("no_fly must be a list of [x, y] grid nodes (metres)")
            for i, pt in enumerate(no_fly):
                if np.shape(pt) != (2,):
                    raise TrajoptError(f"no_fly[{i}] must be one [x, y] pair (metres); got {pt!r}")
                try:
                    xy = np.asarray(pt, dtype=float)
                except (TypeError, ValueError):
                    raise TrajoptError(
                        f"no_fly[{i}] must be numbers (metres); got {pt!r}"
                    ) from None
                if not np.all(np.isfinite(xy)):
                    raise TrajoptError(f"no_fly[{i}] must be finite (metres); got {pt!r}")
                cells.append(grid.index_of(xy, f"no_fly[{i}]"))
        length = None
        if max_path_length is not None:
            ok = not isinstance(max_path_length, bool) and isinstance(
                max_path_length, int | float | np.number
            )
            if not (ok and math.isfinite(max_path_length) and max_path_length >= 0):
                raise TrajoptError(
                    f"max_path_length must be a finite length >= 0 m; got {max_path_length!r}"
                )
            length = float(max_path_length)
        hover = None
        if max_hover_steps is not None:
            if (
                isinstance(max_hover_steps, bool)
                or not isinstance(max_hover_steps, int | np.integer)
                or max_hover_steps < 0
            ):
                raise TrajoptError(
                    f"max_hover_steps must be a whole number >= 0; got {max_hover_steps!r}"
                )
            hover = int(max_hover_steps)
        return cls(tuple(sorted(rates)), tuple(sorted(set(cells))), length, hover)

    @property
    def any(self) -> bool:
        """Whether any constraint beyond the flow is present."""
        return bool(
            self.min_rate
            or self.no_fly
            or self.max_path_length is not None
            or self.max_hover_steps is not None
        )

    def violations(
        self, path: NDArray[np.intp], arcs: ArcSet, rates: NDArray[np.float64], grid: Grid
    ) -> list[str]:
        """Names of the constraints a node path breaks (checked exactly, for the MIP start)."""
        out = []
        n = arcs.n_steps
        if self.no_fly and np.isin(path, self.no_fly).any():
            out.append("no_fly")
        if self.min_rate:
            c = rates[path[:n]].mean(axis=0)
            if any(c[k] < q * (1 - _FEAS_RTOL) for k, q in self.min_rate):
                out.append("min_rate")
        moves = np.diff(grid.nodes[path], axis=0)
        if self.max_path_length is not None:
            if np.hypot(moves[:, 0], moves[:, 1]).sum() > self.max_path_length * (1 + _FEAS_RTOL):
                out.append("max_path_length")
        if self.max_hover_steps is not None:
            if np.count_nonzero(np.all(moves == 0, axis=1)) > self.max_hover_steps:
                out.append("max_hover_steps")
        return out


@dataclass(frozen=True)
class MIPSpec:
    """Which constraint families and objective an :class:`ArcMIP` carries (its shape).

    Attributes
    ----------
    min_rate_ues : tuple of int
        UEs with a QoS constraint.
    path_length, hover : bool
        Whether the energy and hover budgets are present.
    longterm : str or None
        Key of :data:`LONGTERM_MILP`, or None for the per-step objective.
    n_tangents : int
    n_ue : int
        K (shapes the rate parameters when ``min_rate_ues`` or ``longterm``).
    """

    min_rate_ues: tuple[int, ...] = ()
    path_length: bool = False
    hover: bool = False
    longterm: str | None = None
    n_tangents: int = 0
    n_ue: int = 0

    @property
    def network(self) -> bool:
        """True for the pure flow problem (totally unimodular, integral LP relaxation)."""
        return not (self.min_rate_ues or self.path_length or self.hover or self.longterm)


# ---------------------------------------------------------------------------- model
class ArcMIP:
    """The arc MIP of one :class:`ArcSet` and :class:`MIPSpec`, and its LP relaxation.

    Parameters
    ----------
    arcs
        The pruned time-expanded graph (at least one arc).
    spec
        Which constraint families and objective to build.

    Attributes
    ----------
    lock : threading.Lock
        Held by :func:`run_mip` from filling the parameters to reading the solution.
    mip, lp : cvxpy.Problem
        The MIP (``x`` boolean) and its relaxation (``0 <= x <= 1``), sharing parameters.
    x, x_lp : cvxpy.Variable (E,)
    v : cvxpy.Variable (G,) or None
        Visit counts ``V x`` (when QoS or long-term rows need them), MIP side.
    c, t : cvxpy.Variable (K,) or None
        Per-UE capacities and their log10 epigraph variables (long-term only), MIP side.
    reward : Parameter (E,)
        ``w - max(w) <= 0`` (per-step objective, shifted); ``reward_offset`` : Parameter ()
        ``N max(w)``, so that ``reward @ x + reward_offset = w @ x`` on every path.
    qos_rates : Parameter (U, G) or None
        ``R^T / N`` rows of the QoS UEs; ``qos`` : Parameter (U,) their ``q``.
    length_budget, hover_budget : Parameter () or None
    rates : Parameter (K, G) or None
        ``R^T / N`` (long-term); ``tan_a``, ``tan_b`` : Parameter (J, K) the tangents.
    """

    def __init__(self, arcs: ArcSet, spec: MIPSpec) -> None:
        self.arcs, self.spec = arcs, spec
        self.lock = threading.Lock()
        e, g_n = arcs.n_arcs, arcs.n_nodes
        self.reward = cp.Parameter(e, nonpos=True, name="reward")
        self.reward_offset = cp.Parameter(name="reward_offset")
        u = len(spec.min_rate_ues)
        self.qos_rates = cp.Parameter((u, g_n), name="qos_rates") if u else None
        self.qos = cp.Parameter(u, nonneg=True, name="qos") if u else None
        self.length_budget = cp.Parameter(nonneg=True, name="L") if spec.path_length else None
        self.hover_budget = cp.Parameter(nonneg=True, name="H") if spec.hover else None
        k, j = spec.n_ue, spec.n_tangents
        lt = spec.longterm is not None
        self.rates = cp.Parameter((k, g_n), nonneg=True, name="rates") if lt else None
        self.tan_a = cp.Parameter((j, k), name="tan_a") if lt else None
        self.tan_b = cp.Parameter((j, k), nonneg=True, name="tan_b") if lt else None

        self.x = cp.Variable(e, boolean=True, name="x")
        self.x_lp = cp.Variable(e, bounds=[0, 1], name="x_lp")
        self.c = cp.Variable(k, name="c") if lt else None
        self.t = cp.Variable(k, name="t") if lt else None
        c_lp = cp.Variable(k, name="c_lp") if lt else None
        t_lp = cp.Variable(k, name="t_lp") if lt else None
        self.mip, self.v = self._problem(self.x, self.c, self.t)
        self.lp, _ = self._problem(self.x_lp, c_lp, t_lp)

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
        if self.length_budget is not None:
            cons.append(a.length @ x <= self.length_budget)
        if self.hover_budget is not None:
            cons.append(a.hover.astype(float) @ x <= self.hover_budget)
        if c is not None and t is not None:
            cons.append(c == self.rates @ visits)
            cons.append(t[None, :] <= self.tan_a + cp.multiply(self.tan_b, c[None, :]))
            return cp.Problem(cp.Maximize(cp.sum(t)), cons), v
        return cp.Problem(cp.Maximize(self.reward @ x + self.reward_offset), cons), v

    def set_data(
        self,
        rewards: NDArray[np.float64],
        rates: NDArray[np.float64],
        side: SideConstraints,
        potentials: NDArray[np.float64] | None = None,
    ) -> None:
        """Fill the parameters.

        Parameters
        ----------
        rewards : (G,)
            Per-step objective at each node.
        rates : (G, K) [bps/Hz]
            Exact rates at each node.
        side
            Budgets and QoS levels (their UEs must match the spec).
        potentials : (N+1, G), optional
            Node potentials ``J_i(g)``, finite on every waypoint of the pruned graph
            (the DP's value function: a dual warm start).

        Notes
        -----
        The objective is passed in an equivalent form that every start -> destination
        path scores identically. Along a path the potentials telescope:
        ``sum_e w_e = sum_e (w_e + J_{i+1}(head) - J_i(tail)) + J_0(start) - J_N(dest)``,
        so with the DP's values the arc rewards become reduced costs, ``<= 0`` by
        Bellman optimality and 0 on the DP's optimal arcs, plus the constant ``J_0``.
        Without potentials, every path having exactly N arcs, all rewards are shifted
        by ``max(w)``. Either way ``w <= 0``, so the slack basis is dual feasible and
        HiGHS's dual simplex starts there (on the paper grid: ~20x fewer iterations
        than the raw rewards; the potentials cut the MIP's root solve a further
        ~5-30x, most at N = 60).
        """
        a, n = self.arcs, self.arcs.n_steps
        w = np.asarray(rewards, dtype=float)[a.tail]
        if potentials is not None:
            pot = np.asarray(potentials, dtype=float)
            red = w + pot[a.step + 1, a.head] - pot[a.step, a.tail]
            offset = float(pot[0, a.tail[0]] - pot[n, a.head[-1]]) if a.n_arcs else 0.0
        else:
            top = float(w.max())
            red, offset = w - top, n * top
        # Clamp the rounding (~1e-13) of the Bellman identity to the sign the parameter has.
        self.reward.value = np.minimum(red, 0.0)
        self.reward_offset.value = offset
        if self.qos_rates is not None and self.qos is not None:
            ues = [k for k, _ in side.min_rate]
            self.qos_rates.value = rates[:, ues].T / n
            self.qos.value = np.array([q for _, q in side.min_rate])
        if self.length_budget is not None and side.max_path_length is not None:
            self.length_budget.value = side.max_path_length * (1 + _FEAS_RTOL)
        if self.hover_budget is not None and side.max_hover_steps is not None:
            self.hover_budget.value = float(side.max_hover_steps)
        if self.rates is not None and self.tan_a is not None and self.tan_b is not None:
            spec = LONGTERM_MILP[str(self.spec.longterm)]
            used = np.unique(a.tail)
            lo, hi = rates[used].min(axis=0), rates[used].max(axis=0)
            self.rates.value = rates.T / n
            self.tan_a.value, self.tan_b.value = spec.tangents(lo, hi, self.spec.n_tangents)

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
        if self.c is not None and self.t is not None and self.tan_a is not None:
            c0 = rates[path[: self.arcs.n_steps]].mean(axis=0)
            t0 = np.min(self.tan_a.value + self.tan_b.value * c0[None, :], axis=0)
            start[self.c], start[self.t] = c0, t0
        return start


@lru_cache(maxsize=8)
def formulation_for(
    grid_key: tuple[float, float, float, float],
    n_steps: int,
    start: int,
    destination: int,
    no_fly: tuple[int, ...],
    spec: MIPSpec,
) -> ArcMIP | None:
    """Build (once; cached on the shape) the :class:`ArcMIP`, or None without a feasible path.

    Parameters
    ----------
    grid_key
        ``(lo, hi, spacing, max_step)`` of the :class:`Grid`.
    n_steps, start, destination, no_fly
        As in :meth:`ArcSet.build`.
    spec
        The constraint families and the objective.
    """
    arcs = ArcSet.build(Grid(*grid_key), n_steps, start, destination, no_fly)
    return ArcMIP(arcs, spec) if arcs.n_arcs else None


# ---------------------------------------------------------------------------- method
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
        :data:`trajopt.status.CVXPY_STATUS` (``INFEASIBLE`` also when pruning leaves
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
