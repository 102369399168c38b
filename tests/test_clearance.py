"""nbvjax.clearance: candidates whose joints put the arm through the model are infeasible.

References: a point on the segment between two joint origins of the Panda's forearm (forward kinematics) lies
inside the arm; a point a metre from every link origin does not. The object's pose per candidate is
composed as documented (T_root_target . T_target_obj, or the fixed T_root_obj). The shell of a cube of
occupied voxels is its boundary layer: (n^3 - (n-2)^3) voxel centres, none of them interior.
"""

import equinox as eqx
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest

from nbvjax.clearance import ClearOfModel, ModelClearance, clear_of_model, model_shell_points
from nbvjax.kinematics import Robot, link_poses
from nbvjax.robots import panda_urdf_path
from nbvjax.volume import Volume

FOREARM = ("panda_link4", "panda_link5")


class _AllFeasible(eqx.Module):
    """A reach function: every target feasible at zero cost, at the joints ``q``."""

    q: jnp.ndarray

    def __call__(self, T, q0):
        n = T.get_batch_axes()
        return jnp.ones(n, bool), jnp.zeros(n, jnp.float32), jnp.broadcast_to(self.q, n + self.q.shape)


@pytest.fixture(scope="module")
def panda():
    return Robot.from_urdf(panda_urdf_path())


def _world_points(panda, q):
    T4, T5 = np.asarray(link_poses(panda, jnp.asarray(q), ["panda_link4", "panda_link5"]), np.float64)
    inside = 0.5 * (T4[:3, 3] + T5[:3, 3])  # on the forearm between joints 4 and 5
    far = inside + np.array([0.0, 0.0, 1.0]) + 1.0
    return inside, far


def test_a_point_in_the_forearm_makes_the_candidate_infeasible(panda):
    q = np.zeros(panda.num_joints, np.float32)
    q[panda.joint_index("panda_joint4")] = -1.5
    inside, far = _world_points(panda, q)
    targets = jaxlie.SE3.from_translation(jnp.asarray([[0.3, 0.0, 0.4], [0.5, 0.1, 0.3]], jnp.float32))
    T_target_obj = jaxlie.SE3.from_translation(jnp.asarray([0.01, -0.02, 0.03], jnp.float32))
    for point, clear in ((inside, False), (far, True)):
        # the point in each candidate's object frame, so that it lands on ``point`` in the root frame
        T_root_obj = np.asarray((targets @ T_target_obj).as_matrix(), np.float64)
        per_candidate = [np.linalg.inv(T)[:3, :3] @ point + np.linalg.inv(T)[:3, 3] for T in T_root_obj]
        for k, p in enumerate(per_candidate):
            fn = ClearOfModel(
                _AllFeasible(jnp.asarray(q)), panda, jnp.asarray(p[None], jnp.float32), T_target_obj, None, FOREARM
            )
            feasible, cost, q_out = fn(targets, jnp.asarray(q))
            assert bool(feasible[k]) == clear, (k, clear)
            np.testing.assert_array_equal(np.asarray(cost), 0.0)
            np.testing.assert_allclose(np.asarray(q_out[k]), q)
    # A fixed object (a camera on the arm): the object's pose is T_root_obj for every candidate.
    T_root_obj = jaxlie.SE3.from_translation(jnp.asarray([0.2, 0.1, 0.0], jnp.float32))
    p = inside - np.array([0.2, 0.1, 0.0])
    fn = ClearOfModel(_AllFeasible(jnp.asarray(q)), panda, jnp.asarray(p[None], jnp.float32), None, T_root_obj, FOREARM)
    assert not np.asarray(fn(targets, jnp.asarray(q))[0]).any()


def test_clear_of_model_checks_its_input_and_skips_an_empty_model(panda):
    inner = _AllFeasible(jnp.zeros(panda.num_joints, jnp.float32))
    anchor, tail = jaxlie.SE3.identity(), jaxlie.SE3.identity()
    assert clear_of_model(inner, panda, ModelClearance(np.zeros((0, 3)), FOREARM), anchor, tail, False) is inner
    with pytest.raises(ValueError, match="clearance.points"):
        clear_of_model(inner, panda, ModelClearance(np.zeros((4, 2)), FOREARM), anchor, tail, False)
    with pytest.raises(ValueError, match="clearance.points must be finite"):
        clear_of_model(inner, panda, ModelClearance(np.full((1, 3), np.nan), FOREARM), anchor, tail, False)
    with pytest.raises(ValueError, match="no_such_link"):
        clear_of_model(inner, panda, ModelClearance(np.zeros((1, 3)), ("no_such_link",)), anchor, tail, False)


def test_the_shell_of_a_cube_is_its_boundary_layer():
    n, voxel = 6, 0.01
    shape = (12, 12, 12)
    sdf = np.ones(shape, np.float32)
    weight = np.ones(shape, np.float32)
    sdf[3 : 3 + n, 3 : 3 + n, 3 : 3 + n] = -1.0  # observed inside
    volume = Volume(
        lower=jnp.zeros(3, jnp.float32),
        sdf=jnp.asarray(sdf),
        weight=jnp.asarray(weight),
        empty=jnp.zeros(shape, bool),
        voxel_size=voxel,
        truncation=3 * voxel,
    )
    count = n**3 - (n - 2) ** 3
    points = model_shell_points(volume, count)
    assert points.shape == (count, 3) and points.dtype == np.float32
    idx = np.round(points / voxel - 0.5).astype(int) - 3  # cube-local voxel indices
    assert len({tuple(i) for i in idx}) == count  # every shell voxel once
    on_face = np.any((idx == 0) | (idx == n - 1), axis=1)
    assert on_face.all() and np.all((idx >= 0) & (idx < n))
    assert model_shell_points(volume, 5).shape == (5, 3)
    full = Volume(
        lower=volume.lower, sdf=-volume.sdf * 0 - 1, weight=volume.weight, empty=volume.empty, voxel_size=voxel,
        truncation=3 * voxel,
    )  # fmt: skip
    assert model_shell_points(full).shape == (0, 3)
