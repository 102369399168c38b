"""Where a put-down object came to rest: one look at the table, registered to the model.

When the hand opens, the object settles: it slides and turns a few millimetres and degrees on the table, and
the robot only believes it rests where its (tracked) grasp held it above the spot, through the arm's estimated
kinematics. A re-grasp planned on the model at that believed pose closes millimetres off the true object
(4-11 mm between hand and object on the realistic rig's marker and banana, session 29), and a thin object's
re-grasps then close on nothing. So with tracking, after each put-down, the robot looks at the object on the
table with the arm folded away (``Rig.look_at``), removes the table top from the look, and registers the
model to what is left with the wide basin (``nbvjax.tracking.register_wide``: perturbed starts around the
believed pose, each solved with a prior centred on it, so what the look cannot see, a can's turn about its
axis, keeps the belief). A converged registration gives the resting pose the re-grasps are planned at; one
that does not converge, or that moves the object implausibly far, leaves the belief as it was, and the scan
records which.

Frames: world = the robot's root (z up, m), the object frame = the model's; the camera is OpenCV. Nothing
here reads the ground truth: the look is what the rig's camera saw and the pose it believes it saw it from.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import numpy as np

from nbvjax._checks import require
from nbvjax.camera import pixel_rays
from nbvjax.raycast import SurfaceField
from nbvjax.scan.looks import near
from nbvjax.sensor import DepthSensor
from nbvjax.sim.truth import rotation_angle_deg
from nbvjax.tracking import DEFAULT_TRACKING, TrackingConfig, register_wide

__all__ = [
    "RELOCATION_MAX_MOVE",
    "RELOCATION_PRIOR",
    "RELOCATION_STARTS",
    "RELOCATION_TRACKING",
    "TABLE_PIXEL_CLEARANCE",
    "Relocation",
    "above_table",
    "relocate",
]

TABLE_PIXEL_CLEARANCE = 0.005
"""m above the table top below which a look's pixels are the table (removed before the registration)."""
RELOCATION_STARTS = 32
"""Perturbed starts of the look's wide-basin registration."""
RELOCATION_SPREAD = (0.015, math.radians(8.0))
"""(m, rad) the starts spread over around the believed pose: a settle and the grasp's tracking error."""
RELOCATION_PRIOR = (0.01, math.radians(5.0))
"""(m, rad) the prior's spread, centred on the believed pose."""
RELOCATION_MAX_MOVE = (0.03, math.radians(15.0))
"""(m, rad) a registration that moves the object farther than this from the belief is refused."""
RELOCATION_TRACKING = DEFAULT_TRACKING.replace(model_stride=1, strides=(4, 2, 1))
"""The look's registration options: every pixel at the finest level. A look at the table sees the object from
the robot's home camera, about 1 m away, in a few hundred pixels (a marker lying down: about 260), which the
frame tracker's stride of 2 would cut below its ``min_inliers``."""


class Relocation(NamedTuple):
    """What one look at the put-down object found: ``T_world_obj`` (4, 4) float64, where the object rests
    (the belief itself where the registration was refused), ``accepted`` (the registration converged within
    ``RELOCATION_MAX_MOVE``), the move from the belief (``moved_mm`` of the model's centre,
    ``moved_deg``), the registration's ``residual`` (m), ``inlier_fraction`` and ``condition``, and the
    object ``pixels`` the look had once the table was removed."""

    T_world_obj: np.ndarray
    accepted: bool
    converged: bool
    moved_mm: float
    moved_deg: float
    residual: float
    inlier_fraction: float
    condition: float
    pixels: int

    def to_json(self) -> dict[str, Any]:
        """The figures a scan records (``ScanState.relocations``, ``summary.json``), without the pose."""
        d = self._asdict()
        d.pop("T_world_obj")
        return d


