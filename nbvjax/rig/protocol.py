"""What the modeling loop needs from a robot, and nothing else: the :class:`Rig` protocol.

A rig is a robot holding (or about to hold) one object in front of a depth camera. The loop asks it to
look at the table, to move along joint-space paths and report the frames it took on the way, to grasp
and to put the object down. Everything a rig returns is what a real robot knows: depth images as its
sensor gives them, joint readings, and the camera and hand poses nominal forward kinematics of those
readings give (the poses the robot *believes*). Nothing in it is ground truth; a simulated rig keeps
its truth to itself (``nbvjax.sim.SimRig.truth``), where only the metrics read it.

Frames: world = the robot's root (z up, metres); camera = OpenCV (x right, y down, z forward); hand =
the ``grasp_link`` frame (z = approach). Joint vectors are full configurations in ``robot.joint_names``
order (rad; m for prismatic joints). Depths are float32 z-depths in metres, 0 where invalid.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["Frames", "GraspRequest", "GraspResult", "Look", "Rig"]


@dataclass(frozen=True)
class Look:
    """One depth image of the table: ``depth`` (H, W) float32 m and the camera pose ``T_world_cam``
    (4, 4) float64 the robot believes it was taken from. Pixels on the robot's own links are 0 (a real
    robot self-filters them from its kinematics)."""

    depth: np.ndarray
    T_world_cam: np.ndarray


@dataclass(frozen=True)
class Frames:
    """The frames a move took, in order: ``times`` (N,) s from the move's start; ``q`` (N, dof) the joint
    readings; ``depths`` (N, H, W) float32 m; ``T_world_cams`` and ``T_world_hands`` (N, 4, 4) float64,
    the camera and hand poses the readings give; ``frame_ids`` (N,) int64, the rig's own ids of the
    frames (a simulator's truth log, a recording's frame numbers): the loop only hands them back to
    the metrics."""

    times: np.ndarray
    q: np.ndarray
    depths: np.ndarray
    T_world_cams: np.ndarray
    T_world_hands: np.ndarray
    frame_ids: np.ndarray

    def __len__(self) -> int:
        return len(self.times)


@dataclass(frozen=True)
class GraspRequest:
    """A grasp for the rig to execute.

    ``q_arm`` (dof,): the planned joints, the hand open and at its planned pose: a BarrettHand at ``spread``
    (rad); any other hand at ``opening``, its finger openings (F,) to close from (joint values, m or rad;
    None: fully open; a BarrettHand ignores it).
    ``approach`` (m): 0 closes the fingers where the hand is (a re-grasp on a model, planned to the
    surface); > 0 is a guarded approach: the hand starts ``approach`` back along its z axis and moves
    forward until it touches something, at most ``overtravel`` m past the planned pose, backing off (in
    5 mm steps, up to ``max_backoff``) until its closed fingers stay above the table. ``mode`` names the
    grasp family ("top", "side", "pinch", "regrasp"): a pinch rises from its first touch to the lowest
    pinch that clears the table."""

    q_arm: np.ndarray
    spread: float = 0.0
    approach: float = 0.0
    overtravel: float = 0.0
    max_backoff: float = 0.0
    mode: str = "regrasp"
    opening: tuple[float, ...] | None = None


@dataclass(frozen=True)
class GraspResult:
    """What the robot knows after closing the hand: the arm's joint readings ``q_arm`` (dof,) where the
    hand stopped, the hand pose ``T_world_hand`` (4, 4) they give, the finger joints ``hand_q`` and
    which fingers stopped on contact (``touching``, one bool per finger; a real hand knows it from its
    encoders: a finger that stopped before its limit)."""

    q_arm: np.ndarray
    T_world_hand: np.ndarray
    hand_q: np.ndarray
    touching: np.ndarray

    @property
    def holds(self) -> bool:
        """At least two fingers touch: the grasp holds the object."""
        return int(np.count_nonzero(self.touching)) >= 2


@runtime_checkable
class Rig(Protocol):
    """A robot the loop can drive (simulated: ``nbvjax.sim.SimRig``; recorded: ``nbvjax.rig.ReplayRig``;
    real: a small class of driver calls, ``nbvjax.rig.DriverRig``).

    Attributes: ``robot`` (``nbvjax.kinematics.Robot``), ``sensor`` (``nbvjax.sensor.DepthSensor``, the
    sensor model the planner uses), ``table_z`` (world z of the table top, m), ``q_home`` (dof,), the
    arm folded away from the camera's view of the table.
    """

    robot: Any
    sensor: Any
    table_z: float
    q_home: np.ndarray

    def look_at(self, target) -> Look:
        """Aim the camera at the world point ``target`` (3,) with the arm at ``q_home``; one frame."""
        ...

    def observe(self, q_from, q_to, rate_hz: float) -> Frames:
        """Move the arm, holding the object, along the straight joint path ``q_from`` -> ``q_to``, taking
        frames at ``rate_hz`` (and at the end)."""
        ...

    def move(self, q_from, q_to) -> None:
        """Move along ``q_from`` -> ``q_to`` without taking frames (lifting, returning to a pose)."""
        ...

    def grasp(self, request: GraspRequest) -> GraspResult:
        """Execute ``request`` on the object standing on the table (it is then held)."""
        ...

    def release(self) -> None:
        """Open the hand where it is and back away (a grasp that did not hold; the object stays)."""
        ...

    def place(self, q_place) -> None:
        """Lower the held object at joints ``q_place`` (where it was taken) and open the hand."""
        ...

    def checkpoint(self) -> dict[str, Any]:
        """The rig's own state as JSON-able data, for a saved scan to carry (``restore`` takes it)."""
        ...

    def restore(self, state: dict[str, Any] | None) -> None:
        """Continue from ``checkpoint()`` (None: the state before anything happened)."""
        ...
