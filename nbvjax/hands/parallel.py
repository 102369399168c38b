"""``ParallelHand``: a two-jaw parallel gripper (the Franka Hand) behind the ``Hand`` interface.

The closing model: the jaws are coupled. Both move together at one closing fraction u (0 open, 1 closed;
each jaw's joint runs linearly from its open to its closed value, i.e. equal gaps for the Franka Hand,
whose right finger mimics the left), and the first contact of *either* jaw stops both. That is the real
Franka Hand against an object that does not move: one motor drives both jaws through a rack, and a grasp
stops when the gripped width is reached. An object off the centre line is touched by one jaw only
(``touched`` then says which); a real gripper would push it towards the centre, which the planner does
not assume (it treats a one-jaw contact as a grasp that does not hold). Two independently actuated
prismatic finger joints are closed the same way (one command for both), so this model also covers URDFs
without the mimic.

Search: a scan of u over ``n_steps + 1`` values, then ``n_bisect`` bisections between the last free and the
first touching value (:func:`nbvjax.grasps.closing.close_until_contact` with the two jaws' points as one
"finger"), so the returned opening touches and is within stroke / (n_steps 2**n_bisect) of the first
contact. Pure jnp: jit-able, vmappable over (R, t). Since the jaws translate, their points at u are the
open points plus u times each jaw's travel (exact; no forward kinematics in the loop).

Frames: the grasp frame ``grasp_link`` (``panda_grasp``: midway between the fingertips, z = approach; the
left jaw opens along +y and closes along -y, the right jaw the reverse); metres.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from nbvjax._checks import require
from nbvjax.geometry import Occluder, manipulator_occluder
from nbvjax.grasps.closing import close_until_contact, python_loop
from nbvjax.grasps.hand import transform_points
from nbvjax.hands.base import FieldFn, HandPoints, check_search
from nbvjax.hands.jaws import HandError, jaw_geometry
from nbvjax.kinematics import Robot, set_joints
from nbvjax.robots.spec import RobotSpec, RobotSpecError

__all__ = ["CENTRING_STEPS", "CONTACT_TOL", "MAX_CENTRING_GAP", "ParallelHand"]

CONTACT_TOL = 1e-4
"""m: a jaw whose points come within this of the surface at the stopping opening counts as touching."""

CENTRING_STEPS = 3
"""How many times :meth:`ParallelHand.close_centred` moves the wrist along the jaws' axis at most."""

MAX_CENTRING_GAP = 0.1
"""m: a free jaw farther than this from the surface is not centred towards (nothing between the jaws)."""


def _f32(x) -> jax.Array:
    return jnp.asarray(x, jnp.float32)


