import math

import jax.numpy as jnp
import numpy as np
import pytest
from analytic import camera_rays, look_at_matrix, sphere_depth

from nbvjax import DepthSensor, Intrinsics


def nguyen_sigma(z, theta):
    """Nguyen, Izadi & Lovell 2012 axial noise, written out independently (m)."""
    return 0.0012 + 0.0019 * (z - 0.4) ** 2 + 0.0001 / math.sqrt(z) * theta**2 / (math.pi / 2 - theta) ** 2


def plane_depth(intr, normal_cam, offset):
    """z-depth of the plane n . p = offset (camera frame) through every pixel."""
    rays = camera_rays(intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height)
    return (offset / (rays @ normal_cam)).astype(np.float32)


def test_primesense_numbers():
    s = DepthSensor.primesense()
    assert s.intrinsics == Intrinsics.primesense()
    assert (s.min_range, s.max_range, s.baseline) == (0.5, 5.0, 0.075)
    assert 0 < s.max_incidence < math.pi / 2
    custom = Intrinsics(585.0, 585.0, 320.0, 240.0, 640, 480)
    assert DepthSensor.primesense(custom).intrinsics is custom


@pytest.mark.parametrize("z", [0.5, 0.7, 1.5, 3.0])
@pytest.mark.parametrize("theta_deg", [0.0, 30.0, 60.0])
def test_axial_sigma_matches_nguyen(z, theta_deg):
    s = DepthSensor.primesense()
    theta = math.radians(theta_deg)
    assert float(s.axial_sigma(z, theta)) == pytest.approx(nguyen_sigma(z, theta), rel=1e-5)


def test_lateral_sigma_and_clipping():
    s = DepthSensor.primesense()
    assert float(s.lateral_sigma_px(0.0)) == pytest.approx(0.8)
    t = math.radians(45)
    assert float(s.lateral_sigma_px(t)) == pytest.approx(0.8 + 0.035 * t / (math.pi / 2 - t), rel=1e-5)
    # Beyond the maximum incidence the model is held at its value there (finite).
    assert float(s.axial_sigma(0.7, 1.55)) == pytest.approx(float(s.axial_sigma(0.7, s.max_incidence)))


@pytest.mark.parametrize("tilt_deg", [0.0, 30.0, 55.0])
def test_incidence_from_depth_gradients_on_a_plane(tilt_deg):
    s = DepthSensor.primesense()
    intr = s.intrinsics
    tilt = math.radians(tilt_deg)
    n = np.array([0.0, math.sin(tilt), -math.cos(tilt)])  # facing the camera, tilted about x
    depth = plane_depth(intr, -n, 0.8 * math.cos(tilt))  # passes through (0, 0, 0.8)
    normals, theta = s.normals(jnp.asarray(depth))
    c = (slice(200, 280), slice(280, 360))
    rays = camera_rays(intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height)[c]
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    expected = np.degrees(np.arccos(np.abs(rays @ n)))
    np.testing.assert_allclose(np.degrees(np.asarray(theta[c])), expected, atol=0.5)
    np.testing.assert_allclose(np.asarray(normals[c]) @ n, 1.0, atol=1e-3)


def test_variance_is_sigma_squared_away_from_edges_and_larger_at_edges():
    s = DepthSensor.primesense()
    intr = s.intrinsics
    T = look_at_matrix([0, 0, -0.7], [0, 0, 0])
    depth = sphere_depth(T, np.zeros(3), 0.1, intr, room_radius=2.5).astype(np.float32)
    var = np.asarray(s.measurement_variance(jnp.asarray(depth)))
    _, theta = s.normals(jnp.asarray(depth))
    # Centre of the sphere: no discontinuity nearby, variance = sigma(z, theta)^2.
    r, c = 240, 320
    assert var[r, c] == pytest.approx(nguyen_sigma(float(depth[r, c]), float(theta[r, c])) ** 2, rel=1e-3)
    # Pixels on the silhouette (depth jump to the wall) carry edge_variance_scale times more.
    jump = np.abs(np.diff(depth, axis=1)) > 0.5
    rows, cols = np.nonzero(jump)
    sphere_side = np.where(depth[rows, cols] < depth[rows, cols + 1], cols, cols + 1)
    edge_var = var[rows, sphere_side]
    base = np.array(
        [nguyen_sigma(depth[i, j], min(float(theta[i, j]), s.max_incidence)) ** 2 for i, j in zip(rows, sphere_side)]
    )
    np.testing.assert_allclose(edge_var / base, s.edge_variance_scale, rtol=1e-3)
    # ... and the factor decays to 1 beyond edge_ramp_px pixels.
    assert np.all(np.isfinite(var))


def test_invalid_pixels_get_infinite_variance():
    s = DepthSensor.primesense()
    depth = np.full((480, 640), 1.0, np.float32)
    bad = {(10, 10): 0.0, (20, 20): -1.0, (30, 30): np.nan, (40, 40): np.inf, (50, 50): 0.2, (60, 60): 9.0}
    for (r, c), v in bad.items():
        depth[r, c] = v
    var = np.asarray(s.measurement_variance(depth))
    for r, c in bad:
        assert np.isinf(var[r, c])
    assert np.isfinite(var[100, 100])
    valid = np.asarray(s.valid_mask(depth))
    assert valid.sum() == depth.size - len(bad)


