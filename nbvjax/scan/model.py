"""The model a scan builds: the volume's extent, fusing the frames of a move, the figures of each view.

The volume starts as a cube around the object's points seen on the table (object frame) and follows the
object: when the object's observed surface comes within ``CLIP_MARGIN_VOXELS`` of a face, that face moves
out (:func:`growth_step`, ``nbvjax.volume.grow``) at the same voxel size, so the model keeps its resolution
(F@2mm depends on the voxel, a coarser grid would lose it) at the price of a new compiled shape per growth
(steps of a quarter of the side, so a scan grows once or twice). Every frame is fused with the robot's
links (``FUSION_LINKS``: the hand, as in paper Sec. IV, and the whole arm) as its occluder, so that their
measurements only carve and the space they fill is marked empty. An object standing on the table (an
eye-in-hand scan) or held above it is fused with the table: the table's measurements, up to
``TABLE_CARVE_HEIGHT`` above its top, only carve (``nbvjax.scan.table_band``: a standing object keeps its own
bottom band), and the volume below the top is marked empty (:func:`under_tables`), as the hand's is, so that
the model is the object alone and closes over the face it stands on (hole-filled: no camera above the table
sees it).
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np

from nbvjax._checks import require
from nbvjax.components import split_components
from nbvjax.gain import DEFAULT_T_HAND, sphere_window
from nbvjax.geometry import Boxes, Occluder, transform_occluder
from nbvjax.geometry.manipulator import manipulator_occluder
from nbvjax.rig.protocol import Frames
from nbvjax.robots import ARM_LINKS, HAND_LINKS
from nbvjax.scan.table_band import TABLE_CARVE_HEIGHT, FootprintGrid, table_pixels
from nbvjax.sensor import DepthSensor
from nbvjax.surface import ConfidenceMesh
from nbvjax.volume import BRICK, Volume, grow, integrate_frames, mark_empty

__all__ = [
    "CLIP_MARGIN_VOXELS",
    "FRAME_BATCH",
    "FUSION_LINKS",
    "GROWTH_FRACTION",
    "HAND_REGION_MARGIN",
    "TABLE_CARVE_HEIGHT",
    "Growth",
    "ModelFigures",
    "away_from",
    "believed_object_poses",
    "boundary_faces",
    "box_window",
    "follow_object",
    "fuse_frames",
    "growth_step",
    "held_hand",
    "initial_volume",
    "integrate_padded",
    "model_figures",
    "posed_manipulator",
    "ray_window",
    "touches_boundary",
    "under_table",
    "under_tables",
]

CLIP_MARGIN_VOXELS = 2.0  # observed surface this close (voxels) to the volume's faces is cut off by them
FUSION_LINKS = HAND_LINKS + ARM_LINKS
"""The links every fused frame holds as its occluder: the hand and every arm link (base to wrist), since any of
them can pass through the volume behind or beside the object (issue 22 found a 33 cm hammer's model holding
blobs of the arm). Not the camera's own mount, which the camera cannot see."""
FRAME_BATCH = 2  # frames fused per integrate_frames call: one compiled shape for every trajectory
HAND_REGION_MARGIN = 0.03  # m: t_hand (1 cm) plus a real arm's kinematic error at the hand (1-2 cm)
GROWTH_FRACTION = 0.25  # a face that the object reaches moves out by this fraction of the axis (whole bricks)
_UNDER_TABLE_HALF_SIDE = 5.0  # m: the under-table box's horizontal half side (far beyond any volume)
_UNDER_TABLE_DEPTH = 1.0  # m: the under-table box's depth below its top


def ray_window(radius: float, min_range: float, sensor: DepthSensor, stride: int) -> list[int]:
    """The planner's static ray window for a bounding sphere of ``radius`` (m) seen from ``min_range`` (m)."""
    return list(sphere_window(radius, min_range, sensor.intrinsics, stride))


