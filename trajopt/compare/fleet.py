"""A fleet's comparison: each record's kinematics per UAV and its separation as flown, the
table's lines of them, and the figures with one colour per UAV (docs/comparison.md, *Fleets*).

A fleet's record keeps the one-UAV columns as the fleet's worst (the largest speed,
acceleration and turn rate of any UAV, each ``within_*`` flag true only if every UAV keeps
it), and adds ``kinematics`` (each UAV's verdict against its own limits), ``separation`` (the
least distance as flown, when and which two) with its CSV columns ``min_separation_m``,
``min_separation_at_s`` and ``within_separation``, which also joins ``within_limits``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from trajopt.compare.figures import (
    PALETTE,
    draw_network,
    draw_profile,
    draw_zones,
    kinematic_tops,
    speed_axes,
)
from trajopt.model.fleet import fleet_of
from trajopt.model.scenario import Scenario
from trajopt.motion.fleet_path import FleetPath
from trajopt.motion.fleet_verdict import fleet_kinematics, separation
from trajopt.motion.kinematics import (
    LIMIT_KEYS,
    LIMITS_SAMPLE_DT,
    VERDICT_KEYS,
    kinematic_profile,
    kinematics,
    speed_profile,
)
from trajopt.util.io import save_figure_atomic

if TYPE_CHECKING:
    from trajopt.compare.comparison import Comparison

__all__ = [
    "FLEET_CSV_COLUMNS",
    "UAV_COLOURS",
    "fleet_columns",
    "fleet_kinematics_figure",
    "fleet_lines",
    "fleet_speed_figure",
    "fleet_trajectory_figure",
    "limit_flags",
    "plot_fleet",
]

#: The columns a fleet's ``compare.csv`` adds after the one-UAV ones.
FLEET_CSV_COLUMNS: tuple[str, ...] = (
    "min_separation_m",
    "min_separation_at_s",
    "within_separation",
)
#: Each UAV's colour in a fleet's figures (UAV ``u``: ``UAV_COLOURS[u % len]``), the
#: figures' palette.
UAV_COLOURS = PALETTE
#: Largest ``max`` of the one-UAV columns, smallest ``all`` of the flags.
_WORST = ("max_speed", "speed_excess", "max_accel", "max_turn_rate_deg_s", "endpoint_error_m")


def fleet_columns(sc: Scenario, path: FleetPath) -> dict[str, Any]:
    """The record's columns of a fleet flown along ``path``: the worst UAV's kinematics,
    the per-step ones, the path length summed, the flags all-of, the per-UAV verdicts and
    the separation."""
    kin = fleet_kinematics(sc, path)
    fleet = fleet_of(sc)
    per_step = [
        kinematics(fleet.member(sc, u), path.member(u), sample_dt=sc.delta, analytic=False)
        for u in range(path.n_uavs)
    ]
    sep = separation(path, sc.separation)
    within = {k: all(x.within[k] for x in kin) for k in kin[0].within}
    within["separation"] = sep.satisfied
    out: dict[str, Any] = {k: max(getattr(x, k) for x in kin) for k in _WORST}
    out.update(
        in_square=all(x.in_square for x in kin),
        on_time=all(x.on_time for x in kin),
        path_length_m=float(sum(x.path_length_m for x in kin)),
        max_accel_per_step=max(x.max_accel for x in per_step),
        max_turn_rate_per_step_deg_s=max(x.max_turn_rate_deg_s for x in per_step),
        within_limits=within,
        kinematics=[x.to_dict() for x in kin],
        separation=sep.to_dict(),
        min_separation_m=sep.min_distance_m,
        min_separation_at_s=sep.at_s,
        within_separation=sep.satisfied,
    )
    return out


def limit_flags(within: dict[str, bool]) -> str:
    """The table's limits cell of one verdict: ``v a w s e`` for speed, acceleration, turn
    rate, square and endpoints, each ``-`` where broken, then ``p`` (separation kept) or
    ``-`` when the verdict judges it."""
    cell = "".join(c if within[k] else "-" for c, k in zip("vawse", VERDICT_KEYS, strict=True))
    if "separation" in within:
        cell += "p" if within["separation"] else "-"
    return cell


def fleet_lines(records: list[dict[str, Any]]) -> list[str]:
    """The table's lines of a fleet: per row, each UAV's limits cell (:func:`limit_flags`)
    and the least separation as flown, when and between which two."""
    lines = []
    for r in records:
        if not r.get("kinematics"):
            continue
        uavs = ", ".join(f"UAV {u} {limit_flags(k['within'])}"
                         for u, k in enumerate(r["kinematics"]))  # fmt: skip
        sep = r["separation"]
        a, b = sep["pair"]
        lines.append(
            f"per UAV: {r['method']}: {uavs}; least separation {sep['min_distance_m']:.1f} m "
            f"at t = {sep['at_s']:.1f} s (UAVs {a} and {b}; limit {sep['limit_m']:g} m, "
            + ("kept)" if sep["satisfied"] else "BROKEN)")
        )
    return lines


def _rows(comp: Comparison) -> list[str]:
    return [n for n, r in comp.results.items() if isinstance(r.trajectory, FleetPath)]


def fleet_trajectory_figure(comp: Comparison) -> Any:
    """One map panel per row, every UAV in its own colour (the same in every panel), over
    the SIR map with the no-fly zones and each UAV's start (circle) and destination (star);
    the matplotlib Figure."""
    import matplotlib.pyplot as plt

    names = _rows(comp)
    n = max(len(names), 1)
    fig, axes = plt.subplots(1, n, figsize=(3.5 * n + 1.2, 4.6), sharex=True, sharey=True,
                             squeeze=False, layout="constrained")  # fmt: skip
    fleet = fleet_of(comp.scenario)
    for ax, name in zip(axes[0], names, strict=False):
        draw_network(ax, comp.scenario, colorbar=False)
        draw_zones(ax, comp.constraints)
        res = comp.results[name]
        pts = np.asarray(res.trajectory.sample(np.linspace(0.0, res.T, 400)))
        for u in range(fleet.n):
            c = UAV_COLOURS[u % len(UAV_COLOURS)]
            ax.plot(pts[:, u, 0], pts[:, u, 1], lw=1.8, color=c, label=f"UAV {u}", zorder=3)
            (x0, y0), (x1, y1) = fleet.starts[u], fleet.destinations[u]
            ax.plot([x0], [y0], ls="none", marker="o", ms=7, mfc="white", mec=c, mew=1.5,
                    zorder=6)  # fmt: skip
            ax.plot([x1], [y1], ls="none", marker="*", ms=11, mfc="white", mec=c, mew=1.2,
                    zorder=6)  # fmt: skip
        sep = res.stats.get("separation") or {}
        least = sep.get("min_distance_m", math.nan)
        ax.set_title(f"{name}\nleast separation {least:.1f} m", fontsize=9)
        ax.set_xlabel("x [m]")
        ax.set_aspect("equal")
    axes[0][0].set_ylabel("y [m]")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=min(fleet.n, 8), fontsize=8,
               frameon=False)  # fmt: skip
    fig.suptitle(f"A fleet of {fleet.n}, {comp.objective}, T = {comp.T:g} s "
                 "(circle: start, star: destination)", fontsize=11)  # fmt: skip
    return fig


def fleet_speed_figure(comp: Comparison) -> Any:
    """Each UAV's speed as flown against time, one panel per row, every UAV in its colour,
    with its own ``v_max`` dashed; the matplotlib Figure."""
    import matplotlib.pyplot as plt

    names = _rows(comp)
    fleet = fleet_of(comp.scenario)
    ncols = 2 if len(names) > 1 else 1
    nrows = max(1, math.ceil(len(names) / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(7.2, 1.4 * nrows + 1.0), sharex=True,
                             sharey=True, squeeze=False, layout="constrained")  # fmt: skip
    for ax, name in zip(axes.flat, names, strict=False):
        _speed_panel(ax, comp, name)
        ax.set_title(name, fontsize=9, loc="left")
    speed_axes(axes, len(names))
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=min(fleet.n, 8), fontsize=8,
               frameon=False)  # fmt: skip
    fig.suptitle(f"Speed as flown per UAV (every {LIMITS_SAMPLE_DT:g} s; dashed: its v_max)",
                 fontsize=11)  # fmt: skip
    return fig


def _width(u: int) -> float:
    """UAV ``u``'s line width in the speed and kinematics panels: each UAV thinner than the
    one before and drawn over it, so that two UAVs flying alike both show."""
    return max(2.4 - 0.4 * u, 0.8)


def _speed_panel(ax: Any, comp: Comparison, name: str) -> None:
    """Row ``name``'s speed as flown per UAV on ``ax``, each UAV's ``v_max`` dashed in its
    colour (one black line when they share it)."""
    fleet = fleet_of(comp.scenario)
    path = comp.results[name].trajectory
    shared = bool(np.all(fleet.v_max == fleet.v_max[0]))
    for u in range(fleet.n):
        c = UAV_COLOURS[u % len(UAV_COLOURS)]
        ax.plot(*speed_profile(path.member(u)), lw=_width(u), color=c, label=f"UAV {u}")
        if not shared:
            ax.axhline(float(fleet.v_max[u]), color=c, ls="--", lw=0.8)
    if shared:
        ax.axhline(float(fleet.v_max[0]), color="k", ls="--", lw=0.9)
    ax.set_ylim(0.0, 1.12 * float(np.max(fleet.v_max)))
    ax.grid(alpha=0.3)


def _beyond(rec: dict[str, Any]) -> str:
    """Which UAVs of a record break which of their kinematic limits, in a few words (the
    UAVs that break the same limits named together)."""
    by_keys: dict[tuple[str, ...], list[str]] = {}
    for u, k in enumerate(rec.get("kinematics") or ()):
        keys = tuple(key for key in LIMIT_KEYS if not k["within"][key])
        if keys:
            by_keys.setdefault(keys, []).append(str(u))
    if not by_keys:
        return "every UAV within its limits"
    return "beyond the limits: " + "; ".join(
        f"UAV{'s' if len(us) > 1 else ''} {', '.join(us)} ({', '.join(keys)})"
        for keys, us in by_keys.items()
    )


def fleet_kinematics_figure(comp: Comparison) -> Any:
    """Speed, acceleration and turn rate as flown against time, one row of panels per
    comparison row, every UAV in its colour, the limits dashed (each UAV's own ``v_max``);
    the acceleration and turn-rate axes end at 2.5 times their limit (a sample beyond is a
    triangle at the top, as in the one-UAV figure), the turn rate drawn where the speed is
    at least 1 m/s. Each row's title says which UAVs break which limit and the least
    separation as flown. The matplotlib Figure."""
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    sc = comp.scenario
    names = _rows(comp)
    fleet = fleet_of(sc)
    recs = {r["method"]: r for r in comp.records}
    fig = plt.figure(figsize=(10.5, 1.9 * max(len(names), 1) + 1.0), layout="constrained")
    tops = kinematic_tops(sc)
    # a subfigure per row: its title spans the row, however long
    subs = np.atleast_1d(fig.subfigures(max(len(names), 1), 1))
    for sub, name in zip(subs, names, strict=False):
        row = sub.subplots(1, 3)
        _speed_panel(row[0], comp, name)
        path = comp.results[name].trajectory
        for u in range(fleet.n):
            prof = kinematic_profile(path.member(u))
            c = UAV_COLOURS[u % len(UAV_COLOURS)]
            for ax, key, top in zip(row[1:], ("accel", "turn"), tops, strict=True):
                draw_profile(ax, prof["t"], prof[key], top, c, lw=_width(u))
        for ax, limit, top in zip(row[1:], (sc.a_max, sc.turn_rate_max_deg_s), tops,
                                  strict=True):  # fmt: skip
            ax.axhline(limit, color="k", ls="--", lw=0.9)
            ax.set_ylim(0.0, top)
            ax.grid(alpha=0.3)
        for ax, label in zip(row, ("speed [m/s]", "accel. [m/s$^2$]", "turn rate [deg/s]"),
                             strict=True):  # fmt: skip
            ax.set_xlim(0.0, comp.T)
            ax.set_ylabel(label)
            ax.set_xlabel("t [s]" if sub is subs[len(names) - 1] else "")
        sep = recs[name]["separation"]
        sub.suptitle(f"{name}: least separation {sep['min_distance_m']:.1f} m at t = "
                     f"{sep['at_s']:.1f} s; {_beyond(recs[name])}", fontsize=9, x=0.01,
                     ha="left")  # fmt: skip
    handles = [Line2D([], [], color=UAV_COLOURS[u % len(UAV_COLOURS)], lw=_width(u))
               for u in range(fleet.n)]  # fmt: skip
    handles.append(Line2D([], [], color="k", ls="--", lw=0.9))
    labels = [f"UAV {u}" for u in range(fleet.n)] + ["limit (v_max, a_max, turn rate)"]
    fig.legend(handles, labels, loc="outside lower center", ncol=min(fleet.n + 1, 8),
               fontsize=8, frameon=False)  # fmt: skip
    fig.suptitle(f"Kinematics as flown per UAV (sampled every {LIMITS_SAMPLE_DT:g} s; ▲ beyond "
                 "the axis: a corner turned within one sample)", fontsize=10)  # fmt: skip
    return fig


def plot_fleet(comp: Comparison, out_dir: Path) -> list[Path]:
    """Write a fleet's ``trajectories.png``, ``speed.png`` and ``kinematics.png``; return
    their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for make, name in ((fleet_trajectory_figure, "trajectories.png"),
                       (fleet_speed_figure, "speed.png"),
                       (fleet_kinematics_figure, "kinematics.png")):  # fmt: skip
        fig = make(comp)
        paths.append(save_figure_atomic(fig, out_dir / name))
        plt.close(fig)
    return paths
