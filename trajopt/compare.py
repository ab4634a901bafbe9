"""One scenario, every formulation, one exact metric.

:func:`compare` runs each available row of :data:`trajopt.presets.COMPARE_METHODS` on one
scenario, T and objective, evaluates every trajectory on the exact discrete metric and on the
continuous metric (the trajectory as flown, sampled every second), measures its kinematics
from the trajectory alone (:mod:`trajopt.kinematics`), and reports the gap to the DP.

Kinematics are reported twice: sampled every second (``max_accel``,
``max_turn_rate_deg_s``: the trajectory as flown, where a corner between straight
segments shows as ``|dv| / 1 s``) and at the mission's time step ``delta``
(``max_accel_per_step``, ``max_turn_rate_per_step_deg_s``: the finite differences of
the waypoints, the quantities the NLP's kinematic limits bound).

Sign convention: every objective is maximised, and ``gap_abs = J_method - J_dp``,
``gap_rel = gap_abs / |J_dp|``. A negative gap means worse than the DP; the DP's gap is 0.
"""

from __future__ import annotations

import csv
import io
import math
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from trajopt.api import solve
from trajopt.channel import hata_suburban, received_power_mw
from trajopt.errors import TrajoptError, lookup
from trajopt.formulations.grid import Grid
from trajopt.io import (
    jsonable,
    save_figure_atomic,
    write_json_atomic,
    write_progress,
    write_text_atomic,
)
from trajopt.kinematics import kinematics, speed_profile
from trajopt.network import make_scenario
from trajopt.presets import COMPARE_METHODS, CompareMethod, available_methods
from trajopt.result import Result
from trajopt.scenario import Scenario
from trajopt.vehicles import TURN_MIN_SPEED

__all__ = [
    "COMPARE_METHODS",
    "CSV_COLUMNS",
    "CompareMethod",
    "Comparison",
    "aggregate",
    "available_methods",
    "compare",
    "compare_networks",
    "convergence",
    "convergence_figure",
    "draw_network",
    "kinematic_profile",
    "kinematics_figure",
    "limits_of",
    "sir_map_db",
    "within_limits",
]


#: Columns of ``compare.csv`` (the records without the waypoints), in order.
CSV_COLUMNS: tuple[str, ...] = (
    "network",
    "method",
    "status",
    "ok",
    "objective",
    "objective_continuous",
    "gap_abs",
    "gap_rel",
    "gap_abs_continuous",
    "gap_rel_continuous",
    "capacity",
    "outage",
    "max_speed",
    "speed_excess",
    "max_accel",
    "max_turn_rate_deg_s",
    "max_accel_per_step",
    "max_turn_rate_per_step_deg_s",
    "endpoint_error_m",
    "in_square",
    "on_time",
    "path_length_m",
    "solve_time_s",
    "build_time_s",
    "iterations",
    "message",
    "within_speed",
    "within_accel",
    "within_turn",
)
#: Sampling period [s] of the check of the kinematic limits as flown (``within_limits``).
LIMITS_SAMPLE_DT = 0.1
#: Relative slack of "within a limit" (float rounding of finite differences).
LIMITS_RTOL = 1e-9
_LIMIT_KEYS = ("speed", "accel", "turn")


