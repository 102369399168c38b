"""Candidate views (Alg. 1, lines 5-10): directions on the sphere, the t_theta filter, rolls and ranges.

A *viewing direction* is the camera's optical axis (camera +z) in the object frame, pointing from the
camera towards the object centre; the camera sits at ``center - range * direction`` (Alg. 1, line 9).
Angles in radians, ranges in metres.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import jaxlie
import numpy as np
from jaxtyping import Array, Bool, Float

from nbvjax._checks import as_float_array, require
from nbvjax.camera import look_at

__all__ = [
    "DEFAULT_RANGE",
    "DEFAULT_RANGES",
    "EYE_IN_HAND_MIN_ELEVATION",
    "EYE_IN_HAND_RANGES",
    "T_THETA",
    "above_table_view_directions",
    "angular_filter",
    "candidate_poses",
    "fibonacci_directions",
    "fibonacci_lattice",
    "rolls",
    "viewing_directions",
]

T_THETA = math.radians(10.0)  # the paper's angular threshold to used views
DEFAULT_RANGE = 0.7  # m
DEFAULT_RANGES = (0.7, 0.8, 0.9, 0.6, 1.0)  # m: 0.7 first, then fallbacks used when IK fails at 0.7
EYE_IN_HAND_MIN_ELEVATION = math.radians(15.0)
"""rad: the lowest a camera on the arm looks at an object standing on the table from (its elevation above the
table's plane, seen from the object): lower views graze the table and put the arm's wrist on it."""
EYE_IN_HAND_RANGES = (0.6, 0.7, 0.55)
"""m: an eye-in-hand scan's camera ranges, in the planner's order of preference (the first with a reachable
roll is used): nearer than the in-hand 0.7 m, so that the arm reaches round to the object's far side,
and above the sensor's 0.5 m minimum range."""


def fibonacci_lattice(n: int, z_max: float = 1.0, *, start: str = "north") -> np.ndarray:
    """``n`` near-uniform unit vectors (float64, (n, 3)) on a Fibonacci (golden-angle spiral) lattice over
    the part of the unit sphere with z <= ``z_max`` (in (-1, 1]; 1: the whole sphere), equal areas per point.

    Point k (i = k + 1/2) lies at height z_i, spaced evenly in z over [-1, z_max], and turns by the golden
    angle pi (3 - sqrt 5) about the z axis from the one before. ``start`` picks the orientation:

    * ``"north"``: from the top (z = z_max) down to z = -1; azimuth pi (1 + sqrt 5) i (= -golden angle i
      modulo 2 pi), computed through the polar angle arccos(z_i). The view lattice
      (:func:`fibonacci_directions`).
    * ``"south"``: from z = -1 up to z_max; azimuth golden angle i, the radius sqrt(1 - z_i^2) computed
      directly. The grasp planner's approach lattice (``nbvjax.grasps``).

    For the same ``n`` and ``z_max`` = 1 the two are mirror images of each other (a half turn about the x
    axis: (x, y, z) -> (x, -y, -z)) up to rounding: each keeps its own arithmetic so that the directions
    it has always returned stay the same bit for bit (the north form through cos(arccos z) differs from
    the direct z in the last bit for about 0.1 % of the points).
    """
    require(isinstance(n, (int, np.integer)) and n >= 0, f"n must be a non-negative int, got {n!r}")
    require(-1.0 < z_max <= 1.0, f"z_max must be in (-1, 1], got {z_max}")
    require(start in ("north", "south"), f"start must be 'north' or 'south', got {start!r}")
    i = np.arange(n, dtype=np.float64) + 0.5
    if start == "north":
        polar = np.arccos(z_max - (z_max + 1.0) * i / max(n, 1))
        azimuth = np.pi * (1.0 + 5.0**0.5) * i
        z, r = np.cos(polar), np.sin(polar)
    else:
        z = -1.0 + (z_max + 1.0) * i / max(n, 1)
        azimuth = i * math.pi * (3.0 - math.sqrt(5.0))
        r = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    return np.stack([r * np.cos(azimuth), r * np.sin(azimuth), z], axis=-1).reshape(n, 3)


def above_table_view_directions(n: int, min_elevation: float = EYE_IN_HAND_MIN_ELEVATION) -> np.ndarray:
    """``n`` near-uniform viewing directions (float64, (n, 3), object frame z up: the optical axis, from the
    camera towards the object) of cameras at least ``min_elevation`` (rad) above the table's plane: the
    :func:`fibonacci_lattice` over z <= -sin(min_elevation), the eye-in-hand scan's candidates."""
    require(0.0 <= min_elevation < math.pi / 2, f"min_elevation must be in [0, pi/2) rad, got {min_elevation}")
    return fibonacci_lattice(n, -math.sin(min_elevation))


def fibonacci_directions(n: int) -> Float[Array, "n 3"]:
    """``n`` near-uniform unit vectors on the whole sphere, float32: :func:`fibonacci_lattice` (``"north"``)."""
    return jnp.asarray(fibonacci_lattice(n), jnp.float32)


def viewing_directions(T_obj_cams) -> Float[Array, "n 3"]:
    """Optical axes (camera +z in the object frame) of camera poses ((N, 4, 4) or a batched SE3)."""
    if isinstance(T_obj_cams, jaxlie.SE3):
        R = T_obj_cams.rotation().as_matrix()
    else:
        R = jnp.asarray(as_float_array(T_obj_cams, "T_obj_cams", (-1, 4, 4)))[:, :3, :3]
    return R.reshape(-1, 3, 3)[:, :, 2]


def angular_filter(directions, used_directions, t_theta: float = T_THETA) -> Bool[Array, " n"]:
    """True for each direction at least ``t_theta`` from every used viewing direction (Alg. 1, line 5).

    ``used_directions`` (M, 3) may be empty (everything passes); neither needs unit length; zero or
    non-finite used directions are ignored. Computed on the host (float32 NumPy): M grows by one with
    every view, and as eager JAX every operation compiled anew for each M.
    """
    d = np.asarray(as_float_array(directions, "directions", (-1, 3)), np.float32)
    u = np.asarray(as_float_array(used_directions, "used_directions", (-1, 3)), np.float32)
    require(np.isfinite(t_theta) and 0 <= t_theta <= math.pi, f"t_theta must be an angle in [0, pi], got {t_theta}")
    if u.shape[0] == 0:
        return jnp.ones(d.shape[0], bool)
    dn = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), np.float32(1e-12))
    un_len = np.linalg.norm(u, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore"):
        ok = np.all(np.isfinite(u), axis=-1) & (un_len[:, 0] > 0)
        un = np.where(ok[:, None], u / np.where(un_len > 0, un_len, np.float32(1.0)), np.float32(0.0))
    cos = np.clip(dn @ un.T, -1.0, 1.0)  # (N, M)
    return jnp.asarray(np.all(~ok[None, :] | (cos <= math.cos(t_theta) + 1e-7), axis=-1))


def rolls(n: int) -> Float[Array, " n"]:
    """``n`` evenly spaced rolls about the optical axis in [0, 2 pi)."""
    require(isinstance(n, (int, np.integer)) and n >= 1, f"n must be a positive int, got {n!r}")
    return jnp.arange(n, dtype=jnp.float32) * (2.0 * math.pi / n)


def candidate_poses(directions, roll_values, ranges, center) -> jaxlie.SE3:
    """Camera poses T_obj_cam for every (direction, roll, range): batch shape (D, R, G).

    The camera looks along each direction at ``center`` (object frame) from each range.
    """
    d = jnp.asarray(as_float_array(directions, "directions", (-1, 3)), jnp.float32)
    r = jnp.asarray(roll_values, jnp.float32).reshape(-1)
    g = jnp.asarray(ranges, jnp.float32).reshape(-1)
    D, R, G = d.shape[0], r.shape[0], g.shape[0]
    dd = jnp.broadcast_to(d[:, None, None, :], (D, R, G, 3))
    rr = jnp.broadcast_to(r[None, :, None], (D, R, G))
    gg = jnp.broadcast_to(g[None, None, :], (D, R, G))
    return look_at(dd, rr, gg, target=jnp.asarray(center, jnp.float32))
