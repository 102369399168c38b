"""Tracker output as a real robot provides it: per frame T_obj_cam and the hand occluder in the object frame.

The paper's articulated tracker (Krainin et al.) is not perfect, so an optional pose-noise model
perturbs the estimate: T_cam_obj_est = exp(xi) T_cam_obj_true with xi = (translation, rotation) drawn
i.i.d. per frame from N(0, translation_sigma^2 I) (m) and N(0, rotation_sigma^2 I) (rad), plus an
optional constant ``bias`` tangent (6,) for a systematic error. The hand occluder is expressed in the
*estimated* object frame: the robot knows its hand from kinematics and the object only through the tracker.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np

from nbvjax._checks import require
from nbvjax.geometry import Occluder, transform_occluder
from nbvjax.pytrees import stack_on_host
from nbvjax.sim.scene import Scene

__all__ = ["TrackerNoise", "TrackerOutput", "stack_occluders", "track"]


@dataclass(frozen=True)
class TrackerNoise:
    """Pose noise of the tracker: per-frame std of translation (m) and rotation (rad), and a bias (6,)."""

    translation_sigma: float = 0.0
    rotation_sigma: float = 0.0
    bias: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self):
        require(
            np.isfinite(self.translation_sigma) and self.translation_sigma >= 0,
            f"translation_sigma must be >= 0, got {self.translation_sigma}",
        )
        require(
            np.isfinite(self.rotation_sigma) and self.rotation_sigma >= 0,
            f"rotation_sigma must be >= 0, got {self.rotation_sigma}",
        )
        require(
            len(self.bias) == 6 and np.all(np.isfinite(self.bias)),
            f"bias must be 6 finite numbers (translation, rotation), got {self.bias}",
        )


@dataclass(frozen=True)
class TrackerOutput:
    """T_obj_cam (4, 4) float32 as estimated; occluder: the hand (and arm if asked) in the estimated
    object frame, or None; T_obj_cam_true (4, 4) float64 for evaluation."""

    T_obj_cam: np.ndarray
    occluder: Occluder | None
    T_obj_cam_true: np.ndarray


def _perturb(T_cam_obj: np.ndarray, noise: TrackerNoise | None, rng) -> np.ndarray:
    if noise is None:
        return T_cam_obj
    xi = np.asarray(noise.bias, np.float64).copy()
    xi[:3] += noise.translation_sigma * rng.standard_normal(3)
    xi[3:] += noise.rotation_sigma * rng.standard_normal(3)
    delta = np.asarray(jaxlie.SE3.exp(jnp.asarray(xi, jnp.float32)).as_matrix(), np.float64)
    return delta @ T_cam_obj


def _merge(a: Occluder | None, b: Occluder | None) -> Occluder | None:
    if a is None or b is None:
        return a if b is None else b
    return jax.tree_util.tree_map(lambda x, y: jnp.concatenate([x, y], axis=0), a, b)


def track(scene: Scene, noise: TrackerNoise | None = None, rng=None, include_arm: bool = False) -> TrackerOutput:
    """What the tracker reports for ``scene``: the (noisy) camera pose in the object frame and the hand
    occluder (plus the arm with ``include_arm``) in that estimated object frame."""
    require(isinstance(scene, Scene), f"scene must be a Scene, got {type(scene).__name__}")
    require(
        noise is None or isinstance(noise, TrackerNoise),
        f"noise must be a TrackerNoise or None, got {type(noise).__name__}",
    )
    if noise is not None and not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(rng)
    T_obj_cam_true = scene.T_obj_cam
    T_cam_obj_est = _perturb(np.linalg.inv(T_obj_cam_true), noise, rng)
    T_obj_cam_est = np.linalg.inv(T_cam_obj_est)
    occluder = _merge(scene.hand, scene.arm if include_arm else None)
    if occluder is not None:
        T_obj_world = T_obj_cam_est @ np.linalg.inv(scene.T_world_cam)
        occluder = transform_occluder(jaxlie.SE3.from_matrix(jnp.asarray(T_obj_world, jnp.float32)), occluder)
    return TrackerOutput(T_obj_cam_est.astype(np.float32), occluder, T_obj_cam_true)


def stack_occluders(occluders) -> Occluder:
    """Stack per-frame occluders (same part counts) along a new leading axis, for ``integrate_frames``."""
    occluders = list(occluders)
    require(
        len(occluders) > 0 and all(isinstance(o, Occluder) for o in occluders), "need a non-empty list of Occluders"
    )
    return stack_on_host(occluders)  # the number of frames changes with every move
