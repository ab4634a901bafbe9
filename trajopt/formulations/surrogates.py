r"""Smooth surrogates of the per-step objective of problem (3), in CasADi SX.

The association, cell sizes and rates become soft in a temperature ``beta`` [1/dB]; the
derivation and the measured distance to the exact objective are in ``docs/surrogates.md``.

Build once, solve many: :func:`stage_functions` (SX functions of one position and their
derivatives, per scenario and objective) is cached; every transcription maps them.
:func:`parametric_stage_functions` are the same functions with the network (UE and MBS
positions, the MBS powers at each UE, each UE's strongest MBS) as one more input, ``net``,
built once per shape (:func:`~trajopt.formulations.soft_network.shape_key`: sizes and physics
options) and given :func:`~trajopt.formulations.soft_network.network_data` per network: their
values, and pf's derivatives, are those of :func:`stage_functions` of that network, bit for
bit (``tests/test_parametric.py``).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import casadi as ca

from trajopt.errors import TrajoptError, lookup
from trajopt.formulations.soft_links import soft_link
from trajopt.formulations.soft_network import (
    LN10,
    check_supported,
    constant_net,
    shape_key,
    symbolic_net,
)
from trajopt.formulations.structured import (
    TWO_LEVEL,
    has_structured,
    pf_any_structured,
    pf_numpy_stage,
    two_level,
    two_level_pays,
)
from trajopt.model.scenario import Scenario
from trajopt.motion.energy import RotaryWing
from trajopt.problem.objectives import P5_LEVEL, Objective, objective_from
from trajopt.util.caches import build_cache, cached
from trajopt.util.lru import BuildCache

__all__ = [
    "CVAR_ALPHA",
    "PARAMETRIC_OBJECTIVES",
    "SURROGATES",
    "WEIGHTED_PF",
    "SmoothObjective",
    "SoftRateFunctions",
    "StageFunctions",
    "Surrogate",
    "function_name",
    "numpy_stage_hessian",
    "parametric_stage_functions",
    "shared_stage_functions",
    "shared_stage_key",
    "smooth_objective",
    "soft_rate_functions",
    "stage_functions",
    "surrogate_function",
]

#: Tail level of the CVaR surrogate of ``p5``: the percentile's own level.
CVAR_ALPHA = P5_LEVEL


def _sur_sum(lk: Any, t: Any, tau: Any, sc: Scenario, theta: Any, a: Any) -> Any:
    return ca.sum1(lk.soft_rates())


def _sur_pf(lk: Any, t: Any, tau: Any, sc: Scenario, theta: Any, a: Any) -> Any:
    return lk.expected_log_rate()


def _sur_p5(lk: Any, t: Any, tau: Any, sc: Scenario, theta: Any, a: Any) -> Any:
    r = lk.soft_rates()
    z = (t - r) / tau
    hinge = tau * (ca.fmax(z, 0) + ca.log1p(ca.exp(-ca.fabs(z))))  # tau softplus(z / tau)
    cvar = t - ca.sum1(hinge) / (CVAR_ALPHA * sc.n_ue)
    return theta * cvar + (1.0 - theta) * ca.dot(a, r)


def _sur_weighted_pf(lk: Any, t: Any, tau: Any, sc: Scenario, theta: Any, a: Any) -> Any:
    return ca.dot(a, ca.log(lk.soft_rates())) / LN10


@dataclass(frozen=True)
class Surrogate:
    """A smooth per-step surrogate: ``n_aux`` auxiliary variables per step and its builder.

    ``weighted``: it reads one weight per UE, ``a (K,)``, a parameter of every step;
    ``ranked``: those weights are the frozen ranks of a percentile (``p5``), which the
    pipeline sets at a point and solves a last stage on.
    """

    name: str
    n_aux: int
    build: Callable[[Any, Any, Any, Scenario, Any, Any], Any]
    description: str
    weighted: bool = False
    #: ``(scenario, r, beta, net=None) -> (value, gradient, Hessian)`` written out, if any.
    structured: Callable[..., tuple[Any, Any, Any]] | None = None
    #: ``scenario -> stage Hessian of n positions in NumPy, or None`` (where written).
    numpy_stage: Callable[[Scenario], Callable[..., tuple[Any, Any, Any]] | None] | None = None
    ranked: bool = False


#: Registry of per-step surrogates, keyed like :data:`trajopt.problem.objectives.OBJECTIVES`.
SURROGATES: dict[str, Surrogate] = {
    "pf": Surrogate(
        "pf",
        0,
        _sur_pf,
        "expected log-rate under the soft association",
        structured=pf_any_structured,
        numpy_stage=pf_numpy_stage,
    ),
    "sum": Surrogate("sum", 0, _sur_sum, "sum of soft round-robin rates"),
    "p5": Surrogate(
        "p5",
        1,
        _sur_p5,
        "CVaR at P5_LEVEL of the soft rates (theta = 1) or frozen-rank percentile (theta = 0)",
        weighted=True,
        ranked=True,
    ),
}

#: The smooth form of :func:`~trajopt.problem.objectives.weighted_pf`: ``sum_k a_k log10 R~_k``
#: of the soft rates, its weights ``a`` parameters of the programme.
WEIGHTED_PF = Surrogate(
    "weighted_pf", 0, _sur_weighted_pf, "weighted sum of the log10 soft rates", weighted=True
)


@dataclass(frozen=True, eq=False)
class StageFunctions:
    """The per-step surrogate of one position and its derivatives, SX functions.

    Each maps ``(r (2,) [km], t (n_aux,) [bps/Hz], beta [1/dB], tau [bps/Hz], theta,
    a (n_weights,))`` to

    * ``value``: ``C~`` (scalar);
    * ``gradient``: ``(C~, dC~/dz)`` with ``z = (r, t)``, ``(d,)``;
    * ``hessian``: ``(C~, dC~/dz, d2C~/dz2)``, the Hessian ``(d, d)`` dense;

    ``d = 2 + n_aux``. Built once per scenario and objective, then mapped over steps.
    The parametric ones (:func:`parametric_stage_functions`, ``n_data > 0``) take the
    network as a last input, ``net`` (``(n_data,)``, :func:`network_data`).
    """

    value: ca.Function
    gradient: ca.Function
    hessian: ca.Function
    n_aux: int
    n_weights: int
    n_data: int = 0


def _surrogate(objective: str | Surrogate) -> Surrogate:
    """A surrogate given as itself or by its name in :data:`SURROGATES`."""
    if isinstance(objective, Surrogate):
        return objective
    return lookup(SURROGATES, objective, "objective")


def _build_stage(
    scenario: Scenario, objective: str | Surrogate, parametric: bool
) -> StageFunctions:
    sur = _surrogate(objective)
    objective = function_name(sur.name)
    check_supported(scenario)
    r = ca.SX.sym("r", 2)
    t = ca.SX.sym("t", sur.n_aux)
    beta = ca.SX.sym("beta")
    tau = ca.SX.sym("tau")
    theta = ca.SX.sym("theta")
    a = ca.SX.sym("a", scenario.n_ue if sur.weighted else 0)
    if parametric:
        net, data = symbolic_net(scenario)
    else:
        net, data = constant_net(scenario), ca.SX(0, 1)
    value = sur.build(soft_link(scenario, r, beta, net), t, tau, scenario, theta, a)
    z = ca.vertcat(r, t)
    if sur.structured is not None and sur.n_aux == 0 and has_structured(scenario):
        value_s, grad, hess = sur.structured(scenario, r, beta, net)
    elif TWO_LEVEL and two_level_pays(scenario):
        value_s, grad, hess = two_level(scenario, sur, r, t, beta, tau, theta, a, net)
    else:
        hess, grad = ca.hessian(value, z)
        value_s = value
    ins, names = [r, t, beta, tau, theta, a], ["r", "t", "beta", "tau", "theta", "a"]
    if parametric:
        ins, names = [*ins, data], [*names, "net"]
    return StageFunctions(
        ca.Function(f"C_{objective}", ins, [value], names, ["C"]),
        ca.Function(f"dC_{objective}", ins, [value_s, grad], names, ["C", "grad"]),
        ca.Function(f"d2C_{objective}", ins, [value_s, grad, hess], names, ["C", "grad", "hess"]),
        sur.n_aux,
        int(a.numel()),
        int(data.numel()),
    )


def function_name(name: str) -> str:
    """``name`` as the tail of a CasADi function's name (letters, digits, single ``_``)."""
    return re.sub(r"_+", "_", re.sub(r"[^A-Za-z0-9]", "_", name)).strip("_") or "user"


