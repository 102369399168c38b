"""Candidate regrasps on the partial model (paper Sec. IV): :func:`candidate_grasps`.

The paper regrasps with OpenRAVE candidates on the partial mesh; here, on a :class:`~nbvjax.volume.Volume`
(object frame): approach directions on a Fibonacci lattice (:func:`nbvjax.views.fibonacci_lattice`, from
the south pole up to ``max_upward``, in the WORLD frame) through the centre of the seen object, rolls
about the approach axis and hand spreads. Procedure per candidate (all candidates in one jitted, chunked
``lax.map``, :mod:`nbvjax.grasps.evaluation`): the open hand (spread set, proximal joints at 0) slides
along the approach line until first contact with the field and backs off by each standoff; the fingers
close until contact; the grasp is rejected if any hand primitive penetrates the object by more than the
tolerance, any is below the table top, fewer than two fingers touch, or its epsilon quality is 0 (no
force closure). Contacts: fingers in contact plus the palm if it touches (the palm contact enters the
quality, not ``Grasp.contacts``); normals from the field's central-difference gradient; torques about the
target scaled by the occupied region's radius. The survivors, best quality first, go through batched IK
(arm joints free, from ``q_rest``, nearest solution to it; the arm's links 3-7 must stay above the table)
until ``top_k`` are legal.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from nbvjax._checks import require
from nbvjax.grasps.arm import IK_BATCH, IK_SEEDS, solve_arm
from nbvjax.grasps.evaluation import CandidateBatch, EvaluationScene, SearchSteps, best_first, evaluate_batch
from nbvjax.grasps.field import metric_field
from nbvjax.grasps.hand import HandModel, hand_model, hand_tables
from nbvjax.grasps.initial import TABLE_TOLERANCE
from nbvjax.grasps.inputs import rigid64, values_in
from nbvjax.grasps.pinch import (
    PINCH_SPREADS,
    TABLE_CLEARANCE,
    footprint_axes,
    lowest_per_frame,
    model_height,
    on_seen_surface,
    pinch_frames,
    pinch_standoffs,
)
from nbvjax.grasps.results import Grasp
from nbvjax.kinematics import Robot
from nbvjax.kinematics.fk import check_q
from nbvjax.robots import BH_SPREAD_MAX
from nbvjax.views import fibonacci_lattice
from nbvjax.volume import Volume

__all__ = [
    "TABLE_Z",
    "ApproachTarget",
    "CandidateOptions",
    "approach_target",
    "candidate_grasps",
    "candidate_rotations",
    "check_candidate_inputs",
    "or_half_voxel",
    "pinch_grasps",
]

TABLE_Z = 0.0  # default table-top height (m, world z): the simulator's Table().top_z


@dataclass(frozen=True)
class CandidateOptions:
    """The keyword arguments of :func:`candidate_grasps` (its defaults are theirs), checked by :meth:`checked`.

    Attributes:
        table_z: the table top's height (m, world z): the plane no hand primitive may go below.
        n_approaches: approach directions on a Fibonacci lattice over the sphere in the WORLD frame,
            restricted to directions whose z component is <= ``max_upward`` (a hand cannot come up
            through the table), all aimed through the centre of the volume's occupied region (field <= 0).
        n_rolls: rolls about the approach axis, evenly over 2 pi. spreads: hand spreads tried (rad).
        standoffs: distances (m, >= 0) the hand backs off along the approach line from its first contact
            before the fingers close, each a candidate of its own (as OpenRAVE's grasper does). Backing
            off grasps with the fingertips: on an object lower than the fingers are long, a hand whose
            palm rests on it closes its fingers through the table.
        top_k: at most this many grasps are returned. seed: IK seed configurations.
        mu, torsion: friction coefficient and torsional friction length (m) of the quality measure.
        penetration_tolerance: largest allowed penetration of any hand primitive into the object (m;
            ``candidate_grasps``' None: half a voxel). contact_tolerance: a finger within this of the
            surface touches (m; None: half a voxel).
        ik_batch, ik_seeds: targets per IK call (fixed, padded: one compilation) and seeds per target.
        chunk: candidates evaluated per vectorised step (bounds memory).
    """

    table_z: float
    n_approaches: int
    n_rolls: int
    spreads: tuple[float, ...]
    standoffs: tuple[float, ...]
    top_k: int
    seed: int
    max_upward: float
    mu: float
    torsion: float
    penetration_tolerance: float
    contact_tolerance: float
    ik_batch: int
    ik_seeds: int
    chunk: int

    def checked(self) -> CandidateOptions:
        """These options validated (ValueError naming the argument), counts as ints, sequences as float tuples."""
        require(np.isfinite(self.table_z), f"table_z must be a finite height (m), got {self.table_z!r}")
        for name in ("n_approaches", "n_rolls", "top_k", "ik_batch", "ik_seeds", "chunk"):
            v = getattr(self, name)
            require(isinstance(v, (int, np.integer)) and v >= 1, f"{name} must be a positive int, got {v!r}")
        spreads = values_in(self.spreads, "spreads", BH_SPREAD_MAX, "values in [0, pi] rad")
        require(
            self.mu > 0 and self.torsion >= 0,
            f"mu must be positive and torsion non-negative, got {self.mu}, {self.torsion}",
        )
        standoffs = values_in(self.standoffs, "standoffs", 0.2, "distances in [0, 0.2] m")
        ints = {
            name: int(getattr(self, name))
            for name in ("n_approaches", "n_rolls", "top_k", "ik_batch", "ik_seeds", "chunk")
        }
        return CandidateOptions(
            **{
                **vars(self),
                **ints,
                "table_z": float(self.table_z),
                "spreads": spreads,
                "standoffs": standoffs,
            }
        )


@dataclass(frozen=True)
class ApproachTarget:
    """Where the approach lines aim (object frame): ``center`` (3,) of the seen surface, ``radius`` of the
    occupied region about it (m), the approach start ``s_max`` (m) and its scan steps ``n_approach``."""

    center: np.ndarray
    radius: float
    s_max: float
    n_approach: int


def candidate_grasps(
    volume: Volume,
    T_world_obj,
    robot: Robot,
    q_rest,
    *,
    table_z: float = TABLE_Z,
    n_approaches: int = 64,
    n_rolls: int = 4,
    spreads: tuple[float, ...] = (0.0, math.pi / 3),
    standoffs: tuple[float, ...] = (0.0, 0.02, 0.04),
    top_k: int = 10,
    seed: int = 0,
    max_upward: float = math.sin(math.radians(20.0)),
    mu: float = 0.5,
    torsion: float = 0.005,
    penetration_tolerance: float | None = None,
    contact_tolerance: float | None = None,
    ik_batch: int = IK_BATCH,
    ik_seeds: int = IK_SEEDS,
    chunk: int = 64,
) -> list[Grasp]:
    """The best ``top_k`` legal BarrettHand grasps on the partial model ``volume``, best first (the
    procedure: this module's docstring; the keyword arguments: :class:`CandidateOptions`).

    Args:
        volume: the object's volume (object frame). Its combined field times the truncation serves as a
            signed distance (m, clipped at +-mu; unknown space counts as inside, space outside the
            volume as free); its zero level set is the confidence mesh's surface.
        T_world_obj: (4, 4) object pose on the table (world = robot base frame).
        robot: the WAM + BarrettHand robot; q_rest: (dof,) its current configuration (IK starts there);
            None skips the reachability check (``q_arm`` is then None).

    Returns a list of :class:`Grasp` (``q_arm`` set unless ``q_rest`` is None), sorted by ``score``
    descending, at most ``top_k``. Raises ValueError for bad inputs (before anything is traced).
    """
    T_wo, q_rest = check_candidate_inputs(volume, T_world_obj, robot, q_rest)
    options = CandidateOptions(
        table_z=table_z,
        n_approaches=n_approaches,
        n_rolls=n_rolls,
        spreads=spreads,
        standoffs=standoffs,
        top_k=top_k,
        seed=seed,
        max_upward=max_upward,
        mu=mu,
        torsion=torsion,
        penetration_tolerance=or_half_voxel(penetration_tolerance, volume),
        contact_tolerance=or_half_voxel(contact_tolerance, volume),
        ik_batch=ik_batch,
        ik_seeds=ik_seeds,
        chunk=chunk,
    ).checked()
    return _best_grasps(volume, T_wo, robot, q_rest, options)


def check_candidate_inputs(volume: Volume, T_world_obj, robot: Robot, q_rest) -> tuple[np.ndarray, np.ndarray | None]:
    """The checked object pose (float64) and rest configuration (:func:`_check_robot`)."""
    require(isinstance(volume, Volume), f"volume must be a Volume, got {type(volume).__name__}")
    T_wo = rigid64(T_world_obj, "T_world_obj")
    return T_wo, _check_robot(robot, q_rest)


def or_half_voxel(tolerance: float | None, volume: Volume) -> float:
    """``tolerance`` (m) as a float, or half the volume's voxel when it is None."""
    return 0.5 * float(volume.voxel_size) if tolerance is None else float(tolerance)


def pinch_grasps(
    volume: Volume,
    T_world_obj,
    robot: Robot,
    q_rest,
    *,
    table_z: float = TABLE_Z,
    top_k: int = 10,
    seed: int = 0,
    mu: float = 0.5,
    torsion: float = 0.005,
    penetration_tolerance: float | None = None,
    contact_tolerance: float | None = None,
    ik_batch: int = IK_BATCH,
    ik_seeds: int = IK_SEEDS,
    chunk: int = 16,
) -> list[Grasp]:
    """The best ``top_k`` legal fingertip pinches (:mod:`nbvjax.grasps.pinch`) on the partial model
    ``volume``, best first: :func:`candidate_grasps` with the pinch's frames (from above, across and along
    the seen footprint, straight down), spreads ``PINCH_SPREADS``, the palm raised by every
    one of ``pinch_standoffs()`` above the open hand's first contact, the approach and the closing fingers
    stopping on the table as on the model, and the closed hand at least ``TABLE_CLEARANCE`` above the
    table. Arguments as :func:`candidate_grasps`'. Raises ValueError for bad inputs."""
    T_wo, q_rest = check_candidate_inputs(volume, T_world_obj, robot, q_rest)
    options = CandidateOptions(
        table_z=table_z,
        n_approaches=1,
        n_rolls=1,
        spreads=PINCH_SPREADS,
        standoffs=pinch_standoffs(),
        top_k=top_k,
        seed=seed,
        max_upward=math.sin(math.radians(20.0)),  # unused: the pinch has its own frames
        mu=mu,
        torsion=torsion,
        penetration_tolerance=or_half_voxel(penetration_tolerance, volume),
        contact_tolerance=or_half_voxel(contact_tolerance, volume),
        ik_batch=ik_batch,
        ik_seeds=ik_seeds,
        chunk=chunk,
    ).checked()
    return _best_grasps(volume, T_wo, robot, q_rest, options, pinch=True)


def _pinch_rotations(volume: Volume, T_world_obj: np.ndarray) -> np.ndarray:
    """The pinch's hand rotations (n, 3, 3) in the object frame, from the seen surface's footprint."""
    R_ow = T_world_obj[:3, :3].T
    vox = np.asarray(volume.observed) & (np.abs(np.asarray(volume.sdf)) < volume.truncation)
    if not vox.any():
        vox = np.asarray(volume.combined_field()) <= 0
    pts = np.asarray(volume.centers(), np.float64)[vox] @ T_world_obj[:3, :3].T + T_world_obj[:3, 3]
    up = np.array([0.0, 0.0, 1.0])
    long, short = footprint_axes(pts, up)
    return R_ow @ pinch_frames(long, short, up)


def _best_grasps(
    volume: Volume,
    T_wo: np.ndarray,
    robot: Robot,
    q_rest: np.ndarray | None,
    options: CandidateOptions,
    pinch: bool = False,
) -> list[Grasp]:
    """Every candidate (with ``pinch``: the pinch's frames and spreads, the table stopping the hand, the
    model cut off above the seen object's top, the fingertips on the seen surface, only the lowest legal
    palm height of each frame) evaluated in one batch
    on ``volume``, ranked by quality, the first ``top_k`` legal (and, with ``q_rest``, reachable) ones as
    :class:`Grasp` s (:func:`_select`)."""
    model = hand_model(robot)
    target = approach_target(volume)
    if pinch:
        frames = _pinch_rotations(volume, T_wo)
        Rs = np.concatenate([frames] * len(options.spreads))
        sp_index = np.repeat(np.arange(len(options.spreads), dtype=np.int32), len(frames))
    else:
        Rs, sp_index = candidate_rotations(T_wo, options)
    ceiling = None
    if pinch:  # the seen object's top (a voxel above it): higher up the model is the last hand's own volume
        ceiling = options.table_z + model_height(volume, T_wo, options.table_z) + float(volume.voxel_size)
    batch = _evaluate(model, volume, target, Rs, sp_index, T_wo, options, ceiling)
    ranked = best_first(
        batch,
        options.penetration_tolerance,
        target.center,
        target.radius,
        mu=options.mu,
        torsion=options.torsion,
        min_z_low=TABLE_CLEARANCE if pinch else -TABLE_TOLERANCE,
    )
    if pinch:  # each frame's lowest palm height among those on the seen surface: the whole order is needed
        scores = dict(ranked)
        seen = lambda i: bool(np.all(on_seen_surface(volume, batch.contacts[i][:3][batch.touch[i]])))
        order = lowest_per_frame([i for i in scores if seen(i)], len(options.standoffs))
        ranked = iter([(i, scores[i]) for i in order])
    sp = np.repeat(np.asarray(options.spreads, np.float32)[sp_index], len(options.standoffs))
    return _select(batch, ranked, sp, robot, q_rest, T_wo, options, "pinch" if pinch else "regrasp")


def _check_robot(robot: Robot, q_rest) -> np.ndarray | None:
    """The checked rest configuration (float64) or None (no reachability check)."""
    require(isinstance(robot, Robot), f"robot must be an nbvjax.Robot, got {type(robot).__name__}")
    if q_rest is None:
        return None
    q_rest = np.asarray(check_q(robot, q_rest, "q_rest"), np.float64)
    require(q_rest.ndim == 1, f"q_rest must have shape ({robot.num_joints},), got {q_rest.shape}")
    require(np.all(np.isfinite(q_rest)), "q_rest must be finite")
    return q_rest


def approach_target(volume: Volume) -> ApproachTarget:
    """The approach target: the mean of the seen surface voxels (the seen object, not unknown space; all
    occupied voxels when none is seen), the occupied region's radius about it plus a voxel."""
    vox = float(volume.voxel_size)
    occ = np.asarray(volume.combined_field()) <= 0
    require(np.any(occ), "volume has no occupied (observed-inside or unknown) voxel: nothing to grasp")
    all_centers = np.asarray(volume.centers(), np.float64)
    centers = all_centers[occ]
    surface = np.asarray(volume.observed) & (np.abs(np.asarray(volume.sdf)) < volume.truncation)
    c = all_centers[surface].mean(axis=0) if surface.any() else centers.mean(axis=0)
    radius = float(np.max(np.linalg.norm(centers - c, axis=1))) + vox
    s_max = radius + 0.07  # the open hand reaches 5 cm in front of its palm: start clear of the object
    n_approach = int(np.clip(32 * math.ceil(s_max / vox / 32), 32, 160))  # ~1 voxel steps, in a few sizes
    return ApproachTarget(c, radius, s_max, n_approach)


def _frames(approach: np.ndarray, rolls: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Rotations (n, r, 3, 3) with z = approach (n, 3) and x turned by ``rolls`` from the axis nearest ``up``."""
    z = approach / np.linalg.norm(approach, axis=-1, keepdims=True)
    ref = np.where(
        np.abs(z @ up)[:, None] > 0.95,
        np.array([[1.0, 0.0, 0.0]]) if abs(up[0]) < 0.9 else np.array([[0.0, 1.0, 0.0]]),
        up[None],
    )
    x0 = ref - np.sum(ref * z, axis=-1, keepdims=True) * z
    x0 /= np.linalg.norm(x0, axis=-1, keepdims=True)
    y0 = np.cross(z, x0)
    c, s = np.cos(rolls)[None, :, None], np.sin(rolls)[None, :, None]
    x = c * x0[:, None] + s * y0[:, None]
    y = np.cross(np.broadcast_to(z[:, None], x.shape), x)
    return np.stack([x, y, np.broadcast_to(z[:, None], x.shape)], axis=-1)


def candidate_rotations(T_world_obj: np.ndarray, options: CandidateOptions) -> tuple[np.ndarray, np.ndarray]:
    """Candidate hand rotations (N, 3, 3) in the object frame, approach-major then roll, repeated per
    spread, and each one's spread index (N,) int32."""
    R_ow = T_world_obj[:3, :3].T
    lattice = fibonacci_lattice(int(options.n_approaches), options.max_upward, start="south")  # world frame
    dirs = lattice @ R_ow.T  # approach directions, object frame
    up = R_ow @ np.array([0.0, 0.0, 1.0])
    rolls = 2 * np.pi * np.arange(options.n_rolls) / options.n_rolls
    Rs = _frames(dirs, rolls, up).reshape(-1, 3, 3)
    n_base = len(Rs)
    Rs = np.concatenate([Rs] * len(options.spreads))
    sp_index = np.repeat(np.arange(len(options.spreads), dtype=np.int32), n_base)
    return Rs, sp_index


def _evaluate(
    model: HandModel,
    volume: Volume,
    target: ApproachTarget,
    Rs,
    sp_index,
    T_world_obj,
    options: CandidateOptions,
    pinch_ceiling: float | None = None,
) -> CandidateBatch:
    """Every candidate at every standoff, evaluated in one jitted call on the volume's metric field (NumPy;
    with ``pinch_ceiling`` the pinch's scene: the hand stops on the table too, the model is free above that
    world height)."""
    tabs = [hand_tables(model, jnp.float32(v)) for v in options.spreads]
    tables, statics = jnp.stack([t[0] for t in tabs]), jnp.stack([t[1] for t in tabs])
    steps = SearchSteps(n_approach=target.n_approach, n_close=48, n_bisect=10, chunk=int(options.chunk))
    scene = EvaluationScene(
        field=metric_field(volume),
        truncation=float(volume.truncation),
        target=jnp.asarray(target.center, jnp.float32),
        s_max=jnp.float32(target.s_max),
        T_world_obj=jnp.asarray(T_world_obj, jnp.float32),
        table_z=jnp.float32(options.table_z),
        h_normal=jnp.float32(0.5 * float(volume.voxel_size)),
        contact_tol=jnp.float32(options.contact_tolerance),
        standoffs=jnp.asarray(options.standoffs, jnp.float32),
        table_stops=pinch_ceiling is not None,
        ceiling=math.inf if pinch_ceiling is None else jnp.float32(pinch_ceiling),
    )
    out = evaluate_batch(model, steps, scene, tables, statics, jnp.asarray(Rs, jnp.float32), jnp.asarray(sp_index))
    return jax.tree_util.tree_map(np.asarray, out)


def _select(
    batch: CandidateBatch,
    ranked: Iterator[tuple[int, float]],
    sp,
    robot: Robot,
    q_rest,
    T_world_obj,
    options: CandidateOptions,
    mode: str,
):
    """The first ``top_k`` of ``ranked`` ((index, score) best first, consumed only as far as needed) as
    :class:`Grasp` s of the family ``mode``; with ``q_rest``, only those the arm reaches (IK in batches of
    ``ik_batch`` down the order)."""
    T_obj_hand = np.asarray(batch.T_obj_hand, np.float64)
    hand_q = np.concatenate([sp[:, None], batch.angles], axis=1).astype(np.float64)
    grasp = lambda i, score, q_arm: Grasp(
        T_obj_hand[i],
        hand_q[i],
        float(score),
        np.asarray(batch.contacts[i][:3][batch.touch[i]], np.float64),
        q_arm,
        mode,
    )
    if q_rest is None:  # no reachability check
        return [grasp(i, score, None) for i, score in itertools.islice(ranked, options.top_k)]
    result: list[Grasp] = []
    while chunk := list(itertools.islice(ranked, options.ik_batch)):
        idx = np.asarray([i for i, _ in chunk])
        T_world_hand = T_world_obj @ T_obj_hand[idx]
        q, ok = solve_arm(
            robot, q_rest, T_world_hand, hand_q[idx], options.table_z, options.ik_batch, options.ik_seeds, options.seed
        )
        for j, (i, score) in enumerate(chunk):
            if ok[j]:
                result.append(grasp(i, score, q[j]))
                if len(result) == options.top_k:
                    return result
    return result
