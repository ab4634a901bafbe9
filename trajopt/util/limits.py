"""Limits of a request, checked before anything large is allocated or anything long runs.

A request (a network, a mission of ``T`` seconds, a method and its options) is sized from
its counts alone: ``K`` UEs and ``M`` MBSs, the DP grid's ``G`` nodes over the flight square
for the grid spacing, its ``A`` moves (every integer offset within ``V_max dt / spacing``
grid steps: the DP and the MIP may use all of them), the ``N`` steps of ``dt = T / N``
(:meth:`~trajopt.model.scenario.Scenario.steps`), the
``max(N, ceil(T / 1 s))`` samples of the continuous evaluation, and for the smooth methods
their programme: the waypoint NLP's ``N K`` terms, the OCP's ``n = T / h`` intervals,
its ``2n + 1`` quadrature points and its RK4 substeps. :func:`estimate_request` turns those
counts into bytes (a deliberately generous estimate: the arrays every phase keeps plus the
temporaries of its largest step) and seconds (what the reference machine, 2 cores, takes
for that much work at a typical iteration count: an order of magnitude, not a bound), and
:func:`check_request` refuses a request whose estimate exceeds a limit with one line naming
both and the values of the request's own sizes that would fit (``h >= 0.5 s fits``).
:func:`check_repeated` does the same for work repeated over networks (``trajopt compare
--networks``, a sweep).

The memory limit is, in order: the ``limit_gb`` argument (``--max-memory-gb`` on the
command line), the environment variable ``TRAJOPT_MAX_MEMORY_GB``, or
:data:`DEFAULT_MAX_MEMORY_GB` (8 GiB), lowered to half of the machine's physical memory
when that is less. The time limit: ``limit_s`` (``--max-seconds``), ``TRAJOPT_MAX_SECONDS``,
or :data:`DEFAULT_MAX_SECONDS` (one hour); ``inf`` removes it.

Every size-like option is checked once, by :func:`check_options` (the ranges of
:data:`SIZE_OPTIONS`): a bool or a string is refused, a NumPy scalar is taken as the number
it is. Worker counts are bounded by the machine's cores (:func:`check_workers`), and
networks in their number of points: a layout refuses to draw more than
:data:`MAX_NETWORK_POINTS` MBSs or UEs.

This module imports only NumPy, so that every layer (the network layouts, the evaluation,
the solver backends' option checks, the command line, :func:`trajopt.solve`) can call it.
"""

from __future__ import annotations

import math
import numbers
import os
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from trajopt.errors import TrajoptError

__all__ = [
    "C_INT_MAX",
    "DEFAULT_MAX_MEMORY_GB",
    "DEFAULT_MAX_SECONDS",
    "ENV_MAX_MEMORY_GB",
    "ENV_MAX_SECONDS",
    "EVAL_CHUNK_ELEMENTS",
    "MAX_BETA",
    "MAX_NETWORK_POINTS",
    "MEMO_ELEMENTS",
    "RATE_MAP_THREADS",
    "SIZE_OPTIONS",
    "SWEEP_SHARE",
    "WINDOW_MIN_CUT",
    "WINDOW_MIN_TERMS",
    "Estimate",
    "MemoryLimitError",
    "Range",
    "TimeLimitError",
    "check_betas",
    "check_network_counts",
    "check_option_ranges",
    "check_options",
    "check_repeated",
    "check_request",
    "check_workers",
    "estimate_request",
    "grid_moves",
    "max_workers",
    "memory_limit_bytes",
    "time_limit_seconds",
]

#: Default memory limit of one request [GiB] (lowered to half the physical memory).
DEFAULT_MAX_MEMORY_GB = 8.0
#: Environment variable overriding the default memory limit [GiB].
ENV_MAX_MEMORY_GB = "TRAJOPT_MAX_MEMORY_GB"
#: Default time limit of one request [s], on its estimate (one hour).
DEFAULT_MAX_SECONDS = 3600.0
#: Environment variable overriding the default time limit [s] (``inf``: none).
ENV_MAX_SECONDS = "TRAJOPT_MAX_SECONDS"
#: The share of its runs' estimates (each run alone) a sweep takes: its runs share scenarios,
#: rate maps, backward recursions and stage functions (docs/studies.md: 5.8 core-s a network
#: measured, 32 estimated for its runs alone).
SWEEP_SHARE = 0.2
#: Most MBSs, or UEs, one network may hold (a Poisson layout: expected and drawn count).
MAX_NETWORK_POINTS = 1_000_000
#: Rate-matrix elements (positions x UEs) the evaluation computes at once: it fills its
#: rate matrices in chunks of this size, so that the channel's temporaries stay small.
EVAL_CHUNK_ELEMENTS = 1 << 18
#: Threads that fill a large rate map (:mod:`trajopt.problem.rate_map`; at most the
#: machine's cores), each a chunk of positions at a time.
RATE_MAP_THREADS = 2
#: Rates (positions x UEs) a :class:`trajopt.problem.evaluate.RateMemo` keeps, 32 MiB: one
#: network's DP rows over the T grid need about a tenth of it.
MEMO_ELEMENTS = 1 << 22
#: Sharpest smoothing ``beta`` [1/dB]: the soft maximum is then within ``ln(M + 1) / beta``
#: (2e-6 dB) of the hard one, below any solver tolerance; beyond about 1e154 its Hessian
#: (``beta^2``) overflows and the backend reports NaN.
MAX_BETA = 1e6
#: The solvers' C ``int``: the top of IPOPT's iteration counts and HiGHS's integer options.
C_INT_MAX = 2**31 - 1
#: (point, UE) pairs from which pf's NumPy stage carries a near-UE window
#: (:mod:`trajopt.formulations.near_window`): 200,000 (the paper's network has 3,000 over 30
#: steps; the city 10,000 UEs over 100 steps), so that every smaller programme evaluates the
#: full stage, bit for bit.
WINDOW_MIN_TERMS = 200_000
#: The window is taken only where it cuts the pairs at least this many times: its pick
#: evaluates every pair once (the far models), so that a solve of a few iterations at a
#: small cut would not gain.
WINDOW_MIN_CUT = 4.0

