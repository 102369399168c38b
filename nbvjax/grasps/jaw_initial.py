"""The initial grasp of a parallel-jaw gripper (issue 19): :func:`jaw_initial_grasps`, and :func:`place_jaws`.

The perception and the geometry are the BarrettHand's initial grasp's (:mod:`nbvjax.grasps.initial`): the
table removed from one depth image, the object's points, their principal axes; the hand comes from above
when the principal axis is near-horizontal, else horizontally from the robot's side, with its closing
direction (the grasp frame's y: the Franka Hand's jaws move along it) perpendicular to the approach and to
the axis the jaws close around, both rolls (y and -y) tried. The directions are the seen points' box's
(:func:`seen_box`: the footprint's minimum-area rectangle, whose sides lie along the faces a view shows),
so that the jaws close on opposite faces: from above across either side of the box, from the side along
a box axis that faces the robot, closing along the other. The other family is tried as well and ranked
after the principal axis's: a round object's principal axis says little, and a side approach to an
object lower than the hand is thick meets the table (a Franka Hand from the side cannot take an apple).
When neither family holds (an object wider than the jaws open both ways: a bowl, a plate), the hand takes
the object's edge from above (the "rim" family, :func:`rim_frames`): at ``RIM_AZIMUTHS`` places around the
seen points' outline, the jaws closing across it (radially), their midpoint aimed ``RIM_DEPTH`` below the
highest seen point there, planned on the seen points themselves as a thin shell (:func:`seen_shell_sdf`;
the box has no wall to close on): one jaw outside the wall, one inside.

Per approach (:func:`place_jaws`): the open gripper slides along its z axis from ``s_max`` towards the
target until any of its points touches the object field or the table plane
(:func:`nbvjax.hands.approach`), then backs off in ``BACKOFF_STEP`` steps (up to ``max_backoff``) until
the jaws, closed on the object by ``hand.close`` (coupled: the first contact stops both; while one jaw
alone touches, the hand moves along the jaws' axis by half the other's gap and closes again: the wrist
complying, ``ParallelHand.close_centred``), both touch and
pass :func:`nbvjax.hands.antipodal_check` (mu = 0.5) with the whole hand above the table. A plan is valid
when that holds and the arm reaches it (IK); plans are ranked valid first, then the narrowest grip (the
points' extent across the jaws), then the least joint motion, as the BarrettHand's are.

The field the plan closes on: ``sdf`` when given (a true object, in tests), else the signed distance to the
seen points' box (:func:`seen_box`). A single view shows the faces towards the camera only; the unsigned
distance to those points that the BarrettHand plans on has nothing for the far jaw to touch, and two
opposing jaws need a far face. The box is the seen points' convex completion; the rig's guarded approach
and the jaws closing on the true object decide where the grasp really ends. World frame, metres; the
opening (``InitialGrasp.hand_q``) is the jaws' joint values (2,), m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import jax.numpy as jnp
import numpy as np

from nbvjax.grasps.arm import IK_BATCH, IK_SEEDS, solve_arm
from nbvjax.grasps.closing import host_field
from nbvjax.grasps.initial import (
    BACKOFF_STEP,
    TABLE_TOLERANCE,
    GraspAxes,
    check_initial_inputs,
    grasp_axes,
    seen_object,
    table_fields,
)
from nbvjax.grasps.perception import SegmentationOptions, TabletopObject
from nbvjax.grasps.results import InitialGrasp
from nbvjax.hands import MU, ParallelHand, antipodal_check, approach
from nbvjax.kinematics import Robot
from nbvjax.point_distance import kd_workers
from nbvjax.sensor import DepthSensor

__all__ = [
    "APPROACH_START",
    "RIM_AZIMUTHS",
    "RIM_DEPTH",
    "SEEN_SHELL",
    "JawPlacement",
    "SeenBox",
    "jaw_initial_grasps",
    "place_jaws",
    "rim_frames",
    "seen_box",
    "seen_box_sdf",
    "seen_shell_sdf",
]

RIM_AZIMUTHS = 12
"""Places around the seen outline where the rim family takes the object's edge."""
RIM_DEPTH = 0.06
"""m: how far below the highest seen point at the edge the rim family aims the jaws' midpoint: deeper than
the fingers are long, so that the guarded approach always meets something (a finger inside the object, the
table, or the hand's body on the edge) and stops there."""
APPROACH_START = 0.12
"""m: how far beyond the seen points (the box family) or the rim aim (the rim family) the guarded approach
starts."""
SEEN_SHELL = 0.002
"""m: the half thickness given to the seen points when the rim family plans on them (their noise)."""


