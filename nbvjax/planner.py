"""Next best view of a grasped object: Alg. 1 of the paper, every candidate in one jitted call.

For every viewing direction (at least ``t_theta`` from used views) x roll x range, the camera pose
``T_obj_cam`` looks at the object centre ``x_obj`` (the centre of the surface's bounding box) from that
range. The object is held, so the camera pose fixes where the hand must be:
``T_root_grasp = T_root_cam . T_cam_obj . T_obj_hand`` with ``T_root_cam`` the (fixed) camera link in the
robot's root frame at the current joints. Batched IK on the arm for the hand link gives feasibility and
joints; ``cost`` is the estimated trajectory time from the current joints. Per direction the first range
(0.7 m, then the fallbacks) with any feasible roll is used, and among its feasible rolls the one with the
least cost (Alg. 1, line 7). Its quality q is eq. (9) (``nbvjax.gain``), with the hand/wrist occluder
posed at that candidate's own IK configuration when a robot is given; ``score = q - alpha_cost * cost``;
the best score among candidates with q >= t_q wins (lines 12-14).

Frames: object frame for views and the volume, the robot's root frame for IK; metres, radians, seconds.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from nbvjax._checks import as_float_array, check_rigid, require
from nbvjax.gain import (
    DEFAULT_T_HAND,
    GAIN_FUNCTIONS,
    GainFunction,
    evaluate_poses,
    occluder_is_batched,
    resolve_gain,
    window_shape,
)
from nbvjax.geometry import Occluder, transform_occluder
from nbvjax.raycast import DEFAULT_BISECT, DEFAULT_STEP, PROJECTOR_OFFSET, SurfaceField, surface_field
from nbvjax.sensor import DepthSensor
from nbvjax.views import DEFAULT_RANGES, T_THETA, angular_filter, candidate_poses, fibonacci_directions, rolls
from nbvjax.volume import Volume

if TYPE_CHECKING:
    from nbvjax.kinematics import Robot

__all__ = [
    "ALPHA_COST",
    "DEFAULT_CONFIG",
    "T_Q",
    "CandidateTable",
    "GraspSelection",
    "IKReach",
    "ManipulatorOccluder",
    "PlanConfig",
    "ViewSelection",
    "select_grasp",
    "select_view",
]

T_Q = 0.005  # the paper's termination threshold on quality
ALPHA_COST = 0.0005  # per second of estimated trajectory time


# --- the options select_view and select_grasp share ------------------------------------------------------
def _is_int(value) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


@dataclasses.dataclass(frozen=True)
class PlanConfig:
    """The planner's options, shared by :func:`select_view` and :func:`select_grasp` (frozen, hashable).

    Build one with keyword arguments and reuse it for a whole scan; ``config.replace(t_q=0.0)`` gives a
    copy with some options changed. Invalid values raise a ValueError naming the field.
    """

    n_directions: int = 256
    """Number of Fibonacci viewing directions when no explicit ``directions`` are given (>= 1)."""
    n_rolls: int = 8
    """Number of rolls about the optical axis per direction, evenly spaced in [0, 2 pi) (>= 1)."""
    ranges: tuple[float, ...] = DEFAULT_RANGES
    """Camera-to-object-centre distances (m, > 0), the first preferred, the rest fallbacks where IK fails."""
    t_theta: float = T_THETA
    """Alg. 1's angular threshold (rad, in [0, pi]): directions closer than this to a used one are skipped."""
    t_q: float = T_Q
    """Termination threshold on a view's quality (eq. (9), nats m^2, >= 0): no view reaching it means done."""
    alpha_cost: float = ALPHA_COST
    """Weight of the motion cost in ``score = q - alpha_cost * cost`` (nats m^2 per second, >= 0)."""
    stride: int = 8
    """One gain ray per ``stride`` x ``stride`` pixel block (>= 1)."""
    t_hand: float = DEFAULT_T_HAND
    """Hits within this distance (m, >= 0) of the hand/arm occluder do not count (criterion 3)."""
    gain: str | GainFunction = "information"
    """The view-quality function: a name of ``nbvjax.gain.GAIN_FUNCTIONS`` or a callable (terms, key) -> q."""
    hand_link: str = "bhand_grasp"
    """The robot link whose pose in the object frame is ``T_obj_hand`` (the grasp frame)."""
    camera_link: str = "camera_optical_frame"
    """The robot link of the (fixed) depth camera's optical frame."""
    ik_steps: int = 30
    """Levenberg-Marquardt steps per IK attempt (>= 1)."""
    chunk: int = 64
    """At most this many candidate views have their gains evaluated at once (memory bound, >= 1)."""
    window: tuple[int, int] | str | None = "auto"
    """The static ray window: "auto" (covering the surface's bounding sphere from the nearest range; its
    size may change as the surface grows, which recompiles), None (every strided pixel) or (rows, cols)
    of strided rays (fixed: one compilation for a whole scan)."""

    def __post_init__(self):
        for name in ("n_directions", "n_rolls", "stride", "ik_steps", "chunk"):
            value = getattr(self, name)
            require(_is_int(value) and value >= 1, f"{name} must be an integer >= 1, got {value!r}")
            object.__setattr__(self, name, int(value))
        ranges = np.asarray(self.ranges)
        require(
            ranges.ndim == 1 and ranges.shape[0] > 0 and ranges.dtype.kind in "iuf",
            f"ranges must be a non-empty sequence of distances (m), got {self.ranges!r}",
        )
        require(
            bool(np.all(np.isfinite(ranges))) and bool(np.all(ranges > 0)),
            f"ranges must be positive distances, got {self.ranges!r}",
        )
        object.__setattr__(self, "ranges", tuple(float(r) for r in ranges))
        for name in ("t_theta", "t_q", "alpha_cost", "t_hand"):
            value = getattr(self, name)
            require(
                isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool),
                f"{name} must be a number, got {value!r}",
            )
            require(np.isfinite(value) and value >= 0, f"{name} must be finite and >= 0, got {value}")
            object.__setattr__(self, name, float(value))
        require(self.t_theta <= math.pi, f"t_theta must be an angle in [0, pi], got {self.t_theta}")
        require(
            callable(self.gain) or self.gain in GAIN_FUNCTIONS,
            f"unknown gain {self.gain!r}; choose one of {sorted(GAIN_FUNCTIONS)} or pass a callable",
        )
        for name in ("hand_link", "camera_link"):
            value = getattr(self, name)
            require(isinstance(value, str) and value, f"{name} must be a link name, got {value!r}")
        object.__setattr__(self, "window", _checked_window(self.window))

    def replace(self, **options) -> PlanConfig:
        """A copy with the given fields changed; an unknown name raises a TypeError listing the fields."""
        names = [f.name for f in dataclasses.fields(self)]
        unknown = sorted(set(options) - set(names))
        if unknown:
            raise TypeError(f"unknown planner option(s) {', '.join(unknown)}; the options are {', '.join(names)}")
        return dataclasses.replace(self, **options) if options else self


