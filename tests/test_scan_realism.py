"""The scan's realistic rig and tracking: the truth log's errors against hand-made poses, the ideal rig's
captures bit for bit the old ones, the simulator's true state through put-down and re-grasp, settings and
CLI flags."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nbvjax.cli import build_parser, scan_config
from nbvjax.scan import ScanConfig
from nbvjax.sim.realism import Realism
from nbvjax.sim.truth import FrameTruthLog, rotation_angle_deg


def _pose(rotvec, translation) -> np.ndarray:
    """A rigid transform from a rotation vector (Rodrigues' formula, float64) and a translation."""
    w = np.asarray(rotvec, np.float64)
    theta = np.linalg.norm(w)
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    T = np.eye(4)
    if theta > 0:
        T[:3, :3] += np.sin(theta) / theta * K + (1 - np.cos(theta)) / theta**2 * K @ K
    T[:3, 3] = translation
    return T


def test_truth_log_errors_are_those_of_known_perturbations():
    log = FrameTruthLog()
    T_mesh_cam = np.stack([_pose([0.1, 0.2 * k, 0.0], [0.5, 0.1 * k, 0.2]) for k in range(3)])
    T_mesh_hand = np.stack([_pose([0.0, 0.0, 0.3], [0.0, 0.0, 0.1])] * 3)
    T_cam_hand = np.linalg.inv(T_mesh_cam) @ T_mesh_hand  # the robot's hand belief is exact
    ids = log.add(T_mesh_cam, T_mesh_hand, T_cam_hand)
    assert ids.tolist() == [0, 1, 2]
    # The model's frame is the mesh's moved by M; frame 0 was fused at exactly its pose in that frame.
    M = _pose([0.0, 0.0, 0.05], [0.01, -0.02, 0.0])  # T_mesh_model
    T_model_cam_true = np.linalg.inv(M) @ T_mesh_cam
    np.testing.assert_allclose(log.model_to_mesh(0, T_model_cam_true[0]), M, atol=1e-12)
    # Frame 1 estimated 2 mm off along x, frame 2 rotated by 0.5 degrees about the camera's z.
    est = T_model_cam_true.copy()
    est[1, :3, 3] += [0.002, 0.0, 0.0]
    est[2] = est[2] @ _pose([0.0, 0.0, math.radians(0.5)], [0.0, 0.0, 0.0])
    center = np.array([0.01, 0.02, 0.05])  # the object's centre in the mesh frame
    errors = log.errors(ids, est, log.model_to_mesh(0, est[0]), center)
    # Translation: how far the error moves the object's centre. The shift moves it 2 mm; the turn about
    # the camera's optical axis moves it along a chord, 2 r sin(0.25 deg) at its distance r from that axis.
    r = np.linalg.norm((np.linalg.inv(T_mesh_cam[2]) @ np.append(center, 1.0))[:2])
    np.testing.assert_allclose(
        errors.translation_mm, [0.0, 2.0, 1000 * 2 * r * math.sin(math.radians(0.25))], atol=1e-9
    )
    np.testing.assert_allclose(errors.rotation_deg, [0.0, 0.0, 0.5], atol=1e-6)
    # The hand is placed from the estimate: 2 mm off for frame 1, and rotated about the camera for frame 2.
    lever = np.linalg.norm((np.linalg.inv(T_mesh_cam[2]) @ T_mesh_hand[2])[:2, 3])
    np.testing.assert_allclose(errors.hand_mm[:2], [0.0, 2.0], atol=1e-9)
    np.testing.assert_allclose(errors.hand_mm[2], 1000 * 2 * lever * math.sin(math.radians(0.25)), rtol=1e-6)
    # Where the loop says it placed the hand (model frame) wins over the believed camera-to-hand pose:
    # the true hands, one moved 3 mm along y.
    placed = np.linalg.inv(M) @ T_mesh_hand
    placed[1, 1, 3] += 0.003
    np.testing.assert_allclose(
        log.errors(ids, est, log.model_to_mesh(0, est[0]), center, placed).hand_mm, [0.0, 3.0, 0.0], atol=1e-9
    )
    summary = errors.summary()
    assert summary["pose_error_mm"] == pytest.approx(float(np.median(errors.translation_mm)))
    assert summary["pose_error_p95_mm"] == pytest.approx(np.percentile(errors.translation_mm, 95))
    restored = FrameTruthLog.from_json(log.to_json())
    np.testing.assert_array_equal(np.stack(restored.T_mesh_cam), T_mesh_cam)


def test_rotation_angle_matches_the_generating_angle():
    angles = np.array([0.0, 0.3, 1.2, 3.0])
    R = np.stack([_pose([0.0, a / math.sqrt(2), a / math.sqrt(2)], [0, 0, 0])[:3, :3] for a in angles])
    np.testing.assert_allclose(rotation_angle_deg(R), np.degrees(angles), atol=1e-6)


def test_model_frame_is_the_identity_for_exact_poses_rounded_to_float32():
    log = FrameTruthLog()
    T = _pose([0.3, -0.2, 0.1], [0.4, 0.2, 0.3])
    log.add(T[None], np.eye(4)[None], np.eye(4)[None])
    assert np.array_equal(log.model_to_mesh(0, T.astype(np.float32)), np.eye(4))


def test_scan_config_carries_realism_and_tracking_through_json():
    cfg = ScanConfig(realism=Realism.realistic(slip_translation_sigma_m=0.005), tracking=False)
    assert ScanConfig.from_json(cfg.to_json()) == cfg
    assert ScanConfig().realism == Realism.ideal() and not ScanConfig().tracking  # until tracking holds
    old = ScanConfig().to_json()
    del old["realism"], old["tracking"]
    restored = ScanConfig.from_json(old)  # saved before realism existed: the ideal rig, no tracking
    assert restored.realism.is_ideal and not restored.tracking
    with pytest.raises(ValueError, match="realism"):
        ScanConfig(realism="realistic")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="tracking"):
        ScanConfig(tracking=1)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="tracking_joint_step"):
        ScanConfig(tracking_joint_step=0.0)
    with pytest.raises(ValueError, match="align_grasps"):
        ScanConfig(align_grasps=1)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="relocate"):
        ScanConfig(relocate=1)  # type: ignore[arg-type]
    del old["align_grasps"]  # saved before the grasps were aligned: resumes with today's default
    del old["relocate"]  # saved before put-down objects could be looked at again: the default
    assert ScanConfig.from_json(old) == ScanConfig.from_json(ScanConfig().to_json())


