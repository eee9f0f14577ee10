"""Bounded online dictionary for adapting the GP on the car (Kabzan et al., RA-L 2019).

The dictionary holds at most ``capacity`` recent informative (features, residual) pairs. Each
observed pair is scored with the current predictor, in normalised units, by its error
e = y - mean and its predictive variance:

* informative: epistemic variance var / s_f^2 > ``var_threshold`` or
  |e| > ``error_threshold`` sqrt(var + sigma^2) on some output -> added; otherwise skipped;
* outlier test: |e| > ``outlier_k`` s on some output, with the robust scale
  s = max(1.4826 MAD(recent errors), sqrt(var + sigma^2)) (MAD over the last ``window``
  errors). A flagged point is held, not added. It is added only if confirmed by another flagged
  point held within ``pending_ttl`` observations that is close in the kernel metric (correlation
  >= ``confirm_correlation``) and has a consistent error (|e - e'| <= ``outlier_k`` s): a change
  of the car (a friction drop) gives many consistent large errors in one region, a glitch gives
  one. Held points that expire unconfirmed are counted as rejected outliers;
* forgetting when full: the new point replaces the dictionary point most correlated with it if
  that correlation is >= ``replace_correlation`` (fresh data supersedes stale data there),
  else the oldest point.

:func:`update` recomputes the predictor from the dictionary with the hyperparameters and inducing
inputs held fixed (:func:`festgp.gp.predictor.build_predictor`, masked rows keep the shapes
fixed: one compilation, cost O(capacity M^2 + M^3) per call). Everything here is a pure
function of an immutable :class:`Dictionary`, meant to run outside the control loop (e.g. after
each lap or every few seconds), the control loop only swapping in the returned predictor.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from festgp.gp.errors import GPError
from festgp.gp.inducing import greedy_variance_indices
from festgp.gp.kernel import SEKernel
from festgp.gp.predictor import Predictor, build_predictor, predict

BATCH = 64
"""Observations are scored in padded batches of this many rows (one compiled shape)."""


@dataclass(frozen=True)
class OnlineConfig:
    """Dictionary settings (thresholds in normalised units, see the module docstring)."""

    capacity: int = 300
    var_threshold: float = 0.1
    error_threshold: float = 2.0
    outlier_k: float = 5.0
    window: int = 50
    min_window: int = 10
    confirm_correlation: float = 0.6
    pending_ttl: int = 50
    pending_size: int = 16
    replace_correlation: float = 0.6

    def __post_init__(self):
        if self.capacity < 1 or self.window < 1 or self.pending_size < 1:
            raise GPError("online dictionary needs capacity, window and pending_size >= 1")


@dataclass(frozen=True)
class Dictionary:
    """Immutable dictionary state: rows (normalised), validity, insertion stamps, the recent
    errors and the held (flagged) points, and counters."""

    config: OnlineConfig
    x: np.ndarray
    y: np.ndarray
    valid: np.ndarray
    stamp: np.ndarray
    errors: np.ndarray
    n_errors: int
    held_x: np.ndarray
    held_y: np.ndarray
    held_e: np.ndarray
    held_t: np.ndarray
    held_confirmed: np.ndarray
    t: int = 0
    counts: dict = dataclasses.field(default_factory=dict)

    @property
    def size(self) -> int:
        return int(np.count_nonzero(self.valid))

    def points(self, pred: Predictor):
        """The dictionary's rows in physical units: features (n, D), targets (n, P)."""
        nm = pred.norm
        x = self.x[self.valid] * np.asarray(nm.x_std) + np.asarray(nm.x_mean)
        y = self.y[self.valid] * np.asarray(nm.y_std) + np.asarray(nm.y_mean)
        return x, y


_ARRAYS = (
    "x",
    "y",
    "valid",
    "stamp",
    "errors",
    "held_x",
    "held_y",
    "held_e",
    "held_t",
    "held_confirmed",
)
COUNTERS = (
    "seen",
    "nonfinite",
    "added",
    "replaced",
    "uninformative",
    "flagged",
    "confirmed",
    "rejected",
)


