"""The tracker's options (:class:`TrackingConfig`) and its answer per frame (:class:`Registration`).

Units: metres, radians; residuals in metres; variances in m^2.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from nbvjax._checks import require
from nbvjax.raycast import DEFAULT_BISECT, DEFAULT_STEP

__all__ = ["DEFAULT_TRACKING", "Registration", "TrackingConfig"]


def _is_int(value) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _is_number(value) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


@dataclasses.dataclass(frozen=True)
class TrackingConfig:
    """Options of frame-to-model registration (frozen and hashable: static under ``jit``).

    The Gauss-Newton solve runs in coarse-to-fine *levels*: level ``l`` uses every ``strides[l]``-th
    measured pixel, at most ``iterations[l]`` steps and the distance gate ``max_distance[l]``. The model
    is ray-cast once per frame, from the guess, at ``model_stride``. The defaults suit an object at
    0.5-1 m in a 640x480 frame, a guess within ~1-2 cm and a few degrees (``benchmarks/tracking.py`` has a
    room-scale set). Invalid values raise a ValueError naming the field; ``config.replace(...)`` gives a
    changed copy.
    """

    model_stride: int = 2
    """Pixel stride of the model's ray-cast vertex and normal maps (>= 1)."""
    march_step: float = DEFAULT_STEP
    """Lattice step (voxels) of the model's ray march (``nbvjax.raycast.cast_rays``' ``step``)."""
    bisections: int = DEFAULT_BISECT
    """Bisections that refine each model hit (``cast_rays``' ``n_bisect``, >= 0)."""
    strides: tuple[int, ...] = (8, 4, 2)
    """Measured-pixel stride per level, coarse to fine (each >= 1)."""
    iterations: tuple[int, ...] = (12, 8, 10)
    """Most Gauss-Newton steps per level (each >= 1); a level stops early once a step is below tolerance."""
    max_distance: tuple[float, ...] = (0.03, 0.015, 0.008)
    """Distance gate per level (m): pairs farther apart than this (see ``plane_gate``) are outliers."""
    max_normal_angle: float = math.radians(45.0)
    """Largest angle (rad) between a measured normal and its model normal for a pair to count."""
    max_incidence: float = math.radians(80.0)
    """Model hits seen at a larger angle (rad) between the ray and the model normal are not used."""
    normal_step: float = 1.0
    """Model normals from central differences of the field this many voxels either side of the hit
    (smoother than one trilinear cell's gradient); 0 uses the ray cast's own normal."""
    plane_gate: bool = True
    """Gate on the point-to-plane distance (<= max_distance, with the 3D distance <= 3 max_distance)
    instead of the 3D distance alone."""
    huber: float = 2.0
    """Huber threshold in units of the measurement's axial sigma (sigma_z(z, 0) of the sensor)."""
    variance_weighting: bool = True
    """Weight each pair by 1 / sigma_z(z)^2 (besides the Huber weight)."""
    normal_radius: int = 2
    """Measured normals come from the 3D points ``normal_radius`` pixels left/right/up/down (>= 1)."""
    hand_margin: float = 0.01
    """Measured points and model hits closer than this (m) to the occluder (the hand) are excluded."""
    hole_fraction: float = 0.5
    """Model hits with variance >= hole_fraction * the field's hole variance are hole-fill, not measured."""
    min_inlier_fraction: float = 0.2
    """Converged needs at least this fraction of the considered measured pixels to be inliers."""
    min_inliers: int = 100
    """Converged needs at least this many inliers at the finest level."""
    min_condition: float = 0.04
    """Converged needs the scaled 6x6 normal matrix's smallest/largest eigenvalue ratio at least this
    (``Registration.condition``: ~0.1-0.2 for a box seen on three faces or a room, ~0.05 for a mug whose
    handle shows; ~0.001-0.01 for a plane or a sphere, up to ~0.03 with noisy model normals)."""
    translation_tol: float = 2e-4
    """A step moving the model by less than this (m) and ..."""
    rotation_tol: float = 1e-3
    """... turning it by less than this (rad) ends a level; at the finest level it means converged."""
    damping: float = 1e-3
    """Levenberg damping of the scaled normal matrix, relative to its largest diagonal entry."""

    def __post_init__(self):
        for name, least in (("model_stride", 1), ("normal_radius", 1), ("min_inliers", 0), ("bisections", 0)):
            value = getattr(self, name)
            require(_is_int(value) and value >= least, f"{name} must be an integer >= {least}, got {value!r}")
            object.__setattr__(self, name, int(value))
        for name in ("strides", "iterations", "max_distance"):
            value = getattr(self, name)
            require(isinstance(value, (tuple, list)), f"{name} must be a tuple (one entry per level), got {value!r}")
        levels = {name: tuple(getattr(self, name)) for name in ("strides", "iterations", "max_distance")}
        n = len(levels["strides"])
        require(n >= 1, f"strides must name at least one level, got {self.strides!r}")
        for name, values in levels.items():
            require(len(values) == n, f"{name} must have one entry per level ({n}), got {values!r}")
        for name in ("strides", "iterations"):
            require(
                all(_is_int(v) and v >= 1 for v in levels[name]), f"{name} must be integers >= 1, got {levels[name]!r}"
            )
            object.__setattr__(self, name, tuple(int(v) for v in levels[name]))
        require(
            all(_is_number(v) and np.isfinite(v) and v > 0 for v in levels["max_distance"]),
            f"max_distance must be positive distances (m), got {levels['max_distance']!r}",
        )
        object.__setattr__(self, "max_distance", tuple(float(v) for v in levels["max_distance"]))
        self._check_scalars()

    def _check_scalars(self):
        positive = ("march_step", "huber", "translation_tol", "rotation_tol")
        non_negative = (
            "normal_step",
            "hand_margin",
            "min_inlier_fraction",
            "min_condition",
            "damping",
            "hole_fraction",
        )
        for name in positive + non_negative + ("max_normal_angle", "max_incidence"):
            value = getattr(self, name)
            require(_is_number(value) and np.isfinite(value), f"{name} must be a finite number, got {value!r}")
            object.__setattr__(self, name, float(value))
        for name in positive:
            require(getattr(self, name) > 0, f"{name} must be positive, got {getattr(self, name)}")
        for name in non_negative:
            require(getattr(self, name) >= 0, f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("max_normal_angle", "max_incidence"):
            value = getattr(self, name)
            require(0 < value <= math.pi / 2, f"{name} must be an angle in (0, pi/2] rad, got {value}")
        require(self.min_inlier_fraction <= 1, f"min_inlier_fraction must be <= 1, got {self.min_inlier_fraction}")
        require(self.min_condition <= 1, f"min_condition must be <= 1, got {self.min_condition}")
        require(isinstance(self.variance_weighting, bool), "variance_weighting must be a bool")

    def replace(self, **options) -> TrackingConfig:
        """A copy with the given fields changed; an unknown name raises a TypeError listing the fields."""
        names = [f.name for f in dataclasses.fields(self)]
        unknown = sorted(set(options) - set(names))
        if unknown:
            raise TypeError(f"unknown tracking option(s) {', '.join(unknown)}; the options are {', '.join(names)}")
        return dataclasses.replace(self, **options) if options else self


DEFAULT_TRACKING = TrackingConfig()


class Registration(eqx.Module):
    """The result of registering depth frames to the model (any leading batch axes).

    Attributes:
        T_obj_cam: (..., 4, 4) the estimated camera pose in the object frame (OpenCV camera frame).
        residual: robust RMS point-to-plane residual (m) of the inliers at the returned pose: the square
            root of the Huber-weighted mean of squared residuals.
        inlier_fraction: inliers / measured pixels considered at the finest level. Considered: valid,
            not within ``hand_margin`` of the occluder, and inside the model's bounding sphere grown by
            the distance gate (so background far from the object is not counted).
        inliers: number of inlier pairs at the finest level.
        condition: smallest / largest eigenvalue of the 6x6 Gauss-Newton normal matrix with rotations
            about the inliers' centroid scaled by their RMS radius (1: isotropic; ~0: a direction of
            motion the data cannot see, as on a plane or a sphere).
        iterations: Gauss-Newton steps taken over all levels.
        converged: the last step was below tolerance, ``condition >= min_condition``, and there are
            enough inliers (``min_inliers``, ``min_inlier_fraction``). A frame that did not converge
            should not be fused.
        information: (..., 6, 6) the data's Gauss-Newton information at the returned pose (the prior
            left out): the inliers' Huber weights over their axial variances, for a motion
            ``exp(xi) @ T_obj_cam`` of the object frame, xi = (translation m, rotation rad) about the object
            frame's origin. It counts every pixel as independent, so it claims far more than the frame
            knows where the data sees a direction, and zero where it cannot (a plane's slide, a
            cylinder's turn): ``nbvjax.tracking.articulated.registration_information`` makes a measurement
            of it.
    """

    T_obj_cam: Float[Array, "*b 4 4"]
    residual: Float[Array, " *b"]
    inlier_fraction: Float[Array, " *b"]
    inliers: Int[Array, " *b"]
    condition: Float[Array, " *b"]
    iterations: Int[Array, " *b"]
    converged: Bool[Array, " *b"]
    information: Float[Array, "*b 6 6"]
