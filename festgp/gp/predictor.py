"""Cached GP predictor: mean, variance and their Jacobians in physical units, cheap enough for MPC.

Built once from trained parameters and data (:func:`build_predictor`), it holds per output p
    alpha_p = Sigma_p Kuf Lambda^-1 y            (M,)
    W_p     = Kuu^-1 - Sigma_p                   (M, M)
(see :mod:`festgp.gp.sgpr`; Titsias 2009 eq. 10, Snelson & Ghahramani 2006 eq. 9), so that for a
normalised input x
    mean_p(x) = k_p(x, Z_p) alpha_p,    var_p(x) = s_f,p^2 - k_p(x, Z_p) W_p k_p(Z_p, x)
(+ sigma_p^2 with ``include_noise``), then de-normalised: y = y_mean + y_std mean,
var_y = y_std^2 var. Cost per point O(P M D + P M^2), no factorisation.

:class:`Predictor` is a PyTree of plain JAX arrays (feature set and method are static), so it can
be an argument of a jitted MPC function and differentiated through. :func:`predict_one` takes an
``ops`` namespace: with :func:`festgp.physics.ops.casadi_ops` it builds the CasADi expression of
the same predictor.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from festgp.gp.errors import GPError
from festgp.gp.features import DEFAULT_FEATURES, FeatureSet, Normalization
from festgp.gp.kernel import dot, kernel_vector, quad_form
from festgp.gp.sgpr import METHODS, NOISE_FLOOR, SGPRParams, posterior
from festgp.physics.ops import JAX, Ops
from festgp.pytree import pytree_dataclass, static

VAR_FLOOR = 1e-10
"""Predictive variance is floored at this fraction of s_f^2 (round-off in s_f^2 - k W k)."""


@pytree_dataclass
class Predictor:
    """A trained sparse GP ready to evaluate (see the module docstring).

    ``jitter`` (P,) is the Cholesky jitter used for Kuu, relative to s_f^2.
    """

    params: SGPRParams
    alpha: jax.Array
    w: jax.Array
    norm: Normalization
    jitter: jax.Array
    features: FeatureSet = static(default=DEFAULT_FEATURES)
    method: str = static(default="vfe")

    @property
    def n_inducing(self) -> int:
        return self.params.n_inducing

    @property
    def n_outputs(self) -> int:
        return self.params.n_outputs


@jax.jit(static_argnames=("method",))
def _posterior_jit(params, xn, yn, mask, method):
    return posterior(params, xn, yn, mask, method)


def build_predictor(
    params: SGPRParams,
    norm: Normalization,
    features: FeatureSet,
    x_norm,
    y_norm,
    mask=None,
    method: str = "vfe",
) -> Predictor:
    """Predictor from parameters and normalised data ``x_norm`` (N, D), ``y_norm`` (N, P).

    ``mask`` (N,) of 0/1 marks the rows to use (all by default). Raises :class:`GPError` if the
    factorisation fails even at the largest jitter.
    """
    if method not in METHODS:
        raise GPError(f"unknown sparse GP method {method!r}; expected one of {METHODS}")
    x_norm, y_norm = jnp.asarray(x_norm, float), jnp.asarray(y_norm, float)
    mask = jnp.ones(x_norm.shape[0]) if mask is None else jnp.asarray(mask, float)
    alpha, w, jitter = _posterior_jit(params, x_norm, y_norm, mask, method)
    return from_posterior(params, alpha, w, jitter, norm, features, method)


def from_posterior(
    params: SGPRParams, alpha, w, jitter, norm: Normalization, features: FeatureSet, method: str
) -> Predictor:
    """Wrap computed posterior matrices, raising :class:`GPError` if any is not finite."""
    a, ww = np.asarray(alpha), np.asarray(w)
    ok = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(ww), axis=(1, 2))
    bad = [features.outputs[p] for p in np.flatnonzero(~ok)]
    if bad:
        raise GPError(
            f"GP posterior for outputs {bad} is not finite even with jitter "
            f"{float(np.max(np.asarray(jitter))):g} x s_f^2 (duplicate inputs with a huge "
            "lengthscale, or non-finite data?)"
        )
    return Predictor(
        params=params,
        alpha=alpha,
        w=w,
        norm=norm,
        jitter=jitter,
        features=features,
        method=method,
    )


def predict_normalised(
    params: SGPRParams, alpha, w, xn, include_noise: bool = False, ops: Ops = JAX
):
    """Mean (P,) and variance (P,) at one normalised input ``xn`` (D entries), normalised units."""
    z, ell = ops.asarray(params.inducing), ops.asarray(params.kernel.lengthscales)
    sf2, noise = ops.asarray(params.kernel.signal_var), ops.asarray(params.noise_var)
    alpha, w = ops.asarray(alpha), ops.asarray(w)
    means, variances = [], []
    for p in range(z.shape[0]):
        k = kernel_vector(xn, z[p], ell[p], sf2[p], ops)
        var = ops.fmax(sf2[p] - quad_form(k, w[p], ops), VAR_FLOOR * sf2[p])
        means.append(dot(k, alpha[p], ops))
        variances.append(var + noise[p] if include_noise else var)
    return means, variances


def predict_one(pred: Predictor, f, include_noise: bool = False, ops: Ops = JAX):
    """Mean (P,) and variance (P,) at one physical feature vector ``f`` (D,), physical units."""
    nm = pred.norm
    x_mean, x_std = ops.asarray(nm.x_mean), ops.asarray(nm.x_std)
    y_mean, y_std = ops.asarray(nm.y_mean), ops.asarray(nm.y_std)
    xn = [(f[d] - x_mean[d]) / x_std[d] for d in range(pred.params.inducing.shape[-1])]
    means, variances = predict_normalised(pred.params, pred.alpha, pred.w, xn, include_noise, ops)
    return (
        ops.stack([y_mean[p] + y_std[p] * m for p, m in enumerate(means)]),
        ops.stack([y_std[p] ** 2 * v for p, v in enumerate(variances)]),
    )


def residual_from_state(pred: Predictor, x, u, include_noise: bool = False, ops: Ops = JAX):
    """GP mean (P,) and variance (P,) at one dynamic-model state ``x`` (7,) and input ``u`` (2,):
    the correction of the derivatives its outputs name (d(v_y)/dt m/s^2, d(r)/dt rad/s^2 and, with
    ``dvx``, d(v_x)/dt m/s^2; rows ``pred.features.output_state_indices``) for the MPC model."""
    return predict_one(pred, pred.features.from_state(x, u, ops), include_noise, ops)


@jax.jit(static_argnames=("include_noise",))
def predict(pred: Predictor, x, include_noise: bool = False):
    """Mean (N, P) and variance (N, P) at physical features ``x`` (N, D); jitted, vmapped."""
    return jax.vmap(lambda f: predict_one(pred, f, include_noise))(x)


@jax.jit
def mean_and_jacobian(pred: Predictor, x):
    """Mean (N, P) and its Jacobian d mean / d features (N, P, D) (forward mode)."""

    def one(f):
        m = predict_one(pred, f)[0]
        return m, m

    jac, mean = jax.vmap(jax.jacfwd(one, has_aux=True))(x)
    return mean, jac


@jax.jit(static_argnames=("include_noise",))
def mean_var_and_jacobians(pred: Predictor, x, include_noise: bool = False):
    """Mean, variance (N, P) and their Jacobians w.r.t. the features (N, P, D) in one pass."""

    def one(f):
        out = jnp.concatenate(predict_one(pred, f, include_noise))
        return out, out

    jac, out = jax.vmap(jax.jacfwd(one, has_aux=True))(x)
    p = pred.n_outputs
    return out[:, :p], out[:, p:], jac[:, :p], jac[:, p:]


def summary(pred: Predictor) -> dict:
    """Hyperparameters in physical units: lengthscales per feature (feature units), signal and
    noise standard deviations (output units), per output; and the jitter used."""
    prm = pred.params
    ell = np.exp(np.asarray(prm.kernel.log_lengthscales)) * np.asarray(pred.norm.x_std)[None, :]
    y_std = np.asarray(pred.norm.y_std)
    sf = np.sqrt(np.exp(np.asarray(prm.kernel.log_signal_var))) * y_std
    sn = np.sqrt(np.exp(np.asarray(prm.log_noise_var)) + NOISE_FLOOR) * y_std
    return {
        out: {
            "lengthscales": dict(zip(pred.features.names, map(float, ell[p]), strict=True)),
            "signal_std": float(sf[p]),
            "noise_std": float(sn[p]),
            "jitter_rel": float(np.asarray(pred.jitter)[p]),
        }
        for p, out in enumerate(pred.features.outputs)
    }
