"""Random draws of the sensor noise: the caller's seed or Generator, one stream per band of rows, and
the standard normals each band consumes.

Each band draws its noise from its own SFC64 stream, spawned from one draw of the caller's seed or
Generator, so a frame depends on the seed only, not on the number of threads that render it.
"""

from __future__ import annotations

import numpy as np

__all__ = ["JITTER_CLIP", "as_rng", "band_noise", "band_seeds", "gaussian_pairs"]

JITTER_CLIP = 4.0  # lateral jitter draws are clipped to this many sigma


def as_rng(rng) -> np.random.Generator:
    """``rng`` as a numpy Generator: a Generator as it is, an int seed or None (fresh entropy) through
    ``np.random.default_rng``; anything else raises ValueError."""
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or isinstance(rng, (int, np.integer)):
        return np.random.default_rng(rng)
    raise ValueError(f"rng must be a numpy Generator, an int seed or None, got {type(rng).__name__}")


def band_seeds(rng: np.random.Generator, n_bands: int):
    """One seed sequence per band of rows, from a single draw of ``rng``: the noise of a frame is a function
    of the seed and the (fixed) band layout, whatever the number of threads."""
    entropy = rng.integers(0, 2**63, size=2, dtype=np.int64)
    return np.random.SeedSequence([int(e) for e in entropy]).spawn(n_bands)


def band_noise(seed, h: int, w: int, lateral: bool, axial: bool):
    """Standard normals for one band (h, w): the lateral jitter (2, h, w) (clipped to ``JITTER_CLIP``)
    and the axial draws (h, w), either None when off. SFC64 streams (the fastest NumPy bit generator here)."""
    n = (2 * lateral + axial) * h * w
    g = gaussian_pairs(np.random.SFC64(seed), (n + 1) // 2).reshape(-1)
    jitter = gauss = None
    if lateral:
        jitter = g[: 2 * h * w].reshape(2, h, w)
        np.clip(jitter, -JITTER_CLIP, JITTER_CLIP, out=jitter)
    if axial:
        gauss = g[2 * h * w * lateral :][: h * w].reshape(h, w)
    return jitter, gauss


def gaussian_pairs(bitgen, n: int) -> np.ndarray:
    """n independent standard normal pairs, (2, n) float32, by Box-Muller from 24-bit uniforms: each raw
    64-bit output of ``bitgen`` (a NumPy BitGenerator) gives two 32-bit words, whose top 24 bits k give
    u = (k + 1) 2^-24 in (0, 1] for the radius sqrt(-2 ln u) and k 2^-24 in [0, 1) for the angle (the
    uniforms NumPy's float32 ``random`` makes, without its per-number overhead). Exact up to that 2^-24
    grid: |e| < 5.8."""
    bits = bitgen.random_raw(n).view(np.uint32)
    bits >>= np.uint32(8)
    u = bits.view(np.int32).astype(np.float32)  # k in [0, 2^24), exact in float32
    r, angle = u[:n], u[n:]
    r += np.float32(1.0)
    r *= np.float32(2.0**-24)
    np.log(r, out=r)
    r *= np.float32(-2.0)
    np.sqrt(r, out=r)
    angle *= np.float32(2.0 * np.pi * 2.0**-24)
    out = bits.view(np.float32).reshape(2, n)  # the raw words are spent: reuse their memory
    np.cos(angle, out=out[0])
    sin = np.multiply(out[0], out[0], out=out[1])
    np.subtract(np.float32(1.0), sin, out=sin)
    np.maximum(sin, 0.0, out=sin)
    np.sqrt(sin, out=sin)
    np.subtract(np.float32(np.pi), angle, out=angle)  # sin(angle) > 0 for angle < pi
    np.copysign(sin, angle, out=sin)
    out *= r
    return out
