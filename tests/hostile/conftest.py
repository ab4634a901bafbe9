"""The hostile tier: what a hostile review of trajopt found must not come back.

Every test here is slow (``pytest -m "not slow"`` skips the tier; ``.ci/run`` runs it):
the probes of the review replayed as a table, a seeded fuzz loop over scenario files, a
killed and an interrupted sweep, and the DP's constraint verdicts checked against an
independent sampling of the flight. Probes run in a worker process under a hang cap
(:mod:`hostile_runner`); nothing here asserts a duration.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

# the suite's shared modules (tolerances, problems) live one folder up
_TESTS = str(Path(__file__).resolve().parents[1])
if _TESTS not in sys.path:
    sys.path.insert(0, _TESTS)

from hostile_runner import Worker  # noqa: E402


@pytest.fixture(scope="session")
def worker() -> Iterator[Worker]:
    """The probe process, shared by the tier's modules and ended after them."""
    w = Worker()
    yield w
    w.close()
