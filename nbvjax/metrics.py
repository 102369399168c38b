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
``truth_visible``; a watertight scan-like mesh keeps (nearly) every sample. ``view_directions`` narrows
the test to where a camera can be: a sample counts only if a ray along one of those directions (unit
vectors in the truth's frame, from the surface towards the camera) leaves the mesh, within ``max_incidence``
of the sample's normal when given (the sensor's own limit: steeper surface returns no depth). An eye-in-hand
scan of an object standing on a table passes the directions above the table (``above_table_directions``)
and the sensor's ``max_incidence``, so the face it stands on and what only a camera below the table could
measure are not asked for.
"""

from __future__ import annotations

import numbers
import sys
import warnings
from functools import cached_property

import numpy as np
import trimesh

from nbvjax._checks import require
from nbvjax.point_distance import SurfaceIndex
from nbvjax.surface import EMPTY_MESH_MESSAGE, ConfidenceMesh

FSCORE_THRESHOLDS_M = {"2mm": 0.002, "5mm": 0.005}
OUTSIDE_DIRECTIONS = 64  # ray directions of the outside-visibility test, besides the face normal's two
_OUTSIDE_OFFSET = 1e-5  # m: rays start this far from the sample along their direction (float32 ray casts)

__all__ = [
    "EmptyMeshWarning",
    "above_table_directions",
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


def above_table_directions(up, min_elevation: float, n_directions: int = 4 * OUTSIDE_DIRECTIONS) -> np.ndarray:
    """(M, 3) unit directions from which a camera above a table looks: those of ``n_directions`` spread over
    the sphere at least ``min_elevation`` (rad) above the table's plane, whose normal is ``up`` (a vector in
    the truth's frame)."""
    up = np.asarray(up, np.float64)
    require(
        up.shape == (3,) and np.all(np.isfinite(up)) and np.linalg.norm(up) > 0,
        f"up must be a non-zero 3-vector, got {up}",
    )
    require(0 <= min_elevation < np.pi / 2, f"min_elevation must be in [0, pi/2) rad, got {min_elevation}")
    sphere = _fibonacci_sphere(_count(n_directions, "n_directions"))
    return sphere[sphere @ (up / np.linalg.norm(up)) >= np.sin(min_elevation)]


def _check_directions(directions, name: str) -> np.ndarray:
    d = np.asarray(directions, np.float64)
    require(d.ndim == 2 and d.shape[1] == 3 and len(d) > 0, f"{name} must have shape (M, 3), M >= 1, got {d.shape}")
    norms = np.linalg.norm(d, axis=1)
    require(bool(np.all(np.isfinite(d)) and np.all(norms > 0)), f"{name} must be finite and non-zero")
    return d / norms[:, None]


def _outside_visible(
    scene: trimesh.Trimesh,
    points: np.ndarray,
    normals: np.ndarray | None,
    n_directions: int,
    view_directions: np.ndarray | None = None,
    max_incidence: float | None = None,
) -> np.ndarray:
    """Per point: a ray along +-normal (if given) or one of ``n_directions`` sphere directions leaves
    ``scene``; with ``view_directions`` (M, 3), along one of those only, and with ``max_incidence`` (rad)
    only along those within that angle of the point's normal (either sign: a sensor returns nothing from
    a surface seen more obliquely). Each direction is tried only for the points no earlier one has shown
    visible."""
    visible = np.zeros(len(points), bool)
    if len(points) == 0 or len(scene.faces) == 0:
        return ~visible
    if view_directions is not None:
        if max_incidence is not None and normals is not None:
            return _visible_within(scene, points, normals, view_directions, max_incidence)
        directions = [np.broadcast_to(d, points.shape) for d in view_directions]
    else:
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


