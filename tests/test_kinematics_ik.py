"""Batched IK: reachable targets (FK of random in-limit configurations) are solved within 1 mm / 0.01 rad,
solutions stay within limits, unreachable targets fail without raising; trajectory time vs NumPy."""

import numpy as np
import pytest

from nbvjax import Robot, forward_kinematics
from nbvjax.kinematics import solve_ik, trajectory_time
from nbvjax.robots import WAM_ARM_JOINTS, wam_bhand_urdf_path


@pytest.fixture(scope="module")
def wam():
    return Robot.from_urdf(wam_bhand_urdf_path())


def _targets(robot, n, seed):
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(robot.lower), np.asarray(robot.upper)
    q = (lo + (hi - lo) * rng.uniform(size=(n, robot.num_joints))).astype(np.float32)
    seeds = (lo + (hi - lo) * rng.uniform(size=(8, robot.num_joints))).astype(np.float32)
    return q, seeds


def _check(robot, n, seed):
    q, seeds = _targets(robot, n, seed)
    T = np.asarray(forward_kinematics(robot, q))[:, robot.link_index("bhand_grasp")]
    res = solve_ik(robot, "bhand_grasp", T, seeds)
    arm = [robot.joint_index(j) for j in WAM_ARM_JOINTS]
    qs = np.asarray(res.q)
    assert np.all(qs[:, arm] >= np.asarray(robot.lower)[arm]) and np.all(qs[:, arm] <= np.asarray(robot.upper)[arm])
    # Errors are recomputed here from FK of the returned joints, not taken from the solver.
    T_sol = np.asarray(forward_kinematics(robot, qs))[:, robot.link_index("bhand_grasp")]
    pos = np.linalg.norm(T_sol[:, :3, 3] - T[:, :3, 3], axis=-1)
    cos = (np.einsum("nij,nij->n", T_sol[:, :3, :3], T[:, :3, :3]) - 1) / 2
    rot = np.arccos(np.clip(cos, -1, 1))
    ok = (pos <= 1e-3) & (rot <= 0.01)
    succ = np.asarray(res.success)
    assert np.all((pos[succ] <= 1.01e-3) & (rot[succ] <= 0.0101))  # a reported success is one
    return ok.mean()


def test_ik_200_reachable_targets(wam):
    assert _check(wam, 200, seed=10) >= 0.985


@pytest.mark.slow
def test_ik_1000_reachable_targets(wam):
    assert _check(wam, 1000, seed=11) >= 0.995


def test_ik_unreachable_targets_fail_without_raising(wam):
    _, seeds = _targets(wam, 1, 12)
    T = np.tile(np.eye(4, dtype=np.float32), (3, 1, 1))
    T[:, :3, 3] = [[3.0, 0, 1], [0, 0, -2.0], [0, 5.0, 0.5]]
    res = solve_ik(wam, "bhand_grasp", T, seeds, max_steps=10)
    assert not np.any(np.asarray(res.success))
    assert np.all(np.asarray(res.position_error) > 1.0)
    with pytest.raises(ValueError, match="unknown link"):
        solve_ik(wam, "nope", T, seeds)
    with pytest.raises(ValueError, match="seeds"):
        solve_ik(wam, "bhand_grasp", T, seeds[:, :5])
    with pytest.raises(ValueError, match="T_root_target"):
        solve_ik(wam, "bhand_grasp", T[:, :3], seeds)


def test_trajectory_time(wam):
    rng = np.random.default_rng(0)
    a = rng.normal(size=(5, wam.num_joints)).astype(np.float32)
    b = rng.normal(size=(5, wam.num_joints)).astype(np.float32)
    v = np.asarray(wam.velocity_limit)
    np.testing.assert_allclose(trajectory_time(wam, a, b), np.max(np.abs(b - a) / v, axis=-1), rtol=1e-5)
    acc = 3.0
    dq = np.abs(b - a)
    ref = np.where(dq >= v * v / acc, dq / v + v / acc, 2 * np.sqrt(dq / acc)).max(-1)
    np.testing.assert_allclose(trajectory_time(wam, a, b, acceleration_limit=acc), ref, rtol=1e-5)
    arm = tuple(WAM_ARM_JOINTS)
    idx = [wam.joint_index(j) for j in arm]
    np.testing.assert_allclose(trajectory_time(wam, a, b, joints=arm), np.max(dq[:, idx] / v[idx], -1), rtol=1e-5)
