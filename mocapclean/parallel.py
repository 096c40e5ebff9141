"""Threads for array work that releases the GIL (numpy's array loops, sparse assembly, SuperLU)."""

from __future__ import annotations

import os

__all__ = ["thread_map"]


def thread_map(function, items, *, threads: int | None = None) -> list:
    """``[function(item) for item in items]``, on up to ``threads`` threads (default: one per CPU), in order."""
    items = list(items)
    threads = min(len(items), threads if threads is not None else (os.cpu_count() or 1))
    if threads < 2:
        return [function(item) for item in items]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(threads) as pool:
        return list(pool.map(function, items))
