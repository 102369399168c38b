"""Grasps for the BarrettHand: the initial grasp (paper Sec. V) and candidate regrasps (Sec. IV).

The paper grasps first with a heuristic planner (remove the table plane from the depth data, principal
components of the object's points, approach perpendicular to the principal axis) and regrasps with
OpenRAVE candidates on the partial mesh. Both are written here:

* :func:`initial_grasp`: back-project one depth image, fit and remove the table plane, keep the largest
  cluster above it, PCA; approach from above when the principal axis is near-horizontal, else
  horizontally from the robot's side (the robot base is the world origin), the fingers closing across
  the principal axis; the hand slides in until it touches the object (or the table), the fingers close
  until contact, and IK finds the arm configuration from ``q_rest``.
* :func:`candidate_grasps`: on a :class:`~nbvjax.volume.Volume` (object frame), approach directions on a
  Fibonacci sphere through the centre of the occupied region, rolls about the approach axis and hand
  spreads; the open hand slides in until first contact and backs off by a few standoff distances, the
  fingers close against the volume's distance field, then a grasp is rejected if the hand penetrates
  the object or the table, fewer than two fingers touch, it has no force closure, or the arm cannot
  reach it; the rest are ranked by the Ferrari-Canny epsilon quality (:mod:`nbvjax._grasp_quality`)
  and the best ``top_k`` returned.
* :func:`close_fingers`: the finger closure alone, against any signed-distance callable.

Hand model: the URDF collision primitives of ``HAND_LINKS`` (palm box, finger capsules), each capsule
sampled at points along its axis (with its radius), the palm box sampled on its surface. A finger (its
proximal and distal links; the distal follows by the URDF mimic, no breakaway) touches when the smallest
``sdf(point) - radius`` over its points is <= 0. Closure: a scan of the proximal angle from 0 (open) to
the joint limit, then bisection between the last free and the first touching angle, for all fingers
(and all candidates) at once. Frames: ``bhand_grasp`` is the palm surface centre, z = approach (out of
the palm), fingers F1/F2 on its -y side, F3 on +y (nbvjax.robots). Metres, radians; signed distances
positive outside the object.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from nbvjax._checks import as_float_array, check_rigid, require
from nbvjax._grasp_quality import epsilon_quality
from nbvjax.camera import pixel_rays
from nbvjax.geometry.manipulator import manipulator_occluder
from nbvjax.kinematics import Robot, link_poses, set_joints, solve_ik
from nbvjax.kinematics.fk import check_q
from nbvjax.raycast import sample_field, surface_field
from nbvjax.robots import BH_PROXIMAL_MAX, BH_SPREAD_MAX, HAND_FINGER_JOINTS, WRIST_LINKS
from nbvjax.sensor import DepthSensor
from nbvjax.volume import Volume

HAND_FRAME = "bhand_grasp"
TABLE_Z = 0.0  # default table-top height (m, world z): the simulator's Table().top_z
IK_BATCH = 32  # arm IK targets per solver call (padded: one compilation for every grasp-planning call)
IK_SEEDS = 8  # seeds per target: the rest pose first, then random in-limit configurations
_MOVING_LINKS = (
    "bhand_f1_link2",
    "bhand_f1_link3",
    "bhand_f2_link2",
    "bhand_f2_link3",
    "bhand_f3_link2",
    "bhand_f3_link3",
)
_STATIC_LINKS = ("bhand_palm", "bhand_f1_link1", "bhand_f2_link1")
_CHECK_LINKS = ("wam_link3", "wam_link4") + WRIST_LINKS  # arm links that must stay above the table


@dataclass(frozen=True)
class Grasp:
    """A BarrettHand grasp of an object (NumPy, float64).

    Attributes:
        T_obj_hand: (4, 4) pose of the ``bhand_grasp`` frame in the object frame.
        hand_q: (4,) values of ``HAND_FINGER_JOINTS`` (spread, F1, F2, F3 proximal), rad, at contact.
        score: Ferrari-Canny epsilon quality (higher is better; > 0 means force closure).
        contacts: (k, 3) finger contact points in the object frame (k = fingers in contact).
        q_arm: full configuration (``robot.joint_names`` order) reaching the grasp from the table pose,
            with the hand joints set to ``hand_q``; None when not (yet) solved.
    """

    T_obj_hand: np.ndarray
    hand_q: np.ndarray
    score: float
    contacts: np.ndarray
    q_arm: np.ndarray | None = None


@dataclass(frozen=True)
class InitialGrasp:
    """The initial grasp of :func:`initial_grasp`, in the WORLD frame (robot base, metres, float64).

    Attributes:
        T_world_hand: (4, 4) ``bhand_grasp`` pose in the world.
        hand_q: (4,) spread and proximal angles at contact (rad), ``HAND_FINGER_JOINTS`` order.
        points: (n, 3) the object's points (world) the grasp was planned on.
        centroid: (3,) centre of the points' principal-axes bounding box (world), the grasp target.
        principal_axis: (3,) unit principal axis of the points (world).
        approach: (3,) unit approach direction (world; the hand's z axis).
        mode: ``"top"`` (principal axis near-horizontal, approach from above) or ``"side"``.
        table_z: height (m) of the table plane at the centroid (fitted or given).
        contacts: (k, 3) finger contact points (world), k = fingers in contact.
        q_arm: full configuration from IK with the hand joints at ``hand_q``, or None when IK failed.
        valid: IK succeeded, at least two fingers touch and no hand primitive is below the table.
    """

    T_world_hand: np.ndarray
    hand_q: np.ndarray
    points: np.ndarray
    centroid: np.ndarray
    principal_axis: np.ndarray
    approach: np.ndarray
    mode: str
    table_z: float
    contacts: np.ndarray
    q_arm: np.ndarray | None
    valid: bool

    def as_grasp(self, T_world_obj, score: float = 0.0) -> Grasp:
        """This grasp as a :class:`Grasp` relative to an object at ``T_world_obj`` (4, 4)."""
        T = _rigid64(T_world_obj, "T_world_obj")
        T_obj_world = np.linalg.inv(T)
        c = self.contacts @ T_obj_world[:3, :3].T + T_obj_world[:3, 3] if len(self.contacts) else np.zeros((0, 3))
        return Grasp(T_obj_world @ self.T_world_hand, self.hand_q.copy(), float(score), c, self.q_arm)


# --- hand model ----------------------------------------------------------------------------------------
class _HandModel(eqx.Module):
    """Sample points of the hand's collision primitives in their link frames (all pytree leaves)."""

    robot: Robot
    q0: jax.Array  # (dof,) base configuration (arm joints irrelevant: poses are relative to bhand_grasp)
    static_link: jax.Array  # (Ps,) int, index into _STATIC_LINKS
    static_local: jax.Array  # (Ps, 3)
    static_radius: jax.Array  # (Ps,)
    static_palm: jax.Array  # (Ps,) bool, True for palm-box points
    moving_link: jax.Array  # (3 * Pm,) int, index into _MOVING_LINKS, finger-major
    moving_local: jax.Array  # (3 * Pm, 3)
    moving_radius: jax.Array  # (3 * Pm,)

    @property
    def per_finger(self) -> int:
        return self.moving_link.shape[0] // 3


def _capsule_samples(robot: Robot, link: str, n: int):
    li = robot.link_index(link)
    ks = [k for k, l in enumerate(robot.capsule_link) if l == li]
    require(ks, f"robot link {link!r} has no collision capsule; grasps need the BarrettHand model")
    pts, rad = [], []
    for k in ks:
        s, e = np.asarray(robot.capsule_start[k], np.float64), np.asarray(robot.capsule_end[k], np.float64)
        t = np.linspace(0.0, 1.0, n)[:, None]
        pts.append(s + t * (e - s))
        rad.append(np.full(n, float(robot.capsule_radius[k])))
    return np.concatenate(pts), np.concatenate(rad)


def _box_surface_samples(T_link_box: np.ndarray, half: np.ndarray, spacing: float) -> np.ndarray:
    n = [max(2, int(math.ceil(2 * h / spacing)) + 1) for h in half]
    axes = [np.linspace(-h, h, k) for h, k in zip(half, n)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    on_face = np.any(np.isclose(np.abs(g), half, atol=1e-9), axis=1)
    g = g[on_face]
    return g @ T_link_box[:3, :3].T + T_link_box[:3, 3]


def _hand_model(robot: Robot, samples_per_link: int = 8, palm_spacing: float = 0.015) -> _HandModel:
    require(isinstance(robot, Robot), f"robot must be an nbvjax.Robot, got {type(robot).__name__}")
    for j in HAND_FINGER_JOINTS:
        require(
            j in robot.joint_names, f"robot lacks the BarrettHand joint {j!r}; grasps need the bundled WAM + BH8 robot"
        )
    require(HAND_FRAME in robot.link_names, f"robot has no link {HAND_FRAME!r}")
    s_link, s_pts, s_rad, s_palm = [], [], [], []
    palm = robot.link_index("bhand_palm")
    boxes = [k for k, l in enumerate(robot.box_link) if l == palm]
    require(boxes, "robot link 'bhand_palm' has no collision box")
    for k in boxes:
        p = _box_surface_samples(
            np.asarray(robot.box_pose[k], np.float64), np.asarray(robot.box_half_extents[k], np.float64), palm_spacing
        )
        (
            s_link.append(np.zeros(len(p), np.int32)),
            s_pts.append(p),
            s_rad.append(np.zeros(len(p))),
            s_palm.append(np.ones(len(p), bool)),
        )
    for i, link in enumerate(_STATIC_LINKS[1:], start=1):
        p, r = _capsule_samples(robot, link, samples_per_link)
        (
            s_link.append(np.full(len(p), i, np.int32)),
            s_pts.append(p),
            s_rad.append(r),
            s_palm.append(np.zeros(len(p), bool)),
        )
    m_link, m_pts, m_rad = [], [], []
    for i, link in enumerate(_MOVING_LINKS):
        p, r = _capsule_samples(robot, link, samples_per_link)
        m_link.append(np.full(len(p), i, np.int32)), m_pts.append(p), m_rad.append(r)
    counts = [len(p) for p in m_pts]
    require(
        counts[0] + counts[1] == counts[2] + counts[3] == counts[4] + counts[5],
        "the three fingers must have equal primitive counts",
    )
    f32 = lambda parts: jnp.asarray(np.concatenate(parts), jnp.float32)
    i32 = lambda parts: jnp.asarray(np.concatenate(parts), jnp.int32)
    return _HandModel(
        robot,
        jnp.zeros(robot.num_joints, jnp.float32),
        i32(s_link),
        f32(s_pts),
        f32(s_rad),
        jnp.asarray(np.concatenate(s_palm)),
        i32(m_link),
        f32(m_pts),
        f32(m_rad),
    )


def _posed(T, link_idx, local):
    """Points ``local`` (P, 3) of links ``link_idx`` (P,) with link poses T (..., L, 4, 4) -> (..., P, 3)."""
    Tp = T[..., link_idx, :, :]
    return jnp.einsum("...pij,pj->...pi", Tp[..., :3, :3], jnp.asarray(local)) + Tp[..., :3, 3]


def _hand_q_vector(model: _HandModel, spread, angles):
    angles = jnp.asarray(angles, jnp.float32)
    spread = jnp.broadcast_to(jnp.asarray(spread, jnp.float32), angles.shape[:-1])
    vals = jnp.concatenate([spread[..., None], angles], axis=-1)
    return set_joints(model.robot, model.q0, HAND_FINGER_JOINTS, vals)


def _moving_points(model: _HandModel, spread, angles):
    """Finger (proximal + distal) sample points in the grasp frame, (..., 3, Pm, 3) for angles (..., 3)."""
    T = link_poses(model.robot, _hand_q_vector(model, spread, angles), _MOVING_LINKS, relative_to=HAND_FRAME)
    p = _posed(T, model.moving_link, model.moving_local)
    return p.reshape(p.shape[:-2] + (3, model.per_finger, 3))


def _static_points(model: _HandModel, spread):
    """Palm and knuckle sample points in the grasp frame, (..., Ps, 3) (they depend on the spread only)."""
    spread = jnp.asarray(spread, jnp.float32)
    T = link_poses(
        model.robot,
        _hand_q_vector(model, spread, jnp.zeros(spread.shape + (3,), jnp.float32)),
        _STATIC_LINKS,
        relative_to=HAND_FRAME,
    )
    return _posed(T, model.static_link, model.static_local)


N_TABLE = 281  # proximal angles tabulated from 0 to BH_PROXIMAL_MAX (0.5 deg apart)


@eqx.filter_jit
def _hand_tables(model: _HandModel, spread):
    """Hand points in the grasp frame for one spread (rad): fingers at the N_TABLE tabulated proximal
    angles (N_TABLE, 3, Pm, 3) (the three fingers at the same angle per row) and the static points (Ps, 3).
    Forward kinematics runs once here; closing then interpolates (exact at the table angles, and the
    chord error between them is below 1e-5 m)."""
    grid = jnp.linspace(0.0, BH_PROXIMAL_MAX, N_TABLE, dtype=jnp.float32)
    return _moving_points(model, spread, jnp.broadcast_to(grid[:, None], (N_TABLE, 3))), _static_points(model, spread)


def _interp_fingers(table, angles):
    """Finger points (..., 3, Pm, 3) at proximal ``angles`` (..., 3) (rad, clipped to the joint range),
    interpolated linearly between the tabulated angles of ``table`` (N_TABLE, 3, Pm, 3)."""
    f = jnp.clip(jnp.asarray(angles, jnp.float32) * ((N_TABLE - 1) / BH_PROXIMAL_MAX), 0.0, N_TABLE - 1.0)
    i = jnp.clip(jnp.floor(f).astype(jnp.int32), 0, N_TABLE - 2)
    w = (f - i)[..., None, None]
    k = jnp.arange(3)
    return (1.0 - w) * table[i, k] + w * table[i + 1, k]


def _transform(R, t, p):
    return jnp.einsum("ij,...j->...i", R, p) + t


# --- the two search cores (pure jnp, static loop counts: usable eagerly with any callable, or under jit) -----
def _python_loop(n, body, init):
    for i in range(n):
        init = body(i, init)
    return init


def _jax_loop(n, body, init):
    return jax.lax.fori_loop(0, n, body, init)


def _approach(field_fn, pts_hand, radius, R, c, a, s_max, n_steps: int, n_bisect: int, loop=_python_loop):
    """Slide the hand (points ``pts_hand`` (P, 3) in the grasp frame, rotation R, grasp z = a) along the
    line ``c - s a`` from s = s_max towards s = 0 until it first touches (field - radius <= 0).

    Returns (s, ok): the largest-s free position just before contact (within s_max / n_steps / 2**n_bisect)
    and whether a contact was found after a free start.
    """
    pts = _transform(R, c, pts_hand)  # grasp frame at s = 0
    s_grid = s_max * (1.0 - jnp.arange(n_steps + 1, dtype=jnp.float32) / n_steps)
    d = jnp.min(field_fn(pts[None] - s_grid[:, None, None] * a) - radius, axis=-1)  # (n+1,)
    hit = d <= 0
    first = jnp.argmax(hit)
    ok = jnp.any(hit) & (first > 0)
    lo = s_grid[jnp.maximum(first - 1, 0)]  # free
    hi = s_grid[first]  # touching

    def bisect(_, lh):
        lo, hi = lh
        mid = 0.5 * (lo + hi)
        touch = jnp.min(field_fn(pts - mid * a) - radius) <= 0
        return jnp.where(touch, lo, mid), jnp.where(touch, mid, hi)

    lo, _ = loop(n_bisect, bisect, (lo, hi))
    return lo, ok


def _close(field_fn, finger_pts_fn, radius, max_angle: float, n_steps: int, n_bisect: int, loop=_python_loop):
    """Close the three fingers from 0 until each first touches; ``finger_pts_fn(angles (..., 3))`` gives
    their points (..., 3, Pm, 3) in the field's frame, ``radius`` (3, Pm). Returns (angles (3,), touched (3,)):
    the first touching angle found by scan + bisection, or ``max_angle`` for a finger that touches nothing."""
    grid = jnp.linspace(0.0, max_angle, n_steps + 1, dtype=jnp.float32)
    d = jnp.min(
        field_fn(finger_pts_fn(jnp.broadcast_to(grid[:, None], (n_steps + 1, 3)))) - radius, axis=-1
    )  # (n+1, 3)
    hit = d <= 0
    first = jnp.argmax(hit, axis=0)
    touched = jnp.any(hit, axis=0)
    lo, hi = grid[jnp.maximum(first - 1, 0)], grid[first]

    def bisect(_, lh):
        lo, hi = lh
        mid = 0.5 * (lo + hi)
        touch = jnp.min(field_fn(finger_pts_fn(mid)) - radius, axis=-1) <= 0
        return jnp.where(touch, lo, mid), jnp.where(touch, mid, hi)

    _, hi = loop(n_bisect, bisect, (lo, hi))
    angles = jnp.where(touched, jnp.where(first == 0, 0.0, hi), max_angle)
    return angles, touched


def _host_field(sdf):
    """Wrap a NumPy/JAX callable ``sdf((N, 3)) -> (N,)`` to map (..., 3) jnp arrays (eager use only)."""

    def f(p):
        p = np.asarray(p, np.float64)
        out = np.asarray(sdf(p.reshape(-1, 3)), np.float64).reshape(p.shape[:-1])
        return jnp.asarray(out, jnp.float32)

    return f


def _check_sdf(sdf, name: str = "sdf"):
    require(
        callable(sdf),
        f"{name} must be a callable mapping points (N, 3) to signed distances (N,), got {type(sdf).__name__}",
    )
    probe = np.zeros((2, 3))
    out = np.asarray(sdf(probe))
    require(
        out.shape == (2,) and np.issubdtype(out.dtype, np.floating),
        f"{name} must map points (N, 3) to a float array (N,), got shape {out.shape} dtype {out.dtype}",
    )


def _rigid64(T, name: str) -> np.ndarray:
    check_rigid(T, name, batch_ndim=0)
    return np.asarray(T, np.float64).copy()


def close_fingers(
    robot: Robot,
    q,
    T_frame_hand,
    sdf,
    *,
    spread: float | None = None,
    steps: int = 48,
    bisections: int = 12,
    max_angle: float = BH_PROXIMAL_MAX,
    samples_per_link: int = 8,
) -> np.ndarray:
    """Close the BarrettHand's fingers until they touch the surface ``sdf`` (zero level set).

    Args:
        robot: the WAM + BarrettHand robot (``nbvjax.robots``).
        q: (dof,) configuration; only its hand spread is used (when ``spread`` is None): finger poses are
            taken relative to ``bhand_grasp``.
        T_frame_hand: (4, 4) pose of ``bhand_grasp`` in the frame of ``sdf``.
        sdf: callable, points (N, 3) in that frame (m, float64 NumPy) -> signed distance (N,), positive
            outside. NumPy or JAX functions both work (it is called eagerly).
        spread: hand spread (rad, 0..pi); default the value in ``q``.
        steps, bisections: the proximal angle is scanned at ``steps + 1`` angles from 0 to ``max_angle``,
            then bisected ``bisections`` times between the last free and the first touching angle.

    Returns (4,) float64 ``HAND_FINGER_JOINTS`` values: spread and each finger's proximal angle at first
    contact (its links at ``sdf - radius <= 0`` within the bisection resolution); 0 for a finger already
    touching when open, ``max_angle`` for one that touches nothing. All fingers are searched at once.
    """
    q = np.asarray(check_q(robot, q), np.float64)
    require(q.ndim == 1, f"q must have shape ({robot.num_joints},), got {q.shape}")
    T = _rigid64(T_frame_hand, "T_frame_hand")
    _check_sdf(sdf)
    if spread is None:
        spread = float(q[robot.joint_index(HAND_FINGER_JOINTS[0])])
    require(
        np.isfinite(spread) and 0.0 <= spread <= BH_SPREAD_MAX + 1e-6, f"spread must be in [0, pi] rad, got {spread}"
    )
    require(
        isinstance(steps, int) and steps >= 1 and isinstance(bisections, int) and bisections >= 0,
        f"steps must be a positive int and bisections a non-negative int, got {steps!r}, {bisections!r}",
    )
    require(
        0 < max_angle <= BH_PROXIMAL_MAX + 1e-6, f"max_angle must be in (0, {BH_PROXIMAL_MAX:.4f}] rad, got {max_angle}"
    )
    model = _hand_model(robot, samples_per_link)
    R, t = jnp.asarray(T[:3, :3], jnp.float32), jnp.asarray(T[:3, 3], jnp.float32)
    radius = model.moving_radius.reshape(3, -1)
    table, _ = _hand_tables(model, jnp.float32(spread))
    pts_fn = lambda ang: _transform(R, t, _interp_fingers(table, ang))
    angles, _ = _close(_host_field(sdf), pts_fn, radius, float(max_angle), steps, bisections)
    return np.concatenate([[spread], np.asarray(angles, np.float64)])


# --- grasp evaluation under jit (volume field) -------------------------------------------------------------
def _finite_normal(field_fn, p, h):
    e = jnp.eye(3, dtype=jnp.float32) * h
    g = (field_fn(p[..., None, :] + e) - field_fn(p[..., None, :] - e)) / (2 * h)
    return g / jnp.maximum(jnp.linalg.norm(g, axis=-1, keepdims=True), 1e-9)


def _evaluate(
    model: _HandModel,
    field_fn,
    R,
    c,
    table,
    static,
    T_world_obj,
    table_z,
    s_max,
    h_normal,
    contact_tol,
    standoffs,
    n_approach: int,
    n_close: int,
    n_bisect: int,
):
    """One approach direction: approach, then for each of ``standoffs`` (K,) back off, close, contacts and
    checks (object frame; see candidate_grasps). ``table``/``static``: the candidate's spread's tabulated
    finger points and static points (grasp frame). Every output has a leading axis K."""
    a = R[:, 2]
    s_rad = model.static_radius
    m_rad = model.moving_radius.reshape(3, -1)
    open_moving = table[0].reshape(-1, 3)
    all_open = jnp.concatenate([static, open_moving])
    all_rad = jnp.concatenate([s_rad, m_rad.reshape(-1)])
    s, ok = _approach(field_fn, all_open, all_rad, R, c, a, s_max, n_approach, n_bisect, _jax_loop)
    Rw, tw = T_world_obj[:3, :3], T_world_obj[:3, 3]

    def at_standoff(standoff):
        t = c - (s + standoff) * a
        pts_fn = lambda ang: _transform(R, t, _interp_fingers(table, ang))
        angles, _ = _close(field_fn, pts_fn, m_rad, BH_PROXIMAL_MAX, n_close, n_bisect, _jax_loop)
        fingers = pts_fn(angles)  # (3, Pm, 3)
        d_f = field_fn(fingers) - m_rad  # (3, Pm)
        static_obj = _transform(R, t, static)
        d_s = field_fn(static_obj) - s_rad
        touch = jnp.min(d_f, axis=-1) <= contact_tol
        # Contact points: the closest sample of each finger (and of the palm box) moved onto the surface.
        k = jnp.argmin(d_f, axis=-1)
        pf = jnp.take_along_axis(fingers, k[:, None, None], axis=1)[:, 0]  # (3, 3)
        palm_d = jnp.where(model.static_palm, d_s, jnp.inf)
        kp = jnp.argmin(palm_d)
        pp = static_obj[kp]
        pc = jnp.concatenate([pf, pp[None]])  # (4, 3)
        n = _finite_normal(field_fn, pc, h_normal)
        surf = pc - n * field_fn(pc)[:, None]
        palm_touch = palm_d[kp] <= contact_tol
        penetration = -jnp.minimum(jnp.min(d_f), jnp.min(d_s))
        # Table: every hand primitive above the table top (world z).
        zf = (_transform(Rw, tw, fingers)[..., 2] - m_rad).min()
        zs = (_transform(Rw, tw, static_obj)[..., 2] - s_rad).min()
        z_low = jnp.minimum(zf, zs) - table_z
        T = jnp.eye(4, dtype=jnp.float32).at[:3, :3].set(R).at[:3, 3].set(t)
        return dict(
            T=T,
            angles=angles,
            ok=ok,
            touch=touch,
            palm_touch=palm_touch,
            contacts=surf,
            normals=n,
            penetration=penetration,
            z_low=z_low,
        )

    return jax.vmap(at_standoff)(standoffs)


def metric_distance(volume: Volume) -> np.ndarray:
    """Signed distance (m, positive outside, float32) to the partial model's surface at every voxel centre.

    The model is what the confidence mesh encloses: voxels whose combined field is <= 0 (observed inside
    or unknown). Observed voxels near the surface keep their fused distance D (sub-voxel accurate);
    elsewhere the Euclidean distance transform of that occupancy gives the distance, so hole-filled
    surfaces (a jump from +1 to -1 in the combined field) get metric distances too rather than a
    field whose slope is mu per voxel."""
    from scipy.ndimage import distance_transform_edt

    occ = np.asarray(volume.combined_field()) <= 0
    vox = float(volume.voxel_size)
    if occ.all() or not occ.any():
        return np.where(occ, -vox, vox).astype(np.float32)
    outside = distance_transform_edt(~occ) * vox  # free voxels: distance to the nearest occupied centre
    inside = distance_transform_edt(occ) * vox
    edt = np.where(occ, 0.5 * vox - inside, outside - 0.5 * vox)
    D = np.asarray(volume.sdf)
    fused = np.asarray(volume.observed) & (np.abs(D) < volume.truncation)
    return np.where(fused, D, edt).astype(np.float32)


def metric_field(volume: Volume):
    """``surface_field(volume)`` whose sampled field times the truncation is :func:`metric_distance` (m;
    1 m outside the grid)."""
    import equinox as eqx

    sf = surface_field(volume)
    # Outside the grid is free space: a far distance (sampling clamps to the padded layer).
    scaled = jnp.pad(
        jnp.asarray(metric_distance(volume) / volume.truncation), 1, constant_values=1.0 / volume.truncation
    )
    return eqx.tree_at(lambda s: s.field, sf, scaled)


@eqx.filter_jit
def _evaluate_batch(
    model,
    n_approach,
    n_close,
    n_bisect,
    chunk,
    truncation,
    sf,
    R,
    c,
    spread_index,
    tables,
    statics,
    T_world_obj,
    table_z,
    s_max,
    h_normal,
    contact_tol,
    standoffs,
):
    """All candidates (R (N, 3, 3), spread_index (N,)) at every standoff: outputs (N * K, ...), the
    standoffs of one direction consecutive."""
    field_fn = lambda p: truncation * sample_field(sf, p)

    def one(args):
        Ri, si = args
        return _evaluate(
            model,
            field_fn,
            Ri,
            c,
            tables[si],
            statics[si],
            T_world_obj,
            table_z,
            s_max,
            h_normal,
            contact_tol,
            standoffs,
            n_approach,
            n_close,
            n_bisect,
        )

    out = jax.lax.map(one, (R, spread_index), batch_size=chunk)
    return jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), out)


