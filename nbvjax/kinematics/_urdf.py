"""URDF -> ``Robot`` arrays through yourdfpy (no meshes are loaded)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from nbvjax.kinematics.robot import _TYPES, FIXED, as_arrays, finite_or_inf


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


def _primitives(link, T_link_origin_default):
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
    return caps, boxes


def parse_urdf(cls, path, dtype):
    urdf, name = _load(path)
    robot = urdf.robot
    links = [lk.name for lk in robot.links]
    if len(set(links)) != len(links):
        raise ValueError(f"path: malformed URDF: duplicate link names in {name!r}")
    by_child, children = {}, {n: [] for n in links}
    for j in robot.joints:
        if j.type not in _TYPES:
            raise ValueError(f"path: joint {j.name!r} has unsupported type {j.type!r} (supported: {sorted(_TYPES)})")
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
    joint_by_name = {j.name: j for j in robot.joints}
    # Actuated joints: movable, not mimic, in file order.
    actuated = [j.name for j in robot.joints if j.type != "fixed" and j.mimic is None]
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

    n = len(order)
    origin = np.tile(np.eye(4), (n, 1, 1))
    axis = np.zeros((n, 3))
    mult, offs = np.zeros(n), np.zeros(n)
    parent, jnames, types, qidx = [-1] * n, [""] * n, [FIXED] * n, [-1] * n
    caps, boxes, cap_link, box_link = [], [], [], []
    link_by_name = {lk.name: lk for lk in robot.links}
    for i, ln in enumerate(order):
        c, b = _primitives(link_by_name[ln], None)
        caps += c
        boxes += b
        cap_link += [i] * len(c)
        box_link += [i] * len(b)
        if i == 0:
            continue
        j = by_child[ln]
        parent[i] = order.index(j.parent)
        jnames[i] = j.name
        if j.origin is not None:
            origin[i] = np.asarray(j.origin, float)
        types[i] = _TYPES[j.type]
        if types[i] == FIXED:
            continue
        ax = np.array([1.0, 0, 0]) if j.axis is None else np.asarray(j.axis, float)
        norm = np.linalg.norm(ax)
        if not np.isfinite(norm) or norm < 1e-9:
            raise ValueError(f"path: joint {j.name!r} has a zero or non-finite axis {ax}")
        axis[i] = ax / norm
        if j.mimic is None:
            qidx[i], mult[i] = actuated.index(j.name), 1.0
        else:
            src = joint_by_name.get(j.mimic.joint)
            if src is None or src.name not in actuated:
                raise ValueError(
                    f"path: mimic joint {j.name!r} follows {j.mimic.joint!r}, which is not an actuated joint"
                )
            qidx[i] = actuated.index(src.name)
            mult[i] = 1.0 if j.mimic.multiplier is None else float(j.mimic.multiplier)
            offs[i] = 0.0 if j.mimic.offset is None else float(j.mimic.offset)
    cs = np.array([c[0] for c in caps]).reshape(-1, 3)
    ce = np.array([c[1] for c in caps]).reshape(-1, 3)
    cr = np.array([c[2] for c in caps]).reshape(-1)
    bp = np.array([b[0] for b in boxes]).reshape(-1, 4, 4)
    bh = np.array([b[1] for b in boxes]).reshape(-1, 3)
    arrays = as_arrays(
        dtype,
        joint_origin=origin,
        joint_axis=axis,
        joint_multiplier=mult,
        joint_offset=offs,
        lower=lower,
        upper=upper,
        velocity_limit=vel,
        capsule_start=cs,
        capsule_end=ce,
        capsule_radius=cr,
        box_pose=bp,
        box_half_extents=bh,
    )
    return cls(
        **arrays,
        name=str(name),
        link_names=tuple(order),
        joint_names=tuple(actuated),
        link_parent=tuple(parent),
        link_joint=tuple(jnames),
        link_type=tuple(types),
        link_q_index=tuple(qidx),
        capsule_link=tuple(cap_link),
        box_link=tuple(box_link),
    )