def _checked_window(window):
    if window is None or (isinstance(window, str) and window == "auto"):
        return window
    require(
        not isinstance(window, str) and len(window) == 2 and all(_is_int(w) and int(w) >= 1 for w in window),
        f"window must be 'auto', None or (rows, cols) of positive integers, got {window!r}",
    )
    return (int(window[0]), int(window[1]))


DEFAULT_CONFIG = PlanConfig()


def _configured(config: PlanConfig, options: dict) -> PlanConfig:
    require(isinstance(config, PlanConfig), f"config must be a PlanConfig, got {type(config).__name__}")
    return config.replace(**options)


class CandidateTable(eqx.Module):
    """Every candidate of one ``select_view`` call (D directions, R rolls, G ranges).

    Per (direction, roll, range): ``feasible`` (IK success), ``cost`` (s; inf where infeasible) and
    ``q_ik`` (joints). Per direction, for its chosen (roll, range): ``allowed`` (passes the t_theta
    filter), ``reachable``, ``roll``/``range``/``T_obj_cam`` (4x4), ``q`` (joints), ``quality``,
    ``motion_cost`` and ``score`` (-inf where not eligible).
    """

    directions: Float[Array, "d 3"]
    rolls: Float[Array, " r"]
    ranges: Float[Array, " g"]
    feasible: Bool[Array, "d r g"]
    cost: Float[Array, "d r g"]
    q_ik: Float[Array, "d r g dof"]
    allowed: Bool[Array, " d"]
    reachable: Bool[Array, " d"]
    roll: Float[Array, " d"]
    range: Float[Array, " d"]
    T_obj_cam: Float[Array, "d 4 4"]
    q: Float[Array, "d dof"]
    quality: Float[Array, " d"]
    motion_cost: Float[Array, " d"]
    score: Float[Array, " d"]


