"""The arm for a grasp: batched IK of the ``bhand_grasp`` frame, and the check that the arm stays above the table.

World frame = the robot base frame (z up), metres, radians. The arm links checked against the table are
``wam_link3``, ``wam_link4`` and the wrist (their collision capsules, radius included).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from nbvjax.geometry.manipulator import manipulator_occluder
from nbvjax.grasps.hand import HAND_FRAME
from nbvjax.kinematics import Robot, solve_ik
from nbvjax.robots import HAND_FINGER_JOINTS, WRIST_LINKS

__all__ = ["IK_BATCH", "IK_SEEDS", "solve_arm"]

IK_BATCH = 32  # arm IK targets per solver call (padded: one compilation for every grasp-planning call)
IK_SEEDS = 8  # seeds per target: the rest pose first, then random in-limit configurations
_CHECK_LINKS = ("wam_link3", "wam_link4") + WRIST_LINKS  # arm links that must stay above the table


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
        qs.append(q)
        oks.append(np.asarray(res.success)[: len(T)])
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
    """Whether every checked arm link of each configuration q (m, dof) is above ``table_z`` - ``tol``."""
    m = len(q)
    padded = np.concatenate([q, np.broadcast_to(q[:1], ((-m) % IK_BATCH,) + q.shape[1:])])  # few distinct shapes
    return np.asarray(_arm_lowest(robot, jnp.asarray(padded, jnp.float32)))[:m] >= table_z - tol
