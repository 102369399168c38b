"""TSDF integration speed: nbvjax vs Open3D's UniformTSDFVolume and ScalableTSDFVolume, same frames.

Prints a table and, as its last line, one JSON object. Not a test: figures depend on the machine.

    python benchmarks/tsdf.py [--quick]

Scenes: (1) object scale — a 128^3 grid of 2 mm voxels around a 8 cm sphere seen from views around
it at 0.7 m, with walls 2 m away (so rays that miss the object return depth and carve, as in a real
room); (2) the 20 real Kinect frames of ../shared/data/7scenes at 2 cm voxels, when present.
nbvjax also carves empty space and weights every measurement by its inverse variance; Open3D does
neither (its weights are 1 per observation).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import TypedDict

import jax
import numpy as np
import open3d as o3d

from nbvjax import DepthSensor, Intrinsics, Volume, integrate_frames, look_at
from nbvjax.io import read_depth_png, read_pose_txt

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"


def fibonacci(n):
    i = np.arange(n) + 0.5
    phi, theta = np.arccos(1 - 2 * i / n), np.pi * (1 + 5**0.5) * i
    return np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)


def sphere_in_room_frames(intr, n, radius=0.08, room=2.0):
    """Analytic z-depth frames of a sphere at the origin inside a spherical room, cameras at 0.7 m."""
    u, v = np.meshgrid(np.arange(intr.width), np.arange(intr.height))
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones(u.shape)], -1)
    depths, poses = [], []
    for d in fibonacci(n):
        T = np.asarray(look_at(d, 0.0, 0.7).as_matrix(), np.float64)
        dirs = rays @ T[:3, :3].T
        o = T[:3, 3]
        a, b = np.sum(dirs * dirs, -1), 2 * dirs @ o
        disc = b * b - 4 * a * (o @ o - radius**2)
        near = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
        far = (-b + np.sqrt(b * b - 4 * a * (o @ o - room**2))) / (2 * a)
        depths.append(np.where(disc > 0, near, far).astype(np.float32))
        poses.append(T)
    return np.stack(depths), np.stack(poses)


def seven_scenes():
    root = DATA / "7scenes"
    if not root.is_dir():
        return None
    K = np.loadtxt(root / "camera-intrinsics.txt")
    names = sorted(p.name.split(".")[0] for p in root.glob("frame-*.depth.png"))
    depths = np.stack([read_depth_png(root / f"{n}.depth.png") for n in names])
    poses = np.stack([read_pose_txt(root / f"{n}.pose.txt") for n in names])
    return Intrinsics.from_matrix(K, 640, 480), depths, poses


def nbvjax_runner(volume, depths, poses, sensor):
    """(seconds for one pass over the frames, compile seconds): compiles on the first call."""
    poses32 = poses.astype(np.float32)
    run = lambda: jax.block_until_ready(integrate_frames(volume, depths, poses32, sensor).weight)
    t0 = time.perf_counter()
    run()
    first_call = time.perf_counter() - t0

    def once():
        t0 = time.perf_counter()
        run()
        return time.perf_counter() - t0

    return once, max(first_call - once(), 0.0)  # compile time: first call minus a run


def open3d_runner(make, intr, depths, poses, max_range):
    """Seconds for one pass of Open3D integration over the frames into a fresh ``make()`` volume."""
    K = o3d.camera.PinholeCameraIntrinsic(intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy)
    # An ndarray supports the buffer protocol, but Python 3.11's typeshed gives it no __buffer__ (3.12+).
    colour = o3d.geometry.Image(np.zeros((intr.height, intr.width, 3), np.uint8))  # pyright: ignore[reportCallIssue, reportArgumentType]
    frames = [
        (
            o3d.geometry.RGBDImage.create_from_color_and_depth(
                colour, o3d.geometry.Image(d), depth_scale=1.0, depth_trunc=max_range, convert_rgb_to_intensity=False
            ),
            np.linalg.inv(T),
        )
        for d, T in zip(depths, poses)
    ]

    def once():
        tsdf = make()
        t0 = time.perf_counter()
        for rgbd, extrinsic in frames:
            tsdf.integrate(rgbd, K, extrinsic)
        return time.perf_counter() - t0

    return once


class CaseTimes(TypedDict):
    """One scene's timings: ms per frame (best repeat) of nbvjax and the two Open3D volumes, and more."""

    ms: float
    uniform: float
    scalable: float
    compile_s: float
    frames: int
    resolution: int
    medians: dict[str, float]