@dataclass(frozen=True, repr=False)
class Comparison:
    """The records of one comparison.

    Attributes
    ----------
    scenario : Scenario
    T : float [s]
    objective : str
    records : list of dict
        One per method, with the keys of :data:`CSV_COLUMNS` and ``waypoints``.
    results : dict of str to Result
        The raw results, by method name (those that produced one).
    """

    scenario: Scenario
    T: float
    objective: str
    records: list[dict[str, Any]]
    results: dict[str, Result]

    def to_dict(self) -> dict[str, Any]:
        """The documented ``compare.json`` layout."""
        return {
            "scenario": self.scenario.to_dict(),
            "T": self.T,
            "objective": self.objective,
            "gap_convention": "gap_abs = J_method - J_dp (maximisation: negative is worse); "
            "gap_rel = gap_abs / |J_dp|",
            "limits": limits_of(self.scenario),
            "records": self.records,
        }

    def best_within_limits(self, metric: str = "objective_continuous") -> dict[str, Any] | None:
        """The record of highest ``metric`` among those whose flight keeps every kinematic
        limit (``within_limits``, sampled every :data:`LIMITS_SAMPLE_DT`); None if none."""
        ok = [
            r for r in self.records
            if r.get("within_limits") and all(r["within_limits"].values())
            and r.get(metric) is not None
        ]  # fmt: skip
        return max(ok, key=lambda r: r[metric]) if ok else None

    def __repr__(self) -> str:
        """A few lines: what was compared and each row's status and gap (:meth:`table`)."""
        rows = ", ".join(
            f"{r['method']} {r['status']}"
            + ("" if r["gap_rel"] is None else f" {r['gap_rel']:+.2%}")
            for r in self.records
        )
        return (
            f"<Comparison {self.objective}, T = {self.T:g} s, {len(self.records)} rows>\n  {rows}"
        )

    def plot(self) -> Any:
        """The trajectories over the network's SIR map; returns the matplotlib Figure.

        Trajectories that would hide one another (within 10 m everywhere) are drawn dashed
        over the first one and said so in the legend, so that every row stays visible.
        """
        return _trajectory_figure(self)

    def table(self) -> str:
        """A terminal table of the records."""
        head = (
            f"{'method':<16}{'status':<18}{'objective':>14}{'gap_rel':>11}{'J_cont':>14}"
            f"{'capacity':>10}{'outage':>8}{'speed':>7}{'accel':>8}{'turn':>8}{'limits':>8}"
            f"{'time_s':>9}"
        )
        lines = [head, "-" * len(head)]
        for r in self.records:
            lines.append(
                f"{r['method']:<16}{r['status']:<18}{_f(r['objective'], 14, '.6g')}"
                f"{_f(r['gap_rel'], 11, '+.3%')}{_f(r['objective_continuous'], 14, '.6g')}"
                f"{_f(r['capacity'], 10, '.4f')}{_f(r['outage'], 8, '.3f')}"
                f"{_f(r['max_speed'], 7, '.2f')}{_f(r['max_accel'], 8, '.2f')}"
                f"{_f(r['max_turn_rate_deg_s'], 8, '.1f')}{_limits_cell(r, 8)}"
                f"{_f(r['solve_time_s'], 9, '.4f')}"
            )
        lim = limits_of(self.scenario)
        best = self.best_within_limits()
        lines.append(
            f"limits (as flown, every {lim['sample_dt']:g} s): v <= {lim['v_max']:g} m/s, "
            f"a <= {lim['a_max']:g} m/s^2, turn <= {lim['turn_rate_max_deg_s']:g} deg/s "
            "(column: v a w kept, - broken); best within all: "
            + ("none" if best is None
               else f"{best['method']} (J_cont = {best['objective_continuous']:.6g})")
        )  # fmt: skip
        return "\n".join(lines)


def limits_of(sc: Scenario) -> dict[str, float]:
    """The kinematic limits the records are checked against, and the sampling period."""
    return {
        "v_max": sc.v_max,
        "a_max": sc.a_max,
        "turn_rate_max_deg_s": sc.turn_rate_max_deg_s,
        "sample_dt": LIMITS_SAMPLE_DT,
    }


def within_limits(sc: Scenario, traj: Any) -> dict[str, bool]:
    """Whether the flight keeps each limit, by :func:`trajopt.kinematics.kinematics` every
    :data:`LIMITS_SAMPLE_DT` seconds (the turn rate where the speed is at least
    :data:`trajopt.vehicles.TURN_MIN_SPEED`, 1 m/s: below it the heading is undefined)."""
    kin = kinematics(sc, traj, sample_dt=LIMITS_SAMPLE_DT, min_speed=TURN_MIN_SPEED)
    tol = 1.0 + LIMITS_RTOL
    return {
        "speed": kin.max_speed <= sc.v_max * tol,
        "accel": kin.max_accel <= sc.a_max * tol,
        "turn": kin.max_turn_rate_deg_s <= sc.turn_rate_max_deg_s * tol,
    }


