"""Batched inverse kinematics with optimistix: a work queue of (target, seed) attempts over a fixed pool of
solver slots, each slot running a Levenberg-Marquardt solver (``IKLevenbergMarquardt``, an optimistix
least-squares solver) on one attempt at a time.

Every target has an ordered list of attempts: its seeds, nearest first (task-space distance of the seed's
link pose to the target), then shared fresh random in-limit seeds (rescue; deterministic PRNG key). One
``lax.while_loop`` steps all slots at once (the solver's ``step`` vmapped over the slots). A slot whose
attempt ends (converged within a margin of the tolerances, stalled, or ``max_steps`` used) records its
candidate for its target and takes the next queued attempt of a target that is still unsolved, so a target
stops being worked on as soon as one attempt solves it and no slot idles while the batch waits for its
slowest problem. With ``q_reference`` every given seed is still tried (the successful solution nearest the
reference wins); rescue seeds only go to unsolved targets and are capped at ``1.6 x`` the number of targets
in total. The shapes are static, so ``solve_ik`` runs under ``jit`` / ``vmap``.

The residual is (position error, weighted rotation vector) with its analytic Jacobian (geometric Jacobian
from one FK pass, see ``_chain``) returned as the residual function's ``aux``; the damped normal equations
are solved by an unrolled Cholesky (``_linsolve``), so all the arithmetic is elementwise over the slots.

The target is ``T_root_link`` of one link (root frame, metres). Only the ``free`` actuated joints move
(default: the joints on the root-to-target chain); every other joint keeps its value from ``q_fixed`` (or
from the seed). Joint limits hold by construction: each bounded free joint is ``q = c + h sin(u)`` of an
unconstrained ``u`` (``c``, ``h`` the centre and half-range), continuous joints are ``q = u``; returned
joints are additionally clipped into the limits and their errors recomputed from that q by FK. A target
that no attempt reaches is reported with ``success = False``; nothing raises inside the solve.
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import optimistix as optx
from jaxtyping import Array, Bool, Float, Int, Scalar

from nbvjax._checks import check_rigid, require
from nbvjax.kinematics._chain import chain_constants, chain_fk_jacobian, so3_left_jacobian_inverse, so3_log
from nbvjax.kinematics._linsolve import cholesky_solve
from nbvjax.kinematics.fk import check_q
from nbvjax.kinematics.robot import Robot

RESCUE_SEEDS = 16  # fresh random seeds queued per target after its own seeds
RESCUE_BUDGET = 1.6  # rescue attempts in total, per target of the batch
CONVERGED_MARGIN = 0.25  # an attempt stops once within this fraction of both tolerances


class IKResult(eqx.Module):
    """Best solution per target over the seeds."""

    q: Float[Array, "*batch dof"]  # full actuated configuration (rad / m)
    success: Bool[Array, " *batch"]  # position_error <= tol and rotation_error <= tol
    position_error: Float[Array, " *batch"]  # m, |p - p_target|
    rotation_error: Float[Array, " *batch"]  # rad, angle of R_target^T R


# ---------------------------------------------------------------------------------------------------------
# The optimistix solver


class _LMState(eqx.Module):
    y_eval: Array  # the point to evaluate next
    r: Array  # residual at the accepted point y
    jac: Array  # its Jacobian
    f: Scalar  # |r|^2
    pred: Scalar  # predicted reduction of |r|^2 for the step y -> y_eval
    lam: Scalar  # damping
    nu: Scalar  # damping growth after a rejection (Nielsen)
    best_f: Scalar  # lowest |r|^2 when the stall counter was last reset
    stall: Int[Array, ""]  # steps since |r|^2 last fell below (1 - stall_decrease) best_f
    first: Bool[Array, ""]
    terminate: Bool[Array, ""]
    num_steps: Int[Array, ""]


class IKLevenbergMarquardt(optx.AbstractLeastSquaresSolver):
    """Levenberg-Marquardt for small dense least-squares problems whose residual function returns its own
    Jacobian: ``fn(y, args) -> (residual (m,), jacobian (m, n))`` (use ``has_aux=True``; ``y`` a flat vector).

    Each step evaluates ``fn`` once (at the proposed point), accepts the step when it reduces ``|r|^2``
    (gain ratio ``rho > 0``), updates the damping the Nielsen way (``lam *= max(1/3, 1 - (2 rho - 1)^3)`` on
    acceptance, ``lam *= nu, nu *= 2`` on rejection; initially ``tau max diag(J^T J)``) and solves
    ``(J^T J + lam I) dy = -J^T r`` by an unrolled Cholesky. It terminates when ``|r| <= atol`` (converged),
    when the step is below ``rtol`` (max norm, relative to ``1 + |y|``), or when ``|r|^2`` has not dropped by a
    fraction ``stall_decrease`` in ``stall_steps`` steps (stalled, typically in a local minimum).
    Every operation is elementwise or a tiny unrolled product, so ``vmap`` over many problems is cheap.
    """

    rtol: float
    atol: float
    norm: Any = eqx.field(static=True, default=optx.max_norm)
    tau: float = 1e-3
    stall_steps: int = 4
    stall_decrease: float = 0.05

    def init(self, fn, y, args, options, f_struct, aux_struct, tags):
        del fn, args, options, aux_struct, tags
        dtype = y.dtype
        m, n = f_struct.shape[0], y.shape[0]
        zero = jnp.zeros((), dtype)
        return _LMState(
            y_eval=y,
            r=jnp.zeros((m,), dtype),
            jac=jnp.zeros((m, n), dtype),
            f=jnp.asarray(jnp.inf, dtype),
            pred=zero,
            lam=zero,
            nu=jnp.asarray(2.0, dtype),
            best_f=jnp.asarray(jnp.inf, dtype),
            stall=jnp.array(0),
            first=jnp.array(True),
            terminate=jnp.array(False),
            num_steps=jnp.array(0),
        )

    def step(self, fn, y, args, options, state, tags):
        del options, tags
        dtype = y.dtype
        r_e, J_e = fn(state.y_eval, args)
        f_e = jnp.sum(r_e * r_e)
        f_e = jnp.where(jnp.isfinite(f_e) & jnp.all(jnp.isfinite(J_e)), f_e, jnp.inf)
        rho = (state.f - f_e) / jnp.maximum(state.pred, jnp.finfo(dtype).tiny)
        accept = state.first | ((f_e < state.f) & (rho > 0))
        y = jnp.where(accept, state.y_eval, y)
        r = jnp.where(accept, r_e, state.r)
        J = jnp.where(accept, J_e, state.jac)
        f = jnp.where(accept, f_e, state.f)
        n = y.shape[0]
        # J^T J and J^T r as elementwise products + reductions (fused under vmap), not small matmuls.
        A = jnp.sum(J[:, :, None] * J[:, None, :], axis=0)
        g = jnp.sum(J * r[:, None], axis=0)
        diag_max = jnp.max(jnp.diagonal(A))
        lam = jnp.where(
            state.first,
            self.tau * diag_max,
            jnp.where(accept, state.lam * jnp.maximum(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), state.lam * state.nu),
        )
        lam = jnp.maximum(lam, 1e-12 * jnp.maximum(diag_max, 1.0))
        nu = jnp.where(accept, 2.0, 2.0 * state.nu)
        dy = -cholesky_solve(A + lam * jnp.eye(n, dtype=dtype), g)
        pred = -(2.0 * jnp.dot(g, dy) + jnp.dot(dy, A @ dy))  # |r|^2 - |r + J dy|^2
        improved = f < (1.0 - self.stall_decrease) * state.best_f
        best_f = jnp.where(improved, f, state.best_f)
        stall = jnp.where(improved, 0, state.stall + 1)
        converged = f <= self.atol * self.atol
        tiny_step = self.norm(dy) <= self.rtol * (1.0 + self.norm(y))
        terminate = converged | (stall >= self.stall_steps) | (tiny_step & ~state.first) | ~jnp.isfinite(f)
        state = _LMState(
            y_eval=y + dy,
            r=r,
            jac=J,
            f=f,
            pred=pred,
            lam=lam,
            nu=nu,
            best_f=best_f,
            stall=stall,
            first=jnp.array(False),
            terminate=terminate,
            num_steps=state.num_steps + 1,
        )
        return y, state, J

    def terminate(self, fn, y, args, options, state, tags):
        return state.terminate, optx.RESULTS.successful

    def postprocess(self, fn, y, aux, args, options, state, tags, result):
        return y, aux, {"num_steps": state.num_steps}


# ---------------------------------------------------------------------------------------------------------
# Residual


def _errors_from(R, p, target_R, target_p):
    pos = jnp.linalg.norm(p - target_p, axis=-1)
    cos = 0.5 * (jnp.sum(R * target_R, axis=(-2, -1)) - 1.0)
    d = R @ jnp.swapaxes(target_R, -1, -2)
    w = 0.5 * jnp.stack([d[..., 2, 1] - d[..., 1, 2], d[..., 0, 2] - d[..., 2, 0], d[..., 1, 0] - d[..., 0, 1]], -1)
    rot = jnp.arctan2(jnp.linalg.norm(w, axis=-1), cos)  # angle of R_target^T R, accurate near 0 too
    return pos, rot


class _Problem(eqx.Module):
    """The IK residual of one (target, attempt): ``u`` (free joints, sin-parameterised) -> (r, J)."""

    consts: Any
    c: Array
    h: Array
    bounded: Array
    w_rot: Array
    spec: tuple = eqx.field(static=True)
    free: tuple = eqx.field(static=True)
    dof: int = eqx.field(static=True)

    def to_q(self, u, base):
        qf = jnp.where(self.bounded, self.c + self.h * jnp.sin(u), u)
        return base.at[np.array(self.free)].set(qf)

    def to_u(self, q):
        return self.u_of_free(q[np.array(self.free)])

    def u_of_free(self, qf):
        s = jnp.clip((qf - self.c) / self.h, -0.999, 0.999)
        return jnp.where(self.bounded, jnp.arcsin(s), qf)

    def __call__(self, u, args):
        base, target_R, target_p = args
        R, p, J = chain_fk_jacobian(self.consts, self.spec, self.to_q(u, base), self.dof)
        w = so3_log(R @ target_R.T)  # rotation error in the root frame
        Jf = J[:, np.array(self.free)] * jnp.where(self.bounded, self.h * jnp.cos(u), 1.0)[None, :]
        Jr = jnp.concatenate([Jf[:3], self.w_rot * (so3_left_jacobian_inverse(w) @ Jf[3:])])
        return jnp.concatenate([p - target_p, self.w_rot * w]), Jr


# ---------------------------------------------------------------------------------------------------------
# The work queue


@eqx.filter_jit
def _solve(
    robot,
    T_target,
    seeds,
    q_fixed,
    q_reference,
    chain,
    free,
    max_steps,
    pos_tol,
    rot_tol,
    rot_weight,
    rtol,
    rescue_seeds=RESCUE_SEEDS,
    rescue_budget=RESCUE_BUDGET,
    slots=None,
    steps_per_refill=3,
):
    # T_target: (B, 4, 4); seeds: (B, S, dof) or (S, dof) shared; q_fixed: (B, dof); q_reference: (B, dof) or None.
    dtype = seeds.dtype
    B, dof = q_fixed.shape
    shared = seeds.ndim == 2
    S = seeds.shape[-2]
    nf = len(free)
    free_idx = np.array(free, dtype=np.int32)
    lo = robot.lower[free_idx].astype(dtype)
    hi = robot.upper[free_idx].astype(dtype)
    bounded = jnp.isfinite(lo) & jnp.isfinite(hi)
    consts, spec = chain_constants(robot, chain, dtype)
    prob = _Problem(
        consts,
        jnp.where(bounded, 0.5 * (lo + hi), 0.0),
        jnp.where(bounded, 0.5 * (hi - lo), 1.0),
        bounded,
        jnp.asarray(rot_weight, dtype),
        spec,
        tuple(free),
        dof,
    )
    tR, tp = T_target[:, :3, :3], T_target[:, :3, 3]
    atol = CONVERGED_MARGIN * min(pos_tol, rot_weight * rot_tol)  # |r| <= atol: both errors within the margin
    solver = IKLevenbergMarquardt(rtol=rtol, atol=atol)

    # Attempt order per target: its seeds by task-space distance of their link pose (nearest first).
    fk_seed = jax.vmap(lambda q: chain_fk_jacobian(consts, spec, q, dof)[:2])
    if shared:
        Rs, ps = fk_seed(seeds)  # (S, 3, 3), (S, 3)
        Rs, ps = Rs[None], ps[None]
    else:
        Rs, ps = jax.vmap(fk_seed)(seeds)  # (B, S, ...)
    dpos, drot = _errors_from(Rs, ps, tR[:, None], tp[:, None])
    order = jnp.argsort(dpos + rot_weight * drot, axis=1).astype(jnp.int32)  # (B, S)
    R_ = rescue_seeds
    lo_s, hi_s = jnp.where(bounded, lo, -np.pi), jnp.where(bounded, hi, np.pi)
    fresh = lo_s + (hi_s - lo_s) * jax.random.uniform(jax.random.PRNGKey(0), (max(R_, 1), nf), dtype)
    A = S + R_  # attempts per target
    Q = B * A  # queue length: item i is attempt i // B of target i % B
    rescue_cap = int(np.ceil(rescue_budget * B)) if R_ > 0 else 0
    if slots is None:
        slots = int(np.clip(B // 4, 64, 1024))
    N = max(1, min(slots, Q))
    W = 4 * N  # queue window scanned per refill

    def seed_u(item):
        a, t = item // B, item % B
        s = order[t, jnp.minimum(a, S - 1)]
        q_seed = seeds[s] if shared else seeds[t, s]
        u_fresh = prob.u_of_free(fresh[jnp.clip(a - S, 0, max(R_, 1) - 1)])
        return jnp.where(a < S, prob.to_u(q_seed), u_fresh)

    f_struct = jax.ShapeDtypeStruct((6,), dtype)
    aux_struct = jax.ShapeDtypeStruct((6, nf), dtype)

    def slot_args(item):
        t = item % B
        return (q_fixed[t], tR[t], tp[t])

    def init_slot(item):
        u0 = seed_u(item)
        return u0, solver.init(prob, u0, slot_args(item), {}, f_struct, aux_struct, frozenset())

    def step_slot(u, state, item):
        u, state, _ = solver.step(prob, u, slot_args(item), {}, state, frozenset())
        return u, state

    v_init = jax.vmap(init_slot)
    v_step = jax.vmap(step_slot)

    def score_of(u, state, item):
        # Candidate of a finished slot: errors at its accepted point (from its residual), score for the target.
        t = item % B
        r = state.r
        pos = jnp.linalg.norm(r[:3])
        rot = jnp.linalg.norm(r[3:]) / rot_weight
        pos = jnp.where(jnp.isfinite(pos), pos, jnp.inf)
        rot = jnp.where(jnp.isfinite(rot), rot, jnp.inf)
        ok = (pos <= pos_tol) & (rot <= rot_tol)
        err = pos / pos_tol + rot / rot_tol
        if q_reference is None:
            score = jnp.where(ok, err, 1e6 + err)
        else:
            qf = prob.to_q(u, q_fixed[t])
            dist = jnp.max(jnp.abs(qf - q_reference[t])[free_idx])
            score = jnp.where(ok, dist, 1e6 + err)
        return score, ok

    v_score = jax.vmap(score_of)

    def refill(carry):
        u, state, item, active, steps, ptr, n_rescue, best_score, best_u, solved = carry
        idle = ~active
        # Next queued items from ptr (window of W): skip solved targets (all of them, or only their rescue
        # attempts when q_reference asks for every seed to be tried); cap the rescue attempts.
        idx = ptr + jnp.arange(W, dtype=jnp.int32)
        t_idx, a_idx = idx % B, idx // B
        skip = solved[t_idx] if q_reference is None else (solved[t_idx] & (a_idx >= S))
        valid = (idx < Q) & ~skip
        rescue = a_idx >= S
        cum_res = jnp.cumsum(valid & rescue)
        valid = valid & (~rescue | (n_rescue + cum_res <= rescue_cap))
        cum = jnp.cumsum(valid)  # rank (1-based) of each valid window item
        n_idle = jnp.sum(idle)
        n_take = jnp.minimum(n_idle, cum[-1])
        # The k-th valid item goes to the k-th idle slot: scatter items by rank, gather by idle rank.
        by_rank = jnp.zeros((N + 1,), jnp.int32).at[jnp.where(valid & (cum <= N), cum, N + 1)].set(idx, mode="drop")
        rank = jnp.cumsum(idle)
        gets = idle & (rank <= n_take)
        new_item = jnp.where(gets, by_rank[jnp.minimum(rank, N)], item)
        # Consumed up to the last item taken; all of the window when the idle slots were not all filled.
        last = by_rank[jnp.clip(n_take, 0, N)] + 1
        ptr = jnp.where(n_take < n_idle, jnp.minimum(ptr + W, Q), jnp.where(n_take > 0, last, ptr)).astype(jnp.int32)
        n_rescue = n_rescue + jnp.sum(gets & (new_item // B >= S))
        u0, st0 = v_init(new_item)
        sel = lambda a, b: jnp.where(gets.reshape((N,) + (1,) * (a.ndim - 1)), a, b)
        u = sel(u0, u)
        state = jax.tree_util.tree_map(sel, st0, state)
        steps = jnp.where(gets, 0, steps)
        return u, state, new_item, active | gets, steps, ptr, n_rescue, best_score, best_u, solved

    def body(carry):
        u, state, item, active, steps, ptr, n_rescue, best_score, best_u, solved = carry

        def inner(_, c):
            # One solver step for every live slot; a slot that ends stays frozen until the refill.
            u, state, steps, done = c
            live = active & ~done
            u_n, state_n = v_step(u, state, item)
            sel = lambda a, b: jnp.where(live.reshape((N,) + (1,) * (a.ndim - 1)), a, b)
            u, state = sel(u_n, u), jax.tree_util.tree_map(sel, state_n, state)
            steps = steps + live
            done = done | (live & (state.terminate | (steps > max_steps)))  # max_steps updates after the seed
            return u, state, steps, done

        def run(c):
            return jax.lax.fori_loop(0, steps_per_refill, inner, c)

        u, state, steps, done = jax.lax.cond(
            jnp.any(active), run, lambda c: c, (u, state, steps, jnp.zeros((N,), bool))
        )
        # Record finished candidates: per target, the lowest score wins (scatter-min, then the argmin's u).
        score, ok = v_score(u, state, item)
        score = jnp.where(done, score, jnp.inf)
        t = item % B
        new_best = best_score.at[t].min(score)
        wins = done & (score <= new_best[t]) & (score < best_score[t])
        best_u = best_u.at[jnp.where(wins, t, B)].set(u, mode="drop")
        solved = solved.at[jnp.where(done & ok, t, B)].set(True, mode="drop")
        carry = (u, state, item, active & ~done, steps, ptr, n_rescue, new_best, best_u, solved)
        return refill(carry)

    def cond(carry):
        _, _, _, active, _, ptr, *_ = carry
        return jnp.any(active) | (ptr < Q)

    u0, st0 = v_init(jnp.zeros((N,), jnp.int32))
    carry = (
        u0,
        st0,
        jnp.zeros((N,), jnp.int32),
        jnp.zeros((N,), bool),
        jnp.zeros((N,), jnp.int32),
        jnp.int32(0),
        jnp.int32(0),
        jnp.full((B,), jnp.inf, dtype),
        jnp.zeros((B, nf), dtype),
        jnp.zeros((B,), bool),
    )
    carry = refill(carry)
    carry = jax.lax.while_loop(cond, body, carry)
    best_score, best_u = carry[7], carry[8]
    # Targets with no finite candidate keep their nearest seed.
    u_nearest = jax.vmap(seed_u)(jnp.arange(B, dtype=jnp.int32))
    best_u = jnp.where(
        jnp.isfinite(best_score)[:, None] & jnp.all(jnp.isfinite(best_u), axis=1, keepdims=True), best_u, u_nearest
    )
    q = jax.vmap(prob.to_q)(best_u, q_fixed)
    q = q.at[:, free_idx].set(jnp.clip(q[:, free_idx], lo, hi))
    R, p, _ = jax.vmap(lambda x: chain_fk_jacobian(consts, spec, x, dof))(q)
    pos, rot = _errors_from(R, p, tR, tp)
    pos = jnp.where(jnp.isfinite(pos), pos, jnp.inf)
    rot = jnp.where(jnp.isfinite(rot), rot, jnp.inf)
    return IKResult(q, (pos <= pos_tol) & (rot <= rot_tol), pos, rot)


def solve_ik(
    robot: Robot,
    target_link: str,
    T_root_target: Float[Array, "*batch 4 4"] | jaxlie.SE3,
    seeds: Float[Array, "seeds dof"] | Float[Array, "*batch seeds dof"],
    *,
    q_fixed: Float[Array, " dof"] | Float[Array, "*batch dof"] | None = None,
    free_joints: tuple[str, ...] | None = None,
    q_reference: Float[Array, " dof"] | Float[Array, "*batch dof"] | None = None,
    max_steps: int = 20,
    position_tolerance: float = 1e-3,
    rotation_tolerance: float = 1e-2,
    rotation_weight: float = 0.2,
    rtol: float = 1e-6,
    atol: float | None = None,
) -> IKResult:
    """Solve ``T_root_link(q) = T_root_target`` for every target, trying seeds until one succeeds.

    Args:
        robot: the robot.
        target_link: name of the link whose pose is prescribed (e.g. ``"bhand_grasp"``).
        T_root_target: target poses in the root frame, ``(..., 4, 4)`` or a ``jaxlie.SE3`` of batch ``(...)``.
        seeds: initial configurations, full actuated vectors: ``(S, dof)`` shared by all targets or
            ``(..., S, dof)`` per target. Only their free entries matter unless ``q_fixed`` is None. A target
            tries its seeds nearest first (by the seed's link pose), then up to 16 fresh random in-limit
            seeds while it is unsolved (at most ``1.6 x`` the number of targets such attempts in total).
        q_fixed: values of the non-free joints, ``(dof,)`` or ``(..., dof)``; default the first seed.
        free_joints: actuated joints the solver may move; default ``robot.chain_joints(target_link)``.
        q_reference: if given, every seed is tried and among the successful ones the one nearest
            (max-norm over free joints) to it wins; otherwise a target stops at its first success.
        max_steps: Levenberg-Marquardt steps per attempt (static); an attempt also ends once both errors
            are within a quarter of the tolerances, or when it stalls.
        position_tolerance, rotation_tolerance: success thresholds (m, rad).
        rotation_weight: metres per radian weighting the rotation residual against the position residual.
        rtol: an attempt also ends when its step is below ``rtol`` (max norm, relative to ``1 + |u|``).
        atol: unused (kept for compatibility; convergence is judged against the tolerances).

    Returns:
        ``IKResult`` with batch shape ``(...)`` (the targets' batch shape).
    """
    del atol
    if not isinstance(robot, Robot):
        raise ValueError(f"robot must be an nbvjax.Robot, got {type(robot).__name__}")
    chain = robot.chain(target_link)
    T = check_rigid(T_root_target, "T_root_target")
    batch = T.get_batch_axes()
    dof = robot.num_joints
    seeds = check_q(robot, seeds, "seeds")
    require(seeds.ndim >= 2, f"seeds must have shape (S, {dof}) or (..., S, {dof}), got {tuple(seeds.shape)}")
    require(
        seeds.ndim == 2 or seeds.shape[:-2] == batch,
        f"seeds must have shape (S, {dof}) or {batch + (-1, dof)}, got {tuple(seeds.shape)}",
    )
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
    seeds_b = seeds if seeds.ndim == 2 else seeds.reshape(n, S, dof)

    def per_target(x, name):
        if x is None:
            return None
        x = check_q(robot, x, name).astype(dtype)
        require(
            x.ndim == 1 or x.shape[:-1] == batch,
            f"{name} must have shape ({dof},) or {batch + (dof,)}, got {tuple(x.shape)}",
        )
        return jnp.broadcast_to(x, batch + (dof,)).reshape(n, dof)

    qf = per_target(q_fixed, "q_fixed")
    if qf is None:
        qf = jnp.broadcast_to(seeds_b[0], (n, dof)) if seeds_b.ndim == 2 else seeds_b[:, 0, :]
    qr = per_target(q_reference, "q_reference")
    require(isinstance(max_steps, int) and max_steps >= 1, f"max_steps must be a positive int, got {max_steps!r}")
    target = T.as_matrix().astype(dtype).reshape(n, 4, 4)
    res = _solve(
        robot,
        target,
        seeds_b,
        qf,
        qr,
        chain,
        free,
        max_steps,
        float(position_tolerance),
        float(rotation_tolerance),
        float(rotation_weight),
        float(rtol),
    )
    return jax.tree_util.tree_map(lambda x: x.reshape(batch + x.shape[1:]), res)
