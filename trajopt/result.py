"""What comes back from a solve: a frozen :class:`Result`, and the file it travels in.

A Result pickles (Dask, multiprocessing) and saves to JSON without loss
(:meth:`Result.save`, :func:`load_result`): the file is :meth:`Result.to_dict`'s layout (the
CLI's ``--out``) with sections added (``docs/getting-started.md``, *Saving a result*):

- ``"trajectory"``: the flight itself, enough to rebuild it exactly (a piecewise-linear
  path's points, a Bezier curve's control points, an OCP flight's node states, controls and
  interval data; :data:`TRAJECTORY_TYPES`);
- ``"settings"``: the method, the options given, the smoothing, the verdicts and the
  problem as a problem file (scenario, ``T``, objective, constraints);
- ``"evaluation"``: every field of the exact evaluation;
- ``"exact"``: the result's own fields in lossless JSON (:mod:`trajopt.util.lossless`), which
  are what :func:`load_result` reads (the plain keys are for people and other programs);
- ``"samples"`` (optional): the flight every ``sample_dt`` seconds: times, positions,
  velocities, and an OCP flight's states and controls.

Floats are written as their ``repr``, which reads back bit for bit.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path, PurePath
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import TrajoptError, lookup
from trajopt.model.scenario import Scenario
from trajopt.motion.altitude_ocp import AltitudeOCPTrajectory
from trajopt.motion.bezier import BezierTrajectory
from trajopt.motion.energy import RotaryWing
from trajopt.motion.fleet_flight import FleetFlight
from trajopt.motion.fleet_path import FleetPath, flown
from trajopt.motion.ocp_trajectory import OCPTrajectory
from trajopt.motion.trajectory import PiecewiseLinear, Trajectory, check_sample_dt
from trajopt.problem.constraints.base import Verdict
from trajopt.problem.evaluate import Evaluation
from trajopt.problem.problem import Problem
from trajopt.status import SOLUTION_PRESENT, Status
from trajopt.util.io import jsonable, read_json, save_json
from trajopt.util.lossless import decode, encode

__all__ = [
    "RESULT_FORMAT",
    "RESULT_FORMAT_VERSION",
    "TRAJECTORY_TYPES",
    "Result",
    "Solution",
    "is_saved_result",
    "load_result",
    "trajectory_from_dict",
]

#: The ``"format"`` of a saved result, and its version (a newer file is refused).
RESULT_FORMAT = "trajopt-result"
RESULT_FORMAT_VERSION = 1

#: Trajectory classes a saved result may hold, by the ``"type"`` of their ``to_dict()``
#: (each has ``to_dict`` and the classmethod ``from_dict``); add your own.
TRAJECTORY_TYPES: dict[str, Any] = {
    cls.type: cls
    for cls in (
        PiecewiseLinear,
        BezierTrajectory,
        OCPTrajectory,
        AltitudeOCPTrajectory,
        FleetPath,
        FleetFlight,
    )
}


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
        ``r_0 .. r_N``; None when the solver produced nothing. A fleet's (``U >= 2``
        UAVs): ``(N+1, U, 2)``, and its ``stats`` hold ``"separation"`` (the least distance
        between two UAVs as flown, when and which two:
        :class:`~trajopt.motion.fleet_verdict.Separation`) and ``"kinematics"`` (each UAV's
        verdict, :class:`~trajopt.motion.kinematics.Kinematics`).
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
    problem : Problem or None
        What was solved (scenario, ``T``, objective, constraints).
    options : mapping
        The method's options as given to :func:`trajopt.solve`.
    smooth : str or None
        The smoother applied to the method's waypoints (``"bezier"``), if any.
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
    problem: Problem | None = field(default=None, repr=False)
    options: Mapping[str, Any] = field(default_factory=dict, repr=False)
    smooth: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "stats", MappingProxyType(dict(self.stats)))
        object.__setattr__(self, "options", MappingProxyType(dict(self.options)))
        object.__setattr__(self, "verdicts", tuple(self.verdicts))
        if self.waypoints is not None:
            wp = np.array(self.waypoints, dtype=float)
            wp.setflags(write=False)
            object.__setattr__(self, "waypoints", wp)

    # A mapping proxy does not pickle: the state holds plain dicts, wrapped again on load.
    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "stats": dict(self.stats), "options": dict(self.options)}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self.__post_init__()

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
        """The trajectory as flown (straight segments unless the method made a smooth one;
        a fleet's :class:`~trajopt.motion.fleet_path.FleetPath`, sampled ``(len(t), U, 2)``)."""
        if self.trajectory_ is not None:
            return self.trajectory_
        return None if self.waypoints is None else flown(self.waypoints, self.T)

    def samples(self, sample_dt: float = 1.0) -> dict[str, NDArray[np.float64]] | None:
        """The flight every ``sample_dt`` seconds (None without a trajectory).

        Returns
        -------
        dict
            ``"t"`` ``(M+1,)`` [s], ``t_j = j T / M`` with ``M = ceil(T / sample_dt)``;
            ``"position"`` ``(M+1, 2)`` [m]; ``"velocity"`` ``(M+1, 2)`` [m/s] (where the
            trajectory has one: a piecewise-linear path's is that of the segment ending at
            ``t``); an OCP flight's ``"state"`` ``(M+1, n_x)`` and ``"control"``
            ``(M+1, n_u)`` as flown (its ``sample_state`` and ``sample_control``).
        """
        traj = self.trajectory
        if traj is None:
            return None
        n = max(1, math.ceil(traj.T / check_sample_dt(sample_dt) - 1e-9))
        t = np.linspace(0.0, traj.T, n + 1)
        out = {"t": t, "position": np.asarray(traj.sample(t))}
        for key, attr in (("velocity", "velocity"), ("state", "sample_state"),
                          ("control", "sample_control")):  # fmt: skip
            if callable(getattr(traj, attr, None)):
                out[key] = np.asarray(getattr(traj, attr)(t))
        return out

    def to_dict(self, *, exact: bool = False, sample_dt: float | None = None) -> dict[str, Any]:
        """JSON-ready dict: the keys of ``trajopt solve --out`` (NaN and inf become None).

        Parameters
        ----------
        exact
            Add the sections of a saved result (``"format"``, ``"trajectory"``,
            ``"settings"``, ``"evaluation"``, ``"exact"``: see the module), which
            :meth:`from_dict` reads back without loss.
        sample_dt : float [s], optional
            Add ``"samples"``, :meth:`samples` every ``sample_dt`` seconds.

        Raises
        ------
        TrajoptError
            With ``exact``, for what cannot be written without loss (a user's objective
            without parameters, an option of no JSON kind), naming it.
        """
        out = jsonable(self._plain())
        if sample_dt is not None:
            samples = self.samples(sample_dt)
            if samples is not None:
                out["samples"] = jsonable(samples)
        if exact:
            out.update(self._exact_sections())
        return out

    def save(
        self, path: str | os.PathLike[str], *, sample_dt: float | None = 1.0, mkdir: bool = False
    ) -> None:
        """Write the result to ``path`` as lossless JSON, atomically (:func:`load_result`
        reads it back equal field by field, floats bit for bit).

        Parameters
        ----------
        path
            The file to write.
        sample_dt : float [s] or None
            Also write the flight every ``sample_dt`` seconds (``"samples"``; None: not).
        mkdir : bool
            Create the file's folder if it is missing (default: refuse, naming it).
        """
        save_json(path, self.to_dict(exact=True, sample_dt=sample_dt), mkdir=mkdir)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Result:
        """The result a ``to_dict(exact=True)`` dict (a saved result file) holds.

        Raises
        ------
        TrajoptError
            If ``data`` is not a saved result (no ``"format": "trajopt-result"``, as the
            files of ``trajopt solve --out`` before it wrote one), is of a newer version or
            is malformed.
        """
        if not is_saved_result(data):
            raise TrajoptError(
                f'not a saved result: no "format": "{RESULT_FORMAT}" (write one with '
                "Result.save or trajopt solve --out)"
            )
        version = data.get("format_version")
        if version != RESULT_FORMAT_VERSION:
            raise TrajoptError(
                f"saved result of format version {version!r}; this version of trajopt reads "
                f"version {RESULT_FORMAT_VERSION}"
            )
        try:
            return _read_result(data)
        except (KeyError, TypeError, ValueError) as exc:
            raise TrajoptError(f"malformed saved result: {type(exc).__name__}: {exc}") from None

    def _plain(self) -> dict[str, Any]:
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
        return out

    def _exact_sections(self) -> dict[str, Any]:
        """The sections of a saved result besides :meth:`to_dict`'s keys."""
        traj = self.trajectory
        problem = None if self.problem is None else _problem_file(self.problem)
        exact = {name: getattr(self, name) for name in _EXACT_FIELDS}
        exact.update(
            status=str(self.status),
            stats=dict(self.stats),
            own_trajectory=self.trajectory_ is not None,
        )
        return {
            "format": RESULT_FORMAT,
            "format_version": RESULT_FORMAT_VERSION,
            "trajectory": None if traj is None else _write_trajectory(traj, "trajectory"),
            "settings": {
                "method": self.method,
                "options": encode(dict(self.options), _write_object, "options"),
                "smooth": self.smooth,
                "verdicts": [
                    encode(_verdict_fields(v), _write_object, "verdicts") for v in self.verdicts
                ],
                "problem": problem,
            },
            "evaluation": None if self.evaluation is None else self._write_evaluation(),
            "exact": encode(exact, _write_object, "result"),
        }

    def _write_evaluation(self) -> dict[str, Any]:
        ev = self.evaluation
        assert ev is not None
        fields = {
            name: getattr(ev, name)
            for name in ev.__dataclass_fields__
            if name not in ("trajectory", "energy_model")
        }
        fields["longterm"] = dict(ev.longterm)
        fields["energy_model"] = ev.energy_model.to_dict()
        fields["energy_J"], fields["path_length_m"] = ev.energy_J, ev.path_length_m
        # the evaluation's trajectory is the result's unless said otherwise
        own = ev.trajectory is self.trajectory_ or (
            self.trajectory_ is None
            and isinstance(ev.trajectory, PiecewiseLinear | FleetPath)
            and self.waypoints is not None
            and ev.trajectory.T == self.T
            and np.array_equal(ev.trajectory.points, self.waypoints)
        )
        fields["trajectory"] = None if own else _write_trajectory(ev.trajectory, "evaluation")
        return encode(fields, _write_object, "evaluation")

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
            if xy.ndim == 2:  # one UAV; a fleet's is (len(t), U, 2)
                xy, wps, names = xy[:, None], self.waypoints[:, None], [label or self.method]
            else:
                wps = self.waypoints
                names = [f"{label or self.method}, UAV {u}" for u in range(xy.shape[1])]
            for u, name in enumerate(names):
                (line,) = ax.plot(xy[:, u, 0], xy[:, u, 1], label=name, **style)
                ax.plot(*wps[:, u].T, ".", color=line.get_color(), ms=4)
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
            lines += _path_lines(self.waypoints, self.stats.get("separation"))
        return "\n".join(lines)


def _fmt(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.10g}"


def _path_lines(wp: NDArray[np.float64], sep: Mapping[str, Any] | None) -> list[str]:
    """The summary's path line (one per UAV of a fleet) and a fleet's separation line."""
    fleet = wp.ndim == 3
    each = np.moveaxis(wp, 1, 0) if fleet else wp[None]
    heads = [f"path UAV {u}" for u in range(each.shape[0])] if fleet else ["path"]
    lines = [
        f"{head:<14}({w[0, 0]:g}, {w[0, 1]:g}) -> ({w[-1, 0]:g}, {w[-1, 1]:g}) m, "
        f"{np.linalg.norm(np.diff(w, axis=0), axis=1).sum():.1f} m flown"
        for head, w in zip(heads, each, strict=True)
    ]
    if sep is not None:
        state = "kept" if sep["satisfied"] else "VIOLATED"
        a, b = sep["pair"]
        lines.append(
            f"separation    {state}: least {sep['min_distance_m']:.6g} m, UAVs {a} and {b} at "
            f"t = {sep['at_s']:.6g} s (limit {sep['limit_m']:g} m)"
        )
    return lines


# ---------------------------------------------------------------------------- reading back
def is_saved_result(data: Any) -> bool:
    """Whether ``data`` (a parsed JSON value) is a saved result (:meth:`Result.save`)."""
    return isinstance(data, Mapping) and data.get("format") == RESULT_FORMAT


def load_result(path: str | os.PathLike[str]) -> Result:
    """The result :meth:`Result.save` (or ``trajopt solve --out``) wrote to ``path``.

    Raises
    ------
    TrajoptError
        If the file is missing, not JSON within :func:`trajopt.util.io.read_json`'s limits,
        or not a saved result.
    """
    data = read_json(path, "result file")
    try:
        return Result.from_dict(data)
    except TrajoptError as exc:
        raise TrajoptError(f"result file {str(path)!r}: {exc}") from None


def trajectory_from_dict(data: Mapping[str, Any]) -> Trajectory:
    """The trajectory a ``to_dict()`` of a class in :data:`TRAJECTORY_TYPES` wrote."""
    cls = lookup(TRAJECTORY_TYPES, data.get("type"), "trajectory type")
    return cls.from_dict(decode(dict(data)))


def _write_trajectory(traj: Any, where: str) -> Any:
    if not callable(getattr(traj, "to_dict", None)) or traj.type not in TRAJECTORY_TYPES:
        raise TrajoptError(
            f"cannot write {where} losslessly: a {type(traj).__name__} (a saved trajectory is "
            f"one of {', '.join(sorted(TRAJECTORY_TYPES))}: TRAJECTORY_TYPES)"
        )
    return encode(traj.to_dict(), None, where)


def _problem_file(problem: Problem) -> dict[str, Any]:
    try:
        return encode(problem.to_dict(), None, "problem")
    except TrajoptError as exc:
        raise TrajoptError(f"cannot save the result: {exc}") from None


def _verdict_fields(v: Verdict) -> dict[str, Any]:
    return {name: getattr(v, name) for name in v.__dataclass_fields__} | {
        "details": dict(v.details)
    }


def _write_object(value: Any) -> tuple[str, Any] | None:
    """The objects lossless JSON may hold in a result's options and stats."""
    if isinstance(value, Status):
        return "status", value.value
    if isinstance(value, Result):
        return "result", value.to_dict(exact=True)
    if isinstance(value, Problem):
        return "problem", _problem_file(value)
    if isinstance(value, Scenario):
        return "scenario", value.to_dict()
    if isinstance(value, PurePath):
        return "path", str(value)
    if getattr(value, "type", None) in TRAJECTORY_TYPES and callable(
        getattr(value, "to_dict", None)
    ):
        return "trajectory", _write_trajectory(value, "a trajectory")
    return None


#: The fields of a Result its ``"exact"`` section holds as they are (besides ``status``,
#: ``stats`` and whether the trajectory is its own).
_EXACT_FIELDS: tuple[str, ...] = (
    "method", "objective_name", "T", "dt", "waypoints", "objective", "solve_time",
    "build_time", "iterations", "raw_status", "message",
)  # fmt: skip

#: Readers of :func:`_write_object`'s objects.
_READ_OBJECT: dict[str, Any] = {
    "status": Status,
    "result": lambda data: Result.from_dict(data),
    "problem": lambda data: Problem.from_dict(decode(data)),
    "scenario": Scenario.from_dict,
    "path": Path,
    "trajectory": trajectory_from_dict,
}


def _read_result(data: Mapping[str, Any]) -> Result:
    ex = decode(data["exact"], _READ_OBJECT)
    settings = data["settings"]
    traj = None if data.get("trajectory") is None else trajectory_from_dict(data["trajectory"])
    problem = settings.get("problem")
    ev_data = data.get("evaluation")
    if ev_data is not None:
        path = traj if traj is not None else flown(ex["waypoints"], ex["T"])
        evaluation = _read_evaluation(decode(ev_data, _READ_OBJECT), path)
    else:
        evaluation = None
    return Result(
        **{name: ex[name] for name in _EXACT_FIELDS},
        status=Status(ex["status"]),
        stats=ex["stats"],
        evaluation=evaluation,
        trajectory_=traj if ex["own_trajectory"] else None,
        verdicts=tuple(Verdict(**decode(v, _READ_OBJECT)) for v in settings.get("verdicts", ())),
        problem=None if problem is None else Problem.from_dict(decode(problem)),
        options=decode(settings.get("options", {}), _READ_OBJECT),
        smooth=settings.get("smooth"),
    )


def _read_evaluation(fields: dict[str, Any], flown: Trajectory) -> Evaluation:
    own = fields.pop("trajectory")
    flight = fields.pop("energy_J"), fields.pop("path_length_m")
    fields["energy_model"] = RotaryWing(**fields["energy_model"])
    ev = Evaluation(**fields, trajectory=flown if own is None else trajectory_from_dict(own))
    for name in ("per_step", "per_ue_capacity", "per_ue_capacity_continuous"):
        getattr(ev, name).setflags(write=False)  # as evaluate() leaves them
    ev.__dict__["_flight"] = flight  # the cached energy and path length, as computed
    return ev
