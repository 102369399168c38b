"""Depth rendering speed of the simulated rig: frames/s at 640x480 for object + hand + arm + table + room.

Not a test: prints figures. The last line is a JSON object with at least ``frames_per_s`` (wall clock) and
``cpu_ms_per_frame`` (process time summed over the render threads, steadier on a shared machine), with
``threads`` (bands rendered concurrently; default ``nbvjax.sim.default_threads()``) and, for
comparison, the same with noise on one thread (``frames_per_s_1_thread``, ``cpu_ms_per_frame_1_thread``),
and the minor page faults per noisy frame (``page_faults_per_frame``).

Peer, side by side in the same run: the same scene's triangles (every body, primitives tessellated as the
renderer's exact surfaces are) in one Open3D ``RaycastingScene`` (Embree), one ray per pixel from the same
camera, z-depth out: no noise, no projector shadows, no incidence dropout. ``ratio_vs_open3d`` is our noisy
frames/s over its frames/s (``open3d_frames_per_s``), both wall clock on the same threads' budget;
``open3d_depth_agreement`` is the fraction of pixels both return that agree within 1 mm (noise-free).
Usage: python benchmarks/render.py [--quick] [--frames N] [--object NAME_OR_PATH] [--threads N] [--no-open3d]
"""

from __future__ import annotations

import argparse
import json
import resource
import time

import numpy as np

from nbvjax.sensor import DepthSensor
from nbvjax.sim import ARM, HAND, OBJECT, ROOM, TABLE, Table, default_threads, object_body, render
from nbvjax.sim.rig import RobotRig

__all__ = ["main"]


def _look_at(eye, target):
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    T[:3, 3] = eye
    return T


def _setup(object_name):
    """The rig at its default configuration holding ``object_name``, seen by a camera 0.8 m from the object,
    looking slightly down, so object, hand, arm, table and room all show. Returns the scene and what
    ``_scene_ms`` needs to rebuild it."""
    from nbvjax.robots import wam_default_configuration

    rig = RobotRig()
    body = object_body(object_name)
    q = np.asarray(wam_default_configuration(rig.robot), np.float64)
    T_hand_obj = np.eye(4)
    T_hand_obj[2, 3] = 0.04
    hand = rig.state(q).T_world_hand[:3, 3]
    target = hand + np.array([0.0, 0.0, 0.05])
    T_world_cam = _look_at(target + np.array([0.0, -0.75, 0.25]), target)
    table = Table(top_z=target[2] - 0.35, center_xy=(0.0, 0.2))
    scene = rig.scene(q, body, T_hand_obj=T_hand_obj, T_world_cam=T_world_cam, table=table)
    return scene, (rig, q, body, T_hand_obj, T_world_cam)


def _time_renders(scene, sensor, rng, n, threads):
    """frames/s, CPU ms per frame and minor page faults per frame: noise-free and noisy on ``threads``
    threads (keys False, True), noisy on one thread (key "1")."""
    results, cpu_ms, faults = {}, {}, {}
    for key, noise, n_threads in ((False, False, threads), (True, True, threads), ("1", True, 1)):
        start, cpu = time.perf_counter(), time.process_time()
        minflt = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        for _ in range(n):
            render(scene, sensor, noise=noise, rng=rng, threads=n_threads)
        results[key] = n / (time.perf_counter() - start)
        cpu_ms[key] = (time.process_time() - cpu) / n * 1000
        faults[key] = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - minflt) / n
        print(
            f"noise={noise}, {n_threads} thread(s): {results[key]:.2f} frames/s over {n} frames (640x480), "
            f"{cpu_ms[key]:.1f} ms CPU per frame"
        )
    return results, cpu_ms, faults


def _tensor(o3d, array: np.ndarray):
    """An Open3D tensor of a NumPy array (the bindings take arrays; their type stubs do not say so)."""
    return o3d.core.Tensor(array)  # pyright: ignore[reportCallIssue, reportArgumentType]


