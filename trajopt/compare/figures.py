"""The comparison's figures: the trajectories over the network's SIR map (rows that would hide
one another drawn dashed on top), speed, acceleration and turn rate as flown against the
limits, and the convergence of the iterative methods. Matplotlib loads on first use."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from trajopt.compare.presets import GROUPS, group_of
from trajopt.formulations.grid import Grid
from trajopt.model.channel import hata_suburban, received_power_mw
from trajopt.model.scenario import Scenario
from trajopt.motion.kinematics import LIMITS_SAMPLE_DT, kinematic_profile, speed_profile
from trajopt.result import Result
from trajopt.util.io import save_figure_atomic

if TYPE_CHECKING:
    from trajopt.compare.comparison import Comparison
    from trajopt.compare.refinement import Refinement

__all__ = [
    "PALETTE",
    "convergence",
    "convergence_figure",
    "draw_endpoints",
    "draw_network",
    "draw_profile",
    "draw_zones",
    "kinematic_tops",
    "kinematics_figure",
    "plot",
    "plot_convergence",
    "plot_refinement",
    "refinement_figure",
    "row_colours",
    "row_groups",
    "sir_map_db",
    "speed_axes",
    "speed_figure",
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


#: Colours of the paths, by their place in their family's panel: the Okabe-Ito palette (told
#: apart in every common colour-vision deficiency) without its yellow, which the map's light
#: end would hide.
PALETTE = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#000000")
#: The reference path drawn faintly in every other panel.
_REFERENCE_STYLE = {"color": "0.45", "lw": 1.0, "ls": (0, (1, 1.5)), "zorder": 1.5}
#: Where the acceleration and turn-rate axes end, in multiples of their limit: the limit and
#: the smooth flights stay legible; a corner's spike (hundreds of m/s^2 over one sample) runs
#: off the axis and is marked there.
_KIN_AXIS_LIMITS = 2.5


def draw_network(
    ax: Any,
    scenario: Scenario,
    label: str = "SIR of a UE at the node, MBSs only [dB]",
    *,
    colorbar: bool = True,
) -> Any:
    """Draw the :func:`sir_map_db` heat map of the grid nodes (light greys, so that coloured
    paths stand out), the UEs and the MBSs on ``ax``; return the map's image."""
    coords, sir = sir_map_db(scenario)
    finite = sir[np.isfinite(sir)]
    vmax = float(finite.max()) if finite.size else 1.0
    vmin = float(finite.min()) if finite.size else 0.0
    half = (coords[1] - coords[0]) / 2
    im = ax.imshow(
        np.where(np.isfinite(sir), sir, vmax).T,
        origin="lower",
        extent=(coords[0] - half, coords[-1] + half, coords[0] - half, coords[-1] + half),
        cmap=_map_colours(),
        vmin=vmin,
        vmax=vmax,
    )
    if colorbar:
        ax.figure.colorbar(im, ax=ax, label=label)
    size, alpha = _ue_marker(scenario.n_ue)
    ax.scatter(scenario.ue[:, 0], scenario.ue[:, 1], s=size, c="0.25", alpha=alpha, lw=0,
               label="UE")  # fmt: skip
    ax.scatter(scenario.mbs[:, 0], scenario.mbs[:, 1], s=70, marker="^", facecolor="white",
               edgecolor="black", lw=1.2, label="MBS", zorder=4)  # fmt: skip
    return im


#: Up to this many UEs a map draws each as a dot of 5 pt^2 at alpha 0.6; beyond, the dots
#: shrink as 1 / sqrt(K) and fade, so that 10,000 UEs leave the SIR map and the paths legible.
UE_DOTS_FULL = 300


def _ue_marker(n_ue: int) -> tuple[float, float]:
    """``(size [pt^2], alpha)`` of the UE dots of a map of ``n_ue`` UEs."""
    if n_ue <= UE_DOTS_FULL:
        return 5.0, 0.6
    return max(0.4, 5.0 * math.sqrt(UE_DOTS_FULL / n_ue)), 0.35


def _map_colours() -> Any:
    """White to a mid grey (``Greys`` up to 55 %): black is for the paths and the marks."""
    from matplotlib import colormaps
    from matplotlib.colors import ListedColormap

    return ListedColormap(colormaps["Greys"](np.linspace(0.0, 0.55, 256)), name="map-greys")


