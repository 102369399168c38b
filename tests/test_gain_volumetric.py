"""Isler et al.'s volumetric gains against the brute-force NumPy reference and analytic values."""

import math

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest
import volumetric_reference as ref
from analytic import look_at_matrix

import nbvjax.gain_volumetric as gv
from nbvjax import DepthSensor, Intrinsics, Volume
from nbvjax.gain_volumetric import (
    VOLUMETRIC_GAINS,
    OccupancyBelief,
    all_volumetric_gains,
    evaluate_volumetric,
    occupancy_belief,
    volumetric_gains,
)
from nbvjax.geometry import Boxes, Capsules, Occluder

VOXEL = 0.01
# A small off-centre camera whose 80x60 image covers the 0.24 m volume from 0.6 m: stride 4 gives 300 rays.
SENSOR = DepthSensor.primesense(Intrinsics(120.0, 110.0, 41.0, 28.0, 80, 60))
STRIDE = 4
DIRECTIONS = [(1.0, 0.2, -0.1), (-0.3, 1.0, 0.4), (0.1, -0.2, -1.0), (-1.0, -0.6, 0.3)]


def pose(direction, distance=0.6, target=(0.0, 0.0, 0.0)):
    d = np.asarray(direction, float)
    d /= np.linalg.norm(d)
    return look_at_matrix(np.asarray(target) - distance * d, np.asarray(target, float))


POSES = np.stack([pose(d) for d in DIRECTIONS])


def grid_volume(sdf, weight, empty):
    vol = Volume.create([-0.12] * 3, [0.12] * 3, VOXEL)
    return Volume(
        lower=vol.lower,
        sdf=jnp.asarray(sdf, jnp.float32),
        weight=jnp.asarray(weight, jnp.float32),
        empty=jnp.asarray(empty),
        voxel_size=VOXEL,
        truncation=vol.truncation,
    )


def mixed_volume(seed=0):
    """24^3 voxels: a noisy sphere observed on one side (a band of signed distances), carved in front of
    it, unknown elsewhere (its far side and interior), plus a few carved specks."""
    rng = np.random.default_rng(seed)
    c = np.asarray(Volume.create([-0.12] * 3, [0.12] * 3, VOXEL).centers(), np.float64)
    sd = np.linalg.norm(c - rng.uniform(-0.015, 0.015, 3), axis=-1) - 0.065 + rng.normal(0, 0.004, c.shape[:3])
    mu = 4 * VOXEL
    seen = c @ np.array([1.0, 0.3, -0.2]) < 0.02
    observed = (np.abs(sd) < mu) & seen & (rng.random(sd.shape) < 0.9)
    weight = np.where(observed, 10 ** rng.uniform(3, 6, sd.shape), 0.0)
    empty = ((sd > mu) & seen) | (rng.random(sd.shape) < 0.02)
    return grid_volume(np.where(observed, np.clip(sd, -mu, mu), 0.0), weight, empty & ~observed)


def reference_grid(volume, proximity_max=None):
    return ref.belief_arrays(volume.sdf, volume.weight, volume.empty, VOXEL, proximity_max)


def reference_gains(volume, poses, sensor=SENSOR, stride=STRIDE, occluders=None):
    return ref.gains(
        reference_grid(volume),
        np.asarray(volume.lower),
        VOXEL,
        poses,
        sensor.intrinsics,
        sensor.min_range,
        sensor.max_range,
        stride,
        occluders,
    )


def hand(shift):
    """A capsule and a tilted box between the cameras and the volume (object frame), with their reference
    description."""
    a, b = np.array([0.18, -0.1, 0.05]) + shift, np.array([0.2, 0.12, -0.02]) + shift
    T_box = np.array(jaxlie.SE3.from_rotation(jaxlie.SO3.from_rpy_radians(0.3, -0.2, 0.5)).as_matrix(), np.float64)
    T_box[:3, 3] = np.array([0.05, -0.25, 0.02]) + shift
    half = np.array([0.03, 0.02, 0.06])
    occ = Occluder.from_parts(
        Capsules(jnp.asarray([a], jnp.float32), jnp.asarray([b], jnp.float32), jnp.asarray([0.025], jnp.float32)),
        Boxes(jnp.asarray([T_box], jnp.float32), jnp.asarray([half], jnp.float32)),
    )
    return occ, ([(a, b, 0.025)], [(T_box, half)])


