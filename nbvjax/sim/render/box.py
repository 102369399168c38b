"""Oriented boxes (robot links, the table, the room), cast by slabs; from inside a box (the room), 1/t
of the exit face is the maximum of three functions linear in the ray."""

from __future__ import annotations

import numpy as np

from nbvjax.sim.render.numerics import F32, dot3, lin
from nbvjax.sim.render.part import CUBE, Part

__all__ = ["BoxPart", "box_normal_table"]


def box_normal_table(Rc) -> np.ndarray:
    """Camera-facing unit normals of faces ``code`` = 2 k + [d . e_k > 0]: -e_k if d . e_k > 0, else e_k."""
    table = np.empty((6, 3), np.float32)
    for k in range(3):
        table[2 * k], table[2 * k + 1] = Rc[:, k], -Rc[:, k]
    return table


class BoxPart(Part):
    """The box with axes ``Rc`` (columns), centre ``oc`` (camera frame) and ``half`` extents."""

    def __init__(self, index, label, Rc, oc, half):
        super().__init__(index, label)
        self.Rc, self.oc, self.half = Rc, oc, half
        self.inside = bool(np.all(np.abs(Rc.T @ (-oc)) < half))
        self.table = box_normal_table(Rc)

    def corners(self):
        return self.oc + (CUBE * self.half) @ self.Rc.T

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

    def _slab(self, x, y, q, k):
        """The ray parameters (lo, hi) between the two faces normal to axis k (``q``: the camera centre in
        box coordinates) and the face code bit [d . e_k > 0]."""
        e = self.Rc[:, k]
        dk = lin(x, y, e[0], e[1], e[2])
        inv = np.divide(1.0, dk)
        s1 = inv * F32(-self.half[k] - q[k])
        s2 = inv * F32(self.half[k] - q[k])
        return np.fmin(s1, s2), np.fmax(s1, s2), (dk > 0).view(np.int8)

    def cast(self, x, y, A):
        if self.inside:
            return self._cast_inside(x, y)
        q = -(self.Rc.T @ self.oc)  # box coordinates of the camera centre
        t_near, t_far, face = self._slab(x, y, q, 0)
        code = face.copy()
        for k in (1, 2):
            lo, hi, face = self._slab(x, y, q, k)
            np.copyto(code, face + np.int8(2 * k), where=lo > t_near)
            np.fmax(t_near, lo, out=t_near)
            np.fmin(t_far, hi, out=t_far)
        np.copyto(t_near, np.inf, where=~((t_near <= t_far) & (t_near > 0)))
        return t_near, code

    def _exit_weight(self, x, y, m, k):
        """d_k / (m_k +- h_k), the larger of the two (1 / t of the exit through the faces normal to axis k),
        and the face code bit [d . e_k > 0]."""
        e = self.Rc[:, k]
        dk = lin(x, y, e[0], e[1], e[2])
        pos, neg = 1.0 / (m[k] + self.half[k]), 1.0 / (m[k] - self.half[k])  # > 0 and < 0
        wk = dk * F32(pos)
        np.maximum(wk, dk * F32(neg), out=wk)
        return wk, (dk > 0).view(np.int8)

    def _cast_inside(self, x, y):
        """Camera inside the box: the exit face. 1 / t is linear in the ray: 1/t = max_k d_k / (m_k +- h_k)."""
        m = self.Rc.T @ self.oc
        best, face = self._exit_weight(x, y, m, 0)
        code = face.copy()
        for k in (1, 2):
            wk, face = self._exit_weight(x, y, m, k)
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
        lo, hi = self._segment_slab(sx, sy, sz, q, 0)
        t_near, t_far = np.maximum(lo, 0.0, out=lo), np.minimum(hi, smax, out=hi)
        for k in (1, 2):
            lo, hi = self._segment_slab(sx, sy, sz, q, k)
            np.fmax(t_near, lo, out=t_near)
            np.fmin(t_far, hi, out=t_far)
        return t_near <= t_far

    def _segment_slab(self, sx, sy, sz, q, k):
        inv = np.divide(1.0, dot3(sx, sy, sz, self.Rc[:, k]))
        s1 = inv * F32(-self.half[k] - q[k])
        s2 = inv * F32(self.half[k] - q[k])
        return np.fmin(s1, s2), np.fmax(s1, s2)

    def cannot_block(self, o):
        """A convex box holding the camera (so every lit point) and the projector ``o`` cannot block a
        segment between them."""
        return self.inside and bool(np.all(np.abs(self.Rc.T @ (np.asarray(o) - self.oc)) < self.half))
