"""Why a MIP request is infeasible: the closed-form checks that refuse it before any solve
(:func:`face_checks`), and the diagnosis of one the MIP proves infeasible
(:func:`diagnose`), which re-solves with each side constraint dropped in turn to name the
ones responsible, each by its label. Both read the :class:`Request` of the ``"mip"``
method (:mod:`trajopt.methods.mip`).
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Collection
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.formulations.grid import Grid, GridProblem
from trajopt.formulations.mip import (
    CAPACITY_MILP,
    ArcMIP,
    ArcSet,
    CapacityMILP,
    GridCut,
    MIPSide,
    MIPSpec,
    formulation_for,
)
from trajopt.formulations.mip_feasibility import WalkCosts, budget_conflicts, hover_caps
from trajopt.solvers.cvxpy_backend import MIN_SOLVER_TIME_S, BackendResult
from trajopt.status import SOLUTION_PRESENT, Status

__all__ = ["DIAGNOSIS_CAP_S", "Request", "diagnose", "face_checks"]

#: Cap [s] on the diagnosis of an infeasible MIP (it also stops at the deadline): its
#: re-solves are feasibility checks, most of them closed forms or LPs.
DIAGNOSIS_CAP_S = 60.0
#: A QoS target is refused before solving when above the UE's best achievable rate by
#: more than this (relative; plus 1e-9 absolute), clear of the solver's tolerances.
_QOS_RTOL = 1e-7
#: UEs named one by one in a message (the rest are counted; ``stats`` has them all).
_NAMED_UES = 5
#: Words of the sentences with no-fly zones.
_AVOID = " avoiding the no-fly zones"


@dataclass(frozen=True)
class Request:
    """A request on the DP's grid: the grid problem (its rewards the per-step objective, or
    the per-step one of a capacity objective), the rates ``(G, K)`` at its nodes, the side
    constraints, the arcs of the paths they leave, the shape of the programme and the
    capacity objective (None: per step)."""

    gp: GridProblem
    rates: NDArray[np.float64]
    n_ue: int
    side: MIPSide
    arcs: ArcSet
    spec: MIPSpec

    @property
    def grid(self) -> Grid:
        return self.gp.grid

    @property
    def n(self) -> int:
        return self.gp.n_steps

    @property
    def capacity(self) -> CapacityMILP | None:
        return None if self.spec.capacity is None else CAPACITY_MILP[self.spec.capacity]

    def formulation(
        self, cut: GridCut | None = None, spec: MIPSpec | None = None, keep: bytes | None = None
    ) -> ArcMIP | None:
        """The cached formulation of this request's paths (less ``cut``, default the
        request's) of shape ``spec`` (default the request's), on the arcs ``keep`` (default
        all); None if no path is left."""
        cut = self.side.cut if cut is None else cut
        spec = self.spec if spec is None else spec
        return formulation_for(
            self.grid.key, self.n, self.gp.start, self.gp.destination, cut, spec, keep
        )

    def walks(self, cost: NDArray[np.float64] | None, cut: GridCut) -> WalkCosts:
        """:class:`WalkCosts` of ``cost`` (None: the length) on the grid less ``cut``."""
        gp = self.gp
        return WalkCosts.build(self.grid, self.n, gp.start, gp.destination, cut, cost)


# ---------------------------------------------------------------------------- checks
def face_checks(req: Request, stats: dict[str, Any]) -> list[str]:
    """Reasons a request is infeasible on its face (exact closed forms; empty: none found).

    A QoS target above the UE's best time-averaged rate over the paths avoiding the
    no-fly zones (:meth:`ArcSet.best_mean`, each UE on its own), and budgets no path
    keeps, alone or with the hover cap (:func:`budget_conflicts`). Fills
    ``stats["min_rate_best_achievable"]``.
    """
    side = req.side
    out: list[str] = []
    if side.floors:
        out += _qos_checks(req, stats)
    if side.resources:
        _, budgets = hover_caps(req.grid, side.resources)
        cut, whole = side.cut, GridCut()
        walks = {r.label: req.walks(r.cost, cut) for r in budgets}
        walks = walks or {"": req.walks(None, cut)}
        free = {r.label: req.walks(r.cost, whole) for r in budgets} if side.zones else None
        avoid = _AVOID if side.zones else ""
        out += budget_conflicts(req.grid, walks, side.resources, avoid, free)
    return out


def _qos_checks(req: Request, stats: dict[str, Any]) -> list[str]:
    """The sentences of the QoS targets above their UE's best rate (empty: none), each
    UE's best in ``stats["min_rate_best_achievable"]``."""
    side, rates = req.side, req.rates
    ues = sorted(set(side.floor_ues.tolist()))
    best = dict(zip(ues, req.arcs.best_mean(rates[:, ues]).tolist(), strict=True))
    stats["min_rate_best_achievable"] = best
    out = []
    for f in side.floors:
        short = [
            (int(k), float(q), best[int(k)])
            for k, q in zip(f.ues, f.r_min, strict=True)
            if q > best[int(k)] * (1 + _QOS_RTOL) + 1e-9
        ]
        if short:
            out.append(_short_sentence(req, f.label, short))
    return out


