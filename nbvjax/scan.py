"""The autonomous modeling loop (paper Sec. III-V), run on the simulated rig.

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

The state advances in *steps* (the initial grasp, one view, one re-grasp). After every step the whole
state (volume bit for bit, the history, joints, the sensor-noise generator's state) can be written to a
run directory and read back, so that a resumed scan continues exactly as an uninterrupted one.
Frames: world = robot base (z up, metres); the volume and every view pose live in the object frame (the
mesh's frame in the simulator, reported by the simulated tracker); radians, seconds.
"""

from __future__ import annotations

import json
import math
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import trimesh

from nbvjax._checks import require
from nbvjax.gain import sphere_window
from nbvjax.planner import ALPHA_COST, T_Q, select_grasp, select_view
from nbvjax.raycast import surface_field
from nbvjax.sensor import DepthSensor
from nbvjax.sim.bodies import ARM, HAND
from nbvjax.sim.objects import check_holdable, make_object
from nbvjax.sim.render import render
from nbvjax.sim.rig import RobotRig
from nbvjax.sim.scene import Table, object_body, resting_pose
from nbvjax.sim.trajectory import capture_trajectory
from nbvjax.surface import ConfidenceMesh, extract_mesh
from nbvjax.views import T_THETA, fibonacci_directions
from nbvjax.volume import Volume, integrate_frames

GAINS = ("information", "unknown_area", "average_entropy", "random", "planetarium")
"""View strategies: the gain functions of ``nbvjax.gain``; ``planetarium`` is Connolly's (1985) planetarium
criterion, the view that sees the most unknown (hole-filled) surface area (``gain.unknown_area``).
Only ``information`` (eq. 9) is on the scale of t_q; the others take a view as long as it sees anything,
end a grasp on the view budget and re-grasp while a candidate grasp sees anything."""
SEES_ANYTHING = 1e-9  # the quality threshold of the strategies other than information
GAIN_OF_STRATEGY = {"planetarium": "unknown_area"}

TIMING_KEYS = ("integration", "planning", "ik", "rendering", "grasping", "evaluation", "other")
STATE_VERSION = 1


