"""Candidate re-grasps of a parallel-jaw gripper on the partial model (issue 19): :func:`jaw_candidate_grasps`.

The candidates are the BarrettHand's (:func:`nbvjax.grasps.candidate_grasps`): approach directions on a
Fibonacci lattice in the world frame (from below up to ``max_upward``) through the centre of the seen
surface, rolls about the approach axis; each open gripper slides in along its approach line until first
contact with the model's metric field, backs off by each standoff and closes its jaws with
``hand.close_centred`` (coupled: the first contact stops both; while one jaw alone touches, the wrist
complies along the jaws' axis and they close again, as the initial grasp and the rig's grasp do). All
candidates are evaluated in one jitted, chunked ``lax.map``.

Legal: the approach started free and touched, no hand point penetrates the model by more than the
tolerance, none is below the table top, both jaws touch and each pushes inside its friction cone (the
test of :func:`nbvjax.hands.antipodal_check`, mu = 0.5, at each jaw's contact: the centre of its contact
patch, the jaw's sample points within the contact tolerance, moved onto the surface; the normal is the
field's central-difference gradient there).

Score (two jaws in place of the BarrettHand's Ferrari-Canny epsilon; in (0, 1]): the antipodal margin
times the centring, ``m * (1 - min(1, d / r))``. ``m = (c - c_min) / (1 - c_min)`` with c the smaller of
the two jaws' cos(angle between its push and the inward surface normal) and ``c_min = cos(atan(mu))``
(0 on the cone's edge, 1 for pushes along both normals); d is the distance from the midpoint of the two
contacts to the seen surface's centre and r the occupied region's radius about it (a grip through the
middle of the object holds it against its weight best). The survivors, best first, go through batched
IK (:func:`nbvjax.grasps.solve_arm` with the hand) until ``top_k`` are legal. Object frame unless said;
metres, radians; openings are the jaws' joint values (2,), m.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from nbvjax._checks import require
from nbvjax.grasps.arm import IK_BATCH, IK_SEEDS, solve_arm
from nbvjax.grasps.candidates import (
    TABLE_Z,
    ApproachTarget,
    CandidateOptions,
    approach_target,
    candidate_rotations,
    check_candidate_inputs,
    or_half_voxel,
)
from nbvjax.grasps.closing import approach_until_contact, jax_loop
from nbvjax.grasps.evaluation import finite_normal
from nbvjax.grasps.field import metric_field
from nbvjax.grasps.hand import transform_points
from nbvjax.grasps.initial import TABLE_TOLERANCE
from nbvjax.grasps.results import Grasp
from nbvjax.hands import MU, ParallelHand, friction_cone_cos
from nbvjax.raycast import SurfaceField, sample_field
from nbvjax.volume import Volume

__all__ = ["JAW_STANDOFFS", "JawBatch", "jaw_candidate_grasps", "jaw_scores"]

JAW_STANDOFFS = (0.0, 0.015, 0.03)
"""m the gripper backs off from its first contact before the jaws close (each a candidate)."""


class JawBatch(eqx.Module):
    """Evaluated jaw candidates, one row per candidate and standoff (object frame): ``T_obj_hand`` (..., 4, 4)
    the grasp frame at closing; ``opening`` (..., 2) jaw values (m); ``ok`` the approach started free and
    touched; ``touch`` (..., 2); ``contacts`` and outward unit ``normals`` (..., 2, 3); ``cos_angle``
    (..., 2) dot(push, -normal) per jaw; ``penetration`` the deepest any hand point reaches into the model
    (m); ``z_low`` the lowest hand point's height above the table top (m, world z)."""

    T_obj_hand: jax.Array
    opening: jax.Array
    ok: jax.Array
    touch: jax.Array
    contacts: jax.Array
    normals: jax.Array
    cos_angle: jax.Array
    penetration: jax.Array
    z_low: jax.Array


class _JawScene(eqx.Module):
    field: SurfaceField
    truncation: float = eqx.field(static=True)
    mu: float = eqx.field(static=True)
    h_normal: float = eqx.field(static=True)
    n_approach: int = eqx.field(static=True)
    chunk: int = eqx.field(static=True)
    target: jax.Array
    s_max: jax.Array
    T_world_obj: jax.Array
    table_z: jax.Array
    contact_tol: jax.Array
    standoffs: jax.Array


