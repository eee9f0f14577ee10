"""The multi-step rollout loss and the jit-compiled optimiser steps of the system identification.

Each window starts from the measured (v_x, v_y, r) and is rolled out with the logged inputs: RK4
through :func:`~festgp.physics.integrators.discretize`, one
:func:`~festgp.physics.integrators.forced_rollout` per window, ``vmap`` over windows; at each
step the model's steering state is set to the logged angle and ramped to the next one by
``ddelta`` (:mod:`festgp.sysid.data`). The error of each channel at each target's
measurement time, divided by the channel's scale, squared and averaged per channel, then over the
channels, is the data loss (the k-step-ahead prediction error, Ljung, *System Identification*,
2nd ed., 7.3; multiple shooting over short windows keeps it smooth in the parameters). The prior
``weight * mean((z / sigma)^2)`` pulls towards the nominal values.

The nominal parameters enter as a static argument (Python floats, :func:`as_constants`), so XLA
folds what is not fitted; gradients are forward mode (:func:`chunk_sq_jvp`). Every evaluation
runs on chunks of the same size (:class:`Objective`), so one fit compiles two functions.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache, partial

import jax
import jax.numpy as jnp
import numpy as np
import optax

from festgp.physics.dynamic import dynamic_bicycle
from festgp.physics.integrators import discretize, forced_rollout
from festgp.physics.params import VehicleParams
from festgp.physics.state import IDELTA, IR, IVX
from festgp.sysid.params import apply


def rollout_windows(params: VehicleParams, w: dict, dt: float, substeps: int):
    """Predicted (v_x, v_y, r) (W, H+1, 3) of every window from its measured start.

    The steering state is set to the logged angle at each step and ramped by ``ddelta``
    (:func:`~festgp.physics.integrators.forced_rollout`).
    """
    step = discretize(dynamic_bicycle, "rk4", dt, substeps)

    def one(v0, steer, ddelta, accel):
        x0 = jnp.concatenate([jnp.zeros(3, v0.dtype), v0, steer[:1]])
        us = jnp.stack([accel, ddelta], axis=-1)
        return forced_rollout(
            step, x0, us, params, index=IDELTA, forced=steer[:-1], output=lambda x: x[IVX : IR + 1]
        )

    return jax.vmap(one)(w["v0"], w["steer"], w["ddelta"], w["accel"])


def _residuals(params, w, dt, substeps):
    """Prediction minus target (W, H, 3) at each target's measurement time."""
    vs = rollout_windows(params, w, dt, substeps)
    i0 = w["i0"]
    i1 = jnp.minimum(i0 + 1, vs.shape[1] - 1)
    p0 = jnp.take_along_axis(vs, i0, axis=1)
    p1 = jnp.take_along_axis(vs, i1, axis=1)
    return p0 + w["frac"] * (p1 - p0) - w["target"]


@partial(jax.jit, static_argnames=("nominal", "names", "dt", "substeps"))
def chunk_sq(z, w, nominal, names, dt, substeps):
    """Per channel over a chunk of windows: the weighted sum of squared errors (SI) and the
    sum of weights."""
    err = _residuals(apply(z, nominal, names), w, dt, substeps)
    return jnp.sum(w["weight"] * err**2, axis=(0, 1)), jnp.sum(w["weight"], axis=(0, 1))


@partial(jax.jit, static_argnames=("nominal", "names", "dt", "substeps"))
def chunk_sq_jvp(z, w, nominal, names, dt, substeps):
    """:func:`chunk_sq` and d(sse)/dz (n, 3) in forward mode: one batched JVP per parameter,
    the primal evaluated once. With a handful of parameters this costs about three forward
    passes and compiles far faster than back-propagating through the scanned rollout."""

    def sse(zz):
        err = _residuals(apply(zz, nominal, names), w, dt, substeps)
        return jnp.sum(w["weight"] * err**2, axis=(0, 1))

    basis = jnp.eye(z.shape[0], dtype=z.dtype)
    values, dsse = jax.vmap(lambda v: jax.jvp(sse, (z,), (v,)))(basis)
    return values[0], jnp.sum(w["weight"], axis=(0, 1)), dsse


