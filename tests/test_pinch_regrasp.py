"""A pinch re-grasp is executed as a pinch (``GraspSteps._pick_up``, ``SimRig.grasp``). Reference: the request
the loop hands its rig (a spy in place of the rig's grasp) and the arguments the simulator's pinch approach
receives (a spy in place of ``pinch_from_above``): a pinch comes with the guarded approach and its own spread,
any other re-grasp closes where it was planned."""

from __future__ import annotations

import numpy as np
import pytest
from scan_fixture import OBJECT, SMALL_SETTINGS

import nbvjax.sim.world as world
from nbvjax.rig.protocol import GraspRequest, GraspResult
from nbvjax.scan import ScanConfig, Scanner
from nbvjax.scan.grasp_steps import APPROACH_OVERTRAVEL, APPROACH_STANDOFF, MAX_BACKOFF


@pytest.fixture(scope="module")
def scanner():
    return Scanner(OBJECT, ScanConfig(**SMALL_SETTINGS))


@pytest.mark.parametrize("mode", ["pinch", "regrasp"])
def test_the_loop_sends_a_pinch_with_the_guarded_approach(scanner, monkeypatch, mode):
    state = scanner.new_state()
    sent: list[GraspRequest] = []

    def nothing_held(request: GraspRequest) -> GraspResult:
        sent.append(request)
        return GraspResult(np.asarray(request.q_arm), np.eye(4), np.zeros(4), np.zeros(3, bool))

    monkeypatch.setattr(scanner.rig, "grasp", nothing_held)
    q = np.asarray(scanner.rig.q_home, np.float64)
    assert scanner._pick_up(state, q, 0.31, mode) is None and state.grasps_not_held == 1
    (request,) = sent
    assert request.mode == mode and request.spread == pytest.approx(0.31)
    np.testing.assert_array_equal(request.q_arm, q)
    guarded = (APPROACH_STANDOFF, APPROACH_OVERTRAVEL, MAX_BACKOFF) if mode == "pinch" else (0.0, 0.0, 0.0)
    assert (request.approach, request.overtravel, request.max_backoff) == guarded
    assert APPROACH_STANDOFF > 0


def test_the_simulator_pinches_at_the_requested_spread(scanner, monkeypatch):
    rig = scanner.rig
    seen: list[tuple] = []

    def spy(*args, **kwargs):
        seen.append(args + tuple(kwargs.values()))
        return None  # no height pinches: the hand closes where it was commanded

    monkeypatch.setattr(world, "pinch_from_above", spy)
    rig.restore(None)
    request = GraspRequest(q_arm=rig.q_home, spread=0.27, approach=0.05, overtravel=0.02, mode="pinch")
    result = rig.grasp(request)
    rig.release()
    assert len(seen) == 1 and seen[0][-1] == pytest.approx(0.27)
    assert not result.holds  # the hand at home, far above the object
