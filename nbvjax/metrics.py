"""Reconstruction quality: coverage, Chamfer distance, F-score and mean per-vertex entropy.

Both meshes are in the object frame, in metres: the ground truth is a ``trimesh.Trimesh`` (it may be
open, i.e. non-watertight) and the model a ``nbvjax.surface.ConfidenceMesh`` or a plain
``trimesh.Trimesh`` (treated as fully observed). Every distance is metres, except ``chamfer_mm`` in
``evaluate``; entropies are nats.

Each surface is compared through area-uniform point samples (``sample_surface``) and exact
point-to-triangle distances to the *other* surface (not to its vertices or samples), so the only
approximation is the Monte-Carlo estimate of the area integrals:

* ``coverage``: fraction of the truth's area within ``radius_voxels * voxel_size`` of the observed
  model surface: faces none of whose vertices is hole-filled (the paper's red, never-seen surface
  does not count).
* ``chamfer``: 0.5 (mean truth->model distance + mean model->truth distance), whole model surface.
* ``fscore``: the Tanks and Temples F-score (Knapitsch et al. 2017): precision is the fraction of
  model samples within the threshold of the truth, recall the fraction of truth samples within it of
  the model, F = 2PR / (P + R) (0 when both are 0).
* ``mean_entropy``: mean of the model's per-vertex Gaussian entropy 0.5 ln(2 pi e sigma^2).

Truth samples use ``seed`` and model samples ``seed + 1``, so ``evaluate`` and the single metrics
agree for equal arguments.

The truth surface is the part of the truth mesh a camera could see from outside (``outside_only=True``,
the default): a truth sample counts only if a ray from it reaches infinity without meeting the mesh, along
its face normal (either sign) or along one of ``OUTSIDE_DIRECTIONS`` Fibonacci-sphere directions
(``visible_from_outside``). Faces buried inside the solid, such as the coincident faces of touching parts
or a whole part enclosed by another (common in CAD and ShapeNet-style meshes), can never be observed and
would otherwise cap coverage and recall below 1. ``evaluate`` reports the kept fraction as
``truth_visible``; a watertight scan-like mesh keeps (nearly) every sample.
"""

from __future__ import annotations

import itertools
import numbers
import sys
import warnings
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import trimesh
from scipy.spatial import KDTree

from nbvjax._checks import require
from nbvjax.surface import EMPTY_MESH_MESSAGE, ConfidenceMesh

FSCORE_THRESHOLDS_M = {"2mm": 0.002, "5mm": 0.005}
OUTSIDE_DIRECTIONS = 64  # ray directions of the outside-visibility test, besides the face normal's two
_OUTSIDE_OFFSET = 1e-5  # m: rays start this far from the sample along their direction (float32 ray casts)
_PAIR_CHUNK = 262_144  # point-triangle pairs evaluated at once (bounds memory)
_POINT_CHUNK = 8_192  # query points per KD-tree ball query
_UPPER_BOUND_K = 2  # nearest centroids per size class tried for the first distance bound

__all__ = [
    "EmptyMeshWarning",
    "chamfer",
    "coverage",
    "covered_samples",
    "evaluate",
    "fscore",
    "mean_entropy",
    "point_mesh_distance",
    "sample_surface",
    "visible_from_outside",
]


class EmptyMeshWarning(UserWarning):
    """A metric was asked about a model mesh with no vertices (see ``surface.EMPTY_MESH_MESSAGE``): the
    answer is still given (nothing is covered), and this says why."""


def _warn_empty_model() -> None:
    """Warn (``EmptyMeshWarning``) at the first caller outside this module."""
    frame, level = sys._getframe(0), 1
    while frame is not None and frame.f_code.co_filename == __file__:
        frame, level = frame.f_back, level + 1
    message = f"model: {EMPTY_MESH_MESSAGE}; it covers nothing (coverage 0, F-scores 0, Chamfer inf)"
    warnings.warn(message, EmptyMeshWarning, stacklevel=level)


