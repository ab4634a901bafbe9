"""The two test tiers, and how many workers run them.

``pytest`` runs everything (CI does). ``pytest -m "not slow"`` is the fast tier a contributor
runs while working: it leaves out the tests marked ``slow`` and, of a parametrised family
marked ``one_fast``, every case but the first, so that each family still runs once. Both run on
one worker per usable core (``-n auto`` in ``pyproject.toml``); ``-n 0`` runs in one process.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import pytest
from tiers import mark_beyond_the_first


@pytest.hookimpl(tryfirst=True)  # before ``-m`` deselects by the marks
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    mark_beyond_the_first(items)


def _cgroup_cpu_quota() -> float | None:
    """Cores granted by a cgroup CPU quota (v2 ``cpu.max``, v1 ``cfs_quota_us``), or None."""
    v2 = Path("/sys/fs/cgroup/cpu.max")
    v1 = Path("/sys/fs/cgroup/cpu/cpu.cfs_quota_us"), Path("/sys/fs/cgroup/cpu/cpu.cfs_period_us")
    try:
        if v2.exists():
            quota, period = v2.read_text().split()[:2]
        elif v1[0].exists():
            quota, period = v1[0].read_text().strip(), v1[1].read_text().strip()
        else:
            return None
        if quota in ("max", "-1"):
            return None
        return int(quota) / int(period)
    except (OSError, ValueError):
        return None


def pytest_xdist_auto_num_workers(config: pytest.Config) -> int | None:
    """Workers for ``-n auto``: the cores this process may run on, capped by a CPU quota.

    A container limited by a quota still sees every core of its host, and one worker per host
    core would oversubscribe it; without a quota, xdist's own count stands (None).
    """
    quota = _cgroup_cpu_quota()
    if quota is None:
        return None
    return max(1, min(len(os.sched_getaffinity(0)), math.ceil(quota)))
