"""The initial grasp (paper Sec. V): a heuristic grasp planned on one depth image, :func:`initial_grasp`.

The paper grasps first with a heuristic planner: remove the table plane from the depth data, principal
components of the object's points, approach perpendicular to the principal axis. Here (perception:
:mod:`nbvjax.grasps.perception`): approach from above when the principal axis is near-horizontal, else
horizontally from the robot's side (the robot base is the world origin). The hand's closing direction
(its y axis) is perpendicular to both the approach and the principal axis, so the fingers close across
the object. The target is the centre of the points' principal-axes bounding box; the open hand slides
along the approach line towards it until it touches the object (``sdf``) or the table plane, then the
fingers close against ``sdf`` (backing off if they would reach below the table). Both rolls (0, pi: F3
on either side) are tried; the valid one (IK success, >= 2 fingers touching, nothing below the table),
then the narrowest grip, then the one nearest to ``q_rest`` wins. World frame, metres, radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import jax.numpy as jnp
import numpy as np

from nbvjax._checks import as_float_array, require
from nbvjax.grasps.arm import IK_BATCH, IK_SEEDS, solve_arm
from nbvjax.grasps.closing import approach_until_contact, close_fingers, host_field
from nbvjax.grasps.hand import HandModel, hand_model, hand_tables, interp_fingers
from nbvjax.grasps.inputs import check_sdf, rigid64
from nbvjax.grasps.perception import SegmentationOptions, TabletopObject, object_points, proxy_sdf
from nbvjax.grasps.pinch import (
    LOW_OBJECT_HEIGHT,
    PINCH_SPREAD,
    TABLE_CLEARANCE,
    PinchSearch,
    footprint_axes,
    hand_clearance,
    lowest_pinch,
    pinch_frames,
)
from nbvjax.grasps.results import InitialGrasp
from nbvjax.kinematics import Robot
from nbvjax.kinematics.fk import check_q
from nbvjax.robots import BH_SPREAD_MAX
from nbvjax.sensor import DepthSensor

__all__ = [
    "BACKOFF_STEP",
    "TABLE_TOLERANCE",
    "GraspAxes",
    "PlacedHand",
    "approach_and_close",
    "check_initial_inputs",
    "finger_contacts",
    "grasp_axes",
    "initial_grasp",
    "initial_grasps",
    "pinch_from_above",
    "seen_object",
    "table_fields",
]

BACKOFF_STEP = 0.005
"""m: the step the hand backs off in after it touches, until its closed fingers clear the table."""

TABLE_TOLERANCE = 1e-3
"""m: how far a hand point may reach below the table top and the hand still count as clear of it (fingers
resting on the table slide along it as they close; a guarded approach stops on the table within this)."""


@dataclass(frozen=True)
class GraspAxes:
    """The grasp's geometry (world): the target ``centre``, the ``axis`` the fingers close around, the
    ``mode`` ("top" or "side"), the unit ``approaches`` to try and the table height ``table_at`` below
    the centre (m)."""

    centre: np.ndarray
    axis: np.ndarray
    mode: str
    approaches: list[np.ndarray]
    table_at: float


@dataclass(frozen=True)
class PlacedHand:
    """One approach and roll: hand pose ``T`` (4, 4, world), ``hand_q`` (4,) at contact, whether the
    approach touched after a free start (``ok``), and the approach ``a`` (3,)."""

    T: np.ndarray
    hand_q: np.ndarray
    ok: bool
    a: np.ndarray


def initial_grasp(depth, T_world_cam, sensor: DepthSensor, robot: Robot, q_rest, **options) -> InitialGrasp:
    """The paper's initial grasp (Sec. V) from one depth image of the object standing on the table (the
    procedure: this module's docstring): the best of :func:`initial_grasps` (same arguments)."""
    return initial_grasps(depth, T_world_cam, sensor, robot, q_rest, **options)[0]


