"""Where a put-down object came to rest (``nbvjax.scan.relocation``). Reference: a box rendered standing on a
table at a known pose a few millimetres and degrees from where the robot believes it is; the look registered to
the box's model must find the known pose, and a look at an empty table must leave the belief as it was."""

from __future__ import annotations

import math

import numpy as np
import pytest
from analytic import look_at_matrix
from scipy.spatial.transform import Rotation
from test_tracking import BOX, CENTRE, CONFIG, SENSOR, box_model, pose_error  # noqa: F401 (box_model: a fixture)

from nbvjax.scan.relocation import above_table, relocate
from nbvjax.sim import Room, make_scene, render
from nbvjax.sim.scene import Table

TABLE = Table(top_z=0.0, center_xy=(0.0, 0.0), size=(1.0, 1.0))
ROOM = Room(center=(0.0, 0.0, 0.5), half_extents=(2.0, 2.0, 2.0))
T_WORLD_CAM = look_at_matrix(np.array([-0.45, -0.2, 0.55]), CENTRE)  # looking down at the table, 0.75 m away


def settled(dx: float, dy: float, yaw_deg: float) -> np.ndarray:
    """T_world_obj of the box after it slid by (dx, dy) m and turned by ``yaw_deg`` about the vertical
    through its centre (the box's model frame is the world's when nothing moved)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix()
    c = np.array([CENTRE[0], CENTRE[1], 0.0])
    T[:3, 3] = c + np.array([dx, dy, 0.0]) - T[:3, :3] @ c
    return T


def look(T_world_obj, obj=BOX) -> np.ndarray:
    scene = make_scene(obj, T_WORLD_CAM, T_world_obj=T_world_obj, table=TABLE, room=ROOM)
    return render(scene, SENSOR, noise=False).depth


def test_above_table_removes_the_table_and_keeps_the_object():
    depth = look(np.eye(4))
    kept = above_table(depth, T_WORLD_CAM, SENSOR, 0.0)
    table_only = above_table(depth, T_WORLD_CAM, SENSOR, 0.2)
    # the box's pixels: where the table plane's depth (the ray meeting z = 0) lies behind what was seen
    intr = SENSOR.intrinsics
    u, v = np.meshgrid(np.arange(intr.width), np.arange(intr.height))
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u, float)], -1)
    d_world = rays @ T_WORLD_CAM[:3, :3].T
    z_plane = -T_WORLD_CAM[2, 3] / d_world[..., 2]  # z-depth where each ray meets the table's plane
    on_box = (depth > 0) & (depth < z_plane - 0.01)
    assert on_box.sum() > 200
    np.testing.assert_array_equal(kept[on_box & (depth < z_plane - 0.02)], depth[on_box & (depth < z_plane - 0.02)])
    assert not np.any(kept[(depth > 0) & (np.abs(depth - z_plane) < 1e-3)])  # the table top is gone
    assert not np.any(table_only)  # nothing of the 11 cm box reaches 20 cm


@pytest.mark.parametrize(("dx", "dy", "yaw"), [(0.005, -0.003, 4.0), (-0.008, 0.006, -6.0)])
def test_a_settled_box_is_found_where_it_came_to_rest(box_model, dx, dy, yaw):  # noqa: F811
    truth = settled(dx, dy, yaw)
    found = relocate(box_model, look(truth), T_WORLD_CAM, np.eye(4), SENSOR, 0.0, config=CONFIG, seed=1)
    assert found.accepted and found.converged, found.to_json()
    translation, rotation = pose_error(found.T_world_obj, truth)
    assert translation < 1e-3 and rotation < 0.3, (translation, rotation, found.to_json())
    moved = math.hypot(dx, dy) * 1e3
    assert abs(found.moved_mm - moved) < 1.0 and abs(found.moved_deg - abs(yaw)) < 0.3


def test_an_empty_table_leaves_the_belief(box_model):  # noqa: F811
    gone = np.eye(4)
    gone[0, 3] = 5.0  # the box is far out of the look: only the table is seen
    believed = settled(0.002, 0.0, 1.0)
    found = relocate(box_model, look(gone), T_WORLD_CAM, believed, SENSOR, 0.0, config=CONFIG)
    assert not found.accepted and found.pixels == 0
    np.testing.assert_array_equal(found.T_world_obj, believed)


def test_bad_input_raises(box_model):  # noqa: F811
    depth = look(np.eye(4))
    with pytest.raises(ValueError, match="depth"):
        relocate(box_model, depth[:-1], T_WORLD_CAM, np.eye(4), SENSOR, 0.0, config=CONFIG)
    bad = np.eye(4)
    bad[0, 3] = np.nan
    with pytest.raises(ValueError, match="T_world_obj_believed"):
        relocate(box_model, depth, T_WORLD_CAM, bad, SENSOR, 0.0, config=CONFIG)
    with pytest.raises(ValueError, match="T_world_cam"):
        relocate(box_model, depth, T_WORLD_CAM[:3], np.eye(4), SENSOR, 0.0, config=CONFIG)


@pytest.mark.slow  # a tracked scan's first grasp and view, then the look: 330 s here with other jobs running
def test_a_scan_finds_its_put_down_object_where_it_settled(monkeypatch):
    """The loop's side (``Scanner._relocate``): the pill bottle, put down after its first view, settles 6 mm
    and 4 degrees from where the hand let go of it (a known settle, patched into the simulator); the
    look and the registration bring the robot's belief to within 1.5 mm of the truth at the bottle's
    centre (the truth is read here, by the test, never by the loop)."""
    import dataclasses

    from scan_fixture import OBJECT, SMALL_SETTINGS

    import nbvjax.sim.world as world
    from nbvjax.scan import ScanConfig, Scanner
    from nbvjax.sim import Realism

    settle = settled(0.005, -0.0033, 4.0)
    settle[:3, 3] = (0.005, -0.0033, 0.0)  # the rig applies it about the object's own vertical
    monkeypatch.setattr(world, "sample_settle", lambda realism, rng: settle)
    config = dataclasses.replace(ScanConfig(), **SMALL_SETTINGS, realism=Realism(settle_translation_sigma_m=1e-3))
    config = dataclasses.replace(config, tracking=True)
    scanner = Scanner(OBJECT, config)
    state = scanner.new_state()
    scanner.step(state)  # the initial grasp
    scanner.step(state)  # a view: the model the look is registered to
    truth = scanner.truth
    assert truth is not None and state.volume is not None
    T_model_mesh = np.linalg.inv(truth.model_to_mesh(state.first_fused_frame()))
    centre = np.asarray(scanner.rig.mesh.centroid, np.float64)

    def error_mm() -> float:
        true_centre = scanner.rig.T_world_obj_rest @ np.append(centre, 1.0)
        believed_centre = state.rest_pose() @ T_model_mesh @ np.append(centre, 1.0)
        return float(np.linalg.norm(true_centre[:3] - believed_centre[:3]) * 1e3)

    q_place = np.asarray(state.grasps[-1].q_grasp, np.float64)
    scanner._put_down(state, q_place)
    before = error_mm()
    scanner._relocate(state, q_place)
    after = error_mm()
    record = state.relocations[-1]
    assert record["accepted"] and record["grasp"] == 0, record
    assert before > 4.0 and after < 1.5, (before, after, record)
