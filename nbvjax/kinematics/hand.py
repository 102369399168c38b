"""Finger closure: set hand joints and get finger link poses (defaults: the BarrettHand BH8-280)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike
from jaxtyping import Array, Float

from nbvjax._checks import as_float_array
from nbvjax.kinematics.fk import check_q, link_poses
from nbvjax.kinematics.robot import Robot

BH_PROXIMAL = ("bhand_f1_proximal", "bhand_f2_proximal", "bhand_f3_proximal")
BH_SPREAD = "bhand_f1_spread"
BH_FINGER_LINKS = (
    "bhand_f1_link1",
    "bhand_f1_link2",
    "bhand_f1_link3",
    "bhand_f1_tip",
    "bhand_f2_link1",
    "bhand_f2_link2",
    "bhand_f2_link3",
    "bhand_f2_tip",
    "bhand_f3_link2",
    "bhand_f3_link3",
    "bhand_f3_tip",
)


def set_joints(robot: Robot, q: Float[ArrayLike, "*batch dof"], names, values: ArrayLike) -> Float[Array, "*batch dof"]:
    """Return q with the actuated joints ``names`` set to ``values`` (``(..., len(names))``, broadcast)."""
    q = check_q(robot, q)
    if isinstance(names, str):
        names = (names,)
    idx = np.array([robot.joint_index(n) for n in names], dtype=np.int32)
    values = jnp.asarray(as_float_array(values, "values"), q.dtype)
    if values.ndim == 0:
        values = jnp.broadcast_to(values, (len(idx),))
    if values.shape[-1] != len(idx):
        raise ValueError(f"values must have shape (..., {len(idx)}) for joints {list(names)}, got {values.shape}")
    shape = jnp.broadcast_shapes(q.shape[:-1], values.shape[:-1])
    q = jnp.broadcast_to(q, shape + q.shape[-1:])
    return q.at[..., idx].set(jnp.broadcast_to(values, shape + (len(idx),)))


def finger_poses(
    robot: Robot,
    q: Float[ArrayLike, "*batch dof"],
    proximal: Float[ArrayLike, "*batch 3"],
    spread: Float[ArrayLike, " *batch"] | None = None,
    *,
    links: tuple[str, ...] = BH_FINGER_LINKS,
    relative_to: str = "bhand_palm",
    proximal_joints: tuple[str, ...] = BH_PROXIMAL,
    spread_joint: str = BH_SPREAD,
) -> Float[Array, "*batch k 4 4"]:
    """Finger link poses ``T_palm_link`` (m) for the given closure: proximal angles per finger (rad; the
    distal joints follow through their mimic coupling) and optionally the spread (rad; else from q)."""
    q = check_q(robot, q)
    prox = jnp.asarray(as_float_array(proximal, "proximal"), q.dtype)
    if prox.ndim == 0:
        prox = jnp.broadcast_to(prox, (len(proximal_joints),))
    q = set_joints(robot, q, proximal_joints, prox)
    if spread is not None:
        s = jnp.asarray(as_float_array(spread, "spread"), q.dtype)
        q = set_joints(robot, q, (spread_joint,), s[..., None])
    return link_poses(robot, q, links, relative_to=relative_to)


__all__ = ["BH_FINGER_LINKS", "BH_PROXIMAL", "BH_SPREAD", "finger_poses", "set_joints"]