def above_table(depth, T_world_cam, sensor: DepthSensor, table_z: float, clearance: float = TABLE_PIXEL_CLEARANCE):
    """``depth`` (h, w; m) with 0 wherever the pixel's world point (``T_world_cam``: the camera in the world)
    lies less than ``clearance`` (m) above the table top at world z = ``table_z`` (m), or below it."""
    depth = np.asarray(depth, np.float32)
    T = np.asarray(T_world_cam, np.float64)
    rays = np.asarray(pixel_rays(sensor.intrinsics), np.float64)
    with np.errstate(invalid="ignore"):
        z = (rays * depth[..., None]) @ T[2, :3] + T[2, 3]
    return np.where(np.isfinite(z) & (z >= float(table_z) + clearance), depth, np.float32(0.0)).astype(np.float32)


def relocate(
    field: SurfaceField,
    depth,
    T_world_cam,
    T_world_obj_believed,
    sensor: DepthSensor,
    table_z: float,
    *,
    config: TrackingConfig = RELOCATION_TRACKING,
    seed: int = 0,
) -> Relocation:
    """Register the model ``field`` (object frame, ``nbvjax.raycast.surface_field``) to a look at the table
    (``depth`` (h, w) m, taken from ``T_world_cam`` (4, 4), the pose the robot believes) where the robot
    believes the object rests (``T_world_obj_believed`` (4, 4)), on a table top at world z = ``table_z`` (m).
    The look keeps what lies within ``nbvjax.scan.looks.SEARCH_RADIUS`` of the believed object and at least
    ``TABLE_PIXEL_CLEARANCE`` above the table; the registration is ``register_wide`` from the believed pose with
    ``RELOCATION_STARTS`` starts and the ``RELOCATION_PRIOR``. Raises ValueError for non-rigid poses or a
    depth image that does not match the sensor."""
    T_cam = np.asarray(T_world_cam, np.float64)
    T_bel = np.asarray(T_world_obj_believed, np.float64)
    for name, T in (("T_world_cam", T_cam), ("T_world_obj_believed", T_bel)):
        require(
            T.shape == (4, 4) and bool(np.all(np.isfinite(T))),
            f"{name} must be a finite (4, 4) pose, got shape {T.shape}",
        )
    intr = sensor.intrinsics
    depth = np.asarray(depth, np.float32)
    require(
        depth.shape == (intr.height, intr.width),
        f"depth must be ({intr.height}, {intr.width}) to match the sensor, got {depth.shape}",
    )
    centre = T_bel[:3, :3] @ np.asarray(field.center, np.float64) + T_bel[:3, 3]
    seen = above_table(near(depth, T_cam, sensor, centre[:2]), T_cam, sensor, table_z)
    guess = np.linalg.inv(T_bel) @ T_cam
    reg = jax.device_get(
        register_wide(
            field,
            seen,
            guess.astype(np.float32),
            sensor,
            None,
            config=config,
            n_starts=RELOCATION_STARTS,
            translation_spread=RELOCATION_SPREAD[0],
            rotation_spread=RELOCATION_SPREAD[1],
            seed=int(seed),
            prior_sigma=RELOCATION_PRIOR,
        )
    )
    T_found = T_cam @ np.linalg.inv(np.asarray(reg.T_obj_cam, np.float64))
    move = np.linalg.inv(T_bel) @ T_found
    centre_found = T_found[:3, :3] @ np.asarray(field.center, np.float64) + T_found[:3, 3]
    moved_mm = float(np.linalg.norm(centre_found - centre) * 1e3)
    moved_deg = float(rotation_angle_deg(move[:3, :3]))
    converged = bool(reg.converged)
    max_mm, max_deg = RELOCATION_MAX_MOVE[0] * 1e3, math.degrees(RELOCATION_MAX_MOVE[1])
    accepted = converged and moved_mm <= max_mm and moved_deg <= max_deg
    return Relocation(
        T_world_obj=T_found if accepted else T_bel,
        accepted=accepted,
        converged=converged,
        moved_mm=moved_mm,
        moved_deg=moved_deg,
        residual=float(reg.residual),
        inlier_fraction=float(reg.inlier_fraction),
        condition=float(reg.condition),
        pixels=int(np.count_nonzero(seen > 0)),
    )
