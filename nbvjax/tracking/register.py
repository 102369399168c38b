"""The public registration calls: one frame, a batch of frames, and a wide basin of perturbed starts.

Each validates its inputs (ValueErrors naming the argument) before anything is traced, then runs jitted
programs on the device, with no host transfer between them: the model's maps ray-cast from the guess
(one program, shared by ``register_frame`` and ``register_wide``), then the measured samples per level
and the coarse-to-fine Gauss-Newton of ``solve`` (``register_frames`` does both in one program, every
frame's rays cast in one batch). Frames: ``T_obj_cam`` maps OpenCV camera-frame points to the object
frame (the volume's); depth in metres.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
from jax.typing import ArrayLike
from jaxtyping import Float

from nbvjax._checks import as_float_array, check_rigid, require
from nbvjax.geometry import Occluder
from nbvjax.march import SurfaceField
from nbvjax.sensor import DepthSensor
from nbvjax.tracking.config import DEFAULT_TRACKING, Registration, TrackingConfig
from nbvjax.tracking.measure import Samples, sample_depth
from nbvjax.tracking.model import ModelMaps, predict_model
from nbvjax.tracking.solve import Scene, align

__all__ = [
    "check_depth_frames",
    "check_prior_sigma",
    "perturbed_starts",
    "register_frame",
    "register_frames",
    "register_wide",
    "wide_support",
]

Pose = Float[ArrayLike, "4 4"] | jaxlie.SE3


# --- validation -------------------------------------------------------------------------------------
def _check_common(field, sensor, occluder, config) -> None:
    require(
        isinstance(field, SurfaceField),
        f"field must be a SurfaceField (raycast.surface_field), got {type(field).__name__}",
    )
    require(isinstance(sensor, DepthSensor), f"sensor must be a DepthSensor, got {type(sensor).__name__}")
    require(
        occluder is None or isinstance(occluder, Occluder),
        f"occluder must be an Occluder or None, got {type(occluder).__name__}",
    )
    require(isinstance(config, TrackingConfig), f"config must be a TrackingConfig, got {type(config).__name__}")
    intr = sensor.intrinsics
    for s in (config.model_stride, *config.strides):
        require(
            intr.height // s >= 1 and intr.width // s >= 1,
            f"stride {s} leaves no pixel of a {intr.width}x{intr.height} image",
        )


def _check_depth(depth, sensor: DepthSensor, name: str, batched: bool):
    h, w = sensor.intrinsics.height, sensor.intrinsics.width
    shape = (-1, h, w) if batched else (h, w)
    as_float_array(depth, name, shape)
    return jnp.asarray(depth, jnp.float32)


def check_depth_frames(depths, sensor, config) -> jnp.ndarray:
    """``depths`` (N >= 1, H, W) matching ``sensor``'s intrinsics as float32, after checking that ``sensor``
    is a DepthSensor and ``config`` a TrackingConfig (ValueError naming the argument otherwise)."""
    require(isinstance(sensor, DepthSensor), f"sensor must be a DepthSensor, got {type(sensor).__name__}")
    require(isinstance(config, TrackingConfig), f"config must be a TrackingConfig, got {type(config).__name__}")
    depths = _check_depth(depths, sensor, "depths", batched=True)
    require(depths.shape[0] >= 1, "depths must hold at least one frame")
    return depths


# --- jitted programs --------------------------------------------------------------------------------
def _levels(depth, sensor: DepthSensor, config: TrackingConfig) -> tuple[Samples, ...]:
    return tuple(sample_depth(sensor, depth, s, config.normal_radius) for s in config.strides)


def _scene(sf, maps: ModelMaps, sensor: DepthSensor, occluder) -> Scene:
    return Scene(sf, maps, sensor.intrinsics, occluder)


def _near(sensor: DepthSensor):
    """Where model rays start (m in front of the camera): half the nearest depth the sensor measures."""
    return 0.5 * sensor.min_range


_PREDICTION_FIELDS = (
    "model_stride",
    "march_step",
    "bisections",
    "normal_step",
    "max_incidence",
    "hole_fraction",
    "hand_margin",
)  # what predict_model reads


def _prediction_config(config: TrackingConfig) -> TrackingConfig:
    """``config`` with every option the model prediction does not read at its default, so that configs
    differing only in the solver's options share one compiled ray cast."""
    return TrackingConfig(**{name: getattr(config, name) for name in _PREDICTION_FIELDS})


