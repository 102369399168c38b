"""Brute-force NumPy reference for nbvjax.raycast / nbvjax.gain: a plain per-ray loop (float64).

It implements the documented rule independently of the library's code: the combined field and the
voxel variance on the voxel-centre grid (padded by one empty voxel layer; the variance at a point is the
inverse of the trilinearly interpolated precision), every lattice sample
t0 + k*h from the entry into the grid's box to its exit, the first sample with field <= 0 after one
with field > 0, 6 bisections and a secant step; normal = normalised trilinear gradient; the five
exclusion criteria and eq. (9).
"""

from __future__ import annotations

import math

import numpy as np

HOLE = 0.05**2


def padded_grids(volume, hole_sigma=0.05):
    sdf = np.asarray(volume.sdf, np.float64)
    w = np.asarray(volume.weight, np.float64)
    empty = np.asarray(volume.empty)
    obs = w > 0
    F = np.where(obs, sdf / volume.truncation, np.where(empty, 1.0, -1.0))
    # Behind the surface (sdf < 0) the largest weight of the voxel and its observed face neighbours with sdf >= 0.
    wf = np.pad(np.where(obs & (sdf >= 0), w, 0.0), 1)
    n = np.array(w.shape)
    neighbours = [
        wf[1 + dx : 1 + dx + n[0], 1 + dy : 1 + dy + n[1], 1 + dz : 1 + dz + n[2]]
        for dx, dy, dz in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))
    ]
    w = np.where(obs & (sdf < 0), np.maximum(w, np.max(neighbours, axis=0)), w)
    V = np.where(obs, np.minimum(1.0 / np.where(obs, w, 1.0), hole_sigma**2), hole_sigma**2)
    if not (obs | empty).any():
        F = np.ones_like(F)
    F = np.pad(F, 1, constant_values=1.0)
    V = np.pad(V, 1, constant_values=hole_sigma**2)
    origin = np.asarray(volume.lower, np.float64) - 0.5 * volume.voxel_size
    return F, V, origin


def trilinear(G, p):
    n = np.array(G.shape)
    i = np.clip(np.floor(p).astype(int), 0, n - 2)
    f = p - i
    c = G[i[0] : i[0] + 2, i[1] : i[1] + 2, i[2] : i[2] + 2]
    x, y, z = f
    c = c[0] * (1 - x) + c[1] * x
    c = c[0] * (1 - y) + c[1] * y
    return c[0] * (1 - z) + c[1] * z


def gradient(G, p):
    n = np.array(G.shape)
    i = np.clip(np.floor(p).astype(int), 0, n - 2)
    x, y, z = p - i
    c = G[i[0] : i[0] + 2, i[1] : i[1] + 2, i[2] : i[2] + 2]
    wx, wy, wz = np.array([1 - x, x]), np.array([1 - y, y]), np.array([1 - z, z])
    gx = np.einsum("jk,j,k->", c[1] - c[0], wy, wz)
    gy = np.einsum("ik,i,k->", c[:, 1] - c[:, 0], wx, wz)
    gz = np.einsum("ij,i,j->", c[:, :, 1] - c[:, :, 0], wx, wy)
    return np.array([gx, gy, gz])


def slab(o, d, hi):
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / np.where(np.abs(d) < 1e-12, np.where(d < 0, -1e-12, 1e-12), d)
    t1, t2 = (0.0 - o) * inv, (hi - o) * inv
    return np.max(np.minimum(t1, t2)), np.min(np.maximum(t1, t2))


def cast(F, V, origin, vs, o_m, d_m, h=0.5, n_bisect=6):
    """(hit, t metres, point, normal, variance) of one ray."""
    d = np.asarray(d_m, np.float64)
    d = d / np.linalg.norm(d)
    o = (np.asarray(o_m, np.float64) - origin) / vs
    t_in, t_out = slab(o, d, np.array(F.shape) - 1.0)
    if t_in > t_out or t_out < 0:
        return False, np.inf, None, None, 0.0
    t0 = max(t_in, 0.0)
    kmax = int(math.floor((t_out - t0) / h))
    prev = None
    for k in range(kmax + 1):
        t = t0 + k * h
        f = trilinear(F, o + t * d)
        if prev is not None and prev[1] > 0 and f <= 0:
            ta, fa, tb, fb = prev[0], prev[1], t, f
            for _ in range(n_bisect):
                m = 0.5 * (ta + tb)
                fm = trilinear(F, o + m * d)
                if fm <= 0:
                    tb, fb = m, fm
                else:
                    ta, fa = m, fm
            th = ta + (tb - ta) * np.clip(fa / (fa - fb), 0, 1) if fa - fb > 0 else 0.5 * (ta + tb)
            p = o + th * d
            g = gradient(F, p)
            n = g / np.linalg.norm(g) if np.linalg.norm(g) > 1e-12 else -d
            return True, th * vs, origin + p * vs, n, 1.0 / trilinear(1.0 / V, p)  # interpolated precision
        prev = (t, f)
    return False, np.inf, None, None, 0.0


