"""Cholesky factor and triangular inverse by 2 x 2 block recursion (matmuls + small LAPACK calls).

    chol [[A, B^T], [B, C]] = [[L_A, 0], [B L_A^-T, chol(C - (B L_A^-T)(B L_A^-T)^T)]]
    inv  [[L_A, 0], [G, L_C]] = [[L_A^-1, 0], [-L_C^-1 G L_A^-1, L_C^-1]]

(Golub & Van Loan, *Matrix Computations*, 4th ed., 4.2.9 and 3.1.6). LAPACK is called only on
blocks of at most :data:`LEAF` rows; the rest is XLA matrix products. Reason: a multithreaded
BLAS hands a LAPACK triangular solve with many right-hand columns to its threads, which costs
far more than the solve on a loaded CPU; the recursion keeps every LAPACK call below the size
where that hand-off starts. Same results as ``jnp.linalg.cholesky`` to round-off,
NaN on failure like it, and differentiable (jit, vmap, grad).
"""

from __future__ import annotations

import jax.numpy as jnp
from jax.scipy.linalg import solve_triangular

LEAF = 24


def cholesky(k):
    """Lower Cholesky factor of a symmetric positive definite (..., n, n) matrix."""
    n = k.shape[-1]
    if n <= LEAF:
        return jnp.linalg.cholesky(k)
    h = n // 2
    la = cholesky(k[..., :h, :h])
    g = k[..., h:, :h] @ jnp.swapaxes(tri_inv(la), -1, -2)
    lc = cholesky(k[..., h:, h:] - g @ jnp.swapaxes(g, -1, -2))
    zero = jnp.zeros((*k.shape[:-2], h, n - h), k.dtype)
    return jnp.concatenate([jnp.concatenate([la, zero], -1), jnp.concatenate([g, lc], -1)], axis=-2)


def tri_inv(lower):
    """Inverse of a lower-triangular (..., n, n) matrix."""
    n = lower.shape[-1]
    if n <= LEAF:
        eye = jnp.broadcast_to(jnp.eye(n, dtype=lower.dtype), lower.shape)
        return solve_triangular(lower, eye, lower=True)
    h = n // 2
    ia = tri_inv(lower[..., :h, :h])
    ic = tri_inv(lower[..., h:, h:])
    g = -ic @ lower[..., h:, :h] @ ia
    zero = jnp.zeros((*lower.shape[:-2], h, n - h), lower.dtype)
    return jnp.concatenate([jnp.concatenate([ia, zero], -1), jnp.concatenate([g, ic], -1)], axis=-2)
