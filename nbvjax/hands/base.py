"""The ``Hand`` interface: what the grasp planner, the occluder and the simulator need from a hand.

A hand is a grasp frame (``grasp_link``: z = the approach direction, out of the hand), F fingers, each with
one closing coordinate (its *opening*: the value of the finger's joint, radians for a revolute finger,
metres for a prismatic one) that runs from ``open_opening`` to ``closed_opening``, and collision geometry
sampled at points with radii: a static part (palm, knuckles) and the moving fingers, both in the grasp
frame. Closing runs against any signed distance field (metres, positive outside the object) in the frame
the grasp frame is placed in by (R, t). The occluder (``nbvjax.geometry.Occluder``) is the hand's exact
capsules and boxes at a full joint configuration, in the robot's root frame.

Implementations: :class:`~nbvjax.hands.barrett.BarrettHand` (three fingers, revolute) and
:class:`~nbvjax.hands.parallel.ParallelHand` (two prismatic jaws). :func:`approach` slides any open hand
in until contact (the planner's first step).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, runtime_checkable

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from nbvjax._checks import require
from nbvjax.geometry import Occluder
from nbvjax.grasps.closing import approach_until_contact, python_loop

__all__ = ["FieldFn", "Hand", "HandPoints", "approach", "check_search"]

FieldFn = Callable[[Array], Array]
"""A signed distance field: points (..., 3) in the caller's frame (m) -> distances (...) (m, positive outside)."""


class HandPoints(eqx.Module):
    """Sample points of a hand's collision geometry at one opening, in the grasp frame (metres).

    ``static`` (Ps, 3) with ``static_radius`` (Ps,): the part that does not move with the fingers (palm,
    knuckles); ``fingers`` (F, Pm, 3) with ``finger_radius`` (F, Pm): each finger's points (a finger with
    fewer primitives repeats a point, which changes no distance). A point touches a field where
    ``field(point) - radius <= 0``; box surfaces are sampled with radius 0, capsules along their axis with
    their radius.
    """

    static: Float[Array, "ps 3"]
    static_radius: Float[Array, " ps"]
    fingers: Float[Array, "f pm 3"]
    finger_radius: Float[Array, "f pm"]

    def all_points(self) -> tuple[Float[Array, "p 3"], Float[Array, " p"]]:
        """Static and finger points as one set ((Ps + F Pm, 3), (Ps + F Pm,)), grasp frame."""
        return (
            jnp.concatenate([self.static, self.fingers.reshape(-1, 3)]),
            jnp.concatenate([self.static_radius, self.finger_radius.reshape(-1)]),
        )


@runtime_checkable
class Hand(Protocol):
    """What the grasp planner, the occluder and the simulator need from a hand (any finger count F).

    Attributes:
        grasp_link: the grasp frame's link (z = approach; origin: the palm surface centre for the
            BarrettHand, the point midway between the fingertips for a parallel hand).
        finger_joints: (F,) the joint whose value is each finger's opening (metres or radians).
        open_opening, closed_opening: (F,) the openings fully open and fully closed (joint values).
    """

    grasp_link: str
    finger_joints: tuple[str, ...]

    @property
    def n_fingers(self) -> int:
        """F, the number of fingers."""
        ...

    @property
    def open_opening(self) -> Float[Array, " f"]: ...

    @property
    def closed_opening(self) -> Float[Array, " f"]: ...

    def points(self, opening: Float[Array, "*batch f"]) -> HandPoints:
        """The sampled geometry (grasp frame) with the fingers at ``opening`` (F,); batched openings
        (..., F) give ``fingers`` (..., F, Pm, 3) and the same static part."""
        ...

    def close(
        self,
        field_fn: FieldFn,
        R: Float[Array, "3 3"],
        t: Float[Array, " 3"],
        opening0: Float[Array, " f"] | None = None,
    ) -> tuple[Float[Array, " f"], Bool[Array, " f"]]:
        """Close the fingers from ``opening0`` (default ``open_opening``) with the grasp frame at rotation R
        and origin t in the frame of ``field_fn``; returns (opening at first contact (F,), touching (F,)).
        Pure jnp: jit-able, vmappable over (R, t)."""
        ...

    def set_opening(
        self, q: Float[Array, "*batch dof"], opening: Float[Array, "*batch f"]
    ) -> Float[Array, "*batch dof"]:
        """The robot configuration ``q`` with the hand's actuated joints set to ``opening`` (F,)."""
        ...

    def occluder(self, q: Float[Array, " dof"]) -> Occluder:
        """The hand links' capsules and boxes at configuration ``q`` (dof,), in the robot's root frame (m),
        for the fusion's hand carving and the renderer's occlusion."""
        ...


def check_search(field_fn, n_steps, n_bisect) -> None:
    """``field_fn`` must be callable, the scan and bisection counts a positive and a non-negative int (static
    loop counts); ValueError naming the argument otherwise."""
    require(callable(field_fn), f"field_fn must be a callable signed distance field, got {type(field_fn).__name__}")
    require(
        isinstance(n_steps, int) and n_steps >= 1 and isinstance(n_bisect, int) and n_bisect >= 0,
        f"n_steps must be a positive int and n_bisect a non-negative int, got {n_steps!r}, {n_bisect!r}",
    )


def approach(
    hand: Hand,
    field_fn: FieldFn,
    R: Float[Array, "3 3"],
    c: Float[Array, " 3"],
    s_max,
    n_steps: int = 64,
    n_bisect: int = 12,
    loop=python_loop,
) -> tuple[jax.Array, jax.Array]:
    """Slide the open ``hand`` (rotation R, grasp z = R[:, 2]) along the line ``c - s R[:, 2]`` from
    s = ``s_max`` (m) towards 0 until any of its points first touches ``field_fn`` (frame of c and R).

    Returns (s, ok) as :func:`nbvjax.grasps.closing.approach_until_contact`, which this calls with the
    hand's points at ``open_opening``: the largest free s before contact and whether the start was free
    and a contact was found."""
    check_search(field_fn, n_steps, n_bisect)
    pts, rad = hand.points(hand.open_opening).all_points()
    return approach_until_contact(field_fn, pts, rad, R, c, R[:, 2], s_max, n_steps, n_bisect, loop)
