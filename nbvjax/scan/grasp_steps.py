"""The grasp steps of the modeling loop (paper Sec. IV-V): :class:`GraspSteps`, the part of
``nbvjax.scan.Scanner`` that looks at the table, takes the initial grasp, puts the object down and
re-grasps it, all through the ``nbvjax.rig.Rig`` protocol.

The initial grasp is planned on the seen points alone (``ScanPlanner.initial_grasps``) and executed by
the rig with a guarded approach (``APPROACH_STANDOFF`` back, at most ``APPROACH_OVERTRAVEL`` past the plan):
the hand stops where it touches, wherever the unseen side of the object is. A grasp that does not hold
(fewer than two fingers touching) is released and the next plan tried (``INITIAL_GRASP_TRIES``). After a
grasp, the object's pose in the hand is what the hand's believed pose gives with the object where the
robot believes it rests; tracking corrects it from the frames. The completion thresholds live here too
(they decide whether a re-grasp is worth it). Frames: world = robot base; radians, metres.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from nbvjax.grasps import Grasp, InitialGrasp
from nbvjax.kinematics import link_poses
from nbvjax.planner import GraspSelection
from nbvjax.rig.protocol import GraspRequest, GraspResult, Rig
from nbvjax.scan.clock import Clock
from nbvjax.scan.config import SEES_ANYTHING, ScanConfig
from nbvjax.scan.looks import first_look, near, object_frame
from nbvjax.scan.model import initial_volume
from nbvjax.scan.planning import ScanPlanner
from nbvjax.scan.records import GraspCandidate, GraspRecord
from nbvjax.scan.relocation import relocate
from nbvjax.scan.state import ScanError, ScanState
from nbvjax.scan.tracked import model_field
from nbvjax.sensor import DepthSensor
from nbvjax.tracking.articulated import add_grasp, commanded_joints, corrected_joints, new_calibration

__all__ = [
    "APPROACH_OVERTRAVEL",
    "APPROACH_STANDOFF",
    "INITIAL_GRASP_TRIES",
    "MAX_BACKOFF",
    "REGRASP_TRIES",
    "GraspSteps",
]

APPROACH_STANDOFF = 0.2
"""m the hand starts back from the initial grasp's planned pose for its guarded approach (the pre-grasp
pose): the plan was made on the seen points, and the object's unseen near side may stand before them;
farther back than the open fingers reach beyond the palm (about 15 cm), so that the approach starts free."""
APPROACH_OVERTRAVEL = 0.15
"""m past the planned pose the guarded approach may go before it gives up touching: a plan made on one
view's points may stop the palm well short of the object (the proxy's fingers close on what was seen)."""
INITIAL_GRASP_TRIES = 3
"""Planned initial grasps the rig tries, best first, until one holds (two fingers touching the object)."""
REGRASP_TRIES = 5
"""Candidate re-grasps above the threshold the rig tries, best first, until one holds: a grasp planned on the
partial model closes its fingers on the model's hole-filled hull, and the object inside may be smaller."""
MAX_BACKOFF = 0.06
"""m the guarded approach backs off in 5 mm steps until the closed fingers clear the table."""


