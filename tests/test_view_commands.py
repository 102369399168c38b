"""With tracking, views are planned where the robot believes its joints are and commanded through the
estimated joint offsets (``Scanner.believed_joints``, ``GraspSteps._commanded``).

The arm's readings are off the true joints by per-scan offsets (``nbvjax.sim.realism``); tracking
estimates them (``ArmCalibration.offsets``) and places the held object at the corrected joints. A view's
IK must then start from the corrected joints and its answer be commanded less the offsets, or the camera
lands about 1.5 cm (at the hand) from the view that was planned.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scan_fixture import OBJECT, SMALL_SETTINGS

from nbvjax.scan import ScanConfig, Scanner
from nbvjax.sim import Realism
from nbvjax.tracking.articulated import commanded_joints, corrected_joints


class _Stop(Exception):
    """Raised by the spy once the view's command is known (the move itself is not needed)."""


def test_a_tracked_view_is_planned_at_the_corrected_joints_and_commanded_less_the_offsets(monkeypatch):
    config = dataclasses.replace(
        ScanConfig(), **SMALL_SETTINGS, realism=Realism(arm_joint_offset_sigma_rad=0.0185), tracking=True
    )
    scanner = Scanner(OBJECT, config)
    state = scanner.new_state()
    scanner.step(state)  # the initial grasp: the arm's estimate exists, with zero offsets
    assert state.phase == "views" and state.arm_calibration is not None
    calib = state.calibration()
    offsets = np.where(np.arange(len(calib.joints)) % 2 == 0, 0.02, -0.015)  # as if tracking had found them
    calib = dataclasses.replace(calib, offsets=offsets)
    state.arm_calibration = calib.to_json()
    robot, readings = scanner.robot, state.joints()

    seen: dict = {}
    plan = scanner.planner.view

    def spy_plan(st, t_q, q_current=None, **kwargs):
        seen["q_current"] = np.asarray(q_current, np.float64)
        seen["selection"] = plan(st, t_q, q_current, **kwargs)
        return seen["selection"]

    def spy_observe(q_from, q_to, rate):
        seen["q_from"], seen["q_to"] = np.asarray(q_from, np.float64), np.asarray(q_to, np.float64)
        raise _Stop

    monkeypatch.setattr(scanner.planner, "view", spy_plan)
    monkeypatch.setattr(scanner.rig, "observe", spy_observe)
    with pytest.raises(_Stop):
        scanner.step(state)

    cols = [robot.joint_index(name) for name in calib.joints]
    # Planned from the corrected joints: the readings plus the offsets.
    np.testing.assert_allclose(seen["q_current"][cols], readings[cols] + offsets, atol=1e-12)
    # The move starts at the readings and is commanded a candidate's joints less the offsets.
    np.testing.assert_array_equal(seen["q_from"], readings)
    table = seen["selection"].table
    believed = corrected_joints(robot, calib, seen["q_to"])
    match = np.flatnonzero(np.all(np.abs(np.asarray(table.q, np.float64) - believed) < 1e-6, axis=1))
    assert len(match) == 1, "the commanded readings plus the offsets are not one of the planned candidates"
    planned = np.asarray(table.q[match[0]], np.float64)
    np.testing.assert_allclose(seen["q_to"], commanded_joints(robot, calib, planned), atol=1e-12)
    assert np.max(np.abs(seen["q_to"][cols] - planned[cols])) > 0.01  # the offsets were taken off
