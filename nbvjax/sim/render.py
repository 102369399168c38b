"""Depth rendering of a ``Scene`` by exact ray casting (Embree), with the PrimeSense measurement model.

Per pixel (OpenCV camera frame, z-depth in metres):

1. A camera ray through the pixel centre is cast against every body (object, hand, arm, table, room);
   the nearest hit is re-intersected with its triangle's plane in float64 (Embree works in float32).
2. Dropouts: no hit; incidence angle theta (ray vs surface normal) above ``sensor.max_incidence``; the
   hit point not lit by the projector (it sits ``sensor.baseline`` m along camera +x): a ray from the
   projector centre to the point is blocked, or meets the surface beyond ``max_incidence``; the measured
   z outside ``[min_range, max_range]``.
3. Noise (``noise=True``, seedable with a numpy Generator or int seed):
   * lateral: each pixel's ray is jittered by a 2D Gaussian offset e * sigma_L(theta) pixels
     (``sensor.lateral_sigma_px``) with e ~ N(0, I) clipped to 4 sigma. The jittered ray with
     sigma_L(0) is cast; its hit triangle's plane is then re-intersected by the ray jittered with
     sigma_L(theta) at that hit's theta (exact on planar patches; sigma_L(theta) - sigma_L(0) < 0.2 px
     up to 75 deg, so elsewhere a sub-0.2-px planar extrapolation). The depth is stored at the
     original pixel, which is what displaces the point laterally.
   * axial: z += sigma_z(z, theta) * N(0, 1) (``sensor.axial_sigma``) with theta the true incidence.

Labels (``bodies.NONE/OBJECT/HAND/ARM/TABLE/ROOM``) name what the camera ray hit first, whether or
not a depth came back; ``status`` says why a pixel has no depth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nbvjax._checks import require
from nbvjax.sensor import DepthSensor
from nbvjax.sim.scene import Scene

VALID, MISS, GRAZING, SHADOW, PROJECTOR_GRAZING, OUT_OF_RANGE = 0, 1, 2, 3, 4, 5
STATUS_NAMES = {VALID: "valid", MISS: "miss", GRAZING: "grazing", SHADOW: "projector shadow",
                PROJECTOR_GRAZING: "projector grazing", OUT_OF_RANGE: "out of range"}
SHADOW_MARGIN = 2e-4  # m: a projector ray counts as blocked only by geometry this far before the point
_JITTER_CLIP = 4.0


@dataclass(frozen=True)
class Frame:
    """One rendered depth frame.

    depth (H, W) float32 z-depth in metres, 0 where invalid; labels (H, W) int8 (first camera hit);
    status (H, W) int8 (``VALID`` or the dropout reason); incidence (H, W) float32, the incidence angle
    (rad) of the hit, NaN on a miss; T_world_cam (4, 4) float64, the true camera pose.
    """

    depth: np.ndarray
    labels: np.ndarray
    status: np.ndarray
    incidence: np.ndarray
    T_world_cam: np.ndarray


def _as_rng(rng) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or isinstance(rng, (int, np.integer)):
        return np.random.default_rng(rng)
    raise ValueError(f"rng must be a numpy Generator, an int seed or None, got {type(rng).__name__}")


def axial_sigma(sensor: DepthSensor, z, theta):
    """NumPy twin of ``DepthSensor.axial_sigma`` (m) at z-depth ``z`` (m) and incidence ``theta`` (rad)."""
    z = np.maximum(z, 1e-3)
    theta = np.clip(theta, 0.0, sensor.max_incidence)
    grazing = theta**2 / (np.pi / 2 - theta) ** 2
    return sensor.axial_c0 + sensor.axial_c1 * (z - sensor.axial_z0) ** 2 + sensor.axial_c2 / np.sqrt(z) * grazing


def lateral_sigma_px(sensor: DepthSensor, theta):
    """NumPy twin of ``DepthSensor.lateral_sigma_px`` (pixels) at incidence ``theta`` (rad)."""
    theta = np.clip(theta, 0.0, sensor.max_incidence)
    return sensor.lateral_l0 + sensor.lateral_l1 * theta / (np.pi / 2 - theta)


def _rotated(R, x, y, z=None, dtype=np.float32):
    """Rows ``R @ (x, y, z)`` (z = 1 when None) as a contiguous (N, 3) array, from component arrays."""
    out = np.empty((len(x), 3), dtype)
    for k in range(3):
        out[:, k] = R[k, 0] * x + R[k, 1] * y + (R[k, 2] if z is None else R[k, 2] * z)
    return out


def _rect(center, radius, intr, margin):
    """Conservative pixel window (r0, r1, c0, c1) of a sphere (camera frame); None if it is all behind."""
    h, w = intr.height, intr.width
    if center[2] + radius <= 1e-6:
        return None
    if center[2] - radius <= 1e-6:
        return 0, h, 0, w
    corners = center + radius * np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float64)
    u = intr.fx * corners[:, 0] / corners[:, 2] + intr.cx
    v = intr.fy * corners[:, 1] / corners[:, 2] + intr.cy
    r0, r1 = max(0, int(math.floor(v.min())) - margin), min(h, int(math.ceil(v.max())) + margin + 1)
    c0, c1 = max(0, int(math.floor(u.min())) - margin), min(w, int(math.ceil(u.max())) + margin + 1)
    if r0 >= r1 or c0 >= c1:
        return None
    return r0, r1, c0, c1


def _cast_camera(scene: Scene, X, Y, intr, margin):
    """Nearest hit of the rays (x, y, 1) (camera frame, so the ray parameter t is the z-depth).

    Returns t (H*W,) float64 (inf on a miss), body index (H*W,) int (-1 on a miss), and the unit
    normal components (H*W,) each, in the camera frame, facing the camera (0 on a miss).
    """
    h, w = X.shape
    best_t = np.full((h, w), np.inf)
    best_body = np.full((h, w), -1, np.int32)
    best_prim = np.zeros((h, w), np.int64)
    T_cam_world = np.linalg.inv(scene.T_world_cam)
    X32, Y32 = X.astype(np.float32), Y.astype(np.float32)
    poses = []
    for i, placed in enumerate(scene.placed):
        T_body_cam = np.linalg.inv(placed.T_world_body) @ scene.T_world_cam
        poses.append(T_body_cam)
        body = placed.body
        centre_cam = (T_cam_world @ placed.T_world_body)[:3] @ np.append(body.center, 1.0)
        window = _rect(centre_cam, body.radius, intr, margin)
        if window is None:
            continue
        r0, r1, c0, c1 = window
        dirs = _rotated(T_body_cam[:3, :3].astype(np.float32), X32[r0:r1, c0:c1].ravel(), Y32[r0:r1, c0:c1].ravel())
        origins = np.tile(T_body_cam[:3, 3].astype(np.float32), (len(dirs), 1))
        res = body.embree.run(origins, dirs, output=1)
        shape = (r1 - r0, c1 - c0)
        t = res["tfar"].reshape(shape)
        hit = res["geomID"].reshape(shape) >= 0
        bt = best_t[r0:r1, c0:c1]
        closer = hit & (t < bt)
        bt[closer] = t[closer]
        best_body[r0:r1, c0:c1][closer] = i
        best_prim[r0:r1, c0:c1][closer] = res["primID"].reshape(shape)[closer]
    flat_t, flat_body, flat_prim = best_t.reshape(-1), best_body.reshape(-1), best_prim.reshape(-1)
    fx, fy = X.reshape(-1), Y.reshape(-1)
    normals = np.zeros((3, h * w))
    for i, placed in enumerate(scene.placed):
        idx = np.nonzero(flat_body == i)[0]
        if idx.size == 0:
            continue
        body, T_body_cam = placed.body, poses[i]
        R, o = T_body_cam[:3, :3], T_body_cam[:3, 3]
        prim = flat_prim[idx]
        n_body = body.face_normals[prim].T  # (3, m)
        v0 = body.triangles[prim, 0].T
        x, y = fx[idx], fy[idx]
        d = [R[k, 0] * x + R[k, 1] * y + R[k, 2] for k in range(3)]
        denom = d[0] * n_body[0] + d[1] * n_body[1] + d[2] * n_body[2]
        num = (v0[0] - o[0]) * n_body[0] + (v0[1] - o[1]) * n_body[1] + (v0[2] - o[2]) * n_body[2]
        ok = np.abs(denom) > 1e-12
        t_refined = num / np.where(ok, denom, 1.0)
        # Keep Embree's value if the float64 plane hit disagrees by more than float32 could explain.
        good = ok & (np.abs(t_refined - flat_t[idx]) <= 1e-4 * np.maximum(1.0, flat_t[idx]))
        flat_t[idx] = np.where(good, t_refined, flat_t[idx])
        n_cam = [R[0, k] * n_body[0] + R[1, k] * n_body[1] + R[2, k] * n_body[2] for k in range(3)]  # R^T n
        sign = np.where(n_cam[0] * x + n_cam[1] * y + n_cam[2] > 0, -1.0, 1.0)
        for k in range(3):
            normals[k, idx] = sign * n_cam[k]
    return flat_t, flat_body, normals


def _projector_blocked(scene: Scene, sx, sy, sz, length, baseline, intr):
    """Is the segment from the projector centre (``baseline`` m along camera x) to each point blocked?

    ``sx, sy, sz`` (N,) are the segments (point - projector) in the camera frame, ``length`` their norms.
    """
    blocked = np.zeros(len(sx), bool)
    if len(sx) == 0:
        return blocked
    projector = np.array([baseline, 0.0, 0.0])
    up = intr.fx * sx / sz + intr.cx
    vp = intr.fy * sy / sz + intr.cy
    scale = (1.0 - SHADOW_MARGIN / length).astype(np.float32)
    T_cam_world = np.linalg.inv(scene.T_world_cam)
    for placed in scene.placed:
        body = placed.body
        T_cam_body = T_cam_world @ placed.T_world_body
        centre = T_cam_body[:3] @ np.append(body.center, 1.0) - projector
        window = _rect(centre, body.radius, intr, 1)
        if window is None:
            continue
        r0, r1, c0, c1 = window
        cand = np.nonzero(~blocked & (vp >= r0 - 1) & (vp <= r1) & (up >= c0 - 1) & (up <= c1))[0]
        if cand.size == 0:
            continue
        T_body_cam = np.linalg.inv(T_cam_body)
        dirs = _rotated(T_body_cam[:3, :3], sx[cand], sy[cand], sz[cand])
        origin = (T_body_cam[:3, :3] @ projector + T_body_cam[:3, 3]).astype(np.float32)
        res = body.embree.run(np.tile(origin, (len(cand), 1)), dirs, dists=scale[cand], output=1)
        blocked[cand[res["geomID"] >= 0]] = True
    return blocked


def render(
    scene: Scene,
    sensor: DepthSensor | None = None,
    *,
    noise: bool = True,
    rng=None,
    axial: bool = True,
    lateral: bool = True,
) -> Frame:
    """Render one depth frame of ``scene`` from ``scene.T_world_cam``.

    Args:
        scene: the scene (``scene.make_scene``).
        sensor: the depth sensor (default ``DepthSensor.primesense()``).
        noise: add sensor noise; ``axial`` and ``lateral`` switch its two parts.
        rng: numpy Generator or int seed for the noise (None: fresh entropy).
    """
    require(isinstance(scene, Scene), f"scene must be a Scene, got {type(scene).__name__}")
    sensor = DepthSensor.primesense() if sensor is None else sensor
    require(isinstance(sensor, DepthSensor), f"sensor must be a DepthSensor, got {type(sensor).__name__}")
    intr = sensor.intrinsics
    h, w = intr.height, intr.width
    u = np.arange(w, dtype=np.float64)[None, :]
    v = np.arange(h, dtype=np.float64)[:, None]
    jitter = None
    margin = 1
    if noise:
        rng = _as_rng(rng)
    if noise and lateral:
        jitter = np.clip(rng.standard_normal((2, h, w)), -_JITTER_CLIP, _JITTER_CLIP)
        s0 = float(lateral_sigma_px(sensor, 0.0))
        X = (u + s0 * jitter[0] - intr.cx) / intr.fx
        Y = (v + s0 * jitter[1] - intr.cy) / intr.fy
        margin = int(math.ceil(_JITTER_CLIP * float(lateral_sigma_px(sensor, sensor.max_incidence)))) + 1
    else:
        X = np.broadcast_to((u - intr.cx) / intr.fx, (h, w))
        Y = np.broadcast_to((v - intr.cy) / intr.fy, (h, w))
    t, body_index, normals = _cast_camera(scene, X, Y, intr, margin)
    hit = body_index >= 0
    labels = np.zeros(h * w, np.int8)
    body_labels = np.array([p.body.label for p in scene.placed], np.int8)
    labels[hit] = body_labels[body_index[hit]]

    idx = np.nonzero(hit)[0]
    nx, ny, nz = normals[0, idx], normals[1, idx], normals[2, idx]
    x, y, z = X.reshape(-1)[idx], Y.reshape(-1)[idx], t[idx]
    cos_theta = -(nx * x + ny * y + nz) / np.sqrt(x * x + y * y + 1.0)
    theta = np.arccos(np.clip(cos_theta, 0.0, 1.0))
    if jitter is not None:
        # Re-intersect the hit's plane with the ray jittered by sigma_L(theta) instead of sigma_L(0).
        s = lateral_sigma_px(sensor, theta)
        cols, rows = idx % w, idx // w
        x2 = (cols + s * jitter[0].reshape(-1)[idx] - intr.cx) / intr.fx
        y2 = (rows + s * jitter[1].reshape(-1)[idx] - intr.cy) / intr.fy
        denom = nx * x2 + ny * y2 + nz
        ok = denom < -1e-9
        z = np.where(ok, z * (nx * x + ny * y + nz) / np.where(ok, denom, -1.0), z)
        x, y = np.where(ok, x2, x), np.where(ok, y2, y)
        cos_theta = -(nx * x + ny * y + nz) / np.sqrt(x * x + y * y + 1.0)
        theta = np.arccos(np.clip(cos_theta, 0.0, 1.0))

    st = np.full(len(idx), VALID, np.int8)
    st[theta > sensor.max_incidence] = GRAZING
    sx, sy, sz = z * x - sensor.baseline, z * y, z  # projector -> point, camera frame
    dist = np.sqrt(sx * sx + sy * sy + sz * sz)
    cos_projector = -(nx * sx + ny * sy + nz * sz) / dist
    st[(st == VALID) & (cos_projector < math.cos(sensor.max_incidence))] = PROJECTOR_GRAZING
    lit = np.nonzero(st == VALID)[0]
    st[lit[_projector_blocked(scene, sx[lit], sy[lit], sz[lit], dist[lit], sensor.baseline, intr)]] = SHADOW
    if noise and axial:
        z = z + axial_sigma(sensor, z, theta) * rng.standard_normal(len(z))
    st[(st == VALID) & ((z < sensor.min_range) | (z > sensor.max_range))] = OUT_OF_RANGE
    status = np.full(h * w, MISS, np.int8)
    status[idx] = st
    depth = np.zeros(h * w, np.float32)
    keep = st == VALID
    depth[idx[keep]] = z[keep]
    incidence = np.full(h * w, np.nan, np.float32)
    incidence[idx] = theta
    return Frame(depth.reshape(h, w), labels.reshape(h, w), status.reshape(h, w), incidence.reshape(h, w), scene.T_world_cam.copy())
