"""The simulated side of a scan: the rig, the sensor, the table and the true object.

:class:`SimWorld` is everything the loop may ask of the simulator (render the object on the table, move
the held object and render frames along the way, close the real fingers on the true object) and of the
ground truth (coverage and the final metrics); nothing else in the loop reads the true object. Frames:
world = robot base (z up, metres), object = the mesh's frame (z up, base at z = 0); radians, seconds.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from nbvjax.grasps import close_fingers
from nbvjax.metrics import coverage, evaluate, point_mesh_distance
from nbvjax.robots import PTU_DEFAULT, wam_default_configuration
from nbvjax.sensor import DepthSensor
from nbvjax.sim.bodies import ARM, HAND
from nbvjax.sim.objects import check_holdable, make_object
from nbvjax.sim.render import render
from nbvjax.sim.rig import RobotRig
from nbvjax.sim.scene import Table, object_body, resting_pose
from nbvjax.sim.trajectory import Capture, capture_trajectory
from nbvjax.surface import ConfidenceMesh

__all__ = ["SimWorld", "object_name", "signed_distance"]


def object_name(spec) -> str:
    """The name a scan reports for an object given as a procedural name, a mesh path or a Trimesh."""
    if isinstance(spec, (str, Path)):
        return (
            Path(str(spec)).stem
            if str(spec).endswith((".stl", ".obj", ".ply", ".off", ".glb")) or "/" in str(spec)
            else str(spec)
        )
    return "mesh"


def signed_distance(mesh: trimesh.Trimesh, T_world_obj: np.ndarray, near: float = 0.03):
    """World points -> signed distance (m, positive outside) to the true object at ``T_world_obj``.

    Exact point-to-triangle distance (``nbvjax.metrics.point_mesh_distance``) within ``near`` of the
    object's bounding box, signed by a ray-parity inside test; farther away the distance to the box (a
    lower bound, all that contact tests need there)."""
    T_obj_world = np.linalg.inv(T_world_obj)
    lo, hi = mesh.bounds

    def sdf(points):
        p = np.asarray(points, np.float64).reshape(-1, 3) @ T_obj_world[:3, :3].T + T_obj_world[:3, 3]
        out = np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0.0), axis=1)
        close = out < near
        if close.any():
            d = point_mesh_distance(p[close], mesh)
            inside = mesh.contains(p[close])
            out[close] = np.where(inside, -d, d)
        return out

    return sdf


class SimWorld:
    """The simulated rig, sensor and table, and the true object standing on the table.

    ``obj``: a procedural name, mesh path or Trimesh (object frame: z up, base at z = 0); it stands at
    ``object_xy``/``object_yaw`` (world m, rad). Raises ValueError for an unreadable or empty mesh or an
    object the hand cannot hold.
    """

    def __init__(
        self,
        obj,
        *,
        object_xy: tuple[float, float],
        object_yaw: float,
        rig: RobotRig | None = None,
        sensor: DepthSensor | None = None,
        table: Table = Table(),
    ):
        self.mesh = make_object(obj)
        check_holdable(self.mesh, name=f"object {object_name(obj)!r}")
        self.body = object_body(self.mesh)
        self.rig = rig if rig is not None else RobotRig()
        self.robot = self.rig.robot
        self.sensor = sensor if sensor is not None else DepthSensor.primesense()
        self.table = table
        self.q_home = np.asarray(wam_default_configuration(self.robot, scan=False), np.float64)
        self.ptu_index = [self.robot.joint_index("ptu_pan"), self.robot.joint_index("ptu_tilt")]
        self.q_home[self.ptu_index] = PTU_DEFAULT
        self.T_world_obj_rest = resting_pose(self.mesh, table, xy=object_xy, yaw=object_yaw)
        self.truth_sdf_rest = signed_distance(self.mesh, self.T_world_obj_rest)

    def with_home_camera(self, q) -> np.ndarray:
        """A copy of joints ``q`` (dof,) or (n, dof) with the pan-tilt camera at its home angles."""
        q = np.array(q, np.float64)
        q[..., self.ptu_index] = self.q_home[self.ptu_index]
        return q

    # --- the simulator --------------------------------------------------------------------------------
    def look_at_object(self, rng: np.random.Generator, noise: bool) -> tuple[np.ndarray, np.ndarray]:
        """One depth image (float32, m; 0 = no return) of the object on the table, the arm folded away and
        the camera aimed at it, and the camera pose ``T_world_cam``. Self-filtered, as on a real robot:
        pixels on the robot's own links (known from its kinematics) are dropped."""
        centre = self.T_world_obj_rest[:3, :3] @ (0.5 * self.mesh.bounds.sum(axis=0)) + self.T_world_obj_rest[:3, 3]
        q_look = self.rig.aim_camera(self.q_home, centre)
        scene = self.rig.scene(q_look, self.body, T_world_obj=self.T_world_obj_rest, table=self.table)
        frame = render(scene, self.sensor, noise=noise, rng=rng)
        depth = np.where(np.isin(frame.labels, (HAND, ARM)), 0.0, frame.depth).astype(np.float32)
        return depth, frame.T_world_cam

    def move_held_object(
        self, q_from, q_to, T_hand_obj, *, rate_hz: float, noise: bool, rng: np.random.Generator
    ) -> Capture:
        """Move the arm holding the object (``T_hand_obj``) from ``q_from`` to ``q_to`` (full joints, rad),
        rendering frames at ``rate_hz`` (plus the last) with the tracked object pose."""
        return capture_trajectory(
            self.rig,
            self.body,
            np.asarray(q_from),
            np.asarray(q_to),
            T_hand_obj=np.asarray(T_hand_obj),
            sensor=self.sensor,
            rate_hz=rate_hz,
            noise=noise,
            rng=rng,
        )

    def close_fingers(self, q_arm, T_obj_hand, spread: float) -> np.ndarray:
        """Finger joints where the real fingers stop on the true object standing on the table, the hand at
        ``T_obj_hand`` (object frame) with the arm at ``q_arm``."""
        T_world_hand = self.T_world_obj_rest @ np.asarray(T_obj_hand, np.float64)
        return close_fingers(self.robot, q_arm, T_world_hand, self.truth_sdf_rest, spread=spread)

    def camera_pose(self, q) -> np.ndarray:
        """T_world_cam (4, 4) at joints ``q``."""
        return np.asarray(self.rig.state(q).T_world_cam, np.float64)

    # --- the ground truth -----------------------------------------------------------------------------
    def coverage(self, mesh: ConfidenceMesh, voxel_size: float, n_samples: int) -> float:
        """``nbvjax.metrics.coverage`` of the model ``mesh`` against the true object."""
        return coverage(self.mesh, mesh, voxel_size, n_samples=n_samples)

    def evaluate(self, mesh: ConfidenceMesh, voxel_size: float, n_samples: int) -> dict:
        """``nbvjax.metrics.evaluate`` of the model ``mesh`` against the true object."""
        return evaluate(self.mesh, mesh, voxel_size, n_samples=n_samples)
