"""Serial-chain forward kinematics with an analytic geometric Jacobian, for the IK inner loop.

The chain from the root to one link is static, so it is unrolled: fixed joints are folded into the
origin of the next moving joint (and into a final tool transform), and each revolute joint's local
rotation ``O_R @ Rodrigues(axis, v)`` is written as ``M0 + sin(v) M1 + cos(v) M2`` with constant 3x3
matrices. One FK pass (a ``lax.scan`` over the moving joints, one small product each) gives the tool pose
and, from the joint origins and world axes, the geometric Jacobian ``J_i = [z_i x (p_tool - p_i); z_i]``
(revolute) or ``[z_i; 0]`` (prismatic); mimic joints add ``multiplier`` times their column to their source joint.
Everything here is written for one configuration (no batch axes): callers ``vmap``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from nbvjax.kinematics.joint_types import PRISMATIC, REVOLUTE
from nbvjax.kinematics.robot import Robot


def _skew(a):
    z = jnp.zeros((), a.dtype)
    return jnp.stack([jnp.stack([z, -a[2], a[1]]), jnp.stack([a[2], z, -a[0]]), jnp.stack([-a[1], a[0], z])])


def chain_constants(robot: Robot, chain: tuple[int, ...], dtype):
    """Constants of the root-to-link ``chain`` (a pytree of arrays) and its static joint description.

    Returns ``(consts, spec)``: ``consts["P"][k]`` is the ``(3, 11)`` matrix ``[M0 | M1 | M2 | O_p | O_R a]`` of
    moving joint k (M's zero for a prismatic joint, ``M0 = O_R``), ``consts["tool"]`` the ``(4, 4)`` fixed
    transform after the last moving joint, ``consts["mult"]``/``consts["offset"]`` the mimic maps; ``spec`` is
    a tuple of ``(link_type, q_index)`` per moving joint (static).
    """
    eye = jnp.eye(4, dtype=dtype)
    pending = eye  # fixed transforms accumulated since the last moving joint
    P, spec, mult, offs = [], [], [], []
    for i in chain[1:]:
        O = pending @ robot.joint_origin[i].astype(dtype)
        t = robot.link_type[i]
        if t not in (REVOLUTE, PRISMATIC) or robot.link_q_index[i] < 0:
            pending = O
            continue
        a = robot.joint_axis[i].astype(dtype)
        OR, Op = O[:3, :3], O[:3, 3]
        if t == REVOLUTE:
            K = _skew(a)
            K2 = K @ K
            M0, M1, M2 = OR @ (jnp.eye(3, dtype=dtype) + K2), OR @ K, -(OR @ K2)
        else:
            M0, M1, M2 = OR, jnp.zeros((3, 3), dtype), jnp.zeros((3, 3), dtype)
        P.append(jnp.concatenate([M0, M1, M2, Op[:, None], (OR @ a)[:, None]], axis=1))
        spec.append((int(t), int(robot.link_q_index[i])))
        mult.append(robot.joint_multiplier[i].astype(dtype))
        offs.append(robot.joint_offset[i].astype(dtype))
        pending = eye
    consts = {
        "P": jnp.stack(P) if P else jnp.zeros((0, 3, 11), dtype),
        "tool": pending,
        "mult": jnp.stack(mult) if mult else jnp.zeros((0,), dtype),
        "offset": jnp.stack(offs) if offs else jnp.zeros((0,), dtype),
    }
    return consts, tuple(spec)


def chain_fk_jacobian(consts, spec, q, dof: int):
    """Tool rotation ``(3, 3)``, position ``(3,)`` and geometric Jacobian ``(6, dof)`` (rows: linear, angular;
    root frame) of the chain at the full actuated configuration ``q`` ``(dof,)``.

    The joints run in a ``lax.scan`` whose body is written entry by entry: under ``vmap`` each entry is one
    elementwise op over the batch, and the scan's loop boundary keeps XLA from fusing (and so recomputing)
    the whole chain upstream of every consumer, which an unrolled chain suffers on CPU."""
    dtype = q.dtype
    n = len(spec)
    if n == 0:
        tool = consts["tool"]
        return tool[:3, :3], tool[:3, 3], jnp.zeros((6, dof), dtype)
    qi = np.array([i for _, i in spec], dtype=np.int32)
    prism = np.array([t == PRISMATIC for t, _ in spec])
    v = consts["mult"] * q[qi] + consts["offset"]  # (n,) joint values
    sc = jnp.stack([jnp.sin(v), jnp.cos(v), jnp.where(prism, v, 0.0)], axis=1)  # (n, 3)

    def body(carry, x):
        R, p = carry
        P, (s, c, d) = x[0], x[1]
        RP = [[R[r, 0] * P[0, k] + R[r, 1] * P[1, k] + R[r, 2] * P[2, k] for k in range(11)] for r in range(3)]
        pj = [p[r] + RP[r][9] for r in range(3)]
        z = [RP[r][10] for r in range(3)]
        # Prismatic: M1 = M2 = 0, so R = M0 terms only; the slide d = v moves p along z.
        Rn = jnp.stack(
            [jnp.stack([RP[r][j] + s * RP[r][3 + j] + c * RP[r][6 + j] for j in range(3)]) for r in range(3)]
        )
        pn = jnp.stack([pj[r] + d * z[r] for r in range(3)])
        return (Rn, pn), (jnp.stack(pj), jnp.stack(z))

    (R, p), (O, Z) = jax.lax.scan(
        body, (jnp.eye(3, dtype=dtype), jnp.zeros(3, dtype)), (consts["P"], (sc[:, 0], sc[:, 1], sc[:, 2]))
    )
    tool = consts["tool"]
    p_tool = p + R @ tool[:3, 3]
    R_tool = R @ tool[:3, :3]
    lin = jnp.where(prism[:, None], Z, jnp.cross(Z, p_tool[None, :] - O))  # (n, 3)
    ang = jnp.where(prism[:, None], 0.0, Z)
    cols = consts["mult"][:, None] * jnp.concatenate([lin, ang], axis=1)  # (n, 6)
    J = [None] * dof
    for k, i in enumerate(qi.tolist()):
        J[i] = cols[k] if J[i] is None else J[i] + cols[k]
    zero = jnp.zeros(6, dtype)
    return R_tool, p_tool, jnp.stack([zero if c is None else c for c in J], axis=1)


def so3_log(R):
    """Rotation vector of a rotation matrix (rad), robust at 0 and near pi."""
    dtype = R.dtype
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    cos = jnp.clip(0.5 * (tr - 1.0), -1.0, 1.0)
    w = 0.5 * jnp.stack([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])  # sin(theta) * axis
    sin = jnp.sqrt(jnp.dot(w, w))
    theta = jnp.arctan2(sin, cos)  # well conditioned at every angle, unlike arccos(cos)
    small = theta < 1e-3
    generic = jnp.where(small, 1.0 + theta * theta / 6.0, theta / jnp.where(small, 1.0, sin)) * w
    # Near pi: axis from the diagonal of (R + I) / 2 = a a^T (largest column), sign from w.
    B = 0.5 * (R + R.T)  # = cos I + (1 - cos) a a^T
    S = (B - cos * jnp.eye(3, dtype=dtype)) / jnp.maximum(1.0 - cos, 1e-6)  # = a a^T
    j = jnp.argmax(jnp.diagonal(S))
    col = S[:, j] / jnp.sqrt(jnp.maximum(S[j, j], 1e-12))
    col = jnp.where(jnp.dot(col, w) < 0, -col, col)
    near_pi = theta > np.pi - 1e-2
    return jnp.where(near_pi, theta * col, generic)


def so3_left_jacobian_inverse(w):
    """``J_l^{-1}(w)``: d log(exp(d) exp(w)) / d d at d = 0."""
    dtype = w.dtype
    theta2 = jnp.dot(w, w)
    theta = jnp.sqrt(theta2)
    small = theta < 1e-2
    t = jnp.where(small, 1.0, theta)
    # Clamp away from pi, where the log is not differentiable (the coefficient blows up).
    t = jnp.minimum(t, np.pi - 1e-2)
    c2 = jnp.where(small, 1.0 / 12.0 + theta2 / 720.0, 1.0 / (t * t) - (1.0 + jnp.cos(t)) / (2.0 * t * jnp.sin(t)))
    K = _skew(w)
    return jnp.eye(3, dtype=dtype) - 0.5 * K + c2 * (K @ K)


__all__ = ["chain_constants", "chain_fk_jacobian", "so3_left_jacobian_inverse", "so3_log"]