def _predict(sf, T_guess, sensor, occluder, config):
    return _predict_jit(sf, T_guess, sensor, occluder, _prediction_config(config))


@eqx.filter_jit
def _predict_jit(sf, T_guess, sensor, occluder, config):
    return predict_model(sf, T_guess, sensor.intrinsics, occluder, config, _near(sensor))


@eqx.filter_jit
def _align_jit(sf, maps, depth, T_start, sensor, occluder, config, prior_sigma):
    return align(_scene(sf, maps, sensor, occluder), _levels(depth, sensor, config), T_start, config, prior_sigma)


@eqx.filter_jit
def _register_frames_jit(sf, depths, T_guesses, sensor, occluders, config, prior_sigmas):
    maps = predict_model(sf, T_guesses, sensor.intrinsics, occluders, config, _near(sensor))  # all rays at once

    def one(maps, depth, T, occluder, prior_sigma):
        return align(_scene(sf, maps, sensor, occluder), _levels(depth, sensor, config), T, config, prior_sigma)

    return jax.vmap(one)(maps, depths, T_guesses, occluders, prior_sigmas)


def check_prior_sigma(prior_sigma, n: int | None):
    """``prior_sigma`` as a float32 (2,) (``n`` None) or (n, 2) array of positive (m, rad), or None."""
    if prior_sigma is None:
        return None
    shape = (2,) if n is None else (n, 2)
    a = np.asarray(prior_sigma, np.float64)
    per_frame = "" if n is None else f" or one such pair per frame ({n}, 2)"
    require(
        a.shape in ((2,), shape), f"prior_sigma must be (translation m, rotation rad){per_frame}, got shape {a.shape}"
    )
    require(bool(np.all(np.isfinite(a) & (a > 0))), f"prior_sigma must be positive and finite, got {a.tolist()}")
    return jnp.asarray(np.broadcast_to(a, shape), jnp.float32)


@eqx.filter_jit
def _align_wide_jit(sf, maps, depth, T_starts, sensor, occluder, config, prior_sigma, T_guess):
    scene = _scene(sf, maps, sensor, occluder)
    levels = _levels(depth, sensor, config)
    results = jax.vmap(lambda T: align(scene, levels, T, config, prior_sigma, T_guess))(T_starts)
    support = wide_support(results, config)
    score = jnp.where(results.converged, support, -jnp.inf)
    fallback = jnp.where(jnp.isfinite(results.residual), support, -jnp.inf)
    best = jnp.where(jnp.any(results.converged), jnp.argmax(score), jnp.argmax(fallback))
    return jax.tree_util.tree_map(lambda a: a[best], results)


def wide_support(results: Registration, config: TrackingConfig):
    """How well each of a wide basin's results explains its frame (higher is better): the truncated
    quadratic (MSAC) score of the finest level, sum over inliers of 1 - (r / g)^2 with g its distance
    gate, from the inliers' count and robust RMS residual. Unlike the residual alone it does not prefer a
    pose that fits a few samples well and leaves the rest of the frame unexplained (a face slid along
    itself, or a wrong face)."""
    gate = config.max_distance[-1]
    rms = jnp.where(jnp.isfinite(results.residual), results.residual, gate)
    return results.inliers * jnp.maximum(1.0 - (rms / gate) ** 2, 0.0)


