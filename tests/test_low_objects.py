"""Low and flat objects (issue 22): the fingertip pinch (``nbvjax.grasps.pinch``).

References independent of the grasp planner's sampled hand model: the hand's exact collision primitives
(capsules, the palm box) posed by forward kinematics of the URDF, the analytic signed distance of a box,
and the table as the plane z = 0. Checked: the pinch's fingertips touch the box's side faces (not its top
edges) within the closure's analytic resolution; no primitive of the hand is below the table top, at the
grasp nor anywhere along the fingers' closing sweep; the pinch's frames and palm heights; the model's
height; candidate pinches on an analytic box volume; the initial grasp on a rendered low box; and (slow) a
2 cm box scanned end to end.
"""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from nbvjax import grasps
from nbvjax.grasps import pinch
from nbvjax.grasps.hand import hand_model
from nbvjax.kinematics import Robot, forward_kinematics, link_poses
from nbvjax.robots import (
    BH_A1,
    BH_A2,
    BH_A3,
    BH_D3,
    BH_PROXIMAL_MAX,
    HAND_FINGER_JOINTS,
    HAND_LINKS,
    wam_bhand_urdf_path,
    wam_default_configuration,
)
from nbvjax.volume import Volume

FINGERS = {1: ("bhand_f1_link2", "bhand_f1_link3"), 2: ("bhand_f2_link2", "bhand_f2_link3")}
FINGERS[3] = ("bhand_f3_link2", "bhand_f3_link3")
# The closure's resolution: 48 scan steps over the proximal range, 12 bisections; a point of a finger at most
# A1 + A2 + A3 + D3 from the proximal axis moves by at most that times the angle step; the tabulated
# finger points interpolate within 1e-5 m (nbvjax.grasps.hand); float32 rounding at ~1 m adds ~1e-6 m.
CLOSURE_TOL = (BH_A1 + BH_A2 + BH_A3 + BH_D3) * BH_PROXIMAL_MAX / 48 / 2**12 + 1e-5 + 2e-6


@pytest.fixture(scope="module")
def wam():
    return Robot.from_urdf(wam_bhand_urdf_path())


def box_sdf(half, T_world_box):
    """The exact signed distance (m) of a box of half extents ``half`` posed at ``T_world_box``."""
    half = np.asarray(half, np.float64)
    inv = np.linalg.inv(T_world_box)

    def f(p):
        q = np.asarray(p, np.float64).reshape(-1, 3) @ inv[:3, :3].T + inv[:3, 3]
        d = np.abs(q) - half
        return np.linalg.norm(np.maximum(d, 0.0), axis=-1) + np.minimum(d.max(axis=-1), 0.0)

    return f


def hand_primitives(robot, T_world_hand, hand_q):
    """The hand's exact primitives in the world: {link: [(start, end, radius)]} capsules and the palm box's
    8 corners, from forward kinematics of the URDF with the hand joints at ``hand_q``."""
    q = np.zeros(robot.num_joints, np.float32)
    for name, v in zip(HAND_FINGER_JOINTS, hand_q):
        q[robot.joint_index(name)] = v
    T = np.asarray(link_poses(robot, jnp.asarray(q), HAND_LINKS, relative_to="bhand_grasp"), np.float64)
    T = np.einsum("ij,kjl->kil", T_world_hand, T)
    caps: dict[str, list] = {}
    for k, li in enumerate(robot.capsule_link):
        name = robot.link_names[li]
        if name in HAND_LINKS:
            Tl = T[HAND_LINKS.index(name)]
            s = Tl[:3, :3] @ np.asarray(robot.capsule_start[k]) + Tl[:3, 3]
            e = Tl[:3, :3] @ np.asarray(robot.capsule_end[k]) + Tl[:3, 3]
            caps.setdefault(name, []).append((s, e, float(robot.capsule_radius[k])))
    kb = next(k for k, l in enumerate(robot.box_link) if robot.link_names[l] == "bhand_palm")
    Tb = T[0] @ np.asarray(robot.box_pose[kb], np.float64)
    h = np.asarray(robot.box_half_extents[kb], np.float64)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
    return caps, corners @ Tb[:3, :3].T + Tb[:3, 3]


def lowest_z(caps, corners) -> float:
    """The lowest world z of capsules (endpoints minus radius) and palm corners."""
    zc = min(min(s[2], e[2]) - r for cs in caps.values() for s, e, r in cs)
    return min(zc, float(corners[:, 2].min()))