def _limits_cell(r: dict[str, Any], width: int) -> str:
    w = r.get("within_limits")
    if not w:
        return f"{'-':>{width}}"
    return (
        f"{''.join(c if w[k] else '-' for c, k in zip('vaw', _LIMIT_KEYS, strict=True)):>{width}}"
    )


def _f(x: Any, width: int, spec: str) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return f"{'-':>{width}}"
    return f"{format(x, spec):>{width}}"


def _record(
    name: str,
    sc: Scenario,
    res: Result | None,
    reference: Result | None,
    error: str = "",
) -> dict[str, Any]:
    rec: dict[str, Any] = {c: None for c in CSV_COLUMNS if c != "network"}
    rec.update(method=name, status="error" if res is None else str(res.status), ok=False)
    rec["message"] = error if res is None else res.message
    rec["waypoints"] = None
    if res is None:
        return rec
    rec.update(
        ok=res.ok,
        solve_time_s=res.solve_time,
        build_time_s=res.build_time,
        iterations=res.iterations,
    )
    ev, traj = res.evaluation, res.trajectory
    if ev is None or traj is None:
        return rec
    kin = kinematics(sc, traj)
    per_step = kinematics(sc, traj, sample_dt=sc.delta)
    rec.update(
        objective=ev.objective,
        objective_continuous=ev.objective_continuous,
        capacity=ev.capacity,
        outage=ev.outage,
        waypoints=np.asarray(traj.waypoints).tolist(),
        **{k: v for k, v in kin.to_dict().items() if k in rec},
        max_accel_per_step=per_step.max_accel,
        max_turn_rate_per_step_deg_s=per_step.max_turn_rate_deg_s,
    )
    rec["within_limits"] = within_limits(sc, traj)
    rec.update({f"within_{k}": v for k, v in rec["within_limits"].items()})
    ref = None if reference is None else reference.evaluation
    if ref is not None:
        for suffix, mine, theirs in (
            ("", ev.objective, ref.objective),
            ("_continuous", ev.objective_continuous, ref.objective_continuous),
        ):
            rec["gap_abs" + suffix] = mine - theirs
            rec["gap_rel" + suffix] = (mine - theirs) / abs(theirs) if theirs != 0 else None
    return rec


def compare(
    scenario: Scenario,
    T: float = 240.0,
    objective: str = "pf",
    methods: Sequence[str] | None = None,
) -> Comparison:
    """Run every method on one problem and evaluate each on the exact metrics.

    Parameters
    ----------
    scenario
        The scenario.
    T : float [s]
        Mission duration.
    objective
        Per-step objective.
    methods
        Row names of :data:`COMPARE_METHODS` (default: every available one). The DP, the
        reference of the gaps, always runs.

    Raises
    ------
    TrajoptError
        For an unknown row name or an infeasible mission (checked before any solve). A
        method that fails gives a record with its status; the others still run.
    """
    names = available_methods() if methods is None else list(methods)
    for name in names:
        spec = lookup(COMPARE_METHODS, name, "comparison method")
        if not spec.available():
            raise TrajoptError(
                f"comparison method {name!r} is not available in this installation; "
                f"available: {', '.join(available_methods())}"
            )
    if "dp" not in names:
        names = ["dp", *names]
    scenario.steps(T)  # refuse an infeasible T before running anything
    results: dict[str, Result] = {}
    records: list[dict[str, Any]] = []
    reference = solve(scenario, "dp", objective, T)
    for name in names:
        spec = COMPARE_METHODS[name]
        if name == "dp":
            res: Result | None = reference
            err = ""
        else:
            try:
                res, err = solve(scenario, spec.method, objective, T, **spec.options), ""
            except TrajoptError as exc:  # a row that cannot run is reported, not fatal
                res, err = None, str(exc)
        if res is not None:
            results[name] = res
        records.append(_record(name, scenario, res, reference, err))
    return Comparison(scenario, float(T), objective, records, results)


