"""nbvjax.components against analytic truth: a 10 cm box with spheres beside it, at known surface gaps.

The parts are trimesh primitives joined into one ConfidenceMesh (object frame, metres): observed parts get a
confident variance, hole-filled ones the hole-fill variance. Gaps are distances between the primitives'
surfaces; the spheres' vertices lie on the sphere, so the mesh's gap exceeds the analytic one by at most the
sagitta of its faces (well under 0.5 mm here).
"""

import json

import numpy as np
import pytest
import trimesh

from nbvjax.components import DEFAULT_GAP_VOXELS, object_only, split_components
from nbvjax.surface import HOLE_SIGMA, ConfidenceMesh, empty_mesh

HALF = 0.05  # the box: 10 cm cube centred at the origin
R = 0.02  # sphere radius
OBSERVED, HOLE = 1e-6, HOLE_SIGMA**2  # variances (m^2)
GAP_TOL = 5e-4
F32 = 1e-6  # float32 vertices: a gap can read a micrometre short


def close_above(gap: float, truth: float) -> bool:
    """The mesh's gap is the analytic one, up to float32 below and the spheres' sagitta above."""
    return truth - F32 <= gap <= truth + GAP_TOL


def box() -> trimesh.Trimesh:
    return trimesh.creation.box((2 * HALF,) * 3)


def sphere(gap: float, radius: float = R, offset=(0.01, 0.02)) -> trimesh.Trimesh:
    """A sphere beside the box's +x face, its surface ``gap`` from the face (offset in y, z so that the
    closest box point is inside a face, far from the box's vertices)."""
    s = trimesh.creation.icosphere(subdivisions=3, radius=radius)
    s.apply_translation((HALF + gap + radius, *offset))
    return s


def model(*parts: tuple[trimesh.Trimesh, float]) -> ConfidenceMesh:
    """One ConfidenceMesh of ``(trimesh, variance)`` parts, vertices in their order."""
    joined = trimesh.util.concatenate([m for m, _ in parts])
    assert isinstance(joined, trimesh.Trimesh)
    return ConfidenceMesh(
        vertices=np.asarray(joined.vertices, np.float32),
        faces=np.asarray(joined.faces, np.int64),
        normals=np.asarray(joined.vertex_normals, np.float32),
        variance=np.concatenate([np.full(len(m.vertices), v, np.float32) for m, v in parts]),
    )


def test_a_box_alone_is_the_object():
    mesh = model((box(), OBSERVED))
    parts = split_components(mesh, 0.004)
    assert parts.components == 1 and parts.stray == () and parts.hole_filled == ()
    np.testing.assert_array_equal(parts.object_mesh.faces, mesh.faces)
    np.testing.assert_array_equal(parts.object_mesh.vertices, mesh.vertices)
    assert parts.summary() == {"stray_components": 0, "stray_vertices": 0, "hole_filled_islands": 0}


@pytest.mark.parametrize("sphere_first", [False, True])
def test_a_sphere_10cm_from_the_box_is_stray(sphere_first):
    b, s = box(), sphere(0.10)
    parts_in = [(b, OBSERVED), (s, OBSERVED)]
    mesh = model(*(parts_in[::-1] if sphere_first else parts_in))
    parts = split_components(mesh, 0.004)
    assert parts.components == 2 and len(parts.stray) == 1 and parts.hole_filled == ()
    np.testing.assert_allclose(parts.object_mesh.vertices, np.float32(b.vertices))  # the box, its vertices in order
    assert parts.object_mesh.area == pytest.approx(6 * (2 * HALF) ** 2, rel=1e-5)
    stray = parts.stray[0]
    assert stray.vertices == len(s.vertices) == parts.stray_vertices
    assert close_above(stray.gap, 0.10)  # surface to surface, not vertex to vertex (that is ~11 cm)
    assert stray.observed_area == pytest.approx(s.area, rel=1e-5) and stray.area == pytest.approx(s.area, rel=1e-5)
    np.testing.assert_allclose(stray.centroid, s.center_mass, atol=1e-4)
    assert len(stray.vertex_indices) == stray.vertices
    np.testing.assert_allclose(mesh.vertices[stray.vertex_indices], np.float32(s.vertices))
    assert parts.summary() == {"stray_components": 1, "stray_vertices": len(s.vertices), "hole_filled_islands": 0}
    np.testing.assert_array_equal(object_only(mesh, 0.004).vertices, parts.object_mesh.vertices)