def finger_contact(caps, k, sdf, n=400):
    """Finger k's exact distance to ``sdf``'s surface (capsule axis sampled at n points per link, minus
    its radius) and the axis point nearest to the surface."""
    best = (np.inf, None)
    for link in FINGERS[k]:
        for s, e, r in caps[link]:
            p = s + np.linspace(0.0, 1.0, n)[:, None] * (e - s)
            d = sdf(p) - r
            i = int(np.argmin(d))
            best = min(best, (float(d[i]), p[i]), key=lambda t: t[0])
    return best


def nearest_on_box(p, half, T_world_box):
    """The point of the box (half extents, pose) nearest to the outside point p, in the box frame."""
    inv = np.linalg.inv(T_world_box)
    q = inv[:3, :3] @ p + inv[:3, 3]
    return np.clip(q, -np.asarray(half), np.asarray(half))


def box_on_table(extents, xy=(0.6, 0.15), yaw=0.3):
    half = 0.5 * np.asarray(extents, np.float64)
    T = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = [xy[0], xy[1], half[2]]  # the table top is z = 0
    return half, T


def check_side_contacts(robot, T_world_hand, hand_q, half, T_box, tol_touch=3e-3, tol_inside=CLOSURE_TOL + 1e-4):
    """At least two fingers touch the box within ``tol_touch``, each touching one on a side face (the
    nearest box point strictly below the top face, on a vertical face), none inside it by more than
    ``tol_inside`` (default: the closure's resolution); nothing of the hand below the table. Returns the
    fingers touching."""
    caps, corners = hand_primitives(robot, T_world_hand, hand_q)
    sdf = box_sdf(half, T_box)
    touching = []
    for k in (1, 2, 3):
        d, p = finger_contact(caps, k, sdf)
        assert d >= -tol_inside, f"finger {k} inside the box by {-d:.2e} m"
        if d <= tol_touch:
            touching.append(k)
            q = nearest_on_box(p, half, T_box)
            on_side = max(abs(q[0]) - half[0], abs(q[1]) - half[1])
            assert on_side == pytest.approx(0.0, abs=1e-9), f"finger {k}'s contact {q} is not on a side face"
            assert -half[2] < q[2] < half[2] - 1e-4, f"finger {k}'s contact {q} is on the top edge"
    assert len(touching) >= 2
    assert lowest_z(caps, corners) >= 0.0
    return touching


def check_sweep_above_table(robot, T_world_hand, hand_q, n=120):
    """Every finger's exact primitives stay above the table all along its closing from 0 to ``hand_q``."""
    for t in np.linspace(0.0, 1.0, n):
        caps, corners = hand_primitives(robot, T_world_hand, np.concatenate([[hand_q[0]], t * hand_q[1:]]))
        assert lowest_z(caps, corners) >= -CLOSURE_TOL, f"the hand passes through the table at {t:.2f} of its closing"


# --- the pinch's geometry --------------------------------------------------------------------------------
def test_pinch_frames_and_standoffs():
    up = np.array([0.0, 0.0, 1.0])
    long, short = pinch.footprint_axes(np.random.default_rng(0).normal(size=(500, 3)) * [0.08, 0.03, 0.01], up)
    assert abs(long @ up) < 1e-12 and abs(short @ up) < 1e-12 and abs(long @ short) < 1e-12
    assert abs(long[0]) > 0.99  # the points spread most along x
    assert pinch.pinch_frames(long, short, up).shape == (4, 3, 3)  # straight down: across +-, along +-
    tilt = math.radians(10.0)
    Rs = pinch.pinch_frames(long, short, up, tilts=(0.0, tilt, -tilt))
    assert Rs.shape == (12, 3, 3)
    for k, R in enumerate(Rs):
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        assert abs(R[:, 1] @ up) < 1e-12  # the fingers close horizontally
        assert math.acos(-R[:, 2] @ up) == pytest.approx([0.0, tilt, tilt][k % 3], abs=1e-7)  # down, tilted
        assert abs(R[:, 1] @ (short if k < 6 else long)) == pytest.approx(1.0)
    offs = pinch.pinch_standoffs()
    assert offs[0] == 0.0 and offs[-1] == pytest.approx(pinch.PINCH_RISE)
    np.testing.assert_allclose(np.diff(offs), pinch.PINCH_STEP, atol=1e-9)


def analytic_box_volume(half, T_world_box, voxel=0.002, extent=0.1):
    """A fully observed volume (object frame = the box's) of the box: D = the true distance in the band."""
    v = Volume.create([-extent] * 3, [extent] * 3, voxel)
    d = box_sdf(half, np.eye(4))(np.asarray(v.centers(), np.float64).reshape(-1, 3)).reshape(v.shape)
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