def draw_zones(ax: Any, constraints: Sequence[Any]) -> list[Any]:
    """Draw every no-fly zone among ``constraints`` (discs and convex polygons) as a hatched
    patch on ``ax``; return the patches."""
    from matplotlib.patches import Circle, Polygon

    patches = []
    for c in constraints:
        if getattr(c, "type", None) != "no_fly":
            continue
        style = {"facecolor": (0.8, 0.1, 0.1, 0.18), "edgecolor": "#A00000", "lw": 1.2,
                 "hatch": "///", "zorder": 1.8}  # fmt: skip
        label = "no-fly zone" if not patches else None
        if c.is_disc:
            patch = Circle(c.center, c.radius, label=label, **style)
        else:
            patch = Polygon(np.asarray(c.polygon), closed=True, label=label, **style)
        ax.add_patch(patch)
        patches.append(patch)
    return patches


def draw_endpoints(ax: Any, scenario: Scenario) -> None:
    """Mark the mission's start (circle) and destination (star) on ``ax``."""
    (x0, y0), (x1, y1) = scenario.start, scenario.destination
    ax.plot([x0], [y0], ls="none", marker="o", ms=9, mfc="white", mec="black", mew=1.6,
            label="start", zorder=6)  # fmt: skip
    ax.plot([x1], [y1], ls="none", marker="*", ms=14, mfc="white", mec="black", mew=1.3,
            label="destination", zorder=6)  # fmt: skip


#: Two trajectories closer than this everywhere [m] would hide one another in the figure
#: (about the width of a line over the 1.2 km square): the later one is drawn dashed on top.
_COINCIDE_M = 10.0
#: Line styles of the second, third... trajectory on one path.
_OVERLAY_STYLES = ("--", ":", "-.", (0, (5, 1, 1, 1)))


def row_groups(comp: Comparison) -> dict[str, list[str]]:
    """The rows with a trajectory by family (:data:`~trajopt.compare.presets.GROUPS`, in its
    order): the panels of the trajectory and kinematics figures."""
    groups: dict[str, list[str]] = {g: [] for g in GROUPS}
    for name, res in comp.results.items():
        if res.trajectory is not None:
            groups[group_of(name)].append(name)
    return {g: names for g, names in groups.items() if names}


def row_colours(comp: Comparison) -> dict[str, str]:
    """Each row's colour: its place in its family's panel in :data:`PALETTE`, the same in
    every figure."""
    return {
        name: PALETTE[i % len(PALETTE)]
        for names in row_groups(comp).values()
        for i, name in enumerate(names)
    }


def _flown(res: Result) -> np.ndarray:
    traj = res.trajectory
    return np.asarray(traj.sample(np.linspace(0.0, traj.T, 400)))