class ParallelHand(eqx.Module):
    """Two coupled prismatic jaws (see the module docstring); build with :meth:`from_robot` or :meth:`from_spec`.

    Arrays (grasp frame, float32): ``open_values`` / ``closed_values`` (2,) each jaw's joint value open
    and closed (m); ``jaw_points`` (2, Pm, 3) and ``jaw_radius`` (2, Pm) the jaws' samples open;
    ``travel`` (2, 3) each jaw's displacement from open to closed; ``static_points`` (Ps, 3) and
    ``static_radius`` (Ps,) the hand body; ``source_open`` / ``source_closed`` (2,) the actuated joints'
    values open and closed (the q entries :meth:`set_opening` writes).
    """

    robot: Robot
    open_values: jax.Array
    closed_values: jax.Array
    source_open: jax.Array
    source_closed: jax.Array
    jaw_points: jax.Array
    jaw_radius: jax.Array
    travel: jax.Array
    static_points: jax.Array
    static_radius: jax.Array
    grasp_link: str = eqx.field(static=True)
    finger_joints: tuple[str, ...] = eqx.field(static=True)
    source_joints: tuple[str, ...] = eqx.field(static=True)
    hand_links: tuple[str, ...] = eqx.field(static=True)

    @classmethod
    def from_robot(
        cls,
        robot: Robot,
        grasp_link: str,
        finger_joints,
        hand_links=None,
        samples_per_capsule: int = 8,
        box_spacing: float = 0.004,
    ) -> ParallelHand:
        """The gripper of ``robot`` with grasp frame ``grasp_link`` and the two prismatic ``finger_joints``
        (mimic joints allowed); ``hand_links`` the hand's links (None: the jaws and their parent links).
        Raises :class:`~nbvjax.hands.jaws.HandError` (a ValueError naming the key) for a hand that cannot
        close."""
        if not isinstance(robot, Robot):
            raise ValueError(f"robot must be an nbvjax.kinematics.Robot, got {type(robot).__name__}")
        require(
            isinstance(samples_per_capsule, int) and samples_per_capsule >= 2,
            f"samples_per_capsule must be an int >= 2, got {samples_per_capsule!r}",
        )
        require(
            isinstance(box_spacing, float | int) and 0 < box_spacing < 1,
            f"box_spacing must be in (0, 1) m, got {box_spacing!r}",
        )
        g = jaw_geometry(robot, grasp_link, finger_joints, hand_links, samples_per_capsule, box_spacing)
        links = g.static_links + tuple(l for ls in g.links for l in ls)
        return cls(
            robot,
            _f32(g.open),
            _f32(g.closed),
            _f32(g.source_open),
            _f32(g.source_closed),
            _f32(g.points_open),
            _f32(g.radius),
            _f32(g.travel),
            _f32(g.static_points),
            _f32(g.static_radius),
            grasp_link,
            g.joints,
            g.sources,
            links,
        )

    @classmethod
    def from_spec(cls, spec: RobotSpec, robot: Robot | None = None, **sampling) -> ParallelHand:
        """The gripper a ``RobotSpec`` with ``hand = "parallel"`` names (its ``grasp_link``, ``finger_joints``
        and ``hand_links``); ``robot`` defaults to ``spec.load_robot()``. A hand that cannot close raises
        ``RobotSpecError`` naming the key and the spec file."""
        if spec.hand != "parallel":
            raise RobotSpecError(spec.source, "hand", f"is {spec.hand!r}; a ParallelHand needs hand = 'parallel'")
        try:
            return cls.from_robot(
                spec.load_robot() if robot is None else robot,
                spec.grasp_link,
                spec.finger_joints,
                spec.hand_links,
                **sampling,
            )
        except HandError as e:
            raise RobotSpecError(spec.source, e.key, e.detail) from e

    @property
    def n_fingers(self) -> int:
        return 2

    @property
    def open_opening(self) -> Float[Array, " 2"]:
        """(2,) jaw joint values open (m; 0.04 each for the Franka Hand)."""
        return self.open_values

    @property
    def closed_opening(self) -> Float[Array, " 2"]:
        """(2,) jaw joint values closed (m; 0 for the Franka Hand)."""
        return self.closed_values

    @property
    def closing_directions(self) -> Float[Array, "2 3"]:
        """(2, 3) unit direction each jaw moves while closing, grasp frame (opposite for a parallel gripper)."""
        return self.travel / jnp.linalg.norm(self.travel, axis=-1, keepdims=True)

    def fraction(self, opening: Float[Array, "*batch 2"]) -> Float[Array, " *batch"]:
        """The closing fraction u of jaw ``opening`` (..., 2) (m): the more open jaw's, clipped to [0, 1]."""
        u = (self.open_values - jnp.asarray(opening, jnp.float32)) / (self.open_values - self.closed_values)
        return jnp.clip(jnp.min(u, axis=-1), 0.0, 1.0)

    def opening_at(self, u: Float[Array, " *batch"]) -> Float[Array, "*batch 2"]:
        """Jaw joint values (..., 2) (m) at closing fraction u (...)."""
        u = jnp.asarray(u, jnp.float32)[..., None]
        return self.open_values + u * (self.closed_values - self.open_values)

    def jaws_at(self, u: Float[Array, " *batch"]) -> Float[Array, "*batch 2 pm 3"]:
        """The jaws' sample points (..., 2, Pm, 3), grasp frame, at closing fraction u (...)."""
        u = jnp.asarray(u, jnp.float32)[..., None, None, None]
        return self.jaw_points + u * self.travel[:, None, :]

    def points(self, opening: Float[Array, "*batch 2"]) -> HandPoints:
        """Hand body and jaw points in the grasp frame with the jaws at ``opening`` (..., 2) (m, coupled:
        both at the more open jaw's fraction)."""
        return HandPoints(self.static_points, self.static_radius, self.jaws_at(self.fraction(opening)), self.jaw_radius)

    def close(
        self,
        field_fn: FieldFn,
        R: Float[Array, "3 3"],
        t: Float[Array, " 3"],
        opening0: Float[Array, " 2"] | None = None,
        n_steps: int = 32,
        n_bisect: int = 12,
        loop=python_loop,
        contact_tol: float = CONTACT_TOL,
    ) -> tuple[Float[Array, " 2"], Bool[Array, " 2"]]:
        """Close both jaws from ``opening0`` (default open) until either first touches ``field_fn`` (the
        grasp frame at rotation R, origin t in the field's frame; m, positive outside).

        Returns (opening (2,) jaw joint values at the first contact, m; touched (2,)): a jaw touches when its
        points come within ``contact_tol`` of the surface there. The opening is on the touching side of the
        bisection bracket (first contact within the stroke / (n_steps 2**n_bisect)); nothing touched: fully
        closed, both False. A hand already in the object at the start (an object wider than the opening, or
        a jaw inside it) stays at ``opening0`` with both False: it could not have got there, so it touches
        nothing it could hold."""
        check_search(field_fn, n_steps, n_bisect)
        if opening0 is not None:
            require(
                jnp.shape(opening0) == (2,), f"opening0 must have shape (2,) (jaw values, m), got {jnp.shape(opening0)}"
            )
        u0 = jnp.zeros((), jnp.float32) if opening0 is None else self.fraction(opening0)
        radius = self.jaw_radius.reshape(1, -1)

        def pts_fn(v):  # v (..., 1): the fraction of the way from u0 to closed
            u = u0 + v[..., 0] * (1.0 - u0)
            p = self.jaws_at(u)
            return transform_points(R, t, p.reshape(p.shape[:-3] + (1, -1, 3)))

        v, hit = close_until_contact(field_fn, pts_fn, radius, 1.0, n_steps, n_bisect, loop)
        u = u0 + v[0] * (1.0 - u0)
        clearance = lambda uu: jnp.min(field_fn(transform_points(R, t, self.jaws_at(uu))) - self.jaw_radius, axis=-1)
        free_start = jnp.min(clearance(u0)) > 0
        return self.opening_at(u), hit[0] & free_start & (clearance(u) <= contact_tol)

    def close_centred(
        self,
        field_fn: FieldFn,
        R: Float[Array, "3 3"],
        t: Float[Array, " 3"],
        n_centre: int = CENTRING_STEPS,
        n_steps: int = 32,
        n_bisect: int = 12,
        loop=python_loop,
    ) -> tuple[Float[Array, " 3"], Float[Array, " 2"], Bool[Array, " 2"]]:
        """Close the jaws (:meth:`close`) with the grasp frame at (R, t) and, while one jaw alone touches,
        move the hand along the closing direction towards it by half the other jaw's gap (its clearance to
        the surface: the coupled jaws then meet both faces) and close again from open, at most
        ``n_centre`` times: the wrist complying along the jaws' axis (as a Franka arm under impedance
        control does), the object standing still. A gap that is not finite, not positive or over
        ``MAX_CENTRING_GAP`` stops the centring. Pure jnp with masked steps (no early exit): jit-able and
        vmappable (``loop=jax_loop``), and eager on a host field. Returns (t (3,) the grasp frame's origin
        after the wrist complied, opening (2,) m, touched (2,) bool)."""
        dirs = self.closing_directions @ jnp.asarray(R, jnp.float32).T  # (2, 3), the field's frame
        t = jnp.asarray(t, jnp.float32)
        opening, touched = self.close(field_fn, R, t, n_steps=n_steps, n_bisect=n_bisect, loop=loop)
        for _ in range(n_centre):
            free = jnp.argmin(touched.astype(jnp.int32))  # the jaw that does not touch (when one does)
            jaws = transform_points(R, t, self.jaws_at(self.fraction(opening)))  # (2, Pm, 3)
            gap = jnp.min(field_fn(jaws[free]) - self.jaw_radius[free])
            move = (jnp.sum(touched) == 1) & jnp.isfinite(gap) & (gap > 0) & (gap <= MAX_CENTRING_GAP)
            t_next = t - jnp.where(move, 0.5 * gap, 0.0) * dirs[1 - free]
            opening_next, touched_next = self.close(field_fn, R, t_next, n_steps=n_steps, n_bisect=n_bisect, loop=loop)
            t = t_next
            opening = jnp.where(move, opening_next, opening)
            touched = jnp.where(move, touched_next, touched)
        return t, opening, touched

    def set_opening(
        self, q: Float[Array, "*batch dof"], opening: Float[Array, "*batch 2"]
    ) -> Float[Array, "*batch dof"]:
        """``q`` with the jaws' actuated joints at ``opening`` (..., 2) (m; coupled at the more open jaw's
        fraction; a mimic pair sets its one source joint)."""
        u = self.fraction(opening)[..., None]
        values = self.source_open + u * (self.source_closed - self.source_open)  # (..., 2)
        names = tuple(dict.fromkeys(self.source_joints))
        if len(names) == 1:
            values = values[..., :1]
        return set_joints(self.robot, q, names, values)

    def occluder(self, q: Float[Array, " dof"]) -> Occluder:
        """The hand body's and jaws' capsules and boxes at ``q`` (dof,), root frame (m)."""
        return manipulator_occluder(self.robot, q, self.hand_links)