@dataclass(frozen=True)
class JawPlacement:
    """One approach of the gripper (world frame, float64): the grasp-frame pose ``T`` (4, 4) where it closes,
    the jaws' ``opening`` (2,) m there, ``touched`` (2,) and ``in_cone`` (2,) per jaw (antipodal check),
    the jaws' ``contacts`` (k, 3) on the surface (k = jaws touching), whether the approach touched after a
    free start (``slid``), whether the hand clears the table (``clear``), the approach ``a`` (3,)."""

    T: np.ndarray
    opening: np.ndarray
    touched: np.ndarray
    in_cone: np.ndarray
    contacts: np.ndarray
    slid: bool
    clear: bool
    a: np.ndarray

    @property
    def holds(self) -> bool:
        """Both jaws touch inside their friction cones and the hand is above the table."""
        return bool(np.all(self.touched) and np.all(self.in_cone) and self.clear)


@dataclass(frozen=True)
class SeenBox:
    """The box of the seen points (world): ``axes`` (3, 3) rows u, v (horizontal: the footprint's
    minimum-area rectangle) and the table normal n; ``lo`` / ``hi`` (3,) the extent along them (m), from the
    table plane up to the highest point along n."""

    axes: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    @property
    def centre(self) -> np.ndarray:
        """The box centre (3,), world."""
        return 0.5 * (self.lo + self.hi) @ self.axes

    def sdf(self, p) -> np.ndarray:
        """Signed distance (m, positive outside) of world points (N, 3) to the box."""
        q = np.abs(np.asarray(p, np.float64).reshape(-1, 3) @ self.axes.T - 0.5 * (self.lo + self.hi))
        q = q - 0.5 * (self.hi - self.lo)
        return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


def seen_box(obj: TabletopObject) -> SeenBox:
    """The seen points' box (:class:`SeenBox`): the points projected on the table plane, the rectangle of
    least area around their convex hull (one side along a hull edge: rotating calipers), and their height
    range above the table plane."""
    from scipy.spatial import ConvexHull

    n = np.asarray(obj.normal, np.float64) / np.linalg.norm(obj.normal)
    e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    flat = obj.points @ np.stack([e1, e2]).T  # (N, 2)
    hull = flat[ConvexHull(flat).vertices] if len(flat) >= 3 else flat
    best = None
    for k in range(len(hull)):
        d = hull[(k + 1) % len(hull)] - hull[k]
        if np.linalg.norm(d) < 1e-9:
            continue
        d = d / np.linalg.norm(d)
        proj = hull @ np.stack([d, [-d[1], d[0]]]).T
        area = float(np.prod(np.ptp(proj, axis=0)))
        best = (area, d) if best is None or area < best[0] else best
    d = np.array([1.0, 0.0]) if best is None else best[1]
    u = d[0] * e1 + d[1] * e2
    axes = np.stack([u, np.cross(n, u), n])
    proj = obj.points @ axes.T
    lo, hi = proj.min(axis=0), proj.max(axis=0)
    lo[2] = float(obj.offset)
    return SeenBox(axes, lo, hi)


def seen_box_sdf(obj: TabletopObject):
    """Signed distance (m, positive outside) to :func:`seen_box` of ``obj``: world points (N, 3) -> (N,)."""
    return seen_box(obj).sdf


def seen_shell_sdf(points):
    """The seen points (world, (N, 3)) as a shell ``SEEN_SHELL`` thick on either side: the distance to the
    nearest point less that, a host callable world points (M, 3) -> (M,) m (negative within the shell)."""
    from scipy.spatial import KDTree

    tree = KDTree(np.asarray(points, np.float64))

    def sdf(p):
        p = np.asarray(p, np.float64).reshape(-1, 3)
        distance, _ = tree.query(p, workers=kd_workers(len(p)))
        return distance - SEEN_SHELL

    return sdf


def rim_frames(obj: TabletopObject, box: SeenBox) -> list[tuple[np.ndarray, np.ndarray]]:
    """The rim family's (rotation, aim) pairs (world): at ``RIM_AZIMUTHS`` azimuths about the box centre
    with seen points within half a step of them, the hand from above (z = -n), closing along the
    horizontal direction d out from the centre (y = d, both signs), aimed at the outermost seen point
    there, ``RIM_DEPTH`` below the highest seen point within 1 cm of it."""
    u, v, n = box.axes
    rel = np.asarray(obj.points, np.float64) - box.centre
    flat_u, flat_v, height = rel @ u, rel @ v, rel @ n
    azimuth, radius = np.arctan2(flat_v, flat_u), np.hypot(flat_u, flat_v)
    step = 2.0 * math.pi / RIM_AZIMUTHS
    out = []
    for k in range(RIM_AZIMUTHS):
        phi = k * step
        near = np.abs(np.angle(np.exp(1j * (azimuth - phi)))) < step / 2
        if np.count_nonzero(near) < 3:
            continue
        r_out = float(radius[near].max())
        top = float(height[near & (radius > r_out - 0.01)].max())
        d = math.cos(phi) * u + math.sin(phi) * v
        aim = box.centre + r_out * d + (top - RIM_DEPTH) * n
        out.extend((np.stack([np.cross(y, -n), y, -n], axis=1), aim) for y in (d, -d))
    return out


