r"""pf's NumPy stage on the near (point, UE) pairs only, the far ones by a frozen model.

On a large network most (point, UE) pairs are far: the UE's term of pf~ depends on the
UAV's position only through its received power there, which decays as ``d^{-2 gam}``, and
its soft association, which decays as ``d^{-2 beta c1}``. For each UE there is a distance
``d_k`` beyond which the third derivative of its term is so small that its second-order
Taylor model at a point's start position is within :data:`WINDOW_EPS` of it (value,
gradient and Hessian) anywhere within the point's margin ``m`` of that start
(:func:`near_radii`, derived in ``docs/surrogates.md``, *The near-UE window*).

:class:`WindowedStage` wraps the full NumPy stage (:func:`~trajopt.formulations.structured.
pf_numpy_stage`): unpicked it is that stage, bit for bit; :meth:`~WindowedStage.pick` at a
solve's start positions ``r0`` chooses, for every point, the UEs within ``d_k + m`` of its
start (a k-d tree), and from then on each evaluation computes pf~'s univariate pieces on
those pairs only (a flat layout sorted by point and cell, each cell's sums one run of
``np.add.reduceat``), adds the far pairs' frozen model (their terms' value, gradient and
Hessian at ``r0``, a quadratic in ``r - r0``), and takes the cell sizes from the near UEs'
soft associations plus the far UEs' at ``r0``. :meth:`~WindowedStage.within` says whether
every point stayed within its margin (else the caller picks again at the answer and solves
again).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.formulations.soft_links import N_FLOOR
from trajopt.formulations.soft_network import LN2, LN10, network_values
from trajopt.formulations.structured import NUMPY_OPS, ue_terms
from trajopt.model.links import UAV_LINKS
from trajopt.model.scenario import Scenario

# Defined with the other sizes the estimates read (trajopt.util.limits); exported from here.
from trajopt.util.limits import WINDOW_MIN_CUT, WINDOW_MIN_TERMS

__all__ = [
    "WINDOW_EPS",
    "WINDOW_MARGIN_M",
    "WINDOW_MIN_CUT",
    "WINDOW_MIN_TERMS",
    "WindowedStage",
    "near_radii",
]

#: The bound of each far UE's model error at the margin: its term's Hessian error at most
#: this [per km^2] (the gradient's ``m / 2`` and the value's ``m^2 / 6`` times it, ``m``
#: the margin [km]). The stage's Hessian at a city point is 300-3,000 per km^2 and its
#: gradient about 100 per km; the bound is a sum of absolute values over the far UEs, and
#: the errors measured on the city's points at the margin are 2.7e-4 of the stage's
#: gradient and 1-6e-4 of its Hessian (median) at 0.2. The radius grows as eps^(-1/6):
#: on the city's DP path the window cuts the pairs 1.9x at 0.002, 3.2x at 0.02, 5.4x at
#: 0.2 and 8.6x at 2 (at every beta of the schedule).
WINDOW_EPS = 0.2
#: How far [m] a point may move in one solve: the window holds within it.
WINDOW_MARGIN_M = 200.0
#: The envelope constants of the derivation: ``|d^j lm / d nu^j| <= C_LM a(e)`` for
#: ``j <= 3`` (``1 + 3 c2 + c3`` with ``c2 = 1``, ``c3 = 2`` the suprema of
#: ``|D^j chi^(j) / (D chi')|``, ``chi = ln ln(1 + 1/D)``), and ``|diff^(i)| <= C_DIFF
#: gam^i`` (``1 + C_LM``, ``lu``'s own at most 1).
C_LM = 6.0
C_DIFF = 7.0
#: Distance [m] up to which the radii's cap on ``|lu - lm|`` holds (far beyond any
#: flight square of the presets).
D_CAP_M = 1e5


def _cubic_factor(lam: float) -> float:
    """``8 L^3 + 12 L^2 + 4 L``: the third directional derivative of ``f(ln d^2)`` is at most
    this times ``V / d^3`` when ``|f^(j)| <= L^j V`` for ``j <= 3``."""
    return 4.0 * lam * (2.0 * lam + 1.0) * (lam + 1.0)


def _link(sc: Scenario) -> tuple[float, float]:
    """``(c1, gam)``: the link's slope [dB per ln d^2] and ``gam = c1 ln10 / 10``."""
    _, c1 = UAV_LINKS[sc.uav_link].log_affine(sc)
    return float(c1), float(c1) * LN10 / 10.0