def box_window(volume: Volume, min_range: float, sensor: DepthSensor, stride: int) -> list[int]:
    """:func:`ray_window` of the sphere :func:`initial_volume` gives a cube: 0.8 of the half-diagonal of the
    volume's box."""
    diagonal = float(np.linalg.norm(np.asarray(volume.shape, np.float64) * float(volume.voxel_size)))
    return ray_window(0.4 * diagonal, min_range, sensor, stride)


def initial_volume(
    points_obj: np.ndarray, *, grid: int, voxel_size: float | None, margin: float, min_range: float, sensor, stride: int
) -> tuple[Volume, list[int]]:
    """The scan's volume, a cube around ``points_obj`` (N, 3; the object seen on the table, object frame)
    whose side is 1.25 x their largest extent plus 2 ``margin`` (the unseen far side allowed for by the
    cube's size), with ``grid`` voxels per side (or voxels of ``voxel_size``), and the planner's static ray
    window for the object's bounding sphere seen from ``min_range``."""
    lo, hi = points_obj.min(axis=0), points_obj.max(axis=0)
    side = 1.25 * float(np.max(hi - lo)) + 2 * margin
    centre = 0.5 * (lo + hi)
    voxel = side / grid if voxel_size is None else voxel_size
    n = grid if voxel_size is None else int(math.ceil(side / voxel))
    lower = centre - n * voxel / 2
    volume = Volume.create(lower, lower + n * voxel, voxel)
    radius = 0.5 * math.sqrt(3) * 0.8 * side  # the object's bounding sphere lies well inside the cube's
    return volume, ray_window(radius, min_range, sensor, stride)


@functools.partial(jax.jit, static_argnames="links")
def posed_manipulator(robot, qs, T_obj_worlds, links: tuple[str, ...] = FUSION_LINKS):
    """The robot's links that the camera can see (``links``, default ``FUSION_LINKS``: the WAM's hand and
    whole arm) at joints ``qs`` (N, dof) in the object frame (``T_obj_worlds``, (N, 4, 4)): an ``Occluder``
    with a leading axis N. Every one of them that enters the volume only carves there; a link outside it
    costs a distance test."""
    return jax.vmap(lambda q, T: transform_occluder(jaxlie.SE3.from_matrix(T), manipulator_occluder(robot, q, links)))(
        qs, T_obj_worlds
    )


def under_table(T_obj_world, table_z: float, top_offset: float = 0.0) -> Occluder:
    """The space below the table top (world z = ``table_z`` + ``top_offset``, m) as an occluder of one box in
    the object frame (``T_obj_world``, (4, 4); (N, 4, 4): one box per frame, a batched occluder), reaching
    far beyond any volume sideways."""
    T_world_box = np.eye(4)
    T_world_box[2, 3] = float(table_z) + float(top_offset) - _UNDER_TABLE_DEPTH / 2
    T_obj_box = np.asarray(T_obj_world, np.float64) @ T_world_box
    half = np.broadcast_to(
        [_UNDER_TABLE_HALF_SIDE, _UNDER_TABLE_HALF_SIDE, _UNDER_TABLE_DEPTH / 2], (*T_obj_box.shape[:-2], 1, 3)
    )
    boxes = Boxes(jnp.asarray(T_obj_box[..., None, :, :], jnp.float32), jnp.asarray(half, jnp.float32))
    return Occluder.from_parts(boxes=boxes)


def under_tables(T_obj_worlds, table_z: float) -> Occluder:
    """The space below the table top (world z = ``table_z``, m) at each of N frames' object poses
    (``T_obj_worlds``, (N, 4, 4)) as one occluder of N boxes in the object frame: what is empty at any of
    them."""
    table = under_table(T_obj_worlds, table_z)
    boxes = table.boxes
    return Occluder.from_parts(boxes=Boxes(boxes.T_frame_box.reshape(-1, 4, 4), boxes.half_extents.reshape(-1, 3)))


