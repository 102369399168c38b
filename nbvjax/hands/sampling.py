"""Sample points (with radii) of a link's URDF collision primitives, in the link's frame.

Capsules (``Robot.from_urdf`` turns cylinders into capsules and spheres into zero-length ones) are sampled
at evenly spaced points along their axis, each with the capsule's radius: a point touches a field where
``field - radius <= 0``, exact for a capsule against a plane along its axis. Boxes are sampled on their
surface (radius 0) with :func:`nbvjax.grasps.hand.box_surface_samples`. Metres.
"""

from __future__ import annotations

import numpy as np

from nbvjax.grasps.hand import box_surface_samples
from nbvjax.kinematics import Robot

__all__ = ["has_geometry", "link_samples"]


def has_geometry(robot: Robot, link: str) -> bool:
    """Whether ``link`` has at least one collision capsule or box."""
    li = robot.link_index(link)
    return li in robot.capsule_link or li in robot.box_link


def link_samples(
    robot: Robot, link: str, samples_per_capsule: int, box_spacing: float
) -> tuple[np.ndarray, np.ndarray]:
    """Points (P, 3) in ``link``'s frame and radii (P,) (float64) of all its capsules and boxes:
    ``samples_per_capsule`` points per capsule axis, box surfaces on a grid at most ``box_spacing`` m
    apart. Empty arrays for a link without collision geometry."""
    li = robot.link_index(link)
    pts, rad = [np.zeros((0, 3))], [np.zeros(0)]
    u = np.linspace(0.0, 1.0, samples_per_capsule)[:, None]
    for k, owner in enumerate(robot.capsule_link):
        if owner == li:
            s, e = np.asarray(robot.capsule_start[k], np.float64), np.asarray(robot.capsule_end[k], np.float64)
            pts.append(s + u * (e - s))
            rad.append(np.full(samples_per_capsule, float(robot.capsule_radius[k])))
    for k, owner in enumerate(robot.box_link):
        if owner == li:
            p = box_surface_samples(
                np.asarray(robot.box_pose[k], np.float64),
                np.asarray(robot.box_half_extents[k], np.float64),
                box_spacing,
            )
            pts.append(p)
            rad.append(np.zeros(len(p)))
    return np.concatenate(pts), np.concatenate(rad)
