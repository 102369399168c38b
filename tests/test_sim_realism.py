"""The simulator's realism model (nbvjax.sim.realism): ideal is the identity, depth artefacts against the
disparity lattice and binomial counts, kinematic error against FK of the rig, slip/settle statistics."""

import dataclasses
import json
import math

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest
from analytic import look_at_matrix

from nbvjax.camera import Intrinsics
from nbvjax.kinematics import forward_kinematics
from nbvjax.robots import WAM_ARM_JOINTS, wam_default_configuration
from nbvjax.sensor import DepthSensor
from nbvjax.sim import make_scene, render
from nbvjax.sim.realism import (
    KinematicError,
    Realism,
    apply_depth_artifacts,
    apply_planar,
    joint_readings,
    sample_kinematic_error,
    sample_settle,
    sample_slip,
    true_joints,
)
from nbvjax.sim.render.artifacts import discontinuities
from nbvjax.sim.rig import RobotRig

SENSOR = DepthSensor.primesense()
FB = 525.0 * 0.075  # f (px) * b (m) of the PrimeSense sensor


def _state(rng):
    return json.dumps(rng.bit_generator.state)


@pytest.fixture(scope="module")
def rig():
    return RobotRig()


def _step_scene(h=120, w=160, seed=0):
    """A tilted background plane (1.2-1.4 m) with a foreground square at ~0.7 m and a hole (0)."""
    rng = np.random.default_rng(seed)
    rows, cols = np.mgrid[0:h, 0:w]
    depth = 1.2 + 0.2 * cols / w + 0.002 * rng.standard_normal((h, w))
    square = (rows > 30) & (rows < 80) & (cols > 40) & (cols < 100)
    depth[square] = 0.7 + 0.001 * rng.standard_normal(square.sum())
    depth[5:15, 5:15] = 0.0
    return depth.astype(np.float32)


def _reference_edges(depth, jump):
    """Edge pixels and, per pixel, the list of neighbour depths across a discontinuity (loops, slow and plain)."""
    h, w = depth.shape
    across = {}
    for r in range(h):
        for c in range(w):
            z = float(depth[r, c])
            if not z > 0:
                continue
            for rr, cc in ((r, c + 1), (r, c - 1), (r + 1, c), (r - 1, c)):
                if 0 <= rr < h and 0 <= cc < w:
                    zn = float(depth[rr, cc])
                    if zn > 0 and abs(zn - z) > jump * min(z, zn):
                        across.setdefault((r, c), []).append(zn)
    return across


# --- ideal is the identity -------------------------------------------------------------------------


def test_ideal_is_identity_and_draws_nothing(rig):
    ideal = Realism.ideal()
    assert ideal == Realism() and ideal.is_ideal and hash(ideal) == hash(Realism())
    rng = np.random.default_rng(3)
    before = _state(rng)
    depth = _step_scene()
    out = apply_depth_artifacts(depth, SENSOR, ideal, rng)
    assert out is depth
    err = sample_kinematic_error(ideal, rig, rng)
    assert not np.any(err.joint_offsets) and not np.any(err.jittered)
    q = np.asarray(wam_default_configuration(rig.robot), np.float64)
    assert true_joints(err, q) is q
    assert joint_readings(ideal, q, rng, error=err) is q
    for sample in (sample_slip, sample_settle):
        assert np.array_equal(sample(ideal, rng), np.eye(4))
    assert _state(rng) == before


def test_off_effects_draw_nothing():
    """Each depth artefact off draws nothing even when others are on (the RNG ordering the scan relies on)."""
    depth = _step_scene()
    only_q = Realism(disparity_step_px=0.125)
    rng = np.random.default_rng(1)
    before = _state(rng)
    apply_depth_artifacts(depth, SENSOR, only_q, rng)
    assert _state(rng) == before
    # dropout alone draws exactly one float32 per pixel
    rng_a, rng_b = np.random.default_rng(2), np.random.default_rng(2)
    apply_depth_artifacts(depth, SENSOR, Realism(dropout_fraction=0.1), rng_a)
    rng_b.random(depth.shape, dtype=np.float32)
    assert _state(rng_a) == _state(rng_b)


# --- disparity quantisation ------------------------------------------------------------------------


def _on_lattice(z, step=0.125):
    k = FB / (z.astype(np.float64) * step)
    return np.abs(k - np.rint(k)) < 1e-3