def trajectory_figure(comp: Comparison) -> Any:
    """The trajectories over the SIR map, one panel per family of rows, with the no-fly
    zones, the start and the destination; coinciding paths dashed on top and labelled; the
    legends outside the maps. The matplotlib Figure."""
    import matplotlib.pyplot as plt

    groups = row_groups(comp)
    colours = row_colours(comp)
    n = max(len(groups), 1)
    fig, axes = plt.subplots(
        1, n, figsize=(3.7 * n + 1.6, 5.0), sharex=True, sharey=True, squeeze=False,
        layout="constrained",
    )  # fmt: skip
    ref = comp.reference if comp.reference in comp.results else None
    im = None
    for ax, (group, names) in zip(axes[0], groups.items(), strict=False):
        im = draw_network(ax, comp.scenario, colorbar=False)
        draw_zones(ax, comp.constraints)
        draw_endpoints(ax, comp.scenario)
        if ref is not None and ref not in names and comp.results[ref].trajectory is not None:
            pts = _flown(comp.results[ref])
            ax.plot(pts[:, 0], pts[:, 1], label=f"{ref} (reference)", **_REFERENCE_STYLE)
        drawn: list[tuple[str, np.ndarray]] = []
        for i, name in enumerate(names):
            pts = _flown(comp.results[name])
            same = [m for m, p in drawn if np.max(np.hypot(*(p - pts).T)) <= _COINCIDE_M]
            if same:
                style = _OVERLAY_STYLES[(len(same) - 1) % len(_OVERLAY_STYLES)]
                ax.plot(pts[:, 0], pts[:, 1], ls=style, lw=1.4, color=colours[name],
                        label=f"{name} (on {', '.join(same)})", zorder=3)  # fmt: skip
            else:
                # each path thinner than the one before and on top of it: a path close to
                # an earlier one leaves that one showing as its border
                lw = max(3.6 - 0.9 * i, 1.2)
                ax.plot(pts[:, 0], pts[:, 1], lw=lw, color=colours[name], label=name,
                        zorder=2 + 0.01 * i, solid_capstyle="butt")  # fmt: skip
            drawn.append((name, pts))
        ax.set_title(GROUPS[group], fontsize=10)
        ax.set_xlabel("x [m]")
        ax.set_aspect("equal")
        paths = [(h, lab) for h, lab in zip(*ax.get_legend_handles_labels(), strict=True)
                 if lab not in _MAP_LABELS]  # fmt: skip
        ax.legend(*zip(*paths, strict=True), loc="upper center", bbox_to_anchor=(0.5, -0.11),
                  ncol=2, fontsize=8, frameon=False)  # fmt: skip
    axes[0][0].set_ylabel("y [m]")
    if im is not None:
        fig.colorbar(im, ax=axes[0].tolist(), shrink=0.7, label="SIR of a UE at the node, "
                     "MBSs only [dB]")  # fmt: skip
    handles = {lab: h for h, lab in zip(*axes[0][0].get_legend_handles_labels(), strict=True)}
    handles |= {lab: h for ax in axes[0] for h, lab in zip(*_patch_handles(ax), strict=True)}
    if "UE" in handles:  # a dot of the legend's size, however small the map's dots are
        from matplotlib.lines import Line2D

        handles["UE"] = Line2D([], [], ls="", marker="o", ms=2.5, mew=0, color="0.25")
    shown = [lab for lab in _MAP_LABELS if lab in handles]
    # beside the colour bar, apart from the panels' own legends below them
    fig.legend([handles[lab] for lab in shown], shown, loc="outside right lower",
               fontsize=8, frameon=False)  # fmt: skip
    fig.suptitle(f"Trajectories, {comp.objective}, T = {comp.T:g} s", fontsize=11)
    return fig


#: What the trajectory figure's shared legend names (the map's and the mission's marks).
_MAP_LABELS = ("UE", "MBS", "start", "destination", "no-fly zone")


def _patch_handles(ax: Any) -> tuple[list[Any], list[str]]:
    patches = [p for p in ax.patches if p.get_label() in _MAP_LABELS]
    return patches, [p.get_label() for p in patches]


def plot(comp: Comparison, out_dir: Path) -> list[Path]:
    """Write ``trajectories.png`` (over the SIR map), ``speed.png`` and ``kinematics.png``
    (and ``altitude.png``, the height profiles, when the height is a decision); return their
    paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    figures = [
        (trajectory_figure, "trajectories.png"),
        (speed_figure, "speed.png"),
        (kinematics_figure, "kinematics.png"),
    ]
    if comp.scenario.altitude is not None:
        from trajopt.compare.altitude_figure import altitude_figure

        names = [n for group in row_groups(comp).values() for n in group]
        colours = row_colours(comp)
        figures.append((lambda c: altitude_figure(c, {n: colours[n] for n in names}),
                        "altitude.png"))  # fmt: skip
    for make, name in figures:
        fig = make(comp)
        paths.append(save_figure_atomic(fig, out_dir / name))
        plt.close(fig)
    return paths


def speed_figure(comp: Comparison) -> Any:
    """Speed as flown against time, one panel per row (the reference faintly in each), with
    ``V_max``; the matplotlib Figure."""
    import matplotlib.pyplot as plt

    colours = row_colours(comp)
    names = [n for names in row_groups(comp).values() for n in names]
    ncols = 2 if len(names) > 1 else 1
    nrows = max(1, math.ceil(len(names) / ncols))
    fig, axes = plt.subplots(
        nrows, ncols, figsize=(7.2, 1.25 * nrows + 1.0), sharex=True, sharey=True,
        squeeze=False, layout="constrained",
    )  # fmt: skip
    ref = comp.reference if comp.reference in comp.results else None
    ref_speed = None if ref is None else speed_profile(comp.results[ref].trajectory)
    v_max = comp.scenario.v_max
    for ax, name in zip(axes.flat, names, strict=False):
        if ref_speed is not None and name != ref:
            ax.plot(*ref_speed, label=f"{ref} (reference)", **_REFERENCE_STYLE)
        t, v = speed_profile(comp.results[name].trajectory)
        ax.plot(t, v, lw=1.3, color=colours[name], zorder=2)
        ax.axhline(v_max, color="k", ls="--", lw=0.9, label=r"$V_{\max}$")
        ax.set_title(name, fontsize=9, loc="left", color=colours[name])
        ax.set_ylim(0.0, 1.12 * v_max)
        ax.set_yticks(np.arange(0.0, v_max + 1e-9, 5.0))
        ax.grid(alpha=0.3)
    speed_axes(axes, len(names))
    from matplotlib.lines import Line2D

    handles, labels = _legend_entries(axes.flat)
    own = Line2D([], [], color="0.15", lw=1.3)  # each panel's row, in its family's colour
    fig.legend([own, *handles], ["the panel's row (its colour in every figure)", *labels],
               loc="outside lower center", ncol=len(labels) + 1, fontsize=8,
               frameon=False)  # fmt: skip
    fig.suptitle(f"Speed as flown (sampled every {LIMITS_SAMPLE_DT:g} s)", fontsize=11)
    return fig


def speed_axes(axes: Any, n_used: int) -> None:
    """Hide a speed figure's panels beyond the first ``n_used`` and label its axes."""
    for ax in axes.flat[n_used:]:
        ax.set_visible(False)
    for ax in axes[:, 0]:
        ax.set_ylabel("speed [m/s]")
    for ax in axes[-1, :]:
        ax.set_xlabel("t [s]")