@cached(64, "per (scenario, objective): above the 32 transcriptions built on them")
def stage_functions(scenario: Scenario, objective: str | Surrogate) -> StageFunctions:
    """The cached :class:`StageFunctions` of ``scenario`` and ``objective`` (a name in
    :data:`SURROGATES` or a :class:`Surrogate`)."""
    return _build_stage(scenario, objective, parametric=False)


#: Parametric stage functions kept per process, by shape and objective.
PARAMETRIC_CACHE_SIZE = 64
_parametric: BuildCache[StageFunctions] = build_cache(
    f"{__name__}._parametric", PARAMETRIC_CACHE_SIZE, "a sweep's ten shapes x its objectives"
)


def parametric_stage_functions(scenario: Scenario, objective: str) -> StageFunctions:
    """The cached :class:`StageFunctions` of ``scenario``'s shape
    (:func:`~trajopt.formulations.soft_network.shape_key`) and ``objective``, with the network as
    their last input ``net`` (:func:`~trajopt.formulations.soft_network.network_data`).

    Built once for every network of one shape: given ``network_data(sc)``, the value
    (and, for pf, every output) is what ``stage_functions(sc, objective)`` returns, bit
    for bit (the network's constants are the same numbers, its cells a one-hot matrix
    whose empty cells add exact zeros; CasADi's AD, which sum and p5 differentiate with,
    sums the one-hot terms in another order). The network of ``scenario`` is not read.
    """
    key = (shape_key(scenario), str(objective))
    return _parametric.get(key, lambda: _build_stage(scenario, objective, parametric=True))


