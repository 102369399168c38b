"""The simulated rig: objects, table, room, hand and arm geometry, depth rendering with PrimeSense
noise, tracker output and frames along joint-space trajectories (world frame = robot base, metres)."""

from nbvjax.sim.bodies import ARM, HAND, LABEL_NAMES, NONE, OBJECT, ROOM, TABLE, Body
from nbvjax.sim.objects import (
    MAX_HELD_RADIUS,
    PROCEDURAL,
    bounding_radius,
    check_holdable,
    load_mesh,
    make_object,
    validate_mesh,
)
from nbvjax.sim.render import (
    GRAZING,
    MISS,
    OUT_OF_RANGE,
    PROJECTOR_GRAZING,
    SHADOW,
    STATUS_NAMES,
    VALID,
    Frame,
    default_threads,
    render,
)
from nbvjax.sim.scene import Placed, Room, Scene, Table, make_scene, object_body, resting_pose

__all__ = [
    "ARM",
    "GRAZING",
    "HAND",
    "LABEL_NAMES",
    "MAX_HELD_RADIUS",
    "MISS",
    "NONE",
    "OBJECT",
    "OUT_OF_RANGE",
    "PROCEDURAL",
    "PROJECTOR_GRAZING",
    "ROOM",
    "SHADOW",
    "STATUS_NAMES",
    "TABLE",
    "VALID",
    "Body",
    "Frame",
    "Placed",
    "Room",
    "Scene",
    "Table",
    "bounding_radius",
    "check_holdable",
    "default_threads",
    "load_mesh",
    "make_object",
    "make_scene",
    "object_body",
    "render",
    "resting_pose",
    "validate_mesh",
]