_GIB = float(1 << 30)
_MIB = float(1 << 20)
_F = 8  # bytes of a float64 or an intp
# Temporaries of one rate evaluation per (position, UE): offsets (2), distance, loss, gain,
# received power, the association mask, SIR, serving index, the bincount index, the divisor
# and the rate; the relay channel keeps a few more, covered by rounding up.
_RATE_TEMPS = 14
# Channel set-up per (UE, MBS): offsets (2), distance, loss, gain, power, and a copy.
_CHANNEL_TEMPS = 8
# Grid set-up per (node, move): the neighbour table and the three index arrays it is made of.
_GRID_TEMPS = 4
# Rough bytes per arc of the MIP (a binary variable in about three sparse rows, as CVXPY
# canonicalises it and HiGHS copies it: 770-1,500 B measured on the paper's network from
# 50 m to 25 m and from 60 to 300 steps), per (point, UE) term of the waypoint NLP and SCA
# (the stage functions' SX graph and work, IPOPT's arrays: 770 B measured at 10,000 UEs
# and 30 steps in CasADi's virtual machine, 200 B with pf's NumPy stage, 580 B for SCA;
# 430 MB in all for SCA on the city problem's 10^6 terms), of the OCP (its NumPy stage,
# (K, points) arrays: 210 B measured at 1,000 UEs, 18 MB at the paper's 100; on a near-UE
# window, per pair it keeps: 0.58 GB in all for the city's 1.6 million of 8 million), and
# per RK4 substep of the OCP's stage function (unrolled in SX with its derivatives: 1.1 MiB
# measured, doubled). A term is a (point, UE) pair whatever M: the soft cells are index
# lists, one pass over the UEs (benchmarks/bench_scaling.py).
_MIP_BYTES_PER_ARC = 1536
_NLP_BYTES_PER_TERM = 1024
_OCP_BYTES_PER_TERM = 768
_OCP_BYTES_PER_SUBSTEP = 2 * _MIB
# And SCA's part that grows as the steps to the power 1.5, whatever the UEs: CVXPY's
# canonicalisation of its parametrised rows, from 1.4 to 58 MiB from 30 to 300 steps of the
# paper's 100 UEs (benchmarks/bench_scaling.py), 12 KiB N^1.5.
_BYTES_PER_STEP_POW = 12 * 1024
_STEP_POW = 1.5

# Seconds per unit of work on the reference machine (2 cores; the ratios of estimate to
# measurement are printed by benchmarks/bench_estimates.py). One rate (position, UE; or
# UE, MBS once per network): the DP's rewards and the evaluation; one (node, move, step) of the
# Bellman recursion; one arc of the MIP; one term (point, UE) per solver iteration for the
# waypoint NLP (pf's NumPy stage: 1.0 ms an IPOPT iteration over the paper's 3,000 terms; the
# other objectives' SX functions in CasADi's virtual machine, 2.0 ms), the OCP (pf's NumPy
# stage; the others' and a fleet's in the virtual machine, 2.8 times its cost) and one SCA
# subproblem; one pair a near-UE window keeps, per iteration of the NLP or the OCP (3.7e-8 s
# measured at the city's OCP: 55 ms an iteration over 1.5 million pairs), and its pick one
# pass over every term; one RK4 substep of one interval per iteration; building one RK4
# substep of the OCP's stage function and one interval of its programme. Set on an idle
# 2-core machine where the paper's requests measured 0.6-4.5 times below these estimates
# and the city's (the DP, ipopt, sca, ocp) 0.7-3.8 times (benchmarks/bench_estimates.py,
# --city).
_S_RATE = 5e-8
_S_BELLMAN = 5e-10
_S_MIP_ARC = 2.5e-6
_S_NLP_TERM = 8e-7
_S_NLP_NUMPY_TERM = 4e-7
_S_OCP_TERM = 1.5e-7
_S_OCP_VM_TERM = 4e-7
_S_SCA_TERM = 7e-7
_S_WINDOW_TERM = 4e-8
_S_PICK_TERM = 1e-7
_S_RK4 = 1e-6
_S_BUILD_SUBSTEP = 0.05
_S_BUILD_INTERVAL = 1e-3
# For the window's share of the pairs: how far from its point [m] a window keeps UEs (the
# near radius, about 1.2 km at the city's points at every beta of the schedule, and the
# 200 m margin); the city's window kept 1 pair in 5.3, this reach 1 in 4.4.
_WINDOW_REACH_M = 1400.0
# Typical iterations: per continuation stage (IPOPT on the waypoints, on the OCP), and SCA
# subproblems in all (on the waypoints, on the OCP); the default rows of trajopt compare
# took 12-85 per stage, 30-45 per stage, 26 and 207 in all. Then the stages of a schedule
# not given (the default three and p5's frozen-rank stage).
_ITERATIONS = {"ipopt": 20, "ocp": 50, "sca": 30, "sca-ocp": 200}
_STAGES = 4
# RK4 substeps assumed when not given: the larger default (the unicycle's).
_SUBSTEPS = 4


