"""View quality: the information gain G(z) of eq. (9) with every exclusion criterion of Sec. III-B.

For a camera pose ``T_obj_cam`` (object frame, OpenCV camera) one ray per (strided) pixel is cast into
the :class:`~nbvjax.raycast.SurfaceField`. A ray counts unless (the paper's five criteria, in order):

1. ``NO_HIT``: it does not hit the surface (or the hit's z-depth is outside the sensor's range);
2. ``HAND_FIRST``: it hits the hand/arm occluder before the surface;
3. ``NEAR_HAND``: the hit lies within ``t_hand`` of the occluder (such data would only carve);
4. ``GRAZING``: the angle between the ray and the surface normal exceeds ``sensor.max_incidence``;
5. ``PROJECTOR``: the segment from the hit to the projector (camera origin + baseline along camera x) is
   blocked by the surface or the occluder, or meets the surface at more than ``max_incidence``.

A counted ray adds 0.5 ln(1 + sigma_t^2 / sigma_z^2) * d_z^2 / (fx fy |n_z|) * stride^2, with sigma_t^2 the
surface variance at the hit, sigma_z = ``sensor.axial_sigma(d_z, theta)`` the new measurement's standard
deviation (theta = angle between ray and normal), d_z the hit's z-depth and n_z the z component of the
unit normal in the camera frame (the last factor is the surface area the ray stands for). Units: metres,
so G is in nats * m^2.

Only rays that can reach the surface's bounding sphere are cast: a static window of the ray grid around
its projection (``nbvjax.ray_window``; an exact optimisation: every other ray misses and contributes 0).
The rays are marched by the kernels of ``nbvjax.march``. Alternative gain
functions share the per-ray terms: ``unknown_area`` (visible hole-filled area, Connolly's planetarium
style), ``average_entropy`` (mean surface entropy over counted rays, Isler et al. 2016 style) and
``random``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from nbvjax._checks import check_rigid, is_traced, require
from nbvjax.camera import Intrinsics
from nbvjax.geometry import Occluder
from nbvjax.geometry.rays import capsule_entry, ray_boxes, ray_capsules
from nbvjax.march import blocked_soa, hit_geometry, primary_march, to_aos
from nbvjax.ray_window import sphere_window, window_offset, window_shape
from nbvjax.raycast import DEFAULT_BISECT, DEFAULT_STEP, PROJECTOR_OFFSET, SurfaceField
from nbvjax.sensor import DepthSensor
from nbvjax.surface import is_hole_filled

__all__ = [
    "AVERAGE_ENTROPY_REFERENCE_SIGMA",
    "COUNTED",
    "DEFAULT_T_HAND",
    "GAIN_FUNCTIONS",
    "GRAZING",
    "HAND_FIRST",
    "NEAR_HAND",
    "NO_HIT",
    "PROJECTOR",
    "RAYS_PER_CHUNK",
    "REASONS",
    "GainFunction",
    "GainImage",
    "RayTerms",
    "average_entropy",
    "evaluate_poses",
    "gain_image",
    "information_gain",
    "occluder_is_batched",
    "poses_to_se3",
    "random_gain",
    "ray_terms",
    "resolve_gain",
    "sphere_window",
    "unknown_area",
    "view_gains",
    "window_shape",
]

COUNTED, NO_HIT, HAND_FIRST, NEAR_HAND, GRAZING, PROJECTOR = range(6)
REASONS = ("counted", "no_hit", "hand_first", "near_hand", "grazing", "projector")
DEFAULT_T_HAND = 0.01  # m
RAYS_PER_CHUNK = 1 << 18  # view_gains marches at most this many rays (or ``chunk`` views) at once


class RayTerms(eqx.Module):
    """Per ray of one or more views: why it is excluded (``reason``, 0 = counted) and the terms of (9)."""

    reason: Int[Array, " *rays"]
    depth: Float[Array, " *rays"]  # z-depth of the hit (m), 0 without a hit
    variance: Float[Array, " *rays"]  # sigma_t^2 at the hit (m^2)
    sigma_z2: Float[Array, " *rays"]  # sigma_z^2 of the simulated measurement (m^2)
    area: Float[Array, " *rays"]  # d_z^2 / (fx fy |n_z|) * stride^2 (m^2)
    hole_variance: float = eqx.field(static=True, default=0.05**2)

    @property
    def counted(self) -> Bool[Array, " *rays"]:
        return self.reason == COUNTED

    @property
    def hole_filled(self) -> Bool[Array, " *rays"]:
        """Rays whose hit is hole-filled (never observed) surface."""
        return is_hole_filled(self.variance, self.hole_variance)

    def pixel_gain(self) -> Float[Array, " *rays"]:
        """0.5 ln(1 + sigma_t^2 / sigma_z^2) * area per counted ray, 0 elsewhere (nats m^2)."""
        g = 0.5 * jnp.log1p(self.variance / jnp.maximum(self.sigma_z2, 1e-30)) * self.area
        return jnp.where(self.counted, g, 0.0)


# --- gain functions: (terms of one view, PRNG key) -> scalar ------------------------------------------
GainFunction = Callable[[RayTerms, Array], Array]


def information_gain(terms: RayTerms, key=None) -> Array:
    """Eq. (9): expected entropy reduction summed over the surface area the view sees."""
    return jnp.sum(terms.pixel_gain(), axis=-1)


def unknown_area(terms: RayTerms, key=None) -> Array:
    """Visible hole-filled (never observed) surface area, m^2 (Connolly 1985 planetarium style)."""
    return jnp.sum(jnp.where(terms.counted & terms.hole_filled, terms.area, 0.0), axis=-1)


AVERAGE_ENTROPY_REFERENCE_SIGMA = 1e-6  # m: average_entropy is the surface's entropy above a 1 um one's


def average_entropy(terms: RayTerms, key=None) -> Array:
    """Mean Gaussian entropy of the surface over counted rays, measured above that of a surface known to
    1 um: 0.5 ln(2 pi e sigma_t^2) - 0.5 ln(2 pi e (1 um)^2) = ln(sigma_t / 1 um) nats (Isler et al. 2016
    "average entropy" style). The offset keeps every real surface positive, so that 0 means "sees
    nothing" (the scan's threshold for this strategy); the ranking of views is the plain mean entropy's.
    Not comparable with t_q."""
    ref = AVERAGE_ENTROPY_REFERENCE_SIGMA**2
    ent = 0.5 * jnp.log(jnp.maximum(terms.variance, 1e-30) / ref)
    n = jnp.sum(terms.counted, axis=-1)
    return jnp.where(n > 0, jnp.sum(jnp.where(terms.counted, ent, 0.0), axis=-1) / jnp.maximum(n, 1), 0.0)


def random_gain(terms: RayTerms, key=None) -> Array:
    """Uniform in [0, 1) per view where any ray counts, else 0 (the random baseline)."""
    key = jax.random.PRNGKey(0) if key is None else key
    u = jax.random.uniform(key, terms.reason.shape[:-1])
    return jnp.where(jnp.any(terms.counted, axis=-1), u, 0.0)


GAIN_FUNCTIONS: dict[str, GainFunction] = {
    "information": information_gain,
    "unknown_area": unknown_area,
    "average_entropy": average_entropy,
    "random": random_gain,
}


def resolve_gain(gain: str | GainFunction) -> GainFunction:
    if callable(gain):
        return gain
    require(gain in GAIN_FUNCTIONS, f"unknown gain {gain!r}; choose one of {sorted(GAIN_FUNCTIONS)} or pass a callable")
    return GAIN_FUNCTIONS[gain]


# --- occluder rays in SoA form (the geometry module's rule, one fused pass per capsule) ------------------
_SOA_CAPSULES = 4
"""Up to this many capsules the ray test is unrolled per capsule; more go through one vmapped test. The scan's
hand and wrist (11 capsules) unrolled at each of the gain's occlusion tests made its compilation about 8 s
longer on this 2-core CPU, for no measurable speed once compiled (session 21, ``benchmarks/scan.py --quick``)."""


def _ray_occluder_soa(occ: Occluder, o, d, per_lane: bool):
    """First-hit distance (m) of rays (object-frame SoA origins ``o``, unit directions ``d``) to ``occ``:
    ``geometry.ray_occluder``'s rule (0 for an origin inside a capsule, inf for a miss), written per
    coordinate. ``per_lane``: every leaf of ``occ`` has a leading lane axis (one occluder per ray)."""
    caps = occ.capsules
    K = caps.radius.shape[-1]
    if K > _SOA_CAPSULES:
        t_caps = _vmapped(ray_capsules, per_lane)(caps, to_aos(o), to_aos(d))
    else:
        t_caps = jnp.full_like(o[0], jnp.inf)
        for i in range(K):
            start = tuple(caps.start[..., i, c] for c in range(3))
            axis = tuple(caps.end[..., i, c] - start[c] for c in range(3))
            t_caps = jnp.minimum(t_caps, capsule_entry(start, axis, caps.radius[..., i] ** 2, o, d))
    if occ.boxes.half_extents.shape[-2] == 0:
        return t_caps
    return jnp.minimum(t_caps, _vmapped(ray_boxes, per_lane)(occ.boxes, to_aos(o), to_aos(d)))


def _vmapped(fn, per_lane: bool):
    return jax.vmap(fn) if per_lane else fn


# --- per-ray terms of a batch of views -------------------------------------------------------------------
_HIT_BATCHES = 8  # hits are processed in sub-batches of 1/_HIT_BATCHES of a chunk's rays
_MIN_HIT_BATCH = 512


def _over_lanes(mask, size: int, fn, lanes, defaults):
    """``fn(lanes[idx], valid)`` on the lanes where ``mask`` (N,) holds, ``size`` (static) at a time, its
    outputs scattered into ``defaults`` (arrays of N lanes): work in proportion to the selected lanes."""
    N = mask.shape[0]
    n = jnp.sum(mask, dtype=jnp.int32)
    n_batches = -(-N // size)
    order = jnp.nonzero(mask, size=n_batches * size, fill_value=0)[0].astype(jnp.int32)

    def body(j, outs):
        idx = jax.lax.dynamic_slice(order, (j * size,), (size,))
        valid = j * size + jnp.arange(size, dtype=jnp.int32) < n
        res = fn(jax.tree_util.tree_map(lambda x: x.at[idx].get(mode="promise_in_bounds"), lanes), valid)
        dest = jnp.where(valid, idx, N)
        return jax.tree_util.tree_map(lambda o, r: o.at[dest].set(r, mode="drop"), outs, res)

    return jax.lax.fori_loop(0, (n + size - 1) // size, body, defaults)


def _batch_terms(
    sf: SurfaceField,
    poses7,
    sensor: DepthSensor,
    occluder: Occluder | None,
    occ_batched: bool,
    t_hand,
    stride: int,
    window,
    step: float,
    n_bisect: int,
    projector_offset: float,
) -> RayTerms:
    """Per-ray terms, shaped (C, rows * cols), of C views given as wxyz_xyz poses (C, 7).

    The rays of all C views are marched as one flat batch (vmapping the marcher over views costs ~1.7x);
    everything after the primary march (refinement, normals, the occluder tests, the projector march)
    runs on the hitting rays only, gathered into sub-batches (stream compaction).
    """
    C = poses7.shape[0]
    finite_pose, R, origin, o, d, inv_len = _window_rays(sf, poses7, sensor.intrinsics, stride, window)
    o_g, d_u, found, t_a, t_b = primary_march(sf, o, d, step)
    n_rays = inv_len.shape[1]
    view = jnp.arange(C * n_rays, dtype=jnp.int32) // n_rays
    found = found & finite_pose[view]
    ctx = _HitContext(
        sf=sf,
        sensor=sensor,
        R=R,
        origin=origin,
        proj=origin + sensor.baseline * R[:, :, 0],  # (C, 3) projector origins
        cos_max=jnp.cos(sensor.max_incidence),
        occluder=occluder,
        occ_batched=occ_batched,
        t_hand=t_hand,
        stride=stride,
        step=step,
        n_bisect=n_bisect,
        projector_offset=projector_offset,
    )
    N = C * n_rays
    lanes = {"o": o_g, "d": d_u, "t_a": t_a, "t_b": t_b, "z": inv_len.reshape(-1), "view": view}
    zeros = jnp.zeros((N,), jnp.float32)
    defaults = {
        "reason": jnp.full((N,), NO_HIT, jnp.int32),
        "depth": zeros,
        "variance": zeros,
        "sigma_z2": zeros,
        "area": zeros,
    }
    size = min(N, max(_MIN_HIT_BATCH, -(-N // _HIT_BATCHES)))
    out = _over_lanes(found, size, lambda lane, valid: _hit_terms(ctx, lane, valid), lanes, defaults)
    out = {k: val.reshape(C, n_rays) for k, val in out.items()}
    return RayTerms(**out, hole_variance=sf.hole_variance)


def _window_rays(sf: SurfaceField, poses7, intr: Intrinsics, stride: int, window):
    """The windowed ray grid of C views (C, 7): per view whether its pose is finite, its rotation
    (C, 3, 3) and origin (C, 3); per ray (C * rows * cols, flat, object-frame SoA) origins and unit
    directions (NaN for a non-finite pose: those rays miss without marching); the rays' camera z (C, n)."""
    C = poses7.shape[0]
    finite_pose = jnp.all(jnp.isfinite(poses7), axis=-1)
    poses7 = jnp.where(finite_pose[:, None], poses7, jnp.array([1.0, 0, 0, 0, 0, 0, 0], poses7.dtype))
    T = jaxlie.SE3(poses7)
    wr, wc = window
    r0, c0 = jax.vmap(lambda p: window_offset(sf, jaxlie.SE3(p), intr, stride, window))(poses7)
    off = (stride - 1) / 2.0
    rr = (r0[:, None] + jnp.arange(wr, dtype=jnp.int32)).astype(jnp.float32) * stride + off  # (C, wr)
    cc = (c0[:, None] + jnp.arange(wc, dtype=jnp.int32)).astype(jnp.float32) * stride + off  # (C, wc)
    x = jnp.broadcast_to(((cc - intr.cx) / intr.fx)[:, None, :], (C, wr, wc)).reshape(C, -1)
    y = jnp.broadcast_to(((rr - intr.cy) / intr.fy)[:, :, None], (C, wr, wc)).reshape(C, -1)
    inv_len = 1.0 / jnp.sqrt(1.0 + x * x + y * y)  # z of the unit ray in the camera frame
    R = T.rotation().as_matrix()  # (C, 3, 3)
    origin = T.translation()  # (C, 3)
    d_cam = (x * inv_len, y * inv_len, inv_len)
    d = tuple(
        jnp.where(
            finite_pose[:, None], R[:, a, 0:1] * d_cam[0] + R[:, a, 1:2] * d_cam[1] + R[:, a, 2:3] * d_cam[2], jnp.nan
        ).reshape(-1)
        for a in range(3)
    )
    o = tuple(jnp.broadcast_to(origin[:, a : a + 1], x.shape).reshape(-1) for a in range(3))
    return finite_pose, R, origin, o, d, inv_len


