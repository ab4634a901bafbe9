"""Objectives of problem (3) as objects, and their registry (docs/model.md, *Objectives*).

A per-step objective maps a rate matrix ``R`` of shape ``(P, K)`` [bps/Hz] (one row per UAV
position) to ``(P,)`` values; it is additive over time, ``J = sum_{i<N} C(r_i)``, so the grid
DP is exact for it. An energy penalty ``- lambda E`` keeps it additive (each move spends a
fixed energy). A capacity objective acts on the per-UE capacities ``c (K,)`` (time-averaged
rates: max-min, the long-term PF); it is not additive over time, so the DP refuses it.

An objective carries what each kind of formulation needs: its NumPy law (the exact
evaluation and the grid's rewards) and, optionally, a smooth form of the soft rates for the
NLP (``smooth``). The built-in objectives' smooth forms live with the NLP's surrogates
(:data:`trajopt.formulations.surrogates.SURROGATES`, by name). A user's own objective is an
:class:`Objective` built from a NumPy per-step law, with or without a smooth form.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import TrajoptError, lookup
from trajopt.motion.energy import ROTARY_WING, RotaryWing

__all__ = [
    "LONGTERM_OBJECTIVES",
    "OBJECTIVES",
    "P5_LEVEL",
    "Objective",
    "energy_penalised",
    "get_objective",
    "objective_from",
    "weighted_pf",
]

Array = NDArray[np.float64]

#: The largest weight an objective takes (weighted PF's ``w_k``, the energy penalty's
#: ``lambda`` [1/J]): times any rate sum or energy the request limits allow, the DP's values
#: stay finite, far from float64's overflow (beyond it, rescale the objective).
MAX_WEIGHT = 1e12

#: The tail level of the ``p5`` scheduler: the 5th percentile of the rates (and the level of
#: the CVaR that stands in for it in the smooth surrogate).
P5_LEVEL = 0.05


@dataclass(frozen=True)
class Objective:
    """An objective of problem (3).

    Attributes
    ----------
    name
        Registry key (and the key of its built-in smooth form, if any).
    per_step
        ``R (P, K) -> C (P,)``; None for a capacity objective.
    description
        The formula, for summaries and docs.
    of_capacity
        ``c (K,) -> J`` for a capacity objective (``per_step`` is then None).
    smooth
        A user's smooth form: ``(soft rates (K,), xp) -> C~`` per step (of the capacities,
        for a capacity objective), written with ``xp`` (``casadi``); None: the built-in
        surrogate of ``name``, if there is one.
    energy_weight : float [1/J]
        ``lambda`` of an energy penalty ``J - lambda E`` (0: none).
    energy_model
        The power model of the penalty.
    params
        What :meth:`to_dict` writes besides the name (None: the objective is not writable).
    base
        For a derived objective (weighted, energy-penalised): the objective it derives from.
    """

    name: str
    per_step: Callable[[Array], Array] | None
    description: str
    of_capacity: Callable[[Array], float] | None = None
    smooth: Callable[[Any, Any], Any] | None = None
    energy_weight: float = 0.0
    energy_model: RotaryWing = field(default=ROTARY_WING, repr=False)
    params: Mapping[str, Any] | None = field(default_factory=dict, repr=False)
    base: Objective | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if (self.per_step is None) == (self.of_capacity is None):
            raise TrajoptError(f"objective {self.name!r} needs one of per_step, of_capacity")
        if not (math.isfinite(self.energy_weight) and self.energy_weight >= 0):
            raise TrajoptError(f"energy weight must be >= 0 [1/J]; got {self.energy_weight!r}")

    def __reduce_ex__(self, protocol: Any) -> Any:
        # A registered objective travels by name, so that the copy is the registry's own
        # object, which the methods recognise (``Method.refusal`` compares identities).
        if OBJECTIVES.get(self.name) is self:
            return get_objective, (self.name,)
        return super().__reduce_ex__(protocol)

    @property
    def additive(self) -> bool:
        """Whether ``J`` is a sum over the steps (and the moves), so that the grid DP is exact."""
        return self.per_step is not None

    def __call__(self, rates: Array) -> Array:
        """The per-step values ``C (P,)`` of rates ``(P, K)``."""
        if self.per_step is None:
            raise TrajoptError(f"objective {self.name!r} acts on the capacities, not per step")
        return self.per_step(np.atleast_2d(rates))

    def value(self, rates: Array, energy_j: float = 0.0) -> float:
        """``J`` of the rates ``(N, K)`` at the waypoints (and the energy spent [J])."""
        if self.per_step is None:
            assert self.of_capacity is not None
            core = float(self.of_capacity(np.atleast_2d(rates).mean(axis=0)))
        else:
            core = float(self(rates).sum())
        return core - self.energy_weight * energy_j

    def to_dict(self) -> str | dict[str, Any]:
        """The scenario file's ``"objective"``: the name, or ``{"type": ..., params}``."""
        if self.params is None:
            raise TrajoptError(f"objective {self.name!r} is a user's own and cannot be written")
        return self.name if not self.params else {"type": self.name, **self.params}


def _pf(rates: Array) -> Array:
    return np.log10(rates).sum(axis=-1)


def _sum(rates: Array) -> Array:
    return rates.sum(axis=-1)


def _p5(rates: Array) -> Array:
    return np.percentile(rates, 100.0 * P5_LEVEL, axis=-1)