def empty_dictionary(pred: Predictor, config: OnlineConfig | None = None) -> Dictionary:
    """An empty dictionary for ``pred``'s feature set."""
    cfg = OnlineConfig() if config is None else config
    d, p = pred.params.inducing.shape[-1], pred.n_outputs
    c, k = cfg.capacity, cfg.pending_size
    return Dictionary(
        config=cfg,
        x=np.zeros((c, d)),
        y=np.zeros((c, p)),
        valid=np.zeros(c, bool),
        stamp=np.zeros(c, int),
        errors=np.zeros((cfg.window, p)),
        n_errors=0,
        held_x=np.zeros((k, d)),
        held_y=np.zeros((k, p)),
        held_e=np.zeros((k, p)),
        held_t=np.full(k, -1),
        held_confirmed=np.zeros(k, bool),
        counts=dict.fromkeys(COUNTERS, 0),
    )


def seed_dictionary(
    pred: Predictor, x, y, config: OnlineConfig | None = None, n_seed: int | None = None
) -> Dictionary:
    """A dictionary filled with ``n_seed`` (default: half the capacity) of the training rows
    ``x`` (N, D), ``y`` (N, P) (physical units), chosen by greedy variance for coverage."""
    dic = empty_dictionary(pred, config)
    cfg = dic.config
    n_seed = cfg.capacity // 2 if n_seed is None else min(n_seed, cfg.capacity)
    xn, yn = _normalise(pred, x, y)
    keep = np.all(np.isfinite(xn), 1) & np.all(np.isfinite(yn), 1)
    xn, yn = xn[keep], yn[keep]
    if n_seed == 0 or len(xn) == 0:
        return dic
    kern = SEKernel(
        np.mean(np.asarray(pred.params.kernel.log_lengthscales), axis=0),
        np.asarray(0.0),
    )
    idx = greedy_variance_indices(xn, n_seed, kern)
    n = len(idx)
    x_new, y_new, valid = dic.x.copy(), dic.y.copy(), dic.valid.copy()
    x_new[:n], y_new[:n], valid[:n] = xn[idx], yn[idx], True
    return dataclasses.replace(dic, x=x_new, y=y_new, valid=valid)


def _normalise(pred: Predictor, x, y):
    nm = pred.norm
    x = np.atleast_2d(np.asarray(x, float))
    y = np.asarray(y, float).reshape(len(x), -1)
    xn = (x - np.asarray(nm.x_mean)) / np.asarray(nm.x_std)
    yn = (y - np.asarray(nm.y_mean)) / np.asarray(nm.y_std)
    return xn, yn


def _score(pred: Predictor, x):
    """Physical mean and epistemic variance at ``x`` in padded batches of :data:`BATCH`."""
    n = len(x)
    means, variances = [], []
    for start in range(0, n, BATCH):
        chunk = x[start : start + BATCH]
        pad = np.concatenate([chunk, np.repeat(chunk[-1:], BATCH - len(chunk), axis=0)])
        m, v = predict(pred, pad)
        means.append(np.asarray(m)[: len(chunk)])
        variances.append(np.asarray(v)[: len(chunk)])
    return np.concatenate(means), np.concatenate(variances)


def _correlation(xn, rows, inv_l):
    """Kernel correlation k(x, row) / s_f^2, averaged over outputs: (len(rows),)."""
    diff = (rows[None, :, :] - xn[None, None, :]) * inv_l[:, None, :]
    return np.mean(np.exp(-0.5 * np.sum(diff * diff, axis=-1)), axis=0)


