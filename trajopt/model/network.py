"""Random network layouts, seeded (docs/model.md, *Network*).

``fixed``: exactly ``n_mbs`` MBSs and ``n_ue`` UEs, i.i.d. uniform in the UE square.
``ppp``: counts drawn from Poisson(lambda * area), then positions uniform. The
draws go through ``numpy.random.default_rng(seed)`` in a fixed order (counts,
then MBS positions, then UE positions), so a seed gives the same network on
every machine.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import ScenarioError, lookup
from trajopt.model.scenario import SCENARIO_FIELDS, Scenario, _interval
from trajopt.util.limits import check_network_counts

__all__ = ["LAYOUTS", "fixed_layout", "make_scenario", "ppp_layout"]

Layout = Callable[..., tuple[NDArray[np.float64], NDArray[np.float64]]]


def _check_count(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ScenarioError(f"{name} must be a whole number >= 1; got {value!r}")
    check_network_counts(**{name: value})  # before drawing: a huge count is refused, not drawn
    return int(value)


def fixed_layout(
    rng: np.random.Generator,
    square: tuple[float, float],
    *,
    n_mbs: int = 4,
    n_ue: int = 100,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Exactly ``n_mbs`` MBSs and ``n_ue`` UEs uniform in ``square^2``.

    Each count is at most :data:`trajopt.util.limits.MAX_NETWORK_POINTS`.

    Returns
    -------
    mbs : (n_mbs, 2) [m]
    ue : (n_ue, 2) [m]
    """
    n_mbs = _check_count("n_mbs", n_mbs)
    n_ue = _check_count("n_ue", n_ue)
    lo, hi = square
    mbs = rng.uniform(lo, hi, size=(n_mbs, 2))
    ue = rng.uniform(lo, hi, size=(n_ue, 2))
    return mbs, ue


def ppp_layout(
    rng: np.random.Generator,
    square: tuple[float, float],
    *,
    lambda_mbs: float = 4.0,
    lambda_ue: float = 100.0,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Homogeneous Poisson point processes of intensities ``lambda_*`` per km^2.

    The counts are Poisson(lambda * area) conditioned on being at least one (a
    draw of zero is redrawn), since a network needs one MBS and one UE. An expected
    count ``lambda * area`` above :data:`trajopt.util.limits.MAX_NETWORK_POINTS` is refused
    before anything is drawn, and so is a drawn count above it, before any position is drawn.
    """
    lo, hi = square
    area_km2 = ((hi - lo) / 1000.0) ** 2
    for name, lam in (("lambda_mbs", lambda_mbs), ("lambda_ue", lambda_ue)):
        if (
            isinstance(lam, bool)
            or not isinstance(lam, int | float | np.integer | np.floating)
            or not (math.isfinite(lam) and lam > 0)
        ):
            raise ScenarioError(f"{name} must be a positive finite number per km^2; got {lam!r}")
        expected = {f"{name} ({lam:g} per km^2 x {area_km2:g} km^2)": lam * area_km2}
        check_network_counts(**expected)
    counts = []
    for name, lam in (("lambda_mbs", lambda_mbs), ("lambda_ue", lambda_ue)):
        n = 0
        while n < 1:
            n = int(rng.poisson(lam * area_km2))
        # an expected count at the cap draws above it half the time: the cap holds for the draw
        check_network_counts(**{f"{name} = {lam:g} per km^2: the draw of this seed": n})
        counts.append(n)
    mbs = rng.uniform(lo, hi, size=(counts[0], 2))
    ue = rng.uniform(lo, hi, size=(counts[1], 2))
    return mbs, ue


#: Registry of network layouts.
LAYOUTS: dict[str, Layout] = {"fixed": fixed_layout, "ppp": ppp_layout}


def make_scenario(seed: int = 0, layout: str = "fixed", **params: Any) -> Scenario:
    """A seeded random network with the paper's defaults for everything else.

    Parameters
    ----------
    seed
        Seed of ``numpy.random.default_rng``.
    layout
        ``"fixed"`` (``n_mbs``, ``n_ue``) or ``"ppp"`` (``lambda_mbs``, ``lambda_ue``).
    **params
        Layout parameters first; any other key overrides a :class:`Scenario` field.
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ScenarioError(f"seed must be a whole number >= 0; got {seed!r}")
    make = lookup(LAYOUTS, layout, "layout")
    layout_keys = [
        p.name for p in inspect.signature(make).parameters.values() if p.kind is p.KEYWORD_ONLY
    ]
    layout_params = {k: params.pop(k) for k in layout_keys if k in params}
    unknown = sorted(set(params) - (SCENARIO_FIELDS - {"mbs", "ue"}))
    if unknown:
        raise ScenarioError(
            f"unknown parameter(s) {', '.join(unknown)} for layout {layout!r}; valid: "
            f"{', '.join(layout_keys)} and the scenario fields {', '.join(sorted(SCENARIO_FIELDS))}"
        )
    square = _interval(
        "ue_square", params.get("ue_square", Scenario.__dataclass_fields__["ue_square"].default)
    )
    rng = np.random.default_rng(seed)
    mbs, ue = make(rng, square, **layout_params)
    return Scenario(mbs=mbs, ue=ue, **params)
