"""Objects to scan: procedural meshes (box, pill bottle, bottle, mug) and validated mesh loading.

Object frame: metres, z up, origin at the centre of the object's base (z = 0 on the surface it stands
on), as the YCB scans in ``shared/data/ycb``. Meshes need not be watertight: the renderer only casts rays.
"""

from __future__ import annotations

from pathlib import Path
from typing import cast

import numpy as np
import trimesh

from nbvjax._checks import require

__all__ = [
    "MAX_HELD_RADIUS",
    "PROCEDURAL",
    "bottle",
    "bounding_radius",
    "box",
    "check_holdable",
    "load_mesh",
    "make_object",
    "mug",
    "pill_bottle",
    "validate_mesh",
]

MAX_HELD_RADIUS = 0.25
"""Largest bounding radius (m, about the bounding-box centre) of an object the BarrettHand can hold.

The hand spans about 0.3 m with its fingers spread; anything with a bounding radius above 0.25 m is
outside what it can grasp and present to the camera."""


def validate_mesh(mesh, name: str = "mesh") -> trimesh.Trimesh:
    """Return ``mesh`` if it is a non-empty ``trimesh.Trimesh`` with finite vertices and valid faces.

    Raises ValueError naming ``name`` otherwise (empty, non-finite vertices, face indices out of range,
    or every face degenerate).
    """
    require(isinstance(mesh, trimesh.Trimesh), f"{name} must be a trimesh.Trimesh, got {type(mesh).__name__}")
    vertices = np.asarray(mesh.vertices)
    faces = np.asarray(mesh.faces)
    require(len(vertices) > 0 and len(faces) > 0, f"{name} is empty ({len(vertices)} vertices, {len(faces)} faces)")
    require(np.all(np.isfinite(vertices)), f"{name} has non-finite vertices (NaN or inf)")
    require(faces.min() >= 0 and faces.max() < len(vertices), f"{name} has face indices outside its vertex array")
    require(np.any(mesh.area_faces > 0), f"{name} has only degenerate (zero-area) faces")
    return mesh


def load_mesh(path: str | Path, name: str = "path") -> trimesh.Trimesh:
    """Load any trimesh-readable mesh file (STL, OBJ, PLY, ...; scenes are concatenated) and validate it.

    Units are taken as metres. Raises ValueError naming ``name`` if the file is missing, unreadable,
    empty or holds non-finite vertices.
    """
    path = Path(path)
    require(path.is_file(), f"{name} {str(path)!r} is not a readable file")
    try:
        # process=False keeps the vertices as stored, so non-finite ones are reported, not silently dropped.
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as error:  # trimesh raises many types for malformed files
        raise ValueError(f"{name} {str(path)!r} could not be read as a mesh: {error}") from error
    if not isinstance(mesh, trimesh.Trimesh):
        raise ValueError(f"{name} {str(path)!r} holds no triangle mesh (got {type(mesh).__name__})")
    return validate_mesh(mesh, f"mesh {str(path)!r}")


# --- procedural objects -------------------------------------------------------------------------------
def _revolve(profile, sections: int) -> trimesh.Trimesh:
    """Solid of revolution about z of a (radius, z) profile that starts and ends on the axis."""
    mesh = trimesh.creation.revolve(np.asarray(profile, np.float64), sections=sections)
    mesh.fix_normals()
    return mesh


def box(extents=(0.07, 0.05, 0.15)) -> trimesh.Trimesh:
    """A box of ``extents`` (m, x y z) standing on its base."""
    extents = np.asarray(extents, np.float64)
    require(
        extents.shape == (3,) and np.all(np.isfinite(extents)) and np.all(extents > 0),
        f"extents must be three positive lengths, got {extents}",
    )
    return trimesh.creation.box(
        extents=extents, transform=trimesh.transformations.translation_matrix([0, 0, extents[2] / 2])
    )


