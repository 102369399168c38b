"""Depth artefacts of a real structured-light sensor that the planner's measurement model leaves out.

Each function takes a rendered z-depth image (H, W) in metres (camera frame, OpenCV), with 0 (or any
non-finite value) where the sensor returned nothing, and returns a new float32 image; pixels without a
return stay as they are. Each is the identity (the very input array, no random draws) when switched off.

* ``flying_pixels``: at a depth discontinuity a real sensor's correlation window straddles foreground
  and background and reports a depth in between. A pixel is an *edge pixel* when a 4-neighbour with a
  return differs from it by more than ``jump`` times the nearer of the two depths; a ``fraction`` of the
  edge pixels take z + u (z_n - z), u ~ U(0, 1), with z_n the neighbour across the largest jump.
* ``quantise_disparity``: the sensor measures disparity d = f b / z (pixels; f the focal length in
  pixels along the baseline, b the projector baseline in m) in sub-pixel steps of ``step_px``; the
  reported depth is f b / (step_px round(d / step_px)), so depth steps are about z^2 step_px / (f b)
  (z^2 / (8 f b) at 1/8 px: 1.56 mm at 0.7 m for f = 525 px, b = 0.075 m).
* ``dropout``: a random ``fraction`` of the pixels return nothing (set to 0).

Random numbers come from the numpy Generator passed in, in the order documented per function.
"""

from __future__ import annotations

import numpy as np

from nbvjax._checks import require

__all__ = ["check_depth", "discontinuities", "dropout", "flying_pixels", "quantise_disparity"]


def check_depth(depth, name: str = "depth") -> np.ndarray:
    """``depth`` if it is a floating (H, W) numpy array, else ValueError."""
    require(isinstance(depth, np.ndarray), f"{name} must be a numpy array, got {type(depth).__name__}")
    require(np.issubdtype(depth.dtype, np.floating), f"{name} must be floating (metres), got dtype {depth.dtype}")
    require(depth.ndim == 2, f"{name} must have shape (H, W), got {depth.shape}")
    return depth


def _check_fraction(fraction: float, name: str) -> float:
    fraction = float(fraction)
    require(np.isfinite(fraction) and 0.0 <= fraction <= 1.0, f"{name} must be in [0, 1], got {fraction}")
    return fraction


def _check_rng(rng) -> np.random.Generator:
    require(isinstance(rng, np.random.Generator), f"rng must be a numpy Generator, got {type(rng).__name__}")
    return rng


def _returns(depth: np.ndarray) -> np.ndarray:
    """Pixels holding a return: finite and positive."""
    with np.errstate(invalid="ignore"):
        return np.isfinite(depth) & (depth > 0)


def discontinuities(depth: np.ndarray, jump: float) -> tuple[np.ndarray, np.ndarray]:
    """Edge pixels of a depth image and the depth across each one's largest jump.

    Args:
        depth: (H, W) z-depth (m); 0 or non-finite where there is no return.
        jump: relative threshold: neighbours p, n (4-connected, both with a return) straddle a
            discontinuity when |z_n - z_p| > jump * min(z_p, z_n) (symmetric, so both sides are edge pixels).

    Returns:
        (edge (H, W) bool, across (H, W) float64): ``across`` is the depth of the neighbour with the
        largest |z_n - z_p| among those across a discontinuity (the first of right, left, down, up on a
        tie), and 0 where ``edge`` is False.
    """
    check_depth(depth)
    jump = float(jump)
    require(np.isfinite(jump) and jump >= 0, f"jump must be a finite number >= 0, got {jump}")
    ok = _returns(depth)
    z = np.where(ok, depth, 0.0).astype(np.float64)
    h, w = z.shape
    zp = np.pad(z, 1)  # 0 past the border: no return there
    best = np.zeros((h, w), np.float64)  # largest |dz| across a discontinuity so far
    across = np.zeros((h, w), np.float64)
    for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        zn = zp[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
        dz = np.abs(zn - z)
        step = ok & (zn > 0) & (dz > jump * np.minimum(z, zn)) & (dz > best)
        best = np.where(step, dz, best)
        across = np.where(step, zn, across)
    return best > 0, across


def flying_pixels(depth: np.ndarray, fraction: float, jump: float, rng) -> np.ndarray:
    """``depth`` with a ``fraction`` of its edge pixels (``discontinuities(depth, jump)``) moved to a
    depth between their own and the one across the discontinuity; all from the input image at once.

    Draws (``fraction`` > 0 only): ``rng.random(n_edge)`` (which edge pixels fly, in row-major order),
    then ``rng.random(n_flying)`` (where each lands between the two sides). Returns float32; the input
    itself when ``fraction`` is 0.
    """
    check_depth(depth)
    fraction = _check_fraction(fraction, "flying_pixel_fraction")
    if fraction == 0.0:
        return depth
    rng = _check_rng(rng)
    edge, across = discontinuities(depth, jump)
    idx = np.flatnonzero(edge)
    idx = idx[rng.random(idx.size) < fraction]
    u = rng.random(idx.size)
    z = depth.reshape(-1)[idx].astype(np.float64)
    out = np.array(depth, dtype=np.float32)
    # Rounding to float32 is monotonic, so the stored depth still lies between the two sides' depths.
    out.reshape(-1)[idx] = z + u * (across.reshape(-1)[idx] - z)
    return out


def quantise_disparity(depth: np.ndarray, focal_px: float, baseline_m: float, step_px: float) -> np.ndarray:
    """``depth`` on the disparity lattice z_k = f b / (k step_px), k = 1, 2, ...: the nearest lattice
    point in disparity d = f b / z (px). Depths beyond f b / (step_px / 2) (disparity rounds to 0) lose
    their return. No random draws. Returns float32; the input itself when ``step_px`` is 0."""
    check_depth(depth)
    step_px, fb = float(step_px), float(focal_px) * float(baseline_m)
    require(np.isfinite(step_px) and step_px >= 0, f"disparity_step_px must be >= 0, got {step_px}")
    require(np.isfinite(fb) and fb > 0, f"focal_px * baseline_m must be positive, got {focal_px} * {baseline_m}")
    if step_px == 0.0:
        return depth
    ok = _returns(depth)
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.rint(fb / (np.where(ok, depth, 1.0).astype(np.float64) * step_px))
        zq = np.where(k >= 1, fb / (k * step_px), 0.0)
    return np.where(ok, zq, depth).astype(np.float32)


def dropout(depth: np.ndarray, fraction: float, rng) -> np.ndarray:
    """``depth`` with each pixel, independently with probability ``fraction``, set to 0 (no return).

    Draws (``fraction`` > 0 only): ``rng.random((H, W), dtype=np.float32)``, one per pixel whether or not
    it holds a return, so the pattern does not depend on the image. Returns float32; the input itself
    when ``fraction`` is 0."""
    check_depth(depth)
    fraction = _check_fraction(fraction, "dropout_fraction")
    if fraction == 0.0:
        return depth
    rng = _check_rng(rng)
    drop = rng.random(depth.shape, dtype=np.float32) < np.float32(fraction)
    return np.where(drop & _returns(depth), np.float32(0.0), depth).astype(np.float32)