def _pf_longterm(c: Array) -> float:
    return float(np.log10(c).sum())


def _p5_longterm(c: Array) -> float:
    return float(np.percentile(c, 100.0 * P5_LEVEL))


#: Registry of the objectives by name: the paper's schedulers (per step). Users add their
#: own :class:`Objective`.
OBJECTIVES: dict[str, Objective] = {
    "pf": Objective("pf", _pf, "proportional fair: sum_k log10 R_k"),
    "sum": Objective("sum", _sum, "sum rate: sum_k R_k"),
    "p5": Objective("p5", _p5, "5th percentile of R_k (linear interpolation)"),
}

#: Long-term objectives of the per-UE capacities ``c (K,)`` (beyond the paper), reported in
#: every evaluation.
LONGTERM_OBJECTIVES: dict[str, Callable[[Array], float]] = {
    "pf_longterm": _pf_longterm,
    "p5_longterm": _p5_longterm,
}


def get_objective(name: str) -> Objective:
    """Look an objective up by name; an unknown name lists the valid ones."""
    return lookup(OBJECTIVES, name, "objective")


@dataclass(frozen=True)
class _WeightedPF:
    """``sum_k w_k log10 R_k``: a per-step law with its weights (picklable)."""

    weights: tuple[float, ...]

    def __call__(self, rates: Array) -> Array:
        w = np.asarray(self.weights)
        if rates.shape[-1] != w.shape[0]:
            raise TrajoptError(f"weighted_pf has {w.shape[0]} weights for {rates.shape[-1]} UEs")
        return np.log10(rates) @ w


def weighted_pf(weights: ArrayLike) -> Objective:
    """Weighted proportional fairness ``C = sum_k w_k log10 R_k``.

    Parameters
    ----------
    weights : (K,)
        One non-negative finite weight per UE.
    """
    try:
        w = np.asarray(weights, dtype=float)
    except (TypeError, ValueError):
        raise TrajoptError(f"weighted_pf weights must be numbers; got {weights!r}") from None
    if w.ndim != 1 or w.size == 0 or not np.all(np.isfinite(w)) or np.any(w < 0):
        raise TrajoptError("weighted_pf weights must be a list of non-negative finite numbers")
    if np.any(w > MAX_WEIGHT):
        raise TrajoptError(f"weighted_pf weights must be in [0, {MAX_WEIGHT:g}]; got {w.max():g}")
    ws = tuple(float(x) for x in w)
    return Objective(
        "weighted_pf",
        _WeightedPF(ws),
        "weighted proportional fair: sum_k w_k log10 R_k",
        params={"weights": list(ws)},
    )


def energy_penalised(
    base: str | Objective = "pf", weight: float = 1e-3, model: RotaryWing = ROTARY_WING
) -> Objective:
    """``J - lambda E``: an additive objective less the propulsion energy as flown.

    Parameters
    ----------
    base
        An additive objective (name or object).
    weight : float [1/J]
        ``lambda`` (objective units per joule).
    model
        The power model.
    """
    b = objective_from(base)
    if not b.additive:
        raise TrajoptError(f"energy_penalised needs an additive objective; {b.name!r} is not")
    if isinstance(weight, bool) or not isinstance(weight, int | float) or not math.isfinite(weight):
        raise TrajoptError(f"energy_penalised weight must be a finite number [1/J]; got {weight!r}")
    if not 0.0 <= weight <= MAX_WEIGHT:
        raise TrajoptError(
            f"energy_penalised weight must be in [0, {MAX_WEIGHT:g}] [1/J]; got {weight!r}"
        )
    if not isinstance(model, RotaryWing):
        raise TrajoptError(f"energy_penalised model must be a RotaryWing; got {model!r}")
    params = None if b.params is None else {"base": b.to_dict(), "weight": float(weight)}
    if params is not None and model != ROTARY_WING:
        params["model"] = model.to_dict()
    return Objective(
        "energy_penalised",
        b.per_step,
        f"{b.description}, less {weight:g} per joule of propulsion energy",
        smooth=b.smooth,
        energy_weight=float(weight),
        energy_model=model,
        params=params,
        base=b,
    )


#: Parametrised objectives a scenario file may name by ``{"type": ...}``.
_FACTORIES: dict[str, Callable[..., Objective]] = {
    "weighted_pf": weighted_pf,
    "energy_penalised": energy_penalised,
}


def objective_from(spec: str | Objective | Mapping[str, Any]) -> Objective:
    """An objective from a name, an :class:`Objective`, or a file's ``{"type": ..., ...}``."""
    if isinstance(spec, Objective):
        return spec
    if isinstance(spec, str):
        return get_objective(spec)
    if isinstance(spec, Mapping) and "type" in spec:
        make = lookup(_FACTORIES, spec["type"], "objective type")
        kw = {k: v for k, v in spec.items() if k != "type"}
        if "model" in kw:
            kw["model"] = RotaryWing.from_dict(kw["model"], "objective model")
        try:
            return make(**kw)
        except TypeError as exc:
            raise TrajoptError(f"objective {spec['type']!r}: {exc}") from None
    raise TrajoptError(
        f"objective must be a name ({', '.join(sorted(OBJECTIVES))}), an Objective or "
        f'{{"type": {", ".join(sorted(_FACTORIES))}, ...}}; got {spec!r}'
    )
