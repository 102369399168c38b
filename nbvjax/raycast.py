"""Batched ray marching of the volume's combined field, with empty-space skipping (Sec. III-B).

The surface is the one the confidence mesh shows: the zero level set of the trilinearly interpolated
``Volume.combined_field`` (D/mu observed, +1 empty, -1 unknown) on the voxel-centre grid, with the
variance of ``surface.voxel_variance`` interpolated as the confidence mesh's vertices are (the inverse of
the trilinearly interpolated precision, ``surface.interpolated_variance``). With ``close_boundary=True`` (the
default) the grid is extended by one layer of empty voxels, i.e. space outside the volume counts as
empty, so the hole-filled surface is closed where unknown space meets the volume's border (a shadow
that runs out of the volume gets a cap, as the paper's "complete surface"); ``close_boundary=False``
marches exactly the grid ``surface.extract_mesh`` meshes, which is open at the border.

A ray's hit is the first sample on the lattice ``t_k = t_0 + k h`` (``t_0``: entry into the grid's box,
``h = step`` voxels) where the field goes from > 0 to <= 0, refined by ``n_bisect`` bisections and one
secant step. Skipping never changes which lattice sample is first: a ``SurfaceField`` stores, per
trilinear cell, its Chebyshev distance d (in cells, capped at ``skip_cap``) to the nearest cell with a
corner <= 0, and per brick (``brick``^3 cells) the same distance in bricks; a ray whose sample lies in a
cell (brick) at distance d >= 1 jumps to the last lattice sample inside the (2d - 1)^3 box around it,
where the field is provably positive. Rays are also clipped to the bounding box and the bounding sphere
of those cells. The
batch is marched in levels of shrinking static size (stream compaction of the still-active rays), so
few lanes pay the slowest ray's iteration count. ``tests/raycast_reference.py`` is a plain per-ray loop
with the same rule. This module precomputes the field and casts rays; the marching kernels themselves
(shared with ``nbvjax.gain``) are ``nbvjax.march``.

Frames and units: rays, points and normals in the object frame (metres); normals are unit gradients of
the field (outward, towards empty space); variance in m^2.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from nbvjax._checks import require
from nbvjax.march import SurfaceField, blocked_soa, cast_soa, field_at, to_aos, to_soa
from nbvjax.surface import HOLE_SIGMA, voxel_variance
from nbvjax.volume import Volume

__all__ = [
    "DEFAULT_BISECT",
    "DEFAULT_STEP",
    "PROJECTOR_OFFSET",
    "RayHits",
    "SurfaceField",
    "cast_rays",
    "padded_volume",
    "sample_field",
    "segment_blocked",
    "surface_field",
]

DEFAULT_STEP = 0.5  # voxels between lattice samples in surface bricks
DEFAULT_BISECT = 6
PROJECTOR_OFFSET = 2.0  # voxels: the projector ray starts this far off the hit, clear of its own surface


class RayHits(eqx.Module):
    """Per ray: whether it hits, the distance ``t`` (m) along its unit direction, the hit point, the
    outward unit normal (object frame) and the interpolated variance (m^2) there."""

    hit: Bool[Array, " *b"]
    t: Float[Array, " *b"]
    point: Float[Array, "*b 3"]
    normal: Float[Array, "*b 3"]
    variance: Float[Array, " *b"]


# --- precomputation ---------------------------------------------------------------------------------
def surface_field(
    volume: Volume, brick: int = 8, close_boundary: bool = True, hole_sigma: float = HOLE_SIGMA
) -> SurfaceField:
    """Precompute the :class:`SurfaceField` of ``volume`` (pure JAX; jit-able for a fixed grid)."""
    require(isinstance(volume, Volume), f"volume must be a Volume, got {type(volume).__name__}")
    require(isinstance(brick, int) and brick >= 1, f"brick must be a positive int, got {brick!r}")
    require(np.isfinite(hole_sigma) and hole_sigma > 0, f"hole_sigma must be positive, got {hole_sigma}")
    require(min(volume.shape) >= 2 or close_boundary, f"the grid {volume.shape} needs 2 voxels per axis")
    return _surface_field(volume, brick, bool(close_boundary), float(hole_sigma))


@eqx.filter_jit
def _surface_field(volume: Volume, brick: int, close_boundary: bool, hole_sigma: float) -> SurfaceField:
    F, V, anything, origin = _padded_grids(volume, close_boundary, hole_sigma)
    occupied = _occupied_cells(F)
    dist = _brick_distance(occupied, brick)
    cap = max(2 * brick, 4)  # skip_cap (>= brick, so a capped cell's brick has dist >= 1)
    cell_skip = _cell_skip(occupied, dist, brick, cap)
    box_lo, box_hi = _occupied_box(occupied)
    has_surface = anything & jnp.any(occupied)
    center_g = 0.5 * (box_lo + box_hi)
    center = origin + center_g * volume.voxel_size
    radius = _occupied_radius(occupied, center_g) * volume.voxel_size
    return SurfaceField(
        field=F,
        variance=V,
        brick_distance=dist,
        cell_skip=cell_skip,
        origin=origin.astype(jnp.float32),
        box_lo=box_lo,
        box_hi=box_hi,
        center=center.astype(jnp.float32),
        radius=radius.astype(jnp.float32),
        has_surface=has_surface,
        voxel_size=float(volume.voxel_size),
        brick=brick,
        skip_cap=cap,
        hole_variance=hole_sigma**2,
    )


def _padded_grids(volume: Volume, close_boundary: bool, hole_sigma: float):
    """The combined field and variance on the voxel-centre grid (one empty layer around it with
    ``close_boundary``), whether anything is observed or carved, and the grid's point (0, 0, 0) (m)."""
    hole = hole_sigma**2
    F = volume.combined_field().astype(jnp.float32)
    V = voxel_variance(volume, hole_sigma).astype(jnp.float32)
    pad = 1 if close_boundary else 0
    if pad:
        F = jnp.pad(F, pad, constant_values=1.0)
        V = jnp.pad(V, pad, constant_values=hole)
    anything = jnp.any(volume.observed | volume.empty)
    F = jnp.where(anything, F, 1.0)  # nothing seen at all: no surface (the confidence mesh is empty)
    origin = volume.lower + (0.5 - pad) * volume.voxel_size
    return F, V, anything, origin


