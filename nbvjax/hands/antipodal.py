"""Antipodal check of a two-jaw grasp: both jaws touch and each jaw's push lies inside its friction cone.

A parallel jaw pushes along its closing direction d_i (the pad's inward normal). With Coulomb friction
``mu`` the contact can transmit that push when the angle between d_i and the surface's inward normal -n_i
is at most atan(mu): ``dot(d_i, -n_i) >= 1 / sqrt(1 + mu**2)``. Two contacts with opposite pushes that
both satisfy it are the antipodal grasp of Nguyen ("Constructing force-closure grasps"), the check
parallel-jaw planners use (Nguyen, IJRR 1988). ``mu = 0.5`` is a choice, not a measured value: the
friction the grasp planner's Ferrari-Canny quality assumes by default (``nbvjax.grasps.candidate_grasps``).

Normals are the field's central-difference gradient (:func:`nbvjax.grasps.evaluation.finite_normal`, outward);
contacts are each jaw's closest sample point moved onto the surface. Frames: the field's frame (the grasp
frame placed by R, t); metres.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from nbvjax.grasps.evaluation import finite_normal
from nbvjax.grasps.hand import transform_points
from nbvjax.hands.base import FieldFn
from nbvjax.hands.parallel import ParallelHand

__all__ = ["MU", "AntipodalCheck", "antipodal_check", "friction_cone_cos"]

MU = 0.5
"""Coulomb friction coefficient of the check (a choice; see the module docstring)."""


class AntipodalCheck(eqx.Module):
    """The check's result, field frame: ``ok`` (both jaws touch and both cones hold); ``contacts`` (2, 3)
    m and outward unit ``normals`` (2, 3); ``cos_angle`` (2,) dot(d_i, -n_i) per jaw; ``in_cone`` (2,)."""

    ok: Bool[Array, ""]
    contacts: Float[Array, "2 3"]
    normals: Float[Array, "2 3"]
    cos_angle: Float[Array, " 2"]
    in_cone: Bool[Array, " 2"]


def friction_cone_cos(mu: float) -> float:
    """cos(atan(mu)) = 1 / sqrt(1 + mu^2): the smallest dot(push, -normal) inside the friction cone."""
    if not (math.isfinite(mu) and mu >= 0):
        raise ValueError(f"mu must be a finite friction coefficient >= 0, got {mu!r}")
    return 1.0 / math.sqrt(1.0 + mu * mu)


def antipodal_check(
    hand: ParallelHand,
    field_fn: FieldFn,
    R: Float[Array, "3 3"],
    t: Float[Array, " 3"],
    opening: Float[Array, " 2"],
    touched: Bool[Array, " 2"],
    mu: float = MU,
    h_normal: float = 1e-3,
) -> AntipodalCheck:
    """Check the grasp ``hand.close`` returned (``opening``, ``touched``) with the grasp frame at (R, t) in
    the frame of ``field_fn`` (m, positive outside). ``h_normal`` (m): the gradient's step. Pure jnp
    (jit-able once ``mu`` is fixed)."""
    cos_min = friction_cone_cos(mu)
    jaws = transform_points(R, t, hand.jaws_at(hand.fraction(opening)))  # (2, Pm, 3)
    d = field_fn(jaws) - hand.jaw_radius
    k = jnp.argmin(d, axis=-1)
    p = jnp.take_along_axis(jaws, k[:, None, None], axis=1)[:, 0]  # (2, 3)
    n = finite_normal(field_fn, p, jnp.float32(h_normal))
    contacts = p - n * field_fn(p)[:, None]
    push = hand.closing_directions @ jnp.asarray(R, jnp.float32).T  # (2, 3), field frame
    cos_angle = jnp.sum(push * -n, axis=-1)
    in_cone = cos_angle >= cos_min
    ok = jnp.all(touched) & jnp.all(in_cone)
    return AntipodalCheck(ok, contacts, n, cos_angle, in_cone)