def _visible_within(scene, points, normals, view_directions, max_incidence: float) -> np.ndarray:
    """Per point: a ray along one of ``view_directions`` within ``max_incidence`` of its normal (either sign)
    leaves ``scene``."""
    visible = np.zeros(len(points), bool)
    steep = np.abs(normals @ np.asarray(view_directions).T) >= np.cos(max_incidence)  # (N, M)
    for k, d in enumerate(view_directions):
        todo = np.flatnonzero(~visible & steep[:, k])
        if len(todo) == 0:
            continue
        rays = np.ascontiguousarray(np.broadcast_to(d, (len(todo), 3)))
        blocked = scene.ray.intersects_any(points[todo] + _OUTSIDE_OFFSET * rays, rays)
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


def point_mesh_distance(points, mesh) -> np.ndarray:
    """(N,) exact distances (m) from (N, 3) ``points`` to the triangles of ``mesh`` (Trimesh or ConfidenceMesh).

    All faces count, hole-filled ones included; an empty mesh gives inf.
    """
    points = np.asarray(points, np.float64)
    require(points.ndim == 2 and points.shape[1] == 3, f"points must have shape (N, 3), got {points.shape}")
    require(np.all(np.isfinite(points)), "points must be finite")
    vertices, faces = _mesh_arrays(mesh, "mesh")
    return SurfaceIndex(vertices, faces).distance(points)


# ----------------------------------------------------------------------------- shared comparison


class _Comparison:
    """Samples and distances shared by all metrics of one (truth, model) pair, each computed once."""

    def __init__(
        self,
        truth,
        model,
        n_samples: int,
        seed: int,
        outside_only: bool = True,
        view_directions=None,
        max_incidence: float | None = None,
    ):
        require(isinstance(outside_only, bool), f"outside_only must be True or False, got {outside_only!r}")
        require(view_directions is None or outside_only, "view_directions needs outside_only=True")
        require(
            max_incidence is None or (view_directions is not None and 0 < max_incidence <= np.pi / 2),
            f"max_incidence must be in (0, pi/2] rad and comes with view_directions, got {max_incidence!r}",
        )
        self.max_incidence = max_incidence
        self.n_samples, self.seed, self.outside_only = n_samples, seed, outside_only
        self.view_directions = (
            None if view_directions is None else _check_directions(view_directions, "view_directions")
        )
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
        normals = scene.face_normals[face]
        return points, _outside_visible(
            scene, points, normals, OUTSIDE_DIRECTIONS, self.view_directions, self.max_incidence
        )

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
        return SurfaceIndex(self.model_vertices, self.model_faces).distance(self.truth_samples)

    @cached_property
    def model_to_truth(self) -> np.ndarray:
        """Distance of each model sample to the truth surface."""
        return SurfaceIndex(self.truth_vertices, self.truth_faces).distance(self.model_samples)

    def covered(self, radius: float) -> np.ndarray:
        """Per truth sample: within ``radius`` of the observed model surface."""
        if len(self.observed_faces) == 0:
            return np.zeros(len(self.truth_samples), bool)
        if len(self.observed_faces) == len(self.model_faces):
            return self.truth_to_model <= radius
        return SurfaceIndex(self.model_vertices, self.observed_faces).within(self.truth_samples, radius)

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


