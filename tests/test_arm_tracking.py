"""The robot registered to its own depth image (``nbvjax.tracking.arm``), against the simulator's truth.

Frames are rendered by the simulator (``nbvjax.sim``: the WAM's link bodies at the *true* joints, a held
bottle, the table and the room, PrimeSense noise) with joint offsets of the realistic rig's size; the solve
starts at the readings. The reference is the true hand pose in the camera frame (forward kinematics of the
true joints), which is what placing the held object needs.
"""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest

from nbvjax.robots import wam_default_configuration
from nbvjax.sensor import DepthSensor
from nbvjax.sim import render
from nbvjax.sim.rig import RobotRig
from nbvjax.tracking.arm import register_arm, visible_links
from nbvjax.tracking.articulated import new_calibration

SENSOR = DepthSensor.primesense()
CAMERA = "camera_optical_frame"


@pytest.fixture(scope="module")
def rig():
    return RobotRig()


def _cam_hand(rig, q):
    st = rig.state(q)
    return np.linalg.inv(st.T_world_cam) @ st.T_world_hand


def _frames(rig, n, seed):
    """n frames at offset joints: (readings (n, dof), true joints (n, dof), depths (n, H, W), joint names)."""
    robot = rig.robot
    q_read = np.asarray(wam_default_configuration(robot), np.float64)
    T_hand_obj = np.eye(4)
    T_hand_obj[2, 3] = 0.06
    joints = new_calibration(robot, T_hand_obj).joints
    idx = [robot.joint_index(j) for j in joints]
    rng = np.random.default_rng(seed)
    reads, trues, depths = [], [], []
    for k in range(n):
        offsets = rng.normal(0.0, 0.0185, len(joints))
        offsets[[joints.index("ptu_pan"), joints.index("ptu_tilt")]] = rng.normal(0.0, 0.002, 2)
        q_true = q_read.copy()
        q_true[idx] += offsets
        scene = rig.scene(q_true, "bottle", T_hand_obj=T_hand_obj)
        depths.append(render(scene, SENSOR, noise=True, rng=seed + k).depth)
        reads.append(q_read)
        trues.append(q_true)
    return np.stack(reads), np.stack(trues), np.stack(depths).astype(np.float32), joints


def test_visible_links_leave_out_the_camera_mount(rig):
    links = visible_links(rig.robot, CAMERA)
    assert "wam_link1" in links and "bhand_palm" in links and "wam_base" in links
    assert not any(name.startswith(("ptu_pan", "ptu_tilt", "camera_")) for name in links)


@pytest.mark.slow  # renders the arm and compiles its registration (~45 s here)
def test_recovers_the_hand_from_offset_readings_and_keeps_the_guess_when_blind(rig):
    """Two rendered frames and an empty one in one batch (one compile): the hand is recovered in the first
    two; nothing is seen in the third, which is not converged and keeps its guess."""
    reads, trues, depths, joints = _frames(rig, 2, seed=3)
    reads = np.concatenate([reads, reads[:1]])
    depths = np.concatenate([depths, np.zeros_like(depths[:1])])
    result = jax.device_get(
        register_arm(rig.robot, depths, reads, SENSOR, joints=joints, prior_sigma=0.02, camera_link=CAMERA)
    )
    assert result.q.shape == reads.shape and result.covariance.shape == (3, len(joints), len(joints))
    idx = [rig.robot.joint_index(j) for j in joints]
    for k in range(2):
        E0 = np.linalg.inv(_cam_hand(rig, trues[k])) @ _cam_hand(rig, reads[k])
        E = np.linalg.inv(_cam_hand(rig, trues[k])) @ _cam_hand(rig, np.asarray(result.q[k], np.float64))
        angle = math.degrees(math.acos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1)))
        assert np.linalg.norm(E0[:3, 3]) > 0.004  # the readings are millimetres to centimetres off
        assert bool(result.converged[k]) and np.linalg.norm(E[:3, 3]) <= 0.0005 and angle <= 0.5, (k, E, angle)
        err = np.asarray(result.q[k], np.float64)[idx] - trues[k][idx]
        sd = np.sqrt(np.diag(result.covariance[k]))
        assert np.all(np.abs(err) <= 3 * sd), (err, sd)  # the covariance covers the error
    assert not bool(result.converged[2])
    np.testing.assert_allclose(np.asarray(result.q[2]), reads[2], atol=1e-6)


def test_bad_input_raises(rig):
    robot = rig.robot
    q = np.asarray(wam_default_configuration(robot), np.float64)[None]
    depth = np.zeros((1, SENSOR.intrinsics.height, SENSOR.intrinsics.width), np.float32)
    joints = ("wam_j1", "wam_j2")
    with pytest.raises(ValueError, match="depths"):
        register_arm(robot, depth[:, :10], q, SENSOR, joints=joints, prior_sigma=0.02, camera_link=CAMERA)
    with pytest.raises(ValueError, match="q_guesses"):
        register_arm(robot, depth, q * np.nan, SENSOR, joints=joints, prior_sigma=0.02, camera_link=CAMERA)
    with pytest.raises(ValueError, match="prior_sigma"):
        register_arm(robot, depth, q, SENSOR, joints=joints, prior_sigma=(0.02, 0.02, 0.02), camera_link=CAMERA)
    with pytest.raises(ValueError, match="prior_sigma"):
        register_arm(robot, depth, q, SENSOR, joints=joints, prior_sigma=-1.0, camera_link=CAMERA)
    with pytest.raises(ValueError, match="camera_link"):
        register_arm(robot, depth, q, SENSOR, joints=joints, prior_sigma=0.02, camera_link="nope")
    with pytest.raises(ValueError, match="joint"):
        register_arm(robot, depth, q, SENSOR, joints=("nope",), prior_sigma=0.02, camera_link=CAMERA)
