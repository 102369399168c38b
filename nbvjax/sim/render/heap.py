"""glibc heap tuning: keep the memory of the per-band temporaries between frames."""

from __future__ import annotations

import os

__all__ = ["HEAP_TOP_PAD", "keep_heap"]

HEAP_TOP_PAD = 64 << 20  # bytes glibc keeps at the top of each malloc heap once ``render`` has run (see ``keep_heap``)
_MMAP_THRESHOLD = 32 << 20  # glibc's own ceiling for its dynamic mmap threshold
_heap_kept = False


def keep_heap() -> None:
    """Once per process, on glibc: ask malloc to keep ``HEAP_TOP_PAD`` bytes when it trims its heaps
    (mallopt M_TOP_PAD) and to serve blocks under 32 MiB from them (M_MMAP_THRESHOLD; setting the pad
    freezes glibc's dynamic threshold, so it is set to the ceiling that dynamic rule climbs to).

    A frame allocates and frees ~25 MB of band-sized temporaries (~0.2 MB each); with glibc's defaults
    they go back to the OS between uses and are faulted in again (~6000 page faults, ~15 % of the CPU
    time of a frame). The pad bounds the memory kept. ``NBVJAX_RENDER_HEAP_PAD`` (bytes) overrides the
    pad, 0 leaves malloc alone, as do glibc's own ``MALLOC_TOP_PAD_`` / ``MALLOC_MMAP_THRESHOLD_``."""
    global _heap_kept
    if _heap_kept:
        return
    _heap_kept = True
    env = os.environ.get("NBVJAX_RENDER_HEAP_PAD", "").strip()
    pad = int(env) if env.isdigit() else HEAP_TOP_PAD
    if pad <= 0 or "MALLOC_TOP_PAD_" in os.environ or "MALLOC_MMAP_THRESHOLD_" in os.environ:
        return
    try:
        import ctypes

        libc = ctypes.CDLL(None)
        if not hasattr(libc, "gnu_get_libc_version") or not hasattr(libc, "mallopt"):
            return  # not glibc
        M_TOP_PAD, M_MMAP_THRESHOLD = -2, -3
        libc.mallopt(ctypes.c_int(M_MMAP_THRESHOLD), ctypes.c_int(_MMAP_THRESHOLD))
        libc.mallopt(ctypes.c_int(M_TOP_PAD), ctypes.c_int(min(pad, 2**31 - 1)))
    except (OSError, AttributeError, ValueError):
        return