def _hand_clearance(hand: ParallelHand, T: np.ndarray, opening: np.ndarray, table_fn) -> float:
    """The lowest height (m) of any hand point (radius included) above the table plane, hand at T, opening."""
    pts, rad = hand.points(jnp.asarray(opening, jnp.float32)).all_points()
    world = np.asarray(pts, np.float64) @ T[:3, :3].T + T[:3, 3]
    return float(np.min(table_fn(world) - np.asarray(rad, np.float64)))


def place_jaws(
    hand: ParallelHand,
    R,
    centre,
    s_max: float,
    obj_sdf,
    table_normal,
    table_offset: float,
    max_backoff: float,
    mu: float = MU,
) -> JawPlacement:
    """The guarded approach of the open gripper along its z axis ``R[:, 2]`` through ``centre`` (world): it
    slides from ``s_max`` m back towards ``centre`` until it touches the object (``obj_sdf``, host callable
    world (N, 3) -> (N,) m) or the table plane ``table_normal . p = table_offset``, then backs off until the
    jaws closed on the object (``ParallelHand.close_centred``) hold (this module's docstring); where no step holds,
    the placement at the first contact. The planner calls it on the seen points' box, the simulated rig on
    the true object."""
    R, centre = np.asarray(R, np.float64), np.asarray(centre, np.float64)
    a = R[:, 2]
    table_fn, env_fn = table_fields(obj_sdf, table_normal, table_offset)
    R32, c32 = jnp.asarray(R, jnp.float32), jnp.asarray(centre, jnp.float32)
    s, slid = approach(hand, host_field(env_fn), R32, c32, float(s_max), 128)
    s, slid = float(s), bool(slid)
    field = host_field(obj_sdf)
    first = None
    for extra in np.arange(0.0, max_backoff + 1e-9, BACKOFF_STEP):
        T = np.eye(4)
        T[:3, :3] = R
        t, opening, touched = hand.close_centred(field, R32, jnp.asarray(centre - (s + extra) * a, jnp.float32))
        T[:3, 3], opening, touched = np.asarray(t), np.asarray(opening, np.float64), np.asarray(touched, bool)
        t32, o32 = jnp.asarray(T[:3, 3], jnp.float32), jnp.asarray(opening, jnp.float32)
        check = antipodal_check(hand, field, R32, t32, o32, jnp.asarray(touched), mu=mu)
        contacts = np.asarray(check.contacts, np.float64)[touched]
        clear = _hand_clearance(hand, T, np.asarray(opening), table_fn) >= -TABLE_TOLERANCE
        placed = JawPlacement(
            T, np.asarray(opening, np.float64), touched, np.asarray(check.in_cone, bool), contacts, slid, clear, a
        )
        first = placed if first is None else first
        if placed.holds:
            return placed
    assert first is not None  # the range holds 0.0
    return first


def _frames(box: SeenBox, mode: str) -> list[np.ndarray]:
    """The hand rotations (columns x, y = closing direction, z = approach), both signs of y: from above
    (``mode`` "top") closing along either horizontal box axis; else horizontally along a box axis whose
    direction does not point back at the robot (the world origin), closing along the other."""
    u, v, n = box.axes
    if mode == "top":
        pairs = [(-n, u), (-n, v)]
    else:
        c = box.centre
        to_obj = np.array([c[0], c[1], 0.0]) / max(float(np.hypot(c[0], c[1])), 1e-9)
        pairs = [(a, np.cross(n, a)) for a in (u, -u, v, -v) if a @ to_obj > -0.1]
    out = []
    for a, y in pairs:
        for sign in (1.0, -1.0):
            yy = sign * y / np.linalg.norm(y)
            out.append(np.stack([np.cross(yy, a), yy, a], axis=1))
    return out


