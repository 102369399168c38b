"""Float32 arithmetic shared by the casts: linear forms and dot products of per-pixel arrays with
constants, closest-point offsets, and a polynomial arccos.

Every helper works in place where it can (``out=``) and keeps the float32 of its array inputs: the
renderer's per-pixel arrays are float32 (see the package docstring for the precision this keeps).
"""

from __future__ import annotations

import numpy as np

from nbvjax.sensor import ACOS_COEFFS

__all__ = ["ACOS", "ACOS_SHORT", "F32", "acos32", "c32", "closest_offset", "dot3", "lin", "norm2"]

F32 = np.float32


def lin(x, y, a, b, c):
    """a x + b y + c (float32 arrays ``x``, ``y``; scalars)."""
    out = x * F32(a)
    out += y * F32(b)
    out += F32(c)
    return out


def c32(v):
    """A constant as float32: scalars converted, arrays (already float32, one value per element) as they are."""
    return v if isinstance(v, np.ndarray) else F32(v)


def dot3(sx, sy, sz, v):
    """sx v0 + sy v1 + sz v2 (float32; ``v`` scalars or per-element arrays)."""
    out = sx * c32(v[0])
    out += sy * c32(v[1])
    out += sz * c32(v[2])
    return out


def closest_offset(sx, sy, sz, s, w):
    """w + s d: the point at parameter s of the segments, relative to a reference point (float32)."""
    return [sx * s + c32(w[0]), sy * s + c32(w[1]), sz * s + c32(w[2])]


def norm2(q):
    """|q|^2 of a vector given as three arrays."""
    out = q[0] * q[0]
    out += q[1] * q[1]
    out += q[2] * q[2]
    return out


# arccos on [0, 1] (Abramowitz & Stegun 4.4.46, |error| <= 2e-8 rad): sqrt(1 - x) * P(x), the coefficients of
# the sensor model's (JAX) arccos as float32.
ACOS = tuple(np.float32(c) for c in ACOS_COEFFS)


# The same to |error| <= 6.7e-5 rad (A&S 4.4.45).
ACOS_SHORT = tuple(np.float32(c) for c in (1.5707288, -0.2121144, 0.0742610, -0.0187293))


def acos32(cos, one_minus_cos=None, coefs=ACOS):
    """arccos(clip(cos, 0, 1)) (float32); ``one_minus_cos`` (>= 0), if given, is 1 - cos formed separately so
    that small angles keep their precision."""
    c = np.clip(cos, 0.0, 1.0)
    root = np.subtract(np.float32(1.0), c) if one_minus_cos is None else one_minus_cos.copy()
    np.sqrt(root, out=root)
    p = c * coefs[-1]
    p += coefs[-2]
    for coef in coefs[-3::-1]:
        p *= c
        p += coef
    p *= root
    return p
