"""Registering a frame to the robot itself: the estimated joints' angles from the depth image.

The paper's tracker (its ref. [6]) corrected the WAM's kinematic error by fitting the arm's model to the
depth images. Here the robot's links that the camera can see (``visible_links``: the URDF's collision
capsules and boxes of every link that the camera's own joints do not move) are posed by forward kinematics at

    q = q0 + S delta,

``delta`` (J,) the corrections of the estimated joints (``S`` puts them into q), and the camera is posed at
the same q (its pan-tilt joints are among them when it sits on the robot). Each measured sample p (OpenCV
camera frame) maps to x = T_world_cam(q) p and its residual is the links' signed distance sdf_q(x) (m); the
Jacobian in ``delta`` comes from forward-mode differentiation through the kinematics. The solve is damped
Gauss-Newton, coarse to fine (``TrackingConfig.strides``, ``iterations``, ``max_distance``), with a
Gaussian prior delta ~ N(0, diag(prior_sigma^2)) (what the frame cannot see keeps the guess), Huber weights
in units of the sensor's axial sigma and variance weighting. A sample is an inlier when |sdf| is within the
level's gate and its measured normal within ``max_normal_angle`` of the sdf's gradient; each level keeps the
``ROBOT_SAMPLES`` valid samples nearest the links at its start. A step is shortened so that no inlier's
residual changes by more than the gate (the pairs hold only that far).

A held object touches the fingers and faces the palm, so its pixels would pull the links onto it. Given the
object's model (``object_field``, a ``SurfaceField`` of its volume) and each frame's guessed ``T_obj_cam``,
samples where the model's combined field is below ``EMPTY_LEVEL`` (near or inside the observed surface, or
unknown space, which may hold the object's unseen side) are not used: only space the volume knows to be empty
(the hand's own volume is marked so by fusion) or that lies outside it counts.

The answer's covariance is the inverse of the final normal matrix (data and prior), scaled up by the
inliers' reduced chi-square when it exceeds 1, and by ``COVARIANCE_INFLATION``. Frames: world = the URDF
root; metres, radians.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
from jax.typing import ArrayLike
from jaxtyping import Array, Bool, Float, Int

from nbvjax._checks import check_rigid, require
from nbvjax.geometry.manipulator import manipulator_occluder
from nbvjax.kinematics import Robot
from nbvjax.kinematics.fk import check_q, fk_se3
from nbvjax.march import SurfaceField
from nbvjax.raycast import sample_field
from nbvjax.sensor import DepthSensor
from nbvjax.tracking.config import TrackingConfig
from nbvjax.tracking.hand import nearest_samples
from nbvjax.tracking.measure import Samples, sample_depth
from nbvjax.tracking.register import check_depth_frames

__all__ = [
    "COVARIANCE_INFLATION",
    "DEFAULT_ARM_TRACKING",
    "EMPTY_LEVEL",
    "ROBOT_SAMPLES",
    "ArmRegistration",
    "register_arm",
    "visible_links",
]

DEFAULT_ARM_TRACKING = TrackingConfig(
    strides=(8, 4, 2),
    iterations=(10, 8, 8),
    max_distance=(0.05, 0.015, 0.006),
    min_inliers=300,
    min_inlier_fraction=0.0,
    translation_tol=1e-4,
)
"""The robot's options: gates of 5 cm, 1.5 cm and 6 mm (an uncalibrated WAM is 1-4 cm off at the hand);
a step counts as converged when no inlier's residual changes by more than ``translation_tol`` (m). Only the
solver's fields are read (no model is ray-cast)."""

COVARIANCE_INFLATION = 9.0
"""The reported covariance is the solve's times this (its sigmas times 3): neighbouring samples share their
normals' pixels and the sensor's quantisation, and a held object and flying pixels bias what is left, so the
samples are far from independent. In simulated WAM scans of YCB objects the hand's error in the camera
frame was 1-2 mm where the uninflated covariance said ~0.3-0.5 mm."""

EMPTY_LEVEL = 0.999
"""Samples where the object model's combined field (+1 empty, -1 unknown, D / mu near the surface) is below
this are the object's or may be: excluded."""

