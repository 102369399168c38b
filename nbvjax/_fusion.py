"""Per-voxel Curless–Levoy update and carving for one depth frame, dense or brick-sparse.

Internal to ``nbvjax.volume``. Frames: voxel indices are turned into camera-frame points with the
frame's T_cam_obj; depths are z-depths in metres. Signed distances d are measured along the line of
sight (z difference times the ray's length per unit z, s = |ray| / z >= 1), positive in front.

Per voxel with a valid measurement m at the pixel it projects to:
* d > mu (or d > 0 for a carve-only measurement near the hand): carved (empty);
* -b <= d <= mu and not carve-only: D <- (W D + w d) / (W + w), W <- W + w, w = 1/sigma^2, with b the
  pixel's band behind its measurement (``behind_band``): its sigma along the line of sight clipped to
  [2 voxels, mu], or with ``thin_walls`` 1.5 times the sensor's axial sigma at its depth at normal
  incidence, at least one voxel (and at most mu). The band is the assumption that the object is at
  least b thick: a wall thinner than b seen from both sides (a bowl) has each side's band reaching
  through it, which moves the less-weighted side's zero crossing b - thickness into the air. The band
  must also hold the real noise: a voxel behind the surface hears only the measurements that reached
  it, so a band of one sigma drops the short ones and moves the mean zero crossing 0.5 sigma behind
  the surface (E[n | n > x - b] = x at x = 0.52 sigma), and voxels deeper inside, reached only by long
  measurements, average to free space in pockets inside the object; 1.5 sigma leaves 0.2 sigma, 2
  sigma almost nothing. The thin-wall band takes the sigma of a surface seen head-on, not the pixel's
  own: grazing and edge measurements (sigma of centimetres) would otherwise reach through thin walls,
  and their small weights decide little. Its cost: behind a surface seen only at grazing incidence
  the band reaches less than a voxel deep, so a plain TSDF mesh (all eight corners observed) loses
  cells there;
* otherwise nothing changes.

The brick-sparse path classifies 8^3-voxel bricks against min/max depth pyramids first: a brick
entirely more than mu in front of fully valid depth is carved as a whole, a brick entirely more than
mu behind all valid depth (or outside the image) is left alone, and only the remaining (active)
bricks run per-voxel work, in chunks, as many as there are active bricks: first the carving rule,
which also flags the bricks holding a voxel within +-mu of its measurement, then the weighted update
on the flagged bricks only. It gives the dense result (the tests compare them) with work
proportional to the active bricks.

Performance notes (XLA:CPU): the per-voxel work runs as a few separate vectorised passes over
(n, 512) arrays — projection, lookups, update — with the intermediates held in memory by
``_in_memory``; left to itself XLA fuses the index arithmetic into every gather and every consumer
of a gather, as scalar code, which was 3x slower.
"""

from __future__ import annotations

import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np

BRICK = 8
_NEAR = 1e-6
BEHIND_VOXELS = 2.0  # the band behind a measurement: sigma, at least this many voxels (real noise needs both signs)
THIN_WALL_SIGMAS = 1.5  # with thin_walls: the band in axial sigmas at normal incidence, >= 1 voxel (module docstring)


def behind_band(variance, voxel_size, mu, thin_walls: bool = False, head_on_sigma=None):
    """Per pixel, how far (m, along the line of sight) the update reaches behind the measurement: its
    sigma (sqrt of ``variance``) clipped to [2 voxels, mu], or with ``thin_walls`` 1.5 ``head_on_sigma``
    (the sensor's axial sigma at the pixel's depth at normal incidence, m) clipped to [1 voxel, mu]
    (module docstring)."""
    if thin_walls:
        if head_on_sigma is None:
            raise ValueError("behind_band with thin_walls needs head_on_sigma (the axial sigma at normal incidence)")
        return jnp.minimum(jnp.maximum(THIN_WALL_SIGMAS * head_on_sigma, voxel_size), mu)
    sigma = jnp.sqrt(jnp.where(jnp.isfinite(variance), variance, 0.0))
    return jnp.clip(sigma, BEHIND_VOXELS * voxel_size, mu)


