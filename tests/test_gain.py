"""Eq. (9) and the five exclusion criteria against a brute-force NumPy reference and analytic values."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import raycast_reference as ref
from analytic import look_at_matrix

from nbvjax import DepthSensor, Volume
from nbvjax.gain import (
    COUNTED,
    GAIN_FUNCTIONS,
    GRAZING,
    HAND_FIRST,
    NEAR_HAND,
    NO_HIT,
    PROJECTOR,
    evaluate_poses,
    gain_image,
    information_gain,
    view_gains,
)
from nbvjax.geometry import Capsules, Occluder
from nbvjax.raycast import surface_field

SENSOR = DepthSensor.primesense()
R_SPHERE = 0.05
STRIDE = 8


def sdf_volume(radius=R_SPHERE, voxel=0.008, weight=1e4, lower=-0.1, upper=0.1):
    """A volume holding the exact signed distance of a sphere in its truncation band, carved outside."""
    vol = Volume.create([lower] * 3, [upper] * 3, voxel)
    sd = np.linalg.norm(np.asarray(vol.centers()), axis=-1) - radius
    band = np.abs(sd) <= vol.truncation
    return Volume(
        lower=vol.lower,
        sdf=jnp.asarray(np.where(band, sd, 0.0), jnp.float32),
        weight=jnp.asarray(np.where(band, weight, 0.0), jnp.float32),
        empty=jnp.asarray(sd > vol.truncation),
        voxel_size=vol.voxel_size,
        truncation=vol.truncation,
    )


def random_volume(seed, n=10, voxel=0.02):
    rng = np.random.default_rng(seed)
    vol = Volume.create([-n * voxel / 2] * 3, [n * voxel / 2] * 3, voxel)
    c = np.asarray(vol.centers())
    sd = (
        np.linalg.norm(c - rng.uniform(-0.02, 0.02, 3), axis=-1)
        - rng.uniform(0.04, 0.07)
        + rng.normal(0, 0.006, c.shape[:3])
    )
    mu = vol.truncation
    observed = (np.abs(sd) < mu) & (rng.random(sd.shape) < 0.7)
    weight = np.where(observed, 10 ** rng.uniform(3, 7, sd.shape), 0.0)
    empty = (sd > mu * 0.5) & ~observed & (rng.random(sd.shape) < 0.9)
    return Volume(
        lower=vol.lower,
        sdf=jnp.asarray(np.where(observed, np.clip(sd, -mu, mu), 0.0), jnp.float32),
        weight=jnp.asarray(weight, jnp.float32),
        empty=jnp.asarray(empty),
        voxel_size=voxel,
        truncation=mu,
    )


def pose(direction, distance=0.7, target=(0, 0, 0)):
    d = np.asarray(direction, float)
    d /= np.linalg.norm(d)
    return look_at_matrix(np.asarray(target) - distance * d, np.asarray(target, float))


def reasons_of(img):
    return np.bincount(np.asarray(img.reason).ravel(), minlength=6)


@pytest.mark.parametrize("seed", [0, pytest.param(1, marks=pytest.mark.slow), pytest.param(2, marks=pytest.mark.slow)])
def test_matches_numpy_reference_on_random_volumes(seed):
    vol = random_volume(seed)
    sf = surface_field(vol, brick=4)
    rng = np.random.default_rng(100 + seed)
    for _ in range(2):
        T = pose(rng.normal(size=3), rng.uniform(0.6, 0.9), rng.uniform(-0.02, 0.02, 3))
        g_ref, reasons = ref.view_gain(vol, T, SENSOR, STRIDE)
        img = gain_image(sf, T, SENSOR, stride=STRIDE)
        assert (reasons == 0).sum() > 20
        mismatch = np.sum(np.asarray(img.reason) != reasons)
        assert mismatch <= 1, mismatch
        assert float(img.total) == pytest.approx(g_ref, rel=1e-4 if mismatch == 0 else 2e-2)
        # The windowed batched path gives the same number as the full image.
        assert float(view_gains(sf, T[None], SENSOR, stride=STRIDE)[0]) == pytest.approx(float(img.total), rel=1e-5)


@pytest.mark.slow
def test_matches_reference_with_hand_in_the_way():
    vol = random_volume(5)
    sf = surface_field(vol, brick=4)
    T = pose([0.3, -0.2, 1.0])
    cam = T[:3, 3]
    a = cam * 0.75 + np.array([0.0, 0.0, 0.0])
    caps = [
        (a - np.array([0.03, 0, 0]), a + np.array([0.03, 0, 0]), 0.012),
        (np.array([0.0, 0.0, -0.02]), np.array([0.0, 0.02, -0.02]), 0.01),
    ]
    occ = Occluder.from_parts(
        Capsules(
            jnp.asarray([c[0] for c in caps], jnp.float32),
            jnp.asarray([c[1] for c in caps], jnp.float32),
            jnp.asarray([c[2] for c in caps], jnp.float32),
        )
    )
    g_ref, reasons = ref.view_gain(vol, T, SENSOR, STRIDE, capsules=caps)
    img = gain_image(sf, T, SENSOR, occ, stride=STRIDE)
    assert (reasons == HAND_FIRST).sum() > 0
    assert np.sum(np.asarray(img.reason) != reasons) <= 1
    assert float(img.total) == pytest.approx(g_ref, rel=2e-2)


@pytest.fixture(scope="module")
def hole_sphere():
    """Never-seen sphere: its surface is everywhere at the hole-fill variance (5 cm)."""
    return surface_field(sdf_volume(voxel=0.004, weight=1.0 / 0.05**2 * 0.999), brick=4)


def analytic_hole_gain(T, sensor, radius=R_SPHERE, n=800, paper_area=True):
    """Surface integral over the sphere of 0.5 ln(1 + 0.05^2/sigma_z^2) where camera and projector see it.

    Eq. (9)'s area factor d_z^2 / (f^2 |n_z|) is the footprint d_z^2 cos(alpha) / (f^2 cos(theta)) of a
    pixel (alpha: ray to optical axis, theta: ray to normal) with |n_z| in place of cos(theta) / cos(alpha);
    with ``paper_area`` the integrand carries that ratio, so the pixel sum of (9) converges to it."""
    u = (np.arange(n) + 0.5) / n
    theta = np.arccos(1 - 2 * u)  # polar angle samples (equal area bands)
    phi = (np.arange(2 * n) + 0.5) / (2 * n) * 2 * np.pi
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    nrm = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1)
    p = radius * nrm
    dA = 4 * np.pi * radius**2 / nrm[..., 0].size
    R, cam = T[:3, :3], T[:3, 3]
    proj = cam + sensor.baseline * R[:, 0]
    to_cam = cam - p
    dist = np.linalg.norm(to_cam, axis=-1)
    cos_c = np.sum(nrm * to_cam, -1) / dist
    to_proj = proj - p
    cos_p = np.sum(nrm * to_proj, -1) / np.linalg.norm(to_proj, axis=-1)
    cmax = math.cos(sensor.max_incidence)
    z = (p - cam) @ R[:, 2]
    ok = (cos_c >= cmax) & (cos_p >= cmax)
    ang = np.arccos(np.clip(cos_c, -1, 1))
    sig = np.asarray(sensor.axial_sigma(z, ang))
    w = np.ones_like(z)
    if paper_area:
        n_z = np.abs(nrm @ R[:, 2])
        w = cos_c * dist / (np.maximum(n_z, 1e-9) * z)  # (cos theta / cos alpha) / |n_z|
    return np.sum(np.where(ok, 0.5 * np.log1p(0.05**2 / sig**2) * w * dA, 0.0))


@pytest.mark.slow
def test_never_seen_sphere_gives_the_analytic_value(hole_sphere):
    T = pose([0.2, 0.5, 1.0])
    img = gain_image(hole_sphere, T, SENSOR, stride=2)
    expected = analytic_hole_gain(T, SENSOR)
    assert float(img.total) == pytest.approx(expected, rel=0.02)
    # The paper's |n_z| area factor is 5-10 % below the true footprint near the 75 deg cut on a sphere.
    assert 0.85 < float(img.total) / analytic_hole_gain(T, SENSOR, paper_area=False) < 0.97
    counted = np.asarray(img.reason) == COUNTED
    assert np.allclose(np.asarray(img.variance)[counted], 0.05**2, rtol=2e-3)


@pytest.mark.slow
def test_fully_confident_surface_gains_about_zero(hole_sphere):
    T = pose([0.2, 0.5, 1.0])
    sf = surface_field(sdf_volume(voxel=0.004, weight=1e14), brick=4)
    g = float(gain_image(sf, T, SENSOR, stride=2).total)
    g_hole = float(gain_image(hole_sphere, T, SENSOR, stride=2).total)
    assert 0 <= g < 1e-6 * g_hole


@pytest.mark.slow
def test_criterion_no_hit_looking_away():
    sf = surface_field(sdf_volume(), brick=4)
    T = pose([0, 0, 1.0], target=(0.0, 0.6, 0.0))  # aims 0.6 m beside the sphere
    img = gain_image(sf, T, SENSOR, stride=STRIDE)
    assert reasons_of(img)[NO_HIT] == img.reason.size and float(img.total) == 0.0
    far = DepthSensor.primesense(max_range=0.6)  # the sphere is beyond the range: no measurement
    assert reasons_of(gain_image(sf, pose([0, 0, 1.0]), far, stride=STRIDE))[NO_HIT] == img.reason.size


def _one_capsule(a, b, r):
    return Occluder.from_parts(
        Capsules(jnp.asarray([a], jnp.float32), jnp.asarray([b], jnp.float32), jnp.asarray([r], jnp.float32))
    )


@pytest.mark.slow
def test_criterion_hand_first_and_near_hand():
    vol = sdf_volume()
    sf = surface_field(vol, brick=4)
    T = pose([0, 0, 1.0])  # camera at z = -0.7
    base = gain_image(sf, T, SENSOR, stride=STRIDE)
    # A finger 0.2 m in front of the sphere blocks the rays through it.
    finger = _one_capsule([-0.03, 0.0, -0.2], [0.03, 0.0, -0.2], 0.01)
    img = gain_image(sf, T, SENSOR, finger, stride=STRIDE)
    n_hand = reasons_of(img)[HAND_FIRST]
    assert n_hand > 0 and float(img.total) < float(base.total)
    _g_ref, reasons = ref.view_gain(
        vol, T, SENSOR, STRIDE, capsules=[(np.array([-0.03, 0, -0.2]), np.array([0.03, 0, -0.2]), 0.01)]
    )
    assert (reasons == HAND_FIRST).sum() == n_hand
    # A capsule hidden inside the sphere, 5 mm under its front surface: hits there are within t_hand.
    inner = _one_capsule([-0.02, 0.0, -0.035], [0.02, 0.0, -0.035], 0.01)
    img = gain_image(sf, T, SENSOR, inner, stride=STRIDE, t_hand=0.01)
    assert reasons_of(img)[NEAR_HAND] > 0 and reasons_of(img)[HAND_FIRST] == 0
    assert reasons_of(gain_image(sf, T, SENSOR, inner, stride=STRIDE, t_hand=0.0))[NEAR_HAND] == 0


@pytest.mark.slow
def test_criterion_grazing():
    sf = surface_field(sdf_volume(), brick=4)
    T = pose([0, 0, 1.0])
    strict = DepthSensor.primesense(max_incidence=math.radians(30.0))
    img = gain_image(sf, T, strict, stride=4)
    n = reasons_of(img)
    assert n[GRAZING] > n[COUNTED] * 0.5
    # Counted rays lie within 30 deg of the view axis on the sphere: |x, y| <= R sin 30 deg (+ a voxel).
    depth = np.asarray(img.depth)
    rows, cols = np.nonzero(np.asarray(img.reason) == COUNTED)
    u = cols * 4 + 1.5 - SENSOR.intrinsics.cx
    v = rows * 4 + 1.5 - SENSOR.intrinsics.cy
    lateral = np.hypot(u, v) / SENSOR.intrinsics.fx * depth[rows, cols]
    assert lateral.max() <= R_SPHERE * math.sin(math.radians(30)) + 0.008


@pytest.mark.slow
def test_criterion_projector_angle_and_blocking():
    vol = sdf_volume()
    sf = surface_field(vol, brick=4)
    T = pose([0, 0, 1.0])
    wide = DepthSensor.primesense(baseline=0.5)  # projector far to the side: part of the cap is unlit
    img = gain_image(sf, T, wide, stride=STRIDE)
    assert reasons_of(img)[PROJECTOR] > 0
    _g_ref, reasons = ref.view_gain(vol, T, wide, STRIDE)
    assert np.sum(np.asarray(img.reason) != reasons) <= 1
    # A capsule on the projector's line of sight only (not the camera's) shadows part of the surface.
    R, cam = T[:3, :3], T[:3, 3]
    proj = cam + SENSOR.baseline * 3 * R[:, 0]
    mid = 0.5 * proj
    occ = _one_capsule(mid - np.array([0, 0.03, 0]), mid + np.array([0, 0.03, 0]), 0.02)
    sensor3 = DepthSensor.primesense(baseline=SENSOR.baseline * 3)
    plain = reasons_of(gain_image(sf, T, sensor3, stride=4))
    shadow = reasons_of(gain_image(sf, T, sensor3, occ, stride=4))
    assert shadow[PROJECTOR] > plain[PROJECTOR] and shadow[HAND_FIRST] == 0


@pytest.mark.slow
def test_hand_in_the_way_scores_lower():
    sf = surface_field(sdf_volume(), brick=4)
    T = pose([0.1, 0.2, 1.0])
    occ = _one_capsule(T[:3, 3] * 0.6 + [-0.02, 0, 0], T[:3, 3] * 0.6 + [0.02, 0, 0], 0.015)
    free, blocked = view_gains(sf, T[None], SENSOR, stride=STRIDE), view_gains(sf, T[None], SENSOR, occ, stride=STRIDE)
    assert float(blocked[0]) < 0.9 * float(free[0])


@pytest.mark.slow
def test_alternative_gains_share_the_interface():
    sf = surface_field(sdf_volume(weight=1.0 / 0.05**2), brick=4)
    T = np.stack([pose([0, 0, 1.0]), pose([0, 0, 1.0], target=(0.0, 0.6, 0.0))])
    area = view_gains(sf, T, SENSOR, stride=STRIDE, gain="unknown_area")
    # Hole-filled everywhere: the visible unknown area is a fraction of the sphere's 2 pi R^2 cap, 0 looking away.
    assert 0.3 * 2 * np.pi * R_SPHERE**2 < float(area[0]) < 1.1 * 2 * np.pi * R_SPHERE**2 and float(area[1]) == 0.0
    ent = view_gains(sf, T, SENSOR, stride=STRIDE, gain="average_entropy")
    # sigma_t = 5 cm everywhere: ln(sigma_t / 1 um), the Gaussian entropy above a 1 um surface's
    assert float(ent[0]) == pytest.approx(np.log(0.05 / 1e-6), rel=1e-3) and float(ent[1]) == 0.0
    rnd = view_gains(sf, T, SENSOR, stride=STRIDE, gain="random", key=jax.random.PRNGKey(3))
    assert 0 <= float(rnd[0]) < 1 and float(rnd[1]) == 0.0
    assert set(GAIN_FUNCTIONS) >= {"information", "unknown_area", "average_entropy", "random"}


@pytest.mark.slow
def test_bad_inputs():
    sf = surface_field(sdf_volume(), brick=4)
    assert view_gains(sf, np.zeros((0, 4, 4)), SENSOR).shape == (0,)
    bad = pose([0, 0, 1.0])
    bad[0, 3] = np.nan
    with pytest.raises(ValueError, match="finite"):
        view_gains(sf, bad[None], SENSOR)
    with pytest.raises(ValueError, match="gain"):
        view_gains(sf, pose([0, 0, 1.0])[None], SENSOR, gain="nope")
    with pytest.raises(ValueError, match="SurfaceField"):
        view_gains(np.zeros(3), pose([0, 0, 1.0])[None], SENSOR)  # pyright: ignore[reportArgumentType]
    # Nothing observed at all: no surface, every gain exactly 0.
    blank = surface_field(Volume.create([-0.1] * 3, [0.1] * 3, 0.008), brick=4)
    assert not bool(blank.has_surface)
    assert float(view_gains(blank, pose([0, 0, 1.0])[None], SENSOR, stride=STRIDE)[0]) == 0.0
    # Inside jit a NaN pose is masked: gain 0, no crash.
    poses = jnp.stack([jnp.full(7, jnp.nan), jnp.asarray([1.0, 0, 0, 0, 0, 0, -0.7])])
    out = jax.jit(
        lambda p: evaluate_poses(
            sf, p, SENSOR, None, 0.01, jax.random.PRNGKey(0), information_gain, False, STRIDE, (60, 80), 2, 0.5, 6, 2.0
        )
    )(poses)
    assert float(out[0]) == 0.0 and float(out[1]) > 0


@pytest.mark.parametrize("which", ["random", "sphere"])
def test_bounding_sphere_holds_every_surface_cell(which):
    """The rays are windowed and clipped by the field's sphere: every cell with a corner <= 0 lies in it."""
    vol = random_volume(3) if which == "random" else sdf_volume()
    sf = surface_field(vol, brick=4)
    F, _, origin = ref.padded_grids(vol)
    cmin = np.min(
        [
            F[dx : F.shape[0] - 1 + dx, dy : F.shape[1] - 1 + dy, dz : F.shape[2] - 1 + dz]
            for dx in (0, 1)
            for dy in (0, 1)
            for dz in (0, 1)
        ],
        axis=0,
    )
    cells = np.argwhere(cmin <= 0)
    corners = (
        cells[:, None, :] + np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    ) * vol.voxel_size + origin
    dist = np.linalg.norm(corners - np.asarray(sf.center, np.float64), axis=-1)
    assert len(cells) > 0 and dist.max() <= float(sf.radius) * (1 + 1e-5)
    if which == "sphere":  # much tighter than the sphere through the corners of the cells' box
        half_diagonal = 0.5 * np.sqrt(3) * vol.voxel_size * (cells.max(0) - cells.min(0) + 1).max()
        assert float(sf.radius) < 0.7 * half_diagonal


