"""nbvjax.hands against independent references.

The Franka Hand's geometry is read here straight from ``robots/panda.urdf`` with ElementTree (joint origins,
axes, collision boxes and cylinders; not through ``Robot.from_urdf``) and placed with NumPy. Against it: the
gap at which the parallel jaws stop on a box centred between them (width / 2 plus the pads' inner-face offset,
to the bisection tolerance), on a sphere (the exact sphere-to-box first contact, within the sampling sag),
on an off-centre box (the near jaw only), on an object wider than the stroke (nothing held); the jaw points
lie on the URDF boxes; the antipodal check against the analytic face angle. The BarrettHand wrapper agrees
bit for bit with ``close_fingers``. Bad input raises ValueError naming the key.
"""

import math
import re
import xml.etree.ElementTree as ET

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nbvjax import hands
from nbvjax.geometry import manipulator_occluder
from nbvjax.grasps import close_fingers
from nbvjax.grasps.closing import host_field
from nbvjax.kinematics import Robot, forward_kinematics, link_poses, set_joints
from nbvjax.robots import (
    HAND_LINKS,
    RobotSpec,
    RobotSpecError,
    panda_urdf_path,
    panda_urdf_text,
    wam_bhand_urdf_path,
    wam_default_configuration,
)

STEPS, BISECT = 32, 12
STROKE = 0.04
TOL = STROKE / (STEPS * 2**BISECT) + 2e-7  # bisection bracket + float32 rounding (m)


# --- the URDF, read independently ------------------------------------------------------------------------
def _rpy(r, p, y):
    cx, sx, cy, sy, cz, sz = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def _origin(el):
    T = np.eye(4)
    o = el.find("origin")
    if o is not None:
        T[:3, :3] = _rpy(*map(float, o.get("rpy", "0 0 0").split()))
        T[:3, 3] = list(map(float, o.get("xyz", "0 0 0").split()))
    return T


def urdf_tables(text):
    """joints: name -> (parent, child, T_parent_joint, axis); links: name -> [(kind, T_link_geom, dims)]."""
    root = ET.fromstring(text)
    joints = {
        j.get("name"): (
            j.find("parent").get("link"),
            j.find("child").get("link"),
            _origin(j),
            np.array(list(map(float, (j.find("axis").get("xyz") if j.find("axis") is not None else "0 0 0").split()))),
        )
        for j in root.iter("joint")
    }
    links = {}
    for link in root.iter("link"):
        geoms = []
        for c in link.findall("collision"):
            g = c.find("geometry")
            box, cyl = g.find("box"), g.find("cylinder")
            if box is not None:
                geoms.append(("box", _origin(c), np.array(list(map(float, box.get("size").split()))) / 2))
            elif cyl is not None:
                geoms.append(("cylinder", _origin(c), (float(cyl.get("radius")), float(cyl.get("length")))))
        links[link.get("name")] = geoms
    return joints, links


@pytest.fixture(scope="module")
def urdf():
    return urdf_tables(panda_urdf_path().read_text())


def T_grasp_finger(urdf, joint, gap):
    """The finger link's pose in panda_grasp with its joint at ``gap`` (m), from the URDF text."""
    joints, _ = urdf
    _, _, T_hand_grasp, _ = joints["panda_grasp_joint"]
    _, _, T_hand_joint, axis = joints[joint]
    slide = np.eye(4)
    slide[:3, 3] = axis * gap
    return np.linalg.inv(T_hand_grasp) @ T_hand_joint @ slide


def box_corners(T, half):
    c = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    return c @ T[:3, :3].T + T[:3, 3]


def inner_face_offset(urdf):
    """How far the left finger's innermost box corner lies towards the centre of its joint origin (m): the
    jaw's inner face is at grasp y = gap - offset."""
    _, links = urdf
    T0 = T_grasp_finger(urdf, "panda_finger_joint1", 0.0)
    ys = [box_corners(T0 @ Tg, half)[:, 1].min() for kind, Tg, half in links["panda_leftfinger"] if kind == "box"]
    return -min(ys)


def box_sdf_np(p, T, half):
    """Exact signed distance (m) of points p (N, 3) to the box of half extents ``half`` posed by T."""
    q = (p - T[:3, 3]) @ T[:3, :3]
    d = np.abs(q) - half
    return np.linalg.norm(np.maximum(d, 0), axis=-1) + np.minimum(d.max(axis=-1), 0)


