"""A simulated scene: object, table, room, hand and arm, and the camera pose (world frame, metres).

World frame: the robot base frame (z up). The object is either resting on the table or held by the
hand with the grasp transform ``T_hand_obj`` (``T_bhand_grasp_obj``: the object in the hand's grasp
frame), so ``T_world_obj = T_world_hand @ T_hand_obj``. The camera pose ``T_world_cam`` is OpenCV
(x right, y down, z forward). The room (walls, floor, ceiling a few metres away) is the background a
real sensor sees: without it a held object's surroundings return no depth and are never carved.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import jaxlie
import numpy as np
import trimesh

from nbvjax._checks import check_rigid, require
from nbvjax.geometry import Occluder
from nbvjax.sim.bodies import ARM, HAND, OBJECT, ROOM, TABLE, Body, Primitives, occluder_body
from nbvjax.sim.objects import MAX_HELD_RADIUS, check_holdable, make_object

__all__ = ["Placed", "Room", "Scene", "Table", "make_scene", "object_body", "resting_pose", "stable_pose_rotation"]


@dataclass(frozen=True)
class Table:
    """A table slab: top surface at height ``top_z`` (m), centred at ``center_xy``, ``size`` (x, y) m."""

    top_z: float = 0.0
    center_xy: tuple[float, float] = (0.75, 0.0)
    size: tuple[float, float] = (0.8, 1.4)
    thickness: float = 0.04

    def body(self) -> Body:
        return _table_body(self)


@dataclass(frozen=True)
class Room:
    """The inside of a box (walls, floor, ceiling) centred at ``center`` with ``half_extents`` (m)."""

    center: tuple[float, float, float] = (0.5, 0.0, 0.75)
    half_extents: tuple[float, float, float] = (2.5, 2.5, 1.75)

    def body(self) -> Body:
        return _room_body(self)


@functools.lru_cache(maxsize=32)
def _table_body(table: Table) -> Body:
    require(table.thickness > 0 and min(table.size) > 0, f"table size and thickness must be positive, got {table}")
    T = trimesh.transformations.translation_matrix([*table.center_xy, table.top_z - table.thickness / 2])
    half = 0.5 * np.array([*table.size, table.thickness], np.float64)
    return Body(
        trimesh.creation.box(extents=2 * half, transform=T),
        TABLE,
        "table",
        primitives=Primitives.make(boxes=[(T, half)]),
    )


@functools.lru_cache(maxsize=32)
def _room_body(room: Room) -> Body:
    require(min(room.half_extents) > 0, f"room half_extents must be positive, got {room.half_extents}")
    T = trimesh.transformations.translation_matrix(room.center)
    mesh = trimesh.creation.box(extents=2 * np.asarray(room.half_extents), transform=T)
    mesh.invert()  # faces point inwards (the renderer ignores orientation; this documents intent)
    return Body(mesh, ROOM, "room", primitives=Primitives.make(boxes=[(T, np.asarray(room.half_extents, np.float64))]))


@dataclass(frozen=True)
class Placed:
    """A body at a pose ``T_world_body`` (4, 4, float64)."""

    body: Body
    T_world_body: np.ndarray


@dataclass(frozen=True)
class Scene:
    """Everything the camera can see, posed in the world frame, plus what the tracker needs.

    Attributes:
        object_mesh: the object in its own frame (m).
        T_world_obj: object pose (4, 4).
        T_world_cam: camera pose (4, 4), OpenCV camera frame.
        placed: every rendered body with its pose (object first).
        hand, arm: the hand's and the arm's primitive geometry in the world frame (for the tracker
            output and carving), or None.
        T_hand_obj: the grasp transform when the object is held, else None.
    """

    object_mesh: trimesh.Trimesh
    T_world_obj: np.ndarray
    T_world_cam: np.ndarray
    placed: tuple[Placed, ...]
    hand: Occluder | None = None
    arm: Occluder | None = None
    T_hand_obj: np.ndarray | None = None
    T_world_hand: np.ndarray | None = field(default=None)

    @property
    def held(self) -> bool:
        return self.T_hand_obj is not None

    @property
    def T_obj_cam(self) -> np.ndarray:
        """True camera pose in the object frame (4, 4, float64)."""
        return np.linalg.inv(self.T_world_obj) @ self.T_world_cam


def _matrix(T, name: str) -> np.ndarray:
    """Validate a rigid transform (ValueError naming ``name``) and return it as a float64 (4, 4) array."""
    checked = check_rigid(T, name)
    return np.asarray(checked.as_matrix() if isinstance(T, jaxlie.SE3) else T, np.float64).copy()


def object_body(obj) -> Body:
    """A reusable object ``Body`` from a procedural name, mesh path, Trimesh or an existing Body."""
    if isinstance(obj, Body):
        require(obj.label == OBJECT, f"object body must carry the OBJECT label, got {obj.label}")
        return obj
    return Body(make_object(obj), OBJECT, "object")


def stable_pose_rotation(mesh: trimesh.Trimesh, index: int) -> np.ndarray:
    """The rotation (3, 3, mesh frame to the standing pose) of the ``index``-th most probable of the mesh's
    stable poses on a plane (``trimesh.poses.compute_stable_poses``: the probability of landing on each
    face of the convex hull when dropped). Raises ValueError naming ``object_pose`` for an index the mesh
    has no pose for."""
    require(
        isinstance(index, (int, np.integer)) and not isinstance(index, bool) and index >= 0,
        f"object_pose must be a non-negative integer or None, got {index!r}",
    )
    transforms, _ = trimesh.poses.compute_stable_poses(mesh)
    require(
        int(index) < len(transforms),
        f"object_pose {index} is not a stable pose of this mesh: it has {len(transforms)} (0..{len(transforms) - 1})",
    )
    return np.asarray(transforms[int(index)], np.float64)[:3, :3]


def resting_pose(
    mesh: trimesh.Trimesh, table: Table, xy=None, yaw: float = 0.0, stand: np.ndarray | None = None
) -> np.ndarray:
    """``T_world_obj`` that stands ``mesh`` on ``table`` at ``xy`` (default: its centre), turned by ``yaw``
    (rad) about the vertical. ``stand`` None: as the mesh stands (its z up), its origin above ``xy``; else
    the rotation (3, 3) that stands it (:func:`stable_pose_rotation`), the centre of its footprint's box at
    ``xy``."""
    xy = table.center_xy if xy is None else xy
    T = np.asarray(trimesh.transformations.rotation_matrix(yaw, [0, 0, 1]), np.float64)
    if stand is None:
        z_min = float(np.min(np.asarray(mesh.vertices)[:, 2]))
        T[:3, 3] = [xy[0], xy[1], table.top_z - z_min]
        return T
    T[:3, :3] = T[:3, :3] @ np.asarray(stand, np.float64)
    v = np.asarray(mesh.vertices, np.float64) @ T[:3, :3].T
    lo, hi = v.min(axis=0), v.max(axis=0)
    T[:3, 3] = [xy[0] - 0.5 * (lo[0] + hi[0]), xy[1] - 0.5 * (lo[1] + hi[1]), table.top_z - lo[2]]
    return T


def make_scene(
    obj,
    T_world_cam,
    *,
    T_world_obj=None,
    T_world_hand=None,
    T_hand_obj=None,
    hand: Occluder | None = None,
    arm: Occluder | None = None,
    robot_bodies: tuple[Placed, ...] = (),
    table: Table | None = Table(),
    room: Room | None = Room(),
    max_held_radius: float = MAX_HELD_RADIUS,
) -> Scene:
    """Assemble a scene.

    Args:
        obj: procedural name (``objects.PROCEDURAL``), mesh path, Trimesh or object ``Body`` (reuse a Body
            across frames: its ray-casting structure is built once).
        T_world_cam: camera pose (4, 4) or ``jaxlie.SE3``.
        T_world_obj: object pose; if None and not held, the object rests on ``table`` (at the origin
            when there is no table).
        T_world_hand, T_hand_obj: the hand's grasp-frame pose and the grasp; give both to hold the object
            (``T_world_obj`` is then derived and must not be given). A held object must fit the hand.
        hand, arm: world-frame ``Occluder``s. Unless ``robot_bodies`` already renders the robot, they are
            tessellated and rendered with labels HAND and ARM.
        robot_bodies: pre-built robot link bodies with their world poses (see ``rig.RobotRig``).
        table, room: static scenery, or None to leave it out.
    """
    body = object_body(obj)
    T_world_cam = _matrix(T_world_cam, "T_world_cam")
    require(
        (T_world_hand is None) == (T_hand_obj is None),
        "give both T_world_hand and T_hand_obj to hold the object, or neither",
    )
    if T_hand_obj is not None:
        require(
            T_world_obj is None,
            "T_world_obj is derived from T_world_hand @ T_hand_obj when the object is held: do not pass it",
        )
        check_holdable(body.mesh, max_held_radius)
        T_world_hand = _matrix(T_world_hand, "T_world_hand")
        T_hand_obj = _matrix(T_hand_obj, "T_hand_obj")
        T_world_obj = T_world_hand @ T_hand_obj
    elif T_world_obj is None:
        T_world_obj = resting_pose(body.mesh, table) if table is not None else np.eye(4)
    else:
        T_world_obj = _matrix(T_world_obj, "T_world_obj")
    for name, occ in (("hand", hand), ("arm", arm)):
        require(
            occ is None or isinstance(occ, Occluder), f"{name} must be an Occluder or None, got {type(occ).__name__}"
        )
    placed = _placed(Placed(body, T_world_obj), hand, arm, robot_bodies, table, room)
    return Scene(body.mesh, T_world_obj, T_world_cam, placed, hand, arm, T_hand_obj, T_world_hand)


def _placed(obj: Placed, hand, arm, robot_bodies, table, room) -> tuple[Placed, ...]:
    """The scene's bodies: the object, the robot (its link bodies, or the hand and arm occluders
    tessellated), then table and room."""
    placed = [obj]
    if robot_bodies:
        placed += list(robot_bodies)
    else:
        for occ, label, name in ((hand, HAND, "hand"), (arm, ARM, "arm")):
            b = occluder_body(occ, label, name)
            if b is not None:
                placed.append(Placed(b, np.eye(4)))
    for scenery in (table, room):
        if scenery is not None:
            placed.append(Placed(scenery.body(), np.eye(4)))
    return tuple(placed)