def run_case(name, intr, depths, poses, lower, resolution, voxel, trunc, repeats) -> CaseTimes:
    """ms per frame for nbvjax and both Open3D volumes. The three are timed in turn within each repeat
    (so background load hits them alike) and each reports its best repeat."""
    sensor = DepthSensor.primesense(intr)
    volume = Volume.create(lower, lower + resolution * voxel, voxel, trunc)
    ours_once, compile_s = nbvjax_runner(volume, depths, poses, sensor)
    no_colour = o3d.pipelines.integration.TSDFVolumeColorType.NoColor
    uniform_once = open3d_runner(
        lambda: o3d.pipelines.integration.UniformTSDFVolume(
            length=resolution * voxel,
            resolution=resolution,
            sdf_trunc=trunc,
            color_type=no_colour,
            origin=np.asarray(lower, np.float64).reshape(3, 1),
        ),
        intr,
        depths,
        poses,
        sensor.max_range,
    )
    scalable_once = open3d_runner(
        lambda: o3d.pipelines.integration.ScalableTSDFVolume(voxel_length=voxel, sdf_trunc=trunc, color_type=no_colour),
        intr,
        depths,
        poses,
        sensor.max_range,
    )
    times = {"ours": [], "uniform": [], "scalable": []}
    for _ in range(repeats):
        for key, once in (("ours", ours_once), ("uniform", uniform_once), ("scalable", scalable_once)):
            times[key].append(1000 * once() / len(depths))
    ours, uniform, scalable = (min(times[k]) for k in ("ours", "uniform", "scalable"))
    medians = {k: float(np.median(v)) for k, v in times.items()}
    print(
        f"{name:<28} {resolution:>4}^3 {len(depths):>4} frames | nbvjax {ours:8.2f} ms/frame "
        f"(compile {compile_s:.1f} s) | Open3D uniform {uniform:8.2f} | scalable {scalable:8.2f} | "
        f"ours/uniform {ours / uniform:5.2f} ours/scalable {ours / scalable:5.2f} "
        f"(medians {medians['ours']:.1f} / {medians['uniform']:.1f} / {medians['scalable']:.1f})"
    )
    return CaseTimes(
        ms=ours,
        uniform=uniform,
        scalable=scalable,
        compile_s=compile_s,
        frames=len(depths),
        resolution=resolution,
        medians=medians,
    )


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="fewer frames and repeats (about a minute)")
    args = parser.parse_args()
    n_frames, repeats = (8, 5) if args.quick else (40, 5)
    intr = Intrinsics.primesense()
    print(
        f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), "
        f"jax {jax.__version__}, open3d {o3d.__version__}"
    )
    depths, poses = sphere_in_room_frames(intr, n_frames)
    obj = run_case("object scale (2 mm)", intr, depths, poses, np.full(3, -0.128), 128, 0.002, 0.008, repeats)
    result = dict(
        ms_per_frame=obj["ms"],
        open3d_uniform_ms=obj["uniform"],
        open3d_scalable_ms=obj["scalable"],
        ratio_vs_uniform=obj["ms"] / obj["uniform"],
        ratio_vs_scalable=obj["ms"] / obj["scalable"],
        compile_s=obj["compile_s"],
        frames=obj["frames"],
        grid=[128, 128, 128],
        voxel_m=0.002,
        median_ratio_vs_uniform=obj["medians"]["ours"] / obj["medians"]["uniform"],
        device=jax.devices()[0].device_kind,
        backend=jax.default_backend(),
    )
    scenes = seven_scenes()
    if scenes is not None:
        s_intr, s_depths, s_poses = scenes
        if args.quick:
            s_depths, s_poses = s_depths[::2], s_poses[::2]
        valid = (s_depths > 0.5) & (s_depths < 5.0)
        pts = []
        for d, T, ok in zip(s_depths, s_poses, valid):
            v, u = np.nonzero(ok)
            p = np.stack([(u - s_intr.cx) / s_intr.fx * d[ok], (v - s_intr.cy) / s_intr.fy * d[ok], d[ok]], 1)
            pts.append(p @ T[:3, :3].T + T[:3, 3])
        pts = np.concatenate(pts)
        lower = np.percentile(pts, 0.5, axis=0) - 0.1
        res = int(np.ceil(np.max(np.percentile(pts, 99.5, axis=0) + 0.1 - lower) / 0.02 / 8)) * 8  # whole 8^3 bricks
        sev = run_case("7-Scenes heads (2 cm)", s_intr, s_depths, s_poses, lower, res, 0.02, 0.06, repeats)
        result.update(
            seven_scenes_ms_per_frame=sev["ms"],
            seven_scenes_open3d_uniform_ms=sev["uniform"],
            seven_scenes_open3d_scalable_ms=sev["scalable"],
            seven_scenes_ratio_vs_uniform=sev["ms"] / sev["uniform"],
            seven_scenes_ratio_vs_scalable=sev["ms"] / sev["scalable"],
            seven_scenes_grid=[res] * 3,
            seven_scenes_median_ratio_vs_uniform=sev["medians"]["ours"] / sev["medians"]["uniform"],
        )
    else:
        print("7-Scenes frames not found at ../shared/data/7scenes: skipped")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