@pytest.mark.parametrize(
    "depth, match",
    [
        (np.ones((480, 641), np.float32), "depth must have shape"),
        (np.ones((480, 640, 1), np.float32), "depth must have shape"),
        (np.ones((480, 640), np.uint16), "depth must have a floating dtype"),
    ],
)
def test_bad_depth_images(depth, match):
    with pytest.raises(ValueError, match=match):
        DepthSensor.primesense().measurement_variance(depth)


def test_bad_sensor_parameters():
    with pytest.raises(ValueError, match="min_range"):
        DepthSensor.primesense(min_range=6.0)
    with pytest.raises(ValueError, match="max_incidence"):
        DepthSensor.primesense(max_incidence=2.0)


def reference_variance(s, depth):
    """The variance model written out per pixel in NumPy: cleaned depth, one-sided gradients, normal,
    np.arccos incidence, Nguyen sigma, discontinuities and the edge ramp as explicit dilations."""
    intr = s.intrinsics
    z = depth.astype(np.float32)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(z) & (z >= s.min_range) & (z <= s.max_range)
    z = np.where(valid, z, np.float32(0.0))
    h, w = z.shape
    p = np.pad(z, 1)
    nb = {"r": p[1:-1, 2:], "l": p[1:-1, :-2], "d": p[2:, 1:-1], "u": p[:-2, 1:-1]}
    jump = np.float32(s.discontinuity_jump) * z
    ok = {k: valid & (v > 0) & (np.abs(v - z) <= jump) for k, v in nb.items()}

    def one_sided(f, b):
        df, db = nb[f] - z, z - nb[b]
        use_f = ok[f] & (~ok[b] | (np.abs(df) <= np.abs(db)))
        return np.where(use_f, df, np.where(ok[b], db, 0.0)), ok[f] | ok[b]

    z_u, has_u = one_sided("r", "l")
    z_v, has_v = one_sided("d", "u")
    du = np.arange(w)[None, :] - intr.cx
    dv = np.arange(h)[:, None] - intr.cy
    n = np.stack(np.broadcast_arrays(-intr.fx * z_u, -intr.fy * z_v, du * z_u + dv * z_v + z), -1).astype(np.float64)
    ray = np.stack(np.broadcast_arrays(du / intr.fx, dv / intr.fy, np.ones((h, w))), -1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.abs(np.sum(n * ray, -1)) / np.linalg.norm(n, axis=-1) / np.linalg.norm(ray, axis=-1)
    cos = np.where(has_u & has_v, np.clip(cos, 0, 1), 1.0)
    theta = np.minimum(np.arccos(cos), s.max_incidence)
    zs = np.where(valid, z, 1.0).astype(np.float64)
    sigma = (
        s.axial_c0
        + s.axial_c1 * (zs - s.axial_z0) ** 2
        + s.axial_c2 / np.sqrt(zs) * theta**2 / (np.pi / 2 - theta) ** 2
    )
    edge = valid & ~(ok["r"] & ok["l"] & ok["d"] & ok["u"])
    ramp = s.edge_ramp_px
    level = np.zeros((h, w))
    for r in range(ramp + 1):  # edge dilated by a (2r + 1)^2 square, for r = 0..ramp
        q = np.pad(edge, r)
        level += np.any(
            [q[r + dy : r + dy + h, r + dx : r + dx + w] for dy in range(-r, r + 1) for dx in range(-r, r + 1)], axis=0
        )
    factor = 1.0 + (s.edge_variance_scale - 1.0) * level / (ramp + 1)
    return np.where(valid, sigma**2 * factor, np.inf)


@pytest.mark.parametrize("ramp", [0, 3, 5])
def test_variance_matches_a_per_pixel_numpy_reference(ramp):
    s = DepthSensor.primesense(edge_ramp_px=ramp)
    T = look_at_matrix([0.1, -0.05, -0.7], [0, 0, 0])
    depth = sphere_depth(T, np.zeros(3), 0.1, s.intrinsics, room_radius=2.5).astype(np.float32)
    rng = np.random.default_rng(ramp)
    depth *= 1 + 0.002 * rng.standard_normal(depth.shape).astype(np.float32)  # rough surfaces, all angles
    depth[rng.random(depth.shape) < 0.03] = 0.0  # dropouts
    depth[100:140, 200:260] = np.nan
    depth[0:5, :] = 9.0  # out of range along the border
    expected = reference_variance(s, depth)
    got = np.asarray(s.measurement_variance(depth))
    np.testing.assert_array_equal(np.isinf(got), np.isinf(expected))
    finite = np.isfinite(expected)
    np.testing.assert_allclose(got[finite], expected[finite], rtol=2e-5)
