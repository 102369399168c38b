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

import time
from collections.abc import Callable
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from nbvjax._checks import as_float_array, check_rigid, require
from nbvjax.clearance import ModelClearance, clear_of_model
from nbvjax.gain import evaluate_poses, occluder_is_batched, resolve_gain, window_shape
from nbvjax.gain_volumetric import VOLUMETRIC_GAINS, OccupancyBelief, evaluate_volumetric, occupancy_belief
from nbvjax.geometry import Occluder, transform_occluder
from nbvjax.plan_config import ALPHA_COST, DEFAULT_CONFIG, T_Q, PlanConfig
from nbvjax.pytrees import stack_on_host
from nbvjax.raycast import DEFAULT_BISECT, DEFAULT_STEP, PROJECTOR_OFFSET, SurfaceField, surface_field
from nbvjax.reach import (
    IKReach,
    ManipulatorOccluder,
    Reach,
    Reached,
    UserReach,
    free_reach,
    reach_candidates,
    robot_reach,
)
from nbvjax.sensor import DepthSensor
from nbvjax.views import angular_filter, candidate_poses, fibonacci_directions, rolls
from nbvjax.volume import Volume

__all__ = [
    "ALPHA_COST",
    "DEFAULT_CONFIG",
    "T_Q",
    "CandidateTable",
    "GraspSelection",
    "IKReach",
    "ManipulatorOccluder",
    "PlanConfig",
    "PlanningField",
    "ViewSelection",
    "planning_field",
    "select_grasp",
    "select_view",
]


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


class PlanningField(eqx.Module):
    """What the planner scores views on: the hole-filled surface (every strategy: it also fixes the object
    centre and the ray window) and, for the volumetric strategies of ``nbvjax.gain_volumetric``, the
    voxels' occupancy belief (None otherwise). Object frame, metres."""

    surface: SurfaceField
    belief: OccupancyBelief | None = None


def planning_field(field, gain=None) -> PlanningField:
    """The :class:`PlanningField` of ``field`` (a ``Volume``, ``SurfaceField`` or ``PlanningField``) for
    ``gain`` (a name or a gain function): the occupancy belief is built only for a volumetric gain, which
    needs the ``Volume`` (a bare ``SurfaceField`` no longer holds the voxel states)."""
    volumetric = _is_volumetric(gain)
    if isinstance(field, PlanningField):
        require(
            not volumetric or field.belief is not None,
            f"field: the volumetric gain {gain!r} needs a PlanningField with an occupancy belief",
        )
        return field
    if isinstance(field, Volume):
        return PlanningField(surface_field(field), occupancy_belief(field) if volumetric else None)
    require(
        isinstance(field, SurfaceField),
        f"field must be a Volume, SurfaceField or PlanningField, got {type(field).__name__}",
    )
    require(
        not volumetric,
        f"field: the volumetric gain {gain!r} needs the Volume (or a PlanningField), not a SurfaceField",
    )
    return PlanningField(field)


def _configured(config: PlanConfig, options: dict) -> PlanConfig:
    require(isinstance(config, PlanConfig), f"config must be a PlanConfig, got {type(config).__name__}")
    return config.replace(**options)


class _PerCall(NamedTuple):
    """select_view's per-call arguments (as opposed to the options of ``PlanConfig``)."""

    T_root_obj: Any
    occluder: Occluder | None
    occluder_fn: Callable | str | None
    directions: Any
    used_directions: Any
    ik_seeds: Any
    reach: Callable | None
    devices: Any
    key: Any
    timings: dict | None
    clearance: ModelClearance | None = None


