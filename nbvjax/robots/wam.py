"""The bundled WAM robot: Barrett WAM 7-DOF + BarrettHand BH8-280 + depth camera on a pan-tilt unit.

The URDF is *generated* here from the published kinematic tables (shared/facts.md) so the package never
depends on a data file: ``robots/wam_bhand.urdf`` at the repository top is the committed output of
:func:`wam_bhand_urdf_text` (a test checks they agree). :func:`wam_bhand_urdf_path` returns that file when
the repository is present (editable install) and otherwise writes the generated text once to a cache
directory and returns that path, so an installed wheel finds the URDF too.

Frames (metres, radians; ``T_a_b`` maps frame-b points into frame a):

- ``world``: robot base frame at the base plate, z up; the table and object are in front (+x).
- ``wam_link1..7``: URDF link i is the standard-DH frame i-1 rotated by q_i about its z axis (the only way a
  URDF can express standard DH). The standard-DH frame 7 (the flange) is ``wam_tool``.
- ``bhand_palm``: at the flange, z out of the palm. Finger links are the BH8 manual's modified-DH frames;
  F1 and F2 sit on the palm's -y side, F3 opposes them on +y; x of the palm runs from F1 (-x) to F2 (+x).
- ``bhand_grasp``: palm surface centre, z along the approach direction (out of the palm), axes as the palm.
- ``bhand_f{1,2,3}_tip``: fingertip pad centre, z out of the pad (towards the grasped object).
- ``camera_optical_frame``: OpenCV (z forward, x right, y down) on ``ptu_tilt_link``.

Joint conventions for the hand (decided here, documented once):

- ``bhand_f1_spread`` is the hand's single spread DOF (0..pi); ``bhand_f2_spread`` mimics it with
  multiplier 1 (the real BH8-280 drives both from one motor). F3 has no spread joint.
- ``bhand_f{k}_distal`` mimics ``bhand_f{k}_proximal`` with multiplier 1/3 and offset 0; the manual's fixed
  Phi3 = 42 deg is built into the distal joint origin, so the distal DH angle is q2/3 + 42 deg (facts.md),
  and the URDF distal value stays in its 0..48 deg range.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from nbvjax.robots.bundled import bundled_urdf_path
from nbvjax.robots.urdf_writer import (
    Z_TO_X,
    UrdfWriter,
    dh_modified,
    dh_standard,
    geometry_xml,
    rot_x,
    rot_z,
    translation,
)

# --- Barrett WAM, standard DH (a, alpha, d) per joint, WAM manual Table 5 ---------------------------
WAM_DH = (
    (0.0, -math.pi / 2, 0.0),
    (0.0, math.pi / 2, 0.0),
    (0.045, -math.pi / 2, 0.55),
    (-0.045, math.pi / 2, 0.0),
    (0.0, -math.pi / 2, 0.30),
    (0.0, math.pi / 2, 0.0),
    (0.0, 0.0, 0.060),
)
WAM_BASE_HEIGHT = 0.346  # m, base plate to the J1/J2 axis intersection
WAM_LOWER = (-2.6, -2.0, -2.8, -0.9, -4.76, -1.6, -3.0)  # rad, manual Table 6
WAM_UPPER = (2.6, 2.0, 2.8, 3.1, 1.24, 1.6, 3.0)
WAM_VELOCITY = 2.0  # rad/s, every joint (facts.md: the value URDFs in use set)
WAM_EFFORT = (60.0, 60.0, 45.0, 30.0, 10.0, 10.0, 10.0)  # N m
WAM_MASS = (10.77, 3.87, 1.80, 2.17, 0.357, 0.409, 0.075)  # kg
WAM_ARM_JOINTS = tuple(f"wam_j{i}" for i in range(1, 8))
WAM_HOME = (0.0, -2.0, 0.0, 3.13, 0.0, 0.0, 0.0)  # rad, libbarrett folded home (J4 clipped to 3.1 below)

# --- BarrettHand BH8-280, modified DH, BH8 manual Table 9 --------------------------------------------
BH_AW, BH_A1, BH_A2, BH_A3, BH_D3, BH_DW = 0.025, 0.050, 0.070, 0.050, 0.0095, 0.076  # m
BH_PHI2, BH_PHI3 = 0.0, math.radians(42.0)
BH_SPREAD_MAX = math.pi
BH_PROXIMAL_MAX = math.radians(140.0)
BH_DISTAL_MAX = math.radians(48.0)
BH_DISTAL_RATIO = 1.0 / 3.0
BH_PALM_DEPTH = 0.076  # m, flange to palm surface (the finger base height Dw)
BH_FINGER_R = (-1.0, 1.0, 0.0)
BH_FINGER_J = (1.0, 1.0, -1.0)
BH_VELOCITY = 2.0  # rad/s (not published; the hand closes 140 deg in about a second)
HAND_FINGER_JOINTS = ("bhand_f1_spread", "bhand_f1_proximal", "bhand_f2_proximal", "bhand_f3_proximal")
HAND_LINKS = (
    "bhand_palm",
    "bhand_f1_link1",
    "bhand_f1_link2",
    "bhand_f1_link3",
    "bhand_f2_link1",
    "bhand_f2_link2",
    "bhand_f2_link3",
    "bhand_f3_link2",
    "bhand_f3_link3",
)
WRIST_LINKS = ("wam_link5", "wam_link6", "wam_link7")
ARM_LINKS = ("wam_base",) + tuple(f"wam_link{i}" for i in range(1, 8))

# --- Pan-tilt unit and camera (placement chosen for this rig; see module docstring) -------------------
PTU_BASE_XYZ = (0.50, -0.72, 0.75)  # m, top of the PTU post in world, beside the arm (-y side)
PTU_BASE_YAW = math.pi / 2  # zero pan looks along world +y, across the arm's front workspace
PTU_TILT_HEIGHT = 0.05  # m, pan link origin to tilt axis
CAMERA_IN_TILT = (0.02, 0.0, 0.04)  # m, camera_link origin in ptu_tilt_link (x forward, z up)
PTU_LIMIT = math.radians(159.0)  # rad, pan and tilt range +-
PTU_TILT_LIMIT = math.radians(47.0)
PTU_VELOCITY = 1.0  # rad/s

# Default scan set-up: the camera looks at the point SCAN_RANGE in front of it where the object centre is;
# the grasp frame sits SCAN_OBJECT_OFFSET behind it (towards the palm), its z axis pointing at the camera.
SCAN_RANGE = 0.70  # m, camera to the held object's centre (the paper's range)
SCAN_OBJECT_OFFSET = 0.05  # m, grasp frame to object centre along grasp z
PTU_DEFAULT = (0.0, 0.1946217790252649)  # rad, pan/tilt that aim the optical axis at SCAN_TARGET
SCAN_TARGET = (0.5, -0.005857092142105169, 0.7)  # m, world point 0.7 m along the axis
# Arm configuration that puts bhand_grasp SCAN_RANGE + SCAN_OBJECT_OFFSET along the optical axis, z
# towards the camera, with the default pan/tilt (found once with nbvjax IK, checked by a test).
WAM_SCAN = (0.9792, 0.6625, -1.1547, 1.8438, -1.271, 1.2873, -1.0036)


_HEADER = (
    '<?xml version="1.0"?>\n<!-- Generated by nbvjax.robots.wam_bhand_urdf_text() from shared/facts.md; '
    "do not edit by hand. Frames and joint conventions: see nbvjax/robots/wam.py. -->\n"
    '<robot name="wam_bhand">\n  <material name="grey"><color rgba="0.6 0.6 0.65 1"/></material>\n'
)


def _write_arm(w: UrdfWriter) -> None:
    """world, the WAM base, links 1-7 (joint i at the standard-DH frame i-1) and the flange ``wam_tool``."""
    w.link("world")
    w.link("wam_base", geometry_xml("box", xyz=(-0.04, 0.0, 0.13), size=(0.24, 0.2, 0.26)))
    w.joint("world_to_wam_base", "fixed", "world", "wam_base", np.eye(4))
    # Arm: joint i sits at the standard-DH frame i-1 (origin = the previous row's fixed part).
    arm_geoms = {
        1: [geometry_xml("sphere", radius=0.10)],
        2: [geometry_xml("sphere", radius=0.08)],
        3: [geometry_xml("cylinder", xyz=(0.0, 0.0, 0.26), radius=0.048, length=0.46)],
        4: [geometry_xml("cylinder", xyz=(-0.0225, 0.0, 0.0), rpy=Z_TO_X, radius=0.055, length=0.135)],
        5: [geometry_xml("cylinder", xyz=(0.0, 0.0, 0.14), radius=0.045, length=0.22)],
        6: [geometry_xml("sphere", radius=0.045)],
        7: [geometry_xml("cylinder", xyz=(0.0, 0.0, 0.03), radius=0.04, length=0.06)],
    }
    parent, T = "wam_base", translation(0, 0, WAM_BASE_HEIGHT)
    for i in range(1, 8):
        child = f"wam_link{i}"
        w.link(child, *arm_geoms[i], mass=WAM_MASS[i - 1])
        lim = (WAM_LOWER[i - 1], WAM_UPPER[i - 1], WAM_VELOCITY, WAM_EFFORT[i - 1])
        w.joint(f"wam_j{i}", "revolute", parent, child, T, limit=lim)
        a, alpha, d = WAM_DH[i - 1]
        parent, T = child, dh_standard(a, alpha, d, 0.0)
    w.link("wam_tool")
    w.joint("wam_j7_to_tool", "fixed", "wam_link7", "wam_tool", T)


def _write_palm(w: UrdfWriter) -> None:
    """The palm on the flange and the grasp frame on its surface."""
    w.link(
        "bhand_palm",
        geometry_xml("box", xyz=(0.0, 0.0, BH_PALM_DEPTH / 2), size=(0.09, 0.09, BH_PALM_DEPTH)),
        mass=0.589,
    )
    w.joint("wam_tool_to_bhand_palm", "fixed", "wam_tool", "bhand_palm", np.eye(4))
    w.link("bhand_grasp")
    w.joint("bhand_palm_to_grasp", "fixed", "bhand_palm", "bhand_grasp", translation(0, 0, BH_PALM_DEPTH))


def _write_finger(w: UrdfWriter, k: int, knuckle: str, proximal: str, distal: str) -> None:
    """Finger k (1-3): spread link (F1, F2 only), proximal and distal links (the distal a mimic), the tip."""
    r, j = BH_FINGER_R[k - 1], BH_FINGER_J[k - 1]
    f = f"bhand_f{k}"
    T_palm_1 = dh_modified(r * BH_AW, 0.0, BH_DW, -math.pi / 2 * j)  # spread joint frame at q1 = 0
    if k == 3:
        prox_parent, T_prox = "bhand_palm", T_palm_1 @ dh_modified(BH_A1, math.pi / 2, 0.0, BH_PHI2)
    else:
        w.link(f"{f}_link1", knuckle)
        mimic = None if k == 1 else ("bhand_f1_spread", 1.0, 0.0)
        axis = (0.0, 0.0, r)  # DH angle r*q1: F1 turns about -z, F2 about +z
        w.joint(
            f"{f}_spread",
            "revolute",
            "bhand_palm",
            f"{f}_link1",
            T_palm_1,
            axis,
            (0.0, BH_SPREAD_MAX, BH_VELOCITY, 2.0),
            mimic,
        )
        prox_parent, T_prox = f"{f}_link1", dh_modified(BH_A1, math.pi / 2, 0.0, BH_PHI2)
    w.link(f"{f}_link2", proximal)
    w.joint(
        f"{f}_proximal",
        "revolute",
        prox_parent,
        f"{f}_link2",
        T_prox,
        limit=(0.0, BH_PROXIMAL_MAX, BH_VELOCITY, 2.0),
    )
    w.link(f"{f}_link3", distal)
    w.joint(
        f"{f}_distal",
        "revolute",
        f"{f}_link2",
        f"{f}_link3",
        dh_modified(BH_A2, 0.0, 0.0, BH_PHI3),
        limit=(0.0, BH_DISTAL_MAX, BH_VELOCITY, 2.0),
        mimic=(f"{f}_proximal", BH_DISTAL_RATIO, 0.0),
    )
    w.link(f"{f}_tip")
    w.joint(f"{f}_tip_joint", "fixed", f"{f}_link3", f"{f}_tip", dh_modified(BH_A3, -math.pi / 2, BH_D3, 0.0))


def _write_hand(w: UrdfWriter) -> None:
    """The BarrettHand: palm, grasp frame and the three fingers."""
    _write_palm(w)
    knuckle = geometry_xml("cylinder", xyz=(BH_A1 / 2, 0.0, 0.0), rpy=Z_TO_X, radius=0.012, length=BH_A1)
    proximal = geometry_xml("cylinder", xyz=(BH_A2 / 2, 0.0, 0.0), rpy=Z_TO_X, radius=0.012, length=BH_A2)
    distal = geometry_xml("cylinder", xyz=(BH_A3 / 2, 0.0, 0.0), rpy=Z_TO_X, radius=0.0095, length=BH_A3)
    for k in (1, 2, 3):
        _write_finger(w, k, knuckle, proximal, distal)


def _write_ptu_camera(w: UrdfWriter) -> None:
    """The pan-tilt unit on a post beside the arm, and the depth camera with its optical frame."""
    px, py, pz = PTU_BASE_XYZ
    w.link("ptu_base", geometry_xml("cylinder", xyz=(0.0, 0.0, -pz / 2), radius=0.03, length=pz))
    w.joint("world_to_ptu_base", "fixed", "world", "ptu_base", translation(px, py, pz) @ rot_z(PTU_BASE_YAW))
    w.link("ptu_pan_link", geometry_xml("box", xyz=(0.0, 0.0, 0.025), size=(0.06, 0.06, 0.05)))
    w.joint(
        "ptu_pan", "revolute", "ptu_base", "ptu_pan_link", np.eye(4), limit=(-PTU_LIMIT, PTU_LIMIT, PTU_VELOCITY, 5.0)
    )
    w.link("ptu_tilt_link", geometry_xml("box", xyz=(0.0, 0.0, 0.01), size=(0.04, 0.08, 0.02)))
    w.joint(
        "ptu_tilt",
        "revolute",
        "ptu_pan_link",
        "ptu_tilt_link",
        translation(0, 0, PTU_TILT_HEIGHT),
        (0.0, 1.0, 0.0),
        (-PTU_TILT_LIMIT, PTU_TILT_LIMIT, PTU_VELOCITY, 5.0),
    )
    w.link("camera_link", geometry_xml("box", xyz=(-0.01, 0.0, 0.0), size=(0.04, 0.28, 0.04)))
    w.joint("ptu_tilt_to_camera", "fixed", "ptu_tilt_link", "camera_link", translation(*CAMERA_IN_TILT))
    w.link("camera_optical_frame")
    w.joint(
        "camera_optical_joint",
        "fixed",
        "camera_link",
        "camera_optical_frame",
        rot_z(-math.pi / 2) @ rot_x(-math.pi / 2),
    )


def wam_bhand_urdf_text() -> str:
    """The URDF of the WAM + BH8-280 + pan-tilt camera rig, generated from the kinematic tables."""
    w = UrdfWriter()
    w.parts.append(_HEADER)
    _write_arm(w)
    _write_hand(w)
    _write_ptu_camera(w)
    w.parts.append("</robot>\n")
    return "".join(w.parts)


def wam_bhand_urdf_path() -> Path:
    """Path of the WAM + BarrettHand + pan-tilt camera URDF.

    The repository's ``robots/wam_bhand.urdf`` when present (source checkout or editable install); else
    the generated text written once to ``$NBVJAX_CACHE`` (default: the temp dir) and that path returned.
    """
    return bundled_urdf_path("wam_bhand.urdf", wam_bhand_urdf_text())


def wam_default_configuration(robot=None, *, scan: bool = True):
    """Full actuated configuration (rad) of the bundled rig in ``robot.joint_names`` order.

    ``scan=True``: the arm at :data:`WAM_SCAN` (object in the hand ~0.7 m in front of the camera), the hand
    open (spread 0, fingers 0) and the pan-tilt at :data:`PTU_DEFAULT`. ``scan=False``: the folded home
    :data:`WAM_HOME`. ``robot`` defaults to ``Robot.from_urdf(wam_bhand_urdf_path())``. Returns float32.
    """
    from nbvjax.kinematics import Robot

    if robot is None:
        robot = Robot.from_urdf(wam_bhand_urdf_path())
    arm = WAM_SCAN if scan else tuple(min(v, u) for v, u in zip(WAM_HOME, WAM_UPPER))
    values = dict(zip(WAM_ARM_JOINTS, arm))
    values.update(ptu_pan=PTU_DEFAULT[0], ptu_tilt=PTU_DEFAULT[1])
    missing = [n for n in values if n not in robot.joint_names]
    if missing:
        raise ValueError(f"robot lacks the WAM rig joints {missing}; pass the bundled WAM robot")
    q = np.zeros(len(robot.joint_names), np.float32)
    for name, v in values.items():
        q[robot.joint_names.index(name)] = v
    return q


__all__ = [
    "ARM_LINKS",
    "BH_A1",
    "BH_A2",
    "BH_A3",
    "BH_AW",
    "BH_D3",
    "BH_DISTAL_MAX",
    "BH_DISTAL_RATIO",
    "BH_DW",
    "BH_FINGER_J",
    "BH_FINGER_R",
    "BH_PALM_DEPTH",
    "BH_PHI2",
    "BH_PHI3",
    "BH_PROXIMAL_MAX",
    "BH_SPREAD_MAX",
    "BH_VELOCITY",
    "CAMERA_IN_TILT",
    "HAND_FINGER_JOINTS",
    "HAND_LINKS",
    "PTU_BASE_XYZ",
    "PTU_BASE_YAW",
    "PTU_DEFAULT",
    "PTU_LIMIT",
    "PTU_TILT_HEIGHT",
    "PTU_TILT_LIMIT",
    "PTU_VELOCITY",
    "SCAN_OBJECT_OFFSET",
    "SCAN_RANGE",
    "SCAN_TARGET",
    "WAM_ARM_JOINTS",
    "WAM_BASE_HEIGHT",
    "WAM_DH",
    "WAM_EFFORT",
    "WAM_HOME",
    "WAM_LOWER",
    "WAM_MASS",
    "WAM_SCAN",
    "WAM_UPPER",
    "WAM_VELOCITY",
    "WRIST_LINKS",
    "dh_modified",
    "dh_standard",
    "wam_bhand_urdf_path",
    "wam_bhand_urdf_text",
    "wam_default_configuration",
]
