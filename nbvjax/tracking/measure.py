"""Measured points of a depth frame at a pixel stride: 3D points, normals and axial sigmas.

The pixel (row, col) = (stride // 2 + i stride, stride // 2 + j stride) of the depth image gives the
camera-frame point z (x, y, 1) with x = (col - cx) / fx, y = (row - cy) / fy. Its normal is the cross
product of the central differences of the points ``radius`` pixels left/right and up/down, oriented
towards the camera; a sample whose four neighbours are not all valid and within a depth jump of
``sensor.discontinuity_jump * radius * z`` has no normal and is not used (depth edges are the poorest
data, the paper's footnote 1). Frames: OpenCV camera frame; units: metres.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from nbvjax.sensor import DepthSensor

__all__ = ["Samples", "sample_depth"]


class Samples(eqx.Module):
    """N measured samples (structure of arrays): camera-frame ``points`` and unit ``normals`` (towards the
    camera) as (3, n) x/y/z rows, the axial standard deviation ``sigma`` (m) at their depth, and ``valid``
    (a depth and a normal exist)."""

    points: Float[Array, "3 n"]
    normals: Float[Array, "3 n"]
    sigma: Float[Array, " n"]
    valid: Bool[Array, " n"]


def _point(sensor: DepthSensor, depth, row, col):
    intr = sensor.intrinsics
    z = depth[row, col]
    x = (col.astype(jnp.float32) - intr.cx) * (1.0 / intr.fx)
    y = (row.astype(jnp.float32) - intr.cy) * (1.0 / intr.fy)
    return (x * z, y * z, z)


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def sample_depth(sensor: DepthSensor, depth: Float[Array, "h w"], stride: int, radius: int) -> Samples:
    """The measured samples of a float32 depth image at ``stride`` (jit-side, unchecked; 0, NaN, inf and
    out-of-range depths are invalid)."""
    h, w = depth.shape
    depth = jnp.where(sensor.valid_mask(depth), depth, 0.0)
    rows = jnp.arange(h // stride) * stride + stride // 2
    cols = jnp.arange(w // stride) * stride + stride // 2
    row, col = (a.reshape(-1) for a in jnp.meshgrid(rows, cols, indexing="ij"))
    p = _point(sensor, depth, row, col)
    z = p[2]
    jump = sensor.discontinuity_jump * radius * z
    ok = z > 0
    nb = {}
    for name, dr, dc in (("r", 0, radius), ("l", 0, -radius), ("d", radius, 0), ("u", -radius, 0)):
        inside = (row + dr >= 0) & (row + dr < h) & (col + dc >= 0) & (col + dc < w)
        q = _point(sensor, depth, jnp.clip(row + dr, 0, h - 1), jnp.clip(col + dc, 0, w - 1))
        ok = ok & inside & (q[2] > 0) & (jnp.abs(q[2] - z) <= jump)
        nb[name] = q
    n = _cross(tuple(a - b for a, b in zip(nb["r"], nb["l"])), tuple(a - b for a, b in zip(nb["d"], nb["u"])))
    norm = jnp.sqrt(n[0] ** 2 + n[1] ** 2 + n[2] ** 2)
    ok = ok & (norm > 0)
    towards = jnp.where(n[0] * p[0] + n[1] * p[1] + n[2] * p[2] > 0, -1.0, 1.0) / jnp.where(norm > 0, norm, 1.0)
    sigma = jnp.asarray(sensor.axial_sigma(jnp.where(ok, z, 1.0)))
    points = jnp.stack([jnp.where(ok, c, 0.0) for c in p])
    normals = jnp.stack([c * towards for c in n])
    return Samples(points=points, normals=normals, sigma=sigma, valid=ok)
