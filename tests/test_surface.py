import numpy as np
import open3d as o3d
import pytest
import trimesh
from analytic import look_at_matrix, sphere_depth

from nbvjax import DepthSensor, Volume, extract_mesh, integrate
from nbvjax.surface import GREY, HOLE_SIGMA, RED, ConfidenceMesh

SENSOR = DepthSensor.primesense()


@pytest.fixture(scope="module")
def one_view_mesh():
    T = look_at_matrix([0, 0, -0.7], [0, 0, 0])
    vol = Volume.create([-0.1] * 3, [0.1] * 3, 0.005)
    vol = integrate(
        vol, sphere_depth(T, np.zeros(3), 0.05, SENSOR.intrinsics, room_radius=2.0).astype(np.float32), T, SENSOR
    )
    return extract_mesh(vol)


def test_entropy_is_gaussian_entropy(one_view_mesh):
    m = one_view_mesh
    np.testing.assert_allclose(m.entropy, 0.5 * np.log(2 * np.pi * np.e * m.variance), rtol=1e-6)
    hole = m.hole_filled
    np.testing.assert_allclose(m.entropy[hole], 0.5 * np.log(2 * np.pi * np.e * HOLE_SIGMA**2), rtol=1e-5)


def test_colours_grey_to_red(one_view_mesh):
    m = one_view_mesh
    colours = m.colors()
    assert np.all(colours[m.hole_filled] == RED)
    confident = np.sqrt(m.variance) <= 0.0005
    fake = ConfidenceMesh(
        m.vertices[:3], m.faces[:0], m.normals[:3], np.array([1e-8, 0.01**2, HOLE_SIGMA**2], np.float32)
    )
    c = fake.colors()
    assert np.all(c[0] == GREY) and np.all(c[2] == RED)
    assert np.all(c[1] != GREY) and np.all(c[1] != RED)  # a shade between
    assert c[1][0] > c[1][1]  # reddish
    tm = m.to_trimesh()
    np.testing.assert_array_equal(tm.visual.vertex_colors[:, :3], colours)
    assert not confident[m.hole_filled].any()


def test_ply_keeps_variance_and_reads_in_open3d_and_trimesh(one_view_mesh, tmp_path):
    m = one_view_mesh
    path = tmp_path / "mesh.ply"
    m.save_ply(path)
    back = ConfidenceMesh.load_ply(path)
    np.testing.assert_array_equal(back.variance, m.variance)
    np.testing.assert_array_equal(back.vertices, m.vertices)
    np.testing.assert_array_equal(back.faces, m.faces)
    tm = trimesh.load(path, process=False)
    assert len(tm.vertices) == len(m.vertices)
    o3 = o3d.io.read_triangle_mesh(str(path))
    assert len(o3.vertices) == len(m.vertices) and len(o3.triangles) == len(m.faces)
    np.testing.assert_allclose(np.asarray(o3.vertices), m.vertices, atol=1e-6)
    # Open3D's mesh readers drop custom properties; its tensor point-cloud reader keeps them.
    points = o3d.t.io.read_point_cloud(str(path))
    np.testing.assert_array_equal(points.point["variance"].numpy().ravel(), m.variance)


def test_empty_mesh_saves_a_valid_empty_ply_and_reads_back_empty(tmp_path):
    """An empty model is an answer: zero vertices, zero faces, the same properties; peers read it too."""
    path = tmp_path / "empty.ply"
    empty = extract_mesh(Volume.create([-0.1] * 3, [0.1] * 3, 0.01))  # nothing observed
    assert empty.is_empty
    empty.save_ply(path)
    back = ConfidenceMesh.load_ply(path)
    assert back.is_empty and back.vertices.shape == (0, 3) and back.faces.shape == (0, 3)
    assert back.normals.shape == (0, 3) and back.variance.shape == (0,) and back.area == 0.0
    o3 = o3d.io.read_triangle_mesh(str(path))
    assert len(o3.vertices) == 0 and len(o3.triangles) == 0
    header = path.read_bytes()
    assert b"element vertex 0" in header and b"element face 0" in header and b"property float variance" in header
    assert len(trimesh.load(path, process=False, force="mesh").vertices) == 0