def _pad(arrays: dict, size: int) -> dict:
    """Pad a chunk to ``size`` windows with zero-weight copies of its first window."""
    n = next(iter(arrays.values())).shape[0]
    if n == size:
        return arrays
    idx = np.concatenate([np.arange(n), np.zeros(size - n, int)])
    out = {k: v[idx] for k, v in arrays.items()}
    out["weight"] = out["weight"].copy()
    out["weight"][n:] = 0.0
    return out


@dataclass
class Objective:
    """Loss over a set of windows, evaluated in fixed-size chunks (one compiled shape for every
    window set, mini-batch and line-search trial).

    value = mean_c [sse_c / (scale_c^2 sum(weight_c))] + prior_weight * mean((z / sigma)^2):
    per-channel mean squared normalised error, averaged over the channels, plus the prior.
    """

    arrays: dict
    scale: np.ndarray
    prior_sigma: np.ndarray
    prior_weight: float
    static: dict
    chunk: int

    def __post_init__(self):
        n = next(iter(self.arrays.values())).shape[0]
        self.chunks = [
            self.make_chunk(np.arange(lo, min(lo + self.chunk, n)))
            for lo in range(0, n, self.chunk)
        ]

    def make_chunk(self, idx: np.ndarray) -> dict:
        """Windows ``idx`` as one device chunk, padded to the chunk size."""
        sub = _pad({k: v[idx] for k, v in self.arrays.items()}, self.chunk)
        return {k: jnp.asarray(v) for k, v in sub.items()}

    def _combine(self, sse, cnt):
        inv = 1.0 / (self.scale**2 * np.maximum(cnt, 1.0))
        return inv, float(np.mean(sse * inv))

    def prior(self, z):
        z = np.asarray(z)
        value = self.prior_weight * float(np.mean((z / self.prior_sigma) ** 2))
        return value, self.prior_weight * 2.0 * z / self.prior_sigma**2 / z.size

    def sums(self, z, chunks=None):
        """(sse (3,), count (3,)) in SI units over ``chunks`` (default: all)."""
        out = [chunk_sq(jnp.asarray(z), c, **self.static) for c in chunks or self.chunks]
        return tuple(np.sum([np.asarray(o[i]) for o in out], axis=0) for i in range(2))

    def data_loss(self, z) -> float:
        return self._combine(*self.sums(z))[1]

    def value_and_grad(self, z, chunks=None) -> tuple[float, np.ndarray]:
        """Objective and its gradient over ``chunks`` (default: all)."""
        out = [chunk_sq_jvp(jnp.asarray(z), c, **self.static) for c in chunks or self.chunks]
        sse, cnt, dsse = (np.sum([np.asarray(o[i]) for o in out], axis=0) for i in range(3))
        inv, data = self._combine(sse, cnt)
        p_value, p_grad = self.prior(z)
        return data + p_value, dsse @ inv / inv.size + p_grad


@lru_cache(maxsize=8)
def adam_update(lr: float):
    """(optax.adam(lr), its jit-compiled update ``(grad, state, z) -> (z, state)``)."""
    opt = optax.adam(lr)

    @jax.jit
    def update(grad, state, z):
        updates, state = opt.update(grad, state, z)
        return optax.apply_updates(z, updates), state

    return opt, update


LBFGS = optax.scale_by_lbfgs()
"""optax's L-BFGS two-loop recursion (the direction of ``optax.lbfgs``); the line search is
:func:`lbfgs_step`'s backtracking, so every trial runs the one compiled chunk function."""
_lbfgs_direction = jax.jit(LBFGS.update)


def lbfgs_step(objective: Objective, z, f, g, state, max_backtracks: int = 8):
    """One L-BFGS step with an Armijo backtracking line search (Nocedal & Wright, *Numerical
    Optimization*, alg. 3.1 and 7.5). Returns (z, f, g, state, accepted)."""
    d, state = _lbfgs_direction(jnp.asarray(g), state, jnp.asarray(z))
    d = -np.asarray(d)
    slope = float(g @ d)
    if not slope < 0.0:  # not a descent direction: fall back to steepest descent
        d, slope = -g, -float(g @ g)
    alpha = 1.0
    for _ in range(max_backtracks):
        z_new = z + alpha * d
        f_new, g_new = objective.value_and_grad(z_new)
        if f_new <= f + 1e-4 * alpha * slope:
            return z_new, f_new, g_new, state, True
        alpha *= 0.5
    return z, f, g, state, False
