"""Eye-in-hand (issue 19): a camera on the Panda's hand scans an object standing on the table.

References: forward kinematics (the planner's IK places the camera's link where the chosen camera pose
needs it), analytic areas (the surface a camera above the table sees of a box), the viewing geometry of
the candidate lattice, and the simulator's truth (the table is not fused into the model)."""

import dataclasses
import math

import numpy as np
import pytest
import trimesh
from test_planner import SENSOR, one_side_sphere

from nbvjax.components import split_components
from nbvjax.metrics import above_table_directions, evaluate, visible_from_outside
from nbvjax.raycast import surface_field
from nbvjax.robots import (
    PANDA_HOME,
    PANDA_WRIST_DEPTH_RANGE,
    PANDA_WRIST_OBJECT_XY,
    PANDA_WRIST_VIEW_RANGES,
    RobotSpec,
    bundled_spec_path,
    panda_wrist_camera_offset,
)
from nbvjax.scan import ScanConfig, Scanner
from nbvjax.views import EYE_IN_HAND_MIN_ELEVATION, EYE_IN_HAND_RANGES, above_table_view_directions


@pytest.fixture(scope="module")
def wrist() -> RobotSpec:
    return RobotSpec.load(bundled_spec_path("panda_wrist"))


def test_the_bundled_wrist_spec_is_panda_py_s(wrist):
    assert wrist.eye_in_hand and wrist.camera_link == "panda_hand" and wrist.camera_pose is None
    assert wrist.home == PANDA_HOME and wrist.object_xy == PANDA_WRIST_OBJECT_XY
    assert wrist.depth_range == PANDA_WRIST_DEPTH_RANGE and wrist.view_ranges == PANDA_WRIST_VIEW_RANGES
    assert wrist.sensor().min_range == PANDA_WRIST_DEPTH_RANGE[0]
    T = wrist.T_link_cam
    assert T is not None
    np.testing.assert_allclose(T, panda_wrist_camera_offset(), atol=1e-15)
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-15)
    np.testing.assert_array_equal(T[:3, 2], [0.0, 0.0, 1.0])  # it looks along the hand's approach axis
    assert set(wrist.camera_joints) == set(wrist.arm_joints)


def test_candidate_directions_are_all_cameras_above_the_table():
    d = above_table_view_directions(64)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    elevation = np.arcsin(-d[:, 2])  # the camera sits at centre - range * d
    assert elevation.min() >= EYE_IN_HAND_MIN_ELEVATION - 1e-12
    assert elevation.max() > math.radians(80)  # the cap is covered up to the top
    # equal areas per point: a quarter of the cap's height holds about a quarter of the directions
    z0 = -math.sin(EYE_IN_HAND_MIN_ELEVATION)
    assert abs(np.mean(d[:, 2] > z0 - (z0 + 1) / 4) - 0.25) < 0.03


def test_a_box_on_the_table_is_seen_all_but_its_base():
    """The truth surface a camera above the table sees of a box standing on it is all but its base (the
    analytic area fraction), and the model-side metrics use it."""
    box = trimesh.creation.box((0.08, 0.06, 0.15)).apply_translation((0, 0, 0.075))
    directions = above_table_directions([0.0, 0.0, 1.0], EYE_IN_HAND_MIN_ELEVATION)
    assert np.all(directions[:, 2] >= math.sin(EYE_IN_HAND_MIN_ELEVATION) - 1e-12)
    points, _ = trimesh.sample.sample_surface(box, 4000, seed=1)
    assert visible_from_outside(box, points).all()  # from anywhere, every face
    result = evaluate(box, box, 0.002, n_samples=20000, view_directions=directions)
    base = 0.08 * 0.06
    assert result["truth_visible"] == pytest.approx(1 - base / box.area, abs=0.01)
    assert result["coverage"] == 1.0 and result["fscore_2mm"] == 1.0
    with pytest.raises(ValueError, match="view_directions"):
        evaluate(box, box, 0.002, view_directions=np.zeros((0, 3)))
    with pytest.raises(ValueError, match="up"):
        above_table_directions([0.0, 0.0, 0.0], 0.2)