def select_view(
    field: SurfaceField | Volume | PlanningField,
    sensor: DepthSensor,
    robot=None,
    q_current=None,
    T_obj_hand=None,
    *,
    T_root_obj=None,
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
    clearance: ModelClearance | None = None,
    **options,
) -> ViewSelection:
    """Choose the next best view (Alg. 1) over every direction x roll x range at once.

    Args:
        field: a ``Volume`` (converted with :func:`planning_field`), a ``SurfaceField`` (surface
            strategies only) or a ``PlanningField``.
        sensor: the depth camera model.
        robot: an ``nbvjax.kinematics.Robot`` (e.g. the bundled WAM rig) or None. With None every
            candidate is reachable at zero cost (pure view-quality planning; the object frame is then
            the root frame) unless ``reach`` is given.
        q_current: current joints (dof,) (with a robot).
        T_obj_hand: pose of ``config.hand_link`` in the object frame (4x4 or SE3), Alg. 1's T_hand: the
            object is held and the camera stays.
        T_root_obj: instead of ``T_obj_hand``, with a robot whose ``config.camera_link`` is on the arm
            (eye-in-hand): the object stands still at this pose in the root frame (4x4 or SE3) and IK
            moves the camera's link to ``T_root_obj . T_obj_cam . inv(config.camera_offset)``.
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
        clearance: with a robot, a ``nbvjax.clearance.ModelClearance``: candidates whose IK joints put any
            of its points (the model's shell, object frame) inside its links are infeasible (the arm would
            strike the object); None: no such check.
        **options: fields of ``config`` to override for this call (``stride=4, t_q=0.0``).

    Raises ValueError for bad inputs (no directions, non-finite or non-rigid poses, unknown links) and
    TypeError for an unknown option.
    """
    config = _configured(config, options)
    call = _PerCall(
        T_root_obj,
        occluder,
        occluder_fn,
        directions,
        used_directions,
        ik_seeds,
        reach,
        devices,
        key,
        timings,
        clearance,
    )
    return _select_one(planning_field(field, config.gain), sensor, robot, q_current, T_obj_hand, config, call)


# --- Alg. 1 for one grasp: inputs, reachability, the ray window, then the two jitted stages ---------------
class _Candidates(NamedTuple):
    """The candidate set: D viewing directions, R rolls, G ranges, and which directions pass t_theta."""

    dirs: Array  # (D, 3)
    rolls: Array  # (R,)
    ranges: Array  # (G,)
    allowed: Array  # (D,)


def _candidate_set(config: PlanConfig, directions, used_directions) -> _Candidates:
    """The candidate set, checked on the host (NumPy: the used directions change shape with every view)."""
    dirs = np.asarray(
        fibonacci_directions(config.n_directions)
        if directions is None
        else as_float_array(directions, "directions", (-1, 3)),
        np.float32,
    )
    require(dirs.shape[0] > 0, "no candidate viewing directions (directions is empty)")
    require(
        bool(np.all(np.isfinite(dirs))) and bool(np.all(np.linalg.norm(dirs, axis=-1) > 0)),
        "directions must be finite and non-zero",
    )
    roll_values = rolls(config.n_rolls)
    ranges = jnp.asarray(np.asarray(config.ranges, np.float32))
    used = np.zeros((0, 3)) if used_directions is None else as_float_array(used_directions, "used_directions", (-1, 3))
    return _Candidates(jnp.asarray(dirs), roll_values, ranges, angular_filter(dirs, used, config.t_theta))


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


def _select_one(
    field: PlanningField, sensor, robot, q_current, T_obj_hand, config: PlanConfig, call: _PerCall
) -> ViewSelection:
    """Alg. 1 for one grasp (hand pose ``T_obj_hand``, joints ``q_current``): check, reach, score."""
    require(isinstance(sensor, DepthSensor), f"sensor must be a DepthSensor, got {type(sensor).__name__}")
    cands = _candidate_set(config, call.directions, call.used_directions)
    if call.occluder is not None:
        require(
            isinstance(call.occluder, Occluder) and not occluder_is_batched(call.occluder),
            "occluder must be one unbatched Occluder",
        )
    gain_fn = config.gain if _is_volumetric(config.gain) else resolve_gain(config.gain)
    T_oh = None if T_obj_hand is None else check_rigid(T_obj_hand, "T_obj_hand")
    if robot is not None:
        T_ro = None if call.T_root_obj is None else check_rigid(call.T_root_obj, "T_root_obj")
        reach = robot_reach(robot, q_current, T_oh, call.ik_seeds, call.occluder_fn, config, T_ro)
    else:
        require(call.T_root_obj is None, "T_root_obj (an object standing still) needs a robot to move the camera")
        require(call.clearance is None, "clearance (links kept clear of the model) needs a robot")
        reach = free_reach(call.occluder_fn, T_oh)
    if call.reach is not None:
        reach = reach._replace(fn=UserReach(call.reach))
    if call.clearance is not None:
        assert robot is not None  # required above
        fn = clear_of_model(
            reach.fn, robot, call.clearance, reach.anchor, reach.tail, reach.fixed_object, config.hand_link
        )
        reach = reach._replace(fn=fn)
    window = _ray_window(field.surface, sensor, cands, config)
    devices = tuple(jax.devices() if call.devices is None else call.devices)
    key = jax.random.PRNGKey(0) if call.key is None else call.key
    st = _Static(reach.occluder_fn, gain_fn, config.stride, window, config.chunk, devices)
    consts = (jnp.float32(config.t_q), jnp.float32(config.alpha_cost), jnp.float32(config.t_hand))
    return _run_stages(field, sensor, cands, reach, call.occluder, key, consts, st, call.timings)


