"""nbvjax.plot: the faces drawn are the mesh's, in its colours; grasp boundaries fall between views."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pytest

from nbvjax.plot import plot_mesh, plot_view_curve
from nbvjax.surface import HOLE_SIGMA, ConfidenceMesh, empty_mesh


def _tetrahedron() -> ConfidenceMesh:
    v = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1]], np.float32)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], np.int64)
    variance = np.array([1e-8, 1e-8, HOLE_SIGMA**2, HOLE_SIGMA**2], np.float32)
    return ConfidenceMesh(v, f, np.zeros_like(v), variance)


def test_plot_mesh_draws_every_face_in_its_vertices_mean_colour():
    mesh = _tetrahedron()
    fig = plt.figure()
    ax = fig.add_subplot(projection="3d")
    plot_mesh(ax, mesh)
    (faces,) = ax.collections
    expected = mesh.colors()[mesh.faces].mean(axis=1) / 255.0
    drawn = faces.get_facecolor()[:, :3]  # matplotlib orders the faces by depth: compare as sets
    np.testing.assert_allclose(np.sort(drawn, axis=0), np.sort(expected, axis=0), atol=1e-6)
    assert len(drawn) == len(mesh.faces)
    assert ax.get_xlim() == pytest.approx((0.0, 0.1)) and ax.get_zlim() == pytest.approx((0.0, 0.1))
    plt.close(fig)


def test_plot_mesh_of_an_empty_mesh_says_so():
    fig = plt.figure()
    ax = fig.add_subplot(projection="3d")
    plot_mesh(ax, empty_mesh())
    assert not ax.collections and "empty" in ax.texts[0].get_text()
    plt.close(fig)


def test_plot_view_curve_marks_each_new_grasp_between_views():
    fig, ax = plt.subplots()
    plot_view_curve(ax, [3.0, 2.0, None, 1.0, 0.5], [0, 0, 1, 1, 2], "entropy")
    (line,) = ax.get_lines()[:1]
    np.testing.assert_array_equal(line.get_xdata(), [1, 2, 3, 4, 5])
    assert np.isnan(line.get_ydata()[2])
    boundaries = sorted(float(l.get_xdata()[0]) for l in ax.get_lines()[1:])
    assert boundaries == [2.5, 4.5]
    with pytest.raises(ValueError, match="one entry per view"):
        plot_view_curve(ax, [1.0], [0, 1], "x")
    plt.close(fig)
