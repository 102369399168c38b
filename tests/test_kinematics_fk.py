"""Forward kinematics and Jacobians against independent references: pytorch-kinematics, a NumPy DH-table
product from shared/facts.md, jax.jacfwd and finite differences."""

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from analytic import rot_x as _rx
from analytic import rot_z as _rz
from analytic import translate as _t

from nbvjax import Robot, forward_kinematics
from nbvjax.kinematics import jacobian, link_poses
from nbvjax.robots import wam_bhand_urdf_path, wam_bhand_urdf_text

DATA = Path(__file__).parent / "data"
URDFS = {"wam": wam_bhand_urdf_path(), "ur5_rail": DATA / "ur5_rail.urdf", "branching": DATA / "branching.urdf"}


def random_q(robot, n, seed=0):
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(robot.lower), robot.lower, -math.pi)
    hi = np.where(np.isfinite(robot.upper), robot.upper, math.pi)
    return lo + (hi - lo) * rng.uniform(size=(n, robot.num_joints))


def mimic_table(path):
    """joint -> (source, multiplier, offset), read from the XML directly (independent of yourdfpy)."""
    out = {}
    for j in ET.parse(path).getroot().iter("joint"):
        m = j.find("mimic")
        if m is not None:
            out[j.get("name")] = (m.get("joint"), float(m.get("multiplier", 1)), float(m.get("offset", 0)))
    return out


@pytest.mark.parametrize("name", ["wam", *(pytest.param(n, marks=pytest.mark.slow) for n in URDFS if n != "wam")])
def test_fk_matches_pytorch_kinematics(name):
    torch = pytest.importorskip("torch")
    pk = pytest.importorskip("pytorch_kinematics")
    path = URDFS[name]
    robot = Robot.from_urdf(path)
    q = random_q(robot, 64, seed=1).astype(np.float32)
    T = np.asarray(forward_kinematics(robot, q))
    chain = pk.build_chain_from_urdf(Path(path).read_bytes())
    values = {n: q[:, i] for i, n in enumerate(robot.joint_names)}
    for jn, (src, mult, off) in mimic_table(path).items():
        values[jn] = mult * values[src] + off
    th = {n: torch.tensor(values[n], dtype=torch.float32) for n in chain.get_joint_parameter_names()}
    ref = chain.forward_kinematics(th)
    err = max(
        np.abs(ref[ln].get_matrix().numpy() - T[:, i]).max() for i, ln in enumerate(robot.link_names) if ln in ref
    )
    assert len(ref) >= robot.num_links - 1
    assert err <= 1e-4, err


@pytest.mark.slow
def test_fk_float64_matches_pytorch_kinematics():
    torch = pytest.importorskip("torch")
    pk = pytest.importorskip("pytorch_kinematics")
    path = URDFS["ur5_rail"]
    with jax.enable_x64(True):
        robot = Robot.from_urdf(path, dtype=np.float64)
        q = random_q(robot, 32, seed=2)
        T = np.asarray(forward_kinematics(robot, jnp.asarray(q, jnp.float64)))
        assert T.dtype == np.float64
    chain = pk.build_chain_from_urdf(Path(path).read_bytes()).to(dtype=torch.float64)
    th = {n: torch.tensor(q[:, i], dtype=torch.float64) for i, n in enumerate(robot.joint_names)}
    ref = chain.forward_kinematics(th)
    err = max(np.abs(ref[ln].get_matrix().numpy() - T[:, i]).max() for i, ln in enumerate(robot.link_names))
    assert err <= 1e-5, err


# Written out again from shared/facts.md (not imported from nbvjax.robots).
WAM_DH = [
    (0, -math.pi / 2, 0),
    (0, math.pi / 2, 0),
    (0.045, -math.pi / 2, 0.55),
    (-0.045, math.pi / 2, 0),
    (0, -math.pi / 2, 0.30),
    (0, math.pi / 2, 0),
    (0, 0, 0.060),
]


@pytest.mark.slow
def test_wam_fk_matches_dh_table():
    robot = Robot.from_urdf(URDFS["wam"])
    q = random_q(robot, 16, seed=3)
    T = np.asarray(forward_kinematics(robot, q.astype(np.float32)), np.float64)
    for b in range(len(q)):
        D = _t(0, 0, 0.346)  # base plate -> DH frame 0
        for i, (a, alpha, d) in enumerate(WAM_DH):
            qi = q[b, robot.joint_names.index(f"wam_j{i + 1}")]
            link = T[b, robot.link_names.index(f"wam_link{i + 1}")]
            np.testing.assert_allclose(link, D @ _rz(qi), atol=2e-5)  # URDF link i = DH frame i-1 turned by q_i
            D = D @ _rz(qi) @ _t(0, 0, d) @ _t(a, 0, 0) @ _rx(alpha)
        np.testing.assert_allclose(T[b, robot.link_names.index("wam_tool")], D, atol=2e-5)
        # BarrettHand fingertips: modified DH (BH8 manual Table 9), palm at the flange.
        for k, (r, j) in enumerate([(-1, 1), (1, 1), (0, -1)], start=1):
            spread = q[b, robot.joint_names.index("bhand_f1_spread")] if k < 3 else 0.0
            q2 = q[b, robot.joint_names.index(f"bhand_f{k}_proximal")]
            md = lambda a, al, d, th: _rx(al) @ _t(a, 0, 0) @ _rz(th) @ _t(0, 0, d)
            tip = D @ md(r * 0.025, 0, 0.076, r * spread - math.pi / 2 * j) @ md(0.05, math.pi / 2, 0, q2)
            tip = tip @ md(0.07, 0, 0, q2 / 3 + math.radians(42)) @ md(0.05, -math.pi / 2, 0.0095, 0)
            np.testing.assert_allclose(T[b, robot.link_names.index(f"bhand_f{k}_tip")], tip, atol=2e-5)


