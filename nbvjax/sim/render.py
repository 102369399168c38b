"""Depth rendering of a ``Scene`` by exact ray casting (Embree), with the PrimeSense measurement model.

Per pixel (OpenCV camera frame, z-depth in metres):

1. A camera ray through the pixel centre is cast against every body (object, hand, arm, table, room);
   the nearest hit is kept. Bodies with ``Primitives`` (robot links, table, room) are intersected in
   closed form (ray-capsule quadratics with the discriminant from a cross product, box slabs; from
   inside a box, 1/t is the maximum of three functions linear in the ray), each part only over the
   pixel windows its bounds project to (a long capsule over one window per piece of its segment).
   Mesh bodies (the object) are cast with Embree over their window and the hit is re-intersected with
   its triangle's plane in float64 (Embree works in float32). Per-pixel arrays are float32: depth
   (the output type) keeps ~1e-7 relative precision, incidence angles come from |n + r^|, which stays
   accurate at small angles, and the projector tests form closest-point offsets explicitly (~0.1 um).
2. Dropouts: no hit; incidence angle theta (ray vs surface normal) above ``sensor.max_incidence``; the
   hit point not lit by the projector (it sits ``sensor.baseline`` m along camera +x): a ray from the
   projector centre to the point is blocked, or meets the surface beyond ``max_incidence``; the measured
   z outside ``[min_range, max_range]``.
3. Noise (``noise=True``, seedable with a numpy Generator or int seed):
   * lateral: each pixel's ray is jittered by a 2D Gaussian offset e * sigma_L(theta) pixels
     (``sensor.lateral_sigma_px``) with e ~ N(0, I) clipped to 4 sigma. The jittered ray with
     sigma_L(0) is cast; its hit triangle's plane is then re-intersected by the ray jittered with
     sigma_L(theta) at that hit's theta (exact on planar patches; sigma_L(theta) - sigma_L(0) < 0.2 px
     up to 75 deg, so elsewhere a sub-0.2-px planar extrapolation). The depth is stored at the
     original pixel, which is what displaces the point laterally.
   * axial: z += sigma_z(z, theta) * N(0, 1) (``sensor.axial_sigma``) with theta the true incidence.

Labels (``bodies.NONE/OBJECT/HAND/ARM/TABLE/ROOM``) name what the camera ray hit first, whether or
not a depth came back; ``status`` says why a pixel has no depth.

Every per-pixel stage runs over bands of ``BAND_ROWS`` image rows, which a small thread pool renders
concurrently (``render(threads=...)``, default ``default_threads()``; NumPy and Embree release the GIL).
Each band draws its noise from its own SFC64 stream, spawned from one draw of the caller's seed or
Generator, so a frame depends on the seed only, not on the thread count. On glibc the first ``render``
asks malloc to keep freed memory in its heaps (``_keep_heap``), which saves the page faults of
re-touching the per-band temporaries every frame.
"""

from __future__ import annotations

import functools
import itertools
import math
import os
import threading
from concurrent.futures import ThreadPoolExecutor, wait
from dataclasses import dataclass

import numpy as np

from nbvjax._checks import require
from nbvjax.sensor import DepthSensor
from nbvjax.sim.scene import Scene

VALID, MISS, GRAZING, SHADOW, PROJECTOR_GRAZING, OUT_OF_RANGE = 0, 1, 2, 3, 4, 5
STATUS_NAMES = {
    VALID: "valid",
    MISS: "miss",
    GRAZING: "grazing",
    SHADOW: "projector shadow",
    PROJECTOR_GRAZING: "projector grazing",
    OUT_OF_RANGE: "out of range",
}
SHADOW_MARGIN = 2e-4  # m: a projector ray counts as blocked only by geometry this far before the point
_JITTER_CLIP = 4.0


@dataclass(frozen=True)
class Frame:
    """One rendered depth frame.

    depth (H, W) float32 z-depth in metres, 0 where invalid; labels (H, W) int8 (first camera hit);
    status (H, W) int8 (``VALID`` or the dropout reason); incidence (H, W) float32, the incidence angle
    (rad) of the hit, NaN on a miss; T_world_cam (4, 4) float64, the true camera pose.
    """

    depth: np.ndarray
    labels: np.ndarray
    status: np.ndarray
    incidence: np.ndarray
    T_world_cam: np.ndarray


def _as_rng(rng) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or isinstance(rng, (int, np.integer)):
        return np.random.default_rng(rng)
    raise ValueError(f"rng must be a numpy Generator, an int seed or None, got {type(rng).__name__}")


_EPS_Z = 1e-6
_F32 = np.float32
_CUBE = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float64)


def _rects(points, intr, margin):
    """Pixel windows (r0, r1, c0, c1) holding the projections of each point set ``points`` (K, P, 3,
    camera frame), widened by ``margin``: the whole image if a set has a point at or behind the camera
    plane, None if all its points are behind or its window is empty. Conservative for the convex hull
    of each set when all its points are in front."""
    h, w = intr.height, intr.width
    z = points[..., 2]
    front = z > _EPS_Z
    zs = np.where(front, z, 1.0)
    u = intr.fx * points[..., 0] / zs + intr.cx
    v = intr.fy * points[..., 1] / zs + intr.cy
    r0 = np.maximum(0, np.floor(v.min(axis=1)).astype(np.int64) - margin)
    r1 = np.minimum(h, np.ceil(v.max(axis=1)).astype(np.int64) + margin + 1)
    c0 = np.maximum(0, np.floor(u.min(axis=1)).astype(np.int64) - margin)
    c1 = np.minimum(w, np.ceil(u.max(axis=1)).astype(np.int64) + margin + 1)
    out = []
    for some, every, a, b, c, d in zip(
        front.any(axis=1).tolist(), front.all(axis=1).tolist(), r0.tolist(), r1.tolist(), c0.tolist(), c1.tolist()
    ):
        if not some:
            out.append(None)
        elif not every:
            out.append((0, h, 0, w))
        elif a >= b or c >= d:
            out.append(None)
        else:
            out.append((a, b, c, d))
    return out


def _union(a, b):
    if a is None or b is None:
        return a if b is None else b
    return min(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), max(a[3], b[3])


def _intersect(a, b):
    if a is None or b is None:
        return None
    r = max(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), min(a[3], b[3])
    return r if r[0] < r[1] and r[2] < r[3] else None


def _area(r):
    return 0 if r is None else (r[1] - r[0]) * (r[3] - r[2])


def _lin(x, y, a, b, c):
    """a x + b y + c (float32 arrays ``x``, ``y``; scalars)."""
    out = x * _F32(a)
    out += y * _F32(b)
    out += _F32(c)
    return out


def _c32(v):
    """A constant as float32: scalars converted, arrays (already float32, one value per element) as they are."""
    return v if isinstance(v, np.ndarray) else _F32(v)


