"""A thread-safe bounded mapping that drops its least recently used entry first.

The in-memory caches of built programs, search outcomes and loaded problems are keyed on content
(a fingerprint or digest, never a mutable object) and bounded; :class:`LRUCache` is the one
implementation they share.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Generic, TypeVar

__all__ = ["LRUCache"]

K = TypeVar("K", bound=Hashable)
V = TypeVar("V")


class LRUCache(Generic[K, V]):
    """At most ``size`` entries (values are never None); reading or writing an entry makes it the most
    recently used.

    Every method holds the cache's lock for its own duration only: :meth:`get_or_build` builds a
    missing value outside it, so that a slow build never blocks the readers of other keys (two
    threads missing the same key at once may both build it; the first stored value is kept).

    Parameters
    ----------
    size : int
        Maximum number of entries (>= 1).
    """

    def __init__(self, size: int):
        if int(size) < 1:
            raise ValueError(f"an LRU cache holds at least one entry, got size {size!r}")
        self.size = int(size)
        self._items: OrderedDict[K, V] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: K) -> V | None:
        """The value of ``key`` (now the most recently used), or None when there is none."""
        with self._lock:
            if key not in self._items:
                return None
            self._items.move_to_end(key)
            return self._items[key]

    def put(self, key: K, value: V) -> None:
        """Store ``value`` under ``key`` (replacing any), dropping the least recently used beyond ``size``."""
        with self._lock:
            self._items[key] = value
            self._items.move_to_end(key)
            self._evict()

    def setdefault(self, key: K, value: V) -> V:
        """The value of ``key`` when there is one, else ``value`` stored under it."""
        with self._lock:
            value = self._items.setdefault(key, value)
            self._items.move_to_end(key)
            self._evict()
            return value

    def get_or_build(self, key: K, build: Callable[[], V]) -> V:
        """The value of ``key``, built by ``build()`` (outside the lock) and stored when missing."""
        value = self.get(key)
        if value is None:
            value = self.setdefault(key, build())
        return value

    def clear(self) -> None:
        """Drop every entry."""
        with self._lock:
            self._items.clear()

    def __contains__(self, key: object) -> bool:
        with self._lock:
            return key in self._items

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)

    def _evict(self) -> None:
        while len(self._items) > self.size:
            self._items.popitem(last=False)
