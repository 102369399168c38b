"""Fusing a move's frames at the poses tracking estimates, not at the kinematic ones (paper Sec. II).

Where the held object is, frame by frame, comes from two sources that check each other:

* the arm's own model (``nbvjax.tracking.articulated``): the joint readings through forward kinematics with
  the scan's estimated joint offsets, composed with the estimated object-in-hand pose of this grasp. It
  predicts every frame's ``T_obj_cam`` with a spread (the estimate's covariance plus the encoders' jitter);
* frame-to-model registration (``nbvjax.tracking.register_frames``), started at the prediction with the
  prediction's spread as its Gaussian prior (maximum a posteriori: what the frame cannot see, the arm keeps).

Frames are taken in chunks of ``FRAME_BATCH``: each chunk is predicted, registered to the model as it stands
(ray-cast from each prediction), its converged registrations (those within ``GATE_SIGMAS`` spreads of the
prediction) refit the arm's estimate, and its frames are fused: at the registered pose, or, where the
registration did not converge, at the prediction if its spread is at most ``DEAD_RECKON_SIGMA``
(``dead_reckoned``). Other frames are not fused and are counted. The next chunk sees the grown model and
the refitted arm, so a move that turns the object to sides the model has never seen is carried by the arm's
prediction, which the frames registered so far have calibrated, instead of by nominal kinematics.

After a grasp the object may have slipped a centimetre and several degrees: the move's first frame is then
registered with a wide basin (``register_wide``: many perturbed starts around the prediction), and a
converged result enters the fit like any other. The very first frame of a scan meets an empty model: it is
fused at its prediction (nominal kinematics and the believed grasp), which defines the object frame the
model lives in, and enters the fit as its first measurement.

The hand and wrist occluders are placed at the corrected joints (readings plus estimated offsets), in the
object frame of each frame's estimate. Frames: object (the model's), OpenCV camera; metres, radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from nbvjax.kinematics import link_poses, trajectory_time
from nbvjax.raycast import surface_field
from nbvjax.scan.clock import Clock
from nbvjax.scan.model import FRAME_BATCH, integrate_padded, posed_manipulator
from nbvjax.scan.truth import rotation_angle_deg
from nbvjax.sensor import DepthSensor
from nbvjax.sim.trajectory import Capture
from nbvjax.tracking import DEFAULT_TRACKING, TrackingConfig, register_frames, register_wide
from nbvjax.tracking.articulated import (
    ArmCalibration,
    add_measurements,
    corrected_joints,
    fit_calibration,
    predict_poses,
)
from nbvjax.volume import Volume

__all__ = [
    "DEAD_RECKON_SIGMA",
    "GATE_SIGMAS",
    "MIN_PRIOR_SIGMA",
    "TRACKING_MAX_RATE_HZ",
    "WIDE_ROTATION",
    "WIDE_STARTS",
    "WIDE_TRANSLATION",
    "TrackedMove",
    "fuse_tracked",
    "model_field",
    "tracking_rate",
]

WIDE_STARTS = 16
WIDE_TRANSLATION = 0.015  # m: the wide basin's start spread after a grasp
WIDE_ROTATION = math.radians(8.0)
DEAD_RECKON_SIGMA = (0.002, math.radians(0.25))  # (m, rad): a prediction this good may be fused unregistered
MIN_PRIOR_SIGMA = (0.001, math.radians(0.1))  # the registration's prior is never tighter than this
TRACKING_MAX_RATE_HZ = 30.0  # the depth sensor's frame rate (PrimeSense: 30 Hz)
GATE_SIGMAS = 4.0  # a registration farther than this many spreads (+ the floor) from the prediction is refused


@dataclass(frozen=True)
class TrackedMove:
    """A move fused with tracking: the model after it, every frame's estimated ``T_obj_cams`` (N, 4, 4)
    float64 (the prediction where registration failed), which frames were ``fused`` (N,) bool, ``registered``
    (N,) bool (converged and within the gate) and ``dead_reckoned`` (N,) bool (fused at the prediction), the
    registrations' ``residual`` (N,) m (nan where none ran), the predictions' spread ``sigma`` (N, 2) (m,
    rad; before the frame's own registration), whether the scan is ``anchored`` (some registration has
    converged) after it, the arm's ``calibration`` refitted to the move's registrations, and where each
    fused frame's hand occluder was placed, ``T_obj_hands`` (N, 4, 4) (the hand at the corrected joints when
    it was fused; NaN for frames not fused)."""

    volume: Volume
    T_obj_cams: np.ndarray
    fused: np.ndarray
    registered: np.ndarray
    dead_reckoned: np.ndarray
    residual: np.ndarray
    sigma: np.ndarray
    anchored: bool
    calibration: ArmCalibration
    T_obj_hands: np.ndarray


def tracking_rate(robot, q_from, q_to, rate_hz: float, joint_step: float) -> float:
    """Frames per second of motion for tracking the move ``q_from`` -> ``q_to`` (rad): at least ``rate_hz``
    and enough that no joint moves more than ``joint_step`` rad between frames, at most
    ``TRACKING_MAX_RATE_HZ``."""
    q_from, q_to = np.asarray(q_from, np.float64), np.asarray(q_to, np.float64)
    duration = float(trajectory_time(robot, q_from.astype(np.float32), q_to.astype(np.float32)))
    if duration <= 0:
        return float(rate_hz)
    needed = float(np.max(np.abs(q_to - q_from))) / joint_step / duration
    return float(min(max(rate_hz, needed), max(rate_hz, TRACKING_MAX_RATE_HZ)))


def model_field(volume: Volume):
    """The model as registration sees it: ``surface_field`` of the volume, computed."""
    return jax.block_until_ready(surface_field(volume))


def _chunk(n: int, start: int) -> np.ndarray:
    """Frame indices of the chunk at ``start`` padded to ``FRAME_BATCH`` with the last frame."""
    return np.minimum(np.arange(start, start + FRAME_BATCH), n - 1)


def _pose_change(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """|translation| (m, at the object frame's origin) and angle (rad) of T_a T_b^-1."""
    E = T_a @ np.linalg.inv(T_b)
    return float(np.linalg.norm(E[:3, 3])), float(np.radians(rotation_angle_deg(E[:3, :3])))


class _Track:
    """The per-frame bookkeeping of one move: the predictions and estimates, what was fused, registered or
    dead-reckoned, residuals, and the arm's calibration as the move's registrations refit it."""

    def __init__(self, cap: Capture, robot, calibration: ArmCalibration):
        n = len(cap.times)
        self.robot, self.calib, self.q = robot, calibration, np.asarray(cap.q, np.float64)
        self.estimates, self.sigma = np.zeros((n, 4, 4)), np.zeros((n, 2))
        self.hands = np.full((n, 4, 4), np.nan)  # where each fused frame's hand occluder was placed
        self.fused, self.residual = np.zeros(n, bool), np.full(n, np.nan)
        self.registered, self.dead_reckoned = np.zeros(n, bool), np.zeros(n, bool)

    def predict(self, idx) -> np.ndarray:
        """Predict frames ``idx`` from the current calibration (estimates and spreads); their priors."""
        pred = predict_poses(self.robot, self.calib, self.q[idx])
        self.estimates[idx], self.sigma[idx] = pred.T_obj_cam, pred.sigma
        return np.maximum(pred.sigma, MIN_PRIOR_SIGMA)

    def placement(self, idx) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Corrected joints (len(idx), dof), T_obj_world and T_obj_hand (len(idx), 4, 4) of frames ``idx``
        from their estimates and the camera and hand at the corrected joints."""
        qc = corrected_joints(self.robot, self.calib, self.q[idx])
        links = (self.calib.model.camera_link, self.calib.model.hand_link)
        T = np.asarray(link_poses(self.robot, jnp.asarray(qc, jnp.float32), links), np.float64)
        T_obj_world = self.estimates[idx] @ np.linalg.inv(T[:, 0])
        return qc, T_obj_world, T_obj_world @ T[:, 1]

    def record(
        self, k: int, T_obj_cam, converged: bool, residual: float, *, gate: bool = True, anchored: bool = True
    ) -> bool:
        """Take frame ``k``'s registration; returns whether the frame is to be fused. ``gate``: refuse a
        registration too far from the prediction (off for the wide basin, whose starts span the slip);
        ``anchored``: some registration of the scan has converged (until then a frame that does not register
        is fused at its prediction whatever its spread: a model too small to register to must grow)."""
        self.residual[k] = residual
        T = np.asarray(T_obj_cam, np.float64)
        moved, turned = _pose_change(T, self.estimates[k])
        limit_t = GATE_SIGMAS * self.sigma[k, 0] + 2 * MIN_PRIOR_SIGMA[0]
        limit_r = GATE_SIGMAS * self.sigma[k, 1] + 2 * MIN_PRIOR_SIGMA[1]
        if converged and (not gate or (moved <= limit_t and turned <= limit_r)):
            self.estimates[k] = T
            self.registered[k] = True
        else:
            close = bool(np.all(self.sigma[k] <= DEAD_RECKON_SIGMA))
            self.dead_reckoned[k] = gate and (close or not (anchored or self.registered.any()))
        return bool(self.registered[k] or self.dead_reckoned[k])

    def refit(self, idx) -> None:
        """Refit the calibration with the registered frames among ``idx``."""
        new = [int(k) for k in idx if self.registered[k]]
        if new:
            self.calib = fit_calibration(self.robot, add_measurements(self.calib, self.q[new], self.estimates[new]))


def _occluders(track: _Track, idx):
    qc, T_obj_worlds, _ = track.placement(idx)
    return posed_manipulator(track.robot, jnp.asarray(qc, jnp.float32), jnp.asarray(T_obj_worlds, jnp.float32))


def fuse_tracked(
    volume: Volume,
    cap: Capture,
    sensor: DepthSensor,
    robot,
    thin_walls: bool,
    *,
    calibration: ArmCalibration,
    empty_model: bool,
    anchored: bool,
    wide: bool,
    seed: int = 0,
    config: TrackingConfig = DEFAULT_TRACKING,
    timings: dict | None = None,
) -> TrackedMove:
    """Register and fuse every frame of ``cap`` (see the module docstring). ``calibration``: the arm's
    estimate so far, its latest grasp the one holding the object; ``empty_model``: nothing has been fused
    yet (the first frame is fused at its prediction); ``anchored``: a registration has converged before;
    ``wide``: the first frame follows a grasp. Seconds go to ``timings`` ("tracking": the model's field,
    the registrations and the arm's fit; "integration")."""
    clock = Clock(timings)
    n = len(cap.times)
    track = _Track(cap, robot, calibration)

    def fuse(idx):
        track.fused[idx] = True
        with clock("integration"):
            qc, T_obj_worlds, track.hands[idx] = track.placement(idx)
            return integrate_padded(
                volume, cap.depths[idx], track.estimates[idx], sensor, robot, qc, T_obj_worlds, thin_walls
            )

    start = 0 if not (empty_model or wide) else 1
    if empty_model:
        track.predict(np.arange(1))  # the first frame defines the object frame: its own measurement
        track.calib = fit_calibration(robot, add_measurements(track.calib, track.q[:1], track.estimates[:1]))
        volume = fuse(np.arange(1))
    elif wide:
        with clock("tracking"):
            track.predict(np.arange(1))
            occluder = jax.tree_util.tree_map(lambda x: x[0], _occluders(track, np.arange(1)))
            reg = jax.device_get(
                register_wide(
                    model_field(volume),
                    np.asarray(cap.depths[0], np.float32),
                    track.estimates[0].astype(np.float32),
                    sensor,
                    occluder,
                    config=config,
                    n_starts=WIDE_STARTS,
                    translation_spread=WIDE_TRANSLATION,
                    rotation_spread=WIDE_ROTATION,
                    seed=seed,
                )
            )
            keep = track.record(0, reg.T_obj_cam, bool(reg.converged), float(reg.residual), gate=False)
            track.refit([0])
        if keep:
            volume = fuse(np.arange(1))
    for first in range(start, n, FRAME_BATCH):
        idx = _chunk(n, first)
        frames = idx[: min(FRAME_BATCH, n - first)]
        with clock("tracking"):
            prior_sigma = track.predict(idx)
            regs = jax.device_get(
                register_frames(
                    model_field(volume),
                    np.asarray(cap.depths, np.float32)[idx],
                    track.estimates[idx].astype(np.float32),
                    sensor,
                    _occluders(track, idx),
                    config=config,
                    prior_sigma=prior_sigma,
                )
            )
            keep = [
                int(k)
                for j, k in enumerate(frames)
                if track.record(
                    int(k), regs.T_obj_cam[j], bool(regs.converged[j]), float(regs.residual[j]), anchored=anchored
                )
            ]
            track.refit(frames)
        if keep:
            volume = fuse(np.asarray(keep))
    anchored = anchored or bool(track.registered[start:].any())
    return TrackedMove(
        volume,
        track.estimates,
        track.fused,
        track.registered,
        track.dead_reckoned,
        track.residual,
        track.sigma,
        anchored,
        track.calib,
        track.hands,
    )