class ScanError(RuntimeError):
    """The scan cannot go on (e.g. no feasible view); what was done so far has been saved."""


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
        thin_walls: fuse with the narrow band behind each measurement (``nbvjax.volume.integrate``: 1.5
            head-on sigmas, at least a voxel), so that walls a few millimetres thick (a bowl's) keep their
            place.
        n_directions, n_rolls, ranges, stride, t_q, t_theta, alpha_cost, ik_steps: Alg. 1 (see
            ``select_view``).
        t_q_final_per_area: the completion threshold per m^2 of model surface (the confidence mesh, hole-
            filled parts included): the last grasp images down to t_c = min(t_q, t_q_final_per_area x area)
            and the last re-grasp is made if it reaches t_c (module docstring). The default 0.025 leaves
            t_q unchanged for objects of 0.2 m^2 or more and values a never-seen hole of ~0.7 % of the
            surface at t_c (below the 1 % a 99 % coverage target leaves). None: the paper's t_q throughout.
        rate_hz: frames rendered and fused per second of motion along each trajectory (plus the last).
        noise: sensor noise on; object_xy, object_yaw: where the object stands on the table (world m, rad).
        lift_height: m the hand rises from the table before the first view of a grasp.
        n_grasp_approaches, n_grasp_rolls, top_grasps: candidate re-grasps (``nbvjax.grasps``).
        evaluate_views: compute coverage against the ground truth after every view (else only at the end).
        stop_coverage: end the scan once the coverage reaches this fraction (benchmarks comparing how many
            views strategies need; None: the paper's termination only).
        n_eval_samples: surface samples of the metrics.
    """

    max_grasps: int = 3
    max_views: int = 30
    max_views_per_grasp: int = 12
    gain: str = "information"
    seed: int = 0
    grid: int = 128
    voxel_size: float | None = None
    margin: float = 0.02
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
    lift_height: float = 0.25
    n_grasp_approaches: int = 48
    n_grasp_rolls: int = 4
    top_grasps: int = 10
    evaluate_views: bool = True
    stop_coverage: float | None = None
    n_eval_samples: int = 20000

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
        for name in ("rate_hz", "lift_height"):
            v = getattr(self, name)
            require(np.isfinite(v) and v > 0, f"{name} must be positive, got {v!r}")
        require(
            len(self.ranges) >= 1 and all(r > 0 for r in self.ranges),
            f"ranges must be positive distances, got {self.ranges}",
        )
        require(np.isfinite(self.t_q) and self.t_q > 0, f"t_q must be positive, got {self.t_q!r}")
        require(
            self.t_q_final_per_area is None or (np.isfinite(self.t_q_final_per_area) and self.t_q_final_per_area > 0),
            f"t_q_final_per_area must be positive or None, got {self.t_q_final_per_area!r}",
        )


@dataclass
class ScanState:
    """Everything a scan needs to go on (see ``save_state``/``load_state``)."""

    config: ScanConfig
    object_name: str
    object_spec: str | None = None  # procedural name or mesh path (to resume), None for an in-memory mesh
    volume: Volume | None = None
    phase: str = "start"  # start -> views <-> regrasp -> done
    q: list | None = None  # current full configuration (robot.joint_names order)
    T_hand_obj: list | None = None  # the current grasp (object in the bhand_grasp frame)
    T_world_obj_rest: list | None = None  # where the object stands on the table
    window: list | None = None  # static ray window of the planner
    views: list = field(default_factory=list)
    grasps: list = field(default_factory=list)
    rng_state: dict | None = None
    timings: dict = field(default_factory=lambda: {k: 0.0 for k in TIMING_KEYS})
    stop_reason: str = ""
    seconds: float = 0.0  # wall-clock seconds spent stepping, over all sessions

    @property
    def done(self) -> bool:
        return self.phase == "done"

    def grasp_views(self) -> list:
        """The views taken with the current grasp."""
        return [v for v in self.views if v["grasp"] == len(self.grasps) - 1]


class _Clock:
    """Adds elapsed seconds to ``timings[key]``."""

    def __init__(self, timings: dict):
        self.timings = timings

    @contextmanager
    def __call__(self, key: str):
        start = time.perf_counter()
        try:
            yield
        finally:
            self.timings[key] = self.timings.get(key, 0.0) + time.perf_counter() - start


def _matrix_list(T) -> list:
    return np.asarray(T, np.float64).tolist()


def _object_name(spec) -> str:
    if isinstance(spec, (str, Path)):
        return (
            Path(str(spec)).stem
            if str(spec).endswith((".stl", ".obj", ".ply", ".off", ".glb")) or "/" in str(spec)
            else str(spec)
        )
    return "mesh"


def _signed_distance(mesh: trimesh.Trimesh, T_world_obj: np.ndarray, near: float = 0.03):
    """World points -> signed distance (m, positive outside) to the true object at ``T_world_obj``.

    Exact point-to-triangle distance (``nbvjax.metrics.point_mesh_distance``) within ``near`` of the
    object's bounding box, signed by a ray-parity inside test; farther away the distance to the box (a
    lower bound, all that contact tests need there)."""
    from nbvjax.metrics import point_mesh_distance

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


FRAME_BATCH = 2  # frames fused per integrate_frames call: one compiled shape for every trajectory


def _integrate_padded(
    volume: Volume, depths, T_obj_cams, sensor: DepthSensor, robot, qs, T_obj_worlds, thin_walls: bool
) -> Volume:
    """Fuse N frames in batches of ``FRAME_BATCH`` (one compiled shape; the last batch is padded with
    all-invalid frames at the last pose, which change nothing). Each frame's occluder is the hand and
    wrist (the planner's model) at its joints ``qs`` in the object frame (``T_obj_worlds``): their
    measurements only carve and their volume is marked empty, so the space the wrist fills right behind
    the palm does not stay unknown."""
    n = len(depths)
    qs, T_obj_worlds, T_obj_cams = (np.asarray(a, np.float32) for a in (qs, T_obj_worlds, T_obj_cams))
    for start in range(0, n, FRAME_BATCH):
        idx = np.minimum(np.arange(start, start + FRAME_BATCH), n - 1)
        d = np.asarray(depths[idx], np.float32)
        d[np.arange(start, start + FRAME_BATCH) >= n] = 0.0
        occ = _posed_manipulator(robot, jnp.asarray(qs[idx]), jnp.asarray(T_obj_worlds[idx]))
        volume = integrate_frames(
            volume, jnp.asarray(d), jnp.asarray(T_obj_cams[idx]), sensor, occ, thin_walls=thin_walls
        )
    return jax.block_until_ready(volume)


@jax.jit
def _posed_manipulator(robot, qs, T_obj_worlds):
    from nbvjax.geometry import transform_occluder
    from nbvjax.geometry.manipulator import manipulator_occluder

    return jax.vmap(lambda q, T: transform_occluder(jaxlie.SE3.from_matrix(T), manipulator_occluder(robot, q)))(
        qs, T_obj_worlds
    )


class Scanner:
    """The simulated rig and the ground truth for one object; advances a :class:`ScanState`.

    ``obj``: a procedural name, mesh path or Trimesh (object frame: z up, base at z = 0). Raises
    ValueError for an unreadable or empty mesh or an object the hand cannot hold.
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
    ):
        require(isinstance(config, ScanConfig), f"config must be a ScanConfig, got {type(config).__name__}")
        self.config = config
        self.mesh = make_object(obj)
        check_holdable(self.mesh, name=f"object {_object_name(obj)!r}")
        self.object_name = _object_name(obj)
        self.object_spec = str(obj) if isinstance(obj, (str, Path)) else None
        self.last_mesh: ConfidenceMesh | None = None
        self.body = object_body(self.mesh)
        self.rig = rig if rig is not None else RobotRig()
        self.robot = self.rig.robot
        self.sensor = sensor if sensor is not None else DepthSensor.primesense()
        self.table = table
        self.progress = progress
        from nbvjax.robots import PTU_DEFAULT, wam_default_configuration

        self.q_home = np.asarray(wam_default_configuration(self.robot, scan=False), np.float64)
        self.ptu_index = [self.robot.joint_index("ptu_pan"), self.robot.joint_index("ptu_tilt")]
        self.q_home[self.ptu_index] = PTU_DEFAULT
        self.T_world_obj_rest = resting_pose(self.mesh, table, xy=config.object_xy, yaw=config.object_yaw)
        self.truth_sdf_rest = _signed_distance(self.mesh, self.T_world_obj_rest)
        self.directions = np.asarray(fibonacci_directions(config.n_directions), np.float64)

    # --- state ----------------------------------------------------------------------------------------
    def new_state(self) -> ScanState:
        rng = np.random.default_rng(self.config.seed)
        return ScanState(
            self.config,
            self.object_name,
            self.object_spec,
            q=self.q_home.tolist(),
            T_world_obj_rest=_matrix_list(self.T_world_obj_rest),
            rng_state=rng.bit_generator.state,
        )

    def step(self, state: ScanState) -> ScanState:
        """Advance by one step: the initial grasp, one view, or one re-grasp."""
        require(state.config == self.config, "the state was made with another ScanConfig")
        if state.phase == "start":
            self._initial_grasp(state)
        elif state.phase == "views":
            self._view(state)
        elif state.phase == "regrasp":
            self._regrasp(state)
        return state

    def run(self, state: ScanState | None = None, *, on_step=None) -> ScanState:
        """Step until done; ``on_step(state)`` after every step (e.g. to save a checkpoint)."""
        state = self.new_state() if state is None else state
        while not state.done:
            start = time.perf_counter()
            self.step(state)
            state.seconds += time.perf_counter() - start
            if on_step is not None:
                on_step(state)
        return state

    # --- helpers --------------------------------------------------------------------------------------
    def _rng(self, state: ScanState) -> np.random.Generator:
        rng = np.random.default_rng()
        rng.bit_generator.state = state.rng_state
        return rng

    def _finish(self, state: ScanState, reason: str) -> None:
        state.phase = "done"
        state.stop_reason = reason

    def fuse_motion(self, state: ScanState, q_to, q_from=None) -> tuple[int, float]:
        """Move the held object from ``q_from`` (default ``state.q``) to ``q_to`` (full joints, rad),
        rendering and fusing frames along the way. Updates ``state.volume``, its noise stream and timings,
        not ``state.q``. Returns (frames fused, trajectory seconds)."""
        clock = _Clock(state.timings)
        q_from = np.asarray(state.q if q_from is None else q_from, np.float64)
        rng = self._rng(state)
        with clock("rendering"):
            cap = capture_trajectory(
                self.rig,
                self.body,
                np.asarray(q_from),
                np.asarray(q_to),
                T_hand_obj=np.asarray(state.T_hand_obj),
                sensor=self.sensor,
                rate_hz=self.config.rate_hz,
                noise=self.config.noise,
                rng=rng,
            )
        state.rng_state = rng.bit_generator.state
        with clock("integration"):
            state.volume = _integrate_padded(
                state.volume,
                cap.depths,
                cap.T_obj_cams,
                self.sensor,
                self.robot,
                cap.q,
                self._object_from_world(cap),
                self.config.thin_walls,
            )
        return len(cap.times), float(cap.times[-1])

    def _object_from_world(self, cap) -> np.ndarray:
        """T_obj_world (N, 4, 4) per frame as the robot knows it: tracked camera pose, kinematic camera."""
        return np.stack(
            [T_oc @ np.linalg.inv(f.T_world_cam) for T_oc, f in zip(np.asarray(cap.T_obj_cams, np.float64), cap.frames)]
        )

    def _record_model(self, state: ScanState, record: dict, clock) -> ConfidenceMesh:
        with clock("evaluation"):
            mesh = extract_mesh(state.volume)
            self.last_mesh = mesh
            record["mean_entropy"] = float(np.mean(mesh.entropy)) if not mesh.is_empty else float("nan")
            record["hole_fraction"] = float(np.mean(mesh.hole_filled)) if not mesh.is_empty else 1.0
            record["model_area"] = mesh.area
            record["coverage"] = None
            if self.config.evaluate_views:
                from nbvjax.metrics import coverage

                record["coverage"] = coverage(
                    self.mesh, mesh, float(state.volume.voxel_size), n_samples=self.config.n_eval_samples
                )
        return mesh

    def completion_threshold(self, state: ScanState) -> float:
        """t_c = min(t_q, t_q_final_per_area x model area), the area of the model after the last view
        (t_q before any view, or with ``t_q_final_per_area=None``)."""
        cfg = self.config
        area = state.views[-1].get("model_area") if state.views else None
        if cfg.t_q_final_per_area is None or area is None:
            return float(cfg.t_q)
        return float(min(cfg.t_q, cfg.t_q_final_per_area * area))

    def view_threshold(self, state: ScanState) -> float:
        """The quality a view of the current grasp must reach: t_c for the last grasp, else t_q."""
        final = bool(state.grasps and state.grasps[-1].get("final", False))
        return self.completion_threshold(state) if final else float(self.config.t_q)

    def plan_view(self, state: ScanState, *, gain=None, timings: dict | None = None):
        """Alg. 1 for the current grasp of ``state`` (a ``ViewSelection``; the state is not changed): every
        candidate direction not within t_theta of this grasp's views, with the threshold
        ``view_threshold(state)``. ``gain``: a strategy of ``GAINS`` or a gain function (default: the
        configured one). Seconds spent are added to ``timings`` ("planning", "ik") when given."""
        kwargs = self._plan_kwargs(state, self.view_threshold(state))
        if gain is not None:
            kwargs["gain"] = GAIN_OF_STRATEGY.get(gain, gain) if isinstance(gain, str) else gain
        with _Clock(timings if timings is not None else {})("planning"):
            field_ = jax.block_until_ready(surface_field(state.volume))
        used = np.array([v["direction"] for v in state.grasp_views()], np.float64).reshape(-1, 3)
        T_obj_hand = np.linalg.inv(np.asarray(state.T_hand_obj))
        return select_view(
            field_,
            self.sensor,
            self.robot,
            np.asarray(state.q, np.float32),
            T_obj_hand,
            used_directions=used,
            timings=timings,
            **kwargs,
        )

    def _plan_kwargs(self, state: ScanState, t_q: float) -> dict:
        cfg = self.config
        return dict(
            directions=self.directions,
            n_rolls=cfg.n_rolls,
            ranges=cfg.ranges,
            t_theta=cfg.t_theta,
            t_q=t_q,
            alpha_cost=cfg.alpha_cost,
            stride=cfg.stride,
            gain=GAIN_OF_STRATEGY.get(cfg.gain, cfg.gain),
            ik_steps=cfg.ik_steps,
            window=tuple(state.window),
            key=jax.random.PRNGKey(cfg.seed * 100003 + len(state.views)),
        )

    def _lift(self, q_grasp: np.ndarray, clock) -> np.ndarray:
        """Joints that raise the hand ``lift_height`` straight up from ``q_grasp`` (the IK solution nearest
        to ``q_grasp``; solved with the grasp planner's IK batch, so no extra compilation)."""
        from nbvjax.grasps import IK_BATCH, IK_SEEDS, solve_arm
        from nbvjax.kinematics import link_poses
        from nbvjax.robots import HAND_FINGER_JOINTS

        T = np.asarray(link_poses(self.robot, jnp.asarray(q_grasp, jnp.float32), ("bhand_grasp",))[0], np.float64)
        T[2, 3] += self.config.lift_height
        fingers = np.asarray(q_grasp, np.float64)[[self.robot.joint_index(j) for j in HAND_FINGER_JOINTS]]
        with clock("ik"):
            q, ok = solve_arm(
                self.robot,
                np.asarray(q_grasp, np.float32),
                T[None],
                fingers[None],
                float(self.table.top_z),
                IK_BATCH,
                IK_SEEDS,
                self.config.seed,
            )
        if not bool(ok[0]):
            return np.asarray(q_grasp, np.float64)
        q = np.asarray(q[0], np.float64)
        q[self.ptu_index] = self.q_home[self.ptu_index]
        return q

    # --- steps ----------------------------------------------------------------------------------------
    def _initial_grasp(self, state: ScanState) -> None:
        from nbvjax.grasps import initial_grasp

        clock = _Clock(state.timings)
        cfg = self.config
        rng = self._rng(state)
        # Look at the object on the table (the arm folded away), plan the grasp on that one depth image.
        centre = self.T_world_obj_rest[:3, :3] @ (0.5 * self.mesh.bounds.sum(axis=0)) + self.T_world_obj_rest[:3, 3]
        q_look = self.rig.aim_camera(self.q_home, centre)
        with clock("rendering"):
            scene = self.rig.scene(q_look, self.body, T_world_obj=self.T_world_obj_rest, table=self.table)
            frame = render(scene, self.sensor, noise=cfg.noise, rng=rng)
        state.rng_state = rng.bit_generator.state
        # Self-filtering, as on a real robot: pixels on the robot's own links (known from its kinematics)
        # are dropped before planning.
        depth = np.where(np.isin(frame.labels, (HAND, ARM)), 0.0, frame.depth).astype(np.float32)
        with clock("grasping"):
            grasp = initial_grasp(
                depth, frame.T_world_cam, self.sensor, self.robot, self.q_home, sdf=self.truth_sdf_rest, seed=cfg.seed
            )
        if grasp.q_arm is None or not grasp.valid:
            self._finish(state, "the initial grasp is not feasible (no reachable grasp with two finger contacts)")
            raise ScanError(state.stop_reason)
        # The volume: a cube around the object's points seen on the table (object frame), the unseen far
        # side allowed for by the cube's size.
        T_obj_world = np.linalg.inv(self.T_world_obj_rest)
        pts = grasp.points @ T_obj_world[:3, :3].T + T_obj_world[:3, 3]
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        side = 1.25 * float(np.max(hi - lo)) + 2 * cfg.margin
        centre_obj = 0.5 * (lo + hi)
        voxel = side / cfg.grid if cfg.voxel_size is None else cfg.voxel_size
        n = cfg.grid if cfg.voxel_size is None else int(math.ceil(side / voxel))
        lower = centre_obj - n * voxel / 2
        state.volume = Volume.create(lower, lower + n * voxel, voxel)
        radius = 0.5 * math.sqrt(3) * 0.8 * side  # the object's bounding sphere lies well inside the cube's
        state.window = list(sphere_window(radius, min(cfg.ranges), self.sensor.intrinsics, cfg.stride))
        T_world_hand = np.asarray(grasp.T_world_hand, np.float64)
        state.T_hand_obj = _matrix_list(np.linalg.inv(T_world_hand) @ self.T_world_obj_rest)
        q_grasp = np.asarray(grasp.q_arm, np.float64)
        q_grasp[self.ptu_index] = self.q_home[self.ptu_index]
        state.grasps.append(
            dict(
                index=0,
                T_hand_obj=state.T_hand_obj,
                T_obj_hand=_matrix_list(np.linalg.inv(state.T_hand_obj)),
                hand_q=np.asarray(grasp.hand_q, np.float64).tolist(),
                T_world_obj_rest=state.T_world_obj_rest,
                q_grasp=q_grasp.tolist(),
                quality=None,
                score=None,
                first_view=len(state.views),
                candidates=[],
                mode=grasp.mode,
                final=cfg.max_grasps == 1,
            )
        )
        state.q = self._lift(q_grasp, clock).tolist()
        state.phase = "views"

    def _choose(self, state: ScanState, sel) -> int:
        """Index of the direction to take (-1: this grasp is done)."""
        table = sel.table
        eligible = np.asarray(table.allowed) & np.asarray(table.reachable)
        if not eligible.any():
            return -1
        if not state.grasp_views() and not bool(
            np.asarray(state.volume.observed).any() | np.asarray(state.volume.empty).any()
        ):
            # Nothing seen yet: every view is equally informative; take the cheapest (Alg. 1's cost term).
            return int(np.argmin(np.where(eligible, np.asarray(table.motion_cost), np.inf)))
        if self.config.gain != "information":  # no t_q on this gain's scale: take the best while it sees anything
            index = int(sel.index)
            return index if index >= 0 and float(np.asarray(table.quality)[index]) > 0 else -1
        return int(sel.index) if bool(sel.found) else -1

    def _view(self, state: ScanState) -> None:
        cfg = self.config
        clock = _Clock(state.timings)
        if len(state.views) >= cfg.max_views:
            return self._finish(state, f"view limit ({cfg.max_views}) reached")
        if len(state.grasp_views()) >= cfg.max_views_per_grasp:
            state.phase = "regrasp"
            return None
        threshold = self.view_threshold(state)
        sel = self.plan_view(state, timings=state.timings)
        index = self._choose(state, sel)
        if index < 0:
            if not state.views:
                self._finish(state, "no feasible view: no candidate camera pose is reachable with this grasp")
                raise ScanError(state.stop_reason)
            if not state.grasp_views():  # a re-grasp whose views, from the lifted pose, all fall below the threshold
                state.grasps[-1]["no_view"] = True
            state.phase = "regrasp"
            return None
        table = sel.table
        q_to = np.asarray(table.q[index], np.float64)
        frames, duration = self.fuse_motion(state, q_to)
        state.q = q_to.tolist()
        T_obj_cam = np.asarray(table.T_obj_cam[index], np.float64)
        quality = np.asarray(table.quality)
        record = dict(
            index=len(state.views),
            grasp=len(state.grasps) - 1,
            direction=np.asarray(table.directions[index], np.float64).tolist(),
            T_obj_cam=_matrix_list(T_obj_cam),
            T_world_cam=_matrix_list(self.rig.state(q_to).T_world_cam),
            q=state.q,
            quality=float(quality[index]),
            t_q=threshold,
            cost=float(table.motion_cost[index]),
            score=float(table.score[index]),
            trajectory_time=duration,
            frames=frames,
            candidates=dict(
                T_obj_cam=np.asarray(table.T_obj_cam, np.float64).tolist(),
                quality=quality.astype(np.float64).tolist(),
                reachable=np.asarray(table.reachable).tolist(),
                chosen=index,
            ),
        )
        self._record_model(state, record, clock)
        record["timings"] = {k: float(v) for k, v in state.timings.items()}
        state.views.append(record)
        if cfg.stop_coverage is not None and record["coverage"] is not None and record["coverage"] >= cfg.stop_coverage:
            self._finish(state, f"coverage {record['coverage']:.3f} reached the target {cfg.stop_coverage}")

    def _image_current_grasp_to_completion(self, state: ScanState, clock) -> bool:
        """With no re-grasp to take, pick the object up again with the grasp it was just put down from and
        image it down to the completion threshold, if that grasp stopped at t_q above it (eq. (9) only).
        Returns whether it did."""
        current, cfg = state.grasps[-1], self.config
        if (
            cfg.gain != "information"
            or current.get("final")
            or current.get("no_view")
            or self.completion_threshold(state) >= cfg.t_q
            or len(state.grasp_views()) >= cfg.max_views_per_grasp
            or len(state.views) >= cfg.max_views
        ):
            return False
        current["final"] = True
        current["taken_again_at_view"] = len(state.views)
        state.q = self._lift(np.asarray(current["q_grasp"], np.float64), clock).tolist()
        state.phase = "views"
        return True

    def _regrasp(self, state: ScanState) -> None:
        from nbvjax.grasps import candidate_grasps, close_fingers
        from nbvjax.kinematics import set_joints
        from nbvjax.robots import HAND_FINGER_JOINTS

        cfg = self.config
        clock = _Clock(state.timings)
        if len(state.grasps) >= cfg.max_grasps:
            return self._finish(state, f"grasp limit ({cfg.max_grasps}) reached")
        # Put the object back where it was taken: the hand returns to the pose it grasped from.
        current = state.grasps[-1]
        q_place = np.asarray(current["q_grasp"], np.float64)
        state.q = q_place.tolist()
        q_open = np.asarray(
            set_joints(self.robot, jnp.asarray(q_place, jnp.float32), HAND_FINGER_JOINTS, jnp.zeros(4)), np.float64
        )
        with clock("grasping"):
            # A flat or small object may have no legal grasp on the first lattice of approach directions:
            # one denser lattice (twice the directions) before giving up.
            for n_approaches in (cfg.n_grasp_approaches, 2 * cfg.n_grasp_approaches):
                grasps = candidate_grasps(
                    state.volume,
                    self.T_world_obj_rest,
                    self.robot,
                    q_open,
                    table_z=self.table.top_z,
                    n_approaches=n_approaches,
                    n_rolls=cfg.n_grasp_rolls,
                    top_k=cfg.top_grasps,
                    seed=cfg.seed + len(state.grasps),
                )
                if grasps:
                    break
        if not grasps:
            if self._image_current_grasp_to_completion(state, clock):
                return None
            return self._finish(state, "no legal re-grasp on the partial model")
        q_grasps = np.stack([np.asarray(g.q_arm, np.float64) for g in grasps])
        q_grasps[:, self.ptu_index] = self.q_home[self.ptu_index]
        T_obj_hands = np.stack([np.asarray(g.T_obj_hand, np.float64) for g in grasps])
        with clock("planning"):
            field_ = jax.block_until_ready(surface_field(state.volume))
        # Only eq. (9) is on t_q's scale; another strategy re-grasps, like it takes views, while it sees anything.
        threshold = self.completion_threshold(state) if cfg.gain == "information" else SEES_ANYTHING
        choice = select_grasp(
            field_,
            self.sensor,
            self.robot,
            q_grasps.astype(np.float32),
            T_obj_hands,
            timings=state.timings,
            **self._plan_kwargs(state, threshold),
        )
        quality, score = np.asarray(choice.quality, np.float64), np.asarray(choice.score, np.float64)
        candidates = [
            dict(
                T_obj_hand=_matrix_list(g.T_obj_hand),
                hand_q=np.asarray(g.hand_q).tolist(),
                stability=float(g.score),
                quality=float(quality[k]),
                score=float(score[k]) if np.isfinite(score[k]) else None,
            )
            for k, g in enumerate(grasps)
        ]
        if not bool(choice.found):
            state.grasps[-1]["next_candidates"] = candidates
            if self._image_current_grasp_to_completion(state, clock):
                return None
            if cfg.gain != "information":
                return self._finish(state, "no candidate grasp sees anything new")
            return self._finish(
                state,
                "no candidate grasp reaches t_q: the model is complete"
                if threshold >= cfg.t_q
                else f"no candidate grasp reaches the completion threshold t_c = {threshold:.2e}: "
                "the model is complete",
            )
        k = int(choice.index)
        g = grasps[k]
        # Execute: the real fingers close on the true object (they may stop elsewhere than planned).
        T_world_hand = self.T_world_obj_rest @ np.asarray(g.T_obj_hand, np.float64)
        with clock("grasping"):
            hand_q = close_fingers(
                self.robot, q_grasps[k], T_world_hand, self.truth_sdf_rest, spread=float(g.hand_q[0])
            )
        q_grasp = np.asarray(
            set_joints(
                self.robot, jnp.asarray(q_grasps[k], jnp.float32), HAND_FINGER_JOINTS, jnp.asarray(hand_q, jnp.float32)
            ),
            np.float64,
        )
        state.T_hand_obj = _matrix_list(np.linalg.inv(np.asarray(g.T_obj_hand, np.float64)))
        state.grasps.append(
            dict(
                index=len(state.grasps),
                T_hand_obj=state.T_hand_obj,
                T_obj_hand=_matrix_list(g.T_obj_hand),
                hand_q=np.asarray(hand_q, np.float64).tolist(),
                T_world_obj_rest=state.T_world_obj_rest,
                q_grasp=q_grasp.tolist(),
                quality=float(quality[k]),
                score=float(score[k]),
                first_view=len(state.views),
                candidates=candidates,
                chosen=k,
                mode="regrasp",
                threshold=threshold,
                final=len(state.grasps) + 1 >= cfg.max_grasps or float(quality[k]) < cfg.t_q,
            )
        )
        state.q = self._lift(q_grasp, clock).tolist()
        state.phase = "views"


# --- saving and resuming --------------------------------------------------------------------------------
def _config_dict(config: ScanConfig) -> dict:
    d = asdict(config)
    d["ranges"] = list(config.ranges)
    d["object_xy"] = list(config.object_xy)
    return d


def _config_from(d: dict) -> ScanConfig:
    d = dict(d)
    d["ranges"] = tuple(d["ranges"])
    d["object_xy"] = tuple(d["object_xy"])
    return ScanConfig(**d)


def save_state(state: ScanState, state_dir) -> None:
    """Write ``state`` to ``state_dir`` (``volume.npz`` bit for bit and ``scan_state.json``)."""
    state_dir = Path(state_dir)
    state_dir.mkdir(parents=True, exist_ok=True)
    if state.volume is not None:
        state.volume.save(state_dir / "volume.npz")
    doc = {k: v for k, v in vars(state).items() if k not in ("volume", "config")}
    doc["config"] = _config_dict(state.config)
    doc["version"] = STATE_VERSION
    doc["has_volume"] = state.volume is not None
    tmp = state_dir / "scan_state.json.tmp"
    tmp.write_text(json.dumps(doc))
    tmp.replace(state_dir / "scan_state.json")


def load_state(state_dir) -> ScanState:
    """Read a state written by :func:`save_state` (ValueError if missing or malformed)."""
    state_dir = Path(state_dir)
    path = state_dir / "scan_state.json"
    require(path.is_file(), f"no saved scan state at {str(path)!r}")
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"{str(path)!r} is not valid JSON: {error}") from error
    require(
        doc.get("version") == STATE_VERSION,
        f"{str(path)!r} has state version {doc.get('version')!r}, expected {STATE_VERSION}",
    )
    volume = Volume.load(state_dir / "volume.npz") if doc.pop("has_volume") else None
    doc.pop("version")
    config = _config_from(doc.pop("config"))
    return ScanState(config=config, volume=volume, **doc)


