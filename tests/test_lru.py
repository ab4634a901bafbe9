"""The shared build cache: one build per key, least recently used out first, nothing kept
from a build that raised, one value per key when threads build it at once."""

from __future__ import annotations

import threading

import pytest

from trajopt.util.lru import BuildCache


def test_builds_once_per_key_and_evicts_the_least_recently_used() -> None:
    cache: BuildCache[str] = BuildCache(2)
    calls: list[str] = []

    def build(k: str):
        return lambda: calls.append(k) or k.upper()

    assert cache.get("a", build("a")) == "A"
    assert cache.get("b", build("b")) == "B"
    assert cache.get("a", build("a")) == "A"  # a hit, and now the most recent
    cache.get("c", build("c"))  # evicts b, the least recently used
    assert "a" in cache and "c" in cache and "b" not in cache and len(cache) == 2
    assert calls == ["a", "b", "c"]
    cache.clear()
    assert len(cache) == 0


def test_a_failed_build_stores_nothing() -> None:
    cache: BuildCache[int] = BuildCache(4)

    def fail() -> int:
        raise RuntimeError("no")

    with pytest.raises(RuntimeError):
        cache.get("k", fail)
    assert "k" not in cache
    assert cache.get("k", lambda: 3) == 3


def test_threads_building_one_key_share_the_first_value() -> None:
    cache: BuildCache[object] = BuildCache(4)
    barrier = threading.Barrier(4)
    got: list[object] = []

    def work() -> None:
        barrier.wait()
        got.append(cache.get("k", object))

    threads = [threading.Thread(target=work) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len({id(g) for g in got}) == 1


def test_maxsize_is_checked() -> None:
    with pytest.raises(ValueError, match="maxsize"):
        BuildCache(0)
