"""Nothing of the robot enters the model (issue 22): the scan fuses every frame with every link of the robot
the camera can see as its occluder (``nbvjax.scan.model.FUSION_LINKS``), so an arm link seen inside the
volume only carves. Reference: the link's capsule ray-cast by trimesh (an independent renderer) from a
camera looking at it; fused with the hand and wrist alone (the old occluder) the same frames leave observed
surface on it. The table is held the same way for a held object: its box below the top, placed at each
frame's own object pose (a tilted second frame's table stays surface with the first frame's box)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from analytic import look_at_matrix
from test_tracking import SENSOR

from nbvjax.geometry.manipulator import HAND_AND_WRIST_LINKS, manipulator_occluder
from nbvjax.kinematics import Robot, link_poses
from nbvjax.robots import ARM_LINKS, HAND_LINKS, wam_bhand_urdf_path, wam_default_configuration
from nbvjax.scan.model import FUSION_LINKS, integrate_padded
from nbvjax.volume import Volume, integrate


@pytest.fixture(scope="module")
def robot():
    return Robot.from_urdf(wam_bhand_urdf_path())


def capsule_mesh(robot, q, link: str) -> trimesh.Trimesh:
    """The link's collision capsule at ``q`` as a trimesh (world frame)."""
    k = [i for i, li in enumerate(robot.capsule_link) if robot.link_names[li] == link]
    assert len(k) == 1
    T = np.asarray(link_poses(robot, jnp.asarray(q, jnp.float32), (link,))[0], np.float64)
    start = T[:3, :3] @ np.asarray(robot.capsule_start[k[0]], np.float64) + T[:3, 3]
    end = T[:3, :3] @ np.asarray(robot.capsule_end[k[0]], np.float64) + T[:3, 3]
    radius = float(robot.capsule_radius[k[0]])
    mesh = trimesh.creation.capsule(height=float(np.linalg.norm(end - start)), radius=radius, count=[32, 32])
    axis = (end - start) / np.linalg.norm(end - start)
    mesh.apply_transform(trimesh.geometry.align_vectors([0, 0, 1], axis))
    mesh.apply_translation(0.5 * (start + end))
    return mesh


def render(mesh: trimesh.Trimesh, T_world_cam: np.ndarray) -> np.ndarray:
    """z-depth (h, w) of ``mesh`` seen by SENSOR at ``T_world_cam`` (OpenCV camera; 0 where it misses)."""
    K = SENSOR.intrinsics
    v, u = np.mgrid[0 : K.height, 0 : K.width]
    rays = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u, float)], -1).reshape(-1, 3)
    directions = rays @ T_world_cam[:3, :3].T
    origins = np.broadcast_to(T_world_cam[:3, 3], directions.shape)
    hits, ray_index, _ = mesh.ray.intersects_location(origins, directions, multiple_hits=False)
    depth = np.zeros(K.height * K.width)
    depth[ray_index] = (hits - T_world_cam[:3, 3]) @ T_world_cam[:3, 2]
    return depth.reshape(K.height, K.width)


def test_the_fusion_occluder_holds_every_robot_link_the_camera_can_see():
    assert set(HAND_LINKS) <= set(FUSION_LINKS) and set(ARM_LINKS) <= set(FUSION_LINKS)


def test_an_arm_link_seen_inside_the_volume_only_carves(robot):
    q = np.asarray(wam_default_configuration(robot), np.float64)
    link = "wam_link3"  # the upper arm: neither hand nor wrist
    mesh = capsule_mesh(robot, q, link)
    centre = mesh.bounds.mean(axis=0)
    volume = Volume.create(centre - 0.115, centre + 0.115, 0.005)  # 46 voxels (dense path); object frame = world
    eyes = [centre + 0.6 * np.array(d) / np.linalg.norm(d) for d in ([1, 0.2, 0.3], [0.2, 1, 0.3], [-1, 0.3, 0.2])]
    poses = np.stack([look_at_matrix(eye, centre) for eye in eyes])
    depths = np.stack([render(mesh, T) for T in poses])
    assert (depths > 0).mean() > 0.05  # the link fills part of every frame
    qs, identity = np.tile(q, (len(poses), 1)), np.tile(np.eye(4), (len(poses), 1, 1))
    fused = integrate_padded(volume, depths, poses, SENSOR, robot, qs, identity, thin_walls=True)
    assert not bool(np.asarray(fused.observed).any())
    assert bool(np.asarray(fused.empty).any())  # the frames still carve the space in front of the link
    # the old occluder (hand and wrist) fuses the link into the model
    hand_and_wrist = manipulator_occluder(robot, jnp.asarray(q, jnp.float32), HAND_AND_WRIST_LINKS)
    old = volume
    for depth, T in zip(depths, poses):
        old = integrate(old, jnp.asarray(depth, jnp.float32), T, SENSOR, hand_and_wrist, thin_walls=True)
    assert int(np.asarray(old.observed).sum()) > 100


@pytest.mark.slow  # renders and fuses 640x480 frames (~12 s here)
def test_the_table_seen_inside_a_held_objects_volume_only_carves(robot):
    """A held object near the table: frames at two object poses (the object moved between them) see the
    table top inside the volume. Fused with the table (``table_z``: its measurements only carve, the space
    below it at each frame's own pose is marked empty) nothing of it is observed; fused without, the table
    becomes surface."""
    q = np.asarray(wam_default_configuration(robot), np.float64)
    table_z = 0.0
    table = trimesh.creation.box(extents=(2.0, 2.0, 0.05))
    table.apply_translation([0.6, 0.0, table_z - 0.025])
    target = np.array([0.6, -0.5, 0.03])  # 3 cm above the top, away from the arm
    eyes = [target + 0.6 * np.array(d) / np.linalg.norm(d) for d in ([0.3, -1, 0.8], [-0.4, -1, 0.9])]
    T_world_cams = np.stack([look_at_matrix(eye, target) for eye in eyes])
    depths = np.stack([render(table, T) for T in T_world_cams])
    assert (depths > 0).mean() > 0.5
    # the object frame at each frame: the object (centred on the target) turned and shifted between frames
    T_world_objs = np.stack([np.eye(4), np.eye(4)])
    T_world_objs[:, :3, 3] = target
    T_world_objs[1, :3, :3] = trimesh.transformations.rotation_matrix(0.3, [1, 0, 0])[:3, :3]  # tilted
    T_world_objs[1, :3, 3] += [0.01, 0.02, 0.01]
    T_obj_worlds = np.linalg.inv(T_world_objs)
    T_obj_cams = T_obj_worlds @ T_world_cams
    volume = Volume.create(np.full(3, -0.08), np.full(3, 0.08), 0.005)  # the table top crosses it 3 cm down
    qs = np.tile(q, (2, 1))
    held = integrate_padded(volume, depths, T_obj_cams, SENSOR, robot, qs, T_obj_worlds, True, FUSION_LINKS, table_z)
    assert not bool(np.asarray(held.observed).any())
    assert bool(np.asarray(held.empty).any())  # the space in front of the table is carved
    bare = integrate_padded(volume, depths, T_obj_cams, SENSOR, robot, qs, T_obj_worlds, True, FUSION_LINKS)
    assert int(np.asarray(bare.observed).sum()) > 100
    # the first frame's table box for both frames (the object standing still) misplaces the tilted frame's
    first = np.stack([T_obj_worlds[0], T_obj_worlds[0]])
    stale = integrate_padded(volume, depths, T_obj_cams, SENSOR, robot, qs, first, True, FUSION_LINKS, table_z)
    assert int(np.asarray(stale.observed).sum()) > 100
