"""Joint-space trajectories and the frames a moving rig captures along them (the paper fuses data along
the entire trajectory, not only at the chosen views).

A path is the straight line q(s) = q_start + s (q_end - q_start), s in [0, 1], timed with all joints
synchronised: constant speed over ``nbvjax.kinematics.trajectory_time`` (the slowest joint at its
velocity limit), or with ``acceleration_limit`` a trapezoidal profile of the same total time. Frames are
taken every 1 / ``rate_hz`` seconds from t = 0, plus the final configuration. Seconds, radians.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from nbvjax._checks import require
from nbvjax.geometry import Occluder
from nbvjax.sensor import DepthSensor
from nbvjax.sim.realism import KinematicError, Realism, apply_depth_artifacts, joint_readings, true_joints
from nbvjax.sim.render import Frame, as_rng, render
from nbvjax.sim.rig import RobotRig
from nbvjax.sim.scene import object_body
from nbvjax.sim.tracker import TrackerNoise, TrackerOutput, stack_occluders, track

__all__ = ["Capture", "capture_trajectory", "joint_path", "path_parameter"]


def path_parameter(t, duration: float, ramp: float = 0.0):
    """s(t) in [0, 1] at times ``t`` (s) of a move lasting ``duration`` s; ``ramp`` s of constant
    acceleration at each end (0: constant speed). Returns float64."""
    t = np.clip(np.asarray(t, np.float64), 0.0, duration)
    if duration <= 0:
        return np.ones_like(t)
    ramp = min(max(ramp, 0.0), duration / 2)
    if ramp == 0:
        return t / duration
    v = 1.0 / (duration - ramp)  # cruise speed in s per second
    a = v / ramp
    s = np.where(
        t < ramp,
        0.5 * a * t**2,
        np.where(t > duration - ramp, 1.0 - 0.5 * a * (duration - t) ** 2, 0.5 * a * ramp**2 + v * (t - ramp)),
    )
    return s


def joint_path(robot, q_start, q_end, rate_hz: float = 30.0, acceleration_limit: float | None = None):
    """Times (N,) s and configurations (N, dof) rad of frames along the move ``q_start`` -> ``q_end``."""
    from nbvjax.kinematics import trajectory_time

    require(np.isfinite(rate_hz) and rate_hz > 0, f"rate_hz must be positive, got {rate_hz}")
    q_start, q_end = np.asarray(q_start, np.float64), np.asarray(q_end, np.float64)
    duration = float(
        trajectory_time(
            robot, q_start.astype(np.float32), q_end.astype(np.float32), acceleration_limit=acceleration_limit
        )
    )
    ramp = 0.0
    if acceleration_limit is not None and duration > 0:
        # Trapezoid of the slowest joint: ramp = v/a, or half the move when it never reaches cruise.
        v = np.asarray(robot.velocity_limit, np.float64)
        dq = np.abs(q_end - q_start)
        j = int(np.argmax(np.where(np.isfinite(v), dq / np.where(np.isfinite(v), v, 1.0), 0.0)))
        ramp = min(v[j] / float(acceleration_limit), duration / 2)
    times = np.arange(0.0, duration, 1.0 / rate_hz)
    times = np.append(times, duration) if duration > 0 else np.zeros(1)
    s = path_parameter(times, duration, ramp)
    return times, q_start + s[:, None] * (q_end - q_start)


@dataclass(frozen=True)
class Capture:
    """Frames captured along a trajectory, ready for ``volume.integrate_frames``.

    What the robot knows: times (N,) s; q (N, dof) rad, the joint readings; depths (N, H, W) float32 m;
    T_obj_cams (N, 4, 4) float32, the object pose the robot believes (the tracker model's estimate, or with
    ``realism`` nominal forward kinematics of the readings composed with ``T_hand_obj_believed``);
    T_world_cams and T_world_hands (N, 4, 4) float64, the camera and hand poses the readings give (NaN
    hand poses for a fixed object).
    What only the simulator knows: labels (N, H, W) int8; T_obj_cams_true (N, 4, 4) float64; occluders: the
    hand in the estimated object frame with a leading axis N, or None; frames and tracks: the per-frame
    records; frame_ids (N,) int64, the frames' ids in a scan's truth log (None outside a scan).
    """

    times: np.ndarray
    q: np.ndarray
    depths: np.ndarray
    labels: np.ndarray
    T_obj_cams: np.ndarray
    T_obj_cams_true: np.ndarray
    occluders: Occluder | None
    frames: tuple[Frame, ...]
    tracks: tuple[TrackerOutput, ...]
    T_world_cams: np.ndarray
    T_world_hands: np.ndarray
    frame_ids: np.ndarray | None = None

    def with_frame_ids(self, ids) -> Capture:
        """This capture with the frames' ids in a truth log."""
        return dataclasses.replace(self, frame_ids=np.asarray(ids, np.int64))


