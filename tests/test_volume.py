"""Fusion, carving and the hand (paper Sec. III-B, Sec. IV, Fig. 3) against analytic geometry."""

import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest
import trimesh
from analytic import fibonacci_directions, look_at_matrix, sphere_depth
from mesh_render import render_depth, room

from nbvjax import DepthSensor, Volume, extract_mesh, integrate, integrate_frames
from nbvjax.geometry import Capsules, Occluder
from nbvjax.volume import EMPTY, OBSERVED, UNKNOWN, mark_empty

SENSOR = DepthSensor.primesense()
INTR = SENSOR.intrinsics
RADIUS = 0.05


def sphere_volume(voxel=0.004):
    return Volume.create([-0.1] * 3, [0.1] * 3, voxel)


def view(direction, distance=0.7):
    return look_at_matrix(-distance * np.asarray(direction, float), np.zeros(3))


def noisy(depth, rng, sigma):
    return np.where(depth > 0, depth + rng.normal(size=depth.shape) * sigma, 0.0).astype(np.float32)


def test_noisy_sphere_rms_within_half_a_voxel():
    rng = np.random.default_rng(1)
    voxel = 0.004
    vol = sphere_volume(voxel)
    for d in fibonacci_directions(12):
        T = view(d)
        depth = sphere_depth(T, np.zeros(3), RADIUS, INTR, room_radius=2.0)
        sigma = np.asarray(SENSOR.axial_sigma(np.maximum(depth, 0.5)))
        vol = integrate(vol, noisy(depth, rng, sigma), T, SENSOR)
    mesh = extract_mesh(vol)
    assert not mesh.hole_filled.any()
    rms = np.sqrt(np.mean((np.linalg.norm(mesh.vertices, axis=1) - RADIUS) ** 2))
    assert rms <= 0.5 * voxel, rms
    # Normals point out of the sphere.
    radial = mesh.vertices / np.linalg.norm(mesh.vertices, axis=1, keepdims=True)
    assert np.mean(np.sum(mesh.normals * radial, axis=1)) > 0.95


@pytest.mark.parametrize("n_views", [1, 4])
@pytest.mark.parametrize(
    "sigma, voxel, thin_walls", [(0.002, 0.004, False), (0.0015, 0.002, False), (0.0015, 0.002, True)]
)
def test_variance_follows_inverse_variance_fusion(n_views, sigma, voxel, thin_walls):
    """sigma^2 / N at the surface, for noise well below and near a voxel, and with the thin-wall band (whose
    voxel behind the surface misses part of the measurements: ``voxel_variance`` takes the front one's)."""
    sensor = DepthSensor.primesense(axial_c0=sigma, axial_c1=0.0, axial_c2=0.0, edge_variance_scale=1.0)
    rng = np.random.default_rng(2)
    T = view([0, 0, 1])
    clean = sphere_depth(T, np.zeros(3), RADIUS, INTR, room_radius=2.0)
    vol = sphere_volume(voxel)
    for _ in range(n_views):
        vol = integrate(vol, noisy(clean, rng, sigma), T, sensor, thin_walls=thin_walls)
    mesh = extract_mesh(vol)
    facing = (mesh.normals @ np.array([0, 0, -1.0]) > 0.7) & ~mesh.hole_filled
    assert facing.sum() > 100
    ratio = np.median(mesh.variance[facing]) / (sigma**2 / n_views)
    assert ratio == pytest.approx(1.0, rel=0.1)