def sphere_first_contact(urdf, centre, r, step=1e-6):
    """The largest gap (m, closing from STROKE, on a ``step`` grid) at which any URDF box of either finger
    touches the sphere (exact point-to-box distances; the boxes translate along the joint axis)."""
    _, links = urdf
    gaps = np.arange(STROKE, -step / 2, -step)
    best = -np.inf
    for joint, link in (("panda_finger_joint1", "panda_leftfinger"), ("panda_finger_joint2", "panda_rightfinger")):
        T0, T1 = T_grasp_finger(urdf, joint, 0.0), T_grasp_finger(urdf, joint, 1.0)
        for kind, Tg, half in links[link]:
            if kind != "box":
                continue
            Tb = T0 @ Tg
            centres = Tb[:3, 3] + gaps[:, None] * (T1[:3, 3] - T0[:3, 3])
            q = (np.asarray(centre) - centres) @ Tb[:3, :3]
            e = np.abs(q) - half
            d = np.linalg.norm(np.maximum(e, 0), axis=-1) + np.minimum(e.max(axis=-1), 0) - r
            hit = np.flatnonzero(d <= 0)
            if len(hit):
                best = max(best, gaps[hit[0]])
    return best


# --- fields (jnp, grasp frame unless moved) --------------------------------------------------------------
def box_field(half, centre=(0.0, 0.0, 0.0), yaw=0.0):
    half, centre = jnp.asarray(half, jnp.float32), jnp.asarray(centre, jnp.float32)
    c, s = math.cos(yaw), math.sin(yaw)
    R = jnp.asarray([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], jnp.float32)

    def f(p):
        q = jnp.einsum("...i,ij->...j", p - centre, R)  # R^T (p - centre)
        d = jnp.abs(q) - half
        return jnp.linalg.norm(jnp.maximum(d, 0.0), axis=-1) + jnp.minimum(jnp.max(d, axis=-1), 0.0)

    return f


def sphere_field(centre, r):
    centre = jnp.asarray(centre, jnp.float32)
    return lambda p: jnp.linalg.norm(p - centre, axis=-1) - r


@pytest.fixture(scope="module")
def panda():
    return Robot.from_urdf(panda_urdf_path())


@pytest.fixture(scope="module")
def gripper(panda):
    return hands.hand_for("parallel", panda)


I3, O3 = jnp.eye(3, dtype=jnp.float32), jnp.zeros(3, jnp.float32)


def close(hand, field, R=I3, t=O3, **kw):
    return hand.close(field, R, t, n_steps=STEPS, n_bisect=BISECT, **kw)


# --- parallel hand: closing ---------------------------------------------------------------------------------
def test_inner_face_offset_is_the_pads(urdf):
    # The rubber pad's inner face: centre y 0.00758, depth 0.0152 (franka_hand boxes): 2e-5 m past the origin.
    assert inner_face_offset(urdf) == pytest.approx(0.0152 / 2 - 0.00758, abs=1e-12)


@pytest.mark.parametrize("width", [0.01, 0.03, 0.062])
def test_centred_box_stops_both_jaws_at_half_its_width(gripper, urdf, width):
    opening, touched = close(gripper, box_field([0.05, width / 2, 0.05]))
    ref = width / 2 + inner_face_offset(urdf)
    assert np.all(np.asarray(touched))
    o = np.asarray(opening, np.float64)
    assert o[0] == o[1]  # coupled jaws
    assert ref - TOL <= o[0] <= ref + 2e-7, (o, ref)  # on the touching side of the bracket


