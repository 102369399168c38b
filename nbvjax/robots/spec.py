"""``RobotSpec``: a robot as data — its URDF, the arm joints, the hand and the camera — read from a TOML file.

The keys are an interface (scripts outside the repository write these files; issue 19):

- ``urdf`` (string): the URDF, a path relative to the TOML file's directory (or absolute).
- ``hand``: ``"barrett"`` or ``"parallel"``.
- ``grasp_link``: the grasp frame, z = the approach direction; origin = the palm surface centre
  (``barrett``) or the point midway between the fingertips (``parallel``).
- ``finger_joints`` (list of names): the hand's joints; mimic joints are allowed.
- exactly one of ``camera_pose`` (a fixed camera: T_world_cam, 4x4 row-major nested list, metres) and
  ``camera_link`` (a camera on a link of the URDF) with optional ``camera_offset`` (4x4, T_link_cam; default
  identity). The camera frame is OpenCV's (x right, y down, z forward).
- optional ``home`` (arm joint values, rad, in ``arm_joints`` order), ``table_height`` (world z of the
  table top, m), ``object_xy`` (where the object stands, world x, y in m), ``arm_joints`` (default: the
  actuated joints that move ``grasp_link``, less the fingers'), ``hand_links`` (link names).
- optional ``depth_range`` ([min, max] z-depths in m that the depth camera returns; default the
  PrimeSense's 0.5 to 5 m) and ``view_ranges`` (the planner's candidate camera distances to the object's
  centre, m, in order of preference, each within ``depth_range``; default ``ScanConfig.ranges`` for a
  fixed camera, ``nbvjax.views.EYE_IN_HAND_RANGES`` for a camera on the arm). A wrist camera that measures
  nearer than 0.5 m (an Intel RealSense D435 returns depth from about 0.28 m) sets both: from 0.5 m the
  arm cannot hold a camera low on the far side of the object.

"world" is the URDF's root link frame (z up). Any other key, a value of the wrong type or shape, a name
the URDF lacks, or a ``home`` of the wrong length or outside the joint limits raises ``RobotSpecError``
(a ``ValueError``) naming the key and the file. The URDF is read with ``nbvjax.kinematics.Robot``.
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, cast

import numpy as np

from nbvjax.kinematics.joint_types import FIXED
from nbvjax.kinematics.robot import Robot
from nbvjax.robots.spec_values import Matrix4, RobotSpecError, SpecReader, toml_text
from nbvjax.sensor import DepthSensor

HANDS = ("barrett", "parallel")
"""The hand kinds a spec may name."""
REQUIRED_KEYS = ("urdf", "hand", "grasp_link", "finger_joints")
OPTIONAL_KEYS = (
    "camera_pose",
    "camera_link",
    "camera_offset",
    "home",
    "table_height",
    "object_xy",
    "arm_joints",
    "hand_links",
    "depth_range",
    "view_ranges",
)
SPEC_KEYS = REQUIRED_KEYS + OPTIONAL_KEYS
"""Every key a spec TOML may hold, in the order ``to_dict`` writes them."""
LIMIT_TOLERANCE = 1e-6
"""rad or m: how far ``home`` may lie outside a joint limit (the URDF's limits load as float32)."""

_IDENTITY: Matrix4 = tuple(tuple(float(i == j) for j in range(4)) for i in range(4))  # type: ignore[assignment]


@dataclass(frozen=True)
class RobotSpec:
    """A robot for the loop: URDF, arm joints, hand and camera (see the module docstring for the keys).

    Frames and units: metres and radians; ``camera_pose`` is T_world_cam (world = the URDF's root link),
    ``camera_offset`` T_link_cam in ``camera_link``'s frame, both OpenCV camera frames, as row-major
    4x4 tuples (``T_world_cam`` / ``T_link_cam`` give them as arrays). ``camera_joints`` (derived, not a
    key) are the actuated joints that move the camera: empty for a fixed ``camera_pose``; the WAM's pan-tilt
    joints; arm joints for a camera on the wrist (``eye_in_hand``). ``source`` is the TOML file it was read
    from (not compared). Build one with :meth:`load` or :meth:`from_dict`, which validate against the URDF.
    """

    urdf: Path
    hand: Literal["barrett", "parallel"]
    grasp_link: str
    finger_joints: tuple[str, ...]
    arm_joints: tuple[str, ...]
    camera_pose: Matrix4 | None = None
    camera_link: str | None = None
    camera_offset: Matrix4 | None = None
    home: tuple[float, ...] | None = None
    table_height: float | None = None
    object_xy: tuple[float, float] | None = None
    hand_links: tuple[str, ...] | None = None
    depth_range: tuple[float, float] | None = None
    view_ranges: tuple[float, ...] | None = None
    camera_joints: tuple[str, ...] = ()
    source: Path | None = field(default=None, compare=False)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> RobotSpec:
        """Read and validate the TOML spec at ``path``; relative URDF paths are relative to its directory."""
        p = Path(path)
        if not p.is_file():
            raise RobotSpecError(p, None, "file not found")
        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
            raise RobotSpecError(p, None, f"not valid TOML: {e}") from e
        return cls.from_dict(data, base_dir=p.parent, source=p)

    @classmethod
    def from_dict(
        cls, data: Mapping[str, Any], base_dir: str | os.PathLike[str] = ".", source: Path | None = None
    ) -> RobotSpec:
        """Validate a spec table (the TOML's keys); ``base_dir`` anchors a relative ``urdf``."""
        r = SpecReader(data, source)
        unknown = sorted(set(data) - set(SPEC_KEYS))
        if unknown:
            raise r.error(unknown[0], f"unknown key (known keys: {list(SPEC_KEYS)})")
        for key in REQUIRED_KEYS:
            if key not in data:
                raise r.error(key, "missing (required)")
        urdf = (Path(base_dir) / r.string("urdf")).resolve()
        robot = _load_urdf(r, urdf)
        hand = r.string("hand")
        if hand not in HANDS:
            raise r.error("hand", f"unknown hand {hand!r}; the hands are {list(HANDS)}")
        grasp_link = _link(r, robot, "grasp_link", r.string("grasp_link"))
        fingers = _finger_joints(r, robot)
        arm = _arm_joints(r, robot, grasp_link, fingers)
        camera_pose, camera_link, camera_offset = _camera(r, robot)
        hand_links = r.names("hand_links") if r.has("hand_links") else None
        for name in hand_links or ():
            _link(r, robot, "hand_links", name)
        depth_range, view_ranges = _ranges(r)
        return cls(
            urdf=urdf,
            hand=cast(Literal["barrett", "parallel"], hand),
            grasp_link=grasp_link,
            finger_joints=fingers,
            arm_joints=arm,
            camera_pose=camera_pose,
            camera_link=camera_link,
            camera_offset=camera_offset,
            home=_home(r, robot, arm) if r.has("home") else None,
            table_height=r.number("table_height") if r.has("table_height") else None,
            object_xy=cast(tuple[float, float], r.numbers("object_xy", 2)) if r.has("object_xy") else None,
            hand_links=hand_links,
            depth_range=depth_range,
            view_ranges=view_ranges,
            camera_joints=robot.chain_joints(camera_link) if camera_link is not None else (),
            source=source,
        )

    @property
    def T_world_cam(self) -> np.ndarray | None:
        """The fixed camera's pose (4, 4) float64, or None for a camera on a link."""
        return None if self.camera_pose is None else np.array(self.camera_pose, np.float64)

    @property
    def T_link_cam(self) -> np.ndarray | None:
        """The camera in ``camera_link``'s frame (4, 4) float64, or None for a fixed camera."""
        return None if self.camera_offset is None else np.array(self.camera_offset, np.float64)

    @property
    def eye_in_hand(self) -> bool:
        """Whether an arm joint moves the camera (a camera on the arm: no in-hand grasps)."""
        return bool(set(self.camera_joints) & set(self.arm_joints))

    def sensor(self, intrinsics=None) -> DepthSensor:
        """The depth camera's model (``nbvjax.sensor.DepthSensor``): the PrimeSense's (``intrinsics``, default
        its own), measuring over the spec's ``depth_range`` when it has one."""
        if self.depth_range is None:
            return DepthSensor.primesense(intrinsics)
        near, far = self.depth_range
        return DepthSensor.primesense(intrinsics, min_range=near, max_range=far)

    def load_robot(self, dtype=np.float32) -> Robot:
        """The URDF as an ``nbvjax.kinematics.Robot``."""
        return Robot.from_urdf(self.urdf, dtype)

    def to_dict(self, relative_to: str | os.PathLike[str] | None = None) -> dict[str, Any]:
        """The spec's TOML table (plain lists, floats and strings; absent optional keys left out).

        ``urdf`` is absolute, or relative to ``relative_to`` when given; ``arm_joints`` is always written
        (the resolved list) and ``camera_offset`` whenever ``camera_link`` is, so ``from_dict`` of the
        result (with ``base_dir=relative_to``) gives an equal spec.
        """
        urdf = str(self.urdf) if relative_to is None else os.path.relpath(self.urdf, Path(relative_to).resolve())
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        values["urdf"] = urdf
        out: dict[str, Any] = {}
        for key in SPEC_KEYS:
            v = values[key]
            if v is not None:
                out[key] = [list(row) for row in v] if key in ("camera_pose", "camera_offset") else _plain(v)
        return out

    def to_toml(self, relative_to: str | os.PathLike[str] | None = None, header: str = "") -> str:
        """The spec as TOML text (see :meth:`to_dict`), under optional ``header`` comment lines."""
        return toml_text(self.to_dict(relative_to), header)

    def save(self, path: str | os.PathLike[str], header: str = "") -> Path:
        """Write the spec to ``path`` as TOML, ``urdf`` relative to its directory (``load`` reads it back)."""
        p = Path(path)
        p.write_text(self.to_toml(relative_to=p.parent, header=header), encoding="utf-8")
        return p


def spec_sensor(spec: RobotSpec | None, intrinsics=None) -> DepthSensor:
    """The depth camera of the robot ``spec`` (``RobotSpec.sensor``: the PrimeSense over its
    ``depth_range``), or the PrimeSense for None (the bundled WAM, as before specs); ``intrinsics`` default
    the PrimeSense's own."""
    return DepthSensor.primesense(intrinsics) if spec is None else spec.sensor(intrinsics)


def _plain(v: Any) -> Any:
    return list(v) if isinstance(v, tuple) else v


def _load_urdf(r: SpecReader, urdf: Path) -> Robot:
    if not urdf.is_file():
        raise r.error("urdf", f"URDF file not found: {str(urdf)!r}")
    try:
        return Robot.from_urdf(urdf)
    except ValueError as e:
        raise r.error("urdf", f"cannot load {str(urdf)!r}: {e}") from e


def _link(r: SpecReader, robot: Robot, key: str, name: str) -> str:
    if name not in robot.link_names:
        raise r.error(key, f"link {name!r} is not in the URDF {robot.name!r} (links: {list(robot.link_names)})")
    return name


def _movable_joints(robot: Robot) -> list[str]:
    """Every revolute, continuous or prismatic joint of the URDF, mimic joints included."""
    return [robot.link_joint[i] for i in range(1, robot.num_links) if robot.link_type[i] != FIXED]


def _finger_joints(r: SpecReader, robot: Robot) -> tuple[str, ...]:
    fingers = r.names("finger_joints")
    movable = _movable_joints(robot)
    for name in fingers:
        if name not in movable:
            msg = f"joint {name!r} is not a movable joint of the URDF {robot.name!r} (movable: {movable})"
            raise r.error("finger_joints", msg)
    return fingers


def _arm_joints(r: SpecReader, robot: Robot, grasp_link: str, fingers: tuple[str, ...]) -> tuple[str, ...]:
    """The given ``arm_joints`` (actuated, none a finger's), or the actuated joints moving the grasp link less
    those that drive a finger joint."""
    finger_sources = {
        robot.joint_names[robot.link_q_index[i]]
        for i in range(1, robot.num_links)
        if robot.link_joint[i] in fingers and robot.link_q_index[i] >= 0
    }
    if not r.has("arm_joints"):
        arm = tuple(j for j in robot.chain_joints(grasp_link) if j not in finger_sources)
        if not arm:
            raise r.error("arm_joints", f"no actuated joint moves grasp_link {grasp_link!r}; name arm_joints")
        return arm
    arm = r.names("arm_joints")
    for name in arm:
        if name not in robot.joint_names:
            raise r.error(
                "arm_joints",
                f"joint {name!r} is not an actuated (non-mimic) joint of the URDF {robot.name!r} "
                f"(actuated: {list(robot.joint_names)})",
            )
        if name in finger_sources:
            raise r.error("arm_joints", f"joint {name!r} drives a finger joint")
    return arm


def _ranges(r: SpecReader) -> tuple[tuple[float, float] | None, tuple[float, ...] | None]:
    """(depth_range, view_ranges), each None when absent: 0 < min < max; each view range positive and
    within the depth range (the PrimeSense's 0.5 to 5 m without one)."""
    depth_range = None
    if r.has("depth_range"):
        near, far = r.numbers("depth_range", 2)
        if not 0 < near < far:
            raise r.error("depth_range", f"must be [min, max] with 0 < min < max (m), got {[near, far]}")
        depth_range = (near, far)
    if not r.has("view_ranges"):
        return depth_range, None
    views = r.numbers("view_ranges")
    primesense = DepthSensor.primesense()
    near, far = depth_range or (float(primesense.min_range), float(primesense.max_range))
    if not views or not all(near < v <= far for v in views):
        source = "depth_range" if depth_range else "the PrimeSense's default range"
        raise r.error("view_ranges", f"must be a non-empty list within {source} ({near}, {far}] m, got {list(views)}")
    return depth_range, views


def _camera(r: SpecReader, robot: Robot) -> tuple[Matrix4 | None, str | None, Matrix4 | None]:
    """(camera_pose, camera_link, camera_offset): exactly one of the first two."""
    has_pose, has_link = r.has("camera_pose"), r.has("camera_link")
    if has_pose and has_link:
        raise r.error("camera_pose", "give either camera_pose (a fixed camera) or camera_link, not both")
    if not has_pose and not has_link:
        raise r.error("camera_pose", "missing: give camera_pose (a fixed camera) or camera_link (a camera on a link)")
    if has_pose:
        if r.has("camera_offset"):
            raise r.error("camera_offset", "only with camera_link (a fixed camera_pose is already T_world_cam)")
        return r.rigid("camera_pose"), None, None
    link = _link(r, robot, "camera_link", r.string("camera_link"))
    return None, link, r.rigid("camera_offset") if r.has("camera_offset") else _IDENTITY


def _home(r: SpecReader, robot: Robot, arm: tuple[str, ...]) -> tuple[float, ...]:
    home = r.numbers("home")
    if len(home) != len(arm):
        raise r.error("home", f"has {len(home)} values for the {len(arm)} arm joints {list(arm)}")
    lower, upper = np.asarray(robot.lower, np.float64), np.asarray(robot.upper, np.float64)
    for name, v in zip(arm, home):
        k = robot.joint_index(name)
        if not lower[k] - LIMIT_TOLERANCE <= v <= upper[k] + LIMIT_TOLERANCE:
            raise r.error("home", f"{name} = {v} is outside its limits [{lower[k]:.6g}, {upper[k]:.6g}]")
    return home


__all__ = [
    "HANDS",
    "LIMIT_TOLERANCE",
    "OPTIONAL_KEYS",
    "REQUIRED_KEYS",
    "SPEC_KEYS",
    "RobotSpec",
    "RobotSpecError",
    "spec_sensor",
]