class Open3DPeer:
    """The scene's triangles in an Open3D RaycastingScene; ``depth()`` casts one ray per pixel (z-depth, m)."""

    def __init__(self, scene, sensor):
        import open3d as o3d

        self.o3d = o3d
        self.raycasting = o3d.t.geometry.RaycastingScene()
        for placed in scene.placed:
            tri = placed.body.triangles.reshape(-1, 3)
            world = tri @ placed.T_world_body[:3, :3].T + placed.T_world_body[:3, 3]
            faces = np.arange(len(world), dtype=np.uint32).reshape(-1, 3)
            self.raycasting.add_triangles(_tensor(o3d, world.astype(np.float32)), _tensor(o3d, faces))
        intr = sensor.intrinsics
        u, v = np.meshgrid(np.arange(intr.width, dtype=np.float64), np.arange(intr.height, dtype=np.float64))
        d_cam = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1).reshape(-1, 3)
        R, t = scene.T_world_cam[:3, :3], scene.T_world_cam[:3, 3]
        self.z_per_t = 1.0 / np.linalg.norm(d_cam, axis=1)
        d_world = (d_cam * self.z_per_t[:, None]) @ R.T
        rays = np.concatenate([np.broadcast_to(t, d_world.shape), d_world], axis=1).astype(np.float32)
        self.rays = _tensor(o3d, rays)
        self.shape = (intr.height, intr.width)
        self.min_range, self.max_range = sensor.min_range, sensor.max_range

    def depth(self) -> np.ndarray:
        t_hit = self.raycasting.cast_rays(self.rays)["t_hit"].numpy()
        z = (t_hit * self.z_per_t).reshape(self.shape)
        return np.where(np.isfinite(z) & (z >= self.min_range) & (z <= self.max_range), z, 0.0)


def _time_open3d(peer: Open3DPeer, n: int) -> float:
    start = time.perf_counter()
    for _ in range(n):
        peer.depth()
    fps = n / (time.perf_counter() - start)
    print(f"Open3D RaycastingScene (no noise, no projector): {fps:.2f} frames/s over {n} frames (640x480)")
    return fps


def _scene_ms(rig, q, body, T_hand_obj, T_world_cam, n):
    """Milliseconds to assemble the scene (forward kinematics and occluders), over ``n`` tries."""
    start = time.perf_counter()
    for _ in range(n):
        rig.scene(q, body, T_hand_obj=T_hand_obj, T_world_cam=T_world_cam)
    return (time.perf_counter() - start) / n * 1000


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="few frames (well under a minute)")
    parser.add_argument("--frames", type=int, default=None)
    parser.add_argument("--object", default="mug")
    parser.add_argument("--threads", type=int, default=None, help="render threads (default: default_threads())")
    parser.add_argument("--no-open3d", action="store_true", help="skip the Open3D RaycastingScene peer")
    args = parser.parse_args(argv)
    n = args.frames or (8 if args.quick else 40)
    threads = args.threads or default_threads()

    sensor = DepthSensor.primesense()
    scene, rebuild = _setup(args.object)
    rng = np.random.default_rng(0)
    frame = render(scene, sensor, rng=rng)  # warm-up: builds the Embree scenes
    counts = {
        name: int(np.sum(frame.labels == lab))
        for name, lab in (("object", OBJECT), ("hand", HAND), ("arm", ARM), ("table", TABLE), ("room", ROOM))
    }
    print(f"pixels by label: {counts}; valid {np.mean(frame.depth > 0):.3f}")
    results, cpu_ms, faults = _time_renders(scene, sensor, rng, n, threads)
    scene_ms = _scene_ms(*rebuild, max(2, n // 4))
    print(f"scene assembly (FK + occluders): {scene_ms:.1f} ms")
    peer_figures = {}
    if not args.no_open3d:
        peer = Open3DPeer(scene, sensor)
        ours = render(scene, sensor, noise=False, rng=rng).depth
        theirs = peer.depth()
        both = (ours > 0) & (theirs > 0)
        agreement = float(np.mean(np.abs(ours[both] - theirs[both]) < 1e-3)) if both.any() else 0.0
        o3d_fps = _time_open3d(peer, n)
        peer_figures = {
            "open3d_frames_per_s": round(o3d_fps, 3),
            "ratio_vs_open3d": round(results[True] / o3d_fps, 3),
            "ratio_vs_open3d_noise_free": round(results[False] / o3d_fps, 3),
            "open3d_depth_agreement": round(agreement, 4),
        }
    print(
        json.dumps(
            {
                "frames_per_s": round(results[True], 3),
                "frames_per_s_noise_free": round(results[False], 3),
                "cpu_ms_per_frame": round(cpu_ms[True], 2),
                "cpu_ms_per_frame_noise_free": round(cpu_ms[False], 2),
                "threads": threads,
                "frames_per_s_1_thread": round(results["1"], 3),
                "cpu_ms_per_frame_1_thread": round(cpu_ms["1"], 2),
                "page_faults_per_frame": round(faults[True], 1),
                "width": 640,
                "height": 480,
                "frames": n,
                "scene_ms": round(scene_ms, 2),
                "labels": counts,
                **peer_figures,
            }
        )
    )


if __name__ == "__main__":
    main()
