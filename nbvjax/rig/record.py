"""Record what a rig saw and did: :class:`RecordingRig`, and the on-disk layout :class:`ReplayRig` reads.

A recorded scan is a recording directory (``nbvjax.recording``: ``index.json`` and one 16-bit
millimetre depth PNG per frame, with the kinematic camera pose, the joint readings and the time of each)
plus ``rig.json``, the rig's side of the conversation in order::

    {"format": "nbvjax.rig-recording", "version": 1,
     "table_z": 0.0, "q_home": [..], "joint_names": [..],
     "robot": "robot.toml",                           optional: the rig's RobotSpec (absent or null: the WAM)
     "scan": {...},                                   optional: what the scan was (config, object name)
     "events": [{"call": "look_at", "target": [x, y, z], "frame": k},
                {"call": "observe", "q_from": [..], "q_to": [..], "rate_hz": 7.5,
                 "frames": [k0, n], "T_world_hands": [[4x4], ..], "frame_ids": [..]},
                {"call": "move", "q_from": [..], "q_to": [..]},
                {"call": "grasp", "request": {...GraspRequest}, "result": {...GraspResult}},
                {"call": "release"}, {"call": "place", "q_place": [..]}, ...]}

A rig with a ``spec`` (a ``nbvjax.robots.RobotSpec``: a Panda, a user's robot) has it written beside
``rig.json`` as ``robot.toml`` (its URDF path relative to the recording), so that a replay rebuilds the
robot it ran on. Depths are what a real driver gives: whole millimetres. The recording rig hands the loop each frame as
it reads back from its PNG, so the recorded scan and its replay see the same bits, and a replay
reproduces the recorded model bit for bit. Poses and joints are JSON numbers (float64, exact).
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from nbvjax._checks import require
from nbvjax.io import read_depth_png
from nbvjax.recording import RecordingWriter, frame_file
from nbvjax.rig.protocol import Frames, GraspRequest, GraspResult, Look, Rig

__all__ = [
    "RIG_FORMAT",
    "RIG_INDEX",
    "RIG_ROBOT_SPEC",
    "RecordingRig",
    "grasp_request_from_json",
    "grasp_result_from_json",
]

RIG_FORMAT = "nbvjax.rig-recording"
RIG_VERSION = 1
RIG_INDEX = "rig.json"
RIG_ROBOT_SPEC = "robot.toml"


def _list(x) -> list:
    return np.asarray(x, np.float64).tolist()


def request_json(request: GraspRequest) -> dict:
    """A ``GraspRequest`` as JSON-able data."""
    d = dataclasses.asdict(request)
    d["q_arm"] = _list(request.q_arm)
    d["spread"], d["approach"] = float(request.spread), float(request.approach)
    d["overtravel"], d["max_backoff"] = float(request.overtravel), float(request.max_backoff)
    d["opening"] = None if request.opening is None else [float(v) for v in request.opening]
    return d


def grasp_request_from_json(d: dict) -> GraspRequest:
    """The inverse of ``request_json`` (a recording made before ``opening`` existed has none)."""
    opening = d.get("opening")
    return GraspRequest(
        **{**d, "q_arm": np.asarray(d["q_arm"], np.float64), "opening": None if opening is None else tuple(opening)}
    )


def result_json(result: GraspResult) -> dict:
    """A ``GraspResult`` as JSON-able data."""
    return dict(
        q_arm=_list(result.q_arm),
        T_world_hand=_list(result.T_world_hand),
        hand_q=_list(result.hand_q),
        touching=np.asarray(result.touching, bool).tolist(),
    )


def grasp_result_from_json(d: dict) -> GraspResult:
    """The inverse of ``result_json``."""
    return GraspResult(
        np.asarray(d["q_arm"], np.float64),
        np.asarray(d["T_world_hand"], np.float64),
        np.asarray(d["hand_q"], np.float64),
        np.asarray(d["touching"], bool),
    )


class RecordingRig:
    """Any ``Rig`` (``rig``), recorded into the directory ``out`` as it runs (module docstring).

    Forwards every call; the frames it hands back are the rig's, their depths in whole millimetres as
    read back from the recording. The rig's ``spec`` (its ``RobotSpec``, None for the bundled WAM) is
    recorded as ``RIG_ROBOT_SPEC`` and shown as this rig's own ``spec``. ``scan``: JSON-able data saved
    with the recording (the scan's config and object name, so that a replay can run the same scan).
    ``rig.json`` and ``index.json`` are rewritten at every ``checkpoint`` (the loop takes one after every
    step), so a scan cut short keeps a recording of what it did. Raises ValueError for an ``out`` that is
    not empty.
    """

    def __init__(self, rig: Rig, out: str | Path, *, scan: dict | None = None):
        require(isinstance(rig, Rig), f"rig must implement nbvjax.rig.Rig, got {type(rig).__name__}")
        self.inner = rig
        self.out = Path(out)
        self.robot, self.sensor = rig.robot, rig.sensor
        self.spec = getattr(rig, "spec", None)
        """The inner rig's ``RobotSpec`` (None: the bundled WAM), which the scan's robot parts come from."""
        self.table_z, self.q_home = float(rig.table_z), np.asarray(rig.q_home, np.float64)
        self.truth = getattr(rig, "truth", None)
        self.writer = RecordingWriter(self.out, rig.sensor.intrinsics, joint_names=rig.robot.joint_names)
        self.events: list[dict[str, Any]] = []
        self.scan = scan

    def _frame(self, depth, T_world_cam, q, time: float | None) -> np.ndarray:
        """Append one frame; the depth as it reads back (whole millimetres, float32 m)."""
        k = self.writer.num_frames
        self.writer.append(depth, T_world_cam, q, time=time, event=len(self.events))
        return read_depth_png(self.out / frame_file(k), self.writer.depth_scale)

    def look_at(self, target) -> Look:
        look = self.inner.look_at(target)
        depth = self._frame(look.depth, look.T_world_cam, self.q_home, None)
        self.events.append(dict(call="look_at", target=_list(target), frame=self.writer.num_frames - 1))
        return Look(depth, look.T_world_cam)

    def observe(self, q_from, q_to, rate_hz: float) -> Frames:
        frames = self.inner.observe(q_from, q_to, rate_hz)
        k0 = self.writer.num_frames
        depths = np.stack(
            [
                self._frame(d, T, q, float(t))
                for d, T, q, t in zip(frames.depths, frames.T_world_cams, frames.q, frames.times)
            ]
        )
        self.events.append(
            dict(
                call="observe",
                q_from=_list(q_from),
                q_to=_list(q_to),
                rate_hz=float(rate_hz),
                frames=[k0, len(frames)],
                T_world_hands=_list(frames.T_world_hands),
                frame_ids=np.asarray(frames.frame_ids, np.int64).tolist(),
            )
        )
        return dataclasses.replace(frames, depths=depths)

    def move(self, q_from, q_to) -> None:
        self.inner.move(q_from, q_to)
        self.events.append(dict(call="move", q_from=_list(q_from), q_to=_list(q_to)))

    def grasp(self, request: GraspRequest) -> GraspResult:
        result = self.inner.grasp(request)
        self.events.append(dict(call="grasp", request=request_json(request), result=result_json(result)))
        return result

    def release(self) -> None:
        self.inner.release()
        self.events.append(dict(call="release"))

    def place(self, q_place) -> None:
        self.inner.place(q_place)
        self.events.append(dict(call="place", q_place=_list(q_place)))

    def checkpoint(self) -> dict[str, Any]:
        """The inner rig's checkpoint; writes the recording so far."""
        self.flush()
        return self.inner.checkpoint()

    def restore(self, state: dict[str, Any] | None) -> None:
        require(
            state is None and not self.events,
            "a recording rig records one scan from its start: it cannot resume a saved one",
        )
        self.inner.restore(state)

    def flush(self) -> Path:
        """Write ``index.json`` and ``rig.json`` with what was recorded so far (atomically)."""
        self.writer.flush()
        if self.spec is not None and not (self.out / RIG_ROBOT_SPEC).is_file():
            self.spec.save(self.out / RIG_ROBOT_SPEC, header="The robot this recording was made on (nbvjax.rig).")
        doc = dict(
            format=RIG_FORMAT,
            version=RIG_VERSION,
            table_z=self.table_z,
            q_home=_list(self.q_home),
            joint_names=list(self.robot.joint_names),
            robot=None if self.spec is None else RIG_ROBOT_SPEC,
            scan=self.scan,
            events=self.events,
        )
        tmp = self.out / (RIG_INDEX + ".tmp")
        tmp.write_text(json.dumps(doc))
        os.replace(tmp, self.out / RIG_INDEX)
        return self.out