def test_surface_a_sensor_sees_only_too_obliquely_is_not_asked_for():
    """A flat inverted frustum (sides facing 70 deg below the horizon): its sides are in the line of sight
    of the lowest cameras above the table (15-20 deg) but at over 85 deg of incidence, beyond the sensor's
    75 deg; with ``max_incidence`` only its top counts (the analytic area fraction)."""
    a, b, h = 0.02, 0.02 + 0.01 * math.tan(math.radians(70)), 0.01
    corners = [(sx * w, sy * w, z) for w, z in ((a, 0.0), (b, h)) for sx in (-1, 1) for sy in (-1, 1)]
    frustum = trimesh.convex.convex_hull(np.array(corners))
    directions = above_table_directions([0.0, 0.0, 1.0], EYE_IN_HAND_MIN_ELEVATION)
    kw = dict(n_samples=20000, view_directions=directions)
    seen = evaluate(frustum, frustum, 0.002, **kw)["truth_visible"]
    steep = evaluate(frustum, frustum, 0.002, **kw, max_incidence=math.radians(75))["truth_visible"]
    top = (2 * b) ** 2 / frustum.area
    assert steep == pytest.approx(top, abs=0.01)
    assert seen > top + 0.2  # the sides' lines of sight exist
    with pytest.raises(ValueError, match="max_incidence"):
        evaluate(frustum, frustum, 0.002, max_incidence=0.5)


@pytest.mark.slow
def test_select_view_places_the_camera_link_around_an_object_standing_still(wrist):
    """With the object at rest (``T_root_obj``), the chosen joints put the camera (the hand link times its
    mount) where the chosen camera pose needs it (forward kinematics), and every direction's chosen
    candidate does so where it is reachable."""
    import jax.numpy as jnp

    from nbvjax.kinematics import link_poses
    from nbvjax.planner import select_view

    robot = wrist.load_robot()
    q0 = np.zeros(robot.num_joints, np.float32)
    q0[[robot.joint_index(j) for j in wrist.arm_joints]] = wrist.home
    T_root_obj = np.eye(4)
    T_root_obj[:3, 3] = (0.4, 0.0, 0.1)
    res = select_view(
        surface_field(one_side_sphere(), brick=4),
        SENSOR,
        robot,
        q0,
        T_root_obj=T_root_obj,
        directions=above_table_view_directions(16),
        n_rolls=4,
        ranges=EYE_IN_HAND_RANGES,
        camera_link="panda_hand",
        camera_offset=tuple(map(tuple, panda_wrist_camera_offset())),
        hand_link="panda_grasp",
        occluder_links=tuple(wrist.hand_links),
    )
    table = res.table
    reachable = np.flatnonzero(np.asarray(table.reachable))
    assert len(reachable) >= 8
    offset = panda_wrist_camera_offset()
    for k in reachable:
        T_hand = np.asarray(link_poses(robot, jnp.asarray(table.q[k]), ("panda_hand",))[0], np.float64)
        expected = T_root_obj @ np.asarray(table.T_obj_cam[k], np.float64)
        T_cam = T_hand @ offset
        np.testing.assert_allclose(T_cam[:3, 3], expected[:3, 3], atol=2e-3)
        np.testing.assert_allclose(T_cam[:3, :3], expected[:3, :3], atol=2e-2)
    with pytest.raises(ValueError, match="not both"):
        select_view(surface_field(one_side_sphere()), SENSOR, robot, q0, np.eye(4), T_root_obj=T_root_obj)