# ----------------------------------------------------------------------------- input checks


def _mesh_arrays(mesh, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) float64 vertices and (F, 3) int64 faces of a Trimesh or ConfidenceMesh, checked."""
    require(
        isinstance(mesh, (trimesh.Trimesh, ConfidenceMesh)),
        f"{name} must be a trimesh.Trimesh or ConfidenceMesh, got {type(mesh).__name__}",
    )
    vertices = np.asarray(mesh.vertices, np.float64).reshape(-1, 3)
    faces = np.asarray(mesh.faces).reshape(-1, 3)
    require(np.issubdtype(faces.dtype, np.integer) or len(faces) == 0, f"{name}.faces must be integer indices")
    faces = faces.astype(np.int64)
    require(np.all(np.isfinite(vertices)), f"{name} has non-finite vertices")
    require(
        len(faces) == 0 or (faces.min() >= 0 and faces.max() < len(vertices)),
        f"{name}.faces index outside its {len(vertices)} vertices",
    )
    if isinstance(mesh, ConfidenceMesh):
        variance = np.asarray(mesh.variance).reshape(-1)
        require(
            len(variance) == len(vertices), f"{name}.variance has {len(variance)} entries for {len(vertices)} vertices"
        )
        require(np.all(np.isfinite(variance)) and np.all(variance >= 0), f"{name}.variance must be finite and >= 0")
    return vertices, faces


def _truth_arrays(truth) -> tuple[np.ndarray, np.ndarray]:
    vertices, faces = _mesh_arrays(truth, "truth")
    require(len(faces) > 0 and _face_areas(vertices, faces).sum() > 0, "truth must have faces with positive area")
    return vertices, faces


def _observed_faces(model, faces: np.ndarray) -> np.ndarray:
    """Faces none of whose vertices is hole-filled (all faces of a plain Trimesh)."""
    if isinstance(model, ConfidenceMesh) and len(faces):
        return faces[~model.hole_filled[faces].any(axis=1)]
    return faces


def _positive(value, name: str) -> float:
    require(
        isinstance(value, numbers.Real) and not isinstance(value, bool), f"{name} must be a real number, got {value!r}"
    )
    value = float(value)
    require(np.isfinite(value) and value > 0, f"{name} must be positive and finite, got {value}")
    return value


def _count(value, name: str) -> int:
    require(
        isinstance(value, numbers.Integral) and not isinstance(value, bool) and int(value) > 0,
        f"{name} must be a positive integer, got {value!r}",
    )
    return int(value)


def _seed(value) -> int:
    require(
        isinstance(value, numbers.Integral) and not isinstance(value, bool) and int(value) >= 0,
        f"seed must be a non-negative integer, got {value!r}",
    )
    return int(value)


# ----------------------------------------------------------------------------- sampling


def _face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    tri = vertices[faces]
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


def _sample_faces(vertices: np.ndarray, faces: np.ndarray, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """n area-uniform points and the face each lies on: a face with probability proportional to its area,
    then uniform in it."""
    areas = _face_areas(vertices, faces)
    total = areas.sum()
    require(total > 0, "cannot sample a surface with zero area")
    rng = np.random.default_rng(seed)
    face = rng.choice(len(faces), size=n, p=areas / total)
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)  # (1 - s, s (1 - r2), s r2) is uniform over the triangle
    tri = vertices[faces[face]]
    points = (1.0 - s)[:, None] * tri[:, 0] + (s * (1.0 - r2))[:, None] * tri[:, 1] + (s * r2)[:, None] * tri[:, 2]
    return points, face


def _sample(vertices: np.ndarray, faces: np.ndarray, n: int, seed: int) -> np.ndarray:
    return _sample_faces(vertices, faces, n, seed)[0]


def sample_surface(mesh, n: int, seed: int = 0) -> np.ndarray:
    """(n, 3) float64 points uniform over the area of ``mesh`` (a Trimesh or ConfidenceMesh), in its frame.

    Deterministic for a given ``seed``. Raises ValueError for a mesh without area.
    """
    vertices, faces = _mesh_arrays(mesh, "mesh")
    n = _count(n, "n")
    require(len(faces) > 0 and _face_areas(vertices, faces).sum() > 0, "mesh has no area to sample")
    return _sample(vertices, faces, n, _seed(seed))


# ----------------------------------------------------------------------------- outside visibility


def _fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) unit vectors spread evenly over the sphere (the same spiral as ``views.fibonacci_directions``)."""
    from nbvjax.views import fibonacci_directions

    return np.asarray(fibonacci_directions(n), np.float64)


