"""A fleet's comparison: each record's kinematics per UAV and its separation as flown, and the
figures with one colour per UAV (docs/comparison.md, *Fleets*).

A fleet's record keeps the one-UAV columns as the fleet's worst (the largest speed,
acceleration and turn rate of any UAV, each ``within_*`` flag true only if every UAV keeps
it), and adds ``kinematics`` (each UAV's verdict against its own limits), ``separation`` (the
least distance as flown, when and which two) with its CSV columns ``min_separation_m`` and
``within_separation``, which also joins ``within_limits``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from trajopt.compare.figures import PALETTE, draw_network, draw_zones, speed_axes
from trajopt.model.fleet import fleet_of
from trajopt.model.scenario import Scenario
from trajopt.motion.fleet_path import FleetPath
from trajopt.motion.fleet_verdict import fleet_kinematics, separation
from trajopt.motion.kinematics import LIMITS_SAMPLE_DT, kinematics, speed_profile
from trajopt.util.io import save_figure_atomic

if TYPE_CHECKING:
    from trajopt.compare.comparison import Comparison

__all__ = [
    "FLEET_CSV_COLUMNS",
    "UAV_COLOURS",
    "fleet_columns",
    "fleet_speed_figure",
    "fleet_trajectory_figure",
    "plot_fleet",
]

#: The columns a fleet's ``compare.csv`` adds after the one-UAV ones.
FLEET_CSV_COLUMNS: tuple[str, ...] = ("min_separation_m", "within_separation")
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
        within_separation=sep.satisfied,
    )
    return out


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
    top = float(np.max(fleet.v_max))
    for ax, name in zip(axes.flat, names, strict=False):
        path = comp.results[name].trajectory
        for u in range(fleet.n):
            c = UAV_COLOURS[u % len(UAV_COLOURS)]
            ax.plot(*speed_profile(path.member(u)), lw=1.2, color=c, label=f"UAV {u}")
            ax.axhline(float(fleet.v_max[u]), color=c, ls="--", lw=0.8)
        ax.set_title(name, fontsize=9, loc="left")
        ax.set_ylim(0.0, 1.12 * top)
        ax.grid(alpha=0.3)
    speed_axes(axes, len(names))
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=min(fleet.n, 8), fontsize=8,
               frameon=False)  # fmt: skip
    fig.suptitle(f"Speed as flown per UAV (every {LIMITS_SAMPLE_DT:g} s; dashed: its v_max)",
                 fontsize=11)  # fmt: skip
    return fig


def plot_fleet(comp: Comparison, out_dir: Path) -> list[Path]:
    """Write a fleet's ``trajectories.png`` and ``speed.png``; return their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for make, name in ((fleet_trajectory_figure, "trajectories.png"),
                       (fleet_speed_figure, "speed.png")):  # fmt: skip
        fig = make(comp)
        paths.append(save_figure_atomic(fig, out_dir / name))
        plt.close(fig)
    return paths
