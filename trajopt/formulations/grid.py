"""The grid discretisation of problem (3) (docs/model.md, *The DP grid*).

The flight square is covered by a regular grid of nodes ``spacing`` apart; in
each step of ``delta`` seconds the UAV moves to any node at most ``V_max delta``
away (hovering included), provided it stays on the grid. The moves are the
integer offsets of a discrete disk,

.. math::
    \\mathcal{A} = \\{(d_x, d_y) \\in \\mathbb{Z}^2 :
        h \\sqrt{d_x^2 + d_y^2} \\le V_{max} \\delta\\}, \\qquad h = \text{spacing},

so the speed limit is the same on every grid; with the paper's ``h = 100 m`` and
``V_max delta = 141.6 m`` these are the nine moves of :data:`ACTIONS`. Node ``g``
has the coordinates ``nodes[g]``; ``g = ix * n + iy``.

The time-expanded graph has ``N + 1`` layers of the grid's nodes; an arc from
``(i, g)`` to ``(i + 1, nb(g, a))`` earns the reward ``C(nodes[g])`` (interval
``i`` is spent at ``r_i``). Both the DP and the MIP use this object.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import MissionError, OffGridError, ScenarioError, TrajoptError
from trajopt.model.scenario import Scenario

if TYPE_CHECKING:
    from trajopt.formulations.grid_side import GridSide
    from trajopt.problem.problem import Problem

__all__ = [
    "ACTIONS",
    "Grid",
    "GridProblem",
    "disk_moves",
    "fitting_spacings",
    "grid_problem",
    "spacing_hint",
]

#: The paper's nine moves in grid steps ``(dx, dy)``: hover, four axial, four diagonal.
#: :func:`disk_moves` gives exactly these, in this order, on the paper's grid.
ACTIONS: NDArray[np.int64] = np.array(
    [[0, 0], [1, 0], [0, 1], [-1, 0], [0, -1], [1, 1], [-1, 1], [-1, -1], [1, -1]]
)
ACTIONS.setflags(write=False)

_ON_GRID_TOL_M = 1e-6
#: Relative slack on ``V_max delta``: a move exactly as long as the limit is admissible
#: even when ``spacing * hypot`` rounds one ulp above it.
_REACH_RTOL = 1e-12

#: ``nodes (G, 2) [m] -> C (G,)``: the per-step objective at each node.
RewardFn = Callable[[NDArray[np.float64]], NDArray[np.float64]]


def disk_moves(spacing: float, max_step: float) -> NDArray[np.int64]:
    """Every grid move of length at most ``max_step``, in the DP's tie-break order.

    Parameters
    ----------
    spacing : float [m]
        Grid spacing ``h``.
    max_step : float [m]
        Longest move in one step, ``V_max delta``.

    Returns
    -------
    (A, 2) int
        The offsets ``(dx, dy)`` [grid steps] with
        ``hypot(dx, dy) h <= max_step (1 + 1e-12)``, sorted by length and then by
        the angle ``atan2(dy, dx)`` counter-clockwise from ``+x`` in ``[0, 2 pi)``.
        Hover ``(0, 0)`` comes first, then ``(1, 0), (0, 1), (-1, 0), (0, -1)``,
        then the diagonals from ``(1, 1)`` on: the paper's :data:`ACTIONS` order,
        which the DP's ties follow.
    """
    reach = max_step * (1 + _REACH_RTOL)
    r = math.floor(reach / spacing) + 1  # a bound: the predicate below decides
    d = np.arange(-r, r + 1)
    dx, dy = (a.ravel() for a in np.meshgrid(d, d, indexing="ij"))
    keep = np.hypot(dx, dy) * spacing <= reach
    dx, dy = dx[keep], dy[keep]
    # Equal lengths are equal integer squared lengths (exact); distinct moves of equal
    # length have distinct angles, so the order is total.
    angle = np.mod(np.arctan2(dy, dx), 2 * np.pi)
    order = np.lexsort((angle, dx * dx + dy * dy))
    return np.stack([dx[order], dy[order]], axis=1).astype(np.int64)


@dataclass(frozen=True, eq=False)
class Grid:
    """A regular grid of nodes over a square and its admissible moves.

    Parameters
    ----------
    lo, hi : float [m]
        The square ``[lo, hi]^2``; nodes at ``lo, lo + spacing, ...`` up to ``hi``.
    spacing : float [m]
        Distance between neighbouring nodes.
    max_step : float [m]
        Longest admissible move in one step, ``V_max delta``.

    Attributes
    ----------
    coords : (n,) [m]
        Node coordinates along each axis (the grid is ``n x n``).
    nodes : (G, 2) [m]
        Node positions, ``G = n^2``.
    actions : (A, 2) int
        Every move of at most ``max_step``, in grid steps (:func:`disk_moves`):
        the disk of radius ``max_step / spacing``, hover first.
    half_widths : (R + 1,) int
        ``half_widths[|dx|]`` is the largest ``|dy|`` with ``(dx, dy)`` in ``actions``;
        the moves with a given ``dx`` are exactly ``|dy| <= half_widths[|dx|]``
        (``R`` the largest ``|dx|``). This is what :meth:`best_neighbour` uses.
    """

    lo: float
    hi: float
    spacing: float
    max_step: float
    coords: NDArray[np.float64] = field(init=False, repr=False)
    nodes: NDArray[np.float64] = field(init=False, repr=False)
    actions: NDArray[np.int64] = field(init=False, repr=False)
    half_widths: NDArray[np.int64] = field(init=False, repr=False)
    _steps_to: dict[int, NDArray[np.int64]] = field(init=False, repr=False)

    @property
    def key(self) -> tuple[float, float, float, float]:
        """``(lo, hi, spacing, max_step)``: what rebuilds the grid (``Grid(*key)``), the key
        of the cached MIP arc sets and formulations."""
        return (self.lo, self.hi, self.spacing, self.max_step)

    def __post_init__(self) -> None:
        if not (self.spacing > 0 and math.isfinite(self.spacing)):
            raise ScenarioError(
                f"grid_spacing must be a positive finite number of metres; got {self.spacing!r}"
            )
        n = math.floor((self.hi - self.lo) / self.spacing + 1e-9) + 1
        if n < 2:
            raise ScenarioError(
                f"grid_spacing = {self.spacing:g} m leaves fewer than 2 nodes per side of "
                f"[{self.lo:g}, {self.hi:g}]; it must be at most {self.hi - self.lo:g} m"
            )
        coords = self.lo + self.spacing * np.arange(n)
        ix, iy = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        nodes = np.stack([coords[ix.ravel()], coords[iy.ravel()]], axis=1)
        actions = disk_moves(self.spacing, self.max_step)
        if actions.shape[0] < 2:
            raise MissionError(
                f"no move fits in one step: grid_spacing = {self.spacing:g} m exceeds "
                f"V_max * delta = {self.max_step:g} m"
            )
        # The disk is symmetric and, for each dx, an interval of dy (hypot grows with |dy|).
        radius = int(actions[:, 0].max())
        half_widths = np.zeros(radius + 1, dtype=np.int64)
        np.maximum.at(half_widths, np.abs(actions[:, 0]), np.abs(actions[:, 1]))
        for name, value in (
            ("coords", coords),
            ("nodes", nodes),
            ("actions", actions),
            ("half_widths", half_widths),
        ):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "_steps_to", {})

    @classmethod
    def from_scenario(cls, sc: Scenario, *, spacing: float | None = None) -> Grid:
        """The grid of ``sc.flight_square`` with ``sc.grid_spacing`` (or ``spacing``)."""
        lo, hi = sc.flight_square
        return cls(
            lo, hi, sc.grid_spacing if spacing is None else float(spacing), sc.v_max * sc.delta
        )

    @property
    def n(self) -> int:
        """Nodes per side."""
        return int(self.coords.shape[0])

    @property
    def n_nodes(self) -> int:
        """G = n^2."""
        return int(self.nodes.shape[0])

    @property
    def n_actions(self) -> int:
        """A, the number of moves (hover included)."""
        return int(self.actions.shape[0])

    @property
    def diagonal(self) -> bool:
        """Whether any move changes both coordinates (e.g. the paper's diagonals)."""
        return bool(np.any(np.all(self.actions != 0, axis=1)))

    @cached_property
    def neighbours(self) -> NDArray[np.intp]:
        """``(G, A)`` int: the node reached from ``g`` by action ``a``, or ``G`` off the grid.

        ``G`` is an absorbing "off the grid" index. Built on first use and kept:
        ``G A`` entries (8 bytes each), which is what the MIP's arc set and small-grid
        checks need, but not what the DP uses (1.2 GB on the 5 m grid).
        """
        n = self.n
        ix, iy = np.divmod(np.arange(n * n), n)
        jx = ix[:, None] + self.actions[None, :, 0]
        jy = iy[:, None] + self.actions[None, :, 1]
        inside = (jx >= 0) & (jx < n) & (jy >= 0) & (jy < n)
        nb = np.where(inside, jx * n + jy, n * n).astype(np.intp)
        nb.setflags(write=False)
        return nb

    def best_neighbour(self, values: NDArray[np.float64]) -> NDArray[np.float64]:
        r"""``M(g) = max_a values(nb(g, a))`` over the moves that stay on the grid.

        Parameters
        ----------
        values : (G,)
            A value per node (``-inf`` allowed).

        Returns
        -------
        (G,)
            ``M``; ``-inf`` where every move's head has ``-inf``.

        Notes
        -----
        The move set is a translation-invariant discrete disk: the moves with a given
        ``dx`` are ``|dy| <= w(|dx|)`` (``w = half_widths``). So, on the ``(n, n)``
        array ``V[ix, iy]`` padded with ``-inf`` off the grid,

        .. math::
            M[ix, iy] = \max_{|d_x| \le R} H_{w(|d_x|)}[ix + d_x, iy], \qquad
            H_w[jx, iy] = \max_{|d_y| \le w} V[jx, iy + d_y],

        one 1-D sliding max ``H_w`` along ``y`` per distinct width (:func:`_sliding_max`)
        and one shifted elementwise max per ``dx``: ``O(G R)`` per call instead of the
        ``O(G A)`` = ``O(G R^2)`` of a gather over every move. A max only ever picks one of
        its inputs, so ``M`` is bit-identical to the gather's.
        """
        n = self.n
        v = np.asarray(values, dtype=float).reshape(n, n)
        out = np.full((n, n), -np.inf)
        h = v
        last_w = -1
        for d in range(min(self.half_widths.shape[0], n)):
            w = int(self.half_widths[d])
            if w != last_w:  # widths only shrink with |dx|: compute each once
                h = _sliding_max(v, w)
                last_w = w
            np.maximum(out[: n - d], h[d:], out=out[: n - d])  # move dx = +d
            if d:
                np.maximum(out[d:], h[: n - d], out=out[d:])  # move dx = -d
        return out.ravel()

    def steps_to(self, b: int) -> NDArray[np.int64]:
        """Fewest moves from every node to node ``b`` (``(G,)``, cached per ``b``).

        Breadth-first search on the grid's own graph, one layer per call of
        :meth:`best_neighbour` on the indicator ``0`` on the reached set, ``-inf``
        elsewhere: ``g`` is within ``k + 1`` moves of ``b`` iff one of its moves lands
        within ``k``. Exact for any move set and any grid (moves leaving the grid are
        excluded, as in the DP). The move set is symmetric, so this is also the
        distance from ``b``. The grid is connected (the four axial moves are the
        shortest non-zero ones and are always admissible), so no entry is left at -1.
        """
        b = int(b)
        dist = self._steps_to.get(b)
        if dist is None:
            dist = np.full(self.n_nodes, -1, dtype=np.int64)
            dist[b] = 0
            reached = np.full(self.n_nodes, -np.inf)
            reached[b] = 0.0
            k = 0
            while np.any(dist < 0):
                k += 1
                near = self.best_neighbour(reached) == 0.0
                new = near & (dist < 0)
                if not new.any():  # cannot happen on a connected grid; never loop forever
                    break
                dist[new] = k
                reached[near] = 0.0
            dist.setflags(write=False)
            self._steps_to[b] = dist
        return dist

    def index_of(self, point: ArrayLike, name: str = "point") -> int:
        """Index of the node at ``point`` [m]; :class:`MissionError` if it is not a node."""
        x, y = (float(v) for v in np.asarray(point, dtype=float).ravel()[:2])
        f = (np.array([x, y]) - self.lo) / self.spacing
        # Bounds first: a far point's step count would overflow the cast to int.
        if np.all(np.isfinite(f) & (f > -0.5) & (f < self.n - 0.5)):
            i = np.rint(f).astype(int)
            node = self.coords[i]
            if np.all(np.abs(node - [x, y]) <= _ON_GRID_TOL_M):
                return int(i[0] * self.n + i[1])
        raise OffGridError(
            f"{name} = [{x:g}, {y:g}] is not a node of the DP grid (nodes at {self.lo:g} + "
            f"k * {self.spacing:g} m, k = 0..{self.n - 1}, on both axes)"
        )

    def min_steps(self, a: int, b: int) -> int:
        """Fewest moves from node ``a`` to node ``b`` on the grid (:meth:`steps_to`)."""
        return int(self.steps_to(b)[a])


@dataclass(frozen=True, eq=False)
class GridProblem:
    """Problem (3) on the time-expanded grid: what the DP and the MIP solve.

    Attributes
    ----------
    grid : Grid
    n_steps : int
        N.
    start, destination : int
        Node indices.
    rewards : (G,)
        Per-step objective ``C`` at every node.
    side : GridSide or None
        Side constraints and move rewards (:mod:`trajopt.formulations.grid_side`); None for
        problem (3) as the paper states it.
    """

    grid: Grid
    n_steps: int
    start: int
    destination: int
    rewards: NDArray[np.float64]
    side: GridSide | None = None

    @classmethod
    def build(
        cls, sc: Scenario, n_steps: int, rewards_of: RewardFn, *, spacing: float | None = None
    ) -> GridProblem:
        """Lay the grid, locate start and destination, check reachability, compute rewards.

        Parameters
        ----------
        sc
            The scenario.
        n_steps
            N.
        rewards_of
            ``nodes (G, 2) -> C (G,)``, the per-step objective at each node.
        spacing
            Grid spacing override [m].
        """
        grid = Grid.from_scenario(sc, spacing=spacing)
        try:
            start = grid.index_of(sc.start, "start")
            dest = grid.index_of(sc.destination, "destination")
        except OffGridError as exc:
            raise OffGridError(f"{exc}; {spacing_hint(sc, n_steps, grid.spacing)}") from None
        need = grid.min_steps(start, dest)
        if need > n_steps:
            raise MissionError(
                f"the destination is not reachable on the grid in N = {n_steps} steps "
                f"(it needs at least {need} steps, i.e. T >= {need * sc.delta:g} s)"
            )
        rewards = np.asarray(rewards_of(grid.nodes), dtype=float)
        rewards.setflags(write=False)
        return cls(grid, int(n_steps), start, dest, rewards)


def grid_problem(problem: Problem, *, spacing: float | None = None) -> GridProblem:
    """The time-expanded grid of ``problem`` with the exact per-node rewards and the grid
    forms of its side constraints and energy penalty (:func:`~.grid_side.side_of`)."""
    from trajopt.formulations.grid_side import side_of
    from trajopt.problem.rate_map import node_rewards

    note = problem.steps_note()
    if note is not None:
        raise MissionError(f"the grid cannot take {note}")
    channel, objective = problem.channel, problem.objective_fn
    gp = GridProblem.build(
        problem.scenario,
        problem.n_steps,
        lambda nodes: node_rewards(channel.rates, objective, nodes, problem.scenario.n_ue),
        spacing=spacing,
    )
    side = side_of(problem, gp.grid)
    return gp if side is None else dataclasses.replace(gp, side=side)


# ---------------------------------------------------------------------------- spacings
#: The finest spacing [m] :func:`fitting_spacings` considers (a grid of the flight square at
#: it is far beyond any request limit: ~10^7 nodes of ~10^5 moves).
MIN_SUGGESTED_SPACING_M = 0.5
#: How many spacings :func:`spacing_hint` names, and how many candidates it checks at most.
N_SUGGESTED, N_CHECKED = 2, 40
#: Nodes times move radius up to which a candidate's reachability is decided by
#: breadth-first search when the closed-form bound cannot tell (a fraction of a second).
_BFS_MAX_WORK = 10_000_000


def fitting_spacings(sc: Scenario) -> NDArray[np.float64]:
    """Every spacing ``h >= MIN_SUGGESTED_SPACING_M`` whose grid puts ``sc.start`` and
    ``sc.destination`` on nodes, coarsest first.

    Nodes sit at ``lo + k h`` on both axes, so ``h`` fits iff it divides (to the grid's
    1e-6 m) the four offsets ``o = start - lo, destination - lo``: ``h = max(o) / k`` for a
    whole ``k`` (empty when every offset is 0: every spacing fits).
    """
    lo = sc.flight_square[0]
    o = np.array([*sc.start, *sc.destination], dtype=float) - lo
    top = float(o.max())
    if top <= _ON_GRID_TOL_M:
        return np.zeros(0)
    h = top / np.arange(1, math.floor(top / MIN_SUGGESTED_SPACING_M) + 1)
    k = np.rint(o[None, :] / h[:, None])
    fits = np.all(np.abs(lo + k * h[:, None] - (o + lo)) <= _ON_GRID_TOL_M, axis=1)
    return h[fits]


def _solvable(sc: Scenario, n_steps: int, h: float) -> bool:
    """Whether the DP at spacing ``h`` solves the mission: a move fits in one step, the
    request fits its default limits, and the destination is reached in ``n_steps``."""
    from trajopt.util.limits import check_request

    lo, hi = sc.flight_square
    if not h <= min(sc.v_max * sc.delta, hi - lo):
        return False
    try:
        check_request(sc, n_steps * sc.delta, "dp", {"spacing": float(h)})
        grid = Grid(lo, hi, float(h), sc.v_max * sc.delta)
    except TrajoptError:
        return False
    # Through the nodes nearest the straight line: every move at most |d| / k + sqrt 2 h.
    dist = math.dist(sc.start, sc.destination)
    slack = grid.max_step - math.sqrt(2.0) * h
    if dist == 0.0 or (slack > 0 and math.ceil(dist / slack) <= n_steps):
        return True
    if grid.n_nodes * grid.half_widths.shape[0] > _BFS_MAX_WORK:
        return False  # not shown to reach: not suggested
    return grid.min_steps(grid.index_of(sc.start), grid.index_of(sc.destination)) <= n_steps


def spacing_hint(sc: Scenario, n_steps: int, near: float) -> str:
    """The words naming the spacings nearest ``near`` [m] (by ratio) that put start and
    destination on nodes and that the DP solves (:func:`_solvable`), or saying there is
    none."""
    h = fitting_spacings(sc)
    order = np.argsort(np.abs(np.log(h / near)), kind="stable")[:N_CHECKED]
    ok = [float(x) for x in h[order] if _solvable(sc, n_steps, float(x))][:N_SUGGESTED]
    if not ok:
        finest = "" if not h.size else f" (the coarsest that does: {h[0]:.6g} m)"
        return "no spacing within the request limits puts start and destination on nodes" + finest
    named = " or ".join(f"{x:.12g} m" for x in ok)  # enough digits to fit to 1e-6 m
    return f"spacing = {named} puts start and destination on nodes"


#: Widths up to which :func:`_sliding_max` shifts in NumPy (``2 w`` maxima over the array)
#: rather than calling :func:`scipy.ndimage.maximum_filter1d` (``O(G)`` whatever ``w``,
#: but about 33 ms to import: the paper's grid, ``w <= 1``, never needs it).
SHIFT_MAX_WIDTH = 2


def _sliding_max(v: NDArray[np.float64], w: int) -> NDArray[np.float64]:
    """``H[i, j] = max_{|d| <= w} v[i, j + d]``, ``-inf`` beyond the edges (``(n, n)``)."""
    if w > SHIFT_MAX_WIDTH:
        from scipy.ndimage import maximum_filter1d

        return maximum_filter1d(v, size=2 * w + 1, axis=1, mode="constant", cval=-np.inf)
    h = v.copy()
    for d in range(1, min(w, v.shape[1] - 1) + 1):
        np.maximum(h[:, :-d], v[:, d:], out=h[:, :-d])
        np.maximum(h[:, d:], v[:, :-d], out=h[:, d:])
    return h
