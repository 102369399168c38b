"""The model a scan builds: the volume's extent, fusing the frames of a move, the figures of each view.

The volume is a cube around the object's points seen on the table (object frame); every frame is fused
with the hand and wrist (the planner's model) as its occluder, so that their measurements only carve and
the space they fill is marked empty (paper Sec. IV).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np

from nbvjax.gain import sphere_window
from nbvjax.geometry import transform_occluder
from nbvjax.geometry.manipulator import manipulator_occluder
from nbvjax.sensor import DepthSensor
from nbvjax.sim.trajectory import Capture
from nbvjax.surface import ConfidenceMesh
from nbvjax.volume import Volume, integrate_frames

__all__ = [
    "CLIP_MARGIN_VOXELS",
    "FRAME_BATCH",
    "ModelFigures",
    "fuse_capture",
    "initial_volume",
    "integrate_padded",
    "model_figures",
    "posed_manipulator",
    "touches_boundary",
]

CLIP_MARGIN_VOXELS = 2.0  # observed surface this close (voxels) to the volume's faces is cut off by them
FRAME_BATCH = 2  # frames fused per integrate_frames call: one compiled shape for every trajectory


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
    return volume, list(sphere_window(radius, min_range, sensor.intrinsics, stride))


@jax.jit
def posed_manipulator(robot, qs, T_obj_worlds):
    """The planner's hand and wrist model at joints ``qs`` (N, dof) in the object frame (``T_obj_worlds``,
    (N, 4, 4)): an ``Occluder`` with a leading axis N."""
    return jax.vmap(lambda q, T: transform_occluder(jaxlie.SE3.from_matrix(T), manipulator_occluder(robot, q)))(
        qs, T_obj_worlds
    )


def integrate_padded(
    volume: Volume, depths, T_obj_cams, sensor: DepthSensor, robot, qs, T_obj_worlds, thin_walls: bool
) -> Volume:
    """Fuse N frames in batches of ``FRAME_BATCH`` (one compiled shape; the last batch is padded with
    all-invalid frames at the last pose, which change nothing). Each frame's occluder is the hand and
    wrist (the planner's model) at its joints ``qs`` in the object frame (``T_obj_worlds``): their
    measurements only carve and their volume is marked empty, so the space the wrist fills right behind
    the palm does not stay unknown."""
    n = len(depths)
    qs, T_obj_worlds, T_obj_cams = (np.asarray(a, np.float32) for a in (qs, T_obj_worlds, T_obj_cams))
    for start in range(0, n, FRAME_BATCH):
        idx = np.minimum(np.arange(start, start + FRAME_BATCH), n - 1)
        d = np.asarray(depths[idx], np.float32)
        d[np.arange(start, start + FRAME_BATCH) >= n] = 0.0
        occ = posed_manipulator(robot, jnp.asarray(qs[idx]), jnp.asarray(T_obj_worlds[idx]))
        volume = integrate_frames(
            volume, jnp.asarray(d), jnp.asarray(T_obj_cams[idx]), sensor, occ, thin_walls=thin_walls
        )
    return jax.block_until_ready(volume)


def fuse_capture(volume: Volume, cap: Capture, sensor: DepthSensor, robot, thin_walls: bool) -> Volume:
    """Fuse every frame of a move (``nbvjax.sim.trajectory.Capture``), each at the object pose the robot
    believes (no tracking): its kinematic pose and camera (``T_obj_world = T_obj_cam inv(T_world_cam)``)."""
    T_obj_worlds = np.stack(
        [T_oc @ np.linalg.inv(T_wc) for T_oc, T_wc in zip(np.asarray(cap.T_obj_cams, np.float64), cap.T_world_cams)]
    )
    return integrate_padded(volume, cap.depths, cap.T_obj_cams, sensor, robot, cap.q, T_obj_worlds, thin_walls)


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


def touches_boundary(mesh: ConfidenceMesh, volume: Volume, margin_voxels: float = CLIP_MARGIN_VOXELS) -> bool:
    """Whether the *observed* surface of ``mesh`` (vertices that are not hole-filled) comes within
    ``margin_voxels`` voxels of a face of the volume's box (object frame): the object then goes on past the
    volume and its model is cut off there. Hole-filled surface near a face is the unknown space's own edge and
    does not count. Pass the object part of the model (``nbvjax.components.object_only``): stray parts (robot
    links, the room) are not the object, and a realistic scan's strays reach the faces."""
    if not (np.isfinite(margin_voxels) and margin_voxels >= 0):
        raise ValueError(f"margin_voxels must be finite and >= 0, got {margin_voxels}")
    observed = np.asarray(mesh.vertices, np.float64)[~np.asarray(mesh.hole_filled, bool)]
    if len(observed) == 0:
        return False
    voxel = float(volume.voxel_size)
    lower = np.asarray(volume.lower, np.float64)
    upper = lower + np.asarray(volume.sdf.shape, np.float64) * voxel
    gap = np.minimum(observed - lower, upper - observed).min(axis=1)
    return bool(np.any(gap <= margin_voxels * voxel))
