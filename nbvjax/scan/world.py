"""The simulated side of a scan: the rig, the sensor, the table and the true object.

:class:`SimWorld` is everything the loop may ask of the simulator (render the object on the table, move
the held object and render frames along the way, grasp it, put it down) and of the ground truth (coverage
and the final metrics, pose errors); nothing else in the loop reads the true object. Frames: world = robot
base (z up, metres), object = the mesh's frame (z up, base at z = 0); radians, seconds.

Realism (``nbvjax.sim.Realism``): with ``Realism.ideal()`` the simulator agrees with the planner by
construction (exact joint readings, the object where it was planned, the planner's own sensor model),
bit for bit the simulator the scan always had. Otherwise:

* the arm and the pan-tilt camera are rendered at their true joints (the readings plus a per-scan offset);
  what the robot is told is the readings (with per-frame jitter) and nominal forward kinematics of them;
* the first look at the object reports the camera pose the robot believes, and the object's resting pose
  as its tabletop perception estimates it (``rest_pose_estimate``: it defines the object frame);
* a grasp is compliant: the guarded approach and the closing fingers put the hand where it was planned
  relative to the object (the model's frame), whatever the arm's error; then the fingers push the object:
  it sits in the hand at an unknown offset (the slip). Putting it down lets it settle differently;
* depth frames get the artefacts the planner does not model (disparity steps, flying pixels, dropout).

The true state (where the object really is, the frames' true poses) is the simulator's own: ``to_json``
/ ``restore`` carry it through a saved scan, which holds it without reading it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from nbvjax.grasps import close_fingers
from nbvjax.metrics import coverage, evaluate, point_mesh_distance
from nbvjax.robots import PTU_DEFAULT, wam_default_configuration
from nbvjax.scan.truth import FrameTruthLog, PoseErrors
from nbvjax.sensor import DepthSensor
from nbvjax.sim.bodies import ARM, HAND
from nbvjax.sim.objects import check_holdable, make_object
from nbvjax.sim.realism import (
    Realism,
    apply_depth_artifacts,
    apply_planar,
    sample_kinematic_error,
    sample_rest_estimate_error,
    sample_settle,
    sample_slip,
    true_joints,
)
from nbvjax.sim.render import render
from nbvjax.sim.rig import RobotRig
from nbvjax.sim.scene import Table, object_body, resting_pose
from nbvjax.sim.trajectory import Capture, capture_trajectory
from nbvjax.surface import ConfidenceMesh

__all__ = ["GENERIC_PATH_NAMES", "SimWorld", "object_name", "signed_distance"]

_EVENT_KINEMATICS, _EVENT_PERCEPTION, _EVENT_SLIP, _EVENT_SETTLE = 1, 2, 3, 4


GENERIC_PATH_NAMES = frozenset(
    {
        "nontextured",
        "textured",
        "textured_simple",
        "model",
        "models",
        "model_normalized",
        "mesh",
        "meshes",
        "google_16k",
        "google_64k",
        "google_512k",
        "poisson",
        "tsdf",
        "clouds",
    }
)
"""Path components that name a file's format or variant rather than the object (YCB, ShapeNet layouts)."""
MESH_SUFFIXES = (".stl", ".obj", ".ply", ".off", ".glb", ".gltf", ".dae")


def object_name(spec) -> str:
    """The name a scan reports for an object given as a procedural name, a mesh path or a Trimesh.

    For a path, the first component, from the file's stem upwards, that is not generic
    (``GENERIC_PATH_NAMES``): ``ycb/022_windex_bottle/google_16k/textured.obj`` is ``022_windex_bottle``.
    A path made only of generic components keeps its stem; a Trimesh is ``mesh``.
    """
    if not isinstance(spec, (str, Path)):
        return "mesh"
    text = str(spec)
    if not (text.lower().endswith(MESH_SUFFIXES) or "/" in text):
        return text
    path = Path(text)
    parts = [path.stem, *(p.name for p in path.parents if p.name)]
    return next((p for p in parts if p.lower() not in GENERIC_PATH_NAMES), path.stem)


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


def _mapped(sdf, T_true_believed: np.ndarray):
    """``sdf`` (true world points) as a function of the points of the robot's believed world frame."""

    def believed_sdf(points):
        p = np.asarray(points, np.float64).reshape(-1, 3)
        return sdf(p @ T_true_believed[:3, :3].T + T_true_believed[:3, 3])

    return believed_sdf