class ViewSelection(eqx.Module):
    """The result of Alg. 1. ``found`` is False when no candidate has q >= t_q (imaging is complete for
    this grasp); the other fields then describe the best-quality reachable candidate (or index -1)."""

    found: Bool[Array, ""]
    index: Int[Array, ""]  # direction index into the table
    T_obj_cam: Float[Array, "4 4"]
    q: Float[Array, " dof"]  # joints to move to (the IK solution)
    quality: Float[Array, ""]
    score: Float[Array, ""]
    cost: Float[Array, ""]
    table: CandidateTable


class _PerCall(NamedTuple):
    """select_view's per-call arguments (as opposed to the options of ``PlanConfig``)."""

    occluder: Occluder | None
    occluder_fn: Callable | str | None
    directions: Any
    used_directions: Any
    ik_seeds: Any
    reach: Callable | None
    devices: Any
    key: Any
    timings: dict | None


def select_view(
    field: SurfaceField | Volume,
    sensor: DepthSensor,
    robot=None,
    q_current=None,
    T_obj_hand=None,
    *,
    config: PlanConfig = DEFAULT_CONFIG,
    occluder: Occluder | None = None,
    occluder_fn: Callable | str | None = "auto",
    directions=None,
    used_directions=None,
    ik_seeds=None,
    reach: Callable | None = None,
    devices=None,
    key=None,
    timings: dict | None = None,
    **options,
) -> ViewSelection:
    """Choose the next best view (Alg. 1) over every direction x roll x range at once.

    Args:
        field: a ``SurfaceField`` (or a ``Volume``, converted with ``surface_field``).
        sensor: the depth camera model.
        robot: an ``nbvjax.kinematics.Robot`` (e.g. the bundled WAM rig) or None. With None every
            candidate is reachable at zero cost (pure view-quality planning; the object frame is then
            the root frame) unless ``reach`` is given.
        q_current: current joints (dof,) (with a robot).
        T_obj_hand: pose of ``config.hand_link`` in the object frame (4x4 or SE3), Alg. 1's T_hand.
        config: the planner's options (:class:`PlanConfig`: directions, rolls, ranges, thresholds, gain,
            links, IK steps, ray window).
        occluder: the hand model in the object frame (Alg. 1, line 3), used for every candidate when no
            per-candidate occluder is available.
        occluder_fn: "auto" (with a robot: ``manipulator_occluder(robot, q)``, the hand and wrist at each
            candidate's own IK joints), None (use ``occluder``), or a callable q -> Occluder in the root
            frame.
        directions: (D, 3) viewing directions (default: ``config.n_directions`` Fibonacci directions).
        used_directions: (M, 3) viewing directions already used (t_theta filter).
        ik_seeds: (S, dof) IK seeds (default: ``q_current``).
        reach: instead of IK, a callable ``T_root_grasp (N,) SE3 -> (feasible (N,), cost (N,), q (N, dof))``.
        devices: devices to shard the candidate directions over (default: all local devices).
        key: PRNG key of random gains (default ``PRNGKey(0)``).
        timings: a dict to which the seconds spent in IK (``"ik"``) and in view quality (``"planning"``)
            are added (the two stages then block until done).
        **options: fields of ``config`` to override for this call (``stride=4, t_q=0.0``).

    Raises ValueError for bad inputs (no directions, non-finite or non-rigid poses, unknown links) and
    TypeError for an unknown option.
    """
    config = _configured(config, options)
    call = _PerCall(occluder, occluder_fn, directions, used_directions, ik_seeds, reach, devices, key, timings)
    return _select_one(_as_surface_field(field), sensor, robot, q_current, T_obj_hand, config, call)