def test_states_after_one_view_and_after_all_around():
    T = view([0, 0, 1])  # camera on -z looking along +z
    vol = sphere_volume()
    vol = integrate(vol, sphere_depth(T, np.zeros(3), RADIUS, INTR, room_radius=2.0), T, SENSOR)
    state = np.asarray(vol.state())
    centers = np.asarray(vol.centers())

    def state_at(p):
        idx = np.unravel_index(np.argmin(np.linalg.norm(centers - np.asarray(p), axis=-1)), state.shape)
        return state[idx]

    assert state_at([0, 0, -0.09]) == EMPTY  # between camera and surface
    assert state_at([0, 0, -0.075]) == EMPTY
    assert state_at([0, 0, -RADIUS]) == OBSERVED  # on the surface
    assert state_at([0, 0, 0.0]) == UNKNOWN  # inside, beyond the truncation band
    assert state_at([0, 0, 0.08]) == UNKNOWN  # behind the sphere
    assert state_at([0.09, 0.0, 0.0]) == EMPTY  # beside it, seen against the wall
    mesh = extract_mesh(vol)
    back = mesh.vertices[:, 2] > 0.01
    assert back.any()
    # The back is closed by hole-filled surface of sigma = 5 cm.
    assert np.all(mesh.hole_filled[back])
    np.testing.assert_allclose(np.sqrt(mesh.variance[back]), 0.05, rtol=1e-4)
    front = mesh.vertices[:, 2] < -0.03
    assert np.all(np.sqrt(mesh.variance[front]) < 0.005)
    # The hole-filled part extrudes the silhouette away from the camera up to the volume's far face,
    # where it is capped (outside the volume counts as empty): the mesh is closed.
    assert mesh.vertices[:, 2].max() > 0.095
    assert np.all(mesh.hole_filled[mesh.vertices[:, 2] > 0.095])
    assert mesh.to_trimesh().is_watertight

    for d in fibonacci_directions(20):
        Td = view(d)
        vol = integrate(vol, sphere_depth(Td, np.zeros(3), RADIUS, INTR, room_radius=2.0), Td, SENSOR)
    mesh = extract_mesh(vol)
    assert len(mesh.vertices) > 1000
    assert not mesh.hole_filled.any()
    assert np.sqrt(mesh.variance.max()) < 0.01


# --- Fig. 3: a finger pressed on a sphere ------------------------------------------------------------
FINGER_RADIUS = 0.012
FINGER_AXIS_Z = RADIUS + FINGER_RADIUS - 0.002  # pressed 2 mm into the object
FINGER = Occluder.from_parts(
    Capsules(
        jnp.array([[-0.04, 0.0, FINGER_AXIS_Z]]),
        jnp.array([[0.04, 0.0, FINGER_AXIS_Z]]),
        jnp.array([FINGER_RADIUS]),
    )
)


@pytest.fixture(scope="module")
def finger_frames():
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=RADIUS)
    finger = trimesh.creation.capsule(height=0.08, radius=FINGER_RADIUS, count=[48, 48])
    finger.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    finger.apply_translation([0, 0, FINGER_AXIS_Z])
    scene = [sphere, finger, room()]
    poses = [view(d, 0.6) for d in fibonacci_directions(24)]
    depths = np.stack([render_depth(scene, T, INTR) for T in poses])
    return depths, np.stack(poses).astype(np.float32)


def fuse_finger(frames, occluder, mark):
    depths, poses = frames
    vol = Volume.create([-0.08] * 3, [0.08] * 3, 0.0025)
    occluders = None
    if occluder is not None:
        occluders = jax_tile(occluder, len(depths))
    return integrate_frames(vol, depths, poses, SENSOR, occluders, t_hand=0.008, mark_occluder_empty=mark)


def jax_tile(tree, n):
    import jax

    return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), tree)


@pytest.mark.slow
def test_fig3_hand_handling(finger_frames):
    a = extract_mesh(fuse_finger(finger_frames, None, False))
    b = extract_mesh(fuse_finger(finger_frames, FINGER, False))
    c = extract_mesh(fuse_finger(finger_frames, FINGER, True))
    finger_sd = lambda m: np.asarray(FINGER.signed_distance(jnp.asarray(m.vertices)))
    top = FINGER_AXIS_Z + FINGER_RADIUS

    # (a) All measurements fused: the finger becomes part of the object, confidently.
    assert a.vertices[:, 2].max() > top - 0.004
    on_finger_a = (np.abs(finger_sd(a)) < 0.003) & (a.vertices[:, 2] > RADIUS + 0.004)
    assert on_finger_a.sum() > 50 and not a.hole_filled[on_finger_a].any()

    # (b) Carve-only: nothing observed is left on the finger, but unknown space inside it protrudes.
    observed_b = ~b.hole_filled
    near_finger_b = np.abs(finger_sd(b)) < 0.004
    assert not np.any(observed_b & near_finger_b & (b.vertices[:, 2] > RADIUS + 0.004))
    assert b.vertices[:, 2].max() > top - 0.006

    # (c) Hand volume marked empty: no protrusion, and the region under the finger is uncertain.
    assert c.vertices[:, 2].max() < RADIUS + 0.004
    contact = np.linalg.norm(c.vertices - np.array([0, 0, RADIUS]), axis=1) < 0.006
    assert contact.sum() > 5
    assert np.all(np.sqrt(c.variance[contact]) > 0.02)
    far = c.vertices[:, 2] < 0.0
    assert np.all(np.sqrt(c.variance[far]) < 0.01)