def initial_grasps(
    depth,
    T_world_cam,
    sensor: DepthSensor,
    robot: Robot,
    q_rest,
    *,
    table_z: float | None = None,
    sdf=None,
    spread: float = 0.0,
    table_tolerance: float = 0.01,
    max_height: float = 0.5,
    cluster_radius: float = 0.02,
    horizontal_threshold: float = math.radians(45.0),
    ransac_iterations: int = 300,
    proxy_radius: float = 0.004,
    seed: int = 0,
    max_backoff: float = 0.06,
    ik: bool = True,
    ik_seeds: int = IK_SEEDS,
    ik_batch: int = IK_BATCH,
) -> list[InitialGrasp]:
    """Every placement of the paper's initial grasp (Sec. V) from one depth image of the object standing on
    the table (the procedure: this module's docstring), best first: the valid ones, then the narrowest grip,
    then the least motion; the fingertip pinches among them, first for an object lower than
    ``LOW_OBJECT_HEIGHT``, else after the ordinary grasps. A rig executing the plans tries them in this
    order; :func:`initial_grasp` is the first.

    Args:
        depth: (H, W) z-depth (m) of ``sensor``'s image; 0 or NaN where invalid.
        T_world_cam: (4, 4) camera pose (OpenCV camera frame) in the world (robot base frame, z up).
        sensor: the ``DepthSensor`` (its intrinsics back-project the pixels).
        robot: the WAM + BarrettHand robot; q_rest: (dof,) current configuration (IK starts there).
        table_z: table height (m) if known; else a RANSAC plane fit (near-horizontal planes only, the most inliers
            within ``table_tolerance`` (``ransac_iterations`` triples, seeded by ``seed``), refined by least squares).
        sdf: callable world points (N, 3) -> signed distance (N,) m (positive outside) the hand closes
            against (a true object's, in tests); None: the distance to the nearest object
            point minus ``proxy_radius`` (unsigned: the unseen back of the object is not there).
        spread: hand spread (rad); 0 puts F1/F2 side by side opposing F3.
        max_height, cluster_radius: object points lie between ``table_tolerance`` and ``max_height`` above the plane,
            inside the table inliers' extent, in the largest cluster (points linked within ``cluster_radius``).
        horizontal_threshold: the principal axis counts as near-horizontal when its angle to the table
            plane is below this; the hand then comes from above (approach = down, made perpendicular to
            the axis), else horizontally along the robot-to-object direction (made perpendicular to it).
        max_backoff: after the hand touches, it backs off along the approach in 5 mm steps up to this
            (m) until the closed fingers stay above the table with at least two touching the object.
        ik: solve the arm's IK (``ik_seeds`` seeds, targets padded to ``ik_batch`` so the compiled solver
            is shared with ``candidate_grasps``); False skips it (``q_arm`` None, validity ignores IK).

    Returns a list of :class:`InitialGrasp` (world frame). Raises ValueError naming the argument for an empty
    depth image, no table plane, no points above the table, a non-rigid pose or a bad configuration.
    """
    depth, T_wc, q_rest = check_initial_inputs(depth, T_world_cam, sensor, robot, q_rest, table_z, spread, sdf)
    segmentation = SegmentationOptions(table_tolerance, max_height, cluster_radius, ransac_iterations)
    obj, obj_sdf = seen_object(depth, T_wc, sensor, table_z, segmentation, seed, sdf, proxy_radius)
    axes = grasp_axes(obj, horizontal_threshold)
    return _grasps_along_axes(robot, q_rest, obj, axes, obj_sdf, spread, max_backoff, ik, ik_seeds, ik_batch, seed)