# --- Alg. 1 for one grasp: inputs, reachability, the ray window, then the two jitted stages ---------------
def _as_surface_field(field) -> SurfaceField:
    if isinstance(field, Volume):
        field = surface_field(field)
    require(isinstance(field, SurfaceField), f"field must be a SurfaceField or Volume, got {type(field).__name__}")
    return field


class _Candidates(NamedTuple):
    """The candidate set: D viewing directions, R rolls, G ranges, and which directions pass t_theta."""

    dirs: Array  # (D, 3)
    rolls: Array  # (R,)
    ranges: Array  # (G,)
    allowed: Array  # (D,)


def _candidate_set(config: PlanConfig, directions, used_directions) -> _Candidates:
    dirs = (
        fibonacci_directions(config.n_directions)
        if directions is None
        else jnp.asarray(as_float_array(directions, "directions", (-1, 3)), jnp.float32)
    )
    require(dirs.shape[0] > 0, "no candidate viewing directions (directions is empty)")
    require(
        bool(jnp.all(jnp.isfinite(dirs))) and bool(jnp.all(jnp.linalg.norm(dirs, axis=-1) > 0)),
        "directions must be finite and non-zero",
    )
    roll_values = rolls(config.n_rolls)
    ranges = jnp.asarray(np.asarray(config.ranges, np.float32))
    used = (
        jnp.zeros((0, 3), jnp.float32)
        if used_directions is None
        else jnp.asarray(as_float_array(used_directions, "used_directions", (-1, 3)), jnp.float32)
    )
    return _Candidates(dirs, roll_values, ranges, angular_filter(dirs, used, config.t_theta))


class _Reach(NamedTuple):
    """How candidates are reached: ``fn(T_root_grasp, q0) -> (feasible, cost, q)``, the camera's root pose,
    the current joints and the per-candidate occluder function (None: one fixed occluder)."""

    fn: eqx.Module
    T_root_cam: jaxlie.SE3
    q0: Array
    occluder_fn: Callable | None


def _robot_reach(robot, q_current, T_obj_hand, ik_seeds, occluder_fn, config: PlanConfig) -> _Reach:
    """Batched IK of ``config.hand_link`` from ``q_current``; occluder "auto": the robot's hand and wrist."""
    from nbvjax.kinematics import Robot, forward_kinematics

    require(isinstance(robot, Robot), f"robot must be an nbvjax.kinematics.Robot, got {type(robot).__name__}")
    require(q_current is not None and T_obj_hand is not None, "with a robot, q_current and T_obj_hand are required")
    q0 = jnp.asarray(as_float_array(q_current, "q_current", (robot.num_joints,)), jnp.float32)
    require(bool(jnp.all(jnp.isfinite(q0))), "q_current must be finite")
    T_root_cam = jaxlie.SE3.from_matrix(forward_kinematics(robot, q0)[robot.link_index(config.camera_link)])
    robot.link_index(config.hand_link)
    seeds = (
        None
        if ik_seeds is None
        else jnp.asarray(as_float_array(ik_seeds, "ik_seeds", (-1, robot.num_joints)), jnp.float32)
    )
    if occluder_fn == "auto":
        occluder_fn = ManipulatorOccluder(robot)
    free = robot.chain_joints(config.hand_link)
    return _Reach(IKReach(robot, seeds, config.hand_link, free, config.ik_steps), T_root_cam, q0, occluder_fn)


def _free_reach(occluder_fn) -> _Reach:
    """No robot: every candidate is reachable at zero cost; the object frame is the root frame."""
    occluder_fn = None if occluder_fn == "auto" else occluder_fn
    return _Reach(_Everywhere(), jaxlie.SE3.identity(), jnp.zeros((0,), jnp.float32), occluder_fn)


def _ray_window(field: SurfaceField, sensor: DepthSensor, cands: _Candidates, config: PlanConfig):
    """The static ray window of the gains (host side, from the field's bounding sphere and the ranges)."""
    rows, cols = sensor.intrinsics.strided_shape(config.stride)
    window = config.window
    if window == "auto":
        probe = candidate_poses(cands.dirs[:1], jnp.zeros(1), jnp.min(cands.ranges)[None], field.center)
        window = window_shape(field, probe.as_matrix().reshape(-1, 4, 4), sensor.intrinsics, config.stride)
        if not bool(field.has_surface):
            window = (min(rows, 4), min(cols, 4))
        return window
    if window is None:
        return rows, cols
    return min(window[0], rows), min(window[1], cols)


