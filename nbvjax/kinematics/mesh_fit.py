"""Collision meshes -> the primitives a ``Robot`` holds: the tighter of a capsule and a box that contain the mesh.

Most published URDFs give their links' collision geometry as meshes (STL, OBJ, DAE ...). The occluders,
the IK's collision checks and the simulator work on capsules and boxes, so each mesh is replaced by the one of
two bounding primitives with the smaller volume, both containing every vertex of the mesh's convex hull:

* the capsule about the hull's principal axis (PCA of its vertices): radius the largest distance of a vertex
  from the axis, the segment shortened at each end as far as the end caps still hold every vertex;
* trimesh's minimum-volume oriented bounding box (``trimesh.bounds.oriented_bounds``).

Frames: the mesh's vertices are in the link frame after the collision element's origin and the mesh's
``scale``; the primitives come back in the link frame, metres.

Mesh files are found as URDFs name them: a path relative to the URDF's folder, an absolute path, ``file://``
or ``package://NAME/...`` (NAME searched for as a folder among the URDF folder's ancestors, else the rest
of the path taken relative to the URDF's folder). A mesh that cannot be found or read is a ValueError naming
the link and the file: nothing is silently dropped.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["fit_box", "fit_capsule", "fit_primitive", "load_collision_mesh", "resolve_mesh_path"]


def resolve_mesh_path(filename: str, base: Path | None, link: str) -> Path:
    """The file a URDF's ``<mesh filename=...>`` names (see the module docstring); ValueError if absent."""
    name = str(filename)
    candidates: list[Path] = []
    if name.startswith("file://"):
        candidates.append(Path(name[len("file://") :]))
    elif name.startswith("package://"):
        package, _, rest = name[len("package://") :].partition("/")
        if base is not None:
            for folder in [base, *base.parents]:
                if folder.name == package:
                    candidates.append(folder / rest)
                candidates.append(folder / package / rest)
            candidates.append(base / rest)
    else:
        path = Path(name)
        candidates.append(path if path.is_absolute() or base is None else base / path)
    for path in candidates:
        if path.is_file():
            return path
    raise ValueError(f"link {link!r}: collision mesh {name!r} not found (looked for {[str(c) for c in candidates]})")


def load_collision_mesh(filename: str, scale, T_link_mesh: np.ndarray, base: Path | None, link: str) -> np.ndarray:
    """The convex-hull vertices (n, 3; link frame, m) of the collision mesh ``filename`` scaled by ``scale``
    (a number or 3 numbers; None: 1) and placed by the collision origin ``T_link_mesh`` (4, 4)."""
    import trimesh

    path = resolve_mesh_path(filename, base, link)
    try:
        mesh = trimesh.load(str(path), force="mesh")
    except Exception as error:  # trimesh raises many types for unreadable files
        raise ValueError(f"link {link!r}: cannot read collision mesh {str(path)!r}: {error}") from error
    vertices = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), np.float64)
    if len(vertices) < 4 or not np.all(np.isfinite(vertices)):
        raise ValueError(f"link {link!r}: collision mesh {str(path)!r} has no finite 3D extent")
    factor = np.ones(3) if scale is None else np.broadcast_to(np.asarray(scale, np.float64), (3,))
    vertices = vertices * factor
    try:
        vertices = np.asarray(trimesh.convex.convex_hull(vertices).vertices, np.float64)
    except Exception:  # flat or degenerate meshes: keep every vertex
        pass
    return vertices @ T_link_mesh[:3, :3].T + T_link_mesh[:3, 3]


def fit_capsule(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """A capsule ``(start, end, radius)`` about the principal axis of ``points`` (n, 3) holding all of them."""
    points = np.asarray(points, np.float64)
    centre = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centre, full_matrices=False)
    axis = vt[0]
    t = (points - centre) @ axis
    rho = np.linalg.norm((points - centre) - np.outer(t, axis), axis=1)
    radius = float(rho.max())
    reach = np.sqrt(np.maximum(radius**2 - rho**2, 0.0))  # how far from a cap's centre, along the axis
    # a cap centred at c holds point i when |t_i - c| <= reach_i: the segment spans [lower, upper]
    lower, upper = float(np.min(t + reach)), float(np.max(t - reach))
    if lower > upper:  # the points are shorter than a sphere of that radius: one sphere about their middle
        lower = upper = 0.5 * float(t.min() + t.max())
        radius = float(np.max(np.hypot(t - lower, rho)))
    return centre + lower * axis, centre + upper * axis, radius


def fit_box(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The minimum-volume oriented box ``(T_link_box (4, 4), half_extents (3,))`` holding ``points`` (n, 3)."""
    import trimesh

    T_box_link, extents = trimesh.bounds.oriented_bounds(np.asarray(points, np.float64))
    return np.linalg.inv(T_box_link), 0.5 * np.asarray(extents, np.float64)


def fit_primitive(points: np.ndarray) -> tuple[str, tuple]:
    """``("capsule", (start, end, radius))`` or ``("box", (T, half_extents))``: whichever holds ``points``
    in the smaller volume."""
    start, end, radius = fit_capsule(points)
    length = float(np.linalg.norm(end - start))
    capsule_volume = np.pi * radius**2 * length + 4.0 / 3.0 * np.pi * radius**3
    T, half = fit_box(points)
    if float(np.prod(2 * half)) < capsule_volume:
        return "box", (T, half)
    return "capsule", (start, end, radius)