def test_jit_vmap_over_candidates_off_centre(gripper, urdf):
    # The same box (width 3 cm) shifted along the closing axis by e: the near jaw stops both.
    width, offs = 0.03, np.array([-0.006, -0.002, 0.0, 0.004, 0.009])
    f = box_field([0.05, width / 2, 0.05])
    ts = jnp.asarray(np.stack([np.zeros_like(offs), -offs, np.zeros_like(offs)], axis=1), jnp.float32)
    # The grasp frame at t = (0, -e, 0) in the box frame: the box at +e in the grasp frame.
    run = jax.jit(jax.vmap(lambda t: gripper.close(f, I3, t, n_steps=STEPS, n_bisect=BISECT)))
    opening, touched = (np.asarray(a) for a in run(ts))
    ref = width / 2 + np.abs(offs) + inner_face_offset(urdf)
    np.testing.assert_array_less(ref - TOL - 1e-9, opening[:, 0])
    np.testing.assert_array_less(opening[:, 0], ref + 2e-7)
    left_near = offs > 0  # the box towards +y: the left jaw (opening along +y) meets it first
    np.testing.assert_array_equal(touched[:, 0], left_near | (offs == 0))
    np.testing.assert_array_equal(touched[:, 1], ~left_near | (offs == 0))


def test_close_centred_complies_until_both_jaws_touch_jitted_and_on_a_host_field(gripper, urdf):
    # The 3 cm box at +e in the grasp frame: the wrist moves along the jaws' axis by e (half the free jaw's
    # gap, exact for flat faces up to the bisection bracket), then both jaws stop at half the width.
    from nbvjax.grasps.closing import jax_loop

    width, offs = 0.03, np.array([-0.009, -0.002, 0.0, 0.004, 0.012])
    half = np.array([0.05, width / 2, 0.05])
    f = box_field(half)
    ts = jnp.asarray(np.stack([np.zeros_like(offs), -offs, np.zeros_like(offs)], axis=1), jnp.float32)
    centred = lambda t: gripper.close_centred(f, I3, t, n_steps=STEPS, n_bisect=BISECT, loop=jax_loop)
    t, opening, touched = (np.asarray(a, np.float64) for a in jax.jit(jax.vmap(centred))(ts))
    assert touched.all(), touched
    np.testing.assert_allclose(t[:, 1], 0.0, atol=2 * TOL)  # the grasp frame is over the box's centre
    np.testing.assert_allclose(t[:, [0, 2]], 0.0, atol=1e-8)  # it moved along the jaws' axis only
    ref = width / 2 + inner_face_offset(urdf)
    np.testing.assert_allclose(opening, ref, atol=2 * TOL)
    # Eager, on a host callable (the rig's true object): the same poses.
    host = host_field(lambda p: box_sdf_np(p, np.eye(4), half))
    for k in (0, 4):
        t_host, opening_host, touched_host = gripper.close_centred(host, I3, ts[k], n_steps=STEPS, n_bisect=BISECT)
        np.testing.assert_allclose(np.asarray(t_host), t[k], atol=1e-6)
        np.testing.assert_allclose(np.asarray(opening_host), opening[k], atol=1e-6)
        assert np.asarray(touched_host).all()
    # A box wider than the stroke is never centred towards: nothing touches, the hand stays.
    t_wide, _, touched_wide = gripper.close_centred(box_field([0.05, 0.045, 0.05]), I3, O3)
    np.testing.assert_array_equal(np.asarray(t_wide), 0.0)
    assert not np.asarray(touched_wide).any()


def test_sphere_first_contact_matches_exact_boxes(panda, urdf):
    r, centre = 0.021, np.array([0.0, 0.003, 0.002])
    ref = sphere_first_contact(urdf, centre, r)
    fine = hands.ParallelHand.from_robot(panda, "panda_grasp", ("panda_finger_joint1", "panda_finger_joint2"),
                                         box_spacing=0.001)  # fmt: skip
    coarse = hands.hand_for("parallel", panda)
    for hand, spacing in ((fine, 0.001), (coarse, 0.004)):
        opening, touched = close(hand, sphere_field(centre, r))
        assert bool(touched[0]) and not bool(touched[1])  # centre at +y: the left jaw
        # Sampled faces touch no earlier than the exact box, later by at most the sag of the sphere over the
        # largest distance from a face point to its nearest sample (half a grid diagonal).
        sag = r - math.sqrt(r * r - spacing**2 / 2)
        assert ref - sag - TOL - 1e-6 <= float(opening[0]) <= ref + 1e-6 + 2e-7, (float(opening[0]), ref, sag)