def _outside_visible(
    scene: trimesh.Trimesh, points: np.ndarray, normals: np.ndarray | None, n_directions: int
) -> np.ndarray:
    """Per point: a ray along +-normal (if given) or one of ``n_directions`` sphere directions leaves
    ``scene``. Each direction is tried only for the points no earlier one has shown visible."""
    visible = np.zeros(len(points), bool)
    if len(points) == 0 or len(scene.faces) == 0:
        return ~visible
    directions = [] if normals is None else [normals, -normals]
    directions += [np.broadcast_to(d, points.shape) for d in _fibonacci_sphere(n_directions)]
    for direction in directions:
        todo = np.flatnonzero(~visible)
        if len(todo) == 0:
            break
        d = np.ascontiguousarray(direction[todo])
        blocked = scene.ray.intersects_any(points[todo] + _OUTSIDE_OFFSET * d, d)
        visible[todo[~blocked]] = True
    return visible


def visible_from_outside(mesh, points, normals=None, *, n_directions: int = OUTSIDE_DIRECTIONS) -> np.ndarray:
    """(N,) bool: which of the (N, 3) ``points`` on ``mesh`` (its frame, m) a camera could see from outside.

    A point is visible when a ray from it (started 10 um along the ray) meets no face of ``mesh``, along
    ``normals`` (N, 3), if given, with either sign, or along one of ``n_directions`` directions spread
    over the sphere. Points buried inside the solid (faces between touching parts, enclosed parts) are
    not; a point at the bottom of a crevice narrower than the directions' spacing (~25 degrees for 64)
    counts only if its own normal sees out.
    """
    vertices, faces = _mesh_arrays(mesh, "mesh")
    points = np.asarray(points, np.float64)
    require(points.ndim == 2 and points.shape[1] == 3, f"points must have shape (N, 3), got {points.shape}")
    require(np.all(np.isfinite(points)), "points must be finite")
    if normals is not None:
        normals = np.asarray(normals, np.float64)
        require(
            normals.shape == points.shape, f"normals must have the shape of points {points.shape}, got {normals.shape}"
        )
        require(np.all(np.isfinite(normals)), "normals must be finite")
    return _outside_visible(
        trimesh.Trimesh(vertices, faces, process=False), points, normals, _count(n_directions, "n_directions")
    )


# ----------------------------------------------------------------------------- exact distances


def _dot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", x, y)


