"""``IKLevenbergMarquardt``: an optimistix least-squares solver for tiny dense problems whose residual
function returns its own Jacobian, written so that ``vmap`` over hundreds of problems stays elementwise.

Used by ``nbvjax.kinematics.ik`` (one solver step per IK slot per iteration); usable on its own with
``optimistix.least_squares(fn, IKLevenbergMarquardt(rtol, atol), y0, args, has_aux=True)``.
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax.numpy as jnp
import optimistix as optx
from jaxtyping import Array, Bool, Int, Scalar

from nbvjax.kinematics.linsolve import cholesky_solve


class LMState(eqx.Module):
    """State of ``IKLevenbergMarquardt`` between steps (one problem; vmap adds the batch axes)."""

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
        return LMState(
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
        state = LMState(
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


__all__ = ["IKLevenbergMarquardt", "LMState"]