def _short_sentence(req: Request, label: str, short: list[tuple[int, float, float]]) -> str:
    """The sentence of one floor's targets above their UE's best rate."""
    free: dict[int, float] = {}
    side = req.side
    if side.zones:  # would the targets be reachable without the no-fly zones?
        whole = ArcSet.build(req.grid, req.n, req.gp.start, req.gp.destination)
        bad = [k for k, _, _ in short]
        free = dict(zip(bad, whole.best_mean(req.rates[:, bad]).tolist(), strict=True))
    avoid = _AVOID if side.zones else ""
    parts = []
    for k, q, b in short[:_NAMED_UES]:
        text = f"UE {k} asks {q:g}, its best is {b:.4g}"
        if k in free and q <= free[k] * (1 + _QOS_RTOL) + 1e-9:
            text += f" ({free[k]:.4g} without the no-fly zones)"
        parts.append(text)
    more = len(short) - _NAMED_UES
    tail = f"; and {more} more UEs (stats['min_rate_best_achievable'])" if more > 0 else ""
    who = "UE's target is" if len(short) == 1 else f"{len(short)} UEs' targets are"
    return (
        f"{label}: {who} above the best rate a path of {req.n} steps{avoid} gives "
        f"(bps/Hz): " + "; ".join(parts) + tail
    )


# ---------------------------------------------------------------------------- diagnosis
#: A diagnosis re-solve's verdict (True: feasible, False: infeasible, None: undecided).
_WORDS: dict[bool | None, str] = {True: "feasible", False: "infeasible", None: "undecided"}


def diagnose(
    req: Request, solve: Callable[..., BackendResult], deadline: float
) -> tuple[list[str], dict[str, str]]:
    """Which side constraints make an infeasible MIP infeasible.

    Re-solves for feasibility (the first incumbent ends the solve) with each constraint
    dropped in turn, then with each QoS UE's target alone, then, if no single constraint
    is to blame, with pairs dropped; every solve gets the time left before ``deadline``
    or :data:`DIAGNOSIS_CAP_S` after the start of the diagnosis, whichever comes first.
    Without a QoS target and with at most one budget besides the hover cap the closed
    forms of :class:`WalkCosts` decide at once (the budgets and the no-fly zones alone
    need no solver). Budgets and floors are dropped through the parameters of the
    formulation built for ``side`` (no rebuild); a dropped zone uses the formulation of
    the grid less the zones kept.

    Returns
    -------
    reasons : list of str
        Sentences for ``stats["infeasible_because"]``.
    verdicts : dict
        ``{"without max_path_length(metres=1600)": "feasible" | "infeasible" |
        "undecided", ...}``, keyed by the constraints' labels.
    """
    d = _Diagnosis(req, solve, deadline)
    items = req.side.labels
    drop_one = {f: d.feasible({f}) for f in items}
    verdicts = {f"without {f}": _WORDS[v] for f, v in drop_one.items()}
    reasons = _drop_one_reasons(drop_one)
    if req.side.floors:
        reasons += _qos_reasons(d, verdicts)
    if not any(drop_one.values()) and len(items) > 2:
        for pair in itertools.combinations(items, 2):
            v = d.feasible(pair)
            verdicts[f"without {' and '.join(pair)}"] = _WORDS[v]
            if v:
                reasons.append(f"dropping {' and '.join(pair)} together makes it feasible")
    if "undecided" in verdicts.values():
        reasons.append("the diagnosis ran out of time before deciding every case")
    return reasons, verdicts