# ---------------------------------------------------------------------------- many networks
def _progress(i: int, n: int, started: float, stream: Any) -> None:
    """Progress after ``i`` of ``n`` networks: redrawn on a terminal, every 5 % elsewhere."""
    width = 30
    done = int(width * i / n)
    elapsed = time.perf_counter() - started
    eta = elapsed / i * (n - i) if i else float("nan")
    text = f"[{'#' * done}{'.' * (width - done)}] {i}/{n} networks  {elapsed:6.1f} s elapsed"
    write_progress(
        stream, text + (f", ~{eta:5.1f} s left" if i else ""), i, n, i - 1 if i else None
    )


def compare_networks(
    n_networks: int,
    seed: int = 0,
    T: float = 240.0,
    objective: str = "pf",
    methods: Sequence[str] | None = None,
    *,
    make: Callable[[int], Scenario] = make_scenario,
    progress: bool = True,
    stream: Any = None,
) -> list[Comparison]:
    """:func:`compare` on the networks of seeds ``seed .. seed + n_networks - 1``."""
    if isinstance(n_networks, bool) or not isinstance(n_networks, int) or n_networks < 1:
        raise TrajoptError(f"networks must be a whole number >= 1; got {n_networks!r}")
    out = []
    stream = sys.stderr if stream is None else stream
    started = time.perf_counter()
    if progress:
        _progress(0, n_networks, started, stream)
    for i in range(n_networks):
        out.append(compare(make(seed + i), T, objective, methods))
        if progress:
            _progress(i + 1, n_networks, started, stream)
    return out


#: Record fields aggregated over networks, with the direction that is *worst*.
_AGGREGATED: dict[str, str] = {
    "gap_abs": "min",
    "gap_rel": "min",
    "gap_rel_continuous": "min",
    "capacity": "min",
    "outage": "max",
    "speed_excess": "max",
    "max_speed": "max",
    "max_accel": "max",
    "max_turn_rate_deg_s": "max",
    "max_accel_per_step": "max",
    "max_turn_rate_per_step_deg_s": "max",
    "endpoint_error_m": "max",
    "solve_time_s": "max",
}


def aggregate(comparisons: Iterable[Comparison]) -> dict[str, dict[str, Any]]:
    """Mean, median and worst of gaps and kinematics per method over networks.

    Returns ``{method: {"n": runs, "n_ok": ..., field: {"mean", "median", "worst"}}}``;
    "worst" is the minimum of gaps and capacity and the maximum of the others.
    """
    by_method: dict[str, list[dict[str, Any]]] = {}
    for comp in comparisons:
        for rec in comp.records:
            by_method.setdefault(rec["method"], []).append(rec)
    out: dict[str, dict[str, Any]] = {}
    for method, recs in by_method.items():
        entry: dict[str, Any] = {"n": len(recs), "n_ok": sum(bool(r["ok"]) for r in recs)}
        entry["n_within_limits"] = sum(
            bool(r.get("within_limits")) and all(r["within_limits"].values()) for r in recs
        )
        for key, worst in _AGGREGATED.items():
            vals = np.array([r[key] for r in recs if r[key] is not None], dtype=float)
            if vals.size == 0:
                entry[key] = None
                continue
            entry[key] = {
                "mean": float(vals.mean()),
                "median": float(np.median(vals)),
                "worst": float(vals.min() if worst == "min" else vals.max()),
            }
        out[method] = entry
    return out


# ---------------------------------------------------------------------------- output
def to_csv(comparisons: Sequence[Comparison]) -> str:
    """The records of every comparison as CSV (no waypoints), one row per method and network."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(CSV_COLUMNS), extrasaction="ignore")
    writer.writeheader()
    for i, comp in enumerate(comparisons):
        for rec in comp.records:
            writer.writerow({**{k: ("" if v is None else v) for k, v in rec.items()}, "network": i})
    return buf.getvalue()


def sir_map_db(scenario: Scenario, grid: Grid | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The SIR [dB] a UE at each grid node would get from the MBSs alone.

    The map shows the network without the UAV: ``S_best / sum_{other MBSs} S`` of a test
    UE at height ``h_ue`` at every node (Okumura-Hata suburban, as MBS -> UE). A single
    MBS has no interferer: its map is +inf and is drawn at the colour scale's top.

    Returns
    -------
    coords : (n,) [m]
        Node coordinates on each axis.
    sir_db : (n, n)
        ``sir_db[ix, iy]``.
    """
    g = Grid.from_scenario(scenario) if grid is None else grid
    diff = g.nodes[:, None, :] - scenario.mbs[None, :, :]
    horiz = np.linalg.norm(diff, axis=2)
    s = received_power_mw(
        scenario.p_mbs_dbm, hata_suburban(horiz, scenario.h_mbs, scenario.h_ue, scenario)
    )
    best = s.max(axis=1)
    with np.errstate(divide="ignore"):
        sir = 10.0 * np.log10(best / (s.sum(axis=1) - best))
    return g.coords, sir.reshape(g.n, g.n)


