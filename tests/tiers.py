"""The fast tier's rule, read by ``conftest.py``: of a parametrised family marked
``one_fast``, the first case alone stays in ``pytest -m "not slow"``."""

from __future__ import annotations

from collections.abc import Iterable

import pytest


def family(item: pytest.Item) -> str:
    """The node id of ``item`` without its parameters: one name per parametrised family."""
    return item.nodeid.split("[", 1)[0]


def mark_beyond_the_first(items: Iterable[pytest.Item]) -> None:
    """Mark ``slow`` every case of a ``one_fast`` family but the first collected."""
    seen: set[str] = set()
    for item in items:
        if item.get_closest_marker("one_fast") is None:
            continue
        name = family(item)
        if name in seen:
            item.add_marker(pytest.mark.slow)
        seen.add(name)