@pytest.fixture(scope="module")
def mixed():
    volume = mixed_volume()
    return volume, occupancy_belief(volume)


def test_belief_matches_reference(mixed):
    volume, belief = mixed
    p, unknown, occupied, proximity = reference_grid(volume)
    np.testing.assert_allclose(np.asarray(belief.p_occ), p, rtol=1e-5, atol=1e-7)
    np.testing.assert_array_equal(np.asarray(belief.unknown), unknown)
    np.testing.assert_array_equal(np.asarray(belief.occupied), occupied)
    np.testing.assert_allclose(np.asarray(belief.proximity), proximity, atol=1e-6)
    assert unknown.any() and occupied.any() and (proximity > 0).any() and (p == ref.P_FREE).any()
    assert belief.shape == (24, 24, 24) and belief.voxel_size == VOXEL
    rows = np.asarray(belief.rows)
    assert rows.shape == (24**3 + 1, 4)
    np.testing.assert_allclose(rows[:-1, 0], 1.0 - p.ravel(), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(rows[:-1, 1], [ref.entropy(x) for x in p.ravel()], rtol=1e-5, atol=1e-7)
    traced = gv.voxel_rows(belief.p_occ, belief.unknown, belief.occupied, belief.proximity)  # the jnp fallback
    np.testing.assert_allclose(np.asarray(traced), rows, rtol=1e-5, atol=1e-6)
    custom = occupancy_belief(volume, proximity_max=0.03)
    np.testing.assert_allclose(np.asarray(custom.proximity), reference_grid(volume, 0.03)[3], atol=1e-6)


@pytest.mark.parametrize("occluders", ["none", "one", "per_view"])
def test_gains_match_reference(mixed, occluders):
    volume, belief = mixed
    occ_a, desc_a = hand(np.zeros(3))
    occ_b, desc_b = hand(np.array([-0.3, 0.15, 0.0]))
    if occluders == "none":
        occ, desc = None, None
    elif occluders == "one":
        occ, desc = occ_a, [desc_a] * len(POSES)
    else:
        pick = [occ_a, occ_b, occ_a, occ_b]
        occ = jax.tree_util.tree_map(lambda *leaves: jnp.stack(leaves), *pick)
        desc = [desc_a, desc_b, desc_a, desc_b]
    expected = reference_gains(volume, POSES, occluders=desc)
    got = np.asarray(all_volumetric_gains(belief, POSES, SENSOR, stride=STRIDE, occluder=occ))
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-5)
    assert np.all(expected[:, 0] > 0) and np.any(expected[:, 2] > 0) and np.any(expected[:, 4] > 0)
    if occluders != "none":
        unoccluded = reference_gains(volume, POSES)
        assert np.any(expected[:, 0] < unoccluded[:, 0] - 0.01)  # the hand hides part of the volume


def test_range_limits_and_primesense_stride(mixed):
    """A near max range cuts the rays short; the PrimeSense's own pixel set at stride 16."""
    volume, belief = mixed
    short = DepthSensor.primesense(Intrinsics(120.0, 110.0, 41.0, 28.0, 80, 60), max_range=0.62)
    prime = DepthSensor.primesense()
    for sensor, stride in ((short, STRIDE), (prime, 16)):
        expected = reference_gains(volume, POSES[:2], sensor, stride)
        got = np.asarray(all_volumetric_gains(belief, POSES[:2], sensor, stride=stride))
        np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-5)
    full = reference_gains(volume, POSES[:2])
    assert np.all(reference_gains(volume, POSES[:2], short)[:, 0] < full[:, 0])