class FrameTables(eqx.Module):
    """Per-pixel lookup tables of one frame: depth (m, 0 = invalid), precision (1/m^2, -1 = carve-only),
    reach = the band behind the measurement (m, ``behind_band``), signed depth (depth, negated where
    carve-only: all the carving rule needs, in one lookup), and whether any pixel is valid."""

    depth: jax.Array
    precision: jax.Array
    reach: jax.Array
    signed_depth: jax.Array
    any_valid: jax.Array

    @classmethod
    def from_pixels(cls, depth, valid, variance, carve_only, behind) -> FrameTables:
        precision = jnp.where(valid & carve_only, -1.0, jnp.where(valid, 1.0 / variance, 0.0))
        reach = jnp.where(valid, behind, 0.0)
        depth = jnp.where(valid, depth, 0.0)
        return cls(depth, precision, reach, jnp.where(precision < 0, -depth, depth), jnp.any(valid))

    @property
    def height(self) -> int:
        return self.depth.shape[0]

    @property
    def width(self) -> int:
        return self.depth.shape[1]


def _affine(volume, T_obj_cam: jaxlie.SE3):
    """(origin, R) with p_cam = origin + R @ (index * voxel_size) for voxel indices (i, j, k)."""
    T_cam_obj = T_obj_cam.inverse()
    R = T_cam_obj.rotation().as_matrix()
    origin = R @ (volume.lower + 0.5 * volume.voxel_size) + T_cam_obj.translation()
    return origin, R


def _in_memory(pred, fn, otherwise=None):
    """``fn()`` (a tuple of arrays) where the traced boolean ``pred`` holds, else ``otherwise()``
    (default: zeros of its shapes).

    A fusion boundary: the results are written to memory. XLA:CPU drops ``optimization_barrier`` and
    would otherwise fuse the arithmetic that produces gather indices into every consumer of every
    gather, as scalar code (about 3x slower per voxel than these separate vectorised passes).
    """
    if otherwise is None:
        otherwise = lambda: tuple(jnp.zeros(a.shape, a.dtype) for a in jax.eval_shape(fn))
    return jax.lax.cond(pred, fn, otherwise)


def project(x, y, z, tables: FrameTables, intr):
    """Flat pixel index (row * W + col, -1 outside the image or behind the camera) and the ray's length
    per unit z, sqrt(1 + (x^2 + y^2) / z^2), for camera-frame points x, y, z (m)."""
    h, w = tables.height, tables.width
    inv_z = 1.0 / jnp.where(z > _NEAR, z, 1.0)
    col = jnp.floor(intr.fx * x * inv_z + intr.cx + 0.5).astype(jnp.int32)
    row = jnp.floor(intr.fy * y * inv_z + intr.cy + 0.5).astype(jnp.int32)
    inside = (z > _NEAR) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
    flat = jnp.where(inside, row * w + col, -1)
    ray_scale = jnp.sqrt(1.0 + (x * x + y * y) * inv_z * inv_z)
    return flat, ray_scale


def _measure(points, current, tables: FrameTables, intr, lookups: str):
    """Per voxel: (measured depth, precision, [reach,] d, *current()) with d the signed distance along
    the line of sight (m). Two passes held in memory: projection, then table and volume lookups.

    ``points()`` gives the voxels' camera-frame coordinates x, y, z (m, broadcastable) and
    ``current()`` a tuple of their current grid values (looked up in the same pass). ``lookups`` is
    "all" (precision and reach) or "carve" (one lookup of the signed depth; its sign stands in for
    the precision, which the carving rule only tests for carve-only, and there is no reach).
    """

    def projected():
        x, y, z = points()
        flat, ray_scale = project(x, y, z, tables, intr)
        return flat, ray_scale, jnp.broadcast_to(z, flat.shape)

    flat, ray_scale, z = _in_memory(tables.any_valid, projected)

    def looked_up():
        at = jnp.maximum(flat, 0)
        look = lambda table: jnp.where(flat >= 0, jnp.take(table.reshape(-1), at, mode="clip"), 0.0)
        if lookups == "carve":
            return (look(tables.signed_depth),) + tuple(current())
        return (look(tables.depth), look(tables.precision), look(tables.reach)) + tuple(current())

    def nothing_measured():  # a frame without valid pixels: no measurement, the grids as they are
        n_lookups = 1 if lookups == "carve" else 3
        return tuple(jnp.zeros(flat.shape, jnp.float32) for _ in range(n_lookups)) + tuple(current())

    values = _in_memory(tables.any_valid, looked_up, nothing_measured)
    if lookups == "carve":
        signed, *rest = values
        measured, precision, extra = jnp.abs(signed), signed, ()
    else:
        measured, precision, reach, *rest = values
        extra = (reach,)
    d = (measured - z) * ray_scale
    return (measured, precision, *extra, d, *rest)


