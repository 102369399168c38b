"""The scan's history as typed records: one :class:`ViewRecord` per view, one :class:`GraspRecord` per grasp.

Records are frozen; arrays in them are float64 (bool for ``reachable``) and read-only. ``to_json()`` gives
the JSON object ``history.json`` and the saved scan state hold (keys in that order; poses 4x4 ``T_a_b`` in
metres, joints in radians, qualities in nats x m^2, costs and times in seconds), ``from_json()`` reads it
back: ``Record.from_json(r.to_json())`` equals ``r`` and writes the same JSON. Two records are equal when
their JSON is. A field that is None (or False for ``no_view``) where the JSON has no key is left out of it.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

__all__ = ["GraspCandidate", "GraspRecord", "ViewCandidates", "ViewRecord"]


def _array(x, dtype=np.float64, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """A read-only copy of ``x`` as ``dtype`` (reshaped to ``shape``; -1 allowed)."""
    a = np.array(x, dtype)
    if shape is not None:
        a = a.reshape(shape)
    a.flags.writeable = False
    return a


class _Record:
    """JSON equality and the array conversion every record shares."""

    _ARRAYS: ClassVar[dict[str, tuple[Any, tuple[int, ...] | None]]] = {}  # field -> (dtype, shape)
    __hash__ = None  # type: ignore[assignment]  # records hold arrays

    def __post_init__(self) -> None:
        for name, (dtype, shape) in self._ARRAYS.items():
            if getattr(self, name) is not None:
                object.__setattr__(self, name, _array(getattr(self, name), dtype, shape))

    def to_json(self) -> dict[str, Any]:
        raise NotImplementedError

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, _Record)
            and type(other) is type(self)
            and json.dumps(self.to_json()) == json.dumps(other.to_json())
        )


@dataclass(frozen=True, eq=False)
class ViewCandidates(_Record):
    """Every candidate direction of one view's ``select_view`` call, at its chosen roll and range:
    ``T_obj_cam`` (D, 4, 4), ``quality`` (D,; nan where the history holds null), ``reachable`` (D,) and
    the index ``chosen`` (-1 or None: none)."""

    T_obj_cam: np.ndarray
    quality: np.ndarray
    reachable: np.ndarray
    chosen: int | None

    _ARRAYS: ClassVar = {
        "T_obj_cam": (np.float64, (-1, 4, 4)),
        "quality": (np.float64, (-1,)),
        "reachable": (bool, (-1,)),
    }

    @classmethod
    def from_table(cls, table, chosen: int) -> ViewCandidates:
        """From the planner's ``CandidateTable``."""
        return cls(np.asarray(table.T_obj_cam), np.asarray(table.quality), np.asarray(table.reachable), chosen)

    def to_json(self) -> dict[str, Any]:
        return dict(
            T_obj_cam=self.T_obj_cam.tolist(),
            quality=self.quality.tolist(),
            reachable=self.reachable.tolist(),
            chosen=self.chosen,
        )

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> ViewCandidates:
        quality = np.array([math.nan if q is None else q for q in d["quality"]], np.float64)
        return cls(np.asarray(d["T_obj_cam"], np.float64), quality, np.asarray(d["reachable"], bool), d["chosen"])