ROBOT_SAMPLES = 4096
"""Per level, the solve keeps at most this many valid samples, those nearest the links at its start."""


class ArmRegistration(eqx.Module):
    """The robot registered to depth frames (leading axis N).

    Attributes:
        q: (N, dof) the joints (``robot.joint_names`` order) with the estimated ones corrected.
        covariance: (N, J, J) of the estimated joints (rad^2), in the order of ``joints``.
        residual: (N,) robust RMS signed distance of the inliers (m).
        inliers: (N,) inlier samples at the finest level.
        converged: (N,) the last step was below tolerance with at least ``min_inliers`` inliers.
    """

    q: Float[Array, "n dof"]
    covariance: Float[Array, "n j j"]
    residual: Float[Array, " n"]
    inliers: Int[Array, " n"]
    converged: Bool[Array, " n"]


def visible_links(robot: Robot, camera_link: str) -> tuple[str, ...]:
    """The links with collision geometry that the camera at ``camera_link`` can see move: every link whose
    pose does not depend on a joint that moves the camera (the camera's own mount moves with it)."""
    require(camera_link in robot.link_names, f"robot has no link {camera_link!r}")
    camera_joints = set(robot.chain_joints(camera_link))
    with_geometry = {int(k) for k in np.asarray(robot.capsule_link)} | {int(k) for k in np.asarray(robot.box_link)}
    return tuple(
        name
        for k, name in enumerate(robot.link_names)
        if k in with_geometry and not (set(robot.chain_joints(name)) & camera_joints)
    )


def _clear_of_object(samples: Samples, object_field: SurfaceField | None, T_obj_cam) -> Samples:
    """``samples`` with those the object model does not know to be empty space made invalid."""
    if object_field is None:
        return samples
    T = jaxlie.SE3.from_matrix(T_obj_cam)
    x = (T.rotation().as_matrix() @ samples.points + T.translation()[:, None]).T
    empty = sample_field(object_field, x) >= EMPTY_LEVEL
    return Samples(samples.points, samples.normals, samples.sigma, samples.valid & empty)