def test_tracking_rate_keeps_every_joint_step_small():
    """Frames along a tracked move: no joint moves more than the step between two of them (the path is
    timed by the slowest joint; checked on the frames ``joint_path`` then takes), up to the sensor's rate."""
    from nbvjax.kinematics import Robot
    from nbvjax.robots import wam_bhand_urdf_path, wam_default_configuration
    from nbvjax.scan.tracked import TRACKING_MAX_RATE_HZ, tracking_rate
    from nbvjax.sim.trajectory import joint_path

    robot = Robot.from_urdf(wam_bhand_urdf_path())
    q0 = np.asarray(wam_default_configuration(robot), np.float64)
    q1 = q0.copy()
    q1[:7] += (0.3, -0.2, 0.4, 0.5, -1.0, 0.6, 2.5)
    rate = tracking_rate(robot, q0, q1, 2.0, 0.1)
    _, qs = joint_path(robot, q0, q1, rate)
    assert rate > 2.0 and np.max(np.abs(np.diff(qs, axis=0))) <= 0.1 + 1e-9
    assert tracking_rate(robot, q0, q0, 2.0, 0.1) == 2.0  # no motion: the configured rate
    assert tracking_rate(robot, q0, q1, 2.0, 1e-4) == TRACKING_MAX_RATE_HZ  # capped at the sensor's rate


def test_cli_realism_and_tracking_flags():
    parser = build_parser()
    default = scan_config(parser.parse_args(["scan"]))
    assert default.realism.is_ideal and not default.tracking
    real = scan_config(parser.parse_args(["scan", "--realism", "realistic", "--tracking"]))
    assert not real.realism.is_ideal and real.tracking
    assert not scan_config(parser.parse_args(["scan", "--no-tracking"])).tracking
    assert real.align_grasps
    assert not scan_config(parser.parse_args(["scan", "--tracking", "--no-align-grasps"])).align_grasps
    assert not real.relocate
    assert scan_config(parser.parse_args(["scan", "--tracking", "--relocate"])).relocate
    with pytest.raises(ValueError, match="--realism must be one of ideal, realistic"):
        scan_config(parser.parse_args(["scan", "--realism", "exact"]))


@pytest.fixture(scope="module")
def worlds():
    from nbvjax.sim.world import SimRig

    kw = dict(object_xy=(0.6, 0.15), object_yaw=0.0)
    return SimRig("pill_bottle", **kw), SimRig("pill_bottle", realism=Realism.realistic(), seed=3, **kw)


def _grasped(world):
    """Plan the initial grasp on a look at the object (the scan's own planner, on the seen points) and have
    the rig execute it with a guarded approach; returns the plan and the rig's result."""
    from nbvjax.rig import GraspRequest
    from nbvjax.scan.loop import APPROACH_OVERTRAVEL, APPROACH_STANDOFF, MAX_BACKOFF
    from nbvjax.scan.planning import ScanPlanner

    planner = ScanPlanner(ScanConfig(seed=0), world.sensor, world.robot, table_z=world.table_z)
    look = world.look_at_object()
    plan = planner.initial_grasps(look.depth, look.T_world_cam, world.q_home, {})[0]
    assert plan.valid
    request = GraspRequest(
        np.asarray(plan.q_arm), float(plan.hand_q[0]), APPROACH_STANDOFF, APPROACH_OVERTRAVEL, MAX_BACKOFF, plan.mode
    )
    result = world.grasp(request)
    assert result.holds
    return plan, result


