"""Bad input to the simulator gives clear ValueErrors naming the problem."""

import numpy as np
import pytest
import trimesh

from nbvjax.sim import MAX_HELD_RADIUS, PROCEDURAL, bounding_radius, load_mesh, make_object, make_scene, render


def test_missing_and_unreadable_files(tmp_path):
    with pytest.raises(ValueError, match="not a readable file"):
        load_mesh(tmp_path / "nope.stl")
    bad = tmp_path / "bad.stl"
    bad.write_bytes(b"\x00garbage" * 3)
    with pytest.raises(ValueError, match="bad.stl"):
        load_mesh(bad)


def test_empty_mesh_file(tmp_path):
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing here\n")
    with pytest.raises(ValueError, match="empty|no triangle mesh"):
        load_mesh(empty)
    with pytest.raises(ValueError, match="empty"):
        make_object(trimesh.Trimesh())


def test_non_finite_vertices(tmp_path):
    mesh = trimesh.creation.box()
    vertices = np.asarray(mesh.vertices).copy()
    vertices[0, 1] = np.nan
    broken = trimesh.Trimesh(vertices, mesh.faces, process=False)
    with pytest.raises(ValueError, match="non-finite"):
        make_object(broken)
    path = tmp_path / "nan.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 nan 0\nf 1 2 3\n")
    with pytest.raises(ValueError, match="non-finite|could not be read"):
        load_mesh(path)


def test_object_too_large_to_hold():
    big = trimesh.creation.box(extents=[0.5, 0.4, 0.3])
    assert bounding_radius(big) > MAX_HELD_RADIUS
    with pytest.raises(ValueError, match="too large to be held"):
        make_scene(big, np.eye(4), T_world_hand=np.eye(4), T_hand_obj=np.eye(4))
    # The same object may still rest on the table.
    make_scene(big, np.eye(4))


def test_bad_poses_names_and_arguments():
    with pytest.raises(ValueError, match="T_world_cam"):
        make_scene("box", np.diag([1.0, 1.0, -1.0, 1.0]))
    with pytest.raises(ValueError, match="T_hand_obj"):
        make_scene("box", np.eye(4), T_world_hand=np.eye(4), T_hand_obj=np.full((4, 4), np.nan))
    with pytest.raises(ValueError, match="both"):
        make_scene("box", np.eye(4), T_hand_obj=np.eye(4))
    with pytest.raises(ValueError, match="object must be one of"):
        make_object(42)
    with pytest.raises(ValueError, match="scene"):
        render("not a scene")  # pyright: ignore[reportArgumentType]  (the wrong type is the point)
    with pytest.raises(ValueError, match="rng"):
        render(make_scene("box", np.eye(4)), rng="seed")


@pytest.mark.parametrize("name", sorted(PROCEDURAL))
def test_procedural_objects_are_valid_and_holdable(name):
    mesh = make_object(name)
    assert len(mesh.faces) > 0 and np.all(np.isfinite(mesh.vertices))
    assert abs(mesh.bounds[0, 2]) < 1e-9  # base at z = 0
    assert bounding_radius(mesh) <= MAX_HELD_RADIUS
