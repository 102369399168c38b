"""Property tests of the fusion invariants on random planar scenes and random poses."""

import math

import numpy as np
import pytest
from analytic import camera_rays, look_at_matrix
from hypothesis import given, settings
from hypothesis import strategies as st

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


@pytest.mark.slow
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


@pytest.mark.slow
@settings(max_examples=12, deadline=None)
@given(frames(), frames())
def test_fusion_is_order_independent(a, b):
    ab, ba = fuse(a, b), fuse(b, a)
    np.testing.assert_allclose(np.asarray(ab.weight), np.asarray(ba.weight), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(ab.sdf), np.asarray(ba.sdf), atol=1e-6)
    np.testing.assert_array_equal(np.asarray(ab.empty), np.asarray(ba.empty))


@pytest.mark.slow
@settings(max_examples=12, deadline=None)
@given(frames())
def test_the_same_frame_twice_doubles_weight_and_keeps_the_mean(a):
    once, twice = fuse(a), fuse(a, a)
    np.testing.assert_allclose(np.asarray(twice.weight), 2 * np.asarray(once.weight), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(twice.sdf), np.asarray(once.sdf), atol=1e-6)
    np.testing.assert_array_equal(np.asarray(twice.empty), np.asarray(once.empty))


def test_behind_band_is_sigma_clipped_to_two_voxels_or_one_and_a_half_head_on_sigmas_for_thin_walls():
    import jax.numpy as jnp
    import pytest

    from nbvjax import _fusion

    voxel, mu = 0.002, 0.01
    sigma = np.array([0.0005, 0.0025, 0.005, 0.05])
    wide = np.asarray(_fusion.behind_band(jnp.asarray(sigma**2), voxel, mu))
    np.testing.assert_allclose(wide, [2 * voxel, 2 * voxel, 0.005, mu], rtol=1e-6)
    # Thin walls: the pixel's own sigma does not matter, only the head-on sigma at its depth.
    head_on = np.array([0.0005, 0.0014, 0.0014, 0.02])
    thin = np.asarray(
        _fusion.behind_band(jnp.asarray(sigma**2), voxel, mu, thin_walls=True, head_on_sigma=jnp.asarray(head_on))
    )
    np.testing.assert_allclose(thin, [voxel, 0.0021, 0.0021, mu], rtol=1e-6)
    with pytest.raises(ValueError, match="head_on_sigma"):
        _fusion.behind_band(jnp.asarray(sigma**2), voxel, mu, thin_walls=True)


def _plane_crossing(plane_z: float, thin_walls: bool, n_frames: int = 160, seed: int = 0) -> tuple[float, float]:
    """Fuse noisy frames of a fronto-parallel plane at object z = ``plane_z`` (camera 0.7 m away on -z,
    looking along +z, per-pixel Gaussian noise of the sensor's sigma); returns (the mean zero crossing
    of the central voxel columns, sigma) in metres."""
    import jax.numpy as jnp

    intr = Intrinsics(700.0, 700.0, 19.5, 19.5, 40, 40)  # 1 mm per pixel at 0.7 m
    sensor = DepthSensor.primesense(intr)
    vol = Volume.create([-0.01, -0.01, -0.012], [0.01, 0.01, 0.012], 0.001)
    dist = 0.7
    T = np.eye(4)
    T[2, 3] = -dist  # camera frame = object frame shifted: camera z along object +z
    true_depth = dist + plane_z
    sigma = float(sensor.axial_sigma(jnp.float32(true_depth)))
    rng = np.random.default_rng(seed)
    for _ in range(n_frames):
        depth = true_depth + sigma * rng.standard_normal((intr.height, intr.width))
        vol = integrate(vol, depth.astype(np.float32), T, sensor, thin_walls=thin_walls)
    sdf = np.asarray(vol.sdf)[6:14, 6:14, :]  # central columns, z along the line of sight
    z = np.asarray(vol.centers())[0, 0, :, 2]
    crossings = []
    for col in sdf.reshape(-1, sdf.shape[-1]):
        k = np.flatnonzero((col[:-1] > 0) & (col[1:] <= 0))[0]  # the first from the camera (a rare far outlier
        # leaves a small positive value deep in the band's tail)
        crossings.append(z[k] + (z[k + 1] - z[k]) * col[k] / (col[k] - col[k + 1]))
    return float(np.mean(crossings)), sigma


@pytest.mark.slow
def test_band_holds_the_noise_so_the_surface_stays_put(monkeypatch):
    """A running mean over [-b, mu] drops the measurements that fell more than b short, which moves the
    zero crossing behind the surface: E[n | n > x - b] = x at x = 0.52 sigma for b = sigma, 0.2 sigma for
    b = 1.5 sigma, ~0 for b = 2 sigma. The default band (the pixel's sigma clipped to [2 voxels, mu],
    here 2 to 4 mm) and the thin-wall band (1.5 head-on sigmas, 2.1 mm) keep the surface within a small
    fraction of sigma at any sub-voxel offset; a thin-wall band of one sigma would not."""
    import jax

    from nbvjax import _fusion

    for plane_z in (0.0, 0.0004, -0.0003):
        wide, sigma = _plane_crossing(plane_z, thin_walls=False)
        thin, _ = _plane_crossing(plane_z, thin_walls=True)
        assert abs(wide - plane_z) < 0.1 * sigma, (plane_z, wide, sigma)
        assert abs(thin - plane_z) < 0.15 * sigma, (plane_z, thin, sigma)
    monkeypatch.setattr(_fusion, "THIN_WALL_SIGMAS", 1.0)
    jax.clear_caches()  # the constant is read when the fusion is traced
    try:
        one_sigma, sigma = _plane_crossing(0.0, thin_walls=True)
    finally:
        monkeypatch.undo()
        jax.clear_caches()
    assert one_sigma > 0.2 * sigma, (one_sigma, sigma)
