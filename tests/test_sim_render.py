"""Noise-free rendering against analytic depth (plane, sphere), projector shadow of a step, dropouts, labels."""

import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from analytic import look_at_matrix, sphere_depth
from sim_analytic import plane_depth, plane_incidence, step_shadow_band, tilted_plane_pose

from nbvjax.geometry import Boxes, Occluder
from nbvjax.sensor import DepthSensor
from nbvjax.sim import (
    GRAZING,
    HAND,
    MISS,
    OBJECT,
    OUT_OF_RANGE,
    ROOM,
    SHADOW,
    TABLE,
    VALID,
    Room,
    Table,
    make_scene,
    render,
)

SENSOR = DepthSensor.primesense()
INTR = SENSOR.intrinsics


def _slab(size=6.0):
    """A slab whose top face is the world plane z = 0."""
    return trimesh.creation.box(
        extents=[size, size, 0.02], transform=trimesh.transformations.translation_matrix([0, 0, -0.01])
    )


@pytest.mark.parametrize("distance,tilt", [(0.8, 0.0), (1.3, np.radians(40.0))])
def test_plane_matches_analytic_depth(distance, tilt):
    T_world_cam = tilted_plane_pose(distance, tilt)
    scene = make_scene(_slab(), T_world_cam, T_world_obj=np.eye(4), table=None, room=None)
    frame = render(scene, SENSOR, noise=False)
    T_cam_world = np.linalg.inv(T_world_cam)
    n_cam = T_cam_world[:3, :3] @ np.array([0.0, 0.0, 1.0])
    offset = n_cam @ T_cam_world[:3, 3]
    ref = plane_depth(n_cam, offset, INTR)
    theta = plane_incidence(n_cam, INTR)
    expect_valid = (
        np.isfinite(ref) & (ref >= SENSOR.min_range) & (ref <= SENSOR.max_range) & (theta <= SENSOR.max_incidence)
    )
    valid = frame.depth > 0
    assert valid.sum() > 0.9 * INTR.width * INTR.height
    np.testing.assert_array_equal(valid, expect_valid)
    err = np.abs(frame.depth[valid] - ref[valid])
    assert err.max() <= 1e-4, err.max()
    assert np.all(frame.labels == OBJECT)
    np.testing.assert_allclose(frame.incidence[valid], theta[valid], atol=1e-4)


def test_sphere_matches_analytic_depth():
    radius, centre = 0.1, np.array([0.0, 0.0, 0.1])
    sphere = trimesh.creation.icosphere(subdivisions=6, radius=radius)
    sphere.apply_translation(centre)
    T_obj_cam = look_at_matrix([0.3, -0.6, 0.4], centre)
    scene = make_scene(sphere, T_obj_cam, T_world_obj=np.eye(4), table=None, room=None)
    frame = render(scene, SENSOR, noise=False)
    ref = sphere_depth(T_obj_cam, centre, radius, INTR)
    both = (frame.depth > 0) & (ref > 0)
    assert both.sum() > 10000
    err = np.abs(frame.depth[both] - ref[both])
    assert err.max() <= 1e-4, err.max()
    # Every pixel missing the sphere has no depth (no background), and rim pixels drop out as grazing.
    assert np.all(frame.status[ref == 0] == MISS)
    rim = (ref > 0) & (frame.status == GRAZING)
    assert rim.sum() > 100


def test_step_casts_projector_shadow_where_geometry_predicts():
    floor_z, height = 1.2, 0.3
    floor = trimesh.creation.box(
        extents=[6, 6, 0.02], transform=trimesh.transformations.translation_matrix([0, 0, floor_z + 0.01])
    )
    step = trimesh.creation.box(
        extents=[2.0, 6, height], transform=trimesh.transformations.translation_matrix([1.0, 0, floor_z - height / 2])
    )
    scene = make_scene(trimesh.util.concatenate([floor, step]), np.eye(4), T_world_obj=np.eye(4), table=None, room=None)
    frame = render(scene, SENSOR, noise=False)
    x0, x1 = step_shadow_band(SENSOR.baseline, floor_z, height)
    u = np.arange(INTR.width)
    x_floor = (u - INTR.cx) / INTR.fx * floor_z  # floor point seen by each column
    row = frame.status[200:280]
    inside = (x_floor > x0 + 0.5 * floor_z / INTR.fx) & (x_floor < x1 - 0.5 * floor_z / INTR.fx)
    outside_floor = x_floor < x0 - 0.5 * floor_z / INTR.fx
    assert inside.sum() >= 9  # the band is 11 px wide
    assert np.all(row[:, inside] == SHADOW)
    assert np.all(frame.depth[200:280][:, inside] == 0)
    assert np.all(row[:, outside_floor] == VALID)
    # The step top (x > 0) is lit and at its analytic depth.
    top = u > INTR.cx + 2
    assert np.all(row[:, top] == VALID)
    np.testing.assert_allclose(frame.depth[200:280][:, top], floor_z - height, atol=1e-4)


def test_range_limits_and_room_background():
    sensor = DepthSensor.primesense(max_range=2.2)
    room = Room(center=(0.0, 0.0, 0.0), half_extents=(2.0, 2.0, 2.0))
    T_world_cam = look_at_matrix([0.0, 0.0, 0.0], [1.0, 0.2, 0.1])
    scene = make_scene(
        "box",
        T_world_cam,
        T_world_obj=trimesh.transformations.translation_matrix([1.0, 0.2, 0.0]),
        table=None,
        room=room,
    )
    frame = render(scene, sensor, noise=False)
    assert np.all(frame.labels != 0)  # inside a closed room every ray hits something
    far = frame.labels == ROOM
    assert np.any(frame.status[far] == OUT_OF_RANGE) and np.any(frame.status[far] == VALID)
    d = frame.depth[frame.depth > 0]
    assert d.min() >= sensor.min_range and d.max() <= 2.2