def test_wider_than_the_stroke_and_out_of_reach_hold_nothing(gripper):
    wide = box_field([0.05, 0.045, 0.05])  # 9 cm > the 8 cm stroke: the open jaws are inside it
    opening, touched = close(gripper, wide)
    assert not np.any(np.asarray(touched))
    np.testing.assert_allclose(np.asarray(opening), [STROKE, STROKE])
    assert not bool(hands.antipodal_check(gripper, wide, I3, O3, opening, touched).ok)
    beyond = sphere_field([0.0, 0.0, 0.06], 0.01)  # past the fingertips (grasp z <= 0.0225 m)
    opening, touched = close(gripper, beyond)
    assert not np.any(np.asarray(touched))
    np.testing.assert_allclose(np.asarray(opening), [0.0, 0.0], atol=1e-9)


def test_opening0_starts_part_closed(gripper, urdf):
    f = box_field([0.05, 0.01, 0.05])
    opening, touched = close(gripper, f, opening0=jnp.asarray([0.02, 0.02]))
    ref = 0.01 + inner_face_offset(urdf)
    assert np.all(np.asarray(touched)) and ref - TOL <= float(opening[0]) <= ref + 2e-7
    opening, touched = close(gripper, f, opening0=jnp.asarray([0.005, 0.005]))  # already inside the box
    assert not np.any(np.asarray(touched)) and float(opening[0]) == pytest.approx(0.005, abs=1e-7)


# --- parallel hand: geometry ---------------------------------------------------------------------------------
def test_jaw_points_lie_on_the_urdf_boxes(gripper, urdf):
    _, links = urdf
    gap = 0.0137
    pts = np.asarray(gripper.points(jnp.asarray([gap, gap])).fingers, np.float64)  # (2, Pm, 3)
    for k, (joint, link) in enumerate((("panda_finger_joint1", "panda_leftfinger"),
                                       ("panda_finger_joint2", "panda_rightfinger"))):  # fmt: skip
        T = T_grasp_finger(urdf, joint, gap)
        boxes = [(T @ Tg, half) for kind, Tg, half in links[link] if kind == "box"]
        d = np.stack([box_sdf_np(pts[k], Tb, h) for Tb, h in boxes])  # (boxes, Pm)
        assert np.all(np.abs(d).min(axis=0) < 2e-6)  # every point on some box's surface
        assert np.all(d.min(axis=0) < 2e-6)  # inside or on the jaw
        for Tb, h in boxes:  # every box is sampled, corners included
            corners = box_corners(Tb, h)
            assert np.min(np.linalg.norm(pts[k][None] - corners[:, None], axis=-1), axis=1).max() < 2e-6


def test_static_points_on_the_hand_capsule_axis(gripper, urdf):
    joints, links = urdf
    [(_, Tg, (radius, length))] = links["panda_hand"]
    T = np.linalg.inv(joints["panda_grasp_joint"][2]) @ Tg
    half_seg = length / 2 - radius
    a, b = T[:3, :3] @ [0, 0, -half_seg] + T[:3, 3], T[:3, :3] @ [0, 0, half_seg] + T[:3, 3]
    p = np.asarray(gripper.static_points, np.float64)
    u = np.clip((p - a) @ (b - a) / np.dot(b - a, b - a), 0, 1)
    assert np.abs(np.linalg.norm(a + u[:, None] * (b - a) - p, axis=1)).max() < 2e-6
    np.testing.assert_allclose(np.asarray(gripper.static_radius), radius, rtol=1e-6)


