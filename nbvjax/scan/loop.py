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

The pieces: ``SimWorld`` (the simulator and the ground truth), ``ScanPlanner`` (the planning calls),
``nbvjax.scan.model`` (the volume and fusion), ``ScanState`` and its records (the bookkeeping); the
Scanner decides, step by step, what to do with them.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from nbvjax._checks import require
from nbvjax.grasps import Grasp
from nbvjax.kinematics import link_poses, set_joints
from nbvjax.planner import GraspSelection, ViewSelection
from nbvjax.robots import HAND_FINGER_JOINTS
from nbvjax.scan.clock import Clock
from nbvjax.scan.config import SEES_ANYTHING, ScanConfig
from nbvjax.scan.looks import first_look, near
from nbvjax.scan.model import (
    ModelFigures,
    box_window,
    follow_object,
    fuse_capture,
    held_hand,
    initial_volume,
    model_figures,
)
from nbvjax.scan.planning import ScanPlanner
from nbvjax.scan.records import GraspCandidate, GraspRecord, ViewCandidates, ViewRecord
from nbvjax.scan.state import ScanError, ScanState
from nbvjax.scan.tracked import fuse_tracked, tracking_rate
from nbvjax.scan.world import SimWorld, object_name
from nbvjax.sensor import DepthSensor
from nbvjax.sim.rig import RobotRig
from nbvjax.sim.scene import Table
from nbvjax.sim.trajectory import Capture
from nbvjax.surface import ConfidenceMesh, extract_mesh
from nbvjax.tracking.articulated import add_grasp, corrected_joints, new_calibration

__all__ = ["FusedMove", "Scanner"]


class FusedMove(NamedTuple):
    """One move's frames (``capture``, what the robot knows of them), the ids and estimated T_obj_cam
    (N, 4, 4) of those fused, how many the registration ``rejected`` and how many were fused at their
    (corrected) kinematic pose, ``unregistered`` (all of them without tracking)."""

    capture: Capture
    frame_ids: np.ndarray
    frame_poses: np.ndarray
    frame_hand_poses: np.ndarray
    rejected: int
    unregistered: int


