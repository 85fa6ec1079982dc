"""The bounded least-recently-used mapping of the in-memory caches (dynshape.cache.lru)."""

from __future__ import annotations

import threading

import pytest

from dynshape.cache.lru import LRUCache


def test_the_least_recently_used_entry_goes_first():
    cache: LRUCache[str, int] = LRUCache(2)
    cache.put("a", 1)
    cache.put("b", 2)
    assert cache.get("a") == 1  # "a" is now the most recently used
    cache.put("c", 3)
    assert "b" not in cache and cache.get("a") == 1 and cache.get("c") == 3
    assert len(cache) == 2
    assert cache.get("b") is None


def test_setdefault_keeps_the_first_value_and_get_or_build_builds_once():
    cache: LRUCache[str, list] = LRUCache(4)
    first = cache.setdefault("k", [1])
    assert cache.setdefault("k", [2]) is first
    builds = []
    value = cache.get_or_build("x", lambda: builds.append(1) or "built")
    assert value == "built" and cache.get_or_build("x", lambda: builds.append(1) or "again") == "built"
    assert builds == [1]
    cache.clear()
    assert len(cache) == 0 and cache.get("k") is None


def test_size_must_be_positive():
    with pytest.raises(ValueError, match="at least one entry"):
        LRUCache(0)


def test_threads_never_exceed_the_bound():
    cache: LRUCache[int, object] = LRUCache(8)
    errors = []

    def work(offset: int):
        try:
            for i in range(2000):
                key = (i + offset) % 32
                assert cache.get_or_build(key, object) is not None
                assert len(cache) <= 8
        except AssertionError as exc:  # reported below
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert not errors
    assert len(cache) == 8
