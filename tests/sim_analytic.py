"""Analytic references for the simulator tests: plane depth, step shadow band (NumPy, float64)."""

from __future__ import annotations

import numpy as np
from analytic import camera_rays

__all__ = ["plane_depth", "plane_incidence", "step_shadow_band", "tilted_plane_pose"]


def plane_depth(normal_cam, offset, intrinsics):
    """z-depth (H, W) of the plane {p : n . p = offset} (camera frame); NaN where the ray misses it."""
    rays = camera_rays(intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy, intrinsics.width, intrinsics.height)
    denom = rays @ np.asarray(normal_cam, np.float64)
    z = offset / np.where(np.abs(denom) > 1e-12, denom, np.nan)
    return np.where(z > 0, z, np.nan)


def plane_incidence(normal_cam, intrinsics):
    """Incidence angle (rad) between each pixel's ray and the plane normal."""
    rays = camera_rays(intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy, intrinsics.width, intrinsics.height)
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    return np.arccos(np.clip(np.abs(rays @ np.asarray(normal_cam, np.float64)), 0.0, 1.0))


def step_shadow_band(baseline, floor_z, step_height):
    """x-interval (m, on the floor) shadowed from a projector at (baseline, 0, 0) by a step covering
    x >= 0 whose top is ``step_height`` above a floor at z = ``floor_z`` (camera at the origin looking
    along +z). The segment projector -> floor point (x, floor_z) crosses x = 0 at z = floor_z b / (b - x),
    blocked while that is at or below the step top: x in [-b h / (floor_z - h), 0)."""
    return -baseline * step_height / (floor_z - step_height), 0.0


def tilted_plane_pose(distance, tilt):
    """T_world_cam (4, 4) of a camera looking at the world plane z = 0 from ``distance`` (along its axis)
    with the plane normal at ``tilt`` rad to the optical axis (tilted about the camera's y axis)."""
    # Camera axis points down (-z world) rotated by tilt about the world y axis.
    c, s = np.cos(tilt), np.sin(tilt)
    z_axis = np.array([s, 0.0, -c])
    x_axis = np.array([c, 0.0, s])
    y_axis = np.cross(z_axis, x_axis)
    T = np.eye(4)
    T[:3, :3] = np.stack([x_axis, y_axis, z_axis], axis=1)
    T[:3, 3] = -distance * z_axis
    return T
