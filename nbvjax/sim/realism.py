"""The simulator's realism model: what the real robot and sensor do that the planner does not model.

``Realism`` configures it (``Realism.ideal()``: every effect off, today's simulator bit for bit;
``Realism.realistic()``: the magnitudes below); the functions draw one scan's errors from a numpy
Generator and apply them. With an effect off a function returns its input unchanged (the very object
where documented) and draws no random numbers, so the caller's RNG stream is untouched.

Frames and units: world = robot base (z up), metres, radians; ``T_a_b`` maps frame-b points into frame a.

Kinematic error (the WAM's cable stretch; shared/facts.md "Kinematic and tracking error"). Convention:
the robot *commands and reads* joint values q in encoder space; the physical joints sit at

    q_true = q + joint_offsets        (``true_joints``)

with ``joint_offsets`` constant over a scan (``sample_kinematic_error``). The controller servos the
encoder readings to the command, so commanding q puts the arm at ``true_joints(error, q)``, and the
encoders then report ``joint_readings(realism, q_true, rng, error=error)`` = q_true - joint_offsets +
per-frame jitter, i.e. the command plus jitter. The planner and the scan's bookkeeping use nominal
forward kinematics of the readings; the renderer must use the true joints. Offsets are drawn for the
arm joints and the pan-tilt joints (the camera's pose error); the hand's finger joints get none.

Calibration of ``Realism.realistic().arm_joint_offset_sigma_rad`` = 0.0185 rad (1.06 deg) per arm
joint: the position error of ``bhand_grasp`` (nominal FK of the readings vs FK of the true joints,
jitter off) over 20,000 configurations, half ``wam_default_configuration`` + U(-0.5, 0.5) rad per arm
joint, half uniform over the middle half of each arm joint's range (fingers open, pan-tilt at its
default), one offset draw each: median 1.49 cm, p95 3.4 cm (near the default: median 1.33 cm, p95
2.9 cm; mid-range: median 1.67 cm, p95 3.8 cm). The error is linear in the sigma (median ~0.81 m/rad
times the sigma) over this range.

In-hand slip and settling:

* ``sample_slip``: S with T_hand_obj_true = T_hand_obj_planned @ S: a rigid perturbation expressed in
  the planned object frame (rotation about the object's origin, translation along its axes), per axis
  N(0, slip_translation_sigma_m^2) and rotation vector N(0, slip_rotation_sigma_rad^2 I). Isotropic, so
  the same distribution whichever way the object frame is turned in the hand.
* ``sample_settle``: a planar D (rotation by a yaw about z, translation in x, y) applied with
  ``apply_planar`` to the resting pose where the object is put down.

There is no perception error to sample: the scan perceives the object's first resting pose itself, from
its looks at the table (``nbvjax.scan.looks.object_frame``), so the camera's error and the sensor's
artefacts reach it as they would on a real robot.

``apply_planar(D, T_world_obj)`` moves the object by D in a frame at its origin with axes parallel to
the world's (z up): rotation about the vertical through the object's origin, then the shift in world x, y.

Depth artefacts (``apply_depth_artifacts``; ``render.artifacts``): flying pixels at depth edges, then
disparity quantisation, then random dropout, each drawing only when on.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields

import numpy as np

from nbvjax._checks import check_rigid, require
from nbvjax.robots import WAM_ARM_JOINTS
from nbvjax.sensor import DepthSensor
from nbvjax.sim.render.artifacts import check_depth, dropout, flying_pixels, quantise_disparity

__all__ = [
    "CAMERA_JOINTS",
    "RETIRED_FIELDS",
    "KinematicError",
    "Realism",
    "apply_depth_artifacts",
    "apply_planar",
    "joint_readings",
    "sample_kinematic_error",
    "sample_settle",
    "sample_slip",
    "true_joints",
]

CAMERA_JOINTS = ("ptu_pan", "ptu_tilt")  # the bundled rig's pan-tilt joints

_MAX_SIGMA_RAD = 0.5  # larger rotation sigmas are taken for a degrees/radians mix-up
_MAX_SIGMA_M = 0.1  # larger translation sigmas are taken for a millimetres/metres mix-up
_FRACTIONS = ("flying_pixel_fraction", "dropout_fraction")


RETIRED_FIELDS = frozenset({"rest_estimate_translation_sigma_m", "rest_estimate_yaw_sigma_rad"})
"""Realism fields of saved scans that are read and dropped (``Realism.from_json``)."""


@dataclass(frozen=True)
class Realism:
    """What the simulated robot and sensor do beyond the planner's model (frozen, hashable; 0 = off).

    Attributes (standard deviations unless named otherwise):
        arm_joint_offset_sigma_rad: per-scan constant offset of each arm joint (true - read), rad.
        camera_joint_offset_sigma_rad: the same for the pan-tilt joints (the camera's pose error), rad.
        joint_reading_jitter_rad: per-frame noise of the arm and pan-tilt readings, rad.
        slip_translation_sigma_m: in-hand slip per object-frame axis, m.
        slip_rotation_sigma_rad: in-hand slip, per component of the rotation vector, rad.
        settle_translation_sigma_m: settling on the table per world x and y, m.
        settle_yaw_sigma_rad: settling on the table about the vertical, rad.
        disparity_step_px: disparity quantisation step, px (1/8 for PrimeSense); 0: no quantisation.
        flying_pixel_fraction: fraction of depth-edge pixels that report a depth between the two sides.
        dropout_fraction: fraction of pixels that randomly return nothing.

    Rotation sigmas must be <= 0.5 rad and translation sigmas <= 0.1 m (larger ones are unit mix-ups);
    fractions in [0, 1]; ``disparity_step_px`` in [0, 1]. ValueError naming the field otherwise.
    """

    arm_joint_offset_sigma_rad: float = 0.0
    camera_joint_offset_sigma_rad: float = 0.0
    joint_reading_jitter_rad: float = 0.0
    slip_translation_sigma_m: float = 0.0
    slip_rotation_sigma_rad: float = 0.0
    settle_translation_sigma_m: float = 0.0
    settle_yaw_sigma_rad: float = 0.0
    disparity_step_px: float = 0.0
    flying_pixel_fraction: float = 0.0
    dropout_fraction: float = 0.0

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            require(
                isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_)),
                f"Realism.{f.name} must be a real number, got {value!r}",
            )
            value = float(value)
            require(math.isfinite(value) and value >= 0, f"Realism.{f.name} must be finite and >= 0, got {value}")
            if f.name.endswith("_rad"):
                limit = _MAX_SIGMA_RAD
            elif f.name.endswith("_m"):
                limit = _MAX_SIGMA_M
            else:  # fractions and the disparity step (px)
                limit = 1.0
            require(value <= limit, f"Realism.{f.name} must be <= {limit}, got {value}")
            object.__setattr__(self, f.name, value)

    @classmethod
    def ideal(cls) -> Realism:
        """Every effect off: the simulator as the planner models it."""
        return cls()

    @classmethod
    def realistic(cls, **overrides) -> Realism:
        """A real WAM + BarrettHand + PrimeSense rig (shared/facts.md); ``overrides`` replace fields."""
        base = cls(
            arm_joint_offset_sigma_rad=0.0185,  # hand error median 1.5 cm, p95 3.4 cm (module docstring)
            camera_joint_offset_sigma_rad=0.002,  # 1.4 mm at the object, 0.7 m away
            joint_reading_jitter_rad=0.0005,
            slip_translation_sigma_m=0.003,  # |t| median 4.6 mm, p95 8.4 mm
            slip_rotation_sigma_rad=math.radians(2.0),  # angle median 3.1 deg, p95 5.6 deg
            settle_translation_sigma_m=0.003,
            settle_yaw_sigma_rad=math.radians(2.0),
            disparity_step_px=0.125,
            flying_pixel_fraction=0.25,
            dropout_fraction=0.005,
        )
        return dataclasses.replace(base, **overrides)

    @property
    def is_ideal(self) -> bool:
        """True when every effect is off."""
        return all(getattr(self, f.name) == 0.0 for f in fields(self))

    @property
    def kinematic_error(self) -> bool:
        """True when joint offsets or reading jitter are on."""
        return (
            self.arm_joint_offset_sigma_rad > 0
            or self.camera_joint_offset_sigma_rad > 0
            or self.joint_reading_jitter_rad > 0
        )

    @property
    def depth_artifacts(self) -> bool:
        """True when any depth artefact is on."""
        return self.disparity_step_px > 0 or self.flying_pixel_fraction > 0 or self.dropout_fraction > 0

    def to_json(self) -> dict[str, float]:
        """A plain JSON dict {field: value}."""
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_json(cls, data: Mapping) -> Realism:
        """The inverse of ``to_json``. Missing fields take their defaults (off); unknown keys raise, except
        ``RETIRED_FIELDS`` (saved before the scan perceived its object frame itself), which are read and
        dropped: they configured the simulated perception the scan no longer asks for."""
        require(isinstance(data, Mapping), f"Realism JSON must be a dict, got {type(data).__name__}")
        data = {k: v for k, v in data.items() if k not in RETIRED_FIELDS}
        known = {f.name for f in fields(cls)}
        unknown = sorted(str(k) for k in data if k not in known)
        require(not unknown, f"Realism JSON has unknown fields {unknown}; known: {sorted(known)}")
        return cls(**data)


# --- kinematic error -------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class KinematicError:
    """One scan's kinematic error, in the robot's joint order (``robot.joint_names``).

    Attributes:
        joint_offsets: (dof,) float64 rad, q_true - q_read per joint; 0 for the hand's finger joints.
        jittered: (dof,) bool, the joints whose readings carry per-frame jitter (arm and pan-tilt).
    Both are read-only.
    """

    joint_offsets: np.ndarray
    jittered: np.ndarray

    def __post_init__(self):
        offsets = np.array(self.joint_offsets, dtype=np.float64)
        jittered = np.array(self.jittered, dtype=bool)
        require(
            offsets.ndim == 1 and np.all(np.isfinite(offsets)),
            f"joint_offsets must be a finite (dof,) vector, got shape {offsets.shape}",
        )
        require(jittered.shape == offsets.shape, f"jittered must have shape {offsets.shape}, got {jittered.shape}")
        offsets.flags.writeable = jittered.flags.writeable = False
        object.__setattr__(self, "joint_offsets", offsets)
        object.__setattr__(self, "jittered", jittered)

    @classmethod
    def zero(cls, dof: int) -> KinematicError:
        """No offsets and no jitter on ``dof`` joints."""
        return cls(np.zeros(dof), np.zeros(dof, bool))

    @property
    def is_zero(self) -> bool:
        return not np.any(self.joint_offsets)

    def to_json(self) -> dict[str, list]:
        return {"joint_offsets": self.joint_offsets.tolist(), "jittered": self.jittered.tolist()}

    @classmethod
    def from_json(cls, data: Mapping) -> KinematicError:
        require(
            isinstance(data, Mapping) and set(data) == {"joint_offsets", "jittered"},
            "KinematicError JSON must be a dict with joint_offsets and jittered",
        )
        return cls(np.asarray(data["joint_offsets"], np.float64), np.asarray(data["jittered"], bool))


def _joint_indices(robot, names, what: str) -> np.ndarray:
    missing = [n for n in names if n not in robot.joint_names]
    require(not missing, f"robot has no {what} joints {missing}; pass them with the {what}_joints argument")
    return np.array([robot.joint_names.index(n) for n in names], np.int64)


def sample_kinematic_error(
    realism: Realism,
    robot,
    rng,
    *,
    arm_joints: tuple[str, ...] = WAM_ARM_JOINTS,
    camera_joints: tuple[str, ...] = CAMERA_JOINTS,
) -> KinematicError:
    """One scan's joint offsets: N(0, arm_joint_offset_sigma_rad^2) per arm joint and
    N(0, camera_joint_offset_sigma_rad^2) per pan-tilt joint, 0 elsewhere (the fingers).

    ``robot``: an ``nbvjax.kinematics.Robot`` or a ``RobotRig``. Draws: ``rng.standard_normal(len(arm_joints))``
    when the arm sigma is > 0, then ``rng.standard_normal(len(camera_joints))`` when the camera sigma is
    > 0. With every kinematic effect off: ``KinematicError.zero`` and no draws (joint names unchecked).
    """
    require(isinstance(realism, Realism), f"realism must be a Realism, got {type(realism).__name__}")
    robot = getattr(robot, "robot", robot)  # a RobotRig carries its Robot
    require(hasattr(robot, "joint_names"), f"robot must be an nbvjax Robot or RobotRig, got {type(robot).__name__}")
    dof = len(robot.joint_names)
    if not realism.kinematic_error:
        return KinematicError.zero(dof)
    arm = _joint_indices(robot, arm_joints, "arm")
    cam = _joint_indices(robot, camera_joints, "camera")
    offsets = np.zeros(dof)
    jittered = np.zeros(dof, bool)
    jittered[arm] = jittered[cam] = True
    for idx, sigma in ((arm, realism.arm_joint_offset_sigma_rad), (cam, realism.camera_joint_offset_sigma_rad)):
        if sigma > 0:
            offsets[idx] = sigma * _rng(rng).standard_normal(len(idx))
    return KinematicError(offsets, jittered)


def _check_q(q, dof: int, name: str) -> np.ndarray:
    arr = np.asarray(q)
    require(np.issubdtype(arr.dtype, np.floating), f"{name} must be floating (rad), got dtype {arr.dtype}")
    require(
        arr.ndim in (1, 2) and arr.shape[-1] == dof, f"{name} must have shape ({dof},) or (N, {dof}), got {arr.shape}"
    )
    return arr


def true_joints(error: KinematicError, q):
    """The physical joint angles (rad) when the robot is commanded (or reads) ``q`` ((dof,) or (N, dof)):
    q + error.joint_offsets, float64; ``q`` itself (the very object) when the offsets are all zero."""
    require(isinstance(error, KinematicError), f"error must be a KinematicError, got {type(error).__name__}")
    arr = _check_q(q, error.joint_offsets.shape[0], "q")
    if error.is_zero:
        return q
    return arr.astype(np.float64) + error.joint_offsets


def joint_readings(realism: Realism, q_true, rng, *, error: KinematicError):
    """What the encoders report (rad) with the physical joints at ``q_true`` ((dof,) or (N, dof), one
    row per frame): q_true - error.joint_offsets + N(0, joint_reading_jitter_rad^2) on the jittered joints.

    Draws (jitter > 0 only): ``rng.standard_normal(q_true.shape[:-1] + (n_jittered,))``. Returns float64;
    ``q_true`` itself (the very object) with zero offsets and no jitter.
    """
    require(isinstance(realism, Realism), f"realism must be a Realism, got {type(realism).__name__}")
    require(isinstance(error, KinematicError), f"error must be a KinematicError, got {type(error).__name__}")
    arr = _check_q(q_true, error.joint_offsets.shape[0], "q_true")
    sigma = realism.joint_reading_jitter_rad
    jitter = sigma > 0 and bool(np.any(error.jittered))
    if error.is_zero and not jitter:
        return q_true
    q = arr.astype(np.float64) - error.joint_offsets
    if jitter:
        idx = np.flatnonzero(error.jittered)
        q[..., idx] += sigma * _rng(rng).standard_normal(q.shape[:-1] + (idx.size,))
    return q


# --- rigid and planar perturbations ---------------------------------------------------------------


def _rng(rng) -> np.random.Generator:
    require(isinstance(rng, np.random.Generator), f"rng must be a numpy Generator, got {type(rng).__name__}")
    return rng


def _so3_exp(omega: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) float64 of the rotation vector ``omega`` (rad), by Rodrigues' formula."""
    theta = float(np.linalg.norm(omega))
    K = np.array([[0.0, -omega[2], omega[1]], [omega[2], 0.0, -omega[0]], [-omega[1], omega[0], 0.0]])
    if theta < 1e-8:  # second-order series: exact to float64 rounding here
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + (math.sin(theta) / theta) * K + ((1.0 - math.cos(theta)) / theta**2) * (K @ K)


def _planar(x: float, y: float, yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = x, y
    return T


def _sample_planar(translation_sigma: float, yaw_sigma: float, rng) -> np.ndarray:
    xy = translation_sigma * _rng(rng).standard_normal(2) if translation_sigma > 0 else np.zeros(2)
    yaw = yaw_sigma * float(_rng(rng).standard_normal()) if yaw_sigma > 0 else 0.0
    return _planar(float(xy[0]), float(xy[1]), yaw)


def sample_slip(realism: Realism, rng) -> np.ndarray:
    """In-hand slip S (4, 4) float64: T_hand_obj_true = T_hand_obj_planned @ S (object frame).

    Translation N(0, slip_translation_sigma_m^2 I3) m, rotation exp of N(0, slip_rotation_sigma_rad^2 I3).
    Draws: ``rng.standard_normal(3)`` (translation) if its sigma > 0, then ``rng.standard_normal(3)``
    (rotation) if its sigma > 0. The identity and no draws when both are 0.
    """
    require(isinstance(realism, Realism), f"realism must be a Realism, got {type(realism).__name__}")
    S = np.eye(4)
    if realism.slip_translation_sigma_m > 0:
        S[:3, 3] = realism.slip_translation_sigma_m * _rng(rng).standard_normal(3)
    if realism.slip_rotation_sigma_rad > 0:
        S[:3, :3] = _so3_exp(realism.slip_rotation_sigma_rad * _rng(rng).standard_normal(3))
    return S


def sample_settle(realism: Realism, rng) -> np.ndarray:
    """How a put-down object settles: planar D (4, 4) float64 (yaw about z, shift in x, y), applied as
    ``apply_planar(D, T_world_obj_planned)``. Draws: ``rng.standard_normal(2)`` (x, y) if
    settle_translation_sigma_m > 0, then ``rng.standard_normal()`` (yaw) if settle_yaw_sigma_rad > 0."""
    require(isinstance(realism, Realism), f"realism must be a Realism, got {type(realism).__name__}")
    return _sample_planar(realism.settle_translation_sigma_m, realism.settle_yaw_sigma_rad, rng)


def apply_planar(delta, T_world_obj) -> np.ndarray:
    """``T_world_obj`` moved by the planar ``delta`` in a frame at the object's origin with world axes:
    Tr(p) delta Tr(-p) T_world_obj, p the object's position (yaw about the vertical through p, then the
    shift in world x, y; height unchanged). float64 (4, 4)."""
    D = np.asarray(check_rigid(delta, "delta").as_matrix(), np.float64)
    require(
        np.allclose(D[2], [0, 0, 1, 0], atol=1e-9) and np.allclose(D[:2, 2], 0, atol=1e-9),
        "delta must be planar: a rotation about z and a translation in x, y",
    )
    T = np.asarray(check_rigid(T_world_obj, "T_world_obj").as_matrix(), np.float64)
    p = T[:3, 3]
    out = T.copy()
    out[:3, :3] = D[:3, :3] @ T[:3, :3]
    out[:3, 3] = p + D[:3, 3]
    return out


# --- depth artefacts -------------------------------------------------------------------------------


def apply_depth_artifacts(depth: np.ndarray, sensor: DepthSensor, realism: Realism, rng) -> np.ndarray:
    """A rendered z-depth image (H, W) (m, 0 = no return) with the artefacts of ``realism``: flying pixels
    (edges from ``sensor.discontinuity_jump``), then disparity quantisation (focal ``sensor.intrinsics.fx``
    px, baseline ``sensor.baseline`` m), then dropout; see ``render.artifacts`` for each one's draws.

    Returns float32, 0 where the input was 0; ``depth`` itself (no draws) when all three are off.
    """
    check_depth(depth)
    require(isinstance(sensor, DepthSensor), f"sensor must be a DepthSensor, got {type(sensor).__name__}")
    require(isinstance(realism, Realism), f"realism must be a Realism, got {type(realism).__name__}")
    if not realism.depth_artifacts:
        return depth
    out = flying_pixels(depth, realism.flying_pixel_fraction, float(sensor.discontinuity_jump), rng)
    out = quantise_disparity(out, float(sensor.intrinsics.fx), float(sensor.baseline), realism.disparity_step_px)
    out = dropout(out, realism.dropout_fraction, rng)
    return np.asarray(out, np.float32)