def draw_network(
    ax: Any, scenario: Scenario, label: str = "SIR of a UE at the node, MBSs only [dB]"
) -> None:
    """Draw the :func:`sir_map_db` heat map of the grid nodes, the UEs and the MBSs on ``ax``."""
    coords, sir = sir_map_db(scenario)
    finite = sir[np.isfinite(sir)]
    vmax = float(finite.max()) if finite.size else 1.0
    half = (coords[1] - coords[0]) / 2
    im = ax.imshow(
        np.where(np.isfinite(sir), sir, vmax).T,
        origin="lower",
        extent=(coords[0] - half, coords[-1] + half, coords[0] - half, coords[-1] + half),
        cmap="viridis",
    )
    ax.figure.colorbar(im, ax=ax, label=label)
    ax.scatter(scenario.ue[:, 0], scenario.ue[:, 1], s=6, c="white", alpha=0.6, label="UE")
    ax.scatter(scenario.mbs[:, 0], scenario.mbs[:, 1], s=80, marker="^", c="red", label="MBS")


#: Two trajectories closer than this everywhere [m] would hide one another in the figure
#: (about the width of a line over the 1.2 km square): the later one is drawn dashed on top.
_COINCIDE_M = 10.0
#: Line styles of the second, third... trajectory on one path.
_OVERLAY_STYLES = ("--", ":", "-.", (0, (5, 1, 1, 1)))


def _trajectory_figure(comp: Comparison) -> Any:
    """Every row's trajectory over the SIR map, coinciding ones dashed on top and labelled."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 6))
    draw_network(ax, comp.scenario)
    drawn: list[tuple[str, np.ndarray]] = []
    for name, res in comp.results.items():
        traj = res.trajectory
        if traj is None:
            continue
        pts = np.asarray(traj.sample(np.linspace(0.0, traj.T, 400)))
        same = [n for n, p in drawn if np.max(np.hypot(*(p - pts).T)) <= _COINCIDE_M]
        if same:
            style = _OVERLAY_STYLES[(len(same) - 1) % len(_OVERLAY_STYLES)]
            label = f"{name} (on {', '.join(same)})"
            ax.plot(pts[:, 0], pts[:, 1], ls=style, lw=1.3, label=label, zorder=3)
        else:
            ax.plot(pts[:, 0], pts[:, 1], lw=2.4, alpha=0.85, label=name, zorder=2)
        drawn.append((name, pts))
    ax.set(
        xlabel="x [m]", ylabel="y [m]", title=f"Trajectories, {comp.objective}, T = {comp.T:g} s"
    )
    ax.legend(loc="lower right", fontsize=7)
    return fig


def plot(comp: Comparison, out_dir: Path) -> list[Path]:
    """Write ``trajectories.png`` (over the SIR map), ``speed.png`` and ``kinematics.png``;
    return their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sc = comp.scenario
    paths = []
    fig = _trajectory_figure(comp)
    paths.append(save_figure_atomic(fig, out_dir / "trajectories.png"))
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 3.5))
    for name, res in comp.results.items():
        traj = res.trajectory
        if traj is None:
            continue
        t, v = speed_profile(traj)
        ax.step(t, v, where="mid", lw=1.2, label=name)
    ax.axhline(sc.v_max, color="k", ls="--", lw=1, label="V_max")
    ax.set(xlabel="t [s]", ylabel="speed [m/s]", title="Speed as flown (sampled every 1 s)")
    ax.legend(fontsize=7)
    paths.append(save_figure_atomic(fig, out_dir / "speed.png"))
    plt.close(fig)

    fig = kinematics_figure(comp)
    paths.append(save_figure_atomic(fig, out_dir / "kinematics.png"))
    plt.close(fig)
    return paths


