"""A least-recently-used cache that threads share, whose misses are built outside its lock.

For objects that are costly to build and keyed by a structure (programmes per shape, stage
functions, a network's physics): a thread building one key does not make threads that want
other keys wait, and two threads that build the same key at once keep the first one stored.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Generic, TypeVar

__all__ = ["BuildCache"]

V = TypeVar("V")


class BuildCache(Generic[V]):
    """Up to ``maxsize`` values by key; the least recently used leaves first.

    Parameters
    ----------
    maxsize : int
        How many values are kept (at least 1).

    Attributes
    ----------
    hits, misses : int
        Lookups that found their key, and those that built it, since the last :meth:`clear`.
    """

    def __init__(self, maxsize: int) -> None:
        if maxsize < 1:
            raise ValueError(f"maxsize must be at least 1; got {maxsize!r}")
        self.maxsize = int(maxsize)
        self._items: OrderedDict[Hashable, V] = OrderedDict()
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def get(self, key: Hashable, build: Callable[[], V]) -> V:
        """The value of ``key``, built by ``build()`` on a miss (nothing is stored if it
        raises)."""
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                self.hits += 1
                return self._items[key]
            self.misses += 1
        built = build()  # outside the lock: threads building other keys do not wait
        with self._lock:
            value = self._items.setdefault(key, built)
            self._items.move_to_end(key)
            while len(self._items) > self.maxsize:
                self._items.popitem(last=False)
        return value

    def clear(self) -> None:
        """Forget every value (and the counts of hits and misses)."""
        with self._lock:
            self._items.clear()
            self.hits = self.misses = 0

    def __len__(self) -> int:
        return len(self._items)

    def __contains__(self, key: object) -> bool:
        return key in self._items
