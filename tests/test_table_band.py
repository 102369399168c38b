"""The table band (``nbvjax.scan.table_band``): a measurement near the table top only carves, except on an
object standing there, whose own bottom band is fused.

References: analytic geometry (a filled disc for a ring of cells; the rendered points' true heights and
distances to the box, from trimesh's exact ray casts of a box standing on a table top).
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from analytic import look_at_matrix
from mesh_render import render_depth

from nbvjax.camera import Intrinsics, pixel_rays
from nbvjax.kinematics import Robot
from nbvjax.robots import wam_bhand_urdf_path, wam_default_configuration
from nbvjax.scan.model import integrate_padded, under_tables
from nbvjax.scan.table_band import (
    FOOTPRINT_MARGIN,
    FOOTPRINT_MIN_AREA,
    TABLE_CARVE_HEIGHT,
    FootprintGrid,
    footprint,
    table_pixels,
)
from nbvjax.sensor import DepthSensor
from nbvjax.surface import extract_mesh
from nbvjax.volume import Volume

SENSOR = DepthSensor.primesense(Intrinsics(600.0, 600.0, 159.5, 119.5, 320, 240), min_range=0.2)
TABLE_Z = 0.02  # world z of the table top, m
SITE = np.array([0.6, -0.5, TABLE_Z])  # where the box stands (away from the WAM at its default joints)
HALF = np.array([0.03, 0.02, 0.025])  # the box's half extents, m: 6 x 4 x 5 cm
VOXEL = 0.002


def box_and_table() -> list[trimesh.Trimesh]:
    box = trimesh.creation.box(extents=2 * HALF)
    box.apply_translation(SITE + [0, 0, HALF[2]])
    table = trimesh.creation.box(extents=(1.5, 1.5, 0.04))
    table.apply_translation(SITE - [0, 0, 0.02])
    return [box, table]


def cameras() -> np.ndarray:
    """Four cameras round the box, 0.4 m away, 30-40 degrees above the table, looking at its foot."""
    target = SITE + [0, 0, 0.01]
    out = []
    for k, elevation in enumerate((30, 40, 35, 30)):
        azimuth, el = math.radians(20 + 90 * k), math.radians(elevation)
        eye = target + 0.4 * np.array(
            [math.cos(el) * math.cos(azimuth), math.cos(el) * math.sin(azimuth), math.sin(el)]
        )
        out.append(look_at_matrix(eye, target))
    return np.stack(out)


def truth(depth: np.ndarray, T_world_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per pixel: measured, height above the table top (m) and distance outside the box's outline (m, <= 0
    on or inside it), from the rendered (exact) points."""
    rays = np.asarray(pixel_rays(SENSOR.intrinsics), np.float64)
    points = (rays * depth[..., None]) @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
    outside = np.linalg.norm(np.maximum(np.abs(points[..., :2] - SITE[:2]) - HALF[:2], 0.0), axis=-1)
    return depth > 0, points[..., 2] - TABLE_Z, outside


@pytest.fixture(scope="module")
def frames():
    T_world_cams = cameras()
    depths = np.stack([render_depth(box_and_table(), T, SENSOR.intrinsics) for T in T_world_cams])
    T_obj_worlds = np.tile(np.eye(4), (len(depths), 1, 1))
    T_obj_worlds[:, :3, 3] = -SITE  # the object frame: origin on the table top below the box's centre
    volume = Volume.create(np.array([-0.06, -0.06, -0.03]), np.array([0.06, 0.06, 0.09]), VOXEL)
    return depths, T_obj_worlds @ T_world_cams, T_obj_worlds, T_world_cams, volume


def test_footprint_of_a_ring_is_the_filled_disc_grown_by_the_margin():
    cell = 0.001
    ij = (np.mgrid[0:101, 0:101] - 50.0) * cell
    r = np.hypot(*ij)
    ring = (r > 0.025) & (r < 0.03)  # a bowl's rim seen from above: its floor is in the band
    ring[50:53, 75:81] = False  # a gap of 3 cells in the outline
    got = footprint(ring, cell)
    assert got[r < 0.03].all()  # the floor and the gap are filled
    assert not got[r > 0.03 + FOOTPRINT_MARGIN + 2 * cell].any()  # grown by the margin, no more
    assert got[r < 0.03 + FOOTPRINT_MARGIN - cell].all()
    assert not footprint(np.zeros((5, 5), bool), cell).any()
    # The table's noise above the band: isolated cells and pairs away from the object make no footprint, and
    # the object's stays as it was; a piece of FOOTPRINT_MIN_AREA is kept.
    noisy = ring.copy()
    noisy[5, 5] = noisy[5, 90] = noisy[90, 10] = noisy[12, 40:42] = noisy[88:90, 88] = True
    np.testing.assert_array_equal(footprint(noisy, cell), got)
    side = math.ceil(math.sqrt(FOOTPRINT_MIN_AREA) / cell)
    square = np.zeros_like(ring)
    square[5 : 5 + side, 5 : 5 + side] = True
    assert footprint(square, cell)[square].all()


