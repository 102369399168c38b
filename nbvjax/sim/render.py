"""Depth rendering of a ``Scene`` by exact ray casting (Embree), with the PrimeSense measurement model.

Per pixel (OpenCV camera frame, z-depth in metres):

1. A camera ray through the pixel centre is cast against every body (object, hand, arm, table, room);
   the nearest hit is kept. Bodies with ``Primitives`` (robot links, table, room) are intersected in
   closed form in float64 (ray-capsule quadratics, box slabs; from inside a box, 1/t is the maximum of
   three functions linear in the ray), each part only over the pixel window its bounds project to.
   Mesh bodies (the object) are cast with Embree over their window and the hit is re-intersected with
   its triangle's plane in float64 (Embree works in float32). The noise model (sigma_L, sigma_z, the
   incidence output) is evaluated in float32; depth, normals and the dropout decisions stay float64.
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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nbvjax._checks import require
from nbvjax.sensor import DepthSensor
from nbvjax.sim.scene import Scene

VALID, MISS, GRAZING, SHADOW, PROJECTOR_GRAZING, OUT_OF_RANGE = 0, 1, 2, 3, 4, 5
STATUS_NAMES = {VALID: "valid", MISS: "miss", GRAZING: "grazing", SHADOW: "projector shadow",
                PROJECTOR_GRAZING: "projector grazing", OUT_OF_RANGE: "out of range"}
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


def _rect_points(points, intr, margin):
    """Pixel window (r0, r1, c0, c1) holding the projections of ``points`` (K, 3, camera frame), widened
    by ``margin``; the whole image if a point is at or behind the camera plane, None if the window is empty.
    Conservative for the convex hull of the points when all are in front."""
    h, w = intr.height, intr.width
    z = points[:, 2]
    if np.all(z <= _EPS_Z):
        return None
    if np.any(z <= _EPS_Z):
        return 0, h, 0, w
    u = intr.fx * points[:, 0] / z + intr.cx
    v = intr.fy * points[:, 1] / z + intr.cy
    r0, r1 = max(0, int(math.floor(v.min())) - margin), min(h, int(math.ceil(v.max())) + margin + 1)
    c0, c1 = max(0, int(math.floor(u.min())) - margin), min(w, int(math.ceil(u.max())) + margin + 1)
    if r0 >= r1 or c0 >= c1:
        return None
    return r0, r1, c0, c1


_CUBE = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float64)


def _rect(center, radius, intr, margin):
    """Conservative pixel window (r0, r1, c0, c1) of a sphere (camera frame); None if it is all behind."""
    h, w = intr.height, intr.width
    if center[2] + radius <= _EPS_Z:
        return None
    if center[2] - radius <= _EPS_Z:
        return 0, h, 0, w
    return _rect_points(center + radius * _CUBE, intr, margin)


def _union(a, b):
    if a is None or b is None:
        return a if b is None else b
    return min(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), max(a[3], b[3])


def _sphere_interval(o, d, c, radius):
    """Entry and exit parameters of the lines o + t d (component arrays) through a solid sphere; NaN on a miss."""
    w = [o[k] - c[k] for k in range(3)]
    A = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
    B = d[0] * w[0] + d[1] * w[1] + d[2] * w[2]
    C = w[0] * w[0] + w[1] * w[1] + w[2] * w[2] - radius * radius
    sq = np.sqrt(B * B - A * C)  # NaN where the line misses
    return (-B - sq) / A, (-B + sq) / A


def _capsule_interval(o, d, a, b, radius):
    """Parameter interval [t_in, t_out] of the lines o + t d inside the solid capsule a–b (convex: the hull
    of its two end spheres' and its cylinder's intervals); NaN where a line misses it."""
    axis = b - a
    length = float(np.linalg.norm(axis))
    t0, t1 = _sphere_interval(o, d, a, radius)
    if length > 0:
        u = axis / length
        s0, s1 = _sphere_interval(o, d, b, radius)
        t0, t1 = np.fmin(t0, s0), np.fmax(t1, s1)
        w = [o[k] - a[k] for k in range(3)]
        du = d[0] * u[0] + d[1] * u[1] + d[2] * u[2]
        wu = w[0] * u[0] + w[1] * u[1] + w[2] * u[2]
        A = d[0] * d[0] + d[1] * d[1] + d[2] * d[2] - du * du
        B = d[0] * w[0] + d[1] * w[1] + d[2] * w[2] - du * wu
        C = w[0] * w[0] + w[1] * w[1] + w[2] * w[2] - wu * wu - radius * radius
        sq = np.sqrt(B * B - A * C)
        c_in, c_out = (-B - sq) / A, (-B + sq) / A  # infinite cylinder
        y0, y1 = -wu / du, (length - wu) / du  # the slab 0 <= axial coordinate <= length
        # NaN-propagating maximum/minimum: a line missing the infinite cylinder misses the finite one.
        lo, hi = np.maximum(c_in, np.fmin(y0, y1)), np.minimum(c_out, np.fmax(y0, y1))
        inside = lo <= hi
        t0 = np.where(inside, np.fmin(t0, lo), t0)
        t1 = np.where(inside, np.fmax(t1, hi), t1)
    return t0, t1


def _box_slabs(o, d, Rc, oc, half):
    """Slab test of the lines o + t d (``o`` a fixed point (3,), ``d`` component arrays) against the box
    with axes the columns of ``Rc``, centre ``oc`` and ``half`` extents (all in one frame).

    Returns t_near, t_far and the face code of t_near (2 k + [d . e_k > 0], see ``_BoxPart._normals``)."""
    t_near = t_far = code = None
    q = Rc.T @ (np.asarray(o, np.float64) - oc)  # box coordinates of o
    for k in range(3):
        e = Rc[:, k]
        dk = d[0] * e[0] + d[1] * e[1] + d[2] * e[2]
        inv = 1.0 / dk
        s1 = (-half[k] - q[k]) * inv
        s2 = (half[k] - q[k]) * inv
        lo, hi = np.fmin(s1, s2), np.fmax(s1, s2)
        face = (dk > 0).astype(np.int8) + np.int8(2 * k)
        if t_near is None:
            t_near, t_far, code = lo, hi, face
        else:
            code = np.where(lo > t_near, face, code)
            t_near = np.fmax(t_near, lo)
            t_far = np.fmin(t_far, hi)
    return t_near, t_far, code


class _Part:
    """One thing the renderer intersects, in the camera frame of the current frame."""

    convex = True  # a convex part cannot shadow the points on its own surface from the projector

    def __init__(self, index: int, label: int):
        self.index, self.label = index, label


class _CapsulePart(_Part):
    def __init__(self, index, label, a, b, radius):
        super().__init__(index, label)
        self.a, self.b, self.radius = a, b, radius

    def window(self, intr, margin, shift=None):
        a, b = (self.a, self.b) if shift is None else (self.a - shift, self.b - shift)
        return _union(_rect(a, self.radius, intr, margin), _rect(b, self.radius, intr, margin))

    def cast(self, x, y):
        d = (x, y, 1.0)
        t0, _ = _capsule_interval((0.0, 0.0, 0.0), d, self.a, self.b, self.radius)
        hit = t0 > 0
        t = np.where(hit, t0, np.inf)
        # Outward normal at p = t d: from the nearest point of the segment.
        axis = self.b - self.a
        L2 = float(axis @ axis)
        p = [t * x - self.a[0], t * y - self.a[1], t - self.a[2]]
        s = np.clip((p[0] * axis[0] + p[1] * axis[1] + p[2] * axis[2]) / L2, 0.0, 1.0) if L2 > 0 else 0.0
        n = [p[k] - s * axis[k] for k in range(3)]
        norm = np.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
        norm = np.where(hit, norm, 1.0)
        return t, n[0] / norm, n[1] / norm, n[2] / norm

    def blocks(self, o, d, smax):
        t0, t1 = _capsule_interval(o, d, self.a, self.b, self.radius)
        return (t0 <= smax) & (t1 >= 0)


class _BoxPart(_Part):
    def __init__(self, index, label, Rc, oc, half):
        super().__init__(index, label)
        self.Rc, self.oc, self.half = Rc, oc, half
        self.inside = bool(np.all(np.abs(Rc.T @ (-oc)) < half))

    def corners(self):
        return self.oc + (_CUBE * self.half) @ self.Rc.T

    def window(self, intr, margin, shift=None):
        if shift is None and self.inside:
            return 0, intr.height, 0, intr.width
        c = self.corners() if shift is None else self.corners() - shift
        return _rect_points(c, intr, margin)

    def cast(self, x, y):
        if self.inside:
            return self._cast_inside(x, y)
        d = (x, y, 1.0)
        t_near, t_far, code = _box_slabs(np.zeros(3), d, self.Rc, self.oc, self.half)
        hit = (t_near <= t_far) & (t_near > 0)
        t = np.where(hit, t_near, np.inf)
        return (t, *self._normals(code))

    def _cast_inside(self, x, y):
        """Camera inside the box: the exit face. 1 / t is linear in the ray: 1/t = max_k d_k / (m_k +- h_k)."""
        best = code = None
        m = self.Rc.T @ self.oc
        for k in range(3):
            e = self.Rc[:, k]
            dk = e[0] * x
            dk += e[1] * y
            dk += e[2]
            pos, neg = 1.0 / (m[k] + self.half[k]), 1.0 / (m[k] - self.half[k])  # > 0 and < 0
            wk = np.maximum(dk * pos, dk * neg)
            face = (dk > 0).astype(np.int8) + np.int8(2 * k)
            if best is None:
                best, code = wk, face
            else:
                code = np.where(wk > best, face, code)
                np.maximum(best, wk, out=best)
        t = np.where(best > 0, 1.0 / best, np.inf)
        return (t, *self._normals(code))

    def _normals(self, code):
        """Camera-facing unit normals of faces ``code`` = 2 k + [d . e_k > 0]: -e_k if d . e_k > 0, else e_k."""
        table = np.empty((6, 3))
        for k in range(3):
            table[2 * k], table[2 * k + 1] = self.Rc[:, k], -self.Rc[:, k]
        return tuple(np.take(table[:, j], code) for j in range(3))

    def blocks(self, o, d, smax):
        t_near, t_far, _ = _box_slabs(o, d, self.Rc, self.oc, self.half)
        return (t_near <= t_far) & (t_far >= 0) & (t_near <= smax)


class _MeshPart(_Part):
    convex = False

    def __init__(self, index, label, body, T_cam_body):
        super().__init__(index, label)
        self.body = body
        self.T_body_cam = np.linalg.inv(T_cam_body)
        self.center = T_cam_body[:3, :3] @ body.center + T_cam_body[:3, 3]

    def window(self, intr, margin, shift=None):
        return _rect(self.center if shift is None else self.center - shift, self.body.radius, intr, margin)

    def cast(self, x, y):
        body, T = self.body, self.T_body_cam
        R, o = T[:3, :3], T[:3, 3]
        x, y = np.ascontiguousarray(x).ravel(), np.ascontiguousarray(y).ravel()
        dirs = np.empty((len(x), 3), np.float32)
        for k in range(3):
            dirs[:, k] = R[k, 0] * x + R[k, 1] * y + R[k, 2]
        res = body.embree.run(np.broadcast_to(o.astype(np.float32), dirs.shape).copy(), dirs, output=1)
        t = np.full(len(x), np.inf)
        nx, ny, nz = np.zeros(len(x)), np.zeros(len(x)), np.zeros(len(x))
        idx = np.nonzero(res["geomID"] >= 0)[0]
        if idx.size:
            prim = res["primID"][idx]
            t_embree = res["tfar"][idx].astype(np.float64)
            n_body = body.face_normals[prim].T  # (3, m)
            v0 = body.triangles[prim, 0].T
            xi, yi = x[idx], y[idx]
            d = [R[k, 0] * xi + R[k, 1] * yi + R[k, 2] for k in range(3)]
            denom = d[0] * n_body[0] + d[1] * n_body[1] + d[2] * n_body[2]
            num = (v0[0] - o[0]) * n_body[0] + (v0[1] - o[1]) * n_body[1] + (v0[2] - o[2]) * n_body[2]
            ok = np.abs(denom) > 1e-12
            t_refined = num / np.where(ok, denom, 1.0)
            # Keep Embree's value if the float64 plane hit disagrees by more than float32 could explain.
            good = ok & (np.abs(t_refined - t_embree) <= 1e-4 * np.maximum(1.0, t_embree))
            t[idx] = np.where(good, t_refined, t_embree)
            n_cam = [R[0, k] * n_body[0] + R[1, k] * n_body[1] + R[2, k] * n_body[2] for k in range(3)]  # R^T n
            sign = np.where(n_cam[0] * xi + n_cam[1] * yi + n_cam[2] > 0, -1.0, 1.0)
            nx[idx], ny[idx], nz[idx] = sign * n_cam[0], sign * n_cam[1], sign * n_cam[2]
        return t, nx, ny, nz

    def blocks_points(self, o, sx, sy, sz, smax):
        """Embree segment test for gathered segments (1-D arrays)."""
        R, T = self.T_body_cam[:3, :3], self.T_body_cam[:3, 3]
        dirs = np.empty((len(sx), 3), np.float32)
        for k in range(3):
            dirs[:, k] = R[k, 0] * sx + R[k, 1] * sy + R[k, 2] * sz
        origin = (R @ o + T).astype(np.float32)
        res = self.body.embree.run(np.broadcast_to(origin, dirs.shape).copy(), dirs, dists=smax.astype(np.float32), output=1)
        return res["geomID"] >= 0


def _parts(scene: Scene):
    """Every intersectable part of the scene in the camera frame: capsules, boxes and meshes."""
    T_cam_world = np.linalg.inv(scene.T_world_cam)
    parts = []
    for i, placed in enumerate(scene.placed):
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
            parts.append(_BoxPart(len(parts), body.label, Tc[:3, :3].copy(), Tc[:3, 3].copy(), np.asarray(half, np.float64)))
    return parts


def _cast_camera(parts, X, Y, intr, margin):
    """Nearest hit of the rays (x, y, 1) (camera frame, so the ray parameter t is the z-depth).

    Returns t (H, W) float64 (inf on a miss), part index (H, W) int16 (-1 on a miss), and the unit
    camera-facing normal components (H, W) each, in the camera frame (0 on a miss).
    """
    h, w = X.shape
    best_t = np.full((h, w), np.inf)
    best = np.full((h, w), -1, np.int16)
    normals = np.zeros((3, h, w))
    for part in parts:
        window = part.window(intr, margin)
        if window is None:
            continue
        r0, r1, c0, c1 = window
        sl = (slice(r0, r1), slice(c0, c1))
        t, nx, ny, nz = part.cast(X[sl], Y[sl])
        t = np.reshape(t, (r1 - r0, c1 - c0))
        bt = best_t[sl]
        closer = t < bt
        np.copyto(bt, t, where=closer)
        np.copyto(best[sl], part.index, where=closer)
        for k, n in enumerate((nx, ny, nz)):
            np.copyto(normals[k][sl], np.reshape(n, t.shape), where=closer)
    return best_t, best, normals


def _projector_blocked(parts, lit, part_of, sx, sy, sz, length, baseline, intr, margin):
    """Is the segment from the projector centre (``baseline`` m along camera x) to each lit point blocked?

    ``sx, sy, sz`` (H, W) are the segments (point - projector) in the camera frame, ``length`` their norms;
    a segment counts as blocked only by geometry more than ``SHADOW_MARGIN`` before its point.
    """
    h, w = lit.shape
    blocked = np.zeros((h, w), bool)
    if not lit.any():
        return blocked
    projector = np.array([baseline, 0.0, 0.0])
    disparities = intr.fx * baseline / np.array([np.min(sz, where=lit, initial=np.inf), np.max(sz, where=lit, initial=0.0)])
    d_lo, d_hi = float(disparities.min()), float(disparities.max())
    smax = 1.0 - SHADOW_MARGIN / length
    for part in parts:
        if isinstance(part, _BoxPart) and part.inside and np.all(np.abs(part.Rc.T @ (projector - part.oc)) < part.half):
            continue  # a convex box holding the projector and every lit point cannot block a segment between them
        window = part.window(intr, 1, shift=projector)
        if window is None:
            continue
        # Projector-image window -> camera pixels: same rows (the projector is offset along x), columns
        # shifted by the disparity fx b / z; plus the rays' lateral jitter.
        r0, r1, c0, c1 = window
        r0, r1 = max(0, r0 - margin), min(h, r1 + margin)
        c0, c1 = max(0, int(math.floor(c0 + d_lo)) - margin - 1), min(w, int(math.ceil(c1 + d_hi)) + margin + 1)
        if r0 >= r1 or c0 >= c1:
            continue
        sl = (slice(r0, r1), slice(c0, c1))
        cand = lit[sl] & ~blocked[sl]
        if part.convex:
            cand &= part_of[sl] != part.index
        if not cand.any():
            continue
        if isinstance(part, _MeshPart):
            rows, cols = np.nonzero(cand)
            rows, cols = rows + r0, cols + c0
            hit = part.blocks_points(projector, sx[rows, cols], sy[rows, cols], sz[rows, cols], smax[rows, cols])
            blocked[rows[hit], cols[hit]] = True
        else:
            hit = part.blocks(projector, (sx[sl], sy[sl], sz[sl]), smax[sl])
            blocked[sl] |= cand & hit
    return blocked


# arccos on [0, 1] (Abramowitz & Stegun 4.4.46, |error| <= 2e-8 rad): sqrt(1 - x) * P(x).
_ACOS = tuple(np.float32(c) for c in (1.5707963050, -0.2145988016, 0.0889789874, -0.0501743046,
                                         0.0308918810, -0.0170881256, 0.0066700901, -0.0012624911))


def _acos32(cos):
    """arccos(clip(cos, 0, 1)) as float32; 1 - cos is taken in float64, so small angles keep their precision."""
    c = np.clip(cos, 0.0, 1.0)
    root = np.sqrt((1.0 - c).astype(np.float32))
    x = c.astype(np.float32)
    p = np.full_like(x, _ACOS[7])
    for coef in _ACOS[6::-1]:
        p *= x
        p += coef
    p *= root
    return p


def _grid(intr):
    u = np.arange(intr.width, dtype=np.float64)
    v = np.arange(intr.height, dtype=np.float64)
    return (u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy


def render(
    scene: Scene,
    sensor: DepthSensor | None = None,
    *,
    noise: bool = True,
    rng=None,
    axial: bool = True,
    lateral: bool = True,
) -> Frame:
    """Render one depth frame of ``scene`` from ``scene.T_world_cam``.

    Args:
        scene: the scene (``scene.make_scene``).
        sensor: the depth sensor (default ``DepthSensor.primesense()``).
        noise: add sensor noise; ``axial`` and ``lateral`` switch its two parts.
        rng: numpy Generator or int seed for the noise (None: fresh entropy).
    """
    require(isinstance(scene, Scene), f"scene must be a Scene, got {type(scene).__name__}")
    sensor = DepthSensor.primesense() if sensor is None else sensor
    require(isinstance(sensor, DepthSensor), f"sensor must be a DepthSensor, got {type(sensor).__name__}")
    if noise:
        rng = _as_rng(rng)
    with np.errstate(all="ignore"):  # misses and degenerate rays carry inf/NaN until they are masked
        return _render(scene, sensor, noise, rng, axial, lateral)


def _render(scene, sensor, noise, rng, axial, lateral):
    intr = sensor.intrinsics
    h, w = intr.height, intr.width
    X0, Y0 = _grid(intr)
    jitter = None
    margin = 1
    if noise and lateral:
        jitter = rng.standard_normal((2, h, w), dtype=np.float32)
        np.clip(jitter, -_JITTER_CLIP, _JITTER_CLIP, out=jitter)
        s0 = float(sensor.lateral_sigma_px(0.0))
        X = X0[None, :] + (s0 / intr.fx) * jitter[0]
        Y = Y0[:, None] + (s0 / intr.fy) * jitter[1]
        margin = int(math.ceil(_JITTER_CLIP * float(sensor.lateral_sigma_px(sensor.max_incidence)))) + 1
    else:
        X = np.broadcast_to(X0[None, :], (h, w))
        Y = np.broadcast_to(Y0[:, None], (h, w))
    parts = _parts(scene)
    z, part_of, (nx, ny, nz) = _cast_camera(parts, X, Y, intr, margin)
    z_cast = z
    hit = part_of >= 0
    part_labels = np.array([0] + [p.label for p in parts], np.int8)
    labels = part_labels[part_of + 1]

    # Geometry stays float64 (depth, normals, the grazing/range decisions); the noise model is float32.
    ndr = nx * X
    ndr += ny * Y
    ndr += nz  # n . r with r = (x, y, 1): negative on a hit (normals face the camera)
    rr = X * X
    rr += Y * Y
    rr += 1.0
    cos_theta = -ndr / np.sqrt(rr)
    if jitter is not None:
        # Re-intersect the hit's plane with the ray jittered by sigma_L(theta) instead of sigma_L(0).
        s = sensor.lateral_sigma_px(_acos32(cos_theta))
        X2 = X0[None, :] + (s * np.float32(1.0 / intr.fx)) * jitter[0]
        Y2 = Y0[:, None] + (s * np.float32(1.0 / intr.fy)) * jitter[1]
        denom = nx * X2
        denom += ny * Y2
        denom += nz
        ok = denom < -1e-9
        z = z * ndr / denom
        keep = ~ok
        np.copyto(z, z_cast, where=keep)
        np.copyto(X2, X, where=keep)
        np.copyto(Y2, Y, where=keep)
        np.copyto(denom, ndr, where=keep)
        X, Y, ndr = X2, Y2, denom
        rr = X * X
        rr += Y * Y
        rr += 1.0
        cos_theta = -ndr / np.sqrt(rr)
    theta = _acos32(cos_theta)
    cos_max = math.cos(sensor.max_incidence)
    grazing = hit & (cos_theta < cos_max)  # theta > max_incidence
    # Projector -> point s = z r - (b, 0, 0): n . s = z (n . r) - b n_x; cos = -(n . s) / |s|.
    sx = z * X
    sx -= sensor.baseline
    sy = z * Y
    dist = sx * sx
    dist += sy * sy
    dist += z * z
    np.sqrt(dist, out=dist)
    ns = z * ndr
    ns -= sensor.baseline * nx
    ok = hit & ~grazing
    projector_grazing = ok & (-ns < cos_max * dist)
    lit = ok & ~projector_grazing
    shadow = _projector_blocked(parts, lit, part_of, sx, sy, z, dist, sensor.baseline, intr, margin)
    if noise and axial:
        gauss = rng.standard_normal((h, w), dtype=np.float32)
        z = z + sensor.axial_sigma(z.astype(np.float32), theta) * gauss
    valid = lit & ~shadow
    out_of_range = valid & ((z < sensor.min_range) | (z > sensor.max_range))
    valid &= ~out_of_range
    status = np.full((h, w), VALID, np.int8)
    for mask, code in ((~hit, MISS), (grazing, GRAZING), (projector_grazing, PROJECTOR_GRAZING),
                       (shadow, SHADOW), (out_of_range, OUT_OF_RANGE)):
        np.copyto(status, code, where=mask)
    depth = np.zeros((h, w), np.float32)
    np.copyto(depth, z, where=valid, casting="same_kind")
    incidence = np.where(hit, theta, np.float32(np.nan))
    return Frame(depth, labels, status, incidence, scene.T_world_cam.copy())
