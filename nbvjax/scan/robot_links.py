"""Which links and joints of the rig's robot the scan uses: :class:`ScanRobot`, from a ``RobotSpec`` or the WAM.

The loop needs, of the robot: the grasp frame (``hand_link``, z = approach), the hand (None: the bundled
BarrettHand through ``nbvjax.grasps``; a ``ParallelHand`` for a parallel-jaw spec), the links every fused
frame holds as its occluder (``fusion_links``: the hand and the arm, not the camera's mount), the links
that occlude a candidate view (``occluder_links``: the hand and the wrist), and the camera as the planner
places it (``camera_link`` with ``camera_offset``, T_link_cam; a fixed camera is the root link with its
T_world_cam). :func:`scan_robot` reads them off a rig (its ``spec`` attribute, absent or None: the WAM).
Frames and units as ``nbvjax.robots.RobotSpec``'s: metres, OpenCV camera frames.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from nbvjax.grasps.arm import finger_joint_columns
from nbvjax.grasps.hand import HAND_FRAME
from nbvjax.hands import ParallelHand
from nbvjax.kinematics import set_joints
from nbvjax.robots import ARM_LINKS, HAND_FINGER_JOINTS, RobotSpec
from nbvjax.scan.model import FUSION_LINKS
from nbvjax.sim.rig import mount_links
from nbvjax.tracking.articulated import ArmErrorModel

__all__ = ["WRIST_LINK_COUNT", "ScanRobot", "scan_robot"]

WRIST_LINK_COUNT = 3
"""Arm links next to the hand (those with capsules, nearest the grasp frame) counted as the wrist."""


class ScanRobot(NamedTuple):
    """The robot's parts the scan uses (module docstring). ``spec`` None: the bundled WAM + BarrettHand."""

    spec: RobotSpec | None
    hand: ParallelHand | None
    hand_link: str
    camera_link: str
    camera_offset: tuple[tuple[float, ...], ...] | None
    fusion_links: tuple[str, ...]
    occluder_links: tuple[str, ...] | None
    arm_links: tuple[str, ...] = ARM_LINKS
    """The links with geometry that are not the hand's: those a held object must keep clear of
    (``nbvjax.clearance``)."""

    @property
    def eye_in_hand(self) -> bool:
        """Whether the camera rides on the arm (``RobotSpec.eye_in_hand``): the object stands on the table and
        is never grasped. False for the bundled WAM."""
        return self.spec is not None and self.spec.eye_in_hand

    def with_fingers(self, robot, q, hand_q) -> np.ndarray:
        """Joints ``q`` (dof,) float64 with the finger joints at ``hand_q``: the BarrettHand's spread and
        proximal angles (4,), or the hand's openings (F,)."""
        q32 = jnp.asarray(np.asarray(q, np.float64), jnp.float32)
        if self.hand is None:
            return np.asarray(set_joints(robot, q32, HAND_FINGER_JOINTS, jnp.asarray(hand_q, jnp.float32)), np.float64)
        cols = finger_joint_columns(robot, self.hand)
        out = np.array(q, np.float64)
        out[cols] = np.asarray(self.hand.set_opening(q32, jnp.asarray(hand_q, jnp.float32)), np.float64)[cols]
        return out

    def arm_error_model(self) -> ArmErrorModel:
        """The tracker's ``ArmErrorModel`` for this robot: its grasp frame and its camera (the link and the
        optical frame in it; a fixed camera is the root link with its T_world_cam), the default spreads.
        For the bundled WAM it is ``DEFAULT_ARM_ERROR``."""
        return ArmErrorModel(hand_link=self.hand_link, camera_link=self.camera_link, camera_offset=self.camera_offset)

    def open_fingers(self) -> np.ndarray:
        """The hand open: the BarrettHand's zeros (4,), or the hand's ``open_opening``."""
        return np.zeros(len(HAND_FINGER_JOINTS)) if self.hand is None else np.asarray(self.hand.open_opening)

    def spread(self, hand_q) -> float:
        """The spread a ``GraspRequest`` carries for a grasp whose fingers were at ``hand_q``: the
        BarrettHand's first value; 0 for a hand without one."""
        return float(hand_q[0]) if self.hand is None else 0.0

    def finger_columns(self, robot) -> list[int]:
        """Indices into q of the hand's actuated finger joints."""
        if self.hand is None:
            return [robot.joint_index(j) for j in HAND_FINGER_JOINTS]
        return [int(c) for c in finger_joint_columns(robot, self.hand)]


def _hand_links(robot, spec: RobotSpec) -> tuple[str, ...]:
    if spec.hand_links is not None:
        return tuple(spec.hand_links)
    parent = robot.link_parent[robot.link_index(spec.grasp_link)]
    return tuple(n for n in robot.link_names if parent in robot.chain(n))


def _from_spec(robot, spec: RobotSpec) -> ScanRobot:
    hand = ParallelHand.from_spec(spec, robot) if spec.hand == "parallel" else None
    geometry = {int(k) for k in np.asarray(robot.capsule_link)} | {int(k) for k in np.asarray(robot.box_link)}
    hand_links = _hand_links(robot, spec)
    mount = set(mount_links(robot, spec.camera_link, spec.grasp_link))
    arm = tuple(
        robot.link_names[i]
        for i in sorted(geometry)
        if robot.link_names[i] not in hand_links and robot.link_names[i] not in mount
    )
    capsules = {int(k) for k in np.asarray(robot.capsule_link)}
    chain = [robot.link_names[i] for i in robot.chain(spec.grasp_link) if i in capsules]
    wrist = tuple(n for n in chain if n not in hand_links)[-WRIST_LINK_COUNT:]
    if spec.camera_link is None:
        camera_link, offset = robot.link_names[0], spec.camera_pose
    else:
        camera_link, offset = spec.camera_link, spec.camera_offset
    return ScanRobot(
        spec,
        hand,
        spec.grasp_link,
        camera_link,
        offset,
        tuple(l for l in hand_links if robot.link_index(l) in geometry) + arm,
        tuple(hand_links) + wrist,
        arm,
    )


def scan_robot(rig) -> ScanRobot:
    """The :class:`ScanRobot` of a rig: from its ``spec`` (a ``RobotSpec``), or the bundled WAM's parts
    (``bhand_grasp``, ``FUSION_LINKS``, the planner's default camera and occluder) when it has none."""
    spec = getattr(rig, "spec", None)
    if spec is None:
        return ScanRobot(None, None, HAND_FRAME, "camera_optical_frame", None, FUSION_LINKS, None)
    if not isinstance(spec, RobotSpec):
        raise ValueError(f"rig.spec must be a RobotSpec or None, got {type(spec).__name__}")
    return _from_spec(rig.robot, spec)
