"""The tree cache: built trees per (source, build settings), most recent last; a cache, never
data. Pure Python, no bpy: keys come from ``settings.cache_key`` and the source's identity."""
from __future__ import annotations

from collections import OrderedDict
from typing import Callable, Optional


class TreeCache:
    """At most ``capacity`` trees, and never more than ``max_bytes`` (the newest always stays).

    An entry put with ``fresh=True`` was built by the click about to use it: the first
    ``take`` reports it as not cached (the figures show its build time), later ones as cached.
    """

    def __init__(self, capacity: int = 4, max_bytes: int = 4 << 30):
        self.capacity = capacity
        self.max_bytes = max_bytes
        self._items: OrderedDict = OrderedDict()
        self._fresh: set = set()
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

    def put(self, key, built, fresh: bool = False) -> None:
        self._items[key] = built
        self._items.move_to_end(key)
        if fresh:
            self._fresh.add(key)
        self._trim()

    def get_or_build(self, key, read: Callable, settings, progress: Optional[Callable] = None,
                     budget: Optional[int] = None):
        built = self.get(key)
        if built is not None:
            return built
        from .pipeline import build
        self.misses += 1
        built = build(read(), settings, progress, budget)
        self.put(key, built)
        return built

    def _trim(self):
        while len(self._items) > self.capacity or (
                len(self._items) > 1 and sum(b.nbytes for b in self._items.values())
                > self.max_bytes):
            old, _ = self._items.popitem(last=False)
            self._fresh.discard(old)

    def clear(self):
        self._items.clear()
        self._fresh.clear()

    def __len__(self):
        return len(self._items)


CACHE = TreeCache()
