"""Grasps: Ferrari-Canny epsilon against analytic values and a support-function bound; finger closure
against a brute-force angle scan with exact capsule distances; candidate grasps on an analytic box volume
(no hand primitive below the table or inside the box, sorted, at most top_k, contacts on the surface);
the initial grasp on rendered depth (approach perpendicular to the true long axis, fingers touching);
bad inputs raise ValueError naming the argument."""

import functools
import math

import jax.numpy as jnp
import numpy as np
import pytest
from analytic import look_at_matrix

from nbvjax import grasps
from nbvjax.grasps.quality import contact_wrenches, epsilon_from_wrenches, epsilon_quality
from nbvjax.kinematics import Robot, forward_kinematics, link_poses
from nbvjax.robots import HAND_FINGER_JOINTS, wam_bhand_urdf_path, wam_default_configuration
from nbvjax.sensor import DepthSensor
from nbvjax.sim.scene import Table
from nbvjax.volume import Volume

FINGER_LINKS = {
    1: ("bhand_f1_link2", "bhand_f1_link3"),
    2: ("bhand_f2_link2", "bhand_f2_link3"),
    3: ("bhand_f3_link2", "bhand_f3_link3"),
}


@pytest.fixture(scope="module")
def wam():
    return Robot.from_urdf(wam_bhand_urdf_path())


@pytest.fixture(scope="module")
def q_home(wam):
    return wam_default_configuration(wam, scan=False)


# --- independent references ------------------------------------------------------------------------------
def box_sdf(half):
    half = np.asarray(half, np.float64)

    def f(p):
        d = np.abs(np.asarray(p, np.float64)) - half
        return np.linalg.norm(np.maximum(d, 0.0), axis=-1) + np.minimum(d.max(axis=-1), 0.0)

    return f


def hand_capsules(robot, q, hand_q, links):
    """World (root-frame) capsules (start, end, radius) of ``links`` with the hand joints at hand_q."""
    q = np.array(q, np.float32)
    for name, v in zip(HAND_FINGER_JOINTS, hand_q):
        q[robot.joint_index(name)] = v
    T = np.asarray(forward_kinematics(robot, jnp.asarray(q)), np.float64)
    out = []
    for k, li in enumerate(robot.capsule_link):
        if robot.link_names[li] in links:
            s = T[li, :3, :3] @ np.asarray(robot.capsule_start[k]) + T[li, :3, 3]
            e = T[li, :3, :3] @ np.asarray(robot.capsule_end[k]) + T[li, :3, 3]
            out.append((s, e, float(robot.capsule_radius[k])))
    return out, T


def hand_in_frame(robot, T_frame_hand, hand_q):
    """Capsules and palm-box corners of the whole hand in the frame of T_frame_hand (exact primitives)."""
    q = np.zeros(robot.num_joints, np.float32)
    for name, v in zip(HAND_FINGER_JOINTS, hand_q):
        q[robot.joint_index(name)] = v
    names = (
        ("bhand_palm", "bhand_grasp")
        + tuple(l for ls in FINGER_LINKS.values() for l in ls)
        + ("bhand_f1_link1", "bhand_f2_link1")
    )
    T = np.asarray(link_poses(robot, jnp.asarray(q), names, relative_to="bhand_grasp"), np.float64)
    T = np.einsum("ij,kjl->kil", T_frame_hand, T)
    caps = []
    for k, li in enumerate(robot.capsule_link):
        n = robot.link_names[li]
        if n in names:
            Tl = T[names.index(n)]
            caps.append(
                (
                    Tl[:3, :3] @ np.asarray(robot.capsule_start[k]) + Tl[:3, 3],
                    Tl[:3, :3] @ np.asarray(robot.capsule_end[k]) + Tl[:3, 3],
                    float(robot.capsule_radius[k]),
                )
            )
    palm = robot.link_index("bhand_palm")
    kb = next(k for k, l in enumerate(robot.box_link) if l == palm)
    Tb = T[0] @ np.asarray(robot.box_pose[kb], np.float64)
    h = np.asarray(robot.box_half_extents[kb], np.float64)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
    return caps, corners @ Tb[:3, :3].T + Tb[:3, 3], (Tb, h)


def segment_points(s, e, n=60):
    t = np.linspace(0, 1, n)[:, None]
    return s + t * (e - s)


