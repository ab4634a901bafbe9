"""Antenna gains: isotropic, or two crossed half-wave dipoles (docs/model.md, *3D antenna
radiation*).

The UAV and every MBS may carry two half-wave dipoles along the global ``z`` and
``y`` axes, fed in quadrature (circular polarisation); UEs are isotropic. For the
unit direction ``u = (cos e cos p, cos e sin p, sin e)`` leaving an antenna,

.. math::
    \\cos\\theta_z = u_z = \\sin e, \\qquad \\cos\\theta_y = u_y = \\cos e \\sin p,

    F(\\theta) = \\frac{\\cos(\\tfrac{\\pi}{2}\\cos\\theta)}{\\sin\\theta}
    \\quad (0 \\text{ on the axis}), \\qquad
    G(u) = 1.64\\,\\frac{F(\\theta_z)^2 + F(\\theta_y)^2}{2},

i.e. 2.15 dBi at the peak (horizontal along ``x``) and -0.86 dBi straight down or
horizontally along ``y``. The transmitter-side gain is used on MBS -> UE and
UAV -> UE; on MBS -> UAV both ends count, ``G = G_tx(u) G_rx(-u)``.

Every function is elementwise over leading axes: directions are arrays of shape
``(..., 3)``, gains come back with shape ``(...)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import lookup

__all__ = [
    "ANTENNAS",
    "DIPOLE_PEAK_GAIN",
    "Antenna",
    "crossed_dipole_gain",
    "crossed_dipole_gain_smooth",
    "get_antenna",
    "half_wave_dipole_pattern",
    "link_gain_dbi",
]

#: Peak (broadside) linear gain of a half-wave dipole, 1.64 (2.15 dBi).
DIPOLE_PEAK_GAIN = 1.64

# Below this sin(theta) the direction is taken to lie on the dipole's axis (F = 0).
_AXIS_EPS = 1e-12


def half_wave_dipole_pattern(cos_theta: ArrayLike) -> NDArray[np.float64]:
    r"""Half-wave dipole field pattern :math:`F(\theta) = \cos(\tfrac\pi2\cos\theta)/\sin\theta`.

    Parameters
    ----------
    cos_theta : array_like
        Cosine of the angle from the dipole's axis, in ``[-1, 1]``.

    Returns
    -------
    ndarray
        ``F``, in ``[0, 1]``; 0 on the axis (the limit of the formula), 1 broadside.
    """
    c = np.clip(np.asarray(cos_theta, dtype=float), -1.0, 1.0)
    s = np.sqrt(1.0 - c * c)
    on_axis = s < _AXIS_EPS
    return np.where(on_axis, 0.0, np.cos(0.5 * np.pi * c) / np.where(on_axis, 1.0, s))


def crossed_dipole_gain(u: ArrayLike) -> NDArray[np.float64]:
    """Linear gain ``G = 1.64 (F(theta_z)^2 + F(theta_y)^2) / 2`` of the crossed dipoles.

    Parameters
    ----------
    u : (..., 3) array_like
        Directions leaving the antenna (need not be normalised; must be non-zero).

    Returns
    -------
    (...,) ndarray
        Linear power gain, in ``[0.82, 1.64]``.
    """
    v = np.asarray(u, dtype=float)
    norm = np.linalg.norm(v, axis=-1)
    f_z = half_wave_dipole_pattern(v[..., 2] / norm)
    f_y = half_wave_dipole_pattern(v[..., 1] / norm)
    return DIPOLE_PEAK_GAIN * 0.5 * (f_z * f_z + f_y * f_y)


#: Below this ``1 - |cos theta_z|``, ``F(theta_z)^2`` is evaluated by its series (0/0 on the axis).
_AXIS_EPS = 1e-8


def crossed_dipole_gain_smooth(dx: Any, dy: Any, dz: Any, xp: Any) -> Any:
    r"""The crossed-dipole gain :func:`crossed_dipole_gain`, smooth, for symbolic arguments.

    ``xp`` is the math namespace of the arguments (``casadi`` for SX/MX): it must have
    ``sqrt``, ``cos``, ``sin``, ``fabs`` and ``if_else(cond, a, b)``.

    For the direction ``u = (dx, dy, dz)`` (any length, ``dz != 0``),
    ``G = 1.64 (F_z^2 + F_y^2) / 2`` with ``F^2 = cos^2(pi c / 2) / (1 - c^2)``.
    ``F_y^2 = cos^2(pi u_y / 2|u|) |u|^2 / (dx^2 + dz^2)`` has no singularity for
    ``dz != 0``. For ``F_z``, with ``eps = 1 - |c_z| = h^2 / (|u| (|u| + |dz|))``
    computed without cancellation, ``cos(pi c_z / 2) = sin(pi eps / 2)`` and
    ``1 - c_z^2 = eps (2 - eps)``: ``F_z^2 = sin^2(pi eps / 2) / (eps (2 - eps))``, an
    analytic function of ``eps`` with a removable 0/0 on the axis (straight down). Below
    :data:`_AXIS_EPS` it is evaluated as its series ``(pi^2 / 4) eps (1 - x^2 / 3) /
    (2 - eps)``, ``x = pi eps / 2`` (truncation ``O(x^4) < 1e-31``), so that the value and
    its first two derivatives are right on the axis too.
    """
    h2 = dx * dx + dy * dy
    n2 = h2 + dz * dz
    n = xp.sqrt(n2)
    c_y = dy / n
    cy = xp.cos(0.5 * math.pi * c_y)
    f_y2 = cy * cy * n2 / (dx * dx + dz * dz)
    eps = h2 / (n * (n + xp.fabs(dz)))
    near = eps < _AXIS_EPS
    safe = xp.if_else(near, 1.0, eps)  # keeps the unused branch finite
    sz = xp.sin(0.5 * math.pi * safe)
    x2 = (0.5 * math.pi * eps) ** 2
    series = (0.25 * math.pi**2) * eps * (1.0 - x2 / 3.0) / (2.0 - eps)
    f_z2 = xp.if_else(near, series, sz * sz / (safe * (2.0 - safe)))
    return (0.5 * DIPOLE_PEAK_GAIN) * (f_z2 + f_y2)


@dataclass(frozen=True)
class Antenna:
    """An antenna model.

    Attributes
    ----------
    name : str
        Registry key (``Scenario.antenna``).
    gain : callable or None
        ``u (..., 3) -> (...)`` linear gain in the direction ``u``; None for an
        isotropic antenna (gain 1, 0 dBi, and no geometry computed).
    description : str
    smooth_gain : callable or None
        What the NLP needs: ``(dx, dy, dz, xp) -> G`` for symbolic offsets, smooth in the
        direction (None for an isotropic antenna).
    """

    name: str
    gain: Callable[[NDArray[np.float64]], NDArray[np.float64]] | None
    description: str
    smooth_gain: Callable[[Any, Any, Any, Any], Any] | None = None

    @property
    def isotropic(self) -> bool:
        """Whether the gain is 0 dBi in every direction."""
        return self.gain is None

    def gain_dbi(self, u: ArrayLike) -> NDArray[np.float64]:
        """Gain ``10 log10 G(u)`` [dBi] for directions ``u (..., 3)``; shape ``(...)``."""
        v = np.asarray(u, dtype=float)
        if self.gain is None:
            return np.zeros(v.shape[:-1])
        return 10.0 * np.log10(self.gain(v))


#: Registry of antenna models, keyed by ``Scenario.antenna``.
ANTENNAS: dict[str, Antenna] = {
    "omni": Antenna("omni", None, "isotropic, 0 dBi everywhere"),
    "dipole": Antenna(
        "dipole",
        crossed_dipole_gain,
        "two half-wave dipoles along z and y, circularly polarised (2.15 dBi peak)",
        crossed_dipole_gain_smooth,
    ),
}


def get_antenna(name: str) -> Antenna:
    """Look an antenna model up by name; an unknown name lists the valid ones."""
    return lookup(ANTENNAS, name, "antenna")


def link_gain_dbi(
    antenna: Antenna,
    diff_xy: NDArray[np.float64],
    dz: float | NDArray[np.float64],
    *,
    both_ends: bool = False,
) -> NDArray[np.float64] | float:
    """Antenna gain [dBi] of links leaving a transmitter along ``(diff_xy, dz)``.

    Parameters
    ----------
    antenna
        The model carried by the transmitter (and by the receiver when ``both_ends``).
    diff_xy : (..., 2) [m]
        Horizontal offsets receiver minus transmitter.
    dz : float or array [m]
        Height of the receiver minus that of the transmitter: one, or one per link
        (broadcast against ``diff_xy.shape[:-1]``).
    both_ends
        Add the receiver's gain ``G_rx(-u)`` (co-oriented, polarisation-matched
        antennas at both ends, as on MBS -> UAV).

    Returns
    -------
    (...,) ndarray, or the float 0.0 for an isotropic antenna
        ``10 log10 G_tx(u)`` (plus ``10 log10 G_rx(-u)`` with ``both_ends``).
    """
    if antenna.isotropic:
        return 0.0
    if np.ndim(dz):  # a height per link (altitude as a decision), broadcast as the offsets
        col = np.broadcast_to(np.asarray(dz, dtype=float), diff_xy.shape[:-1])[..., None]
    else:
        col = np.full((*diff_xy.shape[:-1], 1), float(dz))
    u = np.concatenate([diff_xy, col], axis=-1)
    g = antenna.gain_dbi(u)
    if both_ends:
        g = g + antenna.gain_dbi(-u)
    return g