def _believed_pose(rig: RobotRig, q_read, T_hand_obj_believed) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What the robot computes from joint readings: T_world_cam, T_world_hand (nominal forward kinematics)
    and the object pose T_obj_cam its belief ``T_hand_obj_believed`` (or None: a fixed object) gives."""
    st = rig.state(q_read)
    if T_hand_obj_believed is None:
        return st.T_world_cam, st.T_world_hand, np.full((4, 4), np.nan)
    T_obj_cam = np.linalg.inv(st.T_world_hand @ T_hand_obj_believed) @ st.T_world_cam
    return st.T_world_cam, st.T_world_hand, T_obj_cam


def _what_the_robot_knows(rig: RobotRig, scene, frame, tracked, q, q_true, sensor, active, joint_error, believed, rng):
    """One frame as the robot sees it: (depth, joint reading, T_world_cam, T_world_hand, T_obj_cam). The
    ideal rig (``active`` None) knows the rendered frame, the path's joints and the tracker model's pose;
    a realistic one gets the sensor artefacts, jittered readings and the nominal kinematics of them, the held
    object placed by the grasp it believes (``believed``)."""
    if active is None:
        hand = scene.T_world_hand if scene.T_world_hand is not None else np.full((4, 4), np.nan)
        return frame.depth, q, frame.T_world_cam, hand, tracked.T_obj_cam
    depth = apply_depth_artifacts(frame.depth, sensor, active, rng)
    q_read = joint_readings(active, q_true, rng, error=joint_error) if joint_error is not None else q
    T_world_cam, T_world_hand, T_obj_cam = _believed_pose(rig, q_read, believed)
    if not scene.held:
        T_obj_cam = np.linalg.inv(scene.T_world_obj) @ T_world_cam
    return depth, q_read, T_world_cam, T_world_hand, np.asarray(T_obj_cam, np.float32)


def capture_trajectory(
    rig: RobotRig,
    obj,
    q_start,
    q_end,
    *,
    T_hand_obj=None,
    T_world_obj=None,
    sensor: DepthSensor | None = None,
    rate_hz: float = 30.0,
    acceleration_limit: float | None = None,
    noise: bool = True,
    tracker_noise: TrackerNoise | None = None,
    rng=None,
    realism: Realism | None = None,
    joint_error: KinematicError | None = None,
    T_hand_obj_believed=None,
    **scene_kwargs,
) -> Capture:
    """Move the rig from ``q_start`` to ``q_end`` and render every frame (at ``rate_hz``) with its tracker output.

    The object is held with ``T_hand_obj`` (grasp frame) or fixed at ``T_world_obj``; ``scene_kwargs``
    go to ``RobotRig.scene`` (table, room). ``rng``: numpy Generator or seed for sensor and tracker noise.

    ``realism`` (``nbvjax.sim.Realism``, with the scan's ``joint_error``): the path is what the joint
    readings follow; the rig is rendered at the true joints, the depth gets the sensor artefacts, and the
    capture's poses are what the readings (with jitter) give by nominal kinematics, the held object placed
    by ``T_hand_obj_believed`` (default ``T_hand_obj``). Without it, today's tracker model (``tracker_noise``).
    """
    require(isinstance(rig, RobotRig), f"rig must be a RobotRig, got {type(rig).__name__}")
    rng = as_rng(rng)
    body = object_body(obj)
    times, qs = joint_path(rig.robot, q_start, q_end, rate_hz, acceleration_limit)
    believed_hand = T_hand_obj if T_hand_obj_believed is None else np.asarray(T_hand_obj_believed, np.float64)
    frames, tracks, depths, readings, cams, hands, estimates = [], [], [], [], [], [], []
    active = realism if realism is not None and not realism.is_ideal else None  # None: the ideal rig
    sensor_model = DepthSensor.primesense() if sensor is None else sensor
    for q in qs:
        q_true = q if active is None or joint_error is None else true_joints(joint_error, q)
        scene = rig.scene(q_true, body, T_hand_obj=T_hand_obj, T_world_obj=T_world_obj, **scene_kwargs)
        frame = render(scene, sensor, noise=noise, rng=rng)
        frames.append(frame)
        tracks.append(track(scene, tracker_noise, rng))
        known = _what_the_robot_knows(
            rig, scene, frame, tracks[-1], q, q_true, sensor_model, active, joint_error, believed_hand, rng
        )
        for out, value in zip((depths, readings, cams, hands, estimates), known):
            out.append(value)
    occluders = stack_occluders([t.occluder for t in tracks]) if tracks[0].occluder is not None else None
    return Capture(
        times,
        np.stack(readings),
        np.stack(depths),
        np.stack([f.labels for f in frames]),
        np.stack(estimates),
        np.stack([t.T_obj_cam_true for t in tracks]),
        occluders,
        tuple(frames),
        tuple(tracks),
        np.stack(cams),
        np.stack(hands),
    )