def fibonacci_directions(n: int, z_max: float = 1.0) -> np.ndarray:
    """``n`` unit vectors on a Fibonacci lattice over the part of the sphere with z <= ``z_max`` (float64)."""
    require(isinstance(n, (int, np.integer)) and n >= 1, f"n must be a positive int, got {n!r}")
    require(-1.0 < z_max <= 1.0, f"z_max must be in (-1, 1], got {z_max}")
    i = np.arange(n) + 0.5
    z = -1.0 + (z_max + 1.0) * i / n
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    r = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def _frames(approach: np.ndarray, rolls: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Rotations (n, r, 3, 3) with z = approach (n, 3) and x turned by ``rolls`` from the axis nearest ``up``."""
    z = approach / np.linalg.norm(approach, axis=-1, keepdims=True)
    ref = np.where(
        np.abs(z @ up)[:, None] > 0.95,
        np.array([[1.0, 0.0, 0.0]]) if abs(up[0]) < 0.9 else np.array([[0.0, 1.0, 0.0]]),
        up[None],
    )
    x0 = ref - np.sum(ref * z, axis=-1, keepdims=True) * z
    x0 /= np.linalg.norm(x0, axis=-1, keepdims=True)
    y0 = np.cross(z, x0)
    c, s = np.cos(rolls)[None, :, None], np.sin(rolls)[None, :, None]
    x = c * x0[:, None] + s * y0[:, None]
    y = np.cross(np.broadcast_to(z[:, None], x.shape), x)
    return np.stack([x, y, np.broadcast_to(z[:, None], x.shape)], axis=-1)


def _ik_seeds(robot: Robot, q_rest: np.ndarray, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(robot.lower, np.float64), np.asarray(robot.upper, np.float64)
    lo, hi = np.where(np.isfinite(lo), lo, -np.pi), np.where(np.isfinite(hi), hi, np.pi)
    s = np.broadcast_to(q_rest, (n, len(q_rest))).copy()
    s[1:] = lo + (hi - lo) * rng.uniform(size=(n - 1, len(q_rest)))
    return s.astype(np.float32)


def solve_arm(
    robot: Robot,
    q_rest: np.ndarray,
    T_world_hand: np.ndarray,
    hand_q: np.ndarray,
    table_z: float,
    batch: int,
    n_seeds: int,
    seed: int,
):
    """Arm configurations placing the ``bhand_grasp`` frame at given world poses, above the table.

    Args:
        robot: the WAM + BarrettHand robot.
        q_rest: (dof,) configuration (rad; ``robot.joint_names`` order) the solver starts from and stays
            nearest to; joints outside the chain to ``bhand_grasp`` keep their values from it.
        T_world_hand: (m, 4, 4) target poses of ``bhand_grasp`` in the WORLD frame (robot base; metres).
        hand_q: (m, 4) ``HAND_FINGER_JOINTS`` values (rad) written into each solution.
        table_z: the table top's height (m, world z); the arm links ``wam_link3``..wrist must stay above it.
        batch: targets per solver call (padded to this size: one compilation, e.g. ``IK_BATCH``).
        n_seeds: seeds per target (``q_rest`` first, then random in-limit ones drawn with ``seed``).

    Returns (q (m, dof) float64 rad, ok (m,) bool): IK success and every checked arm link above the table.
    """
    m = len(T_world_hand)
    free = robot.chain_joints(HAND_FRAME)
    seeds = _ik_seeds(robot, q_rest, n_seeds, seed)
    hand_idx = np.array([robot.joint_index(j) for j in HAND_FINGER_JOINTS])
    qs, oks = [], []
    for start in range(0, m, batch):
        T = T_world_hand[start : start + batch]
        pad = batch - len(T)
        Tp = np.concatenate([T, np.broadcast_to(T[:1], (pad, 4, 4))]) if pad else T
        res = solve_ik(
            robot,
            HAND_FRAME,
            jnp.asarray(Tp, jnp.float32),
            jnp.asarray(seeds),
            q_fixed=jnp.asarray(q_rest, jnp.float32),
            free_joints=free,
            q_reference=jnp.asarray(q_rest, jnp.float32),
        )
        q = np.asarray(res.q, np.float64)[: len(T)]
        q[:, hand_idx] = hand_q[start : start + batch]
        qs.append(q), oks.append(np.asarray(res.success)[: len(T)])
    q, ok = np.concatenate(qs), np.concatenate(oks)
    if m:
        ok &= _arm_above(robot, q, table_z)
    return q, ok


@eqx.filter_jit
def _arm_lowest(robot: Robot, q):
    """Lowest world z (m) of the arm links _CHECK_LINKS' capsules, per configuration q (m, dof)."""

    def low(qi):
        caps = manipulator_occluder(robot, qi, _CHECK_LINKS).capsules
        return jnp.min(jnp.minimum(caps.start[:, 2], caps.end[:, 2]) - caps.radius)

    return jax.vmap(low)(q)


def _arm_above(robot: Robot, q: np.ndarray, table_z: float, tol: float = 1e-3) -> np.ndarray:
    m = len(q)
    padded = np.concatenate([q, np.broadcast_to(q[:1], ((-m) % IK_BATCH,) + q.shape[1:])])  # few distinct shapes
    return np.asarray(_arm_lowest(robot, jnp.asarray(padded, jnp.float32)))[:m] >= table_z - tol


def _values_in(values, name: str, upper: float, what: str) -> tuple[float, ...]:
    """``values`` (a number or a sequence) as a non-empty tuple of floats in [0, upper]; else ValueError
    "``name`` must be ``what``"."""
    out = tuple(float(v) for v in np.atleast_1d(np.asarray(values, np.float64)))
    require(len(out) >= 1 and all(np.isfinite(v) and 0 <= v <= upper for v in out), f"{name} must be {what}, got {out}")
    return out


def candidate_grasps(
    volume: Volume,
    T_world_obj,
    robot: Robot,
    q_rest,
    *,
    table_z: float = TABLE_Z,
    n_approaches: int = 64,
    n_rolls: int = 4,
    spreads: tuple[float, ...] = (0.0, math.pi / 3),
    standoffs: tuple[float, ...] = (0.0, 0.02, 0.04),
    top_k: int = 10,
    seed: int = 0,
    max_upward: float = math.sin(math.radians(20.0)),
    mu: float = 0.5,
    torsion: float = 0.005,
    penetration_tolerance: float | None = None,
    contact_tolerance: float | None = None,
    ik_batch: int = IK_BATCH,
    ik_seeds: int = IK_SEEDS,
    chunk: int = 64,
) -> list[Grasp]:
    """The best ``top_k`` legal BarrettHand grasps on the partial model ``volume``, best first.

    Args:
        volume: the object's volume (object frame). Its combined field times the truncation serves as a
            signed distance (m, clipped at +-mu; unknown space counts as inside, space outside the
            volume as free); its zero level set is the confidence mesh's surface.
        T_world_obj: (4, 4) object pose on the table (world = robot base frame).
        robot: the WAM + BarrettHand robot; q_rest: (dof,) its current configuration (IK starts there);
            None skips the reachability check (``q_arm`` is then None).
        table_z: the table top's height (m, world z): the plane no hand primitive may go below.
        n_approaches: approach directions on a Fibonacci lattice over the sphere in the WORLD frame,
            restricted to directions whose z component is <= ``max_upward`` (a hand cannot come up
            through the table), all aimed through the centre of the volume's occupied region (field <= 0).
        n_rolls: rolls about the approach axis, evenly over 2 pi. spreads: hand spreads tried (rad).
        standoffs: distances (m, >= 0) the hand backs off along the approach line from its first contact
            before the fingers close, each a candidate of its own (as OpenRAVE's grasper does). Backing
            off grasps with the fingertips: on an object lower than the fingers are long, a hand whose
            palm rests on it closes its fingers through the table.
        top_k: at most this many grasps are returned. seed: IK seed configurations.
        mu, torsion: friction coefficient and torsional friction length (m) of the quality measure.
        penetration_tolerance: largest allowed penetration of any hand primitive into the object (m;
            default half a voxel). contact_tolerance: a finger within this of the surface touches (m;
            default half a voxel).
        ik_batch, ik_seeds: targets per IK call (fixed, padded: one compilation) and seeds per target.
        chunk: candidates evaluated per vectorised step (bounds memory).

    Procedure per candidate (all candidates in one jitted, chunked ``lax.map``): the open hand (spread
    set, proximal joints at 0) slides along the approach line until first contact with the field and
    backs off by each standoff; the fingers close until contact; the grasp is rejected if any hand
    primitive penetrates the object by more than the tolerance, any is below the table top, fewer than
    two fingers touch, or its epsilon quality is 0 (no force closure).
    Contacts: fingers in contact plus the palm if it touches (the palm
    contact enters the quality, not ``Grasp.contacts``); normals from the field's central-difference
    gradient; torques about the occupied region's centre scaled by its radius. The survivors, best
    quality first, go through batched IK (arm joints free, from ``q_rest``, nearest solution to it;
    the arm's links 3-7 must stay above the table) until ``top_k`` are legal.

    Returns a list of :class:`Grasp` (``q_arm`` set), sorted by ``score`` descending, at most ``top_k``.
    Raises ValueError for bad inputs (before anything is traced).
    """
    require(isinstance(volume, Volume), f"volume must be a Volume, got {type(volume).__name__}")
    T_wo = _rigid64(T_world_obj, "T_world_obj")
    require(isinstance(robot, Robot), f"robot must be an nbvjax.Robot, got {type(robot).__name__}")
    if q_rest is not None:
        q_rest = np.asarray(check_q(robot, q_rest, "q_rest"), np.float64)
        require(q_rest.ndim == 1, f"q_rest must have shape ({robot.num_joints},), got {q_rest.shape}")
        require(np.all(np.isfinite(q_rest)), "q_rest must be finite")
    require(np.isfinite(table_z), f"table_z must be a finite height (m), got {table_z!r}")
    table_z = float(table_z)
    for name, v in (
        ("n_approaches", n_approaches),
        ("n_rolls", n_rolls),
        ("top_k", top_k),
        ("ik_batch", ik_batch),
        ("ik_seeds", ik_seeds),
        ("chunk", chunk),
    ):
        require(isinstance(v, (int, np.integer)) and v >= 1, f"{name} must be a positive int, got {v!r}")
    spreads = _values_in(spreads, "spreads", BH_SPREAD_MAX, "values in [0, pi] rad")
    require(mu > 0 and torsion >= 0, f"mu must be positive and torsion non-negative, got {mu}, {torsion}")
    standoffs = _values_in(standoffs, "standoffs", 0.2, "distances in [0, 0.2] m")
    vox = float(volume.voxel_size)
    pen_tol = 0.5 * vox if penetration_tolerance is None else float(penetration_tolerance)
    con_tol = 0.5 * vox if contact_tolerance is None else float(contact_tolerance)
    model = _hand_model(robot)

    F = np.asarray(volume.combined_field())
    occ = F <= 0
    require(np.any(occ), "volume has no occupied (observed-inside or unknown) voxel: nothing to grasp")
    all_centers = np.asarray(volume.centers(), np.float64)
    centers = all_centers[occ]
    surface = np.asarray(volume.observed) & (np.abs(np.asarray(volume.sdf)) < volume.truncation)
    c = (
        all_centers[surface].mean(axis=0) if surface.any() else centers.mean(axis=0)
    )  # the seen object, not unknown space
    radius = float(np.max(np.linalg.norm(centers - c, axis=1))) + vox
    s_max = radius + 0.07  # the open hand reaches 5 cm in front of its palm: start clear of the object
    n_approach = int(
        np.clip(32 * math.ceil(s_max / vox / 32), 32, 160)
    )  # ~1 voxel steps, in a few sizes (compilations)

    R_ow = T_wo[:3, :3].T
    dirs = fibonacci_directions(int(n_approaches), max_upward) @ R_ow.T  # approach directions, object frame
    up = R_ow @ np.array([0.0, 0.0, 1.0])
    rolls = 2 * np.pi * np.arange(n_rolls) / n_rolls
    Rs = _frames(dirs, rolls, up).reshape(-1, 3, 3)
    n_base = len(Rs)
    Rs = np.concatenate([Rs] * len(spreads))
    sp_index = np.repeat(np.arange(len(spreads), dtype=np.int32), n_base)
    sp = np.repeat(
        np.asarray(spreads, np.float32)[sp_index], len(standoffs)
    )  # per output: direction-major, standoff-minor
    tabs = [_hand_tables(model, jnp.float32(v)) for v in spreads]
    tables, statics = jnp.stack([t[0] for t in tabs]), jnp.stack([t[1] for t in tabs])
    sf = metric_field(volume)
    out = _evaluate_batch(
        model,
        n_approach,
        48,
        10,
        int(chunk),
        float(volume.truncation),
        sf,
        jnp.asarray(Rs, jnp.float32),
        jnp.asarray(c, jnp.float32),
        jnp.asarray(sp_index),
        tables,
        statics,
        jnp.asarray(T_wo, jnp.float32),
        jnp.float32(table_z),
        jnp.float32(s_max),
        jnp.float32(0.5 * vox),
        jnp.float32(con_tol),
        jnp.asarray(standoffs, jnp.float32),
    )
    out = jax.tree_util.tree_map(np.asarray, out)
    legal = out["ok"] & (out["penetration"] <= pen_tol) & (out["z_low"] >= -1e-3) & (out["touch"].sum(axis=1) >= 2)
    scores = np.zeros(len(sp))
    for i in np.flatnonzero(legal):
        use = np.concatenate([out["touch"][i], [out["palm_touch"][i]]])
        scores[i] = epsilon_quality(out["contacts"][i][use], out["normals"][i][use], c, radius, mu=mu, torsion=torsion)
    order = [i for i in np.argsort(-scores, kind="stable") if legal[i] and scores[i] > 0]
    T_obj_hand = out["T"].astype(np.float64)
    hand_q = np.concatenate([sp[:, None], out["angles"]], axis=1).astype(np.float64)
    result: list[Grasp] = []
    if q_rest is None:  # no reachability check
        for i in order[:top_k]:
            result.append(
                Grasp(
                    T_obj_hand[i],
                    hand_q[i],
                    float(scores[i]),
                    out["contacts"][i][:3][out["touch"][i]].astype(np.float64),
                    None,
                )
            )
        return result
    for start in range(0, len(order), ik_batch):
        idx = np.asarray(order[start : start + ik_batch])
        q, ok = solve_arm(
            robot, q_rest, T_wo @ T_obj_hand[idx], hand_q[idx], table_z, int(ik_batch), int(ik_seeds), seed
        )
        for j, i in enumerate(idx):
            if ok[j]:
                touch = out["touch"][i]
                result.append(
                    Grasp(
                        T_obj_hand[i],
                        hand_q[i],
                        float(scores[i]),
                        out["contacts"][i][:3][touch].astype(np.float64),
                        q[j],
                    )
                )
                if len(result) == top_k:
                    return result
    return result


# --- initial grasp -----------------------------------------------------------------------------------------
def _backproject(depth: np.ndarray, T_world_cam: np.ndarray, sensor: DepthSensor) -> np.ndarray:
    rays = np.asarray(pixel_rays(sensor.intrinsics), np.float64)  # (h, w, 3) with z = 1
    valid = np.isfinite(depth) & (depth > 0)
    p = rays[valid] * depth[valid][:, None]
    return p @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]