def _solve_frame(robot, links, joint_idx, cam, depth, q0, prior_sigma, sensor, config: TrackingConfig, objects):
    """One frame's registration from ``q0`` (jit-side); ``cam``: (the camera link's index, T_link_cam);
    ``objects``: (object field or None, T_obj_cam)."""
    idx = jnp.asarray(joint_idx, jnp.int32)
    precision = 1.0 / prior_sigma**2

    def posed(delta):
        q = q0.at[idx].add(delta)
        T_wc = jaxlie.SE3(fk_se3(robot, q).wxyz_xyz[cam[0]]) @ jaxlie.SE3.from_matrix(cam[1])
        return manipulator_occluder(robot, q, links), T_wc

    def linearize(samples: Samples, delta, gate):
        def residuals(d):
            occ, T_wc = posed(d)
            x = (T_wc.rotation().as_matrix() @ samples.points + T_wc.translation()[:, None]).T
            return occ.signed_distance(x)

        r, jac = residuals(delta), jax.jacfwd(residuals)(delta)  # (n,), (n, J)
        occ, T_wc = posed(delta)
        R = T_wc.rotation().as_matrix()
        x = (R @ samples.points + T_wc.translation()[:, None]).T
        grad = jax.vmap(jax.grad(occ.signed_distance))(x)
        norm = jnp.linalg.norm(grad, axis=-1)
        usable = jnp.isfinite(r) & (norm > 1e-9)
        cos = jnp.sum((R @ samples.normals).T * grad, axis=-1) / jnp.where(usable, norm, 1.0)
        inlier = samples.valid & usable & (jnp.abs(r) <= gate) & (cos >= jnp.cos(config.max_normal_angle))
        e = jnp.abs(r) / samples.sigma
        huber = jnp.where(e <= config.huber, 1.0, config.huber / jnp.maximum(e, 1e-30))
        w = huber / samples.sigma**2 if config.variance_weighting else huber
        w = jnp.where(inlier, w, 0.0)
        r = jnp.where(inlier, r, 0.0)
        jac = jnp.where(inlier[:, None], jac, 0.0)
        return r, jac, w, inlier, huber

    def normal_equations(r, jac, w, delta):
        A = (jac * w[:, None]).T @ jac + jnp.diag(precision)
        b = -(jac.T @ (w * r)) - precision * delta
        return A, b

    # One compiled Gauss-Newton step for every level: each level keeps the samples of its stride nearest
    # the links at its start (a fixed count, so one shape), and a schedule of gates, coarse to fine.
    strided = [_clear_of_object(sample_depth(sensor, depth, s, config.normal_radius), *objects) for s in config.strides]
    J = idx.shape[0]
    gates = jnp.asarray(np.repeat(config.max_distance, config.iterations), jnp.float32)
    level_of = np.repeat(np.arange(len(config.iterations)), config.iterations)
    last_level = jnp.asarray(level_of == len(config.iterations) - 1)
    level_start = jnp.asarray(np.r_[False, level_of[1:] != level_of[:-1]])  # the first level's are the init's
    levels = jnp.asarray(level_of, jnp.int32)

    def reselect(level, delta):
        occ, T_wc = posed(delta)
        branches = [lambda o, T, s=s: nearest_samples(o, s, T, ROBOT_SAMPLES) for s in strided]
        return jax.lax.switch(level, branches, occ, T_wc)

    def body(k, state):
        delta, done, samples, _, _, _ = state
        samples = jax.lax.cond(level_start[k], lambda d: reselect(levels[k], d), lambda _: samples, delta)
        gate = gates[k]
        r, jac, w, inlier, huber = linearize(samples, delta, gate)
        A, b = normal_equations(r, jac, w, delta)
        lam = config.damping * jnp.max(jnp.diag(A))
        step = jnp.linalg.solve(A + lam * jnp.eye(J, dtype=A.dtype), b)
        step = jnp.where(jnp.all(jnp.isfinite(step)), step, 0.0)
        reach = jnp.max(jnp.abs(jac @ step))
        step = step * jnp.minimum(1.0, gate / jnp.maximum(reach, 1e-30))
        small = last_level[k] & (jnp.max(jnp.abs(jac @ step)) < config.translation_tol)
        hw = jnp.where(inlier, huber, 0.0)
        stats = jnp.stack([jnp.sum(hw * r**2), jnp.sum(hw), jnp.sum(w * r**2)])
        inliers = jnp.sum(inlier, dtype=jnp.int32)
        return jnp.where(done, delta, delta + step), done | small, samples, A, inliers, stats

    delta0 = jnp.zeros(J, jnp.float32)
    init = (delta0, jnp.bool_(False), reselect(0, delta0), jnp.eye(J), jnp.int32(0), jnp.zeros(3))
    delta, done, _, A, inliers, stats = jax.lax.fori_loop(0, int(gates.shape[0]), body, init)
    # A, the inliers and the statistics are those of the last linearisation (at most one tiny step back).
    residual = jnp.sqrt(stats[0] / jnp.maximum(stats[1], 1e-30))
    chi2 = stats[2] / jnp.maximum(inliers - J, 1)
    covariance = jnp.linalg.inv(A) * (jnp.maximum(chi2, 1.0) * COVARIANCE_INFLATION)
    converged = done & (inliers >= config.min_inliers) & (inliers > 0)
    return q0.at[idx].add(delta), covariance, jnp.where(inliers > 0, residual, jnp.inf), inliers, converged


@eqx.filter_jit
def _register_arm_jit(robot, links, joint_idx, cam, depths, q0s, prior_sigmas, sensor, config, field, T_obj_cams):
    out = jax.vmap(
        lambda depth, q0, sigma, T: _solve_frame(
            robot, links, joint_idx, cam, depth, q0, sigma, sensor, config, (field, T)
        )
    )(depths, q0s, prior_sigmas, T_obj_cams)
    return ArmRegistration(*out)


