r"""Rates and per-step objectives at many UAV positions, a chunk of positions at a time.

The rate matrix of ``P`` positions and ``K`` UEs costs ``O(P K)``: the MBS -> UE powers,
their sums and each UE's strongest MBS do not depend on the UAV and are computed once per
network (:func:`trajopt.model.channel.channel_for`, cached); a position adds the UAV's
power at every UE, the SIR, the association and the cell sizes (a count over the ``M + 1``
transmitters, ``O(K + M)``). Each row depends on its own position only, so the rows of a
chunk are the bits of one call over all positions, while the channel's temporaries (about
fourteen arrays the size of a chunk's rates) stay within
:data:`~trajopt.util.limits.EVAL_CHUNK_ELEMENTS` elements, whatever ``P K``.

:func:`node_rewards` reduces each chunk to its per-step objective ``C (P_chunk,)`` at once,
so that a grid's rewards (the DP's, the MIP's) need ``O(P)`` memory beyond one chunk, not
the ``O(P K)`` rate matrix: 11,025 nodes of 10,000 UEs are 0.9 GB of rates, 12 GB of
temporaries in one call. A large map is filled by
:data:`~trajopt.util.limits.RATE_MAP_THREADS` threads, each chunk its own rows (NumPy's array
operations release the GIL), the same bits in any order.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from numpy.typing import NDArray

from trajopt.util.limits import EVAL_CHUNK_ELEMENTS, RATE_MAP_THREADS, max_workers

__all__ = ["THREADED_MIN_CHUNKS", "chunk_rows", "node_rewards", "rate_rows"]

#: Chunks from which a map is shared among threads (below, one thread: a pool costs more
#: than it saves on the paper's 169 nodes).
THREADED_MIN_CHUNKS = 16

Rows = Callable[[NDArray[np.float64]], NDArray[np.float64]]


def chunk_rows(per_row: int) -> int:
    """Positions per chunk: :data:`~trajopt.util.limits.EVAL_CHUNK_ELEMENTS` rate elements
    (at least one position), ``per_row`` the elements of one position's row (``K``, or
    ``U K`` for a fleet's positions)."""
    return max(1, EVAL_CHUNK_ELEMENTS // max(1, per_row))


def _fill(
    fn: Rows, positions: NDArray[np.float64], out: NDArray[np.float64], step: int
) -> NDArray[np.float64]:
    """``out[i : i + step] = fn(positions[i : i + step])`` for every chunk, in threads when
    there are many (:data:`THREADED_MIN_CHUNKS`)."""
    starts = range(0, positions.shape[0], step)

    def fill(chunks: range) -> None:
        for i in chunks:
            out[i : i + step] = fn(positions[i : i + step])

    threads = min(RATE_MAP_THREADS, max_workers())
    if threads > 1 and len(starts) >= THREADED_MIN_CHUNKS:
        # one task per thread, every threads-th chunk: a few objects, whatever the chunks
        with ThreadPoolExecutor(threads, thread_name_prefix="trajopt-rates") as pool:
            for _ in pool.map(fill, (starts[j::threads] for j in range(threads))):
                pass  # re-raises the first error of a chunk
    else:
        fill(starts)
    return out


def rate_rows(rates: Rows, positions: NDArray[np.float64], n_ue: int) -> NDArray[np.float64]:
    """``rates(positions)`` ``(P, K)``, filled a chunk of positions at a time.

    Parameters
    ----------
    rates
        A channel's ``rates``: positions ``(p, 2)`` (a fleet's ``(p, U, 2)``) to ``(p, K)``.
    positions : (P, 2) or (P, U, 2) [m]
    n_ue
        ``K``.
    """
    per_row = n_ue * (positions.shape[1] if positions.ndim == 3 else 1)
    step = chunk_rows(per_row)
    if positions.shape[0] <= step:
        return rates(positions)
    return _fill(rates, positions, np.empty((positions.shape[0], n_ue)), step)


def node_rewards(
    rates: Rows,
    objective: Rows,
    positions: NDArray[np.float64],
    n_ue: int,
) -> NDArray[np.float64]:
    """``objective(rates(positions))`` ``(P,)``, a chunk at a time: the per-step objective
    at every position without the ``(P, K)`` rate matrix.

    ``objective`` maps rates ``(p, K)`` to ``(p,)``, each value of its own row (a per-step
    objective, :class:`~trajopt.problem.objectives.Objective`), so the chunks give the
    bits of one call.
    """
    step = chunk_rows(n_ue)
    if positions.shape[0] <= step:
        return np.asarray(objective(rates(positions)), dtype=float)
    return _fill(lambda p: objective(rates(p)), positions, np.empty(positions.shape[0]), step)