def _fit_table(points: np.ndarray, cam: np.ndarray, tol: float, iterations: int, rng, max_tilt: float):
    """RANSAC plane among near-horizontal planes; returns (unit normal towards the camera, offset d:
    n . p = d on the plane) refined by least squares on its inliers."""
    sub = points if len(points) <= 20000 else points[rng.choice(len(points), 20000, replace=False)]
    tri = sub[rng.integers(0, len(sub), size=(iterations, 3))]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    good = norm > 1e-9
    n = n[good] / norm[good, None]
    n *= np.sign(n[:, 2:3] + 1e-12)
    flat = n[:, 2] >= math.cos(max_tilt)
    require(np.any(flat), "depth has no near-horizontal plane (the table) to remove")
    n, tri = n[flat], tri[good][flat]
    d = np.sum(n * tri[:, 0], axis=1)
    counts = (np.abs(sub @ n.T - d) < tol).sum(axis=0)
    b = int(np.argmax(counts))
    nb, db = n[b], d[b]
    for _ in range(2):  # least-squares refinement on the full set's inliers
        inl = points[np.abs(points @ nb - db) < tol]
        m = inl.mean(axis=0)
        _, _, vt = np.linalg.svd(inl - m, full_matrices=False)
        nb = vt[2] * np.sign(vt[2, 2] + 1e-12)
        db = float(nb @ m)
    if nb @ cam - db < 0:
        nb, db = -nb, -db
    return nb, db


