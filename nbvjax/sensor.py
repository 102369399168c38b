"""PrimeSense-like structured-light depth sensor: range limits, projector, noise, per-pixel variance.

Frames and units: camera frame is OpenCV (x right, y down, z forward); depth images hold z-depth in
metres with invalid pixels as 0, negative, NaN or inf. The projector sits ``baseline`` metres along
camera +x. Noise model: Nguyen, Izadi & Lovell (3DIMPVT 2012), see shared/facts.md.
"""

from __future__ import annotations

import math
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike
from jaxtyping import Array, Bool, Float

from nbvjax._checks import as_float_array, is_traced, require
from nbvjax.camera import Intrinsics


class DepthSensor(eqx.Module):
    """A depth camera with its measurement model.

    Attributes:
        intrinsics: pinhole intrinsics of the depth image.
        min_range, max_range: z-depths (m) outside which the sensor returns nothing.
        baseline: projector offset (m) along camera +x.
        max_incidence: largest angle (rad) between a ray and the surface normal that still returns depth.
        axial_*: sigma_z(z, theta) = c0 + c1 (z - z0)^2 + c2 / sqrt(z) * theta^2 / (pi/2 - theta)^2 [m].
        lateral_*: sigma_L(theta) = l0 + l1 * theta / (pi/2 - theta) [px].
        discontinuity_jump: a depth jump to a 4-neighbour larger than this fraction of the depth marks a
            depth discontinuity (as does an invalid neighbour).
        edge_variance_scale: variance multiplier at a discontinuity, falling linearly to 1 over
            ``edge_ramp_px`` pixels (the paper's footnote 1: data near depth edges is poorest).
    """

    intrinsics: Intrinsics
    min_range: float = 0.5
    max_range: float = 5.0
    baseline: float = 0.075
    max_incidence: float = math.radians(75.0)
    axial_c0: float = 0.0012
    axial_c1: float = 0.0019
    axial_z0: float = 0.4
    axial_c2: float = 0.0001
    lateral_l0: float = 0.8
    lateral_l1: float = 0.035
    discontinuity_jump: float = 0.03
    edge_variance_scale: float = 4.0
    edge_ramp_px: int = eqx.field(static=True, default=3)

    def __check_init__(self):
        require(
            isinstance(self.intrinsics, Intrinsics),
            f"intrinsics must be an Intrinsics, got {type(self.intrinsics).__name__}",
        )
        values = {
            k: getattr(self, k) for k in ("min_range", "max_range", "baseline", "max_incidence", "edge_variance_scale")
        }
        if not is_traced(*values.values()):
            require(
                0 < values["min_range"] < values["max_range"],
                f"need 0 < min_range < max_range, got {values['min_range']}, {values['max_range']}",
            )
            require(
                0 < values["max_incidence"] < math.pi / 2,
                f"max_incidence must be in (0, pi/2) rad, got {values['max_incidence']}",
            )
            require(
                values["edge_variance_scale"] >= 1,
                f"edge_variance_scale must be >= 1, got {values['edge_variance_scale']}",
            )
        require(
            isinstance(self.edge_ramp_px, int) and self.edge_ramp_px >= 0,
            f"edge_ramp_px must be an integer >= 0, got {self.edge_ramp_px!r}",
        )

    @classmethod
    def primesense(cls, intrinsics: Intrinsics | None = None, **overrides) -> DepthSensor:
        """The PrimeSense reference design / Kinect v1 (shared/facts.md); ``overrides`` set any field."""
        return cls(intrinsics if intrinsics is not None else Intrinsics.primesense(), **overrides)

    # --- noise model -------------------------------------------------------------------------------
    def axial_sigma(self, z: Float[ArrayLike, "*b"], theta: Float[ArrayLike, "*b"] = 0.0) -> Float[Any, "*b"]:
        """Axial standard deviation (m) at z-depth ``z`` (m) and incidence angle ``theta`` (rad).

        ``theta`` is clipped to ``max_incidence`` so the model stays finite. NumPy inputs give a NumPy
        result in their own dtype (the simulator's path); anything else gives a JAX array.
        """
        xp = _array_module(z, theta)
        z_m = xp.maximum(xp.asarray(z), 1e-3)
        th = xp.clip(xp.asarray(theta), 0.0, self.max_incidence)
        grazing = th**2 / (np.pi / 2 - th) ** 2
        return self.axial_c0 + self.axial_c1 * (z_m - self.axial_z0) ** 2 + self.axial_c2 / xp.sqrt(z_m) * grazing

    def lateral_sigma_px(self, theta: Float[ArrayLike, "*b"]) -> Float[Any, "*b"]:
        """Lateral standard deviation in pixels at incidence ``theta`` (rad), clipped to ``max_incidence``;
        NumPy in, NumPy out, as ``axial_sigma``."""
        xp = _array_module(theta)
        th = xp.clip(xp.asarray(theta), 0.0, self.max_incidence)
        return self.lateral_l0 + self.lateral_l1 * th / (np.pi / 2 - th)

    def in_range(self, z: Float[Array, "*b"]) -> Bool[Array, "*b"]:
        return (z >= self.min_range) & (z <= self.max_range)

    # --- whole depth images ------------------------------------------------------------------------
    def check_depth(self, depth: ArrayLike, name: str = "depth") -> None:
        """Raise ValueError unless ``depth`` is a floating (H, W) image matching the intrinsics."""
        shape = (self.intrinsics.height, self.intrinsics.width)
        as_float_array(depth, name, shape)

    def measurement_variance(self, depth: Float[ArrayLike, "h w"]) -> Float[Array, "h w"]:
        """Per-pixel variance (m^2) of each depth measurement along its line of sight; inf where invalid.

        The incidence angle comes from normals estimated from depth gradients; pixels within
        ``edge_ramp_px`` of a depth discontinuity get up to ``edge_variance_scale`` times the variance.
        """
        self.check_depth(depth)
        return depth_variance(self, jnp.asarray(depth, jnp.float32))

    def valid_mask(self, depth: Float[ArrayLike, "h w"]) -> Bool[Array, "h w"]:
        """Pixels holding a usable measurement: finite, positive and within the range limits."""
        depth = jnp.asarray(depth)
        return jnp.isfinite(depth) & (depth > 0) & self.in_range(jnp.where(jnp.isfinite(depth), depth, 0.0))

    def normals(self, depth: Float[ArrayLike, "h w"]) -> tuple[Float[Array, "h w 3"], Float[Array, "h w"]]:
        """Unit surface normals (camera frame, facing the camera) and incidence angles (rad) per pixel."""
        self.check_depth(depth)
        return _normals_and_incidence(self, jnp.asarray(depth, jnp.float32))