def near_radii(
    sc: Scenario, beta: float, margin_m: float, eps: float = WINDOW_EPS
) -> NDArray[np.float64]:
    r"""Each UE's window radius ``R_k = rho_k + m`` [m] (horizontal), ``rho_k`` the
    horizontal distance beyond which its term's frozen model is within ``eps`` (Hessian
    [per km^2]) at every point of a disc of radius ``m`` (``docs/surrogates.md``).

    ``d_k`` (3D) is the larger of the interference's and the association's
    ``(10^9 kappa A m_km / eps)^{1/p}``: ``kappa`` the cubic factor of the envelope's
    rate, ``A d^{-p + 3}`` its amplitude.
    """
    vals, _ = network_values(sc)
    c1, gam = _link(sc)
    o, q = np.asarray(vals["o"]), np.asarray(vals["q"])
    m_km = margin_m / 1000.0
    half = 0.5 * eps  # each of the two envelopes within half of it
    # interference: |F_j| <= gam^j C_LM a(e) / ln10, a(e) <= E d^{-2 gam} / (o (o+1) rho(o+1))
    amp_i = q * np.exp(vals["b_aff"]) / (o * (o + 1.0) * np.log1p(1.0 / (o + 1.0)))
    k_i = _cubic_factor(gam) * C_LM / LN10
    d_int = (1e9 * k_i * amp_i * m_km / half) ** (1.0 / (2.0 * gam + 3.0))
    d_e1 = (q * np.exp(vals["b_aff"])) ** (1.0 / (2.0 * gam))  # where e = 1
    # association: |F_j| <= (beta c1 + gam)^j w X / ln10, w <= e^{beta a} d^{-2 beta c1}
    lam = beta * c1 + gam
    x_cap = _diff_cap(vals, gam)
    bc = beta * c1
    k_a = _cubic_factor(lam) / LN10
    # (1e9 k_a e^{beta a} X m / half)^(1 / (2 beta c1 + 3)), in logarithms (e^{beta a}
    # overflows at sharp beta)
    ln_d = (np.log(1e9 * k_a * m_km / half) + beta * vals["a_aff"] + np.log(x_cap)) / (
        2.0 * bc + 3.0
    )
    d_asc = np.exp(ln_d)
    d3 = np.maximum(np.maximum(d_int, d_e1), d_asc)
    dz2 = float(sc.h_uav - sc.h_ue) ** 2
    rho = np.sqrt(np.maximum(d3 * d3 - dz2, 0.0))
    return rho + margin_m


def _diff_cap(vals: dict[str, Any], gam: float) -> NDArray[np.float64]:
    """``max(|lu - lm|, C_DIFF)`` up to :data:`D_CAP_M` where ``s <= 1``: ``|lu| <= |ln s| +
    ln 2`` and ``|lm| <= max |ln rho(o + e)|`` over ``e`` in ``[0, 1]``."""
    o = np.asarray(vals["o"])
    ln_s = np.abs(vals["b_aff"] - gam * 2.0 * math.log(D_CAP_M))
    lm_cap = np.maximum(np.abs(np.log(np.log1p(1.0 / o))), np.abs(np.log(np.log1p(1.0 / (o + 1)))))
    return np.maximum(ln_s + math.log(2.0) + lm_cap, C_DIFF)


def _quadratic(u: Any, f: Any, df: Any, ddf: Any) -> tuple[Any, ...]:
    """``(f, f_x, f_y, f_xx, f_xy, f_yy)`` of ``f(l)`` at the pairs of ``u``
    (:func:`~trajopt.formulations.structured.ue_terms`): with ``grad l = J``,
    ``grad^2 l = (2e6 / d^2) I - J J^T``."""
    coef = ddf - df
    iso = df * u.inv_d2
    return (f, df * u.jx, df * u.jy, iso + coef * u.jx * u.jx, coef * u.jx * u.jy,
            iso + coef * u.jy * u.jy)  # fmt: skip


