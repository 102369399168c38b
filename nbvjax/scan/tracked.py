"""Fusing a move's frames at the poses tracking estimates, not at the kinematic ones (paper Sec. II).

Where the held object is, frame by frame, comes from two sources that check each other:

* the arm's own model (``nbvjax.tracking.articulated``): the joint readings through forward kinematics with
  the scan's estimated joint offsets, composed with the estimated object-in-hand pose of this grasp. It
  predicts every frame's ``T_obj_cam`` with a spread (the estimate's covariance plus the encoders' jitter);
* frame-to-model registration (``nbvjax.tracking.register_frames``), started at the prediction with the
  prediction's spread as its Gaussian prior (maximum a posteriori: what the frame cannot see, the arm keeps).

Each frame's joints are measured first (``nbvjax.tracking.arm.register_arm``: the robot's visible links fitted to
the frame, the held object's pixels left out by the model's field at the prediction); where that converges
within ``GATE_SIGMAS`` spreads of the readings plus the estimated offsets, the measurement refits the
offsets (``add_joint_measurements``: remembered over ``joint_memory`` frames). Every frame is then predicted
at its readings plus the offsets, not at its own measured joints: one frame's measured joints are biased by
what hides the hand and by the sensor's artefacts, and on the realistic rig they placed the hand 1.4-2.7 mm
and 0.3-0.9 degrees off in the camera, frame after frame, where the readings plus the offsets refitted over
the recent frames were 0.8-2.0 mm and 0.1-0.2 degrees off (the cracker box's first grasp, seed 0;
benchmarks/README.md, session 19). Fusing at those predictions also took F@2mm from 0.65 to 0.84 there.

Frames are taken in chunks of ``FRAME_BATCH``: each chunk is predicted, registered to the model as it stands
(ray-cast from each prediction), its converged registrations (those within ``GATE_SIGMAS`` spreads of the
prediction) refit the arm's estimate, and its frames are fused: at the registered pose, or, where the
registration did not converge, at the prediction if its spread is at most ``DEAD_RECKON_SIGMA``
(``dead_reckoned``). Other frames are not fused and are counted. A registered frame is fused between the
registration and the prediction, a Kalman update of the prediction's covariance by what the registration's
data sees (``nbvjax.tracking.articulated.registration_information``: about the floor's precision where the
frame sees a direction of motion, nothing where it cannot, as along a face seen square on), and enters the
arm's fit with that information: the arm then holds the model against the drift of registering to a young
model of itself, and keeps what a frame could not see. The next chunk sees the
grown model and the refitted arm, so a move that turns the object to sides the model has never seen is
carried by the arm's prediction, which the frames registered so far have calibrated, instead of by nominal
kinematics.

After a grasp the object may have slipped a centimetre and several degrees: the move's first frame is then
registered with a wide basin (``register_wide``: many perturbed starts around the prediction, each solved
with the prediction's spread as a prior centred on the prediction), and a converged result enters the fit
like any other. Without that prior a frame that cannot see some direction (the cracker box's second grasp
began with a frame whose conditioning was 0.02) failed the conditioning test in every start; the move's
next frames, registered narrowly from the prediction 5 mm and 5 degrees off, then fell into a basin 14.7
mm off, which the grasp's wide gate let in, and the arm's fit followed it (seed 0, session 22).

The very first frame of a scan meets an empty model: it is
fused at its prediction (the readings plus the offsets its own joint measurement gives, and the believed
grasp), which defines the object frame the model lives in, and enters the fit as its first measurement, at
its joint readings, with ``DEFINING_WEIGHT``. (At its measured joints taken as exact, a "tracked" row of
``nbvjax.tracking.articulated``, the defining weight would freeze that one measurement's error into the
grasp: on an empty model the robot's registration cannot tell the hand's pixels from the object's and fits
the far links alone; later frames then sat about a degree off the model frame.) At its readings the row
says where the object sits for whatever offsets the joint measurements of all the frames settle on.

Registration reads its own model where the scan fuses with ``thin_walls`` (``registration_volume``: the
same frames at the same poses, fused with the standard band behind each measurement: sigma, at least 2
voxels). The thin-wall band is narrower than the spread of a tracked scan's measurements (the sensor's noise
plus each frame's pose error), so it drops the long ones behind the surface and puts the model's zero
crossing behind the measured surface (``nbvjax._fusion``); registered to that model from its true pose, a
frame comes out closer to the object than it is (1.8 mm where the fused frames were 1.5 mm and 0.2 degrees
off, against -0.2 mm with the standard band: a box, ``tests/test_tracking.py``), the arm's fit carries the
pull into the predictions, the next frames are fused deeper still, and the model shrinks view by view (in a
third grasp the pudding box's top face ended 3.4 mm inside the truth, the foam brick's side 3.2 mm: session
20). The model the scan outputs keeps the thin-wall band (a bowl's walls need it).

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
from nbvjax.rig.protocol import Frames
from nbvjax.scan.clock import Clock
from nbvjax.scan.model import FRAME_BATCH, FUSION_LINKS, integrate_padded, posed_manipulator
from nbvjax.sensor import DepthSensor
from nbvjax.sim.truth import rotation_angle_deg
from nbvjax.tracking import DEFAULT_TRACKING, TrackingConfig, register_frames, register_wide
from nbvjax.tracking.arm import register_arm
from nbvjax.tracking.articulated import (
    DEFINING_WEIGHT,
    ArmCalibration,
    add_joint_measurements,
    add_measurements,
    blend_information,
    corrected_joints,
    fit_calibration,
    floor_whitening,
    predict_poses,
    registration_information,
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
    "blend",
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
    """A move fused with tracking: the model after it (and the ``registration_volume`` after it, None where
    registration reads the model itself), every frame's estimated ``T_obj_cams`` (N, 4, 4)
    float64 (the prediction where registration failed), which frames were ``fused`` (N,) bool, ``registered``
    (N,) bool (converged and within the gate) and ``dead_reckoned`` (N,) bool (fused at the prediction), the
    registrations' ``residual`` (N,) m (nan where none ran), the predictions' spread ``sigma`` (N, 2) (m,
    rad; before the frame's own registration), whether the scan is ``anchored`` (some registration has
    converged) after it, the arm's ``calibration`` refitted to the move's registrations, and where each
    fused frame's hand occluder was placed, ``T_obj_hands`` (N, 4, 4) (the hand at the corrected joints when
    it was fused; NaN for frames not fused), and the robot occluder's placement when each was fused: its
    ``joints`` (N, dof) and ``T_obj_worlds`` (N, 4, 4) (NaN for frames not fused)."""

    volume: Volume
    registration_volume: Volume | None
    T_obj_cams: np.ndarray
    fused: np.ndarray
    registered: np.ndarray
    dead_reckoned: np.ndarray
    residual: np.ndarray
    sigma: np.ndarray
    anchored: bool
    calibration: ArmCalibration
    T_obj_hands: np.ndarray
    joints: np.ndarray
    T_obj_worlds: np.ndarray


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


def blend(T_predicted: np.ndarray, T_registered: np.ndarray, sigma_predicted, sigma_registered) -> np.ndarray:
    """The pose between a prediction and a registration, weighted by isotropic spreads (m, rad; each a (2,)
    translation, rotation pair): ``blend_information`` with P = diag(s_p^2) and I = diag(s_r^-2), i.e. the
    gain K = s_p^2 / (s_p^2 + s_r^2) per part. The scan blends with the full covariance and information
    (:meth:`_Track.record`)."""
    sp, sr = np.asarray(sigma_predicted, np.float64), np.asarray(sigma_registered, np.float64)
    P = np.diag(np.repeat(sp**2, 3))
    information = np.diag(np.repeat(1.0 / sr**2, 3))
    return blend_information(T_predicted, T_registered, P, information)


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

    def __init__(self, cap: Frames, robot, calibration: ArmCalibration, sensor: DepthSensor, links: tuple[str, ...]):
        n = len(cap.times)
        self.robot, self.calib, self.q = robot, calibration, np.asarray(cap.q, np.float64)
        self.links = tuple(links)  # the robot's links that occlude (fusion and registration)
        self.depths, self.sensor = cap.depths, sensor
        self.estimates, self.sigma, self.cov = np.zeros((n, 4, 4)), np.zeros((n, 2)), np.zeros((n, 6, 6))
        self.whitening = np.broadcast_to(floor_whitening(calibration.model), (n, 6, 6)).copy()
        self.hands = np.full((n, 4, 4), np.nan)  # where each fused frame's hand occluder was placed
        self.fused_joints = np.full((n, len(cap.q[0])), np.nan)  # the robot occluder's joints, as fused
        self.fused_worlds = np.full((n, 4, 4), np.nan)  # and its base in the object frame
        self.fused, self.residual = np.zeros(n, bool), np.full(n, np.nan)
        self.measured = np.zeros((n, 4, 4))  # what the fit is told: the registration itself, else the estimate
        self.registered, self.dead_reckoned = np.zeros(n, bool), np.zeros(n, bool)

    def measure_joints(self, idx, field=None) -> None:
        """Register frames ``idx`` to the robot (``register_arm``) from the corrected joints, with the offsets'
        spread plus the jitter as the prior; a converged answer within ``GATE_SIGMAS`` spreads (+ 1 mrad) of
        the prediction measures the frame's joints, which refit the offsets (and nothing else: see the
        module docstring). ``field``: the object's model (its pixels are left out), posed at each frame's
        prediction (:meth:`predict` first)."""
        calib = self.calib
        J = len(calib.joints)
        q_pred = corrected_joints(self.robot, calib, self.q[idx])
        prior = np.sqrt(np.diag(calib.covariance)[:J] + calib.model.reading_jitter**2)
        arm = jax.device_get(
            register_arm(
                self.robot,
                np.asarray(self.depths, np.float32)[idx],
                q_pred,
                self.sensor,
                joints=calib.joints,
                prior_sigma=prior,
                camera_link=calib.model.camera_link,
                camera_offset=calib.model.T_link_cam,
                object_field=field,
                T_obj_cams=None if field is None else self.estimates[idx],
            )
        )
        cols = [self.robot.joint_index(name) for name in calib.joints]
        q_arm = np.asarray(arm.q, np.float64)
        near = np.all(np.abs(q_arm[:, cols] - q_pred[:, cols]) <= GATE_SIGMAS * prior + 1e-3, axis=1)
        ok = np.asarray(arm.converged, bool) & near
        frames = np.asarray(idx)[ok]
        _, first = np.unique(frames, return_index=True)  # a padded chunk repeats its last frame
        frames, rows = frames[first], np.flatnonzero(ok)[first]
        if len(frames):
            covariance = np.asarray(arm.covariance, np.float64)[rows]
            calib = add_joint_measurements(self.robot, calib, self.q[frames], q_arm[rows], covariance)
            self.calib = fit_calibration(self.robot, calib)

    def joints(self, idx) -> np.ndarray:
        """Frames ``idx``' joints: the readings plus the estimated offsets."""
        return corrected_joints(self.robot, self.calib, self.q[np.asarray(idx)])

    def predict(self, idx) -> np.ndarray:
        """Predict frames ``idx`` from the current calibration at their readings (estimates and spreads);
        their priors."""
        pred = predict_poses(self.robot, self.calib, self.q[idx])
        self.estimates[idx], self.sigma[idx], self.cov[idx] = pred.T_obj_cam, pred.sigma, pred.covariance
        return np.maximum(pred.sigma, MIN_PRIOR_SIGMA)

    def measurement(self, frames, weight=1.0) -> None:
        """Add the estimates of ``frames`` to the calibration's pose measurements at their joint readings
        (not refitted)."""
        frames = np.asarray(frames)
        T = np.where(self.registered[frames, None, None], self.measured[frames], self.estimates[frames])
        W = np.where(self.registered[frames, None, None], self.whitening[frames], floor_whitening(self.calib.model))
        self.calib = add_measurements(self.calib, self.q[frames], T, weight=weight, whitening=W)

    def placement(self, idx) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Joints (len(idx), dof), T_obj_world and T_obj_hand (len(idx), 4, 4) of frames ``idx`` from their
        estimates and the camera and hand at those joints (``joints``)."""
        qc = self.joints(idx)
        links = (self.calib.model.camera_link, self.calib.model.hand_link)
        T = np.asarray(link_poses(self.robot, jnp.asarray(qc, jnp.float32), links), np.float64)
        T_obj_world = self.estimates[idx] @ np.linalg.inv(T[:, 0] @ self.calib.model.T_link_cam)
        return qc, T_obj_world, T_obj_world @ T[:, 1]

    def record(
        self,
        k: int,
        T_obj_cam,
        converged: bool,
        residual: float,
        information,
        *,
        gate: bool = True,
        anchored: bool = True,
    ) -> bool:
        """Take frame ``k``'s registration (its pose, convergence, residual and data ``information`` (6, 6),
        ``Registration``'s); returns whether the frame is to be fused. A registered frame is fused at the
        Kalman blend of the registration (what its data sees, ``registration_information``) and the
        prediction (its covariance), and enters the fit with that information. ``gate``: refuse a
        registration too far from the prediction (off for the wide basin, whose starts span the slip);
        ``anchored``: some registration of the scan has converged (until then a frame that does not register
        is fused at its prediction whatever its spread: a model too small to register to must grow)."""
        self.residual[k] = residual
        T = np.asarray(T_obj_cam, np.float64)
        moved, turned = _pose_change(T, self.estimates[k])
        limit_t = GATE_SIGMAS * self.sigma[k, 0] + 2 * MIN_PRIOR_SIGMA[0]
        limit_r = GATE_SIGMAS * self.sigma[k, 1] + 2 * MIN_PRIOR_SIGMA[1]
        if converged and (not gate or (moved <= limit_t and turned <= limit_r)):
            self.measured[k] = T
            W = registration_information(information, self.calib.model)
            self.whitening[k] = W
            self.estimates[k] = blend_information(self.estimates[k], T, self.cov[k], W.T @ W)
            self.registered[k] = True
        else:
            close = bool(np.all(self.sigma[k] <= DEAD_RECKON_SIGMA))
            self.dead_reckoned[k] = gate and (close or not (anchored or self.registered.any()))
        return bool(self.registered[k] or self.dead_reckoned[k])

    def refit(self, idx) -> None:
        """Refit the calibration with the registered frames among ``idx``."""
        new = sorted({int(k) for k in idx if self.registered[k]})
        if new:
            self.measurement(new)
            self.calib = fit_calibration(self.robot, self.calib)


def _occluders(track: _Track, idx):
    qc, T_obj_worlds, _ = track.placement(idx)
    return posed_manipulator(
        track.robot, jnp.asarray(qc, jnp.float32), jnp.asarray(T_obj_worlds, jnp.float32), track.links
    )


def _register_after_grasp(track: _Track, volume: Volume, config: TrackingConfig, seed: int) -> bool:
    """Register the move's first frame with the wide basin (``register_wide``) after its joints are measured;
    a converged result enters the fit. Returns whether the frame is to be fused."""
    field = model_field(volume)
    first = np.arange(1)
    track.predict(first)
    track.measure_joints(first, field)
    prior_sigma = track.predict(first)[0]
    occluder = jax.tree_util.tree_map(lambda x: x[0], _occluders(track, first))
    reg = jax.device_get(
        register_wide(
            field,
            np.asarray(track.depths[0], np.float32),
            track.estimates[0].astype(np.float32),
            track.sensor,
            occluder,
            config=config,
            n_starts=WIDE_STARTS,
            translation_spread=WIDE_TRANSLATION,
            rotation_spread=WIDE_ROTATION,
            seed=seed,
            prior_sigma=prior_sigma,
        )
    )
    keep = track.record(0, reg.T_obj_cam, bool(reg.converged), float(reg.residual), reg.information, gate=False)
    track.refit(first)
    return keep


def _register_chunk(track: _Track, field, idx, frames, config: TrackingConfig, anchored: bool) -> list[int]:
    """Predict the chunk ``idx`` (padded; its own frames ``frames``), measure its joints, register it to the
    model's ``field`` from the predictions and refit the arm; returns the frames to fuse (``_Track.record``)."""
    track.predict(idx)
    track.measure_joints(idx, field)
    prior_sigma = track.predict(idx)
    regs = jax.device_get(
        register_frames(
            field,
            np.asarray(track.depths, np.float32)[idx],
            track.estimates[idx].astype(np.float32),
            track.sensor,
            _occluders(track, idx),
            config=config,
            prior_sigma=prior_sigma,
        )
    )
    keep = [
        int(k)
        for j, k in enumerate(frames)
        if track.record(
            int(k),
            regs.T_obj_cam[j],
            bool(regs.converged[j]),
            float(regs.residual[j]),
            regs.information[j],
            anchored=anchored,
        )
    ]
    track.refit(frames)
    return keep


