"""Robot rig rendering (labels vs the occluder's signed distance), tracker output and trajectories."""

import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest
from analytic import look_at_matrix

from nbvjax.camera import pixel_rays
from nbvjax.kinematics import trajectory_time
from nbvjax.robots import wam_default_configuration
from nbvjax.sensor import DepthSensor
from nbvjax.sim import ARM, HAND, OBJECT, render
from nbvjax.sim.rig import RobotRig
from nbvjax.sim.tracker import TrackerNoise, track
from nbvjax.sim.trajectory import capture_trajectory, joint_path

SENSOR = DepthSensor.primesense()
T_HAND_OBJ = np.eye(4)
T_HAND_OBJ[2, 3] = 0.04  # object base 4 cm in front of the palm, along the approach axis


@pytest.fixture(scope="module")
def rig():
    return RobotRig()


def _points_world(frame, mask):
    rays = np.asarray(pixel_rays(SENSOR.intrinsics), np.float64)
    p_cam = frame.depth[mask][:, None] * rays[mask]
    T = frame.T_world_cam
    return p_cam @ T[:3, :3].T + T[:3, 3]


def test_hand_and_arm_pixels_lie_on_their_primitives(rig):
    q = np.asarray(wam_default_configuration(rig.robot), np.float64)
    st = rig.state(q)
    hand_pos = st.T_world_hand[:3, 3]
    T_world_cam = look_at_matrix(hand_pos + np.array([0.0, -0.9, -0.2]), hand_pos - np.array([0.0, 0.0, 0.1]))
    scene = rig.scene(q, "bottle", T_hand_obj=T_HAND_OBJ, T_world_cam=T_world_cam)
    frame = render(scene, SENSOR, noise=False)
    for label, occ in ((HAND, st.hand), (ARM, st.arm)):
        mask = (frame.labels == label) & (frame.depth > 0)
        assert mask.sum() > 200, label
        sdf = np.asarray(occ.signed_distance(jnp.asarray(_points_world(frame, mask), jnp.float32)))
        assert np.abs(sdf).max() < 5e-4, (label, np.abs(sdf).max())
    obj = (frame.labels == OBJECT) & (frame.depth > 0)
    assert obj.sum() > 200
    # Object pixels, taken to the object frame, lie on the object mesh.
    p_obj = (
        _points_world(frame, obj) @ np.linalg.inv(scene.T_world_obj)[:3, :3].T + np.linalg.inv(scene.T_world_obj)[:3, 3]
    )
    _, dist, _ = __import__("trimesh").proximity.closest_point(scene.object_mesh, p_obj[::10])
    assert dist.max() < 1e-4


@pytest.mark.slow
def test_tracker_output_is_consistent_and_noise_has_its_std(rig):
    q = np.asarray(wam_default_configuration(rig.robot), np.float64)
    scene = rig.scene(q, "mug", T_hand_obj=T_HAND_OBJ)
    out = track(scene)
    assert out.occluder is not None and scene.hand is not None
    expected = np.linalg.inv(rig.state(q).T_world_hand @ T_HAND_OBJ) @ scene.T_world_cam
    np.testing.assert_allclose(out.T_obj_cam, expected, atol=1e-5)
    # The hand occluder in the object frame is the world hand moved by T_obj_world.
    pts_world = rig.state(q).T_world_hand[:3, 3] + np.random.default_rng(0).normal(0, 0.05, (200, 3))
    pts_obj = pts_world @ np.linalg.inv(scene.T_world_obj)[:3, :3].T + np.linalg.inv(scene.T_world_obj)[:3, 3]
    np.testing.assert_allclose(
        np.asarray(out.occluder.signed_distance(jnp.asarray(pts_obj, jnp.float32))),
        np.asarray(scene.hand.signed_distance(jnp.asarray(pts_world, jnp.float32))),
        atol=1e-5,
    )
    rng = np.random.default_rng(1)
    for noise, check in ((TrackerNoise(translation_sigma=0.003), "t"), (TrackerNoise(rotation_sigma=0.01), "r")):
        errors = []
        for _ in range(1500):
            est = track(scene, noise, rng).T_obj_cam.astype(np.float64)
            delta = np.linalg.inv(est) @ out.T_obj_cam_true  # T_cam_obj_est @ T_obj_cam_true = exp(xi)
            log = np.asarray(jaxlie.SE3.from_matrix(jnp.asarray(delta, jnp.float32)).log())
            errors.append(log[:3] if check == "t" else log[3:])
        std = np.std(np.asarray(errors), axis=0)
        target = noise.translation_sigma if check == "t" else noise.rotation_sigma
        np.testing.assert_allclose(std, target, rtol=0.1)


def test_joint_path_timing(rig):
    q0 = np.asarray(wam_default_configuration(rig.robot), np.float64)
    q1 = q0.copy()
    q1[0] += 0.4
    q1[3] -= 0.2
    times, qs = joint_path(rig.robot, q0, q1, rate_hz=30.0)
    duration = float(trajectory_time(rig.robot, q0.astype(np.float32), q1.astype(np.float32)))
    assert times[-1] == pytest.approx(duration) and duration > 0
    np.testing.assert_allclose(np.diff(times)[:-1], 1 / 30.0)
    np.testing.assert_allclose(qs[0], q0)
    np.testing.assert_allclose(qs[-1], q1, atol=1e-6)
    speed = np.abs(np.diff(qs, axis=0)) / np.diff(times)[:, None]
    v = np.asarray(rig.robot.velocity_limit)
    assert np.all(speed <= np.where(np.isfinite(v), v, np.inf) * (1 + 1e-5))


def test_capture_follows_the_hand(rig):
    q0 = np.asarray(wam_default_configuration(rig.robot), np.float64)
    q1 = q0.copy()
    q1[0] += 0.2
    cap = capture_trajectory(rig, "pill_bottle", q0, q1, T_hand_obj=T_HAND_OBJ, rate_hz=20.0, rng=0)
    n = len(cap.times)
    assert n >= 3 and cap.depths.shape == (n, 480, 640) and cap.T_obj_cams.shape == (n, 4, 4)
    assert cap.occluders is not None and cap.occluders.capsules.start.shape[0] == n
    for k in (0, n - 1):
        st = rig.state(cap.q[k])
        expected = np.linalg.inv(st.T_world_hand @ T_HAND_OBJ) @ st.T_world_cam
        np.testing.assert_allclose(cap.T_obj_cams[k], expected, atol=1e-5)
    assert not np.allclose(cap.T_obj_cams[0], cap.T_obj_cams[-1], atol=1e-3)
