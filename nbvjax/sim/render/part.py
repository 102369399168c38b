"""What every intersectable part of a scene offers the casts (capsules, boxes and meshes implement it)."""

from __future__ import annotations

import numpy as np

__all__ = ["CUBE", "Part"]

CUBE = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float64)  # (8, 3)


class Part:
    """One thing the renderer intersects, in the camera frame of the current frame.

    ``cast(x, y, A)`` gives the z-depth of the first hit of the camera rays (x, y, 1) (``A`` = x^2 + y^2 + 1)
    over a window, inf on a miss, float32, and what ``normals`` needs about the hits (face codes, triangle
    ids or None); ``normals(hits, index, t, x, y)`` the camera-facing unit normals of the hits at the flat
    window indices ``index`` (None: all) of that ``cast``, whose t, x and y are given; ``blocks`` whether
    segments from a point cross the part. Parts keep no per-cast state, so bands of one frame can be cast
    concurrently.
    """

    convex = True  # a convex part cannot shadow the points on its own surface from the projector
    inside = False  # the camera is inside the part (a room): it covers the whole image
    cost_weight = 1  # relative cost per window pixel of a cast (for scheduling bands)

    def __init__(self, index: int, label: int):
        self.index, self.label = index, label

    def prepare(self) -> None:
        """Build what the casts need before bands run concurrently (nothing by default)."""

    def hull_sets(self, shift) -> np.ndarray:
        """Point sets (K, P, 3), camera frame less ``shift`` (3,) if given, whose hulls cover the part."""
        raise NotImplementedError

    def combine(self, rects, intr) -> list:
        """The part's windows from the rectangles of its ``hull_sets`` (``windows.rects``)."""
        raise NotImplementedError

    def z_min(self) -> float:
        """The smallest camera z of the part."""
        raise NotImplementedError

    def cast(self, x, y, A) -> tuple:
        """(t, hits): see the class docstring."""
        raise NotImplementedError

    def normals(self, hits, index, t, x, y) -> tuple:
        """(nx, ny, nz) float32: see the class docstring."""
        raise NotImplementedError

    def blocks(self, o, sx, sy, sz, A, smax) -> np.ndarray:
        """Do the segments o + s (sx, sy, sz), s in [0, smax] (``A`` = |(sx, sy, sz)|^2), meet the part?
        (1-D arrays of gathered segments, or arrays of one shape; ``o`` (3,) camera frame.)"""
        raise NotImplementedError

    def cannot_block(self, o) -> bool:
        """True when no segment from ``o`` to a lit point can meet the part (the test may be skipped)."""
        return False
