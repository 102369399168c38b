"""Candidate grasp evaluation under jit: approach, back off, close against the volume's field, checks, quality.

Every candidate (a hand rotation and spread, object frame) slides in along its approach line through the
target until first contact, backs off by each standoff, closes its fingers, and reports its contacts and
the checks as one :class:`CandidateBatch` (typed, leading axis = candidate x standoff). :func:`rank`
applies the checks and the Ferrari-Canny quality on the host. Metres, radians; object frame unless said.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterator

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from nbvjax.grasps.closing import approach_until_contact, close_until_contact, jax_loop
from nbvjax.grasps.hand import HandModel, interp_fingers, transform_points
from nbvjax.grasps.quality import (
    bound_directions,
    contact_wrenches,
    epsilon_and_facets,
    epsilon_upper_bounds,
)
from nbvjax.raycast import SurfaceField, sample_field
from nbvjax.robots import BH_PROXIMAL_MAX

__all__ = [
    "CandidateBatch",
    "EvaluationScene",
    "SearchSteps",
    "best_first",
    "evaluate_batch",
    "finite_normal",
    "legal_candidates",
    "rank",
]

BOUND_DIRECTIONS = bound_directions()
"""Unit wrench-space directions of the epsilon upper bounds that order :func:`best_first`'s hulls."""
BOUND_SLACK = 1e-9
"""Relative slack on those bounds, far above rounding (an epsilon is never put above its bound)."""
FACETS_PER_HULL = 8
"""Facets (nearest the origin) of each computed hull that tighten the other candidates' bounds."""
EPSILON_FLOOR = 1e-12
"""``epsilon_from_wrenches`` returns 0 at or below this: a bound there means no force closure."""


class CandidateBatch(eqx.Module):
    """Evaluated candidates, each field with the same leading axes (one per candidate and standoff).

    Fields (object frame): ``T_obj_hand`` (..., 4, 4) ``bhand_grasp`` pose at closing; ``angles`` (..., 3)
    proximal angles at contact (rad); ``ok`` the approach started free and touched; ``touch`` (..., 3)
    fingers within the contact tolerance; ``palm_touch`` the palm too; ``contacts`` and ``normals``
    (..., 4, 3) the closest sample of each finger and of the palm moved onto the surface, with the field's
    outward unit normal there; ``penetration`` the deepest any primitive reaches into the object (m);
    ``z_low`` the lowest primitive point's height above the table top (m, world z).
    """

    T_obj_hand: jax.Array
    angles: jax.Array
    ok: jax.Array
    touch: jax.Array
    palm_touch: jax.Array
    contacts: jax.Array
    normals: jax.Array
    penetration: jax.Array
    z_low: jax.Array


class SearchSteps(eqx.Module):
    """Static step counts: approach scan, finger-closing scan, bisections, candidates per vectorised step."""

    n_approach: int = eqx.field(static=True)
    n_close: int = eqx.field(static=True)
    n_bisect: int = eqx.field(static=True)
    chunk: int = eqx.field(static=True)


class EvaluationScene(eqx.Module):
    """What every candidate is evaluated against (object frame unless said).

    ``field``: the volume's surface field (``metric_field``) whose samples times ``truncation`` (m,
    static) are signed distances; ``target`` (3,) the point every approach line goes through; ``s_max``
    the approach start's distance from it; ``T_world_obj`` (4, 4) and ``table_z`` (world z of the table
    top); ``h_normal`` the normals' central-difference step; ``contact_tol``; ``standoffs`` (K,) back-offs;
    ``table_stops`` (static): the fingertip pinch's scene (:mod:`nbvjax.grasps.pinch`): the approach and
    the closing fingers stop on the table top as on the object (False: the object alone, the table only
    checked after), and the model counts as free above the world height ``ceiling`` (m): the seen
    object's top, above which the unknown space is what the last grasp's hand hid (its own volume), not
    the object.
    """

    field: SurfaceField
    truncation: float = eqx.field(static=True)
    target: jax.Array
    s_max: jax.Array
    T_world_obj: jax.Array
    table_z: jax.Array
    h_normal: jax.Array
    contact_tol: jax.Array
    standoffs: jax.Array
    table_stops: bool = eqx.field(static=True, default=False)
    ceiling: jax.Array | float = math.inf

    def _world_z(self, p):
        return transform_points(self.T_world_obj[:3, :3], self.T_world_obj[:3, 3], p)[..., 2]

    def object_field(self, field_fn):
        """The object's distance (object frame points -> m): ``field_fn``, with ``table_stops`` cut off
        above ``ceiling``."""
        if not self.table_stops:
            return field_fn
        return lambda p: jnp.maximum(field_fn(p), self._world_z(p) - self.ceiling)

    def stopping_field(self, field_fn):
        """What the hand stops on: ``field_fn`` (object frame points -> m), with ``table_stops`` its minimum
        with the height above the table top."""
        if not self.table_stops:
            return field_fn
        return lambda p: jnp.minimum(field_fn(p), self._world_z(p) - self.table_z)


