"""The ray-marching kernels of the combined field, shared by ``nbvjax.raycast`` and ``nbvjax.gain``.

A :class:`SurfaceField` (built by ``nbvjax.raycast.surface_field``) is marched on the lattice
``t_k = t_0 + k h`` with empty-space skipping and stream compaction (the rule is documented in
``nbvjax.raycast``). Everything here works on rays in structure-of-arrays form: a vector is an
(x, y, z) tuple of (N,) arrays (:func:`to_soa` / :func:`to_aos` convert from / to (N, 3)).

* :func:`primary_march`: object-frame rays to the bracket of their first crossing;
* :func:`hit_geometry`: a bracket refined to the hit's distance, point, normal and variance;
* :func:`cast_soa`: both, as ``nbvjax.raycast.cast_rays`` returns them;
* :func:`blocked_soa`: the projector-visibility test of segments (``nbvjax.raycast.segment_blocked``);
* :func:`field_at`: the trilinear field at grid points.

Frames and units: object-frame rays, points and normals (m); grid units (voxels) inside the marcher.
"""

from __future__ import annotations

import functools
import itertools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

__all__ = [
    "SurfaceField",
    "blocked_soa",
    "cast_soa",
    "field_at",
    "hit_geometry",
    "primary_march",
    "to_aos",
    "to_soa",
]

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
        nx, ny, nz = self.field.shape
        return nx, ny, nz

    def to_grid(self, points: Float[Array, "*b 3"]) -> Float[Array, "*b 3"]:
        """Object-frame points (m) to grid coordinates (voxels; integers at voxel centres)."""
        return (points - self.origin) / self.voxel_size

    def to_object(self, grid: Float[Array, "*b 3"]) -> Float[Array, "*b 3"]:
        return self.origin + grid * self.voxel_size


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


def field_at(flat, shape, p):
    """Trilinear field (``flat``: the grid of ``shape`` flattened) at grid points ``p`` (SoA, in the grid)."""
    base, f = _cell(shape, p)
    return _lerp3(_corners(flat, shape, base), f)


def to_soa(a):
    """(N, 3) -> (x, y, z) tuple of (N,) arrays."""
    return (a[:, 0], a[:, 1], a[:, 2])


def to_aos(v):
    """(x, y, z) tuple of (N,) arrays -> (N, 3)."""
    return jnp.stack(v, axis=-1)


def _along(o, d, t):
    return tuple(o[a] + t * d[a] for a in range(3))


def _slab(lo, hi, o, d):
    """Entry and exit parameters of rays (SoA) through the box [lo, hi] (per-axis scalars or arrays)."""
    near, far = [], []
    for a in range(3):
        da = d[a]
        inv = 1.0 / jnp.where(jnp.abs(da) < 1e-12, jnp.where(da < 0, -1e-12, 1e-12), da)
        t1 = (lo[a] - o[a]) * inv
        t2 = (hi[a] - o[a]) * inv
        near.append(jnp.minimum(t1, t2))
        far.append(jnp.maximum(t1, t2))
    return functools.reduce(jnp.maximum, near), functools.reduce(jnp.minimum, far)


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
    to_cell_box, to_brick_box = [], []
    for a in range(3):
        pos = d[a] > 0
        to_cell_box.append((jnp.where(pos, c[a] + dc, c[a] - dc + 1).astype(jnp.float32) - p[a]) * inv_d[a])
        bi = c[a] // B
        to_brick_box.append((jnp.where(pos, (bi + db) * B, (bi - db + 1) * B).astype(jnp.float32) - p[a]) * inv_d[a])
    exit_c = functools.reduce(jnp.minimum, to_cell_box)
    exit_b = functools.reduce(jnp.minimum, to_brick_box)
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
    grid = (sf.field.reshape(-1), sf.cell_skip.reshape(-1))
    h = float(step)
    inv_d = tuple(1.0 / jnp.where(jnp.abs(d[a]) < 1e-12, 1e-12, d[a]) for a in range(3))
    rays = {"o": tuple(o), "d": tuple(d), "inv_d": inv_d, "t0": t0, "kend": kend}
    state = _march_start(sf, grid, rays, k0, need_positive_before, h)
    cap = int(math.ceil(math.sqrt(3.0) * max(sf.shape) / step)) + 8

    def body(r, s):
        return _march_step(sf, grid, r, s, need_positive_before, h)

    return _march_levels(rays, state, body, cap)