def _array_module(*values):
    """NumPy when every value is a NumPy array or Python/NumPy scalar, else jax.numpy."""
    host = all(isinstance(v, (np.ndarray, np.generic, float, int)) for v in values)
    return np if host else jnp


def _clean_depth(sensor: DepthSensor, depth):
    valid = sensor.valid_mask(depth)
    return jnp.where(valid, depth, 0.0), valid


def _neighbours(a, pad_value):
    """(next_col, prev_col, next_row, prev_row) of ``a``, padded with ``pad_value`` past the border."""
    h, w = a.shape
    p = jnp.pad(a, 1, constant_values=pad_value)
    return p[1 : h + 1, 2 : w + 2], p[1 : h + 1, 0:w], p[2 : h + 2, 1 : w + 1], p[0:h, 1 : w + 1]


def _one_sided(dz_f, dz_b, ok_f, ok_b):
    """The forward or backward difference — whichever is usable and smaller — and whether one is."""
    use_f = ok_f & (~ok_b | (jnp.abs(dz_f) <= jnp.abs(dz_b)))
    return jnp.where(use_f, dz_f, jnp.where(ok_b, dz_b, 0.0)), ok_f | ok_b


# arccos(x) = sqrt(1 - x) * poly(x) on [0, 1], |error| <= 2e-8 rad (Abramowitz & Stegun 4.4.46), the
# polynomial's coefficients from x^0 up; XLA's arccos on CPU is scalar code, about 20x slower than this
# polynomial over a whole image. The renderer's float32 NumPy arccos (``nbvjax.sim.render.numerics``) uses
# the same coefficients.
ACOS_COEFFS = (
    1.5707963050,
    -0.2145988016,
    0.0889789874,
    -0.0501743046,
    0.0308918810,
    -0.0170881256,
    0.0066700901,
    -0.0012624911,
)