def pill_bottle(radius: float = 0.025, height: float = 0.09, sections: int = 96) -> trimesh.Trimesh:
    """A pill bottle: a cylinder of ``radius`` with a slightly wider, ridged cap at the top."""
    require(radius > 0 and height > 4 * 0.004, f"need radius > 0 and height > 0.016 m, got {radius}, {height}")
    cap = 0.2 * height
    profile = [
        (0, 0),
        (radius, 0),
        (radius, height - cap),
        (radius * 1.08, height - cap),
        (radius * 1.08, height - 0.004),
        (radius * 1.04, height),
        (0, height),
    ]
    return _revolve(profile, sections)


def bottle(
    radius: float = 0.035, height: float = 0.22, neck_radius: float = 0.013, sections: int = 96
) -> trimesh.Trimesh:
    """A bottle: a body of ``radius``, a rounded shoulder and a neck of ``neck_radius`` (m)."""
    require(
        0 < neck_radius < radius and height > 0,
        f"need 0 < neck_radius < radius and height > 0, got {neck_radius}, {radius}, {height}",
    )
    body = 0.6 * height
    shoulder = np.linspace(0, np.pi / 2, 12)
    curve = [(neck_radius + (radius - neck_radius) * np.cos(a), body + 0.2 * height * np.sin(a)) for a in shoulder]
    profile = [(0, 0), (radius, 0), (radius, body)] + curve[1:] + [(neck_radius, height), (0, height)]
    return _revolve(profile, sections)


def mug(radius: float = 0.04, height: float = 0.095, wall: float = 0.005, sections: int = 96) -> trimesh.Trimesh:
    """A mug: an open cylindrical cup (``wall`` thick, base as thick) with a half-torus handle on +x.

    The handle is a separate shell overlapping the wall (not a boolean union): fine for rendering.
    """
    require(
        0 < wall < radius and height > 2 * wall,
        f"need 0 < wall < radius and height > 2 wall, got {wall}, {radius}, {height}",
    )
    profile = [(0, 0), (radius, 0), (radius, height), (radius - wall, height), (radius - wall, wall), (0, wall)]
    cup = _revolve(profile, sections)
    handle_major, handle_minor = 0.3 * height, 0.15 * radius
    torus = trimesh.creation.torus(handle_major, handle_minor, major_sections=64, minor_sections=24)
    # Torus lies in the xy plane: stand it up in xz and keep the half outside the cup.
    torus.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    keep = torus.triangles_center[:, 0] >= -1e-9
    torus.update_faces(keep)
    torus.remove_unreferenced_vertices()
    torus.apply_translation([radius - 0.5 * wall, 0, 0.5 * height])
    return cast(trimesh.Trimesh, trimesh.util.concatenate([cup, torus]))  # two Trimeshes give a Trimesh


PROCEDURAL = {"box": box, "pill_bottle": pill_bottle, "bottle": bottle, "mug": mug}
"""Built-in objects by name (no data needed)."""


def make_object(spec) -> trimesh.Trimesh:
    """A validated object mesh from a procedural name (``PROCEDURAL``), a mesh file path, or a Trimesh."""
    if isinstance(spec, trimesh.Trimesh):
        return validate_mesh(spec, "object mesh")
    if isinstance(spec, str) and spec in PROCEDURAL:
        return PROCEDURAL[spec]()
    if isinstance(spec, (str, Path)):
        return load_mesh(spec, "object path")
    raise ValueError(f"object must be one of {sorted(PROCEDURAL)}, a mesh file path or a trimesh.Trimesh, got {spec!r}")


def bounding_radius(mesh: trimesh.Trimesh) -> float:
    """Radius (m) of the smallest sphere about the bounding-box centre that holds every vertex."""
    vertices = np.asarray(mesh.vertices)
    centre = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
    return float(np.max(np.linalg.norm(vertices - centre, axis=1)))


def check_holdable(mesh: trimesh.Trimesh, max_radius: float = MAX_HELD_RADIUS, name: str = "object") -> None:
    """Raise ValueError if ``mesh`` is too large for the hand to hold (bounding radius > ``max_radius``)."""
    radius = bounding_radius(mesh)
    require(
        radius <= max_radius,
        f"{name} is too large to be held: bounding radius {radius:.3f} m exceeds the hand's limit of {max_radius} m",
    )