def test_set_opening_and_occluder_agree_with_the_points(gripper, panda):
    arm = tuple(f"panda_joint{i}" for i in range(1, 8))
    q = set_joints(panda, jnp.zeros(panda.num_joints), arm, jnp.asarray([0.1, -0.5, 0.2, -2.0, 0.1, 1.7, 0.6]))
    jaws = ("panda_leftfinger", "panda_rightfinger")
    gap = jnp.asarray([0.021, 0.021])
    q = gripper.set_opening(q, gap)
    assert float(q[panda.joint_index("panda_finger_joint1")]) == pytest.approx(0.021)
    # FK of the jaw frames at the opening and fully open: their displacement is what the points moved by.
    T = np.asarray(link_poses(panda, q, jaws, relative_to="panda_grasp"))
    T_open = np.asarray(
        link_poses(panda, gripper.set_opening(q, gripper.open_opening), jaws, relative_to="panda_grasp")
    )
    pts = gripper.points(gap)
    moved = np.asarray(pts.fingers) - np.asarray(gripper.jaw_points)  # (2, Pm, 3)
    np.testing.assert_allclose(moved, np.broadcast_to((T - T_open)[:, None, :3, 3], moved.shape), atol=1e-6)
    # The occluder at q (root frame) holds every sample point (on or inside a box or the capsule).
    occ = gripper.occluder(q)
    assert occ.boxes.count == 10 and occ.capsules.count == 1
    Tw = np.asarray(forward_kinematics(panda, q))[panda.link_index("panda_grasp")]
    local = np.concatenate([np.asarray(pts.fingers).reshape(-1, 3), np.asarray(pts.static)])
    r = np.concatenate([np.asarray(pts.finger_radius).reshape(-1), np.asarray(pts.static_radius)])
    d = np.asarray(occ.signed_distance(jnp.asarray(local @ Tw[:3, :3].T + Tw[:3, 3], jnp.float32)))
    assert np.all(d + r < 1e-5)


@pytest.mark.parametrize(("yaw_deg", "held"), [(0.0, True), (15.0, True), (40.0, False)])
def test_antipodal_against_the_face_angle(gripper, yaw_deg, held):
    # A 2 cm slab turned about the approach axis: its face normals make yaw with the closing axis; the
    # friction cone of mu = 0.5 is atan(0.5) = 26.6 deg wide.
    f = box_field([0.1, 0.01, 0.05], yaw=math.radians(yaw_deg))
    opening, touched = close(gripper, f)
    res = hands.antipodal_check(gripper, f, I3, O3, opening, touched)
    assert np.all(np.asarray(touched))
    np.testing.assert_allclose(np.asarray(res.cos_angle), math.cos(math.radians(yaw_deg)), atol=2e-3)
    assert bool(res.ok) is held
    np.testing.assert_allclose(np.abs(np.asarray(f(res.contacts))), 0.0, atol=1e-4)


def test_approach_stops_the_open_hand_on_a_box(gripper):
    # Approach along grasp z = world -z onto a box top at z = 0.05: the lowest point is a fingertip
    # (grasp z = 0.0225 m at the tip box's far face).
    R = jnp.asarray(np.diag([1.0, -1.0, -1.0]), jnp.float32)
    f = box_field([0.1, 0.1, 0.05])
    s, ok = hands.approach(gripper, f, R, jnp.zeros(3), 0.5, n_steps=50, n_bisect=14)
    tip = float(np.max(np.asarray(gripper.jaw_points)[..., 2]))
    assert bool(ok) and float(s) == pytest.approx(0.05 + tip, abs=0.5 / 50 / 2**14 + 1e-6)


# --- BarrettHand wrapper ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def wam():
    return Robot.from_urdf(wam_bhand_urdf_path())


@pytest.mark.slow  # compiles both closing programs (~9 s here)
def test_barrett_close_is_close_fingers_bit_for_bit(wam):
    q = wam_default_configuration(wam, scan=False)
    rng = np.random.default_rng(3)
    base = hands.hand_for("barrett", wam)
    assert isinstance(base, hands.Hand)
    for spread, n_poses in ((0.0, 2), (0.9, 2)):
        hand = base.with_spread(spread)
        for _ in range(n_poses):
            T = np.eye(4)
            T[:3, :3] = np.linalg.qr(rng.normal(size=(3, 3)))[0]
            T[:3, :3] *= np.sign(np.linalg.det(T[:3, :3]))
            T[:3, 3] = rng.normal(scale=0.05, size=3)
            # A sphere in front of the palm (hand frame), so that the fingers close on it.
            c = T[:3, :3] @ (np.array([0.0, 0.01, 0.06]) + rng.normal(scale=0.01, size=3)) + T[:3, 3]
            sdf = lambda p, c=c: np.linalg.norm(p - c, axis=-1) - 0.04
            ref = close_fingers(wam, q, T, sdf, spread=spread)
            R, t = jnp.asarray(T[:3, :3], jnp.float32), jnp.asarray(T[:3, 3], jnp.float32)
            angles, touched = hand.close(host_field(sdf), R, t)
            assert np.array_equal(np.asarray(angles, np.float64), ref[1:]), (angles, ref)
            assert np.array_equal(np.asarray(touched), ref[1:] < math.radians(140.0) - 1e-6)
            assert np.sum(np.asarray(touched)) >= 2
            # Starting from an explicit opening0 = 0 scans the closing fraction: the same contact to the
            # bisection bracket (140 deg / (48 * 2**12)).
            again, _ = hand.close(host_field(sdf), R, t, opening0=jnp.zeros(3))
            np.testing.assert_allclose(np.asarray(again), ref[1:], atol=math.radians(140.0) / (48 * 2**12) + 1e-6)
    occ = hand.occluder(jnp.asarray(q))
    ref_occ = manipulator_occluder(wam, q, HAND_LINKS)
    np.testing.assert_array_equal(np.asarray(occ.capsules.start), np.asarray(ref_occ.capsules.start))


