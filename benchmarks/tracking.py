"""Frame-to-model tracking on real Kinect frames: nbvjax.tracking vs Open3D's point-to-plane ICP.

    python benchmarks/tracking.py [--quick] [--repeats N] [--no-open3d]

Data: the 20 Kinect v1 frames of ../shared/data/7scenes ("heads", frames 0, 10, ..., 190: about a third
of a second apart, up to 12 cm and 7 degrees between frames). Frame 0 is fused at its dataset pose
into a Volume over the room (2 cm voxels; the object frame here is the dataset's world frame). Each
next frame is registered frame-to-model starting from the previous frame's *estimated* pose (no ground
truth after frame 0), fused at the estimate when it converged, and its pose is compared with the
dataset's: translation error |t_est - t_gt| (mm) and rotation error angle(R_gt^T R_est) (degrees). The
next frame starts from this estimate whether or not it converged.

ours: ``register_frame`` (the model ray-cast from the guess, projective association, coarse-to-fine
point-to-plane Gauss-Newton with Huber weights and gates) with the room-scale ``ROOM`` config.
peer: Open3D's ``registration_icp`` with ``TransformationEstimationPointToPlane`` (Huber loss), run
coarse to fine with the same schedule as ours (per level: the frame's points at the same pixel stride,
the same maximum correspondence distance and iteration cap), from the same initial pose. Its target is
the fair equivalent of our model: the model's ray-cast points *with the model's normals* from the same
guess (the vertex and normal maps ours associates with, computed by nbvjax and given to Open3D for
free); Open3D finds correspondences by nearest neighbour (a KD-tree built per call) instead of by
projection. Both are timed warm (after a warm-up pass over the first frames, which compiles every program:
shapes are fixed), ours with ``block_until_ready`` and including the model ray cast; each frame is run
``--repeats`` times by each in turn (the same answer every time) and the best time kept. The model update
(``surface_field``) and fusion are timed separately and are part of neither figure.

Prints a per-frame table and, last, one JSON line. Skips (exit 0, a message) when the data is absent.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np

from nbvjax import DepthSensor, Intrinsics, Volume, integrate
from nbvjax.io import read_depth_png, read_pose_txt
from nbvjax.raycast import surface_field
from nbvjax.tracking import TrackingConfig, predict_model, register_frame

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "7scenes"
VOXEL = 0.02
MARGIN = 0.4  # m around frame 0's points: the volume must hold what later frames see
ROOM = TrackingConfig(  # room scale at 640x480: coarse model maps, normals over +-6 px, far walls not down-weighted
    model_stride=8,
    march_step=1.0,
    bisections=4,
    strides=(16, 8, 4),
    iterations=(15, 10, 10),
    max_distance=(0.3, 0.1, 0.04),
    max_normal_angle=math.radians(45.0),
    normal_radius=6,
    variance_weighting=False,
    hand_margin=0.0,
)
O3D_HUBER = 0.02  # m: Open3D's Huber scale (ours is in sigmas of the depth noise, ~1-2 cm at 2-3 m)


def load_frames():
    """(Intrinsics, depths (N, 480, 640) m, poses (N, 4, 4) T_world_cam) or None without the data."""
    if not DATA.is_dir():
        return None
    K = np.loadtxt(DATA / "camera-intrinsics.txt")
    names = sorted(p.name.split(".")[0] for p in DATA.glob("frame-*.depth.png"))
    depths = np.stack([read_depth_png(DATA / f"{n}.depth.png") for n in names])
    poses = np.stack([read_pose_txt(DATA / f"{n}.pose.txt") for n in names])
    return Intrinsics.from_matrix(K, depths.shape[2], depths.shape[1]), depths, poses


def back_project(intr: Intrinsics, depth: np.ndarray, stride: int) -> np.ndarray:
    """Camera-frame points (M, 3) of the valid pixels of ``depth`` at ``stride`` (the pixels ours samples)."""
    rows = np.arange(depth.shape[0] // stride) * stride + stride // 2
    cols = np.arange(depth.shape[1] // stride) * stride + stride // 2
    z = depth[np.ix_(rows, cols)]
    u, v = np.meshgrid(cols, rows)
    ok = (z > 0.5) & (z < 5.0)
    return np.stack([(u[ok] - intr.cx) / intr.fx * z[ok], (v[ok] - intr.cy) / intr.fy * z[ok], z[ok]], axis=1)


def room_volume(intr: Intrinsics, depth0: np.ndarray, pose0: np.ndarray) -> Volume:
    """An empty volume over frame 0's points (world frame) plus ``MARGIN``, in whole 8^3 bricks."""
    p = back_project(intr, depth0, 1) @ pose0[:3, :3].T + pose0[:3, 3]
    lower = np.percentile(p, 0.5, axis=0) - MARGIN
    upper = np.percentile(p, 99.5, axis=0) + MARGIN
    shape = np.ceil((upper - lower) / VOXEL / 8).astype(int) * 8
    return Volume.create(lower, lower + shape * VOXEL, VOXEL)


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """The rotation closest to ``M`` (the dataset's matrices are orthonormal only to ~1e-4, which alone
    would read as ~0.7 degrees of error)."""
    U, _, Vt = np.linalg.svd(M)
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