def _dot3(sx, sy, sz, v):
    """sx v0 + sy v1 + sz v2 (float32; ``v`` scalars or per-element arrays)."""
    out = sx * _c32(v[0])
    out += sy * _c32(v[1])
    out += sz * _c32(v[2])
    return out


class _Part:
    """One thing the renderer intersects, in the camera frame of the current frame.

    ``cast(x, y, A)`` gives the z-depth of the first hit of the camera rays (x, y, 1) (``A`` = x^2 + y^2 + 1)
    over a window, inf on a miss, float32, and what ``normals`` needs about the hits (face codes, triangle
    ids or None); ``normals(hits, index, t, x, y)`` the camera-facing unit normals of the hits at the flat
    window indices ``index`` (None: all) of that ``cast``, whose t, x and y are given;
    ``blocks`` whether segments from a
    point cross the part. Parts keep no per-cast state, so bands of one frame can be cast concurrently.
    """

    convex = True  # a convex part cannot shadow the points on its own surface from the projector

    def __init__(self, index: int, label: int):
        self.index, self.label = index, label


def _sphere_entry(x, y, A, c, r2):
    """Entry parameter t (z-depth) of the camera rays (x, y, 1) into the sphere (centre ``c``, radius^2
    ``r2``), NaN on a miss, and d . c. The discriminant is A r^2 - |d x c|^2 (Lagrange's identity), which
    keeps float32 accurate where (d . c)^2 - A (|c|^2 - r^2) would cancel."""
    dc = _lin(x, y, c[0], c[1], c[2])
    k = y * _F32(c[2])
    k -= _F32(c[1])
    k *= k
    m = x * _F32(c[2])
    m -= _F32(c[0])
    m *= m
    k += m
    m = _lin(x, y, c[1], -c[0], 0.0)
    m *= m
    k += m
    np.multiply(A, _F32(r2), out=m)
    m -= k
    np.sqrt(m, out=m)
    t = dc - m
    t /= A
    return t, dc


def _closest_offset(sx, sy, sz, s, w):
    """w + s d: the point at parameter s of the segments, relative to a reference point (float32)."""
    return [sx * s + _c32(w[0]), sy * s + _c32(w[1]), sz * s + _c32(w[2])]


def _norm2(q):
    out = q[0] * q[0]
    out += q[1] * q[1]
    out += q[2] * q[2]
    return out


def _segment_meets_sphere(sx, sy, sz, A, smax, w, r2):
    """Does the segment w + s d, s in [0, smax], meet the ball of radius^2 ``r2`` about the origin?
    (d = (sx, sy, sz), A = |d|^2; w the start relative to the centre.) The closest point's offset is
    formed explicitly, so float32 resolves the distance to ~0.1 um."""
    s = _dot3(sx, sy, sz, w)
    s /= A
    np.negative(s, out=s)
    np.maximum(s, 0.0, out=s)
    np.minimum(s, smax, out=s)
    return _norm2(_closest_offset(sx, sy, sz, s, w)) <= _c32(r2)


@functools.lru_cache(maxsize=8)
def _steps(pieces):
    """(pieces + 1, 1) parameters 0 .. 1 of the points splitting a segment into ``pieces`` (read-only)."""
    steps = np.linspace(0.0, 1.0, pieces + 1)[:, None]
    steps.flags.writeable = False
    return steps


class _CapsulePart(_Part):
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
        """Point sets (8, 3) whose hulls cover the part (see ``_windows``): the cubes around the balls at
        n + 1 points along the segment."""
        a, b = (self.a, self.b) if shift is None else (self.a - shift, self.b - shift)
        points = a + self._steps * (b - a)
        return points[:, None, :] + self.radius * _CUBE

    def combine(self, rects, intr):
        """Windows covering the capsule's image: one, or one per piece of a long capsule's segment when
        that covers fewer pixels (the whole capsule is cast in each)."""
        whole = None
        for r in rects:
            whole = _union(whole, r)
        n = self.pieces
        if n == 1 or whole is None:
            return [whole] if whole is not None else []
        pieces = [_union(rects[i], rects[i + 1]) for i in range(n)]
        pieces = [p for p in pieces if p is not None]
        if sum(_area(p) for p in pieces) >= 0.8 * _area(whole):
            return [whole]
        return pieces

    def z_min(self):
        return min(self.a[2], self.b[2]) - self.radius

    def cast(self, x, y, A):
        t, dca = _sphere_entry(x, y, A, self.a, self.r2)
        if self.length > 0:
            tb, _ = _sphere_entry(x, y, A, self.b, self.r2)
            np.fmin(t, tb, out=t)
            # Infinite cylinder: |d_perp|^2 t^2 - 2 (d_perp . a_perp) t + ... ; discriminant from d . (a x u).
            du = _lin(x, y, self.u[0], self.u[1], self.u[2])
            Ac = A - du * du
            lin = _lin(x, y, self.v[0], self.v[1], self.v[2])
            lin *= lin
            disc = Ac * _F32(self.r2)
            disc -= lin
            np.sqrt(disc, out=disc)
            tc = du * _F32(self.au)
            np.subtract(dca, tc, out=tc)
            tc -= disc
            tc /= Ac
            axial = tc * du
            axial -= _F32(self.au)  # axial coordinate of the hit point from a
            outside = ~((axial >= 0) & (axial <= _F32(self.length)))
            np.copyto(tc, np.nan, where=outside)
            np.fmin(t, tc, out=t)
        np.copyto(t, np.inf, where=~(t > 0))
        return t, None

    def normals(self, hits, index, t, x, y):
        """Outward normal at p = t d: from the nearest point of the segment."""
        a, axis = self.a, self.axis
        p = [t * x - _F32(a[0]), t * y - _F32(a[1]), t - _F32(a[2])]
        if self.L2 > 0:
            s = _dot3(p[0], p[1], p[2], axis / self.L2)
            np.clip(s, 0.0, 1.0, out=s)
            for k in range(3):
                p[k] -= s * _F32(axis[k])
        inv = p[0] * p[0]
        inv += p[1] * p[1]
        inv += p[2] * p[2]
        np.sqrt(inv, out=inv)
        np.divide(1.0, inv, out=inv)
        return p[0] * inv, p[1] * inv, p[2] * inv

    def segment_params(self, o):
        """The float32 constants of ``_capsule_segments_hit`` for segments starting at ``o`` (camera frame):
        o - a, o - b (None for a ball), the axis u, -w.u, length - w.u, w.u (w = o - a) and radius^2."""
        wa = np.asarray(o, np.float64) - self.a
        if self.length == 0:
            return wa.astype(np.float32), None, None, None, None, None, _F32(self.r2)
        wu = float(wa @ self.u)
        return (
            wa.astype(np.float32),
            (np.asarray(o, np.float64) - self.b).astype(np.float32),
            self.u.astype(np.float32),
            _F32(-wu),
            _F32(self.length - wu),
            _F32(wu),
            _F32(self.r2),
        )

    def segment_table(self, o):
        """``segment_params`` of a capsule with a segment (length > 0) as one float32 column (13,), cached
        for the last ``o`` (the projector: the same for every band of a frame)."""
        key = tuple(np.asarray(o, np.float64))
        cached = self._table
        if cached is None or cached[0] != key:
            wa, wb, u, *rest = self.segment_params(o)
            cached = self._table = key, np.concatenate([wa, wb, u, np.array(rest, np.float32)])
        return cached[1]

    def blocks(self, o, sx, sy, sz, A, smax):
        """Do the segments o + s (sx, sy, sz), s in [0, smax], meet the capsule?"""
        return _capsule_segments_hit(sx, sy, sz, A, smax, *self.segment_params(o))