def _carved(measured, precision, d, mu):
    """Voxels the measurement carves: more than mu in front of it, or in front at all if carve-only
    (``precision`` < 0; only its sign is used)."""
    return (measured > 0) & ((d > mu) | ((precision < 0) & (d > 0)))


def _in_band(measured, precision, d, mu):
    """A superset of the voxels ``_weighted`` updates (|d| <= mu, with a rounding margin)."""
    margin = mu * (1.0 + 1e-5)
    return (measured > 0) & (precision >= 0) & (d <= margin) & (d >= -margin)


def _weighted(sdf, weight, measured, precision, reach, d, mu):
    """The weighted running mean over voxels with -b <= d <= mu, b = ``reach`` (the pixel's band behind
    its measurement, ``behind_band``): (new sdf, new weight)."""
    update = (measured > 0) & (precision >= 0) & (d <= mu) & (d >= -reach)
    w_new = jnp.where(update, precision, 0.0)
    total = weight + w_new
    new_sdf = jnp.where(update, sdf + (d - sdf) * w_new / jnp.where(update, total, 1.0), sdf)
    return new_sdf, total


def update_voxels(points, current, tables: FrameTables, intr, mu):
    """The per-voxel rule (module docstring): ``current()`` gives (sdf, weight, empty) of the voxels at
    ``points()`` (see ``_measure``); returns the updated (sdf, weight, empty)."""
    measured, precision, reach, d, sdf, weight, empty = _measure(points, current, tables, intr, "all")
    new_sdf, total = _weighted(sdf, weight, measured, precision, reach, d, mu)
    return new_sdf, total, empty | _carved(measured, precision, d, mu)


def fuse_dense(volume, intr, T_obj_cam, tables: FrameTables):
    """Apply the per-voxel rule to every voxel; returns (sdf, weight, empty)."""
    origin, R = _affine(volume, T_obj_cam)

    def points():
        steps = [jnp.arange(n, dtype=jnp.float32) * volume.voxel_size for n in volume.shape]
        ii, jj, kk = steps[0][:, None, None], steps[1][None, :, None], steps[2][None, None, :]
        return tuple(origin[r] + R[r, 0] * ii + R[r, 1] * jj + R[r, 2] * kk for r in range(3))

    current = lambda: (volume.sdf, volume.weight, volume.empty)
    return update_voxels(points, current, tables, intr, volume.truncation)


def brick_sparse_supported(shape) -> bool:
    return all(n % BRICK == 0 for n in shape) and min(shape) >= BRICK


SPARSE_LEVELS = 5  # windows of up to 2^5 cells
CELL = 4  # the sparse tables work on CELL x CELL pixel cells (a conservative superset of each rectangle)


def _shift_by(a, step: int, axis: int):
    """``a`` with index i holding a[min(i + step, n - 1)] along ``axis``."""
    n = a.shape[axis]
    if step >= n:
        return jnp.repeat(jax.lax.slice_in_dim(a, n - 1, n, axis=axis), n, axis=axis)
    edge = jnp.repeat(jax.lax.slice_in_dim(a, n - 1, n, axis=axis), step, axis=axis)
    return jnp.concatenate([jax.lax.slice_in_dim(a, step, n, axis=axis), edge], axis=axis)


def _cells(image, op, pad_value):
    """The binary elementwise ``op`` folded over CELL x CELL blocks of ``image`` (padded with
    ``pad_value`` to whole cells), from strided slices (XLA:CPU's small-axis reductions are slower)."""
    h, w = image.shape
    ph, pw = -h % CELL, -w % CELL
    a = jnp.pad(image, ((0, ph), (0, pw)), constant_values=pad_value)
    return functools.reduce(op, [a[r::CELL, c::CELL] for r in range(CELL) for c in range(CELL)])


