"""Hand/wrist occluder from URDF collision primitives, and the default scan set-up of the bundled rig."""

import numpy as np

from nbvjax import Robot, forward_kinematics
from nbvjax.geometry.manipulator import manipulator_occluder
from nbvjax.robots import SCAN_OBJECT_OFFSET, SCAN_RANGE, wam_bhand_urdf_path, wam_default_configuration


def test_occluder_contains_fingertips_and_palm_not_far_points():
    robot = Robot.from_urdf(wam_bhand_urdf_path())
    q = wam_default_configuration(robot)
    occ = manipulator_occluder(robot, q)
    T = np.asarray(forward_kinematics(robot, q))
    inside = [T[robot.link_index(n), :3, 3] for n in ("wam_link6", "bhand_f1_link2")]
    palm = T[robot.link_index("bhand_palm")] @ np.array([0, 0, 0.03, 1.0])
    d = np.asarray(occ.signed_distance(np.stack(inside + [palm[:3]]).astype(np.float32)))
    assert np.all(d < 0), d
    far = T[robot.link_index("bhand_grasp"), :3, 3] + np.array([0.0, 0.0, 0.5])
    assert float(occ.signed_distance(far.astype(np.float32)[None])[0]) > 0.2


def test_default_scan_configuration_holds_object_in_front_of_camera():
    robot = Robot.from_urdf(wam_bhand_urdf_path())
    T = np.asarray(forward_kinematics(robot, wam_default_configuration(robot)), np.float64)
    cam, grasp = T[robot.link_index("camera_optical_frame")], T[robot.link_index("bhand_grasp")]
    obj = grasp[:3, 3] + SCAN_OBJECT_OFFSET * grasp[:3, 2]
    p = np.linalg.inv(cam) @ np.append(obj, 1.0)  # object centre in the camera frame
    assert abs(p[2] - SCAN_RANGE) < 0.01 and np.hypot(p[0], p[1]) < 0.01, p