def test_committed_urdf_is_the_generated_one():
    assert (Path(__file__).parents[1] / "robots" / "wam_bhand.urdf").read_text() == wam_bhand_urdf_text()


@pytest.mark.slow
@pytest.mark.parametrize("name", ["wam", "branching"])
def test_jacobian_matches_jacfwd_and_finite_differences(name):
    robot = Robot.from_urdf(URDFS[name])
    link = "bhand_grasp" if name == "wam" else "finger_b"
    i = robot.link_index(link)
    q = jnp.asarray(random_q(robot, 4, seed=4), jnp.float32)
    J = np.asarray(jacobian(robot, q, link))

    def pose(qq):
        return forward_kinematics(robot, qq)[i]

    for b in range(q.shape[0]):
        dT = np.asarray(jax.jacfwd(pose)(q[b]))  # (4, 4, dof)
        R = np.asarray(pose(q[b]))[:3, :3]
        W = np.einsum("ijk,lj->kil", dT[:3, :3], R)  # dR R^T = [w]x
        w = np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], axis=1)
        np.testing.assert_allclose(J[b, :3], dT[:3, 3], atol=1e-4)
        np.testing.assert_allclose(J[b, 3:], w.T, atol=1e-4)
    # Central finite differences in float64 NumPy-side perturbations.
    eps = 1e-3
    q0 = np.asarray(q[0], np.float64)
    for k in range(robot.num_joints):
        dq = np.zeros_like(q0)
        dq[k] = eps
        Tp = np.asarray(pose(jnp.asarray(q0 + dq, jnp.float32)), np.float64)
        Tm = np.asarray(pose(jnp.asarray(q0 - dq, jnp.float32)), np.float64)
        np.testing.assert_allclose((Tp[:3, 3] - Tm[:3, 3]) / (2 * eps), J[0, :3, k], atol=2e-3)


@pytest.mark.slow
def test_fk_jit_vmap_grad():
    robot = Robot.from_urdf(URDFS["wam"])
    q = jnp.asarray(random_q(robot, 3, seed=5), jnp.float32)
    a = jax.jit(forward_kinematics)(robot, q)
    b = jax.vmap(forward_kinematics, in_axes=(None, 0))(robot, q)
    np.testing.assert_allclose(a, b, atol=1e-6)
    i = robot.link_index("bhand_grasp")
    g = jax.grad(lambda qq: forward_kinematics(robot, qq)[i, 0, 3])(q[0])
    np.testing.assert_allclose(g, np.asarray(jacobian(robot, q[0], "bhand_grasp"))[0], atol=1e-4)
    rel = np.asarray(link_poses(robot, q[0], ["bhand_f1_tip"], relative_to="bhand_palm"))[0]
    T = np.asarray(a[0])
    np.testing.assert_allclose(
        rel, np.linalg.inv(T[robot.link_index("bhand_palm")]) @ T[robot.link_index("bhand_f1_tip")], atol=1e-5
    )


def test_mesh_files_absent_still_loads_and_mimic_applies():
    robot = Robot.from_urdf(URDFS["branching"])
    assert "finger_b_joint" not in robot.joint_names and "finger_a_joint" in robot.joint_names
    q = np.zeros(robot.num_joints, np.float32)
    q[robot.joint_index("finger_a_joint")] = 0.5
    T = np.asarray(link_poses(robot, q, ["finger_b", "finger_slide"], relative_to="gripper"))
    np.testing.assert_allclose(T[0, :3, :3], _rx(-0.5 + 0.1)[:3, :3], atol=1e-6)
    np.testing.assert_allclose(T[1, :3, 3], [0, 0, 0.04 + 0.05 * 0.5], atol=1e-6)


def test_bad_inputs(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        Robot.from_urdf(tmp_path / "missing.urdf")
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'></robot")
    with pytest.raises(ValueError, match="malformed"):
        Robot.from_urdf(bad)
    robot = Robot.from_urdf(URDFS["ur5_rail"])
    with pytest.raises(ValueError, match="q must have shape"):
        forward_kinematics(robot, np.zeros((2, 3), np.float32))
    with pytest.raises(ValueError, match="floating"):
        forward_kinematics(robot, np.zeros(7, np.int32))
    with pytest.raises(ValueError, match="unknown link"):
        jacobian(robot, np.zeros(7, np.float32), "no_such_link")
    with pytest.raises(ValueError, match="unknown link"):
        link_poses(robot, np.zeros(7, np.float32), ["tool0", "nope"])
