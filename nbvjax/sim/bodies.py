"""Rigid triangle-mesh bodies for ray casting, and tessellation of hand/arm primitives.

A ``Body`` holds a mesh in its own frame (metres), a label saying what it is (object, hand, arm, table,
room), and an Embree scene built once and reused for every frame: per frame only the body's pose
changes, and rays are moved into the body frame rather than the mesh into the world.

A body made of capsules and boxes (hand and arm links, table, room) also carries its ``Primitives``:
the renderer then intersects those exactly (closed form) and never casts against the mesh,
which is only their tessellation (for display, export and the mesh-based API).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np
import trimesh

from nbvjax.geometry import Occluder
from nbvjax.sim.objects import validate_mesh

__all__ = [
    "ARM",
    "CAPSULE_SECTIONS",
    "HAND",
    "LABEL_NAMES",
    "NONE",
    "OBJECT",
    "ROOM",
    "TABLE",
    "Body",
    "Primitives",
    "box_mesh",
    "capsule_mesh",
    "occluder_body",
    "occluder_mesh",
    "occluder_primitives",
    "primitive_body",
]

NONE, OBJECT, HAND, ARM, TABLE, ROOM = 0, 1, 2, 3, 4, 5
LABEL_NAMES = {NONE: "none", OBJECT: "object", HAND: "hand", ARM: "arm", TABLE: "table", ROOM: "room"}

CAPSULE_SECTIONS = 48  # segments around a capsule; chord sag r (1 - cos(pi/48)) ~ 0.2% of r


@dataclass(frozen=True)
class Primitives:
    """Capsules (segment ``capsule_start``–``capsule_end``, ``capsule_radius``) and oriented boxes (centre
    and axes ``box_T``, ``box_half_extents``) in a body's frame (metres, float64)."""

    capsule_start: np.ndarray  # (K, 3)
    capsule_end: np.ndarray  # (K, 3)
    capsule_radius: np.ndarray  # (K,)
    box_T: np.ndarray  # (M, 4, 4)
    box_half_extents: np.ndarray  # (M, 3)

    @staticmethod
    def make(capsules=(), boxes=()) -> Primitives:
        """From ``capsules`` [(start, end, radius), ...] and ``boxes`` [(T_body_box, half_extents), ...]."""
        caps = [(np.asarray(s, np.float64), np.asarray(e, np.float64), float(r)) for s, e, r in capsules]
        bxs = [(np.asarray(T, np.float64), np.asarray(h, np.float64)) for T, h in boxes]
        return Primitives(
            np.array([c[0] for c in caps]).reshape(-1, 3),
            np.array([c[1] for c in caps]).reshape(-1, 3),
            np.array([c[2] for c in caps], np.float64).reshape(-1),
            np.array([b[0] for b in bxs]).reshape(-1, 4, 4),
            np.array([b[1] for b in bxs]).reshape(-1, 3),
        )

    @property
    def count(self) -> int:
        return len(self.capsule_radius) + len(self.box_half_extents)

    def mesh(self, sections: int | None = None) -> trimesh.Trimesh:
        """Tessellation of every part as one mesh (body frame)."""
        sections = CAPSULE_SECTIONS if sections is None else sections
        parts = [
            capsule_mesh(s, e, r, sections)
            for s, e, r in zip(self.capsule_start, self.capsule_end, self.capsule_radius)
        ]
        parts += [box_mesh(T, h) for T, h in zip(self.box_T, self.box_half_extents)]
        return cast(trimesh.Trimesh, trimesh.util.concatenate(parts))  # Trimesh parts give a Trimesh


