"""Rendered noise statistics against the sensor model sigma_z(z, theta) and sigma_L(theta); seeding."""

import numpy as np
import pytest
import trimesh
from sim_analytic import plane_depth, plane_incidence, tilted_plane_pose

from nbvjax.sensor import DepthSensor
from nbvjax.sim import make_scene, render

SENSOR = DepthSensor.primesense()
INTR = SENSOR.intrinsics
SLAB = trimesh.creation.box(extents=[12, 12, 0.02], transform=trimesh.transformations.translation_matrix([0, 0, -0.01]))


def _plane(distance, tilt):
    T_world_cam = tilted_plane_pose(distance, tilt)
    T_cam_world = np.linalg.inv(T_world_cam)
    n_cam = T_cam_world[:3, :3] @ np.array([0.0, 0.0, 1.0])
    scene = make_scene(SLAB, T_world_cam, T_world_obj=np.eye(4), table=None, room=None)
    return scene, plane_depth(n_cam, n_cam @ T_cam_world[:3, 3], INTR), plane_incidence(n_cam, INTR), n_cam


@pytest.mark.parametrize("distance", [0.7, 1.5, 3.0])
@pytest.mark.parametrize("tilt_deg", [0.0, 60.0])
def test_axial_noise_std_matches_model(distance, tilt_deg):
    scene, ref, theta, _ = _plane(distance, np.radians(tilt_deg))
    frame = render(scene, SENSOR, noise=True, lateral=False, rng=7)
    window = (slice(140, 340), slice(220, 420))
    d, z, th = frame.depth[window], ref[window], theta[window]
    ok = d > 0
    assert ok.mean() > 0.99
    sigma = np.asarray(SENSOR.axial_sigma(z[ok], th[ok]))
    normalised = (d[ok] - z[ok]) / sigma
    assert abs(np.std(normalised) - 1.0) < 0.10, np.std(normalised)
    assert abs(np.mean(normalised)) < 0.05
    # Unnormalised too: the residual std equals the RMS of the model sigma over the window.
    assert np.std(d[ok] - z[ok]) == pytest.approx(np.sqrt(np.mean(sigma**2)), rel=0.10)


@pytest.mark.parametrize("tilt_deg", [30.0, 70.0])
def test_lateral_noise_std_matches_model(tilt_deg):
    """With only lateral noise, the depth change on a tilted plane divided by the depth gradient (per
    pixel) is the jitter along the gradient: its std must be sigma_L(theta) pixels."""
    scene, ref, theta, _n_cam = _plane(1.0, np.radians(tilt_deg))
    frame = render(scene, SENSOR, noise=True, axial=False, rng=3)
    window = (slice(140, 340), slice(220, 420))
    grad_u = np.gradient(ref, axis=1)[window]
    grad_v = np.gradient(ref, axis=0)[window]
    d, z, th = frame.depth[window], ref[window], theta[window]
    ok = d > 0
    shift = (d[ok] - z[ok]) / np.hypot(grad_u[ok], grad_v[ok])
    expected = np.asarray(SENSOR.lateral_sigma_px(th[ok]))
    assert abs(np.std(shift / expected) - 1.0) < 0.10, np.std(shift / expected)


def test_noise_is_seedable_and_noise_free_is_exact():
    scene, ref, _, _ = _plane(1.0, 0.3)
    a = render(scene, SENSOR, rng=11)
    b = render(scene, SENSOR, rng=np.random.default_rng(11))
    c = render(scene, SENSOR, rng=12)
    np.testing.assert_array_equal(a.depth, b.depth)
    assert np.mean(a.depth != c.depth) > 0.9
    clean = render(scene, SENSOR, noise=False)
    assert np.abs(clean.depth[clean.depth > 0] - ref[clean.depth > 0]).max() < 1e-4


def test_noise_of_different_row_bands_is_independent():
    """Each band of rows has its own stream: the axial residuals of rows one band apart are uncorrelated,
    and a band's noise does not repeat in the next frame with another seed."""
    import importlib

    band = importlib.import_module("nbvjax.sim.render").BAND_ROWS
    scene, ref, theta, _ = _plane(1.0, 0.0)
    residual = []
    for seed in (4, 5):
        frame = render(scene, SENSOR, noise=True, lateral=False, rng=seed)
        ok = (frame.depth > 0) & (ref > 0)
        assert ok.all()
        residual.append((frame.depth - ref) / np.asarray(SENSOR.axial_sigma(ref, theta)))
    r = residual[0]
    for r0 in range(0, INTR.height - band, band):
        a, b = r[r0 : r0 + band].ravel(), r[r0 + band : r0 + 2 * band].ravel()
        assert abs(np.corrcoef(a, b)[0, 1]) < 0.02
    assert abs(np.corrcoef(residual[0].ravel(), residual[1].ravel())[0, 1]) < 0.02