class MemoryLimitError(TrajoptError):
    """A request would need more memory than the limit, or a network has too many points."""


class TimeLimitError(TrajoptError):
    """A request's time estimate exceeds the limit."""


# ---------------------------------------------------------------------------- numbers
def _num(x: float) -> str:
    """``x`` in full if it is a whole number below 1e16, else to six digits."""
    if math.isfinite(x) and x == int(x) and abs(x) < 1e16:
        return str(int(x))
    return f"{x:.6g}"


@dataclass(frozen=True)
class Range:
    """The allowed values of one number: ``[lo, hi]``, either end open, whole or real.

    ``note`` says where the range comes from (``HiGHS documents [0, 2147483647]``), for
    the message.
    """

    lo: float
    hi: float = math.inf
    whole: bool = False
    lo_open: bool = False
    hi_open: bool = False
    unit: str = ""
    note: str = ""

    def __str__(self) -> str:
        left, right = "(" if self.lo_open else "[", ")" if self.hi_open else "]"
        text = f"{left}{_num(self.lo)}, {_num(self.hi)}{right}"
        return f"{text} {self.unit}" if self.unit else text

    def describe(self) -> str:
        """``a whole number in [1, 2147483647]``, ``a number in (0, inf) s``."""
        kind = "a whole number" if self.whole else "a number"
        return f"{kind} in {self}" + (f" ({self.note})" if self.note else "")

    def contains(self, x: float) -> bool:
        above = x > self.lo if self.lo_open else x >= self.lo
        below = x < self.hi if self.hi_open else x <= self.hi
        return bool(above and below)  # False for NaN

    def check(self, name: str, value: Any) -> Any:
        """``value`` as a plain ``int`` or ``float``, or a one-line :class:`TrajoptError`
        naming ``name`` and the range. A bool or a string is refused; a NumPy scalar is
        taken as the number it is."""
        kind = numbers.Integral if self.whole else numbers.Real
        if isinstance(value, bool | np.bool_) or not isinstance(value, kind):
            raise TrajoptError(f"{name} must be {self.describe()}; got {value!r}")
        if self.whole:
            x: float = int(value)
        else:
            try:
                x = float(value)
            except OverflowError:  # an integer beyond any float
                x = math.inf
        if not self.contains(x):
            raise TrajoptError(f"{name} must be {self.describe()}; got {value!r}")
        return x


_POSITIVE = {"lo": 0.0, "lo_open": True, "hi_open": True}
#: The range of every size-like option of the methods (the DP grid's spacing, the OCP's
#: control step and RK4 substeps, iteration caps, the MIP's tangents and time limit),
#: checked by :func:`check_options`. The estimate then bounds them further.
SIZE_OPTIONS: dict[str, Range] = {
    "spacing": Range(**_POSITIVE, unit="m"),
    "h": Range(**_POSITIVE, unit="s"),
    "substeps": Range(1, C_INT_MAX, whole=True),
    "max_iter": Range(1, C_INT_MAX, whole=True),
    "n_tangents": Range(1, C_INT_MAX, whole=True),
    "time_limit": Range(0.0, math.inf, lo_open=True, unit="s", note="inf for none"),
}
_BETA = Range(0.0, MAX_BETA, lo_open=True, unit="1/dB")


def check_betas(betas: Any) -> tuple[float, ...]:
    """A continuation schedule as a tuple of floats, each in ``(0, MAX_BETA]`` [1/dB]."""
    if isinstance(betas, str | bytes | Mapping) or not isinstance(betas, Iterable):
        raise TrajoptError(
            f"betas must be a non-empty sequence of numbers in {_BETA}; got {betas!r}"
        )
    items = betas.ravel().tolist() if isinstance(betas, np.ndarray) else list(betas)
    out = tuple(_BETA.check(f"betas[{i}]", b) for i, b in enumerate(items))
    if not out:
        raise TrajoptError(f"betas must be a non-empty sequence of numbers in {_BETA}; got none")
    return out


def check_options(options: Mapping[str, Any] | None) -> dict[str, Any]:
    """The options, every size-like one (:data:`SIZE_OPTIONS`, ``betas``) checked against
    its range and made a plain Python number; the others as given (the method checks them).

    Raises
    ------
    TrajoptError
        Naming the option and its range (``spacing must be a number in (0, inf) m; got
        True``), or if ``options`` is not a mapping of option names.
    """
    if options is None:
        return {}
    if not isinstance(options, Mapping) or not all(isinstance(k, str) for k in options):
        raise TrajoptError(f"options must be a mapping of option names; got {options!r}")
    out = dict(options)
    for name, allowed in SIZE_OPTIONS.items():
        if out.get(name) is not None:
            out[name] = allowed.check(name, out[name])
    if out.get("betas") is not None:
        out["betas"] = check_betas(out["betas"])
    return out


