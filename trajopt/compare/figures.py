"""The comparison's figures: the trajectories over the network's SIR map (rows that would hide
one another drawn dashed on top), speed, acceleration and turn rate as flown against the
limits, and the convergence of the iterative methods. Matplotlib loads on first use."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from trajopt.formulations.grid import Grid
from trajopt.model.channel import hata_suburban, received_power_mw
from trajopt.model.scenario import Scenario
from trajopt.motion.kinematics import LIMITS_SAMPLE_DT, kinematic_profile, speed_profile
from trajopt.result import Result
from trajopt.util.io import save_figure_atomic

if TYPE_CHECKING:
    from trajopt.compare.comparison import Comparison

__all__ = [
    "convergence",
    "convergence_figure",
    "draw_network",
    "kinematics_figure",
    "plot",
    "plot_convergence",
    "sir_map_db",
    "trajectory_figure",
]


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


def trajectory_figure(comp: Comparison) -> Any:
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
    fig = trajectory_figure(comp)
    paths.append(save_figure_atomic(fig, out_dir / "trajectories.png"))
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 3.5))
    for name, res in comp.results.items():
        traj = res.trajectory
        if traj is None:
            continue
        t, v = speed_profile(traj)
        ax.plot(t, v, lw=1.2, label=name)
    ax.axhline(sc.v_max, color="k", ls="--", lw=1, label="V_max")
    ax.set(xlabel="t [s]", ylabel="speed [m/s]",
           title=f"Speed as flown (sampled every {LIMITS_SAMPLE_DT:g} s)")  # fmt: skip
    ax.legend(fontsize=7)
    paths.append(save_figure_atomic(fig, out_dir / "speed.png"))
    plt.close(fig)

    fig = kinematics_figure(comp)
    paths.append(save_figure_atomic(fig, out_dir / "kinematics.png"))
    plt.close(fig)
    return paths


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
