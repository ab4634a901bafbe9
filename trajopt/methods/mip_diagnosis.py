"""Why a MIP request is infeasible: the closed-form checks that refuse it before any solve
(:func:`face_checks`), and the diagnosis of one the MIP proves infeasible
(:func:`diagnose`), which re-solves with each side-constraint family dropped in turn to
name the ones responsible. Both read the :class:`Request` of the ``"mip"`` method
(:mod:`trajopt.methods.mip`).
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.formulations.grid import Grid, GridProblem
from trajopt.formulations.mip import ArcMIP, ArcSet, MIPSpec, SideConstraints, formulation_for
from trajopt.formulations.mip_feasibility import WalkLengths, budget_conflicts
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


@dataclass(frozen=True)
class Request:
    """A request on the DP's grid: the grid problem (its rewards the per-step objective),
    the rates ``(G, K)`` at its nodes, the side constraints, the arcs of the paths they
    leave and the shape of the programme."""

    gp: GridProblem
    rates: NDArray[np.float64]
    n_ue: int
    side: SideConstraints
    arcs: ArcSet
    spec: MIPSpec

    @property
    def grid(self) -> Grid:
        return self.gp.grid

    @property
    def n(self) -> int:
        return self.gp.n_steps

    def formulation(
        self, no_fly: Sequence[int] | None = None, spec: MIPSpec | None = None
    ) -> ArcMIP | None:
        """The cached formulation of this request's paths (avoiding ``no_fly``, default the
        request's) of shape ``spec`` (default the request's); None if no path is left."""
        no_fly = self.side.no_fly if no_fly is None else no_fly
        spec = self.spec if spec is None else spec
        return formulation_for(
            self.grid.key, self.n, self.gp.start, self.gp.destination, no_fly, spec
        )


# ---------------------------------------------------------------------------- checks
def face_checks(req: Request, stats: dict[str, Any]) -> list[str]:
    """Reasons a request is infeasible on its face (exact closed forms; empty: none found).

    A QoS target above the UE's best time-averaged rate over the paths avoiding the
    no-fly nodes (:meth:`ArcSet.best_mean`, each UE on its own), and path-length and
    hover budgets no path keeps (:func:`budget_conflicts`). Fills
    ``stats["min_rate_best_achievable"]``.
    """
    side, gp, n = req.side, req.gp, req.n
    out: list[str] = []
    if side.min_rate:
        out += _qos_checks(req, stats)
    if side.max_path_length is not None or side.max_hover_steps is not None:
        walks = WalkLengths.build(req.grid, n, gp.start, gp.destination, side.no_fly)
        free_walks = (
            WalkLengths.build(req.grid, n, gp.start, gp.destination) if side.no_fly else None
        )
        out += budget_conflicts(walks, side, free_walks)
    return out


def _qos_checks(req: Request, stats: dict[str, Any]) -> list[str]:
    """The sentence of the QoS targets above their UE's best rate (empty: none), each
    UE's best in ``stats["min_rate_best_achievable"]``."""
    side, rates, n = req.side, req.rates, req.n
    ues = [k for k, _ in side.min_rate]
    best = req.arcs.best_mean(rates[:, ues])
    stats["min_rate_best_achievable"] = {k: float(b) for k, b in zip(ues, best, strict=True)}
    short = [
        (k, q, float(b))
        for (k, q), b in zip(side.min_rate, best, strict=True)
        if q > b * (1 + _QOS_RTOL) + 1e-9
    ]
    if not short:
        return []
    free: dict[int, float] = {}
    if side.no_fly:  # would the targets be reachable without the no-fly nodes?
        whole = ArcSet.build(req.grid, n, req.gp.start, req.gp.destination)
        bad = [k for k, _, _ in short]
        free = dict(zip(bad, whole.best_mean(rates[:, bad]).tolist(), strict=True))
    avoid = " avoiding the no-fly nodes" if side.no_fly else ""
    parts = []
    for k, q, b in short[:_NAMED_UES]:
        text = f"UE {k} asks {q:g}, its best is {b:.4g}"
        if k in free and q <= free[k] * (1 + _QOS_RTOL) + 1e-9:
            text += f" ({free[k]:.4g} without the no-fly nodes)"
        parts.append(text)
    more = len(short) - _NAMED_UES
    tail = f"; and {more} more UEs (stats['min_rate_best_achievable'])" if more > 0 else ""
    who = "UE's target is" if len(short) == 1 else f"{len(short)} UEs' targets are"
    return [
        f"min_rate: {who} above the best rate a path of {n} steps{avoid} gives "
        f"(bps/Hz): " + "; ".join(parts) + tail
    ]


# ---------------------------------------------------------------------------- diagnosis
#: A diagnosis re-solve's verdict (True: feasible, False: infeasible, None: undecided).
_WORDS: dict[bool | None, str] = {True: "feasible", False: "infeasible", None: "undecided"}


