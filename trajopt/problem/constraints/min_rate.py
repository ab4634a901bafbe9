r"""A QoS floor: every listed UE's discrete capacity ``c_k = (1/N) sum_{i<N} R_k(r_i)`` is at
least ``r_min`` [bps/Hz] (``docs/model.md``, *Side constraints*).

The floor is on the discrete per-UE capacity, the one problem (3)'s objective is written on;
the verdict reports the continuous metric's capacity beside it. ``c_k`` is linear in the
time spent at each grid node, so the MIP holds it exactly; the grid DP cannot (the floor
couples every step of the path) and refuses it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import TrajoptError
from trajopt.problem.constraints.base import (
    Constraint,
    ConvexForm,
    GridCapacityFloor,
    GridLike,
    SmoothContext,
    SmoothRow,
    Verdict,
    finite_number,
)

if TYPE_CHECKING:
    from trajopt.motion.trajectory import Trajectory
    from trajopt.problem.evaluate import Evaluation
    from trajopt.problem.problem import Problem

__all__ = ["QOS_RTOL", "MinRate"]

#: A capacity this close below its floor (relative) keeps it: the rounding of a mean of
#: rates computed in another order.
QOS_RTOL = 1e-9


@dataclass(frozen=True, eq=False)
class MinRate(Constraint):
    """``c_k >= r_min`` for the listed UEs (all by default).

    Parameters
    ----------
    r_min : float or sequence of float [bps/Hz]
        One floor for every listed UE, or one per listed UE (non-negative).
    users : sequence of int, optional
        UE indices (0-based, distinct); default: every UE.
    """

    r_min: float | tuple[float, ...]
    users: tuple[int, ...] | None = None

    type = "min_rate"

    def __post_init__(self) -> None:
        if self.users is not None:
            if isinstance(self.users, str | bytes) or not isinstance(
                self.users, Sequence | np.ndarray
            ):
                raise TrajoptError(
                    f"MinRate users must be a list of UE indices; got {self.users!r}"
                )
            users = []
            for u in self.users:
                if isinstance(u, bool) or not isinstance(u, int | np.integer) or u < 0:
                    raise TrajoptError(f"MinRate users must be UE indices >= 0; got {u!r}")
                users.append(int(u))
            if len(set(users)) != len(users) or not users:
                raise TrajoptError(f"MinRate users must be distinct and not empty; got {users}")
            object.__setattr__(self, "users", tuple(users))
        if isinstance(self.r_min, Sequence | np.ndarray) and not isinstance(self.r_min, str):
            floors = tuple(finite_number("MinRate r_min", r, lo=0.0) for r in self.r_min)
            if self.users is None or len(floors) != len(self.users):
                raise TrajoptError(
                    "MinRate r_min must be one number, or one per listed UE (users=...)"
                )
            object.__setattr__(self, "r_min", floors)
        else:
            object.__setattr__(self, "r_min", finite_number("MinRate r_min", self.r_min, lo=0.0))

    def floors(self, n_ue: int) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
        """The UEs ``(L,)`` and their floors ``(L,)`` [bps/Hz] in a network of ``n_ue`` UEs."""
        ues = np.arange(n_ue) if self.users is None else np.asarray(self.users, dtype=np.intp)
        if ues.size and ues.max() >= n_ue:
            raise TrajoptError(
                f"MinRate users must be UE indices 0..{n_ue - 1}; got {int(ues.max())}"
            )
        r = np.broadcast_to(np.asarray(self.r_min, dtype=float), ues.shape).copy()
        return ues.astype(np.intp), r

    def validate(self, problem: Problem) -> None:
        self.floors(problem.scenario.n_ue)

    def check(
        self, problem: Problem, trajectory: Trajectory, evaluation: Evaluation | None = None
    ) -> Verdict:
        """The least margin ``c_k - r_min`` over the listed UEs, on the discrete metric."""
        if evaluation is None:
            from trajopt.problem.evaluate import evaluate

            evaluation = evaluate(
                problem.scenario, trajectory, problem.objective_fn, channel=problem.channel
            )
        ues, r = self.floors(problem.scenario.n_ue)
        c = evaluation.per_ue_capacity[ues]
        slack = c - r
        worst = int(np.argmin(slack))
        cc = evaluation.per_ue_capacity_continuous[ues]
        kept = self.kept(evaluation.per_ue_capacity)
        return Verdict(
            constraint=self.label(),
            satisfied=bool(np.all(kept)),
            value=float(c[worst]),
            limit=float(r[worst]),
            margin=float(slack[worst]),
            unit="bps/Hz",
            details={
                "worst_ue": int(ues[worst]),
                "ues_below": [int(u) for u in ues[~kept]],
                "worst_continuous_margin": float(np.min(cc - r)),
            },
        )

    def kept(self, capacities: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Per listed UE, whether its discrete capacity (of ``capacities (K,)`` [bps/Hz])
        keeps its floor, to the relative tolerance ``QOS_RTOL``: what :meth:`check` judges."""
        ues, r = self.floors(capacities.shape[0])
        return capacities[ues] - r >= -QOS_RTOL * np.maximum(r, 1e-300)

    def grid_form(self, problem: Problem, grid: GridLike) -> GridCapacityFloor:
        ues, r = self.floors(problem.scenario.n_ue)
        return GridCapacityFloor(ues, r)

    def smooth_form(self, ctx: SmoothContext) -> list[SmoothRow]:
        """The smoothed capacities of the listed UEs at least their floors."""
        ues, r = self.floors(ctx.n_ue)
        return [SmoothRow(ctx.capacity(ues) - r, 0.0, math.inf, f"{self.label()}: c_k >= r_min")]

    def convex_form(self) -> ConvexForm:
        return ConvexForm("capacity_floor", {"floors": self.floors})

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "type": self.type,
            "r_min": list(self.r_min) if isinstance(self.r_min, tuple) else self.r_min,
        }
        if self.users is not None:
            out["users"] = list(self.users)
        return out

    def __eq__(self, other: object) -> bool:
        return isinstance(other, MinRate) and self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash(repr(self.to_dict()))