def check_option_ranges(
    options: Mapping[str, Any], ranges: Mapping[str, Range], solver: str
) -> dict[str, Any]:
    """A backend's ``solver_options`` with every one in ``ranges`` (the ranges the backend
    documents) checked and made a plain number; a one-line :class:`TrajoptError` names the
    option, the solver and the range."""
    out = dict(options)
    for key, allowed in ranges.items():
        if key in out:
            out[key] = allowed.check(f"solver_options {key} of {solver}", out[key])
    return out


def max_workers() -> int:
    """The machine's cores (``os.cpu_count()``; 1 when unknown): the most workers or solver
    threads a request may ask for."""
    return os.cpu_count() or 1


def check_workers(value: Any, name: str = "workers", *, zero: bool = False) -> int:
    """A worker (or thread) count in ``[1, cores]`` (``[0, cores]`` with ``zero``: 0 for
    the backend's own choice), as an int; else a one-line :class:`TrajoptError` saying
    what is allowed."""
    cores = max_workers()
    note = f"at most the {cores} core(s) of this machine, os.cpu_count()"
    return Range(0 if zero else 1, cores, whole=True, note=note).check(name, value)


# ---------------------------------------------------------------------------- limits
def _physical_bytes() -> float | None:
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, ValueError, OSError):  # not POSIX, or the value is unknown
        return None


def _positive(value: Any, source: str, unit: str, infinite: bool = False) -> float:
    what = f"{source} must be a positive number of {unit}" + (" (or inf)" if infinite else "")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise TrajoptError(f"{what}; got {value!r}") from None
    if isinstance(value, bool) or not (x > 0 and (math.isfinite(x) or infinite)):
        raise TrajoptError(f"{what}; got {value!r}")
    return x


def memory_limit_bytes(limit_gb: float | None = None) -> float:
    """The memory limit of one request [bytes].

    Parameters
    ----------
    limit_gb : float [GiB], optional
        An explicit limit (``--max-memory-gb``). Default: ``TRAJOPT_MAX_MEMORY_GB`` if
        set, else :data:`DEFAULT_MAX_MEMORY_GB` or half the physical memory, the less.

    Raises
    ------
    TrajoptError
        If the limit given or the environment variable is not a positive number.
    """
    if limit_gb is not None:
        return _positive(limit_gb, "the memory limit (--max-memory-gb)", "GiB") * _GIB
    env = os.environ.get(ENV_MAX_MEMORY_GB)
    if env is not None and env.strip():
        return _positive(env.strip(), ENV_MAX_MEMORY_GB, "GiB") * _GIB
    default = DEFAULT_MAX_MEMORY_GB * _GIB
    phys = _physical_bytes()
    return min(default, phys / 2) if phys else default


def time_limit_seconds(limit_s: float | None = None) -> float:
    """The time limit of one request's estimate [s] (``inf``: none).

    ``limit_s`` (``--max-seconds``), else ``TRAJOPT_MAX_SECONDS`` if set, else
    :data:`DEFAULT_MAX_SECONDS`.

    Raises
    ------
    TrajoptError
        If the limit given or the environment variable is not a positive number or inf.
    """
    if limit_s is not None:
        return _positive(limit_s, "the time limit (--max-seconds)", "seconds", True)
    env = os.environ.get(ENV_MAX_SECONDS)
    if env is not None and env.strip():
        return _positive(env.strip(), ENV_MAX_SECONDS, "seconds", True)
    return DEFAULT_MAX_SECONDS


def _size(n_bytes: float) -> str:
    if n_bytes >= 1e6 * _GIB:  # an absurd request (T = 1e300 s): three digits, not three hundred
        return f"{n_bytes / _GIB:.3g} GiB"
    if n_bytes >= 0.1 * _GIB:
        return f"{n_bytes / _GIB:.1f} GiB"
    return f"{n_bytes / _MIB:.1f} MiB"


def _duration(s: float) -> str:
    if not math.isfinite(s):
        return "inf s"
    if s < 120:
        return f"{s:.2g} s" if s < 10 else f"{s:.0f} s"
    if s < 7200:
        return f"{s / 60:.0f} min"
    return f"{s / 3600:.3g} h"


def _count(x: float) -> str:
    return f"{x:.0f}" if x < 1e7 else f"{x:.3g}"


# ---------------------------------------------------------------------------- estimate
def grid_moves(reach: float, n: float) -> float:
    """Integer offsets ``(dx, dy)`` with ``dx^2 + dy^2 <= reach^2`` and ``|dx|, |dy| < n``.

    ``reach`` is ``V_max delta / spacing`` (grid steps a move may span), ``n`` the nodes
    per side. Counted exactly up to a reach of a million steps, approximated beyond (in
    floats: an absurd grid counts as ``inf``, never overflows).
    """
    if not (reach >= 0 and math.isfinite(reach)):
        return math.inf
    r = reach * (1 + 1e-12)  # the grid's own tolerance on a move's length
    span = min(float(math.floor(r)), max(0.0, float(n) - 1))
    if span > 1_000_000:
        side = 2.0 * float(n) - 1.0
        return min(math.pi * r * r, side * side)
    dx = np.arange(-span, span + 1, dtype=float)
    half = np.floor(np.sqrt(np.maximum(r * r - dx * dx, 0.0)))
    return float(np.sum(2 * np.minimum(half, span) + 1))


