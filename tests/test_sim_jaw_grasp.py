"""SimRig on the Panda spec: the fixed camera, and parallel-jaw grasps executed on the true object.

References: the spec's camera pose itself; the box's extent along the closing direction (its true width, the
jaws' gap at contact minus the pads' inner-face offset); the true object's centre in the hand frame (centred
by the complying wrist); an approach that meets nothing holds nothing. The request's JSON round trip keeps
the opening.
"""

import numpy as np
import pytest

from nbvjax.grasps.jaw_initial import jaw_initial_grasps
from nbvjax.rig.protocol import GraspRequest
from nbvjax.rig.record import grasp_request_from_json, request_json
from nbvjax.robots import RobotSpec, bundled_spec_path
from nbvjax.scan.looks import near
from nbvjax.sim.objects import box
from nbvjax.sim.world import SimRig

PAD = 2e-5  # m: the pads' inner face beyond the joint value (tests/test_hands.py)
EXTENTS = (0.05, 0.06, 0.15)


@pytest.fixture(scope="module")
def rig():
    spec = RobotSpec.load(bundled_spec_path("panda"))
    return SimRig(box(EXTENTS), object_xy=spec.object_xy, object_yaw=0.3, spec=spec, noise=False)


def _box_frame(rig):
    return rig.T_world_obj_rest


def test_fixed_camera_and_home(rig):
    spec = rig.spec
    look = rig.look_at_object()
    np.testing.assert_array_equal(look.T_world_cam, spec.T_world_cam)
    assert np.count_nonzero(near(look.depth, look.T_world_cam, rig.sensor, spec.object_xy)) > 500
    arm = [rig.robot.joint_index(j) for j in spec.arm_joints]
    np.testing.assert_array_equal(rig.q_home[arm], spec.home)
    assert rig.q_home[rig.robot.joint_index(spec.finger_joints[0])] == pytest.approx(0.04)
    np.testing.assert_array_equal(rig.with_home_camera(rig.q_home + 0.1), rig.q_home + 0.1)  # no pan-tilt


@pytest.mark.slow
def test_planned_grasp_executed_with_a_guarded_approach_holds(rig):
    rig.restore(None)
    look = rig.look_at_object()
    depth = near(look.depth, look.T_world_cam, rig.sensor, rig.spec.object_xy)
    plans = jaw_initial_grasps(depth, look.T_world_cam, rig.sensor, rig.robot, rig.hand, rig.q_home, table_z=0.0)
    plan = next(p for p in plans if p.valid and p.q_arm is not None)
    request = GraspRequest(
        q_arm=plan.q_arm, approach=0.2, overtravel=0.15, max_backoff=0.06, mode=plan.mode, opening=(0.04, 0.04)
    )
    result = rig.grasp(request)
    assert result.holds and result.hand_q.shape == (2,) and np.all(result.touching)
    # the jaws' gap is the box's true extent along the closing direction
    T_obj = _box_frame(rig)
    y = result.T_world_hand[:3, 1]
    width = float(np.max(np.abs(T_obj[:3, :3].T @ y) @ np.asarray(EXTENTS)))  # nearly face-on
    assert 2 * (result.hand_q[0] - PAD) == pytest.approx(width, abs=2e-3)
    # the true object is centred between the jaws (the wrist complied), within a millimetre
    assert rig.T_hand_obj is not None
    centre_obj = np.array([0.0, 0.0, EXTENTS[2] / 2])  # the box's centre in its mesh frame (base at z = 0)
    centre_hand = rig.T_hand_obj[:3, :3] @ centre_obj + rig.T_hand_obj[:3, 3]
    assert abs(centre_hand[1]) < 1e-3
    rig.release()


@pytest.mark.slow  # the simulator's jaw closing on a mesh (~8 s here)
def test_jaws_resting_on_the_table_close_on_a_low_object():
    """A marker-like cylinder (19 mm across) lying on the table, the gripper from above with its lowest point
    0.5 mm into the table top, as a guarded approach stops on the table (within TABLE_TOLERANCE): the jaws
    slide along the table, both hold, their gap the cylinder's diameter."""
    import trimesh

    from nbvjax.grasps.initial import TABLE_TOLERANCE
    from nbvjax.hands import ParallelHand
    from nbvjax.kinematics import Robot
    from nbvjax.robots import panda_urdf_path
    from nbvjax.sim.jaw_grasp import close_on_truth
    from nbvjax.sim.world import signed_distance

    hand = ParallelHand.from_robot(
        Robot.from_urdf(panda_urdf_path()), "panda_grasp", ("panda_finger_joint1", "panda_finger_joint2")
    )
    r = 0.0095
    cylinder = trimesh.creation.cylinder(radius=r, height=0.12, sections=64)
    T_obj = np.eye(4)
    T_obj[:3, :3] = trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])[:3, :3]  # lying along world y
    T_obj[:3, 3] = [0.5, 0.15, r]
    sdf = signed_distance(cylinder, T_obj)
    R = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # approach -z, jaws closing along x
    pts, rad = (np.asarray(a, np.float64) for a in hand.points(hand.open_opening).all_points())
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = [0.5, 0.15, -0.5 * TABLE_TOLERANCE - float(np.min((pts @ R.T)[:, 2] - rad))]
    _, opening, holds = close_on_truth(hand, T, sdf, 0.0)
    assert np.all(holds), (opening, holds)
    np.testing.assert_allclose(opening, r + PAD, atol=1e-3)


def test_closing_on_nothing_holds_nothing(rig):
    rig.restore(None)
    result = rig.grasp(GraspRequest(q_arm=rig.q_home))  # the hand at home, far above the table
    assert not result.holds and not np.any(result.touching)
    np.testing.assert_allclose(result.hand_q, 0.0, atol=1e-6)  # closed on nothing
    rig.release()


def test_request_json_keeps_the_opening():
    r = GraspRequest(q_arm=np.zeros(8), opening=(0.03, 0.03), mode="side")
    back = grasp_request_from_json(request_json(r))
    assert back.opening == (0.03, 0.03) and back.mode == "side" and back.spread == 0.0
    old = request_json(GraspRequest(q_arm=np.zeros(3), spread=0.5))
    del old["opening"]  # a recording made before the field existed
    assert grasp_request_from_json(old).opening is None
