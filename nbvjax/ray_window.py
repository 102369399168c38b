"""The static ray window of the view gains: only rays that can reach the surface's bounding sphere are cast.

A window is (rows, cols) of strided rays (one ray per ``stride`` x ``stride`` pixel block), placed per
view around the projection of the sphere (:func:`window_offset`); its size is static (one compilation),
rounded up to multiples of 4 so few sizes compile. An exact optimisation: every other ray misses.
Frames: camera poses ``T_obj_cam`` in the object frame (OpenCV camera); metres, pixels.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import jaxlie
import numpy as np

from nbvjax._checks import check_rigid, require
from nbvjax.camera import Intrinsics
from nbvjax.march import SurfaceField

__all__ = ["sphere_window", "window_offset", "window_shape"]


def _sphere_extent(center_cam, radius, f, c):
    """Pixel interval along one image axis covering the projection of a sphere (camera frame)."""
    X, Z = center_cam
    s = jnp.sqrt(jnp.maximum(X * X + Z * Z - radius * radius, 0.0))
    den = jnp.maximum(Z * Z - radius * radius, 1e-12)
    lo = (X * Z - radius * s) / den
    hi = (X * Z + radius * s) / den
    return f * lo + c, f * hi + c


def window_shape(sf: SurfaceField, T_obj_cams, intrinsics: Intrinsics, stride: int) -> tuple[int, int]:
    """Static (rows, cols) of the ray window that covers the surface's bounding sphere in every view
    (host-side; rounded up to multiples of 4 so few shapes compile). The full grid when a view is inside
    or behind the sphere."""
    rows, cols = intrinsics.strided_shape(stride)
    T = check_rigid(T_obj_cams, "T_obj_cams")
    T = jaxlie.SE3(jnp.asarray(T.wxyz_xyz).reshape(-1, 7))
    if T.wxyz_xyz.shape[0] == 0 or not bool(sf.has_surface):
        return min(rows, 4), min(cols, 4)
    c = np.asarray(T.inverse() @ sf.center, np.float64)  # (V, 3) sphere centre in each camera frame
    r = float(sf.radius) + 1.5 * sf.voxel_size
    if np.any(c[:, 2] <= r * 1.0001):
        return rows, cols
    Z, r2 = c[:, 2], r * r

    def extent(X, f):
        s = np.sqrt(np.maximum(X * X + Z * Z - r2, 0.0))
        return f * 2 * r * s / (Z * Z - r2)

    return _window_from_extent(
        np.max(extent(c[:, 1], intrinsics.fy)), np.max(extent(c[:, 0], intrinsics.fx)), intrinsics, stride
    )


def _window_from_extent(rows_px: float, cols_px: float, intrinsics: Intrinsics, stride: int) -> tuple[int, int]:
    rows, cols = intrinsics.strided_shape(stride)
    up4 = lambda n: int(4 * math.ceil(n / 4))
    need_r = int(np.ceil(rows_px / stride)) + 2
    need_c = int(np.ceil(cols_px / stride)) + 2
    return min(rows, up4(need_r)), min(cols, up4(need_c))


def sphere_window(radius: float, distance: float, intrinsics: Intrinsics, stride: int) -> tuple[int, int]:
    """Static (rows, cols) of strided rays covering a sphere of ``radius`` (m) centred on the optical
    axis at ``distance`` (m): a window that stays fixed while a scan's surface grows inside that sphere."""
    require(
        np.isfinite(radius) and radius > 0 and np.isfinite(distance),
        f"need radius > 0 and a finite distance, got {radius}, {distance}",
    )
    rows, cols = intrinsics.strided_shape(stride)
    if distance <= radius * 1.0001:
        return rows, cols
    span = 2.0 * radius / math.sqrt(distance * distance - radius * radius)  # tan-extent of the sphere
    return _window_from_extent(intrinsics.fy * span, intrinsics.fx * span, intrinsics, stride)


def window_offset(sf: SurfaceField, T_obj_cam: jaxlie.SE3, intr: Intrinsics, stride: int, window):
    """(row, col) of a static window's first ray (strided grid, traceable): the window starts at the
    projection of the surface's bounding sphere, clipped into the grid."""
    rows, cols = intr.strided_shape(stride)
    wr, wc = window
    if (wr, wc) == (rows, cols):
        return jnp.int32(0), jnp.int32(0)
    c = T_obj_cam.inverse() @ sf.center
    r = sf.radius + 1.5 * sf.voxel_size
    off = (stride - 1) / 2.0
    u_lo, _ = _sphere_extent((c[0], c[2]), r, intr.fx, intr.cx)
    v_lo, _ = _sphere_extent((c[1], c[2]), r, intr.fy, intr.cy)
    c0 = jnp.floor((u_lo - off) / stride).astype(jnp.int32)
    r0 = jnp.floor((v_lo - off) / stride).astype(jnp.int32)
    return jnp.clip(r0, 0, rows - wr), jnp.clip(c0, 0, cols - wc)