class _HitContext(NamedTuple):
    """What the per-hit tests of a batch of C views share (traced values and static options)."""

    sf: SurfaceField
    sensor: DepthSensor
    R: Array  # (C, 3, 3) camera rotations (object frame)
    origin: Array  # (C, 3) camera origins
    proj: Array  # (C, 3) projector origins
    cos_max: Array  # cos of the sensor's largest incidence angle
    occluder: Occluder | None
    occ_batched: bool
    t_hand: Array
    stride: int
    step: float
    n_bisect: int
    projector_offset: float


def _hit_terms(ctx: _HitContext, lane, valid):
    """The five criteria and the terms of (9) for hitting rays (object frame, SoA)."""
    intr = ctx.sensor.intrinsics
    v, dir_ = lane["view"], lane["d"]
    t, point, normal, variance = hit_geometry(ctx.sf, lane["o"], dir_, lane["t_a"], lane["t_b"], ctx.n_bisect)
    depth = t * lane["z"]
    reason, theta, n_z, occ = _camera_criteria(ctx, v, dir_, t, point, normal, depth, valid)
    reason = _projector_criterion(ctx, v, point, normal, reason, occ, valid)
    sigma = ctx.sensor.axial_sigma(depth, theta)
    area = depth * depth / (intr.fx * intr.fy * jnp.maximum(jnp.abs(n_z), 1e-6)) * float(ctx.stride * ctx.stride)
    return {
        "reason": reason.astype(jnp.int32),
        "depth": depth,
        "variance": variance,
        "sigma_z2": sigma * sigma,
        "area": area,
    }