def test_a_standing_objects_bottom_band_is_its_own_and_a_held_ones_is_the_tables(frames):
    depths, T_obj_cams, T_obj_worlds, T_world_cams, volume = frames
    standing = table_pixels(depths, T_obj_cams, T_obj_worlds, SENSOR, TABLE_Z, FootprintGrid.of_volume(volume))
    held = table_pixels(depths, T_obj_cams, T_obj_worlds, SENSOR, TABLE_Z, None)
    foot_pixels = 0
    for k, depth in enumerate(depths):
        measured, height, outside = truth(depth, T_world_cams[k])
        on_box = measured & (outside < 1e-4) & (height > 1e-4)
        foot = on_box & (height < TABLE_CARVE_HEIGHT)
        foot_pixels += int(foot.sum())
        # held: the height decides alone, the box's foot is the table's as everything below the band
        np.testing.assert_array_equal(held[k], measured & (height < TABLE_CARVE_HEIGHT))
        # standing: the box's foot is the box's; the table away from the footprint's margin is the table's
        assert not standing[k][on_box].any()
        far_table = measured & (height < 1e-4) & (outside > FOOTPRINT_MARGIN + 1.5 * VOXEL)
        assert standing[k][far_table].all()
        assert not standing[k][measured & (height >= TABLE_CARVE_HEIGHT)].any()
    assert foot_pixels > 200  # the cameras see the foot


def test_under_tables_is_the_space_below_the_top_at_any_of_the_poses():
    """The union of the per-frame under-table boxes, against the points' world heights at each pose."""
    T_obj_worlds = np.tile(np.eye(4), (2, 1, 1))
    T_obj_worlds[0, :3, 3] = [0.0, 0.0, -0.10]  # the object 0.10 m above the world origin, then 0.25 m
    T_obj_worlds[1, :3, 3] = [0.05, 0.0, -0.25]
    rng = np.random.default_rng(0)
    points = rng.uniform([-0.3, -0.3, -0.5], [0.3, 0.3, 0.2], size=(2000, 3))  # object frame
    world_z = np.stack([(points - T[:3, 3])[:, 2] for T in T_obj_worlds])  # rotation-free poses
    below = np.any(world_z < TABLE_Z - 1e-4, axis=0)
    above = np.all(world_z > TABLE_Z + 1e-4, axis=0)
    inside = np.asarray(under_tables(T_obj_worlds, TABLE_Z).signed_distance(jnp.asarray(points, jnp.float32))) < 0
    assert below.sum() > 100 and above.sum() > 100
    decided = np.logical_or(below, above)
    np.testing.assert_array_equal(inside[decided], below[decided])


@pytest.mark.slow
def test_a_standing_box_is_modelled_down_to_the_table_and_the_table_is_not(frames):
    """Fused standing, the box's walls are observed surface down to within two voxels of the table and
    nothing is observed farther than the footprint's margin from the box; fused as if held, the walls stop
    at the band."""
    depths, T_obj_cams, T_obj_worlds, _, volume = frames
    robot = Robot.from_urdf(wam_bhand_urdf_path())
    qs = np.tile(np.asarray(wam_default_configuration(robot), np.float64), (len(depths), 1))
    args = (volume, depths, T_obj_cams, SENSOR, robot, qs, T_obj_worlds, True)
    lowest = {}
    for standing in (True, False):
        mesh = extract_mesh(integrate_padded(*args, table_z=TABLE_Z, standing=standing))
        seen = np.asarray(mesh.vertices)[~np.asarray(mesh.hole_filled)]
        outside = np.linalg.norm(np.maximum(np.abs(seen[:, :2]) - HALF[:2], 0.0), axis=-1)
        assert not (outside > FOOTPRINT_MARGIN + VOXEL).any(), "the table was modelled"
        walls = seen[(outside < VOXEL) & np.any(np.abs(seen[:, :2]) > HALF[:2] - VOXEL, axis=1)]
        lowest[standing] = float(walls[:, 2].min())
    assert lowest[True] < 2 * VOXEL
    assert lowest[False] > TABLE_CARVE_HEIGHT - VOXEL