def fuse_tracked(
    volume: Volume,
    cap: Frames,
    sensor: DepthSensor,
    robot,
    thin_walls: bool,
    *,
    registration_volume: Volume | None = None,
    calibration: ArmCalibration,
    empty_model: bool,
    anchored: bool,
    wide: bool,
    seed: int = 0,
    config: TrackingConfig = DEFAULT_TRACKING,
    timings: dict | None = None,
    links: tuple[str, ...] = FUSION_LINKS,
    table_z: float | None = None,
) -> TrackedMove:
    """Register and fuse every frame of ``cap`` (see the module docstring). ``calibration``: the arm's
    estimate so far, its latest grasp the one holding the object; ``empty_model``: nothing has been fused
    yet (the first frame is fused at its prediction); ``anchored``: a registration has converged before;
    ``wide``: the first frame follows a grasp; ``registration_volume``: the model registration reads (fused
    alike without the thin-wall band; None: ``volume`` itself). Seconds go to ``timings`` ("tracking": the
    model's field, the registrations and the arm's fit; "integration"). ``links``: the robot's links that
    occlude, in fusion and in registration (default the WAM's ``FUSION_LINKS``; the scan passes its
    robot's ``ScanRobot.fusion_links``). ``table_z``: the table top (world z, m) the object is held above,
    whose measurements only carve in fusion (``nbvjax.scan.model.integrate_padded``); None: no table."""
    clock = Clock(timings)
    n = len(cap.times)
    track = _Track(cap, robot, calibration, sensor, links)

    def fuse(idx) -> tuple[Volume, Volume | None]:
        track.fused[idx] = True
        with clock("integration"):
            qc, T_obj_worlds, track.hands[idx] = track.placement(idx)
            track.fused_joints[idx], track.fused_worlds[idx] = qc, T_obj_worlds
            placed = (cap.depths[idx], track.estimates[idx], sensor, robot, qc, T_obj_worlds)
            model = integrate_padded(volume, *placed, thin_walls, links, table_z)
            if registration_volume is None:
                return model, None
            return model, integrate_padded(registration_volume, *placed, False, links, table_z)

    registration_model = lambda: volume if registration_volume is None else registration_volume

    start = 0 if not (empty_model or wide) else 1
    if empty_model:
        with clock("tracking"):
            track.predict(np.arange(1))
            track.measure_joints(np.arange(1), model_field(registration_model()))
            track.predict(np.arange(1))  # the first frame defines the object frame: its own measurement
            track.measurement([0], weight=DEFINING_WEIGHT)
            track.calib = fit_calibration(robot, track.calib)
        volume, registration_volume = fuse(np.arange(1))
    elif wide:
        with clock("tracking"):
            keep = _register_after_grasp(track, registration_model(), config, seed)
        if keep:
            volume, registration_volume = fuse(np.arange(1))
    for first in range(start, n, FRAME_BATCH):
        idx = _chunk(n, first)
        frames = idx[: min(FRAME_BATCH, n - first)]
        with clock("tracking"):
            keep = _register_chunk(track, model_field(registration_model()), idx, frames, config, anchored)
        if keep:
            volume, registration_volume = fuse(np.asarray(keep))
    anchored = anchored or bool(track.registered[start:].any())
    return TrackedMove(
        volume,
        registration_volume,
        track.estimates,
        track.fused,
        track.registered,
        track.dead_reckoned,
        track.residual,
        track.sigma,
        anchored,
        track.calib,
        track.hands,
        track.fused_joints,
        track.fused_worlds,
    )
