"""A small synthetic RUN_DIR (the layout of ``nbvjax.rundir``) for the viewer and run-dir tests.

A sphere of radius 5 cm at the object origin, held at the bundled WAM's ``bhand_grasp`` frame, is seen
from three views (analytic depth, fused with ``nbvjax.integrate``): the first from below, the next two
chosen greedily among 12 candidate directions below the object, so the final mesh has confident (grey) parts and a
hole-filled (red) cap. The wrist joint turns between views so the robot pose changes along the history.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np
from analytic import fibonacci_directions, look_at_matrix, sphere_depth

from nbvjax import DepthSensor, Volume, extract_mesh, integrate
from nbvjax.rundir import HISTORY, MESH, SUMMARY, VOLUME, view_mesh_name

OLD_TIMING_KEYS = ("integration", "planning", "ik", "rendering", "other")
"""The time split of run directories written before "grasping" and "evaluation" (``rundir.TIMING_KEYS``):
they still load."""

RADIUS = 0.05
RANGE = 0.7
FRAMES = 8
LOWER, UPPER, VOXEL = (-0.08,) * 3, (0.08,) * 3, 0.006


def _camera(direction) -> np.ndarray:
    d = np.asarray(direction, np.float64) / np.linalg.norm(direction)
    return look_at_matrix(-RANGE * d, np.zeros(3))


def write_run_dir(root: str | Path, n_views: int = 3) -> Path:
    """Write the synthetic run into ``root`` (created) and return it."""
    import yourdfpy

    from nbvjax.kinematics import Robot
    from nbvjax.robots import wam_bhand_urdf_path, wam_default_configuration

    root = Path(root)
    (root / "meshes").mkdir(parents=True, exist_ok=True)
    (root / "state").mkdir(parents=True, exist_ok=True)
    sensor = DepthSensor.primesense()
    robot = Robot.from_urdf(wam_bhand_urdf_path())
    q0 = np.asarray(wam_default_configuration(robot), np.float64)
    j7 = robot.joint_names.index("wam_j7")
    qs = np.stack([q0] * n_views)
    qs[:, j7] += np.linspace(0.0, 1.2, n_views)
    urdf = yourdfpy.URDF.load(str(wam_bhand_urdf_path()), build_scene_graph=True, load_meshes=False)
    T_world_hand = []
    for q in qs:  # yourdfpy's forward kinematics (matches nbvjax's to 1e-6; no jit compile in a fixture)
        urdf.update_cfg({n: float(v) for n, v in zip(robot.joint_names, q)})
        T_world_hand.append(np.asarray(urdf.get_transform("bhand_grasp"), np.float64))
    T_hand_obj = np.eye(4)
    T_hand_obj[:3, 3] = (0.0, 0.0, 0.02)

    candidates_dirs = fibonacci_directions(32)
    candidates_dirs = candidates_dirs[candidates_dirs[:, 2] > 0.3][:12]  # cameras below: the top stays unseen
    volume = Volume.create(LOWER, UPPER, VOXEL)
    used: list[np.ndarray] = []
    views = []
    for i in range(n_views):
        if i == 0:
            direction = np.array([0.0, 0.0, 1.0])  # camera below, looking up
            cand = {"T_obj_cam": [], "quality": [], "reachable": [], "chosen": None}
        else:
            cos = candidates_dirs @ np.stack(used).T
            quality = 0.02 * (1.0 - cos.max(axis=1)) / 2.0
            reachable = np.ones(len(quality), bool)
            reachable[3] = False
            chosen = int(np.argmax(np.where(reachable, quality, -np.inf)))
            direction = candidates_dirs[chosen]
            cand = {
                "T_obj_cam": [_camera(d).tolist() for d in candidates_dirs],
                "quality": quality.tolist(),
                "reachable": reachable.tolist(),
                "chosen": chosen,
            }
        used.append(direction / np.linalg.norm(direction))
        T_obj_cam = _camera(direction)
        depth = sphere_depth(T_obj_cam, np.zeros(3), RADIUS, sensor.intrinsics, room_radius=2.0).astype(np.float32)
        for _ in range(FRAMES):  # a view fuses several frames, as along a trajectory
            volume = integrate(volume, jnp.asarray(depth), T_obj_cam, sensor)
        mesh = extract_mesh(volume)
        mesh.save_ply(root / view_mesh_name(i))
        T_world_obj = T_world_hand[i] @ T_hand_obj
        views.append(
            {
                "index": i,
                "grasp": 0,
                "T_obj_cam": T_obj_cam.tolist(),
                "T_world_cam": (T_world_obj @ T_obj_cam).tolist(),
                "q": qs[i].tolist(),
                "quality": 0.02 if i == 0 else float(max(cand["quality"])),
                "cost": 1.0,
                "score": 0.0,
                "trajectory_time": 1.0,
                "frames": FRAMES,
                "mean_entropy": float(mesh.entropy.mean()),
                "coverage": None,
                "timings": {k: 0.1 for k in OLD_TIMING_KEYS},
                "mesh": view_mesh_name(i),
                "candidates": cand,
            }
        )
    mesh.save_ply(root / MESH)
    volume.save(root / VOLUME)
    T_obj_hand = np.linalg.inv(T_hand_obj)
    history = {
        "version": 1,
        "joint_names": list(robot.joint_names),
        "urdf": None,
        "volume": {"lower": list(LOWER), "upper": list(UPPER), "voxel_size": VOXEL},
        "grasps": [
            {
                "index": 0,
                "T_hand_obj": T_hand_obj.tolist(),
                "T_obj_hand": T_obj_hand.tolist(),
                "hand_q": [0.0, 0.0, 0.0, 0.0],
                "T_world_obj_rest": np.eye(4).tolist(),
                "quality": None,
                "score": None,
                "first_view": 0,
                "candidates": [],
            }
        ],
        "views": views,
    }
    summary = {
        "object": "sphere",
        "gain": "information",
        "seed": 0,
        "coverage": 0.8,
        "fscore_2mm": 0.9,
        "fscore_5mm": 0.95,
        "chamfer_mm": 1.0,
        "mean_entropy": float(mesh.entropy.mean()),
        "views": n_views,
        "grasps": 1,
        "seconds": 1.0,
        "timings": {k: 0.2 for k in OLD_TIMING_KEYS},
        "complete": False,
        "stop_reason": "max_views",
    }
    (root / HISTORY).write_text(json.dumps(history))
    (root / SUMMARY).write_text(json.dumps(summary))
    return root


_BUILT: dict[str, Path] = {}


def cached_run_dir(tmp_path_factory) -> Path:
    """The synthetic run, built once per test session (tests that change it copy it first)."""
    if "run" not in _BUILT:
        _BUILT["run"] = write_run_dir(tmp_path_factory.mktemp("run"))
    return _BUILT["run"]
