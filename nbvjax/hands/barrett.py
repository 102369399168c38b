"""``BarrettHand``: the BH8-280 behind the ``Hand`` interface, a wrapper of :mod:`nbvjax.grasps.hand` and
:func:`nbvjax.grasps.closing.close_until_contact` that changes none of their numbers.

Frames and units: the grasp frame ``bhand_grasp`` (the palm surface centre, z = approach out of the palm,
fingers F1/F2 on its -y side, F3 on +y); metres, radians. A finger's opening is its proximal angle (rad):
0 open, ``BH_PROXIMAL_MAX`` (140 deg) closed; the distal links follow by the URDF mimic. The spread (rad,
0..pi) is the hand's preshape, fixed per ``BarrettHand`` (``with_spread`` gives another): the finger points
are tabulated for it once (:func:`~nbvjax.grasps.hand.hand_tables`) and interpolated between table angles.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from nbvjax._checks import require
from nbvjax.geometry import Occluder, manipulator_occluder
from nbvjax.grasps.closing import close_until_contact, python_loop
from nbvjax.grasps.hand import HAND_FRAME, HandModel, hand_model, hand_tables, interp_fingers, transform_points
from nbvjax.hands.base import FieldFn, HandPoints, check_search
from nbvjax.kinematics import Robot, set_joints
from nbvjax.robots import BH_PROXIMAL_MAX, BH_SPREAD_MAX, HAND_FINGER_JOINTS, HAND_LINKS

__all__ = ["BarrettHand"]


def _checked_spread(spread) -> float:
    spread = float(spread)
    require(
        np.isfinite(spread) and 0.0 <= spread <= BH_SPREAD_MAX + 1e-6, f"spread must be in [0, pi] rad, got {spread}"
    )
    return spread


class BarrettHand(eqx.Module):
    """The BarrettHand at one spread: ``model`` (:class:`~nbvjax.grasps.hand.HandModel`), ``table``
    (N_TABLE, 3, Pm, 3) finger points at the tabulated proximal angles and ``static`` (Ps, 3) palm and
    knuckle points, both in ``bhand_grasp``. Build with :meth:`create`."""

    model: HandModel
    table: jax.Array
    static: jax.Array
    spread: float = eqx.field(static=True)
    grasp_link: str = eqx.field(static=True, default=HAND_FRAME)
    finger_joints: tuple[str, ...] = eqx.field(static=True, default=HAND_FINGER_JOINTS[1:])
    hand_links: tuple[str, ...] = eqx.field(static=True, default=HAND_LINKS)

    @classmethod
    def create(cls, robot: Robot, spread: float = 0.0, samples_per_link: int = 8) -> BarrettHand:
        """The hand of the WAM + BarrettHand ``robot`` at ``spread`` (rad, 0..pi), its capsules sampled at
        ``samples_per_link`` points (as :func:`~nbvjax.grasps.closing.close_fingers`). Raises ValueError
        for another robot or a spread out of range."""
        spread = _checked_spread(spread)
        model = hand_model(robot, samples_per_link)
        table, static = hand_tables(model, jnp.float32(spread))
        return cls(model, table, static, spread)

    def with_spread(self, spread: float) -> BarrettHand:
        """The same hand at another spread (rad): new tables, the same samples."""
        spread = _checked_spread(spread)
        table, static = hand_tables(self.model, jnp.float32(spread))
        return BarrettHand(self.model, table, static, spread)

    @property
    def n_fingers(self) -> int:
        return 3

    @property
    def open_opening(self) -> Float[Array, " 3"]:
        """(3,) proximal angles open: 0 rad."""
        return jnp.zeros(3, jnp.float32)

    @property
    def closed_opening(self) -> Float[Array, " 3"]:
        """(3,) proximal angles closed: ``BH_PROXIMAL_MAX`` rad."""
        return jnp.full(3, BH_PROXIMAL_MAX, jnp.float32)

    def _radius(self) -> Float[Array, "3 pm"]:
        return self.model.moving_radius.reshape(3, -1)

    def points(self, opening: Float[Array, "*batch 3"]) -> HandPoints:
        """Palm, knuckle and finger points in ``bhand_grasp`` with the proximal angles ``opening`` (..., 3)
        (rad; interpolated in the table as the planner does)."""
        return HandPoints(self.static, self.model.static_radius, interp_fingers(self.table, opening), self._radius())

    def close(
        self,
        field_fn: FieldFn,
        R: Float[Array, "3 3"],
        t: Float[Array, " 3"],
        opening0: Float[Array, " 3"] | None = None,
        n_steps: int = 48,
        n_bisect: int = 12,
        loop=python_loop,
    ) -> tuple[Float[Array, " 3"], Bool[Array, " 3"]]:
        """Close each finger until it first touches ``field_fn`` (bhand_grasp at rotation R, origin t in the
        field's frame): :func:`~nbvjax.grasps.closing.close_until_contact` over ``n_steps + 1`` angles and
        ``n_bisect`` bisections. Returns (proximal angles (3,) rad, touched (3,)); a finger touching nothing
        ends at ``BH_PROXIMAL_MAX``, one touching at the start stays there.

        ``opening0`` None: from 0, exactly :func:`~nbvjax.grasps.closing.close_fingers`' search (bit for
        bit); (3,) angles: each finger scans from its start to the limit (its closing fraction in [0, 1]
        takes the place of the angle)."""
        check_search(field_fn, n_steps, n_bisect)
        radius = self._radius()
        if opening0 is None:
            pts_fn = lambda ang: transform_points(R, t, interp_fingers(self.table, ang))
            return close_until_contact(field_fn, pts_fn, radius, float(BH_PROXIMAL_MAX), n_steps, n_bisect, loop)
        a0 = jnp.asarray(opening0, jnp.float32)
        require(a0.shape == (3,), f"opening0 must have shape (3,) (proximal angles, rad), got {a0.shape}")
        span = BH_PROXIMAL_MAX - a0
        frac_pts = lambda u: transform_points(R, t, interp_fingers(self.table, a0 + u * span))
        u, touched = close_until_contact(field_fn, frac_pts, radius, 1.0, n_steps, n_bisect, loop)
        return a0 + u * span, touched

    def set_opening(
        self, q: Float[Array, "*batch dof"], opening: Float[Array, "*batch 3"]
    ) -> Float[Array, "*batch dof"]:
        """``q`` with the spread (this hand's) and the three proximal angles ``opening`` (rad) set."""
        opening = jnp.asarray(opening, jnp.float32)
        spread = jnp.full(opening.shape[:-1] + (1,), self.spread, jnp.float32)
        return set_joints(self.model.robot, q, HAND_FINGER_JOINTS, jnp.concatenate([spread, opening], axis=-1))

    def occluder(self, q: Float[Array, " dof"]) -> Occluder:
        """The palm and finger links' (``HAND_LINKS``) capsules and boxes at ``q`` (dof,), root frame (m)."""
        return manipulator_occluder(self.model.robot, q, self.hand_links)