def test_model_height_of_a_low_box():
    half, T = box_on_table((0.11, 0.08, 0.02))
    volume = analytic_box_volume(half, T, voxel=0.004)
    # the surface itself (-mu < D <= 0): the top voxel centres lie within a voxel of the top face (the band
    # in front of the surface, 0 < D < mu, would read up to a truncation higher)
    h = grasps.model_height(volume, T, 0.0)
    assert 2 * half[2] - 0.004 <= h <= 2 * half[2] + 0.004 < 2 * half[2] + float(volume.truncation)
    assert h < grasps.LOW_OBJECT_HEIGHT


# --- the lowest pinch against an analytic box on the table ------------------------------------------------
@pytest.mark.parametrize("extents", [(0.16, 0.07, 0.015), (0.11, 0.08, 0.02), (0.064, 0.032, 0.025)])
def test_lowest_pinch_touches_the_side_faces_above_the_table(wam, extents):
    half, T_box = box_on_table(extents)
    obj = box_sdf(half, T_box)
    table = lambda p: np.asarray(p, np.float64).reshape(-1, 3)[:, 2]
    env = lambda p: np.minimum(obj(p), table(p))
    search = pinch.PinchSearch(env, obj, table, hand_model(wam))
    up = np.array([0.0, 0.0, 1.0])
    corners = np.asarray([T_box[:3, :3] @ (half * s) + T_box[:3, 3] for s in _signs()])
    long, short = pinch.footprint_axes(corners, up)
    R = pinch.pinch_frames(long, short, up, tilts=(0.0,))[0]  # across the short side, straight down
    centre = T_box[:3, 3]
    # the open hand's first contact: the palm on the top face, half a height above the centre
    s = pinch.lowest_pinch(search, R, centre, R[:, 2], float(half[2]))
    assert s is not None
    Th = np.eye(4)
    Th[:3, :3], Th[:3, 3] = R, centre - s * R[:, 2]
    q0 = wam_default_configuration(wam, scan=False)
    hand_q = grasps.close_fingers(wam, q0, Th, env, spread=pinch.PINCH_SPREAD)
    touching = check_side_contacts(wam, Th, hand_q, half, T_box)
    assert len(touching) == 3  # F1 and F2 on one side face, F3 on the other
    check_sweep_above_table(wam, Th, hand_q)
    # the lowest: 1 mm lower and the closing fingers reach the table (or miss the object)
    Th_low = Th.copy()
    Th_low[2, 3] -= 0.0011
    low_q = grasps.close_fingers(wam, q0, Th_low, env, spread=pinch.PINCH_SPREAD)
    assert pinch.hand_clearance(search, Th_low, low_q) < pinch.TABLE_CLEARANCE


def _signs():
    return [np.array([sx, sy, sz]) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]


# --- candidate pinches on a model, the initial pinch on a rendered box, a scan ------------------------------
@pytest.mark.slow
def test_pinch_grasps_on_a_low_box_volume(wam):
    half, T_box = box_on_table((0.11, 0.08, 0.02), yaw=0.5)
    volume = analytic_box_volume(half, T_box)
    gs = grasps.pinch_grasps(volume, T_box, wam, None, table_z=0.0, top_k=5)
    assert 1 <= len(gs) <= 5
    assert [g.score for g in gs] == sorted((g.score for g in gs), reverse=True)
    for g in gs:
        assert g.mode == "pinch"  # executed as a pinch (GraspSteps._pick_up: the guarded approach)
        T_world_hand = T_box @ g.T_obj_hand
        assert T_world_hand[2, 2] == pytest.approx(-1.0, abs=1e-6)  # straight from above
        # planned on the model: a legal grasp penetrates the model's field by at most half a voxel, and
        # the field (trilinear in exact distances) is exact on a face, off by less than a voxel at an edge
        check_side_contacts(wam, T_world_hand, g.hand_q, half, T_box, tol_inside=float(volume.voxel_size))
        check_sweep_above_table(wam, T_world_hand, g.hand_q)
    # the ordinary family has no grasp there: every one closes its fingers into the table
    assert grasps.candidate_grasps(volume, T_box, wam, None, table_z=0.0, n_approaches=32, n_rolls=4) == []