def _comparison(truth, model, n_samples, seed, outside_only, view_directions, max_incidence) -> _Comparison:
    """The public metrics' shared comparison, ``n_samples`` and ``seed`` checked."""
    return _Comparison(
        truth, model, _count(n_samples, "n_samples"), _seed(seed), outside_only, view_directions, max_incidence
    )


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
    view_directions=None,
    max_incidence: float | None = None,
) -> float:
    """Fraction in [0, 1] of the truth's surface area within ``radius_voxels * voxel_size`` (m) of the
    observed model surface (faces with no hole-filled vertex; all faces of a plain Trimesh).

    Estimated from ``n_samples`` area-uniform truth samples with exact point-to-triangle distances; with
    ``outside_only`` (default) the truth area is the part visible from outside, along ``view_directions``
    when given (module docstring). A model with no observed face gives 0.0.
    """
    _, covered = covered_samples(
        truth,
        model,
        voxel_size,
        radius_voxels=radius_voxels,
        n_samples=n_samples,
        seed=seed,
        outside_only=outside_only,
        view_directions=view_directions,
        max_incidence=max_incidence,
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
    view_directions=None,
    max_incidence: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The truth samples behind ``coverage`` and which of them count as covered.

    Returns ``(points (M, 3), covered (M,) bool)``: the area-uniform samples of the truth surface (the
    truth's frame, m) that count, i.e. of the ``n_samples`` drawn those visible from outside (all of
    them, M = n_samples, without ``outside_only``), and whether each lies within
    ``radius_voxels * voxel_size`` of the observed model surface; ``coverage`` is the mean of
    ``covered``. Same arguments as ``coverage``.
    """
    radius = _positive(voxel_size, "voxel_size") * _positive(radius_voxels, "radius_voxels")
    comparison = _comparison(truth, model, n_samples, seed, outside_only, view_directions, max_incidence)
    return comparison.truth_samples, comparison.covered(radius)


def chamfer(
    truth,
    model,
    *,
    n_samples: int = 20000,
    seed: int = 0,
    outside_only: bool = True,
    view_directions=None,
    max_incidence=None,
) -> float:
    """Symmetric Chamfer distance (m): mean of the two directions' mean sample-to-surface distances.

    The whole model surface counts (hole-filled faces too); truth samples as in ``coverage``. A model
    without area gives inf.
    """
    return _comparison(truth, model, n_samples, seed, outside_only, view_directions, max_incidence).chamfer()


def fscore(
    truth,
    model,
    threshold: float,
    *,
    n_samples: int = 20000,
    seed: int = 0,
    outside_only: bool = True,
    view_directions=None,
    max_incidence: float | None = None,
) -> dict:
    """Tanks and Temples F-score at ``threshold`` (m): dict of ``precision``, ``recall``, ``fscore``.

    precision: fraction of model samples within ``threshold`` of the truth surface (all of it); recall:
    fraction of truth samples (as in ``coverage``) within it of the model surface; fscore =
    2PR / (P + R), 0 when both are 0.
    """
    threshold = _positive(threshold, "threshold")
    return _comparison(truth, model, n_samples, seed, outside_only, view_directions, max_incidence).fscore(threshold)


def mean_entropy(model) -> float:
    """Mean per-vertex entropy 0.5 ln(2 pi e sigma^2) (nats) of a ConfidenceMesh.

    Returns nan for a mesh without vertices and for a plain Trimesh (which carries no variance).
    """
    _mesh_arrays(model, "model")
    if not isinstance(model, ConfidenceMesh) or len(model.vertices) == 0:
        return float("nan")
    return float(np.mean(model.entropy.astype(np.float64)))


def evaluate(
    truth,
    model,
    voxel_size: float,
    *,
    n_samples: int = 20000,
    seed: int = 0,
    outside_only: bool = True,
    view_directions=None,
    max_incidence: float | None = None,
) -> dict:
    """All metrics at once, sharing samples and distances: a dict of plain floats.

    Keys: ``coverage`` (2-voxel radius), ``chamfer_mm`` (millimetres), ``fscore_2mm``,
    ``precision_2mm``, ``recall_2mm``, ``fscore_5mm``, ``precision_5mm``, ``recall_5mm``,
    ``mean_entropy`` (nats) and ``truth_visible`` (the fraction of the truth's area visible from outside,
    which the truth-side metrics are measured on; 1.0 without ``outside_only``). Values equal the single
    metrics' for the same ``n_samples``, ``seed``, ``outside_only`` and ``view_directions``.
    """
    voxel_size = _positive(voxel_size, "voxel_size")
    comparison = _comparison(truth, model, n_samples, seed, outside_only, view_directions, max_incidence)
    result = {"coverage": comparison.coverage(2.0 * voxel_size), "chamfer_mm": 1000.0 * comparison.chamfer()}
    for name, threshold in FSCORE_THRESHOLDS_M.items():
        scores = comparison.fscore(threshold)
        result[f"fscore_{name}"] = scores["fscore"]
        result[f"precision_{name}"] = scores["precision"]
        result[f"recall_{name}"] = scores["recall"]
    result["mean_entropy"] = mean_entropy(model)
    result["truth_visible"] = comparison.truth_visible
    return {key: float(value) for key, value in result.items()}
