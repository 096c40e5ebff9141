"""Threads for array work that releases the GIL (numpy's array loops, sparse assembly, SuperLU), and
worker processes' lifetime."""

from __future__ import annotations

import ctypes
import os
import signal
import sys

__all__ = ["die_with_parent", "thread_map"]

#: prctl option of Linux: the signal a process gets when its parent dies.
_PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid: int) -> None:
    """Make this worker process die with its parent ``parent_pid`` (call it in the worker's initializer).

    On Linux the kernel sends SIGKILL to the worker when the parent dies, even by SIGKILL, so a
    cancelled run leaves no orphan computing on. Cancelling is the parent's job: the worker
    ignores SIGINT (a Ctrl-C reaches the whole process group) and dies on SIGTERM.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    # The parent may have died before prctl: the worker was re-parented already.
    if os.getppid() != parent_pid:
        os._exit(1)


def thread_map(function, items, *, threads: int | None = None) -> list:
    """``[function(item) for item in items]``, on up to ``threads`` threads (default: one per CPU), in order."""
    items = list(items)
    threads = min(len(items), threads if threads is not None else (os.cpu_count() or 1))
    if threads < 2:
        return [function(item) for item in items]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(threads) as pool:
        return list(pool.map(function, items))
