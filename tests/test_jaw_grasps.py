"""The grasp planner for a parallel-jaw gripper (the Panda's Franka Hand) against analytic references.

References: boxes' exact signed distances and face normals (NumPy); the gap at which centred jaws stop on
a box (half its width plus the pads' 2e-5 m inner-face offset, to the bisection tolerance); the score of
:mod:`nbvjax.grasps.jaw_candidates` recomputed from the analytic face normals; forward kinematics of the
IK solutions against the planned grasp frame. Bad input raises ValueError naming the argument.
"""

import math

import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from test_grasps import analytic_box_volume, box_sdf

from nbvjax.grasps.candidates import approach_target
from nbvjax.grasps.jaw_candidates import jaw_candidate_grasps
from nbvjax.grasps.jaw_initial import jaw_initial_grasps, place_jaws
from nbvjax.hands import friction_cone_cos, hand_for
from nbvjax.kinematics import link_poses
from nbvjax.robots import RobotSpec, bundled_spec_path
from nbvjax.sensor import DepthSensor
from nbvjax.sim.scene import Table

PAD = 2e-5  # m: the Franka Hand pads' inner face beyond the joint value (tests/test_hands.py)
TOL = 0.04 / (32 * 2**12) + 2e-6  # the closing's bisection bracket plus float32 rounding (m)
UP = np.array([0.0, 0.0, 1.0])


@pytest.fixture(scope="module")
def panda():
    spec = RobotSpec.load(bundled_spec_path("panda"))
    robot = spec.load_robot()
    q = np.zeros(robot.num_joints)
    q[[robot.joint_index(j) for j in spec.arm_joints]] = spec.home
    return spec, robot, hand_for(spec, robot), q


