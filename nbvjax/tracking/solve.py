"""Point-to-plane Gauss-Newton with projective data association, robust weights and gates.

For the current estimate T = T_obj_cam each measured sample q (camera frame) becomes x = T q (object
frame); x is projected into the camera of the model maps and paired with the model point p and outward
normal n there (``model.lookup``). Residual r = n . (x - p). A pair is an inlier when it is within the
level's distance gate g (|r| <= g and |x - p| <= 3 g with ``plane_gate``, else |x - p| <= g), the
measured normal (rotated by T) is within ``max_normal_angle`` of n, x lies in the model's bounding
sphere grown by g, and x is clear of the hand. Weight = Huber(r / sigma) (/ sigma^2 with variance
weighting), sigma the sensor's axial sigma at the measured depth.

The step is a rigid motion of the object-frame points about the inliers' weighted centroid c:
x -> R(w) (x - c) + c + v, linearised as x + v + w x (x - c), so J = [n, (x - c) x n]. The rotation
columns are divided by the inliers' RMS radius L about c, which makes the 6x6 normal matrix unitless:
its smallest/largest eigenvalue ratio (``Registration.condition``) is ~0 when some motion leaves every
residual unchanged (in-plane slides and spins of a plane, rotations of a sphere), whatever the scene's
size. The step solves the damped (Levenberg) normal equations, is shortened so that it moves the inliers
by at most g (the pairs hold only that far), and is applied as T <- Delta T with Delta in SE(3).

An optional Gaussian prior (``Prior``: the start pose as its mean, standard deviations for the motion of
the centroid c and for the rotation) adds its precision to the normal matrix and its pull to the right-hand
side, so that the estimate is the maximum a posteriori pose: directions the data cannot see (the in-plane
slides of a face seen alone) keep the prior instead of drifting. The data term is on the scale of
1/sigma^2 (with variance weighting; else the prior is scaled by the inliers' mean sigma^2 to match).

Frames: object frame for x, p, n, c; OpenCV camera frame for q. Units: metres, radians.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import jaxlie
from jaxtyping import Array, Bool, Float

from nbvjax.camera import Intrinsics
from nbvjax.geometry import Occluder
from nbvjax.march import SurfaceField
from nbvjax.tracking.config import Registration, TrackingConfig
from nbvjax.tracking.measure import Samples
from nbvjax.tracking.model import ModelMaps, lookup

__all__ = [
    "Pairs",
    "Prior",
    "align",
    "condition_number",
    "data_information",
    "gauss_newton_level",
    "pairs",
    "step",
    "summarize",
]


class Pairs(NamedTuple):
    """Per measured sample at one estimate: its object-frame point and the model normal it is paired
    with ((3, n) x/y/z rows), the point-to-plane residual (m), the Huber weight, the total weight (0
    unless an inlier), and whether it is an inlier and whether it was considered (valid, clear of the
    hand, near the model)."""

    x: Float[Array, "3 n"]
    normal: Float[Array, "3 n"]
    residual: Float[Array, " n"]
    huber: Float[Array, " n"]
    weight: Float[Array, " n"]
    inlier: Bool[Array, " n"]
    considered: Bool[Array, " n"]
    variance: Float[Array, " n"]


class Prior(NamedTuple):
    """A Gaussian prior on the estimate: the object-frame motion from ``T_mean`` moves the inliers' centroid
    by a translation of standard deviation ``translation_sigma`` (m, per axis) and turns it by a rotation
    of standard deviation ``rotation_sigma`` (rad, per axis)."""

    T_mean: jaxlie.SE3
    translation_sigma: Float[Array, ""]
    rotation_sigma: Float[Array, ""]


class Scene(NamedTuple):
    """What a level pairs against: the surface field (its bounding sphere), the model maps with their
    intrinsics, and the hand occluder in the object frame (or None)."""

    sf: SurfaceField
    maps: ModelMaps
    intrinsics: Intrinsics
    occluder: Occluder | None


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _rotate(R, v):
    return tuple(R[r, 0] * v[0] + R[r, 1] * v[1] + R[r, 2] * v[2] for r in range(3))


def pairs(scene: Scene, samples: Samples, T: jaxlie.SE3, gate: float, config: TrackingConfig) -> Pairs:
    """Associate, gate and weight the samples at the estimate ``T`` (object from camera)."""
    R, t = T.rotation().as_matrix(), T.translation()
    x = tuple(c + t[r] for r, c in enumerate(_rotate(R, samples.points)))
    n_meas = _rotate(R, samples.normals)
    p, n, has_model = lookup(scene.maps, scene.intrinsics, x)
    centre, radius = scene.sf.center, scene.sf.radius + gate
    considered = samples.valid & (sum((x[c] - centre[c]) ** 2 for c in range(3)) <= radius * radius)
    if scene.occluder is not None:
        considered = considered & (scene.occluder.signed_distance(jnp.stack(x, axis=-1)) >= config.hand_margin)
    d = tuple(x[c] - p[c] for c in range(3))
    r = _dot(n, d)
    if config.plane_gate:
        close = (jnp.abs(r) <= gate) & (_dot(d, d) <= 9.0 * gate * gate)
    else:
        close = _dot(d, d) <= gate * gate
    agree = _dot(n_meas, n) >= jnp.cos(config.max_normal_angle)
    inlier = considered & has_model & close & agree
    e = jnp.abs(r) / samples.sigma
    huber = jnp.where(e <= config.huber, 1.0, config.huber / jnp.maximum(e, 1e-30))
    weight = huber / samples.sigma**2 if config.variance_weighting else huber
    weight = jnp.where(inlier, weight, 0.0)
    return Pairs(
        jnp.stack(x), jnp.stack(n), jnp.where(inlier, r, 0.0), huber, weight, inlier, considered, samples.sigma**2
    )


def normal_equations(pr: Pairs):
    """The scaled normal matrix A (6x6), right-hand side b, centroid c and length scale L of the pairs."""
    w = pr.weight
    sw = jnp.maximum(jnp.sum(w), 1e-30)
    c = jnp.sum(w * pr.x, axis=1) / sw
    y = tuple(pr.x[a] - c[a] for a in range(3))
    n = tuple(pr.normal[a] for a in range(3))
    L = jnp.sqrt(jnp.sum(w * _dot(y, y)) / sw)
    L = jnp.where(L > 1e-9, L, 1.0)
    inv_L = 1.0 / L
    cross = (y[1] * n[2] - y[2] * n[1], y[2] * n[0] - y[0] * n[2], y[0] * n[1] - y[1] * n[0])
    J = jnp.stack([*n, *(k * inv_L for k in cross)])  # (6, n)
    Jw = J * w
    return Jw @ J.T, -(Jw @ pr.residual), c, L


def prior_terms(pr: Pairs, T: jaxlie.SE3, prior: Prior, c, L, config: TrackingConfig):
    """The prior's precision P (6x6 diagonal) and pull -P xi in the scaled coordinates of
    ``normal_equations`` (translation of the centroid ``c``, rotation times ``L``), at the estimate ``T``."""
    D = T @ prior.T_mean.inverse()  # the object-frame motion from the prior's mean
    R = D.rotation()
    xi = jnp.concatenate([R @ c + D.translation() - c, L * R.log()])
    if config.variance_weighting:
        scale = 1.0
    else:  # the data term is sum(huber r^2): bring the prior to the same scale (multiply by sigma^2)
        scale = jnp.sum(jnp.where(pr.inlier, pr.variance, 0.0)) / jnp.maximum(jnp.sum(pr.inlier), 1)
    p_t = scale / prior.translation_sigma**2
    p_r = scale / (prior.rotation_sigma * L) ** 2
    P = jnp.diag(jnp.stack([p_t, p_t, p_t, p_r, p_r, p_r]))
    return P, -(P @ xi)


def step(pr: Pairs, gate: float, config: TrackingConfig, T: jaxlie.SE3 | None = None, prior: Prior | None = None):
    """The damped Gauss-Newton increment as an SE(3) motion of the object frame, and its translation (m)
    and rotation (rad) sizes. The pairs hold only within the distance gate, so a step that would move
    the inliers farther than ``gate`` (at their RMS radius) is shortened to that length. With a ``prior``
    (and the current estimate ``T``) the increment is the maximum a posteriori one."""
    A, b, c, L = normal_equations(pr)
    if prior is not None:
        assert T is not None, "step: a prior needs the current estimate T"
        P, pull = prior_terms(pr, T, prior, c, L, config)
        A, b = A + P, b + pull
    lam = config.damping * jnp.max(jnp.diag(A)) + 1e-30
    xi = jnp.linalg.solve(A + lam * jnp.eye(6, dtype=A.dtype), b)
    xi = jnp.where(jnp.all(jnp.isfinite(xi)), xi, 0.0)
    reach = jnp.maximum(
        jnp.linalg.norm(xi[:3]), jnp.linalg.norm(xi[3:])
    )  # m: the scaled rotation moves points by L |w|
    xi = xi * jnp.minimum(1.0, gate / jnp.maximum(reach, 1e-30))
    v, w = xi[:3], xi[3:] / L
    R = jaxlie.SO3.exp(w)
    delta = jaxlie.SE3.from_rotation_and_translation(R, c + v - R @ c)
    return delta, jnp.linalg.norm(v), jnp.linalg.norm(w)


def _level(scene: Scene, samples: Samples, T: jaxlie.SE3, level: int, config: TrackingConfig, prior: Prior | None):
    """Run one level's Gauss-Newton loop; returns the estimate, steps taken and whether it converged."""
    gate = config.max_distance[level]
    return gauss_newton_level(
        lambda T: pairs(scene, samples, T, gate, config), T, gate, config.iterations[level], config, prior
    )


