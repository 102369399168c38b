"""The scan's first looks (issue 22: the object's size from more than one look; the loop never reads the
truth): the first look aims where the object was put, the second at what the first showed; both looks'
points size the volume. Checked against the simulator's true object, which the looks never read."""

from __future__ import annotations

import numpy as np
import pytest

from nbvjax.scan.looks import LOOK_HEIGHT, first_look
from nbvjax.sim.world import SimRig


@pytest.fixture(scope="module")
def world():
    return SimRig("bottle", object_xy=(0.66, 0.1), object_yaw=0.0)  # 22 cm tall, 6 cm off the prior


def true_box(world):
    """The true object's bounding box on the table (world frame): (lower, upper)."""
    corners = np.array(np.meshgrid(*world.mesh.bounds.T)).reshape(3, -1).T
    T = world.T_world_obj_rest
    pts = corners @ T[:3, :3].T + T[:3, 3]
    return pts.min(axis=0), pts.max(axis=0)


def test_the_first_look_aims_at_the_prior_and_finds_the_object_off_it(world):
    aims = []

    def look(target):
        aims.append(np.asarray(target, np.float64))
        seen = world.look_at(target)
        return seen.depth, seen.T_world_cam

    prior = (0.6, 0.15)
    seen = first_look(look, world.sensor, prior, world.table.top_z, seed=0)
    np.testing.assert_allclose(aims[0], [0.6, 0.15, world.table.top_z + LOOK_HEIGHT])  # the prior, not the truth
    lo, hi = true_box(world)
    # what it saw is on the true object (within the sensor's noise), and its centre is nearer the truth's
    assert np.all(seen.points >= lo - 0.01) and np.all(seen.points <= hi + 0.01)
    centre = 0.5 * (lo + hi)
    assert np.linalg.norm((seen.target - centre)[:2]) < np.linalg.norm((aims[0] - centre)[:2])
    assert abs(seen.target[2] - centre[2]) < 0.05


def test_a_first_look_at_an_empty_table_is_a_clear_error(world):
    def look(target):
        seen = world.look_at(target)
        return seen.depth, seen.T_world_cam

    with pytest.raises(ValueError, match="no object points above the table|cluster"):
        first_look(look, world.sensor, (0.4, 0.45), world.table.top_z, seed=0)  # 0.44 m from the object


def test_near_keeps_what_lies_within_the_radius_of_the_aim(world):
    from nbvjax.grasps.perception import backproject
    from nbvjax.scan.looks import near

    seen = world.look_at([0.66, 0.1, 0.1])
    depth, T_world_cam = seen.depth, seen.T_world_cam
    kept = near(depth, T_world_cam, world.sensor, (0.66, 0.1), radius=0.2)
    assert np.all((kept == depth) | (kept == 0)) and 0 < np.count_nonzero(kept) < np.count_nonzero(depth)
    inside = backproject(kept, T_world_cam, world.sensor)
    dropped = backproject(np.where(kept == 0, depth, 0), T_world_cam, world.sensor)
    assert np.all(np.linalg.norm(inside[:, :2] - [0.66, 0.1], axis=1) <= 0.2 + 1e-6)
    assert np.all(np.linalg.norm(dropped[:, :2] - [0.66, 0.1], axis=1) > 0.2 - 1e-6)


def test_object_frame_is_perceived_from_the_points_alone():
    """``object_frame`` on the points of a box turned by a known yaw, seen on two sides: z up, the x axis
    along the box's long side (either way round), the origin on the table below the box's centre."""
    from nbvjax.scan.looks import object_frame

    rng = np.random.default_rng(1)
    yaw, centre, half = 0.4, np.array([0.62, 0.12]), np.array([0.09, 0.03, 0.1])
    # two visible faces (x = -half, y = -half in the box frame) and the top, densely sampled
    u = rng.uniform(-1, 1, size=(3, 4000, 2))
    faces = [
        np.stack([-np.full(4000, half[0]), u[0, :, 0] * half[1], (u[0, :, 1] + 1) * half[2]], 1),
        np.stack([u[1, :, 0] * half[0], -np.full(4000, half[1]), (u[1, :, 1] + 1) * half[2]], 1),
        np.stack([u[2, :, 0] * half[0], u[2, :, 1] * half[1], np.full(4000, 2 * half[2])], 1),
    ]
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    pts = np.concatenate(faces) @ R.T + [centre[0], centre[1], 0.02]
    T = object_frame(pts, table_z=0.02)
    np.testing.assert_allclose(T[:3, 2], [0, 0, 1], atol=1e-12)
    assert abs(abs(T[:3, 0] @ R[:, 0]) - 1) < 1e-3  # the long side
    np.testing.assert_allclose(T[:3, 3], [centre[0], centre[1], 0.02], atol=2e-3)
    assert T[:2, 0] @ T[:2, 3] >= 0  # x points away from the robot: the same frame for the same points
    with pytest.raises(ValueError, match="at least 3 finite"):
        object_frame(np.full((5, 3), np.nan), 0.0)
