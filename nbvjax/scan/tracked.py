"""Fusing a move's frames at the poses tracking estimates, not at the kinematic ones (paper Sec. II).

The robot's kinematic pose of the held object (nominal forward kinematics of the joint readings composed
with the grasp it believes) is only the prior. Frames are taken in chunks of ``FRAME_BATCH``: each chunk is
registered to the model as it stands (``nbvjax.tracking.register_frames``, the model ray-cast from each
prior), its converged frames are fused at their estimates, and the next chunk sees the grown model, so a
move that turns the object far from what was seen still overlaps the model frame by frame. The correction
the registration found (the object's offset from where the robot believed it in the hand) carries to the
next chunk's priors. After a grasp the first frame is registered with a wide basin
(``register_wide``: many perturbed starts), since the object may have slipped a centimetre and several
degrees in the hand. A frame whose registration does not converge is not fused and is counted; a frame
that sees too little of the model to be registered at all (fewer than ``min_inliers`` pairs: a move that
turns the object faster than the frames overlap) is fused at its prior corrected by the last
registration, dead reckoning, and counted too.

Every registration but the wide one carries the kinematic prior (``KinematicPrior``): the corrected
prior is the mean of a Gaussian whose spread grows with the joint motion since the last registered frame
(the kinematic error changes smoothly with the configuration), so a face seen alone, which the data
cannot pin down in its own plane, keeps the kinematics there instead of sliding (maximum a posteriori).

The very first frame of a scan meets an empty model: it is fused at its prior, and that estimate defines
the object frame the model lives in. Until a first registration has converged (``anchored``) the model
may still be too small to register to (the first frames after the lift may see little of the object):
frames that do not register are then fused at their priors instead of being rejected. Frames: object (the
model's), OpenCV camera; metres, radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import numpy as np

from nbvjax.raycast import surface_field
from nbvjax.scan.clock import Clock
from nbvjax.scan.model import FRAME_BATCH, integrate_padded, posed_manipulator
from nbvjax.sensor import DepthSensor
from nbvjax.sim.trajectory import Capture
from nbvjax.tracking import DEFAULT_TRACKING, TrackingConfig, register_frames, register_wide
from nbvjax.volume import Volume

__all__ = [
    "DEFAULT_PRIOR",
    "WIDE_ROTATION",
    "WIDE_STARTS",
    "WIDE_TRANSLATION",
    "KinematicPrior",
    "TrackedMove",
    "fuse_tracked",
    "hand_from_tracked",
    "model_field",
]

WIDE_STARTS = 16
WIDE_TRANSLATION = 0.015  # m: the wide basin's start spread after a grasp
WIDE_ROTATION = math.radians(8.0)


@dataclass(frozen=True)
class KinematicPrior:
    """How far the kinematic object pose, corrected by the last registration, may be off at a frame:
    standard deviations (per axis) of ``translation`` m + ``translation_per_rad`` m per radian of joint
    motion since that registration (the Euclidean norm over all joints), and the same for the rotation
    (rad). The defaults suit the simulated WAM's realistic rig (``Realism.realistic``: joint offsets of
    0.0185 rad per joint move the hand's error by ~2-3 cm and ~3° per radian of motion; reading jitter
    of 0.5 mrad is ~1 mm at the object); a real robot sets them from its calibration."""

    translation: float = 0.0015
    translation_per_rad: float = 0.025
    rotation: float = 0.0015
    rotation_per_rad: float = 0.05

    def sigmas(self, joint_motion) -> np.ndarray:
        """(N, 2) standard deviations (m, rad) after ``joint_motion`` (N,) rad of motion."""
        m = np.asarray(joint_motion, np.float64)
        return np.stack(
            [self.translation + self.translation_per_rad * m, self.rotation + self.rotation_per_rad * m], -1
        )


DEFAULT_PRIOR = KinematicPrior()


@dataclass(frozen=True)
class TrackedMove:
    """A move fused with tracking: the model after it, every frame's estimated ``T_obj_cams`` (N, 4, 4)
    float64 (the corrected prior where registration failed), which frames were ``fused`` (N,) bool,
    ``registered`` (N,) bool (converged) and ``dead_reckoned`` (N,) bool (fused at the corrected prior), the
    registrations' ``residual`` (N,) m (nan where none ran), whether the scan is ``anchored`` (some
    registration has converged) after it, and ``q_registered``, the joints of the last registered frame
    (None if none registered)."""

    volume: Volume
    T_obj_cams: np.ndarray
    fused: np.ndarray
    registered: np.ndarray
    dead_reckoned: np.ndarray
    residual: np.ndarray
    anchored: bool
    q_registered: np.ndarray | None = None


def model_field(volume: Volume):
    """The model as registration sees it: ``surface_field`` of the volume, computed."""
    return jax.block_until_ready(surface_field(volume))


def _obj_worlds(T_obj_cams, cap: Capture, idx) -> np.ndarray:
    """T_obj_world of frames ``idx``: their estimated T_obj_cam and the kinematic camera pose."""
    return np.asarray(T_obj_cams, np.float64)[idx] @ np.linalg.inv(np.asarray(cap.T_world_cams, np.float64)[idx])


def _chunk(n: int, start: int) -> np.ndarray:
    """Frame indices of the chunk at ``start`` padded to ``FRAME_BATCH`` with the last frame."""
    return np.minimum(np.arange(start, start + FRAME_BATCH), n - 1)


def _register_chunk(field, cap: Capture, priors, idx, sensor, robot, config, prior_sigma):
    """Registrations of frames ``idx`` from ``priors`` (their hand occluder placed by the prior), each with
    its prior's spread ``prior_sigma`` (len(idx), 2)."""
    occluders = posed_manipulator(robot, np.asarray(cap.q, np.float32)[idx], _obj_worlds(priors, cap, idx))
    regs = register_frames(
        field,
        np.asarray(cap.depths, np.float32)[idx],
        priors[idx].astype(np.float32),
        sensor,
        occluders,
        config=config,
        prior_sigma=prior_sigma,
    )
    return jax.device_get(regs)