def diagnose(
    req: Request, solve: Callable[..., BackendResult], deadline: float
) -> tuple[list[str], dict[str, str]]:
    """Which side-constraint families make an infeasible MIP infeasible.

    Re-solves for feasibility (the first incumbent ends the solve) with each family
    dropped in turn, then with each QoS UE's target alone, then, if
    no single family is to blame, with pairs dropped; every solve gets the time left
    before ``deadline`` or :data:`DIAGNOSIS_CAP_S` after the start of the diagnosis,
    whichever comes first. Without a QoS target the closed forms of
    :class:`WalkLengths` decide at once (the budgets and the no-fly nodes alone need no
    solver). Budgets are dropped through the parameters of the formulation built for
    ``side`` (no rebuild); a dropped ``no_fly`` uses the formulation of the whole grid.

    Returns
    -------
    reasons : list of str
        Sentences for ``stats["infeasible_because"]``.
    verdicts : dict
        ``{"without max_path_length": "feasible" | "infeasible" | "undecided", ...}``.
    """
    d = _Diagnosis(req, solve, deadline)
    fams = req.side.families
    drop_one = {f: d.feasible({f}) for f in fams}
    verdicts = {f"without {f}": _WORDS[v] for f, v in drop_one.items()}
    reasons = _drop_one_reasons(drop_one)
    if "min_rate" in fams:
        reasons += _qos_reasons(d, verdicts)
    if not any(drop_one.values()) and len(fams) > 2:
        for pair in itertools.combinations(fams, 2):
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
        gp, grid, n, side = req.gp, req.grid, req.n, req.side
        self.req, self.solve = req, solve
        self.stop = min(deadline, time.perf_counter() + DIAGNOSIS_CAP_S)
        self.walks = {
            True: WalkLengths.build(grid, n, gp.start, gp.destination, side.no_fly),
            False: WalkLengths.build(grid, n, gp.start, gp.destination),
        }
        self.spec = MIPSpec.of(side, req.n_ue)
        # Longer than any path of N moves: a void length budget.
        self.loose_length = n * grid.max_step * 2.0 + grid.spacing

    def feasible(
        self, drop: Collection[str], keep_ues: Collection[int] | None = None
    ) -> bool | None:
        """Whether the request has a path with the families ``drop`` dropped (and, with
        ``keep_ues``, only those UEs' targets kept); None: undecided in the time left."""
        side, n = self.req.side, self.req.n
        rest = set(side.families) - set(drop)
        length = side.max_path_length if "max_path_length" in rest else None
        hover = side.max_hover_steps if "max_hover_steps" in rest else None
        if not self.walks["no_fly" in rest].feasible(length, hover):
            return False
        if "min_rate" not in rest or (keep_ues is not None and not keep_ues):
            return True
        if self.stop - time.perf_counter() < MIN_SOLVER_TIME_S:
            return None
        form = self.req.formulation(side.no_fly if "no_fly" in rest else (), self.spec)
        if form is None:
            return False
        relaxed = side.relaxed(drop, loose_length=self.loose_length, loose_hover=n,
                               keep_ues=keep_ues)  # fmt: skip
        return self._solve(form, relaxed)

    def _solve(self, form: ArcMIP, relaxed: SideConstraints) -> bool | None:
        """Whether ``form`` under ``relaxed`` has a feasible point (None: undecided)."""
        rates = self.req.rates
        # The objective only guides the search: each kept target's UE rate, relative to
        # the target. With none (a zero objective) HiGHS's root vertex is arbitrary and
        # its first incumbent takes ~30x longer at paper scale.
        kept = [(k, q) for k, q in relaxed.min_rate if q > 0]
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
    """The sentence of the families whose dropping alone makes it feasible, or that leave
    it infeasible."""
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
    """The sentence of the QoS targets out of reach alone with the other families, or of
    targets each reachable alone but not together (the re-solves in ``verdicts``)."""
    side = d.req.side
    ues = [k for k, _ in side.min_rate]
    others = [f for f in side.families if f != "min_rate"]
    with_others = " with " + " and ".join(others) if others else ""
    q_of = dict(side.min_rate)
    if len(ues) == 1:
        alone = {ues[0]: False}  # the UE alone is the request itself
    elif side.max_path_length is None and side.max_hover_steps is None:
        # No budget: each UE's best path (the checks before solving) met its target.
        alone = dict.fromkeys(ues, True)
    else:
        alone = {}
        for k in ues:
            alone[k] = d.feasible((), keep_ues={k})
            verdicts[f"UE {k} alone"] = _WORDS[alone[k]]
    bad = [k for k, v in alone.items() if v is False]
    if bad:
        named = ", ".join(f"UE {k} ({q_of[k]:g} bps/Hz)" for k in bad[:_NAMED_UES])
        more = f" and {len(bad) - _NAMED_UES} more" if len(bad) > _NAMED_UES else ""
        if len(bad) == 1:
            text = f"the target of {named} is out of reach{with_others}"
            text += ", even alone" if len(ues) > 1 else ""
        else:
            text = f"the targets of {named}{more} are out of reach{with_others}, each alone"
        return [f"min_rate: {text}"]
    if all(v is True for v in alone.values()):
        return [
            f"min_rate: each UE's target is reachable alone{with_others}, "
            "but not all of them together"
        ]
    return []
