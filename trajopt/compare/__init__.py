"""The comparison of methods on one exact metric, its figures, the grid refinement, the
explanations of each formulation's pieces and the named rows (presets) it runs.

``from trajopt.compare import compare, aggregate, Comparison, limits_of, sir_map_db`` is the
public face; the names load on first use (:pep:`562`), so that ``import trajopt`` (which hands on
:mod:`trajopt.compare.explain`) does not load the comparison and its figures.
"""

from __future__ import annotations

import importlib
from typing import Any

#: Public name -> the module of this package that defines it.
_PUBLIC: dict[str, str] = {
    "CSV_COLUMNS": "comparison",
    "Comparison": "comparison",
    "aggregate": "comparison",
    "compare": "comparison",
    "compare_networks": "comparison",
    "limits_of": "comparison",
    "load_comparison": "comparison",
    "sir_map_db": "comparison",
    "COMPARE_METHODS": "presets",
}

__all__ = sorted(_PUBLIC)


def __getattr__(name: str) -> Any:
    if name not in _PUBLIC:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_PUBLIC[name]}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_PUBLIC})
