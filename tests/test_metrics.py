"""Reconstruction metrics against analytic cases and independent brute-force / Open3D distances."""

import math

import numpy as np
import open3d as o3d
import pytest
import trimesh

from nbvjax import metrics, point_distance
from nbvjax.metrics import (
    EmptyMeshWarning,
    chamfer,
    coverage,
    covered_samples,
    evaluate,
    fscore,
    mean_entropy,
    point_mesh_distance,
    sample_surface,
)
from nbvjax.surface import EMPTY_MESH_MESSAGE, HOLE_SIGMA, ConfidenceMesh, empty_mesh

R = 0.05  # metres: an object-sized sphere
N = 4000  # samples: enough for the tolerances below, and fast


def sphere(radius=R, subdivisions=4):
    return trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)


def confidence_mesh(mesh, variance):
    return ConfidenceMesh(
        vertices=np.asarray(mesh.vertices, np.float32),
        faces=np.asarray(mesh.faces, np.int64),
        normals=np.asarray(mesh.vertex_normals, np.float32),
        variance=np.asarray(variance, np.float32),
    )


def half_hole_filled(mesh):
    """Vertices with z < 0 hole-filled (variance hole_sigma^2), the rest confident."""
    z = np.asarray(mesh.vertices)[:, 2]
    return confidence_mesh(mesh, np.where(z < 0, HOLE_SIGMA**2, 1e-7))


# ----------------------------------------------------------------------------- references


def _segment_ref(p, a, b):
    ab = b - a
    length2 = ab @ ab
    t = 0.0 if length2 == 0 else min(max((p - a) @ ab / length2, 0.0), 1.0)
    return np.linalg.norm(p - (a + t * ab))


def distance_ref(p, a, b, c):
    """Point-triangle distance as a convex QP over (s, t): the stationary point if feasible, else an edge."""
    e0, e1, d = b - a, c - a, p - a
    gram = np.array([[e0 @ e0, e0 @ e1], [e0 @ e1, e1 @ e1]])
    candidates = [_segment_ref(p, a, b), _segment_ref(p, a, c), _segment_ref(p, b, c)]
    if np.linalg.det(gram) > 1e-12 * gram[0, 0] * gram[1, 1]:
        s, t = np.linalg.solve(gram, [e0 @ d, e1 @ d])
        if s >= 0 and t >= 0 and s + t <= 1:
            candidates.append(np.linalg.norm(d - s * e0 - t * e1))
    return min(candidates)


def mesh_distance_ref(points, vertices, faces):
    tri = np.asarray(vertices, np.float64)[faces]
    return np.array([min(distance_ref(p, *t) for t in tri) for p in points])


def open3d_distance(points, vertices, faces):
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.asarray(vertices, np.float32)), o3d.core.Tensor(np.asarray(faces, np.uint32))
    )
    return scene.compute_distance(o3d.core.Tensor(np.asarray(points, np.float32))).numpy()


def mixed_size_mesh():
    """Small triangles tiling the unit square at z = 0, a huge one at z = 0.05, some degenerate ones."""
    rng = np.random.default_rng(3)
    k = 6
    grid = np.stack(np.meshgrid(np.linspace(0, 1, k), np.linspace(0, 1, k), indexing="ij"), -1).reshape(-1, 2)
    vertices = [np.c_[grid + rng.normal(0, 0.01, grid.shape), rng.normal(0, 0.01, len(grid))]]
    faces = []
    for i in range(k - 1):
        for j in range(k - 1):
            v = i * k + j
            faces += [[v, v + k, v + 1], [v + 1, v + k, v + k + 1]]
    base = k * k
    vertices.append(np.array([[-100.0, -100.0, 0.05], [300.0, -100.0, 0.05], [-100.0, 300.0, 0.05]]))
    faces.append([base, base + 1, base + 2])
    # degenerate: a needle (collinear), a repeated vertex, a point
    vertices.append(np.array([[2.0, 0.0, 0.0], [2.5, 0.0, 0.0], [3.0, 0.0, 0.0], [2.0, 1.0, 0.5]]))
    faces += [[base + 3, base + 4, base + 5], [base + 3, base + 6, base + 6], [base + 6, base + 6, base + 6]]
    return np.concatenate(vertices), np.array(faces)