def _acos01(c):
    """arccos of ``c`` in [0, 1] (rad), to float32 precision."""
    p = ACOS_COEFFS[-1]
    for coef in ACOS_COEFFS[-2::-1]:
        p = p * c + coef
    return jnp.sqrt(1.0 - c) * p


def _gradients(sensor: DepthSensor, depth, valid, neighbours=None):
    """Shared by normals, incidence and edges, on a cleaned depth image (0 where invalid).

    Returns (z_u, z_v, has_normal, edge): the per-pixel depth derivatives along columns and rows (m per
    pixel; the smaller usable one-sided difference, a neighbour being usable when valid and within
    ``discontinuity_jump * depth``), whether both exist, and the discontinuity mask (valid pixels with
    an invalid 4-neighbour or a larger jump to one). ``neighbours`` (next col, prev col, next row,
    prev row) default to ``_neighbours(depth, 0.0)``.
    """
    jump = sensor.discontinuity_jump * depth
    # Invalid neighbours (and those past the border, padded 0) are never used: cleaned depth is > 0
    # exactly where valid.
    zr, zl, zd, zu = _neighbours(depth, 0.0) if neighbours is None else neighbours
    dz_r, dz_l, dz_d, dz_u = zr - depth, depth - zl, zd - depth, depth - zu
    ok = lambda nz, dz: valid & (nz > 0) & (jnp.abs(dz) <= jump)
    ok_r, ok_l, ok_d, ok_u = ok(zr, dz_r), ok(zl, dz_l), ok(zd, dz_d), ok(zu, dz_u)
    z_u, has_u = _one_sided(dz_r, dz_l, ok_r, ok_l)
    z_v, has_v = _one_sided(dz_d, dz_u, ok_d, ok_u)
    edge = valid & ~(ok_r & ok_l & ok_d & ok_u)
    return z_u, z_v, has_u & has_v, edge


def _normal_terms(sensor: DepthSensor, depth, z_u, z_v, has_normal):
    """Unnormalised normals and the cosine of the incidence angle.

    With P(u, v) = z (a, b, 1), a = (u - cx)/fx, b = (v - cy)/fy, dP/du x dP/dv is parallel to
    (-fx z_u, -fy z_v, (u - cx) z_u + (v - cy) z_v + z). Returns (nx, ny, nz, a, b, inv_ray, inv_norm,
    dot, cos_theta) where dot is the signed cosine between normal and ray and cos_theta = |dot| (1 for
    pixels without a normal).
    """
    intr = sensor.intrinsics
    h, w = depth.shape
    du = jnp.arange(w, dtype=jnp.float32)[None, :] - intr.cx
    dv = jnp.arange(h, dtype=jnp.float32)[:, None] - intr.cy
    nx = jnp.where(has_normal, -intr.fx * z_u, 0.0)
    ny = jnp.where(has_normal, -intr.fy * z_v, 0.0)
    nz = jnp.where(has_normal, du * z_u + dv * z_v + depth, -1.0)
    a, b = du / intr.fx, dv / intr.fy
    inv_ray = 1.0 / jnp.sqrt(1.0 + a * a + b * b)
    inv_norm = 1.0 / jnp.maximum(jnp.sqrt(nx * nx + ny * ny + nz * nz), 1e-30)
    dot = (nx * a + ny * b + nz) * inv_ray * inv_norm  # cos of the angle between normal and ray
    cos_theta = jnp.where(has_normal, jnp.clip(jnp.abs(dot), 0.0, 1.0), 1.0)
    return nx, ny, nz, a, b, inv_ray, inv_norm, dot, cos_theta


def _normals_and_incidence(sensor: DepthSensor, depth):
    """Unit normals (camera frame, towards the camera) and incidence angles (rad) from depth gradients."""
    depth, valid = _clean_depth(sensor, depth)
    z_u, z_v, has_normal, _ = _gradients(sensor, depth, valid)
    nx, ny, nz, a, b, inv_ray, inv_norm, dot, cos_theta = _normal_terms(sensor, depth, z_u, z_v, has_normal)
    # Orient towards the camera; pixels without a normal fall back to facing the camera head-on.
    sign = jnp.where(dot > 0, -inv_norm, inv_norm)
    nx = jnp.where(has_normal, nx * sign, -a * inv_ray)
    ny = jnp.where(has_normal, ny * sign, -b * inv_ray)
    nz = jnp.where(has_normal, nz * sign, -inv_ray)
    return jnp.stack([nx, ny, nz], axis=-1), _acos01(cos_theta)


