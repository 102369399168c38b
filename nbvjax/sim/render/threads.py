"""Bands of image rows and the thread pool that renders them concurrently.

Every per-pixel stage runs over bands of ``BAND_ROWS`` rows (its arrays stay in cache); NumPy and
Embree release the GIL, so a small pool renders the bands of a frame at once. Results never depend on
which thread renders a band or when.
"""

from __future__ import annotations

import itertools
import os
import threading
from concurrent.futures import ThreadPoolExecutor, wait

import numpy as np

from nbvjax._checks import require

__all__ = [
    "BAND_ROWS",
    "MAX_DEFAULT_THREADS",
    "band_count",
    "band_order",
    "check_threads",
    "default_threads",
    "run_bands",
]

BAND_ROWS = 160  # rows rendered together: every per-pixel stage runs band by band, so its arrays stay in cache
MAX_DEFAULT_THREADS = 4


def band_count(height: int) -> int:
    """Bands of ``BAND_ROWS`` rows covering ``height`` rows (the last one may be shorter)."""
    return -(-int(height) // BAND_ROWS)


def default_threads() -> int:
    """Threads ``render`` uses when not told: ``NBVJAX_RENDER_THREADS`` if set, else the CPUs this process
    may run on, at most ``MAX_DEFAULT_THREADS``."""
    env = os.environ.get("NBVJAX_RENDER_THREADS", "").strip()
    if env:
        require(env.isdigit() and int(env) >= 1, f"NBVJAX_RENDER_THREADS must be a positive integer, got {env!r}")
        return int(env)
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    return max(1, min(MAX_DEFAULT_THREADS, n))


def check_threads(threads) -> int:
    """``render``'s ``threads`` argument: a positive integer, or None for ``default_threads()``."""
    if threads is None:
        return default_threads()
    require(
        isinstance(threads, (int, np.integer)) and not isinstance(threads, bool) and threads >= 1,
        f"threads must be a positive integer or None, got {threads!r}",
    )
    return int(threads)


_POOLS: dict[int, ThreadPoolExecutor] = {}
_POOLS_LOCK = threading.Lock()


def _reset_pools():
    global _POOLS, _POOLS_LOCK
    _POOLS, _POOLS_LOCK = {}, threading.Lock()  # a forked child has none of the parent's threads


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_reset_pools)


def _pool(workers: int) -> ThreadPoolExecutor:
    with _POOLS_LOCK:
        pool = _POOLS.get(workers)
        if pool is None:
            pool = _POOLS[workers] = ThreadPoolExecutor(workers, thread_name_prefix="nbvjax-render")
        return pool


def band_order(windows, parts, height: int, width: int) -> list[int]:
    """Band indices, the most expensive first (estimated: the band's pixels plus the pixels of each part's
    camera windows ``windows`` in it, weighted by the part's ``cost_weight``), so that threads finish close
    together."""
    cost = []
    for b0 in range(0, height, BAND_ROWS):
        b1 = min(height, b0 + BAND_ROWS)
        c = (b1 - b0) * width
        for part in parts:
            for r0, r1, c0, c1 in windows[part.index]:
                c += part.cost_weight * max(0, min(r1, b1) - max(r0, b0)) * (c1 - c0)
        cost.append(c)
    return sorted(range(len(cost)), key=lambda i: -cost[i])


def run_bands(task, order, threads: int) -> None:
    """Call ``task(i)`` for each band index i in ``order``, spread over ``threads`` threads, the calling one
    among them (results must not depend on which thread runs a band or when).

    Bands are handed out one by one from a shared counter; the calling thread takes bands too, so the work
    finishes even when the pool's threads are busy elsewhere (no deadlock when renders nest or overlap).
    The first exception is re-raised once every thread has stopped."""
    n_bands = len(order)
    helpers = min(threads, n_bands) - 1
    if helpers <= 0:
        for i in order:
            task(i)
        return
    counter = itertools.count()
    failed = []

    def work():
        while not failed:
            k = next(counter)  # atomic under the GIL
            if k >= n_bands:
                return
            try:
                task(order[k])
            except BaseException as e:
                failed.append(e)
                return

    futures = [_pool(helpers).submit(work) for _ in range(helpers)]
    work()
    wait(futures)
    if failed:
        raise failed[0]
