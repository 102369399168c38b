"""The BarrettHand model for grasp planning: its collision primitives sampled at points, posed by FK.

The URDF collision primitives of the hand (palm box, finger capsules), each capsule sampled at points
along its axis (with its radius), the palm box sampled on its surface. Points are given in the grasp
frame ``bhand_grasp`` (the palm surface centre; z = approach, out of the palm; fingers F1/F2 on its -y
side, F3 on +y, see nbvjax.robots). A finger is its proximal and distal links (the distal follows by the
URDF mimic, no breakaway). Finger points are tabulated once per spread at ``N_TABLE`` proximal angles
and interpolated in between. Metres, radians.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from nbvjax._checks import require
from nbvjax.kinematics import Robot, link_poses, set_joints
from nbvjax.robots import BH_PROXIMAL_MAX, HAND_FINGER_JOINTS

__all__ = [
    "HAND_FRAME",
    "N_TABLE",
    "HandModel",
    "box_surface_samples",
    "hand_model",
    "hand_tables",
    "interp_fingers",
    "transform_points",
]

HAND_FRAME = "bhand_grasp"
N_TABLE = 281  # proximal angles tabulated from 0 to BH_PROXIMAL_MAX (0.5 deg apart)
_MOVING_LINKS = (
    "bhand_f1_link2",
    "bhand_f1_link3",
    "bhand_f2_link2",
    "bhand_f2_link3",
    "bhand_f3_link2",
    "bhand_f3_link3",
)
_STATIC_LINKS = ("bhand_palm", "bhand_f1_link1", "bhand_f2_link1")


class HandModel(eqx.Module):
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


def box_surface_samples(T_link_box: np.ndarray, half: np.ndarray, spacing: float) -> np.ndarray:
    """Points (P, 3) on the surface of the box of half extents ``half`` (3,) posed by ``T_link_box`` (4, 4):
    the grid nodes at most ``spacing`` apart along each axis (at least the corners) that lie on a face, in
    the frame of ``T_link_box``'s parent (the link). Metres."""
    n = [max(2, int(math.ceil(2 * h / spacing)) + 1) for h in half]
    axes = [np.linspace(-h, h, k) for h, k in zip(half, n)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    on_face = np.any(np.isclose(np.abs(g), half, atol=1e-9), axis=1)
    g = g[on_face]
    return g @ T_link_box[:3, :3].T + T_link_box[:3, 3]


def _check_hand(robot: Robot) -> None:
    require(isinstance(robot, Robot), f"robot must be an nbvjax.Robot, got {type(robot).__name__}")
    for j in HAND_FINGER_JOINTS:
        require(
            j in robot.joint_names, f"robot lacks the BarrettHand joint {j!r}; grasps need the bundled WAM + BH8 robot"
        )
    require(HAND_FRAME in robot.link_names, f"robot has no link {HAND_FRAME!r}")


def _static_samples(robot: Robot, samples_per_link: int, palm_spacing: float):
    """(link index, point, radius, is-palm) arrays of the palm box surface and the two knuckle links."""
    s_link, s_pts, s_rad, s_palm = [], [], [], []
    palm = robot.link_index("bhand_palm")
    boxes = [k for k, l in enumerate(robot.box_link) if l == palm]
    require(boxes, "robot link 'bhand_palm' has no collision box")
    for k in boxes:
        p = box_surface_samples(
            np.asarray(robot.box_pose[k], np.float64), np.asarray(robot.box_half_extents[k], np.float64), palm_spacing
        )
        s_link.append(np.zeros(len(p), np.int32))
        s_pts.append(p)
        s_rad.append(np.zeros(len(p)))
        s_palm.append(np.ones(len(p), bool))
    for i, link in enumerate(_STATIC_LINKS[1:], start=1):
        p, r = _capsule_samples(robot, link, samples_per_link)
        s_link.append(np.full(len(p), i, np.int32))
        s_pts.append(p)
        s_rad.append(r)
        s_palm.append(np.zeros(len(p), bool))
    return s_link, s_pts, s_rad, s_palm


def hand_model(robot: Robot, samples_per_link: int = 8, palm_spacing: float = 0.015) -> HandModel:
    """The hand's sampled primitives: ``samples_per_link`` points per capsule, the palm box surface every
    ``palm_spacing`` m. Raises ValueError when ``robot`` is not the WAM + BarrettHand model."""
    _check_hand(robot)
    s_link, s_pts, s_rad, s_palm = _static_samples(robot, samples_per_link, palm_spacing)
    m_link, m_pts, m_rad = [], [], []
    for i, link in enumerate(_MOVING_LINKS):
        p, r = _capsule_samples(robot, link, samples_per_link)
        m_link.append(np.full(len(p), i, np.int32))
        m_pts.append(p)
        m_rad.append(r)
    counts = [len(p) for p in m_pts]
    require(
        counts[0] + counts[1] == counts[2] + counts[3] == counts[4] + counts[5],
        "the three fingers must have equal primitive counts",
    )
    f32 = lambda parts: jnp.asarray(np.concatenate(parts), jnp.float32)
    i32 = lambda parts: jnp.asarray(np.concatenate(parts), jnp.int32)
    return HandModel(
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


def _hand_q_vector(model: HandModel, spread, angles):
    angles = jnp.asarray(angles, jnp.float32)
    spread = jnp.broadcast_to(jnp.asarray(spread, jnp.float32), angles.shape[:-1])
    vals = jnp.concatenate([spread[..., None], angles], axis=-1)
    return set_joints(model.robot, model.q0, HAND_FINGER_JOINTS, vals)


def _moving_points(model: HandModel, spread, angles):
    """Finger (proximal + distal) sample points in the grasp frame, (..., 3, Pm, 3) for angles (..., 3)."""
    T = link_poses(model.robot, _hand_q_vector(model, spread, angles), _MOVING_LINKS, relative_to=HAND_FRAME)
    p = _posed(T, model.moving_link, model.moving_local)
    return p.reshape(p.shape[:-2] + (3, model.per_finger, 3))


def _static_points(model: HandModel, spread):
    """Palm and knuckle sample points in the grasp frame, (..., Ps, 3) (they depend on the spread only)."""
    spread = jnp.asarray(spread, jnp.float32)
    T = link_poses(
        model.robot,
        _hand_q_vector(model, spread, jnp.zeros(spread.shape + (3,), jnp.float32)),
        _STATIC_LINKS,
        relative_to=HAND_FRAME,
    )
    return _posed(T, model.static_link, model.static_local)


@eqx.filter_jit
def hand_tables(model: HandModel, spread):
    """Hand points in the grasp frame for one spread (rad): fingers at the N_TABLE tabulated proximal
    angles (N_TABLE, 3, Pm, 3) (the three fingers at the same angle per row) and the static points (Ps, 3).
    Forward kinematics runs once here; closing then interpolates (exact at the table angles, and the
    chord error between them is below 1e-5 m)."""
    grid = jnp.linspace(0.0, BH_PROXIMAL_MAX, N_TABLE, dtype=jnp.float32)
    return _moving_points(model, spread, jnp.broadcast_to(grid[:, None], (N_TABLE, 3))), _static_points(model, spread)


@jax.jit
def interp_fingers(table, angles):
    """Finger points (..., 3, Pm, 3) at proximal ``angles`` (..., 3) (rad, clipped to the joint range),
    interpolated linearly between the tabulated angles of ``table`` (N_TABLE, 3, Pm, 3). Compiled (one
    program per shape, where eager host loops compiled each of its operations per shape)."""
    f = jnp.clip(jnp.asarray(angles, jnp.float32) * ((N_TABLE - 1) / BH_PROXIMAL_MAX), 0.0, N_TABLE - 1.0)
    i = jnp.clip(jnp.floor(f).astype(jnp.int32), 0, N_TABLE - 2)
    w = (f - i)[..., None, None]
    k = jnp.arange(3)
    return (1.0 - w) * table[i, k] + w * table[i + 1, k]


def transform_points(R, t, p):
    """Points p (..., 3) under the rotation R (3, 3) and translation t (3,)."""
    return jnp.einsum("ij,...j->...i", R, p) + t
