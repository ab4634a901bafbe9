"""The comparison's figures, read from their Matplotlib objects: one panel per family or per
row, the problem's no-fly zones and the mission's ends drawn, legends outside the data, linear
axes from zero with the limits, distinguishable colours."""

from __future__ import annotations

import itertools
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.colors import to_rgb
from matplotlib.patches import Circle, Polygon
from problems import random_scenario
from tolerances import TOL

import trajopt
from trajopt.compare import comparison as cmp
from trajopt.compare import figures
from trajopt.compare.presets import COMPARE_METHODS, GROUPS, group_of

T = 160.0
DISC = trajopt.NoFly(center=(420.0, 520.0), radius=110.0)
SQUARE = trajopt.NoFly(polygon=[(650.0, 150.0), (850.0, 150.0), (850.0, 350.0), (650.0, 350.0)])


@pytest.fixture(scope="module")
def families() -> cmp.Comparison:
    """A row of every family (the DP and the MIP on one path)."""
    sc = random_scenario(11, n_mbs=3, n_ue=30)
    return cmp.compare(sc, T, "pf", ["dp", "dp+bezier", "mip", "ipopt-warm", "sca", "ocp"])


@pytest.fixture(scope="module")
def posed() -> cmp.Comparison:
    problem = trajopt.Problem(random_scenario(11, n_mbs=3, n_ue=30), T, "pf", [DISC, SQUARE])
    return cmp.compare(problem, methods=["dp", "dp+bezier"])


def _drawn(fig: plt.Figure) -> None:
    fig.canvas.draw()  # lays the figure out: extents are final


def _inside(inner, outer) -> bool:
    return (inner.x0 >= outer.x0 - 1 and inner.x1 <= outer.x1 + 1
            and inner.y0 >= outer.y0 - 1 and inner.y1 <= outer.y1 + 1)  # fmt: skip


def _overlap(a, b) -> bool:
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


def _maps(fig: plt.Figure) -> list:
    return [ax for ax in fig.axes if ax.images]


@pytest.mark.slow
def test_trajectories_one_panel_per_family(families: cmp.Comparison) -> None:
    fig = families.plot()
    _drawn(fig)
    maps = _maps(fig)
    groups = figures.row_groups(families)
    assert [ax.get_title() for ax in maps] == [GROUPS[g] for g in groups]
    assert len(groups) == 3  # grid, waypoints, dynamics: no panel holds every path
    labelled = []
    for ax, names in zip(maps, groups.values(), strict=True):
        legend = ax.get_legend()
        labels = [t.get_text() for t in legend.get_texts()]
        labelled += [lab.split(" (")[0] for lab in labels if not lab.endswith("(reference)")]
        # the legend lies outside the map, below it
        box, frame = legend.get_window_extent(), ax.get_window_extent()
        assert box.y1 <= frame.y0 and not _overlap(box, frame)
        # the start and the destination marked on every panel
        marks = {ln.get_label(): ln for ln in ax.get_lines()}
        assert marks["start"].get_marker() == "o" and marks["destination"].get_marker() == "*"
        assert tuple(marks["start"].get_xydata()[0]) == tuple(families.scenario.start)
        assert tuple(marks["destination"].get_xydata()[0]) == tuple(families.scenario.destination)
        # the panel's rows in distinct colours, the reference faint in the others
        colours = [to_rgb(marks[n].get_color()) for n in names if n in marks]
        assert len(set(colours)) == len(colours)
        if "dp" not in names:
            assert "dp (reference)" in marks
    assert sorted(labelled) == sorted(n for names in groups.values() for n in names)
    # the map's shared legend outside every panel, below the title
    (shared,) = fig.legends
    box = shared.get_window_extent()
    assert {t.get_text() for t in shared.get_texts()} >= {"UE", "MBS", "start", "destination"}
    assert not any(_overlap(box, ax.get_window_extent()) for ax in fig.axes)
    assert not _overlap(box, fig._suptitle.get_window_extent())
    plt.close(fig)