def _camera_criteria(ctx: _HitContext, v, dir_, t, point, normal, depth, valid):
    """Criteria 1-4 (range, hand first, near the hand, grazing) of hits at distance ``t`` along ``dir_``:
    the reason so far, the incidence angle, the normal's camera-z component and the lanes' occluder."""
    sensor = ctx.sensor
    in_range = (depth >= sensor.min_range) & (depth <= sensor.max_range)
    cos_cam = -(normal[0] * dir_[0] + normal[1] * dir_[1] + normal[2] * dir_[2])
    theta = jnp.arccos(jnp.clip(cos_cam, -1.0, 1.0))
    axis_z = ctx.R[v, :, 2]  # (M, 3) camera z axis in the object frame
    n_z = normal[0] * axis_z[:, 0] + normal[1] * axis_z[:, 1] + normal[2] * axis_z[:, 2]
    grazing = cos_cam < ctx.cos_max
    occ = None
    if ctx.occluder is not None:
        occluder, batched = ctx.occluder, ctx.occ_batched
        occ = jax.tree_util.tree_map(lambda leaf: leaf[v], occluder) if batched else occluder
        cam = ctx.origin[v]
        hand_first = _ray_occluder_soa(occ, tuple(cam[:, a] for a in range(3)), dir_, batched) < t
        near_hand = _vmapped(lambda oc, pt: oc.signed_distance(pt), batched)(occ, to_aos(point)) < ctx.t_hand
    else:
        hand_first = near_hand = jnp.zeros_like(valid)
    reason = jnp.where(
        ~in_range,
        NO_HIT,
        jnp.where(hand_first, HAND_FIRST, jnp.where(near_hand, NEAR_HAND, jnp.where(grazing, GRAZING, COUNTED))),
    )
    return reason, theta, n_z, occ


