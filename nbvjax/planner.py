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

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from nbvjax._checks import as_float_array, check_rigid, require
from nbvjax.gain import DEFAULT_T_HAND, _occluder_batched, evaluate_poses, resolve_gain, window_shape
from nbvjax.geometry import Occluder, transform_occluder
from nbvjax.raycast import DEFAULT_BISECT, DEFAULT_STEP, PROJECTOR_OFFSET, SurfaceField, surface_field
from nbvjax.sensor import DepthSensor
from nbvjax.views import DEFAULT_RANGES, T_THETA, angular_filter, candidate_poses, fibonacci_directions, rolls
from nbvjax.volume import Volume

T_Q = 0.005  # the paper's termination threshold on quality
ALPHA_COST = 0.0005  # per second of estimated trajectory time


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


def select_view(
    field: SurfaceField | Volume,
    sensor: DepthSensor,
    robot=None,
    q_current=None,
    T_obj_hand=None,
    *,
    occluder: Occluder | None = None,
    occluder_fn: Callable | str | None = "auto",
    directions=None,
    n_directions: int = 256,
    n_rolls: int = 8,
    ranges=DEFAULT_RANGES,
    used_directions=None,
    t_theta: float = T_THETA,
    t_q: float = T_Q,
    alpha_cost: float = ALPHA_COST,
    stride: int = 8,
    t_hand: float = DEFAULT_T_HAND,
    gain="information",
    hand_link: str = "bhand_grasp",
    camera_link: str = "camera_optical_frame",
    ik_seeds=None,
    ik_steps: int = 30,
    reach: Callable | None = None,
    chunk: int = 64,
    devices=None,
    key=None,
    window: tuple[int, int] | str | None = "auto",
    timings: dict | None = None,
) -> ViewSelection:
    """Choose the next best view (Alg. 1) over every direction x roll x range at once.

    Args:
        field: a ``SurfaceField`` (or a ``Volume``, converted with ``surface_field``).
        sensor: the depth camera model.
        robot: an ``nbvjax.kinematics.Robot`` (e.g. the bundled WAM rig) or None. With None every
            candidate is reachable at zero cost (pure view-quality planning; the object frame is then
            the root frame) unless ``reach`` is given.
        q_current: current joints (dof,) (with a robot).
        T_obj_hand: pose of ``hand_link`` in the object frame (4x4 or SE3), Alg. 1's T_hand.
        occluder: the hand model in the object frame (Alg. 1, line 3), used for every candidate when no
            per-candidate occluder is available.
        occluder_fn: "auto" (with a robot: ``manipulator_occluder(robot, q)``, the hand and wrist at each
            candidate's own IK joints), None (use ``occluder``), or a callable q -> Occluder in the root
            frame.
        directions: (D, 3) viewing directions (default: ``n_directions`` Fibonacci directions).
        ranges: camera-to-centre distances, the first preferred, the rest fallbacks when IK fails.
        used_directions: (M, 3) viewing directions already used (t_theta filter).
        reach: instead of IK, a callable ``T_root_grasp (N,) SE3 -> (feasible (N,), cost (N,), q (N, dof))``.
        devices: devices to shard the candidate directions over (default: all local devices).
        window: the static ray window: "auto" (covering the surface's bounding sphere from the nearest
            range; its size may change as the surface grows, which recompiles), None (every strided pixel)
            or (rows, cols) of strided rays (fixed: one compilation for a whole scan).
        timings: a dict to which the seconds spent in IK (``"ik"``) and in view quality (``"planning"``)
            are added (the two stages then block until done).

    Raises ValueError for bad inputs (no directions, non-finite or non-rigid poses, unknown links).
    """
    return _select(
        field,
        sensor,
        robot,
        q_current,
        T_obj_hand,
        occluder,
        occluder_fn,
        directions,
        n_directions,
        n_rolls,
        ranges,
        used_directions,
        t_theta,
        t_q,
        alpha_cost,
        stride,
        t_hand,
        gain,
        hand_link,
        camera_link,
        ik_seeds,
        ik_steps,
        reach,
        chunk,
        devices,
        key,
        window,
        timings,
    )


