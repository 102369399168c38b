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

from nbvjax.geometry.primitives import Boxes, Capsules, Occluder

_INF = jnp.inf


MIN_AXIS2 = 1e-10  # m^2: a capsule whose axis is shorter than 10 um is its end spheres (no cylinder part)


def _dot(u, v):
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def capsule_entry(start, axis, r2, o, d):
    """First-hit distance (m) of rays to one capsule per lane, written per coordinate.

    ``start`` and ``axis`` (end - start) are (x, y, z) tuples of arrays, ``r2`` the squared radius, ``o``
    and ``d`` (unit) the rays' origins and directions as (x, y, z) tuples; all broadcast together. 0 when
    the origin is inside, inf when the ray misses. The cylinder part exists only for an axis of
    ``MIN_AXIS2`` or more: for a shorter one (a sphere) the cylinder equations degenerate (every term
    scales with the squared length and underflows), and they would report a hit for every ray whose
    closest approach lies ahead.
    """
    oa = tuple(o[c] - start[c] for c in range(3))
    length2 = _dot(axis, axis)
    has_axis = length2 >= MIN_AXIS2
    baba = jnp.where(has_axis, length2, 1.0)
    bard, baoa, rdoa, oaoa = _dot(axis, d), _dot(axis, oa), _dot(d, oa), _dot(oa, oa)
    # Infinite cylinder about the axis, entering root, accepted where the foot lies within the segment.
    qa = baba - bard * bard
    qb = baba * rdoa - baoa * bard
    qc = baba * oaoa - baoa * baoa - r2 * baba
    disc = qb * qb - qa * qc
    ok = has_axis & (disc >= 0) & (qa > 1e-12 * baba)
    t_cyl = (-qb - jnp.sqrt(jnp.maximum(disc, 0.0))) / jnp.where(ok, qa, 1.0)
    y = baoa + t_cyl * bard
    t = jnp.where(ok & (t_cyl >= 0) & (y >= 0) & (y <= baba), t_cyl, _INF)
    # End spheres: entering root of |oc + t d| = r.
    for oc in (oa, tuple(oa[c] - axis[c] for c in range(3))):
        b, cc = _dot(oc, d), _dot(oc, oc) - r2
        disc_s = b * b - cc
        t_s = -b - jnp.sqrt(jnp.maximum(disc_s, 0.0))
        t = jnp.minimum(t, jnp.where((disc_s >= 0) & (t_s >= 0), t_s, _INF))
    # Origin inside: distance to the segment <= r.
    s = jnp.where(has_axis, jnp.clip(baoa / baba, 0.0, 1.0), 0.0)
    e2 = sum((oa[c] - s * axis[c]) ** 2 for c in range(3))
    return jnp.where(e2 <= r2, 0.0, t)


def ray_capsules(
    capsules: Capsules, origins: Float[Array, "*batch 3"], directions: Float[Array, "*batch 3"]
) -> Float[Array, " *batch"]:
    """First-hit distance (m) of each ray to the union of ``capsules``; inf if none is hit."""
    o, d = jnp.broadcast_arrays(jnp.asarray(origins), jnp.asarray(directions))
    if capsules.count == 0:
        return jnp.full(o.shape[:-1], _INF, o.dtype)
    a, b = capsules.start, capsules.end
    t = capsule_entry(
        tuple(a[:, c] for c in range(3)),
        tuple(b[:, c] - a[:, c] for c in range(3)),
        capsules.radius**2,
        tuple(o[..., c, None] for c in range(3)),
        tuple(d[..., c, None] for c in range(3)),
    )
    return jnp.min(t, axis=-1)


def ray_boxes(
    boxes: Boxes, origins: Float[Array, "*batch 3"], directions: Float[Array, "*batch 3"]
) -> Float[Array, " *batch"]:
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


def ray_occluder(
    occluder: Occluder, origins: Float[Array, "*batch 3"], directions: Float[Array, "*batch 3"]
) -> Float[Array, " *batch"]:
    """First-hit distance (m) of each ray to the occluder (capsules and boxes); inf if it is missed."""
    return jnp.minimum(
        ray_capsules(occluder.capsules, origins, directions), ray_boxes(occluder.boxes, origins, directions)
    )


def occluder_is_empty(occluder: Occluder | None) -> bool:
    """True when there is no occluder or it has no parts (static)."""
    return occluder is None or (occluder.capsules.count == 0 and occluder.boxes.count == 0)


__all__ = ["MIN_AXIS2", "capsule_entry", "occluder_is_empty", "ray_boxes", "ray_capsules", "ray_occluder"]