def integrate_padded(
    volume: Volume,
    depths,
    T_obj_cams,
    sensor: DepthSensor,
    robot,
    qs,
    T_obj_worlds,
    thin_walls: bool,
    links: tuple[str, ...] = FUSION_LINKS,
    table_z: float | None = None,
    standing: bool = False,
) -> Volume:
    """Fuse N frames in batches of ``FRAME_BATCH`` (one compiled shape; the last batch is padded with
    all-invalid frames at the last pose, which change nothing). Each frame's occluder is the robot
    (``posed_manipulator``) at its joints ``qs`` in the object frame (``T_obj_worlds``): their measurements
    only carve and their volume is marked empty, so the space the wrist fills right behind the palm does not
    stay unknown. ``links``: the robot's links to hold (default the WAM's ``FUSION_LINKS``). ``table_z``
    (world z, m): the table top, whose measurements only carve (``nbvjax.scan.table_band.table_pixels``; an
    object ``standing`` on it keeps its own band inside its footprint) and below which the volume is marked
    empty at each frame's pose; None: no table."""
    n = len(depths)
    T_obj_worlds64 = np.asarray(T_obj_worlds, np.float64)
    T_obj_cams64 = np.asarray(T_obj_cams, np.float64)
    grid = FootprintGrid.of_volume(volume) if standing else None
    qs, T_obj_worlds, T_obj_cams = (np.asarray(a, np.float32) for a in (qs, T_obj_worlds, T_obj_cams))
    for start in range(0, n, FRAME_BATCH):
        idx = np.minimum(np.arange(start, start + FRAME_BATCH), n - 1)
        d = np.asarray(depths[idx], np.float32)
        d[np.arange(start, start + FRAME_BATCH) >= n] = 0.0
        occ = posed_manipulator(robot, jnp.asarray(qs[idx]), jnp.asarray(T_obj_worlds[idx]), tuple(links))
        table = None
        if table_z is not None:
            table = table_pixels(d, T_obj_cams64[idx], T_obj_worlds64[idx], sensor, table_z, grid)
        volume = integrate_frames(
            volume,
            jnp.asarray(d),
            jnp.asarray(T_obj_cams[idx]),
            sensor,
            occ,
            DEFAULT_T_HAND,
            thin_walls=thin_walls,
            carve_only=table,
        )
        if table_z is not None:
            volume = mark_empty(volume, under_tables(T_obj_worlds64[idx], table_z))
    return jax.block_until_ready(volume)


def believed_object_poses(frames: Frames, T_hand_obj) -> np.ndarray:
    """T_obj_cam (N, 4, 4) float64 of a move's frames as the robot believes them without tracking: the
    object held at ``T_hand_obj`` (4, 4; the object in the hand frame) by the hand at each frame's
    kinematic pose, ``inv(T_world_hand @ T_hand_obj) @ T_world_cam``."""
    T_world_objs = np.asarray(frames.T_world_hands, np.float64) @ np.asarray(T_hand_obj, np.float64)
    return np.linalg.inv(T_world_objs) @ np.asarray(frames.T_world_cams, np.float64)


def fuse_frames(
    volume: Volume,
    frames: Frames,
    T_obj_cams,
    sensor: DepthSensor,
    robot,
    thin_walls: bool,
    links: tuple[str, ...] = FUSION_LINKS,
    table_z: float | None = None,
    standing: bool = False,
) -> Volume:
    """Fuse every frame of a move (``nbvjax.rig.Frames``) at the object poses ``T_obj_cams`` (N, 4, 4),
    the robot's ``links`` occluding at its readings (placed by ``T_obj_world = T_obj_cam inv(T_world_cam)``).
    ``table_z`` (world m): the top of the table the object stands on (``standing``) or is held above, as
    :func:`integrate_padded` holds it; None: no table."""
    T_obj_cams = np.asarray(T_obj_cams, np.float64)
    T_obj_worlds = T_obj_cams @ np.linalg.inv(np.asarray(frames.T_world_cams, np.float64))
    return integrate_padded(
        volume,
        frames.depths,
        T_obj_cams.astype(np.float32),
        sensor,
        robot,
        frames.q,
        T_obj_worlds,
        thin_walls,
        links,
        table_z,
        standing,
    )


