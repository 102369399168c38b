"""The Rig protocol (issue 19): a scan recorded as it runs (``nbvjax.rig.RecordingRig``) and played back
through ``nbvjax.rig.ReplayRig`` gives the same model bit for bit, without any ground truth; a replay
asked for something that was not recorded says so; the simulated rig satisfies the protocol."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scan_fixture import OBJECT

from nbvjax.rig import GraspRequest, ReplayDiverged, ReplayRig, Rig
from nbvjax.sim.world import SimRig


@pytest.fixture(scope="module")
def recorded(small_scan_result):
    """The session's short scan (``scan_fixture``), recorded as it ran."""
    return small_scan_result.out.parent, small_scan_result


def test_the_simulated_and_replayed_rigs_are_rigs(recorded):
    root, _ = recorded
    assert isinstance(SimRig(OBJECT, object_xy=(0.6, 0.15), object_yaw=0.0), Rig)
    assert isinstance(ReplayRig(root / "recording"), Rig)


def test_a_replay_reproduces_the_recorded_model_bit_for_bit(recorded):
    from nbvjax.scan.run import replay_scan

    root, live = recorded
    calls = [e["call"] for e in json.loads((root / "recording" / "rig.json").read_text())["events"]]
    # the recording holds the whole conversation: two looks, a guarded grasp, moves, a put-down, a re-grasp
    assert calls[:3] == ["look_at", "look_at", "grasp"] and "place" in calls and calls.count("grasp") >= 2
    assert len(live.state.grasps) == 2 and len(live.state.views) >= 2
    replay = replay_scan(root / "recording", out=root / "replayed")
    a, b = live.state.fused(), replay.state.fused()
    for field in ("sdf", "weight", "empty"):
        np.testing.assert_array_equal(np.asarray(getattr(a, field)), np.asarray(getattr(b, field)), err_msg=field)
    np.testing.assert_array_equal(live.mesh.vertices, replay.mesh.vertices)
    assert [v.T_obj_cam.tolist() for v in live.state.views] == [v.T_obj_cam.tolist() for v in replay.state.views]
    assert replay.state.stop_reason == live.state.stop_reason and replay.state.object_name == live.state.object_name
    # no truth in a recording: the replay's summary has no metrics against it
    assert live.metrics["coverage"] is not None and replay.metrics.get("coverage") is None


def test_a_replay_asked_for_another_scan_says_where_it_diverged(recorded):
    root, _ = recorded
    rig = ReplayRig(root / "recording")
    with pytest.raises(ReplayDiverged, match="event 0 .*look_at.* another target"):
        rig.look_at([0.0, 0.0, 0.0])
    rig.restore(None)
    with pytest.raises(ReplayDiverged, match="event 0 is look_at, the loop asked for grasp"):
        rig.grasp(GraspRequest(np.zeros(rig.robot.num_joints), 0.0))


def test_a_recording_directory_that_is_not_one_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="not a recorded scan"):
        ReplayRig(tmp_path)
    (tmp_path / "rig.json").write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        ReplayRig(tmp_path)


def test_the_cli_replays_a_recording_and_refuses_mixed_flags(recorded, tmp_path, capsys):
    from nbvjax.cli import main

    root, live = recorded
    assert main(["scan", "--replay", str(root / "recording"), "--out", str(tmp_path / "again"), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "no ground truth" in out and live.state.object_name in out
    summary = json.loads((tmp_path / "again" / "summary.json").read_text())
    assert summary["views"] == len(live.state.views) and summary["coverage"] is None
    assert main(["scan", "--replay", str(root / "recording"), "--object", "box"]) == 2
    assert "not with --object" in capsys.readouterr().err
    assert main(["scan", "--replay", str(tmp_path / "missing")]) == 2
    assert "not a recorded scan" in capsys.readouterr().err