def _patch_contacts(hand: ParallelHand, scene: _JawScene, field_fn, R, t, opening):
    """Each jaw's contact (2, 3): the centre of its contact patch (its sample points within the contact
    tolerance of the surface; the closest point where none is) moved onto the surface, the outward unit
    normal there (2, 3), the clearance of each jaw (2,) and dot(push, -normal) (2,)."""
    jaws = transform_points(R, t, hand.jaws_at(hand.fraction(opening)))  # (2, Pm, 3)
    d = field_fn(jaws) - hand.jaw_radius
    gap = jnp.min(d, axis=-1)
    w = (d <= jnp.maximum(scene.contact_tol, gap[:, None])).astype(jnp.float32)
    centre = jnp.sum(w[..., None] * jaws, axis=1) / jnp.sum(w, axis=1, keepdims=True)
    n = finite_normal(field_fn, centre, jnp.float32(scene.h_normal))
    contacts = centre - n * field_fn(centre)[:, None]
    push = hand.closing_directions @ R.T  # (2, 3)
    return contacts, n, gap, jnp.sum(push * -n, axis=-1)


def _at(hand: ParallelHand, scene: _JawScene, field_fn, R, ok, t) -> JawBatch:
    """Close the jaws with the grasp frame at (R, t), the wrist complying along their axis
    (``ParallelHand.close_centred``, as the rig's grasp does), and evaluate the grasp there (one row)."""
    t, opening, _ = hand.close_centred(field_fn, R, t, n_steps=32, n_bisect=10, loop=jax_loop)
    contacts, normals, gap, cos_angle = _patch_contacts(hand, scene, field_fn, R, t, opening)
    pts, rad = hand.points(opening).all_points()
    p_obj = transform_points(R, t, pts)
    penetration = -jnp.min(field_fn(p_obj) - rad)
    Rw, tw = scene.T_world_obj[:3, :3], scene.T_world_obj[:3, 3]
    z_low = jnp.min(transform_points(Rw, tw, p_obj)[:, 2] - rad) - scene.table_z
    T = jnp.eye(4, dtype=jnp.float32).at[:3, :3].set(R).at[:3, 3].set(t)
    return JawBatch(T, opening, ok, gap <= scene.contact_tol, contacts, normals, cos_angle, penetration, z_low)


@eqx.filter_jit
def _evaluate(hand: ParallelHand, scene: _JawScene, R) -> JawBatch:
    """Every rotation R (N, 3, 3) at every standoff: a :class:`JawBatch` with leading axis N * K."""
    field_fn = lambda p: scene.truncation * sample_field(scene.field, p)
    pts, rad = hand.points(hand.open_opening).all_points()

    def one(Ri):
        a, c = Ri[:, 2], scene.target
        s, ok = approach_until_contact(field_fn, pts, rad, Ri, c, a, scene.s_max, scene.n_approach, 10, jax_loop)
        return jax.vmap(lambda k: _at(hand, scene, field_fn, Ri, ok, c - (s + k) * a))(scene.standoffs)

    out = jax.lax.map(one, R, batch_size=scene.chunk)
    return jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), out)


def jaw_scores(
    batch: JawBatch, pen_tol: float, center, radius: float, mu: float = MU, min_z_low: float = -TABLE_TOLERANCE
):
    """Checks and scores of evaluated candidates (NumPy ``batch``; this module's docstring): returns (order,
    scores (N,)): the legal candidates with a positive score, best first (stable), and every score (0 for
    an illegal candidate)."""
    cos_min = friction_cone_cos(mu)
    cos_angle = np.asarray(batch.cos_angle, np.float64)
    legal = (
        np.asarray(batch.ok)
        & (np.asarray(batch.penetration) <= pen_tol)
        & (np.asarray(batch.z_low) >= min_z_low)
        & np.all(batch.touch, axis=1)
        & np.all(cos_angle >= cos_min, axis=1)
    )
    margin = (cos_angle.min(axis=1) - cos_min) / (1.0 - cos_min)
    mid = np.asarray(batch.contacts, np.float64).mean(axis=1)
    centring = 1.0 - np.minimum(1.0, np.linalg.norm(mid - np.asarray(center, np.float64), axis=1) / radius)
    scores = np.where(legal, np.clip(margin, 0.0, 1.0) * centring, 0.0)
    order = [int(i) for i in np.argsort(-scores, kind="stable") if legal[i] and scores[i] > 0]
    return order, scores