def test_an_empty_ply_without_variance_is_still_an_error(tmp_path):
    path = tmp_path / "plain_empty.ply"
    path.write_bytes(
        b"ply\nformat binary_little_endian 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
        b"property float z\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n"
    )
    with pytest.raises(ValueError, match="variance"):
        ConfidenceMesh.load_ply(path)


def test_load_ply_without_variance_is_an_error(tmp_path):
    path = tmp_path / "plain.ply"
    trimesh.creation.box().export(path)
    with pytest.raises(ValueError, match="variance"):
        ConfidenceMesh.load_ply(path)


def test_fill_holes_false_meshes_only_observed_cells(one_view_mesh):
    T = look_at_matrix([0, 0, -0.7], [0, 0, 0])
    vol = Volume.create([-0.1] * 3, [0.1] * 3, 0.005)
    vol = integrate(
        vol, sphere_depth(T, np.zeros(3), 0.05, SENSOR.intrinsics, room_radius=2.0).astype(np.float32), T, SENSOR
    )
    plain = extract_mesh(vol, fill_holes=False)
    assert len(plain.vertices) > 100
    assert not plain.hole_filled.any()
    assert plain.vertices[:, 2].max() < 0.0  # only the seen front half
    np.testing.assert_allclose(np.linalg.norm(plain.vertices, axis=1), 0.05, atol=0.002)


def test_area_matches_trimesh(one_view_mesh):
    tm = trimesh.Trimesh(one_view_mesh.vertices, one_view_mesh.faces, process=False)
    assert one_view_mesh.area == pytest.approx(tm.area, rel=1e-6)
    assert one_view_mesh.area > 0


def test_vertex_variance_is_interpolated_precision_and_holes_do_not_leak():
    """A vertex's variance is 1 / (trilinear interpolation of 1/sigma^2) over its cell's voxels (checked
    against a float64 loop), so observed surface beside hole-fill voxels stays near its measured
    confidence: at most (largest observed corner variance) / (observed corners' interpolation weight).
    Interpolating sigma^2 itself breaks that bound wherever a hole corner has even 1 % of the weight."""
    from nbvjax.surface import voxel_variance

    T = look_at_matrix([0, 0, -0.7], [0, 0, 0])
    vol = Volume.create([-0.1] * 3, [0.1] * 3, 0.005)
    vol = integrate(
        vol, sphere_depth(T, np.zeros(3), 0.05, SENSOR.intrinsics, room_radius=2.0).astype(np.float32), T, SENSOR
    )
    mesh = extract_mesh(vol)
    V = np.pad(np.asarray(voxel_variance(vol), np.float64), 1, constant_values=HOLE_SIGMA**2)
    p = (
        (mesh.vertices.astype(np.float64) - np.asarray(vol.lower, np.float64)) / vol.voxel_size - 0.5 + 1.0
    )  # padded index coords
    hole = HOLE_SIGMA**2 * (1 - 1e-4)
    boundary = 0
    for vertex, variance in zip(p, mesh.variance):
        i = np.clip(np.floor(vertex).astype(int), 0, np.array(V.shape) - 2)
        f = vertex - i
        w = np.einsum("i,j,k->ijk", [1 - f[0], f[0]], [1 - f[1], f[1]], [1 - f[2], f[2]])
        corners = V[i[0] : i[0] + 2, i[1] : i[1] + 2, i[2] : i[2] + 2]
        assert variance == pytest.approx(1.0 / np.sum(w / corners), rel=1e-4)
        observed = corners < hole
        if observed.any() and (~observed & (w > 1e-3)).any():
            boundary += 1
            assert variance <= corners[observed].max() / w[observed].sum() * (1 + 1e-4)
    assert boundary > 20  # the rim of the observed cap meets the hole-filled back