def pose_error(T_est, T_gt):
    """(translation error mm, rotation error degrees) of a camera pose against the dataset's."""
    T_est, T_gt = np.asarray(T_est, np.float64), np.asarray(T_gt, np.float64)
    dt = np.linalg.norm(T_est[:3, 3] - T_gt[:3, 3]) * 1000
    c = (np.trace(nearest_rotation(T_gt[:3, :3]).T @ nearest_rotation(T_est[:3, :3])) - 1) / 2
    return float(dt), float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


@eqx.filter_jit
def _predict(sf, T, intrinsics, config, near):
    return predict_model(sf, T, intrinsics, None, config, near)


class Open3DPeer:
    """Open3D point-to-plane ICP on the same frame and guess, against the model's ray-cast points."""

    def __init__(self, intr: Intrinsics, config: TrackingConfig):
        import open3d as o3d

        self.o3d, self.intr, self.config = o3d, intr, config
        self.estimation = o3d.pipelines.registration.TransformationEstimationPointToPlane(
            o3d.pipelines.registration.HuberLoss(O3D_HUBER)
        )

    def target(self, sf, sensor: DepthSensor, T_guess: np.ndarray):
        """The model's ray-cast points and normals from the guess (world frame), as a PointCloud."""
        guess = jaxlie.SE3.from_matrix(jnp.asarray(T_guess, jnp.float32))
        maps = _predict(sf, guess, sensor.intrinsics, self.config, 0.5 * sensor.min_range)  # as ours
        valid = np.asarray(maps.valid)
        cloud = self.o3d.geometry.PointCloud()
        cloud.points = self.o3d.utility.Vector3dVector(np.asarray(maps.points, np.float64)[:, valid].T)
        cloud.normals = self.o3d.utility.Vector3dVector(np.asarray(maps.normals, np.float64)[:, valid].T)
        return cloud

    def sources(self, depth: np.ndarray):
        """The frame's points at each level's stride (camera frame), as PointClouds."""
        out = []
        for s in self.config.strides:
            cloud = self.o3d.geometry.PointCloud()
            cloud.points = self.o3d.utility.Vector3dVector(back_project(self.intr, depth, s))
            out.append(cloud)
        return out

    def register(self, sources, target, T_guess: np.ndarray) -> tuple[np.ndarray, float]:
        """(T_world_cam estimate, seconds) of the coarse-to-fine ICP."""
        reg = self.o3d.pipelines.registration
        T = np.asarray(T_guess, np.float64)
        t0 = time.perf_counter()
        for source, gate, iters in zip(sources, self.config.max_distance, self.config.iterations):
            criteria = reg.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=iters)
            T = reg.registration_icp(source, target, gate, T, self.estimation, criteria).transformation
        return np.asarray(T), time.perf_counter() - t0


def timed(fn, *args, **kwargs):
    """(result, seconds) of a JAX call, blocked until ready."""
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args, **kwargs))
    return out, time.perf_counter() - t0


def register_both(sf, sensor, depth, T_prev, peer: Open3DPeer | None, repeats: int):
    """Ours and the peer's registration of one frame from ``T_prev``, each run ``repeats`` times in turn
    (the same answer every time), with their best times: ((reg, seconds), (T_peer, seconds) or None)."""
    ours, theirs = [], []
    sources = target = None
    if peer is not None:
        sources, target = peer.sources(depth), peer.target(sf, sensor, T_prev)
    for _ in range(repeats):
        ours.append(timed(register_frame, sf, depth, T_prev, sensor, config=ROOM))
        if peer is not None:
            theirs.append(peer.register(sources, target, T_prev))
    best = lambda runs: (runs[0][0], min(t for _, t in runs))
    return best(ours), (best(theirs) if theirs else None)


