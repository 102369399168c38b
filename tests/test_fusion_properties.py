"""Property tests of the fusion invariants on random planar scenes and random poses."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from analytic import camera_rays, look_at_matrix
from nbvjax import DepthSensor, Intrinsics, Volume, integrate

INTR = Intrinsics(70.0, 70.0, 39.5, 29.5, 80, 60)
SENSOR = DepthSensor.primesense(INTR)
VOLUME = Volume.create([-0.12] * 3, [0.12] * 3, 0.01)


@st.composite
def frames(draw):
    """A camera somewhere around the volume looking at a random plane through it."""
    az = draw(st.floats(0, 2 * math.pi))
    el = draw(st.floats(-1.2, 1.2))
    dist = draw(st.floats(0.6, 1.2))
    d = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    T = look_at_matrix(-dist * d, np.zeros(3))
    tilt = draw(st.floats(-0.8, 0.8))
    offset = draw(st.floats(-0.08, 0.08))
    n_cam = np.array([0.0, math.sin(tilt), -math.cos(tilt)])
    rays = camera_rays(INTR.fx, INTR.fy, INTR.cx, INTR.cy, INTR.width, INTR.height)
    depth = (dist + offset) * math.cos(tilt) / (rays @ -n_cam)
    holes = draw(st.integers(0, 2**31 - 1))
    mask = np.random.default_rng(holes).random(depth.shape) < 0.1
    depth = np.where(mask, 0.0, depth).astype(np.float32)
    return depth, T


def fuse(*frames_):
    vol = VOLUME
    for depth, T in frames_:
        vol = integrate(vol, depth, T, SENSOR)
    return vol


@settings(max_examples=12, deadline=None)
@given(frames(), frames())
def test_weights_and_carving_only_grow_and_sdf_stays_in_band(a, b):
    one = fuse(a)
    two = fuse(a, b)
    w1, w2 = np.asarray(one.weight), np.asarray(two.weight)
    assert w1.sum() > 0 and np.asarray(one.empty).any()  # the plane crosses the volume
    assert np.all(w2 >= w1) and np.all(w1 >= 0)
    assert np.all(np.asarray(two.empty) >= np.asarray(one.empty))
    assert np.all(np.abs(np.asarray(two.sdf)) <= VOLUME.truncation * (1 + 1e-6))
    assert np.all(np.isfinite(np.asarray(two.sdf)))


@settings(max_examples=12, deadline=None)
@given(frames(), frames())
def test_fusion_is_order_independent(a, b):
    ab, ba = fuse(a, b), fuse(b, a)
    np.testing.assert_allclose(np.asarray(ab.weight), np.asarray(ba.weight), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(ab.sdf), np.asarray(ba.sdf), atol=1e-6)
    np.testing.assert_array_equal(np.asarray(ab.empty), np.asarray(ba.empty))


@settings(max_examples=12, deadline=None)
@given(frames())
def test_the_same_frame_twice_doubles_weight_and_keeps_the_mean(a):
    once, twice = fuse(a), fuse(a, a)
    np.testing.assert_allclose(np.asarray(twice.weight), 2 * np.asarray(once.weight), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(twice.sdf), np.asarray(once.sdf), atol=1e-6)
    np.testing.assert_array_equal(np.asarray(twice.empty), np.asarray(once.empty))


def test_behind_band_is_sigma_clipped_to_two_voxels_or_to_one_and_a_half_for_thin_walls():
    import jax.numpy as jnp

    from nbvjax import _fusion

    voxel, mu = 0.002, 0.01
    sigma = np.array([0.0005, 0.0025, 0.005, 0.05])
    wide = np.asarray(_fusion.behind_band(jnp.asarray(sigma**2), voxel, mu))
    thin = np.asarray(_fusion.behind_band(jnp.asarray(sigma**2), voxel, mu, thin_walls=True))
    np.testing.assert_allclose(wide, [2 * voxel, 2 * voxel, 0.005, mu], rtol=1e-6)
    np.testing.assert_allclose(thin, [voxel, 0.0025, 1.5 * voxel, 1.5 * voxel], rtol=1e-6)
    tiny_mu = np.asarray(_fusion.behind_band(jnp.asarray(sigma**2), voxel, 0.0015, thin_walls=True))
    assert np.all(tiny_mu <= 0.0015 * (1 + 1e-6))
