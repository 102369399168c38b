"""Triangle meshes (the object), cast with Embree over their window; each hit is re-intersected with its
triangle's plane in float64 (Embree works in float32)."""

from __future__ import annotations

import numpy as np

from nbvjax.sim.render.numerics import dot3, lin
from nbvjax.sim.render.part import CUBE, Part
from nbvjax.sim.render.windows import intersect

__all__ = ["MeshPart"]


class MeshPart(Part):
    """A mesh ``Body`` placed at ``T_cam_body`` (4, 4)."""

    convex = False
    cost_weight = 4  # an Embree cast costs about 4 closed-form ones per pixel

    def __init__(self, index, label, body, T_cam_body):
        super().__init__(index, label)
        self.body = body
        self.T_cam_body = T_cam_body
        self.T_body_cam = np.linalg.inv(T_cam_body)
        self.center = T_cam_body[:3, :3] @ body.center + T_cam_body[:3, 3]
        lo, hi = body.box
        corners = 0.5 * (lo + hi) + 0.5 * (hi - lo) * CUBE
        self.corners = corners @ T_cam_body[:3, :3].T + T_cam_body[:3, 3]

    def prepare(self):
        """Build the body's Embree scene here, not in a band's thread."""
        _ = self.body.embree

    def hull_sets(self, shift):
        c, p = (self.center, self.corners) if shift is None else (self.center - shift, self.corners - shift)
        return np.stack([c + self.body.radius * CUBE, p])

    def combine(self, rects, intr):
        r = intersect(rects[0], rects[1])  # bounding sphere and bounding box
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
            dirs[:, k] = lin(x, y, R[k, 0], R[k, 1], R[k, 2])
        res = body.embree.run(np.broadcast_to(o.astype(np.float32), dirs.shape).copy(), dirs, output=1)
        t = np.full(len(x), np.inf, np.float32)
        prim = res["primID"]
        idx = np.nonzero(res["geomID"] >= 0)[0]
        if idx.size:
            t[idx] = self._refine(prim[idx], res["tfar"][idx].astype(np.float64), x[idx], y[idx])
        return t.reshape(shape), prim.reshape(shape)

    def _refine(self, p, t_embree, x, y):
        """Re-intersect the rays (x, y, 1) with the planes of their hit triangles ``p`` in float64; Embree's
        ``t_embree`` is kept where the two disagree by more than float32 could explain."""
        body, T = self.body, self.T_body_cam
        R, o = T[:3, :3], T[:3, 3]
        n_body = body.face_normals[p].T  # (3, m)
        v0 = body.triangles[p, 0].T
        xi, yi = x.astype(np.float64), y.astype(np.float64)
        d = [R[k, 0] * xi + R[k, 1] * yi + R[k, 2] for k in range(3)]
        denom = d[0] * n_body[0] + d[1] * n_body[1] + d[2] * n_body[2]
        num = (v0[0] - o[0]) * n_body[0] + (v0[1] - o[1]) * n_body[1] + (v0[2] - o[2]) * n_body[2]
        ok = np.abs(denom) > 1e-12
        t_refined = num / np.where(ok, denom, 1.0)
        good = ok & (np.abs(t_refined - t_embree) <= 1e-4 * np.maximum(1.0, t_embree))
        return np.where(good, t_refined, t_embree)

    def normals(self, hits, index, t, x, y):
        R = self.T_body_cam[:3, :3]
        n_body = np.moveaxis(self.body.face_normals[hits if index is None else np.take(hits, index)], -1, 0)
        n_cam = [R[0, k] * n_body[0] + R[1, k] * n_body[1] + R[2, k] * n_body[2] for k in range(3)]  # R^T n
        sign = np.where(n_cam[0] * x + n_cam[1] * y + n_cam[2] > 0, -1.0, 1.0)
        return tuple((sign * n).astype(np.float32) for n in n_cam)

    def blocks(self, o, sx, sy, sz, A, smax):
        """Embree segment test for gathered segments (1-D arrays; ``A`` unused)."""
        R, T = self.T_body_cam[:3, :3], self.T_body_cam[:3, 3]
        dirs = np.empty((len(sx), 3), np.float32)
        for k in range(3):
            dirs[:, k] = dot3(sx, sy, sz, R[k])
        origin = (R @ o + T).astype(np.float32)
        res = self.body.embree.run(
            np.broadcast_to(origin, dirs.shape).copy(), dirs, dists=smax.astype(np.float32), output=1
        )
        return res["geomID"] >= 0
