"""The scan on the Franka Panda (issue 19, step 4): ``Scanner(obj, config, robot=spec)``, ``run_scan(...,
robot=spec)`` and ``nbvjax scan --robot``.

A small Panda scan (a 7 x 5 x 15 cm box, grid 48, 16 directions, 2 views, 1 grasp) completes with the grasp
held by both jaws and coverage measured against the true box; the run directory's ``robot.toml`` reads back
as the spec it ran on. The CLI resolves ``--robot`` (bundled names, a TOML path) and stops with exit status 2
and a message naming the key for a bad spec. The WAM's parts are unchanged when no spec is given.
"""

import dataclasses

import numpy as np
import pytest

from nbvjax import cli
from nbvjax.robots import RobotSpec, bundled_spec_path
from nbvjax.scan import ScanConfig
from nbvjax.scan.model import FUSION_LINKS
from nbvjax.scan.robot_links import scan_robot
from nbvjax.scan.run import ROBOT_SPEC, run_scan
from nbvjax.sim import Realism


@pytest.fixture(scope="module")
def panda():
    return RobotSpec.load(bundled_spec_path("panda"))


def small_config(panda, **settings) -> ScanConfig:
    """A small Panda scan (grid 48, the object where the spec stands it, 5,000 evaluation samples)."""
    return ScanConfig(grid=48, object_xy=tuple(panda.object_xy), n_eval_samples=5000, **settings)


def test_scan_robot_parts(panda):
    wam = scan_robot(None)
    assert wam.hand is None and wam.hand_link == "bhand_grasp" and wam.fusion_links == FUSION_LINKS
    assert wam.occluder_links is None and wam.camera_offset is None

    class _Rig:
        spec = panda
        robot = panda.load_robot()

    parts = scan_robot(_Rig())
    assert parts.hand is not None and parts.hand_link == "panda_grasp"
    assert parts.camera_link == "world"  # the fixed camera: the root link with its T_world_cam
    np.testing.assert_array_equal(np.asarray(parts.camera_offset), panda.T_world_cam)
    expected = set(panda.hand_links or ()) | {f"panda_link{i}" for i in range(8)}
    assert set(parts.fusion_links) == expected
    assert parts.occluder_links == tuple(panda.hand_links or ()) + ("panda_link5", "panda_link6", "panda_link7")
    q = parts.with_fingers(_Rig.robot, np.zeros(_Rig.robot.num_joints), np.array([0.03, 0.03]))
    assert q[_Rig.robot.joint_index("panda_finger_joint1")] == pytest.approx(0.03)
    assert parts.spread([0.03, 0.03]) == 0.0


@pytest.mark.slow
def test_small_panda_scan_holds_and_reports_coverage(panda, tmp_path):
    config = small_config(panda, n_directions=16, max_views=2, max_grasps=1)
    result = run_scan("box", config, out=tmp_path / "run", robot=panda)
    state = result.state
    assert len(state.grasps) == 1 and np.asarray(state.grasps[0].hand_q).shape == (2,)
    assert len(state.views) == 2
    assert 0.3 < result.metrics["coverage"] <= 1.0
    assert RobotSpec.load(tmp_path / "run" / ROBOT_SPEC) == panda


@pytest.mark.slow
def test_panda_scan_regrasps_with_the_jaw_planner(panda):
    """Two grasps: the re-grasp planned on the partial model (``jaw_candidate_grasps``) holds and the model
    covers the box (about 5 minutes here)."""
    config = small_config(panda, n_directions=24, max_views=9, max_views_per_grasp=6, max_grasps=2)
    result = run_scan("box", config, robot=panda)
    state = result.state
    assert [g.mode for g in state.grasps] == ["side", "regrasp"] and state.grasps_not_held == 0
    regrasp = state.grasps[1]
    assert regrasp.chosen is not None
    assert 0 < regrasp.candidates[regrasp.chosen].stability <= 1  # the jaw planner's antipodal score
    assert result.metrics["coverage"] >= 0.95


def test_cli_robot_argument(panda, tmp_path, monkeypatch, capsys):
    seen = {}

    def fake_run_scan(obj, config, **kw):
        seen.update(kw, config=config)
        raise ValueError("stop here")  # the CLI reports it as bad input (exit status 2)

    monkeypatch.setattr("nbvjax.scan.run_scan", fake_run_scan)
    assert cli.main(["scan", "--robot", "panda", "--out", str(tmp_path / "a"), "--quiet"]) == 2
    assert seen["robot"] == panda and seen["config"].object_xy == tuple(panda.object_xy)
    seen.clear()
    assert cli.main(["scan", "--out", str(tmp_path / "b"), "--quiet"]) == 2
    assert seen["robot"] is None  # wam: the bundled WAM as before specs
    seen.clear()
    assert cli.main(["scan", "--robot", str(bundled_spec_path("panda")), "--out", str(tmp_path / "c")]) == 2
    assert seen["robot"] == panda


def test_cli_bad_robot_names_the_key(panda, tmp_path, capsys):
    text = bundled_spec_path("panda").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text("\n".join(l for l in text.splitlines() if not l.startswith("hand =")) + "\n")
    (tmp_path / "panda.urdf").write_text(panda.urdf.read_text())
    assert cli.main(["scan", "--robot", str(bad), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert "'hand'" in err and "missing" in err
    assert cli.main(["scan", "--robot", "kuka", "--out", str(tmp_path / "run")]) == 2
    assert "--robot" in capsys.readouterr().err
    with pytest.raises(ValueError, match="robot"):
        run_scan("box", ScanConfig(), robot="panda")


@pytest.mark.slow
def test_small_panda_scan_tracks_on_the_realistic_rig(panda):
    """Tracking on another robot (issue 18 on the rig of issue 19): the realistic rig draws its joint offsets
    on the Panda's own arm joints, its jaw grasp slips, its sensor has the artefacts; the tracker composes
    the Panda's fixed camera (the root link with ``camera_pose``) and holds the Panda's links out of the
    model. The fused poses then stay within a millimetre or so of the truth, where the readings alone put
    them several millimetres off (about 5 minutes here: 0.54 mm against 3.66 mm, hand 0.54 against 11.9)."""
    config = small_config(panda, n_directions=16, max_views=2, max_grasps=1, realism=Realism.realistic(), tracking=True)
    tracked = run_scan("box", config, robot=panda)
    assert len(tracked.state.views) == 2 and tracked.metrics["frames_rejected"] <= 2
    untracked = run_scan("box", dataclasses.replace(config, tracking=False), robot=panda)
    assert untracked.metrics["pose_error_mm"] > 2.5 and untracked.metrics["hand_error_mm"] > 6.0  # it matters
    assert tracked.metrics["pose_error_mm"] < 1.5 and tracked.metrics["hand_error_mm"] < 3.0, tracked.metrics