def track_sequence(intr, depths, poses, peer: Open3DPeer | None, repeats: int = 1):
    """One pass over the frames: register each to the model from the previous estimate, fuse it at the
    estimate when it converged; returns per-frame rows (errors, figures, seconds) of ours and the peer's."""
    sensor = DepthSensor.primesense(intr)
    volume = integrate(room_volume(intr, depths[0], poses[0]), depths[0], poses[0].astype(np.float32), sensor)
    T_prev = poses[0].astype(np.float32)
    rows = []
    for k in range(1, len(depths)):
        sf, t_model = timed(surface_field, volume)
        (reg, t_ours), other = register_both(sf, sensor, depths[k], T_prev, peer, repeats)
        row = dict(frame=k, ours_s=t_ours, model_s=t_model, converged=bool(reg.converged))
        row.update(residual_mm=float(reg.residual) * 1000, inliers=float(reg.inlier_fraction))
        row.update(condition=float(reg.condition), iterations=int(reg.iterations))
        row["dt_mm"], row["dr_deg"] = pose_error(reg.T_obj_cam, poses[k])
        if other is not None:
            T_peer, row["o3d_s"] = other
            row["o3d_dt_mm"], row["o3d_dr_deg"] = pose_error(T_peer, poses[k])
        T_prev = np.asarray(reg.T_obj_cam)  # the best estimate guides the next frame; only converged ones are fused
        if reg.converged:
            volume, row["fuse_s"] = timed(integrate, volume, depths[k], T_prev, sensor)
        rows.append(row)
    return rows, volume.shape


def print_table(rows, peer: bool):
    head = f"{'frame':>5} {'conv':>5} {'dt mm':>8} {'dr deg':>7} {'resid mm':>8} {'inl':>5} {'cond':>6} {'it':>3}"
    head += f" {'ms':>7}"
    print(head + (f" | {'o3d dt':>8} {'o3d dr':>7} {'o3d ms':>7}" if peer else ""))
    for r in rows:
        line = (
            f"{r['frame']:>5} {r['converged']!s:>5} {r['dt_mm']:8.1f} {r['dr_deg']:7.2f} {r['residual_mm']:8.2f} "
            f"{r['inliers']:5.2f} {r['condition']:6.3f} {r['iterations']:>3} {1000 * r['ours_s']:7.1f}"
        )
        if peer:
            line += f" | {r['o3d_dt_mm']:8.1f} {r['o3d_dr_deg']:7.2f} {1000 * r['o3d_s']:7.1f}"
        print(line)


def summary(rows, grid, peer: bool) -> dict:
    col = lambda key: np.array([r[key] for r in rows], np.float64)
    ours_s = float(np.sum(col("ours_s")))
    result = dict(
        benchmark="tracking",
        frames=len(rows),
        converged=int(np.sum(col("converged"))),
        median_translation_mm=float(np.median(col("dt_mm"))),
        worst_translation_mm=float(np.max(col("dt_mm"))),
        median_rotation_deg=float(np.median(col("dr_deg"))),
        worst_rotation_deg=float(np.max(col("dr_deg"))),
        frames_per_s=len(rows) / ours_s,
        ms_per_frame=1000 * ours_s / len(rows),
        model_update_ms=1000 * float(np.median(col("model_s"))),
        fuse_ms=1000 * float(np.median([r["fuse_s"] for r in rows if "fuse_s" in r] or [math.nan])),
        voxel_m=VOXEL,
        grid=list(grid),
        device=jax.devices()[0].device_kind,
        backend=jax.default_backend(),
    )
    if peer:
        o3d_s = float(np.sum(col("o3d_s")))
        result.update(
            open3d_frames_per_s=len(rows) / o3d_s,
            ratio_vs_open3d=o3d_s / ours_s,
            open3d_median_translation_mm=float(np.median(col("o3d_dt_mm"))),
            open3d_worst_translation_mm=float(np.max(col("o3d_dt_mm"))),
            open3d_median_rotation_deg=float(np.median(col("o3d_dr_deg"))),
            open3d_worst_rotation_deg=float(np.max(col("o3d_dr_deg"))),
        )
    return result


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="the first 10 frames, one run each")
    parser.add_argument("--no-open3d", action="store_true", help="leave the Open3D peer out")
    parser.add_argument("--repeats", type=int, default=3, help="runs per frame of each method, best time kept")
    args = parser.parse_args()
    frames = load_frames()
    if frames is None:
        print(f"7-Scenes frames not found at {DATA.resolve()} (shared data absent): skipped")
        return
    intr, depths, poses = frames
    if args.quick:
        depths, poses, args.repeats = depths[:10], poses[:10], 1
    peer = None if args.no_open3d else Open3DPeer(intr, ROOM)
    print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), jax {jax.__version__}")
    t0 = time.perf_counter()
    track_sequence(intr, depths[:3], poses[:3], peer)  # warm-up: every program compiles here (shapes are fixed)
    print(f"warm-up (compiles included): {time.perf_counter() - t0:.1f} s")
    rows, grid = track_sequence(intr, depths, poses, peer, repeats=args.repeats)
    print_table(rows, peer is not None)
    result = summary(rows, grid, peer is not None)
    line = f"ours {result['ms_per_frame']:.1f} ms/frame ({result['frames_per_s']:.1f} frames/s), "
    if peer is not None:
        line += f"Open3D {1000 / result['open3d_frames_per_s']:.1f} ms/frame, ratio {result['ratio_vs_open3d']:.2f}; "
    print(line + f"model update {result['model_update_ms']:.1f} ms, fusion {result['fuse_ms']:.1f} ms per frame")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