def kinematic_profile(
    traj: Any, sample_dt: float = LIMITS_SAMPLE_DT, min_speed: float = TURN_MIN_SPEED
) -> dict[str, np.ndarray]:
    """Acceleration [m/s^2] and turn rate [deg/s] as flown against time, by the finite
    differences of :func:`trajopt.kinematics.kinematics` (turn rate NaN below
    ``min_speed``)."""
    m = max(2, math.ceil(traj.T / sample_dt - 1e-9))
    t = np.linspace(0.0, traj.T, m + 1)
    h = t[1] - t[0]
    v = np.diff(traj.sample(t), axis=0) / h
    speed = np.linalg.norm(v, axis=1)
    head = np.arctan2(v[:, 1], v[:, 0])
    turn = np.degrees(np.abs(np.angle(np.exp(1j * np.diff(head))))) / h
    turn[(speed[:-1] <= min_speed) | (speed[1:] <= min_speed)] = np.nan
    return {
        "t": t[1:-1],
        "accel": np.linalg.norm(np.diff(v, axis=0), axis=1) / h,
        "turn": turn,
    }


def kinematics_figure(comp: Comparison) -> Any:
    """Acceleration and turn rate as flown against time, every :data:`LIMITS_SAMPLE_DT`,
    with the limits as lines; the matplotlib Figure."""
    import matplotlib.pyplot as plt

    sc = comp.scenario
    fig, axes = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True)
    for name, res in comp.results.items():
        if res.trajectory is None:
            continue
        prof = kinematic_profile(res.trajectory)
        axes[0].plot(prof["t"], prof["accel"], lw=1.0, label=name)
        axes[1].plot(prof["t"], prof["turn"], lw=1.0, label=name)
    axes[0].axhline(sc.a_max, color="k", ls="--", lw=1, label="a_max")
    axes[1].axhline(sc.turn_rate_max_deg_s, color="k", ls="--", lw=1, label="turn rate max")
    for ax, label in zip(axes, ("acceleration [m/s^2]", "turn rate [deg/s]"), strict=True):
        ax.set(ylabel=label, yscale="symlog")
        ax.grid(alpha=0.3)
    axes[1].set(xlabel="t [s]")
    axes[0].set_title(f"Kinematics as flown (sampled every {LIMITS_SAMPLE_DT:g} s)")
    axes[0].legend(fontsize=6, ncol=2)
    fig.tight_layout()
    return fig


def convergence(res: Result) -> dict[str, Any] | None:
    """The best exact objective so far against iterations and time, from a result's stats.

    ``sca`` reports one record per subproblem (``stats["history"]``); the NLP methods one
    per stage (``stats["stages"]``: iterations, time and exact J at its end), so their
    curve has a point per stage only. Time is since the method started, its start (the
    DP) included. Returns ``{"iteration", "time_s", "objective"}`` arrays and ``"per"``
    (``"subproblem"`` or ``"stage"``), or None if the result reports neither.
    """
    stats = res.stats
    hist = stats.get("history")
    if hist:
        # None: no iterate within the limits yet (sca-ocp)
        best = [np.nan if h["best_objective"] is None else h["best_objective"] for h in hist]
        return {
            "iteration": np.arange(1, len(hist) + 1),
            "time_s": np.array([h["time_s"] for h in hist]),
            "objective": np.array(best, dtype=float),
            "per": "subproblem",
        }
    stages = stats.get("stages")
    if stages and all(isinstance(s, dict) and "exact" in s for s in stages):
        exact = np.array([s["exact"] for s in stages], dtype=float)
        exact[~np.isfinite(exact)] = -np.inf
        t0 = stats.get("dp_time_s", 0.0)
        out = {
            "iteration": np.cumsum([s["iterations"] for s in stages]),
            "time_s": t0 + np.cumsum([s["time_s"] for s in stages]),
            "objective": np.maximum.accumulate(exact),
            "per": "stage",
        }
        logs = [s.get("surrogate_per_iteration") for s in stages]
        if all(logs):
            # the backend's own log: the smoothed objective at every iteration, each stage's
            # iterations spread evenly over its time (IPOPT reports no per-iteration clock)
            it, ts, obj, done, clock = [], [], [], 0, t0
            for s, log in zip(stages, logs, strict=True):
                k = np.arange(len(log))
                it.append(done + k)
                ts.append(clock + s["time_s"] * k / max(len(log) - 1, 1))
                obj.append(np.asarray(log, dtype=float))
                done += s["iterations"]
                clock += s["time_s"]
            out["smoothed"] = {
                "iteration": np.concatenate(it),
                "time_s": np.concatenate(ts),
                "objective": np.concatenate(obj),
            }
        return out
    return None


