"""Persistent XLA compilation cache shared by the command-line tools and the benchmark workers."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["enable_compilation_cache"]


def enable_compilation_cache() -> None:
    """Persist XLA compilations across runs and processes (``NBVJAX_JAX_CACHE``, default
    ~/.cache/nbvjax/jax; an empty string disables it)."""
    path = os.environ.get("NBVJAX_JAX_CACHE", str(Path.home() / ".cache" / "nbvjax" / "jax"))
    if not path:
        return
    import jax

    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
