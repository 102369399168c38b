"""A scene as the parts the renderer intersects, in the camera frame."""

from __future__ import annotations

import numpy as np

from nbvjax.sim.render.box import BoxPart
from nbvjax.sim.render.capsule import CapsulePart
from nbvjax.sim.render.mesh import MeshPart
from nbvjax.sim.render.part import Part
from nbvjax.sim.scene import Scene

__all__ = ["scene_parts"]


def scene_parts(scene: Scene) -> list[Part]:
    """Every intersectable part of the scene in the camera frame: a mesh body is one part; a body with
    ``Primitives`` (robot links, table, room) one part per capsule and box. ``Part.index`` is the position
    in the list."""
    T_cam_world = np.linalg.inv(scene.T_world_cam)
    parts: list[Part] = []
    for placed in scene.placed:
        body = placed.body
        T = T_cam_world @ placed.T_world_body
        prims = body.primitives
        if prims is None:
            parts.append(MeshPart(len(parts), body.label, body, T))
            continue
        R, o = T[:3, :3], T[:3, 3]
        for s, e, r in zip(prims.capsule_start, prims.capsule_end, prims.capsule_radius):
            parts.append(CapsulePart(len(parts), body.label, R @ s + o, R @ e + o, float(r)))
        for Tb, half in zip(prims.box_T, prims.box_half_extents):
            Tc = T @ Tb
            parts.append(
                BoxPart(len(parts), body.label, Tc[:3, :3].copy(), Tc[:3, 3].copy(), np.asarray(half, np.float64))
            )
    return parts
