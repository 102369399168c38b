"""Analytic depth images of spheres and planes, and 4x4 rigid transforms (a reference independent of the
library's code)."""

from __future__ import annotations

import math

import numpy as np


def rot_z(t):
    """Rotation by ``t`` rad about z, 4x4."""
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def rot_x(t):
    """Rotation by ``t`` rad about x, 4x4."""
    c, s = math.cos(t), math.sin(t)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def translate(x, y, z):
    """Translation by (x, y, z), 4x4."""
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def camera_rays(fx, fy, cx, cy, width, height):
    """(H, W, 3) ray directions with z = 1 through pixel centres, OpenCV camera frame."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    return np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], axis=-1)


def sphere_depth(T_obj_cam, center, radius, intrinsics, room_radius=None):
    """z-depth (H, W) of a sphere (object frame) seen from ``T_obj_cam`` (4x4); 0 where missed.

    With ``room_radius`` the scene also has a background: the inside of a sphere of that radius about
    ``center``, as walls would give a real sensor (so the space around the object gets carved).
    """
    rays_cam = camera_rays(
        intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy, intrinsics.width, intrinsics.height
    )
    R, t = T_obj_cam[:3, :3], T_obj_cam[:3, 3]
    d = rays_cam @ R.T  # object-frame direction per unit z
    oc = t - np.asarray(center)
    a = np.sum(d * d, axis=-1)
    b = 2.0 * np.sum(d * oc, axis=-1)
    c = np.dot(oc, oc) - radius**2
    disc = b * b - 4 * a * c
    s = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2 * a)
    depth = np.where((disc > 0) & (s > 0), s, 0.0)
    if room_radius is not None:
        c_room = np.dot(oc, oc) - room_radius**2
        s_room = (-b + np.sqrt(np.maximum(b * b - 4 * a * c_room, 0.0))) / (2 * a)
        depth = np.where(depth > 0, depth, s_room)
    return depth


def look_at_matrix(eye, target, up=(0.0, 0.0, 1.0)):
    """T_obj_cam (4x4) of an OpenCV camera at ``eye`` looking at ``target``."""
    eye, target, up = (np.asarray(x, np.float64) for x in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    if abs(np.dot(z, up)) > 0.999:
        up = np.array([1.0, 0.0, 0.0])
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye
    return T


def fibonacci_directions(n):
    """n roughly uniform unit vectors on the sphere."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    theta = np.pi * (1 + 5**0.5) * i
    return np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], axis=1)


__all__ = ["camera_rays", "fibonacci_directions", "look_at_matrix", "sphere_depth"]
