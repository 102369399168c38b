"""Batched inverse kinematics with optimistix: a work queue of (target, seed) attempts over a fixed pool of
solver slots, each slot running a Levenberg-Marquardt solver (``IKLevenbergMarquardt``, an optimistix
least-squares solver, in ``levenberg_marquardt``) on one attempt at a time.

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
from one FK pass, see ``chain``) returned as the residual function's ``aux``; the damped normal equations
are solved by an unrolled Cholesky (``linsolve``), so all the arithmetic is elementwise over the slots.

The target is ``T_root_link`` of one link (root frame, metres). Only the ``free`` actuated joints move
(default: the joints on the root-to-target chain); every other joint keeps its value from ``q_fixed`` (or
from the seed). Joint limits hold by construction: each bounded free joint is ``q = c + h sin(u)`` of an
unconstrained ``u`` (``c``, ``h`` the centre and half-range), continuous joints are ``q = u``; returned
joints are additionally clipped into the limits and their errors recomputed from that q by FK. A target
that no attempt reaches is reported with ``success = False``; nothing raises inside the solve.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
from jax.typing import ArrayLike
from jaxtyping import Array, Bool, Float

from nbvjax._checks import check_rigid, require
from nbvjax.kinematics.chain import chain_constants, chain_fk_jacobian, so3_left_jacobian_inverse, so3_log
from nbvjax.kinematics.fk import check_q
from nbvjax.kinematics.levenberg_marquardt import IKLevenbergMarquardt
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


def _problem(robot, chain, free, dof, dtype, rot_weight):
    """The residual of the free joints' sin-parameterisation on ``chain``, and the free joints' limits."""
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
    return prob, lo, hi


def _attempt_order(prob, seeds, shared, tR, tp, rot_weight):
    """Per target, its seeds by task-space distance of their link pose (nearest first), ``(B, S)``."""
    fk_seed = jax.vmap(lambda q: chain_fk_jacobian(prob.consts, prob.spec, q, prob.dof)[:2])
    if shared:
        Rs, ps = fk_seed(seeds)  # (S, 3, 3), (S, 3)
        Rs, ps = Rs[None], ps[None]
    else:
        Rs, ps = jax.vmap(fk_seed)(seeds)  # (B, S, ...)
    dpos, drot = _errors_from(Rs, ps, tR[:, None], tp[:, None])
    return jnp.argsort(dpos + rot_weight * drot, axis=1).astype(jnp.int32)  # (B, S)


def _rescue_starts(lo, hi, bounded, rescue_seeds, nf, dtype):
    """The shared fresh in-limit free-joint values (``(max(rescue_seeds, 1), nf)``, fixed PRNG key);
    unbounded joints draw from [-pi, pi]."""
    lo_s, hi_s = jnp.where(bounded, lo, -np.pi), jnp.where(bounded, hi, np.pi)
    return lo_s + (hi_s - lo_s) * jax.random.uniform(jax.random.PRNGKey(0), (max(rescue_seeds, 1), nf), dtype)


def _queue_sizes(B, S, rescue_seeds, rescue_budget, slots):
    """Static sizes: queue length Q, slot count N, refill window W and the cap on rescue attempts."""
    A = S + rescue_seeds  # attempts per target
    Q = B * A  # queue length: item i is attempt i // B of target i % B
    rescue_cap = int(np.ceil(rescue_budget * B)) if rescue_seeds > 0 else 0
    if slots is None:
        slots = int(np.clip(B // 4, 64, 1024))
    N = max(1, min(slots, Q))
    W = 4 * N  # queue window scanned per refill
    return Q, N, W, rescue_cap


@dataclass(frozen=True, eq=False)
class _WorkQueue:
    """One batched solve (traced inside ``_solve``): the (target, attempt) queue over ``N`` solver slots.

    The loop carry is ``(u, state, item, active, steps, ptr, n_rescue, best_score, best_u, solved)``: per slot
    its point, solver state, queue item, whether it works, and its step count; the queue pointer and the rescue
    attempts taken; per target the best candidate's score and ``u`` and whether it is solved.
    """

    prob: _Problem
    solver: IKLevenbergMarquardt
    seeds: Array  # (S, dof) shared or (B, S, dof)
    order: Array  # (B, S) attempt order of the seeds
    fresh: Array  # (R, nf) rescue starts
    q_fixed: Array  # (B, dof)
    q_reference: Array | None  # (B, dof)
    tR: Array  # (B, 3, 3)
    tp: Array  # (B, 3)
    free_idx: np.ndarray
    B: int
    S: int
    R_: int  # rescue seeds per target
    Q: int
    N: int
    W: int
    rescue_cap: int
    max_steps: int
    steps_per_refill: int
    pos_tol: float
    rot_tol: float
    rot_weight: float

    @property
    def shared(self) -> bool:
        return self.seeds.ndim == 2

    def seed_u(self, item):
        B, S, R_ = self.B, self.S, self.R_
        a, t = item // B, item % B
        s = self.order[t, jnp.minimum(a, S - 1)]
        q_seed = self.seeds[s] if self.shared else self.seeds[t, s]
        u_fresh = self.prob.u_of_free(self.fresh[jnp.clip(a - S, 0, max(R_, 1) - 1)])
        return jnp.where(a < S, self.prob.to_u(q_seed), u_fresh)

    def slot_args(self, item):
        t = item % self.B
        return (self.q_fixed[t], self.tR[t], self.tp[t])

    def init_slot(self, item):
        dtype = self.seeds.dtype
        f_struct = jax.ShapeDtypeStruct((6,), dtype)
        aux_struct = jax.ShapeDtypeStruct((6, len(self.free_idx)), dtype)
        u0 = self.seed_u(item)
        return u0, self.solver.init(self.prob, u0, self.slot_args(item), {}, f_struct, aux_struct, frozenset())

    def step_slot(self, u, state, item):
        u, state, _ = self.solver.step(self.prob, u, self.slot_args(item), {}, state, frozenset())
        return u, state

    def score_of(self, u, state, item):
        """Candidate of a finished slot: errors at its accepted point (from its residual), score for the target."""
        t = item % self.B
        r = state.r
        pos = jnp.linalg.norm(r[:3])
        rot = jnp.linalg.norm(r[3:]) / self.rot_weight
        pos = jnp.where(jnp.isfinite(pos), pos, jnp.inf)
        rot = jnp.where(jnp.isfinite(rot), rot, jnp.inf)
        ok = (pos <= self.pos_tol) & (rot <= self.rot_tol)
        err = pos / self.pos_tol + rot / self.rot_tol
        if self.q_reference is None:
            score = jnp.where(ok, err, 1e6 + err)
        else:
            qf = self.prob.to_q(u, self.q_fixed[t])
            dist = jnp.max(jnp.abs(qf - self.q_reference[t])[self.free_idx])
            score = jnp.where(ok, dist, 1e6 + err)
        return score, ok

    def _next_items(self, ptr, n_rescue, solved):
        """The valid queued items of the window from ``ptr`` and each one's rank (1-based) among them.

        Skips solved targets (all of them, or only their rescue attempts when q_reference asks for every
        seed to be tried) and caps the rescue attempts."""
        B, S, Q, W = self.B, self.S, self.Q, self.W
        idx = ptr + jnp.arange(W, dtype=jnp.int32)
        t_idx, a_idx = idx % B, idx // B
        skip = solved[t_idx] if self.q_reference is None else (solved[t_idx] & (a_idx >= S))
        valid = (idx < Q) & ~skip
        rescue = a_idx >= S
        cum_res = jnp.cumsum(valid & rescue)
        valid = valid & (~rescue | (n_rescue + cum_res <= self.rescue_cap))
        cum = jnp.cumsum(valid)  # rank (1-based) of each valid window item
        return idx, valid, cum

    def refill(self, carry):
        """Give the idle slots the next valid queued items and restart their solvers."""
        u, state, item, active, steps, ptr, n_rescue, best_score, best_u, solved = carry
        B, S, Q, N, W = self.B, self.S, self.Q, self.N, self.W
        idle = ~active
        idx, valid, cum = self._next_items(ptr, n_rescue, solved)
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
        u0, st0 = jax.vmap(self.init_slot)(new_item)
        sel = lambda a, b: jnp.where(gets.reshape((N,) + (1,) * (a.ndim - 1)), a, b)
        u = sel(u0, u)
        state = jax.tree_util.tree_map(sel, st0, state)
        steps = jnp.where(gets, 0, steps)
        return u, state, new_item, active | gets, steps, ptr, n_rescue, best_score, best_u, solved

    def _advance(self, u, state, item, active, steps):
        """Up to ``steps_per_refill`` solver steps of every live slot; returns which slots finished."""
        N, max_steps = self.N, self.max_steps
        v_step = jax.vmap(self.step_slot)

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
            return jax.lax.fori_loop(0, self.steps_per_refill, inner, c)

        return jax.lax.cond(jnp.any(active), run, lambda c: c, (u, state, steps, jnp.zeros((N,), bool)))

    def body(self, carry):
        """Advance the slots, record finished candidates per target, refill."""
        u, state, item, active, steps, ptr, n_rescue, best_score, best_u, solved = carry
        B = self.B
        u, state, steps, done = self._advance(u, state, item, active, steps)
        # Record finished candidates: per target, the lowest score wins (scatter-min, then the argmin's u).
        score, ok = jax.vmap(self.score_of)(u, state, item)
        score = jnp.where(done, score, jnp.inf)
        t = item % B
        new_best = best_score.at[t].min(score)
        wins = done & (score <= new_best[t]) & (score < best_score[t])
        best_u = best_u.at[jnp.where(wins, t, B)].set(u, mode="drop")
        solved = solved.at[jnp.where(done & ok, t, B)].set(True, mode="drop")
        carry = (u, state, item, active & ~done, steps, ptr, n_rescue, new_best, best_u, solved)
        return self.refill(carry)

    def cond(self, carry):
        _, _, _, active, _, ptr, *_ = carry
        return jnp.any(active) | (ptr < self.Q)

    def initial_carry(self):
        """All slots idle (initialised on item 0), nothing queued taken, no candidates."""
        N, B, dtype = self.N, self.B, self.seeds.dtype
        u0, st0 = jax.vmap(self.init_slot)(jnp.zeros((N,), jnp.int32))
        return (
            u0,
            st0,
            jnp.zeros((N,), jnp.int32),
            jnp.zeros((N,), bool),
            jnp.zeros((N,), jnp.int32),
            jnp.int32(0),
            jnp.int32(0),
            jnp.full((B,), jnp.inf, dtype),
            jnp.zeros((B, len(self.free_idx)), dtype),
            jnp.zeros((B,), bool),
        )

    def result(self, carry, lo, hi) -> IKResult:
        """The best candidate per target (its nearest seed when none is finite), clipped into the limits,
        with errors recomputed by FK."""
        prob, free_idx, tR, tp = self.prob, self.free_idx, self.tR, self.tp
        best_score, best_u = carry[7], carry[8]
        # Targets with no finite candidate keep their nearest seed.
        u_nearest = jax.vmap(self.seed_u)(jnp.arange(self.B, dtype=jnp.int32))
        best_u = jnp.where(
            jnp.isfinite(best_score)[:, None] & jnp.all(jnp.isfinite(best_u), axis=1, keepdims=True), best_u, u_nearest
        )
        q = jax.vmap(prob.to_q)(best_u, self.q_fixed)
        q = q.at[:, free_idx].set(jnp.clip(q[:, free_idx], lo, hi))
        R, p, _ = jax.vmap(lambda x: chain_fk_jacobian(prob.consts, prob.spec, x, prob.dof))(q)
        pos, rot = _errors_from(R, p, tR, tp)
        pos = jnp.where(jnp.isfinite(pos), pos, jnp.inf)
        rot = jnp.where(jnp.isfinite(rot), rot, jnp.inf)
        return IKResult(q, (pos <= self.pos_tol) & (rot <= self.rot_tol), pos, rot)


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
    S = seeds.shape[-2]
    prob, lo, hi = _problem(robot, chain, free, dof, dtype, rot_weight)
    tR, tp = T_target[:, :3, :3], T_target[:, :3, 3]
    atol = CONVERGED_MARGIN * min(pos_tol, rot_weight * rot_tol)  # |r| <= atol: both errors within the margin
    solver = IKLevenbergMarquardt(rtol=rtol, atol=atol)
    order = _attempt_order(prob, seeds, seeds.ndim == 2, tR, tp, rot_weight)
    fresh = _rescue_starts(lo, hi, prob.bounded, rescue_seeds, len(free), dtype)
    Q, N, W, rescue_cap = _queue_sizes(B, S, rescue_seeds, rescue_budget, slots)
    queue = _WorkQueue(
        prob,
        solver,
        seeds,
        order,
        fresh,
        q_fixed,
        q_reference,
        tR,
        tp,
        np.array(free, dtype=np.int32),
        B,
        S,
        rescue_seeds,
        Q,
        N,
        W,
        rescue_cap,
        max_steps,
        steps_per_refill,
        pos_tol,
        rot_tol,
        rot_weight,
    )
    carry = queue.refill(queue.initial_carry())
    carry = jax.lax.while_loop(queue.cond, queue.body, carry)
    return queue.result(carry, lo, hi)


def solve_ik(
    robot: Robot,
    target_link: str,
    T_root_target: Float[ArrayLike, "*batch 4 4"] | jaxlie.SE3,
    seeds: Float[ArrayLike, "seeds dof"] | Float[ArrayLike, "*batch seeds dof"],
    *,
    q_fixed: Float[ArrayLike, " dof"] | Float[ArrayLike, "*batch dof"] | None = None,
    free_joints: tuple[str, ...] | str | None = None,
    q_reference: Float[ArrayLike, " dof"] | Float[ArrayLike, "*batch dof"] | None = None,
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
    chain, batch, target, seeds_b, qf, qr, free = _batched_inputs(
        robot, target_link, T_root_target, seeds, q_fixed, free_joints, q_reference, max_steps
    )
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


def _check_seeds(robot: Robot, seeds, batch: tuple[int, ...]):
    """``seeds`` as a jnp array ``(S, dof)`` or ``batch + (S, dof)``, S >= 1; ValueError otherwise."""
    dof = robot.num_joints
    seeds = check_q(robot, seeds, "seeds")
    require(seeds.ndim >= 2, f"seeds must have shape (S, {dof}) or (..., S, {dof}), got {tuple(seeds.shape)}")
    require(
        seeds.ndim == 2 or seeds.shape[:-2] == batch,
        f"seeds must have shape (S, {dof}) or {batch + (-1, dof)}, got {tuple(seeds.shape)}",
    )
    require(seeds.shape[-2] >= 1, "seeds must hold at least one seed")
    return seeds


def _free_indices(robot: Robot, target_link: str, free_joints) -> tuple[int, ...]:
    """Sorted q indices of the free joints (default: those moving ``target_link``); ValueError if none."""
    if free_joints is None:
        free_joints = robot.chain_joints(target_link)
    if isinstance(free_joints, str):
        free_joints = (free_joints,)
    free = tuple(sorted({robot.joint_index(n) for n in free_joints}))
    require(len(free) > 0, f"free_joints is empty: no actuated joint moves {target_link!r}")
    return free


def _per_target(robot: Robot, x, name: str, batch: tuple[int, ...], dtype):
    """A joint vector ``(dof,)`` or ``batch + (dof,)`` as ``(n, dof)`` of ``dtype`` (None stays None)."""
    if x is None:
        return None
    dof = robot.num_joints
    n = int(np.prod(batch, dtype=np.int64))
    x = check_q(robot, x, name).astype(dtype)
    require(
        x.ndim == 1 or x.shape[:-1] == batch,
        f"{name} must have shape ({dof},) or {batch + (dof,)}, got {tuple(x.shape)}",
    )
    return jnp.broadcast_to(x, batch + (dof,)).reshape(n, dof)


def _batched_inputs(robot, target_link, T_root_target, seeds, q_fixed, free_joints, q_reference, max_steps):
    """Validate ``solve_ik``'s inputs and flatten the batch: ``(chain, batch, targets (n, 4, 4), seeds
    (S, dof) or (n, S, dof), q_fixed (n, dof), q_reference (n, dof) or None, free joint indices)``."""
    if not isinstance(robot, Robot):
        raise ValueError(f"robot must be an nbvjax.Robot, got {type(robot).__name__}")
    chain = robot.chain(target_link)
    T = check_rigid(T_root_target, "T_root_target")
    batch = T.get_batch_axes()
    dof = robot.num_joints
    seeds = _check_seeds(robot, seeds, batch)
    free = _free_indices(robot, target_link, free_joints)
    dtype = seeds.dtype
    n = int(np.prod(batch, dtype=np.int64))
    S = seeds.shape[-2]
    seeds_b = seeds if seeds.ndim == 2 else seeds.reshape(n, S, dof)
    qf = _per_target(robot, q_fixed, "q_fixed", batch, dtype)
    if qf is None:
        qf = jnp.broadcast_to(seeds_b[0], (n, dof)) if seeds_b.ndim == 2 else seeds_b[:, 0, :]
    qr = _per_target(robot, q_reference, "q_reference", batch, dtype)
    require(isinstance(max_steps, int) and max_steps >= 1, f"max_steps must be a positive int, got {max_steps!r}")
    target = T.as_matrix().astype(dtype).reshape(n, 4, 4)
    return chain, batch, target, seeds_b, qf, qr, free


__all__ = ["CONVERGED_MARGIN", "RESCUE_BUDGET", "RESCUE_SEEDS", "IKLevenbergMarquardt", "IKResult", "solve_ik"]
