"""The simulated rig, :class:`SimRig`: a robot, its camera and a true object on a table, behind the
``nbvjax.rig.Rig`` protocol, and the ground truth behind :class:`SimTruth`.

The loop drives a ``SimRig`` exactly as it would drive a real robot: look at the table, move the held
object and take frames on the way, grasp, release, put down. Everything it returns is what a robot knows
(depth images, joint readings, the poses nominal kinematics of them give). The truth (where the object
really is, the frames' true poses) stays inside; :attr:`SimRig.truth` hands it to the metrics only.
Frames: world = robot base (z up, metres), mesh = the true object's frame (z up, base at z = 0); radians,
seconds.

Realism (``nbvjax.sim.Realism``): with ``Realism.ideal()`` joint readings are exact and the sensor is the
planner's own model. Otherwise:

* the arm and the pan-tilt camera are rendered at their true joints (the readings plus a per-scan offset);
  what the robot is told is the readings (with per-frame jitter) and nominal forward kinematics of them;
* depth frames get the artefacts the planner does not model (disparity steps, flying pixels, dropout);
* a grasp lands where the arm truly is: the hand goes to the true pose of the commanded joints, a guarded
  approach moves it along its approach axis until it touches the true object or the table, the fingers
  close on the true object; then they push it (the slip). Putting it down lets it settle differently.

Every grasp is physical in this sense, in the ideal rig too: the hand ends where the arm puts it, not
where the plan wished it, and the object in the hand is wherever that leaves it.

Eye-in-hand (a spec whose camera rides on the arm, ``RobotSpec.eye_in_hand``): the object stands on the
table for the whole scan and is never grasped; the arm carries the camera around it. A look aims the camera
by IK (:data:`LOOK_RANGE` from the target, from above on the robot's side), and :meth:`SimRig.observe`
renders the moving camera's frames of the standing object. The truth's metrics then count the surface a
camera above the table can see (``nbvjax.metrics.above_table_directions``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np
import trimesh

from nbvjax._checks import require
from nbvjax.grasps import close_fingers
from nbvjax.grasps.arm import IK_BATCH, IK_SEEDS, finger_joint_columns, solve_arm
from nbvjax.grasps.hand import hand_model
from nbvjax.grasps.initial import approach_and_close, finger_contacts, pinch_from_above
from nbvjax.grasps.jaw_initial import place_jaws
from nbvjax.hands import ParallelHand
from nbvjax.metrics import above_table_directions, coverage, evaluate, point_mesh_distance
from nbvjax.rig.protocol import Frames, GraspRequest, GraspResult, Look
from nbvjax.robots import PTU_DEFAULT, spec_sensor, wam_default_configuration
from nbvjax.sensor import DepthSensor
from nbvjax.sim.bodies import ARM, HAND, OBJECT
from nbvjax.sim.jaw_grasp import close_on_truth
from nbvjax.sim.objects import check_holdable, make_object
from nbvjax.sim.realism import (
    Realism,
    apply_depth_artifacts,
    apply_planar,
    sample_kinematic_error,
    sample_settle,
    sample_slip,
    true_joints,
)
from nbvjax.sim.render import render
from nbvjax.sim.rig import RobotRig
from nbvjax.sim.scene import Table, object_body, resting_pose, stable_pose_rotation
from nbvjax.sim.trajectory import capture_trajectory
from nbvjax.sim.truth import FrameTruthLog, PoseErrors
from nbvjax.surface import ConfidenceMesh
from nbvjax.views import EYE_IN_HAND_MIN_ELEVATION

__all__ = [
    "GENERIC_PATH_NAMES",
    "LOOK_ELEVATIONS",
    "LOOK_RANGE",
    "SimRig",
    "SimTruth",
    "SimWorld",
    "object_name",
    "signed_distance",
]

LOOK_RANGE = 0.6  # m: an eye-in-hand look's camera distance from its target
LOOK_ELEVATIONS = (60.0, 75.0, 45.0, 89.0)  # deg: an eye-in-hand look's camera elevations, tried in turn

_EVENT_KINEMATICS, _EVENT_SLIP, _EVENT_SETTLE = 1, 3, 4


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


class SimRig:
    """The simulated rig (``nbvjax.rig.Rig``): the robot (the WAM and its pan-tilt camera, or a ``RobotSpec``'s
    arm, hand and fixed camera), the sensor, the table, and
    the true object standing on the table.

    ``obj``: a procedural name, mesh path or Trimesh (mesh frame: z up, base at z = 0); it stands at
    ``object_xy``/``object_yaw`` (world m, rad), as the mesh stands or, with ``object_pose`` k, in its k-th
    most probable stable pose (``nbvjax.sim.scene.stable_pose_rotation``). ``realism`` (default ideal) and
    ``seed`` (the per-scan kinematic error, each grasp's slip and each put-down's settling, and the
    sensor-noise stream) set what the simulator does that the planner does not model; ``noise``: sensor
    noise on. Raises ValueError for an
    unreadable or empty mesh or an object the hand cannot hold. ``spec``: the robot's ``RobotSpec``
    (``rig`` defaults to ``RobotRig.from_spec(spec)``, ``q_home`` to its ``home`` with the hand open, a
    parallel hand's grasps are executed by ``nbvjax.sim.jaw_grasp``); None: the bundled WAM. A spec's
    camera is fixed (``camera_pose``) or rides on the arm (eye-in-hand: the object is never grasped).
    ``sensor`` None: the spec's ``RobotSpec.sensor()`` (the PrimeSense over its ``depth_range``), the
    PrimeSense for the WAM.
    """

    def __init__(
        self,
        obj,
        *,
        object_xy: tuple[float, float],
        object_yaw: float,
        object_pose: int | None = None,
        rig: RobotRig | None = None,
        sensor: DepthSensor | None = None,
        table: Table = Table(),
        realism: Realism | None = None,
        seed: int = 0,
        noise: bool = True,
        spec=None,
    ):
        self.mesh = make_object(obj)
        self.spec = spec
        """The robot's ``RobotSpec`` (None: the bundled WAM, built as before specs)."""
        self.eye_in_hand = bool(spec is not None and spec.eye_in_hand)
        """Whether the camera rides on the arm: the object stands on the table and is never grasped."""
        if not self.eye_in_hand:
            check_holdable(self.mesh, name=f"object {object_name(obj)!r}")
        self.body = object_body(self.mesh)
        if rig is None:
            rig = RobotRig() if spec is None else RobotRig.from_spec(spec)
        self.bodies = rig
        self.robot = self.bodies.robot
        self.hand: ParallelHand | None = (
            None if spec is None or spec.hand == "barrett" else ParallelHand.from_spec(spec, self.robot)
        )
        """The ``ParallelHand`` of a parallel-jaw spec; None: the BarrettHand (``grasps.closing``)."""
        self.sensor = spec_sensor(spec) if sensor is None else sensor
        self.table = table
        self.table_z = float(table.top_z)
        self.realism = Realism.ideal() if realism is None else realism
        self.seed = int(seed)
        self.noise = bool(noise)
        self.q_home, self.ptu_index = self._home()
        self.joint_error = sample_kinematic_error(
            self.realism, self.robot, self._event_rng(_EVENT_KINEMATICS, 0), **self._error_joints(spec)
        )
        self._hand_model = None
        # --- the true state (the simulator's own; saved with the scan by checkpoint) ---
        stand = None if object_pose is None else stable_pose_rotation(self.mesh, object_pose)
        self.T_world_obj_rest = resting_pose(self.mesh, table, xy=object_xy, yaw=object_yaw, stand=stand)
        self.T_hand_obj: np.ndarray | None = None  # the true object in the hand while held
        self.grasps = 0
        self.placements = 0
        self.frames = FrameTruthLog()
        self.rng = np.random.default_rng(self.seed)  # the sensor-noise stream
        self.truth_sdf_rest = signed_distance(self.mesh, self.T_world_obj_rest)
        self.initial_state = self.checkpoint()
        """The true state before anything happened (a new scan restores it)."""

    @staticmethod
    def _error_joints(spec) -> dict[str, tuple[str, ...]]:
        """The joints the kinematic error acts on: the bundled WAM's arm and pan-tilt joints (None), or a
        spec's ``arm_joints`` and the joints that move its camera alone (none for a fixed camera; an
        eye-in-hand camera's are the arm's own)."""
        if spec is None:
            return {}
        camera = tuple(j for j in spec.camera_joints if j not in spec.arm_joints)
        return {"arm_joints": tuple(spec.arm_joints), "camera_joints": camera}

    def _home(self) -> tuple[np.ndarray, list[int]]:
        """(q_home (dof,): the spec's ``home`` with the hand open (the WAM: its folded home, the pan-tilt at
        ``PTU_DEFAULT``), the indices of the pan-tilt joints that aim the camera (none for a fixed camera))."""
        if self.spec is None:
            q = np.asarray(wam_default_configuration(self.robot, scan=False), np.float64)
            ptu = [self.robot.joint_index("ptu_pan"), self.robot.joint_index("ptu_tilt")]
            q[ptu] = PTU_DEFAULT
            return q, ptu
        require(
            self.bodies.fixed_camera or self.eye_in_hand,
            "SimRig: a spec's camera must be fixed (camera_pose) or on the arm (camera_link moved by arm_joints)",
        )
        q = np.zeros(self.robot.num_joints)
        if self.spec.home is not None:
            q[[self.robot.joint_index(j) for j in self.spec.arm_joints]] = self.spec.home
        if self.hand is not None:
            cols = finger_joint_columns(self.robot, self.hand)
            q_open = self.hand.set_opening(jnp.asarray(q, jnp.float32), self.hand.open_opening)
            q[cols] = np.asarray(q_open, np.float64)[cols]
        return q, []

    def _event_rng(self, event: int, index: int) -> np.random.Generator:
        """The generator of one simulated event (its own stream: the sensor-noise stream is not touched)."""
        return np.random.default_rng([self.seed, event, index])

    @property
    def truth(self) -> SimTruth:
        """The ground truth, for the metrics (the loop never reads it)."""
        return SimTruth(self)

    def with_home_camera(self, q) -> np.ndarray:
        """A copy of joints ``q`` (dof,) or (n, dof) with the pan-tilt camera at its home angles."""
        q = np.array(q, np.float64)
        q[..., self.ptu_index] = self.q_home[self.ptu_index]
        return q

    def _true(self, q) -> np.ndarray:
        return np.asarray(true_joints(self.joint_error, np.asarray(q, np.float64)), np.float64)

    def camera_pose(self, q) -> np.ndarray:
        """T_world_cam (4, 4) the robot believes at joints ``q`` (nominal forward kinematics)."""
        return np.asarray(self.bodies.state(q).T_world_cam, np.float64)

    # --- the Rig protocol -----------------------------------------------------------------------------
    def look_at(self, target) -> Look:
        """One depth image with the arm folded away and the camera aimed at ``target`` (the world point the
        robot chose, m), and the camera pose the robot believes. Self-filtered, as on a real robot: pixels
        on the robot's own links (known from its kinematics) are dropped."""
        target = np.asarray(target, np.float64)
        require(
            target.shape == (3,) and np.all(np.isfinite(target)), f"target must be a finite (3,) point, got {target}"
        )
        if self.eye_in_hand:
            q_look = self._arm_look(target)
        else:
            q_look = self.q_home if self.bodies.fixed_camera else self.bodies.aim_camera(self.q_home, target)
        scene = self.bodies.scene(self._true(q_look), self.body, T_world_obj=self.T_world_obj_rest, table=self.table)
        frame = render(scene, self.sensor, noise=self.noise, rng=self.rng)
        depth = np.where(np.isin(frame.labels, (HAND, ARM)), 0.0, frame.depth).astype(np.float32)
        depth = apply_depth_artifacts(depth, self.sensor, self.realism, self.rng)
        T_world_cam = frame.T_world_cam if self.realism.is_ideal else self.camera_pose(q_look)
        return Look(depth, np.asarray(T_world_cam, np.float64))

    def _arm_look(self, target: np.ndarray) -> np.ndarray:
        """Eye-in-hand: joints (nominal IK from ``q_home``, the hand as at home) that put the camera
        ``LOOK_RANGE`` from ``target`` on the robot's side of it, looking down at it from the first of
        ``LOOK_ELEVATIONS`` the arm reaches (image up towards the robot). The arm goes back to ``q_home``
        after the look. ValueError when none is reachable."""
        from nbvjax.camera import look_at
        from nbvjax.kinematics import solve_ik

        towards_base = -target[:2] / max(float(np.linalg.norm(target[:2])), 1e-9)
        T_link_cam = np.eye(4) if self.bodies.camera_offset is None else self.bodies.camera_offset
        link = self.spec.camera_link if self.spec is not None else None
        if link is None:
            raise ValueError("an eye-in-hand look needs the spec's camera_link")
        for elevation in np.radians(LOOK_ELEVATIONS):
            out = np.array([*(np.cos(elevation) * towards_base), np.sin(elevation)])
            T_cam = np.asarray(look_at(-out, 0.0, LOOK_RANGE, target).as_matrix(), np.float64)
            T_link = T_cam @ np.linalg.inv(T_link_cam)
            res = solve_ik(
                self.robot, link, jnp.asarray(T_link, jnp.float32), jnp.asarray(self.q_home, jnp.float32)[None]
            )
            if bool(res.success):
                return np.asarray(res.q, np.float64)
        raise ValueError(f"the arm cannot aim its camera at {target.tolist()} from {LOOK_RANGE} m above it")

    def look_at_object(self) -> Look:
        """:meth:`look_at` the true object's centre: a test convenience (the simulator knows where the object
        is; the scan aims its looks from what it has seen, ``nbvjax.scan.looks``)."""
        centre = self.T_world_obj_rest[:3, :3] @ (0.5 * self.mesh.bounds.sum(axis=0)) + self.T_world_obj_rest[:3, 3]
        return self.look_at(centre)

    def observe(self, q_from, q_to, rate_hz: float) -> Frames:
        """Move the arm holding the object (eye-in-hand: carrying the camera around the object standing on
        the table) from ``q_from`` to ``q_to`` (full joints, rad), rendering frames at ``rate_hz`` (plus the
        last). The frames' true poses go to the truth log (``frame_ids`` index it)."""
        held = self.T_hand_obj
        if held is None and not self.eye_in_hand:
            raise RuntimeError("observe: the object is not held")
        cap = capture_trajectory(
            self.bodies,
            self.body,
            np.asarray(q_from),
            np.asarray(q_to),
            T_hand_obj=held,
            T_world_obj=self.T_world_obj_rest if self.eye_in_hand else None,
            sensor=self.sensor,
            rate_hz=rate_hz,
            noise=self.noise,
            rng=self.rng,
            realism=self.realism,
            joint_error=self.joint_error,
            table=self.table,
        )
        T_world_hands = np.asarray(cap.T_world_hands, np.float64)
        if self.eye_in_hand:  # the hand where the readings put it (the ideal capture leaves it NaN when not held)
            T_world_hands = np.stack([self.bodies.link_poses(q)[self.bodies.hand_index] for q in cap.q])
        T_cam_hands = np.linalg.inv(cap.T_world_cams) @ T_world_hands
        if held is None:  # eye-in-hand: the camera is rigid on the hand, the true hand the true camera's
            T_mesh_hand = np.asarray(cap.T_obj_cams_true, np.float64) @ T_cam_hands
        else:
            T_mesh_hand = np.broadcast_to(np.linalg.inv(held), (len(cap.times), 4, 4))
        seen = np.sum((np.asarray(cap.labels) == OBJECT) & (np.asarray(cap.depths) > 0), axis=(1, 2))
        ids = self.frames.add(cap.T_obj_cams_true, T_mesh_hand, T_cam_hands, seen)
        return Frames(
            np.asarray(cap.times, np.float64),
            np.asarray(cap.q, np.float64),
            np.asarray(cap.depths, np.float32),
            np.asarray(cap.T_world_cams, np.float64),
            T_world_hands,
            np.asarray(ids, np.int64),
        )

    def move(self, q_from, q_to) -> None:
        """A move without frames: nothing in the simulated world changes (the held object goes along)."""

    def grasp(self, request: GraspRequest) -> GraspResult:
        """Execute ``request`` on the true object resting on the table: the hand goes to the true pose of the
        commanded joints; a guarded approach (``request.approach`` > 0) then moves it along its z axis until
        it touches the object or the table (a pinch rises to the lowest pinch), and the joint readings
        are where it stopped (nominal IK of the believed pose there). The fingers close on the true object
        and the table; the object is then held where the hand truly is, pushed by this grasp's slip."""
        if self.eye_in_hand:
            raise RuntimeError("grasp: an eye-in-hand rig scans the object standing on the table; it never grasps")
        if self.T_hand_obj is not None:
            raise RuntimeError("grasp: the object is already held")
        q = np.asarray(request.q_arm, np.float64)
        if request.approach > 0:
            q = self._guarded_approach(request, q)
        T_true = np.asarray(self.bodies.state(self._true(q)).T_world_hand, np.float64)
        sdf = self.truth_sdf_rest
        if self.hand is not None:  # the jaws close on the truth, the wrist complying (nbvjax.sim.jaw_grasp)
            T_closed, hand_q, touching = close_on_truth(self.hand, T_true, sdf, self.table_z)
            q = self._reach(q, T_true, T_closed, hand_q)
            T_true = T_closed
        else:
            hand_q = close_fingers(self.robot, q, T_true, sdf, spread=float(request.spread), table_z=self.table_z)
            _, touching, _ = finger_contacts(self._hand(), T_true, hand_q, sdf)
        self._hold(np.linalg.inv(T_true) @ self.T_world_obj_rest)
        T_world_hand = np.asarray(self.bodies.state(q).T_world_hand, np.float64)
        return GraspResult(q, T_world_hand, np.asarray(hand_q, np.float64), np.asarray(touching, bool))

    def release(self) -> None:
        """Open the hand: a grasp that did not hold leaves the object standing where it was."""
        self.T_hand_obj = None

    def place(self, q_place) -> None:
        """Open the hand at ``q_place`` (the joints the object was taken from): the object comes to rest
        where the hand truly holds it, upright as it stood, and settles (ideal rig: where it was taken)."""
        if self.T_hand_obj is None:
            raise RuntimeError("place: the object is not held")
        if not self.realism.is_ideal:
            T_world_hand = self.bodies.state(self._true(q_place)).T_world_hand
            settle = sample_settle(self.realism, self._event_rng(_EVENT_SETTLE, self.placements))
            rest = apply_planar(settle, _upright(T_world_hand @ self.T_hand_obj, self.T_world_obj_rest))
            self.T_world_obj_rest = rest
            self.truth_sdf_rest = signed_distance(self.mesh, rest)
        self.T_hand_obj = None
        self.placements += 1

    # --- grasping ---------------------------------------------------------------------------------------
    def _hand(self):
        if self._hand_model is None:
            self._hand_model = hand_model(self.robot)
        return self._hand_model

    def _guarded_approach(self, request: GraspRequest, q: np.ndarray) -> np.ndarray:
        """The joint readings where a guarded approach from the commanded joints ``q`` stops (``q`` itself
        where the arm cannot reach the stop)."""
        T0_true = np.asarray(self.bodies.state(self._true(q)).T_world_hand, np.float64)
        R, a = T0_true[:3, :3], T0_true[:3, 2]
        centre = T0_true[:3, 3] + float(request.overtravel) * a
        s_max = float(request.approach + request.overtravel)
        n_tab = np.array([0.0, 0.0, 1.0])
        if self.hand is not None:
            jaws = place_jaws(
                self.hand, R, centre, s_max, self.truth_sdf_rest, n_tab, self.table_z, float(request.max_backoff)
            )
            return self._reach(q, T0_true, jaws.T, jaws.opening)
        # the hand's approach (from the commanded pose, along its z axis) against the true object and table
        approach = (self.robot, self._hand(), q, R, centre, s_max, self.truth_sdf_rest, n_tab, self.table_z)
        if request.mode == "pinch":
            placed = pinch_from_above(*approach, float(request.spread))
        else:
            placed = approach_and_close(*approach, float(request.spread), float(request.max_backoff))
        if placed is None:
            return q
        return self._reach(q, T0_true, placed.T, placed.hand_q)

    def _reach(self, q: np.ndarray, T_from: np.ndarray, T_to: np.ndarray, hand_q) -> np.ndarray:
        """The joint readings after the hand moved from its true pose ``T_from`` at joints ``q`` to the true
        pose ``T_to``: the move in the hand's own frame applied to the pose the robot believes, nominal IK
        of that (``q`` itself where the arm cannot reach it, or where a parallel hand did not move)."""
        T_hand_stop = np.linalg.inv(T_from) @ T_to
        if self.hand is not None and np.allclose(T_hand_stop, np.eye(4), atol=1e-9):
            return q
        T_believed = np.asarray(self.bodies.state(q).T_world_hand, np.float64) @ T_hand_stop
        q_stop, ok = solve_arm(
            self.robot,
            q,
            T_believed[None],
            np.asarray(hand_q)[None],
            self.table_z,
            IK_BATCH,
            IK_SEEDS,
            self.seed,
            self.hand,
        )
        return np.asarray(q_stop[0], np.float64) if bool(ok[0]) else q

    def _hold(self, T_hand_obj_landed: np.ndarray) -> None:
        if self.realism.is_ideal:
            self.T_hand_obj = T_hand_obj_landed
        else:
            self.T_hand_obj = T_hand_obj_landed @ sample_slip(self.realism, self._event_rng(_EVENT_SLIP, self.grasps))
        self.grasps += 1

    # --- the simulator's own checkpoint -----------------------------------------------------------------
    def checkpoint(self) -> dict[str, Any]:
        """The true state (where the object is, what was rendered, the noise stream), for a saved scan to
        carry."""
        opt = lambda T: None if T is None else np.asarray(T, np.float64).tolist()
        return dict(
            T_world_obj_rest=self.T_world_obj_rest.tolist(),
            T_hand_obj=opt(self.T_hand_obj),
            grasps=self.grasps,
            placements=self.placements,
            frames=self.frames.to_json(),
            rng=dict(self.rng.bit_generator.state),
        )

    def restore(self, state: dict[str, Any] | None) -> None:
        """Continue from :meth:`checkpoint` (None: the state before anything happened)."""
        d = self.initial_state if state is None else state
        opt = lambda T: None if T is None else np.asarray(T, np.float64)
        self.T_world_obj_rest = np.asarray(d["T_world_obj_rest"], np.float64)
        self.T_hand_obj = opt(d["T_hand_obj"])
        self.grasps, self.placements = int(d["grasps"]), int(d["placements"])
        self.frames = FrameTruthLog.from_json(d["frames"])
        self.rng = np.random.default_rng(self.seed)
        if d.get("rng") is not None:
            self.rng.bit_generator.state = d["rng"]
        self.truth_sdf_rest = signed_distance(self.mesh, self.T_world_obj_rest)


class SimTruth:
    """The simulator's ground truth, for the metrics: the true object (``mesh``) and how wrong the loop's
    pose estimates were. The model's frame is mapped into the mesh's by its first fused frame's known
    error (``nbvjax.sim.truth``), and by nothing fitted afterwards."""

    def __init__(self, rig: SimRig):
        self._rig = rig
        self.mesh = rig.mesh
        self.view_directions: np.ndarray | None = None
        """The directions (mesh frame) the truth surface is seen from: eye-in-hand, those above the table
        (``nbvjax.metrics.above_table_directions`` at ``EYE_IN_HAND_MIN_ELEVATION``); None: all."""
        self.max_incidence: float | None = None
        """With ``view_directions``: the sensor's ``max_incidence`` (rad), beyond which no depth returns."""
        if rig.eye_in_hand:
            up = np.linalg.inv(rig.T_world_obj_rest)[:3, :3] @ np.array([0.0, 0.0, 1.0])
            self.view_directions = above_table_directions(up, EYE_IN_HAND_MIN_ELEVATION)
            self.max_incidence = float(rig.sensor.max_incidence)

    def model_to_mesh(self, first_frame: tuple[int, np.ndarray] | None) -> np.ndarray:
        """T_mesh_model of a model whose first fused frame was ``(id, T_obj_cam estimate)`` (identity:
        None, or an estimate within float32 rounding of the truth)."""
        return np.eye(4) if first_frame is None else self._rig.frames.model_to_mesh(*first_frame)

    def _in_mesh_frame(self, mesh: ConfidenceMesh, first_frame) -> ConfidenceMesh:
        T = self.model_to_mesh(first_frame)
        return mesh if np.array_equal(T, np.eye(4)) else mesh.transformed(T)

    def _measure(self, metric, mesh: ConfidenceMesh, voxel_size: float, n_samples: int, first_frame):
        """``metric`` (``coverage`` or ``evaluate``) of ``mesh`` mapped into the truth's frame, on the truth
        surface seen from ``view_directions`` within ``max_incidence``."""
        return metric(
            self.mesh,
            self._in_mesh_frame(mesh, first_frame),
            voxel_size,
            n_samples=n_samples,
            view_directions=self.view_directions,
            max_incidence=self.max_incidence,
        )

    def coverage(self, mesh: ConfidenceMesh, voxel_size: float, n_samples: int, first_frame=None) -> float:
        """``nbvjax.metrics.coverage`` of the model ``mesh`` (mapped into the true object's frame by the
        first fused frame's known error) against the true object (its surface seen from
        ``view_directions`` within ``max_incidence``)."""
        return self._measure(coverage, mesh, voxel_size, n_samples, first_frame)

    def evaluate(self, mesh: ConfidenceMesh, voxel_size: float, n_samples: int, first_frame=None) -> dict:
        """``nbvjax.metrics.evaluate`` of the model ``mesh`` (mapped as in :meth:`coverage`)."""
        return self._measure(evaluate, mesh, voxel_size, n_samples, first_frame)

    def pose_errors(self, frame_ids, T_obj_cams, first_frame, T_obj_hands=None) -> PoseErrors:
        """Errors of the fused frames' estimated poses and, with ``T_obj_hands``, of the hand occluders as
        the loop placed them (``nbvjax.sim.truth``)."""
        center = np.asarray(self.mesh.bounds, np.float64).mean(axis=0)
        return self._rig.frames.errors(frame_ids, T_obj_cams, self.model_to_mesh(first_frame), center, T_obj_hands)

    def relative_pose_errors(self, frame_ids, T_obj_cams, first_frame) -> PoseErrors:
        """Errors of the motions between consecutive fused frames (``FrameTruthLog.relative_errors``) at the
        object's centre: how consistently the frames were placed, whatever the model frame's own error."""
        center = np.asarray(self.mesh.bounds, np.float64).mean(axis=0)
        return self._rig.frames.relative_errors(frame_ids, T_obj_cams, self.model_to_mesh(first_frame), center)

    @property
    def frames_rendered(self) -> int:
        """How many frames the rig has rendered (their ids are 0 .. frames_rendered - 1)."""
        return len(self._rig.frames)

    def object_pixels(self, frame_ids) -> np.ndarray:
        """(N,) int: how many valid depth pixels of frames ``frame_ids`` saw the object (-1: not counted)."""
        return np.asarray([self._rig.frames.object_pixels[int(i)] for i in np.asarray(frame_ids).reshape(-1)])


SimWorld = SimRig
"""The name the simulated rig had before the ``nbvjax.rig.Rig`` protocol (kept for old notebooks)."""
