"""A second bundled robot: Franka Emika Panda + Franka Hand (parallel jaw), with a fixed camera beside the table.

Like the WAM, the URDF is *generated* from tables: ``robots/panda.urdf`` at the repository top is the
committed output of :func:`panda_urdf_text` (a test checks they agree), and ``robots/panda.toml`` is its
``RobotSpec`` (hand = "parallel", a fixed ``camera_pose``). Kinematics only: no inertials are written.

Frames (metres, radians; ``T_a_b`` maps frame-b points into frame a):

- ``world``: the robot base (``panda_link0``), z up; the table top is at z = 0 (the arm stands on it, as the
  WAM does) and the object stands in front (+x).
- ``panda_link1..7``: the modified-DH frames of Franka's published table (shared/facts.md): joint i's origin
  is Rx(alpha_i) Tx(a_i) Tz(d_i) in frame i-1 and it turns about its z axis (Rz(q) commutes with Tz(d)), so
  link i *is* DH frame i. ``panda_link8`` is the flange, d = 0.107 m along link 7's z.
- ``panda_hand``: the Franka Hand on the flange, turned -pi/4 about z (facts.md); its y axis is the
  closing direction. ``panda_leftfinger`` slides along +y, ``panda_rightfinger`` along -y (a mimic of the
  left, multiplier 1): each finger joint is the gap from the centre, 0..0.04 m (8 cm stroke).
- ``panda_grasp``: the point midway between the fingertips, 0.1034 m from the flange along z (facts.md),
  z the approach direction (out of the hand), axes as ``panda_hand``'s (the RobotSpec ``grasp_link``).

Sources of the numbers. Kinematics, joint limits and velocities: shared/facts.md (Franka's published robot
specification). Not in facts.md, from Franka's franka_ros ``franka_description`` (the xacros of the arm and
the hand): the joint torque limits (87 N m joints 1-4, 12 N m joints 5-7), the finger joints' origin
0.0584 m along the hand's z, their velocity 0.2 m/s and effort 100 N, and the collision geometry. The arm's
collision model is Franka's own coarse self-collision capsules (radius, segment length, centre, axis per
link; the 0.03 m safety margin franka_description adds is *not* added here): each capsule is written as a
URDF cylinder of overall length segment + 2 radius, which ``Robot.from_urdf`` turns back into exactly that
capsule (other URDF tools see a cylinder, slightly larger than the capsule at its rims). The hand body is
Franka's capsule across the hand (radius 0.04 m, 0.1 m segment along y, 0.04 m above the flange); its second
capsule (radius 0.02 m at z = 0.10 m, which fills the space between the fingers) is left out, the fingers
being modelled by their own boxes: the mount, sledge, diagonal, rubber pad and tip boxes of franka_hand.xacro
per finger. The base link 0 has only Franka's small capsule behind joint 1 (an estimate of the base: the
casting is larger, but it sits at the table top, below anything the planner moves).

The camera (``PANDA_CAMERA_*``; not part of the URDF) is the WAM rig's arrangement scaled to the Panda's
smaller workspace, an estimate chosen here: beside the table on the robot's -y side, looking across the
front workspace along +y like the WAM's pan-tilt camera, the held object's centre ``PANDA_VIEW_TARGET`` at the
paper's 0.7 m range at the Panda's shoulder height (0.35 m; the WAM's view point is 0.35 m above its
shoulder, too high for the shorter Panda), tilted down 25 deg so that the object standing on the table at
``PANDA_OBJECT_XY`` is in view for the first look (the WAM aims its pan-tilt unit instead; this camera is fixed).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from nbvjax.robots.bundled import bundled_urdf_path
from nbvjax.robots.urdf_writer import (
    Z_TO_X,
    Z_TO_Y,
    UrdfWriter,
    dh_modified,
    geometry_xml,
    rot_z,
    translation,
)

# --- Franka Emika Panda, modified DH (a, d, alpha) per joint, shared/facts.md ------------------------
PANDA_DH = (
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -math.pi / 2),
    (0.0, 0.316, math.pi / 2),
    (0.0825, 0.0, math.pi / 2),
    (-0.0825, 0.384, -math.pi / 2),
    (0.0, 0.0, math.pi / 2),
    (0.088, 0.0, math.pi / 2),
)
PANDA_FLANGE_D = 0.107  # m, link 7 to the flange along z
PANDA_LOWER = (-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973)  # rad
PANDA_UPPER = (2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973)
PANDA_VELOCITY = (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)  # rad/s
PANDA_EFFORT = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)  # N m (franka_description)
PANDA_ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
# The "ready" pose of Franka's examples (franka_ros move_to_start): elbow up, hand pointing down.
PANDA_HOME = (0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4)

# --- Franka Hand -----------------------------------------------------------------------------------------
FRANKA_HAND_YAW = -math.pi / 4  # rad, the hand on the flange (facts.md)
FRANKA_FINGER_Z = 0.0584  # m, finger joint origins along the hand's z (franka_description)
FRANKA_FINGER_MAX = 0.04  # m, each finger's travel from the centre (facts.md: 0..0.04, 8 cm stroke)
FRANKA_FINGER_VELOCITY = 0.2  # m/s (franka_description)
FRANKA_FINGER_EFFORT = 100.0  # N (franka_description)
FRANKA_TCP_Z = 0.1034  # m, flange to the point midway between the fingertips (facts.md)
PANDA_FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")  # the second mimics the first
PANDA_HAND_LINKS = ("panda_hand", "panda_leftfinger", "panda_rightfinger")

# --- The fixed camera and the scene (an estimate chosen here; see the module docstring) -----------------
PANDA_VIEW_TARGET = (0.45, 0.0, 0.35)  # m, world: the held object's centre on the optical axis
PANDA_VIEW_RANGE = 0.70  # m, camera to PANDA_VIEW_TARGET (the paper's range)
PANDA_CAMERA_TILT = math.radians(25.0)  # rad, optical axis below horizontal; it looks along world +y
PANDA_TABLE_HEIGHT = 0.0  # m, world z of the table top (the simulator's Table().top_z, as for the WAM)
PANDA_OBJECT_XY = (0.5, 0.15)  # m, world: where the object stands (the WAM's y offset, x scaled)

# --- The wrist camera (robots/panda_wrist.toml; an estimate chosen here, after the common hand-side mounts) ----
PANDA_WRIST_CAMERA_X = 0.065  # m, the optical centre off the hand's axis along the hand's x (clear of its body)
PANDA_WRIST_CAMERA_Z = 0.04  # m, along the hand's z from the flange (level with the hand body's capsule)
PANDA_WRIST_OBJECT_XY = (0.4, 0.0)  # m, world: where the eye-in-hand scan stands the object (the arm reaches round it)
PANDA_WRIST_DEPTH_RANGE = (0.28, 3.0)
"""m: the wrist camera's working range, an Intel RealSense D435's (minimum depth about 0.28 m at full resolution,
Intel's datasheet; facts.md names the D435 as the common wrist camera). The noise model stays the PrimeSense's
(noisier than a D435 at these ranges). From the PrimeSense's 0.5 m the arm holds no camera low on the object's
far side: at 0.55 m and below 35 degrees of elevation it reaches none of the far-side candidates, at 0.35 m 43 %."""
PANDA_WRIST_VIEW_RANGES = (0.4, 0.35, 0.3, 0.5, 0.6)
"""m: the wrist camera's candidate distances to the object's centre, in the planner's order of preference."""

# Capsules (centre xyz in the link frame, axis "x"/"y"/"z", radius, segment length): Franka's coarse
# self-collision model (franka_description franka_arm.xacro / franka_hand.xacro, without the safety margin).
_AXIS_RPY = {"x": Z_TO_X, "y": Z_TO_Y, "z": (0.0, 0.0, 0.0)}
PANDA_CAPSULES: dict[str, tuple[tuple[tuple[float, float, float], str, float, float], ...]] = {
    "panda_link0": (((-0.075, 0.0, 0.06), "x", 0.06, 0.03),),
    "panda_link1": (((0.0, 0.0, -0.1915), "z", 0.06, 0.283),),
    "panda_link2": (((0.0, 0.0, 0.0), "z", 0.06, 0.12),),
    "panda_link3": (((0.0, 0.0, -0.145), "z", 0.06, 0.15),),
    "panda_link4": (((0.0, 0.0, 0.0), "z", 0.06, 0.12),),
    "panda_link5": (((0.0, 0.0, -0.26), "z", 0.06, 0.10), ((0.0, 0.08, -0.13), "z", 0.025, 0.14)),
    "panda_link6": (((0.0, 0.0, -0.03), "z", 0.05, 0.08),),
    "panda_link7": (((0.0, 0.0, 0.01), "z", 0.04, 0.14),),  # + the connector capsule, turned pi/4: below
    "panda_hand": (((0.0, 0.0, 0.04), "y", 0.04, 0.10),),
}
# Left-finger boxes (centre xyz, roll, full size) in the finger frame; the right finger mirrors y and roll.
FRANKA_FINGER_BOXES = (
    ((0.0, 0.0185, 0.011), 0.0, (0.022, 0.015, 0.020)),  # screw mount
    ((0.0, 0.0068, 0.0022), 0.0, (0.022, 0.0088, 0.0038)),  # carriage sledge
    ((0.0, 0.0159, 0.02835), math.pi / 6, (0.0175, 0.007, 0.0235)),  # diagonal finger
    ((0.0, 0.00758, 0.04525), 0.0, (0.0175, 0.0152, 0.0185)),  # rubber pad (its inner face at y = 0)
    ((0.0, 0.0015, 0.06), 0.0, (0.018, 0.003, 0.015)),  # fingertip end
)


def _capsule(xyz, axis: str, radius: float, segment: float, rpy=None) -> str:
    """A capsule written as a cylinder of overall length segment + 2 radius (see the module docstring)."""
    length = round(segment + 2 * radius, 10)
    return geometry_xml("cylinder", xyz=xyz, rpy=_AXIS_RPY[axis] if rpy is None else rpy, radius=radius, length=length)


def _link7_connector() -> str:
    """Franka's connector capsule on link 7 (radius 0.03 m, 0.01 m along x at (0.06, 0, 0.082)), turned pi/4
    about z as franka_description turns link 7's collision frame."""
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)
    xyz = (round(0.06 * c, 12), round(0.06 * s, 12), 0.082)
    return _capsule(xyz, "x", 0.03, 0.01, rpy=(0.0, math.pi / 2, math.pi / 4))