def convergence_figure(
    comp: Comparison, methods: Sequence[str] = ("ipopt-warm", "sca", "ocp", "sca-ocp")
) -> Any:
    """Objective against iteration and against time of ``methods`` (those in ``comp`` that
    report a history), with the DP's value as a line; the matplotlib Figure, or None."""
    import matplotlib.pyplot as plt

    curves = {m: convergence(comp.results[m]) for m in methods if m in comp.results}
    curves = {m: c for m, c in curves.items() if c is not None}
    if not curves:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    for name, c in curves.items():
        style = {"marker": "o", "ms": 4} if c["per"] == "stage" else {"lw": 1.4}
        label = f"{name} (per {c['per']})"
        (line,) = axes[0].step(c["iteration"], c["objective"], where="post", label=label, **style)
        axes[1].step(c["time_s"], c["objective"], where="post", color=line.get_color(), **style)
        sm = c.get("smoothed")
        if sm is not None:
            kw = {"color": line.get_color(), "lw": 0.9, "alpha": 0.6, "ls": ":"}
            axes[0].plot(
                sm["iteration"], sm["objective"], label=f"{name} (smoothed, per iteration)", **kw
            )
            axes[1].plot(sm["time_s"], sm["objective"], **kw)
    dp = comp.results.get("dp")
    for ax in axes:
        if dp is not None and dp.objective is not None:
            ax.axhline(dp.objective, color="k", ls="--", lw=1, label="DP")
        ax.grid(alpha=0.3)
    axes[0].set(
        xlabel="iterations (IPOPT) / subproblems (SCA)",
        ylabel=f"{comp.objective}: best exact so far (dotted: smoothed)",
    )
    axes[1].set(xlabel="time since the method started [s]")
    axes[0].legend(fontsize=7)
    fig.suptitle(f"Convergence, {comp.objective}, T = {comp.T:g} s")
    fig.tight_layout()
    return fig


def plot_convergence(comp: Comparison, out_dir: str | Path) -> Path | None:
    """Write ``convergence.png`` (:func:`convergence_figure`) to ``out_dir``; its path or None."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = convergence_figure(comp)
    if fig is None:
        return None
    path = save_figure_atomic(fig, Path(out_dir) / "convergence.png")
    plt.close(fig)
    return path


def write_outputs(
    comparisons: Sequence[Comparison], out_dir: str | Path, *, figures: bool = True
) -> list[Path]:
    """Write ``compare.json``, ``compare.csv`` and the figures of the first network, atomically.

    With one network ``compare.json`` is that comparison's :meth:`Comparison.to_dict`; with
    several it is ``{"networks": [...], "aggregate": ...}`` around the same layout.
    """
    out = Path(out_dir)
    paths = [out / "compare.json", out / "compare.csv"]
    if len(comparisons) == 1:
        data: dict[str, Any] = comparisons[0].to_dict()
    else:
        first = comparisons[0]
        data = {
            "T": first.T,
            "objective": first.objective,
            "n_networks": len(comparisons),
            "aggregate": aggregate(comparisons),
            "networks": [c.to_dict() for c in comparisons],
        }
    write_json_atomic(paths[0], jsonable(data))
    write_text_atomic(paths[1], to_csv(comparisons))
    if figures:
        paths += plot(comparisons[0], out)
        conv = plot_convergence(comparisons[0], out)
        if conv is not None:
            paths.append(conv)
    return paths