def test_the_gap_to_a_large_face_is_measured_from_the_object_side():
    """A thin plate (8 vertices, large faces) 3 cm above a finely meshed ball: the closest points are a ball
    vertex and the inside of a plate face, and every vertex pair is farther."""
    ball = trimesh.creation.icosphere(subdivisions=4, radius=0.05)
    plate = trimesh.creation.box((0.1, 0.1, 0.002))
    plate.apply_translation((0.0, 0.0, 0.05 + 0.03 + 0.001))
    parts = split_components(model((ball, OBSERVED), (plate, OBSERVED)), 0.004)
    assert len(parts.stray) == 1 and parts.stray[0].vertices == 8
    assert close_above(parts.stray[0].gap, 0.03)


def test_a_touching_sphere_is_part_of_the_object():
    mesh = model((box(), OBSERVED), (sphere(0.0), OBSERVED))
    parts = split_components(mesh, 0.004)
    assert parts.components == 2 and parts.stray == () and parts.hole_filled == ()
    assert len(parts.object_mesh.vertices) == len(mesh.vertices)


@pytest.mark.parametrize(("voxel", "stray"), [(0.004, False), (0.002, True)])
def test_the_default_gap_is_a_few_voxels(voxel, stray):
    """A sphere 1 cm off: within 3 voxels of 4 mm (12 mm) it joins the object, beyond 3 of 2 mm (6 mm) not."""
    assert DEFAULT_GAP_VOXELS == 3.0
    parts = split_components(model((box(), OBSERVED), (sphere(0.01), OBSERVED)), voxel)
    assert parts.min_gap == pytest.approx(3 * voxel)
    assert len(parts.stray) == int(stray)
    if stray:
        assert close_above(parts.stray[0].gap, 0.01)


def test_min_gap_and_a_chain_of_near_components():
    """Components join the object one after the other: a sphere 1 cm off, a second 1 cm beyond it."""
    first = sphere(0.01)
    second = sphere(0.01 + 2 * R + 0.01)
    mesh = model((box(), OBSERVED), (first, OBSERVED), (second, OBSERVED))
    assert split_components(mesh, 0.004, min_gap=0.015).stray == ()
    parts = split_components(mesh, 0.004, min_gap=0.005)
    assert [c.vertices for c in parts.stray] == [len(first.vertices)] * 2
    assert sorted(round(c.gap, 3) for c in parts.stray) == [0.01, 0.06]  # the second sphere: 6 cm from the box
    assert split_components(mesh, 0.004, min_gap=0.2).stray == ()


def test_hole_filled_islands_are_listed_apart():
    b, far, near = box(), sphere(0.10), sphere(0.0, offset=(0.0, -0.03))
    mesh = model((b, OBSERVED), (far, HOLE), (near, HOLE))
    parts = split_components(mesh, 0.004)
    assert parts.stray == () and len(parts.hole_filled) == 2
    assert all(c.observed_area == 0.0 and c.vertices == len(far.vertices) for c in parts.hole_filled)
    assert sorted(round(c.gap, 3) for c in parts.hole_filled) == [0.0, 0.1]
    np.testing.assert_allclose(parts.object_mesh.vertices, np.float32(b.vertices))
    assert parts.summary()["hole_filled_islands"] == 2 and parts.stray_vertices == 0


