"""Capsules (the robot links' collision primitives; a ball when the segment has no length), cast in
closed form: ray-sphere and ray-cylinder quadratics with the discriminant from a cross product
(Lagrange's identity), which keeps float32 accurate; segment tests minimise the squared distance along
the segment, with the closest point's offset formed explicitly (~0.1 um in float32)."""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np

from nbvjax.sim.render.numerics import F32, c32, closest_offset, dot3, lin, norm2
from nbvjax.sim.render.part import CUBE, Part
from nbvjax.sim.render.windows import area, union

__all__ = [
    "CapsulePart",
    "SegmentConstants",
    "capsule_normals",
    "capsule_segments_hit",
    "capsules_segments_hit",
    "segment_meets_sphere",
    "sphere_entry",
]


def sphere_entry(x, y, A, c, r2):
    """Entry parameter t (z-depth) of the camera rays (x, y, 1) into the sphere (centre ``c``, radius^2
    ``r2``), NaN on a miss, and d . c. The discriminant is A r^2 - |d x c|^2 (Lagrange's identity), which
    keeps float32 accurate where (d . c)^2 - A (|c|^2 - r^2) would cancel."""
    dc = lin(x, y, c[0], c[1], c[2])
    k = y * F32(c[2])
    k -= F32(c[1])
    k *= k
    m = x * F32(c[2])
    m -= F32(c[0])
    m *= m
    k += m
    m = lin(x, y, c[1], -c[0], 0.0)
    m *= m
    k += m
    np.multiply(A, F32(r2), out=m)
    m -= k
    np.sqrt(m, out=m)
    t = dc - m
    t /= A
    return t, dc


def segment_meets_sphere(sx, sy, sz, A, smax, w, r2):
    """Does the segment w + s d, s in [0, smax], meet the ball of radius^2 ``r2`` about the origin?
    (d = (sx, sy, sz), A = |d|^2; w the start relative to the centre.) The closest point's offset is
    formed explicitly, so float32 resolves the distance to ~0.1 um."""
    s = dot3(sx, sy, sz, w)
    s /= A
    np.negative(s, out=s)
    np.maximum(s, 0.0, out=s)
    np.minimum(s, smax, out=s)
    return norm2(closest_offset(sx, sy, sz, s, w)) <= c32(r2)


@functools.lru_cache(maxsize=8)
def _steps(pieces):
    """(pieces + 1, 1) parameters 0 .. 1 of the points splitting a segment into ``pieces`` (read-only)."""
    steps = np.linspace(0.0, 1.0, pieces + 1)[:, None]
    steps.flags.writeable = False
    return steps


class SegmentConstants(NamedTuple):
    """The float32 constants of ``capsule_segments_hit`` for segments starting at a point o, either of one
    capsule (``wa``, ``wb``, ``u`` (3,), the rest scalars) or one column per segment (``wa``, ``wb``, ``u``
    (3, n), the rest (n,)): o - a, o - b, the unit axis u, -w.u, length - w.u, w.u (w = o - a), radius^2."""

    wa: np.ndarray
    wb: np.ndarray
    u: np.ndarray
    m_wu: np.ndarray | np.float32
    l_wu: np.ndarray | np.float32
    wu: np.ndarray | np.float32
    r2: np.ndarray | np.float32


