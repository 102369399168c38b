"""The arm for a grasp: batched IK of the grasp frame, and the check that the arm stays above the table.

The grasp frame is ``bhand_grasp`` (the WAM + BarrettHand, the default) or any ``nbvjax.hands.Hand``'s
``grasp_link``. World frame = the robot base frame (z up), metres, radians. The arm links checked against
the table are ``wam_link3``, ``wam_link4`` and the wrist for the WAM, for another hand
:func:`table_check_links` (their collision capsules, radius included).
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

__all__ = ["IK_BATCH", "IK_SEEDS", "finger_joint_columns", "solve_arm", "table_check_links"]

IK_BATCH = 32  # arm IK targets per solver call (padded: one compilation for every grasp-planning call)
IK_SEEDS = 8  # seeds per target: the rest pose first, then random in-limit configurations
_CHECK_LINKS = ("wam_link3", "wam_link4") + WRIST_LINKS  # arm links that must stay above the table


def table_check_links(robot: Robot, grasp_link: str, hand_links=()) -> tuple[str, ...]:
    """The arm links a grasp's arm configuration must keep above the table: those with collision capsules
    on the root-to-``grasp_link`` path that at least three actuated joints move (the base and the first two
    links stand above the table whatever the grasp), less ``hand_links`` (checked with the hand)."""
    with_capsules = {int(k) for k in np.asarray(robot.capsule_link)}
    return tuple(
        robot.link_names[i]
        for i in robot.chain(grasp_link)
        if i in with_capsules
        and robot.link_names[i] not in hand_links
        and len(robot.chain_joints(robot.link_names[i])) >= 3
    )


def finger_joint_columns(robot: Robot, hand) -> np.ndarray:
    """Indices into q of the joints ``hand.set_opening`` writes: those that move a hand link but not the
    grasp frame (the fingers' actuated joints; mimic joints have no column)."""
    moving = set().union(*(robot.chain_joints(link) for link in hand.hand_links))
    fingers = moving - set(robot.chain_joints(hand.grasp_link))
    return np.array(sorted(robot.joint_index(j) for j in fingers), np.int64)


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
    hand=None,
):
    """Arm configurations placing the grasp frame (``bhand_grasp``, or ``hand.grasp_link``) at given world
    poses, above the table.

    Args:
        robot: the WAM + BarrettHand robot.
        q_rest: (dof,) configuration (rad; ``robot.joint_names`` order) the solver starts from and stays
            nearest to; joints outside the chain to ``bhand_grasp`` keep their values from it.
        T_world_hand: (m, 4, 4) target poses of ``bhand_grasp`` in the WORLD frame (robot base; metres).
        hand_q: (m, 4) ``HAND_FINGER_JOINTS`` values (rad) written into each solution; with ``hand``,
            (m, F) its finger openings (``hand.set_opening``).
        table_z: the table top's height (m, world z); the arm links ``wam_link3``..wrist (with ``hand``:
            :func:`table_check_links`) must stay above it.
        batch: targets per solver call (padded to this size: one compilation, e.g. ``IK_BATCH``).
        n_seeds: seeds per target (``q_rest`` first, then random in-limit ones drawn with ``seed``).
        hand: an ``nbvjax.hands.Hand`` (None: the WAM's BarrettHand, ``bhand_grasp``).

    Returns (q (m, dof) float64 rad, ok (m,) bool): IK success and every checked arm link above the table.
    """
    m = len(T_world_hand)
    frame = HAND_FRAME if hand is None else hand.grasp_link
    free = robot.chain_joints(frame)
    seeds = _ik_seeds(robot, q_rest, n_seeds, seed)
    hand_idx = np.array([robot.joint_index(j) for j in HAND_FINGER_JOINTS]) if hand is None else None
    qs, oks = [], []
    for start in range(0, m, batch):
        T = T_world_hand[start : start + batch]
        pad = batch - len(T)
        Tp = np.concatenate([T, np.broadcast_to(T[:1], (pad, 4, 4))]) if pad else T
        res = solve_ik(
            robot,
            frame,
            jnp.asarray(Tp, jnp.float32),
            jnp.asarray(seeds),
            q_fixed=jnp.asarray(q_rest, jnp.float32),
            free_joints=free,
            q_reference=jnp.asarray(q_rest, jnp.float32),
        )
        q = np.asarray(res.q, np.float64)[: len(T)]
        if hand_idx is not None:
            q[:, hand_idx] = hand_q[start : start + batch]
        else:
            q = _with_openings(robot, hand, q, hand_q[start : start + batch])
        qs.append(q)
        oks.append(np.asarray(res.success)[: len(T)])
    q, ok = np.concatenate(qs), np.concatenate(oks)
    if m:
        links = _CHECK_LINKS if hand is None else table_check_links(robot, frame, hand.hand_links)
        ok &= _arm_above(robot, q, table_z, links)
    return q, ok


def _with_openings(robot: Robot, hand, q: np.ndarray, openings) -> np.ndarray:
    """``q`` (m, dof) float64 with only the hand's finger columns set to ``openings`` (m, F) by the hand."""
    cols = finger_joint_columns(robot, hand)
    set_q = hand.set_opening(jnp.asarray(q, jnp.float32), jnp.asarray(openings, jnp.float32))
    q = q.copy()
    q[:, cols] = np.asarray(set_q, np.float64)[:, cols]
    return q


@eqx.filter_jit
def _arm_lowest(robot: Robot, q, links):
    """Lowest world z (m) of the capsules of the arm links ``links`` (static), per configuration q (m, dof)."""

    def low(qi):
        caps = manipulator_occluder(robot, qi, links).capsules
        return jnp.min(jnp.minimum(caps.start[:, 2], caps.end[:, 2]) - caps.radius)

    return jax.vmap(low)(q)


def _arm_above(robot: Robot, q: np.ndarray, table_z: float, links, tol: float = 1e-3) -> np.ndarray:
    """Whether every checked arm link (``links``) of each configuration q (m, dof) is above ``table_z`` - ``tol``."""
    m = len(q)
    padded = np.concatenate([q, np.broadcast_to(q[:1], ((-m) % IK_BATCH,) + q.shape[1:])])  # few distinct shapes
    return np.asarray(_arm_lowest(robot, jnp.asarray(padded, jnp.float32), tuple(links)))[:m] >= table_z - tol