def _capsule_segments_hit(sx, sy, sz, A, smax, wa, wb, u, m_wu, l_wu, wu, r2):
    """Do the segments o + s d, s in [0, smax] (d = (sx, sy, sz), A = |d|^2), meet a capsule: the union of
    its end balls and its finite cylinder (each test minimises the squared distance along the segment)?

    Capsule constants from ``_CapsulePart.segment_params`` (float32), either scalars (one capsule) or
    arrays aligned with the segments (several capsules at once; the same arithmetic element by element):
    ``wa``, ``wb`` the start relative to the end points a, b ((3,) or (3, n); ``wb`` None for a ball), ``u``
    the unit axis, ``m_wu``, ``l_wu``, ``wu`` = -w.u, length - w.u, w.u with w = wa, ``r2`` the radius^2.
    """
    hit = _segment_meets_sphere(sx, sy, sz, A, smax, wa, r2)
    if wb is None:
        return hit
    hit |= _segment_meets_sphere(sx, sy, sz, A, smax, wb, r2)
    # The finite cylinder: the segment's part inside the slab 0 <= axial coordinate <= length,
    # and on it the point nearest the axis (minimising the squared distance to the axis).
    du = _dot3(sx, sy, sz, u)
    inv = np.divide(1.0, du)
    s0 = inv * m_wu
    s1 = inv * l_wu
    lo = np.fmin(s0, s1)
    hi = np.fmax(s1, s0, out=s1)
    np.maximum(lo, 0.0, out=lo)
    np.minimum(hi, smax, out=hi)
    Ac = du * du
    np.subtract(A, Ac, out=Ac)
    np.maximum(Ac, 1e-30, out=Ac)
    s = _dot3(sx, sy, sz, wa)
    s -= du * wu  # d_perp . w_perp
    s /= Ac
    np.negative(s, out=s)
    np.maximum(s, lo, out=s)
    np.minimum(s, hi, out=s)
    q = _closest_offset(sx, sy, sz, s, wa)
    qu = _dot3(q[0], q[1], q[2], u)
    for k in range(3):
        q[k] -= qu * u[k]
    cyl = _norm2(q) <= r2
    cyl &= lo <= hi
    hit |= cyl
    return hit


def _capsules_segments_hit(o, capsules, index_lists, flat):
    """``_capsule_segments_hit`` for several capsules in one vectorised pass: capsule k is tested on the
    segments at the flat band indices ``index_lists[k]`` (``flat``: the band's sx, sy, sz, A, smax
    flattened). Returns the indices and whether each segment is blocked."""
    rows = np.concatenate(index_lists)
    g = [np.take(a, rows) for a in flat]
    table = np.stack([c.segment_table(o) for c in capsules], axis=1)  # (13, capsules)
    p = np.repeat(table, [len(r) for r in index_lists], axis=1)  # (13, segments): each segment's capsule constants
    return rows, _capsule_segments_hit(*g, p[0:3], p[3:6], p[6:9], p[9], p[10], p[11], p[12])


def _box_normal_table(Rc):
    """Camera-facing unit normals of faces ``code`` = 2 k + [d . e_k > 0]: -e_k if d . e_k > 0, else e_k."""
    table = np.empty((6, 3), np.float32)
    for k in range(3):
        table[2 * k], table[2 * k + 1] = Rc[:, k], -Rc[:, k]
    return table


class _BoxPart(_Part):
    def __init__(self, index, label, Rc, oc, half):
        super().__init__(index, label)
        self.Rc, self.oc, self.half = Rc, oc, half
        self.inside = bool(np.all(np.abs(Rc.T @ (-oc)) < half))
        self.table = _box_normal_table(Rc)

    def corners(self):
        return self.oc + (_CUBE * self.half) @ self.Rc.T

    def hull_sets(self, shift):
        if shift is None and self.inside:
            return np.empty((0, 8, 3))
        c = self.corners() if shift is None else self.corners() - shift
        return c[None]

    def combine(self, rects, intr):
        if not len(rects):  # the camera is inside
            return [(0, intr.height, 0, intr.width)]
        return [] if rects[0] is None else [rects[0]]

    def z_min(self):
        return float(self.corners()[:, 2].min())

    def cast(self, x, y, A):
        if self.inside:
            return self._cast_inside(x, y)
        q = -(self.Rc.T @ self.oc)  # box coordinates of the camera centre
        t_near = t_far = code = None
        for k in range(3):
            e = self.Rc[:, k]
            dk = _lin(x, y, e[0], e[1], e[2])
            inv = np.divide(1.0, dk)
            s1 = inv * _F32(-self.half[k] - q[k])
            s2 = inv * _F32(self.half[k] - q[k])
            lo, hi = np.fmin(s1, s2), np.fmax(s1, s2)
            face = (dk > 0).view(np.int8)
            if t_near is None:
                t_near, t_far, code = lo, hi, face.copy()
            else:
                np.copyto(code, face + np.int8(2 * k), where=lo > t_near)
                np.fmax(t_near, lo, out=t_near)
                np.fmin(t_far, hi, out=t_far)
        np.copyto(t_near, np.inf, where=~((t_near <= t_far) & (t_near > 0)))
        return t_near, code

    def _cast_inside(self, x, y):
        """Camera inside the box: the exit face. 1 / t is linear in the ray: 1/t = max_k d_k / (m_k +- h_k)."""
        best = code = None
        m = self.Rc.T @ self.oc
        for k in range(3):
            e = self.Rc[:, k]
            dk = _lin(x, y, e[0], e[1], e[2])
            pos, neg = 1.0 / (m[k] + self.half[k]), 1.0 / (m[k] - self.half[k])  # > 0 and < 0
            wk = dk * _F32(pos)
            np.maximum(wk, dk * _F32(neg), out=wk)
            face = (dk > 0).view(np.int8)
            if best is None:
                best, code = wk, face.copy()
            else:
                np.copyto(code, face + np.int8(2 * k), where=wk > best)
                np.maximum(best, wk, out=best)
        t = np.divide(1.0, best, out=best)
        np.copyto(t, np.inf, where=~(t > 0))
        return t, code

    def normals(self, hits, index, t, x, y):
        code = (hits if index is None else np.take(hits, index)).astype(np.intp)  # converted once, not per take
        return tuple(np.take(self.table[:, j], code) for j in range(3))

    def blocks(self, o, sx, sy, sz, A, smax):
        """Slab test of the segments o + s (sx, sy, sz), s in [0, smax]."""
        q = self.Rc.T @ (np.asarray(o, np.float64) - self.oc)  # box coordinates of o
        t_near = t_far = None
        for k in range(3):
            inv = np.divide(1.0, _dot3(sx, sy, sz, self.Rc[:, k]))
            s1 = inv * _F32(-self.half[k] - q[k])
            s2 = inv * _F32(self.half[k] - q[k])
            lo, hi = np.fmin(s1, s2), np.fmax(s1, s2)
            if t_near is None:
                t_near, t_far = np.maximum(lo, 0.0, out=lo), np.minimum(hi, smax, out=hi)
            else:
                np.fmax(t_near, lo, out=t_near)
                np.fmin(t_far, hi, out=t_far)
        return t_near <= t_far


