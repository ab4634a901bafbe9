"""Finite-difference checks of derivatives, shared by the NLP tests."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from tolerances import TOL

EPS = np.finfo(float).eps


def central(fun: Callable[[np.ndarray], np.ndarray], z: np.ndarray, h: float) -> np.ndarray:
    """Central differences of ``fun: R^d -> R^m`` at ``z`` -> ``(m, d)``."""
    cols = []
    for j in range(z.size):
        e = np.zeros_like(z)
        e[j] = h
        cols.append((np.atleast_1d(fun(z + e)) - np.atleast_1d(fun(z - e))) / (2 * h))
    return np.stack(cols, axis=1)


def assert_matches_fd(
    ad: np.ndarray, fun: Callable[[np.ndarray], np.ndarray], z: np.ndarray, h: float, scale: float
) -> None:
    """``ad`` equals central differences of ``fun`` at ``z`` up to their own error.

    Central differences carry a truncation error ``~h^2 f'''/6`` and a rounding error
    ``~eps |f| / h``. ``FD(2h) - FD(h)`` estimates 3x the truncation error of ``FD(h)``;
    the rounding term is bounded by ``TOL["fd_rounding_factor"] * eps * scale / h``.
    """
    fd1, fd2 = central(fun, z, h), central(fun, z, 2 * h)
    bound = np.abs(fd2 - fd1) + TOL["fd_rounding_factor"] * EPS * scale / h
    err = np.abs(np.atleast_2d(ad) - fd1)
    assert np.all(err <= bound), f"max excess {np.max(err - bound):.3g}"