def test_trajectories_draw_the_zones(posed: cmp.Comparison) -> None:
    fig = posed.plot()
    (ax,) = _maps(fig)
    circles = [p for p in ax.patches if isinstance(p, Circle)]
    polygons = [p for p in ax.patches if isinstance(p, Polygon)]
    assert len(circles) == 1 and circles[0].center == DISC.center
    assert circles[0].radius == DISC.radius
    assert len(polygons) == 1
    verts = polygons[0].get_xy()[:-1]  # closed: the first vertex repeated
    assert sorted(map(tuple, verts)) == sorted(SQUARE.polygon)
    assert [p.get_label() for p in ax.patches].count("no-fly zone") == 1
    assert "no-fly zone" in [t.get_text() for t in fig.legends[0].get_texts()]
    plt.close(fig)


def test_speed_has_a_panel_per_row(families: cmp.Comparison) -> None:
    fig = figures.speed_figure(families)
    _drawn(fig)
    shown = [ax for ax in fig.axes if ax.get_visible()]
    names = [n for ns in figures.row_groups(families).values() for n in ns]
    assert [ax.get_title(loc="left") for ax in shown] == names
    colours = figures.row_colours(families)
    v_max = families.scenario.v_max
    for ax, name in zip(shown, names, strict=True):
        assert ax.get_yscale() == "linear" and ax.get_ylim()[0] == 0.0
        assert ax.get_ylim()[1] > v_max
        lines = [ln for ln in ax.get_lines() if ln.get_color() == colours[name]]
        assert len(lines) == 1  # the row itself; the reference and V_max are grey and black
        _t, v = figures.speed_profile(families.results[name].trajectory)
        np.testing.assert_array_equal(lines[0].get_ydata(), v)
    (legend,) = fig.legends
    assert not any(_overlap(legend.get_window_extent(), ax.get_window_extent()) for ax in shown)
    plt.close(fig)


def _lab(colour: str) -> np.ndarray:
    """CIE L*a*b* (D65) of an sRGB colour: an oracle of perceived colour differences."""
    rgb = np.array(to_rgb(colour))
    lin = np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)
    srgb_to_xyz = np.array(
        [[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]]
    )
    xyz = srgb_to_xyz @ lin / np.array([0.95047, 1.0, 1.08883])
    d = 6 / 29
    f = np.where(xyz > d**3, np.cbrt(xyz), xyz / (3 * d**2) + 4 / 29)
    return np.array([116 * f[1] - 16, 500 * (f[0] - f[1]), 200 * (f[1] - f[2])])


def test_colours_are_distinguishable(families: cmp.Comparison) -> None:
    """Within a family's panel (and so within each row of the kinematics figure) no two rows
    share a hue; the old figure's two blues are not far enough apart to pass."""
    assert np.linalg.norm(_lab("tab:blue") - _lab("tab:cyan")) < TOL["colour_delta_e_min"]
    colours = figures.row_colours(families)
    for names in figures.row_groups(families).values():
        for a, b in itertools.combinations(names, 2):
            gap = np.linalg.norm(_lab(colours[a]) - _lab(colours[b]))
            assert gap >= TOL["colour_delta_e_min"], (a, b, colours[a], colours[b])
    # a family of the presets has at most four rows: the palette's first four suffice
    sizes = {g: sum(row.group == g for row in COMPARE_METHODS.values()) for g in GROUPS}
    assert max(sizes.values()) <= 4
    for a, b in itertools.combinations(figures.PALETTE[:4], 2):
        assert np.linalg.norm(_lab(a) - _lab(b)) >= TOL["colour_delta_e_min"], (a, b)


