"""Unrolled Cholesky solve for the small SPD systems of the IK inner loop.

``IKLevenbergMarquardt`` solves the damped normal equations ``(J^T J + lambda I) dy = -J^T r`` of a tiny
problem (6 x 7) for hundreds of slots at once under ``vmap``; a LAPACK call per problem would dominate. The
factorisation is written out entry by entry in plain ``jnp``, so under ``vmap`` every operation is one
elementwise op over the batch. The damping keeps the matrix positive definite; a tiny diagonal floor guards
the undamped case.
"""

from __future__ import annotations

import jax.numpy as jnp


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


__all__ = ["cholesky_solve"]
