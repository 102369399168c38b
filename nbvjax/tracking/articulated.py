"""Articulated tracking: the arm's joint-angle offsets and the object's pose in the hand, estimated from the
frames that registration has placed (paper Sec. II: its tracker, ref. [6], estimated the WAM's joint-angle
offsets from the depth images in the same way).

A cable-driven arm's error is not noise: every joint sits a nearly constant angle away from what its encoder
reads, so the error of the camera relative to the hand changes with the configuration, by centimetres over a
single move. Frame-to-model registration measures a frame's pose only where the frame overlaps the model;
between such frames the robot needs a prediction much better than nominal kinematics. The model is

    T_obj_cam(q) = (T_world_hand(q + S d) H_g)^-1 T_world_cam(q + S d),   H_g = Hbar_g exp(xi_g),

with ``d`` the offsets of the joints that move the hand or the camera (``S`` puts them into q), and ``H_g``
the object in the hand during grasp g: ``Hbar_g`` as the robot planned or believed it, ``xi_g`` (6,) its
correction (translation, rotation vector in the object frame). :func:`fit_calibration` finds ``d`` and every
``xi_g`` by Gauss-Newton on the registered poses, maximum a posteriori (Gaussian priors: zero offsets, the
believed grasps) with Huber weights (a registration that converged to a wrong pose loses its pull); the
inverse of the normal matrix is the estimate's covariance, from which :func:`predict_poses` gives every
predicted pose's spread (plus the encoders' per-frame jitter). The scan uses the spread as the registration's
prior and to decide whether a frame that could not be registered may be fused at its prediction.

Two kinds of measurement enter the fit:

* registered object poses (:func:`add_measurements`) at the frame's joint readings, or, for a frame whose
  joints the robot's own registration measured (``nbvjax.tracking.arm``; ``tracked``), at those joints, which
  already hold the offsets and the frame's jitter (such a row informs the grasp only). Each is whitened by its
  own ``whitening`` (:func:`registration_information`): a registration measures a direction of motion about
  as well as the floor ``measurement_*_sigma`` where its data sees that direction, and not at all where it
  cannot (a box face seen square on does not see the object slide along it; a cylinder's turn about its axis
  is invisible), so what the frame could not see stays with the arm's model and the other frames;
* measured joints (:func:`add_joint_measurements`): z = q_measured - q_read = d - jitter, Gaussian with the
  registration's covariance plus the jitter's, kept as their summed information (the model is linear in d).

The very first frame of a scan, fused at its prediction, defines the model's object frame; it enters as a
measurement with a large ``weight`` (``DEFINING_WEIGHT``), which fixes the gauge (the model frame) of the
first grasp's correction, so that the first grasp's frames are placed by the arm in that frame and do not
drift with a young model. It enters at the frame's joint readings (untracked): see ``nbvjax.scan.tracked``.

Frames: world = robot base (the URDF root), object = the model's frame, OpenCV camera; metres, radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import NamedTuple

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np

from nbvjax._checks import check_rigid, require
from nbvjax.kinematics import Robot
from nbvjax.kinematics.fk import fk_se3

__all__ = [
    "DEFAULT_ARM_ERROR",
    "DEFINING_WEIGHT",
    "ArmCalibration",
    "ArmErrorModel",
    "PosePrediction",
    "add_grasp",
    "add_joint_measurements",
    "add_measurements",
    "blend_information",
    "commanded_joints",
    "corrected_joints",
    "fit_calibration",
    "new_calibration",
    "predict_poses",
    "registration_information",
]


@dataclass(frozen=True)
class ArmErrorModel:
    """What the robot knows of its own errors (standard deviations; a real robot sets them from its calibration).

    Attributes:
        joint_offset_sigma: prior spread of each estimated joint's offset, rad (the simulated WAM's
            ``Realism.realistic`` draws 0.0185 rad).
        grasp_translation_sigma, grasp_rotation_sigma: prior spread of the object in the hand about the
            grasp as planned, per axis, m and rad (slip, and where the object stood when it was picked up).
        measurement_translation_sigma, measurement_rotation_sigma: a registered pose's error, per axis, m
            and rad, including the encoders' jitter at that frame.
        reading_jitter: the encoders' per-frame noise, rad per joint (added to every prediction's spread).
        joint_memory: the joint measurements are remembered with exponential forgetting over about this many
            frames: their errors are not independent (the same links seen the same way) and the offsets model
            is only locally right (link stretch changes with the configuration), so the most recent
            configurations speak for the offsets, not every frame of the scan.
        huber: Huber threshold on a measurement's whitened residual norm.
        max_measurements: registered poses kept per grasp (evenly thinned beyond it; the first kept).
        iterations: Gauss-Newton iterations per fit.
        hand_link, camera_link: the links whose poses the model composes (the grasp frame and the link that
            carries the camera).
        camera_offset: the camera's optical frame (OpenCV) in ``camera_link``'s frame, T_link_cam as a 4x4
            row-major nested tuple (a list is taken); None: the identity (the link is the optical frame, as
            the bundled WAM's ``camera_optical_frame``). A fixed camera is the robot's root link with its
            T_world_cam (``nbvjax.scan.robot_links.ScanRobot`` gives both for any robot).
    """

    joint_offset_sigma: float = 0.02
    grasp_translation_sigma: float = 0.015
    grasp_rotation_sigma: float = math.radians(8.0)
    measurement_translation_sigma: float = 0.0015
    measurement_rotation_sigma: float = 0.0025
    reading_jitter: float = 0.0005
    joint_memory: float = 3.0
    huber: float = 3.0
    max_measurements: int = 48
    iterations: int = 6
    hand_link: str = "bhand_grasp"
    camera_link: str = "camera_optical_frame"
    camera_offset: tuple[tuple[float, ...], ...] | None = None

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "camera_offset":
                if value is not None:
                    check_rigid(value, "ArmErrorModel.camera_offset", batch_ndim=0)
                    rows = tuple(tuple(float(x) for x in row) for row in np.asarray(value, np.float64))
                    object.__setattr__(self, f.name, rows)
            elif f.name.endswith("_link"):
                require(isinstance(value, str) and value, f"ArmErrorModel.{f.name} must be a link name, got {value!r}")
            elif f.name in ("max_measurements", "iterations"):
                require(
                    isinstance(value, int) and not isinstance(value, bool) and value >= 1,
                    f"ArmErrorModel.{f.name} must be a positive int, got {value!r}",
                )
            else:
                require(
                    isinstance(value, (int, float)) and math.isfinite(value) and value > 0,
                    f"ArmErrorModel.{f.name} must be positive and finite, got {value!r}",
                )

    @property
    def T_link_cam(self) -> np.ndarray:
        """``camera_offset`` as a (4, 4) float64 array (the identity for None)."""
        return np.eye(4) if self.camera_offset is None else np.array(self.camera_offset, np.float64)


DEFAULT_ARM_ERROR = ArmErrorModel()

DEFINING_WEIGHT = 400.0
"""Information multiplier of the measurement that defines the model frame (its sigmas / 20)."""

PIXEL_CORRELATION = 64.0
"""A registration's data information (``Registration.information``) counts every pixel as independent; its
errors are not (the model's surface errors are smooth over patches of about 8 x 8 samples), so
:func:`registration_information` divides it by this many."""


def floor_whitening(model: ArmErrorModel) -> np.ndarray:
    """diag(1 / measurement sigmas) (6, 6): the whitening of a pose measurement known in every direction."""
    return np.diag(1.0 / _sigmas_vector(model))


def registration_information(information, model: ArmErrorModel, correlation: float = PIXEL_CORRELATION) -> np.ndarray:
    """The whitening W (..., 6, 6) (W^T W the information) of registered poses as measurements for the fit,
    from their data ``information`` (..., 6, 6; ``Registration.information``: object-frame motion about its
    origin, translation m, rotation rad). Its covariance is the floor's (``model.measurement_*_sigma``: the
    model's own errors) plus the data's, inflated by ``correlation``: C = F^-1 + correlation I_data^-1, so
    a direction the data sees well is known to the floor and one it cannot see not at all. In the floor's
    whitened coordinates S = F^-1/2 I_data F^-1/2 / correlation = V diag(mu) V^T, W = diag(sqrt(mu / (1 + mu)))
    V^T F^1/2 (defined where I_data is singular)."""
    info = np.asarray(information, np.float64)
    require(info.shape[-2:] == (6, 6), f"information must be (..., 6, 6), got {info.shape}")
    require(bool(np.all(np.isfinite(info))), "information must be finite")
    require(correlation > 0, f"correlation must be positive, got {correlation}")
    f = 1.0 / _sigmas_vector(model)  # F^1/2
    S = info / (f[:, None] * f[None, :]) / correlation
    mu, V = np.linalg.eigh(0.5 * (S + np.swapaxes(S, -1, -2)))
    mu = np.maximum(mu, 0.0)
    return np.sqrt(mu / (1.0 + mu))[..., :, None] * np.swapaxes(V, -1, -2) * f


def blend_information(T_predicted, T_registered, covariance_predicted, information_registered) -> np.ndarray:
    """The pose between a prediction (4, 4) of covariance P (6, 6) and a registration (4, 4) of information
    I (6, 6) (both for the left motion exp(xi) T of the object frame: translation m, rotation rad): a
    Kalman update T = exp(K log(T_reg T_pred^-1)) T_pred with K = (1 + P I)^-1 P I, which keeps the
    prediction in the directions the registration does not see (I singular there)."""
    T_p, T_r = np.asarray(T_predicted, np.float64), np.asarray(T_registered, np.float64)
    P, I6 = np.asarray(covariance_predicted, np.float64), np.asarray(information_registered, np.float64)
    step = np.asarray(jaxlie.SE3.from_matrix(jnp.asarray(T_r @ np.linalg.inv(T_p), jnp.float32)).log(), np.float64)
    PI = P @ I6
    step = np.linalg.solve(np.eye(6) + PI, PI @ step)
    return np.asarray(jaxlie.SE3.exp(jnp.asarray(step)).as_matrix(), np.float64) @ T_p


@dataclass(frozen=True, eq=False)
class ArmCalibration:
    """One scan's estimate (numpy, float64; replace-only, see the module functions).

    Attributes:
        joints: the estimated joints (names, ``robot.joint_names`` order).
        offsets: (J,) rad, their estimated offsets (true = read + offset).
        grasps: (G, 4, 4) the believed grasps Hbar_g (object in the hand frame).
        corrections: (G, 6) their corrections xi_g (translation m, rotation vector rad; object frame).
        covariance: (J + 6 G, J + 6 G) of (offsets, corrections) after the last fit.
        q: (M, dof) rad, the joint readings of the registered frames; T_obj_cam: (M, 4, 4) their poses;
        grasp: (M,) int, the grasp each was taken in.
        model: the ``ArmErrorModel``.
        weight: (M,) information multiplier of each pose measurement (1; ``DEFINING_WEIGHT`` for the first).
        tracked: (M,) bool, the row's ``q`` are measured joints (offsets and jitter included), not readings.
        whitening: (M, 6, 6) each pose measurement's whitening (``registration_information``; the floor
            ``floor_whitening`` where the measurement's own information is not known).
        joint_information: (J, J) summed information of the joint measurements (rad^-2).
        joint_vector: (J,) the information-weighted sum of their z = q_measured - q_read.
    """

    joints: tuple[str, ...]
    offsets: np.ndarray
    grasps: np.ndarray
    corrections: np.ndarray
    covariance: np.ndarray
    q: np.ndarray
    T_obj_cam: np.ndarray
    grasp: np.ndarray
    model: ArmErrorModel = field(default=DEFAULT_ARM_ERROR)
    weight: np.ndarray = field(default_factory=lambda: np.zeros(0))
    tracked: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    whitening: np.ndarray = field(default_factory=lambda: np.zeros((0, 6, 6)))
    joint_information: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    joint_vector: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self):
        J, M = len(self.joints), len(self.q)
        if len(self.weight) != M:
            object.__setattr__(self, "weight", np.ones(M))
        if len(self.tracked) != M:
            object.__setattr__(self, "tracked", np.zeros(M, bool))
        if self.whitening.shape != (M, 6, 6):
            object.__setattr__(self, "whitening", np.broadcast_to(floor_whitening(self.model), (M, 6, 6)).copy())
        if self.joint_information.shape != (J, J):
            object.__setattr__(self, "joint_information", np.zeros((J, J)))
        if self.joint_vector.shape != (J,):
            object.__setattr__(self, "joint_vector", np.zeros(J))

    @property
    def num_grasps(self) -> int:
        return int(self.grasps.shape[0])

    def hand_from_object(self, g: int = -1) -> np.ndarray:
        """The estimated object in the hand during grasp ``g`` (default the latest), T_hand_obj (4, 4)."""
        g = g % self.num_grasps
        return self.grasps[g] @ np.asarray(jaxlie.SE3.exp(jnp.asarray(self.corrections[g])).as_matrix(), np.float64)

    def to_json(self) -> dict:
        """Plain JSON: every array as nested lists (float64 round-trips exactly)."""
        keys = (
            "offsets",
            "grasps",
            "corrections",
            "covariance",
            "q",
            "T_obj_cam",
            "weight",
            "joint_vector",
            "whitening",
        )
        d = {k: getattr(self, k).tolist() for k in keys}
        d["joint_information"] = self.joint_information.tolist()
        d["grasp"] = self.grasp.tolist()
        d["tracked"] = self.tracked.tolist()
        d["dof"] = int(self.q.shape[1])
        d["joints"] = list(self.joints)
        d["model"] = {f.name: getattr(self.model, f.name) for f in fields(self.model)}
        return d

    @classmethod
    def from_json(cls, d: dict) -> ArmCalibration:
        require(isinstance(d, dict) and "offsets" in d, "ArmCalibration JSON must be a dict from to_json")
        dof = int(d["dof"])
        J = len(d["joints"])
        extra = {}
        if "weight" in d:  # written before joint measurements existed: no such rows
            extra = dict(
                weight=np.asarray(d["weight"], np.float64),
                tracked=np.asarray(d["tracked"], bool),
                joint_information=np.asarray(d["joint_information"], np.float64).reshape(J, J),
                joint_vector=np.asarray(d["joint_vector"], np.float64),
            )
        if "whitening" in d:  # written before measurements had their own information: the floor's
            extra["whitening"] = np.asarray(d["whitening"], np.float64).reshape(-1, 6, 6)
        return cls(
            tuple(d["joints"]),
            np.asarray(d["offsets"], np.float64),
            np.asarray(d["grasps"], np.float64).reshape(-1, 4, 4),
            np.asarray(d["corrections"], np.float64).reshape(-1, 6),
            np.asarray(d["covariance"], np.float64),
            np.asarray(d["q"], np.float64).reshape(-1, dof),
            np.asarray(d["T_obj_cam"], np.float64).reshape(-1, 4, 4),
            np.asarray(d["grasp"], np.int64),
            ArmErrorModel(**d["model"]),
            **extra,
        )


class PosePrediction(NamedTuple):
    """Predicted ``T_obj_cam`` (N, 4, 4) float64, their ``covariance`` (N, 6, 6) for the left motion
    exp(xi) T_obj_cam (translation m at the object frame's origin, rotation rad) and their spread ``sigma``
    (N, 2): the largest per-axis standard deviation of the translation and of the rotation."""

    T_obj_cam: np.ndarray
    sigma: np.ndarray
    covariance: np.ndarray


def _joint_indices(robot: Robot, names) -> np.ndarray:
    return np.array([robot.joint_index(n) for n in names], np.int64)


def new_calibration(robot: Robot, T_hand_obj, model: ArmErrorModel = DEFAULT_ARM_ERROR, joints=None) -> ArmCalibration:
    """A scan's first estimate: zero offsets, one grasp ``T_hand_obj`` (4, 4) as believed, no measurement.
    ``joints``: the joints to estimate (default: every joint that moves ``model.hand_link`` or
    ``model.camera_link``)."""
    require(isinstance(robot, Robot), f"robot must be an nbvjax Robot, got {type(robot).__name__}")
    require(isinstance(model, ArmErrorModel), f"model must be an ArmErrorModel, got {type(model).__name__}")
    if joints is None:
        used = set(robot.chain_joints(model.hand_link)) | set(robot.chain_joints(model.camera_link))
        joints = tuple(n for n in robot.joint_names if n in used)
    joints = tuple(joints)
    _joint_indices(robot, joints)  # unknown names raise, naming the robot's joints
    J = len(joints)
    cov = np.diag(np.full(J, model.joint_offset_sigma**2))
    calib = ArmCalibration(
        joints,
        np.zeros(J),
        np.zeros((0, 4, 4)),
        np.zeros((0, 6)),
        cov,
        np.zeros((0, robot.num_joints)),
        np.zeros((0, 4, 4)),
        np.zeros(0, np.int64),
        model,
    )
    return add_grasp(calib, T_hand_obj)


def add_grasp(calib: ArmCalibration, T_hand_obj) -> ArmCalibration:
    """A new grasp, believed at ``T_hand_obj`` (4, 4), with its prior spread; later measurements belong to it."""
    H = np.asarray(T_hand_obj, np.float64)
    require(H.shape == (4, 4) and np.all(np.isfinite(H)), f"T_hand_obj must be a finite 4x4 pose, got {H.shape}")
    m = calib.model
    P = calib.covariance.shape[0]
    cov = np.zeros((P + 6, P + 6))
    cov[:P, :P] = calib.covariance
    cov[P:, P:] = np.diag([m.grasp_translation_sigma**2] * 3 + [m.grasp_rotation_sigma**2] * 3)
    return replace(
        calib,
        grasps=np.concatenate([calib.grasps, H[None]]),
        corrections=np.vstack([calib.corrections, np.zeros(6)]),
        covariance=cov,
    )


def add_measurements(
    calib: ArmCalibration,
    q,
    T_obj_cam,
    *,
    tracked: bool | np.ndarray = False,
    weight: float | np.ndarray = 1.0,
    whitening=None,
) -> ArmCalibration:
    """Registered poses ``T_obj_cam`` (N, 4, 4) at joints ``q`` (N, dof), taken in the latest grasp (not yet
    fitted: call :func:`fit_calibration`). ``tracked`` (bool or (N,)): ``q`` are measured joints, not readings;
    ``weight`` (> 0, or (N,)): information multiplier; ``whitening`` ((N, 6, 6), from
    :func:`registration_information`; default the floor's): what each measurement sees. Each grasp keeps at
    most ``model.max_measurements`` (evenly thinned; its first row always kept)."""
    q = np.asarray(q, np.float64).reshape(-1, calib.q.shape[1])
    T = np.asarray(T_obj_cam, np.float64).reshape(-1, 4, 4)
    require(len(q) == len(T), f"q and T_obj_cam must have as many rows, got {len(q)} and {len(T)}")
    require(bool(np.all(np.isfinite(q)) and np.all(np.isfinite(T))), "q and T_obj_cam must be finite")
    tracked = np.broadcast_to(np.asarray(tracked, bool), (len(q),))
    weight = np.broadcast_to(np.asarray(weight, np.float64), (len(q),))
    require(bool(np.all(np.isfinite(weight)) and np.all(weight > 0)), "weight must be positive and finite")
    if whitening is None:
        whitening = np.broadcast_to(floor_whitening(calib.model), (len(q), 6, 6))
    whitening = np.asarray(whitening, np.float64)
    require(whitening.shape == (len(q), 6, 6), f"whitening must be ({len(q)}, 6, 6), got {whitening.shape}")
    require(bool(np.all(np.isfinite(whitening))), "whitening must be finite")
    g = calib.num_grasps - 1
    qs, Ts = np.vstack([calib.q, q]), np.concatenate([calib.T_obj_cam, T])
    gs = np.concatenate([calib.grasp, np.full(len(q), g, np.int64)])
    ws, tr = np.concatenate([calib.weight, weight]), np.concatenate([calib.tracked, tracked])
    Ws = np.concatenate([calib.whitening, whitening])
    mine = np.flatnonzero(gs == g)
    if len(mine) > calib.model.max_measurements:
        keep = mine[np.unique(np.round(np.linspace(0, len(mine) - 1, calib.model.max_measurements)).astype(int))]
        rows = np.concatenate([np.flatnonzero(gs != g), keep])
        qs, Ts, gs, ws, tr, Ws = qs[rows], Ts[rows], gs[rows], ws[rows], tr[rows], Ws[rows]
    return replace(calib, q=qs, T_obj_cam=Ts, grasp=gs, weight=ws, tracked=tr, whitening=Ws)


def add_joint_measurements(robot: Robot, calib: ArmCalibration, q_read, q_measured, covariance) -> ArmCalibration:
    """Measured joints ``q_measured`` (N, dof) of frames read as ``q_read`` (N, dof), with the measurement's
    ``covariance`` (N, J, J) over ``calib.joints`` (rad^2): each adds z = q_measured - q_read with the
    information inv(covariance + jitter^2 I), what came before being forgotten by 1 / ``model.joint_memory``
    per measurement (not yet fitted: call :func:`fit_calibration`)."""
    dof = calib.q.shape[1]
    q_read = np.asarray(q_read, np.float64).reshape(-1, dof)
    q_measured = np.asarray(q_measured, np.float64).reshape(-1, dof)
    J = len(calib.joints)
    C = np.asarray(covariance, np.float64).reshape(-1, J, J)
    require(
        len(q_read) == len(q_measured) == len(C),
        f"q_read, q_measured and covariance must have as many rows, got {len(q_read)}, {len(q_measured)}, {len(C)}",
    )
    require(
        bool(np.all(np.isfinite(q_read)) and np.all(np.isfinite(q_measured)) and np.all(np.isfinite(C))),
        "q_read, q_measured and covariance must be finite",
    )
    idx = _joint_indices(robot, calib.joints)
    z = (q_measured - q_read)[:, idx]
    W = np.linalg.inv(C + calib.model.reading_jitter**2 * np.eye(J))
    keep = 1.0 - 1.0 / max(calib.model.joint_memory, 1.0)
    info, vector = calib.joint_information, calib.joint_vector
    for Wk, zk in zip(W, z):  # in order: the older, the more forgotten
        info, vector = keep * info + Wk, keep * vector + Wk @ zk
    return replace(calib, joint_information=info, joint_vector=vector)


# --- the model and its Jacobians (jitted) -----------------------------------------------------------
def _pose(robot, links, T_link_cam, joint_idx, q, offsets, Hbar, xi, use):
    """T_obj_cam (jaxlie.SE3) at readings q with the offsets (times ``use``: 0 where q are measured joints)
    and the corrected grasp; ``links`` (hand, camera link) and the camera in its link's frame."""
    poses = fk_se3(robot, q.at[joint_idx].add(offsets * use))
    hand = jaxlie.SE3(poses.wxyz_xyz[links[0]])
    cam = jaxlie.SE3(poses.wxyz_xyz[links[1]]) @ jaxlie.SE3.from_matrix(T_link_cam)
    T_world_obj = hand @ jaxlie.SE3.from_matrix(Hbar) @ jaxlie.SE3.exp(xi)
    return T_world_obj.inverse() @ cam


@jax.jit
def _residuals(robot, links, T_link_cam, joint_idx, q, offsets, Hbar, xi, use, T_ref):
    """Per row: r = log(T(q, offsets, xi) T_ref^-1) (6,) and its Jacobians wrt the offsets (6, J) and xi (6, 6)."""

    def r(offsets, xi, q, Hbar, use, T_ref):
        T = _pose(robot, links, T_link_cam, joint_idx, q, offsets, Hbar, xi, use)
        return (T @ jaxlie.SE3.from_matrix(T_ref).inverse()).log()

    jac = jax.jacfwd(r, argnums=(0, 1))
    res = jax.vmap(r, in_axes=(None, 0, 0, 0, 0, 0))(offsets, xi, q, Hbar, use, T_ref)
    Jd, Jx = jax.vmap(jac, in_axes=(None, 0, 0, 0, 0, 0))(offsets, xi, q, Hbar, use, T_ref)
    return res, Jd, Jx


@jax.jit
def _poses_at(robot, links, T_link_cam, joint_idx, q, offsets, Hbar, xi, use):
    return jax.vmap(lambda q, H, x, u: _pose(robot, links, T_link_cam, joint_idx, q, offsets, H, x, u).as_matrix())(
        q, Hbar, xi, use
    )


def _bucket(n: int) -> int:
    """Rows padded to a power of two (>= 8): few compiled shapes."""
    return max(8, 1 << (max(n, 1) - 1).bit_length())


def _model_args(robot: Robot, calib: ArmCalibration, q: np.ndarray, grasp: np.ndarray, use=None):
    """The jitted model's arguments for rows (q, grasp; ``use`` (rows,): 1 where q are readings, 0 where
    they are measured joints), padded to ``_bucket`` rows, and the padding."""
    use = np.ones(len(q)) if use is None else np.asarray(use, np.float64)
    pad = np.minimum(np.arange(_bucket(len(q))), len(q) - 1)
    links = (robot.link_index(calib.model.hand_link), robot.link_index(calib.model.camera_link))
    args = (
        robot,
        links,
        jnp.asarray(calib.model.T_link_cam, jnp.float32),
        jnp.asarray(_joint_indices(robot, calib.joints), jnp.int32),
        jnp.asarray(q[pad], jnp.float32),
        jnp.asarray(calib.offsets, jnp.float32),
        jnp.asarray(calib.grasps[grasp[pad]], jnp.float32),
        jnp.asarray(calib.corrections[grasp[pad]], jnp.float32),
        jnp.asarray(use[pad], jnp.float32),
    )
    return args, pad


def _evaluate(robot: Robot, calib: ArmCalibration, q, grasp, T_ref, use=None):
    """Residuals and Jacobians (float64 numpy) of rows (q, grasp, use) against T_ref."""
    args, pad = _model_args(robot, calib, q, grasp, use)
    out = _residuals(*args, jnp.asarray(T_ref[pad], jnp.float32))
    return tuple(np.asarray(a, np.float64)[: len(q)] for a in out)


def _sigmas_vector(model: ArmErrorModel) -> np.ndarray:
    return np.array([model.measurement_translation_sigma] * 3 + [model.measurement_rotation_sigma] * 3)


def _normal_equations(calib: ArmCalibration, res, Jd, Jx):
    """Whitened (each row by its ``whitening``), Huber-weighted normal matrix and right-hand side with the
    priors (mean 0 for both)."""
    m = calib.model
    J, G = len(calib.joints), calib.num_grasps
    W = calib.whitening
    r, Jd, Jx = np.einsum("kab,kb->ka", W, res), np.einsum("kab,kbi->kai", W, Jd), np.einsum("kab,kbi->kai", W, Jx)
    norm = np.linalg.norm(r, axis=1)
    w = np.where(norm > m.huber, m.huber / np.maximum(norm, 1e-12), 1.0) * calib.weight
    A = np.zeros((J + 6 * G, J + 6 * G))
    b = np.zeros(J + 6 * G)
    A[:J, :J] = np.einsum("k,kai,kaj->ij", w, Jd, Jd) + np.eye(J) / m.joint_offset_sigma**2 + calib.joint_information
    b[:J] = (
        -np.einsum("k,kai,ka->i", w, Jd, r)
        - calib.offsets / m.joint_offset_sigma**2
        + calib.joint_vector
        - calib.joint_information @ calib.offsets
    )
    prior_g = 1.0 / np.array([m.grasp_translation_sigma**2] * 3 + [m.grasp_rotation_sigma**2] * 3)
    for g in range(G):
        s = slice(J + 6 * g, J + 6 * g + 6)
        k = calib.grasp == g
        A[s, s] = np.einsum("k,kai,kaj->ij", w[k], Jx[k], Jx[k]) + np.diag(prior_g)
        A[:J, s] = np.einsum("k,kai,kaj->ij", w[k], Jd[k], Jx[k])
        A[s, :J] = A[:J, s].T
        b[s] = -np.einsum("k,kai,ka->i", w[k], Jx[k], r[k]) - prior_g * calib.corrections[g]
    return A, b


def fit_calibration(robot: Robot, calib: ArmCalibration) -> ArmCalibration:
    """Offsets and grasp corrections fitted to every measurement (Gauss-Newton from the current estimate,
    ``model.iterations`` steps); the covariance is the inverse of the final normal matrix."""
    J = len(calib.joints)
    if len(calib.q) == 0:  # the joint measurements alone: linear in the offsets
        m = calib.model
        A = calib.joint_information + np.eye(J) / m.joint_offset_sigma**2
        offsets = np.linalg.solve(A, calib.joint_vector)
        cov = calib.covariance.copy()
        cov[:J, :J] = np.linalg.inv(A)
        return replace(calib, offsets=offsets, covariance=cov)
    use = (~calib.tracked).astype(np.float64)
    for _ in range(calib.model.iterations):
        A, b = _normal_equations(calib, *_evaluate(robot, calib, calib.q, calib.grasp, calib.T_obj_cam, use))
        step = np.linalg.solve(A, b)
        calib = replace(
            calib, offsets=calib.offsets + step[:J], corrections=calib.corrections + step[J:].reshape(-1, 6)
        )
        if np.max(np.abs(step)) < 1e-7:
            break
    A, _ = _normal_equations(calib, *_evaluate(robot, calib, calib.q, calib.grasp, calib.T_obj_cam, use))
    return replace(calib, covariance=np.linalg.inv(A))


def predict_poses(
    robot: Robot, calib: ArmCalibration, q, grasp: int = -1, *, tracked=None, joint_covariance=None
) -> PosePrediction:
    """T_obj_cam at joint readings ``q`` (N, dof) during grasp ``grasp`` (default the latest), with the
    spread of each: the estimate's covariance carried through the model, plus the readings' jitter.
    ``tracked`` (N,) bool: rows whose ``q`` are measured joints, with ``joint_covariance`` (N, J, J) (rad^2,
    over ``calib.joints``); their spread is the grasp's and the measurement's."""
    q = np.asarray(q, np.float64).reshape(-1, calib.q.shape[1])
    require(bool(np.all(np.isfinite(q))), "q must be finite")
    J = len(calib.joints)
    tracked = np.zeros(len(q), bool) if tracked is None else np.asarray(tracked, bool).reshape(len(q))
    if tracked.any():
        require(joint_covariance is not None, "joint_covariance is needed for tracked rows")
        C = np.asarray(joint_covariance, np.float64).reshape(len(q), J, J)
        q = q.copy()  # as readings: the offsets added back make the measured joints
        q[np.ix_(tracked, _joint_indices(robot, calib.joints))] -= calib.offsets
    g = grasp % calib.num_grasps
    gs = np.full(len(q), g, np.int64)
    args, _ = _model_args(robot, calib, q, gs)
    T = np.asarray(_poses_at(*args), np.float64)[: len(q)]
    _, Jd, Jx = _evaluate(robot, calib, q, gs, T)
    s = np.r_[0:J, J + 6 * g : J + 6 * g + 6]
    Jfull = np.concatenate([Jd, Jx], axis=2)  # (N, 6, J + 6)
    cov = np.einsum("kai,ij,kbj->kab", Jfull, calib.covariance[np.ix_(s, s)], Jfull)
    cov += calib.model.reading_jitter**2 * np.einsum("kai,kbi->kab", Jd, Jd)
    if tracked.any():  # the grasp's spread and the joints' measured one instead
        Sx = calib.covariance[J + 6 * g : J + 6 * g + 6, J + 6 * g : J + 6 * g + 6]
        measured = np.einsum("kai,ij,kbj->kab", Jx, Sx, Jx) + np.einsum("kai,kij,kbj->kab", Jd, C, Jd)
        cov[tracked] = measured[tracked]
    var = np.diagonal(cov, axis1=1, axis2=2)
    sigma = np.sqrt(np.stack([var[:, :3].max(axis=1), var[:, 3:].max(axis=1)], axis=1))
    return PosePrediction(T, sigma, cov)


def _shifted_joints(robot: Robot, calib: ArmCalibration, q, sign: float) -> np.ndarray:
    """``q`` (..., dof) as float64 with ``sign`` times the estimated offsets added to the calibrated joints."""
    q = np.array(q, np.float64)
    q[..., _joint_indices(robot, calib.joints)] += sign * np.asarray(calib.offsets, np.float64)
    return q


def corrected_joints(robot: Robot, calib: ArmCalibration, q) -> np.ndarray:
    """The joint readings ``q`` (..., dof) with the estimated offsets added: where the joints really are."""
    return _shifted_joints(robot, calib, q, 1.0)


def commanded_joints(robot: Robot, calib: ArmCalibration, q) -> np.ndarray:
    """The joint readings (..., dof) to command for the joints to really be at ``q`` (..., dof): ``q`` less the
    estimated offsets, the inverse of :func:`corrected_joints`. A pose planned with the kinematics (IK) in
    the frame the corrected joints place things in is reached by commanding these."""
    return _shifted_joints(robot, calib, q, -1.0)
