"""The PrimeSense measurement model applied to one band of rows: jittered rays, the camera cast,
incidence angles, projector lighting and shadow, axial noise and range limits, and the band's
depth, status and incidence written out.

Lateral noise: each pixel's ray is jittered by a 2D Gaussian offset e * sigma_L(theta) pixels with
e ~ N(0, I) clipped to ``noise.JITTER_CLIP`` sigma. The ray jittered with sigma_L(0) is cast; its hit
triangle's plane is then re-intersected by the ray jittered with sigma_L(theta) at that hit's theta.
Axial noise: z += sigma_z(z, theta) * N(0, 1) with theta the true incidence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nbvjax.sensor import DepthSensor
from nbvjax.sim.render.casts import cast_camera, projector_blocked
from nbvjax.sim.render.frame import GRAZING, MISS, OUT_OF_RANGE, PROJECTOR_GRAZING, SHADOW
from nbvjax.sim.render.noise import JITTER_CLIP
from nbvjax.sim.render.numerics import ACOS_SHORT, acos32

__all__ = ["BandGeometry", "SensorConstants", "render_band"]


class SensorConstants:
    """What the per-band stages need from the sensor, looked up once per frame."""

    def __init__(self, sensor: DepthSensor):
        self.intr = sensor.intrinsics
        self.lateral_sigma_px = sensor.lateral_sigma_px
        self.axial_sigma = sensor.axial_sigma
        self.s0 = np.float32(self.lateral_sigma_px(0.0))
        self.cos_max = np.float32(math.cos(sensor.max_incidence))
        self.baseline = float(sensor.baseline)
        self.min_range, self.max_range = float(sensor.min_range), float(sensor.max_range)
        self.margin = int(math.ceil(JITTER_CLIP * float(self.lateral_sigma_px(sensor.max_incidence)))) + 1


@dataclass(frozen=True)
class BandGeometry:
    """What every band of one frame shares: the scene's parts, each part's pixel windows in the camera
    image and in the projector image, the label of each part index + 1 (0: none) and the pixel margin
    the camera windows were widened by (the rays' lateral jitter)."""

    parts: list
    camera_windows: list
    projector_windows: list
    part_labels: np.ndarray
    margin: int


def render_band(geometry: BandGeometry, consts: SensorConstants, X0, Y0, b0, jitter, gauss, out):
    """Render the image rows b0 .. b0 + len(Y0) into ``out`` (depth, labels, status, incidence: the band's
    views of the frame's arrays; status is VALID and depth 0 on entry).

    ``X0`` (W,), ``Y0`` (h,): the normalised image coordinates of the band's pixel centres. ``jitter``
    (2, h, w): the band's unit lateral jitter draws (clipped; rescaled in place), ``gauss`` (h, w) its axial
    draws; None when that noise is off."""
    depth, labels, status, incidence = out
    X, Y = _first_rays(consts, X0, Y0, jitter)
    A = _ray_norm2(X, Y)
    z, part_of, (nx, ny, nz) = cast_camera(geometry.parts, geometry.camera_windows, X, Y, A, b0)
    hit = part_of >= 0
    np.take(geometry.part_labels, part_of + 1, out=labels)
    ndr = nx * X
    ndr += ny * Y
    ndr += nz  # n . r with r = (x, y, 1): negative on a hit (normals face the camera)
    if jitter is not None:
        z, X, Y, ndr = _rejitter(consts, jitter, hit, z, X, Y, A, ndr, (nx, ny, nz))
        A = _ray_norm2(X, Y)
    cos_theta, theta = _incidence(nx, ny, nz, X, Y, A)
    grazing = hit & (cos_theta < consts.cos_max)  # theta > max_incidence
    projector_grazing, lit, shadow = _projector(geometry, consts, b0, hit & ~grazing, part_of, z, X, Y, ndr, nx)
    valid = lit & ~shadow
    if gauss is not None:
        noise = consts.axial_sigma(z, theta)
        noise *= gauss
        z = z + noise
    out_of_range = valid & ((z < consts.min_range) | (z > consts.max_range))
    valid &= ~out_of_range
    for mask, code in (
        (~hit, MISS),
        (grazing, GRAZING),
        (projector_grazing, PROJECTOR_GRAZING),
        (shadow, SHADOW),
        (out_of_range, OUT_OF_RANGE),
    ):
        np.copyto(status, code, where=mask)
    np.copyto(depth, z, where=valid)
    np.copyto(incidence, theta)
    np.copyto(incidence, np.nan, where=~hit)


def _first_rays(consts, X0, Y0, jitter):
    """The band's rays (x, y, 1) as (h, w) x and y: through the pixel centres, or jittered by
    ``jitter`` * sigma_L(0) pixels (``jitter`` is turned into normalised image coordinates in place)."""
    h, w = len(Y0), len(X0)
    if jitter is None:
        return np.broadcast_to(X0[None, :], (h, w)), np.broadcast_to(Y0[:, None], (h, w))
    s0, intr = consts.s0, consts.intr
    jitter[0] *= np.float32(1.0 / intr.fx)  # unit jitter in normalised image coordinates
    jitter[1] *= np.float32(1.0 / intr.fy)
    X = jitter[0] * s0
    X += X0[None, :]
    Y = jitter[1] * s0
    Y += Y0[:, None]
    return X, Y


def _ray_norm2(X, Y):
    """x^2 + y^2 + 1: |r|^2 of the rays r = (x, y, 1)."""
    A = X * X
    A += Y * Y
    A += np.float32(1.0)
    return A


def _rejitter(consts, jitter, hit, z, X, Y, A, ndr, n):
    """Re-intersect each hit's plane with the ray jittered by sigma_L(theta) instead of sigma_L(0) (exact on
    planar patches; sigma_L(theta) - sigma_L(0) < 0.2 px up to 75 deg, so elsewhere a sub-0.2-px planar
    extrapolation). Returns the new z, x, y and n . r; where the new ray is parallel to the plane, the
    first cast's."""
    nx, ny, nz = n
    cos = np.sqrt(A)
    np.divide(ndr, cos, out=cos)
    np.negative(cos, out=cos)
    s = consts.lateral_sigma_px(acos32(cos, coefs=ACOS_SHORT))  # (an error of 7e-5 rad moves sigma_L by < 1e-4 px)
    s -= consts.s0
    X2 = jitter[0] * s
    X2 += X
    s *= jitter[1]
    Y2 = np.add(Y, s, out=s)
    denom = nx * X2
    denom += ny * Y2
    denom += nz
    bad = hit & ~(denom < np.float32(-1e-9))
    ratio = ndr / denom
    z2 = z * ratio
    if bad.any():  # keep the first cast where the jittered ray is parallel to the plane
        np.copyto(z2, z, where=bad)
        np.copyto(X2, X, where=bad)
        np.copyto(Y2, Y, where=bad)
        np.copyto(denom, ndr, where=bad)
    return z2, X2, Y2, denom


def _incidence(nx, ny, nz, X, Y, A):
    """cos theta and theta (float32) of the rays (x, y, 1) (``A`` = |r|^2) on surfaces with unit normals n
    facing the camera: with r^ = r / |r|, |n + r^|^2 = 2 (1 - cos theta), accurate for small theta."""
    inv_r = np.sqrt(A)
    np.divide(np.float32(1.0), inv_r, out=inv_r)
    half = nx + X * inv_r
    half *= half
    v = ny + Y * inv_r
    v *= v
    half += v
    np.add(nz, inv_r, out=v)
    v *= v
    half += v
    half *= np.float32(0.5)  # 1 - cos theta
    cos_theta = np.subtract(np.float32(1.0), half, out=v)
    return cos_theta, acos32(cos_theta, half)


def _projector(geometry, consts, b0, ok, part_of, z, X, Y, ndr, nx):
    """Which of the points ``ok`` (hit, not grazing) the projector meets beyond ``max_incidence``
    (projector grazing), which it lights otherwise, and which of those it cannot reach (shadow).

    Projector -> point s = z r - (b, 0, 0): n . s = z (n . r) - b n_x; cos = -(n . s) / |s|."""
    baseline = np.float32(consts.baseline)
    sx = z * X
    sx -= baseline
    sy = z * Y
    dist2 = sx * sx
    dist2 += sy * sy
    dist2 += z * z
    dist = np.sqrt(dist2)
    ns = z * ndr
    ns -= baseline * nx
    np.negative(ns, out=ns)
    projector_grazing = ok & (ns < consts.cos_max * dist)
    lit = ok & ~projector_grazing
    shadow = projector_blocked(
        geometry.parts,
        geometry.projector_windows,
        lit,
        part_of,
        sx,
        sy,
        z,
        dist2,
        dist,
        consts.baseline,
        consts.intr,
        geometry.margin,
        b0,
    )
    return projector_grazing, lit, shadow