def register_arm(
    robot: Robot,
    depths: Float[ArrayLike, "n h w"],
    q_guesses: Float[ArrayLike, "n dof"],
    sensor: DepthSensor,
    *,
    joints: tuple[str, ...],
    prior_sigma,
    camera_link: str,
    camera_offset=None,
    links: tuple[str, ...] | None = None,
    object_field: SurfaceField | None = None,
    T_obj_cams=None,
    config: TrackingConfig = DEFAULT_ARM_TRACKING,
) -> ArmRegistration:
    """Register N depth frames to the robot: the ``joints`` that put its visible links on the measured
    surface, starting from (and with a Gaussian prior centred on) ``q_guesses``.

    Args:
        robot: the robot (its URDF's collision geometry is the model).
        depths: (N, H, W) depth in metres matching ``sensor.intrinsics``.
        q_guesses: (N, dof) joint values in ``robot.joint_names`` order (e.g. the readings plus the offsets
            estimated so far); joints not in ``joints`` (the fingers) are taken as they are.
        sensor: the depth sensor.
        joints: the joints to estimate (names).
        prior_sigma: the prior's standard deviation per estimated joint, rad: a scalar, (J,) or (N, J).
        camera_link: the link that carries the camera, posed by the same joints (for a fixed camera, the
            robot's root link).
        camera_offset: the camera's optical frame (OpenCV) in ``camera_link``'s frame, T_link_cam (4, 4);
            None: the identity (the link is the optical frame).
        links: the links to fit (default ``visible_links(robot, camera_link)``).
        object_field: the held object's model (``nbvjax.raycast.surface_field`` of its volume), or None:
            samples it does not know to be empty are excluded (see the module docstring).
        T_obj_cams: (N, 4, 4) each frame's guessed object pose (OpenCV camera to object frame); needed
            with ``object_field``.
        config: the solver's options (``strides``, ``iterations``, ``max_distance``, ``huber``,
            ``max_normal_angle``, ``normal_radius``, ``variance_weighting``, ``damping``,
            ``translation_tol``, ``min_inliers``).

    Returns:
        An :class:`ArmRegistration` with a leading axis of N.
    """
    require(isinstance(robot, Robot), f"robot must be an nbvjax Robot, got {type(robot).__name__}")
    depths = check_depth_frames(depths, sensor, config)
    n = depths.shape[0]
    q0 = np.asarray(check_q(robot, q_guesses, "q_guesses"), np.float32)
    require(q0.shape == (n, robot.num_joints), f"q_guesses must have shape ({n}, {robot.num_joints}), got {q0.shape}")
    require(bool(np.all(np.isfinite(q0))), "q_guesses must be finite")
    joints = tuple(joints)
    require(len(joints) >= 1, "joints must name at least one joint")
    joint_idx = tuple(robot.joint_index(name) for name in joints)
    require(camera_link in robot.link_names, f"camera_link {camera_link!r} is not a link of the robot")
    T_link_cam = np.eye(4) if camera_offset is None else np.asarray(camera_offset, np.float64)
    check_rigid(T_link_cam, "camera_offset", batch_ndim=0)
    links = visible_links(robot, camera_link) if links is None else tuple(links)
    require(len(links) >= 1, "links must name at least one link with collision geometry")
    sigma = np.asarray(prior_sigma, np.float64)
    J = len(joints)
    require(sigma.shape in ((), (J,), (n, J)), f"prior_sigma must be a scalar, ({J},) or ({n}, {J}), got {sigma.shape}")
    sigma = np.broadcast_to(sigma, (n, J))
    require(bool(np.all(np.isfinite(sigma)) and np.all(sigma > 0)), "prior_sigma must be positive and finite (rad)")
    if object_field is None:
        T_objs = np.broadcast_to(np.eye(4, dtype=np.float32), (n, 4, 4))
    else:
        require(isinstance(object_field, SurfaceField), "object_field must be a SurfaceField (or None)")
        require(T_obj_cams is not None, "T_obj_cams is needed with object_field")
        T_objs = np.asarray(check_rigid(T_obj_cams, "T_obj_cams", batch_ndim=1).as_matrix(), np.float32)
        require(T_objs.shape == (n, 4, 4), f"T_obj_cams must have shape ({n}, 4, 4), got {T_objs.shape}")
    return _register_arm_jit(
        robot,
        links,
        joint_idx,
        (robot.link_index(camera_link), jnp.asarray(T_link_cam, jnp.float32)),
        depths,
        jnp.asarray(q0),
        jnp.asarray(sigma, jnp.float32),
        sensor,
        config,
        object_field,
        jnp.asarray(T_objs),
    )
