"""RobotSpec (robots as data, issue 19): the bundled TOMLs, the generated Panda URDF against an independent
modified-DH product from shared/facts.md (and pytorch-kinematics), validation errors naming the key and the
file, the TOML round trip, and a URDF with mesh collision geometry."""

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from analytic import rot_x as _rx
from analytic import rot_z as _rz
from analytic import translate as _t

from nbvjax import forward_kinematics
from nbvjax.robots import (
    HAND_FINGER_JOINTS,
    HAND_LINKS,
    PANDA_VIEW_RANGE,
    PANDA_VIEW_TARGET,
    REQUIRED_KEYS,
    WAM_ARM_JOINTS,
    WAM_HOME,
    WAM_UPPER,
    RobotSpec,
    RobotSpecError,
    bundled_spec_path,
    panda_camera_pose,
    panda_urdf_text,
)
from nbvjax.robots.spec_values import toml_text

ROBOTS = Path(__file__).parents[1] / "robots"


# Written out again from shared/facts.md (not imported from nbvjax.robots): a, d, alpha per joint.
PANDA_DH = [
    (0, 0.333, 0),
    (0, 0, -math.pi / 2),
    (0, 0.316, math.pi / 2),
    (0.0825, 0, math.pi / 2),
    (-0.0825, 0.384, -math.pi / 2),
    (0, 0, math.pi / 2),
    (0.088, 0, math.pi / 2),
]
PANDA_LOWER = [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]
PANDA_UPPER = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]
PANDA_VEL = [2.175] * 4 + [2.61] * 3


@pytest.fixture(scope="module")
def panda():
    return RobotSpec.load(ROBOTS / "panda.toml")


@pytest.fixture(scope="module")
def panda_robot(panda):
    return panda.load_robot()


def random_q(robot, n, seed):
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(robot.lower, np.float64), np.asarray(robot.upper, np.float64)
    return lo + (hi - lo) * rng.uniform(size=(n, robot.num_joints))


def test_wam_spec_is_todays_rig():
    from nbvjax.scan.config import ScanConfig
    from nbvjax.sim.scene import Table

    spec = RobotSpec.load(bundled_spec_path("wam"))
    assert spec.urdf == (ROBOTS / "wam_bhand.urdf").resolve()
    assert (spec.hand, spec.grasp_link, spec.camera_link) == ("barrett", "bhand_grasp", "camera_optical_frame")
    assert spec.finger_joints == HAND_FINGER_JOINTS and spec.hand_links == HAND_LINKS
    assert spec.arm_joints == WAM_ARM_JOINTS
    assert spec.home == tuple(min(v, u) for v, u in zip(WAM_HOME, WAM_UPPER))
    assert spec.table_height == Table().top_z and spec.object_xy == ScanConfig().object_xy
    np.testing.assert_array_equal(spec.T_link_cam, np.eye(4))
    assert spec.camera_joints == ("ptu_pan", "ptu_tilt") and not spec.eye_in_hand  # the camera is not on the arm


