"""Articulated tracking (nbvjax.tracking.articulated): joint offsets and the grasp recovered from registered
poses, checked against poses of the simulator's own error model (true joints = readings + offsets)."""

import json
import math

import numpy as np
import pytest

from nbvjax.robots import wam_default_configuration
from nbvjax.sim.realism import Realism, sample_kinematic_error, sample_slip
from nbvjax.sim.rig import RobotRig
from nbvjax.tracking.articulated import (
    ArmCalibration,
    ArmErrorModel,
    add_grasp,
    add_joint_measurements,
    add_measurements,
    corrected_joints,
    fit_calibration,
    new_calibration,
    predict_poses,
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


def test_no_measurement_prediction_is_nominal_with_the_prior_spread(world):
    robot, _, H_believed, _, qs, _, nominal = world
    calib = new_calibration(robot, H_believed)
    pred = predict_poses(robot, calib, qs[:3])
    for T, q in zip(pred.T_obj_cam, qs[:3]):
        np.testing.assert_allclose(T, nominal(q), atol=2e-5)
    # With nothing measured, the grasp's prior alone is 15 mm per axis (plus the joints' share).
    assert np.all(pred.sigma[:, 0] >= calib.model.grasp_translation_sigma)


def test_corrected_joints_and_new_grasp(world):
    robot, _, H_believed, q0, qs, truth, _ = world
    calib = fit_calibration(robot, add_measurements(new_calibration(robot, H_believed), qs[:6], truth[:6]))
    qc = corrected_joints(robot, calib, q0)
    k = [robot.joint_index(n) for n in calib.joints]
    np.testing.assert_allclose(qc[k] - q0[k], calib.offsets)
    assert np.all(qc[7:11] == q0[7:11])  # fingers untouched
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
    names = ("offsets", "grasps", "corrections", "covariance", "q", "T_obj_cam", "grasp", "weight", "tracked")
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