def _select_one(field, sensor, robot, q_current, T_obj_hand, config: PlanConfig, call: _PerCall) -> ViewSelection:
    """Alg. 1 for one grasp (hand pose ``T_obj_hand``, joints ``q_current``): check, reach, score."""
    field = _as_surface_field(field)
    require(isinstance(sensor, DepthSensor), f"sensor must be a DepthSensor, got {type(sensor).__name__}")
    cands = _candidate_set(config, call.directions, call.used_directions)
    if call.occluder is not None:
        require(
            isinstance(call.occluder, Occluder) and not occluder_is_batched(call.occluder),
            "occluder must be one unbatched Occluder",
        )
    gain_fn = resolve_gain(config.gain)
    if robot is not None:
        reach = _robot_reach(robot, q_current, T_obj_hand, call.ik_seeds, call.occluder_fn, config)
    else:
        reach = _free_reach(call.occluder_fn)
    T_oh = jaxlie.SE3.identity() if T_obj_hand is None else check_rigid(T_obj_hand, "T_obj_hand")
    if call.reach is not None:
        reach = reach._replace(fn=_UserReach(call.reach))
    window = _ray_window(field, sensor, cands, config)
    devices = tuple(jax.devices() if call.devices is None else call.devices)
    key = jax.random.PRNGKey(0) if call.key is None else call.key
    st = _Static(reach.occluder_fn, gain_fn, config.stride, window, config.chunk, devices)
    consts = (jnp.float32(config.t_q), jnp.float32(config.alpha_cost), jnp.float32(config.t_hand))
    return _run_stages(field, sensor, cands, reach, T_oh, call.occluder, key, consts, st, call.timings)


def _run_stages(field, sensor, cands, reach: _Reach, T_oh, occluder, key, consts, st, timings) -> ViewSelection:
    """Two jitted stages, so that callers can time IK and view quality apart (``timings``)."""
    clock = time.perf_counter()
    T_root_cam7, T_oh7 = reach.T_root_cam.wxyz_xyz, T_oh.wxyz_xyz
    reached = _reach_jit(cands.dirs, cands.rolls, cands.ranges, field.center, T_root_cam7, T_oh7, reach.q0, reach.fn)
    clock = _add_time(timings, "ik", reached, clock)
    out = _quality_jit(field, sensor, cands, occluder, key, reached, consts, st)
    _add_time(timings, "planning", out, clock)
    return out


def _add_time(timings: dict | None, name: str, result, clock: float) -> float:
    """Block on ``result`` and add the seconds since ``clock`` to ``timings[name]`` (when timing)."""
    if timings is None:
        return clock
    jax.block_until_ready(result)
    timings[name] = timings.get(name, 0.0) + time.perf_counter() - clock
    return time.perf_counter()


class IKReach(eqx.Module):
    """Reachability by batched IK of ``hand_link`` on the arm chain, cost = trajectory time from ``q0``.

    Called with grasp-frame targets in the root frame (N,) and the current joints ``q0`` (dof,); seeds
    default to ``q0`` itself. Returns (feasible (N,), cost (N,) s, q (N, dof))."""

    robot: Robot
    seeds: Array | None
    hand_link: str = eqx.field(static=True)
    free: tuple[str, ...] = eqx.field(static=True)
    steps: int = eqx.field(static=True)

    def __call__(self, T_root_grasp: jaxlie.SE3, q0):
        from nbvjax.kinematics import solve_ik, trajectory_time

        seeds = q0[None] if self.seeds is None else self.seeds
        res = solve_ik(
            self.robot,
            self.hand_link,
            T_root_grasp,
            seeds,
            q_fixed=q0,
            free_joints=self.free,
            q_reference=q0,
            max_steps=self.steps,
        )
        cost = trajectory_time(self.robot, jnp.broadcast_to(q0, res.q.shape), res.q, joints=self.free)
        return res.success, cost, res.q


class ManipulatorOccluder(eqx.Module):
    """q -> the hand and wrist of ``robot`` at q (root frame), for per-candidate occlusion."""

    robot: Robot

    def __call__(self, q):
        from nbvjax.geometry.manipulator import manipulator_occluder

        return manipulator_occluder(self.robot, q)


