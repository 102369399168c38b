"""A robot the project has never seen (issue 19): a URDF whose collision geometry is meshes, with names no
code here knows, and a TOML spec written by the test, runs ``nbvjax scan --robot spec.toml`` end to end.

The URDF is the Panda's kinematics under new names (``arm7_...``), each collision capsule and box replaced
by an STL mesh of that shape (the form most published URDFs give), with the camera on the hand
(eye-in-hand). Reference: the scan's own summary (it ran, views were taken, the spec was recorded) and the
truth's metrics."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import trimesh

from nbvjax.cli import main
from nbvjax.kinematics import Robot
from nbvjax.robots import RobotSpec, bundled_spec_path, panda_urdf_text

pytestmark = pytest.mark.slow

_CYLINDER = re.compile(r'<cylinder radius="([0-9.e-]+)" length="([0-9.e-]+)"/>')
_BOX = re.compile(r'<box size="([0-9.e-]+) ([0-9.e-]+) ([0-9.e-]+)"/>')


def meshed_urdf(out: Path) -> Path:
    """The Panda URDF renamed (``panda`` -> ``arm7``), every collision primitive an STL file in
    ``out/meshes`` (a capsule for each capsule-cylinder, a box for each box); visuals dropped."""
    (out / "meshes").mkdir(parents=True)
    text = re.sub(r"\s*<visual>.*?</visual>", "", panda_urdf_text().replace("panda", "arm7"))
    count = iter(range(10_000))

    def write(mesh: trimesh.Trimesh) -> str:
        name = f"meshes/part{next(count)}.stl"
        mesh.export(out / name)
        return f'<mesh filename="{name}"/>'

    def capsule(m: re.Match) -> str:  # Robot.from_urdf reads a cylinder of length segment + 2 r as a capsule
        r, length = float(m.group(1)), float(m.group(2))
        return write(trimesh.creation.capsule(height=max(length - 2 * r, 1e-4), radius=r, count=[16, 16]))

    text = _CYLINDER.sub(capsule, text)
    text = _BOX.sub(lambda m: write(trimesh.creation.box([float(v) for v in m.groups()])), text)
    assert "<cylinder" not in text and "<box" not in text and "panda" not in text
    path = out / "arm7.urdf"
    path.write_text(text)
    return path


def test_a_robot_given_as_a_meshed_urdf_and_a_toml_scans_end_to_end(tmp_path):
    urdf = meshed_urdf(tmp_path / "robot")
    robot = Robot.from_urdf(urdf)
    assert int(np.asarray(robot.capsule_link).size) + int(np.asarray(robot.box_link).size) > 10  # meshes fitted
    wrist = RobotSpec.load(bundled_spec_path("panda_wrist")).to_dict()
    renamed = json.loads(json.dumps(wrist).replace("panda_", "arm7_"))
    renamed["urdf"] = "arm7.urdf"
    spec_path = RobotSpec.from_dict(renamed, base_dir=urdf.parent).save(urdf.parent / "arm7.toml")
    out = tmp_path / "run"
    status = main(
        ["scan", "--robot", str(spec_path), "--object", "box", "--max-views", "4", "--out", str(out), "--quiet"]
    )
    assert status == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["views"] >= 3 and summary["grasps"] == 0
    assert summary["coverage"] > 0.9 and summary["fscore_2mm"] > 0.9
    recorded = RobotSpec.load(out / "robot.toml")
    assert recorded.camera_link == "arm7_hand" and recorded.eye_in_hand