@dataclass(frozen=True, eq=False)
class ViewRecord(_Record):
    """One view: where the camera went (``direction`` its optical axis in the object frame, ``T_obj_cam`` as
    planned, ``T_world_cam`` as the rig reported it, joints ``q``: the readings commanded, with tracking the
    planned joints less the estimated offsets), why (``quality`` against the threshold ``t_q`` in force, motion ``cost``
    and ``score`` = quality - alpha cost), the move (``trajectory_time`` s, ``frames`` fused), the
    candidates, the model after it (``mean_entropy`` nats, nan for an empty mesh; ``hole_fraction`` of
    vertices hole-filled; ``model_area`` m^2; ``coverage`` 0..1 against the truth or None) and the scan's
    cumulative ``timings`` (s) at its end. Tracking: the move's frames the registration rejected
    (``frames_rejected``, not fused), those fused at the arm's prediction without a registration
    (``frames_unregistered``; every frame without tracking), the fused
    frames' ids (``frame_ids``, in the simulator's truth log)
    and estimated poses (``frame_poses``, T_obj_cam), where their hand occluders were placed
    (``frame_hand_poses``, T_obj_hand), and, when the views are evaluated, the median errors
    of those poses against the truth (``pose_error_mm`` at the object's centre, ``pose_error_deg``; see
    ``nbvjax.sim.truth.PoseErrors``) and of the
    hand occluder's position (``hand_error_mm``), and how far the camera ended from the planned view:
    ``view_error_mm`` and ``view_error_deg``, the error of the planned ``T_obj_cam`` against the move's last
    frame's true pose, measured alike (with tracking the arm is commanded through its estimated joint
    offsets; what is left is the estimate's error)."""

    index: int
    grasp: int
    direction: np.ndarray
    T_obj_cam: np.ndarray
    T_world_cam: np.ndarray
    q: np.ndarray
    quality: float
    t_q: float
    cost: float
    score: float
    trajectory_time: float
    frames: int
    candidates: ViewCandidates
    mean_entropy: float
    hole_fraction: float
    model_area: float
    coverage: float | None
    timings: dict[str, float]
    frames_rejected: int = 0
    frames_unregistered: int = 0
    frame_ids: np.ndarray | None = None
    frame_poses: np.ndarray | None = None
    frame_hand_poses: np.ndarray | None = None
    pose_error_mm: float | None = None
    pose_error_deg: float | None = None
    hand_error_mm: float | None = None
    view_error_mm: float | None = None
    view_error_deg: float | None = None

    _ARRAYS: ClassVar = {
        "direction": (np.float64, (3,)),
        "T_obj_cam": (np.float64, (4, 4)),
        "T_world_cam": (np.float64, (4, 4)),
        "q": (np.float64, (-1,)),
        "frame_ids": (np.int64, (-1,)),
        "frame_poses": (np.float64, (-1, 4, 4)),
        "frame_hand_poses": (np.float64, (-1, 4, 4)),
    }
    _OPTIONAL: ClassVar = (
        "frames_rejected",
        "frames_unregistered",
        "frame_ids",
        "frame_poses",
        "frame_hand_poses",
        "pose_error_mm",
        "pose_error_deg",
        "hand_error_mm",
        "view_error_mm",
        "view_error_deg",
    )

    def to_json(self) -> dict[str, Any]:
        d: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            d[f.name] = v.tolist() if isinstance(v, np.ndarray) else v.to_json() if isinstance(v, _Record) else v
        d["timings"] = dict(self.timings)
        return d

    def moved(self, motion) -> ViewRecord:
        """This view with its fused frames' poses and hand poses moved by ``motion`` (4, 4) on the left, in
        the object frame (``nbvjax.scan.alignment``). The planned ``T_obj_cam`` and the errors measured
        during the scan (``pose_error_mm`` ...) are left as they were: they say how the view was tracked."""
        M = np.asarray(motion, np.float64)
        changes = {}
        for name in ("frame_poses", "frame_hand_poses"):
            poses = getattr(self, name)
            if poses is not None:
                changes[name] = M @ poses
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> ViewRecord:
        fields = {f.name: d[f.name] for f in dataclasses.fields(cls) if f.name in d or f.name not in cls._OPTIONAL}
        fields["candidates"] = ViewCandidates.from_json(d["candidates"])
        fields["timings"] = dict(d["timings"])
        return cls(**fields)


@dataclass(frozen=True, eq=False)
class GraspCandidate(_Record):
    """One candidate re-grasp: ``T_obj_hand`` (4, 4), planned finger openings ``hand_q`` (F,: the BarrettHand's
    4 joints, a parallel hand's 2 jaws), grasp
    ``stability`` (Ferrari-Canny), ``quality`` of its best view and ``score`` (None where no view reaches
    the threshold)."""

    T_obj_hand: np.ndarray
    hand_q: np.ndarray
    stability: float
    quality: float
    score: float | None

    _ARRAYS: ClassVar = {"T_obj_hand": (np.float64, (4, 4)), "hand_q": (np.float64, (-1,))}

    @classmethod
    def from_grasp(cls, grasp, quality: float, score: float) -> GraspCandidate:
        """From an ``nbvjax.grasps.Grasp`` and its ``select_grasp`` quality and score."""
        finite = bool(np.isfinite(score))
        return cls(grasp.T_obj_hand, grasp.hand_q, float(grasp.score), float(quality), float(score) if finite else None)

    def to_json(self) -> dict[str, Any]:
        return dict(
            T_obj_hand=self.T_obj_hand.tolist(),
            hand_q=self.hand_q.tolist(),
            stability=self.stability,
            quality=self.quality,
            score=self.score,
        )

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> GraspCandidate:
        return cls(d["T_obj_hand"], d["hand_q"], d["stability"], d["quality"], d["score"])


