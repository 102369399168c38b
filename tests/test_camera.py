import jax.numpy as jnp
import numpy as np
import pytest
from analytic import look_at_matrix

from nbvjax import Intrinsics, look_at, pixel_rays, project
from nbvjax.camera import pixel_centers


def test_primesense_defaults():
    intr = Intrinsics.primesense()
    assert (intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height) == (525.0, 525.0, 319.5, 239.5, 640, 480)
    np.testing.assert_allclose(intr.matrix(), [[525, 0, 319.5], [0, 525, 239.5], [0, 0, 1]])


@pytest.mark.parametrize("stride", [1, 2, 8])
def test_rays_project_back_to_pixel_centres(stride):
    intr = Intrinsics(500.0, 480.0, 320.0, 241.0, 640, 480)
    rays = pixel_rays(intr, stride)
    assert rays.shape == (480 // stride, 640 // stride, 3)
    uv, z = project(intr, 0.9 * rays)
    np.testing.assert_allclose(z, 0.9, rtol=1e-6)
    centres = pixel_centers(intr, stride)
    np.testing.assert_allclose(uv, centres, atol=1e-3)
    # The centre of the block of pixels [s*j, s*j + s - 1] is s*j + (s - 1) / 2.
    assert float(centres[0, 0, 0]) == pytest.approx((stride - 1) / 2)
    assert float(centres[0, 1, 0]) == pytest.approx(stride + (stride - 1) / 2)


def test_normalized_rays_are_unit():
    rays = pixel_rays(Intrinsics.primesense(), 4, normalize=True)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=-1), 1.0, atol=1e-6)


def test_look_at_matches_reference_and_centres_target():
    rng = np.random.default_rng(0)
    intr = Intrinsics.primesense()
    for _ in range(20):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        target = rng.normal(size=3) * 0.1
        T = np.asarray(look_at(d, 0.0, 0.7, target).as_matrix())
        ref = look_at_matrix(target - 0.7 * d, target)
        np.testing.assert_allclose(T, ref, atol=1e-5)
        # The target lands on the principal point at the given range.
        p_cam = np.linalg.inv(T) @ np.append(target, 1.0)
        uv, z = project(intr, jnp.asarray(p_cam[:3], jnp.float32))
        np.testing.assert_allclose(uv, [intr.cx, intr.cy], atol=1e-3)
        assert float(z) == pytest.approx(0.7, abs=1e-5)


def test_look_at_roll_turns_about_optical_axis_and_batches():
    d = jnp.array([[1.0, 0.0, 0.0]] * 4)
    rolls = jnp.array([0.0, 0.5, 1.0, np.pi])
    T = look_at(d, rolls, 0.7).as_matrix()
    assert T.shape == (4, 4, 4)
    for k in range(4):
        R0, R = np.asarray(T[0, :3, :3]), np.asarray(T[k, :3, :3])
        np.testing.assert_allclose(R[:, 2], R0[:, 2], atol=1e-6)  # same optical axis
        cos = np.dot(R[:, 0], R0[:, 0])
        assert cos == pytest.approx(np.cos(float(rolls[k])), abs=1e-5)
    # At zero roll the image's down axis points down in the world.
    assert float(T[0, 2, 1]) == pytest.approx(-1.0, abs=1e-6)


def test_look_at_straight_down_is_finite():
    T = np.asarray(look_at(jnp.array([0.0, 0.0, -1.0]), 0.0, 0.5).as_matrix())
    assert np.all(np.isfinite(T))
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-6)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(fx=-1.0), "fx"),
        (dict(fy=float("nan")), "fy"),
        (dict(width=0), "width"),
        (dict(height=2.5), "height"),
    ],
)
def test_bad_intrinsics(kwargs, name):
    args = dict(fx=525.0, fy=525.0, cx=319.5, cy=239.5, width=640, height=480) | kwargs
    with pytest.raises(ValueError, match=name):
        Intrinsics(**args)


def test_bad_stride():
    with pytest.raises(ValueError, match="stride"):
        pixel_rays(Intrinsics.primesense(), 0)
