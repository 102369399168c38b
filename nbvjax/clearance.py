"""The robot must not strike the object with its own arm: candidate views whose joints would.

Alg. 1 asks only whether the hand can reach each camera pose. An arm whose wrist folds close to its hand
(the Franka Panda's) can reach a pose in which its forearm passes through the object it holds: the planner
then chose views a real robot cannot take, and the simulator, which fuses each frame with the robot's
volume marked empty, carved a held cracker box up to 26 mm deep (issue 19, session 24). So a candidate is
also *clear*: no point of the model's shell lies inside the capsules or boxes of the robot's ``links`` at
the candidate's IK joints (the links other than the hand for a held object, all of them for an object
standing on the table with the camera on the arm), and a held object stays above the table top (a
Panda brings it low enough to strike the table).

The model is what the confidence mesh encloses (the combined field <= 0: observed inside or still
unknown), so early in a scan the check is conservative: the arm keeps out of the unseen part too. Its
shell (:func:`model_shell_points`) is a fixed number of voxel centres, so that one compiled planner serves
the whole scan. Object frame for the points, the robot's root frame for the links; metres.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
from jaxtyping import Array, Float

from nbvjax._checks import as_float_array, require

if TYPE_CHECKING:
    from nbvjax.kinematics import Robot
    from nbvjax.volume import Volume

__all__ = ["SHELL_POINTS", "ClearOfModel", "ModelClearance", "clear_of_model", "model_shell_points"]

SHELL_POINTS = 1024
"""How many points of the model's shell the clearance check tests (a fixed count: one compiled shape)."""


class ModelClearance(NamedTuple):
    """What a candidate's joints must keep clear: ``points`` (P, 3) of the model (object frame, m), the
    robot ``links`` that must not hold any of them and, for a held object, ``min_z``: the height (root frame
    z, m: the table top) every point must stay above (None: no floor)."""

    points: np.ndarray
    links: tuple[str, ...]
    min_z: float | None = None


def model_shell_points(volume: Volume, count: int = SHELL_POINTS) -> np.ndarray:
    """``count`` voxel centres (object frame, m; float32) of the model's shell: voxels the model holds (the
    combined field <= 0) with a face neighbour it does not, taken evenly through the grid order (repeated
    when the shell has fewer). (0, 3) when the model holds nothing or everything."""
    require(isinstance(count, int) and count >= 1, f"count must be a positive integer, got {count!r}")
    inside = np.asarray(volume.combined_field()) <= 0
    padded = np.pad(inside, 1, constant_values=False)
    interior = inside.copy()
    for axis in range(3):
        for step in (-1, 1):
            interior &= np.roll(padded, step, axis=axis)[1:-1, 1:-1, 1:-1]
    shell = np.argwhere(inside & ~interior)
    if len(shell) == 0 or not (~inside).any():
        return np.zeros((0, 3), np.float32)
    pick = shell[np.linspace(0, len(shell) - 1, count).round().astype(np.int64)]
    voxel = float(volume.voxel_size)
    return (np.asarray(volume.lower, np.float64) + (pick + 0.5) * voxel).astype(np.float32)


class ClearOfModel(eqx.Module):
    """A reach function (``nbvjax.reach``) whose candidates must also be clear of the model (module
    docstring): ``inner``'s feasible candidates whose IK joints keep every point of ``points`` (P, 3, object
    frame) outside the capsules and boxes of ``links`` and, with ``min_z``, above that height (root z, m).
    The object's root pose per candidate is
    ``T_root_target . T_target_obj`` (a held object: the inverse of its grasp, T_hand_obj) or the fixed
    ``T_root_obj`` (an object standing still). Returns (feasible (N,), cost (N,) s, q (N, dof))."""

    inner: Callable
    robot: Robot
    points: Float[Array, "p 3"]
    T_target_obj: jaxlie.SE3 | None
    T_root_obj: jaxlie.SE3 | None
    links: tuple[str, ...] = eqx.field(static=True)
    min_z: float | None = eqx.field(static=True, default=None)

    def __call__(self, T_root_target: jaxlie.SE3, q0):
        from nbvjax.geometry.manipulator import manipulator_occluder

        feasible, cost, q = self.inner(T_root_target, q0)
        if self.T_target_obj is not None:
            T_root_obj = T_root_target @ self.T_target_obj
        else:
            assert self.T_root_obj is not None  # one of the two is given (clear_of_model)
            T_root_obj = jaxlie.SE3(jnp.broadcast_to(self.T_root_obj.wxyz_xyz, T_root_target.wxyz_xyz.shape))

        def clear(q_n, T_n):
            points = T_n.apply(self.points)
            ok = jnp.min(manipulator_occluder(self.robot, q_n, self.links).signed_distance(points)) > 0.0
            return ok if self.min_z is None else ok & (jnp.min(points[:, 2]) > self.min_z)

        return feasible & jax.vmap(clear)(q, T_root_obj), cost, q


def clear_of_model(inner, robot: Robot, clearance: ModelClearance, anchor: jaxlie.SE3, tail: jaxlie.SE3, fixed: bool):
    """``inner`` wrapped in :class:`ClearOfModel` for a ``nbvjax.reach.Reach``'s ``anchor``, ``tail`` and
    ``fixed_object`` (``fixed``), or ``inner`` itself when ``clearance`` has no points or no links. Raises
    ValueError for points that are not (P, 3) finite or links the robot does not have."""
    points = as_float_array(clearance.points, "clearance.points", (-1, 3))
    require(bool(np.all(np.isfinite(points))), "clearance.points must be finite")
    links = tuple(clearance.links)
    for name in links:
        robot.link_index(name)  # ValueError naming the known links
    min_z = None if clearance.min_z is None else float(clearance.min_z)
    require(min_z is None or np.isfinite(min_z), f"clearance.min_z must be finite or None, got {min_z}")
    if len(points) == 0 or (not links and min_z is None):
        return inner
    return ClearOfModel(
        inner,
        robot,
        jnp.asarray(points, jnp.float32),
        None if fixed else tail.inverse(),
        anchor if fixed else None,
        links,
        min_z,
    )
