"""Reachability of candidate views (Alg. 1, lines 6-8): the hand pose each camera pose needs, batched IK.

The object is held, so a camera pose ``T_obj_cam`` fixes where the hand must be:
``T_root_grasp = T_root_cam . T_cam_obj . T_obj_hand``. With a camera on the arm (eye-in-hand) the object
stands still at ``T_root_obj`` and the camera pose fixes where the camera's link must be:
``T_root_link = T_root_obj . T_obj_cam . T_cam_link`` (``T_cam_link`` the inverse of the camera's mount
offset). A reach function maps those targets (N,) to
(feasible (N,), cost (N,) s, q (N, dof)): batched IK with the trajectory time from the current joints
(:class:`IKReach`), a user callable (:class:`UserReach`) or everything at zero cost (:class:`Everywhere`).
Per direction the first range with a feasible roll is used, and there the cheapest feasible roll.

Frames: object frame for views, the robot's root frame for IK; metres, radians, seconds.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple

import equinox as eqx
import jax.numpy as jnp
import jaxlie
import numpy as np
from jaxtyping import Array

from nbvjax._checks import as_float_array, require
from nbvjax.plan_config import PlanConfig
from nbvjax.views import candidate_poses

if TYPE_CHECKING:
    from nbvjax.kinematics import Robot

__all__ = [
    "Everywhere",
    "IKReach",
    "ManipulatorOccluder",
    "Reach",
    "Reached",
    "UserReach",
    "free_reach",
    "reach_candidates",
    "robot_reach",
]


class Reach(NamedTuple):
    """How candidates are reached: ``fn(T_root_target, q0) -> (feasible, cost, q)``, the fixed pose the
    targets hang from (``anchor``: the camera's root pose T_root_cam for a held object; the object's
    T_root_obj with ``fixed_object``, a camera on the arm), the current joints, the per-candidate occluder
    function (None: one fixed occluder) and ``tail``: T_obj_hand of the held object's grasp, or with
    ``fixed_object`` T_cam_link (the camera's link in the camera frame)."""

    fn: eqx.Module
    anchor: jaxlie.SE3
    q0: Array
    occluder_fn: Callable | None
    tail: jaxlie.SE3
    fixed_object: bool = False


def robot_reach(
    robot, q_current, T_obj_hand, ik_seeds, occluder_fn, config: PlanConfig, T_root_obj: jaxlie.SE3 | None = None
) -> Reach:
    """Batched IK of ``config.hand_link`` from ``q_current`` (the object held at ``T_obj_hand``, an SE3);
    with ``T_root_obj`` (an SE3: an object standing still, the camera on the arm) IK of
    ``config.camera_link`` instead. Occluder "auto": the robot's hand and wrist."""
    from nbvjax.kinematics import Robot, forward_kinematics

    require(isinstance(robot, Robot), f"robot must be an nbvjax.kinematics.Robot, got {type(robot).__name__}")
    require(q_current is not None, "with a robot, q_current is required")
    require(
        (T_obj_hand is None) != (T_root_obj is None),
        "with a robot, give T_obj_hand (a held object) or T_root_obj (an object standing still), not both",
    )
    q0 = jnp.asarray(as_float_array(q_current, "q_current", (robot.num_joints,)), jnp.float32)
    require(bool(jnp.all(jnp.isfinite(q0))), "q_current must be finite")
    seeds = (
        None
        if ik_seeds is None
        else jnp.asarray(as_float_array(ik_seeds, "ik_seeds", (-1, robot.num_joints)), jnp.float32)
    )
    if occluder_fn == "auto":
        occluder_fn = ManipulatorOccluder(robot, config.occluder_links)
    if T_root_obj is not None:
        link = config.camera_link
        require(
            bool(robot.chain_joints(link)),
            f"the camera link {link!r} is moved by no joint: the camera is not on the arm",
        )
        ik = IKReach(robot, seeds, link, robot.chain_joints(link), config.ik_steps)
        offset = np.eye(4) if config.camera_offset is None else np.asarray(config.camera_offset, np.float64)
        T_cam_link = jaxlie.SE3.from_matrix(jnp.asarray(np.linalg.inv(offset), jnp.float32))
        return Reach(ik, T_root_obj, q0, occluder_fn, T_cam_link, fixed_object=True)
    T_root_cam = forward_kinematics(robot, q0)[robot.link_index(config.camera_link)]
    if config.camera_offset is not None:
        T_root_cam = T_root_cam @ jnp.asarray(config.camera_offset, T_root_cam.dtype)
    T_root_cam = jaxlie.SE3.from_matrix(T_root_cam)
    robot.link_index(config.hand_link)
    ik = IKReach(robot, seeds, config.hand_link, robot.chain_joints(config.hand_link), config.ik_steps)
    return Reach(ik, T_root_cam, q0, occluder_fn, T_obj_hand)


def free_reach(occluder_fn, T_obj_hand: jaxlie.SE3 | None = None) -> Reach:
    """No robot: every candidate is reachable at zero cost; the object frame is the root frame."""
    occluder_fn = None if occluder_fn == "auto" else occluder_fn
    tail = jaxlie.SE3.identity() if T_obj_hand is None else T_obj_hand
    return Reach(Everywhere(), jaxlie.SE3.identity(), jnp.zeros((0,), jnp.float32), occluder_fn, tail)


class IKReach(eqx.Module):
    """Reachability by batched IK of ``hand_link`` on the arm chain, cost = trajectory time from ``q0``.

    Called with grasp-frame targets in the root frame (N,) and the current joints ``q0`` (dof,); seeds
    default to ``q0`` itself. Returns (feasible (N,), cost (N,) s, q (N, dof))."""

    robot: Robot
    seeds: Array | None
    hand_link: str = eqx.field(static=True)
    free: tuple[str, ...] = eqx.field(static=True)
    steps: int = eqx.field(static=True)

    def __call__(self, T_root_grasp: jaxlie.SE3, q0):
        from nbvjax.kinematics import solve_ik, trajectory_time

        seeds = q0[None] if self.seeds is None else self.seeds
        res = solve_ik(
            self.robot,
            self.hand_link,
            T_root_grasp,
            seeds,
            q_fixed=q0,
            free_joints=self.free,
            q_reference=q0,
            max_steps=self.steps,
        )
        cost = trajectory_time(self.robot, jnp.broadcast_to(q0, res.q.shape), res.q, joints=self.free)
        return res.success, cost, res.q


class ManipulatorOccluder(eqx.Module):
    """q -> the hand and wrist of ``robot`` at q (root frame), for per-candidate occlusion: ``links`` (None:
    the WAM's, ``HAND_AND_WRIST_LINKS``)."""

    robot: Robot
    links: tuple[str, ...] | None = eqx.field(static=True, default=None)

    def __call__(self, q):
        from nbvjax.geometry.manipulator import manipulator_occluder

        return (
            manipulator_occluder(self.robot, q)
            if self.links is None
            else manipulator_occluder(self.robot, q, self.links)
        )


class Everywhere(eqx.Module):
    """No robot: every target is reachable at zero cost, with no joints."""

    def __call__(self, T, q0):
        n = T.get_batch_axes()
        return jnp.ones(n, bool), jnp.zeros(n, jnp.float32), jnp.zeros(n + (0,), jnp.float32)


class UserReach(eqx.Module):
    """A user's reach callable ``T_root_grasp (N,) SE3 -> (feasible, cost, q)`` (the joints q0 unused)."""

    fn: Callable = eqx.field(static=True)

    def __call__(self, T, q0):
        return self.fn(T)


class Reached(eqx.Module):
    """Per (grasp,) direction: the chosen roll/range, its pose, joints, cost; plus the full IK table."""

    T_obj_cam: Array  # (..., D, R, G, 7)
    T_root_obj: Array  # (..., D, R, G, 7)
    feasible: Array
    cost: Array
    q_ik: Array
    r_idx: Array
    g_idx: Array
    reachable: Array


@eqx.filter_jit
def reach_candidates(
    dirs, roll_values, ranges, center, anchor7, tail7, q0, reach_fn, fixed_object: bool = False
) -> Reached:
    """Reach every (direction, roll, range) camera pose looking at ``center`` (object frame): with the
    camera at ``anchor7`` (T_root_cam) and the hand at ``tail7`` (T_obj_hand), or with ``fixed_object``
    the object at ``anchor7`` (T_root_obj) and the camera's link at ``tail7`` (T_cam_link), all wxyz_xyz:
    the IK table and each direction's chosen roll and range."""
    D, R, G = dirs.shape[0], roll_values.shape[0], ranges.shape[0]
    T_obj_cam = candidate_poses(dirs, roll_values, ranges, center)  # (D, R, G)
    if fixed_object:  # the object stands still; the camera moves: T_root_link = T_root_obj . T_obj_cam . T_cam_link
        T_root_obj = jaxlie.SE3(jnp.broadcast_to(anchor7, T_obj_cam.wxyz_xyz.shape))
        T_root_target = T_root_obj @ T_obj_cam @ jaxlie.SE3(tail7)
    else:  # the object moves with the hand; the camera stays: T_root_obj = T_root_cam . T_cam_obj
        T_root_obj = jaxlie.SE3(anchor7) @ T_obj_cam.inverse()
        T_root_target = T_root_obj @ jaxlie.SE3(tail7)
    feasible, cost, q_ik = reach_fn(jaxlie.SE3(T_root_target.wxyz_xyz.reshape(-1, 7)), q0)
    feasible = feasible.reshape(D, R, G)
    cost = jnp.where(feasible, cost.reshape(D, R, G), jnp.inf)
    q_ik = q_ik.reshape(D, R, G, -1)
    # Per direction: the first range with a feasible roll, then the cheapest feasible roll there.
    any_at_range = jnp.any(feasible, axis=1)  # (D, G)
    g_idx = jnp.argmax(any_at_range, axis=1)  # first True (0 if none)
    reachable = jnp.any(any_at_range, axis=1)
    cost_at = jnp.take_along_axis(cost, g_idx[:, None, None], axis=2)[:, :, 0]  # (D, R)
    r_idx = jnp.argmin(cost_at, axis=1)
    return Reached(T_obj_cam.wxyz_xyz, T_root_obj.wxyz_xyz, feasible, cost, q_ik, r_idx, g_idx, reachable)
