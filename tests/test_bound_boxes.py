"""The bound's maths over boxes (trajopt.formulations.bound_links, bound_objectives,
bound_cells): every bound holds at every point of its box, the association's maximisation is
exact against brute force, the laws it relies on are monotone, and the chains are the
metric's own samples."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from tolerances import TOL

import trajopt
from trajopt.formulations.bound_cells import Cells, Leaves, chains_of
from trajopt.formulations.bound_links import (
    LinkBounds,
    box_distances,
    link_bounds,
    links_refusal,
)
from trajopt.formulations.bound_objectives import OBJECTIVE_BOUNDS, pf_upper, rate_upper
from trajopt.model.antenna import half_wave_dipole_pattern
from trajopt.model.backhaul import SHARE_RULES
from trajopt.model.channel import channel_for
from trajopt.model.links import BACKHAUL_LINKS, UAV_LINKS
from trajopt.solvers.dp_bound import chain_bound

#: Link configurations the bound covers: every UAV -> UE law, both antennas, the relay with
#: both backhaul laws, both AF forms, both share rules and shadowing.
CONFIGS = {
    "hata": {},
    "fspl": {"uav_link": "fspl"},
    "mixture": {"uav_link": "mixture"},
    "dipole": {"antenna": "dipole"},
    "relay": {"backhaul": True},
    "relay-exact-limited": {"backhaul": True, "af": "exact", "relay_share": "backhaul_limited"},
    "relay-rma-mixture-dipole": dict(
        backhaul=True, backhaul_model="rma", uav_link="mixture", antenna="dipole"
    ),
    "relay-shadowed": {"backhaul": True, "shadowing_seed": 3},
}


def random_boxes(rng: np.random.Generator, n: int) -> np.ndarray:
    """``(n, 4)`` boxes of sides from 1 m to 300 m anywhere in the flight square."""
    side = rng.choice([1.0, 5.0, 20.0, 80.0, 300.0], size=n)
    x0, y0 = rng.uniform(-100, 1100 - side), rng.uniform(-100, 1100 - side)
    return np.stack([x0, y0, x0 + side, y0 + side], axis=1)


def points_in(rng: np.random.Generator, boxes: np.ndarray, per_box: int) -> np.ndarray:
    """``(B, P, 2)`` points of each box: its two opposite corners, then uniform draws."""
    lo, hi = boxes[:, None, :2], boxes[:, None, 2:]
    pts = lo + rng.uniform(0.0, 1.0, (boxes.shape[0], per_box, 2)) * (hi - lo)
    pts[:, 0], pts[:, 1] = boxes[:, :2], boxes[:, 2:]
    return pts


@pytest.mark.parametrize("config", list(CONFIGS))
@pytest.mark.parametrize("seed", [1, 2])
def test_every_bound_holds_at_every_point_of_its_box(config: str, seed: int) -> None:
    rng = np.random.default_rng(seed)
    sc = trajopt.make_scenario(seed, n_ue=25, **CONFIGS[config])
    ch = channel_for(sc)
    boxes = random_boxes(rng, 200)
    pts = points_in(rng, boxes, 30)
    rates = ch.rates(pts.reshape(-1, 2)).reshape(200, 30, sc.n_ue)
    lb = link_bounds(ch, boxes)
    assert np.all(rates <= rate_upper(lb)[:, None, :])
    for name, bound in OBJECTIVE_BOUNDS.items():
        ub = bound(lb)
        values = trajopt.OBJECTIVES[name](rates.reshape(-1, sc.n_ue)).reshape(200, 30)
        assert np.all(values <= ub[:, None]), name
        per_ue = trajopt.OBJECTIVES[name](rate_upper(lb))  # never looser than per UE
        assert np.all(ub <= per_ue + TOL["dp_value_rel"] * np.abs(per_ue)), name


def test_the_bound_is_tight_on_a_point() -> None:
    """A box of one point: the bound of every objective is the objective there (nothing is
    undecided but ties), so the bound is no looser than its boxes make it."""
    sc = trajopt.make_scenario(4, n_ue=25)
    ch = channel_for(sc)
    pts = np.random.default_rng(4).uniform(-100, 1100, (50, 2))
    lb = link_bounds(ch, np.concatenate([pts, pts], axis=1))
    for name, bound in OBJECTIVE_BOUNDS.items():
        exact = trajopt.OBJECTIVES[name](ch.rates(pts))
        np.testing.assert_allclose(bound(lb), exact, rtol=1e-9, atol=TOL["dp_value_abs"])


def test_box_distances_are_the_extremes_over_the_box() -> None:
    rng = np.random.default_rng(5)
    boxes = random_boxes(rng, 40)
    targets = rng.uniform(-300, 1300, (7, 2))
    near, far = box_distances(boxes, targets)
    pts = points_in(rng, boxes, 400)
    d = np.linalg.norm(pts[:, :, None, :] - targets[None, None], axis=-1)
    assert np.all(d >= near[:, None] - TOL["position_abs"])
    assert np.all(d <= far[:, None] + TOL["position_abs"])
    # The far end is a corner; the near end is the target clipped into the box.
    clipped = np.clip(targets[None], boxes[:, None, :2], boxes[:, None, 2:])
    np.testing.assert_allclose(near, np.linalg.norm(clipped - targets[None], axis=-1))


# ----------------------------------------------------------------- the association, exactly


def brute_pf(lb: LinkBounds, b: int) -> float:
    """The pf bound of box ``b`` by enumerating every association (and every m*): the
    maximum of docs/bound.md's Phi, with the relayed UEs' divisor taken at its bound."""
    k_all = np.arange(lb.group.shape[0])
    und = np.flatnonzero(lb.undecided[b])
    stars = np.flatnonzero(lb.slot[b]) if lb.share is not None else [None]
    best = -math.inf
    for star in stars:
        certain_mbs = [np.sum(lb.on_mbs[b] & (lb.group == m)) for m in range(lb.n_mbs)]
        for pick in itertools.product([False, True], repeat=und.size):
            on_uav = lb.on_uav[b].copy()
            on_uav[und[np.array(pick, dtype=bool)]] = True
            n_uav = int(on_uav.sum())
            total = 0.0
            for k in k_all:
                m = lb.group[k]
                if on_uav[k]:
                    div = n_uav
                    if lb.share is not None:
                        div = int(lb.share(np.array(1 + certain_mbs[star]), np.array(n_uav)))
                    total += math.log10(math.log2(1 + lb.uav_sir[b, k]) / div)
                else:
                    cell = int(np.sum(~on_uav & (lb.group == m))) + (m == star)
                    total += math.log10(math.log2(1 + lb.mbs_sir[b, k]) / cell)
            best = max(best, total)
    return best


@pytest.mark.parametrize("share", [None, "default", "backhaul_limited"])
def test_the_association_is_maximised_exactly(share: str | None) -> None:
    rng = np.random.default_rng(6)
    boxes, k, m = 40, 7, 3
    state = rng.integers(0, 3, (boxes, k))  # 0 on the UAV, 1 on the MBS, 2 undecided
    slot = rng.random((boxes, m)) < 0.5
    slot[np.arange(boxes), rng.integers(0, m, boxes)] = True
    lb = LinkBounds(
        uav_sir=rng.lognormal(0.0, 1.5, (boxes, k)),
        mbs_sir=rng.lognormal(0.0, 1.5, (boxes, k)),
        on_uav=state == 0,
        on_mbs=state == 1,
        group=rng.integers(0, m, k),
        slot=slot if share else np.zeros((boxes, m), dtype=bool),
        share=None if share is None else SHARE_RULES[share],
    )
    got = pf_upper(lb)
    want = np.array([brute_pf(lb, b) for b in range(boxes)])
    np.testing.assert_allclose(got, want, rtol=TOL["dp_value_rel"])


# ----------------------------------------------------------------- monotone laws


@pytest.mark.parametrize("config", list(CONFIGS))
def test_each_law_is_monotone_in_the_distance_as_computed(config: str) -> None:
    """The certificates' claim, checked on the code's own laws: the received power never
    rises with the horizontal distance (every 1 cm up to the flight square's diagonal,
    across the P.1410 steps)."""
    sc = trajopt.make_scenario(0, n_ue=3, **CONFIGS[config])
    assert links_refusal(sc) is None
    ch = channel_for(sc)
    r = np.arange(0.0, 1700.0, 0.01)
    line = np.stack([r, np.zeros_like(r)], axis=1)
    # the UAV along +x from each UE: the distance grows along the line, the direction does
    # not change (the antenna's part is bounded separately)
    ue = ch.scenario.ue[0]
    power = ch.uav_power(ue - line)[:, 0] if sc.antenna == "omni" else None
    if power is not None:
        assert np.all(np.diff(power) <= 0.0)
    law = UAV_LINKS[sc.uav_link]
    loss = law(r, sc.h_uav, sc.h_ue, sc)
    assert np.all(np.diff(loss) >= 0.0)
    if sc.backhaul:
        bh = BACKHAUL_LINKS[sc.backhaul_model]
        assert np.all(np.diff(bh(r, sc.h_mbs, sc.h_uav, sc)) >= 0.0)


def test_the_dipole_pattern_falls_away_from_broadside() -> None:
    """The gain bound relies on F(theta) decreasing in |cos theta| on [0, 1]."""
    c = np.linspace(0.0, 1.0, 200_001)
    f = half_wave_dipole_pattern(c)
    assert np.all(np.diff(f) <= 0.0)
    np.testing.assert_allclose(half_wave_dipole_pattern(-c), f)


@pytest.mark.parametrize(
    ("changes", "names"),
    [
        ({"uav_link": "mixture", "alpha_nlos": 2.0}, "alpha_nlos"),
        ({"uav_link": "mixture", "h_uav": 2.5}, "h_uav - h_ue"),
    ],
)
def test_a_law_that_is_not_monotone_is_refused(changes: dict, names: str) -> None:
    sc = trajopt.make_scenario(0, n_ue=3, **changes)
    reason = links_refusal(sc)
    assert reason is not None and names in reason
    with pytest.raises(trajopt.TrajoptError, match="uav_link = 'mixture'"):
        trajopt.upper_bound(sc)


# ----------------------------------------------------------------- chains and cells


@pytest.mark.parametrize(
    ("T", "delta"), [(240.0, 8.0), (120.0, 4.0), (100.0, 2.5), (90.0, 9.0), (100.0, 8.0)]
)
def test_the_chains_are_the_metrics_own_samples(T: float, delta: float) -> None:
    sc = trajopt.make_scenario(0, n_ue=3, delta=delta)
    n = sc.steps(T)
    (disc,) = chains_of(sc, T, "discrete")
    np.testing.assert_allclose(disc.times, np.arange(n) * (T / n))  # delta, or T / ceil(T / delta)
    ev = trajopt.evaluate(sc, np.linspace(sc.start, sc.destination, n + 1), "pf", T=T)
    cont = chains_of(sc, T, "continuous")
    times = np.sort(np.concatenate([c.times for c in cont]))
    np.testing.assert_allclose(times, np.arange(ev.n_samples) * (T / ev.n_samples))
    assert all(c.weight == n / ev.n_samples for c in cont)
    for c in cont:
        gap = np.diff(c.times)
        assert np.all(np.abs(gap - gap[0]) <= 1e-9) if gap.size else True
        assert c.step >= sc.v_max * (gap[0] if gap.size else 0.0)


def test_relaxed_moves_are_the_cells_within_reach_box_to_box() -> None:
    """The disk of the centres' grid dilated by one cell is exactly the cells whose boxes
    lie within the step of each other (brute force over every pair of a small square)."""
    cells = Cells(0.0, 130.0, 10.0)
    n = cells.n
    rng = np.random.default_rng(7)
    for step in (9.0, 10.0, 14.2, 25.0, 37.5):
        values = rng.normal(size=(n, n))
        got = cells.relaxed_max(values, step)
        e = cells.edges
        want = np.empty((n, n))
        for ix, iy in itertools.product(range(n), repeat=2):
            gx = np.maximum(np.maximum(e[:-1] - e[ix + 1], e[ix] - e[1:]), 0.0)
            gy = np.maximum(np.maximum(e[:-1] - e[iy + 1], e[iy] - e[1:]), 0.0)
            near = np.hypot(gx[:, None], gy[None, :]) <= step
            want[ix, iy] = values[near].max()
        np.testing.assert_array_equal(got, want)


@pytest.mark.slow
def test_the_leaves_bound_every_point_of_their_cells_through_cuts_and_finer_cells() -> None:
    """Cells' rewards from the leaves, through random cuts (with the leaves below their
    cell's best left out) and two halvings of the cells: never below the objective at a
    point of the cell."""
    sc = trajopt.make_scenario(3, n_ue=15)
    ch = channel_for(sc)
    lo, hi = sc.flight_square
    rng = np.random.default_rng(8)
    pts = rng.uniform(lo, hi, (4000, 2))
    values = trajopt.OBJECTIVES["pf"](ch.rates(pts))

    def bound(leaves: Leaves, fresh: np.ndarray, cells: Cells) -> Leaves:
        boxes = leaves.boxes[fresh]
        ub = OBJECTIVE_BOUNDS["pf"](link_bounds(ch, boxes))
        centre = trajopt.OBJECTIVES["pf"](ch.rates(0.5 * (boxes[:, :2] + boxes[:, 2:])))
        return leaves.bounded(fresh, ub, centre, cells)

    cells = Cells(lo, hi, 40.0)
    leaves = Leaves.blocks(cells, 4)
    leaves = bound(leaves, np.arange(leaves.ub.size), cells)
    dropped = 0
    for stage in range(9):
        if stage in (4, 7):
            cells = Cells(lo, hi, cells.size / 2)
            leaves = leaves.onto(cells)
        pick = leaves.active & (rng.random(leaves.ub.size) < 0.6)
        leaves, fresh = leaves.split(pick, cells)
        leaves = bound(leaves, fresh, cells)
        dropped += int((~leaves.active).sum())
        rewards = leaves.rewards()
        assert np.all(values <= rewards[cells.cell_of(pts)])
    assert dropped > 0  # the pruning was exercised


def test_the_recursion_on_windows_and_pruned_reach_sets_is_the_plain_one() -> None:
    """chain_bound against a plain backward recursion on whole arrays; pruning the reach
    sets below a floor under the optimum leaves the bound and the potentials above it."""
    sc = trajopt.make_scenario(2, n_ue=3)
    cells = Cells(*sc.flight_square, 40.0)
    rng = np.random.default_rng(9)
    (chain,) = chains_of(sc, 240.0, "discrete")
    reach = cells.reach(sc, 240.0, chain)
    for _ in range(5):
        rewards = rng.normal(size=(cells.n, cells.n))
        moves = lambda v: cells.relaxed_max(v, chain.step)  # noqa: E731
        back = np.where(reach[-1], rewards, -np.inf)
        for i in range(reach.shape[0] - 2, 0, -1):
            back = np.where(reach[i], rewards + moves(back), -np.inf)
        plain = 1.5 + back.max()
        got = chain_bound(rewards, reach, moves, 1.5)
        assert got.value == pytest.approx(plain, rel=1e-12)
        assert got.potential.max() == pytest.approx(plain, rel=1e-12)
        floor = plain - 3.0
        cut = chain_bound(rewards, reach, moves, 1.5, floor)
        assert cut.reach[1:].sum() < reach[1:].sum()
        again = chain_bound(rewards, cut.reach, moves, 1.5, floor)
        assert again.value == pytest.approx(plain, rel=1e-12)
        above = got.potential >= floor
        np.testing.assert_allclose(again.potential[above], got.potential[above], rtol=1e-12)
