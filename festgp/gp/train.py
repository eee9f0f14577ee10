"""Training: SGPR/FITC hyperparameters and inducing inputs by maximising the bound with Adam.

Pipeline of :func:`train_gp`: drop non-finite rows (counted) -> split off a validation set ->
normalise with the training split's statistics -> initialise Z (k-means or greedy variance) ->
Adam (optax) on log lengthscales, log s_f^2, log sigma^2 and Z, maximising the sum over outputs of
the bound per data point (:mod:`festgp.gp.sgpr`), in jit-compiled chunks of ``eval_every`` steps
(lax.scan) -> early stopping per output on the validation negative log predictive density
(best parameters kept) -> the predictor built from all usable rows (training + validation).
A step whose bound or gradient is not finite is skipped for that output (and counted).
"""

from __future__ import annotations

import datetime as _dt
from collections.abc import Callable
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
import optax

from festgp.gp.errors import GPError
from festgp.gp.features import DEFAULT_FEATURES, FeatureSet, Normalization, drop_nonfinite
from festgp.gp.inducing import greedy_inducing, kmeans_inducing
from festgp.gp.kernel import SEKernel
from festgp.gp.predictor import Predictor, from_posterior, predict_normalised, summary
from festgp.gp.sgpr import METHODS, SGPRParams, bounds, posterior
from festgp.pytree import replace

Progress = Callable[[int, int, float], None]
"""progress(step, total_steps, loss): loss is the negative bound per data point, summed over
outputs (normalised units)."""

_ADAM = optax.scale_by_adam()
"""One module-level optimiser (the learning rate is a traced argument): no retrace per call."""


@dataclass(frozen=True)
class TrainConfig:
    """Training settings. Units of the ``init_*`` values are normalised (training std = 1)."""

    n_inducing: int = 50
    method: str = "vfe"
    init: str = "kmeans"
    steps: int = 500
    learning_rate: float = 0.02
    eval_every: int = 25
    patience: int = 4
    val_fraction: float = 0.2
    train_inducing: bool = True
    seed: int = 0
    min_rows: int = 20
    init_lengthscale: float = 1.0
    init_signal_var: float = 1.0
    init_noise_var: float = 0.1

    def __post_init__(self):
        if self.method not in METHODS:
            raise GPError(f"unknown sparse GP method {self.method!r}; expected one of {METHODS}")
        if self.init not in ("kmeans", "greedy"):
            raise GPError(f"unknown inducing initialisation {self.init!r}: 'kmeans' or 'greedy'")
        if self.n_inducing < 1 or self.steps < 0 or self.eval_every < 1:
            raise GPError("need n_inducing >= 1, steps >= 0 and eval_every >= 1")
        if not 0.0 <= self.val_fraction < 1.0:
            raise GPError(f"val_fraction must be in [0, 1), got {self.val_fraction}")


