r"""The pieces behind the solvers, for reading and drawing: the teaching API of the notebooks.

:func:`trajopt.solve` returns a trajectory and its exact evaluation; this module shows what
the formulations are made of, with public names and keyword arguments only:

* the physics: :func:`path_loss` of every link model (:func:`path_loss_models`) and the
  line-of-sight probability :func:`los_probability`;
* the grid the DP and the MIP work on (:func:`grid`), the DP's value function and optimal
  path (:func:`value_function`), the MIP's pruned arc graph (:func:`arc_graph`);
* the NLP's smooth per-step surrogate as a NumPy function (:func:`surrogate`), the source of
  the code that builds a CasADi transcription (:func:`transcription_code`) and the built
  programme itself (:func:`transcription`).

The model, its symbols and its units are those of ``docs/model.md``; the surrogates are
derived in ``docs/surrogates.md``. Every function takes the scenario first and everything
else by keyword, in one order: ``objective``, ``T``, then what is particular to it
(``explain.grid(sc, objective="pf", T=240.0)``, as ``trajopt.solve(sc, method, objective, T)``
orders them). Importing this module is cheap: CasADi is imported by the functions that need
it, when they are called.

>>> import trajopt
>>> sc = trajopt.make_scenario(seed=0)
>>> g = trajopt.explain.grid(sc)
>>> g.nodes.shape, g.moves.shape
((169, 2), (9, 2))
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import TrajoptError, lookup
from trajopt.model.channel import channel_for
from trajopt.model.links import BACKHAUL_LINKS, UAV_LINKS, hata_suburban, p1410_los_probability
from trajopt.model.scenario import Scenario
from trajopt.problem.objectives import get_objective

__all__ = [
    "ArcGraph",
    "GridView",
    "Programme",
    "arc_graph",
    "grid",
    "los_probability",
    "path_loss",
    "path_loss_models",
    "surrogate",
    "transcription",
    "transcription_code",
    "value_function",
]

#: The links of the model, with the heights of their two ends (attribute names of
#: :class:`~trajopt.model.scenario.Scenario`, transmitter first).
_LINK_HEIGHTS: dict[str, tuple[str, str]] = {
    "mbs-ue": ("h_mbs", "h_ue"),
    "uav-ue": ("h_uav", "h_ue"),
    "mbs-uav": ("h_mbs", "h_uav"),
}

#: The function of each transcription's module that builds its programme (the registered
#: entry of ``TRANSCRIPTIONS`` only caches what this function returns).
_BUILDERS: dict[str, str] = {"direct": "_build", "shooting": "_build_shooting"}


# --------------------------------------------------------------------------- the physics


def path_loss_models() -> dict[str, dict[str, str]]:
    """Every path-loss model of every link, with a one-line description.

    Returns
    -------
    dict
        ``{link: {model: description}}`` for the links ``"mbs-ue"`` (macro base station to
        ground user: Okumura-Hata only), ``"uav-ue"`` (the UAV to a ground user: the names
        ``Scenario.uav_link`` takes) and ``"mbs-uav"`` (the UAV's backhaul: the names
        ``Scenario.backhaul_model`` takes).
    """
    return {
        "mbs-ue": {"hata": "Okumura-Hata suburban"},
        "uav-ue": {name: m.description for name, m in UAV_LINKS.items()},
        "mbs-uav": {name: m.description for name, m in BACKHAUL_LINKS.items()},
    }


def path_loss(
    scenario: Scenario,
    *,
    horizontal_m: ArrayLike,
    link: str = "uav-ue",
    model: str | None = None,
) -> NDArray[np.float64]:
    """Path loss [dB] of one link model at horizontal distances ``horizontal_m`` [m].

    Parameters
    ----------
    scenario
        Gives the carrier, the heights of the link's two ends and the model constants.
    horizontal_m : array_like [m]
        Horizontal distances between the two ends, any shape.
    link : {"uav-ue", "mbs-ue", "mbs-uav"}
        Which link: its two ends fix the heights (``h_uav``, ``h_mbs``, ``h_ue``).
    model : str, optional
        A model of that link (:func:`path_loss_models`); default the scenario's own
        (``"hata"`` for ``"mbs-ue"``, ``scenario.uav_link``, ``scenario.backhaul_model``).

    Returns
    -------
    ndarray [dB]
        The loss, the shape of ``horizontal_m`` (no antenna gain, no shadowing).
    """
    tx, rx = (getattr(scenario, h) for h in lookup(_LINK_HEIGHTS, link, "link"))
    r = np.asarray(horizontal_m, dtype=float)
    if link == "mbs-ue":
        fn = lookup({"hata": hata_suburban}, model or "hata", "model of link mbs-ue")
        return fn(r, tx, rx, scenario)
    registry = UAV_LINKS if link == "uav-ue" else BACKHAUL_LINKS
    default = scenario.uav_link if link == "uav-ue" else scenario.backhaul_model
    fn = lookup(registry, default if model is None else model, f"model of link {link}")
    return fn(r, tx, rx, scenario)


def los_probability(scenario: Scenario, *, horizontal_m: ArrayLike) -> NDArray[np.float64]:
    """ITU-R P.1410 probability of a line of sight from the UAV to a ground user.

    Parameters
    ----------
    scenario
        Gives the heights ``h_uav``, ``h_ue`` and the built-up area's ``los_alpha``,
        ``los_beta`` [1/km^2] and ``los_gamma`` [m].
    horizontal_m : array_like [m]
        Horizontal distances, any shape.

    Returns
    -------
    ndarray
        ``tau_L`` in ``[0, 1]``, the shape of ``horizontal_m``: piecewise constant and
        non-increasing in the distance. The ``"mixture"`` model mixes the line-of-sight and
        non-line-of-sight gains with it.
    """
    return p1410_los_probability(
        np.asarray(horizontal_m, dtype=float),
        scenario.h_uav,
        scenario.h_ue,
        scenario.los_alpha,
        scenario.los_beta,
        scenario.los_gamma,
    )


# --------------------------------------------------------------------------- grid, DP, MIP


def _readonly(a: NDArray[Any]) -> NDArray[Any]:
    a = np.array(a)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class GridView:
    """The time-expanded grid of one problem: what the DP and the MIP optimise over.

    Attributes
    ----------
    nodes : (G, 2) float [m]
        Node positions, ``G = n^2``; node ``g = ix * n + iy`` is at
        ``(coords[ix], coords[iy])``.
    coords : (n,) float [m]
        Node coordinates along each axis.
    moves : (A, 2) float [m]
        Every move of one step (at most ``V_max delta`` long), hover ``(0, 0)`` first: the
        DP breaks ties in this order.
    neighbours : (G, A) int
        ``neighbours[g, a]`` is the node reached from ``g`` by ``moves[a]``, or ``G`` if that
        move leaves the grid (so ``nodes[neighbours[g, a]] = nodes[g] + moves[a]`` on it).
    rewards : (G,) float
        The per-step objective ``C`` at every node (exact rates, no smoothing).
    start, destination : int
        Node indices of ``A`` and ``B``.
    n_steps : int
        ``N = T / delta``.
    spacing : float [m]
        Distance between neighbouring nodes.
    """

    nodes: NDArray[np.float64]
    coords: NDArray[np.float64]
    moves: NDArray[np.float64]
    neighbours: NDArray[np.intp]
    rewards: NDArray[np.float64]
    start: int
    destination: int
    n_steps: int
    spacing: float

    @property
    def n(self) -> int:
        """Nodes per side."""
        return int(self.coords.shape[0])

    @property
    def n_nodes(self) -> int:
        """``G``."""
        return int(self.nodes.shape[0])

    @property
    def n_moves(self) -> int:
        """``A`` (hover included)."""
        return int(self.moves.shape[0])


def _grid_problem(
    scenario: Scenario, T: float, objective: str, spacing: float | None
) -> Any:  # trajopt.formulations.grid.GridProblem
    from trajopt.formulations.grid import grid_problem
    from trajopt.problem.problem import Problem

    return grid_problem(Problem(scenario, T, objective), spacing=spacing)


def grid(
    scenario: Scenario,
    *,
    objective: str = "pf",
    T: float = 240.0,
    spacing: float | None = None,
) -> GridView:
    """The grid, moves and per-node rewards of the DP for one problem.

    Parameters
    ----------
    scenario
        The network and the mission.
    objective
        A key of :data:`trajopt.OBJECTIVES` (``"pf"``, ``"sum"``, ``"p5"``).
    T : float [s]
        Mission duration (a multiple of ``scenario.delta``, at least ``scenario.t_min``).
    spacing : float [m], optional
        Grid spacing; default ``scenario.grid_spacing`` (100 m: 13 x 13 nodes over the
        flight square ``[-100, 1100]^2`` m).

    Returns
    -------
    GridView
        Nodes, moves, neighbours, rewards, start and destination (read-only arrays).

    Raises
    ------
    TrajoptError
        If ``T`` is infeasible, or the start or destination is not a node.
    """
    gp = _grid_problem(scenario, T, objective, spacing)
    g = gp.grid
    return GridView(
        nodes=_readonly(g.nodes),
        coords=_readonly(g.coords),
        moves=_readonly(g.actions * g.spacing),
        neighbours=_readonly(g.neighbours),
        rewards=_readonly(gp.rewards),
        start=int(gp.start),
        destination=int(gp.destination),
        n_steps=int(gp.n_steps),
        spacing=float(g.spacing),
    )


def value_function(
    scenario: Scenario,
    *,
    objective: str = "pf",
    T: float = 240.0,
    spacing: float | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    r"""The DP's value function and optimal path on the grid of :func:`grid`.

    The backward Bellman recursion

    .. math::
        J_N(g) = 0 \text{ if } g = B \text{ else } -\infty, \qquad
        J_i(g) = C(g) + \max_a J_{i+1}(\mathrm{nb}(g, a)),

    then the forward rollout from ``A``, taking at each step the first best move in the
    order of ``GridView.moves``.

    Parameters
    ----------
    scenario, objective, T, spacing
        As in :func:`grid`.

    Returns
    -------
    values : (N+1, G) float
        ``values[i, g] = J_i(g)``: the best objective still collectable from node ``g`` at
        step ``i`` while reaching ``B`` at step ``N`` (``-inf`` where it cannot be reached).
        ``values[0, start]`` is the optimum.
    path : (N+1,) int
        Node indices of the optimal path (``GridView.nodes[path]`` are its waypoints [m]).

    Raises
    ------
    TrajoptError
        As :func:`grid`, or if ``B`` cannot be reached from ``A`` in ``N`` steps.
    """
    from trajopt.solvers.dp import bellman

    sol = bellman(_grid_problem(scenario, T, objective, spacing))
    return sol.values, sol.path


@dataclass(frozen=True, eq=False)
class ArcGraph:
    """The pruned time-expanded graph of the MIP: one 0/1 variable per arc.

    Arc ``e`` goes from waypoint ``(step[e], tail[e])`` to ``(step[e] + 1, head[e])``
    (``tail``, ``head`` node indices of the :class:`GridView`).

    Attributes
    ----------
    n_full : int
        Arcs of the unpruned graph (``N`` times the moves that stay on the grid).
    step, tail, head, move : (E,) int
        The arcs, sorted by step; ``move`` indexes ``GridView.moves``.
    weights : (E,) float
        ``w_e = C(tail(e))``: the objective is ``w @ x`` (interval ``i`` is spent at ``r_i``).
    length : (E,) float [m]
        Length of each arc's move.
    hover : (E,) bool
        Whether the arc is a hover.
    incidence : (V, E) scipy.sparse.csr_matrix
        ``D``: ``+1`` where an arc leaves a waypoint, ``-1`` where it enters one (``V``
        the waypoints ``(i, g)`` some arc touches).
    rhs : (V,) float
        ``b``: ``+1`` at ``(0, A)``, ``-1`` at ``(N, B)``, ``0`` elsewhere; ``D x = b``
        makes ``x`` one path.
    visits : (G, E) scipy.sparse.csr_matrix
        ``V[g, e] = 1`` if arc ``e`` leaves node ``g``: ``(V x)_g`` counts the steps spent
        at ``g``.
    """

    n_full: int
    step: NDArray[np.intp]
    tail: NDArray[np.intp]
    head: NDArray[np.intp]
    move: NDArray[np.intp]
    weights: NDArray[np.float64]
    length: NDArray[np.float64]
    hover: NDArray[np.bool_]
    incidence: sp.csr_matrix
    rhs: NDArray[np.float64]
    visits: sp.csr_matrix

    @property
    def n_arcs(self) -> int:
        """``E``, the arcs left after pruning."""
        return int(self.step.shape[0])

    @property
    def n_waypoints(self) -> int:
        """``V``, the rows of :attr:`incidence`."""
        return int(self.incidence.shape[0])


def arc_graph(
    scenario: Scenario,
    *,
    objective: str = "pf",
    T: float = 240.0,
    spacing: float | None = None,
) -> ArcGraph:
    """The MIP's arcs on the time-expanded grid, pruned to those on some ``A -> B`` path.

    An arc survives when its tail can be reached from ``A`` in ``step`` moves and its head
    can reach ``B`` in the ``N - step - 1`` moves left (forward and backward reachability).

    Parameters
    ----------
    scenario, objective, T, spacing
        As in :func:`grid`.

    Returns
    -------
    ArcGraph
        The arcs, their weights, the incidence matrix ``D`` and right-hand side ``b``.
    """
    from trajopt.formulations.arcs import ArcSet

    gp = _grid_problem(scenario, T, objective, spacing)
    arcs = ArcSet.build(gp.grid, gp.n_steps, gp.start, gp.destination)
    return ArcGraph(
        n_full=int(arcs.n_full),
        step=arcs.step,
        tail=arcs.tail,
        head=arcs.head,
        move=arcs.action,
        weights=_readonly(gp.rewards[arcs.tail]),
        length=arcs.length,
        hover=arcs.hover,
        incidence=arcs.incidence,
        rhs=arcs.rhs,
        visits=arcs.visits,
    )


# --------------------------------------------------------------------------- the NLP


def _positions(positions_m: ArrayLike) -> NDArray[np.float64]:
    pos = np.asarray(positions_m, dtype=float)
    if pos.ndim == 1:
        pos = pos[None, :]
    if pos.ndim != 2 or pos.shape[1] != 2:
        raise TrajoptError(f"positions must have shape (P, 2) [m]; got {pos.shape}")
    return pos


def surrogate(
    scenario: Scenario, *, objective: str = "pf", beta: float = 4.0
) -> Callable[[ArrayLike], NDArray[np.float64]]:
    """The NLP's smooth per-step surrogate ``C~_beta`` as a NumPy function of UAV positions.

    The association of every user becomes a sigmoid of ``beta`` times the difference
    [dB] between the UAV's power and its strongest MBS's, and the cell sizes and rates
    follow (``docs/surrogates.md``). As ``beta`` grows, ``C~_beta`` tends to the exact
    ``C`` away from association ties: for ``"pf"`` and ``"sum"`` to ``C`` itself, for
    ``"p5"`` to the CVaR of the rates at the 5 % level, a lower bound of the percentile.

    Parameters
    ----------
    scenario
        The network.
    objective
        ``"pf"``, ``"sum"`` or ``"p5"``.
    beta : float [1/dB]
        Sharpness of the soft association (the NLP's continuation runs 0.5, 2, 8).

    Returns
    -------
    callable
        ``f(positions_m (P, 2) [m]) -> (P,)``, in the units of the objective. It evaluates
        what the NLP maximises at each step, with the NLP's settings: for ``"p5"``, the
        CVaR form (``theta = 1``) with the softplus temperature ``tau = 0.01 / beta``
        [bps/Hz] and its auxiliary ``t`` at the 5th percentile of the exact rates at the
        position (the NLP's starting value).

    Raises
    ------
    TrajoptError
        For an unknown objective, ``beta <= 0``, or a scenario whose models have no smooth
        form.
    """
    from trajopt.formulations.smoothing import TAU_SCALE
    from trajopt.formulations.surrogates import stage_functions

    if not (np.isfinite(beta) and beta > 0):
        raise TrajoptError(f"beta must be a positive number [1/dB]; got {beta!r}")
    exact = get_objective(objective)
    fns = stage_functions(scenario, objective)
    beta = float(beta)
    tau = TAU_SCALE / beta
    weights = np.zeros((fns.n_weights, 1))  # frozen-rank weights: unused with theta = 1

    def f(positions_m: ArrayLike) -> NDArray[np.float64]:
        pos = _positions(positions_m)
        n = pos.shape[0]
        if n == 0:
            return np.zeros(0)
        if fns.n_aux:
            aux = exact(channel_for(scenario).rates(pos))[None, :]  # (1, P)
        else:
            aux = np.zeros((0, n))
        out = fns.value.map(n)(pos.T / 1000.0, aux, beta, tau, 1.0, weights)
        return np.asarray(out, dtype=float).ravel()

    f.__doc__ = f"Surrogate {objective!r} at beta = {beta:g} /dB: positions (P, 2) [m] -> (P,)."
    return f


def transcription_code(name: str = "direct") -> str:
    """The source code that builds a transcription of the waypoint NLP in CasADi.

    Parameters
    ----------
    name : {"direct", "shooting"}
        A transcription, as given to ``trajopt.solve(..., method="ipopt",
        transcription=name)``: ``"direct"``, the waypoints in kilometres with the speed
        limit as inequalities; ``"shooting"``, the same stage by stage (positions as states,
        steps as controls), the structure the ``fatrop`` solver exploits.

    Returns
    -------
    str
        The Python source of the function that builds it: its variables ``x``, parameters
        ``p``, objective ``f`` and constraints ``g`` (print it).
    """
    from trajopt.formulations.nlp import TRANSCRIPTIONS

    registered = lookup(TRANSCRIPTIONS, name, "transcription")
    module = inspect.getmodule(registered)
    builder = getattr(module, _BUILDERS.get(name, ""), None) or registered
    return inspect.getsource(builder)


@dataclass(frozen=True, eq=False)
class Programme:
    """A built transcription of the waypoint NLP: the CasADi programme the solvers run.

    Attributes
    ----------
    name : str
        The transcription (``"direct"``, ``"shooting"``).
    nlp : dict
        CasADi's ``{"x", "p", "f", "g"}`` (MX expressions): ``minimise f(x, p)`` subject to
        ``lbg <= g(x, p) <= ubg`` and ``lbx <= x <= ubx``. ``f`` is the negated surrogate
        summed over the steps and divided by the number of users ``K``.
    bounds : dict
        ``{"lbx", "ubx", "lbg", "ubg"}`` (float arrays): the flight square [km], the fixed
        endpoints, ``g <= -1e-7`` (the limits hold strictly, not only to the solver's
        tolerance) and, for ``"shooting"``, the dynamics ``g = 0``.
    parameter_names : tuple of str
        The first entries of ``p`` (``beta`` [1/dB], ``tau`` [bps/Hz], the inverse squared
        step and acceleration limits [1/km^2], the cosine of the largest turn, ``theta``),
        followed for ``"p5"`` by ``N K`` frozen-rank weights.
    n_steps, n_x, n_g, n_p : int
        ``N`` and the sizes of ``x``, ``g`` and ``p``.
    n_users : int
        ``K``, the objective's scale.
    """

    name: str
    nlp: dict[str, Any] = field(repr=False)
    bounds: dict[str, NDArray[np.float64]] = field(repr=False)
    parameter_names: tuple[str, ...]
    n_steps: int
    n_x: int
    n_g: int
    n_p: int
    n_users: int
    _tr: Any = field(repr=False)

    def pack(self, waypoints_m: ArrayLike) -> NDArray[np.float64]:
        """``x`` of waypoints ``(N+1, 2)`` [m] (auxiliaries, if any, at 0)."""
        return self._tr.pack(waypoints_m)

    def parameters(self, beta: float) -> NDArray[np.float64]:
        """``p`` of one continuation stage at sharpness ``beta`` [1/dB], as the NLP sets it
        (``tau = 0.01 / beta``, ``theta = 1``)."""
        from trajopt.formulations.smoothing import TAU_SCALE

        return self._tr.params(float(beta), TAU_SCALE / float(beta))


def transcription(
    scenario: Scenario,
    *,
    objective: str = "pf",
    T: float = 240.0,
    name: str = "direct",
    kinematic: bool = False,
) -> Programme:
    """Build (or fetch from the cache) the CasADi programme of one transcription.

    Parameters
    ----------
    scenario, objective, T
        As in :func:`grid`.
    name : {"direct", "shooting"}
        As in :func:`transcription_code`.
    kinematic : bool
        Add the acceleration and turn-rate limits (``"direct"`` only), as
        ``trajopt.solve(..., method="ipopt", kinematic=True)`` does.

    Returns
    -------
    Programme
        Its ``nlp`` dict, bounds and sizes; ``pack`` and ``parameters`` give an ``x`` and a
        ``p`` at which to evaluate it.
    """
    from trajopt.formulations.nlp import TRANSCRIPTIONS
    from trajopt.formulations.waypoints import PARAM_NAMES
    from trajopt.problem.problem import Problem

    build = lookup(TRANSCRIPTIONS, name, "transcription")
    problem = Problem(scenario, T, objective)
    tr = build(scenario, problem.n_steps, objective, bool(kinematic))
    return Programme(
        name=name,
        nlp=dict(tr.nlp),
        bounds=tr.bounds(),
        parameter_names=tuple(PARAM_NAMES),
        n_steps=int(tr.n_steps),
        n_x=int(tr.n_x),
        n_g=int(tr.n_g),
        n_p=int(tr.nlp["p"].numel()),
        n_users=int(scenario.n_ue),
        _tr=tr,
    )