def test_panda_spec_and_camera(panda, panda_robot):
    from nbvjax.robots import PANDA_ARM_JOINTS, PANDA_HOME, PANDA_OBJECT_XY

    assert (panda.hand, panda.grasp_link) == ("parallel", "panda_grasp")
    assert panda.finger_joints == ("panda_finger_joint1", "panda_finger_joint2")
    assert panda.arm_joints == PANDA_ARM_JOINTS and panda.home == PANDA_HOME
    assert panda.object_xy == PANDA_OBJECT_XY and panda.camera_link is None and panda.camera_joints == ()
    T = panda.T_world_cam
    assert T is not None
    np.testing.assert_allclose(T, panda_camera_pose(), atol=1e-12)
    R = T[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(T[:3, 3] + PANDA_VIEW_RANGE * R[:, 2], PANDA_VIEW_TARGET, atol=1e-12)
    assert R[2, 0] == 0 and R[2, 1] < 0  # image x horizontal, image down = world down
    # The object standing on the table is in the camera's view (57 x 43 deg) for the first look.
    obj = np.array([*panda.object_xy, 0.05, 1.0])
    p = np.linalg.inv(T) @ obj
    assert p[2] > 0.5 and abs(p[0] / p[2]) < math.tan(math.radians(28)) and abs(p[1] / p[2]) < math.tan(0.37)


def test_committed_panda_urdf_is_the_generated_one():
    assert (ROBOTS / "panda.urdf").read_text() == panda_urdf_text()


def test_panda_limits_are_facts(panda_robot):
    r = panda_robot
    idx = [r.joint_index(f"panda_joint{i}") for i in range(1, 8)]
    np.testing.assert_allclose(np.asarray(r.lower)[idx], PANDA_LOWER, atol=1e-6)
    np.testing.assert_allclose(np.asarray(r.upper)[idx], PANDA_UPPER, atol=1e-6)
    np.testing.assert_allclose(np.asarray(r.velocity_limit)[idx], PANDA_VEL, atol=1e-6)
    k = r.joint_index("panda_finger_joint1")
    assert (float(r.lower[k]), float(r.upper[k])) == pytest.approx((0.0, 0.04))
    assert "panda_finger_joint2" not in r.joint_names  # a mimic joint, not actuated


def test_panda_fk_matches_modified_dh_table(panda_robot):
    r = panda_robot
    q = random_q(r, 16, seed=5)
    T = np.asarray(forward_kinematics(r, q.astype(np.float32)), np.float64)
    L = r.link_names.index
    for b in range(len(q)):
        D = np.eye(4)
        for i, (a, d, alpha) in enumerate(PANDA_DH):
            qi = q[b, r.joint_index(f"panda_joint{i + 1}")]
            D = D @ _rx(alpha) @ _t(a, 0, 0) @ _rz(qi) @ _t(0, 0, d)  # modified (Craig) DH
            np.testing.assert_allclose(T[b, L(f"panda_link{i + 1}")], D, atol=2e-5)
        flange = D @ _t(0, 0, 0.107)
        hand = flange @ _rz(-math.pi / 4)
        w = q[b, r.joint_index("panda_finger_joint1")]
        np.testing.assert_allclose(T[b, L("panda_link8")], flange, atol=2e-5)
        np.testing.assert_allclose(T[b, L("panda_grasp")], hand @ _t(0, 0, 0.1034), atol=2e-5)
        np.testing.assert_allclose(T[b, L("panda_leftfinger")], hand @ _t(0, w, 0.0584), atol=2e-5)
        np.testing.assert_allclose(T[b, L("panda_rightfinger")], hand @ _t(0, -w, 0.0584), atol=2e-5)


def test_panda_fk_matches_pytorch_kinematics(panda, panda_robot):
    torch = pytest.importorskip("torch")
    pk = pytest.importorskip("pytorch_kinematics")
    r = panda_robot
    q = random_q(r, 32, seed=6).astype(np.float32)
    T = np.asarray(forward_kinematics(r, q))
    chain = pk.build_chain_from_urdf(panda.urdf.read_bytes())
    values = {n: q[:, i] for i, n in enumerate(r.joint_names)}
    values["panda_finger_joint2"] = values["panda_finger_joint1"]  # the mimic, multiplier 1
    th = {n: torch.tensor(values[n]) for n in chain.get_joint_parameter_names()}
    ref = chain.forward_kinematics(th)
    assert set(r.link_names) <= set(ref) | {"world"}
    err = max(np.abs(ref[ln].get_matrix().numpy() - T[:, i]).max() for i, ln in enumerate(r.link_names) if ln in ref)
    assert err <= 1e-4, err


def test_eye_in_hand_spec(panda):
    d = panda.to_dict()
    del d["camera_pose"]
    d["camera_link"] = "panda_hand"
    d["camera_offset"] = [[1, 0, 0, 0.05], [0, 1, 0, 0], [0, 0, 1, 0.02], [0, 0, 0, 1]]
    spec = RobotSpec.from_dict(d)
    assert spec.eye_in_hand and spec.camera_joints == spec.arm_joints and spec.T_world_cam is None
    np.testing.assert_array_equal(spec.T_link_cam, _t(0.05, 0, 0.02))


def test_depth_range_and_view_ranges_reach_the_sensor_and_the_scan(panda, tmp_path):
    from nbvjax.scan import ScanConfig
    from nbvjax.sensor import DepthSensor

    assert panda.depth_range is None and panda.view_ranges is None
    plain = DepthSensor.primesense()
    assert panda.sensor() == plain and ScanConfig().for_robot(panda).ranges == ScanConfig().ranges
    d = {**panda.to_dict(), "depth_range": [0.28, 3], "view_ranges": [0.4, 0.35, 0.3]}
    spec = RobotSpec.from_dict(d)
    assert spec.depth_range == (0.28, 3.0) and spec.view_ranges == (0.4, 0.35, 0.3)
    sensor = spec.sensor()
    assert (sensor.min_range, sensor.max_range) == (0.28, 3.0)
    assert sensor.intrinsics == plain.intrinsics and sensor.axial_c1 == plain.axial_c1  # the noise model stays
    assert ScanConfig().for_robot(spec).ranges == (0.4, 0.35, 0.3)
    saved = spec.save(tmp_path / "robot.toml")
    assert RobotSpec.load(saved) == spec  # the round trip a run directory records keeps both


def test_default_arm_joints_follow_the_grasp_link(panda):
    d = panda.to_dict()
    del d["arm_joints"], d["hand_links"]
    spec = RobotSpec.from_dict(d)
    assert spec.arm_joints == panda.arm_joints and spec.hand_links is None


# --- validation: each bad spec names its key and the file -----------------------------------------------
EYE = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]