# --- public API -------------------------------------------------------------------------------------
def register_frame(
    field: SurfaceField,
    depth: Float[ArrayLike, "h w"],
    T_obj_cam_guess: Pose,
    sensor: DepthSensor,
    occluder: Occluder | None = None,
    *,
    config: TrackingConfig = DEFAULT_TRACKING,
    prior_sigma=None,
) -> Registration:
    """Register one depth frame to the model (frame-to-model projective point-to-plane ICP).

    Args:
        field: the model, ``nbvjax.raycast.surface_field(volume)`` (object frame).
        depth: (H, W) z-depth in metres matching ``sensor.intrinsics``; 0, NaN, inf and out-of-range
            pixels are invalid.
        T_obj_cam_guess: the predicted camera pose in the object frame (4, 4) or ``jaxlie.SE3``: the
            model is ray-cast from it and the solve starts there.
        sensor: the depth sensor (intrinsics, range limits, axial noise for the weights).
        occluder: the hand (and arm) in the object frame, or None; its pixels are excluded.
        config: the tracker's options (static under jit: one compilation per config).
        prior_sigma: None, or (translation m, rotation rad): standard deviations of a Gaussian prior
            centred on the guess (the motion of the inliers' centroid and the rotation, per axis), as a
            robot's kinematics give it. The estimate is then the maximum a posteriori pose: what the
            data cannot see keeps the guess, and conditioning no longer decides ``converged``.

    Returns:
        A :class:`Registration` with ``T_obj_cam`` (4, 4) float32; check ``converged`` before fusing.
    """
    _check_common(field, sensor, occluder, config)
    depth = _check_depth(depth, sensor, "depth", batched=False)
    T = _f32(check_rigid(T_obj_cam_guess, "T_obj_cam_guess", batch_ndim=0))
    prior = check_prior_sigma(prior_sigma, None)
    maps = _predict(field, T, sensor, occluder, config)
    return _align_jit(field, maps, depth, T, sensor, occluder, config, prior)


def register_frames(
    field: SurfaceField,
    depths: Float[ArrayLike, "n h w"],
    T_obj_cam_guesses: Float[ArrayLike, "n 4 4"] | jaxlie.SE3,
    sensor: DepthSensor,
    occluders: Occluder | None = None,
    *,
    config: TrackingConfig = DEFAULT_TRACKING,
    prior_sigma=None,
) -> Registration:
    """Register N frames at once, each from its own guess, all against the same model; ``occluders``
    has a leading axis of N (one per frame), as ``nbvjax.volume.integrate_frames`` takes it;
    ``prior_sigma`` as in :func:`register_frame`, one pair for all frames or (N, 2). Returns a
    :class:`Registration` with a leading axis of N."""
    _check_common(field, sensor, occluders, config)
    depths = _check_depth(depths, sensor, "depths", batched=True)
    n = depths.shape[0]
    require(n >= 1, "depths must hold at least one frame")
    T = check_rigid(T_obj_cam_guesses, "T_obj_cam_guesses", batch_ndim=1)
    require(
        T.wxyz_xyz.shape[0] == n, f"T_obj_cam_guesses must have one pose per frame ({n}), got {T.wxyz_xyz.shape[0]}"
    )
    if occluders is not None:
        lead = {leaf.shape[0] if leaf.ndim else None for leaf in jax.tree_util.tree_leaves(occluders)}
        require(lead == {n}, f"occluders must have a leading axis of {n} (one per frame), got {sorted(map(str, lead))}")
    prior = check_prior_sigma(prior_sigma, n)
    return _register_frames_jit(field, depths, _f32(T), sensor, occluders, config, prior)


