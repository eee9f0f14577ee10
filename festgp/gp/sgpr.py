"""Sparse GP regression with inducing points: the collapsed bound and the optimal posterior.

Per output (outputs are independent GPs, each with its own kernel, noise and inducing points
Z, M x D), with Kuu = k(Z, Z), Kuf = k(Z, X), Qff = Kfu Kuu^-1 Kuf and
Lambda = sigma^2 I ("vfe") or diag(Kff - Qff) + sigma^2 I ("fitc"):

* VFE, Titsias (2009, AISTATS) eq. 9, the collapsed evidence lower bound
      F = log N(y | 0, Qff + sigma^2 I) - tr(Kff - Qff) / (2 sigma^2)
* FITC, Snelson & Ghahramani (2006, NIPS) eq. 8 (approximate marginal likelihood)
      F = log N(y | 0, Qff + Lambda)

Both are computed in O(N M^2) through L L^T = Kuu, A = L^-1 Kuf Lambda^-1/2,
B = I + A A^T = LB LB^T and c = LB^-1 A Lambda^-1/2 y (as in GPflow's SGPR). The posterior over
u = f(Z) (Titsias eq. 10; Snelson eq. 9) gives the predictor
      mean(x) = k(x, Z) alpha,          alpha = Sigma Kuf Lambda^-1 y = L^-T LB^-T c
      var(x)  = k(x, x) - k(x, Z) W k(Z, x),  W = Kuu^-1 - Sigma = L^-T (I - B^-1) L^-1
with Sigma = (Kuu + Kuf Lambda^-1 Kfu)^-1. Rows may be masked out (mask 0), which keeps array
shapes fixed for the online dictionary. All quantities are in normalised units.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.scipy.linalg import solve_triangular

from festgp.gp.kernel import SEKernel, safe_cholesky, se_ard
from festgp.gp.linalg import cholesky, tri_inv
from festgp.pytree import pytree_dataclass

METHODS = ("vfe", "fitc")
NOISE_FLOOR = 1e-6
"""Lower bound on the noise variance (normalised units): keeps B well conditioned."""
LOG_2PI = float(jnp.log(2.0 * jnp.pi))


@pytree_dataclass
class SGPRParams:
    """Trainable parameters of P independent sparse GPs, stacked along a leading output axis:
    kernel (log lengthscales (P, D), log s_f^2 (P,)), log noise variance (P,) and inducing
    inputs (P, M, D), all in normalised units."""

    kernel: SEKernel
    log_noise_var: jax.Array
    inducing: jax.Array

    @property
    def noise_var(self):
        return jnp.exp(self.log_noise_var) + NOISE_FLOOR

    @property
    def n_outputs(self) -> int:
        return self.inducing.shape[0]

    @property
    def n_inducing(self) -> int:
        return self.inducing.shape[1]

    def output(self, p: int) -> SGPRParams:
        """Parameters of output ``p`` alone (leading axis removed)."""
        return jax.tree_util.tree_map(lambda a: a[p], self)


def _factors(params: SGPRParams, x, y, mask, method: str):
    """Shared factorisation of one output (see the module docstring). Returns a dict."""
    kern = params.kernel
    sf2, noise = kern.signal_var, params.noise_var
    m = params.inducing.shape[0]
    chol_uu, jitter = safe_cholesky(se_ard(kern, params.inducing, params.inducing), sf2)
    kuf = se_ard(kern, params.inducing, x) * mask[None, :]
    # L^-1 explicitly, then a matmul: much faster on CPU than a triangular solve with N
    # right-hand columns (see festgp.gp.linalg), and reused by the posterior
    linv = tri_inv(chol_uu)
    v = linv @ kuf
    qff = jnp.sum(v * v, axis=0)
    if method == "fitc":
        lam = noise + jnp.maximum(sf2 - qff, 0.0) * mask
    else:
        lam = jnp.full_like(qff, noise)
    a = v / jnp.sqrt(lam)[None, :]
    chol_b = cholesky(jnp.eye(m, dtype=a.dtype) + a @ a.T)
    ys = y * mask / jnp.sqrt(lam)
    c = solve_triangular(chol_b, a @ ys, lower=True)
    return dict(L=chol_uu, Linv=linv, LB=chol_b, c=c, ys=ys, lam=lam, qff=qff, jitter=jitter)


def bound_one(params: SGPRParams, x, y, mask, method: str = "vfe"):
    """Collapsed bound F (VFE, Titsias eq. 9) or FITC log marginal likelihood of one output.

    ``x`` (N, D), ``y`` (N,), ``mask`` (N,) of 0/1 weights (masked rows do not count).
    """
    f = _factors(params, x, y, mask, method)
    n = jnp.sum(mask)
    logdet = jnp.sum(mask * jnp.log(f["lam"])) + 2.0 * jnp.sum(jnp.log(jnp.diagonal(f["LB"])))
    quad = jnp.sum(f["ys"] ** 2) - jnp.sum(f["c"] ** 2)
    out = -0.5 * (n * LOG_2PI + logdet + quad)
    if method == "vfe":
        trace = jnp.sum(mask * (params.kernel.signal_var - f["qff"]))
        out = out - 0.5 * trace / params.noise_var
    return out


def bounds(params: SGPRParams, x, y, mask, method: str = "vfe"):
    """Bound per output (P,) for stacked parameters, targets ``y`` (N, P)."""
    return jax.vmap(bound_one, in_axes=(0, None, 1, None, None))(params, x, y, mask, method)


def posterior_one(params: SGPRParams, x, y, mask, method: str = "vfe"):
    """Predictor matrices (alpha (M,), W (M, M), relative jitter) of one output."""
    f = _factors(params, x, y, mask, method)
    m = params.inducing.shape[0]
    eye = jnp.eye(m, dtype=x.dtype)
    linv = f["Linv"]
    lbinv = tri_inv(f["LB"])
    alpha = linv.T @ solve_triangular(f["LB"].T, f["c"], lower=False)
    w = linv.T @ (eye - lbinv.T @ lbinv) @ linv
    return alpha, 0.5 * (w + w.T), f["jitter"]


def posterior(params: SGPRParams, x, y, mask, method: str = "vfe"):
    """Stacked predictor matrices: alpha (P, M), W (P, M, M), jitter (P,)."""
    return jax.vmap(posterior_one, in_axes=(0, None, 1, None, None))(params, x, y, mask, method)
