"""Frame-to-model registration: where the camera was, from its depth frame and the current model.

The kinematic camera pose is a prior, never the truth (the paper's arm had centimetres of error). Each
frame is registered to the model as in KinectFusion: the model's vertex and normal maps are ray-cast
from the guess (``model``), the frame's points at a pixel stride (``measure``) are paired with them by
projective data association and aligned by point-to-plane Gauss-Newton with Huber weights, distance and
normal-angle gates, coarse to fine (``solve``). Hand pixels are excluded (measured points near the
occluder, model hits near or behind it), and so is hole-filled model surface (never measured).
A :class:`Registration` reports the residual, the inlier fraction, the conditioning of the problem and
whether it converged; a frame that did not converge should not be fused.

* :func:`register_frame`: one frame from one guess;
* :func:`register_frames`: N frames, each from its own guess, in one batch;
* :func:`register_wide`: one frame from many perturbed starts (after a grasp), the best supported (``wide_support``);
* :func:`register_to_hand`: N frames registered to the robot's own hand (its known primitives), which
  stays in view when the object shows sides the model has not seen;
* :func:`register_arm` (``nbvjax.tracking.arm``): N frames registered to the whole visible robot, solving
  for the joints' angles (the paper's articulated tracker, its ref. [6]); ``nbvjax.tracking.articulated``
  turns such measurements and registered object poses into the arm's calibration and predictions.

``register_frame`` and ``register_frames`` take an optional ``prior_sigma``: a Gaussian prior on the
guess (as a robot's kinematics give it), which makes the estimate the maximum a posteriori pose.

Frames: ``T_obj_cam`` maps OpenCV camera-frame points (x right, y down, z forward) to the object frame,
the volume's. Units: metres, radians; depth images in metres, 0 = invalid.
"""

from nbvjax.tracking.arm import DEFAULT_ARM_TRACKING, ArmRegistration, register_arm, visible_links
from nbvjax.tracking.config import DEFAULT_TRACKING, Registration, TrackingConfig
from nbvjax.tracking.hand import DEFAULT_HAND_TRACKING, register_to_hand
from nbvjax.tracking.measure import Samples, sample_depth
from nbvjax.tracking.model import ModelMaps, lookup, predict_model
from nbvjax.tracking.register import perturbed_starts, register_frame, register_frames, register_wide

__all__ = [
    "DEFAULT_ARM_TRACKING",
    "DEFAULT_HAND_TRACKING",
    "DEFAULT_TRACKING",
    "ArmRegistration",
    "ModelMaps",
    "Registration",
    "Samples",
    "TrackingConfig",
    "lookup",
    "perturbed_starts",
    "predict_model",
    "register_arm",
    "register_frame",
    "register_frames",
    "register_to_hand",
    "register_wide",
    "sample_depth",
    "visible_links",
]