def test_kinematics_linear_axes_from_zero_with_the_limits(families: cmp.Comparison) -> None:
    sc = families.scenario
    fig = figures.kinematics_figure(families)
    _drawn(fig)
    grid = [ax for ax in fig.axes if ax.get_visible()]
    groups = figures.row_groups(families)
    assert len(grid) == 2 * len(groups)
    tops = (figures._KIN_AXIS_LIMITS * sc.a_max, figures._KIN_AXIS_LIMITS * sc.turn_rate_max_deg_s)
    for i, ax in enumerate(grid):
        top = tops[i % 2]
        assert ax.get_yscale() == "linear"
        assert ax.get_ylim() == (0.0, top)
        assert all(t >= 0 for t in ax.get_yticks() if t <= top)  # no negative ticks
        limit = sc.a_max if i % 2 == 0 else sc.turn_rate_max_deg_s
        assert any(np.all(np.asarray(ln.get_ydata()) == limit) for ln in ax.get_lines())
    assert grid[0].get_ylabel() == "acceleration [m/s$^2$]"
    assert "below 1 m/s" in grid[1].get_title()
    # every legend readable, outside the data, to the right of its row
    for row in range(len(groups)):
        left, right = grid[2 * row], grid[2 * row + 1]
        legend = right.get_legend()
        assert legend.get_texts()[0].get_fontsize() >= 8
        assert legend.get_window_extent().x0 >= right.get_window_extent().x1
        assert left.get_legend() is None
    plt.close(fig)


def test_kinematics_marks_what_runs_off_the_axis(families: cmp.Comparison) -> None:
    """The DP turns its corners within one sample (hundreds of m/s^2): its spikes run off
    the axis and are marked at its top; the OCP keeps its limits and has no mark."""
    sc = families.scenario
    fig = figures.kinematics_figure(families)
    colours = figures.row_colours(families)
    groups = list(figures.row_groups(families))
    accel_grid = fig.axes[2 * groups.index("grid")]
    top = accel_grid.get_ylim()[1]
    marks = [ln for ln in accel_grid.get_lines() if ln.get_marker() == "^"]
    assert marks and all(np.all(ln.get_ydata() == top) for ln in marks)
    assert colours["dp"] in {ln.get_color() for ln in marks}
    dp_max = families.records[0]["max_accel"]
    assert dp_max > top > sc.a_max
    accel_ocp = fig.axes[2 * groups.index("dynamics")]
    assert not [ln for ln in accel_ocp.get_lines() if ln.get_marker() == "^"]
    # the turn rate's gap: no value where the speed is below 1 m/s
    (turn,) = [
        ln for ln in fig.axes[2 * groups.index("dynamics") + 1].get_lines()
        if ln.get_label() == "ocp"
    ]  # fmt: skip
    traj = families.results["ocp"].trajectory
    speed = np.linalg.norm(traj.velocity(turn.get_xdata()), axis=1)
    assert np.all(np.isnan(turn.get_ydata()[speed < 1.0]))
    assert np.any(speed < 1.0)  # the OCP hovers: there is a gap to explain
    plt.close(fig)


@pytest.mark.slow
def test_the_files_are_written(families: cmp.Comparison, tmp_path: Path) -> None:
    paths = figures.plot(families, tmp_path)
    assert [p.name for p in paths] == ["trajectories.png", "speed.png", "kinematics.png"]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_row_outside_the_presets_is_drawn_as_other(families: cmp.Comparison) -> None:
    assert group_of("my-own-row") == "other" and group_of("ocp") == "dynamics"


def test_a_dense_network_draws_smaller_fainter_ue_dots() -> None:
    """10,000 UEs at the paper's dot would hide the SIR map and the paths beneath them."""
    drawn = {}
    for n_ue in (100, 10_000):
        fig, ax = plt.subplots()
        figures.draw_network(ax, random_scenario(3, n_ue=n_ue, grid_spacing=100.0))
        dots = next(c for c in ax.collections if c.get_label() == "UE")
        drawn[n_ue] = (float(dots.get_sizes()[0]), float(dots.get_alpha()))
        plt.close(fig)
    assert drawn[10_000][0] < drawn[100][0] / 5 and drawn[10_000][1] < drawn[100][1]