class CapsulePart(Part):
    """The capsule of radius ``radius`` about the segment ``a`` - ``b`` (camera frame)."""

    def __init__(self, index, label, a, b, radius):
        super().__init__(index, label)
        self.a, self.b, self.radius = a, b, radius
        self.r2 = radius * radius
        axis = b - a
        self.axis = axis
        self.length = float(np.linalg.norm(axis))
        self.L2 = float(axis @ axis)
        if self.length > 0:
            self.u = axis / self.length
            self.au = float(a @ self.u)  # the axial coordinate of the camera centre is -au
            u = self.u
            self.v = np.array(
                [a[1] * u[2] - a[2] * u[1], a[2] * u[0] - a[0] * u[2], a[0] * u[1] - a[1] * u[0]]
            )  # a x u
        self.pieces = max(1, min(4, int(self.length / max(radius, 1e-9))))
        self._table = None
        self._steps = _steps(self.pieces)

    def hull_sets(self, shift):
        """The cubes around the balls at n + 1 points along the segment (8, 3 each)."""
        a, b = (self.a, self.b) if shift is None else (self.a - shift, self.b - shift)
        points = a + self._steps * (b - a)
        return points[:, None, :] + self.radius * CUBE

    def combine(self, rects, intr):
        """Windows covering the capsule's image: one, or one per piece of a long capsule's segment when
        that covers fewer pixels (the whole capsule is cast in each)."""
        whole = None
        for r in rects:
            whole = union(whole, r)
        n = self.pieces
        if n == 1 or whole is None:
            return [whole] if whole is not None else []
        pieces = [union(rects[i], rects[i + 1]) for i in range(n)]
        pieces = [p for p in pieces if p is not None]
        if sum(area(p) for p in pieces) >= 0.8 * area(whole):
            return [whole]
        return pieces

    def z_min(self):
        return min(self.a[2], self.b[2]) - self.radius

    def cast(self, x, y, A):
        t, dca = sphere_entry(x, y, A, self.a, self.r2)
        if self.length > 0:
            tb, _ = sphere_entry(x, y, A, self.b, self.r2)
            np.fmin(t, tb, out=t)
            np.fmin(t, self._cylinder_entry(x, y, A, dca), out=t)
        np.copyto(t, np.inf, where=~(t > 0))
        return t, None

    def _cylinder_entry(self, x, y, A, dca):
        """Entry parameter of the rays into the finite cylinder, NaN on a miss. Infinite cylinder:
        |d_perp|^2 t^2 - 2 (d_perp . a_perp) t + ... ; discriminant from d . (a x u)."""
        du = lin(x, y, self.u[0], self.u[1], self.u[2])
        Ac = A - du * du
        cross = lin(x, y, self.v[0], self.v[1], self.v[2])
        cross *= cross
        disc = Ac * F32(self.r2)
        disc -= cross
        np.sqrt(disc, out=disc)
        tc = du * F32(self.au)
        np.subtract(dca, tc, out=tc)
        tc -= disc
        tc /= Ac
        axial = tc * du
        axial -= F32(self.au)  # axial coordinate of the hit point from a
        outside = ~((axial >= 0) & (axial <= F32(self.length)))
        np.copyto(tc, np.nan, where=outside)
        return tc

    def normals(self, hits, index, t, x, y):
        """Outward normal at p = t d: from the nearest point of the segment."""
        a, axis = self.a, self.axis
        p = [t * x - F32(a[0]), t * y - F32(a[1]), t - F32(a[2])]
        if self.L2 > 0:
            s = dot3(p[0], p[1], p[2], axis / self.L2)
            np.clip(s, 0.0, 1.0, out=s)
            for k in range(3):
                p[k] -= s * F32(axis[k])
        inv = p[0] * p[0]
        inv += p[1] * p[1]
        inv += p[2] * p[2]
        np.sqrt(inv, out=inv)
        np.divide(1.0, inv, out=inv)
        return p[0] * inv, p[1] * inv, p[2] * inv

    def segment_constants(self, o) -> SegmentConstants:
        """The ``SegmentConstants`` of this capsule (segment length > 0) for segments starting at ``o``
        (camera frame)."""
        wa = np.asarray(o, np.float64) - self.a
        wu = float(wa @ self.u)
        return SegmentConstants(
            wa.astype(np.float32),
            (np.asarray(o, np.float64) - self.b).astype(np.float32),
            self.u.astype(np.float32),
            F32(-wu),
            F32(self.length - wu),
            F32(wu),
            F32(self.r2),
        )

    def segment_table(self, o) -> np.ndarray:
        """``segment_constants`` as one float32 column (13,), cached for the last ``o`` (the projector: the
        same for every band of a frame)."""
        key = tuple(np.asarray(o, np.float64))
        cached = self._table
        if cached is None or cached[0] != key:
            wa, wb, u, *rest = self.segment_constants(o)
            cached = self._table = key, np.concatenate([wa, wb, u, np.array(rest, np.float32)])
        return cached[1]

    def blocks(self, o, sx, sy, sz, A, smax):
        if self.length == 0:
            wa = (np.asarray(o, np.float64) - self.a).astype(np.float32)
            return segment_meets_sphere(sx, sy, sz, A, smax, wa, F32(self.r2))
        return capsule_segments_hit(sx, sy, sz, A, smax, self.segment_constants(o))


