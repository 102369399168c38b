"""Batched IK: reachable targets (FK of random in-limit configurations) are solved within 1 mm / 0.01 rad,
solutions stay within limits, unreachable targets fail without raising; trajectory time vs NumPy."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from nbvjax import Robot, forward_kinematics
from nbvjax.kinematics import jacobian, solve_ik, trajectory_time
from nbvjax.kinematics.chain import chain_constants, chain_fk_jacobian, so3_left_jacobian_inverse, so3_log
from nbvjax.kinematics.ik import IKLevenbergMarquardt
from nbvjax.kinematics.linsolve import cholesky_solve
from nbvjax.robots import WAM_ARM_JOINTS, wam_bhand_urdf_path

DATA = Path(__file__).parent / "data"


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


@pytest.mark.slow
@pytest.mark.parametrize("seed", [11, 3, 0])  # seed 3: an unlucky set of 8 shared seeds (95% with 8 seeds alone)
def test_ik_1000_reachable_targets(wam, seed):
    # The criterion: >= 99.5% of 1,000 random reachable targets within 1 mm / 0.01 rad, all in limits.
    assert _check(wam, 1000, seed=seed) >= 0.995


@pytest.mark.parametrize(
    "path, link",
    [
        (None, "bhand_grasp"),
        (None, "bhand_f2_tip"),
        (DATA / "ur5_rail.urdf", "tool0"),
        (DATA / "branching.urdf", "finger_slide"),
    ],
)
@pytest.mark.slow
def test_unrolled_chain_matches_fk_and_jacobian(path, link):
    """The IK inner loop's FK/Jacobian (fixed joints folded, Rodrigues as M0 + sin M1 + cos M2, mimic
    columns summed) equals forward_kinematics / jacobian, incl. prismatic and mimic joints."""
    robot = Robot.from_urdf(wam_bhand_urdf_path() if path is None else path)
    rng = np.random.default_rng(3)
    lo, hi = np.asarray(robot.lower), np.asarray(robot.upper)
    lo, hi = np.where(np.isfinite(lo), lo, -3), np.where(np.isfinite(hi), hi, 3)
    q = (lo + (hi - lo) * rng.uniform(size=(6, robot.num_joints))).astype(np.float32)
    consts, spec = chain_constants(robot, robot.chain(link), jnp.float32)
    R, p, J = jax.vmap(lambda x: chain_fk_jacobian(consts, spec, x, robot.num_joints))(jnp.asarray(q))
    T = np.asarray(forward_kinematics(robot, q))[:, robot.link_index(link)]
    np.testing.assert_allclose(R, T[:, :3, :3], atol=2e-6)
    np.testing.assert_allclose(p, T[:, :3, 3], atol=2e-6)
    np.testing.assert_allclose(J, jacobian(robot, q, link), atol=2e-6)


def test_so3_log_jacobian_and_cholesky():
    # SciPy 1.17 still takes the legacy random_state (a RandomState seed) at runtime; its signature lists rng only.
    rots = Rotation.random(500, random_state=4)  # pyright: ignore[reportCallIssue]
    vec = rots.as_rotvec()
    vec[:5] *= 1e-5  # near identity
    vec[5:10] *= (np.pi - 1e-4) / np.linalg.norm(vec[5:10], axis=1, keepdims=True)  # near pi
    R = Rotation.from_rotvec(vec).as_matrix().astype(np.float32)
    np.testing.assert_allclose(jax.vmap(so3_log)(jnp.asarray(R)), vec, atol=2e-3)  # float32 near pi
    np.testing.assert_allclose(jax.vmap(so3_log)(jnp.asarray(R))[:5], vec[:5], atol=1e-7)
    np.testing.assert_allclose(jax.vmap(so3_log)(jnp.asarray(R))[10:], vec[10:], atol=2e-5)
    # J_l^{-1}(w) d = d/de log(exp(e d) exp(w)) at e = 0, by central differences.
    w, d = vec[20], np.array([0.3, -0.2, 0.5])
    e = 1e-5
    fd = (Rotation.from_rotvec(e * d) * Rotation.from_rotvec(w)).as_rotvec()
    fd = (fd - (Rotation.from_rotvec(-e * d) * Rotation.from_rotvec(w)).as_rotvec()) / (2 * e)
    np.testing.assert_allclose(so3_left_jacobian_inverse(jnp.asarray(w, jnp.float32)) @ d, fd, atol=1e-5)
    A = np.random.default_rng(5).normal(size=(13, 7))
    M, b = A.T @ A + 0.1 * np.eye(7), np.arange(7.0)
    x = cholesky_solve(jnp.asarray(M, jnp.float32), jnp.asarray(b, jnp.float32))
    np.testing.assert_allclose(x, np.linalg.solve(M, b), rtol=1e-4, atol=1e-4)


def test_ik_solver_is_an_optimistix_least_squares_solver(wam):
    """IKLevenbergMarquardt runs under optimistix.least_squares on its own (residual returns its Jacobian
    as aux) and converges from a nearby start."""
    import optimistix as optx

    A = jnp.asarray(np.random.default_rng(0).normal(size=(6, 3)), jnp.float32)
    fn = lambda y, args: (jnp.tanh(A @ y) - args, A * (1 - jnp.tanh(A @ y) ** 2)[:, None])
    y_true = jnp.asarray([0.3, -0.2, 0.1], jnp.float32)
    sol = optx.least_squares(
        fn,
        IKLevenbergMarquardt(rtol=1e-7, atol=1e-6),
        jnp.zeros(3),
        args=jnp.tanh(A @ y_true),
        has_aux=True,
        max_steps=50,
    )
    np.testing.assert_allclose(sol.value, y_true, atol=1e-4)


@pytest.mark.slow
def test_ik_per_target_seeds_and_reference(wam):
    # Per-target seeds (B, S, dof) and q_reference: every seed is tried and the nearest success wins.
    q, seeds = _targets(wam, 50, 21)
    T = np.asarray(forward_kinematics(wam, q))[:, wam.link_index("bhand_grasp")]
    per = np.broadcast_to(seeds, (50,) + seeds.shape).copy()
    per[:, 0] = q  # the exact solution as one seed: with q_reference = q it must win
    res = solve_ik(wam, "bhand_grasp", T, per, q_reference=q)
    assert np.all(np.asarray(res.success))
    arm = [wam.joint_index(j) for j in WAM_ARM_JOINTS]
    np.testing.assert_allclose(np.asarray(res.q)[:, arm], q[:, arm], atol=2e-3)


@pytest.mark.slow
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