def _write_arm(w: UrdfWriter) -> None:
    """world, panda_link0..7 (link i = modified-DH frame i) and the flange panda_link8."""
    w.link("world")
    w.link("panda_link0", *(_capsule(*c) for c in PANDA_CAPSULES["panda_link0"]))
    w.joint("world_to_panda_link0", "fixed", "world", "panda_link0", np.eye(4))
    for i, (a, d, alpha) in enumerate(PANDA_DH, start=1):
        link = f"panda_link{i}"
        geoms = [_capsule(*c) for c in PANDA_CAPSULES[link]] + ([_link7_connector()] if i == 7 else [])
        w.link(link, *geoms)
        origin = dh_modified(a, alpha, d, 0.0)  # Rx(alpha) Tx(a) Tz(d): the joint then turns Rz(q_i) about z
        lim = (PANDA_LOWER[i - 1], PANDA_UPPER[i - 1], PANDA_VELOCITY[i - 1], PANDA_EFFORT[i - 1])
        w.joint(f"panda_joint{i}", "revolute", f"panda_link{i - 1}", link, origin, limit=lim)
    w.link("panda_link8")
    w.joint("panda_joint8", "fixed", "panda_link7", "panda_link8", translation(0.0, 0.0, PANDA_FLANGE_D))


def _finger_geoms(side: float) -> list[str]:
    """The finger's boxes, ``side`` = +1 (left, +y) or -1 (right, mirrored)."""
    return [
        geometry_xml("box", xyz=(x, side * y, z), rpy=(side * roll, 0.0, 0.0), size=size)
        for (x, y, z), roll, size in FRANKA_FINGER_BOXES
    ]