class _MeshPart(_Part):
    convex = False

    def __init__(self, index, label, body, T_cam_body):
        super().__init__(index, label)
        self.body = body
        self.T_cam_body = T_cam_body
        self.T_body_cam = np.linalg.inv(T_cam_body)
        self.center = T_cam_body[:3, :3] @ body.center + T_cam_body[:3, 3]
        lo, hi = body.box
        corners = 0.5 * (lo + hi) + 0.5 * (hi - lo) * _CUBE
        self.corners = corners @ T_cam_body[:3, :3].T + T_cam_body[:3, 3]

    def hull_sets(self, shift):
        c, p = (self.center, self.corners) if shift is None else (self.center - shift, self.corners - shift)
        return np.stack([c + self.body.radius * _CUBE, p])

    def combine(self, rects, intr):
        r = _intersect(rects[0], rects[1])  # bounding sphere and bounding box
        return [] if r is None else [r]

    def z_min(self):
        return min(float(self.corners[:, 2].min()), self.center[2] - self.body.radius)

    def cast(self, x, y, A):
        body, T = self.body, self.T_body_cam
        R, o = T[:3, :3], T[:3, 3]
        shape = x.shape
        x, y = x.ravel(), y.ravel()
        dirs = np.empty((len(x), 3), np.float32)
        for k in range(3):
            dirs[:, k] = _lin(x, y, R[k, 0], R[k, 1], R[k, 2])
        res = body.embree.run(np.broadcast_to(o.astype(np.float32), dirs.shape).copy(), dirs, output=1)
        t = np.full(len(x), np.inf, np.float32)
        prim = res["primID"]
        idx = np.nonzero(res["geomID"] >= 0)[0]
        if idx.size:
            # Re-intersect the hit triangle's plane in float64 (Embree works in float32).
            p = prim[idx]
            t_embree = res["tfar"][idx].astype(np.float64)
            n_body = body.face_normals[p].T  # (3, m)
            v0 = body.triangles[p, 0].T
            xi, yi = x[idx].astype(np.float64), y[idx].astype(np.float64)
            d = [R[k, 0] * xi + R[k, 1] * yi + R[k, 2] for k in range(3)]
            denom = d[0] * n_body[0] + d[1] * n_body[1] + d[2] * n_body[2]
            num = (v0[0] - o[0]) * n_body[0] + (v0[1] - o[1]) * n_body[1] + (v0[2] - o[2]) * n_body[2]
            ok = np.abs(denom) > 1e-12
            t_refined = num / np.where(ok, denom, 1.0)
            # Keep Embree's value if the float64 plane hit disagrees by more than float32 could explain.
            good = ok & (np.abs(t_refined - t_embree) <= 1e-4 * np.maximum(1.0, t_embree))
            t[idx] = np.where(good, t_refined, t_embree)
        return t.reshape(shape), prim.reshape(shape)

    def normals(self, hits, index, t, x, y):
        R = self.T_body_cam[:3, :3]
        n_body = np.moveaxis(self.body.face_normals[hits if index is None else np.take(hits, index)], -1, 0)
        n_cam = [R[0, k] * n_body[0] + R[1, k] * n_body[1] + R[2, k] * n_body[2] for k in range(3)]  # R^T n
        sign = np.where(n_cam[0] * x + n_cam[1] * y + n_cam[2] > 0, -1.0, 1.0)
        return tuple((sign * n).astype(np.float32) for n in n_cam)

    def blocks_points(self, o, sx, sy, sz, smax):
        """Embree segment test for gathered segments (1-D arrays)."""
        R, T = self.T_body_cam[:3, :3], self.T_body_cam[:3, 3]
        dirs = np.empty((len(sx), 3), np.float32)
        for k in range(3):
            dirs[:, k] = _dot3(sx, sy, sz, R[k])
        origin = (R @ o + T).astype(np.float32)
        res = self.body.embree.run(
            np.broadcast_to(origin, dirs.shape).copy(), dirs, dists=smax.astype(np.float32), output=1
        )
        return res["geomID"] >= 0


def _windows(parts, intr, margin, shift=None):
    """Each part's pixel windows (a list per part), from one projection of all their hull point sets."""
    sets = [p.hull_sets(shift) for p in parts]
    counts = [len(q) for q in sets]
    rects = _rects(np.concatenate(sets), intr, margin) if sum(counts) else []
    out, i = [], 0
    for p, n in zip(parts, counts):
        out.append(p.combine(rects[i : i + n], intr))
        i += n
    return out


def _parts(scene: Scene):
    """Every intersectable part of the scene in the camera frame: capsules, boxes and meshes."""
    T_cam_world = np.linalg.inv(scene.T_world_cam)
    parts = []
    for placed in scene.placed:
        body = placed.body
        T = T_cam_world @ placed.T_world_body
        prims = body.primitives
        if prims is None:
            parts.append(_MeshPart(len(parts), body.label, body, T))
            continue
        R, o = T[:3, :3], T[:3, 3]
        for s, e, r in zip(prims.capsule_start, prims.capsule_end, prims.capsule_radius):
            parts.append(_CapsulePart(len(parts), body.label, R @ s + o, R @ e + o, float(r)))
        for Tb, half in zip(prims.box_T, prims.box_half_extents):
            Tc = T @ Tb
            parts.append(
                _BoxPart(len(parts), body.label, Tc[:3, :3].copy(), Tc[:3, 3].copy(), np.asarray(half, np.float64))
            )
    return parts