def observe(dic: Dictionary, pred: Predictor, x, y) -> Dictionary:
    """A new dictionary after observing rows ``x`` (n, D), ``y`` (n, P) in physical units.

    ``pred`` is the predictor currently in use (it scores the points; it is not changed).
    """
    cfg = dic.config
    x = np.atleast_2d(np.asarray(x, float))
    y = np.asarray(y, float).reshape(len(x), -1)
    counts = dict(dic.counts)
    finite = np.all(np.isfinite(x), 1) & np.all(np.isfinite(y), 1)
    counts["seen"] += len(x)
    counts["nonfinite"] += int(np.count_nonzero(~finite))
    x, y = x[finite], y[finite]
    st = {k: getattr(dic, k).copy() for k in _ARRAYS}
    t, n_errors = dic.t, dic.n_errors
    if len(x):
        nm = pred.norm
        y_std = np.asarray(nm.y_std)
        mean, var = _score(pred, x)
        xn, yn = _normalise(pred, x, y)
        err = (y - mean) / y_std
        var_n = var / y_std**2
        sf2 = np.exp(np.asarray(pred.params.kernel.log_signal_var))
        noise = np.asarray(pred.params.noise_var)
        inv_l = np.exp(-np.asarray(pred.params.kernel.log_lengthscales))
    for i in range(len(x)):
        t += 1
        expired = (st["held_t"] >= 0) & (t - st["held_t"] > cfg.pending_ttl)
        counts["rejected"] += int(np.count_nonzero(expired & ~st["held_confirmed"]))
        st["held_t"][expired] = -1
        e, s_pred = err[i], np.sqrt(var_n[i] + noise)
        if n_errors >= cfg.min_window:
            recent = st["errors"][: min(n_errors, cfg.window)]
            mad = np.median(np.abs(recent - np.median(recent, axis=0)), axis=0)
            scale = np.maximum(1.4826 * mad, s_pred)
        else:
            scale = s_pred
        st["errors"][n_errors % cfg.window] = e
        n_errors += 1
        if np.any(np.abs(e) > cfg.outlier_k * scale):
            counts["flagged"] += 1
            held = st["held_t"] >= 0
            match = held.copy()
            if np.any(held):
                corr = _correlation(xn[i], st["held_x"], inv_l)
                consistent = np.all(
                    np.abs(st["held_e"] - e[None, :]) <= cfg.outlier_k * scale[None, :], axis=1
                )
                match &= (corr >= cfg.confirm_correlation) & consistent
            if np.any(match):
                for j in np.flatnonzero(match & ~st["held_confirmed"]):
                    _insert(st, cfg, st["held_x"][j], st["held_y"][j], t, inv_l, counts)
                    st["held_confirmed"][j] = True
                    counts["confirmed"] += 1
                _insert(st, cfg, xn[i], yn[i], t, inv_l, counts)
                counts["confirmed"] += 1
            slot = int(np.argmin(np.where(st["held_t"] >= 0, st["held_t"], -(2**62))))
            if st["held_t"][slot] >= 0 and not st["held_confirmed"][slot]:
                counts["rejected"] += 1  # pushed out before confirmation
            st["held_x"][slot], st["held_y"][slot], st["held_e"][slot] = xn[i], yn[i], e
            st["held_t"][slot], st["held_confirmed"][slot] = t, bool(np.any(match))
            continue
        informative = var_n[i] / sf2 > cfg.var_threshold
        informative |= np.abs(e) > cfg.error_threshold * s_pred
        if np.any(informative):
            _insert(st, cfg, xn[i], yn[i], t, inv_l, counts)
        else:
            counts["uninformative"] += 1
    return dataclasses.replace(dic, t=t, n_errors=n_errors, counts=counts, **st)


def _insert(st: dict, cfg: OnlineConfig, xn, yn, t: int, inv_l, counts: dict) -> None:
    """Put one normalised row into the (copied) arrays ``st``: free slot, else forget one."""
    free = np.flatnonzero(~st["valid"])
    if free.size:
        j = int(free[0])
    else:
        corr = _correlation(xn, st["x"], inv_l)
        j = int(np.argmax(corr))
        if corr[j] < cfg.replace_correlation:
            j = int(np.argmin(st["stamp"]))
        counts["replaced"] += 1
    st["x"][j], st["y"][j], st["valid"][j], st["stamp"][j] = xn, yn, True, t
    counts["added"] += 1


def update(dic: Dictionary, pred: Predictor) -> Predictor:
    """The predictor recomputed from the dictionary, hyperparameters and inducing inputs fixed.

    Raises :class:`GPError` if the dictionary is empty.
    """
    if dic.size == 0:
        raise GPError("the online dictionary is empty: observe some points before update()")
    return build_predictor(
        pred.params,
        pred.norm,
        pred.features,
        dic.x,
        dic.y,
        mask=dic.valid.astype(float),
        method=pred.method,
    )