class _Everywhere(eqx.Module):
    def __call__(self, T, q0):
        n = T.get_batch_axes()
        return jnp.ones(n, bool), jnp.zeros(n, jnp.float32), jnp.zeros(n + (0,), jnp.float32)


class _UserReach(eqx.Module):
    fn: Callable = eqx.field(static=True)

    def __call__(self, T, q0):
        return self.fn(T)


class _Static(eqx.Module):
    occluder_fn: Callable | None
    gain_fn: Callable = eqx.field(static=True)
    stride: int = eqx.field(static=True)
    window: tuple = eqx.field(static=True)
    chunk: int = eqx.field(static=True)
    devices: tuple = eqx.field(static=True)


class _Reached(eqx.Module):
    """Per (grasp,) direction: the chosen roll/range, its pose, joints, cost; plus the full IK table."""

    T_obj_cam: Array  # (..., D, R, G, 7)
    T_root_obj: Array  # (..., D, R, G, 7)
    feasible: Array
    cost: Array
    q_ik: Array
    r_idx: Array
    g_idx: Array
    reachable: Array


def _reach_one(dirs, roll_values, ranges, center, T_root_cam7, T_obj_hand7, q0, reach_fn):
    D, R, G = dirs.shape[0], roll_values.shape[0], ranges.shape[0]
    T_obj_cam = candidate_poses(dirs, roll_values, ranges, center)  # (D, R, G)
    # The object moves with the hand; the camera stays: T_root_obj = T_root_cam . T_cam_obj.
    T_root_obj = jaxlie.SE3(T_root_cam7) @ T_obj_cam.inverse()
    T_root_grasp = T_root_obj @ jaxlie.SE3(T_obj_hand7)
    feasible, cost, q_ik = reach_fn(jaxlie.SE3(T_root_grasp.wxyz_xyz.reshape(-1, 7)), q0)
    feasible = feasible.reshape(D, R, G)
    cost = jnp.where(feasible, cost.reshape(D, R, G), jnp.inf)
    q_ik = q_ik.reshape(D, R, G, -1)
    # Per direction: the first range with a feasible roll, then the cheapest feasible roll there.
    any_at_range = jnp.any(feasible, axis=1)  # (D, G)
    g_idx = jnp.argmax(any_at_range, axis=1)  # first True (0 if none)
    reachable = jnp.any(any_at_range, axis=1)
    cost_at = jnp.take_along_axis(cost, g_idx[:, None, None], axis=2)[:, :, 0]  # (D, R)
    r_idx = jnp.argmin(cost_at, axis=1)
    return _Reached(T_obj_cam.wxyz_xyz, T_root_obj.wxyz_xyz, feasible, cost, q_ik, r_idx, g_idx, reachable)


@eqx.filter_jit
def _reach_jit(dirs, roll_values, ranges, center, T_root_cam7, T_obj_hand7, q0, reach_fn):
    return _reach_one(dirs, roll_values, ranges, center, T_root_cam7, T_obj_hand7, q0, reach_fn)


class _Chosen(NamedTuple):
    """Per direction, its chosen (roll, range) candidate: camera pose and root-to-object pose (wxyz_xyz),
    joints and motion cost (inf where unreachable)."""

    T_obj_cam7: Array  # (D, 7)
    T_root_obj7: Array  # (D, 7)
    q: Array  # (D, dof)
    cost: Array  # (D,)


def _chosen_candidates(reached: _Reached) -> _Chosen:
    ar = jnp.arange(reached.r_idx.shape[0])

    def pick(x):  # (D, R, G, ...) -> (D, ...) at each direction's chosen roll and range
        return x[ar, reached.r_idx, reached.g_idx]

    cost = jnp.where(reached.reachable, pick(reached.cost), jnp.inf)
    return _Chosen(pick(reached.T_obj_cam), pick(reached.T_root_obj), pick(reached.q_ik), cost)


