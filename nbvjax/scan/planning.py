"""The planning calls of a scan: Alg. 1 for the next view, the initial grasp and the candidate re-grasps
scored with Alg. 1 (Sec. IV), and the IK that lifts a grasped object off the table.

:class:`ScanPlanner` holds what every call shares (the settings, the sensor and robot models, the
candidate directions, the table height) and reads the model or, for the initial grasp, the seen points;
never the true object (the rig executes the grasps).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from nbvjax.clearance import ModelClearance, model_shell_points
from nbvjax.components import object_volume
from nbvjax.grasps import (
    IK_BATCH,
    IK_SEEDS,
    LOW_OBJECT_HEIGHT,
    Grasp,
    InitialGrasp,
    candidate_grasps,
    initial_grasps,
    model_height,
    pinch_grasps,
    solve_arm,
)
from nbvjax.grasps.jaw_candidates import jaw_candidate_grasps
from nbvjax.grasps.jaw_initial import jaw_initial_grasps
from nbvjax.kinematics import link_poses
from nbvjax.planner import (
    GraspSelection,
    PlanConfig,
    PlanningField,
    ViewSelection,
    planning_field,
    select_grasp,
    select_view,
)
from nbvjax.scan.clock import Clock
from nbvjax.scan.config import ScanConfig, planner_gain
from nbvjax.scan.robot_links import ScanRobot, scan_robot
from nbvjax.scan.state import ScanState
from nbvjax.sensor import DepthSensor
from nbvjax.views import above_table_view_directions, fibonacci_directions
from nbvjax.volume import Volume

__all__ = ["ScanPlanner"]


class ScanPlanner:
    """The planning calls of one scan (``config``'s settings; ``robot`` the planner's robot model; ``parts``
    its grasp frame, hand, camera and occluding links, ``nbvjax.scan.robot_links.ScanRobot``, default the
    WAM's: a parallel hand plans with ``jaw_initial_grasps`` / ``jaw_candidate_grasps``)."""

    def __init__(self, config: ScanConfig, sensor: DepthSensor, robot, *, table_z: float, parts=None):
        self.config = config
        self.sensor = sensor
        self.robot = robot
        self.table_z = float(table_z)
        self.parts: ScanRobot = scan_robot(None) if parts is None else parts
        """The robot's parts the scan uses (``nbvjax.scan.robot_links.ScanRobot``; default the WAM's)."""
        self.eye_in_hand = self.parts.eye_in_hand
        """The camera rides on the arm: views of the object standing on the table, from above it."""
        self.directions = (
            above_table_view_directions(config.n_directions)
            if self.eye_in_hand
            else np.asarray(fibonacci_directions(config.n_directions), np.float64)
        )
        self.plan_config = PlanConfig(
            n_directions=config.n_directions,
            n_rolls=config.n_rolls,
            ranges=config.ranges,
            t_theta=config.t_theta,
            t_q=config.t_q,
            alpha_cost=config.alpha_cost,
            stride=config.stride,
            gain=planner_gain(config.gain),
            ik_steps=config.ik_steps,
            hand_link=self.parts.hand_link,
            camera_link=self.parts.camera_link,
            camera_offset=self.parts.camera_offset,
            occluder_links=self.parts.occluder_links,
        )
        """The planner's options (``select_view``, ``select_grasp``) at t_q, the ray window to come."""

    def _plan_config(self, state: ScanState, t_q: float) -> PlanConfig:
        """The planner's options with the threshold ``t_q`` and the state's static ray window."""
        return self.plan_config.replace(t_q=t_q, window=state.ray_window())

    def _key(self, state: ScanState) -> jax.Array:
        """The random gain's key: one per view."""
        return jax.random.PRNGKey(self.config.seed * 100003 + len(state.views))

    def _field(self, state: ScanState, config: PlanConfig, timings: dict | None) -> PlanningField:
        """The model's surface (and, for a volumetric strategy, its occupancy belief) to plan on."""
        with Clock(timings)("planning"):
            return jax.block_until_ready(planning_field(state.fused(), config.gain))

    def view(
        self, state: ScanState, t_q: float, q_current=None, *, gain=None, timings: dict | None = None
    ) -> ViewSelection:
        """Alg. 1 for the current grasp of ``state`` (not changed) with the threshold ``t_q``: every
        candidate direction not within t_theta of this grasp's views, from the joints ``q_current`` (rad):
        the joints the robot believes it stands at, where its estimate of the held object was made. The
        default, ``state.q``, is the readings last commanded, which are those joints only without tracking;
        with tracking pass ``Scanner.believed_joints(state)`` (the readings plus the estimated offsets), as
        ``Scanner.plan_view`` does. ``gain``: a strategy of ``GAINS`` or a gain function (default: the
        configured one)."""
        q_current = state.joints() if q_current is None else np.asarray(q_current, np.float64)
        config = self._plan_config(state, t_q)
        if gain is not None:
            config = config.replace(gain=planner_gain(gain))
        field_ = self._field(state, config, timings)
        used = np.array([v.direction for v in state.grasp_views()], np.float64).reshape(-1, 3)
        held = not self.eye_in_hand  # eye-in-hand: the object stands at its resting pose, the camera moves
        # The arm keeps out of the model: a held object clear of the links other than the hand, an object on
        # the table clear of every link (nbvjax.clearance).
        links = self.parts.arm_links if held else self.parts.fusion_links
        return select_view(
            field_,
            self.sensor,
            self.robot,
            q_current.astype(np.float32),
            np.linalg.inv(state.hand_from_object()) if held else None,
            T_root_obj=None if held else state.rest_pose(),
            config=config,
            directions=self.directions,
            used_directions=used,
            key=self._key(state),
            timings=timings,
            clearance=ModelClearance(model_shell_points(state.fused()), links, self.table_z if held else None),
        )

    def initial_grasps(self, depth, T_world_cam, q_home, timings: dict) -> list[InitialGrasp]:
        """The paper's initial grasp (Sec. V) planned on one depth image of the object on the table, on the
        seen points alone (their proxy surface): every placement, best first, for the rig to try."""
        with Clock(timings)("grasping"):
            if self.parts.hand is not None:
                hand = self.parts.hand
                return jaw_initial_grasps(
                    depth, T_world_cam, self.sensor, self.robot, hand, q_home, seed=self.config.seed
                )
            return initial_grasps(depth, T_world_cam, self.sensor, self.robot, q_home, seed=self.config.seed)

    def regrasps(self, state: ScanState, T_world_obj_rest, q_open, timings: dict) -> list[Grasp]:
        """Candidate re-grasps on the partial model, best first (hand open at ``q_open``), planned on the
        object's part of the model alone (``nbvjax.components.object_volume``: solids apart from the object,
        such as flying pixels or robot links fused where no occluder covered them, are emptied; how much is
        recorded in ``state.regrasp_models``). With the BarrettHand, a model lower than ``LOW_OBJECT_HEIGHT``
        above the table is pinched first (``pinch_grasps``: the fingertip pinch, the family for objects
        lower than the fingers are long); a parallel-jaw hand has no pinch (its lattice from above closes the
        jaws on low objects too). Then the lattice of approach directions (:meth:`lattice_grasps`)."""
        cfg = self.config
        with Clock(timings)("grasping"):
            found = object_volume(state.fused(), T_world_obj_rest, self.table_z)
            model = found.volume
            height = model_height(model, T_world_obj_rest, self.table_z)
            state.regrasp_models.append(
                dict(
                    grasp=len(state.grasps) - 1,
                    stray_voxels=found.stray_voxels,
                    stray_groups=found.stray_groups,
                    model_height=height,
                )
            )
            if self.parts.hand is None and height < LOW_OBJECT_HEIGHT:
                grasps = pinch_grasps(
                    model,
                    T_world_obj_rest,
                    self.robot,
                    q_open,
                    table_z=self.table_z,
                    top_k=cfg.top_grasps,
                    seed=cfg.seed + len(state.grasps),
                )
                if grasps:
                    return grasps
            return self.lattice_grasps(model, T_world_obj_rest, q_open, len(state.grasps))

    def lattice_grasps(self, model: Volume, T_world_obj_rest, q_open, grasps_so_far: int) -> list[Grasp]:
        """Candidate re-grasps on the lattice of approach directions for the scan's hand
        (``candidate_grasps`` for the BarrettHand, ``jaw_candidate_grasps`` for parallel jaws) on ``model``,
        best first (seeded by ``grasps_so_far``). A flat or small object may have no legal grasp on the first
        lattice: one denser lattice (twice the directions) before giving up."""
        cfg, hand = self.config, self.parts.hand
        planner = candidate_grasps if hand is None else partial(jaw_candidate_grasps, hand=hand)
        for n_approaches in (cfg.n_grasp_approaches, 2 * cfg.n_grasp_approaches):
            grasps = planner(
                model,
                T_world_obj_rest,
                self.robot,
                q_rest=q_open,
                table_z=self.table_z,
                n_approaches=n_approaches,
                n_rolls=cfg.n_grasp_rolls,
                top_k=cfg.top_grasps,
                seed=cfg.seed + grasps_so_far,
            )
            if grasps:
                return grasps
        return []

    def score_regrasps(self, state: ScanState, q_grasps, T_obj_hands, t_q: float, timings: dict) -> GraspSelection:
        """Every candidate re-grasp's best view (Alg. 1 with its hand model, Sec. IV), threshold ``t_q``."""
        config = self._plan_config(state, t_q)
        field_ = self._field(state, config, timings)
        q = np.asarray(q_grasps, np.float32)
        return select_grasp(
            field_,
            self.sensor,
            self.robot,
            q,
            T_obj_hands,
            config=config,
            directions=self.directions,
            key=self._key(state),
            timings=timings,
        )

    def lift(self, q_grasp, timings: dict) -> np.ndarray | None:
        """Joints that raise the hand ``lift_height`` straight up from ``q_grasp`` (the IK solution nearest
        to ``q_grasp``; solved with the grasp planner's IK batch, so no extra compilation), None where IK
        fails."""
        q_grasp = np.asarray(q_grasp, np.float64)
        T = np.asarray(
            link_poses(self.robot, jnp.asarray(q_grasp, jnp.float32), (self.parts.hand_link,))[0], np.float64
        )
        T[2, 3] += self.config.lift_height
        cols = self.parts.finger_columns(self.robot)
        fingers = q_grasp[cols] if self.parts.hand is None else self.parts.open_fingers()
        with Clock(timings)("ik"):
            q, ok = solve_arm(
                self.robot,
                np.asarray(q_grasp, np.float32),
                T[None],
                fingers[None],
                self.table_z,
                IK_BATCH,
                IK_SEEDS,
                self.config.seed,
                self.parts.hand,
            )
        q = np.asarray(q[0], np.float64)
        q[cols] = q_grasp[cols]  # the fingers stay as they held
        return q if bool(ok[0]) else None
