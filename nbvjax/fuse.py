"""Fusing a recorded depth sequence (``nbvjax.recording``) into a volume: what ``nbvjax fuse`` does.

The sequence's world frame is the volume's frame: every frame is fused at its recorded ``T_world_cam``
(the scene is assumed static in that frame; nothing is registered). The volume covers a robust bounding
box of the frames' back-projected points (the 0.5th to 99.5th percentile per axis, so stray far pixels do
not blow it up) plus a margin of ``MARGIN_VOXELS``; its sides are whole multiples of ``BRICK`` voxels,
which fuse brick-sparse. The default voxel makes that box about ``DEFAULT_VOXELS`` (2^24, some 256^3)
voxels, rounded up to whole millimetres and at least 1 mm: about 1 cm for a room of a few metres
(7-Scenes), a millimetre or two for a table-top object. A grid over ``MAX_VOXELS`` (2^26 voxels; some 4
GB at the peak of mesh extraction) is refused with the smallest voxel size that fits. Frames are fused
``batch`` at a time (one compiled shape: the last batch is padded with frames without valid pixels, which
change nothing), so memory stays bounded by the grid and one batch. The noise model is the PrimeSense /
Kinect v1's (``DepthSensor.primesense``) with the sequence's intrinsics, over the depth range of the robot
spec recorded beside it (``recorded_spec``: a wrist camera's nearer minimum range) when there is one.
"""

from __future__ import annotations

import math

import numpy as np

from nbvjax._checks import require
from nbvjax.camera import pixel_rays
from nbvjax.recording import Recording
from nbvjax.sensor import DepthSensor
from nbvjax.volume import BRICK, Volume, integrate_frames

__all__ = [
    "BATCH",
    "BOX_PERCENTILE",
    "DEFAULT_VOXELS",
    "MARGIN_VOXELS",
    "MAX_VOXELS",
    "GridTooLarge",
    "default_voxel_size",
    "fuse_recording",
    "recorded_spec",
    "scene_bounds",
    "scene_points",
    "scene_volume",
    "sequence_sensor",
]

DEFAULT_VOXELS = 2**24
MAX_VOXELS = 2**26
MARGIN_VOXELS = 6  # > the truncation (4 voxels): the band behind the farthest surfaces stays inside
BOX_PERCENTILE = 0.5
BATCH = 8


class GridTooLarge(ValueError):
    """The volume the voxel size asks for has more than ``MAX_VOXELS`` voxels; the message gives the smallest
    voxel size that fits."""


def sequence_sensor(recording: Recording, spec=None) -> DepthSensor:
    """The sensor model the sequence is fused with: Kinect v1 noise and range with the recording's
    intrinsics; with ``spec`` (the ``nbvjax.robots.RobotSpec`` it was recorded on) over the spec's
    ``depth_range`` (``RobotSpec.sensor``)."""
    from nbvjax.robots import spec_sensor

    return spec_sensor(spec, recording.intrinsics)


def recorded_spec(directory):
    """The ``RobotSpec`` a recording ``directory`` was made on (``nbvjax scan --record`` writes it there as
    ``nbvjax.rig.record.RIG_ROBOT_SPEC``), or None when it holds none (a 7-Scenes sequence, a recording
    of the bundled WAM before specs). Raises ``RobotSpecError`` for a spec that does not load."""
    from pathlib import Path

    from nbvjax.rig.record import RIG_ROBOT_SPEC
    from nbvjax.robots import RobotSpec

    path = Path(directory) / RIG_ROBOT_SPEC
    return RobotSpec.load(path) if path.is_file() else None


def scene_points(recording: Recording, sensor: DepthSensor, stride: int = 4, max_frames: int = 200) -> np.ndarray:
    """(M, 3) world points (m) of the frames' valid, in-range pixels, every ``stride``-th pixel of at most
    ``max_frames`` frames spread over the sequence (enough for a bounding box)."""
    rays = np.asarray(pixel_rays(recording.intrinsics), np.float64)[::stride, ::stride]
    picked = np.unique(np.linspace(0, recording.num_frames - 1, min(max_frames, recording.num_frames)).astype(int))
    points = []
    for k in picked:
        d = recording.depths[k, ::stride, ::stride].astype(np.float64)
        ok = np.isfinite(d) & (d >= sensor.min_range) & (d <= sensor.max_range)
        p_cam = rays[ok] * d[ok, None]
        T = recording.T_world_cams[k]
        points.append(p_cam @ T[:3, :3].T + T[:3, 3])
    return np.concatenate(points) if points else np.zeros((0, 3))


