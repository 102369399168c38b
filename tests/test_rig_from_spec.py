"""RobotRig.from_spec: the camera, grasp frame, hand and arm links from a RobotSpec (issue 19, step 1).

References: the WAM's rig built by name prefixes (the behaviour before specs), the spec's camera pose
itself for a fixed camera, the link poses composed by hand with the offset for a camera on a link, and
the URDF's link tree walked here for the camera's mount."""

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from nbvjax.geometry import manipulator_occluder
from nbvjax.robots import RobotSpec, bundled_spec_path
from nbvjax.sim.bodies import ARM, HAND
from nbvjax.sim.rig import RobotRig, mount_links


@pytest.fixture(scope="module")
def wam_spec():
    return RobotSpec.load(bundled_spec_path("wam"))


@pytest.fixture(scope="module")
def panda_spec():
    return RobotSpec.load(bundled_spec_path("panda"))


def _random_q(robot, rng):
    lo, hi = np.asarray(robot.lower, np.float64), np.asarray(robot.upper, np.float64)
    lo, hi = np.where(np.isfinite(lo), lo, -np.pi), np.where(np.isfinite(hi), hi, np.pi)
    return lo + (hi - lo) * rng.uniform(size=len(lo))


def _same_occluder(a, b):
    for x, y in ((a.capsules.start, b.capsules.start), (a.capsules.end, b.capsules.end)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    np.testing.assert_array_equal(np.asarray(a.boxes.T_frame_box), np.asarray(b.boxes.T_frame_box))


def test_wam_from_spec_is_the_prefix_rig_bit_for_bit(wam_spec):
    old, new = RobotRig(), RobotRig.from_spec(wam_spec)
    assert sorted(old.link_bodies) == sorted(new.link_bodies)
    assert [b.label for b in old.link_bodies.values()] == [new.link_bodies[k].label for k in old.link_bodies]
    rng = np.random.default_rng(3)
    for _ in range(3):
        q = _random_q(old.robot, rng)
        a, b = old.state(q), new.state(q)
        np.testing.assert_array_equal(a.T_world_cam, b.T_world_cam)
        np.testing.assert_array_equal(a.T_world_hand, b.T_world_hand)
        _same_occluder(a.hand, b.hand)
        _same_occluder(a.arm, b.arm)


def _urdf_children(path):
    """parent link -> child links, read from the URDF's joints with ElementTree (independent of nbvjax)."""
    children: dict[str, list[str]] = {}
    for j in ET.parse(path).getroot().iter("joint"):
        parent, child = j.find("parent"), j.find("child")
        assert parent is not None and child is not None
        children.setdefault(str(parent.get("link")), []).append(str(child.get("link")))
    return children


def test_wam_mount_is_the_pan_tilt_branch(wam_spec):
    children = _urdf_children(wam_spec.urdf)
    branch, stack = [], ["ptu_base"]
    while stack:  # the pan-tilt unit's subtree, from the URDF itself
        link = stack.pop()
        branch.append(link)
        stack.extend(children.get(link, []))
    robot = wam_spec.load_robot()
    assert set(mount_links(robot, wam_spec.camera_link, wam_spec.grasp_link)) == set(branch)
    assert mount_links(robot, None, wam_spec.grasp_link) == ()


def test_panda_fixed_camera_and_hand_links(panda_spec):
    rig = RobotRig.from_spec(panda_spec)
    assert rig.fixed_camera and set(rig.hand_links) == set(panda_spec.hand_links)
    labels = {rig.robot.link_names[k]: b.label for k, b in rig.link_bodies.items()}
    assert {n for n, lab in labels.items() if lab == HAND} == set(panda_spec.hand_links)
    assert {n for n, lab in labels.items() if lab == ARM} == {f"panda_link{i}" for i in range(8)}
    rng = np.random.default_rng(0)
    for _ in range(2):
        q = _random_q(rig.robot, rng)
        st = rig.state(q)
        np.testing.assert_array_equal(st.T_world_cam, panda_spec.T_world_cam)
        ref = manipulator_occluder(rig.robot, q.astype(np.float32), panda_spec.hand_links)
        np.testing.assert_allclose(np.asarray(st.hand.boxes.T_frame_box), np.asarray(ref.boxes.T_frame_box), atol=1e-5)
        assert st.arm.capsules.start.shape[0] + st.hand.capsules.start.shape[0] == len(rig.robot.capsule_link)
    with pytest.raises(ValueError, match="fixed"):
        rig.aim_camera(rig.robot.lower, [0.5, 0.0, 0.1])


def test_camera_on_a_link_with_offset(panda_spec, tmp_path):
    offset = np.eye(4)
    offset[:3, 3] = [0.05, 0.0, 0.04]
    offset[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    data = panda_spec.to_dict()
    del data["camera_pose"]
    data.update(camera_link="panda_hand", camera_offset=offset.tolist())
    rig = RobotRig.from_spec(RobotSpec.from_dict(data))
    q = _random_q(rig.robot, np.random.default_rng(1))
    poses = rig.link_poses(q)
    np.testing.assert_allclose(rig.state(q).T_world_cam, poses[rig.robot.link_index("panda_hand")] @ offset)
    assert not rig.fixed_camera


def test_bad_input_names_the_argument(panda_spec):
    with pytest.raises(ValueError, match="spec"):
        RobotRig.from_spec("panda")
    robot = panda_spec.load_robot()
    with pytest.raises(ValueError, match="hand_links"):
        RobotRig(robot, camera_link=None, camera_pose=np.eye(4), hand_link="panda_grasp", hand_links=("nope",))
    with pytest.raises(ValueError, match="camera_pose"):
        RobotRig(robot, camera_link=None, camera_pose=np.ones((4, 4)), hand_link="panda_grasp")
    with pytest.raises(ValueError, match="either camera_link"):
        RobotRig(robot, camera_link="panda_hand", camera_pose=np.eye(4), hand_link="panda_grasp")
