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


def test_a_recording_of_another_robot_replays_on_that_robot(tmp_path):
    """A rig with a spec (the bundled Panda) is recorded with it: the replay rebuilds the Panda (its joints,
    its spec, so its hand and links) and answers the recorded look with the recorded depth; the WAM's
    recordings name no spec."""
    from nbvjax.rig import RecordingRig
    from nbvjax.rig.record import RIG_ROBOT_SPEC
    from nbvjax.robots import RobotSpec, bundled_spec_path

    panda = RobotSpec.load(bundled_spec_path("panda"))
    rig = RecordingRig(SimRig("box", object_xy=tuple(panda.object_xy), object_yaw=0.0, spec=panda), tmp_path / "rec")
    assert rig.spec == panda
    target = np.array([*panda.object_xy, 0.05])
    look = rig.look_at(target)
    rig.flush()
    assert json.loads((tmp_path / "rec" / "rig.json").read_text())["robot"] == RIG_ROBOT_SPEC
    replay = ReplayRig(tmp_path / "rec")
    assert replay.spec == panda
    assert tuple(replay.robot.joint_names) == tuple(panda.load_robot().joint_names)
    again = replay.look_at(target)
    np.testing.assert_array_equal(again.depth, look.depth)
    np.testing.assert_array_equal(again.T_world_cam, look.T_world_cam)
    wam = RecordingRig(SimRig(OBJECT, object_xy=(0.6, 0.15), object_yaw=0.0), tmp_path / "wam")
    wam.look_at([0.6, 0.15, 0.05])
    wam.flush()
    assert json.loads((tmp_path / "wam" / "rig.json").read_text())["robot"] is None
    assert ReplayRig(tmp_path / "wam").spec is None
    (tmp_path / "rec" / RIG_ROBOT_SPEC).unlink()
    with pytest.raises(ValueError, match="robot spec is missing"):
        ReplayRig(tmp_path / "rec")


@pytest.mark.slow  # two small Panda scans (~2 min here)
def test_a_panda_scan_recorded_and_replayed_gives_the_same_model(tmp_path):
    from nbvjax.robots import RobotSpec, bundled_spec_path
    from nbvjax.scan import ScanConfig
    from nbvjax.scan.run import replay_scan, run_scan

    panda = RobotSpec.load(bundled_spec_path("panda"))
    config = ScanConfig(
        grid=48, n_directions=16, max_views=2, max_grasps=1, object_xy=tuple(panda.object_xy), n_eval_samples=2000
    )
    live = run_scan("box", config, robot=panda, record=tmp_path / "rec")
    replay = replay_scan(tmp_path / "rec")
    a, b = live.state.fused(), replay.state.fused()
    for field in ("sdf", "weight", "empty"):
        np.testing.assert_array_equal(np.asarray(getattr(a, field)), np.asarray(getattr(b, field)), err_msg=field)
    assert len(replay.state.views) == len(live.state.views) == 2
