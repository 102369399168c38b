"""URDF -> the fields of a ``Robot`` (plain arrays and tuples) through yourdfpy.

``parse_urdf`` returns the keyword arguments of ``Robot``: links in depth-first topological order (root
first, children in file order), the joint above each link, the actuated joints (movable, not mimic, in file
order) with their limits, and the collision primitives (cylinders as capsules of the same length, spheres, boxes,
and meshes as their tighter bounding capsule or box, ``nbvjax.kinematics.mesh_fit``). ``Robot.from_urdf``
builds the module from them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np

from nbvjax.kinematics.joint_types import FIXED, URDF_JOINT_TYPES
from nbvjax.kinematics.mesh_fit import fit_primitive, load_collision_mesh


def _load(path):
    import yourdfpy

    if isinstance(path, yourdfpy.URDF):
        return path, getattr(path.robot, "name", "robot")
    if not isinstance(path, (str, Path)):
        raise ValueError(f"path must be a URDF file path or a yourdfpy.URDF, got {type(path).__name__}")
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"path: URDF file not found: {str(p)!r}")
    import xml.etree.ElementTree as ET

    try:
        root = ET.parse(str(p)).getroot()
    except ET.ParseError as e:
        raise ValueError(f"path: malformed URDF {str(p)!r}: {e}") from e
    if root.tag != "robot":
        raise ValueError(f"path: malformed URDF {str(p)!r}: root element is <{root.tag}>, not <robot>")
    try:
        urdf = yourdfpy.URDF.load(
            str(p),
            build_scene_graph=False,
            build_collision_scene_graph=False,
            load_meshes=False,
            load_collision_meshes=False,
        )
    except Exception as e:  # lxml/yourdfpy raise many types for bad XML
        raise ValueError(f"path: malformed URDF {str(p)!r}: {type(e).__name__}: {e}") from e
    if urdf.robot is None or not urdf.robot.links:
        raise ValueError(f"path: malformed URDF {str(p)!r}: no <link> elements")
    return urdf, urdf.robot.name


def finite_or_inf(value, default: float) -> float:
    """``float(value)``, or ``default`` (an infinity) when the URDF gives none or a non-finite one."""
    return default if value is None or not math.isfinite(float(value)) else float(value)


def as_arrays(dtype, **arrays) -> dict[str, Any]:
    """Each keyword's value as a jnp array of ``dtype``, converted through float64."""
    return {k: jnp.asarray(np.asarray(v, dtype=np.float64), dtype=dtype) for k, v in arrays.items()}


def _primitives(link, base: Path | None, meshes: bool):
    """Collision capsules ``(start, end, radius)`` and boxes ``(T_link_box, half_extents)`` of one link; a
    mesh becomes the tighter bounding capsule or box (``nbvjax.kinematics.mesh_fit``, files found from the
    URDF's folder ``base``)."""
    caps, boxes = [], []
    for col in link.collisions or []:
        g = col.geometry
        T = np.eye(4) if col.origin is None else np.asarray(col.origin, float)
        if g is None:
            continue
        if g.cylinder is not None:
            r, length = float(g.cylinder.radius), float(g.cylinder.length)
            h = max(length / 2 - r, 0.0)  # capsule with the cylinder's overall length
            a, b = T @ np.array([0, 0, -h, 1.0]), T @ np.array([0, 0, h, 1.0])
            caps.append((a[:3], b[:3], r))
        elif g.sphere is not None:
            caps.append((T[:3, 3], T[:3, 3], float(g.sphere.radius)))
        elif g.box is not None:
            boxes.append((T, np.asarray(g.box.size, float) / 2))
        elif g.mesh is not None and meshes:
            points = load_collision_mesh(g.mesh.filename, g.mesh.scale, T, base, link.name)
            kind, primitive = fit_primitive(points)
            (caps if kind == "capsule" else boxes).append(primitive)
    return caps, boxes