def _largest_cluster(points: np.ndarray, radius: float) -> np.ndarray:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(points), len(points)))
    _, lab = connected_components(g, directed=False)
    return lab == np.argmax(np.bincount(lab))


def _object_points(
    depth, T_world_cam, sensor, table_z, table_tolerance, max_height, cluster_radius, ransac_iterations, rng
):
    pts = _backproject(depth, T_world_cam, sensor)
    require(len(pts) >= 3, "depth has no valid pixels (all 0 or NaN)")
    if table_z is None:
        n, d = _fit_table(pts, T_world_cam[:3, 3], table_tolerance, ransac_iterations, rng, math.radians(20.0))
    else:
        n, d = np.array([0.0, 0.0, 1.0]), float(table_z)
        require(T_world_cam[2, 3] > d, f"table_z={table_z} m is not below the camera (z = {T_world_cam[2, 3]:.3f} m)")
    h = pts @ n - d
    on_table = np.abs(h) < table_tolerance
    require(np.count_nonzero(on_table) >= 3, "depth shows no table plane: no points within table_tolerance of it")
    # Tabletop region: points above the plane whose in-plane position lies inside the table inliers' box.
    e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    uv = np.stack([pts @ e1, pts @ e2], axis=1)
    lo, hi = uv[on_table].min(axis=0), uv[on_table].max(axis=0)
    keep = (h > table_tolerance) & (h < max_height) & np.all((uv >= lo) & (uv <= hi), axis=1)
    require(np.count_nonzero(keep) >= 10, "depth has no object points above the table (fewer than 10)")
    obj = pts[keep]
    obj = obj[_largest_cluster(obj, cluster_radius)]
    require(len(obj) >= 10, "the largest cluster above the table has fewer than 10 points")
    return obj, n, d