@dataclass(frozen=True)
class Estimate:
    """The memory and time a request needs, by part.

    Attributes
    ----------
    total_bytes : float
    parts : tuple of (str, float)
        ``(what, bytes)`` of each part.
    detail : str
        The counts behind the figures (``DP grid: 169 nodes x 31 steps, 9 moves; ...``).
    seconds : float [s]
        The time on the reference machine at a typical iteration count (an order of
        magnitude: iterations vary with the network).
    """

    total_bytes: float
    parts: tuple[tuple[str, float], ...]
    detail: str
    seconds: float = 0.0

    def __str__(self) -> str:
        return f"about {_size(self.total_bytes)} ({self.detail})"


def _spacing(scenario: Any, options: Mapping[str, Any]) -> float:
    s = options.get("spacing")
    return float(scenario.grid_spacing) if s is None else float(s)


def _scenario_counts(scenario: Any) -> tuple[float, float]:
    try:
        return float(scenario.n_ue), float(scenario.n_mbs)
    except AttributeError:
        raise TrajoptError(
            f"scenario must be a Scenario (trajopt.make_scenario, Scenario.from_json); got "
            f"{type(scenario).__name__}"
        ) from None


def _stages(opts: Mapping[str, Any]) -> float:
    betas = opts.get("betas")
    return float(len(betas) + 1) if betas is not None else float(_STAGES)


def _iterations(method: str, opts: Mapping[str, Any]) -> float:
    typical = float(_ITERATIONS[method])
    cap = opts.get("max_iter")
    return min(typical, float(cap)) if cap is not None else typical


def _numpy_pf(objective: Any) -> bool:
    """Whether ``objective`` (a name, an objective object, or None: not known) is pf, whose
    stage the waypoint NLP and the OCP evaluate in NumPy, windowed on large networks."""
    name = (
        objective
        if isinstance(objective, str) or objective is None
        else getattr(objective, "name", None)
    )
    return name == "pf"


def _window_share(scenario: Any, terms: float) -> float:
    """The share of ``terms`` (point, UE) pairs a near-UE window keeps, for estimates: the
    UEs within :data:`_WINDOW_REACH_M` of a point, spread evenly over the flight square (1
    where the window is not taken: below :data:`WINDOW_MIN_TERMS`, or cutting the pairs
    fewer than :data:`WINDOW_MIN_CUT` times)."""
    if terms < WINDOW_MIN_TERMS:
        return 1.0
    lo, hi = scenario.flight_square
    share = min(1.0, math.pi * _WINDOW_REACH_M**2 / float(hi - lo) ** 2)
    return share if share * WINDOW_MIN_CUT <= 1.0 else 1.0


def _ocp_part(
    method: str,
    opts: Mapping[str, Any],
    T: float,
    k: float,
    m: float,
    n_uav: int = 1,
    numpy_stage: bool = False,
    scenario: Any = None,
) -> tuple[float, float, str]:
    """Bytes, seconds and detail of the OCP (``method="ocp"``, or SCA's ``"ocp"``
    formulation): ``n = T / h`` intervals, ``2n + 1`` quadrature points, RK4 substeps; a
    fleet's joint OCP has every UAV's intervals, and its per-point Hessian grows as ``U^2``
    (as the fleet's NLP's); ``numpy_stage``: pf's stage in NumPy (else CasADi's virtual
    machine), which the ``ocp`` method evaluates on a near-UE window on ``scenario``'s large
    networks (:func:`_window_share` of the terms), each stage picking it over all of them."""
    h = opts.get("h")
    n = float(T) / (2.0 if h is None else float(h))
    shooting = method == "ocp" and opts.get("transcription", "multiple-shooting") == (
        "multiple-shooting"
    )
    substeps = float(opts.get("substeps") or _SUBSTEPS) if shooting else 0.0
    terms = (2 * n + 1) * k * n_uav**2
    windowed = method == "ocp" and numpy_stage
    share = _window_share(scenario, terms) if windowed else 1.0
    memory = _OCP_BYTES_PER_TERM * terms * share + _OCP_BYTES_PER_SUBSTEP * substeps * n_uav
    build = (_S_BUILD_SUBSTEP * substeps + _S_BUILD_INTERVAL * n) * n_uav
    if method == "ocp":
        per_term = _S_OCP_TERM if numpy_stage else _S_OCP_VM_TERM
        per_term = _S_WINDOW_TERM if share < 1.0 else per_term
        per_iter = per_term * terms * share + _S_RK4 * n * substeps * n_uav
        iters = _stages(opts) * _iterations("ocp", opts)
        if share < 1.0:
            build += _S_PICK_TERM * terms * (_stages(opts) + 1)
    else:
        per_iter, iters = _S_SCA_TERM * terms, _iterations("sca-ocp", opts)
    detail = (
        f"OCP: {_count(n)} intervals"
        + (f" x {_count(substeps)} RK4 substeps" if substeps else "")
        + (f" x {n_uav} UAVs" if n_uav > 1 else "")
        + f", {_count(terms)} point x UE terms"
        + (f" ({share:.0%} near)" if share < 1.0 else "")
        + f", ~{_count(iters)} iterations"
    )
    return memory, build + iters * per_iter, detail


