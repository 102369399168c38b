"""The model's prediction of a frame: its vertex and normal maps ray-cast from a camera pose.

As KinectFusion's "surface prediction": one ray per ``stride`` x ``stride`` pixel block (laid out as
``nbvjax.camera.pixel_centers``) is cast into the volume's combined field (``nbvjax.raycast.cast_rays``)
from the predicted camera; each ray's first hit gives the model point and outward normal that projective
data association looks up. Only hits on measured surface count: hole-filled surface (variance near the
field's hole variance), grazing hits, and with a hand occluder hits near it or behind it (the ray meets
the hand first) are marked invalid. Normals are central differences of the field ``normal_step`` voxels
either side of the hit, smoother than one trilinear cell's gradient.

Layout: structure of arrays, pixels flattened row-major (``m = rows * cols``), so that the tracker's
inner loop gathers scalars. Frames and units: points and normals in the object frame (m); the camera is
OpenCV (x right, y down, z forward), ``T_obj_cam`` maps camera-frame points to the object frame.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
from jaxtyping import Array, Bool, Float

from nbvjax.camera import Intrinsics, pixel_rays
from nbvjax.geometry import Occluder, ray_occluder
from nbvjax.march import SurfaceField, field_at
from nbvjax.raycast import cast_rays
from nbvjax.tracking.config import TrackingConfig

__all__ = ["ModelMaps", "lookup", "predict_model"]


class ModelMaps(eqx.Module):
    """Model vertex and normal maps of one camera (or a batch: leading axes).

    ``points``/``normals`` (..., 3, m): x, y, z rows over the m = rows * cols pixel blocks (row-major),
    object frame (m; normals unit and outward); ``valid`` (..., m) where the ray hit measured surface
    clear of the hand; ``T_obj_cam`` the camera they were cast from; ``shape`` = (rows, cols).
    ``points[..., valid]`` are the valid model points as columns.
    """

    points: Float[Array, "*b 3 m"]
    normals: Float[Array, "*b 3 m"]
    valid: Bool[Array, "*b m"]
    T_obj_cam: jaxlie.SE3
    shape: tuple[int, int] = eqx.field(static=True)
    stride: int = eqx.field(static=True)


def predict_model(
    sf: SurfaceField,
    T_obj_cam: jaxlie.SE3,
    intrinsics: Intrinsics,
    occluder: Occluder | None,
    config: TrackingConfig,
    near: float | Float[Array, ""] = 0.0,
) -> ModelMaps:
    """Ray-cast the model from ``T_obj_cam`` at ``config.model_stride`` (jit-side, unchecked).

    Rays start ``near`` metres in front of the camera (the register functions use half the sensor's
    ``min_range``): a fused camera's own centre sits where its frustum narrows to less than a voxel, in
    unknown space, and a ray cast from there would stop at the hole-fill surface around it.
    ``T_obj_cam`` may carry one leading batch axis (one camera per frame, all rays cast in one batch);
    ``occluder`` then has the same leading axis, as ``nbvjax.volume.integrate_frames`` takes it.
    """
    stride = config.model_stride
    rays_cam = pixel_rays(intrinsics, stride, normalize=True)
    rows, cols = rays_cam.shape[:2]
    R = T_obj_cam.rotation().as_matrix()
    directions = jnp.einsum("...ij,mj->...mi", R, rays_cam.reshape(-1, 3))
    origin = jnp.broadcast_to(T_obj_cam.translation()[..., None, :], directions.shape)
    hits = cast_rays(sf, origin + near * directions, directions, config.march_step, config.bisections)
    normal = (
        hits.normal if config.normal_step <= 0 else _smooth_normals(sf, hits.point, hits.normal, config.normal_step)
    )
    facing = -jnp.sum(normal * directions, axis=-1) >= jnp.cos(config.max_incidence)
    measured = hits.variance < config.hole_fraction * sf.hole_variance
    valid = hits.hit & facing & measured
    if occluder is not None:

        def clear_of_hand(occ, points, o, d, t):
            near = occ.signed_distance(points) < config.hand_margin
            behind = ray_occluder(occ, o, d) < t
            return ~near & ~behind

        for _ in range(valid.ndim - 1):
            clear_of_hand = jax.vmap(clear_of_hand)
        valid = valid & clear_of_hand(occluder, hits.point, origin, directions, hits.t + near)
    soa = lambda a: jnp.swapaxes(jnp.where(valid[..., None], a, 0.0), -1, -2)
    return ModelMaps(soa(hits.point), soa(normal), valid, T_obj_cam, (rows, cols), stride)


def _smooth_normals(sf: SurfaceField, points, fallback, step: float):
    """Outward unit normals (..., 3) from central differences of the trilinear field ``step`` voxels either
    side of each point; ``fallback`` where the difference vanishes."""
    g = sf.to_grid(points)
    upper = jnp.asarray(sf.shape, jnp.float32) - 1.0
    flat = sf.field.reshape(-1)
    grad = []
    for a in range(3):
        ends = []
        for sign in (1.0, -1.0):
            q = jnp.clip(g.at[..., a].add(sign * step), 0.0, upper)
            ends.append(field_at(flat, sf.shape, tuple(q[..., c].reshape(-1) for c in range(3))))
        grad.append((ends[0] - ends[1]).reshape(points.shape[:-1]))
    grad = jnp.stack(grad, axis=-1)
    norm = jnp.linalg.norm(grad, axis=-1, keepdims=True)
    return jnp.where(norm > 1e-9, grad / jnp.where(norm > 1e-9, norm, 1.0), fallback)


def lookup(maps: ModelMaps, intrinsics: Intrinsics, x):
    """Projective data association for one camera's maps: for object-frame points ``x`` (an (x, y, z)
    tuple of (n,) arrays), the model point and normal (tuples) and validity at the map block that each
    projects to in the maps' camera (the nearest block centre)."""
    T_cam_obj = maps.T_obj_cam.inverse()
    R, t = T_cam_obj.rotation().as_matrix(), T_cam_obj.translation()
    p = [R[r, 0] * x[0] + R[r, 1] * x[1] + R[r, 2] * x[2] + t[r] for r in range(3)]
    z = p[2]
    inv_z = 1.0 / jnp.where(z > 1e-6, z, 1.0)
    rows, cols = maps.shape
    scale, offset = 1.0 / maps.stride, (maps.stride - 1) / 2.0
    col = jnp.round(((intrinsics.fx * p[0] * inv_z + intrinsics.cx) - offset) * scale)
    row = jnp.round(((intrinsics.fy * p[1] * inv_z + intrinsics.cy) - offset) * scale)
    inside = (z > 1e-6) & (col >= 0) & (col <= cols - 1) & (row >= 0) & (row <= rows - 1)
    index = jnp.where(inside, row * cols + col, 0).astype(jnp.int32)
    take = lambda a: a.at[index].get(mode="promise_in_bounds")
    valid = inside & take(maps.valid)
    return tuple(take(maps.points[c]) for c in range(3)), tuple(take(maps.normals[c]) for c in range(3)), valid
