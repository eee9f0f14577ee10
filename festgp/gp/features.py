"""GP inputs and targets: which features, how they come from the vehicle state, normalisation.

Features are read from the dynamic bicycle's state x = (X, Y, psi, v_x, v_y, r, delta) and input
u = (a, ddelta) (see :mod:`festgp.physics.dynamic`): ``vx``, ``vy``, ``r`` and ``delta`` (the
commanded bicycle steering angle, a state, before the steering calibration) are states, ``a``
(m/s^2) and ``ddelta`` (rad/s) are inputs.

Targets (:func:`residual_targets`) follow Kabzan et al. (RA-L 2019): the one-step prediction error
of the physics model, divided by the step, on the components the outputs name (``dvy``, ``dr``
by default; ``dvx`` adds the longitudinal velocity, e.g. traction the model does not have),

    y_k = [x_{k+1} - Phi_{dt_k}(x_k, u_k)]_outputs / dt_k        (m/s^2, rad/s^2)

where Phi is the RK4 flow of the (fitted) physics model over the logged step dt_k with u_k held.
It is the mean residual of those derivatives over the step, so that the GP-corrected model is
x' = f(x, u) + B d(x, u) with B selecting the rows of :attr:`FeatureSet.output_state_indices`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from festgp.gp.errors import GPError
from festgp.physics.dynamic import dynamic_bicycle
from festgp.physics.integrators import rk4_step
from festgp.physics.ops import JAX, NUMPY, Ops
from festgp.physics.state import IA, IDDELTA, IDELTA, IR, IVX, IVY
from festgp.pytree import pytree_dataclass

SOURCES = {
    "vx": ("x", IVX),
    "vy": ("x", IVY),
    "r": ("x", IR),
    "delta": ("x", IDELTA),
    "a": ("u", IA),
    "ddelta": ("u", IDDELTA),
}
"""Feature name -> (``"x"`` state or ``"u"`` input, index)."""

UNITS = {"vx": "m/s", "vy": "m/s", "r": "rad/s", "delta": "rad", "a": "m/s^2", "ddelta": "rad/s"}
OUTPUT_UNITS = {"dvx": "m/s^2", "dvy": "m/s^2", "dr": "rad/s^2"}
OUTPUT_STATE_INDEX = {"dvx": IVX, "dvy": IVY, "dr": IR}
"""Output name -> index of the state whose derivative it corrects."""


@dataclass(frozen=True)
class FeatureSet:
    """Names of the GP inputs and outputs and a version string (bump it when their meaning
    changes: a GP file records both and loading checks them)."""

    names: tuple[str, ...] = ("vx", "vy", "r", "delta", "a")
    outputs: tuple[str, ...] = ("dvy", "dr")
    version: str = "1"

    def __post_init__(self):
        bad = [n for n in self.names if n not in SOURCES]
        if bad or not self.names:
            raise GPError(f"unknown GP features {bad}; choose from {sorted(SOURCES)}")
        bad = [n for n in self.outputs if n not in OUTPUT_STATE_INDEX]
        if bad or not self.outputs:
            raise GPError(f"unknown GP outputs {bad}; choose from {sorted(OUTPUT_STATE_INDEX)}")
        for kind, names in (("features", self.names), ("outputs", self.outputs)):
            twice = sorted({n for n in names if names.count(n) > 1})
            if twice:
                raise GPError(f"GP {kind} {list(names)} name {twice} more than once")

    @property
    def n_inputs(self) -> int:
        return len(self.names)

    @property
    def n_outputs(self) -> int:
        return len(self.outputs)

    @property
    def output_state_indices(self) -> tuple[int, ...]:
        """Dynamic-model state indices whose derivatives the outputs correct, in output order
        (v_x: 3, v_y: 4, r: 5)."""
        return tuple(OUTPUT_STATE_INDEX[o] for o in self.outputs)

    def describe(self) -> str:
        return f"features {self.names} -> outputs {self.outputs}, version {self.version!r}"

    def from_state(self, x, u, ops: Ops = JAX):
        """Physical features from state ``x`` (..., 7) and input ``u`` (..., 2).

        JAX/NumPy arrays may carry leading batch axes; a CasADi vector gives a (D, 1) column.
        """
        parts = []
        for name in self.names:
            kind, i = SOURCES[name]
            parts.append(ops.column(x if kind == "x" else u, i))
        return ops.stack(parts)


DEFAULT_FEATURES = FeatureSet()
"""(v_x, v_y, r, delta, a) -> (v_y', r') residuals, version 1."""


@pytree_dataclass
class Normalization:
    """Per-feature and per-output mean and standard deviation of the training data (physical
    units); the GP works on (x - x_mean) / x_std and (y - y_mean) / y_std."""

    x_mean: jax.Array
    x_std: jax.Array
    y_mean: jax.Array
    y_std: jax.Array

    @classmethod
    def fit(cls, x, y, min_std: float = 1e-9) -> Normalization:
        """Mean and standard deviation of training inputs (N, D) and targets (N, P); a constant
        column gets std 1 (it is then only centred)."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        xs, ys = x.std(axis=0), y.std(axis=0)
        return cls(
            x_mean=jnp.asarray(x.mean(axis=0)),
            x_std=jnp.asarray(np.where(xs > min_std, xs, 1.0)),
            y_mean=jnp.asarray(y.mean(axis=0)),
            y_std=jnp.asarray(np.where(ys > min_std, ys, 1.0)),
        )

    def inputs(self, x):
        return (x - self.x_mean) / self.x_std

    def outputs(self, y):
        return (y - self.y_mean) / self.y_std


