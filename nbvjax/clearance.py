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

__all__ = [
    "PATH_SAMPLES",
    "SHELL_GROUPS",
    "SHELL_POINTS",
    "ClearOfModel",
    "ModelClearance",
    "clear_of_model",
    "compact_order",
    "model_shell_points",
]

SHELL_POINTS = 1024
"""How many points of the model's shell the clearance check tests (a fixed count: one compiled shape)."""

SHELL_GROUPS = 32
"""The groups of neighbouring shell points whose bounding spheres are tested first (``ClearOfModel``)."""

SPARSE_FRACTION = 0.125
"""The share of (configuration, group) pairs one pass of the point-by-point test takes (as many passes run
as the pairs near a link need: ``ClearOfModel.clear_along``)."""

BOUND_MARGIN = 1e-4
"""m added to each group's bounding radius, well above float32 rounding at a metre."""

PATH_SAMPLES = 8
"""Configurations checked along each candidate's move, at fractions 1/8, 2/8, ..., 1 of the straight
joint-space path from the current joints (the path the arm takes: ``nbvjax.sim.trajectory.joint_path``)."""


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
    docstring): ``inner``'s feasible candidates whose joints keep every point of ``points`` (P, 3, object
    frame) outside the capsules and boxes of ``links`` and, with ``min_z``, above that height (root z, m),
    at ``PATH_SAMPLES`` configurations along the straight joint path from the current joints to the
    candidate's IK joints. The object's root pose at joints q is ``T_root_link(q) . T_link_obj`` (a held
    object: ``link`` the hand link, ``T_link_obj`` its grasp T_hand_obj) or the fixed ``T_root_obj`` (an
    object standing still). Returns (feasible (N,), cost (N,) s, q (N, dof)).

    The test is exact and bounded first (:meth:`clear_along`): consecutive runs of ``points`` form
    ``SHELL_GROUPS`` groups (``clear_of_model`` orders the points so that each group is compact), and a
    group whose bounding sphere lies outside every link (the links' signed distance at its centre exceeds
    its radius: the distance is 1-Lipschitz) and above the floor holds no point inside them. Only the
    groups left are tested point by point, at the feasible candidates' configurations alone."""

    inner: Callable
    robot: Robot
    points: Float[Array, "p 3"]
    T_link_obj: jaxlie.SE3 | None
    T_root_obj: jaxlie.SE3 | None
    links: tuple[str, ...] = eqx.field(static=True)
    link: str | None = eqx.field(static=True, default=None)
    min_z: float | None = eqx.field(static=True, default=None)

    def __call__(self, T_root_target: jaxlie.SE3, q0):
        feasible, cost, q = self.inner(T_root_target, q0)
        fractions = jnp.arange(1, PATH_SAMPLES + 1, dtype=jnp.float32) / PATH_SAMPLES
        path = q0 + fractions[None, :, None] * (q - q0)[:, None, :]  # (N, S, dof)
        needed = jnp.repeat(feasible, PATH_SAMPLES)
        clear = self.clear_along(path.reshape(-1, q.shape[-1]), needed)
        return feasible & jnp.all(clear.reshape(path.shape[:2]), axis=1), cost, q

    def clear_at(self, q):
        """Whether the robot at joints q (dof,) keeps clear of the model (a bool scalar)."""
        occluder, T_root_obj = self._posed(q)
        return self._clear_of(occluder, T_root_obj, self.points)

    def clear_along(self, qs, needed):
        """:meth:`clear_at` for each configuration of ``qs`` (C, dof) where ``needed`` (C,) (True
        elsewhere): only the groups whose bounding spheres may reach a link or the floor are tested point by
        point, ``SPARSE_FRACTION`` of all (configuration, group) pairs at a time."""
        groups = _grouped(self.points)  # (G, M, 3)
        centres = jnp.mean(groups, axis=1)
        radii = jnp.max(jnp.linalg.norm(groups - centres[:, None], axis=-1), axis=1) + BOUND_MARGIN
        posed = jax.vmap(self._posed)(qs)  # (occluder, T_root_obj), each batched over the configurations

        def near(occluder, T_root_obj):
            c = T_root_obj.apply(centres)
            out = occluder.signed_distance(c) <= radii
            return out if self.min_z is None else out | (c[:, 2] - radii <= self.min_z)

        maybe = jax.vmap(near)(*posed) & needed[:, None]  # (C, G)
        budget = max(1, int(maybe.size * SPARSE_FRACTION))

        def pair_clear(c, g):
            occluder, T_root_obj = jax.tree_util.tree_map(lambda leaf: leaf[c], posed)
            return self._clear_of(occluder, T_root_obj, groups[g])

        def test_next(carry):
            left, clear = carry
            ci, gi = jnp.nonzero(left, size=budget, fill_value=0)
            ok = jax.vmap(pair_clear)(ci, gi)
            # A padded pair repeats pair (0, 0), whose own answer it writes again.
            return left.at[ci, gi].set(False), clear.at[ci].min(ok.astype(jnp.int32))

        init = (maybe, jnp.ones(qs.shape[0], jnp.int32))
        _, clear = jax.lax.while_loop(lambda carry: jnp.any(carry[0]), test_next, init)
        return clear.astype(bool)

    def _posed(self, q):
        """The links' occluder (root frame) and the object's root pose at joints q (dof,)."""
        from nbvjax.geometry.manipulator import manipulator_occluder
        from nbvjax.kinematics import forward_kinematics

        if self.T_root_obj is not None:
            T_root_obj = self.T_root_obj
        else:
            assert self.T_link_obj is not None and self.link is not None  # clear_of_model gives both
            T_link = forward_kinematics(self.robot, q)[self.robot.link_index(self.link)]
            T_root_obj = jaxlie.SE3.from_matrix(T_link) @ self.T_link_obj
        return manipulator_occluder(self.robot, q, self.links), T_root_obj

    def _clear_of(self, occluder, T_root_obj: jaxlie.SE3, points):
        """Whether every point of ``points`` (M, 3, object frame) lies outside ``occluder`` and above the
        floor."""
        world = T_root_obj.apply(points)
        ok = jnp.min(occluder.signed_distance(world)) > 0.0
        return ok if self.min_z is None else ok & (jnp.min(world[:, 2]) > self.min_z)


