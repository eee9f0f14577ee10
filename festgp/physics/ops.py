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

import jax.numpy as jnp
import numpy as np


@dataclass(frozen=True)
class Ops:
    """Elementwise math functions plus ``stack`` (1-D vector from scalars) and ``where``."""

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
)
"""Plain NumPy, for evaluating tyre laws on data without tracing."""


def _casadi_ops() -> Ops:
    import casadi as ca  # lazy: optional dependency (extra "mpc")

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
        stack=lambda xs: ca.vertcat(*xs),
    )


def casadi_ops() -> Ops:
    """The CasADi namespace (imported lazily: CasADi is only needed by the NLP reference solver)."""
    global _CASADI
    if _CASADI is None:
        _CASADI = _casadi_ops()
    return _CASADI


_CASADI: Ops | None = None