def _model_at(q: NDArray[np.float64], dr: NDArray[np.float64]) -> tuple[Any, Any, Any]:
    """A quadratic model ``(f0, g0 (2, ...), h0 (3, ...))`` stacked in ``q`` (6, ...) at
    ``r0 + dr``: its value, gradient ``(2, ...)`` and the constant Hessian ``(3, ...)``."""
    dx, dy = dr
    gx = q[1] + q[3] * dx + q[4] * dy
    gy = q[2] + q[4] * dx + q[5] * dy
    value = q[0] + 0.5 * ((q[1] + gx) * dx + (q[2] + gy) * dy)
    return value, (gx, gy), (q[3], q[4], q[5])


def far_bound(
    sc: Scenario, beta: float, d_m: NDArray[np.float64], ues: NDArray[np.intp]
) -> NDArray[np.float64]:
    r"""The derivation's bound ``M3`` [per km^3] of the third directional derivative of UE
    ``ues``'s term at 3D distances of at least ``d_m`` [m]: the frozen model's Hessian is
    within ``M3 m``, its gradient ``M3 m^2 / 2``, its value ``M3 m^3 / 6`` (``m`` [km])."""
    vals, _ = network_values(sc)
    c1, gam = _link(sc)
    o, q = np.asarray(vals["o"])[ues], np.asarray(vals["q"])[ues]
    e = q * np.exp(vals["b_aff"][ues] - gam * np.log(d_m * d_m))
    dd = o + e
    a = e / (dd * (dd + 1.0) * np.log1p(1.0 / dd))
    lam = beta * c1 + gam
    w = np.exp(np.minimum(beta * (vals["a_aff"][ues] - c1 * np.log(d_m * d_m)), 0.0))
    x_cap = _diff_cap(vals, gam)[ues]
    env = _cubic_factor(gam) * C_LM * a + _cubic_factor(lam) * w * x_cap
    return 1e9 * env / (LN10 * d_m**3)


@dataclass
class _Window:
    """A picked window: the near pairs (flat, sorted by point) and the far pairs' frozen
    model at the start ``r0`` (km)."""

    r0: NDArray[np.float64]  # (2, n) km
    margin_km: float
    beta: float
    pt: NDArray[np.intp]  # (P,) point of each near pair
    ue: NDArray[np.intp]  # (P,) its UE
    cell: NDArray[np.intp]  # (P,) pt * (M + 1) + 1 + the UE's strongest MBS
    net: dict[str, NDArray[np.float64]]  # the UEs' columns, gathered (P,)
    members: NDArray[np.float64]  # (n, M + 1): near members per (point, MBS), 0 for the UAV
    # (first pair, end, each cell's first pair in the chunk (from 0), those cells)
    chunks: list[tuple[int, int, NDArray[np.intp], NDArray[np.intp]]]
    far_phi: NDArray[np.float64]  # (6, n): value, gradient, Hessian (xx, xy, yy) at r0
    far_n: NDArray[np.float64]  # (6, n, M + 1): the same of the cells' far soft sizes
    cut: float


_NET_FIELDS = ("const", "cx", "cy", "a_aff", "b_aff", "q", "o", "ue_km_x", "ue_km_y")
#: The near pairs' sums per (point, cell) one evaluation takes (:meth:`WindowedStage.
#: _windowed`): pf's terms and the association's, each times its geometry.
_SUMS = (
    "phi", "dphi_jx", "dphi_jy", "dphi_iso", "cdphi_xx", "cdphi_xy", "cdphi_yy",
    "w", "dw_jx", "dw_jy", "dw_iso", "cdw_xx", "cdw_xy", "cdw_yy",
)  # fmt: skip
#: Near pairs per chunk of an evaluation: its ~80 temporaries stay in the cache.
PAIR_CHUNK = 32_768