class _Diagnosis:
    """The feasibility re-solves of one diagnosis, by its own ``stop`` time."""

    def __init__(self, req: Request, solve: Callable[..., BackendResult], deadline: float) -> None:
        self.req, self.solve = req, solve
        self.stop = min(deadline, time.perf_counter() + DIAGNOSIS_CAP_S)
        self.spec = MIPSpec.of(req.side, req.n_ue)
        self._walks: dict[tuple[str, GridCut], WalkCosts] = {}

    def walks(self, label: str, cost: NDArray[np.float64] | None, cut: GridCut) -> WalkCosts:
        """The :class:`WalkCosts` of a budget (``label``) on the grid less ``cut`` (cached)."""
        key = (label, cut)
        if key not in self._walks:
            self._walks[key] = self.req.walks(cost, cut)
        return self._walks[key]

    def closed_form(self, drop: Collection[str]) -> bool | None:
        """The verdict of the closed forms on the zones and budgets left (None: they do
        not decide: two budgets besides the hover cap)."""
        side = self.req.side
        cut = MIPSide(tuple(z for z in side.zones if z.label not in drop)).cut
        kept = [r for r in side.resources if r.label not in drop]
        cap, budgets = hover_caps(self.req.grid, kept)
        if not self.walks("", None, cut).feasible(None, cap):
            return False
        if any(not self.walks(r.label, r.cost, cut).feasible(r.budget, cap) for r in budgets):
            return False
        return True if len(budgets) <= 1 else None

    def feasible(
        self, drop: Collection[str], keep_ues: Collection[int] | None = None
    ) -> bool | None:
        """Whether the request has a path with the constraints ``drop`` dropped (and, with
        ``keep_ues``, only those UEs' targets kept); None: undecided in the time left."""
        side, n = self.req.side, self.req.n
        closed = self.closed_form(drop)
        if closed is False:
            return False
        floors = [f for f in side.floors if f.label not in drop]
        if closed and (not floors or (keep_ues is not None and not keep_ues)):
            return True
        if self.stop - time.perf_counter() < MIN_SOLVER_TIME_S:
            return None
        cut = MIPSide(tuple(z for z in side.zones if z.label not in drop)).cut
        form = self.req.formulation(cut, self.spec)
        if form is None:
            return False
        return self._solve(form, side.relaxed(drop, n, keep_ues))

    def _solve(self, form: ArcMIP, relaxed: MIPSide) -> bool | None:
        """Whether ``form`` under ``relaxed`` has a feasible point (None: undecided)."""
        rates = self.req.rates
        # The objective only guides the search: each kept target's UE rate, relative to
        # the target. With none (a zero objective) HiGHS's root vertex is arbitrary and
        # its first incumbent takes ~30x longer at paper scale.
        kept = [(k, q) for k, q in zip(relaxed.floor_ues, relaxed.floor_values, strict=True)
                if q > 0]  # fmt: skip
        guide = sum((rates[:, k] / q for k, q in kept), np.zeros(self.req.grid.n_nodes))
        with form.lock:
            form.set_data(guide, rates, relaxed)
            # The relaxation first: its infeasibility is a proof, found in a fraction of
            # the time branch and bound takes to prove the same.
            lp = self.solve(form.lp, stop=self.stop, mip_rel_gap=None)
            if lp.status is Status.INFEASIBLE:
                return False
            res = self.solve(form.mip, stop=self.stop, mip_rel_gap=None, feasibility=True)
        if res.status is Status.INFEASIBLE:
            return False
        found = res.value is not None and res.feasible is not False
        if res.status in SOLUTION_PRESENT and found:
            return True
        return None


def _drop_one_reasons(drop_one: dict[str, bool | None]) -> list[str]:
    """The sentence of the constraints whose dropping alone makes it feasible, or that
    leave it infeasible."""
    fixes = [f for f, v in drop_one.items() if v]
    stays = [f for f, v in drop_one.items() if v is False]
    if fixes:
        text = "dropping " + " or ".join(fixes) + " makes it feasible"
        if stays:
            text += "; without " + " or ".join(stays) + " it stays infeasible"
        return [text]
    if stays and len(drop_one) > 1:
        return ["dropping any one of " + ", ".join(stays) + " leaves it infeasible"]
    return []


def _qos_reasons(d: _Diagnosis, verdicts: dict[str, str]) -> list[str]:
    """The sentence of the QoS targets out of reach alone with the other constraints, or
    of targets each reachable alone but not together (the re-solves in ``verdicts``)."""
    side = d.req.side
    target: dict[int, tuple[float, str]] = {}
    for f in side.floors:
        for k, q in zip(f.ues.tolist(), f.r_min.tolist(), strict=True):
            target.setdefault(k, (q, f.label))
    others = [x.label for x in (*side.zones, *side.resources)]
    with_others = " with " + " and ".join(others) if others else ""
    if len(side.floor_ues) == 1:
        alone = {next(iter(target)): False}  # the UE alone is the request itself
    elif not side.resources:
        # No budget: each UE's best path (the checks before solving) met its target.
        alone = dict.fromkeys(target, True)
    else:
        alone = {}
        for k in target:
            alone[k] = d.feasible((), keep_ues={k})
            verdicts[f"UE {k} alone"] = _WORDS[alone[k]]
    bad = [k for k, v in alone.items() if v is False]
    floors = " and ".join(f.label for f in side.floors)
    if bad:
        named = ", ".join(f"UE {k} ({target[k][0]:g} bps/Hz)" for k in bad[:_NAMED_UES])
        more = f" and {len(bad) - _NAMED_UES} more" if len(bad) > _NAMED_UES else ""
        if len(bad) == 1:
            text = f"the target of {named} is out of reach{with_others}"
            text += ", even alone" if len(target) > 1 else ""
        else:
            text = f"the targets of {named}{more} are out of reach{with_others}, each alone"
        return [f"{floors}: {text}"]
    if all(v is True for v in alone.values()):
        return [
            f"{floors}: each UE's target is reachable alone{with_others}, "
            "but not all of them together"
        ]
    return []