def _projector_criterion(ctx: _HitContext, v, point, normal, reason, occ, valid):
    """Criterion 5: the segment from the hit towards the projector origin (camera origin + baseline *
    camera x) is blocked by the surface or the occluder, or meets the surface at more than max_incidence."""
    pv = ctx.proj[v]
    u = tuple(pv[:, a] - point[a] for a in range(3))
    u_len = jnp.sqrt(u[0] ** 2 + u[1] ** 2 + u[2] ** 2)
    cos_proj = (normal[0] * u[0] + normal[1] * u[1] + normal[2] * u[2]) / jnp.maximum(u_len, 1e-12)
    candidate = valid & (reason == COUNTED) & (cos_proj >= ctx.cos_max)
    ends = tuple(jnp.where(candidate, pv[:, a], point[a]) for a in range(3))
    blocked = blocked_soa(ctx.sf, point, ends, ctx.projector_offset, ctx.step)
    if occ is not None:
        inv_u = 1.0 / jnp.maximum(u_len, 1e-12)
        blocked = blocked | (
            _ray_occluder_soa(occ, point, tuple(u[a] * inv_u for a in range(3)), ctx.occ_batched) < u_len
        )
    return jnp.where((reason == COUNTED) & ~(candidate & ~blocked), PROJECTOR, reason)