def analytic_box_volume(half, voxel=0.005, extent=0.15):
    """A fully observed volume of a box centred at the object origin: D = true distance in the band."""
    v = Volume.create([-extent] * 3, [extent] * 3, voxel)
    d = box_sdf(half)(np.asarray(v.centers(), np.float64))
    mu = v.truncation
    band = np.abs(d) <= mu
    return Volume(
        lower=v.lower,
        sdf=jnp.asarray(np.where(band, d, 0.0), jnp.float32),
        weight=jnp.asarray(band, jnp.float32),
        empty=jnp.asarray(d > mu),
        voxel_size=voxel,
        truncation=mu,
    )


# --- grasp quality -----------------------------------------------------------------------------------------
def test_epsilon_cross_polytope_and_half_space():
    w = np.concatenate([np.eye(6), -np.eye(6)])
    assert epsilon_from_wrenches(w) == pytest.approx(1 / math.sqrt(6), rel=1e-9)
    assert epsilon_from_wrenches(2 * w) == pytest.approx(2 / math.sqrt(6), rel=1e-9)
    half = np.abs(w) + np.array([0.0, 0, 0, 0, 0, 0.1])  # every wrench has a positive last entry: no closure
    assert epsilon_from_wrenches(half) == 0.0
    assert epsilon_from_wrenches(w[:5]) == 0.0  # too few points for a 6-D hull


def _min_support(w, n=20000, starts=30, seed=0):
    """min over unit u of the support max_i u . w_i (the origin's distance to the hull's boundary when
    it is inside): random directions, then Nelder-Mead from the best of them (independent of qhull)."""
    from scipy.optimize import minimize

    u = np.random.default_rng(seed).normal(size=(n, 6))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    h = np.max(u @ w.T, axis=1)
    f = lambda x: np.max(w @ (x / np.linalg.norm(x)))
    runs = [
        minimize(f, u[i], method="Nelder-Mead", options=dict(maxiter=2500, xatol=1e-10, fatol=1e-12)).fun
        for i in np.argsort(h)[:starts]
    ]
    return float(min(min(runs), h.min()))


def test_epsilon_antipodal_beats_offset_and_corner():
    half = np.array([0.03, 0.05, 0.07])
    c = np.zeros(3)
    lam = float(np.linalg.norm(half))
    anti = epsilon_quality([[half[0], 0, 0], [-half[0], 0, 0]], [[1, 0, 0], [-1, 0, 0]], c, lam)
    offset = epsilon_quality([[half[0], 0.01, 0], [-half[0], -0.01, 0]], [[1, 0, 0], [-1, 0, 0]], c, lam)
    # Two contacts on adjacent faces near a corner push along -x and -y only: no force closure.
    corner = epsilon_quality([[half[0], 0.9 * half[1], 0], [0.9 * half[0], half[1], 0]], [[1, 0, 0], [0, 1, 0]], c, lam)
    # Contacts far off the common normal (outside the friction cone, tan = 0.05/0.03 / 2 > mu) : none.
    outside = epsilon_quality([[half[0], 0.045, 0], [-half[0], -0.045, 0]], [[1, 0, 0], [-1, 0, 0]], c, lam)
    assert anti > offset > 0
    assert corner == 0.0 and outside == 0.0
    # Against the minimum of the support function (an independent computation of the same radius).
    pts = [[half[0], 0, 0.02], [-half[0], 0.01, -0.01], [0, half[1], 0.01], [0.005, -half[1], -0.02]]
    nrm = [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]]
    w = contact_wrenches(pts, nrm, c, lam)
    eps = epsilon_from_wrenches(w)
    ref = _min_support(w)
    assert 0 < eps <= ref + 1e-9 and eps >= 0.9 * ref
    w2 = contact_wrenches([[half[0], 0, 0], [-half[0], 0, 0]], [[1, 0, 0], [-1, 0, 0]], c, lam)
    assert anti == pytest.approx(_min_support(w2, starts=8), rel=0.05)