# ----------------------------------------------------------------------------- distances


def test_point_triangle_distance_matches_qp_reference():
    rng = np.random.default_rng(0)
    n = 3000
    a, b, c = rng.normal(size=(3, n, 3))
    p = rng.normal(size=(n, 3)) * 1.5
    # degenerate rows: collinear, a repeated vertex, all three equal
    c[:100] = a[:100] + rng.uniform(-2, 2, (100, 1)) * (b[:100] - a[:100])
    c[100:200] = b[100:200]
    b[200:250] = c[200:250] = a[200:250]
    # points exactly on the triangle
    w = rng.dirichlet(np.ones(3), 100)
    p[300:400] = w[:, :1] * a[300:400] + w[:, 1:2] * b[300:400] + w[:, 2:] * c[300:400]
    got = point_distance.point_triangle_distance(p, a, b, c)
    ref = np.array([distance_ref(*row) for row in zip(p, a, b, c)])
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12)
    assert np.all(got[300:400] < 1e-12)


def test_mesh_distance_is_exact_with_mixed_sizes_and_degenerate_faces():
    vertices, faces = mixed_size_mesh()
    rng = np.random.default_rng(1)
    points = np.concatenate(
        [
            rng.uniform([-0.2, -0.2, -0.1], [1.2, 1.2, 0.1], (150, 3)),  # near the small tiles and the huge face
            rng.uniform(-3, 5, (60, 3)),  # far, and around the degenerate faces
        ]
    )
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    got = point_mesh_distance(points, mesh)
    np.testing.assert_allclose(got, mesh_distance_ref(points, vertices, faces), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(got, open3d_distance(points, vertices, faces), atol=2e-5)
    # the huge face is the nearest for points just below it, though its centroid is ~100 m away
    assert np.any(np.isclose(got, np.abs(points[:, 2] - 0.05), atol=1e-12) & (points[:, 2] > 0.03))


def test_mesh_distance_is_exact_among_needles():
    """Long thin triangles: the nearest one rarely has the nearest centroid, so the search must widen."""
    rng = np.random.default_rng(6)
    n = 300
    start = rng.uniform(0, 1, (n, 3))
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    side = np.cross(axis, rng.normal(size=(n, 3)))
    side *= 0.01 / np.linalg.norm(side, axis=1, keepdims=True)
    vertices = np.stack([start, start + axis, start + side], 1).reshape(-1, 3)
    faces = np.arange(3 * n).reshape(n, 3)
    points = np.concatenate([rng.uniform(0, 1, (2000, 3)), rng.uniform(-2, 3, (1000, 3))])  # among them, and far
    got = point_mesh_distance(points, trimesh.Trimesh(vertices, faces, process=False))
    np.testing.assert_allclose(got, open3d_distance(points, vertices, faces), atol=2e-6)


def test_nearest_triangle_behind_nearer_centroids_is_found():
    """Two triangles with the nearest centroids show an edge (0.95 away); a third, centroid further
    (1.02), points a vertex at the query (0.92 away)."""

    def equilateral(centre, radius, vertex_first):
        centre = np.asarray(centre, float)
        towards = -centre / np.linalg.norm(centre)
        across = np.cross(towards, [1.0, 1.0, 1.0])
        across /= np.linalg.norm(across)
        start = 0.0 if vertex_first else np.pi
        angles = start + np.array([0.0, 2.0, 4.0]) * np.pi / 3
        return centre + radius * (np.cos(angles)[:, None] * towards + np.sin(angles)[:, None] * across)

    vertices = np.concatenate(
        [
            equilateral([1.0, 0, 0], 0.1, False),
            equilateral([0, 1.0, 0], 0.1, False),
            equilateral([0, 0, 1.02], 0.1, True),
        ]
    )
    mesh = trimesh.Trimesh(vertices, np.arange(9).reshape(3, 3), process=False)
    assert point_mesh_distance(np.zeros((1, 3)), mesh)[0] == pytest.approx(0.92, abs=1e-12)


def test_within_radius_equals_the_exact_distance_test():
    """``within`` (coverage's test: bounds first, a search only where they are too far) against exact
    distances, for radii where some, most and all points are near."""
    vertices, faces = mixed_size_mesh()
    points = np.random.default_rng(2).uniform(-0.5, 1.5, (400, 3))
    index = point_distance.SurfaceIndex(vertices, faces)
    exact = index.distance(points)
    np.testing.assert_allclose(exact, open3d_distance(points, vertices, faces), atol=2e-6)
    for radius in (0.02, 0.1, 0.5, 5.0):
        near = index.within(points, radius)
        np.testing.assert_array_equal(near, exact <= radius)
    assert 0 < index.within(points, 0.1).sum() < len(points)


def test_sphere_distances_are_analytic():
    """Points at radius rho off an inscribed icosphere: distance between rho - R and rho - R cos(max angle)."""
    mesh = sphere(R, 3)
    rng = np.random.default_rng(4)
    directions = rng.normal(size=(500, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    points = directions * rng.uniform(0.5 * R, 2 * R, (500, 1))
    got = point_mesh_distance(points, mesh)
    np.testing.assert_allclose(got, open3d_distance(points, mesh.vertices, mesh.faces), atol=2e-6)
    rho = np.linalg.norm(points, axis=1)
    inner = mesh.vertices[mesh.faces].mean(1)  # the face planes are at least |centroid| from the centre
    sagitta = R - np.linalg.norm(inner, axis=1).min()
    assert np.all(np.abs(got - np.abs(rho - R)) <= sagitta + 1e-12)


# ----------------------------------------------------------------------------- sampling


def test_sample_surface_is_area_uniform_and_seeded():
    # two disjoint triangles with areas 1 and 3
    vertices = np.array([[0, 0, 0], [2, 0, 0], [0, 1, 0], [5, 0, 1], [5 + 3, 0, 1], [5, 2, 1]], float)
    mesh = trimesh.Trimesh(vertices, [[0, 1, 2], [3, 4, 5]], process=False)
    points = sample_surface(mesh, 20000, seed=7)
    assert points.shape == (20000, 3) and points.dtype == np.float64
    on_second = points[:, 2] > 0.5
    assert abs(on_second.mean() - 0.75) < 0.015
    assert np.all(point_mesh_distance(points, mesh) < 1e-12)
    # uniform inside a triangle: the fraction in the half-area sub-triangle near the right angle (x + 2y <= sqrt(2))
    first = points[~on_second]
    assert abs(np.mean(first[:, 0] / 2 + first[:, 1] <= 1 / math.sqrt(2)) - 0.5) < 0.03
    np.testing.assert_array_equal(points, sample_surface(mesh, 20000, seed=7))
    assert not np.array_equal(points, sample_surface(mesh, 20000, seed=8))


# ----------------------------------------------------------------------------- metrics


def test_identical_meshes_score_perfectly():
    truth = sphere()
    scores = evaluate(truth, confidence_mesh(truth, np.full(len(truth.vertices), 1e-7)), 0.001, n_samples=N)
    assert set(scores) == {
        "coverage",
        "chamfer_mm",
        "fscore_2mm",
        "fscore_5mm",
        "precision_2mm",
        "recall_2mm",
        "precision_5mm",
        "recall_5mm",
        "mean_entropy",
        "truth_visible",
    }
    assert all(type(v) is float for v in scores.values())
    assert scores["coverage"] == 1.0 and scores["truth_visible"] == 1.0
    assert scores["chamfer_mm"] < 1e-5  # float32 model vertices: nanometres
    for key in ("fscore_2mm", "fscore_5mm", "precision_2mm", "recall_2mm", "precision_5mm", "recall_5mm"):
        assert scores[key] == 1.0


def test_concentric_spheres_chamfer_is_the_radius_gap():
    delta = 0.0035
    truth, model = sphere(R), sphere(R + delta)
    d = chamfer(truth, model, n_samples=N)
    assert abs(d - delta) < 0.01 * delta  # the face planes scale with R: gap delta * cos, cos > 0.995
    assert fscore(truth, model, 0.002, n_samples=N) == {"precision": 0.0, "recall": 0.0, "fscore": 0.0}
    assert fscore(truth, model, 0.005, n_samples=N) == {"precision": 1.0, "recall": 1.0, "fscore": 1.0}
    # coverage at a radius below / above the gap
    assert coverage(truth, model, 0.001, radius_voxels=3.0, n_samples=N) == 0.0
    assert coverage(truth, model, 0.001, radius_voxels=4.0, n_samples=N) == 1.0


def test_open_truth_gives_half_precision_full_recall():
    full = sphere(R)
    upper = full.faces[(full.vertices[full.faces][:, :, 2] >= 0).all(axis=1)]
    truth = trimesh.Trimesh(full.vertices, upper, process=False)  # an open hemisphere
    assert not truth.is_watertight
    scores = fscore(truth, full, 0.002, n_samples=N)
    assert scores["recall"] == 1.0
    assert abs(scores["precision"] - 0.5) < 0.04
    assert abs(scores["fscore"] - 2 * scores["precision"] / (scores["precision"] + 1)) < 1e-12


def test_coverage_of_a_half_hole_filled_sphere_is_one_half():
    truth = sphere(R, 4)
    model = half_hole_filled(sphere(R, 5))
    voxel = 0.001
    cov = coverage(truth, model, voxel, n_samples=N, seed=3)
    assert abs(cov - 0.5) < 0.03
    # the same samples against an independent distance to the observed faces only
    observed = model.faces[~model.hole_filled[model.faces].any(axis=1)]
    samples = sample_surface(truth, N, seed=3)
    ref = open3d_distance(samples, model.vertices, observed)
    assert abs(cov - np.mean(ref <= 2 * voxel)) <= 2 / N  # float32 ties at the threshold
    # per sample: the same points, and covered exactly where the reference distance is within 2 voxels
    points, covered = covered_samples(truth, model, voxel, n_samples=N, seed=3)
    np.testing.assert_array_equal(points, samples)
    assert np.mean(covered != (ref <= 2 * voxel)) <= 2 / N and covered.mean() == cov
    assert np.all(points[covered][:, 2] > -0.1 * R) and np.all(
        points[~covered][:, 2] < 0.1 * R
    )  # the observed half is z > 0
    # the whole surface counts for chamfer and F-score, and a plain Trimesh is all observed
    assert fscore(truth, model, 0.002, n_samples=N)["recall"] == 1.0
    assert coverage(truth, sphere(R, 5), voxel, n_samples=N) == 1.0


def test_all_hole_filled_or_empty_model():
    truth = sphere(R, 3)
    holes = confidence_mesh(truth, np.full(len(truth.vertices), HOLE_SIGMA**2))
    assert coverage(truth, holes, 0.001, n_samples=N) == 0.0
    assert not covered_samples(truth, holes, 0.001, n_samples=N)[1].any()
    assert chamfer(truth, holes, n_samples=N) < 1e-9  # hole-filled but geometrically exact
    empty = ConfidenceMesh(
        np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int64), np.zeros((0, 3), np.float32), np.zeros(0, np.float32)
    )
    with pytest.warns(EmptyMeshWarning):
        assert coverage(truth, empty, 0.001) == 0.0
    with pytest.warns(EmptyMeshWarning):
        assert chamfer(truth, empty) == math.inf
    with pytest.warns(EmptyMeshWarning):
        assert fscore(truth, empty, 0.005) == {"precision": 0.0, "recall": 0.0, "fscore": 0.0}
    assert math.isnan(mean_entropy(empty))
    with pytest.warns(EmptyMeshWarning, match="the confidence mesh is empty"):
        scores = evaluate(truth, empty, 0.001)
    assert scores["coverage"] == 0.0 and scores["chamfer_mm"] == math.inf and math.isnan(scores["mean_entropy"])
    assert scores["fscore_2mm"] == 0.0 and scores["fscore_5mm"] == 0.0


def test_an_empty_model_is_scored_with_a_warning_in_words():
    truth = sphere(R, 3)
    with pytest.warns(EmptyMeshWarning) as record:
        assert coverage(truth, empty_mesh(), 0.001, n_samples=N) == 0.0
    assert EMPTY_MESH_MESSAGE in str(record[0].message)
    assert record[0].filename == __file__  # the warning points at the caller, not into nbvjax


def test_mean_entropy_is_the_mean_gaussian_entropy():
    mesh = sphere(R, 2)
    variance = np.random.default_rng(5).uniform(1e-8, HOLE_SIGMA**2, len(mesh.vertices))
    model = confidence_mesh(mesh, variance)
    expected = np.mean(0.5 * np.log(2 * np.pi * np.e * variance.astype(np.float32).astype(np.float64)))
    assert mean_entropy(model) == pytest.approx(expected, rel=1e-6)
    assert math.isfinite(mean_entropy(confidence_mesh(mesh, np.zeros(len(mesh.vertices)))))  # zero variance clamps
    assert math.isnan(mean_entropy(mesh))  # a plain Trimesh carries no variance


def test_evaluate_matches_the_single_metrics():
    truth = sphere(R, 3)
    model = half_hole_filled(sphere(R + 0.003, 4))
    scores = evaluate(truth, model, 0.002, n_samples=N, seed=1)
    assert scores["coverage"] == coverage(truth, model, 0.002, n_samples=N, seed=1)
    assert scores["chamfer_mm"] == pytest.approx(1000 * chamfer(truth, model, n_samples=N, seed=1), rel=1e-12)
    for name, threshold in (("2mm", 0.002), ("5mm", 0.005)):
        single = fscore(truth, model, threshold, n_samples=N, seed=1)
        assert scores[f"fscore_{name}"] == single["fscore"]
        assert scores[f"precision_{name}"] == single["precision"]
        assert scores[f"recall_{name}"] == single["recall"]
    assert scores["mean_entropy"] == mean_entropy(model)
    assert 0.4 < scores["coverage"] < 0.6 and scores["recall_5mm"] == 1.0 and scores["recall_2mm"] == 0.0


@pytest.mark.parametrize(
    "call, name",
    [
        (lambda t, m: coverage("mesh", m, 0.001), "truth"),
        (lambda t, m: coverage(t, np.zeros((3, 3)), 0.001), "model"),
        (lambda t, m: coverage(trimesh.Trimesh(), m, 0.001), "truth"),
        (lambda t, m: coverage(t, m, 0.0), "voxel_size"),
        (lambda t, m: coverage(t, m, -0.001), "voxel_size"),
        (lambda t, m: coverage(t, m, float("nan")), "voxel_size"),
        (lambda t, m: coverage(t, m, 0.001, radius_voxels=0), "radius_voxels"),
        (lambda t, m: coverage(t, m, 0.001, n_samples=0), "n_samples"),
        (lambda t, m: chamfer(t, m, n_samples=10.5), "n_samples"),
        (lambda t, m: chamfer(t, m, seed=-1), "seed"),
        (lambda t, m: fscore(t, m, 0.0), "threshold"),
        (lambda t, m: fscore(t, m, -1.0), "threshold"),
        (lambda t, m: evaluate(t, m, 0), "voxel_size"),
        (lambda t, m: evaluate(t, m, 0.001, n_samples=-5), "n_samples"),
        (lambda t, m: mean_entropy(None), "model"),
        (lambda t, m: sample_surface(t, 0), "n"),
        (lambda t, m: point_mesh_distance(np.zeros((4, 2)), m), "points"),
    ],
)
def test_bad_inputs_raise_naming_the_argument(call, name):
    truth = sphere(R, 1)
    with pytest.raises(ValueError, match=name):
        call(truth, truth)


# ----------------------------------------------------------------------------- surface buried inside the truth


def box(extents, center=(0.0, 0.0, 0.0)):
    mesh = trimesh.creation.box(extents)
    mesh.apply_translation(center)
    return mesh


def box_area(extents):
    a, b, c = extents
    return 2 * (a * b + b * c + a * c)


def test_an_enclosed_part_is_not_truth_surface():
    """A box with a second, smaller box wholly inside it (a CAD-style assembly): only the outer box can be
    seen, so the outer box alone covers all of the truth; counting the inner box would cap coverage at
    its area fraction."""
    outer_extents, inner_extents = (0.10, 0.08, 0.06), (0.04, 0.03, 0.02)
    outer = box(outer_extents)
    truth = trimesh.util.concatenate([outer, box(inner_extents, (0.01, 0.0, 0.005))])
    visible_fraction = box_area(outer_extents) / (box_area(outer_extents) + box_area(inner_extents))
    scores = evaluate(truth, outer, 0.002, n_samples=N, seed=2)
    sigma = math.sqrt(visible_fraction * (1 - visible_fraction) / N)  # binomial error of the estimate
    assert abs(scores["truth_visible"] - visible_fraction) < 4 * sigma
    assert scores["coverage"] == 1.0 and scores["recall_2mm"] == 1.0
    # every sample on the inner box is hidden, every one on the outer box visible
    points = sample_surface(truth, N, seed=2)
    on_inner = np.all(np.abs(points - (0.01, 0.0, 0.005)) <= np.asarray(inner_extents) / 2 + 1e-9, axis=1)
    np.testing.assert_array_equal(metrics.visible_from_outside(truth, points), ~on_inner)
    # the old definition: the inner box is truth surface, 2 cm and more from the outer box
    assert abs(coverage(truth, outer, 0.002, n_samples=N, seed=2, outside_only=False) - visible_fraction) < 4 * sigma
    assert metrics.evaluate(truth, outer, 0.002, n_samples=N, seed=2, outside_only=False)["truth_visible"] == 1.0


def test_faces_between_touching_parts_are_not_truth_surface():
    """An L made of two boxes that share part of a face (an unmerged mesh): the two coincident patches lie
    inside the solid. Their area is known, and a model of the outer surface covers everything else."""
    base, column = (0.12, 0.04, 0.04), (0.04, 0.04, 0.10)
    truth = trimesh.util.concatenate([box(base), box(column, (0.04, 0.0, 0.07))])
    shared = 2 * column[0] * column[1]  # the column's bottom and the base's top under it
    visible_fraction = 1 - shared / (box_area(base) + box_area(column))
    sigma = math.sqrt(visible_fraction * (1 - visible_fraction) / N)
    points = sample_surface(truth, N, seed=4)
    visible = metrics.visible_from_outside(truth, points)
    buried = (
        (np.abs(points[:, 2] - 0.02) < 1e-9)
        & (np.abs(points[:, 0] - 0.04) < 0.02 - 1e-6)
        & (np.abs(points[:, 1]) < 0.02 - 1e-6)
    )
    np.testing.assert_array_equal(visible, ~buried)
    assert abs(visible.mean() - visible_fraction) < 4 * sigma
    assert evaluate(truth, truth, 0.002, n_samples=N, seed=4)["truth_visible"] == visible.mean()


def test_outside_visibility_of_open_and_concave_surfaces():
    """Nothing is lost on surfaces a camera does see: both sides of an open hemisphere shell, and the
    inside of a deep cup, are all visible; a point sealed in a closed box is not."""
    shell = trimesh.creation.icosphere(subdivisions=3, radius=R)
    shell.update_faces(shell.triangles_center[:, 2] > 0)  # open: inside and outside both face the world
    points = sample_surface(shell, N, seed=0)
    assert metrics.visible_from_outside(shell, points).all()
    cup = trimesh.creation.annulus(r_min=0.03, r_max=0.035, height=0.1)  # a tube open at both ends
    assert metrics.visible_from_outside(cup, sample_surface(cup, N, seed=1)).all()
    closed = box((0.1, 0.1, 0.1))
    assert not metrics.visible_from_outside(closed, np.zeros((1, 3)))[0]
    assert metrics.visible_from_outside(closed, np.array([[0.0, 0.0, 0.2]]))[0]


def test_outside_visibility_rejects_bad_input():
    mesh = box((0.1, 0.1, 0.1))
    with pytest.raises(ValueError, match="points"):
        metrics.visible_from_outside(mesh, np.zeros((3, 2)))
    with pytest.raises(ValueError, match="normals"):
        metrics.visible_from_outside(mesh, np.zeros((3, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="n_directions"):
        metrics.visible_from_outside(mesh, np.zeros((3, 3)), n_directions=0)
    with pytest.raises(ValueError, match="outside_only"):
        evaluate(mesh, mesh, 0.001, outside_only="yes")