def perturbed_starts(
    T_obj_cam: jaxlie.SE3,
    center: Float[ArrayLike, 3],
    n_starts: int,
    translation_spread: float,
    rotation_spread: float,
    seed: int,
) -> jaxlie.SE3:
    """``n_starts`` poses around ``T_obj_cam`` (the first is ``T_obj_cam`` itself): each moves the object
    frame by a rotation of angle uniform in [0, rotation_spread] (rad) about a uniform random axis
    through ``center`` (object frame, m) and a translation uniform in the ball of radius
    ``translation_spread`` (m). Deterministic in ``seed``."""
    rng = np.random.default_rng(seed)
    m = n_starts - 1
    axes = rng.standard_normal((m, 3))
    axes /= np.maximum(np.linalg.norm(axes, axis=1, keepdims=True), 1e-12)
    angles = rotation_spread * rng.uniform(0.0, 1.0, (m, 1))
    dirs = rng.standard_normal((m, 3))
    dirs /= np.maximum(np.linalg.norm(dirs, axis=1, keepdims=True), 1e-12)
    radii = translation_spread * np.cbrt(rng.uniform(0.0, 1.0, (m, 1)))
    omega = np.concatenate([np.zeros((1, 3)), axes * angles]).astype(np.float32)
    shift = np.concatenate([np.zeros((1, 3)), dirs * radii]).astype(np.float32)
    R = jaxlie.SO3.exp(jnp.asarray(omega))
    c = jnp.asarray(center, jnp.float32)
    delta = jaxlie.SE3.from_rotation_and_translation(R, c + jnp.asarray(shift) - R @ c)
    return delta @ T_obj_cam


def register_wide(
    field: SurfaceField,
    depth: Float[ArrayLike, "h w"],
    T_obj_cam_guess: Pose,
    sensor: DepthSensor,
    occluder: Occluder | None = None,
    *,
    config: TrackingConfig = DEFAULT_TRACKING,
    n_starts: int = 16,
    translation_spread: float = 0.01,
    rotation_spread: float = math.radians(5.0),
    seed: int = 0,
    prior_sigma=None,
) -> Registration:
    """Register one frame with a wide basin: ``n_starts`` perturbed starts (``perturbed_starts`` about
    the model's centre, the guess among them) are solved in one batch against the model's maps cast
    from the guess, and the converged one that best explains the frame (``wide_support``: most inliers,
    discounted by their residuals) is returned (if none converged, the best supported, with
    ``converged=False``). For the first frames after a grasp, when the
    object may sit in the hand ~1 cm / a few degrees away from where it was put down.

    ``prior_sigma``: None, or (translation m, rotation rad) of a Gaussian prior centred on the guess (not
    on each start), as the robot's kinematics and the grasp's spread give it: every start then solves
    for the maximum a posteriori pose, and a direction the frame cannot see (a box face seen square on)
    keeps the guess instead of failing the conditioning test, so such a frame can still pick its basin
    (as in :func:`register_frame`)."""
    _check_common(field, sensor, occluder, config)
    depth = _check_depth(depth, sensor, "depth", batched=False)
    T = _f32(check_rigid(T_obj_cam_guess, "T_obj_cam_guess", batch_ndim=0))
    require(
        isinstance(n_starts, (int, np.integer)) and not isinstance(n_starts, bool) and n_starts >= 1,
        f"n_starts must be an integer >= 1, got {n_starts!r}",
    )
    for name, value in (("translation_spread", translation_spread), ("rotation_spread", rotation_spread)):
        require(np.isfinite(value) and value >= 0, f"{name} must be finite and >= 0, got {value}")
    require(isinstance(seed, (int, np.integer)), f"seed must be an integer, got {seed!r}")
    prior = check_prior_sigma(prior_sigma, None)
    center = np.asarray(field.center, np.float32)
    starts = perturbed_starts(T, center, int(n_starts), float(translation_spread), float(rotation_spread), int(seed))
    maps = _predict(field, T, sensor, occluder, config)  # shared with register_frame
    return _align_wide_jit(field, maps, depth, starts, sensor, occluder, config, prior, T)


def _f32(T: jaxlie.SE3) -> jaxlie.SE3:
    return jaxlie.SE3(jnp.asarray(T.wxyz_xyz, jnp.float32))