class ModelFigures(NamedTuple):
    """What a view record says of the model after it: mean per-vertex entropy (nats; nan for an empty
    mesh), the fraction of hole-filled vertices (1 for an empty mesh) and the surface area (m^2)."""

    mean_entropy: float
    hole_fraction: float
    model_area: float


def model_figures(mesh: ConfidenceMesh) -> ModelFigures:
    empty = mesh.is_empty
    return ModelFigures(
        mean_entropy=float(np.mean(mesh.entropy)) if not empty else float("nan"),
        hole_fraction=float(np.mean(mesh.hole_filled)) if not empty else 1.0,
        model_area=float(mesh.area),
    )


def boundary_faces(mesh: ConfidenceMesh, volume: Volume, margin_voxels: float = CLIP_MARGIN_VOXELS) -> np.ndarray:
    """Which faces of the volume's box the *observed* surface of ``mesh`` (vertices that are not
    hole-filled) comes within ``margin_voxels`` voxels of: (2, 3) bool, row 0 the lower face of each axis,
    row 1 the upper. Hole-filled surface near a face is the unknown space's own edge and does not count."""
    if not (np.isfinite(margin_voxels) and margin_voxels >= 0):
        raise ValueError(f"margin_voxels must be finite and >= 0, got {margin_voxels}")
    observed = np.asarray(mesh.vertices, np.float64)[~np.asarray(mesh.hole_filled, bool)]
    if len(observed) == 0:
        return np.zeros((2, 3), bool)
    voxel = float(volume.voxel_size)
    lower = np.asarray(volume.lower, np.float64)
    upper = lower + np.asarray(volume.shape, np.float64) * voxel
    reach = margin_voxels * voxel
    return np.stack([(observed - lower).min(axis=0) <= reach, (upper - observed).min(axis=0) <= reach])


def touches_boundary(mesh: ConfidenceMesh, volume: Volume, margin_voxels: float = CLIP_MARGIN_VOXELS) -> bool:
    """Whether the observed surface of ``mesh`` reaches any face (:func:`boundary_faces`): the object then
    goes on past the volume and its model is cut off there. Pass the object part of the model
    (``nbvjax.components.object_only``): stray parts (robot links, the room) are not the object, and a
    realistic scan's strays reach the faces."""
    return bool(boundary_faces(mesh, volume, margin_voxels).any())


