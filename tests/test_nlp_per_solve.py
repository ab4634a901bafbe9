"""The waypoint NLP's data fixed per solve, picked at each solve's start.

A no-fly polygon as lines: both ends of every segment beyond one supporting line of the zone.
The rows admit only segments outside the zone (sampled and checked by a formula typed in the
tests), the lines keep the segments they are picked on, the pipeline uses them from a start
that keeps the zone and never ends below that start, and a start inside the zone takes the
smooth form. A path budget as the majoriser ``sum (|d|^2 / s + s) / 2`` of the start's
lengths: never below the length, equal to it at the start but for a hover's ``s_min / 2``."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from problems import kept_as_flown, polygon_depth
from tolerances import TOL

import trajopt
from trajopt.formulations.smooth_side import PATH_HOVER_M
from trajopt.formulations.waypoints import transcription
from trajopt.status import Status

T = 240.0
PAPER_POLYGON = trajopt.NoFly(polygon=[(0, 600), (200, 560), (260, 760), (60, 800)])
#: Block label of the cut form's rows.
CUT_ROWS = "segments beyond a line"


def _outside_segments(rng: np.random.Generator, zone: trajopt.NoFly, m: int) -> np.ndarray:
    """``m`` random segments ``(m, 2, 2)`` [m] near the zone whose 400 samples each keep it
    (some of them touching it: an end on a face)."""
    verts = np.asarray(zone.polygon)
    out = []
    while len(out) < m:
        seg = verts.mean(axis=0) + rng.uniform(-300, 300, (2, 2))
        if len(out) % 4 == 0:  # an end on a face: the clearance 0 a DP path has
            j = rng.integers(len(verts))
            seg[0] = verts[j] + rng.uniform(0, 1) * (verts[(j + 1) % len(verts)] - verts[j])
        pts = seg[0] + np.linspace(0, 1, 400)[:, None] * (seg[1] - seg[0])
        if polygon_depth(pts, zone.polygon).max() <= TOL["nofly_abs_m"]:
            out.append(seg)
    return np.asarray(out)


def test_the_lines_support_the_zone_and_keep_the_segments_they_are_picked_on():
    rng = np.random.default_rng(0)
    zone = PAPER_POLYGON
    seg = _outside_segments(rng, zone, 60)
    a, b = zone.separating_lines(seg[:, 0], seg[:, 1])
    np.testing.assert_allclose(np.hypot(a[:, 0], a[:, 1]), 1.0, rtol=1e-12)
    # the zone's vertices on the near side, one on the line: a supporting line
    vals = a @ np.asarray(zone.polygon).T - b[:, None]
    assert vals.max() <= 1e-9 and np.abs(vals.max(axis=1)).max() <= 1e-9
    # both ends beyond it (up to the tie tolerance on a touching segment)
    ends = np.einsum("sk,sek->se", a, seg) - b[:, None]
    assert ends.min() >= -1e-6


def test_segments_the_rows_admit_keep_the_zone_as_sampled():
    """Waypoints near the zone, the lines picked on a path that keeps it: wherever the
    rows hold, 200 samples of every segment are outside the polygon."""
    sc = trajopt.make_scenario(0)
    tr = transcription(sc, 30, "pf", constraints=(PAPER_POLYGON,), per_solve=True)
    (what, k), sl = tr.side.blocks[0], tr.side.slices[0]
    assert CUT_ROWS in what and k == 2 * 29 and len(tr.per_solve_fills) == 1
    rows = ca.Function("rows", [tr.nlp["x"], tr.nlp["p"]], [tr.nlp["g"][tr.n_g - tr.n_side :]])
    keep = np.asarray(trajopt.solve(trajopt.Problem(sc, T, "pf", [PAPER_POLYGON]), "dp").waypoints)
    p = tr.params(2.0, 0.005, at=keep)
    rng = np.random.default_rng(1)
    admitted = 0
    for _ in range(200):
        wp = keep + rng.normal(0.0, 15.0, keep.shape) * (rng.uniform(size=(31, 1)) < 0.3)
        wp[0], wp[-1] = keep[0], keep[-1]
        g = np.asarray(rows(tr.pack(wp), p)).ravel()[sl]
        if g.min() < 0:
            continue
        admitted += 1
        s = np.linspace(0, 1, 200)[None, :, None]
        pts = (wp[:-1, None] + s * (wp[1:] - wp[:-1])[:, None]).reshape(-1, 2)
        assert polygon_depth(pts, PAPER_POLYGON.polygon).max() <= TOL["nofly_abs_m"]
    assert admitted >= 20  # the check saw paths the rows admit, not only refusals


def test_from_the_dp_the_cut_form_keeps_the_zone_and_never_ends_below_the_start():
    sc = trajopt.make_scenario(0)
    problem = trajopt.Problem(sc, T, "pf", [PAPER_POLYGON])
    res = trajopt.solve(problem, "ipopt")
    assert res.ok and res.stats["start"] == "dp", res.message
    assert kept_as_flown(sc, res, PAPER_POLYGON, (0.1,)) and res.constraints_ok
    assert res.status is not Status.BELOW_REFERENCE
    assert res.objective >= res.stats["dp_value"] - TOL["objective_rel"] * abs(res.objective)
    cut = transcription(sc, problem.n_steps, "pf", constraints=(PAPER_POLYGON,), per_solve=True)
    assert res.stats["n_g"] == cut.n_g  # the run's programme is the cut form's


@pytest.mark.slow
def test_a_start_inside_the_zone_takes_the_smooth_form():
    """The straight line through a square zone on the paper network: no lines can be
    picked on it, so the run takes the smooth form (sub-node points) and finds its way out."""
    sc = trajopt.make_scenario(0)
    s, d = np.asarray(sc.start, float), np.asarray(sc.destination, float)
    c = s + 0.5 * (d - s)
    zone = trajopt.NoFly(
        polygon=[tuple(c + v) for v in ((-60, -60), (60, -60), (60, 60), (-60, 60))]
    )
    problem = trajopt.Problem(sc, T, "pf", [zone])
    res = trajopt.solve(problem, "ipopt", warm_start="line")
    smooth = transcription(sc, problem.n_steps, "pf", constraints=(zone,))
    assert res.stats["n_g"] == smooth.n_g
    assert res.ok and kept_as_flown(sc, res, zone, (0.1,)), res.message


def test_the_path_majoriser_bounds_the_length_and_is_tight_at_its_start():
    sc = trajopt.make_scenario(0)
    budget = trajopt.MaxPathLength(1800.0)
    tr = transcription(sc, 30, "pf", constraints=(budget,), per_solve=True)
    assert len(tr.per_solve_fills) == 1
    scale, sl = tr.side.scales[0], tr.side.slices[0]
    length = ca.Function("length", [tr.nlp["x"], tr.nlp["p"]], [tr.nlp["g"][tr.n_g - 1]])
    start = np.asarray(trajopt.solve(sc, "dp").waypoints, dtype=float)  # with hovers
    step = np.hypot(*np.diff(start, axis=0).T)
    assert (step == 0).sum() >= 3 and sl.stop - sl.start == 1
    p = tr.params(2.0, 0.005, at=start)
    at_start = float(length(tr.pack(start), p)) * scale
    hover = np.where(step < PATH_HOVER_M, (step**2 / PATH_HOVER_M + PATH_HOVER_M) / 2 - step, 0)
    assert at_start == pytest.approx(step.sum() + hover.sum(), rel=1e-12)
    rng = np.random.default_rng(2)
    for _ in range(50):  # anywhere else, at least the length of the straight segments
        wp = start + rng.normal(0.0, 30.0, start.shape)
        wp[0], wp[-1] = start[0], start[-1]
        flown = np.hypot(*np.diff(wp, axis=0).T).sum()
        assert float(length(tr.pack(wp), p)) * scale >= flown * (1 - 1e-12)


@pytest.mark.parametrize(
    ("beside", "metres", "given"),
    [
        ((), 1700.0, True),
        ((PAPER_POLYGON,), 1700.0, True),
        ((trajopt.EnergyBudget(37_000.0),), 1800.0, False),
    ],
)
def test_a_path_budgets_first_stage_starts_from_its_multiplier(monkeypatch, beside, metres, given):
    """From the DP, the first stage starts IPOPT's warm start with ``PATH_FIRST_DUAL`` on the
    majorised budget's row and every other dual zero; beside an energy budget, from IPOPT's
    own estimate (a cold start), as without a budget. Either way one more stage re-picks the
    majoriser at the last one's answer."""
    from trajopt.methods import nlp

    calls: list[tuple[object, dict]] = []
    real = nlp.solve_nlp

    def spy(tr, spec, **kw):
        calls.append((tr, kw))
        return real(tr, spec, **kw)

    monkeypatch.setattr(nlp, "solve_nlp", spy)
    sc = trajopt.make_scenario(0)
    budget = trajopt.MaxPathLength(metres)  # binding on the DP's path (2014 m)
    res = trajopt.solve(trajopt.Problem(sc, T, "pf", (*beside, budget)), "ipopt")
    assert res.ok and res.constraints_ok and res.stats["start"] == "dp", res.message
    assert res.stats["gain_over_reference"] >= 0.0
    tr, first = calls[0]
    assert tr.per_solve_fills  # the majoriser, fixed per solve
    # one stage more at the last beta, re-picked at the last one's answer
    assert res.stats["n_stages"] == len(res.stats["betas"]) + 1 == len(calls)
    if not given:
        assert first["mode"] == "cold" and first["lam_g0"] is None
        return
    assert first["mode"] == "first"
    expected = np.zeros(tr.n_g)
    offset = tr.n_g - tr.side.n
    for (what, _), rows in zip(tr.side.blocks, tr.side.slices, strict=True):
        if what == budget.label():
            expected[offset + rows.start : offset + rows.stop] = nlp.PATH_FIRST_DUAL
    assert expected.any()
    np.testing.assert_array_equal(first["lam_g0"], expected)
    assert first["lam_x0"].shape == (tr.n_x,) and not first["lam_x0"].any()
    assert all(kw["mode"] == "warm" for _, kw in calls[1:])