def _in_memory(pred, x):
    """``x`` where the traced boolean ``pred`` holds, else zeros, returned from a conditional: a fusion
    boundary (XLA:CPU drops ``optimization_barrier``), so that the shifted reads of ``x`` below read
    memory instead of each recomputing ``x``."""
    return jax.lax.cond(pred, lambda: x, lambda: jnp.zeros_like(x))


def _slice(a, row, col, h, w):
    return jax.lax.slice(a, (row, col), (row + h, col + w))


def _edge_closeness(edge_grown, ramp: int, any_valid):
    """max(0, ramp + 1 - Chebyshev distance to the nearest edge pixel) on the (h, w) image, as float32,
    from the edge mask of the image grown by ``ramp`` pixels on every side (False outside the image).

    Equals the sum over r = 0..ramp of the edge mask dilated by a (2r + 1)^2 square. Computed
    separably: per row the best of edge(x + dx) (ramp + 1 - |dx|), then per column the best of
    min(that, ramp + 1 - |dy|), each from shifted slices of an array held in memory (nested
    dilations would be fused by XLA into one loop recomputing the mask 9^ramp times per pixel).
    """
    h, w = edge_grown.shape[0] - 2 * ramp, edge_grown.shape[1] - 2 * ramp
    top = ramp + 1
    dtype = jnp.uint8 if top < 256 else jnp.int32
    e = _in_memory(any_valid, edge_grown.astype(dtype))
    rows = _slice(e, 0, ramp, h + 2 * ramp, w) * top
    for dx in range(1, ramp + 1):
        side = jnp.maximum(_slice(e, 0, ramp + dx, h + 2 * ramp, w), _slice(e, 0, ramp - dx, h + 2 * ramp, w))
        rows = jnp.maximum(rows, side * (top - dx))
    rows = _in_memory(any_valid, rows)
    level = _slice(rows, ramp, 0, h, w)
    for dy in range(1, ramp + 1):
        side = jnp.maximum(_slice(rows, ramp + dy, 0, h, w), _slice(rows, ramp - dy, 0, h, w))
        level = jnp.maximum(level, jnp.minimum(side, top - dy))
    return level.astype(jnp.float32)


def _ramp_factor(sensor: DepthSensor, closeness):
    """1 far from discontinuities, ``edge_variance_scale`` on them, linear over ``edge_ramp_px``."""
    return 1.0 + (sensor.edge_variance_scale - 1.0) * closeness / (sensor.edge_ramp_px + 1)


def depth_variance(sensor: DepthSensor, depth: Float[Array, "h w"]) -> Float[Array, "h w"]:
    """sigma_z(z, theta)^2 times the edge factor per pixel (m^2), inf where invalid: the unchecked, jit-side
    kernel of ``DepthSensor.measurement_variance`` (``depth`` a float32 z-depth image, any invalid values).

    Gradients and edges come from one pass over the image grown by ``edge_ramp_px`` pixels (invalid
    there), reading shifted slices of a single padded copy, so the edge ramp needs no further padding.
    """
    depth, valid = _clean_depth(sensor, depth)
    h, w = depth.shape
    ramp = sensor.edge_ramp_px
    padded = jnp.pad(depth, ramp + 1)
    grown = lambda dy, dx: _slice(padded, 1 + dy, 1 + dx, h + 2 * ramp, w + 2 * ramp)
    centre = grown(0, 0)
    z_u, z_v, has_normal, edge = _gradients(
        sensor, centre, centre > 0, (grown(0, 1), grown(0, -1), grown(1, 0), grown(-1, 0))
    )
    inner = lambda a: _slice(a, ramp, ramp, h, w)
    cos_theta = _normal_terms(sensor, depth, inner(z_u), inner(z_v), inner(has_normal))[-1]
    sigma = sensor.axial_sigma(jnp.where(valid, depth, 1.0), _acos01(cos_theta))
    factor = _ramp_factor(sensor, _edge_closeness(edge, ramp, jnp.any(valid)))
    return jnp.where(valid, sigma**2 * factor, jnp.inf)


__all__ = ["ACOS_COEFFS", "DepthSensor", "depth_variance"]
