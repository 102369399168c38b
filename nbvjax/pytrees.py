"""Pytree helpers for host code."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["stack_on_host"]


def stack_on_host(trees):
    """Pytrees of one structure stacked leaf by leaf along a new leading axis, in NumPy and handed back as
    JAX arrays. Host code whose count changes from call to call (frames of a move, grasps of a re-grasp)
    stacks this way: ``jnp.stack`` would compile anew for every count."""
    return jax.tree_util.tree_map(lambda *xs: jnp.asarray(np.stack([np.asarray(x) for x in xs])), *trees)