def world_box(centre, half, yaw=0.0):
    """(sdf world (N, 3) -> (N,), R_world_box) of a box centred at ``centre``, turned by ``yaw`` about z."""
    c, s = math.cos(yaw), math.sin(yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    f = box_sdf(half)
    return (lambda p: f((np.asarray(p, np.float64).reshape(-1, 3) - centre) @ R)), R


def frame(a, y):
    a, y = np.asarray(a, np.float64), np.asarray(y, np.float64)
    return np.stack([np.cross(y, a), y, a], axis=1)


@pytest.mark.parametrize("side", [True, False])
def test_place_jaws_centres_and_closes_on_the_faces(panda, side):
    _, _, hand, _ = panda
    half = np.array([0.025, 0.03, 0.05])
    centre = np.array([0.5, 0.15, half[2]])
    sdf, _ = world_box(centre, half)
    R = frame([1.0, 0.0, 0.0] if side else [0.0, 0.0, -1.0], [0.0, 1.0, 0.0])
    aim = centre + np.array([0.0, 0.006, 0.0])  # the approach line 6 mm off the box's centre plane (10 mm free)
    p = place_jaws(hand, R, aim, 0.25, sdf, UP, 0.0, 0.06)
    assert p.holds and p.slid and np.all(p.touched) and np.all(p.in_cone)
    np.testing.assert_allclose(p.opening, half[1] + PAD, atol=TOL + 1e-4)  # centred: both jaws at half the width
    assert abs(p.T[1, 3] - centre[1]) < 1e-4
    np.testing.assert_allclose(sdf(p.contacts), 0.0, atol=1e-3)
    # the contacts on the two y faces
    np.testing.assert_allclose(np.sort(np.abs(p.contacts[:, 1] - centre[1])), [half[1]] * 2, atol=1e-3)


def test_place_jaws_wider_than_the_stroke_does_not_hold(panda):
    _, _, hand, _ = panda
    half = np.array([0.05, 0.05, 0.05])
    sdf, _ = world_box(np.array([0.5, 0.15, 0.05]), half)
    p = place_jaws(hand, frame([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]), np.array([0.5, 0.15, 0.05]), 0.25, sdf, UP, 0.0, 0.06)
    assert not p.holds


def _rendered_box(spec, robot, extents, yaw):
    """A box standing on the table where the Panda's spec puts objects, seen by its fixed camera."""
    from nbvjax.scan.looks import near
    from nbvjax.sim.bodies import ARM, HAND
    from nbvjax.sim.render import render
    from nbvjax.sim.rig import RobotRig
    from nbvjax.sim.scene import resting_pose

    rig = RobotRig.from_spec(spec, robot)
    q = np.zeros(robot.num_joints)
    q[[robot.joint_index(j) for j in spec.arm_joints]] = spec.home
    mesh = trimesh.creation.box(extents=extents)
    T_wo = resting_pose(mesh, Table(), xy=spec.object_xy, yaw=yaw)
    f = render(rig.scene(q, mesh, T_world_obj=T_wo), DepthSensor.primesense(), noise=True, rng=1)
    depth = near(
        np.where(np.isin(f.labels, (ARM, HAND)), 0.0, f.depth), f.T_world_cam, DepthSensor.primesense(), spec.object_xy
    )
    sdf, R = world_box(T_wo[:3, 3], 0.5 * np.asarray(extents), yaw)
    np.testing.assert_allclose(R, T_wo[:3, :3], atol=1e-9)  # resting_pose turns the box by yaw
    return depth, f.T_world_cam, sdf, R


@pytest.mark.slow
def test_jaw_initial_grasps_on_a_rendered_box_with_ik(panda):
    spec, robot, hand, q = panda
    depth, T_wc, sdf, R_box = _rendered_box(spec, robot, (0.06, 0.05, 0.16), yaw=0.4)
    gs = jaw_initial_grasps(depth, T_wc, DepthSensor.primesense(), robot, hand, q, table_z=0.0)
    g = gs[0]
    assert g.valid and g.mode == "side" and g.q_arm is not None and g.hand_q.shape == (2,)
    # closing along a face normal of the true box, approaching horizontally
    assert np.max(np.abs(R_box.T @ g.T_world_hand[:3, 1])) > math.cos(math.radians(5))
    assert abs(g.approach @ UP) < 1e-6
    # planned on the seen points' box: the contacts within a centimetre of the true faces (one view)
    assert len(g.contacts) == 2 and np.all(np.abs(sdf(g.contacts)) < 0.01)
    T = np.asarray(link_poses(robot, jnp.asarray(g.q_arm, jnp.float32), (spec.grasp_link,))[0], np.float64)
    assert np.linalg.norm(T[:3, 3] - g.T_world_hand[:3, 3]) < 2e-3
    assert g.q_arm[robot.joint_index(spec.finger_joints[0])] == pytest.approx(g.hand_q[0], abs=1e-6)
    # valid plans first
    valid = [p.valid for p in gs]
    assert valid == sorted(valid, reverse=True)


def test_rim_frames_take_the_edge_from_above_closing_radially():
    """On the seen points of a ring (radius 7 cm, 5 cm tall, centre (0.5, 0.1)): one aim per azimuth step at
    the outermost point, RIM_DEPTH below the top, the hand looking down and closing along the radius (both
    signs); rotations proper. An azimuth with no seen point gives none."""
    from nbvjax.grasps.jaw_initial import RIM_AZIMUTHS, RIM_DEPTH, rim_frames, seen_box
    from nbvjax.grasps.perception import TabletopObject

    phi = np.linspace(0.0, 1.5 * np.pi, 270, endpoint=False)  # three quarters of the ring seen
    z = np.linspace(0.0, 0.05, 6)
    ring = np.array([[0.5 + 0.07 * math.cos(p), 0.1 + 0.07 * math.sin(p), h] for p in phi for h in z])
    obj = TabletopObject(ring, UP, 0.0)
    box = seen_box(obj)
    frames = rim_frames(obj, box)
    step = 2 * math.pi / RIM_AZIMUTHS
    assert 2 * 8 <= len(frames) < 2 * RIM_AZIMUTHS  # both signs at the seen azimuths only
    for R, aim in frames:
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(R[:, 2], -UP, atol=1e-12)  # from above
        out = aim[:2] - box.centre[:2]
        assert abs(R[:2, 1] @ out) / np.linalg.norm(out) > math.cos(step / 2)  # closing along the radius
        assert abs(R[2, 1]) < 1e-12
        assert aim[2] == pytest.approx(0.05 - RIM_DEPTH, abs=1e-9)
        # the outermost seen point of its sector (about the box centre), brute force
        rel = ring[:, :2] - box.centre[:2]
        gap = np.angle(np.exp(1j * (np.arctan2(rel[:, 1], rel[:, 0]) - math.atan2(out[1], out[0]))))
        assert np.linalg.norm(out) == pytest.approx(np.linalg.norm(rel[np.abs(gap) < step / 2], axis=1).max())


@pytest.mark.slow
def test_an_open_bowl_wider_than_the_stroke_is_taken_by_its_rim(panda):
    """A 14 cm open bowl (4 mm wall, 4.5 cm tall) that the 8 cm stroke cannot span either way: no top or side
    plan holds, and the valid plans take the rim from above, the jaws closing radially on the wall (checked
    against the true mesh's surface, trimesh)."""
    from nbvjax.scan.looks import near
    from nbvjax.sim.bodies import ARM, HAND
    from nbvjax.sim.render import render
    from nbvjax.sim.rig import RobotRig
    from nbvjax.sim.scene import resting_pose

    spec, robot, hand, q = panda
    wall = trimesh.creation.annulus(r_min=0.066, r_max=0.07, height=0.045)
    wall.apply_translation([0.0, 0.0, 0.0225])
    base = trimesh.creation.cylinder(radius=0.07, height=0.005)
    base.apply_translation([0.0, 0.0, 0.0025])
    bowl = trimesh.util.concatenate([wall, base])
    T_wo = resting_pose(bowl, Table(), xy=spec.object_xy, yaw=0.0)
    rig = RobotRig.from_spec(spec, robot)
    f = render(rig.scene(q, bowl, T_world_obj=T_wo), DepthSensor.primesense(), noise=True, rng=1)
    depth = np.where(np.isin(f.labels, (ARM, HAND)), 0.0, f.depth)
    depth = near(depth, f.T_world_cam, DepthSensor.primesense(), spec.object_xy)
    plans = jaw_initial_grasps(depth, f.T_world_cam, DepthSensor.primesense(), robot, hand, q, table_z=0.0, ik=False)
    assert not any(p.valid for p in plans if p.mode != "rim")
    rims = [p for p in plans if p.valid]
    assert rims and all(p.mode == "rim" for p in rims) and plans[: len(rims)] == rims  # valid first
    world = bowl.copy().apply_transform(T_wo)
    axis_xy = T_wo[:2, 3]
    for p in rims:
        assert p.approach @ UP == pytest.approx(-1.0, abs=1e-6)
        contact_xy = p.contacts[:, :2].mean(axis=0) - axis_xy
        radial = np.append(contact_xy / np.linalg.norm(contact_xy), 0.0)
        assert abs(radial @ p.T_world_hand[:3, 1]) > math.cos(math.radians(20))  # closing across the wall
        _, distance, _ = trimesh.proximity.closest_point(world, p.contacts)
        assert len(p.contacts) == 2 and np.all(distance < 0.01)  # a centimetre, as the box's (one view)
        radii = np.linalg.norm(p.contacts[:, :2] - axis_xy, axis=1)
        assert radii.min() < 0.068 < radii.max()  # one jaw inside the wall, one outside


def test_jaw_initial_grasps_from_above_on_a_lying_box(panda):
    spec, robot, hand, q = panda
    depth, T_wc, sdf, R_box = _rendered_box(spec, robot, (0.16, 0.05, 0.06), yaw=0.4)
    g = jaw_initial_grasps(depth, T_wc, DepthSensor.primesense(), robot, hand, q, table_z=0.0, ik=False)[0]
    assert g.valid and g.mode == "top" and g.approach @ UP == pytest.approx(-1.0)
    # across the box's 5 cm side: the closing direction along the box's y axis
    assert abs(R_box[:, 1] @ g.T_world_hand[:3, 1]) > math.cos(math.radians(5))
    assert np.all(np.abs(sdf(g.contacts)) < 0.01)


HALF = np.array([0.025, 0.035, 0.07])


@pytest.fixture(scope="module")
def box_case():
    T = np.eye(4)
    c, s = math.cos(0.3), math.sin(0.3)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = [0.5, 0.15, Table().top_z + HALF[2]]
    return analytic_box_volume(HALF), T


def _face_normal(p):
    """Outward normal of the box HALF (object frame) at surface points p (k, 3): the face nearest each."""
    k = np.argmax(np.abs(p) / HALF, axis=1)
    n = np.zeros_like(p)
    n[np.arange(len(p)), k] = np.sign(p[np.arange(len(p)), k])
    return n


def _edge_distance(p):
    """Distance (k,) of surface points p (k, 3) of the box HALF to the nearest edge of their face."""
    k = np.argmax(np.abs(p) / HALF, axis=1)
    gaps = HALF - np.abs(p)
    gaps[np.arange(len(p)), k] = np.inf
    return gaps.min(axis=1)


@pytest.mark.slow  # the jaw lattice's evaluation program (~15 s here)
def test_jaw_candidates_legal_and_scored_as_documented(panda, box_case):
    _, robot, hand, _ = panda
    volume, T_wo = box_case
    gs = jaw_candidate_grasps(volume, T_wo, robot, hand, None, n_approaches=32, n_rolls=4, top_k=8)
    assert 1 <= len(gs) <= 8
    scores = [g.score for g in gs]
    assert scores == sorted(scores, reverse=True) and all(0 < s <= 1 for s in scores)
    target = approach_target(volume)
    c_min = friction_cone_cos(0.5)
    pushes = np.asarray(hand.closing_directions, np.float64)
    vox = float(volume.voxel_size)
    checked = 0
    for g in gs:
        assert g.hand_q.shape == (2,) and len(g.contacts) == 2
        np.testing.assert_allclose(box_sdf(HALF)(g.contacts), 0.0, atol=vox)
        # The score against the analytic normals where both contacts are two voxels from the face's edges
        # (nearer, the sampled field rounds the edge over about a voxel and its gradient turns).
        if np.min(_edge_distance(g.contacts)) < 2 * vox:
            continue
        checked += 1
        n = _face_normal(g.contacts)
        push = pushes @ g.T_obj_hand[:3, :3].T  # each jaw's closing direction, object frame
        cos = np.sum(push * -n, axis=1)
        assert np.all(cos >= c_min - 0.01)
        margin = (cos.min() - c_min) / (1 - c_min)
        d = np.linalg.norm(g.contacts.mean(axis=0) - target.center)
        assert g.score == pytest.approx(margin * (1 - min(1.0, d / target.radius)), abs=0.05)
        # the hand (all its sampled points) above the table
        pts, rad = hand.points(np.asarray(g.hand_q, np.float32)).all_points()
        world = (np.asarray(pts, np.float64) @ g.T_obj_hand[:3, :3].T + g.T_obj_hand[:3, 3]) @ T_wo[:3, :3].T
        assert np.min(world[:, 2] + T_wo[2, 3] - np.asarray(rad)) >= -1e-3
    assert checked >= 1


@pytest.mark.slow
def test_jaw_candidates_reachable(panda, box_case):
    spec, robot, hand, q = panda
    volume, T_wo = box_case
    gs = jaw_candidate_grasps(volume, T_wo, robot, hand, q, n_approaches=32, n_rolls=4, top_k=3)
    assert gs
    for g in gs:
        T = np.asarray(link_poses(robot, jnp.asarray(g.q_arm, jnp.float32), (spec.grasp_link,))[0], np.float64)
        assert np.linalg.norm(T[:3, 3] - (T_wo @ g.T_obj_hand)[:3, 3]) < 2e-3
        assert g.q_arm[robot.joint_index(spec.finger_joints[0])] == pytest.approx(g.hand_q[0], abs=1e-6)


def test_bad_input_names_the_argument(panda, box_case):
    spec, robot, _, q = panda
    volume, T_wo = box_case
    barrett = hand_for("barrett")
    with pytest.raises(ValueError, match="hand"):
        jaw_candidate_grasps(volume, T_wo, robot, barrett, None)
    with pytest.raises(ValueError, match="n_approaches"):
        jaw_candidate_grasps(volume, T_wo, robot, hand_for(spec, robot), None, n_approaches=0)
    with pytest.raises(ValueError, match="hand"):
        jaw_initial_grasps(np.zeros((480, 640)), np.eye(4), DepthSensor.primesense(), robot, barrett, q)