def test_quantised_depths_on_disparity_lattice_and_step_at_0p7():
    z = np.linspace(0.6, 0.8, 4001, dtype=np.float32).reshape(1, -1)
    out = apply_depth_artifacts(z, SENSOR, Realism(disparity_step_px=0.125), None)
    assert out.dtype == np.float32 and np.all(_on_lattice(out))
    assert np.all(np.abs(out - z) <= 0.5 * z.astype(np.float64) ** 2 / (8 * FB) * 1.01 + 1e-7)
    levels = np.unique(out)
    near = levels[np.argmin(np.abs(levels - 0.7))]
    i = int(np.searchsorted(levels, near))
    step = float(levels[i + 1] - levels[i])
    expected = 0.7**2 / (8 * 525.0 * 0.075)  # z^2 / (8 f b) = 1.556 mm
    assert abs(expected - 1.556e-3) < 1e-5
    assert step == pytest.approx(expected, rel=0.01)
    assert np.allclose(np.diff(levels), levels[:-1].astype(np.float64) ** 2 / (8 * FB), rtol=0.01)


def test_rendered_depth_lands_on_lattice_and_holes_stay():
    sensor = DepthSensor.primesense(Intrinsics(525.0, 525.0, 79.5, 59.5, 160, 120))
    T_world_cam = look_at_matrix([0.75, -0.75, 0.35], [0.75, 0.0, 0.08])
    scene = make_scene("bottle", T_world_cam)
    frame = render(scene, sensor, rng=4, threads=1)
    depth = frame.depth
    assert (depth > 0).mean() > 0.5
    out = apply_depth_artifacts(depth, sensor, Realism.realistic(flying_pixel_fraction=0, dropout_fraction=0), None)
    ok = depth > 0
    assert np.array_equal(out > 0, ok) and np.all(_on_lattice(out[ok]))
    full = apply_depth_artifacts(depth, sensor, Realism.realistic(), np.random.default_rng(0))
    assert np.all(full[~ok] == 0) and np.all(_on_lattice(full[full > 0]))


# --- dropout and flying pixels ---------------------------------------------------------------------


def test_dropout_fraction_binomial():
    depth = _step_scene(240, 320)
    p = 0.05
    out = apply_depth_artifacts(depth, SENSOR, Realism(dropout_fraction=p), np.random.default_rng(5))
    valid = depth > 0
    n = int(valid.sum())
    dropped = int((valid & (out == 0)).sum())
    assert abs(dropped - n * p) < 4.5 * math.sqrt(n * p * (1 - p))
    kept = valid & (out > 0)
    assert np.array_equal(out[kept], depth[kept]) and np.all(out[~valid] == 0)


def test_flying_pixels_only_at_edges_between_the_two_sides():
    depth = _step_scene()
    jump = float(SENSOR.discontinuity_jump)
    frac = 0.4
    out = apply_depth_artifacts(depth, SENSOR, Realism(flying_pixel_fraction=frac), np.random.default_rng(6))
    across = _reference_edges(depth, jump)
    changed = np.argwhere(out != depth)
    assert len(changed) > 0
    for r, c in changed:
        assert (r, c) in across, f"pixel {(r, c)} changed away from any depth edge"
        z, v = float(depth[r, c]), float(out[r, c])
        assert any(min(z, zn) <= v <= max(z, zn) for zn in across[(r, c)])
    assert np.all(out[depth == 0] == 0)
    n = len(across)
    assert abs(len(changed) - n * frac) < 4.5 * math.sqrt(n * frac * (1 - frac))


def test_discontinuities_pick_the_largest_jump():
    depth = np.full((3, 3), 0.5, np.float32)
    depth[1, 2], depth[0, 1], depth[2, 1] = 2.0, 1.0, 0.505  # right, up: jumps; down: within 3 %
    depth[1, 0] = 0.0  # no return: never a side of a discontinuity
    edge, across = discontinuities(depth, 0.03)
    assert edge[1, 1] and across[1, 1] == pytest.approx(2.0)
    assert edge[1, 2] and across[1, 2] == pytest.approx(0.5) and edge[0, 1]
    assert not edge[2, 1] and not edge[1, 0] and across[2, 1] == 0


# --- kinematic error -------------------------------------------------------------------------------