def _cast_camera(parts, windows, X, Y, A, b0):
    """Nearest hit of the rays (x, y, 1) (camera frame, so the ray parameter t is the z-depth) for the
    image rows b0 .. b0 + len(X) (``windows``: each part's pixel windows in the image).

    Returns t float32 (inf on a miss), part index int16 (-1 on a miss), and the unit camera-facing
    normal components float32, in the camera frame (0 on a miss), each of the band's shape.
    """
    h, w = X.shape
    b1 = b0 + h
    best_t = best = normals = flat_xy = None
    capsule_rows = []
    # A box holding the camera (the room) covers the image: cast it first, as the background.
    order = sorted(parts, key=lambda p: not (isinstance(p, _BoxPart) and p.inside))
    for part in order:
        for r0, r1, c0, c1 in windows[part.index]:
            r0, r1 = max(r0, b0) - b0, min(r1, b1) - b0
            if r0 >= r1:
                continue
            sl = (slice(r0, r1), slice(c0, c1))
            x, y = X[sl], Y[sl]
            t, hits = part.cast(x, y, A[sl])
            if best_t is None and (r1 - r0, c1 - c0) == (h, w):
                best_t = t
                hit = t < np.inf
                best = np.where(hit, np.int16(part.index), np.int16(-1))
                normals = [n.astype(np.float32, copy=False) for n in part.normals(hits, None, t, x, y)]
                if not hit.all():
                    for n in normals:
                        n[~hit] = 0.0
                continue
            if best_t is None:
                best_t = np.full((h, w), np.inf, np.float32)
                best = np.full((h, w), -1, np.int16)
                normals = [np.zeros((h, w), np.float32) for _ in range(3)]
            closer = np.flatnonzero(t < best_t[sl])  # flat indices into the window ...
            if not closer.size:
                continue
            rows = closer + (r0 * w + c0)  # ... and into the band
            if c1 - c0 != w:
                rows += (closer // (c1 - c0)) * (w - (c1 - c0))
            if flat_xy is None:
                flat_xy = [np.ascontiguousarray(a).reshape(-1) for a in (X, Y)]
            tc = np.take(t, closer)
            best_t.reshape(-1)[rows] = tc
            best.reshape(-1)[rows] = part.index
            if isinstance(part, _CapsulePart):
                capsule_rows.append(rows)  # normals once at the end, for the pixels the capsules keep
                continue
            vals = part.normals(hits, closer, tc, np.take(flat_xy[0], rows), np.take(flat_xy[1], rows))
            for n, v in zip(normals, vals):
                n.reshape(-1)[rows] = v
    if best_t is None:
        best_t = np.full((h, w), np.inf, np.float32)
        best = np.full((h, w), -1, np.int16)
        normals = [np.zeros((h, w), np.float32) for _ in range(3)]
    if capsule_rows:
        _capsule_normals(parts, best_t, best, flat_xy[0], flat_xy[1], normals, np.concatenate(capsule_rows))
    return best_t, best, normals


def _capsule_normals(parts, best_t, best, x, y, normals, rows):
    """Write the outward unit normals of the pixels among the flat band indices ``rows`` (repeats allowed)
    whose nearest hit ``best`` is a capsule into ``normals`` (all capsules in one pass, each pixel with its
    capsule's constants; the arithmetic of ``_CapsulePart.normals``, a ball's projection onto its segment
    being a no-op). ``x``, ``y``: the band's ray coordinates, flattened."""
    is_capsule = np.array([False] + [isinstance(p, _CapsulePart) for p in parts])
    rows = rows[np.take(is_capsule, np.take(best, rows).astype(np.intp) + 1)]
    if not rows.size:
        return
    table = np.zeros((9, len(parts)), np.float32)  # a, axis / |axis|^2, axis per part (0 for balls)
    for p in parts:
        if isinstance(p, _CapsulePart):
            table[0:3, p.index] = p.a
            if p.L2 > 0:
                table[3:6, p.index] = p.axis / p.L2
                table[6:9, p.index] = p.axis
    c = np.take(table, np.take(best, rows), axis=1)
    t = np.take(best_t, rows)
    p = [t * np.take(x, rows) - c[0], t * np.take(y, rows) - c[1], t - c[2]]
    s = _dot3(p[0], p[1], p[2], c[3:6])
    np.clip(s, 0.0, 1.0, out=s)
    for k in range(3):
        p[k] -= s * c[6 + k]
    inv = _norm2(p)
    np.sqrt(inv, out=inv)
    np.divide(1.0, inv, out=inv)
    for n, v in zip(normals, p):
        n.reshape(-1)[rows] = v * inv


def _projector_blocked(parts, windows, lit, part_of, sx, sy, sz, A, length, baseline, intr, margin, b0):
    """Is the segment from the projector centre (``baseline`` m along camera x) to each lit point blocked?

    For the image rows b0 .. b0 + len(lit); ``windows``: each part's pixel windows in the projector image.
    ``sx, sy, sz`` are the segments (point - projector) in the camera frame, ``A`` and ``length`` their
    squared norms and norms; a segment counts as blocked only by geometry more than ``SHADOW_MARGIN``
    before its point. A part is tested only on the lit pixels whose point projects into the part's
    window in the projector image and lies beyond the part's nearest depth.
    """
    h, w = lit.shape
    b1 = b0 + h
    blocked = np.zeros((h, w), bool)
    if not lit.any():
        return blocked
    projector = np.array([baseline, 0.0, 0.0])
    lit_z = np.where(lit, sz, np.float32(np.nan))  # depth of the lit points, NaN elsewhere
    # (fmin/fmax skip NaN: the depth range of the lit points, far cheaper than a min with where=)
    disparities = intr.fx * baseline / np.array([np.fmin.reduce(lit_z, axis=None), np.fmax.reduce(lit_z, axis=None)])
    d_lo, d_hi = float(disparities.min()), float(disparities.max())
    smax = np.float32(1.0) - np.float32(SHADOW_MARGIN) / length
    u_proj = sx / sz  # column of each point in the projector image: fx u_proj + cx
    u_proj *= np.float32(intr.fx)
    u_proj += np.float32(intr.cx)
    flat = [a.reshape(-1) for a in (sx, sy, sz, A, smax)]
    capsules, capsule_rows = [], []  # capsules are tested together at the end (one vectorised pass)
    for part in parts:
        if isinstance(part, _BoxPart) and part.inside and np.all(np.abs(part.Rc.T @ (projector - part.oc)) < part.half):
            continue  # a convex box holding the projector and every lit point cannot block a segment between them
        z_min = None
        for pr0, pr1, pc0, pc1 in windows[part.index]:
            # Projector-image window -> camera pixels: same rows (the projector is offset along x) plus the
            # rays' lateral jitter, columns shifted by the disparity fx b / z.
            r0, r1 = max(b0, pr0 - margin) - b0, min(b1, pr1 + margin) - b0
            # (a window clipped at the image border extends beyond it)
            c0 = max(0, int(math.floor(pc0 + d_lo)) - margin - 1) if pc0 > 0 else 0
            c1 = min(w, int(math.ceil(pc1 + d_hi)) + margin + 1) if pc1 < w else w
            if r0 >= r1 or c0 >= c1:
                continue
            sl = (slice(r0, r1), slice(c0, c1))
            if z_min is None:
                z_min = part.z_min()
            cand = lit_z[sl] >= z_min
            if part.convex:
                cand &= part_of[sl] != part.index
            up = u_proj[sl]
            if pc0 > 0:
                cand &= up >= pc0 - 1
            if pc1 < w:
                cand &= up <= pc1 + 1
            cand &= ~blocked[sl]
            rows = np.flatnonzero(cand)  # flat indices into the window (cheaper than a 2-D nonzero) ...
            if not rows.size:
                continue
            if c1 - c0 != w:
                rows += (rows // (c1 - c0)) * (w - (c1 - c0))
            rows += r0 * w + c0  # ... and into the band
            if isinstance(part, _CapsulePart) and part.length > 0:
                capsules.append(part)
                capsule_rows.append(rows)
                continue
            g = [np.take(a, rows) for a in flat]
            if isinstance(part, _MeshPart):
                hit = part.blocks_points(projector, g[0], g[1], g[2], g[4])
            else:
                hit = part.blocks(projector, *g)
            blocked.reshape(-1)[rows[hit]] = True
    if capsules:
        rows, hit = _capsules_segments_hit(projector, capsules, capsule_rows, flat)
        blocked.reshape(-1)[rows[hit]] = True
    return blocked


# arccos on [0, 1] (Abramowitz & Stegun 4.4.46, |error| <= 2e-8 rad): sqrt(1 - x) * P(x).
_ACOS = tuple(
    np.float32(c)
    for c in (
        1.5707963050,
        -0.2145988016,
        0.0889789874,
        -0.0501743046,
        0.0308918810,
        -0.0170881256,
        0.0066700901,
        -0.0012624911,
    )
)


# The same to |error| <= 6.7e-5 rad (A&S 4.4.45).
_ACOS_SHORT = tuple(np.float32(c) for c in (1.5707288, -0.2121144, 0.0742610, -0.0187293))


def _acos32(cos, one_minus_cos=None, coefs=_ACOS):
    """arccos(clip(cos, 0, 1)) (float32); ``one_minus_cos`` (>= 0), if given, is 1 - cos formed separately so
    that small angles keep their precision."""
    c = np.clip(cos, 0.0, 1.0)
    root = np.subtract(np.float32(1.0), c) if one_minus_cos is None else one_minus_cos.copy()
    np.sqrt(root, out=root)
    p = c * coefs[-1]
    p += coefs[-2]
    for coef in coefs[-3::-1]:
        p *= c
        p += coef
    p *= root
    return p


def _gaussian_pairs(bitgen, n):
    """n independent standard normal pairs, (2, n) float32, by Box-Muller from 24-bit uniforms: each raw
    64-bit output of ``bitgen`` (a NumPy BitGenerator) gives two 32-bit words, whose top 24 bits k give
    u = (k + 1) 2^-24 in (0, 1] for the radius sqrt(-2 ln u) and k 2^-24 in [0, 1) for the angle (the
    uniforms NumPy's float32 ``random`` makes, without its per-number overhead). Exact up to that 2^-24
    grid: |e| < 5.8."""
    bits = bitgen.random_raw(n).view(np.uint32)
    bits >>= np.uint32(8)
    u = bits.view(np.int32).astype(np.float32)  # k in [0, 2^24), exact in float32
    r, angle = u[:n], u[n:]
    r += np.float32(1.0)
    r *= np.float32(2.0**-24)
    np.log(r, out=r)
    r *= np.float32(-2.0)
    np.sqrt(r, out=r)
    angle *= np.float32(2.0 * np.pi * 2.0**-24)
    out = bits.view(np.float32).reshape(2, n)  # the raw words are spent: reuse their memory
    np.cos(angle, out=out[0])
    sin = np.multiply(out[0], out[0], out=out[1])
    np.subtract(np.float32(1.0), sin, out=sin)
    np.maximum(sin, 0.0, out=sin)
    np.sqrt(sin, out=sin)
    np.subtract(np.float32(np.pi), angle, out=angle)  # sin(angle) > 0 for angle < pi
    np.copysign(sin, angle, out=sin)
    out *= r
    return out


class _Consts:
    """What the per-band stages need from the sensor, looked up once per frame."""

    def __init__(self, sensor: DepthSensor):
        self.intr = sensor.intrinsics
        self.lateral_sigma_px = sensor.lateral_sigma_px
        self.axial_sigma = sensor.axial_sigma
        self.s0 = np.float32(self.lateral_sigma_px(0.0))
        self.cos_max = np.float32(math.cos(sensor.max_incidence))
        self.baseline = float(sensor.baseline)
        self.min_range, self.max_range = float(sensor.min_range), float(sensor.max_range)
        self.margin = int(math.ceil(_JITTER_CLIP * float(self.lateral_sigma_px(sensor.max_incidence)))) + 1


@functools.lru_cache(maxsize=16)
def _grid_cached(width, height, fx, fy, cx, cy):
    u = np.arange(width, dtype=np.float64)
    v = np.arange(height, dtype=np.float64)
    x, y = ((u - cx) / fx).astype(np.float32), ((v - cy) / fy).astype(np.float32)
    x.flags.writeable = y.flags.writeable = False  # shared between frames
    return x, y


def _grid(intr):
    """Normalised image coordinates (x of each column (W,), y of each row (H,), float32) of the pixel
    centres: the camera ray through pixel (row, col) is (x[col], y[row], 1). Cached per intrinsics."""
    return _grid_cached(
        int(intr.width), int(intr.height), float(intr.fx), float(intr.fy), float(intr.cx), float(intr.cy)
    )


MAX_DEFAULT_THREADS = 4
HEAP_TOP_PAD = 64 << 20  # bytes glibc keeps at the top of each malloc heap once ``render`` has run (see ``_keep_heap``)
_MMAP_THRESHOLD = 32 << 20  # glibc's own ceiling for its dynamic mmap threshold
_heap_kept = False


def _keep_heap():
    """Once per process, on glibc: ask malloc to keep ``HEAP_TOP_PAD`` bytes when it trims its heaps
    (mallopt M_TOP_PAD) and to serve blocks under 32 MiB from them (M_MMAP_THRESHOLD; setting the pad
    freezes glibc's dynamic threshold, so it is set to the ceiling that dynamic rule climbs to).

    A frame allocates and frees ~25 MB of band-sized temporaries (~0.2 MB each); with glibc's defaults
    they go back to the OS between uses and are faulted in again (~6000 page faults, ~15 % of the CPU
    time of a frame). The pad bounds the memory kept. ``NBVJAX_RENDER_HEAP_PAD`` (bytes) overrides the
    pad, 0 leaves malloc alone, as do glibc's own ``MALLOC_TOP_PAD_`` / ``MALLOC_MMAP_THRESHOLD_``."""
    global _heap_kept
    if _heap_kept:
        return
    _heap_kept = True
    env = os.environ.get("NBVJAX_RENDER_HEAP_PAD", "").strip()
    pad = int(env) if env.isdigit() else HEAP_TOP_PAD
    if pad <= 0 or "MALLOC_TOP_PAD_" in os.environ or "MALLOC_MMAP_THRESHOLD_" in os.environ:
        return
    try:
        import ctypes

        libc = ctypes.CDLL(None)
        if not hasattr(libc, "gnu_get_libc_version") or not hasattr(libc, "mallopt"):
            return  # not glibc
        M_TOP_PAD, M_MMAP_THRESHOLD = -2, -3
        libc.mallopt(ctypes.c_int(M_MMAP_THRESHOLD), ctypes.c_int(_MMAP_THRESHOLD))
        libc.mallopt(ctypes.c_int(M_TOP_PAD), ctypes.c_int(min(pad, 2**31 - 1)))
    except (OSError, AttributeError, ValueError):
        return


def default_threads() -> int:
    """Threads ``render`` uses when not told: ``NBVJAX_RENDER_THREADS`` if set, else the CPUs this process
    may run on, at most ``MAX_DEFAULT_THREADS``."""
    env = os.environ.get("NBVJAX_RENDER_THREADS", "").strip()
    if env:
        require(env.isdigit() and int(env) >= 1, f"NBVJAX_RENDER_THREADS must be a positive integer, got {env!r}")
        return int(env)
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    return max(1, min(MAX_DEFAULT_THREADS, n))


def render(
    scene: Scene,
    sensor: DepthSensor | None = None,
    *,
    noise: bool = True,
    rng=None,
    axial: bool = True,
    lateral: bool = True,
    threads: int | None = None,
) -> Frame:
    """Render one depth frame of ``scene`` from ``scene.T_world_cam``.

    Args:
        scene: the scene (``scene.make_scene``).
        sensor: the depth sensor (default ``DepthSensor.primesense()``).
        noise: add sensor noise; ``axial`` and ``lateral`` switch its two parts.
        rng: numpy Generator or int seed for the noise (None: fresh entropy). The frame depends only on
            the seed (or the Generator's state), not on ``threads``; a Generator is advanced by one draw.
        threads: bands of rows rendered concurrently (NumPy and Embree release the GIL); None:
            ``default_threads()``; 1: all in the calling thread.
    """
    require(isinstance(scene, Scene), f"scene must be a Scene, got {type(scene).__name__}")
    sensor = DepthSensor.primesense() if sensor is None else sensor
    require(isinstance(sensor, DepthSensor), f"sensor must be a DepthSensor, got {type(sensor).__name__}")
    threads = _check_threads(threads)
    _keep_heap()
    seeds = None
    if noise and (axial or lateral):
        seeds = _band_seeds(_as_rng(rng), _band_count(sensor.intrinsics.height))
    with np.errstate(all="ignore"):  # misses and degenerate rays carry inf/NaN until they are masked
        return _render(scene, sensor, seeds, axial and noise, lateral and noise, threads)


def _check_threads(threads):
    if threads is None:
        return default_threads()
    require(
        isinstance(threads, (int, np.integer)) and not isinstance(threads, bool) and threads >= 1,
        f"threads must be a positive integer or None, got {threads!r}",
    )
    return int(threads)


BAND_ROWS = 160  # rows rendered together: every per-pixel stage runs band by band, so its arrays stay in cache


def _band_count(height):
    return -(-int(height) // BAND_ROWS)


def _band_seeds(rng, n_bands):
    """One seed sequence per band of rows, from a single draw of ``rng``: the noise of a frame is a function
    of the seed and the (fixed) band layout, whatever the number of threads."""
    entropy = rng.integers(0, 2**63, size=2, dtype=np.int64)
    return np.random.SeedSequence([int(e) for e in entropy]).spawn(n_bands)


def _band_noise(seed, h, w, lateral, axial):
    """Standard normals for one band (h, w): the lateral jitter (2, h, w) (clipped to ``_JITTER_CLIP``)
    and the axial draws (h, w), either None when off. SFC64 streams (the fastest NumPy bit generator here)."""
    n = (2 * lateral + axial) * h * w
    g = _gaussian_pairs(np.random.SFC64(seed), (n + 1) // 2).reshape(-1)
    jitter = gauss = None
    if lateral:
        jitter = g[: 2 * h * w].reshape(2, h, w)
        np.clip(jitter, -_JITTER_CLIP, _JITTER_CLIP, out=jitter)
    if axial:
        gauss = g[2 * h * w * lateral :][: h * w].reshape(h, w)
    return jitter, gauss


_POOLS: dict = {}
_POOLS_LOCK = threading.Lock()


def _reset_pools():
    global _POOLS, _POOLS_LOCK
    _POOLS, _POOLS_LOCK = {}, threading.Lock()  # a forked child has none of the parent's threads


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_reset_pools)


def _pool(workers):
    with _POOLS_LOCK:
        pool = _POOLS.get(workers)
        if pool is None:
            pool = _POOLS[workers] = ThreadPoolExecutor(workers, thread_name_prefix="nbvjax-render")
        return pool


def _band_order(windows, parts, height, width):
    """Band indices, the most expensive first (estimated: the band's pixels plus the pixels of each part's
    camera windows in it, a mesh's counting 4 times for Embree), so that threads finish close together."""
    cost = []
    for b0 in range(0, height, BAND_ROWS):
        b1 = min(height, b0 + BAND_ROWS)
        c = (b1 - b0) * width
        for part in parts:
            weight = 4 if isinstance(part, _MeshPart) else 1
            for r0, r1, c0, c1 in windows[part.index]:
                c += weight * max(0, min(r1, b1) - max(r0, b0)) * (c1 - c0)
        cost.append(c)
    return sorted(range(len(cost)), key=lambda i: -cost[i])


def _run_bands(task, order, threads):
    """Call ``task(i)`` for each band index i in ``order``, spread over ``threads`` threads, the calling one
    among them (results must not depend on which thread runs a band or when).

    Bands are handed out one by one from a shared counter; the calling thread takes bands too, so the work
    finishes even when the pool's threads are busy elsewhere (no deadlock when renders nest or overlap).
    The first exception is re-raised once every thread has stopped."""
    n_bands = len(order)
    helpers = min(threads, n_bands) - 1
    if helpers <= 0:
        for i in order:
            task(i)
        return
    counter = itertools.count()
    failed = []

    def work():
        while not failed:
            k = next(counter)  # atomic under the GIL
            if k >= n_bands:
                return
            try:
                task(order[k])
            except BaseException as e:
                failed.append(e)
                return

    futures = [_pool(helpers).submit(work) for _ in range(helpers)]
    work()
    wait(futures)
    if failed:
        raise failed[0]


def _render(scene, sensor, seeds, axial, lateral, threads):
    consts = _Consts(sensor)
    intr = consts.intr
    h, w = intr.height, intr.width
    margin = consts.margin if lateral else 1
    parts = _parts(scene)
    for part in parts:
        if isinstance(part, _MeshPart):
            _ = part.body.embree  # build the Embree scene here, not in a band's thread
    windows = _windows(parts, intr, margin), _windows(parts, intr, 1, shift=np.array([consts.baseline, 0.0, 0.0]))
    part_labels = np.array([0] + [p.label for p in parts], np.int8)
    frame = Frame(
        np.zeros((h, w), np.float32),
        np.zeros((h, w), np.int8),
        np.zeros((h, w), np.int8),
        np.empty((h, w), np.float32),
        scene.T_world_cam.copy(),
    )
    X0, Y0 = _grid(intr)

    def band(i):
        b0 = i * BAND_ROWS
        rows = slice(b0, min(h, b0 + BAND_ROWS))
        jitter = gauss = None
        if seeds is not None:
            jitter, gauss = _band_noise(seeds[i], rows.stop - b0, w, lateral, axial)
        with np.errstate(all="ignore"):  # per thread: misses and degenerate rays carry inf/NaN until masked
            _render_band(
                parts,
                windows,
                part_labels,
                consts,
                margin,
                X0,
                Y0[rows],
                b0,
                jitter,
                gauss,
                frame.depth[rows],
                frame.labels[rows],
                frame.status[rows],
                frame.incidence[rows],
            )

    _run_bands(band, _band_order(windows[0], parts, h, w) if threads > 1 else range(_band_count(h)), threads)
    return frame


def _render_band(
    parts, windows, part_labels, consts, margin, X0, Y0, b0, jitter, gauss, depth, labels, status, incidence
):
    """Render the image rows b0 .. b0 + len(Y0) into ``depth``, ``labels``, ``status`` and ``incidence``.

    ``jitter`` (2, h, w): the band's unit lateral jitter draws (clipped), ``gauss`` (h, w) its axial
    draws; None when that noise is off."""
    intr = consts.intr
    h, w = len(Y0), len(X0)
    if jitter is not None:
        s0 = consts.s0
        jitter[0] *= np.float32(1.0 / intr.fx)  # unit jitter in normalised image coordinates
        jitter[1] *= np.float32(1.0 / intr.fy)
        X = jitter[0] * s0
        X += X0[None, :]
        Y = jitter[1] * s0
        Y += Y0[:, None]
    else:
        X = np.broadcast_to(X0[None, :], (h, w))
        Y = np.broadcast_to(Y0[:, None], (h, w))
    A = X * X
    A += Y * Y
    A += np.float32(1.0)
    z, part_of, (nx, ny, nz) = _cast_camera(parts, windows[0], X, Y, A, b0)
    hit = part_of >= 0
    np.take(part_labels, part_of + 1, out=labels)

    ndr = nx * X
    ndr += ny * Y
    ndr += nz  # n . r with r = (x, y, 1): negative on a hit (normals face the camera)
    if jitter is not None:
        # Re-intersect the hit's plane with the ray jittered by sigma_L(theta) instead of sigma_L(0).
        cos = np.sqrt(A)
        np.divide(ndr, cos, out=cos)
        np.negative(cos, out=cos)
        s = consts.lateral_sigma_px(
            _acos32(cos, coefs=_ACOS_SHORT)
        )  # (an error of 7e-5 rad moves sigma_L by < 1e-4 px)
        s -= s0
        X2 = jitter[0] * s
        X2 += X
        s *= jitter[1]
        Y2 = np.add(Y, s, out=s)
        denom = nx * X2
        denom += ny * Y2
        denom += nz
        bad = hit & ~(denom < np.float32(-1e-9))
        ratio = ndr / denom
        z2 = z * ratio
        if bad.any():  # keep the first cast where the jittered ray is parallel to the plane
            np.copyto(z2, z, where=bad)
            np.copyto(X2, X, where=bad)
            np.copyto(Y2, Y, where=bad)
            np.copyto(denom, ndr, where=bad)
        z, X, Y, ndr = z2, X2, Y2, denom
        A = X * X
        A += Y * Y
        A += np.float32(1.0)
    # Incidence: with r^ = r / |r| and n facing the camera, |n + r^|^2 = 2 (1 - cos theta), accurate for small theta.
    inv_r = np.sqrt(A)
    np.divide(np.float32(1.0), inv_r, out=inv_r)
    half = nx + X * inv_r
    half *= half
    v = ny + Y * inv_r
    v *= v
    half += v
    np.add(nz, inv_r, out=v)
    v *= v
    half += v
    half *= np.float32(0.5)  # 1 - cos theta
    cos_theta = np.subtract(np.float32(1.0), half, out=v)
    theta = _acos32(cos_theta, half)
    cos_max = consts.cos_max
    grazing = hit & (cos_theta < cos_max)  # theta > max_incidence
    # Projector -> point s = z r - (b, 0, 0): n . s = z (n . r) - b n_x; cos = -(n . s) / |s|.
    baseline = np.float32(consts.baseline)
    sx = z * X
    sx -= baseline
    sy = z * Y
    dist2 = sx * sx
    dist2 += sy * sy
    dist2 += z * z
    dist = np.sqrt(dist2)
    ns = z * ndr
    ns -= baseline * nx
    np.negative(ns, out=ns)
    ok = hit & ~grazing
    projector_grazing = ok & (ns < cos_max * dist)
    lit = ok & ~projector_grazing
    shadow = _projector_blocked(
        parts, windows[1], lit, part_of, sx, sy, z, dist2, dist, consts.baseline, intr, margin, b0
    )
    valid = lit & ~shadow
    if gauss is not None:
        noise = consts.axial_sigma(z, theta)
        noise *= gauss
        z = z + noise
    out_of_range = valid & ((z < consts.min_range) | (z > consts.max_range))
    valid &= ~out_of_range
    for mask, code in (
        (~hit, MISS),
        (grazing, GRAZING),
        (projector_grazing, PROJECTOR_GRAZING),
        (shadow, SHADOW),
        (out_of_range, OUT_OF_RANGE),
    ):
        np.copyto(status, code, where=mask)
    np.copyto(depth, z, where=valid)
    np.copyto(incidence, theta)
    np.copyto(incidence, np.nan, where=~hit)
