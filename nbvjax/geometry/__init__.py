"""Signed distances and ray tests of the primitives that model the hand and arm as occluders.

All shapes live in one frame chosen by the caller (the object frame when carving, the world frame for
rendering); distances are in metres, negative inside.
"""

from nbvjax.geometry.manipulator import manipulator_occluder
from nbvjax.geometry.primitives import (
    Boxes,
    Capsules,
    Occluder,
    box_signed_distance,
    capsule_signed_distance,
    transform_occluder,
)
from nbvjax.geometry.rays import occluder_is_empty, ray_boxes, ray_capsules, ray_occluder

__all__ = [
    "Boxes",
    "Capsules",
    "Occluder",
    "box_signed_distance",
    "capsule_signed_distance",
    "manipulator_occluder",
    "occluder_is_empty",
    "ray_boxes",
    "ray_capsules",
    "ray_occluder",
    "transform_occluder",
]