def finite_normal(field_fn, p, h):
    """Outward unit normals at points p (..., 3): the field's central-difference gradient (step h)."""
    e = jnp.eye(3, dtype=jnp.float32) * h
    g = (field_fn(p[..., None, :] + e) - field_fn(p[..., None, :] - e)) / (2 * h)
    return g / jnp.maximum(jnp.linalg.norm(g, axis=-1, keepdims=True), 1e-9)


def _at_standoff(model: HandModel, steps: SearchSteps, scene: EvaluationScene, field_fn, table, static, R, ok, t):
    """Close the fingers with the grasp frame at (R, t) and evaluate the grasp (one :class:`CandidateBatch` row;
    ``ok``: whether its approach touched)."""
    s_rad = model.static_radius
    m_rad = model.moving_radius.reshape(3, -1)
    pts_fn = lambda ang: transform_points(R, t, interp_fingers(table, ang))
    stop_fn = scene.stopping_field(field_fn)
    angles, _ = close_until_contact(stop_fn, pts_fn, m_rad, BH_PROXIMAL_MAX, steps.n_close, steps.n_bisect, jax_loop)
    fingers = pts_fn(angles)  # (3, Pm, 3)
    d_f = field_fn(fingers) - m_rad  # (3, Pm)
    static_obj = transform_points(R, t, static)
    d_s = field_fn(static_obj) - s_rad
    touch = jnp.min(d_f, axis=-1) <= scene.contact_tol
    # Contact points: the closest sample of each finger (and of the palm box) moved onto the surface.
    k = jnp.argmin(d_f, axis=-1)
    pf = jnp.take_along_axis(fingers, k[:, None, None], axis=1)[:, 0]  # (3, 3)
    palm_d = jnp.where(model.static_palm, d_s, jnp.inf)
    kp = jnp.argmin(palm_d)
    pp = static_obj[kp]
    pc = jnp.concatenate([pf, pp[None]])  # (4, 3)
    n = finite_normal(field_fn, pc, scene.h_normal)
    surf = pc - n * field_fn(pc)[:, None]
    palm_touch = palm_d[kp] <= scene.contact_tol
    penetration = -jnp.minimum(jnp.min(d_f), jnp.min(d_s))
    # Table: every hand primitive above the table top (world z).
    Rw, tw = scene.T_world_obj[:3, :3], scene.T_world_obj[:3, 3]
    zf = (transform_points(Rw, tw, fingers)[..., 2] - m_rad).min()
    zs = (transform_points(Rw, tw, static_obj)[..., 2] - s_rad).min()
    z_low = jnp.minimum(zf, zs) - scene.table_z
    T = jnp.eye(4, dtype=jnp.float32).at[:3, :3].set(R).at[:3, 3].set(t)
    return CandidateBatch(T, angles, ok, touch, palm_touch, surf, n, penetration, z_low)


def _evaluate_direction(model: HandModel, steps: SearchSteps, scene: EvaluationScene, field_fn, table, static, R):
    """One candidate rotation R (3, 3): approach, then for each standoff (K,) back off, close, contacts and
    checks. ``table``/``static``: its spread's tabulated finger points and static points (grasp frame).
    Every output has a leading axis K."""
    a = R[:, 2]
    c = scene.target
    all_open = jnp.concatenate([static, table[0].reshape(-1, 3)])
    all_rad = jnp.concatenate([model.static_radius, model.moving_radius])
    stop_fn = scene.stopping_field(field_fn)
    s, ok = approach_until_contact(
        stop_fn, all_open, all_rad, R, c, a, scene.s_max, steps.n_approach, steps.n_bisect, jax_loop
    )
    at = lambda standoff: _at_standoff(model, steps, scene, field_fn, table, static, R, ok, c - (s + standoff) * a)
    return jax.vmap(at)(scene.standoffs)


@eqx.filter_jit
def evaluate_batch(model: HandModel, steps: SearchSteps, scene: EvaluationScene, tables, statics, R, spread_index):
    """All candidates (rotations R (N, 3, 3), ``spread_index`` (N,) into ``tables`` (S, N_TABLE, 3, Pm, 3)
    and ``statics`` (S, Ps, 3)) at every standoff: a :class:`CandidateBatch` with leading axis N * K, the
    standoffs of one rotation consecutive."""
    field_fn = scene.object_field(lambda p: scene.truncation * sample_field(scene.field, p))

    def one(args):
        Ri, si = args
        return _evaluate_direction(model, steps, scene, field_fn, tables[si], statics[si], Ri)

    out = jax.lax.map(one, (R, spread_index), batch_size=steps.chunk)
    return jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), out)


