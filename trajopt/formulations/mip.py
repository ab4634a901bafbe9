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
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass

import cvxpy as cp
import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import TrajoptError
from trajopt.formulations.arcs import ArcSet
from trajopt.formulations.grid import Grid
from trajopt.util.caches import cached

__all__ = [
    "FAMILIES",
    "FEAS_RTOL",
    "LONGTERM_MILP",
    "ArcMIP",
    "ArcSet",
    "MIPSpec",
    "SideConstraints",
    "arcs_for",
    "formulation_for",
]

#: The side-constraint families, by the name of their option.
FAMILIES: tuple[str, ...] = ("min_rate", "no_fly", "max_path_length", "max_hover_steps")

#: Relative slack with which a path is taken to satisfy a side constraint.
FEAS_RTOL = 1e-9


# ---------------------------------------------------------------------------- long-term
@dataclass(frozen=True)
class LongtermMILP:
    """A concave long-term objective ``sum_k f(c_k)`` and its tangent outer approximation.

    Attributes
    ----------
    name : str
        Key of :data:`trajopt.problem.objectives.LONGTERM_OBJECTIVES`.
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
    def families(self) -> tuple[str, ...]:
        """The families present (names of :data:`FAMILIES`, in that order)."""
        present = (
            bool(self.min_rate),
            bool(self.no_fly),
            self.max_path_length is not None,
            self.max_hover_steps is not None,
        )
        return tuple(f for f, on in zip(FAMILIES, present, strict=True) if on)

    def relaxed(
        self,
        drop: Collection[str],
        *,
        loose_length: float,
        loose_hover: int,
        keep_ues: Collection[int] | None = None,
    ) -> SideConstraints:
        """The same shape (same QoS UEs, same budgets present) with families made void.

        A dropped QoS target becomes 0 and a dropped budget ``loose_length`` /
        ``loose_hover`` (at least what any path uses), so an :class:`ArcMIP` built for
        ``self`` takes the result as new parameter values; a dropped ``no_fly`` is
        emptied (that one changes the arc set). ``keep_ues``: only these UEs keep
        their targets.
        """
        drop = set(drop)
        rates = tuple(
            (k, q if "min_rate" not in drop and (keep_ues is None or k in keep_ues) else 0.0)
            for k, q in self.min_rate
        )
        length = self.max_path_length
        if length is not None and "max_path_length" in drop:
            length = float(loose_length)
        hover = self.max_hover_steps
        if hover is not None and "max_hover_steps" in drop:
            hover = int(loose_hover)
        no_fly = () if "no_fly" in drop else self.no_fly
        return SideConstraints(rates, no_fly, length, hover)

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
            if any(c[k] < q * (1 - FEAS_RTOL) for k, q in self.min_rate):
                out.append("min_rate")
        moves = np.diff(grid.nodes[path], axis=0)
        if self.max_path_length is not None:
            if np.hypot(moves[:, 0], moves[:, 1]).sum() > self.max_path_length * (1 + FEAS_RTOL):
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

    @classmethod
    def of(
        cls, side: SideConstraints, n_ue: int, longterm: str | None = None, n_tangents: int = 0
    ) -> MIPSpec:
        """The shape of the programme of ``side`` for ``n_ue`` UEs, with the long-term
        objective ``longterm`` through ``n_tangents`` tangents (None: the per-step one)."""
        return cls(
            min_rate_ues=tuple(k for k, _ in side.min_rate),
            path_length=side.max_path_length is not None,
            hover=side.max_hover_steps is not None,
            longterm=longterm,
            n_tangents=n_tangents if longterm is not None else 0,
            n_ue=n_ue if (longterm is not None or side.min_rate) else 0,
        )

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
            self.length_budget.value = side.max_path_length * (1 + FEAS_RTOL)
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


@cached(8, "an arc MIP is large; a request and its diagnosis's re-solves reuse a few")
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
    arcs = arcs_for(grid_key, n_steps, start, destination, no_fly)
    return ArcMIP(arcs, spec) if arcs.n_arcs else None


@cached(8, "keyed as formulation_for, which builds on it")
def arcs_for(
    grid_key: tuple[float, float, float, float],
    n_steps: int,
    start: int,
    destination: int,
    no_fly: tuple[int, ...],
) -> ArcSet:
    """The pruned :class:`ArcSet` (cached; read-only arrays), as :func:`formulation_for` keys it.

    Cheap next to the :class:`ArcMIP` (milliseconds at paper scale): the checks made
    before any solve read it without building the CVXPY problem.
    """
    return ArcSet.build(Grid(*grid_key), n_steps, start, destination, no_fly)