@dataclass(frozen=True)
class TrainResult:
    """A trained GP: the predictor plus what is needed to report on and reproduce it."""

    predictor: Predictor
    params: SGPRParams
    history: dict
    n_rows: int
    n_dropped: int
    n_train: int
    n_val: int
    steps_run: int
    stopped_early: bool
    n_skipped_steps: int
    provenance: dict = field(default_factory=dict)

    def metadata(self) -> dict:
        """Provenance and summary for the GP file (see :func:`festgp.gp.io.save_gp`)."""
        return {
            **self.provenance,
            "rows": {
                "total": self.n_rows,
                "dropped_nonfinite": self.n_dropped,
                "train": self.n_train,
                "validation": self.n_val,
            },
            "training": {
                "steps_run": self.steps_run,
                "stopped_early": self.stopped_early,
                "skipped_steps": self.n_skipped_steps,
                "final_loss": self.history["loss"][-1].tolist() if self.steps_run else None,
                "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            },
            "hyperparameters": summary(self.predictor),
        }


def _rows_ok(ok, new, old):
    """Take ``new`` on outputs where ok (P,) holds, ``old`` elsewhere (leaves with axis 0 = P)."""

    def pick(a, b):
        if a.ndim == 0 or a.shape[0] != ok.shape[0]:
            return a
        return jnp.where(ok.reshape((-1,) + (1,) * (a.ndim - 1)), a, b)

    return jax.tree_util.tree_map(pick, new, old)


@jax.jit(static_argnames=("method", "chunk", "train_inducing"))
def _train_chunk(params, opt_state, x, y, mask, lr, n_steps, method, chunk, train_inducing):
    """``n_steps`` (<= ``chunk``, traced: one compilation for every length) Adam steps.

    Returns the new parameters and optimiser state, the loss per step and output (chunk, P;
    rows past ``n_steps`` are NaN) and the number of skipped (non-finite) output-steps.
    """
    n = jnp.sum(mask)

    def loss(p):
        b = bounds(p, x, y, mask, method) / n
        return -jnp.sum(b), b

    def body(i, carry):
        p, s, hist, skipped = carry
        (_, b), g = jax.value_and_grad(loss, has_aux=True)(p)
        if not train_inducing:
            g = replace(g, inducing=jnp.zeros_like(g.inducing))
        finite = jnp.isfinite(b)
        for leaf in jax.tree_util.tree_leaves(g):
            finite &= jnp.all(jnp.isfinite(leaf.reshape(leaf.shape[0], -1)), axis=1)
        g = jax.tree_util.tree_map(lambda a: jnp.where(jnp.isfinite(a), a, 0.0), g)
        upd, s_new = _ADAM.update(g, s, p)
        p_new = jax.tree_util.tree_map(lambda a, u: a - lr * u, p, upd)
        p_new = _rows_ok(finite, p_new, p)
        s_new = _rows_ok(finite, s_new, s)
        return p_new, s_new, hist.at[i].set(-b), skipped + jnp.sum(~finite)

    hist = jnp.full((chunk, params.n_outputs), jnp.nan)
    return jax.lax.fori_loop(0, n_steps, body, (params, opt_state, hist, 0))


@jax.jit(static_argnames=("method",))
def _fit_and_score(params, x, y, mask_fit, mask_val, method):
    """Posterior from the rows in ``mask_fit`` and its mean negative log predictive density per
    output (normalised units, noise included) over the rows in ``mask_val`` (NaN if none)."""
    alpha, w, jitter = posterior(params, x, y, mask_fit, method)

    def one(f):
        means, variances = predict_normalised(params, alpha, w, f, include_noise=True)
        return jnp.stack(means), jnp.stack(variances)

    mean, var = jax.vmap(one)(x)
    nlpd = 0.5 * (jnp.log(2 * jnp.pi * var) + (y - mean) ** 2 / var)
    return alpha, w, jitter, jnp.sum(nlpd * mask_val[:, None], axis=0) / jnp.sum(mask_val)


_rows_ok_jit = jax.jit(_rows_ok)


def init_params(x_norm, n_outputs: int, config: TrainConfig) -> SGPRParams:
    """Initial stacked parameters: equal lengthscales, Z by k-means or greedy variance."""
    x_norm = np.asarray(x_norm, float)
    d = x_norm.shape[1]
    kern = SEKernel.init(d, config.init_lengthscale, config.init_signal_var)
    if config.init == "kmeans":
        z = kmeans_inducing(x_norm, config.n_inducing, config.seed)
    else:
        z = greedy_inducing(x_norm, config.n_inducing, kern, config.seed)

    def tile(a):
        a = np.asarray(a, np.float64)
        return jnp.asarray(np.tile(a[None], (n_outputs,) + (1,) * a.ndim))

    return SGPRParams(
        kernel=SEKernel(tile(kern.log_lengthscales), tile(kern.log_signal_var)),
        log_noise_var=tile(np.log(config.init_noise_var)),
        inducing=tile(z),
    )


def train_gp(
    x,
    y,
    features: FeatureSet = DEFAULT_FEATURES,
    config: TrainConfig | None = None,
    x_val=None,
    y_val=None,
    progress: Progress | None = None,
    provenance: dict | None = None,
) -> TrainResult:
    """Train independent sparse GPs on physical features ``x`` (N, D) and targets ``y`` (N, P).

    Validation data is ``x_val, y_val`` when given, else a random ``config.val_fraction`` of the
    rows (0: no early stopping). ``provenance`` (e.g. ``{"logs": [...]}``) is stored in the GP
    file's metadata. Raises :class:`GPError` when fewer than ``config.min_rows`` rows remain.
    """
    config = TrainConfig() if config is None else config
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    if x.ndim != 2 or x.shape[1] != features.n_inputs:
        raise GPError(f"inputs must be (N, {features.n_inputs}) for {features.names}: {x.shape}")
    y = y.reshape(len(y), -1)
    if y.shape[1] != features.n_outputs:
        raise GPError(f"targets must be (N, {features.n_outputs}) for {features.outputs}")
    n_rows = len(x)
    x, y, n_dropped = drop_nonfinite(x, y)
    if x_val is not None:
        xv, yv, dv = drop_nonfinite(x_val, np.asarray(y_val, float).reshape(len(x_val), -1))
        n_dropped += dv
        n_rows += len(x_val)
        xt, yt = x, y
    elif config.val_fraction > 0.0 and len(x) >= 2 * config.min_rows:
        perm = np.random.default_rng(config.seed).permutation(len(x))
        n_val = round(config.val_fraction * len(x))
        xv, yv = x[perm[:n_val]], y[perm[:n_val]]
        xt, yt = x[perm[n_val:]], y[perm[n_val:]]
    else:
        xv = yv = None
        xt, yt = x, y
    if len(xt) < config.min_rows:
        raise GPError(
            f"too few usable rows to train the GP: {len(xt)} remain for training of {n_rows} "
            f"({n_dropped} dropped as non-finite); need at least {config.min_rows}"
        )
    norm = Normalization.fit(xt, yt)
    has_val = xv is not None and len(xv) > 0
    # one array of all usable rows, training rows first; masks select the rows each step uses,
    # so that training, validation and the final posterior share one shape (one compilation)
    x_all = np.concatenate([xt, xv]) if has_val else xt
    y_all = np.concatenate([yt, yv]) if has_val else yt
    xn = jnp.asarray((x_all - np.asarray(norm.x_mean)) / np.asarray(norm.x_std))
    yn = jnp.asarray((y_all - np.asarray(norm.y_mean)) / np.asarray(norm.y_std))
    is_train = np.arange(len(x_all)) < len(xt)
    mask_fit, mask_val = jnp.asarray(is_train, float), jnp.asarray(~is_train, float)
    params = init_params(np.asarray(xn)[is_train], features.n_outputs, config)
    if has_val:
        best_val = np.asarray(_fit_and_score(params, xn, yn, mask_fit, mask_val, config.method)[3])
        best_params, since_best = params, np.zeros(features.n_outputs, int)
    opt_state = _ADAM.init(params)
    losses, val_hist, val_steps, n_skipped, step, stopped = [], [], [], 0, 0, False
    while step < config.steps:
        n = min(config.eval_every, config.steps - step)
        params, opt_state, chunk, skipped = _train_chunk(
            params,
            opt_state,
            xn,
            yn,
            mask_fit,
            config.learning_rate,
            n,
            config.method,
            config.eval_every,
            config.train_inducing,
        )
        step += n
        n_skipped += int(skipped)
        chunk = np.asarray(chunk)[:n]
        losses.append(chunk)
        if has_val:
            val = np.asarray(_fit_and_score(params, xn, yn, mask_fit, mask_val, config.method)[3])
            val_hist.append(val)
            val_steps.append(step)
            better = np.isfinite(val) & (val < best_val - 1e-4)
            best_params = _rows_ok_jit(jnp.asarray(better), params, best_params)
            best_val = np.where(better, val, best_val)
            since_best = np.where(better, 0, since_best + 1)
        if progress is not None:
            progress(step, config.steps, float(np.sum(chunk[-1])))
        if has_val and np.all(since_best >= config.patience):
            stopped = step < config.steps
            break
    if has_val:
        params = best_params
    ones = jnp.ones(len(x_all))
    alpha, w, jitter, _ = _fit_and_score(params, xn, yn, ones, ones, config.method)
    predictor = from_posterior(params, alpha, w, jitter, norm, features, config.method)
    history = {
        "loss": np.concatenate(losses) if losses else np.zeros((0, features.n_outputs)),
        "val_nlpd": np.asarray(val_hist),
        "val_steps": np.asarray(val_steps, int),
    }
    return TrainResult(
        predictor=predictor,
        params=params,
        history=history,
        n_rows=n_rows,
        n_dropped=n_dropped,
        n_train=len(xt),
        n_val=0 if not has_val else len(xv),
        steps_run=step,
        stopped_early=stopped,
        n_skipped_steps=n_skipped,
        provenance=dict(provenance or {}),
    )
