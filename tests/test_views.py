"""Candidate directions, the t_theta filter, rolls and candidate poses."""

import math

import numpy as np
import pytest

from nbvjax.views import (
    angular_filter,
    candidate_poses,
    fibonacci_directions,
    fibonacci_lattice,
    rolls,
    viewing_directions,
)


def test_fibonacci_directions_are_unit_and_spread():
    d = np.asarray(fibonacci_directions(200))
    assert d.shape == (200, 3) and np.allclose(np.linalg.norm(d, axis=1), 1, atol=1e-6)
    assert np.linalg.norm(d.mean(axis=0)) < 0.02  # balanced over the sphere
    cos = d @ d.T - 2 * np.eye(200)
    assert np.degrees(np.arccos(cos.max(axis=1))).max() < 20  # every direction has a near neighbour
    assert fibonacci_directions(0).shape == (0, 3)


@pytest.mark.parametrize("n", [1, 7, 64, 301])
def test_fibonacci_lattice_orientations_are_mirror_images(n):
    """The view lattice (from the north pole) is the grasp lattice (from the south pole) turned half about
    x, up to rounding; the view directions are the north lattice in float32; z_max caps the south one."""
    north, south = fibonacci_lattice(n), fibonacci_lattice(n, start="south")
    assert north.dtype == south.dtype == np.float64
    np.testing.assert_allclose(north, south * [1.0, -1.0, -1.0], atol=1e-9)
    np.testing.assert_array_equal(np.asarray(fibonacci_directions(n)), north.astype(np.float32))
    capped = fibonacci_lattice(n, 0.3, start="south")
    assert np.allclose(np.linalg.norm(capped, axis=1), 1.0) and capped[:, 2].max() <= 0.3
    assert np.all(np.diff(capped[:, 2]) > 0) and np.all(np.diff(north[:, 2]) < 0)
    with pytest.raises(ValueError, match="start"):
        fibonacci_lattice(n, start="east")
    with pytest.raises(ValueError, match="z_max"):
        fibonacci_lattice(n, -1.0)


def test_angular_filter_threshold():
    d = np.array(
        [
            [0, 0, 1.0],
            [np.sin(math.radians(9)), 0, np.cos(math.radians(9))],
            [np.sin(math.radians(11)), 0, np.cos(math.radians(11))],
            [0, 0, -1.0],
        ]
    )
    keep = np.asarray(angular_filter(d, np.array([[0, 0, 2.0]]), math.radians(10)))
    assert keep.tolist() == [False, False, True, True]
    assert np.asarray(angular_filter(d, np.zeros((0, 3)))).all()


def test_candidate_poses_look_at_the_center():
    center = np.array([0.1, -0.2, 0.3])
    T = candidate_poses(fibonacci_directions(5), rolls(3), [0.7, 0.9], center)
    M = np.asarray(T.as_matrix())
    assert M.shape == (5, 3, 2, 4, 4)
    z = M[..., :3, 2]
    cam = M[..., :3, 3]
    along = np.einsum("...i,...i->...", center - cam, z)
    assert np.allclose(along, np.array([0.7, 0.9])[None, None, :], atol=1e-5)
    assert np.allclose(np.linalg.norm(center - cam, axis=-1), along, atol=1e-5)  # centre on the optical axis
    assert np.allclose(np.asarray(viewing_directions(T.as_matrix().reshape(-1, 4, 4))), z.reshape(-1, 3), atol=1e-6)


def test_bad_inputs():
    with pytest.raises(ValueError):
        rolls(0)
    with pytest.raises(ValueError):
        angular_filter(np.zeros((2, 2)), np.zeros((0, 3)))