def test_all_unknown_is_a_geometric_series():
    """Every sample unknown: sum_n 0.5^n ln 2 = 2 ln 2 (1 - 0.5^N) per ray of N samples."""
    belief = occupancy_belief(Volume.create([-0.12] * 3, [0.12] * 3, VOXEL))
    T = pose((1.0, 0.0, 0.0), distance=0.55)  # along +x, the min range (0.5 m) cutting into the box
    expected = 0.0
    for dc in ref.camera_directions(120.0, 110.0, 41.0, 28.0, 80, 60, STRIDE):
        d = T[:3, :3] @ dc
        t_in, t_out = ref.box_span(T[:3, 3], d, -0.12 * np.ones(3), 0.12 * np.ones(3))
        t0, t1 = max(0.5 / dc[2], t_in), min(5.0 / dc[2], t_out)
        n = max(0, math.ceil((t1 - t0) / VOXEL - 0.5))
        expected += 2 * math.log(2) * (1 - 0.5**n)
    got = np.asarray(all_volumetric_gains(belief, T, SENSOR, stride=STRIDE))[0]
    assert got[:2] == pytest.approx([expected, expected], rel=1e-4)
    assert got[2:].tolist() == [0.0, 0.0, 0.0]  # nothing occupied: no rear side, no proximity


def wall_volume():
    """A surface at x = 0 observed from -x (signed distances |x| <= 4 voxels, sigma 1 mm), carved in
    front of it, unknown behind."""
    x = np.asarray(Volume.create([-0.12] * 3, [0.12] * 3, VOXEL).centers())[..., 0]
    band = np.abs(x) <= 4 * VOXEL
    return grid_volume(np.where(band, -x, 0.0), np.where(band, 1e6, 0.0), x < -4 * VOXEL)


def test_rear_side_from_front_and_back():
    narrow = DepthSensor.primesense(Intrinsics(200.0, 200.0, 19.5, 14.5, 40, 30))  # 20 x 15 rays at stride 2
    belief = occupancy_belief(wall_volume())
    front, back = pose((1.0, 0.0, 0.0), 0.7), pose((-1.0, 0.0, 0.0), 0.7)  # beyond the min range
    oa, unobserved, count, entropy, _ = np.asarray(
        all_volumetric_gains(belief, np.stack([front, back]), narrow, stride=2)
    ).T
    assert count.tolist() == [0.0, 300.0]  # every ray from behind crosses unknown space into the wall
    assert entropy[0] == 0.0 and unobserved[0] == 0.0
    # each ray crosses 7 or 8 unknown voxels (x from 0.12 down to 0.04) before the occupied one
    assert 300 * 2 * math.log(2) * (1 - 0.5**7) <= entropy[1] <= 300 * 2 * math.log(2)
    assert unobserved[1] == pytest.approx(entropy[1], rel=1e-6) and oa[1] > entropy[1]


@pytest.mark.parametrize(
    "name", [VOLUMETRIC_GAINS[0]] + [pytest.param(n, marks=pytest.mark.slow) for n in VOLUMETRIC_GAINS[1:]]
)
def test_each_formulation_equals_its_column(mixed, name):
    """The single-formulation march (what a planner calls) equals the all-five march's column (one
    compilation each: the fast suite checks the first, ``-m slow`` the others)."""
    _, belief = mixed
    k = VOLUMETRIC_GAINS.index(name)
    both = np.asarray(all_volumetric_gains(belief, POSES, SENSOR, stride=STRIDE))[:, k]
    one = np.asarray(volumetric_gains(belief, POSES, SENSOR, name, stride=STRIDE))
    np.testing.assert_allclose(one, both, rtol=1e-6, atol=1e-6)


@pytest.mark.slow
def test_belief_without_rows(mixed):
    """A belief built by hand (no cached rows) scores as occupancy_belief's."""
    _, belief = mixed
    bare = OccupancyBelief(belief.p_occ, belief.unknown, belief.occupied, belief.proximity, belief.lower, VOXEL)
    np.testing.assert_allclose(
        np.asarray(all_volumetric_gains(bare, POSES, SENSOR, stride=STRIDE)),
        np.asarray(all_volumetric_gains(belief, POSES, SENSOR, stride=STRIDE)),
        rtol=1e-5,
        atol=1e-6,
    )