def test_labels_object_hand_table_room():
    obj_T = trimesh.transformations.translation_matrix([0.0, 0.0, 0.0])
    T_world_cam = look_at_matrix([0.0, -0.8, 0.3], [0.0, 0.0, 0.1])
    # A hand box between the camera and the object's upper part.
    T_box = trimesh.transformations.translation_matrix([0.0, -0.2, 0.22])
    hand = Occluder.from_parts(
        boxes=Boxes(jnp.asarray([T_box], jnp.float32), jnp.asarray([[0.02, 0.02, 0.02]], jnp.float32))
    )
    scene = make_scene(
        "bottle",
        T_world_cam,
        T_world_obj=obj_T,
        hand=hand,
        table=Table(top_z=0.0, center_xy=(0.0, 0.0), size=(1.0, 1.0)),
        room=Room(center=(0, 0, 1), half_extents=(2.5, 2.5, 1.5)),
    )
    frame = render(scene, SENSOR, noise=False)
    counts = np.bincount(frame.labels.ravel(), minlength=6)
    assert counts[OBJECT] > 500 and counts[HAND] > 200 and counts[TABLE] > 1000 and counts[ROOM] > 1000
    # The hand box's face towards the camera: its pixels are at the analytic depth of that face.
    T_cam_world = np.linalg.inv(T_world_cam)
    centre_cam = T_cam_world[:3] @ np.array([0.0, -0.2, 0.22, 1.0])
    u = INTR.fx * centre_cam[0] / centre_cam[2] + INTR.cx
    v = INTR.fy * centre_cam[1] / centre_cam[2] + INTR.cy
    assert frame.labels[int(round(v)), int(round(u))] == HAND
    face = T_cam_world[:3, :3] @ np.array([0.0, -1.0, 0.0])  # the box face normal (world -y) in camera frame
    point = T_cam_world[:3] @ np.array([0.0, -0.22, 0.22, 1.0])
    ref = plane_depth(face, face @ point, INTR)
    hand_px = (frame.labels == HAND) & (frame.depth > 0) & (np.abs(ref - frame.depth) < 0.01)
    assert hand_px.sum() > 100
    assert np.abs(frame.depth[hand_px] - ref[hand_px]).max() <= 1e-4
    # Object pixels lie on the bottle: depth between its nearest and farthest extent.
    obj_depth = frame.depth[(frame.labels == OBJECT) & (frame.depth > 0)]
    assert obj_depth.min() > 0.8 - 0.04 - 0.01 and obj_depth.max() < 0.9


def _busy_scene():
    """Object, hand box, table and room: every kind of part, spread over several bands of rows."""
    T_box = trimesh.transformations.translation_matrix([0.0, -0.2, 0.22])
    hand = Occluder.from_parts(
        boxes=Boxes(jnp.asarray([T_box], jnp.float32), jnp.asarray([[0.02, 0.02, 0.02]], jnp.float32))
    )
    return make_scene(
        "bottle",
        look_at_matrix([0.0, -0.8, 0.3], [0.0, 0.0, 0.1]),
        T_world_obj=np.eye(4),
        hand=hand,
        table=Table(top_z=0.0, center_xy=(0.0, 0.0), size=(1.0, 1.0)),
        room=Room(center=(0, 0, 1), half_extents=(2.5, 2.5, 1.5)),
    )


def _assert_same_frame(a, b):
    for name in ("depth", "labels", "status", "incidence"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


@pytest.mark.parametrize("noise", [False, True])
def test_frame_does_not_depend_on_thread_count(noise):
    scene = _busy_scene()
    one = render(scene, SENSOR, noise=noise, rng=21, threads=1)
    for threads in (2, 3, 8):
        _assert_same_frame(one, render(scene, SENSOR, noise=noise, rng=21, threads=threads))
    # A Generator is advanced by the same single draw whatever the thread count.
    g1, g2 = np.random.default_rng(5), np.random.default_rng(5)
    render(scene, SENSOR, rng=g1, threads=1)
    render(scene, SENSOR, rng=g2, threads=2)
    assert g1.integers(1 << 30) == g2.integers(1 << 30)


def test_concurrent_renders_match_serial():
    """Frames rendered from several caller threads at once (sharing the scene and the band pool) equal
    the ones rendered one after the other."""
    from concurrent.futures import ThreadPoolExecutor

    scene = _busy_scene()
    serial = [render(scene, SENSOR, rng=seed, threads=1) for seed in range(4)]
    with ThreadPoolExecutor(4) as pool:
        concurrent = list(pool.map(lambda seed: render(scene, SENSOR, rng=seed, threads=2), range(4)))
    for a, b in zip(serial, concurrent):
        _assert_same_frame(a, b)


def test_threads_argument_and_default(monkeypatch):
    import importlib

    render_module = importlib.import_module("nbvjax.sim.render")
    scene = _busy_scene()
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(ValueError, match="threads"):
            render(scene, SENSOR, noise=False, threads=bad)  # pyright: ignore[reportArgumentType]
    monkeypatch.setenv("NBVJAX_RENDER_THREADS", "3")
    assert render_module.default_threads() == 3
    monkeypatch.setenv("NBVJAX_RENDER_THREADS", "zero")
    with pytest.raises(ValueError, match="NBVJAX_RENDER_THREADS"):
        render(scene, SENSOR, noise=False)
    monkeypatch.delenv("NBVJAX_RENDER_THREADS")
    assert 1 <= render_module.default_threads() <= render_module.MAX_DEFAULT_THREADS
