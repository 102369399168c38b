"""What the simulator knows and the robot does not, kept for the metrics only: :class:`FrameTruthLog`.

Every frame the simulated rig renders gets an id and a log entry: the true camera pose in the true
object's (mesh) frame ``T_mesh_cam``, the true hand pose there ``T_mesh_hand``, and the hand pose the
robot believes relative to its camera ``T_cam_hand_believed`` (nominal forward kinematics of the joint
readings). The loop never reads the log. It only hands the metrics its own pose estimates (T_obj_cam per
fused frame, in the object frame the scan works in) and the log answers how wrong they were.

The model's frame. The scan fuses its first frame at the pose it believes; that defines the object frame
its model lives in (``model``). The simulator knows that first estimate's error, so the map from the
model's frame into the mesh's is ``T_mesh_model = T_mesh_cam(first) @ inv(T_model_cam(first))``; the
metrics use it, and nothing fitted afterwards (an alignment of the finished model to the truth would hide
drift). Translation errors are in mm, rotation errors in degrees.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["FrameTruthLog", "PoseErrors", "rotation_angle_deg"]

IDENTITY_ATOL = 1e-6
"""A map into the mesh frame this close to the identity is the float32 rounding of an exact pose (the
ideal rig fuses the true poses): the metrics then use the identity, so that the ideal rig's figures do
not move."""


def rotation_angle_deg(R: np.ndarray) -> np.ndarray:
    """Angle (degrees) of rotation matrices ``R`` (..., 3, 3): atan2 of its sine (half the norm of the axial
    vector of R - R^T) and cosine ((trace - 1) / 2), accurate for small angles too."""
    R = np.asarray(R, np.float64)
    axial = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    sin = 0.5 * np.linalg.norm(axial, axis=-1)
    cos = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    return np.degrees(np.arctan2(sin, cos))


@dataclass(frozen=True)
class PoseErrors:
    """Per fused frame, the error E = T_obj_cam(estimated) inv(T_obj_cam(true)) (both in the model's frame):
    E is the object-frame motion that puts the frame's true surface where the estimate fuses it.
    ``translation_mm`` is how far E moves the true object's centre (its bounding-box centre), and
    ``rotation_deg`` its angle; ``hand_mm`` is the error of the hand the occluder was placed from (its
    position in the model's frame).

    Why at the object's centre and not at the camera: the camera's own position error is the rotation
    error times the ~0.7 m stand-off plus the translation, which overstates by an order of magnitude how
    far the fused surface is displaced (a 0.1 degree turn about the object moves the camera 1.2 mm but
    the surface 0.2 mm at 10 cm from the centre)."""

    translation_mm: np.ndarray
    rotation_deg: np.ndarray
    hand_mm: np.ndarray

    def summary(self) -> dict[str, float | None]:
        """Median and 95th percentile of each (None without frames)."""
        out: dict[str, float | None] = {}
        for name, values in (
            ("pose_error_mm", self.translation_mm),
            ("pose_error_deg", self.rotation_deg),
            ("hand_error_mm", self.hand_mm),
        ):
            has = len(values) > 0
            out[name] = float(np.median(values)) if has else None
            out[name.replace("_error", "_error_p95")] = float(np.percentile(values, 95)) if has else None
        return out


@dataclass
class FrameTruthLog:
    """The true poses of every frame rendered so far, by frame id (``ids`` are 0, 1, ... in order)."""

    T_mesh_cam: list[np.ndarray] = field(default_factory=list)
    T_mesh_hand: list[np.ndarray] = field(default_factory=list)
    T_cam_hand_believed: list[np.ndarray] = field(default_factory=list)
    object_pixels: list[int] = field(default_factory=list)
    """Per frame, its valid depth pixels whose first hit is the object (-1: a log written before they were
    counted)."""

    def __len__(self) -> int:
        return len(self.T_mesh_cam)

    def add(self, T_mesh_cam, T_mesh_hand, T_cam_hand_believed, object_pixels=None) -> np.ndarray:
        """Log N frames ((N, 4, 4) each; ``object_pixels`` (N,) int, default unknown: -1); returns their
        ids (N,) int64."""
        start = len(self)
        for name, poses in (
            ("T_mesh_cam", T_mesh_cam),
            ("T_mesh_hand", T_mesh_hand),
            ("T_cam_hand_believed", T_cam_hand_believed),
        ):
            getattr(self, name).extend(np.asarray(p, np.float64).copy() for p in np.asarray(poses).reshape(-1, 4, 4))
        n = len(self) - start
        counts = np.full(n, -1) if object_pixels is None else np.asarray(object_pixels, np.int64).reshape(n)
        self.object_pixels.extend(int(c) for c in counts)
        return np.arange(start, len(self), dtype=np.int64)

    def model_to_mesh(self, first_id: int, T_model_cam_first) -> np.ndarray:
        """T_mesh_model (4, 4): the model's frame in the true object's, fixed by the first fused frame's
        estimate ``T_model_cam_first`` (its true pose is in the log); the identity when that estimate is
        the true pose (up to float32 rounding)."""
        T = self.T_mesh_cam[int(first_id)] @ np.linalg.inv(np.asarray(T_model_cam_first, np.float64))
        return np.eye(4) if np.allclose(T, np.eye(4), atol=IDENTITY_ATOL) else T

    def errors(self, ids, T_model_cam, T_mesh_model, center_mesh=(0.0, 0.0, 0.0), T_model_hand=None) -> PoseErrors:
        """Errors of the estimates ``T_model_cam`` (N, 4, 4) of frames ``ids`` (N,), the model's frame being
        ``T_mesh_model`` in the mesh's (:meth:`model_to_mesh`); ``center_mesh`` (3,) the object's centre in
        the mesh frame (m). ``T_model_hand`` (N, 4, 4): where the loop placed the hand occluder (model
        frame); default: the estimate composed with the believed (nominal) camera-to-hand pose."""
        ids = np.asarray(ids, np.int64).reshape(-1)
        est = np.asarray(T_model_cam, np.float64).reshape(-1, 4, 4)
        if len(ids) == 0:
            empty = np.zeros(0)
            return PoseErrors(empty, empty, empty)
        T_model_mesh = np.linalg.inv(T_mesh_model)
        true_cam = T_model_mesh @ np.stack([self.T_mesh_cam[i] for i in ids])
        true_hand = T_model_mesh @ np.stack([self.T_mesh_hand[i] for i in ids])
        if T_model_hand is None:
            est_hand = est @ np.stack([self.T_cam_hand_believed[i] for i in ids])
        else:
            est_hand = np.asarray(T_model_hand, np.float64).reshape(-1, 4, 4)
        E = est @ np.linalg.inv(true_cam)
        c = T_model_mesh[:3, :3] @ np.asarray(center_mesh, np.float64) + T_model_mesh[:3, 3]
        translation = 1000.0 * np.linalg.norm(E[:, :3, :3] @ c + E[:, :3, 3] - c, axis=1)
        rotation = rotation_angle_deg(E[:, :3, :3])
        hand = 1000.0 * np.linalg.norm(est_hand[:, :3, 3] - true_hand[:, :3, 3], axis=1)
        return PoseErrors(translation, rotation, hand)

    def relative_errors(self, ids, T_model_cam, T_mesh_model, center_mesh=(0.0, 0.0, 0.0)) -> PoseErrors:
        """How consistently consecutive frames were placed (a relative pose error, as in the TUM RGB-D
        benchmark): for frames ``ids`` (N,) with estimates ``T_model_cam`` (N, 4, 4), the model's frame being
        ``T_mesh_model`` in the mesh's, the change of the pose error from each frame to the next,
        E_k inv(E_k-1) with E = T_est inv(T_true) (:meth:`errors`' E), measured as :meth:`errors` measures
        E at the object's centre ``center_mesh`` (3,; mesh frame, m). N - 1 rows, ``hand_mm`` zeros. A
        constant error (the model frame's own) cancels exactly."""
        ids = np.asarray(ids, np.int64).reshape(-1)
        est = np.asarray(T_model_cam, np.float64).reshape(-1, 4, 4)
        if len(ids) < 2:
            empty = np.zeros(0)
            return PoseErrors(empty, empty, empty)
        T_model_mesh = np.linalg.inv(T_mesh_model)
        E = est @ np.linalg.inv(T_model_mesh @ np.stack([self.T_mesh_cam[i] for i in ids]))
        step = E[1:] @ np.linalg.inv(E[:-1])
        c = T_model_mesh[:3, :3] @ np.asarray(center_mesh, np.float64) + T_model_mesh[:3, 3]
        translation = 1000.0 * np.linalg.norm(step[:, :3, :3] @ c + step[:, :3, 3] - c, axis=1)
        return PoseErrors(translation, rotation_angle_deg(step[:, :3, :3]), np.zeros(len(step)))

    def to_json(self) -> dict[str, Any]:
        d: dict[str, Any] = {name: [T.tolist() for T in getattr(self, name)] for name in _POSE_FIELDS}
        d["object_pixels"] = list(self.object_pixels)
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> FrameTruthLog:
        T_mesh_cam, T_mesh_hand, T_cam_hand = ([np.asarray(T, np.float64) for T in d[name]] for name in _POSE_FIELDS)
        pixels = [int(c) for c in d.get("object_pixels", [-1] * len(T_mesh_cam))]
        return cls(T_mesh_cam, T_mesh_hand, T_cam_hand, pixels)


_POSE_FIELDS = ("T_mesh_cam", "T_mesh_hand", "T_cam_hand_believed")