# --- public API ---------------------------------------------------------------------------------------
def _check_common(sf, sensor, stride, t_hand):
    require(
        isinstance(sf, SurfaceField),
        f"field must be a SurfaceField (nbvjax.raycast.surface_field(volume)), got {type(sf).__name__}",
    )
    require(isinstance(sensor, DepthSensor), f"sensor must be a DepthSensor, got {type(sensor).__name__}")
    require(isinstance(stride, (int, np.integer)) and stride >= 1, f"stride must be an integer >= 1, got {stride!r}")
    if not is_traced(t_hand):
        require(np.isfinite(t_hand) and t_hand >= 0, f"t_hand must be a non-negative distance (m), got {t_hand}")


def occluder_is_batched(occluder: Occluder | None) -> bool:
    if occluder is None:
        return False
    require(isinstance(occluder, Occluder), f"occluder must be an Occluder or None, got {type(occluder).__name__}")
    return occluder.capsules.start.ndim == 3 or occluder.boxes.T_frame_box.ndim == 4


def view_gains(
    sf: SurfaceField,
    T_obj_cams,
    sensor: DepthSensor,
    occluders: Occluder | None = None,
    *,
    stride: int = 8,
    t_hand: float = DEFAULT_T_HAND,
    gain: str | GainFunction = "information",
    window: tuple[int, int] | str | None = "auto",
    chunk: int = 256,
    key=None,
    step: float = DEFAULT_STEP,
    n_bisect: int = DEFAULT_BISECT,
    projector_offset: float = PROJECTOR_OFFSET,
) -> Float[Array, " views"]:
    """Quality of every camera pose ``T_obj_cams`` ((V, 4, 4) or a batched ``jaxlie.SE3``).

    ``occluders``: None, one ``Occluder`` for all views, or one per view (leading axis V), in the object
    frame. ``window``: "auto" (the smallest static window covering the surface in every view), None (the
    full ray grid) or explicit (rows, cols). At most ``chunk`` views and at most ``RAYS_PER_CHUNK`` rays
    (but >= 1 view) are evaluated at once (memory bound; large batches compact better), the views split
    into equal chunks.
    Returns (V,) gains; an empty pose set gives an empty array, a field with no surface zeros.
    """
    _check_common(sf, sensor, stride, t_hand)
    T = check_rigid(T_obj_cams, "T_obj_cams", batch_ndim=None if isinstance(T_obj_cams, jaxlie.SE3) else 1)
    poses = jnp.asarray(T.wxyz_xyz, jnp.float32).reshape(-1, 7)
    V = poses.shape[0]
    fn = resolve_gain(gain)
    if V == 0:
        return jnp.zeros((0,), jnp.float32)
    window = _poses_window(sf, poses, sensor.intrinsics, stride, window)
    chunk = max(1, min(int(chunk), RAYS_PER_CHUNK // (window[0] * window[1])))
    batched = _per_view_occluders(occluders, V)
    key = jax.random.PRNGKey(0) if key is None else key
    return _view_gains_jit(
        sf,
        poses,
        sensor,
        occluders,
        jnp.float32(t_hand),
        key,
        fn,
        batched,
        stride,
        window,
        int(chunk),
        float(step),
        int(n_bisect),
        float(projector_offset),
    )


def _poses_window(sf: SurfaceField, poses, intr: Intrinsics, stride: int, window) -> tuple[int, int]:
    """The static ray window of view_gains: "auto" (covering the surface in every view; the full grid
    when traced), None (the full grid) or (rows, cols), clipped to the grid."""
    rows, cols = intr.strided_shape(stride)
    if window == "auto":
        window = (rows, cols) if is_traced(poses, sf) else window_shape(sf, poses_to_se3(poses), intr, stride)
    elif window is None:
        window = (rows, cols)
    return (min(int(window[0]), rows), min(int(window[1]), cols))


def _per_view_occluders(occluders: Occluder | None, V: int) -> bool:
    """Whether ``occluders`` is one per view (then checked to have a leading axis of V)."""
    batched = occluder_is_batched(occluders)
    if batched:
        lead = {leaf.shape[0] for leaf in jax.tree_util.tree_leaves(occluders)}
        require(lead == {V}, f"occluders must have a leading axis of {V} (one per view), got {sorted(lead)}")
    return batched


def poses_to_se3(poses7) -> jaxlie.SE3:
    return jaxlie.SE3(jnp.asarray(poses7))


def evaluate_poses(
    sf, poses, sensor, occluders, t_hand, key, fn, batched, stride, window, chunk, step, n_bisect, projector_offset
):
    """Traceable core of :func:`view_gains`: (V, 7) wxyz_xyz poses -> (V,) gains (V static)."""
    V = poses.shape[0]
    chunk = max(1, min(chunk, V))
    n_chunks = -(-V // chunk)
    chunk = -(-V // n_chunks)  # as even as possible: padding views are few
    pad = n_chunks * chunk - V
    poses_p = jnp.concatenate([poses, jnp.full((pad, 7), jnp.nan, poses.dtype)]) if pad else poses
    keys = jax.random.split(key, n_chunks * chunk)

    def pad_occ(x):
        return jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]) if pad else x

    occ_p = jax.tree_util.tree_map(pad_occ, occluders) if batched else occluders

    def per_chunk(args):
        p, occ, k = args
        terms = _batch_terms(sf, p, sensor, occ, batched, t_hand, stride, window, step, n_bisect, projector_offset)
        return jax.vmap(fn)(terms, k)

    resh = lambda x: x.reshape((n_chunks, chunk) + x.shape[1:])
    if batched:
        out = jax.lax.map(per_chunk, (resh(poses_p), jax.tree_util.tree_map(resh, occ_p), resh(keys)))
    else:
        out = jax.lax.map(lambda a: per_chunk((a[0], occ_p, a[1])), (resh(poses_p), resh(keys)))
    return out.reshape(-1)[:V]


@eqx.filter_jit
def _view_gains_jit(
    sf, poses, sensor, occluders, t_hand, key, fn, batched, stride, window, chunk, step, n_bisect, projector_offset
):
    return evaluate_poses(
        sf, poses, sensor, occluders, t_hand, key, fn, batched, stride, window, chunk, step, n_bisect, projector_offset
    )


class GainImage(eqx.Module):
    """Per-pixel view of one pose on the full (strided) ray grid: gain (nats m^2), exclusion reason,
    hit z-depth (m), sigma_t^2 and sigma_z^2 (m^2). ``total`` equals the view's eq. (9) value."""

    gain: Float[Array, "rows cols"]
    reason: Int[Array, "rows cols"]
    depth: Float[Array, "rows cols"]
    variance: Float[Array, "rows cols"]
    sigma_z2: Float[Array, "rows cols"]

    @property
    def total(self) -> Array:
        return jnp.sum(self.gain)


def gain_image(
    sf: SurfaceField,
    T_obj_cam,
    sensor: DepthSensor,
    occluder: Occluder | None = None,
    *,
    stride: int = 1,
    t_hand: float = DEFAULT_T_HAND,
    step: float = DEFAULT_STEP,
    n_bisect: int = DEFAULT_BISECT,
    projector_offset: float = PROJECTOR_OFFSET,
) -> GainImage:
    """The per-pixel gain image of one view (for inspection), every ray of the strided grid cast."""
    _check_common(sf, sensor, stride, t_hand)
    T = check_rigid(T_obj_cam, "T_obj_cam")
    require(T.get_batch_axes() == (), "gain_image takes one pose; use view_gains for many")
    require(not occluder_is_batched(occluder), "gain_image takes one (unbatched) occluder")
    return _gain_image_jit(
        sf,
        jnp.asarray(T.wxyz_xyz, jnp.float32),
        sensor,
        occluder,
        jnp.float32(t_hand),
        stride,
        float(step),
        int(n_bisect),
        float(projector_offset),
    )


@eqx.filter_jit
def _gain_image_jit(sf, pose, sensor, occluder, t_hand, stride, step, n_bisect, projector_offset):
    shape = sensor.intrinsics.strided_shape(stride)
    terms = _batch_terms(
        sf, pose[None], sensor, occluder, False, t_hand, stride, shape, step, n_bisect, projector_offset
    )
    r = lambda x: x.reshape(shape)
    return GainImage(r(terms.pixel_gain()), r(terms.reason), r(terms.depth), r(terms.variance), r(terms.sigma_z2))


def ray_terms(
    sf: SurfaceField,
    T_obj_cam,
    sensor: DepthSensor,
    occluder: Occluder | None = None,
    *,
    stride: int = 1,
    t_hand: float = DEFAULT_T_HAND,
) -> RayTerms:
    """Per-ray terms of one view on the full (strided) grid, shaped (rows, cols)."""
    _check_common(sf, sensor, stride, t_hand)
    T = check_rigid(T_obj_cam, "T_obj_cam")
    shape = sensor.intrinsics.strided_shape(stride)
    terms = eqx.filter_jit(_batch_terms)(
        sf,
        jnp.asarray(T.wxyz_xyz, jnp.float32)[None],
        sensor,
        occluder,
        False,
        jnp.float32(t_hand),
        stride,
        shape,
        DEFAULT_STEP,
        DEFAULT_BISECT,
        PROJECTOR_OFFSET,
    )
    return jax.tree_util.tree_map(lambda x: x.reshape(shape), terms)