@pytest.mark.slow
def test_initial_grasp_pinches_a_rendered_low_box(wam):
    """Planned on the seen points alone, executed by the simulated rig's guarded approach on the true box:
    the fingertips pinch its sides, nothing of the hand or arm below the table."""
    import trimesh

    from nbvjax.rig import GraspRequest
    from nbvjax.scan.loop import APPROACH_OVERTRAVEL, APPROACH_STANDOFF, MAX_BACKOFF
    from nbvjax.sim.world import SimRig

    extents = (0.11, 0.08, 0.02)
    world = SimRig(trimesh.creation.box(extents), object_xy=(0.6, 0.15), object_yaw=0.3, noise=False)
    look = world.look_at_object()
    g = grasps.initial_grasp(look.depth, look.T_world_cam, world.sensor, world.robot, world.q_home, seed=0)
    assert g.valid and g.mode == "pinch" and g.q_arm is not None
    request = GraspRequest(
        np.asarray(g.q_arm), float(g.hand_q[0]), APPROACH_STANDOFF, APPROACH_OVERTRAVEL, MAX_BACKOFF, g.mode
    )
    result = world.grasp(request)
    assert result.holds
    half = 0.5 * np.asarray(extents)
    T_box = np.asarray(world.T_world_obj_rest, np.float64)  # the box mesh is centred on its frame
    check_side_contacts(wam, result.T_world_hand, result.hand_q, half, T_box)
    check_sweep_above_table(wam, result.T_world_hand, result.hand_q)
    # the joints where the hand stopped reach it, and no link of the hand or arm is below the table there
    Tq = np.asarray(forward_kinematics(wam, jnp.asarray(result.q_arm, jnp.float32)), np.float64)
    np.testing.assert_allclose(Tq[wam.link_index("bhand_grasp")][:3, 3], result.T_world_hand[:3, 3], atol=2e-3)
    for k, li in enumerate(wam.capsule_link):
        if wam.link_names[li].startswith(("bhand", "wam_link3", "wam_link4", "wam_link5", "wam_link6", "wam_link7")):
            s = Tq[li, :3, :3] @ np.asarray(wam.capsule_start[k]) + Tq[li, :3, 3]
            e = Tq[li, :3, :3] @ np.asarray(wam.capsule_end[k]) + Tq[li, :3, 3]
            assert min(s[2], e[2]) - float(wam.capsule_radius[k]) >= -2e-3, wam.link_names[li]


@pytest.mark.slow
def test_a_2cm_box_scans_to_completion(tmp_path):
    import trimesh

    from nbvjax.scan import ScanConfig, run_scan

    config = ScanConfig(
        max_grasps=2,
        max_views=6,
        max_views_per_grasp=3,
        n_directions=24,
        n_rolls=2,
        ranges=(0.7, 0.8),
        rate_hz=1.0,
        n_grasp_rolls=2,
        top_grasps=3,
        n_eval_samples=3000,
    )
    mesh = tmp_path / "box_2cm" / "mesh.stl"
    mesh.parent.mkdir()
    trimesh.creation.box((0.11, 0.08, 0.02)).export(mesh)
    result = run_scan(str(mesh), config, out=tmp_path / "run")
    state = result.state
    assert not state.failed, state.stop_reason
    assert len(state.views) >= 1 and state.complete
    assert state.grasps[0].mode == "pinch"
    for g in state.grasps:  # the real fingers closed on the true object: at least two stopped on it
        assert np.sum(np.asarray(g.hand_q)[1:] < BH_PROXIMAL_MAX - 1e-3) >= 2


def test_close_fingers_stop_on_the_table(wam):
    """A hand 6 cm above an empty table, from above: its fingers would swing 9.5 cm down; with ``table_z``
    they stop on the table (no primitive below it by more than the closure's resolution), without it they
    close fully through it."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # z (approach) down
    T[:3, 3] = [0.6, 0.1, 0.06]
    q0 = wam_default_configuration(wam, scan=False)
    nothing = lambda p: np.full(len(np.asarray(p).reshape(-1, 3)), 1.0)
    free = grasps.close_fingers(wam, q0, T, nothing, spread=0.0)
    np.testing.assert_allclose(free[1:], BH_PROXIMAL_MAX)
    assert lowest_z(*hand_primitives(wam, T, np.concatenate([[0.0], [math.radians(60.0)] * 3]))) < 0.0
    stopped = grasps.close_fingers(wam, q0, T, nothing, spread=0.0, table_z=0.0)
    assert np.all(stopped[1:] < math.radians(60.0))
    caps, corners = hand_primitives(wam, T, stopped)
    assert lowest_z(caps, corners) == pytest.approx(0.0, abs=CLOSURE_TOL + 1e-4)
    check_sweep_above_table(wam, T, stopped, n=40)