# 50^3 (slab by slab) and 80^3 (whole 8^3 bricks; only with -m slow)
@pytest.mark.parametrize("voxel", [0.004, pytest.param(0.0025, marks=pytest.mark.slow)])
def test_mark_empty_clears_voxels_inside_the_hand(voxel):
    vol = sphere_volume(voxel)
    T = view([0, 0, -1])  # from above
    vol = integrate(vol, sphere_depth(T, np.zeros(3), RADIUS, INTR, room_radius=2.0), T, SENSOR)
    assert np.asarray(vol.observed).any()
    marked = mark_empty(vol, FINGER)
    inside = np.asarray(FINGER.signed_distance(vol.centers())) < 0
    assert inside.sum() > 10
    assert np.all(np.asarray(marked.empty)[inside]) and np.all(np.asarray(marked.weight)[inside] == 0)
    np.testing.assert_array_equal(np.asarray(marked.weight)[~inside], np.asarray(vol.weight)[~inside])


def test_integrate_frames_equals_sequential_integrate():
    poses = [view(d) for d in fibonacci_directions(3)]
    depths = [sphere_depth(T, np.zeros(3), RADIUS, INTR, room_radius=2.0).astype(np.float32) for T in poses]
    seq = sphere_volume()
    for depth, T in zip(depths, poses):
        seq = integrate(seq, depth, T, SENSOR)
    scan = integrate_frames(sphere_volume(), np.stack(depths), np.stack(poses).astype(np.float32), SENSOR)
    np.testing.assert_allclose(np.asarray(scan.sdf), np.asarray(seq.sdf), atol=1e-6)
    np.testing.assert_allclose(np.asarray(scan.weight), np.asarray(seq.weight), rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(scan.empty), np.asarray(seq.empty))


def test_pose_as_jaxlie_se3_equals_matrix():
    T = view(np.array([0.3, 0.2, 0.9]) / np.linalg.norm([0.3, 0.2, 0.9]))
    depth = sphere_depth(T, np.zeros(3), RADIUS, INTR, room_radius=2.0).astype(np.float32)
    a = integrate(sphere_volume(), depth, T, SENSOR)
    b = integrate(sphere_volume(), depth, jaxlie.SE3.from_matrix(jnp.asarray(T, jnp.float32)), SENSOR)
    np.testing.assert_allclose(np.asarray(a.sdf), np.asarray(b.sdf), atol=1e-6)


# --- bad input, persistence --------------------------------------------------------------------------
def test_invalid_depth_values_are_ignored():
    T = view([0, 0, 1])
    depth = sphere_depth(T, np.zeros(3), RADIUS, INTR, room_radius=2.0).astype(np.float32)
    masked = depth.copy()
    spoiled = depth.copy()
    rng = np.random.default_rng(3)
    idx = rng.choice(depth.size, 4000, replace=False)
    for k, bad in enumerate([0.0, -0.5, np.nan, np.inf]):
        sel = idx[k::4]
        masked.flat[sel] = 0.0
        spoiled.flat[sel] = bad
    a = integrate(sphere_volume(), masked, T, SENSOR)
    b = integrate(sphere_volume(), spoiled, T, SENSOR)
    for field in ("sdf", "weight", "empty"):
        np.testing.assert_array_equal(np.asarray(getattr(a, field)), np.asarray(getattr(b, field)))
    assert np.all(np.isfinite(np.asarray(b.sdf))) and np.all(np.isfinite(np.asarray(b.weight)))