def drop_nonfinite(x, y=None):
    """Rows of ``x`` (and ``y``) with every entry finite, and how many rows were dropped."""
    x = np.asarray(x, float)
    keep = np.all(np.isfinite(x.reshape(len(x), -1)), axis=1)
    if y is not None:
        y = np.asarray(y, float)
        if len(y) != len(x):
            raise GPError(f"inputs have {len(x)} rows but targets have {len(y)}")
        keep &= np.all(np.isfinite(y.reshape(len(y), -1)), axis=1)
    n_dropped = int(np.count_nonzero(~keep))
    return (x[keep], None if y is None else y[keep], n_dropped)


def residual_targets(
    times_s,
    states,
    inputs,
    params,
    feature_set: FeatureSet = DEFAULT_FEATURES,
    model: Callable = dynamic_bicycle,
    substeps: int = 1,
    max_gap_factor: float = 1.5,
):
    """GP training pairs from a logged trajectory (see the module docstring for the definition).

    ``times_s`` (N,), ``states`` (N, 7) and ``inputs`` (N, 2) are time-aligned rows; pair k uses
    rows k and k+1. Pairs with a non-finite value, a non-positive step or a step longer than
    ``max_gap_factor`` times the median step (a gap in the log) are dropped.
    Returns (features (n, D), targets (n, P), n_dropped).
    """
    t = np.asarray(times_s, float)
    xs, us = np.asarray(states, float), np.asarray(inputs, float)
    if not (len(t) == len(xs) == len(us)) or len(t) < 2:
        raise GPError(
            f"need >= 2 time-aligned rows, got times {len(t)}, states {len(xs)}, inputs {len(us)}"
        )
    dt = np.diff(t)
    finite = np.all(np.isfinite(xs), axis=1) & np.all(np.isfinite(us), axis=1)
    finite_dt = dt[np.isfinite(dt) & (dt > 0)]
    if finite_dt.size == 0:
        raise GPError("the log has no increasing time stamps")
    ok = (
        finite[:-1]
        & finite[1:]
        & np.isfinite(dt)
        & (dt > 0)
        & (dt <= max_gap_factor * np.median(finite_dt))
    )
    idx = np.flatnonzero(ok)
    feats, y = one_step_residuals(
        xs[idx], us[idx], xs[idx + 1], dt[idx], params, feature_set, model, substeps
    )
    return feats, y, int(len(dt) - len(idx))


def one_step_residuals(
    x0,
    u,
    x1,
    dt_s,
    params,
    feature_set: FeatureSet = DEFAULT_FEATURES,
    model: Callable = dynamic_bicycle,
    substeps: int = 1,
):
    """(features, targets) of explicit pairs: rows x0 (n, 7) -> x1 (n, 7) over dt_s (n,) with
    u (n, 2) held; targets [x1 - Phi_dt(x0, u)]_outputs / dt (module docstring)."""
    x0, u, x1 = (np.asarray(a, float) for a in (x0, u, x1))
    dt = np.asarray(dt_s, float)
    out = np.asarray(feature_set.output_state_indices)
    pred = _flow(model, substeps)(jnp.asarray(x0), jnp.asarray(u), jnp.asarray(dt), params)
    y = (x1[:, out] - np.asarray(pred)[:, out]) / dt[:, None]
    return np.asarray(feature_set.from_state(x0, u, ops=NUMPY)), y


_FLOWS: dict = {}


def _flow(model: Callable, substeps: int):
    """Jitted, vmapped RK4 flow over per-row steps dt (cached per model and substeps)."""
    key = (model, substeps)
    if key not in _FLOWS:

        def one(x, u, dt, params):
            h = dt / substeps
            for _ in range(substeps):
                x = rk4_step(model, x, u, params, h)
            return x

        _FLOWS[key] = jax.jit(jax.vmap(one, in_axes=(0, 0, 0, None)))
    return _FLOWS[key]
