"""The rendered frame and the status codes that say why a pixel has no depth."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "GRAZING",
    "MISS",
    "OUT_OF_RANGE",
    "PROJECTOR_GRAZING",
    "SHADOW",
    "STATUS_NAMES",
    "VALID",
    "Frame",
]

VALID, MISS, GRAZING, SHADOW, PROJECTOR_GRAZING, OUT_OF_RANGE = 0, 1, 2, 3, 4, 5
STATUS_NAMES = {
    VALID: "valid",
    MISS: "miss",
    GRAZING: "grazing",
    SHADOW: "projector shadow",
    PROJECTOR_GRAZING: "projector grazing",
    OUT_OF_RANGE: "out of range",
}


@dataclass(frozen=True)
class Frame:
    """One rendered depth frame.

    depth (H, W) float32 z-depth in metres, 0 where invalid; labels (H, W) int8 (first camera hit);
    status (H, W) int8 (``VALID`` or the dropout reason); incidence (H, W) float32, the incidence angle
    (rad) of the hit, NaN on a miss; T_world_cam (4, 4) float64, the true camera pose.
    """

    depth: np.ndarray
    labels: np.ndarray
    status: np.ndarray
    incidence: np.ndarray
    T_world_cam: np.ndarray
