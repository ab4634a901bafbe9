"""The altitude-profile figure of a comparison whose scenario makes the height a decision:
each row's height as flown against time, with the range ``[min, max]`` and the levels, and
its vertical speed against ``V_z`` (docs/model.md, *Altitude as a decision*)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from trajopt.motion.altitude_path import is_3d
from trajopt.motion.kinematics import LIMITS_SAMPLE_DT

if TYPE_CHECKING:
    from trajopt.compare.comparison import Comparison

__all__ = ["altitude_figure"]


def altitude_figure(comp: Comparison, colours: dict[str, str]) -> Any:
    """Height [m] and vertical speed [m/s] as flown against time, each row of ``colours``
    (``{row: colour}``, in the figures' order) that has a flight; the matplotlib Figure."""
    import matplotlib.pyplot as plt

    alt = comp.scenario.altitude
    assert alt is not None
    fig, (top, bottom) = plt.subplots(
        2, 1, figsize=(7.2, 5.0), sharex=True, layout="constrained", height_ratios=(2, 1)
    )
    for level in alt.levels:
        top.axhline(level, color="0.85", lw=0.6, zorder=0)
    for h in (alt.min, alt.max):
        top.axhline(h, color="k", ls="--", lw=0.9)
    for v in (alt.vz_max, -alt.vz_max):
        bottom.axhline(v, color="k", ls="--", lw=0.9)
    for name in colours:
        res = comp.results.get(name)
        traj = None if res is None else res.trajectory
        if traj is None or not is_3d(traj):
            continue
        m = max(1, int(np.ceil(traj.T / LIMITS_SAMPLE_DT - 1e-9)))
        t = np.linspace(0.0, traj.T, m + 1)
        h = np.asarray(traj.sample(t))[:, 2]
        top.plot(t, h, lw=1.3, color=colours[name], label=name)
        bottom.plot(0.5 * (t[1:] + t[:-1]), np.diff(h) / (t[1] - t[0]), lw=1.0,
                    color=colours[name])  # fmt: skip
    top.set_ylabel("height [m]")
    top.set_ylim(alt.min - 0.08 * (alt.max - alt.min), alt.max + 0.08 * (alt.max - alt.min))
    bottom.set_ylabel("dh/dt [m/s]")
    bottom.set_ylim(-1.3 * alt.vz_max, 1.3 * alt.vz_max)
    bottom.set_xlabel("t [s]")
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
    top.legend(loc="upper right", fontsize=8, frameon=False)
    fig.suptitle(
        f"Altitude as flown: [{alt.min:g}, {alt.max:g}] m (levels every {alt.spacing:g} m), "
        f"|dh/dt| <= {alt.vz_max:g} m/s",
        fontsize=11,
    )
    return fig