def check_initial_inputs(depth, T_world_cam, sensor, robot: Robot, q_rest, table_z, spread, sdf):
    """The checked depth (float64), camera pose (float64) and rest configuration (float64)."""
    depth = np.asarray(as_float_array(depth, "depth"), np.float64)
    require(isinstance(sensor, DepthSensor), f"sensor must be a DepthSensor, got {type(sensor).__name__}")
    intr = sensor.intrinsics
    require(
        depth.shape == (intr.height, intr.width),
        f"depth must have shape ({intr.height}, {intr.width}) for the sensor, got {depth.shape}",
    )
    T_wc = rigid64(T_world_cam, "T_world_cam")
    q_rest = np.asarray(check_q(robot, q_rest, "q_rest"), np.float64)
    require(q_rest.ndim == 1 and np.all(np.isfinite(q_rest)), f"q_rest must be a finite ({robot.num_joints},) vector")
    require(table_z is None or np.isfinite(table_z), f"table_z must be finite or None, got {table_z}")
    require(0 <= spread <= BH_SPREAD_MAX, f"spread must be in [0, pi] rad, got {spread}")
    if sdf is not None:
        check_sdf(sdf)
    require(np.any(np.isfinite(depth) & (depth > 0)), "depth has no valid pixels (all 0 or NaN)")
    return depth, T_wc, q_rest


def seen_object(depth, T_wc, sensor: DepthSensor, table_z, segmentation: SegmentationOptions, seed, sdf, proxy_radius):
    """The object's points on the table (the plane fitted with a generator seeded by ``seed`` when ``table_z``
    is None) and the distance field the hand closes against: ``sdf``, else the points' proxy."""
    obj = object_points(depth, T_wc, sensor, table_z, segmentation, np.random.default_rng(seed))
    return obj, (proxy_sdf(obj.points, proxy_radius) if sdf is None else sdf)


def _grasps_along_axes(
    robot,
    q_rest,
    obj: TabletopObject,
    axes: GraspAxes,
    obj_sdf,
    spread,
    max_backoff,
    ik: bool,
    ik_seeds,
    ik_batch,
    seed,
) -> list[InitialGrasp]:
    """The hand placed along every approach with both rolls and the fingertip pinches, the arm solved for
    each (unless ``ik`` is False), best first: the valid ones, an object lower than ``LOW_OBJECT_HEIGHT``
    above the table pinched first (the family for objects lower than the fingers are long, as for its
    re-grasps), otherwise the ordinary grasps first; each family ranked by :func:`_ranked`."""
    model = hand_model(robot)
    placed = _place_hands(robot, model, q_rest, obj, axes, obj_sdf, spread, max_backoff)
    q, ik_ok = _arm_configurations(robot, q_rest, placed, axes.table_at, ik, ik_seeds, ik_batch, seed)
    ranked = _ranked(model, obj, axes, placed, q, ik_ok, q_rest, obj_sdf, ik)
    pinches = _place_pinches(robot, model, q_rest, obj, axes, obj_sdf)
    pinched = []
    if pinches:
        q, ik_ok = _arm_configurations(robot, q_rest, pinches, axes.table_at, ik, ik_seeds, ik_batch, seed)
        pinched = _ranked(model, obj, replace(axes, mode="pinch"), pinches, q, ik_ok, q_rest, obj_sdf, ik)
    height = float(np.max(obj.points @ obj.normal - obj.offset))
    first, second = (pinched, ranked) if height < LOW_OBJECT_HEIGHT else (ranked, pinched)
    return [g for g in first + second if g.valid] + [g for g in first + second if not g.valid]


def _place_pinches(robot, model: HandModel, q_rest, obj: TabletopObject, axes: GraspAxes, obj_sdf) -> list[PlacedHand]:
    """The fingertip pinches (:mod:`nbvjax.grasps.pinch`) from straight above, closing across the short and
    along the long side of the footprint, F3 on either side (:func:`pinch_from_above` each)."""
    s_max = float(np.max(np.linalg.norm(obj.points - axes.centre, axis=1))) + 0.07
    long, short = footprint_axes(obj.points, obj.normal)
    placed = []
    for R in pinch_frames(long, short, obj.normal):
        p = pinch_from_above(robot, model, q_rest, R, axes.centre, s_max, obj_sdf, obj.normal, obj.offset)
        if p is not None:
            placed.append(p)
    return placed