def _proxy_sdf(points: np.ndarray, contact_radius: float):
    from scipy.spatial import cKDTree

    tree = cKDTree(points)
    return lambda p: tree.query(np.asarray(p, np.float64))[0] - contact_radius


def initial_grasp(
    depth,
    T_world_cam,
    sensor: DepthSensor,
    robot: Robot,
    q_rest,
    *,
    table_z: float | None = None,
    sdf=None,
    spread: float = 0.0,
    table_tolerance: float = 0.01,
    max_height: float = 0.5,
    cluster_radius: float = 0.02,
    horizontal_threshold: float = math.radians(45.0),
    ransac_iterations: int = 300,
    proxy_radius: float = 0.004,
    seed: int = 0,
    max_backoff: float = 0.06,
    ik: bool = True,
    ik_seeds: int = IK_SEEDS,
    ik_batch: int = IK_BATCH,
) -> InitialGrasp:
    """The paper's initial grasp (Sec. V) from one depth image of the object standing on the table.

    Args:
        depth: (H, W) z-depth (m) of ``sensor``'s image; 0 or NaN where invalid.
        T_world_cam: (4, 4) camera pose (OpenCV camera frame) in the world (robot base frame, z up).
        sensor: the ``DepthSensor`` (its intrinsics back-project the pixels).
        robot: the WAM + BarrettHand robot; q_rest: (dof,) current configuration (IK starts there).
        table_z: table height (m) if known; else a RANSAC plane fit (near-horizontal planes only, the
            most inliers within ``table_tolerance``, refined by least squares).
        sdf: callable world points (N, 3) -> signed distance (N,) m (positive outside) the hand closes
            against (the simulator passes the true object's); None: the distance to the nearest object
            point minus ``proxy_radius`` (unsigned: the unseen back of the object is not there).
        spread: hand spread (rad); 0 puts F1/F2 side by side opposing F3.
        max_height, cluster_radius: object points lie between ``table_tolerance`` and ``max_height``
            above the plane, inside the table inliers' extent, in the largest cluster (points linked
            within ``cluster_radius``).
        horizontal_threshold: the principal axis counts as near-horizontal when its angle to the table
            plane is below this; the hand then comes from above (approach = down, made perpendicular to
            the axis), else horizontally along the robot-to-object direction (made perpendicular to it).
        max_backoff: after the hand touches, it backs off along the approach in 5 mm steps up to this
            (m) until the closed fingers stay above the table with at least two touching the object.
        ik: solve the arm's IK (``ik_seeds`` seeds, targets padded to ``ik_batch`` so the compiled solver
            is shared with :func:`candidate_grasps`); False skips it (``q_arm`` None, validity ignores IK).

    The hand's closing direction (its y axis) is perpendicular to both the approach and the principal
    axis, so the fingers close across the object. The target is the centre of the points' principal-axes
    bounding box; the open hand slides along the approach line towards it until it touches the object
    (``sdf``) or the table plane, then the fingers close against ``sdf`` (backing off if they would reach
    below the table). Both rolls (0, pi: F3 on either
    side) are tried; the valid one (IK success, >= 2 fingers touching, nothing below the table) nearest
    to ``q_rest`` wins. Returns an :class:`InitialGrasp` (world frame). Raises ValueError naming the
    argument for an empty depth image, no table plane, no points above the table, a non-rigid pose or a
    bad configuration.
    """
    depth = np.asarray(as_float_array(depth, "depth"), np.float64)
    intr = getattr(sensor, "intrinsics", None)
    require(isinstance(sensor, DepthSensor), f"sensor must be a DepthSensor, got {type(sensor).__name__}")
    require(
        depth.shape == (intr.height, intr.width),
        f"depth must have shape ({intr.height}, {intr.width}) for the sensor, got {depth.shape}",
    )
    T_wc = _rigid64(T_world_cam, "T_world_cam")
    q_rest = np.asarray(check_q(robot, q_rest, "q_rest"), np.float64)
    require(q_rest.ndim == 1 and np.all(np.isfinite(q_rest)), f"q_rest must be a finite ({robot.num_joints},) vector")
    require(table_z is None or np.isfinite(table_z), f"table_z must be finite or None, got {table_z}")
    require(0 <= spread <= BH_SPREAD_MAX, f"spread must be in [0, pi] rad, got {spread}")
    if sdf is not None:
        _check_sdf(sdf)
    require(np.any(np.isfinite(depth) & (depth > 0)), "depth has no valid pixels (all 0 or NaN)")
    rng = np.random.default_rng(seed)
    pts, n_tab, d_tab = _object_points(
        depth, T_wc, sensor, table_z, table_tolerance, max_height, cluster_radius, ransac_iterations, rng
    )
    obj_sdf = _proxy_sdf(pts, proxy_radius) if sdf is None else sdf

    m = pts.mean(axis=0)
    _w, V = np.linalg.eigh(np.cov((pts - m).T))
    axis = V[:, 2]
    proj = (pts - m) @ V
    centre = m + V @ (0.5 * (proj.min(axis=0) + proj.max(axis=0)))
    if abs(axis @ n_tab) < math.sin(horizontal_threshold):
        mode, a = "top", -(n_tab - (n_tab @ axis) * axis)
    else:
        # Standing object: a one-sided view tilts the principal axis towards the camera (the near faces
        # dominate the points), so the grasp takes the table normal as the axis it closes around.
        mode, axis = "side", n_tab.copy()
    approaches = [a] if mode == "top" else _side_approaches(pts, centre, axis, n_tab)
    approaches = [v / np.linalg.norm(v) for v in approaches]
    table_at = float((d_tab - n_tab[:2] @ centre[:2]) / n_tab[2])  # plane height below the centre
    table_fn = lambda p: np.asarray(p, np.float64) @ n_tab - d_tab
    env = lambda p: np.minimum(np.asarray(obj_sdf(p), np.float64), table_fn(p))

    model = _hand_model(robot)
    extent = float(np.max(np.linalg.norm(pts - centre, axis=1)))
    s_max = extent + 0.07
    cands = []
    for a, roll_sign in [(a, s) for a in approaches for s in (1.0, -1.0)]:
        y = np.cross(a, axis)
        y /= np.linalg.norm(y)
        yy = roll_sign * y
        R = np.stack([np.cross(yy, a), yy, a], axis=1)
        Rj = jnp.asarray(R, jnp.float32)
        table, static = _hand_tables(model, jnp.float32(spread))
        open_m = table[0].reshape(-1, 3)
        pts_open = jnp.concatenate([static, open_m])
        rad = jnp.concatenate([jnp.asarray(model.static_radius), jnp.asarray(model.moving_radius)])
        s, ok = _approach(
            _host_field(env),
            pts_open,
            rad,
            Rj,
            jnp.asarray(centre, jnp.float32),
            jnp.asarray(a, jnp.float32),
            float(s_max),
            128,
            12,
        )
        # Back the palm off in 5 mm steps (up to max_backoff) until the closed fingers clear the table
        # (a low object would otherwise have the fingertips closing into the table).
        first = None
        for extra in np.arange(0.0, max_backoff + 1e-9, 0.005):
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R, centre - (float(s) + extra) * a
            hq = close_fingers(robot, q_rest, T, obj_sdf, spread=spread)
            _, touch, z_low = _contacts_host(model, T, hq, obj_sdf)
            first = first or (T, hq)
            if touch.sum() >= 2 and z_low >= table_at - 1e-3:
                first = (T, hq)
                break
        cands.append((first[0], first[1], bool(ok), a))
    Ts = np.stack([c[0] for c in cands])
    hqs = np.stack([c[1] for c in cands])
    if ik:
        q, ik_ok = solve_arm(robot, q_rest, Ts, hqs, table_at, int(ik_batch), int(ik_seeds), seed)
    else:
        q, ik_ok = np.broadcast_to(q_rest, (len(cands), len(q_rest))).copy(), np.ones(len(cands), bool)
    infos = []
    for i, (T, hq, ok, _) in enumerate(cands):
        contacts, touch, z_low = _contacts_host(model, T, hq, obj_sdf)
        valid = bool(ok and ik_ok[i] and touch.sum() >= 2 and z_low >= table_at - 1e-3)
        width = float(np.ptp((pts - centre) @ T[:3, 1]))  # the object's extent across the closing fingers
        dist = float(np.max(np.abs(q[i] - q_rest)))
        infos.append((not valid, round(width, 2), dist, i, contacts))
    infos.sort(key=lambda t: t[:3])  # valid first, then the narrowest grip, then the least motion
    invalid, _, _, i, contacts = infos[0]
    T, hq, _, a = cands[i]
    return InitialGrasp(
        T,
        hq,
        pts,
        centre,
        axis * np.sign(axis @ np.array([1.0, 1.0, 1.0]) + 1e-12),
        a,
        mode,
        table_at,
        contacts,
        q[i] if (ik and ik_ok[i]) else None,
        not invalid,
    )


