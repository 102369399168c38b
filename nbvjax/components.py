"""The object alone: a confidence mesh split into connected components, and what is not the object.

A scan's model can hold more than the object: blobs of *observed* surface far from it (robot links or the
room fused where no occluder covered them; issue 22 found 900 of a hammer's 5,862 vertices 21-32 cm away)
and islands of hole-filled surface alone (boundaries of unknown pockets that touch no observed surface).
:func:`split_components` finds them; :func:`object_only` is the object's part as a mesh of its own.

The rule. Components are those of the mesh's face graph (vertices joined by a face edge; scipy's
``connected_components``). A component's *observed area* is the area of its faces weighted by the fraction
of their three vertices that are observed (not hole-filled, ``ConfidenceMesh.hole_filled``). The object part
starts as the component with the most observed area and takes in, until nothing changes, every component
with observed area whose gap to it is at most ``min_gap``: the object is that union. Every other component
with observed area is *stray*; components without any (every vertex hole-filled) are *hole-filled islands*,
never part of the object, listed apart. A mesh with no observed area at all has an empty object part.

The gap of two parts is the least distance from a vertex of either to the other's triangles (exact where
the closest pair is a vertex and a face; an edge-edge closest pair, as of two crossed edges, can read up to
an edge longer). Everything is in the mesh's frame (the object frame) and metres; areas in m^2.

The same rule on a volume (:func:`object_volume`), for what plans on the model's field (the re-grasps): the
*solid* voxels (the combined field <= 0: observed inside the surface, or unknown) grouped by 26-connectivity
after a dilation by ``gap_voxels`` (so that solids up to about twice that apart join); the object is the group
with the most observed solid voxels, and every other group with an observed voxel is stray and is emptied
(weight 0, marked empty, as the hand's volume is), with the observed band in front of it (the voxels with
0 < D < mu whose nearest solid voxel is the stray's). Unknown pockets alone are kept: nothing says they are empty.
Voxels below a given table plane join no group (the table is not the object, and the never-seen space under
it would otherwise join everything that stands on it).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from nbvjax._checks import require
from nbvjax.surface import ConfidenceMesh
from nbvjax.volume import Volume

__all__ = [
    "DEFAULT_GAP_VOXELS",
    "ModelComponents",
    "ObjectVolume",
    "StrayComponent",
    "object_only",
    "object_volume",
    "split_components",
]

DEFAULT_GAP_VOXELS = 3.0
"""The default ``min_gap`` in voxels. Two surfaces the grid resolves as separate lie at least about a voxel
apart, so pieces of the object's own surface that the grid breaks off (a thin handle or rim, a noisy fleck
beside a wall) sit within one or two voxels of the rest; three keeps them with margin, while the strays seen
in practice (a hammer's, 21-32 cm away at 4-5 mm voxels) are some fifty voxels off."""


@dataclass(frozen=True)
class StrayComponent:
    """One connected component that is not part of the object.

    ``vertices``: how many vertices it holds; ``observed_area`` and ``area`` (m^2): its observed (module
    docstring) and whole area; ``centroid`` (m, object frame): the mean of its vertices; ``gap`` (m): its
    distance to the object part (inf when the object part is empty); ``vertex_indices``: its vertices'
    indices in the mesh that was split (ascending).
    """

    vertices: int
    observed_area: float
    area: float
    centroid: tuple[float, float, float]
    gap: float
    vertex_indices: np.ndarray = field(compare=False, repr=False)


@dataclass(frozen=True)
class ModelComponents:
    """A mesh split by :func:`split_components`.

    ``object_mesh``: the object part as a mesh of its own (vertex order kept, faces re-indexed, same
    ``hole_sigma``); ``object_indices``: its vertices' indices in the split mesh (ascending); ``stray``: the
    components with observed area farther than ``min_gap`` (m) from it, ``hole_filled``: the islands with no
    observed area, each by observed area then size, largest first; ``components``: how many the mesh has.
    """

    object_mesh: ConfidenceMesh
    object_indices: np.ndarray = field(compare=False, repr=False)
    stray: tuple[StrayComponent, ...] = ()
    hole_filled: tuple[StrayComponent, ...] = ()
    components: int = 0
    min_gap: float = 0.0

    @property
    def stray_vertices(self) -> int:
        """How many vertices the stray components hold, together."""
        return sum(c.vertices for c in self.stray)

    def summary(self) -> dict[str, int]:
        """The figures ``summary.json`` reports: ``stray_components`` and ``stray_vertices`` (the stray
        components' count and vertices) and ``hole_filled_islands`` (how many islands were left out)."""
        return dict(
            stray_components=len(self.stray),
            stray_vertices=self.stray_vertices,
            hole_filled_islands=len(self.hole_filled),
        )


def split_components(mesh: ConfidenceMesh, voxel_size: float, *, min_gap: float | None = None) -> ModelComponents:
    """Split ``mesh`` into the object part, stray components and hole-filled islands (module docstring).

    ``voxel_size`` (m): the voxel of the volume the mesh came from; ``min_gap`` (m): the largest gap at which a
    component still joins the object (default ``DEFAULT_GAP_VOXELS * voxel_size``). The mesh is not changed.
    Raises ValueError naming the argument for a mesh that is not a ``ConfidenceMesh`` (or has faces that index
    no vertex), or a voxel size or gap that is not finite and positive (zero allowed for the gap).
    """
    require(isinstance(mesh, ConfidenceMesh), f"mesh must be a ConfidenceMesh, got {type(mesh).__name__}")
    require(_positive(voxel_size), f"voxel_size must be a finite positive number of metres, got {voxel_size!r}")
    gap_limit = DEFAULT_GAP_VOXELS * float(voxel_size) if min_gap is None else min_gap
    require(_positive(gap_limit, allow_zero=True), f"min_gap must be a finite number of metres >= 0, got {min_gap!r}")
    gap_limit = float(gap_limit)
    vertices = np.asarray(mesh.vertices, np.float64).reshape(-1, 3)
    faces = np.asarray(mesh.faces).reshape(-1, 3)
    n = len(vertices)
    require(
        len(faces) == 0 or (np.issubdtype(faces.dtype, np.integer) and faces.min() >= 0 and faces.max() < n),
        f"mesh.faces must be integer indices into its {n} vertices",
    )
    if n == 0:
        return ModelComponents(mesh, np.zeros(0, np.int64), min_gap=gap_limit)
    labels, count = _labels(faces, n)
    face_area = _face_areas(vertices, faces)
    observed = ~np.asarray(mesh.hole_filled, bool)
    face_label = labels[faces[:, 0]] if len(faces) else np.zeros(0, np.int64)
    area = np.bincount(face_label, face_area, minlength=count)
    observed_area = np.bincount(face_label, face_area * observed[faces].mean(axis=1), minlength=count)
    members = np.split(np.argsort(labels, kind="stable"), np.cumsum(np.bincount(labels, minlength=count))[:-1])
    seen = observed_area > 0.0

    in_object = np.zeros(count, bool)
    gaps = np.full(count, np.inf)
    if seen.any():
        joined = np.array([int(np.argmax(observed_area))])
        parts = [_Part(vertices, faces, m) for m in members]
        edges = np.array([part.longest_edge for part in parts])
        while len(joined):  # single-link growth: a component near any part of the object joins it
            in_object[joined] = True
            newest = _Part(vertices, faces, np.flatnonzero(np.isin(labels, joined)))
            # A surface gap is at least the closest vertex pair's distance less both parts' longest edges, so
            # only components whose vertices come that close can join; the gap to a union is the least gap to
            # its members.
            rest = np.flatnonzero(~in_object[labels])
            nearest = np.full(count, np.inf)
            np.minimum.at(nearest, labels[rest], newest.tree.query(vertices[rest])[0])
            for k in np.flatnonzero(~in_object & (nearest <= gap_limit + newest.longest_edge + edges)):
                gaps[k] = min(gaps[k], _gap(newest, parts[k]))
            joined = np.flatnonzero(seen & ~in_object & (gaps <= gap_limit))
        unmeasured = np.flatnonzero(~in_object & ~np.isfinite(gaps))
        if len(unmeasured):  # components too far to join: their gap to the whole object, measured once
            whole = _Part(vertices, faces, np.flatnonzero(in_object[labels]))
            for k in unmeasured:
                gaps[k] = _gap(whole, parts[k])

    def component(k: int) -> StrayComponent:
        centroid = vertices[members[k]].mean(axis=0)
        return StrayComponent(
            vertices=len(members[k]),
            observed_area=float(observed_area[k]),
            area=float(area[k]),
            centroid=(float(centroid[0]), float(centroid[1]), float(centroid[2])),
            gap=float(gaps[k]),
            vertex_indices=members[k],
        )

    def ordered(ks: np.ndarray) -> tuple[StrayComponent, ...]:
        order = sorted(ks.tolist(), key=lambda k: (-observed_area[k], -len(members[k]), k))
        return tuple(component(k) for k in order)

    keep = np.flatnonzero(in_object[labels])
    return ModelComponents(
        object_mesh=_submesh(mesh, keep),
        object_indices=keep,
        stray=ordered(np.flatnonzero(seen & ~in_object)),
        hole_filled=ordered(np.flatnonzero(~seen)),
        components=int(count),
        min_gap=gap_limit,
    )


def object_only(mesh: ConfidenceMesh, voxel_size: float, *, min_gap: float | None = None) -> ConfidenceMesh:
    """The object part of ``mesh`` alone (``split_components(...).object_mesh``; same arguments and errors)."""
    return split_components(mesh, voxel_size, min_gap=min_gap).object_mesh


# --- helpers ---------------------------------------------------------------------------------------------
def _positive(x, allow_zero: bool = False) -> bool:
    try:
        value = float(x)
    except (TypeError, ValueError):
        return False
    return bool(np.isfinite(value) and (value >= 0.0 if allow_zero else value > 0.0)) and not isinstance(x, bool)


def _labels(faces: np.ndarray, n: int) -> tuple[np.ndarray, int]:
    """Component label of each of ``n`` vertices over the face graph (a vertex in no face is its own)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    rows = faces.reshape(-1)
    cols = np.roll(faces, 1, axis=1).reshape(-1)
    graph = coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(n, n))
    count, labels = connected_components(graph, directed=False)
    return labels.astype(np.int64), int(count)


def _face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    if len(faces) == 0:
        return np.zeros(0)
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


class _Part:
    """Whole components of a mesh: the vertices ``indices`` (m), their faces re-indexed, the longest face
    edge (m), and (built on first use) a KD-tree of the vertices and the faces at each vertex."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, indices: np.ndarray) -> None:
        remap = np.full(len(vertices), -1, np.int64)
        remap[indices] = np.arange(len(indices))
        self.vertices = vertices[indices]
        self.faces = remap[faces[remap[faces[:, 0]] >= 0]] if len(faces) else np.zeros((0, 3), np.int64)
        v = self.vertices
        edges = np.linalg.norm(v[self.faces] - v[np.roll(self.faces, 1, axis=1)], axis=2)
        self.longest_edge = float(edges.max()) if edges.size else 0.0

    @functools.cached_property
    def tree(self):
        from scipy.spatial import KDTree

        return KDTree(self.vertices)

    @functools.cached_property
    def incidence(self) -> tuple[np.ndarray, np.ndarray]:
        """The faces at each vertex (CSR): faces ``order[start[i]:start[i + 1]]`` hold vertex ``i``."""
        order = np.argsort(self.faces.reshape(-1), kind="stable")
        start = np.searchsorted(self.faces.reshape(-1)[order], np.arange(len(self.vertices) + 1))
        return start, order // 3

    def distance(self, points: np.ndarray, within: float) -> float:
        """Least distance (m) from ``points`` to this part's triangles, where it is below ``within`` (inf
        otherwise). A triangle closer than that has a vertex within ``within + longest_edge``: only those are
        measured (trimesh's point-triangle closest point)."""
        import trimesh.triangles

        if len(points) == 0 or len(self.faces) == 0:
            return float("inf")
        balls = self.tree.query_ball_point(points, within + self.longest_edge + 1e-12)
        sizes = np.fromiter((len(b) for b in balls), np.int64, len(balls))
        if sizes.sum() == 0:
            return float("inf")
        point = np.repeat(np.arange(len(points)), sizes)
        vertex = np.concatenate([np.asarray(b, np.int64) for b in balls if len(b)])
        start, faces = self.incidence
        counts = start[vertex + 1] - start[vertex]
        offsets = np.repeat(start[vertex] - (np.cumsum(counts) - counts), counts) + np.arange(counts.sum())
        pairs = np.unique(np.repeat(point, counts) * len(self.faces) + faces[offsets])
        p = points[pairs // len(self.faces)]
        closest = trimesh.triangles.closest_point(self.vertices[self.faces[pairs % len(self.faces)]], p)
        return float(np.linalg.norm(closest - p, axis=1).min())


def _gap(a: _Part, b: _Part) -> float:
    """Least distance (m) from a vertex of either part to the other's surface (its vertices where it has no
    faces). Only vertices that can beat the closest vertex pair are measured against triangles (a point of
    a triangle lies within its longest edge of each of its vertices), found from the smaller part's side."""
    if len(a.vertices) == 0 or len(b.vertices) == 0:
        return float("inf")
    small, large = (a, b) if len(a.vertices) <= len(b.vertices) else (b, a)
    d = large.tree.query(small.vertices)[0]
    best = float(d.min())
    if len(large.faces):
        best = min(best, large.distance(small.vertices[d <= best + large.longest_edge], best))
    if len(small.faces):
        reach = best + small.longest_edge
        balls = large.tree.query_ball_point(small.vertices[d <= reach], reach + 1e-12)
        near = np.unique(np.concatenate([np.asarray(x, np.int64) for x in balls] + [np.zeros(0, np.int64)]))
        best = min(best, small.distance(large.vertices[near], best))
    return best


def _submesh(mesh: ConfidenceMesh, keep: np.ndarray) -> ConfidenceMesh:
    """``mesh`` restricted to the vertices ``keep`` (ascending; whole components), faces re-indexed."""
    remap = np.full(len(mesh.vertices), -1, np.int64)
    remap[keep] = np.arange(len(keep))
    faces = np.asarray(mesh.faces)
    inside = remap[faces[:, 0]] >= 0 if len(faces) else np.zeros(0, bool)
    return ConfidenceMesh(
        vertices=np.asarray(mesh.vertices)[keep],
        faces=remap[faces[inside]].astype(np.asarray(mesh.faces).dtype),
        normals=np.asarray(mesh.normals)[keep],
        variance=np.asarray(mesh.variance)[keep],
        hole_sigma=mesh.hole_sigma,
    )


class ObjectVolume(NamedTuple):
    """:func:`object_volume`'s result: the ``volume`` with the stray solids emptied, how many voxels that
    emptied (``stray_voxels``) in how many groups (``stray_groups``)."""

    volume: Volume
    stray_voxels: int
    stray_groups: int


def object_volume(
    volume: Volume, T_world_obj=None, table_z: float | None = None, *, gap_voxels: int = 1
) -> ObjectVolume:
    """``volume`` with every solid group but the object's emptied (the rule: module docstring). With
    ``T_world_obj`` (4, 4, the volume's frame in the world) and ``table_z`` (world z of the table top, m),
    voxels whose centres lie below the table join no group. ``gap_voxels`` (>= 0): the dilation before the
    grouping. A volume with no observed solid voxel comes back as it is."""
    from scipy import ndimage

    require(isinstance(gap_voxels, int) and gap_voxels >= 0, f"gap_voxels must be an integer >= 0, got {gap_voxels!r}")
    require((T_world_obj is None) == (table_z is None), "T_world_obj and table_z must be given together (or neither)")
    observed, sdf = np.asarray(volume.observed), np.asarray(volume.sdf)
    solid = np.asarray(volume.combined_field()) <= 0
    if table_z is not None:
        T = np.asarray(T_world_obj, np.float64)
        finite = T.shape == (4, 4) and bool(np.all(np.isfinite(T)))
        require(finite, f"T_world_obj must be a finite (4, 4) pose, got shape {T.shape}")
        z = np.asarray(volume.centers(), np.float64) @ T[2, :3] + T[2, 3]
        solid &= z >= float(table_z)
    observed_solid = solid & observed
    if not observed_solid.any():
        return ObjectVolume(volume, 0, 0)
    grown = ndimage.binary_dilation(solid, iterations=gap_voxels) if gap_voxels else solid
    labelled: tuple[np.ndarray, int] = ndimage.label(grown, structure=np.ones((3, 3, 3), bool))  # pyright: ignore[reportAssignmentType]
    labels = labelled[0]
    counts = np.bincount(labels[observed_solid])
    counts[0] = 0
    seen_groups = np.flatnonzero(counts)
    stray_groups = seen_groups[seen_groups != int(np.argmax(counts))]
    stray = solid & np.isin(labels, stray_groups)
    if not stray.any():
        return ObjectVolume(volume, 0, 0)
    # the observed band in front of each surface (0 < D < mu) goes with the solid it fronts
    band = observed & ~solid & (np.abs(sdf) < volume.truncation)
    if band.any():
        nearest = np.asarray(ndimage.distance_transform_edt(~solid, return_distances=False, return_indices=True))
        stray |= band & np.isin(labels[tuple(nearest)], stray_groups)
    sdf = np.where(stray, np.float32(volume.truncation), sdf)
    weight = np.where(stray, np.float32(0.0), np.asarray(volume.weight))
    empty = np.asarray(volume.empty) | stray
    cleaned = eqx.tree_at(
        lambda v: (v.sdf, v.weight, v.empty),
        volume,
        (jnp.asarray(sdf, volume.sdf.dtype), jnp.asarray(weight, volume.weight.dtype), jnp.asarray(empty)),
    )
    return ObjectVolume(cleaned, int(stray.sum()), len(stray_groups))
