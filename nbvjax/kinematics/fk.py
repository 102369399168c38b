"""Forward kinematics and geometric Jacobians.

``forward_kinematics(robot, q)`` returns ``T_root_link`` for every link, ``(..., n_links, 4, 4)`` in
``robot.link_names`` order; q is ``(..., robot.num_joints)`` in ``robot.joint_names`` order (rad / m). Poses
are composed with jaxlie, level by level down the tree, so the cost is one batched product per tree depth.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import jaxlie
import numpy as np
from jax.typing import ArrayLike
from jaxtyping import Array, Float

from nbvjax._checks import as_float_array, require
from nbvjax.kinematics.joint_types import PRISMATIC, REVOLUTE
from nbvjax.kinematics.robot import Robot


def check_q(robot: Robot, q: ArrayLike, name: str = "q") -> Array:
    """Validate a joint vector ``(..., robot.num_joints)`` of floats; return it as a jnp array."""
    if not isinstance(robot, Robot):
        raise ValueError(f"robot must be an nbvjax.Robot, got {type(robot).__name__}")
    q_arr = jnp.asarray(as_float_array(q, name))
    n = robot.num_joints
    require(
        q_arr.ndim >= 1 and q_arr.shape[-1] == n,
        f"{name} must have shape (..., {n}) for joints {list(robot.joint_names)}, got {tuple(q_arr.shape)}",
    )
    return q_arr


def joint_values(robot: Robot, q: Float[Array, "*batch dof"], links=None) -> Float[Array, "*batch n"]:
    """Value (rad / m) of the joint above each link (mimic maps applied; 0 for fixed joints and root)."""
    links = tuple(range(robot.num_links)) if links is None else tuple(links)
    idx = np.array([max(robot.link_q_index[i], 0) for i in links], dtype=np.int32)
    moving = np.array([robot.link_q_index[i] >= 0 for i in links])
    mult = robot.joint_multiplier[np.array(links, dtype=np.int32)].astype(q.dtype)
    offs = robot.joint_offset[np.array(links, dtype=np.int32)].astype(q.dtype)
    if q.shape[-1] == 0:
        return jnp.broadcast_to(offs * 0, q.shape[:-1] + (len(links),))
    v = q[..., idx] * mult + offs
    return jnp.where(moving, v, 0.0)


def local_transforms(robot: Robot, q: Float[Array, "*batch dof"], links=None) -> jaxlie.SE3:
    """``T_parent_link`` for the given links (default: all), batch ``(*batch, n)``."""
    links = tuple(range(robot.num_links)) if links is None else tuple(links)
    sel = np.array(links, dtype=np.int32)
    types = np.array([robot.link_type[i] for i in links])
    value = joint_values(robot, q, links)[..., None]  # (*batch, n, 1)
    axis = robot.joint_axis[sel].astype(q.dtype)
    rot = jnp.where((types == REVOLUTE)[:, None], axis * value, 0.0)
    trans = jnp.where((types == PRISMATIC)[:, None], axis * value, 0.0)
    motion = jaxlie.SE3.from_rotation_and_translation(jaxlie.SO3.exp(rot), trans)
    origin = jaxlie.SE3.from_matrix(robot.joint_origin[sel].astype(q.dtype))
    return origin @ motion


def forward_kinematics(robot: Robot, q: Float[ArrayLike, "*batch dof"]) -> Float[Array, "*batch links 4 4"]:
    """Poses ``T_root_link`` (metres) of all links in ``robot.link_names`` order, ``(..., n_links, 4, 4)``.

    Pure and differentiable: works under ``jit``, ``vmap`` and ``grad``. Raises ValueError for a q whose
    last axis is not ``robot.num_joints`` long or whose dtype is not floating.
    """
    q = check_q(robot, q)
    return _all_link_matrices(robot, q)


@eqx.filter_jit
def _all_link_matrices(robot: Robot, q):
    """``fk_se3`` as matrices, compiled once per shape: eager callers (the simulator, once a frame) would
    otherwise dispatch every SE(3) product of the tree one operation at a time."""
    return fk_se3(robot, q).as_matrix()


def fk_se3(robot: Robot, q: Float[Array, "*batch dof"]) -> jaxlie.SE3:
    """``T_root_link`` of all links as a jaxlie.SE3 batch ``(*batch, n_links)`` (no input checks)."""
    batch = q.shape[:-1]
    local = local_transforms(robot, q).wxyz_xyz  # (*batch, n, 7)
    poses = jnp.zeros(batch + (robot.num_links, 7), q.dtype).at[..., 0, 0].set(1.0)
    for level in robot.depth_levels():
        idx = np.array(level, dtype=np.int32)
        par = np.array([robot.link_parent[i] for i in level], dtype=np.int32)
        new = jaxlie.SE3(poses[..., par, :]) @ jaxlie.SE3(local[..., idx, :])
        poses = poses.at[..., idx, :].set(new.wxyz_xyz)
    return jaxlie.SE3(poses)


def chain_pose(robot: Robot, q: Float[Array, "*batch dof"], chain: tuple[int, ...]) -> jaxlie.SE3:
    """``T_root_link`` of the last link of ``chain`` (a root-to-link index path), composing only that path."""
    links = tuple(chain[1:])
    if not links:
        return jaxlie.SE3(jnp.zeros(q.shape[:-1] + (7,), q.dtype).at[..., 0].set(1.0))  # identity in q's dtype
    local = local_transforms(robot, q, links)
    T = jaxlie.SE3(local.wxyz_xyz[..., 0, :])
    for k in range(1, len(links)):
        T = T @ jaxlie.SE3(local.wxyz_xyz[..., k, :])
    return T


def link_poses(
    robot: Robot, q: Float[ArrayLike, "*batch dof"], links, relative_to: str | None = None
) -> Float[Array, "*batch k 4 4"]:
    """Poses of the named ``links``, ``(..., k, 4, 4)``: ``T_root_link``, or ``T_ref_link`` with ``relative_to``."""
    q = check_q(robot, q)
    if isinstance(links, str):
        raise ValueError("links must be a sequence of link names, got a single string")
    idx = tuple(robot.link_index(n) for n in links)
    ref = None if relative_to is None else robot.link_index(relative_to)
    return _selected_link_matrices(robot, q, idx, ref)


@eqx.filter_jit
def _selected_link_matrices(robot: Robot, q, idx: tuple[int, ...], ref: int | None):
    """The poses of links ``idx`` (root frame, or link ``ref``'s), compiled once per shape and selection."""
    T = fk_se3(robot, q)
    sel = jaxlie.SE3(T.wxyz_xyz[..., np.array(idx, dtype=np.int32), :])
    if ref is not None:
        sel = jaxlie.SE3(T.wxyz_xyz[..., ref : ref + 1, :]).inverse() @ sel
    return sel.as_matrix()


def jacobian(robot: Robot, q: Float[ArrayLike, "*batch dof"], link: str) -> Float[Array, "*batch 6 dof"]:
    """Geometric Jacobian of ``link``'s origin in the root frame, ``(..., 6, dof)``.

    Rows 0-2: linear velocity (m/s per unit joint rate) of the link origin; rows 3-5: angular velocity
    (rad/s), both in root coordinates. Columns follow ``robot.joint_names``; mimic joints add
    ``multiplier`` times their column to their source joint.
    """
    q = check_q(robot, q)
    chain = robot.chain(link)
    T = fk_se3(robot, q)
    moving = [i for i in chain if robot.link_q_index[i] >= 0]
    J = jnp.zeros(q.shape[:-1] + (6, robot.num_joints), q.dtype)
    if not moving:
        return J
    p_end = T.translation()[..., chain[-1], :]
    idx = np.array(moving, dtype=np.int32)
    R = T.rotation().as_matrix()[..., idx, :, :]  # joint frame rotation = link frame rotation
    axis_w = jnp.einsum("...kij,kj->...ki", R, robot.joint_axis[idx].astype(q.dtype))
    p_j = T.translation()[..., idx, :]
    mult = robot.joint_multiplier[idx].astype(q.dtype)[:, None]
    rev = np.array([robot.link_type[i] == REVOLUTE for i in moving])[:, None]
    lin = jnp.where(rev, jnp.cross(axis_w, p_end[..., None, :] - p_j), axis_w) * mult
    ang = jnp.where(rev, axis_w, 0.0) * mult
    cols = jnp.concatenate([lin, ang], axis=-1)  # (*batch, k, 6)
    qi = np.array([robot.link_q_index[i] for i in moving], dtype=np.int32)
    J = J.at[..., :, qi].add(jnp.swapaxes(cols, -1, -2))
    return J


__all__ = [
    "chain_pose",
    "check_q",
    "fk_se3",
    "forward_kinematics",
    "jacobian",
    "joint_values",
    "link_poses",
    "local_transforms",
]
