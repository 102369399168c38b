"""Estimated trajectory time between configurations (the cost in Alg. 1 of the paper)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike
from jaxtyping import Array, Float

from nbvjax._checks import require
from nbvjax.kinematics.fk import check_q
from nbvjax.kinematics.robot import Robot


def trajectory_time(
    robot: Robot,
    q_from: Float[ArrayLike, "*batch dof"],
    q_to: Float[ArrayLike, "*batch dof"],
    *,
    joints: tuple[str, ...] | None = None,
    acceleration_limit: float | Float[ArrayLike, " dof"] | None = None,
) -> Float[Array, " *batch"]:
    """Seconds to move from ``q_from`` to ``q_to`` with all joints synchronised (max over joints).

    Each joint needs ``|dq| / v_max`` (velocity limits from the URDF); with ``acceleration_limit``
    (rad/s^2, scalar or per joint) a trapezoidal profile: ``|dq|/v + v/a`` when the cruise speed is
    reached, else ``2 sqrt(|dq|/a)``. ``joints`` restricts the max to the named joints (default: all);
    joints without a velocity limit take no time. Shapes broadcast.
    """
    q_from, q_to = check_q(robot, q_from, "q_from"), check_q(robot, q_to, "q_to")
    mask = np.ones(robot.num_joints, bool)
    if joints is not None:
        mask[:] = False
        for name in joints:
            mask[robot.joint_index(name)] = True
    dtype = jnp.result_type(q_from, q_to)
    dq = jnp.abs(q_to.astype(dtype) - q_from.astype(dtype))
    v = robot.velocity_limit.astype(dtype)
    limited = jnp.isfinite(v) & mask
    v_safe = jnp.where(limited, v, 1.0)
    t = dq / v_safe
    if acceleration_limit is not None:
        a = jnp.asarray(acceleration_limit, dtype)
        require(
            a.ndim == 0 or a.shape == (robot.num_joints,),
            f"acceleration_limit must be a scalar or have shape ({robot.num_joints},), got {a.shape}",
        )
        a = jnp.broadcast_to(a, v.shape)
        ramp = v_safe / a  # time to reach cruise speed
        t = jnp.where(dq >= v_safe * ramp, dq / v_safe + ramp, 2.0 * jnp.sqrt(dq / a))
    t = jnp.where(limited, t, 0.0)
    if robot.num_joints == 0:
        return jnp.zeros(t.shape[:-1], dtype)
    return jnp.max(t, axis=-1)


__all__ = ["trajectory_time"]