def _sparse_table(image, op):
    """(levels + 1, H, W): level L holds ``op`` over the 2^L x 2^L window starting at each cell."""
    tables = [image]
    for level in range(1, SPARSE_LEVELS + 1):
        half = 2 ** (level - 1)
        t = op(tables[-1], _shift_by(tables[-1], half, 0))
        tables.append(op(t, _shift_by(t, half, 1)))
    return jnp.stack(tables)


def _rect_reduce(table, op, r0, r1, c0, c1):
    """Exact ``op`` over the pixel rectangle rows r0..r1, cols c0..c1 (inclusive, inside the image),
    from 4 x 4 overlapping windows of side 2^L <= the shorter side; also whether the rectangle was
    coverable (longer side <= 4 * 2^L)."""
    rows, cols = r1 - r0 + 1, c1 - c0 + 1
    short = jnp.minimum(rows, cols)
    level = jnp.clip(jnp.floor(jnp.log2(short.astype(jnp.float32))).astype(jnp.int32), 0, SPARSE_LEVELS)
    size = jnp.left_shift(1, level)
    ok = jnp.maximum(rows, cols) <= 4 * size
    starts_r = [r0 + ((rows - size) * m) // 3 for m in range(4)]
    starts_c = [c0 + ((cols - size) * m) // 3 for m in range(4)]
    result = None
    for sr in starts_r:
        for sc in starts_c:
            v = table[level, sr, sc]
            result = v if result is None else op(result, v)
    return result, ok


def classify_bricks(volume, intr, T_obj_cam, tables: FrameTables):
    """Per brick (nbx, nby, nbz): (carve_whole, untouched) booleans, both conservative."""
    nb = tuple(n // BRICK for n in volume.shape)
    origin, R = _affine(volume, T_obj_cam)
    vs = volume.voxel_size
    # The 8 corner voxels of each brick, by the per-voxel rule's own formula (same rounding).
    first = [
        (jnp.arange(n, dtype=jnp.float32) * BRICK).reshape([-1 if a == b else 1 for b in range(3)])
        for a, n in enumerate(nb)
    ]
    us, vs_, zs = [], [], []
    for ci in (0, BRICK - 1):
        for cj in (0, BRICK - 1):
            for ck in (0, BRICK - 1):
                i, j, k = first[0] + ci, first[1] + cj, first[2] + ck
                x, y, z = (origin[r] + R[r, 0] * (i * vs) + R[r, 1] * (j * vs) + R[r, 2] * (k * vs) for r in range(3))
                safe_z = jnp.where(z > _NEAR, z, 1.0)
                us.append(intr.fx * x / safe_z + intr.cx)
                vs_.append(intr.fy * y / safe_z + intr.cy)
                zs.append(z)
    fold = lambda op, values: functools.reduce(op, values)  # elementwise over the 8 corners
    zmin, zmax = fold(jnp.minimum, zs), fold(jnp.maximum, zs)
    in_front = zmin > _NEAR
    c0 = jnp.floor(fold(jnp.minimum, us) + 0.5).astype(jnp.int32)
    c1 = jnp.floor(fold(jnp.maximum, us) + 0.5).astype(jnp.int32)
    r0 = jnp.floor(fold(jnp.minimum, vs_) + 0.5).astype(jnp.int32)
    r1 = jnp.floor(fold(jnp.maximum, vs_) + 0.5).astype(jnp.int32)
    h, w = tables.height, tables.width
    fully_inside = in_front & (c0 >= 0) & (c1 < w) & (r0 >= 0) & (r1 < h)
    outside = in_front & ((c1 < 0) | (c0 >= w) | (r1 < 0) | (r0 >= h))
    cr0, cr1 = jnp.clip(r0, 0, h - 1), jnp.clip(r1, 0, h - 1)
    cc0, cc1 = jnp.clip(c0, 0, w - 1), jnp.clip(c1, 0, w - 1)
    # Depth 0 marks invalid pixels: a minimum above zmax + mu also proves every pixel valid, and an
    # invalid pixel (no data) can never be touched, like one far in front of the voxel.
    # Cells are CELL x CELL pixels; padding past the image counts as invalid (depth 0).
    cells = (cr0 // CELL, cr1 // CELL, cc0 // CELL, cc1 // CELL)
    min_table = _sparse_table(_cells(tables.depth, jnp.minimum, 0.0), jnp.minimum)
    max_table = _sparse_table(_cells(tables.depth, jnp.maximum, 0.0), jnp.maximum)
    depth_min, ok_min = _rect_reduce(min_table, jnp.minimum, *cells)
    depth_max, ok_max = _rect_reduce(max_table, jnp.maximum, *cells)
    mu = volume.truncation
    # d = (m - z) s with s >= 1: m - z > mu everywhere implies d > mu; m - z < -mu implies d < -mu.
    carve_whole = fully_inside & ok_min & (depth_min - zmax > mu)
    untouched = outside | (in_front & ok_max & (depth_max - zmin < -mu))
    return carve_whole, untouched


def _over_bricks(grids, selected, voxel_fn, chunk: int):
    """Apply ``voxel_fn(indices, current) -> (new values, brick flags)`` to the voxels of the bricks
    flagged in ``selected`` (nbx, nby, nbz) of the tuple of same-shape ``grids``; returns the updated
    grids and the (nbx, nby, nbz) brick flags (False where not selected).

    ``indices()`` gives float voxel indices i, j, k of shape (n, 512), one row per brick (voxels in C
    order within the brick), and ``current()`` those voxels' values of each grid in the same shape
    (functions, so that the voxel rule decides where they are computed); ``voxel_fn`` returns the new
    values per grid and one bool per brick (n,). Rows of 512 keep XLA's loops vectorised (an
    (n, 8, 8, 8) layout runs about 2x slower). The selected bricks are processed ``chunk`` at a time
    in a loop whose trip count follows the number selected (the loop updates the grids in place);
    unselected bricks are untouched.
    """
    nbx, nby, nbz = selected.shape
    n_bricks = nbx * nby * nbz
    flags = selected.reshape(-1)
    n_selected = jnp.sum(flags)
    n_padded = -(-n_bricks // chunk) * chunk
    order = jnp.nonzero(flags, size=n_padded, fill_value=n_bricks)[0]
    local = np.indices((BRICK,) * 3).reshape(3, 1, BRICK**3).astype(np.int32)  # (3, 1, 512)
    dnums = jax.lax.ScatterDimensionNumbers(
        update_window_dims=(1, 2, 3), inserted_window_dims=(), scatter_dims_to_operand_dims=(0, 1, 2)
    )

    def update(c, carry):
        state, out_flags = carry
        b = jax.lax.dynamic_slice(order, (c * chunk,), (chunk,))
        bi, rest = jnp.divmod(b, nby * nbz)  # the sentinel n_bricks gives bi = nbx: dropped below
        bj, bk = jnp.divmod(rest, nbz)
        indices = lambda: tuple((g[:, None] * BRICK + l).astype(jnp.float32) for g, l in zip((bi, bj, bk), local))
        starts = (jnp.minimum(bi, nbx - 1) * BRICK, bj * BRICK, bk * BRICK)
        brick = lambda a, x, y, z: jax.lax.dynamic_slice(a, (x, y, z), (BRICK,) * 3)
        pick = lambda a: jax.vmap(brick, in_axes=(None, 0, 0, 0))(a, *starts).reshape(chunk, BRICK**3)
        new, brick_flags = voxel_fn(indices, lambda: tuple(pick(a) for a in state))
        corner = jnp.stack([bi * BRICK, bj * BRICK, bk * BRICK], axis=-1)
        put = lambda a, vals: jax.lax.scatter(
            a,
            corner,
            vals.reshape(chunk, BRICK, BRICK, BRICK),
            dnums,
            indices_are_sorted=True,
            unique_indices=True,
            mode="drop",
        )
        return tuple(put(a, v) for a, v in zip(state, new)), out_flags.at[b].set(brick_flags, mode="drop")

    carry = (tuple(grids), jnp.zeros(n_bricks, bool))
    state, out_flags = jax.lax.fori_loop(0, (n_selected + chunk - 1) // chunk, update, carry)
    return state, out_flags.reshape(selected.shape)


def fuse_bricks(volume, intr, T_obj_cam, tables: FrameTables, chunk: int = 64):
    """Brick-sparse equivalent of ``fuse_dense``: whole-brick carving; then on the active bricks the
    carving rule, which also finds the bricks with a voxel in the +-mu band; then the weighted update
    on those bricks only (about a third of the active ones: the rest only carve or do nothing)."""

    def classified():
        carve_whole, untouched = classify_bricks(volume, intr, T_obj_cam, tables)
        return carve_whole, ~carve_whole & ~untouched

    # Without valid pixels nothing is carved or active; in memory, the per-brick flags are not
    # recomputed for each of the brick's voxels by the passes that use them.
    carve_whole, active = _in_memory(tables.any_valid, classified)
    origin, R = _affine(volume, T_obj_cam)
    vs, mu = volume.voxel_size, volume.truncation

    def at(indices):
        def points():
            i, j, k = indices()
            return tuple(origin[r] + R[r, 0] * (i * vs) + R[r, 1] * (j * vs) + R[r, 2] * (k * vs) for r in range(3))

        return points

    def carve_rule(indices, current):
        measured, precision, d, empty = _measure(at(indices), current, tables, intr, "carve")
        band = jnp.any(_in_band(measured, precision, d, mu), axis=-1)
        return (empty | _carved(measured, precision, d, mu),), band

    def weight_rule(indices, current):
        measured, precision, reach, d, sdf, weight = _measure(at(indices), current, tables, intr, "all")
        return _weighted(sdf, weight, measured, precision, reach, d, mu), jnp.zeros(sdf.shape[0], bool)

    nb = carve_whole.shape
    empty = volume.empty.reshape(nb[0], BRICK, nb[1], BRICK, nb[2], BRICK)
    empty = (empty | carve_whole[:, None, :, None, :, None]).reshape(volume.shape)
    (empty,), band = _over_bricks((empty,), active, carve_rule, chunk)
    (sdf, weight), _ = _over_bricks((volume.sdf, volume.weight), band, weight_rule, chunk)
    return sdf, weight, empty


def mark_inside(volume, occluder, chunk: int = 32):
    """Voxels whose centre lies inside ``occluder`` (object frame) become empty with no data.

    With whole bricks, only bricks whose bounding sphere meets the occluder are visited; otherwise the
    grid is visited slab by slab, so memory stays bounded either way.
    """

    def rule(indices, current):
        i, j, k = indices()
        sdf, weight, empty = current()
        vs = volume.voxel_size
        p = volume.lower + (jnp.stack(jnp.broadcast_arrays(i, j, k), axis=-1) + 0.5) * vs
        inside = occluder.signed_distance(p) < 0
        return jnp.where(inside, 0.0, sdf), jnp.where(inside, 0.0, weight), empty | inside

    if brick_sparse_supported(volume.shape):
        nb = tuple(n // BRICK for n in volume.shape)
        grids = jnp.meshgrid(*[jnp.arange(n, dtype=jnp.float32) for n in nb], indexing="ij")
        centres = volume.lower + (jnp.stack(grids, axis=-1) * BRICK + BRICK / 2) * volume.voxel_size
        radius = 0.5 * math.sqrt(3.0) * (BRICK - 1) * volume.voxel_size
        near = occluder.signed_distance(centres) < radius
        with_flags = lambda indices, current: (rule(indices, current), jnp.zeros(chunk, bool))
        return _over_bricks((volume.sdf, volume.weight, volume.empty), near, with_flags, chunk)[0]

    nx, ny, nz = volume.shape
    j = jnp.arange(ny, dtype=jnp.float32)[:, None]
    k = jnp.arange(nz, dtype=jnp.float32)[None, :]

    def slab(args):
        i, sdf, weight, empty = args
        return rule(lambda: (i, j, k), lambda: (sdf, weight, empty))

    return jax.lax.map(slab, (jnp.arange(nx, dtype=jnp.float32), volume.sdf, volume.weight, volume.empty))


__all__ = [
    "BEHIND_VOXELS",
    "BRICK",
    "CELL",
    "SPARSE_LEVELS",
    "THIN_WALL_SIGMAS",
    "FrameTables",
    "behind_band",
    "brick_sparse_supported",
    "classify_bricks",
    "fuse_bricks",
    "fuse_dense",
    "mark_inside",
    "project",
    "update_voxels",
]