def _side_approaches(pts: np.ndarray, centre: np.ndarray, axis: np.ndarray, n_tab: np.ndarray) -> list[np.ndarray]:
    """Horizontal approach directions for a standing object, perpendicular to the principal axis: from the
    robot (the world origin) towards the object, and along the two principal directions of the points
    in the table plane (so that one candidate closes across the object's narrowest horizontal extent),
    each from the side facing the robot (never from behind the object)."""
    hdir = np.array([centre[0], centre[1], 0.0])
    hdir = hdir / np.linalg.norm(hdir) if np.linalg.norm(hdir) > 1e-6 else np.array([1.0, 0.0, 0.0])
    flat = (pts - centre) - np.outer((pts - centre) @ n_tab, n_tab)
    _, V = np.linalg.eigh(np.cov(flat.T))
    out = []
    for v in (hdir, V[:, 2], V[:, 1]):
        a = v - (v @ axis) * axis
        a = a - (a @ n_tab) * n_tab if abs(axis @ n_tab) > 0.99 else a
        if np.linalg.norm(a) < 1e-6:
            continue
        a = a / np.linalg.norm(a)
        a = a if a @ hdir >= 0 else -a
        if a @ hdir > -0.1 and all(abs(a @ b) < 0.98 for b in out):
            out.append(a)
    return out or [np.cross(axis, np.array([0.0, 0.0, 1.0]))]