@pytest.mark.slow
def test_ideal_world_captures_bit_for_bit_what_the_plain_simulator_renders(worlds):
    from nbvjax.scan.model import believed_object_poses
    from nbvjax.sim.trajectory import capture_trajectory

    ideal, _ = worlds
    ideal.restore(None)
    plan, result = _grasped(ideal)
    # The guarded approach stopped along the planned approach, where the hand truly is; the object is held
    # where that leaves it (the ideal rig: exactly where the robot believes).
    T_hand_obj = np.linalg.inv(result.T_world_hand) @ ideal.T_world_obj_rest
    np.testing.assert_allclose(ideal.T_hand_obj, T_hand_obj, atol=1e-12)
    D = np.linalg.inv(plan.T_world_hand) @ result.T_world_hand
    assert np.linalg.norm(D[:2, 3]) < 2e-3 and abs(D[2, 3]) < 0.08, D  # along the approach (IK's 1 mm aside)
    q0 = ideal.with_home_camera(result.q_arm)
    q1 = q0.copy()
    q1[:7] += 0.2
    rng = np.random.default_rng()
    rng.bit_generator.state = ideal.rng.bit_generator.state
    frames = ideal.observe(q0, q1, 2.0)
    old = capture_trajectory(
        ideal.bodies, ideal.body, q0, q1, T_hand_obj=T_hand_obj, sensor=ideal.sensor, rate_hz=2.0, rng=rng
    )
    np.testing.assert_array_equal(frames.depths, old.depths)
    np.testing.assert_array_equal(frames.q, old.q)
    np.testing.assert_allclose(believed_object_poses(frames, T_hand_obj), old.T_obj_cams, atol=1e-5)
    ideal.place(q0)
    np.testing.assert_array_equal(ideal.T_world_obj_rest, ideal.initial_state["T_world_obj_rest"])


@pytest.mark.slow
def test_realistic_world_hides_kinematic_error_slip_and_settling(worlds):
    from nbvjax.scan.model import believed_object_poses

    _, real = worlds
    real.restore(None)
    _, result = _grasped(real)
    T_hand_obj = np.linalg.inv(result.T_world_hand) @ real.T_world_obj_rest  # (what a perfect perception gives)
    q0 = real.with_home_camera(result.q_arm)
    q1 = q0.copy()
    q1[:7] += 0.2
    frames = real.observe(q0, q1, 2.0)
    T_obj_cams = believed_object_poses(frames, T_hand_obj)
    # What the robot believes is centimetres off the truth (kinematic error, slip)...
    first = (int(frames.frame_ids[0]), T_obj_cams[0])
    M = real.truth.model_to_mesh(first)
    errors = real.truth.pose_errors(frames.frame_ids, T_obj_cams, first)
    assert errors.translation_mm[0] == pytest.approx(0.0, abs=1e-3)  # the first frame defines the model frame
    assert not np.allclose(M, np.eye(4), atol=1e-3)
    assert 0.3 < np.max(errors.translation_mm) < 60.0
    # ...the readings carry jitter, and the depth the sensor artefacts (quantised disparity steps).
    from nbvjax.sim.trajectory import joint_path

    _, q_path = joint_path(real.robot, q0, q1, 2.0)
    jitter = np.abs(frames.q[:, :7] - q_path[:, :7])
    sigma = real.realism.joint_reading_jitter_rad
    assert 0 < np.max(jitter) < 6 * sigma
    z = frames.depths[frames.depths > 0].astype(np.float64)
    f, b = float(real.sensor.intrinsics.fx), float(real.sensor.baseline)
    steps = 8 * f * b / z
    np.testing.assert_allclose(steps, np.round(steps), atol=2e-3)
    before = real.T_world_obj_rest.copy()
    real.place(q0)
    moved = np.linalg.norm(real.T_world_obj_rest[:2, 3] - before[:2, 3])
    assert 1e-4 < moved < 0.05  # back where it was taken, give or take slip and settling
    np.testing.assert_allclose(real.T_world_obj_rest[2, 3], before[2, 3])  # still standing on the table
    np.testing.assert_allclose(real.T_world_obj_rest[2, :3], before[2, :3], atol=1e-12)  # upright


