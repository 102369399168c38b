"""The planner's options: :class:`PlanConfig`, shared by ``nbvjax.planner.select_view`` and ``select_grasp``.

Frames and units as in ``nbvjax.planner``: metres, radians, seconds; qualities in nats m^2.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from nbvjax._checks import require
from nbvjax.gain import DEFAULT_T_HAND, GAIN_FUNCTIONS, GainFunction
from nbvjax.gain_volumetric import VOLUMETRIC_GAINS
from nbvjax.views import DEFAULT_RANGES, T_THETA

__all__ = ["ALPHA_COST", "DEFAULT_CONFIG", "T_Q", "PlanConfig"]

T_Q = 0.005  # the paper's termination threshold on quality
ALPHA_COST = 0.0005  # per second of estimated trajectory time


# --- the options select_view and select_grasp share ------------------------------------------------------
def _is_int(value) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


@dataclasses.dataclass(frozen=True)
class PlanConfig:
    """The planner's options, shared by :func:`select_view` and :func:`select_grasp` (frozen, hashable).

    Build one with keyword arguments and reuse it for a whole scan; ``config.replace(t_q=0.0)`` gives a
    copy with some options changed. Invalid values raise a ValueError naming the field.
    """

    n_directions: int = 256
    """Number of Fibonacci viewing directions when no explicit ``directions`` are given (>= 1)."""
    n_rolls: int = 8
    """Number of rolls about the optical axis per direction, evenly spaced in [0, 2 pi) (>= 1)."""
    ranges: tuple[float, ...] = DEFAULT_RANGES
    """Camera-to-object-centre distances (m, > 0), the first preferred, the rest fallbacks where IK fails."""
    t_theta: float = T_THETA
    """Alg. 1's angular threshold (rad, in [0, pi]): directions closer than this to a used one are skipped."""
    t_q: float = T_Q
    """Termination threshold on a view's quality (eq. (9), nats m^2, >= 0): no view reaching it means done."""
    alpha_cost: float = ALPHA_COST
    """Weight of the motion cost in ``score = q - alpha_cost * cost`` (nats m^2 per second, >= 0)."""
    stride: int = 8
    """One gain ray per ``stride`` x ``stride`` pixel block (>= 1)."""
    t_hand: float = DEFAULT_T_HAND
    """Hits within this distance (m, >= 0) of the hand/arm occluder do not count (criterion 3)."""
    gain: str | GainFunction = "information"
    """The view-quality function: a name of ``nbvjax.gain.GAIN_FUNCTIONS`` or a callable (terms, key) -> q,
    or a volumetric formulation of ``nbvjax.gain_volumetric.VOLUMETRIC_GAINS`` (Isler et al. 2016; the
    planner then needs the ``Volume``)."""
    hand_link: str = "bhand_grasp"
    """The robot link whose pose in the object frame is ``T_obj_hand`` (the grasp frame)."""
    camera_link: str = "camera_optical_frame"
    """The robot link of the depth camera's optical frame (with ``camera_offset``: the link it is fixed to)."""
    camera_offset: tuple[tuple[float, ...], ...] | None = None
    """T_link_cam (4x4 row-major nested tuple, m): the camera in ``camera_link``'s frame (None: identity). A
    camera fixed in the world is the robot's root link with its T_world_cam here."""
    occluder_links: tuple[str, ...] | None = None
    """The robot links whose capsules and boxes occlude each candidate view ("auto" occluder; None: the
    WAM's hand and wrist, ``nbvjax.geometry.HAND_AND_WRIST_LINKS``)."""
    ik_steps: int = 30
    """Levenberg-Marquardt steps per IK attempt (>= 1)."""
    chunk: int = 64
    """At most this many candidate views have their gains evaluated at once (memory bound, >= 1)."""
    window: tuple[int, int] | str | None = "auto"
    """The static ray window: "auto" (covering the surface's bounding sphere from the nearest range; its
    size may change as the surface grows, which recompiles), None (every strided pixel) or (rows, cols)
    of strided rays (fixed: one compilation for a whole scan)."""

    def __post_init__(self):
        for name in ("n_directions", "n_rolls", "stride", "ik_steps", "chunk"):
            value = getattr(self, name)
            require(_is_int(value) and value >= 1, f"{name} must be an integer >= 1, got {value!r}")
            object.__setattr__(self, name, int(value))
        ranges = np.asarray(self.ranges)
        require(
            ranges.ndim == 1 and ranges.shape[0] > 0 and ranges.dtype.kind in "iuf",
            f"ranges must be a non-empty sequence of distances (m), got {self.ranges!r}",
        )
        require(
            bool(np.all(np.isfinite(ranges))) and bool(np.all(ranges > 0)),
            f"ranges must be positive distances, got {self.ranges!r}",
        )
        object.__setattr__(self, "ranges", tuple(float(r) for r in ranges))
        for name in ("t_theta", "t_q", "alpha_cost", "t_hand"):
            value = getattr(self, name)
            require(
                isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool),
                f"{name} must be a number, got {value!r}",
            )
            require(np.isfinite(value) and value >= 0, f"{name} must be finite and >= 0, got {value}")
            object.__setattr__(self, name, float(value))
        require(self.t_theta <= math.pi, f"t_theta must be an angle in [0, pi], got {self.t_theta}")
        names = sorted(GAIN_FUNCTIONS) + list(VOLUMETRIC_GAINS)
        require(
            callable(self.gain) or self.gain in names,
            f"unknown gain {self.gain!r}; choose one of {names} or pass a callable",
        )
        for name in ("hand_link", "camera_link"):
            value = getattr(self, name)
            require(isinstance(value, str) and value, f"{name} must be a link name, got {value!r}")
        object.__setattr__(self, "window", _checked_window(self.window))
        if self.camera_offset is not None:
            T = np.asarray(self.camera_offset, np.float64)
            require(
                T.shape == (4, 4) and bool(np.all(np.isfinite(T))) and np.allclose(T[3], [0, 0, 0, 1]),
                f"camera_offset must be a finite 4x4 rigid transform, got {self.camera_offset!r}",
            )
            object.__setattr__(self, "camera_offset", tuple(tuple(float(v) for v in row) for row in T))
        if self.occluder_links is not None:
            links = self.occluder_links
            require(
                not isinstance(links, str) and all(isinstance(n, str) and n for n in links),
                f"occluder_links must be a sequence of link names, got {links!r}",
            )
            object.__setattr__(self, "occluder_links", tuple(links))

    def replace(self, **options) -> PlanConfig:
        """A copy with the given fields changed; an unknown name raises a TypeError listing the fields."""
        names = [f.name for f in dataclasses.fields(self)]
        unknown = sorted(set(options) - set(names))
        if unknown:
            raise TypeError(f"unknown planner option(s) {', '.join(unknown)}; the options are {', '.join(names)}")
        return dataclasses.replace(self, **options) if options else self


def _checked_window(window):
    if window is None or (isinstance(window, str) and window == "auto"):
        return window
    require(
        not isinstance(window, str) and len(window) == 2 and all(_is_int(w) and int(w) >= 1 for w in window),
        f"window must be 'auto', None or (rows, cols) of positive integers, got {window!r}",
    )
    return (int(window[0]), int(window[1]))


DEFAULT_CONFIG = PlanConfig()