def _sample_position(r, k, h: float):
    """Grid point of lattice sample ``k`` (clamped to ``kend``) of rays ``r``."""
    return _along(r["o"], r["d"], r["t0"] + jnp.minimum(k, r["kend"]).astype(jnp.float32) * h)


def _fetch(sf: SurfaceField, grid, base, p):
    """Field at grid point p (lower corner flat index ``base``) and the skip value of its cell."""
    flat, sflat = grid
    _, frac = _cell(sf.shape, p)
    f = _lerp3(_corners(flat, sf.shape, base), frac)
    return f, sflat.at[base].get(mode="promise_in_bounds").astype(jnp.int32)


def _march_start(sf: SurfaceField, grid, rays, k0, need_positive_before: bool, h: float):
    """The loop state after testing each ray's first sample ``k0``: the candidate sample ``kn`` (its grid
    point ``p`` and cell ``base``), the last tested sample ``k``, flags active/found/positive-before."""
    shape = sf.shape
    o, d, t0, kend = rays["o"], rays["d"], rays["t0"], rays["kend"]
    active = k0 <= kend
    p0 = _along(o, d, t0 + jnp.minimum(k0, jnp.maximum(kend, k0)).astype(jnp.float32) * h)
    f0, v0 = _fetch(sf, grid, _cell(shape, p0)[0], p0)
    if need_positive_before:
        found = jnp.zeros_like(active)
    else:
        found = active & (f0 <= 0)
        active = active & ~found
    kn = k0 + _skip_steps(sf, p0, v0, d, rays["inv_d"], h)
    pn = _sample_position(rays, kn, h)
    return {"k": k0, "kn": kn, "p": pn, "base": _cell(shape, pn)[0], "act": active, "found": found, "pos": f0 > 0}


def _march_step(sf: SurfaceField, grid, r, s, need_positive_before: bool, h: float):
    """One iteration: test the candidate sample, then skip ahead (active rays) or stop (a crossing)."""
    f, v = _fetch(sf, grid, s["base"], s["p"])
    in_range = s["kn"] <= r["kend"]
    neg = f <= 0
    cross = s["act"] & in_range & neg
    if need_positive_before:
        cross = cross & s["pos"]
    move = s["act"] & ~cross
    act = move & in_range
    kn = jnp.where(act, s["kn"] + _skip_steps(sf, s["p"], v, r["d"], r["inv_d"], h), s["kn"])
    p = _sample_position(r, kn, h)
    return {
        "k": jnp.where(move, s["kn"], s["k"]),
        "kn": kn,
        "p": p,
        "base": _cell(sf.shape, p)[0],
        "act": act,
        "found": s["found"] | cross,
        "pos": jnp.where(move, ~neg, s["pos"]),
    }


def _march_levels(rays, state, body, cap: int):
    """Run ``body`` (at most ``cap`` iterations) in levels of shrinking static size, compacting the still
    active rays between levels; returns (found, k, kn) per ray."""
    N = rays["t0"].shape[0]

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
        fm = field_at(flat, shape, _along(o, d, m))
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


def cast_soa(sf: SurfaceField, o_m, d_m, step, n_bisect):
    """SoA core of ``nbvjax.raycast.cast_rays``: object-frame (x, y, z) origins/directions of N rays ->
    (hit, t (m, inf on a miss), point, normal, variance (m^2, 0 on a miss))."""
    o, d, found, t_a, t_b = primary_march(sf, o_m, d_m, step)
    t, point, normal, var = hit_geometry(sf, o, d, t_a, t_b, n_bisect)
    return found, jnp.where(found, t, jnp.inf), point, normal, jnp.where(found, var, 0.0)


def primary_march(sf: SurfaceField, o_m, d_m, step):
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


def hit_geometry(sf: SurfaceField, o, d, t_a, t_b, n_bisect):
    """Refine brackets [t_a, t_b] (grid units, from :func:`primary_march`) to the crossing: its
    distance (m), point (object frame), outward unit normal and interpolated variance (m^2)."""
    flat = sf.field.reshape(-1)
    f_lo, f_hi = field_at(flat, sf.shape, _along(o, d, t_a)), field_at(flat, sf.shape, _along(o, d, t_b))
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


def blocked_soa(sf: SurfaceField, s_m, e_m, offset, step):
    """SoA core of ``nbvjax.raycast.segment_blocked``: object-frame segment starts and ends (SoA)."""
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
