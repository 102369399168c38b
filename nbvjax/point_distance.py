"""Exact point-to-triangle distances and the index that answers nearest-surface queries with them.

``point_triangle_distance`` measures to one triangle per point; ``SurfaceIndex`` holds a triangle set and
answers, for many points, the exact distance to the nearest triangle (``distance``) or whether it is
within a radius (``within``), with KD-trees of the triangles' centroids bounding which triangles need
testing. Metres; float64. ``nbvjax.metrics`` is built on them.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.spatial import KDTree

__all__ = ["SurfaceIndex", "kd_workers", "point_triangle_distance"]

_PAIR_CHUNK = 262_144  # point-triangle pairs evaluated at once (bounds memory)
_POINT_CHUNK = 8_192  # query points per KD-tree ball query
_UPPER_BOUND_K = 2  # nearest centroids per size class tried for the first distance bound
_PARALLEL_QUERIES = 4_096  # below this many points a KD-tree query's threads cost more than they save


def kd_workers(n_points: int) -> int:
    """The ``workers`` argument for a SciPy KD-tree query of ``n_points`` points: every core for a large
    query, one thread for a small one (the same answers either way)."""
    return -1 if n_points >= _PARALLEL_QUERIES else 1


def _dot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", x, y)


def _safe_div(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    return np.divide(num, den, out=np.zeros_like(num), where=den != 0)


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from each p to the segment [a, b] (a == b allowed)."""
    ab = b - a
    t = np.clip(_safe_div(_dot(p - a, ab), _dot(ab, ab)), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def point_triangle_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Exact Euclidean distance from p[i] to the triangle (a[i], b[i], c[i]); all (N, 3) float64.

    Classifies p into the Voronoi regions of the triangle's vertices, edges and face (the test order
    of Ericson, Real-Time Collision Detection, Sec. 5.1.5) and measures to the closest point there.
    Degenerate (zero-area or needle) triangles fall back to the nearest of their three edges.
    """
    ab, ac, ap, bp, cp = b - a, c - a, p - a, p - b, p - c
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    d3, d4 = _dot(ab, bp), _dot(ac, bp)
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
    vc, vb, va = d1 * d4 - d3 * d2, d5 * d2 - d1 * d6, d3 * d6 - d5 * d4
    on_ab = a + _safe_div(d1, d1 - d3)[:, None] * ab
    on_ac = a + _safe_div(d2, d2 - d6)[:, None] * ac
    on_bc = b + _safe_div(d4 - d3, (d4 - d3) + (d5 - d6))[:, None] * (c - b)
    denom = va + vb + vc
    inside = a + _safe_div(vb, denom)[:, None] * ab + _safe_div(vc, denom)[:, None] * ac
    regions = [
        (d1 <= 0) & (d2 <= 0),  # vertex a
        (d3 >= 0) & (d4 <= d3),  # vertex b
        (vc <= 0) & (d1 >= 0) & (d3 <= 0),  # edge ab
        (d6 >= 0) & (d5 <= d6),  # vertex c
        (vb <= 0) & (d2 >= 0) & (d6 <= 0),  # edge ac
        (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0),  # edge bc
    ]
    closest = np.select([r[:, None] for r in regions], [a, b, on_ab, c, on_ac, on_bc], default=inside)
    dist = np.linalg.norm(p - closest, axis=1)
    # denom = |ab x ac|^2: near zero the barycentric division is meaningless; the edges are exact enough.
    degenerate = denom <= 1e-12 * _dot(ab, ab) * _dot(ac, ac)
    if degenerate.any():
        q, x, y, z = p[degenerate], a[degenerate], b[degenerate], c[degenerate]
        dist[degenerate] = np.minimum.reduce(
            [_segment_distance(q, x, y), _segment_distance(q, x, z), _segment_distance(q, y, z)]
        )
    return dist


@dataclass(frozen=True)
class _SizeClass:
    """Triangles whose centroid-to-vertex radius is at most ``radius``, with a KD-tree of centroids."""

    faces: np.ndarray  # indices into the index's triangles
    tree: KDTree
    radius: float


class SurfaceIndex:
    """Exact nearest-surface distance queries against a triangle set.

    Every point of a triangle lies within its radius r (largest centroid-to-vertex distance) of its
    centroid, so a triangle at distance <= u from a query has its centroid within u + r. Given any
    upper bound u (the exact distance to a few nearby triangles), a ball query of radius u + r over
    the centroids finds every triangle that can be closer, and the minimum over those is exact.
    Triangles are grouped in size classes (radii within a factor of two, small ones pooled) so that a
    few large triangles do not widen the search among many small ones.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        self.triangles = vertices[faces]  # (F, 3, 3)
        centroids = self.triangles.mean(axis=1)
        radii = np.linalg.norm(self.triangles - centroids[:, None], axis=2).max(axis=1)
        self.classes = [
            _SizeClass(members, KDTree(centroids[members]), float(radii[members].max()))
            for members in _size_classes(radii)
        ]

    @property
    def empty(self) -> bool:
        return len(self.triangles) == 0

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) exact distances from ``points`` to the surface (inf for an empty index)."""
        out = np.full(len(points), np.inf)
        if self.empty:
            return out
        for start in range(0, len(points), _POINT_CHUNK):
            chunk = points[start : start + _POINT_CHUNK]
            best = self._upper_bound(chunk)
            out[start : start + len(chunk)] = self._search(chunk, best, best)
        return out

    def within(self, points: np.ndarray, radius: float) -> np.ndarray:
        """(N,) bool: whether each of ``points`` lies within ``radius`` (m) of the surface; the same as
        ``distance(points) <= radius``, but a point whose first bound is already within needs no search."""
        out = np.zeros(len(points), bool)
        if self.empty:
            return out
        for start in range(0, len(points), _POINT_CHUNK):
            chunk = points[start : start + _POINT_CHUNK]
            best = self._upper_bound(chunk)
            near = best <= radius
            far = np.flatnonzero(~near)
            if len(far):
                near[far] = self._search(chunk[far], np.full(len(far), float(radius)), best[far]) <= radius
            out[start : start + len(chunk)] = near
        return out

    def _search(self, points: np.ndarray, search: np.ndarray, best: np.ndarray) -> np.ndarray:
        """``best`` lowered to the exact distance wherever a triangle lies within ``search`` (per point)."""
        for cls in self.classes:
            # A hair of slack so that rounding in the KD-tree never drops the closest triangle.
            found = cls.tree.query_ball_point(points, search + cls.radius * (1 + 1e-9) + 1e-12)
            counts = np.fromiter(map(len, found), np.intp, len(points))
            local = np.fromiter(itertools.chain.from_iterable(found), np.intp, int(counts.sum()))
            query = np.repeat(np.arange(len(points)), counts)
            best = np.minimum(best, self._pair_minimum(points, query, cls.faces[local], len(points)))
        return best

    def _upper_bound(self, points: np.ndarray) -> np.ndarray:
        """Exact distance to the few triangles with the nearest centroids in each class: >= the true one."""
        best = np.full(len(points), np.inf)
        for cls in self.classes:
            k = min(_UPPER_BOUND_K, len(cls.faces))
            _, nearest = cls.tree.query(points, k=k, workers=kd_workers(len(points)))
            nearest = nearest.reshape(len(points), k)
            query = np.repeat(np.arange(len(points)), k)
            best = np.minimum(best, self._pair_minimum(points, query, cls.faces[nearest.ravel()], len(points)))
        return best

    def _pair_minimum(self, points: np.ndarray, query: np.ndarray, faces: np.ndarray, n: int) -> np.ndarray:
        """Per query point, the minimum distance over its (query[i], faces[i]) pairs (inf if none)."""
        best = np.full(n, np.inf)
        for start in range(0, len(query), _PAIR_CHUNK):
            q, f = query[start : start + _PAIR_CHUNK], faces[start : start + _PAIR_CHUNK]
            tri = self.triangles[f]
            np.minimum.at(best, q, point_triangle_distance(points[q], tri[:, 0], tri[:, 1], tri[:, 2]))
        return best


def _size_classes(radii: np.ndarray) -> list[np.ndarray]:
    """Face indices grouped by radius: all below twice the median together, then factor-of-two bands."""
    if len(radii) == 0:
        return []
    base = max(float(np.median(radii)), float(radii.max()) * 1e-9, 1e-300)
    band = np.floor(np.log2(np.maximum(radii, base) / base)).astype(np.int64)  # [base, 2 base) -> 0, ...
    return [np.flatnonzero(band == b) for b in np.unique(band)]