# --- bad input ------------------------------------------------------------------------------------------------
def _variant(tmp_path, name, edit):
    path = tmp_path / f"{name}.urdf"
    path.write_text(edit(panda_urdf_text()))
    return Robot.from_urdf(path), path


def test_bad_hands_raise_naming_the_key(panda, tmp_path):
    with pytest.raises(ValueError, match="spec_or_name"):
        hands.hand_for("robotiq", panda)
    with pytest.raises(ValueError, match="BarrettHand"):
        hands.hand_for("barrett", panda)
    with pytest.raises(hands.HandError, match="grasp_link") as e:
        hands.ParallelHand.from_robot(panda, "tcp", ("panda_finger_joint1", "panda_finger_joint2"))
    assert e.value.key == "grasp_link"
    with pytest.raises(hands.HandError, match="two jaws"):
        hands.ParallelHand.from_robot(panda, "panda_grasp", ("panda_finger_joint1",))
    with pytest.raises(hands.HandError, match="'panda_joint7' is revolute"):
        hands.ParallelHand.from_robot(panda, "panda_grasp", ("panda_joint7", "panda_finger_joint1"))
    with pytest.raises(hands.HandError, match="not in the URDF"):
        hands.ParallelHand.from_robot(panda, "panda_grasp", ("panda_finger_joint1", "gripper_joint"))
    stuck, _ = _variant(tmp_path, "stuck", lambda s: s.replace('lower="0.0" upper="0.04"', 'lower="0.0" upper="0.0"'))
    with pytest.raises(hands.HandError, match="'panda_finger_joint1'.*zero stroke") as e:
        hands.ParallelHand.from_robot(stuck, "panda_grasp", ("panda_finger_joint1", "panda_finger_joint2"))
    assert e.value.key == "finger_joints"
    bare_text = lambda s: re.sub(
        r'(<link name="panda_leftfinger">)(.*?)(</link>)', r"\1\3", s, count=1, flags=re.DOTALL
    )  # fmt: skip
    _, bare_path = _variant(tmp_path, "bare", bare_text)
    spec = RobotSpec.from_dict(
        {
            "urdf": str(bare_path),
            "hand": "parallel",
            "grasp_link": "panda_grasp",
            "finger_joints": ["panda_finger_joint1", "panda_finger_joint2"],
            "camera_pose": np.eye(4).tolist(),
        }
    )
    with pytest.raises(RobotSpecError, match="'panda_leftfinger'.*no collision geometry") as e:
        hands.hand_for(spec)
    assert e.value.key == "finger_joints"
    with pytest.raises(ValueError, match="mu"):
        hands.friction_cone_cos(-0.1)
    gripper = hands.hand_for("parallel", panda)
    with pytest.raises(ValueError, match="n_steps"):
        gripper.close(sphere_field([0, 0, 0], 0.01), I3, O3, n_steps=0)
    with pytest.raises(ValueError, match="field_fn"):
        gripper.close(None, I3, O3)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="opening0"):
        gripper.close(sphere_field([0, 0, 0], 0.01), I3, O3, opening0=jnp.zeros(3))
    with pytest.raises(ValueError, match="box_spacing"):
        hands.ParallelHand.from_robot(
            panda, "panda_grasp", ("panda_finger_joint1", "panda_finger_joint2"), box_spacing=0
        )
    with pytest.raises(hands.HandError, match="two finger joints"):
        hands.ParallelHand.from_robot(panda, "panda_grasp", "panda_finger_joint1")