# --- finger closure --------------------------------------------------------------------------------------
def brute_force_close(robot, q, sphere_c, sphere_r, spread, step=math.radians(0.25)):
    """Per finger, the first proximal angle (scan at ``step``) where a finger capsule touches the sphere
    (exact segment-point distance); the joint limit when none does. One batched FK over all angles."""
    grid = np.arange(0.0, math.radians(140.0) + 1e-9, step)
    qs = np.repeat(np.asarray(q, np.float32)[None], len(grid), axis=0)
    qs[:, robot.joint_index(HAND_FINGER_JOINTS[0])] = spread
    for name in HAND_FINGER_JOINTS[1:]:
        qs[:, robot.joint_index(name)] = grid
    T = np.asarray(forward_kinematics(robot, jnp.asarray(qs)), np.float64)  # (n, links, 4, 4)
    out = []
    for k in (1, 2, 3):
        d = np.full(len(grid), np.inf)
        for c, li in enumerate(robot.capsule_link):
            if robot.link_names[li] in FINGER_LINKS[k]:
                s = np.einsum("nij,j->ni", T[:, li, :3, :3], np.asarray(robot.capsule_start[c])) + T[:, li, :3, 3]
                e = np.einsum("nij,j->ni", T[:, li, :3, :3], np.asarray(robot.capsule_end[c])) + T[:, li, :3, 3]
                u = e - s
                t = np.clip(np.sum((sphere_c - s) * u, axis=1) / np.sum(u * u, axis=1), 0, 1)
                d = np.minimum(
                    d, np.linalg.norm(s + t[:, None] * u - sphere_c, axis=1) - float(robot.capsule_radius[c]) - sphere_r
                )
        hit = np.flatnonzero(d <= 0)
        out.append(grid[hit[0]] if len(hit) else math.radians(140.0))
    return np.array(out)


@pytest.mark.slow
@pytest.mark.parametrize("spread", [0.0, math.pi / 3])
def test_close_fingers_matches_brute_force_scan(wam, q_home, spread):
    # The sphere sits in front of the palm; the hand is at the world origin's grasp frame via q_home FK.
    T_world_hand = np.asarray(forward_kinematics(wam, jnp.asarray(q_home)), np.float64)[wam.link_index("bhand_grasp")]
    c_hand = np.array([0.005, 0.01, 0.06])
    c = T_world_hand[:3, :3] @ c_hand + T_world_hand[:3, 3]
    r = 0.04
    hq = grasps.close_fingers(wam, q_home, T_world_hand, lambda p: np.linalg.norm(p - c, axis=-1) - r, spread=spread)
    assert hq.shape == (4,) and hq[0] == pytest.approx(spread)
    ref = brute_force_close(wam, q_home, c, r, spread)
    assert np.all(ref < math.radians(139)), ref  # every finger touches the sphere
    np.testing.assert_allclose(hq[1:], ref, atol=math.radians(1.0))


@pytest.mark.slow
def test_close_fingers_box_and_missing_finger(wam, q_home):
    # A slab on the F3 side only (+y of the hand): F3 stops on it, F1/F2 close fully.
    sdf_slab = box_sdf([0.05, 0.01, 0.05])
    T = np.eye(4)
    slab_at = np.array([0.0, 0.08, 0.07])
    hq = grasps.close_fingers(wam, q_home, T, lambda p: sdf_slab(p - slab_at), spread=0.0)
    assert hq[1] == pytest.approx(math.radians(140.0)) and hq[2] == pytest.approx(math.radians(140.0))
    assert hq[3] < math.radians(120.0)

    # At the returned angle F3 touches (exact capsules, finely sampled), 2 degrees earlier it does not.
    def clearance(th):
        caps = hand_in_frame_finger(wam, T, (0.0, 0.0, 0.0, th), 3)
        return min(np.min(sdf_slab(segment_points(s, e, 200) - slab_at)) - r for s, e, r in caps)

    assert abs(clearance(hq[3])) < 1.5e-3
    assert clearance(hq[3] - math.radians(2)) > 0


# --- candidate grasps --------------------------------------------------------------------------------------
HALF = np.array([0.03, 0.03, 0.07])


@pytest.fixture(scope="module")
def box_volume():
    return analytic_box_volume(HALF)


@pytest.fixture(scope="module")
def box_pose():
    T = np.eye(4)
    c, s = math.cos(0.3), math.sin(0.3)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = [0.75, 0.0, Table().top_z + HALF[2]]
    return T


@pytest.fixture(scope="module")
def box_grasps(wam, box_volume, box_pose):
    return grasps.candidate_grasps(box_volume, box_pose, wam, None, n_approaches=32, n_rolls=4, top_k=10)


