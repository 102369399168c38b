"""Analytic first-hit distances of rays against capsules, oriented boxes and whole occluders.

Rays are ``origin + t * direction`` with ``direction`` a unit vector in the shapes' frame (metres). Each
function returns, per ray, the smallest ``t >= 0`` at which the ray is inside the shape: 0 when the
origin is already inside, ``inf`` when the ray never enters it. Batch axes of origins and directions
broadcast; the part axis of the shapes is reduced with a min.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import jaxlie
from jaxtyping import Array, Float

from nbvjax.geometry.primitives import Boxes, Capsules, Occluder, capsule_signed_distance

_INF = jnp.inf


def _sphere_entry(oc, d, r):
    """Entering root of |oc + t d| = r (d unit); inf if the line misses or the entry lies behind."""
    b = jnp.sum(oc * d, axis=-1)
    c = jnp.sum(oc * oc, axis=-1) - r * r
    disc = b * b - c
    t = -b - jnp.sqrt(jnp.maximum(disc, 0.0))
    return jnp.where((disc >= 0) & (t >= 0), t, _INF)


def ray_capsules(capsules: Capsules, origins: Float[Array, "*batch 3"], directions: Float[Array, "*batch 3"]) -> Float[Array, " *batch"]:
    """First-hit distance (m) of each ray to the union of ``capsules``; inf if none is hit."""
    o, d = jnp.broadcast_arrays(jnp.asarray(origins), jnp.asarray(directions))
    if capsules.count == 0:
        return jnp.full(o.shape[:-1], _INF, o.dtype)
    o, d = o[..., None, :], d[..., None, :]  # (*batch, 1, 3) against (k, 3)
    a, b, r = capsules.start, capsules.end, capsules.radius
    ba = b - a
    baba = jnp.maximum(jnp.sum(ba * ba, axis=-1), 1e-20)
    oa = o - a
    bard = jnp.sum(ba * d, axis=-1)
    baoa = jnp.sum(ba * oa, axis=-1)
    rdoa = jnp.sum(d * oa, axis=-1)
    oaoa = jnp.sum(oa * oa, axis=-1)
    # Infinite cylinder about the axis, entering root, accepted where the foot lies within the segment.
    qa = baba - bard * bard
    qb = baba * rdoa - baoa * bard
    qc = baba * oaoa - baoa * baoa - r * r * baba
    disc = qb * qb - qa * qc
    ok = (disc >= 0) & (qa > 1e-12 * baba)
    t_cyl = (-qb - jnp.sqrt(jnp.maximum(disc, 0.0))) / jnp.where(ok, qa, 1.0)
    y = baoa + t_cyl * bard
    t_cyl = jnp.where(ok & (t_cyl >= 0) & (y >= 0) & (y <= baba), t_cyl, _INF)
    t_a = _sphere_entry(oa, d, r)
    t_b = _sphere_entry(o - b, d, r)
    t = jnp.minimum(t_cyl, jnp.minimum(t_a, t_b))
    inside = capsule_signed_distance(capsules, o[..., 0, :])
    return jnp.where(inside <= 0, 0.0, jnp.min(t, axis=-1))


def ray_boxes(boxes: Boxes, origins: Float[Array, "*batch 3"], directions: Float[Array, "*batch 3"]) -> Float[Array, " *batch"]:
    """First-hit distance (m) of each ray to the union of oriented ``boxes``; inf if none is hit."""
    o, d = jnp.broadcast_arrays(jnp.asarray(origins), jnp.asarray(directions))
    if boxes.count == 0:
        return jnp.full(o.shape[:-1], _INF, o.dtype)
    T_box_frame = jaxlie.SE3.from_matrix(boxes.T_frame_box).inverse()
    R = T_box_frame.rotation().as_matrix()  # (k, 3, 3)
    flat_o, flat_d = o.reshape(-1, 3), d.reshape(-1, 3)
    lo = jax.vmap(lambda T: T @ flat_o, out_axes=1)(T_box_frame)  # (n, k, 3)
    ld = jnp.einsum("kij,nj->nki", R, flat_d)
    ld = jnp.where(jnp.abs(ld) < 1e-12, 1e-12, ld)
    h = boxes.half_extents
    t1 = (-h - lo) / ld
    t2 = (h - lo) / ld
    t_near = jnp.max(jnp.minimum(t1, t2), axis=-1)
    t_far = jnp.min(jnp.maximum(t1, t2), axis=-1)
    hit = (t_near <= t_far) & (t_far >= 0)
    t = jnp.where(hit, jnp.maximum(t_near, 0.0), _INF)
    return jnp.min(t, axis=-1).reshape(o.shape[:-1])


def ray_occluder(occluder: Occluder, origins: Float[Array, "*batch 3"], directions: Float[Array, "*batch 3"]) -> Float[Array, " *batch"]:
    """First-hit distance (m) of each ray to the occluder (capsules and boxes); inf if it is missed."""
    return jnp.minimum(ray_capsules(occluder.capsules, origins, directions), ray_boxes(occluder.boxes, origins, directions))


def occluder_is_empty(occluder: Occluder | None) -> bool:
    """True when there is no occluder or it has no parts (static)."""
    return occluder is None or (occluder.capsules.count == 0 and occluder.boxes.count == 0)


__all__ = ["occluder_is_empty", "ray_boxes", "ray_capsules", "ray_occluder"]
