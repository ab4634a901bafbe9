r"""What a side constraint is: one object carrying its exact check as flown and its forms.

A :class:`Constraint` states one condition on the trajectory as flown (``docs/model.md``,
*Side constraints*) and produces the canonical form each kind of formulation consumes, as
toppra's constraint classes each produce the form their solver takes:

- :meth:`Constraint.check`: the exact verdict on a trajectory as flown (:class:`Verdict`);
- :meth:`Constraint.grid_form`: for the grid (the DP and the MIP), nodes and moves removed
  (:class:`GridMask`), a resource spent by the moves (:class:`GridResource`) or a floor on the
  per-UE capacities (:class:`GridCapacityFloor`);
- :meth:`Constraint.smooth_form`: rows ``lb <= g <= ub`` for a smooth transcription in
  CasADi, written with the primitives the transcription offers (:class:`SmoothContext`);
- :meth:`Constraint.convex_form`: what the convexified subproblem in CVXPY needs
  (:class:`ConvexForm`).

A form the constraint does not have returns ``None``; a formulation that finds no form it can
use refuses before solving, naming the methods that would take the problem.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Protocol

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from trajopt.motion.trajectory import Trajectory
    from trajopt.problem.evaluate import Evaluation
    from trajopt.problem.problem import Problem

__all__ = [
    "CONSTRAINT_SAMPLE_DT",
    "Constraint",
    "ConvexForm",
    "GridCapacityFloor",
    "GridForm",
    "GridLike",
    "GridMask",
    "GridResource",
    "SmoothContext",
    "SmoothRow",
    "Verdict",
    "worst_member",
]

#: Sampling period [s] of the checks as flown that sample the trajectory (a curve's no-fly
#: intrusion); straight segments are checked in closed form.
CONSTRAINT_SAMPLE_DT = 0.1


@dataclass(frozen=True)
class Verdict:
    """Whether one constraint holds on a trajectory as flown, and by how much.

    Attributes
    ----------
    constraint : str
        The constraint, as :meth:`Constraint.label` writes it.
    satisfied : bool
        ``margin >= -tolerance`` (the constraint's own tolerance, stated in its module).
    value : float
        The worst value as flown: the deepest no-fly intrusion [m], the least capacity
        [bps/Hz], the energy used [J], the path length [m].
    limit : float
        What ``value`` is held against (0 m of intrusion, ``r_min``, the budget, the length).
    margin : float
        Slack in the constraint's units: positive when kept, negative when violated.
    unit : str
    details : mapping
        Further facts (where the worst value occurs, the continuous metric's capacity...).
    """

    constraint: str
    satisfied: bool
    value: float
    limit: float
    margin: float
    unit: str
    details: Mapping[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready record."""
        return {
            "constraint": self.constraint,
            "satisfied": self.satisfied,
            "value": self.value,
            "limit": self.limit,
            "margin": self.margin,
            "unit": self.unit,
            **{k: v for k, v in self.details.items()},
        }


def worst_member(verdicts: list[Verdict]) -> Verdict:
    """A fleet's verdict of one constraint held by every UAV: its UAVs' ``verdicts`` (UAV
    order) reduced to the worst (least margin, ties the first), satisfied only if every
    UAV's is, with ``details["uav"]`` the worst UAV."""
    u = min(range(len(verdicts)), key=lambda k: verdicts[k].margin)
    worst = verdicts[u]
    return Verdict(
        constraint=worst.constraint,
        satisfied=all(v.satisfied for v in verdicts),
        value=worst.value,
        limit=worst.limit,
        margin=worst.margin,
        unit=worst.unit,
        details={**worst.details, "uav": u},
    )


class GridLike(Protocol):
    """What a grid form reads of the grid (:class:`trajopt.formulations.grid.Grid`)."""

    nodes: NDArray[np.float64]
    actions: NDArray[np.int64]
    spacing: float
    lo: float

    @property
    def n(self) -> int: ...


@dataclass(frozen=True, eq=False)
class GridMask:
    """Nodes and moves the grid loses.

    Attributes
    ----------
    node_allowed : (G,) bool
        False for a node the trajectory may not visit.
    blocked_from, blocked_action : (M,) int
        The moves ``(g, a)`` (tail node, index into ``grid.actions``) whose straight segment
        is forbidden although both of its ends are allowed.
    """

    node_allowed: NDArray[np.bool_]
    blocked_from: NDArray[np.intp]
    blocked_action: NDArray[np.intp]


@dataclass(frozen=True, eq=False)
class GridResource:
    """A resource every move spends, with a budget over the mission.

    Attributes
    ----------
    name : str
        What is spent (``"path length"``, ``"energy"``), for messages.
    cost : (A,) float
        What each move of ``grid.actions`` spends (translation-invariant).
    budget : float
        Most the whole path may spend.
    unit : str
    """

    name: str
    cost: NDArray[np.float64]
    budget: float
    unit: str


@dataclass(frozen=True, eq=False)
class GridCapacityFloor:
    """A floor on the discrete per-UE capacities ``c_k = (1/N) sum_i R_k(r_i)``.

    Attributes
    ----------
    ues : (L,) int
        The UEs concerned.
    r_min : (L,) float [bps/Hz]
        Their floors.
    """

    ues: NDArray[np.intp]
    r_min: NDArray[np.float64]


GridForm = GridMask | GridResource | GridCapacityFloor


class SmoothContext(Protocol):
    """The primitives a smooth transcription offers a constraint's CasADi form.

    Attributes
    ----------
    xp
        The symbolic namespace (``casadi``): ``sqrt``, ``exp``, ``log``, ``vertcat``...
    points
        The positions the transcription holds as flown, ``(P, 2)`` symbolic.
    point_spacing : float [m]
        The longest distance the trajectory can travel between two consecutive rows of
        ``points``: what a keep-out's margin must cover between them.
    n_ue : int
        The network's UEs.

    A context may offer more (a form looks it up with ``getattr`` and falls back without
    it): the waypoint NLP's ``segment_halfplanes(choose)``, rows that keep both ends of every
    segment beyond a line ``choose(tails, heads)`` picks at each solve's start
    (:class:`~trajopt.formulations.smooth_side.WaypointContext`).
    """

    xp: Any
    points: Any
    point_spacing: float
    n_ue: int

    def capacity(self, ues: NDArray[np.intp]) -> Any:
        """The smoothed per-UE capacities of ``ues``, ``(L,)`` symbolic [bps/Hz]."""
        ...

    def path_length(self) -> Any:
        """An upper bound of the path length as flown [m], symbolic."""
        ...

    def energy(self, power_of_sq: Callable[[Any, Any], Any]) -> Any:
        """The energy as flown [J] under ``power_of_sq(v2, xp)``, symbolic."""
        ...


@dataclass(frozen=True)
class SmoothRow:
    """One block of rows ``lb <= g <= ub`` of a smooth transcription."""

    g: Any
    lb: float
    ub: float
    what: str


@dataclass(frozen=True)
class ConvexForm:
    """What a convexified subproblem (CVXPY) needs of a constraint.

    Attributes
    ----------
    kind : {"halfplanes", "capacity_floor", "path_length", "energy"}
        ``"halfplanes"``: at each point, ``a_j . p_j >= b_j`` from :attr:`linearise` at the
        current iterate (an inner approximation: every point it admits keeps the
        constraint); ``"capacity_floor"``: the linearised soft capacities at least
        :attr:`data` ``["r_min"]``; ``"path_length"``: ``sum_i |r_{i+1} - r_i| <= L`` (second-order
        cones: exact for straight segments); ``"energy"``: the energy's convex upper model.
    data : mapping
        The numbers the kind needs (the budget, the floors, the power model...).
    linearise : callable, optional
        ``p0 (P, 2) -> (a (P, 2), b (P,))`` for ``"halfplanes"``.
    """

    kind: str
    data: Mapping[str, Any] = field(default_factory=dict)
    linearise: (
        Callable[[NDArray[np.float64]], tuple[NDArray[np.float64], NDArray[np.float64]]] | None
    ) = None


class Constraint:
    """A side constraint of problem (3), judged on the trajectory as flown.

    Subclasses set ``type`` (their key in :data:`trajopt.problem.constraints.CONSTRAINTS`
    and in scenario files) and implement :meth:`check`, :meth:`to_dict` and whichever forms
    they have; the others return ``None``.
    """

    type: ClassVar[str] = ""

    def check(
        self, problem: Problem, trajectory: Trajectory, evaluation: Evaluation | None = None
    ) -> Verdict:
        """The exact verdict on ``trajectory`` as flown (``evaluation`` reused when given)."""
        raise NotImplementedError

    def validate(self, problem: Problem) -> None:
        """Raise :class:`~trajopt.errors.TrajoptError` if the constraint does not fit the
        problem (a UE index beyond the network, say)."""

    def infeasible_reason(self, problem: Problem) -> str | None:
        """Why no trajectory can keep the constraint, from a closed form (None: no proof)."""
        return None

    def grid_form(self, problem: Problem, grid: GridLike) -> GridForm | None:
        """The form the grid's DP and MIP consume, or None."""
        return None

    def smooth_form(self, ctx: SmoothContext) -> list[SmoothRow] | None:
        """Rows of a smooth (CasADi) transcription, or None."""
        return None

    def convex_form(self) -> ConvexForm | None:
        """What the convexified (CVXPY) subproblem needs, or None."""
        return None

    def to_dict(self) -> dict[str, Any]:
        """The scenario file's entry: ``{"type": ..., field: value, ...}``."""
        raise NotImplementedError

    def label(self) -> str:
        """A short human description, e.g. ``no_fly(center=[500, 500], radius=150)``."""
        args = ", ".join(f"{k}={_short(v)}" for k, v in self.to_dict().items() if k != "type")
        return f"{self.type}({args})"

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.label()}>"


def _short(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, Sequence) and not isinstance(v, str):
        return "[" + ", ".join(_short(x) for x in v) + "]"
    return repr(v) if isinstance(v, str) else str(v)


def finite_number(name: str, value: Any, *, lo: float = -math.inf, lo_open: bool = False) -> float:
    """``value`` as a float, or a one-line :class:`~trajopt.errors.TrajoptError` naming
    ``name`` and the allowed range (booleans and strings refused)."""
    from trajopt.errors import TrajoptError

    ok = not isinstance(value, bool) and isinstance(value, int | float | np.integer | np.floating)
    v = float(value) if ok else math.nan
    if not ok or not math.isfinite(v) or v < lo or (lo_open and v == lo):
        rng = f"> {lo:g}" if lo_open else (f">= {lo:g}" if lo > -math.inf else "finite")
        raise TrajoptError(f"{name} must be a number {rng}; got {value!r}")
    return v
