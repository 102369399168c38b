"""Argument checks shared by the grasp planner's entry points (each raises ValueError naming the argument)."""

from __future__ import annotations

import numpy as np

from nbvjax._checks import check_rigid, require

__all__ = ["check_sdf", "rigid64", "values_in"]


def check_sdf(sdf, name: str = "sdf") -> None:
    """``sdf`` must be a callable mapping points (N, 3) to a float array (N,) (probed on two points)."""
    require(
        callable(sdf),
        f"{name} must be a callable mapping points (N, 3) to signed distances (N,), got {type(sdf).__name__}",
    )
    probe = np.zeros((2, 3))
    out = np.asarray(sdf(probe))
    require(
        out.shape == (2,) and np.issubdtype(out.dtype, np.floating),
        f"{name} must map points (N, 3) to a float array (N,), got shape {out.shape} dtype {out.dtype}",
    )


def rigid64(T, name: str) -> np.ndarray:
    """A checked rigid (4, 4) transform as a float64 copy."""
    check_rigid(T, name, batch_ndim=0)
    return np.asarray(T, np.float64).copy()


def values_in(values, name: str, upper: float, what: str) -> tuple[float, ...]:
    """``values`` (a number or a sequence) as a non-empty tuple of floats in [0, upper]; else ValueError
    "``name`` must be ``what``"."""
    out = tuple(float(v) for v in np.atleast_1d(np.asarray(values, np.float64)))
    require(len(out) >= 1 and all(np.isfinite(v) and 0 <= v <= upper for v in out), f"{name} must be {what}, got {out}")
    return out
