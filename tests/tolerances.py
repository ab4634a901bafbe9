"""Numerical tolerances of the test suite, one place, each with its reason.

Tests import ``TOL`` (and :func:`same_bits`, the zero tolerance) and never write a literal
tolerance of their own. Add keys, don't duplicate or loosen existing ones to make a test
pass.
"""

from __future__ import annotations

from typing import Any

import numpy as np

TOL: dict[str, float] = {
    # docs/model.md states the rotary-wing powers to two decimals, cut rather than rounded
    # (168.49 W hovering, 128.93 W at 12.5 m/s, 156.29 W for 156.2959 W at the diagonal
    # speed): one unit of the last digit.
    "power_stated_abs_w": 0.01,
    # Quadrature of a time integral (energy, arc length) against the closed form of the same
    # straight segments: Gauss-Legendre is exact on a constant, only rounding remains; and
    # scipy.integrate.quad (epsrel = 1e-13) of the unicycle's flight under constant controls
    # against its closed form (measured 2e-16).
    "quadrature_rel": 1e-12,
    # tests/data/values.json was computed from the formulas of docs/model.md by an
    # independent implementation in float64; docs/model.md asks for a 1e-9 relative match.
    "reference_rel": 1e-9,
    # A closed form typed by hand in a test (Hata, FSPL at 1 km) and the library
    # evaluate the same few float64 operations: only rounding separates them.
    "closed_form_rel": 1e-12,
    # Two exact optimisers (DP vs brute force, DP vs csgraph longest path) add
    # the same per-step values in a different order: sums of ~30 terms of
    # magnitude <= ~150 differ by a few ulps, far below 1e-9 relative.
    "dp_value_rel": 1e-9,
    # Absolute floor for comparing optima that can be close to zero (p5 sums),
    # a few ulps of the largest term times the number of steps.
    "dp_value_abs": 1e-9,
    # The objective reported by solve()/evaluate() is recomputed from the
    # waypoints; it must equal the DP's value up to summation order.
    "objective_rel": 1e-9,
    # The continuous metric of a trajectory that stays at one point equals the
    # discrete one exactly in exact arithmetic; only rescaling rounding remains.
    "continuous_rel": 1e-9,
    # Geometric checks on waypoints (grid nodes, step lengths, endpoints) that
    # are built from integer node indices times the spacing: 1e-9 m is ~1e-12
    # relative on a 1 km square, tight enough to catch any off-grid point.
    "position_abs": 1e-9,
    # A grid node is the mission's endpoint when within 1e-6 m of it (Grid.index_of): the
    # nodes of a spacing such as 100/3 m, printed to 12 digits, are ~1e-9 m off.
    "on_node_abs": 1e-6,
    # Kinematic quantities that are zero in exact arithmetic (acceleration and turn
    # rate of a straight line sampled at 1 s): finite differences of positions of
    # ~1e3 m carry rounding of ~1e-13 m/s; 1e-9 is far above that and far below any
    # physical value.
    "kinematics_abs": 1e-9,
    # Issue 4 asks the MIP to equal the DP to 1e-7 relative: HiGHS solves the LP/MIP in
    # floating point with its own feasibility tolerances (~1e-7 on the 0/1 values).
    "mip_dp_rel": 1e-7,
    # Bezier curves: the log-space Bernstein weights carry a relative rounding of
    # ~eps * |log C(N, i)| <= ~1e-13 at N = 300; on control points of ~1e3 m that is
    # ~1e-10 m against the explicit sum or de Casteljau, so 1e-8 m is ~100x above
    # rounding and far below any modelling difference (metres).
    "bezier_abs_m": 1e-8,
    # A speed that is a convex combination of steps each at most V_max: only a few
    # ulps of rounding may push it above V_max.
    "speed_rel": 1e-12,
    # Rates of a per-UE loop typed in a test in plain Python floats (math.log10, a loop of
    # sums) against the library's vectorised NumPy: the same formulas in another order;
    # 10^(x / 10) turns an ulp of a ~100 dB loss into ~5e-14 relative, the sums and ratios
    # add a few more ulps; 1e-11 is ~100x above that, far below any modelling difference.
    "loop_oracle_rel": 1e-11,
    # The rates read off every transmitter's power at every UE, (P, K, M + 1), against the
    # channel's, whose MBS sums are computed once per network: the same powers (np.hypot
    # against the channel's sqrt of a dot product: an ulp of a distance), sums of M + 1
    # terms in another order and a subtraction S_all - S_serving where the channel sums the
    # others; ~1e-15 relative measured, 1e-11 as loop_oracle_rel.
    "brute_rate_rel": 1e-11,
    # An inequality between SIRs that holds in exact arithmetic (AF bounds, the relay
    # rule): a few ulps of slack for the different orders of operations.
    "sir_rel": 1e-12,
    # NLP surrogate (issue 3): the CasADi SX function and the NumPy oracle evaluate the
    # same formulas in a different order (log-affine path loss vs Hata's log10 chain, sums
    # of ~100 terms): ~1e-14 relative per term, with cancellation in pf sums of ~100;
    # 1e-10 relative is ~100x above that and far below any modelling difference.
    "nlp_surrogate_rel": 1e-10,
    # A law's CasADi form at a height (altitude as a decision) against its NumPy law: the same
    # closed form in another order (ln d^2 for log10 d, the mixture's sigmoids at their
    # limit), a few ulps of a loss of ~100 dB or of a log power (measured <= 5e-16).
    "height_form_rel": 1e-12,
    # Central differences: rounding error <= kappa eps |f| / h with kappa the relative
    # rounding of one evaluation of f (a sum of K <= 100 terms: kappa ~ K); 1e3 leaves a
    # 10x margin. The truncation part is estimated from FD(2h) - FD(h), not assumed.
    "fd_rounding_factor": 1e3,
    # Two AD implementations of the same NLP derivatives (per-step SX Hessian mapped and
    # cached vs CasADi's MX AD of the whole graph): same operations, different order.
    "nlp_derivative_rel": 1e-10,
    # Crossed-dipole gain in CasADi (series-guarded, cancellation-free 1 - |c_z|) vs NumPy's
    # (antenna.py, 1 - c^2 computed directly): ~10 float64 operations each, but NumPy's
    # 1 - c^2 carries a relative rounding of ~eps / (1 - c^2) <= ~1e-13 for directions at
    # least ~0.5 degrees off an axis; 1e-12 is 10x above that.
    "dipole_sx_rel": 1e-12,
    # pf's stage Hessian in NumPy against the same formula in CasADi SX: the same
    # operations in the same order, but NumPy's vectorised log/exp/tanh against the C
    # library's, a few ulps each, then sums of ~100 terms with cancellation (measured
    # <= 1.2e-14 of the largest entry on the paper network); 1e-12 is ~100x above that.
    "numpy_stage_rel": 1e-12,
    # The near-UE window's stage against the full NumPy stage, beyond the derived bound:
    # the rounding of either side's sums over ~3,000 UEs (both within ~1e-14 of their
    # largest entry, as numpy_stage_rel measures); 1e-12 of the largest entry is ~100x above.
    "window_rounding_rel": 1e-12,
    # Finite differences of positions every 0.01 s against the limits as flown: speeds and
    # |r''| are averages of the flown ones (never above their maxima), and on a smooth piece
    # the chords' length and heading differences miss the tangential acceleration and turn
    # rate by second-order terms (< 3.3e-5 relative at dt = 0.01 s). Where the controls
    # jump (the OCP's nodes) a second difference straddles the kink: the chords' headings
    # shift by up to |da| dt / (12 v) = 4 * 0.01 / 12 = 3.3e-3 relative at the turn rate's
    # 1 m/s floor (measured: 1.1e-3, the unicycle's multiple shooting); 5e-3 covers it.
    # (Near that floor the differences also see the turn rate only a dt above it: up to
    # 2 a_max dt / v = 4 % below the flown maximum; tests judging from below leave 5 %.)
    "flown_fd_rel": 5e-3,
    # Heights as flown against the altitude range: the verdict's slack (1e-6 m); the OCP
    # keeps 1 mm inside it, beyond IPOPT's bound relaxation (~1e-5 m).
    "altitude_height_abs_m": 1e-6,
    # The OCP's flight at T against the destination: the flight restarts at every node, so
    # it ends within the closed gaps (IPOPT's 1e-8 km, 1e-5 m); the verdict's endpoint
    # slack is 1e-3 m.
    "ocp_endpoint_abs_m": 1e-3,
    # The OCP with the height a state where V_z is so small that the height moves by 24
    # micrometres at most, started from the fixed-height OCP's answer, against that answer:
    # IPOPT's cold first stage leaves a local optimum of this rugged surrogate for a
    # neighbouring one (the planar OCP re-solved from its own answer moves by 1.0e-5
    # relative; the 3D one by 4.8e-5 on the tiny network). The programmes themselves agree
    # at h_uav to rounding (closed_form_rel).
    "altitude_ocp_fixed_rel": 1e-4,
    # A fleet's NLP with V_z = 1e-5 m/s (the heights within 0.5 mm of h_uav over N = 6 steps
    # of 16 s), from the fixed-height fleet's start, against the fixed-height fleet's NLP:
    # J and the waypoints move linearly with the height (measured 1.4e-6 relative in J and
    # 6e-5 m at V_z = 1e-5, ten times both at 1e-4).
    "altitude_fleet_fixed_rel": 1e-5,
    "altitude_fleet_fixed_m": 1e-3,
    # ``problem.value`` is CVXPY's re-evaluation of the objective at the solution, a
    # different sum of the same terms than the solver's objective plus offset: equal to a
    # few ulps of the terms' magnitude (used as both relative and absolute bound).
    "cvxpy_value_rel": 1e-12,
    # A flight rebuilt from its exact states (positions and velocities) by cubic Hermite
    # interpolation: exact in exact arithmetic for the double integrator's quadratic flight
    # between nodes, so only the rounding of a different evaluation remains (~1e-13 m),
    # carried into the continuous metric (sums of ~100 rates); 1e-9 relative is far above.
    "hermite_flight_rel": 1e-9,
    # A verdict against the same flight sampled every 0.01 s (tests/hostile): path lengths
    # and energies summed over ~24000 chords instead of ~30 segments, each sum rounded to a
    # few ulps per term (~1e-12 relative); 1e-9 is the budgets' own tolerance.
    "sampled_sum_rel": 1e-9,
    # The independent grid search's band around a budget: a path within 1e-6 relative of it
    # is neither surely kept nor surely broken (the DP's resource sums round differently).
    "budget_band_rel": 1e-6,
    # The separation of two UAVs as flown (the verdict's own, SEPARATION_TOL_M): the float
    # dust of two UAVs exactly d_sep apart on grid nodes and moves.
    "separation_abs_m": 1e-6,
    # A no-fly zone's tolerance on the deepest point of a flight (the constraint's own,
    # NOFLY_TOL_M): the float dust of a point on the boundary.
    "nofly_abs_m": 1e-6,
    # A budget (path length, energy) or a QoS floor checked as flown by a sum typed in a
    # test, against the library's sum of the same terms in another order: the constraints'
    # own relative tolerance (LENGTH_RTOL, ENERGY_RTOL, QOS_RTOL).
    "budget_rel": 1e-9,
    # The energy of a smooth flight (the OCP's) from the chords between positions sampled
    # every 0.01 s, against the flight's own by quadrature of its velocity: the chords' speeds
    # are O(dt^2) below the flight's; measured 3e-9 to 1.2e-8 relative below on the four
    # vehicle and transcription pairs of the small scenario.
    "energy_sampled_rel": 1e-7,
    # The energy budget's majoriser at its own start against the energy as flown: the guard
    # of its square roots, sqrt(a + 1e-6) (ENERGY_SQRT_EPS; under 0.02 J over a mission).
    "energy_guard_abs_j": 0.05,
    # The SCA energy model at its centre against the energy flown: the same terms summed in
    # another order (~30 of them, around 1).
    "energy_model_rel": 1e-12,
    # One SCA subproblem solved with every side row and without those its trust box leaves
    # slack (Clarabel at CONIC_TOL = 1e-9, another interior path to the same optimum):
    # their optimal values, measured under 1e-9 relative apart on the paper network.
    "conic_optimum_rel": 1e-8,
    # Two lines of one figure panel must differ in colour by at least this CIE76 distance
    # (Delta E in L*a*b*): the two blues of the old speed figure (tab:blue, tab:cyan) that a
    # reader could not tell apart were 41.9 apart; the palette's colours within a family's
    # panel are at least 53.6 apart.
    "colour_delta_e_min": 50.0,
}


def same_bits(a: Any, b: Any) -> bool:
    """The zero tolerance: both None, or float arrays of the same shape with the same bits
    (``-0.0`` is not ``0.0``; NaN equals itself)."""
    if a is None or b is None:
        return a is None and b is None
    a, b = np.ascontiguousarray(a, dtype=float), np.ascontiguousarray(b, dtype=float)
    return a.shape == b.shape and np.array_equal(a.view(np.uint64), b.view(np.uint64))
