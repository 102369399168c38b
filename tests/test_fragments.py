"""Aligning a fragment's surface to a reference volume (``nbvjax.tracking.fragments``), against analytic
geometry: a box's exact signed distance as the reference, points sampled on the box moved by a known
motion."""

import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest
import trimesh

from nbvjax.sim.truth import rotation_angle_deg
from nbvjax.tracking.fragments import align_to_volume
from nbvjax.volume import Volume

VOXEL = 0.002
TRUNCATION = 4 * VOXEL


def _reference(sdf_of, lower=(-0.07, -0.07, -0.07), shape=(70, 70, 70)) -> Volume:
    """A volume holding the exact truncated signed distance ``sdf_of`` (positive outside), all observed."""
    lower = np.asarray(lower, np.float32)
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1)
    centres = lower + (idx + 0.5) * VOXEL
    sdf = np.clip(sdf_of(centres.reshape(-1, 3)).reshape(shape), -TRUNCATION, TRUNCATION)
    return Volume(
        lower=jnp.asarray(lower),
        sdf=jnp.asarray(sdf, jnp.float32),
        weight=jnp.ones(shape, jnp.float32),
        empty=jnp.zeros(shape, bool),
        voxel_size=VOXEL,
        truncation=TRUNCATION,
    )


def _box_sdf(half):
    half = np.asarray(half)

    def sdf(p):
        q = np.abs(p) - half
        return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(np.max(q, axis=1), 0)

    return sdf


def _moved(points, T):
    return points @ T[:3, :3].T + T[:3, 3]


def test_a_box_fragment_moved_by_a_known_motion_is_put_back():
    half = (0.04, 0.03, 0.02)
    reference = _reference(_box_sdf(half))
    points = trimesh.creation.box(extents=2 * np.asarray(half)).sample(6000, seed=1)
    wrong = jaxlie.SE3.exp(jnp.array([0.003, -0.002, 0.004, 0.02, -0.015, 0.03])).as_matrix()
    result = align_to_volume(reference, _moved(points, np.asarray(wrong, np.float64)))
    assert result.converged
    residual = result.T @ np.asarray(wrong, np.float64)  # the motion left over: identity when put back
    moved = _moved(points, residual) - points
    assert np.max(np.linalg.norm(moved, axis=1)) < 2e-4
    assert rotation_angle_deg(residual[:3, :3]) < 0.1
    assert result.residual < 5e-4


def test_a_sphere_does_not_say_how_it_turned():
    reference = _reference(lambda p: np.linalg.norm(p, axis=1) - 0.04)
    points = trimesh.creation.icosphere(subdivisions=4, radius=0.04).sample(4000, seed=2)
    turn = jaxlie.SE3.exp(jnp.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.1])).as_matrix()
    result = align_to_volume(reference, _moved(points, np.asarray(turn, np.float64)))
    assert result.condition < 1e-3
    assert not result.converged


def test_points_far_from_anything_observed_do_not_converge():
    reference = _reference(_box_sdf((0.02, 0.02, 0.02)))
    points = np.random.default_rng(0).uniform(0.05, 0.06, (1000, 3))
    result = align_to_volume(reference, points)
    assert result.inliers == 0
    assert not result.converged
    np.testing.assert_allclose(result.T, np.eye(4), atol=1e-6)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(points=np.zeros((4, 2))), "points must be"),
        (dict(points=np.zeros((4, 3)), prior_sigma=(0.0, 1.0)), "prior_sigma"),
        (dict(points=np.zeros((4, 3)), valid=np.ones(3, bool)), "valid"),
        (dict(points=np.zeros((4, 3)), huber=0.01, gate=0.005), "huber"),
    ],
)
def test_bad_input_names_the_argument(kwargs, message):
    reference = _reference(_box_sdf((0.02, 0.02, 0.02)), shape=(8, 8, 8))
    with pytest.raises(ValueError, match=message):
        align_to_volume(reference, **kwargs)