def jaw_initial_grasps(
    depth,
    T_world_cam,
    sensor: DepthSensor,
    robot: Robot,
    hand: ParallelHand,
    q_rest,
    *,
    table_z: float | None = None,
    sdf=None,
    table_tolerance: float = 0.01,
    max_height: float = 0.5,
    cluster_radius: float = 0.02,
    horizontal_threshold: float = math.radians(45.0),
    ransac_iterations: int = 300,
    seed: int = 0,
    max_backoff: float = 0.06,
    mu: float = MU,
    ik: bool = True,
    ik_seeds: int = IK_SEEDS,
    ik_batch: int = IK_BATCH,
) -> list[InitialGrasp]:
    """Every placement of the parallel gripper's initial grasp from one depth image of the object on the
    table, best first (the procedure: this module's docstring). Arguments as
    :func:`nbvjax.grasps.initial_grasps`' (``robot`` the arm carrying ``hand``, a ``ParallelHand``);
    ``sdf`` None plans on the seen points' box (:func:`seen_box_sdf`). Returns :class:`InitialGrasp` s
    (world frame; ``hand_q`` the jaw opening (2,) m; ``contacts`` the touching jaws'). Raises ValueError
    naming the argument for bad input (as ``initial_grasps``) or a ``hand`` that is not a ParallelHand."""
    if not isinstance(hand, ParallelHand):
        raise ValueError(f"hand must be an nbvjax.hands.ParallelHand, got {type(hand).__name__}")
    depth, T_wc, q_rest = check_initial_inputs(depth, T_world_cam, sensor, robot, q_rest, table_z, 0.0, sdf)
    segmentation = SegmentationOptions(table_tolerance, max_height, cluster_radius, ransac_iterations)
    obj, _ = seen_object(depth, T_wc, sensor, table_z, segmentation, seed, sdf, 0.0)
    box = seen_box(obj)
    obj_sdf = box.sdf if sdf is None else sdf
    axes = grasp_axes(obj, horizontal_threshold)
    centre = box.centre
    s_max = float(np.max(np.linalg.norm(obj.points - centre, axis=1))) + APPROACH_START
    # The principal axis's family first, then the other: a round object's axis says little, and a side
    # approach to an object lower than the hand is thick meets the table.
    modes = [axes.mode] + [mode for mode in ("top", "side") if mode != axes.mode]
    framed = [(mode, R) for mode in modes for R in _frames(box, mode)]
    placed = [place_jaws(hand, R, centre, s_max, obj_sdf, obj.normal, obj.offset, max_backoff, mu) for _, R in framed]
    if not any(p.slid and p.holds for p in placed):  # wider than the jaws open both ways: take its edge
        edge_sdf = seen_shell_sdf(obj.points) if sdf is None else sdf
        reach = RIM_DEPTH + APPROACH_START
        for R, aim in rim_frames(obj, box):
            framed.append(("rim", R))
            placed.append(place_jaws(hand, R, aim, reach, edge_sdf, obj.normal, obj.offset, max_backoff, mu))
    Ts, openings = np.stack([p.T for p in placed]), np.stack([p.opening for p in placed])
    if ik:
        q, ik_ok = solve_arm(robot, q_rest, Ts, openings, axes.table_at, int(ik_batch), int(ik_seeds), seed, hand)
    else:
        q, ik_ok = np.broadcast_to(q_rest, (len(placed), len(q_rest))).copy(), np.ones(len(placed), bool)
    return _ranked(obj, replace(axes, centre=centre), placed, [mode for mode, _ in framed], q, ik_ok, q_rest, ik)


def _ranked(
    obj: TabletopObject, axes: GraspAxes, placed: list[JawPlacement], modes: list[str], q, ik_ok, q_rest, ik: bool
):
    """Every placement (``modes[i]`` its family) as an :class:`InitialGrasp`: valid ones first (IK reached,
    the approach touched, the jaws hold), then those of the principal axis's family (``axes.mode``), then
    the narrowest grip (the points' extent across the jaws, cm), then the least motion."""
    keys = []
    for i, p in enumerate(placed):
        valid = bool(ik_ok[i] and p.slid and p.holds)
        width = float(np.ptp((obj.points - axes.centre) @ p.T[:3, 1]))
        keys.append((not valid, modes[i] != axes.mode, round(width, 2), float(np.max(np.abs(q[i] - q_rest))), i))
    keys.sort()
    signed_axis = axes.axis * np.sign(axes.axis @ np.array([1.0, 1.0, 1.0]) + 1e-12)
    return [
        InitialGrasp(
            placed[i].T,
            placed[i].opening,
            obj.points,
            axes.centre,
            signed_axis,
            placed[i].a,
            modes[i],
            axes.table_at,
            placed[i].contacts,
            q[i] if (ik and ik_ok[i]) else None,
            not invalid,
        )
        for invalid, _, _, _, i in keys
    ]