def test_relative_errors_ignore_a_constant_frame_error_and_catch_one_bad_frame():
    log = FrameTruthLog()
    T_mesh_cam = np.stack([_pose([0.1, 0.2 * k, 0.0], [0.5, 0.1 * k, 0.2]) for k in range(4)])
    ids = log.add(T_mesh_cam, T_mesh_cam, np.broadcast_to(np.eye(4), (4, 4, 4)), [10, 0, 5, 7])
    assert log.object_pixels == [10, 0, 5, 7]
    M = _pose([0.0, 0.0, 0.05], [0.01, -0.02, 0.0])
    center = np.array([0.01, 0.02, 0.05])
    true_model = np.linalg.inv(M) @ T_mesh_cam
    C = _pose([0.0, 0.01, 0.0], [0.003, 0.0, 0.0])  # every frame 3 mm and 0.6 deg off, alike
    rpe = log.relative_errors(ids, C @ true_model, M, center)
    assert rpe.translation_mm.shape == (3,)
    assert np.max(rpe.translation_mm) < 1e-9 and np.max(rpe.rotation_deg) < 1e-6  # a constant error cancels
    est = true_model.copy()
    est[2, :3, 3] += (0.0, 0.002, 0.0)  # one frame 2 mm off: the motions into and out of it are 2 mm off
    rpe = log.relative_errors(ids, est, M, center)
    np.testing.assert_allclose(rpe.translation_mm, [0.0, 2.0, 2.0], atol=1e-9)
    back = FrameTruthLog.from_json(log.to_json())
    assert back.object_pixels == log.object_pixels
    old = {k: v for k, v in log.to_json().items() if k != "object_pixels"}  # a log from before the counts
    assert FrameTruthLog.from_json(old).object_pixels == [-1] * 4


WELL_SEEN_PIXELS = 1000  # object pixels of a 640x480 frame that leave enough past the hand to register


@pytest.mark.slow  # ~4 min here
def test_tracking_on_the_ideal_rig_keeps_the_exact_poses():
    """The tracked fusion end to end (chunks, hand occluders, kinematic prior, bookkeeping) on the rig whose
    kinematic poses are exact: the frames that see the object are fused, consecutive fused frames are placed
    consistently (relative pose error), and registration moves the estimates no farther from the truth
    than its own accuracy (the truth log answers). The pill bottle is small and held from the side: many
    frames of a move see little of it past the fingers, and the scan's first frame, which defines the
    model's frame, may see none of it (its error, the arm tracking's, then offsets every absolute error)."""
    from nbvjax.scan import Scanner

    cfg = ScanConfig(tracking=True, max_grasps=1, max_views=2, grid=64, n_directions=16, n_rolls=1, rate_hz=4.0)
    scanner = Scanner("pill_bottle", cfg)
    state = scanner.run()
    truth = scanner.truth
    assert truth is not None
    ids, poses = state.fused_frames()
    rendered = np.arange(truth.frames_rendered)
    seen = truth.object_pixels(rendered)
    fused = np.isin(rendered, ids)
    well_seen = seen >= WELL_SEEN_PIXELS
    print("object pixels", seen.tolist(), "fused", fused.astype(int).tolist())
    assert well_seen.sum() >= 8 and fused[well_seen].mean() >= 0.8, (seen.tolist(), fused.astype(int).tolist())
    first = state.first_fused_frame()
    relative = truth.relative_pose_errors(ids, poses, first)
    errors = truth.pose_errors(ids, poses, first)
    print("relative mm", np.round(relative.translation_mm, 2).tolist(), "deg", np.round(relative.rotation_deg, 2))
    print("absolute mm", np.round(errors.translation_mm, 2).tolist(), "deg", np.round(errors.rotation_deg, 2))
    assert np.median(relative.translation_mm) < 1.0 and np.median(relative.rotation_deg) < 0.3, relative
    assert np.median(errors.translation_mm) < 2.0 and np.max(errors.translation_mm) < 6.0, errors.translation_mm
    assert np.median(errors.rotation_deg) < 1.0, errors.rotation_deg


def test_blend_weighs_the_prediction_and_the_registration_by_their_spreads():
    from nbvjax.scan.tracked import blend

    T_pred = np.eye(4)
    T_reg = np.eye(4)
    T_reg[:3, 3] = (0.004, 0.0, 0.0)
    c, s = math.cos(0.01), math.sin(0.01)
    T_reg[:2, :2] = [[c, -s], [s, c]]
    half = blend(T_pred, T_reg, (0.001, 0.002), (0.001, 0.002))
    np.testing.assert_allclose(half[:3, 3], 0.5 * T_reg[:3, 3], atol=2e-5)  # equal spreads: halfway
    assert abs(math.atan2(half[1, 0], half[0, 0]) - 0.005) < 1e-5
    np.testing.assert_allclose(blend(T_pred, T_reg, (1.0, 1.0), (0.001, 0.002)), T_reg, atol=1e-5)
    np.testing.assert_allclose(blend(T_pred, T_reg, (1e-6, 1e-6), (0.001, 0.002)), T_pred, atol=1e-5)