@pytest.mark.slow
def test_candidate_grasps_are_legal_sorted_and_on_the_surface(wam, box_grasps, box_pose):
    gs = box_grasps
    assert 1 <= len(gs) <= 10
    scores = [g.score for g in gs]
    assert all(s > 0 for s in scores) and scores == sorted(scores, reverse=True)
    sdf = box_sdf(HALF)
    top = Table().top_z
    for g in gs:
        assert g.T_obj_hand.shape == (4, 4) and g.hand_q.shape == (4,) and g.q_arm is None
        assert len(g.contacts) >= 2
        np.testing.assert_allclose(np.abs(sdf(g.contacts)), 0, atol=3e-3)  # contact points on the box surface
        caps, corners, _ = hand_in_frame(wam, box_pose @ g.T_obj_hand, g.hand_q)  # world frame
        for s, e, r in caps:
            assert min(s[2], e[2]) - r >= top - 1.5e-3  # nothing below the table top
        assert corners[:, 2].min() >= top - 1.5e-3
        caps_o, _corners_o, (Tb, h) = hand_in_frame(wam, g.T_obj_hand, g.hand_q)  # object frame
        for s, e, r in caps_o:  # no finger or knuckle inside the box (beyond the voxel-level tolerance)
            assert np.min(sdf(segment_points(s, e))) - r >= -4e-3
        # palm box vs box: sample the palm's volume, none deeper than the tolerance inside the object
        u = np.stack(np.meshgrid(*[np.linspace(-1, 1, 7)] * 3, indexing="ij"), -1).reshape(-1, 3) * h
        assert np.min(sdf(u @ Tb[:3, :3].T + Tb[:3, 3])) >= -4e-3
        # at least two fingers really touch the box (exact capsule distance)
        touching = 0
        fingers = {k: hand_in_frame_finger(wam, g.T_obj_hand, g.hand_q, k) for k in (1, 2, 3)}
        for fc in fingers.values():
            d = min(np.min(sdf(segment_points(s, e))) - r for s, e, r in fc)
            touching += d <= 4e-3
        assert touching >= 2


def hand_in_frame_finger(robot, T_frame_hand, hand_q, k):
    q = np.zeros(robot.num_joints, np.float32)
    for name, v in zip(HAND_FINGER_JOINTS, hand_q):
        q[robot.joint_index(name)] = v
    names = FINGER_LINKS[k]
    T = np.einsum(
        "ij,kjl->kil",
        T_frame_hand,
        np.asarray(link_poses(robot, jnp.asarray(q), names, relative_to="bhand_grasp"), np.float64),
    )
    out = []
    for c, li in enumerate(robot.capsule_link):
        n = robot.link_names[li]
        if n in names:
            Tl = T[names.index(n)]
            out.append(
                (
                    Tl[:3, :3] @ np.asarray(robot.capsule_start[c]) + Tl[:3, 3],
                    Tl[:3, :3] @ np.asarray(robot.capsule_end[c]) + Tl[:3, 3],
                    float(robot.capsule_radius[c]),
                )
            )
    return out


def _assert_above(wam, gs, box_pose, top_z):
    for g in gs:
        caps, corners, _ = hand_in_frame(wam, box_pose @ g.T_obj_hand, g.hand_q)
        assert corners[:, 2].min() >= top_z - 1.5e-3
        assert all(min(s[2], e[2]) - r >= top_z - 1.5e-3 for s, e, r in caps)


@pytest.mark.slow
def test_candidate_grasps_top_k_and_table_rejection(wam, box_volume, box_pose):
    few = grasps.candidate_grasps(box_volume, box_pose, wam, None, n_approaches=32, n_rolls=4, top_k=3)
    assert len(few) == 3
    # The box sunk to its top: nothing sticks out to grasp.
    assert (
        grasps.candidate_grasps(
            box_volume, box_pose, wam, None, table_z=box_pose[2, 3] + HALF[2], n_approaches=32, n_rolls=4
        )
        == []
    )
    high = Table().top_z + 0.04
    gs = grasps.candidate_grasps(box_volume, box_pose, wam, None, table_z=high, n_approaches=32, n_rolls=4)
    assert len(gs) >= 1  # grasps on the box's upper half survive
    _assert_above(wam, gs, box_pose, high)


@pytest.mark.slow
def test_candidate_grasps_standoff_grasps_low_objects(wam, box_volume, box_pose):
    """The box sunk to mid-height sticks out 7 cm, less than the fingers are long: a hand whose palm
    rests on it closes its fingers through the table, so only hands backed off from the first contact
    (fingertip grasps) are legal, and they stay above the table."""
    mid = float(box_pose[2, 3])
    sunk = functools.partial(grasps.candidate_grasps, table_z=mid, n_approaches=32, n_rolls=4)
    assert sunk(box_volume, box_pose, wam, None, standoffs=(0.0,)) == []
    gs = sunk(box_volume, box_pose, wam, None)
    assert len(gs) >= 1
    _assert_above(wam, gs, box_pose, mid)
    palm_low = [hand_in_frame(wam, box_pose @ g.T_obj_hand, g.hand_q)[1][:, 2].min() for g in gs]
    assert max(palm_low) > box_pose[2, 3] + HALF[2] + 0.01  # backed off: a palm clear of the box top


