"""A real robot behind the ``Rig`` protocol: :class:`DriverRig` over the few calls of a :class:`Driver`.

This is the example adapter for a lab's own robot. Its driver (ROS, libfranka, Barrett's libbarrett, a
vendor SDK) has to offer ten plain calls (:class:`Driver`): read the joints and a depth image, tell the
time, wait, point the camera, start a joint-space move and say whether it is still moving, a guarded
Cartesian move of the hand, close and open the hand. ``DriverRig`` turns them into what the loop asks
for: frames taken at a rate along a move, with the camera and hand poses nominal forward kinematics of
the joint readings give (``nbvjax.kinematics``), and grasps with a guarded approach. Nothing here needs
ROS, and nothing stops a ROS node from implementing ``Driver``.

Frames: world = the robot's root (z up, m); camera = OpenCV; joints in ``robot.joint_names`` order.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import jax.numpy as jnp
import numpy as np

from nbvjax._checks import require
from nbvjax.kinematics import link_poses
from nbvjax.rig.protocol import Frames, GraspRequest, GraspResult, Look

__all__ = ["Driver", "DriverRig"]


@runtime_checkable
class Driver(Protocol):
    """The calls a robot's driver provides (all blocking unless named ``start_``)."""

    def joints(self) -> np.ndarray:
        """The joint readings now (dof,), rad (m for prismatic joints), ``robot.joint_names`` order."""
        ...

    def depth(self) -> np.ndarray:
        """The latest depth image (H, W) float32, metres of z-depth, 0 where invalid."""
        ...

    def time(self) -> float:
        """The robot's clock, s."""
        ...

    def wait(self, seconds: float) -> None:
        """Let ``seconds`` pass on the robot's clock."""
        ...

    def point_camera(self, target) -> None:
        """Aim the camera's optical axis at the world point ``target`` (3,) (a pan-tilt, or the arm for a
        camera on the wrist), the arm otherwise at rest."""
        ...

    def start_move(self, q_to) -> None:
        """Start the straight joint-space move from where the arm is to ``q_to`` (dof,)."""
        ...

    def moving(self) -> bool:
        """Whether the move started last is still going."""
        ...

    def guarded_move(self, direction, distance: float) -> float:
        """Move the hand along the world ``direction`` (3,) (unit) by up to ``distance`` m, stopping at the
        first contact; returns the distance moved, m."""
        ...

    def close_hand(self, spread: float) -> tuple[np.ndarray, np.ndarray]:
        """Close the fingers (at ``spread`` rad, if the hand has one) until they stop; returns the finger
        joints (the hand's own order: spread first for a BarrettHand) and which fingers stopped on contact."""
        ...

    def open_hand(self) -> None:
        """Open the fingers."""
        ...


class DriverRig:
    """A ``Rig`` over a :class:`Driver` (module docstring).

    ``robot``: the robot model (``nbvjax.kinematics.Robot``) whose forward kinematics turn readings into
    poses; ``sensor``: the sensor model the planner uses; ``table_z``: world z of the table top (m);
    ``q_home``: the arm folded away from the camera's view of the table; ``camera_link`` and
    ``hand_link``: the camera's optical frame and the grasp frame. A real robot cannot go back in time:
    ``restore`` accepts only the start (None).
    """

    def __init__(
        self,
        driver: Driver,
        robot,
        sensor,
        *,
        table_z: float,
        q_home,
        camera_link: str = "camera_optical_frame",
        hand_link: str = "bhand_grasp",
    ):
        require(isinstance(driver, Driver), f"driver must implement nbvjax.rig.Driver, got {type(driver).__name__}")
        for name in (camera_link, hand_link):
            require(name in robot.link_names, f"robot has no link {name!r}")
        self.driver, self.robot, self.sensor = driver, robot, sensor
        self.table_z = float(table_z)
        self.q_home = np.asarray(q_home, np.float64)
        require(self.q_home.shape == (robot.num_joints,), f"q_home must have {robot.num_joints} joint values")
        self.links = (camera_link, hand_link)

    def _poses(self, q) -> tuple[np.ndarray, np.ndarray]:
        """(T_world_cam, T_world_hand) that nominal forward kinematics of the readings ``q`` give."""
        T = np.asarray(link_poses(self.robot, jnp.asarray(np.asarray(q, np.float64), jnp.float32), self.links))
        return T[0].astype(np.float64), T[1].astype(np.float64)

    def _depth(self) -> np.ndarray:
        depth = np.asarray(self.driver.depth(), np.float32)
        intr = self.sensor.intrinsics
        require(
            depth.shape == (intr.height, intr.width),
            f"the driver's depth is {depth.shape}, the sensor's model ({intr.height}, {intr.width})",
        )
        return depth

    def look_at(self, target) -> Look:
        self.driver.point_camera(np.asarray(target, np.float64))
        q = np.asarray(self.driver.joints(), np.float64)
        return Look(self._depth(), self._poses(q)[0])

    def observe(self, q_from, q_to, rate_hz: float) -> Frames:
        """Start the move to ``q_to`` and take a frame every 1 / ``rate_hz`` s of the robot's clock while
        it moves, and one when it has stopped."""
        require(rate_hz > 0, f"rate_hz must be positive, got {rate_hz}")
        self.driver.start_move(np.asarray(q_to, np.float64))
        t0, rows = self.driver.time(), []
        while True:
            still = self.driver.moving()
            q = np.asarray(self.driver.joints(), np.float64)
            rows.append((self.driver.time() - t0, q, self._depth(), *self._poses(q)))
            if not still:
                break
            self.driver.wait(1.0 / rate_hz)
        times, qs, depths, cams, hands = (np.stack([r[k] for r in rows]) for k in range(5))
        return Frames(times.astype(np.float64), qs, depths, cams, hands, np.arange(len(rows), dtype=np.int64))

    def move(self, q_from, q_to) -> None:
        self.driver.start_move(np.asarray(q_to, np.float64))
        while self.driver.moving():
            self.driver.wait(0.05)

    def grasp(self, request: GraspRequest) -> GraspResult:
        """Open the hand, move to the planned joints; with a guarded approach, back off ``approach`` along
        the hand's z axis and move in until contact (at most ``approach + overtravel``); close the hand.
        (``max_backoff`` and the pinch's rise are the simulator's finer model of a grasp controller; a
        driver's own guarded grasp may do the same.)"""
        self.driver.open_hand()
        self.move(None, request.q_arm)
        if request.approach > 0:
            a = self._poses(self.driver.joints())[1][:3, 2]
            self.driver.guarded_move(-a, float(request.approach))
            self.driver.guarded_move(a, float(request.approach + request.overtravel))
        hand_q, touching = self.driver.close_hand(float(request.spread))
        q = np.asarray(self.driver.joints(), np.float64)
        return GraspResult(q, self._poses(q)[1], np.asarray(hand_q, np.float64), np.asarray(touching, bool))

    def release(self) -> None:
        self.driver.open_hand()

    def place(self, q_place) -> None:
        self.move(None, q_place)
        self.driver.open_hand()

    def checkpoint(self) -> dict[str, Any]:
        return {}

    def restore(self, state: dict[str, Any] | None) -> None:
        require(state is None or state == {}, "a real robot cannot resume a saved scan's rig state")
