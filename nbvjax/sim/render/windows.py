"""Pixel windows: the rectangles of the image (rows r0 .. r1, columns c0 .. c1) a part can cover.

Each part is cast only over its windows, found by projecting point sets whose convex hulls cover it
(``Part.hull_sets``) and combining their rectangles (``Part.combine``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["Rect", "area", "intersect", "part_windows", "rects", "union"]

Rect = tuple[int, int, int, int]  # (r0, r1, c0, c1): rows r0 .. r1 - 1, columns c0 .. c1 - 1
_EPS_Z = 1e-6


def rects(points, intr, margin: int) -> list[Rect | None]:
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
    out: list[Rect | None] = []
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


def union(a: Rect | None, b: Rect | None) -> Rect | None:
    """The smallest window holding both (None: empty)."""
    if a is None or b is None:
        return a if b is None else b
    return min(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), max(a[3], b[3])


def intersect(a: Rect | None, b: Rect | None) -> Rect | None:
    """The pixels in both windows, None if none."""
    if a is None or b is None:
        return None
    r = max(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), min(a[3], b[3])
    return r if r[0] < r[1] and r[2] < r[3] else None


def area(r: Rect | None) -> int:
    """Pixels in a window."""
    return 0 if r is None else (r[1] - r[0]) * (r[3] - r[2])


def part_windows(parts, intr, margin: int, shift=None) -> list[list[Rect]]:
    """Each part's pixel windows (a list per part), from one projection of all their hull point sets;
    ``shift`` (3,): the centre of projection in the camera frame (None: the camera itself)."""
    sets = [p.hull_sets(shift) for p in parts]
    counts = [len(q) for q in sets]
    found = rects(np.concatenate(sets), intr, margin) if sum(counts) else []
    out, i = [], 0
    for p, n in zip(parts, counts):
        out.append(p.combine(found[i : i + n], intr))
        i += n
    return out