def pinch_from_above(
    robot,
    model: HandModel,
    q_rest,
    R,
    centre,
    s_max: float,
    obj_sdf,
    table_normal,
    table_offset: float,
    spread: float = PINCH_SPREAD,
) -> PlacedHand | None:
    """One fingertip pinch along the hand's z axis ``R[:, 2]`` through ``centre`` (world), the hand at
    ``spread`` (rad; the initial grasp's ``PINCH_SPREAD``, a re-grasp's one of ``PINCH_SPREADS``): the open
    hand slides from ``s_max`` m back towards ``centre`` until it touches the object (``obj_sdf``) or the
    table plane ``table_normal . p = table_offset``, the palm rises to the lowest pinch, and the fingers close
    against the object and the table. None where no height pinches; a pinch whose closed hand is not clear
    of the table is marked not ok. The planner calls it on the seen points' proxy, the simulated rig on
    the true object (the guarded approach)."""
    table_fn, env_fn = table_fields(obj_sdf, table_normal, table_offset)
    search = PinchSearch(env_fn, obj_sdf, table_fn, model, float(spread))
    R, centre = np.asarray(R, np.float64), np.asarray(centre, np.float64)
    a = R[:, 2]
    s0, ok = _slide_in(model, float(spread), R, centre, s_max, env_fn)
    s = lowest_pinch(search, R, centre, a, s0)
    if s is None:
        return None
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, centre - s * a
    hq = close_fingers(robot, q_rest, T, env_fn, spread=float(spread))
    clear = hand_clearance(search, T, hq) >= 0.5 * TABLE_CLEARANCE
    return PlacedHand(T, hq, bool(ok) and clear, a)


def _arm_configurations(robot, q_rest, placed, table_at: float, ik: bool, ik_seeds, ik_batch, seed):
    """Each placement's arm configuration (n, dof) and whether the IK reached it (n,); without ``ik``,
    ``q_rest`` for every placement, all counted as reached."""
    Ts, hqs = np.stack([p.T for p in placed]), np.stack([p.hand_q for p in placed])
    if ik:
        return solve_arm(robot, q_rest, Ts, hqs, table_at, int(ik_batch), int(ik_seeds), seed)
    return np.broadcast_to(q_rest, (len(placed), len(q_rest))).copy(), np.ones(len(placed), bool)


def grasp_axes(obj: TabletopObject, horizontal_threshold: float) -> GraspAxes:
    """Principal axes of the object's points: the target (their bounding box's centre), the mode and the
    approaches perpendicular to the axis the fingers close around."""
    pts, n_tab, d_tab = obj.points, obj.normal, obj.offset
    m = pts.mean(axis=0)
    _w, V = np.linalg.eigh(np.cov((pts - m).T))
    axis = V[:, 2]
    proj = (pts - m) @ V
    centre = m + V @ (0.5 * (proj.min(axis=0) + proj.max(axis=0)))
    if abs(axis @ n_tab) < math.sin(horizontal_threshold):
        mode, approaches = "top", [-(n_tab - (n_tab @ axis) * axis)]
    else:
        # Standing object: a one-sided view tilts the principal axis towards the camera (the near faces
        # dominate the points), so the grasp takes the table normal as the axis it closes around.
        mode, axis = "side", n_tab.copy()
        approaches = _side_approaches(pts, centre, axis, n_tab)
    approaches = [v / np.linalg.norm(v) for v in approaches]
    table_at = float((d_tab - n_tab[:2] @ centre[:2]) / n_tab[2])  # plane height below the centre
    return GraspAxes(centre, axis, mode, approaches, table_at)


def _side_approaches(pts: np.ndarray, centre: np.ndarray, axis: np.ndarray, n_tab: np.ndarray) -> list[np.ndarray]:
    """Horizontal approach directions for a standing object, perpendicular to the principal axis: from the
    robot (the world origin) towards the object, and along the two principal directions of the points
    in the table plane (so that one candidate closes across the object's narrowest horizontal extent),
    each from the side facing the robot (never from behind the object)."""
    hdir = np.array([centre[0], centre[1], 0.0])
    hdir = hdir / np.linalg.norm(hdir) if np.linalg.norm(hdir) > 1e-6 else np.array([1.0, 0.0, 0.0])
    flat = (pts - centre) - np.outer((pts - centre) @ n_tab, n_tab)
    _, V = np.linalg.eigh(np.cov(flat.T))
    out = []
    for v in (hdir, V[:, 2], V[:, 1]):
        a = v - (v @ axis) * axis
        a = a - (a @ n_tab) * n_tab if abs(axis @ n_tab) > 0.99 else a
        if np.linalg.norm(a) < 1e-6:
            continue
        a = a / np.linalg.norm(a)
        a = a if a @ hdir >= 0 else -a
        if a @ hdir > -0.1 and all(abs(a @ b) < 0.98 for b in out):
            out.append(a)
    return out or [np.cross(axis, np.array([0.0, 0.0, 1.0]))]


