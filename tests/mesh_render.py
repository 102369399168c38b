"""Reference depth rendering of trimesh meshes by exact ray casting (trimesh + embree), for tests."""

from __future__ import annotations

from typing import cast

import numpy as np
import trimesh
from analytic import camera_rays

__all__ = ["render_depth", "room"]


def render_depth(meshes, T_obj_cam, intrinsics):
    """z-depth (H, W) float32 of the union of ``meshes`` (object frame) from camera ``T_obj_cam``."""
    scene = cast(trimesh.Trimesh, trimesh.util.concatenate(list(meshes)))  # Trimeshes give a Trimesh
    rays_cam = camera_rays(
        intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy, intrinsics.width, intrinsics.height
    )
    R, t = T_obj_cam[:3, :3], T_obj_cam[:3, 3]
    dirs = rays_cam.reshape(-1, 3) @ R.T
    unit = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    origins = np.broadcast_to(t, unit.shape)
    locations, index_ray, _ = scene.ray.intersects_location(origins, unit, multiple_hits=False)
    depth = np.zeros(len(unit))
    z = (locations - t) @ R[:, 2]
    depth[index_ray] = z
    return depth.reshape(intrinsics.height, intrinsics.width).astype(np.float32)


def room(radius=2.0):
    """An inward-facing sphere: walls all around, so rays that miss the object still return depth."""
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=radius)
    mesh.invert()
    return mesh