def gauss_newton_level(associate, T: jaxlie.SE3, gate: float, iterations: int, config: TrackingConfig, prior):
    """At most ``iterations`` damped Gauss-Newton steps from ``T``, the pairs at each estimate given by
    ``associate(T) -> Pairs``, stopping once a step is below tolerance; returns (estimate, steps, whether
    the last step was below tolerance)."""

    def cond(state):
        _, k, done = state
        return (k < iterations) & ~done

    def body(state):
        T, k, _ = state
        delta, dt, dr = step(associate(T), gate, config, T, prior)
        done = (dt < config.translation_tol) & (dr < config.rotation_tol)
        return delta @ T, k + 1, done

    return jax.lax.while_loop(cond, body, (T, jnp.int32(0), jnp.bool_(False)))


def condition_number(A):
    """Smallest / largest eigenvalue of the symmetric 6x6 ``A`` (0 when it vanishes)."""
    eig = jnp.linalg.eigvalsh(A)
    return jnp.where(eig[-1] > 0, jnp.maximum(eig[0], 0.0) / jnp.where(eig[-1] > 0, eig[-1], 1.0), 0.0)


def align(
    scene: Scene,
    levels: tuple[Samples, ...],
    T_start: jaxlie.SE3,
    config: TrackingConfig,
    prior_sigma: Float[Array, " 2"] | None = None,
    T_prior: jaxlie.SE3 | None = None,
) -> Registration:
    """Coarse-to-fine registration of measured samples (one ``Samples`` per level) from ``T_start``,
    with the statistics of the returned pose (jit-side; one frame, one start). ``prior_sigma`` (m, rad):
    a Gaussian prior centred on ``T_prior`` (default ``T_start``; ``Prior``); the conditioning then does
    not decide convergence, since what the data cannot see keeps the prior."""
    mean = T_start if T_prior is None else T_prior
    prior = None if prior_sigma is None else Prior(mean, prior_sigma[0], prior_sigma[1])
    T, total, done = T_start, jnp.int32(0), jnp.bool_(False)
    for level, samples in enumerate(levels):
        T, k, done = _level(scene, samples, T, level, config, prior)
        total = total + k
    final = pairs(scene, levels[-1], T, config.max_distance[-1], config)
    return summarize(final, T, total, done, config, condition_decides=prior is None)