def test_bad_inputs_raise_clear_errors():
    vol = sphere_volume(0.01)
    T = view([0, 0, 1])
    depth = np.zeros((480, 640), np.float32)
    with pytest.raises(ValueError, match="depth must have shape"):
        integrate(vol, depth[:-1], T, SENSOR)
    with pytest.raises(ValueError, match="depth must have a floating dtype"):
        integrate(vol, depth.astype(np.uint16), T, SENSOR)
    with pytest.raises(ValueError, match="T_obj_cam must have shape"):
        integrate(vol, depth, T[:3], SENSOR)
    skew = T.copy()
    skew[:3, :3] *= 1.1
    with pytest.raises(ValueError, match="T_obj_cam is not rigid"):
        integrate(vol, depth, skew, SENSOR)
    mirror = T.copy()
    mirror[:3, 0] *= -1
    with pytest.raises(ValueError, match="T_obj_cam is not rigid"):
        integrate(vol, depth, mirror, SENSOR)
    nan_pose = T.copy()
    nan_pose[0, 3] = np.nan
    with pytest.raises(ValueError, match="T_obj_cam must be finite"):
        integrate(vol, depth, nan_pose, SENSOR)
    # Wrong argument types on purpose below (the ValueError is the test).
    with pytest.raises(ValueError, match="sensor must be a DepthSensor"):
        integrate(vol, depth, T, None)  # pyright: ignore[reportArgumentType]
    with pytest.raises(ValueError, match="occluder must be an Occluder"):
        integrate(vol, depth, T, SENSOR, occluder="hand")  # pyright: ignore[reportArgumentType]
    with pytest.raises(ValueError, match="t_hand"):
        integrate(vol, depth, T, SENSOR, FINGER, t_hand=-1.0)
    with pytest.raises(ValueError, match="T_obj_cams must have one pose per frame"):
        integrate_frames(vol, np.stack([depth, depth]), np.stack([T] * 3), SENSOR)
    with pytest.raises(ValueError, match="upper must exceed lower"):
        Volume.create([0, 0, 0], [1, -1, 1], 0.1)
    with pytest.raises(ValueError, match="voxel_size"):
        Volume.create([0, 0, 0], [1, 1, 1], 0.0)
    with pytest.raises(ValueError, match="truncation"):
        Volume.create([0, 0, 0], [1, 1, 1], 0.1, truncation=0.01)


def test_empty_volume_gives_empty_mesh():
    vol = sphere_volume(0.01)
    for mesh in (extract_mesh(vol), extract_mesh(vol, fill_holes=False)):
        assert mesh.is_empty and mesh.vertices.shape == (0, 3) and mesh.faces.shape == (0, 3)
    # Only carved and unknown space: a hole-filled surface, but no plain TSDF surface.
    from nbvjax.volume import carve

    T = view([0, 0, 1])
    carved_only = carve(vol, sphere_depth(T, np.zeros(3), RADIUS, INTR, room_radius=2.0).astype(np.float32), T, SENSOR)
    assert not np.asarray(carved_only.observed).any() and np.asarray(carved_only.empty).any()
    holes = extract_mesh(carved_only)
    assert not holes.is_empty and holes.hole_filled.all()
    assert extract_mesh(carved_only, fill_holes=False).is_empty
    carved = integrate(vol, np.full((480, 640), 2.0, np.float32), view([0, 0, 1]), SENSOR)
    assert np.asarray(carved.empty).all()
    assert extract_mesh(carved).is_empty


def test_save_load_round_trips_bit_for_bit(tmp_path):
    T = view([0, 0, 1])
    vol = integrate(
        sphere_volume(), sphere_depth(T, np.zeros(3), RADIUS, INTR, room_radius=2.0).astype(np.float32), T, SENSOR
    )
    for compress in (True, False):
        path = tmp_path / f"vol_{compress}.npz"
        vol.save(path, compress=compress)
        back = Volume.load(path)
        for field in ("lower", "sdf", "weight", "empty"):
            a, b = np.asarray(getattr(vol, field)), np.asarray(getattr(back, field))
            assert a.dtype == b.dtype and a.tobytes() == b.tobytes()
        assert (back.voxel_size, back.truncation) == (vol.voxel_size, vol.truncation)
    assert (tmp_path / "vol_True.npz").stat().st_size < (tmp_path / "vol_False.npz").stat().st_size
    bogus = tmp_path / "bogus.npz"
    np.savez(bogus, x=np.zeros(3))
    with pytest.raises(ValueError, match="not an nbvjax volume"):
        Volume.load(bogus)
    with pytest.raises(ValueError, match="is not a file"):
        Volume.load(tmp_path / "missing.npz")


