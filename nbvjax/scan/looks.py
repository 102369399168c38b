"""The scan's first looks at the table: where the object stands and how big it is, from what the camera sees.

The robot knows only where the object was put (``ScanConfig.object_xy``, world m) and the table's height.
The first look aims the camera at that spot, ``LOOK_HEIGHT`` above the table top; the object's points in it
(``nbvjax.grasps.perception.object_points``: the table plane removed, the largest cluster above it) give
its seen centre, and the second look aims there, so that an object the first look framed badly (a tall one
cut by the image border) is seen whole. Each look keeps only what lies within ``SEARCH_RADIUS`` (horizontally)
of where it aimed (:func:`near`): the table around the object, not the room behind it. The initial grasp is
planned on the second look (paper Sec. V), and the volume is sized from the object points of both. The
object frame the scan works in comes from the same points (:func:`object_frame`). Nothing here reads the
ground truth: the simulator (or a real rig) only renders the looks it is asked for.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from nbvjax.camera import pixel_rays
from nbvjax.grasps.perception import SegmentationOptions, object_points
from nbvjax.sensor import DepthSensor

__all__ = ["LOOK_HEIGHT", "SEARCH_RADIUS", "TABLETOP", "FirstLook", "first_look", "near", "object_frame"]

LOOK_HEIGHT = 0.1
"""m above the table top that the first look aims at, over the place the object was put: the middle of the
objects a hand holds (5-30 cm tall)."""
SEARCH_RADIUS = 0.35
"""m (horizontal) around a look's aim that it searches: the largest object a hand holds (bounding radius 0.25 m,
``nbvjax.sim.objects.MAX_HELD_RADIUS``) and the table around it."""
TABLETOP = SegmentationOptions(table_tolerance=0.01, max_height=0.5, cluster_radius=0.02, ransac_iterations=300)
"""The first look's segmentation: the initial grasp's defaults (``nbvjax.grasps.initial_grasp``)."""


class FirstLook(NamedTuple):
    """The first look's object ``points`` (N, 3; world frame, m) and the centre of their bounding box, where
    the next look aims (``target``)."""

    points: np.ndarray
    target: np.ndarray


def near(depth: np.ndarray, T_world_cam: np.ndarray, sensor: DepthSensor, centre_xy, radius: float = SEARCH_RADIUS):
    """``depth`` (h, w; m, z-depth) with 0 wherever the pixel's world point lies farther than ``radius`` (m)
    from ``centre_xy`` (world x, y) in the horizontal plane (``T_world_cam``: the camera in the world)."""
    depth = np.asarray(depth, np.float32)
    T = np.asarray(T_world_cam, np.float64)
    rays = np.asarray(pixel_rays(sensor.intrinsics), np.float64)
    with np.errstate(invalid="ignore"):
        points = (rays * depth[..., None]) @ T[:3, :3].T + T[:3, 3]
    off = np.linalg.norm(points[..., :2] - np.asarray(centre_xy, np.float64)[:2], axis=-1)
    return np.where(np.isfinite(off) & (off <= radius), depth, np.float32(0.0)).astype(np.float32)


def first_look(look, sensor: DepthSensor, object_xy, table_z: float, seed: int) -> FirstLook:
    """Aim ``look`` (a callable world target (3,) -> (depth, T_world_cam), e.g. from a ``Rig.look_at``) at
    ``object_xy`` (world m), ``LOOK_HEIGHT`` above the table top ``table_z`` (m), and find the object in
    what it sees :func:`near` there (the table plane fitted by RANSAC seeded by ``seed``). Raises
    ValueError when that look shows no table or no object on it."""
    target = np.array([float(object_xy[0]), float(object_xy[1]), float(table_z) + LOOK_HEIGHT])
    depth, T_world_cam = look(target)
    T_world_cam = np.asarray(T_world_cam, np.float64)
    depth = near(depth, T_world_cam, sensor, target[:2])
    seen = object_points(depth, T_world_cam, sensor, None, TABLETOP, np.random.default_rng(seed))
    lo, hi = seen.points.min(axis=0), seen.points.max(axis=0)
    return FirstLook(seen.points, 0.5 * (lo + hi))


def object_frame(points, table_z: float) -> np.ndarray:
    """The object frame the scan works in (T_world_obj, 4x4 float64), perceived from the object's seen
    ``points`` (N, 3; world, m) on a table whose top is at world z = ``table_z`` (m): z up; x along the longer
    side of the points' minimum-area bounding rectangle on the table (``trimesh.bounds.oriented_bounds_2D``:
    a box's own sides, even from a view of two of them), turned to point away from the robot (the world
    origin) so that the same points give the same frame; the origin on the table top below the rectangle's
    centre. Any rigid frame would do (the model lives in it, the metrics map it into the truth's by the
    first fused frame's known error); this one aligns the volume with the object's sides. Raises
    ValueError for fewer than 3 finite points."""
    import trimesh

    pts = np.asarray(points, np.float64).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) < 3:
        raise ValueError(f"points must hold at least 3 finite object points, got {len(pts)}")
    to_box, extents = trimesh.bounds.oriented_bounds_2D(pts[:, :2])
    box_to_world = np.linalg.inv(to_box)  # 2D homogeneous: the rectangle's frame in the world's x, y
    axes, centre = box_to_world[:2, :2], box_to_world[:2, 2]
    x = axes[:, int(np.argmax(extents))]
    x = x / np.linalg.norm(x)
    x = x if x @ centre >= 0 else -x
    T = np.eye(4)
    T[:3, :3] = [[x[0], -x[1], 0.0], [x[1], x[0], 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = (centre[0], centre[1], float(table_z))
    return T
