"""A lineax solver for small dense least-squares systems: normal equations + hand-unrolled Cholesky.

``optimistix.LevenbergMarquardt`` solves the damped step as the least-squares problem
``[J; sqrt(lambda) I] x = [r; 0]``. For IK the system is tiny (13 x 7) and solved for thousands of problems
at once under ``vmap``; LAPACK QR (the default) then runs one library call per problem. This solver forms
``A^T A`` and ``A^T b`` and factors with a Cholesky written out entry by entry in plain ``jnp``, so under
``vmap`` every operation is one elementwise op over the whole batch. The damping keeps ``A^T A`` positive
definite; a tiny diagonal floor guards the undamped case.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.flatten_util as jfu
import jax.numpy as jnp
import lineax as lx


def cholesky_solve(M, b):
    """Solve ``M x = b`` for a small SPD ``M`` ``(n, n)`` by an unrolled Cholesky (no batch axes)."""
    n = M.shape[0]
    tiny = jnp.asarray(1e-30 if M.dtype == jnp.float64 else 1e-20, M.dtype)
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        d = M[j, j] - sum((L[j][k] * L[j][k] for k in range(j)), jnp.zeros((), M.dtype))
        ljj = jnp.sqrt(jnp.maximum(d, tiny))
        L[j][j] = ljj
        inv = 1.0 / ljj
        for i in range(j + 1, n):
            s = M[i, j] - sum((L[i][k] * L[j][k] for k in range(j)), jnp.zeros((), M.dtype))
            L[i][j] = s * inv
    y = [None] * n
    for i in range(n):
        y[i] = (b[i] - sum((L[i][k] * y[k] for k in range(i)), jnp.zeros((), M.dtype))) / L[i][i]
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum((L[k][i] * x[k] for k in range(i + 1, n)), jnp.zeros((), M.dtype))) / L[i][i]
    return jnp.stack(x)


class NormalCholesky(lx.AbstractLinearSolver):
    """Least-squares solve of a full-column-rank ``A`` via ``A^T A x = A^T b`` (unrolled Cholesky)."""

    def init(self, operator: lx.AbstractLinearOperator, options: dict[str, Any]):
        del options
        A = operator.as_matrix()
        in_struct = operator.in_structure()
        return A, jax.tree_util.tree_structure(in_struct), tuple(s.shape for s in jax.tree_util.tree_leaves(in_struct))

    def compute(self, state, vector, options):
        del options
        A, treedef, shapes = state
        b, _ = jfu.ravel_pytree(vector)
        # Elementwise products + reductions (fused under vmap), not a batched small matmul.
        x = cholesky_solve(jnp.sum(A[:, :, None] * A[:, None, :], axis=0), jnp.sum(A * b[:, None], axis=0))
        leaves, start = [], 0
        for shape in shapes:
            size = 1
            for s in shape:
                size *= s
            leaves.append(x[start : start + size].reshape(shape))
            start += size
        return jax.tree_util.tree_unflatten(treedef, leaves), lx.RESULTS.successful, {}

    def transpose(self, state, options):
        raise NotImplementedError("NormalCholesky does not support transposition")

    def conj(self, state, options):
        return state, options

    def assume_full_rank(self):
        return True
