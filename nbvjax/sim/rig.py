"""The robot in the simulator: camera pose, hand and arm geometry at a joint configuration, from a URDF.

Uses ``nbvjax.kinematics`` (forward kinematics of the URDF's tree) and the URDF's collision primitives
(capsules and boxes per link). The hand's links (label HAND) are ``hand_links`` when given, else the links
whose names start with ``hand_prefix``; every other link with geometry is the arm (label ARM), except the
camera's own mount (``mount_links``, else the links named with ``mount_prefixes``), which the camera cannot
see. The camera is the optical frame of ``camera_link`` (times ``camera_offset``, T_link_cam) or a fixed
``camera_pose`` (T_world_cam). :meth:`RobotRig.from_spec` takes all of these from a ``RobotSpec``. Poses
are in the URDF root frame (``world``, the robot base), metres; camera frames are OpenCV's.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from nbvjax._checks import require
from nbvjax.geometry import Boxes, Capsules, Occluder
from nbvjax.sim.bodies import ARM, HAND, Body, Primitives, primitive_body
from nbvjax.sim.scene import Placed, Room, Table, make_scene

__all__ = ["RigState", "RobotRig", "mount_links"]


@dataclass(frozen=True)
class RigState:
    """The rig at one configuration q: camera and grasp-frame poses (4, 4 float64), the hand and arm
    occluders (world frame) and the robot's rendered link bodies with their world poses."""

    q: np.ndarray
    T_world_cam: np.ndarray
    T_world_hand: np.ndarray
    hand: Occluder
    arm: Occluder
    bodies: tuple[Placed, ...]


def _names_in(robot, links, what: str) -> np.ndarray:
    """(n_links,) bool: which of ``robot``'s links are in ``links`` (each must be one: ValueError naming ``what``)."""
    links = tuple(links)
    for name in links:
        require(name in robot.link_names, f"{what}: robot has no link {name!r}")
    return np.array([n in links for n in robot.link_names])


def _rigid(T, name: str) -> np.ndarray | None:
    if T is None:
        return None
    T = np.asarray(T, np.float64)
    require(
        T.shape == (4, 4) and np.all(np.isfinite(T)) and np.allclose(T[3], [0, 0, 0, 1]),
        f"{name} must be a finite (4, 4) rigid transform, got shape {T.shape}",
    )
    return T


def mount_links(robot, camera_link: str | None, grasp_link: str) -> tuple[str, ...]:
    """The links that carry the camera and not the hand: every link on the root-to-``camera_link`` path or
    below it that is not on the root-to-``grasp_link`` path and does not carry the grasp link (the WAM's
    pan-tilt unit and camera; a wrist camera's own mount; none for a fixed camera)."""
    if camera_link is None:
        return ()
    to_hand = set(_path(robot, grasp_link))
    start = [n for n in _path(robot, camera_link) if n not in to_hand]
    return tuple(
        n
        for n in robot.link_names
        if n not in to_hand and any(s in _path(robot, n) for s in start) and grasp_link not in _below(robot, n)
    )


def _path(robot, link: str) -> list[str]:
    """Link names from the root to ``link`` (inclusive)."""
    names, i, out = robot.link_names, robot.link_index(link), []
    while i >= 0:
        out.append(names[i])
        i = robot.link_parent[i]
    return out[::-1]


def _below(robot, link: str) -> set[str]:
    """``link`` and every link below it."""
    return {n for n in robot.link_names if link in _path(robot, n)}