_OPTIONAL_GRASP_KEYS = ("chosen", "threshold", "no_view", "next_candidates", "taken_again_at_view")


@dataclass(frozen=True, eq=False)
class GraspRecord(_Record):
    """One grasp: the object in the hand (``T_hand_obj``, its inverse ``T_obj_hand``), the fingers
    (``hand_q``) as they closed on the object, where it stood (``T_world_obj_rest``), the joints holding it
    on the table (``q_grasp``), its view ``quality`` and ``score`` (None for the initial grasp), the first
    view taken with it, the candidate re-grasps it was chosen from (``chosen`` their index) and the
    ``threshold`` it had to reach, ``mode`` (the initial grasp's; a re-grasp's "pinch" or "regrasp"),
    whether it is the ``final`` grasp (imaged down to the completion threshold), and what happened later:
    ``no_view`` (no view of it reached the threshold), ``next_candidates`` (the re-grasps considered after
    it, when none was taken), ``taken_again_at_view`` (picked up again, for the completion threshold,
    before that view)."""

    index: int
    T_hand_obj: np.ndarray
    T_obj_hand: np.ndarray
    hand_q: np.ndarray
    T_world_obj_rest: np.ndarray
    q_grasp: np.ndarray
    quality: float | None
    score: float | None
    first_view: int
    candidates: tuple[GraspCandidate, ...]
    mode: str
    final: bool
    chosen: int | None = None
    threshold: float | None = None
    no_view: bool = False
    next_candidates: tuple[GraspCandidate, ...] | None = None
    taken_again_at_view: int | None = None

    _ARRAYS: ClassVar = {
        "T_hand_obj": (np.float64, (4, 4)),
        "T_obj_hand": (np.float64, (4, 4)),
        "hand_q": (np.float64, (-1,)),
        "T_world_obj_rest": (np.float64, (4, 4)),
        "q_grasp": (np.float64, (-1,)),
    }

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "candidates", tuple(self.candidates))
        if self.next_candidates is not None:
            object.__setattr__(self, "next_candidates", tuple(self.next_candidates))

    def to_json(self) -> dict[str, Any]:
        d: dict[str, Any] = dict(
            index=self.index,
            T_hand_obj=self.T_hand_obj.tolist(),
            T_obj_hand=self.T_obj_hand.tolist(),
            hand_q=self.hand_q.tolist(),
            T_world_obj_rest=self.T_world_obj_rest.tolist(),
            q_grasp=self.q_grasp.tolist(),
            quality=self.quality,
            score=self.score,
            first_view=self.first_view,
            candidates=[c.to_json() for c in self.candidates],
        )
        if self.chosen is not None:
            d["chosen"] = self.chosen
        d["mode"] = self.mode
        if self.threshold is not None:
            d["threshold"] = self.threshold
        d["final"] = self.final
        if self.no_view:
            d["no_view"] = True
        if self.next_candidates is not None:
            d["next_candidates"] = [c.to_json() for c in self.next_candidates]
        if self.taken_again_at_view is not None:
            d["taken_again_at_view"] = self.taken_again_at_view
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> GraspRecord:
        optional = {k: d[k] for k in _OPTIONAL_GRASP_KEYS if k in d}
        if "next_candidates" in optional:
            optional["next_candidates"] = tuple(GraspCandidate.from_json(c) for c in optional["next_candidates"])
        return cls(
            index=d["index"],
            T_hand_obj=d["T_hand_obj"],
            T_obj_hand=d["T_obj_hand"],
            hand_q=d["hand_q"],
            T_world_obj_rest=d["T_world_obj_rest"],
            q_grasp=d["q_grasp"],
            quality=d["quality"],
            score=d["score"],
            first_view=d["first_view"],
            candidates=tuple(GraspCandidate.from_json(c) for c in d["candidates"]),
            mode=d["mode"],
            final=d["final"],
            **optional,
        )
