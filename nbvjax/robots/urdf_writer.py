"""Writing URDF text from kinematic tables: 4x4 NumPy transforms, DH link transforms and a small writer.

The bundled robots' URDFs (``wam``, ``panda``) are generated with these so every number comes from a
table in code. Units: metres, radians. ``origin_xml`` writes a transform as URDF ``xyz``/``rpy`` with
R = Rz(yaw) Ry(pitch) Rx(roll), the URDF convention.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

Z_TO_X = (0.0, math.pi / 2, 0.0)  # rpy turning a z-axis cylinder along x
Z_TO_Y = (-math.pi / 2, 0.0, 0.0)  # rpy turning a z-axis cylinder along y


def rot_x(a: float) -> np.ndarray:
    """Rotation by ``a`` (rad) about x, 4x4."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def rot_z(a: float) -> np.ndarray:
    """Rotation by ``a`` (rad) about z, 4x4."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def translation(x: float, y: float, z: float) -> np.ndarray:
    """Translation by (x, y, z) m, 4x4."""
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def dh_standard(a: float, alpha: float, d: float, theta: float) -> np.ndarray:
    """Standard (Spong) DH link transform Rz(theta) Tz(d) Tx(a) Rx(alpha), 4x4 NumPy."""
    return rot_z(theta) @ translation(0, 0, d) @ translation(a, 0, 0) @ rot_x(alpha)


def dh_modified(a: float, alpha: float, d: float, theta: float) -> np.ndarray:
    """Modified (Craig) DH link transform Rx(alpha) Tx(a) Rz(theta) Tz(d), 4x4 NumPy."""
    return rot_x(alpha) @ translation(a, 0, 0) @ rot_z(theta) @ translation(0, 0, d)


def fmt_float(v: float) -> str:
    """``repr`` of a float, with values below 1e-15 in magnitude written as 0.0."""
    v = 0.0 if abs(v) < 1e-15 else float(v)
    return repr(v)


def origin_xml(T: np.ndarray) -> str:
    """URDF <origin> of a 4x4 transform (rpy: R = Rz(yaw) Ry(pitch) Rx(roll))."""
    R = T[:3, :3]
    roll = math.atan2(R[2, 1], R[2, 2])
    pitch = math.atan2(-R[2, 0], math.hypot(R[2, 1], R[2, 2]))
    yaw = math.atan2(R[1, 0], R[0, 0])
    xyz = " ".join(fmt_float(x) for x in T[:3, 3])
    rpy = " ".join(fmt_float(x) for x in (roll, pitch, yaw))
    return f'<origin xyz="{xyz}" rpy="{rpy}"/>'


def geometry_xml(
    kind: str, xyz: Sequence[float] = (0.0, 0.0, 0.0), rpy: Sequence[float] = (0.0, 0.0, 0.0), **size
) -> str:
    """A <visual> and an identical <collision> element: ``kind`` "cylinder" (radius, length; along z of its
    origin), "sphere" (radius) or "box" (size: full x, y, z extents), placed at ``xyz`` (m), ``rpy`` (rad)."""
    if kind == "cylinder":
        g = f'<cylinder radius="{size["radius"]}" length="{size["length"]}"/>'
    elif kind == "sphere":
        g = f'<sphere radius="{size["radius"]}"/>'
    else:
        g = f'<box size="{" ".join(str(s) for s in size["size"])}"/>'
    o = f'<origin xyz="{" ".join(str(x) for x in xyz)}" rpy="{" ".join(fmt_float(x) for x in rpy)}"/>'
    return (
        f'    <visual>{o}<geometry>{g}</geometry><material name="grey"/></visual>\n'
        f"    <collision>{o}<geometry>{g}</geometry></collision>\n"
    )


class UrdfWriter:
    """Collects <link> and <joint> elements as text, in the order written (``parts``)."""

    def __init__(self) -> None:
        self.parts: list[str] = []

    def link(self, name: str, *geoms: str, mass: float | None = None) -> None:
        """A link with the given geometry elements (``geometry_xml``) and, with ``mass`` (kg), a nominal inertial."""
        body = "".join(geoms)
        if mass is not None:
            body += (
                f'    <inertial><mass value="{mass}"/><origin xyz="0 0 0"/>'
                f'<inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>\n'
            )
        self.parts.append(f'  <link name="{name}">\n{body}  </link>\n' if body else f'  <link name="{name}"/>\n')

    def joint(self, name, kind, parent, child, T, axis=(0, 0, 1), limit=None, mimic=None) -> None:
        """A joint of ``kind`` at origin ``T`` (4x4, parent frame); ``limit`` = (lower, upper, velocity, effort),
        ``mimic`` = (source joint, multiplier, offset)."""
        s = f'  <joint name="{name}" type="{kind}">\n    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
        s += f"    {origin_xml(T)}\n"
        if kind != "fixed":
            s += f'    <axis xyz="{" ".join(fmt_float(a) for a in axis)}"/>\n'
        if limit is not None:
            lo, hi, vel, eff = limit
            s += f'    <limit lower="{fmt_float(lo)}" upper="{fmt_float(hi)}" velocity="{vel}" effort="{eff}"/>\n'
        if mimic is not None:
            s += f'    <mimic joint="{mimic[0]}" multiplier="{fmt_float(mimic[1])}" offset="{fmt_float(mimic[2])}"/>\n'
        self.parts.append(s + "  </joint>\n")


__all__ = [
    "Z_TO_X",
    "Z_TO_Y",
    "UrdfWriter",
    "dh_modified",
    "dh_standard",
    "fmt_float",
    "geometry_xml",
    "origin_xml",
    "rot_x",
    "rot_z",
    "translation",
]
