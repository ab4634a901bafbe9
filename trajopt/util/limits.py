"""Size limits of a request, checked before anything large is allocated.

A request (a network, a mission of ``T`` seconds, a method and its options) is sized
from its counts alone: ``K`` UEs and ``M`` MBSs, the DP grid's ``G`` nodes over the
flight square for the grid spacing, its ``A`` moves (every integer offset within
``V_max delta / spacing`` grid steps: the DP and the MIP may use all of them), the
``N = T / delta`` steps, and the ``max(N, ceil(T / 1 s))`` samples of the continuous
evaluation. :func:`estimate_request` turns those counts into bytes (a deliberately
generous estimate: the arrays every phase keeps plus the temporaries of its largest
step), and :func:`check_request` refuses a request whose estimate exceeds the limit
with a :class:`MemoryLimitError` naming both.

The limit is, in order: the ``limit_gb`` argument (``--max-memory-gb`` on the command
line), the environment variable ``TRAJOPT_MAX_MEMORY_GB``, or
:data:`DEFAULT_MAX_MEMORY_GB` (8 GiB), lowered to half of the machine's physical memory
when that is less.

Networks are also capped in their number of points: a layout refuses to draw more than
:data:`MAX_NETWORK_POINTS` MBSs or UEs (for a Poisson layout: an expected count above
it), before drawing anything.

This module imports only NumPy, so that every layer (the network layouts, the
evaluation, the command line, :func:`trajopt.solve`) can call it.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from trajopt.errors import TrajoptError

__all__ = [
    "DEFAULT_MAX_MEMORY_GB",
    "ENV_MAX_MEMORY_GB",
    "EVAL_CHUNK_ELEMENTS",
    "MAX_NETWORK_POINTS",
    "MEMO_ELEMENTS",
    "Estimate",
    "MemoryLimitError",
    "check_network_counts",
    "check_request",
    "estimate_request",
    "grid_moves",
    "memory_limit_bytes",
]

#: Default memory limit of one request [GiB] (lowered to half the physical memory).
DEFAULT_MAX_MEMORY_GB = 8.0
#: Environment variable overriding the default limit [GiB].
ENV_MAX_MEMORY_GB = "TRAJOPT_MAX_MEMORY_GB"
#: Most MBSs, or UEs, one network may hold (a Poisson layout: expected count).
MAX_NETWORK_POINTS = 1_000_000
#: Rate-matrix elements (positions x UEs) the evaluation computes at once: it fills its
#: rate matrices in chunks of this size, so that the channel's temporaries stay small.
EVAL_CHUNK_ELEMENTS = 1 << 18
#: Rates (positions x UEs) a :class:`trajopt.problem.evaluate.RateMemo` keeps, 32 MiB: one
#: network's DP rows over the T grid need about a tenth of it.
MEMO_ELEMENTS = 1 << 22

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
# canonicalises it and HiGHS copies it) and per (step, UE, transmitter) of the NLP's
# expression graph (CasADi nodes and IPOPT's work arrays).
_MIP_BYTES_PER_ARC = 512
_NLP_BYTES_PER_TERM = 1024


class MemoryLimitError(TrajoptError):
    """A request would need more memory than the limit, or a network has too many points."""


def _physical_bytes() -> float | None:
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, ValueError, OSError):  # not POSIX, or the value is unknown
        return None


def _positive_gb(value: Any, source: str) -> float:
    try:
        gb = float(value)
    except (TypeError, ValueError):
        raise TrajoptError(f"{source} must be a positive number of GiB; got {value!r}") from None
    if isinstance(value, bool) or not (math.isfinite(gb) and gb > 0):
        raise TrajoptError(f"{source} must be a positive number of GiB; got {value!r}")
    return gb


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
        return _positive_gb(limit_gb, "the memory limit (--max-memory-gb)") * _GIB
    env = os.environ.get(ENV_MAX_MEMORY_GB)
    if env is not None and env.strip():
        return _positive_gb(env.strip(), ENV_MAX_MEMORY_GB) * _GIB
    default = DEFAULT_MAX_MEMORY_GB * _GIB
    phys = _physical_bytes()
    return min(default, phys / 2) if phys else default


def _size(n_bytes: float) -> str:
    if n_bytes >= 0.1 * _GIB:
        return f"{n_bytes / _GIB:.1f} GiB"
    return f"{n_bytes / _MIB:.1f} MiB"


def _count(x: float) -> str:
    return f"{x:.0f}" if x < 1e7 else f"{x:.3g}"


def grid_moves(reach: float, n: float) -> float:
    """Integer offsets ``(dx, dy)`` with ``dx^2 + dy^2 <= reach^2`` and ``|dx|, |dy| < n``.

    ``reach`` is ``V_max delta / spacing`` (grid steps a move may span), ``n`` the nodes
    per side. Counted exactly up to a reach of a million steps, approximated beyond.
    """
    if not (reach >= 0 and math.isfinite(reach)):
        return math.inf
    r = reach * (1 + 1e-12)  # the grid's own tolerance on a move's length
    span = min(math.floor(r), max(0.0, n - 1))
    if span > 1_000_000:
        return min(math.pi * r * r, (2 * n - 1) ** 2)
    dx = np.arange(-span, span + 1, dtype=float)
    half = np.floor(np.sqrt(np.maximum(r * r - dx * dx, 0.0)))
    return float(np.sum(2 * np.minimum(half, span) + 1))


@dataclass(frozen=True)
class Estimate:
    """The memory a request needs, by part.

    Attributes
    ----------
    total_bytes : float
    parts : tuple of (str, float)
        ``(what, bytes)`` of each part.
    detail : str
        The counts behind the figure (``DP grid: 169 nodes x 31 steps, 9 moves; ...``).
    """

    total_bytes: float
    parts: tuple[tuple[str, float], ...]
    detail: str

    def __str__(self) -> str:
        return f"about {_size(self.total_bytes)} ({self.detail})"


def _spacing(scenario: Any, options: Mapping[str, Any]) -> float:
    s = options.get("spacing")
    if isinstance(s, int | float) and not isinstance(s, bool) and math.isfinite(s) and s > 0:
        return float(s)
    return float(scenario.grid_spacing)  # absent or malformed: the method refuses it itself


def estimate_request(
    scenario: Any, T: float, method: str = "dp", options: Mapping[str, Any] | None = None
) -> Estimate:
    """Estimate the memory of solving ``scenario`` over ``T`` with ``method`` and evaluating it.

    Parameters
    ----------
    scenario : Scenario
        The network and mission.
    T : float [s]
        Mission duration.
    method
        ``"dp"``, ``"ipopt"``, ``"mip"`` (any other name: the DP and the evaluation
        only, which every method of the package runs).
    options
        The method's options; ``spacing`` changes the grid.

    Raises
    ------
    MissionError
        If ``T`` is not a valid duration for ``scenario`` (as :func:`trajopt.solve`).
    """
    opts = dict(options or {})
    k, m = float(scenario.n_ue), float(scenario.n_mbs)
    n_steps = float(scenario.steps(T))
    samples = max(n_steps, float(math.ceil(float(T) - 1e-9)))
    spacing = _spacing(scenario, opts)
    lo, hi = scenario.flight_square
    ratio = (hi - lo) / spacing
    side = math.floor(ratio + 1e-9) + 1.0 if math.isfinite(ratio) else math.inf
    nodes = side * side
    moves = grid_moves(scenario.v_max * scenario.delta / spacing, side)
    parts: list[tuple[str, float]] = [
        ("network", _F * _CHANNEL_TEMPS * k * m),
        (
            "DP grid",
            _F * _GRID_TEMPS * nodes * moves  # neighbour table
            + _F * _RATE_TEMPS * nodes * k  # the rewards: rates at every node
            + _F * (n_steps + 1) * (nodes + 1)  # value function
            + 2 * n_steps * nodes  # policy
            + _F * 2 * nodes * moves,  # one Bellman step
        ),
    ]
    chunk = max(1.0, float(EVAL_CHUNK_ELEMENTS // max(1, int(min(k, 2**62)))))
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
    if method == "mip":
        arcs = nodes * moves * n_steps
        parts.append(("MIP", _MIP_BYTES_PER_ARC * arcs))
        detail.append(f"MIP: {_count(arcs)} arcs")
    elif method == "ipopt":
        terms = n_steps * k * (m + 1)
        parts.append(("NLP", _NLP_BYTES_PER_TERM * terms))
        detail.append(f"NLP: {_count(terms)} step x UE x transmitter terms")
    total = float(sum(b for _, b in parts))
    return Estimate(total, tuple(parts), "; ".join(detail))


def check_request(
    scenario: Any,
    T: float,
    method: str = "dp",
    options: Mapping[str, Any] | None = None,
    *,
    limit_gb: float | None = None,
) -> Estimate:
    """Refuse a request whose memory estimate exceeds the limit; return the estimate.

    The check :func:`trajopt.solve` (and the command line, before solving) makes before
    building anything: it costs microseconds and allocates nothing.

    Parameters
    ----------
    scenario, T, method, options
        As :func:`estimate_request`.
    limit_gb : float [GiB], optional
        The limit (see :func:`memory_limit_bytes`).

    Raises
    ------
    MemoryLimitError
        ``request needs about 37.2 GiB (DP grid: ...) > limit 8 GiB (set ...)``.
    MissionError
        If ``T`` is not a valid duration for ``scenario``.
    """
    est = estimate_request(scenario, T, method, options)
    limit = memory_limit_bytes(limit_gb)
    if not est.total_bytes <= limit:  # also refuses a NaN or infinite estimate
        raise MemoryLimitError(
            f"request needs {est} > limit {limit / _GIB:.3g} GiB "
            f"(set {ENV_MAX_MEMORY_GB} or --max-memory-gb)"
        )
    return est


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
