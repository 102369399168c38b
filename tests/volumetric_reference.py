"""Brute-force NumPy reference of the volumetric gains (nbvjax.gain_volumetric), written independently:
float64, one Python loop per view, ray and sample, no JAX.

The same definitions as the library's docstrings: rays through the centres of stride x stride pixel
blocks; span from max(min_range / d_z, box entry) to min(max_range / d_z, box exit, occluder entry); sample
k at t0 + (k + 1/2) * voxel_size; the voxel containing the sample; stop after the first occupied sample;
visibility the product of (1 - p) over earlier samples.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import ndtr

P_FREE, P_OCC_MAX = 0.001, 0.97
NAMES = ("occlusion_aware", "unobserved_voxel", "rear_side_voxel", "rear_side_entropy", "proximity_count")


def belief_arrays(sdf, weight, empty, voxel_size, proximity_max=None):
    """(p, unknown, occupied, proximity) by the module's rules, the proximity by brute force."""
    sdf, weight, empty = np.asarray(sdf, np.float64), np.asarray(weight, np.float64), np.asarray(empty, bool)
    observed = weight > 0
    unknown = ~observed & ~empty
    p = np.full(sdf.shape, 0.5)
    p[empty] = P_FREE
    sigma = 1.0 / np.sqrt(np.where(observed, weight, 1.0))
    p[observed] = np.clip(ndtr(-sdf[observed] / sigma[observed]), P_FREE, P_OCC_MAX)
    occupied = p > 0.5
    d_max = 8 * voxel_size if proximity_max is None else proximity_max
    proximity = np.zeros(sdf.shape)
    occ_idx = np.argwhere(occupied)
    if len(occ_idx):
        for idx in np.argwhere(unknown):
            d = np.sqrt(np.min(np.sum((occ_idx - idx) ** 2, axis=1))) * voxel_size
            proximity[tuple(idx)] = max(0.0, d_max - d)
    return p, unknown, occupied, proximity


def entropy(p):
    return -p * math.log(p) - (1 - p) * math.log(1 - p) if 0 < p < 1 else 0.0


def camera_directions(fx, fy, cx, cy, width, height, stride):
    """Unit ray directions (camera frame) through the centres of the stride x stride blocks, row major."""
    out = []
    for r in range(height // stride):
        for c in range(width // stride):
            u, v = c * stride + (stride - 1) / 2, r * stride + (stride - 1) / 2
            ray = np.array([(u - cx) / fx, (v - cy) / fy, 1.0])
            out.append(ray / np.linalg.norm(ray))
    return out


def box_span(o, d, lo, hi):
    """Entry and exit distances of the ray o + t d through the axis-aligned box [lo, hi]."""
    t_in, t_out = -math.inf, math.inf
    for a in range(3):
        if abs(d[a]) < 1e-15:
            if not lo[a] <= o[a] <= hi[a]:
                return math.inf, -math.inf
            continue
        t1, t2 = (lo[a] - o[a]) / d[a], (hi[a] - o[a]) / d[a]
        t_in, t_out = max(t_in, min(t1, t2)), min(t_out, max(t1, t2))
    return t_in, t_out


def sphere_entry(o, d, c, r):
    oc = o - c
    if oc @ oc <= r * r:
        return 0.0
    b, cc = oc @ d, oc @ oc - r * r
    disc = b * b - cc
    if disc < 0:
        return math.inf
    t = -b - math.sqrt(disc)
    return t if t >= 0 else math.inf


def capsule_entry(o, d, a, b, r):
    """First distance at which the ray is within r of the segment a-b (0 if it starts inside)."""
    ab = b - a
    s = np.clip((o - a) @ ab / (ab @ ab), 0.0, 1.0)
    if np.sum((o - a - s * ab) ** 2) <= r * r:
        return 0.0
    t = min(sphere_entry(o, d, a, r), sphere_entry(o, d, b, r))
    # cylinder: |(o + t d - a) x ab|^2 = r^2 |ab|^2, foot within the segment
    u = ab / np.linalg.norm(ab)
    w, dp = (o - a) - ((o - a) @ u) * u, d - (d @ u) * u
    qa, qb, qc = dp @ dp, 2 * (w @ dp), w @ w - r * r
    if qa > 1e-15 and qb * qb - 4 * qa * qc >= 0:
        tc = (-qb - math.sqrt(qb * qb - 4 * qa * qc)) / (2 * qa)
        foot = (o + tc * d - a) @ u
        if tc >= 0 and 0 <= foot <= np.linalg.norm(ab):
            t = min(t, tc)
    return t


def box_entry(o, d, T_frame_box, half):
    T_inv = np.linalg.inv(T_frame_box)
    lo_, ld = T_inv[:3, :3] @ o + T_inv[:3, 3], T_inv[:3, :3] @ d
    t_in, t_out = box_span(lo_, ld, -half, half)
    if t_in > t_out or t_out < 0:
        return math.inf
    return max(t_in, 0.0)


def occluder_entry(o, d, capsules, boxes):
    """capsules: list of (start, end, radius); boxes: list of (T_frame_box 4x4, half_extents)."""
    t = math.inf
    for a, b, r in capsules:
        t = min(t, capsule_entry(o, d, np.asarray(a, float), np.asarray(b, float), r))
    for T, h in boxes:
        t = min(t, box_entry(o, d, np.asarray(T, float), np.asarray(h, float)))
    return t


def ray_values(o, d, t0, t1, grid, lower, voxel_size):
    """The five per-ray values (NAMES order) of a ray sampled on [t0, t1)."""
    p, unknown, occupied, proximity = grid
    shape = p.shape
    vis, oa, uv, prox, run = 1.0, 0.0, 0.0, 0.0, 0.0
    rear_count, rear_entropy, prev_unknown = 0.0, 0.0, False
    k = 0
    while t0 + (k + 0.5) * voxel_size < t1:
        x = o + (t0 + (k + 0.5) * voxel_size) * d
        k += 1
        idx = tuple(int(math.floor(v)) for v in (x - lower) / voxel_size)
        if not all(0 <= i < n for i, n in zip(idx, shape)):
            continue
        pi, un = p[idx], bool(unknown[idx])
        term = vis * entropy(pi)
        oa += term
        if un:
            uv += term
            prox += vis * proximity[idx]
        if occupied[idx]:
            if prev_unknown:
                rear_count, rear_entropy = 1.0, run
            break
        run = run + term if un else 0.0
        prev_unknown = un
        vis *= 1.0 - pi
    return oa, uv, rear_count, rear_entropy, prox


def gains(grid, lower, voxel_size, T_obj_cams, intr, min_range, max_range, stride, occluders=None):
    """(V, 5) gains; ``occluders`` None or one (capsules, boxes) per view (see occluder_entry)."""
    lower = np.asarray(lower, np.float64)
    upper = lower + np.asarray(grid[0].shape) * voxel_size
    dirs = camera_directions(intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height, stride)
    out = np.zeros((len(T_obj_cams), 5))
    for v, T in enumerate(T_obj_cams):
        T = np.asarray(T, np.float64)
        o = T[:3, 3]
        for dc in dirs:
            d = T[:3, :3] @ dc
            t_in, t_out = box_span(o, d, lower, upper)
            t0 = max(min_range / dc[2], t_in, 0.0)
            t1 = min(max_range / dc[2], t_out)
            if occluders is not None:
                t1 = min(t1, occluder_entry(o, d, *occluders[v]))
            out[v] += ray_values(o, d, t0, t1, grid, lower, voxel_size)
    return out