def _write_hand(w: UrdfWriter) -> None:
    """The Franka Hand on the flange, its two prismatic fingers (the right a mimic) and the grasp frame."""
    w.link("panda_hand", *(_capsule(*c) for c in PANDA_CAPSULES["panda_hand"]))
    w.joint("panda_hand_joint", "fixed", "panda_link8", "panda_hand", rot_z(FRANKA_HAND_YAW))
    finger_limit = (0.0, FRANKA_FINGER_MAX, FRANKA_FINGER_VELOCITY, FRANKA_FINGER_EFFORT)
    base = translation(0.0, 0.0, FRANKA_FINGER_Z)
    w.link("panda_leftfinger", *_finger_geoms(1.0))
    w.joint("panda_finger_joint1", "prismatic", "panda_hand", "panda_leftfinger", base, (0, 1, 0), finger_limit)
    w.link("panda_rightfinger", *_finger_geoms(-1.0))
    w.joint(
        "panda_finger_joint2",
        "prismatic",
        "panda_hand",
        "panda_rightfinger",
        base,
        (0, -1, 0),
        finger_limit,
        ("panda_finger_joint1", 1.0, 0.0),
    )
    w.link("panda_grasp")
    w.joint("panda_grasp_joint", "fixed", "panda_hand", "panda_grasp", translation(0.0, 0.0, FRANKA_TCP_Z))