def _tree_order(joints, links: list[str]) -> tuple[dict[str, Any], list[str]]:
    """The joint above each child link and the links in depth-first order (children in file order).

    Raises ValueError for an unsupported joint type, a joint naming an unknown link, a link with two parent
    joints, other than one root, or joints that do not form a tree.
    """
    by_child, children = {}, {n: [] for n in links}
    for j in joints:
        if j.type not in URDF_JOINT_TYPES:
            raise ValueError(
                f"path: joint {j.name!r} has unsupported type {j.type!r} (supported: {sorted(URDF_JOINT_TYPES)})"
            )
        if j.parent not in children or j.child not in children:
            raise ValueError(
                f"path: malformed URDF: joint {j.name!r} names an unknown link ({j.parent!r} -> {j.child!r})"
            )
        if j.child in by_child:
            raise ValueError(f"path: malformed URDF: link {j.child!r} is the child of two joints")
        by_child[j.child] = j
        children[j.parent].append(j.child)
    roots = [n for n in links if n not in by_child]
    if len(roots) != 1:
        raise ValueError(f"path: malformed URDF: expected one root link, found {roots}")
    order, stack = [], [roots[0]]
    while stack:  # depth-first, children in file order
        n = stack.pop()
        order.append(n)
        stack.extend(reversed(children[n]))
    if len(order) != len(links):
        raise ValueError("path: malformed URDF: the joints do not form a tree")
    return by_child, order


def _limits(joint_by_name, actuated: list[str]) -> tuple[list[float], list[float], list[float]]:
    """Lower, upper (rad or m; infinite for continuous or unlimited joints) and velocity limits (inf where
    none or non-positive) of the actuated joints."""
    lower, upper, vel = [], [], []
    for jn in actuated:
        j = joint_by_name[jn]
        lim = j.limit
        if j.type == "continuous" or lim is None:
            lo, hi = -math.inf, math.inf
        else:
            lo, hi = finite_or_inf(lim.lower, -math.inf), finite_or_inf(lim.upper, math.inf)
        if j.type != "continuous" and lim is not None and lim.lower is not None and lim.upper is not None and lo > hi:
            raise ValueError(f"path: joint {jn!r} has lower limit {lo} > upper limit {hi}")
        lower.append(lo)
        upper.append(hi)
        v = None if lim is None else lim.velocity
        vel.append(math.inf if v is None or float(v) <= 0 else float(v))
    return lower, upper, vel