def _drop(*keys):
    return lambda d: {k: v for k, v in d.items() if k not in keys}


def _set(**kv):
    return lambda d: {**d, **kv}


BAD = {
    **{f"missing_{k}": (_drop(k), k) for k in REQUIRED_KEYS},
    "unknown_key": (_set(camera_offest=[[1]]), "camera_offest"),
    "urdf_not_a_string": (_set(urdf=3), "urdf"),
    "urdf_missing_file": (_set(urdf="no_such.urdf"), "urdf"),
    "hand_wrong_type": (_set(hand=["parallel"]), "hand"),
    "hand_unknown": (_set(hand="suction"), "hand"),
    "grasp_link_not_in_urdf": (_set(grasp_link="panda_palm"), "grasp_link"),
    "finger_joints_a_string": (_set(finger_joints="panda_finger_joint1"), "finger_joints"),
    "finger_joint_not_in_urdf": (_set(finger_joints=["panda_finger_joint3"]), "finger_joints"),
    "finger_joint_fixed": (_set(finger_joints=["panda_hand_joint"]), "finger_joints"),
    "finger_joints_repeated": (_set(finger_joints=["panda_finger_joint1"] * 2), "finger_joints"),
    "arm_joint_not_in_urdf": (_set(arm_joints=["panda_joint1", "panda_joint9"]), "arm_joints"),
    "arm_joints_numbers": (_set(arm_joints=[1, 2]), "arm_joints"),
    "arm_joint_drives_a_finger": (_set(arm_joints=["panda_joint1", "panda_finger_joint1"]), "arm_joints"),
    "camera_both": (_set(camera_link="panda_hand"), "camera_pose"),
    "camera_neither": (_drop("camera_pose"), "camera_pose"),
    "camera_pose_3x4": (lambda d: {**d, "camera_pose": d["camera_pose"][:3]}, "camera_pose"),
    "camera_pose_not_rigid": (
        _set(camera_pose=[[2, 0, 0, 0], *EYE[1:]]),
        "camera_pose",
    ),
    "camera_pose_mirror": (_set(camera_pose=[[-1, 0, 0, 0], *EYE[1:]]), "camera_pose"),
    "camera_pose_strings": (_set(camera_pose=[["1", "0", "0", "0"]] * 4), "camera_pose"),
    "camera_link_not_in_urdf": (lambda d: {**_drop("camera_pose")(d), "camera_link": "wrist_cam"}, "camera_link"),
    "camera_offset_4x3": (
        lambda d: {**_drop("camera_pose")(d), "camera_link": "panda_hand", "camera_offset": [[1, 0, 0]] * 4},
        "camera_offset",
    ),
    "camera_offset_with_pose": (
        _set(camera_offset=EYE),
        "camera_offset",
    ),
    "home_wrong_length": (_set(home=[0.0] * 6), "home"),
    "home_outside_limits": (_set(home=[0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]), "home"),  # joint 4 <= -0.0698
    "home_not_numbers": (_set(home="ready"), "home"),
    "table_height_string": (_set(table_height="low"), "table_height"),
    "table_height_bool": (_set(table_height=True), "table_height"),
    "object_xy_three": (_set(object_xy=[0.5, 0.1, 0.0]), "object_xy"),
    "hand_link_not_in_urdf": (_set(hand_links=["panda_hand", "panda_thumb"]), "hand_links"),
    "depth_range_one_value": (_set(depth_range=[0.3]), "depth_range"),
    "depth_range_reversed": (_set(depth_range=[3.0, 0.3]), "depth_range"),
    "depth_range_from_zero": (_set(depth_range=[0.0, 3.0]), "depth_range"),
    "view_ranges_empty": (_set(view_ranges=[]), "view_ranges"),
    "view_ranges_nearer_than_the_primesense": (_set(view_ranges=[0.7, 0.4]), "view_ranges"),
    "view_ranges_beyond_depth_range": (_set(depth_range=[0.28, 1.0], view_ranges=[0.4, 1.5]), "view_ranges"),
    "view_ranges_strings": (_set(view_ranges=["near"]), "view_ranges"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_spec_names_key_and_file(case, panda, tmp_path):
    mutate, key = BAD[case]
    path = tmp_path / "bad.toml"
    path.write_text(toml_text(mutate(panda.to_dict())))  # urdf absolute
    with pytest.raises(RobotSpecError) as info:
        RobotSpec.load(path)
    assert isinstance(info.value, ValueError)
    assert info.value.key == key and info.value.path == path
    assert f"key {key!r}" in str(info.value) and str(path) in str(info.value)


def test_bad_toml_and_missing_file_name_the_file(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text('urdf = "panda.urdf"\nhand = \n')
    with pytest.raises(RobotSpecError, match="broken.toml.*not valid TOML"):
        RobotSpec.load(path)
    with pytest.raises(RobotSpecError, match="nothing.toml.*file not found"):
        RobotSpec.load(tmp_path / "nothing.toml")


# --- the round trip a run directory records ---------------------------------------------------------------
@pytest.mark.parametrize("name", ["wam", "panda"])
def test_round_trip(name, tmp_path):
    spec = RobotSpec.load(bundled_spec_path(name))
    assert RobotSpec.from_dict(spec.to_dict()) == spec  # urdf absolute
    run = tmp_path / "run"
    run.mkdir()
    saved = spec.save(run / "robot.toml", header="the robot this scan used")
    assert saved.read_text().startswith("# the robot this scan used\nurdf = ")
    again = RobotSpec.load(saved)
    assert again == spec and again.source == saved
    rel = again.to_dict(relative_to=run)["urdf"]
    assert not Path(rel).is_absolute() and (run / rel).resolve() == spec.urdf


# --- a robot the project has never seen: mesh collision geometry ------------------------------------------
def test_urdf_with_mesh_collisions_loads(tmp_path):
    trimesh = pytest.importorskip("trimesh")
    trimesh.creation.box(extents=(0.05, 0.05, 0.3)).export(tmp_path / "link.stl")
    trimesh.creation.box(extents=(0.01, 0.02, 0.05)).export(tmp_path / "finger.stl")

    def link(name, mesh):
        return f'<link name="{name}"><collision><geometry><mesh filename="{mesh}"/></geometry></collision></link>'

    joints = [
        ("j1", "revolute", "base", "l1", "0 0 0.1", "0 0 1", "-3 3"),
        ("j2", "revolute", "l1", "l2", "0 0 0.3", "0 1 0", "-2 2"),
        ("fa", "prismatic", "l2", "finger_a", "0 0 0.3", "0 1 0", "0 0.03"),
        ("fb", "prismatic", "l2", "finger_b", "0 0 0.3", "0 -1 0", "0 0.03"),
    ]
    parts = ['<robot name="unseen">', '<link name="base"/>', link("l1", "link.stl"), link("l2", "link.stl")]
    parts += [link("finger_a", "finger.stl"), link("finger_b", "finger.stl"), '<link name="tcp"/>']
    for name, kind, parent, child, xyz, axis, lim in joints:
        lo, hi = lim.split()
        mimic = '<mimic joint="fa"/>' if name == "fb" else ""
        parts.append(
            f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{xyz}"/><axis xyz="{axis}"/><limit lower="{lo}" upper="{hi}" velocity="1" effort="1"/>'
            f"{mimic}</joint>"
        )
    parts.append(
        '<joint name="tcp" type="fixed"><parent link="l2"/><child link="tcp"/><origin xyz="0 0 0.35"/></joint>'
    )
    (tmp_path / "arm.urdf").write_text("\n".join([*parts, "</robot>"]))
    ET.parse(tmp_path / "arm.urdf")  # well-formed
    (tmp_path / "spec.toml").write_text(
        'urdf = "arm.urdf"\nhand = "parallel"\ngrasp_link = "tcp"\nfinger_joints = ["fa", "fb"]\n'
        "camera_pose = [[1, 0, 0, 0], [0, 0, 1, -0.8], [0, -1, 0, 0.4], [0, 0, 0, 1]]\n"
        'home = [0.0, 0.5]\nhand_links = ["finger_a", "finger_b"]\n'
    )
    spec = RobotSpec.load(tmp_path / "spec.toml")
    assert spec.arm_joints == ("j1", "j2") and spec.finger_joints == ("fa", "fb")
    robot = spec.load_robot()
    assert robot.num_joints == 3 and robot.link_index("finger_b") > 0
    # The box-shaped meshes become boxes (a box holds them exactly; a capsule would not be as tight).
    boxes = {robot.link_names[k]: np.sort(np.asarray(h)) for k, h in zip(robot.box_link, robot.box_half_extents)}
    assert set(boxes) == {"l1", "l2", "finger_a", "finger_b"} and not robot.capsule_link
    np.testing.assert_allclose(boxes["l1"], [0.025, 0.025, 0.15], atol=1e-6)
    np.testing.assert_allclose(boxes["finger_b"], [0.005, 0.01, 0.025], atol=1e-6)