def test_traced_core_chunks_and_pose_forms(mixed, monkeypatch):
    """evaluate_volumetric inside a user's jit, over several view chunks and ray batches, with a padded
    per-view occluder, equals the checked entry; SE3 and (4, 4) poses; a NaN pose scores 0."""
    volume, belief = mixed
    occ_a, desc_a = hand(np.zeros(3))
    occ_b, desc_b = hand(np.array([-0.3, 0.15, 0.0]))
    poses = np.concatenate([POSES, POSES[:1]])
    occ = jax.tree_util.tree_map(lambda *leaves: jnp.stack(leaves), *[occ_a, occ_b, occ_a, occ_b, occ_b])
    expected = reference_gains(volume, poses, occluders=[desc_a, desc_b, desc_a, desc_b, desc_b])[:, 3]
    monkeypatch.setattr(gv, "LANES_PER_CHUNK", 600)  # 2 views per chunk, 3 chunks (one padding view)
    monkeypatch.setattr(gv, "RAY_BATCH", 64)  # several ray batches per chunk ...
    monkeypatch.setattr(gv, "_MIN_LEVEL", 8)  # ... each shrunk from 64 to 16 lanes once 16 rays are alive
    poses7 = jnp.asarray(jaxlie.SE3.from_matrix(poses).wxyz_xyz, jnp.float32)
    fn = jax.jit(lambda b, p, o: evaluate_volumetric(b, p, SENSOR, o, True, "rear_side_entropy", STRIDE))
    np.testing.assert_allclose(np.asarray(fn(belief, poses7, occ)), expected, rtol=1e-4, atol=1e-5)
    with_nan = poses7.at[1].set(jnp.nan)
    got = np.asarray(fn(belief, with_nan, occ))
    assert got[1] == 0.0 and got[0] == pytest.approx(expected[0], rel=1e-4)
    one = all_volumetric_gains(belief, POSES[2], SENSOR, stride=STRIDE)
    se3 = all_volumetric_gains(belief, jaxlie.SE3.from_matrix(POSES), SENSOR, stride=STRIDE)
    assert one.shape == (1, 5) and se3.shape == (4, 5)
    np.testing.assert_allclose(np.asarray(one)[0], np.asarray(se3)[2], rtol=1e-6)
    assert volumetric_gains(belief, np.zeros((0, 4, 4)), SENSOR, "occlusion_aware").shape == (0,)


def test_bad_input_raises_naming_the_argument(mixed):
    volume, belief = mixed
    with pytest.raises(ValueError, match="formulation"):
        volumetric_gains(belief, POSES, SENSOR, "entropy")
    with pytest.raises(ValueError, match="stride"):
        volumetric_gains(belief, POSES, SENSOR, "occlusion_aware", stride=0)
    bad = POSES.copy()
    bad[0, :3, :3] *= 2.0
    with pytest.raises(ValueError, match="T_obj_cams"):
        volumetric_gains(belief, bad, SENSOR, "occlusion_aware")
    with pytest.raises(ValueError, match="T_obj_cams"):
        volumetric_gains(belief, POSES[:, :3], SENSOR, "occlusion_aware")
    with pytest.raises(ValueError, match="belief"):
        volumetric_gains(volume, POSES, SENSOR, "occlusion_aware")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="sensor"):
        volumetric_gains(belief, POSES, SENSOR.intrinsics, "occlusion_aware")  # type: ignore[arg-type]
    occ = jax.tree_util.tree_map(lambda *leaves: jnp.stack(leaves), *[hand(np.zeros(3))[0]] * 3)
    with pytest.raises(ValueError, match="occluder"):
        volumetric_gains(belief, POSES, SENSOR, "occlusion_aware", occluder=occ)
    with pytest.raises(ValueError, match="occluder"):
        volumetric_gains(belief, POSES, SENSOR, "occlusion_aware", occluder="hand")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="volume"):
        occupancy_belief(belief)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="proximity_max"):
        occupancy_belief(volume, proximity_max=-0.01)
    assert isinstance(belief, OccupancyBelief)