def _legend_entries(axes: Any) -> tuple[list[Any], list[str]]:
    """The distinct legend entries of ``axes``, first seen first (the row's own line once)."""
    seen: dict[str, Any] = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            seen.setdefault(lab, h)
    return list(seen.values()), list(seen)


def _same_profile(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    """Whether two kinematic profiles are the same samples (NaN where undefined alike)."""
    return all(
        a[k].shape == b[k].shape and np.allclose(a[k], b[k], equal_nan=True)
        for k in ("t", "accel", "turn")
    )


def kinematic_tops(scenario: Scenario) -> tuple[float, float]:
    """Where the acceleration [m/s^2] and turn-rate [deg/s] axes end: 2.5 times the limits."""
    return (_KIN_AXIS_LIMITS * scenario.a_max, _KIN_AXIS_LIMITS * scenario.turn_rate_max_deg_s)


def draw_profile(
    ax: Any, t: np.ndarray, y: np.ndarray, top: float, colour: str, **style: Any
) -> None:
    """Plot the profile ``y`` against ``t`` in ``colour`` on ``ax``, a sample beyond the
    axis's ``top`` marked by a triangle there (``style``: the line's, its label too)."""
    ax.plot(t, y, color=colour, **style)
    off = y > top
    if off.any():
        ax.plot(t[off], np.full(off.sum(), top), ls="none", marker="^", ms=4, color=colour,
                clip_on=False, zorder=5)  # fmt: skip


def kinematics_figure(comp: Comparison) -> Any:
    """Acceleration and turn rate as flown against time, every :data:`LIMITS_SAMPLE_DT`, one
    row of panels per family of rows, on linear axes from 0 to 2.5 times the limit (a sample
    beyond is marked by a triangle at the top), with the limits as lines; the turn rate
    where it is defined (the speed at least 1 m/s). The matplotlib Figure."""
    import matplotlib.pyplot as plt

    sc = comp.scenario
    groups = row_groups(comp)
    colours = row_colours(comp)
    nrows = max(len(groups), 1)
    fig, axes = plt.subplots(
        nrows, 2, figsize=(7.6, 1.9 * nrows + 1.0), sharex=True, squeeze=False,
        layout="constrained",
    )  # fmt: skip
    tops = kinematic_tops(sc)
    for row, (group, names) in zip(axes, groups.items(), strict=False):
        drawn: list[tuple[str, dict[str, np.ndarray]]] = []
        for name in names:
            prof = kinematic_profile(comp.results[name].trajectory)
            # a flight of the same kinematics as an earlier one (the MIP's and the DP's
            # path) dashed on top of it, and said so
            same = [m for m, p in drawn if _same_profile(p, prof)]
            style = {"ls": "--", "lw": 1.2} if same else {"lw": 1.0}
            label = f"{name} (= {', '.join(same)})" if same else name
            drawn.append((name, prof))
            for ax, key, top in zip(row, ("accel", "turn"), tops, strict=True):
                draw_profile(ax, prof["t"], prof[key], top, colours[name], label=label, **style)
        row[0].axhline(sc.a_max, color="k", ls="--", lw=0.9, label=r"limit ($a_{\max}$, "
                       r"$\omega_{\max}$)")  # fmt: skip
        row[1].axhline(sc.turn_rate_max_deg_s, color="k", ls="--", lw=0.9)
        for ax, top in zip(row, tops, strict=True):
            ax.set_ylim(0.0, top)
            ax.grid(alpha=0.3)
        row[0].set_ylabel("acceleration [m/s$^2$]")
        row[1].set_ylabel("turn rate [deg/s]")
        row[1].legend(*row[0].get_legend_handles_labels(), title=GROUPS[group],
                      title_fontsize=8, fontsize=8, loc="center left",
                      bbox_to_anchor=(1.02, 0.5), frameon=False)  # fmt: skip
    axes[0][0].set_title("acceleration as flown", fontsize=9)
    axes[0][1].set_title("turn rate as flown (undefined, so not drawn,\nwhere the speed is "
                         "below 1 m/s)", fontsize=9)  # fmt: skip
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(
        f"Kinematics as flown (sampled every {LIMITS_SAMPLE_DT:g} s; ▲ beyond the axis: a "
        "corner turned within one sample)",
        fontsize=10,
    )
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


def refinement_figure(study: Refinement) -> Any:
    """The refinement study: the DP's optimum ``J*(h)`` rising and, with the bound, the
    certified upper bound ``UB(h)`` falling as the spacing ``h`` shrinks (left; the reference
    methods as lines), and the certified gap ``(UB(h) - J*(h)) / |J*(h)|`` (right, log scale);
    the matplotlib Figure."""
    import matplotlib.pyplot as plt

    rows = sorted(study.rows, key=lambda r: -r.spacing)  # coarse to fine, left to right
    h = np.array([r.spacing for r in rows])
    dp = np.array([r.objective for r in rows])
    panels = 2 if study.bounded else 1
    fig, axes = plt.subplots(1, panels, figsize=(5.2 * panels, 4.0), squeeze=False)
    ax = axes[0, 0]
    ax.plot(h, dp, "o-", color=PALETTE[0], label="DP optimum $J^*(h)$ (grid $h$)")
    if study.bounded:
        ub = np.array([r.bound for r in rows])
        ax.plot(h, ub, "s-", color=PALETTE[1], label="certified upper bound $UB(h)$ (cells $h$)")
        band = study.certified()
        if band is not None:  # the optimum: above the best J found, below the least UB
            ax.axhspan(band[0], band[1], color=PALETTE[1], alpha=0.18, lw=0,
                       label=f"optimum certified in [{band[0]:.6g}, {band[1]:.6g}]")  # fmt: skip
    for i, ref in enumerate(r for r in study.reference if r.objective is not None):
        ax.axhline(ref.objective, ls="--", lw=1, color=PALETTE[2 + i % (len(PALETTE) - 2)],
                   label=f"{ref.method} ({ref.objective:.6g})")  # fmt: skip
    ax.set_xscale("log")
    ax.invert_xaxis()
    ax.set_xticks(h, [f"{x:g}" for x in h])
    ax.minorticks_off()
    ax.set(xlabel="spacing h [m] (finer to the right)",
           ylabel=f"{study.objective_name} objective J")  # fmt: skip
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    if study.bounded:
        gap = np.array([r.certified_gap for r in rows])
        right = axes[0, 1]
        right.plot(h, 100.0 * gap, "o-", color=PALETTE[1], label="(UB(h) - J*(h)) / |J*(h)|")
        band = study.certified()
        if band is not None:
            best, least = band
            right.axhline(100.0 * (least - best) / abs(best), ls=":", color="k", lw=1,
                          label="least UB over best J found")  # fmt: skip
        right.set_xscale("log")
        right.set_yscale("log")
        right.invert_xaxis()
        right.set_xticks(h, [f"{x:g}" for x in h])
        right.minorticks_off()
        right.set(xlabel="spacing h [m] (finer to the right)", ylabel="certified gap [%]")
        right.grid(alpha=0.3, which="both")
        right.legend(fontsize=7)
    fig.suptitle(f"Grid refinement, {study.objective_name}, T = {study.T:g} s")
    fig.tight_layout()
    return fig


def plot_refinement(study: Refinement, out_dir: str | Path) -> Path:
    """Write ``refinement.png`` (:func:`refinement_figure`) to ``out_dir``; its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = refinement_figure(study)
    path = save_figure_atomic(fig, Path(out_dir) / "refinement.png")
    plt.close(fig)
    return path
