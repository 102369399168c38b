"""Where a scan's seconds go: :class:`Clock` adds elapsed time to a timings dict under ``TIMING_KEYS``."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager

from nbvjax.rundir import TIMING_KEYS

__all__ = ["TIMING_KEYS", "Clock", "zero_timings"]


def zero_timings() -> dict[str, float]:
    """A timings dict with every key of ``TIMING_KEYS`` at 0 s."""
    return {k: 0.0 for k in TIMING_KEYS}


class Clock:
    """``with Clock(timings)("planning"): ...`` adds the seconds the block took to ``timings["planning"]``."""

    def __init__(self, timings: dict[str, float] | None = None):
        self.timings = {} if timings is None else timings

    @contextmanager
    def __call__(self, key: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.timings[key] = self.timings.get(key, 0.0) + time.perf_counter() - start
