"""Every process-wide cache of the package in one registry, each with a bound, and one call
that empties them all (:func:`clear_caches`, ``trajopt.clear_caches``).

A cache registers itself where it is defined, in one of three ways:

* :func:`cached`, a decorator: a function's results by its arguments, least recently used
  out first (what ``functools.lru_cache(maxsize)`` does, on a
  :class:`~trajopt.util.lru.BuildCache`, with ``cache_info()`` and ``cache_clear()``);
* :func:`build_cache`, a :class:`~trajopt.util.lru.BuildCache` used by hand;
* :func:`register`, any other table that keeps its own bound and can be emptied.

Each entry of :data:`CACHES` names its cache (``module.name``), its bound and why that bound.
A module that was never imported has registered nothing, and has nothing cached: clearing
imports no module. Clearing changes no result, only the time of the next call that builds
again.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple, ParamSpec, Protocol, TypeVar

from trajopt.util.lru import BuildCache

__all__ = [
    "CACHES",
    "CacheEntry",
    "CacheInfo",
    "build_cache",
    "cache_sizes",
    "cached",
    "clear_caches",
    "register",
]

P = ParamSpec("P")
R = TypeVar("R")
R_co = TypeVar("R_co", covariant=True)


@dataclass(frozen=True)
class CacheEntry:
    """One registered cache.

    Attributes
    ----------
    name : str
        ``module.name`` of the cache (a function's qualified name for :func:`cached`).
    maxsize : int
        How many entries it keeps at most.
    why : str
        Why that bound, in a few words.
    store : object
        What holds the entries (a :class:`~trajopt.util.lru.BuildCache`, or the table).
    clear : callable
        Empties it.
    size : callable
        Its number of entries now.
    """

    name: str
    maxsize: int
    why: str
    store: Any
    clear: Callable[[], None]
    size: Callable[[], int]


#: The registered caches by name, in the order their modules were imported.
CACHES: dict[str, CacheEntry] = {}


def register(
    name: str,
    maxsize: int,
    why: str,
    store: Any,
    clear: Callable[[], None],
    size: Callable[[], int],
) -> CacheEntry:
    """Register a cache (see :class:`CacheEntry`); a name registered again (a module
    reloaded) is replaced.

    Raises
    ------
    ValueError
        For a bound below 1 or no reason given.
    """
    if isinstance(maxsize, bool) or not isinstance(maxsize, int) or maxsize < 1:
        raise ValueError(f"cache {name}: maxsize must be a whole number >= 1; got {maxsize!r}")
    if not why.strip():
        raise ValueError(f"cache {name}: say why its bound is {maxsize}")
    entry = CacheEntry(name, maxsize, why, store, clear, size)
    CACHES[name] = entry
    return entry


def build_cache(name: str, maxsize: int, why: str) -> BuildCache[Any]:
    """A registered :class:`~trajopt.util.lru.BuildCache` of ``maxsize`` values.

    ``name`` is ``module.variable`` (``f"{__name__}._SHAPES"``)."""
    cache: BuildCache[Any] = BuildCache(maxsize)
    register(name, maxsize, why, cache, cache.clear, cache.__len__)
    return cache


class CacheInfo(NamedTuple):
    """What ``functools.lru_cache``'s ``cache_info()`` reports, for a :func:`cached` function."""

    hits: int
    misses: int
    maxsize: int
    currsize: int


class Cached(Protocol[P, R_co]):
    """A :func:`cached` function: called as the function, with its cache beside it."""

    cache: BuildCache[Any]
    __wrapped__: Callable[P, R_co]

    def __call__(self, *args: P.args, **kwargs: P.kwargs) -> R_co: ...

    def cache_info(self) -> CacheInfo: ...

    def cache_clear(self) -> None: ...


#: Separates the positional arguments from the keyword ones in a key (as functools does).
_KWARGS = object()


def cached(maxsize: int, why: str) -> Callable[[Callable[P, R]], Cached[P, R]]:
    """Decorate a function whose results are kept by its (hashable) arguments, at most
    ``maxsize`` of them, registered as ``module.qualname``.

    Like ``functools.lru_cache(maxsize)``: ``f(1)`` and ``f(x=1)`` are two keys, an
    unhashable argument raises ``TypeError`` before the function runs, a call that raises
    stores nothing, ``f.cache_info()``, ``f.cache_clear()`` and ``f.__wrapped__`` (the
    function itself). Unlike it, threads that build one key at once all get the value
    stored first (:class:`~trajopt.util.lru.BuildCache`).
    """

    def decorate(fn: Callable[P, R]) -> Cached[P, R]:
        store: BuildCache[R] = BuildCache(maxsize)

        @functools.wraps(fn)
        def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
            key = (*args, _KWARGS, *kwargs.items()) if kwargs else args
            return store.get(key, lambda: fn(*args, **kwargs))

        def info() -> CacheInfo:
            return CacheInfo(store.hits, store.misses, store.maxsize, len(store))

        out: Any = wrapper
        out.cache, out.cache_info, out.cache_clear = store, info, store.clear
        register(f"{fn.__module__}.{fn.__qualname__}", maxsize, why, store, store.clear,
                 store.__len__)  # fmt: skip
        return out

    return decorate


def clear_caches() -> None:
    """Empty every registered cache of this process (:data:`~trajopt.util.caches.CACHES`).

    What was cached is built again when next asked for, giving the same numbers; nothing
    is imported (a module never imported has nothing cached). The caches on disk (the
    sweep's results, compiled libraries) are not touched.
    """
    for entry in list(CACHES.values()):
        entry.clear()


def cache_sizes() -> dict[str, int]:
    """The number of entries of every registered cache, by name."""
    return {name: entry.size() for name, entry in list(CACHES.items())}
