"""Registering a frame to the robot's own hand: where the camera was, from the hand's known shape.

Frame-to-model registration needs the object to show surface the model has already measured; when a
move turns the held object to show a side never seen (the point of a next best view), it has none. The
hand is always in view and its shape is known (the URDF's collision capsules and boxes, the planner's
occluder), so the camera can be registered to it instead, as the paper's articulated tracker (its ref.
[6]) corrected the arm's kinematic error from the depth images. With the hand placed in the object frame
from the grasp the robot believes, the answer is the object pose under that belief: the slip of the
grasp is left to frame-to-model registration of the object, which sees it whenever the views overlap.

Each measured sample q (camera frame) maps to x = T q in the occluder's frame; its residual is the hand's
signed distance sdf(x) and its normal the distance's gradient g (the model point is x - sdf g), so the
point-to-plane Gauss-Newton of ``solve`` applies unchanged. Inliers: |sdf| within the level's gate and
the measured normal within ``max_normal_angle`` of g. Frames: ``T_obj_cam`` maps OpenCV camera-frame
points to the frame the occluder is posed in (the object frame); metres, radians.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
from jax.typing import ArrayLike
from jaxtyping import Float

from nbvjax._checks import check_rigid, require
from nbvjax.geometry import Occluder
from nbvjax.sensor import DepthSensor
from nbvjax.tracking.config import Registration, TrackingConfig
from nbvjax.tracking.measure import Samples, sample_depth
from nbvjax.tracking.register import check_depth_frames, check_prior_sigma
from nbvjax.tracking.solve import Pairs, Prior, gauss_newton_level, summarize

__all__ = ["DEFAULT_HAND_TRACKING", "HAND_SAMPLES", "hand_pairs", "nearest_samples", "register_to_hand"]

DEFAULT_HAND_TRACKING = TrackingConfig(
    strides=(4, 4, 2),
    iterations=(15, 10, 10),
    max_distance=(0.04, 0.015, 0.006),
    min_inliers=60,
    min_inlier_fraction=0.0,
    min_condition=0.02,
)
"""The hand's options: the hand spans ~100 x 150 px at 0.7 m, so levels start at stride 4; gates of 4 cm,
1.5 cm and 6 mm (the arm's kinematic error is 1-4 cm); ``min_inlier_fraction`` 0 because most of the frame is not
the hand. Only the solver's fields are read (no model is ray-cast)."""


def hand_pairs(occluder: Occluder, samples: Samples, T: jaxlie.SE3, gate: float, config: TrackingConfig) -> Pairs:
    """Pairs of the measured samples with the hand at the estimate ``T`` (see the module docstring)."""
    R, t = T.rotation().as_matrix(), T.translation()
    x = R @ samples.points + t[:, None]  # (3, n) occluder frame
    sdf, grad = jax.vmap(jax.value_and_grad(occluder.signed_distance))(x.T)
    norm = jnp.linalg.norm(grad, axis=-1)
    usable = jnp.isfinite(sdf) & (norm > 1e-9)  # a primitive's gradient is undefined on its axis or centre
    g = jnp.where(usable[None], grad.T / jnp.where(usable, norm, 1.0), 0.0)  # (3, n)
    sdf = jnp.where(usable, sdf, jnp.inf)
    n_meas = R @ samples.normals
    agree = jnp.sum(n_meas * g, axis=0) >= jnp.cos(config.max_normal_angle)
    considered = samples.valid & (jnp.abs(sdf) <= gate)
    inlier = considered & agree
    x = jnp.where(inlier[None], x, 0.0)
    e = jnp.abs(sdf) / samples.sigma
    huber = jnp.where(e <= config.huber, 1.0, config.huber / jnp.maximum(e, 1e-30))
    weight = huber / samples.sigma**2 if config.variance_weighting else huber
    weight = jnp.where(inlier, weight, 0.0)
    return Pairs(x, g, jnp.where(inlier, sdf, 0.0), huber, weight, inlier, considered, samples.sigma**2)


HAND_SAMPLES = 2048
"""Per level, the solve keeps the valid samples nearest the hand at the start (by |sdf|), at most this
many: the hand covers a few per cent of the frame, so the rest would only be gated away each step."""


def nearest_samples(occluder: Occluder, samples: Samples, T: jaxlie.SE3, count: int) -> Samples:
    """The ``count`` valid samples nearest the hand at the estimate ``T`` (invalid ones fill up the rest)."""
    if samples.valid.shape[0] <= count:
        return samples
    x = T.rotation().as_matrix() @ samples.points + T.translation()[:, None]
    far = jnp.where(samples.valid, jnp.abs(occluder.signed_distance(x.T)), jnp.inf)
    _, keep = jax.lax.top_k(-far, count)
    return Samples(samples.points[:, keep], samples.normals[:, keep], samples.sigma[keep], samples.valid[keep])


def _align_to_hand(occluder, levels, T_start, config: TrackingConfig, prior_sigma) -> Registration:
    prior = None if prior_sigma is None else Prior(T_start, prior_sigma[0], prior_sigma[1])
    T, total, done = T_start, jnp.int32(0), jnp.bool_(False)
    for level, samples in enumerate(levels):
        gate = config.max_distance[level]
        samples = nearest_samples(occluder, samples, T, HAND_SAMPLES)
        levels = levels[:level] + (samples,) + levels[level + 1 :]
        T, k, done = gauss_newton_level(
            lambda T, s=samples, g=gate: hand_pairs(occluder, s, T, g, config),
            T,
            gate,
            config.iterations[level],
            config,
            prior,
        )
        total = total + k
    final = hand_pairs(occluder, levels[-1], T, config.max_distance[-1], config)
    return summarize(final, T, total, done, config, condition_decides=True)  # a hand seen edge-on fails


@eqx.filter_jit
def _register_to_hand_jit(occluders, depths, T_guesses, sensor, config, prior_sigmas):
    def one(occluder, depth, T, prior_sigma):
        levels = tuple(sample_depth(sensor, depth, s, config.normal_radius) for s in config.strides)
        return _align_to_hand(occluder, levels, T, config, prior_sigma)

    return jax.vmap(one)(occluders, depths, T_guesses, prior_sigmas)


def register_to_hand(
    occluders: Occluder,
    depths: Float[ArrayLike, "n h w"],
    T_obj_cam_guesses: Float[ArrayLike, "n 4 4"],
    sensor: DepthSensor,
    *,
    config: TrackingConfig = DEFAULT_HAND_TRACKING,
    prior_sigma=None,
) -> Registration:
    """Register N depth frames to the hand: the camera pose in the occluders' frame that puts the measured
    hand on the hand model.

    Args:
        occluders: the hand (and wrist) model of each frame with a leading axis of N, posed in the
            object frame from the joint readings and the believed grasp (``nbvjax.scan.model.posed_manipulator``).
        depths: (N, H, W) depth in metres matching ``sensor.intrinsics``.
        T_obj_cam_guesses: (N, 4, 4) the kinematic camera poses in that frame: the solve starts there.
        sensor: the depth sensor.
        config: the solver's options (``strides``, ``iterations``, ``max_distance``, gates and tolerances;
            the model-prediction fields are not read).
        prior_sigma: None, or (translation m, rotation rad) per axis, one pair or (N, 2): a Gaussian prior
            centred on each guess, as in ``register_frame``.

    Returns:
        A :class:`Registration` with a leading axis of N; ``converged`` needs a step below tolerance,
        ``min_inliers`` hand pixels and the conditioning ``min_condition`` (a hand hidden behind the
        object, or seen edge-on, fails).
    """
    require(isinstance(occluders, Occluder), f"occluders must be an Occluder, got {type(occluders).__name__}")
    depths = check_depth_frames(depths, sensor, config)
    n = depths.shape[0]
    T = check_rigid(T_obj_cam_guesses, "T_obj_cam_guesses", batch_ndim=1)
    require(
        T.wxyz_xyz.shape[0] == n, f"T_obj_cam_guesses must have one pose per frame ({n}), got {T.wxyz_xyz.shape[0]}"
    )
    lead = {leaf.shape[0] if leaf.ndim else None for leaf in jax.tree_util.tree_leaves(occluders)}
    require(lead == {n}, f"occluders must have a leading axis of {n} (one per frame), got {sorted(map(str, lead))}")
    prior = check_prior_sigma(prior_sigma, n)
    T = jaxlie.SE3(jnp.asarray(T.wxyz_xyz, jnp.float32))
    return _register_to_hand_jit(occluders, depths, T, sensor, config, prior)