def test_soa_occluder_rays_match_the_reference():
    from nbvjax.gain import _ray_occluder_soa

    rng = np.random.default_rng(7)
    caps = [(rng.normal(size=3) * 0.05, rng.normal(size=3) * 0.05, rng.uniform(0.01, 0.03)) for _ in range(3)]
    caps.append((caps[0][0] + 0.05, caps[0][0] + 0.05, 0.02))  # a sphere (zero-length capsule), as the URDF's wrist
    occ = Occluder.from_parts(Capsules(*(jnp.asarray(np.array([c[i] for c in caps]), jnp.float32) for i in range(3))))
    o = rng.normal(size=(300, 3)) * 0.08
    d = rng.normal(size=(300, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    expected = np.array([min(ref.ray_capsule(oi, di, *c) for c in caps) for oi, di in zip(o, d)])
    soa = lambda x: tuple(jnp.asarray(x[:, a], jnp.float32) for a in range(3))
    got = np.asarray(_ray_occluder_soa(occ, soa(o), soa(d), False))
    per_lane = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (300,) + x.shape), occ)
    got_lane = np.asarray(_ray_occluder_soa(per_lane, soa(o), soa(d), True))
    hit = np.isfinite(expected)
    assert 20 < hit.sum() < 290 and np.array_equal(np.isfinite(got), hit) and np.array_equal(got, got_lane)
    assert np.allclose(got[hit], expected[hit], atol=1e-5)
