"""Where a scan stands: :class:`ScanState` (everything a scan needs to go on) and :class:`ScanError`.

The state advances in steps (the initial grasp, one view, one re-grasp; ``nbvjax.scan.Scanner``) through
the phases ``start -> views <-> regrasp -> done``. Its history is typed: ``views`` holds one
``ViewRecord`` per view, ``grasps`` one ``GraspRecord`` per grasp. Frames: world = robot base (z up,
metres); the volume and the poses in the records live in the object frame; radians, seconds.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from nbvjax.scan.clock import zero_timings
from nbvjax.scan.config import ScanConfig
from nbvjax.scan.kept_frames import KeptMove
from nbvjax.scan.records import GraspRecord, ViewRecord
from nbvjax.tracking.articulated import ArmCalibration
from nbvjax.volume import Volume

__all__ = ["PHASES", "ScanError", "ScanState"]

PHASES = ("start", "views", "regrasp", "done")


class ScanError(RuntimeError):
    """The scan cannot go on (e.g. no feasible view); what was done so far has been saved."""


@dataclass
class ScanState:
    """Everything a scan needs to go on (see ``save_state``/``load_state``)."""

    config: ScanConfig
    object_name: str
    object_spec: str | None = None  # procedural name or mesh path (to resume), None for an in-memory mesh
    volume: Volume | None = None
    registration_volume: Volume | None = None  # with tracking and thin walls: what registration reads (see below)
    phase: str = "start"  # one of PHASES
    q: list[float] | None = None  # current full configuration (robot.joint_names order)
    T_hand_obj: list | None = None  # the current grasp as the robot believes it (object in the bhand_grasp frame)
    T_world_obj_rest: list | None = None  # where the robot believes the object stands on the table (4x4)
    window: list[int] | None = None  # static ray window of the planner
    views: list[ViewRecord] = field(default_factory=list)
    grasps: list[GraspRecord] = field(default_factory=list)
    rng_state: dict[str, Any] | None = None  # saved before the rig kept the noise stream: handed to it on resume
    timings: dict[str, float] = field(default_factory=zero_timings)
    stop_reason: str = ""
    failed: bool = False  # the scan stopped because it could not go on (ScanError), not by its own rule
    seconds: float = 0.0  # wall-clock seconds spent stepping, over all sessions
    first_frame: list | None = None  # [frame id, T_obj_cam (4x4)] of the first fused frame: it fixes the model's frame
    register_wide: bool = False  # a move's first frame gets the wide basin (after a grasp, until one registers)
    tracking_anchored: bool = False  # a frame has registered to the model
    arm_calibration: dict | None = None  # with tracking: the arm's estimated joint offsets and grasps (JSON)
    clipped: bool = False  # the object's observed surface reached the volume's faces (scan.model.touches_boundary)
    # and the volume could not grow there; one entry per growth: {"view", "below", "above", "shape"}
    volume_growth: list[dict[str, Any]] = field(default_factory=list)
    sim_state: dict[str, Any] | None = None  # the rig's own checkpoint (the loop never reads it)
    grasps_not_held: int = 0  # grasps the rig executed that did not hold the object (released, the next tried)
    # with tracking and ScanConfig.align_grasps: every fused move's frames as fused (saved under kept_frames/)
    kept_moves: list[KeptMove] = field(default_factory=list)
    grasp_alignment: list[dict[str, Any]] | None = None  # nbvjax.scan.alignment, once done: per grasp, its motion
    # (or one {"skipped": why})
    # with tracking and ScanConfig.relocate: one entry per put-down (nbvjax.scan.relocation.Relocation.to_json)
    relocations: list[dict[str, Any]] = field(default_factory=list)
    # one entry per re-grasp planning: what the planner left out of the model (ScanPlanner.regrasps)
    regrasp_models: list[dict[str, Any]] = field(default_factory=list)

    def registration_model(self) -> Volume:
        """The volume frame-to-model registration reads: ``registration_volume`` where the scan keeps one
        (tracking with ``thin_walls``: the same frames fused at the same poses with the standard band behind each
        measurement, ``nbvjax.scan.tracked``), else the volume itself."""
        return self.fused() if self.registration_volume is None else self.registration_volume

    def calibration(self):
        """The arm's estimate (``nbvjax.tracking.articulated.ArmCalibration``; RuntimeError without tracking)."""
        if self.arm_calibration is None:
            raise RuntimeError("the scan has no arm calibration: it runs without tracking or has not grasped yet")
        return ArmCalibration.from_json(self.arm_calibration)

    @property
    def done(self) -> bool:
        return self.phase == "done"

    def grasp_views(self) -> list[ViewRecord]:
        """The views taken with the current grasp."""
        return [v for v in self.views if v.grasp == len(self.grasps) - 1]

    def finish(self, reason: str, *, failed: bool = False) -> None:
        """End the scan, saying why; ``failed``: it could not go on (no initial grasp, no feasible view)."""
        self.phase = "done"
        self.stop_reason = reason
        self.failed = bool(failed)

    @property
    def complete(self) -> bool:
        """The scan ended by its own rule (threshold, limits, coverage target) after at least one view, and
        its model was never cut off by the volume's faces (``clipped``)."""
        return self.done and not self.failed and len(self.views) > 0 and not self.clipped

    # --- typed access to what exists once the initial grasp is made ---------------------------------
    def fused(self) -> Volume:
        """The volume (RuntimeError before the initial grasp has made it)."""
        if self.volume is None:
            raise RuntimeError("the scan state has no volume yet (the initial grasp makes it)")
        return self.volume

    def joints(self) -> np.ndarray:
        """The current full configuration (rad, float64)."""
        if self.q is None:
            raise RuntimeError("the scan state has no joint configuration")
        return np.asarray(self.q, np.float64)

    def hand_from_object(self) -> np.ndarray:
        """T_hand_obj (4, 4) of the current grasp (RuntimeError before the initial grasp)."""
        if self.T_hand_obj is None:
            raise RuntimeError("the scan state has no grasp yet")
        return np.asarray(self.T_hand_obj, np.float64)

    def rest_pose(self) -> np.ndarray:
        """Where the robot believes the object rests on the table, T_world_obj (4, 4; RuntimeError before
        the initial grasp)."""
        if self.T_world_obj_rest is None:
            raise RuntimeError("the scan state has no resting pose yet (the initial grasp estimates it)")
        return np.asarray(self.T_world_obj_rest, np.float64)

    def first_fused_frame(self) -> tuple[int, np.ndarray] | None:
        """(frame id, T_obj_cam estimate) of the first frame fused, or None before any."""
        if self.first_frame is None:
            return None
        return int(self.first_frame[0]), np.asarray(self.first_frame[1], np.float64)

    def fused_frames(self) -> tuple[np.ndarray, np.ndarray]:
        """Ids (N,) and estimated T_obj_cam (N, 4, 4) of every frame fused so far (first frame included)."""
        ids = [int(i) for v in self.views for i in (v.frame_ids if v.frame_ids is not None else ())]
        poses = [T for v in self.views for T in (v.frame_poses if v.frame_poses is not None else ())]
        return np.asarray(ids, np.int64), np.asarray(poses, np.float64).reshape(-1, 4, 4)

    def fused_hand_poses(self) -> np.ndarray | None:
        """Where the hand occluder was placed (T_obj_hand, (N, 4, 4)) for every frame of
        :meth:`fused_frames`, or None if a view did not record it (saved before it was recorded)."""
        if any(v.frame_ids is not None and v.frame_hand_poses is None for v in self.views):
            return None
        poses = [T for v in self.views for T in (v.frame_hand_poses if v.frame_hand_poses is not None else ())]
        return np.asarray(poses, np.float64).reshape(-1, 4, 4)

    def ray_window(self) -> tuple[int, ...]:
        """The planner's static ray window (RuntimeError before the initial grasp has set it)."""
        if self.window is None:
            raise RuntimeError("the scan state has no ray window yet (the initial grasp sets it)")
        return tuple(self.window)

    # --- bookkeeping --------------------------------------------------------------------------------
    def update_grasp(self, **changes) -> GraspRecord:
        """Replace the current grasp's record by a copy with ``changes``; returns it."""
        self.grasps[-1] = dataclasses.replace(self.grasps[-1], **changes)
        return self.grasps[-1]