def _joint_part(
    scenario: Any, opts: Mapping[str, Any], n_steps: float, side: float, k: float, m: float
) -> tuple[float, float, str]:
    """Bytes, seconds and detail of the joint DP of two UAVs: ``G^2`` states, ``A_0 A_1``
    joint moves (each UAV's own ``v_max``), the value function over ``N + 1`` layers, the
    padded layer and two buffers, the rewards of half the states (the UAVs swap alike)."""
    spacing = _spacing(scenario, opts)
    steps = [(scenario.v_max if u.v_max is None else u.v_max) * scenario.delta / spacing
             for u in scenario.uavs]  # fmt: skip
    moves = [grid_moves(r, side) for r in steps]
    states, joint = (side * side) ** 2, moves[0] * moves[1]
    reach = max(1.0, min(side - 1, math.floor(max(steps))))  # the padding of the layer
    memory = (
        _F * (n_steps + 2) * states  # value function and rewards
        + _F * 3 * (side + 2 * reach) ** 4  # the padded layer, best and buffer
        + _F * _RATE_TEMPS * 2 * EVAL_CHUNK_ELEMENTS  # one block of rewards, both UAVs
    )
    seconds = _S_BELLMAN * states * joint * n_steps + _S_RATE * states / 2 * k * (m + 2)
    return memory, seconds, f"joint DP: {_count(states)} states x {_count(joint)} joint moves"