def test_the_object_holds_the_most_observed_area():
    """A box seen on one vertex only (observed area 1/3 of its faces at that vertex) against a small sphere
    seen whole: the sphere is the object, the box stray; a box never seen at all is an island."""
    b, s = box(), sphere(0.10, radius=0.03)
    partly = np.full(len(b.vertices), HOLE, np.float32)
    partly[0] = OBSERVED
    joined = model((b, HOLE), (s, OBSERVED))
    mesh = ConfidenceMesh(
        joined.vertices, joined.faces, joined.normals, np.concatenate([partly, joined.variance[len(b.vertices) :]])
    )
    at_vertex = [f for f in b.faces if 0 in f]
    expected = sum(trimesh.triangles.area(b.vertices[np.asarray(at_vertex)])) / 3
    parts = split_components(mesh, 0.004)
    assert expected < s.area
    np.testing.assert_allclose(parts.object_mesh.vertices, np.float32(s.vertices))
    assert len(parts.stray) == 1 and parts.stray[0].observed_area == pytest.approx(expected, rel=1e-5)
    parts = split_components(joined, 0.004)
    assert parts.stray == () and len(parts.hole_filled) == 1 and parts.hole_filled[0].vertices == 8


def test_nothing_observed_and_empty_meshes():
    parts = split_components(model((box(), HOLE)), 0.004)
    assert parts.object_mesh.is_empty and len(parts.hole_filled) == 1 and parts.hole_filled[0].gap == np.inf
    parts = split_components(empty_mesh(), 0.004)
    assert parts.object_mesh.is_empty and parts.components == 0 and parts.summary()["stray_components"] == 0


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        (dict(mesh=box()), "mesh"),
        (dict(voxel_size=0.0), "voxel_size"),
        (dict(voxel_size=-0.004), "voxel_size"),
        (dict(voxel_size=float("nan")), "voxel_size"),
        (dict(voxel_size="4 mm"), "voxel_size"),
        (dict(min_gap=-0.01), "min_gap"),
        (dict(min_gap=float("inf")), "min_gap"),
    ],
)
def test_bad_input_names_the_argument(kwargs, name):
    args = dict(mesh=model((box(), OBSERVED)), voxel_size=0.004) | kwargs
    min_gap = args.pop("min_gap", None)
    with pytest.raises(ValueError, match=name):
        split_components(args["mesh"], args["voxel_size"], min_gap=min_gap)


def test_faces_that_index_no_vertex_are_refused():
    mesh = model((box(), OBSERVED))
    bad = ConfidenceMesh(mesh.vertices, mesh.faces + 1, mesh.normals, mesh.variance)
    with pytest.raises(ValueError, match="mesh.faces"):
        split_components(bad, 0.004)


def test_the_run_directory_holds_the_object_mesh_and_the_stray_figures(tmp_path):
    from nbvjax.report import write_run
    from nbvjax.rundir import STRAY_KEYS, SUMMARY_KEYS, load_run
    from nbvjax.scan import ScanConfig
    from nbvjax.scan.state import ScanState
    from nbvjax.volume import Volume

    b, s, island = box(), sphere(0.10), sphere(0.10, offset=(0.0, -0.06))
    mesh = model((b, OBSERVED), (s, OBSERVED), (island, HOLE))
    state = ScanState(config=ScanConfig(), object_name="box")
    state.volume = Volume.create((-0.1, -0.1, -0.1), (0.3, 0.1, 0.1), 0.004)
    out = tmp_path / "run"
    write_run(out, state, [], mesh=mesh, split=True)
    summary = json.loads((out / "summary.json").read_text())
    assert set(SUMMARY_KEYS) <= set(summary)
    assert {k: summary[k] for k in STRAY_KEYS} == {
        "stray_components": 1,
        "stray_vertices": len(s.vertices),
        "hole_filled_islands": 1,
    }
    run = load_run(out)
    assert len(run.final_mesh().vertices) == len(mesh.vertices)  # mesh.ply keeps everything
    assert run.has_object_mesh
    np.testing.assert_allclose(run.object_mesh().vertices, np.float32(b.vertices))
    write_run(out, state, [])  # a step without a new mesh keeps the figures of the mesh.ply there
    assert json.loads((out / "summary.json").read_text())["stray_vertices"] == len(s.vertices)
    write_run(out, state, [], mesh=mesh)  # a view's checkpoint (no plots) does not split: nothing stale is left
    assert not load_run(out).has_object_mesh
    assert json.loads((out / "summary.json").read_text())["stray_vertices"] is None
    write_run(out, state, [], mesh=mesh, plots=True)  # the final write splits
    assert load_run(out).has_object_mesh