def _upright(T_carried: np.ndarray, T_rest: np.ndarray) -> np.ndarray:
    """The resting pose of an object put down at ``T_carried``: the stable pose ``T_rest`` it stood in
    (height, roll and pitch), turned by the carried pose's yaw about world z and moved to its x, y."""
    R_delta = T_carried[:3, :3] @ T_rest[:3, :3].T
    yaw = float(np.arctan2(R_delta[1, 0], R_delta[0, 0]))
    c, s = np.cos(yaw), np.sin(yaw)
    out = T_rest.copy()
    out[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ T_rest[:3, :3]
    out[:2, 3] = T_carried[:2, 3]
    return out


class SimWorld:
    """The simulated rig, sensor and table, and the true object standing on the table.

    ``obj``: a procedural name, mesh path or Trimesh (object frame: z up, base at z = 0); it stands at
    ``object_xy``/``object_yaw`` (world m, rad). ``realism`` (default ideal) and ``seed`` (the per-scan
    kinematic error, the tabletop estimate, each grasp's slip and each put-down's settling) set what the
    simulator does that the planner does not model. Raises ValueError for an unreadable or empty mesh or an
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
        realism: Realism | None = None,
        seed: int = 0,
    ):
        self.mesh = make_object(obj)
        check_holdable(self.mesh, name=f"object {object_name(obj)!r}")
        self.body = object_body(self.mesh)
        self.rig = rig if rig is not None else RobotRig()
        self.robot = self.rig.robot
        self.sensor = sensor if sensor is not None else DepthSensor.primesense()
        self.table = table
        self.realism = Realism.ideal() if realism is None else realism
        self.seed = int(seed)
        self.q_home = np.asarray(wam_default_configuration(self.robot, scan=False), np.float64)
        self.ptu_index = [self.robot.joint_index("ptu_pan"), self.robot.joint_index("ptu_tilt")]
        self.q_home[self.ptu_index] = PTU_DEFAULT
        self.joint_error = sample_kinematic_error(self.realism, self.robot, self._event_rng(_EVENT_KINEMATICS, 0))
        # --- the true state (the simulator's own; saved with the scan by to_json) ---
        self.T_world_obj_rest = resting_pose(self.mesh, table, xy=object_xy, yaw=object_yaw)
        self.T_hand_obj: np.ndarray | None = None  # the true object in the hand while held
        self.T_believed_true_look: np.ndarray | None = None  # believed-world <- true-world at the first look
        self.grasps = 0
        self.placements = 0
        self.frames = FrameTruthLog()
        self.T_mesh_model: np.ndarray | None = None  # the model's frame in the mesh's (None: the same)
        self.truth_sdf_rest = signed_distance(self.mesh, self.T_world_obj_rest)
        self.initial_state = self.to_json()
        """The true state before anything happened (a new scan restores it)."""

    def _event_rng(self, event: int, index: int) -> np.random.Generator:
        """The generator of one simulated event (its own stream: the scan's noise stream is not touched)."""
        return np.random.default_rng([self.seed, event, index])

    def with_home_camera(self, q) -> np.ndarray:
        """A copy of joints ``q`` (dof,) or (n, dof) with the pan-tilt camera at its home angles."""
        q = np.array(q, np.float64)
        q[..., self.ptu_index] = self.q_home[self.ptu_index]
        return q

    def _true(self, q) -> np.ndarray:
        return np.asarray(true_joints(self.joint_error, np.asarray(q, np.float64)), np.float64)

    # --- the simulator --------------------------------------------------------------------------------
    def look_at(self, target, rng: np.random.Generator, noise: bool) -> tuple[np.ndarray, np.ndarray]:
        """One depth image (float32, m; 0 = no return) with the arm folded away and the camera aimed at
        ``target`` (the world point the robot chose, m), and the camera pose ``T_world_cam`` the robot
        believes. Self-filtered, as on a real robot: pixels on the robot's own links (known from its
        kinematics) are dropped. The last look's kinematic error is the one the initial grasp inherits."""
        q_look = self.rig.aim_camera(self.q_home, np.asarray(target, np.float64))
        q_true = self._true(q_look)
        scene = self.rig.scene(q_true, self.body, T_world_obj=self.T_world_obj_rest, table=self.table)
        frame = render(scene, self.sensor, noise=noise, rng=rng)
        depth = np.where(np.isin(frame.labels, (HAND, ARM)), 0.0, frame.depth).astype(np.float32)
        depth = apply_depth_artifacts(depth, self.sensor, self.realism, rng)
        if self.realism.is_ideal:
            self.T_believed_true_look = None
            return depth, frame.T_world_cam
        T_world_cam = self.camera_pose(q_look)
        self.T_believed_true_look = T_world_cam @ np.linalg.inv(frame.T_world_cam)
        return depth, T_world_cam

    def look_at_object(self, rng: np.random.Generator, noise: bool) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`look_at` the true object's centre: a test convenience (the simulator knows where the object
        is; the scan aims its looks from what it has seen, ``nbvjax.scan.looks``)."""
        centre = self.T_world_obj_rest[:3, :3] @ (0.5 * self.mesh.bounds.sum(axis=0)) + self.T_world_obj_rest[:3, 3]
        return self.look_at(centre, rng, noise)

    def _seen_rest_pose(self) -> np.ndarray:
        """The true resting pose as the robot's camera saw it at the first look (its believed world)."""
        if self.T_believed_true_look is None:
            return self.T_world_obj_rest
        return self.T_believed_true_look @ self.T_world_obj_rest

    def rest_pose_estimate(self) -> np.ndarray:
        """Where the robot's tabletop perception puts the object after the first look (T_world_obj, 4x4):
        the frame the scan's object frame starts from. Exact in the ideal rig."""
        seen = self._seen_rest_pose()
        if self.realism.is_ideal:
            return seen
        return apply_planar(sample_rest_estimate_error(self.realism, self._event_rng(_EVENT_PERCEPTION, 0)), seen)

    def contact_sdf(self):
        """The true object's signed distance as a function of points in the robot's believed world frame,
        for the initial grasp's guarded approach (the hand moves until it touches what the camera saw)."""
        if self.T_believed_true_look is None:
            return self.truth_sdf_rest
        return _mapped(self.truth_sdf_rest, np.linalg.inv(self.T_believed_true_look))

    def take_initial_grasp(self, T_world_hand_planned) -> None:
        """The hand closes where the initial grasp was planned (believed world) on the object as the camera
        saw it; the fingers push the object by the first slip."""
        T_hand_obj = np.linalg.inv(np.asarray(T_world_hand_planned, np.float64)) @ self._seen_rest_pose()
        self._hold(T_hand_obj)

    def _hold(self, T_hand_obj_landed: np.ndarray) -> None:
        if self.realism.is_ideal:
            self.T_hand_obj = T_hand_obj_landed
        else:
            self.T_hand_obj = T_hand_obj_landed @ sample_slip(self.realism, self._event_rng(_EVENT_SLIP, self.grasps))
        self.grasps += 1

    def _from_model(self, T_model_x: np.ndarray) -> np.ndarray:
        """A pose in the model's frame as a pose in the true object's (unchanged in the ideal rig)."""
        return T_model_x if self.T_mesh_model is None else self.T_mesh_model @ T_model_x

    def close_fingers(self, q_arm, T_obj_hand, spread: float) -> np.ndarray:
        """Finger joints where the real fingers stop on the true object standing on the table, the hand
        landing at ``T_obj_hand`` (the model's object frame) on it (the arm at ``q_arm``). A grasp is
        compliant: the guarded approach and the closing fingers put the hand where it was planned relative
        to the object, whatever the arm's kinematic error; the fingers then push the object by the slip.
        A finger that meets the table first stops there (the table is as solid as the object)."""
        T_world_hand = self.T_world_obj_rest @ self._from_model(np.asarray(T_obj_hand, np.float64))
        return close_fingers(
            self.robot, q_arm, T_world_hand, self.truth_sdf_rest, spread=spread, table_z=self.table.top_z
        )

    def take_regrasp(self, T_hand_obj_planned) -> None:
        """The hand closes at ``T_hand_obj_planned`` (the object, model frame, in the hand frame) on the
        object resting on the table; the closing fingers push it by this grasp's slip."""
        planned = np.asarray(T_hand_obj_planned, np.float64)
        self._hold(planned if self.T_mesh_model is None else planned @ np.linalg.inv(self.T_mesh_model))

    def put_down(self, q_place) -> None:
        """Open the hand at ``q_place`` (the joints the object was taken from): the object comes to rest
        where the hand truly holds it, upright as it stood, and settles (ideal rig: where it was taken)."""
        if self.T_hand_obj is None:
            raise RuntimeError("put_down: the object is not held")
        if not self.realism.is_ideal:
            T_world_hand = self.rig.state(self._true(q_place)).T_world_hand
            settle = sample_settle(self.realism, self._event_rng(_EVENT_SETTLE, self.placements))
            rest = apply_planar(settle, _upright(T_world_hand @ self.T_hand_obj, self.T_world_obj_rest))
            self.T_world_obj_rest = rest
            self.truth_sdf_rest = signed_distance(self.mesh, rest)
        self.T_hand_obj = None
        self.placements += 1

    def move_held_object(
        self, q_from, q_to, T_hand_obj_believed, *, rate_hz: float, noise: bool, rng: np.random.Generator
    ) -> Capture:
        """Move the arm holding the object from ``q_from`` to ``q_to`` (full joints, rad), rendering frames at
        ``rate_hz`` (plus the last). The capture carries what the robot knows: joint readings, the camera
        pose they give and the object pose they give with its belief ``T_hand_obj_believed``. The frames'
        true poses go to the truth log (``frame_ids`` index it)."""
        if self.T_hand_obj is None:
            raise RuntimeError("move_held_object: the object is not held")
        cap = capture_trajectory(
            self.rig,
            self.body,
            np.asarray(q_from),
            np.asarray(q_to),
            T_hand_obj=self.T_hand_obj,
            sensor=self.sensor,
            rate_hz=rate_hz,
            noise=noise,
            rng=rng,
            realism=self.realism,
            joint_error=self.joint_error,
            T_hand_obj_believed=np.asarray(T_hand_obj_believed, np.float64),
        )
        T_mesh_hand = np.broadcast_to(np.linalg.inv(self.T_hand_obj), (len(cap.times), 4, 4))
        T_cam_hands = np.linalg.inv(cap.T_world_cams) @ cap.T_world_hands
        ids = self.frames.add(cap.T_obj_cams_true, T_mesh_hand, T_cam_hands)
        return cap.with_frame_ids(ids)

    def fix_model_frame(self, frame_id: int, T_obj_cam_estimate) -> None:
        """The scan's first frame ``frame_id`` was fused at ``T_obj_cam_estimate`` (its kinematic pose, or
        where tracking placed it): that estimate fixes the model's frame, in which grasps are planned."""
        T = self.frames.model_to_mesh(int(frame_id), np.asarray(T_obj_cam_estimate, np.float64))
        self.T_mesh_model = None if np.array_equal(T, np.eye(4)) else T

    def camera_pose(self, q) -> np.ndarray:
        """T_world_cam (4, 4) the robot believes at joints ``q`` (nominal forward kinematics)."""
        return np.asarray(self.rig.state(q).T_world_cam, np.float64)

    # --- the ground truth -----------------------------------------------------------------------------
    def model_to_mesh(self, first_frame: tuple[int, np.ndarray] | None) -> np.ndarray:
        """T_mesh_model of a model whose first fused frame was ``(id, T_obj_cam estimate)`` (identity:
        None, or the ideal rig's exact poses)."""
        return np.eye(4) if first_frame is None else self.frames.model_to_mesh(*first_frame)

    def _in_mesh_frame(self, mesh: ConfidenceMesh, first_frame) -> ConfidenceMesh:
        T = self.model_to_mesh(first_frame)
        return mesh if np.array_equal(T, np.eye(4)) else mesh.transformed(T)

    def coverage(self, mesh: ConfidenceMesh, voxel_size: float, n_samples: int, first_frame=None) -> float:
        """``nbvjax.metrics.coverage`` of the model ``mesh`` (mapped into the true object's frame by the
        first fused frame's known error) against the true object."""
        return coverage(self.mesh, self._in_mesh_frame(mesh, first_frame), voxel_size, n_samples=n_samples)

    def evaluate(self, mesh: ConfidenceMesh, voxel_size: float, n_samples: int, first_frame=None) -> dict:
        """``nbvjax.metrics.evaluate`` of the model ``mesh`` (mapped as in :meth:`coverage`)."""
        return evaluate(self.mesh, self._in_mesh_frame(mesh, first_frame), voxel_size, n_samples=n_samples)

    def pose_errors(self, frame_ids, T_obj_cams, first_frame, T_obj_hands=None) -> PoseErrors:
        """Errors of the fused frames' estimated poses and, with ``T_obj_hands``, of the hand occluders as
        the loop placed them (``nbvjax.scan.truth``)."""
        center = np.asarray(self.mesh.bounds, np.float64).mean(axis=0)
        return self.frames.errors(frame_ids, T_obj_cams, self.model_to_mesh(first_frame), center, T_obj_hands)

    # --- the simulator's own checkpoint -----------------------------------------------------------------
    def to_json(self) -> dict[str, Any]:
        """The true state (where the object is, what was rendered), for a saved scan to carry."""
        opt = lambda T: None if T is None else np.asarray(T, np.float64).tolist()
        return dict(
            T_world_obj_rest=self.T_world_obj_rest.tolist(),
            T_hand_obj=opt(self.T_hand_obj),
            T_believed_true_look=opt(self.T_believed_true_look),
            T_mesh_model=opt(self.T_mesh_model),
            grasps=self.grasps,
            placements=self.placements,
            frames=self.frames.to_json(),
        )

    def restore(self, d: dict[str, Any]) -> None:
        """Continue from :meth:`to_json`."""
        opt = lambda T: None if T is None else np.asarray(T, np.float64)
        self.T_world_obj_rest = np.asarray(d["T_world_obj_rest"], np.float64)
        self.T_hand_obj = opt(d["T_hand_obj"])
        self.T_believed_true_look = opt(d["T_believed_true_look"])
        self.T_mesh_model = opt(d["T_mesh_model"])
        self.grasps, self.placements = int(d["grasps"]), int(d["placements"])
        self.frames = FrameTruthLog.from_json(d["frames"])
        self.truth_sdf_rest = signed_distance(self.mesh, self.T_world_obj_rest)