#: Objectives whose transcriptions are built per shape on :func:`parametric_stage_functions`.
#: pf's derivatives are written out (or, under backhaul, equal bit for bit on every network
#: tried): the parametric functions give the same numbers. sum and p5 differentiate through
#: the cells by CasADi's AD, which sums the one-hot cells' terms in another order (gradients
#: 1e-15 apart, so IPOPT's iterates drift): they keep the network in the programme.
PARAMETRIC_OBJECTIVES: frozenset[str] = frozenset({"pf"})


def shared_stage_key(scenario: Scenario, objective: str, per_shape: bool = True) -> Any:
    """The key of the programmes that share :func:`shared_stage_functions`, without
    building them."""
    if per_shape and objective in PARAMETRIC_OBJECTIVES:
        return ("shape", shape_key(scenario))
    return ("scenario", scenario)


def shared_stage_functions(
    scenario: Scenario, objective: str, per_shape: bool = True
) -> tuple[StageFunctions, Any]:
    """The stage functions a transcription of ``scenario`` is built on, and the key of the
    programmes that share them (:func:`shared_stage_key`): the shape
    (:func:`~trajopt.formulations.soft_network.shape_key`, parametric functions) for
    :data:`PARAMETRIC_OBJECTIVES` when ``per_shape``, else the scenario itself (its network
    in the functions)."""
    key = shared_stage_key(scenario, objective, per_shape)
    if key[0] == "shape":
        return parametric_stage_functions(scenario, objective), key
    return stage_functions(scenario, objective), key


