"""What comes back from a solve: a frozen :class:`Result`."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.motion.trajectory import PiecewiseLinear, Trajectory
from trajopt.problem.constraints.base import Verdict
from trajopt.problem.evaluate import Evaluation
from trajopt.status import SOLUTION_PRESENT, Status
from trajopt.util.io import jsonable

__all__ = ["Result", "Solution"]


@dataclass(frozen=True, eq=False)
class Solution:
    """What a method's backend hands back, before the exact evaluation.

    Attributes
    ----------
    status : Status
    waypoints : (N+1, 2) [m] or None
    raw_status : str
        The backend's own status string.
    iterations : int or None
        Solver iterations (None where the notion does not apply, as for the DP).
    build_time, solve_time : float [s]
        Time to build the formulation and to solve it.
    message : str
    stats : mapping
        Backend statistics (constraint violation, MIP gap, ...).
    trajectory : Trajectory or None
        A smooth trajectory to evaluate instead of the straight segments.
    """

    status: Status
    waypoints: NDArray[np.float64] | None = None
    raw_status: str = ""
    iterations: int | None = None
    build_time: float = 0.0
    solve_time: float = 0.0
    message: str = ""
    stats: Mapping[str, Any] = field(default_factory=dict)
    trajectory: Trajectory | None = None


@dataclass(frozen=True, eq=False, repr=False)
class Result:
    """The outcome of :func:`trajopt.solve`.

    Attributes
    ----------
    method : str
        Registry name of the method.
    status : Status
        In the one vocabulary of :class:`trajopt.status.Status`.
    objective_name : str
    T : float [s]
    dt : float [s]
        Time between waypoints.
    waypoints : (N+1, 2) [m] or None
        ``r_0 .. r_N``; None when the solver produced nothing.
    objective : float or None
        The discrete ``J`` recomputed from ``waypoints`` with the exact rate
        (not the solver's own value).
    evaluation : Evaluation or None
        Every exact metric of the trajectory (capacity, outage, continuous metric...).
    solve_time, build_time : float [s]
        Time to build the formulation (rates, graph, symbolic functions) and the rest
        of the method's run (warm start, solver calls); their sum is the method's time.
    iterations : int or None
        None for the DP.
    raw_status : str
    message : str
    stats : mapping
    verdicts : tuple of Verdict
        One per side constraint of the problem, judged on the trajectory as flown
        (:class:`~trajopt.problem.constraints.base.Verdict`).
    """

    method: str
    status: Status
    objective_name: str
    T: float
    dt: float
    waypoints: NDArray[np.float64] | None
    objective: float | None
    evaluation: Evaluation | None
    solve_time: float
    build_time: float = 0.0
    iterations: int | None = None
    raw_status: str = ""
    message: str = ""
    stats: Mapping[str, Any] = field(default_factory=dict)
    trajectory_: Trajectory | None = field(default=None, repr=False)
    verdicts: tuple[Verdict, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "stats", MappingProxyType(dict(self.stats)))
        if self.waypoints is not None:
            wp = np.array(self.waypoints, dtype=float)
            wp.setflags(write=False)
            object.__setattr__(self, "waypoints", wp)

    @property
    def ok(self) -> bool:
        """Whether the status carries a solution and waypoints came back."""
        return self.status in SOLUTION_PRESENT and self.waypoints is not None

    @property
    def constraints_ok(self) -> bool:
        """Whether the trajectory keeps every side constraint as flown (True without any)."""
        return all(v.satisfied for v in self.verdicts)

    @property
    def n_steps(self) -> int | None:
        """N, or None without waypoints."""
        return None if self.waypoints is None else self.waypoints.shape[0] - 1

    @property
    def trajectory(self) -> Trajectory | None:
        """The trajectory as flown (straight segments unless the method made a smooth one)."""
        if self.trajectory_ is not None:
            return self.trajectory_
        return None if self.waypoints is None else PiecewiseLinear(self.waypoints, self.T)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict: the keys of ``trajopt solve --out`` (NaN and inf become None)."""
        ev = self.evaluation
        out: dict[str, Any] = {
            "method": self.method,
            "status": str(self.status),
            "ok": self.ok,
            "objective_name": self.objective_name,
            "objective": self.objective,
            "T": self.T,
            "dt": self.dt,
            "waypoints": None if self.waypoints is None else self.waypoints.tolist(),
            "capacity": None if ev is None else ev.capacity,
            "outage": None if ev is None else ev.outage,
            "per_ue_capacity": None if ev is None else ev.per_ue_capacity.tolist(),
            "objective_continuous": None if ev is None else ev.objective_continuous,
            "solve_time_s": self.solve_time,
            "build_time_s": self.build_time,
            "iterations": self.iterations,
            "raw_status": self.raw_status,
            "message": self.message,
            "stats": jsonable(dict(self.stats)),
            "constraints": [v.to_dict() for v in self.verdicts],
        }
        return jsonable(out)

    def __repr__(self) -> str:
        """A few lines: method, status, objective, mission and time (:meth:`summary` has more)."""
        n = round(self.T / self.dt)  # the mission's steps, with or without waypoints
        it = "" if self.iterations is None else f", {self.iterations} it"
        msg = f"\n  message: {self.message}" if self.message else ""
        return (
            f"<Result {self.method} {self.status}: {self.objective_name} = "
            f"{_fmt(self.objective)}>\n"
            f"  T = {self.T:g} s, N = {n}, time {self.build_time + self.solve_time:.3g} s{it}" + msg
        )

    def plot(self, ax: Any = None, *, label: str | None = None, **style: Any) -> Any:
        """Draw the trajectory as flown (and its waypoints) on ``ax``; returns the Figure.

        Parameters
        ----------
        ax : matplotlib Axes, optional
            Where to draw (a new figure when omitted).
        label : str, optional
            Legend entry (default: the method's name).
        **style
            Passed to ``ax.plot`` for the flown curve.
        """
        import matplotlib.pyplot as plt

        if ax is None:
            fig, ax = plt.subplots(figsize=(5, 5))
        else:
            fig = ax.figure
        traj = self.trajectory
        if traj is not None and self.waypoints is not None:
            t = np.linspace(0.0, self.T, max(200, 8 * (self.n_steps or 1) + 1))
            xy = np.asarray(traj.sample(t))
            (line,) = ax.plot(xy[:, 0], xy[:, 1], label=label or self.method, **style)
            ax.plot(*self.waypoints.T, ".", color=line.get_color(), ms=4)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_aspect("equal")
        ax.set_title(
            f"{self.method}: {self.status}, {self.objective_name} = {_fmt(self.objective)}"
        )
        return fig

    def summary(self) -> str:
        """A one-screen human summary (``repr`` is the short form)."""
        lines = [
            f"method        {self.method}",
            f"status        {self.status}" + (f"  ({self.message})" if self.message else ""),
            f"objective     {self.objective_name} = {_fmt(self.objective)}",
            f"mission       T = {self.T:g} s, N = {round(self.T / self.dt)}, dt = {self.dt:g} s",
        ]
        ev = self.evaluation
        if ev is not None:
            lines += [
                f"capacity      {ev.capacity:.6g} bps/Hz per UE (mean of time-averaged rates)",
                f"outage        {ev.outage:.4f} (fraction of UE-steps below threshold)",
                f"continuous    {self.objective_name} = {ev.objective_continuous:.6g} "
                f"(as flown, {ev.n_samples} samples)",
            ]
        lines.append(
            f"time          build {self.build_time * 1e3:.2f} ms, "
            f"solve {self.solve_time * 1e3:.2f} ms"
            + ("" if self.iterations is None else f", {self.iterations} iterations")
        )
        for v in self.verdicts:
            state = "kept" if v.satisfied else "VIOLATED"
            lines.append(
                f"constraint    {v.constraint}: {state} ({v.value:.6g} {v.unit} against "
                f"{v.limit:.6g}, margin {v.margin:.3g})"
            )
        if self.waypoints is not None:
            wp = self.waypoints
            lines.append(
                f"path          ({wp[0, 0]:g}, {wp[0, 1]:g}) -> ({wp[-1, 0]:g}, {wp[-1, 1]:g}) m, "
                f"{np.linalg.norm(np.diff(wp, axis=0), axis=1).sum():.1f} m flown"
            )
        return "\n".join(lines)


def _fmt(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.10g}"