def _contacts_host(model: _HandModel, T: np.ndarray, hand_q: np.ndarray, sdf, tol: float = 0.003):
    """Finger contact points (k, 3), which fingers touch (3,), and the hand's lowest point z - r (frame of T)."""
    table, static = _hand_tables(model, jnp.float32(hand_q[0]))
    mp = np.asarray(_interp_fingers(table, jnp.asarray(hand_q[1:], jnp.float32)), np.float64)
    mp = mp @ T[:3, :3].T + T[:3, 3]
    rad = np.asarray(model.moving_radius, np.float64).reshape(3, -1)
    d = np.asarray(sdf(mp.reshape(-1, 3)), np.float64).reshape(rad.shape) - rad
    touch = d.min(axis=1) <= tol
    k = np.argmin(d, axis=1)
    p = mp[np.arange(3), k]
    h = 1e-3
    e = np.eye(3) * h
    g = np.stack(
        [(np.asarray(sdf(p + e[j]), np.float64) - np.asarray(sdf(p - e[j]), np.float64)) / (2 * h) for j in range(3)],
        axis=1,
    )
    nrm = g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-9)
    surf = p - nrm * np.asarray(sdf(p), np.float64)[:, None]
    sp = np.asarray(static, np.float64) @ T[:3, :3].T + T[:3, 3]
    z_low = min(float(np.min(mp[..., 2] - rad)), float(np.min(sp[:, 2] - np.asarray(model.static_radius))))
    return surf[touch], touch, z_low