def _grouped(points):
    """``points`` (P, 3) as ``SHELL_GROUPS`` runs of consecutive points (G, M, 3), the last point repeated
    to fill the last runs (a repeated point changes no minimum)."""
    groups = min(SHELL_GROUPS, points.shape[0])
    size = -(-points.shape[0] // groups)
    padded = jnp.concatenate([points, jnp.broadcast_to(points[-1], (groups * size - points.shape[0], 3))])
    return padded.reshape(groups, size, 3)


def compact_order(points: np.ndarray, groups: int = SHELL_GROUPS) -> np.ndarray:
    """An order of ``points`` (P, 3) in which runs of about P / ``groups`` consecutive points are compact:
    median splits along the widest axis, ``groups`` leaves (a power of two). Returns indices (P,)."""
    order = np.arange(len(points))
    parts = [order]
    while len(parts) < groups and max(len(part) for part in parts) > 1:
        split = []
        for part in parts:
            extent = np.ptp(points[part], axis=0) if len(part) else np.zeros(3)
            ranked = part[np.argsort(points[part, int(np.argmax(extent))], kind="stable")]
            half = -(-len(ranked) // 2)
            split += [ranked[:half], ranked[half:]]
        parts = split
    return np.concatenate(parts)


def clear_of_model(
    inner, robot: Robot, clearance: ModelClearance, anchor: jaxlie.SE3, tail: jaxlie.SE3, fixed: bool, link: str
):
    """``inner`` wrapped in :class:`ClearOfModel` for a ``nbvjax.reach.Reach``'s ``anchor``, ``tail`` and
    ``fixed_object`` (``fixed``), ``link`` the hand link holding the object (unused when ``fixed``), or
    ``inner`` itself when ``clearance`` has no points, or neither links nor a floor. Raises ValueError for
    points that are not (P, 3) finite, a floor that is not finite or links the robot does not have."""
    points = as_float_array(clearance.points, "clearance.points", (-1, 3))
    require(bool(np.all(np.isfinite(points))), "clearance.points must be finite")
    links = tuple(clearance.links)
    for name in (*links, link):
        robot.link_index(name)  # ValueError naming the known links
    min_z = None if clearance.min_z is None else float(clearance.min_z)
    require(min_z is None or np.isfinite(min_z), f"clearance.min_z must be finite or None, got {min_z}")
    if len(points) == 0 or (not links and min_z is None):
        return inner
    return ClearOfModel(
        inner,
        robot,
        jnp.asarray(points[compact_order(points)], jnp.float32),
        None if fixed else tail.inverse(),
        anchor if fixed else None,
        links,
        None if fixed else link,
        min_z,
    )