def _place_hands(robot, model: HandModel, q_rest, obj: TabletopObject, axes: GraspAxes, obj_sdf, spread, max_backoff):
    """Every approach with both rolls (:func:`approach_and_close` each)."""
    s_max = float(np.max(np.linalg.norm(obj.points - axes.centre, axis=1))) + 0.07
    placed = []
    for a, roll_sign in [(a, s) for a in axes.approaches for s in (1.0, -1.0)]:
        y = np.cross(a, axes.axis)
        y /= np.linalg.norm(y)
        yy = roll_sign * y
        R = np.stack([np.cross(yy, a), yy, a], axis=1)
        placed.append(
            approach_and_close(
                robot, model, q_rest, R, axes.centre, s_max, obj_sdf, obj.normal, obj.offset, spread, max_backoff
            )
        )
    return placed


def approach_and_close(
    robot,
    model: HandModel,
    q_rest,
    R,
    centre,
    s_max: float,
    obj_sdf,
    table_normal,
    table_offset: float,
    spread,
    max_backoff,
) -> PlacedHand:
    """The guarded approach along the hand's z axis ``R[:, 2]`` through ``centre`` (world): the open hand
    slides from ``s_max`` m back towards ``centre`` until it touches the object (``obj_sdf``) or the table
    plane ``table_normal . p = table_offset``, then backs off until the closed fingers clear the table
    (:func:`_back_off`); the fingers close against ``obj_sdf``. The planner calls it on the seen points'
    proxy, the simulated rig on the true object."""
    n_tab, d_tab = np.asarray(table_normal, np.float64), float(table_offset)
    R, centre = np.asarray(R, np.float64), np.asarray(centre, np.float64)
    a = R[:, 2]
    s, ok = _slide_in(model, spread, R, centre, s_max, table_fields(obj_sdf, n_tab, d_tab)[1])
    table_at = float((d_tab - n_tab[:2] @ centre[:2]) / n_tab[2])
    T, hq = _back_off(robot, model, q_rest, R, centre, table_at, a, s, obj_sdf, spread, max_backoff)
    return PlacedHand(T, hq, ok, a)


def table_fields(obj_sdf, table_normal, table_offset: float):
    """(the signed height above the table plane ``table_normal . p = table_offset``, the distance to the
    object or the table, whichever is nearer): host callables of world points (N, 3)."""
    n_tab, d_tab = np.asarray(table_normal, np.float64), float(table_offset)
    table_fn = lambda p: np.asarray(p, np.float64).reshape(-1, 3) @ n_tab - d_tab
    env_fn = lambda p: np.minimum(np.asarray(obj_sdf(p), np.float64).reshape(-1), table_fn(p))
    return table_fn, env_fn


def _slide_in(model: HandModel, spread: float, R: np.ndarray, centre: np.ndarray, s_max: float, env_fn):
    """The open hand (rotation R, spread) slid along its z axis from ``s_max`` m back towards ``centre`` until
    it touches ``env_fn`` (``nbvjax.grasps.closing.approach_until_contact``): (s, whether a contact was found
    after a free start)."""
    table, static = hand_tables(model, jnp.float32(spread))
    pts_open = jnp.concatenate([static, table[0].reshape(-1, 3)])
    rad = jnp.concatenate([jnp.asarray(model.static_radius), jnp.asarray(model.moving_radius)])
    Rj, cj, aj = (jnp.asarray(v, jnp.float32) for v in (R, centre, R[:, 2]))
    s, ok = approach_until_contact(host_field(env_fn), pts_open, rad, Rj, cj, aj, float(s_max), 128, 12)
    return float(s), bool(ok)