def _configurations(robot, n, rng):
    """Half near the scan configuration (+- 0.5 rad per arm joint), half mid-range, fingers open."""
    q0 = np.asarray(wam_default_configuration(robot), np.float64)
    arm = np.array([robot.joint_index(j) for j in WAM_ARM_JOINTS])
    lo, hi = np.asarray(robot.lower, np.float64)[arm], np.asarray(robot.upper, np.float64)[arm]
    Q = np.tile(q0, (n, 1))
    Q[: n // 2, arm] = np.clip(q0[arm] + rng.uniform(-0.5, 0.5, (n // 2, 7)), lo, hi)
    Q[n // 2 :, arm] = rng.uniform(lo + (hi - lo) / 4, hi - (hi - lo) / 4, (n - n // 2, 7))
    return Q


def test_realistic_hand_error_median_between_1_and_2_cm(rig):
    robot, realism = rig.robot, Realism.realistic()
    rng = np.random.default_rng(7)
    Q = _configurations(robot, 400, rng)
    true, read = [], []
    for q in Q:  # q: the commanded configuration
        err = sample_kinematic_error(realism, rig, rng)
        q_true = true_joints(err, q)
        true.append(q_true)
        read.append(joint_readings(realism, q_true, rng, error=err))
    hand_fk = jax.jit(lambda q: forward_kinematics(robot, q)[:, rig.hand_index, :3, 3])  # the rig's FK, one compile
    p = np.asarray(hand_fk(jnp.asarray(np.concatenate([true, read]), jnp.float32)), np.float64)
    e = np.linalg.norm(p[: len(Q)] - p[len(Q) :], axis=1)
    assert 0.01 <= np.median(e) <= 0.02, np.median(e)
    assert 0.02 <= np.quantile(e, 0.95) <= 0.05


def test_offsets_statistics_and_convention(rig):
    robot = rig.robot
    realism = Realism.realistic()
    rng = np.random.default_rng(8)
    offsets = np.stack([sample_kinematic_error(realism, robot, rng).joint_offsets for _ in range(1500)])
    arm = [robot.joint_index(j) for j in WAM_ARM_JOINTS]
    cam = [robot.joint_index(j) for j in ("ptu_pan", "ptu_tilt")]
    fingers = [i for i in range(robot.num_joints) if i not in arm + cam]
    assert len(fingers) == 4 and np.all(offsets[:, fingers] == 0)
    n = offsets.shape[0] * len(arm)
    assert np.std(offsets[:, arm]) == pytest.approx(realism.arm_joint_offset_sigma_rad, rel=5 / math.sqrt(2 * n))
    assert np.std(offsets[:, cam]) == pytest.approx(realism.camera_joint_offset_sigma_rad, rel=0.06)
    # readings invert true_joints up to the jitter, which is per frame on arm and camera joints only
    err = sample_kinematic_error(realism, robot, rng)
    q = _configurations(robot, 2000, rng)
    read = joint_readings(realism, true_joints(err, q), rng, error=err)
    jitter = read - q
    assert np.all(jitter[:, fingers] == 0)
    assert np.std(jitter[:, arm + cam]) == pytest.approx(realism.joint_reading_jitter_rad, rel=0.03)
    assert abs(np.mean(jitter[:, arm + cam])) < 3e-5
    still = dataclasses.replace(realism, joint_reading_jitter_rad=0.0)
    assert np.allclose(joint_readings(still, true_joints(err, q[0]), rng, error=err), q[0], atol=1e-15)
    again = KinematicError.from_json(json.loads(json.dumps(err.to_json())))
    assert np.array_equal(again.joint_offsets, err.joint_offsets) and np.array_equal(again.jittered, err.jittered)


# --- slip, settling, rest estimate -----------------------------------------------------------------


def test_slip_statistics():
    realism = Realism.realistic()
    rng = np.random.default_rng(9)
    S = np.stack([sample_slip(realism, rng) for _ in range(2000)])
    R = S[:, :3, :3]
    assert np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-12) and np.allclose(np.linalg.det(R), 1)
    assert np.array_equal(S[:, 3], np.tile([0, 0, 0, 1.0], (2000, 1)))
    omega = np.asarray(jaxlie.SO3.from_matrix(jnp.asarray(R, jnp.float32)).log(), np.float64)
    tol = 5 / math.sqrt(2 * 6000)
    assert np.std(S[:, :3, 3]) == pytest.approx(realism.slip_translation_sigma_m, rel=tol)
    assert np.std(omega) == pytest.approx(realism.slip_rotation_sigma_rad, rel=tol)
    assert np.all(np.abs(np.mean(S[:, :3, 3], axis=0)) < 5 * 0.003 / math.sqrt(2000))


@pytest.mark.parametrize(
    "sample, t_name, yaw_name",
    [
        (sample_settle, "settle_translation_sigma_m", "settle_yaw_sigma_rad"),
    ],
)
def test_planar_statistics(sample, t_name, yaw_name):
    realism = Realism.realistic()
    rng = np.random.default_rng(10)
    D = np.stack([sample(realism, rng) for _ in range(3000)])
    assert np.allclose(D[:, 2], [0, 0, 1, 0]) and np.allclose(D[:, :2, 2], 0) and np.allclose(D[:, 3], [0, 0, 0, 1])
    yaw = np.arctan2(D[:, 1, 0], D[:, 0, 0])
    assert np.allclose(
        D[:, :2, :2], np.stack([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]).transpose(2, 0, 1)
    )
    assert np.std(D[:, :2, 3]) == pytest.approx(getattr(realism, t_name), rel=5 / math.sqrt(2 * 6000))
    assert np.std(yaw) == pytest.approx(getattr(realism, yaw_name), rel=5 / math.sqrt(2 * 3000))


def test_apply_planar_turns_about_the_objects_vertical():
    yaw, shift = 0.3, np.array([0.01, -0.02])
    D = np.eye(4)
    D[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    D[:2, 3] = shift
    T = np.eye(4)
    T[:3, :3] = [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]  # lying on its side: object z along world x
    T[:3, 3] = [0.7, 0.1, 0.05]
    out = apply_planar(D, T)
    assert np.allclose(out[:3, 3], T[:3, 3] + [*shift, 0.0])
    # a point 10 cm along the object's x: turned by yaw about the vertical through the object's origin
    p_obj = np.array([0.1, 0.0, 0.0, 1.0])
    before, after = (T @ p_obj)[:3] - T[:3, 3], (out @ p_obj)[:3] - out[:3, 3]
    assert np.allclose(after, D[:3, :3] @ before)
    with pytest.raises(ValueError, match="planar"):
        apply_planar(np.diag([1.0, -1.0, -1.0, 1.0]), T)  # a half turn about x


# --- config ----------------------------------------------------------------------------------------


def test_json_round_trip():
    for r in (Realism.ideal(), Realism.realistic(), Realism(dropout_fraction=1, slip_rotation_sigma_rad=0.1)):
        data = json.loads(json.dumps(r.to_json()))
        assert all(isinstance(v, float) for v in data.values())
        assert Realism.from_json(data) == r and hash(Realism.from_json(data)) == hash(r)
    assert Realism.from_json({"dropout_fraction": 0.01}) == Realism(dropout_fraction=0.01)
    # the simulated tabletop perception is retired (the scan perceives its frame): saved scans still load
    old = {"rest_estimate_translation_sigma_m": 0.003, "rest_estimate_yaw_sigma_rad": 0.02, "dropout_fraction": 0.01}
    assert Realism.from_json(old) == Realism(dropout_fraction=0.01)
    with pytest.raises(ValueError, match="dropout_fractoin"):
        Realism.from_json({"dropout_fractoin": 0.01})


@pytest.mark.parametrize(
    "field, value",
    [
        ("arm_joint_offset_sigma_rad", -0.01),
        ("camera_joint_offset_sigma_rad", math.nan),
        ("joint_reading_jitter_rad", math.inf),
        ("slip_rotation_sigma_rad", 2.0),  # degrees passed as radians
        ("slip_translation_sigma_m", 3.0),  # millimetres passed as metres
        ("settle_yaw_sigma_rad", True),
        ("settle_translation_sigma_m", "0.003"),
        ("disparity_step_px", 8.0),
        ("flying_pixel_fraction", 1.5),
        ("dropout_fraction", -0.1),
    ],
)
def test_bad_values_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        Realism(**{field: value})
    with pytest.raises(ValueError, match=field):
        Realism.from_json({**Realism.realistic().to_json(), field: value})