@cached(64, "per (scenario, objective), as stage_functions")
def numpy_stage_hessian(
    scenario: Scenario, objective: str | Surrogate
) -> Callable[..., tuple[Any, Any, Any]] | None:
    """The stage Hessian of ``objective`` on ``scenario`` in NumPy, ``n`` positions at a
    time, where the surrogate has one (pf on a log-affine link), else None (cached).

    ``(r (2, n) [km], t, beta, tau, theta, a) -> (C~ (n,), dC~/dr (2, n), d2C~/dr2
    (2, 2, n))``: the numbers of ``stage_functions(scenario, objective).hessian`` mapped
    over the positions, to rounding (``tests/test_numpy_stage.py``).
    """
    sur = _surrogate(objective)
    check_supported(scenario)
    return sur.numpy_stage(scenario) if sur.numpy_stage is not None else None


def surrogate_function(scenario: Scenario, objective: str) -> ca.Function:
    """The per-step surrogate ``C~(r, t; beta, tau)`` of one position (SX, cached).

    Inputs: ``r`` (2,) [km], ``t`` (n_aux,) [bps/Hz], ``beta`` [1/dB], ``tau`` [bps/Hz],
    ``theta`` and ``a`` (n_weights,) (``p5`` only: 1 and zeros give the CVaR surrogate).
    Output: the scalar surrogate, in the units of the objective.
    """
    return stage_functions(scenario, objective).value


# ---------------------------------------------------------------------------- soft rates
@dataclass(frozen=True, eq=False)
class SoftRateFunctions:
    """The soft rates of one position and their derivatives, SX functions.

    Each takes ``(r (2,) [km], beta [1/dB], ...)`` and, when parametric, the network
    ``net`` last:

    * ``value``: ``R~ (K,)`` [bps/Hz];
    * ``jacobian``: ``dR~/dr (K, 2)``;
    * ``hessian``: ``(r, beta, mu (K,)) -> d2(mu . R~)/dr2 (2, 2)``, the Hessian of a
      weighted sum (what a Lagrangian needs of rows that read the capacities).
    """

    value: ca.Function
    jacobian: ca.Function
    hessian: ca.Function


def _build_soft_rates(scenario: Scenario, parametric: bool) -> SoftRateFunctions:
    """The soft rates of one position
    (:meth:`~trajopt.formulations.soft_links._Link.soft_rates`) and their derivatives."""
    check_supported(scenario)
    r = ca.SX.sym("r", 2)
    beta = ca.SX.sym("beta")
    mu = ca.SX.sym("mu", scenario.n_ue)
    if parametric:
        net, data = symbolic_net(scenario)
        tail, names = [data], ["net"]
    else:
        net, tail, names = constant_net(scenario), [], []
    rates = soft_link(scenario, r, beta, net).soft_rates()
    hess, _ = ca.hessian(ca.dot(mu, rates), r)
    ins, head = [r, beta, *tail], ["r", "beta", *names]
    return SoftRateFunctions(
        ca.Function("soft_rates", ins, [rates], head, ["R"]),
        ca.Function("soft_rates_jac", ins, [ca.jacobian(rates, r)], head, ["dR"]),
        ca.Function(
            "soft_rates_hess", [r, beta, mu, *tail], [hess], ["r", "beta", "mu", *names], ["H"]
        ),
    )


@cached(64, "per scenario, as stage_functions")
def _soft_rates(scenario: Scenario) -> SoftRateFunctions:
    return _build_soft_rates(scenario, parametric=False)


_parametric_rates: BuildCache[SoftRateFunctions] = build_cache(
    f"{__name__}._parametric_rates", PARAMETRIC_CACHE_SIZE, "per shape, as _parametric"
)


def soft_rate_functions(scenario: Scenario, parametric: bool = False) -> SoftRateFunctions:
    """The cached soft rates of one position and their derivatives
    (:class:`SoftRateFunctions`) of ``scenario``'s network, or (``parametric``) of its
    shape, the network as :func:`~trajopt.formulations.soft_network.network_data`, like
    :func:`parametric_stage_functions`."""
    if parametric:
        key = shape_key(scenario)
        return _parametric_rates.get(key, lambda: _build_soft_rates(scenario, parametric=True))
    return _soft_rates(scenario)


