"""Capsules and oriented boxes as batched pytrees with signed-distance functions.

Frames: every shape is expressed in one caller-chosen frame; ``transform_occluder`` moves a whole
occluder with a rigid transform. Units: metres. Sign: negative inside, positive outside.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
from jaxtyping import Array, Float

_BIG = 1e6  # metres; the distance reported for an occluder with no parts


class Capsules(eqx.Module):
    """K capsules: the points within ``radius`` of the segment ``start``–``end``."""

    start: Float[Array, "k 3"]
    end: Float[Array, "k 3"]
    radius: Float[Array, " k"]

    @classmethod
    def empty(cls) -> "Capsules":
        z = jnp.zeros((0, 3), jnp.float32)
        return cls(z, z, jnp.zeros((0,), jnp.float32))

    @property
    def count(self) -> int:
        return self.radius.shape[0]


class Boxes(eqx.Module):
    """K oriented boxes: ``T_frame_box`` places each box (centre at its origin) in the frame."""

    T_frame_box: Float[Array, "k 4 4"]
    half_extents: Float[Array, "k 3"]

    @classmethod
    def empty(cls) -> "Boxes":
        return cls(jnp.zeros((0, 4, 4), jnp.float32), jnp.zeros((0, 3), jnp.float32))

    @property
    def count(self) -> int:
        return self.half_extents.shape[0]


class Occluder(eqx.Module):
    """The union of capsules and boxes: the hand and arm model used for carving and occlusion."""

    capsules: Capsules
    boxes: Boxes

    @classmethod
    def from_parts(cls, capsules: Capsules | None = None, boxes: Boxes | None = None) -> "Occluder":
        return cls(
            capsules if capsules is not None else Capsules.empty(),
            boxes if boxes is not None else Boxes.empty(),
        )

    def signed_distance(self, points: Float[Array, "*batch 3"]) -> Float[Array, " *batch"]:
        """Signed distance (m) from ``points`` to the union of all parts."""
        return jnp.minimum(
            capsule_signed_distance(self.capsules, points),
            box_signed_distance(self.boxes, points),
        )


def capsule_signed_distance(capsules: Capsules, points: Float[Array, "*batch 3"]) -> Float[Array, " *batch"]:
    """Signed distance (m) from each point to the nearest of the capsules; +1e6 when there are none."""
    if capsules.count == 0:
        return jnp.full(points.shape[:-1], _BIG, points.dtype)
    p = points[..., None, :]  # (*batch, 1, 3)
    a, b = capsules.start, capsules.end
    ab = b - a
    denom = jnp.maximum(jnp.sum(ab * ab, axis=-1), 1e-12)
    t = jnp.clip(jnp.sum((p - a) * ab, axis=-1) / denom, 0.0, 1.0)
    closest = a + t[..., None] * ab
    dist = jnp.linalg.norm(p - closest, axis=-1) - capsules.radius
    return jnp.min(dist, axis=-1)


def box_signed_distance(boxes: Boxes, points: Float[Array, "*batch 3"]) -> Float[Array, " *batch"]:
    """Exact signed distance (m) from each point to the nearest oriented box; +1e6 when there are none."""
    if boxes.count == 0:
        return jnp.full(points.shape[:-1], _BIG, points.dtype)
    T_box_frame = jaxlie.SE3.from_matrix(boxes.T_frame_box).inverse()
    local = jax.vmap(lambda T: T @ points.reshape(-1, 3), out_axes=1)(T_box_frame)  # (n, k, 3)
    q = jnp.abs(local) - boxes.half_extents
    outside = jnp.linalg.norm(jnp.maximum(q, 0.0), axis=-1)
    inside = jnp.minimum(jnp.max(q, axis=-1), 0.0)
    dist = jnp.min(outside + inside, axis=-1)
    return dist.reshape(points.shape[:-1])


def transform_occluder(T_new_old: jaxlie.SE3, occluder: Occluder) -> Occluder:
    """Express ``occluder`` (given in frame *old*) in frame *new*."""
    caps = occluder.capsules
    moved_caps = Capsules(T_new_old @ caps.start, T_new_old @ caps.end, caps.radius)
    boxes = occluder.boxes
    moved_T = jnp.einsum("ij,kjl->kil", T_new_old.as_matrix(), boxes.T_frame_box)
    return Occluder(moved_caps, Boxes(moved_T, boxes.half_extents))