def _safe_div(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    return np.divide(num, den, out=np.zeros_like(num), where=den != 0)


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from each p to the segment [a, b] (a == b allowed)."""
    ab = b - a
    t = np.clip(_safe_div(_dot(p - a, ab), _dot(ab, ab)), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def _point_triangle_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Exact Euclidean distance from p[i] to the triangle (a[i], b[i], c[i]); all (N, 3) float64.

    Classifies p into the Voronoi regions of the triangle's vertices, edges and face (the test order
    of Ericson, Real-Time Collision Detection, Sec. 5.1.5) and measures to the closest point there.
    Degenerate (zero-area or needle) triangles fall back to the nearest of their three edges.
    """
    ab, ac, ap, bp, cp = b - a, c - a, p - a, p - b, p - c
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    d3, d4 = _dot(ab, bp), _dot(ac, bp)
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
    vc, vb, va = d1 * d4 - d3 * d2, d5 * d2 - d1 * d6, d3 * d6 - d5 * d4
    on_ab = a + _safe_div(d1, d1 - d3)[:, None] * ab
    on_ac = a + _safe_div(d2, d2 - d6)[:, None] * ac
    on_bc = b + _safe_div(d4 - d3, (d4 - d3) + (d5 - d6))[:, None] * (c - b)
    denom = va + vb + vc
    inside = a + _safe_div(vb, denom)[:, None] * ab + _safe_div(vc, denom)[:, None] * ac
    regions = [
        (d1 <= 0) & (d2 <= 0),  # vertex a
        (d3 >= 0) & (d4 <= d3),  # vertex b
        (vc <= 0) & (d1 >= 0) & (d3 <= 0),  # edge ab
        (d6 >= 0) & (d5 <= d6),  # vertex c
        (vb <= 0) & (d2 >= 0) & (d6 <= 0),  # edge ac
        (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0),  # edge bc
    ]
    closest = np.select([r[:, None] for r in regions], [a, b, on_ab, c, on_ac, on_bc], default=inside)
    dist = np.linalg.norm(p - closest, axis=1)
    # denom = |ab x ac|^2: near zero the barycentric division is meaningless; the edges are exact enough.
    degenerate = denom <= 1e-12 * _dot(ab, ab) * _dot(ac, ac)
    if degenerate.any():
        q, x, y, z = p[degenerate], a[degenerate], b[degenerate], c[degenerate]
        dist[degenerate] = np.minimum.reduce(
            [_segment_distance(q, x, y), _segment_distance(q, x, z), _segment_distance(q, y, z)]
        )
    return dist


@dataclass(frozen=True)
class _SizeClass:
    """Triangles whose centroid-to-vertex radius is at most ``radius``, with a KD-tree of centroids."""

    faces: np.ndarray  # indices into the index's triangles
    tree: KDTree
    radius: float


class _SurfaceIndex:
    """Exact nearest-surface distance queries against a triangle set.

    Every point of a triangle lies within its radius r (largest centroid-to-vertex distance) of its
    centroid, so a triangle at distance <= u from a query has its centroid within u + r. Given any
    upper bound u (the exact distance to a few nearby triangles), a ball query of radius u + r over
    the centroids finds every triangle that can be closer, and the minimum over those is exact.
    Triangles are grouped in size classes (radii within a factor of two, small ones pooled) so that a
    few large triangles do not widen the search among many small ones.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        self.triangles = vertices[faces]  # (F, 3, 3)
        centroids = self.triangles.mean(axis=1)
        radii = np.linalg.norm(self.triangles - centroids[:, None], axis=2).max(axis=1)
        self.classes = [
            _SizeClass(members, KDTree(centroids[members]), float(radii[members].max()))
            for members in _size_classes(radii)
        ]

    @property
    def empty(self) -> bool:
        return len(self.triangles) == 0

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) exact distances from ``points`` to the surface (inf for an empty index)."""
        out = np.full(len(points), np.inf)
        if self.empty:
            return out
        for start in range(0, len(points), _POINT_CHUNK):
            chunk = points[start : start + _POINT_CHUNK]
            best = self._upper_bound(chunk)
            out[start : start + len(chunk)] = self._search(chunk, best, best)
        return out

    def within(self, points: np.ndarray, radius: float) -> np.ndarray:
        """(N,) bool: whether each of ``points`` lies within ``radius`` (m) of the surface; the same as
        ``distance(points) <= radius``, but a point whose first bound is already within needs no search."""
        out = np.zeros(len(points), bool)
        if self.empty:
            return out
        for start in range(0, len(points), _POINT_CHUNK):
            chunk = points[start : start + _POINT_CHUNK]
            best = self._upper_bound(chunk)
            near = best <= radius
            far = np.flatnonzero(~near)
            if len(far):
                near[far] = self._search(chunk[far], np.full(len(far), float(radius)), best[far]) <= radius
            out[start : start + len(chunk)] = near
        return out

    def _search(self, points: np.ndarray, search: np.ndarray, best: np.ndarray) -> np.ndarray:
        """``best`` lowered to the exact distance wherever a triangle lies within ``search`` (per point)."""
        for cls in self.classes:
            # A hair of slack so that rounding in the KD-tree never drops the closest triangle.
            found = cls.tree.query_ball_point(points, search + cls.radius * (1 + 1e-9) + 1e-12)
            counts = np.fromiter(map(len, found), np.intp, len(points))
            local = np.fromiter(itertools.chain.from_iterable(found), np.intp, int(counts.sum()))
            query = np.repeat(np.arange(len(points)), counts)
            best = np.minimum(best, self._pair_minimum(points, query, cls.faces[local], len(points)))
        return best

    def _upper_bound(self, points: np.ndarray) -> np.ndarray:
        """Exact distance to the few triangles with the nearest centroids in each class: >= the true one."""
        best = np.full(len(points), np.inf)
        for cls in self.classes:
            k = min(_UPPER_BOUND_K, len(cls.faces))
            _, nearest = cls.tree.query(points, k=k)
            nearest = nearest.reshape(len(points), k)
            query = np.repeat(np.arange(len(points)), k)
            best = np.minimum(best, self._pair_minimum(points, query, cls.faces[nearest.ravel()], len(points)))
        return best

    def _pair_minimum(self, points: np.ndarray, query: np.ndarray, faces: np.ndarray, n: int) -> np.ndarray:
        """Per query point, the minimum distance over its (query[i], faces[i]) pairs (inf if none)."""
        best = np.full(n, np.inf)
        for start in range(0, len(query), _PAIR_CHUNK):
            q, f = query[start : start + _PAIR_CHUNK], faces[start : start + _PAIR_CHUNK]
            tri = self.triangles[f]
            np.minimum.at(best, q, _point_triangle_distance(points[q], tri[:, 0], tri[:, 1], tri[:, 2]))
        return best


def _size_classes(radii: np.ndarray) -> list[np.ndarray]:
    """Face indices grouped by radius: all below twice the median together, then factor-of-two bands."""
    if len(radii) == 0:
        return []
    base = max(float(np.median(radii)), float(radii.max()) * 1e-9, 1e-300)
    band = np.floor(np.log2(np.maximum(radii, base) / base)).astype(np.int64)  # [base, 2 base) -> 0, ...
    return [np.flatnonzero(band == b) for b in np.unique(band)]


def point_mesh_distance(points, mesh) -> np.ndarray:
    """(N,) exact distances (m) from (N, 3) ``points`` to the triangles of ``mesh`` (Trimesh or ConfidenceMesh).

    All faces count, hole-filled ones included; an empty mesh gives inf.
    """
    points = np.asarray(points, np.float64)
    require(points.ndim == 2 and points.shape[1] == 3, f"points must have shape (N, 3), got {points.shape}")
    require(np.all(np.isfinite(points)), "points must be finite")
    vertices, faces = _mesh_arrays(mesh, "mesh")
    return _SurfaceIndex(vertices, faces).distance(points)


# ----------------------------------------------------------------------------- shared comparison


class _Comparison:
    """Samples and distances shared by all metrics of one (truth, model) pair, each computed once."""

    def __init__(self, truth, model, n_samples: int, seed: int, outside_only: bool = True):
        require(isinstance(outside_only, bool), f"outside_only must be True or False, got {outside_only!r}")
        self.n_samples, self.seed, self.outside_only = n_samples, seed, outside_only
        self.truth_vertices, self.truth_faces = _truth_arrays(truth)
        self.model_vertices, self.model_faces = _mesh_arrays(model, "model")
        if len(self.model_vertices) == 0:
            _warn_empty_model()
        self.observed_faces = _observed_faces(model, self.model_faces)

    @cached_property
    def model_has_area(self) -> bool:
        return len(self.model_faces) > 0 and _face_areas(self.model_vertices, self.model_faces).sum() > 0

    @cached_property
    def _truth_draw(self) -> tuple[np.ndarray, np.ndarray]:
        """All ``n_samples`` truth samples and whether each is visible from outside (all, without
        ``outside_only``)."""
        points, face = _sample_faces(self.truth_vertices, self.truth_faces, self.n_samples, self.seed)
        if not self.outside_only:
            return points, np.ones(len(points), bool)
        scene = trimesh.Trimesh(self.truth_vertices, self.truth_faces, process=False)
        return points, _outside_visible(scene, points, scene.face_normals[face], OUTSIDE_DIRECTIONS)

    @cached_property
    def truth_samples(self) -> np.ndarray:
        """The truth samples that count: those visible from outside (every one without ``outside_only``)."""
        points, visible = self._truth_draw
        require(visible.any(), "truth has no surface visible from outside (every sample is enclosed by the mesh)")
        return points if visible.all() else points[visible]

    @property
    def truth_visible(self) -> float:
        """Fraction of the truth's area visible from outside (1.0 without ``outside_only``)."""
        return float(np.mean(self._truth_draw[1]))

    @cached_property
    def model_samples(self) -> np.ndarray:
        return _sample(self.model_vertices, self.model_faces, self.n_samples, self.seed + 1)

    @cached_property
    def truth_to_model(self) -> np.ndarray:
        """Distance of each truth sample to the whole model surface."""
        return _SurfaceIndex(self.model_vertices, self.model_faces).distance(self.truth_samples)

    @cached_property
    def model_to_truth(self) -> np.ndarray:
        """Distance of each model sample to the truth surface."""
        return _SurfaceIndex(self.truth_vertices, self.truth_faces).distance(self.model_samples)

    def covered(self, radius: float) -> np.ndarray:
        """Per truth sample: within ``radius`` of the observed model surface."""
        if len(self.observed_faces) == 0:
            return np.zeros(len(self.truth_samples), bool)
        if len(self.observed_faces) == len(self.model_faces):
            return self.truth_to_model <= radius
        return _SurfaceIndex(self.model_vertices, self.observed_faces).within(self.truth_samples, radius)

    def coverage(self, radius: float) -> float:
        return float(np.mean(self.covered(radius)))

    def chamfer(self) -> float:
        if not self.model_has_area:
            return float("inf")
        return float(0.5 * (self.truth_to_model.mean() + self.model_to_truth.mean()))

    def fscore(self, threshold: float) -> dict:
        if not self.model_has_area:
            return {"precision": 0.0, "recall": 0.0, "fscore": 0.0}
        precision = float(np.mean(self.model_to_truth <= threshold))
        recall = float(np.mean(self.truth_to_model <= threshold))
        f = 2.0 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
        return {"precision": precision, "recall": recall, "fscore": float(f)}


# ----------------------------------------------------------------------------- public metrics


def coverage(
    truth,
    model,
    voxel_size: float,
    *,
    radius_voxels: float = 2.0,
    n_samples: int = 20000,
    seed: int = 0,
    outside_only: bool = True,
) -> float:
    """Fraction in [0, 1] of the truth's surface area within ``radius_voxels * voxel_size`` (m) of the
    observed model surface (faces with no hole-filled vertex; all faces of a plain Trimesh).

    Estimated from ``n_samples`` area-uniform truth samples with exact point-to-triangle distances; with
    ``outside_only`` (default) the truth area is the part visible from outside (module docstring).
    A model with no observed face gives 0.0.
    """
    _, covered = covered_samples(
        truth, model, voxel_size, radius_voxels=radius_voxels, n_samples=n_samples, seed=seed, outside_only=outside_only
    )
    return float(np.mean(covered))


def covered_samples(
    truth,
    model,
    voxel_size: float,
    *,
    radius_voxels: float = 2.0,
    n_samples: int = 20000,
    seed: int = 0,
    outside_only: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """The truth samples behind ``coverage`` and which of them count as covered.

    Returns ``(points (M, 3), covered (M,) bool)``: the area-uniform samples of the truth surface (the
    truth's frame, m) that count, i.e. of the ``n_samples`` drawn those visible from outside (all of
    them, M = n_samples, without ``outside_only``), and whether each lies within
    ``radius_voxels * voxel_size`` of the observed model surface; ``coverage`` is the mean of
    ``covered``. Same arguments as ``coverage``.
    """
    radius = _positive(voxel_size, "voxel_size") * _positive(radius_voxels, "radius_voxels")
    comparison = _Comparison(truth, model, _count(n_samples, "n_samples"), _seed(seed), outside_only)
    return comparison.truth_samples, comparison.covered(radius)


def chamfer(truth, model, *, n_samples: int = 20000, seed: int = 0, outside_only: bool = True) -> float:
    """Symmetric Chamfer distance (m): mean of the two directions' mean sample-to-surface distances.

    The whole model surface counts (hole-filled faces too); truth samples as in ``coverage``. A model
    without area gives inf.
    """
    return _Comparison(truth, model, _count(n_samples, "n_samples"), _seed(seed), outside_only).chamfer()


def fscore(truth, model, threshold: float, *, n_samples: int = 20000, seed: int = 0, outside_only: bool = True) -> dict:
    """Tanks and Temples F-score at ``threshold`` (m): dict of ``precision``, ``recall``, ``fscore``.

    precision: fraction of model samples within ``threshold`` of the truth surface (all of it); recall:
    fraction of truth samples (as in ``coverage``) within it of the model surface; fscore =
    2PR / (P + R), 0 when both are 0.
    """
    threshold = _positive(threshold, "threshold")
    return _Comparison(truth, model, _count(n_samples, "n_samples"), _seed(seed), outside_only).fscore(threshold)


def mean_entropy(model) -> float:
    """Mean per-vertex entropy 0.5 ln(2 pi e sigma^2) (nats) of a ConfidenceMesh.

    Returns nan for a mesh without vertices and for a plain Trimesh (which carries no variance).
    """
    _mesh_arrays(model, "model")
    if not isinstance(model, ConfidenceMesh) or len(model.vertices) == 0:
        return float("nan")
    return float(np.mean(model.entropy.astype(np.float64)))


def evaluate(
    truth, model, voxel_size: float, *, n_samples: int = 20000, seed: int = 0, outside_only: bool = True
) -> dict:
    """All metrics at once, sharing samples and distances: a dict of plain floats.

    Keys: ``coverage`` (2-voxel radius), ``chamfer_mm`` (millimetres), ``fscore_2mm``,
    ``precision_2mm``, ``recall_2mm``, ``fscore_5mm``, ``precision_5mm``, ``recall_5mm``,
    ``mean_entropy`` (nats) and ``truth_visible`` (the fraction of the truth's area visible from outside,
    which the truth-side metrics are measured on; 1.0 without ``outside_only``). Values equal the single
    metrics' for the same ``n_samples``, ``seed`` and ``outside_only``.
    """
    voxel_size = _positive(voxel_size, "voxel_size")
    comparison = _Comparison(truth, model, _count(n_samples, "n_samples"), _seed(seed), outside_only)
    result = {"coverage": comparison.coverage(2.0 * voxel_size), "chamfer_mm": 1000.0 * comparison.chamfer()}
    for name, threshold in FSCORE_THRESHOLDS_M.items():
        scores = comparison.fscore(threshold)
        result[f"fscore_{name}"] = scores["fscore"]
        result[f"precision_{name}"] = scores["precision"]
        result[f"recall_{name}"] = scores["recall"]
    result["mean_entropy"] = mean_entropy(model)
    result["truth_visible"] = comparison.truth_visible
    return {key: float(value) for key, value in result.items()}
