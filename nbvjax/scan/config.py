"""The settings of one scan: :class:`ScanConfig`, the view strategies (``GAINS``) and their thresholds.

Thresholds: ``t_q`` (the paper's, an absolute amount of information, eq. 9: nats x m^2) for the
``information`` gain; the other strategies take a view, or a re-grasp, while it sees anything
(``SEES_ANYTHING``). ``ScanConfig.to_json``/``from_json`` are the form the saved scan state holds.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from nbvjax._checks import require
from nbvjax.planner import ALPHA_COST, T_Q
from nbvjax.sim.realism import Realism
from nbvjax.strategies import GAIN_OF_STRATEGY, STRATEGIES
from nbvjax.views import EYE_IN_HAND_RANGES, T_THETA

__all__ = ["GAINS", "GAIN_OF_STRATEGY", "SEES_ANYTHING", "ScanConfig", "planner_gain"]

GAINS = STRATEGIES
"""View strategies (``nbvjax.strategies``): the surface gains of ``nbvjax.gain`` (``planetarium`` is Connolly's
(1985) planetarium criterion, the view that sees the most unknown (hole-filled) surface area,
``gain.unknown_area``) and Isler et al.'s (2016) volumetric formulations (``nbvjax.gain_volumetric``).
Only ``information`` (eq. 9) is on the scale of t_q; the others take a view as long as it sees anything,
end a grasp on the view budget and re-grasp while a candidate grasp sees anything."""
SEES_ANYTHING = 1e-9  # the quality threshold of the strategies other than information


def planner_gain(strategy):
    """The ``gain`` argument of the planner for a strategy of ``GAINS`` (a gain function passes through)."""
    return GAIN_OF_STRATEGY.get(strategy, strategy) if isinstance(strategy, str) else strategy


@dataclass(frozen=True)
class ScanConfig:
    """Settings of one scan (defaults: the paper's thresholds, sized for a CPU).

    Attributes:
        max_grasps: grasps in all (the initial one included).
        max_views: views in all; max_views_per_grasp: views with one grasp.
        gain: one of ``GAINS``.
        seed: seeds the sensor noise, the random gain and the grasp sampler.
        grid: voxels per side of the (cubic) volume, whose side is 1.25 x the largest extent of the object
            seen on the table plus 2 margins; the voxel size follows (side / grid), unless ``voxel_size``
            (m) is given. A fixed grid keeps one compiled shape for every object.
        margin: m of free space around the estimated object in the volume.
        grow_volume: the volume follows the object: when the object's observed surface reaches a face after
            a view, that face moves out (``nbvjax.scan.model.growth_step``; same voxel size), up to
            ``max_volume_side`` (m) per axis. A face the object reaches with no room left marks the scan
            ``clipped``. False: the volume stays as the first look on the table sized it.
        thin_walls: fuse with the narrow band behind each measurement (``nbvjax.volume.integrate``: 1.5
            head-on sigmas, at least a voxel), so that walls a few millimetres thick (a bowl's) keep their
            place. With tracking, registration then reads a second volume of the same frames fused with
            the standard band (``ScanState.registration_volume``): the narrow band puts the zero crossing behind
            the measured surface, which pulls registered frames toward the object (``nbvjax.scan.tracked``).
        n_directions, n_rolls, ranges, stride, t_q, t_theta, alpha_cost, ik_steps: Alg. 1 (see
            ``select_view``).
        t_q_final_per_area: the completion threshold per m^2 of model surface (the confidence mesh, hole-
            filled parts included): the last grasp images down to t_c = min(t_q, t_q_final_per_area x area)
            and the last re-grasp is made if it reaches t_c (module docstring). The default 0.025 leaves
            t_q unchanged for objects of 0.2 m^2 or more and values a never-seen hole of ~0.7 % of the
            surface at t_c (below the 1 % a 99 % coverage target leaves). None: the paper's t_q throughout.
        rate_hz: frames rendered and fused per second of motion along each trajectory (plus the last).
        noise: sensor noise on; object_xy, object_yaw: where the object stands on the table (world m, rad).
        object_pose: how the simulated object stands: None as its mesh does (z up), k its k-th most probable
            stable pose (``trimesh.poses.compute_stable_poses``; a box on its side for a gripper whose stroke
            its lying width exceeds). The simulator's alone: the scan perceives the object as it stands.
        lift_height: m the hand rises from the table before the first view of a grasp.
        n_grasp_approaches, n_grasp_rolls, top_grasps: candidate re-grasps (``nbvjax.grasps``).
        evaluate_views: compute coverage against the ground truth after every view (else only at the end).
        stop_coverage: end the scan once the coverage reaches this fraction (benchmarks comparing how many
            views strategies need; None: the paper's termination only).
        n_eval_samples: surface samples of the metrics.
        realism: what the simulator does that the planner does not model (``nbvjax.sim.Realism``: kinematic
            error, in-hand slip, sensor artefacts). The default, ``Realism.ideal()``, is the simulator that
            agrees with the planner by construction (its figures are an upper bound); ``Realism.realistic()``
            is the rig a real robot resembles.
        tracking: estimate every frame's object pose instead of trusting nominal kinematics: the arm's
            joint offsets and the object's pose in the hand are fitted to the registered frames
            (``nbvjax.tracking.articulated``), every frame is predicted from them and registered to the
            model from that prediction (``nbvjax.scan.tracked``); frames that neither register nor are
            predicted well enough are not fused. Off by default: on the realistic rig it holds for some
            objects and not yet for others (benchmarks/README.md).
        tracking_joint_step: with tracking, no joint moves more than this (rad) between two frames taken
            along a move: the frame rate rises above ``rate_hz`` as a move needs, up to the sensor's
            ``TRACKING_MAX_RATE_HZ`` (the arm's error changes with the configuration, and registration
            follows it only in small steps).
        align_grasps: with tracking, once the scan is over, align each grasp's fused surface to the
            others' and fuse the model again at the corrected poses (``nbvjax.scan.alignment``; the scan
            keeps its fused frames for it, ``nbvjax.scan.kept_frames``). No effect without tracking.
        relocate: with tracking, after each put-down, look at the object on the table and register the model to
            the look (``nbvjax.scan.relocation``): the re-grasps are planned where it came to rest, not where the
            robot believes it let go of it. No effect without tracking. Off by default: on the realistic rig a
            wrong registration of that look (the foam brick, seed 0) sent a re-grasp's tracking 17 mm astray
            (benchmarks/README.md, session 29).
    """

    max_grasps: int = 3
    max_views: int = 30
    max_views_per_grasp: int = 12
    gain: str = "information"
    seed: int = 0
    grid: int = 128
    voxel_size: float | None = None
    margin: float = 0.02
    grow_volume: bool = True
    max_volume_side: float = 0.6
    n_directions: int = 64
    n_rolls: int = 4
    ranges: tuple[float, ...] = (0.7, 0.8, 0.6)
    stride: int = 8
    t_q: float = T_Q
    t_q_final_per_area: float | None = 0.025
    thin_walls: bool = True
    t_theta: float = T_THETA
    alpha_cost: float = ALPHA_COST
    ik_steps: int = 30
    rate_hz: float = 2.0
    noise: bool = True
    object_xy: tuple[float, float] = (0.6, 0.15)
    object_yaw: float = 0.0
    object_pose: int | None = None
    lift_height: float = 0.25
    n_grasp_approaches: int = 48
    n_grasp_rolls: int = 4
    top_grasps: int = 10
    evaluate_views: bool = True
    stop_coverage: float | None = None
    n_eval_samples: int = 20000
    realism: Realism = Realism.ideal()
    tracking: bool = False
    tracking_joint_step: float = 0.1
    align_grasps: bool = True
    relocate: bool = False

    def __post_init__(self):
        require(self.gain in GAINS, f"gain must be one of {GAINS}, got {self.gain!r}")
        for name in (
            "max_grasps",
            "max_views",
            "max_views_per_grasp",
            "n_directions",
            "n_rolls",
            "stride",
            "top_grasps",
        ):
            v = getattr(self, name)
            require(isinstance(v, (int, np.integer)) and v >= 1, f"{name} must be a positive integer, got {v!r}")
        require(
            self.voxel_size is None or (np.isfinite(self.voxel_size) and self.voxel_size > 0),
            f"voxel_size must be positive or None, got {self.voxel_size!r}",
        )
        require(
            isinstance(self.grid, (int, np.integer)) and self.grid >= 8,
            f"grid must be an integer >= 8, got {self.grid!r}",
        )
        pose = self.object_pose
        require(
            pose is None or (isinstance(pose, (int, np.integer)) and not isinstance(pose, bool) and pose >= 0),
            f"object_pose must be a non-negative integer or None, got {self.object_pose!r}",
        )
        require(isinstance(self.grow_volume, bool), f"grow_volume must be a bool, got {self.grow_volume!r}")
        for name in ("rate_hz", "lift_height", "tracking_joint_step", "max_volume_side"):
            v = getattr(self, name)
            require(np.isfinite(v) and v > 0, f"{name} must be positive, got {v!r}")
        require(
            len(self.ranges) >= 1 and all(r > 0 for r in self.ranges),
            f"ranges must be positive distances, got {self.ranges}",
        )
        require(
            isinstance(self.realism, Realism),
            f"realism must be an nbvjax.sim.Realism, got {type(self.realism).__name__}",
        )
        require(isinstance(self.tracking, bool), f"tracking must be a bool, got {self.tracking!r}")
        require(isinstance(self.align_grasps, bool), f"align_grasps must be a bool, got {self.align_grasps!r}")
        require(isinstance(self.relocate, bool), f"relocate must be a bool, got {self.relocate!r}")
        require(np.isfinite(self.t_q) and self.t_q > 0, f"t_q must be positive, got {self.t_q!r}")
        require(
            self.t_q_final_per_area is None or (np.isfinite(self.t_q_final_per_area) and self.t_q_final_per_area > 0),
            f"t_q_final_per_area must be positive or None, got {self.t_q_final_per_area!r}",
        )

    @property
    def uses_t_q(self) -> bool:
        """Whether the strategy's quality is on t_q's scale (eq. 9, the ``information`` gain)."""
        return self.gain == "information"

    def for_robot(self, robot) -> ScanConfig:
        """These settings for the robot ``robot`` (an ``nbvjax.robots.RobotSpec``, or None: the bundled WAM,
        unchanged): the object where the spec stands it (its ``object_xy``, when it has one) and, for a
        camera on the arm (``eye_in_hand``), the candidate ranges ``EYE_IN_HAND_RANGES`` (the arm reaches
        round the object's far side only from nearer than the in-hand 0.7 m); the spec's ``view_ranges``,
        when it has them, for either camera."""
        if robot is None:
            return self
        config = self if robot.object_xy is None else replace(self, object_xy=tuple(robot.object_xy))
        if robot.view_ranges is not None:
            return replace(config, ranges=tuple(robot.view_ranges))
        return replace(config, ranges=EYE_IN_HAND_RANGES) if robot.eye_in_hand else config

    def to_json(self) -> dict[str, Any]:
        """The settings as a JSON object (tuples as lists), as the saved scan state holds them."""
        d = asdict(self)
        d["ranges"] = list(self.ranges)
        d["object_xy"] = list(self.object_xy)
        d["realism"] = self.realism.to_json()
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> ScanConfig:
        """Inverse of :meth:`to_json` (ValueError for bad values, TypeError for unknown keys). Settings saved
        before realism and tracking existed are those of the ideal rig without tracking, and those saved
        before the volume could grow keep a fixed volume. Those saved before the grasps were aligned read as
        ``align_grasps=True`` (the default, so that they resume with today's settings); their scans kept no
        frames before the resume, and ``Scanner.align_grasps`` then skips the alignment and says why. Those
        saved before the put-down object could be looked at again read as ``relocate=False`` (the default)."""
        d = dict(d)
        d.setdefault("align_grasps", True)
        d.setdefault("relocate", False)
        d.setdefault("grow_volume", False)
        d["realism"] = Realism.from_json(d["realism"]) if "realism" in d else Realism.ideal()
        d.setdefault("tracking", False)
        d["ranges"] = tuple(d["ranges"])
        d["object_xy"] = tuple(d["object_xy"])
        return cls(**d)