class WindowedStage:
    """pf's NumPy stage (``full``) with a near-UE window picked per solve.

    ``(r (2, n) [km], t, beta, tau, theta, a) -> (C~ (n,), G (2, n), H (2, 2, n))``:
    ``full`` itself until :meth:`pick`, and again after :meth:`release`.
    """

    def __init__(self, sc: Scenario, full: Callable[..., tuple[Any, Any, Any]]) -> None:
        import scipy.sparse as sp

        self.sc, self.full = sc, full
        vals, best = network_values(sc)
        self.cols = {k: np.asarray(vals[k], dtype=float) for k in _NET_FIELDS}
        self.best = np.asarray(best, dtype=np.intp)
        self.c1, self.gam = _link(sc)
        k_ue = sc.n_ue
        # (M + 1, K): a row of ones (the UAV's cell, every UE), then each MBS's members
        rows = np.concatenate([np.zeros(k_ue, np.intp), 1 + self.best])
        cols = np.concatenate([np.arange(k_ue), np.arange(k_ue)])
        self.cells = sp.csr_matrix((np.ones(2 * k_ue), (rows, cols)), shape=(sc.n_mbs + 1, k_ue))
        self.eps, self.min_cut = WINDOW_EPS, WINDOW_MIN_CUT
        self.window: _Window | None = None
        #: Held by a solve from its pick to its release (the stage is a cached programme's).
        self.lock = threading.Lock()
        self.n_picks = 0

    # ------------------------------------------------------------------ pick
    def pick(
        self, r0_km: NDArray[np.float64], beta: float, margin_m: float = WINDOW_MARGIN_M,
        min_cut: float | None = None,
    ) -> bool:  # fmt: skip
        """Pick the window at the start positions ``r0_km`` (2, n) for ``beta``: whether it
        is taken (it cuts the pairs at least ``min_cut`` times, default the stage's
        ``min_cut``, :data:`WINDOW_MIN_CUT`; else the stage stays full)."""
        from scipy.spatial import cKDTree

        self.window = None  # the last window's arrays go before the new one's are built
        r0 = np.array(r0_km, dtype=float)
        n, k_ue = r0.shape[1], self.sc.n_ue
        radii = near_radii(self.sc, beta, margin_m, self.eps)
        tree = cKDTree(r0.T * 1000.0)
        hits = tree.query_ball_point(self.sc.ue, radii, return_sorted=False)
        counts = np.fromiter((len(h) for h in hits), dtype=np.intp, count=k_ue)
        n_pairs = int(counts.sum())
        cut = n * k_ue / max(n_pairs, 1)
        if cut < (self.min_cut if min_cut is None else min_cut):
            return False
        pts = np.concatenate([np.asarray(h, dtype=np.intp) for h in hits if len(h)])
        del hits
        ues = np.repeat(np.arange(k_ue), counts)
        m1 = self.sc.n_mbs + 1
        # sorted by (point, cell): each cell's pairs are a run, which one reduceat sums
        order = np.lexsort((ues, pts * m1 + 1 + self.best[ues]))
        pt, ue = pts[order], ues[order]
        net = {k: v[ue] for k, v in self.cols.items()}
        cell = pt * m1 + 1 + self.best[ue]
        far = self._far_model(r0, beta, pt, ue)
        members = np.bincount(cell, minlength=n * m1).reshape(n, m1).astype(float)
        chunks = [
            _runs(cell, lo, min(lo + PAIR_CHUNK, pt.size)) for lo in range(0, pt.size, PAIR_CHUNK)
        ]
        self.window = _Window(
            r0, margin_m / 1000.0, float(beta), pt, ue, cell, net, members, chunks, *far, cut
        )
        self.n_picks += 1
        return True

    @property
    def key(self) -> bytes:
        """What a cache of this stage's outputs must key on besides the point: which
        window (or none) answers."""
        return np.int64(self.n_picks if self.window is not None else -1).tobytes()

    def release(self) -> None:
        """Back to the full stage."""
        self.window = None

    def within(self, r_km: NDArray[np.float64]) -> bool:
        """Whether every point of ``r_km`` (2, n) is within the margin of its start."""
        w = self.window
        if w is None:
            return True
        step = np.hypot(*(np.asarray(r_km, float) - w.r0))
        return bool(np.all(step <= w.margin_km))

    def _far_model(
        self, r0: NDArray[np.float64], beta: float, pt: NDArray[np.intp], ue: NDArray[np.intp]
    ) -> tuple[NDArray[np.float64], ...]:
        """The far pairs' quadratic models at ``r0``, summed per point: their terms' value,
        gradient and Hessian, and per cell the soft size's (dense chunks of points with
        the near pairs masked out)."""
        n, k_ue, m1 = r0.shape[1], self.sc.n_ue, self.sc.n_mbs + 1
        near = np.zeros((k_ue, n), dtype=bool)
        near[ue, pt] = True
        cols = {k: v.reshape(-1, 1) for k, v in self.cols.items()}
        far_phi, far_n = np.zeros((6, n)), np.zeros((6, n, m1))
        per = max(1, PAIR_CHUNK // k_ue)
        for i in range(0, n, per):
            sl = slice(i, min(n, i + per))
            u = ue_terms(cols, r0[:, sl], beta, self.c1, NUMPY_OPS)
            far = (~near[:, sl]).astype(float)
            for j, x in enumerate(_quadratic(u, u.phi, u.d_phi, u.dd_phi)):
                far_phi[j, sl] = np.einsum("kn,kn->n", x, far)
            # the UAV's size sums every far UE's w, an MBS's its members' 1 - w
            for j, x in enumerate(_quadratic(u, u.w, u.d_w, u.dd_w)):
                by_cell = self.cells @ (x * far)  # (M + 1, points): every UE, then per MBS
                far_n[j, sl, 0] = by_cell[0]
                far_n[j, sl, 1:] = -by_cell[1:].T
            far_n[0, sl, 1:] += (self.cells[1:] @ far).T
        return far_phi, far_n

    # ------------------------------------------------------------------ evaluate
    def __call__(self, r: Any, t: Any, beta: Any, tau: Any, theta: Any, a: Any) -> Any:
        w = self.window
        if w is None:
            return self.full(r, t, beta, tau, theta, a)
        if float(beta) != w.beta:  # not the solve it was picked for: the full stage
            return self.full(r, t, beta, tau, theta, a)
        return self._windowed(np.asarray(r, dtype=float), w)

    def _windowed(self, r: NDArray[np.float64], w: _Window) -> tuple[Any, Any, Any]:
        """pf~, its gradient and Hessian: the near pairs' terms and the far pairs' models,
        through the cells (:func:`~trajopt.formulations.structured.pf_structured`'s
        formulas).

        The pairs are taken in chunks that stay in the cache; each chunk adds its sums per
        (point, cell) of the terms that do not involve ``Psi'`` and of those that do
        without it (``sum_k (Psi'_uav - Psi'_m(k)) X_k = sum_c (Psi'_uav - Psi'_c) S_c(X)``),
        so that one pass gives everything.
        """
        n, m1 = r.shape[1], self.sc.n_mbs + 1
        sums = np.zeros((len(_SUMS), n * m1))
        for lo, hi, runs, cells in w.chunks:
            net = {k: v[lo:hi] for k, v in w.net.items()}
            # np.take: a fifth of the time of r[:, idx] for a (2, n) array
            u = ue_terms(net, np.take(r, w.pt[lo:hi], axis=1), w.beta, self.c1, NUMPY_OPS)
            cdp, cdw = u.dd_phi - u.d_phi, u.dd_w - u.d_w
            jxx, jxy, jyy = u.jx * u.jx, u.jx * u.jy, u.jy * u.jy
            terms = (
                u.phi, u.d_phi * u.jx, u.d_phi * u.jy, u.d_phi * u.inv_d2, cdp * jxx,
                cdp * jxy, cdp * jyy, u.w, u.d_w * u.jx, u.d_w * u.jy, u.d_w * u.inv_d2,
                cdw * jxx, cdw * jxy, cdw * jyy,
            )  # fmt: skip
            for i, x in enumerate(terms):
                # a chunk's cells are distinct; a cell split between chunks adds twice
                sums[i, cells] += np.add.reduceat(x, runs)
        return self._assemble(sums.reshape(len(_SUMS), n, m1), r - w.r0, w)

    def _assemble(
        self, sums: NDArray[np.float64], dr: NDArray[np.float64], w: _Window
    ) -> tuple[Any, Any, Any]:
        """The stage from the near pairs' sums per (point, cell) and the far models."""
        s = dict(zip(_SUMS, sums, strict=True))
        per_point = {k: v.sum(axis=1) for k, v in s.items()}
        f_v, (f_gx, f_gy), f_h = _model_at(w.far_phi, dr)
        n_v, (n_gx, n_gy), n_h = _model_at(w.far_n, dr[:, :, None])
        # the cells: the UAV's sizes sum every pair's, an MBS's its members' 1 - w
        n_sum = w.members - s["w"] + n_v
        n_sum[:, 0] = per_point["w"] + n_v[:, 0]
        gx, gy = n_gx - s["dw_jx"], n_gy - s["dw_jy"]
        gx[:, 0], gy[:, 0] = per_point["dw_jx"] + n_gx[:, 0], per_point["dw_jy"] + n_gy[:, 0]
        nn = n_sum + N_FLOOR
        ln_n = np.log(nn)
        psi = (nn - N_FLOOR) * ln_n / LN10
        dpsi = (ln_n + (nn - N_FLOOR) / nn) / LN10
        ddpsi = (1.0 + N_FLOOR / nn) / (nn * LN10)
        diff = dpsi[:, :1] - dpsi  # Psi'_uav - Psi'_c per cell (0 in the UAV's column)

        def through(key: str) -> NDArray[np.float64]:  # sum_k (Psi'_uav - Psi'_m(k)) X_k
            return np.sum(diff * s[key], axis=1)

        value = per_point["phi"] + f_v - self.sc.n_ue * math.log(LN2) / LN10 - psi.sum(axis=1)
        grad_x = per_point["dphi_jx"] - through("dw_jx") + f_gx - np.sum(dpsi * n_gx, axis=1)
        grad_y = per_point["dphi_jy"] - through("dw_jy") + f_gy - np.sum(dpsi * n_gy, axis=1)
        iso = per_point["dphi_iso"] - through("dw_iso")
        h = []
        for i, (key, ga, gb) in enumerate((("xx", gx, gx), ("xy", gx, gy), ("yy", gy, gy))):
            near = per_point["cdphi_" + key] - through("cdw_" + key)
            cells = np.sum(ddpsi * ga * gb + dpsi * n_h[i], axis=1)
            h.append(near + f_h[i] - cells + (iso if key != "xy" else 0.0))
        hxx, hxy, hyy = h
        return value, np.stack([grad_x, grad_y]), np.array([[hxx, hxy], [hxy, hyy]])


def _runs(
    cell: NDArray[np.intp], lo: int, hi: int
) -> tuple[int, int, NDArray[np.intp], NDArray[np.intp]]:
    """``(lo, hi, starts, cells)`` of the pairs ``lo:hi`` of ``cell`` (sorted): where each
    run of one cell starts (from ``lo``) and its cell."""
    c = cell[lo:hi]
    starts = np.flatnonzero(np.r_[True, c[1:] != c[:-1]])
    return lo, hi, starts, c[starts]


def error_bound(stage: WindowedStage, r_km: NDArray[np.float64]) -> NDArray[np.float64]:
    r"""The derivation's bound on the windowed stage's error at ``r_km`` (2, n): ``(3, n)``,
    of the value, the gradient's norm [per km] and the Hessian's [per km^2], for the
    window picked (dense over every pair: for tests and diagnostics, not for solves).

    Each far pair's term and soft association are within their cubic remainders
    ``M3 delta^3 / 6``, ``M3 delta^2 / 2``, ``M3 delta`` of their quadratic models
    (:func:`far_bound`; ``delta = |r - r0|``); the cells add ``Psi``'s derivatives times
    the soft sizes' errors (``docs/surrogates.md``, *The near-UE window*).
    """
    w = stage.window
    assert w is not None, "no window picked"
    sc, beta = stage.sc, w.beta
    r = np.asarray(r_km, dtype=float)
    n, k_ue, m1 = r.shape[1], sc.n_ue, sc.n_mbs + 1
    delta = np.hypot(*(r - w.r0))  # (n,) km
    near = np.zeros((k_ue, n), dtype=bool)
    near[w.ue, w.pt] = True
    rho0 = np.hypot(sc.ue[:, :1] / 1000.0 - w.r0[0], sc.ue[:, 1:] / 1000.0 - w.r0[1])
    dz = float(sc.h_uav - sc.h_ue)
    d_min = np.sqrt((1000.0 * np.maximum(rho0 - delta, 0.0)) ** 2 + dz * dz)  # (K, n) m
    ues = np.broadcast_to(np.arange(k_ue)[:, None], (k_ue, n))
    far = ~near
    m3 = np.where(far, far_bound(sc, beta, d_min, ues), 0.0)
    c1, _ = _link(sc)
    vals, _ = network_values(sc)
    w_max = np.exp(np.minimum(beta * (vals["a_aff"][:, None] - c1 * np.log(d_min**2)), 0.0))
    m3_w = np.where(far, 1e9 * _cubic_factor(beta * c1) * w_max / d_min**3, 0.0)
    powers = np.stack([delta**3 / 6.0, delta**2 / 2.0, delta])  # (3, n)
    phi_err = powers * m3.sum(axis=0)
    # the cells: each one's size error Delta_i (i = 0, 1, 2), its Psi derivatives
    per_cell = stage.cells @ m3_w  # (M + 1, n): every far UE, then each MBS's
    dlt = powers[:, None, :] * per_cell[None]  # (3, M + 1, n)
    cols = {k: v.reshape(-1, 1) for k, v in stage.cols.items()}
    u = ue_terms(cols, r, beta, stage.c1, NUMPY_OPS)
    size = np.zeros((6, m1, n))
    for j, x in enumerate(_quadratic(u, u.w, u.d_w, u.dd_w)):
        by_cell = stage.cells @ x
        size[j, 0], size[j, 1:] = by_cell[0], -by_cell[1:]
    size[0, 1:] += np.asarray(stage.cells[1:].sum(axis=1))  # an MBS's 1 - w
    g_norm = np.hypot(size[1], size[2])
    h_norm = np.abs(size[3:]).sum(axis=0)  # >= the spectral norm of the 2 x 2 block
    lo = np.maximum(size[0] - dlt[0], 0.0) + N_FLOOR
    hi = size[0] + dlt[0] + N_FLOOR
    p1 = np.maximum(np.abs(np.log(lo) + 1.0), np.abs(np.log(hi) + 1.0)) / LN10
    # Psi's derivatives near an empty cell are unbounded: there, each term's own size
    # bounds its error (|Psi'' G G^T| <= (beta c1 J_max)^2 n / ln10, |G| <= beta c1 J_max n)
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        p2, p3 = 1.0 / (lo * LN10), 1.0 / (lo * lo * LN10)
        j_max = 1000.0 / abs(dz) if dz else np.inf  # |grad ln d^2| <= 1 / |dz| [per km]
        rank_one = np.minimum(
            p3 * dlt[0] * g_norm**2 + p2 * (2 * g_norm * dlt[1] + dlt[1] ** 2),
            2.0 * (beta * c1 * j_max) ** 2 * (hi - N_FLOOR) / LN10,
        )
        curv = np.minimum(p2 * dlt[0] * (h_norm + dlt[2]) + p1 * dlt[2],
                          p1 * (2.0 * h_norm + dlt[2]))  # fmt: skip
        grad = np.minimum(p2 * dlt[0] * g_norm + p1 * dlt[1], p1 * (2.0 * g_norm + dlt[1]))
        cell_err = np.stack([p1 * dlt[0], grad, np.where(dlt[0] > 0, rank_one, 0.0) + curv])
    cell_err = np.nan_to_num(cell_err, nan=0.0).sum(axis=1)
    return phi_err + cell_err
