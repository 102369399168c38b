"""Input validation at the public boundary: clear ValueErrors before anything is traced."""

from __future__ import annotations

import jax
import jax.core
import jaxlie
import numpy as np


def require(condition, message: str) -> None:
    """Raise ``ValueError(message)`` unless ``condition`` holds."""
    if not bool(condition):
        raise ValueError(message)


def is_traced(*values) -> bool:
    """True when any value is a JAX tracer (numeric checks are then skipped; shapes still apply)."""
    return any(isinstance(leaf, jax.core.Tracer) for v in values for leaf in jax.tree_util.tree_leaves(v))


def as_float_array(value, name: str, shape: tuple | None = None):
    """Check ``value`` is a real floating array (of ``shape`` where given; -1 means any size)."""
    if isinstance(value, jaxlie.SE3):
        raise ValueError(f"{name} must be an array, got a jaxlie.SE3")
    dtype = getattr(value, "dtype", None)
    if dtype is None:
        value = np.asarray(value)
        dtype = value.dtype
    if not np.issubdtype(dtype, np.floating):
        raise ValueError(f"{name} must have a floating dtype (metres as float32/float64), got {dtype}")
    if shape is not None:
        got = tuple(value.shape)
        ok = len(got) == len(shape) and all(s == -1 or s == g for s, g in zip(shape, got))
        require(ok, f"{name} must have shape {shape} (-1: any), got {got}")
    return value


def as_vector3(value, name: str) -> np.ndarray:
    """A finite real 3-vector (ints allowed) as float64, or a ValueError naming ``name``."""
    arr = np.asarray(value)
    require(
        np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating),
        f"{name} must be a real 3-vector, got dtype {arr.dtype}",
    )
    require(arr.shape == (3,), f"{name} must have shape (3,), got {arr.shape}")
    arr = arr.astype(np.float64)
    require(np.all(np.isfinite(arr)), f"{name} must be finite, got {arr}")
    return arr


def check_rigid(T, name: str, batch_ndim: int | None = None, tol: float = 1e-3) -> jaxlie.SE3:
    """Accept a (..., 4, 4) homogeneous rigid transform or a ``jaxlie.SE3``; return a ``jaxlie.SE3``.

    Raises ValueError naming ``name`` when the shape is wrong, values are not finite, the last row is
    not (0, 0, 0, 1), or the rotation block is not orthonormal with determinant +1 (within ``tol``).
    """
    if isinstance(T, jaxlie.SE3):
        matrix = T.as_matrix()
    else:
        matrix = as_float_array(T, name)
        require(
            matrix.ndim >= 2 and matrix.shape[-2:] == (4, 4),
            f"{name} must have shape (..., 4, 4), got {tuple(matrix.shape)}",
        )
    if batch_ndim is not None:
        expected = "(" + "N, " * batch_ndim + "4, 4)"
        require(matrix.ndim == batch_ndim + 2, f"{name} must have shape {expected}, got {tuple(matrix.shape)}")
    if not is_traced(matrix):
        m = np.asarray(matrix, dtype=np.float64)
        require(np.all(np.isfinite(m)), f"{name} must be finite, got non-finite entries")
        require(np.allclose(m[..., 3, :], [0, 0, 0, 1], atol=tol), f"{name} must have last row (0, 0, 0, 1)")
        R = m[..., :3, :3]
        eye = np.broadcast_to(np.eye(3), R.shape)
        require(
            np.allclose(np.swapaxes(R, -1, -2) @ R, eye, atol=tol),
            f"{name} is not rigid: its rotation block is not orthonormal",
        )
        require(
            np.all(np.linalg.det(R) > 0), f"{name} is not rigid: its rotation block has determinant -1 (a reflection)"
        )
    if isinstance(T, jaxlie.SE3):
        return T
    return jaxlie.SE3.from_matrix(matrix)


__all__ = ["as_float_array", "as_vector3", "check_rigid", "is_traced", "require"]
