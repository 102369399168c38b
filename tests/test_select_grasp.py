"""Re-grasp selection (Sec. IV, Fig. 6): candidate grasps are scored by Alg. 1 with each grasp's own hand
model, so a grasp whose hand covers the surface left uncertain under the old fingers ranks below one that
leaves it visible. The volume is built analytically (a sphere, confident everywhere except an unknown
patch on top where the first grasp's fingers were), independent of the fusion code."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

from nbvjax.kinematics import Robot, link_poses, set_joints, solve_ik
from nbvjax.planner import select_grasp
from nbvjax.raycast import surface_field
from nbvjax.robots import HAND_FINGER_JOINTS, wam_bhand_urdf_path, wam_default_configuration
from nbvjax.sensor import DepthSensor
from nbvjax.surface import extract_mesh
from nbvjax.views import fibonacci_directions
from nbvjax.volume import Volume

RADIUS = 0.04
PATCH_HALF_ANGLE = np.radians(40.0)


def sphere_with_unknown_cap(voxel=0.004):
    """Confident sphere (object frame, centre at the origin) whose top cap (within PATCH_HALF_ANGLE of +z)
    was never observed: unknown there, so the confidence mesh fills it with a hole surface."""
    vol = Volume.create([-0.08] * 3, [0.08] * 3, voxel)
    c = np.asarray(vol.centers(), np.float64)
    r = np.linalg.norm(c, axis=-1)
    sdf = r - RADIUS
    mu = vol.truncation
    cap = (c[..., 2] / np.maximum(r, 1e-9)) > np.cos(PATCH_HALF_ANGLE)
    seen = (np.abs(sdf) < mu) & ~cap
    empty = (sdf >= mu) & ~(cap & (sdf < 2.5 * mu))
    weight = np.where(seen, 1.0 / 0.001**2, 0.0)
    d = np.where(seen, np.clip(sdf, -mu, mu), 0.0)
    return eqx.tree_at(
        lambda v: (v.sdf, v.weight, v.empty),
        vol,
        (jnp.asarray(d, jnp.float32), jnp.asarray(weight, jnp.float32), jnp.asarray(empty)),
    )


def grasp_pose(approach_obj, up_obj):
    """T_obj_hand of a hand whose palm touches the sphere, approaching along ``approach_obj``."""
    z = np.asarray(approach_obj, np.float64)
    z /= np.linalg.norm(z)
    y = np.cross(z, up_obj)
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = -z * (RADIUS + 0.002)
    return T


@pytest.mark.slow
def test_a_grasp_covering_the_old_contacts_ranks_below_one_that_leaves_them_visible():
    robot = Robot.from_urdf(wam_bhand_urdf_path())
    volume = sphere_with_unknown_cap()
    mesh = extract_mesh(volume)
    top = mesh.vertices[:, 2] > RADIUS * np.cos(PATCH_HALF_ANGLE)
    assert mesh.hole_filled[top].mean() > 0.8 and mesh.hole_filled[~top].mean() < 0.05  # the setup is as intended
    T_world_obj = np.eye(4)
    T_world_obj[:3, 3] = [0.6, 0.1, 0.3]
    grasps = {
        "covers the cap (from above)": grasp_pose([0, 0, -1], [1, 0, 0]),
        "leaves it visible (from the side)": grasp_pose([1, 0, 0], [0, 0, 1]),
    }
    q_home = np.asarray(wam_default_configuration(robot), np.float32)
    q_grasps = []
    for T_obj_hand in grasps.values():
        target = jnp.asarray(T_world_obj @ T_obj_hand, jnp.float32)
        q = set_joints(robot, jnp.asarray(q_home), HAND_FINGER_JOINTS, jnp.asarray([0.0, 1.2, 1.2, 1.2]))
        res = solve_ik(robot, "bhand_grasp", target[None], q[None], q_fixed=q, max_steps=60)
        assert bool(res.success[0]), "test setup: the grasp must be reachable"
        np.testing.assert_allclose(
            np.asarray(link_poses(robot, res.q[0], ("bhand_grasp",))[0])[:3, 3],
            T_world_obj[:3, 3] + (T_obj_hand[:3, 3]),
            atol=2e-3,
        )
        q_grasps.append(np.asarray(res.q[0]))
    q_grasps = np.stack(q_grasps)
    q_grasps[:, -2:] = q_home[-2:]
    sensor = DepthSensor.primesense()
    field = surface_field(volume, brick=4)
    choice = select_grasp(
        field,
        sensor,
        robot,
        q_grasps,
        np.stack(list(grasps.values())),
        directions=fibonacci_directions(48),
        n_rolls=4,
        ranges=(0.7, 0.8, 0.6),
        stride=8,
    )
    quality = np.asarray(choice.quality)
    covering, visible = quality
    print(dict(zip(grasps, quality.round(4))))
    assert bool(choice.found) and int(choice.index) == 1
    assert visible > 1.5 * covering
    # Each grasp's chosen view is consistent with its own table row.
    views = choice.views
    for k in range(2):
        assert float(views.quality[k]) == pytest.approx(float(views.table.quality[k][int(views.index[k])]), rel=1e-6)
