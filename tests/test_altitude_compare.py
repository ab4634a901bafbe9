"""A comparison with the height a decision: every row judged with its climb rate, the rows of
methods without altitude refused, and the altitude-profile figure."""

from __future__ import annotations

from pathlib import Path

import pytest
from problems import reference_scenario

from trajopt.compare import compare
from trajopt.compare.altitude_figure import altitude_figure
from trajopt.compare.figures import plot
from trajopt.motion.kinematics import LIMITS_RTOL

ALT = {"min": 60, "max": 200, "vz_max": 5, "spacing": 20}


@pytest.mark.slow
def test_compare_judges_the_climb_and_draws_the_altitude_profile(tmp_path: Path) -> None:
    comp = compare(reference_scenario(altitude=ALT), T=240.0,
                   methods=["dp", "dp+bezier", "ipopt-warm", "ipopt-kinematic", "ocp"])  # fmt: skip
    rows = {r["method"]: r for r in comp.records}
    assert rows["ipopt-kinematic"]["status"] == "refused"
    assert "cannot honour kinematic = True with altitude" in comp.table()
    assert rows["ipopt-warm"]["ok"] and rows["ipopt-warm"]["objective"] >= rows["dp"]["objective"]
    assert rows["ocp"]["ok"]
    for name in ("dp", "dp+bezier", "ipopt-warm", "ocp"):
        within = comp.results[name].stats["kinematics"]["within"]
        assert within["climb"] and within["heights"] and within["endpoint_heights"]
    # the DP's corners break a_max; the OCP keeps it and gains over the DP's Bezier curve
    assert comp.best_within_limits()["method"] == "ocp"
    paths = plot(comp, tmp_path)
    assert tmp_path / "altitude.png" in paths and (tmp_path / "altitude.png").stat().st_size > 0


def test_the_altitude_figure_draws_each_flight_with_the_range_and_the_climb_limit() -> None:
    import matplotlib.pyplot as plt

    comp = compare(reference_scenario(altitude=ALT), T=240.0, methods=["dp"])
    fig = altitude_figure(comp, {"dp": "C0"})
    top, bottom = fig.axes
    (line,) = [ln for ln in top.lines if ln.get_label() == "dp"]
    assert min(line.get_ydata()) == 60.0 and line.get_ydata()[0] == 120.0
    dz = next(ln for ln in bottom.lines if ln.get_color() == "C0").get_ydata()
    assert max(abs(dz)) <= 5.0 * (1 + LIMITS_RTOL)
    plt.close(fig)
