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
with the same rule.

Frames and units: rays, points and normals in the object frame (metres); normals are unit gradients of
the field (outward, towards empty space); variance in m^2.
"""

from __future__ import annotations

import itertools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from nbvjax._checks import require
from nbvjax.surface import HOLE_SIGMA, voxel_variance
from nbvjax.volume import Volume

DEFAULT_STEP = 0.5  # voxels between lattice samples in surface bricks
DEFAULT_BISECT = 6
PROJECTOR_OFFSET = 2.0  # voxels: the projector ray starts this far off the hit, clear of its own surface
_COMPACT = 2  # active rays shrink by this factor between compaction levels
_MIN_COMPACT = 1024  # smallest compacted batch (fewer levels compile faster)


class SurfaceField(eqx.Module):
    """The combined field, its variance and the skipping structure, precomputed once per volume.

    ``field`` and ``variance`` live on the (possibly padded) voxel-centre grid whose point (0, 0, 0) is
    at ``origin`` (object frame, m). ``brick_distance[b]`` is the Chebyshev distance in bricks from brick
    b to the nearest brick holding a cell with a corner <= 0 (0 for such bricks). ``cell_skip[c]`` (int8,
    per trilinear cell, indexed by the cell's lower corner on the field's grid; the last layer is unused)
    is the Chebyshev distance in cells from cell c to the nearest such cell when it is below
    ``skip_cap``, else minus the brick distance of c's brick (>= 1 there, capped at 127).
    ``box_lo``/``box_hi`` bound those cells (grid coordinates); ``center``/``radius`` is a bounding sphere
    of them (object frame, m): centred on the box, through the farthest cell corner. ``has_surface`` is
    False when the volume has nothing observed or carved (all gains are then 0).
    """

    field: Float[Array, "px py pz"]
    variance: Float[Array, "px py pz"]
    brick_distance: Int[Array, "bx by bz"]
    cell_skip: Int[Array, "px py pz"]
    origin: Float[Array, 3]
    box_lo: Float[Array, 3]
    box_hi: Float[Array, 3]
    center: Float[Array, 3]
    radius: Float[Array, ""]
    has_surface: Bool[Array, ""]
    voxel_size: float = eqx.field(static=True)
    brick: int = eqx.field(static=True)
    skip_cap: int = eqx.field(static=True)
    hole_variance: float = eqx.field(static=True)

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.field.shape)

    def to_grid(self, points: Float[Array, "*b 3"]) -> Float[Array, "*b 3"]:
        """Object-frame points (m) to grid coordinates (voxels; integers at voxel centres)."""
        return (points - self.origin) / self.voxel_size

    def to_object(self, grid: Float[Array, "*b 3"]) -> Float[Array, "*b 3"]:
        return self.origin + grid * self.voxel_size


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
    P = F.shape
    # Cells (trilinear cubes between 8 voxel centres) that can hold a point with field <= 0.
    cmin = F[:-1, :-1, :-1]
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                cmin = jnp.minimum(cmin, F[dx : P[0] - 1 + dx, dy : P[1] - 1 + dy, dz : P[2] - 1 + dz])
    occupied = cmin <= 0
    nb = tuple(-(-(n - 1) // brick) for n in P)
    occ = jnp.pad(occupied, [(0, b * brick - (n - 1)) for b, n in zip(nb, P)])
    occ = occ.reshape(nb[0], brick, nb[1], brick, nb[2], brick).any(axis=(1, 3, 5))
    # Chebyshev distance transform in bricks by repeated 3x3x3 dilation (static count).
    far = max(nb) + 1
    dist = jnp.where(occ, 0, far).astype(jnp.int32)
    cur = occ
    for k in range(1, far):
        cur = jax.lax.reduce_window(cur, False, jax.lax.bitwise_or, (3, 3, 3), (1, 1, 1), "SAME")
        dist = jnp.where(cur & (dist > k), k, dist)
    # Cell-level Chebyshev distance, capped at skip_cap (>= brick, so a capped cell's brick has dist >= 1).
    cap = max(2 * brick, 4)
    cdist = jnp.where(occupied, 0, cap).astype(jnp.int32)
    cur = occupied
    for k in range(1, cap):
        for win in ((3, 1, 1), (1, 3, 1), (1, 1, 3)):
            cur = jax.lax.reduce_window(cur, False, jax.lax.bitwise_or, win, (1, 1, 1), "SAME")
        cdist = jnp.where(cur & (cdist > k), k, cdist)
    db_cell = dist
    for a in range(3):
        db_cell = jnp.repeat(db_cell, brick, axis=a)
    db_cell = db_cell[: P[0] - 1, : P[1] - 1, : P[2] - 1]
    cell_skip = jnp.where(cdist < cap, cdist, -jnp.minimum(db_cell, 127)).astype(jnp.int8)
    cell_skip = jnp.pad(cell_skip, 1)[1:, 1:, 1:]  # indexed by the cell's lower corner, like the field

    # Bounding box of the occupied cells, in grid coordinates.
    def extent(axis):
        a = jnp.any(occupied, axis=tuple(i for i in range(3) if i != axis))
        n = a.shape[0]
        lo = jnp.argmax(a)
        hi = n - 1 - jnp.argmax(a[::-1])
        return lo.astype(jnp.float32), (hi + 1).astype(jnp.float32)

    lo_hi = [extent(a) for a in range(3)]
    box_lo = jnp.stack([l for l, _ in lo_hi])
    box_hi = jnp.stack([h for _, h in lo_hi])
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
        hole_variance=hole,
    )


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


# --- trilinear field (structure of arrays: vectors are (x, y, z) tuples of (N,) arrays) -------------
def _corner_offsets(shape):
    sx, sy = shape[1] * shape[2], shape[2]
    return [dx * sx + dy * sy + dz for dx in (0, 1) for dy in (0, 1) for dz in (0, 1)]  # index dx*4+dy*2+dz


def _cell(shape, p):
    """Flat index of the lower corner (clipped into the grid) and fractional position of grid points."""
    idx, frac = [], []
    for a in range(3):
        i = jnp.clip(jnp.floor(p[a]).astype(jnp.int32), 0, shape[a] - 2)
        idx.append(i)
        frac.append(p[a] - i.astype(p[a].dtype))
    return idx[0] * (shape[1] * shape[2]) + idx[1] * shape[2] + idx[2], frac


def _corners(flat, shape, base):
    return [flat.at[base + off].get(mode="promise_in_bounds") for off in _corner_offsets(shape)]


def _lerp3(c, f):
    x, y, z = f
    c00 = c[0] + (c[1] - c[0]) * z
    c01 = c[2] + (c[3] - c[2]) * z
    c10 = c[4] + (c[5] - c[4]) * z
    c11 = c[6] + (c[7] - c[6]) * z
    c0 = c00 + (c01 - c00) * y
    c1 = c10 + (c11 - c10) * y
    return c0 + (c1 - c0) * x


def _grad3(c, f):
    x, y, z = f
    gx = (
        (c[4] - c[0]) * (1 - y) * (1 - z)
        + (c[5] - c[1]) * (1 - y) * z
        + (c[6] - c[2]) * y * (1 - z)
        + (c[7] - c[3]) * y * z
    )
    gy = (
        (c[2] - c[0]) * (1 - x) * (1 - z)
        + (c[3] - c[1]) * (1 - x) * z
        + (c[6] - c[4]) * x * (1 - z)
        + (c[7] - c[5]) * x * z
    )
    gz = (
        (c[1] - c[0]) * (1 - x) * (1 - y)
        + (c[3] - c[2]) * (1 - x) * y
        + (c[5] - c[4]) * x * (1 - y)
        + (c[7] - c[6]) * x * y
    )
    return gx, gy, gz


def _field_at(flat, shape, p):
    base, f = _cell(shape, p)
    return _lerp3(_corners(flat, shape, base), f)


def _soa(a):
    return (a[:, 0], a[:, 1], a[:, 2])


def _aos(v):
    return jnp.stack(v, axis=-1)


def _along(o, d, t):
    return tuple(o[a] + t * d[a] for a in range(3))


def sample_field(sf: SurfaceField, points: Float[Array, "*b 3"]) -> Float[Array, " *b"]:
    """Trilinear combined field at object-frame ``points`` (clamped to the grid's box)."""
    g = sf.to_grid(jnp.asarray(points, jnp.float32))
    batch = g.shape[:-1]
    g = jnp.clip(g, 0.0, jnp.asarray(sf.shape, g.dtype) - 1).reshape(-1, 3)
    return _field_at(sf.field.reshape(-1), sf.shape, _soa(g)).reshape(batch)


def _slab(lo, hi, o, d):
    """Entry and exit parameters of rays (SoA) through the box [lo, hi] (per-axis scalars or arrays)."""
    t_near, t_far = None, None
    for a in range(3):
        da = d[a]
        inv = 1.0 / jnp.where(jnp.abs(da) < 1e-12, jnp.where(da < 0, -1e-12, 1e-12), da)
        t1 = (lo[a] - o[a]) * inv
        t2 = (hi[a] - o[a]) * inv
        n, f = jnp.minimum(t1, t2), jnp.maximum(t1, t2)
        t_near = n if t_near is None else jnp.maximum(t_near, n)
        t_far = f if t_far is None else jnp.minimum(t_far, f)
    return t_near, t_far


def _surface_span(sf: SurfaceField, o, d):
    """Parameters (grid units) where rays (SoA, grid units, ``d`` unit) are inside both the box and the
    bounding sphere of the surface cells (entry > exit for a ray that misses). Outside that span every
    lattice sample lies in a cell whose corners are all > 0. The sphere gets a quarter-voxel margin for
    rounding; its chord uses the closest-approach distance (no cancellation of large terms)."""
    b_in, b_out = _slab(sf.box_lo, sf.box_hi, o, d)
    c = tuple((sf.center[a] - sf.origin[a]) * (1.0 / sf.voxel_size) for a in range(3))
    r = sf.radius * (1.0 / sf.voxel_size) + 0.25
    oc = tuple(o[a] - c[a] for a in range(3))
    b = oc[0] * d[0] + oc[1] * d[1] + oc[2] * d[2]
    perp2 = sum((oc[a] - b * d[a]) ** 2 for a in range(3))
    half = jnp.sqrt(jnp.maximum(r * r - perp2, 0.0))
    hits = perp2 <= r * r
    return jnp.maximum(b_in, jnp.where(hits, -b - half, jnp.inf)), jnp.minimum(
        b_out, jnp.where(hits, -b + half, -jnp.inf)
    )


# --- the marcher ------------------------------------------------------------------------------------
def _skip_steps(sf: SurfaceField, p, v, d, inv_d, step: float):
    """Lattice steps (>= 1) from a sample at grid point ``p`` (SoA) whose cell has skip value ``v``: one in
    a surface cell (v == 0), else to the last sample inside the empty box around the cell ((2v - 1)^3
    cells for v > 0) or, farther out (v < 0), the larger of that box at ``skip_cap`` and the brick box."""
    shape, B, cap = sf.shape, sf.brick, sf.skip_cap
    c = [jnp.clip(jnp.floor(p[a]).astype(jnp.int32), 0, shape[a] - 2) for a in range(3)]
    dc = jnp.where(v >= 0, v, cap)
    db = jnp.where(v < 0, -v, 0)
    exit_c = exit_b = None
    for a in range(3):
        pos = d[a] > 0
        tc = (jnp.where(pos, c[a] + dc, c[a] - dc + 1).astype(jnp.float32) - p[a]) * inv_d[a]
        bi = c[a] // B
        tb = (jnp.where(pos, (bi + db) * B, (bi - db + 1) * B).astype(jnp.float32) - p[a]) * inv_d[a]
        exit_c = tc if exit_c is None else jnp.minimum(exit_c, tc)
        exit_b = tb if exit_b is None else jnp.minimum(exit_b, tb)
    exit_t = jnp.where(v < 0, jnp.maximum(exit_c, exit_b), exit_c)
    jump = jnp.floor(jnp.minimum(exit_t, 1e7) * (1.0 / step) - 1e-3).astype(jnp.int32)
    return jnp.where(v != 0, jnp.maximum(jump, 1), 1)


def _march(sf: SurfaceField, o, d, t0, k0, kend, need_positive_before: bool, step: float):
    """March rays (SoA grid units; ``d`` unit) over lattice samples ``t0 + k step``, k in [k0, kend].

    Returns (found, k_lo, k_hi): whether a sample k_hi with field <= 0 was found (with
    ``need_positive_before``: the first one whose previous tested sample k_lo is > 0; without, the first
    one), and the tested sample before it (k_lo = k_hi - 1 unless k_hi is the first sample).

    A vectorised while loop costs every lane the slowest ray's iteration count, so the batch is marched
    in levels of shrinking static size: once at most ``N / 2**l`` rays are still active they are gathered
    (stream compaction) into a batch of that size and marched on, their results scattered back. Which
    lattice samples a ray tests does not depend on the batch it is in, so the results are the same.
    The loop state is small (the candidate sample's index, position and flat cell index, three flags):
    the 8 corners and the skip value of that cell are the only gathers of an iteration.
    """
    shape = sf.shape
    flat = sf.field.reshape(-1)
    sflat = sf.cell_skip.reshape(-1)
    h = float(step)
    N = t0.shape[0]
    inv_d = tuple(1.0 / jnp.where(jnp.abs(d[a]) < 1e-12, 1e-12, d[a]) for a in range(3))
    rays = {"o": tuple(o), "d": tuple(d), "inv_d": inv_d, "t0": t0, "kend": kend}

    def position(r, k):
        return _along(r["o"], r["d"], r["t0"] + jnp.minimum(k, r["kend"]).astype(jnp.float32) * h)

    def fetch(base, p):
        """Field at grid point p (lower corner flat index ``base``) and the skip value of its cell."""
        _, frac = _cell(shape, p)
        f = _lerp3(_corners(flat, shape, base), frac)
        return f, sflat.at[base].get(mode="promise_in_bounds").astype(jnp.int32)

    active = k0 <= kend
    p0 = _along(o, d, t0 + jnp.minimum(k0, jnp.maximum(kend, k0)).astype(jnp.float32) * h)
    f0, v0 = fetch(_cell(shape, p0)[0], p0)
    if need_positive_before:
        found = jnp.zeros_like(active)
    else:
        found = active & (f0 <= 0)
        active = active & ~found
    kn = k0 + _skip_steps(sf, p0, v0, d, inv_d, h)
    pn = position(rays, kn)
    state = {"k": k0, "kn": kn, "p": pn, "base": _cell(shape, pn)[0], "act": active, "found": found, "pos": f0 > 0}

    def body(r, s):
        f, v = fetch(s["base"], s["p"])
        in_range = s["kn"] <= r["kend"]
        neg = f <= 0
        cross = s["act"] & in_range & neg
        if need_positive_before:
            cross = cross & s["pos"]
        move = s["act"] & ~cross
        act = move & in_range
        kn = jnp.where(act, s["kn"] + _skip_steps(sf, s["p"], v, r["d"], r["inv_d"], h), s["kn"])
        p = position(r, kn)
        return {
            "k": jnp.where(move, s["kn"], s["k"]),
            "kn": kn,
            "p": p,
            "base": _cell(shape, p)[0],
            "act": act,
            "found": s["found"] | cross,
            "pos": jnp.where(move, ~neg, s["pos"]),
        }

    cap = int(math.ceil(math.sqrt(3.0) * max(shape) / step)) + 8

    def run(r, s, threshold):
        def cond(c):
            return (c[0] < cap) & (jnp.sum(c[1]["act"], dtype=jnp.int32) > threshold)

        return jax.lax.while_loop(cond, lambda c: (c[0] + 1, body(r, c[1])), (jnp.int32(0), s))[1]

    outs = ("found", "k", "kn")
    sizes = [N]
    while sizes[-1] // _COMPACT >= _MIN_COMPACT:
        sizes.append(sizes[-1] // _COMPACT)
    sizes.append(0)
    state = run(rays, state, sizes[1])
    result = {n: state[n] for n in outs}
    orig = jnp.arange(N, dtype=jnp.int32)
    for M, nxt in itertools.pairwise(sizes):
        idx = jnp.nonzero(state["act"], size=M, fill_value=0)[0]
        valid = jnp.arange(M) < jnp.sum(state["act"], dtype=jnp.int32)
        take = lambda x, idx=idx: x.at[idx].get(mode="promise_in_bounds")
        state = jax.tree_util.tree_map(take, state)
        state["act"] = state["act"] & valid
        rays = jax.tree_util.tree_map(take, rays)
        orig = jnp.where(valid, take(orig), N)
        state = run(rays, state, nxt)
        result = {n: result[n].at[orig].set(state[n], mode="drop") for n in outs}
    return tuple(result[n] for n in outs)


def _refine(sf: SurfaceField, o, d, t_a, t_b, f_a, f_b, n_bisect: int):
    flat = sf.field.reshape(-1)
    shape = sf.shape

    def bisect(_, c):
        t_a, t_b, f_a, f_b = c
        m = 0.5 * (t_a + t_b)
        fm = _field_at(flat, shape, _along(o, d, m))
        neg = fm <= 0
        return (jnp.where(neg, t_a, m), jnp.where(neg, m, t_b), jnp.where(neg, f_a, fm), jnp.where(neg, fm, f_b))

    t_a, t_b, f_a, f_b = jax.lax.fori_loop(0, n_bisect, bisect, (t_a, t_b, f_a, f_b))
    denom = f_a - f_b
    frac = jnp.where(denom > 0, f_a / jnp.where(denom > 0, denom, 1.0), 0.5)
    return t_a + (t_b - t_a) * jnp.clip(frac, 0.0, 1.0)


def _normalized_rays(o_m, d_m):
    norm = jnp.sqrt(d_m[0] ** 2 + d_m[1] ** 2 + d_m[2] ** 2)
    finite = jnp.isfinite(norm) & (norm > 0)
    for a in range(3):
        finite = finite & jnp.isfinite(o_m[a])
    safe = jnp.where(finite, norm, 1.0)
    d = tuple(jnp.where(finite, d_m[a] / safe, 1.0 if a == 2 else 0.0) for a in range(3))
    o = tuple(jnp.where(finite, o_m[a], 0.0) for a in range(3))
    return o, d, finite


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
    o = _soa(jnp.broadcast_to(origins, batch + (3,)).reshape(-1, 3))
    d = _soa(jnp.broadcast_to(directions, batch + (3,)).reshape(-1, 3))
    hit, t, point, normal, var = _cast_soa(sf, o, d, step, n_bisect)
    out = RayHits(hit=hit, t=t, point=_aos(point), normal=_aos(normal), variance=var)
    return jax.tree_util.tree_map(lambda x: x.reshape(batch + x.shape[1:]), out)


def _cast_soa(sf: SurfaceField, o_m, d_m, step, n_bisect):
    """SoA core of :func:`cast_rays`: object-frame (x, y, z) origins/directions of N rays."""
    o, d, found, t_a, t_b = _primary_march(sf, o_m, d_m, step)
    t, point, normal, var = _hit_geometry(sf, o, d, t_a, t_b, n_bisect)
    return found, jnp.where(found, t, jnp.inf), point, normal, jnp.where(found, var, 0.0)


def _primary_march(sf: SurfaceField, o_m, d_m, step):
    """March N rays (object-frame SoA origins, directions) to their first crossing.

    Returns the rays in grid units (origins ``o``, unit directions ``d``), whether each hits, and the
    bracket [t_a, t_b] (grid units along ``d``) of lattice samples around the crossing."""
    o_m, d, finite = _normalized_rays(o_m, d_m)
    vs = sf.voxel_size
    o = tuple((o_m[a] - sf.origin[a]) * (1.0 / vs) for a in range(3))
    upper = [n - 1.0 for n in sf.shape]
    t_in, t_out = _slab([0.0, 0.0, 0.0], upper, o, d)
    t0 = jnp.maximum(t_in, 0.0)
    h = jnp.float32(step)
    kmax = jnp.floor((t_out - t0) * (1.0 / h)).astype(jnp.int32)
    kmax = jnp.where((t_in <= t_out) & (t_out >= 0) & finite & sf.has_surface, kmax, -1)
    b_in, b_out = _surface_span(sf, o, d)
    k0 = jnp.maximum(jnp.floor((b_in - t0) * (1.0 / h)).astype(jnp.int32) - 1, 0)
    kend = jnp.minimum(kmax, jnp.floor((b_out - t0) * (1.0 / h)).astype(jnp.int32) + 1)
    kend = jnp.where(b_in <= b_out, kend, -1)
    found, k_lo, k_hi = _march(sf, o, d, t0, k0, kend, True, step)
    return o, d, found, t0 + k_lo.astype(jnp.float32) * h, t0 + k_hi.astype(jnp.float32) * h


def _hit_geometry(sf: SurfaceField, o, d, t_a, t_b, n_bisect):
    """Refine brackets [t_a, t_b] (grid units, from :func:`_primary_march`) to the crossing: its
    distance (m), point (object frame), outward unit normal and interpolated variance (m^2)."""
    flat = sf.field.reshape(-1)
    f_lo, f_hi = _field_at(flat, sf.shape, _along(o, d, t_a)), _field_at(flat, sf.shape, _along(o, d, t_b))
    t_hit = _refine(sf, o, d, t_a, t_b, f_lo, f_hi, n_bisect)
    p = _along(o, d, t_hit)
    base, f = _cell(sf.shape, p)
    grad = _grad3(_corners(flat, sf.shape, base), f)
    var = 1.0 / _lerp3(
        [1.0 / v for v in _corners(sf.variance.reshape(-1), sf.shape, base)], f
    )  # surface.interpolated_variance's rule
    gnorm = jnp.sqrt(grad[0] ** 2 + grad[1] ** 2 + grad[2] ** 2)
    good = gnorm > 1e-12
    inv = 1.0 / jnp.where(good, gnorm, 1.0)
    normal = tuple(jnp.where(good, grad[a] * inv, -d[a]) for a in range(3))
    vs = sf.voxel_size
    point = tuple(sf.origin[a] + p[a] * vs for a in range(3))
    return t_hit * vs, point, normal, var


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
    s = _soa(jnp.broadcast_to(starts, batch + (3,)).reshape(-1, 3))
    e = _soa(jnp.broadcast_to(ends, batch + (3,)).reshape(-1, 3))
    return _blocked_soa(sf, s, e, offset, step).reshape(batch)


def _blocked_soa(sf: SurfaceField, s_m, e_m, offset, step):
    vs = sf.voxel_size
    o = tuple((s_m[a] - sf.origin[a]) * (1.0 / vs) for a in range(3))
    v = tuple((e_m[a] - s_m[a]) * (1.0 / vs) for a in range(3))
    length = jnp.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
    o, d, ok = _normalized_rays(o, v)
    upper = [n - 1.0 for n in sf.shape]
    h = jnp.float32(step)
    t0 = jnp.full_like(length, offset)
    t_in, t_out = _slab([0.0, 0.0, 0.0], upper, o, d)
    t_stop = jnp.minimum(jnp.where(ok, length, 0.0), t_out)
    kmax = jnp.floor((t_stop - t0) * (1.0 / h)).astype(jnp.int32)
    kmax = jnp.where(ok & (t_in <= t_out) & (t_in <= t0) & sf.has_surface, kmax, -1)
    b_in, b_out = _surface_span(sf, o, d)
    k0 = jnp.maximum(jnp.floor((b_in - t0) * (1.0 / h)).astype(jnp.int32) - 1, 0)
    kend = jnp.minimum(kmax, jnp.floor((b_out - t0) * (1.0 / h)).astype(jnp.int32) + 1)
    kend = jnp.where(b_in <= b_out, kend, -1)
    found, *_ = _march(sf, o, d, t0, k0, kend, False, step)
    return found