def blocked(F, origin, vs, start_m, end_m, offset=2.0, h=0.5):
    o = (np.asarray(start_m, np.float64) - origin) / vs
    v = (np.asarray(end_m, np.float64) - origin) / vs - o
    L = np.linalg.norm(v)
    if L <= 0:
        return False
    d = v / L
    t_in, t_out = slab(o, d, np.array(F.shape) - 1.0)
    if t_in > t_out or t_in > offset:
        return False
    t_stop = min(L, t_out)
    k = 0
    while offset + k * h <= t_stop:
        if trilinear(F, o + (offset + k * h) * d) <= 0:
            return True
        k += 1
    return False


def axial_sigma(sensor, z, theta):
    theta = min(max(theta, 0.0), sensor.max_incidence)
    return (
        sensor.axial_c0
        + sensor.axial_c1 * (z - sensor.axial_z0) ** 2
        + sensor.axial_c2 / math.sqrt(z) * theta**2 / (math.pi / 2 - theta) ** 2
    )


def ray_capsule(o, d, a, b, r):
    """Smallest t >= 0 inside the capsule (dense sampling-free: analytic), inf if none (reference)."""
    ts = []
    ba = b - a
    L2 = ba @ ba
    # origin inside?
    s = np.clip((o - a) @ ba / max(L2, 1e-20), 0, 1)
    if np.linalg.norm(o - (a + s * ba)) <= r:
        return 0.0
    for c in (a, b):
        oc = o - c
        bq, cq = oc @ d, oc @ oc - r * r
        disc = bq * bq - cq
        if disc >= 0 and -bq - math.sqrt(disc) >= 0:
            ts.append(-bq - math.sqrt(disc))
    if L2 > 0:
        u = ba / math.sqrt(L2)
        dp, op = d - (d @ u) * u, (o - a) - ((o - a) @ u) * u
        A, B, C = dp @ dp, 2 * dp @ op, op @ op - r * r
        if A > 1e-15 and B * B - 4 * A * C >= 0:
            t = (-B - math.sqrt(B * B - 4 * A * C)) / (2 * A)
            y = (o + t * d - a) @ u
            if t >= 0 and 0 <= y <= math.sqrt(L2):
                ts.append(t)
    return min(ts) if ts else np.inf


def capsule_distance(p, a, b, r):
    ba = b - a
    s = np.clip((p - a) @ ba / max(ba @ ba, 1e-20), 0, 1)
    return np.linalg.norm(p - (a + s * ba)) - r


def view_gain(volume, T_obj_cam, sensor, stride, capsules=(), t_hand=0.01, hole_sigma=0.05):
    """Eq. (9) of one view (4x4 T_obj_cam), every ray of the strided grid, with the five criteria.

    ``capsules``: list of (a, b, r) in the object frame. Returns (gain, reasons (rows, cols)).
    """
    F, V, origin = padded_grids(volume, hole_sigma)
    vs = volume.voxel_size
    intr = sensor.intrinsics
    rows, cols = intr.height // stride, intr.width // stride
    R, cam = T_obj_cam[:3, :3], T_obj_cam[:3, 3]
    proj = cam + sensor.baseline * R[:, 0]
    cos_max = math.cos(sensor.max_incidence)
    total = 0.0
    reasons = np.zeros((rows, cols), int)
    for r in range(rows):
        for c in range(cols):
            u, v = c * stride + (stride - 1) / 2, r * stride + (stride - 1) / 2
            dc = np.array([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, 1.0])
            dc /= np.linalg.norm(dc)
            d = R @ dc
            hit, t, p, n, var = cast(F, V, origin, vs, cam, d)
            depth = t * dc[2] if hit else 0.0
            if not hit or not (sensor.min_range <= depth <= sensor.max_range):
                reasons[r, c] = 1
                continue
            if any(ray_capsule(cam, d, *cap) < t for cap in capsules):
                reasons[r, c] = 2
                continue
            if any(capsule_distance(p, *cap) < t_hand for cap in capsules):
                reasons[r, c] = 3
                continue
            cos_cam = -(n @ d)
            if cos_cam < cos_max:
                reasons[r, c] = 4
                continue
            w = proj - p
            L = np.linalg.norm(w)
            if (
                (n @ w) / L < cos_max
                or blocked(F, origin, vs, p, proj)
                or any(ray_capsule(p, w / L, *cap) < L for cap in capsules)
            ):
                reasons[r, c] = 5
                continue
            theta = math.acos(min(max(cos_cam, -1), 1))
            sz = axial_sigma(sensor, depth, theta)
            nz = n @ R[:, 2]
            area = depth * depth / (intr.fx * intr.fy * max(abs(nz), 1e-6)) * stride * stride
            total += 0.5 * math.log1p(var / sz**2) * area
    return total, reasons