def _select(
    field,
    sensor,
    robot,
    q_current,
    T_obj_hand,
    occluder,
    occluder_fn,
    directions,
    n_directions,
    n_rolls,
    ranges,
    used_directions,
    t_theta,
    t_q,
    alpha_cost,
    stride,
    t_hand,
    gain,
    hand_link,
    camera_link,
    ik_seeds,
    ik_steps,
    reach,
    chunk,
    devices,
    key,
    window,
    timings,
):
    if isinstance(field, Volume):
        field = surface_field(field)
    require(isinstance(field, SurfaceField), f"field must be a SurfaceField or Volume, got {type(field).__name__}")
    require(isinstance(sensor, DepthSensor), f"sensor must be a DepthSensor, got {type(sensor).__name__}")
    dirs = (
        fibonacci_directions(n_directions)
        if directions is None
        else jnp.asarray(as_float_array(directions, "directions", (-1, 3)), jnp.float32)
    )
    require(dirs.shape[0] > 0, "no candidate viewing directions (directions is empty)")
    require(
        bool(jnp.all(jnp.isfinite(dirs))) and bool(jnp.all(jnp.linalg.norm(dirs, axis=-1) > 0)),
        "directions must be finite and non-zero",
    )
    roll_values = rolls(n_rolls)
    ranges = jnp.asarray(as_float_array(np.asarray(ranges, np.float32), "ranges", (-1,)))
    require(ranges.shape[0] > 0 and bool(jnp.all(ranges > 0)), f"ranges must be positive distances, got {ranges}")
    used = (
        jnp.zeros((0, 3), jnp.float32)
        if used_directions is None
        else jnp.asarray(as_float_array(used_directions, "used_directions", (-1, 3)), jnp.float32)
    )
    allowed = angular_filter(dirs, used, t_theta)
    for name, v in (("t_q", t_q), ("alpha_cost", alpha_cost), ("t_hand", t_hand)):
        require(np.isfinite(v) and v >= 0, f"{name} must be finite and >= 0, got {v}")
    if occluder is not None:
        require(
            isinstance(occluder, Occluder) and not _occluder_batched(occluder),
            "occluder must be one unbatched Occluder",
        )
    fn = resolve_gain(gain)

    # --- reachability: IK (robot), a user callable, or everything ---------------------------------------
    if robot is not None:
        from nbvjax.kinematics import Robot, forward_kinematics

        require(isinstance(robot, Robot), f"robot must be an nbvjax.kinematics.Robot, got {type(robot).__name__}")
        require(q_current is not None and T_obj_hand is not None, "with a robot, q_current and T_obj_hand are required")
        q0 = jnp.asarray(as_float_array(q_current, "q_current", (robot.num_joints,)), jnp.float32)
        require(bool(jnp.all(jnp.isfinite(q0))), "q_current must be finite")
        T_root_cam = jaxlie.SE3.from_matrix(forward_kinematics(robot, q0)[robot.link_index(camera_link)])
        robot.link_index(hand_link)
        seeds = (
            None
            if ik_seeds is None
            else jnp.asarray(as_float_array(ik_seeds, "ik_seeds", (-1, robot.num_joints)), jnp.float32)
        )
        if occluder_fn == "auto":
            occluder_fn = ManipulatorOccluder(robot)
        reach_fn = IKReach(robot, seeds, hand_link, robot.chain_joints(hand_link), int(ik_steps))
    else:
        T_root_cam = jaxlie.SE3.identity()
        q0 = jnp.zeros((0,), jnp.float32)
        occluder_fn = None if occluder_fn == "auto" else occluder_fn
        reach_fn = _Everywhere()
    if T_obj_hand is None:
        T_oh = jaxlie.SE3.identity()
    else:
        T_oh = check_rigid(T_obj_hand, "T_obj_hand")
    if reach is not None:
        reach_fn = _UserReach(reach)

    # --- static window for the gains (host side, from the field's bounding sphere and the ranges) --------
    center = field.center
    rows, cols = sensor.intrinsics.strided_shape(stride)
    if window == "auto":
        probe = candidate_poses(dirs[:1], jnp.zeros(1), jnp.min(ranges)[None], center).as_matrix().reshape(-1, 4, 4)
        window = window_shape(field, probe, sensor.intrinsics, stride)
        if not bool(field.has_surface):
            window = (min(rows, 4), min(cols, 4))
    elif window is None:
        window = (rows, cols)
    else:
        require(
            len(window) == 2 and all(int(w) >= 1 for w in window),
            f"window must be 'auto', None or (rows, cols), got {window!r}",
        )
        window = (min(int(window[0]), rows), min(int(window[1]), cols))
    devices = tuple(jax.devices() if devices is None else devices)
    key = jax.random.PRNGKey(0) if key is None else key
    st = _Static(occluder_fn, fn, stride, window, int(chunk), devices)
    consts = (jnp.float32(t_q), jnp.float32(alpha_cost), jnp.float32(t_hand))

    # Two jitted stages, so that callers can time IK and view quality apart (``timings``).
    clock = time.perf_counter()
    reach_out = _reach_jit(dirs, roll_values, ranges, center, T_root_cam.wxyz_xyz, T_oh.wxyz_xyz, q0, reach_fn)
    if timings is not None:
        jax.block_until_ready(reach_out)
        timings["ik"] = timings.get("ik", 0.0) + time.perf_counter() - clock
        clock = time.perf_counter()
    out = _quality_jit(field, sensor, dirs, roll_values, ranges, allowed, occluder, key, reach_out, consts, st)
    if timings is not None:
        jax.block_until_ready(out)
        timings["planning"] = timings.get("planning", 0.0) + time.perf_counter() - clock
    return out


