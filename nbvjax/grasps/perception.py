"""The initial grasp's perception: one depth image to the object's points on the table (world frame).

Back-project the valid pixels, fit the table plane (RANSAC among near-horizontal planes, refined by least
squares) or take a known table height, keep the points above the table inside its inliers' extent, and
of those the largest cluster. World frame = the robot base frame (z up); metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nbvjax._checks import require
from nbvjax.camera import pixel_rays
from nbvjax.point_distance import kd_workers
from nbvjax.sensor import DepthSensor

__all__ = [
    "SegmentationOptions",
    "TabletopObject",
    "backproject",
    "fit_table",
    "largest_cluster",
    "object_points",
    "proxy_sdf",
]

_MAX_TILT = math.radians(20.0)  # the fitted table plane's largest tilt from horizontal


@dataclass(frozen=True)
class SegmentationOptions:
    """How the object is told from the table (m): points between ``table_tolerance`` and ``max_height``
    above the plane, in the largest cluster of points linked within ``cluster_radius``; the plane fit
    draws ``ransac_iterations`` triples and counts inliers within ``table_tolerance``."""

    table_tolerance: float
    max_height: float
    cluster_radius: float
    ransac_iterations: int


@dataclass(frozen=True)
class TabletopObject:
    """The object's points (n, 3) (world) and the table plane ``normal . p = offset`` (unit normal, up)."""

    points: np.ndarray
    normal: np.ndarray
    offset: float


def backproject(depth: np.ndarray, T_world_cam: np.ndarray, sensor: DepthSensor) -> np.ndarray:
    """World points (n, 3) of the valid (finite, > 0) pixels of a z-depth image (m)."""
    rays = np.asarray(pixel_rays(sensor.intrinsics), np.float64)  # (h, w, 3) with z = 1
    valid = np.isfinite(depth) & (depth > 0)
    p = rays[valid] * depth[valid][:, None]
    return p @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]


def fit_table(points: np.ndarray, cam: np.ndarray, tol: float, iterations: int, rng, max_tilt: float):
    """RANSAC plane among near-horizontal planes; returns (unit normal towards the camera, offset d:
    n . p = d on the plane) refined by least squares on its inliers."""
    sub = points if len(points) <= 20000 else points[rng.choice(len(points), 20000, replace=False)]
    tri = sub[rng.integers(0, len(sub), size=(iterations, 3))]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    good = norm > 1e-9
    n = n[good] / norm[good, None]
    n *= np.sign(n[:, 2:3] + 1e-12)
    flat = n[:, 2] >= math.cos(max_tilt)
    require(np.any(flat), "depth has no near-horizontal plane (the table) to remove")
    n, tri = n[flat], tri[good][flat]
    d = np.sum(n * tri[:, 0], axis=1)
    counts = (np.abs(sub @ n.T - d) < tol).sum(axis=0)
    b = int(np.argmax(counts))
    nb, db = n[b], d[b]
    for _ in range(2):  # least-squares refinement on the full set's inliers
        inl = points[np.abs(points @ nb - db) < tol]
        m = inl.mean(axis=0)
        _, _, vt = np.linalg.svd(inl - m, full_matrices=False)
        nb = vt[2] * np.sign(vt[2, 2] + 1e-12)
        db = float(nb @ m)
    if nb @ cam - db < 0:
        nb, db = -nb, -db
    return nb, db


def largest_cluster(points: np.ndarray, radius: float) -> np.ndarray:
    """Mask (n,) of the largest connected set of points linked by distances below ``radius``."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import KDTree

    pairs = KDTree(points).query_pairs(radius, output_type="ndarray")
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(points), len(points)))
    _, lab = connected_components(g, directed=False)
    return lab == np.argmax(np.bincount(lab))


def _above_table(pts: np.ndarray, n: np.ndarray, d: float, options: SegmentationOptions) -> np.ndarray:
    """Mask of the tabletop region's object points: above the plane (within the height band) and, in the
    plane, inside the bounding box of the table inliers."""
    tol = options.table_tolerance
    h = pts @ n - d
    on_table = np.abs(h) < tol
    require(np.count_nonzero(on_table) >= 3, "depth shows no table plane: no points within table_tolerance of it")
    e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    uv = np.stack([pts @ e1, pts @ e2], axis=1)
    lo, hi = uv[on_table].min(axis=0), uv[on_table].max(axis=0)
    return (h > tol) & (h < options.max_height) & np.all((uv >= lo) & (uv <= hi), axis=1)


def object_points(
    depth: np.ndarray, T_world_cam: np.ndarray, sensor: DepthSensor, table_z, options: SegmentationOptions, rng
) -> TabletopObject:
    """The object's points on the table from one depth image (``T_world_cam`` float64): the table plane
    fitted with ``rng`` when ``table_z`` is None, else horizontal at ``table_z`` (m). Raises ValueError
    when there are no valid pixels, no table plane or fewer than 10 object points."""
    pts = backproject(depth, T_world_cam, sensor)
    require(len(pts) >= 3, "depth has no valid pixels (all 0 or NaN)")
    if table_z is None:
        tol, iterations = options.table_tolerance, options.ransac_iterations
        n, d = fit_table(pts, T_world_cam[:3, 3], tol, iterations, rng, _MAX_TILT)
    else:
        n, d = np.array([0.0, 0.0, 1.0]), float(table_z)
        require(T_world_cam[2, 3] > d, f"table_z={table_z} m is not below the camera (z = {T_world_cam[2, 3]:.3f} m)")
    keep = _above_table(pts, n, d, options)
    require(np.count_nonzero(keep) >= 10, "depth has no object points above the table (fewer than 10)")
    obj = pts[keep]
    obj = obj[largest_cluster(obj, options.cluster_radius)]
    require(len(obj) >= 10, "the largest cluster above the table has fewer than 10 points")
    return TabletopObject(obj, n, d)


def proxy_sdf(points: np.ndarray, contact_radius: float):
    """Unsigned stand-in surface of a point set: distance (m) to the nearest point minus ``contact_radius``."""
    from scipy.spatial import KDTree

    tree = KDTree(points)

    def sdf(p):
        p = np.asarray(p, np.float64)
        return tree.query(p, workers=kd_workers(p.size // 3))[0] - contact_radius

    return sdf