_HEADER = (
    '<?xml version="1.0"?>\n<!-- Generated by nbvjax.robots.panda_urdf_text() from shared/facts.md and '
    "franka_description's dimensions; do not edit by hand. Frames and sources: see nbvjax/robots/panda.py. -->\n"
    '<robot name="panda">\n  <material name="grey"><color rgba="0.6 0.6 0.65 1"/></material>\n'
)


def panda_urdf_text() -> str:
    """The URDF of the Panda + Franka Hand, generated from the kinematic tables (no camera: it is fixed)."""
    w = UrdfWriter()
    w.parts.append(_HEADER)
    _write_arm(w)
    _write_hand(w)
    w.parts.append("</robot>\n")
    return "".join(w.parts)


def panda_urdf_path() -> Path:
    """Path of the Panda + Franka Hand URDF: the repository's ``robots/panda.urdf`` when present, else the
    generated text written once to ``$NBVJAX_CACHE`` (see ``nbvjax.robots.bundled``)."""
    return bundled_urdf_path("panda.urdf", panda_urdf_text())


def panda_camera_pose() -> np.ndarray:
    """T_world_cam (4, 4, float64) of the fixed camera, OpenCV frame (x right, y down, z forward): the optical
    axis along world +y tilted ``PANDA_CAMERA_TILT`` down, through ``PANDA_VIEW_TARGET`` at ``PANDA_VIEW_RANGE``."""
    z = np.array([0.0, math.cos(PANDA_CAMERA_TILT), -math.sin(PANDA_CAMERA_TILT)])
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    T[:3, 3] = np.asarray(PANDA_VIEW_TARGET) - PANDA_VIEW_RANGE * z
    return T


def panda_wrist_camera_offset() -> np.ndarray:
    """T_hand_cam (4, 4, float64): the wrist camera in ``panda_hand``'s frame, OpenCV frame, looking along the
    hand's z (the approach direction) from ``PANDA_WRIST_CAMERA_X`` off its axis; image x along the hand's y
    (the fingers' closing direction), image down towards the fingers (-x). The fingers, 2-7 cm in front of
    it, are nearer than the sensor's 0.5 m minimum range."""
    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    T[:3, 3] = (PANDA_WRIST_CAMERA_X, 0.0, PANDA_WRIST_CAMERA_Z)
    return T


__all__ = [
    "FRANKA_FINGER_BOXES",
    "FRANKA_FINGER_EFFORT",
    "FRANKA_FINGER_MAX",
    "FRANKA_FINGER_VELOCITY",
    "FRANKA_FINGER_Z",
    "FRANKA_HAND_YAW",
    "FRANKA_TCP_Z",
    "PANDA_ARM_JOINTS",
    "PANDA_CAMERA_TILT",
    "PANDA_CAPSULES",
    "PANDA_DH",
    "PANDA_EFFORT",
    "PANDA_FINGER_JOINTS",
    "PANDA_FLANGE_D",
    "PANDA_HAND_LINKS",
    "PANDA_HOME",
    "PANDA_LOWER",
    "PANDA_OBJECT_XY",
    "PANDA_TABLE_HEIGHT",
    "PANDA_UPPER",
    "PANDA_VELOCITY",
    "PANDA_VIEW_RANGE",
    "PANDA_VIEW_TARGET",
    "PANDA_WRIST_CAMERA_X",
    "PANDA_WRIST_CAMERA_Z",
    "PANDA_WRIST_DEPTH_RANGE",
    "PANDA_WRIST_OBJECT_XY",
    "PANDA_WRIST_VIEW_RANGES",
    "panda_camera_pose",
    "panda_urdf_path",
    "panda_urdf_text",
    "panda_wrist_camera_offset",
]
