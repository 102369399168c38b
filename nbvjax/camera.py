"""Pinhole camera: intrinsics, pixel rays, projection and look-at view poses.

Camera frame: OpenCV (x right, y down, z forward), metres. Pixel (u, v) = (column, row) with integer
coordinates at pixel centres, so ``cx = 319.5`` is the centre of a 640-pixel-wide image.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import jaxlie
import numpy as np
from jax.typing import ArrayLike
from jaxtyping import Array, Float

from nbvjax._checks import require


class Intrinsics(eqx.Module):
    """Pinhole intrinsics in pixels; ``width`` and ``height`` are static (they fix array shapes)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int = eqx.field(static=True)
    height: int = eqx.field(static=True)

    def __check_init__(self):
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            if isinstance(value, (int, float, np.floating, np.integer)):
                require(np.isfinite(value), f"Intrinsics.{name} must be finite, got {value}")
        for name in ("fx", "fy"):
            value = getattr(self, name)
            if isinstance(value, (int, float, np.floating, np.integer)):
                require(value > 0, f"Intrinsics.{name} must be positive, got {value}")
        for name in ("width", "height"):
            value = getattr(self, name)
            require(
                isinstance(value, (int, np.integer)) and value > 0,
                f"Intrinsics.{name} must be a positive integer, got {value!r}",
            )

    @classmethod
    def primesense(cls) -> Intrinsics:
        """PrimeSense reference design / Kinect v1 depth camera, 640×480 (shared/facts.md)."""
        return cls(525.0, 525.0, 319.5, 239.5, 640, 480)

    @classmethod
    def from_matrix(cls, K: Float[ArrayLike, "3 3"], width: int, height: int) -> Intrinsics:
        """From a 3×3 camera matrix K."""
        K = np.asarray(K, dtype=np.float64)
        require(K.shape == (3, 3), f"K must have shape (3, 3), got {K.shape}")
        return cls(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), int(width), int(height))

    def matrix(self) -> Float[Array, "3 3"]:
        return jnp.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], jnp.float32)

    def strided_shape(self, stride: int) -> tuple[int, int]:
        """(rows, cols) of the ray grid when one ray stands for a ``stride``×``stride`` pixel block."""
        require(
            isinstance(stride, (int, np.integer)) and stride >= 1, f"stride must be an integer >= 1, got {stride!r}"
        )
        return self.height // stride, self.width // stride


def pixel_centers(intrinsics: Intrinsics, stride: int = 1) -> Float[Array, "rows cols 2"]:
    """Pixel coordinates (u, v) of the centre of every ``stride``×``stride`` block."""
    rows, cols = intrinsics.strided_shape(stride)
    offset = (stride - 1) / 2.0
    u = jnp.arange(cols, dtype=jnp.float32) * stride + offset
    v = jnp.arange(rows, dtype=jnp.float32) * stride + offset
    uu, vv = jnp.meshgrid(u, v, indexing="xy")
    return jnp.stack([uu, vv], axis=-1)


def pixel_rays(intrinsics: Intrinsics, stride: int = 1, normalize: bool = False) -> Float[Array, "rows cols 3"]:
    """Ray directions in the camera frame through each (strided) pixel centre.

    With ``normalize=False`` rays have z = 1, so ``depth * ray`` is the 3D point of a z-depth.
    """
    uv = pixel_centers(intrinsics, stride)
    x = (uv[..., 0] - intrinsics.cx) / intrinsics.fx
    y = (uv[..., 1] - intrinsics.cy) / intrinsics.fy
    rays = jnp.stack([x, y, jnp.ones_like(x)], axis=-1)
    if normalize:
        rays = rays / jnp.linalg.norm(rays, axis=-1, keepdims=True)
    return rays


def project(
    intrinsics: Intrinsics, points_cam: Float[Array, "*batch 3"]
) -> tuple[Float[Array, "*batch 2"], Float[Array, " *batch"]]:
    """Project camera-frame points to pixel coordinates (u, v); also returns their z-depth (m).

    Points with z <= 0 get non-finite-free but meaningless pixel coordinates: mask them with ``z > 0``.
    """
    z = points_cam[..., 2]
    safe_z = jnp.where(z > 1e-9, z, 1.0)
    u = intrinsics.fx * points_cam[..., 0] / safe_z + intrinsics.cx
    v = intrinsics.fy * points_cam[..., 1] / safe_z + intrinsics.cy
    return jnp.stack([u, v], axis=-1), z


def look_at(
    direction: Float[ArrayLike, "*batch 3"],
    roll: Float[ArrayLike, " *batch"],
    distance: Float[ArrayLike, " *batch"],
    target: Float[ArrayLike, "*batch 3"] | None = None,
    up: Float[ArrayLike, 3] | None = None,
) -> jaxlie.SE3:
    """Camera pose ``T_frame_cam`` looking along ``direction`` at ``target`` from ``distance`` metres.

    ``direction`` (need not be unit) is the optical axis (camera +z) in the target's frame; the camera
    sits at ``target - distance * direction``. At zero roll the camera's y axis (image down) points as
    close to ``-up`` (default +z of the frame) as possible; ``roll`` (rad) then turns the camera about
    its optical axis. When the direction is (anti)parallel to ``up`` the frame's +x serves instead.
    Works for any batch shape; returns a batched ``jaxlie.SE3``.
    """
    direction = jnp.asarray(direction, jnp.float32)
    z_axis = direction / jnp.maximum(jnp.linalg.norm(direction, axis=-1, keepdims=True), 1e-12)
    up = jnp.array([0.0, 0.0, 1.0], jnp.float32) if up is None else jnp.asarray(up, jnp.float32)
    alt = jnp.array([1.0, 0.0, 0.0], jnp.float32)
    parallel = jnp.abs(jnp.sum(z_axis * up, axis=-1, keepdims=True)) > 0.999
    ref = jnp.where(parallel, alt, up)
    x_axis = jnp.cross(z_axis, ref)
    x_axis = x_axis / jnp.linalg.norm(x_axis, axis=-1, keepdims=True)
    y_axis = jnp.cross(z_axis, x_axis)
    R_frame_cam0 = jnp.stack([x_axis, y_axis, z_axis], axis=-1)
    roll = jnp.broadcast_to(jnp.asarray(roll, jnp.float32), z_axis.shape[:-1])
    R = jaxlie.SO3.from_matrix(R_frame_cam0) @ jaxlie.SO3.from_z_radians(roll)
    target = jnp.zeros(3, jnp.float32) if target is None else jnp.asarray(target, jnp.float32)
    distance = jnp.asarray(distance, jnp.float32)[..., None]
    position = target - distance * z_axis
    return jaxlie.SE3.from_rotation_and_translation(R, jnp.broadcast_to(position, z_axis.shape))


__all__ = ["Intrinsics", "look_at", "pixel_centers", "pixel_rays", "project"]
