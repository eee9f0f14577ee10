"""ARD squared-exponential kernel (Rasmussen & Williams 2006, eq. 5.1) and a safe Cholesky.

    k(x, x') = s_f^2 exp(-1/2 sum_d (x_d - x'_d)^2 / l_d^2)

Hyperparameters are kept in log space (positive by construction). Inputs are the *normalised*
features (see :mod:`festgp.gp.features`), so lengthscales are in units of a feature's training
standard deviation. :func:`kernel_vector` evaluates k(x, Z) for one input with any
:mod:`festgp.physics.ops` namespace (JAX, NumPy or CasADi), which is what the predictor needs.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from festgp.gp.linalg import cholesky
from festgp.physics.ops import JAX, Ops
from festgp.pytree import pytree_dataclass

JITTER_LADDER = (1e-6, 1e-5, 1e-4, 1e-3, 1e-2)
"""Jitter tried in turn, relative to the kernel diagonal s_f^2, until the Cholesky succeeds."""


@pytree_dataclass
class SEKernel:
    """ARD squared-exponential hyperparameters: log lengthscales (..., D), log s_f^2 (...)."""

    log_lengthscales: jax.Array
    log_signal_var: jax.Array

    @property
    def lengthscales(self):
        return jnp.exp(self.log_lengthscales)

    @property
    def signal_var(self):
        return jnp.exp(self.log_signal_var)

    @classmethod
    def init(cls, n_dims: int, lengthscale: float = 1.0, signal_var: float = 1.0) -> SEKernel:
        """A kernel with equal lengthscales (normalised units) and the given signal variance."""
        return cls(
            log_lengthscales=jnp.full((n_dims,), jnp.log(lengthscale)),
            log_signal_var=jnp.asarray(jnp.log(signal_var)),
        )


def se_ard(kernel: SEKernel, x1, x2):
    """Gram matrix k(X1, X2), shape (N1, N2), for one output's kernel (R&W eq. 5.1)."""
    inv_l = jnp.exp(-kernel.log_lengthscales)
    a, b = x1 * inv_l, x2 * inv_l
    sq = jnp.sum(a * a, axis=-1)[:, None] + jnp.sum(b * b, axis=-1)[None, :] - 2.0 * a @ b.T
    return kernel.signal_var * jnp.exp(-0.5 * jnp.maximum(sq, 0.0))


def kernel_vector(x, z, lengthscales, signal_var, ops: Ops = JAX):
    """k(x, Z) for one normalised input ``x`` (D entries) against Z (M, D), with ``ops``.

    ``z``, ``lengthscales`` and ``signal_var`` are numeric (JAX or NumPy arrays); ``x`` may be
    symbolic (CasADi). The sum over the D input dimensions is unrolled, so the result is an (M,)
    array for JAX/NumPy and an (M, 1) column for CasADi.
    """
    d2 = 0.0
    for d in range(z.shape[-1]):
        d2 = d2 + ((x[d] - z[:, d]) / lengthscales[d]) ** 2
    return signal_var * ops.exp(-0.5 * d2)


def dot(a, b, ops: Ops = JAX):
    """a . b for a vector ``a`` (a CasADi column or a JAX/NumPy 1-D array) and a numeric ``b``."""
    return ops.dot(a, b)


def quad_form(k, w, ops: Ops = JAX):
    """k^T W k for a vector k and a numeric symmetric matrix W."""
    return ops.quad_form(k, w)


def safe_cholesky(k, scale):
    """Lower Cholesky factor of K + j s I with the smallest j in :data:`JITTER_LADDER` that works.

    ``scale`` is the kernel diagonal s^2 (jitter is relative to it). Returns (L, j). The ladder is
    tried on a stop-gradient copy (all levels in one batched call, so this is jit/vmap/grad safe
    with no data-dependent control flow), then one differentiable factorisation is taken at the
    chosen level. If even the largest level fails, L holds NaN; callers check with ``isfinite``.
    """
    n = k.shape[-1]
    eye = jnp.eye(n, dtype=k.dtype)
    ladder = jnp.asarray(JITTER_LADDER, dtype=k.dtype)
    k_sym = 0.5 * (k + k.T)
    trial = jax.lax.stop_gradient(k_sym)[None] + (
        ladder[:, None, None] * jax.lax.stop_gradient(scale) * eye
    )
    chols = cholesky(trial)
    ok = jnp.all(jnp.isfinite(chols), axis=(1, 2)) & jnp.all(
        jnp.diagonal(chols, axis1=1, axis2=2) > 0.0, axis=1
    )
    level = jnp.where(jnp.any(ok), jnp.argmax(ok), len(JITTER_LADDER) - 1)
    jitter = ladder[level]
    return cholesky(k_sym + jitter * scale * eye), jitter
