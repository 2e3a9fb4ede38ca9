"""The tree cache: built trees per (source, build settings), most recent last; a cache, never
data. Pure Python, no bpy: keys come from ``settings.cache_key`` and the source's identity.

Two kinds of entry share one least-recently-used order:

* a scatter's tree: at most ``capacity`` of them;
* an animated frame's tree (its key holds ``("animate", True)``, the animation setting, which
  is in every source's cache key): at most ``frame_capacity``, so scrubbing back and forth over
  a short range rebuilds nothing, and, together with everything else cached, never more bytes
  than the memory budget of the frame put last (the ``budget`` setting, ``memory.budget_bytes``,
  passed by ``pipeline.cached_build``) nor ``max_bytes``.

The newest entry always stays, whatever its size (the scatter about to use it holds it anyway).
"""
from __future__ import annotations

from collections import OrderedDict
from typing import Callable, Optional

from ..core.errors import PTreeError

FRAME_KEY = ("animate", True)


class CacheError(PTreeError):
    """A cache made with bounds that cannot hold anything."""


class TreeCache:
    """At most ``capacity`` scatter trees and ``frame_capacity`` animated frames' trees, and
    never more than ``max_bytes`` in all (for an animated frame: its memory budget, when that
    is lower); the newest always stays.

    An entry put with ``fresh=True`` was built by the click about to use it: the first
    ``take`` reports it as not cached (the figures show its build time), later ones as cached.
    """

    def __init__(self, capacity: int = 4, max_bytes: int = 4 << 30, frame_capacity: int = 64):
        for name, x in (("capacity", capacity), ("max_bytes", max_bytes),
                        ("frame_capacity", frame_capacity)):
            if not isinstance(x, int) or isinstance(x, bool) or x < 1:
                raise CacheError(f"TreeCache: {name} must be a whole number >= 1, got {x!r}")
        self.capacity = capacity
        self.max_bytes = max_bytes
        self.frame_capacity = frame_capacity
        self._items: OrderedDict = OrderedDict()
        self._fresh: set = set()
        self._limit = None            # bytes: the budget of the animated frame put last
        self.hits = 0
        self.misses = 0

    @staticmethod
    def key(source_key: tuple, settings=None) -> tuple:
        """``source_key`` (a source's identity; the scatter service's already ends with
        ``settings.cache_key``, every build setting) plus the fields of a build record, for
        callers that key by the record alone."""
        if settings is None:
            return tuple(source_key)
        from dataclasses import asdict
        return tuple(source_key) + tuple(sorted(asdict(settings).items()))

    @staticmethod
    def is_frame(key) -> bool:
        """Whether ``key`` is an animated frame's (its build settings say ``animate``)."""
        return FRAME_KEY in tuple(key)

    def get(self, key):
        built = self._items.get(key)
        if built is not None:
            self._items.move_to_end(key)
            self.hits += 1
        return built

    def take(self, key):
        """(built or None, whether it counts as a cache hit); clears the fresh mark."""
        built = self.get(key)
        cached = built is not None and key not in self._fresh
        self._fresh.discard(key)
        return built, cached

    def put(self, key, built, fresh: bool = False, budget: Optional[int] = None) -> None:
        """Keep ``built``; ``budget`` (bytes): the memory budget it was built under, which
        bounds the bytes cached when ``key`` is an animated frame's."""
        if budget is not None and (not isinstance(budget, int) or budget < 0):
            raise CacheError(f"TreeCache.put: budget must be bytes >= 0, got {budget!r}")
        self._items[key] = built
        self._items.move_to_end(key)
        if fresh:
            self._fresh.add(key)
        if self.is_frame(key):
            self._limit = budget
        self.trim()

    def get_or_build(self, key, make: Callable, budget: Optional[int] = None):
        """The entry of ``key``, or ``make()``'s, put under ``budget`` (``pipeline.cached_build``
        passes the build, so the cache needs no pipeline)."""
        built = self.get(key)
        if built is not None:
            return built
        self.misses += 1
        built = make()
        self.put(key, built, budget=budget)
        return built

    @property
    def byte_bound(self) -> int:
        """The bytes the cache holds at most (besides its newest entry)."""
        return self.max_bytes if self._limit is None else min(self.max_bytes, self._limit)

    @property
    def nbytes(self) -> int:
        return sum(b.nbytes for b in self._items.values())

    def trim(self):
        """Drop the least recently used entries over the bounds. ``put`` does; a tree grows
        after it was put (what sampling memoises on it: the gradient field, plane trees), so
        the scatter service calls this again once it has sampled."""
        items = self._items
        if len(items) <= 1:
            return
        newest = next(reversed(items))
        older = [k for k in items if k != newest]           # least recently used first
        frames = [k for k in older if self.is_frame(k)]
        others = [k for k in older if not self.is_frame(k)]
        newest_frame = self.is_frame(newest)
        drop = frames[:max(len(frames) + newest_frame - self.frame_capacity, 0)] + \
            others[:max(len(others) + (not newest_frame) - self.capacity, 0)]
        for k in drop:
            self._drop(k)
        total = sum(b.nbytes for b in items.values())
        for k in [k for k in older if k in items]:
            if total <= self.byte_bound:
                return
            total -= items[k].nbytes
            self._drop(k)

    def _drop(self, key) -> None:
        del self._items[key]
        self._fresh.discard(key)

    def clear(self):
        self._items.clear()
        self._fresh.clear()
        self._limit = None

    def __len__(self):
        return len(self._items)


CACHE = TreeCache()
