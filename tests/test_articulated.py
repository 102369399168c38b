"""Articulated tracking (nbvjax.tracking.articulated): joint offsets and the grasp recovered from registered
poses, checked against poses of the simulator's own error model (true joints = readings + offsets)."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from nbvjax.robots import wam_default_configuration
from nbvjax.sim.realism import Realism, sample_kinematic_error, sample_slip
from nbvjax.sim.rig import RobotRig
from nbvjax.tracking.articulated import (
    DEFINING_WEIGHT,
    ArmCalibration,
    ArmErrorModel,
    add_grasp,
    add_joint_measurements,
    add_measurements,
    blend_information,
    commanded_joints,
    corrected_joints,
    fit_calibration,
    floor_whitening,
    new_calibration,
    predict_poses,
    registration_information,
)


@pytest.fixture(scope="module")
def world():
    rig = RobotRig()
    robot = rig.robot
    rng = np.random.default_rng(3)
    error = sample_kinematic_error(Realism.realistic(), robot, rng)
    H_believed = np.eye(4)
    H_believed[:3, 3] = (0.0, 0.0, 0.09)
    H_true = H_believed @ sample_slip(Realism.realistic(), rng)
    q0 = np.asarray(wam_default_configuration(robot), np.float64)

    def true_pose(q):  # T_obj_cam of the physical rig at readings q (no jitter)
        st = rig.state(q + error.joint_offsets)
        return np.linalg.inv(st.T_world_hand @ H_true) @ st.T_world_cam

    def nominal(q):
        st = rig.state(q)
        return np.linalg.inv(st.T_world_hand @ H_believed) @ st.T_world_cam

    model_from_true = nominal(q0) @ np.linalg.inv(true_pose(q0))  # the first frame defines the model frame
    arm = np.zeros(robot.num_joints)
    arm[:7] = (0.5, -0.4, 0.6, 0.5, -0.9, 0.8, 2.0)
    qs = q0 + np.linspace(-1.0, 1.0, 24)[:, None] * arm
    truth = np.stack([model_from_true @ true_pose(q) for q in qs])
    return robot, error, H_believed, q0, qs, truth, nominal


def _error_mm(T, T_ref):
    return 1e3 * np.linalg.norm((T @ np.linalg.inv(T_ref))[:3, 3])


def test_offsets_recovered_and_predictions_beat_nominal_kinematics(world):
    robot, error, H_believed, q0, qs, truth, nominal = world
    train, held_out = np.arange(0, 24, 2), np.arange(1, 24, 2)
    calib = new_calibration(robot, H_believed)
    calib = add_measurements(calib, q0[None], nominal(q0)[None])  # the first frame, as the scan adds it
    calib = fit_calibration(robot, add_measurements(calib, qs[train], truth[train]))
    pred = predict_poses(robot, calib, qs[held_out])
    ours = [_error_mm(T, Tt) for T, Tt in zip(pred.T_obj_cam, truth[held_out])]
    kinematic = [_error_mm(nominal(q), Tt) for q, Tt in zip(qs[held_out], truth[held_out])]
    assert max(kinematic) > 10.0  # the test means something: nominal kinematics are centimetres off
    assert max(ours) < 0.5
    # The spread reported covers the error actually made, and is far below the kinematic one.
    assert np.all(pred.sigma[:, 0] < 3e-3)
    assert np.all(np.array(ours) < 1e3 * 4 * pred.sigma[:, 0])
    # The wrist's roll (j7) is absorbed by the grasp; the other joints' offsets are recovered.
    est = dict(zip(calib.joints, calib.offsets))
    true = dict(zip(robot.joint_names, error.joint_offsets))
    for j in ("wam_j2", "wam_j3", "wam_j4"):
        assert abs(est[j] - true[j]) < 0.25 * abs(true[j]) + 2e-3


@pytest.mark.slow  # its own jitted prediction program (~12 s here)
def test_no_measurement_prediction_is_nominal_with_the_prior_spread(world):
    robot, _, H_believed, _, qs, _, nominal = world
    calib = new_calibration(robot, H_believed)
    pred = predict_poses(robot, calib, qs[:3])
    for T, q in zip(pred.T_obj_cam, qs[:3]):
        np.testing.assert_allclose(T, nominal(q), atol=2e-5)
    # With nothing measured, the grasp's prior alone is 15 mm per axis (plus the joints' share).
    assert np.all(pred.sigma[:, 0] >= calib.model.grasp_translation_sigma)


@pytest.mark.slow  # compiles the arm fit's grasp update (~11 s here)
def test_corrected_joints_and_new_grasp(world):
    robot, _, H_believed, q0, qs, truth, _ = world
    calib = fit_calibration(robot, add_measurements(new_calibration(robot, H_believed), qs[:6], truth[:6]))
    qc = corrected_joints(robot, calib, q0)
    k = [robot.joint_index(n) for n in calib.joints]
    np.testing.assert_allclose(qc[k] - q0[k], calib.offsets)
    assert np.all(qc[7:11] == q0[7:11])  # fingers untouched
    np.testing.assert_allclose(commanded_joints(robot, calib, qc), q0, atol=1e-12)  # the inverse
    H2 = H_believed.copy()
    H2[:3, 3] += 0.01
    two = add_grasp(calib, H2)
    assert two.num_grasps == 2 and two.covariance.shape == (len(calib.joints) + 12,) * 2
    np.testing.assert_allclose(two.hand_from_object(), H2)
    np.testing.assert_allclose(two.hand_from_object(0), calib.hand_from_object(0))


def test_json_round_trip_is_exact(world):
    robot, _, H_believed, _, qs, truth, _ = world
    calib = fit_calibration(robot, add_measurements(new_calibration(robot, H_believed), qs[:4], truth[:4]))
    back = ArmCalibration.from_json(json.loads(json.dumps(calib.to_json())))
    J = len(calib.joints)
    calib = add_joint_measurements(robot, calib, qs[:2], qs[:2] + 0.001, np.broadcast_to(1e-6 * np.eye(J), (2, J, J)))
    calib = add_measurements(fit_calibration(robot, calib), qs[4:5], truth[4:5], tracked=True, weight=3.0)
    back = ArmCalibration.from_json(json.loads(json.dumps(calib.to_json())))
    names = (
        "offsets",
        "grasps",
        "corrections",
        "covariance",
        "q",
        "T_obj_cam",
        "grasp",
        "weight",
        "tracked",
        "whitening",
    )
    for name in names + ("joint_information", "joint_vector"):
        assert np.array_equal(getattr(back, name), getattr(calib, name)), name
    assert back.joints == calib.joints and back.model == calib.model


def test_measurements_are_thinned_per_grasp(world):
    robot, _, H_believed, _, qs, truth, _ = world
    calib = new_calibration(robot, H_believed, ArmErrorModel(max_measurements=5))
    calib = add_measurements(calib, qs[:12], truth[:12])
    assert len(calib.q) == 5 and np.array_equal(calib.q[0], qs[0]) and np.array_equal(calib.q[-1], qs[11])


def test_bad_input(world):
    robot, _, H_believed, _, qs, truth, _ = world
    with pytest.raises(ValueError, match="T_hand_obj"):
        new_calibration(robot, np.eye(3))
    with pytest.raises(ValueError, match="unknown actuated joint"):
        new_calibration(robot, H_believed, joints=("wam_j1", "elbow"))
    with pytest.raises(ValueError, match="joint_offset_sigma"):
        ArmErrorModel(joint_offset_sigma=-1.0)
    calib = new_calibration(robot, H_believed)
    with pytest.raises(ValueError, match="as many rows"):
        add_measurements(calib, qs[:2], truth[:3])
    bad = qs[:1].copy()
    bad[0, 0] = math.nan
    with pytest.raises(ValueError, match="q must be finite"):
        predict_poses(robot, calib, bad)


def test_joint_measurements_give_the_offsets(world):
    """Measured joints alone (z = q_true - q_read plus noise) recover the offsets within their spread, and the
    information is forgotten over ``joint_memory`` frames (a constant offset is still found)."""
    robot, error, H_believed, _, qs, _, _ = world
    calib = new_calibration(robot, H_believed)
    J = len(calib.joints)
    k = [robot.joint_index(n) for n in calib.joints]
    rng = np.random.default_rng(0)
    sd = 0.002
    q_true = qs + error.joint_offsets
    measured = q_true.copy()
    measured[:, k] += rng.normal(0.0, sd, (len(qs), J))
    C = np.broadcast_to(sd**2 * np.eye(J), (len(qs), J, J))
    calib = fit_calibration(robot, add_joint_measurements(robot, calib, qs, measured, C))
    err = calib.offsets - error.joint_offsets[k]
    spread = np.sqrt(np.diag(calib.covariance)[:J])
    assert np.all(np.abs(err) <= 4 * spread), (err, spread)
    # Forgetting: the information is that of about joint_memory frames, not of all 24.
    single = 1.0 / (sd**2 + calib.model.reading_jitter**2)
    assert np.all(np.diag(calib.joint_information) < 1.01 * calib.model.joint_memory * single)
    assert np.all(np.diag(calib.joint_information) > 0.5 * calib.model.joint_memory * single)


def test_tracked_rows_inform_the_grasp_only(world):
    """A pose measured at measured joints pins the grasp, not the offsets; predicting at measured joints uses
    their covariance."""
    robot, error, H_believed, _, qs, truth, _ = world
    calib = new_calibration(robot, H_believed)
    J = len(calib.joints)
    q_true = qs + error.joint_offsets
    calib = fit_calibration(robot, add_measurements(calib, q_true[:8], truth[:8], tracked=True))
    np.testing.assert_allclose(calib.offsets, 0.0, atol=1e-9)  # nothing said about the offsets
    C = np.broadcast_to(1e-8 * np.eye(J), (4, J, J))
    pred = predict_poses(robot, calib, q_true[8:12], tracked=np.ones(4, bool), joint_covariance=C)
    assert max(_error_mm(T, Tt) for T, Tt in zip(pred.T_obj_cam, truth[8:12])) < 0.3
    assert np.all(pred.sigma[:, 0] < 2e-3)
    with pytest.raises(ValueError, match="joint_covariance"):
        predict_poses(robot, calib, q_true[:1], tracked=np.ones(1, bool))


def _plane_information(n_points=400, seed=0):
    """The point-to-plane information of points on the object-frame plane z = 0.05 with normal +z (a box face
    seen square on), 1 mm axial sigma: it sees z translation and the tilts about x and y, nothing else."""
    rng = np.random.default_rng(seed)
    x = np.column_stack([rng.uniform(-0.05, 0.05, (n_points, 2)), np.full(n_points, 0.05)])
    n = np.tile([0.0, 0.0, 1.0], (n_points, 1))
    g = np.concatenate([n, np.cross(x, n)], axis=1)
    return g.T @ g / 1e-6


def test_registration_information_is_the_floor_where_seen_and_nothing_where_not():
    model = ArmErrorModel()
    F = floor_whitening(model).T @ floor_whitening(model)
    strong = registration_information(1e6 * F * 64.0, model)  # seen a million times better than the floor
    np.testing.assert_allclose(strong.T @ strong, F, rtol=2e-6)
    info = _plane_information()
    W = registration_information(info, model)
    # Closed form where the plane sees: C = F^-1 + 64 I^-1 on the seen block (z, tilt x, tilt y).
    seen = [2, 3, 4]
    C_seen = np.linalg.inv(F)[np.ix_(seen, seen)] + 64.0 * np.linalg.inv(info[np.ix_(seen, seen)])
    np.testing.assert_allclose((W.T @ W)[np.ix_(seen, seen)], np.linalg.inv(C_seen), rtol=1e-6)
    for unseen in ([1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0], [0, 0, 0, 0, 0, 1]):  # slide x, y; turn about z
        assert np.linalg.norm(W @ np.asarray(unseen, float)) < 1e-6 * np.linalg.norm(W[:, 2])
    with pytest.raises(ValueError, match="information"):
        registration_information(np.eye(5), model)


def test_blend_keeps_the_prediction_where_the_registration_cannot_see():
    T_pred, T_reg = np.eye(4), np.eye(4)
    T_reg[:3, 3] = (0.004, 0.0, 0.003)  # 4 mm along the face (unseen) and 3 mm off it (seen)
    P = np.diag([1e-6] * 3 + [1e-5] * 3)
    W = registration_information(_plane_information(), ArmErrorModel())
    T = blend_information(T_pred, T_reg, P, W.T @ W)
    assert abs(T[0, 3]) < 1e-6  # the slide the face cannot see: the prediction's
    seen_gain = 1e-6 * (W.T @ W)[2, 2] / (1.0 + 1e-6 * (W.T @ W)[2, 2])  # the z block decouples here
    assert abs(T[2, 3] - 0.003 * seen_gain) < 2e-5


def test_a_measurement_that_cannot_see_a_slide_does_not_move_the_grasp_along_it(world):
    robot, _, H_believed, _, qs, _, nominal = world
    # Every frame sees the object shifted 6 mm along the object frame's x, which the measurement cannot see.
    shift = np.eye(4)
    shift[0, 3] = 0.006
    T = np.stack([shift @ nominal(q) for q in qs[:6]])
    W_plane = np.broadcast_to(registration_information(_plane_information(), ArmErrorModel()), (6, 6, 6))
    blind = fit_calibration(robot, add_measurements(new_calibration(robot, H_believed), qs[:6], T, whitening=W_plane))
    seeing = fit_calibration(robot, add_measurements(new_calibration(robot, H_believed), qs[:6], T))
    x_move = [abs(c.hand_from_object()[:3, 3] - H_believed[:3, 3]).max() for c in (blind, seeing)]
    assert x_move[0] < 1e-4 and x_move[1] > 3e-3, x_move


def test_the_defining_frame_at_its_readings_keeps_later_frames_in_its_model_frame(world):
    """The scan's first frame defines the model frame at the pose its measured joints give. Those joints may
    be off (on an empty model the hand's pixels cannot be told from the object's, so the arm is fitted to the
    far links alone). Entered at its readings (the scan's way), with every frame's measured joints informing
    the offsets, later frames are predicted in that model frame to a fraction of a millimetre. Entered at
    its measured joints as exact, the defining frame freezes their error into the grasp, and later frames
    land millimetres off."""
    robot, error, H_believed, q0, qs, truth, nominal = world
    calib0 = new_calibration(robot, H_believed)
    J = len(calib0.joints)
    k = [robot.joint_index(n) for n in calib0.joints]
    bias = np.zeros(robot.num_joints)
    bias[k] = np.random.default_rng(5).normal(0.0, 0.004, J)  # rad: the first frame's joint measurement
    q_meas0 = q0 + error.joint_offsets + bias
    est0 = nominal(q_meas0)  # its pose at the measured joints and the believed grasp
    gauge = est0 @ np.linalg.inv(nominal(q0))  # truth maps into the model frame est0 defines
    later = np.arange(8)
    expected = np.stack([gauge @ T for T in truth[later]])
    C = np.broadcast_to(1e-8 * np.eye(J), (len(later), J, J))
    measured = qs[later] + error.joint_offsets  # the later frames' joints, measured well
    errors = {}
    for name, row_q, tracked in (("readings", q0, False), ("measured", q_meas0, True)):
        calib = add_joint_measurements(robot, calib0, q0[None], q_meas0[None], 4 * 0.004**2 * np.eye(J)[None])
        calib = add_measurements(calib, row_q[None], est0[None], tracked=tracked, weight=DEFINING_WEIGHT)
        calib = fit_calibration(robot, add_joint_measurements(robot, calib, qs[later], measured, C))
        pred = predict_poses(robot, calib, qs[later])
        errors[name] = max(_error_mm(T, Te) for T, Te in zip(pred.T_obj_cam, expected))
    assert errors["readings"] < 0.5, errors
    assert errors["measured"] > 2.0, errors


@pytest.mark.slow  # the Panda's rig and arm fit compiled anew (~35 s here)
def test_a_fixed_camera_on_another_robot_is_the_root_link_with_its_pose():
    """The Panda's camera stands beside the table (``camera_pose``): the model composes the root link with
    that T_world_cam (``ArmErrorModel.camera_offset``, as ``ScanRobot.arm_error_model`` gives it). Checked
    against the simulator's own rig (``RobotRig.state``): with nothing measured the prediction is nominal
    kinematics, and poses registered under the Panda's joint offsets recover them."""
    from nbvjax.robots import RobotSpec
    from nbvjax.scan.robot_links import scan_robot

    spec = RobotSpec.load(Path(__file__).resolve().parents[1] / "robots" / "panda.toml")
    rig = RobotRig.from_spec(spec)
    robot = rig.robot

    class _Rig:  # what scan_robot reads of a rig
        pass

    holder = _Rig()
    holder.spec, holder.robot = spec, robot  # pyright: ignore[reportAttributeAccessIssue]
    model = scan_robot(holder).arm_error_model()
    assert model.camera_link == robot.link_names[0] and model.hand_link == spec.grasp_link
    T_world_cam = spec.T_world_cam
    assert T_world_cam is not None
    np.testing.assert_allclose(model.T_link_cam, T_world_cam)
    rng = np.random.default_rng(5)
    error = sample_kinematic_error(Realism.realistic(), robot, rng, arm_joints=spec.arm_joints, camera_joints=())
    H = np.eye(4)
    H[:3, 3] = (0.0, 0.0, 0.02)
    q0 = np.zeros(robot.num_joints)
    q0[[robot.joint_index(n) for n in spec.arm_joints]] = spec.home

    def pose(q, offsets):  # T_obj_cam of the rig at joints q + offsets
        st = rig.state(q + offsets)
        return np.linalg.inv(st.T_world_hand @ H) @ st.T_world_cam

    arm = np.zeros(robot.num_joints)
    arm[[robot.joint_index(n) for n in spec.arm_joints]] = (0.4, -0.3, 0.5, 0.4, -0.6, 0.5, 1.0)
    qs = q0 + np.linspace(-0.5, 0.5, 16)[:, None] * arm
    calib = new_calibration(robot, H, model)
    assert set(calib.joints) == set(spec.arm_joints)  # a fixed camera: only the joints that move the hand
    for T, q in zip(predict_poses(robot, calib, qs[:3]).T_obj_cam, qs[:3]):
        np.testing.assert_allclose(T, pose(q, 0.0), atol=5e-5)
    model_from_true = pose(q0, 0.0) @ np.linalg.inv(pose(q0, error.joint_offsets))
    truth = np.stack([model_from_true @ pose(q, error.joint_offsets) for q in qs])
    calib = add_measurements(calib, q0[None], pose(q0, 0.0)[None])
    calib = fit_calibration(robot, add_measurements(calib, qs[::2], truth[::2]))
    pred = predict_poses(robot, calib, qs[1::2]).T_obj_cam
    ours = [_error_mm(T, Tt) for T, Tt in zip(pred, truth[1::2])]
    kinematic = [_error_mm(pose(q, 0.0), Tt) for q, Tt in zip(qs[1::2], truth[1::2])]
    assert max(kinematic) > 5.0 and max(ours) < 0.5, (kinematic, ours)
