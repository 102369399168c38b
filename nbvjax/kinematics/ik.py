"""Batched inverse kinematics with optimistix (Levenberg-Marquardt), many targets x many seeds at once.

All (target, seed) problems form one flat batch solved by one vmapped ``optimistix.least_squares`` (one
while_loop over the batch, ``max_steps`` fixed, ``throw=False``). The residual (position error, weighted
rotation vector) carries an analytic Jacobian (geometric Jacobian from one unrolled FK pass, see
``_chain``) through a ``custom_jvp``, and the damped step is solved by normal equations with an unrolled
Cholesky (``_linsolve``), so every operation is elementwise over the batch. A second flat batch then runs
1.5 x ``max_steps`` iterations on the best 2 seeds of every target (polishing) and on 16 fresh random
in-limit seeds for each of the worst 10% of targets (rescue; deterministic PRNG key); the best candidate per
target wins.

The target is ``T_root_link`` of one link (root frame, metres). Only the ``free`` actuated joints move
(default: the joints on the root-to-target chain); every other joint keeps its value from ``q_fixed`` (or
from the seed). Joint limits hold by construction: each bounded free joint is ``q = c + h sin(u)`` of an
unconstrained ``u`` (``c``, ``h`` the centre and half-range), continuous joints are ``q = u``; returned
joints are additionally clipped into the limits and their errors recomputed from that q. A target that no
seed reaches is reported with ``success = False``; nothing raises inside the solve.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import optimistix as optx
from jaxtyping import Array, Bool, Float

from nbvjax._checks import as_float_array, check_rigid, require
from nbvjax.kinematics._chain import chain_constants, chain_fk_jacobian, so3_left_jacobian_inverse, so3_log
from nbvjax.kinematics._linsolve import NormalCholesky
from nbvjax.kinematics.fk import check_q
from nbvjax.kinematics.robot import Robot


class IKResult(eqx.Module):
    """Best solution per target over the seeds."""

    q: Float[Array, "*batch dof"]  # full actuated configuration (rad / m)
    success: Bool[Array, " *batch"]  # position_error <= tol and rotation_error <= tol
    position_error: Float[Array, " *batch"]  # m, |p - p_target|
    rotation_error: Float[Array, " *batch"]  # rad, angle of R_target^T R


def _errors(R, p, target_R, target_p):
    pos = jnp.linalg.norm(p - target_p, axis=-1)
    cos = 0.5 * (jnp.sum(R * target_R, axis=(-2, -1)) - 1.0)
    d = R @ jnp.swapaxes(target_R, -1, -2)
    w = 0.5 * jnp.stack([d[..., 2, 1] - d[..., 1, 2], d[..., 0, 2] - d[..., 2, 0], d[..., 1, 0] - d[..., 0, 1]], -1)
    rot = jnp.arctan2(jnp.linalg.norm(w, axis=-1), cos)  # angle of R_target^T R, accurate near 0 too
    return pos, rot


@eqx.filter_jit
def _solve(robot, T_target, seeds, q_fixed, q_reference, chain, free, max_steps, pos_tol, rot_tol, rot_weight, rtol, atol,
           polish_seeds=2, polish_steps=None, rescue_fraction=0.1, rescue_seeds=16):
    # T_target: (B, 4, 4); seeds: (B, S, dof); q_fixed: (B, dof); q_reference: (B, dof) or None.
    dtype = seeds.dtype
    B, S, dof = seeds.shape
    free_idx = np.array(free, dtype=np.int32)
    lo = robot.lower[free_idx].astype(dtype)
    hi = robot.upper[free_idx].astype(dtype)
    bounded = jnp.isfinite(lo) & jnp.isfinite(hi)
    c = jnp.where(bounded, 0.5 * (lo + hi), 0.0)
    h = jnp.where(bounded, 0.5 * (hi - lo), 1.0)
    consts, spec = chain_constants(robot, chain, dtype)
    w_rot = jnp.asarray(rot_weight, dtype)

    def to_q(u, base, sin_param):
        qf = jnp.where(bounded, c + h * jnp.sin(u), u) if sin_param else u
        return base.at[free_idx].set(qf)

    def make_residual(sin_param):
        def res_jac(u, args):
            base, target_R, target_p = args
            R, p, J = chain_fk_jacobian(consts, spec, to_q(u, base, sin_param), dof)
            w = so3_log(R @ target_R.T)  # rotation error in the root frame
            Jf = J[:, free_idx]
            if sin_param:
                Jf = Jf * jnp.where(bounded, h * jnp.cos(u), 1.0)[None, :]
            Jr = jnp.concatenate([Jf[:3], w_rot * (so3_left_jacobian_inverse(w) @ Jf[3:])])
            return jnp.concatenate([p - target_p, w_rot * w]), Jr

        # Analytic Jacobian: optimistix linearises through this rule instead of autodiff through FK.
        @jax.custom_jvp
        def residual(u, args):
            return res_jac(u, args)[0]

        @residual.defjvp
        def _residual_jvp(primals, tangents):
            u, args = primals
            r, Jr = res_jac(u, args)
            return r, Jr @ tangents[0]

        return residual

    solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol, linear_solver=NormalCholesky())

    def run_lm(q0, base, target_R, target_p, sin_param, steps):
        base = base.at[free_idx].set(q0[free_idx])
        if sin_param:
            s = jnp.clip((q0[free_idx] - c) / h, -0.999, 0.999)
            u0 = jnp.where(bounded, jnp.arcsin(s), q0[free_idx])
        else:
            u0 = q0[free_idx]
        sol = optx.least_squares(make_residual(sin_param), solver, u0, args=(base, target_R, target_p),
                                 max_steps=steps, throw=False)  # fmt: skip
        u = jnp.where(jnp.all(jnp.isfinite(sol.value)), sol.value, u0)
        q = to_q(u, base, sin_param)
        q = q.at[free_idx].set(jnp.clip(q[free_idx], lo, hi))
        R, p, _ = chain_fk_jacobian(consts, spec, q, dof)
        pos, rot = _errors(R, p, target_R, target_p)
        return q, pos, rot

    def flat(x, k):
        return jnp.broadcast_to(x[:, None], (B, k) + x.shape[1:]).reshape((B * k,) + x.shape[1:])

    # Stage 1: every seed of every target, joint limits by the sin parameterisation. One flat batch of
    # B*S problems: the vmapped optimistix solve is one while_loop over the whole batch.
    tR, tp = T_target[:, :3, :3], T_target[:, :3, 3]
    q_all, pos, rot = jax.vmap(lambda *a: run_lm(*a, True, max_steps))(
        seeds.reshape(B * S, dof), flat(q_fixed, S), flat(tR, S), flat(tp, S))
    q_all, pos, rot = q_all.reshape(B, S, dof), pos.reshape(B, S), rot.reshape(B, S)
    # Stage 2, one more flat batch (one while_loop): (a) polish: the best K seeds of every target get more
    # steps -- most stage-1 misses are slow convergence, the sin map's slope vanishing near a limit; (b)
    # rescue: the F targets worst after stage 1 restart from R fresh in-limit seeds (wrong basins).
    # Candidates of both stages compete.
    K = min(polish_seeds, S)
    F = min(B, int(np.ceil(rescue_fraction * B))) if rescue_seeds > 0 else 0
    R_ = rescue_seeds if F > 0 else 0
    polish_steps = (3 * max_steps) // 2 if polish_steps is None else polish_steps
    if (K > 0 or F > 0) and polish_steps > 0:
        err1 = jnp.where(jnp.isfinite(pos), pos, jnp.inf) / pos_tol + jnp.where(jnp.isfinite(rot), rot, jnp.inf) / rot_tol
        order = jnp.argsort(err1, axis=1)
        q0 = jnp.take_along_axis(q_all, order[:, :K, None], axis=1).reshape(B * K, dof)
        tgt = jnp.repeat(jnp.arange(B), K)
        if F > 0:
            worst = jnp.argsort(-jnp.min(err1, axis=1))[:F]
            key = jax.random.PRNGKey(0)
            lo_s = jnp.where(bounded, lo, -np.pi)
            hi_s = jnp.where(bounded, hi, np.pi)
            fresh = lo_s + (hi_s - lo_s) * jax.random.uniform(key, (F, R_, len(free)), dtype)
            qr0 = jnp.broadcast_to(q_fixed[worst][:, None, :], (F, R_, dof)).at[..., free_idx].set(fresh)
            q0 = jnp.concatenate([q0, qr0.reshape(F * R_, dof)])
            tgt = jnp.concatenate([tgt, jnp.repeat(worst, R_)])
        q2, pos2, rot2 = jax.vmap(lambda *a: run_lm(*a, True, polish_steps))(q0, q_fixed[tgt], tR[tgt], tp[tgt])
        q_all = jnp.concatenate([q_all, q2[: B * K].reshape(B, K, dof)], axis=1)
        pos = jnp.concatenate([pos, pos2[: B * K].reshape(B, K)], axis=1)
        rot = jnp.concatenate([rot, rot2[: B * K].reshape(B, K)], axis=1)
        if F > 0:
            put = lambda full, x: full.at[worst].set(x.reshape((F, R_) + x.shape[1:]))
            q_all = jnp.concatenate([q_all, put(jnp.broadcast_to(q_fixed[:, None], (B, R_, dof)), q2[B * K :])], axis=1)
            pos = jnp.concatenate([pos, put(jnp.full((B, R_), jnp.inf, dtype), pos2[B * K :])], axis=1)
            rot = jnp.concatenate([rot, put(jnp.full((B, R_), jnp.inf, dtype), rot2[B * K :])], axis=1)
    pos = jnp.where(jnp.isfinite(pos), pos, jnp.inf)
    rot = jnp.where(jnp.isfinite(rot), rot, jnp.inf)
    ok = (pos <= pos_tol) & (rot <= rot_tol)
    err = pos / pos_tol + rot / rot_tol
    if q_reference is None:
        score = jnp.where(ok, err, 1e6 + err)
    else:
        dist = jnp.max(jnp.abs(q_all - q_reference[:, None, :])[..., free_idx], axis=-1)
        score = jnp.where(ok, dist, 1e6 + err)
    best = jnp.argmin(score, axis=1)
    take = lambda x: jnp.take_along_axis(x, best.reshape((B, 1) + (1,) * (x.ndim - 2)), axis=1)[:, 0]
    return IKResult(take(q_all), take(ok), take(pos), take(rot))


def solve_ik(
    robot: Robot,
    target_link: str,
    T_root_target: Float[Array, "*batch 4 4"] | jaxlie.SE3,
    seeds: Float[Array, "seeds dof"] | Float[Array, "*batch seeds dof"],
    *,
    q_fixed: Float[Array, " dof"] | Float[Array, "*batch dof"] | None = None,
    free_joints: tuple[str, ...] | None = None,
    q_reference: Float[Array, " dof"] | Float[Array, "*batch dof"] | None = None,
    max_steps: int = 40,
    position_tolerance: float = 1e-3,
    rotation_tolerance: float = 1e-2,
    rotation_weight: float = 0.2,
    rtol: float = 1e-7,
    atol: float = 1e-7,
) -> IKResult:
    """Solve ``T_root_link(q) = T_root_target`` for every target, trying every seed, keeping the best.

    Args:
        robot: the robot.
        target_link: name of the link whose pose is prescribed (e.g. ``"bhand_grasp"``).
        T_root_target: target poses in the root frame, ``(..., 4, 4)`` or a ``jaxlie.SE3`` of batch ``(...)``.
        seeds: initial configurations, full actuated vectors: ``(S, dof)`` shared by all targets or
            ``(..., S, dof)`` per target. Only their free entries matter unless ``q_fixed`` is None.
        q_fixed: values of the non-free joints, ``(dof,)`` or ``(..., dof)``; default the first seed.
        free_joints: actuated joints the solver may move; default ``robot.chain_joints(target_link)``.
        q_reference: if given, among successful seeds the one nearest (max-norm over free joints) to it
            wins, else the one with the smallest normalised pose error.
        max_steps: Levenberg-Marquardt iterations over all seeds (fixed; static); the polishing stage runs
            ``3 * max_steps // 2`` on the best 2 seeds per target and on 16 fresh seeds for each of the
            worst 10% of targets.
        position_tolerance, rotation_tolerance: success thresholds (m, rad).
        rotation_weight: metres per radian weighting the rotation residual against the position residual.
        rtol, atol: optimistix convergence tolerances.

    Returns:
        ``IKResult`` with batch shape ``(...)`` (the targets' batch shape).
    """
    if not isinstance(robot, Robot):
        raise ValueError(f"robot must be an nbvjax.Robot, got {type(robot).__name__}")
    chain = robot.chain(target_link)
    T = check_rigid(T_root_target, "T_root_target")
    batch = T.get_batch_axes()
    dof = robot.num_joints
    seeds = check_q(robot, seeds, "seeds")
    require(seeds.ndim >= 2, f"seeds must have shape (S, {dof}) or (..., S, {dof}), got {tuple(seeds.shape)}")
    require(seeds.ndim == 2 or seeds.shape[:-2] == batch,
            f"seeds must have shape (S, {dof}) or {batch + (-1, dof)}, got {tuple(seeds.shape)}")  # fmt: skip
    require(seeds.shape[-2] >= 1, "seeds must hold at least one seed")
    if free_joints is None:
        free_joints = robot.chain_joints(target_link)
    if isinstance(free_joints, str):
        free_joints = (free_joints,)
    free = tuple(sorted({robot.joint_index(n) for n in free_joints}))
    require(len(free) > 0, f"free_joints is empty: no actuated joint moves {target_link!r}")
    dtype = seeds.dtype
    n = int(np.prod(batch, dtype=np.int64))
    S = seeds.shape[-2]
    seeds_b = jnp.broadcast_to(seeds, batch + (S, dof)).reshape(n, S, dof)

    def per_target(x, name):
        if x is None:
            return None
        x = check_q(robot, x, name).astype(dtype)
        require(x.ndim == 1 or x.shape[:-1] == batch, f"{name} must have shape ({dof},) or {batch + (dof,)}, got {tuple(x.shape)}")
        return jnp.broadcast_to(x, batch + (dof,)).reshape(n, dof)

    qf = per_target(q_fixed, "q_fixed")
    if qf is None:
        qf = seeds_b[:, 0, :]
    qr = per_target(q_reference, "q_reference")
    require(isinstance(max_steps, int) and max_steps >= 1, f"max_steps must be a positive int, got {max_steps!r}")
    target = T.as_matrix().astype(dtype).reshape(n, 4, 4)
    res = _solve(robot, target, seeds_b, qf, qr, chain, free, max_steps, float(position_tolerance),
                 float(rotation_tolerance), float(rotation_weight), float(rtol), float(atol))  # fmt: skip
    return jax.tree_util.tree_map(lambda x: x.reshape(batch + x.shape[1:]), res)
