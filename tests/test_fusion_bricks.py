"""The brick-sparse fusion path gives the dense path's result (it only skips provably idle bricks)."""

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest
from analytic import fibonacci_directions, look_at_matrix, sphere_depth

from nbvjax import DepthSensor, Volume, _fusion
from nbvjax.volume import pixel_data

SENSOR = DepthSensor.primesense()


def frame(direction, distance, holes_seed=None):
    T = look_at_matrix(-distance * np.asarray(direction), np.zeros(3))
    depth = sphere_depth(T, np.array([0.01, -0.02, 0.0]), 0.05, SENSOR.intrinsics, room_radius=1.5).astype(np.float32)
    if holes_seed is not None:  # dropouts, like a real sensor's
        rng = np.random.default_rng(holes_seed)
        depth[rng.random(depth.shape) < 0.05] = 0.0
        depth[200:260, 300:340] = 0.0
    return depth, T.astype(np.float32)


def tables_for(depth, T, vol, carve_only_rows=None):
    Tj = jaxlie.SE3.from_matrix(jnp.asarray(T))
    depth, valid, variance, near = pixel_data(SENSOR, jnp.asarray(depth), Tj, None, 0.0)
    if carve_only_rows is not None:
        near = near.at[carve_only_rows].set(valid[carve_only_rows])
    behind = _fusion.behind_band(variance, vol.voxel_size, vol.truncation)
    return Tj, _fusion.FrameTables.from_pixels(depth, valid, variance, near, behind)


# one chunk holds all active bricks (only with -m slow); a ragged last chunk (also the default suite)
@pytest.mark.parametrize("chunk", [pytest.param(512, marks=pytest.mark.slow), 7])
def test_brick_sparse_equals_dense(chunk):
    vol = Volume.create([-0.096] * 3, [0.096] * 3, 0.003)  # 64^3: 8^3 bricks
    assert _fusion.brick_sparse_supported(vol.shape)
    dense = jax.jit(lambda v, T, t: _fusion.fuse_dense(v, SENSOR.intrinsics, T, t))
    sparse = jax.jit(lambda v, T, t: _fusion.fuse_bricks(v, SENSOR.intrinsics, T, t, chunk))
    cases = [
        (fibonacci_directions(5)[0], 0.6, None, None),
        (fibonacci_directions(5)[1], 0.35, 3, None),  # close: bricks behind the camera plane
        (fibonacci_directions(5)[2], 0.7, 4, slice(100, 300)),  # with carve-only measurements
        (fibonacci_directions(5)[3], 1.2, None, None),
    ]
    for direction, distance, seed, rows in cases:
        depth, T = frame(direction, distance, seed)
        Tj, tables = tables_for(depth, T, vol, rows)
        a = dense(vol, Tj, tables)
        b = sparse(vol, Tj, tables)
        np.testing.assert_allclose(np.asarray(b[0]), np.asarray(a[0]), atol=1e-7)
        np.testing.assert_allclose(np.asarray(b[1]), np.asarray(a[1]), rtol=1e-6)
        np.testing.assert_array_equal(np.asarray(b[2]), np.asarray(a[2]))
        vol = Volume(vol.lower, a[0], a[1], a[2], vol.voxel_size, vol.truncation)
    assert np.asarray(vol.observed).sum() > 1000 and np.asarray(vol.empty).sum() > 1000


@pytest.mark.slow
def test_classification_is_conservative_and_useful():
    vol = Volume.create([-0.096] * 3, [0.096] * 3, 0.003)
    depth, T = frame(fibonacci_directions(5)[0], 0.6)
    Tj, tables = tables_for(depth, T, vol)
    carve, untouched = _fusion.classify_bricks(vol, SENSOR.intrinsics, Tj, tables)
    assert not np.any(np.asarray(carve) & np.asarray(untouched))
    # Most bricks of an object-scale scene need no per-voxel work.
    assert np.mean(np.asarray(carve) | np.asarray(untouched)) > 0.5
    _sdf, weight, empty = _fusion.fuse_dense(vol, SENSOR.intrinsics, Tj, tables)
    b = lambda a: np.asarray(a).reshape(8, 8, 8, 8, 8, 8).transpose(0, 2, 4, 1, 3, 5).reshape(8, 8, 8, -1)
    assert np.all(b(empty)[np.asarray(carve)])  # whole-carved bricks are carved voxel by voxel too
    assert np.all(b(weight)[np.asarray(untouched)] == 0) and not np.any(b(empty)[np.asarray(untouched)])