@dataclass
class _LinkTable:
    """Per link (in tree order): the joint above it and the link's collision primitives, filled by rows."""

    n: int
    origin: np.ndarray = field(init=False)
    axis: np.ndarray = field(init=False)
    mult: np.ndarray = field(init=False)
    offs: np.ndarray = field(init=False)
    parent: list[int] = field(init=False)
    jnames: list[str] = field(init=False)
    types: list[int] = field(init=False)
    qidx: list[int] = field(init=False)
    caps: list = field(default_factory=list)
    boxes: list = field(default_factory=list)
    cap_link: list[int] = field(default_factory=list)
    box_link: list[int] = field(default_factory=list)

    def __post_init__(self) -> None:
        n = self.n
        self.origin = np.tile(np.eye(4), (n, 1, 1))
        self.axis = np.zeros((n, 3))
        self.mult, self.offs = np.zeros(n), np.zeros(n)
        self.parent, self.jnames, self.types, self.qidx = [-1] * n, [""] * n, [FIXED] * n, [-1] * n

    def add_primitives(self, i: int, link, base: Path | None, meshes: bool) -> None:
        c, b = _primitives(link, base, meshes)
        self.caps += c
        self.boxes += b
        self.cap_link += [i] * len(c)
        self.box_link += [i] * len(b)

    def set_joint(self, i: int, j, order: list[str], joint_by_name, actuated: list[str]) -> None:
        """Row i from joint ``j`` (whose child is link i): parent, origin, type, unit axis, q map."""
        self.parent[i] = order.index(j.parent)
        self.jnames[i] = j.name
        if j.origin is not None:
            self.origin[i] = np.asarray(j.origin, float)
        self.types[i] = URDF_JOINT_TYPES[j.type]
        if self.types[i] == FIXED:
            return
        ax = np.array([1.0, 0, 0]) if j.axis is None else np.asarray(j.axis, float)
        norm = np.linalg.norm(ax)
        if not np.isfinite(norm) or norm < 1e-9:
            raise ValueError(f"path: joint {j.name!r} has a zero or non-finite axis {ax}")
        self.axis[i] = ax / norm
        if j.mimic is None:
            self.qidx[i], self.mult[i] = actuated.index(j.name), 1.0
            return
        src = joint_by_name.get(j.mimic.joint)
        if src is None or src.name not in actuated:
            raise ValueError(f"path: mimic joint {j.name!r} follows {j.mimic.joint!r}, which is not an actuated joint")
        self.qidx[i] = actuated.index(src.name)
        self.mult[i] = 1.0 if j.mimic.multiplier is None else float(j.mimic.multiplier)
        self.offs[i] = 0.0 if j.mimic.offset is None else float(j.mimic.offset)

    def primitive_arrays(self) -> dict[str, np.ndarray]:
        """The capsules and boxes stacked (empty arrays of the right trailing shape when there are none)."""
        return {
            "capsule_start": np.array([c[0] for c in self.caps]).reshape(-1, 3),
            "capsule_end": np.array([c[1] for c in self.caps]).reshape(-1, 3),
            "capsule_radius": np.array([c[2] for c in self.caps]).reshape(-1),
            "box_pose": np.array([b[0] for b in self.boxes]).reshape(-1, 4, 4),
            "box_half_extents": np.array([b[1] for b in self.boxes]).reshape(-1, 3),
        }


def parse_urdf(path, dtype, collision_meshes: bool = True) -> dict[str, Any]:
    """The keyword arguments of ``Robot`` for the URDF at ``path`` (or a loaded ``yourdfpy.URDF``).
    ``collision_meshes=False`` leaves collision meshes out (the kinematics alone, without their files).

    Arrays are jnp arrays of ``dtype``; names and topology are tuples. Raises ValueError for a missing or
    malformed file, an unsupported joint type, inverted limits, a zero axis or a mimic of a non-actuated joint.
    """
    urdf, name = _load(path)
    base = Path(path).resolve().parent if isinstance(path, (str, Path)) else None
    robot = urdf.robot
    links = [lk.name for lk in robot.links]
    if len(set(links)) != len(links):
        raise ValueError(f"path: malformed URDF: duplicate link names in {name!r}")
    by_child, order = _tree_order(robot.joints, links)
    joint_by_name = {j.name: j for j in robot.joints}
    # Actuated joints: movable, not mimic, in file order.
    actuated = [j.name for j in robot.joints if j.type != "fixed" and j.mimic is None]
    lower, upper, vel = _limits(joint_by_name, actuated)
    table = _LinkTable(len(order))
    link_by_name = {lk.name: lk for lk in robot.links}
    for i, ln in enumerate(order):
        table.add_primitives(i, link_by_name[ln], base, collision_meshes)
        if i > 0:
            table.set_joint(i, by_child[ln], order, joint_by_name, actuated)
    arrays = as_arrays(
        dtype,
        joint_origin=table.origin,
        joint_axis=table.axis,
        joint_multiplier=table.mult,
        joint_offset=table.offs,
        lower=lower,
        upper=upper,
        velocity_limit=vel,
        **table.primitive_arrays(),
    )
    return {
        **arrays,
        "name": str(name),
        "link_names": tuple(order),
        "joint_names": tuple(actuated),
        "link_parent": tuple(table.parent),
        "link_joint": tuple(table.jnames),
        "link_type": tuple(table.types),
        "link_q_index": tuple(table.qidx),
        "capsule_link": tuple(table.cap_link),
        "box_link": tuple(table.box_link),
    }


__all__ = ["as_arrays", "finite_or_inf", "parse_urdf"]