def _candidate_occluders(chosen: _Chosen, occluder, st: _Static):
    """The occluder per candidate (hand and wrist at its own IK joints, object frame) and whether it is
    batched; without an occluder function, the one fixed ``occluder``."""
    occluder_fn = st.occluder_fn
    if occluder_fn is None:
        return occluder, False
    n = chosen.T_obj_cam7.shape[0]
    T_obj_root = jaxlie.SE3(chosen.T_root_obj7.reshape(-1, 7)).inverse()
    occ = jax.vmap(lambda T, q: transform_occluder(jaxlie.SE3(T), occluder_fn(q)))(
        T_obj_root.wxyz_xyz, chosen.q.reshape(n, -1)
    )
    return occ, True


@eqx.filter_jit
def _quality_jit(field, sensor, cands: _Candidates, occluder, key, reached: _Reached, consts, st: _Static):
    """Eq. (9) of every direction's chosen candidate, the scores and the winner (Alg. 1, lines 11-14)."""
    t_q, alpha_cost, t_hand = consts
    chosen = _chosen_candidates(reached)
    occ, batched = _candidate_occluders(chosen, occluder, st)
    eligible = cands.allowed & reached.reachable
    quality = _sharded_gains(field, chosen.T_obj_cam7.reshape(-1, 7), sensor, occ, batched, t_hand, key, st)
    quality = jnp.where(eligible, quality, 0.0)
    motion = jnp.where(reached.reachable, chosen.cost, 0.0)
    score = jnp.where(eligible & (quality >= t_q), quality - alpha_cost * motion, -jnp.inf)
    return _view_selection(cands, reached, chosen, eligible, quality, score)


def _view_selection(cands: _Candidates, reached: _Reached, chosen: _Chosen, eligible, quality, score):
    """The best score wins; without one >= t_q, the best-quality eligible candidate (or index -1)."""
    best = jnp.argmax(score)
    found = jnp.isfinite(score[best])
    fallback = jnp.argmax(jnp.where(eligible, quality, -1.0))
    index = jnp.where(found, best, jnp.where(jnp.any(eligible), fallback, -1))
    safe = jnp.maximum(index, 0)
    T_mats = jaxlie.SE3(chosen.T_obj_cam7).as_matrix()
    table = CandidateTable(
        directions=cands.dirs,
        rolls=cands.rolls,
        ranges=cands.ranges,
        feasible=reached.feasible,
        cost=reached.cost,
        q_ik=reached.q_ik,
        allowed=cands.allowed,
        reachable=reached.reachable,
        roll=cands.rolls[reached.r_idx],
        range=cands.ranges[reached.g_idx],
        T_obj_cam=T_mats,
        q=chosen.q,
        quality=quality,
        motion_cost=chosen.cost,
        score=score,
    )
    return ViewSelection(
        found=found,
        index=index,
        T_obj_cam=T_mats[safe],
        q=chosen.q[safe],
        quality=quality[safe] * (index >= 0),
        score=score[safe],
        cost=chosen.cost[safe],
        table=table,
    )


def _sharded_gains(field, poses7, sensor, occ, batched, t_hand, key, st: _Static):
    """Eq. (9) for every chosen candidate; the candidate axis is sharded over ``st.devices``."""
    D = poses7.shape[0]

    def run(p, o, k):
        return evaluate_poses(
            field,
            p,
            sensor,
            o,
            t_hand,
            k,
            st.gain_fn,
            batched,
            st.stride,
            st.window,
            st.chunk,
            DEFAULT_STEP,
            DEFAULT_BISECT,
            PROJECTOR_OFFSET,
        )

    n = len(st.devices)
    if n <= 1:
        return run(poses7, occ, key)
    from jax.sharding import Mesh
    from jax.sharding import PartitionSpec as P

    pad = (-D) % n
    if pad:
        poses7 = jnp.concatenate([poses7, jnp.repeat(poses7[-1:], pad, axis=0)])
        if batched:
            occ = jax.tree_util.tree_map(lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]), occ)
    mesh = Mesh(np.array(st.devices), ("c",))
    keys = jax.random.split(key, n)
    occ_spec = jax.tree_util.tree_map(lambda _: P("c") if batched else P(), occ)

    def shard_fn(p, o, k):
        return run(p, o, k[0])

    out = jax.shard_map(shard_fn, mesh=mesh, in_specs=(P("c"), occ_spec, P("c")), out_specs=P("c"), check_vma=False)(
        poses7, occ, keys
    )
    return out[:D]


