"""Capsule/box model of the hand and wrist at a joint configuration, for occlusion and carving.

Built from the URDF collision primitives of the chosen links (``Robot.from_urdf`` turns cylinders into
capsules of the same overall length, spheres into zero-length capsules, and keeps boxes), posed by forward
kinematics. Frame: the robot's root frame (``world`` for the bundled WAM); metres.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import jaxlie
import numpy as np
from jax.typing import ArrayLike
from jaxtyping import Float

from nbvjax.geometry.primitives import Boxes, Capsules, Occluder
from nbvjax.kinematics.fk import check_q, fk_se3
from nbvjax.kinematics.robot import Robot
from nbvjax.robots import HAND_LINKS, WRIST_LINKS

HAND_AND_WRIST_LINKS = HAND_LINKS + WRIST_LINKS


def manipulator_occluder(
    robot: Robot, q: Float[ArrayLike, " dof"], links: tuple[str, ...] = HAND_AND_WRIST_LINKS
) -> Occluder:
    """Occluder (capsules + boxes) of ``links`` at configuration ``q`` ``(dof,)``, in the root frame.

    Default links: the BarrettHand palm and finger links and the WAM wrist/forearm (wam_link5..7); pass
    e.g. ``HAND_LINKS + ("wam_link3", "wam_link4") + WRIST_LINKS`` for more of the arm. Jit-able (the link
    selection is static); vmap over q for a batch. Raises ValueError for unknown links or a bad q.
    """
    q = check_q(robot, q)
    if q.ndim != 1:
        raise ValueError(f"q must have shape ({robot.num_joints},) (vmap for batches), got {tuple(q.shape)}")
    if isinstance(links, str):
        links = (links,)
    for name in links:
        robot.link_index(name)  # ValueError naming the known links
    return _posed_parts(robot, q, tuple(links))


@eqx.filter_jit
def _posed_parts(robot: Robot, q, links: tuple[str, ...]) -> Occluder:
    """:func:`manipulator_occluder`'s primitives, compiled once per link selection (host callers pose the
    hand once a view; eagerly, every product of the kinematic tree was an operation of its own)."""
    wanted = {robot.link_index(n) for n in links}
    T = fk_se3(robot, q)  # (n_links,)
    cap = np.array([k for k, li in enumerate(robot.capsule_link) if li in wanted], dtype=np.int32)
    box = np.array([k for k, li in enumerate(robot.box_link) if li in wanted], dtype=np.int32)
    capsules = boxes = None
    if cap.size:
        Tc = jaxlie.SE3(T.wxyz_xyz[np.array([robot.capsule_link[k] for k in cap], dtype=np.int32)])
        capsules = Capsules(
            Tc @ robot.capsule_start[cap].astype(q.dtype),
            Tc @ robot.capsule_end[cap].astype(q.dtype),
            robot.capsule_radius[cap].astype(q.dtype),
        )
    if box.size:
        Tb = T.as_matrix()[np.array([robot.box_link[k] for k in box], dtype=np.int32)]
        boxes = Boxes(
            jnp.einsum("kij,kjl->kil", Tb, robot.box_pose[box].astype(q.dtype)),
            robot.box_half_extents[box].astype(q.dtype),
        )
    return Occluder.from_parts(capsules, boxes)


__all__ = ["HAND_AND_WRIST_LINKS", "manipulator_occluder"]
