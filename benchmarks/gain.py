"""View-quality throughput: nbvjax.gain (eq. (9), all five criteria) vs Open3D RaycastingScene (Embree).

Volume: 128^3 voxels (2 mm) holding a sphere (r = 6 cm) fused from 6 analytic depth views, plus a
hand/finger occluder of 3 capsules. Candidates: Fibonacci directions at 0.7 m looking at the centre.
ours: ``view_gains`` (windowed, brick-skipping ray marching of the SurfaceField, one jitted call).
peer: what a user would write instead: the closed confidence mesh (``extract_mesh(padded_volume)``) plus
a hand mesh in an Open3D RaycastingScene; primary rays, hand distance, and projector occlusion rays
(only for rays still counted, each a segment from 2 voxels off the hit to the projector, as nbvjax's)
cast by Embree; eq. (9) in NumPy from the hit's barycentric vertex variance. Both cast the same primary
rays: the peer cannot window without our bounding sphere, so it gets the same window size, centred (the
candidates look at the sphere's centre).

Prints a table and, last, one JSON line. ``--quick`` runs in under a minute.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from typing import cast

import jax
import jax.numpy as jnp
import numpy as np

from nbvjax import DepthSensor, Volume, extract_mesh, integrate, look_at
from nbvjax.gain import view_gains, window_shape
from nbvjax.geometry import Capsules, Occluder
from nbvjax.raycast import padded_volume, surface_field
from nbvjax.views import fibonacci_directions

RADIUS = 0.06


def sphere_depth(T, intr, radius=RADIUS, room=2.0):
    u, v = np.meshgrid(np.arange(intr.width, dtype=np.float64), np.arange(intr.height, dtype=np.float64))
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1)
    d = rays @ T[:3, :3].T
    oc = T[:3, 3]
    a, b = np.sum(d * d, -1), 2 * d @ oc
    disc = b * b - 4 * a * (oc @ oc - radius**2)
    s = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
    room_s = (-b + np.sqrt(np.maximum(b * b - 4 * a * (oc @ oc - room**2), 0))) / (2 * a)
    return np.where((disc > 0) & (s > 0), s, room_s).astype(np.float32)


def build_scene(sensor):
    vol = Volume.create([-0.128] * 3, [0.128] * 3, 0.002)
    for d in np.asarray(fibonacci_directions(6)):
        T = np.asarray(look_at(jnp.asarray(d), 0.0, 0.7).as_matrix())
        vol = integrate(vol, sphere_depth(T, sensor.intrinsics), T, sensor)
    caps = (
        np.array([[0.0, -0.02, -0.075], [0.0, 0.02, -0.075], [0.0, 0.0, -0.11]]),
        np.array([[0.0, -0.02, -0.12], [0.0, 0.02, -0.12], [0.0, 0.0, -0.16]]),
        np.array([0.012, 0.012, 0.03]),
    )
    occ = Occluder.from_parts(Capsules(*(jnp.asarray(c, jnp.float32) for c in caps)))
    return vol, occ, caps


def capsule_mesh(a, b, r):
    import trimesh

    L = float(np.linalg.norm(b - a))
    m = trimesh.creation.capsule(height=max(L, 1e-6), radius=float(r), count=[12, 12])
    z = (b - a) / max(L, 1e-12)
    T = np.asarray(trimesh.geometry.align_vectors([0, 0, 1], z)) if L > 0 else np.eye(4)
    T[:3, 3] = 0.5 * (a + b)
    m.apply_transform(T)
    return m


def _tensor(o3d, array: np.ndarray):
    """An Open3D tensor of a NumPy array (the bindings take arrays; their type stubs do not say so)."""
    return o3d.core.Tensor(array)  # pyright: ignore[reportCallIssue, reportArgumentType]


class Peer:
    """Open3D RaycastingScene: object mesh + hand mesh, eq. (9) in NumPy."""

    def __init__(self, vol, caps, sensor, t_hand=0.01):
        import open3d as o3d
        import trimesh

        self.o3d = o3d
        mesh = extract_mesh(padded_volume(vol))
        self.var = mesh.variance.astype(np.float64)
        self.faces = mesh.faces
        hand = cast(trimesh.Trimesh, trimesh.util.concatenate([capsule_mesh(a, b, r) for a, b, r in zip(*caps)]))
        hand_v, hand_f = np.asarray(hand.vertices, np.float32), np.asarray(hand.faces, np.uint32)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.obj_id = self.scene.add_triangles(
            _tensor(o3d, mesh.vertices.astype(np.float32)), _tensor(o3d, mesh.faces.astype(np.uint32))
        )
        self.hand_id = self.scene.add_triangles(_tensor(o3d, hand_v), _tensor(o3d, hand_f))
        self.hand_scene = o3d.t.geometry.RaycastingScene()
        self.hand_scene.add_triangles(_tensor(o3d, hand_v), _tensor(o3d, hand_f))
        self.sensor, self.t_hand = sensor, t_hand

    def gains(self, poses, stride, window=None):
        intr, s = self.sensor.intrinsics, self.sensor
        rows, cols = intr.height // stride, intr.width // stride
        off = (stride - 1) / 2
        out = []
        cmax = math.cos(s.max_incidence)
        for T in poses:
            R, cam = T[:3, :3], T[:3, 3]
            if window is None:
                r0, c0, wr, wc = 0, 0, rows, cols
            else:
                wr, wc = window
                r0, c0 = (rows - wr) // 2, (cols - wc) // 2
            u, v = np.meshgrid(
                (np.arange(c0, c0 + wc) * stride + off - intr.cx) / intr.fx,
                (np.arange(r0, r0 + wr) * stride + off - intr.cy) / intr.fy,
            )
            dc = np.stack([u, v, np.ones_like(u)], -1).reshape(-1, 3)
            dc /= np.linalg.norm(dc, axis=1, keepdims=True)
            d = dc @ R.T
            rays = np.concatenate([np.broadcast_to(cam, d.shape), d], 1).astype(np.float32)
            ans = self.scene.cast_rays(_tensor(self.o3d, rays))
            t = ans["t_hit"].numpy()
            gid = ans["geometry_ids"].numpy()
            hit = np.isfinite(t) & (gid == self.obj_id)
            n = ans["primitive_normals"].numpy()
            prim = ans["primitive_ids"].numpy()
            uv = ans["primitive_uvs"].numpy()
            p = cam + t[:, None] * d
            depth = np.where(hit, t * dc[:, 2], 0.0)
            ok = hit & (depth >= s.min_range) & (depth <= s.max_range)
            # near hand
            dist = self.hand_scene.compute_distance(
                _tensor(self.o3d, np.where(ok[:, None], p, 0).astype(np.float32))
            ).numpy()
            ok &= dist >= self.t_hand
            cos_c = -np.sum(n * d, 1)
            ok &= cos_c >= cmax
            proj = cam + s.baseline * R[:, 0]
            w = proj - p
            L = np.linalg.norm(w, axis=1)
            wn = np.where(ok[:, None], w, 1.0) / np.maximum(L, 1e-12)[:, None]
            ok &= np.sum(n * wn, 1) >= cmax
            # Projector rays for the still-counted rays only, from 2 voxels off the hit (as nbvjax's
            # projector_offset) to the projector: direction scaled to the remaining length, tfar = 1.
            sel = np.nonzero(ok)[0]
            start = p[sel] + wn[sel] * 0.004
            seg = wn[sel] * np.maximum(L[sel] - 0.004, 1e-6)[:, None]
            prays = np.concatenate([start, seg], 1).astype(np.float32)
            occl = self.scene.test_occlusions(_tensor(self.o3d, prays), tfar=np.float32(1.0)).numpy()
            ok[sel] &= ~occl
            f = self.faces[np.where(ok, prim, 0)]
            b0 = 1 - uv[:, 0] - uv[:, 1]
            var = b0 * self.var[f[:, 0]] + uv[:, 0] * self.var[f[:, 1]] + uv[:, 1] * self.var[f[:, 2]]
            theta = np.arccos(np.clip(cos_c, -1, 1))
            sig = np.asarray(s.axial_sigma(np.where(ok, depth, 1.0), theta))
            nz = np.abs(n @ R[:, 2])
            area = depth**2 / (intr.fx * intr.fy * np.maximum(nz, 1e-6)) * stride * stride
            out.append(np.sum(np.where(ok, 0.5 * np.log1p(var / sig**2) * area, 0.0)))
        return np.array(out)


def time_ours(sf, poses, sensor, occ, stride, reps):
    g = view_gains(sf, poses, sensor, occ, stride=stride)  # compile
    g.block_until_ready()
    best = math.inf
    for _ in range(reps):
        t = time.perf_counter()
        view_gains(sf, poses, sensor, occ, stride=stride).block_until_ready()
        best = min(best, time.perf_counter() - t)
    return best, np.asarray(g)


def main(argv=None):
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small candidate sets, under a minute")
    args = ap.parse_args(argv)
    sensor = DepthSensor.primesense()
    t0 = time.perf_counter()
    vol, occ, caps = build_scene(sensor)
    t = time.perf_counter()
    sf = surface_field(vol, brick=4)
    jax.block_until_ready(sf)
    t_field = time.perf_counter() - t
    peer = Peer(vol, caps, sensor)
    sizes_80 = [256] if args.quick else [256, 1024, 4096]
    n_640 = 16 if args.quick else 256
    n_peer = {8: 64 if args.quick else 256, 1: 4 if args.quick else 16}
    reps = 3  # best of 3 runs (the box is shared: single runs are noisy)
    rows = []
    result = {}
    for stride, sizes in ((8, sizes_80), (1, [n_640])):
        label = "80x60" if stride == 8 else "640x480"
        for V in sizes:
            poses = np.asarray(look_at(fibonacci_directions(V), 0.0, 0.7, sf.center).as_matrix())
            window = window_shape(sf, poses, sensor.intrinsics, stride)
            dt, g = time_ours(sf, poses, sensor, occ, stride, reps)
            rays = V * window[0] * window[1]
            rows.append((label, V, "nbvjax", V / dt, rays / dt, window))
            result.setdefault(f"views_per_s_{label}", V / dt)
            result[f"views_per_s_{label}_V{V}"] = V / dt
        Vp = n_peer[stride]
        pp = poses[:Vp]
        peer.gains(pp[:1], stride, window=window)  # warm-up: Open3D builds its BVH on the first query
        dtp = math.inf
        for _ in range(reps):  # best of the same number of runs as ours
            t = time.perf_counter()
            gp = peer.gains(pp, stride, window=window)
            dtp = min(dtp, time.perf_counter() - t)
        rows.append((label, Vp, "open3d", Vp / dtp, Vp * window[0] * window[1] / dtp, window))
        result[f"peer_views_per_s_{label}"] = Vp / dtp
        rel = np.abs(gp - g[:Vp]) / np.maximum(np.abs(gp), 1e-12)
        result[f"median_rel_diff_vs_peer_{label}"] = float(np.median(rel))
    print(
        f"field precompute {t_field:.2f} s; total setup {time.perf_counter() - t0:.1f} s; "
        f"{platform.processor() or platform.machine()}, jax {jax.__version__} {jax.devices()[0].platform}"
    )
    print(f"{'rays':8s} {'views':>6s} {'impl':8s} {'views/s':>10s} {'rays/s':>12s} window")
    for r in rows:
        print(f"{r[0]:8s} {r[1]:6d} {r[2]:8s} {r[3]:10.1f} {r[4]:12.3e} {r[5]}")
    result["ratio_vs_peer"] = result["views_per_s_80x60"] / result["peer_views_per_s_80x60"]
    result["device"] = jax.devices()[0].platform
    result["quick"] = bool(args.quick)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
