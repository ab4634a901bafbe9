"""The two test tiers.

``pytest`` runs everything (CI does). ``pytest -m "not slow"`` is the fast tier a contributor
runs while working: it leaves out the tests marked ``slow`` and, of a parametrised family
marked ``one_fast``, every case but the first, so that each family still runs once.
"""

from __future__ import annotations

import pytest
from tiers import mark_beyond_the_first


@pytest.hookimpl(tryfirst=True)  # before ``-m`` deselects by the marks
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    mark_beyond_the_first(items)