def legal_candidates(batch: CandidateBatch, pen_tol: float, min_z_low: float = -1e-3) -> np.ndarray:
    """(N,) bool: the approach touched, no primitive penetrates the object by more than ``pen_tol``, none
    is lower than ``min_z_low`` above the table top (default: 1 mm below it is tolerated; the pinch asks for
    a clearance, so that no finger rests on the table) and at least two fingers touch."""
    ok, touch = np.asarray(batch.ok), np.asarray(batch.touch)
    return (
        ok & (np.asarray(batch.penetration) <= pen_tol) & (np.asarray(batch.z_low) >= min_z_low) & (touch.sum(1) >= 2)
    )


def best_first(
    batch: CandidateBatch, pen_tol: float, center, radius: float, mu: float, torsion: float, min_z_low: float = -1e-3
) -> Iterator[tuple[int, float]]:
    """The legal candidates (:func:`legal_candidates`, NumPy ``batch``) with a positive Ferrari-Canny
    epsilon of their touching fingers and palm (torques about ``center`` scaled by ``radius``), best first
    as (index, epsilon), ties by index: the order of :func:`rank`, computed lazily.

    Every candidate's epsilon is bounded from above at once (``epsilon_upper_bounds`` on fixed directions);
    the exact epsilon (a convex hull in wrench space each) is computed for the candidate with the highest
    bound, whose hull's facets nearest the origin then tighten every other bound (neighbouring candidates
    have similar hulls); a candidate is yielded once its epsilon exceeds every bound not yet evaluated. A
    caller that takes the first few pays for a few hulls, not for every legal candidate's.
    """
    legal = np.flatnonzero(legal_candidates(batch, pen_tol, min_z_low))
    if len(legal) == 0:
        return
    use = np.concatenate([np.asarray(batch.touch)[legal], np.asarray(batch.palm_touch)[legal][:, None]], axis=1)
    contacts, normals = np.asarray(batch.contacts)[legal], np.asarray(batch.normals)[legal]
    with np.errstate(invalid="ignore", divide="ignore"):  # contacts not in use may have no normal
        wrenches = contact_wrenches(contacts, normals, center, radius, mu=mu, torsion=torsion)
    rows = np.repeat(use, wrenches.shape[1] // use.shape[1], axis=1)  # (L, P): each set's wrenches
    slack = lambda b: b + BOUND_SLACK * (1.0 + np.abs(b))  # rounding never puts an epsilon above its bound
    bounds = slack(epsilon_upper_bounds(wrenches, rows, BOUND_DIRECTIONS))
    bounds = np.where(np.isnan(bounds), np.inf, bounds)  # a non-finite set: evaluated (its epsilon is 0)
    evaluated: list[tuple[float, int]] = []  # heap of (-epsilon, index)
    pending = np.ones(len(legal), bool)
    while pending.any():
        j = int(np.argmax(np.where(pending, bounds, -np.inf)))
        if bounds[j] <= EPSILON_FLOOR:  # no force closure here nor in any set still pending
            break
        pending[j] = False
        eps, facets = epsilon_and_facets(wrenches[j][rows[j]], FACETS_PER_HULL)
        if eps > 0:
            heapq.heappush(evaluated, (-eps, int(legal[j])))
        if len(facets) and pending.any():
            with np.errstate(invalid="ignore"):
                tighter = slack(epsilon_upper_bounds(wrenches[pending], rows[pending], facets))
            bounds[pending] = np.fmin(bounds[pending], tighter)
        following = float(np.max(bounds[pending])) if pending.any() else -np.inf
        while evaluated and -evaluated[0][0] > following:
            neg, i = heapq.heappop(evaluated)
            yield i, -neg
    while evaluated:
        neg, i = heapq.heappop(evaluated)
        yield i, -neg


def rank(
    batch: CandidateBatch, pen_tol: float, center, radius: float, mu: float, torsion: float, min_z_low: float = -1e-3
):
    """Checks and quality of evaluated candidates (NumPy ``batch``): returns (order, scores (N,)).

    A candidate is legal by :func:`legal_candidates`; its score is the Ferrari-Canny epsilon of its
    touching fingers and palm (torques about ``center`` scaled by ``radius``), 0 otherwise. ``order``: the
    legal candidates with a positive score, best first (stable). Every one of them is evaluated: a caller
    that needs only the first few takes :func:`best_first`.
    """
    scores = np.zeros(len(batch.ok))
    order = []
    for i, eps in best_first(batch, pen_tol, center, radius, mu, torsion, min_z_low):
        order.append(i)
        scores[i] = eps
    return order, scores
