"""A recorded scan played back as a rig: :class:`ReplayRig` (the layout: ``nbvjax.rig.record``).

The loop is deterministic: given the same frames and grasp outcomes it asks for the same moves in the
same order, so a replay answers every call with what the rig recorded for it. It checks that each
call is the one recorded, with the same arguments (bit for bit), and raises :class:`ReplayDiverged`
naming the call otherwise (another scan config, another code version). There is no ground truth.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from nbvjax._checks import require
from nbvjax.io import read_json
from nbvjax.recording import read_recording
from nbvjax.rig.protocol import Frames, GraspRequest, GraspResult, Look
from nbvjax.rig.record import RIG_FORMAT, RIG_INDEX, grasp_result_from_json, request_json
from nbvjax.robots import spec_sensor
from nbvjax.sensor import DepthSensor

__all__ = ["ReplayDiverged", "ReplayRig"]


class ReplayDiverged(ValueError):
    """The loop asked a replay for something other than what was recorded."""


class ReplayRig:
    """The rig recorded in ``directory`` (a ``RecordingRig``'s output), played back.

    ``robot``: the robot model (``nbvjax.kinematics.Robot``; default the robot of the recording's
    ``robot.toml`` where it has one, else the bundled WAM + BarrettHand; it must have the recording's joint
    names). ``spec``: the recording's ``RobotSpec`` (None: the WAM), which the scan's robot parts come
    from. ``sensor``: the sensor model the planner uses (default the PrimeSense model; its intrinsics must
    be the recording's). ``scan``: what the recording says the scan was (its config and object name; None
    when not recorded). Raises ValueError naming the file for a missing or malformed recording.
    """

    def __init__(self, directory: str | Path, *, robot=None, sensor: DepthSensor | None = None):
        self.directory = Path(directory)
        index = self.directory / RIG_INDEX
        require(index.is_file(), f"{str(index)!r} does not exist: not a recorded scan (nbvjax scan --record)")
        doc = read_json(index)
        require(
            isinstance(doc, dict) and doc.get("format") == RIG_FORMAT and isinstance(doc.get("events"), list),
            f"{str(index)!r} is not an {RIG_FORMAT} file (format and events)",
        )
        self.recording = read_recording(self.directory)
        self.spec = self._recorded_spec(doc.get("robot"))
        if robot is None:
            from nbvjax.kinematics import Robot
            from nbvjax.robots import wam_bhand_urdf_path

            robot = Robot.from_urdf(wam_bhand_urdf_path()) if self.spec is None else self.spec.load_robot()
        self.robot = robot
        require(
            tuple(doc["joint_names"]) == tuple(robot.joint_names),
            f"{str(index)!r}: the recording's joints {doc['joint_names']} are not the robot's "
            f"{list(robot.joint_names)}",
        )
        self.sensor = spec_sensor(self.spec) if sensor is None else sensor
        mine, theirs = self.sensor.intrinsics, self.recording.intrinsics
        require(
            all(
                float(getattr(mine, k)) == float(getattr(theirs, k))
                for k in ("fx", "fy", "cx", "cy", "width", "height")
            ),
            f"{str(self.directory)!r}: the recording's intrinsics {theirs} are not the sensor model's {mine}",
        )
        self.table_z = float(doc["table_z"])
        self.q_home = np.asarray(doc["q_home"], np.float64)
        self.scan: dict | None = doc.get("scan")
        self.events: list[dict[str, Any]] = doc["events"]
        self.cursor = 0

    def _recorded_spec(self, name):
        """The ``RobotSpec`` the recording names (``rig.json``'s ``robot``), or None (the bundled WAM)."""
        if name is None:
            return None
        from nbvjax.robots import RobotSpec

        path = self.directory / str(name)
        require(isinstance(name, str) and path.is_file(), f"{str(path)!r}: the recording's robot spec is missing")
        return RobotSpec.load(path)

    def _next(self, call: str, **arguments) -> dict[str, Any]:
        """The next recorded event, checked to be ``call`` with these ``arguments`` (JSON-equal)."""
        k = self.cursor
        if k >= len(self.events):
            raise ReplayDiverged(f"replay: the loop asked for {call} after the {len(self.events)} recorded events")
        event = self.events[k]
        if event["call"] != call:
            raise ReplayDiverged(f"replay: event {k} is {event['call']}, the loop asked for {call}")
        for name, value in arguments.items():
            if json.loads(json.dumps(value)) != event[name]:
                raise ReplayDiverged(f"replay: event {k} ({call}) was recorded with another {name}")
        self.cursor += 1
        return event

    def look_at(self, target) -> Look:
        event = self._next("look_at", target=np.asarray(target, np.float64).tolist())
        k = int(event["frame"])
        return Look(self.recording.depths[k], self.recording.T_world_cams[k])

    def observe(self, q_from, q_to, rate_hz: float) -> Frames:
        event = self._next(
            "observe",
            q_from=np.asarray(q_from, np.float64).tolist(),
            q_to=np.asarray(q_to, np.float64).tolist(),
            rate_hz=float(rate_hz),
        )
        k0, n = (int(v) for v in event["frames"])
        rec = self.recording
        return Frames(
            rec.times[k0 : k0 + n].copy(),
            rec.q[k0 : k0 + n].copy(),
            rec.depths[k0 : k0 + n],
            rec.T_world_cams[k0 : k0 + n].copy(),
            np.asarray(event["T_world_hands"], np.float64).reshape(n, 4, 4),
            np.asarray(event["frame_ids"], np.int64),
        )

    def move(self, q_from, q_to) -> None:
        self._next("move", q_from=np.asarray(q_from, np.float64).tolist(), q_to=np.asarray(q_to, np.float64).tolist())

    def grasp(self, request: GraspRequest) -> GraspResult:
        return grasp_result_from_json(self._next("grasp", request=request_json(request))["result"])

    def release(self) -> None:
        self._next("release")

    def place(self, q_place) -> None:
        self._next("place", q_place=np.asarray(q_place, np.float64).tolist())

    def checkpoint(self) -> dict[str, Any]:
        return dict(cursor=self.cursor)

    def restore(self, state: dict[str, Any] | None) -> None:
        self.cursor = 0 if state is None else int(state["cursor"])