def _back_off(robot, model: HandModel, q_rest, R, centre, table_at: float, a, s: float, obj_sdf, spread, max_backoff):
    """Back the palm off from ``s`` in 5 mm steps (up to ``max_backoff``) until the fingers, closing until
    they touch the object or the table (at height ``table_at``), clear the table with two touching the
    object (a low object would otherwise have the fingertips stopping on the table); returns (T, hand_q)
    there, or at ``s`` when no step does."""
    first = None
    for extra in np.arange(0.0, max_backoff + 1e-9, BACKOFF_STEP):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, centre - (s + extra) * a
        hq = close_fingers(robot, q_rest, T, obj_sdf, spread=spread, table_z=table_at)  # they stop on the table
        _, touch, z_low = finger_contacts(model, T, hq, obj_sdf)
        if first is None:
            first = (T, hq)
        if touch.sum() >= 2 and z_low >= table_at - TABLE_TOLERANCE:
            return T, hq
    assert first is not None  # the range holds 0.0
    return first


def _ranked(model: HandModel, obj: TabletopObject, axes: GraspAxes, placed, q, ik_ok, q_rest, obj_sdf, ik: bool):
    """Every placement as an :class:`InitialGrasp`, the valid ones first, then the narrowest grip (the
    object's extent across the closing fingers, cm), then the least joint motion from ``q_rest``."""
    pts, centre, axis = obj.points, axes.centre, axes.axis
    infos = []
    for i, p in enumerate(placed):
        contacts, touch, z_low = finger_contacts(model, p.T, p.hand_q, obj_sdf)
        valid = bool(p.ok and ik_ok[i] and touch.sum() >= 2 and z_low >= axes.table_at - TABLE_TOLERANCE)
        width = float(np.ptp((pts - centre) @ p.T[:3, 1]))
        dist = float(np.max(np.abs(q[i] - q_rest)))
        infos.append((not valid, round(width, 2), dist, i, contacts))
    infos.sort(key=lambda t: t[:3])
    signed_axis = axis * np.sign(axis @ np.array([1.0, 1.0, 1.0]) + 1e-12)
    return [
        InitialGrasp(
            placed[i].T,
            placed[i].hand_q,
            pts,
            centre,
            signed_axis,
            placed[i].a,
            axes.mode,
            axes.table_at,
            contacts,
            q[i] if (ik and ik_ok[i]) else None,
            not invalid,
        )
        for invalid, _, _, i, contacts in infos
    ]


def finger_contacts(model: HandModel, T: np.ndarray, hand_q: np.ndarray, sdf, tol: float = 0.003):
    """Finger contact points (k, 3), which fingers touch (3,), and the hand's lowest point z - r (frame of T)."""
    table, static = hand_tables(model, jnp.float32(hand_q[0]))
    mp = np.asarray(interp_fingers(table, jnp.asarray(hand_q[1:], jnp.float32)), np.float64)
    mp = mp @ T[:3, :3].T + T[:3, 3]
    rad = np.asarray(model.moving_radius, np.float64).reshape(3, -1)
    d = np.asarray(sdf(mp.reshape(-1, 3)), np.float64).reshape(rad.shape) - rad
    touch = d.min(axis=1) <= tol
    k = np.argmin(d, axis=1)
    p = mp[np.arange(3), k]
    h = 1e-3
    e = np.eye(3) * h
    g = np.stack(
        [(np.asarray(sdf(p + e[j]), np.float64) - np.asarray(sdf(p - e[j]), np.float64)) / (2 * h) for j in range(3)],
        axis=1,
    )
    nrm = g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-9)
    surf = p - nrm * np.asarray(sdf(p), np.float64)[:, None]
    sp = np.asarray(static, np.float64) @ T[:3, :3].T + T[:3, 3]
    z_low = min(float(np.min(mp[..., 2] - rad)), float(np.min(sp[:, 2] - np.asarray(model.static_radius))))
    return surf[touch], touch, z_low
