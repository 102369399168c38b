"""Frame-to-model registration (nbvjax.tracking) against simulated frames with known poses.

The model is fused from frames rendered at their true poses (``nbvjax.sim``; analytic depth for the
plane and sphere); a new frame is then registered from a guess perturbed by a known rigid motion and
the estimate is compared with the true pose. Errors are measured on the object: the estimate maps the
frame's points to E x_true with E = T_est T_true^-1, so the translation error is |E c - c| at the
model's centre c and the rotation error is the angle of E (both computed here with NumPy/SciPy).

All models share one grid (60^3 voxels of 2.5 mm) and one small sensor (160x120), so each jitted
program compiles once for the whole file.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest
from analytic import camera_rays, fibonacci_directions, look_at_matrix, sphere_depth
from scipy.spatial.transform import Rotation

from nbvjax.camera import Intrinsics
from nbvjax.geometry import Boxes, Occluder
from nbvjax.raycast import surface_field
from nbvjax.sensor import DepthSensor
from nbvjax.sim import Room, make_scene, object_body, render
from nbvjax.sim.objects import box
from nbvjax.tracking import TrackingConfig, register_frame, register_frames, register_wide
from nbvjax.volume import Volume, integrate_frames

SENSOR = DepthSensor.primesense(Intrinsics(300.0, 300.0, 79.5, 59.5, 160, 120))
VOXEL = 0.0025
GRID = 60  # not a multiple of 8: the dense fusion path, which compiles in a fraction of the brick path's time
N_VIEWS = 12
DISTANCE = 0.6
CONFIG = TrackingConfig(
    model_stride=2, strides=(1,), iterations=(20,), max_distance=(0.02,)
)  # one level compiles fastest
COARSE_TO_FINE = CONFIG.replace(strides=(4, 1), iterations=(12, 12), max_distance=(0.03, 0.01))
BOX = object_body(box((0.08, 0.06, 0.11)))
CENTRE = np.array([0.0, 0.0, 0.055])
ROOM = Room(center=tuple(CENTRE), half_extents=(2.0, 2.0, 2.0))
CORNER = -np.array([1.0, 0.8, 0.9]) / np.linalg.norm([1.0, 0.8, 0.9])  # sees three faces of the box


def camera(direction, target=CENTRE, distance=DISTANCE):
    """T_obj_cam of a camera ``distance`` from ``target`` looking along ``direction``."""
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    return look_at_matrix(target - distance * d, target)


def perturbed(T_obj_cam, translation, rotation_deg, seed, centre=CENTRE):
    """The camera pose with the object frame moved by a known rigid motion: a rotation of
    ``rotation_deg`` about a random axis through ``centre`` and a translation of ``translation`` m."""
    rng = np.random.default_rng(seed)
    axis, shift = rng.standard_normal(3), rng.standard_normal(3)
    R = Rotation.from_rotvec(math.radians(rotation_deg) * axis / np.linalg.norm(axis)).as_matrix()
    D = np.eye(4)
    D[:3, :3] = R
    D[:3, 3] = centre + translation * shift / np.linalg.norm(shift) - R @ centre
    return D @ T_obj_cam


def pose_error(T_est, T_true, centre=CENTRE):
    """(translation at ``centre`` in m, rotation in degrees) of E = T_est T_true^-1."""
    E = np.asarray(T_est, np.float64) @ np.linalg.inv(T_true)
    moved = E[:3, :3] @ centre + E[:3, 3] - centre
    return float(np.linalg.norm(moved)), float(np.degrees(Rotation.from_matrix(E[:3, :3]).magnitude()))


def summary(result):
    """The scalar fields of a Registration, for assertion messages."""
    names = ("residual", "inlier_fraction", "inliers", "condition", "iterations", "converged")
    return {name: np.asarray(getattr(result, name)).tolist() for name in names}


def fuse(depths, poses, lower):
    volume = Volume.create(lower, np.asarray(lower) + GRID * VOXEL, VOXEL)
    volume = integrate_frames(volume, jnp.asarray(np.stack(depths)), jnp.asarray(np.stack(poses), jnp.float32), SENSOR)
    return surface_field(volume)


def render_box(T_obj_cam, hand=None, noise=False, seed=0):
    scene = make_scene(BOX, T_obj_cam, T_world_obj=np.eye(4), table=None, room=ROOM, hand=hand)
    return render(scene, SENSOR, noise=noise, rng=seed).depth


@pytest.fixture(scope="module")
def box_model():
    """The box fused from 12 noise-free frames at their true poses (object frame = world frame)."""
    poses = [camera(d) for d in fibonacci_directions(N_VIEWS)]
    return fuse([render_box(T) for T in poses], poses, CENTRE - GRID * VOXEL / 2)


def plane_depth(T_obj_cam):
    """z-depth of the plane z = 0 (object frame) seen from ``T_obj_cam``; 0 where the ray misses it."""
    intr = SENSOR.intrinsics
    rays = camera_rays(intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height) @ T_obj_cam[:3, :3].T
    s = -T_obj_cam[2, 3] / np.where(np.abs(rays[..., 2]) > 1e-9, rays[..., 2], np.inf)
    return np.where(s > 0, s, 0.0).astype(np.float32)


def test_recovers_a_perturbed_pose(box_model):
    T_true = camera(CORNER)
    depth = render_box(T_true)
    for seed in range(2):
        guess = perturbed(T_true, 0.01, 3.0, seed)
        assert pose_error(guess, T_true)[0] > 0.009
        result = register_frame(box_model, depth, guess.astype(np.float32), SENSOR, config=CONFIG)
        dt, dr = pose_error(result.T_obj_cam, T_true)
        assert bool(result.converged), summary(result)
        assert dt <= 0.001 and dr <= 0.1, (dt, dr)
        assert float(result.residual) < 0.001
        assert float(result.inlier_fraction) > 0.9
        assert int(result.iterations) >= 2


def test_noisy_frame_close_to_the_truth(box_model):
    T_true = camera(CORNER)
    depth = render_box(T_true, noise=True, seed=3)
    result = register_frame(box_model, depth, perturbed(T_true, 0.01, 3.0, 5).astype(np.float32), SENSOR, config=CONFIG)
    dt, dr = pose_error(result.T_obj_cam, T_true)
    assert bool(result.converged)
    # ~2,500 samples of ~1.5 mm noise on a small image: the rotation is good to ~0.1-0.3 degrees here
    assert dt <= 0.001 and dr <= 0.5, (dt, dr)


def palm():
    """A plate 4 mm thick lying on the box's +x face (object frame), in view of the corner camera: its
    measured surface is 4 mm off the face, close enough to pull the fit if it were taken for the box."""
    T = np.eye(4)
    T[:3, 3] = [0.04 + 0.002, 0.0, 0.07]
    return Occluder.from_parts(
        boxes=Boxes(jnp.asarray(T[None], jnp.float32), jnp.asarray([[0.002, 0.025, 0.03]], jnp.float32))
    )


@pytest.mark.slow
def test_hand_pixels_do_not_pull_the_estimate(box_model):
    T_true = camera(CORNER)
    hand = palm()
    depth = render_box(T_true, hand=hand)
    assert np.mean(render_box(T_true) != depth) > 0.01  # the palm hides part of the box
    guess = perturbed(T_true, 0.01, 3.0, 7).astype(np.float32)
    with_hand = register_frame(box_model, depth, guess, SENSOR, hand, config=CONFIG)
    without = register_frame(box_model, depth, guess, SENSOR, config=CONFIG)
    dt, dr = pose_error(with_hand.T_obj_cam, T_true)
    assert bool(with_hand.converged), summary(with_hand)
    assert dt <= 0.001 and dr <= 0.15, (dt, dr)  # the palm hides part of a face: a little less data
    dt_without, dr_without = pose_error(without.T_obj_cam, T_true)
    assert dt_without > 0.001 or dr_without > 0.5, (dt_without, dr_without)  # taken for the box, it pulls


def test_hole_filled_surface_is_not_used():
    """A model fused only from the +x+y+z side: the faces a camera on the other side sees are hole-fill
    (never measured), so the frame finds nothing to register to."""
    rng = np.random.default_rng(0)
    directions = CORNER + 0.25 * rng.standard_normal((N_VIEWS, 3))
    poses = [camera(d) for d in directions]
    model = fuse([render_box(T) for T in poses], poses, CENTRE - GRID * VOXEL / 2)
    T_true = camera(-CORNER)
    result = register_frame(
        model, render_box(T_true), perturbed(T_true, 0.005, 2.0, 4).astype(np.float32), SENSOR, config=CONFIG
    )
    assert float(result.inlier_fraction) < CONFIG.min_inlier_fraction, summary(result)
    assert not bool(result.converged)


def test_plane_is_not_converged():
    target = np.zeros(3)
    poses = [camera(d, target) for d in fibonacci_directions(2 * N_VIEWS)[N_VIEWS:]]  # all from above (z > 0)
    poses = [T for T in poses if T[2, 3] > 0.2][:N_VIEWS]
    poses += poses[: N_VIEWS - len(poses)]
    model = fuse([plane_depth(T) for T in poses], poses, target - GRID * VOXEL / 2)
    T_true = camera([0.2, -0.1, -1.0], target)
    guess = perturbed(T_true, 0.005, 2.0, 1, target)
    result = register_frame(model, plane_depth(T_true), guess.astype(np.float32), SENSOR, config=CONFIG)
    assert float(result.inlier_fraction) >= CONFIG.min_inlier_fraction, summary(result)  # plenty of data, ...
    assert int(result.inliers) >= CONFIG.min_inliers
    assert float(result.condition) < CONFIG.min_condition  # ... but slides and spins in the plane are unseen
    assert not bool(result.converged)
    # Its data information (object frame, about the origin on the plane z = 0) sees z and the tilts only.
    info = np.asarray(result.information, np.float64)
    seen = info[2, 2]
    for k, lever in ((0, 1.0), (1, 1.0), (5, 0.05)):  # slide x, slide y, spin about z (m per rad at 5 cm)
        assert info[k, k] / lever**2 < 0.01 * seen, (k, info[k, k], seen)
    assert info[3, 3] / 0.05**2 > 0.1 * seen and info[4, 4] / 0.05**2 > 0.1 * seen


def test_sphere_is_not_converged():
    target, radius = np.zeros(3), 0.05
    poses = [camera(d, target) for d in fibonacci_directions(N_VIEWS)]
    depths = [sphere_depth(T, target, radius, SENSOR.intrinsics, room_radius=2.0).astype(np.float32) for T in poses]
    model = fuse(depths, poses, target - GRID * VOXEL / 2)
    T_true = camera([0.3, 0.5, -0.8], target)
    depth = sphere_depth(T_true, target, radius, SENSOR.intrinsics, room_radius=2.0).astype(np.float32)
    result = register_frame(
        model, depth, perturbed(T_true, 0.005, 3.0, 2, target).astype(np.float32), SENSOR, config=CONFIG
    )
    assert float(result.inlier_fraction) >= CONFIG.min_inlier_fraction, summary(result)
    assert int(result.inliers) >= CONFIG.min_inliers
    assert float(result.condition) < CONFIG.min_condition  # rotations about the centre are unseen
    assert not bool(result.converged)
    assert pose_error(result.T_obj_cam, T_true, target)[0] < 0.002  # the centre itself is found


@pytest.mark.slow  # its own jitted program (about 20-30 s of compilation here)
def test_register_frames_matches_register_frame(box_model):
    T_a, T_b = camera(CORNER), camera([-0.9, 0.7, -0.8])
    depths = np.stack([render_box(T_a), render_box(T_b)])
    guesses = np.stack([perturbed(T_a, 0.008, 2.0, 11), perturbed(T_b, 0.008, 2.0, 12)]).astype(np.float32)
    batch = register_frames(box_model, depths, guesses, SENSOR, config=COARSE_TO_FINE)
    assert batch.T_obj_cam.shape == (2, 4, 4) and batch.converged.shape == (2,)
    for k in range(2):
        single = register_frame(box_model, depths[k], guesses[k], SENSOR, config=COARSE_TO_FINE)
        np.testing.assert_allclose(np.asarray(batch.T_obj_cam[k]), np.asarray(single.T_obj_cam), atol=2e-4)
        assert bool(batch.converged[k]) == bool(single.converged)
    dt, dr = pose_error(batch.T_obj_cam[0], T_a)  # the coarse-to-fine levels, batched
    assert bool(batch.converged[0]) and dt <= 0.001 and dr <= 0.1, (dt, dr)


@pytest.mark.slow  # its own jitted program (the ray cast is shared with register_frame)
def test_register_wide_after_a_slip(box_model):
    T_true = camera(CORNER)
    depth = render_box(T_true)
    guess = perturbed(T_true, 0.01, 5.0, 21).astype(np.float32)
    result = register_wide(box_model, depth, guess, SENSOR, config=CONFIG, n_starts=8)
    assert result.T_obj_cam.shape == (4, 4)
    dt, dr = pose_error(result.T_obj_cam, T_true)
    assert bool(result.converged)
    assert dt <= 0.001 and dr <= 0.1, (dt, dr)


@pytest.mark.slow  # the wide basin's program with a prior
def test_register_wide_with_a_prior_picks_its_basin_where_the_frame_sees_one_face(box_model):
    """Seen square on, the box's top face fixes only its depth and tilt: without a prior every start fails
    the conditioning test; with the prediction's spread as a prior centred on the guess, the basin converges
    and recovers what the face shows. (What it does not show, the slide and the spin, the registration's
    ``information`` leaves to the prediction when the scan fuses: ``registration_information``.)"""
    T_true = camera([0.0, 0.0, -1.0])
    depth = render_box(T_true)
    guess = perturbed(T_true, 0.008, 3.0, 5).astype(np.float32)
    plain = register_wide(box_model, depth, guess, SENSOR, config=CONFIG, n_starts=8)
    assert not bool(plain.converged), summary(plain)
    result = register_wide(box_model, depth, guess, SENSOR, config=CONFIG, n_starts=8, prior_sigma=(0.015, 0.14))
    assert bool(result.converged), summary(result)

    def motion(T):  # E = T T_true^-1: translation at the centre (m) and rotation vector (rad)
        E = np.asarray(T, np.float64) @ np.linalg.inv(T_true)
        return E[:3, :3] @ CENTRE + E[:3, 3] - CENTRE, Rotation.from_matrix(E[:3, :3]).as_rotvec()

    (t, w), (t_guess, w_guess) = motion(result.T_obj_cam), motion(guess)
    assert abs(t[2]) <= 0.001 and math.degrees(float(np.linalg.norm(w[:2]))) <= 0.15, (t, w)  # depth and tilt
    assert abs(t_guess[2]) > 0.002 or np.linalg.norm(w_guess[:2]) > math.radians(1.0)  # which the guess had wrong


def test_bad_input_raises(box_model):
    T = camera(CORNER).astype(np.float32)
    depth = np.zeros((SENSOR.intrinsics.height, SENSOR.intrinsics.width), np.float32)
    bad = T.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="T_obj_cam_guess"):
        register_frame(box_model, depth, bad, SENSOR)
    sheared = T.copy()
    sheared[:3, :3] *= 1.1
    with pytest.raises(ValueError, match="T_obj_cam_guess"):
        register_frame(box_model, depth, sheared, SENSOR)
    with pytest.raises(ValueError, match="T_obj_cam_guess"):
        register_wide(box_model, depth, np.eye(3, dtype=np.float32), SENSOR)
    with pytest.raises(ValueError, match="depth"):
        register_frame(box_model, depth[:-1], T, SENSOR)
    with pytest.raises(ValueError, match="depth"):
        register_frame(box_model, depth.reshape(-1), T, SENSOR)
    with pytest.raises(ValueError, match="depth"):
        register_frame(box_model, depth.astype(np.uint16), T, SENSOR)
    with pytest.raises(ValueError, match="T_obj_cam_guesses"):
        register_frames(box_model, np.stack([depth, depth]), T[None], SENSOR)
    with pytest.raises(ValueError, match="field"):
        register_frame(None, depth, T, SENSOR)  # pyright: ignore[reportArgumentType]
    with pytest.raises(ValueError, match="iterations"):
        TrackingConfig(strides=(4, 2), iterations=(3,), max_distance=(0.01, 0.01))


def test_plane_with_a_kinematic_prior_keeps_the_guess_where_the_data_is_blind():
    """With a prior the estimate is the maximum a posteriori pose: the plane's distance (seen) is
    corrected, its in-plane slide (unseen) stays where the guess put it, and the frame converges."""
    target = np.zeros(3)
    poses = [camera(d, target) for d in fibonacci_directions(2 * N_VIEWS)[N_VIEWS:]]
    poses = [T for T in poses if T[2, 3] > 0.2][:N_VIEWS]
    poses += poses[: N_VIEWS - len(poses)]
    model = fuse([plane_depth(T) for T in poses], poses, target - GRID * VOXEL / 2)
    T_true = camera([0.2, -0.1, -1.0], target)
    shift = np.eye(4)
    shift[:3, 3] = [0.004, 0.0, 0.004]  # 4 mm along the plane (x) and 4 mm off it (z), object frame
    guess = (shift @ T_true).astype(np.float32)
    plain = register_frame(model, plane_depth(T_true), guess, SENSOR, config=CONFIG)
    result = register_frame(model, plane_depth(T_true), guess, SENSOR, config=CONFIG, prior_sigma=(0.002, 0.002))
    assert not bool(plain.converged) and bool(result.converged), (summary(plain), summary(result))
    E = np.asarray(result.T_obj_cam, np.float64) @ np.linalg.inv(T_true)
    assert abs(E[2, 3]) < 5e-4, E[:3, 3]  # the distance to the plane is measured
    assert abs(E[0, 3] - 0.004) < 1e-3 and abs(E[1, 3]) < 1e-3, E[:3, 3]  # the slide is the prior's
    assert pose_error(result.T_obj_cam, guess, target)[1] < 0.2  # no spin appears from nowhere
    with pytest.raises(ValueError, match="prior_sigma"):
        register_frame(model, plane_depth(T_true), guess, SENSOR, prior_sigma=(0.002, -1.0))


@pytest.mark.slow  # renders the WAM at 640x480 and compiles the hand registration (~30 s here)
def test_register_to_hand_recovers_a_perturbed_camera():
    import jax

    from nbvjax.robots import wam_default_configuration
    from nbvjax.sim.rig import RobotRig
    from nbvjax.tracking.hand import register_to_hand

    sensor = DepthSensor.primesense()
    rig = RobotRig()
    q = np.asarray(wam_default_configuration(rig.robot), np.float64)
    st = rig.state(q)
    hand = st.T_world_hand[:3, 3]
    T_world_cam = look_at_matrix(hand + np.array([0.0, -0.7, -0.15]), hand - np.array([0.0, 0.0, 0.1]))
    T_hand_obj = np.eye(4)
    T_hand_obj[2, 3] = 0.04
    depth = render(rig.scene(q, "bottle", T_hand_obj=T_hand_obj, T_world_cam=T_world_cam), sensor, noise=False).depth
    occluders = jax.tree_util.tree_map(lambda a: jnp.asarray(a)[None], st.hand)  # world frame, one frame
    guess = perturbed(T_world_cam, 0.015, 2.0, 3, hand)[None].astype(np.float32)
    result = register_to_hand(occluders, depth[None], guess, sensor)
    dt, dr = pose_error(result.T_obj_cam[0], T_world_cam, hand)
    assert bool(result.converged[0]) and dt <= 0.002 and dr <= 0.3, (dt, dr, summary(result))
    with pytest.raises(ValueError, match="depths"):
        register_to_hand(occluders, depth[None, :10], guess, sensor)


def test_data_information_is_the_residual_gradient_outer_product():
    """``data_information`` against central differences (float64, scipy's rotation) of the point-to-plane
    residuals n . (R(w) x + t - p) at random pairs, weights huber / variance over the inliers."""
    import jax.numpy as jnp
    from scipy.spatial.transform import Rotation

    from nbvjax.tracking.solve import Pairs, data_information

    rng = np.random.default_rng(4)
    n_pairs = 50
    x = rng.normal(0.0, 0.05, (3, n_pairs))
    normal = rng.normal(size=(3, n_pairs))
    normal /= np.linalg.norm(normal, axis=0)
    huber, variance = rng.uniform(0.3, 1.0, n_pairs), rng.uniform(1e-7, 4e-6, n_pairs)
    inlier = rng.uniform(size=n_pairs) > 0.2
    pr = Pairs(
        jnp.asarray(x),
        jnp.asarray(normal),
        jnp.zeros(n_pairs),
        jnp.asarray(huber),
        jnp.zeros(n_pairs),
        jnp.asarray(inlier),
        jnp.ones(n_pairs, bool),
        jnp.asarray(variance),
    )
    info = np.asarray(data_information(pr), np.float64)

    def residuals(xi):  # the motion (translation xi[:3], rotation vector xi[3:]) of the object frame
        moved = Rotation.from_rotvec(xi[3:]).apply(x.T).T + xi[:3, None]
        return np.einsum("an,an->n", normal, moved)

    h = 1e-5
    G = np.stack([(residuals(h * e) - residuals(-h * e)) / (2 * h) for e in np.eye(6)], axis=1)  # (n, 6)
    w = np.where(inlier, huber / variance, 0.0)
    np.testing.assert_allclose(info, G.T @ (w[:, None] * G), rtol=1e-4, atol=1e-3 * np.abs(info).max())


@pytest.mark.slow  # the wide basin's program (~20 s here)
def test_wide_support_counts_what_the_pose_explains(box_model):
    """``wide_support`` (the wide basin's choice) is the truncated-quadratic sum over inliers of
    1 - (r / g)^2, checked against the pairs summed in NumPy; at a pose slid 8 mm along the box's long
    axis (its side faces still fit where they overlap) it is lower than at the truth."""
    import jaxlie

    from nbvjax.tracking.measure import sample_depth
    from nbvjax.tracking.model import predict_model
    from nbvjax.tracking.register import wide_support
    from nbvjax.tracking.solve import Scene, pairs, summarize

    config = CONFIG.replace(huber=1e6)  # unit Huber weights: the score is then exactly the sum below
    T_true = camera(CORNER)
    depth = jnp.asarray(render_box(T_true, noise=True, seed=3), jnp.float32)
    samples = sample_depth(SENSOR, depth, 1, config.normal_radius)
    gate = config.max_distance[-1]
    slide = np.eye(4)
    slide[2, 3] = 0.008  # object-frame motion along z, the box's long axis
    supports, residuals = [], []
    for T in (T_true, slide @ T_true):
        se3 = jaxlie.SE3.from_matrix(jnp.asarray(T, jnp.float32))
        maps = predict_model(box_model, se3, SENSOR.intrinsics, None, config, 0.5 * SENSOR.min_range)
        pr = pairs(Scene(box_model, maps, SENSOR.intrinsics, None), samples, se3, gate, config)
        reg = summarize(pr, se3, jnp.int32(0), jnp.bool_(True), config, condition_decides=False)
        r = np.asarray(pr.residual, np.float64)[np.asarray(pr.inlier)]
        expected = np.sum(1.0 - (r / gate) ** 2)
        support = float(wide_support(reg, config))
        assert support == pytest.approx(expected, rel=1e-3), (support, expected)
        supports.append(support)
        residuals.append(float(reg.residual))
    assert supports[1] < 0.95 * supports[0], (supports, residuals)


def jittered(T_obj_cam, rng, translation, rotation):
    """``T_obj_cam`` with the object frame moved by a random rigid motion (normal translation of ``translation``
    m per axis, rotation vector of ``rotation`` rad per axis)."""
    D = np.eye(4)
    D[:3, :3] = Rotation.from_rotvec(rotation * rng.standard_normal(3)).as_matrix()
    D[:3, 3] = translation * rng.standard_normal(3)
    return D @ T_obj_cam


def toward_object(T_est, T_true, centre=CENTRE):
    """How far (m) the estimate moves the model's centre along the true line of sight: E = T_est T_true^-1
    maps a true point to where the estimate puts it; > 0 puts the seen surface deeper, as a camera placed
    too close to the object does."""
    E = np.asarray(T_est, np.float64) @ np.linalg.inv(T_true)
    sight = centre - T_true[:3, 3]
    return float((E[:3, :3] @ centre + E[:3, 3] - centre) @ sight / np.linalg.norm(sight))


@pytest.mark.slow  # fuses two models of 24 frames and registers 8 frames to each (~1 min here)
def test_the_thin_wall_band_pulls_registration_toward_the_object():
    """A tracked scan fuses frames at poses a millimetre or two off. With the thin-wall band (narrower than that
    spread) the model's zero crossing falls behind the measured surface, and a frame registered to it from
    its true pose comes out closer to the object: the bias ``nbvjax.scan.tracked`` keeps registration away
    from by reading a model fused with the standard band. Measured along each camera's line of sight, the
    mean over 8 frames seeing three faces each: thin walls more than 0.8 mm, the standard band less than half
    of that."""
    rng = np.random.default_rng(0)
    poses = [camera(d) for d in fibonacci_directions(24)]
    depths = [render_box(T, noise=True, seed=k) for k, T in enumerate(poses)]
    placed = [jittered(T, rng, 0.0015, math.radians(0.2)) for T in poses]
    corners = [np.array(s, float) for s in np.ndindex(2, 2, 2)]
    truths = [camera((2 * c - 1) * np.array([1.0, 0.8, 0.9]) + 0.1 * rng.standard_normal(3)) for c in corners]
    frames = np.stack([render_box(T, noise=True, seed=100 + k) for k, T in enumerate(truths)])
    pulls = {}
    for thin in (True, False):
        volume = Volume.create(CENTRE - GRID * VOXEL / 2, CENTRE + GRID * VOXEL / 2, VOXEL)
        volume = integrate_frames(
            volume, jnp.asarray(np.stack(depths)), jnp.asarray(np.stack(placed), jnp.float32), SENSOR, thin_walls=thin
        )
        guesses = jnp.asarray(np.stack(truths), jnp.float32)
        result = register_frames(surface_field(volume), jnp.asarray(frames), guesses, SENSOR, config=CONFIG)
        pulls[thin] = np.mean([toward_object(T, T_true) for T, T_true in zip(np.asarray(result.T_obj_cam), truths)])
    print("pull toward the object (mm):", {k: round(v * 1e3, 2) for k, v in pulls.items()})
    assert pulls[True] > 0.0008, pulls
    assert abs(pulls[False]) < 0.5 * pulls[True], pulls