def capsule_segments_hit(sx, sy, sz, A, smax, c: SegmentConstants):
    """Do the segments o + s d, s in [0, smax] (d = (sx, sy, sz), A = |d|^2), meet a capsule: the union of
    its end balls and its finite cylinder (each test minimises the squared distance along the segment)?
    ``c``: the capsule's constants for o, of one capsule or aligned with the segments (the same arithmetic
    element by element)."""
    hit = segment_meets_sphere(sx, sy, sz, A, smax, c.wa, c.r2)
    hit |= segment_meets_sphere(sx, sy, sz, A, smax, c.wb, c.r2)
    # The finite cylinder: the segment's part inside the slab 0 <= axial coordinate <= length,
    # and on it the point nearest the axis (minimising the squared distance to the axis).
    du = dot3(sx, sy, sz, c.u)
    inv = np.divide(1.0, du)
    s0 = inv * c.m_wu
    s1 = inv * c.l_wu
    lo = np.fmin(s0, s1)
    hi = np.fmax(s1, s0, out=s1)
    np.maximum(lo, 0.0, out=lo)
    np.minimum(hi, smax, out=hi)
    Ac = du * du
    np.subtract(A, Ac, out=Ac)
    np.maximum(Ac, 1e-30, out=Ac)
    s = dot3(sx, sy, sz, c.wa)
    s -= du * c.wu  # d_perp . w_perp
    s /= Ac
    np.negative(s, out=s)
    np.maximum(s, lo, out=s)
    np.minimum(s, hi, out=s)
    q = closest_offset(sx, sy, sz, s, c.wa)
    qu = dot3(q[0], q[1], q[2], c.u)
    for k in range(3):
        q[k] -= qu * c.u[k]
    cyl = norm2(q) <= c.r2
    cyl &= lo <= hi
    hit |= cyl
    return hit


def capsules_segments_hit(o, capsules, index_lists, flat):
    """``capsule_segments_hit`` for several capsules (segment length > 0) in one vectorised pass: capsule k
    is tested on the segments at the flat band indices ``index_lists[k]`` (``flat``: the band's sx, sy, sz,
    A, smax flattened). Returns the indices and whether each segment is blocked."""
    rows = np.concatenate(index_lists)
    g = [np.take(a, rows) for a in flat]
    table = np.stack([c.segment_table(o) for c in capsules], axis=1)  # (13, capsules)
    p = np.repeat(table, [len(r) for r in index_lists], axis=1)  # (13, segments): each segment's capsule constants
    consts = SegmentConstants(p[0:3], p[3:6], p[6:9], p[9], p[10], p[11], p[12])
    return rows, capsule_segments_hit(g[0], g[1], g[2], g[3], g[4], consts)


def capsule_normals(parts, best_t, best, x, y, normals, rows):
    """Write the outward unit normals of the pixels among the flat band indices ``rows`` (repeats allowed)
    whose nearest hit ``best`` is a capsule into ``normals`` (all capsules in one pass, each pixel with its
    capsule's constants; the arithmetic of ``CapsulePart.normals``, a ball's projection onto its segment
    being a no-op). ``x``, ``y``: the band's ray coordinates, flattened."""
    is_capsule = np.array([False] + [isinstance(p, CapsulePart) for p in parts])
    rows = rows[np.take(is_capsule, np.take(best, rows).astype(np.intp) + 1)]
    if not rows.size:
        return
    table = np.zeros((9, len(parts)), np.float32)  # a, axis / |axis|^2, axis per part (0 for balls)
    for p in parts:
        if isinstance(p, CapsulePart):
            table[0:3, p.index] = p.a
            if p.L2 > 0:
                table[3:6, p.index] = p.axis / p.L2
                table[6:9, p.index] = p.axis
    c = np.take(table, np.take(best, rows), axis=1)
    t = np.take(best_t, rows)
    p = [t * np.take(x, rows) - c[0], t * np.take(y, rows) - c[1], t - c[2]]
    s = dot3(p[0], p[1], p[2], c[3:6])
    np.clip(s, 0.0, 1.0, out=s)
    for k in range(3):
        p[k] -= s * c[6 + k]
    inv = norm2(p)
    np.sqrt(inv, out=inv)
    np.divide(1.0, inv, out=inv)
    for n, v in zip(normals, p):
        n.reshape(-1)[rows] = v * inv