def _occupied_cells(F):
    """Cells (trilinear cubes between 8 voxel centres) that can hold a point with field <= 0."""
    P = F.shape
    cmin = F[:-1, :-1, :-1]
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                cmin = jnp.minimum(cmin, F[dx : P[0] - 1 + dx, dy : P[1] - 1 + dy, dz : P[2] - 1 + dz])
    return cmin <= 0


def _brick_distance(occupied, brick: int):
    """Chebyshev distance in bricks to the nearest brick holding an occupied cell, by repeated 3x3x3
    dilation (static count)."""
    C = occupied.shape
    nb = tuple(-(-n // brick) for n in C)
    occ = jnp.pad(occupied, [(0, b * brick - n) for b, n in zip(nb, C)])
    occ = occ.reshape(nb[0], brick, nb[1], brick, nb[2], brick).any(axis=(1, 3, 5))
    far = max(nb) + 1
    dist = jnp.where(occ, 0, far).astype(jnp.int32)
    cur = occ
    for k in range(1, far):
        cur = jax.lax.reduce_window(cur, False, jax.lax.bitwise_or, (3, 3, 3), (1, 1, 1), "SAME")
        dist = jnp.where(cur & (dist > k), k, dist)
    return dist


def _cell_skip(occupied, dist, brick: int, cap: int):
    """``SurfaceField.cell_skip``: the cell-level Chebyshev distance below ``cap``, else minus the brick
    distance (capped at 127); int8, padded to the field's grid (indexed by the cell's lower corner)."""
    C = occupied.shape
    cdist = jnp.where(occupied, 0, cap).astype(jnp.int32)
    cur = occupied
    for k in range(1, cap):
        for win in ((3, 1, 1), (1, 3, 1), (1, 1, 3)):
            cur = jax.lax.reduce_window(cur, False, jax.lax.bitwise_or, win, (1, 1, 1), "SAME")
        cdist = jnp.where(cur & (cdist > k), k, cdist)
    db_cell = dist
    for a in range(3):
        db_cell = jnp.repeat(db_cell, brick, axis=a)
    db_cell = db_cell[: C[0], : C[1], : C[2]]
    cell_skip = jnp.where(cdist < cap, cdist, -jnp.minimum(db_cell, 127)).astype(jnp.int8)
    return jnp.pad(cell_skip, 1)[1:, 1:, 1:]


def _occupied_box(occupied):
    """Bounding box [lo, hi] (grid coordinates) of the occupied cells."""

    def extent(axis):
        a = jnp.any(occupied, axis=tuple(i for i in range(3) if i != axis))
        n = a.shape[0]
        lo = jnp.argmax(a)
        hi = n - 1 - jnp.argmax(a[::-1])
        return lo.astype(jnp.float32), (hi + 1).astype(jnp.float32)

    lo_hi = [extent(a) for a in range(3)]
    return jnp.stack([l for l, _ in lo_hi]), jnp.stack([h for _, h in lo_hi])


def _occupied_radius(occupied, center_g):
    """Radius (grid units) of the sphere about ``center_g`` (grid coordinates) holding every occupied cell
    (cell (i, j, k) spans [i, i + 1] x [j, j + 1] x [k, k + 1]): the largest distance to a cell corner.
    At most half the box diagonal (the centre is the box's), much less for round shapes."""
    far2 = []
    for a in range(3):
        i = jnp.arange(occupied.shape[a], dtype=jnp.float32)
        far2.append(jnp.maximum(jnp.abs(i - center_g[a]), jnp.abs(i + 1.0 - center_g[a])) ** 2)
    d2 = far2[0][:, None, None] + far2[1][None, :, None] + far2[2][None, None, :]
    return jnp.sqrt(jnp.max(jnp.where(occupied, d2, 0.0)))


def padded_volume(volume: Volume) -> Volume:
    """``volume`` grown by one layer of empty voxels: ``extract_mesh`` of it is the closed surface that a
    ``close_boundary=True`` field marches (used for mesh-based peers and inspection)."""
    require(isinstance(volume, Volume), f"volume must be a Volume, got {type(volume).__name__}")
    return Volume(
        lower=volume.lower - volume.voxel_size,
        sdf=jnp.pad(volume.sdf, 1),
        weight=jnp.pad(volume.weight, 1),
        empty=jnp.pad(volume.empty, 1, constant_values=True),
        voxel_size=volume.voxel_size,
        truncation=volume.truncation,
    )


def sample_field(sf: SurfaceField, points: Float[Array, "*b 3"]) -> Float[Array, " *b"]:
    """Trilinear combined field at object-frame ``points`` (clamped to the grid's box)."""
    g = sf.to_grid(jnp.asarray(points, jnp.float32))
    batch = g.shape[:-1]
    g = jnp.clip(g, 0.0, jnp.asarray(sf.shape, g.dtype) - 1).reshape(-1, 3)
    return field_at(sf.field.reshape(-1), sf.shape, to_soa(g)).reshape(batch)


def cast_rays(
    sf: SurfaceField,
    origins: Float[Array, "*b 3"],
    directions: Float[Array, "*b 3"],
    step: float = DEFAULT_STEP,
    n_bisect: int = DEFAULT_BISECT,
) -> RayHits:
    """First surface hit of each ray (object frame; ``directions`` need not be unit).

    Pure and jit-able; any batch shape. Rays with non-finite origins or directions miss.
    """
    origins = jnp.asarray(origins, jnp.float32)
    directions = jnp.asarray(directions, jnp.float32)
    batch = jnp.broadcast_shapes(origins.shape, directions.shape)[:-1]
    o = to_soa(jnp.broadcast_to(origins, batch + (3,)).reshape(-1, 3))
    d = to_soa(jnp.broadcast_to(directions, batch + (3,)).reshape(-1, 3))
    hit, t, point, normal, var = cast_soa(sf, o, d, step, n_bisect)
    out = RayHits(hit=hit, t=t, point=to_aos(point), normal=to_aos(normal), variance=var)
    return jax.tree_util.tree_map(lambda x: x.reshape(batch + x.shape[1:]), out)


def segment_blocked(
    sf: SurfaceField,
    starts: Float[Array, "*b 3"],
    ends: Float[Array, "*b 3"],
    offset: float = PROJECTOR_OFFSET,
    step: float = DEFAULT_STEP,
) -> Bool[Array, " *b"]:
    """Whether the field is <= 0 at any lattice sample ``offset + k step`` (voxels) from ``starts``
    towards ``ends`` (object frame) before reaching ``ends``: the projector-visibility test. Starts must
    lie inside the grid's box (hit points do); segments from outside it count as unblocked."""
    starts = jnp.asarray(starts, jnp.float32)
    ends = jnp.asarray(ends, jnp.float32)
    batch = jnp.broadcast_shapes(starts.shape, ends.shape)[:-1]
    s = to_soa(jnp.broadcast_to(starts, batch + (3,)).reshape(-1, 3))
    e = to_soa(jnp.broadcast_to(ends, batch + (3,)).reshape(-1, 3))
    return blocked_soa(sf, s, e, offset, step).reshape(batch)
