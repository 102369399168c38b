"""Volumetric information gains of Isler, Sabzevari, Delmerico & Scaramuzza (ICRA 2016).

"An Information Gain Formulation for Active Volumetric 3D Reconstruction" scores a view by casting one
ray per (strided) pixel through a probabilistic occupancy grid and summing, per ray, voxel information
weighted by the probability that the voxel is visible. This module gives that family on nbvjax's
:class:`~nbvjax.volume.Volume`:

1. :func:`occupancy_belief` turns the Curless-Levoy volume into an occupancy probability per voxel (host
   side, once per volume): an :class:`OccupancyBelief`;
2. :func:`volumetric_gains` (checked) or :func:`evaluate_volumetric` (traceable, for use inside another
   jit) score camera poses with one of :data:`VOLUMETRIC_GAINS`; :func:`all_volumetric_gains` /
   :func:`evaluate_volumetric_all` give all five from one march.

Frames and units: the object frame (metres); cameras are OpenCV (x right, y down, z forward) with poses
``T_obj_cam``. Entropies are in nats.

**Rays.** Per view, one ray through the centre of every ``stride`` x ``stride`` pixel block (exactly the
pixel set of ``nbvjax.gain``, from :func:`nbvjax.camera.pixel_rays`), unit direction d in the object frame,
origin the camera centre o. With d_z the camera-z component of d, a ray spans the distances
``t0 = max(min_range / d_z, box entry, 0)`` to ``t1 = min(max_range / d_z, box exit, occluder entry)``
(metres along the unit ray; the box is the volume's, the occluder entry by the rule of
``nbvjax.geometry.rays.ray_occluder``). **Sampling rule**: sample k (k = 0, 1, ...) lies at Euclidean distance
``t_k = t0 + (k + 1/2) * voxel_size`` along the unit ray and exists while ``t_k < t1``; it reads the voxel
containing the point (nearest voxel centre: ``floor((o + t_k d - lower) / voxel_size)``), and samples
outside the grid (rounding at the box faces) are skipped. A ray ends at its first occupied sample, which
is included (OctoMap's ``castRay``); samples at or beyond the occluder's entry distance do not count.

**Visibility** of the n-th sample of a ray: P_v(n) = prod_{i<n} (1 - p_i) over the ray's earlier samples,
the probability that nothing before it is occupied (the paper's definition; the reference implementation,
uzh-rpg/rpg_ig_active_reconstruction, multiplies by p_i instead, which contradicts it: we follow the
paper). h(p) = -p ln p - (1 - p) ln(1 - p) is the occupancy entropy (nats).

**Early end.** For the formulations whose every term carries P_v (occlusion_aware, unobserved_voxel,
proximity_count) a ray also ends once P_v < ``VIS_CUTOFF`` = 1e-6: with every p >= ``P_FREE`` (as
:func:`occupancy_belief` makes them) the terms it drops sum to less than 1e-6 * ln 2 / 0.001 < 7e-4 nats
per ray. The rear-side formulations (and :func:`all_volumetric_gains`) march every ray to its end.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
from jax.typing import ArrayLike
from jaxtyping import Array, Bool, Float
from scipy.ndimage import distance_transform_edt
from scipy.special import ndtr

from nbvjax._checks import check_rigid, is_traced, require
from nbvjax.camera import pixel_rays
from nbvjax.gain import occluder_is_batched
from nbvjax.geometry import Occluder
from nbvjax.geometry.rays import capsule_entry
from nbvjax.sensor import DepthSensor
from nbvjax.volume import Volume

__all__ = [
    "DEFAULT_PROXIMITY_VOXELS",
    "LANES_PER_CHUNK",
    "OCCUPIED_THRESHOLD",
    "P_FREE",
    "P_OCC_MAX",
    "P_UNKNOWN",
    "RAY_BATCH",
    "VIS_CUTOFF",
    "VOLUMETRIC_GAINS",
    "OccupancyBelief",
    "all_volumetric_gains",
    "evaluate_volumetric",
    "evaluate_volumetric_all",
    "occupancy_belief",
    "occupancy_entropy",
    "volumetric_gains",
    "voxel_rows",
]

VOLUMETRIC_GAINS: tuple[str, ...] = (
    "occlusion_aware",
    "unobserved_voxel",
    "rear_side_voxel",
    "rear_side_entropy",
    "proximity_count",
)
P_UNKNOWN = 0.5  # prior occupancy of a voxel nothing has seen
P_FREE = 0.001  # carved space: near certainly free (not OctoMap's clamp of 0.1192: see occupancy_belief)
P_OCC_MAX = 0.97  # OctoMap's default clamping maximum (clamping_thres_max = 0.971)
OCCUPIED_THRESHOLD = 0.5  # OctoMap's default occupancy threshold: occupied where p > 0.5
DEFAULT_PROXIMITY_VOXELS = 8  # d_max of the proximity count, in voxels, when not given
LANES_PER_CHUNK = 1 << 19  # at most this many rays (views x rays per view) are set up at once
VIS_CUTOFF = 1e-6  # occlusion_aware, unobserved_voxel, proximity_count: a ray ends once P_v falls below this
RAY_BATCH = 1 << 15  # rays that reach the volume box are marched this many at a time (in lock step)

_UNKNOWN_CODE, _OCCUPIED_CODE, _NO_SAMPLE_CODE = 1.0, 2.0, 3.0
_LEVEL_FACTOR = 4  # a marched batch shrinks by this factor once that few of its rays are alive
_MIN_LEVEL = 4096  # ... but not below this many lanes (each level costs compile time)


class OccupancyBelief(eqx.Module):
    """Per-voxel occupancy belief on the grid of a :class:`~nbvjax.volume.Volume` (object frame, metres).

    Voxel (i, j, k) has its centre at ``lower + (i + 0.5, j + 0.5, k + 0.5) * voxel_size``. ``p_occ`` is the
    occupancy probability, ``unknown`` marks voxels neither observed nor carved, ``occupied`` those with
    ``p_occ > 0.5``, ``proximity`` is Isler's proximity weight (m; 0 except at unknown voxels). ``rows``
    (optional) caches what the ray march reads per voxel (:func:`voxel_rows` of the fields above, with
    h(p) in float64); :func:`occupancy_belief` fills it, and without it each evaluation builds it.
    """

    p_occ: Float[Array, "nx ny nz"]
    unknown: Bool[Array, "nx ny nz"]
    occupied: Bool[Array, "nx ny nz"]
    proximity: Float[Array, "nx ny nz"]
    lower: Float[Array, 3]
    voxel_size: float = eqx.field(static=True)
    rows: Float[Array, "n 4"] | None = None

    @property
    def shape(self) -> tuple[int, int, int]:
        nx, ny, nz = self.p_occ.shape
        return nx, ny, nz

    @property
    def upper(self) -> Float[Array, 3]:
        return self.lower + jnp.asarray(self.shape, jnp.float32) * self.voxel_size

    def entropy(self) -> Float[Array, "nx ny nz"]:
        """h(p_occ) per voxel (nats)."""
        return occupancy_entropy(self.p_occ)


def occupancy_entropy(p: Float[Array, "*b"]) -> Float[Array, "*b"]:
    """Binary entropy h(p) = -p ln p - (1 - p) ln(1 - p) (nats; 0 at p = 0 and p = 1)."""
    p = jnp.asarray(p, jnp.float32)
    return jax.scipy.special.entr(p) + jax.scipy.special.entr(1.0 - p)


def occupancy_belief(volume: Volume, *, proximity_max: float | None = None) -> OccupancyBelief:
    """The occupancy belief of ``volume`` (host side: NumPy and SciPy, not traceable; returns device arrays).

    Per voxel, with W the accumulated weight (1/m^2, an inverse variance) and D the signed distance (m,
    positive in front of the surface):

    * unknown (W = 0, not carved): p = 0.5;
    * carved and never observed: p = ``P_FREE`` = 0.001. Carving is a hard decision here (the voxel was
      seen more than mu in front of a measurement), so the belief is near certainty. OctoMap's default
      clamp, 0.12, leaves 0.37 nats in every free voxel and lets 88 % of the visibility through it, so long
      carved paths outweigh unknown space (0.69 nats, half the visibility): a sphere fused from one side
      scored higher under occlusion_aware from its seen side than from its unseen one (932 against 839,
      ``tests/test_strategies.py``), the opposite of what the formulation is for;
    * observed (W > 0): p = Phi(-D / sigma) with sigma = 1 / sqrt(W), the probability that the voxel lies
      behind the surface (inside the object) under a Gaussian surface-position error, clipped to
      [``P_FREE``, ``P_OCC_MAX`` = 0.97] (0.97: OctoMap's default clamping maximum);
    * occupied where p > 0.5 (OctoMap's occupancy threshold);
    * proximity (Isler et al.'s proximity count): at unknown voxels max(0, d_max - d_occ), d_occ the
      Euclidean distance (m) from the voxel centre to the nearest occupied voxel centre (a SciPy Euclidean
      distance transform) and d_max = ``proximity_max`` (m; default 8 voxels); 0 elsewhere, and 0 everywhere
      when nothing is occupied.

    Build it once per volume, outside jit; the gains take it as a pytree.
    """
    require(isinstance(volume, Volume), f"volume must be a Volume, got {type(volume).__name__}")
    require(not is_traced(volume), "volume must be concrete: occupancy_belief runs on the host, outside jit")
    vs = float(volume.voxel_size)
    if proximity_max is None:
        proximity_max = DEFAULT_PROXIMITY_VOXELS * vs
    require(
        isinstance(proximity_max, (int, float, np.integer, np.floating))
        and not isinstance(proximity_max, bool)
        and math.isfinite(proximity_max)
        and proximity_max >= 0,
        f"proximity_max must be a non-negative distance (m) or None, got {proximity_max!r}",
    )
    weight = np.asarray(volume.weight, np.float64)
    sdf = np.asarray(volume.sdf, np.float64)
    empty = np.asarray(volume.empty, bool)
    observed = weight > 0
    unknown = ~observed & ~empty
    p_obs = np.clip(ndtr(-sdf * np.sqrt(np.maximum(weight, 0.0))), P_FREE, P_OCC_MAX)
    p = np.where(observed, p_obs, np.where(empty, P_FREE, P_UNKNOWN))
    occupied = p > OCCUPIED_THRESHOLD
    if occupied.any():
        d_occ = np.asarray(distance_transform_edt(~occupied, sampling=vs), np.float64)
        proximity = np.where(unknown, np.maximum(0.0, float(proximity_max) - d_occ), 0.0)
    else:
        proximity = np.zeros(p.shape)
    p = p.astype(np.float32)
    return OccupancyBelief(
        rows=jnp.asarray(voxel_rows(p, unknown, occupied, proximity, xp=np)),
        p_occ=jnp.asarray(p, jnp.float32),
        unknown=jnp.asarray(unknown),
        occupied=jnp.asarray(occupied),
        proximity=jnp.asarray(proximity, jnp.float32),
        lower=jnp.asarray(volume.lower, jnp.float32),
        voxel_size=vs,
    )


# --- per-voxel table and the march ---------------------------------------------------------------------
_ALL = "all"  # the static formulation of all_volumetric_gains: the five accumulators in one march
# Formulations whose every term carries the factor P_v: a ray whose visibility is below VIS_CUTOFF can add at
# most VIS_CUTOFF * max_term / min(p) more (< 7e-4 nats with every p >= P_FREE), so it ends there.
_VISIBILITY_WEIGHTED = ("occlusion_aware", "unobserved_voxel", "proximity_count")


def _names(formulation: str) -> tuple[str, ...]:
    return VOLUMETRIC_GAINS if formulation == _ALL else (formulation,)


def voxel_rows(p_occ, unknown, occupied, proximity, xp=jnp) -> Float[Array, "n 4"]:
    """What a sample reads per voxel (C order, flattened): (1 - p, h(p), state code, proximity at unknown
    voxels), the code 1 for unknown, 2 for occupied, 0 otherwise; a last row (1, 0, 3, 0) is read where
    there is no sample (the ray has ended or the point is outside the grid). ``xp``: numpy (host, float64
    entropy, as ``occupancy_belief`` builds it) or jax.numpy."""
    p = xp.asarray(p_occ).reshape(-1)
    unknown, occupied = xp.asarray(unknown).reshape(-1), xp.asarray(occupied).reshape(-1)
    if xp is np:
        pc = np.clip(p.astype(np.float64), 1e-300, 1.0)
        qc = np.clip(1.0 - p.astype(np.float64), 1e-300, 1.0)
        h = -(p * np.log(pc)) - (1.0 - p) * np.log(qc)
    else:
        h = occupancy_entropy(p)
    code = xp.where(occupied, _OCCUPIED_CODE, xp.where(unknown, _UNKNOWN_CODE, 0.0))
    prox = xp.where(unknown, xp.asarray(proximity).reshape(-1), 0.0)
    rows = xp.stack([1.0 - p, h, code, prox], axis=-1).astype(xp.float32)
    return xp.concatenate([rows, xp.asarray([[1.0, 0.0, _NO_SAMPLE_CODE, 0.0]], xp.float32)])


def _voxel_table(belief: OccupancyBelief) -> Float[Array, "n 4"]:
    """The belief's ``rows`` (see :func:`voxel_rows`), computed here when it has none."""
    if belief.rows is not None:
        return belief.rows
    return voxel_rows(belief.p_occ.astype(jnp.float32), belief.unknown, belief.occupied, belief.proximity)


def _accumulate(formulation: str, acc, row, vis, prev_unknown, run):
    """One sample's update of the per-ray accumulators (one per name of ``formulation``), the visibility
    and the run of unknown samples before it; ``row`` the sample's table row (see ``_voxel_table``: the
    no-sample row leaves everything as it was). Everything derives from ``row`` so that XLA does not
    recompute the sample's index in every consumer."""
    q, h, code, prox = row[:, 0], row[:, 1], row[:, 2], row[:, 3]
    valid = code != _NO_SAMPLE_CODE
    hit = code == _OCCUPIED_CODE
    is_unknown = code == _UNKNOWN_CODE
    terms = {"occlusion_aware": h, "unobserved_voxel": jnp.where(is_unknown, h, 0.0), "proximity_count": prox}
    rear_hit = hit & prev_unknown
    out = []
    for name, a in zip(_names(formulation), acc):
        if name == "rear_side_voxel":
            out.append(a + jnp.where(rear_hit, 1.0, 0.0))
        elif name == "rear_side_entropy":
            out.append(a + jnp.where(rear_hit, run, 0.0))
        else:
            out.append(a + vis * terms[name])  # 0 for the no-sample row
    run = jnp.where(valid, jnp.where(is_unknown, run + vis * h, 0.0), run)
    prev_unknown = jnp.where(valid, is_unknown, prev_unknown)
    return tuple(out), hit, vis * q, prev_unknown, run


def _march_steps(table, shape, k, state, formulation: str, max_steps: int, stop_at: int):
    """March the rays of ``state`` in lock step from sample ``k`` until sample ``max_steps``, or until at
    most ``stop_at`` rays are alive (0: none); returns (k, state).

    ``state`` holds per ray (B lanes): grid-unit origin ``g0`` and unit direction ``d`` (B, 3; voxels, the
    grid's corner at 0), span ``s0``-``s1`` (sample k at s0 + k + 1/2 while below s1), ``alive``, the
    visibility ``vis``, the accumulators ``acc`` (B, n), ``prev_unknown`` and ``run`` (the rear-side terms).
    """
    nx, ny, nz = shape
    g0, d, s0, s1 = state["g0"], state["d"], state["s0"], state["s1"]

    def cond(c):
        return (c[0] < max_steps) & (jnp.sum(c[1], dtype=jnp.int32) > stop_at)

    def body(c):
        k, alive, vis, acc, prev_unknown, run = c
        s = s0 + (k.astype(jnp.float32) + 0.5)
        alive = alive & (s < s1)
        ix, iy, iz = (jnp.floor(g0[:, a] + s * d[:, a]).astype(jnp.int32) for a in range(3))
        valid = alive & (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny) & (iz >= 0) & (iz < nz)
        flat = jnp.where(valid, (ix * ny + iy) * nz + iz, nx * ny * nz)  # the last row: no sample
        row = table.at[flat].get(mode="promise_in_bounds")
        acc, hit, vis, prev_unknown, run = _accumulate(formulation, acc, row, vis, prev_unknown, run)
        alive = alive & ~hit
        if formulation in _VISIBILITY_WEIGHTED:
            alive = alive & (vis >= VIS_CUTOFF)
        return k + 1, alive, vis, acc, prev_unknown, run

    names = ("alive", "vis", "acc", "prev_unknown", "run")
    acc = tuple(state["acc"][:, i] for i in range(state["acc"].shape[1]))
    init = (k, state["alive"], state["vis"], acc, state["prev_unknown"], state["run"])
    out = jax.lax.while_loop(cond, body, init)
    new = dict(zip(names, out[1:]))
    new["acc"] = jnp.stack(new["acc"], axis=-1)
    return out[0], {**state, **new}


def _march_levels(table, shape, state, formulation: str, max_steps: int, totals):
    """March ``state``'s rays (see ``_march_steps``) to their ends and add each ray's values to
    ``totals[view]``. Rays end at different depths: whenever at most a quarter of the batch is alive,
    the live rays are compacted into a batch a quarter the size (down to ``_MIN_LEVEL`` lanes), so the
    lock-step march wastes little work on ended rays."""
    k = jnp.int32(0)
    size = state["s0"].shape[0]
    while True:
        nxt = size // _LEVEL_FACTOR
        if nxt < _MIN_LEVEL:
            k, state = _march_steps(table, shape, k, state, formulation, max_steps, 0)
            return totals.at[state["view"]].add(state["acc"])
        k, state = _march_steps(table, shape, k, state, formulation, max_steps, nxt)
        ended = ~state["alive"]
        totals = totals.at[state["view"]].add(jnp.where(ended[:, None], state["acc"], 0.0))
        idx = jnp.nonzero(state["alive"], size=nxt, fill_value=0)[0]
        kept = jnp.arange(nxt) < jnp.sum(state["alive"], dtype=jnp.int32)
        state = {key: value[idx] for key, value in state.items()}
        state["alive"] = state["alive"] & kept
        state["acc"] = jnp.where(kept[:, None], state["acc"], 0.0)
        size = nxt


def _box_span(g0, d, shape):
    """Entry and exit (grid units) of rays (SoA, grid units, unit ``d``) through the grid box [0, shape]."""
    near, far = [], []
    for a in range(3):
        inv = 1.0 / jnp.where(jnp.abs(d[a]) < 1e-12, jnp.where(d[a] < 0, -1e-12, 1e-12), d[a])
        t1, t2 = (0.0 - g0[a]) * inv, (shape[a] - g0[a]) * inv
        near.append(jnp.minimum(t1, t2))
        far.append(jnp.maximum(t1, t2))
    return jnp.maximum(jnp.maximum(near[0], near[1]), near[2]), jnp.minimum(jnp.minimum(far[0], far[1]), far[2])


def _rotation_matrices(wxyz: Float[Array, "c 4"]) -> Float[Array, "c 3 3"]:
    """Rotation matrices of (not necessarily unit) quaternions w, x, y, z: jaxlie's ``SO3.as_matrix``, written
    out (it compiles several times faster)."""
    s = 2.0 / jnp.sum(wxyz * wxyz, axis=-1)
    w, x, y, z = (wxyz[:, i] for i in range(4))
    rows = (
        (1 - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y)),
        (s * (x * y + w * z), 1 - s * (x * x + z * z), s * (y * z - w * x)),
        (s * (x * z - w * y), s * (y * z + w * x), 1 - s * (x * x + y * y)),
    )
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def _chunk_lanes(belief: OccupancyBelief, poses7, sensor: DepthSensor, stride: int):
    """The rays of C views (C, 7) as flat lanes (C * R): object-frame camera origins per view (C, 3), unit
    directions (SoA, object frame), span s0-s1 (grid units), view index and whether the ray has a sample
    (its pose finite and its span at least half a voxel long)."""
    C = poses7.shape[0]
    finite = jnp.all(jnp.isfinite(poses7), axis=-1)
    poses7 = jnp.where(finite[:, None], poses7, jnp.array([1.0, 0, 0, 0, 0, 0, 0], poses7.dtype))
    R, origin = _rotation_matrices(poses7[:, :4]), poses7[:, 4:]  # (C, 3, 3), (C, 3)
    d_cam = pixel_rays(sensor.intrinsics, stride, normalize=True).reshape(-1, 3)  # (R, 3)
    n_rays = d_cam.shape[0]
    vs = belief.voxel_size
    g_origin = (origin - belief.lower) / vs  # (C, 3) grid units
    d = tuple((R[:, a, 0:1] * d_cam[:, 0] + R[:, a, 1:2] * d_cam[:, 1] + R[:, a, 2:3] * d_cam[:, 2]) for a in range(3))
    g0 = tuple(jnp.broadcast_to(g_origin[:, a : a + 1], (C, n_rays)) for a in range(3))
    s_in, s_out = _box_span(g0, d, belief.shape)
    s0 = jnp.maximum(jnp.maximum(s_in, sensor.min_range / (d_cam[:, 2] * vs)), 0.0)
    s1 = jnp.minimum(s_out, sensor.max_range / (d_cam[:, 2] * vs))
    has = finite[:, None] & (s0 + 0.5 < s1)
    view = jnp.broadcast_to(jnp.arange(C, dtype=jnp.int32)[:, None], (C, n_rays))
    lanes = {"d": jnp.stack([x.reshape(-1) for x in d], -1), "s0": s0.reshape(-1), "s1": s1.reshape(-1)}
    lanes["view"] = view.reshape(-1)
    return origin, g_origin, lanes, has.reshape(-1)


def _occluder_entry(occ: Occluder, o, d):
    """First-hit distance (m) of B rays (object-frame SoA origins ``o``, unit directions ``d``, (B,) each)
    to ``occ``: ``nbvjax.geometry.rays.ray_occluder``'s rule (0 for an origin inside, inf for a miss),
    written per coordinate over a (B, parts) broadcast, so that an occluder with a leading lane axis (one
    per ray) costs elementwise work and no part is unrolled."""
    caps, boxes = occ.capsules, occ.boxes
    o, d = tuple(x[:, None] for x in o), tuple(x[:, None] for x in d)  # (B, 1) against (parts,) or (B, parts)
    t = jnp.full(o[0].shape[:1], jnp.inf, o[0].dtype)
    if caps.radius.shape[-1]:
        start = tuple(caps.start[..., c] for c in range(3))
        axis = tuple(caps.end[..., c] - start[c] for c in range(3))
        t = jnp.minimum(t, jnp.min(capsule_entry(start, axis, caps.radius**2, o, d), axis=-1))
    if boxes.half_extents.shape[-2]:
        T, h = boxes.T_frame_box, boxes.half_extents
        rel = tuple(o[r] - T[..., r, 3] for r in range(3))
        near, far = -jnp.inf, jnp.inf
        for c in range(3):  # the slab of box axis c, in the box frame (R^T of the rigid T_frame_box)
            lo = sum(T[..., r, c] * rel[r] for r in range(3))
            ld = sum(T[..., r, c] * d[r] for r in range(3))
            ld = jnp.where(jnp.abs(ld) < 1e-12, 1e-12, ld)
            t1, t2 = (-h[..., c] - lo) / ld, (h[..., c] - lo) / ld
            near, far = jnp.maximum(near, jnp.minimum(t1, t2)), jnp.minimum(far, jnp.maximum(t1, t2))
        t_box = jnp.where((near <= far) & (far >= 0), jnp.maximum(near, 0.0), jnp.inf)
        t = jnp.minimum(t, jnp.min(t_box, axis=-1))
    return t


def _chunk_gains(belief, table, poses7, sensor, occluder, batched: bool, formulation: str, stride: int):
    """(C, n) gains of C views (C, 7; n = 1, or 5 for all): the rays with a sample are compacted and
    marched ``RAY_BATCH`` at a time (work in proportion to the rays that reach the volume), their values
    summed per view."""
    C = poses7.shape[0]
    origin, g_origin, lanes, has = _chunk_lanes(belief, poses7, sensor, stride)
    N = has.shape[0]
    size = min(N, RAY_BATCH)
    n = jnp.sum(has, dtype=jnp.int32)
    order = jnp.nonzero(has, size=-(-N // size) * size, fill_value=0)[0].astype(jnp.int32)
    vs = belief.voxel_size
    max_steps = math.ceil(math.sqrt(sum(s * s for s in belief.shape))) + 2

    def body(j, totals):
        idx = jax.lax.dynamic_slice(order, (j * size,), (size,))
        valid = j * size + jnp.arange(size, dtype=jnp.int32) < n
        lane = jax.tree_util.tree_map(lambda x: x.at[idx].get(mode="promise_in_bounds"), lanes)
        v, d = lane["view"], lane["d"]
        s1 = lane["s1"]
        if occluder is not None:
            occ = jax.tree_util.tree_map(lambda leaf: leaf[v], occluder) if batched else occluder
            o = origin[v]
            s1 = jnp.minimum(
                s1, _occluder_entry(occ, tuple(o[:, a] for a in range(3)), tuple(d[:, a] for a in range(3))) / vs
            )
        s1 = jnp.where(valid, s1, -jnp.inf)
        zeros = jnp.zeros((size,), jnp.float32)
        state = {
            "g0": g_origin[v],
            "d": d,
            "s0": lane["s0"],
            "s1": s1,
            "view": v,
            "alive": lane["s0"] + 0.5 < s1,
            "vis": jnp.ones((size,), jnp.float32),
            "acc": jnp.zeros((size, totals.shape[1]), jnp.float32),
            "prev_unknown": jnp.zeros((size,), bool),
            "run": zeros,
        }
        return _march_levels(table, belief.shape, state, formulation, max_steps, totals)

    totals = jnp.zeros((C, len(_names(formulation))), jnp.float32)
    return jax.lax.fori_loop(0, (n + size - 1) // size, body, totals)


def _evaluate(belief, poses7, sensor, occluder, batched: bool, formulation: str, stride: int):
    """(V, n) per-view gains of ``formulation`` (n = 1, or 5 for all), views in chunks of at most
    ``LANES_PER_CHUNK`` rays (``lax.map``), padded with NaN poses (which score 0)."""
    V = poses7.shape[0]
    n = len(_names(formulation))
    if V == 0:
        return jnp.zeros((0, n), jnp.float32)
    poses7 = jnp.asarray(poses7, jnp.float32)
    table = _voxel_table(belief)
    rows, cols = sensor.intrinsics.strided_shape(stride)
    chunk = max(1, min(V, LANES_PER_CHUNK // max(1, rows * cols)))
    n_chunks = -(-V // chunk)
    chunk = -(-V // n_chunks)  # as even as possible: few padding views
    pad = n_chunks * chunk - V
    poses_p = jnp.concatenate([poses7, jnp.full((pad, 7), jnp.nan, poses7.dtype)]) if pad else poses7

    def pad_leaf(x):
        return jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]) if pad else x

    resh = lambda x: x.reshape((n_chunks, chunk) + x.shape[1:])
    if batched:
        occ_p = jax.tree_util.tree_map(lambda x: resh(pad_leaf(x)), occluder)
        fn = lambda a: _chunk_gains(belief, table, a[0], sensor, a[1], True, formulation, stride)
        out = jax.lax.map(fn, (resh(poses_p), occ_p))
    else:
        fn = lambda p: _chunk_gains(belief, table, p, sensor, occluder, False, formulation, stride)
        out = jax.lax.map(fn, resh(poses_p))
    return out.reshape(-1, n)[:V]


# --- public API ----------------------------------------------------------------------------------------
def evaluate_volumetric(
    belief: OccupancyBelief,
    poses7: Float[Array, "views 7"],
    sensor: DepthSensor,
    occluder: Occluder | None,
    batched: bool,
    formulation: str,
    stride: int,
) -> Float[Array, " views"]:
    """Traceable core of :func:`volumetric_gains` (unchecked; callable inside another jit).

    ``poses7``: (V, 7) ``T_obj_cam`` as jaxlie ``wxyz_xyz`` (V static); a non-finite pose scores 0.
    ``occluder``: None, one :class:`~nbvjax.geometry.Occluder` or, ``batched``, one per view (leading axis
    V), in the object frame. ``formulation`` (one of :data:`VOLUMETRIC_GAINS`) and ``stride`` are static.
    Views are processed ``LANES_PER_CHUNK // rays_per_view`` at a time (``lax.map``), so memory stays
    bounded for any V; within a chunk only rays that reach the volume are marched, ``RAY_BATCH`` at a time.
    """
    require(formulation in VOLUMETRIC_GAINS, f"formulation must be one of {VOLUMETRIC_GAINS}, got {formulation!r}")
    return _evaluate(belief, poses7, sensor, occluder, batched, formulation, stride)[:, 0]


def evaluate_volumetric_all(
    belief: OccupancyBelief,
    poses7: Float[Array, "views 7"],
    sensor: DepthSensor,
    occluder: Occluder | None,
    batched: bool,
    stride: int,
) -> Float[Array, "views 5"]:
    """All five formulations from one march, columns in :data:`VOLUMETRIC_GAINS` order (the traceable core
    of :func:`all_volumetric_gains`; arguments as :func:`evaluate_volumetric`'s)."""
    return _evaluate(belief, poses7, sensor, occluder, batched, _ALL, stride)


@eqx.filter_jit
def _volumetric_jit(belief, poses7, sensor, occluder, batched, formulation, stride):
    return _evaluate(belief, poses7, sensor, occluder, batched, formulation, stride)


def _checked(belief, T_obj_cams, sensor, stride, occluder):
    """The public entries' checks: (V, 7) poses and whether ``occluder`` is one per view."""
    require(
        isinstance(belief, OccupancyBelief),
        f"belief must be an OccupancyBelief (nbvjax.gain_volumetric.occupancy_belief(volume)), "
        f"got {type(belief).__name__}",
    )
    require(isinstance(sensor, DepthSensor), f"sensor must be a DepthSensor, got {type(sensor).__name__}")
    require(
        isinstance(stride, (int, np.integer)) and not isinstance(stride, bool) and stride >= 1,
        f"stride must be an integer >= 1, got {stride!r}",
    )
    if not isinstance(T_obj_cams, jaxlie.SE3):
        ndim = len(getattr(T_obj_cams, "shape", np.shape(T_obj_cams)))
        require(ndim in (2, 3), f"T_obj_cams must have shape (V, 4, 4) or (4, 4), got ndim {ndim}")
    T = check_rigid(T_obj_cams, "T_obj_cams")
    require(len(T.get_batch_axes()) <= 1, f"T_obj_cams must have at most one batch axis, got {T.get_batch_axes()}")
    poses = jnp.asarray(T.wxyz_xyz, jnp.float32).reshape(-1, 7)
    batched = occluder_is_batched(occluder)
    if batched:
        V = poses.shape[0]
        lead = {leaf.shape[0] for leaf in jax.tree_util.tree_leaves(occluder)}
        require(lead == {V}, f"occluder must have a leading axis of {V} (one per view), got {sorted(lead)}")
    return poses, batched


def volumetric_gains(
    belief: OccupancyBelief,
    T_obj_cams: Float[ArrayLike, "*views 4 4"] | jaxlie.SE3,
    sensor: DepthSensor,
    formulation: str,
    *,
    stride: int = 8,
    occluder: Occluder | None = None,
) -> Float[Array, " views"]:
    """Isler et al.'s volumetric gain ``formulation`` of every camera pose (object frame, OpenCV camera).

    ``T_obj_cams``: a ``jaxlie.SE3`` (one or a batch), (V, 4, 4) or (4, 4). ``occluder``: None, one
    Occluder for all views, or one per view (leading axis V), object frame. Returns (V,) gains (one for a
    single pose): a sum over the view's rays (module docstring: rays, sampling rule, visibility P_v):

    * ``occlusion_aware``: sum_n P_v(n) h(p_n) over all samples (nats; Isler et al. Sec. IV-A, the
      occlusion-aware total entropy);
    * ``unobserved_voxel``: sum_n P_v(n) h(p_n) over unknown samples only (nats; Sec. IV-B);
    * ``rear_side_voxel``: the number of rays whose end point is an occupied sample whose previous sample
      is unknown: surface so far seen only from its other side (Sec. IV-C);
    * ``rear_side_entropy``: over those rays, sum of P_v(n) h(p_n) over the contiguous run of unknown
      samples just before the occupied end point; 0 for other rays (nats; Sec. IV-D);
    * ``proximity_count``: sum_n P_v(n) * proximity_n over unknown samples (m; Sec. IV-E, proximity as in
      :func:`occupancy_belief`).

    Raises ValueError naming the argument for a wrong belief, sensor, formulation, stride, pose or occluder.
    """
    require(
        isinstance(formulation, str) and formulation in VOLUMETRIC_GAINS,
        f"formulation must be one of {VOLUMETRIC_GAINS}, got {formulation!r}",
    )
    poses, batched = _checked(belief, T_obj_cams, sensor, stride, occluder)
    return _volumetric_jit(belief, poses, sensor, occluder, batched, formulation, int(stride))[:, 0]


def all_volumetric_gains(
    belief: OccupancyBelief,
    T_obj_cams: Float[ArrayLike, "*views 4 4"] | jaxlie.SE3,
    sensor: DepthSensor,
    *,
    stride: int = 8,
    occluder: Occluder | None = None,
) -> Float[Array, "views 5"]:
    """(V, 5): every formulation of :func:`volumetric_gains` from one march, columns in
    :data:`VOLUMETRIC_GAINS` order (one compilation for all five; each column equals the single
    formulation's value up to float rounding)."""
    poses, batched = _checked(belief, T_obj_cams, sensor, stride, occluder)
    return _volumetric_jit(belief, poses, sensor, occluder, batched, _ALL, int(stride))