class Body:
    """A rigid mesh (body frame, metres) with a per-pixel ``label`` and a lazily built Embree scene.

    ``primitives``: the exact capsules and boxes the mesh tessellates, if any (see the module docstring).
    """

    def __init__(self, mesh: trimesh.Trimesh, label: int, name: str = "", primitives: Primitives | None = None):
        validate_mesh(mesh, f"mesh of body {name!r}")
        if primitives is not None and (not isinstance(primitives, Primitives) or primitives.count == 0):
            raise ValueError(f"primitives of body {name!r} must be a non-empty Primitives, got {primitives!r}")
        self.primitives = primitives
        if label not in LABEL_NAMES:
            raise ValueError(f"label must be one of {sorted(LABEL_NAMES)}, got {label!r}")
        self.mesh = mesh
        self.label = int(label)
        self.name = name
        self.triangles = np.asarray(mesh.triangles, np.float64)  # (F, 3, 3), body frame
        edges1 = self.triangles[:, 1] - self.triangles[:, 0]
        edges2 = self.triangles[:, 2] - self.triangles[:, 0]
        normals = np.cross(edges1, edges2)
        norm = np.linalg.norm(normals, axis=1, keepdims=True)
        self.face_normals = normals / np.where(norm > 0, norm, 1.0)  # unit, body frame (sign arbitrary)
        vertices = np.asarray(mesh.vertices, np.float64)
        lo, hi = vertices.min(axis=0), vertices.max(axis=0)
        self.box = (lo, hi)  # axis-aligned bounds, body frame
        self.center = 0.5 * (lo + hi)  # bounding sphere about the box centre, body frame
        self.radius = float(np.max(np.linalg.norm(vertices - self.center, axis=1))) + 1e-6
        self._scene = None

    @property
    def embree(self):
        """The Embree scene of the mesh in the body frame (float32 geometry; hits are refined in float64)."""
        if self._scene is None:
            from embreex.mesh_construction import TriangleMesh
            from embreex.rtcore_scene import EmbreeScene

            scene = EmbreeScene()
            TriangleMesh(scene, self.triangles.astype(np.float32))
            self._scene = scene
        return self._scene

    def __repr__(self) -> str:
        return f"Body({self.name!r}, {LABEL_NAMES[self.label]}, {len(self.triangles)} triangles)"


def capsule_mesh(start, end, radius: float, sections: int = CAPSULE_SECTIONS) -> trimesh.Trimesh:
    """Triangle mesh of the capsule around segment ``start``–``end`` (m), in the frame of the points."""
    start, end = np.asarray(start, np.float64), np.asarray(end, np.float64)
    axis = end - start
    length = float(np.linalg.norm(axis))
    mesh = trimesh.creation.capsule(height=length, radius=float(radius), count=[sections, sections])
    T = np.eye(4)
    if length > 1e-12:
        T[:3, :3] = np.asarray(trimesh.geometry.align_vectors([0.0, 0.0, 1.0], axis / length))[:3, :3]
    T[:3, 3] = 0.5 * (start + end)
    mesh.apply_transform(T)
    return mesh


def box_mesh(T_frame_box, half_extents) -> trimesh.Trimesh:
    """Triangle mesh (12 faces, exact) of the box of ``half_extents`` (m) placed by ``T_frame_box``."""
    return trimesh.creation.box(
        extents=2.0 * np.asarray(half_extents, np.float64), transform=np.asarray(T_frame_box, np.float64)
    )


def occluder_primitives(occluder: Occluder) -> Primitives | None:
    """The capsules and boxes of an (unbatched) ``Occluder`` (float64, its frame); None if it has none."""
    caps, boxes = occluder.capsules, occluder.boxes
    prims = Primitives.make(
        zip(np.asarray(caps.start), np.asarray(caps.end), np.asarray(caps.radius)),
        zip(np.asarray(boxes.T_frame_box), np.asarray(boxes.half_extents)),
    )
    return prims if prims.count else None


def occluder_mesh(occluder: Occluder, sections: int = CAPSULE_SECTIONS) -> trimesh.Trimesh | None:
    """All capsules and boxes of an (unbatched) ``Occluder`` as one mesh in the occluder's frame; None if empty."""
    prims = occluder_primitives(occluder)
    return None if prims is None else prims.mesh(sections)


def primitive_body(primitives: Primitives, label: int, name: str = "") -> Body:
    """A ``Body`` rendered exactly from its capsules and boxes (the mesh is their tessellation)."""
    return Body(primitives.mesh(), label, name, primitives=primitives)


def occluder_body(occluder: Occluder | None, label: int, name: str) -> Body | None:
    """A ``Body`` (pose: the occluder's frame) of an occluder's capsules and boxes; None if it has none."""
    if occluder is None:
        return None
    prims = occluder_primitives(occluder)
    return None if prims is None else primitive_body(prims, label, name)
