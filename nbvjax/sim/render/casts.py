"""The two casts of a band of rows: camera rays to their nearest hit, and segments from the projector
to the lit points (is each point in the projector's shadow?). Each part is cast only over its pixel
windows (``windows.part_windows``), in the camera image or the projector's."""

from __future__ import annotations

import math

import numpy as np

from nbvjax.sim.render.capsule import CapsulePart, capsule_normals, capsules_segments_hit

__all__ = ["SHADOW_MARGIN", "cast_camera", "projector_blocked"]

SHADOW_MARGIN = 2e-4  # m: a projector ray counts as blocked only by geometry this far before the point


class _Nearest:
    """The nearest hit so far of each camera ray of a band: depth ``t`` (inf: none), part index ``part``
    (-1: none) and the unit camera-facing normal (0 on a miss)."""

    def __init__(self, X, Y, t, part, normals):
        self.X, self.Y = X, Y
        self.t, self.part, self.normals = t, part, normals
        self._flat_xy = None
        self.capsule_rows = []  # band indices whose normals are left to ``capsule_normals``

    @classmethod
    def empty(cls, X, Y):
        h, w = X.shape
        normals = [np.zeros((h, w), np.float32) for _ in range(3)]
        return cls(X, Y, np.full((h, w), np.inf, np.float32), np.full((h, w), -1, np.int16), normals)

    @classmethod
    def first(cls, part, X, Y, A):
        """The hits of ``part``, cast over the whole band."""
        t, hits = part.cast(X, Y, A)
        hit = t < np.inf
        best = np.where(hit, np.int16(part.index), np.int16(-1))
        normals = [n.astype(np.float32, copy=False) for n in part.normals(hits, None, t, X, Y)]
        if not hit.all():
            for n in normals:
                n[~hit] = 0.0
        return cls(X, Y, t, best, normals)

    def flat_xy(self):
        """The band's ray coordinates x, y, flattened (made on first use)."""
        if self._flat_xy is None:
            self._flat_xy = [np.ascontiguousarray(a).reshape(-1) for a in (self.X, self.Y)]
        return self._flat_xy

    def merge(self, part, r0, r1, c0, c1, A):
        """Cast ``part`` over the band's rows r0 .. r1, columns c0 .. c1 and keep its hits that are nearer."""
        w = self.t.shape[1]
        sl = (slice(r0, r1), slice(c0, c1))
        t, hits = part.cast(self.X[sl], self.Y[sl], A[sl])
        closer = np.flatnonzero(t < self.t[sl])  # flat indices into the window ...
        if not closer.size:
            return
        rows = closer + (r0 * w + c0)  # ... and into the band
        if c1 - c0 != w:
            rows += (closer // (c1 - c0)) * (w - (c1 - c0))
        fx, fy = self.flat_xy()
        tc = np.take(t, closer)
        self.t.reshape(-1)[rows] = tc
        self.part.reshape(-1)[rows] = part.index
        if isinstance(part, CapsulePart):
            self.capsule_rows.append(rows)  # normals once at the end, for the pixels the capsules keep
            return
        vals = part.normals(hits, closer, tc, np.take(fx, rows), np.take(fy, rows))
        for n, v in zip(self.normals, vals):
            n.reshape(-1)[rows] = v


def _band_windows(parts, windows, b0, h):
    """(part, r0, r1, c0, c1) for each part's windows that meet the rows b0 .. b0 + h (rows relative to
    b0), the parts holding the camera (the room) first: they cover the image, the background."""
    b1 = b0 + h
    for part in sorted(parts, key=lambda p: not p.inside):
        for r0, r1, c0, c1 in windows[part.index]:
            r0, r1 = max(r0, b0) - b0, min(r1, b1) - b0
            if r0 < r1:
                yield part, r0, r1, c0, c1


def cast_camera(parts, windows, X, Y, A, b0):
    """Nearest hit of the rays (x, y, 1) (camera frame, so the ray parameter t is the z-depth) for the
    image rows b0 .. b0 + len(X) (``windows``: each part's pixel windows in the image).

    Returns t float32 (inf on a miss), part index int16 (-1 on a miss), and the unit camera-facing
    normal components float32, in the camera frame (0 on a miss), each of the band's shape.
    """
    h, w = X.shape
    nearest = None
    for part, r0, r1, c0, c1 in _band_windows(parts, windows, b0, h):
        if nearest is None and (r1 - r0, c1 - c0) == (h, w):
            nearest = _Nearest.first(part, X, Y, A)
            continue
        if nearest is None:
            nearest = _Nearest.empty(X, Y)
        nearest.merge(part, r0, r1, c0, c1, A)
    if nearest is None:
        nearest = _Nearest.empty(X, Y)
    if nearest.capsule_rows:
        fx, fy = nearest.flat_xy()
        rows = np.concatenate(nearest.capsule_rows)
        capsule_normals(parts, nearest.t, nearest.part, fx, fy, nearest.normals, rows)
    return nearest.t, nearest.part, nearest.normals


class _ProjectorBand:
    """What the projector test of one band needs about its lit points, and which are blocked so far.

    ``lit_z``: the depth of the lit points, NaN elsewhere; ``u_proj``: each point's column in the projector
    image; [``d_lo``, ``d_hi``]: the disparities fx b / z of the lit points; ``margin``: the rays' lateral
    jitter bound in pixels."""

    def __init__(self, lit, part_of, sx, sz, baseline, intr, margin, b0):
        self.part_of, self.margin, self.b0 = part_of, margin, b0
        self.h, self.w = lit.shape
        self.blocked = np.zeros(lit.shape, bool)
        self.lit_z = np.where(lit, sz, np.float32(np.nan))
        # (fmin/fmax skip NaN: the depth range of the lit points, far cheaper than a min with where=)
        z_range = np.array([np.fmin.reduce(self.lit_z, axis=None), np.fmax.reduce(self.lit_z, axis=None)])
        disparities = intr.fx * baseline / z_range
        self.d_lo, self.d_hi = float(disparities.min()), float(disparities.max())
        u_proj = sx / sz  # column of each point in the projector image: fx u_proj + cx
        u_proj *= np.float32(intr.fx)
        u_proj += np.float32(intr.cx)
        self.u_proj = u_proj

    def candidates(self, part, window, z_min):
        """Flat band indices of the lit, not yet blocked points that ``part`` may shadow through its
        projector-image ``window``: those whose point projects into the window and lies beyond the part's
        nearest depth ``z_min`` (and, for a convex part, is not on the part itself). None if there are none."""
        h, w = self.h, self.w
        pr0, pr1, pc0, pc1 = window
        margin, b0 = self.margin, self.b0
        # Projector-image window -> camera pixels: same rows (the projector is offset along x) plus the
        # rays' lateral jitter, columns shifted by the disparity fx b / z.
        r0, r1 = max(b0, pr0 - margin) - b0, min(b0 + h, pr1 + margin) - b0
        # (a window clipped at the image border extends beyond it)
        c0 = max(0, int(math.floor(pc0 + self.d_lo)) - margin - 1) if pc0 > 0 else 0
        c1 = min(w, int(math.ceil(pc1 + self.d_hi)) + margin + 1) if pc1 < w else w
        if r0 >= r1 or c0 >= c1:
            return None
        sl = (slice(r0, r1), slice(c0, c1))
        cand = self.lit_z[sl] >= z_min
        if part.convex:
            cand &= self.part_of[sl] != part.index
        up = self.u_proj[sl]
        if pc0 > 0:
            cand &= up >= pc0 - 1
        if pc1 < w:
            cand &= up <= pc1 + 1
        cand &= ~self.blocked[sl]
        rows = np.flatnonzero(cand)  # flat indices into the window (cheaper than a 2-D nonzero) ...
        if not rows.size:
            return None
        if c1 - c0 != w:
            rows += (rows // (c1 - c0)) * (w - (c1 - c0))
        rows += r0 * w + c0  # ... and into the band
        return rows


def projector_blocked(parts, windows, lit, part_of, sx, sy, sz, A, length, baseline, intr, margin, b0):
    """Is the segment from the projector centre (``baseline`` m along camera x) to each lit point blocked?

    For the image rows b0 .. b0 + len(lit); ``windows``: each part's pixel windows in the projector image.
    ``sx, sy, sz`` are the segments (point - projector) in the camera frame, ``A`` and ``length`` their
    squared norms and norms; a segment counts as blocked only by geometry more than ``SHADOW_MARGIN``
    before its point. A part is tested only on the lit pixels whose point projects into the part's
    window in the projector image and lies beyond the part's nearest depth.
    """
    if not lit.any():
        return np.zeros(lit.shape, bool)
    projector = np.array([baseline, 0.0, 0.0])
    band = _ProjectorBand(lit, part_of, sx, sz, baseline, intr, margin, b0)
    blocked = band.blocked.reshape(-1)
    smax = np.float32(1.0) - np.float32(SHADOW_MARGIN) / length
    flat = [a.reshape(-1) for a in (sx, sy, sz, A, smax)]
    capsules, capsule_rows = [], []  # capsules are tested together at the end (one vectorised pass)
    for part in parts:
        if not windows[part.index] or part.cannot_block(projector):
            continue
        z_min = part.z_min()
        for window in windows[part.index]:
            rows = band.candidates(part, window, z_min)
            if rows is None:
                continue
            if isinstance(part, CapsulePart) and part.length > 0:
                capsules.append(part)
                capsule_rows.append(rows)
                continue
            g = [np.take(a, rows) for a in flat]
            blocked[rows[part.blocks(projector, *g)]] = True
    if capsules:
        rows, hit = capsules_segments_hit(projector, capsules, capsule_rows, flat)
        blocked[rows[hit]] = True
    return band.blocked