def summarize(
    final: Pairs, T: jaxlie.SE3, iterations, done, config: TrackingConfig, *, condition_decides: bool
) -> Registration:
    """The :class:`Registration` of the estimate ``T`` from its pairs ``final`` at the finest level:
    converged when the last step was below tolerance (``done``), with enough inliers (``min_inliers``,
    ``min_inlier_fraction``) and, if ``condition_decides``, the conditioning ``min_condition``."""
    inliers = jnp.sum(final.inlier, dtype=jnp.int32)
    considered = jnp.sum(final.considered, dtype=jnp.int32)
    hw = jnp.where(final.inlier, final.huber, 0.0)
    residual = jnp.sqrt(jnp.sum(hw * final.residual**2) / jnp.maximum(jnp.sum(hw), 1e-30))
    fraction = inliers / jnp.maximum(considered, 1)
    condition = condition_number(normal_equations(final)[0])
    converged = (
        done
        & ((condition >= config.min_condition) | (not condition_decides))
        & (fraction >= config.min_inlier_fraction)
        & (inliers >= config.min_inliers)
        & (inliers > 0)
    )
    return Registration(
        T_obj_cam=T.as_matrix(),
        residual=jnp.where(inliers > 0, residual, jnp.inf),
        inlier_fraction=fraction.astype(jnp.float32),
        inliers=inliers,
        condition=condition,
        iterations=iterations,
        converged=converged,
        information=data_information(final),
    )


def data_information(pr: Pairs) -> Float[Array, "6 6"]:
    """The pairs' information (6, 6) for the motion ``exp(xi) @ T`` of the object frame, xi = (translation m,
    rotation rad) about the object frame's origin: sum over inliers of huber / variance * g g^T with
    g = (n, x x n), the point-to-plane residual's gradient at the object point x with model normal n."""
    w = jnp.where(pr.inlier, pr.huber / pr.variance, 0.0)
    n = pr.normal
    x_cross_n = jnp.stack(
        [pr.x[1] * n[2] - pr.x[2] * n[1], pr.x[2] * n[0] - pr.x[0] * n[2], pr.x[0] * n[1] - pr.x[1] * n[0]]
    )
    g = jnp.concatenate([n, x_cross_n])  # (6, n)
    return (g * w) @ g.T