class IKReach(eqx.Module):
    """Reachability by batched IK of ``hand_link`` on the arm chain, cost = trajectory time from ``q0``.

    Called with grasp-frame targets in the root frame (N,) and the current joints ``q0`` (dof,); seeds
    default to ``q0`` itself. Returns (feasible (N,), cost (N,) s, q (N, dof))."""

    robot: object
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

    robot: object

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


@eqx.filter_jit
def _quality_jit(
    field, sensor, dirs, roll_values, ranges, allowed, occluder, key, reached: _Reached, consts, st: _Static
):
    t_q, alpha_cost, t_hand = consts
    ar = jnp.arange(dirs.shape[0])

    def pick(x):  # (D, R, G, ...) -> (D, ...) at each direction's chosen roll and range
        return x[ar, reached.r_idx, reached.g_idx]

    reachable = reached.reachable
    chosen7 = pick(reached.T_obj_cam)
    chosen_q = pick(reached.q_ik)
    chosen_cost = jnp.where(reachable, pick(reached.cost), jnp.inf)
    flat7 = chosen7.reshape(-1, 7)
    # Occluder per candidate (hand and wrist at its own IK joints), in the object frame.
    if st.occluder_fn is not None:
        T_obj_root = jaxlie.SE3(pick(reached.T_root_obj).reshape(-1, 7)).inverse()
        occ = jax.vmap(lambda T, q: transform_occluder(jaxlie.SE3(T), st.occluder_fn(q)))(
            T_obj_root.wxyz_xyz, chosen_q.reshape(flat7.shape[0], -1)
        )
        batched = True
    else:
        occ, batched = occluder, False
    eligible = allowed & reachable
    quality = _sharded_gains(field, flat7, sensor, occ, batched, t_hand, key, st)
    quality = jnp.where(eligible, quality, 0.0)
    motion = jnp.where(reachable, chosen_cost, 0.0)
    score = jnp.where(eligible & (quality >= t_q), quality - alpha_cost * motion, -jnp.inf)

    best = jnp.argmax(score)
    found = jnp.isfinite(score[best])
    fallback = jnp.argmax(jnp.where(eligible, quality, -1.0))
    index = jnp.where(found, best, jnp.where(jnp.any(eligible), fallback, -1))
    safe = jnp.maximum(index, 0)
    T_mats = jaxlie.SE3(chosen7).as_matrix()
    table = CandidateTable(
        directions=dirs,
        rolls=roll_values,
        ranges=ranges,
        feasible=reached.feasible,
        cost=reached.cost,
        q_ik=reached.q_ik,
        allowed=allowed,
        reachable=reachable,
        roll=roll_values[reached.r_idx],
        range=ranges[reached.g_idx],
        T_obj_cam=T_mats,
        q=chosen_q,
        quality=quality,
        motion_cost=chosen_cost,
        score=score,
    )
    return ViewSelection(
        found=found,
        index=index,
        T_obj_cam=T_mats[safe],
        q=chosen_q[safe],
        quality=quality[safe] * (index >= 0),
        score=score[safe],
        cost=chosen_cost[safe],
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
    occluder: Occluder | None = None,
    occluder_fn: Callable | str | None = "auto",
    directions=None,
    n_directions: int = 256,
    n_rolls: int = 8,
    ranges=DEFAULT_RANGES,
    used_directions=None,
    t_theta: float = T_THETA,
    t_q: float = T_Q,
    alpha_cost: float = ALPHA_COST,
    stride: int = 8,
    t_hand: float = DEFAULT_T_HAND,
    gain="information",
    hand_link: str = "bhand_grasp",
    camera_link: str = "camera_optical_frame",
    ik_seeds=None,
    ik_steps: int = 30,
    reach: Callable | None = None,
    chunk: int = 64,
    devices=None,
    key=None,
    window: tuple[int, int] | str | None = "auto",
    timings: dict | None = None,
) -> GraspSelection:
    """Score K candidate grasps by running Alg. 1 with each grasp's hand model.

    Args:
        q_grasps: (K, dof) the robot's joints holding the object with each grasp (arm where the grasp
            was taken, fingers closed on the object); the camera joints of the first are used for all.
        T_obj_hands: (K, 4, 4) each grasp's ``hand_link`` pose in the object frame.
        Everything else as in :func:`select_view`; with ``occluder_fn="auto"`` each candidate view's
        occluder is that grasp's hand and wrist at the view's own IK joints (Sec. IV: the hand hides
        different parts of the object for each grasp, so surface left uncertain under the old fingers
        scores high only for grasps that leave it visible).

    Each grasp runs the same compiled program as ``select_view`` (one grasp after the other, every
    view candidate of a grasp at once), so a scan compiles Alg. 1 once for its views and its re-grasps.
    """
    require(
        robot is not None or reach is not None or occluder is not None or occluder_fn not in (None, "auto"),
        "select_grasp needs a robot (or reach and an occluder model) to tell the grasps apart",
    )
    if isinstance(field, Volume):
        field = surface_field(field)  # once for all grasps
    T_oh = check_rigid(T_obj_hands, "T_obj_hands", batch_ndim=1).as_matrix()
    K = T_oh.shape[0]
    require(K >= 1, "no candidate grasps (T_obj_hands is empty)")
    if robot is not None:
        q_all = as_float_array(q_grasps, "q_grasps", (-1, robot.num_joints)).astype(np.float32)
        require(q_all.shape[0] in (1, K), f"q_grasps must have one row per grasp ({K}), got {q_all.shape[0]}")
        q_all = np.array(np.broadcast_to(q_all, (K, robot.num_joints)))
        camera = [robot.joint_index(j) for j in robot.chain_joints(camera_link)]
        q_all[:, camera] = q_all[0, camera]
    else:
        q_all = [None] * K
    per_grasp = [
        _select(
            field,
            sensor,
            robot,
            q_all[k],
            T_oh[k],
            occluder,
            occluder_fn,
            directions,
            n_directions,
            n_rolls,
            ranges,
            used_directions,
            t_theta,
            t_q,
            alpha_cost,
            stride,
            t_hand,
            gain,
            hand_link,
            camera_link,
            ik_seeds,
            ik_steps,
            reach,
            chunk,
            devices,
            key,
            window,
            timings,
        )
        for k in range(K)
    ]
    views = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *per_grasp)
    score = jnp.where(views.found, views.score, -jnp.inf)
    best = jnp.argmax(score)
    found = jnp.isfinite(score[best])
    return GraspSelection(
        found=found, index=jnp.where(found, best, -1), quality=views.quality, score=score, views=views
    )