# --- one call: a whole scan, written to a run directory ---------------------------------------------------
@dataclass
class ScanResult:
    """A finished scan: its state (history inside), the final mesh, metrics against the ground truth
    (``nbvjax.metrics.evaluate``: coverage, chamfer_mm, fscore_2mm, ...) and the run directory (or None)."""

    state: ScanState
    mesh: ConfidenceMesh
    metrics: dict
    out: Path | None


def run_scan(
    obj="box",
    config: ScanConfig = ScanConfig(),
    *,
    out=None,
    resume: bool = False,
    progress: bool = False,
    scanner: Scanner | None = None,
) -> ScanResult:
    """Scan ``obj`` (procedural name, mesh path or Trimesh) in simulation from start to finish.

    With ``out`` the run directory (``nbvjax.rundir`` layout) is written after every step, so an
    interrupted scan keeps what it did; ``resume=True`` continues the scan saved there (same settings
    required) and gives the same result as an uninterrupted one. ``progress`` shows a tqdm bar over views.
    Raises ValueError for a bad object (missing, not a mesh, too large to hold) and :class:`ScanError`
    when the scan cannot go on (after saving).
    """
    from nbvjax.metrics import evaluate
    from nbvjax.report import write_run

    out = None if out is None else Path(out)
    if resume:
        require(out is not None, "resume needs the run directory (out)")
        state = load_state(out / "state")
        require(state.config == config, f"the scan saved in {str(out)!r} used other settings: {state.config}")
        require(
            state.object_spec is None
            or obj is None
            or str(obj) == state.object_spec
            or _object_name(obj) == state.object_name,
            f"the scan saved in {str(out)!r} is of {state.object_spec!r}, not {obj!r}",
        )
        obj = state.object_spec if obj is None else obj
    scanner = Scanner(obj, config) if scanner is None else scanner
    state = scanner.new_state() if not resume else state
    names = scanner.robot.joint_names
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=config.max_views, initial=len(state.views), unit="view", desc=f"scan {scanner.object_name}")

    def on_step(st: ScanState) -> None:
        if bar is not None:
            bar.n = len(st.views)
            last = st.views[-1] if st.views else {}
            bar.set_postfix(grasp=len(st.grasps), q=f"{last.get('quality', 0.0):.3f}", coverage=last.get("coverage"))
            bar.refresh()
        if out is not None:
            write_run(out, st, names, mesh=scanner.last_mesh, seconds=st.seconds)
            scanner.last_mesh = None

    try:
        state = scanner.run(state, on_step=on_step)
    except ScanError:
        if out is not None:
            write_run(out, state, names, mesh=scanner.last_mesh, seconds=state.seconds, plots=True)
        raise
    finally:
        if bar is not None:
            bar.close()
    clock, start = _Clock(state.timings), time.perf_counter()
    with clock("evaluation"):
        mesh = extract_mesh(state.volume)
        metrics = evaluate(scanner.mesh, mesh, float(state.volume.voxel_size), n_samples=config.n_eval_samples)
    state.seconds += time.perf_counter() - start
    if out is not None:
        write_run(out, state, names, mesh=mesh, metrics=metrics, seconds=state.seconds, plots=True)
    return ScanResult(state, mesh, metrics, out)