class RobotRig:
    """A robot (``nbvjax.kinematics.Robot``) with its link bodies built once for rendering.

    ``camera_link`` (with ``camera_offset``, T_link_cam, default identity) or a fixed ``camera_pose``
    (T_world_cam; then ``camera_link`` may be None): the depth camera. ``hand_link``: the grasp frame.
    ``hand_links`` / ``mount_links``: the hand's and the camera mount's links by name (None: by the
    prefixes). The defaults are the bundled WAM's; :meth:`from_spec` builds any robot's."""

    def __init__(
        self,
        robot=None,
        *,
        camera_link: str | None = "camera_optical_frame",
        hand_link: str = "bhand_grasp",
        hand_prefix: str = "bhand_",
        mount_prefixes: tuple[str, ...] = ("ptu_", "camera_"),
        hand_links: tuple[str, ...] | None = None,
        mount_links: tuple[str, ...] | None = None,
        camera_pose=None,
        camera_offset=None,
    ):
        from nbvjax.kinematics import Robot

        if robot is None:
            from nbvjax.robots import wam_bhand_urdf_path

            robot = Robot.from_urdf(wam_bhand_urdf_path())
        require(isinstance(robot, Robot), f"robot must be an nbvjax.kinematics.Robot, got {type(robot).__name__}")
        require(
            (camera_link is None) != (camera_pose is None),
            "give either camera_link (a camera on a link) or camera_pose (a fixed camera), not both",
        )
        for name in (hand_link,) if camera_link is None else (camera_link, hand_link):
            require(name in robot.link_names, f"robot has no link {name!r}")
        self.robot = robot
        self.camera_pose = _rigid(camera_pose, "camera_pose")
        """The fixed camera's T_world_cam (4, 4), or None for a camera on ``camera_link``."""
        self.camera_offset = _rigid(camera_offset, "camera_offset")
        self.camera_link = camera_link
        self.hand_link = hand_link
        self.camera_index = -1 if camera_link is None else robot.link_index(camera_link)
        self.hand_index = robot.link_index(hand_link)
        names = robot.link_names
        self._cap_link = np.asarray(robot.capsule_link, np.int64)
        self._box_link = np.asarray(robot.box_link, np.int64)
        self._cap = (
            np.asarray(robot.capsule_start, np.float64),
            np.asarray(robot.capsule_end, np.float64),
            np.asarray(robot.capsule_radius, np.float64),
        )
        self._box = (np.asarray(robot.box_pose, np.float64), np.asarray(robot.box_half_extents, np.float64))
        if mount_links is None:
            is_mount = np.array([n.startswith(mount_prefixes) for n in names])
        else:
            is_mount = _names_in(robot, mount_links, "mount_links")
        if hand_links is None:
            is_hand = np.array([n.startswith(hand_prefix) for n in names])
        else:
            is_hand = _names_in(robot, hand_links, "hand_links")
        self.hand_links = tuple(n for n, h in zip(names, is_hand) if h)
        """The hand's links (those labelled HAND)."""
        self._cap_hand = is_hand[self._cap_link] if len(self._cap_link) else np.zeros(0, bool)
        self._box_hand = is_hand[self._box_link] if len(self._box_link) else np.zeros(0, bool)
        self._cap_keep = ~is_mount[self._cap_link] if len(self._cap_link) else np.zeros(0, bool)
        self._box_keep = ~is_mount[self._box_link] if len(self._box_link) else np.zeros(0, bool)
        self.link_bodies: dict[int, Body] = {}
        for link in range(len(names)):
            if is_mount[link]:
                continue
            prims = Primitives.make(
                [(s, e, r) for s, e, r, l in zip(*self._cap, self._cap_link) if l == link],
                [(T, he) for T, he, l in zip(*self._box, self._box_link) if l == link],
            )
            if prims.count:
                self.link_bodies[link] = primitive_body(prims, HAND if is_hand[link] else ARM, names[link])

    @classmethod
    def from_spec(cls, spec, robot=None) -> RobotRig:
        """The rig of a ``nbvjax.robots.RobotSpec``: its camera (``camera_link`` with ``camera_offset``, or the
        fixed ``camera_pose``), its ``grasp_link``, its ``hand_links`` as the hand (default: the links below
        the grasp link's parent that carry geometry), the camera's mount (:func:`mount_links`) left out, the
        rest of the links with geometry as the arm. ``robot``: the spec's URDF (default ``spec.load_robot()``)."""
        from nbvjax.robots import RobotSpec

        require(isinstance(spec, RobotSpec), f"spec must be a RobotSpec, got {type(spec).__name__}")
        robot = spec.load_robot() if robot is None else robot
        hand_links = spec.hand_links
        if hand_links is None:
            parent = robot.link_names[robot.link_parent[robot.link_index(spec.grasp_link)]]
            hand_links = tuple(sorted(_below(robot, parent), key=robot.link_index))
        return cls(
            robot,
            camera_link=spec.camera_link,
            hand_link=spec.grasp_link,
            hand_links=tuple(hand_links),
            mount_links=mount_links(robot, spec.camera_link, spec.grasp_link),
            camera_pose=spec.T_world_cam,
            camera_offset=spec.T_link_cam,
        )

    @property
    def fixed_camera(self) -> bool:
        """Whether the camera is fixed in the world (``camera_pose``): no joint moves or aims it."""
        return self.camera_pose is not None

    def camera_from_poses(self, poses: np.ndarray) -> np.ndarray:
        """T_world_cam (4, 4) from the link poses ``poses`` (n_links, 4, 4) of one configuration."""
        if self.camera_pose is not None:
            return self.camera_pose.copy()
        T = poses[self.camera_index]
        return T if self.camera_offset is None else T @ self.camera_offset

    def link_poses(self, q) -> np.ndarray:
        """T_world_link (n_links, 4, 4) float64 at configuration ``q`` (robot.joint_names order)."""
        from nbvjax.kinematics import forward_kinematics

        return np.asarray(forward_kinematics(self.robot, jnp.asarray(q, jnp.float32)), np.float64)

    def _occluder(self, poses, hand: bool) -> Occluder:
        cs = (self._cap_hand == hand) & self._cap_keep
        bs = (self._box_hand == hand) & self._box_keep
        T = poses[self._cap_link[cs]]
        start = np.einsum("kij,kj->ki", T[:, :3, :3], self._cap[0][cs]) + T[:, :3, 3]
        end = np.einsum("kij,kj->ki", T[:, :3, :3], self._cap[1][cs]) + T[:, :3, 3]
        boxes = poses[self._box_link[bs]] @ self._box[0][bs]
        f32 = lambda a: jnp.asarray(a, jnp.float32)
        return Occluder(
            Capsules(f32(start).reshape(-1, 3), f32(end).reshape(-1, 3), f32(self._cap[2][cs])),
            Boxes(f32(boxes).reshape(-1, 4, 4), f32(self._box[1][bs]).reshape(-1, 3)),
        )

    def state(self, q) -> RigState:
        """Everything the simulator needs from the robot at ``q``."""
        q = np.asarray(q, np.float64)
        require(
            q.shape == (self.robot.num_joints,) and np.all(np.isfinite(q)),
            f"q must be {self.robot.num_joints} finite joint values, got shape {q.shape}",
        )
        poses = self.link_poses(q)
        bodies = tuple(Placed(body, poses[link]) for link, body in self.link_bodies.items())
        return RigState(
            q,
            self.camera_from_poses(poses),
            poses[self.hand_index],
            self._occluder(poses, True),
            self._occluder(poses, False),
            bodies,
        )

    def scene(
        self,
        q,
        obj,
        *,
        T_hand_obj=None,
        T_world_obj=None,
        table: Table | None = Table(),
        room: Room | None = Room(),
        T_world_cam=None,
    ):
        """The scene at ``q``: the object held with ``T_hand_obj`` (grasp frame) or placed/resting.

        ``T_world_cam`` overrides the camera pose from the URDF's camera link (e.g. an external camera).
        """
        st = self.state(q)
        held = T_hand_obj is not None
        return make_scene(
            obj,
            st.T_world_cam if T_world_cam is None else T_world_cam,
            T_world_obj=T_world_obj,
            T_world_hand=st.T_world_hand if held else None,
            T_hand_obj=T_hand_obj,
            hand=st.hand,
            arm=st.arm,
            robot_bodies=st.bodies,
            table=table,
            room=room,
        )

    def aim_camera(self, q, target, *, pan_joint: str = "ptu_pan", tilt_joint: str = "ptu_tilt") -> np.ndarray:
        """``q`` with the pan and tilt joints set so that the optical axis passes through ``target``
        (world frame, m). Raises ValueError when the pan-tilt limits cannot reach that direction, or for a
        fixed camera (nothing aims it)."""
        require(not self.fixed_camera, "aim_camera: the camera is fixed (camera_pose); no joint aims it")
        q = np.asarray(self.state(q).q, np.float64).copy()
        target = np.asarray(target, np.float64)
        require(target.shape == (3,) and np.all(np.isfinite(target)), f"target must be a finite 3-vector, got {target}")
        idx = [self.robot.joint_index(pan_joint), self.robot.joint_index(tilt_joint)]
        lower = np.asarray(self.robot.lower, np.float64)[idx]
        upper = np.asarray(self.robot.upper, np.float64)[idx]

        def miss(angles):  # optical axis x unit direction to the target (0 when aimed)
            qq = q.copy()
            qq[idx] = angles
            T = self.camera_from_poses(self.link_poses(qq))
            to_target = target - T[:3, 3]
            return np.cross(T[:3, 2], to_target / np.linalg.norm(to_target))

        # Gauss-Newton on two angles with central differences (forward kinematics runs in float32).
        angles, h = np.clip(q[idx], lower, upper), 1e-3
        for _ in range(30):
            r = miss(angles)
            J = np.stack([(miss(angles + h * e) - miss(angles - h * e)) / (2 * h) for e in np.eye(2)], axis=1)
            step = np.linalg.lstsq(J, -r, rcond=None)[0]
            angles = np.clip(angles + step, lower, upper)
            if np.linalg.norm(step) < 1e-7:
                break
        q[idx] = angles
        T = self.camera_from_poses(self.link_poses(q))
        to_target = target - T[:3, 3]
        require(
            float(T[:3, 2] @ to_target) > 0 and np.linalg.norm(miss(angles)) < 1e-3,
            f"the camera cannot be aimed at {target.tolist()} within the pan-tilt limits",
        )
        return q
