"""nbvjax.clearance: candidates whose joints put the arm through the model are infeasible.

References: a point on the segment between two joint origins of the Panda's forearm (forward kinematics) lies
inside the arm; a point a metre from every link origin does not. The object's pose is composed as
documented (the hand's forward kinematics times T_hand_obj, or the fixed T_root_obj), and a move is checked
at configurations along its joint path. The shell of a cube of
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


def _bent(panda, elbow: float) -> np.ndarray:
    q = np.zeros(panda.num_joints, np.float32)
    q[panda.joint_index("panda_joint4")] = elbow
    return q


@pytest.mark.slow  # the Panda's clearance program (~12 s here)
def test_a_point_in_the_forearm_makes_the_candidate_infeasible(panda):
    q = _bent(panda, -1.5)
    inside, far = _world_points(panda, q)
    targets = jaxlie.SE3.from_translation(jnp.asarray([[0.3, 0.0, 0.4], [0.5, 0.1, 0.3]], jnp.float32))
    T_hand_obj = jaxlie.SE3.from_translation(jnp.asarray([0.01, -0.02, 0.1], jnp.float32))
    T_root_hand = np.asarray(link_poses(panda, jnp.asarray(q), ["panda_hand"])[0], np.float64)
    T_root_obj = T_root_hand @ np.asarray(T_hand_obj.as_matrix(), np.float64)
    for point, clear in ((inside, False), (far, True)):
        p = np.linalg.inv(T_root_obj)[:3, :3] @ point + np.linalg.inv(T_root_obj)[:3, 3]  # object frame
        fn = ClearOfModel(
            _AllFeasible(jnp.asarray(q)), panda, jnp.asarray(p[None], jnp.float32), T_hand_obj, None, FOREARM,
            "panda_hand",
        )  # fmt: skip
        feasible, cost, q_out = fn(targets, jnp.asarray(q))
        np.testing.assert_array_equal(np.asarray(feasible), clear)
        np.testing.assert_array_equal(np.asarray(cost), 0.0)
        np.testing.assert_allclose(np.asarray(q_out), np.broadcast_to(q, q_out.shape))
    # The floor: the same object below min_z is not clear.
    p = np.linalg.inv(T_root_obj)[:3, :3] @ far + np.linalg.inv(T_root_obj)[:3, 3]
    high = ClearOfModel(
        _AllFeasible(jnp.asarray(q)), panda, jnp.asarray(p[None], jnp.float32), T_hand_obj, None, FOREARM,
        "panda_hand", float(far[2]) + 0.01,
    )  # fmt: skip
    assert not np.asarray(high(targets, jnp.asarray(q))[0]).any()


@pytest.mark.slow  # the joint-path check's own program (~7 s here)
def test_the_move_to_a_candidate_is_checked_along_its_joint_path(panda):
    # A point on the forearm halfway through the elbow's move from -0.5 to -2.5 rad, clear of the arm at both
    # ends: the candidate at the end is clear there, its move is not. The object stands still (fixed).
    q0, q1 = _bent(panda, -0.5), _bent(panda, -2.5)
    inside, _ = _world_points(panda, 0.5 * (q0 + q1))
    T_root_obj = jaxlie.SE3.from_translation(jnp.asarray([0.2, 0.1, 0.0], jnp.float32))
    p = jnp.asarray((inside - np.array([0.2, 0.1, 0.0]))[None], jnp.float32)
    fn = ClearOfModel(_AllFeasible(jnp.asarray(q1)), panda, p, None, T_root_obj, FOREARM)
    assert bool(fn.clear_at(jnp.asarray(q0))) and bool(fn.clear_at(jnp.asarray(q1)))
    assert not bool(fn.clear_at(jnp.asarray(0.5 * (q0 + q1))))
    targets = jaxlie.SE3.from_translation(jnp.zeros((3, 3), jnp.float32))
    assert not np.asarray(fn(targets, jnp.asarray(q0))[0]).any()
    assert np.asarray(fn(targets, jnp.asarray(q1))[0]).all()  # already there: no move to check


def test_clear_of_model_checks_its_input_and_skips_an_empty_model(panda):
    inner = _AllFeasible(jnp.zeros(panda.num_joints, jnp.float32))
    anchor, tail = jaxlie.SE3.identity(), jaxlie.SE3.identity()
    wrap = lambda clearance: clear_of_model(inner, panda, clearance, anchor, tail, False, "panda_hand")
    assert wrap(ModelClearance(np.zeros((0, 3)), FOREARM)) is inner
    assert isinstance(wrap(ModelClearance(np.zeros((1, 3)), FOREARM)), ClearOfModel)
    with pytest.raises(ValueError, match="clearance.points"):
        wrap(ModelClearance(np.zeros((4, 2)), FOREARM))
    with pytest.raises(ValueError, match="clearance.points must be finite"):
        wrap(ModelClearance(np.full((1, 3), np.nan), FOREARM))
    with pytest.raises(ValueError, match="clearance.min_z"):
        wrap(ModelClearance(np.zeros((1, 3)), FOREARM, float("inf")))
    with pytest.raises(ValueError, match="no_such_link"):
        wrap(ModelClearance(np.zeros((1, 3)), ("no_such_link",)))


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


@pytest.mark.parametrize("fraction", [0.125, 1e-3])  # one pass, and many passes of the point-by-point test
def test_bounded_check_equals_the_point_by_point_one(panda, monkeypatch, fraction):
    # Random configurations against a cloud round the hand: the groups' bounding spheres only skip points
    # clear_at would have passed, so each configuration's answer is the same; where a configuration is not
    # needed (an infeasible candidate) the answer is True.
    import equinox as eqx
    import jax

    from nbvjax import clearance

    monkeypatch.setattr(clearance, "SPARSE_FRACTION", fraction)
    rng = np.random.default_rng(0)
    points = rng.uniform(-0.06, 0.06, (300, 3)).astype(np.float32) + np.array([0.0, 0.0, 0.1], np.float32)
    T_hand_obj = jaxlie.SE3.from_translation(jnp.asarray([0.0, 0.0, 0.1], jnp.float32))
    inner = _AllFeasible(jnp.zeros(panda.num_joints, jnp.float32))
    fn = clear_of_model(
        inner, panda, ModelClearance(points, ("panda_link3",) + FOREARM, 0.05), jaxlie.SE3.identity(),
        T_hand_obj.inverse(), False, "panda_hand",
    )  # fmt: skip
    lower, upper = np.asarray(panda.lower), np.asarray(panda.upper)
    qs = jnp.asarray(rng.uniform(lower, upper, (512, panda.num_joints)), jnp.float32)
    needed = rng.uniform(size=512) < 0.7
    reference = np.asarray(eqx.filter_jit(lambda m, q: jax.vmap(m.clear_at)(q))(fn, qs))
    got = np.asarray(eqx.filter_jit(lambda m, q, n: m.clear_along(q, n))(fn, qs, jnp.asarray(needed)))
    assert 0.2 < reference.mean() < 0.95  # both answers occur
    np.testing.assert_array_equal(got[needed], reference[needed])
    assert got[~needed].all()