@pytest.mark.slow
def test_candidate_grasps_reachable(wam, q_home, box_volume, box_pose):
    gs = grasps.candidate_grasps(box_volume, box_pose, wam, q_home)
    assert 1 <= len(gs) <= 10
    assert [g.score for g in gs] == sorted([g.score for g in gs], reverse=True)
    for g in gs:
        T = np.asarray(forward_kinematics(wam, jnp.asarray(g.q_arm, jnp.float32)), np.float64)[
            wam.link_index("bhand_grasp")
        ]
        target = box_pose @ g.T_obj_hand
        assert np.linalg.norm(T[:3, 3] - target[:3, 3]) < 2e-3
        assert np.allclose(T[:3, :3], target[:3, :3], atol=2e-2)
        idx = [wam.joint_index(j) for j in HAND_FINGER_JOINTS]
        assert g.q_arm is not None
        np.testing.assert_allclose(g.q_arm[idx], g.hand_q, atol=1e-6)


# --- initial grasp on rendered depth -----------------------------------------------------------------------
def _render_on_table(extents, yaw, pitch_lying):
    """Render a box standing (or lying) on the table from the rig's camera aimed at it (no noise)."""
    import trimesh

    from nbvjax.sim.render import render
    from nbvjax.sim.rig import RobotRig
    from nbvjax.sim.scene import resting_pose

    rig = RobotRig()
    q = wam_default_configuration(rig.robot, scan=False)
    mesh = trimesh.creation.box(extents=extents)
    if pitch_lying:
        mesh.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [0, 1, 0]))
    T_world_obj = resting_pose(mesh, Table(), xy=(0.7, 0.05), yaw=yaw)
    eye = rig.state(q).T_world_cam[:3, 3]
    T_world_cam = look_at_matrix(eye, T_world_obj[:3, 3])
    frame = render(
        rig.scene(q, mesh, T_world_obj=T_world_obj, T_world_cam=T_world_cam),
        DepthSensor.primesense(),
        noise=True,
        rng=1,
    )
    vertices = np.asarray(mesh.vertices)
    half = 0.5 * (vertices.max(axis=0) - vertices.min(axis=0))
    long_axis_obj = np.eye(3)[int(np.argmax(half))]
    sdf_obj = box_sdf(half)
    inv = np.linalg.inv(T_world_obj)
    sdf_world = lambda p: sdf_obj(np.asarray(p) @ inv[:3, :3].T + inv[:3, 3])
    return frame, q, T_world_obj[:3, :3] @ long_axis_obj, sdf_world, rig.robot


@pytest.mark.slow
@pytest.mark.parametrize("lying", [False, True])
def test_initial_grasp_perpendicular_and_touching(lying):
    frame, q, long_axis, sdf, robot = _render_on_table((0.06, 0.05, 0.16), yaw=0.4, pitch_lying=lying)
    g = grasps.initial_grasp(frame.depth, frame.T_world_cam, DepthSensor.primesense(), robot, q, sdf=sdf, ik=False)
    assert g.mode == ("top" if lying else "side")
    ang = math.degrees(math.acos(min(1.0, abs(g.approach @ long_axis))))
    assert abs(ang - 90.0) < 10.0
    assert abs(g.table_z - Table().top_z) < 5e-3  # RANSAC found the table
    assert g.T_world_hand[:3, 2] @ g.approach == pytest.approx(1.0, abs=1e-6)
    assert len(g.contacts) >= 2 and g.valid
    np.testing.assert_allclose(sdf(g.contacts), 0.0, atol=3e-3)
    # closing direction (hand y) across the long axis
    assert abs(g.T_world_hand[:3, 1] @ long_axis) < math.sin(math.radians(10))
    # the object's points came from the box, not the table
    assert np.max(np.abs(sdf(g.points))) < 0.01