def _run_stages(field, sensor, cands, reach: Reach, occluder, key, consts, st, timings) -> ViewSelection:
    """Two jitted stages, so that callers can time IK and view quality apart (``timings``)."""
    clock = time.perf_counter()
    reached = reach_candidates(
        cands.dirs,
        cands.rolls,
        cands.ranges,
        field.surface.center,
        reach.anchor.wxyz_xyz,
        reach.tail.wxyz_xyz,
        reach.q0,
        reach.fn,
        reach.fixed_object,
    )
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


class _Static(eqx.Module):
    """The quality stage's compile-time options (and the per-candidate occluder function, a pytree)."""

    occluder_fn: Callable | None
    gain_fn: Callable | str = eqx.field(static=True)  # a str: a volumetric formulation
    stride: int = eqx.field(static=True)
    window: tuple = eqx.field(static=True)
    chunk: int = eqx.field(static=True)
    devices: tuple = eqx.field(static=True)


class _Chosen(NamedTuple):
    """Per direction, its chosen (roll, range) candidate: camera pose and root-to-object pose (wxyz_xyz),
    joints and motion cost (inf where unreachable)."""

    T_obj_cam7: Array  # (D, 7)
    T_root_obj7: Array  # (D, 7)
    q: Array  # (D, dof)
    cost: Array  # (D,)


def _chosen_candidates(reached: Reached) -> _Chosen:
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
def _quality_jit(field, sensor, cands: _Candidates, occluder, key, reached: Reached, consts, st: _Static):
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


def _view_selection(cands: _Candidates, reached: Reached, chosen: _Chosen, eligible, quality, score):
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


def _is_volumetric(gain) -> bool:
    return isinstance(gain, str) and gain in VOLUMETRIC_GAINS


def _sharded_gains(field: PlanningField, poses7, sensor, occ, batched, t_hand, key, st: _Static):
    """The gain (eq. 9 or another strategy's) of every chosen candidate; the candidate axis is sharded over
    ``st.devices``."""
    D = poses7.shape[0]

    def run(p, o, k):
        if isinstance(st.gain_fn, str):
            assert field.belief is not None  # planning_field built it
            return evaluate_volumetric(field.belief, p, sensor, o, batched, st.gain_fn, st.stride)
        return evaluate_poses(
            field.surface,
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
    field: SurfaceField | Volume | PlanningField,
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
    call = _PerCall(None, occluder, occluder_fn, directions, used_directions, ik_seeds, reach, devices, key, timings)
    require(
        robot is not None or reach is not None or occluder is not None or occluder_fn not in (None, "auto"),
        "select_grasp needs a robot (or reach and an occluder model) to tell the grasps apart",
    )
    field = planning_field(field, config.gain)  # once for all grasps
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
    # On the host: the number of grasps changes from one re-grasp to the next, and eager JAX compiled anew
    # for each.
    views = stack_on_host(per_grasp)
    score = np.where(np.asarray(views.found), np.asarray(views.score), -np.inf)
    best = int(np.argmax(score))
    found = bool(np.isfinite(score[best]))
    return GraspSelection(
        found=jnp.asarray(found),
        index=jnp.asarray(best if found else -1, jnp.int32),
        quality=views.quality,
        score=jnp.asarray(score),
        views=views,
    )