def growth_step(volume: Volume, faces: np.ndarray, max_side: float) -> tuple[np.ndarray, np.ndarray]:
    """Voxels to add below and above (each (3,) int) so that the faces ``faces`` ((2, 3) bool,
    :func:`boundary_faces`) move out: ``GROWTH_FRACTION`` of the axis's length in whole ``BRICK``s (at least
    one brick), within ``max_side`` (m) per axis, shared between both faces of an axis when both grow. A
    face with no room left gets 0: the model stays clipped there."""
    faces = np.asarray(faces, bool)
    require(faces.shape == (2, 3), f"faces must be (2, 3) bool, got shape {faces.shape}")
    require(np.isfinite(max_side) and max_side > 0, f"max_side must be positive, got {max_side}")
    added = np.zeros((2, 3), np.int64)
    for axis, n in enumerate(volume.shape):
        wanted = faces[:, axis]
        room = int(max_side / float(volume.voxel_size)) - n
        room -= room % BRICK
        if not wanted.any() or room <= 0:
            continue
        step = BRICK * max(1, math.ceil(GROWTH_FRACTION * n / BRICK))
        share = min(step, room // int(wanted.sum()))
        share -= share % BRICK
        added[wanted, axis] = share
    return added[0], added[1]


class Growth(NamedTuple):
    """What :func:`follow_object` did: the grown ``volume`` (None: unchanged), the voxels added ``below``
    and ``above`` each axis ((3,) int) and whether the object reached a face that could not move
    (``clipped``)."""

    volume: Volume | None
    below: np.ndarray
    above: np.ndarray
    clipped: bool

    def record(self, view: int) -> dict:
        """The history's entry for this growth after view ``view``: the voxels added and the new shape."""
        shape = None if self.volume is None else list(self.volume.shape)
        return dict(view=int(view), below=self.below.tolist(), above=self.above.tolist(), shape=shape)


def held_hand(robot, q, T_hand_obj, hand_link: str = "bhand_grasp", links: tuple[str, ...] | None = None):
    """The hand and wrist (the planner's model, ``manipulator_occluder``; ``links``, default the WAM's) at
    joints ``q`` (rad) in the object frame of the grasp ``T_hand_obj`` (4, 4; the object in the
    ``hand_link`` frame, as the robot believes)."""
    from nbvjax.kinematics import link_poses

    q = jnp.asarray(q, jnp.float32)
    T_world_hand = np.asarray(link_poses(robot, q, (hand_link,))[0], np.float64)
    T_obj_world = np.linalg.inv(T_world_hand @ np.asarray(T_hand_obj, np.float64))
    T = jaxlie.SE3.from_matrix(jnp.asarray(T_obj_world, jnp.float32))
    occluder = manipulator_occluder(robot, q) if links is None else manipulator_occluder(robot, q, links)
    return transform_occluder(T, occluder)


def away_from(mesh: ConfidenceMesh, occluder, margin: float) -> ConfidenceMesh:
    """``mesh`` without the vertices within ``margin`` (m) of ``occluder`` (object frame) and the faces that use
    them."""
    distance = np.asarray(occluder.signed_distance(jnp.asarray(mesh.vertices, jnp.float32)), np.float64)
    keep = np.asarray(mesh.faces)[(distance > margin)[np.asarray(mesh.faces)].all(axis=1)]
    used = np.unique(keep)
    index = np.full(len(mesh.vertices), -1, np.int64)
    index[used] = np.arange(len(used))
    pick = lambda a: np.asarray(a)[used]
    return ConfidenceMesh(pick(mesh.vertices), index[keep], pick(mesh.normals), pick(mesh.variance))


def follow_object(
    volume: Volume,
    mesh: ConfidenceMesh,
    max_side: float,
    margin_voxels: float = CLIP_MARGIN_VOXELS,
    hand=None,
) -> Growth:
    """Grow ``volume`` where the object's observed surface in ``mesh`` (the model extracted from it) comes
    within ``margin_voxels`` of a face (:func:`boundary_faces`, :func:`growth_step`). Only the object part
    counts (``nbvjax.components``: strays such as robot links or the room do not grow the volume); the split
    runs only when some observed surface is that close, so a model well inside its volume costs one pass
    over its vertices. ``hand``: the holding hand's occluder in the object frame, or None; surface within
    ``HAND_REGION_MARGIN`` of it is left out of the split, so that robot surface fused beside the hand (the
    believed hand and arm are centimetres off on a real robot) does not join the object through it."""
    none = np.zeros(3, np.int64)
    if not boundary_faces(mesh, volume, margin_voxels).any():
        return Growth(None, none, none, False)
    candidate = mesh if hand is None else away_from(mesh, hand, HAND_REGION_MARGIN)
    faces = boundary_faces(split_components(candidate, float(volume.voxel_size)).object_mesh, volume, margin_voxels)
    if not faces.any():
        return Growth(None, none, none, False)
    below, above = growth_step(volume, faces, max_side)
    clipped = bool((faces & (np.stack([below, above]) == 0)).any())
    if not (below.any() or above.any()):
        return Growth(None, below, above, clipped)
    return Growth(grow(volume, below, above), below, above, clipped)