class GraspSteps:
    """The grasp steps and thresholds of a scan (a base of ``nbvjax.scan.Scanner``, which sets ``config``,
    ``rig``, ``planner``, the camera's own joints ``camera_joints`` and whether the camera rides on the arm,
    ``eye_in_hand``)."""

    config: ScanConfig
    rig: Rig
    planner: ScanPlanner
    camera_joints: list[int]
    eye_in_hand: bool

    @property
    def robot(self):
        return self.rig.robot

    @property
    def sensor(self) -> DepthSensor:
        return self.rig.sensor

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
        """The quality a view of the current grasp must reach: t_c for the last grasp (and for an eye-in-hand
        scan, which has no grasp), else t_q."""
        final = self.eye_in_hand or bool(state.grasps and state.grasps[-1].final)
        return self.completion_threshold(state) if final else float(self.config.t_q)

    def _regrasp_threshold(self, state: ScanState) -> float:
        """Only eq. (9) is on t_q's scale; another strategy re-grasps, like it takes views, while it sees
        anything."""
        return self.completion_threshold(state) if self.config.uses_t_q else SEES_ANYTHING

    def with_home_camera(self, q) -> np.ndarray:
        """A copy of joints ``q`` (dof,) or (n, dof) with the joints that move the camera and not the hand
        (a pan-tilt) at their home values (none for a camera on the wrist)."""
        q = np.array(q, np.float64)
        q[..., self.camera_joints] = np.asarray(self.rig.q_home, np.float64)[self.camera_joints]
        return q

    def _lift(self, state: ScanState, q_grasp) -> np.ndarray:
        """Joints that raise the object ``lift_height`` off the table from ``q_grasp`` (``q_grasp`` itself
        where IK fails)."""
        q = self.planner.lift(q_grasp, state.timings)
        q_lift = np.asarray(q_grasp, np.float64) if q is None else self.with_home_camera(q)
        self.rig.move(q_grasp, q_lift)
        return q_lift

    # --- step: the initial grasp ------------------------------------------------------------------------
    def _look_at_table(self, state: ScanState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The first looks (``nbvjax.scan.looks``): one where the object was put, one at what it showed.
        Returns the second look's depth and believed camera pose and the first look's object points
        (world). A first look that shows no object on the table ends the scan (ScanError)."""
        cfg, rig = self.config, self.rig

        def look(target):
            seen = rig.look_at(target)
            return seen.depth, seen.T_world_cam

        with Clock(state.timings)("rendering"):
            try:
                seen = first_look(look, self.sensor, cfg.object_xy, rig.table_z, cfg.seed)
            except ValueError as error:
                state.finish(f"no object seen where it was put, at {tuple(cfg.object_xy)}: {error}", failed=True)
                raise ScanError(state.stop_reason) from error
            depth, T_world_cam = look(seen.target)
        return near(depth, T_world_cam, self.sensor, seen.target[:2]), T_world_cam, seen.points

    def _execute_initial_grasp(self, state: ScanState, depth, T_world_cam) -> tuple[InitialGrasp, GraspResult]:
        """Plan the initial grasp on the look (``ScanPlanner.initial_grasps``: on the seen points alone) and
        have the rig execute it with a guarded approach, best plan first, until one holds (at most
        ``INITIAL_GRASP_TRIES``). Ends the scan (ScanError) when none does."""
        plans = self.planner.initial_grasps(depth, T_world_cam, self.rig.q_home, state.timings)
        tried = 0
        for plan in plans:
            if plan.q_arm is None or not plan.valid or tried >= INITIAL_GRASP_TRIES:
                continue
            tried += 1
            request = GraspRequest(
                q_arm=np.asarray(plan.q_arm, np.float64),
                spread=self.planner.parts.spread(plan.hand_q),
                approach=APPROACH_STANDOFF,
                overtravel=APPROACH_OVERTRAVEL,
                max_backoff=MAX_BACKOFF,
                mode=plan.mode,
            )
            with Clock(state.timings)("grasping"):
                result = self.rig.grasp(request)
            if result.holds:
                return plan, result
            state.grasps_not_held += 1
            self.rig.release()
        why = "no reachable grasp with two finger contacts" if tried == 0 else f"none of {tried} tried held"
        state.finish(f"the initial grasp is not feasible ({why})", failed=True)
        raise ScanError(state.stop_reason)

    def _start_model(self, state: ScanState, seen: np.ndarray) -> np.ndarray:
        """The object frame the scan works in (T_world_obj, from the looks' object points ``seen``, (N, 3)
        world) and the volume around those points in it (``state.volume``, ``state.window``)."""
        cfg = self.config
        T_world_obj = object_frame(seen, self.rig.table_z)
        T_obj_world = np.linalg.inv(T_world_obj)
        state.volume, state.window = initial_volume(
            seen @ T_obj_world[:3, :3].T + T_obj_world[:3, 3],
            grid=cfg.grid,
            voxel_size=cfg.voxel_size,
            margin=cfg.margin,
            min_range=min(cfg.ranges),
            sensor=self.sensor,
            stride=cfg.stride,
        )
        return T_world_obj

    def _initial_grasp(self, state: ScanState) -> None:
        cfg = self.config
        # Look at the object on the table (the arm folded away) twice, plan the grasp on the second look.
        depth, T_world_cam, first_points = self._look_at_table(state)
        plan, result = self._execute_initial_grasp(state, depth, T_world_cam)
        seen = np.concatenate([first_points, np.asarray(plan.points, np.float64)])  # both looks' object points
        T_world_obj = self._start_model(state, seen)
        if cfg.tracking and cfg.thin_walls:  # registration's model: the same frames without the thin-wall band
            state.registration_volume = state.volume
        T_hand_obj = np.linalg.inv(np.asarray(result.T_world_hand, np.float64)) @ T_world_obj
        state.T_hand_obj = T_hand_obj.tolist()
        if cfg.tracking:
            model = self.planner.parts.arm_error_model()
            state.arm_calibration = new_calibration(self.robot, T_hand_obj, model).to_json()
        state.T_world_obj_rest = np.asarray(T_world_obj, np.float64).tolist()
        q_grasp = self._grasp_joints(result)
        state.grasps.append(
            GraspRecord(
                index=0,
                T_hand_obj=T_hand_obj,
                T_obj_hand=np.linalg.inv(T_hand_obj),
                hand_q=np.asarray(result.hand_q, np.float64),
                T_world_obj_rest=T_world_obj,
                q_grasp=q_grasp,
                quality=None,
                score=None,
                first_view=len(state.views),
                candidates=(),
                mode=plan.mode,
                final=cfg.max_grasps == 1,
            )
        )
        state.q = self._lift(state, q_grasp).tolist()
        state.phase = "views"

    def _with_fingers(self, q, hand_q) -> np.ndarray:
        """Joints ``q`` with the hand's finger joints at ``hand_q`` (spread, proximal angles; a parallel
        hand's openings)."""
        return self.planner.parts.with_fingers(self.robot, q, hand_q)

    def _grasp_joints(self, result: GraspResult) -> np.ndarray:
        """The full joints of a grasp that held: the rig's arm readings, its fingers, the camera at home."""
        return self.with_home_camera(self._with_fingers(result.q_arm, result.hand_q))

    # --- step: one re-grasp -----------------------------------------------------------------------------
    def _regrasp(self, state: ScanState) -> None:
        cfg = self.config
        if len(state.grasps) >= cfg.max_grasps:
            return state.finish(f"grasp limit ({cfg.max_grasps}) reached")
        # Put the object back where it was taken: the hand returns to the pose it grasped from.
        q_place = np.asarray(state.grasps[-1].q_grasp, np.float64)
        self.rig.move(state.joints(), q_place)
        state.q = q_place.tolist()
        self._put_down(state, q_place)
        if cfg.tracking and cfg.relocate:
            self._relocate(state, q_place)
        q_open = self._with_fingers(q_place, self.planner.parts.open_fingers())
        grasps = self.planner.regrasps(state, state.rest_pose(), q_open, state.timings)
        if not grasps:
            if not self._image_current_grasp_to_completion(state):
                state.finish("no legal re-grasp on the partial model")
            return None
        q_grasps = self.with_home_camera(np.stack([np.asarray(g.q_arm, np.float64) for g in grasps]))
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

    def believed_joints(self, state: ScanState, q=None) -> np.ndarray:
        """The joints (rad) the robot believes it stands at with readings ``q`` (default ``state.q``, the
        readings last commanded): with tracking and an arm estimate, the readings plus the estimated offsets
        (``corrected_joints``); otherwise ``q`` itself. Planning (IK, the held object's and the hand's
        poses) is done at these joints, and its answers are commanded through :meth:`_commanded`."""
        q = state.joints() if q is None else np.asarray(q, np.float64)
        if self.config.tracking and state.arm_calibration is not None:
            return corrected_joints(self.robot, state.calibration(), q)
        return q

    def _believed_hand_pose(self, state: ScanState, q) -> np.ndarray:
        """T_world_hand (4, 4) the robot believes at joint readings ``q`` (forward kinematics of
        :meth:`believed_joints`)."""
        q = self.believed_joints(state, q)
        hand_link = self.planner.parts.hand_link
        return np.asarray(link_poses(self.robot, jnp.asarray(q, jnp.float32), (hand_link,))[0], np.float64)

    def _commanded(self, state: ScanState, q) -> np.ndarray:
        """The joint readings to command for the arm to stand at ``q`` (rad), planned by IK where the robot
        believes the object rests: with tracking, ``q`` less the estimated joint offsets (the resting pose
        was placed at the corrected joints, so a plan at nominal readings would miss it by the offsets'
        error at the hand, about 1.5 cm on the realistic rig); without, ``q`` itself."""
        if not self.config.tracking or state.arm_calibration is None:
            return np.asarray(q, np.float64)
        return commanded_joints(self.robot, state.calibration(), q)

    def _put_down(self, state: ScanState, q_place: np.ndarray) -> None:
        """Open the hand at ``q_place``. Where the robot believes the object now rests: with tracking, where
        the tracked grasp puts it with the hand at the corrected joints; without, where it was taken from."""
        self.rig.place(q_place)
        if self.config.tracking:
            state.T_world_obj_rest = (self._believed_hand_pose(state, q_place) @ state.hand_from_object()).tolist()

    def _relocate(self, state: ScanState, q_place: np.ndarray) -> None:
        """With the hand open at ``q_place``, fold the arm away, look at the object where the robot believes it
        rests and register the model to the look (``nbvjax.scan.relocation``); an accepted registration
        becomes the resting pose the re-grasps are planned at. Recorded in ``state.relocations``; seconds go
        to "tracking"."""
        rest = state.rest_pose()
        q_home = np.asarray(self.rig.q_home, np.float64)
        self.rig.move(q_place, q_home)
        state.q = q_home.tolist()
        field = model_field(state.registration_model())
        target = rest[:3, :3] @ np.asarray(field.center, np.float64) + rest[:3, 3]
        with Clock(state.timings)("tracking"):
            seen = self.rig.look_at(target)
            found = relocate(
                field,
                seen.depth,
                seen.T_world_cam,
                rest,
                self.sensor,
                self.rig.table_z,
                seed=self.config.seed * 1009 + 977 + len(state.grasps),
            )
        state.relocations.append(dict(grasp=len(state.grasps) - 1, **found.to_json()))
        if found.accepted:
            state.T_world_obj_rest = np.asarray(found.T_world_obj, np.float64).tolist()

    def _pick_up(self, state: ScanState, q_grasp, spread: float, mode: str = "regrasp") -> GraspResult | None:
        """Have the rig close the hand at ``q_grasp`` on the object resting where the robot believes it
        does (a fingertip pinch, ``mode`` "pinch", with the guarded approach that rises to the lowest pinch:
        its fingertips meet the object a few millimetres above the table, closer than the model and the
        believed resting pose are known; any other grasp closed where it was planned); the object's pose in
        the hand is then the one the hand's believed pose there gives, until tracking says otherwise. None
        (the hand released) when the grasp did not hold."""
        guarded = mode == "pinch"
        request = GraspRequest(
            q_arm=np.asarray(q_grasp, np.float64),
            spread=float(spread),
            approach=APPROACH_STANDOFF if guarded else 0.0,
            overtravel=APPROACH_OVERTRAVEL if guarded else 0.0,
            max_backoff=MAX_BACKOFF if guarded else 0.0,
            mode=mode,
        )
        with Clock(state.timings)("grasping"):
            result = self.rig.grasp(request)
        if not result.holds:
            state.grasps_not_held += 1
            self.rig.release()
            return None
        T_hand_obj = np.linalg.inv(self._believed_hand_pose(state, result.q_arm)) @ state.rest_pose()
        state.T_hand_obj = T_hand_obj.tolist()
        state.register_wide = self.config.tracking
        if self.config.tracking:
            state.arm_calibration = add_grasp(state.calibration(), T_hand_obj).to_json()
        return result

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
        result = self._pick_up(state, current.q_grasp, self.planner.parts.spread(current.hand_q), current.mode)
        if result is None:
            return False
        current = state.update_grasp(final=True, taken_again_at_view=len(state.views))
        q_grasp = self._grasp_joints(result)
        state.q = self._lift(state, q_grasp).tolist()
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
        """Execute the chosen re-grasp: the rig closes the hand on the object (the fingers may stop elsewhere
        than planned); a grasp that does not hold is released and the next best candidate above the
        threshold tried (``REGRASP_TRIES`` in all); record the one that held and lift the object. When
        none holds, the grasp just put down is imaged down to the completion threshold if it can be, else the
        scan ends and says why."""
        quality, score = np.asarray(choice.quality, np.float64), np.asarray(choice.score, np.float64)
        order = [int(choice.index)] + [
            int(k) for k in np.argsort(-score, kind="stable") if int(k) != int(choice.index) and quality[k] >= threshold
        ]
        for k in order[:REGRASP_TRIES]:
            result = self._pick_up(
                state, self._commanded(state, q_grasps[k]), self.planner.parts.spread(grasps[k].hand_q), grasps[k].mode
            )
            if result is not None:
                return self._record_regrasp(
                    state, result, k, grasps[k].mode, (float(quality[k]), float(score[k])), candidates, threshold
                )
        state.update_grasp(next_candidates=candidates)
        if not self._image_current_grasp_to_completion(state):
            state.finish(f"no re-grasp held (tried {min(len(order), REGRASP_TRIES)})")

    def _record_regrasp(
        self,
        state: ScanState,
        result: GraspResult,
        k: int,
        mode: str,
        quality_score: tuple[float, float],
        candidates: tuple[GraspCandidate, ...],
        threshold: float,
    ) -> None:
        """Record the re-grasp candidate ``k`` (of the family ``mode``, with its view ``quality_score``) that
        held (``result``) and lift the object."""
        quality, score = quality_score
        q_grasp = self._grasp_joints(result)
        T_hand_obj = state.hand_from_object()
        state.grasps.append(
            GraspRecord(
                index=len(state.grasps),
                T_hand_obj=T_hand_obj,
                T_obj_hand=np.linalg.inv(T_hand_obj),
                hand_q=np.asarray(result.hand_q, np.float64),
                T_world_obj_rest=state.rest_pose(),
                q_grasp=q_grasp,
                quality=quality,
                score=score,
                first_view=len(state.views),
                candidates=candidates,
                chosen=k,
                mode=mode,
                threshold=threshold,
                final=len(state.grasps) + 1 >= self.config.max_grasps or quality < self.config.t_q,
            )
        )
        state.q = self._lift(state, q_grasp).tolist()
        state.phase = "views"