def scene_bounds(points: np.ndarray, percentile: float = BOX_PERCENTILE) -> tuple[np.ndarray, np.ndarray]:
    """The robust box (lower, upper; m) of ``points``: the ``percentile``-th and (100 - percentile)-th
    percentile per axis."""
    require(len(points) > 0, "the sequence has no valid depth pixel in the sensor's range")
    return np.percentile(points, percentile, axis=0), np.percentile(points, 100.0 - percentile, axis=0)


def default_voxel_size(lower: np.ndarray, upper: np.ndarray, voxels: int = DEFAULT_VOXELS) -> float:
    """The voxel (m) that fills the box ``lower``..``upper`` with about ``voxels`` voxels, rounded up to
    whole millimetres, at least 1 mm."""
    extent = np.maximum(np.asarray(upper, np.float64) - np.asarray(lower, np.float64), 1e-3)
    return max(math.ceil(1000.0 * float(np.cbrt(np.prod(extent) / voxels)) - 1e-9), 1) / 1000.0


def _grid_shape(lower: np.ndarray, upper: np.ndarray, voxel_size: float) -> np.ndarray:
    """Voxels per axis over ``lower``..``upper`` plus the margin, rounded up to whole bricks."""
    extent = upper - lower + 2 * MARGIN_VOXELS * voxel_size
    return np.maximum(np.ceil(extent / (voxel_size * BRICK) - 1e-9), 1).astype(np.int64) * BRICK


def scene_volume(recording: Recording, sensor: DepthSensor, voxel_size: float | None = None) -> Volume:
    """An all-unknown volume over the sequence's robust box plus the margin (module docstring), sides whole
    multiples of ``BRICK``; ValueError for a bad voxel size or a sequence without a valid pixel,
    :class:`GridTooLarge` (a ValueError) for a grid over ``MAX_VOXELS``."""
    lower, upper = scene_bounds(scene_points(recording, sensor))
    if voxel_size is None:
        voxel_size = default_voxel_size(lower, upper)
    require(
        math.isfinite(voxel_size) and voxel_size > 0, f"the voxel size must be a positive number (m), got {voxel_size}"
    )
    shape = _grid_shape(lower, upper, voxel_size)
    count = int(np.prod(shape))
    if count > MAX_VOXELS:
        smallest = math.ceil(1000.0 * voxel_size * (count / MAX_VOXELS) ** (1 / 3)) / 1000.0
        while np.prod(_grid_shape(lower, upper, smallest)) > MAX_VOXELS:  # rounding to bricks: a millimetre more
            smallest += 0.001
        raise GridTooLarge(
            f"a {voxel_size} m voxel over the scene's {np.round(upper - lower, 2).tolist()} m box (plus "
            f"{MARGIN_VOXELS} voxels a side) makes a {'x'.join(map(str, shape))} grid ({count:,} voxels), over the "
            f"limit of {MAX_VOXELS:,}: use a voxel size of at least {smallest:.3f} m"
        )
    lower = lower - MARGIN_VOXELS * voxel_size
    return Volume.create(lower, lower + shape * voxel_size, voxel_size)


def fuse_recording(
    recording: Recording,
    voxel_size: float | None = None,
    *,
    sensor: DepthSensor | None = None,
    volume: Volume | None = None,
    batch: int = BATCH,
) -> Volume:
    """Fuse every frame of ``recording`` at its ``T_world_cam`` into ``volume`` (default
    :func:`scene_volume` with ``voxel_size``), ``batch`` frames per ``integrate_frames`` call."""
    require(isinstance(batch, int) and batch >= 1, f"batch must be a positive integer, got {batch!r}")
    sensor = sequence_sensor(recording) if sensor is None else sensor
    volume = scene_volume(recording, sensor, voxel_size) if volume is None else volume
    n = recording.num_frames
    h, w = recording.intrinsics.height, recording.intrinsics.width
    for start in range(0, n, batch):
        stop = min(start + batch, n)
        depths = np.zeros((batch, h, w), np.float32)  # padding frames: no valid pixel, no change
        poses = np.broadcast_to(np.eye(4, dtype=np.float32), (batch, 4, 4)).copy()
        depths[: stop - start] = recording.depths[start:stop]
        poses[: stop - start] = recording.T_world_cams[start:stop]
        volume = integrate_frames(volume, depths, poses, sensor)
    return volume