class GraspSelection(eqx.Module):
    """The result of Sec. IV's re-grasp choice over K candidate grasps.

    ``views`` is Alg. 1's ``ViewSelection`` for every grasp (leading axis K): the best view each grasp
    allows with its own hand model. ``quality``/``score`` (K,) are those views' q and q - alpha cost
    (score -inf where no view reaches t_q). ``found`` is False when no grasp reaches t_q (modeling is
    complete); ``index`` is the best grasp by score (-1 then)."""

    found: Bool[Array, ""]
    index: Int[Array, ""]
    quality: Float[Array, " k"]
    score: Float[Array, " k"]
    views: ViewSelection


def select_grasp(
    field: SurfaceField | Volume,
    sensor: DepthSensor,
    robot,
    q_grasps,
    T_obj_hands,
    *,
    config: PlanConfig = DEFAULT_CONFIG,
    occluder: Occluder | None = None,
    occluder_fn: Callable | str | None = "auto",
    directions=None,
    used_directions=None,
    ik_seeds=None,
    reach: Callable | None = None,
    devices=None,
    key=None,
    timings: dict | None = None,
    **options,
) -> GraspSelection:
    """Score K candidate grasps by running Alg. 1 with each grasp's hand model.

    Args:
        q_grasps: (K, dof) the robot's joints holding the object with each grasp (arm where the grasp
            was taken, fingers closed on the object); the camera joints of the first are used for all.
        T_obj_hands: (K, 4, 4) each grasp's ``config.hand_link`` pose in the object frame.
        Everything else as in :func:`select_view` (``config`` and its ``**options`` overrides included);
        with ``occluder_fn="auto"`` each candidate view's occluder is that grasp's hand and wrist at the
        view's own IK joints (Sec. IV: the hand hides different parts of the object for each grasp, so
        surface left uncertain under the old fingers scores high only for grasps that leave it visible).

    Each grasp runs the same compiled program as ``select_view`` (one grasp after the other, every
    view candidate of a grasp at once), so a scan compiles Alg. 1 once for its views and its re-grasps.
    """
    config = _configured(config, options)
    call = _PerCall(occluder, occluder_fn, directions, used_directions, ik_seeds, reach, devices, key, timings)
    require(
        robot is not None or reach is not None or occluder is not None or occluder_fn not in (None, "auto"),
        "select_grasp needs a robot (or reach and an occluder model) to tell the grasps apart",
    )
    if isinstance(field, Volume):
        field = surface_field(field)  # once for all grasps
    T_oh = check_rigid(T_obj_hands, "T_obj_hands", batch_ndim=1).as_matrix()
    K = T_oh.shape[0]
    require(K >= 1, "no candidate grasps (T_obj_hands is empty)")
    q_all = _grasp_joints(robot, q_grasps, K, config.camera_link)
    views = [_select_one(field, sensor, robot, q_all[k], T_oh[k], config, call) for k in range(K)]
    return _best_grasp(views)


def _grasp_joints(robot, q_grasps, K: int, camera_link: str) -> list:
    """Per grasp, the joints to plan from: ``q_grasps`` (one row or K) with the first row's camera joints."""
    if robot is None:
        return [None] * K
    q_all = as_float_array(q_grasps, "q_grasps", (-1, robot.num_joints)).astype(np.float32)
    require(q_all.shape[0] in (1, K), f"q_grasps must have one row per grasp ({K}), got {q_all.shape[0]}")
    q_all = np.array(np.broadcast_to(q_all, (K, robot.num_joints)))
    camera = [robot.joint_index(j) for j in robot.chain_joints(camera_link)]
    q_all[:, camera] = q_all[0, camera]
    return list(q_all)


def _best_grasp(per_grasp: list[ViewSelection]) -> GraspSelection:
    """Stack the grasps' view selections; the best score among those reaching t_q wins."""
    views = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *per_grasp)
    score = jnp.where(views.found, views.score, -jnp.inf)
    best = jnp.argmax(score)
    found = jnp.isfinite(score[best])
    return GraspSelection(
        found=found, index=jnp.where(found, best, -1), quality=views.quality, score=score, views=views
    )