def _register_first_wide(field, cap: Capture, priors, sensor, robot, config, seed: int):
    occluder = jax.tree_util.tree_map(
        lambda x: x[0],
        posed_manipulator(robot, np.asarray(cap.q[:1], np.float32), _obj_worlds(priors, cap, np.arange(1))),
    )
    reg = register_wide(
        field,
        np.asarray(cap.depths[0], np.float32),
        priors[0].astype(np.float32),
        sensor,
        occluder,
        config=config,
        n_starts=WIDE_STARTS,
        translation_spread=WIDE_TRANSLATION,
        rotation_spread=WIDE_ROTATION,
        seed=seed,
    )
    return jax.device_get(reg)


class _Track:
    """The per-frame bookkeeping of one move: estimates (the priors until registered), what was fused,
    registered or dead-reckoned, residuals, the carried correction and the joints of the last registration."""

    def __init__(self, cap: Capture, q_registered):
        n = len(cap.times)
        self.priors = np.asarray(cap.T_obj_cams, np.float64).copy()
        self.estimates, self.fused, self.residual = self.priors.copy(), np.zeros(n, bool), np.full(n, np.nan)
        self.registered, self.dead_reckoned = np.zeros(n, bool), np.zeros(n, bool)
        self.correction = np.eye(4)
        self.q = np.asarray(cap.q, np.float64)
        self.q_anchor = self.q[0] if q_registered is None else np.asarray(q_registered, np.float64)

    def corrected(self) -> np.ndarray:
        """Every frame's prior corrected by the last registration (N, 4, 4)."""
        return self.correction @ self.priors

    def record(self, k: int, T_obj_cam, converged: bool, inliers: int, residual: float, *, anchored: bool, config):
        """Take frame ``k``'s registration; returns whether the frame is to be fused (registered, or dead
        reckoned: too little model to register to, or no registration has ever converged)."""
        self.residual[k] = residual
        if converged:
            self.estimates[k] = np.asarray(T_obj_cam, np.float64)
            self.correction = self.estimates[k] @ np.linalg.inv(self.priors[k])
            self.registered[k] = True
            self.q_anchor = self.q[k]
        else:
            self.estimates[k] = self.corrected()[k]
            self.dead_reckoned[k] = not (anchored or self.registered.any()) or inliers < config.min_inliers
        return bool(self.registered[k] or self.dead_reckoned[k])


