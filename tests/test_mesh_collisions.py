"""URDF collision meshes become bounding primitives (issue 19: most published URDFs give meshes):
``nbvjax.kinematics.mesh_fit`` against analytic shapes (every vertex inside, volumes near the shape's own),
and ``Robot.from_urdf`` on a URDF the test writes, with origins, scale, ``package://`` paths and a missing
file."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from nbvjax.kinematics import Robot
from nbvjax.kinematics.mesh_fit import fit_box, fit_capsule, fit_primitive


def capsule_distance(points, start, end, radius):
    """Signed distance of points to the capsule (negative inside)."""
    d = end - start
    t = np.clip(((points - start) @ d) / max(float(d @ d), 1e-18), 0.0, 1.0)
    return np.linalg.norm(points - (start + t[:, None] * d), axis=1) - radius


def inside_box(points, T, half, tol=1e-9):
    local = (points - T[:3, 3]) @ T[:3, :3]
    return np.all(np.abs(local) <= half + tol, axis=1)


def test_a_cylinder_mesh_fits_a_capsule_that_holds_it_and_is_nearly_as_small():
    rng = np.random.default_rng(0)
    mesh = trimesh.creation.cylinder(radius=0.04, height=0.3, sections=64)
    R = trimesh.transformations.random_rotation_matrix(rng.uniform(size=3))
    mesh.apply_transform(R)
    mesh.apply_translation([0.1, -0.2, 0.3])
    start, end, radius = fit_capsule(mesh.vertices)
    assert np.all(capsule_distance(mesh.vertices, start, end, radius) <= 1e-9)
    assert radius == pytest.approx(0.04, rel=1e-3)
    axis = R[:3, 2]
    assert abs(abs(float((end - start) @ axis)) - np.linalg.norm(end - start)) < 1e-6  # along the cylinder
    # the ends: the caps hold the rims, so the segment is shorter than the cylinder by less than 2 r
    length = float(np.linalg.norm(end - start))
    assert 0.3 - 2 * 0.04 - 1e-6 <= length <= 0.3
    kind, _ = fit_primitive(mesh.vertices)
    assert kind == "capsule"


def test_a_box_mesh_fits_its_own_box_and_a_small_blob_a_sphere():
    mesh = trimesh.creation.box(extents=(0.02, 0.1, 0.05))
    mesh.apply_transform(trimesh.transformations.rotation_matrix(0.7, [1, 1, 0]))
    T, half = fit_box(mesh.vertices)
    assert np.all(inside_box(mesh.vertices, T, half, tol=1e-7))
    np.testing.assert_allclose(np.sort(half), [0.01, 0.025, 0.05], atol=1e-6)
    kind, (_, fitted) = fit_primitive(mesh.vertices)
    assert kind == "box" and np.prod(2 * fitted) == pytest.approx(0.02 * 0.1 * 0.05, rel=1e-4)
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.03)
    start, end, radius = fit_capsule(sphere.vertices)
    assert np.all(capsule_distance(sphere.vertices, start, end, radius) <= 1e-9)
    assert np.linalg.norm(end - start) < 0.01 and radius == pytest.approx(0.03, abs=2e-3)


def write_urdf(folder, collision: str) -> str:
    urdf = folder / "robot.urdf"
    urdf.write_text(
        '<robot name="r"><link name="base"/>'
        f'<link name="arm"><collision><origin xyz="0 0 0.2" rpy="0 1.5707963 0"/><geometry>{collision}</geometry>'
        "</collision></link>"
        '<joint name="j" type="revolute"><parent link="base"/><child link="arm"/><axis xyz="0 0 1"/>'
        '<limit lower="-1" upper="1" velocity="1" effort="1"/></joint></robot>'
    )
    return str(urdf)


def test_from_urdf_fits_mesh_collisions_with_origin_scale_and_package_paths(tmp_path):
    package = tmp_path / "my_robot"
    (package / "meshes").mkdir(parents=True)
    (package / "urdf").mkdir()
    trimesh.creation.cylinder(radius=0.5, height=3.0, sections=48).export(package / "meshes" / "arm.stl")
    path = write_urdf(package / "urdf", '<mesh filename="package://my_robot/meshes/arm.stl" scale="0.1 0.1 0.1"/>')
    robot = Robot.from_urdf(path)
    assert [robot.link_names[k] for k in robot.capsule_link] == ["arm"] and not robot.box_link
    start, end = np.asarray(robot.capsule_start[0], np.float64), np.asarray(robot.capsule_end[0], np.float64)
    assert float(robot.capsule_radius[0]) == pytest.approx(0.05, rel=2e-3)
    # the cylinder (0.3 m long after scaling) lies along the link's x after the origin's pitch, centred at z = 0.2
    np.testing.assert_allclose(0.5 * (start + end), [0, 0, 0.2], atol=1e-4)
    assert abs(end[0] - start[0]) == pytest.approx(np.linalg.norm(end - start), rel=1e-4)
    # the same file named relative to the URDF
    relative = write_urdf(tmp_path, '<mesh filename="my_robot/meshes/arm.stl" scale="0.1 0.1 0.1"/>')
    np.testing.assert_allclose(Robot.from_urdf(relative).capsule_radius, robot.capsule_radius)


def test_a_missing_collision_mesh_is_an_error_naming_the_link_unless_meshes_are_left_out(tmp_path):
    path = write_urdf(tmp_path, '<mesh filename="package://nowhere/arm.stl"/>')
    with pytest.raises(ValueError, match=r"link 'arm': collision mesh 'package://nowhere/arm.stl' not found"):
        Robot.from_urdf(path)
    robot = Robot.from_urdf(path, collision_meshes=False)
    assert robot.num_joints == 1 and not robot.capsule_link and not robot.box_link
