"""The autonomous modeling loop (paper Sec. III-V): :class:`Scanner` advances a ``ScanState`` step by step.

One scan: look at the object on the table and take the initial grasp (Sec. V: table removal, PCA,
approach perpendicular to the principal axis), lift it, then repeat Alg. 1 (``select_view``): move along
the joint-space path to the chosen view, rendering and fusing frames all along the way, until no view
reaches ``t_q`` (or a view budget); put the object back where it was taken, plan candidate grasps on the
partial model and score every grasp's hand model with Alg. 1 at once (``select_grasp``); take the best
grasp that reaches ``t_q`` and repeat, until none does or the grasp limit is reached.

Completion (``ScanConfig.t_q_final_per_area``, a departure from the paper): ``t_q`` is an absolute amount
of information (eq. 9 sums nats times m^2 of surface), so a never-seen patch smaller than about
t_q / 3.6 m^-2 ~ 14 cm^2 never justifies a view; on a small object that is several per cent of its
surface. The paper's t_q still ends each grasp's imaging and decides whether a re-grasp is worth it as
one more round; the last grasp (the grasp limit, or the best re-grasp worth less than t_q) is imaged, and
that last re-grasp is made at all, down to the completion threshold t_c = min(t_q, t_q_final_per_area x
model area), which scales with the object. ``t_q_final_per_area=None`` is the paper's loop exactly.

Eye-in-hand (a robot whose camera rides on the arm, ``RobotSpec.eye_in_hand``): the object stands on the
table and is never grasped. The same first looks size the volume and fix the object frame; then Alg. 1
with the same eq. (9) and IK cost chooses each view among cameras above the table
(``nbvjax.views.above_table_view_directions``), IK placing the camera's link instead of the hand, until
no view reaches the completion threshold (or the view budget). The table's measurements only carve, except
the object's own bottom band inside each frame's footprint of it (``nbvjax.scan.table_band``), and the space
below the table top is empty (``nbvjax.scan.model.under_tables``). Tracking is not available there yet.

The pieces: a ``Rig`` (``nbvjax.rig``: the robot the loop drives; ``nbvjax.sim.SimRig`` in simulation,
whose ground truth reaches only the metrics), ``ScanPlanner`` (the planning calls), ``nbvjax.scan.model``
(the volume and fusion), ``ScanState`` and its records (the bookkeeping); the Scanner decides, step by
step, what to do with them. It never reads ground truth: what it knows of the object is what the rig's
frames show.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np

from nbvjax._checks import require
from nbvjax.grasps.perception import object_points
from nbvjax.planner import ViewSelection
from nbvjax.rig.protocol import Frames, Rig
from nbvjax.robots import RobotSpec
from nbvjax.scan.alignment import GraspAlignment, align_grasps
from nbvjax.scan.clock import Clock
from nbvjax.scan.config import ScanConfig
from nbvjax.scan.grasp_steps import (
    APPROACH_OVERTRAVEL,
    APPROACH_STANDOFF,
    INITIAL_GRASP_TRIES,
    MAX_BACKOFF,
    GraspSteps,
)
from nbvjax.scan.kept_frames import KeptMove
from nbvjax.scan.looks import TABLETOP
from nbvjax.scan.model import (
    ModelFigures,
    believed_object_poses,
    box_window,
    follow_object,
    fuse_frames,
    held_hand,
    model_figures,
    under_table,
)
from nbvjax.scan.planning import ScanPlanner
from nbvjax.scan.records import ViewCandidates, ViewRecord
from nbvjax.scan.robot_links import scan_robot
from nbvjax.scan.state import ScanError, ScanState
from nbvjax.scan.tracked import fuse_tracked, tracking_rate
from nbvjax.sensor import DepthSensor
from nbvjax.sim.rig import RobotRig
from nbvjax.sim.scene import Table
from nbvjax.sim.world import SimRig, object_name
from nbvjax.surface import ConfidenceMesh, extract_mesh
from nbvjax.volume import grow, mark_empty

__all__ = [
    "APPROACH_OVERTRAVEL",
    "APPROACH_STANDOFF",
    "INITIAL_GRASP_TRIES",
    "MAX_BACKOFF",
    "FusedMove",
    "Scanner",
    "simulated_rig",
]


class FusedMove(NamedTuple):
    """One move's frames (``capture``, what the rig returned), the ids and estimated T_obj_cam
    (N, 4, 4) of those fused, how many the registration ``rejected`` and how many were fused at their
    (corrected) kinematic pose, ``unregistered`` (all of them without tracking)."""

    capture: Frames
    frame_ids: np.ndarray
    frame_poses: np.ndarray
    frame_hand_poses: np.ndarray
    rejected: int
    unregistered: int


def simulated_rig(
    obj,
    config: ScanConfig,
    *,
    bodies: RobotRig | None = None,
    sensor: DepthSensor | None = None,
    table: Table | None = None,
    robot: RobotSpec | None = None,
) -> SimRig:
    """The ``nbvjax.sim.SimRig`` a simulated scan of ``obj`` with ``config`` drives: the object where
    ``config`` puts it, its realism, seed and sensor noise; ``robot`` the robot's spec (None: the WAM).
    ``table`` None: ``Table()`` beside the robot, or for an eye-in-hand robot the same table centred under
    the object (the arm stands at its edge), so that the table fills the looks from above."""
    require(robot is None or isinstance(robot, RobotSpec), f"robot must be a RobotSpec or None, got {robot!r}")
    if table is None:
        eye_in_hand = robot is not None and robot.eye_in_hand
        x, y = config.object_xy
        table = Table(center_xy=(float(x), float(y))) if eye_in_hand else Table()
    return SimRig(
        obj,
        object_xy=config.object_xy,
        object_yaw=config.object_yaw,
        object_pose=config.object_pose,
        rig=bodies,
        sensor=sensor,
        table=table,
        realism=config.realism,
        seed=config.seed,
        noise=config.noise,
        spec=robot,
    )


class Scanner(GraspSteps):
    """One scan of one object: the rig it drives (``rig``, an ``nbvjax.rig.Rig``), the planning calls
    (``planner``); advances a :class:`ScanState`.

    ``Scanner(obj, config)`` scans in simulation: ``obj`` (a procedural name, mesh path or Trimesh; object
    frame z up, base at z = 0) stands on the table of an ``nbvjax.sim.SimRig`` built from ``config``
    (``bodies``: the simulated robot's ``RobotRig``, default the WAM; ``robot``: the robot's ``RobotSpec``,
    e.g. ``RobotSpec.load(bundled_spec_path("panda"))``, default the WAM; the object stands at
    ``config.object_xy``, which the spec's ``object_xy`` does not change). ``Scanner.on_rig(rig, config)``
    drives any other rig (a recording, a real robot). ``name``: what the records call the object (default
    ``object_name(obj)``). Raises ValueError for an unreadable or empty mesh or an object the hand cannot
    hold.
    """

    def __init__(
        self,
        obj=None,
        config: ScanConfig = ScanConfig(),
        *,
        bodies: RobotRig | None = None,
        sensor: DepthSensor | None = None,
        table: Table | None = None,
        progress=None,
        name: str | None = None,
        rig: Rig | None = None,
        robot: RobotSpec | None = None,
    ):
        require(isinstance(config, ScanConfig), f"config must be a ScanConfig, got {type(config).__name__}")
        require(
            name is None or (isinstance(name, str) and name.strip() != ""),
            f"name must be a non-empty str, got {name!r}",
        )
        require((obj is None) != (rig is None), "give either obj (a simulated scan) or rig (any Rig), not both")
        self.config = config
        if rig is None:
            rig = simulated_rig(obj, config, bodies=bodies, sensor=sensor, table=table, robot=robot)
        require(isinstance(rig, Rig), f"rig must implement nbvjax.rig.Rig, got {type(rig).__name__}")
        self.rig = rig
        self.truth = getattr(rig, "truth", None)
        """The rig's ground truth (``SimRig.truth``) for the metrics, or None (a real or recorded rig)."""
        self._rig_state_of: int | None = None  # id of the ScanState whose rig state the rig holds
        self.object_name = (object_name(obj) if obj is not None else "object") if name is None else name
        self.object_spec = str(obj) if isinstance(obj, (str, Path)) else None
        self.parts = scan_robot(rig)
        """The robot's grasp frame, hand, camera and links the scan uses (``nbvjax.scan.robot_links``)."""
        self.eye_in_hand = self.parts.eye_in_hand
        """The camera rides on the arm: the object stands on the table, never grasped (module docstring)."""
        if self.eye_in_hand and config.tracking:
            raise ValueError(
                "config.tracking: tracking is not available for an eye-in-hand camera yet (the object is never "
                "held); scan with tracking=False (CLI: --no-tracking)"
            )
        self.planner = ScanPlanner(config, rig.sensor, rig.robot, table_z=rig.table_z, parts=self.parts)
        camera_only = set(rig.robot.chain_joints(self.planner.plan_config.camera_link)) - set(
            rig.robot.chain_joints(self.parts.hand_link)
        )
        self.camera_joints = [k for k, j in enumerate(rig.robot.joint_names) if j in camera_only]
        self.last_mesh: ConfidenceMesh | None = None  # the model after the last view (until written)
        self.progress = progress

    @classmethod
    def on_rig(cls, rig: Rig, config: ScanConfig = ScanConfig(), *, name: str = "object", progress=None) -> Scanner:
        """A scan driving ``rig`` (any ``nbvjax.rig.Rig``: a ``ReplayRig``, a real robot's adapter)."""
        return cls(None, config, rig=rig, name=name, progress=progress)

    # the rig's parts, as the scan has always shown them
    @property
    def world(self) -> Rig:
        """The rig (the name it had when only the simulator existed)."""
        return self.rig

    @property
    def mesh(self):
        """The true object (Trimesh, object frame): simulation only."""
        if self.truth is None:
            raise AttributeError("this rig has no ground truth (not a simulation): no true mesh")
        return self.truth.mesh

    @property
    def table(self) -> Table:
        return getattr(self.rig, "table", Table(top_z=self.rig.table_z))

    @property
    def directions(self) -> np.ndarray:
        """(n_directions, 3) candidate view directions."""
        return self.planner.directions

    # --- state ----------------------------------------------------------------------------------------
    def new_state(self) -> ScanState:
        return ScanState(self.config, self.object_name, self.object_spec, q=np.asarray(self.rig.q_home).tolist())

    def step(self, state: ScanState) -> ScanState:
        """Advance by one step: the initial grasp, one view, or one re-grasp."""
        require(state.config == self.config, "the state was made with another ScanConfig")
        self._sync_rig(state)
        if state.phase == "start" and self.eye_in_hand:
            self._look_on_table(state)
        elif state.phase == "start":
            self._initial_grasp(state)
        elif state.phase == "views":
            self._view(state)
        elif state.phase == "regrasp":
            self._regrasp(state)
        state.sim_state = self.rig.checkpoint()
        self._rig_state_of = id(state)
        return state

    def _sync_rig(self, state: ScanState) -> None:
        """Give the rig back its own state when ``state`` was saved and resumed (or is another scan's). A
        state saved before the rig kept its sensor-noise stream hands over the stream it kept itself."""
        if self._rig_state_of == id(state):
            return
        rig_state = state.sim_state
        if rig_state is not None and "rng" not in rig_state and state.rng_state is not None:
            rig_state = {**rig_state, "rng": state.rng_state}
        self.rig.restore(rig_state)
        self._rig_state_of = id(state)

    def run(self, state: ScanState | None = None, *, on_step: Callable[[ScanState], None] | None = None) -> ScanState:
        """Step until done; ``on_step(state)`` after every step (e.g. to save a checkpoint)."""
        state = self.new_state() if state is None else state
        while not state.done:
            start = time.perf_counter()
            self.step(state)
            state.seconds += time.perf_counter() - start
            if on_step is not None:
                on_step(state)
        return state

    # --- the scan's own planning and motion (public: benchmarks and notebooks call them) ----------------
    def plan_view(self, state: ScanState, *, gain=None, timings: dict | None = None) -> ViewSelection:
        """Alg. 1 for the current grasp of ``state`` (a ``ViewSelection``; the state is not changed): every
        candidate direction not within t_theta of this grasp's views, with the threshold
        ``view_threshold(state)``. ``gain``: a strategy of ``GAINS`` or a gain function (default: the
        configured one). Seconds spent are added to ``timings`` ("planning", "ik") when given."""
        return self.planner.view(
            state, self.view_threshold(state), self.believed_joints(state), gain=gain, timings=timings
        )

    def fuse_motion(self, state: ScanState, q_to, q_from=None) -> tuple[int, float]:
        """Move the held object from ``q_from`` (default ``state.q``) to ``q_to`` (full joints, rad),
        rendering and fusing frames along the way, each at its tracked pose (``ScanConfig.tracking``) or at
        the kinematic one. Updates ``state.volume``, its noise stream, timings and, with tracking, the object
        in the hand as tracked; not ``state.q``. Returns (frames rendered, trajectory seconds)."""
        move = self.fuse_move(state, q_to, q_from)
        return len(move.capture.times), float(move.capture.times[-1])

    @staticmethod
    def _fix_model_frame(state: ScanState, frame_id: int, T_obj_cam) -> None:
        """The scan's first fused frame ``frame_id``, at ``T_obj_cam``, fixes the model's frame: the state
        records it (the metrics map the model into the truth's frame by that frame's known error)."""
        state.first_frame = [frame_id, np.asarray(T_obj_cam, np.float64).tolist()]

    def fuse_move(self, state: ScanState, q_to, q_from=None) -> FusedMove:
        """:meth:`fuse_motion`, returning the move's frames and what tracking made of them."""
        self._sync_rig(state)  # a copy of a state (a trial move) renders from its own noise stream
        clock = Clock(state.timings)
        q_from = state.joints() if q_from is None else np.asarray(q_from, np.float64)
        with clock("rendering"):
            rate = self.config.rate_hz
            if self.config.tracking:
                rate = tracking_rate(self.robot, q_from, q_to, rate, self.config.tracking_joint_step)
            cap = self.rig.observe(q_from, q_to, rate)
        ids = np.asarray(cap.frame_ids, np.int64)
        empty_model = state.first_frame is None
        if not self.config.tracking:
            if self.eye_in_hand:  # the object stands still where the looks put it
                T_obj_cams = np.linalg.inv(state.rest_pose()) @ np.asarray(cap.T_world_cams, np.float64)
            else:
                T_obj_cams = believed_object_poses(cap, state.hand_from_object())
            with clock("integration"):
                state.volume = fuse_frames(
                    state.fused(),
                    cap,
                    T_obj_cams,
                    self.sensor,
                    self.robot,
                    self.config.thin_walls,
                    self.parts.fusion_links,
                    self.rig.table_z,  # held above it or standing on it, the object is not the table
                    standing=self.eye_in_hand,
                )
            if empty_model:
                self._fix_model_frame(state, int(ids[0]), T_obj_cams[0])
            T_obj_hands = T_obj_cams @ np.linalg.inv(cap.T_world_cams) @ cap.T_world_hands
            return FusedMove(cap, ids, T_obj_cams, T_obj_hands, 0, len(ids))
        move = fuse_tracked(
            state.fused(),
            cap,
            self.sensor,
            self.robot,
            self.config.thin_walls,
            registration_volume=state.registration_volume,
            calibration=state.calibration(),
            empty_model=empty_model,
            anchored=state.tracking_anchored,
            wide=state.register_wide,
            seed=self.config.seed * 1009 + len(state.views),
            timings=state.timings,
            links=self.parts.fusion_links,
            table_z=self.rig.table_z,
        )
        state.volume, state.tracking_anchored = move.volume, move.anchored
        state.registration_volume = move.registration_volume
        # After a grasp, the wide basin is kept for the next moves' first frames until one of the grasp's
        # frames registers: the slip is unknown until then, and a narrow registration cannot find it.
        state.register_wide = state.register_wide and not bool(move.registered.any())
        if empty_model:
            self._fix_model_frame(state, int(ids[0]), move.T_obj_cams[0])
        if self.config.align_grasps and move.fused.any():  # kept for nbvjax.scan.alignment at the end
            f = move.fused
            state.kept_moves.append(
                KeptMove.of(
                    len(state.grasps) - 1,
                    ids[f],
                    cap.depths[f],
                    move.T_obj_cams[f],
                    move.joints[f],
                    move.T_obj_worlds[f],
                )
            )
        state.arm_calibration = move.calibration.to_json()
        state.T_hand_obj = move.calibration.hand_from_object().tolist()
        return FusedMove(
            cap,
            ids[move.fused],
            move.T_obj_cams[move.fused],
            move.T_obj_hands[move.fused],
            int((~move.fused).sum()),
            int(move.dead_reckoned.sum()),
        )

    def align_grasps(self, state: ScanState) -> GraspAlignment | None:
        """Once a tracked scan is over: align each grasp's fused surface to the others' and fuse the model
        again at the corrected poses (``nbvjax.scan.alignment``, with ``ScanConfig.align_grasps``). Updates
        ``state``: its volumes, the views' frame poses and hand poses (moved with their grasp) and
        ``grasp_alignment`` (which marks it done: a second call does nothing). Seconds go to "tracking".
        Returns None where there is nothing to do (no kept frames, or aligned already) or where some fused frame
        was not kept (a state saved before scans kept them, resumed): ``grasp_alignment`` then says so."""
        if not state.kept_moves or state.grasp_alignment is not None:
            return None
        kept = {int(i) for m in state.kept_moves for i in m.frame_ids}
        missing = sorted(set(state.fused_frames()[0].tolist()) - kept)
        if missing:  # a state saved before the scan kept its frames, resumed
            state.grasp_alignment = [
                {"skipped": f"{len(missing)} fused frames were not kept (from frame {missing[0]})"}
            ]
            return None
        with Clock(state.timings)("tracking"):
            result = align_grasps(
                state.fused(),
                state.kept_moves,
                self.sensor,
                self.robot,
                self.parts.fusion_links,
                self.rig.table_z,
                self.config.thin_walls,
                registration=state.registration_volume is not None,
                seed=self.config.seed,
            )
        state.grasp_alignment = result.to_json()
        if result.volume is not None:
            state.volume = result.volume
            state.registration_volume = result.registration_volume
            state.views = [v.moved(result.motions[v.grasp]) for v in state.views]
        return result

    # --- step: one view ---------------------------------------------------------------------------------
    def _choose(self, state: ScanState, sel: ViewSelection) -> int:
        """Index of the direction to take (-1: this grasp is done)."""
        table = sel.table
        eligible = np.asarray(table.allowed) & np.asarray(table.reachable)
        if not eligible.any():
            return -1
        volume = state.fused()
        if not state.grasp_views() and not bool(np.asarray(volume.observed).any() | np.asarray(volume.empty).any()):
            # Nothing seen yet: every view is equally informative; take the cheapest (Alg. 1's cost term).
            return int(np.argmin(np.where(eligible, np.asarray(table.motion_cost), np.inf)))
        if not self.config.uses_t_q:  # no t_q on this gain's scale: take the best while it sees anything
            index = int(sel.index)
            return index if index >= 0 and float(np.asarray(table.quality)[index]) > 0 else -1
        return int(sel.index) if bool(sel.found) else -1

    def _look_on_table(self, state: ScanState) -> None:
        """Eye-in-hand: the first looks (``nbvjax.scan.looks``) find the object on the table; the object
        points of both give the object frame and the volume, the space below the table top marked empty."""
        depth, T_world_cam, first_points = self._look_at_table(state)
        second = object_points(depth, T_world_cam, self.sensor, None, TABLETOP, np.random.default_rng(self.config.seed))
        T_world_obj = self._start_model(state, np.concatenate([first_points, second.points]))
        state.T_world_obj_rest = np.asarray(T_world_obj, np.float64).tolist()
        state.volume = mark_empty(state.fused(), under_table(np.linalg.inv(T_world_obj), self.rig.table_z))
        state.phase = "views"

    def _view(self, state: ScanState) -> None:
        cfg = self.config
        if len(state.views) >= cfg.max_views:
            return state.finish(f"view limit ({cfg.max_views}) reached")
        if not self.eye_in_hand and len(state.grasp_views()) >= cfg.max_views_per_grasp:
            state.phase = "regrasp"
            return None
        threshold = self.view_threshold(state)
        sel = self.plan_view(state, timings=state.timings)
        index = self._choose(state, sel)
        if index >= 0:
            return self._take_view(state, sel, index, threshold)
        if not state.views:
            where = "above the table" if self.eye_in_hand else "with this grasp"
            state.finish(f"no feasible view: no candidate camera pose is reachable {where}", failed=True)
            raise ScanError(state.stop_reason)
        if self.eye_in_hand:  # no re-grasp to hand the rest to: the scan ends at the completion threshold
            return self._finish_on_table(state, threshold)
        if not state.grasp_views():  # a re-grasp whose views, from the lifted pose, all fall below the threshold
            state.update_grasp(no_view=True)
        state.phase = "regrasp"

    def _finish_on_table(self, state: ScanState, threshold: float) -> None:
        """Eye-in-hand: no view reaches ``threshold`` (the completion threshold, ``view_threshold``)."""
        if not self.config.uses_t_q:
            return state.finish("no view sees anything new")
        state.finish(f"no view reaches the completion threshold t_c = {threshold:.2e}: the model is complete")

    def _take_view(self, state: ScanState, sel: ViewSelection, index: int, threshold: float) -> None:
        """Move to candidate ``index`` fusing frames, record the view and the model after it. The candidate's
        joints were planned at the joints the robot believes in (:meth:`believed_joints`); the rig is
        commanded the readings that put the arm there (:meth:`_commanded`: with tracking, less the
        estimated offsets, which would otherwise move the view about 1.5 cm at the hand on the realistic
        rig)."""
        table, cfg = sel.table, self.config
        q_to = self._commanded(state, np.asarray(table.q[index], np.float64))
        move = self.fuse_move(state, q_to)
        state.q = q_to.tolist()
        figures, coverage, errors = self._evaluate_model(state, move, np.asarray(table.T_obj_cam[index]))
        record = ViewRecord(
            index=len(state.views),
            grasp=len(state.grasps) - 1,
            direction=np.asarray(table.directions[index]),
            T_obj_cam=np.asarray(table.T_obj_cam[index]),
            T_world_cam=np.asarray(move.capture.T_world_cams[-1], np.float64),
            q=q_to,
            quality=float(np.asarray(table.quality)[index]),
            t_q=threshold,
            cost=float(table.motion_cost[index]),
            score=float(table.score[index]),
            trajectory_time=float(move.capture.times[-1]),
            frames=len(move.capture.times),
            candidates=ViewCandidates.from_table(table, index),
            mean_entropy=figures.mean_entropy,
            hole_fraction=figures.hole_fraction,
            model_area=figures.model_area,
            coverage=coverage,
            timings={k: float(v) for k, v in state.timings.items()},
            frames_rejected=move.rejected,
            frames_unregistered=move.unregistered,
            frame_ids=move.frame_ids,
            frame_poses=move.frame_poses,
            frame_hand_poses=move.frame_hand_poses,
            pose_error_mm=errors.get("pose_error_mm"),
            pose_error_deg=errors.get("pose_error_deg"),
            hand_error_mm=errors.get("hand_error_mm"),
            view_error_mm=errors.get("view_error_mm"),
            view_error_deg=errors.get("view_error_deg"),
        )
        state.views.append(record)
        if self.last_mesh is not None:
            self._follow_object(state, self.last_mesh)
        if cfg.stop_coverage is not None and coverage is not None and coverage >= cfg.stop_coverage:
            state.finish(f"coverage {coverage:.3f} reached the target {cfg.stop_coverage}")

    def _follow_object(self, state: ScanState, mesh: ConfidenceMesh) -> None:
        """Grow the volume where the object's observed surface (``mesh``, the model after the last view)
        reaches its faces (``ScanConfig.grow_volume``, ``nbvjax.scan.model.follow_object``); where a face
        has no room left the scan is clipped."""
        cfg = self.config
        if not cfg.grow_volume:
            return
        parts = self.parts
        hand = None
        if not self.eye_in_hand:
            hand = held_hand(
                self.robot, self.believed_joints(state), state.hand_from_object(), parts.hand_link, parts.occluder_links
            )
        with Clock(state.timings)("evaluation"):
            growth = follow_object(state.fused(), mesh, cfg.max_volume_side, hand=hand)
        state.clipped = state.clipped or growth.clipped
        if growth.volume is None:
            return
        state.volume = growth.volume
        if state.registration_volume is not None:
            state.registration_volume = grow(state.registration_volume, growth.below, growth.above)
        state.window = box_window(growth.volume, min(cfg.ranges), self.sensor, cfg.stride)
        state.volume_growth.append(growth.record(view=len(state.views) - 1))

    def _evaluate_model(
        self, state: ScanState, move: FusedMove, T_obj_cam_planned: np.ndarray
    ) -> tuple[ModelFigures, float | None, dict]:
        """The model's figures and, with ``evaluate_views``, its coverage, the errors of the move's fused
        poses and of the view as planned (``T_obj_cam_planned`` against the move's last frame) against the
        truth (the metrics' channel); its mesh is kept as ``last_mesh``."""
        cfg = self.config
        with Clock(state.timings)("evaluation"):
            volume = state.fused()
            mesh = self.last_mesh = extract_mesh(volume)
            figures = model_figures(mesh)
            coverage, errors = None, {}
            if cfg.evaluate_views and self.truth is not None:
                first = state.first_fused_frame()
                coverage = self.truth.coverage(mesh, float(volume.voxel_size), cfg.n_eval_samples, first)
                errors = self.truth.pose_errors(
                    move.frame_ids, move.frame_poses, first, move.frame_hand_poses
                ).summary()
                last = np.asarray(move.capture.frame_ids, np.int64)[-1:]
                view = self.truth.pose_errors(last, T_obj_cam_planned[None], first).summary()
                errors.update(view_error_mm=view["pose_error_mm"], view_error_deg=view["pose_error_deg"])
        return figures, coverage, errors