def fuse_tracked(
    volume: Volume,
    cap: Capture,
    sensor: DepthSensor,
    robot,
    thin_walls: bool,
    *,
    empty_model: bool,
    anchored: bool,
    wide: bool,
    seed: int = 0,
    config: TrackingConfig = DEFAULT_TRACKING,
    prior: KinematicPrior = DEFAULT_PRIOR,
    q_registered=None,
    timings: dict | None = None,
) -> TrackedMove:
    """Register and fuse every frame of ``cap`` (see the module docstring). ``empty_model``: nothing has
    been fused yet (the first frame is fused at its prior); ``anchored``: a registration has converged
    before (else frames that fail are fused at their priors); ``wide``: the first frame follows a grasp;
    ``q_registered``: the joints of the last registered frame before this move (the kinematic prior's
    spread grows with the motion from there; None: from the move's first frame). Seconds go to
    ``timings`` ("tracking": the model's field and the registrations; "integration")."""
    clock = Clock(timings)
    n = len(cap.times)
    track = _Track(cap, q_registered)

    def fuse(idx):
        track.fused[idx] = True
        with clock("integration"):
            T = track.estimates
            return integrate_padded(
                volume, cap.depths[idx], T[idx], sensor, robot, cap.q[idx], _obj_worlds(T, cap, idx), thin_walls
            )

    start = 0 if not (empty_model or wide) else 1
    if empty_model:
        volume = fuse(np.arange(1))
    elif wide:
        with clock("tracking"):
            reg = _register_first_wide(model_field(volume), cap, track.priors, sensor, robot, config, seed)
        ok = bool(reg.converged)
        if track.record(0, reg.T_obj_cam, ok, int(reg.inliers), float(reg.residual), anchored=anchored, config=config):
            volume = fuse(np.arange(1))
        anchored = anchored or ok
    for first in range(start, n, FRAME_BATCH):
        idx = _chunk(n, first)
        sigma = prior.sigmas(np.linalg.norm(track.q[idx] - track.q_anchor, axis=1))
        with clock("tracking"):
            regs = _register_chunk(model_field(volume), cap, track.corrected(), idx, sensor, robot, config, sigma)
        keep = [
            int(k)
            for j, k in enumerate(idx[: min(FRAME_BATCH, n - first)])
            if track.record(
                int(k),
                regs.T_obj_cam[j],
                bool(regs.converged[j]),
                int(regs.inliers[j]),
                float(regs.residual[j]),
                anchored=anchored,
                config=config,
            )
        ]
        anchored = anchored or bool(track.registered.any())
        if keep:
            volume = fuse(np.asarray(keep))
    last = np.flatnonzero(track.registered)
    q_last = track.q[int(last[-1])] if len(last) else (None if q_registered is None else np.asarray(q_registered))
    return TrackedMove(
        volume, track.estimates, track.fused, track.registered, track.dead_reckoned, track.residual, anchored, q_last
    )


def hand_from_tracked(cap: Capture, move: TrackedMove) -> np.ndarray | None:
    """The object in the hand (T_hand_obj, 4x4) as the last registered frame of ``move`` puts it (with the
    kinematic hand and camera poses of that frame), or None if no frame registered."""
    registered = np.flatnonzero(move.registered)
    if len(registered) == 0:
        return None
    k = int(registered[-1])
    T_world_hand = np.asarray(cap.T_world_hands, np.float64)[k]
    T_world_cam = np.asarray(cap.T_world_cams, np.float64)[k]
    return np.linalg.inv(T_world_hand) @ T_world_cam @ np.linalg.inv(move.T_obj_cams[k])
