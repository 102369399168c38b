"""Capsules and oriented boxes as batched pytrees with signed-distance functions.

Frames: every shape is expressed in one caller-chosen frame; ``transform_occluder`` moves a whole
occluder with a rigid transform. Units: metres. Sign: negative inside, positive outside.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import jaxlie
import numpy as np
from jaxtyping import Array, Float

_BIG = 1e6  # metres; the distance reported for an occluder with no parts
_UNROLL = 48  # up to this many capsules, distances are unrolled into one fused pass


class Capsules(eqx.Module):
    """K capsules: the points within ``radius`` of the segment ``start``–``end``."""

    start: Float[Array, "k 3"]
    end: Float[Array, "k 3"]
    radius: Float[Array, " k"]

    @classmethod
    def empty(cls) -> Capsules:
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
    def empty(cls) -> Boxes:
        return cls(jnp.zeros((0, 4, 4), jnp.float32), jnp.zeros((0, 3), jnp.float32))

    @property
    def count(self) -> int:
        return self.half_extents.shape[0]


class Occluder(eqx.Module):
    """The union of capsules and boxes: the hand and arm model used for carving and occlusion."""

    capsules: Capsules
    boxes: Boxes

    @classmethod
    def from_parts(cls, capsules: Capsules | None = None, boxes: Boxes | None = None) -> Occluder:
        return cls(
            capsules if capsules is not None else Capsules.empty(),
            boxes if boxes is not None else Boxes.empty(),
        )

    def signed_distance(self, points: Float[Array | np.ndarray, "*batch 3"]) -> Float[Array, " *batch"]:
        """Signed distance (m) from ``points`` to the union of all parts."""
        return jnp.minimum(
            capsule_signed_distance(self.capsules, points),
            box_signed_distance(self.boxes, points),
        )


def _components(points):
    """x, y, z of ``points`` (*batch, 3), each (*batch, 1) to broadcast against K shapes."""
    return tuple(points[..., c, None] for c in range(3))


def capsule_signed_distance(
    capsules: Capsules, points: Float[Array | np.ndarray, "*batch 3"]
) -> Float[Array, " *batch"]:
    """Signed distance (m) from each point to the nearest of the capsules; +1e6 when there are none.

    Written per coordinate (no trailing axis of 3), which XLA vectorises far better.
    """
    if capsules.count == 0:
        return jnp.full(points.shape[:-1], _BIG, points.dtype)
    if capsules.count <= _UNROLL:
        # A running minimum over the (few) capsules: XLA fuses the whole chain into one pass.
        px, py, pz = (points[..., c] for c in range(3))
        index = lambda a, i: a[i]
    else:
        px, py, pz = _components(points)
        index = lambda a, i: a
    best = None
    for i in range(capsules.count if capsules.count <= _UNROLL else 1):
        ax, ay, az = (index(capsules.start[:, c], i) for c in range(3))
        ux, uy, uz = (index(capsules.end[:, c] - capsules.start[:, c], i) for c in range(3))
        inv_len2 = 1.0 / jnp.maximum(ux * ux + uy * uy + uz * uz, 1e-12)
        dx, dy, dz = px - ax, py - ay, pz - az
        t = jnp.clip((dx * ux + dy * uy + dz * uz) * inv_len2, 0.0, 1.0)
        ex, ey, ez = dx - t * ux, dy - t * uy, dz - t * uz
        d = jnp.sqrt(ex * ex + ey * ey + ez * ez) - index(capsules.radius, i)
        best = d if best is None else jnp.minimum(best, d)
    assert best is not None  # the loop ran at least once: count > 0
    return best if capsules.count <= _UNROLL else jnp.min(best, axis=-1)


def box_signed_distance(boxes: Boxes, points: Float[Array | np.ndarray, "*batch 3"]) -> Float[Array, " *batch"]:
    """Exact signed distance (m) from each point to the nearest oriented box; +1e6 when there are none."""
    if boxes.count == 0:
        return jnp.full(points.shape[:-1], _BIG, points.dtype)
    px, py, pz = _components(points)
    R = boxes.T_frame_box[:, :3, :3]
    t = boxes.T_frame_box[:, :3, 3]
    dx, dy, dz = px - t[:, 0], py - t[:, 1], pz - t[:, 2]
    # Box-frame coordinates: R^T (p - t), then the distance to the box of those half extents.
    q = [jnp.abs(dx * R[:, 0, c] + dy * R[:, 1, c] + dz * R[:, 2, c]) - boxes.half_extents[:, c] for c in range(3)]
    outside = jnp.sqrt(sum(jnp.maximum(qc, 0.0) ** 2 for qc in q))
    inside = jnp.minimum(jnp.maximum(jnp.maximum(q[0], q[1]), q[2]), 0.0)
    return jnp.min(outside + inside, axis=-1)


def transform_occluder(T_new_old: jaxlie.SE3, occluder: Occluder) -> Occluder:
    """Express ``occluder`` (given in frame *old*) in frame *new*."""
    caps = occluder.capsules
    moved_caps = Capsules(T_new_old @ caps.start, T_new_old @ caps.end, caps.radius)
    boxes = occluder.boxes
    moved_T = jnp.einsum("ij,kjl->kil", T_new_old.as_matrix(), boxes.T_frame_box)
    return Occluder(moved_caps, Boxes(moved_T, boxes.half_extents))


__all__ = ["Boxes", "Capsules", "Occluder", "box_signed_distance", "capsule_signed_distance", "transform_occluder"]