@pytest.mark.slow
def test_initial_grasp_with_ik():
    frame, q, long_axis, sdf, robot = _render_on_table((0.06, 0.05, 0.16), yaw=0.4, pitch_lying=False)
    g = grasps.initial_grasp(frame.depth, frame.T_world_cam, DepthSensor.primesense(), robot, q, sdf=sdf, table_z=0.0)
    assert g.valid and g.q_arm is not None
    T = np.asarray(forward_kinematics(robot, jnp.asarray(g.q_arm, jnp.float32)), np.float64)[
        robot.link_index("bhand_grasp")
    ]
    assert np.linalg.norm(T[:3, 3] - g.T_world_hand[:3, 3]) < 2e-3
    # without the true SDF: the proxy from the points still yields a perpendicular approach
    g2 = grasps.initial_grasp(frame.depth, frame.T_world_cam, DepthSensor.primesense(), robot, q, ik=False)
    assert abs(abs(g2.approach @ long_axis)) < math.sin(math.radians(10))


# --- bad inputs --------------------------------------------------------------------------------------------
def _plane_depth(T_world_cam, z=0.0):
    from nbvjax.camera import pixel_rays

    sensor = DepthSensor.primesense()
    rays = np.asarray(pixel_rays(sensor.intrinsics), np.float64)
    d = rays @ T_world_cam[:3, :3].T
    t = (z - T_world_cam[2, 3]) / d[..., 2]
    return np.where(t > 0, t, 0.0).astype(np.float32)


def test_bad_inputs(wam, q_home, box_volume, box_pose):
    sensor = DepthSensor.primesense()
    T_wc = look_at_matrix(np.array([0.5, -0.6, 0.8]), np.array([0.75, 0.0, 0.0]))
    empty = np.zeros((480, 640), np.float32)
    with pytest.raises(ValueError, match="depth"):
        grasps.initial_grasp(empty, T_wc, sensor, wam, q_home)
    with pytest.raises(ValueError, match="depth"):
        grasps.initial_grasp(np.full((480, 640), np.nan, np.float32), T_wc, sensor, wam, q_home)
    with pytest.raises(ValueError, match="depth"):
        grasps.initial_grasp(np.zeros((10, 10), np.float32), T_wc, sensor, wam, q_home)
    plane = _plane_depth(T_wc)
    with pytest.raises(ValueError, match="above the table"):
        grasps.initial_grasp(plane, T_wc, sensor, wam, q_home, table_z=0.0)
    with pytest.raises(ValueError, match="above the table"):
        grasps.initial_grasp(plane, T_wc, sensor, wam, q_home)
    bad = T_wc.copy()
    bad[:3, :3] *= 1.2
    with pytest.raises(ValueError, match="T_world_cam"):
        grasps.initial_grasp(plane, bad, sensor, wam, q_home)
    with pytest.raises(ValueError, match="q_rest"):
        grasps.initial_grasp(plane, T_wc, sensor, wam, q_home[:3])
    with pytest.raises(ValueError, match="sdf"):
        grasps.initial_grasp(plane, T_wc, sensor, wam, q_home, sdf=3.0)
    badT = box_pose.copy()
    badT[0, 1] += 0.3
    with pytest.raises(ValueError, match="T_world_obj"):
        grasps.candidate_grasps(box_volume, badT, wam, None)
    with pytest.raises(ValueError, match="volume"):
        not_a_volume = Volume.create([-0.1] * 3, [0.1] * 3, 0.01).__class__
        grasps.candidate_grasps(not_a_volume, box_pose, wam, None)  # pyright: ignore[reportArgumentType]
    carved = Volume.create([-0.1] * 3, [0.1] * 3, 0.01)
    carved = Volume(
        carved.lower, carved.sdf, carved.weight, jnp.ones_like(carved.empty), carved.voxel_size, carved.truncation
    )
    with pytest.raises(ValueError, match="volume"):
        grasps.candidate_grasps(carved, box_pose, wam, None)
    with pytest.raises(ValueError, match="spreads"):
        grasps.candidate_grasps(box_volume, box_pose, wam, None, spreads=(4.0,))
    for bad_standoffs in ((), (-0.01,), (float("nan"),)):
        with pytest.raises(ValueError, match="standoffs"):
            grasps.candidate_grasps(box_volume, box_pose, wam, None, standoffs=bad_standoffs)
    with pytest.raises(ValueError, match="T_frame_hand"):
        grasps.close_fingers(wam, q_home, np.eye(3), lambda p: p[:, 0])
    with pytest.raises(ValueError, match="sdf"):
        grasps.close_fingers(wam, q_home, np.eye(4), lambda p: p)