def estimate_request(
    scenario: Any,
    T: float,
    method: str = "dp",
    options: Mapping[str, Any] | None = None,
    objective: Any = None,
) -> Estimate:
    """Estimate the memory and time of solving ``scenario`` over ``T`` with ``method`` and
    evaluating the answer.

    Parameters
    ----------
    scenario : Scenario
        The network and mission.
    T : float [s]
        Mission duration.
    method
        ``"dp"``, ``"ipopt"``, ``"mip"``, ``"ocp"``, ``"sca"`` (any other name: the DP and
        the evaluation only, which every method of the package runs: the smooth ones start
        from the DP).
    options
        The method's options (:func:`check_options`); ``spacing`` changes the grid, ``h``,
        ``substeps``, ``transcription``, ``formulation``, ``betas`` and ``max_iter`` the
        smooth programmes, ``time_limit`` caps the MIP's time.
    objective
        The objective's name or object (None: not known). The waypoint NLP and the OCP
        evaluate pf's stage in NumPy, and on large networks on a near-UE window
        (:data:`WINDOW_MIN_TERMS`): their estimates are lower for pf.

    Raises
    ------
    MissionError
        If ``T`` is not a valid duration for ``scenario`` (as :func:`trajopt.solve`).
    TrajoptError
        If an option is out of its range (:func:`check_options`).
    """
    opts = check_options(options)
    k, m = _scenario_counts(scenario)
    n_steps = float(scenario.steps(T))
    samples = max(n_steps, float(math.ceil(float(T) - 1e-9)))
    spacing = _spacing(scenario, opts)
    lo, hi = scenario.flight_square
    ratio = (hi - lo) / spacing
    side = math.floor(ratio + 1e-9) + 1.0 if math.isfinite(ratio) else math.inf
    nodes = side * side
    moves = grid_moves(scenario.v_max * (float(T) / n_steps) / spacing, side)  # a step: T / N
    alt = getattr(scenario, "altitude", None)
    if alt is not None:  # the grid x its levels; the moves x the level changes of a step
        n_levels = len(alt.levels)
        reach = min(math.floor(alt.vz_max * float(T) / n_steps / alt.spacing), n_levels - 1)
        nodes, moves = nodes * n_levels, moves * (2 * reach + 1)
    # A rate at one position costs O(K), the MBS part O(K M) once per network
    # (trajopt.problem.rate_map); the rewards are reduced a chunk of positions at a time.
    rates = (nodes + samples) * k + k * m
    chunk = max(1.0, float(EVAL_CHUNK_ELEMENTS // max(1, int(min(k, 2**62)))))
    parts: list[tuple[str, float]] = [
        ("network", _F * _CHANNEL_TEMPS * k * m),
        (
            "DP grid",
            _F * _GRID_TEMPS * nodes * moves  # neighbour table
            + _F * _RATE_TEMPS * min(RATE_MAP_THREADS * chunk, nodes) * k  # chunks in flight
            + _F * nodes  # the rewards
            + _F * (n_steps + 1) * (nodes + 1)  # value function
            + 2 * n_steps * nodes  # policy
            + _F * 2 * nodes * moves,  # one Bellman step
        ),
    ]
    seconds = _S_RATE * rates + _S_BELLMAN * nodes * moves * (n_steps + 1)
    parts.append(
        (
            "evaluation",
            # the discrete and continuous rate matrices, and one full-size temporary of
            # each (the objective's log, the outage mask) when they are reduced
            2 * _F * (n_steps + samples) * k
            + _F * _RATE_TEMPS * min(chunk, samples) * k  # one chunk's temporaries
            + _F * 6 * samples,  # sample times and positions
        )
    )
    detail = [
        f"DP grid: {_count(nodes)} nodes x {_count(n_steps + 1)} steps, {_count(moves)} moves",
        f"evaluation: {_count(samples)} samples x {_count(k)} UEs",
        f"network: {_count(k)} UEs x {_count(m)} MBSs",
    ]
    if method == "dp" and len(getattr(scenario, "uavs", ())) == 2:
        memory, secs, text = _joint_part(scenario, opts, n_steps, side, k, m)
        parts.append(("joint DP", memory))
        seconds += secs
        detail.append(text)
    if method == "mip":
        arcs = nodes * moves * n_steps
        # the arcs, and the rates at every node it keeps for the rows on the capacities
        parts.append(("MIP", _MIP_BYTES_PER_ARC * arcs + _F * nodes * k))
        cap = opts.get("time_limit")
        seconds += min(_S_MIP_ARC * arcs, math.inf if cap is None else float(cap))
        detail.append(f"MIP: {_count(arcs)} arcs")
    elif method == "ocp" or (method == "sca" and opts.get("formulation") == "ocp"):
        n_uav = max(1, len(getattr(scenario, "uavs", ()))) if method == "ocp" else 1
        numpy_stage = n_uav == 1 and alt is None and _numpy_pf(objective)
        memory, secs, text = _ocp_part(method, opts, T, k, m, n_uav, numpy_stage, scenario)
        parts.append(("OCP", memory))
        seconds += secs
        detail.append(text)
    elif method in ("ipopt", "sca"):
        # per (point, UE) term; a fleet's per-step Hessian grows as U^2 (80,000 SX
        # instructions at U = 2 and 354,000 at U = 5, against about 15,000 for one UAV)
        n_uav = max(1, len(getattr(scenario, "uavs", ())))
        terms = n_steps * k * n_uav**2
        numpy_pf = method == "ipopt" and n_uav == 1 and alt is None and _numpy_pf(objective)
        share = _window_share(scenario, terms) if numpy_pf else 1.0
        steps = _BYTES_PER_STEP_POW * (n_steps * n_uav) ** _STEP_POW if method == "sca" else 0.0
        parts.append(("NLP", _NLP_BYTES_PER_TERM * terms * share + steps))
        if method == "ipopt":
            iters = _stages(opts) * _iterations("ipopt", opts)
            if numpy_pf:
                per_term = _S_WINDOW_TERM if share < 1.0 else _S_NLP_NUMPY_TERM
                seconds += iters * per_term * terms * share
                seconds += _S_PICK_TERM * terms * (_stages(opts) + 1) if share < 1.0 else 0.0
            else:
                seconds += iters * _S_NLP_TERM * terms
        else:
            iters = _iterations("sca", opts)
            seconds += iters * _S_SCA_TERM * terms
        near = f" ({share:.0%} near)" if share < 1.0 else ""
        detail.append(f"NLP: {_count(terms)} step x UE terms{near}, ~{_count(iters)} iterations")
    total = float(sum(b for _, b in parts))
    return Estimate(total, tuple(parts), "; ".join(detail), float(seconds))


# ---------------------------------------------------------------------------- refusals
def _largest(fits: Callable[[int], bool], lo: int, hi: int) -> int | None:
    """The largest whole ``n`` in ``[lo, hi]`` that fits (fitting falls with ``n``)."""
    if hi < lo or not fits(lo):
        return None
    while lo < hi:
        mid = (lo + hi + 1) // 2
        lo, hi = (mid, hi) if fits(mid) else (lo, mid - 1)
    return lo


def _smallest(fits: Callable[[float], bool], lo: float, hi: float) -> float | None:
    """About the smallest ``x`` in ``(lo, hi]`` that fits (fitting grows with ``x``),
    rounded up to three significant digits."""
    if not fits(hi):
        return None
    lo = max(lo, hi * 1e-300)
    for _ in range(200):  # bisection in the logarithm
        mid = math.sqrt(lo * hi)
        if not lo < mid < hi or hi / lo < 1 + 1e-6:
            break
        lo, hi = (lo, mid) if fits(mid) else (mid, hi)
    unit = 10.0 ** (math.floor(math.log10(hi)) - 2)
    shown = float(f"{math.ceil(hi / unit) * unit:.3g}")
    return shown if shown >= hi and fits(shown) else hi


def _what_fits(
    scenario: Any,
    T: float,
    method: str,
    opts: dict[str, Any],
    limit_b: float,
    limit_s: float,
    objective: Any = None,
) -> list[str]:
    """The values of the request's sizes, each changed alone, that fit the limits."""

    def fits(name: str, value: Any, t: float = T) -> bool:
        try:
            est = estimate_request(
                scenario, t, method, {**opts, name: value} if name else opts, objective
            )
        except TrajoptError:
            return False
        return est.total_bytes <= limit_b and est.seconds <= limit_s

    out: list[str] = []
    lo, hi = scenario.flight_square
    name = "spacing" if opts.get("spacing") is not None else "grid_spacing"
    spacing = _smallest(lambda s: fits("spacing", s), _spacing(scenario, opts), float(hi - lo))
    if spacing is not None and spacing > _spacing(scenario, opts):
        out.append(f"{name} >= {_num(spacing)} m")
    smooth_ocp = method == "ocp" or (method == "sca" and opts.get("formulation") == "ocp")
    if smooth_ocp:
        h = float(opts.get("h") or 2.0)
        best = _smallest(lambda x: fits("h", x), h, float(T))
        if best is not None and best > h:
            out.append(f"h >= {_num(best)} s")
        if opts.get("substeps") is not None:
            n = _largest(lambda s: fits("substeps", s), 1, int(opts["substeps"]))
            if n is not None and n < opts["substeps"]:
                out.append(f"substeps <= {n}")
    n_now, delta = scenario.steps(T), float(scenario.delta)
    n_min = max(1, math.ceil(scenario.t_min / delta - 1e-9))
    n = _largest(lambda s: fits("", None, s * delta), n_min, n_now - 1)
    if n is not None:
        out.append(f"T <= {_num(n * delta)} s")
    return out


def check_request(
    scenario: Any,
    T: float,
    method: str = "dp",
    options: Mapping[str, Any] | None = None,
    *,
    objective: Any = None,
    limit_gb: float | None = None,
    limit_s: float | None = None,
) -> Estimate:
    """Refuse a request whose memory or time estimate exceeds its limit; return the estimate.

    The check :func:`trajopt.solve` (and the command line, before solving) makes before
    building anything: it costs microseconds and allocates nothing.

    Parameters
    ----------
    scenario, T, method, options, objective
        As :func:`estimate_request`.
    limit_gb : float [GiB], optional
        The memory limit (see :func:`memory_limit_bytes`).
    limit_s : float [s], optional
        The time limit (see :func:`time_limit_seconds`).

    Raises
    ------
    MemoryLimitError
        ``request needs about 37.2 GiB (DP grid: ...) > limit 8 GiB (set ...); fits: spacing
        >= 3.5 m, T <= 80 s``.
    TimeLimitError
        ``request needs about 2.3 h (OCP: ...) > limit 1 h (set ...); fits: h >= 0.5 s``.
    MissionError
        If ``T`` is not a valid duration for ``scenario``.
    TrajoptError
        If an option is out of its range (:func:`check_options`).
    """
    opts = check_options(options)
    est = estimate_request(scenario, T, method, opts, objective)
    limit_b, limit = memory_limit_bytes(limit_gb), time_limit_seconds(limit_s)
    memory_ok = est.total_bytes <= limit_b  # False for a NaN or infinite estimate too
    if memory_ok and est.seconds <= limit:
        return est
    fits = _what_fits(scenario, T, method, opts, limit_b, limit, objective)
    tail = "; fits: " + ", ".join(fits) if fits else "; no size of this request alone fits"
    if not memory_ok:
        raise MemoryLimitError(
            f"request needs {est} > limit {limit_b / _GIB:.3g} GiB "
            f"(set {ENV_MAX_MEMORY_GB} or --max-memory-gb){tail}"
        )
    raise TimeLimitError(
        f"request needs about {_duration(est.seconds)} ({est.detail}) > limit "
        f"{_duration(limit)} (set {ENV_MAX_SECONDS} or --max-seconds){tail}"
    )


def check_repeated(
    what: str,
    option: str,
    count: int,
    seconds_of: Callable[[int], float],
    *,
    peak_bytes: float = 0.0,
    limit_gb: float | None = None,
    limit_s: float | None = None,
) -> float:
    """Refuse work repeated ``count`` times (networks of a comparison or a sweep) whose time
    estimate ``seconds_of(count)`` (rising with the count) exceeds the limit, or whose
    ``peak_bytes`` (what runs at once) exceeds the memory limit; return the seconds.

    Raises
    ------
    TimeLimitError
        ``--networks 1000000: trajopt compare needs about 1.4e+04 h > limit 60 min (set
        ...); --networks <= 69 fits``.
    MemoryLimitError
        If ``peak_bytes`` is above the memory limit.
    """
    limit_b, limit = memory_limit_bytes(limit_gb), time_limit_seconds(limit_s)
    if not peak_bytes <= limit_b:
        raise MemoryLimitError(
            f"{what} needs about {_size(peak_bytes)} at once > limit {limit_b / _GIB:.3g} GiB "
            f"(set {ENV_MAX_MEMORY_GB} or --max-memory-gb)"
        )
    seconds = seconds_of(count)
    if seconds <= limit:
        return seconds
    best = _largest(lambda n: seconds_of(n) <= limit, 1, count - 1)
    tail = f"{option} <= {best} fits" if best else f"not even {option} 1 fits"
    raise TimeLimitError(
        f"{option} {count}: {what} needs about {_duration(seconds)} > limit {_duration(limit)} "
        f"(set {ENV_MAX_SECONDS} or --max-seconds); {tail}"
    )


def check_network_counts(**counts: float) -> None:
    """Refuse a network count (or expected count) above :data:`MAX_NETWORK_POINTS`.

    Parameters
    ----------
    **counts
        ``name=count`` pairs, named as the user gave them (``n_ue=...``, or for a
        Poisson layout ``lambda_ue=...`` already multiplied by the area).

    Raises
    ------
    MemoryLimitError
        Naming the first count above the cap.
    """
    for name, value in counts.items():
        try:
            v = float(value)
        except OverflowError:  # an integer beyond any float
            v = math.inf
        if not v <= MAX_NETWORK_POINTS:
            raise MemoryLimitError(
                f"{name} asks for {_count(v)} points, above the cap of "
                f"{MAX_NETWORK_POINTS:,} points per network "
                "(trajopt.util.limits.MAX_NETWORK_POINTS)"
            )