# ---------------------------------------------------------------------------- objectives
@dataclass(frozen=True)
class SmoothObjective:
    """How the NLP optimises an objective: its per-step surrogate and its energy penalty.

    Compared and hashed by what shapes a programme (``surrogate``, ``schedule``,
    ``energy_model``): the weights and the penalty's weight are its parameters, so one build
    serves every weight vector and every ``lambda``.

    Attributes
    ----------
    surrogate : str or Surrogate
        What :func:`stage_functions` takes: a name of :data:`SURROGATES` or a
        :class:`Surrogate`.
    schedule : str
        The key of :data:`~trajopt.formulations.smoothing.DEFAULT_BETAS` its continuation
        follows by default.
    energy_model : RotaryWing or None
        The power model of an energy penalty ``- lambda E`` (None: no penalty).
    weights : tuple of float (K,) or None
        The per-UE weights ``a`` of a weighted surrogate that is not ranked
        (:data:`WEIGHTED_PF`).
    energy_weight : float [1/J]
        ``lambda``.
    """

    surrogate: str | Surrogate
    schedule: str
    energy_model: RotaryWing | None = None
    weights: tuple[float, ...] | None = field(default=None, compare=False, repr=False)
    energy_weight: float = field(default=0.0, compare=False)

    @property
    def spec(self) -> Surrogate:
        """The :class:`Surrogate` itself."""
        return _surrogate(self.surrogate)


def smooth_objective(objective: str | Objective | SmoothObjective) -> SmoothObjective:
    """The :class:`SmoothObjective` of an objective (a name or an
    :class:`~trajopt.problem.objectives.Objective`).

    The paper's schedulers by name (:data:`SURROGATES`), ``weighted_pf`` as
    :data:`WEIGHTED_PF` with its weights, a user's own additive objective with a ``smooth``
    form by that form of the soft rates (its continuation that of ``sum``), and an
    energy-penalised one as its base with the penalty. Whether an objective is the one its
    name says is the method's declaration to check (:meth:`trajopt.methods.Method.refusal`).

    Raises
    ------
    TrajoptError
        For an objective with no smooth form.
    """
    if isinstance(objective, SmoothObjective):
        return objective
    obj = objective_from(objective)
    core = obj.base if obj.base is not None else obj
    penalty: dict[str, Any] = {}
    if obj.energy_weight:
        penalty = {"energy_model": obj.energy_model, "energy_weight": obj.energy_weight}
    if core.smooth is not None and core.additive:
        return SmoothObjective(_user_surrogate(core.name, core.smooth), "sum", **penalty)
    if core.smooth is None and core.name in SURROGATES:
        return SmoothObjective(core.name, core.name, **penalty)
    if core.name == WEIGHTED_PF.name and core.params:
        weights = tuple(float(w) for w in core.params["weights"])
        return SmoothObjective(WEIGHTED_PF, "pf", weights=weights, **penalty)
    raise TrajoptError(
        f"objective {obj.name!r} has no smooth form for the NLP (an additive objective takes "
        "one as Objective(..., smooth=lambda rates, xp: ...))"
    )


@cached(32, "a user's smooth objectives in use: each builds its stage functions once")
def _user_surrogate(name: str, smooth: Callable[[Any, Any], Any]) -> Surrogate:
    """A user's ``smooth(soft rates (K,), xp) -> C~`` as a :class:`Surrogate` (cached, so
    that its stage functions are built once)."""

    def build(lk: Any, t: Any, tau: Any, sc: Scenario, theta: Any, a: Any) -> Any:
        return smooth(lk.soft_rates(), ca)

    return Surrogate(name, 0, build, "the objective's own smooth form of the soft rates")