def jaw_candidate_grasps(
    volume: Volume,
    T_world_obj,
    robot,
    hand: ParallelHand,
    q_rest,
    *,
    table_z: float = TABLE_Z,
    n_approaches: int = 64,
    n_rolls: int = 4,
    standoffs: tuple[float, ...] = JAW_STANDOFFS,
    top_k: int = 10,
    seed: int = 0,
    max_upward: float = math.sin(math.radians(20.0)),
    mu: float = MU,
    penetration_tolerance: float | None = None,
    contact_tolerance: float | None = None,
    ik_batch: int = IK_BATCH,
    ik_seeds: int = IK_SEEDS,
    chunk: int = 64,
) -> list[Grasp]:
    """The best ``top_k`` legal grasps of the parallel gripper ``hand`` on the partial model ``volume``,
    best first (the procedure and the score: this module's docstring). Arguments as
    :func:`nbvjax.grasps.candidate_grasps`' (no spreads or torsion; ``mu`` the antipodal check's friction).
    Returns :class:`Grasp` s with ``hand_q`` the jaw opening (2,) m and ``score`` in (0, 1]. Raises
    ValueError naming the argument for bad input (before anything is traced)."""
    require(isinstance(hand, ParallelHand), f"hand must be an nbvjax.hands.ParallelHand, got {type(hand).__name__}")
    T_wo, q_rest = check_candidate_inputs(volume, T_world_obj, robot, q_rest)
    options = CandidateOptions(
        table_z=table_z,
        n_approaches=n_approaches,
        n_rolls=n_rolls,
        spreads=(0.0,),
        standoffs=standoffs,
        top_k=top_k,
        seed=seed,
        max_upward=max_upward,
        mu=mu,
        torsion=0.0,
        penetration_tolerance=or_half_voxel(penetration_tolerance, volume),
        contact_tolerance=or_half_voxel(contact_tolerance, volume),
        ik_batch=ik_batch,
        ik_seeds=ik_seeds,
        chunk=chunk,
    ).checked()
    friction_cone_cos(options.mu)
    target = approach_target(volume)
    Rs, _ = candidate_rotations(T_wo, options)
    batch = jax.tree_util.tree_map(np.asarray, _evaluate(hand, _scene(volume, target, T_wo, options), jnp.asarray(Rs)))
    order, scores = jaw_scores(batch, options.penetration_tolerance, target.center, target.radius, options.mu)
    return _select(batch, order, scores, robot, hand, q_rest, T_wo, options)


def _scene(volume: Volume, target: ApproachTarget, T_wo: np.ndarray, options: CandidateOptions) -> _JawScene:
    return _JawScene(
        field=metric_field(volume),
        truncation=float(volume.truncation),
        mu=float(options.mu),
        h_normal=0.5 * float(volume.voxel_size),
        n_approach=target.n_approach,
        chunk=int(options.chunk),
        target=jnp.asarray(target.center, jnp.float32),
        s_max=jnp.float32(target.s_max),
        T_world_obj=jnp.asarray(T_wo, jnp.float32),
        table_z=jnp.float32(options.table_z),
        contact_tol=jnp.float32(options.contact_tolerance),
        standoffs=jnp.asarray(options.standoffs, jnp.float32),
    )


def _select(batch: JawBatch, order, scores, robot, hand, q_rest, T_wo, options: CandidateOptions) -> list[Grasp]:
    """The first ``top_k`` of ``order`` as :class:`Grasp` s; with ``q_rest``, only those the arm reaches."""
    T_obj_hand = np.asarray(batch.T_obj_hand, np.float64)
    opening = np.asarray(batch.opening, np.float64)
    grasp = lambda i, q_arm: Grasp(
        T_obj_hand[i], opening[i], float(scores[i]), np.asarray(batch.contacts[i], np.float64), q_arm
    )
    if q_rest is None:
        return [grasp(i, None) for i in order[: options.top_k]]
    out: list[Grasp] = []
    for start in range(0, len(order), options.ik_batch):
        idx = np.asarray(order[start : start + options.ik_batch])
        q, ok = solve_arm(
            robot,
            q_rest,
            T_wo @ T_obj_hand[idx],
            opening[idx],
            options.table_z,
            options.ik_batch,
            options.ik_seeds,
            options.seed,
            hand,
        )
        for j, i in enumerate(idx):
            if ok[j]:
                out.append(grasp(i, q[j]))
                if len(out) == options.top_k:
                    return out
    return out