class Scanner:
    """The simulated rig and the ground truth for one object (``world``), the planning calls
    (``planner``); advances a :class:`ScanState`.

    ``obj``: a procedural name, mesh path or Trimesh (object frame: z up, base at z = 0); ``name``: what the
    records call it (default ``object_name(obj)``). Raises ValueError for an unreadable or empty mesh or an
    object the hand cannot hold.
    """

    def __init__(
        self,
        obj,
        config: ScanConfig = ScanConfig(),
        *,
        rig: RobotRig | None = None,
        sensor: DepthSensor | None = None,
        table: Table = Table(),
        progress=None,
        name: str | None = None,
    ):
        require(isinstance(config, ScanConfig), f"config must be a ScanConfig, got {type(config).__name__}")
        self.config = config
        self.world = SimWorld(
            obj,
            object_xy=config.object_xy,
            object_yaw=config.object_yaw,
            rig=rig,
            sensor=sensor,
            table=table,
            realism=config.realism,
            seed=config.seed,
        )
        self._world_state_of: int | None = None  # id of the ScanState whose simulator state the world holds
        require(
            name is None or (isinstance(name, str) and name.strip() != ""),
            f"name must be a non-empty str, got {name!r}",
        )
        self.object_name = object_name(obj) if name is None else name
        self.object_spec = str(obj) if isinstance(obj, (str, Path)) else None
        self.planner = ScanPlanner(config, self.world.sensor, self.world.robot, table_z=table.top_z)
        self.last_mesh: ConfidenceMesh | None = None  # the model after the last view (until written)
        self.progress = progress

    # the world's parts, as the scan has always shown them
    @property
    def mesh(self):
        """The true object (Trimesh, object frame)."""
        return self.world.mesh

    @property
    def rig(self) -> RobotRig:
        return self.world.rig

    @property
    def robot(self):
        return self.world.robot

    @property
    def sensor(self) -> DepthSensor:
        return self.world.sensor

    @property
    def table(self) -> Table:
        return self.world.table

    @property
    def directions(self) -> np.ndarray:
        """(n_directions, 3) candidate view directions."""
        return self.planner.directions

    # --- state ----------------------------------------------------------------------------------------
    def new_state(self) -> ScanState:
        rng = np.random.default_rng(self.config.seed)
        return ScanState(
            self.config,
            self.object_name,
            self.object_spec,
            q=self.world.q_home.tolist(),
            rng_state=dict(rng.bit_generator.state),
        )

    def step(self, state: ScanState) -> ScanState:
        """Advance by one step: the initial grasp, one view, or one re-grasp."""
        require(state.config == self.config, "the state was made with another ScanConfig")
        self._sync_world(state)
        if state.phase == "start":
            self._initial_grasp(state)
        elif state.phase == "views":
            self._view(state)
        elif state.phase == "regrasp":
            self._regrasp(state)
        state.sim_state = self.world.to_json()
        self._world_state_of = id(state)
        return state

    def _sync_world(self, state: ScanState) -> None:
        """Give the simulator back its own state when ``state`` was saved and resumed (or is another scan's)."""
        if self._world_state_of == id(state):
            return
        self.world.restore(state.sim_state if state.sim_state is not None else self.world.initial_state)
        self._world_state_of = id(state)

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

    # --- thresholds -----------------------------------------------------------------------------------
    def completion_threshold(self, state: ScanState) -> float:
        """t_c = min(t_q, t_q_final_per_area x model area), the area of the model after the last view
        (t_q before any view, or with ``t_q_final_per_area=None``)."""
        cfg = self.config
        area = state.views[-1].model_area if state.views else None
        if cfg.t_q_final_per_area is None or area is None:
            return float(cfg.t_q)
        return float(min(cfg.t_q, cfg.t_q_final_per_area * area))

    def view_threshold(self, state: ScanState) -> float:
        """The quality a view of the current grasp must reach: t_c for the last grasp, else t_q."""
        final = bool(state.grasps and state.grasps[-1].final)
        return self.completion_threshold(state) if final else float(self.config.t_q)

    def _regrasp_threshold(self, state: ScanState) -> float:
        """Only eq. (9) is on t_q's scale; another strategy re-grasps, like it takes views, while it sees
        anything."""
        return self.completion_threshold(state) if self.config.uses_t_q else SEES_ANYTHING

    # --- the scan's own planning and motion (public: benchmarks and notebooks call them) ----------------
    def plan_view(self, state: ScanState, *, gain=None, timings: dict | None = None) -> ViewSelection:
        """Alg. 1 for the current grasp of ``state`` (a ``ViewSelection``; the state is not changed): every
        candidate direction not within t_theta of this grasp's views, with the threshold
        ``view_threshold(state)``. ``gain``: a strategy of ``GAINS`` or a gain function (default: the
        configured one). Seconds spent are added to ``timings`` ("planning", "ik") when given."""
        return self.planner.view(state, self.view_threshold(state), gain=gain, timings=timings)

    def fuse_motion(self, state: ScanState, q_to, q_from=None) -> tuple[int, float]:
        """Move the held object from ``q_from`` (default ``state.q``) to ``q_to`` (full joints, rad),
        rendering and fusing frames along the way, each at its tracked pose (``ScanConfig.tracking``) or at
        the kinematic one. Updates ``state.volume``, its noise stream, timings and, with tracking, the object
        in the hand as tracked; not ``state.q``. Returns (frames rendered, trajectory seconds)."""
        move = self.fuse_move(state, q_to, q_from)
        return len(move.capture.times), float(move.capture.times[-1])

    def _fix_model_frame(self, state: ScanState, frame_id: int, T_obj_cam) -> None:
        """The scan's first fused frame ``frame_id``, at ``T_obj_cam``, fixes the model's frame: the state
        records it and the simulator plans its grasps' landing in it."""
        state.first_frame = [frame_id, np.asarray(T_obj_cam, np.float64).tolist()]
        self.world.fix_model_frame(frame_id, T_obj_cam)

    def fuse_move(self, state: ScanState, q_to, q_from=None) -> FusedMove:
        """:meth:`fuse_motion`, returning the move's frames and what tracking made of them."""
        clock = Clock(state.timings)
        q_from = state.joints() if q_from is None else np.asarray(q_from, np.float64)
        rng = state.rng()
        with clock("rendering"):
            rate = self.config.rate_hz
            if self.config.tracking:
                rate = tracking_rate(self.robot, q_from, q_to, rate, self.config.tracking_joint_step)
            cap = self.world.move_held_object(
                q_from, q_to, state.hand_from_object(), rate_hz=rate, noise=self.config.noise, rng=rng
            )
        state.keep_rng(rng)
        ids = np.asarray(cap.frame_ids, np.int64)
        empty_model = state.first_frame is None
        if not self.config.tracking:
            with clock("integration"):
                state.volume = fuse_capture(state.fused(), cap, self.sensor, self.robot, self.config.thin_walls)
            T_obj_cams = np.asarray(cap.T_obj_cams, np.float64)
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
            calibration=state.calibration(),
            empty_model=empty_model,
            anchored=state.tracking_anchored,
            wide=state.register_wide,
            seed=self.config.seed * 1009 + len(state.views),
            timings=state.timings,
        )
        state.volume, state.tracking_anchored = move.volume, move.anchored
        # After a grasp, the wide basin is kept for the next moves' first frames until one of the grasp's
        # frames registers: the slip is unknown until then, and a narrow registration cannot find it.
        state.register_wide = state.register_wide and not bool(move.registered.any())
        if empty_model:
            self._fix_model_frame(state, int(ids[0]), move.T_obj_cams[0])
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

    def _lift(self, state: ScanState, q_grasp) -> np.ndarray:
        """Joints that raise the object ``lift_height`` off the table from ``q_grasp`` (``q_grasp`` itself
        where IK fails)."""
        q = self.planner.lift(q_grasp, state.timings)
        return np.asarray(q_grasp, np.float64) if q is None else self.world.with_home_camera(q)

    # --- step: the initial grasp ------------------------------------------------------------------------
    def _look_at_table(self, state: ScanState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The first looks (``nbvjax.scan.looks``): one where the object was put, one at what it showed.
        Returns the second look's depth and believed camera pose and the first look's object points
        (world). A first look that shows no object on the table ends the scan (ScanError)."""
        cfg, world = self.config, self.world
        rng = state.rng()
        with Clock(state.timings)("rendering"):
            try:
                seen = first_look(
                    lambda target: world.look_at(target, rng, cfg.noise),
                    self.sensor,
                    cfg.object_xy,
                    self.table.top_z,
                    cfg.seed,
                )
            except ValueError as error:
                state.keep_rng(rng)
                state.finish(f"no object seen where it was put, at {tuple(cfg.object_xy)}: {error}", failed=True)
                raise ScanError(state.stop_reason) from error
            depth, T_world_cam = world.look_at(seen.target, rng, cfg.noise)
        state.keep_rng(rng)
        return near(depth, T_world_cam, self.sensor, seen.target[:2]), T_world_cam, seen.points

    def _initial_grasp(self, state: ScanState) -> None:
        cfg, world = self.config, self.world
        # Look at the object on the table (the arm folded away) twice, plan the grasp on the second look.
        depth, T_world_cam, first_points = self._look_at_table(state)
        # The guarded approach and the closing fingers stop on the object itself (contact_sdf): a rig action.
        grasp = self.planner.initial_grasp(depth, T_world_cam, world.q_home, world.contact_sdf(), state.timings)
        if grasp.q_arm is None or not grasp.valid:
            state.finish("the initial grasp is not feasible (no reachable grasp with two finger contacts)", failed=True)
            raise ScanError(state.stop_reason)
        T_world_obj = world.rest_pose_estimate()  # the object frame the scan works in
        T_obj_world = np.linalg.inv(T_world_obj)
        seen = np.concatenate([first_points, np.asarray(grasp.points, np.float64)])  # both looks' object points
        state.volume, state.window = initial_volume(
            seen @ T_obj_world[:3, :3].T + T_obj_world[:3, 3],
            grid=cfg.grid,
            voxel_size=cfg.voxel_size,
            margin=cfg.margin,
            min_range=min(cfg.ranges),
            sensor=self.sensor,
            stride=cfg.stride,
        )
        T_hand_obj = np.linalg.inv(np.asarray(grasp.T_world_hand, np.float64)) @ T_world_obj
        world.take_initial_grasp(grasp.T_world_hand)
        state.T_hand_obj = T_hand_obj.tolist()
        if cfg.tracking:
            state.arm_calibration = new_calibration(self.robot, T_hand_obj).to_json()
        state.T_world_obj_rest = np.asarray(T_world_obj, np.float64).tolist()
        q_grasp = world.with_home_camera(grasp.q_arm)
        state.grasps.append(
            GraspRecord(
                index=0,
                T_hand_obj=T_hand_obj,
                T_obj_hand=np.linalg.inv(T_hand_obj),
                hand_q=np.asarray(grasp.hand_q, np.float64),
                T_world_obj_rest=T_world_obj,
                q_grasp=q_grasp,
                quality=None,
                score=None,
                first_view=len(state.views),
                candidates=(),
                mode=grasp.mode,
                final=cfg.max_grasps == 1,
            )
        )
        state.q = self._lift(state, q_grasp).tolist()
        state.phase = "views"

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

    def _view(self, state: ScanState) -> None:
        cfg = self.config
        if len(state.views) >= cfg.max_views:
            return state.finish(f"view limit ({cfg.max_views}) reached")
        if len(state.grasp_views()) >= cfg.max_views_per_grasp:
            state.phase = "regrasp"
            return None
        threshold = self.view_threshold(state)
        sel = self.plan_view(state, timings=state.timings)
        index = self._choose(state, sel)
        if index >= 0:
            return self._take_view(state, sel, index, threshold)
        if not state.views:
            state.finish("no feasible view: no candidate camera pose is reachable with this grasp", failed=True)
            raise ScanError(state.stop_reason)
        if not state.grasp_views():  # a re-grasp whose views, from the lifted pose, all fall below the threshold
            state.update_grasp(no_view=True)
        state.phase = "regrasp"

    def _take_view(self, state: ScanState, sel: ViewSelection, index: int, threshold: float) -> None:
        """Move to candidate ``index`` fusing frames, record the view and the model after it."""
        table, cfg = sel.table, self.config
        q_to = np.asarray(table.q[index], np.float64)
        move = self.fuse_move(state, q_to)
        state.q = q_to.tolist()
        figures, coverage, errors = self._evaluate_model(state, move)
        record = ViewRecord(
            index=len(state.views),
            grasp=len(state.grasps) - 1,
            direction=np.asarray(table.directions[index]),
            T_obj_cam=np.asarray(table.T_obj_cam[index]),
            T_world_cam=self.world.camera_pose(q_to),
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
        hand = held_hand(self.robot, state.joints(), state.hand_from_object())
        with Clock(state.timings)("evaluation"):
            growth = follow_object(state.fused(), mesh, cfg.max_volume_side, hand=hand)
        state.clipped = state.clipped or growth.clipped
        if growth.volume is None:
            return
        state.volume = growth.volume
        state.window = box_window(growth.volume, min(cfg.ranges), self.sensor, cfg.stride)
        state.volume_growth.append(growth.record(view=len(state.views) - 1))

    def _evaluate_model(self, state: ScanState, move: FusedMove) -> tuple[ModelFigures, float | None, dict]:
        """The model's figures and, with ``evaluate_views``, its coverage and the errors of the move's fused
        poses (against the truth: the metrics' channel); its mesh is kept as ``last_mesh``."""
        cfg = self.config
        with Clock(state.timings)("evaluation"):
            volume = state.fused()
            mesh = self.last_mesh = extract_mesh(volume)
            figures = model_figures(mesh)
            coverage, errors = None, {}
            if cfg.evaluate_views:
                first = state.first_fused_frame()
                coverage = self.world.coverage(mesh, float(volume.voxel_size), cfg.n_eval_samples, first)
                errors = self.world.pose_errors(
                    move.frame_ids, move.frame_poses, first, move.frame_hand_poses
                ).summary()
        return figures, coverage, errors

    # --- step: one re-grasp -----------------------------------------------------------------------------
    def _regrasp(self, state: ScanState) -> None:
        cfg = self.config
        if len(state.grasps) >= cfg.max_grasps:
            return state.finish(f"grasp limit ({cfg.max_grasps}) reached")
        # Put the object back where it was taken: the hand returns to the pose it grasped from.
        q_place = np.asarray(state.grasps[-1].q_grasp, np.float64)
        state.q = q_place.tolist()
        self._put_down(state, q_place)
        q_open = set_joints(self.robot, jnp.asarray(q_place, jnp.float32), HAND_FINGER_JOINTS, jnp.zeros(4))
        grasps = self.planner.regrasps(state, state.rest_pose(), np.asarray(q_open, np.float64), state.timings)
        if not grasps:
            if not self._image_current_grasp_to_completion(state):
                state.finish("no legal re-grasp on the partial model")
            return None
        q_grasps = self.world.with_home_camera(np.stack([np.asarray(g.q_arm, np.float64) for g in grasps]))
        T_obj_hands = np.stack([np.asarray(g.T_obj_hand, np.float64) for g in grasps])
        threshold = self._regrasp_threshold(state)
        choice = self.planner.score_regrasps(state, q_grasps, T_obj_hands, threshold, state.timings)
        quality, score = np.asarray(choice.quality, np.float64), np.asarray(choice.score, np.float64)
        candidates = tuple(GraspCandidate.from_grasp(g, quality[k], score[k]) for k, g in enumerate(grasps))
        if not bool(choice.found):
            return self._no_regrasp_worth_it(state, candidates, threshold)
        self._take_regrasp(state, grasps, q_grasps, choice, candidates, threshold)

    def _no_regrasp_worth_it(self, state: ScanState, candidates: tuple[GraspCandidate, ...], threshold: float) -> None:
        """No candidate re-grasp reaches ``threshold``: image the current grasp down to the completion
        threshold if it stopped above it, else the model is complete."""
        state.update_grasp(next_candidates=candidates)
        if self._image_current_grasp_to_completion(state):
            return
        if not self.config.uses_t_q:
            return state.finish("no candidate grasp sees anything new")
        state.finish(
            "no candidate grasp reaches t_q: the model is complete"
            if threshold >= self.config.t_q
            else f"no candidate grasp reaches the completion threshold t_c = {threshold:.2e}: the model is complete"
        )

    def _put_down(self, state: ScanState, q_place: np.ndarray) -> None:
        """Open the hand at ``q_place``. Where the robot believes the object now rests: with tracking, where
        the tracked grasp puts it with the hand at the corrected joints (the estimated offsets added);
        without, where it was taken from."""
        self.world.put_down(q_place)
        if self.config.tracking:
            q = corrected_joints(self.robot, state.calibration(), q_place)
            T_world_hand = np.asarray(
                link_poses(self.robot, jnp.asarray(q, jnp.float32), ("bhand_grasp",))[0], np.float64
            )
            state.T_world_obj_rest = (T_world_hand @ state.hand_from_object()).tolist()

    def _pick_up(self, state: ScanState, T_hand_obj) -> None:
        """Close the hand with the object at ``T_hand_obj`` (hand frame) where the robot believes it rests;
        the object's pose in the hand is then the planned one until tracking says otherwise."""
        T_hand_obj = np.asarray(T_hand_obj, np.float64)
        self.world.take_regrasp(T_hand_obj)
        state.T_hand_obj = T_hand_obj.tolist()
        state.register_wide = self.config.tracking
        if self.config.tracking:
            state.arm_calibration = add_grasp(state.calibration(), T_hand_obj).to_json()

    def _image_current_grasp_to_completion(self, state: ScanState) -> bool:
        """With no re-grasp to take, pick the object up again with the grasp it was just put down from and
        image it down to the completion threshold, if that grasp stopped at t_q above it (eq. (9) only).
        Returns whether it did."""
        current, cfg = state.grasps[-1], self.config
        if (
            not cfg.uses_t_q
            or current.final
            or current.no_view
            or self.completion_threshold(state) >= cfg.t_q
            or len(state.grasp_views()) >= cfg.max_views_per_grasp
            or len(state.views) >= cfg.max_views
        ):
            return False
        current = state.update_grasp(final=True, taken_again_at_view=len(state.views))
        self._pick_up(state, state.hand_from_object())
        state.q = self._lift(state, current.q_grasp).tolist()
        state.phase = "views"
        return True

    def _take_regrasp(
        self,
        state: ScanState,
        grasps: list[Grasp],
        q_grasps: np.ndarray,
        choice: GraspSelection,
        candidates: tuple[GraspCandidate, ...],
        threshold: float,
    ) -> None:
        """Execute the chosen re-grasp: the real fingers close on the true object (they may stop elsewhere
        than planned); record it and lift the object."""
        k = int(choice.index)
        g = grasps[k]
        quality, score = float(np.asarray(choice.quality)[k]), float(np.asarray(choice.score)[k])
        with Clock(state.timings)("grasping"):
            hand_q = self.world.close_fingers(q_grasps[k], g.T_obj_hand, spread=float(g.hand_q[0]))
        q_arm = jnp.asarray(q_grasps[k], jnp.float32)
        fingers = jnp.asarray(hand_q, jnp.float32)
        q_grasp = np.asarray(set_joints(self.robot, q_arm, HAND_FINGER_JOINTS, fingers), np.float64)
        T_obj_hand = np.asarray(g.T_obj_hand, np.float64)
        T_hand_obj = np.linalg.inv(T_obj_hand)
        self._pick_up(state, T_hand_obj)
        state.grasps.append(
            GraspRecord(
                index=len(state.grasps),
                T_hand_obj=T_hand_obj,
                T_obj_hand=T_obj_hand,
                hand_q=np.asarray(hand_q, np.float64),
                T_world_obj_rest=state.rest_pose(),
                q_grasp=q_grasp,
                quality=quality,
                score=score,
                first_view=len(state.views),
                candidates=candidates,
                chosen=k,
                mode="regrasp",
                threshold=threshold,
                final=len(state.grasps) + 1 >= self.config.max_grasps or quality < self.config.t_q,
            )
        )
        state.q = self._lift(state, q_grasp).tolist()
        state.phase = "views"