@pytest.mark.slow  # builds the wrist-camera rig (~10 s here)
def test_eye_in_hand_refuses_tracking_and_grasps(wrist):
    config = ScanConfig(grid=32, object_xy=PANDA_WRIST_OBJECT_XY, tracking=True)
    with pytest.raises(ValueError, match="config.tracking"):
        Scanner("box", config, robot=wrist)
    scanner = Scanner("box", dataclasses.replace(config, tracking=False), robot=wrist)
    assert scanner.table.center_xy == PANDA_WRIST_OBJECT_XY  # the default table lies under the object
    with pytest.raises(RuntimeError, match="never grasps"):
        scanner.rig.grasp(None)  # pyright: ignore[reportArgumentType]
    assert config.for_robot(wrist).ranges == PANDA_WRIST_VIEW_RANGES  # the spec's view_ranges
    no_ranges = dataclasses.replace(wrist, view_ranges=None)
    assert config.for_robot(no_ranges).ranges == EYE_IN_HAND_RANGES  # a camera on the arm without them
    assert scanner.rig.sensor.min_range == PANDA_WRIST_DEPTH_RANGE[0]  # the spec's depth camera
    assert scanner.planner.sensor is scanner.rig.sensor
    assert config.for_robot(None) == config


@pytest.mark.slow
def test_small_eye_in_hand_scan_models_the_object_and_not_the_table(wrist):
    """A short eye-in-hand scan of a box: the table below and around it is not in the model's object part
    (no observed vertex below the table top or outside the box's footprint), nothing stray but a speck, the
    model closes over the base it stands
    on (hole-filled), and what a camera above the table sees of the box is covered."""
    config = ScanConfig(grid=48, n_eval_samples=5000, max_views=8).for_robot(wrist)
    scanner = Scanner("box", config, robot=wrist)
    state = scanner.run()
    assert state.complete or state.stop_reason.startswith("view limit"), state.stop_reason
    assert len(state.views) >= 3 and state.grasps == []
    mesh = scanner.last_mesh
    assert mesh is not None
    voxel = float(state.fused().voxel_size)
    # The object part (nbvjax.components, what object_mesh.ply holds) is the box alone. Table noise that
    # leaves the band may fuse a stray speck apart from it: at most a few voxels, and still counted in the
    # metrics below, which read the whole mesh.
    parts = split_components(mesh, voxel)
    assert sum(c.observed_area for c in parts.stray) <= 4 * voxel**2, parts.stray
    part = parts.object_mesh
    observed = np.asarray(part.vertices)[~np.asarray(part.hole_filled)]
    T_mesh_model = scanner.truth.model_to_mesh(state.first_fused_frame())
    in_mesh = observed @ T_mesh_model[:3, :3].T + T_mesh_model[:3, 3]
    lo, hi = scanner.mesh.bounds
    assert in_mesh[:, 2].min() > -voxel  # nothing of the table
    assert np.all((in_mesh[:, :2] > lo[:2] - 2 * voxel) & (in_mesh[:, :2] < hi[:2] + 2 * voxel))
    result = scanner.truth.evaluate(mesh, voxel, 20000, state.first_fused_frame())
    assert result["truth_visible"] < 0.97  # the base is not asked for
    assert result["coverage"] > 0.97 and result["fscore_2mm"] > 0.9


@pytest.mark.slow
def test_an_eye_in_hand_scan_recorded_and_replayed_gives_the_same_model(wrist, tmp_path):
    """``--record`` then ``ReplayRig``: the replayed eye-in-hand scan fuses the same volume bit for bit."""
    from nbvjax.scan.run import replay_scan, run_scan

    config = ScanConfig(grid=48, n_directions=16, max_views=3, n_eval_samples=2000).for_robot(wrist)
    live = run_scan("box", config, robot=wrist, record=tmp_path / "rec")
    replay = replay_scan(tmp_path / "rec")
    a, b = live.state.fused(), replay.state.fused()
    for field in ("sdf", "weight", "empty"):
        np.testing.assert_array_equal(np.asarray(getattr(a, field)), np.asarray(getattr(b, field)), err_msg=field)
    assert len(replay.state.views) == len(live.state.views) == 3 and replay.state.grasps == []
