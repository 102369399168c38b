"""Aligning a fragment of the model (the surface one grasp's frames fused) to the rest of it.

Every frame of one grasp shares the object's unknown pose in the hand. Frame-to-model registration fixes
each frame's pose only in the directions that frame sees; after a re-grasp the first frames often see
nothing that fixes a direction (a can's side says nothing of its height), the arm's prior then carries the
slip's error into every frame of the grasp, and the grasp's surface lands millimetres from the rest of the
model (the potted meat can's second grasp, seed 0: 4.3 mm along its axis, session 28). One grasp's frames
together see the object from many sides, so their fused surface, aligned as a whole to the surface the
other grasps fused, fixes that shared error where no single frame could (fragment registration, as in
Choi, Zhou & Koltun 2015, with the grasp as the fragment).

:func:`align_to_volume` aligns points (the fragment's observed surface, object frame) to a reference
volume's observed signed distance: Gauss-Newton on the trilinear TSDF at the moved points, Huber weights,
a distance gate, and a Gaussian prior on the motion (the directions the data does not see stay where the
estimates put them). Only samples whose eight surrounding voxels are all observed (weight > 0, not
carved empty) count. The motion is ``exp(xi)`` applied on the left of the fragment's poses, in the object
frame, rotations about the points' centroid. Metres, radians.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
from jaxtyping import Array, Bool, Float

from nbvjax._checks import require
from nbvjax.march import field_at, to_soa
from nbvjax.volume import Volume

__all__ = [
    "FRAGMENT_GATE",
    "FRAGMENT_HUBER",
    "FRAGMENT_MIN_CONDITION",
    "FRAGMENT_MIN_INLIERS",
    "FRAGMENT_PRIOR_SIGMA",
    "FragmentAlignment",
    "align_to_volume",
]

FRAGMENT_HUBER = 1.0e-3  # m: the Huber threshold of the TSDF residual (about the sensor's sigma in hand)
FRAGMENT_GATE = 6.0e-3  # m: a sample farther than this from the reference surface is not paired
FRAGMENT_PRIOR_SIGMA = (0.01, np.radians(5.0))  # (m, rad): the motion's Gaussian prior
FRAGMENT_MIN_INLIERS = 500
FRAGMENT_MIN_CONDITION = 1e-3  # smallest / largest eigenvalue of the scaled data information


class FragmentAlignment(NamedTuple):
    """The motion ``T`` (4, 4; ``T @ T_obj_cam`` for each of the fragment's frames) that puts the fragment's
    points on the reference surface; ``residual`` the Huber-weighted RMS distance (m) of the inliers after
    it; ``inliers`` how many points were paired; ``condition`` the smallest over largest eigenvalue of the
    data's information (rotations scaled by the points' RMS radius; ~0: a direction the overlap does not
    see); ``converged``: the last step was small, enough inliers and a condition of at least
    ``FRAGMENT_MIN_CONDITION``. ``information`` (6, 6): the data's Gauss-Newton information of ``xi``
    (translation m, rotation rad about ``center``), the prior left out."""

    T: np.ndarray
    residual: float
    inliers: int
    condition: float
    converged: bool
    information: np.ndarray
    center: np.ndarray


def _observed(volume: Volume) -> Float[Array, "nx ny nz"]:
    return ((volume.weight > 0) & ~volume.empty).astype(jnp.float32)


def _sample(sdf_flat, seen_flat, shape, lower, voxel_size, q):
    """TSDF at object-frame ``q`` (3,) and whether all eight voxels around it are observed."""
    g = (q - lower) / voxel_size - 0.5  # voxel centres at integer grid coordinates
    inside = jnp.all((g >= 0) & (g <= jnp.asarray(shape, jnp.float32) - 1))
    g = jnp.clip(g, 0.0, jnp.asarray(shape, jnp.float32) - 1)[None]
    value = field_at(sdf_flat, shape, to_soa(g))[0]
    seen = field_at(seen_flat, shape, to_soa(g))[0]
    return value, inside & (seen > 1.0 - 1e-4)


@partial(jax.jit, static_argnames=("iterations",))
def _align(volume: Volume, points, valid, prior_information, huber, gate, iterations: int):
    shape = volume.shape
    sdf_flat, seen_flat = volume.sdf.reshape(-1), _observed(volume).reshape(-1)
    sample = partial(_sample, sdf_flat, seen_flat, shape, volume.lower, volume.voxel_size)
    value_grad = jax.vmap(jax.value_and_grad(lambda q: sample(q)[0]))
    seen_at = jax.vmap(lambda q: sample(q)[1])
    center = jnp.sum(points * valid[:, None], 0) / jnp.maximum(jnp.sum(valid), 1.0)

    def normal_equations(T):
        q = T.apply(points)
        r, g = value_grad(q)
        ok = (valid > 0.5) & seen_at(q) & (jnp.abs(r) < gate) & jnp.all(jnp.isfinite(g), axis=1)
        w = jnp.where(ok, jnp.minimum(1.0, huber / jnp.maximum(jnp.abs(r), 1e-12)), 0.0)
        J = jnp.concatenate([g, jnp.cross(q - center, g)], axis=1)  # d r / d (v, w) for q + v + w x (q - c)
        H = (J * w[:, None]).T @ J
        b = (J * w[:, None]).T @ r
        return H, b, r, w, ok, q

    def step(T, _):
        H, b, *_ = normal_equations(T)
        xi = -jnp.linalg.solve(H / huber**2 + prior_information, b / huber**2)
        move = jaxlie.SE3.from_rotation_and_translation(
            jaxlie.SO3.exp(xi[3:]), xi[:3] + center - jaxlie.SO3.exp(xi[3:]).apply(center)
        )
        return move @ T, jnp.linalg.norm(xi[:3]) + jnp.linalg.norm(xi[3:]) * 0.05

    T, sizes = jax.lax.scan(step, jaxlie.SE3.identity(), None, length=iterations)
    H, _, r, w, ok, q = normal_equations(T)
    rms = jnp.sqrt(jnp.sum(w * r**2) / jnp.maximum(jnp.sum(w), 1e-12))
    radius = jnp.sqrt(jnp.sum(ok * jnp.sum((q - center) ** 2, axis=1)) / jnp.maximum(jnp.sum(ok), 1.0))
    S = jnp.diag(jnp.concatenate([jnp.ones(3), jnp.full(3, 1.0 / jnp.maximum(radius, 1e-6))]))
    ev = jnp.linalg.eigvalsh(S @ H @ S)
    condition = ev[0] / jnp.maximum(ev[-1], 1e-30)
    return T.as_matrix(), rms, jnp.sum(ok), condition, sizes[-1], H / huber**2, center


def align_to_volume(
    reference: Volume,
    points: Float[np.ndarray, "n 3"] | np.ndarray,
    *,
    valid: Bool[np.ndarray, " n"] | None = None,
    prior_sigma=FRAGMENT_PRIOR_SIGMA,
    huber: float = FRAGMENT_HUBER,
    gate: float = FRAGMENT_GATE,
    iterations: int = 30,
    tolerance: float = 1e-5,
) -> FragmentAlignment:
    """Align ``points`` (N, 3, object frame, m; ``valid`` (N,) masks padding) to the observed surface of
    ``reference`` (module docstring). ``prior_sigma``: (translation m, rotation rad) of the motion's
    Gaussian prior; ``huber``, ``gate`` (m): the residual's Huber threshold and pairing gate; a final step
    under ``tolerance`` (m, with rotations at 5 cm) counts as converged. Raises ValueError for bad input."""
    require(isinstance(reference, Volume), f"reference must be a Volume, got {type(reference).__name__}")
    pts = np.asarray(points, np.float32)
    require(pts.ndim == 2 and pts.shape[1] == 3, f"points must be (N, 3), got {pts.shape}")
    require(len(pts) >= 1, "points must hold at least one point")
    ok = np.all(np.isfinite(pts), axis=1)
    if valid is not None:
        valid = np.asarray(valid, bool)
        require(valid.shape == ok.shape, f"valid must be ({len(pts)},), got {valid.shape}")
        ok &= valid
    sigma = np.asarray(prior_sigma, np.float64)
    require(sigma.shape == (2,) and np.all(sigma > 0), f"prior_sigma must be two positive numbers, got {sigma}")
    require(huber > 0 and gate > huber, f"need 0 < huber < gate, got huber={huber}, gate={gate}")
    prior = np.diag(np.repeat(1.0 / sigma**2, 3)).astype(np.float32)
    pts = np.where(ok[:, None], pts, 0.0).astype(np.float32)
    T, rms, inliers, condition, last, information, center = jax.device_get(
        _align(reference, jnp.asarray(pts), jnp.asarray(ok, jnp.float32), jnp.asarray(prior), huber, gate, iterations)
    )
    inliers, condition = int(inliers), float(condition)
    converged = bool(last < tolerance) and inliers >= FRAGMENT_MIN_INLIERS and condition >= FRAGMENT_MIN_CONDITION
    return FragmentAlignment(
        np.asarray(T, np.float64),
        float(rms),
        inliers,
        condition,
        converged,
        np.asarray(information),
        np.asarray(center),
    )
