"""A small math namespace so that every model is written once and evaluated by JAX or CasADi.

The vehicle models in :mod:`festgp.physics` call ``ops.sin``, ``ops.stack`` and so on instead of
``jnp`` directly (the approach of ami-iit/adam). :data:`JAX` is the default; :data:`CASADI` lets an
NLP solver (CasADi + IPOPT) build symbolic expressions from the very same functions, so fitting,
the GP, the simulator and the MPC share one definition of the dynamics.

Only operations that both back ends provide with identical semantics are listed here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np


@dataclass(frozen=True)
class Ops:
    """Elementwise math, vectors, products with numeric data and a repeated step.

    ``stack`` builds a 1-D vector from scalars; ``column(v, i)`` reads component i (the last axis
    of a JAX/NumPy array, so batches pass through); ``index_add(x, idx, values)`` is the 1-D
    ``x`` with ``values[k]`` added to entry ``idx[k]``. ``asarray`` puts numeric data (JAX arrays)
    in a form the back end's operators combine with its symbols. ``dot(a, b)``, ``quad_form(k,
    w)`` (k^T W k) take a vector ``a``/``k`` and numeric ``b``/``w``; ``sumsqr(r)`` is |r|^2.
    ``repeat(f, n, x)`` applies f n times: a ``lax.fori_loop`` on JAX for n > 1 (one traced body),
    unrolled on the other back ends.
    """

    name: str
    sin: Callable[[Any], Any]
    cos: Callable[[Any], Any]
    tan: Callable[[Any], Any]
    arctan: Callable[[Any], Any]
    arctan2: Callable[[Any, Any], Any]
    sqrt: Callable[[Any], Any]
    tanh: Callable[[Any], Any]
    exp: Callable[[Any], Any]
    log: Callable[[Any], Any]
    abs: Callable[[Any], Any]
    fmin: Callable[[Any, Any], Any]
    fmax: Callable[[Any, Any], Any]
    where: Callable[[Any, Any, Any], Any]
    stack: Callable[[list], Any]
    column: Callable[[Any, int], Any]
    asarray: Callable[[Any], Any]
    dot: Callable[[Any, Any], Any]
    quad_form: Callable[[Any, Any], Any]
    sumsqr: Callable[[Any], Any]
    index_add: Callable[[Any, tuple, Any], Any]
    repeat: Callable[[Callable, int, Any], Any]

    def clip(self, x, lo, hi):
        """Clip ``x`` into [lo, hi]."""
        return self.fmin(self.fmax(x, lo), hi)

    def smoothstep(self, x, x0, x1):
        """Cubic Hermite step: 0 for x <= x0, 1 for x >= x1, C1-smooth in between."""
        t = self.clip((x - x0) / (x1 - x0), 0.0, 1.0)
        return t * t * (3.0 - 2.0 * t)

    def softplus_max(self, x, floor, sharpness):
        """Smooth max(x, floor): floor + softplus(sharpness (x - floor)) / sharpness.

        Differentiable everywhere, exact to within log(2)/sharpness at x = floor.
        """
        z = sharpness * (x - floor)
        # log(1 + exp(z)) written to stay finite for large |z| in both back ends.
        return floor + (self.fmax(z, 0.0) + self.log(1.0 + self.exp(-self.abs(z)))) / sharpness


def _unrolled(f, n: int, x):
    for _ in range(n):
        x = f(x)
    return x


def _fori(f, n: int, x):
    if n > 1:
        return jax.lax.fori_loop(0, n, lambda _, z: f(z), x)
    return _unrolled(f, n, x)


def _index_add_unrolled(stack: Callable[[list], Any], x, idx, values):
    rows = [x[i] for i in range(x.shape[0])]
    for k, i in enumerate(idx):
        rows[i] = rows[i] + values[k]
    return stack(rows)


def _identity(a):
    return a


JAX = Ops(
    name="jax",
    sin=jnp.sin,
    cos=jnp.cos,
    tan=jnp.tan,
    arctan=jnp.arctan,
    arctan2=jnp.arctan2,
    sqrt=jnp.sqrt,
    tanh=jnp.tanh,
    exp=jnp.exp,
    log=jnp.log,
    abs=jnp.abs,
    fmin=jnp.minimum,
    fmax=jnp.maximum,
    where=jnp.where,
    stack=lambda xs: jnp.stack(jnp.broadcast_arrays(*xs), axis=-1),
    column=lambda v, i: v[..., i],
    asarray=_identity,
    dot=lambda a, b: a @ b,
    quad_form=lambda k, w: k @ (w @ k),
    sumsqr=lambda r: (r * r).sum(),
    index_add=lambda x, idx, values: x.at[jnp.array(idx)].add(values),
    repeat=_fori,
)


NUMPY = Ops(
    name="numpy",
    sin=np.sin,
    cos=np.cos,
    tan=np.tan,
    arctan=np.arctan,
    arctan2=np.arctan2,
    sqrt=np.sqrt,
    tanh=np.tanh,
    exp=np.exp,
    log=np.log,
    abs=np.abs,
    fmin=np.minimum,
    fmax=np.maximum,
    where=np.where,
    stack=lambda xs: np.stack(np.broadcast_arrays(*xs), axis=-1),
    column=lambda v, i: v[..., i],
    asarray=_identity,
    dot=lambda a, b: a @ b,
    quad_form=lambda k, w: k @ (w @ k),
    sumsqr=lambda r: (r * r).sum(),
    index_add=lambda x, idx, values: _index_add_unrolled(NUMPY.stack, x, idx, values),
    repeat=_unrolled,
)
"""Plain NumPy, for evaluating tyre laws on data without tracing."""


def _casadi_ops() -> Ops:
    import casadi as ca  # lazy: optional dependency (extra "mpc")

    def stack(xs):
        return ca.vertcat(*xs)

    return Ops(
        name="casadi",
        sin=ca.sin,
        cos=ca.cos,
        tan=ca.tan,
        arctan=ca.atan,
        arctan2=ca.atan2,
        sqrt=ca.sqrt,
        tanh=ca.tanh,
        exp=ca.exp,
        log=ca.log,
        abs=ca.fabs,
        fmin=ca.fmin,
        fmax=ca.fmax,
        where=ca.if_else,
        stack=stack,
        column=lambda v, i: v[i],
        asarray=np.asarray,
        dot=lambda a, b: ca.dot(a, ca.DM(np.asarray(b))),
        quad_form=lambda k, w: ca.bilin(ca.DM(np.asarray(w)), k, k),
        sumsqr=ca.sumsqr,
        index_add=lambda x, idx, values: _index_add_unrolled(stack, x, idx, values),
        repeat=_unrolled,
    )


def casadi_ops() -> Ops:
    """The CasADi namespace (imported lazily: CasADi is only needed by the NLP reference solver)."""
    global _CASADI
    if _CASADI is None:
        _CASADI = _casadi_ops()
    return _CASADI


_CASADI: Ops | None = None