def test_carve_marks_space_in_front_empty_without_adding_data():
    from nbvjax.volume import carve

    T = view([0, 0, 1])
    depth = sphere_depth(T, np.zeros(3), RADIUS, INTR, room_radius=2.0).astype(np.float32)
    carved = carve(sphere_volume(), depth, T, SENSOR)
    fused = integrate(sphere_volume(), depth, T, SENSOR)
    assert not np.asarray(carved.observed).any()
    # Carve-only measurements empty everything in front of the surface, the band included.
    empty_c, empty_f = np.asarray(carved.empty), np.asarray(fused.empty)
    assert np.all(empty_c >= empty_f) and empty_c.sum() > empty_f.sum()
    centers = np.asarray(carved.centers())
    behind = np.linalg.norm(centers, axis=-1) < RADIUS - 0.005
    assert not empty_c[behind].any()


@pytest.mark.parametrize("upper", [0.064, 0.07])  # a whole number of 8^3 bricks (brick path) and not (dense path)
def test_a_frame_without_valid_pixels_leaves_the_volume_as_it_was(upper):
    T = view([0, 0, 1])
    depth = sphere_depth(T, np.zeros(3), RADIUS, INTR, room_radius=2.0)
    vol = integrate(Volume.create(np.full(3, -0.064), np.full(3, upper), 0.002), depth, T, SENSOR)
    assert np.asarray(vol.observed).any() and np.asarray(vol.empty).any()
    blank = np.zeros_like(depth)
    for after in (
        integrate(vol, blank, T, SENSOR),
        integrate_frames(
            vol, jnp.stack([jnp.asarray(blank)] * 2), jnp.stack([jnp.asarray(T, jnp.float32)] * 2), SENSOR
        ),
    ):
        for name in ("sdf", "weight", "empty"):
            np.testing.assert_array_equal(
                np.asarray(getattr(after, name)), np.asarray(getattr(vol, name)), err_msg=name
            )


def test_carve_only_pixels_carve_and_the_others_fuse():
    """``integrate_frames(carve_only=)``: a voxel takes its update from its own pixel, so a frame whose left
    half only carves equals carving the left half and fusing the right (no edge weighting; the weights away
    from the split line, where the halves' incidence estimates differ)."""
    from nbvjax.volume import carve

    sensor = DepthSensor.primesense(edge_variance_scale=1.0)
    T = view([0.3, 0.2, 1.0])
    depth = sphere_depth(T, np.zeros(3), RADIUS, INTR, room_radius=2.0).astype(np.float32)
    left = np.zeros(depth.shape, bool)
    left[:, : INTR.width // 2] = True
    got = integrate_frames(sphere_volume(), depth[None], T[None].astype(np.float32), sensor, carve_only=left[None])
    carved = carve(sphere_volume(), np.where(left, depth, 0.0), T, sensor)
    ref = integrate(carved, np.where(left, 0.0, depth), T, sensor)
    centres_cam = (np.asarray(ref.centers()) - T[:3, 3]) @ T[:3, :3]
    u = INTR.fx * centres_cam[..., 0] / centres_cam[..., 2] + INTR.cx
    away = np.abs(u - INTR.width / 2) > 4
    np.testing.assert_allclose(np.asarray(got.sdf)[away], np.asarray(ref.sdf)[away], atol=1e-6)
    np.testing.assert_allclose(np.asarray(got.weight)[away], np.asarray(ref.weight)[away], rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(got.weight) > 0, np.asarray(ref.weight) > 0)
    np.testing.assert_array_equal(np.asarray(got.empty), np.asarray(ref.empty))
    weight = np.asarray(got.weight)
    assert weight[u > INTR.width / 2 + 4].any() and not weight[u < INTR.width / 2 - 4].any()
    none = integrate_frames(sphere_volume(), depth[None], T[None].astype(np.float32), sensor)
    all_false = integrate_frames(
        sphere_volume(), depth[None], T[None].astype(np.float32), sensor, carve_only=np.zeros((1, *depth.shape), bool)
    )
    for a, b in ((none.sdf, all_false.sdf), (none.weight, all_false.weight), (none.empty, all_false.empty)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(ValueError, match="carve_only"):
        integrate_frames(sphere_volume(), depth[None], T[None].astype(np.float32), sensor, carve_only=left)
