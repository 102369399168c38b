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
